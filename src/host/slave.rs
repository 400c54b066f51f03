//! A safe wrapper around one instance of a loaded FMU, with the host side of the logger.
//!
//! The FMI logger is a C-variadic function, which stable Rust cannot define; the tiny C shim
//! `csrc/logger.c` formats the message with vsnprintf and forwards it to `log_sink`, which stores
//! it in the slave's own buffer (the componentEnvironment points to it, so there is no global
//! state and several slaves can log concurrently).

use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::sync::{Arc, Mutex};

use crate::fmi::ffi::{fmi2CallbackFunctions, fmi2Component, fmi2FMUstate, fmi2Status, fmi2String};

use super::Fmi2Library;

extern "C" {
    fn homeostat_host_logger(
        env: *mut c_void,
        instance: fmi2String,
        status: fmi2Status,
        category: fmi2String,
        message: fmi2String,
        ...
    );
}

type SinkFn = unsafe extern "C" fn(*mut c_void, *const c_char, c_int, *const c_char, *const c_char);

/// Layout shared with `homeostat_log_env` in csrc/logger.c.
#[repr(C)]
struct LogEnv {
    sink: SinkFn,
    user: *mut c_void,
}

/// One message the FMU logged.
#[derive(Clone, Debug)]
pub struct LogRecord {
    /// Instance name the FMU passed.
    pub instance: String,
    /// fmi2Status of the message.
    pub status: i32,
    /// Log category.
    pub category: String,
    /// The formatted message.
    pub message: String,
}

struct LogBuffer {
    records: Mutex<Vec<LogRecord>>,
    echo: bool,
}

unsafe fn lossy(p: *const c_char) -> String {
    if p.is_null() {
        String::new()
    } else {
        CStr::from_ptr(p).to_string_lossy().into_owned()
    }
}

/// Receives formatted messages from the C shim.
unsafe extern "C" fn log_sink(
    user: *mut c_void,
    instance: *const c_char,
    status: c_int,
    category: *const c_char,
    message: *const c_char,
) {
    let _ = std::panic::catch_unwind(|| {
        let buffer = &*(user as *const LogBuffer);
        let rec = LogRecord {
            instance: lossy(instance),
            status,
            category: lossy(category),
            message: lossy(message),
        };
        if buffer.echo {
            eprintln!(
                "[{}] {} {}: {}",
                status_name(status),
                rec.instance,
                rec.category,
                rec.message
            );
        }
        if let Ok(mut r) = buffer.records.lock() {
            r.push(rec);
        }
    });
}

/// The C name of an fmi2Status value.
pub fn status_name(s: i32) -> &'static str {
    match s {
        0 => "fmi2OK",
        1 => "fmi2Warning",
        2 => "fmi2Discard",
        3 => "fmi2Error",
        4 => "fmi2Fatal",
        5 => "fmi2Pending",
        _ => "invalid fmi2Status",
    }
}

/// A call that returned a status other than fmi2OK or fmi2Warning.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{function} returned {}{}", status_name(*status), if messages.is_empty() { String::new() } else { format!(": {}", messages.join("; ")) })]
pub struct FmiError {
    /// The fmi2 function.
    pub function: &'static str,
    /// Its status.
    pub status: i32,
    /// Messages the FMU logged during the call.
    pub messages: Vec<String>,
}

/// An opaque FMU state handle (free it with [`Slave::free_fmu_state`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StateHandle(pub fmi2FMUstate);

/// One FMU instance.
pub struct Slave {
    lib: Arc<Fmi2Library>,
    c: fmi2Component,
    _env: Box<LogEnv>,
    buffer: Box<LogBuffer>,
}

// SAFETY: FMI 2.0 allows an instance to be used from any thread, one call at a time, which
// `&mut self` enforces; the log buffer is behind a mutex.
unsafe impl Send for Slave {}

