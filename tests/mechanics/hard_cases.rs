//! Hard cases that must stay numerically stable: each reaches a finite, physically sensible
//! stress with no NaN (using step cutting where needed).

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use homeostat::beam::BeamSection;
use homeostat::control::RveSolver;
use homeostat::effects::{drag, Effects};
use homeostat::model::{self, Discretisation, RveGeometry};
use homeostat::newton::NewtonConfig;
use homeostat::rve::Rve;

fn solver(geometry: &RveGeometry, effects: Effects) -> RveSolver {
    let rve = Rve::new(
        geometry,
        BeamSection::collagen(),
        Discretisation::default(),
        effects,
        0,
    )
    .unwrap();
    RveSolver::new(
        rve,
        NewtonConfig {
            log_iterations: false,
            ..NewtonConfig::default()
        },
    )
}

fn network() -> RveGeometry {
    model::random_geometry(40, Vector3::new(15.0, 15.0, 15.0), 3, 11)
}

fn finite(m: &Matrix3<f64>) -> bool {
    m.iter().all(|v| v.is_finite())
}

fn state_finite(s: &RveSolver) -> bool {
    s.state
        .nodes
        .positions
        .iter()
        .all(|x| x.iter().all(|v| v.is_finite()))
        && s.state
            .nodes
            .triads
            .iter()
            .all(|q| q.coords.iter().all(|v| v.is_finite()))
}

