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

/// An error with its causes: libloading's "dlopen failed" carries dlerror()'s reason (the
/// loader's own words) as its source.
fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        out.push_str(": ");
        out.push_str(&c.to_string());
        cause = c.source();
    }
    out
}

/// Checks that `path` is a whole 64-bit little-endian ELF file before it is handed to dlopen: the
/// header, the program and section header tables, and every loadable segment lie within the
/// file. dlopen maps a truncated file's segments beyond its end, and the first access to them
/// kills the process with SIGBUS instead of returning an error.
fn check_elf(path: &Path) -> Result<(), String> {
    use std::io::Read;
    let mut file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let size = file.metadata().map_err(|e| e.to_string())?.len();
    let mut bytes = Vec::new();
    // The tables are read from the file, never beyond its size.
    file.read_to_end(&mut bytes).map_err(|e| e.to_string())?;
    let short = |what: &str| format!("not a complete shared library ({size} bytes; {what})");
    if bytes.len() < 64 || &bytes[..4] != b"\x7fELF" {
        return Err(short("no ELF header"));
    }
    if bytes[4] != 2 || bytes[5] != 1 {
        return Err("not a 64-bit little-endian ELF file (binaries/linux64 needs one)".into());
    }
    let u16_at = |o: usize| u16::from_le_bytes([bytes[o], bytes[o + 1]]) as u64;
    let u64_at = |o: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[o..o + 8]);
        u64::from_le_bytes(b)
    };
    let within = |offset: u64, len: u64| offset.checked_add(len).is_some_and(|end| end <= size);
    let (phoff, phentsize, phnum) = (u64_at(32), u16_at(54), u16_at(56));
    let (shoff, shentsize, shnum) = (u64_at(40), u16_at(58), u16_at(60));
    if phentsize < 56 || !within(phoff, phentsize * phnum) {
        return Err(short("the program header table lies beyond the end"));
    }
    if shnum > 0 && !within(shoff, shentsize * shnum) {
        return Err(short("the section header table lies beyond the end"));
    }
    for k in 0..phnum {
        let h = (phoff + k * phentsize) as usize;
        const PT_LOAD: u32 = 1;
        let kind = u32::from_le_bytes([bytes[h], bytes[h + 1], bytes[h + 2], bytes[h + 3]]);
        let (offset, filesz) = (u64_at(h + 8), u64_at(h + 32));
        if kind == PT_LOAD && !within(offset, filesz) {
            return Err(short(&format!(
                "loadable segment {k} ends at byte {}",
                offset.saturating_add(filesz)
            )));
        }
    }
    Ok(())
}

impl Fmi2Library {
    /// Loads `path` and resolves every function; the error lists all missing ones.
    pub fn load(path: &Path) -> Result<Self, HostError> {
        check_elf(path)
            .map_err(|e| HostError::Library(format!("cannot load {}: {e}", path.display())))?;
        // SAFETY: loading a shared library runs its initialisers; an FMU binary is trusted code.
        let lib = unsafe { libloading::Library::new(path) }.map_err(|e| {
            HostError::Library(format!("cannot load {}: {}", path.display(), chain(&e)))
        })?;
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