impl Slave {
    /// fmi2Instantiate as a co-simulation slave. With `logging_on` the FMU's debug messages are
    /// also echoed to stderr.
    pub fn instantiate(
        lib: Arc<Fmi2Library>,
        name: &str,
        guid: &str,
        resource_uri: &str,
        logging_on: bool,
    ) -> Result<Self, FmiError> {
        let buffer = Box::new(LogBuffer {
            records: Mutex::new(Vec::new()),
            echo: logging_on,
        });
        let mut env = Box::new(LogEnv {
            sink: log_sink,
            user: &*buffer as *const LogBuffer as *mut c_void,
        });
        let callbacks = fmi2CallbackFunctions {
            logger: Some(homeostat_host_logger),
            allocateMemory: None,
            freeMemory: None,
            stepFinished: None,
            componentEnvironment: &mut *env as *mut LogEnv as *mut c_void,
        };
        let cs = |s: &str| CString::new(s).unwrap_or_default();
        let (n, g, r) = (cs(name), cs(guid), cs(resource_uri));
        // SAFETY: valid C strings and callbacks that outlive the instance (boxed in the slave).
        let c = unsafe {
            (lib.instantiate)(
                n.as_ptr(),
                1,
                g.as_ptr(),
                r.as_ptr(),
                &callbacks,
                0,
                logging_on as i32,
            )
        };
        if c.is_null() {
            let messages = buffer
                .records
                .lock()
                .map(|r| r.iter().map(|x| x.message.clone()).collect())
                .unwrap_or_default();
            return Err(FmiError {
                function: "fmi2Instantiate",
                status: 3,
                messages,
            });
        }
        Ok(Self {
            lib,
            c,
            _env: env,
            buffer,
        })
    }

    /// The raw function table and component, for calls the wrapper does not cover.
    pub fn raw(&self) -> (&Fmi2Library, fmi2Component) {
        (&self.lib, self.c)
    }

    /// Drains the messages logged so far.
    pub fn take_log(&self) -> Vec<LogRecord> {
        self.buffer
            .records
            .lock()
            .map(|mut r| std::mem::take(&mut *r))
            .unwrap_or_default()
    }

    /// Maps a raw status to Ok(status) for OK/Warning, Err otherwise (with the logged messages).
    pub fn check(
        &self,
        function: &'static str,
        status: fmi2Status,
    ) -> Result<fmi2Status, FmiError> {
        if status == 0 || status == 1 {
            Ok(status)
        } else {
            let messages = self
                .take_log()
                .into_iter()
                .filter(|r| r.status >= 2)
                .map(|r| r.message)
                .collect();
            Err(FmiError {
                function,
                status,
                messages,
            })
        }
    }

    /// fmi2SetDebugLogging.
    pub fn set_debug_logging(
        &mut self,
        on: bool,
        categories: &[&str],
    ) -> Result<fmi2Status, FmiError> {
        let cs: Vec<CString> = categories
            .iter()
            .map(|c| CString::new(*c).unwrap_or_default())
            .collect();
        let ptrs: Vec<fmi2String> = cs.iter().map(|c| c.as_ptr()).collect();
        let s =
            unsafe { (self.lib.set_debug_logging)(self.c, on as i32, ptrs.len(), ptrs.as_ptr()) };
        self.check("fmi2SetDebugLogging", s)
    }

    /// fmi2SetupExperiment (no tolerance).
    pub fn setup_experiment(
        &mut self,
        start: f64,
        stop: Option<f64>,
    ) -> Result<fmi2Status, FmiError> {
        let s = unsafe {
            (self.lib.setup_experiment)(
                self.c,
                0,
                0.0,
                start,
                stop.is_some() as i32,
                stop.unwrap_or(0.0),
            )
        };
        self.check("fmi2SetupExperiment", s)
    }

    /// fmi2EnterInitializationMode.
    pub fn enter_initialization_mode(&mut self) -> Result<fmi2Status, FmiError> {
        let s = unsafe { (self.lib.enter_initialization_mode)(self.c) };
        self.check("fmi2EnterInitializationMode", s)
    }

    /// fmi2ExitInitializationMode.
    pub fn exit_initialization_mode(&mut self) -> Result<fmi2Status, FmiError> {
        let s = unsafe { (self.lib.exit_initialization_mode)(self.c) };
        self.check("fmi2ExitInitializationMode", s)
    }

