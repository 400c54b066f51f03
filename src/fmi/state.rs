//! FMU states (fmi2GetFMUstate & co.) and their versioned serialisation.
//!
//! A state is everything a restart needs: the instance's mode, times, parameters, inputs, last
//! outputs and the model's own hidden state bytes. Serialised layout (little endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `HMSTFMU\0` |
//! | 4 | format version (u32), currently [`FORMAT_VERSION`] |
//! | 8 | payload length n (u64) |
//! | n | payload |
//! | 8 | FNV-1a 64 hash of the payload |
//!
//! Anything else (wrong magic, version, length, hash, or a payload that does not parse to the end)
//! is rejected with an error; a state is never half-applied.

use nalgebra::Matrix3;

use std::sync::Arc;

use super::instance::Mode;
use super::variables::{by_value_reference, effect_outputs, ParameterValues, Role, Value, VarType};
use crate::material_point::{ModelSnapshot, StepInfo};
use crate::state::fnv1a;

/// Magic bytes at the start of a serialised state.
pub const MAGIC: &[u8; 8] = b"HMSTFMU\0";
/// Version of the serialised layout.
pub const FORMAT_VERSION: u32 = 2;

/// Outputs of the last completed step (or of the initial state).
#[derive(Clone, Debug, PartialEq)]
pub struct Outputs {
    /// First Piola–Kirchhoff stress, Pa.
    pub p: Matrix3<f64>,
    /// Cauchy stress, Pa.
    pub sigma: Matrix3<f64>,
    /// Strain-energy density, Pa.
    pub energy_density: f64,
    /// Work counters of the last step.
    pub info: StepInfo,
    /// The effects' declared outputs, one per [`effect_outputs`] entry (0 for effects the
    /// model does not run).
    pub effects: Vec<f64>,
    /// The deformation gradient of the last step (I before the first step).
    pub f: Matrix3<f64>,
}

impl Outputs {
    /// Outputs of an instance without a model: zeros, F = I.
    pub fn empty() -> Self {
        Self {
            p: Matrix3::zeros(),
            sigma: Matrix3::zeros(),
            energy_density: 0.0,
            info: StepInfo::default(),
            effects: vec![0.0; effect_outputs().len()],
            f: Matrix3::identity(),
        }
    }
}

/// The model's part of an FMU state: an in-memory snapshot (fmi2GetFMUstate), or bytes
/// decoded from a serialised state (fmi2DeSerializeFMUstate), which the model decodes and
/// validates when the state is set.
#[derive(Clone, Debug)]
pub enum SavedModel {
    /// A snapshot taken from the model.
    Live(Arc<dyn ModelSnapshot>),
    /// Bytes written by [`ModelSnapshot::encode`].
    Bytes(Arc<Vec<u8>>),
}

impl SavedModel {
    /// The bytes of the model's state.
    pub fn bytes(&self) -> Result<Vec<u8>, String> {
        match self {
            SavedModel::Live(s) => s.encode(),
            SavedModel::Bytes(b) => Ok(b.as_ref().clone()),
        }
    }
}

impl PartialEq for SavedModel {
    /// Equal when their bytes are (tests compare round trips).
    fn eq(&self, other: &Self) -> bool {
        matches!((self.bytes(), other.bytes()), (Ok(a), Ok(b)) if a == b)
    }
}

/// A complete FMU state.
#[derive(Clone, Debug, PartialEq)]
pub struct FmuState {
    /// Mode the instance was in.
    pub mode: Mode,
    /// Current communication time, s.
    pub time: f64,
    /// Start time from fmi2SetupExperiment, s.
    pub start_time: f64,
    /// Stop time, s, if defined.
    pub stop_time: Option<f64>,
    /// Last successful time (fmi2LastSuccessfulTime), s.
    pub last_successful_time: f64,
    /// Whether the last fmi2DoStep returned fmi2Discard.
    pub discarded: bool,
    /// Parameter values.
    pub parameters: ParameterValues,
    /// The 18 input values (F row-major, then E row-major).
    pub inputs: [f64; 18],
    /// Last outputs.
    pub outputs: Outputs,
    /// The model's state, if a model was built.
    pub model: Option<SavedModel>,
}

/// Why serialised bytes were rejected.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum StateError {
    /// Shorter than header + hash.
    #[error("serialized FMU state too short ({0} bytes)")]
    TooShort(usize),
    /// Wrong magic bytes.
    #[error("not a Homeostat FMU state (bad magic)")]
    Magic,
    /// Unknown version.
    #[error("unsupported FMU state format version {0} (this FMU reads version {FORMAT_VERSION})")]
    Version(u32),
    /// Length field disagrees with the buffer.
    #[error("serialized FMU state length mismatch: header says {header} payload bytes, buffer holds {actual}")]
    Length {
        /// From the header.
        header: u64,
        /// Available.
        actual: u64,
    },
    /// Hash mismatch: corrupted bytes.
    #[error("serialized FMU state is corrupt (checksum mismatch)")]
    Checksum,
    /// Payload malformed.
    #[error("serialized FMU state payload is malformed: {0}")]
    Payload(String),
}

