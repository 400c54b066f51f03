//! An FMI call sequence driver against a reference model of the FMI 2.0 co-simulation state
//! table (§4.2.4 of the standard; docs/FMU.md): each input byte picks a call on a neo-Hookean
//! instance, the reference model predicts the status and the next state, and the instance must
//! agree. A refused call (fmi2Error) must leave mode, time and outputs unchanged; a failed
//! computation (an invalid F in fmi2DoStep) must enter the error state with the outputs of the
//! last accepted step; outputs are always finite.
#![no_main]
use homeostat::fmi::instance::{Instance, InstantiateArgs, Mode, Status, StatusKind};
use homeostat::fmi::state::FmuState;
use libfuzzer_sys::fuzz_target;

fn vr(name: &str) -> u32 {
    homeostat::fmi::variables::by_name(name)
        .expect("variable")
        .value_reference
}

/// What the reference model knows of an instance.
#[derive(Clone, Debug)]
struct Model {
    mode: Mode,
    time: f64,
    f11: f64,
}

const F11: [f64; 7] = [1.1, 0.9, 1.0, -1.0, f64::NAN, 0.5, 2.0];

fn readable(m: Mode) -> bool {
    matches!(
        m,
        Mode::InitializationMode | Mode::StepMode | Mode::Terminated | Mode::Error
    )
}

fn settable(m: Mode) -> bool {
    matches!(
        m,
        Mode::Instantiated | Mode::InitializationMode | Mode::StepMode
    )
}

fn p11(i: &mut Instance) -> Option<u64> {
    let mut p = [0.0];
    (i.get_real(&[vr("P[1,1]")], &mut p) == Status::Ok).then(|| {
        assert!(p[0].is_finite(), "P[1,1] = {}", p[0]);
        p[0].to_bits()
    })
}

