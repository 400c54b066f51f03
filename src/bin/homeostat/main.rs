//! `homeostat`: the command-line face of the Homeostat library.

use clap::{Parser, Subcommand};

mod generate;
mod pack;
mod run;
mod stress;
mod study;

/// Homeostat: periodic RVE of collagen fibers and cells.
#[derive(Parser)]
#[command(name = "homeostat", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate a periodic collagen network (paper §2.1, Appendix A1).
    Generate(generate::Args),
    /// Run a scene (TOML): progress bar, CSV time series, plots, VTK snapshots, checkpoints.
    Run(run::Args),
    /// Quasi-static homogenised stress (and tangent) of a network at a deformation gradient.
    Stress(stress::Args),
    /// What accuracy costs in time: a scene across the values of one knob, errors against a
    /// converged reference and wall time (CSV, Markdown table, log–log plot; resumable).
    Study(study::Args),
    /// One run of a study (used by `study`, in a child process).
    #[command(hide = true)]
    StudyPoint(study::PointArgs),
    /// Build the FMI 2.0 co-simulation FMU fmu/Homeostat.fmu.
    Pack(pack::Args),
}

/// A command-line number that must be finite (NaN and ±inf are refused by clap, naming the option).
fn finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(format!("{v} is not a finite number")),
        Err(e) => Err(e.to_string()),
    }
}

/// Threads `RAYON_NUM_THREADS` may ask for: beyond this the request is a mistake (spawning
/// 10⁵ threads takes minutes and then fails inside the first parallel loop).
const MAX_THREADS: usize = 1024;

/// Builds the global thread pool up front, so that a bad `RAYON_NUM_THREADS` is an error naming
/// it instead of a panic in the middle of a run.
fn thread_pool() -> Result<(), String> {
    let threads = match std::env::var("RAYON_NUM_THREADS") {
        Ok(v) => match v.trim().parse::<usize>() {
            Ok(n) if n <= MAX_THREADS => n,
            _ => {
                return Err(format!(
                    "RAYON_NUM_THREADS = {v:?}: give a number of threads from 0 (one per core) to {MAX_THREADS}"
                ))
            }
        },
        Err(_) => 0,
    };
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .map_err(|e| format!("the thread pool could not be built ({threads} threads): {e}"))
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = thread_pool() {
        eprintln!("homeostat: {e}");
        std::process::exit(1);
    }
    let result = match cli.command {
        Command::Generate(args) => generate::run(args),
        Command::Run(args) => run::run(args),
        Command::Stress(args) => stress::run(args),
        Command::Pack(args) => pack::run(args),
        Command::Study(args) => study::run(args),
        Command::StudyPoint(args) => study::point(args),
    };
    if let Err(e) = result {
        // One line on stderr, the causes chained.
        eprintln!("homeostat: {e:#}");
        std::process::exit(1);
    }
}
