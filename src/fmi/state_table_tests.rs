//! The FMI 2.0 state table, function × state, through the C ABI.
//!
//! Expected: FMI 2.0.x standard, §4.2.4 "State Machine of Calling Sequence from Master to Slave"
//! (the table of the co-simulation functions allowed per state; the same masks as the standard's
//! reference template fmuTemplate.h). States reachable here: instantiated, initialization mode,
//! stepComplete (after a step), terminated, error, fatal. stepInProgress and stepCanceled never
//! occur (fmi2DoStep is synchronous, never fmi2Pending); after fmi2Discard the instance stays in
//! step mode (docs/FMU.md: the host may go on from the last successful time), so stepFailed is
//! not a separate state. fmi2FreeInstance returns nothing to check; fmi2Instantiate belongs to
//! no instance.
//!
//! A refused call must return fmi2Error, log why, and leave the state as it was; an allowed call
//! with valid arguments must return fmi2OK. Functions of capabilities the FMU does not have
//! (canInterpolateInputs, output derivatives, asynchronous steps and their status kinds) return
//! fmi2Error in every state.

use std::ffi::{c_char, CString};
use std::sync::{Arc, Mutex};

use super::*;
use crate::fmi::instance::Mode;
use crate::fmi::variables::by_name;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum S {
    Instantiated,
    Init,
    StepComplete,
    Terminated,
    Error,
    Fatal,
}
const STATES: [S; 6] = [
    S::Instantiated,
    S::Init,
    S::StepComplete,
    S::Terminated,
    S::Error,
    S::Fatal,
];

use S::*;
/// The standard's masks (§4.2.4), co-simulation columns.
const ALL_BUT_FATAL: &[S] = &[Instantiated, Init, StepComplete, Terminated, Error];
const GET: &[S] = &[Init, StepComplete, Terminated, Error];
const SET_REAL: &[S] = &[Instantiated, Init, StepComplete];
const STATUS: &[S] = &[StepComplete, Terminated];
const NOWHERE: &[S] = &[];

fn vr(name: &str) -> u32 {
    by_name(name).unwrap().value_reference
}

type Log = Arc<Mutex<Vec<String>>>;

/// A fresh neo-Hookean instance driven into `state` through the C functions.
unsafe fn instance_in(state: S, log: &Log) -> fmi2Component {
    let l2 = log.clone();
    let args = InstantiateArgs {
        instance_name: "table",
        fmu_type: 1,
        guid: crate::fmi::variables::GUID,
        resource_location: None,
        logging_on: false,
    };
    let sink = Box::new(move |_: Status, _: &str, m: &str| l2.lock().unwrap().push(m.to_string()));
    let instance = Instance::instantiate_default(&args, sink).unwrap();
    let c = Box::into_raw(Box::new(Component {
        magic: COMPONENT_MAGIC,
        instance,
        strings: Vec::new(),
    })) as fmi2Component;
    let model = CString::new("neo-hookean").unwrap();
    let ptrs = [model.as_ptr()];
    assert_eq!(fmi2SetString(c, &vr("model"), 1, ptrs.as_ptr()), fmi2OK);
    if state == Instantiated {
        return c;
    }
    assert_eq!(fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), fmi2OK);
    assert_eq!(fmi2EnterInitializationMode(c), fmi2OK);
    if state == Init {
        return c;
    }
    assert_eq!(fmi2ExitInitializationMode(c), fmi2OK);
    assert_eq!(fmi2SetReal(c, &vr("F[1,1]"), 1, &1.1), fmi2OK);
    assert_eq!(fmi2DoStep(c, 0.0, 0.5, 0), fmi2OK);
    match state {
        StepComplete => {}
        Terminated => assert_eq!(fmi2Terminate(c), fmi2OK),
        Error => {
            assert_eq!(fmi2SetReal(c, &vr("F[1,1]"), 1, &-1.0), fmi2OK);
            assert_eq!(fmi2DoStep(c, 0.5, 0.5, 0), fmi2Error);
        }
        Fatal => {
            let prev = std::panic::take_hook();
            std::panic::set_hook(Box::new(|_| {}));
            assert_eq!(guarded(c, "fmi2DoStep", |_| panic!("test")), fmi2Fatal);
            std::panic::set_hook(prev);
        }
        Instantiated | Init => unreachable!(),
    }
    c
}

fn mode_of(state: S) -> Mode {
    match state {
        Instantiated => Mode::Instantiated,
        Init => Mode::InitializationMode,
        StepComplete => Mode::StepMode,
        Terminated => Mode::Terminated,
        Error => Mode::Error,
        Fatal => Mode::Fatal,
    }
}

type Call = unsafe fn(fmi2Component, &Donor) -> fmi2Status;

