//! `homeostat run SCENE.toml -o DIR`: runs a scene with a progress bar and writes, into DIR,
//! `scene.toml` (a copy), `network.json`, `series.csv`, `stress_time.png`,
//! `stress_strain.png`, `vtk/rve_NNNNNN.vtu` + `rve.pvd`, and `checkpoint.bin`. Ctrl-C stops
//! at the next Newton iteration (inside a long step too) and checkpoints the last completed
//! step; `--resume` continues from it.
//!
//! `--force` into the directory of a previous run writes the new run beside it (a sibling
//! `.DIR.homeostat-new-PID`) and swaps it in only when the run completes: a run that fails,
//! is interrupted or is killed leaves the previous run's files byte-identical (the new run's
//! outputs stay in the sibling, named in the message; a killed run's sibling is left behind,
//! since SIGKILL cannot be caught).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use homeostat::homogenize::cauchy_stress;
use homeostat::model::RveGeometry;
use homeostat::network::Network;
use homeostat::output::csv::CsvWriter;
use homeostat::output::vtk::{write_effect_snapshot, write_rve_snapshot, PvdWriter};
use homeostat::output::{plot, SeriesRow};
use homeostat::scene::Scene;
use homeostat::simulation::{scene_dir, scene_network, Checkpoint, Simulation};
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `homeostat run`.
#[derive(clap::Args)]
pub struct Args {
    /// Scene file (TOML, docs/SCENES.md).
    #[arg(value_name = "SCENE.toml")]
    scene: PathBuf,
    /// Output directory (created if missing).
    #[arg(short = 'o', long = "output", value_name = "DIR")]
    output: PathBuf,
    /// Continue from DIR/checkpoint.bin (same scene), appending to the outputs.
    #[arg(long)]
    resume: bool,
    /// Write into a non-empty output directory, replacing what a previous run left there.
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// Stop after this simulated time (s) instead of the scene's stop time (a checkpoint is
    /// written, so `--resume` can continue).
    #[arg(long, value_name = "S", value_parser = crate::finite)]
    until: Option<f64>,
    /// No progress bar (log lines instead).
    #[arg(long)]
    quiet: bool,
}

const CHECKPOINT: &str = "checkpoint.bin";
const SERIES: &str = "series.csv";
/// The E6 profile a run with cells writes at its end.
const DISPLACEMENT_PROFILE: &str = "displacement_profile.csv";

fn row(sim: &Simulation, newton: u64, cuts: u64, start: Instant) -> anyhow::Result<SeriesRow> {
    let p = sim.stress()?;
    let f = sim.solver.state.f;
    Ok(SeriesRow {
        step: sim.step_index(),
        time: sim.time(),
        f,
        p,
        sigma: cauchy_stress(&p, &f),
        energy_density: sim.energy_density()?,
        newton_iterations: newton,
        step_cuts: cuts,
        wall_seconds: start.elapsed().as_secs_f64(),
        effect_outputs: sim.effect_outputs(),
    })
}

/// Writes the fibers' snapshot and one per effect that draws (cells: centres, spots, stress
/// fibers), each added to its collection (`rve.pvd`, `<effect>.pvd`).
fn snapshot(sim: &Simulation, dir: &Path, pvds: &mut [(String, PvdWriter)]) -> anyhow::Result<()> {
    let step = sim.step_index();
    let geometry = sim.solver.rve.effect_geometry(&sim.solver.state);
    for (name, pvd) in pvds.iter_mut() {
        let file = format!("vtk/{name}_{step:06}.vtu");
        if name == "rve" {
            write_rve_snapshot(dir.join(&file), &sim.solver.rve, &sim.solver.state)?;
        } else if let Some((_, g)) = geometry.iter().find(|(n, _)| n == name) {
            write_effect_snapshot(dir.join(&file), g, &sim.solver.state)?;
        } else {
            continue;
        }
        pvd.add(sim.time(), &file)?;
    }
    Ok(())
}

/// How a run into its directory ended (errors other than a failed step are `Err`).
enum Outcome {
    /// The run reached its stop time (or `--until`).
    Completed,
    /// An internal step failed: the error, the state of the last converged step saved.
    Failed(anyhow::Error, f64),
    /// Ctrl-C: stopped, the last completed step (at this time, s) checkpointed.
    Interrupted(f64),
}

/// A sibling of `dir` in the same parent (so that a rename is a move within one file system),
/// named for this process: `.NAME.homeostat-WHAT-PID`.
fn sibling(dir: &Path, what: &str) -> PathBuf {
    let name = dir
        .file_name()
        .map_or_else(|| "output".into(), |n| n.to_string_lossy().into_owned());
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    parent.join(format!(".{name}.homeostat-{what}-{}", std::process::id()))
}

