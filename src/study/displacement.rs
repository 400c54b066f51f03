//! Experiment E6 (docs/MODEL.md §7, paper §3.3.1): the matrix displacement field around
//! contracting cells, as the magnitude of the fibers' displacement against the distance from
//! the nearest cell centre.
//!
//! The displacement of a fiber node is its fluctuation w = x − F·X (µm): at F = I, the held
//! gel of the homeostasis experiments, that is the whole displacement x − X. The distance is
//! the periodic minimum-image distance from the node's reference position X to the current
//! centre of the nearest cell (at F = I the two configurations share the box), so a node near a
//! face is measured against the cell's image across it.

use nalgebra::Vector3;

use super::StudyError;
use crate::effects::cells::placement::periodic_distance;
use crate::rve::Rve;
use crate::state::RveState;

/// One shell of the radial profile: the nodes whose distance to the nearest cell centre lies in
/// [`r_lo`, `r_hi`) (µm), and the magnitude of their displacement (µm).
#[derive(Clone, Debug, PartialEq)]
pub struct RadialBin {
    /// Inner radius (µm).
    pub r_lo: f64,
    /// Outer radius (µm).
    pub r_hi: f64,
    /// Nodes in the shell.
    pub nodes: usize,
    /// Mean |u| over them (µm); NaN for an empty shell.
    pub mean: f64,
    /// Largest |u| among them (µm); NaN for an empty shell.
    pub max: f64,
}

/// Bins |`displacement[i]`| by the periodic distance of `reference[i]` to the nearest of
/// `centres` in a box of edge lengths `box_lengths` (µm), in shells of `bin_width` (µm) from
/// 0 out to the largest distance any point has (at most half the box diagonal).
pub fn radial_profile(
    reference: &[Vector3<f64>],
    displacement: &[Vector3<f64>],
    centres: &[Vector3<f64>],
    box_lengths: &Vector3<f64>,
    bin_width: f64,
) -> Result<Vec<RadialBin>, StudyError> {
    if reference.len() != displacement.len() {
        return Err(StudyError::Invalid(format!(
            "radial profile: {} reference positions for {} displacements",
            reference.len(),
            displacement.len()
        )));
    }
    if centres.is_empty() {
        return Err(StudyError::Invalid(
            "radial profile: no cell centres (the scene has no cells)".into(),
        ));
    }
    if !(bin_width.is_finite() && bin_width > 0.0) {
        return Err(StudyError::Invalid(format!(
            "radial profile: bin width {bin_width} µm must be positive"
        )));
    }
    let distance = |x: &Vector3<f64>| {
        centres
            .iter()
            .map(|c| periodic_distance(c, x, box_lengths))
            .fold(f64::INFINITY, f64::min)
    };
    let rows: Vec<(f64, f64)> = reference
        .iter()
        .zip(displacement)
        .map(|(x, u)| (distance(x), u.norm()))
        .collect();
    let reach = rows.iter().map(|r| r.0).fold(0.0, f64::max);
    let count = ((reach / bin_width).floor() as usize) + 1;
    let mut sum = vec![0.0; count];
    let mut max = vec![f64::NAN; count];
    let mut nodes = vec![0usize; count];
    for (r, u) in rows {
        let k = ((r / bin_width).floor() as usize).min(count - 1);
        sum[k] += u;
        nodes[k] += 1;
        max[k] = if max[k].is_nan() { u } else { max[k].max(u) };
    }
    Ok((0..count)
        .map(|k| RadialBin {
            r_lo: k as f64 * bin_width,
            r_hi: (k + 1) as f64 * bin_width,
            nodes: nodes[k],
            mean: if nodes[k] > 0 {
                sum[k] / nodes[k] as f64
            } else {
                f64::NAN
            },
            max: max[k],
        })
        .collect())
}

/// The fiber nodes' reference positions X and fluctuations w = x − F·X at `state` (µm).
pub fn fiber_displacements(rve: &Rve, state: &RveState) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let m = &rve.model;
    let n = m.num_fiber_nodes;
    let x0 = m.reference_positions[..n].to_vec();
    let w = x0
        .iter()
        .zip(&state.nodes.positions[..n])
        .map(|(x0, x)| x - state.f * x0)
        .collect();
    (x0, w)
}

/// The current centres of the `cells` effect's cells at `state` (µm); empty without cells.
pub fn cell_centres(rve: &Rve, state: &RveState) -> Vec<Vector3<f64>> {
    rve.model
        .points
        .iter()
        .filter(|p| p.effect == "cells")
        .flat_map(|p| state.nodes.positions[p.nodes.clone()].iter().copied())
        .collect()
}

