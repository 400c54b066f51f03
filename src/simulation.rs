//! The simulation pipeline: a scene's RVE advanced in internal time steps under its protocol
//! (or under a deformation gradient given by an FMI host), with per-stage counters and
//! checkpoints.
//!
//! State and workspace are apart (ARCHITECTURE.md): a [`Checkpoint`] holds everything a
//! restart needs — the RVE state (positions, triads, F, time), each effect's persistent state
//! and counters, the step index and the pipeline counters — while the Newton workspace
//! (symbolic analysis, factor storage, buffers) and the effects' per-step caches are rebuilt on
//! demand. Restoring a checkpoint into a simulation built from the same scene and network and
//! continuing reproduces the uninterrupted run bit for bit.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Matrix3, SMatrix};

use crate::beam::{BeamSection, Interpolation};
use crate::control::{ControlError, LoadReport, RveSolver, StressMask};
use crate::homogenize::cauchy_stress;
use crate::network::{self, GeneratorConfig, Network};
use crate::newton::NewtonConfig;
use crate::rve::{check_deformation_gradient, Discretisation, Rve, RveGeometry, RveState};
use crate::scene::{Component, ElementKind, LinearSolverKind, Protocol, Scene, SceneError};

/// Format tag and version of checkpoints.
pub const CHECKPOINT_FORMAT: &str = "homeostat-checkpoint";
/// Current checkpoint version.
pub const CHECKPOINT_VERSION: u32 = 1;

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
    #[error("step {step} at t = {time} s could not be completed: {source}")]
    Step {
        /// Internal step index that failed.
        step: u64,
        /// Time of the last converged state (s).
        time: f64,
        /// Cause.
        source: ControlError,
    },
    /// Evaluating an output failed.
    #[error("output: {0}")]
    Output(String),
    /// A checkpoint does not fit this simulation.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
}

/// Work and time per pipeline stage, summed since the start of the run (restored with
/// checkpoints; the wall times are informative and not part of the bit-for-bit guarantee).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Internal time steps completed.
    pub steps: u64,
    /// Newton iterations.
    pub newton_iterations: u64,
    /// Load/time-step cuts.
    pub step_cuts: u64,
    /// Line-search evaluations.
    pub line_search_evaluations: u64,
    /// Outer iterations of mixed (stress) control.
    pub mixed_iterations: u64,
    /// Quasi-static steps that needed the pseudo-transient continuation.
    pub pseudo_transient_steps: u64,
    /// Wall time in assembly of residual and tangent (s).
    pub assembly_seconds: f64,
    /// Wall time in factorisations (s).
    pub factor_seconds: f64,
    /// Wall time in linear solves (s).
    pub solve_seconds: f64,
    /// Wall time in whole steps (s), including effects and mixed-control tangents.
    pub step_seconds: f64,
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
}

impl StepReport {
    fn absorb(&mut self, r: &StepReport) {
        self.steps += r.steps;
        self.newton_iterations += r.newton_iterations;
        self.step_cuts += r.step_cuts;
        self.mixed_iterations += r.mixed_iterations;
    }
}

/// Everything a restart needs (see the module documentation).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Checkpoint {
    /// Always [`CHECKPOINT_FORMAT`].
    pub format: String,
    /// [`CHECKPOINT_VERSION`] at writing.
    pub version: u32,
    /// The scene that was running.
    pub scene: Scene,
    /// Fingerprint of the RVE (network and discretisation), checked on restore.
    pub rve_fingerprint: u64,
    /// Internal steps completed.
    pub step: u64,
    /// The RVE state.
    pub state: RveState,
    /// Each effect's name and persistent state, in the RVE's order.
    pub effects: Vec<(String, serde_json::Value)>,
    /// Pipeline counters.
    pub counters: Counters,
}

