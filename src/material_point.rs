//! The periodic RVE as the FMU's material point ([`crate::fmi::model::MaterialPoint`]).
//!
//! Semantics of a communication step [t, t + h] with input F: F changes at t (a step change,
//! as the FMI contract says) and is held over the step. The first internal time step takes the
//! network from the previous F to the new one (affine predictor plus the overdamped relaxation
//! of MODEL.md §4), the following ones hold F. Internal steps are at most `internal_time_step`
//! long; each one is transactional, so an incomplete communication step reports the last
//! converged internal time. The tangent reported is the consistent algorithmic tangent dP/dF of
//! the last internal step (drag included), computed at its converged state.
//!
//! Scenes (which effects run, protocols) are not implemented yet: the only scene accepted is
//! `default`, the fiber network in water with no cells and no crosslinkers.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

use crate::beam::{BeamSection, Interpolation};
use crate::control::RveSolver;
use crate::fmi::model::{MaterialPoint, ModelError, ModelParameters, StepInfo, Tangent};
use crate::network::{self, GeneratorConfig, Network};
use crate::newton::NewtonConfig;
use crate::effects::drag::Drag;
use crate::rve::{Discretisation, Rve, RveGeometry};

pub use crate::effects::drag::WATER_VISCOSITY;

/// Magic and version of the saved state bytes.
const STATE_MAGIC: &[u8; 8] = b"HSTRVE01";

/// The RVE material point: the solver, and the outputs of the last step.
pub struct RveMaterialPoint {
    solver: RveSolver,
    dt: f64,
    stress: Matrix3<f64>,
    energy: f64,
    tangent: Tangent,
}

fn invalid(name: &str, reason: impl Into<String>) -> ModelError {
    ModelError::InvalidParameter { name: name.into(), reason: reason.into() }
}

impl RveMaterialPoint {
    /// Builds the RVE from the FMU parameters: the network from `network_file`, or generated
    /// (paper's generator) for `concentration` in a cube of `edge_length` with `seed`.
    pub fn from_parameters(p: &ModelParameters) -> Result<Self, ModelError> {
        if p.scene.trim() != "default" {
            return Err(invalid("scene", format!("scene '{}' is not available: scenes are not implemented yet, only 'default'", p.scene)));
        }
        if !(p.internal_time_step.is_finite() && p.internal_time_step > 0.0) {
            return Err(invalid("internal_time_step", format!("must be positive, got {}", p.internal_time_step)));
        }
        if p.elements_per_fiber == 0 {
            return Err(invalid("elements_per_fiber", "must be at least 1"));
        }
        for (name, v) in [("residual_tolerance", p.residual_tolerance), ("increment_tolerance", p.increment_tolerance)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(name, format!("must be positive, got {v}")));
            }
        }
        let network = match &p.network_file {
            Some(path) => {
                let full = p.resolve_path("network_file", path)?;
                Network::read_json(&full).map_err(|e| invalid("network_file", e.to_string()))?
            }
            None => {
                let cfg = GeneratorConfig::cube(p.concentration, p.edge_length, p.seed);
                network::generate(&cfg, None).map_err(|e| invalid("edge_length/concentration", e.to_string()))?.0
            }
        };
        let geometry = RveGeometry::from_network(&network);
        let disc = Discretisation { interpolation: Interpolation::Quadratic, elements_per_fiber: p.elements_per_fiber as usize };
        let rve = Rve::new(&geometry, BeamSection::collagen(), disc, vec![Box::new(Drag::water())])
            .map_err(|e| invalid("network", e.to_string()))?;
        let config = NewtonConfig {
            residual_abs: p.residual_tolerance,
            increment_abs: p.increment_tolerance,
            log_iterations: false,
            ..NewtonConfig::network()
        };
        Self::new(RveSolver::new(rve, config), p.internal_time_step)
    }

    /// Wraps a solver (its current state becomes the initial state) with internal time step `dt`
    /// (s).
    pub fn new(mut solver: RveSolver, dt: f64) -> Result<Self, ModelError> {
        let stress = solver.stress().map_err(|e| ModelError::InvalidState(e.to_string()))?;
        let energy = solver.energy().map_err(|e| ModelError::InvalidState(e.to_string()))?;
        // At the reference state there is no last step: the quasi-static tangent is reported.
        let effects = std::mem::take(&mut solver.rve.effects);
        let tangent = solver.tangent();
        solver.rve.effects = effects;
        let tangent = tangent.map_err(|e| ModelError::InvalidState(e.to_string()))?;
        Ok(Self { solver, dt, stress, energy, tangent })
    }

    /// The underlying solver (state, RVE).
    pub fn solver(&self) -> &RveSolver {
        &self.solver
    }

    fn refresh_outputs(&mut self) -> Result<(), String> {
        self.stress = self.solver.stress().map_err(|e| e.to_string())?;
        self.energy = self.solver.energy().map_err(|e| e.to_string())?;
        self.tangent = self.solver.tangent().map_err(|e| e.to_string())?;
        Ok(())
    }
}

