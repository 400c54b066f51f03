//! Newton–Raphson along a load (or time) path, with backtracking line search and automatic
//! step cutting.
//!
//! A [`NonlinearProblem`] knows how to evaluate its residual r(X; λ) and tangent at a state X
//! for a path parameter λ (a load factor, or the end time of a step), and how to apply an
//! increment (for beams: x ← x + Δu, R ← exp(Δθ)·R). [`NewtonSolver::solve_path`] takes
//! the state from λ₀ to λ₁ in steps; a step that does not converge is undone and retried at
//! half its size, and the step grows again after easy successes. Failure is an error value
//! carrying the last residual norm and the step reached, with the state left at the last
//! converged point: never a panic, never NaN in the state.
//!
//! Norms: the Euclidean norm over all free unknowns, which mixes forces (pN) with moments
//! (pN·µm) and displacements (µm) with rotations (rad). For fiber networks both pairs are of
//! comparable size in these units; the relative tolerances make the criteria scale-free for
//! the verification problems whose units differ.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crate::assembly::BlockPattern;
use crate::linear_solver::{
    Factorization, KrylovConfig, LinearSolver, LinearSolverConfig, LinearSolverError,
};

/// A nonlinear system r(X; λ) = 0 on a fixed sparsity pattern.
pub trait NonlinearProblem {
    /// Everything that changes during a solve (positions, triads, …). Cloning it must be
    /// enough to undo a failed step.
    type State: Clone;

    /// The fixed sparsity pattern of the tangent.
    fn pattern(&self) -> &BlockPattern;

    /// Prepares the step λ₀ → λ₁ on `state`, before the first iteration: imposes the prescribed
    /// values at λ₁ and, optionally, a predictor.
    fn begin_step(&mut self, state: &mut Self::State, lambda0: f64, lambda1: f64);

    /// Called once a step has converged (history updates, stochastic events, sensitivities,
    /// with the solver's linear solver for any factorisation they need); an error fails the
    /// solve with the state at the end of the previous step.
    fn end_step(
        &mut self,
        _state: &mut Self::State,
        _linear: &mut LinearSolver,
    ) -> Result<(), ProblemError> {
        Ok(())
    }

    /// Evaluates the residual at λ (constrained rows zero) into `residual` and, if requested,
    /// the tangent values (constrained rows and columns replaced by the identity). Returns the
    /// stored energy (pN·µm), informative only.
    fn evaluate(
        &mut self,
        state: &Self::State,
        lambda: f64,
        residual: &mut [f64],
        tangent: Option<&mut [f64]>,
    ) -> Result<f64, ProblemError>;

    /// Applies the increment `du` (one value per unknown) to `state`.
    fn apply_increment(&self, state: &mut Self::State, du: &[f64]);

    /// A hash of `state` that tells whether a solve starts where the last one ended, for
    /// [`crate::linear_solver::ReuseConfig::across_solves`]; `None` (the default) never keeps a
    /// factorisation from one solve to the next.
    fn fingerprint(&self, _state: &Self::State) -> Option<u64> {
        None
    }
}

/// An error raised by a problem's evaluation (e.g. an element inverted beyond repair).
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
#[error("{0}")]
pub struct ProblemError(pub String);

