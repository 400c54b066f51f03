//! Reused factorisations (`solver.factorization_reuse`, [`ReuseConfig`], and the near-converged
//! iterations of [`NewtonConfig::keep_factorization_below`]) against the plain Newton–Raphson
//! with a factorisation per iteration: the same states and stresses to within the Newton
//! tolerance, the same consistent tangent, fewer factorisations, and a solve that depends only
//! on the state it starts from (so a rolled-back step repeats bit for bit).

use nalgebra::{Matrix3, Vector3};

use homeostat::beam::BeamSection;
use homeostat::control::RveSolver;
use homeostat::effects::{drag, Effects};
use homeostat::linear_solver::ReuseConfig;
use homeostat::model::{self, Discretisation, RveGeometry};
use homeostat::newton::NewtonConfig;
use homeostat::rve::Rve;

fn network() -> RveGeometry {
    model::random_geometry(60, Vector3::new(18.0, 18.0, 18.0), 3, 5)
}

/// The network solver with the budget rule `reuse` (None: off) and without the near-converged
/// reuse: reuse only where the budget asks.
fn config(reuse: Option<f64>) -> NewtonConfig {
    config_keeping(reuse, 0.0)
}

fn config_keeping(reuse: Option<f64>, keep_below: f64) -> NewtonConfig {
    let mut c = NewtonConfig {
        log_iterations: false,
        keep_factorization_below: keep_below,
        ..NewtonConfig::network()
    };
    c.linear_solver.reuse = reuse.map(|budget| ReuseConfig {
        budget,
        ..ReuseConfig::default()
    });
    c
}

fn solver(g: &RveGeometry, effects: Effects, config: NewtonConfig) -> RveSolver {
    let rve = Rve::new(
        g,
        BeamSection::collagen(),
        Discretisation::default(),
        effects,
        0,
    )
    .unwrap();
    RveSolver::new(rve, config)
}

fn water() -> Effects {
    drag::background(drag::WATER_VISCOSITY).unwrap()
}

fn stretch(e33: f64) -> Matrix3<f64> {
    let mut f = Matrix3::identity();
    f[(2, 2)] = 1.0 + e33;
    f
}

fn rel(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    (a - b).amax() / b.amax().max(a.amax())
}

fn largest_position_difference(a: &RveSolver, b: &RveSolver) -> f64 {
    a.state
        .nodes
        .positions
        .iter()
        .zip(&b.state.nodes.positions)
        .map(|(p, q)| (p - q).norm())
        .fold(0.0, f64::max)
}

/// A ramp to 1.6 % in four communication steps of four internal steps each, then a hold: each
/// call is one solve whose later iterations and steps may reuse a factorisation.
const PROTOCOL: [(f64, f64); 5] = [
    (0.004, 4.0),
    (0.008, 4.0),
    (0.012, 4.0),
    (0.016, 4.0),
    (0.016, 4.0),
];

#[test]
fn reused_factorisations_change_no_result_beyond_the_newton_tolerance() {
    same_results_fewer_factorisations(config(Some(1.0)));
}

#[test]
fn near_converged_iterations_keeping_the_factorisation_change_no_result_beyond_the_newton_tolerance(
) {
    let keeping = NewtonConfig::network();
    assert!(
        keeping.keep_factorization_below > 0.0,
        "the network solver's default keeps factorisations near convergence"
    );
    same_results_fewer_factorisations(config_keeping(None, keeping.keep_factorization_below));
}

