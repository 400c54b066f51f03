//! The C ABI: the 34 FMI 2.0 co-simulation functions (25 common + 9 co-simulation) with their exact
//! signatures. This layer only checks pointers, decodes arguments, maps statuses and catches
//! panics (a panic becomes fmi2Fatal and a log message, never an abort of the host); all logic is
//! in [`super::instance::Instance`].
//!
//! Memory management callbacks are never called (`canNotUseMemoryManagementFunctions="true"`;
//! fmusim passes `allocateMemory = NULL`). Each fmi2Component is a heap-allocated, independent
//! instance: there is no global mutable state, so instances may live on different threads.
#![allow(
    non_camel_case_types,
    non_snake_case,
    non_upper_case_globals,
    clippy::missing_safety_doc
)]

use std::any::Any;
use std::ffi::{c_char, c_int, c_uint, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

use super::instance::{Instance, InstantiateArgs, Status, StatusKind};
use super::state::FmuState;

/// fmi2Component: an opaque instance pointer.
pub type fmi2Component = *mut c_void;
/// fmi2ComponentEnvironment: the host's pointer handed back to the logger.
pub type fmi2ComponentEnvironment = *mut c_void;
/// fmi2FMUstate: an opaque state pointer.
pub type fmi2FMUstate = *mut c_void;
/// fmi2ValueReference.
pub type fmi2ValueReference = c_uint;
/// fmi2Real.
pub type fmi2Real = f64;
/// fmi2Integer.
pub type fmi2Integer = c_int;
/// fmi2Boolean: a C int (0 false, anything else true).
pub type fmi2Boolean = c_int;
/// fmi2Char.
pub type fmi2Char = c_char;
/// fmi2String.
pub type fmi2String = *const fmi2Char;
/// fmi2Byte.
pub type fmi2Byte = c_char;
/// fmi2Status (an enum in C).
pub type fmi2Status = c_int;
/// fmi2Type (an enum in C).
pub type fmi2Type = c_int;
/// fmi2StatusKind (an enum in C).
pub type fmi2StatusKind = c_int;

/// fmi2OK.
pub const fmi2OK: fmi2Status = 0;
/// fmi2Warning.
pub const fmi2Warning: fmi2Status = 1;
/// fmi2Discard.
pub const fmi2Discard: fmi2Status = 2;
/// fmi2Error.
pub const fmi2Error: fmi2Status = 3;
/// fmi2Fatal.
pub const fmi2Fatal: fmi2Status = 4;
/// fmi2Pending.
pub const fmi2Pending: fmi2Status = 5;
/// fmi2True.
pub const fmi2True: fmi2Boolean = 1;
/// fmi2False.
pub const fmi2False: fmi2Boolean = 0;

/// The host's variadic logger; the FMU calls it with the format `"%s"` and the message.
pub type fmi2CallbackLogger = Option<
    unsafe extern "C" fn(
        fmi2ComponentEnvironment,
        fmi2String,
        fmi2Status,
        fmi2String,
        fmi2String,
        ...
    ),
>;
/// allocateMemory (never called).
pub type fmi2CallbackAllocateMemory = Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>;
/// freeMemory (never called).
pub type fmi2CallbackFreeMemory = Option<unsafe extern "C" fn(*mut c_void)>;
/// stepFinished (never called: no asynchronous steps).
pub type fmi2StepFinished = Option<unsafe extern "C" fn(fmi2ComponentEnvironment, fmi2Status)>;

/// fmi2CallbackFunctions.
#[repr(C)]
#[derive(Clone, Copy)]
pub struct fmi2CallbackFunctions {
    /// Logger (required).
    pub logger: fmi2CallbackLogger,
    /// Not used.
    pub allocateMemory: fmi2CallbackAllocateMemory,
    /// Not used.
    pub freeMemory: fmi2CallbackFreeMemory,
    /// Not used.
    pub stepFinished: fmi2StepFinished,
    /// Handed back to the logger.
    pub componentEnvironment: fmi2ComponentEnvironment,
}

const COMPONENT_MAGIC: u64 = 0x484d_5354_434f_4d50;
const STATE_MAGIC: u64 = 0x484d_5354_5354_4154;

struct Component {
    magic: u64,
    instance: Instance,
    /// Keeps fmi2GetString results alive until the next call.
    strings: Vec<CString>,
}

struct StateBox {
    magic: u64,
    state: FmuState,
}

/// The host's logger and environment. The standard guarantees the environment stays valid for
/// the instance's lifetime and that one instance is not called from two threads at once, which is
/// what makes moving it to the instance's thread sound.
struct HostLogger {
    logger: unsafe extern "C" fn(
        fmi2ComponentEnvironment,
        fmi2String,
        fmi2Status,
        fmi2String,
        fmi2String,
        ...
    ),
    env: fmi2ComponentEnvironment,
    name: CString,
}
unsafe impl Send for HostLogger {}

fn c_string(s: &str) -> CString {
    CString::new(s.replace('\0', "\\0")).expect("NULs replaced")
}

impl HostLogger {
    fn emit(&self, status: Status, category: &str, message: &str) {
        let cat = c_string(category);
        let msg = c_string(message);
        // SAFETY: the host's logger, called with a "%s" format and one C-string argument.
        unsafe {
            (self.logger)(
                self.env,
                self.name.as_ptr(),
                status as c_int,
                cat.as_ptr(),
                c"%s".as_ptr(),
                msg.as_ptr(),
            )
        }
    }
}

fn panic_message(p: &(dyn Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic payload".into()
    }
}

unsafe fn component<'a>(c: fmi2Component) -> Option<&'a mut Component> {
    if c.is_null() {
        return None;
    }
    let comp = &mut *(c as *mut Component);
    (comp.magic == COMPONENT_MAGIC).then_some(comp)
}

/// Runs `body` on the instance behind `c`, turning a panic into fmi2Fatal.
fn guarded(
    c: fmi2Component,
    function: &str,
    body: impl FnOnce(&mut Component) -> Status,
) -> fmi2Status {
    // SAFETY: `c` is either NULL, or a pointer returned by fmi2Instantiate and not yet freed.
    let Some(comp) = (unsafe { component(c) }) else {
        return fmi2Error;
    };
    let ptr: *mut Component = comp;
    match catch_unwind(AssertUnwindSafe(|| body(unsafe { &mut *ptr }))) {
        Ok(s) => s as fmi2Status,
        Err(payload) => {
            let msg = format!(
                "{function}: internal panic: {}",
                panic_message(payload.as_ref())
            );
            let _ = catch_unwind(AssertUnwindSafe(|| {
                unsafe { &mut *ptr }.instance.mark_fatal(&msg)
            }));
            fmi2Fatal
        }
    }
}

unsafe fn slice<'a, T>(p: *const T, n: usize) -> Option<&'a [T]> {
    if n == 0 {
        Some(&[])
    } else if p.is_null() {
        None
    } else {
        Some(std::slice::from_raw_parts(p, n))
    }
}

unsafe fn slice_mut<'a, T>(p: *mut T, n: usize) -> Option<&'a mut [T]> {
    if n == 0 {
        Some(&mut [])
    } else if p.is_null() {
        None
    } else {
        Some(std::slice::from_raw_parts_mut(p, n))
    }
}

unsafe fn string_arg<'a>(p: fmi2String) -> Option<std::borrow::Cow<'a, str>> {
    if p.is_null() {
        None
    } else {
        Some(CStr::from_ptr(p).to_string_lossy())
    }
}

unsafe fn state_box<'a>(s: fmi2FMUstate) -> Option<&'a mut StateBox> {
    if s.is_null() {
        return None;
    }
    let b = &mut *(s as *mut StateBox);
    (b.magic == STATE_MAGIC).then_some(b)
}

fn null_arg(comp: &Component, function: &str, what: &str) -> Status {
    comp.instance
        .reject_call(format!("{function}: {what} is NULL"))
}

// ---------------------------------------------------------------------------------------------
// Common functions (25)
// ---------------------------------------------------------------------------------------------

/// fmi2GetTypesPlatform: "default".
#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

/// fmi2GetVersion: "2.0".
#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

/// fmi2SetDebugLogging.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetDebugLogging(
    c: fmi2Component,
    loggingOn: fmi2Boolean,
    nCategories: usize,
    categories: *const fmi2String,
) -> fmi2Status {
    guarded(c, "fmi2SetDebugLogging", |comp| {
        let Some(cats) = slice(categories, nCategories) else {
            return null_arg(comp, "fmi2SetDebugLogging", "categories");
        };
        let mut names = Vec::with_capacity(cats.len());
        for &p in cats {
            match string_arg(p) {
                Some(s) => names.push(s.into_owned()),
                None => return null_arg(comp, "fmi2SetDebugLogging", "a category"),
            }
        }
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        comp.instance.set_debug_logging(loggingOn != 0, &refs)
    })
}

