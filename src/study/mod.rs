//! What accuracy costs in time: a scene run across the values of one knob, each value on one
//! or more seeds, the error of the quantities users read against a converged reference, and
//! the cost (`homeostat study`, docs/ACCURACY.md).
//!
//! A study is planned ([`Study::plan`]) into runs, one per (value, seed): the scene's TOML text
//! with the `--set` overrides, the knob's value and the seed written in ([`knob::set_key`]),
//! validated as a scene. Each run is measured ([`measure::measure`]: P and dP/dF at the scene's
//! end, the E2 modulus of a uniaxial protocol, the homeostatic plateau and t90 with cells, wall
//! time and peak memory) and stored under the hash of its scene text, so a study resumes by
//! skipping runs already stored, and two values that make the same scene share their runs.
//! [`summarise`] reduces the runs of each value to means over the seeds, their scatter, and
//! relative errors against the reference value's means; [`report`] writes the CSV, the
//! Markdown table and the error-vs-cost plot.

pub mod displacement;
pub mod knob;
pub mod measure;
pub mod report;

use serde::{Deserialize, Serialize};

use crate::scene::Scene;
use crate::simulation::SimulationError;

pub use displacement::{displacement_profile, RadialBin};
pub use knob::{Knob, NAMED};
pub use measure::{
    homeostasis_readings, homeostatic_tension_before, measure, residual_fraction,
    small_strain_modulus, Run,
};

/// What can go wrong in a study.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A bad knob, value, override or option.
    #[error("{0}")]
    Invalid(String),
    /// A run failed.
    #[error(transparent)]
    Simulation(#[from] SimulationError),
    /// Reading or writing the study's files.
    #[error("{0}")]
    Io(String),
}

/// A study as the user asked for it.
#[derive(Clone, Debug)]
pub struct Study {
    /// The scene's TOML text.
    pub scene_text: String,
    /// Its name in messages (file name or `scenes/NAME.toml`).
    pub scene_origin: String,
    /// Overrides written into the scene before the knob (dotted key, value).
    pub set: Vec<(String, String)>,
    /// The knob varied.
    pub knob: Knob,
    /// Its values, as typed (TOML values or bare words); for [`Knob::Seeds`], seed counts.
    pub values: Vec<String>,
    /// The reference value (default: the last of `values`); run too if not among them.
    pub reference: Option<String>,
    /// Seeds (`rve.seed`, keying the network and the effects' random streams); empty: the
    /// scene's own. For [`Knob::Seeds`] a value N uses the first N (default 1…max N).
    pub seeds: Vec<u64>,
}

/// One run of a plan.
#[derive(Clone, Debug)]
pub struct PlannedRun {
    /// Index of the value in [`Plan::values`].
    pub value: usize,
    /// The seed.
    pub seed: u64,
    /// The run's scene text.
    pub scene_text: String,
    /// The parsed scene.
    pub scene: Scene,
    /// FNV-1a hash of `scene_text`: the run's name in the study directory.
    pub hash: u64,
}

impl PlannedRun {
    /// The file stem of this run in a study directory's `runs/`.
    pub fn stem(&self) -> String {
        format!("{:016x}", self.hash)
    }
}

/// A study planned into runs.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The knob's label.
    pub knob: String,
    /// The values (the reference appended if it was not among them).
    pub values: Vec<String>,
    /// Index of the reference in `values`.
    pub reference: usize,
    /// Runs per value (a value's runs, in seed order).
    pub runs: Vec<PlannedRun>,
}

/// 64-bit FNV-1a: a stable name for a run's scene text (std's hasher may change between
/// Rust versions, which would orphan stored runs).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

