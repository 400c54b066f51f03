//! The cells effect against independent references: a hand-solved spring-in-series model of one
//! cell pulling on one fiber, finite differences of the energy (residual, tangent, P at fixed
//! unknowns) with adhesions across a periodic face, checkpoint and FMU-state round trips, thread
//! counts, and the disruption of actomyosin.

use nalgebra::{Matrix3, Vector3};

use homeostat::effects::cells::CellsState;
use homeostat::effects::spring::End;
use homeostat::material_point::{MaterialPoint, RveMaterialPoint};
use homeostat::model::{self, RveGeometry};
use homeostat::newton::NonlinearProblem;
use homeostat::scene::Scene;
use homeostat::simulation::{Checkpoint, Simulation};
use homeostat::state::RveState;

use super::rollback::rollback_difference_error;

fn scene(text: &str) -> Scene {
    Scene::from_toml_str(text, "cells.toml").unwrap()
}

fn cells(sim: &Simulation) -> CellsState {
    let slot = sim
        .solver
        .rve
        .effect_names()
        .iter()
        .position(|n| *n == "cells")
        .unwrap();
    sim.solver.state.effects[slot]
        .as_any()
        .downcast_ref::<CellsState>()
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
    out.extend(s.f.iter().map(|v| v.to_bits()));
    out.push(s.time.to_bits());
    out
}

#[test]
fn one_cell_pulling_one_fiber_follows_the_spring_in_series_model() {
    // One straight periodic fiber along x (node 0 joined to its own image), one cell on its axis
    // with a single adhesion of one unbreakable cluster; everything in water. Along the axis the
    // problem is three overdamped bodies — the cell (6πηR), the fiber's end node and middle node
    // (axial drag 2πη per length, lumped 1/3 : 2/3 by Simpson's rule) — joined by the stress fiber
    // (k_SF, rest length shortening at ċ) and the fiber's axial stiffness between its nodes
    // (16EA/3L for a 3-node bar whose two ends are one node). Backward Euler of that model is a
    // 3×3 linear solve per step, written here independently of the code.
    let l = 40.0;
    let g = RveGeometry {
        box_lengths: Vector3::new(l, l, l),
        nodes: vec![Vector3::new(5.0, 20.0, 20.0)],
        fibers: vec![(0, 0, [1, 0, 0])],
    };
    let (eta, radius, k_sf, cdot, dt) = (6.9e-4, 12.0, 1000.0, 0.1, 1.0);
    let text = format!(
        "[effects.drag]\nviscosity = {eta}\n[effects.cells]\npositions = [[13.0, 20.0, 20.0]]\nradius = {radius}\nshell = 3.0\n\
         max_focal_adhesions = 1\nclusters_per_adhesion = 1\nintegrins_per_cluster = 1\nstress_fiber_stiffness = {k_sf}\n\
         contraction_speed = {cdot}\nmin_length_factor = 0.5\nviscosity = {eta}\ncatch_slip = {{ a1 = 1e12 }}\n\
         [protocol]\nkind = \"hold\"\nduration = 12.0\n[solver]\ntime_step = {dt}\nlinear_solver = \"lu\"\n"
    );
    let mut sim = Simulation::new(scene(&text), &g).unwrap();
    let model = sim.solver.rve.model.clone();
    let (node0, middle, cell) = (0usize, 1usize, model.num_nodes() - 1);
    let x0 = sim.solver.state.clone();
    sim.step().unwrap();
    assert_eq!(
        sim.solver.state.nodes.positions, x0.nodes.positions,
        "nothing pulls before the first adhesion"
    );
    sim.step().unwrap();
    let fa = cells(&sim).adhesions[0].clone();
    let p_ref = End::on_element(&model, &x0, fa.element as usize, fa.xi, &fa.shift).position;
    let shape = model.elements[fa.element as usize]
        .beam
        .interpolation()
        .shape_functions(fa.xi);
    // Element node order (end a, end b, middle): a and b are node 0.
    let (w0, wm) = (shape[0] + shape[1], shape[2]);
    let e = (p_ref.x - 13.0).signum();
    let d = (p_ref - Vector3::new(13.0, 20.0, 20.0)).norm();
    let (zc, z0, zm) = (
        6.0 * std::f64::consts::PI * eta * radius,
        2.0 * std::f64::consts::PI * eta * l / 3.0,
        2.0 * std::f64::consts::PI * eta * l * 2.0 / 3.0,
    );
    let ea = homeostat::beam::BeamSection::collagen().ea;
    let kf = 16.0 * ea / (3.0 * l);
    let mut u = Vector3::<f64>::zeros(); // (cell, node 0, middle) displacements along x
    let mut rest = d;
    for step in 2..=12 {
        if step > 2 {
            sim.step().unwrap();
        }
        rest -= cdot * dt; // the contraction applied at the start of the step
                           // F = k_SF (e·(p − x_c) − ℓ₀), p − x_c = (p_ref − 13) + w0 u0 + wm um − uc.
        let s0 = e * (p_ref.x - 13.0) - rest;
        let a = nalgebra::Matrix3::new(
            zc / dt + k_sf,
            -k_sf * e * w0 * e,
            -k_sf * e * wm * e,
            -k_sf * w0,
            z0 / dt + kf + k_sf * w0 * w0,
            -kf + k_sf * w0 * wm,
            -k_sf * wm,
            -kf + k_sf * wm * w0,
            zm / dt + kf + k_sf * wm * wm,
        );
        // Rows: cell ζ(u−uⁿ)/Δt = eF; node 0 and middle: ζ(u−uⁿ)/Δt + k_f(…) = −w·eF, with
        // eF = k_SF(e·s0 + w0u0 + wm um − uc) (e² = 1).
        let rhs = Vector3::new(
            zc / dt * u.x + k_sf * e * s0,
            z0 / dt * u.y - k_sf * w0 * e * s0,
            zm / dt * u.z - k_sf * wm * e * s0,
        );
        let sol = a.lu().solve(&rhs).unwrap();
        let ux = |n: usize| sim.solver.state.nodes.positions[n].x - x0.nodes.positions[n].x;
        let force = k_sf * (e * (p_ref.x - 13.0) + e * (w0 * sol.y + wm * sol.z - sol.x) - rest);
        assert!(force > 0.0);
        assert!(
            (ux(cell) * e - sol.x * e).abs() < 1e-9
                && (ux(node0) - sol.y).abs() < 1e-9
                && (ux(middle) - sol.z).abs() < 1e-9,
            "step {step}: (cell, node 0, middle) = ({}, {}, {}) vs model {sol:?}",
            ux(cell),
            ux(node0),
            ux(middle)
        );
        assert!(
            (output(&sim, "cells.tension") - force).abs() < 1e-6 * force,
            "step {step}: tension {} vs {force}",
            output(&sim, "cells.tension")
        );
        u = sol;
    }
    // The cell drifts toward the spot and the fiber toward the cell; the fiber stretches by F/k_f.
    assert!(u.x * e > 0.0 && u.y * e < 0.0);
}

