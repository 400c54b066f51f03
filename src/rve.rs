//! The periodic representative volume element as a nonlinear problem (docs/MODEL.md §3–4,
//! paper §2.5 and Appendix A2).
//!
//! [`Rve`] joins the fixed description ([`RveModel`]: box, beam elements, DOF layout) with the
//! enabled [effects](crate::effects) and the workspace of a solve (sparsity pattern, the step
//! being solved, the tangent chain, the spatial search). Everything that changes lives in the
//! [`RveState`]; dropping the workspace changes no result.
//!
//! Without a dissipative effect the RVE is quasi-static: r_int(x; F) = 0, the three rigid
//! translations removed by holding the translation of node 0 (P does not depend on it). With the
//! viscous background ([`crate::effects::drag`], docs/MODEL.md §4) it is overdamped:
//! C·(w − w_n)/Δt + r_int = 0, backward Euler, no node held.
//!
//! One solver step (λ₀ → λ₁ of the path, Δt of time): [`NonlinearProblem::begin_step`] updates
//! the spatial search to the converged start state, lets every effect apply what happened
//! since its last step (stochastic events decided from that converged state, with the exact
//! probabilities 1 − exp(−kΔt)) and freeze what the step needs, brings the sparsity pattern to
//! the effects' couplings, then predicts; Newton iterates on [`NonlinearProblem::evaluate`];
//! [`NonlinearProblem::end_step`] carries the tangent chain and the effects' counters. Events are
//! applied at the start of the next step, not at the end of the converged one, so that every
//! output of a converged state — P, its tangent, the bond counts — belongs to the bond set that
//! state was solved with.

use std::time::Instant;

use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

use crate::assembly::{self, Assembly, BlockPattern, BoundaryTerm, DOFS_PER_NODE};
use crate::beam::{BeamSection, ElementOutput};
use crate::effects::{Ctx, Effect, ElementSearch, InitCtx, SearchRequest, StepInfo};
use crate::homogenize::{voigt9, TangentChain};
use crate::linear_solver::LinearSolver;
use crate::model::{
    check_deformation_gradient, polar_decomposition, Discretisation, RveError, RveGeometry,
    RveModel,
};
use crate::newton::{NonlinearProblem, ProblemError};
use crate::rotation;
use crate::search::PeriodicSearch;
use crate::state::{decode_frame, Curvature, EffectState, RveState, StateError, StepIncrement};
use crate::structure::BeamState;

/// The step being solved (the problem's memory between `begin_step` and the iterations).
#[derive(Clone, Debug, Default)]
pub(crate) struct StepWork {
    /// The step as the effects see it.
    pub(crate) info: StepInfo,
    /// An effect's failure at the start of the step, reported by the first evaluation.
    pub(crate) effect_error: Option<ProblemError>,
    /// Path parameter at the end of the step.
    pub(crate) lambda: f64,
    /// The nodes and F at the start of the step (before the predictor), for the step's
    /// increment once it converges.
    pub(crate) start: Option<(BeamState, Matrix3<f64>)>,
}

/// How a step's first iterate is made (docs/MODEL.md §4, "Predictor"; scene key
/// `solver.predictor`: `"extrapolated"`, `"second_order"` or `"affine"`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Predictor {
    /// Keep the fluctuation w = x − F·X of the step's start: x = x₀ + ΔF·X, rotations kept.
    Affine,
    /// The affine predictor plus the last converged step's change of the fluctuation and of the
    /// rotations, scaled to this step (by Δt/Δt_last with the drag; in quasi-static mode by
    /// the projection of ΔF on ΔF_last), kept only if its residual is smaller than the affine
    /// predictor's.
    #[default]
    Extrapolated,
    /// [`Predictor::Extrapolated`], and at second order (the parabola through the last three
    /// converged states) on the steps after one whose own second-order prediction would have
    /// come closer than the first-order one: for smooth loading, where a step's first
    /// correction is then several times smaller (5–30× on the 40–100 µm networks). Keeps the last two steps' second difference in the
    /// state (six more numbers per node). Not for scenes with cells, whose steps are driven by
    /// events rather than by the load's history.
    SecondOrder,
}

/// A [`TangentChain`] carried through the steps of a path, with dF/dF_T of the path's start.
#[derive(Clone, Debug)]
pub(crate) struct PathChain {
    pub(crate) chain: TangentChain,
    /// Steps the chain went through.
    pub(crate) steps: usize,
    path_start_df: SMatrix<f64, 9, 9>,
}

/// Work counters of the RVE's workspace (not part of the state: a restore does not reset them).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WorkspaceCounters {
    /// Sparsity patterns built after the first (the effects' couplings changed).
    pub pattern_rebuilds: u64,
    /// Wall time spent building those patterns (s).
    pub pattern_seconds: f64,
    /// Builds of the spatial search (the first included).
    pub search_builds: u64,
    /// Updates of the spatial search (one per solver step).
    pub search_updates: u64,
    /// Wall time in building and updating the spatial search (s).
    pub search_seconds: f64,
    /// Steps whose extrapolated predictor was tried ([`Predictor::Extrapolated`]: the last
    /// step moved something), and those where it was kept (its residual was the smaller).
    pub predictor_trials: u64,
    /// See `predictor_trials`.
    pub predictor_extrapolations: u64,
    /// Of the kept extrapolations, those at second order (the last two steps' curvature
    /// added).
    pub predictor_second_order: u64,
}

