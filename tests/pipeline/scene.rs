//! Scene files: every shipped scene parses, round trips, errors name file, line and key, and
//! docs/SCENES.md documents every key.

use std::path::{Path, PathBuf};

use homeostat::control::MixedControlConfig;
use homeostat::effects::{drag::DragParams, REGISTRY};
use homeostat::scene::{Protocol, Scene, SceneError, PRESETS, PROTOCOL_KINDS};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Parses `text` as `test.toml` and returns the error (panics if it parses).
fn error(text: &str) -> (String, usize, usize, String, String) {
    match Scene::from_toml_str(text, "test.toml") {
        Ok(s) => panic!("expected an error, parsed {s:?}"),
        Err(SceneError::Invalid {
            file,
            line,
            column,
            key,
            message,
        }) => {
            let e = SceneError::Invalid {
                file: file.clone(),
                line,
                column,
                key: key.clone(),
                message: message.clone(),
            };
            eprintln!("{e}");
            if key.is_empty() {
                assert_eq!(e.to_string(), format!("{file}:{line}:{column}: {message}"));
            } else {
                assert_eq!(
                    e.to_string(),
                    format!("{file}:{line}:{column}: {key}: {message}")
                );
            }
            (file, line, column, key, message)
        }
        Err(e) => panic!("unexpected error {e}"),
    }
}

/// Asserts the error's file, line, key and that the message contains `words`.
fn assert_error(text: &str, line: usize, key: &str, words: &str) {
    let (file, l, column, k, message) = error(text);
    assert_eq!(file, "test.toml");
    assert_eq!((l, k.as_str()), (line, key), "line and key of: {message}");
    assert!(column >= 1);
    assert!(
        message.contains(words),
        "message {message:?} should contain {words:?}"
    );
}

#[test]
fn shipped_scenes_and_presets_parse() {
    let dir = root().join("scenes");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 5);
    for f in &files {
        let scene = Scene::from_file(f).unwrap_or_else(|e| panic!("{e}"));
        scene.validate().unwrap();
        let name = f.file_stem().unwrap().to_str().unwrap();
        let preset = Scene::preset(name).unwrap_or_else(|| panic!("{name} is not in PRESETS"));
        assert_eq!(preset, scene, "{name}: PRESETS text differs from the file");
    }
    assert_eq!(PRESETS.len(), files.len());
    for (name, text) in PRESETS {
        Scene::from_toml_str(text, name).unwrap();
    }
    assert!(Scene::preset("no_such_preset").is_none());
}

#[test]
fn presets_have_the_specified_content() {
    let d = Scene::preset("default").unwrap();
    assert_eq!(
        (
            d.rve.edge_length,
            d.rve.concentration,
            d.rve.seed,
            d.rve.elements_per_fiber
        ),
        (100.0, 1.5, 1, 1)
    );
    assert_eq!(d.rve.element, homeostat::scene::ElementKind::Quadratic);
    assert_eq!(d.effects["drag"]["viscosity"].as_float(), Some(6.9e-4));
    assert_eq!(
        d.protocol,
        Protocol::UniaxialStrain {
            axis: 3,
            strain: 0.01,
            duration: 5.0
        }
    );
    assert_eq!((d.solver.time_step, d.stop_time()), (1.0, 5.0));
    assert_eq!(d.build_effects().unwrap().len(), 1);

    let e2 = Scene::preset("passive_stiffness").unwrap();
    assert_eq!(
        e2.protocol,
        Protocol::UniaxialStress {
            axis: 3,
            strain: 0.01,
            duration: 245.0
        }
    );
    assert_eq!(e2.solver.time_step, 24.5);
    assert!((0.01 / e2.protocol_duration() - 4.0816e-5).abs() < 1e-9);

    let shear = Scene::preset("shear").unwrap();
    assert_eq!(
        shear.protocol,
        Protocol::SimpleShear {
            component: [1, 3],
            amount: 0.1,
            duration: 10.0
        }
    );

    let relax = Scene::preset("relaxation").unwrap();
    assert_eq!(relax.protocol_duration(), 20.0);
    assert_eq!(relax.stop_time(), 20.0);
    let Protocol::Table {
        times,
        f,
        stress_free,
    } = &relax.protocol
    else {
        panic!("table expected")
    };
    assert_eq!(times, &[0.0, 2.0, 20.0]);
    assert_eq!((f[1][8], f[2][8]), (1.02, 1.02));
    assert_eq!(stress_free, &[[1, 1], [2, 2]]);
    assert!(relax.effects.contains_key("drag"));

    let qs = Scene::preset("quasi_static").unwrap();
    assert!(qs.effects.is_empty());
    assert!(qs.build_effects().unwrap().is_empty());
    assert_eq!(qs.solver.time_step, 0.25);
}

