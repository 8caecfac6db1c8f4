//! `pinhole subscribe`.

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pinhole subscribe` is not built yet")
}
