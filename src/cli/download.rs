//! `skyrelay download`.

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Arguments of this subcommand (not built yet).
    #[arg(trailing_var_arg = true)]
    rest: Vec<String>,
}

pub fn run(_args: Args) -> anyhow::Result<ExitCode> {
    anyhow::bail!("`skyrelay download` is not built yet")
}