impl Study {
    /// Plans the study: every run's scene written and validated (an invalid value is an error
    /// naming it and the scene's problem, before anything runs).
    pub fn plan(&self) -> Result<Plan, StudyError> {
        if self.values.is_empty() {
            return Err(StudyError::Invalid(
                "give at least one value (--values)".into(),
            ));
        }
        let mut values = self.values.clone();
        let reference_value = self
            .reference
            .clone()
            .unwrap_or_else(|| values[values.len() - 1].clone());
        let reference = match values.iter().position(|v| *v == reference_value) {
            Some(i) => i,
            None => {
                values.push(reference_value);
                values.len() - 1
            }
        };
        let mut base = self.scene_text.clone();
        for (key, value) in &self.set {
            base = Knob::parse(key)?.apply(&base, value)?;
        }
        let seed_key = vec!["rve".to_string(), "seed".to_string()];
        let mut runs = Vec::new();
        for (i, v) in values.iter().enumerate() {
            let (text, seeds) = match &self.knob {
                Knob::Keys(_) => (self.knob.apply(&base, v)?, self.seeds.clone()),
                Knob::Seeds => {
                    let n: usize = v.trim().parse().ok().filter(|n| *n >= 1).ok_or_else(|| {
                        StudyError::Invalid(format!("seeds: {v:?} is not a count of seeds ≥ 1"))
                    })?;
                    let seeds: Vec<u64> = if self.seeds.is_empty() {
                        (1..=n as u64).collect()
                    } else if n <= self.seeds.len() {
                        self.seeds[..n].to_vec()
                    } else {
                        return Err(StudyError::Invalid(format!(
                            "seeds: the value {n} needs {n} seeds, --seeds gives {}",
                            self.seeds.len()
                        )));
                    };
                    (base.clone(), seeds)
                }
            };
            let seeds: Vec<Option<u64>> = if seeds.is_empty() {
                vec![None]
            } else {
                seeds.into_iter().map(Some).collect()
            };
            for seed in seeds {
                let text = match seed {
                    Some(s) => knob::set_key(&text, &seed_key, &s.to_string())?,
                    None => text.clone(),
                };
                let scene = Scene::from_toml_str(&text, &self.scene_origin).map_err(|e| {
                    StudyError::Invalid(format!("{} = {v}: {e}", self.knob.label()))
                })?;
                runs.push(PlannedRun {
                    value: i,
                    seed: scene.rve.seed,
                    hash: fnv1a(text.as_bytes()),
                    scene_text: text,
                    scene,
                });
            }
        }
        Ok(Plan {
            knob: self.knob.label(),
            values,
            reference,
            runs,
        })
    }
}

/// Mean and sample standard deviation (NaN for one sample) of scalars.
pub fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, if x.len() > 1 { var.sqrt() } else { f64::NAN })
}

/// Mean of vectors and their relative scatter √(Σ‖xₛ − x̄‖²/(n − 1)) / ‖x̄‖ (NaN for one).
fn mean_scatter(xs: &[&[f64]]) -> (Vec<f64>, f64) {
    let n = xs.len();
    let mut mean = vec![0.0; xs[0].len()];
    for x in xs {
        for (m, v) in mean.iter_mut().zip(x.iter()) {
            *m += v / n as f64;
        }
    }
    let norm = mean.iter().map(|v| v * v).sum::<f64>().sqrt();
    let ss: f64 = xs
        .iter()
        .map(|x| {
            x.iter()
                .zip(&mean)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
        })
        .sum();
    let scatter = if n > 1 {
        (ss / (n - 1) as f64).sqrt() / norm
    } else {
        f64::NAN
    };
    (mean, scatter)
}

fn rel_vec(a: &[f64], b: &[f64]) -> f64 {
    let d = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    d / b.iter().map(|y| y * y).sum::<f64>().sqrt()
}

/// Mean and scatter of one scalar read (P component, modulus, …): (mean, std over seeds).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Mean over the seeds.
    pub mean: f64,
    /// Sample standard deviation over the seeds (NaN for one seed).
    pub std: f64,
}

