//! `homeostat stress`: quasi-static stress of a network file at a given deformation gradient.

use std::path::PathBuf;

use anyhow::{bail, Context};
use nalgebra::Matrix3;

use homeostat::beam::{BeamSection, Interpolation};
use homeostat::control::{RveSolver, MAX_INTERNAL_STEPS};
use homeostat::effects::Effects;
use homeostat::model::{Discretisation, RveGeometry};
use homeostat::network::Network;
use homeostat::newton::NewtonConfig;
use homeostat::rve::Rve;

/// Arguments of `homeostat stress`.
#[derive(clap::Args)]
pub struct Args {
    /// Network file (homeostat-network JSON).
    #[arg(long)]
    network: PathBuf,
    /// Deformation gradient, 9 numbers row-major: "F11 F12 F13 F21 F22 F23 F31 F32 F33".
    #[arg(long = "F", allow_hyphen_values = true)]
    f: String,
    /// Load steps from the reference state to F (cut automatically when needed), at most
    /// 10⁷ (`homeostat::control::MAX_INTERNAL_STEPS`).
    #[arg(long, default_value_t = 1, value_parser = load_steps)]
    steps: usize,
    /// Beam elements per fiber.
    #[arg(long, default_value_t = 1)]
    elements_per_fiber: usize,
    /// Element type: quadratic (3-node, default) or linear (2-node).
    #[arg(long, default_value = "quadratic")]
    element: String,
    /// Also print the consistent tangent dP/dF (81 numbers, row-major in (iJ, kL)).
    #[arg(long)]
    tangent: bool,
}

/// `--steps`: from 1 to [`MAX_INTERNAL_STEPS`] (a billion load steps would run for days without
/// a word).
fn load_steps(s: &str) -> Result<usize, String> {
    let n: u64 = s.trim().parse().map_err(|e| format!("{e}"))?;
    if n == 0 || n > MAX_INTERNAL_STEPS as u64 {
        return Err(format!(
            "{n} load steps asked for; give from 1 to {MAX_INTERNAL_STEPS} (the cap on steps)"
        ));
    }
    Ok(n as usize)
}

fn parse_f(text: &str) -> anyhow::Result<Matrix3<f64>> {
    let values: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f64>()
                .with_context(|| format!("--F: '{s}' is not a number"))
        })
        .collect::<Result<_, _>>()?;
    if values.len() != 9 {
        bail!("--F needs 9 numbers (row-major), got {}", values.len());
    }
    Ok(Matrix3::from_row_slice(&values))
}

fn row_major(m: &Matrix3<f64>) -> Vec<f64> {
    (0..9).map(|k| m[(k / 3, k % 3)]).collect()
}

/// Runs the command: prints one JSON object on stdout, or fails with a one-line message.
pub fn run(args: Args) -> anyhow::Result<()> {
    let f = parse_f(&args.f)?;
    let interpolation = match args.element.as_str() {
        "quadratic" => Interpolation::Quadratic,
        "linear" => Interpolation::Linear,
        other => bail!("--element: unknown element type '{other}' (quadratic or linear)"),
    };
    let network = Network::read_json(&args.network)?;
    let geometry = RveGeometry::from_network(&network);
    let disc = Discretisation {
        interpolation,
        elements_per_fiber: args.elements_per_fiber,
    };
    let rve = Rve::new(&geometry, BeamSection::collagen(), disc, Effects::new(), 0)?;
    let mut solver = RveSolver::new(
        rve,
        NewtonConfig {
            log_iterations: false,
            ..NewtonConfig::network()
        },
    );
    let report = solver.deform_to(&f, args.steps)?;
    let p = solver.stress()?;
    let sigma = solver.cauchy()?;
    let mut out = serde_json::json!({
        "P": row_major(&p),
        "sigma": row_major(&sigma),
        "energy": solver.energy()?,
        "newton_iterations": report.newton.iterations,
        "step_cuts": report.newton.step_cuts,
        "converged": true,
    });
    if args.tangent {
        let a = solver.tangent()?;
        let flat: Vec<f64> = (0..81).map(|k| a[(k / 9, k % 9)]).collect();
        out["tangent"] = serde_json::json!(flat);
    }
    println!("{out}");
    Ok(())
}
