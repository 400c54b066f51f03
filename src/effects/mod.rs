//! Effects: optional mechanisms acting on the RVE (docs/MODEL.md §4–6).
//!
//! The fiber network alone is the RVE; everything else — the viscous background, cells,
//! crosslinkers — is an [`Effect`]: one file per mechanism, registered in [`REGISTRY`] under the
//! name a scene file uses (`[effects.<name>]`). The RVE holds only the effects a scene enables, so
//! a mechanism that is not enabled has no state, no search structure and no per-step work: the
//! solver never calls code of an effect it does not hold.
//!
//! What an effect may have, and where it lives:
//! - parameters and workspace (per-step caches such as frozen drag tensors) in the effect
//!   object; dropping the workspace changes no result (every hook that needs it is preceded by
//!   [`Effect::begin_step`], which rebuilds it from the state);
//! - persistent state (bonds, rest lengths, its counters) in one [`EffectState`] value inside
//!   the RVE's [`RveState`], so rollbacks, checkpoints and FMU states copy it with the rest;
//! - unknowns: *points* (3 translational unknowns each, e.g. cell centres) declared once in
//!   [`Effect::init`]; they are nodes of the RVE after the fiber nodes, so Newton's increments,
//!   step cuts and the consistent tangent cover them;
//! - elements between any nodes (a point and a material point of a beam element, two material
//!   points of two elements), declared as couplings ([`Effect::couplings`]) so that the sparsity
//!   pattern holds them, assembled through an [`Assembly`]; an element whose nodes are seen
//!   through periodic images contributes to the homogenised stress P and its tangent;
//! - the periodic spatial search ([`crate::search`]) over the beam elements, if it asks for one
//!   ([`Effect::search_request`]), handed over in the [`Ctx`];
//! - random numbers only from the keyed streams of [`Ctx::stream`] ([`crate::random`]);
//! - outputs it declares in its [`EffectSpec`] (FMU outputs `<effect>.<name>`, CSV columns).
//!
//! The hooks, in the order the pipeline calls them in one solver step:
//! 1. [`Effect::begin_step`] with the converged state at the start of the step (before the
//!    predictor): apply what happened since the last step (events decided from that converged
//!    state) — only when the step opens an event interval ([`StepInfo::opens_interval`]) —,
//!    freeze what the step's residual needs; then [`Effect::couplings`];
//! 2. [`Effect::assemble`] at every Newton iterate: forces into the residual and their
//!    consistent tangent;
//! 3. [`Effect::add_f_coupling`] when the macroscopic tangent is formed: ∂r/∂F at fixed
//!    unknowns beyond what image shifts already carry, and [`Effect::add_start_coupling`]
//!    (∂r/∂ of the step's start state) when that tangent is chained over several time steps;
//! 4. [`Effect::end_step`] with the converged state: counters of its own [`EffectState`].

/// Defines an effect module's per-thread call counter: `pub fn calls() -> u64` (documented by
/// `$doc`: the evidence that a scene without the effect runs none of its code; per thread, so
/// that tests running the effect on other threads do not count) and `fn count()`, called at the
/// top of every hook.
macro_rules! call_counter {
    ($doc:literal) => {
        thread_local! {
            static CALLS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
        }

        #[doc = $doc]
        pub fn calls() -> u64 {
            CALLS.with(|c| c.get())
        }

        fn count() {
            CALLS.with(|c| c.set(c.get() + 1));
        }
    };
}
pub(crate) use call_counter;

pub mod cells;
pub mod crosslinkers;
pub mod drag;
pub mod spring;
pub mod tether;

use std::ops::Range;

use nalgebra::{Matrix3, Vector3};

pub use crate::assembly::Assembly;
use crate::model::RveModel;
use crate::newton::ProblemError;
use crate::random::{self, StreamKey};
use crate::search::PeriodicSearch;
use crate::state::RveState;

/// Sensitivities dq/dF_T (nine columns, `voigt9` order; q's unit per unit F) of internal
/// variables an effect fixed from a state inside an interval of several time steps towards
/// one prescribed F_T (a stress fiber's rest length taken at its formation), keyed by the
/// effect. See [`crate::homogenize::TangentChain`].
pub type ChainVariables = std::collections::BTreeMap<u64, [f64; 9]>;

/// One column of how the converged state a step began from depends on F_T (see
/// [`Effect::add_start_coupling`]).
pub struct StartSensitivity<'a> {
    /// du/dF_T of the nodal unknowns (µm, rad as spatial spins per unit F), this column.
    pub du: &'a [f64],
    /// dF/dF_T of the start state's F, this column.
    pub df: Matrix3<f64>,
    /// The column, `voigt9(k, l)` for F_T's component (k, l).
    pub column: usize,
    /// The effect's internal variables fixed earlier in the interval, with their sensitivities.
    pub variables: &'a ChainVariables,
}
pub use crate::state::{decode_effect_state, EffectState};

