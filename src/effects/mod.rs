//! Effects: optional mechanisms acting on the RVE (ARCHITECTURE.md, "Effects are plugins").
//!
//! The fiber network alone is the RVE; everything else — the viscous background, later cells
//! and crosslinkers — is an [`Effect`]: one file per mechanism, registered in [`REGISTRY`]
//! under the name a scene file uses (`[effects.<name>]`). The RVE holds only the effects a
//! scene enables, so a mechanism that is not enabled has no state, no search structure and no
//! per-step work: the solver never calls code of an effect it does not hold.
//!
//! The hooks, in the order the pipeline calls them in one time step:
//! 1. [`Effect::begin_step`] with the converged state at the start of the step (before the
//!    affine predictor): freeze what the step's residual needs (drag tensors, binding lists);
//! 2. [`Effect::assemble`] at every Newton iterate: forces into the residual and their
//!    consistent tangent (6×6 blocks of the RVE's pattern);
//! 3. [`Effect::add_f_coupling`] when the macroscopic tangent is formed: ∂r/∂F at fixed
//!    unknowns, so dP/dF stays the consistent algorithmic tangent with the effect on, and
//!    [`Effect::add_start_coupling`] (∂r/∂ of the step's start state) when that tangent is
//!    chained over several time steps;
//! 4. [`Effect::after_step`] with the converged state: stochastic events, rest-length updates.
//!
//! The effect's persistent state (what a checkpoint needs) goes through
//! [`Effect::save_state`]/[`Effect::restore_state`]; its counters through [`Effect::counters`].

pub mod drag;

use nalgebra::Matrix3;

use crate::newton::ProblemError;
use crate::rve::{Rve, RveState};

/// The effects an RVE simulates, in assembly order.
pub type Effects = Vec<Box<dyn Effect>>;

/// One counter of an effect's work: a name (`"evaluations"`) and a count.
pub type Counter = (&'static str, u64);

/// An optional mechanism acting on the RVE.
pub trait Effect: Send + Sync + std::fmt::Debug {
    /// The name used in scene files and in counter names (`"drag"`).
    fn name(&self) -> &'static str;

    /// Whether the effect makes the problem time-dependent and removes the rigid-body modes
    /// (a viscous background does): then a step needs a positive duration and no node is held.
    fn is_dissipative(&self) -> bool {
        false
    }

    /// Start of a time step of `dt` seconds from the converged `state` (before the predictor).
    fn begin_step(&mut self, rve: &Rve, state: &RveState, dt: f64) -> Result<(), ProblemError>;

    /// Adds the effect's forces to `residual` (pN, pN·µm per DOF, the RVE's DOF layout) and,
    /// when given, their consistent tangent to `tangent` (the values of the RVE's block
    /// pattern, see [`crate::assembly::BlockPattern::add_block`]).
    fn assemble(
        &self,
        rve: &Rve,
        state: &RveState,
        residual: &mut [f64],
        tangent: Option<&mut [f64]>,
    ) -> Result<(), ProblemError>;

    /// Adds ∂r/∂F at fixed unknowns to the nine columns of `g` (column `voigt9(k, l)` of length
    /// `num_dofs` holds ∂r/∂F_kl, pN per unit F), for the macroscopic tangent. Effects whose
    /// forces do not depend on F at fixed nodal unknowns add nothing.
    fn add_f_coupling(&self, _rve: &Rve, _state: &RveState, _g: &mut [f64]) {}

    /// Adds ∂r/∂sₙ·δsₙ to `out` (pN, pN·µm per DOF): how the step's residual at `state`
    /// depends on the converged state sₙ the step began from, for a variation δsₙ given as
    /// nodal unknowns `du_start` (the RVE's DOF layout: µm, and rad as spatial spins) and the
    /// variation `df_start` of its F. With it the consistent tangent chains over several time
    /// steps (the derivative of a whole FMI communication step). Effects whose step does not
    /// remember its start add nothing.
    fn add_start_coupling(
        &self,
        _rve: &Rve,
        _state: &RveState,
        _du_start: &[f64],
        _df_start: &Matrix3<f64>,
        _out: &mut [f64],
    ) {
    }

    /// End of a converged time step (`state` is the new converged state).
    fn after_step(&mut self, _rve: &Rve, _state: &RveState) -> Result<(), ProblemError> {
        Ok(())
    }

    /// Work counters since construction (they are restored with the state).
    fn counters(&self) -> Vec<Counter>;

    /// The effect's persistent state (counters included), for checkpoints and FMU states.
    fn save_state(&self) -> serde_json::Value;

    /// Restores what [`Self::save_state`] returned.
    fn restore_state(&mut self, state: &serde_json::Value) -> Result<(), String>;

    /// A boxed copy (the material point clones its RVE for rollback).
    fn clone_box(&self) -> Box<dyn Effect>;
}

impl Clone for Box<dyn Effect> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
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
        Self { key: key.into(), message: message.into() }
    }
}

/// A registered effect: its scene name, a one-line summary and its constructor from the
/// scene's parameter table.
pub struct EffectSpec {
    /// Name used in scene files: `[effects.<name>]`.
    pub name: &'static str,
    /// One line for `homeostat effects` and the docs.
    pub summary: &'static str,
    /// Builds the effect from its parameter table (unknown keys, wrong types and out-of-range
    /// values are [`ParamError`]s naming the key).
    pub build: fn(&toml::Table) -> Result<Box<dyn Effect>, ParamError>,
}

/// Every effect a scene can enable. A new mechanism is one file in `src/effects/` and one
/// line here.
pub static REGISTRY: &[EffectSpec] = &[drag::SPEC];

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