#[test]
fn round_trip() {
    let mut all: Vec<Scene> = PRESETS
        .iter()
        .map(|(n, _)| Scene::preset(n).unwrap())
        .collect();
    let mut full = Scene::default();
    full.rve.network_file = Some("networks/a b.json".into());
    full.solver.stop_time = Some(12.5);
    full.description = "quotes \" and ünïcode".into();
    all.push(full);
    all.push(Scene::default());
    for scene in all {
        let text = toml::to_string(&scene).unwrap();
        let back = Scene::from_toml_str(&text, "round_trip.toml")
            .unwrap_or_else(|e| panic!("{e}\n{text}"));
        assert_eq!(back, scene, "{text}");
        assert_eq!(scene.to_toml_string().unwrap(), text);
    }
}

#[test]
fn durations_and_paths() {
    let mut s = Scene::default();
    assert_eq!(s.protocol_duration(), 1.0);
    assert_eq!(s.stop_time(), 1.0);
    s.solver.stop_time = Some(7.0);
    assert_eq!(s.stop_time(), 7.0);
    assert_eq!(s.resolve_network_file(Path::new("/scenes")), None);
    s.rve.network_file = Some("nets/n.json".into());
    assert_eq!(
        s.resolve_network_file(Path::new("/scenes")),
        Some(PathBuf::from("/scenes/nets/n.json"))
    );
    let abs = std::env::temp_dir().join("n.json");
    s.rve.network_file = Some(abs.clone());
    assert_eq!(s.resolve_network_file(Path::new("/scenes")), Some(abs));
}

#[test]
fn integers_are_accepted_for_reals() {
    let s = Scene::from_toml_str(
        "[rve]\nedge_length = 50\n[protocol]\nkind = \"hold\"\nduration = 3\n",
        "t.toml",
    )
    .unwrap();
    assert_eq!(s.rve.edge_length, 50.0);
    assert_eq!(s.protocol, Protocol::Hold { duration: 3.0 });
}

#[test]
fn unknown_top_level_key() {
    assert_error(
        "description = \"x\"\n\nsolvr = 3\n",
        3,
        "solvr",
        "unknown key `solvr`",
    );
}

#[test]
fn unknown_key_in_rve() {
    let text = "[rve]\nedge_length = 100.0\n  edge_lenght = 3.0\n";
    assert_error(
        text,
        3,
        "rve.edge_lenght",
        "unknown key `edge_lenght` in [rve]",
    );
    let (_, _, column, _, message) = error(text);
    assert_eq!(column, 3, "points at the key");
    assert!(
        message.contains("edge_length"),
        "lists the allowed keys: {message}"
    );
}

#[test]
fn unknown_keys_in_nested_inline_and_dotted_tables() {
    assert_error(
        "[solver]\ntime_step = 1.0\n\n[solver.mixed]\nstress_abs = 1e-9\nstres_rel = 1.0\n",
        6,
        "solver.mixed.stres_rel",
        "unknown key",
    );
    assert_error(
        "[solver]\ntime_step = 1.0\nmixed = { stress_abs = 1e-9, maxiter = 3 }\n",
        3,
        "solver.mixed.maxiter",
        "unknown key",
    );
    assert_error(
        "solver.time_step = 1.0\nsolver.mixed.bogus = 2\n",
        2,
        "solver.mixed.bogus",
        "unknown key",
    );
}

