//! The periodic RVE as the FMU's material point (`model = "rve"`, the default).
//!
//! The material point is a [`Simulation`] of a scene: the scene supplies the fibers, the
//! enabled effects and the solver settings; the FMU parameters set the RVE (edge length,
//! concentration, seed, elements per fiber, or a network file), the internal time step, the
//! Newton tolerances and any effect parameter the host sets (`<effect>.<key>`, for an effect the
//! scene enables); the host supplies F (the scene's protocol is not used). Scenes are looked up
//! as `resources/scenes/NAME.toml`, then among the presets compiled in
//! ([`crate::scene::PRESETS`]), or read from a path. A generated network that the FMU ships
//! pre-generated (`resources/networks/`, see [`shipped_network_name`]) is read instead of
//! generated — the same network, bit for bit, without the generation time.
//!
//! Semantics of a communication step [t, t + h] with input F: F changes at t (a step change,
//! as the FMI contract says) and is held over the step. The first internal time step takes the
//! network from the previous F to the new one (affine predictor plus the overdamped relaxation
//! of docs/MODEL.md §4), the following ones hold F. Internal steps are at most
//! `internal_time_step` long; each one is transactional, so an incomplete communication step
//! reports the last converged internal time. The tangent reported is the consistent algorithmic
//! tangent dP/dF of the communication step (effects included): chained through its internal
//! steps, see [`Simulation::tangent`].
//!
//! The tangent costs a factorisation per internal step, and most hosts never ask for it (a
//! co-simulation master that only reads P). So it is computed when first asked for: until a host
//! calls `fmi2GetDirectionalDerivative`, a step keeps the state it started from and, on request,
//! replays itself from there with the chain on — the replay is bitwise the step already taken
//! (the random streams are keyed by the converged step clock), which is checked, so the tangent is
//! exactly the one an eager step would have reported. After the first request every step chains
//! at once (an FE² host asks at every iterate; replaying would double its cost).
//!
//! State: a snapshot is the simulation's one [`RveState`] with the outputs of the last step (P,
//! the energy density and the interval's tangent — or, not yet computed, the start state and
//! input of the step that defines it — which depends on the step's path and so is not a function
//! of the state alone); its bytes are the state's encoding (the same as a checkpoint's) followed
//! by those outputs.

use std::any::Any;
use std::path::PathBuf;
use std::sync::Arc;

use nalgebra::Matrix3;

use super::{
    MaterialPoint, ModelError, ModelParamSpec, ModelParameters, ModelSnapshot, ParamStart,
    ParamValue, StepInfo, Tangent,
};
use crate::model::RveGeometry;
use crate::network::Network;
use crate::scene::{Scene, PRESETS};
use crate::simulation::{scene_dir, scene_network, Simulation, SimulationError};
use crate::state::RveState;

pub use crate::effects::drag::WATER_VISCOSITY;

/// Registry entry: `model = "rve"`.
pub const SPEC: super::ModelSpec = super::ModelSpec {
    name: "rve",
    summary: "periodic collagen RVE (the default)",
    parameters: &[
        ModelParamSpec {
            name: "scene",
            start: ParamStart::String("default"),
            unit: None,
            description: "Scene: preset name (resources/scenes/NAME.toml) or path to a scene file (relative to resources/)",
        },
        ModelParamSpec {
            name: "network_file",
            start: ParamStart::String(""),
            unit: None,
            description: "Network file to load instead of generating one (relative to resources/); empty: generate",
        },
        ModelParamSpec {
            name: "edge_length",
            start: ParamStart::Real(100.0),
            unit: Some("um"),
            description: "Edge length of the cubic RVE",
        },
        ModelParamSpec {
            name: "concentration",
            start: ParamStart::Real(1.5),
            unit: Some("mg/ml"),
            description: "Collagen concentration (paper Eq. 1)",
        },
        ModelParamSpec {
            name: "internal_time_step",
            start: ParamStart::Real(0.5),
            unit: Some("s"),
            description: "Internal time step of the RVE",
        },
        ModelParamSpec {
            name: "residual_tolerance",
            start: ParamStart::Real(1e-8),
            unit: Some("pN"),
            description: "Newton tolerance on the residual force (absolute)",
        },
        ModelParamSpec {
            name: "increment_tolerance",
            start: ParamStart::Real(1e-10),
            unit: Some("um"),
            description: "Newton tolerance on the displacement increment (absolute)",
        },
        ModelParamSpec {
            name: "seed",
            start: ParamStart::Integer(1),
            unit: None,
            description: "Seed of the random streams (network generation, stochastic effects)",
        },
        ModelParamSpec {
            name: "elements_per_fiber",
            start: ParamStart::Integer(1),
            unit: None,
            description: "Beam elements per fiber (3-node Simo-Reissner elements)",
        },
    ],
    build,
};

