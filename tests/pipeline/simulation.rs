//! The simulation pipeline: protocols, mixed control through the scene, time stepping, and
//! checkpoint/restart reproducing the uninterrupted run bit for bit.

use homeostat::model::{self, RveGeometry};
use homeostat::scene::{Protocol, Scene};
use homeostat::simulation::{protocol_target, Checkpoint, Simulation};
use nalgebra::{Matrix3, Vector3};

fn network() -> RveGeometry {
    model::random_geometry(40, Vector3::new(12.0, 12.0, 12.0), 4, 7)
}

fn scene(text: &str) -> Scene {
    Scene::from_toml_str(text, "test.toml").unwrap()
}

const UNIAXIAL: &str = r#"
[effects.drag]
viscosity = 6.9e-4
[protocol]
kind = "uniaxial_stress"
axis = 3
strain = 0.02
duration = 6.0
[solver]
time_step = 1.0
linear_solver = "lu"
"#;

fn bits(m: &Matrix3<f64>) -> Vec<u64> {
    m.iter().map(|v| v.to_bits()).collect()
}

fn state_bits(s: &Simulation) -> Vec<u64> {
    let st = &s.solver.state;
    let mut out: Vec<u64> = st
        .nodes
        .positions
        .iter()
        .flat_map(|x| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
        .collect();
    out.extend(
        st.nodes
            .triads
            .iter()
            .flat_map(|q| q.coords.iter().map(|v| v.to_bits()).collect::<Vec<_>>()),
    );
    out.extend(bits(&st.f));
    out.push(st.time.to_bits());
    out
}

#[test]
fn checkpoint_restart_reproduces_the_uninterrupted_run_bit_for_bit() {
    let g = network();
    let mut full = Simulation::new(scene(UNIAXIAL), &g).unwrap();
    full.advance(6.0).unwrap();
    assert_eq!(full.step_index(), 6);

    let mut first = Simulation::new(scene(UNIAXIAL), &g).unwrap();
    first.advance(3.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("checkpoint.bin");
    first.checkpoint().unwrap().write(&path).unwrap();
    drop(first);
    let c = Checkpoint::read(&path).unwrap();
    let mut resumed = Simulation::new(c.scene.clone(), &g).unwrap();
    resumed.restore(&c).unwrap();
    assert_eq!(resumed.step_index(), 3);
    resumed.advance(3.0).unwrap();

    assert_eq!(resumed.step_index(), full.step_index());
    assert_eq!(
        state_bits(&resumed),
        state_bits(&full),
        "state differs after restart"
    );
    assert_eq!(
        bits(&resumed.stress().unwrap()),
        bits(&full.stress().unwrap())
    );
    assert_eq!(resumed.effect_outputs(), full.effect_outputs());
    let (a, b) = (resumed.counters(), full.counters());
    assert_eq!(
        (
            a.steps,
            a.newton_iterations,
            a.step_cuts,
            a.mixed_iterations
        ),
        (
            b.steps,
            b.newton_iterations,
            b.step_cuts,
            b.mixed_iterations
        )
    );
    // The restart is not vacuous: the state moved and the loading is not trivial.
    assert!(full.stress().unwrap()[(2, 2)] > 0.0);
}

#[test]
fn restore_rejects_a_checkpoint_of_another_network_and_keeps_the_state() {
    let mut a = Simulation::new(scene(UNIAXIAL), &network()).unwrap();
    a.step().unwrap();
    let c = a.checkpoint().unwrap();
    let other = model::random_geometry(41, Vector3::new(12.0, 12.0, 12.0), 4, 7);
    let mut b = Simulation::new(scene(UNIAXIAL), &other).unwrap();
    let before = state_bits(&b);
    let err = b.restore(&c).unwrap_err().to_string();
    assert!(err.contains("different RVE"), "{err}");
    assert_eq!(state_bits(&b), before);
}

#[test]
fn uniaxial_stress_protocol_keeps_the_lateral_faces_traction_free() {
    // Quasi-static: every component but P33 vanishes (to the mixed-control tolerance).
    let quasi_static = UNIAXIAL.replace("[effects.drag]\nviscosity = 6.9e-4\n", "");
    let mut s = Simulation::new(scene(&quasi_static), &network()).unwrap();
    assert!(s.solver.rve.is_quasi_static());
    s.advance(6.0).unwrap();
    let p = s.stress().unwrap();
    let f = s.solver.state.f;
    assert!((f[(2, 2)] - 1.02).abs() < 1e-14, "F33 = {}", f[(2, 2)]);
    assert!(p[(2, 2)] > 0.0);
    for i in 0..3 {
        for j in 0..3 {
            if (i, j) != (2, 2) {
                assert!(
                    p[(i, j)].abs() <= 1e-6 * p[(2, 2)],
                    "P[{i}{j}] = {} vs P33 = {}",
                    p[(i, j)],
                    p[(2, 2)]
                );
            }
        }
    }
    // Lateral contraction of a network in tension.
    assert!(f[(0, 0)] < 1.0 && f[(1, 1)] < 1.0, "F = {f}");
    // Times are k·Δt exactly.
    assert_eq!(s.time(), 6.0);

    // With drag the fluid takes a torque: the network's P₁₂ and P₂₁ are equal and opposite
    // (their sum is controlled), small against P₃₃; everything else vanishes as before.
    let mut d = Simulation::new(scene(UNIAXIAL), &network()).unwrap();
    d.advance(6.0).unwrap();
    let p = d.stress().unwrap();
    assert!((p[(0, 1)] + p[(1, 0)]).abs() <= 1e-6 * p[(2, 2)]);
    assert!(
        p[(0, 1)].abs() <= 1e-3 * p[(2, 2)],
        "P12 = {} vs P33 = {}",
        p[(0, 1)],
        p[(2, 2)]
    );
    for (i, j) in [(0, 0), (1, 1), (0, 2), (2, 0), (1, 2), (2, 1)] {
        assert!(
            p[(i, j)].abs() <= 1e-6 * p[(2, 2)],
            "P[{i}{j}] = {} vs P33 = {}",
            p[(i, j)],
            p[(2, 2)]
        );
    }
}

#[test]
fn quasi_static_scene_steps_in_time_without_drag() {
    let text = r#"
[protocol]
kind = "uniaxial_strain"
axis = 1
strain = 0.01
duration = 1.0
[solver]
time_step = 0.25
"#;
    let mut s = Simulation::new(scene(text), &network()).unwrap();
    assert!(s.solver.rve.is_quasi_static());
    s.advance(1.0).unwrap();
    assert_eq!(s.step_index(), 4);
    assert_eq!(s.time(), 1.0);
    assert!((s.solver.state.f[(0, 0)] - 1.01).abs() < 1e-15);
    assert!(s.stress().unwrap()[(0, 0)] > 0.0);
    assert!(s.effect_outputs().is_empty());
}

#[test]
fn protocol_targets_follow_their_definitions() {
    let table = Protocol::Table {
        times: vec![0.0, 2.0, 4.0],
        f: vec![
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            [1.0, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0, 1.1],
            [1.0, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0, 1.1],
        ],
        stress_free: vec![[1, 1]],
    };
    let t = protocol_target(&table, 1.0);
    assert!((t.f[(0, 2)] - 0.1).abs() < 1e-15 && (t.f[(2, 2)] - 1.05).abs() < 1e-15);
    assert!(t.stress_mask[0][0] && !t.stress_mask[2][2]);
    let t = protocol_target(&table, 10.0);
    assert_eq!(t.f[(2, 2)], 1.1);
    let shear = Protocol::SimpleShear {
        component: [2, 3],
        amount: 0.3,
        duration: 3.0,
    };
    let t = protocol_target(&shear, 1.0);
    assert!((t.f[(1, 2)] - 0.1).abs() < 1e-15 && t.f[(2, 1)] == 0.0);
    let uni = Protocol::UniaxialStress {
        axis: 1,
        strain: -0.1,
        duration: 2.0,
    };
    let t = protocol_target(&uni, 5.0);
    assert_eq!(t.f[(0, 0)], 0.9);
    assert!(!t.stress_mask[0][0] && t.stress_mask[1][1] && t.stress_mask[0][1]);
}

#[test]
fn hard_cases_large_uniaxial_tension_and_compression_under_mixed_control_stay_finite() {
    for (strain, sign) in [(0.5, 1.0), (-0.2, -1.0)] {
        let text = format!(
            "[effects.drag]\nviscosity = 6.9e-4\n[protocol]\nkind = \"uniaxial_stress\"\naxis = 1\nstrain = {strain}\nduration = 10.0\n[solver]\ntime_step = 1.0\n"
        );
        let mut s = Simulation::new(scene(&text), &network()).unwrap();
        while !s.finished() {
            s.step().unwrap_or_else(|e| panic!("strain {strain}: {e}"));
            let p = s.stress().unwrap();
            assert!(p.iter().all(|v| v.is_finite()), "strain {strain}: P = {p}");
            assert!(
                sign * p[(0, 0)] > 0.0,
                "strain {strain}: P11 = {}",
                p[(0, 0)]
            );
            for (i, j) in [(1, 1), (2, 2), (0, 1), (0, 2), (1, 0), (2, 0)] {
                assert!(
                    p[(i, j)].abs() <= 1e-6 * p[(0, 0)].abs(),
                    "strain {strain}: P[{i}{j}] = {}",
                    p[(i, j)]
                );
            }
            // The spin pair about the loading axis: its sum is controlled; the difference is the
            // fluid's torque at this fast rate (5 %/s), small against P11.
            assert!((p[(1, 2)] + p[(2, 1)]).abs() <= 1e-6 * p[(0, 0)].abs());
            assert!(
                p[(1, 2)].abs() <= 0.05 * p[(0, 0)].abs(),
                "strain {strain}: P23 = {} vs P11 = {}",
                p[(1, 2)],
                p[(0, 0)]
            );
        }
        assert!((s.solver.state.f[(0, 0)] - (1.0 + strain)).abs() < 1e-14);
        assert!(s.solver.state.f.determinant() > 0.0);
    }
}

#[test]
fn simulations_stepped_concurrently_from_several_threads_give_the_sequential_result_bit_for_bit() {
    // Independent instances in one process (FMU instances, FE² material points) must not see each
    // other: this failed when METIS's process-wide random state was shared by concurrent calls.
    let run = |barrier: Option<&std::sync::Barrier>| {
        let mut s = Simulation::new(scene(UNIAXIAL), &network()).unwrap();
        if let Some(b) = barrier {
            b.wait();
        }
        s.advance(2.0).unwrap();
        state_bits(&s)
    };
    let sequential = run(None);
    for _ in 0..5 {
        let barrier = std::sync::Barrier::new(4);
        let results: Vec<Vec<u64>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..4)
                .map(|_| scope.spawn(|| run(Some(&barrier))))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for r in results {
            assert_eq!(r, sequential);
        }
    }
}

#[test]
fn results_do_not_depend_on_the_thread_count() {
    // The production path (generated network, parallel assembly, default linear solver:
    // LDLᵀ-preconditioned GMRES, drag, mixed control, the tangent) in rayon pools of 1, 2 and 3
    // threads: bit for bit.
    let text = r#"
[rve]
edge_length = 40.0
concentration = 1.5
seed = 1
[effects.drag]
viscosity = 6.9e-4
[protocol]
kind = "uniaxial_stress"
axis = 1
strain = 0.02
duration = 4.0
[solver]
time_step = 1.0
"#;
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let s = scene(text);
            let net =
                homeostat::simulation::scene_network(&s, std::path::Path::new("."), None).unwrap();
            let mut sim = Simulation::new(s, &RveGeometry::from_network(&net)).unwrap();
            sim.advance(2.0).unwrap();
            let mut out = state_bits(&sim);
            out.extend(bits(&sim.stress().unwrap()));
            out.extend(sim.tangent().unwrap().iter().map(|v| v.to_bits()));
            (net.nodes.len(), out)
        })
    };
    let (nodes, one) = run(1);
    assert!(nodes > 50, "a network worth the name ({nodes} nodes)");
    for threads in [2, 3] {
        assert!(
            run(threads).1 == one,
            "{threads} threads differ from 1 thread"
        );
    }
}

