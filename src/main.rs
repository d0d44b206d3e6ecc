//! The skyrelay command line: parse, call the library, print. Nothing else lives here.

mod cli;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "skyrelay",
    version,
    about = "Plan and fly a buffered FSO/RF UAV relay"
)]
struct Cli {
    /// Log filter (tracing EnvFilter syntax), e.g. "info" or "skyrelay=debug".
    #[arg(long, global = true, default_value = "warn")]
    log: String,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Plan a trajectory for a mission file and print its summary.
    Plan(cli::plan::Args),
    /// Fly a mission (or, with --dry-run, export it without touching the network).
    Run(cli::run::Args),
    /// Plan (or read --waypoints) and upload a mission to a vehicle, then verify it.
    Upload(cli::upload::Args),
    /// Download the mission a vehicle holds into a QGC WPL 110 file.
    Download(cli::download::Args),
    /// Score a recorded track (flight record, CSV or .tlog) against a mission: flown vs planned.
    Score(cli::score::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(&cli.log))
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.cmd {
        Cmd::Plan(a) => cli::plan::run(a),
        Cmd::Run(a) => cli::run::run(a),
        Cmd::Upload(a) => cli::upload::run(a),
        Cmd::Download(a) => cli::download::run(a),
        Cmd::Score(a) => cli::score::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("skyrelay: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
