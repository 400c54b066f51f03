//! One run of a study: a scene run to its end, and the quantities users read from it.

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::model::RveGeometry;
use crate::scene::{Protocol, Scene};
use crate::simulation::{scene_network, Simulation};

use super::StudyError;

/// What one run measured. Stress and tangent in Pa, times in s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Run {
    /// P at the scene's end, row-major (Pa).
    pub p: [f64; 9],
    /// dP/dF at the scene's end, row-major (iJ, kL), 81 entries (Pa).
    pub tangent: Vec<f64>,
    /// Small-strain modulus of a uniaxial protocol (Pa): see [`small_strain_modulus`].
    pub e2_modulus: Option<f64>,
    /// With cells: the homeostatic plateau of p = tr(P)/3 (Pa), see [`homeostasis_readings`];
    /// for a run whose cells are disrupted before its end, the homeostatic tension p_h before
    /// the disruption ([`homeostatic_tension_before`]).
    pub plateau: Option<f64>,
    /// With cells: the first time p reaches 90 % of the plateau (s; for a disrupted run, of p_h,
    /// before the disruption).
    pub t90: Option<f64>,
    /// With cells disrupted before the end (`effects.cells.disrupt_time`, experiment E5): the
    /// residual fraction p(end)/p_h (1), see [`residual_fraction`]. Absent from runs recorded
    /// before it was measured.
    #[serde(default)]
    pub residual_fraction: Option<f64>,
    /// Wall time of the network's generation or reading (s).
    pub network_seconds: f64,
    /// Wall time of the simulation, tangent included (s).
    pub solve_seconds: f64,
    /// CPU time of the process, all threads, user + system (s; `None` where not available).
    pub cpu_seconds: Option<f64>,
    /// Peak resident memory of the process (MB, getrusage; `None` where not available). A
    /// study runs each point in a child process, so both are the run's own.
    pub peak_rss_mb: Option<f64>,
    /// Fiber nodes of the network.
    pub nodes: usize,
    /// Degrees of freedom.
    pub dofs: usize,
    /// Internal steps.
    pub steps: u64,
    /// Newton iterations.
    pub newton_iterations: u64,
    /// Step cuts.
    pub step_cuts: u64,
}

/// Small-strain modulus (Pa) from (ε, σ) pairs of a tension test: the least-squares slope
/// through the origin over |ε| ≤ 0.5 %; when no step is that small, the secant of the first
/// step. `None` without points.
pub fn small_strain_modulus(curve: &[(f64, f64)]) -> Option<f64> {
    let first = curve.first()?;
    let limit = 0.005f64.max(first.0.abs()) + 1e-12;
    let small: Vec<&(f64, f64)> = curve.iter().filter(|(e, _)| e.abs() <= limit).collect();
    let sxx: f64 = small.iter().map(|(e, _)| e * e).sum();
    (sxx > 0.0).then(|| small.iter().map(|(e, s)| e * s).sum::<f64>() / sxx)
}

/// The homeostatic tension read off a trace of p = tr(P)/3 (Pa) against time (s): the plateau,
/// the mean of p over the last 20 % of the samples, and t90, the first time p reaches 90 % of
/// it (`None` if it never does).
pub fn homeostasis_readings(t: &[f64], p: &[f64]) -> (f64, Option<f64>) {
    let n = p.len();
    let tail = ((n as f64 * 0.8).floor() as usize).min(n.saturating_sub(1));
    let plateau = p[tail..].iter().sum::<f64>() / (n - tail).max(1) as f64;
    (plateau, time_to_90_percent(t, p, plateau, f64::INFINITY))
}

/// The first sample time up to `until` (s) at which p reaches 90 % of `level` (Pa).
fn time_to_90_percent(t: &[f64], p: &[f64], level: f64, until: f64) -> Option<f64> {
    t.iter()
        .zip(p)
        .find(|(t, v)| **t <= until && **v >= 0.9 * level)
        .map(|(t, _)| *t)
}

/// The homeostatic tension p_h (Pa) of a run whose cells are disrupted at `disrupt` (s): the
/// mean of p = tr(P)/3 over the samples in [t_d − 10 s, t_d]. `None` without such a sample.
pub fn homeostatic_tension_before(t: &[f64], p: &[f64], disrupt: f64) -> Option<f64> {
    let window: Vec<f64> = t
        .iter()
        .zip(p)
        .filter(|(t, _)| **t > disrupt - 10.0 - 1e-9 && **t <= disrupt + 1e-9)
        .map(|(_, p)| *p)
        .collect();
    (!window.is_empty()).then(|| window.iter().sum::<f64>() / window.len() as f64)
}

/// The residual-tension fraction of a run disrupted at `disrupt` (s; docs/MODEL.md §7, E5): p at
/// the last sample over [`homeostatic_tension_before`]. `None` when the run ends at or before
/// the disruption.
pub fn residual_fraction(t: &[f64], p: &[f64], disrupt: f64) -> Option<f64> {
    let end = *t.last()?;
    if end <= disrupt {
        return None;
    }
    Some(p.last()? / homeostatic_tension_before(t, p, disrupt)?)
}

/// CPU time (user + system, s) and peak resident memory (MB) of this process so far, from
/// getrusage(2); `None` where it fails.
pub fn process_usage() -> Option<(f64, f64)> {
    // SAFETY: getrusage writes into the zeroed struct it is given and reads nothing else.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return None;
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    // ru_maxrss is in KiB on Linux.
    Some((
        secs(u.ru_utime) + secs(u.ru_stime),
        u.ru_maxrss as f64 / 1024.0,
    ))
}

