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
//! cargo run --release --example homeostasis -- --edge 100 --counts 1,2,3 --seeds 1,2,3 \
//!     --duration 150 --out target/e3                # E3: cell density (and E6: field.*)
//! cargo run --release --example homeostasis -- --edge 100 --counts 1 \
//!     --concentrations 1.0,1.5,2.0 --seeds 1,2,3 --duration 150 --out target/e4   # E4: collagen
//! ```
//! Writes `runs.csv` (a row per run, rewritten after every run; runs already in it are skipped,
//! so a stopped sweep resumes), `traces.csv` (p, P₁₁, P₂₂, P₃₃ and the cell outputs at every
//! step of every run), `homeostasis.png` (p against time: each case's mean over its seeds with
//! a band of ± one standard deviation, and every run thin), `summary.md` (per case: the
//! readings' mean ± standard deviation over the seeds, and whether the plateau held: the range
//! of p over the last `--plateau-window` seconds against its mean), and for experiment E6
//! (the matrix displacements around the cells at the end of each run) `field.csv` (|u| of the
//! fiber nodes in shells of `--field-bin` µm around the nearest cell centre, per run),
//! `field.png` (the profile's mean and band over the seeds), `field.md` (magnitude, reach and
//! decay exponent) and `field_map_*.png` (|u| in a slab through the first cell, per run). The
//! seed keys the network and the cells' random streams together. Several output directories
//! of one sweep (run side by side) are merged by concatenating their CSV files (without the
//! repeated headers) into one directory and running the command there with
//! `--summarise-only`: the summaries and plots are made of all the runs found.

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
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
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
    /// Shell width of the displacement profile around the cells (µm; experiment E6).
    #[arg(long, default_value_t = 2.0)]
    field_bin: f64,
    /// The plateau test's window (s): the range of p over the run's last this many seconds,
    /// against its mean, is reported (the plateau holds when it is below 2 %).
    #[arg(long, default_value_t = 100.0)]
    plateau_window: f64,
    /// Run nothing: make the summaries and plots of the runs already in `--out` (a merged
    /// directory, or a sweep stopped part-way).
    #[arg(long)]
    summarise_only: bool,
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

/// R + ΔR of the preset's cells (µm): where the far field the decay exponent is fitted to
/// begins.
fn shell_outer_radius() -> Result<f64> {
    let s = Scene::preset("homeostasis").context("the homeostasis preset is missing")?;
    let cells = s.effects.get("cells").context("the preset has no cells")?;
    let get = |k: &str| {
        cells
            .get(k)
            .and_then(toml::Value::as_float)
            .with_context(|| format!("effects.cells.{k} of the preset"))
    };
    Ok(get("radius")? + get("shell")?)
}

fn output(sim: &Simulation, name: &str) -> f64 {
    sim.effect_outputs()
        .iter()
        .find(|(n, _)| n == name)
        .map_or(f64::NAN, |(_, v)| *v)
}

fn run_case(
    args: &Args,
    case: &Case,
    traces: &mut String,
    field: &mut String,
) -> Result<(Run, Trace)> {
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
    let (rve, state) = (&sim.solver.rve, &sim.solver.state);
    for b in homeostat::study::displacement_profile(rve, state, args.field_bin)? {
        writeln!(
            field,
            "{},{},{},{},{},{},{:.6e},{:.6e}",
            case.concentration,
            case.cells.label(),
            case.seed,
            b.r_lo,
            b.r_hi,
            b.nodes,
            b.mean,
            b.max
        )?;
    }
    let map = args.out.join(format!(
        "field_map_rho{}_{}_seed{}.png",
        case.concentration,
        case.cells.label().replace('=', ""),
        case.seed
    ));
    field_map(rve, state, &map)?;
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

/// Fills the band mean ± standard deviation of `pts` (x, mean, sd), its lower edge at least
/// `floor`.
fn draw_band(
    chart: &mut ChartContext<'_, BitMapBackend<'_>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    pts: &[(f64, f64, f64)],
    floor: f64,
    color: RGBAColor,
) -> Result<()> {
    let upper = pts.iter().map(|p| (p.0, p.1 + p.2));
    let lower = pts.iter().rev().map(|p| (p.0, (p.1 - p.2).max(floor)));
    chart.draw_series(std::iter::once(Polygon::new(
        upper.chain(lower).collect::<Vec<_>>(),
        color.mix(0.2).filled(),
    )))?;
    Ok(())
}

/// A white bitmap of `size` pixels at `path`, with the plots' font registered.
fn canvas(path: &Path, size: (u32, u32)) -> Result<DrawingArea<BitMapBackend<'_>, Shift>> {
    anyhow::ensure!(
        homeostat::plot_font::register_sans_serif(),
        "the plot font could not be registered"
    );
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    Ok(root)
}

