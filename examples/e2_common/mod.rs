//! What the E2 examples (`passive_stiffness`, `e2_regime`) share: one tension test of a network
//! under the shipped `passive_stiffness` scene, the strain energy split by deformation mode,
//! and the power-law fit. Not an example itself (a directory without `main.rs`).

#![allow(dead_code)] // each example uses a part

use std::time::Instant;

use anyhow::{Context, Result};
use homeostat::beam::element::EnergyParts;
use homeostat::model::RveGeometry;
use homeostat::network::Network;
use homeostat::rve::Rve;
use homeostat::scene::{Protocol, Scene};
use homeostat::simulation::Simulation;
use homeostat::state::RveState;
use nalgebra::{UnitQuaternion, Vector3};

/// The shipped E2 scene, with the lateral faces traction-free (`lateral = "stress"`, uniaxial
/// stress: Young's modulus E) or held (`"strain"`, uniaxial strain: the constrained modulus M).
pub fn e2_scene(lateral: &str) -> Result<Scene> {
    let mut base =
        Scene::preset("passive_stiffness").context("the passive_stiffness preset is missing")?;
    match lateral {
        "stress" => {}
        "strain" => {
            let Protocol::UniaxialStress {
                axis,
                strain,
                duration,
            } = base.protocol
            else {
                anyhow::bail!("the passive_stiffness preset is not a uniaxial-stress protocol");
            };
            base.protocol = Protocol::UniaxialStrain {
                axis,
                strain,
                duration,
            };
            base.description =
                format!("{} (lateral faces held: uniaxial strain)", base.description);
        }
        other => anyhow::bail!("lateral boundary must be `stress` or `strain`, not `{other}`"),
    }
    Ok(base)
}

/// Strain energy of the RVE's fiber network at `state`, split by deformation mode (pN·µm):
/// [`homeostat::beam::BeamElement::energy_parts`] summed over the elements, the image nodes
/// placed by F as in the assembly.
pub fn network_energy_parts(rve: &Rve, state: &RveState) -> EnergyParts {
    let mut sum = EnergyParts::default();
    let model = &rve.model;
    let mut x = [Vector3::zeros(); 3];
    let mut r = [UnitQuaternion::identity(); 3];
    for el in &model.elements {
        let n = el.nodes.len();
        model.gather(el, state, &[0, 0, 0], &mut x, &mut r);
        sum += el.beam.energy_parts(&model.section, &x[..n], &r[..n]);
    }
    sum
}

/// One tension test of one network.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Tension {
    /// Nodes of the network.
    pub nodes: usize,
    /// Degrees of freedom.
    pub dofs: usize,
    /// Small-strain modulus (Pa): least-squares slope of σ₃₃ against ε₃₃ through the origin
    /// over ε₃₃ ≤ 0.5 % (E under uniaxial stress, M under uniaxial strain;
    /// [`homeostat::study::small_strain_modulus`]).
    pub modulus: f64,
    /// Secant σ₃₃/ε₃₃ at the end of the ramp (Pa).
    pub secant_final: f64,
    /// −ε₁₁/ε₃₃ at the end.
    pub lateral_ratio: f64,
    /// Newton iterations.
    pub newton_iterations: u64,
    /// Mixed-control iterations.
    pub mixed_iterations: u64,
    /// Step cuts.
    pub step_cuts: u64,
    /// Wall time of the solve (s).
    pub solve_seconds: f64,
    /// Strain energy at the end of the ramp by mode (pN·µm).
    pub parts: EnergyParts,
    /// Strain energy at the end from the assembly (pN·µm), against which `parts` is checked.
    pub energy: f64,
    /// (ε₃₃, σ₃₃ in Pa) after each step.
    pub curve: Vec<(f64, f64)>,
}

/// Runs `scene` (its fibers, protocol and solver) on `net` and measures the tension test.
pub fn tension(scene: Scene, net: &Network) -> Result<Tension> {
    let t1 = Instant::now();
    let mut sim = Simulation::new(scene, &RveGeometry::from_network(net))?;
    let mut curve = Vec::new();
    while !sim.finished() {
        sim.step()?;
        let f = sim.solver.state.f;
        curve.push((f[(2, 2)] - 1.0, sim.cauchy()?[(2, 2)]));
    }
    let solve_seconds = t1.elapsed().as_secs_f64();
    let modulus = homeostat::study::small_strain_modulus(&curve).unwrap_or(f64::NAN);
    let (ef, sf) = *curve.last().context("no steps")?;
    let f = sim.solver.state.f;
    let parts = network_energy_parts(&sim.solver.rve, &sim.solver.state);
    let energy = sim
        .solver
        .rve
        .energy(&sim.solver.state)
        .map_err(|e| anyhow::anyhow!("energy: {}", e.0))?;
    anyhow::ensure!(
        (parts.total() - energy).abs() <= 1e-9 * energy.abs().max(f64::MIN_POSITIVE),
        "energy parts sum to {} pN·µm, the assembly gives {energy}",
        parts.total()
    );
    Ok(Tension {
        nodes: net.nodes.len(),
        dofs: sim.solver.rve.block_pattern().num_dofs(),
        modulus,
        secant_final: sf / ef,
        lateral_ratio: -(f[(0, 0)] - 1.0) / ef,
        newton_iterations: sim.counters().newton_iterations,
        mixed_iterations: sim.counters().mixed_iterations,
        step_cuts: sim.counters().step_cuts,
        solve_seconds,
        parts,
        energy,
        curve,
    })
}

/// Two-sided 95 % quantiles of Student's t for 1…30 degrees of freedom (standard table).
const T95: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
    2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
    2.052, 2.048, 2.045, 2.042,
];

/// Least-squares fit y = a + n x: (n, a, standard error of n, 95 % half-width of n).
pub fn fit_line(x: &[f64], y: &[f64]) -> (f64, f64, f64, f64) {
    let m = x.len() as f64;
    let (mx, my) = (x.iter().sum::<f64>() / m, y.iter().sum::<f64>() / m);
    let sxx: f64 = x.iter().map(|v| (v - mx).powi(2)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let n = sxy / sxx;
    let a = my - n * mx;
    let dof = x.len().saturating_sub(2);
    if dof == 0 {
        return (n, a, f64::NAN, f64::NAN);
    }
    let sse: f64 = x
        .iter()
        .zip(y)
        .map(|(xi, yi)| (yi - a - n * xi).powi(2))
        .sum();
    let se = (sse / dof as f64 / sxx).sqrt();
    let t = if dof <= 30 { T95[dof - 1] } else { 1.96 };
    (n, a, se, t * se)
}