/// A small random network with one cell near a face, so that some adhesions reach across it.
pub(super) fn network() -> RveGeometry {
    model::random_geometry(220, Vector3::new(40.0, 40.0, 40.0), 3, 5)
}

/// One cell near the face x = 0 of [`network`], with small adhesions (also the CLI's test).
pub(super) const CELLS: &str = r#"
[effects.drag]
viscosity = 6.9e-4
[effects.cells]
positions = [[4.0, 20.0, 20.0]]
max_focal_adhesions = 12
clusters_per_adhesion = 6
binding_rate = 0.3
stress_fiber_stiffness = 50.0
contraction_speed = 0.2
[protocol]
kind = "hold"
duration = 6.0
[solver]
time_step = 1.0
"#;

#[test]
fn adhesion_forces_tangent_and_stress_are_derivatives_of_the_energy() {
    let g = network();
    let mut sim = Simulation::new(scene(CELLS), &g).unwrap();
    sim.advance(5.0).unwrap();
    let state = sim.solver.state.clone();
    let c = cells(&sim);
    assert!(c.adhesions.len() >= 6, "{} adhesions", c.adhesions.len());
    assert!(
        c.adhesions.iter().any(|fa| fa.shift != [0, 0, 0]),
        "an adhesion across the face x = 0"
    );
    assert!(output(&sim, "cells.tension") > 0.0);
    // A fresh simulation holding this state: no step begun, so no drag — the conservative part.
    let mut fresh = Simulation::new(scene(CELLS), &g).unwrap();
    fresh.install(state.clone());
    let rve = &mut fresh.solver.rve;
    // The pattern of this state's adhesions (normally brought in at the start of a step).
    rve.sync_pattern(&state).unwrap();
    let n = rve.num_nodes() * 6;
    let (mut r, mut k) = (vec![0.0; n], vec![0.0; rve.block_pattern().nnz()]);
    rve.evaluate(&state, 1.0, &mut r, Some(&mut k)).unwrap();
    let cell = rve.num_nodes() - 1;
    let mut nodes = vec![cell];
    for fa in c.adhesions.iter().take(3) {
        nodes.extend_from_slice(&rve.model.elements[fa.element as usize].nodes);
    }
    nodes.sort();
    nodes.dedup();
    let h = 1e-6;
    let (mut wr, mut sr, mut wk, mut sk): (f64, f64, f64, f64) = (0.0, 0.0, 0.0, 0.0);
    for &node in &nodes {
        for dof in 0..3 {
            let shifted = |sign: f64| {
                let mut s = state.clone();
                s.nodes.positions[node][dof] += sign * h;
                s
            };
            let (sp, sm) = (shifted(1.0), shifted(-1.0));
            let fd = (rve.energy(&sp).unwrap() - rve.energy(&sm).unwrap()) / (2.0 * h);
            wr = wr.max((fd - r[6 * node + dof]).abs());
            sr = sr.max(r[6 * node + dof].abs());
            let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
            rve.evaluate(&sp, 1.0, &mut rp, None).unwrap();
            rve.evaluate(&sm, 1.0, &mut rm, None).unwrap();
            for &row in &nodes {
                for rd in 0..3 {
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
        "residual vs dW: {wr:.3e} of {sr:.3e}"
    );
    assert!(wk <= 1e-5 * sk, "tangent vs dr: {wk:.3e} of {sk:.3e}");
    // P = (1/V₀) ∂W/∂F at fixed unknowns (images move with F), for any state.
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
        "P vs (1/V0) dW/dF: {worst:.3e} of {:.3e}",
        p.amax()
    );
}

#[test]
fn cells_resume_bit_for_bit_and_do_not_depend_on_the_thread_count() {
    let g = network();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut s = Simulation::new(scene(CELLS), &g).unwrap();
            s.advance(6.0).unwrap();
            (bits(&s.solver.state), cells(&s), s.stress().unwrap())
        })
    };
    let one = run(1);
    assert!(!one.1.adhesions.is_empty());
    for threads in [2, 3] {
        let other = run(threads);
        assert_eq!(other.0, one.0, "state with {threads} threads");
        assert_eq!(other.1, one.1, "adhesions with {threads} threads");
    }
    // Checkpoint at 3 s → a new simulation → 3 s more = the uninterrupted 6 s.
    let mut first = Simulation::new(scene(CELLS), &g).unwrap();
    first.advance(3.0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    first
        .checkpoint()
        .unwrap()
        .write(&dir.path().join("c.bin"))
        .unwrap();
    let c = Checkpoint::read(&dir.path().join("c.bin")).unwrap();
    let mut resumed = Simulation::new(c.scene.clone(), &g).unwrap();
    resumed.restore(&c).unwrap();
    resumed.advance(3.0).unwrap();
    assert_eq!(bits(&resumed.solver.state), one.0);
    assert_eq!(cells(&resumed), one.1);
    assert_eq!(resumed.stress().unwrap(), one.2);
}