struct W(Vec<u8>);
impl W {
    fn u8(&mut self, x: u8) {
        self.0.push(x);
    }
    fn u32(&mut self, x: u32) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn u64(&mut self, x: u64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn f64(&mut self, x: f64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn bytes(&mut self, b: &[u8]) {
        self.u64(b.len() as u64);
        self.0.extend_from_slice(b);
    }
    fn mat(&mut self, m: &Matrix3<f64>) {
        for x in m.iter() {
            self.f64(*x);
        }
    }
}

struct R<'a> {
    b: &'a [u8],
    at: usize,
}
impl<'a> R<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], StateError> {
        if self.b.len() - self.at < n {
            return Err(StateError::Payload(format!(
                "truncated at byte {}",
                self.at
            )));
        }
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, StateError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, StateError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4")))
    }
    fn u64(&mut self) -> Result<u64, StateError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8")))
    }
    fn f64(&mut self) -> Result<f64, StateError> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().expect("8")))
    }
    fn bytes(&mut self) -> Result<&'a [u8], StateError> {
        let n = self.u64()?;
        let n = usize::try_from(n).map_err(|_| StateError::Payload("length overflow".into()))?;
        self.take(n)
    }
    fn mat(&mut self) -> Result<Matrix3<f64>, StateError> {
        let mut m = Matrix3::zeros();
        for x in m.iter_mut() {
            *x = self.f64()?;
        }
        Ok(m)
    }
    fn bool(&mut self) -> Result<bool, StateError> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            x => Err(StateError::Payload(format!("bad boolean byte {x}"))),
        }
    }
}

fn mode_code(m: Mode) -> u8 {
    match m {
        Mode::Instantiated => 0,
        Mode::InitializationMode => 1,
        Mode::StepMode => 2,
        Mode::Terminated => 3,
        // FMI 2.0 allows fmi2GetFMUstate in the error state (a host saves it to inspect or to
        // roll back past the error); a fatal instance gives no state.
        Mode::Error => 4,
        Mode::Fatal => 5,
    }
}

fn mode_from(c: u8) -> Result<Mode, StateError> {
    Ok(match c {
        0 => Mode::Instantiated,
        1 => Mode::InitializationMode,
        2 => Mode::StepMode,
        3 => Mode::Terminated,
        4 => Mode::Error,
        x => {
            return Err(StateError::Payload(format!(
                "mode code {x} cannot be restored"
            )))
        }
    })
}

impl FmuState {
    /// The serialised bytes (layout in the module docs); fails only if the model's snapshot
    /// cannot be encoded.
    pub fn serialize(&self) -> Result<Vec<u8>, String> {
        let mut w = W(Vec::new());
        w.u8(mode_code(self.mode));
        w.f64(self.time);
        w.f64(self.start_time);
        w.u8(self.stop_time.is_some() as u8);
        w.f64(self.stop_time.unwrap_or(0.0));
        w.f64(self.last_successful_time);
        w.u8(self.discarded as u8);
        let params: Vec<_> = super::variables::variables()
            .iter()
            .filter_map(|v| {
                if let Role::Param(p) = v.role {
                    Some((v.value_reference, p))
                } else {
                    None
                }
            })
            .collect();
        w.u32(params.len() as u32);
        for (vr, p) in params {
            w.u32(vr);
            w.u8(self.parameters.was_set(p) as u8);
            match self.parameters.get(p) {
                Value::Real(x) => {
                    w.u8(0);
                    w.f64(*x)
                }
                Value::Integer(x) => {
                    w.u8(1);
                    w.u32(*x as u32)
                }
                Value::Boolean(x) => {
                    w.u8(2);
                    w.u8(*x as u8)
                }
                Value::String(s) => {
                    w.u8(3);
                    w.bytes(s.as_bytes())
                }
            }
        }
        for x in &self.inputs {
            w.f64(*x);
        }
        let o = &self.outputs;
        w.mat(&o.f);
        w.mat(&o.p);
        w.mat(&o.sigma);
        w.f64(o.energy_density);
        w.u32(o.info.newton_iterations);
        w.u32(o.info.step_cuts);
        w.u32(o.info.internal_steps);
        w.u32(o.effects.len() as u32);
        for c in &o.effects {
            w.f64(*c);
        }
        match &self.model {
            Some(m) => {
                w.u8(1);
                w.bytes(&m.bytes()?)
            }
            None => w.u8(0),
        }
        let payload = w.0;
        let mut out = Vec::with_capacity(payload.len() + 28);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
        out.extend_from_slice(&payload);
        out.extend_from_slice(&fnv1a(&payload).to_le_bytes());
        Ok(out)
    }

