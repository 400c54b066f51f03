//! Experiment E5 of docs/MODEL.md §7 (paper §3.3.3): residual matrix tension (RMT). Cells in a
//! gel held at F = I contract it to a homeostatic tension while fiber–fiber crosslinkers form in
//! the deformed network; at the disruption time the cells stop binding (k_on^{c−f} = 0), their
//! adhesions dissolve, and the tension left is held by the linkers formed meanwhile. For every
//! case — no linkers, transient linkers of several k_off,0, covalent linkers — and seed, the
//! shipped scene `scenes/residual_tension.toml` is run on a generated network; the trace of the
//! mean normal stress p = tr(P)/3 is read as the fraction of the homeostatic stress p_h (the mean
//! of p over the last 10 s before the disruption) left at fixed times after it.
//!
//! ```text
//! cargo run --release --example residual_tension -- --edge 60 --seeds 1,2,3 --out target/e5
//! ```
//! After the disruption, once the adhesions have dissolved (`--settle` s at the scene's Δt), the
//! run continues with the larger step `--relax-step`: the fibers and the fluid relax within a
//! fraction of a second, so what follows is the slow bond turnover, and the event probabilities
//! 1 − exp(−kΔt) are exact for any Δt. Writes `runs.csv` (a row per run, rewritten after every
//! run; runs already in it are skipped, so a stopped sweep resumes), `traces.csv` (p and the
//! linker and cell counts at every step) and `residual_tension.png` (p/p_h against time, mean
//! and min–max band over the seeds), and prints the Markdown table of docs/VALIDATION.md.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use homeostat::model::RveGeometry;
use homeostat::network::{self, GeneratorConfig};
use homeostat::scene::{Protocol, Scene};
use homeostat::simulation::Simulation;
use homeostat::study::homeostatic_tension_before;
use nalgebra::Matrix3;
use plotters::prelude::*;

#[derive(Parser)]
struct Args {
    /// RVE edge length (µm).
    #[arg(long, default_value_t = 60.0)]
    edge: f64,
    /// Number of cells.
    #[arg(long, default_value_t = 2)]
    cells: u32,
    /// Seeds (network generator, cell placement and every random stream).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    seeds: Vec<u64>,
    /// Cases: `none`, `covalent` or k_off,0 in 1/s (transient).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "none,1e-3,3e-4,1e-4,covalent"
    )]
    cases: Vec<String>,
    /// Disruption time (s): the cells bind until then.
    #[arg(long, default_value_t = 60.0)]
    disrupt: f64,
    /// Time after the disruption at the scene's Δt, while the adhesions dissolve (s).
    #[arg(long, default_value_t = 20.0)]
    settle: f64,
    /// Time step after that (s).
    #[arg(long, default_value_t = 50.0)]
    relax_step: f64,
    /// End of the run (s).
    #[arg(long, default_value_t = 3060.0)]
    duration: f64,
    /// Crosslinker formation rate k_on (1/s).
    #[arg(long, default_value_t = 1e-4)]
    binding_rate: f64,
    /// Linkers form only from this time on (s; `effects.crosslinkers.binding_start`): with the
    /// cells' plateau reached first, every linker forms in the homeostatic state, as over the
    /// paper's hours at k_on = 1e-4 1/s.
    #[arg(long, default_value_t = 0.0)]
    linkers_from: f64,
    /// Crosslinker spot spacing (µm).
    #[arg(long, default_value_t = 0.8)]
    spot_spacing: f64,
    /// Time step before and just after the disruption (s); default the scene's.
    #[arg(long)]
    time_step: Option<f64>,
    /// Times after the disruption at which the RMT fraction is reported (s).
    #[arg(long, value_delimiter = ',', default_value = "100,1000,3000")]
    report: Vec<f64>,
    /// Output directory.
    #[arg(long, default_value = "target/residual_tension")]
    out: PathBuf,
}

/// The crosslinkers of a case: none, or k_off,0 (1/s; 0 is covalent).
fn unbinding(case: &str) -> Result<Option<f64>> {
    Ok(match case {
        "none" => None,
        "covalent" => Some(0.0),
        k => Some(k.parse::<f64>().with_context(|| format!("case {k}"))?),
    })
}