/// Ctrl-C inside a step (the cancellation flag of the Newton settings, what `homeostat run`
/// sets): the step stops at the next Newton iteration with an error naming the cancellation, the
/// state is the last completed step's bit for bit, and the run goes on from there once cleared
/// (reproducing the uncancelled run).
#[test]
fn a_cancelled_step_leaves_the_last_completed_state() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let g = network();
    let mut reference = Simulation::new(scene(UNIAXIAL), &g).unwrap();
    reference.advance(2.0).unwrap();
    let mut sim = Simulation::new(scene(UNIAXIAL), &g).unwrap();
    let flag = Arc::new(AtomicBool::new(false));
    sim.solver.newton_config().cancel = Some(flag.clone());
    sim.step().unwrap();
    let before = state_bits(&sim);
    let checkpoint = sim.checkpoint().unwrap();
    flag.store(true, Ordering::Relaxed);
    let err = sim.step().unwrap_err().to_string();
    assert!(err.contains(homeostat::newton::CANCELLED), "{err}");
    assert_eq!(sim.step_index(), 1);
    assert_eq!(state_bits(&sim), before);
    assert_eq!(sim.checkpoint().unwrap(), checkpoint);
    flag.store(false, Ordering::Relaxed);
    sim.step().unwrap();
    assert_eq!(state_bits(&sim), state_bits(&reference));
}