/// The effects an RVE simulates, in assembly order.
pub type Effects = Vec<Box<dyn Effect>>;

/// The step a hook is called in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    /// The event-interval clock of the step being solved (the state's `converged_steps` + 1):
    /// the step key of random streams. The pieces of a step the solver cut share it.
    pub index: u64,
    /// Time at the start and end of the step (s).
    pub t0: f64,
    /// See `t0`.
    pub t1: f64,
    /// Duration t1 − t0 (s); 0 in a quasi-static load step.
    pub dt: f64,
    /// F at the start and at the end of the step.
    pub f0: Matrix3<f64>,
    /// See `f0`.
    pub f1: Matrix3<f64>,
    /// Whether the hook is called by the step's Newton solve (false: by a tangent evaluation
    /// after convergence, which a host may or may not ask for). Effects count work only then, so
    /// that their counters do not depend on whether anyone asked for dP/dF.
    pub solving: bool,
    /// Whether this solver step opens an event interval: it starts a step of the protocol's time
    /// grid (a solve path, or one of its planned pieces), where effects apply their kinetics and
    /// stochastic events over the time since the last interval opened. False for the later
    /// pieces of a step Newton cut: how hard a step was to solve must not change its events
    /// (their random draws, their interval), or the step's result would jump with the cuts.
    pub opens_interval: bool,
}

impl Default for StepInfo {
    fn default() -> Self {
        Self {
            index: 0,
            t0: 0.0,
            t1: 0.0,
            dt: 0.0,
            f0: Matrix3::identity(),
            f1: Matrix3::identity(),
            solving: false,
            opens_interval: true,
        }
    }
}

/// What a hook sees: the model, the step, the seed, this effect's slot and points, and the
/// spatial search when the effect asked for one. Never the RVE itself: effects depend on the
/// model and the state only.
#[derive(Clone)]
pub struct Ctx<'a> {
    /// The RVE's fixed description (geometry, elements, DOF layout).
    pub model: &'a RveModel,
    /// The step.
    pub step: StepInfo,
    /// Seed of the run's random streams.
    pub seed: u64,
    /// This effect's index in the state's effect list.
    pub slot: usize,
    /// This effect's unknown points (node indices).
    pub points: Range<usize>,
    /// The periodic search over the beam elements' centres (at the last converged state),
    /// if this effect asked for one.
    pub search: Option<&'a ElementSearch>,
}

impl<'a> Ctx<'a> {
    /// The random stream of `entity` for this effect in the current step; `sub` distinguishes
    /// draws of one entity within the step (event kinds, chemistry sub-steps).
    pub fn stream(&self, effect: &str, entity: u64, sub: u64) -> rand_chacha::ChaCha8Rng {
        random::stream(&StreamKey {
            seed: self.seed,
            effect,
            entity,
            step: self.step.index,
            sub,
        })
    }

    /// This effect's state in `state`, as its own type.
    pub fn own<'s, T: 'static>(&self, state: &'s RveState) -> Result<&'s T, ProblemError> {
        state
            .effects
            .get(self.slot)
            .and_then(|s| s.as_any().downcast_ref::<T>())
            .ok_or_else(|| {
                ProblemError(format!("effect slot {}: state of another type", self.slot))
            })
    }

    /// This effect's state in `state`, mutably.
    pub fn own_mut<'s, T: 'static>(
        &self,
        state: &'s mut RveState,
    ) -> Result<&'s mut T, ProblemError> {
        let slot = self.slot;
        state
            .effects
            .get_mut(slot)
            .and_then(|s| s.as_any_mut().downcast_mut::<T>())
            .ok_or_else(|| ProblemError(format!("effect slot {slot}: state of another type")))
    }
}

/// What an effect needs when the RVE is built.
pub struct InitCtx<'a> {
    /// The fiber model (no effect points yet for this effect).
    pub model: &'a RveModel,
    /// Seed of the run's random streams.
    pub seed: u64,
    /// This effect's slot.
    pub slot: usize,
}

impl InitCtx<'_> {
    /// The random stream of `entity` at build time (step 0).
    pub fn stream(&self, effect: &str, entity: u64, sub: u64) -> rand_chacha::ChaCha8Rng {
        random::stream(&StreamKey {
            seed: self.seed,
            effect,
            entity,
            step: 0,
            sub,
        })
    }
}

/// What [`Effect::init`] returns: the effect's unknown points and its initial state.
pub struct EffectInit {
    /// Reference positions of the effect's points (µm); may be empty.
    pub points: Vec<Vector3<f64>>,
    /// The initial state.
    pub state: Box<dyn EffectState>,
}

