//! `skyrelay run`: fly a mission (the daemon), or with `--dry-run` plan it and export the
//! mission files.

use anyhow::Context as _;
use skyrelay::autopilot::Autopilot;
use skyrelay::config::Mission;
use skyrelay::daemon::clock::ClockSource;
use skyrelay::daemon::pulse::Pulse;
use skyrelay::daemon::status::Outcome;
use skyrelay::daemon::{shutdown, DaemonError, LimitsPolicy, RunConfig, RunMode, StatusLine};
use skyrelay::mavlink::transport::{parse_target, read_signing_key, LinkConfig};
use skyrelay::mission::export::DryRunVehicle;
use skyrelay::mission::limits::{self, HomeInPlan, VehicleLimits};
use skyrelay::mission::paramfile;
use skyrelay::ops::exit::Exit;
use skyrelay::ops::notify::Notifier;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

#[derive(clap::Args)]
pub struct Args {
    /// Mission file (TOML), e.g. missions/paper-default.toml.
    pub mission: PathBuf,
    /// Plan and write the mission files to --out instead of flying; touches no network.
    #[arg(long)]
    pub dry_run: bool,
    /// Output folder: the dry run's files (replaced as a whole; created if missing), or the
    /// flight record of a flight (flight.json, flight.svg).
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Mission dialect: ardupilot | px4 (default: the mission file's mission.autopilot; when
    /// flying, the vehicle's HEARTBEAT decides).
    #[arg(long, value_parser = parse_autopilot)]
    pub autopilot: Option<Autopilot>,
    /// Connection to the autopilot: udpin:HOST:PORT, udpout:HOST:PORT or tcpout:HOST:PORT.
    #[arg(long, required_unless_present = "dry_run")]
    pub connect: Option<String>,
    /// How the vehicle follows the plan: an uploaded mission (AUTO / MISSION) or a setpoint
    /// stream (GUIDED / OFFBOARD).
    #[arg(long, value_enum, default_value = "mission")]
    pub mode: Mode,
    /// Arm, take off and change modes ourselves (otherwise wait for the pilot to do it).
    #[arg(long)]
    pub arm: bool,
    /// Also take link estimates as JSON lines on a UDP port: udp:PORT binds 127.0.0.1;
    /// udp:ADDR:PORT binds ADDR (anything but loopback is warned about: the estimates are
    /// unauthenticated and can trigger re-plans).
    #[arg(long, value_name = "udp:[ADDR:]PORT")]
    pub estimates: Option<String>,
    /// Print one JSON status line per second on stdout.
    #[arg(long)]
    pub status_json: bool,
    /// The autopilot's SYS:COMP (default: the first autopilot HEARTBEAT heard).
    #[arg(long)]
    pub target: Option<String>,
    /// MAVLink 2 signing key file (32 bytes raw or 64 hex characters).
    #[arg(long)]
    pub signing_key: Option<PathBuf>,
    /// Our MAVLink system id (component is 191, onboard computer), as for `upload`.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=255))]
    pub own_system: u8,
    /// The vehicle's own limits, read from its parameters at start-up (ArduCopter WPNAV_SPEED,
    /// WPNAV_ACCEL, WPNAV_SPEED_UP/DN, ANGLE_MAX, FENCE_*; PX4 MPC_XY_VEL_MAX, MPC_ACC_HOR,
    /// MPC_Z_VEL_MAX_UP/DN, MPC_TILTMAX_AIR, GF_*): refuse a plan beyond them (naming each
    /// parameter), clamp V_max / A_max to them before planning, or ignore them.
    #[arg(long, value_enum, default_value = "refuse")]
    pub vehicle_limits: Limits,
    /// Dry run only: a vehicle parameter file (MAVProxy .parm `NAME VALUE`, Mission Planner
    /// `NAME,VALUE`, QGroundControl .params). The plan is checked against its limits as `run`
    /// checks the vehicle's (--vehicle-limits refuse or clamp; home at S), and the mission's
    /// legs are modelled with its kinematics instead of the autopilot's defaults.
    #[arg(long, value_name = "FILE", requires = "dry_run")]
    pub params: Option<PathBuf>,
    /// The clock the plan is flown on: the companion computer's (default) or the autopilot's
    /// own boot clock (time_boot_ms of its GLOBAL_POSITION_INT), for a simulator that keeps its
    /// own clock (PX4 SIH runs in lockstep, at 0.87-0.99 of the wall on a loaded machine).
    #[arg(long, value_enum, default_value = "companion")]
    pub clock: Clock,
    /// Seconds to wait for the vehicle's HEARTBEAT.
    #[arg(long, default_value_t = 30.0)]
    pub heartbeat_timeout_s: f64,
    /// Seconds to wait for the flight to start (pilot arming, takeoff, reaching the start).
    #[arg(long, default_value_t = 300.0)]
    pub start_timeout_s: f64,
}

/// `--mode`: the CLI's names for [`RunMode`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Upload a time-stamped mission and fly it in AUTO (ArduPilot) / MISSION (PX4).
    Mission,
    /// Stream SET_POSITION_TARGET_LOCAL_NED in GUIDED (ArduPilot) / OFFBOARD (PX4).
    Guided,
}