#[test]
fn the_material_point_rolls_back_bit_for_bit_with_cells_and_its_tangent_is_the_step_derivative() {
    let g = network();
    let text = CELLS
        .replace("[protocol]\nkind = \"hold\"\nduration = 6.0\n", "")
        .replace("time_step = 1.0", "time_step = 0.5");
    let mut m = RveMaterialPoint::new(Simulation::new(scene(&text), &g).unwrap()).unwrap();
    let f1 = Matrix3::identity();
    for k in 0..4 {
        m.do_step(&f1, k as f64, 1.0).unwrap();
    }
    assert!(m
        .outputs()
        .iter()
        .any(|(n, v)| n == "cells.focal_adhesions" && *v > 0.0));
    let saved = m.snapshot();
    let bytes = saved.encode().unwrap();
    let f2 = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.002);
    m.do_step(&f2, 4.0, 1.0).unwrap();
    let (p, out, a) = (m.stress_pk1(), m.outputs(), m.tangent().unwrap());
    // Asked for late (replayed: no host had asked before), the tangent is bitwise that of a
    // point asked before its first step (which chained as it went).
    let mut eager = RveMaterialPoint::new(Simulation::new(scene(&text), &g).unwrap()).unwrap();
    eager.tangent().unwrap();
    for k in 0..4 {
        eager.do_step(&f1, k as f64, 1.0).unwrap();
    }
    eager.do_step(&f2, 4.0, 1.0).unwrap();
    assert_eq!(eager.tangent().unwrap(), a);
    assert_eq!((eager.stress_pk1(), eager.outputs()), (p, out.clone()));
    m.restore(saved.as_ref()).unwrap();
    m.do_step(&f2, 4.0, 1.0).unwrap();
    assert_eq!((m.stress_pk1(), m.outputs()), (p, out.clone()));
    let decoded = m.decode(&bytes).unwrap();
    m.restore(decoded.as_ref()).unwrap();
    m.do_step(&f2, 4.0, 1.0).unwrap();
    assert_eq!((m.stress_pk1(), m.outputs()), (p, out));
    // The tangent with the step's bond set against rollback finite differences (the events of the
    // step are drawn at its start from the saved state, the same for every perturbation).
    let worst = rollback_difference_error(&mut m, saved.as_ref(), &f2, 4.0, &a, 0..9);
    assert!(
        worst < 1e-4,
        "tangent with cells vs rollback finite differences: {worst:.3e}"
    );
}

