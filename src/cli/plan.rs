//! `skyrelay plan MISSION.toml [--scheme S] [--out plan.json] [--json]`: plan a mission and
//! print its summary (or the summary as one JSON object); optionally write the whole plan.

use anyhow::Context;
use skyrelay::config::{Mission, Scheme};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Mission file (TOML).
    mission: PathBuf,
    /// Override `planner.scheme`: delay-limited | delay-tolerant | static | ferry.
    #[arg(long)]
    scheme: Option<Scheme>,
    /// Write the whole plan (parameters, summary, convergence, slots) as JSON to this file.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the summary as one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut mission = Mission::load(&args.mission)?;
    if let Some(s) = args.scheme {
        mission.planner.scheme = s;
        mission
            .validate()
            .with_context(|| format!("mission with --scheme {s}"))?;
    }
    let plan = skyrelay::plan::make_plan(&mission)
        .with_context(|| format!("planning {}", args.mission.display()))?;
    if let Some(out) = &args.out {
        let text = serde_json::to_string_pretty(&plan)?;
        std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
    }
    let s = &plan.summary;
    if args.json {
        let obj = serde_json::json!({
            "scheme": s.scheme.as_str(),
            "avg_throughput_bps": s.avg_throughput_bps,
            "avg_delay_slots": s.avg_delay_slots,
            "iterations": s.iterations,
            "solve_ms": s.solve_ms,
        });
        println!("{obj}");
    } else {
        println!("scheme              {}", s.scheme);
        println!(
            "avg throughput      {:.6e} bit/s (exact)",
            s.avg_throughput_bps
        );
        println!("avg delay           {:.3} slots", s.avg_delay_slots);
        println!("SCA iterations      {}", s.iterations);
        println!("solve time          {:.1} ms", s.solve_ms);
        if let Some(out) = &args.out {
            println!("plan written to     {}", out.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