/// A request for the periodic search over the beam elements.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SearchRequest {
    /// Bin size (µm): about the radius of the effect's typical query.
    pub bin_size: f64,
    /// Skin (µm): the search is rebuilt when an element centre moved more than skin/2 since.
    pub skin: f64,
}

/// The periodic search over the beam elements' centres at the last converged state, with the
/// largest element radius (see [`RveModel::element_bounds`]): an element can hold a material
/// point within r of p only if its centre is within r + radius of p.
#[derive(Clone, Debug)]
pub struct ElementSearch {
    /// The cell list of element centres (index = element).
    pub search: PeriodicSearch,
    /// Bounding radius of each element (µm).
    pub radii: Vec<f64>,
    /// The largest of them (µm).
    pub max_radius: f64,
}

/// An optional mechanism acting on the RVE (see the module documentation).
pub trait Effect: Send + Sync + std::fmt::Debug {
    /// The name used in scene files, state encodings and output names (`"drag"`).
    fn name(&self) -> &'static str;

    /// Whether the effect makes the problem time-dependent and removes the rigid-body modes
    /// (a viscous background does): then a step needs a positive duration and no node is held.
    fn is_dissipative(&self) -> bool {
        false
    }

    /// Called once when the RVE is built: the effect's points and initial state.
    fn init(&mut self, ctx: &InitCtx) -> Result<EffectInit, String>;

    /// Whether the effect needs the periodic search over the beam elements.
    fn search_request(&self) -> Option<SearchRequest> {
        None
    }

    /// Node lists coupled by the effect's elements at `state` (each list: every pair of its
    /// nodes gets a block in the sparsity pattern). Called at the start of every step; the
    /// pattern is rebuilt only when a coupling is missing from it.
    fn couplings(&self, _ctx: &Ctx, _state: &RveState, _out: &mut Vec<Vec<usize>>) {}

    /// Start of a solver step from the converged `state` (before the predictor): if the step
    /// opens an event interval ([`StepInfo::opens_interval`]), apply what happened since the
    /// last one — stochastic events decided from this converged state, rest-length updates — to
    /// its own [`EffectState`] (and nothing else); then freeze what the step's residual needs in
    /// the workspace (at every step, cut pieces included).
    fn begin_step(&mut self, _ctx: &Ctx, _state: &mut RveState) -> Result<(), ProblemError> {
        Ok(())
    }

    /// Adds the effect's forces (pN, pN·µm per DOF, the RVE's DOF layout), energy and, when
    /// wanted, their consistent tangent at `state`.
    fn assemble(&self, ctx: &Ctx, state: &RveState, out: &mut Assembly)
        -> Result<(), ProblemError>;

    /// Adds ∂r/∂F at fixed unknowns to the nine columns of `g` (column `voigt9(k, l)` of length
    /// `num_dofs` holds ∂r/∂F_kl, pN per unit F) for what the image shifts of the effect's
    /// elements do not already carry (those are added by the RVE).
    fn add_f_coupling(&self, _ctx: &Ctx, _state: &RveState, _g: &mut [f64]) {}

    /// Adds ∂r/∂sₙ·δsₙ to `out` (pN, pN·µm per DOF): how the step's residual at `state`
    /// depends on the converged state sₙ the step began from, for one column of its
    /// sensitivity `start` to the interval's F_T (nodal unknowns, F, and the internal variables
    /// the effect fixed earlier in the interval). An internal variable the step fixes from sₙ
    /// (a rest length taken at a bond's formation) records its sensitivity, column
    /// `start.column`, in `variables` (which starts as `start.variables`), so that the later
    /// steps of the interval see it too. With it the consistent tangent chains over several
    /// time steps. Where such a variable changes the forces at image ends (an element across
    /// a periodic face), it changes P at fixed unknowns too: the effect adds that change of
    /// Σ r ⊗ (L∘n) over the image ends (pN·µm, the RVE divides by V₀) to `stress`. Effects
    /// whose step does not remember its start add nothing. An error (a linker whose perturbed
    /// reference is not a valid element) fails the tangent.
    fn add_start_coupling(
        &self,
        _ctx: &Ctx,
        _state: &RveState,
        _start: &StartSensitivity,
        _variables: &mut ChainVariables,
        _out: &mut [f64],
        _stress: &mut Matrix3<f64>,
    ) -> Result<(), ProblemError> {
        Ok(())
    }

    /// End of a converged solver step: `state` is the new converged state; the effect may
    /// update its own [`EffectState`]'s counters and nothing else (events belong to the start of
    /// the next step, so that the converged state's outputs belong to the bond set it was solved
    /// with).
    fn end_step(&mut self, _ctx: &Ctx, _state: &mut RveState) -> Result<(), ProblemError> {
        Ok(())
    }

