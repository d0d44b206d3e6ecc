//! `skyrelay upload`: plan (or read `--waypoints`), upload to the vehicle, verify, summarise.
//!
//! Exit codes: the table in `skyrelay::ops::exit` (0 success; 1 bad input; 2 no link or no
//! vehicle; 3 the upload or its verification failed, the message naming the step and what the
//! vehicle now holds; 4 refused: S too far from the vehicle's home, or the plan beyond the
//! vehicle's limits or fence).

use anyhow::Context;
use skyrelay::autopilot::Autopilot;
use skyrelay::config::Mission;
use skyrelay::mavlink::mission::{self, UploadConfig, UploadReport};
use skyrelay::mavlink::transport::{self, Link, LinkConfig, LinkStats, Target};
use skyrelay::mission::legs::LegKinematics;
use skyrelay::mission::limits::{self, HomeInPlan};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Exit code: no link or no vehicle.
pub const EXIT_LINK: u8 = skyrelay::ops::exit::Exit::NoLink.code();
/// Exit code: the mission operation failed.
pub const EXIT_MISSION: u8 = skyrelay::ops::exit::Exit::MissionFailed.code();
/// Exit code: refused for this vehicle (S too far from its home, the plan beyond its limits).
pub const EXIT_REFUSED: u8 = skyrelay::ops::exit::Exit::Refused.code();
/// Exit code: bad input (a clamped mission that no longer validates or plans).
const EXIT_BAD_INPUT: u8 = skyrelay::ops::exit::Exit::BadInput.code();

/// Connection options shared by `upload` and `download`.
#[derive(clap::Args, Debug, Clone)]
pub struct LinkArgs {
    /// MAVLink connection: udpin:HOST:PORT (listen), udpout:HOST:PORT (send to) or
    /// tcpout:HOST:PORT.
    #[arg(long, value_name = "URL")]
    pub connect: String,
    /// The autopilot as SYS:COMP (default: the first autopilot HEARTBEAT heard).
    #[arg(long, value_name = "SYS:COMP")]
    pub target: Option<String>,
    /// MAVLink 2 signing key file (32 raw bytes or 64 hex digits): sign everything sent, drop
    /// unsigned or badly signed messages.
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// Our MAVLink system id (component is 191, onboard computer).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=255))]
    pub own_system: u8,
    /// Seconds to wait for the vehicle's HEARTBEAT.
    #[arg(long, default_value_t = 10.0)]
    pub heartbeat_timeout_s: f64,
    /// Wait for MISSION_COUNT's first request / MISSION_COUNT of a download, ms (resent at this period).
    #[arg(long, default_value_t = 1500)]
    pub count_timeout_ms: u64,
    /// Wait for the final MISSION_ACK, ms; also the unit of the silence budget.
    #[arg(long, default_value_t = 1500)]
    pub ack_timeout_ms: u64,
    /// Resend period of the pending item / outstanding download requests, ms.
    #[arg(long, default_value_t = 250)]
    pub item_timeout_ms: u64,
    /// Most mission items sent ahead of the vehicle's request (adaptive window; 1 = one per request).
    #[arg(long, default_value_t = 32)]
    pub upload_window: u16,
    /// A step fails after (retries + 1) passive timeouts without any answer.
    #[arg(long, default_value_t = 5)]
    pub retries: u32,
    /// Overall bound in seconds (default 30 s + 0.5 s per item).
    #[arg(long)]
    pub deadline_s: Option<f64>,
    /// Print the result as one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn secs(field: &str, s: f64) -> anyhow::Result<Duration> {
    if !(s.is_finite() && s > 0.0 && s <= 86_400.0) {
        anyhow::bail!("--{field} = {s} is out of range (allowed: 0 < s <= 86400)");
    }
    Ok(Duration::from_secs_f64(s))
}

impl LinkArgs {
    pub fn link_config(&self) -> anyhow::Result<LinkConfig> {
        transport::check_url(&self.connect)?;
        let mut c = LinkConfig::new(self.connect.clone());
        if let Some(t) = &self.target {
            c.target = Some(transport::parse_target(t)?);
        }
        if let Some(p) = &self.signing_key {
            c.signing_key = Some(transport::read_signing_key(p)?);
        }
        c.own_system = self.own_system;
        Ok(c)
    }

    pub fn upload_config(&self) -> anyhow::Result<UploadConfig> {
        let c = UploadConfig {
            count_timeout: Duration::from_millis(self.count_timeout_ms),
            ack_timeout: Duration::from_millis(self.ack_timeout_ms),
            item_timeout: Duration::from_millis(self.item_timeout_ms),
            upload_window: self.upload_window,
            retries: self.retries,
            deadline: self.deadline_s.map(|s| secs("deadline-s", s)).transpose()?,
            target_timeout: secs("heartbeat-timeout-s", self.heartbeat_timeout_s)?,
            ..UploadConfig::default()
        };
        c.validate()
            .map_err(|e| anyhow::anyhow!("--{}", e.to_string().replace('_', "-")))?;
        Ok(c)
    }