/// Largest factor the extrapolating predictor scales the last step's increment by: a step
/// much longer than the last is predicted as at most this many of it.
const MAX_EXTRAPOLATION: f64 = 4.0;

/// Longest step, against the last, the predictor extrapolates at second order: a parabola
/// through three steps is trusted about as far as they reach.
const MAX_SECOND_ORDER: f64 = 2.0;

/// Wall time one effect's hooks took (s), summed over the solver steps since the RVE was built
/// (workspace counters: not part of the state, not restored).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EffectSeconds {
    /// [`Effect::begin_step`]: the kinetics and events, and freezing the step's data (s).
    pub begin_step: f64,
    /// [`Effect::assemble`] in the Newton iterations: forces and tangents (s).
    pub assemble: f64,
    /// [`Effect::end_step`] (s).
    pub end_step: f64,
}

impl EffectSeconds {
    /// The three together (s).
    pub fn total(&self) -> f64 {
        self.begin_step + self.assemble + self.end_step
    }
}

/// The periodic RVE as a nonlinear problem: path parameter λ ∈ [0, 1] runs the deformation
/// gradient from `f_start` to `f_end` (set with [`Rve::set_path`]) and the time over
/// `duration`.
pub struct Rve {
    /// The fixed description: box, elements, reference positions, DOF layout.
    pub model: RveModel,
    /// The effects this RVE simulates (only those a scene enabled), in assembly order.
    effects: Vec<Box<dyn Effect>>,
    /// Each effect's initial state (from its `init`).
    initial_effects: Vec<Box<dyn EffectState>>,
    seed: u64,
    pattern: BlockPattern,
    /// The effects' couplings the pattern holds (each list sorted, the lists sorted).
    couplings: Vec<Vec<usize>>,
    search: Option<ElementSearch>,
    search_request: Option<SearchRequest>,
    pub(crate) f_start: Matrix3<f64>,
    pub(crate) f_end: Matrix3<f64>,
    pub(crate) duration: f64,
    /// Planned pieces of the current path (its protocol steps; 1 but for multi-step loading):
    /// their boundaries open the effects' event intervals, the cuts Newton adds do not.
    pub(crate) path_pieces: usize,
    pub(crate) step: StepWork,
    /// A first iterate for the next single-step solve (mixed control re-solving the same time
    /// step with an updated F): used once, instead of the affine predictor from the step start.
    pub(crate) warm_start: Option<RveState>,
    /// When set, every converged step carries the tangent chain on (see [`Rve::begin_chain`]).
    pub(crate) chain: Option<PathChain>,
    counters: WorkspaceCounters,
    /// Per effect, in effect order.
    effect_seconds: Vec<EffectSeconds>,
    predictor: Predictor,
}

impl Rve {
    /// Builds the RVE from a periodic geometry with the given effects; `seed` keys the effects'
    /// random streams.
    pub fn new(
        geometry: &RveGeometry,
        section: BeamSection,
        discretisation: Discretisation,
        mut effects: Vec<Box<dyn Effect>>,
        seed: u64,
    ) -> Result<Self, RveError> {
        let mut model = RveModel::new(geometry, section, discretisation)?;
        let mut initial_effects = Vec::with_capacity(effects.len());
        for (slot, e) in effects.iter_mut().enumerate() {
            let init = e
                .init(&InitCtx {
                    model: &model,
                    seed,
                    slot,
                })
                .map_err(|message| RveError::Effect {
                    effect: e.name().into(),
                    message,
                })?;
            model.add_points(e.name(), &init.points);
            initial_effects.push(init.state);
        }
        let search_request = effects
            .iter()
            .filter_map(|e| e.search_request())
            .reduce(|a, b| SearchRequest {
                bin_size: a.bin_size.min(b.bin_size),
                skin: a.skin.min(b.skin),
            });
        let pattern = BlockPattern::new(
            model.num_nodes(),
            model.elements.iter().map(|e| e.nodes.clone()).collect(),
        )?;
        let effect_seconds = vec![EffectSeconds::default(); effects.len()];
        let mut rve = Self {
            model,
            effects,
            initial_effects,
            seed,
            pattern,
            couplings: Vec::new(),
            search: None,
            search_request,
            f_start: Matrix3::identity(),
            f_end: Matrix3::identity(),
            duration: 0.0,
            path_pieces: 1,
            step: StepWork::default(),
            warm_start: None,
            chain: None,
            counters: WorkspaceCounters::default(),
            effect_seconds,
            predictor: Predictor::default(),
        };
        let reference = rve.reference_state();
        rve.sync_pattern(&reference)
            .map_err(|e| RveError::Invalid(e.0))?;
        rve.counters.pattern_rebuilds = 0;
        rve.counters.pattern_seconds = 0.0;
        Ok(rve)
    }

    /// Reference volume V₀ = L₁L₂L₃ (µm³).
    pub fn volume(&self) -> f64 {
        self.model.volume()
    }

    /// Number of nodes (network, fiber-interior, effect points).
    pub fn num_nodes(&self) -> usize {
        self.model.num_nodes()
    }

