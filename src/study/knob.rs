//! Knobs of a study: a dotted scene key (`solver.time_step`, `effects.cells.chemistry_substeps`,
//! …), or a named convenience for one ([`NAMED`]), and how a value is written into a scene's
//! TOML text.

use toml_edit::{DocumentMut, Item, Value};

use super::StudyError;

/// A named knob: the name a user types, the scene key it sets, and what it is.
#[derive(Clone, Copy, Debug)]
pub struct NamedKnob {
    /// Name on the command line.
    pub name: &'static str,
    /// Dotted scene key it sets; `None` for `seeds` (the number of seeds averaged, not a key).
    pub key: Option<&'static str>,
    /// What the value means, with its unit.
    pub about: &'static str,
}

/// The named knobs. Any other numeric (or string) scene key is a knob by its dotted path;
/// several keys joined by `+` are one knob whose values join their parts by `+` as well.
pub const NAMED: &[NamedKnob] = &[
    NamedKnob {
        name: "elements",
        key: Some("rve.elements_per_fiber"),
        about: "beam elements per fiber",
    },
    NamedKnob {
        name: "element",
        key: Some("rve.element"),
        about: "element type: linear (2-node) or quadratic (3-node)",
    },
    NamedKnob {
        name: "discretisation",
        key: Some("rve.element+rve.elements_per_fiber"),
        about: "element type and elements per fiber together, as TYPE+N (quadratic+2)",
    },
    NamedKnob {
        name: "dt",
        key: Some("solver.time_step"),
        about: "internal time step Δt (s)",
    },
    NamedKnob {
        name: "fmu_step",
        key: Some("solver.time_step"),
        about: "the FMU's internal_time_step (s): the scene's solver.time_step",
    },
    NamedKnob {
        name: "newton_tol",
        key: Some("solver.residual_tolerance"),
        about: "Newton absolute residual tolerance (pN, pN·µm)",
    },
    NamedKnob {
        name: "increment_tol",
        key: Some("solver.increment_tolerance"),
        about: "Newton absolute increment tolerance (µm, rad)",
    },
    NamedKnob {
        name: "linear_solver",
        key: Some("solver.linear_solver"),
        about: "linear solver: ldlt_gmres or lu",
    },
    NamedKnob {
        name: "krylov_tol",
        key: Some("solver.krylov_tolerance"),
        about: "GMRES relative residual of ldlt_gmres's linear solves",
    },
    NamedKnob {
        name: "reuse",
        key: Some("solver.factorization_reuse"),
        about: "extra GMRES work (in factorisations) a kept factorisation may cost; 0: refactorise every iteration",
    },
    NamedKnob {
        name: "anneal_moves",
        key: Some("rve.anneal_moves_per_node"),
        about: "network generator: annealing move cap per node (its stopping rule)",
    },
    NamedKnob {
        name: "anneal_threshold",
        key: Some("rve.anneal_energy_threshold"),
        about: "network generator: annealing energy threshold (its other stopping rule)",
    },
    NamedKnob {
        name: "edge",
        key: Some("rve.edge_length"),
        about: "edge length of the generated cubic RVE (µm)",
    },
    NamedKnob {
        name: "seeds",
        key: None,
        about: "number of seeds (networks) averaged",
    },
    NamedKnob {
        name: "chemistry_substeps",
        key: Some("effects.cells.chemistry_substeps"),
        about: "cells: sub-steps of the bond chemistry per internal step",
    },
    NamedKnob {
        name: "search_skin",
        key: Some("effects.cells.search_skin"),
        about: "cells: skin of the spatial search (µm)",
    },
    NamedKnob {
        name: "spot_spacing",
        key: Some("effects.crosslinkers.spot_spacing"),
        about: "crosslinkers: spacing of the binding spots along the fibers (µm)",
    },
];

/// What a study varies.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Knob {
    /// Scene keys, each as its dotted path (`["solver", "time_step"]`); a value sets them all,
    /// its `+`-separated parts in order.
    Keys(Vec<Vec<String>>),
    /// The number of seeds whose mean is read.
    Seeds,
}

impl Knob {
    /// The knob a user names: a named knob, or a dotted scene key (at least `table.key`).
    pub fn parse(name: &str) -> Result<Knob, StudyError> {
        if let Some(k) = NAMED.iter().find(|k| k.name == name) {
            return match k.key {
                Some(key) => Knob::parse(key),
                None => Ok(Knob::Seeds),
            };
        }
        let keys: Vec<Vec<String>> = name
            .split('+')
            .map(|k| k.trim().split('.').map(str::to_string).collect())
            .collect();
        if keys
            .iter()
            .any(|parts: &Vec<String>| parts.len() < 2 || parts.iter().any(|p| p.is_empty()))
        {
            return Err(StudyError::Invalid(format!(
                "unknown knob `{name}`: give a named knob ({}) or a dotted scene key such as \
                 solver.time_step or effects.cells.chemistry_substeps (docs/SCENES.md)",
                NAMED.iter().map(|k| k.name).collect::<Vec<_>>().join(", ")
            )));
        }
        Ok(Knob::Keys(keys))
    }