    /// Opens the link and waits for the vehicle.
    pub async fn open(&self) -> Result<(Link, Target), (u8, anyhow::Error)> {
        let cfg = self.link_config().map_err(|e| (1, e))?;
        let timeout = secs("heartbeat-timeout-s", self.heartbeat_timeout_s).map_err(|e| (1, e))?;
        let link = Link::connect(cfg)
            .await
            .map_err(|e| (EXIT_LINK, anyhow::Error::new(e)))?;
        let target = link.wait_for_target(timeout).await.map_err(|e| {
            (
                EXIT_LINK,
                anyhow::Error::new(e).context(format!("connecting to {}", self.connect)),
            )
        })?;
        Ok((link, target))
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The mission file to plan (not needed with --waypoints).
    #[arg(value_name = "MISSION.toml", required_unless_present = "waypoints")]
    pub mission: Option<PathBuf>,
    /// Upload this QGC WPL 110 file instead of planning.
    #[arg(long, value_name = "FILE")]
    pub waypoints: Option<PathBuf>,
    /// Upload without downloading it back to compare (not recommended).
    #[arg(long)]
    pub no_verify: bool,
    /// Seconds to wait for the vehicle's home (HOME_POSITION, GPS_GLOBAL_ORIGIN or
    /// GLOBAL_POSITION_INT) for the site.max_home_distance_m check of a MISSION.toml.
    #[arg(long, default_value_t = 5.0)]
    pub home_timeout_s: f64,
    /// The vehicle's own limits for a MISSION.toml's plan, read from its parameters as `run`
    /// reads them: refuse a plan beyond its speed, acceleration, tilt or fence (exit 4, nothing
    /// sent), clamp V_max / A_max to them (and to PX4's fastest mission leg) and plan after
    /// connecting, or ignore them (the autopilot's default kinematics). With refuse or clamp
    /// the legs are timed with the vehicle's own kinematics. Not applied to --waypoints files.
    #[arg(long, value_enum, default_value = "refuse")]
    pub vehicle_limits: UploadLimits,
    #[command(flatten)]
    pub link: LinkArgs,
}

/// `upload --vehicle-limits`: `run`'s refuse / clamp / ignore. Refuse and ignore plan before
/// connecting; clamp plans once the vehicle's limits are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum UploadLimits {
    /// Refuse a plan beyond the vehicle's limits or fence (exit 4), naming the parameters.
    Refuse,
    /// Lower V_max / A_max to the vehicle's limits (in mission mode: PX4's legs at most
    /// 0.9·MPC_XY_VEL_MAX), then plan; a plan still beyond them (its fence) is refused.
    Clamp,
    /// Do not read the vehicle's limits.
    Ignore,
}

/// Everything `--json` prints.
#[derive(serde::Serialize)]
struct JsonReport<'a> {
    ok: bool,
    #[serde(flatten)]
    report: Option<&'a UploadReport>,
    error: Option<String>,
    step: Option<String>,
    previous_mission: Option<String>,
    target: Option<String>,
    link: LinkStats,
}

/// One thread: the receive task and the protocol driver hand each message over without a
/// cross-thread wake-up, which is most of the per-item latency on loopback.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

/// Where the items come from, resolved before any network traffic (a clamped plan: its mission
/// read and checked, the planning left until the vehicle's limits are known).
enum Source {
    File(Vec<::mavlink::dialects::common::MISSION_ITEM_INT_DATA>),
    Plan(Box<Mission>, Box<skyrelay::trajectory::Plan>),
    Clamped(Box<Mission>, PathBuf),
}

fn source(args: &Args) -> anyhow::Result<Source> {
    if let Some(w) = &args.waypoints {
        let items = skyrelay::mission::wpl::read_file(w)?;
        return Ok(Source::File(items));
    }
    let path = args
        .mission
        .as_ref()
        .context("a MISSION.toml or --waypoints FILE is needed")?;
    let m = Mission::load(path)?;
    if args.vehicle_limits == UploadLimits::Clamp {
        return Ok(Source::Clamped(Box::new(m), path.clone()));
    }
    let plan = plan(&m, path)?;
    Ok(Source::Plan(Box::new(m), Box::new(plan)))
}

fn plan(m: &Mission, path: &std::path::Path) -> anyhow::Result<skyrelay::trajectory::Plan> {
    skyrelay::plan::make_plan(m).with_context(|| {
        format!(
            "planning {} failed (use --waypoints FILE to upload a prepared QGC WPL 110 file)",
            path.display()
        )
    })
}