impl From<Mode> for RunMode {
    fn from(m: Mode) -> RunMode {
        match m {
            Mode::Mission => RunMode::Mission,
            Mode::Guided => RunMode::Guided,
        }
    }
}

/// `--clock`: the CLI's names for [`ClockSource`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Clock {
    /// The companion computer's monotonic clock.
    Companion,
    /// The autopilot's boot clock, estimated from its GLOBAL_POSITION_INT time_boot_ms.
    Autopilot,
}

impl From<Clock> for ClockSource {
    fn from(c: Clock) -> ClockSource {
        match c {
            Clock::Companion => ClockSource::Companion,
            Clock::Autopilot => ClockSource::Autopilot,
        }
    }
}

/// `--vehicle-limits`: the CLI's names for [`LimitsPolicy`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Limits {
    /// Refuse a plan beyond the vehicle's limits or fence (exit 4), naming the parameters.
    Refuse,
    /// Lower vehicle.v_max_mps / a_max_mps2 to the vehicle's limits before planning.
    Clamp,
    /// Do not read the vehicle's limits.
    Ignore,
}

impl From<Limits> for LimitsPolicy {
    fn from(l: Limits) -> LimitsPolicy {
        match l {
            Limits::Refuse => LimitsPolicy::Refuse,
            Limits::Clamp => LimitsPolicy::Clamp,
            Limits::Ignore => LimitsPolicy::Ignore,
        }
    }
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
    fly(args, mission)
}

/// Plans with the planner, checks, and writes every export (nothing in part on error). With
/// `--params`, first what `run` does with the vehicle's parameters: clamp V_max / A_max
/// (`--vehicle-limits clamp`), then refuse a plan beyond the limits or fence (exit 4).
fn dry_run(args: &Args, mission: &Mission) -> anyhow::Result<ExitCode> {
    let mut mission = mission.clone();
    let vehicle = match &args.params {
        None => None,
        Some(path) => match vehicle_from_file(args, path, &mut mission)? {
            Ok(l) => Some((l, path.display().to_string())),
            Err(code) => return Ok(code),
        },
    };
    let plan = skyrelay::plan::make_plan(&mission)
        .with_context(|| format!("planning {}", args.mission.display()))?;
    let vehicle = match vehicle {
        None => None,
        Some((limits, path)) => {
            // Home at S, as the dry run's mission files assume.
            let frame = skyrelay::mission::geo::LocalFrame::from_mission(&mission);
            let home = HomeInPlan::of(&mission, &frame, &mission.site.source);
            match limits::check_plan(&plan, &limits, Some(home)) {
                Ok(used) => Some(DryRunVehicle {
                    kinematics: limits.kinematics,
                    source: path.clone(),
                    summary: vehicle_summary(&path, &limits, &used),
                }),
                Err(e) => {
                    eprintln!(
                        "skyrelay: error: vehicle limits ({path}, home at S): {e}; nothing written"
                    );
                    return Ok(Exit::Refused.into());
                }
            }
        }
    };
    let report = skyrelay::mission::export::dry_run_for(
        &plan,
        &args.out,
        Some(args.autopilot.unwrap_or(mission.mission.autopilot)),
        vehicle.as_ref(),
    )
    .with_context(|| format!("dry run of {} (nothing written)", args.mission.display()))?;
    // A closed stdout (`| head`) is not an error of the dry run: the files are written.
    use std::io::Write as _;
    let _ = writeln!(std::io::stdout(), "{report}");
    Ok(ExitCode::SUCCESS)
}