/// One value of a study, reduced over its seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// The knob's value.
    pub value: String,
    /// Whether it is the reference.
    pub reference: bool,
    /// Runs (seeds) that succeeded: the means are over these.
    pub seeds: usize,
    /// Runs that failed (e.g. a network the generator cannot build at this size and seed).
    pub failed: usize,
    /// Cost of the value (s): the mean wall time of one run (network and solve) — for the
    /// `seeds` knob, the sum over its seeds, since the value is the number of runs.
    pub cost_seconds: f64,
    /// Mean wall time of generating or reading a network (s).
    pub network_seconds: f64,
    /// Mean wall time of a solve (s).
    pub solve_seconds: f64,
    /// Mean CPU time of a run's process (s, all threads; summed for the `seeds` knob).
    pub cpu_seconds: Option<f64>,
    /// Largest peak resident memory of its runs (MB).
    pub peak_rss_mb: Option<f64>,
    /// Mean degrees of freedom.
    pub dofs: f64,
    /// Mean Newton iterations of a run.
    pub newton_iterations: f64,
    /// ‖P̄ − P̄_ref‖/‖P̄_ref‖ (Frobenius; means over the seeds).
    pub p_error: f64,
    /// ‖C̄ − C̄_ref‖/‖C̄_ref‖ of the tangent C = dP/dF.
    pub tangent_error: f64,
    /// |Ē₂ − Ē₂,ref|/|Ē₂,ref| of the small-strain modulus (uniaxial protocols).
    pub e2_error: Option<f64>,
    /// Relative error of the cells' plateau.
    pub plateau_error: Option<f64>,
    /// Relative error of t90.
    pub t90_error: Option<f64>,
    /// |R̄ − R̄_ref| of the residual fraction R = p(end)/p_h of a disrupted run: absolute, since
    /// R is already relative to p_h (and may be near 0).
    pub residual_error: Option<f64>,
    /// Relative scatter of P over the seeds: √(Σ‖Pₛ − P̄‖²/(n − 1)) / ‖P̄‖ (NaN for one seed).
    pub p_scatter: f64,
    /// The same for the tangent.
    pub tangent_scatter: f64,
    /// The protocol's driven component P_ij (Pa): the loaded axis or the sheared pair.
    pub p_driven: Option<Spread>,
    /// The tangent's driven entry dP_ij/dF_ij (Pa).
    pub c_driven: Option<Spread>,
    /// E2 modulus (Pa).
    pub e2: Option<Spread>,
    /// Plateau (Pa).
    pub plateau: Option<Spread>,
    /// t90 (s).
    pub t90: Option<Spread>,
    /// Residual fraction p(end)/p_h (1).
    pub residual: Option<Spread>,
}

fn spread(xs: Option<Vec<f64>>) -> Option<Spread> {
    xs.filter(|v| !v.is_empty()).map(|v| {
        let (mean, std) = mean_std(&v);
        Spread { mean, std }
    })
}

