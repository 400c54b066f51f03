//! Loading the RVE: quasi-static deformation to a target F, overdamped time advance, and mixed
//! stress/strain control. [`RveSolver`] owns the RVE, its state and the Newton workspace; every
//! operation is transactional: when it fails, the state is the one before the call.

use nalgebra::{DMatrix, DVector, Matrix3, SMatrix};

use crate::effects::drag::Drag;
use crate::homogenize::cauchy_stress;
use crate::model::{check_deformation_gradient, RveError};
use crate::newton::{NewtonConfig, NewtonError, NewtonSolver, ProblemError, SolveReport};
use crate::rve::Rve;
use crate::state::RveState;

/// Errors of loading operations. The solver's state is unchanged when one is returned.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Bad input (F, durations, masks).
    #[error(transparent)]
    Rve(#[from] RveError),
    /// Newton failed.
    #[error(transparent)]
    Newton(#[from] NewtonError),
    /// An evaluation failed.
    #[error(transparent)]
    Problem(#[from] ProblemError),
    /// Mixed control did not converge.
    #[error("mixed control did not converge in {iterations} iterations: stress residual {residual:.3e} Pa")]
    MixedControl {
        /// Iterations spent.
        iterations: usize,
        /// Last norm of the controlled stress components minus their targets (Pa).
        residual: f64,
    },
}

/// Which components of P are prescribed (the rest of F is prescribed).
pub type StressMask = [[bool; 3]; 3];

/// Mixed-control settings.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MixedControlConfig {
    /// Converged when the controlled stress components are within this of their targets (Pa)…
    pub stress_abs: f64,
    /// …or within this fraction of the largest |P| component.
    pub stress_rel: f64,
    /// Outer (F-update) iterations per step.
    pub max_iterations: usize,
}

impl Default for MixedControlConfig {
    fn default() -> Self {
        Self {
            stress_abs: 1e-9,
            stress_rel: 1e-8,
            max_iterations: 30,
        }
    }
}

/// Internal time steps one [`RveSolver::advance`] call takes at most: a bound on a request
/// (a communication step of 1e300 s, an internal step of 1e-300 s) that would otherwise run for
/// ever without a word.
pub const MAX_INTERNAL_STEPS: usize = 10_000_000;

/// What a loading call did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LoadReport {
    /// Newton statistics summed over all solves of the call.
    pub newton: SolveReport,
    /// Outer iterations of mixed control (0 without it).
    pub mixed_iterations: usize,
    /// Whether a quasi-static solve needed the pseudo-transient continuation.
    pub pseudo_transient: bool,
}

impl LoadReport {
    fn absorb(&mut self, r: &SolveReport) {
        self.newton.absorb(r);
    }
}

/// The RVE with its state and solver workspace.
pub struct RveSolver {
    /// The RVE (geometry, elements, mode).
    pub rve: Rve,
    /// Current converged state.
    pub state: RveState,
    /// In quasi-static mode, continue past limit points by pseudo-transient relaxation when
    /// load-step cutting fails (default on).
    pub pseudo_transient_fallback: bool,
    newton: NewtonSolver,
    /// Last converged state of a failed path solve.
    partial: Option<RveState>,
}

impl RveSolver {
    /// Starts at the stress-free reference state.
    pub fn new(rve: Rve, config: NewtonConfig) -> Self {
        let state = rve.reference_state();
        Self {
            rve,
            state,
            pseudo_transient_fallback: true,
            newton: NewtonSolver::new(config),
            partial: None,
        }
    }

    /// Newton settings.
    pub fn newton_config(&mut self) -> &mut NewtonConfig {
        &mut self.newton.config
    }

    /// The linear solver, for settings that do not change the answer (e.g.
    /// [`crate::linear_solver::LinearSolver::set_parallel_from_flops`]).
    pub fn linear_solver(&mut self) -> &mut crate::linear_solver::LinearSolver {
        self.newton.linear_solver()
    }

    /// The linear solver's cost counters (analyses, factorisations, solves) since construction.
    pub fn linear_solver_counters(&mut self) -> crate::linear_solver::LinearSolverCounters {
        self.newton.linear_solver().counters().clone()
    }

    /// Runs `op`; on failure restores the state (the effects' included: it is one value) and
    /// the tangent chain.
    fn transaction<T>(
        &mut self,
        op: impl FnOnce(&mut Self) -> Result<T, ControlError>,
    ) -> Result<T, ControlError> {
        let state = self.state.clone();
        let chain = self.rve.chain.clone();
        let result = op(self);
        if result.is_err() {
            self.state = state;
            self.rve.chain = chain;
        }
        result
    }

