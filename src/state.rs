//! The one state of a simulation: everything a restart needs, in one value.
//!
//! [`RveState`] holds the nodal unknowns (fiber nodes and the effects' points), the macroscopic
//! F, the time, the step counters, the seed, the pipeline's work counters and one
//! [`EffectState`] per enabled effect (bonds, rest lengths, the effect's counters). Effect
//! objects hold only parameters and workspace, so a copy of this value *is* a snapshot: the
//! solver's step cuts and transactions, mixed control's re-solves, checkpoints and FMU states
//! (fmi2GetFMUstate) are all copies of it, and one encoding ([`RveState::encode`], versioned,
//! checksummed) serves checkpoints and fmi2SerializeFMUstate. Decoding is done by the RVE,
//! which knows the effects' state types and validates every field
//! ([`crate::rve::Rve::decode_state`]).

use std::any::Any;
use std::fmt::Debug;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::structure::BeamState;

/// Magic bytes of an encoded state.
pub const STATE_MAGIC: &[u8; 8] = b"HSTSTATE";
/// Version of the encoding.
pub const STATE_VERSION: u32 = 5;

/// The persistent state of one effect: any serialisable value (bonds, rest lengths, counters).
/// Implemented for every `Clone + Debug + PartialEq + Serialize` type; the effect that owns it
/// decodes it ([`crate::effects::Effect::decode_state`]) with [`decode_effect_state`].
pub trait EffectState: Debug + Send + Sync + 'static {
    /// A boxed copy.
    fn clone_box(&self) -> Box<dyn EffectState>;
    /// Its bytes (postcard; floats bit for bit).
    fn encode(&self) -> Result<Vec<u8>, String>;
    /// For downcasting to the owner's type.
    fn as_any(&self) -> &dyn Any;
    /// For downcasting to the owner's type.
    fn as_any_mut(&mut self) -> &mut dyn Any;
    /// Equality with another effect state (false for another type).
    fn eq_dyn(&self, other: &dyn EffectState) -> bool;
}

impl<T> EffectState for T
where
    T: Clone + Debug + PartialEq + serde::Serialize + Send + Sync + 'static,
{
    fn clone_box(&self) -> Box<dyn EffectState> {
        Box::new(self.clone())
    }
    fn encode(&self) -> Result<Vec<u8>, String> {
        postcard::to_allocvec(self).map_err(|e| e.to_string())
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
    fn eq_dyn(&self, other: &dyn EffectState) -> bool {
        other.as_any().downcast_ref::<T>() == Some(self)
    }
}

/// Decodes the bytes [`EffectState::encode`] wrote for a `T` (the whole buffer must be used).
pub fn decode_effect_state<T>(bytes: &[u8]) -> Result<Box<dyn EffectState>, String>
where
    T: EffectState + serde::de::DeserializeOwned,
{
    let (value, rest): (T, &[u8]) = postcard::take_from_bytes(bytes).map_err(|e| e.to_string())?;
    if !rest.is_empty() {
        return Err(format!("{} trailing bytes", rest.len()));
    }
    Ok(Box::new(value))
}

impl Clone for Box<dyn EffectState> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

impl PartialEq for Box<dyn EffectState> {
    fn eq(&self, other: &Self) -> bool {
        self.eq_dyn(other.as_ref())
    }
}

/// Work and time per pipeline stage, summed since the start of the run (restored with the
/// state; the wall times are informative and not part of the bit-for-bit guarantee).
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

/// The state of the RVE (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct RveState {
    /// Positions (µm) and triads of all nodes: network nodes, fiber-interior nodes, then the
    /// effects' points (whose triads stay the identity).
    pub nodes: BeamState,
    /// Macroscopic deformation gradient F the nodes are in equilibrium with.
    pub f: Matrix3<f64>,
    /// Time (s).
    pub time: f64,
    /// Internal time steps of the pipeline completed (the protocol's clock: t = step·Δt).
    pub step: u64,
    /// Event intervals completed since the start: converged solver steps that ended on the
    /// protocol's grid (the pieces of a step Newton cut count once). The clock the effects'
    /// random streams are keyed by: a re-solve from a restored state redraws the same numbers,
    /// and a cut step draws those of the uncut one.
    pub converged_steps: u64,
    /// Seed of the run's random streams.
    pub seed: u64,
    /// The pipeline's work counters.
    pub counters: Counters,
    /// One state per effect, in the RVE's effect order.
    pub effects: Vec<Box<dyn EffectState>>,
    /// What the last converged step changed, for the extrapolating predictor of the next
    /// (docs/MODEL.md §4); `None` before the first step and with the affine predictor. Part of
    /// the state so that a step from a restored state (a rollback, a checkpoint) starts from the
    /// same predictor.
    pub last_increment: Option<StepIncrement>,
}

