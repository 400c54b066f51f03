//! Cost of the periodic RVE at network scale: time per Newton iteration (assembly,
//! factorisation, solve) and per consistent tangent, against network size, with the measured
//! scaling exponent.
//!
//! `cargo run --release --example rve_bench -- [--nodes 5000,20000,74000] [--solver ldlt|cholesky|lu|lu-simplicial] [--ordering nd|amd] [--no-krylov] [--generated] [--condense]`
//!
//! `--generated`: networks from the paper's generator (1.5 mg/ml, seed 1) instead of random ones.
//! `--rewired`: the generated network's nodes, each joined to its 3 nearest neighbours as in
//! the random networks (separates the cost of the connectivity from that of the positions).
//! `--condense`: fiber-interior nodes condensed out before the factorisation
//! (`LinearSolverConfig::condense`; with GMRES or LU).
//!
//! Default: LDLᵀ of ½(K+Kᵀ) preconditioning GMRES on K (`NewtonConfig::network`).
//!
//! After the timings, a second table gives what the cost is made of, in counts that do not
//! depend on the machine's load: the networks' structure (valency, fiber length over the mean
//! node spacing (V/n)^⅓ and its coefficient of variation, the shortest fiber), the fill of the
//! factor (nnz of the factor over nnz of K, and the multiply–adds of one factorisation), the
//! GMRES iterations per solve and the reciprocal condition estimate of the equilibrated tangent.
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
    let rewired = args.iter().any(|a| a == "--rewired");
    let generated = rewired || args.iter().any(|a| a == "--generated");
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
        if rewired {
            "generated (1.5 mg/ml) nodes, rewired to their 3 nearest neighbours"
        } else if generated {
            "generated (1.5 mg/ml)"
        } else {
            "random"
        }
    );
    let density = 74000.0 / 245f64.powi(3);
    println!("| nodes | fibers | DOFs | factorised dimension | nnz(factor) | assembly (s) | factor (s) | solve (s) | Newton its | s / iteration | tangent (s) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut points = Vec::new();
    let mut structure = Vec::new();
    for &n in &sizes {
        let edge = (n as f64 / density).cbrt();
        let g = if generated {
            // The paper's generator at 1.5 mg/ml in the cube that holds about n nodes.
            let (net, _) = network::generate(&GeneratorConfig::cube(1.5, edge, 1), None)?;
            let g = RveGeometry::from_network(&net);
            if rewired {
                model::nearest_neighbour_geometry(g.nodes, g.box_lengths, 3)
            } else {
                g
            }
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
        // The step's counters, before the tangent's solves add to them.
        let lc = s.linear_solver_counters().clone();
        let mut tangent_times = Vec::new();
        for _ in 0..1 {
            let t = Instant::now();
            s.tangent()?;
            tangent_times.push(t.elapsed().as_secs_f64());
        }
        let tt = median(tangent_times);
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
        let lengths: Vec<f64> = g
            .fibers
            .iter()
            .map(|&(a, b, shift)| {
                (g.nodes[b] + model::lattice_vector(&g.box_lengths, &shift) - g.nodes[a]).norm()
            })
            .collect();
        let mean = lengths.iter().sum::<f64>() / lengths.len() as f64;
        let cv = (lengths.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lengths.len() as f64)
            .sqrt()
            / mean;
        let spacing = (g.box_lengths.product() / n as f64).cbrt();
        let shortest = lengths.iter().copied().fold(f64::INFINITY, f64::min);
        let nnz_k = s.rve.block_pattern().nnz();
        // Triangles of the node graph (three nodes joined pairwise by fibers), per node.
        let mut adjacent = vec![std::collections::BTreeSet::new(); n];
        for &(a, b, _) in &g.fibers {
            if a != b {
                adjacent[a].insert(b);
                adjacent[b].insert(a);
            }
        }
        let triangles = (0..n)
            .flat_map(|a| adjacent[a].iter().map(move |&b| (a, b)))
            .filter(|&(a, b)| a < b)
            .map(|(a, b)| {
                adjacent[a]
                    .intersection(&adjacent[b])
                    .filter(|&&c| c > b)
                    .count()
            })
            .sum::<usize>();
        structure.push(format!(
            "| {n} | {:.2} | {:.3} | {:.2} | {cv:.2} | {:.3} | {nnz_k} | {:.2} | {:.3e} | {:.1} | {:.2e} |",
            2.0 * g.fibers.len() as f64 / n as f64,
            triangles as f64 / n as f64,
            mean / spacing,
            shortest / spacing,
            lc.nnz_factor as f64 / nnz_k as f64,
            lc.factor_flops as f64,
            lc.krylov_iterations as f64 / lc.solve_count.max(1) as f64,
            lc.last_rcond.unwrap_or(f64::NAN),
        ));
    }
    println!("\n| nodes | mean valency | triangles per node | mean fiber length / (V/n)^⅓ | its CV | shortest / (V/n)^⅓ | nnz(K) | nnz(factor) / nnz(K) | multiply–adds per factorisation | GMRES its per solve | rcond (equilibrated, last) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for row in &structure {
        println!("{row}");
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
