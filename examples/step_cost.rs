//! What a time step of the RVE costs against what changed in it (issue #12, item 7), on
//! generated networks at 1.5 mg/ml (seed 1), measured the same way at every box size:
//! - **rest**: F = I held from the stress-free state in the overdamped `default` scene (nothing
//!   happens: one residual evaluation is the floor);
//! - **strain**: the same scene, F₃₃ raised by 0.2 % per 1-s step (a smooth ramp);
//! - **cells**: the `homeostasis` scene at 0.5·10⁶ cells/ml (the count rounded up), F = I
//!   held, after the step in which the adhesions form: each step, the forces of every focal
//!   adhesion (65 per cell) change as the stress fibers contract, bind and let go.
//!
//! For each: the median wall time of a step (and each step's, the first of `rest` including the
//! symbolic analysis of the pattern), the Newton iterations, numeric factorisations and
//! GMRES iterations per step, and the ratio of the step's wall time to **one Cholesky
//! factorisation of the same matrix** (½(K+Kᵀ) of the last step's system matrix, stiffness +
//! drag/Δt; no condition estimate; the median of three), measured in the same process so
//! that the ratio holds on a loaded machine. The issue's reference: a step should cost less
//! than one factorisation on average. Peak memory (RSS) of the process at the end.
//!
//! With `--residuals`, each timed step's time split (assembly, numeric factorisation, condition
//! estimate, solves) and Newton history (‖r‖, ‖Δu‖, line-search α per iteration) go to stderr.
//!
//! ```text
//! cargo build --release --example step_cost
//! RAYON_NUM_THREADS=1 target/release/examples/step_cost --edges 40,100 --steps 5
//! ```

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use nalgebra::Matrix3;

use homeostat::linear_solver::{Factorization, LinearSolver, LinearSolverConfig};
use homeostat::model::RveGeometry;
use homeostat::network::{self, GeneratorConfig};
use homeostat::newton::{NewtonConfig, NonlinearProblem};
use homeostat::scene::{Protocol, Scene};
use homeostat::simulation::Simulation;

#[derive(Parser)]
struct Args {
    /// Box edges (µm).
    #[arg(long, value_delimiter = ',', default_value = "40,100")]
    edges: Vec<f64>,
    /// Steps timed per kind (medians over them).
    #[arg(long, default_value_t = 5)]
    steps: usize,
    /// Kinds to run (rest, strain, cells).
    #[arg(long, value_delimiter = ',', default_value = "rest,strain,cells")]
    kinds: Vec<String>,
    /// `solver.factorization_reuse`: extra GMRES work a kept factorisation may cost before it
    /// is replaced, in factorisations (0: a factorisation at every Newton iteration).
    #[arg(long, default_value_t = 0.0)]
    reuse: f64,
    /// `solver.factorization_reuse_across_steps`: keep it from one time step to the next.
    #[arg(long)]
    across_steps: bool,
    /// `NewtonConfig::keep_factorization_below` (default: the network solver's).
    #[arg(long)]
    keep_below: Option<f64>,
    /// Print every timed step's Newton history (‖r‖ before each solve, ‖Δu‖, line-search α).
    #[arg(long)]
    residuals: bool,
    /// `solver.predictor` (`affine`, `extrapolated`, `second_order`; default: the preset's).
    #[arg(long)]
    predictor: Option<String>,
    /// `solver.condense`: condense the fiber-interior nodes out before the factorisation
    /// (`true`, `false`; default: the preset's).
    #[arg(long)]
    condense: Option<bool>,
    /// Also time the reference Cholesky on all the pool's threads and check that its solution is
    /// bitwise the sequential one (for `LinearSolverConfig::parallel_from_flops`).
    #[arg(long)]
    parallel_check: bool,
    /// `LinearSolverConfig::parallel_from_flops`: factorisations of at least this many
    /// multiply–adds run on all the pool's threads (`inf`: always sequential; default: the
    /// network solver's threshold).
    #[arg(long)]
    parallel_from: Option<f64>,
}

/// What one kind of step cost, per step.
struct Cost {
    wall: Vec<f64>,
    newton: Vec<u64>,
    factorizations: Vec<usize>,
    krylov: Vec<usize>,
    /// One Cholesky factorisation of the last step's matrix (s).
    cholesky: f64,
    /// Focal adhesions at the end (cells).
    adhesions: f64,
}

fn median<T: Copy + PartialOrd>(v: &[T]) -> T {
    let mut v = v.to_vec();
    v.sort_by(|a, b| a.partial_cmp(b).expect("comparable"));
    v[v.len() / 2]
}