/// The E6 profile of an RVE with cells at `state`: the fibers' |w| against the distance from the
/// nearest cell centre, in shells of `bin_width` (µm).
pub fn displacement_profile(
    rve: &Rve,
    state: &RveState,
    bin_width: f64,
) -> Result<Vec<RadialBin>, StudyError> {
    let (x0, w) = fiber_displacements(rve, state);
    radial_profile(
        &x0,
        &w,
        &cell_centres(rve, state),
        &rve.model.box_lengths,
        bin_width,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// A field with a known radial law, |u| = a / r, sampled at random points: each shell's
    /// mean equals the law's mean over the shell's volume (∫ a/r · 4πr² dr / ∫ 4πr² dr
    /// = 3a (r₂² − r₁²) / (2 (r₂³ − r₁³))) to the sampling error (≤ 0.5 % per shell of
    /// ≥ 1 400 points), its max the law at the inner radius.
    #[test]
    fn the_shell_means_of_a_one_over_r_field_match_its_volume_averages() {
        let l = Vector3::new(40.0, 40.0, 40.0);
        let c = Vector3::new(20.0, 20.0, 20.0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let a = 5.0;
        let (mut x, mut u) = (Vec::new(), Vec::new());
        while x.len() < 200_000 {
            let p = Vector3::new(
                rng.random::<f64>() * l.x,
                rng.random::<f64>() * l.y,
                rng.random::<f64>() * l.z,
            );
            let r = (p - c).norm();
            if !(2.0..=20.0).contains(&r) {
                continue;
            }
            let dir = Vector3::new(rng.random::<f64>() - 0.5, 1.0, 0.3).normalize();
            x.push(p);
            u.push(dir * (a / r));
        }
        let bins = radial_profile(&x, &u, &[c], &l, 2.0).unwrap();
        assert_eq!(bins.iter().map(|b| b.nodes).sum::<usize>(), x.len());
        assert_eq!(bins[0].nodes, 0, "no point inside r = 2 lies in [0, 2)");
        for b in bins.iter().skip(1).take(9) {
            let (r1, r2) = (b.r_lo, b.r_hi);
            let exact = 1.5 * a * (r2 * r2 - r1 * r1) / (r2.powi(3) - r1.powi(3));
            assert!(
                (b.mean - exact).abs() < 0.015 * exact,
                "shell [{}, {}): mean {} vs {exact}",
                b.r_lo,
                b.r_hi,
                b.mean
            );
            assert!(
                (b.max - a / r1).abs() < 0.02 * a / r1,
                "max {} vs {}",
                b.max,
                a / r1
            );
        }
    }

    /// Distances are periodic: a point near a face belongs to the shell of the cell's image
    /// across it, and of two cells each point is measured to the nearer one.
    #[test]
    fn distances_are_to_the_nearest_cell_or_its_periodic_image() {
        let l = Vector3::new(50.0, 50.0, 50.0);
        let centres = [
            Vector3::new(2.0, 25.0, 25.0),
            Vector3::new(30.0, 25.0, 25.0),
        ];
        // 3 µm from the first cell's image across x = 50; 4 µm from the second cell.
        let x = [
            Vector3::new(49.0, 25.0, 25.0),
            Vector3::new(30.0, 29.0, 25.0),
        ];
        let u = [Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 2.0, 0.0)];
        let bins = radial_profile(&x, &u, &centres, &l, 1.0).unwrap();
        assert_eq!(bins.len(), 5);
        assert_eq!((bins[3].nodes, bins[3].mean), (1, 1.0));
        assert_eq!((bins[4].nodes, bins[4].mean), (1, 2.0));
        assert!(bins[..3].iter().all(|b| b.nodes == 0 && b.mean.is_nan()));
    }

    #[test]
    fn bad_input_is_named() {
        let l = Vector3::new(1.0, 1.0, 1.0);
        let p = [Vector3::zeros()];
        let err = |r: Result<Vec<RadialBin>, StudyError>| r.unwrap_err().to_string();
        assert!(err(radial_profile(&p, &[], &p, &l, 1.0)).contains("1 reference positions"));
        assert!(err(radial_profile(&p, &p, &[], &l, 1.0)).contains("no cell centres"));
        assert!(err(radial_profile(&p, &p, &p, &l, 0.0)).contains("bin width"));
    }
}