/// Settings of the Newton solver. Defaults follow docs/MODEL.md §4 (absolute tolerances in
/// µm–s–pN units) with relative tolerances for problems in other units.
#[derive(Clone, Debug)]
pub struct NewtonConfig {
    /// Converged when ‖r‖ ≤ max(`residual_abs`, `residual_rel`·‖r₀‖), r₀ the residual at the start
    /// of the step (pN and pN·µm mixed), and the last increment is small. A step whose start
    /// (the predictor) already has ‖r₀‖ ≤ `residual_abs` is accepted without an iteration. At
    /// the round-off floor (‖r‖ within 10⁴ of that tolerance but above it, as in networks of
    /// 10⁵–10⁶ unknowns) a step is accepted once the Newton correction of the current iterate
    /// is below the increment tolerance (docs/MODEL.md §4).
    pub residual_abs: f64,
    /// See `residual_abs`.
    pub residual_rel: f64,
    /// …and ‖Δu‖ of the last iteration ≤ max(`increment_abs`, `increment_rel`·‖u_step‖), u_step the
    /// accumulated increment of the step (µm and rad mixed).
    pub increment_abs: f64,
    /// See `increment_abs`.
    pub increment_rel: f64,
    /// Iterations per step before it is cut.
    pub max_iterations: usize,
    /// Backtracking line search on ‖r‖ (halving, at most `max_line_search` times), used when
    /// the full Newton step fails to evaluate, is not finite, or multiplies ‖r‖ by more than
    /// `line_search_growth`. By default a plain decrease test on ‖r‖ is not used: ‖r‖ mixes
    /// forces and moments, and the full step of a beam under large end moments raises it
    /// ~10³-fold on the way to quadratic convergence (the roll-up problem), where halving would
    /// crawl. Networks ([`NewtonConfig::network`]) use the plain test (growth 1).
    pub line_search: bool,
    /// See `line_search` (dimensionless factor).
    pub line_search_growth: f64,
    /// Largest number of halvings in one line search.
    pub max_line_search: usize,
    /// Number of equal steps the path is first divided into.
    pub initial_steps: usize,
    /// Smallest step, as a fraction of the whole path, before giving up.
    pub min_step_fraction: f64,
    /// Growth factor of the step after two consecutive easy successes (capped at the initial step).
    pub growth: f64,
    /// A step whose residual grows beyond this factor of ‖r₀‖ is cut at once.
    pub divergence_factor: f64,
    /// Largest component of a Newton increment (µm for positions, rad for rotations): a longer
    /// increment is scaled down to it before the line search (damped Newton). Near-floppy
    /// tangents — a soft, bending-dominated network released by a sudden event, such as
    /// stress fibers letting go — give increments of tens of µm along soft modes that the
    /// residual test alone would accept; ∞ disables the cap.
    pub max_increment: f64,
    /// Newton iterations whose iterate has moved, since the held factorisation was made, by at
    /// most this fraction of the step's first full Newton correction (before its line search;
    /// the sum of the increments taken since, ‖Δu‖) keep that factorisation and solve by GMRES
    /// on the current tangent preconditioned by it (dimensionless; 0: a factorisation at every
    /// iteration, unless [`LinearSolverConfig::reuse`] says otherwise). The tangent moves with
    /// the iterate: near convergence, and in iterations a line search shortened, it has moved
    /// little since the factorisation, and a few GMRES iterations replace one. The answer is
    /// exact to the Newton tolerance (GMRES solves against the current tangent); needs a
    /// Krylov linear solver, ignored otherwise.
    pub keep_factorization_below: f64,
    /// Sparse linear solver settings.
    pub linear_solver: LinearSolverConfig,
    /// Keep a record of every iteration in the report.
    pub log_iterations: bool,
    /// Checked once per iteration: when set (Ctrl-C), the solve stops at once with
    /// [`NewtonError::NotConverged`] (reason [`CANCELLED`]) and the state at the last converged
    /// point, instead of finishing a step that may take minutes.
    pub cancel: Option<Arc<AtomicBool>>,
}

/// The reason of the error of a solve stopped through [`NewtonConfig::cancel`].
pub const CANCELLED: &str = "cancelled (Ctrl-C)";

impl Default for NewtonConfig {
    fn default() -> Self {
        Self {
            residual_abs: 1e-8,
            residual_rel: 1e-10,
            increment_abs: 1e-10,
            increment_rel: 1e-10,
            max_iterations: 25,
            line_search: true,
            line_search_growth: 1e4,
            max_line_search: 8,
            initial_steps: 1,
            min_step_fraction: 1e-6,
            growth: 1.5,
            divergence_factor: 1e6,
            max_increment: f64::INFINITY,
            keep_factorization_below: 0.0,
            // LU of the consistent (non-symmetric) tangent: exact Newton steps and no
            // breakdown on indefinite or nearly singular symmetric parts (the roll-up's symmetric
            // part is singular at the half circle). Fine for small structures; networks use
            // [`NewtonConfig::network`].
            linear_solver: LinearSolverConfig {
                factorization: Factorization::Lu,
                ..LinearSolverConfig::default()
            },
            log_iterations: true,
            cancel: None,
        }
    }
}

