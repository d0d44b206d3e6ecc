//! The daemon: fly the plan, watch telemetry, re-plan on drift and on new link estimates.
//!
//! A run goes startup → takeoff → flight loop → stop, with one cancellation token
//! ([`shutdown::Shutdown`]) through every wait and every task owned by the run:
//! - `startup`: connect, discover the autopilot, telemetry rates, estimates listener, the
//!   initial plan, position and home, the initial mission upload (mission mode);
//! - `takeoff`: the per-autopilot sequences that get the vehicle to the plan's start (with
//!   `--arm`), or the wait for a pilot to hand over;
//! - `flight`: the loop that owns time: plan clock, drift, estimates, control authority,
//!   heartbeat loss;
//! - `finish`: the end of a run: drain or cut the re-plan, hold where authority allows, drain
//!   the tasks, write the flight record, the summary;
//! - `replan_task`: one owned re-plan task at a time (solve, build, upload, set current), its
//!   typed errors carrying what the vehicle now holds;
//! - `stream`: the guided-mode setpoint source (plan, switch, brake, hold);
//! - [`authority`]: who controls the vehicle (pure); `policy`: when to re-plan (pure);
//!   [`clock`]: which clock the plan is flown on (companion or autopilot);
//!   [`replan`]: the plan clock, tracking error and the re-plan Mission (pure);
//!   [`estimates`]: link estimates; [`status`]: status lines and the summary;
//!   [`wiring`]: the daemon's calls into the mission builder and the mission protocol.

pub mod authority;
pub mod clock;
pub mod error;
pub mod estimates;
mod finish;
mod flight;
mod pace;
pub(crate) mod policy;
pub mod pulse;
pub mod replan;
mod replan_task;
pub mod shutdown;
mod startup;
pub mod status;
mod stream;
mod takeoff;
pub mod wiring;

pub use error::DaemonError;
pub use flight::StatusLine;
pub use shutdown::Shutdown;

use crate::config::Mission;
use crate::mavlink::transport::LinkConfig;
use crate::trajectory::Plan;
use status::RunSummary;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

/// How the vehicle is made to follow the plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunMode {
    /// Upload a time-stamped mission and fly it in AUTO (ArduPilot) / MISSION (PX4).
    Mission,
    /// Stream SET_POSITION_TARGET_LOCAL_NED in GUIDED (ArduPilot) / OFFBOARD (PX4).
    Guided,
}

impl RunMode {
    /// The mode as the CLI spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            RunMode::Mission => "mission",
            RunMode::Guided => "guided",
        }
    }
}

/// The planner the daemon calls: the mission to solve and, for a re-plan, the plan flying now
/// with the time of the new plan's slot 0 on that plan's clock (for a warm start).
pub type Planner =
    Arc<dyn Fn(&Mission, Option<(&Plan, f64)>) -> Result<Plan, String> + Send + Sync>;

/// skyrelay's planner: `plan::make_plan` for the first plan, `plan::make_plan_warm` (warm
/// start from the plan flying now, cold fallback) for a re-plan.
pub fn default_planner() -> Planner {
    Arc::new(|m: &Mission, warm: Option<(&Plan, f64)>| {
        match warm {
            Some((prev, t_now_s)) => crate::plan::make_plan_warm(m, prev, t_now_s),
            None => crate::plan::make_plan(m),
        }
        .map_err(|e| e.to_string())
    })
}

/// What the daemon does with the vehicle's own limits (read from its parameters at start-up:
/// ArduCopter WPNAV_*, ANGLE_MAX, FENCE_*; PX4 MPC_*, GF_*; see [`crate::mission::limits`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LimitsPolicy {
    /// Refuse a plan beyond them, naming each parameter and its value (the default).
    #[default]
    Refuse,
    /// Lower V_max / A_max to them before planning (each change logged), then check as Refuse.
    Clamp,
    /// Do not read them (the dry run's checks only).
    Ignore,
}

/// Everything a run needs.
#[derive(Clone)]
pub struct RunConfig {
    pub mission: Mission,
    pub link: LinkConfig,
    pub mode: RunMode,
    /// Arm, take off and switch modes ourselves (otherwise wait for the pilot).
    pub arm: bool,
    pub estimates: Option<SocketAddr>,
    pub status_json: bool,
    /// Bound on waiting for the autopilot's first HEARTBEAT.
    pub target_timeout: Duration,
    /// Bound on waiting for the flight to start (pilot, takeoff, reaching the start point).
    pub start_timeout: Duration,
    /// The planner (default: `default_planner`).
    pub planner: Planner,
    /// Folder the flight record (`flight.json`, `flight.svg`) is written to at the end of a
    /// flight, whatever its outcome (None: no record).
    pub record_dir: Option<std::path::PathBuf>,
    /// The vehicle's own limits: refuse (default), clamp or ignore.
    pub limits: LimitsPolicy,
    /// Beaten by the control loop on every tick, with a one-line state each second (the
    /// binary's systemd watchdog reads it).
    pub pulse: std::sync::Arc<pulse::Pulse>,
    /// The clock the plan is flown on (default: the companion computer's).
    pub clock: clock::ClockSource,
}

impl std::fmt::Debug for RunConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunConfig")
            .field("mission", &self.mission.name)
            .field("url", &self.link.url)
            .field("mode", &self.mode)
            .field("arm", &self.arm)
            .finish_non_exhaustive()
    }
}

impl RunConfig {
    /// A run of `mission` over `link` in `mode`, every other setting at its default.
    pub fn new(mission: Mission, link: LinkConfig, mode: RunMode) -> Self {
        RunConfig {
            mission,
            link,
            mode,
            arm: false,
            estimates: None,
            status_json: false,
            target_timeout: Duration::from_secs(30),
            start_timeout: Duration::from_secs(300),
            planner: default_planner(),
            record_dir: None,
            limits: LimitsPolicy::Refuse,
            pulse: Default::default(),
            clock: clock::ClockSource::Companion,
        }
    }
}

/// Runs the daemon until the horizon ends, the pilot takes over, or `shutdown` triggers.
/// A shutdown during any step (connect, planning, upload, arming, flight) ends the run with
/// outcome `Signal` and a summary; errors before the flight starts are `Err`.
pub async fn run(cfg: RunConfig, mut shutdown: Shutdown) -> Result<RunSummary, DaemonError> {
    let (mode, clock) = (cfg.mode, cfg.clock);
    let Some(started) = shutdown.or_cancel(startup::start(cfg)).await else {
        tracing::info!("signal received during start-up: stopping (nothing was commanded)");
        return Ok(RunSummary::not_flown(
            status::Outcome::Signal,
            mode.as_str(),
            clock.as_str(),
        ));
    };
    let (mut f, mut rx, mut est_rx) = started?;
    if let Err(e) = f.upload_initial(&mut shutdown).await {
        f.stop().await;
        return Err(e);
    }
    if shutdown.is_triggered() {
        return Ok(f.finish(status::Outcome::Signal).await);
    }
    let outcome = match f.start_flight(&mut rx, &mut shutdown).await {
        Err(e) => {
            f.drain(&mut rx);
            f.stop().await;
            return Err(e);
        }
        Ok(Some(o)) => o,
        Ok(None) => f.fly(&mut rx, &mut est_rx, &mut shutdown).await,
    };
    Ok(f.finish(outcome).await)
}
