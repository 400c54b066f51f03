//! The RVE as the FMU's material point: rollback reproduces outputs bit for bit, the reported
//! tangent is the derivative of the step map (rollback finite differences) also over several
//! internal steps and through step cuts, and a network file
//! parameter builds the model through the FMU's factory.

use nalgebra::{Matrix3, Vector3};

use homeostat::effects::drag::WATER_VISCOSITY;
use homeostat::material_point::rve::build as rve_material_point;
use homeostat::material_point::{MaterialPoint, ModelError, ParamValue, RveMaterialPoint};
use homeostat::model;
use homeostat::network::{Fiber, Network};
use homeostat::scene::Scene;
use homeostat::simulation::Simulation;

/// The material point's state as bytes (what fmi2SerializeFMUstate writes).
fn save(m: &RveMaterialPoint) -> Vec<u8> {
    m.snapshot().encode().unwrap()
}

/// Restores bytes written by [`save`] (what fmi2DeSerializeFMUstate + fmi2SetFMUstate do).
fn restore(m: &mut RveMaterialPoint, bytes: &[u8]) -> Result<(), ModelError> {
    let s = m.decode(bytes)?;
    m.restore(s.as_ref())
}

fn point() -> RveMaterialPoint {
    point_with(WATER_VISCOSITY, 0.05, 25)
}

/// A small RVE in a fluid of `viscosity` (Pa·s), internal steps of `time_step` (s), Newton
/// limited to `max_iterations` per step.
fn point_with(viscosity: f64, time_step: f64, max_iterations: usize) -> RveMaterialPoint {
    let g = model::random_geometry(20, Vector3::new(10.0, 10.0, 10.0), 3, 5);
    let scene = format!(
        "[effects.drag]\nviscosity = {viscosity}\n[solver]\ntime_step = {time_step}\nmax_iterations = {max_iterations}\nlinear_solver = \"lu\"\n"
    );
    let scene = Scene::from_toml_str(&scene, "test.toml").unwrap();
    RveMaterialPoint::new(Simulation::new(scene, &g).unwrap()).unwrap()
}

/// max |A − FD| / max |A| of the reported tangent of the step (f2, t, h) from `saved` against
/// central rollback finite differences of that step (the same numbers of internal steps and cuts
/// in every perturbed step); also the step's (internal steps, cuts).
fn tangent_error(
    m: &mut RveMaterialPoint,
    saved: &[u8],
    f2: &Matrix3<f64>,
    t: f64,
    h: f64,
) -> (f64, (u32, u32)) {
    restore(m, saved).unwrap();
    let info = m.do_step(f2, t, h).unwrap();
    let a = m.tangent().unwrap();
    let eps = 1e-6;
    let mut worst: f64 = 0.0;
    for col in 0..9 {
        let mut p = [Matrix3::zeros(); 2];
        for (k, sign) in [1.0, -1.0].iter().enumerate() {
            restore(m, saved).unwrap();
            let mut fp = *f2;
            fp[(col / 3, col % 3)] += sign * eps;
            let i = m.do_step(&fp, t, h).unwrap();
            assert_eq!(
                (i.internal_steps, i.step_cuts),
                (info.internal_steps, info.step_cuts)
            );
            p[k] = m.stress_pk1();
        }
        let fd = (p[0] - p[1]) / (2.0 * eps);
        for row in 0..9 {
            worst = worst.max((fd[(row / 3, row % 3)] - a[(row, col)]).abs() / a.amax());
        }
    }
    (worst, (info.internal_steps, info.step_cuts))
}

fn f1() -> Matrix3<f64> {
    Matrix3::new(1.02, 0.01, 0.0, 0.0, 0.99, 0.005, 0.01, 0.0, 1.01)
}

#[test]
fn restore_then_step_reproduces_outputs_bit_for_bit() {
    let mut m = point();
    m.do_step(&f1(), 0.0, 0.1).unwrap();
    let saved = save(&m);
    let mut f2 = f1();
    f2[(2, 2)] = 1.03;
    m.do_step(&f2, 0.1, 0.1).unwrap();
    let (p, s, w, a) = (
        m.stress_pk1(),
        m.stress_cauchy(),
        m.energy_density(),
        m.tangent().unwrap(),
    );
    m.do_step(&Matrix3::identity(), 0.2, 0.1).unwrap();
    restore(&mut m, &saved).unwrap();
    m.do_step(&f2, 0.1, 0.1).unwrap();
    assert_eq!(m.stress_pk1(), p);
    assert_eq!(m.stress_cauchy(), s);
    assert_eq!(m.energy_density(), w);
    assert_eq!(m.tangent().unwrap(), a);
    assert!(restore(&mut m, b"garbage").is_err());
    let mut truncated = saved.clone();
    truncated.pop();
    assert!(restore(&mut m, &truncated).is_err());
}