/// The change of the nodal unknowns over one converged step (see [`RveState::last_increment`]).
#[derive(Clone, Debug, PartialEq)]
pub struct StepIncrement {
    /// Change of each node's fluctuation w = x − F·X (µm).
    pub dw: Vec<Vector3<f64>>,
    /// Each node's rotation over the step: q₁ = Δq·q₀.
    pub dq: Vec<UnitQuaternion<f64>>,
    /// The step's change of F.
    pub df: Matrix3<f64>,
    /// The step's length (s; 0 in quasi-static mode).
    pub dt: f64,
    /// How this step's change differed from the one the step before predicted at first order,
    /// for the second-order predictor of the next step; `None` when the step before moved
    /// nothing or was of another kind (with and without the drag).
    pub curvature: Option<Curvature>,
}

/// The second difference of the nodal unknowns over the last two converged steps n−1 and n,
/// against the step measure h (Δt with the drag; in quasi-static mode the load, hₙ/hₙ₋₁ the
/// projection of ΔFₙ on ΔFₙ₋₁): the change of step n less the first-order extrapolation of
/// step n−1's, Δₙ − (hₙ/hₙ₋₁)·Δₙ₋₁ (docs/MODEL.md §4, "Second-order predictor").
#[derive(Clone, Debug, PartialEq)]
pub struct Curvature {
    /// Of each node's fluctuation (µm).
    pub d2w: Vec<Vector3<f64>>,
    /// Of each node's rotation vector, log Δq (rad).
    pub d2q: Vec<Vector3<f64>>,
    /// hₙ₋₁ / hₙ (dimensionless, > 0).
    pub ratio: f64,
    /// Whether, on step n, the second-order prediction from steps n−2 and n−1 came closer to
    /// what step n did than the first-order one (the fluctuation's error, µm): the next step
    /// extrapolates at second order only then.
    pub pays: bool,
}

impl StepIncrement {
    /// Whether nothing moved (a step at rest): then it predicts nothing.
    pub fn is_zero(&self) -> bool {
        self.dw.iter().all(|w| *w == Vector3::zeros())
            && self.dq.iter().all(|q| *q == UnitQuaternion::identity())
    }
}

/// The encoded form of a state, before the RVE decodes the effects' parts and validates it.
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct StateWire {
    pub(crate) positions: Vec<[f64; 3]>,
    /// Quaternions (w, i, j, k).
    pub(crate) triads: Vec<[f64; 4]>,
    pub(crate) f: [f64; 9],
    pub(crate) time: f64,
    pub(crate) step: u64,
    pub(crate) converged_steps: u64,
    pub(crate) seed: u64,
    pub(crate) counters: Counters,
    /// (effect name, its encoded state).
    pub(crate) effects: Vec<(String, Vec<u8>)>,
    /// [`RveState::last_increment`]: Δw, Δq (w, i, j, k), ΔF, Δt.
    pub(crate) last_increment: Option<IncrementWire>,
}

/// The encoded form of a [`StepIncrement`].
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct IncrementWire {
    dw: Vec<[f64; 3]>,
    dq: Vec<[f64; 4]>,
    df: [f64; 9],
    dt: f64,
    curvature: Option<CurvatureWire>,
}

/// The encoded form of a [`Curvature`].
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct CurvatureWire {
    d2w: Vec<[f64; 3]>,
    d2q: Vec<[f64; 3]>,
    ratio: f64,
    pays: bool,
}

/// Why state bytes were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StateError {
    /// Not a state, or another version.
    #[error("not a Homeostat state of version {STATE_VERSION} ({0})")]
    Format(String),
    /// Taken from another RVE (network, discretisation, section, effects' points).
    #[error("the state was taken on a different RVE (fingerprint {found:016x}, this RVE {expected:016x})")]
    Foreign {
        /// In the bytes.
        found: u64,
        /// Of this RVE.
        expected: u64,
    },
    /// Corrupt bytes (checksum, lengths, payload).
    #[error("corrupt state: {0}")]
    Corrupt(String),
    /// Decoded, but a field is out of range.
    #[error("invalid state: {0}")]
    Invalid(String),
}

/// The 64-bit FNV-1a hash of `bytes`: the checksum of encoded states (RVE states, FMU states).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