/// File name of a pre-generated network in `resources/networks/` for a cube of `edge` µm at
/// `concentration` mg/ml with generator seed `seed`, e.g. `cube_100um_1.5mgml_seed1.json`.
pub fn shipped_network_name(edge: f64, concentration: f64, seed: u64) -> String {
    format!("cube_{edge}um_{concentration}mgml_seed{seed}.json")
}

fn invalid(name: &str, reason: impl Into<String>) -> ModelError {
    ModelError::InvalidParameter {
        name: name.into(),
        reason: reason.into(),
    }
}

/// The scene the `scene` parameter names: `resources/scenes/NAME.toml`, a compiled-in preset, or
/// a scene file path (relative to the resource directory). Returns the scene and the
/// directory its relative paths resolve against.
pub fn resolve_scene(p: &ModelParameters) -> Result<(Scene, Option<PathBuf>), ModelError> {
    let name = p.string("scene")?.trim();
    if name.is_empty() {
        return Err(invalid("scene", "empty"));
    }
    let looks_like_path = name.ends_with(".toml") || name.contains('/');
    if !looks_like_path {
        if let Some(dir) = &p.resource_dir {
            let file = dir.join("scenes").join(format!("{name}.toml"));
            if file.is_file() {
                let scene = Scene::from_file(&file).map_err(|e| invalid("scene", e.to_string()))?;
                return Ok((scene, Some(dir.clone())));
            }
        }
        return match Scene::preset(name) {
            Some(scene) => Ok((scene, p.resource_dir.clone())),
            None => {
                let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
                Err(invalid(
                    "scene",
                    format!(
                        "no scene preset '{name}' (presets: {}; or give a path to a .toml file)",
                        names.join(", ")
                    ),
                ))
            }
        };
    }
    let file = p.resolve_path("scene", std::path::Path::new(name))?;
    let scene = Scene::from_file(&file).map_err(|e| invalid("scene", e.to_string()))?;
    Ok((scene, Some(scene_dir(&file))))
}

/// The scene a material point runs for the FMU parameters `p`: the scene `p` names (see
/// [`resolve_scene`]) with the RVE and solver settings of the FMU parameters and the effect
/// parameters the host set; and the directory its relative paths resolve against.
pub fn scene_for(p: &ModelParameters) -> Result<(Scene, Option<PathBuf>), ModelError> {
    let (mut scene, base_dir) = resolve_scene(p)?;
    scene.rve.edge_length = p.positive("edge_length", "µm")?;
    scene.rve.concentration = p.positive("concentration", "mg/ml")?;
    let seed = p.integer("seed")?;
    if seed < 0 {
        return Err(invalid("seed", format!("{seed}: must be ≥ 0")));
    }
    scene.rve.seed = seed as u64;
    let elements = p.integer("elements_per_fiber")?;
    if elements < 1 {
        return Err(invalid(
            "elements_per_fiber",
            format!("{elements}: must be ≥ 1"),
        ));
    }
    scene.rve.elements_per_fiber = elements as usize;
    scene.solver.time_step = p.positive("internal_time_step", "s")?;
    scene.solver.residual_tolerance = p.positive("residual_tolerance", "pN")?;
    scene.solver.increment_tolerance = p.positive("increment_tolerance", "µm")?;
    for spec in crate::effects::REGISTRY {
        for param in spec.parameters {
            let name = format!("{}.{}", spec.name, param.key);
            if !p.was_set(&name) {
                continue;
            }
            let Some(table) = scene.effects.get_mut(spec.name) else {
                return Err(invalid(
                    &name,
                    format!("the scene does not enable the effect '{}': enable [effects.{}] in the scene, or choose a scene that does", spec.name, spec.name),
                ));
            };
            let value = match p.get(&name) {
                Some(ParamValue::Real(x)) => toml::Value::Float(*x),
                Some(ParamValue::Integer(x)) => toml::Value::Integer(i64::from(*x)),
                Some(ParamValue::Boolean(x)) => toml::Value::Boolean(*x),
                Some(ParamValue::String(x)) => toml::Value::String(x.clone()),
                None => continue,
            };
            table.insert(param.key.to_string(), value);
        }
    }
    // The effects' tables are checked as the scene file's are.
    scene
        .validate()
        .map_err(|e| invalid("scene", e.to_string()))?;
    Ok((scene, base_dir))
}

