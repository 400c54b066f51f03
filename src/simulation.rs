//! The simulation pipeline: a scene's RVE advanced in internal time steps under its protocol
//! (or under a deformation gradient given by an FMI host), with per-stage counters and
//! checkpoints.
//!
//! State and workspace are apart: the one [`RveState`] holds everything a restart needs —
//! positions, triads, F, time, the step counters, the seed, the pipeline counters and each
//! effect's persistent state — while the Newton workspace (symbolic analysis, factor storage,
//! buffers) and the effects' per-step caches are rebuilt on demand. A [`Checkpoint`] is the
//! scene and that state's encoding (the same bytes as the FMU's serialised model state);
//! restoring it into a simulation built from the same scene and network and continuing
//! reproduces the uninterrupted run bit for bit.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Matrix3, SMatrix};

use crate::beam::{BeamSection, Interpolation};
use crate::control::{ControlError, LoadReport, RveSolver, StressMask};
use crate::homogenize::cauchy_stress;
use crate::linear_solver::ReuseConfig;
use crate::model::{check_deformation_gradient, Discretisation, RveGeometry};
use crate::network::{self, Network};
use crate::newton::{IterationRecord, NewtonConfig};
use crate::rve::Rve;
use crate::scene::{Component, ElementKind, LinearSolverKind, Protocol, Scene, SceneError};
pub use crate::state::Counters;
use crate::state::RveState;

/// Magic bytes of a checkpoint file.
pub const CHECKPOINT_MAGIC: &[u8; 8] = b"HSTCKPT\0";
/// Current checkpoint version.
pub const CHECKPOINT_VERSION: u32 = 2;

/// Errors of building or running a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimulationError {
    /// The scene is invalid.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// The network could not be read or generated.
    #[error("network: {0}")]
    Network(String),
    /// A parameter is out of range.
    #[error("{0}")]
    Invalid(String),
    /// A step could not be completed; the state is the one at `time` (s).
    // The cause is part of the message and deliberately not an error `source`: a report that
    // prints the chain (`{:#}`) would otherwise repeat it.
    #[error("step {step} at t = {time} s could not be completed: {cause}")]
    Step {
        /// Internal step index that failed.
        step: u64,
        /// Time of the last converged state (s).
        time: f64,
        /// Cause.
        cause: ControlError,
    },
    /// Evaluating an output failed.
    #[error("output: {0}")]
    Output(String),
    /// A checkpoint does not fit this simulation.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
}

impl Counters {
    fn absorb(&mut self, r: &LoadReport) {
        self.newton_iterations += r.newton.iterations as u64;
        self.step_cuts += r.newton.step_cuts as u64;
        self.line_search_evaluations += r.newton.line_search_evaluations as u64;
        self.mixed_iterations += r.mixed_iterations as u64;
        self.pseudo_transient_steps += u64::from(r.pseudo_transient);
        self.assembly_seconds += r.newton.assembly_seconds;
        self.factor_seconds += r.newton.factor_seconds;
        self.solve_seconds += r.newton.solve_seconds;
    }
}

/// What one [`Simulation::advance`] or [`Simulation::step`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepReport {
    /// Internal steps taken.
    pub steps: u64,
    /// Newton iterations.
    pub newton_iterations: u64,
    /// Step cuts.
    pub step_cuts: u64,
    /// Outer iterations of mixed control.
    pub mixed_iterations: u64,
    /// Inertia (positive, negative, zero eigenvalues) of the last LDLᵀ-factorised system
    /// matrix of the last step ([`crate::newton::SolveReport::inertia`]): in quasi-static mode
    /// negative eigenvalues mean the equilibrium reached is unstable (a branch past a
    /// bifurcation); with the drag it is the matrix of the time step (stiffness plus drag/Δt).
    pub inertia: Option<(usize, usize, usize)>,
    /// Every Newton iteration's residual and increment norms, when the solver logs them
    /// (`solver.newton_config().log_iterations`; off in scenes, as it costs memory on long runs).
    pub newton_log: Vec<IterationRecord>,
}