/// fmi2Instantiate: NULL on failure (logged when a logger is available).
#[no_mangle]
pub unsafe extern "C" fn fmi2Instantiate(
    instanceName: fmi2String,
    fmuType: fmi2Type,
    fmuGUID: fmi2String,
    fmuResourceLocation: fmi2String,
    functions: *const fmi2CallbackFunctions,
    visible: fmi2Boolean,
    loggingOn: fmi2Boolean,
) -> fmi2Component {
    let _ = visible;
    let r = catch_unwind(AssertUnwindSafe(|| {
        if functions.is_null() {
            return std::ptr::null_mut();
        }
        let f = *functions;
        let Some(logger) = f.logger else {
            return std::ptr::null_mut();
        };
        let name = string_arg(instanceName).map(|s| s.into_owned());
        let host = HostLogger {
            logger,
            env: f.componentEnvironment,
            name: c_string(name.as_deref().unwrap_or("")),
        };
        let Some(name) = name else {
            host.emit(
                Status::Error,
                "logStatusError",
                "fmi2Instantiate: instanceName is NULL",
            );
            return std::ptr::null_mut();
        };
        let Some(guid) = string_arg(fmuGUID) else {
            host.emit(
                Status::Error,
                "logStatusError",
                "fmi2Instantiate: fmuGUID is NULL",
            );
            return std::ptr::null_mut();
        };
        let location = string_arg(fmuResourceLocation);
        let args = InstantiateArgs {
            instance_name: &name,
            fmu_type: fmuType,
            guid: &guid,
            resource_location: location.as_deref(),
            logging_on: loggingOn != 0,
        };
        let sink = Box::new(move |s: Status, cat: &str, msg: &str| host.emit(s, cat, msg));
        match Instance::instantiate_default(&args, sink) {
            Some(instance) => Box::into_raw(Box::new(Component {
                magic: COMPONENT_MAGIC,
                instance,
                strings: Vec::new(),
            })) as fmi2Component,
            None => std::ptr::null_mut(),
        }
    }));
    r.unwrap_or(std::ptr::null_mut())
}

