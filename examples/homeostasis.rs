//! Experiments E3 and E4 of docs/MODEL.md §7 (paper §3.3, Figs. 8–9): mechanical homeostasis of
//! cells in a constrained gel. For every cell count (or density), collagen concentration and
//! seed, the shipped scene `scenes/homeostasis.toml` (the RVE held at F = I in water, cells
//! binding to the fibers and pulling through contracting stress fibers) is run on a generated
//! network, and the homeostatic tension is read off the trace of the mean normal stress
//! p = tr(P)/3 (Pa):
//! - plateau: the mean of p over the last 20 % of the run;
//! - initial slope: the least-squares slope of p over the first `--slope-window` seconds;
//! - t90: the first time p reaches 90 % of the plateau.
//!
//! ```text
//! cargo run --release --example homeostasis -- --edge 100 --counts 1,2,4 --seeds 1,2,3 \
//!     --duration 300 --out target/e3                                   # E3: cell density
//! cargo run --release --example homeostasis -- --edge 100 --counts 2 --concentrations 1,1.5,2 \
//!     --seeds 1,2,3 --duration 300 --out target/e4                     # E4: collagen
//! ```
//! Writes `runs.csv` (a row per run, rewritten after every run; runs already in it are skipped,
//! so a stopped sweep resumes), `traces.csv` (p, P₁₁, P₂₂, P₃₃ and the cell outputs at every
//! step of every run) and `homeostasis.png` (p against time), and prints the Markdown table of
//! docs/VALIDATION.md. The seed keys the network and the cells' random streams together.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use homeostat::model::RveGeometry;
use homeostat::network::{self, GeneratorConfig};
use homeostat::scene::{Protocol, Scene};
use homeostat::simulation::Simulation;
use indicatif::{ProgressBar, ProgressStyle};
use plotters::prelude::*;

#[derive(Parser)]
struct Args {
    /// RVE edge length (µm).
    #[arg(long, default_value_t = 100.0)]
    edge: f64,
    /// Collagen concentrations (mg/ml).
    #[arg(long, value_delimiter = ',', default_value = "1.5")]
    concentrations: Vec<f64>,
    /// Cell counts (placed at random, seeded); exclusive with --densities.
    #[arg(long, value_delimiter = ',', conflicts_with = "densities")]
    counts: Vec<u32>,
    /// Cell densities (cells/ml; the count is density × volume rounded up).
    #[arg(long, value_delimiter = ',')]
    densities: Vec<f64>,
    /// Seeds (network generator and cells' random streams).
    #[arg(long, value_delimiter = ',', default_value = "1")]
    seeds: Vec<u64>,
    /// Duration of the hold (s).
    #[arg(long, default_value_t = 300.0)]
    duration: f64,
    /// Internal time step (s); default the scene's.
    #[arg(long)]
    time_step: Option<f64>,
    /// Window of the initial slope (s).
    #[arg(long, default_value_t = 60.0)]
    slope_window: f64,
    /// Output directory.
    #[arg(long, default_value = "target/homeostasis")]
    out: PathBuf,
}