impl StepReport {
    fn absorb(&mut self, r: &StepReport) {
        self.newton_log.extend(r.newton_log.iter().cloned());
        self.steps += r.steps;
        self.newton_iterations += r.newton_iterations;
        self.step_cuts += r.step_cuts;
        self.mixed_iterations += r.mixed_iterations;
        if r.inertia.is_some() {
            self.inertia = r.inertia;
        }
    }
}

/// Everything a restart needs: the scene that was running and the encoded state (see the
/// module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// The scene that was running.
    pub scene: Scene,
    /// The state, encoded ([`Rve::encode_state`]): versioned, fingerprinted, checksummed.
    pub state: Vec<u8>,
}

impl Checkpoint {
    /// Writes the checkpoint (magic, version, the scene as JSON, the state bytes) atomically
    /// (temporary file, then rename), so an interrupted write never leaves a truncated file.
    pub fn write(&self, path: &Path) -> Result<(), SimulationError> {
        let tmp = path.with_extension("tmp");
        let io =
            |e: std::io::Error| SimulationError::Checkpoint(format!("{}: {e}", path.display()));
        let scene = serde_json::to_vec(&self.scene)
            .map_err(|e| SimulationError::Checkpoint(e.to_string()))?;
        let mut bytes = Vec::with_capacity(28 + scene.len() + self.state.len());
        bytes.extend_from_slice(CHECKPOINT_MAGIC);
        bytes.extend_from_slice(&CHECKPOINT_VERSION.to_le_bytes());
        bytes.extend_from_slice(&(scene.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&scene);
        bytes.extend_from_slice(&(self.state.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&self.state);
        std::fs::write(&tmp, &bytes).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a checkpoint written by [`Self::write`] (the state is decoded and validated when it
    /// is restored, by the simulation it belongs to).
    pub fn read(path: &Path) -> Result<Self, SimulationError> {
        let bad = |why: String| SimulationError::Checkpoint(format!("{}: {why}", path.display()));
        let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
        if bytes.len() < 20 || &bytes[..8] != CHECKPOINT_MAGIC {
            return Err(bad("not a Homeostat checkpoint".into()));
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap_or([0; 4]));
        if version != CHECKPOINT_VERSION {
            return Err(bad(format!(
                "checkpoint version {version} (this build reads version {CHECKPOINT_VERSION})"
            )));
        }
        let mut at = 12usize;
        let mut take = |n: usize| -> Result<&[u8], SimulationError> {
            let end = at
                .checked_add(n)
                .filter(|&e| e <= bytes.len())
                .ok_or_else(|| bad("truncated".into()))?;
            let s = &bytes[at..end];
            at = end;
            Ok(s)
        };
        let len = |b: &[u8]| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize;
        let n = len(take(8)?);
        let scene: Scene =
            serde_json::from_slice(take(n)?).map_err(|e| bad(format!("scene: {e}")))?;
        let n = len(take(8)?);
        let state = take(n)?.to_vec();
        if at != bytes.len() {
            return Err(bad(format!("{} trailing bytes", bytes.len() - at)));
        }
        Ok(Self { scene, state })
    }
}

/// What the macroscopic loading asks for at a time: F (the prescribed components), and the
/// components of P held at `p` instead (mixed control).
#[derive(Clone, Debug, PartialEq)]
pub struct LoadTarget {
    /// Deformation gradient (its stress-controlled components are starting values only).
    pub f: Matrix3<f64>,
    /// Components of P that are prescribed instead of F.
    pub stress_mask: StressMask,
    /// Target P on the masked components (Pa).
    pub p: Matrix3<f64>,
}

impl LoadTarget {
    fn is_mixed(&self) -> bool {
        self.stress_mask.iter().flatten().any(|&m| m)
    }
}

fn unit(i: usize) -> usize {
    i - 1
}

/// The protocol's loading at time `t` (s); ramps are held after their duration.
pub fn protocol_target(protocol: &Protocol, t: f64) -> LoadTarget {
    let ramp = |duration: f64| (t / duration).clamp(0.0, 1.0);
    let mut target = LoadTarget {
        f: Matrix3::identity(),
        stress_mask: [[false; 3]; 3],
        p: Matrix3::zeros(),
    };
    match protocol {
        Protocol::Hold { .. } => {}
        Protocol::UniaxialStress {
            axis,
            strain,
            duration,
        } => {
            let a = unit(*axis);
            target.f[(a, a)] = 1.0 + strain * ramp(*duration);
            target.stress_mask = [[true; 3]; 3];
            target.stress_mask[a][a] = false;
        }
        Protocol::UniaxialStrain {
            axis,
            strain,
            duration,
        } => {
            let a = unit(*axis);
            target.f[(a, a)] = 1.0 + strain * ramp(*duration);
        }
        Protocol::SimpleShear {
            component,
            amount,
            duration,
        } => {
            target.f[(unit(component[0]), unit(component[1]))] = amount * ramp(*duration);
        }
        Protocol::Table {
            times,
            f,
            stress_free,
        } => {
            let k = times.partition_point(|&ti| ti <= t);
            let row = if k == 0 {
                f[0]
            } else if k >= times.len() {
                f[times.len() - 1]
            } else {
                let (t0, t1) = (times[k - 1], times[k]);
                let s = (t - t0) / (t1 - t0);
                let mut v = [0.0; 9];
                for (i, vi) in v.iter_mut().enumerate() {
                    *vi = f[k - 1][i] + s * (f[k][i] - f[k - 1][i]);
                }
                v
            };
            target.f = Matrix3::from_row_slice(&row);
            for c in stress_free {
                let c: &Component = c;
                target.stress_mask[unit(c[0])][unit(c[1])] = true;
            }
        }
    }
    target
}

/// A scene's RVE with its solver; the state (step index and counters included) is
/// `solver.state`.
pub struct Simulation {
    /// The scene being run.
    pub scene: Scene,
    /// The RVE, its state and the Newton workspace.
    pub solver: RveSolver,
    /// Whether [`Self::advance_under`] chains the tangent through its internal steps.
    chain_tangent: bool,
    /// dP/dF of the last host interval ([`Self::advance_under`]), valid until the state changes.
    interval_tangent: Option<SMatrix<f64, 9, 9>>,
}

/// The network a scene asks for: read from its file, or generated (with `progress`).
pub fn scene_network(
    scene: &Scene,
    scene_dir: &Path,
    progress: Option<&dyn Fn(network::Progress)>,
) -> Result<Network, SimulationError> {
    match scene.resolve_network_file(scene_dir) {
        Some(path) => {
            Network::read_json(&path).map_err(|e| SimulationError::Network(e.to_string()))
        }
        None => network::generate(&scene.rve.generator_config(), progress)
            .map(|(n, _)| n)
            .map_err(|e| SimulationError::Network(e.to_string())),
    }
}

/// Newton settings of a scene.
pub fn newton_config(scene: &Scene) -> NewtonConfig {
    let s = &scene.solver;
    let mut base = match s.linear_solver {
        LinearSolverKind::LdltGmres => {
            let mut c = NewtonConfig::network();
            if let Some(k) = c.linear_solver.krylov.as_mut() {
                k.tolerance = s.krylov_tolerance;
            }
            if s.factorization_reuse > 0.0 {
                c.linear_solver.reuse = Some(ReuseConfig {
                    budget: s.factorization_reuse,
                    across_solves: s.factorization_reuse_across_steps,
                    ..ReuseConfig::default()
                });
            }
            c
        }
        LinearSolverKind::Lu => NewtonConfig::default(),
    };
    base.linear_solver.condense = s.condense;
    NewtonConfig {
        residual_abs: s.residual_tolerance,
        increment_abs: s.increment_tolerance,
        max_iterations: s.max_iterations,
        min_step_fraction: s.min_step_fraction,
        log_iterations: false,
        ..base
    }
}

impl Simulation {
    /// Builds the scene's simulation on a network's `geometry` (see [`scene_network`] and
    /// [`RveGeometry::from_network`]), at its stress-free reference state.
    pub fn new(scene: Scene, geometry: &RveGeometry) -> Result<Self, SimulationError> {
        let f = &scene.fibers;
        let section = BeamSection::circular(f.diameter, f.youngs_modulus, f.poisson_ratio)
            .map_err(|e| SimulationError::Invalid(format!("fibers: {e}")))?;
        let interpolation = match scene.rve.element {
            ElementKind::Linear => Interpolation::Linear,
            ElementKind::Quadratic => Interpolation::Quadratic,
        };
        let disc = Discretisation {
            interpolation,
            elements_per_fiber: scene.rve.elements_per_fiber,
        };
        let effects = scene.build_effects()?;
        let mut rve = Rve::new(geometry, section, disc, effects, scene.rve.seed)
            .map_err(|e| SimulationError::Invalid(format!("rve: {e}")))?;
        rve.set_predictor(scene.solver.predictor);
        let solver = RveSolver::new(rve, newton_config(&scene));
        Ok(Self {
            scene,
            solver,
            chain_tangent: false,
            interval_tangent: None,
        })
    }

    /// Builds a scene read from `path` (network file paths relative to its directory).
    pub fn from_scene_file(
        path: &Path,
        progress: Option<&dyn Fn(network::Progress)>,
    ) -> Result<Self, SimulationError> {
        let scene = Scene::from_file(path)?;
        let dir = scene_dir(path);
        let net = scene_network(&scene, &dir, progress)?;
        Self::new(scene, &RveGeometry::from_network(&net))
    }

    /// Current time (s).
    pub fn time(&self) -> f64 {
        self.solver.state.time
    }

    /// Internal steps completed.
    pub fn step_index(&self) -> u64 {
        self.solver.state.step
    }

    /// The pipeline's work counters.
    pub fn counters(&self) -> &Counters {
        &self.solver.state.counters
    }

    /// The end of the run the scene asks for (s).
    pub fn stop_time(&self) -> f64 {
        self.scene.stop_time()
    }

    /// Whether the run has reached its stop time.
    pub fn finished(&self) -> bool {
        self.time() >= self.stop_time() * (1.0 - 1e-12)
    }

    /// The time at the end of internal step `k` (s): k·Δt, the last one clipped to the stop
    /// time. Computed from the index, so times do not drift over long runs.
    fn time_of_step(&self, k: u64) -> f64 {
        (k as f64 * self.scene.solver.time_step).min(self.stop_time())
    }

    /// One internal time step under the scene's protocol (to min(t + Δt, stop time)).
    /// Transactional: on error the state is the one before the call.
    pub fn step(&mut self) -> Result<StepReport, SimulationError> {
        let t1 = self.time_of_step(self.step_index() + 1);
        let target = protocol_target(&self.scene.protocol, t1);
        self.step_to(&target, t1)
    }

    /// Internal steps under the protocol until `t + h` (s) or the stop time.
    pub fn advance(&mut self, h: f64) -> Result<StepReport, SimulationError> {
        let end = (self.time() + h).min(self.stop_time());
        let mut total = StepReport::default();
        while self.time() < end * (1.0 - 1e-12) {
            total.absorb(&self.step()?);
        }
        Ok(total)
    }

    /// Host-driven loading (the FMU): over [t, t + h] the deformation gradient is `f`, a step
    /// change at t held over the interval; internal steps of at most the scene's Δt. Returns the
    /// report and, on failure, the error with the state of the last converged internal step.
    pub fn advance_under(
        &mut self,
        f: &Matrix3<f64>,
        h: f64,
    ) -> Result<StepReport, SimulationError> {
        check_deformation_gradient(f).map_err(|e| SimulationError::Invalid(e.to_string()))?;
        if !(h.is_finite() && h > 0.0) {
            return Err(SimulationError::Invalid(format!(
                "communication step must be positive (s), got {h}"
            )));
        }
        let dt = self.scene.solver.time_step;
        let needed = (h / dt - 1e-9).ceil().max(1.0);
        if !(needed <= crate::control::MAX_INTERNAL_STEPS as f64) {
            return Err(SimulationError::Invalid(format!(
                "a communication step of {h} s at the internal time step {dt} s needs {needed:.3e} internal steps; \
                 at most {} are taken in one step (raise internal_time_step or shorten the step)",
                crate::control::MAX_INTERNAL_STEPS
            )));
        }
        let n = needed as u64;
        let t0 = self.time();
        let target = LoadTarget {
            f: *f,
            stress_mask: [[false; 3]; 3],
            p: Matrix3::zeros(),
        };
        // With memory from step to step (drag), the tangent of the last internal step is not
        // the derivative of the interval: chain it through all of them.
        let chained = self.chain_tangent && !self.solver.rve.is_quasi_static();
        if chained {
            self.solver
                .begin_tangent_chain()
                .map_err(|e| SimulationError::Output(e.to_string()))?;
        }
        let mut run = || -> Result<StepReport, SimulationError> {
            let mut total = StepReport::default();
            for k in 1..=n {
                let t1 = if k == n {
                    t0 + h
                } else {
                    t0 + h * (k as f64 / n as f64)
                };
                total.absorb(&self.step_to(&target, t1)?);
            }
            Ok(total)
        };
        let result = run();
        // Steps restore the chain with the state when they fail, so it belongs to the state
        // reached, whether the interval completed or not.
        self.interval_tangent = if chained {
            self.solver.end_tangent_chain()
        } else {
            None
        };
        result
    }

    /// Makes [`Self::advance_under`] carry the consistent tangent through its internal steps
    /// (one tangent per internal step; the FMU's material point does), so that
    /// [`Self::tangent`] is the derivative of the whole interval. Off by default.
    pub fn chain_interval_tangents(&mut self, on: bool) {
        self.chain_tangent = on;
        self.interval_tangent = None;
    }

    /// Consistent tangent dP/dF (Pa, row-major (iJ, kL)) at the current state: after
    /// [`Self::advance_under`] with [`Self::chain_interval_tangents`] on, the derivative of the
    /// state reached with respect to the F it held (all its internal steps chained); otherwise
    /// that of the last step, with its start state fixed.
    pub fn tangent(&mut self) -> Result<SMatrix<f64, 9, 9>, SimulationError> {
        match self.interval_tangent {
            Some(a) => Ok(a),
            None => self
                .solver
                .tangent()
                .map_err(|e| SimulationError::Output(e.to_string())),
        }
    }

    /// One internal step to time `t1` with the loading `target` at its end.
    fn step_to(&mut self, target: &LoadTarget, t1: f64) -> Result<StepReport, SimulationError> {
        self.interval_tangent = None;
        let start = Instant::now();
        let t0 = self.time();
        let dt = t1 - t0;
        if !(dt > 0.0) {
            return Err(SimulationError::Invalid(format!(
                "internal step to t = {t1} s from t = {t0} s"
            )));
        }
        let quasi_static = self.solver.rve.is_quasi_static();
        let result = if target.is_mixed() {
            let mixed = self.scene.solver.mixed.clone();
            let duration = if quasi_static { 0.0 } else { dt };
            self.solver.deform_mixed(
                &target.f,
                &target.p,
                &target.stress_mask,
                1,
                duration,
                &mixed,
            )
        } else if quasi_static {
            self.solver.deform_to(&target.f, 1)
        } else {
            self.solver.advance(&target.f, dt, dt)
        };
        let report = result.map_err(|cause| SimulationError::Step {
            step: self.step_index() + 1,
            time: t0,
            cause,
        })?;
        // Times from the step index (no drift); the solver's own sum may differ by round-off.
        let state = &mut self.solver.state;
        state.time = t1;
        state.step += 1;
        state.counters.steps += 1;
        state.counters.absorb(&report);
        state.counters.step_seconds += start.elapsed().as_secs_f64();
        Ok(StepReport {
            steps: 1,
            newton_iterations: report.newton.iterations as u64,
            step_cuts: report.newton.step_cuts as u64,
            mixed_iterations: report.mixed_iterations as u64,
            inertia: report.newton.inertia,
            newton_log: report.newton.log,
        })
    }

    /// First Piola–Kirchhoff stress P (Pa).
    pub fn stress(&self) -> Result<Matrix3<f64>, SimulationError> {
        self.solver
            .stress()
            .map_err(|e| SimulationError::Output(e.to_string()))
    }

    /// Cauchy stress σ (Pa).
    pub fn cauchy(&self) -> Result<Matrix3<f64>, SimulationError> {
        Ok(cauchy_stress(&self.stress()?, &self.solver.state.f))
    }

    /// Strain-energy density of the network, energy / V₀ (Pa).
    pub fn energy_density(&self) -> Result<f64, SimulationError> {
        let e = self
            .solver
            .energy()
            .map_err(|e| SimulationError::Output(e.to_string()))?;
        Ok(e / self.solver.rve.volume())
    }

    /// Every effect output as `"<effect>.<name>"` and its value, in the RVE's effect order
    /// and each effect's declaration order.
    pub fn effect_outputs(&self) -> Vec<(String, f64)> {
        self.solver.rve.effect_outputs(&self.solver.state)
    }

    /// The checkpoint of the current state.
    pub fn checkpoint(&self) -> Result<Checkpoint, SimulationError> {
        let state = self
            .solver
            .rve
            .encode_state(&self.solver.state)
            .map_err(SimulationError::Checkpoint)?;
        Ok(Checkpoint {
            scene: self.scene.clone(),
            state,
        })
    }

    /// Restores a checkpoint taken from a simulation of the same scene and network. The state
    /// is unchanged when an error is returned.
    pub fn restore(&mut self, c: &Checkpoint) -> Result<(), SimulationError> {
        if c.scene != self.scene {
            return Err(SimulationError::Checkpoint(
                "the checkpoint was taken with a different scene".into(),
            ));
        }
        self.restore_state(&c.state)
    }

    /// Restores encoded state bytes ([`Rve::encode_state`]) of this simulation's RVE. The state
    /// is unchanged when an error is returned.
    pub fn restore_state(&mut self, bytes: &[u8]) -> Result<(), SimulationError> {
        let state = self
            .solver
            .rve
            .decode_state(bytes)
            .map_err(|e| SimulationError::Checkpoint(e.to_string()))?;
        self.install(state);
        Ok(())
    }

    /// Replaces the state by `state` (a copy taken from this simulation).
    pub fn install(&mut self, state: RveState) {
        self.solver.state = state;
        self.interval_tangent = None;
    }
}

/// The strain component (i, j) a protocol drives (0-based): the loaded axis, the sheared pair,
/// or the component of a table that changes most; `None` for a hold.
pub fn driven_component(p: &Protocol) -> Option<(usize, usize)> {
    match p {
        Protocol::UniaxialStress { axis, .. } | Protocol::UniaxialStrain { axis, .. } => {
            Some((axis - 1, axis - 1))
        }
        Protocol::SimpleShear { component, .. } => Some((component[0] - 1, component[1] - 1)),
        Protocol::Table { times, f, .. } => {
            // The component that changes most over the table.
            let last = f.get(times.len().saturating_sub(1))?;
            let k = (0..9).max_by(|&a, &b| {
                (last[a] - f[0][a])
                    .abs()
                    .total_cmp(&(last[b] - f[0][b]).abs())
            })?;
            ((last[k] - f[0][k]).abs() > 0.0).then_some((k / 3, k % 3))
        }
        Protocol::Hold { .. } => None,
    }
}

/// The directory relative paths in a scene file resolve against.
pub fn scene_dir(path: &Path) -> PathBuf {
    path.parent()
        .map(Path::to_path_buf)
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or_else(|| PathBuf::from("."))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::newton::ProblemError;

    /// A failed step's message names its cause once, also when a report prints the whole
    /// chain of sources (`anyhow`'s `{:#}`, as `homeostat run` and `homeostat study` do).
    #[test]
    fn a_failed_step_names_its_cause_once() {
        let e = SimulationError::Step {
            step: 3,
            time: 2.0,
            cause: ControlError::Problem(ProblemError("singular matrix near DOF 7".into())),
        };
        let chain = format!("{:#}", anyhow::Error::from(e));
        assert_eq!(
            chain.matches("singular matrix near DOF 7").count(),
            1,
            "{chain}"
        );
        assert!(
            chain.starts_with("step 3 at t = 2 s could not be completed"),
            "{chain}"
        );
    }
}