    /// Starts a tangent chain at the current state: the loading calls that follow
    /// ([`Self::advance`], [`Self::deform_to`]) towards one target F_T carry dP/dF_T through
    /// every converged step, at the cost of one tangent per step, until
    /// [`Self::end_tangent_chain`]. Mixed control ends a chain (its outer iterations re-solve
    /// steps).
    pub fn begin_tangent_chain(&mut self) -> Result<(), ControlError> {
        self.newton.prepare(&self.rve)?;
        self.rve.begin_chain();
        Ok(())
    }

    /// Ends the tangent chain: dP/dF_T of the whole chain at the current state (Pa, row-major
    /// (iJ, kL)), or None if no step completed since it began.
    pub fn end_tangent_chain(&mut self) -> Option<SMatrix<f64, 9, 9>> {
        self.rve
            .take_chain()
            .filter(|c| c.steps > 0)
            .map(|c| c.chain.tangent)
    }

    fn solve_from(
        &mut self,
        start: &RveState,
        f_end: &Matrix3<f64>,
        duration: f64,
        pieces: usize,
    ) -> Result<(RveState, SolveReport), ControlError> {
        check_deformation_gradient(f_end)?;
        self.rve.set_path(start.f, *f_end, duration)?;
        let mut state = start.clone();
        let saved_steps = self.newton.config.initial_steps;
        self.newton.config.initial_steps = pieces.max(1);
        self.rve.path_pieces = pieces.max(1);
        let result = self.newton.solve_path(&mut self.rve, &mut state, 0.0, 1.0);
        self.rve.warm_start = None;
        self.newton.config.initial_steps = saved_steps;
        match result {
            Ok(report) => Ok((state, report)),
            Err(e) => {
                self.partial = Some(state);
                Err(e.into())
            }
        }
    }

    /// Quasi-static continuation past a limit point (a snap-through of part of the network,
    /// where static equilibrium branches end and load-step cutting cannot pass): from the last
    /// converged state the network is relaxed in pseudo-time with the drag of water
    /// (η = 6.9e-4 Pa·s), F ramped to its target over 1 s, then left to settle for
    /// 1 + 10 + 100 s, and the static problem is solved from there. The result is a static
    /// equilibrium at the target F (on the branch the dynamics selects).
    fn pseudo_transient(
        &mut self,
        f_end: &Matrix3<f64>,
        report: &mut LoadReport,
    ) -> Result<RveState, ControlError> {
        // Relaxation paths are no part of the loading: a chain through them would be meaningless.
        self.rve.chain = None;
        let Some(mut partial) = self.partial.take() else {
            return Err(RveError::Invalid("no partial state to continue from".into()).into());
        };
        self.rve
            .push_effect(Box::new(Drag::water()), &mut partial)?;
        let result = (|| -> Result<RveState, ControlError> {
            let (mut state, r) = self.solve_from(&partial, f_end, 1.0, 20)?;
            report.absorb(&r);
            for settle in [1.0, 10.0, 100.0] {
                let (next, r) = self.solve_from(&state, f_end, settle, 1)?;
                report.absorb(&r);
                state = next;
            }
            Ok(state)
        })();
        let mut relaxed = result.inspect_err(|_| self.rve.pop_effect(&mut partial))?;
        self.rve.pop_effect(&mut relaxed);
        let (state, r) = self.solve_from(&relaxed, f_end, 0.0, 1)?;
        report.absorb(&r);
        report.pseudo_transient = true;
        Ok(state)
    }

    /// Quasi-static: takes the state to F = `f` in `steps` equal load steps (cut automatically
    /// when needed). In overdamped mode use [`Self::advance`].
    pub fn deform_to(
        &mut self,
        f: &Matrix3<f64>,
        steps: usize,
    ) -> Result<LoadReport, ControlError> {
        if !self.rve.is_quasi_static() {
            return Err(RveError::Invalid(
                "deform_to is quasi-static; this RVE is overdamped (use advance)".into(),
            )
            .into());
        }
        self.transaction(|s| s.deform_to_inner(f, steps))
    }

    fn deform_to_inner(
        &mut self,
        f: &Matrix3<f64>,
        steps: usize,
    ) -> Result<LoadReport, ControlError> {
        let start = self.state.clone();
        let mut out = LoadReport::default();
        match self.solve_from(&start, f, 0.0, steps) {
            Ok((state, report)) => {
                self.state = state;
                out.absorb(&report);
            }
            Err(ControlError::Newton(NewtonError::NotConverged { report, .. }))
                if self.pseudo_transient_fallback =>
            {
                out.absorb(&report);
                let state = self.pseudo_transient(f, &mut out)?;
                self.state = state;
            }
            Err(e) => return Err(e),
        }
        Ok(out)
    }

