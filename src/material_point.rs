//! The periodic RVE as the FMU's material point ([`crate::fmi::model::MaterialPoint`]).
//!
//! The material point is a [`Simulation`] of a scene: the scene supplies the fibers, the
//! enabled effects and the solver settings; the FMU parameters set the RVE (edge length,
//! concentration, seed, elements per fiber, or a network file), the internal time step and the
//! Newton tolerances; the host supplies F (the scene's protocol is not used). Scenes are
//! looked up as `resources/scenes/NAME.toml`, then among the presets compiled in
//! ([`crate::scene::PRESETS`]), or read from a path. A generated network that the FMU ships
//! pre-generated (`resources/networks/`, see [`shipped_network_name`]) is read instead of
//! generated — the same network, bit for bit, without the generation time.
//!
//! Semantics of a communication step [t, t + h] with input F: F changes at t (a step change,
//! as the FMI contract says) and is held over the step. The first internal time step takes the
//! network from the previous F to the new one (affine predictor plus the overdamped relaxation
//! of MODEL.md §4), the following ones hold F. Internal steps are at most `internal_time_step`
//! long; each one is transactional, so an incomplete communication step reports the last
//! converged internal time. The tangent reported is the consistent algorithmic tangent dP/dF of
//! the communication step (effects included): chained through its internal steps, see
//! [`Simulation::tangent`].

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::fmi::model::{MaterialPoint, ModelError, ModelParameters, StepInfo, Tangent};
use crate::network::Network;
use crate::rve::RveGeometry;
use crate::scene::{Scene, PRESETS};
use crate::simulation::{scene_dir, scene_network, Simulation, SimulationError};

pub use crate::effects::drag::WATER_VISCOSITY;

/// File name of a pre-generated network in `resources/networks/` for a cube of `edge` µm at
/// `concentration` mg/ml with generator seed `seed`, e.g. `cube_100um_1.5mgml_seed1.json`.
pub fn shipped_network_name(edge: f64, concentration: f64, seed: u64) -> String {
    format!("cube_{edge}um_{concentration}mgml_seed{seed}.json")
}

/// The scene a `scene` parameter names: `resources/scenes/NAME.toml`, a compiled-in preset, or
/// a scene file path (relative to the resource directory). Returns the scene and the
/// directory its relative paths resolve against.
pub fn resolve_scene(p: &ModelParameters) -> Result<(Scene, Option<std::path::PathBuf>), ModelError> {
    let name = p.scene.trim();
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
                Err(invalid("scene", format!("no scene preset '{name}' (presets: {}; or give a path to a .toml file)", names.join(", "))))
            }
        };
    }
    let file = p.resolve_path("scene", std::path::Path::new(name))?;
    let scene = Scene::from_file(&file).map_err(|e| invalid("scene", e.to_string()))?;
    Ok((scene, Some(scene_dir(&file))))
}

/// Magic and version of the saved state bytes.
const STATE_MAGIC: &[u8; 8] = b"HSTRVE02";

/// The scene a material point runs for the FMU parameters `p`: the scene `p.scene` names (see
/// [`resolve_scene`]) with the RVE and solver settings of the FMU parameters; and the directory
/// its relative paths resolve against.
pub fn scene_for(p: &ModelParameters) -> Result<(Scene, Option<std::path::PathBuf>), ModelError> {
    let (mut scene, base_dir) = resolve_scene(p)?;
    scene.rve.edge_length = p.edge_length;
    scene.rve.concentration = p.concentration;
    scene.rve.seed = p.seed;
    scene.rve.elements_per_fiber = p.elements_per_fiber as usize;
    scene.solver.time_step = p.internal_time_step;
    scene.solver.residual_tolerance = p.residual_tolerance;
    scene.solver.increment_tolerance = p.increment_tolerance;
    Ok((scene, base_dir))
}

/// The RVE material point: the simulation, and the outputs of the last step.
pub struct RveMaterialPoint {
    sim: Simulation,
    stress: Matrix3<f64>,
    energy: f64,
    tangent: Tangent,
}

fn invalid(name: &str, reason: impl Into<String>) -> ModelError {
    ModelError::InvalidParameter { name: name.into(), reason: reason.into() }
}

