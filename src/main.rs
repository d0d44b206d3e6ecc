//! The skyrelay command line: parse, call the library, print. Nothing else lives here.

mod cli;

use clap::{Parser, Subcommand};
use skyrelay::ops::exit::{Exit, TABLE};
use skyrelay::ops::logging;
use std::io::IsTerminal as _;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "skyrelay",
    version,
    about = "Plan and fly a buffered FSO/RF UAV relay",
    after_help = TABLE
)]
struct Cli {
    /// Log filter: LEVEL or TARGET=LEVEL directives, comma-separated (e.g. "info" or
    /// "info,skyrelay::mavlink=debug"); levels off, error, warn, info, debug, trace.
    /// Default: $RUST_LOG if set, else "info" for `run` and "warn" for the others.
    #[arg(long, global = true)]
    log: Option<String>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Plan a trajectory for a mission file and print its summary.
    #[command(after_help = TABLE)]
    Plan(cli::plan::Args),
    /// Fly a mission (or, with --dry-run, export it without touching the network).
    #[command(after_help = TABLE)]
    Run(cli::run::Args),
    /// Plan (or read --waypoints) and upload a mission to a vehicle, then verify it.
    #[command(after_help = TABLE)]
    Upload(cli::upload::Args),
    /// Download the mission a vehicle holds into a QGC WPL 110 file.
    #[command(after_help = TABLE)]
    Download(cli::download::Args),
    /// Score a recorded track (flight record, CSV or .tlog) against a mission or a plan file: flown vs planned.
    #[command(after_help = TABLE)]
    Score(cli::score::Args),
}

impl Cmd {
    fn name(&self) -> &'static str {
        match self {
            Cmd::Plan(_) => "plan",
            Cmd::Run(_) => "run",
            Cmd::Upload(_) => "upload",
            Cmd::Download(_) => "download",
            Cmd::Score(_) => "score",
        }
    }
}

/// Installs the stderr log: the checked filter, colours only on a terminal and never under
/// journald, no timestamps under journald (it stamps each line).
fn init_logging(flag: Option<&str>, subcommand: &str) -> Result<(), logging::FilterError> {
    let rust_log = std::env::var("RUST_LOG").ok();
    let (spec, _) = logging::choose_filter(
        flag,
        rust_log.as_deref(),
        logging::default_filter(subcommand),
    )?;
    let journal = std::env::var_os("JOURNAL_STREAM").is_some();
    let ansi = logging::use_ansi(
        std::io::stderr().is_terminal(),
        journal,
        std::env::var_os("NO_COLOR").is_some(),
    );
    let builder = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(&spec))
        .with_ansi(ansi)
        .with_writer(std::io::stderr);
    if logging::use_timestamps(journal) {
        builder.init();
    } else {
        builder.without_time().init();
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // Help and --version are not errors; every bad argument is exit 1 (clap's own
            // default, 2, is "no link" in skyrelay's table).
            let _ = e.print();
            return if e.use_stderr() {
                Exit::BadInput.into()
            } else {
                Exit::Ok.into()
            };
        }
    };
    if let Err(e) = init_logging(cli.log.as_deref(), cli.cmd.name()) {
        eprintln!("skyrelay: error: {e}");
        return Exit::BadInput.into();
    }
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
            Exit::BadInput.into()
        }
    }
}