    /// fmi2Terminate.
    pub fn terminate(&mut self) -> Result<fmi2Status, FmiError> {
        let s = unsafe { (self.lib.terminate)(self.c) };
        self.check("fmi2Terminate", s)
    }

    /// fmi2Reset.
    pub fn reset(&mut self) -> Result<fmi2Status, FmiError> {
        let s = unsafe { (self.lib.reset)(self.c) };
        self.check("fmi2Reset", s)
    }

    /// fmi2GetReal.
    pub fn get_real(&mut self, vrs: &[u32]) -> Result<Vec<f64>, FmiError> {
        let mut out = vec![0.0; vrs.len()];
        let s = unsafe { (self.lib.get_real)(self.c, vrs.as_ptr(), vrs.len(), out.as_mut_ptr()) };
        self.check("fmi2GetReal", s).map(|_| out)
    }

    /// fmi2GetInteger.
    pub fn get_integer(&mut self, vrs: &[u32]) -> Result<Vec<i32>, FmiError> {
        let mut out = vec![0; vrs.len()];
        let s =
            unsafe { (self.lib.get_integer)(self.c, vrs.as_ptr(), vrs.len(), out.as_mut_ptr()) };
        self.check("fmi2GetInteger", s).map(|_| out)
    }

    /// fmi2GetBoolean.
    pub fn get_boolean(&mut self, vrs: &[u32]) -> Result<Vec<bool>, FmiError> {
        let mut out = vec![0; vrs.len()];
        let s =
            unsafe { (self.lib.get_boolean)(self.c, vrs.as_ptr(), vrs.len(), out.as_mut_ptr()) };
        self.check("fmi2GetBoolean", s)
            .map(|_| out.iter().map(|x| *x != 0).collect())
    }

    /// fmi2GetString (copied out immediately).
    pub fn get_string(&mut self, vrs: &[u32]) -> Result<Vec<String>, FmiError> {
        let mut out: Vec<fmi2String> = vec![std::ptr::null(); vrs.len()];
        let s = unsafe { (self.lib.get_string)(self.c, vrs.as_ptr(), vrs.len(), out.as_mut_ptr()) };
        self.check("fmi2GetString", s)
            .map(|_| out.iter().map(|p| unsafe { lossy(*p) }).collect())
    }

    /// fmi2SetReal.
    pub fn set_real(&mut self, vrs: &[u32], values: &[f64]) -> Result<fmi2Status, FmiError> {
        let n = vrs.len().min(values.len());
        let s = unsafe { (self.lib.set_real)(self.c, vrs.as_ptr(), n, values.as_ptr()) };
        self.check("fmi2SetReal", s)
    }

    /// fmi2SetInteger.
    pub fn set_integer(&mut self, vrs: &[u32], values: &[i32]) -> Result<fmi2Status, FmiError> {
        let n = vrs.len().min(values.len());
        let s = unsafe { (self.lib.set_integer)(self.c, vrs.as_ptr(), n, values.as_ptr()) };
        self.check("fmi2SetInteger", s)
    }

    /// fmi2SetBoolean.
    pub fn set_boolean(&mut self, vrs: &[u32], values: &[bool]) -> Result<fmi2Status, FmiError> {
        let v: Vec<i32> = values.iter().map(|b| *b as i32).collect();
        let n = vrs.len().min(v.len());
        let s = unsafe { (self.lib.set_boolean)(self.c, vrs.as_ptr(), n, v.as_ptr()) };
        self.check("fmi2SetBoolean", s)
    }

    /// fmi2SetString.
    pub fn set_string(&mut self, vrs: &[u32], values: &[&str]) -> Result<fmi2Status, FmiError> {
        let cs: Vec<CString> = values
            .iter()
            .map(|c| CString::new(*c).unwrap_or_default())
            .collect();
        let ptrs: Vec<fmi2String> = cs.iter().map(|c| c.as_ptr()).collect();
        let n = vrs.len().min(ptrs.len());
        let s = unsafe { (self.lib.set_string)(self.c, vrs.as_ptr(), n, ptrs.as_ptr()) };
        self.check("fmi2SetString", s)
    }

