//! Decoding saved states: the fuzzer's bytes are the payload of a correctly framed state (magic,
//! version, fingerprint, length and checksum made valid here), so that the field-by-field
//! validation behind the checksum is what is exercised. First byte even: an FMU state
//! (fmi2DeSerializeFMUstate), set into a neo-Hookean instance; odd: an RVE state of a small RVE
//! (checkpoints and the RVE model's part of FMU states). Never a panic; an accepted state gives
//! finite outputs.
#![no_main]
use std::sync::OnceLock;

use homeostat::beam::BeamSection;
use homeostat::effects::Effects;
use homeostat::fmi::instance::{Instance, InstantiateArgs, Status};
use homeostat::fmi::state::FmuState;
use homeostat::model::{self, Discretisation};
use homeostat::rve::Rve;
use homeostat::state::fnv1a;
use libfuzzer_sys::fuzz_target;

fn rve() -> &'static (Rve, Vec<u8>) {
    static RVE: OnceLock<(Rve, Vec<u8>)> = OnceLock::new();
    RVE.get_or_init(|| {
        let g = model::random_geometry(12, nalgebra::Vector3::new(10.0, 10.0, 10.0), 3, 1);
        let rve = Rve::new(
            &g,
            BeamSection::collagen(),
            Discretisation::default(),
            Effects::new(),
            0,
        )
        .expect("a small RVE");
        let bytes = rve.encode_state(&rve.reference_state()).expect("encodes");
        (rve, bytes)
    })
}

fn instance() -> Instance {
    let args = InstantiateArgs {
        instance_name: "fuzz",
        fmu_type: 1,
        guid: homeostat::fmi::GUID,
        resource_location: None,
        logging_on: false,
    };
    let mut i = Instance::instantiate_default(&args, Box::new(|_, _, _| {})).expect("instance");
    i.set_string(&[vr("model")], &["neo-hookean".into()]);
    i.setup_experiment(None, 0.0, None);
    i.enter_initialization_mode();
    assert_eq!(i.exit_initialization_mode(), Status::Ok);
    i
}

fn vr(name: &str) -> u32 {
    homeostat::fmi::variables::by_name(name)
        .expect("variable")
        .value_reference
}

/// `head` (the frame's first bytes up to the length), the length, `payload`, its checksum.
fn framed(head: &[u8], payload: &[u8]) -> Vec<u8> {
    let mut out = head.to_vec();
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&fnv1a(payload).to_le_bytes());
    out
}

fuzz_target!(|data: &[u8]| {
    let Some((&kind, payload)) = data.split_first() else {
        return;
    };
    if kind % 2 == 0 {
        let mut i = instance();
        let reference = i
            .get_fmu_state()
            .expect("state")
            .serialize()
            .expect("bytes");
        let bytes = framed(&reference[..12], payload);
        if let Ok(state) = FmuState::deserialize(&bytes) {
            if i.set_fmu_state(&state) == Status::Ok {
                let mut p = [0.0; 9];
                let names: Vec<u32> = (1..=3)
                    .flat_map(|a| (1..=3).map(move |b| vr(&format!("P[{a},{b}]"))))
                    .collect();
                if i.get_real(&names, &mut p) == Status::Ok {
                    assert!(
                        p.iter().all(|x| x.is_finite()),
                        "accepted state with P = {p:?}"
                    );
                }
                assert!(i.time().is_finite());
            }
        }
    } else {
        let (rve, reference) = rve();
        let bytes = framed(&reference[..20], payload);
        if let Ok(state) = rve.decode_state(&bytes) {
            assert!(state.time.is_finite() && state.f.determinant() > 0.0);
            assert!(state
                .nodes
                .positions
                .iter()
                .all(|x| x.iter().all(|v| v.is_finite())));
        }
    }
});