fn scene(args: &Args, case: &str, seed: u64) -> Result<Scene> {
    let mut s =
        Scene::preset("residual_tension").context("the residual_tension preset is missing")?;
    s.rve.edge_length = args.edge;
    s.rve.seed = seed;
    s.protocol = Protocol::Hold {
        duration: args.duration,
    };
    if let Some(dt) = args.time_step {
        s.solver.time_step = dt;
    }
    let cells = s.effects.get_mut("cells").context("no cells")?;
    cells.insert("count".into(), toml::Value::Integer(args.cells.into()));
    cells.insert("disrupt_time".into(), toml::Value::Float(args.disrupt));
    match unbinding(case)? {
        None => {
            s.effects.remove("crosslinkers");
        }
        Some(k) => {
            let x = s
                .effects
                .get_mut("crosslinkers")
                .context("no crosslinkers")?;
            x.insert("unbinding_rate".into(), toml::Value::Float(k));
            x.insert("binding_rate".into(), toml::Value::Float(args.binding_rate));
            x.insert("spot_spacing".into(), toml::Value::Float(args.spot_spacing));
            x.insert(
                "binding_start".into(),
                toml::Value::Float(args.linkers_from),
            );
        }
    }
    s.output.plots = false;
    s.validate()?;
    Ok(s)
}

fn output(sim: &Simulation, name: &str) -> f64 {
    sim.effect_outputs()
        .iter()
        .find(|(n, _)| n == name)
        .map_or(0.0, |(_, v)| *v)
}

struct Trace {
    t: Vec<f64>,
    p: Vec<f64>,
}

/// Runs one case and seed: the trace, p_h, and the row of runs.csv.
fn run(args: &Args, case: &str, seed: u64, traces: &mut String) -> Result<(Trace, f64, String)> {
    let scene = scene(args, case, seed)?;
    let cfg = GeneratorConfig::cube(scene.rve.concentration, args.edge, seed);
    let net = network::generate(&cfg, None)?.0;
    let started = Instant::now();
    let mut sim = Simulation::new(scene, &RveGeometry::from_network(&net))?;
    let dt = sim.scene.solver.time_step;
    let mut trace = Trace {
        t: vec![0.0],
        p: vec![0.0],
    };
    let mut max_changes = 0.0;
    while sim.time() < args.duration * (1.0 - 1e-12) {
        let h = if sim.time() < args.disrupt + args.settle - 1e-9 {
            dt
        } else {
            args.relax_step
        };
        let h = h.min(args.duration - sim.time());
        sim.scene.solver.time_step = h;
        sim.advance_under(&Matrix3::identity(), h)?;
        let p = sim.stress()?.trace() / 3.0;
        trace.t.push(sim.time());
        trace.p.push(p);
        max_changes = output(&sim, "crosslinkers.formed") + output(&sim, "crosslinkers.broken");
        writeln!(
            traces,
            "{case},{seed},{:.6},{:.6e},{},{},{},{:.4e},{},{}",
            sim.time(),
            p,
            output(&sim, "crosslinkers.bound"),
            output(&sim, "crosslinkers.formed"),
            output(&sim, "crosslinkers.broken"),
            output(&sim, "crosslinkers.tension_mean"),
            output(&sim, "cells.focal_adhesions"),
            output(&sim, "cells.clusters"),
        )?;
        eprint!(
            "\r{case} seed {seed}: t = {:.0} s, p = {p:.3e} Pa, linkers {}   ",
            sim.time(),
            output(&sim, "crosslinkers.bound")
        );
    }
    eprintln!();
    let ph = homeostatic_tension_before(&trace.t, &trace.p, args.disrupt).unwrap_or(f64::NAN);
    let mut row = format!("{},{case},{seed},{},{:.6e}", args.edge, net.nodes.len(), ph);
    for &r in &args.report {
        let _ = write!(row, ",{:.5}", at(&trace, args.disrupt + r) / ph);
    }
    let c = sim.counters();
    let _ = write!(
        row,
        ",{},{},{},{},{},{},{},{:.1}",
        output(&sim, "crosslinkers.bound"),
        output(&sim, "crosslinkers.formed"),
        output(&sim, "crosslinkers.broken"),
        max_changes,
        sim.solver.rve.workspace_counters().pattern_rebuilds,
        c.newton_iterations,
        c.step_cuts,
        started.elapsed().as_secs_f64()
    );
    Ok((trace, ph, row))
}