impl NewtonConfig {
    /// Settings for fiber networks (10⁴–10⁶ unknowns): LDLᵀ of the symmetric part ½(K+Kᵀ)
    /// with a nested-dissection ordering as the preconditioner of GMRES on the consistent
    /// tangent K. Exact Newton steps at a fraction of LU's cost: faer's LU of K costs 15–40× a
    /// symmetric factorisation and reserves a worst-case fill (measured in
    /// `docs/BENCHMARKS.md`); LDLᵀ, unlike Cholesky, accepts the indefinite tangents of
    /// buckled or snapping networks.
    pub fn network() -> Self {
        Self {
            linear_solver: LinearSolverConfig {
                factorization: Factorization::Ldlt,
                krylov: Some(KrylovConfig::default()),
                // The fiber-interior nodes condensed out: measured with the second-order
                // predictor, a step costs 5–13 % less at 40–150 µm for the same iterations
                // (docs/BENCHMARKS.md, "Condensed fibers").
                condense: true,
                // Measured on the RVE's matrices (1.5 mg/ml, 2 threads), a Cholesky alone: of
                // 2.1·10⁷ multiply–adds (40 µm) 0.4–0.6× as fast on two threads as on one, of
                // 1.3·10⁹ (80 µm) 0.89×, of 5.4·10⁹ (100 µm) 1.16×, of 6.8·10¹⁰ (150 µm) 1.4×,
                // of 1.4·10¹² (245 µm) 1.7×, with the same bits. Whole 0.2 % steps (condensed,
                // 4.7·10⁹ at 100 µm): 3 % less at 100 µm, 21 % at 150 µm, 30 % at 245 µm
                // (docs/BENCHMARKS.md, "Parallel factorisation of large systems").
                parallel_from_flops: Some(3_000_000_000),
                ..LinearSolverConfig::default()
            },
            // 1 µm (or 1 rad) per iteration: far above the corrections of a loading step of a
            // network, well below the tens of µm of a near-floppy mode. Measured on a 60 µm RVE
            // with three cells, the step after the first bonds dissolve: 244 iterations and 11
            // step cuts (GMRES stalls after the long increments) without it, 24 iterations and
            // no cut with it.
            max_increment: 1.0,
            // Measured (`examples/step_cost`, 1.5 mg/ml): iterations within 5 % of the step's
            // first correction of the last factorisation keep it for a few more GMRES
            // iterations; a 0.2 %-strain step then takes 2–3 factorisations for its 4–5
            // iterations (245 µm: 2 instead of 3 at 1 %, 88 s instead of 115 s), a cells step at
            // 100 µm 3 for 6; at 40–150 µm 10⁻³, 10⁻² and 5·10⁻² cost within 5 % of each other
            // (docs/BENCHMARKS.md).
            keep_factorization_below: 5e-2,
            // A monotone line search on ‖r‖ (the full step is kept when it does not raise ‖r‖;
            // else halvings until ‖r‖ falls, and the full step only if none does). Measured on
            // the step where a cell's 65 adhesions form in a 40 µm RVE under a small lateral
            // compression (docs/FE2.md): with the roll-up's allowance (10⁴) the full steps climbed
            // to ‖r‖ ~ 10⁵–10¹¹ and Newton failed or, cut, ended on another equilibrium; with 1
            // it converged uncut in 19–34 iterations, on the branch of the neighbouring F. The
            // 100 µm homeostasis scene's first 20 s: 178 iterations and no cut instead of 582 and
            // 6 cuts (one step of 420 iterations).
            line_search_growth: 1.0,
            ..Self::default()
        }
    }
}

/// One Newton iteration, as logged.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct IterationRecord {
    /// Path parameter of the step being solved.
    pub lambda: f64,
    /// Iteration number within the step (0 = residual at the predictor).
    pub iteration: usize,
    /// ‖r‖ before this iteration's solve.
    pub residual_norm: f64,
    /// ‖Δu‖ of this iteration's increment (after line search scaling).
    pub increment_norm: f64,
    /// Line-search factor used (0: the correction was not taken, being below the increment
    /// tolerance at the round-off floor, where the step ends).
    pub alpha: f64,
    /// Whether this iteration's solve factorised its tangent (otherwise GMRES was
    /// preconditioned by an earlier iteration's factorisation).
    pub factorized: bool,
}