/// The scene keys of the generator's annealing stopping rule reach the generator: the defaults
/// build the generator's own default network bit for bit, a move cap of 5 per node stops at
/// 5 × N moves, and an energy threshold of 1 stops on the threshold within the first half of
/// the default schedule (at this size E falls from ~5 after the valency step to ~0.2 over its
/// 200 × N moves, passing 1 after ~30 % of them). 40 µm at 1.5 mg/ml: 308 nodes.
#[test]
fn annealing_keys_set_the_generators_stopping_rule() {
    use homeostat::network::{self, GeneratorConfig, StopReason};
    use homeostat::simulation::scene_network;
    let mut scene = Scene::from_toml_str("[rve]\nedge_length = 40.0\nseed = 2\n", "test").unwrap();
    let own = network::generate(&GeneratorConfig::cube(1.5, 40.0, 2), None)
        .unwrap()
        .0;
    assert_eq!(
        scene_network(&scene, std::path::Path::new("."), None).unwrap(),
        own
    );

    scene.rve.anneal_moves_per_node = 5.0;
    let (capped, report) = network::generate(&scene.rve.generator_config(), None).unwrap();
    assert_eq!(report.anneal.stop, StopReason::MoveCap);
    assert_eq!(report.anneal.moves, 5 * report.nodes as u64);
    assert_ne!(capped.nodes, own.nodes);

    scene.rve.anneal_moves_per_node = network::DEFAULT_MOVES_PER_NODE;
    scene.rve.anneal_energy_threshold = 1.0;
    let (_, report) = network::generate(&scene.rve.generator_config(), None).unwrap();
    assert_eq!(report.anneal.stop, StopReason::EnergyThreshold);
    assert!(report.anneal.moves < 200 * report.nodes as u64 / 2);
}