    /// The seed of the effects' random streams.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The stress-free reference state (F = I, t = 0, the effects' initial states).
    pub fn reference_state(&self) -> RveState {
        RveState {
            nodes: BeamState {
                positions: self.model.reference_positions.clone(),
                triads: vec![UnitQuaternion::identity(); self.num_nodes()],
            },
            f: Matrix3::identity(),
            time: 0.0,
            step: 0,
            converged_steps: 0,
            seed: self.seed,
            counters: Default::default(),
            effects: self.initial_effects.clone(),
            last_increment: None,
        }
    }

    /// How steps make their first iterate (default [`Predictor::Extrapolated`]).
    pub fn set_predictor(&mut self, predictor: Predictor) {
        self.predictor = predictor;
    }

    /// The predictor in use.
    pub fn predictor(&self) -> Predictor {
        self.predictor
    }

    /// The extrapolating predictor ([`Predictor::Extrapolated`]) on `state`, which holds the
    /// affine predictor of a step of ΔF = `df` over `dt` (s) ending at `lambda1`: adds the last
    /// step's change of the fluctuation and of the rotations, scaled to this step — and, when
    /// the last step showed that it pays, the last two steps' curvature (second order) — and
    /// keeps it only if it lowers ‖r‖. Two residual evaluations when the last step moved
    /// something and its scale applies (same kind of step: both with or both without the
    /// drag); nothing otherwise (a step at rest, the first step).
    fn extrapolate(&mut self, state: &mut RveState, df: Matrix3<f64>, dt: f64, lambda1: f64) {
        let Some(inc) = state.last_increment.take() else {
            return;
        };
        let scale = extrapolation_scale(&inc, &df, dt);
        if scale > 0.0 && scale.is_finite() && !inc.is_zero() {
            let scale = scale.min(MAX_EXTRAPOLATION);
            self.counters.predictor_trials += 1;
            let mut r = vec![0.0; self.num_nodes() * 6];
            let norm = crate::newton::norm;
            if NonlinearProblem::evaluate(self, state, lambda1, &mut r, None).is_ok() {
                let affine_norm = norm(&r);
                let affine = state.nodes.clone();
                let second = inc
                    .curvature
                    .as_ref()
                    .filter(|c| c.pays && scale <= MAX_SECOND_ORDER)
                    .filter(|_| self.predictor == Predictor::SecondOrder);
                let nodes = &mut state.nodes;
                match second {
                    // The parabola through the last three converged states, at h = s·hₙ past
                    // the last: Δ = s·Δₙ + s(s + 1)/(1 + hₙ₋₁/hₙ)·(Δₙ − (hₙ/hₙ₋₁)·Δₙ₋₁).
                    Some(c) => {
                        let k = parabola_weight(scale, c.ratio);
                        for (i, (x, q)) in nodes
                            .positions
                            .iter_mut()
                            .zip(&mut nodes.triads)
                            .enumerate()
                        {
                            *x += inc.dw[i] * scale + c.d2w[i] * k;
                            let w = inc.dq[i].scaled_axis() * scale + c.d2q[i] * k;
                            *q = UnitQuaternion::from_scaled_axis(w) * *q;
                        }
                    }
                    None => {
                        for ((x, q), (dw, dq)) in nodes
                            .positions
                            .iter_mut()
                            .zip(nodes.triads.iter_mut())
                            .zip(inc.dw.iter().zip(&inc.dq))
                        {
                            *x += dw * scale;
                            *q = dq.powf(scale) * *q;
                        }
                    }
                }
                let kept = NonlinearProblem::evaluate(self, state, lambda1, &mut r, None).is_ok()
                    && norm(&r) < affine_norm;
                if kept {
                    self.counters.predictor_extrapolations += 1;
                    self.counters.predictor_second_order += u64::from(second.is_some());
                } else {
                    state.nodes = affine;
                }
            }
        }
        state.last_increment = Some(inc);
    }

    /// The tangent's sparsity pattern.
    pub fn block_pattern(&self) -> &BlockPattern {
        &self.pattern
    }

    /// Work counters of the workspace (pattern rebuilds, search builds).
    pub fn workspace_counters(&self) -> WorkspaceCounters {
        self.counters
    }

    /// Wall time each effect's hooks took since the RVE was built, by effect name (the cost of
    /// the effects a scene enabled, against the mechanics' assembly and solves in the counters).
    pub fn effect_seconds(&self) -> Vec<(&'static str, EffectSeconds)> {
        self.effects
            .iter()
            .map(|e| e.name())
            .zip(self.effect_seconds.iter().copied())
            .collect()
    }

    /// Whether the RVE is quasi-static (no dissipative effect): then steps take no time and
    /// node 0's translation is held.
    pub fn is_quasi_static(&self) -> bool {
        !self.effects.iter().any(|e| e.is_dissipative())
    }

    /// The effects, in state order.
    pub fn effects(&self) -> &[Box<dyn Effect>] {
        &self.effects
    }

    /// The effect called `name`, if this RVE simulates it.
    pub fn effect(&self, name: &str) -> Option<&dyn Effect> {
        self.effects
            .iter()
            .find(|e| e.name() == name)
            .map(|e| e.as_ref())
    }