fn items_for(
    src: Source,
    target: &Target,
    kinematics: Option<LegKinematics>,
) -> anyhow::Result<Vec<::mavlink::dialects::common::MISSION_ITEM_INT_DATA>> {
    match src {
        Source::File(items) => Ok(items),
        Source::Clamped(..) => anyhow::bail!("internal: a clamped mission was not planned"),
        Source::Plan(m, plan) => {
            let mut opts = skyrelay::mission::waypoints::MissionOptions::from_mission(&m, &plan);
            let vehicle = Autopilot::from_mav(target.autopilot);
            if let Some(v) = vehicle {
                if v != opts.autopilot {
                    tracing::warn!(
                        "mission.autopilot is {:?} but the vehicle says {:?}: building for the vehicle",
                        opts.autopilot,
                        v
                    );
                    opts.autopilot = v;
                    opts.kinematics = LegKinematics::default_for(v);
                }
            }
            if let Some(k) = kinematics {
                opts.kinematics = k;
            }
            let mp = skyrelay::mission::waypoints::build_mission(&plan, &opts)?;
            Ok(mp.items)
        }
    }
}

/// Refuses a mission whose S is farther than `site.max_home_distance_m` from the vehicle's
/// home (exit 4), or whose home the vehicle does not report within `timeout` (exit 2).
/// Returns the home it checked (None when the check is off, `site.max_home_distance_m = inf`).
async fn check_home(
    link: &Link,
    m: &Mission,
    timeout: Duration,
) -> Result<Option<skyrelay::config::Geodetic>, (u8, String)> {
    let max = m.site.max_home_distance_m;
    if max == f64::INFINITY {
        return Ok(None);
    }
    let home = skyrelay::mavlink::home::vehicle_home(link, timeout, Duration::from_secs(2))
        .await
        .map_err(|e| (EXIT_LINK, format!("waiting for the vehicle's home: {e}")))?
        .ok_or_else(|| {
            (
                EXIT_LINK,
                format!(
                    "no HOME_POSITION, GPS_GLOBAL_ORIGIN or GLOBAL_POSITION_INT from the vehicle \
                     within {} s: cannot check site.max_home_distance_m = {max} m (set it to inf \
                     to upload without the check)",
                    timeout.as_secs_f64()
                ),
            )
        })?;
    let g = skyrelay::config::Geodetic {
        lat_deg: home.lat_deg,
        lon_deg: home.lon_deg,
        alt_m: home.alt_msl_m,
    };
    let d = skyrelay::mission::home_check::check_home_distance(
        &m.site.source,
        &g,
        home.from.message(),
        max,
    )
    .map_err(|e| (EXIT_REFUSED, e.to_string()))?;
    tracing::info!(
        distance_m = d,
        home_from = home.from.message(),
        "the mission's S is within site.max_home_distance_m of the vehicle's home"
    );
    Ok(Some(g))
}

/// Reads the vehicle's limits as `run` does (`daemon::wiring::read_vehicle_limits`, at most
/// 3 s), for the autopilot the vehicle says it is.
async fn read_limits(
    link: &Link,
    target: &Target,
    m: &Mission,
) -> Result<limits::VehicleLimits, (u8, String)> {
    let ap = Autopilot::from_mav(target.autopilot).unwrap_or(m.mission.autopilot);
    skyrelay::daemon::wiring::read_vehicle_limits(link, ap)
        .await
        .map_err(|e| (EXIT_LINK, format!("reading the vehicle's limits: {e}")))
}

/// Lowers the mission's V_max / A_max to the vehicle's limits (mission mode: an upload is a
/// mission), each change on stderr as `run` logs it, then plans it.
fn clamp_and_plan(
    mut m: Mission,
    path: &std::path::Path,
    l: &limits::VehicleLimits,
) -> anyhow::Result<Source> {
    let v = &mut m.vehicle;
    let c = limits::clamp(v.v_max_mps, v.a_max_mps2, l, true);
    for change in &c.changes {
        tracing::warn!(%change, "planning within the vehicle's limits (--vehicle-limits clamp)");
    }
    v.v_max_mps = c.v_max_mps;
    v.a_max_mps2 = c.a_max_mps2;
    m.validate()
        .with_context(|| format!("{} clamped to the vehicle's limits", path.display()))?;
    let plan = plan(&m, path)?;
    Ok(Source::Plan(Box::new(m), Box::new(plan)))
}