/// Runs `scene` (network files relative to `scene_dir`) to its stop time and measures it.
pub fn measure(scene: Scene, scene_dir: &Path) -> Result<Run, StudyError> {
    let t0 = Instant::now();
    let net = scene_network(&scene, scene_dir, None)?;
    let network_seconds = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let axis = match scene.protocol {
        Protocol::UniaxialStress { axis, .. } | Protocol::UniaxialStrain { axis, .. } => {
            Some(axis - 1)
        }
        _ => None,
    };
    let cells = scene.effects.contains_key("cells");
    let disrupt = scene
        .effects
        .get("cells")
        .map(|table| {
            crate::effects::parse_params::<crate::effects::cells::CellsParams>(table)
                .map(|p| p.disrupt_time)
                .map_err(|e| StudyError::Invalid(format!("[effects.cells]: {e}")))
        })
        .transpose()?;
    let mut sim = Simulation::new(scene, &RveGeometry::from_network(&net))?;
    let mut curve = Vec::new();
    let (mut times, mut means) = (vec![sim.time()], vec![sim.stress()?.trace() / 3.0]);
    while !sim.finished() {
        sim.step()?;
        let p = sim.stress()?;
        if let Some(a) = axis {
            curve.push((sim.solver.state.f[(a, a)] - 1.0, sim.cauchy()?[(a, a)]));
        }
        times.push(sim.time());
        means.push(p.trace() / 3.0);
    }
    let p = sim.stress()?;
    let tangent = sim.tangent()?;
    let solve_seconds = t1.elapsed().as_secs_f64();
    // A run whose cells are disrupted before its end decays after the disruption: its
    // homeostatic tension is p_h, the one it held before, and t90 the time it took to build it.
    let disrupted = disrupt.filter(|&d| times.last().is_some_and(|&end| end > d));
    let (plateau, t90) = match (cells, disrupted) {
        (true, Some(d)) => {
            let p_h = homeostatic_tension_before(&times, &means, d);
            (
                p_h,
                p_h.and_then(|ph| time_to_90_percent(&times, &means, ph, d)),
            )
        }
        (true, None) => {
            let (plateau, t90) = homeostasis_readings(&times, &means);
            (Some(plateau), t90)
        }
        (false, _) => (None, None),
    };
    let usage = process_usage();
    let c = sim.counters();
    let finite = |v: Option<f64>| v.filter(|x| x.is_finite());
    Ok(Run {
        p: std::array::from_fn(|k| p[(k / 3, k % 3)]),
        tangent: (0..81).map(|k| tangent[(k / 9, k % 9)]).collect(),
        e2_modulus: finite(small_strain_modulus(&curve)),
        plateau: finite(plateau),
        t90: finite(t90),
        residual_fraction: finite(disrupt.and_then(|d| residual_fraction(&times, &means, d))),
        network_seconds,
        solve_seconds,
        cpu_seconds: usage.map(|u| u.0),
        peak_rss_mb: usage.map(|u| u.1),
        nodes: net.nodes.len(),
        dofs: sim.solver.rve.block_pattern().num_dofs(),
        steps: sim.step_index(),
        newton_iterations: c.newton_iterations,
        step_cuts: c.step_cuts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modulus_is_the_slope_through_the_origin() {
        // σ = 3 ε exactly below 0.5 %, stiffening beyond (left out of the fit).
        let curve = [(0.002, 0.006), (0.004, 0.012), (0.006, 0.03)];
        assert!((small_strain_modulus(&curve).unwrap() - 3.0).abs() < 1e-12);
        // One coarse step: its secant.
        assert!((small_strain_modulus(&[(0.01, 0.05)]).unwrap() - 5.0).abs() < 1e-12);
        assert_eq!(small_strain_modulus(&[]), None);
    }

    #[test]
    fn residual_fraction_of_a_trace_that_drops_after_the_disruption() {
        // p = 2 Pa up to the disruption at 20 s (p_h is the mean over 10–20 s, 1 s samples), then
        // 0.5 Pa: the fraction is 0.25; runs ending at or before t_d have none.
        let t: Vec<f64> = (0..=40).map(f64::from).collect();
        let p: Vec<f64> = t
            .iter()
            .map(|t| if *t <= 20.0 { 2.0 } else { 0.5 })
            .collect();
        assert_eq!(homeostatic_tension_before(&t, &p, 20.0), Some(2.0));
        assert_eq!(residual_fraction(&t, &p, 20.0), Some(0.25));
        assert_eq!(residual_fraction(&t[..21], &p[..21], 20.0), None);
        assert_eq!(residual_fraction(&t, &p, f64::INFINITY), None);
        // A rising trace before the disruption: the window's mean (11 samples, 10..=20).
        let q: Vec<f64> = t
            .iter()
            .map(|t| if *t <= 20.0 { *t } else { 3.0 })
            .collect();
        assert_eq!(homeostatic_tension_before(&t, &q, 20.0), Some(15.0));
        assert_eq!(residual_fraction(&t, &q, 20.0), Some(0.2));
    }

    #[test]
    fn plateau_and_t90_of_a_saturating_trace() {
        // p = 1 − e^(−t/10) sampled each second to 200 s: the plateau is ~1 and the 90 % time
        // is the first sample at or above 0.9·plateau, t = 10 ln 10 ≈ 23.03 → 24 s.
        let t: Vec<f64> = (0..=200).map(f64::from).collect();
        let p: Vec<f64> = t.iter().map(|t| 1.0 - (-t / 10.0).exp()).collect();
        let (plateau, t90) = homeostasis_readings(&t, &p);
        assert!((plateau - 1.0).abs() < 1e-6);
        assert_eq!(t90, Some(24.0));
    }
}
