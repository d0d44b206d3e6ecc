//! `skyrelay run`: fly a mission, or with `--dry-run` plan it and export the mission files.

use anyhow::Context as _;
use skyrelay::config::{Autopilot, Mission};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Mission file (TOML), e.g. missions/paper-default.toml.
    pub mission: PathBuf,
    /// Plan and write the mission files to --out instead of flying; touches no network.
    #[arg(long)]
    pub dry_run: bool,
    /// Output folder of the dry run (replaced as a whole; created if missing).
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Mission dialect: ardupilot | px4 (default: the mission file's mission.autopilot).
    #[arg(long, value_parser = parse_autopilot)]
    pub autopilot: Option<Autopilot>,
}

fn parse_autopilot(s: &str) -> Result<Autopilot, String> {
    match s {
        "ardupilot" => Ok(Autopilot::Ardupilot),
        "px4" => Ok(Autopilot::Px4),
        _ => Err(format!("unknown autopilot {s:?}: allowed ardupilot | px4")),
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mission = Mission::load(&args.mission)?;
    if args.dry_run {
        return dry_run(&args, &mission);
    }
    anyhow::bail!(
        "flying needs a vehicle connection, which this build does not have yet; \
         use --dry-run --out DIR to export the mission files"
    )
}

/// Plans with the planner, checks, and writes every export (nothing in part on error).
fn dry_run(args: &Args, mission: &Mission) -> anyhow::Result<ExitCode> {
    let plan = skyrelay::plan::make_plan(mission)
        .with_context(|| format!("planning {}", args.mission.display()))?;
    let report = skyrelay::mission::export::dry_run(&plan, &args.out, args.autopilot)
        .with_context(|| format!("dry run of {} (nothing written)", args.mission.display()))?;
    println!("{report}");
    Ok(ExitCode::SUCCESS)
}