    /// The effects' names, in state order.
    pub fn effect_names(&self) -> Vec<&'static str> {
        self.effects.iter().map(|e| e.name()).collect()
    }

    /// Adds an effect for a while (the pseudo-transient relaxation's drag): its initial state
    /// is appended to `state`. It must declare no points. Undo with [`Self::pop_effect`].
    pub(crate) fn push_effect(
        &mut self,
        mut effect: Box<dyn Effect>,
        state: &mut RveState,
    ) -> Result<(), RveError> {
        let slot = self.effects.len();
        let init = effect
            .init(&InitCtx {
                model: &self.model,
                seed: self.seed,
                slot,
            })
            .map_err(|message| RveError::Effect {
                effect: effect.name().into(),
                message,
            })?;
        if !init.points.is_empty() {
            return Err(RveError::Effect {
                effect: effect.name().into(),
                message: "a temporary effect cannot have points".into(),
            });
        }
        state.effects.push(init.state);
        self.effects.push(effect);
        Ok(())
    }

    /// Removes the effect [`Self::push_effect`] added, and its state from `state`.
    pub(crate) fn pop_effect(&mut self, state: &mut RveState) {
        self.effects.pop();
        state.effects.truncate(self.effects.len());
    }

    /// The context of effect `slot` for the current step.
    pub(crate) fn ctx(&self, slot: usize) -> Ctx<'_> {
        self.ctx_with(
            slot,
            self.effects
                .get(slot)
                .is_some_and(|e| e.search_request().is_some()),
        )
    }

    /// [`Self::ctx`], usable while the effects are taken out of `self` (hooks that mutate them).
    fn ctx_with(&self, slot: usize, wants_search: bool) -> Ctx<'_> {
        Ctx {
            model: &self.model,
            step: self.step.info,
            seed: self.seed,
            slot,
            points: self
                .model
                .points
                .get(slot)
                .map_or(0..0, |p| p.nodes.clone()),
            search: self.search.as_ref().filter(|_| wants_search),
        }
    }

    /// Brings the sparsity pattern to the effects' couplings at `state` (done at the start of
    /// every step and before every tangent): rebuilt (a new pattern id, so the linear solver
    /// re-analyses) only when the set of couplings changed.
    pub fn sync_pattern(&mut self, state: &RveState) -> Result<(), ProblemError> {
        if self.effects.is_empty() {
            return Ok(());
        }
        let mut couplings = Vec::new();
        for slot in 0..self.effects.len() {
            self.effects[slot].couplings(&self.ctx(slot), state, &mut couplings);
        }
        for c in &mut couplings {
            c.sort_unstable();
            c.dedup();
        }
        couplings.retain(|c| c.len() > 1);
        couplings.sort();
        couplings.dedup();
        if couplings == self.couplings {
            return Ok(());
        }
        let started = Instant::now();
        self.pattern = BlockPattern::with_couplings(
            self.model.num_nodes(),
            self.model
                .elements
                .iter()
                .map(|e| e.nodes.clone())
                .collect(),
            &couplings,
        )
        .map_err(|e| ProblemError(format!("sparsity pattern: {e}")))?;
        self.couplings = couplings;
        self.counters.pattern_rebuilds += 1;
        self.counters.pattern_seconds += started.elapsed().as_secs_f64();
        Ok(())
    }

    /// Updates the spatial search over the element centres at `state` (if an effect asked).
    fn update_search(&mut self, state: &RveState) {
        let Some(req) = self.search_request else {
            return;
        };
        let started = Instant::now();
        let n = self.model.elements.len();
        let mut centres = Vec::with_capacity(n);
        let mut radii = Vec::with_capacity(n);
        for e in 0..n {
            let (c, r) = self.model.element_bounds(e, state);
            centres.push(c);
            radii.push(r);
        }
        let max_radius = radii.iter().copied().fold(0.0, f64::max);
        let es = self.search.get_or_insert_with(|| ElementSearch {
            search: PeriodicSearch::new(
                self.model.box_lengths,
                req.bin_size.max(max_radius),
                req.skin,
            ),
            radii: Vec::new(),
            max_radius: 0.0,
        });
        es.search.update(&state.f, &centres);
        es.radii = radii;
        es.max_radius = max_radius;
        self.counters.search_builds = es.search.builds();
        self.counters.search_updates = es.search.updates();
        self.counters.search_seconds += started.elapsed().as_secs_f64();
    }

    /// Sets the path of the next solve: F from `f_start` to `f_end` over `duration` seconds
    /// (may be 0 when quasi-static).
    pub fn set_path(
        &mut self,
        f_start: Matrix3<f64>,
        f_end: Matrix3<f64>,
        duration: f64,
    ) -> Result<(), RveError> {
        check_deformation_gradient(&f_end)?;
        check_deformation_gradient(&f_start)?;
        let positive = duration.is_finite() && duration > 0.0;
        if !self.is_quasi_static() && !positive {
            return Err(RveError::Invalid(format!(
                "overdamped step needs a positive duration, got {duration}"
            )));
        }
        if !(duration.is_finite() && duration >= 0.0) {
            return Err(RveError::Invalid(format!(
                "step duration must be finite and ≥ 0, got {duration}"
            )));
        }
        self.f_start = f_start;
        self.f_end = f_end;
        self.duration = duration;
        if let Some(c) = &mut self.chain {
            c.path_start_df = c.chain.df;
        }
        Ok(())
    }

    /// Whether λ is a boundary of the path's planned pieces (to round-off of Newton's λ sums).
    fn on_protocol_grid(&self, lambda: f64) -> bool {
        let n = self.path_pieces.max(1) as f64;
        let x = lambda * n;
        (x - x.round()).abs() <= 1e-9 * n
    }

    /// Starts a tangent chain at the current converged state: from here on every converged
    /// step updates dP/dF_T and du/dF_T, F_T being the `f_end` of the paths that follow (one
    /// or several, each starting where the last ended). Costs one tangent (a factorisation and
    /// nine solves) per step; `Rve::take_chain` ends it.
    pub(crate) fn begin_chain(&mut self) {
        self.chain = Some(PathChain {
            chain: TangentChain::start(self.pattern.num_dofs()),
            steps: 0,
            path_start_df: SMatrix::zeros(),
        });
    }

    /// Ends the tangent chain and returns it (None if none was started).
    pub(crate) fn take_chain(&mut self) -> Option<PathChain> {
        self.chain.take()
    }

    /// dF(λ)/dF_T along the current path, where F(λ) = [`Self::f_at`] with the path's start
    /// depending on F_T through `start_df` and its end being F_T: exact at λ = 1 (the identity);
    /// inside a path (a cut step), central differences of the smooth polar interpolation
    /// (relative error ~1e-10).
    fn path_df(&self, lambda: f64, start_df: &SMatrix<f64, 9, 9>) -> SMatrix<f64, 9, 9> {
        if lambda == 1.0 {
            return SMatrix::identity();
        }
        let eps = 1e-5;
        let mut j = SMatrix::<f64, 9, 9>::zeros();
        for c in 0..9 {
            let d0 = Matrix3::from_fn(|i, k| start_df[(voigt9(i, k), c)]);
            let d1 = Matrix3::from_fn(|i, k| if voigt9(i, k) == c { 1.0 } else { 0.0 });
            let plus = path_f(&(self.f_start + d0 * eps), &(self.f_end + d1 * eps), lambda);
            let minus = path_f(&(self.f_start - d0 * eps), &(self.f_end - d1 * eps), lambda);
            let col = (plus - minus) / (2.0 * eps);
            for i in 0..3 {
                for k in 0..3 {
                    j[(voigt9(i, k), c)] = col[(i, k)];
                }
            }
        }
        j
    }

    /// F along the path: rotation interpolated along the geodesic, stretch linearly
    /// (F = R·U, polar decomposition), so det F > 0 all the way even for large rotations,
    /// where the straight line between F₀ and F₁ may pass through singular F.
    pub fn f_at(&self, lambda: f64) -> Matrix3<f64> {
        path_f(&self.f_start, &self.f_end, lambda)
    }

    /// Internal forces (and tangent) of all beam elements; returns their strain energy (pN·µm).
    pub fn assemble_internal(
        &self,
        state: &RveState,
        residual: &mut [f64],
        tangent: Option<&mut [f64]>,
    ) -> Result<f64, ProblemError> {
        assembly::assemble_with(
            &self.pattern,
            ElementOutput::default,
            |scratch, e, out, want| self.model.eval_element(scratch, e, state, out, want),
            residual,
            tangent,
        )
    }

    /// Stored energy (pN·µm): the network's strain energy plus what the effects store (springs,
    /// linkers; the drag stores none).
    pub fn energy(&self, state: &RveState) -> Result<f64, ProblemError> {
        let mut r = vec![0.0; self.pattern.num_dofs()];
        let mut energy = self.assemble_internal(state, &mut r, None)?;
        let mut sink = Assembly::new(&self.pattern, &mut r, None);
        for slot in 0..self.effects.len() {
            if !self.effects[slot].is_dissipative() {
                self.effects[slot].assemble(&self.ctx(slot), state, &mut sink)?;
            }
        }
        energy += sink.energy();
        Ok(energy)
    }

    /// The contributions of every element that crosses the periodic faces (beam elements and
    /// the effects' elements) at `state`, with their tangents if `with_tangent`.
    pub(crate) fn boundary_terms(
        &self,
        state: &RveState,
        with_tangent: bool,
    ) -> Result<Vec<BoundaryTerm>, ProblemError> {
        let mut terms = Vec::new();
        let mut scratch = ElementOutput::default();
        let mut out = assembly::LocalContribution::new_empty();
        for (e, el) in self.model.elements.iter().enumerate() {
            if !el.has_image() {
                continue;
            }
            self.model
                .eval_element(&mut scratch, e, state, &mut out, with_tangent)?;
            let m = DOFS_PER_NODE * el.nodes.len();
            terms.push(BoundaryTerm {
                nodes: el.nodes.clone(),
                shifts: el.shifts.clone(),
                residual: out.residual[..m].to_vec(),
                tangent: with_tangent.then(|| out.tangent[..m * m].to_vec()),
            });
        }
        let mut sink = Assembly::boundary_only(&self.pattern, &mut terms, with_tangent);
        for slot in 0..self.effects.len() {
            self.effects[slot].assemble(&self.ctx(slot), state, &mut sink)?;
        }
        Ok(terms)
    }

    /// Homogenised first Piola–Kirchhoff stress P = (1/V₀) Σ_images f_img ⊗ (L∘n) (Pa), from
    /// the forces of the elements — fibers and effects' elements — that reach across the
    /// periodic faces.
    pub fn stress(&self, state: &RveState) -> Result<Matrix3<f64>, ProblemError> {
        let mut p = Matrix3::zeros();
        for term in self.boundary_terms(state, false)? {
            for (k, s) in term.shifts.iter().enumerate() {
                if *s != [0, 0, 0] {
                    let f = Vector3::new(
                        term.residual[6 * k],
                        term.residual[6 * k + 1],
                        term.residual[6 * k + 2],
                    );
                    p += f * self.model.lattice(s).transpose();
                }
            }
        }
        Ok(p / self.volume())
    }

    /// The effects' outputs at `state`, as (`<effect>.<name>`, value) in registry declaration
    /// order.
    pub fn effect_outputs(&self, state: &RveState) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        for (slot, e) in self.effects.iter().enumerate() {
            let Some(spec) = crate::effects::lookup(e.name()) else {
                continue;
            };
            let values = e.outputs(&self.ctx(slot), state);
            for (o, v) in spec.outputs.iter().zip(values) {
                out.push((format!("{}.{}", e.name(), o.name), v));
            }
        }
        out
    }

    /// What each effect draws at `state`: (effect name, geometry), for those that draw.
    pub fn effect_geometry(
        &self,
        state: &RveState,
    ) -> Vec<(&'static str, crate::effects::EffectGeometry)> {
        self.effects
            .iter()
            .enumerate()
            .filter_map(|(slot, e)| e.geometry(&self.ctx(slot), state).map(|g| (e.name(), g)))
            .collect()
    }

    /// The versioned bytes of `state` (see [`RveState::encode`]).
    pub fn encode_state(&self, state: &RveState) -> Result<Vec<u8>, String> {
        state.encode(self.model.fingerprint(), &self.effect_names())
    }

    /// Decodes state bytes written by [`Self::encode_state`] for this RVE and validates every
    /// field: the frame (magic, version, fingerprint, checksum), the mechanical part (see
    /// `StateWire::into_state`), the seed, and each effect's part (decoded and checked by the
    /// effect). Nothing is changed here: the caller installs the state.
    pub fn decode_state(&self, bytes: &[u8]) -> Result<RveState, StateError> {
        let wire = decode_frame(bytes, self.model.fingerprint())?;
        if wire.seed != self.seed {
            return Err(StateError::Invalid(format!(
                "saved with seed {}, this RVE has seed {}",
                wire.seed, self.seed
            )));
        }
        let names = self.effect_names();
        let saved: Vec<&str> = wire.effects.iter().map(|(n, _)| n.as_str()).collect();
        if saved != names {
            return Err(StateError::Invalid(format!(
                "effects {saved:?} in the state, {names:?} here"
            )));
        }
        let mut effects = Vec::with_capacity(names.len());
        for (slot, (name, bytes)) in wire.effects.iter().enumerate() {
            let e = self.effects[slot]
                .decode_state(&self.ctx(slot), bytes)
                .map_err(|m| StateError::Invalid(format!("{name}: {m}")))?;
            effects.push(e);
        }
        // Positions: a fluctuation beyond 10⁴ box lengths is no state a solve can reach.
        let bound = 1e4
            * (self.model.box_lengths.norm() + 1.0)
            * (1.0 + wire.f.iter().map(|v| v.abs()).sum::<f64>());
        wire.into_state(self.num_nodes(), bound, effects)
    }
}