fn plot(traces: &[(String, Trace)], path: &Path) -> Result<()> {
    let root = canvas(path, (900, 600))?;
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
    for (k, (case, runs)) in by_case(traces).into_iter().enumerate() {
        let c = Palette99::pick(k).to_rgba();
        for t in &runs {
            chart.draw_series(LineSeries::new(
                t.t.iter().copied().zip(t.p.iter().copied()),
                c.mix(0.35).stroke_width(1),
            ))?;
        }
        let series: Vec<&[f64]> = runs.iter().map(|t| t.p.as_slice()).collect();
        let (m, sd) = band(&series);
        let time = &runs[0].t[..m.len()];
        if runs.len() > 1 {
            let pts: Vec<(f64, f64, f64)> = time
                .iter()
                .zip(m.iter().zip(&sd))
                .map(|(t, (m, s))| (*t, *m, *s))
                .collect();
            draw_band(&mut chart, &pts, f64::NEG_INFINITY, c)?;
        }
        chart
            .draw_series(LineSeries::new(
                time.iter().copied().zip(m.iter().copied()),
                c.stroke_width(3),
            ))?
            .label(format!("{case}: mean of {} seeds", runs.len()))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(3)));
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

/// |u| of the fiber nodes within ±3 µm (periodic) of the first cell's centre plane z = z_c, at
/// their reference (x, y), coloured from blue (0) to red (the slab's largest |u|), with the
/// cell's binding shell [R − ΔR, R + ΔR] drawn around it.
fn field_map(
    rve: &homeostat::rve::Rve,
    state: &homeostat::state::RveState,
    path: &Path,
) -> Result<()> {
    use homeostat::study::displacement::{cell_centres, fiber_displacements};
    let centres = cell_centres(rve, state);
    let Some(c) = centres.first() else {
        return Ok(());
    };
    let l = rve.model.box_lengths;
    let (x0, w) = fiber_displacements(rve, state);
    let wrap = |v: f64, l: f64| v - (v / l).floor() * l;
    let slab: Vec<(f64, f64, f64)> = x0
        .iter()
        .zip(&w)
        .filter(|(x, _)| {
            let dz = x.z - c.z;
            (dz - (dz / l.z).round() * l.z).abs() < 3.0
        })
        .map(|(x, u)| (wrap(x.x, l.x), wrap(x.y, l.y), u.norm()))
        .collect();
    let umax = slab.iter().map(|p| p.2).fold(1e-12, f64::max);
    let root = canvas(path, (760, 700))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("|u| of fiber nodes within 3 µm of the cell's plane (max {umax:.2} µm)"),
            ("sans-serif", 18),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..l.x, 0.0..l.y)?;
    chart
        .configure_mesh()
        .x_desc("X₁ (µm)")
        .y_desc("X₂ (µm)")
        .draw()?;
    chart.draw_series(slab.iter().map(|&(x, y, u)| {
        let h = 0.66 * (1.0 - (u / umax).clamp(0.0, 1.0));
        Circle::new((x, y), 2, HSLColor(h, 0.9, 0.45).filled())
    }))?;
    let (cx, cy) = (wrap(c.x, l.x), wrap(c.y, l.y));
    for r in [9.0, 15.0] {
        chart.draw_series(LineSeries::new(
            (0..=90).map(|k| {
                let a = k as f64 / 90.0 * std::f64::consts::TAU;
                (cx + r * a.cos(), cy + r * a.sin())
            }),
            BLACK.stroke_width(1),
        ))?;
    }
    root.present()?;
    Ok(())
}

