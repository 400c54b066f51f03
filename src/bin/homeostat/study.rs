//! `homeostat study KNOB --values … -o DIR`: what accuracy costs in time. Runs a scene across
//! the values of one knob (and seeds), each run in a child process (`homeostat study-point`, so
//! that its peak memory is its own), and writes, into DIR, `study.csv`, `study.md`, `study.png`
//! and `runs/` (each run's scene and measurements). The logic is the library's
//! [`homeostat::study`]; this file is the command line, the progress bar and the processes.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context};
use homeostat::scene::{Scene, PRESETS};
use homeostat::simulation::scene_dir;
use homeostat::study::{self, report, Knob, Run, Study};
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `homeostat study`.
#[derive(clap::Args)]
pub struct Args {
    /// The knob: a named one (elements, element, discretisation, dt, fmu_step, newton_tol,
    /// increment_tol, linear_solver, krylov_tol, anneal_moves, anneal_threshold, edge, seeds,
    /// chemistry_substeps, search_skin, spot_spacing) or any dotted
    /// scene key (solver.time_step, effects.cells.binding_rate, …).
    #[arg(value_name = "KNOB")]
    knob: String,
    /// Its values, comma-separated, coarse to fine (TOML values; bare words are strings). For
    /// `seeds`: counts of seeds averaged.
    #[arg(long, value_delimiter = ',', required = true, num_args = 1..)]
    values: Vec<String>,
    /// The converged reference value (default: the last of --values); run if not among them.
    #[arg(long)]
    reference: Option<String>,
    /// Seeds, comma-separated (each value runs on every seed; default: the scene's own seed;
    /// for the knob `seeds`, 1…N).
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    seeds: Vec<u64>,
    /// The scene: a file, or the name of a shipped scene (default, quasi_static, shear, …).
    #[arg(long, default_value = "default", value_name = "SCENE")]
    scene: String,
    /// Override a scene key before the knob is applied (repeatable): `--set solver.time_step=0.5`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Output directory (created if missing).
    #[arg(short = 'o', long = "output", value_name = "DIR")]
    output: PathBuf,
    /// Continue a study in DIR: runs already finished there are not run again.
    #[arg(long)]
    resume: bool,
    /// Write into a non-empty output directory, deleting the runs a previous study left there.
    #[arg(long, conflicts_with = "resume")]
    force: bool,
    /// No progress bar (a log line per run instead).
    #[arg(long)]
    quiet: bool,
}

/// Arguments of the hidden `homeostat study-point` (one run of a study, in its own process).
#[derive(clap::Args)]
pub struct PointArgs {
    /// The run's scene.
    #[arg(value_name = "SCENE.toml")]
    scene: PathBuf,
    /// Directory that relative network paths of the scene resolve against.
    #[arg(long, value_name = "DIR")]
    scene_dir: PathBuf,
    /// Where to write the measurements (JSON).
    #[arg(short = 'o', long = "output", value_name = "FILE")]
    output: PathBuf,
}

/// Runs one point: the scene measured, its JSON written.
pub fn point(args: PointArgs) -> anyhow::Result<()> {
    let scene = Scene::from_file(&args.scene)?;
    let run = study::measure(scene, &args.scene_dir)?;
    let tmp = args.output.with_extension("json.partial");
    std::fs::write(&tmp, serde_json::to_string_pretty(&run)?)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &args.output)
        .with_context(|| format!("writing {}", args.output.display()))?;
    Ok(())
}