/// One run's case: what distinguishes it from the others.
#[derive(Clone, Debug, PartialEq)]
struct Case {
    concentration: f64,
    cells: CellAmount,
    seed: u64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum CellAmount {
    Count(u32),
    Density(f64),
}

impl CellAmount {
    fn label(&self) -> String {
        match self {
            CellAmount::Count(n) => format!("count={n}"),
            CellAmount::Density(d) => format!("density={d:e}"),
        }
    }
}

#[derive(Clone, Debug)]
struct Run {
    case: Case,
    nodes: usize,
    cells: f64,
    plateau: f64,
    slope: f64,
    t90: f64,
    final_p: [f64; 3],
    clusters: f64,
    integrins: f64,
    adhesions: f64,
    integrin_force_mean: f64,
    steps: u64,
    newton_iterations: u64,
    step_cuts: u64,
    wall: f64,
}

struct Trace {
    t: Vec<f64>,
    p: Vec<f64>,
}

fn scene(args: &Args, case: &Case) -> Result<Scene> {
    let mut s = Scene::preset("homeostasis").context("the homeostasis preset is missing")?;
    s.rve.edge_length = args.edge;
    s.rve.concentration = case.concentration;
    s.rve.seed = case.seed;
    s.protocol = Protocol::Hold {
        duration: args.duration,
    };
    if let Some(dt) = args.time_step {
        s.solver.time_step = dt;
    }
    let cells = s
        .effects
        .get_mut("cells")
        .context("the preset has no cells")?;
    cells.remove("density");
    match case.cells {
        CellAmount::Count(n) => cells.insert("count".into(), toml::Value::Integer(n.into())),
        CellAmount::Density(d) => cells.insert("density".into(), toml::Value::Float(d)),
    };
    s.output.plots = false;
    s.validate()?;
    Ok(s)
}

fn output(sim: &Simulation, name: &str) -> f64 {
    sim.effect_outputs()
        .iter()
        .find(|(n, _)| n == name)
        .map_or(f64::NAN, |(_, v)| *v)
}

fn run_case(args: &Args, case: &Case, traces: &mut String) -> Result<(Run, Trace)> {
    let scene = scene(args, case)?;
    let cfg = GeneratorConfig::cube(case.concentration, args.edge, case.seed);
    let net = network::generate(&cfg, None)?.0;
    let t0 = Instant::now();
    let mut sim = Simulation::new(scene, &RveGeometry::from_network(&net))?;
    let bar = ProgressBar::new((args.duration * 1000.0).round() as u64);
    bar.set_style(ProgressStyle::with_template(
        "{prefix} [{bar:30}] {msg} {elapsed_precise} (eta {eta})",
    )?);
    bar.set_prefix(format!(
        "ρ = {} mg/ml, {}, seed {}",
        case.concentration,
        case.cells.label(),
        case.seed
    ));
    let mut trace = Trace {
        t: vec![0.0],
        p: vec![0.0],
    };
    while !sim.finished() {
        sim.step()?;
        let p = sim.stress()?;
        let mean = p.trace() / 3.0;
        trace.t.push(sim.time());
        trace.p.push(mean);
        writeln!(
            traces,
            "{},{},{},{},{:.6},{:.6e},{:.6e},{:.6e},{:.6e},{},{},{},{:.6e}",
            case.concentration,
            case.cells.label(),
            case.seed,
            sim.step_index(),
            sim.time(),
            mean,
            p[(0, 0)],
            p[(1, 1)],
            p[(2, 2)],
            output(&sim, "cells.focal_adhesions"),
            output(&sim, "cells.clusters"),
            output(&sim, "cells.integrins"),
            output(&sim, "cells.tension"),
        )?;
        bar.set_position((sim.time() * 1000.0).round() as u64);
        bar.set_message(format!("p = {mean:.3e} Pa"));
    }
    bar.finish_and_clear();
    let p = sim.stress()?;
    let (plateau, t90) = homeostat::study::homeostasis_readings(&trace.t, &trace.p);
    let t90 = t90.unwrap_or(f64::NAN);
    let window: Vec<(f64, f64)> = trace
        .t
        .iter()
        .zip(&trace.p)
        .filter(|(t, _)| **t <= args.slope_window)
        .map(|(t, p)| (*t, *p))
        .collect();
    let slope = least_squares_slope(&window);
    let c = sim.counters();
    Ok((
        Run {
            case: case.clone(),
            nodes: net.nodes.len(),
            cells: output(&sim, "cells.count"),
            plateau,
            slope,
            t90,
            final_p: [p[(0, 0)], p[(1, 1)], p[(2, 2)]],
            clusters: output(&sim, "cells.clusters"),
            integrins: output(&sim, "cells.integrins"),
            adhesions: output(&sim, "cells.focal_adhesions"),
            integrin_force_mean: output(&sim, "cells.integrin_force_mean"),
            steps: sim.step_index(),
            newton_iterations: c.newton_iterations,
            step_cuts: c.step_cuts,
            wall: t0.elapsed().as_secs_f64(),
        },
        trace,
    ))
}

/// Slope of the least-squares line through the points.
fn least_squares_slope(pts: &[(f64, f64)]) -> f64 {
    let n = pts.len() as f64;
    if pts.len() < 2 {
        return f64::NAN;
    }
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    sxy / sxx
}

const HEADER: &str = "edge_um,concentration_mg_per_ml,cells_given,seed,nodes,cells,plateau_Pa,initial_slope_Pa_per_s,t90_s,P11_Pa,P22_Pa,P33_Pa,focal_adhesions,clusters,integrins,integrin_force_mean_pN,steps,newton_iterations,step_cuts,wall_s";

fn csv_row(edge: f64, r: &Run) -> String {
    format!(
        "{edge},{},{},{},{},{},{:.6e},{:.6e},{},{:.6e},{:.6e},{:.6e},{},{},{},{:.4},{},{},{},{:.1}",
        r.case.concentration,
        r.case.cells.label(),
        r.case.seed,
        r.nodes,
        r.cells,
        r.plateau,
        r.slope,
        r.t90,
        r.final_p[0],
        r.final_p[1],
        r.final_p[2],
        r.adhesions,
        r.clusters,
        r.integrins,
        r.integrin_force_mean,
        r.steps,
        r.newton_iterations,
        r.step_cuts,
        r.wall
    )
}

/// Rows of an existing runs.csv, keyed by (concentration, cells, seed) as written.
fn previous_rows(path: &Path, edge: f64) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Vec::new();
    };
    text.lines()
        .skip(1)
        .filter(|l| l.split(',').next().and_then(|e| e.parse::<f64>().ok()) == Some(edge))
        .map(str::to_string)
        .collect()
}