/// fmi2FreeInstance: valid in every mode; NULL is ignored.
#[no_mangle]
pub unsafe extern "C" fn fmi2FreeInstance(c: fmi2Component) {
    if component(c).is_none() {
        return;
    }
    let _ = catch_unwind(AssertUnwindSafe(|| {
        let mut b = Box::from_raw(c as *mut Component);
        b.magic = 0;
        drop(b);
    }));
}

/// fmi2SetupExperiment.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetupExperiment(
    c: fmi2Component,
    toleranceDefined: fmi2Boolean,
    tolerance: fmi2Real,
    startTime: fmi2Real,
    stopTimeDefined: fmi2Boolean,
    stopTime: fmi2Real,
) -> fmi2Status {
    guarded(c, "fmi2SetupExperiment", |comp| {
        comp.instance.setup_experiment(
            (toleranceDefined != 0).then_some(tolerance),
            startTime,
            (stopTimeDefined != 0).then_some(stopTime),
        )
    })
}

/// fmi2EnterInitializationMode.
#[no_mangle]
pub unsafe extern "C" fn fmi2EnterInitializationMode(c: fmi2Component) -> fmi2Status {
    guarded(c, "fmi2EnterInitializationMode", |comp| {
        comp.instance.enter_initialization_mode()
    })
}