/// The scene's text, its name in messages, and the directory its paths resolve against.
fn scene_source(scene: &str) -> anyhow::Result<(String, String, PathBuf)> {
    let path = Path::new(scene);
    if path.is_file() {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let dir = std::fs::canonicalize(scene_dir(path)).unwrap_or_else(|_| scene_dir(path));
        return Ok((text, scene.to_string(), dir));
    }
    match PRESETS.iter().find(|(n, _)| *n == scene) {
        Some((name, text)) => Ok((text.to_string(), format!("scenes/{name}.toml"), ".".into())),
        None => bail!(
            "--scene {scene}: no such file, and not a shipped scene ({})",
            PRESETS
                .iter()
                .map(|(n, _)| *n)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

fn run_child(toml: &Path, dir: &Path, json: &Path) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("locating the homeostat executable")?;
    let out = Command::new(exe)
        .arg("study-point")
        .arg(toml)
        .arg("--scene-dir")
        .arg(dir)
        .arg("-o")
        .arg(json)
        .output()
        .context("starting a study run")?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        bail!("{}", err.trim().trim_start_matches("homeostat: "));
    }
    Ok(())
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let (scene_text, scene_origin, dir_of_scene) = scene_source(&args.scene)?;
    let set = args
        .set
        .iter()
        .map(|kv| {
            kv.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .with_context(|| format!("--set {kv}: give KEY=VALUE"))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let knob = Knob::parse(&args.knob)?;
    let seeds_knob = knob == Knob::Seeds;
    let plan = Study {
        scene_text,
        scene_origin,
        set,
        knob,
        values: args.values.clone(),
        reference: args.reference.clone(),
        seeds: args.seeds.clone(),
    }
    .plan()?;

    let dir = &args.output;
    let runs_dir = dir.join("runs");
    if !args.resume && !args.force {
        if let Ok(mut entries) = std::fs::read_dir(dir) {
            if entries.next().is_some() {
                bail!(
                    "the output directory {} is not empty (a previous study?): continue it with \
                     --resume, replace it with --force, or choose another -o",
                    dir.display()
                );
            }
        }
    }
    if args.force && runs_dir.is_dir() {
        std::fs::remove_dir_all(&runs_dir)
            .with_context(|| format!("removing {}", runs_dir.display()))?;
    }
    std::fs::create_dir_all(&runs_dir)
        .with_context(|| format!("creating {}", runs_dir.display()))?;

    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(plan.runs.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} runs: {msg} (ETA {eta})",
        )
        .expect("template"),
    );
    let mut runs: Vec<Option<Run>> = Vec::with_capacity(plan.runs.len());
    let mut failures = Vec::new();
    let mut skipped = 0;
    let mut ran = std::collections::HashSet::new();
    for planned in &plan.runs {
        let value = &plan.values[planned.value];
        let json = runs_dir.join(format!("{}.json", planned.stem()));
        let failed = runs_dir.join(format!("{}.failed", planned.stem()));
        let label = format!("{} = {value}, seed {}", plan.knob, planned.seed);
        bar.set_message(label.clone());
        if failed.is_file() {
            // A run that failed stays failed (deterministic); --force retries it.
            let why = std::fs::read_to_string(&failed).unwrap_or_default();
            if !ran.contains(&planned.hash) {
                skipped += 1;
                ran.insert(planned.hash);
                failures.push(format!("{label}: {}", why.trim()));
            }
            runs.push(None);
            bar.inc(1);
            continue;
        }
        if !json.is_file() {
            let toml = runs_dir.join(format!("{}.toml", planned.stem()));
            std::fs::write(&toml, &planned.scene_text)
                .with_context(|| format!("writing {}", toml.display()))?;
            if args.quiet {
                eprintln!("run {label}");
            }
            ran.insert(planned.hash);
            if let Err(e) = run_child(&toml, &dir_of_scene, &json) {
                // Recorded and left out of the means: a network the generator cannot build at
                // this size and seed is a result of the study, not a reason to stop it.
                std::fs::write(&failed, format!("{e:#}\n"))
                    .with_context(|| format!("writing {}", failed.display()))?;
                failures.push(format!("{label}: {e:#}"));
                runs.push(None);
                bar.inc(1);
                continue;
            }
        } else if !ran.contains(&planned.hash) {
            skipped += 1;
            ran.insert(planned.hash);
        }
        let text = std::fs::read_to_string(&json)
            .with_context(|| format!("reading {}", json.display()))?;
        runs.push(
            serde_json::from_str(&text).with_context(|| format!("reading {}", json.display()))?,
        );
        bar.inc(1);
    }
    bar.finish_and_clear();
    if skipped > 0 {
        eprintln!(
            "{skipped} of {} runs were finished already: not run again",
            plan.runs.len()
        );
    }
    for f in &failures {
        eprintln!("failed (left out of the means): {f}");
    }
    let points = study::summarise(&plan, &runs, seeds_knob)?;
    let driven = plan
        .runs
        .first()
        .and_then(|r| homeostat::simulation::driven_component(&r.scene.protocol));
    report::write_csv(&dir.join("study.csv"), &points)?;
    let table = report::markdown(&plan.knob, &points, driven);
    let md = dir.join("study.md");
    std::fs::write(
        &md,
        format!(
            "Study of `{}` on {} ({} runs)\n\n{table}",
            plan.knob,
            args.scene,
            plan.runs.len()
        ),
    )
    .with_context(|| format!("writing {}", md.display()))?;
    report::plot(&dir.join("study.png"), &plan.knob, &points)?;
    print!("{table}");
    Ok(())
}