#[test]
fn simple_shear_50_percent() {
    let mut s = solver(&network(), Effects::new());
    let f = Matrix3::new(1.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    s.deform_to(&f, 10).unwrap();
    let p = s.stress().unwrap();
    assert!(finite(&p) && state_finite(&s));
    assert!(p[(0, 2)] > 0.0, "shear stress must follow the shear: {p}");
    let sigma = s.cauchy().unwrap();
    assert!(
        (sigma - sigma.transpose()).amax() < 1e-6 * sigma.amax(),
        "{sigma}"
    );
}

#[test]
fn uniaxial_compression_30_percent_past_buckling() {
    let mut s = solver(&network(), Effects::new());
    let mut p_prev = 0.0;
    for k in 1..=6 {
        let mut f = Matrix3::identity();
        f[(2, 2)] = 1.0 - 0.05 * k as f64;
        s.deform_to(&f, 2).unwrap();
        let p = s.stress().unwrap();
        assert!(finite(&p) && state_finite(&s));
        assert!(
            p[(2, 2)] < 0.0,
            "compression must give negative P33 at step {k}: {p}"
        );
        p_prev = p[(2, 2)];
    }
    assert!(p_prev < 0.0);
}

#[test]
fn uniaxial_stretch_100_percent() {
    let mut s = solver(&network(), Effects::new());
    let mut f = Matrix3::identity();
    f[(2, 2)] = 2.0;
    s.deform_to(&f, 10).unwrap();
    let p = s.stress().unwrap();
    assert!(finite(&p) && state_finite(&s));
    assert!(p[(2, 2)] > 0.0 && p[(2, 2)] > p[(0, 0)].abs(), "{p}");
}

#[test]
fn rotation_of_170_degrees_composed_with_stretch() {
    let g = network();
    let u = Matrix3::new(1.1, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.95);
    let mut s0 = solver(&g, Effects::new());
    s0.deform_to(&u, 2).unwrap();
    let pu = s0.stress().unwrap();
    let axis = Unit::new_normalize(Vector3::new(0.3, -1.0, 0.4));
    let q = Rotation3::from_axis_angle(&axis, 170f64.to_radians()).into_inner();
    // Straight to Q·U in one request: the step cutting must find its way.
    let mut s = solver(&g, Effects::new());
    s.deform_to(&(q * u), 1).unwrap();
    let p = s.stress().unwrap();
    assert!(finite(&p) && state_finite(&s));
    assert!(
        (p - q * pu).amax() < 1e-7 * pu.amax(),
        "P(QU) = {p} vs Q P(U) = {}",
        q * pu
    );
}

#[test]
fn floppy_chain_and_dangling_fiber_in_dynamic_mode() {
    let mut g = network();
    // A valency-2 chain: a new node between two existing nodes; and a dangling fiber.
    let (a, b) = (0usize, 1usize);
    let mid = g.nodes.len();
    g.nodes
        .push((g.nodes[a] + g.nodes[b]) * 0.5 + Vector3::new(0.2, 0.1, 0.0));
    g.fibers.push((a, mid, [0, 0, 0]));
    g.fibers.push((mid, b, [0, 0, 0]));
    let dangling = g.nodes.len();
    g.nodes.push(g.nodes[2] + Vector3::new(1.5, 0.5, 0.25));
    g.fibers.push((2, dangling, [0, 0, 0]));
    let mut s = solver(&g, drag::background(6.9e-4).unwrap());
    let mut f = Matrix3::identity();
    f[(0, 0)] = 1.1;
    f[(0, 1)] = 0.1;
    s.advance(&f, 1.0, 0.1).unwrap();
    s.advance(&f, 1.0, 0.25).unwrap();
    let p = s.stress().unwrap();
    assert!(finite(&p) && state_finite(&s));
    assert!(p[(0, 0)] > 0.0, "{p}");
}

#[test]
fn fibers_crossing_two_and_three_periodic_faces() {
    let l = 6.0;
    let g = RveGeometry {
        box_lengths: Vector3::new(l, l, l),
        nodes: vec![
            Vector3::new(5.5, 5.5, 5.5),
            Vector3::new(0.5, 0.5, 3.0),
            Vector3::new(3.0, 3.0, 0.7),
        ],
        fibers: vec![
            (0, 1, [1, 1, 0]), // crosses the x and y faces
            (0, 2, [1, 1, 1]), // crosses three faces
            (1, 2, [0, 0, 0]),
            (1, 0, [0, 0, -1]),
            (2, 0, [0, -1, 0]),
            (1, 2, [-1, 0, 1]),
        ],
    };
    let mut s = solver(&g, Effects::new());
    let f = Matrix3::new(1.05, 0.1, 0.0, 0.0, 0.98, 0.05, 0.02, 0.0, 1.03);
    s.deform_to(&f, 4).unwrap();
    let p = s.stress().unwrap();
    assert!(finite(&p) && state_finite(&s));
    let sigma = s.cauchy().unwrap();
    assert!(
        (sigma - sigma.transpose()).amax() < 1e-7 * sigma.amax(),
        "{sigma}"
    );
}

#[test]
fn fibers_of_10_nm_next_to_fibers_of_50_um() {
    let l = 50.0;
    let g = RveGeometry {
        box_lengths: Vector3::new(l, l, l),
        nodes: vec![
            Vector3::new(10.0, 10.0, 10.0),
            Vector3::new(10.01, 10.0, 10.0),
            Vector3::new(30.0, 35.0, 20.0),
        ],
        fibers: vec![
            (0, 1, [0, 0, 0]), // 0.01 µm
            (0, 0, [1, 0, 0]), // 50 µm, to its own image
            (1, 1, [0, 1, 0]),
            (0, 0, [0, 0, 1]),
            (1, 2, [0, 0, 0]),
            (2, 0, [0, 0, 1]),
            (2, 1, [1, 0, 0]),
        ],
    };
    let mut s = solver(&g, Effects::new());
    let f = Matrix3::new(1.2, 0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.9);
    s.deform_to(&f, 4).unwrap();
    let p = s.stress().unwrap();
    assert!(finite(&p) && state_finite(&s));
    assert!(p[(0, 0)] > 0.0, "{p}");
}

/// A discretisation far beyond any machine is refused before anything is allocated, naming the
/// parameter and the size (it aborted the process: "memory allocation of 440354406719232 bytes
/// failed").
#[test]
fn an_oversized_discretisation_is_refused_naming_elements_per_fiber() {
    let g = model::random_geometry(40, Vector3::new(12.0, 12.0, 12.0), 3, 2);
    for elements_per_fiber in [100_000, 2_147_483_647] {
        let disc = Discretisation {
            elements_per_fiber,
            ..Discretisation::default()
        };
        let t = std::time::Instant::now();
        let err = Rve::new(&g, BeamSection::collagen(), disc, Effects::new(), 0)
            .err()
            .expect("refused")
            .to_string();
        assert!(t.elapsed().as_secs_f64() < 1.0);
        assert!(
            err.contains(&format!("elements_per_fiber = {elements_per_fiber}"))
                && err.contains("beam nodes"),
            "{err}"
        );
    }
    // An empty network is refused with a message, not a panic.
    let empty = RveGeometry {
        box_lengths: g.box_lengths,
        nodes: vec![],
        fibers: vec![],
    };
    let err = Rve::new(
        &empty,
        BeamSection::collagen(),
        Discretisation::default(),
        Effects::new(),
        0,
    )
    .err()
    .expect("refused")
    .to_string();
    assert!(err.contains("0 nodes and 0 fibers"), "{err}");
    // A fine but reasonable discretisation still builds.
    let disc = Discretisation {
        elements_per_fiber: 8,
        ..Discretisation::default()
    };
    assert!(Rve::new(&g, BeamSection::collagen(), disc, Effects::new(), 0).is_ok());
}

/// A deformation gradient with absurd principal stretches (F₁₃ = 1e160 has det F = 1) is refused
/// at once, naming the stretches, with the state untouched (the step ran for minutes).
#[test]
fn absurd_stretches_are_refused_at_once_with_the_state_intact() {
    let g = model::random_geometry(30, Vector3::new(10.0, 10.0, 10.0), 3, 4);
    let mut s = solver(&g, drag::background(drag::WATER_VISCOSITY).unwrap());
    let before = s.state.clone();
    for f in [
        Matrix3::new(1.0, 0.0, 1e160, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        Matrix3::from_diagonal(&Vector3::new(200.0, 1.0, 1.0 / 200.0)),
    ] {
        let t = std::time::Instant::now();
        let err = s.advance(&f, 1.0, 1.0).unwrap_err().to_string();
        assert!(t.elapsed().as_secs_f64() < 1.0);
        assert!(err.contains("principal stretch"), "{err}");
        assert!(!err.contains("NaN"), "{err}");
        assert_eq!(s.state.nodes.positions, before.nodes.positions);
        assert_eq!(s.state.f, before.f);
    }
    // 10 % stretch is fine.
    let f = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 1.1));
    s.advance(&f, 1.0, 1.0).unwrap();
}