/// What a path solve did and what it cost.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct SolveReport {
    /// Converged steps.
    pub steps: usize,
    /// Steps undone and retried smaller.
    pub step_cuts: usize,
    /// Newton iterations (linear solves), all steps including cut ones.
    pub iterations: usize,
    /// Residual evaluations spent in line searches.
    pub line_search_evaluations: usize,
    /// Newton increments shortened to [`NewtonConfig::max_increment`].
    pub damped_iterations: usize,
    /// Residual norm at the end of the last converged step.
    pub final_residual_norm: f64,
    /// Energy at the end (pN·µm).
    pub energy: f64,
    /// Wall time in problem evaluations (assembly), s.
    pub assembly_seconds: f64,
    /// Wall time in numeric factorisations, s.
    pub factor_seconds: f64,
    /// Wall time in triangular solves, s.
    pub solve_seconds: f64,
    /// Numeric factorisations (the Newton iterations' and those of `end_step`, e.g. tangents).
    pub factorizations: usize,
    /// Newton iterations that solved with the factorisation of an earlier iterate's tangent
    /// (GMRES preconditioned by it, [`crate::linear_solver::ReuseConfig`]).
    pub reused_factorizations: usize,
    /// GMRES iterations of all linear solves.
    pub krylov_iterations: usize,
    /// Per-iteration records (if `log_iterations`).
    pub log: Vec<IterationRecord>,
    /// Why each cut step failed: (λ it aimed at, reason).
    pub cut_reasons: Vec<(f64, String)>,
    /// Inertia (positive, negative, zero eigenvalues, by Sylvester's law) of the symmetric part
    /// of the last matrix factorised by LDLᵀ up to the end of the last converged step (its
    /// last Newton iteration, or a tangent factorised at its end). In quasi-static mode that
    /// is the stiffness of the equilibrium reached: no negative eigenvalue, a stable one (a
    /// local minimum of the energy); k negative, a saddle with k unstable directions (a branch
    /// past a bifurcation). `None` with LU/LLᵀ, or when no LDLᵀ factorisation was made.
    pub inertia: Option<(usize, usize, usize)>,
}

impl SolveReport {
    /// Adds the counts and times of `r` (a later solve) to these; the final residual and energy
    /// become those of `r`.
    pub fn absorb(&mut self, r: &SolveReport) {
        self.steps += r.steps;
        self.step_cuts += r.step_cuts;
        self.iterations += r.iterations;
        self.line_search_evaluations += r.line_search_evaluations;
        self.damped_iterations += r.damped_iterations;
        self.final_residual_norm = r.final_residual_norm;
        self.energy = r.energy;
        self.assembly_seconds += r.assembly_seconds;
        self.factor_seconds += r.factor_seconds;
        self.solve_seconds += r.solve_seconds;
        self.factorizations += r.factorizations;
        self.reused_factorizations += r.reused_factorizations;
        self.krylov_iterations += r.krylov_iterations;
        self.log.extend(r.log.iter().cloned());
        self.cut_reasons.extend(r.cut_reasons.iter().cloned());
        if r.inertia.is_some() {
            self.inertia = r.inertia;
        }
    }
}

/// Why a path solve failed. The state is left at the last converged point (`lambda_reached`).
#[derive(Debug, Clone, thiserror::Error)]
pub enum NewtonError {
    /// The step was cut down to the minimum and still did not converge.
    #[error(
        "Newton did not converge: reached λ = {lambda_reached:.6e} of [{lambda_start:.3e}, {lambda_end:.3e}], \
         last step Δλ = {last_step:.3e}, last residual norm {last_residual:.3e} ({reason})"
    )]
    NotConverged {
        /// Start of the path.
        lambda_start: f64,
        /// Requested end of the path.
        lambda_end: f64,
        /// Last converged λ.
        lambda_reached: f64,
        /// Size of the last attempted step.
        last_step: f64,
        /// Residual norm of the last iterate of the last attempt.
        last_residual: f64,
        /// Why the last attempt failed.
        reason: String,
        /// What the attempts did up to the failure.
        report: Box<SolveReport>,
    },
    /// The tangent pattern could not be analysed.
    #[error("linear solver setup failed: {0}")]
    Setup(#[from] LinearSolverError),
}

/// The Newton solver, with its linear solver workspace (symbolic analysis and factor storage
/// are kept across iterations, steps and calls while the pattern is the same).
pub struct NewtonSolver {
    /// Settings.
    pub config: NewtonConfig,
    linear: LinearSolver,
    /// Id of the pattern the linear solver was analysed for.
    analysed_for: Option<u64>,
    /// [`NonlinearProblem::fingerprint`] of the state the last successful solve ended at.
    ended_at: Option<u64>,
    residual: Vec<f64>,
    trial_residual: Vec<f64>,
    tangent: Vec<f64>,
    increment: Vec<f64>,
}

/// The error of a path solve that stopped at `lambda_reached`.
fn not_converged(
    lambda_start: f64,
    lambda_end: f64,
    lambda_reached: f64,
    last_step: f64,
    last_residual: f64,
    reason: String,
    report: SolveReport,
) -> NewtonError {
    NewtonError::NotConverged {
        lambda_start,
        lambda_end,
        lambda_reached,
        last_step,
        last_residual,
        reason,
        report: Box::new(report),
    }
}