/// The vehicle's limits from a parameter file for `--params`, with `mission`'s V_max / A_max
/// clamped to them under `--vehicle-limits clamp` (each change on stderr, as `run` logs it).
/// `Err(code)` when the run must end here.
fn vehicle_from_file(
    args: &Args,
    path: &std::path::Path,
    mission: &mut Mission,
) -> anyhow::Result<Result<VehicleLimits, ExitCode>> {
    let shown = path.display().to_string();
    let policy: LimitsPolicy = args.vehicle_limits.into();
    if policy == LimitsPolicy::Ignore {
        eprintln!(
            "skyrelay: error: --params {shown} with --vehicle-limits ignore: nothing would be \
             checked (allowed: refuse, clamp)"
        );
        return Ok(Err(Exit::BadInput.into()));
    }
    let values = paramfile::load(path).with_context(|| format!("--params {shown}"))?;
    let ap = args.autopilot.unwrap_or(mission.mission.autopilot);
    let names = limits::param_names(ap);
    let missing: Vec<&str> = names
        .iter()
        .copied()
        .filter(|n| !values.contains_key(*n))
        .collect();
    if missing.len() == names.len() {
        eprintln!(
            "skyrelay: error: --params {shown} holds none of the {ap} parameters skyrelay \
             reads ({}); a file of the other autopilot? (--autopilot ardupilot | px4)",
            names.join(", ")
        );
        return Ok(Err(Exit::BadInput.into()));
    }
    if !missing.is_empty() {
        tracing::warn!(file = %shown, ?missing, "parameters not in the file: those limits are not checked, the legs use the autopilot's defaults for them");
    }
    let l = VehicleLimits::from_params(ap, &values);
    if policy == LimitsPolicy::Clamp {
        let v = &mut mission.vehicle;
        let c = limits::clamp(v.v_max_mps, v.a_max_mps2, &l, args.mode == Mode::Mission);
        for change in &c.changes {
            tracing::warn!(%change, "planning within the vehicle's limits (--vehicle-limits clamp)");
        }
        v.v_max_mps = c.v_max_mps;
        v.a_max_mps2 = c.a_max_mps2;
    }
    Ok(Ok(l))
}

/// The summary's `vehicle` line: the file and the plan's peaks against its limits.
fn vehicle_summary(path: &str, l: &VehicleLimits, used: &limits::LimitsUsed) -> String {
    let of = |x: Option<limits::Limit>| x.map_or("unchecked".to_string(), |l| l.to_string());
    format!(
        "parameters from {path}: speed {:.3} m/s ({}), tilt {:.3} ° ({}), within the limits",
        used.speed_mps,
        of(l.speed_xy),
        used.tilt_deg,
        of(l.tilt_max)
    )
}