/// Replaces `dir` (a previous run) by `new` (the completed run): two renames in one parent,
/// the old run deleted last. Killed between the renames, both runs are still on disk.
fn swap_in(new: &Path, dir: &Path) -> anyhow::Result<()> {
    let old = sibling(dir, "old");
    std::fs::rename(dir, &old)
        .with_context(|| format!("moving the previous run {} aside", dir.display()))?;
    if let Err(e) = std::fs::rename(new, dir) {
        let _ = std::fs::rename(&old, dir);
        return Err(e).with_context(|| {
            format!(
                "moving the new run {} to {} (the previous run is back in place)",
                new.display(),
                dir.display()
            )
        });
    }
    std::fs::remove_dir_all(&old)
        .with_context(|| format!("removing the previous run, moved to {}", old.display()))
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let scene = Scene::from_file_for_run(&args.scene)?;
    let dir = args.output.clone();
    let non_empty = std::fs::read_dir(&dir).is_ok_and(|mut e| e.next().is_some());
    // Never overwrite a previous run's results by accident.
    if non_empty && !args.resume && !args.force {
        anyhow::bail!(
            "the output directory {} is not empty (a previous run?): continue it with \
             --resume, replace it with --force, or choose another -o",
            dir.display()
        );
    }
    // --force over a previous run: write beside it, swap in on completion only.
    let staged = non_empty && args.force;
    let work = if staged {
        let w = sibling(&dir, "new");
        if w.exists() {
            std::fs::remove_dir_all(&w).with_context(|| format!("removing {}", w.display()))?;
        }
        w
    } else {
        dir.clone()
    };
    let outcome = match run_in(&args, &scene, &work) {
        Ok(o) => o,
        Err(e) if staged => {
            let _ = std::fs::remove_dir_all(&work);
            return Err(e.context(format!(
                "the previous run in {} is untouched",
                dir.display()
            )));
        }
        Err(e) => return Err(e),
    };
    let kept = |what: &str| {
        format!(
            "{what}; the previous run in {} is untouched, this run's outputs are in {}",
            dir.display(),
            work.display()
        )
    };
    match outcome {
        Outcome::Completed => {
            if staged {
                swap_in(&work, &dir)?;
            }
            println!("{}", dir.display());
            Ok(())
        }
        Outcome::Failed(e, t) if staged => bail!(kept(&format!("{e} (state at t = {t} s saved)"))),
        Outcome::Failed(e, t) => bail!(
            "{e} (state at t = {t} s saved in {})",
            work.join(CHECKPOINT).display()
        ),
        Outcome::Interrupted(t) => {
            if staged {
                eprintln!(
                    "{}",
                    kept(&format!(
                        "interrupted at t = {t} s (continue with --resume -o {})",
                        work.display()
                    ))
                );
            } else {
                eprintln!(
                    "interrupted: checkpoint at t = {t} s in {}; continue with --resume",
                    work.join(CHECKPOINT).display()
                );
            }
            std::process::exit(130);
        }
    }
}

