//! Loads an FMU binary with libloading and resolves all 34 FMI 2.0 co-simulation functions.

use std::ffi::c_char;
use std::path::Path;

use crate::fmi::ffi::{
    fmi2Boolean, fmi2Byte, fmi2CallbackFunctions, fmi2Component, fmi2FMUstate, fmi2Integer,
    fmi2Real, fmi2Status, fmi2StatusKind, fmi2String, fmi2Type, fmi2ValueReference, FUNCTION_NAMES,
};

use super::HostError;

type C = fmi2Component;
type Vr = *const fmi2ValueReference;

/// The function table of a loaded FMU binary: each field is the fmi2 function of the same name in
/// camel case (`do_step` = fmi2DoStep), with the FMI 2.0 signature. The pointers are valid while
/// `_lib` is loaded.
#[allow(missing_docs)]
pub struct Fmi2Library {
    _lib: libloading::Library,
    pub get_types_platform: unsafe extern "C" fn() -> *const c_char,
    pub get_version: unsafe extern "C" fn() -> *const c_char,
    pub set_debug_logging:
        unsafe extern "C" fn(C, fmi2Boolean, usize, *const fmi2String) -> fmi2Status,
    pub instantiate: unsafe extern "C" fn(
        fmi2String,
        fmi2Type,
        fmi2String,
        fmi2String,
        *const fmi2CallbackFunctions,
        fmi2Boolean,
        fmi2Boolean,
    ) -> C,
    pub free_instance: unsafe extern "C" fn(C),
    pub setup_experiment: unsafe extern "C" fn(
        C,
        fmi2Boolean,
        fmi2Real,
        fmi2Real,
        fmi2Boolean,
        fmi2Real,
    ) -> fmi2Status,
    pub enter_initialization_mode: unsafe extern "C" fn(C) -> fmi2Status,
    pub exit_initialization_mode: unsafe extern "C" fn(C) -> fmi2Status,
    pub terminate: unsafe extern "C" fn(C) -> fmi2Status,
    pub reset: unsafe extern "C" fn(C) -> fmi2Status,
    pub get_real: unsafe extern "C" fn(C, Vr, usize, *mut fmi2Real) -> fmi2Status,
    pub get_integer: unsafe extern "C" fn(C, Vr, usize, *mut fmi2Integer) -> fmi2Status,
    pub get_boolean: unsafe extern "C" fn(C, Vr, usize, *mut fmi2Boolean) -> fmi2Status,
    pub get_string: unsafe extern "C" fn(C, Vr, usize, *mut fmi2String) -> fmi2Status,
    pub set_real: unsafe extern "C" fn(C, Vr, usize, *const fmi2Real) -> fmi2Status,
    pub set_integer: unsafe extern "C" fn(C, Vr, usize, *const fmi2Integer) -> fmi2Status,
    pub set_boolean: unsafe extern "C" fn(C, Vr, usize, *const fmi2Boolean) -> fmi2Status,
    pub set_string: unsafe extern "C" fn(C, Vr, usize, *const fmi2String) -> fmi2Status,
    pub get_fmu_state: unsafe extern "C" fn(C, *mut fmi2FMUstate) -> fmi2Status,
    pub set_fmu_state: unsafe extern "C" fn(C, fmi2FMUstate) -> fmi2Status,
    pub free_fmu_state: unsafe extern "C" fn(C, *mut fmi2FMUstate) -> fmi2Status,
    pub serialized_fmu_state_size: unsafe extern "C" fn(C, fmi2FMUstate, *mut usize) -> fmi2Status,
    pub serialize_fmu_state:
        unsafe extern "C" fn(C, fmi2FMUstate, *mut fmi2Byte, usize) -> fmi2Status,
    pub deserialize_fmu_state:
        unsafe extern "C" fn(C, *const fmi2Byte, usize, *mut fmi2FMUstate) -> fmi2Status,
    pub get_directional_derivative:
        unsafe extern "C" fn(C, Vr, usize, Vr, usize, *const fmi2Real, *mut fmi2Real) -> fmi2Status,
    pub set_real_input_derivatives:
        unsafe extern "C" fn(C, Vr, usize, *const fmi2Integer, *const fmi2Real) -> fmi2Status,
    pub get_real_output_derivatives:
        unsafe extern "C" fn(C, Vr, usize, *const fmi2Integer, *mut fmi2Real) -> fmi2Status,
    pub do_step: unsafe extern "C" fn(C, fmi2Real, fmi2Real, fmi2Boolean) -> fmi2Status,
    pub cancel_step: unsafe extern "C" fn(C) -> fmi2Status,
    pub get_status: unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2Status) -> fmi2Status,
    pub get_real_status: unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2Real) -> fmi2Status,
    pub get_integer_status: unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2Integer) -> fmi2Status,
    pub get_boolean_status: unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2Boolean) -> fmi2Status,
    pub get_string_status: unsafe extern "C" fn(C, fmi2StatusKind, *mut fmi2String) -> fmi2Status,
}