/// Reduces the runs of each value (`runs[k]` belongs to `plan.runs[k]`; `None`: it failed) to a
/// [`Point`]; values without a successful run are left out. An error if the reference has none.
pub fn summarise(
    plan: &Plan,
    runs: &[Option<Run>],
    seeds_knob: bool,
) -> Result<Vec<Point>, StudyError> {
    let driven = plan
        .runs
        .first()
        .and_then(|r| crate::simulation::driven_component(&r.scene.protocol));
    let of = |i: usize| -> Vec<&Run> {
        plan.runs
            .iter()
            .zip(runs)
            .filter(|(p, _)| p.value == i)
            .filter_map(|(_, r)| r.as_ref())
            .collect()
    };
    let failed = |i: usize| {
        plan.runs
            .iter()
            .zip(runs)
            .filter(|(p, r)| p.value == i && r.is_none())
            .count()
    };
    let all = |rs: &[&Run], f: &dyn Fn(&Run) -> Option<f64>| -> Option<Vec<f64>> {
        rs.iter().map(|r| f(r)).collect()
    };
    let reduce = |rs: &[&Run]| {
        let ps: Vec<&[f64]> = rs.iter().map(|r| &r.p[..]).collect();
        let cs: Vec<&[f64]> = rs.iter().map(|r| &r.tangent[..]).collect();
        (mean_scatter(&ps), mean_scatter(&cs))
    };
    let reference = of(plan.reference);
    if reference.is_empty() {
        return Err(StudyError::Invalid(format!(
            "every run of the reference {} = {} failed: no errors can be measured",
            plan.knob, plan.values[plan.reference]
        )));
    }
    let ((p_ref, _), (c_ref, _)) = reduce(&reference);
    let scalar_ref = |f: &dyn Fn(&Run) -> Option<f64>| spread(all(&reference, f)).map(|s| s.mean);
    let e2_ref = scalar_ref(&|r| r.e2_modulus);
    let plateau_ref = scalar_ref(&|r| r.plateau);
    let t90_ref = scalar_ref(&|r| r.t90);
    let residual_ref = scalar_ref(&|r| r.residual_fraction);
    let rel = |a: Option<Spread>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => Some((a.mean - b).abs() / b.abs()),
        _ => None,
    };
    Ok((0..plan.values.len())
        .filter(|i| !of(*i).is_empty())
        .map(|i| {
            let rs = of(i);
            let n = rs.len() as f64;
            let ((p, p_scatter), (c, tangent_scatter)) = reduce(&rs);
            let wall: f64 = rs.iter().map(|r| r.network_seconds + r.solve_seconds).sum();
            let e2 = spread(all(&rs, &|r| r.e2_modulus));
            let plateau = spread(all(&rs, &|r| r.plateau));
            let t90 = spread(all(&rs, &|r| r.t90));
            let residual = spread(all(&rs, &|r| r.residual_fraction));

            Point {
                value: plan.values[i].clone(),
                reference: i == plan.reference,
                seeds: rs.len(),
                failed: failed(i),
                cost_seconds: if seeds_knob { wall } else { wall / n },
                network_seconds: rs.iter().map(|r| r.network_seconds).sum::<f64>() / n,
                solve_seconds: rs.iter().map(|r| r.solve_seconds).sum::<f64>() / n,
                cpu_seconds: all(&rs, &|r| r.cpu_seconds)
                    .map(|v| v.iter().sum::<f64>() / if seeds_knob { 1.0 } else { n }),
                peak_rss_mb: rs.iter().filter_map(|r| r.peak_rss_mb).reduce(f64::max),
                dofs: rs.iter().map(|r| r.dofs as f64).sum::<f64>() / n,
                newton_iterations: rs.iter().map(|r| r.newton_iterations as f64).sum::<f64>() / n,
                p_error: rel_vec(&p, &p_ref),
                tangent_error: rel_vec(&c, &c_ref),
                e2_error: rel(e2, e2_ref),
                plateau_error: rel(plateau, plateau_ref),
                t90_error: rel(t90, t90_ref),
                residual_error: match (residual, residual_ref) {
                    (Some(a), Some(b)) => Some((a.mean - b).abs()),
                    _ => None,
                },
                p_scatter,
                tangent_scatter,
                p_driven: driven
                    .and_then(|(a, b)| spread(Some(rs.iter().map(|r| r.p[3 * a + b]).collect()))),
                c_driven: driven.and_then(|(a, b)| {
                    let k = 3 * a + b;
                    spread(Some(rs.iter().map(|r| r.tangent[9 * k + k]).collect()))
                }),
                e2,
                plateau,
                t90,
                residual,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scatter_of_known_samples() {
        let a = [1.0, 0.0];
        let b = [3.0, 0.0];
        let (m, s) = mean_scatter(&[&a, &b]);
        assert_eq!(m, vec![2.0, 0.0]);
        // Sample std of {1, 3} is √2, over |mean| 2.
        assert!((s - 2f64.sqrt() / 2.0).abs() < 1e-15);
        assert!(mean_scatter(&[&a]).1.is_nan());
    }

    #[test]
    fn hash_is_fnv1a() {
        // Published FNV-1a 64 test vectors.
        assert_eq!(fnv1a(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a(b"a"), 0xaf63dc4c8601ec8c);
    }

    #[test]
    fn plan_writes_value_and_seed_and_appends_the_reference() {
        let study = Study {
            scene_text: "[rve]\nedge_length = 40.0\n".into(),
            scene_origin: "test.toml".into(),
            set: vec![("solver.time_step".into(), "0.5".into())],
            knob: Knob::parse("edge").unwrap(),
            values: vec!["30".into(), "35".into()],
            reference: Some("50".into()),
            seeds: vec![1, 2],
        };
        let plan = study.plan().unwrap();
        assert_eq!(plan.values, ["30", "35", "50"]);
        assert_eq!(plan.reference, 2);
        assert_eq!(plan.runs.len(), 6);
        let r = &plan.runs[3];
        assert_eq!((r.value, r.seed), (1, 2));
        assert_eq!(r.scene.rve.edge_length, 35.0);
        assert_eq!(r.scene.solver.time_step, 0.5);
        let bad = Study {
            values: vec!["-1".into()],
            ..study.clone()
        };
        let e = bad.plan().unwrap_err().to_string();
        assert!(
            e.contains("rve.edge_length = -1") && e.contains("edge_length"),
            "{e}"
        );
        let seeds = Study {
            knob: Knob::Seeds,
            values: vec!["1".into(), "3".into()],
            reference: None,
            seeds: vec![],
            ..study
        };
        let plan = seeds.plan().unwrap();
        assert_eq!(plan.runs.len(), 4);
        // The first seed's run is the same scene under both values: one stored run.
        assert_eq!(plan.runs[0].hash, plan.runs[1].hash);
    }
}