/// Refuses `plan` beyond the vehicle's limits `l` or its fence (exit 4), with home where the
/// vehicle reports it.
fn check_limits(
    l: &limits::VehicleLimits,
    m: &Mission,
    plan: &skyrelay::trajectory::Plan,
    home: Option<skyrelay::config::Geodetic>,
) -> Result<(), (u8, String)> {
    let frame = skyrelay::mission::geo::LocalFrame::from_mission(m);
    let home_in_plan = home.map(|h| HomeInPlan::of(m, &frame, &h));
    let used = limits::check_plan(plan, l, home_in_plan).map_err(|e| {
        (
            EXIT_REFUSED,
            format!("{e}; nothing sent, the vehicle keeps its mission (--vehicle-limits ignore uploads it anyway)"),
        )
    })?;
    tracing::info!(
        speed_mps = used.speed_mps,
        tilt_deg = used.tilt_deg,
        "the plan is within the vehicle's limits"
    );
    if let Some(w) = limits::mission_leg_cap_exceeded(&used, l) {
        tracing::warn!("{w}");
    }
    Ok(())
}

/// The home check, then the vehicle's limits read (unless ignored), the clamped mission planned
/// and the plan checked against them. Returns the source to upload and the vehicle's kinematics.
async fn prepare(
    link: &Link,
    target: &Target,
    src: Source,
    args: &Args,
    home_timeout: Duration,
) -> Result<(Source, Option<LegKinematics>), (u8, String)> {
    let m = match &src {
        Source::File(_) => return Ok((src, None)),
        Source::Plan(m, _) | Source::Clamped(m, _) => m,
    };
    let home = check_home(link, m, home_timeout).await?;
    if args.vehicle_limits == UploadLimits::Ignore {
        return Ok((src, None));
    }
    let l = read_limits(link, target, m)
        .await
        .map_err(|(c, e)| (c, format!("vehicle limits: {e}")))?;
    let src = match src {
        Source::Clamped(m, path) => {
            clamp_and_plan(*m, &path, &l).map_err(|e| (EXIT_BAD_INPUT, format!("{e:#}")))?
        }
        other => other,
    };
    if let Source::Plan(m, plan) = &src {
        check_limits(&l, m, plan, home).map_err(|(c, e)| (c, format!("vehicle limits: {e}")))?;
    }
    Ok((src, Some(l.kinematics)))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let src = source(&args)?;
    let home_timeout = secs("home-timeout-s", args.home_timeout_s)?;
    let mut cfg = args.link.upload_config()?;
    cfg.verify = !args.no_verify;
    let rt = runtime()?;
    rt.block_on(async move {
        let (link, target) = match args.link.open().await {
            Ok(x) => x,
            Err((code, e)) => {
                eprintln!("skyrelay: error: {e:#}");
                return Ok(ExitCode::from(code));
            }
        };
        let (src, kinematics) = match prepare(&link, &target, src, &args, home_timeout).await {
            Ok(x) => x,
            Err((code, msg)) => {
                eprintln!("skyrelay: error: {msg}");
                return Ok(ExitCode::from(code));
            }
        };
        let items = items_for(src, &target, kinematics)?;
        let r = mission::upload(&link, &items, &cfg).await;
        let tgt = format!(
            "{}:{} ({:?})",
            target.system, target.component, target.autopilot
        );
        match r {
            Ok(report) => {
                if args.link.json {
                    let j = JsonReport {
                        ok: true,
                        report: Some(&report),
                        error: None,
                        step: None,
                        previous_mission: None,
                        target: Some(tgt),
                        link: link.stats(),
                    };
                    println!("{}", serde_json::to_string(&j)?);
                } else {
                    println!("{}", summary(&report, &tgt));
                }
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => {
                if args.link.json {
                    let j = JsonReport {
                        ok: false,
                        report: None,
                        error: Some(e.to_string()),
                        step: e.step().map(|s| s.to_string()),
                        previous_mission: e.previous().map(|p| p.to_string()),
                        target: Some(tgt),
                        link: link.stats(),
                    };
                    println!("{}", serde_json::to_string(&j)?);
                }
                eprintln!("skyrelay: upload failed: {e}");
                Ok(ExitCode::from(EXIT_MISSION))
            }
        }
    })
}

/// The one-line summary.
pub fn summary(r: &UploadReport, target: &str) -> String {
    let verified = if r.verified {
        "verified"
    } else {
        "NOT verified"
    };
    let ack = match r.ack {
        mission::AckState::Accepted => "ACK accepted".to_string(),
        mission::AckState::Missing => "final ACK lost, settled by read-back".to_string(),
    };
    let mut s = format!(
        "uploaded {} items to {target} in {:.2} s, {} retries, {verified} ({ack}",
        r.items, r.seconds, r.retries
    );
    if r.opaque_id != 0 {
        s.push_str(&format!(", opaque_id 0x{:08x}", r.opaque_id));
    }
    if r.restarts > 0 {
        s.push_str(&format!(
            ", restarted {} time(s) after a vehicle reboot",
            r.restarts
        ));
    }
    s.push(')');
    s
}