/// The daemon: connect, plan, upload or stream, follow the clock, re-plan; summary at the end.
fn fly(args: Args, mut mission: Mission) -> anyhow::Result<ExitCode> {
    let url = args
        .connect
        .clone()
        .context("--connect URL is required without --dry-run")?;
    if let Some(a) = args.autopilot {
        mission.mission.autopilot = a;
    }
    let mut link = LinkConfig::new(url);
    link.own_system = args.own_system;
    if let Some(t) = &args.target {
        link.target = Some(parse_target(t)?);
    }
    if let Some(k) = &args.signing_key {
        link.signing_key = Some(read_signing_key(k)?);
    }
    let mut cfg = RunConfig::new(mission, link, args.mode.into());
    cfg.arm = args.arm;
    cfg.status_json = args.status_json;
    cfg.limits = args.vehicle_limits.into();
    cfg.clock = args.clock.into();
    // The flight record (flight.json, flight.svg) goes to --out.
    cfg.record_dir = Some(args.out.clone());
    cfg.estimates = args
        .estimates
        .as_deref()
        .map(skyrelay::daemon::estimates::parse_source)
        .transpose()
        .map_err(anyhow::Error::msg)?;
    if let Some(addr) = cfg.estimates {
        if skyrelay::daemon::estimates::is_exposed(&addr) {
            tracing::warn!(
                %addr,
                "--estimates binds a non-loopback address: any host that reaches it can send \
                 unauthenticated link estimates (and trigger re-plans)"
            );
        }
    }
    if !(args.heartbeat_timeout_s.is_finite()
        && (0.5..=3_600.0).contains(&args.heartbeat_timeout_s))
    {
        anyhow::bail!(
            "--heartbeat-timeout-s = {} is out of range: allowed [0.5, 3600]",
            args.heartbeat_timeout_s
        );
    }
    cfg.target_timeout = Duration::from_secs_f64(args.heartbeat_timeout_s);
    if !(args.start_timeout_s.is_finite() && (1.0..=86_400.0).contains(&args.start_timeout_s)) {
        anyhow::bail!(
            "--start-timeout-s = {} is out of range: allowed [1, 86400]",
            args.start_timeout_s
        );
    }
    cfg.start_timeout = Duration::from_secs_f64(args.start_timeout_s);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("tokio runtime")?;
    let notifier = std::sync::Arc::new(Notifier::from_env().unwrap_or_else(|e| {
        tracing::warn!(error = %e, "sd_notify socket: notifications off");
        Notifier::disabled()
    }));
    // Signals from here on: the first triggers the shutdown every step of the run selects on
    // (connect, planning, upload, arming, flight, stop), the second ends the process at once.
    let (trigger, token) = shutdown::channel();
    rt.spawn(handle_signals(trigger, notifier.clone()));
    let result = rt.block_on(async {
        let _watchdog = notifier
            .watchdog_period()
            .map(|p| tokio::spawn(watchdog_pings(notifier.clone(), cfg.pulse.clone(), p)));
        notify_logged(notifier.ready());
        notify_logged(notifier.status("connecting"));
        skyrelay::daemon::run(cfg, token).await
    });
    // A solve still running on a blocking thread must not hold the exit.
    rt.shutdown_timeout(Duration::from_secs(1));
    let summary = match result {
        Ok(s) => s,
        Err(e) => {
            notify_logged(notifier.status(&format!("failed: {e}")));
            eprintln!("skyrelay: error: {e}");
            return Ok(daemon_error_exit(&e).into());
        }
    };
    notify_logged(notifier.stopping());
    println!("{}", serde_json::to_string(&StatusLine::Summary(&summary))?);
    eprintln!(
        "skyrelay run: {:?} after {:.1} s ({} mode{}): {} re-plan(s), {} failed re-plan(s), \
         {} failed upload(s), tracking error mean {:.1} m / max {:.1} m, {} heartbeat loss(es){}{}{}",
        summary.outcome,
        summary.flown_s,
        summary.mode,
        match summary.clock_rate {
            Some(r) => format!(", on the autopilot's clock at {r:.3} of the wall"),
            None => String::new(),
        },
        summary.replans.len(),
        summary.replan_failures,
        summary.upload_failures,
        summary.tracking_error_mean_m,
        summary.tracking_error_max_m,
        summary.heartbeat_losses,
        summary
            .takeover
            .as_deref()
            .map(|t| format!("; control taken over: {t}"))
            .unwrap_or_default(),
        if summary.takeover_texts.is_empty() {
            String::new()
        } else {
            format!("; the vehicle said: {:?}", summary.takeover_texts)
        },
        summary
            .vehicle_mission
            .as_deref()
            .map(|t| format!("; the vehicle holds {t}"))
            .unwrap_or_default(),
    );
    Ok(outcome_exit(summary.outcome).into())
}

