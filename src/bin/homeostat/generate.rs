//! `homeostat generate`: (under construction)

/// Arguments of `homeostat generate`.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("homeostat generate is not built yet")
}
