//! `homeostat`: the command-line face of the Homeostat library.

use clap::{Parser, Subcommand};

mod generate;
mod pack;
mod run;
mod stress;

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
    /// Build the FMI 2.0 co-simulation FMU fmu/Homeostat.fmu.
    Pack(pack::Args),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Generate(args) => generate::run(args),
        Command::Run(args) => run::run(args),
        Command::Stress(args) => stress::run(args),
        Command::Pack(args) => pack::run(args),
    };
    if let Err(e) = result {
        // One line on stderr, the causes chained.
        eprintln!("homeostat: {e:#}");
        std::process::exit(1);
    }
}