/// p at time `t` (linear interpolation of the trace; the last value beyond it).
fn at(trace: &Trace, t: f64) -> f64 {
    for k in 1..trace.t.len() {
        if trace.t[k] >= t {
            let (t0, t1) = (trace.t[k - 1], trace.t[k]);
            let w = (t - t0) / (t1 - t0);
            return trace.p[k - 1] * (1.0 - w) + trace.p[k] * w;
        }
    }
    *trace.p.last().unwrap_or(&f64::NAN)
}

/// A case's curve: (time in s, mean, min, max of p/p_h over the seeds).
type Curve = Vec<(f64, f64, f64, f64)>;

/// Two panels: the whole run (top), and the residual after the adhesions have dissolved, from
/// `after` (s) on, with its own vertical range (bottom): at a few % of p_h it would be a flat
/// line at 0 on the top panel's scale.
fn plot(curves: &[(String, Curve)], after: f64, path: &std::path::Path) -> Result<()> {
    anyhow::ensure!(
        homeostat::plot_font::register_sans_serif(),
        "the plot font could not be registered"
    );
    let root = BitMapBackend::new(path, (900, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(500);
    let tmax = curves
        .iter()
        .flat_map(|(_, c)| c.last().map(|p| p.0))
        .fold(1.0, f64::max);
    let ymax = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|p| p.3))
        .fold(1.0, f64::max);
    let late = |p: &&(f64, f64, f64, f64)| p.0 >= after;
    let lo = curves
        .iter()
        .flat_map(|(_, c)| c.iter().filter(late).map(|p| p.2))
        .fold(0.0, f64::min);
    let hi = curves
        .iter()
        .flat_map(|(_, c)| c.iter().filter(late).map(|p| p.3))
        .fold(0.0, f64::max);
    let pad = 0.1 * (hi - lo).max(1e-3);
    let panels = [
        (
            &top,
            "Residual matrix tension after disrupting the cells (E5)".to_string(),
            0.0..tmax,
            -0.05..ymax * 1.05,
        ),
        (
            &bottom,
            format!("The residual, from t = {after:.0} s on"),
            after..tmax.max(after + 1.0),
            (lo - pad)..(hi + pad),
        ),
    ];
    for (area, caption, xr, yr) in panels {
        let mut chart = ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(xr.clone(), yr)?;
        chart
            .configure_mesh()
            .x_desc("time t (s)")
            .y_desc("p / p_h (mean, min–max over seeds)")
            .draw()?;
        for (k, (label, c)) in curves.iter().enumerate() {
            let colour = Palette99::pick(k).to_rgba();
            let shown: Vec<_> = c
                .iter()
                .filter(|p| p.0 >= xr.start && p.0 <= xr.end)
                .collect();
            let mut band: Vec<(f64, f64)> = shown.iter().map(|p| (p.0, p.3)).collect();
            band.extend(shown.iter().rev().map(|p| (p.0, p.2)));
            chart.draw_series(std::iter::once(Polygon::new(
                band,
                colour.mix(0.2).filled(),
            )))?;
            chart
                .draw_series(LineSeries::new(
                    shown.iter().map(|p| (p.0, p.1)),
                    colour.stroke_width(2),
                ))?
                .label(label.clone())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn main() -> Result<()> {
    let args = Args::parse();
    std::fs::create_dir_all(&args.out)?;
    let runs_path = args.out.join("runs.csv");
    let mut header = String::from("edge_um,case,seed,nodes,p_h_Pa");
    for r in &args.report {
        let _ = write!(header, ",rmt_at_{r}s");
    }
    header.push_str(",linkers_bound,linkers_formed,linkers_broken,bond_events,pattern_rebuilds,newton_iterations,step_cuts,wall_s");
    let mut rows: Vec<String> = std::fs::read_to_string(&runs_path)
        .map(|t| t.lines().skip(1).map(str::to_string).collect())
        .unwrap_or_default();
    let traces_path = args.out.join("traces.csv");
    let mut traces_text = std::fs::read_to_string(&traces_path).unwrap_or_else(|_| {
        "case,seed,time_s,p_Pa,linkers_bound,linkers_formed,linkers_broken,linker_tension_mean_pN,focal_adhesions,clusters\n".into()
    });
    for case in &args.cases {
        unbinding(case)?;
        for &seed in &args.seeds {
            let key = format!("{},{case},{seed},", args.edge);
            if rows.iter().any(|r| r.starts_with(&key)) {
                eprintln!("skipping {case} seed {seed}: in {}", runs_path.display());
                continue;
            }
            let (_, _, row) = run(&args, case, seed, &mut traces_text)?;
            eprintln!("{row}");
            rows.push(row);
            std::fs::write(&runs_path, format!("{header}\n{}\n", rows.join("\n")))?;
            std::fs::write(&traces_path, &traces_text)?;
        }
    }
    // Curves of p/p_h over the seeds of each case, from traces.csv (all runs, resumed ones too).
    let ph: std::collections::HashMap<(String, u64), f64> = rows
        .iter()
        .filter(|r| r.starts_with(&format!("{},", args.edge)))
        .filter_map(|r| {
            let f: Vec<&str> = r.split(',').collect();
            Some(((f[1].to_string(), f[2].parse().ok()?), f[4].parse().ok()?))
        })
        .collect();
    let mut curves = Vec::new();
    for case in &args.cases {
        let mut by_time: std::collections::BTreeMap<u64, Vec<f64>> = Default::default();
        for line in traces_text.lines().skip(1) {
            let f: Vec<&str> = line.split(',').collect();
            let (Ok(seed), Ok(t), Ok(p)) = (
                f[1].parse::<u64>(),
                f[2].parse::<f64>(),
                f[3].parse::<f64>(),
            ) else {
                continue;
            };
            if f[0] != case || !args.seeds.contains(&seed) {
                continue;
            }
            if let Some(h) = ph.get(&(case.clone(), seed)) {
                by_time
                    .entry((t * 1000.0).round() as u64)
                    .or_default()
                    .push(p / h);
            }
        }
        let c: Curve = by_time
            .into_iter()
            .map(|(t, v)| {
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
                let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                (t as f64 / 1000.0, mean, lo, hi)
            })
            .collect();
        if !c.is_empty() {
            let label = match case.as_str() {
                "none" => "no crosslinkers".to_string(),
                "covalent" => "covalent (k_off,0 = 0)".to_string(),
                k => format!("transient, k_off,0 = {k} 1/s"),
            };
            curves.push((label, c));
        }
    }
    if !curves.is_empty() {
        plot(
            &curves,
            args.disrupt + args.settle,
            &args.out.join("residual_tension.png"),
        )?;
    }
    println!("{header}");
    for r in &rows {
        println!("{r}");
    }
    println!();
    println!("{}", summary(&args, &rows));
    Ok(())
}

/// The Markdown table of docs/VALIDATION.md: per case, over the requested seeds found in
/// runs.csv, the mean p_h and the RMT fraction at each report time as mean [min, max].
fn summary(args: &Args, rows: &[String]) -> String {
    let n_report = args.report.len();
    let mut out = String::from("| case | seeds | p_h mean (Pa) |");
    for r in &args.report {
        let _ = write!(out, " RMT at +{r} s: mean [min, max] |");
    }
    out.push_str(" linkers bound at the end / formed / broken (mean) | wall per run (s, mean) |\n|---|---|---|");
    out.push_str(&"---|".repeat(n_report + 2));
    for case in &args.cases {
        let fields: Vec<Vec<f64>> = rows
            .iter()
            .map(|r| r.split(',').collect::<Vec<_>>())
            .filter(|f| {
                f.len() == 13 + n_report
                    && f[0].parse::<f64>().ok() == Some(args.edge)
                    && f[1] == case
                    && f[2].parse().is_ok_and(|s: u64| args.seeds.contains(&s))
            })
            .map(|f| {
                f[4..]
                    .iter()
                    .map(|v| v.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect();
        if fields.is_empty() {
            continue;
        }
        let mean = |k: usize| fields.iter().map(|f| f[k]).sum::<f64>() / fields.len() as f64;
        let min = |k: usize| fields.iter().map(|f| f[k]).fold(f64::INFINITY, f64::min);
        let max = |k: usize| {
            fields
                .iter()
                .map(|f| f[k])
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let _ = write!(out, "\n| {case} | {} | {:.4} |", fields.len(), mean(0));
        for k in 1..=n_report {
            let _ = write!(out, " {:+.4} [{:+.4}, {:+.4}] |", mean(k), min(k), max(k));
        }
        let _ = write!(
            out,
            " {:.1} / {:.1} / {:.1} | {:.0} |",
            mean(n_report + 1),
            mean(n_report + 2),
            mean(n_report + 3),
            mean(n_report + 8)
        );
    }
    out
}