/// fmi2ExitInitializationMode.
#[no_mangle]
pub unsafe extern "C" fn fmi2ExitInitializationMode(c: fmi2Component) -> fmi2Status {
    guarded(c, "fmi2ExitInitializationMode", |comp| {
        comp.instance.exit_initialization_mode()
    })
}

/// fmi2Terminate.
#[no_mangle]
pub unsafe extern "C" fn fmi2Terminate(c: fmi2Component) -> fmi2Status {
    guarded(c, "fmi2Terminate", |comp| comp.instance.terminate())
}

/// fmi2Reset.
#[no_mangle]
pub unsafe extern "C" fn fmi2Reset(c: fmi2Component) -> fmi2Status {
    guarded(c, "fmi2Reset", |comp| comp.instance.reset())
}

/// fmi2GetReal.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Real,
) -> fmi2Status {
    guarded(c, "fmi2GetReal", |comp| {
        match (slice(vr, nvr), slice_mut(value, nvr)) {
            (Some(vr), Some(value)) => comp.instance.get_real(vr, value),
            _ => null_arg(comp, "fmi2GetReal", "vr or value"),
        }
    })
}

/// fmi2GetInteger.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Integer,
) -> fmi2Status {
    guarded(c, "fmi2GetInteger", |comp| {
        match (slice(vr, nvr), slice_mut(value, nvr)) {
            (Some(vr), Some(value)) => comp.instance.get_integer(vr, value),
            _ => null_arg(comp, "fmi2GetInteger", "vr or value"),
        }
    })
}

/// fmi2GetBoolean.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    guarded(c, "fmi2GetBoolean", |comp| {
        match (slice(vr, nvr), slice_mut(value, nvr)) {
            (Some(vr), Some(value)) => {
                let mut b = vec![false; nvr];
                let s = comp.instance.get_boolean(vr, &mut b);
                if s == Status::Ok {
                    for (o, x) in value.iter_mut().zip(b) {
                        *o = if x { fmi2True } else { fmi2False };
                    }
                }
                s
            }
            _ => null_arg(comp, "fmi2GetBoolean", "vr or value"),
        }
    })
}

/// fmi2GetString: the pointers stay valid until the next call on this instance.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *mut fmi2String,
) -> fmi2Status {
    guarded(c, "fmi2GetString", |comp| {
        match (slice(vr, nvr), slice_mut(value, nvr)) {
            (Some(vr), Some(value)) => match comp.instance.get_string(vr) {
                Ok(strings) => {
                    comp.strings = strings.iter().map(|s| c_string(s)).collect();
                    for (o, s) in value.iter_mut().zip(&comp.strings) {
                        *o = s.as_ptr();
                    }
                    Status::Ok
                }
                Err(s) => s,
            },
            _ => null_arg(comp, "fmi2GetString", "vr or value"),
        }
    })
}

/// fmi2SetReal.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetReal(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Real,
) -> fmi2Status {
    guarded(c, "fmi2SetReal", |comp| {
        match (slice(vr, nvr), slice(value, nvr)) {
            (Some(vr), Some(value)) => comp.instance.set_real(vr, value),
            _ => null_arg(comp, "fmi2SetReal", "vr or value"),
        }
    })
}

/// fmi2SetInteger.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetInteger(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Integer,
) -> fmi2Status {
    guarded(c, "fmi2SetInteger", |comp| {
        match (slice(vr, nvr), slice(value, nvr)) {
            (Some(vr), Some(value)) => comp.instance.set_integer(vr, value),
            _ => null_arg(comp, "fmi2SetInteger", "vr or value"),
        }
    })
}