    /// Parses serialised bytes, checking magic, version, length and checksum.
    pub fn deserialize(bytes: &[u8]) -> Result<Self, StateError> {
        if bytes.len() < 28 {
            return Err(StateError::TooShort(bytes.len()));
        }
        if &bytes[..8] != MAGIC {
            return Err(StateError::Magic);
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4"));
        if version != FORMAT_VERSION {
            return Err(StateError::Version(version));
        }
        let n = u64::from_le_bytes(bytes[12..20].try_into().expect("8"));
        let actual = (bytes.len() - 28) as u64;
        if n != actual {
            return Err(StateError::Length { header: n, actual });
        }
        let payload = &bytes[20..20 + n as usize];
        let hash = u64::from_le_bytes(bytes[20 + n as usize..].try_into().expect("8"));
        if hash != fnv1a(payload) {
            return Err(StateError::Checksum);
        }
        let mut r = R { b: payload, at: 0 };
        let mode = mode_from(r.u8()?)?;
        let time = r.f64()?;
        let start_time = r.f64()?;
        let stop_defined = r.bool()?;
        let stop = r.f64()?;
        let last_successful_time = r.f64()?;
        let discarded = r.bool()?;
        let mut parameters = ParameterValues::start();
        let np = r.u32()?;
        for _ in 0..np {
            let vr = r.u32()?;
            let var = by_value_reference(vr)
                .ok_or_else(|| StateError::Payload(format!("unknown parameter {vr}")))?;
            let Role::Param(p) = var.role else {
                return Err(StateError::Payload(format!(
                    "value reference {vr} is not a parameter"
                )));
            };
            let set = r.bool()?;
            let value = match (r.u8()?, var.var_type) {
                (0, VarType::Real) => Value::Real(r.f64()?),
                (1, VarType::Integer) => Value::Integer(r.u32()? as i32),
                (2, VarType::Boolean) => Value::Boolean(r.bool()?),
                (3, VarType::String) => Value::String(
                    String::from_utf8(r.bytes()?.to_vec())
                        .map_err(|_| StateError::Payload("string not UTF-8".into()))?,
                ),
                (tag, _) => {
                    return Err(StateError::Payload(format!(
                        "parameter {} has wrong type tag {tag}",
                        var.name
                    )))
                }
            };
            if let Value::Real(x) = value {
                if !x.is_finite() {
                    return Err(StateError::Payload(format!(
                        "parameter {} = {x} is not finite",
                        var.name
                    )));
                }
            }
            parameters.restore(p, value, set);
        }
        let mut inputs = [0.0; 18];
        for x in inputs.iter_mut() {
            *x = r.f64()?;
        }
        let f = r.mat()?;
        let p = r.mat()?;
        let sigma = r.mat()?;
        let energy_density = r.f64()?;
        let info = StepInfo {
            newton_iterations: r.u32()?,
            step_cuts: r.u32()?,
            internal_steps: r.u32()?,
        };
        let nc = r.u32()? as usize;
        if nc != effect_outputs().len() {
            return Err(StateError::Payload(format!(
                "{nc} effect outputs, this FMU has {}",
                effect_outputs().len()
            )));
        }
        let mut effects = Vec::with_capacity(nc);
        for _ in 0..nc {
            effects.push(r.f64()?);
        }
        let model = if r.bool()? {
            Some(SavedModel::Bytes(Arc::new(r.bytes()?.to_vec())))
        } else {
            None
        };
        if r.at != payload.len() {
            return Err(StateError::Payload(format!(
                "{} trailing bytes",
                payload.len() - r.at
            )));
        }
        Ok(Self {
            mode,
            time,
            start_time,
            stop_time: if stop_defined { Some(stop) } else { None },
            last_successful_time,
            discarded,
            parameters,
            inputs,
            outputs: Outputs {
                p,
                sigma,
                energy_density,
                info,
                effects,
                f,
            },
            model,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes the seed corpus of the fuzz target `state_decoder` (fuzz/corpus/state_decoder):
    /// the payloads of a neo-Hookean FMU state after a step and of the reference state of the
    /// target's small RVE. `cargo test --lib write_state_decoder_seeds -- --ignored`.
    #[test]
    #[ignore = "writes the fuzzing seed corpus"]
    fn write_state_decoder_seeds() {
        use crate::fmi::instance::{Instance, InstantiateArgs};
        use crate::fmi::variables::by_name;
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/state_decoder");
        std::fs::create_dir_all(&dir).unwrap();
        let args = InstantiateArgs {
            instance_name: "seed",
            fmu_type: 1,
            guid: crate::fmi::GUID,
            resource_location: None,
            logging_on: false,
        };
        let vr = |n: &str| by_name(n).unwrap().value_reference;
        let mut i = Instance::instantiate_default(&args, Box::new(|_, _, _| {})).unwrap();
        i.set_string(&[vr("model")], &["neo-hookean".into()]);
        i.setup_experiment(None, 0.0, None);
        i.enter_initialization_mode();
        i.exit_initialization_mode();
        i.set_real(&[vr("F[1,1]")], &[1.1]);
        i.do_step(0.0, 0.5);
        let fmu = i.get_fmu_state().unwrap().serialize().unwrap();
        let mut seed = vec![0u8];
        seed.extend_from_slice(&fmu[20..fmu.len() - 8]);
        std::fs::write(dir.join("fmu_state_neo_hookean"), seed).unwrap();
        // The fuzz target's RVE (fuzz/fuzz_targets/state_decoder.rs).
        let g = crate::model::random_geometry(12, nalgebra::Vector3::new(10.0, 10.0, 10.0), 3, 1);
        let rve = crate::rve::Rve::new(
            &g,
            crate::beam::BeamSection::collagen(),
            crate::model::Discretisation::default(),
            crate::effects::Effects::new(),
            0,
        )
        .unwrap();
        let bytes = rve.encode_state(&rve.reference_state()).unwrap();
        let mut seed = vec![1u8];
        seed.extend_from_slice(&bytes[28..bytes.len() - 8]);
        std::fs::write(dir.join("rve_state_reference"), seed).unwrap();
    }

    fn sample() -> FmuState {
        let mut parameters = ParameterValues::start();
        parameters.set_by_name("model", Value::String("neo-hookean".into()));
        parameters.set_by_name("seed", Value::Integer(42));
        let mut inputs = [0.0; 18];
        inputs[0] = 1.1;
        inputs[17] = -0.25;
        let mut outputs = Outputs::empty();
        outputs.p[(0, 1)] = 3.5;
        outputs.effects[1] = 7.0;
        FmuState {
            mode: Mode::StepMode,
            time: 0.3,
            start_time: 0.0,
            stop_time: Some(1.0),
            last_successful_time: 0.3,
            discarded: false,
            parameters,
            inputs,
            outputs,
            model: Some(SavedModel::Bytes(Arc::new(vec![1, 2, 3]))),
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let s = sample();
        let b = s.serialize().unwrap();
        let back = FmuState::deserialize(&b).unwrap();
        assert_eq!(back, s);
        assert!(back
            .parameters
            .was_set(ParameterValues::index_of("seed").unwrap()));
        assert!(!back
            .parameters
            .was_set(ParameterValues::index_of("edge_length").unwrap()));
    }

    /// Found by the `fmi_sequence` fuzz target: a state taken in the error state (allowed by
    /// FMI 2.0) serialised, but its bytes were refused on the way back; the fatal state gives
    /// no state, so its code stays refused.
    #[test]
    fn a_state_taken_in_the_error_state_round_trips() {
        let mut s = sample();
        s.mode = Mode::Error;
        s.inputs[0] = f64::NAN;
        let b = s.serialize().unwrap();
        let back = FmuState::deserialize(&b).unwrap();
        assert_eq!(back.mode, Mode::Error);
        assert_eq!(back.serialize().unwrap(), b);
        assert!(matches!(mode_from(5), Err(StateError::Payload(_))));
    }

    #[test]
    fn garbage_is_rejected() {
        let b = sample().serialize().unwrap();
        assert_eq!(
            FmuState::deserialize(&b[..10]),
            Err(StateError::TooShort(10))
        );
        let mut m = b.clone();
        m[0] ^= 1;
        assert_eq!(FmuState::deserialize(&m), Err(StateError::Magic));
        let mut v = b.clone();
        v[8] = 9;
        assert_eq!(FmuState::deserialize(&v), Err(StateError::Version(9)));
        let mut c = b.clone();
        let mid = c.len() / 2;
        c[mid] ^= 0x40;
        assert_eq!(FmuState::deserialize(&c), Err(StateError::Checksum));
        let mut l = b.clone();
        l.push(0);
        assert!(matches!(
            FmuState::deserialize(&l),
            Err(StateError::Length { .. })
        ));
        let noise: Vec<u8> = (0..200u32)
            .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
            .collect();
        assert!(FmuState::deserialize(&noise).is_err());
    }
}