/// `config` against a factorisation at every Newton iteration along [`PROTOCOL`].
fn same_results_fewer_factorisations(config_reusing: NewtonConfig) {
    let g = network();
    let mut plain = solver(&g, water(), config(None));
    let mut reuse = solver(&g, water(), config_reusing);
    let (mut iterations, mut fact_plain, mut fact_reuse, mut reused) = (0, 0, 0, 0);
    for (k, &(e, duration)) in PROTOCOL.iter().enumerate() {
        let a = plain.advance(&stretch(e), duration, 1.0).unwrap().newton;
        let b = reuse.advance(&stretch(e), duration, 1.0).unwrap().newton;
        iterations += a.iterations;
        fact_plain += a.factorizations;
        fact_reuse += b.factorizations;
        reused += b.reused_factorizations;
        assert_eq!(a.reused_factorizations, 0);
        let (pa, pb) = (plain.stress().unwrap(), reuse.stress().unwrap());
        // Both solves stop at ‖r‖ ≤ 1e-8 pN; the states they stop at differ by ‖K⁻¹‖·1e-8.
        assert!(rel(&pa, &pb) < 1e-7, "call {k}: P {pa} vs {pb}");
        let dx = largest_position_difference(&plain, &reuse);
        assert!(dx < 1e-7, "call {k}: positions differ by {dx:e} µm");
    }
    assert_eq!(
        fact_plain, iterations,
        "the plain solver factorises every iteration"
    );
    assert!(reused > 0, "no Newton iteration reused a factorisation");
    assert!(
        fact_reuse < fact_plain,
        "reuse saved no factorisation: {fact_reuse} vs {fact_plain}"
    );
    // The consistent tangent is solved with a fresh factorisation whatever the Newton
    // iterations did, so it is that of the plain solver at (almost) the same state.
    let (ta, tb) = (plain.tangent().unwrap(), reuse.tangent().unwrap());
    let d = (ta - tb).amax() / ta.amax();
    assert!(
        d < 1e-6,
        "tangents differ by {d:.3e} (relative to the largest entry)"
    );
}

#[test]
fn a_solve_with_reuse_depends_only_on_the_state_it_starts_from() {
    depends_only_on_its_start(&|| config(Some(1.0)));
    // The network solver's default: near-converged iterations keep the step's factorisation.
    depends_only_on_its_start(&|| NewtonConfig {
        log_iterations: false,
        ..NewtonConfig::network()
    });
}

fn depends_only_on_its_start(config: &dyn Fn() -> NewtonConfig) {
    let g = network();
    let mut s = solver(&g, water(), config());
    s.advance(&stretch(0.004), 4.0, 1.0).unwrap();
    let saved = s.state.clone();
    let first = s.advance(&stretch(0.008), 4.0, 1.0).unwrap().newton;
    let (state, p) = (s.state.clone(), s.stress().unwrap());
    // Roll back and repeat: the factorisation held from the first attempt is not used.
    s.state = saved.clone();
    let again = s.advance(&stretch(0.008), 4.0, 1.0).unwrap().newton;
    assert_eq!(s.state.nodes, state.nodes);
    assert_eq!(s.stress().unwrap(), p);
    assert_eq!(
        (first.iterations, first.factorizations),
        (again.iterations, again.factorizations)
    );
    // A second solver given the saved state gives the same bits.
    let mut t = solver(&g, water(), config());
    t.state = saved;
    t.advance(&stretch(0.008), 4.0, 1.0).unwrap();
    assert_eq!(t.state.nodes, state.nodes);
}

fn across_steps(budget: f64) -> NewtonConfig {
    let mut c = config(Some(budget));
    if let Some(r) = c.linear_solver.reuse.as_mut() {
        r.across_solves = true;
    }
    c
}

/// Internal steps of 1 s each, as the pipeline takes them: one solve per step.
fn one_solve_per_second(s: &mut RveSolver, e: f64, duration: f64) -> (usize, usize) {
    let (mut iterations, mut factorizations) = (0, 0);
    let start = s.state.f[(2, 2)] - 1.0;
    let n = duration as usize;
    for k in 1..=n {
        let ek = start + (e - start) * k as f64 / n as f64;
        let r = s.advance(&stretch(ek), 1.0, 1.0).unwrap().newton;
        iterations += r.iterations;
        factorizations += r.factorizations;
    }
    (iterations, factorizations)
}

#[test]
fn a_factorisation_kept_across_steps_changes_no_result_beyond_the_newton_tolerance() {
    let g = network();
    let mut plain = solver(&g, water(), config(None));
    let mut per_step = solver(&g, water(), config(Some(1.0)));
    let mut across = solver(&g, water(), across_steps(1.0));
    let (mut fact_per_step, mut fact_across) = (0, 0);
    for (k, &(e, duration)) in PROTOCOL.iter().enumerate() {
        one_solve_per_second(&mut plain, e, duration);
        fact_per_step += one_solve_per_second(&mut per_step, e, duration).1;
        fact_across += one_solve_per_second(&mut across, e, duration).1;
        let (pa, pb) = (plain.stress().unwrap(), across.stress().unwrap());
        assert!(rel(&pa, &pb) < 1e-7, "call {k}: P {pa} vs {pb}");
        let dx = largest_position_difference(&plain, &across);
        assert!(dx < 1e-7, "call {k}: positions differ by {dx:e} µm");
    }
    // Per-step reuse factorises at least once in each of the 20 steps; kept across steps, the
    // first iteration of a step can use the last step's factorisation.
    assert!(fact_per_step >= 20);
    assert!(
        fact_across < fact_per_step,
        "keeping the factorisation across steps saved none: {fact_across} vs {fact_per_step}"
    );
    let (ta, tb) = (plain.tangent().unwrap(), across.tangent().unwrap());
    let d = (ta - tb).amax() / ta.amax();
    assert!(d < 1e-6, "tangents differ by {d:.3e}");
}