    /// Overdamped: advances by `duration` (s) in internal time steps of at most `dt` (s), with
    /// F ramped linearly from its current value to `f_end` over the interval. In quasi-static
    /// mode this is [`Self::deform_to`] with one load step per internal step, and time advances.
    pub fn advance(
        &mut self,
        f_end: &Matrix3<f64>,
        duration: f64,
        dt: f64,
    ) -> Result<LoadReport, ControlError> {
        check_deformation_gradient(f_end)?;
        if !(duration.is_finite() && duration > 0.0 && dt.is_finite() && dt > 0.0) {
            return Err(RveError::Invalid(format!(
                "duration ({duration}) and time step ({dt}) must be positive"
            ))
            .into());
        }
        let needed = (duration / dt - 1e-9).ceil().max(1.0);
        if !(needed <= MAX_INTERNAL_STEPS as f64) {
            return Err(RveError::Invalid(format!(
                "a step of {duration} s at the internal time step {dt} s needs {needed:.3e} internal steps; \
                 at most {MAX_INTERNAL_STEPS} are taken in one call (raise the internal time step or shorten the step)"
            ))
            .into());
        }
        let steps = needed as usize;
        let start = self.state.clone();
        let (mut state, report) =
            self.transaction(|s| s.solve_from(&start, f_end, duration, steps))?;
        if self.rve.is_quasi_static() {
            state.time = start.time + duration;
        }
        self.state = state;
        let mut out = LoadReport::default();
        out.absorb(&report);
        Ok(out)
    }

    /// Homogenised first Piola–Kirchhoff stress at the current state (Pa).
    pub fn stress(&self) -> Result<Matrix3<f64>, ControlError> {
        Ok(self.rve.stress(&self.state)?)
    }

    /// Cauchy stress at the current state (Pa).
    pub fn cauchy(&self) -> Result<Matrix3<f64>, ControlError> {
        Ok(cauchy_stress(&self.stress()?, &self.state.f))
    }

    /// Strain energy of the network at the current state (pN·µm).
    pub fn energy(&self) -> Result<f64, ControlError> {
        Ok(self.rve.energy(&self.state)?)
    }

    /// Consistent tangent dP/dF at the current state (Pa), row-major (iJ, kL).
    pub fn tangent(&mut self) -> Result<SMatrix<f64, 9, 9>, ControlError> {
        let state = self.state.clone();
        self.tangent_at(&state)
    }

    fn tangent_at(&mut self, state: &RveState) -> Result<SMatrix<f64, 9, 9>, ControlError> {
        self.rve.sync_pattern(state)?;
        self.newton.prepare(&self.rve)?;
        Ok(self
            .rve
            .macroscopic_tangent(state, self.newton.linear_solver())?)
    }

    /// The consistent tangent dP/dF (Pa) of one time step of `duration` (s) that would take the
    /// current state to a new F, evaluated at F unchanged — what a host's first step of that
    /// length reports at F = its start value — without taking the step (the current state must be
    /// an equilibrium, as a stress-free reference is). Quasi-static: the static tangent.
    pub fn tangent_of_a_step(&mut self, duration: f64) -> Result<SMatrix<f64, 9, 9>, ControlError> {
        let f = self.state.f;
        let duration = if self.rve.is_quasi_static() {
            0.0
        } else {
            duration
        };
        self.rve.set_path(f, f, duration)?;
        let mut state = self.state.clone();
        crate::newton::NonlinearProblem::begin_step(&mut self.rve, &mut state, 0.0, 1.0);
        self.tangent_at(&state)
    }

    /// Mixed control in `steps` load steps: the components of F not in `mask` go linearly to
    /// those of `f_target`; the components of P in `mask` go linearly from their current values
    /// to those of `p_target`, the matching F components being solved for with the consistent
    /// tangent. E.g. uniaxial stress along z: F₃₃ prescribed, P₁₁ = P₂₂ = 0 and all shear P
    /// components zero (mask everything but (3,3)). Works in both time modes: in overdamped
    /// mode each load step is a time step of `duration/steps`.
    pub fn deform_mixed(
        &mut self,
        f_target: &Matrix3<f64>,
        p_target: &Matrix3<f64>,
        mask: &StressMask,
        steps: usize,
        duration: f64,
        config: &MixedControlConfig,
    ) -> Result<LoadReport, ControlError> {
        // Transactional: a failure anywhere restores the state and the effects of the call's start.
        self.transaction(|s| {
            s.deform_mixed_inner(f_target, p_target, mask, steps, duration, config)
        })
    }