/// fmi2SetBoolean.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetBoolean(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2Boolean,
) -> fmi2Status {
    guarded(c, "fmi2SetBoolean", |comp| {
        match (slice(vr, nvr), slice(value, nvr)) {
            (Some(vr), Some(value)) => {
                let b: Vec<bool> = value.iter().map(|x| *x != 0).collect();
                comp.instance.set_boolean(vr, &b)
            }
            _ => null_arg(comp, "fmi2SetBoolean", "vr or value"),
        }
    })
}

/// fmi2SetString.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetString(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    value: *const fmi2String,
) -> fmi2Status {
    guarded(c, "fmi2SetString", |comp| {
        match (slice(vr, nvr), slice(value, nvr)) {
            (Some(vr), Some(value)) => {
                let mut v = Vec::with_capacity(nvr);
                for &p in value {
                    match string_arg(p) {
                        Some(s) => v.push(s.into_owned()),
                        None => return null_arg(comp, "fmi2SetString", "a string value"),
                    }
                }
                comp.instance.set_string(vr, &v)
            }
            _ => null_arg(comp, "fmi2SetString", "vr or value"),
        }
    })
}

/// fmi2GetFMUstate: reuses `*FMUstate` when it is a state of this FMU, allocates otherwise.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    guarded(c, "fmi2GetFMUstate", |comp| {
        if FMUstate.is_null() {
            return null_arg(comp, "fmi2GetFMUstate", "FMUstate");
        }
        let existing = *FMUstate;
        if !existing.is_null() && state_box(existing).is_none() {
            return comp
                .instance
                .reject_call("fmi2GetFMUstate: *FMUstate is neither NULL nor a state of this FMU");
        }
        match comp.instance.get_fmu_state() {
            Ok(state) => {
                match state_box(existing) {
                    Some(b) => b.state = state,
                    None => {
                        *FMUstate = Box::into_raw(Box::new(StateBox {
                            magic: STATE_MAGIC,
                            state,
                        })) as fmi2FMUstate
                    }
                }
                Status::Ok
            }
            Err(s) => s,
        }
    })
}

/// fmi2SetFMUstate.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetFMUstate(c: fmi2Component, FMUstate: fmi2FMUstate) -> fmi2Status {
    guarded(c, "fmi2SetFMUstate", |comp| match state_box(FMUstate) {
        Some(b) => comp.instance.set_fmu_state(&b.state),
        None => comp
            .instance
            .reject_call("fmi2SetFMUstate: FMUstate is NULL or not a state of this FMU"),
    })
}

/// fmi2FreeFMUstate: frees `*FMUstate` and sets it to NULL; a NULL `*FMUstate` is a no-op.
#[no_mangle]
pub unsafe extern "C" fn fmi2FreeFMUstate(
    c: fmi2Component,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    guarded(c, "fmi2FreeFMUstate", |comp| {
        // FMI 2.0 §4.2.4: not in the fatal state (no call but fmi2FreeInstance is).
        let s = comp.instance.check_state_functions("fmi2FreeFMUstate");
        if s != Status::Ok {
            return s;
        }
        if FMUstate.is_null() {
            return null_arg(comp, "fmi2FreeFMUstate", "FMUstate");
        }
        if (*FMUstate).is_null() {
            return Status::Ok;
        }
        if state_box(*FMUstate).is_none() {
            return comp
                .instance
                .reject_call("fmi2FreeFMUstate: *FMUstate is not a state of this FMU");
        }
        let mut b = Box::from_raw(*FMUstate as *mut StateBox);
        b.magic = 0;
        drop(b);
        *FMUstate = std::ptr::null_mut();
        Status::Ok
    })
}

/// fmi2SerializedFMUstateSize.
#[no_mangle]
pub unsafe extern "C" fn fmi2SerializedFMUstateSize(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    size: *mut usize,
) -> fmi2Status {
    guarded(c, "fmi2SerializedFMUstateSize", |comp| {
        let s = comp
            .instance
            .check_state_functions("fmi2SerializedFMUstateSize");
        if s != Status::Ok {
            return s;
        }
        match (state_box(FMUstate), size.is_null()) {
            (Some(b), false) => match b.state.serialize() {
                Ok(bytes) => {
                    *size = bytes.len();
                    Status::Ok
                }
                Err(e) => comp
                    .instance
                    .reject_call(format!("fmi2SerializedFMUstateSize: {e}")),
            },
            _ => comp
                .instance
                .reject_call("fmi2SerializedFMUstateSize: FMUstate invalid or size NULL"),
        }
    })
}