/// The RVE material point: the simulation, and the outputs of the last step.
pub struct RveMaterialPoint {
    sim: Simulation,
    stress: Matrix3<f64>,
    energy: f64,
    tangent: TangentCache,
    /// Whether a host has asked for the tangent: from then on steps chain it as they go.
    tangent_wanted: bool,
    /// The RVE's fingerprint, computed once: hashing the model costs milliseconds at 100 µm,
    /// and an FE² host saves and restores the state on every macroscopic Newton iterate.
    fingerprint: u64,
}

/// The tangent of the last communication step, or what defines it until it is asked for.
#[derive(Clone, Debug, PartialEq)]
enum TangentCache {
    /// Computed (Pa; boxed: 648 bytes against the others' few).
    Known(Box<Tangent>),
    /// That of one internal step of this length (s) from the current state with F held: the
    /// reference state's, before any communication step.
    OfAStep(f64),
    /// The static tangent at the current state (quasi-static scenes: no memory, no path).
    AtState,
    /// The communication step `(f, h)` taken from `start`: replayed with the chain on.
    Replay {
        start: Box<RveState>,
        f: Matrix3<f64>,
        h: f64,
    },
}

/// A snapshot of the RVE material point (see the module documentation).
#[derive(Debug)]
struct RveSnapshot {
    state: RveState,
    stress: Matrix3<f64>,
    energy: f64,
    tangent: TangentCache,
    /// The state's encoding needs the RVE's fingerprint and effect names.
    fingerprint: u64,
    names: Vec<&'static str>,
}

/// Magic and version of the material point's bytes (state encoding + outputs).
const SNAPSHOT_MAGIC: &[u8; 8] = b"HSTRVE04";

/// Tags of [`TangentCache`] in the snapshot bytes.
const TANGENT_KNOWN: u64 = 0;
const TANGENT_OF_A_STEP: u64 = 1;
const TANGENT_AT_STATE: u64 = 2;
const TANGENT_REPLAY: u64 = 3;

fn put_f64s<'a>(out: &mut Vec<u8>, values: impl IntoIterator<Item = &'a f64>) {
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// A length-prefixed state encoding.
fn put_state(out: &mut Vec<u8>, state: &[u8]) {
    out.extend_from_slice(&(state.len() as u64).to_le_bytes());
    out.extend_from_slice(state);
}

/// Reads the snapshot bytes in order; every read is bounds-checked.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or("truncated")?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn u64(&mut self) -> Result<u64, String> {
        let b = self.take(8)?;
        Ok(u64::from_le_bytes(b.try_into().map_err(|_| "truncated")?))
    }

    /// `n` finite values.
    fn f64s(&mut self, n: usize) -> Result<Vec<f64>, String> {
        let values: Vec<f64> = self
            .take(8 * n)?
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
            .collect();
        if values.iter().any(|v| !v.is_finite()) {
            return Err("non-finite outputs".into());
        }
        Ok(values)
    }

    /// A length-prefixed state encoding.
    fn state(&mut self) -> Result<&'a [u8], String> {
        let n = usize::try_from(self.u64()?).map_err(|_| "truncated")?;
        self.take(n)
    }
}