fn scene(name: &str, edge: f64, args: &Args) -> Result<Scene> {
    let mut s = Scene::preset(name).with_context(|| format!("no preset {name}"))?;
    s.solver.factorization_reuse = args.reuse;
    s.solver.factorization_reuse_across_steps = args.across_steps;
    if let Some(c) = args.condense {
        s.solver.condense = c;
    }
    if let Some(p) = &args.predictor {
        s.solver.predictor = toml::Value::String(p.clone())
            .try_into()
            .with_context(|| format!("--predictor {p}"))?;
    }
    s.rve.edge_length = edge;
    s.rve.concentration = 1.5;
    s.rve.seed = 1;
    s.output.plots = false;
    if let Some(cells) = s.effects.get_mut("cells") {
        cells.insert("density".into(), toml::Value::Float(5e5));
    }
    if let Protocol::Hold { duration } = &mut s.protocol {
        *duration = 1e6;
    }
    s.validate()?;
    Ok(s)
}

/// Times `steps` steps of `f_of(k)` over 1 s each, after `warm_up` untimed ones.
fn time_steps(
    sim: &mut Simulation,
    warm_up: usize,
    steps: usize,
    residuals: bool,
    keep_below: Option<f64>,
    parallel_check: bool,
    f_of: impl Fn(usize) -> Matrix3<f64>,
) -> Result<Cost> {
    sim.solver.newton_config().log_iterations = residuals;
    if let Some(k) = keep_below {
        sim.solver.newton_config().keep_factorization_below = k;
    }
    for k in 0..warm_up {
        sim.advance_under(&f_of(k), 1.0)?;
    }
    let mut cost = Cost {
        wall: Vec::new(),
        newton: Vec::new(),
        factorizations: Vec::new(),
        krylov: Vec::new(),
        cholesky: f64::NAN,
        adhesions: f64::NAN,
    };
    for k in warm_up..warm_up + steps {
        let before = sim.solver.linear_solver_counters();
        let c0 = sim.counters().clone();
        let t0 = Instant::now();
        let report = sim.advance_under(&f_of(k), 1.0)?;
        cost.wall.push(t0.elapsed().as_secs_f64());
        if residuals {
            let l1 = sim.solver.linear_solver_counters();
            let c1 = sim.counters();
            eprintln!(
                "step {k}: assembly {:.3} s, factorisations {:.3} s (in the linear solver {:.3} s, the condition estimate {:.3} s of it; taking the matrix {:.3} s), solves {:.3} s (linear solver {:.3} s, {} solves), wall {:.3} s",
                c1.assembly_seconds - c0.assembly_seconds,
                c1.factor_seconds - c0.factor_seconds,
                l1.factor_seconds - before.factor_seconds,
                l1.condition_seconds - before.condition_seconds,
                l1.matrix_seconds - before.matrix_seconds,
                c1.solve_seconds - c0.solve_seconds,
                l1.solve_seconds - before.solve_seconds,
                l1.solve_count - before.solve_count,
                cost.wall.last().expect("pushed")
            );
        }
        for r in &report.newton_log {
            eprintln!(
                "step {k} iteration {}: |r| {:.3e}, |du| {:.3e}, alpha {}{}",
                r.iteration,
                r.residual_norm,
                r.increment_norm,
                r.alpha,
                if r.factorized { ", factorised" } else { "" }
            );
        }
        let after = sim.solver.linear_solver_counters();
        cost.newton.push(report.newton_iterations);
        cost.factorizations
            .push(after.factor_count - before.factor_count);
        cost.krylov
            .push(after.krylov_iterations - before.krylov_iterations);
    }
    if residuals {
        let l = sim.solver.linear_solver_counters();
        eprintln!(
            "linear solver: {} DOFs, factorised dimension {}, nnz(factor) {}, {} nodes condensed, {:.3e} multiply–adds per factorisation on {} threads",
            l.dimension,
            l.reduced_dimension,
            l.nnz_factor,
            l.condensed_nodes,
            l.factor_flops as f64,
            l.factor_threads
        );
        if let Some((_, peak_mb)) = homeostat::study::measure::process_usage() {
            eprintln!("peak RSS before the reference Cholesky: {peak_mb:.0} MB");
        }
    }
    cost.cholesky = cholesky_seconds(sim, parallel_check)?;
    cost.adhesions = sim
        .effect_outputs()
        .iter()
        .find(|(n, _)| n == "cells.focal_adhesions")
        .map_or(f64::NAN, |(_, v)| *v);
    Ok(cost)
}