impl Checkpoint {
    /// Writes the checkpoint as JSON (floats round-trip exactly), atomically (temporary file,
    /// then rename), so an interrupted write never leaves a truncated checkpoint.
    pub fn write(&self, path: &Path) -> Result<(), SimulationError> {
        let tmp = path.with_extension("json.tmp");
        let io = |e: std::io::Error| SimulationError::Checkpoint(format!("{}: {e}", path.display()));
        let file = std::fs::File::create(&tmp).map_err(io)?;
        let mut w = std::io::BufWriter::new(file);
        serde_json::to_writer(&mut w, self).map_err(|e| SimulationError::Checkpoint(e.to_string()))?;
        std::io::Write::flush(&mut w).map_err(io)?;
        drop(w);
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads a checkpoint written by [`Self::write`].
    pub fn read(path: &Path) -> Result<Self, SimulationError> {
        let file = std::fs::File::open(path)
            .map_err(|e| SimulationError::Checkpoint(format!("{}: {e}", path.display())))?;
        let c: Checkpoint = serde_json::from_reader(std::io::BufReader::new(file))
            .map_err(|e| SimulationError::Checkpoint(format!("{}: {e}", path.display())))?;
        if c.format != CHECKPOINT_FORMAT || c.version != CHECKPOINT_VERSION {
            return Err(SimulationError::Checkpoint(format!(
                "{}: format '{}' version {} (this build reads '{CHECKPOINT_FORMAT}' version {CHECKPOINT_VERSION})",
                path.display(),
                c.format,
                c.version
            )));
        }
        Ok(c)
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
    let mut target = LoadTarget { f: Matrix3::identity(), stress_mask: [[false; 3]; 3], p: Matrix3::zeros() };
    match protocol {
        Protocol::Hold { .. } => {}
        Protocol::UniaxialStress { axis, strain, duration } => {
            let a = unit(*axis);
            target.f[(a, a)] = 1.0 + strain * ramp(*duration);
            target.stress_mask = [[true; 3]; 3];
            target.stress_mask[a][a] = false;
        }
        Protocol::UniaxialStrain { axis, strain, duration } => {
            let a = unit(*axis);
            target.f[(a, a)] = 1.0 + strain * ramp(*duration);
        }
        Protocol::SimpleShear { component, amount, duration } => {
            target.f[(unit(component[0]), unit(component[1]))] = amount * ramp(*duration);
        }
        Protocol::Table { times, f, stress_free } => {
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

/// A scene's RVE with its solver, counters and step index.
pub struct Simulation {
    /// The scene being run.
    pub scene: Scene,
    /// The RVE, its state and the Newton workspace.
    pub solver: RveSolver,
    /// Internal steps completed.
    pub step: u64,
    /// Pipeline counters.
    pub counters: Counters,
    fingerprint: u64,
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
        Some(path) => Network::read_json(&path).map_err(|e| SimulationError::Network(e.to_string())),
        None => {
            let r = &scene.rve;
            let cfg = GeneratorConfig::cube(r.concentration, r.edge_length, r.seed);
            network::generate(&cfg, progress).map(|(n, _)| n).map_err(|e| SimulationError::Network(e.to_string()))
        }
    }
}

/// Newton settings of a scene.
pub fn newton_config(scene: &Scene) -> NewtonConfig {
    let s = &scene.solver;
    let base = match s.linear_solver {
        LinearSolverKind::LdltGmres => NewtonConfig::network(),
        LinearSolverKind::Lu => NewtonConfig::default(),
    };
    NewtonConfig {
        residual_abs: s.residual_tolerance,
        increment_abs: s.increment_tolerance,
        max_iterations: s.max_iterations,
        log_iterations: false,
        ..base
    }
}

/// FNV-1a over the RVE's topology and reference geometry (bit patterns).
fn fingerprint(rve: &Rve) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |v: u64| {
        for b in v.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    eat(rve.num_nodes() as u64);
    eat(rve.elements.len() as u64);
    for x in &rve.reference_positions {
        x.iter().for_each(|v| eat(v.to_bits()));
    }
    for el in &rve.elements {
        el.nodes.iter().for_each(|&n| eat(n as u64));
        el.shifts.iter().flatten().for_each(|&s| eat(s as u64));
    }
    rve.box_lengths.iter().for_each(|v| eat(v.to_bits()));
    [rve.section.ea, rve.section.ga2, rve.section.gj, rve.section.ei2].iter().for_each(|v| eat(v.to_bits()));
    h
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
        let disc = Discretisation { interpolation, elements_per_fiber: scene.rve.elements_per_fiber };
        let effects = scene.build_effects()?;
        let rve = Rve::new(geometry, section, disc, effects)
            .map_err(|e| SimulationError::Invalid(format!("rve: {e}")))?;
        let fingerprint = fingerprint(&rve);
        let solver = RveSolver::new(rve, newton_config(&scene));
        Ok(Self { scene, solver, step: 0, counters: Counters::default(), fingerprint, chain_tangent: false, interval_tangent: None })
    }

    /// Builds a scene read from `path` (network file paths relative to its directory).
    pub fn from_scene_file(path: &Path, progress: Option<&dyn Fn(network::Progress)>) -> Result<Self, SimulationError> {
        let scene = Scene::from_file(path)?;
        let dir = scene_dir(path);
        let net = scene_network(&scene, &dir, progress)?;
        Self::new(scene, &RveGeometry::from_network(&net))
    }

    /// Current time (s).
    pub fn time(&self) -> f64 {
        self.solver.state.time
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
        let t1 = self.time_of_step(self.step + 1);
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
    pub fn advance_under(&mut self, f: &Matrix3<f64>, h: f64) -> Result<StepReport, SimulationError> {
        check_deformation_gradient(f).map_err(|e| SimulationError::Invalid(e.to_string()))?;
        if !(h.is_finite() && h > 0.0) {
            return Err(SimulationError::Invalid(format!("communication step must be positive (s), got {h}")));
        }
        let n = (h / self.scene.solver.time_step - 1e-9).ceil().max(1.0) as u64;
        let t0 = self.time();
        let target = LoadTarget { f: *f, stress_mask: [[false; 3]; 3], p: Matrix3::zeros() };
        // With memory from step to step (drag), the tangent of the last internal step is not
        // the derivative of the interval: chain it through all of them.
        let chained = self.chain_tangent && !self.solver.rve.is_quasi_static();
        if chained {
            self.solver.begin_tangent_chain().map_err(|e| SimulationError::Output(e.to_string()))?;
        }
        let mut run = || -> Result<StepReport, SimulationError> {
            let mut total = StepReport::default();
            for k in 1..=n {
                let t1 = if k == n { t0 + h } else { t0 + h * (k as f64 / n as f64) };
                total.absorb(&self.step_to(&target, t1)?);
            }
            Ok(total)
        };
        let result = run();
        // Steps restore the chain with the state when they fail, so it belongs to the state
        // reached, whether the interval completed or not.
        self.interval_tangent = if chained { self.solver.end_tangent_chain() } else { None };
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
            None => self.solver.tangent().map_err(|e| SimulationError::Output(e.to_string())),
        }
    }

    /// One internal step to time `t1` with the loading `target` at its end.
    fn step_to(&mut self, target: &LoadTarget, t1: f64) -> Result<StepReport, SimulationError> {
        self.interval_tangent = None;
        let start = Instant::now();
        let t0 = self.time();
        let dt = t1 - t0;
        if !(dt > 0.0) {
            return Err(SimulationError::Invalid(format!("internal step to t = {t1} s from t = {t0} s")));
        }
        let quasi_static = self.solver.rve.is_quasi_static();
        let result = if target.is_mixed() {
            let mixed = self.scene.solver.mixed.clone();
            let duration = if quasi_static { 0.0 } else { dt };
            self.solver.deform_mixed(&target.f, &target.p, &target.stress_mask, 1, duration, &mixed)
        } else if quasi_static {
            self.solver.deform_to(&target.f, 1)
        } else {
            self.solver.advance(&target.f, dt, dt)
        };
        let report = result.map_err(|source| SimulationError::Step { step: self.step + 1, time: t0, source })?;
        // Times from the step index (no drift); the solver's own sum may differ by round-off.
        self.solver.state.time = t1;
        self.step += 1;
        self.counters.steps += 1;
        self.counters.absorb(&report);
        self.counters.step_seconds += start.elapsed().as_secs_f64();
        Ok(StepReport {
            steps: 1,
            newton_iterations: report.newton.iterations as u64,
            step_cuts: report.newton.step_cuts as u64,
            mixed_iterations: report.mixed_iterations as u64,
        })
    }

    /// First Piola–Kirchhoff stress P (Pa).
    pub fn stress(&self) -> Result<Matrix3<f64>, SimulationError> {
        self.solver.stress().map_err(|e| SimulationError::Output(e.to_string()))
    }

    /// Cauchy stress σ (Pa).
    pub fn cauchy(&self) -> Result<Matrix3<f64>, SimulationError> {
        Ok(cauchy_stress(&self.stress()?, &self.solver.state.f))
    }

    /// Strain-energy density of the network, energy / V₀ (Pa).
    pub fn energy_density(&self) -> Result<f64, SimulationError> {
        let e = self.solver.energy().map_err(|e| SimulationError::Output(e.to_string()))?;
        Ok(e / self.solver.rve.volume())
    }

    /// Every effect counter as `"<effect>.<counter>"` and its value, in the RVE's effect order.
    pub fn effect_counters(&self) -> Vec<(String, u64)> {
        self.solver
            .rve
            .effects
            .iter()
            .flat_map(|e| e.counters().into_iter().map(move |(k, v)| (format!("{}.{k}", e.name()), v)))
            .collect()
    }

    /// The checkpoint of the current state.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            format: CHECKPOINT_FORMAT.into(),
            version: CHECKPOINT_VERSION,
            scene: self.scene.clone(),
            rve_fingerprint: self.fingerprint,
            step: self.step,
            state: self.solver.state.clone(),
            effects: self.solver.rve.effects.iter().map(|e| (e.name().to_string(), e.save_state())).collect(),
            counters: self.counters.clone(),
        }
    }

    /// Restores a checkpoint taken from a simulation of the same scene and network. The state
    /// is unchanged when an error is returned.
    pub fn restore(&mut self, c: &Checkpoint) -> Result<(), SimulationError> {
        if c.rve_fingerprint != self.fingerprint {
            return Err(SimulationError::Checkpoint(
                "the checkpoint was taken on a different network or discretisation".into(),
            ));
        }
        if c.scene != self.scene {
            return Err(SimulationError::Checkpoint("the checkpoint was taken with a different scene".into()));
        }
        let names: Vec<&str> = self.solver.rve.effects.iter().map(|e| e.name()).collect();
        let saved: Vec<&str> = c.effects.iter().map(|(n, _)| n.as_str()).collect();
        if names != saved {
            return Err(SimulationError::Checkpoint(format!("effects {saved:?} in the checkpoint, {names:?} here")));
        }
        let n = self.solver.rve.num_nodes();
        if c.state.nodes.positions.len() != n || c.state.nodes.triads.len() != n {
            return Err(SimulationError::Checkpoint(format!("state has {} nodes, the RVE {n}", c.state.nodes.positions.len())));
        }
        let mut effects = self.solver.rve.effects.clone();
        for (e, (_, s)) in effects.iter_mut().zip(&c.effects) {
            e.restore_state(s).map_err(SimulationError::Checkpoint)?;
        }
        self.solver.rve.effects = effects;
        self.solver.state = c.state.clone();
        self.step = c.step;
        self.counters = c.counters.clone();
        self.interval_tangent = None;
        Ok(())
    }
}

/// The directory relative paths in a scene file resolve against.
pub fn scene_dir(path: &Path) -> PathBuf {
    path.parent().map(Path::to_path_buf).filter(|p| !p.as_os_str().is_empty()).unwrap_or_else(|| PathBuf::from("."))
}
