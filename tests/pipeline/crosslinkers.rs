//! The crosslinkers effect against independent references: finite differences of the energy
//! (residual and tangent over positions and rotations, P at fixed unknowns) with rigid and
//! pinned linkers across a periodic face; formation leaves energy and P unchanged (stress free);
//! covalent bonds never break; checkpoints, rollbacks and thread counts change no bit.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use homeostat::effects::crosslinkers::CrosslinkersState;
use homeostat::material_point::{MaterialPoint, RveMaterialPoint};
use homeostat::model::{self, RveGeometry};
use homeostat::newton::NonlinearProblem;
use homeostat::scene::Scene;
use homeostat::simulation::{Checkpoint, Simulation};
use homeostat::state::RveState;

use super::rollback::rollback_difference_error;

fn scene(text: &str) -> Scene {
    Scene::from_toml_str(text, "crosslinkers.toml").unwrap()
}

fn slot(sim: &Simulation) -> usize {
    sim.solver
        .rve
        .effect_names()
        .iter()
        .position(|n| *n == "crosslinkers")
        .unwrap()
}

fn linkers(sim: &Simulation) -> CrosslinkersState {
    own(&sim.solver.state, slot(sim))
}

fn own(state: &RveState, slot: usize) -> CrosslinkersState {
    state.effects[slot]
        .as_any()
        .downcast_ref::<CrosslinkersState>()
        .unwrap()
        .clone()
}

fn output(sim: &Simulation, name: &str) -> f64 {
    sim.effect_outputs()
        .into_iter()
        .find(|(n, _)| n == name)
        .unwrap()
        .1
}

