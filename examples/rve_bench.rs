//! Cost of the periodic RVE at network scale: time per Newton iteration (assembly,
//! factorisation, solve) and per consistent tangent, against network size, with the measured
//! scaling exponent.
//!
//! `cargo run --release --example rve_bench -- [--nodes 5000,20000,74000] [--solver ldlt|cholesky|lu|lu-simplicial] [--ordering nd|amd] [--no-krylov] [--generated] [--condense]`
//!
//! `--generated`: networks from the paper's generator (1.5 mg/ml, seed 1) instead of random ones.
//! `--condense`: fiber-interior nodes condensed out before the factorisation
//! (`LinearSolverConfig::condense`; with GMRES or LU).
//!
//! Default: LDLᵀ of ½(K+Kᵀ) preconditioning GMRES on K (`NewtonConfig::network`).
//!
//! Networks: random periodic networks of the given node counts at the paper's density
//! (74 000 nodes in a 245 µm cube at 1.5 mg/ml, same node density for the other sizes), each
//! node joined to its 3 nearest neighbours (mean valency ≈ 3.6), or a generated network file.

use std::time::Instant;

use nalgebra::{Matrix3, Vector3};

use homeostat::beam::BeamSection;
use homeostat::control::RveSolver;
use homeostat::effects::drag;
use homeostat::linear_solver::{Factorization, Ordering};
use homeostat::model::{self, Discretisation, RveGeometry};
use homeostat::network::{self, GeneratorConfig};
use homeostat::newton::NewtonConfig;
use homeostat::rve::Rve;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let mut sizes = vec![5000usize, 20000, 74000];
    if let Some(i) = args.iter().position(|a| a == "--nodes") {
        sizes = args[i + 1]
            .split(',')
            .map(|s| s.parse())
            .collect::<Result<_, _>>()?;
    }
    let krylov = !args.iter().any(|a| a == "--no-krylov");
    let generated = args.iter().any(|a| a == "--generated");
    let condense = args.iter().any(|a| a == "--condense");
    let factorization = match args
        .iter()
        .position(|a| a == "--solver")
        .map(|i| args[i + 1].as_str())
    {
        None | Some("ldlt") => Factorization::Ldlt,
        Some("lu") => Factorization::Lu,
        Some("lu-simplicial") => Factorization::LuSimplicial,
        Some("cholesky") => Factorization::Cholesky,
        Some(other) => {
            anyhow::bail!("unknown --solver {other} (lu, lu-simplicial, cholesky, ldlt)")
        }
    };
    let ordering = match args
        .iter()
        .position(|a| a == "--ordering")
        .map(|i| args[i + 1].as_str())
    {
        None | Some("nd") => Ordering::NestedDissection,
        Some("amd") => Ordering::Amd,
        Some(other) => anyhow::bail!("unknown --ordering {other} (nd, amd)"),
    };
    println!(
        "solver: {factorization:?}, ordering {ordering:?}, GMRES on K: {krylov}, condensed: {condense}, networks: {}\n",
        if generated {
            "generated (1.5 mg/ml)"
        } else {
            "random"
        }
    );
    let density = 74000.0 / 245f64.powi(3);
    println!("| nodes | fibers | DOFs | factorised dimension | nnz(factor) | assembly (s) | factor (s) | solve (s) | Newton its | s / iteration | tangent (s) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut points = Vec::new();
    for &n in &sizes {
        let edge = (n as f64 / density).cbrt();
        let g = if generated {
            // The paper's generator at 1.5 mg/ml in the cube that holds about n nodes.
            let (net, _) = network::generate(&GeneratorConfig::cube(1.5, edge, 1), None)?;
            RveGeometry::from_network(&net)
        } else {
            model::random_geometry(n, Vector3::new(edge, edge, edge), 3, 42)
        };
        let n = g.nodes.len();
        let rve = Rve::new(
            &g,
            BeamSection::collagen(),
            Discretisation::default(),
            drag::background(6.9e-4).unwrap(),
            0,
        )?;
        let dofs = rve.block_pattern().num_dofs();
        let mut config = NewtonConfig {
            log_iterations: false,
            ..NewtonConfig::network()
        };
        config.linear_solver.factorization = factorization;
        config.linear_solver.ordering = ordering;
        config.linear_solver.condense = condense;
        if !krylov
            || matches!(
                factorization,
                Factorization::Lu | Factorization::LuSimplicial
            )
        {
            config.linear_solver.krylov = None;
        }
        let mut s = RveSolver::new(rve, config);
        let mut f = Matrix3::identity();
        f[(2, 2)] = 1.001;
        let t0 = Instant::now();
        let report = s.advance(&f, 1.0, 1.0)?;
        let wall = t0.elapsed().as_secs_f64();
        let r = &report.newton;
        let per_iteration = wall / r.iterations.max(1) as f64;
        let mut tangent_times = Vec::new();
        for _ in 0..1 {
            let t = Instant::now();
            s.tangent()?;
            tangent_times.push(t.elapsed().as_secs_f64());
        }
        let tt = median(tangent_times);
        let lc = s.linear_solver_counters();
        println!(
            "| {n} | {} | {dofs} | {} | {} | {:.3} | {:.3} | {:.3} | {} | {:.3} | {:.3} |",
            g.fibers.len(),
            lc.reduced_dimension,
            lc.nnz_factor,
            r.assembly_seconds,
            r.factor_seconds,
            r.solve_seconds,
            r.iterations,
            per_iteration,
            tt
        );
        points.push((dofs as f64, per_iteration));
    }
    if points.len() >= 2 {
        let (a, b) = (points[0], points[points.len() - 1]);
        println!(
            "\nscaling exponent of time per iteration vs DOFs: {:.2}",
            (b.1 / a.1).ln() / (b.0 / a.0).ln()
        );
    }
    Ok(())
}