impl NonlinearProblem for Rve {
    type State = RveState;

    fn pattern(&self) -> &BlockPattern {
        &self.pattern
    }

    fn begin_step(&mut self, state: &mut RveState, lambda0: f64, lambda1: f64) {
        let f0 = self.f_at(lambda0);
        let f1 = self.f_at(lambda1);
        let dt = if self.is_quasi_static() {
            0.0
        } else {
            (lambda1 - lambda0) * self.duration
        };
        self.step.info = StepInfo {
            index: state.converged_steps + 1,
            t0: state.time,
            t1: state.time + dt,
            dt,
            f0: state.f,
            f1,
            solving: true,
            opens_interval: self.on_protocol_grid(lambda0),
        };
        self.step.effect_error = None;
        self.step.lambda = lambda1;
        // Effects see the converged state of the last step (before the predictor): they apply
        // what happened since (events) and freeze what the step needs, so nothing depends on the
        // new F and the step's tangent stays exact.
        self.update_search(state);
        let mut effects = std::mem::take(&mut self.effects);
        for (slot, e) in effects.iter_mut().enumerate() {
            let started = Instant::now();
            if let Err(err) =
                e.begin_step(&self.ctx_with(slot, e.search_request().is_some()), state)
            {
                self.step.effect_error.get_or_insert(ProblemError(format!(
                    "{}: {}",
                    e.name(),
                    err.0
                )));
            }
            self.effect_seconds[slot].begin_step += started.elapsed().as_secs_f64();
        }
        self.effects = effects;
        if let Err(e) = self.sync_pattern(state) {
            self.step.effect_error.get_or_insert(e);
        }
        // Only the extrapolating predictor reads the step's increment: an affine scene neither
        // copies the nodes nor carries the increment in its state.
        self.step.start =
            (self.predictor != Predictor::Affine).then(|| (state.nodes.clone(), state.f));
        state.time += dt;
        // Affine predictor: keep the fluctuation w = x − F·X (of the warm start if one is set
        // for this whole-path step, else of the step start).
        let warm = if lambda0 == 0.0 && lambda1 == 1.0 {
            self.warm_start.take()
        } else {
            None
        };
        match warm.filter(|w| w.nodes.positions.len() == state.nodes.positions.len()) {
            Some(w) => {
                let df = f1 - w.f;
                for ((x, xw), xr) in state
                    .nodes
                    .positions
                    .iter_mut()
                    .zip(&w.nodes.positions)
                    .zip(&self.model.reference_positions)
                {
                    *x = xw + df * xr;
                }
                state.nodes.triads.clone_from(&w.nodes.triads);
            }
            None => {
                let df = f1 - f0;
                for (x, xr) in state
                    .nodes
                    .positions
                    .iter_mut()
                    .zip(&self.model.reference_positions)
                {
                    *x += df * xr;
                }
                state.f = f1;
                if self.predictor != Predictor::Affine {
                    self.extrapolate(state, df, dt, lambda1);
                }
            }
        }
        state.f = f1;
    }