/// The readings of `runs.csv` and `traces.csv` grouped by case (concentration, cells), seeds
/// pooled: their mean ± sample standard deviation, and the plateau test of each run.
fn summary(rows: &[String], traces: &[(String, Trace)], window: f64) -> String {
    let mut groups: Vec<(String, Vec<Vec<f64>>, Vec<f64>)> = Vec::new();
    for r in rows {
        let f: Vec<&str> = r.split(',').collect();
        let group = format!("{} | {}", f[1], f[2]);
        let num = |k: usize| {
            f.get(k)
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        let values = vec![
            num(4),
            num(5),
            num(6),
            num(7),
            num(8),
            num(12),
            num(13),
            num(14),
            num(17) / num(16),
            num(19),
        ];
        let key = format!("{},{},{}", f[1], f[2], f[3]);
        let drift = traces
            .iter()
            .find(|(k, _)| *k == key)
            .map_or(f64::NAN, |(_, t)| plateau_drift(t, window));
        match groups.iter_mut().find(|g| g.0 == group) {
            Some(g) => {
                g.1.push(values);
                g.2.push(drift);
            }
            None => groups.push((group, vec![values], vec![drift])),
        }
    }
    let mut out = format!(
        "| ρ (mg/ml) | cells given | seeds | nodes | cells | plateau p (Pa) | initial slope (Pa/s) | t90 (s) | range of p over the last {window} s / mean (largest of the seeds) | FAs / clusters / integrins at the end | Newton its per step | wall per run (s) |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n"
    );
    for (group, runs, drift) in &groups {
        let col = |k: usize| {
            let v: Vec<f64> = runs.iter().map(|r| r[k]).collect();
            homeostat::study::mean_std(&v)
        };
        let pm = |k: usize| {
            let (m, s) = col(k);
            if s.is_nan() {
                format!("{m:.3e}")
            } else {
                format!("{m:.3e} ± {s:.1e}")
            }
        };
        let worst = drift.iter().copied().fold(f64::NAN, f64::max);
        let _ = writeln!(
            out,
            "| {group} | {} | {:.0} | {:.0} | {} | {} | {:.1} ± {:.1} | {:.2} % | {:.0} / {:.0} / {:.0} | {:.1} | {:.0} |",
            runs.len(),
            col(0).0,
            col(1).0,
            pm(2),
            pm(3),
            col(4).0,
            col(4).1,
            100.0 * worst,
            col(5).0,
            col(6).0,
            col(7).0,
            col(8).0,
            col(9).0
        );
    }
    out
}

/// Range of p over the trace's last `window` seconds, over |its mean there| (NaN if the trace
/// is shorter than the window).
fn plateau_drift(t: &Trace, window: f64) -> f64 {
    let Some(&end) = t.t.last() else {
        return f64::NAN;
    };
    if end < window {
        return f64::NAN;
    }
    let tail: Vec<f64> =
        t.t.iter()
            .zip(&t.p)
            .filter(|(s, _)| **s >= end - window - 1e-9)
            .map(|(_, p)| *p)
            .collect();
    let mean = tail.iter().sum::<f64>() / tail.len() as f64;
    let (lo, hi) = tail
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(*v), b.max(*v))
        });
    (hi - lo) / mean.abs()
}

/// The traces in `traces.csv` text, keyed `concentration,cells,seed` as written.
fn parse_traces(text: &str) -> Vec<(String, Trace)> {
    let mut out: Vec<(String, Trace)> = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (Some(t), Some(p)) = (
            f.get(4).and_then(|v| v.parse::<f64>().ok()),
            f.get(5).and_then(|v| v.parse::<f64>().ok()),
        ) else {
            continue;
        };
        let key = f[..3].join(",");
        if out.last().map(|(k, _)| k != &key).unwrap_or(true) {
            out.push((
                key.clone(),
                Trace {
                    t: vec![0.0],
                    p: vec![0.0],
                },
            ));
        }
        let tr = &mut out.last_mut().expect("pushed").1;
        tr.t.push(t);
        tr.p.push(p);
    }
    out
}