impl RveState {
    /// Whether `other` is in the same configuration, bit for bit: nodes, F, time and clocks — what
    /// a deterministic replay of a step must reproduce. Counters and the effects' states may
    /// differ in work counts (a replay with the tangent chain on evaluates more) and wall times.
    pub fn same_configuration(&self, other: &RveState) -> bool {
        self.nodes == other.nodes
            && self.f == other.f
            && self.time == other.time
            && self.step == other.step
            && self.converged_steps == other.converged_steps
            && self.seed == other.seed
    }
    /// The versioned bytes of this state for the RVE with `fingerprint`
    /// ([`crate::model::RveModel::fingerprint`]): magic, version, fingerprint, payload length,
    /// payload (postcard), FNV-1a checksum of the payload. `names` are the effects' scene names
    /// in state order.
    pub fn encode(&self, fingerprint: u64, names: &[&str]) -> Result<Vec<u8>, String> {
        if names.len() != self.effects.len() {
            return Err(format!(
                "{} effect names for {} effect states",
                names.len(),
                self.effects.len()
            ));
        }
        let mut effects = Vec::with_capacity(self.effects.len());
        for (name, e) in names.iter().zip(&self.effects) {
            effects.push((
                name.to_string(),
                e.encode().map_err(|m| format!("{name}: {m}"))?,
            ));
        }
        let wire = StateWire {
            positions: self
                .nodes
                .positions
                .iter()
                .map(|x| [x.x, x.y, x.z])
                .collect(),
            triads: self
                .nodes
                .triads
                .iter()
                .map(|q| [q.w, q.i, q.j, q.k])
                .collect(),
            f: std::array::from_fn(|k| self.f[k]),
            time: self.time,
            step: self.step,
            converged_steps: self.converged_steps,
            seed: self.seed,
            counters: self.counters.clone(),
            effects,
            last_increment: self.last_increment.as_ref().map(|inc| IncrementWire {
                dw: inc.dw.iter().map(|x| [x.x, x.y, x.z]).collect(),
                dq: inc.dq.iter().map(|q| [q.w, q.i, q.j, q.k]).collect(),
                df: std::array::from_fn(|k| inc.df[k]),
                dt: inc.dt,
                curvature: inc.curvature.as_ref().map(|c| CurvatureWire {
                    d2w: c.d2w.iter().map(|x| [x.x, x.y, x.z]).collect(),
                    d2q: c.d2q.iter().map(|x| [x.x, x.y, x.z]).collect(),
                    ratio: c.ratio,
                    pays: c.pays,
                }),
            }),
        };
        let payload = postcard::to_allocvec(&wire).map_err(|e| e.to_string())?;
        let mut out = Vec::with_capacity(36 + payload.len());
        out.extend_from_slice(STATE_MAGIC);
        out.extend_from_slice(&STATE_VERSION.to_le_bytes());
        out.extend_from_slice(&fingerprint.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&payload);
        out.extend_from_slice(&fnv1a(&payload).to_le_bytes());
        Ok(out)
    }
}

/// Checks the frame of encoded state bytes and returns the payload: magic, version,
/// fingerprint, length and checksum.
pub(crate) fn decode_frame(bytes: &[u8], fingerprint: u64) -> Result<StateWire, StateError> {
    if bytes.len() < 36 || &bytes[..8] != STATE_MAGIC {
        return Err(StateError::Format("wrong magic".into()));
    }
    let word = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap_or([0; 8]));
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap_or([0; 4]));
    if version != STATE_VERSION {
        return Err(StateError::Format(format!("version {version}")));
    }
    let found = word(12);
    if found != fingerprint {
        return Err(StateError::Foreign {
            found,
            expected: fingerprint,
        });
    }
    let len = word(20);
    let expected_total = 28u64.checked_add(len).and_then(|v| v.checked_add(8));
    if expected_total != Some(bytes.len() as u64) {
        return Err(StateError::Corrupt(format!(
            "{} bytes, the header announces a payload of {len}",
            bytes.len()
        )));
    }
    let payload = &bytes[28..bytes.len() - 8];
    if fnv1a(payload) != word(bytes.len() - 8) {
        return Err(StateError::Corrupt("checksum mismatch".into()));
    }
    let (wire, rest): (StateWire, &[u8]) = postcard::take_from_bytes(payload)
        .map_err(|e| StateError::Corrupt(format!("payload: {e}")))?;
    if !rest.is_empty() {
        return Err(StateError::Corrupt(format!(
            "{} trailing payload bytes",
            rest.len()
        )));
    }
    Ok(wire)
}

/// Largest step count a valid state may carry (2⁴⁸: far beyond any run, far below overflow).
pub const MAX_STEPS: u64 = 1 << 48;