    /// fmi2DoStep; a Discard comes back as an error with status 2.
    pub fn do_step(&mut self, t: f64, h: f64) -> Result<fmi2Status, FmiError> {
        let s = unsafe { (self.lib.do_step)(self.c, t, h, 0) };
        self.check("fmi2DoStep", s)
    }

    /// fmi2GetRealStatus(fmi2LastSuccessfulTime), s.
    pub fn last_successful_time(&mut self) -> Result<f64, FmiError> {
        let mut t = f64::NAN;
        let s = unsafe { (self.lib.get_real_status)(self.c, 2, &mut t) };
        self.check("fmi2GetRealStatus", s).map(|_| t)
    }

    /// fmi2GetFMUstate, reusing `reuse` when given.
    pub fn get_fmu_state(&mut self, reuse: Option<StateHandle>) -> Result<StateHandle, FmiError> {
        let mut p = reuse.map(|h| h.0).unwrap_or(std::ptr::null_mut());
        let s = unsafe { (self.lib.get_fmu_state)(self.c, &mut p) };
        self.check("fmi2GetFMUstate", s).map(|_| StateHandle(p))
    }

    /// fmi2SetFMUstate.
    pub fn set_fmu_state(&mut self, state: StateHandle) -> Result<fmi2Status, FmiError> {
        let s = unsafe { (self.lib.set_fmu_state)(self.c, state.0) };
        self.check("fmi2SetFMUstate", s)
    }

    /// fmi2FreeFMUstate.
    pub fn free_fmu_state(&mut self, state: StateHandle) -> Result<fmi2Status, FmiError> {
        let mut p = state.0;
        let s = unsafe { (self.lib.free_fmu_state)(self.c, &mut p) };
        self.check("fmi2FreeFMUstate", s)
    }

    /// fmi2SerializedFMUstateSize + fmi2SerializeFMUstate.
    pub fn serialize_fmu_state(&mut self, state: StateHandle) -> Result<Vec<u8>, FmiError> {
        let mut n = 0usize;
        let s = unsafe { (self.lib.serialized_fmu_state_size)(self.c, state.0, &mut n) };
        self.check("fmi2SerializedFMUstateSize", s)?;
        let mut buf = vec![0u8; n];
        let s = unsafe {
            (self.lib.serialize_fmu_state)(self.c, state.0, buf.as_mut_ptr() as *mut c_char, n)
        };
        self.check("fmi2SerializeFMUstate", s).map(|_| buf)
    }

    /// fmi2DeSerializeFMUstate into a new state.
    pub fn deserialize_fmu_state(&mut self, bytes: &[u8]) -> Result<StateHandle, FmiError> {
        let mut p: fmi2FMUstate = std::ptr::null_mut();
        let s = unsafe {
            (self.lib.deserialize_fmu_state)(
                self.c,
                bytes.as_ptr() as *const c_char,
                bytes.len(),
                &mut p,
            )
        };
        self.check("fmi2DeSerializeFMUstate", s)
            .map(|_| StateHandle(p))
    }

    /// fmi2GetDirectionalDerivative: d(unknowns) for the seed over knowns.
    pub fn directional_derivative(
        &mut self,
        unknowns: &[u32],
        knowns: &[u32],
        seed: &[f64],
    ) -> Result<Vec<f64>, FmiError> {
        let mut out = vec![0.0; unknowns.len()];
        let n = knowns.len().min(seed.len());
        let s = unsafe {
            (self.lib.get_directional_derivative)(
                self.c,
                unknowns.as_ptr(),
                unknowns.len(),
                knowns.as_ptr(),
                n,
                seed.as_ptr(),
                out.as_mut_ptr(),
            )
        };
        self.check("fmi2GetDirectionalDerivative", s).map(|_| out)
    }
}

impl Drop for Slave {
    fn drop(&mut self) {
        // SAFETY: the component came from fmi2Instantiate of this library and is freed once.
        unsafe { (self.lib.free_instance)(self.c) };
    }
}