/// A cantilever under a tip load whose residual can be poisoned: within each step attempt, from
/// its evaluation `from` on, it is NaN (`Poison::NaN`) or 10²⁰ times too large
/// (`Poison::Diverge`: the iterates of every attempt blow up). Counts evaluations.
mod poisoned {
    use homeostat::assembly::BlockPattern;
    use homeostat::beam::{BeamSection, Interpolation};
    use homeostat::newton::{NonlinearProblem, ProblemError};
    use homeostat::structure::{BeamState, BeamStructure, StructureBuilder};
    use nalgebra::Vector3;

    #[derive(Clone, Copy, PartialEq)]
    pub enum Poison {
        NaN,
        Diverge,
    }

    pub struct Poisoned {
        pub inner: BeamStructure,
        pub poison: Poison,
        pub from: usize,
        pub evaluations: usize,
        in_attempt: usize,
    }

    pub fn cantilever(poison: Poison, from: usize) -> Poisoned {
        let mut b = StructureBuilder::new();
        let sec = b.add_section(BeamSection::collagen());
        let nodes = b.add_straight_beam(
            Vector3::zeros(),
            Vector3::new(5.0, 0.0, 0.0),
            4,
            Interpolation::Quadratic,
            sec,
        );
        b.clamp(nodes[0]);
        b.load(
            *nodes.last().unwrap(),
            Vector3::new(0.0, 5.0, 0.0),
            Vector3::zeros(),
        );
        Poisoned {
            inner: b.build().unwrap(),
            poison,
            from,
            evaluations: 0,
            in_attempt: 0,
        }
    }

    impl NonlinearProblem for Poisoned {
        type State = BeamState;
        fn pattern(&self) -> &BlockPattern {
            self.inner.pattern()
        }
        fn begin_step(&mut self, state: &mut BeamState, lambda0: f64, lambda1: f64) {
            self.in_attempt = 0;
            self.inner.begin_step(state, lambda0, lambda1)
        }
        fn evaluate(
            &mut self,
            state: &BeamState,
            lambda: f64,
            residual: &mut [f64],
            tangent: Option<&mut [f64]>,
        ) -> Result<f64, ProblemError> {
            let e = self.inner.evaluate(state, lambda, residual, tangent)?;
            self.evaluations += 1;
            self.in_attempt += 1;
            if self.in_attempt > self.from {
                match self.poison {
                    Poison::NaN => residual[residual.len() - 1] = f64::NAN,
                    Poison::Diverge => residual.iter_mut().for_each(|r| *r *= 1e20),
                }
            }
            Ok(e)
        }
        fn apply_increment(&self, state: &mut BeamState, du: &[f64]) {
            self.inner.apply_increment(state, du)
        }
    }
}