fuzz_target!(|data: &[u8]| {
    let args = InstantiateArgs {
        instance_name: "fuzz",
        fmu_type: 1,
        guid: homeostat::fmi::GUID,
        resource_location: None,
        logging_on: false,
    };
    let mut i = Instance::instantiate_default(&args, Box::new(|_, _, _| {})).expect("instance");
    assert_eq!(
        i.set_string(&[vr("model")], &["neo-hookean".into()]),
        Status::Ok
    );
    let mut m = Model {
        mode: Mode::Instantiated,
        time: 0.0,
        f11: 1.0,
    };
    let mut saved: Vec<(FmuState, Model)> = Vec::new();
    for (k, &byte) in data.iter().take(256).enumerate() {
        let arg = data.get(k + 1).copied().unwrap_or(0) as usize;
        let before = (i.mode(), i.time().to_bits());
        let p_before = if readable(i.mode()) {
            p11(&mut i)
        } else {
            None
        };
        let mode = m.mode;
        let ok_if = |allowed: bool| if allowed { Status::Ok } else { Status::Error };
        let (status, expected, next) = match byte % 16 {
            0 => (
                i.setup_experiment(None, 0.0, None),
                ok_if(mode == Mode::Instantiated),
                Model {
                    time: 0.0,
                    ..m.clone()
                },
            ),
            1 => (
                i.enter_initialization_mode(),
                ok_if(mode == Mode::Instantiated),
                Model {
                    mode: Mode::InitializationMode,
                    ..m.clone()
                },
            ),
            2 => (
                i.exit_initialization_mode(),
                ok_if(mode == Mode::InitializationMode),
                Model {
                    mode: Mode::StepMode,
                    time: 0.0,
                    ..m.clone()
                },
            ),
            3 => (
                i.terminate(),
                ok_if(mode == Mode::StepMode),
                Model {
                    mode: Mode::Terminated,
                    ..m.clone()
                },
            ),
            4 => (
                {
                    // fmi2Reset restores every start value, the model choice included: choose the
                    // neo-Hookean model again, or the next initialisation builds a fiber network
                    // (seconds per input, not microseconds).
                    let s = i.reset();
                    if s == Status::Ok {
                        assert_eq!(
                            i.set_string(&[vr("model")], &["neo-hookean".into()]),
                            Status::Ok
                        );
                    }
                    s
                },
                Status::Ok,
                Model {
                    mode: Mode::Instantiated,
                    time: 0.0,
                    f11: 1.0,
                },
            ),
            5 => {
                let v = F11[arg % F11.len()];
                (
                    i.set_real(&[vr("F[1,1]")], &[v]),
                    ok_if(settable(mode)),
                    Model {
                        f11: v,
                        ..m.clone()
                    },
                )
            }
            6 => (
                i.set_real(&[vr("neo_hookean.mu")], &[2000.0]),
                ok_if(matches!(
                    mode,
                    Mode::Instantiated | Mode::InitializationMode
                )),
                m.clone(),
            ),
            7 => {
                let mut p = [0.0];
                let s = i.get_real(&[vr("P[1,1]")], &mut p);
                if s == Status::Ok {
                    assert!(p[0].is_finite());
                }
                (s, ok_if(readable(mode)), m.clone())
            }
            8 => {
                let valid = m.f11.is_finite() && m.f11 > 0.0;
                let s = i.do_step(m.time, 0.5);
                if mode != Mode::StepMode {
                    (s, Status::Error, m.clone())
                } else if valid {
                    (
                        s,
                        Status::Ok,
                        Model {
                            time: m.time + 0.5,
                            ..m.clone()
                        },
                    )
                } else {
                    // A failed computation: error state, outputs of the last accepted step.
                    assert_eq!(s, Status::Error);
                    assert_eq!(i.mode(), Mode::Error);
                    assert_eq!(p11(&mut i), p_before, "outputs changed by a failed step");
                    (
                        s,
                        Status::Error,
                        Model {
                            mode: Mode::Error,
                            ..m.clone()
                        },
                    )
                }
            }
            9 => (i.do_step(m.time + 1.0, 0.5), Status::Error, m.clone()),
            10 => (i.do_step(m.time, -1.0), Status::Error, m.clone()),
            11 => match i.get_fmu_state() {
                Ok(s) => {
                    saved.push((s, m.clone()));
                    (Status::Ok, Status::Ok, m.clone())
                }
                Err(s) => (s, Status::Ok, m.clone()),
            },
            12 | 13 => {
                let Some((state, model)) =
                    (!saved.is_empty()).then(|| saved[arg % saved.len()].clone())
                else {
                    continue;
                };
                let s = if byte % 16 == 12 {
                    i.set_fmu_state(&state)
                } else {
                    let bytes = state.serialize().expect("serialises");
                    let back = FmuState::deserialize(&bytes).expect("deserialises");
                    // Bytes, not `==`: an input set to NaN must survive the trip too.
                    assert_eq!(back.serialize().expect("serialises"), bytes, "round trip");
                    i.set_fmu_state(&back)
                };
                (s, Status::Ok, model)
            }
            14 => {
                let mut dv = [0.0];
                let s = i.directional_derivative(&[vr("P[1,1]")], &[vr("F[1,1]")], &[1.0], &mut dv);
                if s == Status::Ok {
                    assert!(dv[0].is_finite());
                }
                (s, ok_if(readable(mode)), m.clone())
            }
            _ => {
                let a = i.get_real_status(Some(StatusKind::LastSuccessfulTime));
                let b = i.get_boolean_status(Some(StatusKind::Terminated));
                let allowed = matches!(mode, Mode::StepMode | Mode::Terminated);
                assert_eq!(a.is_ok(), allowed);
                assert_eq!(
                    b,
                    if allowed {
                        Ok(false)
                    } else {
                        Err(Status::Error)
                    }
                );
                (
                    if allowed { Status::Ok } else { Status::Error },
                    ok_if(allowed),
                    m.clone(),
                )
            }
        };
        assert_eq!(
            status,
            expected,
            "call {} in {mode:?} (model {m:?})",
            byte % 16
        );
        if status == Status::Ok {
            m = next;
        } else if !(byte % 16 == 8 && mode == Mode::StepMode) {
            // Refused: nothing changed.
            assert_eq!(
                (i.mode(), i.time().to_bits()),
                before,
                "refused call {} changed the state",
                byte % 16
            );
            if readable(i.mode()) {
                assert_eq!(p11(&mut i), p_before);
            }
        } else {
            m = next;
        }
        assert_eq!(i.mode(), m.mode, "mode after call {}", byte % 16);
        assert_eq!(
            i.time().to_bits(),
            m.time.to_bits(),
            "time after call {}",
            byte % 16
        );
    }
});
