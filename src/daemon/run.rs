//! The run loop: connect, discover, plan, upload or stream, follow the plan's clock, re-plan.
//!
//! Tasks, joined by channels: the link's receive and HEARTBEAT tasks (transport), the
//! estimates listener (UDP JSON lines → mpsc), the setpoint stream (guided mode; reads its
//! source from a watch channel, so a plan switch happens at the next setpoint), and one
//! re-plan task at a time (solve on `spawn_blocking`, then upload and set-current; result on a
//! oneshot). The loop itself owns the state and time; it never drops the plan it flies until
//! a new one is fully on the vehicle (mission mode) or in the stream (guided mode).

use super::estimates::{self, Estimate, EstimateKind};
use super::policy::{Policy, Reasons};
use super::replan::{self, propagate, tracking_error_m, ActivePlan, ReplanStart};
use super::status::{
    ErrorStats, FlightState, LastEstimate, Outcome, ReplanRecord, RunSummary, Status,
};
use super::wiring::{self, MissionItems};
use crate::config::{Geodetic, Mission, PlanarState};
use crate::mavlink::guided::{
    self, Firmware, FlightMode, SetpointNed, SetpointSource, StreamStats,
};
use crate::mavlink::telemetry::{classify, Telemetry};
use crate::mavlink::transport::{Link, LinkConfig, LinkError, Target};
use crate::mission::geo::LocalFrame;
use crate::trajectory::Plan;
use mavlink::dialects::common::MavMessage;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::Instant;

/// How the vehicle is made to follow the plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RunMode {
    /// Upload a time-stamped mission and fly it in AUTO (ArduPilot) / MISSION (PX4).
    Mission,
    /// Stream SET_POSITION_TARGET_LOCAL_NED in GUIDED (ArduPilot) / OFFBOARD (PX4).
    Guided,
}

impl RunMode {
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
    /// The planner (default: [`default_planner`]).
    pub planner: Planner,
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
        }
    }
}