/// `solver.krylov_tolerance` is the GMRES tolerance of the Newton iterations' linear solves
/// (default: the solver's own, so a scene without the key solves as before).
#[test]
fn krylov_tolerance_reaches_the_linear_solver() {
    use homeostat::newton::NewtonConfig;
    use homeostat::simulation::newton_config;
    let tol = |s: &Scene| newton_config(s).linear_solver.krylov.unwrap().tolerance;
    let mut scene = Scene::default();
    assert_eq!(
        tol(&scene),
        NewtonConfig::network()
            .linear_solver
            .krylov
            .unwrap()
            .tolerance
    );
    scene.solver.krylov_tolerance = 1e-4;
    assert_eq!(tol(&scene), 1e-4);
}

/// `solver.factorization_reuse` reaches the linear solver as its reuse budget (0, the default,
/// is a factorisation per Newton iteration), and `solver.factorization_reuse_across_steps` as
/// whether the budget runs on from one step to the next.
#[test]
fn factorization_reuse_reaches_the_linear_solver() {
    use homeostat::simulation::newton_config;
    let mut scene = Scene::default();
    assert_eq!(newton_config(&scene).linear_solver.reuse, None);
    scene.solver.factorization_reuse = 2.0;
    assert_eq!(
        newton_config(&scene).linear_solver.reuse.map(|r| r.budget),
        Some(2.0)
    );
    assert_eq!(
        newton_config(&scene)
            .linear_solver
            .reuse
            .map(|r| r.across_solves),
        Some(false)
    );
    scene.solver.factorization_reuse_across_steps = true;
    assert_eq!(
        newton_config(&scene)
            .linear_solver
            .reuse
            .map(|r| r.across_solves),
        Some(true)
    );
}