impl MaterialPoint for RveMaterialPoint {
    fn do_step(&mut self, f: &Matrix3<f64>, t: f64, h: f64) -> Result<StepInfo, ModelError> {
        if !(h.is_finite() && h > 0.0) {
            return Err(ModelError::InvalidInput(format!("communication step size must be positive, got {h}")));
        }
        let mut info = StepInfo::default();
        let steps = (h / self.dt - 1e-9).ceil().max(1.0) as usize;
        let dt = h / steps as f64;
        let mut time = t;
        for k in 0..steps {
            match self.solver.advance(f, dt, dt) {
                Ok(r) => {
                    info.newton_iterations += r.newton.iterations as u32;
                    info.step_cuts += r.newton.step_cuts as u32;
                    info.internal_steps += 1;
                    time = t + dt * (k + 1) as f64;
                }
                Err(e) => {
                    if k > 0 {
                        if let Err(e2) = self.refresh_outputs() {
                            return Err(ModelError::InvalidState(e2));
                        }
                    }
                    return Err(ModelError::StepIncomplete { reached: time, reason: e.to_string() });
                }
            }
        }
        self.refresh_outputs().map_err(|e| ModelError::StepIncomplete { reached: time, reason: e })?;
        Ok(info)
    }

    fn stress_pk1(&self) -> Matrix3<f64> {
        self.stress
    }

    fn stress_cauchy(&self) -> Matrix3<f64> {
        let f = self.solver.state.f;
        self.stress * f.transpose() / f.determinant()
    }

    fn energy_density(&self) -> f64 {
        self.energy / self.solver.rve.volume()
    }

    fn tangent(&self) -> Tangent {
        self.tangent
    }

    fn counters(&self) -> Vec<(String, f64)> {
        Vec::new()
    }

    fn save_state(&self) -> Vec<u8> {
        let s = &self.solver.state;
        let n = s.nodes.positions.len();
        let mut out = Vec::with_capacity(8 + 8 + 8 * (7 * n + 9 + 1 + 9 + 1 + 81));
        out.extend_from_slice(STATE_MAGIC);
        out.extend_from_slice(&(n as u64).to_le_bytes());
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
        out
    }

    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), ModelError> {
        let bad = |why: &str| ModelError::InvalidState(format!("RVE state bytes: {why}"));
        if bytes.len() < 16 || &bytes[..8] != STATE_MAGIC {
            return Err(bad("wrong magic or version (expected HSTRVE01)"));
        }
        let n = u64::from_le_bytes(bytes[8..16].try_into().unwrap_or([0; 8])) as usize;
        if n != self.solver.rve.num_nodes() {
            return Err(bad(&format!("{n} nodes, this RVE has {}", self.solver.rve.num_nodes())));
        }
        let expected = 16 + 8 * (7 * n + 9 + 1 + 9 + 1 + 81);
        if bytes.len() != expected {
            return Err(bad(&format!("{} bytes, expected {expected}", bytes.len())));
        }
        let mut values = bytes[16..].chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])));
        let mut next = || values.next().unwrap_or(f64::NAN);
        let mut state = self.solver.state.clone();
        for x in state.nodes.positions.iter_mut() {
            *x = Vector3::new(next(), next(), next());
        }
        for q in state.nodes.triads.iter_mut() {
            // nalgebra stores quaternion coordinates as (i, j, k, w).
            let (i, j, k, w) = (next(), next(), next(), next());
            *q = UnitQuaternion::new_unchecked(Quaternion::new(w, i, j, k));
        }
        let f = Matrix3::from_iterator((0..9).map(|_| next()));
        state.f = f;
        state.time = next();
        let stress = Matrix3::from_iterator((0..9).map(|_| next()));
        let energy = next();
        let tangent = Tangent::from_iterator((0..81).map(|_| next()));
        let finite = state.nodes.positions.iter().all(|x| x.iter().all(|v| v.is_finite()))
            && state.nodes.triads.iter().all(|q| q.coords.iter().all(|v| v.is_finite()))
            && f.iter().all(|v| v.is_finite())
            && tangent.iter().all(|v| v.is_finite());
        if !finite {
            return Err(bad("non-finite values"));
        }
        self.solver.state = state;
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