/// Groups keyed runs by their case (the key without the seed: "ρ mg/ml, cells"), in order of
/// appearance.
fn by_case<T>(runs: &[(String, T)]) -> Vec<(String, Vec<&T>)> {
    let mut groups: Vec<(String, Vec<&T>)> = Vec::new();
    for (key, v) in runs {
        let f: Vec<&str> = key.split(',').collect();
        let case = format!("{} mg/ml, {}", f[0], f.get(1).unwrap_or(&""));
        match groups.iter_mut().find(|g| g.0 == case) {
            Some(g) => g.1.push(v),
            None => groups.push((case, vec![v])),
        }
    }
    groups
}

/// Mean and sample standard deviation over the seeds, index by index, of the first
/// `len` values of each series (the shortest series' length).
fn band(series: &[&[f64]]) -> (Vec<f64>, Vec<f64>) {
    let len = series.iter().map(|s| s.len()).min().unwrap_or(0);
    (0..len)
        .map(|i| {
            let v: Vec<f64> = series.iter().map(|s| s[i]).collect();
            let (m, sd) = homeostat::study::mean_std(&v);
            (m, if sd.is_nan() { 0.0 } else { sd })
        })
        .unzip()
}

/// One run's E6 profile: its key and, per shell, (r_mid, mean |u|, max |u|) in µm.
type Profile = (String, Vec<(f64, f64, f64)>);

/// The E6 profiles of `field.csv` text, per run.
fn parse_field(text: &str) -> Vec<Profile> {
    let mut out: Vec<Profile> = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |k: usize| {
            f.get(k)
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        if f.len() < 8 {
            continue;
        }
        let key = f[..3].join(",");
        if out.last().map(|(k, _)| k != &key).unwrap_or(true) {
            out.push((key.clone(), Vec::new()));
        }
        let row = (0.5 * (num(3) + num(4)), num(6), num(7));
        out.last_mut().expect("pushed").1.push(row);
    }
    out
}