impl Fmi2Library {
    /// Loads `path` and resolves every function; the error lists all missing ones.
    pub fn load(path: &Path) -> Result<Self, HostError> {
        // SAFETY: loading a shared library runs its initialisers; an FMU binary is trusted code.
        let lib = unsafe { libloading::Library::new(path) }
            .map_err(|e| HostError::Library(format!("cannot load {}: {e}", path.display())))?;
        let missing: Vec<&str> = FUNCTION_NAMES
            .iter()
            .copied()
            .filter(|n| unsafe { lib.get::<*const ()>(*n) }.is_err())
            .collect();
        if !missing.is_empty() {
            return Err(HostError::Library(format!(
                "{} does not export {}",
                path.display(),
                missing.join(", ")
            )));
        }
        macro_rules! sym {
            ($name:literal) => {
                // SAFETY: the symbol exists (checked above) and has the FMI 2.0 signature.
                *unsafe { lib.get($name) }
                    .map_err(|e| HostError::Library(format!("{}: {e}", $name)))?
            };
        }
        Ok(Self {
            get_types_platform: sym!("fmi2GetTypesPlatform"),
            get_version: sym!("fmi2GetVersion"),
            set_debug_logging: sym!("fmi2SetDebugLogging"),
            instantiate: sym!("fmi2Instantiate"),
            free_instance: sym!("fmi2FreeInstance"),
            setup_experiment: sym!("fmi2SetupExperiment"),
            enter_initialization_mode: sym!("fmi2EnterInitializationMode"),
            exit_initialization_mode: sym!("fmi2ExitInitializationMode"),
            terminate: sym!("fmi2Terminate"),
            reset: sym!("fmi2Reset"),
            get_real: sym!("fmi2GetReal"),
            get_integer: sym!("fmi2GetInteger"),
            get_boolean: sym!("fmi2GetBoolean"),
            get_string: sym!("fmi2GetString"),
            set_real: sym!("fmi2SetReal"),
            set_integer: sym!("fmi2SetInteger"),
            set_boolean: sym!("fmi2SetBoolean"),
            set_string: sym!("fmi2SetString"),
            get_fmu_state: sym!("fmi2GetFMUstate"),
            set_fmu_state: sym!("fmi2SetFMUstate"),
            free_fmu_state: sym!("fmi2FreeFMUstate"),
            serialized_fmu_state_size: sym!("fmi2SerializedFMUstateSize"),
            serialize_fmu_state: sym!("fmi2SerializeFMUstate"),
            deserialize_fmu_state: sym!("fmi2DeSerializeFMUstate"),
            get_directional_derivative: sym!("fmi2GetDirectionalDerivative"),
            set_real_input_derivatives: sym!("fmi2SetRealInputDerivatives"),
            get_real_output_derivatives: sym!("fmi2GetRealOutputDerivatives"),
            do_step: sym!("fmi2DoStep"),
            cancel_step: sym!("fmi2CancelStep"),
            get_status: sym!("fmi2GetStatus"),
            get_real_status: sym!("fmi2GetRealStatus"),
            get_integer_status: sym!("fmi2GetIntegerStatus"),
            get_boolean_status: sym!("fmi2GetBooleanStatus"),
            get_string_status: sym!("fmi2GetStringStatus"),
            _lib: lib,
        })
    }

    /// fmi2GetVersion of the binary.
    pub fn version(&self) -> String {
        // SAFETY: returns a static C string.
        unsafe { std::ffi::CStr::from_ptr((self.get_version)()) }
            .to_string_lossy()
            .into_owned()
    }

    /// fmi2GetTypesPlatform of the binary.
    pub fn types_platform(&self) -> String {
        // SAFETY: returns a static C string.
        unsafe { std::ffi::CStr::from_ptr((self.get_types_platform)()) }
            .to_string_lossy()
            .into_owned()
    }
}