/// One Cholesky factorisation of ½(K+Kᵀ), K the system matrix of the last step at its
/// converged state (the median of three, s, sequential); with `parallel_check`, also on all
/// the pool's threads, printed with the multiply–adds and whether the solutions agree bitwise.
fn cholesky_seconds(sim: &mut Simulation, parallel_check: bool) -> Result<f64> {
    let state = sim.solver.state.clone();
    let rve = &mut sim.solver.rve;
    let n = rve.num_nodes() * 6;
    let mut r = vec![0.0; n];
    let mut k = vec![0.0; rve.block_pattern().nnz()];
    rve.evaluate(&state, 1.0, &mut r, Some(&mut k))?;
    let mut ls = LinearSolver::new(LinearSolverConfig {
        factorization: Factorization::Cholesky,
        krylov: None,
        min_rcond: None,
        reuse: None,
        condense: false,
        parallel_from_flops: None,
        ..NewtonConfig::network().linear_solver
    });
    let pattern = rve.block_pattern();
    ls.analyze(pattern.symbolic())?;
    let time = |ls: &mut LinearSolver| -> Result<(f64, Vec<f64>)> {
        let mut times = Vec::new();
        for _ in 0..3 {
            let t0 = Instant::now();
            ls.factor(pattern.matrix(&k))?;
            times.push(t0.elapsed().as_secs_f64());
        }
        let mut x = r.clone();
        ls.solve_in_place(&mut x)?;
        Ok((median(&times), x))
    };
    let (seq, x_seq) = time(&mut ls)?;
    if parallel_check {
        ls.set_par(faer::Par::rayon(0))?;
        let (par, x_par) = time(&mut ls)?;
        let same = x_seq
            .iter()
            .zip(&x_par)
            .all(|(a, b)| a.to_bits() == b.to_bits());
        println!(
            "  Cholesky of {} multiply–adds: {seq:.4} s sequential, {par:.4} s on {} threads ({:.2}×); solutions bitwise equal: {same}",
            ls.counters().factor_flops,
            rayon::current_num_threads(),
            seq / par
        );
    }
    Ok(seq)
}

fn main() -> Result<()> {
    let args = Args::parse();
    anyhow::ensure!(args.steps > 0, "--steps must be at least 1");
    println!(
        "factorisation reuse budget {} (0: a factorisation per Newton iteration), across steps: {}, predictor: {}, condensed: {}\n",
        args.reuse,
        args.across_steps,
        args.predictor.as_deref().unwrap_or("the preset's"),
        args.condense
            .map_or("the preset's".to_string(), |c| c.to_string())
    );
    println!("| box | nodes | DOFs | step | median wall (s) | each step's wall (s) | Newton its | factorisations | GMRES its | one Cholesky factorisation (s) | wall / Cholesky | FAs |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for &edge in &args.edges {
        let (net, _) = network::generate(&GeneratorConfig::cube(1.5, edge, 1), None)?;
        let geometry = RveGeometry::from_network(&net);
        for kind in &args.kinds {
            let (mut sim, warm_up, ramp) = match kind.as_str() {
                "rest" => (
                    Simulation::new(scene("default", edge, &args)?, &geometry)?,
                    0,
                    0.0,
                ),
                "strain" => (
                    Simulation::new(scene("default", edge, &args)?, &geometry)?,
                    1,
                    0.002,
                ),
                // Adhesions form in the second step: time from the third on.
                "cells" => (
                    Simulation::new(scene("homeostasis", edge, &args)?, &geometry)?,
                    2,
                    0.0,
                ),
                other => anyhow::bail!("unknown kind {other} (rest, strain, cells)"),
            };
            if let Some(from) = args.parallel_from {
                let from = (from.is_finite()).then_some(from.max(0.0) as usize);
                sim.solver.linear_solver().set_parallel_from_flops(from)?;
            }
            let dofs = sim.solver.rve.block_pattern().num_dofs();
            let cost = time_steps(
                &mut sim,
                warm_up,
                args.steps,
                args.residuals,
                args.keep_below,
                args.parallel_check,
                |k| {
                    let mut f = Matrix3::identity();
                    f[(2, 2)] += ramp * (k + 1) as f64;
                    f
                },
            )?;
            let wall = median(&cost.wall);
            println!(
                "| {edge} µm | {} | {dofs} | {kind} | {wall:.4} | {} | {} | {} | {} | {:.4} | {:.3} | {} |",
                net.nodes.len(),
                cost.wall
                    .iter()
                    .map(|w| format!("{w:.4}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                median(&cost.newton),
                median(&cost.factorizations),
                median(&cost.krylov),
                cost.cholesky,
                wall / cost.cholesky,
                if cost.adhesions.is_nan() {
                    "–".to_string()
                } else {
                    format!("{}", cost.adhesions)
                }
            );
        }
    }
    if let Some((_, peak_mb)) = homeostat::study::measure::process_usage() {
        println!("\npeak RSS of the process: {peak_mb:.0} MB");
    }
    Ok(())
}