fn key(row: &str) -> String {
    row.split(',').skip(1).take(3).collect::<Vec<_>>().join(",")
}

fn plot(traces: &[(String, Trace)], path: &Path) -> Result<()> {
    anyhow::ensure!(
        homeostat::plot_font::register_sans_serif(),
        "the plot font could not be registered"
    );
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let tmax = traces
        .iter()
        .flat_map(|(_, t)| t.t.last().copied())
        .fold(1.0, f64::max);
    let pmax = traces
        .iter()
        .flat_map(|(_, t)| t.p.iter().copied())
        .fold(1e-12, f64::max);
    let pmin = traces
        .iter()
        .flat_map(|(_, t)| t.p.iter().copied())
        .fold(0.0, f64::min);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Homeostatic tension: mean normal stress at F = I",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(0.0..tmax, pmin..pmax * 1.1)?;
    chart
        .configure_mesh()
        .x_desc("time t (s)")
        .y_desc("p = tr(P)/3 (Pa)")
        .draw()?;
    for (k, (label, t)) in traces.iter().enumerate() {
        let c = Palette99::pick(k).to_rgba();
        chart
            .draw_series(LineSeries::new(
                t.t.iter().copied().zip(t.p.iter().copied()),
                c.stroke_width(2),
            ))?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerRight)
        .draw()?;
    root.present()?;
    Ok(())
}

fn main() -> Result<()> {
    let args = Args::parse();
    anyhow::ensure!(
        !args.counts.is_empty() || !args.densities.is_empty(),
        "give --counts or --densities"
    );
    std::fs::create_dir_all(&args.out)?;
    let amounts: Vec<CellAmount> = if args.counts.is_empty() {
        args.densities
            .iter()
            .map(|&d| CellAmount::Density(d))
            .collect()
    } else {
        args.counts.iter().map(|&n| CellAmount::Count(n)).collect()
    };
    let runs_path = args.out.join("runs.csv");
    let mut rows = previous_rows(&runs_path, args.edge);
    let mut traces_text = std::fs::read_to_string(args.out.join("traces.csv")).unwrap_or_else(|_| {
        "concentration_mg_per_ml,cells_given,seed,step,time_s,p_Pa,P11_Pa,P22_Pa,P33_Pa,focal_adhesions,clusters,integrins,tension_pN\n".into()
    });
    let mut traces: Vec<(String, Trace)> = Vec::new();
    let mut table = String::new();
    for &concentration in &args.concentrations {
        for &cells in &amounts {
            for &seed in &args.seeds {
                let case = Case {
                    concentration,
                    cells,
                    seed,
                };
                let k = format!("{concentration},{},{seed}", cells.label());
                if rows.iter().any(|r| key(r) == k) {
                    eprintln!("skipping {k}: in {}", runs_path.display());
                    continue;
                }
                let (run, trace) = run_case(&args, &case, &mut traces_text)?;
                writeln!(
                    table,
                    "| {concentration} | {} | {seed} | {} | {} | {:.3e} | {:.3e} | {:.0} | {} / {} / {} | {:.1} | {:.0} |",
                    cells.label(),
                    run.nodes,
                    run.cells,
                    run.plateau,
                    run.slope,
                    run.t90,
                    run.adhesions,
                    run.clusters,
                    run.integrins,
                    run.integrin_force_mean,
                    run.wall
                )?;
                eprintln!("{}", table.lines().last().unwrap_or_default());
                rows.push(csv_row(args.edge, &run));
                let mut text = String::from(HEADER);
                text.push('\n');
                for r in &rows {
                    text.push_str(r);
                    text.push('\n');
                }
                std::fs::write(&runs_path, text)?;
                std::fs::write(args.out.join("traces.csv"), &traces_text)?;
                traces.push((
                    format!("ρ {concentration}, {}, seed {seed}", cells.label()),
                    trace,
                ));
            }
        }
    }
    if !traces.is_empty() {
        plot(&traces, &args.out.join("homeostasis.png"))?;
    }
    println!("| ρ (mg/ml) | cells given | seed | nodes | cells | plateau p (Pa) | initial slope (Pa/s) | t90 (s) | FAs / clusters / integrins at the end | integrin force (pN) | wall (s) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    print!("{table}");
    Ok(())
}