/// The exit code of a run's outcome (the table in `skyrelay::ops::exit`).
pub fn outcome_exit(o: Outcome) -> Exit {
    match o {
        Outcome::HorizonEnd | Outcome::Signal => Exit::Ok,
        Outcome::HeartbeatLost => Exit::NoLink,
        Outcome::PilotTookOver => Exit::PilotTookOver,
        Outcome::Fault => Exit::Fault,
    }
}

/// The exit code of a run that ended in an error.
pub fn daemon_error_exit(e: &DaemonError) -> Exit {
    match e {
        DaemonError::Link(_) => Exit::NoLink,
        DaemonError::Plan(_) => Exit::BadInput,
        DaemonError::Mission(_)
        | DaemonError::Autopilot(_)
        | DaemonError::Limits(_)
        | DaemonError::Home(_) => Exit::Refused,
        DaemonError::Upload(_) => Exit::MissionFailed,
        DaemonError::Estimates { .. } => Exit::BadInput,
        DaemonError::Command(_) | DaemonError::Timeout { .. } => Exit::Fault,
        DaemonError::TakenOver(_) => Exit::PilotTookOver,
    }
}

fn notify_logged(r: std::io::Result<bool>) {
    if let Err(e) = r {
        tracing::warn!(error = %e, "sd_notify failed");
    }
}

/// Every `period`: `WATCHDOG=1` while the run is alive (its control loop beat within the
/// period, or it is outside the loop: see [`Pulse::alive`]), and `STATUS=` when the run's
/// state line changed. A control loop that stops beating stops the pings, so systemd's
/// WatchdogSec sees a hung flight loop, not only a hung runtime.
async fn watchdog_pings(
    n: std::sync::Arc<Notifier>,
    pulse: std::sync::Arc<Pulse>,
    period: Duration,
) {
    let period = period.max(Duration::from_millis(100));
    let mut tick = tokio::time::interval(period);
    let mut last_state = String::new();
    let mut warned = false;
    loop {
        tick.tick().await;
        if pulse.alive(period) {
            notify_logged(n.watchdog());
            warned = false;
        } else if !warned {
            tracing::error!(?period, "control loop silent: no watchdog ping");
            warned = true;
        }
        let st = pulse.state();
        if !st.is_empty() && st != last_state {
            notify_logged(n.status(&st));
            last_state = st;
        }
    }
}

/// Exit status of a second signal: the process ends at once (130 = 128 + SIGINT).
const SECOND_SIGNAL_EXIT: i32 = 130;

/// First SIGINT/SIGTERM: trigger the shutdown. Second: exit at once. The listeners are
/// installed once, before the run starts, so no signal between the two is lost.
async fn handle_signals(trigger: shutdown::ShutdownTrigger, notifier: std::sync::Arc<Notifier>) {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let (Ok(mut int), Ok(mut term)) = (
            signal(SignalKind::interrupt()),
            signal(SignalKind::terminate()),
        ) else {
            tracing::error!("cannot install the SIGINT/SIGTERM handlers");
            return;
        };
        let mut next = async || {
            tokio::select! {
                _ = int.recv() => {}
                _ = term.recv() => {}
            }
        };
        next().await;
        tracing::warn!("signal: stopping (a second signal exits at once)");
        notify_logged(notifier.stopping());
        trigger.trigger();
        next().await;
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
        notify_logged(notifier.stopping());
        trigger.trigger();
        let _ = tokio::signal::ctrl_c().await;
    }
    eprintln!("skyrelay: second signal: exiting at once");
    std::process::exit(SECOND_SIGNAL_EXIT);
}