    /// The values of the outputs its [`EffectSpec`] declares, in that order.
    fn outputs(&self, ctx: &Ctx, state: &RveState) -> Vec<f64>;

    /// What to draw of the effect at `state` (VTK snapshots of `homeostat run`), if anything.
    fn geometry(&self, _ctx: &Ctx, _state: &RveState) -> Option<EffectGeometry> {
        None
    }

    /// Decodes the bytes its state's [`EffectState::encode`] wrote (use
    /// [`decode_effect_state`] with the state's type), and checks the values.
    fn decode_state(&self, ctx: &Ctx, bytes: &[u8]) -> Result<Box<dyn EffectState>, String>;

    /// A boxed copy of parameters and workspace.
    fn clone_box(&self) -> Box<dyn Effect>;
}

impl Clone for Box<dyn Effect> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

/// Shapes an effect draws: points (µm) and cells over them — vertices and line segments — with
/// named values per cell (`homeostat run` writes them as `vtk/<effect>_NNNNNN.vtu`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EffectGeometry {
    /// Point positions (µm).
    pub points: Vec<Vector3<f64>>,
    /// Cells: one point index (a vertex) or two (a segment).
    pub cells: Vec<Vec<usize>>,
    /// Values per cell, by name (with the unit in the name, e.g. `force_pN`).
    pub cell_data: Vec<(&'static str, Vec<f64>)>,
}

/// A parameter error of an effect: the key inside the effect's table (empty for the table
/// itself) and what is wrong.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct ParamError {
    /// Dotted key path inside `[effects.<name>]` (e.g. `"viscosity"`).
    pub key: String,
    /// What is wrong.
    pub message: String,
}

impl ParamError {
    /// An error about `key`.
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            message: message.into(),
        }
    }
}

/// The type of a declared output or parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ValueKind {
    /// A whole number (FMI Integer).
    Integer,
    /// A real number (FMI Real).
    Real,
    /// A flag (FMI Boolean).
    Boolean,
}

/// An output an effect declares: the FMU output `<effect>.<name>` and a CSV column.
#[derive(Clone, Copy, Debug)]
pub struct OutputSpec {
    /// Name within the effect (`"bound"`).
    pub name: &'static str,
    /// Unit (FMI unit name: `"pN"`, `"pN.um"`, …), None for counts.
    pub unit: Option<&'static str>,
    /// Integer or real.
    pub kind: ValueKind,
    /// One line for the model description.
    pub description: &'static str,
}

/// A parameter of an effect the FMU exposes as `<effect>.<key>`: a key of the effect's scene
/// table that a host may override (the scene must enable the effect).
#[derive(Clone, Copy, Debug)]
pub struct ParameterSpec {
    /// Key in `[effects.<name>]`.
    pub key: &'static str,
    /// Real, integer or boolean.
    pub kind: ValueKind,
    /// Unit (FMI unit name), None if dimensionless or a count.
    pub unit: Option<&'static str>,
    /// The effect's default, the FMU's start value.
    pub start: f64,
    /// One line for the model description.
    pub description: &'static str,
}

/// A registered effect: its scene name, a one-line summary, what it outputs, which parameters
/// the FMU exposes, and its constructor from the scene's parameter table.
pub struct EffectSpec {
    /// Name used in scene files: `[effects.<name>]`.
    pub name: &'static str,
    /// One line for `homeostat effects` and the docs.
    pub summary: &'static str,
    /// Outputs, in the order [`Effect::outputs`] returns them.
    pub outputs: &'static [OutputSpec],
    /// Parameters an FMU host may set.
    pub parameters: &'static [ParameterSpec],
    /// Effects a scene must enable with this one (the cells move in the drag's fluid).
    pub requires: &'static [&'static str],
    /// Builds the effect from its parameter table (unknown keys, wrong types and out-of-range
    /// values are [`ParamError`]s naming the key).
    pub build: fn(&toml::Table) -> Result<Box<dyn Effect>, ParamError>,
}

/// Every effect a scene can enable. A new mechanism is one file in `src/effects/` and one
/// line here.
pub static REGISTRY: &[EffectSpec] = &[drag::SPEC, cells::SPEC, tether::SPEC, crosslinkers::SPEC];

/// The registered effect called `name`.
pub fn lookup(name: &str) -> Option<&'static EffectSpec> {
    REGISTRY.iter().find(|s| s.name == name)
}

/// Deserialises an effect's parameter struct from its table, naming the offending key on error.
pub fn parse_params<T: serde::de::DeserializeOwned>(table: &toml::Table) -> Result<T, ParamError> {
    let value = toml::Value::Table(table.clone());
    serde_path_to_error::deserialize(value).map_err(|e| {
        let key = e.path().to_string();
        let key = if key == "." { String::new() } else { key };
        ParamError::new(key, e.into_inner().to_string())
    })
}