#[test]
fn misspelt_protocol_key() {
    assert_error(
        "[protocol]\nkind = \"uniaxial_strain\"\nstrian = 0.01\nstrain = 0.01\nduration = 5.0\n",
        3,
        "protocol.strian",
        "unknown key `strian`",
    );
    assert_error(
        "protocol = { kind = \"hold\", duraton = 1.0 }\n",
        1,
        "protocol.duraton",
        "unknown key",
    );
}

#[test]
fn unknown_protocol_kind() {
    assert_error(
        "[protocol]\nduration = 1.0\nkind = \"uniaxial\"\n",
        3,
        "protocol.kind",
        "unknown protocol kind",
    );
    assert_error(
        "[protocol]\nduration = 1.0\n",
        1,
        "protocol.kind",
        "missing",
    );
}

#[test]
fn missing_required_protocol_key() {
    let text = "description = \"x\"\n\n[protocol]\nkind = \"uniaxial_strain\"\nduration = 5.0\n";
    assert_error(
        text,
        3,
        "protocol.strain",
        "required key `strain` is missing",
    );
    assert_error(
        "[protocol]\nkind = \"table\"\ntimes = [0.0, 1.0]\n",
        1,
        "protocol.f",
        "missing",
    );
}

#[test]
fn wrong_types() {
    assert_error(
        "[solver]\nmax_iterations = 3\ntime_step = \"1\"\n",
        3,
        "solver.time_step",
        "expected a number",
    );
    assert_error(
        "[fibers]\n\ndiameter = true\n",
        3,
        "fibers.diameter",
        "expected a number",
    );
    assert_error(
        "[protocol]\nkind = \"hold\"\nduration = \"long\"\n",
        3,
        "protocol.duration",
        "expected a number",
    );
    assert_error(
        "[rve]\nelements_per_fiber = 1.5\n",
        2,
        "rve.elements_per_fiber",
        "integer",
    );
    assert_error("[rve]\nelement = \"cubic\"\n", 2, "rve.element", "cubic");
    assert_error("[effects]\ndrag = 3\n", 2, "effects.drag", "table");
}

#[test]
fn wrong_types_in_arrays() {
    let text = "[protocol]\nkind = \"table\"\ntimes = [0.0,\n  \"one\"]\nf = []\n";
    assert_error(text, 4, "protocol.times[1]", "expected a number");
    let text = "[protocol]\nkind = \"table\"\ntimes = [0.0, 1.0]\nf = [\n  [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],\n  [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0],\n]\n";
    assert_error(text, 6, "protocol.f[1]", "9 numbers");
}