impl RveMaterialPoint {
    /// Builds the material point from the FMU parameters (see the module documentation).
    pub fn from_parameters(p: &ModelParameters) -> Result<Self, ModelError> {
        if !(p.internal_time_step.is_finite() && p.internal_time_step > 0.0) {
            return Err(invalid("internal_time_step", format!("must be positive (s), got {}", p.internal_time_step)));
        }
        if p.elements_per_fiber == 0 {
            return Err(invalid("elements_per_fiber", "must be at least 1"));
        }
        for (name, v) in [("residual_tolerance", p.residual_tolerance), ("increment_tolerance", p.increment_tolerance)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(name, format!("must be positive, got {v}")));
            }
        }
        let (scene, base_dir) = scene_for(p)?;
        let network = match &p.network_file {
            Some(path) => {
                let full = p.resolve_path("network_file", path)?;
                Network::read_json(&full).map_err(|e| invalid("network_file", e.to_string()))?
            }
            None => {
                let shipped = p
                    .resource_dir
                    .as_ref()
                    .map(|d| d.join("networks").join(shipped_network_name(p.edge_length, p.concentration, p.seed)))
                    .filter(|f| f.is_file() && scene.rve.network_file.is_none());
                match shipped {
                    Some(file) => Network::read_json(&file).map_err(|e| invalid("network_file", e.to_string()))?,
                    None => {
                        let dir = base_dir.unwrap_or_else(|| std::path::PathBuf::from("."));
                        scene_network(&scene, &dir, None).map_err(|e| invalid("edge_length/concentration", e.to_string()))?
                    }
                }
            }
        };
        let sim = Simulation::new(scene, &RveGeometry::from_network(&network)).map_err(|e| invalid("scene", e.to_string()))?;
        Self::new(sim)
    }

    /// Wraps a simulation (its current state becomes the initial state).
    pub fn new(mut sim: Simulation) -> Result<Self, ModelError> {
        // The host's Newton iteration needs the derivative of the whole communication step.
        sim.chain_interval_tangents(true);
        let bad = |e: SimulationError| ModelError::InvalidState(e.to_string());
        let stress = sim.stress().map_err(bad)?;
        let energy = sim.energy_density().map_err(bad)?;
        // At the reference state there is no last step: the quasi-static tangent is reported.
        let effects = std::mem::take(&mut sim.solver.rve.effects);
        let tangent = sim.solver.tangent();
        sim.solver.rve.effects = effects;
        let tangent = tangent.map_err(|e| ModelError::InvalidState(e.to_string()))?;
        Ok(Self { sim, stress, energy, tangent })
    }

    /// The underlying simulation (scene, state, RVE).
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    fn refresh_outputs(&mut self) -> Result<(), String> {
        self.stress = self.sim.stress().map_err(|e| e.to_string())?;
        self.energy = self.sim.energy_density().map_err(|e| e.to_string())?;
        self.tangent = self.sim.tangent().map_err(|e| e.to_string())?;
        Ok(())
    }
}