impl StateWire {
    /// The mechanical part, validated field by field: finite times ≥ 0, finite F with det F > 0,
    /// unit quaternions (to 1e-6), finite positions within `position_bound` (µm), step counts
    /// below [`MAX_STEPS`], finite non-negative wall times, `num_nodes` nodes.
    pub(crate) fn into_state(
        self,
        num_nodes: usize,
        position_bound: f64,
        effects: Vec<Box<dyn EffectState>>,
    ) -> Result<RveState, StateError> {
        let bad = |m: String| Err(StateError::Invalid(m));
        if self.positions.len() != num_nodes || self.triads.len() != num_nodes {
            return bad(format!(
                "{} positions and {} triads for {num_nodes} nodes",
                self.positions.len(),
                self.triads.len()
            ));
        }
        if !(self.time.is_finite() && self.time >= 0.0) {
            return bad(format!("time {} s", self.time));
        }
        let f = Matrix3::from_iterator(self.f.iter().copied());
        if let Err(e) = crate::model::check_deformation_gradient(&f) {
            return bad(e.to_string());
        }
        if self.step > MAX_STEPS || self.converged_steps > MAX_STEPS {
            return bad(format!(
                "step counts {} / {} beyond {MAX_STEPS}",
                self.step, self.converged_steps
            ));
        }
        let c = &self.counters;
        for (name, v) in [
            ("assembly_seconds", c.assembly_seconds),
            ("factor_seconds", c.factor_seconds),
            ("solve_seconds", c.solve_seconds),
            ("step_seconds", c.step_seconds),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("counter {name} = {v}"));
            }
        }
        let positions = bounded_vectors(&self.positions, position_bound, "position")?;
        let triads = unit_quaternions(&self.triads, "triad")?;
        let last_increment = match self.last_increment {
            None => None,
            Some(w) => {
                if w.dw.len() != num_nodes || w.dq.len() != num_nodes {
                    return bad(format!(
                        "last increment of {} displacements and {} rotations for {num_nodes} nodes",
                        w.dw.len(),
                        w.dq.len()
                    ));
                }
                let dw = bounded_vectors(&w.dw, position_bound, "last increment")?;
                let df = Matrix3::from_iterator(w.df.iter().copied());
                if !(df.iter().all(|v| v.is_finite()) && w.dt.is_finite() && w.dt >= 0.0) {
                    return bad(format!("last increment: ΔF {df:?}, Δt {}", w.dt));
                }
                let curvature = match w.curvature {
                    None => None,
                    Some(c) => {
                        if c.d2w.len() != num_nodes || c.d2q.len() != num_nodes {
                            return bad(format!(
                                "last curvature of {} displacements and {} rotations for {num_nodes} nodes",
                                c.d2w.len(),
                                c.d2q.len()
                            ));
                        }
                        if !(c.ratio.is_finite() && c.ratio > 0.0) {
                            return bad(format!("last curvature: step ratio {}", c.ratio));
                        }
                        // Δₙ − s·Δₙ₋₁ with s = 1/ratio, each Δ within its own bound (a
                        // rotation vector log Δq within π).
                        let reach = 1.0 + 1.0 / c.ratio;
                        Some(Curvature {
                            d2w: bounded_vectors(&c.d2w, position_bound * reach, "last curvature")?,
                            d2q: bounded_vectors(
                                &c.d2q,
                                std::f64::consts::PI * reach * (1.0 + 1e-12),
                                "last rotation curvature",
                            )?,
                            ratio: c.ratio,
                            pays: c.pays,
                        })
                    }
                };
                Some(StepIncrement {
                    dw,
                    dq: unit_quaternions(&w.dq, "last rotation increment")?,
                    df,
                    dt: w.dt,
                    curvature,
                })
            }
        };
        Ok(RveState {
            nodes: BeamState { positions, triads },
            f,
            time: self.time,
            step: self.step,
            converged_steps: self.converged_steps,
            seed: self.seed,
            counters: self.counters,
            effects,
            last_increment,
        })
    }
}

/// Vectors from (x, y, z), each finite and of norm at most `bound`; `what` names them in the
/// error.
fn bounded_vectors(
    v: &[[f64; 3]],
    bound: f64,
    what: &str,
) -> Result<Vec<Vector3<f64>>, StateError> {
    v.iter()
        .enumerate()
        .map(|(i, p)| {
            let x = Vector3::new(p[0], p[1], p[2]);
            if x.iter().all(|c| c.is_finite()) && x.norm() <= bound {
                Ok(x)
            } else {
                Err(StateError::Invalid(format!(
                    "{what} of node {i}: {x:?} (bound {bound:e})"
                )))
            }
        })
        .collect()
}

/// Unit quaternions from (w, i, j, k), each of norm 1 to 10⁻⁶; `what` names them in the error.
fn unit_quaternions(q: &[[f64; 4]], what: &str) -> Result<Vec<UnitQuaternion<f64>>, StateError> {
    q.iter()
        .enumerate()
        .map(|(i, q)| {
            let quat = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
            let norm = quat.norm();
            if norm.is_finite() && (norm - 1.0).abs() <= 1e-6 {
                Ok(UnitQuaternion::new_unchecked(quat))
            } else {
                Err(StateError::Invalid(format!(
                    "{what} of node {i} has norm {norm}"
                )))
            }
        })
        .collect()
}
