//! Verification of the beam mechanics against independent references (analytical solutions
//! and published values). See `src/verification.rs` for the problem definitions.

use std::f64::consts::PI;

use homeostat::beam::Interpolation;
use homeostat::verification::{self, BEND45_BATHE_BOLOUROHI, BEND45_WANG_2015};

#[test]
fn linear_cantilever_within_0_1_percent_with_10_elements() {
    let c = verification::cantilever_tip_deflection(10, Interpolation::Quadratic).unwrap();
    assert!(c.relative_error() < 1e-3, "{c:?}");
}

#[test]
fn linear_cantilever_convergence_order_of_the_linear_element_is_two() {
    // The 2-node element with one-point integration errs by PL³/(12EI N²) in the bending part:
    // second order. (The quadratic element is exact for this load: see the test above.)
    let errors: Vec<f64> = [2, 4, 8, 16]
        .iter()
        .map(|&n| {
            verification::cantilever_tip_deflection(n, Interpolation::Linear)
                .unwrap()
                .relative_error()
        })
        .collect();
    for w in errors.windows(2) {
        let order = (w[0] / w[1]).log2();
        assert!(
            (order - 2.0).abs() < 0.1,
            "observed order {order}, errors {errors:?}"
        );
    }
}

#[test]
fn roll_up_closes_the_circle() {
    let r = verification::roll_up(20, Interpolation::Quadratic, 8).unwrap();
    assert!(r.tip_gap_over_length < 1e-4, "{r:?}");
    assert!((r.tip_rotation - 2.0 * PI).abs() < 1e-6, "{r:?}");
    assert!(r.report.steps >= 8);
}

#[test]
fn roll_up_with_linear_elements_is_second_order_accurate() {
    let r = verification::roll_up(20, Interpolation::Linear, 8).unwrap();
    assert!((r.tip_rotation - 2.0 * PI).abs() < 1e-6, "{r:?}");
    assert!(r.tip_gap_over_length < 1e-2, "{r:?}");
}

#[test]
fn bend45_matches_published_tip_displacement() {
    let r = verification::bend45(8, Interpolation::Quadratic, 6).unwrap();
    for k in 0..3 {
        let reference = BEND45_WANG_2015[k];
        let err = ((r.tip_displacement[k] - reference) / reference).abs();
        assert!(
            err < 0.01,
            "component {k}: {:?} vs {:?}",
            r.tip_displacement,
            BEND45_WANG_2015
        );
        let _ = BEND45_BATHE_BOLOUROHI;
    }
}

#[test]
fn same_load_in_different_increments_gives_same_state_and_a_cycle_returns_to_zero() {
    let p = verification::path_independence(1, 7).unwrap();
    assert!(p.max_position_difference < 1e-9, "{p:?}");
    assert!(p.max_rotation_difference < 1e-9, "{p:?}");
    assert!(p.max_strain_after_cycle < 1e-10, "{p:?}");
    assert!(p.max_displacement_after_cycle < 1e-9, "{p:?}");
}

#[test]
fn rigid_rotation_beyond_pi_leaves_strains_and_energy_unchanged() {
    let o = verification::objectivity(1.2 * PI + 0.3, 17).unwrap();
    assert!(o.energy_change < 1e-11, "{o:?}");
    assert!(o.strain_change < 1e-11, "{o:?}");
    // Forces are EA·Γ with EA ≈ 3e4 pN: a round-off of 1e-15 in the strains of the rotated
    // (17 times multiplied) configuration is 3e-11 pN, i.e. ~1e-11 of the largest force here.
    assert!(o.force_change < 1e-9, "{o:?}");
}

#[test]
fn euler_buckling_load_within_one_percent() {
    let c = verification::euler_buckling(8, Interpolation::Quadratic).unwrap();
    assert!(c.relative_error() < 0.01, "{c:?}");
}

#[test]
fn s_mode_with_one_quadratic_element_within_one_percent() {
    let c = verification::s_mode_stiffness(5.0, 1, Interpolation::Quadratic).unwrap();
    assert!(c.relative_error() < 0.01, "{c:?}");
}