enum StepOutcome {
    Converged { residual_norm: f64, energy: f64 },
    Failed { residual_norm: f64, reason: String },
}

impl NewtonSolver {
    /// A solver with these settings.
    pub fn new(config: NewtonConfig) -> Self {
        let linear = LinearSolver::new(config.linear_solver);
        Self {
            config,
            linear,
            analysed_for: None,
            ended_at: None,
            residual: Vec::new(),
            trial_residual: Vec::new(),
            tangent: Vec::new(),
            increment: Vec::new(),
        }
    }

    /// The linear solver (its counters, its last factorisation).
    pub fn linear_solver(&mut self) -> &mut LinearSolver {
        &mut self.linear
    }

    /// Analyses the problem's pattern (once per pattern) and sizes the work arrays: needed
    /// before using [`Self::linear_solver`] on the problem's matrices outside a solve.
    pub fn prepare<P: NonlinearProblem>(&mut self, problem: &P) -> Result<(), NewtonError> {
        let pattern = problem.pattern();
        if self.analysed_for != Some(pattern.id()) {
            self.linear.analyze(pattern.symbolic())?;
            self.analysed_for = Some(pattern.id());
        }
        let (n, nnz) = (pattern.num_dofs(), pattern.nnz());
        self.residual.resize(n, 0.0);
        self.trial_residual.resize(n, 0.0);
        self.increment.resize(n, 0.0);
        self.tangent.resize(nnz, 0.0);
        Ok(())
    }

    /// Forgets the symbolic analysis (call after the problem's topology changed in a way that
    /// keeps the number of unknowns and entries but not the pattern).
    pub fn invalidate_pattern(&mut self) {
        self.analysed_for = None;
    }

    /// Takes `state` from λ = `lambda_start` to `lambda_end` (either direction).
    pub fn solve_path<P: NonlinearProblem>(
        &mut self,
        problem: &mut P,
        state: &mut P::State,
        lambda_start: f64,
        lambda_end: f64,
    ) -> Result<SolveReport, NewtonError> {
        self.prepare(problem)?;
        // By default every solve starts from a fresh factorisation, so that its result depends
        // on the state it starts from and not on the solves before it (a state restored by an
        // FMU host then continues bit for bit); reuse works within the solve's iterations and
        // steps. Across solves only when asked, and only from the state the last one ended at.
        let across = self
            .config
            .linear_solver
            .reuse
            .is_some_and(|r| r.across_solves);
        let continues = across && {
            let start = problem.fingerprint(state);
            start.is_some() && start == self.ended_at
        };
        if !continues {
            self.linear.discard_factorization();
        }
        self.ended_at = None;
        let before = self.linear.counters().clone();
        let mut report = SolveReport::default();
        let result = self.solve_path_inner(problem, state, lambda_start, lambda_end, &mut report);
        if across && result.is_ok() {
            self.ended_at = problem.fingerprint(state);
        }
        let after = self.linear.counters();
        let count = |r: &mut SolveReport| {
            r.factorizations = after.factor_count - before.factor_count;
            r.reused_factorizations = after.reused_factorizations - before.reused_factorizations;
            r.krylov_iterations = after.krylov_iterations - before.krylov_iterations;
        };
        match result {
            Ok(()) => {
                count(&mut report);
                Ok(report)
            }
            Err(mut e) => {
                if let NewtonError::NotConverged { report: r, .. } = &mut e {
                    count(r);
                }
                Err(e)
            }
        }
    }