/// `solver.condense` reaches the linear solver, and the condensed solve is exact: a 1 % step of
/// a generated network gives the uncondensed P to the Newton tolerance.
#[test]
fn condensation_reaches_the_linear_solver_and_keeps_the_answer() {
    use homeostat::simulation::newton_config;
    let mut scene = Scene::default();
    assert!(
        newton_config(&scene).linear_solver.condense,
        "on by default"
    );
    scene.solver.condense = false;
    assert!(!newton_config(&scene).linear_solver.condense);
    let stress = |condense: bool| {
        let text = format!(
            "[rve]\nedge_length = 40.0\n[protocol]\nkind = \"uniaxial_strain\"\naxis = 3\n\
             strain = 0.01\nduration = 1.0\n[solver]\ntime_step = 1.0\ncondense = {condense}\n"
        );
        let scene = Scene::from_toml_str(&text, "condense test").unwrap();
        let (net, _) = homeostat::network::generate(&scene.rve.generator_config(), None).unwrap();
        let g = homeostat::model::RveGeometry::from_network(&net);
        let mut sim = Simulation::new(scene, &g).unwrap();
        sim.advance(1.0).unwrap();
        assert_eq!(
            sim.solver.linear_solver_counters().condensed_nodes > 0,
            condense
        );
        sim.stress().unwrap()
    };
    let (plain, condensed) = (stress(false), stress(true));
    assert!(
        (plain - condensed).amax() < 1e-8 * plain.amax(),
        "{plain} vs {condensed}"
    );
}

/// A uniaxial-strain ramp of 0.2 % per 1-s step over `steps` steps, with the drag or
/// quasi-statically, from `predictor`.
fn ramp(
    g: &RveGeometry,
    drag: bool,
    predictor: homeostat::rve::Predictor,
    steps: usize,
) -> Simulation {
    let drag = if drag {
        "[effects.drag]\nviscosity = 6.9e-4\n"
    } else {
        ""
    };
    let text = format!(
        "{drag}[protocol]\nkind = \"uniaxial_strain\"\naxis = 3\nstrain = {}\n\
         duration = {steps}.0\n[solver]\ntime_step = 1.0\n",
        0.002 * steps as f64
    );
    let mut scene = scene(&text);
    scene.solver.predictor = predictor;
    Simulation::new(scene, g).unwrap()
}

/// 1-s steps through the host's interface, with the drag, from `predictor`, to
/// F = I + k·`size`·(e₃⊗e₃ + ½ e₁⊗e₂) for each k of `steps`: the stress at the end and the
/// predictor's counters.
fn reversal(
    g: &RveGeometry,
    predictor: homeostat::rve::Predictor,
    steps: &[f64],
    size: f64,
) -> (Matrix3<f64>, homeostat::rve::WorkspaceCounters) {
    let mut scene = scene("[effects.drag]\nviscosity = 6.9e-4\n");
    scene.solver.predictor = predictor;
    let mut sim = Simulation::new(scene, g).unwrap();
    for k in steps {
        let mut f = Matrix3::identity();
        f[(2, 2)] += size * k;
        f[(0, 1)] += 0.5 * size * k;
        sim.advance_under(&f, 1.0).unwrap();
    }
    (sim.stress().unwrap(), sim.solver.rve.workspace_counters())
}

/// The extrapolating predictor (docs/MODEL.md §4) changes only where Newton starts: on a smooth
/// ramp, with the drag and quasi-statically (load steps), it reaches the affine predictor's
/// stress to the Newton tolerance in fewer iterations; a step at rest tries nothing.
#[test]
fn the_extrapolating_predictor_keeps_the_answer_and_saves_newton_iterations() {
    use homeostat::rve::Predictor;
    let g = model::random_geometry(220, Vector3::new(40.0, 40.0, 40.0), 3, 5);
    let run = |drag: bool, predictor: Predictor| {
        let mut sim = ramp(&g, drag, predictor, 6);
        let report = sim.advance(6.0).unwrap();
        let c = sim.solver.rve.workspace_counters();
        (
            sim.stress().unwrap(),
            report.newton_iterations,
            c.predictor_extrapolations,
        )
    };
    for drag in [true, false] {
        let (p_affine, its_affine, kept_affine) = run(drag, Predictor::Affine);
        let (p, its, kept) = run(drag, Predictor::Extrapolated);
        assert_eq!(kept_affine, 0);
        assert!(
            kept >= 3,
            "drag {drag}: extrapolation kept in {kept} of 5 steps"
        );
        assert!(
            (p - p_affine).amax() <= 1e-8 * p_affine.amax(),
            "drag {drag}: {p} vs {p_affine}"
        );
        assert!(
            its < its_affine,
            "drag {drag}: {its} Newton iterations against {its_affine} with the affine predictor"
        );
    }
    // A reversal (three steps up, three down, through the host's interface): at the turn the
    // last increment points the wrong way, its residual is larger, and the affine predictor is
    // kept; the path ends where the affine predictor's does.
    let reversal = |predictor| reversal(&g, predictor, &[1.0, 2.0, 3.0, 2.0, 1.0, 0.0], 0.004);
    let (p_affine, _) = reversal(Predictor::Affine);
    let (p, c) = reversal(Predictor::Extrapolated);
    assert!(
        c.predictor_extrapolations < c.predictor_trials,
        "the turn is not extrapolated: {c:?}"
    );
    assert!(
        (p - p_affine).amax() <= 1e-8 * p_affine.amax(),
        "{p} vs {p_affine}"
    );
    // At rest nothing moves, so nothing is extrapolated: each step is one residual evaluation.
    let mut sim = Simulation::new(scene("[effects.drag]\nviscosity = 6.9e-4\n"), &g).unwrap();
    let report = sim.advance(1.0).unwrap();
    assert_eq!(report.newton_iterations, 0);
    assert_eq!(sim.solver.rve.workspace_counters().predictor_trials, 0);
}

