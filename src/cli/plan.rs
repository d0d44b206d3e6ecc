//! `skyrelay plan MISSION.toml [--scheme S] [--out plan.json] [--json] [--verbose]`: plan a
//! mission and print its summary (or the summary as one JSON object); optionally write the
//! whole plan. `--verbose` adds one record per SCA start. A plan whose SCA stopped before
//! converging says so in the summary (`converged`) and with a warning on stderr.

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
    /// Also print one record per SCA start (name, iterations, exact score, pruned, converged).
    #[arg(long, short)]
    verbose: bool,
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
    if !s.converged {
        eprintln!(
            "warning: the plan did not converge: its SCA stopped after {} iterations \
             (planner.max_iterations = {}) while still improving by more than planner.tolerance \
             = {:e}; raise planner.max_iterations",
            s.iterations, mission.planner.max_iterations, mission.planner.tolerance
        );
    }
    if args.json {
        let mut obj = serde_json::json!({
            "scheme": s.scheme.as_str(),
            "avg_throughput_bps": s.avg_throughput_bps,
            "avg_delay_slots": s.avg_delay_slots,
            "iterations": s.iterations,
            "solve_ms": s.solve_ms,
            "converged": s.converged,
            "coarse_factor": s.coarse_factor,
        });
        if args.verbose {
            obj["starts"] = serde_json::to_value(&s.starts)?;
        }
        println!("{obj}");
    } else {
        println!("scheme              {}", s.scheme);
        println!(
            "avg throughput      {:.6e} bit/s (exact)",
            s.avg_throughput_bps
        );
        println!("avg delay           {:.3} slots", s.avg_delay_slots);
        println!("SCA iterations      {}", s.iterations);
        println!(
            "converged           {}",
            if s.converged { "yes" } else { "NO" }
        );
        println!("solve time          {:.1} ms", s.solve_ms);
        if s.coarse_factor > 1 {
            println!(
                "coarse stage        slot ×{} first ({} s slots)",
                s.coarse_factor,
                f64::from(s.coarse_factor) * plan.parameters.horizon.slot_s
            );
        }
        if args.verbose && !s.starts.is_empty() {
            println!(
                "starts              name, SCA iterations (coarse + own slots), exact bit/s, \
                 pruned, converged"
            );
            for r in &s.starts {
                let exact = r.exact_bps.map_or("-".into(), |b| format!("{b:.6e}"));
                println!(
                    "  {}{:<18} {:>5} {:>14} {:>6} {:>9}",
                    if r.best { "*" } else { " " },
                    r.name,
                    format!("{}+{}", r.coarse_iterations, r.iterations),
                    exact,
                    if r.pruned { "pruned" } else { "-" },
                    if r.converged { "yes" } else { "no" }
                );
                if let Some(e) = &r.error {
                    println!("    {:<18} failed: {e}", "");
                }
            }
        }
        if let Some(out) = &args.out {
            println!("plan written to     {}", out.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
