//! `homeostat`: the command-line face of the Homeostat library.

use clap::{Parser, Subcommand};

mod generate;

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
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Generate(args) => generate::run(args),
    }
}