#[test]
fn a_step_from_a_restored_state_does_not_use_the_factorisation_of_another_state() {
    let g = network();
    let mut s = solver(&g, water(), across_steps(1.0));
    one_solve_per_second(&mut s, 0.004, 4.0);
    let saved = s.state.clone();
    s.advance(&stretch(0.005), 1.0, 1.0).unwrap();
    s.advance(&stretch(0.006), 1.0, 1.0).unwrap();
    // Rolled back to `saved`, which is not where the last solve ended: the step factorises
    // afresh, so it gives the bits of a new solver started from `saved`.
    s.state = saved.clone();
    let again = s.advance(&stretch(0.005), 1.0, 1.0).unwrap().newton;
    let mut t = solver(&g, water(), across_steps(1.0));
    t.state = saved;
    let fresh = t.advance(&stretch(0.005), 1.0, 1.0).unwrap().newton;
    assert_eq!(s.state.nodes, t.state.nodes);
    assert_eq!(s.stress().unwrap(), t.stress().unwrap());
    assert_eq!(
        (again.iterations, again.factorizations),
        (fresh.iterations, fresh.factorizations)
    );
    assert!(fresh.factorizations >= 1);
}

/// The condition estimate (the singularity test of `min_rcond`, about five triangular solves)
/// runs on the first factorisation of each Newton step only; the later iterations factorise
/// without it, and the macroscopic tangent's factorisation runs it again.
#[test]
fn the_condition_estimate_runs_once_per_step_and_for_the_tangent() {
    let g = network();
    let mut s = solver(&g, water(), config(None));
    let before = s.linear_solver_counters();
    let mut steps = 0;
    let mut iterations = 0;
    for k in 1..=4 {
        let r = s
            .advance(&stretch(0.002 * k as f64), 1.0, 1.0)
            .unwrap()
            .newton;
        steps += r.steps;
        iterations += r.iterations;
    }
    let after = s.linear_solver_counters();
    assert_eq!(after.factor_count - before.factor_count, iterations);
    assert!(
        iterations > steps,
        "each step took one iteration: nothing tested"
    );
    assert_eq!(
        after.condition_estimates - before.condition_estimates,
        steps
    );
    s.tangent().unwrap();
    assert_eq!(
        s.linear_solver_counters().condition_estimates,
        after.condition_estimates + 1
    );
}

/// A sudden 10 % stretch with 10 % shear of the small network in one step line-searches
/// (α = 1/4, 1/2 in several iterations): with the near-converged rule the solve ends where a
/// factorisation per iteration does, with fewer factorisations, and its iteration log says
/// which iterations factorised (as many as the report counts).
#[test]
fn a_line_searched_step_keeping_factorisations_ends_where_the_plain_solver_does() {
    let g = network();
    let mut f = stretch(0.1);
    f[(0, 1)] = 0.1;
    let run = |keep_below: f64| {
        let mut c = config_keeping(None, keep_below);
        c.log_iterations = true;
        let mut s = solver(&g, Effects::default(), c);
        let r = s.advance(&f, 1.0, 1.0).unwrap().newton;
        (s, r)
    };
    let (plain, a) = run(0.0);
    let (keeping, b) = run(NewtonConfig::network().keep_factorization_below);
    assert!(
        b.log.iter().any(|i| i.alpha < 1.0),
        "no line search: {:?}",
        b.log
    );
    for r in [&a, &b] {
        let logged = r.log.iter().filter(|i| i.factorized).count();
        assert_eq!(logged, r.factorizations, "{:?}", r.log);
    }
    assert_eq!(a.factorizations, a.iterations);
    assert!(
        b.factorizations < a.factorizations,
        "{} vs {}",
        b.factorizations,
        a.factorizations
    );
    let (pa, pb) = (plain.stress().unwrap(), keeping.stress().unwrap());
    assert!(rel(&pa, &pb) < 1e-7, "P {pa} vs {pb}");
    let dx = largest_position_difference(&plain, &keeping);
    assert!(dx < 1e-7, "positions differ by {dx:e} µm");
}