fn bits(s: &RveState) -> Vec<u64> {
    let mut out: Vec<u64> = s
        .nodes
        .positions
        .iter()
        .flat_map(|x| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        .collect();
    out.extend(
        s.nodes
            .triads
            .iter()
            .flat_map(|q| q.coords.iter().map(|v| v.to_bits()).collect::<Vec<_>>()),
    );
    out.extend(s.f.iter().map(|v| v.to_bits()));
    out.push(s.time.to_bits());
    out
}

fn network() -> RveGeometry {
    model::random_geometry(160, Vector3::new(24.0, 24.0, 24.0), 4, 7)
}

/// Dense binding (wide length window, fast rates) so that a few steps form and break linkers.
fn text(extra: &str, shear: f64) -> String {
    format!(
        r#"
[effects.drag]
viscosity = 6.9e-4
[effects.crosslinkers]
spot_spacing = 0.4
min_length = 0.2
max_length = 1.5
binding_rate = 0.2
{extra}
[protocol]
kind = "simple_shear"
component = [1, 3]
amount = {shear}
duration = 6.0
[solver]
time_step = 1.0
"#
    )
}

/// Residual and tangent of the RVE with linkers against central differences of its energy and
/// residual, over positions and spatial spins of the linkers' host nodes; P against dW/dF.
fn check_derivatives(extra: &str) {
    let g = network();
    let mut sim = Simulation::new(scene(&text(extra, 0.04)), &g).unwrap();
    sim.advance(2.0).unwrap();
    let formed = linkers(&sim);
    assert!(
        formed.linkers.len() >= 4,
        "{} linkers",
        formed.linkers.len()
    );
    // Deform further so that the linkers carry load, without a new event.
    let mut state = sim.solver.state.clone();
    state.f[(0, 2)] += 0.03;
    state.f[(1, 1)] += 0.01;
    let mut fresh = Simulation::new(scene(&text(extra, 0.04)), &g).unwrap();
    fresh.install(state.clone());
    let rve = &mut fresh.solver.rve;
    rve.sync_pattern(&state).unwrap();
    let across = formed
        .linkers
        .iter()
        .position(|l| {
            l.shift != [0, 0, 0]
                || rve.model.elements[l.elements[0] as usize].has_image()
                || rve.model.elements[l.elements[1] as usize].has_image()
        })
        .expect("a linker across a periodic face");
    let n = rve.num_nodes() * 6;
    let (mut r, mut k) = (vec![0.0; n], vec![0.0; rve.block_pattern().nnz()]);
    rve.evaluate(&state, 1.0, &mut r, Some(&mut k)).unwrap();
    let mut nodes = Vec::new();
    for l in [
        &formed.linkers[across],
        &formed.linkers[0],
        &formed.linkers[1],
    ] {
        for e in l.elements {
            nodes.extend_from_slice(&rve.model.elements[e as usize].nodes);
        }
    }
    nodes.sort();
    nodes.dedup();
    let perturb = |s: &RveState, node: usize, dof: usize, h: f64| {
        let mut s = s.clone();
        if dof < 3 {
            s.nodes.positions[node][dof] += h;
        } else {
            let mut axis = Vector3::zeros();
            axis[dof - 3] = h;
            s.nodes.triads[node] = UnitQuaternion::from_scaled_axis(axis) * s.nodes.triads[node];
        }
        s
    };
    let h = 1e-6;
    let (mut wr, mut sr, mut wk, mut sk): (f64, f64, f64, f64) = (0.0, 0.0, 0.0, 0.0);
    for &node in &nodes {
        for dof in 0..6 {
            let (sp, sm) = (
                perturb(&state, node, dof, h),
                perturb(&state, node, dof, -h),
            );
            let fd = (rve.energy(&sp).unwrap() - rve.energy(&sm).unwrap()) / (2.0 * h);
            wr = wr.max((fd - r[6 * node + dof]).abs());
            sr = sr.max(r[6 * node + dof].abs());
            let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
            rve.evaluate(&sp, 1.0, &mut rp, None).unwrap();
            rve.evaluate(&sm, 1.0, &mut rm, None).unwrap();
            for &row in &nodes {
                for rd in 0..6 {
                    let i = 6 * row + rd;
                    let kk = rve
                        .block_pattern()
                        .find(i, 6 * node + dof)
                        .map_or(0.0, |x| k[x]);
                    wk = wk.max(((rp[i] - rm[i]) / (2.0 * h) - kk).abs());
                    sk = sk.max(kk.abs());
                }
            }
        }
    }
    assert!(
        sr > 0.0 && wr <= 1e-5 * sr,
        "{extra}: residual vs dW: {wr:.3e} of {sr:.3e}"
    );
    assert!(
        wk <= 1e-5 * sk,
        "{extra}: tangent vs dr: {wk:.3e} of {sk:.3e}"
    );
    let p = rve.stress(&state).unwrap();
    let v = rve.volume();
    let mut worst: f64 = 0.0;
    for col in 0..9 {
        let at = |sign: f64| {
            let mut s = state.clone();
            s.f[(col / 3, col % 3)] += sign * 1e-7;
            rve.energy(&s).unwrap()
        };
        let fd = (at(1.0) - at(-1.0)) / (2e-7 * v);
        worst = worst.max((fd - p[(col / 3, col % 3)]).abs());
    }
    assert!(
        p.amax() > 0.0 && worst <= 1e-5 * p.amax(),
        "{extra}: P vs (1/V0) dW/dF: {worst:.3e} of {:.3e}",
        p.amax()
    );
}

#[test]
fn rigid_linker_forces_and_tangent_are_derivatives_of_the_energy_across_a_face() {
    check_derivatives("truss = false");
}

#[test]
fn pinned_linker_forces_and_tangent_are_derivatives_of_the_energy_across_a_face() {
    check_derivatives("truss = true");
}

#[test]
fn a_linker_forms_stress_free_and_covalent_linkers_never_break() {
    for joint in ["truss = false", "truss = true"] {
        let extra = format!("{joint}\nunbinding_rate = 0.0");
        let g = network();
        let mut sim = Simulation::new(scene(&text(&extra, 0.05)), &g).unwrap();
        sim.advance(1.0).unwrap();
        let before = sim.solver.state.clone();
        let slot = slot(&sim);
        sim.advance(1.0).unwrap();
        let after = linkers(&sim);
        // The linkers formed at the start of the last step, from the state `before`.
        let old = own(&before, slot);
        let new: Vec<_> = after
            .linkers
            .iter()
            .filter(|l| !old.linkers.contains(l))
            .cloned()
            .collect();
        assert!(!new.is_empty(), "{joint}: no linker formed in the step");
        let mut with = before.clone();
        let mut s = old.clone();
        s.linkers.extend(new);
        *with.effects[slot]
            .as_any_mut()
            .downcast_mut::<CrosslinkersState>()
            .unwrap() = s;
        let rve = &mut sim.solver.rve;
        rve.sync_pattern(&with).unwrap();
        let (w0, w1) = (rve.energy(&before).unwrap(), rve.energy(&with).unwrap());
        let (p0, p1) = (rve.stress(&before).unwrap(), rve.stress(&with).unwrap());
        assert!(
            (w1 - w0).abs() <= 1e-12 * w0.abs(),
            "{joint}: energy {w0:e} → {w1:e} pN·µm"
        );
        assert!(
            (p1 - p0).amax() <= 1e-10 * p0.amax(),
            "{joint}: P changed by {:.3e} of {:.3e} Pa",
            (p1 - p0).amax(),
            p0.amax()
        );
        // Covalent: never broken, every formed linker still bound.
        sim.advance(2.0).unwrap();
        let c = linkers(&sim);
        assert_eq!(c.counters.broken, 0, "{joint}");
        assert_eq!(c.linkers.len() as u64, c.counters.formed, "{joint}");
        assert_eq!(output(&sim, "crosslinkers.broken"), 0.0);
        assert!(
            output(&sim, "crosslinkers.tension_max") > 0.0,
            "{joint}: loaded linkers"
        );
    }
}

/// `binding_start`: no linker forms in the steps before it, linkers form in the step it falls in
/// (over the part of the interval after it), and a start at 0 is the default to the bit.
#[test]
fn no_linker_forms_before_binding_start() {
    let g = network();
    let mut sim = Simulation::new(scene(&text("binding_start = 2.5", 0.0)), &g).unwrap();
    sim.advance(2.0).unwrap();
    assert_eq!(linkers(&sim).counters.formed, 0);
    assert_eq!(linkers(&sim).counters.pairs_tested, 0);
    sim.advance(2.0).unwrap();
    assert!(
        linkers(&sim).counters.formed > 0,
        "none formed after the start"
    );
    let run = |extra: &str| {
        let mut s = Simulation::new(scene(&text(extra, 0.02)), &g).unwrap();
        s.advance(3.0).unwrap();
        (bits(&s.solver.state), linkers(&s))
    };
    assert_eq!(run("binding_start = 0.0"), run(""));
}

#[test]
fn crosslinkers_resume_bit_for_bit_and_do_not_depend_on_the_thread_count() {
    let g = network();
    let t = text("unbinding_rate = 0.3", 0.05);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut s = Simulation::new(scene(&t), &g).unwrap();
            s.advance(4.0).unwrap();
            (bits(&s.solver.state), linkers(&s), s.stress().unwrap())
        })
    };
    let one = run(1);
    assert!(
        one.1.counters.formed > 0 && one.1.counters.broken > 0,
        "{:?}",
        one.1.counters
    );
    let other = run(2);
    assert_eq!(other.0, one.0, "state with 2 threads");
    assert_eq!(other.1, one.1, "linkers with 2 threads");
    // Checkpoint at 2 s → a new simulation → 2 s more = the uninterrupted 4 s.
    let mut first = Simulation::new(scene(&t), &g).unwrap();
    first.advance(2.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    first
        .checkpoint()
        .unwrap()
        .write(&dir.path().join("c.bin"))
        .unwrap();
    let c = Checkpoint::read(&dir.path().join("c.bin")).unwrap();
    let mut resumed = Simulation::new(c.scene.clone(), &g).unwrap();
    resumed.restore(&c).unwrap();
    resumed.advance(2.0).unwrap();
    assert_eq!(bits(&resumed.solver.state), one.0);
    assert_eq!(linkers(&resumed), one.1);
    assert_eq!(resumed.stress().unwrap(), one.2);
}