/// Runs the scene with its outputs in `dir`.
fn run_in(args: &Args, scene: &Scene, dir: &Path) -> anyhow::Result<Outcome> {
    std::fs::create_dir_all(dir.join("vtk"))
        .with_context(|| format!("creating {}", dir.display()))?;
    let start = Instant::now();

    // The network: the run directory's copy when resuming, else from the scene.
    let net_path = dir.join("network.json");
    let network = if args.resume && net_path.is_file() {
        Network::read_json(&net_path)?
    } else {
        let bar = (!args.quiet).then(|| {
            let b = ProgressBar::new(1);
            b.set_style(
                ProgressStyle::with_template("network  [{bar:40}] {pos}/{len} moves {msg}")
                    .expect("template"),
            );
            b
        });
        let progress = |p: homeostat::network::Progress| {
            if let Some(b) = &bar {
                b.set_length(p.total.max(1));
                b.set_position(p.done);
                b.set_message(format!("{:?}, energy {:.3e}", p.phase, p.energy));
            }
        };
        let net = scene_network(scene, &scene_dir(&args.scene), Some(&progress))?;
        if let Some(b) = &bar {
            b.finish_and_clear();
        }
        net.write_json(&net_path)?;
        net
    };
    let mut sim = Simulation::new(scene.clone(), &RveGeometry::from_network(&network))?;
    let names: Vec<String> = sim.effect_outputs().into_iter().map(|(k, _)| k).collect();

    // Collections: the fibers, and every effect that draws.
    let collections: Vec<String> = std::iter::once("rve".to_string())
        .chain(
            sim.solver
                .rve
                .effect_geometry(&sim.solver.state)
                .into_iter()
                .map(|(n, _)| n.to_string()),
        )
        .collect();
    let (mut csv, mut pvds) = if args.resume {
        let c = Checkpoint::read(&dir.join(CHECKPOINT))?;
        if c.scene != *scene {
            bail!(
                "{} differs from the scene of the checkpoint in {}",
                args.scene.display(),
                dir.display()
            );
        }
        sim.restore(&c)?;
        let mut pvds = Vec::new();
        for name in &collections {
            pvds.push((
                name.clone(),
                PvdWriter::resume(dir.join(format!("{name}.pvd")), sim.time())?,
            ));
        }
        (
            CsvWriter::resume(dir.join(SERIES), &names, sim.step_index())?,
            pvds,
        )
    } else {
        std::fs::write(dir.join("scene.toml"), std::fs::read(&args.scene)?)?;
        let mut csv = CsvWriter::create(dir.join(SERIES), &names)?;
        let mut pvds = Vec::new();
        for name in &collections {
            pvds.push((
                name.clone(),
                PvdWriter::create(dir.join(format!("{name}.pvd")))?,
            ));
        }
        csv.write_row(&row(&sim, 0, 0, start)?)?;
        snapshot(&sim, dir, &mut pvds)?;
        (csv, pvds)
    };

    let interrupted = Arc::new(AtomicBool::new(false));
    {
        let flag = interrupted.clone();
        // First Ctrl-C: stop at the next Newton iteration (a step can take minutes), keep the
        // state of the last completed step, checkpoint, exit. Second: exit now.
        ctrlc::set_handler(move || {
            if flag.swap(true, Ordering::SeqCst) {
                eprintln!("second Ctrl-C: exiting without a checkpoint of the current step");
                std::process::exit(130);
            }
            eprintln!(
                "Ctrl-C: stopping at the next Newton iteration; the last completed step is \
                 checkpointed (again to exit at once)"
            );
        })
        .context("installing the Ctrl-C handler")?;
    }
    sim.solver.newton_config().cancel = Some(interrupted.clone());
    let stop = args
        .until
        .map_or(sim.stop_time(), |u| u.min(sim.stop_time()));
    let out = scene.output.clone();
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(1000)
    };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] t = {msg} (ETA {eta})")
            .expect("template"),
    );
    let (mut newton, mut cuts) = (0u64, 0u64);
    let mut inertia = None;
    let mut failure = None;
    while sim.time() < stop * (1.0 - 1e-12) {
        if interrupted.load(Ordering::SeqCst) {
            break;
        }
        match sim.step() {
            Ok(r) => {
                newton += r.newton_iterations;
                cuts += r.step_cuts;
                inertia = r.inertia.or(inertia);
            }
            // Stopped by Ctrl-C inside the step: the state is the last completed step's.
            Err(_) if interrupted.load(Ordering::SeqCst) => break,
            Err(e) => {
                failure = Some(e);
                break;
            }
        }
        let last = sim.time() >= stop * (1.0 - 1e-12);
        if last || sim.step_index() % out.csv_every == 0 {
            csv.write_row(&row(&sim, newton, cuts, start)?)?;
            csv.flush()?;
            newton = 0;
            cuts = 0;
        }
        if out.vtk_every > 0 && sim.step_index() % out.vtk_every == 0 && !last {
            snapshot(&sim, dir, &mut pvds)?;
        }
        if out.checkpoint_every > 0 && sim.step_index() % out.checkpoint_every == 0 {
            sim.checkpoint()?.write(&dir.join(CHECKPOINT))?;
        }
        bar.set_position((1000.0 * sim.time() / sim.stop_time()).round() as u64);
        bar.set_message(format!(
            "{:.4} / {:.4} s, step {}",
            sim.time(),
            sim.stop_time(),
            sim.step_index()
        ));
        if args.quiet {
            eprintln!("step {} t = {} s", sim.step_index(), sim.time());
        }
    }
    bar.finish_and_clear();
    if newton > 0 || cuts > 0 {
        csv.write_row(&row(&sim, newton, cuts, start)?)?;
    }
    csv.flush()?;
    snapshot(&sim, dir, &mut pvds)?;
    sim.checkpoint()?.write(&dir.join(CHECKPOINT))?;
    let profile = if sim.solver.rve.effect("cells").is_some() {
        Some(displacement_profile(&sim, dir)?)
    } else {
        None
    };
    if scene.output.plots {
        let rows = homeostat::output::csv::read_csv(dir.join(SERIES))?;
        plot::stress_vs_time(dir.join("stress_time.png"), &rows, &[])?;
        if let Some(c) = homeostat::simulation::driven_component(&scene.protocol) {
            plot::stress_vs_strain(dir.join("stress_strain.png"), &rows, c, c)?;
        }
        if sim.solver.rve.effect("cells").is_some() {
            let bonds = ["cells.focal_adhesions", "cells.clusters"];
            plot::outputs_vs_time(
                dir.join("bonds_time.png"),
                &rows,
                &bonds,
                "Cell–matrix bonds vs. time",
                "count",
            )?;
        }
        if sim.solver.rve.effect("crosslinkers").is_some() {
            let linkers = [
                "crosslinkers.bound",
                "crosslinkers.formed",
                "crosslinkers.broken",
            ];
            plot::outputs_vs_time(
                dir.join("crosslinkers_time.png"),
                &rows,
                &linkers,
                "Fiber–fiber crosslinkers vs. time",
                "count",
            )?;
        }
    }
    let c = sim.counters();
    eprintln!(
        "{} steps to t = {} s in {:.1} s: {} Newton iterations ({} mixed), {} cuts; assembly {:.1} s, factorisation {:.1} s, solves {:.1} s",
        c.steps, sim.time(), start.elapsed().as_secs_f64(), c.newton_iterations, c.mixed_iterations, c.step_cuts,
        c.assembly_seconds, c.factor_seconds, c.solve_seconds
    );
    if let Some(line) = inertia_line(inertia, sim.solver.rve.is_quasi_static()) {
        eprintln!("  {line}");
    }
    if let Some(line) = profile {
        eprintln!("  {line}");
    }
    let effects = effect_cost_line(&sim);
    if !effects.is_empty() {
        eprintln!("  of which effects: {effects}");
    }
    Ok(match failure {
        Some(e) => Outcome::Failed(e.into(), sim.time()),
        None if interrupted.load(Ordering::SeqCst) => Outcome::Interrupted(sim.time()),
        None => Outcome::Completed,
    })
}