    fn end_step(
        &mut self,
        state: &mut RveState,
        linear: &mut LinearSolver,
    ) -> Result<(), ProblemError> {
        // The chain first: it needs the effects' data of the step just converged.
        if let Some(mut c) = self.chain.take() {
            let df = self.path_df(self.step.lambda, &c.path_start_df);
            let result = self.chained_tangent(state, linear, &df, Some(&c.chain));
            match result {
                Ok(next) => {
                    c.chain = next;
                    c.steps += 1;
                    self.chain = Some(c);
                }
                Err(e) => {
                    self.chain = Some(c);
                    return Err(ProblemError(format!("tangent chain: {}", e.0)));
                }
            }
        }
        let mut effects = std::mem::take(&mut self.effects);
        let mut result = Ok(());
        for (slot, e) in effects.iter_mut().enumerate() {
            let started = Instant::now();
            let outcome = e.end_step(&self.ctx_with(slot, e.search_request().is_some()), state);
            self.effect_seconds[slot].end_step += started.elapsed().as_secs_f64();
            if let Err(err) = outcome {
                result = Err(ProblemError(format!("{}: {}", e.name(), err.0)));
                break;
            }
        }
        self.effects = effects;
        if result.is_ok() && self.on_protocol_grid(self.step.lambda) {
            state.converged_steps += 1;
        }
        if result.is_ok() {
            let before = state.last_increment.take();
            state.last_increment = self.step.start.take().map(|(start, f0)| {
                let x0 = &self.model.reference_positions;
                let mut inc = StepIncrement {
                    dw: (0..x0.len())
                        .map(|i| {
                            (state.nodes.positions[i] - state.f * x0[i])
                                - (start.positions[i] - f0 * x0[i])
                        })
                        .collect(),
                    dq: state
                        .nodes
                        .triads
                        .iter()
                        .zip(&start.triads)
                        .map(|(q1, q0)| q1 * q0.inverse())
                        .collect(),
                    df: state.f - f0,
                    dt: self.step.info.dt,
                    curvature: None,
                };
                if self.predictor == Predictor::SecondOrder {
                    inc.curvature = before.and_then(|b| second_difference(&b, &inc));
                }
                inc
            });
        }
        result
    }