#[test]
fn the_material_point_rolls_back_bit_for_bit_with_linkers_forming_and_breaking() {
    let g = network();
    let t = text("unbinding_rate = 0.3", 0.0)
        .replace(
            "[protocol]\nkind = \"simple_shear\"\ncomponent = [1, 3]\namount = 0.0\nduration = 6.0\n",
            "",
        )
        .replace("time_step = 1.0", "time_step = 0.5");
    let mut m = RveMaterialPoint::new(Simulation::new(scene(&t), &g).unwrap()).unwrap();
    for k in 0..2 {
        let f = Matrix3::new(1.0, 0.0, 0.01 * k as f64, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        m.do_step(&f, k as f64, 1.0).unwrap();
    }
    let saved = m.snapshot();
    let bytes = saved.encode().unwrap();
    let f2 = Matrix3::new(1.0, 0.0, 0.04, 0.0, 1.0, 0.0, 0.0, 0.0, 1.002);
    m.do_step(&f2, 2.0, 1.0).unwrap();
    let (p, out) = (m.stress_pk1(), m.outputs());
    let formed = out
        .iter()
        .find(|(n, _)| n == "crosslinkers.formed")
        .unwrap()
        .1;
    let broken = out
        .iter()
        .find(|(n, _)| n == "crosslinkers.broken")
        .unwrap()
        .1;
    assert!(
        formed > 0.0 && broken > 0.0,
        "formed {formed}, broken {broken}"
    );
    m.restore(saved.as_ref()).unwrap();
    m.do_step(&f2, 2.0, 1.0).unwrap();
    assert_eq!((m.stress_pk1(), m.outputs()), (p, out.clone()));
    let decoded = m.decode(&bytes).unwrap();
    m.restore(decoded.as_ref()).unwrap();
    m.do_step(&f2, 2.0, 1.0).unwrap();
    assert_eq!((m.stress_pk1(), m.outputs()), (p, out));
}

/// A linker formed inside a communication step takes its reference — the spots' positions and
/// triads, or the truss's rest length — from the converged state its internal step began from,
/// which depends on the step's F, and keeps it in the later internal steps; across a periodic
/// face it also changes P at fixed unknowns. The chained tangent carries both, for either joint
/// (without them dP/dF was off by 3.6e-2 (beam) and 1.6e-2 (truss) of max |A|; with them 5e-8).
#[test]
fn the_tangent_of_a_step_carries_the_references_of_linkers_formed_inside_it() {
    // A smaller network than the others' (cost: 12 steps of four internal steps per joint).
    let g = model::random_geometry(60, Vector3::new(16.0, 16.0, 16.0), 4, 7);
    for joint in ["truss = false", "truss = true"] {
        let full = text(&format!("{joint}\nunbinding_rate = 0.0"), 0.0);
        let (head, tail) = full.split_at(full.find("[protocol]").unwrap());
        let t = format!("{head}{}", &tail[tail.find("[solver]").unwrap()..])
            .replace("time_step = 1.0", "time_step = 0.25")
            .replace("binding_rate = 0.2", "binding_rate = 0.02");
        let mut m = RveMaterialPoint::new(Simulation::new(scene(&t), &g).unwrap()).unwrap();
        let formed = |m: &RveMaterialPoint| {
            m.outputs()
                .into_iter()
                .find(|(n, _)| n == "crosslinkers.formed")
                .unwrap()
                .1
        };
        // One undeformed step first (linkers form in it), so that the step under test, a small
        // increment of F, converges without cuts.
        m.do_step(&Matrix3::identity(), 0.0, 1.0).unwrap();
        let saved = m.snapshot();
        let f = Matrix3::new(1.0, 0.0, 0.002, 0.0, 1.0, 0.0, 0.0, 0.0, 1.001);
        // The events of an interval are drawn at its end, so the linkers of the later internal
        // steps form from states that depend on F.
        m.do_step(&f, 1.0, 0.25).unwrap();
        let in_first = formed(&m);
        m.restore(saved.as_ref()).unwrap();
        m.do_step(&f, 1.0, 1.0).unwrap();
        assert!(
            formed(&m) >= in_first + 4.0,
            "{joint}: {in_first} linkers formed by the first internal step, {} by the last",
            formed(&m)
        );
        let a = m.tangent().unwrap();
        // The three normal columns and the shear one the step applies.
        let worst = rollback_difference_error(&mut m, saved.as_ref(), &f, 1.0, &a, [0, 4, 8, 2]);
        assert!(
            worst < 1e-6,
            "{joint}: tangent of a step of four internal steps vs rollback finite differences: \
             {worst:.3e}"
        );
    }
}

#[test]
fn bad_crosslinker_parameters_are_refused_naming_the_key() {
    for (bad, key) in [
        ("spot_spacing = 0.0", "spot_spacing"),
        ("min_length = 0.8\nmax_length = 0.5", "max_length"),
        ("unbinding_rate = -1.0", "unbinding_rate"),
        ("binding_start = -1.0", "binding_start"),
        ("binding_rate = nan", "binding_rate"),
        ("poisson_ratio = 0.7", "poisson_ratio"),
        ("stiff = 1.0", "stiff"),
    ] {
        let t = format!("[effects.crosslinkers]\n{bad}\n");
        let err = Scene::from_toml_str(&t, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains(key), "{bad}: {err}");
    }
}