/// A state and its bytes from another instance, for fmi2SetFMUstate and fmi2DeSerializeFMUstate.
struct Donor {
    state: fmi2FMUstate,
    bytes: Vec<u8>,
}

type Row = (&'static str, &'static [S], Call);

fn row(name: &'static str, allowed: &'static [S], call: Call) -> Row {
    (name, allowed, call)
}

unsafe fn calls() -> Vec<Row> {
    vec![
        row("fmi2SetDebugLogging", ALL_BUT_FATAL, |c, _| {
            fmi2SetDebugLogging(c, 1, 0, std::ptr::null())
        }),
        row("fmi2SetupExperiment", &[Instantiated], |c, _| {
            fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
        }),
        row("fmi2EnterInitializationMode", &[Instantiated], |c, _| {
            fmi2EnterInitializationMode(c)
        }),
        row("fmi2ExitInitializationMode", &[Init], |c, _| {
            fmi2ExitInitializationMode(c)
        }),
        // Terminate: stepComplete and stepFailed.
        row("fmi2Terminate", &[StepComplete], |c, _| fmi2Terminate(c)),
        row("fmi2Reset", ALL_BUT_FATAL, |c, _| fmi2Reset(c)),
        row("fmi2GetReal", GET, |c, _| {
            let mut v = 0.0;
            fmi2GetReal(c, &vr("P[1,1]"), 1, &mut v)
        }),
        row("fmi2GetInteger", GET, |c, _| {
            let mut v = 0;
            fmi2GetInteger(c, &vr("internal_steps"), 1, &mut v)
        }),
        row("fmi2GetBoolean", GET, |c, _| {
            let mut v = 0;
            fmi2GetBoolean(c, &vr("strain_input"), 1, &mut v)
        }),
        row("fmi2GetString", GET, |c, _| {
            let mut v: fmi2String = std::ptr::null();
            fmi2GetString(c, &vr("model"), 1, &mut v)
        }),
        row("fmi2SetReal", SET_REAL, |c, _| {
            fmi2SetReal(c, &vr("F[1,1]"), 1, &1.1)
        }),
        // No Integer, Boolean or String input: the empty call checks the state alone.
        row("fmi2SetInteger", SET_REAL, |c, _| {
            fmi2SetInteger(c, std::ptr::null(), 0, std::ptr::null())
        }),
        row("fmi2SetBoolean", SET_REAL, |c, _| {
            fmi2SetBoolean(c, std::ptr::null(), 0, std::ptr::null())
        }),
        row("fmi2SetString", SET_REAL, |c, _| {
            fmi2SetString(c, std::ptr::null(), 0, std::ptr::null())
        }),
        row("fmi2GetFMUstate", ALL_BUT_FATAL, |c, _| {
            let mut s: fmi2FMUstate = std::ptr::null_mut();
            let st = fmi2GetFMUstate(c, &mut s);
            if !s.is_null() {
                let _ = fmi2FreeFMUstate(c, &mut s);
            }
            st
        }),
        row("fmi2SetFMUstate", ALL_BUT_FATAL, |c, d| {
            fmi2SetFMUstate(c, d.state)
        }),
        row("fmi2FreeFMUstate", ALL_BUT_FATAL, |c, d| {
            // A copy of the donor's state, so that the donor stays valid.
            let mut s = Box::into_raw(Box::new(StateBox {
                magic: STATE_MAGIC,
                state: state_box(d.state).unwrap().state.clone(),
            })) as fmi2FMUstate;
            let st = fmi2FreeFMUstate(c, &mut s);
            if !s.is_null() {
                drop(Box::from_raw(s as *mut StateBox));
            }
            st
        }),
        row("fmi2SerializedFMUstateSize", ALL_BUT_FATAL, |c, d| {
            let mut n = 0;
            fmi2SerializedFMUstateSize(c, d.state, &mut n)
        }),
        row("fmi2SerializeFMUstate", ALL_BUT_FATAL, |c, d| {
            let mut buf = vec![0 as c_char; d.bytes.len()];
            fmi2SerializeFMUstate(c, d.state, buf.as_mut_ptr(), buf.len())
        }),
        row("fmi2DeSerializeFMUstate", ALL_BUT_FATAL, |c, d| {
            let mut s: fmi2FMUstate = std::ptr::null_mut();
            let st = fmi2DeSerializeFMUstate(
                c,
                d.bytes.as_ptr() as *const c_char,
                d.bytes.len(),
                &mut s,
            );
            if !s.is_null() {
                drop(Box::from_raw(s as *mut StateBox));
            }
            st
        }),
        row("fmi2GetDirectionalDerivative", GET, |c, _| {
            let mut dv = 0.0;
            fmi2GetDirectionalDerivative(c, &vr("P[1,1]"), 1, &vr("F[1,1]"), 1, &1.0, &mut dv)
        }),
        // canInterpolateInputs = false: refused in every state.
        row("fmi2SetRealInputDerivatives", NOWHERE, |c, _| {
            fmi2SetRealInputDerivatives(c, &vr("F[1,1]"), 1, &1, &0.0)
        }),
        // maxOutputDerivativeOrder = 0: refused in every state.
        row("fmi2GetRealOutputDerivatives", NOWHERE, |c, _| {
            let mut v = 0.0;
            fmi2GetRealOutputDerivatives(c, &vr("P[1,1]"), 1, &1, &mut v)
        }),
        row("fmi2DoStep", &[StepComplete], |c, _| {
            let t = component(c).unwrap().instance.time();
            fmi2DoStep(c, t, 0.5, 0)
        }),
        // Only in stepInProgress, which never occurs.
        row("fmi2CancelStep", NOWHERE, |c, _| fmi2CancelStep(c)),
        // fmi2DoStepStatus and fmi2PendingStatus need fmi2Pending; no integer status exists.
        row("fmi2GetStatus", NOWHERE, |c, _| {
            let mut v = 0;
            fmi2GetStatus(c, 0, &mut v)
        }),
        row("fmi2GetRealStatus", STATUS, |c, _| {
            let mut v = 0.0;
            fmi2GetRealStatus(c, 2, &mut v)
        }),
        row("fmi2GetIntegerStatus", NOWHERE, |c, _| {
            let mut v = 0;
            fmi2GetIntegerStatus(c, 2, &mut v)
        }),
        row("fmi2GetBooleanStatus", STATUS, |c, _| {
            let mut v = 0;
            fmi2GetBooleanStatus(c, 3, &mut v)
        }),
        row("fmi2GetStringStatus", NOWHERE, |c, _| {
            let mut v: fmi2String = std::ptr::null();
            fmi2GetStringStatus(c, 1, &mut v)
        }),
    ]
}