impl ModelSnapshot for RveSnapshot {
    fn encode(&self) -> Result<Vec<u8>, String> {
        let state = self.state.encode(self.fingerprint, &self.names)?;
        let mut out = Vec::with_capacity(32 + state.len() + 8 * 91);
        out.extend_from_slice(SNAPSHOT_MAGIC);
        put_state(&mut out, &state);
        put_f64s(&mut out, self.stress.iter().chain([&self.energy]));
        match &self.tangent {
            TangentCache::Known(a) => {
                out.extend_from_slice(&TANGENT_KNOWN.to_le_bytes());
                put_f64s(&mut out, a.iter());
            }
            TangentCache::OfAStep(dt) => {
                out.extend_from_slice(&TANGENT_OF_A_STEP.to_le_bytes());
                put_f64s(&mut out, [dt]);
            }
            TangentCache::AtState => out.extend_from_slice(&TANGENT_AT_STATE.to_le_bytes()),
            TangentCache::Replay { start, f, h } => {
                out.extend_from_slice(&TANGENT_REPLAY.to_le_bytes());
                put_f64s(&mut out, f.iter().chain([h]));
                put_state(&mut out, &start.encode(self.fingerprint, &self.names)?);
            }
        }
        Ok(out)
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

impl RveMaterialPoint {
    /// Builds the material point from the FMU parameters (see the module documentation).
    pub fn from_parameters(p: &ModelParameters) -> Result<Self, ModelError> {
        let (scene, base_dir) = scene_for(p)?;
        let network_file = p.string("network_file")?.trim();
        let network = if !network_file.is_empty() {
            let full = p.resolve_path("network_file", std::path::Path::new(network_file))?;
            Network::read_json(&full).map_err(|e| invalid("network_file", e.to_string()))?
        } else {
            let shipped = p
                .resource_dir
                .as_ref()
                .map(|d| {
                    d.join("networks").join(shipped_network_name(
                        scene.rve.edge_length,
                        scene.rve.concentration,
                        scene.rve.seed,
                    ))
                })
                // A shipped network was annealed with the default stopping rule.
                .filter(|f| {
                    f.is_file() && scene.rve.network_file.is_none() && scene.rve.default_annealing()
                });
            match shipped {
                Some(file) => {
                    Network::read_json(&file).map_err(|e| invalid("network_file", e.to_string()))?
                }
                None => {
                    let dir = base_dir.unwrap_or_else(|| PathBuf::from("."));
                    scene_network(&scene, &dir, None)
                        .map_err(|e| invalid("edge_length/concentration", e.to_string()))?
                }
            }
        };
        let sim = Simulation::new(scene, &RveGeometry::from_network(&network))
            .map_err(|e| invalid("scene", e.to_string()))?;
        Self::new(sim)
    }

    /// Wraps a simulation (its current state becomes the initial state).
    pub fn new(mut sim: Simulation) -> Result<Self, ModelError> {
        // The host's Newton iteration needs the derivative of the whole communication step.
        sim.chain_interval_tangents(true);
        let bad = |e: SimulationError| ModelError::InvalidState(e.to_string());
        let stress = sim.stress().map_err(bad)?;
        let energy = sim.energy_density().map_err(bad)?;
        // At the reference state there is no last step: the tangent reported is that of the
        // first internal step (F held at I over `internal_time_step`), the derivative a host's
        // first communication step of that length will have.
        let tangent = TangentCache::OfAStep(sim.scene.solver.time_step);
        let fingerprint = sim.solver.rve.model.fingerprint();
        Ok(Self {
            sim,
            stress,
            energy,
            tangent,
            tangent_wanted: false,
            fingerprint,
        })
    }

    /// The underlying simulation (scene, state, RVE).
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    /// P, W and the tangent (or its recipe) of the step just taken from `start` with `(f, h)`.
    fn refresh_outputs(
        &mut self,
        start: Option<RveState>,
        f: &Matrix3<f64>,
        h: f64,
    ) -> Result<(), String> {
        self.stress = self.sim.stress().map_err(|e| e.to_string())?;
        self.energy = self.sim.energy_density().map_err(|e| e.to_string())?;
        self.tangent = match start {
            None => TangentCache::Known(Box::new(self.sim.tangent().map_err(|e| e.to_string())?)),
            Some(_) if self.sim.solver.rve.is_quasi_static() => TangentCache::AtState,
            Some(start) => TangentCache::Replay {
                start: Box::new(start),
                f: *f,
                h,
            },
        };
        Ok(())
    }

    /// Computes the tangent the cache describes.
    fn compute_tangent(&mut self) -> Result<Tangent, String> {
        match self.tangent.clone() {
            TangentCache::Known(a) => Ok(*a),
            TangentCache::OfAStep(dt) => self
                .sim
                .solver
                .tangent_of_a_step(dt)
                .map_err(|e| e.to_string()),
            TangentCache::AtState => self.sim.tangent().map_err(|e| e.to_string()),
            TangentCache::Replay { start, f, h } => {
                let reached = self.sim.solver.state.clone();
                self.sim.install(*start);
                self.sim.chain_interval_tangents(true);
                // An incomplete step replays to the same failure: its tangent is that of the
                // state it reached, as an eager step's would be.
                let _ = self.sim.advance_under(&f, h);
                let tangent = self.sim.tangent().map_err(|e| e.to_string());
                let same = self.sim.solver.state.same_configuration(&reached);
                self.sim.install(reached);
                if !same {
                    return Err(
                        "the replay of the last step to compute its tangent did not reproduce it"
                            .into(),
                    );
                }
                tangent
            }
        }
    }
}

impl MaterialPoint for RveMaterialPoint {
    fn do_step(&mut self, f: &Matrix3<f64>, t: f64, h: f64) -> Result<StepInfo, ModelError> {
        if !(h.is_finite() && h > 0.0) {
            return Err(ModelError::InvalidInput(format!(
                "communication step size must be positive, got {h}"
            )));
        }
        // The FMU's time is the host's; the simulation keeps its own internal clock.
        let t_start = self.sim.time();
        let steps_before = self.sim.step_index();
        let start = (!self.tangent_wanted).then(|| self.sim.solver.state.clone());
        self.sim.chain_interval_tangents(self.tangent_wanted);
        match self.sim.advance_under(f, h) {
            Ok(r) => {
                self.refresh_outputs(start, f, h)
                    .map_err(|e| ModelError::StepIncomplete {
                        reached: t + h,
                        reason: e,
                    })?;
                Ok(StepInfo {
                    newton_iterations: r.newton_iterations as u32,
                    step_cuts: r.step_cuts as u32,
                    internal_steps: r.steps as u32,
                })
            }
            Err(e) => {
                let reached = t + (self.sim.time() - t_start);
                if self.sim.step_index() > steps_before {
                    if let Err(e2) = self.refresh_outputs(start, f, h) {
                        return Err(ModelError::InvalidState(e2));
                    }
                }
                match e {
                    SimulationError::Invalid(m) => Err(ModelError::InvalidInput(m)),
                    other => Err(ModelError::StepIncomplete {
                        reached,
                        reason: other.to_string(),
                    }),
                }
            }
        }
    }

    fn stress_pk1(&self) -> Matrix3<f64> {
        self.stress
    }

    fn stress_cauchy(&self) -> Matrix3<f64> {
        let f = self.sim.solver.state.f;
        self.stress * f.transpose() / f.determinant()
    }

    fn energy_density(&self) -> f64 {
        self.energy
    }

    fn tangent(&mut self) -> Result<Tangent, ModelError> {
        self.tangent_wanted = true;
        let a = self.compute_tangent().map_err(ModelError::InvalidState)?;
        self.tangent = TangentCache::Known(Box::new(a));
        Ok(a)
    }

    fn outputs(&self) -> Vec<(String, f64)> {
        self.sim.effect_outputs()
    }

    fn snapshot(&self) -> Arc<dyn ModelSnapshot> {
        let rve = &self.sim.solver.rve;
        Arc::new(RveSnapshot {
            state: self.sim.solver.state.clone(),
            stress: self.stress,
            energy: self.energy,
            tangent: self.tangent.clone(),
            fingerprint: self.fingerprint,
            names: rve.effect_names(),
        })
    }

    fn restore(&mut self, snapshot: &dyn ModelSnapshot) -> Result<(), ModelError> {
        let s = snapshot
            .as_any()
            .downcast_ref::<RveSnapshot>()
            .ok_or_else(|| ModelError::InvalidState("not an RVE state".into()))?;
        let rve = &self.sim.solver.rve;
        if s.fingerprint != self.fingerprint || s.names != rve.effect_names() {
            return Err(ModelError::InvalidState(
                "the state was taken on a different RVE (network, discretisation or effects)"
                    .into(),
            ));
        }
        self.sim.install(s.state.clone());
        self.stress = s.stress;
        self.energy = s.energy;
        self.tangent = s.tangent.clone();
        Ok(())
    }

    fn decode(&self, bytes: &[u8]) -> Result<Arc<dyn ModelSnapshot>, ModelError> {
        let bad = |why: String| ModelError::InvalidState(format!("RVE state bytes: {why}"));
        if bytes.len() < 16 || &bytes[..8] != SNAPSHOT_MAGIC {
            return Err(bad(format!(
                "wrong magic or version (expected {})",
                String::from_utf8_lossy(SNAPSHOT_MAGIC)
            )));
        }
        let rve = &self.sim.solver.rve;
        let decode_state = |b: &[u8]| rve.decode_state(b).map_err(|e| bad(e.to_string()));
        let mut r = Reader {
            bytes: &bytes[8..],
            at: 0,
        };
        let state = decode_state(r.state().map_err(bad)?)?;
        let values = r.f64s(10).map_err(bad)?;
        let tangent = match r.u64().map_err(bad)? {
            TANGENT_KNOWN => TangentCache::Known(Box::new(Tangent::from_column_slice(
                &r.f64s(81).map_err(bad)?,
            ))),
            TANGENT_OF_A_STEP => {
                let dt = r.f64s(1).map_err(bad)?[0];
                if !(dt >= 0.0) {
                    return Err(bad(format!("tangent step length {dt} s")));
                }
                TangentCache::OfAStep(dt)
            }
            TANGENT_AT_STATE => TangentCache::AtState,
            TANGENT_REPLAY => {
                let v = r.f64s(10).map_err(bad)?;
                let (f, h) = (Matrix3::from_column_slice(&v[..9]), v[9]);
                crate::model::check_deformation_gradient(&f).map_err(|e| bad(e.to_string()))?;
                if !(h > 0.0) {
                    return Err(bad(format!("replayed step length {h} s")));
                }
                let start = Box::new(decode_state(r.state().map_err(bad)?)?);
                TangentCache::Replay { start, f, h }
            }
            tag => return Err(bad(format!("unknown tangent tag {tag}"))),
        };
        if r.at != r.bytes.len() {
            return Err(bad(format!("{} bytes after the end", r.bytes.len() - r.at)));
        }
        Ok(Arc::new(RveSnapshot {
            state,
            stress: Matrix3::from_column_slice(&values[..9]),
            energy: values[9],
            tangent,
            fingerprint: self.fingerprint,
            names: rve.effect_names(),
        }))
    }
}

/// The factory registered with the FMU (see [`super::MODELS`]).
pub fn build(p: &ModelParameters) -> Result<Box<dyn MaterialPoint>, ModelError> {
    Ok(Box::new(RveMaterialPoint::from_parameters(p)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_resolve_in_the_resource_dir_and_unknown_ones_are_named() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("scenes")).unwrap();
        std::fs::write(
            dir.path().join("scenes/gel.toml"),
            "[solver]\ntime_step = 0.25\n",
        )
        .unwrap();
        let mut p = ModelParameters::start("rve", Some(dir.path().to_path_buf()));
        p.set("scene", ParamValue::String("gel".into()));
        assert_eq!(resolve_scene(&p).unwrap().0.solver.time_step, 0.25);
        p.set("scene", ParamValue::String("scenes/gel.toml".into()));
        assert_eq!(resolve_scene(&p).unwrap().0.solver.time_step, 0.25);
        p.set("scene", ParamValue::String("no-such-scene".into()));
        match build(&p) {
            Err(ModelError::InvalidParameter { name, reason }) => {
                assert_eq!(name, "scene");
                assert!(reason.contains("default"), "{reason}");
            }
            Err(e) => panic!("wrong error: {e}"),
            Ok(_) => panic!("an unknown scene was accepted"),
        }
        p.resource_dir = None;
        p.set("scene", ParamValue::String("scenes/gel.toml".into()));
        assert!(resolve_scene(&p).is_err());
    }

    #[test]
    fn an_effect_parameter_needs_a_scene_that_enables_the_effect() {
        let mut p = ModelParameters::start("rve", None);
        p.set("scene", ParamValue::String("quasi_static".into()));
        p.set("drag.viscosity", ParamValue::Real(1e-3));
        match scene_for(&p) {
            Err(ModelError::InvalidParameter { name, reason }) => {
                assert_eq!(name, "drag.viscosity");
                assert!(reason.contains("does not enable"), "{reason}");
            }
            other => panic!("accepted: {:?}", other.map(|s| s.0.effects)),
        }
        p.set("scene", ParamValue::String("default".into()));
        let (scene, _) = scene_for(&p).unwrap();
        assert_eq!(scene.effects["drag"]["viscosity"].as_float(), Some(1e-3));
        p.set("drag.viscosity", ParamValue::Real(-1.0));
        assert!(matches!(
            scene_for(&p),
            Err(ModelError::InvalidParameter { .. })
        ));
    }
}