/// fmi2SerializeFMUstate: `size` must be at least fmi2SerializedFMUstateSize.
#[no_mangle]
pub unsafe extern "C" fn fmi2SerializeFMUstate(
    c: fmi2Component,
    FMUstate: fmi2FMUstate,
    serializedState: *mut fmi2Byte,
    size: usize,
) -> fmi2Status {
    guarded(c, "fmi2SerializeFMUstate", |comp| {
        let s = comp.instance.check_state_functions("fmi2SerializeFMUstate");
        if s != Status::Ok {
            return s;
        }
        let Some(b) = state_box(FMUstate) else {
            return comp
                .instance
                .reject_call("fmi2SerializeFMUstate: FMUstate is NULL or not a state of this FMU");
        };
        let bytes = match b.state.serialize() {
            Ok(bytes) => bytes,
            Err(e) => {
                return comp
                    .instance
                    .reject_call(format!("fmi2SerializeFMUstate: {e}"))
            }
        };
        if size < bytes.len() {
            return comp.instance.reject_call(format!(
                "fmi2SerializeFMUstate: buffer of {size} bytes, {} needed",
                bytes.len()
            ));
        }
        match slice_mut(serializedState as *mut u8, bytes.len()) {
            Some(out) => {
                out.copy_from_slice(&bytes);
                Status::Ok
            }
            None => null_arg(comp, "fmi2SerializeFMUstate", "serializedState"),
        }
    })
}

/// fmi2DeSerializeFMUstate: rejects bytes that are not a state of this FMU (magic, version,
/// length, checksum); reuses a non-NULL `*FMUstate`.
#[no_mangle]
pub unsafe extern "C" fn fmi2DeSerializeFMUstate(
    c: fmi2Component,
    serializedState: *const fmi2Byte,
    size: usize,
    FMUstate: *mut fmi2FMUstate,
) -> fmi2Status {
    guarded(c, "fmi2DeSerializeFMUstate", |comp| {
        let s = comp
            .instance
            .check_state_functions("fmi2DeSerializeFMUstate");
        if s != Status::Ok {
            return s;
        }
        if FMUstate.is_null() {
            return null_arg(comp, "fmi2DeSerializeFMUstate", "FMUstate");
        }
        let Some(bytes) = slice(serializedState as *const u8, size) else {
            return null_arg(comp, "fmi2DeSerializeFMUstate", "serializedState");
        };
        let existing = *FMUstate;
        if !existing.is_null() && state_box(existing).is_none() {
            return comp.instance.reject_call(
                "fmi2DeSerializeFMUstate: *FMUstate is neither NULL nor a state of this FMU",
            );
        }
        match FmuState::deserialize(bytes) {
            Ok(state) => {
                match state_box(existing) {
                    Some(b) => b.state = state,
                    None => {
                        *FMUstate = Box::into_raw(Box::new(StateBox {
                            magic: STATE_MAGIC,
                            state,
                        })) as fmi2FMUstate
                    }
                }
                Status::Ok
            }
            Err(e) => comp
                .instance
                .reject_call(format!("fmi2DeSerializeFMUstate: {e}")),
        }
    })
}

/// fmi2GetDirectionalDerivative (seven parameters).
#[no_mangle]
pub unsafe extern "C" fn fmi2GetDirectionalDerivative(
    c: fmi2Component,
    vUnknown_ref: *const fmi2ValueReference,
    nUnknown: usize,
    vKnown_ref: *const fmi2ValueReference,
    nKnown: usize,
    dvKnown: *const fmi2Real,
    dvUnknown: *mut fmi2Real,
) -> fmi2Status {
    guarded(c, "fmi2GetDirectionalDerivative", |comp| {
        match (
            slice(vUnknown_ref, nUnknown),
            slice(vKnown_ref, nKnown),
            slice(dvKnown, nKnown),
            slice_mut(dvUnknown, nUnknown),
        ) {
            (Some(u), Some(k), Some(dk), Some(du)) => {
                comp.instance.directional_derivative(u, k, dk, du)
            }
            _ => null_arg(comp, "fmi2GetDirectionalDerivative", "an array argument"),
        }
    })
}