/// The second-order predictor (docs/MODEL.md §4) also changes only where Newton starts: on a
/// smooth ramp of ten steps, with the drag and quasi-statically, it reaches the affine
/// predictor's stress, extrapolates at second order once the ramp's first steps have shown
/// that it pays, and needs fewer Newton iterations than the first-order extrapolation. The
/// curvature it carries is part of the state: encoded, decoded and restored, the next step is
/// the same bit for bit.
#[test]
fn the_second_order_predictor_keeps_the_answer_and_saves_iterations_over_the_first_order() {
    use homeostat::rve::Predictor;
    let g = model::random_geometry(220, Vector3::new(40.0, 40.0, 40.0), 3, 5);
    let sim = |drag: bool, predictor: Predictor| ramp(&g, drag, predictor, 10);
    let run = |drag: bool, predictor: Predictor| {
        let mut sim = sim(drag, predictor);
        let report = sim.advance(10.0).unwrap();
        let c = sim.solver.rve.workspace_counters();
        (sim.stress().unwrap(), report.newton_iterations, c)
    };
    for drag in [true, false] {
        let (p_affine, _, _) = run(drag, Predictor::Affine);
        let (p1, its1, c1) = run(drag, Predictor::Extrapolated);
        let (p2, its2, c2) = run(drag, Predictor::SecondOrder);
        assert_eq!(c1.predictor_second_order, 0);
        assert!(
            c2.predictor_second_order >= 4,
            "drag {drag}: second order in {} of 9 extrapolated steps ({c2:?})",
            c2.predictor_second_order
        );
        for p in [p1, p2] {
            assert!(
                (p - p_affine).amax() <= 1e-8 * p_affine.amax(),
                "drag {drag}: {p} vs {p_affine}"
            );
        }
        assert!(
            its2 < its1,
            "drag {drag}: {its2} Newton iterations at second order against {its1} at first"
        );
    }
    // A reversal after eight steps up (second order by then): at the turn the parabola points
    // the wrong way; the path ends where the affine predictor's does.
    let steps = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 7.0, 6.0, 5.0, 4.0];
    let reversal = |predictor| reversal(&g, predictor, &steps, 0.002);
    let (p_affine, _) = reversal(Predictor::Affine);
    let (p, c) = reversal(Predictor::SecondOrder);
    assert!(c.predictor_second_order >= 2, "{c:?}");
    assert!(
        (p - p_affine).amax() <= 1e-8 * p_affine.amax(),
        "{p} vs {p_affine}"
    );
    let mut a = sim(true, Predictor::SecondOrder);
    a.advance(5.0).unwrap();
    let saved = a.solver.state.clone();
    assert!(saved
        .last_increment
        .as_ref()
        .is_some_and(|inc| inc.curvature.as_ref().is_some_and(|c| c.pays)));
    let bytes = a.solver.rve.encode_state(&saved).unwrap();
    let decoded = a.solver.rve.decode_state(&bytes).unwrap();
    assert_eq!(decoded, saved);
    a.advance(1.0).unwrap();
    let mut b = sim(true, Predictor::SecondOrder);
    b.solver.state = decoded;
    b.advance(1.0).unwrap();
    // (The states' work counters hold wall times.)
    assert_eq!(b.solver.state.nodes, a.solver.state.nodes);
    assert_eq!(b.solver.state.last_increment, a.solver.state.last_increment);
    assert_eq!(b.stress().unwrap(), a.stress().unwrap());
}