#[test]
fn s_mode_with_one_linear_element_is_too_stiff_by_the_shear_ratio() {
    // One 2-node element has constant curvature: the S-mode costs shear energy only, and the
    // stiffness ratio to Timoshenko's is 1 + κGA·L²/(12EI)·(1+Φ)/… ≈ κGA L²/(12 EI) for slender fibers.
    let c = verification::s_mode_stiffness(5.0, 1, Interpolation::Linear).unwrap();
    let s = homeostat::beam::BeamSection::collagen();
    let predicted = s.ga2 * 25.0 / (12.0 * s.ei3);
    let ratio = c.measured / c.reference;
    assert!(
        (ratio / (predicted + 1.0) - 1.0).abs() < 0.05,
        "ratio {ratio}, predicted {predicted}"
    );
}

#[test]
fn newton_converges_quadratically() {
    let r = verification::newton_residual_sequence(20).unwrap();
    assert!(r.len() >= 3, "{r:?}");
    // Observed order p = ln(r_{k+1}/r_k) / ln(r_k/r_{k-1}) over the iterates above the round-off
    // floor of this problem (E = 1e7, forces ~600: about 1e-7 absolute, taken as 1e-6);
    // quadratic convergence gives p ≈ 2.
    let floor = 1e-6;
    let above: Vec<f64> = r.iter().copied().filter(|&x| x > floor).collect();
    let orders: Vec<f64> = above
        .windows(3)
        .map(|w| (w[2] / w[1]).ln() / (w[1] / w[0]).ln())
        .collect();
    assert!(!orders.is_empty(), "{r:?}");
    let last = *orders.last().unwrap();
    assert!(last > 1.8, "residuals {r:?}, orders {orders:?}");
}

/// The Newton report names the branch it ends on: a pinned column under an axial load below
/// Euler's (Engesser-corrected) critical load ends on a stable straight equilibrium, above it
/// on the unstable straight one, with as many unstable directions as the dense tangent has
/// negative eigenvalues there (two: the first mode in both planes of the round section).
#[test]
fn the_newton_report_counts_the_unstable_directions_of_a_column_past_its_critical_load() {
    use homeostat::beam::BeamSection;
    use homeostat::newton::{NewtonConfig, NewtonSolver};
    use homeostat::structure::StructureBuilder;
    use nalgebra::Vector3;

    let length = 5.0;
    let s = BeamSection::collagen();
    let euler = PI * PI * s.ei3 / (length * length);
    let critical = euler / (1.0 + euler / s.ga2);
    for (factor, unstable) in [(0.7, 0), (1.5, 2)] {
        let mut b = StructureBuilder::new();
        let sec = b.add_section(s);
        let nodes = b.add_straight_beam(
            Vector3::zeros(),
            Vector3::new(length, 0.0, 0.0),
            8,
            Interpolation::Quadratic,
            sec,
        );
        let (first, last) = (nodes[0], *nodes.last().unwrap());
        for d in 0..4 {
            b.support(first, d, 0.0);
        }
        b.support(last, 1, 0.0);
        b.support(last, 2, 0.0);
        b.load(
            last,
            Vector3::new(-factor * critical, 0.0, 0.0),
            Vector3::zeros(),
        );
        let mut st = b.build().unwrap();
        let mut solver = NewtonSolver::new(NewtonConfig::network());
        let mut state = st.initial_state();
        let report = solver.solve_path(&mut st, &mut state, 0.0, 1.0).unwrap();
        let (k, _) = st.free_tangent_dense(&state).unwrap();
        let dense_negative = ((&k + k.transpose()) * 0.5)
            .symmetric_eigenvalues()
            .iter()
            .filter(|&&e| e < 0.0)
            .count();
        assert_eq!(
            dense_negative, unstable,
            "load {factor}·P_cr: dense tangent"
        );
        let (_, negative, zero) = report.inertia.expect("LDLᵀ inertia in the report");
        assert_eq!(
            (negative, zero),
            (unstable, 0),
            "load {factor}·P_cr: {:?}",
            report.inertia
        );
    }
}