/// Found through fmpy on the homeostasis scene (a 5 s communication step of five internal steps:
/// dP/dF off by 20–800 %): a stress fiber formed inside a communication step takes its rest
/// length from a state that depends on the step's F, and pulls with it in the later internal
/// steps too; across a periodic face that rest length also changes P at fixed unknowns. The
/// chained tangent carries both.
#[test]
fn the_tangent_of_a_step_carries_the_rest_lengths_of_stress_fibers_formed_inside_it() {
    let g = network();
    let text = CELLS
        .replace("[protocol]\nkind = \"hold\"\nduration = 6.0\n", "")
        .replace("time_step = 1.0", "time_step = 0.25");
    let mut m = RveMaterialPoint::new(Simulation::new(scene(&text), &g).unwrap()).unwrap();
    let formed = |m: &RveMaterialPoint| {
        m.outputs()
            .into_iter()
            .find(|(n, _)| n == "cells.adhesions_formed")
            .unwrap()
            .1
    };
    let saved = m.snapshot();
    let f = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.002);
    // Adhesions form at the starts of the later internal steps (the events of an interval are
    // drawn at its end, from its converged state), from states that depend on F.
    m.do_step(&f, 0.0, 0.25).unwrap();
    let in_first = formed(&m);
    m.restore(saved.as_ref()).unwrap();
    m.do_step(&f, 0.0, 1.0).unwrap();
    assert!(
        formed(&m) > in_first,
        "{in_first} adhesions in the first internal step, {} in all four",
        formed(&m)
    );
    let a = m.tangent().unwrap();
    // Three normal columns and a shear one: each moves the rest lengths (the cost is 8
    // steps of four internal steps per column).
    let worst = rollback_difference_error(&mut m, saved.as_ref(), &f, 0.0, &a, [0, 4, 8, 1]);
    assert!(
        worst < 1e-4,
        "tangent of a step of four internal steps vs rollback finite differences: {worst:.3e}"
    );
}