// ---------------------------------------------------------------------------------------------
// Co-simulation functions (9)
// ---------------------------------------------------------------------------------------------

/// fmi2SetRealInputDerivatives: unsupported (F is held over a step), fmi2Error.
#[no_mangle]
pub unsafe extern "C" fn fmi2SetRealInputDerivatives(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    order: *const fmi2Integer,
    value: *const fmi2Real,
) -> fmi2Status {
    let _ = (vr, nvr, order, value);
    guarded(c, "fmi2SetRealInputDerivatives", |comp| {
        comp.instance.set_real_input_derivatives()
    })
}

/// fmi2GetRealOutputDerivatives: unsupported (maxOutputDerivativeOrder = 0), fmi2Error.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealOutputDerivatives(
    c: fmi2Component,
    vr: *const fmi2ValueReference,
    nvr: usize,
    order: *const fmi2Integer,
    value: *mut fmi2Real,
) -> fmi2Status {
    let _ = (vr, nvr, order, value);
    guarded(c, "fmi2GetRealOutputDerivatives", |comp| {
        comp.instance.get_real_output_derivatives()
    })
}

/// fmi2DoStep.
#[no_mangle]
pub unsafe extern "C" fn fmi2DoStep(
    c: fmi2Component,
    currentCommunicationPoint: fmi2Real,
    communicationStepSize: fmi2Real,
    noSetFMUStatePriorToCurrentPoint: fmi2Boolean,
) -> fmi2Status {
    // No history is kept before the current point, so the flag frees nothing.
    let _ = noSetFMUStatePriorToCurrentPoint;
    guarded(c, "fmi2DoStep", |comp| {
        comp.instance
            .do_step(currentCommunicationPoint, communicationStepSize)
    })
}

/// fmi2CancelStep: fmi2Error (steps are synchronous).
#[no_mangle]
pub unsafe extern "C" fn fmi2CancelStep(c: fmi2Component) -> fmi2Status {
    guarded(c, "fmi2CancelStep", |comp| comp.instance.cancel_step())
}

/// fmi2GetStatus: fmi2Error (only defined after fmi2Pending, which never happens).
#[no_mangle]
pub unsafe extern "C" fn fmi2GetStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Status,
) -> fmi2Status {
    let _ = value;
    guarded(c, "fmi2GetStatus", |comp| {
        comp.instance.get_status(StatusKind::from_c(s))
    })
}

/// fmi2GetRealStatus: fmi2LastSuccessfulTime.
#[no_mangle]
pub unsafe extern "C" fn fmi2GetRealStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Real,
) -> fmi2Status {
    guarded(c, "fmi2GetRealStatus", |comp| {
        if value.is_null() {
            return null_arg(comp, "fmi2GetRealStatus", "value");
        }
        match comp.instance.get_real_status(StatusKind::from_c(s)) {
            Ok(x) => {
                *value = x;
                Status::Ok
            }
            Err(st) => st,
        }
    })
}

/// fmi2GetIntegerStatus: fmi2Error (FMI 2.0 defines no integer status).
#[no_mangle]
pub unsafe extern "C" fn fmi2GetIntegerStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Integer,
) -> fmi2Status {
    guarded(c, "fmi2GetIntegerStatus", |comp| {
        match comp.instance.get_integer_status(StatusKind::from_c(s)) {
            Ok(x) if !value.is_null() => {
                *value = x;
                Status::Ok
            }
            Ok(_) => null_arg(comp, "fmi2GetIntegerStatus", "value"),
            Err(st) => st,
        }
    })
}