#[test]
fn out_of_range_values() {
    assert_error(
        "[solver]\ntime_step = -1\n",
        2,
        "solver.time_step",
        "must be positive and finite (s), got -1",
    );
    assert_error(
        "[fibers]\ndiameter = 0.18\npoisson_ratio = 0.6\n",
        3,
        "fibers.poisson_ratio",
        "between -1 and 0.5",
    );
    assert_error("[rve]\nedge_length = 0.0\n", 2, "rve.edge_length", "µm");
    assert_error(
        "[rve]\nconcentration = -1.5\n",
        2,
        "rve.concentration",
        "mg/ml",
    );
    assert_error(
        "[rve]\nelements_per_fiber = 0\n",
        2,
        "rve.elements_per_fiber",
        "at least 1",
    );
    assert_error(
        "[fibers]\nyoungs_modulus = nan\n",
        2,
        "fibers.youngs_modulus",
        "Pa",
    );
    assert_error(
        "[solver]\nstop_time = 0.0\n",
        2,
        "solver.stop_time",
        "positive",
    );
    assert_error(
        "[solver]\nresidual_tolerance = 0.0\n",
        2,
        "solver.residual_tolerance",
        "positive",
    );
    assert_error(
        "[solver]\nincrement_tolerance = -1e-3\n",
        2,
        "solver.increment_tolerance",
        "positive",
    );
    assert_error(
        "[solver]\nmax_iterations = 0\n",
        2,
        "solver.max_iterations",
        "at least 1",
    );
    for bad in ["0.0", "1.0", "-1e-8", "nan"] {
        assert_error(
            &format!("[solver]\nkrylov_tolerance = {bad}\n"),
            2,
            "solver.krylov_tolerance",
            "between 0 and 1",
        );
    }
    for bad in ["0.0", "1.5", "-1e-6", "nan"] {
        assert_error(
            &format!("[solver]\nmin_step_fraction = {bad}\n"),
            2,
            "solver.min_step_fraction",
            "must lie in (0, 1]",
        );
    }
    for bad in ["-1.0", "nan", "inf"] {
        assert_error(
            &format!("[solver]\nfactorization_reuse = {bad}\n"),
            2,
            "solver.factorization_reuse",
            "finite number ≥ 0",
        );
    }
    assert_error(
        "[solver]\nfactorization_reuse_across_steps = true\n",
        2,
        "solver.factorization_reuse_across_steps",
        "needs solver.factorization_reuse > 0",
    );
    assert_error(
        "[rve]\nanneal_moves_per_node = 0\n",
        2,
        "rve.anneal_moves_per_node",
        "positive",
    );
    assert_error(
        "[rve]\nanneal_energy_threshold = -0.1\n",
        2,
        "rve.anneal_energy_threshold",
        "≥ 0",
    );
    assert_error(
        "[solver.mixed]\nstress_abs = 0.0\n",
        2,
        "solver.mixed.stress_abs",
        "Pa",
    );
    assert_error(
        "[solver.mixed]\nstress_rel = -1.0\n",
        2,
        "solver.mixed.stress_rel",
        "positive",
    );
    assert_error(
        "[solver]\nmixed = { max_iterations = 0 }\n",
        2,
        "solver.mixed.max_iterations",
        "at least 1",
    );
    assert_error(
        "[output]\ncsv_every = 0\n",
        2,
        "output.csv_every",
        "at least 1",
    );
    assert_error(
        "[protocol]\nkind = \"hold\"\nduration = 0.0\n",
        3,
        "protocol.duration",
        "positive",
    );
    assert_error(
        "[protocol]\nkind = \"uniaxial_stress\"\naxis = 4\nstrain = 0.1\nduration = 1.0\n",
        3,
        "protocol.axis",
        "1, 2 or 3",
    );
    assert_error(
        "[protocol]\nkind = \"uniaxial_strain\"\nstrain = -1.0\nduration = 1.0\n",
        3,
        "protocol.strain",
        "greater than -1",
    );
    assert_error(
        "[protocol]\nkind = \"simple_shear\"\ncomponent = [2, 2]\namount = 0.1\nduration = 1.0\n",
        3,
        "protocol.component",
        "i ≠ j",
    );
    assert_error(
        "[protocol]\nkind = \"simple_shear\"\ncomponent = [1, 4]\namount = 0.1\nduration = 1.0\n",
        3,
        "protocol.component[1]",
        "1, 2 or 3",
    );
}

const I9: &str = "[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]";

fn table(times: &str, f: &[&str], extra: &str) -> String {
    let rows: Vec<String> = f.iter().map(|r| format!("  {r},\n")).collect();
    format!(
        "[protocol]\nkind = \"table\"\ntimes = {times}\nf = [\n{}]\n{extra}",
        rows.concat()
    )
}