/// Found through the FE² strip with cells (docs/FE2.md): where Newton cut an internal step, the
/// cells' kinetics ran again at the start of every piece (over shorter intervals, with the draws
/// of later steps), so a point's P jumped by ~50 % between nearby F and the macroscopic Newton
/// stalled. The kinetics run on the protocol's time grid: a step solved in pieces that Newton
/// chose draws exactly the events of the step solved whole, then and in the next step; only the
/// drag's time discretisation (backward Euler over the pieces) differs.
#[test]
fn a_step_solved_in_pieces_draws_the_events_of_the_step_solved_whole() {
    use homeostat::newton::NewtonSolver;
    let g = network();
    let run = |pieces: usize| {
        let mut sim = Simulation::new(scene(CELLS), &g).unwrap();
        sim.advance(2.0).unwrap();
        assert!(!cells(&sim).adhesions.is_empty());
        let mut config = sim.solver.newton_config().clone();
        for (k, n) in [pieces, 1].into_iter().enumerate() {
            // Newton's own pieces (as after cuts): not the path's planned steps.
            config.initial_steps = n;
            let mut newton = NewtonSolver::new(config.clone());
            let state = &mut sim.solver.state;
            sim.solver
                .rve
                .set_path(state.f, Matrix3::identity(), 1.0)
                .unwrap();
            let report = newton
                .solve_path(&mut sim.solver.rve, state, 0.0, 1.0)
                .unwrap();
            assert_eq!(report.steps, if k == 0 { pieces } else { 1 });
        }
        assert_eq!(sim.solver.state.time, 4.0);
        let c = cells(&sim);
        let events: Vec<_> = c
            .adhesions
            .iter()
            .map(|fa| {
                let bound: Vec<u8> = fa.clusters.iter().map(|c| c.bound).collect();
                (fa.cell, fa.element, fa.spot, fa.shift, bound)
            })
            .collect();
        (
            events,
            c.counters,
            sim.solver.state.converged_steps,
            sim.stress().unwrap(),
        )
    };
    let whole = run(1);
    let cut = run(3);
    assert_eq!(cut.0, whole.0, "adhesions and bound integrins");
    assert_eq!(cut.1, whole.1, "event counters");
    assert_eq!(cut.2, whole.2, "event intervals");
    let diff = (cut.3 - whole.3).amax() / whole.3.amax();
    eprintln!("P: {:.3e} relative difference between 3 pieces and 1", diff);
    assert!(whole.3.amax() > 0.0 && diff < 1e-2, "{diff:.3e}");
}

/// Found through the FE² strip with cells (docs/FE2.md): in the step where a cell's 65 adhesions
/// form, the 40 µm RVE under a small lateral compression did not converge without cutting the
/// step (the line search let full Newton steps raise ‖r‖ 10⁴-fold, to 10⁵–10¹¹), and the cut
/// solves ended on another equilibrium, 10–15 % off in P. With the network solver's monotone line
/// search the step converges uncut at every F of the scan (cuts are turned off here, so a failure
/// is an error), and P is a smooth function of F across it: its second differences are a small
/// fraction of its first.
#[test]
fn the_step_where_adhesions_form_converges_uncut_and_smoothly_in_f() {
    let mut scene = Scene::preset("homeostasis").unwrap();
    scene.rve.edge_length = 40.0;
    scene.solver.min_step_fraction = 1.0;
    let net =
        homeostat::simulation::scene_network(&scene, std::path::Path::new("."), None).unwrap();
    let g = RveGeometry::from_network(&net);
    let mut m = RveMaterialPoint::new(Simulation::new(scene, &g).unwrap()).unwrap();
    m.do_step(&Matrix3::identity(), 0.0, 1.0).unwrap();
    let saved = m.snapshot();
    let p: Vec<Matrix3<f64>> = [-1.0e-3, -9e-4, -8e-4, -7e-4, -6e-4]
        .iter()
        .map(|&s| {
            m.restore(saved.as_ref()).unwrap();
            let f = Matrix3::from_diagonal(&Vector3::new(1.0 + s, 1.0, 1.0));
            m.do_step(&f, 1.0, 1.0)
                .unwrap_or_else(|e| panic!("F11 = 1 {s:+e}: {e}"));
            let formed = m
                .outputs()
                .into_iter()
                .find(|(n, _)| n == "cells.focal_adhesions")
                .unwrap()
                .1;
            assert_eq!(formed, 65.0, "the adhesions form in this step");
            m.stress_pk1()
        })
        .collect();
    for w in p.windows(3) {
        let second = (w[0] - 2.0 * w[1] + w[2]).amax();
        let first = (w[2] - w[0]).amax();
        assert!(
            first > 0.0 && second <= 0.05 * first,
            "P not smooth in F: second difference {second:.3e}, first {first:.3e}"
        );
    }
}

