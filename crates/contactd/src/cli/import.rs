//! Bring-up placeholder: replaced by the subcommand's implementation before it lands.

/// Arguments (none yet).
#[derive(Debug, clap::Args)]
pub struct Args {}

/// Not built yet.
pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("this subcommand is not built yet")
}