/// What a refused call must leave as it was: mode, time, outputs and inputs.
unsafe fn fingerprint(c: fmi2Component) -> (Mode, u64, Vec<u64>) {
    let i = &mut component(c).unwrap().instance;
    let mode = i.mode();
    let mut vals = [0.0; 2];
    let readable = matches!(
        mode,
        Mode::InitializationMode | Mode::StepMode | Mode::Terminated | Mode::Error
    );
    if readable {
        let quiet = i.get_real(&[vr("P[1,1]"), vr("F[1,1]")], &mut vals);
        assert_eq!(quiet, Status::Ok);
    }
    (mode, i.time().to_bits(), vals.map(f64::to_bits).to_vec())
}

#[test]
fn every_function_in_every_state_follows_the_fmi2_state_table() {
    assert!(!fmi2GetTypesPlatform().is_null() && !fmi2GetVersion().is_null());
    let log: Log = Default::default();
    unsafe {
        let donor_c = instance_in(StepComplete, &log);
        let mut state: fmi2FMUstate = std::ptr::null_mut();
        assert_eq!(fmi2GetFMUstate(donor_c, &mut state), fmi2OK);
        let mut n = 0;
        assert_eq!(fmi2SerializedFMUstateSize(donor_c, state, &mut n), fmi2OK);
        let mut bytes = vec![0u8; n];
        assert_eq!(
            fmi2SerializeFMUstate(donor_c, state, bytes.as_mut_ptr() as *mut c_char, n),
            fmi2OK
        );
        let donor = Donor { state, bytes };
        let mut deviations = Vec::new();
        let table = calls();
        // The 34 less fmi2GetTypesPlatform and fmi2GetVersion (no instance; checked above),
        // fmi2Instantiate and fmi2FreeInstance.
        assert_eq!(table.len(), 30);
        for (name, allowed, call) in &table {
            for state in STATES {
                let c = instance_in(state, &log);
                assert_eq!(component(c).unwrap().instance.mode(), mode_of(state));
                let before = fingerprint(c);
                log.lock().unwrap().clear();
                let status = call(c, &donor);
                let expected = if allowed.contains(&state) {
                    fmi2OK
                } else {
                    fmi2Error
                };
                if status != expected {
                    deviations.push(format!(
                        "{name} in {state:?}: {status}, expected {expected} ({:?})",
                        log.lock().unwrap()
                    ));
                } else if expected == fmi2Error {
                    if fingerprint(c) != before {
                        deviations.push(format!(
                            "{name} in {state:?}: refused but changed the state"
                        ));
                    }
                    if log.lock().unwrap().is_empty() {
                        deviations.push(format!("{name} in {state:?}: refused without a message"));
                    }
                }
                fmi2FreeInstance(c);
            }
        }
        let mut state = donor.state;
        assert_eq!(fmi2FreeFMUstate(donor_c, &mut state), fmi2OK);
        fmi2FreeInstance(donor_c);
        assert!(deviations.is_empty(), "{}", deviations.join("\n"));
    }
}