    fn evaluate(
        &mut self,
        state: &RveState,
        _lambda: f64,
        residual: &mut [f64],
        mut tangent: Option<&mut [f64]>,
    ) -> Result<f64, ProblemError> {
        if let Some(e) = &self.step.effect_error {
            return Err(e.clone());
        }
        let mut energy = self.assemble_internal(state, residual, tangent.as_deref_mut())?;
        {
            let mut sink = Assembly::new(&self.pattern, residual, tangent.as_deref_mut());
            for slot in 0..self.effects.len() {
                let started = Instant::now();
                self.effects[slot].assemble(&self.ctx(slot), state, &mut sink)?;
                self.effect_seconds[slot].assemble += started.elapsed().as_secs_f64();
            }
            energy += sink.energy();
        }
        if self.is_quasi_static() {
            for d in 0..3 {
                residual[d] = 0.0;
                if let Some(t) = tangent.as_deref_mut() {
                    self.pattern.constrain_dof(t, d);
                }
            }
        }
        // The effects' points have no rotational unknowns: hold them.
        for points in &self.model.points {
            for node in points.nodes.clone() {
                for d in 3..6 {
                    residual[6 * node + d] = 0.0;
                    if let Some(t) = tangent.as_deref_mut() {
                        self.pattern.constrain_dof(t, 6 * node + d);
                    }
                }
            }
        }
        Ok(energy)
    }

    fn apply_increment(&self, state: &mut RveState, du: &[f64]) {
        for (node, d) in du.chunks_exact(DOFS_PER_NODE).enumerate() {
            state.nodes.positions[node] += Vector3::new(d[0], d[1], d[2]);
            if d[3] != 0.0 || d[4] != 0.0 || d[5] != 0.0 {
                state.nodes.triads[node] = rotation::rotate_spatial(
                    &state.nodes.triads[node],
                    &Vector3::new(d[3], d[4], d[5]),
                );
            }
        }
    }

    /// The nodes, F and the event clock. Time and the pipeline's step count are left out (the
    /// pipeline sets them after a solve), and so are the effects' states: a factorisation kept
    /// across solves is only a preconditioner (GMRES solves against the current matrix), so
    /// what the hash leaves out can change the bits of an answer, never its accuracy.
    fn fingerprint(&self, state: &RveState) -> Option<u64> {
        use std::hash::{Hash, Hasher};
        let mut h = std::hash::DefaultHasher::new();
        let numbers = state
            .nodes
            .positions
            .iter()
            .flat_map(|p| p.iter().copied())
            .chain(
                state
                    .nodes
                    .triads
                    .iter()
                    .flat_map(|q| q.coords.iter().copied()),
            )
            .chain(state.f.iter().copied());
        for x in numbers {
            x.to_bits().hash(&mut h);
        }
        state.converged_steps.hash(&mut h);
        Some(h.finish())
    }
}