#[test]
fn table_protocol_checks() {
    let stretched = "[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.1]";
    // Not starting at the identity: points at the first row (line 5).
    assert_error(
        &table("[0.0, 1.0]", &[stretched, stretched], ""),
        5,
        "protocol.f[0]",
        "identity",
    );
    assert_error(
        &table("[0.0]", &[I9], ""),
        3,
        "protocol.times",
        "at least 2",
    );
    assert_error(
        &table("[0.5, 1.0]", &[I9, stretched], ""),
        3,
        "protocol.times[0]",
        "must be 0",
    );
    assert_error(
        &table("[0.0, 1.0, 1.0]", &[I9, stretched, stretched], ""),
        3,
        "protocol.times[2]",
        "strictly increasing",
    );
    assert_error(
        &table("[0.0, 1.0]", &[I9], ""),
        4,
        "protocol.f",
        "one F per time",
    );
    let inverted = "[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0]";
    assert_error(
        &table("[0.0, 1.0]", &[I9, inverted], ""),
        6,
        "protocol.f[1]",
        "det F",
    );
    let infinite = "[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, inf, 1.0]";
    assert_error(
        &table("[0.0, 1.0]", &[I9, infinite], ""),
        6,
        "protocol.f[1][7]",
        "F32",
    );
    assert_error(
        &table(
            "[0.0, 1.0]",
            &[I9, stretched],
            "stress_free = [[1, 1], [0, 2]]\n",
        ),
        8,
        "protocol.stress_free[1][0]",
        "1, 2 or 3",
    );
    assert_error(
        &table(
            "[0.0, 1.0]",
            &[I9, stretched],
            "stress_free = [[1, 1], [1, 1]]\n",
        ),
        8,
        "protocol.stress_free[1]",
        "twice",
    );
    Scene::from_toml_str(
        &table(
            "[0.0, 1.0]",
            &[I9, stretched],
            "stress_free = [[1, 1], [2, 2]]\n",
        ),
        "ok.toml",
    )
    .unwrap();
}

#[test]
fn unknown_effect_name() {
    let text = "[rve]\nseed = 2\n\n[effects.dragg]\nviscosity = 1e-3\n";
    assert_error(text, 4, "effects.dragg", "registered effects: drag");
}

#[test]
fn bad_effect_parameters() {
    assert_error(
        "[effects.drag]\n\nviscosity = -1\n",
        3,
        "effects.drag.viscosity",
        "viscosity must be finite and positive (Pa·s), got -1",
    );
    assert_error(
        "[effects.drag]\nviscosity = 1e-3\nviscocity = 1e-3\n",
        3,
        "effects.drag.viscocity",
        "unknown parameter `viscocity`",
    );
    assert_error(
        "[effects.drag]\nviscosity = \"water\"\n",
        2,
        "effects.drag.viscosity",
        "string",
    );
    assert_error(
        "effects = { drag = { viscosity = 0.0 } }\n",
        1,
        "effects.drag.viscosity",
        "positive",
    );
    // An empty table takes the defaults (water).
    let s = Scene::from_toml_str("[effects.drag]\n", "t.toml").unwrap();
    assert_eq!(s.build_effects().unwrap()[0].name(), "drag");
}

#[test]
fn syntax_errors_and_io() {
    let (file, line, _, key, message) = error("[rve]\nedge_length = = 3\n");
    assert_eq!((file.as_str(), line, key.as_str()), ("test.toml", 2, ""));
    assert!(message.starts_with("TOML syntax error"), "{message}");
    let (_, line, _, key, _) = error("[rve]\nseed = 1\n[rve]\nseed = 2\n");
    assert_eq!((line, key.as_str()), (3, ""), "duplicate table");
    let err = Scene::from_file("/no/such/dir/scene.toml").unwrap_err();
    assert!(matches!(err, SceneError::Io { .. }));
    assert!(err.to_string().contains("/no/such/dir/scene.toml"), "{err}");
}

#[test]
fn from_file_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[solver]\ntime_step = -2.0\n").unwrap();
    let err = Scene::from_file(&path).unwrap_err();
    assert_eq!(
        err.to_string(),
        format!(
            "{}:2:13: solver.time_step: must be positive and finite (s), got -2",
            path.display()
        )
    );
    assert_eq!((err.line(), err.key()), (2, "solver.time_step"));
}

#[test]
fn validate_and_build_effects_in_memory() {
    let mut s = Scene::default();
    s.validate().unwrap();
    s.solver.time_step = -1.0;
    let e = s.validate().unwrap_err();
    assert_eq!(e.key(), "solver.time_step");
    assert_eq!(
        e.to_string(),
        "<scene>: solver.time_step: must be positive and finite (s), got -1"
    );
    let mut s = Scene::default();
    s.effects.insert("nothing".into(), toml::Table::new());
    assert_eq!(s.build_effects().unwrap_err().key(), "effects.nothing");
    let mut s = Scene::default();
    let mut t = toml::Table::new();
    t.insert("viscosity".into(), toml::Value::Float(-1.0));
    s.effects.insert("drag".into(), t);
    assert_eq!(
        s.build_effects().unwrap_err().key(),
        "effects.drag.viscosity"
    );
}