/// Newton gives up on a non-finite or diverging iterate at once: no linear solve after a NaN
/// residual, and no second solve after an iterate whose residual is 10⁹ times the step's start;
/// the step is then cut (min_step_fraction 1e-6 allows 20 cuts) and each attempt fails the same
/// way, so the solve ends after one solve per attempt at most (never max_iterations = 25), with
/// the state at the last converged point.
#[test]
fn newton_gives_up_at_once_on_non_finite_or_diverging_iterates() {
    use homeostat::newton::{NewtonError, NewtonSolver};
    use poisoned::{cantilever, Poison};
    // `from`: the evaluations of an attempt left clean. Each attempt starts with a residual-only
    // evaluation (a start already in equilibrium costs no tangent), then the first iterate's
    // residual and tangent; the Diverge case poisons the line search's first trial after one
    // solve.
    for (poison, from, reason) in [
        (Poison::NaN, 0, "non-finite residual"),
        (Poison::Diverge, 2, "residual diverged"),
    ] {
        let mut p = cantilever(poison, from);
        let mut state = p.inner.initial_state();
        let before = state.clone();
        let mut solver = NewtonSolver::new(NewtonConfig::default());
        let err = solver.solve_path(&mut p, &mut state, 0.0, 1.0).unwrap_err();
        let NewtonError::NotConverged {
            reason: r, report, ..
        } = err
        else {
            panic!("expected NotConverged")
        };
        assert!(r.contains(reason), "{r}");
        let attempts = report.step_cuts;
        assert!((19..=21).contains(&attempts), "{attempts} attempts");
        let solves_per_attempt = if poison == Poison::NaN { 0 } else { 1 };
        assert_eq!(
            report.iterations,
            solves_per_attempt * attempts,
            "{report:?}"
        );
        if poison == Poison::NaN {
            assert_eq!(p.evaluations, attempts, "one evaluation per attempt");
        }
        assert_eq!(
            state.positions, before.positions,
            "state at the last converged point"
        );
    }
}

/// The RVE with a round-off floor on its residual, as round-off makes one: each position is
/// evaluated off by a deterministic pseudo-random amount in [−a, a] µm drawn from the bits of
/// the state (positions are known to about 10⁻¹⁶ of their size), so the residual carries a
/// term K·δ that no Newton step removes: ‖r‖ stops falling (above tol_r in the stiff
/// directions of short fibers, as at 1.16·10⁶ DOFs where the RVE's own floor is ‖r‖ ≈
/// 5·10⁻⁷ pN), a step at the floor raises or lowers it at random, and the Newton correction
/// there is of the size of δ.
mod floored {
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use homeostat::assembly::BlockPattern;
    use homeostat::linear_solver::LinearSolver;
    use homeostat::newton::{NonlinearProblem, ProblemError};
    use homeostat::rve::Rve;
    use homeostat::state::RveState;

    pub struct Floored {
        pub rve: Rve,
        /// a (µm).
        pub amplitude: f64,
    }

    impl NonlinearProblem for Floored {
        type State = RveState;
        fn pattern(&self) -> &BlockPattern {
            NonlinearProblem::pattern(&self.rve)
        }
        fn begin_step(&mut self, state: &mut RveState, lambda0: f64, lambda1: f64) {
            self.rve.begin_step(state, lambda0, lambda1)
        }
        fn end_step(
            &mut self,
            state: &mut RveState,
            linear: &mut LinearSolver,
        ) -> Result<(), ProblemError> {
            self.rve.end_step(state, linear)
        }
        fn evaluate(
            &mut self,
            state: &RveState,
            lambda: f64,
            residual: &mut [f64],
            tangent: Option<&mut [f64]>,
        ) -> Result<f64, ProblemError> {
            // Drawn from the state's own hash, so the same state is always off by the same δ.
            let seed = self
                .rve
                .fingerprint(state)
                .expect("the RVE fingerprints its states");
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut off = state.clone();
            for v in off.nodes.positions.iter_mut().flat_map(|x| x.iter_mut()) {
                *v += rng.random_range(-self.amplitude..=self.amplitude);
            }
            self.rve.evaluate(&off, lambda, residual, tangent)
        }
        fn apply_increment(&self, state: &mut RveState, du: &[f64]) {
            self.rve.apply_increment(state, du)
        }
    }
}