/// The matrix displacement around the cells at the end of the run (experiment E6, docs/
/// VALIDATION.md): the fiber nodes' |u| in 2-µm shells around the nearest cell centre, written
/// to `displacement_profile.csv`; returns the line that sums it up.
fn displacement_profile(sim: &Simulation, dir: &Path) -> anyhow::Result<String> {
    let bins = homeostat::study::displacement_profile(&sim.solver.rve, &sim.solver.state, 2.0)?;
    let mut text = String::from("r_lo_um,r_hi_um,nodes,mean_u_um,max_u_um\n");
    for b in &bins {
        text.push_str(&format!(
            "{},{},{},{:.6e},{:.6e}\n",
            b.r_lo, b.r_hi, b.nodes, b.mean, b.max
        ));
    }
    std::fs::write(dir.join(DISPLACEMENT_PROFILE), text)?;
    let largest = bins
        .iter()
        .map(|b| b.max)
        .filter(|u| u.is_finite())
        .fold(0.0, f64::max);
    let peak = bins
        .iter()
        .filter(|b| b.nodes > 0)
        .max_by(|a, b| a.mean.total_cmp(&b.mean));
    Ok(match peak {
        Some(p) => format!(
            "matrix displacement around the cells: mean |u| up to {:.2} µm (at {}–{} µm from the nearest centre), largest {largest:.2} µm ({DISPLACEMENT_PROFILE})",
            p.mean, p.r_lo, p.r_hi
        ),
        None => format!("matrix displacement around the cells: no fiber nodes ({DISPLACEMENT_PROFILE})"),
    })
}

/// Which equilibrium the last step reached, from the inertia of its last LDLᵀ factorisation.
fn inertia_line(inertia: Option<(usize, usize, usize)>, quasi_static: bool) -> Option<String> {
    let (pos, neg, zero) = inertia?;
    let counts = format!("{pos} positive, {neg} negative, {zero} zero eigenvalues");
    Some(if !quasi_static {
        format!("system matrix of the last step (stiffness + drag/Δt): {counts}")
    } else if neg == 0 && zero == 0 {
        format!("tangent stiffness of the last step: {counts} (a stable equilibrium)")
    } else {
        format!(
            "tangent stiffness of the last step: {counts} (an UNSTABLE equilibrium: a branch past a bifurcation; a perturbed or smaller-step path may find a stable one)"
        )
    })
}

/// The effects' share of the run's time, one clause per effect: begin_step (kinetics, events,
/// freezing the step), assembly in the Newton iterations, and the spatial search they share.
fn effect_cost_line(sim: &Simulation) -> String {
    let rve = &sim.solver.rve;
    let mut parts: Vec<String> = rve
        .effect_seconds()
        .iter()
        .map(|(name, t)| {
            format!(
                "{name} {:.2} s (begin_step {:.2} s, assembly {:.2} s)",
                t.total(),
                t.begin_step,
                t.assemble
            )
        })
        .collect();
    let search = rve.workspace_counters().search_seconds;
    if search > 0.0 {
        parts.push(format!("spatial search {search:.2} s"));
    }
    parts.join("; ")
}