// ---------------------------------------------------------------------------------------------
// Documentation
// ---------------------------------------------------------------------------------------------

/// The lines of the section of `doc` whose heading contains `marker`, up to the next heading of
/// the same or a higher level.
fn section(doc: &str, marker: &str) -> String {
    let mut out = String::new();
    let mut level = None;
    for line in doc.lines() {
        let hashes = line.chars().take_while(|&c| c == '#').count();
        if let Some(l) = level {
            if hashes > 0 && hashes <= l {
                break;
            }
            out.push_str(line);
            out.push('\n');
        } else if hashes > 0 && line.contains(marker) {
            level = Some(hashes);
        }
    }
    assert!(
        level.is_some(),
        "docs/SCENES.md has no heading containing {marker}"
    );
    out
}

/// Every (table path, key) of a serialized value.
fn walk(prefix: &str, table: &toml::Table, out: &mut Vec<(String, String)>) {
    for (k, v) in table {
        out.push((prefix.to_string(), k.clone()));
        if let toml::Value::Table(t) = v {
            let p = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            walk(&p, t, out);
        }
    }
}

fn every_protocol() -> Vec<Protocol> {
    let all = vec![
        Protocol::Hold { duration: 1.0 },
        Protocol::UniaxialStress {
            axis: 3,
            strain: 0.01,
            duration: 1.0,
        },
        Protocol::UniaxialStrain {
            axis: 3,
            strain: 0.01,
            duration: 1.0,
        },
        Protocol::SimpleShear {
            component: [1, 3],
            amount: 0.1,
            duration: 1.0,
        },
        Protocol::Table {
            times: vec![0.0, 1.0],
            f: vec![[0.0; 9]; 2],
            stress_free: vec![[1, 1]],
        },
    ];
    // A new variant fails to compile here until it is added above (and documented).
    for p in &all {
        match p {
            Protocol::Hold { .. }
            | Protocol::UniaxialStress { .. }
            | Protocol::UniaxialStrain { .. }
            | Protocol::SimpleShear { .. }
            | Protocol::Table { .. } => {}
        }
    }
    all
}