    fn solve_path_inner<P: NonlinearProblem>(
        &mut self,
        problem: &mut P,
        state: &mut P::State,
        lambda_start: f64,
        lambda_end: f64,
        report: &mut SolveReport,
    ) -> Result<(), NewtonError> {
        let span = lambda_end - lambda_start;
        if span == 0.0 {
            let (norm, energy) = self
                .residual_only(problem, state, lambda_end, report)
                .map_err(|e| NewtonError::NotConverged {
                    lambda_start,
                    lambda_end,
                    lambda_reached: lambda_start,
                    last_step: 0.0,
                    last_residual: f64::NAN,
                    reason: e.0,
                    report: Box::new(report.clone()),
                })?;
            report.final_residual_norm = norm;
            report.energy = energy;
            return Ok(());
        }
        let max_step = span.abs() / self.config.initial_steps.max(1) as f64;
        let min_step = span.abs() * self.config.min_step_fraction;
        let mut step = max_step;
        let mut lambda = lambda_start;
        let mut easy_successes = 0;
        let dir = span.signum();
        while (lambda_end - lambda) * dir > 0.0 {
            let remaining = (lambda_end - lambda).abs();
            let this_step = if remaining <= step * (1.0 + 1e-12) {
                remaining
            } else {
                step
            };
            let target = if this_step == remaining {
                lambda_end
            } else {
                lambda + dir * this_step
            };
            let saved = state.clone();
            let iterations_before = report.iterations;
            match self.solve_step(problem, state, lambda, target, report) {
                StepOutcome::Converged {
                    residual_norm,
                    energy,
                } => {
                    if let Err(e) = problem.end_step(state, &mut self.linear) {
                        *state = saved;
                        let reason = format!("end of step: {}", e.0);
                        return Err(not_converged(
                            lambda_start,
                            lambda_end,
                            lambda,
                            this_step,
                            residual_norm,
                            reason,
                            std::mem::take(report),
                        ));
                    }
                    report.steps += 1;
                    report.final_residual_norm = residual_norm;
                    report.energy = energy;
                    if let Some(i) = self.linear.inertia() {
                        report.inertia = Some(i);
                    }
                    lambda = target;
                    let used = report.iterations - iterations_before;
                    if used <= self.config.max_iterations / 3 {
                        easy_successes += 1;
                    } else {
                        easy_successes = 0;
                    }
                    if easy_successes >= 2 && step < max_step {
                        step = (step * self.config.growth).min(max_step);
                        easy_successes = 0;
                    }
                }
                StepOutcome::Failed {
                    residual_norm,
                    reason,
                } => {
                    *state = saved;
                    report.step_cuts += 1;
                    report.cut_reasons.push((target, reason.clone()));
                    easy_successes = 0;
                    step = this_step * 0.5;
                    if step < min_step || reason == CANCELLED {
                        return Err(not_converged(
                            lambda_start,
                            lambda_end,
                            lambda,
                            this_step,
                            residual_norm,
                            reason,
                            std::mem::take(report),
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    fn residual_only<P: NonlinearProblem>(
        &mut self,
        problem: &mut P,
        state: &P::State,
        lambda: f64,
        report: &mut SolveReport,
    ) -> Result<(f64, f64), ProblemError> {
        let t0 = Instant::now();
        let energy = problem.evaluate(state, lambda, &mut self.residual, None)?;
        report.assembly_seconds += t0.elapsed().as_secs_f64();
        Ok((norm(&self.residual), energy))
    }

    fn solve_step<P: NonlinearProblem>(
        &mut self,
        problem: &mut P,
        state: &mut P::State,
        lambda0: f64,
        lambda1: f64,
        report: &mut SolveReport,
    ) -> StepOutcome {
        let cfg = self.config.clone();
        problem.begin_step(state, lambda0, lambda1);
        // The step may have changed the pattern (an effect's couplings): re-analyse if so.
        if let Err(e) = self.prepare(problem) {
            return StepOutcome::Failed {
                residual_norm: f64::NAN,
                reason: e.to_string(),
            };
        }
        let mut step_increment_sq: f64 = 0.0;
        let mut r0 = f64::NAN;
        let mut last_increment = f64::INFINITY;
        let mut last_alpha = 0.0;
        let mut last_residual = f64::INFINITY;
        let mut have_tangent_at_state = false;
        // The step's first full Newton correction (before any line search), and how far the
        // iterate has moved since the held factorisation was made (µm and rad mixed).
        let mut first_increment = f64::NAN;
        let mut moved_since_factorization = f64::INFINITY;
        let keeps = cfg.keep_factorization_below > 0.0 && cfg.linear_solver.krylov.is_some();
        let cancelled = || {
            cfg.cancel
                .as_ref()
                .is_some_and(|c| c.load(Ordering::Relaxed))
        };
        if cancelled() {
            return StepOutcome::Failed {
                residual_norm: f64::NAN,
                reason: CANCELLED.into(),
            };
        }
        // A step whose start already satisfies the absolute residual tolerance is accepted as it
        // is, for one residual evaluation: no tangent, no factorisation (a step at rest, or a
        // predictor that is the solution). No increment is taken, so the increment test is void.
        let t0 = Instant::now();
        let mut energy = match problem.evaluate(state, lambda1, &mut self.residual, None) {
            Ok(e) => e,
            Err(e) => {
                return StepOutcome::Failed {
                    residual_norm: f64::NAN,
                    reason: e.0,
                }
            }
        };
        report.assembly_seconds += t0.elapsed().as_secs_f64();
        let rn = norm(&self.residual);
        if !rn.is_finite() {
            return StepOutcome::Failed {
                residual_norm: rn,
                reason: "non-finite residual".into(),
            };
        }
        if rn <= cfg.residual_abs {
            return StepOutcome::Converged {
                residual_norm: rn,
                energy,
            };
        }
        for iteration in 0..=cfg.max_iterations {
            if iteration > 0 && cancelled() {
                return StepOutcome::Failed {
                    residual_norm: f64::NAN,
                    reason: CANCELLED.into(),
                };
            }
            if !have_tangent_at_state {
                let t0 = Instant::now();
                match problem.evaluate(state, lambda1, &mut self.residual, Some(&mut self.tangent))
                {
                    Ok(e) => energy = e,
                    Err(e) => {
                        return StepOutcome::Failed {
                            residual_norm: f64::NAN,
                            reason: e.0,
                        }
                    }
                }
                report.assembly_seconds += t0.elapsed().as_secs_f64();
            }
            let rn = norm(&self.residual);
            if !rn.is_finite() {
                return StepOutcome::Failed {
                    residual_norm: rn,
                    reason: "non-finite residual".into(),
                };
            }
            if iteration == 0 {
                r0 = rn;
            }
            let r_tol = cfg.residual_abs.max(cfg.residual_rel * r0);
            let du_tol = cfg
                .increment_abs
                .max(cfg.increment_rel * step_increment_sq.sqrt());
            // Converged: small residual and small last increment; or, at round-off, a last
            // full Newton increment below its tolerance while the residual no longer falls and
            // is within 10⁴ of its tolerance (the round-off floor of stiff problems, e.g. short
            // elements with EA/h ~ 1e5 pN/µm, lies above an absolute tolerance of 1e-8 pN).
            let at_round_off = last_alpha == 1.0
                && last_increment <= du_tol
                && rn >= 0.5 * last_residual
                && rn <= 1e4 * r_tol;
            if (rn <= r_tol && (last_increment <= du_tol || rn == 0.0)) || at_round_off {
                return StepOutcome::Converged {
                    residual_norm: rn,
                    energy,
                };
            }
            last_residual = rn;
            if rn > cfg.divergence_factor * r0.max(cfg.residual_abs) {
                return StepOutcome::Failed {
                    residual_norm: rn,
                    reason: format!("residual diverged to {rn:.3e}"),
                };
            }
            if iteration == cfg.max_iterations {
                return StepOutcome::Failed {
                    residual_norm: rn,
                    reason: format!("no convergence in {} iterations", cfg.max_iterations),
                };
            }
            // Newton direction.
            let t0 = Instant::now();
            let pattern = problem.pattern();
            // The condition estimate on the step's first factorisation only (see
            // `LinearSolver::set_condition_estimate`).
            self.linear.set_condition_estimate(iteration == 0);
            let keep = keeps
                && iteration > 0
                && moved_since_factorization <= cfg.keep_factorization_below * first_increment;
            let updated = if keep {
                self.linear
                    .update_keeping_factorization(pattern.matrix(&self.tangent))
            } else {
                self.linear.update(pattern.matrix(&self.tangent))
            };
            self.linear.set_condition_estimate(true);
            let mut factorized = false;
            match updated {
                Ok(true) => {
                    moved_since_factorization = 0.0;
                    factorized = true;
                }
                Ok(false) => {}
                Err(e) => {
                    report.factor_seconds += t0.elapsed().as_secs_f64();
                    return StepOutcome::Failed {
                        residual_norm: rn,
                        reason: e.to_string(),
                    };
                }
            }
            report.factor_seconds += t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            for (d, r) in self.increment.iter_mut().zip(&self.residual) {
                *d = -r;
            }
            let factorizations = self.linear.counters().factor_count;
            let solved = self.linear.solve_in_place(&mut self.increment);
            if self.linear.counters().factor_count != factorizations {
                // A stale solve that did not converge refactorised at this iterate.
                moved_since_factorization = 0.0;
                factorized = true;
            }
            report.solve_seconds += t0.elapsed().as_secs_f64();
            if let Err(e) = solved {
                return StepOutcome::Failed {
                    residual_norm: rn,
                    reason: e.to_string(),
                };
            }
            report.iterations += 1;
            let dn = norm(&self.increment);
            if !dn.is_finite() {
                return StepOutcome::Failed {
                    residual_norm: rn,
                    reason: "non-finite Newton increment".into(),
                };
            }
            // Converged at the round-off floor: the Newton correction of this iterate is below
            // the increment tolerance while the residual lies within 10⁴ of its tolerance. The
            // floor grows with the number of unknowns (‖r‖ ≈ 5·10⁻⁷ pN at 1.16·10⁶ DOFs, above
            // tol_r = 10⁻⁸), and there the residual no longer falls: taking the correction
            // would only start a line search through round-off (measured at 245 µm: 7 more
            // iterations of halvings per step, each with its tangent, for nothing).
            let record = move |increment_norm: f64, alpha: f64| IterationRecord {
                lambda: lambda1,
                iteration,
                residual_norm: rn,
                increment_norm,
                alpha,
                factorized,
            };
            if dn <= du_tol && rn <= 1e4 * r_tol {
                if cfg.log_iterations {
                    report.log.push(record(dn, 0.0));
                }
                return StepOutcome::Converged {
                    residual_norm: rn,
                    energy,
                };
            }
            // Line search: full step first (evaluated with the tangent, as the next iterate
            // needs it), halvings with residual only.
            let longest = self.increment.iter().fold(0.0_f64, |m, d| m.max(d.abs()));
            let mut dn = dn;
            if longest > cfg.max_increment {
                let scale = cfg.max_increment / longest;
                self.increment.iter_mut().for_each(|d| *d *= scale);
                dn *= scale;
                report.damped_iterations += 1;
            }
            let base = state.clone();
            problem.apply_increment(state, &self.increment);
            let t0 = Instant::now();
            let full = problem.evaluate(
                state,
                lambda1,
                &mut self.trial_residual,
                Some(&mut self.tangent),
            );
            report.assembly_seconds += t0.elapsed().as_secs_f64();
            let mut alpha = 1.0;
            let mut accepted_full = true;
            let full_norm = match &full {
                Ok(_) => norm(&self.trial_residual),
                Err(_) => f64::INFINITY,
            };
            if cfg.line_search
                && !(full_norm.is_finite()
                    && (full_norm <= cfg.line_search_growth * rn || rn <= r_tol * 10.0))
            {
                accepted_full = false;
                let mut found = false;
                for _ in 0..cfg.max_line_search {
                    alpha *= 0.5;
                    *state = base.clone();
                    let scaled: Vec<f64> = self.increment.iter().map(|d| alpha * d).collect();
                    problem.apply_increment(state, &scaled);
                    let t0 = Instant::now();
                    let trial = problem.evaluate(state, lambda1, &mut self.trial_residual, None);
                    report.assembly_seconds += t0.elapsed().as_secs_f64();
                    report.line_search_evaluations += 1;
                    if trial.is_ok() {
                        let tn = norm(&self.trial_residual);
                        if tn.is_finite() && tn < (1.0 - 1e-4 * alpha) * rn {
                            found = true;
                            break;
                        }
                    }
                }
                if !found {
                    // No decrease along the Newton direction: take the full step anyway if it is
                    // finite (Newton may need to climb), otherwise give up on this step.
                    if full_norm.is_finite() {
                        *state = base;
                        problem.apply_increment(state, &self.increment);
                        alpha = 1.0;
                        accepted_full = true;
                        let t0 = Instant::now();
                        let _ = problem.evaluate(
                            state,
                            lambda1,
                            &mut self.trial_residual,
                            Some(&mut self.tangent),
                        );
                        report.assembly_seconds += t0.elapsed().as_secs_f64();
                    } else {
                        *state = base;
                        return StepOutcome::Failed {
                            residual_norm: rn,
                            reason: "line search found no finite, decreasing iterate".into(),
                        };
                    }
                }
            } else if full.is_err() || !full_norm.is_finite() {
                *state = base;
                return StepOutcome::Failed {
                    residual_norm: rn,
                    reason: match full {
                        Err(e) => e.0,
                        Ok(_) => "non-finite residual after the Newton step".into(),
                    },
                };
            }
            if let Ok(e) = full {
                if accepted_full {
                    energy = e;
                }
            }
            last_increment = alpha * dn;
            if iteration == 0 {
                first_increment = dn;
            }
            moved_since_factorization += last_increment;
            last_alpha = alpha;
            step_increment_sq += last_increment * last_increment;
            if cfg.log_iterations {
                report.log.push(record(last_increment, alpha));
            }
            std::mem::swap(&mut self.residual, &mut self.trial_residual);
            have_tangent_at_state = accepted_full;
        }
        unreachable!("the loop returns at iteration == max_iterations")
    }
}

/// Euclidean norm.
pub fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}