/// Per case: the profile's mean and band over the seeds (plot), and its readings — the peak
/// shell mean |u| and where it lies, the largest |u| of any node within the binding shell and
/// anywhere (means over the seeds), the mean |u| at 30 µm, the
/// reach (the outermost shell whose mean |u| is still ≥ 10 % of the peak) and the decay
/// exponent n of mean |u| ∝ r⁻ⁿ fitted (least squares in log–log) over the shells from
/// `r_fit` to half the box edge.
fn field_summary(profiles: &[Profile], r_fit: f64, half_edge: f64, path: &Path) -> Result<String> {
    let mut out = String::from("| case | seeds | peak shell mean ‖u‖ (µm) at r (µm) | largest node ‖u‖ within R + ΔR (µm) | largest node ‖u‖ anywhere (µm) | mean ‖u‖ at r = 30 µm (µm) | reach: mean ‖u‖ ≥ 10 % of the peak out to (µm) | decay exponent n, ‖u‖ ∝ r⁻ⁿ (r = R + ΔR … L/2) |\n|---|---|---|---|---|---|---|---|\n");
    let root = canvas(path, (900, 600))?;
    let rmax = profiles
        .iter()
        .flat_map(|(_, p)| p.last().map(|r| r.0))
        .fold(1.0, f64::max);
    let umax = profiles
        .iter()
        .flat_map(|(_, p)| p.iter().map(|r| r.1))
        .filter(|u| u.is_finite())
        .fold(1e-9, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Matrix displacement around the cells (E6): mean |u| per shell",
            ("sans-serif", 22),
        )
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(75)
        .build_cartesian_2d(0.0..rmax, 0.0..umax * 1.15)?;
    chart
        .configure_mesh()
        .x_desc("distance from the nearest cell centre r (µm)")
        .y_desc("mean |u| of the fiber nodes (µm)")
        .draw()?;
    for (k, (case, runs)) in by_case(profiles).into_iter().enumerate() {
        let r: Vec<f64> = runs[0].iter().map(|b| b.0).collect();
        let means: Vec<Vec<f64>> = runs
            .iter()
            .map(|p| p.iter().map(|b| b.1).collect())
            .collect();
        // The largest |u| of any node within the binding shell (r ≤ R + ΔR), and anywhere.
        let largest = |within: f64| -> Vec<f64> {
            runs.iter()
                .map(|p| {
                    p.iter()
                        .filter(|b| b.0 <= within)
                        .map(|b| b.2)
                        .filter(|u| u.is_finite())
                        .fold(0.0, f64::max)
                })
                .collect()
        };
        let (near, anywhere) = (largest(r_fit), largest(f64::INFINITY));
        let refs: Vec<&[f64]> = means.iter().map(|m| m.as_slice()).collect();
        let (m, sd) = band(&refs);
        let pts: Vec<(f64, f64, f64)> = r
            .iter()
            .zip(m.iter().zip(&sd))
            .map(|(r, (m, s))| (*r, *m, *s))
            .filter(|p| p.1.is_finite())
            .collect();
        let c = Palette99::pick(k).to_rgba();
        draw_band(&mut chart, &pts, 0.0, c)?;
        chart
            .draw_series(LineSeries::new(
                pts.iter().map(|p| (p.0, p.1)),
                c.stroke_width(2),
            ))?
            .label(format!("{case} ({} seeds)", runs.len()))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
        let (peak_r, peak) =
            pts.iter().fold(
                (f64::NAN, 0.0),
                |a, p| if p.1 > a.1 { (p.0, p.1) } else { a },
            );
        let reach = pts
            .iter()
            .filter(|p| p.1 >= 0.1 * peak)
            .map(|p| p.0)
            .fold(f64::NAN, f64::max);
        let at30 = pts.iter().find(|p| p.0 >= 30.0).map_or(f64::NAN, |p| p.1);
        let fit: Vec<(f64, f64)> = pts
            .iter()
            .filter(|p| p.0 >= r_fit && p.0 <= half_edge && p.1 > 0.0)
            .map(|p| (p.0.ln(), p.1.ln()))
            .collect();
        let n = -least_squares_slope(&fit);
        let pm = |v: &[f64]| {
            let (m, s) = homeostat::study::mean_std(v);
            format!("{m:.2} ± {:.2}", if s.is_nan() { 0.0 } else { s })
        };
        let _ = writeln!(
            out,
            "| {case} | {} | {peak:.3} at {peak_r:.0} | {} | {} | {at30:.3} | {reach:.0} | {n:.2} |",
            runs.len(),
            pm(&near),
            pm(&anywhere),
        );
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(out)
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
    let field_path = args.out.join("field.csv");
    let mut field_text = std::fs::read_to_string(&field_path).unwrap_or_else(|_| {
        "concentration_mg_per_ml,cells_given,seed,r_lo_um,r_hi_um,nodes,mean_u_um,max_u_um\n".into()
    });
    let mut table = String::new();
    let concentrations: &[f64] = if args.summarise_only {
        &[]
    } else {
        &args.concentrations
    };
    for &concentration in concentrations {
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
                let (run, _) = run_case(&args, &case, &mut traces_text, &mut field_text)?;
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
                std::fs::write(&field_path, &field_text)?;
            }
        }
    }
    let traces = parse_traces(&traces_text);
    if !traces.is_empty() {
        plot(&traces, &args.out.join("homeostasis.png"))?;
    }
    let summary = summary(&rows, &traces, args.plateau_window);
    std::fs::write(args.out.join("summary.md"), &summary)?;
    let profiles = parse_field(&field_text);
    if !profiles.is_empty() {
        let fields = field_summary(
            &profiles,
            shell_outer_radius()?,
            0.5 * args.edge,
            &args.out.join("field.png"),
        )?;
        std::fs::write(args.out.join("field.md"), &fields)?;
        println!("{fields}");
    }
    println!("{summary}");
    println!("| ρ (mg/ml) | cells given | seed | nodes | cells | plateau p (Pa) | initial slope (Pa/s) | t90 (s) | FAs / clusters / integrins at the end | integrin force (pN) | wall (s) |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    print!("{table}");
    Ok(())
}