/// F at λ on the path from `f0` to `f1`: rotation along the geodesic, stretch linearly (see
/// [`Rve::f_at`]).
fn path_f(f0: &Matrix3<f64>, f1: &Matrix3<f64>, lambda: f64) -> Matrix3<f64> {
    if lambda == 0.0 {
        return *f0;
    }
    if lambda == 1.0 {
        return *f1;
    }
    let (r0, u0) = polar_decomposition(f0);
    let (r1, u1) = polar_decomposition(f1);
    // Robust to R slightly off orthogonal (round-off of the SVD).
    let rel = UnitQuaternion::from_matrix(&(r1 * r0.transpose()));
    let r = rotation::exp_map(&(rotation::log_map(&rel) * lambda))
        .to_rotation_matrix()
        .into_inner()
        * r0;
    r * (u0 * (1.0 - lambda) + u1 * lambda)
}

/// How many of step `last` a step of ΔF = `df` over `dt` (s) is, s = hₙ₊₁/hₙ for the
/// extrapolating predictors (docs/MODEL.md §4): with the drag Δt/Δt_last (the fluctuation moves
/// at the rate it moved), in quasi-static mode the projection ⟨ΔF, ΔF_last⟩/‖ΔF_last‖² (it
/// follows the load); 0 when the two steps are of different kinds or the last had no length.
fn extrapolation_scale(last: &StepIncrement, df: &Matrix3<f64>, dt: f64) -> f64 {
    if dt > 0.0 && last.dt > 0.0 {
        dt / last.dt
    } else if dt == 0.0 && last.dt == 0.0 && last.df.norm_squared() > 0.0 {
        df.dot(&last.df) / last.df.norm_squared()
    } else {
        0.0
    }
}

/// The weight of the curvature Cₙ = Δₙ − Δₙ₋₁/r in the second-order prediction
/// Δₙ₊₁ = s·Δₙ + w·Cₙ of the parabola through the last three states, for a next step of s = hₙ₊₁/hₙ
/// and the last two of r = hₙ₋₁/hₙ: w = s(s + 1)/(r + 1) (exact for motion quadratic in h).
fn parabola_weight(s: f64, r: f64) -> f64 {
    s * (s + 1.0) / (r + 1.0)
}

/// The curvature of step `new` after step `last` (see [`Curvature`]), with the retrospective
/// test of whether the second-order prediction of `new` (from `last` and its own curvature)
/// came closer to it than the first-order one; `None` when `last` moved nothing or `new` is
/// not a step forward of the same kind ([`extrapolation_scale`] not positive).
fn second_difference(last: &StepIncrement, new: &StepIncrement) -> Option<Curvature> {
    let s = extrapolation_scale(last, &new.df, new.dt);
    if !(s > 0.0 && s.is_finite()) || last.is_zero() {
        return None;
    }
    let d2w: Vec<Vector3<f64>> = new
        .dw
        .iter()
        .zip(&last.dw)
        .map(|(n, l)| n - l * s)
        .collect();
    let d2q = new
        .dq
        .iter()
        .zip(&last.dq)
        .map(|(n, l)| n.scaled_axis() - l.scaled_axis() * s)
        .collect();
    // d2w is the first-order prediction's error; the second order's adds the last curvature.
    let pays = last.curvature.as_ref().is_some_and(|c| {
        let k = parabola_weight(s, c.ratio);
        let first: f64 = d2w.iter().map(|d| d.norm_squared()).sum();
        let second: f64 = d2w
            .iter()
            .zip(&c.d2w)
            .map(|(d, cl)| (d - cl * k).norm_squared())
            .sum();
        second < first
    });
    Some(Curvature {
        d2w,
        d2q,
        ratio: 1.0 / s,
        pays,
    })
}

#[cfg(test)]
mod tests {
    use super::parabola_weight;

    /// For motion quadratic in the step measure, x(h) = a + b·h + c·h², the second-order
    /// prediction of the next increment from the last two is exact, whatever the three steps'
    /// lengths.
    #[test]
    fn the_parabola_weight_predicts_quadratic_motion_exactly() {
        let x = |h: f64| 0.3 - 1.7 * h + 2.9 * h * h;
        for (h1, h2, h3) in [
            (1.0, 1.0, 1.0),
            (0.5, 1.0, 2.0),
            (1.3, 0.4, 0.9),
            (2.0, 1.0, 0.25),
        ] {
            let (t0, t1, t2, t3) = (0.2, 0.2 + h1, 0.2 + h1 + h2, 0.2 + h1 + h2 + h3);
            let (d1, d2, d3) = (x(t1) - x(t0), x(t2) - x(t1), x(t3) - x(t2));
            let (s, r) = (h3 / h2, h1 / h2);
            let predicted = s * d2 + parabola_weight(s, r) * (d2 - d1 / r);
            assert!(
                (predicted - d3).abs() <= 1e-12 * d3.abs().max(1.0),
                "steps {h1}, {h2}, {h3}: {predicted} vs {d3}"
            );
            // …and the first-order one is not (the case tests something).
            assert!((s * d2 - d3).abs() > 1e-3, "{h1}, {h2}, {h3}");
        }
    }
}