/// The tangent is computed when first asked for: a step of a point that was never asked keeps
/// its start and replays itself on request. The replayed tangent — also from a snapshot's
/// bytes, in another instance — is bitwise the one a point asked before its steps (which chains
/// as it goes) reports, and asking changes neither the state nor P.
#[test]
fn a_tangent_asked_for_late_is_bitwise_the_eager_one() {
    let mut f2 = f1();
    f2[(2, 2)] = 1.03;
    let steps = [(f1(), 0.0, 0.1), (f2, 0.1, 0.15)];
    let mut eager = point();
    eager.tangent().unwrap();
    let mut lazy = point();
    for (f, t, h) in &steps {
        eager.do_step(f, *t, *h).unwrap();
        lazy.do_step(f, *t, *h).unwrap();
    }
    let a = eager.tangent().unwrap();
    let bytes = save(&lazy);
    let p = lazy.stress_pk1();
    assert_eq!(lazy.tangent().unwrap(), a);
    assert_eq!(lazy.stress_pk1(), p);
    assert!(
        save(&lazy).len() < bytes.len(),
        "a known tangent replaces the replay's start state"
    );
    let mut other = point();
    restore(&mut other, &bytes).unwrap();
    assert_eq!(other.tangent().unwrap(), a);
    assert_eq!(other.stress_pk1(), p);
    // A forged replay input (F₁₁ of the replayed step: after the magic, the state, P, W and the
    // tangent's tag) is refused like any other state field.
    let state_len = u64::from_le_bytes(bytes[8..16].try_into().unwrap()) as usize;
    let f_at = 16 + state_len + 80 + 8;
    let mut forged = bytes.clone();
    forged[f_at..f_at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(restore(&mut other, &forged).is_err());
    assert_eq!(other.tangent().unwrap(), a);
}

#[test]
fn tangent_matches_rollback_finite_differences() {
    let mut m = point();
    m.do_step(&f1(), 0.0, 0.1).unwrap();
    let saved = save(&m);
    let f2 = Matrix3::new(1.03, 0.01, 0.0, 0.0, 0.99, 0.005, 0.01, 0.0, 1.02);
    let (worst, steps) = tangent_error(&mut m, &saved, &f2, 0.1, 0.05);
    assert_eq!(steps, (1, 0));
    assert!(
        worst < 1e-4,
        "algorithmic tangent vs rollback finite differences: {worst:.3e}"
    );
}

#[test]
fn tangent_of_a_communication_step_of_several_internal_steps_is_its_derivative() {
    // A viscous fluid makes each internal step remember its start: the last internal step's
    // tangent alone is off by ~80 % of max |A| here; chained through the four it is exact.
    let mut m = point_with(100.0 * WATER_VISCOSITY, 0.05, 25);
    m.do_step(&f1(), 0.0, 0.2).unwrap();
    let saved = save(&m);
    let f2 = Matrix3::new(1.03, 0.01, 0.0, 0.0, 0.99, 0.005, 0.01, 0.0, 1.02);
    let (worst, steps) = tangent_error(&mut m, &saved, &f2, 0.2, 0.2);
    assert_eq!(steps, (4, 0));
    assert!(
        worst < 1e-5,
        "chained tangent vs rollback finite differences: {worst:.3e}"
    );
}

#[test]
fn tangent_stays_the_derivative_through_step_cuts() {
    // Five Newton iterations per step and a 13 % jump in F force cuts: the cut steps run along
    // the path of F between the held values, whose Jacobian enters the chain.
    let mut m = point_with(100.0 * WATER_VISCOSITY, 0.05, 5);
    m.do_step(&f1(), 0.0, 0.1).unwrap();
    let saved = save(&m);
    let f2 = Matrix3::new(1.15, 0.01, 0.0, 0.0, 0.99, 0.005, 0.01, 0.0, 1.02);
    let (worst, (internal, cuts)) = tangent_error(&mut m, &saved, &f2, 0.1, 0.1);
    assert_eq!(internal, 2);
    assert!(cuts > 0, "the step was meant to be cut");
    assert!(
        worst < 1e-5,
        "chained tangent through {cuts} cuts vs rollback finite differences: {worst:.3e}"
    );
}

#[test]
fn the_fmu_factory_builds_the_rve_from_a_network_file() {
    let g = model::random_geometry(20, Vector3::new(10.0, 10.0, 10.0), 3, 9);
    let net = Network {
        box_size: [10.0; 3],
        nodes: g.nodes.iter().map(|x| [x.x, x.y, x.z]).collect(),
        fibers: g
            .fibers
            .iter()
            .map(|&(a, b, shift)| Fiber { a, b, shift })
            .collect(),
        generator: None,
    };
    let dir = std::env::temp_dir().join(format!("homeostat-mp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("net.json");
    net.write_json(&path).unwrap();
    let mut p = homeostat::fmi::variables::ParameterValues::start()
        .to_model_parameters(None)
        .unwrap();
    p.set(
        "network_file",
        ParamValue::String(path.to_str().unwrap().into()),
    );
    let mut m = rve_material_point(&p).unwrap();
    assert_eq!(m.stress_pk1(), Matrix3::zeros());
    m.do_step(&f1(), 0.0, 1.0).unwrap();
    let s = m.stress_pk1();
    assert!(s.iter().all(|v| v.is_finite()) && s[(0, 0)] > 0.0, "{s}");
    p.set("scene", ParamValue::String("no-such-scene".into()));
    let err = rve_material_point(&p).err().unwrap().to_string();
    assert!(err.contains("scene"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_tangent_before_the_first_step_is_the_derivative_of_a_first_step_of_one_internal_step() {
    // No step yet: the reported tangent is that of a step of internal_time_step from the
    // reference state, so central rollback differences of that step at F = I must match it.
    let mut m = point_with(100.0 * WATER_VISCOSITY, 0.05, 25);
    let a = m.tangent().unwrap();
    let saved = save(&m);
    let eps = 1e-6;
    let mut worst: f64 = 0.0;
    for col in 0..9 {
        let mut p = [Matrix3::zeros(); 2];
        for (k, sign) in [1.0, -1.0].iter().enumerate() {
            restore(&mut m, &saved).unwrap();
            let mut f = Matrix3::identity();
            f[(col / 3, col % 3)] += sign * eps;
            m.do_step(&f, 0.0, 0.05).unwrap();
            p[k] = m.stress_pk1();
        }
        let fd = (p[0] - p[1]) / (2.0 * eps);
        for row in 0..9 {
            worst = worst.max((fd[(row / 3, row % 3)] - a[(row, col)]).abs() / a.amax());
        }
    }
    assert!(
        worst < 1e-5,
        "initial tangent vs the first step's rollback finite differences: {worst:.3e}"
    );
}

/// A communication step that would need more internal steps than one call takes (a step of
/// 1e300 s, or an internal step of 1e-300 s) is refused at once, naming the numbers, with the
/// state, P and the tangent as they were (it used to run for ever).
#[test]
fn a_step_needing_unbounded_internal_steps_is_refused_with_the_state_intact() {
    // In water with 0.05 s internal steps; quasi-static (no drag) with 1e-300 s ones.
    let quasi_static = || {
        let g = model::random_geometry(20, Vector3::new(10.0, 10.0, 10.0), 3, 5);
        let scene = "[solver]\ntime_step = 1e-300\nlinear_solver = \"lu\"\n";
        let scene = Scene::from_toml_str(scene, "test.toml").unwrap();
        RveMaterialPoint::new(Simulation::new(scene, &g).unwrap()).unwrap()
    };
    for (in_water, h) in [(true, 1e300), (false, 1.0)] {
        let mut m = if in_water {
            point_with(WATER_VISCOSITY, 0.05, 25)
        } else {
            quasi_static()
        };
        // Asked for first: the snapshot then holds the tangent itself, not how to compute it.
        let (p, a) = (m.stress_pk1(), m.tangent().unwrap());
        let before = save(&m);
        let t = std::time::Instant::now();
        let err = m.do_step(&f1(), 0.0, h).unwrap_err().to_string();
        assert!(t.elapsed().as_secs_f64() < 5.0, "took {:?}", t.elapsed());
        assert!(
            err.contains("internal steps") && err.contains("internal_time_step"),
            "{err}"
        );
        assert_eq!(save(&m), before);
        assert_eq!(m.stress_pk1(), p);
        assert_eq!(m.tangent().unwrap(), a);
    }
}