#[test]
fn docs_cover_every_key() {
    let doc = std::fs::read_to_string(root().join("docs/SCENES.md")).unwrap();
    let has = |text: &str, k: &str| text.contains(&format!("`{k}`"));

    // Every key of a scene with every optional value set, in the section of its table.
    let mut scene = Scene::default();
    scene.rve.network_file = Some("n.json".into());
    scene.solver.stop_time = Some(1.0);
    let mut keys = Vec::new();
    walk("", &toml::Table::try_from(&scene).unwrap(), &mut keys);
    assert!(keys.len() > 20);
    for (table, k) in &keys {
        if table.is_empty() {
            assert!(
                has(&doc, k),
                "docs/SCENES.md does not document the top-level key `{k}`"
            );
        } else if table != "protocol" {
            let s = section(&doc, &format!("`[{table}]`"));
            assert!(
                has(&s, k),
                "the section [{table}] of docs/SCENES.md does not document `{k}`"
            );
        }
    }
    // The enumerated string values.
    for v in ["quadratic", "linear", "ldlt_gmres", "lu"] {
        assert!(
            doc.contains(&format!("\"{v}\"")),
            "docs/SCENES.md does not mention \"{v}\""
        );
    }

    // Every key of every protocol kind, in that kind's section.
    let protocols = every_protocol();
    assert_eq!(protocols.len(), PROTOCOL_KINDS.len());
    for p in protocols {
        let t = toml::Table::try_from(&p).unwrap();
        let kind = t["kind"].as_str().unwrap().to_string();
        assert_eq!(kind, p.kind());
        assert!(PROTOCOL_KINDS.contains(&kind.as_str()));
        let s = section(&doc, &format!("kind = \"{kind}\""));
        for k in t.keys().filter(|k| *k != "kind") {
            assert!(
                has(&s, k),
                "docs/SCENES.md: protocol kind {kind} does not document `{k}`"
            );
        }
    }
    assert!(has(&section(&doc, "`[protocol]`"), "kind"));

    // Mixed control (also covered above through the scene; checked on its own type here).
    let mixed = toml::Table::try_from(MixedControlConfig::default()).unwrap();
    let s = section(&doc, "`[solver.mixed]`");
    for k in mixed.keys() {
        assert!(has(&s, k), "[solver.mixed] does not document `{k}`");
    }

    // Every registered effect has a section; the drag's parameters are documented in it.
    for spec in REGISTRY {
        section(&doc, &format!("`[effects.{}]`", spec.name));
    }
    for (name, params) in [
        (
            "drag",
            toml::Table::try_from(DragParams::default()).unwrap(),
        ),
        (
            "tether",
            toml::Table::try_from(homeostat::effects::tether::TetherParams::default()).unwrap(),
        ),
        (
            "cells",
            toml::Table::try_from(homeostat::effects::cells::CellsParams::default()).unwrap(),
        ),
    ] {
        let s = section(&doc, &format!("`[effects.{name}]`"));
        for k in params.keys() {
            assert!(has(&s, k), "[effects.{name}] does not document `{k}`");
        }
    }

    // The runner and the shipped scenes are mentioned.
    assert!(doc.contains("homeostat run"));
    for (name, _) in PRESETS {
        assert!(
            doc.contains(&format!("{name}.toml")),
            "docs/SCENES.md does not list scenes/{name}.toml"
        );
    }
}

/// A run of 1e300 s asks for more internal steps than the cap: refused when `homeostat run` reads
/// the scene, naming the key and its line, the count and the cap (it stepped for ever without a
/// word). An FMU's scene is not bounded so (its host says how long it runs).
#[test]
fn unbounded_runs_are_refused_naming_the_key_and_the_cap() {
    for (text, line, key, words) in [
        (
            "[solver]\ntime_step = 1.0\nstop_time = 1e300\n",
            3,
            "solver.stop_time",
            "asks for 1.000e300 internal steps; at most 10000000",
        ),
        (
            "[protocol]\nkind = \"hold\"\nduration = 1e300\n",
            3,
            "protocol.duration",
            "at most 10000000",
        ),
    ] {
        match Scene::from_toml_str_for_run(text, "test.toml") {
            Err(SceneError::Invalid {
                line: l,
                key: k,
                message,
                ..
            }) => {
                assert_eq!((l, k.as_str()), (line, key), "{message}");
                assert!(message.contains(words), "{message}");
            }
            other => panic!("expected an error, got {other:?}"),
        }
        Scene::from_toml_str(text, "test.toml").unwrap();
    }
    // At the cap itself the run is accepted.
    Scene::from_toml_str_for_run("[solver]\ntime_step = 1.0\nstop_time = 1e7\n", "test.toml")
        .unwrap();
}

/// A scene path that is an endless file (`/dev/zero`) or a huge one is refused after reading at
/// most 16 MiB, naming the path and the limit (it was read until memory ran out).
#[test]
fn an_endless_scene_file_is_refused_naming_the_limit() {
    let t = std::time::Instant::now();
    let err = Scene::from_file("/dev/zero").unwrap_err();
    assert!(matches!(err, SceneError::Io { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("/dev/zero") && msg.contains("larger than 16 MiB"),
        "{msg}"
    );
    assert!(t.elapsed().as_secs_f64() < 10.0);
    // A sparse file over the limit (nothing is written to disk).
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.toml");
    std::fs::File::create(&big)
        .unwrap()
        .set_len(10 << 30)
        .unwrap();
    let msg = Scene::from_file(&big).unwrap_err().to_string();
    assert!(msg.contains("big.toml") && msg.contains("16 MiB"), "{msg}");
}
