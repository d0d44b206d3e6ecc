//! `skyrelay score MISSION.toml|PLAN.json --track FILE [--format auto|record|csv|tlog] [--start auto|first|S]
//! [--sysid N] [--json]`: the exact throughput a recorded track delivers, beside the planned.

use anyhow::Context;
use skyrelay::config::Mission;
use skyrelay::record::{self, StartTime, TrackFormat};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Clone, Copy, clap::ValueEnum)]
enum Format {
    Auto,
    Record,
    Csv,
    Tlog,
}

#[derive(clap::Args)]
pub struct Args {
    /// The mission (TOML) the track is scored against, or a plan file (plan.json, as `run
    /// --dry-run` or `plan --out` writes it): its effective parameters are the mission, and its
    /// own throughput is the planned figure (e.g. a plan clamped to the vehicle's limits).
    mission: PathBuf,
    /// The track: a flight record (flight.json), a CSV (t_s,lat_deg,lon_deg,alt_m or
    /// t_s,x_m,y_m,z_m) or a MAVLink .tlog.
    #[arg(long)]
    track: PathBuf,
    /// Track format; auto guesses from the extension, then the content.
    #[arg(long, value_enum, default_value = "auto")]
    format: Format,
    /// Where slot 0 is: auto (a record's first plan; a CSV/tlog's first sample at flight
    /// height), first (the first sample), or seconds after the first sample.
    #[arg(long, default_value = "auto")]
    start: String,
    /// The vehicle's MAVLink system id in a tlog (default: the first vehicle heard).
    #[arg(long)]
    sysid: Option<u32>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

fn parse_start(s: &str) -> anyhow::Result<StartTime> {
    Ok(match s {
        "auto" => StartTime::Auto,
        "first" => StartTime::First,
        _ => match s.parse::<f64>() {
            Ok(v) if v.is_finite() && (0.0..=1e6).contains(&v) => StartTime::After(v),
            _ => anyhow::bail!(
                "--start {s:?}: allowed auto, first, or seconds after the first sample in \
                 [0, 1e6]"
            ),
        },
    })
}

/// The mission and, for a plan file, its planned throughput (bit/s).
fn load_mission_or_plan(path: &std::path::Path) -> anyhow::Result<(Mission, Option<f64>)> {
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"))
    {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the plan file {}", path.display()))?;
        let plan: skyrelay::trajectory::Plan = serde_json::from_str(&text).with_context(|| {
            format!(
                "{} is not a plan file (plan.json as `run --dry-run` or `plan --out` writes it)",
                path.display()
            )
        })?;
        plan.parameters
            .validate()
            .with_context(|| format!("the parameters of the plan file {}", path.display()))?;
        let bps = plan.summary.avg_throughput_bps;
        return Ok((plan.parameters, Some(bps)));
    }
    Ok((Mission::load(path)?, None))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (mission, planned_bps) = load_mission_or_plan(&args.mission)?;
    let start = parse_start(&args.start)?;
    let format = match args.format {
        Format::Auto => None,
        Format::Record => Some(TrackFormat::Record),
        Format::Csv => Some(TrackFormat::Csv),
        Format::Tlog => Some(TrackFormat::Tlog),
    };
    let r = record::score_file_against(
        &mission,
        planned_bps,
        &args.track,
        format,
        start,
        args.sysid,
    )
    .with_context(|| format!("scoring {}", args.track.display()))?;
    let s = &r.score;
    if args.json {
        let mut obj = serde_json::to_value(s)?;
        obj["format"] = r.loaded.format.as_str().into();
        obj["planned_source"] = r.planned_source.into();
        obj["avg_delay_slots"] = r.flown.avg_delay_slots.into();
        if let Some((sys, st)) = r.loaded.tlog {
            obj["tlog"] = serde_json::json!({
                "system_id": sys,
                "frames": st.frames,
                "undecoded_frames": st.undecoded_frames,
                "skipped_bytes": st.skipped_bytes,
                "truncated": st.truncated,
            });
        }
        println!("{obj}");
        return Ok(ExitCode::SUCCESS);
    }
    let sm = &s.sampling;
    println!(
        "track               {} ({}), {} samples, median interval {:.3} s, largest gap {:.3} s",
        args.track.display(),
        r.loaded.format.as_str(),
        sm.samples,
        sm.median_interval_s,
        sm.max_gap_s
    );
    if let Some((sys, st)) = r.loaded.tlog {
        println!(
            "tlog                system {sys}: {} frames decoded, {} of other dialects, {} bytes \
             skipped{}",
            st.frames,
            st.undecoded_frames,
            st.skipped_bytes,
            if st.truncated { ", truncated" } else { "" }
        );
    }
    println!(
        "slots               {} of {} covered, slot 0 at t = {:.3} s of the track",
        s.covered_slots, s.slots, s.start_s
    );
    if sm.median_interval_s > mission.horizon.slot_s {
        println!(
            "warning             the track samples less often than the slot rate ({} s)",
            mission.horizon.slot_s
        );
    }
    let links = match s.links {
        record::LinkSource::Mission => "mission links",
        record::LinkSource::EstimatesInForce => "link estimates in force",
    };
    println!(
        "flown               {:.6e} bit/s (exact, {links})",
        s.flown_avg_throughput_bps
    );
    if let Some(n) = s.flown_mission_links_avg_throughput_bps {
        println!("flown, mission links {n:.6e} bit/s");
    }
    println!(
        "planned             {:.6e} bit/s ({})",
        s.planned_avg_throughput_bps, r.planned_source
    );
    println!("ratio               {:.4}", s.ratio);
    Ok(ExitCode::SUCCESS)
}