impl MaterialPoint for RveMaterialPoint {
    fn do_step(&mut self, f: &Matrix3<f64>, t: f64, h: f64) -> Result<StepInfo, ModelError> {
        if !(h.is_finite() && h > 0.0) {
            return Err(ModelError::InvalidInput(format!("communication step size must be positive, got {h}")));
        }
        // The FMU's time is the host's; the simulation keeps its own internal clock.
        let _ = t;
        let t_start = self.sim.time();
        let steps_before = self.sim.step;
        match self.sim.advance_under(f, h) {
            Ok(r) => {
                self.refresh_outputs().map_err(|e| ModelError::StepIncomplete { reached: t + h, reason: e })?;
                Ok(StepInfo {
                    newton_iterations: r.newton_iterations as u32,
                    step_cuts: r.step_cuts as u32,
                    internal_steps: r.steps as u32,
                    ..StepInfo::default()
                })
            }
            Err(e) => {
                let reached = t + (self.sim.time() - t_start);
                if self.sim.step > steps_before {
                    if let Err(e2) = self.refresh_outputs() {
                        return Err(ModelError::InvalidState(e2));
                    }
                }
                match e {
                    SimulationError::Invalid(m) => Err(ModelError::InvalidInput(m)),
                    other => Err(ModelError::StepIncomplete { reached, reason: other.to_string() }),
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

    fn tangent(&self) -> Tangent {
        self.tangent
    }

    fn counters(&self) -> Vec<(String, f64)> {
        self.sim.effect_counters().into_iter().map(|(k, v)| (k, v as f64)).collect()
    }

    fn save_state(&self) -> Vec<u8> {
        let c = self.sim.checkpoint();
        let s = &c.state;
        let n = s.nodes.positions.len();
        let mut out = Vec::with_capacity(40 + 8 * (7 * n + 9 + 1 + 9 + 1 + 81));
        out.extend_from_slice(STATE_MAGIC);
        out.extend_from_slice(&(n as u64).to_le_bytes());
        out.extend_from_slice(&c.rve_fingerprint.to_le_bytes());
        out.extend_from_slice(&c.step.to_le_bytes());
        let mut put = |v: f64| out.extend_from_slice(&v.to_le_bytes());
        for x in &s.nodes.positions {
            x.iter().for_each(|&v| put(v));
        }
        for q in &s.nodes.triads {
            q.coords.iter().for_each(|&v| put(v));
        }
        s.f.iter().for_each(|&v| put(v));
        put(s.time);
        self.stress.iter().for_each(|&v| put(v));
        put(self.energy);
        self.tangent.iter().for_each(|&v| put(v));
        // Effect states and counters: small, self-describing (JSON, floats round-trip).
        let extra = serde_json::to_vec(&(&c.effects, &c.counters)).unwrap_or_default();
        out.extend_from_slice(&(extra.len() as u64).to_le_bytes());
        out.extend_from_slice(&extra);
        out
    }

    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), ModelError> {
        let bad = |why: &str| ModelError::InvalidState(format!("RVE state bytes: {why}"));
        let magic = std::str::from_utf8(STATE_MAGIC).unwrap_or("?");
        if bytes.len() < 32 || &bytes[..8] != STATE_MAGIC {
            return Err(bad(&format!("wrong magic or version (expected {magic})")));
        }
        let word = |k: usize| u64::from_le_bytes(bytes[8 * k..8 * k + 8].try_into().unwrap_or([0; 8]));
        let (n, fingerprint, step) = (word(1) as usize, word(2), word(3));
        if n != self.sim.solver.rve.num_nodes() {
            return Err(bad(&format!("{n} nodes, this RVE has {}", self.sim.solver.rve.num_nodes())));
        }
        let fixed = 32 + 8 * (7 * n + 9 + 1 + 9 + 1 + 81);
        if bytes.len() < fixed + 8 {
            return Err(bad(&format!("{} bytes, expected at least {}", bytes.len(), fixed + 8)));
        }
        let extra_len = u64::from_le_bytes(bytes[fixed..fixed + 8].try_into().unwrap_or([0; 8])) as usize;
        if bytes.len() != fixed + 8 + extra_len {
            return Err(bad(&format!("{} bytes, expected {}", bytes.len(), fixed + 8 + extra_len)));
        }
        let mut values = bytes[32..fixed].chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])));
        let mut next = || values.next().unwrap_or(f64::NAN);
        let mut c = self.sim.checkpoint();
        for x in c.state.nodes.positions.iter_mut() {
            *x = Vector3::new(next(), next(), next());
        }
        for q in c.state.nodes.triads.iter_mut() {
            // nalgebra stores quaternion coordinates as (i, j, k, w).
            let (i, j, k, w) = (next(), next(), next(), next());
            *q = UnitQuaternion::new_unchecked(Quaternion::new(w, i, j, k));
        }
        let f = Matrix3::from_iterator((0..9).map(|_| next()));
        c.state.f = f;
        c.state.time = next();
        let stress = Matrix3::from_iterator((0..9).map(|_| next()));
        let energy = next();
        let tangent = Tangent::from_iterator((0..81).map(|_| next()));
        let finite = c.state.nodes.positions.iter().all(|x| x.iter().all(|v| v.is_finite()))
            && c.state.nodes.triads.iter().all(|q| q.coords.iter().all(|v| v.is_finite()))
            && f.iter().all(|v| v.is_finite())
            && tangent.iter().all(|v| v.is_finite());
        if !finite {
            return Err(bad("non-finite values"));
        }
        let (effects, counters) = serde_json::from_slice(&bytes[fixed + 8..]).map_err(|e| bad(&format!("effect states: {e}")))?;
        c.effects = effects;
        c.counters = counters;
        c.step = step;
        c.rve_fingerprint = fingerprint;
        self.sim.restore(&c).map_err(|e| bad(&e.to_string()))?;
        self.stress = stress;
        self.energy = energy;
        self.tangent = tangent;
        Ok(())
    }
}

/// The factory registered with the FMU (see [`crate::fmi::model::rve_material_point`]).
pub fn build(p: &ModelParameters) -> Result<Box<dyn MaterialPoint>, ModelError> {
    Ok(Box::new(RveMaterialPoint::from_parameters(p)?))
}