#[test]
fn disrupting_actomyosin_lets_every_adhesion_dissolve() {
    let g = network();
    let text = CELLS
        .replace(
            "contraction_speed = 0.2",
            "contraction_speed = 0.2\ndisrupt_time = 4.0",
        )
        .replace("duration = 6.0", "duration = 40.0");
    let mut s = Simulation::new(scene(&text), &g).unwrap();
    s.advance(4.0).unwrap();
    assert!(output(&s, "cells.focal_adhesions") > 0.0);
    let formed = output(&s, "cells.adhesions_formed");
    s.advance(36.0).unwrap();
    assert_eq!(
        output(&s, "cells.adhesions_formed"),
        formed,
        "no adhesion forms after the disruption"
    );
    assert_eq!(
        output(&s, "cells.focal_adhesions"),
        0.0,
        "every cluster dissolves at its off-rate"
    );
    assert_eq!(output(&s, "cells.tension"), 0.0);
}

#[test]
fn cells_need_the_drag_and_impossible_placements_are_refused_with_the_numbers() {
    let err = Scene::from_toml_str("[effects.cells]\ncount = 2\n", "x.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("effects.cells") && err.contains("effects.drag"),
        "{err}"
    );
    let s = scene("[effects.drag]\n[effects.cells]\ncount = 40\n");
    let err = Simulation::new(s, &network()).err().unwrap().to_string();
    assert!(err.contains("40 cells") && err.contains("30 µm"), "{err}");
    let err = Scene::from_toml_str(
        "[effects.drag]\n[effects.cells]\ncount = 2\ndensity = 1e6\n",
        "x.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("effects.cells.density"), "{err}");
}

/// The E6 profile (docs/VALIDATION.md) measures what it says: the cells' centres are the
/// effect's points, an affinely deformed RVE has no fluctuation, and every shell's count and
/// mean |u| equal a brute-force recomputation over the 27 periodic images of the cell.
#[test]
fn the_displacement_profile_bins_the_fiber_nodes_around_the_pulling_cell() {
    use homeostat::study::displacement::{cell_centres, displacement_profile, fiber_displacements};
    let g = network();
    let mut sim = Simulation::new(scene(CELLS), &g).unwrap();
    let rve = &sim.solver.rve;
    assert_eq!(
        cell_centres(rve, &sim.solver.state),
        vec![Vector3::new(4.0, 20.0, 20.0)]
    );
    // An affine state: F applied to every reference position.
    let mut affine = sim.solver.state.clone();
    affine.f = Matrix3::new(1.02, 0.01, 0.0, 0.0, 0.99, 0.0, 0.0, 0.0, 1.0);
    for (x, x0) in affine
        .nodes
        .positions
        .iter_mut()
        .zip(&rve.model.reference_positions)
    {
        *x = affine.f * x0;
    }
    let (_, w) = fiber_displacements(rve, &affine);
    assert_eq!(w.len(), rve.model.num_fiber_nodes);
    assert!(w.iter().all(|w| w.norm() < 1e-12));

    sim.advance(5.0).unwrap();
    let (rve, state) = (&sim.solver.rve, &sim.solver.state);
    let bins = displacement_profile(rve, state, 2.5).unwrap();
    let centre = state.nodes.positions[rve.num_nodes() - 1];
    assert_eq!(cell_centres(rve, state), vec![centre]);
    let l = rve.model.box_lengths;
    let mut count = vec![0usize; bins.len()];
    let mut sum = vec![0.0; bins.len()];
    for i in 0..rve.model.num_fiber_nodes {
        let x0 = rve.model.reference_positions[i];
        let mut r = f64::INFINITY;
        for a in -1..=1 {
            for b in -1..=1 {
                for c in -1..=1 {
                    let image =
                        centre + Vector3::new(a as f64 * l.x, b as f64 * l.y, c as f64 * l.z);
                    // Reference positions of interior nodes may lie outside the box: wrap first.
                    let x = x0.zip_map(&l, |v, l| v - (v / l).floor() * l);
                    r = r.min((x - image).norm());
                }
            }
        }
        let k = (r / 2.5) as usize;
        count[k] += 1;
        sum[k] += (state.nodes.positions[i] - x0).norm();
    }
    assert!(bins.iter().map(|b| b.nodes).sum::<usize>() == rve.model.num_fiber_nodes);
    let moved = bins.iter().filter(|b| b.nodes > 0 && b.mean > 1e-3).count();
    assert!(moved > 3, "the cell's pull moves the fibers: {bins:?}");
    for (k, b) in bins.iter().enumerate() {
        assert_eq!(b.nodes, count[k], "shell {k}");
        if count[k] > 0 {
            assert!((b.mean - sum[k] / count[k] as f64).abs() <= 1e-12 * (1.0 + b.mean));
        }
    }
}