    /// Writes `value` into the scene `text` (each `+`-separated part into its key).
    pub fn apply(&self, text: &str, value: &str) -> Result<String, StudyError> {
        let Knob::Keys(keys) = self else {
            return Err(StudyError::Invalid("`seeds` is not a scene key".into()));
        };
        let parts: Vec<&str> = if keys.len() == 1 {
            vec![value]
        } else {
            value.split('+').collect()
        };
        if parts.len() != keys.len() {
            return Err(StudyError::Invalid(format!(
                "{}: the value {value:?} needs {} parts joined by `+`",
                self.label(),
                keys.len()
            )));
        }
        let mut out = text.to_string();
        for (k, v) in keys.iter().zip(parts) {
            out = set_key(&out, k, v)?;
        }
        Ok(out)
    }

    /// The knob's label in tables and plots.
    pub fn label(&self) -> String {
        match self {
            Knob::Keys(k) => k.iter().map(|k| k.join(".")).collect::<Vec<_>>().join("+"),
            Knob::Seeds => "seeds".into(),
        }
    }
}

/// A value as the TOML value it stands for: a number, a boolean or a quoted string as TOML
/// reads them; any other word (`lu`, `linear`) as a string.
pub fn toml_value(text: &str) -> Value {
    let t = text.trim();
    t.parse::<Value>().unwrap_or_else(|_| Value::from(t))
}

/// Writes `value` at the dotted `key` of the scene `text`, creating missing tables except under
/// `effects` (a knob of an effect needs that effect on in the scene: creating its table would
/// switch it on with defaults).
pub fn set_key(text: &str, key: &[String], value: &str) -> Result<String, StudyError> {
    let mut doc: DocumentMut = text
        .parse()
        .map_err(|e| StudyError::Invalid(format!("the scene is not valid TOML: {e}")))?;
    let dotted = key.join(".");
    let (last, tables) = key
        .split_last()
        .ok_or_else(|| StudyError::Invalid("an empty scene key".into()))?;
    let mut table = doc.as_table_mut() as &mut dyn toml_edit::TableLike;
    for (depth, part) in tables.iter().enumerate() {
        let under_effects = depth >= 1 && key[0] == "effects";
        if under_effects && table.get(part).is_none() {
            return Err(StudyError::Invalid(format!(
                "{dotted}: the scene has no [{}] table; enable that effect in the scene first",
                key[..=depth].join(".")
            )));
        }
        let item = table.entry(part).or_insert(toml_edit::table());
        table = item.as_table_like_mut().ok_or_else(|| {
            StudyError::Invalid(format!(
                "{dotted}: `{}` in the scene is a value, not a table",
                key[..=depth].join(".")
            ))
        })?;
    }
    table.insert(last, Item::Value(toml_value(value)));
    Ok(doc.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(s: &str) -> Vec<String> {
        s.split('.').map(str::to_string).collect()
    }

    #[test]
    fn values_keep_their_toml_type() {
        assert_eq!(toml_value("0.25").as_float(), Some(0.25));
        assert_eq!(toml_value("3").as_integer(), Some(3));
        assert_eq!(toml_value("lu").as_str(), Some("lu"));
        assert_eq!(toml_value("\"a b\"").as_str(), Some("a b"));
        assert_eq!(toml_value("true").as_bool(), Some(true));
    }

    #[test]
    fn set_key_creates_tables_but_not_effects() {
        let text = "[rve]\nedge_length = 50.0 # µm\n[effects.drag]\nviscosity = 1e-3\n";
        let out = set_key(text, &key("rve.edge_length"), "30").unwrap();
        let t: toml::Table = toml::from_str(&out).unwrap();
        assert_eq!(t["rve"]["edge_length"].as_integer(), Some(30));
        let out = set_key(text, &key("solver.mixed.stress_rel"), "1e-6").unwrap();
        let t: toml::Table = toml::from_str(&out).unwrap();
        assert_eq!(t["solver"]["mixed"]["stress_rel"].as_float(), Some(1e-6));
        let out = set_key(text, &key("effects.drag.viscosity"), "2e-3").unwrap();
        assert!(out.contains("viscosity = 2e-3"), "{out}");
        let e = set_key(text, &key("effects.cells.search_skin"), "1").unwrap_err();
        assert!(e.to_string().contains("[effects.cells]"), "{e}");
        let e = set_key(text, &key("rve.edge_length.x"), "1").unwrap_err();
        assert!(e.to_string().contains("not a table"), "{e}");
    }

    #[test]
    fn knobs_parse_by_name_or_key() {
        assert_eq!(
            Knob::parse("dt").unwrap(),
            Knob::Keys(vec![key("solver.time_step")])
        );
        let d = Knob::parse("discretisation").unwrap();
        let out = d.apply("[rve]\n", "linear+4").unwrap();
        let t: toml::Table = toml::from_str(&out).unwrap();
        assert_eq!(t["rve"]["element"].as_str(), Some("linear"));
        assert_eq!(t["rve"]["elements_per_fiber"].as_integer(), Some(4));
        assert!(d.apply("[rve]\n", "linear").is_err());
        assert_eq!(Knob::parse("seeds").unwrap(), Knob::Seeds);
        assert_eq!(
            Knob::parse("krylov_tol").unwrap(),
            Knob::Keys(vec![key("solver.krylov_tolerance")])
        );
        assert_eq!(
            Knob::parse("anneal_moves").unwrap(),
            Knob::Keys(vec![key("rve.anneal_moves_per_node")])
        );
        assert_eq!(
            Knob::parse("effects.crosslinkers.spot_spacing").unwrap(),
            Knob::Keys(vec![key("effects.crosslinkers.spot_spacing")])
        );
        assert!(Knob::parse("bogus").is_err());
        assert!(Knob::parse("rve.").is_err());
    }
}