/// Why a run could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error("connect: {0}")]
    Link(#[from] LinkError),
    #[error("initial plan: {0}")]
    Plan(String),
    #[error("initial mission: {0}")]
    Mission(String),
    #[error("initial upload: {0}")]
    Upload(String),
    #[error("{0}")]
    Command(#[from] guided::CommandError),
    #[error("{step}: nothing within {timeout:?}")]
    Timeout {
        step: &'static str,
        timeout: Duration,
    },
    #[error("estimates socket {addr}: {source}")]
    Estimates {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("autopilot {0:?} is not one skyrelay flies (ArduPilot or PX4 only)")]
    Autopilot(mavlink::dialects::common::MavAutopilot),
}

/// How long without a HEARTBEAT counts as lost.
pub const HEARTBEAT_LOSS: Duration = Duration::from_secs(3);
/// Bounds of the lead a re-plan plans ahead by (its expected trigger-to-switch latency), s.
const MIN_LEAD_S: f64 = 0.3;
const MAX_LEAD_S: f64 = 8.0;
/// Control-loop tick.
const TICK: Duration = Duration::from_millis(100);
/// Telemetry rates requested with MAV_CMD_SET_MESSAGE_INTERVAL (id, Hz).
const RATES: [(u32, f32); 4] = [(33, 10.0), (32, 10.0), (42, 2.0), (0, 1.0)];

/// The vehicle's latest measured state in the plan's local frame.
#[derive(Debug, Clone, Copy)]
struct Measured {
    pos: [f64; 3],
    vel: [f64; 2],
    at: Instant,
}

/// The result of one re-plan task.
struct ReplanDone {
    reasons: Reasons,
    triggered_s: f64,
    drift_since_s: Option<f64>,
    started: Instant,
    start: ReplanStart,
    result: Result<ReplanOutcome, String>,
}

/// Whether a refinement delivering `new_bps` replaces a flying plan delivering `flying_bps`
/// over the same slots: only by more than the relative `gain` (never when either is unknown).
fn refinement_wins(new_bps: f64, flying_bps: f64, gain: f64) -> bool {
    new_bps.is_finite() && flying_bps.is_finite() && new_bps > flying_bps * (1.0 + gain)
}

/// A re-plan's new plan.
struct Planned {
    ap: ActivePlan,
    items: Option<MissionItems>,
    solve_ms: f64,
    n_items: usize,
}

/// What a re-plan task that did not fail produced.
enum ReplanOutcome {
    /// A new plan, on the vehicle (mission mode, with its items) or ready to stream.
    Planned(Box<Planned>),
    /// A refinement that did not beat the flying plan by `replan.refine_gain` over the same
    /// slots: nothing was uploaded.
    NotBetter {
        new_bps: f64,
        flying_bps: f64,
        solve_ms: f64,
    },
}

/// Everything the loop owns.
struct Flight {
    cfg: RunConfig,
    link: Link,
    target: Target,
    fw: Firmware,
    frame: LocalFrame,
    active: Arc<ActivePlan>,
    /// Guided mode: a plan waiting for its switch time.
    pending: Option<Arc<ActivePlan>>,
    items: Option<MissionItems>,
    /// The vehicle's home (relative altitudes in missions are relative to it).
    home: Option<Geodetic>,
    /// Instant of mission time 0 (None until the flight starts).
    epoch: Option<Instant>,
    stream_epoch: Instant,
    /// NED position of the vehicle's LOCAL_NED origin relative to S (guided mode).
    origin_ned: [f64; 3],
    measured: Option<Measured>,
    last_global: Option<(u32, [f64; 3])>,
    /// Last fix as geodetic with its relative altitude.
    last_fix: Option<(Geodetic, f64)>,
    current_item: Option<u16>,
    armed: bool,
    last_hb: Option<crate::mavlink::telemetry::Heartbeat>,
    state: FlightState,
    policy: Policy,
    queue_bits: Option<f64>,
    last_estimate: Option<(Estimate, Instant)>,
    errors: ErrorStats,
    records: Vec<ReplanRecord>,
    replan_failures: u32,
    upload_failures: u32,
    hb_losses: u32,
    estimates_received: u32,
    estimates_rejected: u32,
    /// Expected trigger-to-switch latency, s (the lead a re-plan plans ahead by).
    lead_s: f64,
    /// The lead of a refinement (a cold multi-start solve, like the first plan's).
    cold_lead_s: f64,
    /// Refinements that found nothing better than the flying plan.
    refines_rejected: u32,
    stream: Option<watch::Sender<SetpointSource>>,
    stream_stats: Arc<StreamStats>,
    holding: bool,
    /// Mission time at which the loop ended.
    flown_s: f64,
}

/// Runs the daemon until the horizon ends or `shutdown` resolves.
pub async fn run(
    cfg: RunConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<RunSummary, DaemonError> {
    tokio::pin!(shutdown);
    let mut state = FlightState::Connecting;
    tracing::info!(url = %cfg.link.url, mode = cfg.mode.as_str(), arm = cfg.arm, "connecting");
    let link = Link::connect(cfg.link.clone()).await?;
    let target = link.wait_for_target(cfg.target_timeout).await?;
    let fw = Firmware::from_autopilot(target.autopilot)
        .ok_or(DaemonError::Autopilot(target.autopilot))?;
    tracing::info!(system = target.system, component = target.component, firmware = ?fw, "autopilot found");
    let want = match cfg.mission.mission.autopilot {
        crate::config::Autopilot::Ardupilot => Firmware::ArduCopter,
        crate::config::Autopilot::Px4 => Firmware::Px4,
    };
    if want != fw {
        tracing::warn!(mission_file = ?want, heartbeat = ?fw, "mission.autopilot overridden by the vehicle's HEARTBEAT");
    }
    let mut rx = link.subscribe();

    for (id, hz) in RATES {
        let r = link
            .command_long(
                guided::message_interval_params(id, hz).0,
                guided::message_interval_params(id, hz).1,
                guided::COMMAND_TIMEOUT,
                1,
            )
            .await;
        match r {
            Ok(mavlink::dialects::common::MavResult::MAV_RESULT_ACCEPTED) => {}
            other => {
                tracing::warn!(message_id = id, result = ?other, "message rate request not accepted; using the vehicle's own rate")
            }
        }
    }

    // Estimates listener.
    let (est_tx, mut est_rx) = mpsc::channel::<Estimate>(64);
    if let Some(addr) = cfg.estimates {
        let sock = tokio::net::UdpSocket::bind(addr)
            .await
            .map_err(|source| DaemonError::Estimates { addr, source })?;
        tracing::info!(%addr, "listening for JSON-line estimates");
        tokio::spawn(estimates::udp_listener(
            sock,
            cfg.mission.buffer.size_bits,
            est_tx.clone(),
        ));
    }
    drop(est_tx);

    // Initial plan.
    state = log_state(state, FlightState::Preparing);
    let m = cfg.mission.clone();
    let t = std::time::Instant::now();
    let planner = cfg.planner.clone();
    let plan = tokio::task::spawn_blocking(move || planner(&m, None))
        .await
        .map_err(|e| DaemonError::Plan(e.to_string()))?
        .map_err(DaemonError::Plan)?;
    let initial_solve_s = t.elapsed().as_secs_f64();
    tracing::info!(
        solve_ms = initial_solve_s * 1e3,
        avg_throughput_bps = plan.summary.avg_throughput_bps,
        slots = plan.slots.len(),
        "initial plan"
    );
    let frame = LocalFrame::from_mission(&cfg.mission);
    let policy = Policy::new(
        cfg.mission.replan.clone(),
        cfg.mission.fso.visibility_km,
        cfg.mission.rf.reference_snr_db,
    );
    let mut f = Flight {
        link: link.clone(),
        target,
        fw,
        frame,
        active: Arc::new(ActivePlan::new(plan, 0.0, 0)),
        pending: None,
        items: None,
        home: None,
        epoch: None,
        stream_epoch: Instant::now(),
        origin_ned: [0.0; 3],
        measured: None,
        last_global: None,
        last_fix: None,
        current_item: None,
        armed: false,
        last_hb: None,
        state,
        policy,
        queue_bits: None,
        last_estimate: None,
        errors: ErrorStats::default(),
        records: vec![],
        replan_failures: 0,
        upload_failures: 0,
        hb_losses: 0,
        estimates_received: 0,
        estimates_rejected: 0,
        // First guess of a re-plan's latency: the initial solve (a re-plan solves a shorter
        // horizon) plus room for the upload; then learnt from each re-plan.
        lead_s: (1.5 * initial_solve_s + 0.3).clamp(MIN_LEAD_S, MAX_LEAD_S),
        cold_lead_s: (1.5 * initial_solve_s + 0.3).clamp(MIN_LEAD_S, MAX_LEAD_S),
        refines_rejected: 0,
        stream: None,
        stream_stats: Arc::new(StreamStats::default()),
        holding: false,
        flown_s: 0.0,
        cfg,
    };

    // A position fix (and, in guided mode, the LOCAL_NED origin), and home.
    f.wait_for_position(&mut rx).await?;
    f.acquire_home(&mut rx).await;
    f.plan_from_home().await?;

    // Mission mode: upload the whole mission first.
    if f.cfg.mode == RunMode::Mission {
        let items = wiring::build_items(
            &f.active,
            &f.cfg.mission,
            f.fw,
            f.home
                .ok_or(DaemonError::Mission("no home position".into()))?,
            f.cfg.mission.mission.takeoff,
            0.0,
        )
        .map_err(DaemonError::Mission)?;
        let up = wiring::upload(&f.link, &items, true)
            .await
            .map_err(DaemonError::Upload)?;
        tracing::info!(
            items = up.items,
            seconds = up.seconds,
            verified = up.verified,
            "mission uploaded"
        );
        f.items = Some(items);
    }

    let started = f.start_flight(&mut rx, &mut shutdown).await;
    let outcome = match started {
        Err(e) => {
            f.stop_stream_with_hold(false).await;
            return Err(e);
        }
        Ok(Some(o)) => o,
        Ok(None) => f.fly(&mut rx, &mut est_rx, &mut shutdown).await,
    };
    if f.cfg.mode == RunMode::Guided {
        f.stop_stream_with_hold(outcome == Outcome::HorizonEnd)
            .await;
    }
    f.state = log_state(
        f.state,
        if outcome == Outcome::HorizonEnd {
            FlightState::Finished
        } else {
            FlightState::Stopped
        },
    );
    Ok(f.summary(outcome))
}

fn log_state(from: FlightState, to: FlightState) -> FlightState {
    if from != to {
        tracing::info!(from = ?from, to = ?to, "state change");
    }
    to
}

impl Flight {
    fn tau(&self) -> Option<f64> {
        self.epoch.map(|e| e.elapsed().as_secs_f64())
    }

    fn set_state(&mut self, s: FlightState) {
        self.state = log_state(self.state, s);
    }

    /// Applies one telemetry event to the state; returns an estimate if it was one.
    fn on_message(&mut self, m: &(mavlink::MavHeader, MavMessage)) {
        let Some(ev) = classify(&m.0, &m.1, self.target.system, self.target.component) else {
            return;
        };
        match ev {
            Telemetry::Heartbeat(hb) => {
                if self.armed != hb.armed {
                    tracing::info!(armed = hb.armed, "vehicle arming state");
                }
                self.armed = hb.armed;
                self.last_hb = Some(hb);
            }
            Telemetry::Global(g) => {
                let p = self.frame.geodetic_to_local(&Geodetic {
                    lat_deg: g.lat_deg,
                    lon_deg: g.lon_deg,
                    alt_m: g.alt_msl_m,
                });
                let v = self.frame.ne_to_xy(g.vel_ned_mps[0], g.vel_ned_mps[1]);
                if p.iter().chain(&v).all(|x| x.is_finite()) {
                    self.measured = Some(Measured {
                        pos: p,
                        vel: v,
                        at: Instant::now(),
                    });
                    self.last_global = Some((g.time_boot_ms, p));
                    self.last_fix = Some((
                        Geodetic {
                            lat_deg: g.lat_deg,
                            lon_deg: g.lon_deg,
                            alt_m: g.alt_msl_m,
                        },
                        g.rel_alt_m,
                    ));
                }
            }
            Telemetry::Local(_) => {}
            Telemetry::MissionCurrent { seq, .. } => {
                if self.current_item != Some(seq) {
                    tracing::debug!(seq, "mission current");
                }
                self.current_item = Some(seq);
            }
            Telemetry::NamedValue {
                component,
                name,
                value,
            } => match estimates::from_named_value(
                &name,
                value,
                self.target.system,
                component,
                self.cfg.mission.buffer.size_bits,
            ) {
                Ok(Some(e)) => self.on_estimate(e),
                Ok(None) => {}
                Err(e) => {
                    self.estimates_rejected += 1;
                    tracing::warn!(error = %e, component, "NAMED_VALUE_FLOAT estimate rejected");
                }
            },
            Telemetry::StatusText { severity, text } => {
                tracing::info!(severity, text = %text, "vehicle STATUSTEXT");
            }
            _ => {}
        }
    }

    fn on_estimate(&mut self, e: Estimate) {
        self.estimates_received += 1;
        tracing::debug!(name = e.kind.wire_name(), value = e.value, source = ?e.source, "estimate");
        match e.kind {
            EstimateKind::FsoVisibilityKm => self.policy.on_visibility(e.value),
            EstimateKind::RfSnrDb => self.policy.on_snr(e.value),
            EstimateKind::BufferBits => self.queue_bits = Some(e.value),
        }
        self.last_estimate = Some((e, Instant::now()));
    }

    async fn recv(
        rx: &mut tokio::sync::broadcast::Receiver<crate::mavlink::transport::Received>,
    ) -> Option<crate::mavlink::transport::Received> {
        loop {
            match rx.recv().await {
                Ok(m) => return Some(m),
                Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(skipped = n, "telemetry lagged");
                }
                Err(tokio::sync::broadcast::error::RecvError::Closed) => return None,
            }
        }
    }

    async fn wait_for_position(
        &mut self,
        rx: &mut tokio::sync::broadcast::Receiver<crate::mavlink::transport::Received>,
    ) -> Result<(), DaemonError> {
        let timeout = Duration::from_secs(15);
        let deadline = Instant::now() + timeout;
        let guided = self.cfg.mode == RunMode::Guided;
        let mut offsets: Vec<[f64; 3]> = vec![];
        loop {
            let m = tokio::time::timeout_at(deadline, Self::recv(rx))
                .await
                .map_err(|_| DaemonError::Timeout {
                    step: if guided {
                        "GLOBAL_POSITION_INT and LOCAL_POSITION_NED"
                    } else {
                        "GLOBAL_POSITION_INT"
                    },
                    timeout,
                })?
                .ok_or(DaemonError::Link(LinkError::Closed("link dropped".into())))?;
            self.on_message(&m);
            if let (MavMessage::LOCAL_POSITION_NED(l), Some((tg, p))) = (&m.1, self.last_global) {
                if l.time_boot_ms.abs_diff(tg) <= 150 {
                    let ned_s = self.frame.local_to_ned(p);
                    offsets.push([
                        ned_s[0] - l.x as f64,
                        ned_s[1] - l.y as f64,
                        ned_s[2] - l.z as f64,
                    ]);
                }
            }
            let have_pos = self.measured.is_some();
            if have_pos && (!guided || offsets.len() >= 3) {
                if guided {
                    let n = offsets.len() as f64;
                    self.origin_ned =
                        [0, 1, 2].map(|i| offsets.iter().map(|o| o[i]).sum::<f64>() / n);
                    tracing::info!(origin_ned_m = ?self.origin_ned, "vehicle LOCAL_NED origin relative to S");
                }
                return Ok(());
            }
        }
    }

    /// Home from HOME_POSITION (requested with MAV_CMD_REQUEST_MESSAGE); else the first fix
    /// with its relative altitude taken off (the vehicle is assumed to sit at home).
    async fn acquire_home(
        &mut self,
        rx: &mut tokio::sync::broadcast::Receiver<crate::mavlink::transport::Received>,
    ) {
        let req = self
            .link
            .command_long(
                mavlink::dialects::common::MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                guided::COMMAND_TIMEOUT,
                1,
            )
            .await;
        let deadline = Instant::now() + Duration::from_secs(3);
        if matches!(
            req,
            Ok(mavlink::dialects::common::MavResult::MAV_RESULT_ACCEPTED)
        ) {
            while let Ok(Some(m)) = tokio::time::timeout_at(deadline, Self::recv(rx)).await {
                self.on_message(&m);
                if let MavMessage::HOME_POSITION(h) = &m.1 {
                    let g = Geodetic {
                        lat_deg: h.latitude as f64 * 1e-7,
                        lon_deg: h.longitude as f64 * 1e-7,
                        alt_m: h.altitude as f64 * 1e-3,
                    };
                    if g.lat_deg.abs() <= 90.0
                        && g.lon_deg.abs() <= 180.0
                        && (h.latitude, h.longitude) != (0, 0)
                    {
                        tracing::info!(
                            lat = g.lat_deg,
                            lon = g.lon_deg,
                            alt_m = g.alt_m,
                            "home from HOME_POSITION"
                        );
                        self.home = Some(g);
                        return;
                    }
                }
            }
        }
        if let Some((g, rel)) = self.last_fix {
            let h = Geodetic {
                alt_m: g.alt_m - rel,
                ..g
            };
            tracing::warn!(
                lat = h.lat_deg,
                lon = h.lon_deg,
                alt_m = h.alt_m,
                "no HOME_POSITION: home taken from the current fix"
            );
            self.home = Some(h);
        }
    }

    /// The commanded setpoint at mission time `tau` for a plan (NED relative to the vehicle's
    /// LOCAL_NED origin). After the plan's end: hold its last position.
    fn plan_setpoint(
        plan: &ActivePlan,
        frame: &LocalFrame,
        origin: [f64; 3],
        a_max: f64,
        tau: f64,
    ) -> SetpointNed {
        // S in the vehicle's LOCAL_NED frame is minus the origin's position relative to S.
        let offset = [-origin[0], -origin[1], -origin[2]];
        let end = plan.end_s();
        if tau <= end {
            let sp =
                crate::mission::setpoints::setpoint_at(&plan.plan, frame, tau - plan.t0_s, offset);
            return SetpointNed {
                pos: sp.pos_ned,
                vel: sp.vel_ned,
                acc: sp.acc_ned,
            };
        }
        // After the plan's end: brake at A_max along the final velocity, then hold (no jump
        // in commanded position or velocity, acceleration within A_max).
        let sp = crate::mission::setpoints::setpoint_at(&plan.plan, frame, end - plan.t0_s, offset);
        let v = sp.vel_ned;
        let speed = v[0].hypot(v[1]);
        let t_stop = if a_max > 0.0 { speed / a_max } else { 0.0 };
        let tb = (tau - end).min(t_stop);
        if speed <= 1e-9 {
            return SetpointNed::hold(sp.pos_ned);
        }
        let u = [v[0] / speed, v[1] / speed];
        let s = speed * tb - 0.5 * a_max * tb * tb;
        let vs = speed - a_max * tb;
        let pos = [
            sp.pos_ned[0] + u[0] * s,
            sp.pos_ned[1] + u[1] * s,
            sp.pos_ned[2],
        ];
        if tau - end >= t_stop {
            return SetpointNed::hold(pos);
        }
        SetpointNed {
            pos,
            vel: [u[0] * vs, u[1] * vs, 0.0],
            acc: [-u[0] * a_max, -u[1] * a_max, 0.0],
        }
    }

    /// Seconds the braking after the active plan's end takes.
    fn brake_time_s(&self) -> f64 {
        let k = self.active.sample(self.active.end_s());
        let a = self.cfg.mission.vehicle.a_max_mps2;
        k.vel[0].hypot(k.vel[1]) / a
    }

    /// A stream source following `old` until `new.t0`, then `new`.
    fn follow_source(&self, old: Arc<ActivePlan>, new: Option<Arc<ActivePlan>>) -> SetpointSource {
        let frame = self.frame;
        let origin = self.origin_ned;
        let h = self.cfg.mission.vehicle.a_max_mps2;
        let shift = self
            .epoch
            .map_or(0.0, |e| (e - self.stream_epoch).as_secs_f64());
        Arc::new(move |t: f64| {
            let tau = t - shift;
            let p = match &new {
                Some(n) if tau >= n.t0_s => n,
                _ => &old,
            };
            Self::plan_setpoint(p, &frame, origin, h, tau)
        })
    }

    /// The active plan's setpoint at its start (mission time 0), in the vehicle's LOCAL_NED frame.
    fn plan_start_setpoint(&self) -> SetpointNed {
        Self::plan_setpoint(
            &self.active,
            &self.frame,
            self.origin_ned,
            self.cfg.mission.vehicle.a_max_mps2,
            0.0,
        )
    }

    fn hold_source(pos: [f64; 3]) -> SetpointSource {
        Arc::new(move |_t: f64| SetpointNed::hold(pos))
    }

    /// The measured position in the vehicle's LOCAL_NED frame.
    fn measured_ned(&self) -> Option<[f64; 3]> {
        self.measured.map(|m| {
            let p = self.frame.local_to_ned(m.pos);
            [
                p[0] - self.origin_ned[0],
                p[1] - self.origin_ned[1],
                p[2] - self.origin_ned[2],
            ]
        })
    }

    fn start_stream(&mut self, source: SetpointSource) {
        let (tx, rx) = watch::channel(source);
        self.stream_epoch = Instant::now();
        tokio::spawn(guided::stream_setpoints(
            self.link.clone(),
            self.cfg.mission.mission.setpoint_hz,
            self.stream_epoch,
            rx,
            self.stream_stats.clone(),
        ));
        self.stream = Some(tx);
        tracing::info!(
            hz = self.cfg.mission.mission.setpoint_hz,
            "setpoint stream started"
        );
    }

    fn set_source(&self, s: SetpointSource) {
        if let Some(tx) = &self.stream {
            let _ = tx.send(s);
        }
    }

    /// Guided mode at the end: at the horizon's end the stream brakes along the plan's final
    /// velocity (no jump); on a signal or an error it holds where the vehicle is; then a hold
    /// mode.
    async fn stop_stream_with_hold(&mut self, brake: bool) {
        if self.stream.is_none() {
            return;
        }
        if brake && !self.holding {
            let t = self.brake_time_s().min(30.0);
            tokio::time::sleep(Duration::from_secs_f64(t + 0.5)).await;
        } else if !self.holding {
            if let Some(p) = self.measured_ned() {
                self.set_source(Self::hold_source(p));
            }
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        if self.armed {
            match guided::hold(&self.link, self.fw).await {
                Ok(m) => tracing::info!(mode = ?m, "hold commanded"),
                Err(e) => {
                    tracing::error!(error = %e, "hold mode refused; streaming a zero-velocity hold for 3 s more");
                    tokio::time::sleep(Duration::from_secs(3)).await;
                }
            }
        }
        self.stream = None; // ends the stream task
    }

    /// Arms / takes off / switches mode (with --arm) or waits for the pilot, then starts the
    /// plan's clock. Returns `Some(outcome)` if the run ended before the flight started.
    async fn start_flight(
        &mut self,
        rx: &mut tokio::sync::broadcast::Receiver<crate::mavlink::transport::Received>,
        shutdown: &mut std::pin::Pin<&mut impl Future<Output = ()>>,
    ) -> Result<Option<Outcome>, DaemonError> {
        let guided = self.cfg.mode == RunMode::Guided;
        let h = self.cfg.mission.site.altitude_m;
        let mut start_hold_set = false;
        if guided {
            // The stream starts before the mode switch. PX4: hold at the plan's start point
            // (OFFBOARD takes off toward it). ArduCopter: hold where the vehicle is until it
            // is airborne (its takeoff is a command; a landed Copter ignores guided targets),
            // then the start point.
            let sp = self.plan_start_setpoint();
            let here = self.measured_ned().unwrap_or(sp.pos);
            let airborne = self.measured.is_some_and(|m| m.pos[2] > 0.5 * h);
            if self.fw == Firmware::ArduCopter && !airborne {
                self.start_stream(Self::hold_source(here));
            } else {
                self.start_stream(Self::hold_source(sp.pos));
                start_hold_set = true;
            }
            tokio::time::sleep(Duration::from_millis(1200)).await; // PX4 wants ~1 s of stream
        }
        if self.cfg.arm {
            let mode = if guided {
                FlightMode::Guided
            } else {
                FlightMode::Mission
            };
            match (self.fw, guided) {
                (Firmware::ArduCopter, _) => {
                    guided::set_mode(&self.link, self.fw, FlightMode::Guided).await?;
                    tracing::info!("mode GUIDED");
                    guided::arm(&self.link).await?;
                    tracing::info!("armed");
                    if guided {
                        let (home_rel_alt, _) = self.home_relative_alt(h);
                        guided::command_accepted(
                            &self.link,
                            "takeoff",
                            guided::takeoff_params(home_rel_alt as f32),
                        )
                        .await?;
                        tracing::info!(alt_m = home_rel_alt, "takeoff commanded");
                        // Taking off: the stream's target is now the plan's start point.
                        let sp = self.plan_start_setpoint();
                        self.set_source(Self::hold_source(sp.pos));
                        start_hold_set = true;
                    } else {
                        guided::set_mode(&self.link, self.fw, mode).await?;
                        tracing::info!("mode AUTO");
                    }
                }
                (Firmware::Px4, true) => {
                    guided::set_mode(&self.link, self.fw, FlightMode::Guided).await?;
                    guided::arm(&self.link).await?;
                    tracing::info!("OFFBOARD, armed");
                }
                (Firmware::Px4, false) => {
                    guided::arm(&self.link).await?;
                    guided::set_mode(&self.link, self.fw, mode).await?;
                    tracing::info!("armed, AUTO.MISSION");
                }
            }
        }
        self.set_state(FlightState::WaitingForStart);
        // Wait for the start condition.
        let timeout = self.cfg.start_timeout;
        let deadline = Instant::now() + timeout;
        let tol = self.cfg.mission.mission.tolerance_m.max(2.0);
        let start_xy = {
            let k = self.active.sample(0.0);
            k.pos
        };
        let mut last_log = Instant::now();
        loop {
            let m = tokio::select! {
                _ = shutdown.as_mut() => return Ok(Some(Outcome::Signal)),
                r = tokio::time::timeout_at(deadline, Self::recv(rx)) => r,
            };
            let m = m
                .map_err(|_| DaemonError::Timeout {
                    step: "flight start (pilot arming / takeoff / reaching the start point)",
                    timeout,
                })?
                .ok_or(DaemonError::Link(LinkError::Closed("link dropped".into())))?;
            self.on_message(&m);
            let Some(hb) = self.last_hb else { continue };
            let Some(meas) = self.measured else { continue };
            if guided && !start_hold_set && meas.pos[2] > 0.9 * h {
                let sp = self.plan_start_setpoint();
                self.set_source(Self::hold_source(sp.pos));
                start_hold_set = true;
                tracing::info!("airborne: holding at the plan's start point");
            }
            let ready = if guided {
                // In GUIDED/OFFBOARD, armed, at altitude and near the start point.
                hb.armed
                    && guided::in_mode(self.fw, &hb, FlightMode::Guided)
                    && (meas.pos[2] - h).abs() < 0.1 * h + 1.0
                    && (meas.pos[0] - start_xy[0]).hypot(meas.pos[1] - start_xy[1]) < tol
            } else {
                // In AUTO, armed, past the takeoff item, and at the plan's start point (the
                // first waypoint after the takeoff: the vehicle flies there from home at the
                // autopilot's own speed, and the plan's t = 0 is its arrival), or already past
                // that waypoint by the autopilot's own acceptance.
                let near = (meas.pos[0] - start_xy[0]).hypot(meas.pos[1] - start_xy[1]) < tol;
                let past = match (
                    self.items.as_ref().and_then(|i| i.takeoff_seq),
                    self.current_item,
                ) {
                    (Some(tk), Some(c)) => c > tk && (near || c > tk + 1),
                    (None, Some(_)) => near,
                    _ => false,
                };
                hb.armed && guided::in_mode(self.fw, &hb, FlightMode::Mission) && past
            };
            if ready {
                break;
            }
            if last_log.elapsed() > Duration::from_secs(10) {
                last_log = Instant::now();
                tracing::info!(
                    armed = hb.armed,
                    custom_mode = hb.custom_mode,
                    alt_m = meas.pos[2],
                    "waiting for the flight to start"
                );
            }
        }
        self.epoch = Some(Instant::now());
        if guided {
            let src = self.follow_source(self.active.clone(), None);
            self.set_source(src);
        }
        self.set_state(FlightState::Flying);
        Ok(None)
    }

    /// The takeoff altitude relative to home for the plan's height above S.
    /// A mission file without `vehicle.start` leaves the start to the planner (the paper's
    /// free initial state), but a vehicle takes off from its home: plan again from home at
    /// rest, so the plan covers the transit and its clock starts where the vehicle is.
    async fn plan_from_home(&mut self) -> Result<(), DaemonError> {
        if self.cfg.mission.vehicle.start.is_some() {
            return Ok(());
        }
        let Some(home) = self.home else {
            return Ok(());
        };
        let p = self.frame.geodetic_to_local(&home);
        let mut m = self.cfg.mission.clone();
        m.vehicle.start = Some(PlanarState {
            x_m: p[0],
            y_m: p[1],
            vx_mps: 0.0,
            vy_mps: 0.0,
        });
        let planner = self.cfg.planner.clone();
        let m2 = m.clone();
        let plan = tokio::task::spawn_blocking(move || planner(&m2, None))
            .await
            .map_err(|e| DaemonError::Plan(e.to_string()))?;
        match plan {
            Ok(plan) => {
                tracing::info!(
                    x_m = p[0],
                    y_m = p[1],
                    avg_throughput_bps = plan.summary.avg_throughput_bps,
                    "no vehicle.start in the mission file: planned again from the vehicle's \
                     home at rest"
                );
                self.cfg.mission = m;
                self.active = Arc::new(ActivePlan::new(plan, 0.0, 0));
            }
            Err(e) => tracing::warn!(
                x_m = p[0],
                y_m = p[1],
                error = %e,
                "no plan from the vehicle's home; flying the plan from the planner's own start \
                 (the vehicle first flies there at the autopilot's speed)"
            ),
        }
        Ok(())
    }

    fn home_relative_alt(&self, h: f64) -> (f64, f64) {
        // origin_ned[2] is the down-offset of the LOCAL_NED origin (home) from S.
        let rel = h + self.origin_ned[2];
        (rel.max(1.0), self.origin_ned[2])
    }

    fn hb_age(&self) -> Option<Duration> {
        self.link.last_target_heartbeat().map(|t| t.elapsed())
    }

    /// The main loop, from the start of the plan's clock to the horizon's end.
    async fn fly(
        &mut self,
        rx: &mut tokio::sync::broadcast::Receiver<crate::mavlink::transport::Received>,
        est_rx: &mut mpsc::Receiver<Estimate>,
        shutdown: &mut std::pin::Pin<&mut impl Future<Output = ()>>,
    ) -> Outcome {
        let mut tick = tokio::time::interval(TICK);
        let mut status_tick = tokio::time::interval(Duration::from_secs(1));
        let mut replan_rx: Option<oneshot::Receiver<ReplanDone>> = None;
        let horizon = self.cfg.mission.horizon.duration_s;
        let mut est_open = true;
        loop {
            tokio::select! {
                _ = shutdown.as_mut() => {
                    self.flown_s = self.tau().unwrap_or(0.0);
                    tracing::info!("signal received: stopping");
                    return Outcome::Signal;
                }
                m = Self::recv(rx) => match m {
                    Some(m) => self.on_message(&m),
                    None => {
                        tracing::error!("link closed");
                        self.flown_s = self.tau().unwrap_or(0.0);
                        return Outcome::HeartbeatLost;
                    }
                },
                e = est_rx.recv(), if est_open => match e {
                    Some(e) => self.on_estimate(e),
                    None => est_open = false,
                },
                done = async { replan_rx.as_mut().unwrap().await }, if replan_rx.is_some() => {
                    replan_rx = None;
                    match done {
                        Ok(d) => self.finish_replan(d),
                        Err(_) => tracing::error!("re-plan task vanished"),
                    }
                }
                _ = status_tick.tick() => self.print_status(),
                _ = tick.tick() => {
                    let Some(tau) = self.tau() else { continue };
                    if tau >= horizon {
                        self.flown_s = tau;
                        if self.holding {
                            tracing::error!(tau, "horizon end with the HEARTBEAT still lost");
                            return Outcome::HeartbeatLost;
                        }
                        tracing::info!(tau, "horizon end");
                        return Outcome::HorizonEnd;
                    }
                    if let Some(p) = self.pending.clone() {
                        if tau >= p.t0_s {
                            self.active = p;
                            self.pending = None;
                        }
                    }
                    // Heartbeat watch.
                    let lost = self.hb_age().is_none_or(|a| a > HEARTBEAT_LOSS);
                    if lost && !self.holding {
                        self.holding = true;
                        self.hb_losses += 1;
                        self.set_state(FlightState::Holding);
                        if self.cfg.mode == RunMode::Guided {
                            if let Some(p) = self.measured_ned() {
                                self.set_source(Self::hold_source(p));
                            }
                            tracing::error!("HEARTBEAT lost for more than 3 s: setpoint stream holds position at zero velocity");
                        } else {
                            tracing::error!("HEARTBEAT lost for more than 3 s: re-plans suspended (the autopilot keeps flying its mission)");
                        }
                    } else if !lost && self.holding {
                        self.holding = false;
                        self.set_state(FlightState::Flying);
                        tracing::warn!("HEARTBEAT back");
                        if self.cfg.mode == RunMode::Guided {
                            self.policy.request_resume();
                        }
                    }
                    if self.holding {
                        continue;
                    }
                    if let Some(m) = self.measured {
                        let e = tracking_error_m(&self.active, tau, [m.pos[0], m.pos[1]]);
                        self.errors.add(e);
                        self.policy.on_tracking_error(tau, e);
                    }
                    if replan_rx.is_none() {
                        if let Some(reasons) = self.policy.poll(tau) {
                            replan_rx = self.start_replan(tau, reasons);
                        }
                    }
                }
            }
        }
    }

    fn print_status(&self) {
        if !self.cfg.status_json {
            return;
        }
        let tau = self.tau();
        let err = match (tau, self.measured) {
            (Some(t), Some(m)) => Some(tracking_error_m(&self.active, t, [m.pos[0], m.pos[1]])),
            _ => None,
        };
        let st = Status {
            plan_time_s: tau,
            state: self.state,
            tracking_error_m: err,
            current_item: self.current_item,
            replans: self.records.len() as u32,
            plan_generation: self.active.generation,
            last_estimate: self
                .last_estimate
                .map(|(e, at)| LastEstimate::new(&e, at.elapsed().as_secs_f64())),
            heartbeat_age_s: self.hb_age().map(|d| d.as_secs_f64()),
        };
        if let Ok(line) = serde_json::to_string(&StatusLine::Status(&st)) {
            println!("{line}");
        }
    }

    /// Starts a re-plan task at mission time `tau`.
    fn start_replan(
        &mut self,
        tau: f64,
        reasons: Reasons,
    ) -> Option<oneshot::Receiver<ReplanDone>> {
        let guided = self.cfg.mode == RunMode::Guided;
        let lead = if reasons.refine_only() {
            self.lead_s.max(self.cold_lead_s)
        } else {
            self.lead_s
        };
        let tau_s = tau + lead;
        let v_max = self.cfg.mission.vehicle.v_max_mps;
        let state = if guided {
            // Guided: start from the commanded state at the switch time (no jump).
            let base = self.pending.clone().unwrap_or_else(|| self.active.clone());
            let k = if self.holding || reasons.resume {
                let m = self.measured?;
                return self.spawn_replan(
                    tau,
                    reasons,
                    ReplanStart {
                        tau_s,
                        state: PlanarState {
                            x_m: m.pos[0],
                            y_m: m.pos[1],
                            vx_mps: 0.0,
                            vy_mps: 0.0,
                        },
                        queue_bits: self.queue_bits.unwrap_or_else(|| base.queue_bits_at(tau_s)),
                        visibility_km: self.policy.latest().0,
                        reference_snr_db: self.policy.latest().1,
                    },
                    true,
                );
            } else {
                base.sample(tau_s)
            };
            PlanarState {
                x_m: k.pos[0],
                y_m: k.pos[1],
                vx_mps: k.vel[0],
                vy_mps: k.vel[1],
            }
        } else {
            let m = self.measured?;
            let age = m.at.elapsed().as_secs_f64();
            propagate(
                PlanarState {
                    x_m: m.pos[0],
                    y_m: m.pos[1],
                    vx_mps: m.vel[0],
                    vy_mps: m.vel[1],
                },
                lead + age,
                v_max,
            )
        };
        let (vis, snr) = self.policy.latest();
        let start = ReplanStart {
            tau_s,
            state,
            queue_bits: self
                .queue_bits
                .unwrap_or_else(|| self.active.queue_bits_at(tau_s)),
            visibility_km: vis,
            reference_snr_db: snr,
        };
        self.spawn_replan(tau, reasons, start, false)
    }

    fn spawn_replan(
        &mut self,
        tau: f64,
        reasons: Reasons,
        start: ReplanStart,
        _resume: bool,
    ) -> Option<oneshot::Receiver<ReplanDone>> {
        let mission = match replan::replan_mission(&self.cfg.mission, &start) {
            Ok(m) => m,
            Err(e) if reasons.refine_only() => {
                // Too late to refine (or nothing to refine): the flying plan is valid.
                tracing::info!(error = %e, "refinement skipped");
                self.policy.refine_rejected();
                return None;
            }
            Err(e) => {
                tracing::warn!(reason = %reasons, error = %e, "no re-plan");
                self.replan_failures += 1;
                let _ = self.policy.failed(tau, reasons);
                return None;
            }
        };
        tracing::info!(reason = %reasons, tau, start_s = start.tau_s, x_m = start.state.x_m, y_m = start.state.y_m,
            queue_bits = start.queue_bits, visibility_km = start.visibility_km, snr_db = start.reference_snr_db, "re-plan started");
        let (tx, rx) = oneshot::channel();
        let drift_since_s = if reasons.drift {
            self.policy.drift_since()
        } else {
            None
        };
        let link = self.link.clone();
        let fw = self.fw;
        let home = self.home.unwrap_or(self.cfg.mission.site.source);
        let original = self.cfg.mission.clone();
        let mission_mode = self.cfg.mode == RunMode::Mission;
        let generation = self.active.generation + 1;
        let epoch = self.epoch;
        let started = Instant::now();
        let prev = self.active.plan.clone();
        // The new plan's slot 0 on the flying plan's clock.
        let t_prev_s = start.tau_s - self.active.t0_s;
        let planner = self.cfg.planner.clone();
        // A refinement solves cold (the multi-start set) and must beat what the flying plan
        // delivers over the same slots.
        let refine = reasons.refine_only();
        let flying_bps = self.active.planned_throughput_after(start.tau_s);
        let gain = self.cfg.mission.replan.refine_gain;
        tokio::spawn(async move {
            let result = async {
                let t = std::time::Instant::now();
                let plan: Plan = tokio::task::spawn_blocking(move || {
                    planner(&mission, (!refine).then_some((&prev, t_prev_s)))
                })
                .await
                .map_err(|e| format!("planner task: {e}"))?
                .map_err(|e| format!("solve: {e}"))?;
                let solve_ms = t.elapsed().as_secs_f64() * 1e3;
                let new_bps = plan.summary.avg_throughput_bps;
                if refine && !refinement_wins(new_bps, flying_bps, gain) {
                    return Ok(ReplanOutcome::NotBetter {
                        new_bps,
                        flying_bps,
                        solve_ms,
                    });
                }
                let ap = ActivePlan::new(plan, start.tau_s, generation);
                if !mission_mode {
                    return Ok(ReplanOutcome::Planned(Box::new(Planned {
                        ap,
                        items: None,
                        solve_ms,
                        n_items: 0,
                    })));
                }
                let items = wiring::build_items(&ap, &original, fw, home, false, start.tau_s)
                    .map_err(|e| format!("mission: {e}"))?;
                let up = wiring::upload(&link, &items, false)
                    .await
                    .map_err(|e| format!("upload: {e}"))?;
                let now = epoch.map_or(start.tau_s, |e| e.elapsed().as_secs_f64());
                let seq = items.item_to_fly_next(now);
                wiring::set_current(&link, seq)
                    .await
                    .map_err(|e| format!("set current {seq}: {e}"))?;
                Ok(ReplanOutcome::Planned(Box::new(Planned {
                    ap,
                    items: Some(items),
                    solve_ms,
                    n_items: up.items,
                })))
            }
            .await;
            let _ = tx.send(ReplanDone {
                reasons,
                triggered_s: tau,
                drift_since_s,
                started,
                start,
                result,
            });
        });
        Some(rx)
    }

    fn finish_replan(&mut self, d: ReplanDone) {
        let tau = self.tau().unwrap_or(0.0);
        let latency = d.started.elapsed().as_secs_f64();
        match d.result {
            Ok(ReplanOutcome::NotBetter {
                new_bps,
                flying_bps,
                solve_ms,
            }) => {
                self.refines_rejected += 1;
                self.policy.refine_rejected();
                tracing::info!(
                    solve_ms,
                    refined_bps = new_bps,
                    flying_bps,
                    gain = self.cfg.mission.replan.refine_gain,
                    "refinement found no better plan; the flying plan stays"
                );
            }
            Ok(ReplanOutcome::Planned(planned)) => {
                let Planned {
                    ap,
                    items,
                    solve_ms,
                    n_items,
                } = *planned;
                let guided = self.cfg.mode == RunMode::Guided;
                if guided && tau > d.start.tau_s - 0.5 / self.cfg.mission.mission.setpoint_hz {
                    // Too late to switch without a jump: retry with a longer lead.
                    self.lead_s = (self.lead_s * 2.0).min(MAX_LEAD_S);
                    self.replan_failures += 1;
                    let _ = self.policy.failed(tau, d.reasons);
                    tracing::warn!(latency_s = latency, new_lead_s = self.lead_s, "re-plan finished after its switch time; discarded, keeping the current plan");
                    return;
                }
                let before = self.active.mean_distance_from_source_after(d.start.tau_s);
                let after = ap.mean_distance_from_source_after(d.start.tau_s);
                let avg = ap.plan.summary.avg_throughput_bps;
                let ap = Arc::new(ap);
                if guided {
                    let src = self.follow_source(self.active.clone(), Some(ap.clone()));
                    self.set_source(src);
                    self.pending = Some(ap);
                } else {
                    self.active = ap;
                    self.items = items;
                }
                // Keep the lead a bit above what (warm) re-plans take.
                if d.reasons.refine_only() {
                    self.cold_lead_s = (1.5 * latency).clamp(MIN_LEAD_S, MAX_LEAD_S);
                } else {
                    self.lead_s = (1.5 * latency).clamp(MIN_LEAD_S, MAX_LEAD_S);
                }
                self.policy.replanned(
                    tau,
                    d.reasons,
                    d.start.visibility_km,
                    d.start.reference_snr_db,
                );
                tracing::info!(
                    reason = %d.reasons,
                    solve_ms,
                    latency_ms = latency * 1e3,
                    avg_throughput_bps = avg,
                    items_uploaded = n_items,
                    mean_distance_before_m = before,
                    mean_distance_after_m = after,
                    "re-plan done"
                );
                self.records.push(ReplanRecord {
                    at_s: tau,
                    triggered_s: d.triggered_s,
                    drift_since_s: d.drift_since_s,
                    reason: d.reasons.to_string(),
                    solve_ms,
                    latency_ms: latency * 1e3,
                    avg_throughput_bps: avg,
                    items_uploaded: n_items,
                    mean_distance_before_m: before,
                    mean_distance_after_m: after,
                });
            }
            Err(e) => {
                if e.starts_with("upload") || e.starts_with("set current") {
                    self.upload_failures += 1;
                } else {
                    self.replan_failures += 1;
                }
                let retry = self.policy.failed(tau, d.reasons);
                tracing::error!(reason = %d.reasons, error = %e, retry_in_s = ?retry,
                    "re-plan failed; the last valid plan keeps flying");
            }
        }
    }

    fn summary(&self, outcome: Outcome) -> RunSummary {
        RunSummary {
            outcome,
            mode: self.cfg.mode.as_str(),
            flown_s: self.flown_s,
            replans: self.records.clone(),
            replan_failures: self.replan_failures,
            upload_failures: self.upload_failures,
            tracking_error_mean_m: self.errors.mean_m(),
            tracking_error_max_m: self.errors.max_m,
            heartbeat_losses: self.hb_losses,
            final_plan_avg_throughput_bps: self.active.plan.summary.avg_throughput_bps,
            estimates_received: self.estimates_received,
            estimates_rejected: self.estimates_rejected,
            refinements_rejected: self.refines_rejected,
            setpoints_sent: self
                .stream_stats
                .sent
                .load(std::sync::atomic::Ordering::Relaxed),
        }
    }
}

/// A line on stdout: a status line or the final summary.
#[derive(serde::Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum StatusLine<'a> {
    Status(&'a Status),
    Summary(&'a RunSummary),
}

#[cfg(test)]
mod tests {
    use super::refinement_wins;

    #[test]
    fn a_refinement_must_win_by_the_gain() {
        assert!(refinement_wins(2.02e7, 2.0e7, 0.005));
        assert!(!refinement_wins(2.009e7, 2.0e7, 0.005));
        assert!(!refinement_wins(2.0e7, 2.0e7, 0.0));
        assert!(!refinement_wins(f64::NAN, 2.0e7, 0.005));
        assert!(!refinement_wins(2.0e7, f64::NAN, 0.005));
    }

    use super::*;
    use crate::daemon::replan::tests::{line_plan, mission};

    #[test]
    fn after_the_plan_the_stream_brakes_within_a_max_without_a_jump() {
        let m = mission();
        let frame = LocalFrame::from_mission(&m);
        // 10 m/s along x (east, bearing 90) for 10 s, from mission time 5 s.
        let p = ActivePlan::new(line_plan(&m, 10, 10.0), 5.0, 0);
        let a_max = 2.0;
        let origin = [1.0, -2.0, 0.5];
        let at = |tau| Flight::plan_setpoint(&p, &frame, origin, a_max, tau);
        let end = at(15.0);
        assert!((end.vel[1] - 10.0).abs() < 1e-9, "{end:?}");
        let dt = 0.1;
        let mut prev = end;
        let mut tau = 15.0;
        while tau < 22.0 {
            tau += dt;
            let s = at(tau);
            let pred = prev.pos[1] + prev.vel[1] * dt + 0.5 * prev.acc[1] * dt * dt;
            assert!(
                (s.pos[1] - pred).abs() < 1e-6 + 0.5 * a_max * dt * dt,
                "{tau}: {s:?}"
            );
            assert!((s.vel[1] - prev.vel[1]).abs() <= a_max * dt + 1e-9, "{tau}");
            assert!(s.acc[1].abs() <= a_max + 1e-12);
            prev = s;
        }
        // Stopped 25 m beyond the end (v^2 / 2a), zero velocity, holding.
        let last = at(30.0);
        assert_eq!(last.vel, [0.0; 3]);
        assert!((last.pos[1] - (end.pos[1] + 25.0)).abs() < 1e-6, "{last:?}");
        // Offsets: S sits at -origin in the vehicle's frame.
        let start = at(5.0);
        assert!((start.pos[0] + 1.0).abs() < 1e-6 && (start.pos[1] - 2.0).abs() < 1e-6);
        assert!((start.pos[2] - (-(m.site.altitude_m) - 0.5)).abs() < 1e-6);
    }
}
