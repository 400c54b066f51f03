//! `homeostat pack`: builds the FMU archive fmu/Homeostat.fmu from the release build.

use std::path::PathBuf;

use anyhow::Context;
use homeostat::fmi::pack::{pack, PackOptions};

/// Build fmu/Homeostat.fmu (run `cargo build --release` first).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output FMU file.
    #[arg(long, short, default_value = "fmu/Homeostat.fmu")]
    pub output: PathBuf,
    /// The shared library to ship [default: libhomeostat.so next to this executable].
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// Repository root holding resources/, scenes/ and docs/FMU.md.
    #[arg(long, default_value = ".")]
    pub root: PathBuf,
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let library = match args.library {
        Some(l) => l,
        None => {
            let exe = std::env::current_exe().context("locating the homeostat executable")?;
            exe.parent()
                .context("executable has no directory")?
                .join("libhomeostat.so")
        }
    };
    let report = pack(&PackOptions {
        library,
        root: args.root,
        output: args.output,
    })?;
    eprintln!(
        "wrote {} ({} bytes):",
        report.output.display(),
        report.bytes
    );
    for e in &report.entries {
        eprintln!("  {e}");
    }
    Ok(())
}