/// At a round-off floor above the residual tolerance, Newton stops once its correction is below
/// the increment tolerance instead of line-searching through the noise (measured at 245 µm,
/// where the floor is 50 times tol_r: seven more iterations per step, each with its tangent,
/// for nothing). Reference: the same step without the floor (the same iterations to within
/// one, the same positions to 10⁻⁹ µm).
#[test]
fn newton_stops_at_a_round_off_floor_above_the_residual_tolerance() {
    use homeostat::newton::NewtonSolver;
    let g = model::random_geometry(60, Vector3::new(18.0, 18.0, 18.0), 3, 5);
    let mut f = Matrix3::identity();
    f[(2, 2)] = 1.004;
    let solve = |amplitude: f64| {
        let rve = Rve::new(
            &g,
            BeamSection::collagen(),
            Discretisation::default(),
            drag::background(drag::WATER_VISCOSITY).unwrap(),
            0,
        )
        .unwrap();
        let mut p = floored::Floored { rve, amplitude };
        let mut state = p.rve.reference_state();
        p.rve.set_path(state.f, f, 1.0).unwrap();
        let mut solver = NewtonSolver::new(NewtonConfig::network());
        solver.prepare(&p).unwrap();
        let report = solver.solve_path(&mut p, &mut state, 0.0, 1.0).unwrap();
        (report, state)
    };
    let (clean, x_clean) = solve(0.0);
    let (noisy, x_noisy) = solve(1e-12); // µm: the floor lands at ‖r‖ ≈ 10⁻⁶ pN
    assert!(
        noisy.final_residual_norm > 10.0 * NewtonConfig::network().residual_abs,
        "the floor ({:.3e}) lies below the tolerance: the case tests nothing",
        noisy.final_residual_norm
    );
    assert_eq!(
        noisy.line_search_evaluations, 0,
        "line searches through round-off: {:?}",
        noisy.log
    );
    assert!(
        noisy.iterations <= clean.iterations + 1,
        "{} iterations at the floor against {} without it",
        noisy.iterations,
        clean.iterations
    );
    let d = x_noisy
        .nodes
        .positions
        .iter()
        .zip(&x_clean.nodes.positions)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f64::max);
    assert!(d < 1e-9, "positions differ by {d:.3e} µm");
}

/// A solve whose cancellation flag is set stops at the next iteration without cutting, with
/// the state at the last converged point (Ctrl-C inside a long step).
#[test]
fn a_cancelled_newton_solve_stops_at_the_next_iteration() {
    use homeostat::newton::{NewtonError, NewtonSolver, CANCELLED};
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;
    let mut p = poisoned::cantilever(poisoned::Poison::NaN, usize::MAX); // never poisoned
    let mut state = p.inner.initial_state();
    let before = state.clone();
    let flag = Arc::new(AtomicBool::new(true));
    let mut solver = NewtonSolver::new(NewtonConfig {
        cancel: Some(flag.clone()),
        initial_steps: 4,
        ..NewtonConfig::default()
    });
    let err = solver.solve_path(&mut p, &mut state, 0.0, 1.0).unwrap_err();
    let NewtonError::NotConverged {
        reason,
        report,
        lambda_reached,
        ..
    } = err
    else {
        panic!("expected NotConverged")
    };
    assert_eq!(reason, CANCELLED);
    assert_eq!(
        (report.iterations, report.steps, lambda_reached),
        (0, 0, 0.0)
    );
    assert_eq!(p.evaluations, 0, "stopped before the first evaluation");
    assert_eq!(state.positions, before.positions);
    // Unset, the same solve converges (the flag is the only difference).
    flag.store(false, std::sync::atomic::Ordering::Relaxed);
    solver.solve_path(&mut p, &mut state, 0.0, 1.0).unwrap();
}

/// Issue #12, item 6 (an independent check found 50 % simple shear of a small generic network
/// converging in one load step but stopping at λ ≈ 10⁻⁴ with 5–20): the same F must be reached
/// whatever the number of load steps, and to the same equilibrium. Three random generic networks
/// with the network solver (LDLᵀ + GMRES, damped, monotone line search), 1, 5 and 20 load steps:
/// all converge, and P agrees to 10⁻⁸ of max |P| (measured: 10 digits; with the default LU solver
/// too, at 2–4× the iterations).
#[test]
fn simple_shear_50_percent_reaches_one_equilibrium_whatever_the_number_of_load_steps() {
    let f = Matrix3::new(1.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    for seed in [1u64, 2, 3] {
        let g = model::random_geometry(40, Vector3::new(15.0, 15.0, 15.0), 3, seed);
        let mut reference: Option<Matrix3<f64>> = None;
        for steps in [1usize, 5, 20] {
            let mut s = solver(&g, Effects::new());
            *s.newton_config() = NewtonConfig {
                log_iterations: false,
                ..NewtonConfig::network()
            };
            s.deform_to(&f, steps)
                .unwrap_or_else(|e| panic!("seed {seed}, {steps} load steps: {e}"));
            let p = s.stress().unwrap();
            assert!(finite(&p) && state_finite(&s) && p[(0, 2)] > 0.0, "{p}");
            match &reference {
                None => reference = Some(p),
                Some(r) => assert!(
                    (p - r).amax() <= 1e-8 * r.amax(),
                    "seed {seed}: {steps} load steps end at another P: {p} vs {r}"
                ),
            }
        }
    }
}