/// fmi2GetBooleanStatus: fmi2Terminated (always false).
#[no_mangle]
pub unsafe extern "C" fn fmi2GetBooleanStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2Boolean,
) -> fmi2Status {
    guarded(c, "fmi2GetBooleanStatus", |comp| {
        if value.is_null() {
            return null_arg(comp, "fmi2GetBooleanStatus", "value");
        }
        match comp.instance.get_boolean_status(StatusKind::from_c(s)) {
            Ok(x) => {
                *value = if x { fmi2True } else { fmi2False };
                Status::Ok
            }
            Err(st) => st,
        }
    })
}

/// fmi2GetStringStatus: fmi2Error (fmi2PendingStatus needs asynchronous steps).
#[no_mangle]
pub unsafe extern "C" fn fmi2GetStringStatus(
    c: fmi2Component,
    s: fmi2StatusKind,
    value: *mut fmi2String,
) -> fmi2Status {
    let _ = value;
    guarded(c, "fmi2GetStringStatus", |comp| {
        match comp.instance.get_string_status(StatusKind::from_c(s)) {
            Ok(_) => Status::Error,
            Err(st) => st,
        }
    })
}

/// The names of the 34 exported functions (for importers that check a binary).
pub const FUNCTION_NAMES: [&str; 34] = [
    "fmi2GetTypesPlatform",
    "fmi2GetVersion",
    "fmi2SetDebugLogging",
    "fmi2Instantiate",
    "fmi2FreeInstance",
    "fmi2SetupExperiment",
    "fmi2EnterInitializationMode",
    "fmi2ExitInitializationMode",
    "fmi2Terminate",
    "fmi2Reset",
    "fmi2GetReal",
    "fmi2GetInteger",
    "fmi2GetBoolean",
    "fmi2GetString",
    "fmi2SetReal",
    "fmi2SetInteger",
    "fmi2SetBoolean",
    "fmi2SetString",
    "fmi2GetFMUstate",
    "fmi2SetFMUstate",
    "fmi2FreeFMUstate",
    "fmi2SerializedFMUstateSize",
    "fmi2SerializeFMUstate",
    "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative",
    "fmi2SetRealInputDerivatives",
    "fmi2GetRealOutputDerivatives",
    "fmi2DoStep",
    "fmi2CancelStep",
    "fmi2GetStatus",
    "fmi2GetRealStatus",
    "fmi2GetIntegerStatus",
    "fmi2GetBooleanStatus",
    "fmi2GetStringStatus",
];

#[cfg(test)]
#[path = "state_table_tests.rs"]
mod state_table_tests;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fmi::instance::Mode;
    use std::sync::{Arc, Mutex};

    #[test]
    fn a_panic_becomes_fatal_and_is_logged() {
        assert_eq!(
            guarded(std::ptr::null_mut(), "x", |_| Status::Ok),
            fmi2Error
        );
        let log: Arc<Mutex<Vec<String>>> = Default::default();
        let l2 = log.clone();
        let args = InstantiateArgs {
            instance_name: "p",
            fmu_type: 1,
            guid: crate::fmi::variables::GUID,
            resource_location: None,
            logging_on: false,
        };
        let sink =
            Box::new(move |_: Status, _: &str, m: &str| l2.lock().unwrap().push(m.to_string()));
        let instance = Instance::instantiate_default(&args, sink).unwrap();
        let c = Box::into_raw(Box::new(Component {
            magic: COMPONENT_MAGIC,
            instance,
            strings: Vec::new(),
        })) as fmi2Component;
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let s = guarded(c, "fmi2DoStep", |_| panic!("boom"));
        std::panic::set_hook(prev);
        assert_eq!(s, fmi2Fatal);
        assert!(log
            .lock()
            .unwrap()
            .iter()
            .any(|m| m.contains("internal panic: boom")));
        unsafe {
            assert_eq!(component(c).unwrap().instance.mode(), Mode::Fatal);
            assert_eq!(fmi2EnterInitializationMode(c), fmi2Error);
            fmi2FreeInstance(c);
        }
    }
}