    fn deform_mixed_inner(
        &mut self,
        f_target: &Matrix3<f64>,
        p_target: &Matrix3<f64>,
        mask: &StressMask,
        steps: usize,
        duration: f64,
        config: &MixedControlConfig,
    ) -> Result<LoadReport, ControlError> {
        check_deformation_gradient(f_target)?;
        self.rve.chain = None;
        let controlled: Vec<usize> = (0..9).filter(|&k| mask[k / 3][k % 3]).collect();
        let overdamped = !self.rve.is_quasi_static();
        let steps = steps.max(1);
        let p_initial = self.stress()?;
        let mut report = LoadReport::default();
        let mut f = self.state.f;
        let f0 = self.state.f;
        for s in 1..=steps {
            let lambda = s as f64 / steps as f64;
            // Every outer iteration re-solves the same time step from its start (the effects'
            // states included), so their updates happen once per accepted step.
            let step_start = self.state.clone();
            // Prescribed components of F move linearly; controlled ones start from the last value.
            for k in 0..9 {
                if !mask[k / 3][k % 3] {
                    f[(k / 3, k % 3)] = f0[(k / 3, k % 3)]
                        + lambda * (f_target[(k / 3, k % 3)] - f0[(k / 3, k % 3)]);
                }
            }
            let p_goal = p_initial + (p_target - p_initial) * lambda;
            let (dirs, eqs) = mixed_unknowns(mask, &p_goal);
            let mut converged = false;
            let mut last_residual = f64::INFINITY;
            for it in 0..config.max_iterations {
                let dt = if overdamped {
                    duration / steps as f64
                } else {
                    0.0
                };
                if it > 0 {
                    // Start Newton from the last outer iterate (F changed only slightly).
                    self.rve.warm_start = Some(self.state.clone());
                }
                let (state, r) = self.solve_from(&step_start, &f, dt, 1)?;
                report.absorb(&r);
                self.state = state;
                let p = self.stress()?;
                let scale = p.amax();
                let comp = |k: usize| p[(k / 3, k % 3)] - p_goal[(k / 3, k % 3)];
                last_residual = eqs
                    .iter()
                    .map(|e| e.iter().map(|&k| comp(k)).sum::<f64>().powi(2))
                    .sum::<f64>()
                    .sqrt();
                if controlled.is_empty()
                    || last_residual <= config.stress_abs.max(config.stress_rel * scale)
                {
                    converged = true;
                    report.mixed_iterations += it;
                    break;
                }
                let a = self.tangent()?;
                let m = dirs.len();
                let auu = DMatrix::from_fn(m, m, |i, j| {
                    eqs[i]
                        .iter()
                        .map(|&r| dirs[j].iter().map(|&c| a[(r, c)]).sum::<f64>())
                        .sum::<f64>()
                });
                let rhs = DVector::from_iterator(
                    m,
                    eqs.iter().map(|e| -e.iter().map(|&k| comp(k)).sum::<f64>()),
                );
                let Some(df) = auu.lu().solve(&rhs) else {
                    return Err(ControlError::MixedControl {
                        iterations: it + 1,
                        residual: last_residual,
                    });
                };
                for (d, dir) in dirs.iter().enumerate() {
                    for &k in dir {
                        f[(k / 3, k % 3)] += df[d];
                    }
                }
                if check_deformation_gradient(&f).is_err() {
                    return Err(ControlError::MixedControl {
                        iterations: it + 1,
                        residual: last_residual,
                    });
                }
            }
            if !converged {
                return Err(ControlError::MixedControl {
                    iterations: config.max_iterations,
                    residual: last_residual,
                });
            }
        }
        Ok(report)
    }
}

/// Unknown directions of F and the equations of mixed control for a stress `mask` with
/// targets `p_goal`: each direction is a set of F components moved together, each equation a
/// sum of P components. Normally one of each per controlled component. When rows i and j of P
/// are entirely controlled with zero targets (e.g. the lateral rows of uniaxial stress), a
/// rotation about the third axis keeps them zero (P(QF) = Q·P(F)): that spin is a null
/// direction of the quasi-static problem (and nearly one with drag, where Newton then drifts
/// into large rotations). It is removed by moving F_ij and F_ji together and controlling
/// P_ij + P_ji; balance of angular momentum (σ symmetric) makes P_ij and P_ji vanish
/// separately at equilibrium.
fn mixed_unknowns(mask: &StressMask, p_goal: &Matrix3<f64>) -> (Vec<Vec<usize>>, Vec<Vec<usize>>) {
    let row_free = |i: usize| (0..3).all(|j| mask[i][j] && p_goal[(i, j)] == 0.0);
    let mut paired = [false; 9];
    let (mut dirs, mut eqs) = (Vec::new(), Vec::new());
    for i in 0..3 {
        for j in i + 1..3 {
            if row_free(i) && row_free(j) {
                let (ij, ji) = (3 * i + j, 3 * j + i);
                paired[ij] = true;
                paired[ji] = true;
                dirs.push(vec![ij, ji]);
                eqs.push(vec![ij, ji]);
            }
        }
    }
    for k in 0..9 {
        if mask[k / 3][k % 3] && !paired[k] {
            dirs.push(vec![k]);
            eqs.push(vec![k]);
        }
    }
    (dirs, eqs)
}
