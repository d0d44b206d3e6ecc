//! The flight loop: owns time (the plan clock), the vehicle's measured state, control
//! authority, heartbeat loss, the re-plan trigger and the stop. It commands nothing once
//! authority is lost.

use super::authority::{Authority, Lost, RecentTexts, TEXTS_AFTER};
use super::clock::PlanClock;
use super::estimates::{self, Estimate, EstimateKind};
use super::policy::Policy;
use super::replan::{tracking_error_m, ActivePlan};
use super::replan_task::ReplanTask;
use super::shutdown::Shutdown;
use super::status::{
    ErrorStats, FlightState, LastEstimate, Outcome, ReplanRecord, RunSummary, Status,
};
use super::wiring::{self, MissionItems};
use super::{RunConfig, RunMode};
use crate::autopilot::Autopilot;
use crate::config::Geodetic;
use crate::mavlink::guided::{FlightMode, SetpointSource, StreamStats};
use crate::mavlink::telemetry::{classify, Heartbeat, Telemetry};
use crate::mavlink::transport::{Link, Received, Target};
use crate::mission::geo::LocalFrame;
use mavlink::dialects::common::MavMessage;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, watch};
use tokio::time::Instant;

/// The link's telemetry receiver.
pub(super) type Rx = broadcast::Receiver<Received>;

/// How long without a HEARTBEAT counts as lost.
pub(crate) const HEARTBEAT_LOSS: Duration = Duration::from_secs(3);
/// Bounds of the lead a re-plan plans ahead by (its expected trigger-to-switch latency), s.
pub(super) const MIN_LEAD_S: f64 = 0.3;
pub(super) const MAX_LEAD_S: f64 = 8.0;
/// Control-loop tick.
const TICK: Duration = Duration::from_millis(100);
/// Plan seconds before the autopilot clock's rate is judged for the warning (the fit spans 5 s).
const CLOCK_WARNING_AFTER_S: f64 = 6.0;

/// The vehicle's latest measured state in the plan's local frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct Measured {
    pub pos: [f64; 3],
    pub vel: [f64; 2],
    /// Vertical speed, up positive, m/s.
    pub(crate) climb_mps: f64,
    pub at: Instant,
}

/// Everything the loop owns.
pub(super) struct Flight {
    pub cfg: RunConfig,
    pub link: Link,
    pub target: Target,
    pub fw: Autopilot,
    pub frame: LocalFrame,
    pub(crate) active: Arc<ActivePlan>,
    /// Guided mode: a plan waiting for its switch time.
    pub pending: Option<Arc<ActivePlan>>,
    /// Mission mode: the last mission known to be on the vehicle.
    pub items: Option<MissionItems>,
    /// The vehicle's home (relative altitudes in missions are relative to it).
    pub home: Option<Geodetic>,
    /// What every plan is checked against before it is flown (vehicle limits, home).
    pub checks: wiring::PlanChecks,
    /// The clock the plan is flown on; `epoch` and `stream_epoch` are its instants.
    pub(crate) clock: Arc<PlanClock>,
    /// Whether the slow autopilot clock was warned about.
    clock_warned: bool,
    /// Instant of mission time 0 on `clock` (None until the flight starts).
    pub epoch: Option<Instant>,
    pub(crate) stream_epoch: Instant,
    /// NED position of the vehicle's LOCAL_NED origin relative to S (guided mode).
    pub(crate) origin_ned: [f64; 3],
    pub measured: Option<Measured>,
    pub(crate) last_global: Option<(u32, [f64; 3])>,
    /// Last fix as geodetic with its relative altitude.
    pub(crate) last_fix: Option<(Geodetic, f64)>,
    pub(crate) current_item: Option<u16>,
    /// The last MISSION_ITEM_REACHED seq since the first upload (ArduPilot sends it the moment
    /// an item completes, MISSION_CURRENT only at its stream rate: the start's signal).
    pub(crate) reached_item: Option<u16>,
    pub(crate) last_hb: Option<Heartbeat>,
    pub authority: Authority,
    pub state: FlightState,
    pub(crate) policy: Policy,
    pub queue_bits: Option<f64>,
    /// The link estimates in force, each expiring after `estimates.max_age_s`.
    pub(crate) estimate_store: estimates::EstimateStore,
    pub last_estimate: Option<(Estimate, Instant)>,
    pub errors: ErrorStats,
    pub records: Vec<ReplanRecord>,
    pub replan_failures: u32,
    pub upload_failures: u32,
    pub(crate) hb_losses: u32,
    /// Mission-mode schedule keeping (PX4).
    pub(crate) pacer: super::pace::Pacer,
    pub estimates_received: u32,
    pub(crate) estimates_rejected: u32,
    /// Expected trigger-to-switch latency, s (the lead a re-plan plans ahead by).
    pub(crate) lead_s: f64,
    /// The lead of a refinement (a cold multi-start solve, like the first plan's).
    pub(crate) cold_lead_s: f64,
    /// Refinements that found nothing better than the flying plan.
    pub(crate) refines_rejected: u32,
    pub stream: Option<watch::Sender<SetpointSource>>,
    pub(crate) stream_task: Option<tokio::task::JoinHandle<()>>,
    pub(crate) stream_stats: Arc<StreamStats>,
    /// The HEARTBEAT is lost: nothing is commanded until it is back.
    pub holding: bool,
    /// The re-plan in flight, if any.
    pub replan: Option<ReplanTask>,
    /// Tasks the run owns (estimates listener), drained at the end.
    pub(crate) tasks: tokio::task::JoinSet<()>,
    /// Mission time at which the loop ended.
    pub flown_s: f64,
    pub takeover: Option<String>,
    /// The vehicle's latest STATUSTEXTs, and those around the takeover (its own account of
    /// it: ArduCopter's "Fence Breached", a failsafe's reason; PX4 1.14 sends an onboard
    /// controller's link none).
    pub(crate) texts: RecentTexts,
    /// When authority was lost (the texts around it are the takeover's, [`Self::takeover_texts`]).
    pub(crate) lost_at: Option<Instant>,
    pub vehicle_mission: Option<String>,
    pub error: Option<String>,
    /// The flown track, scored at the end (and as a running value in the status line).
    pub recorder: crate::record::FlightRecorder,
    pub(crate) running_score: Option<crate::record::RunningScore>,
    pub(crate) flown_score: Option<crate::record::FlightScore>,
}

pub(super) fn log_state(from: FlightState, to: FlightState) -> FlightState {
    if from != to {
        tracing::info!(from = ?from, to = ?to, "state change");
    }
    to
}

impl Flight {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: RunConfig,
        link: Link,
        target: Target,
        fw: Autopilot,
        frame: LocalFrame,
        plan: ActivePlan,
        initial_solve_s: f64,
        state: FlightState,
        tasks: tokio::task::JoinSet<()>,
    ) -> Flight {
        let policy = Policy::new(
            cfg.mission.replan.clone(),
            cfg.mission.fso.visibility_km,
            cfg.mission.rf.reference_snr_db,
        );
        // First guess of a re-plan's latency: the initial solve (a re-plan solves a shorter
        // horizon) plus room for the upload; then learnt from each re-plan.
        let lead = (1.5 * initial_solve_s + 0.3).clamp(MIN_LEAD_S, MAX_LEAD_S);
        let recorder = crate::record::FlightRecorder::new(&cfg.mission);
        let estimate_store = estimates::EstimateStore::for_mission(&cfg.mission);
        let clock = Arc::new(PlanClock::new(cfg.clock, &link));
        tracing::info!(clock = cfg.clock.as_str(), "plan clock");
        Flight {
            stream_epoch: clock.now(),
            clock,
            clock_warned: false,
            cfg,
            link,
            target,
            fw,
            frame,
            active: Arc::new(plan),
            pending: None,
            items: None,
            home: None,
            checks: wiring::PlanChecks::default(),
            epoch: None,
            origin_ned: [0.0; 3],
            measured: None,
            last_global: None,
            last_fix: None,
            current_item: None,
            reached_item: None,
            last_hb: None,
            authority: Authority::NotYet,
            state,
            policy,
            queue_bits: None,
            estimate_store,
            last_estimate: None,
            errors: ErrorStats::default(),
            records: vec![],
            replan_failures: 0,
            upload_failures: 0,
            hb_losses: 0,
            pacer: Default::default(),
            estimates_received: 0,
            estimates_rejected: 0,
            lead_s: lead,
            cold_lead_s: lead,
            refines_rejected: 0,
            stream: None,
            stream_task: None,
            stream_stats: Arc::new(StreamStats::default()),
            holding: false,
            replan: None,
            tasks,
            flown_s: 0.0,
            takeover: None,
            texts: RecentTexts::default(),
            lost_at: None,
            vehicle_mission: None,
            error: None,
            recorder,
            running_score: None,
            flown_score: None,
        }
    }

    /// The plan's clock, seconds (negative before its epoch: a mission's clock delay).
    pub fn tau(&self) -> Option<f64> {
        self.epoch.map(|e| self.clock.reading(e))
    }

    pub(crate) fn set_state(&mut self, s: FlightState) {
        self.state = log_state(self.state, s);
    }

    /// The mode the daemon flies in for its run mode.
    pub(crate) fn flight_mode(&self) -> FlightMode {
        match self.cfg.mode {
            RunMode::Guided => FlightMode::Guided,
            RunMode::Mission => FlightMode::Mission,
        }
    }

    /// Applies one telemetry event to the state.
    pub fn on_message(&mut self, m: &(mavlink::MavHeader, MavMessage)) {
        if let MavMessage::NAMED_VALUE_FLOAT(_) = &m.1 {
            // Estimates only from the vehicle's own system (signed, when signing is on: the
            // transport drops the rest); one of ours from elsewhere is rejected and counted.
            match estimates::from_received(
                &m.0,
                &m.1,
                self.target.system,
                self.cfg.mission.buffer.size_bits,
            ) {
                Ok(Some(e)) => self.on_estimate(e),
                Ok(None) => {}
                Err(e) => {
                    self.estimates_rejected += 1;
                    tracing::warn!(error = %e, system = m.0.system_id, component = m.0.component_id, "NAMED_VALUE_FLOAT estimate rejected");
                }
            }
            return;
        }
        let Some(ev) = classify(&m.0, &m.1, self.target.system, self.target.component) else {
            return;
        };
        match ev {
            Telemetry::Heartbeat(hb) => {
                if self.last_hb.is_none_or(|h| h.armed != hb.armed) {
                    tracing::info!(armed = hb.armed, "vehicle arming state");
                }
                self.last_hb = Some(hb);
                let handed = self.flight_mode();
                if let Some(lost) = self.authority.on_heartbeat(self.fw, &hb, handed) {
                    self.on_authority_lost(lost);
                }
            }
            Telemetry::Global(g) => {
                let p = self.frame.geodetic_to_local(&Geodetic {
                    lat_deg: g.lat_deg,
                    lon_deg: g.lon_deg,
                    alt_m: g.alt_msl_m,
                });
                let v = self.frame.ne_to_xy(g.vel_ned_mps[0], g.vel_ned_mps[1]);
                let climb = -g.vel_ned_mps[2];
                if p.iter().chain(&v).all(|x| x.is_finite()) {
                    if let Some(tau) = self.tau() {
                        let (vis, snr) = self.policy.latest();
                        self.recorder.push(crate::record::recorder::Sample {
                            t_s: tau,
                            pos_m: p,
                            vel_mps: [v[0], v[1], climb],
                            queue_bits: self.queue_bits,
                            estimates: Some(crate::record::LinkEstimates {
                                visibility_km: vis,
                                rf_snr_db: snr,
                            }),
                        });
                    }
                    self.measured = Some(Measured {
                        pos: p,
                        vel: v,
                        climb_mps: if climb.is_finite() { climb } else { 0.0 },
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
            Telemetry::MissionCurrent { seq, .. } => {
                if self.current_item != Some(seq) {
                    tracing::debug!(seq, "mission current");
                }
                self.current_item = Some(seq);
            }
            Telemetry::MissionItemReached { seq } => {
                tracing::debug!(seq, "mission item reached");
                self.reached_item = Some(seq);
            }
            Telemetry::StatusText { severity, text } => {
                // MAV_SEVERITY_WARNING (4) and worse: a flight-test engineer must see it.
                if severity <= 4 {
                    tracing::warn!(severity, text = %text, "vehicle STATUSTEXT");
                } else {
                    tracing::info!(severity, text = %text, "vehicle STATUSTEXT");
                }
                if let Some(tau) = self.tau() {
                    self.recorder.push_text(tau, severity, &text);
                }
                self.texts.push(Instant::now().into_std(), text);
            }
            _ => {}
        }
    }

    /// Someone else took control: stop commanding at once (stream, re-plan), say so.
    pub(crate) fn on_authority_lost(&mut self, lost: Lost) {
        tracing::warn!(reason = %lost, "control authority lost: the daemon stops commanding the vehicle");
        self.takeover = Some(lost.to_string());
        self.lost_at = Some(Instant::now());
        if let Some(t) = self.stream_task.take() {
            t.abort();
        }
        self.stream = None;
        self.pacer.stop();
        if let Some(r) = self.replan.take() {
            if let Some(held) = r.abort(self.fw) {
                self.vehicle_mission = Some(held);
            }
        }
        self.set_state(FlightState::PilotInControl);
        // The status line says so at once (not only at the next tick).
        self.print_status();
    }

    pub(crate) fn on_estimate(&mut self, e: Estimate) {
        self.estimates_received += 1;
        tracing::debug!(name = e.kind.wire_name(), value = e.value, source = ?e.source, "estimate");
        match e.kind {
            EstimateKind::FsoVisibilityKm => self.policy.on_visibility(e.value),
            EstimateKind::RfSnrDb => self.policy.on_snr(e.value),
            EstimateKind::BufferBits => self.queue_bits = Some(e.value),
        }
        self.estimate_store.accept(&e, std::time::Instant::now());
        self.last_estimate = Some((e, Instant::now()));
    }

    /// Drops the estimates older than `estimates.max_age_s`: the mission's value applies again
    /// (a re-plan follows where it differs enough from the plan's); a queue value is forgotten.
    fn expire_estimates(&mut self) {
        let m = &self.cfg.mission;
        for x in self
            .estimate_store
            .expire_and_log(std::time::Instant::now(), |k| {
                estimates::mission_value(m, k)
            })
        {
            match x.kind {
                EstimateKind::FsoVisibilityKm => self.policy.on_visibility(m.fso.visibility_km),
                EstimateKind::RfSnrDb => self.policy.on_snr(m.rf.reference_snr_db),
                EstimateKind::BufferBits => self.queue_bits = None,
            }
        }
    }

    /// Applies the telemetry queued on `rx` without waiting.
    pub fn drain(&mut self, rx: &mut Rx) {
        loop {
            match rx.try_recv() {
                Ok(m) => self.on_message(&m),
                Err(broadcast::error::TryRecvError::Lagged(_)) => continue,
                Err(_) => return,
            }
        }
    }

    pub async fn recv(rx: &mut Rx) -> Option<Received> {
        loop {
            match rx.recv().await {
                Ok(m) => return Some(m),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!(skipped = n, "telemetry lagged");
                }
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    }

    pub(crate) fn hb_age(&self) -> Option<Duration> {
        self.link.last_target_heartbeat().map(|t| t.elapsed())
    }

    /// The main loop, from the start of the plan's clock to the horizon's end; it beats the
    /// run's pulse on every tick.
    pub async fn fly(
        &mut self,
        rx: &mut Rx,
        est_rx: &mut mpsc::Receiver<Estimate>,
        shutdown: &mut Shutdown,
    ) -> Outcome {
        let pulse = self.cfg.pulse.clone();
        pulse.set_looping(true);
        let out = self.fly_loop(rx, est_rx, shutdown).await;
        pulse.set_looping(false);
        out
    }

    async fn fly_loop(
        &mut self,
        rx: &mut Rx,
        est_rx: &mut mpsc::Receiver<Estimate>,
        shutdown: &mut Shutdown,
    ) -> Outcome {
        let mut tick = tokio::time::interval(TICK);
        let mut status_tick = tokio::time::interval(Duration::from_secs(1));
        let horizon = self.cfg.mission.horizon.duration_s;
        let mut est_open = true;
        loop {
            if self.authority_lost() {
                self.flown_s = self.tau().unwrap_or(0.0);
                self.hear_out(rx, shutdown).await;
                return Outcome::PilotTookOver;
            }
            tokio::select! {
                _ = shutdown.wait() => {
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
                done = async { self.replan.as_mut().expect("guarded").join().await }, if self.replan.is_some() => {
                    self.replan = None;
                    match done {
                        Some(d) => self.finish_replan(d).await,
                        None => tracing::error!("re-plan task vanished"),
                    }
                }
                _ = status_tick.tick() => {
                    self.print_status();
                    self.cfg.pulse.set_state(self.pulse_state());
                }
                _ = tick.tick() => {
                    self.cfg.pulse.beat();
                    let Some(tau) = self.tau() else { continue };
                    if tau >= horizon {
                        self.flown_s = tau;
                        if self.holding {
                            tracing::error!(tau, "horizon end with the HEARTBEAT still lost");
                            return Outcome::HeartbeatLost;
                        }
                        tracing::info!(tau, clock_rate = self.clock.rate(), "horizon end");
                        return Outcome::HorizonEnd;
                    }
                    self.on_tick(tau);
                }
            }
        }
    }

    /// After a takeover, listens (commanding nothing) for up to [`TEXTS_AFTER`] more, so the
    /// vehicle's own account of it is heard (ArduCopter sends its "Fence Breached" after the
    /// HEARTBEAT), then keeps the texts around the loss for the summary and says them.
    async fn hear_out(&mut self, rx: &mut Rx, shutdown: &mut Shutdown) {
        let Some(lost_at) = self.lost_at else { return };
        let until = lost_at + TEXTS_AFTER;
        loop {
            tokio::select! {
                _ = shutdown.wait() => break,
                _ = tokio::time::sleep_until(until) => break,
                m = Self::recv(rx) => match m {
                    Some(m) => self.on_message(&m),
                    None => break,
                },
            }
        }
        let texts = self.takeover_texts();
        if !texts.is_empty() {
            tracing::warn!(texts = ?texts, "the vehicle's STATUSTEXTs around the takeover");
        }
    }

    /// The vehicle's STATUSTEXTs around the takeover (none without one).
    pub(crate) fn takeover_texts(&self) -> Vec<String> {
        self.lost_at
            .map(|t| self.texts.around(t.into_std()))
            .unwrap_or_default()
    }

    fn authority_lost(&self) -> bool {
        matches!(self.authority, Authority::Lost(_))
    }

    /// One control tick at mission time `tau`: plan switch, heartbeat watch, drift, re-plan.
    /// Once a flight, on the companion's clock: the autopilot's clock runs off the wall's
    /// rate (a lockstep simulator), so the plan's speeds are not the vehicle's.
    fn warn_slow_autopilot_clock(&mut self, tau: f64) {
        if self.clock_warned || tau < CLOCK_WARNING_AFTER_S {
            return;
        }
        if let Some(rate) = self.clock.slow_autopilot_clock() {
            self.clock_warned = true;
            tracing::warn!(
                rate,
                "the autopilot's clock runs at {rate:.3} of the companion's (a simulator with \
                 its own clock?): the plan is flown on the companion's clock, so the vehicle is \
                 asked for {:.0} % of the plan's speeds on its own; --clock autopilot flies it \
                 on the vehicle's",
                100.0 / rate
            );
        }
    }

    fn on_tick(&mut self, tau: f64) {
        if let Some(p) = self.pending.clone() {
            if tau >= p.t0_s {
                self.active = p;
                self.pending = None;
            }
        }
        let lost = self.hb_age().is_none_or(|a| a > HEARTBEAT_LOSS);
        if lost && !self.holding {
            self.on_heartbeat_lost();
        } else if !lost && self.holding {
            self.holding = false;
            self.set_state(FlightState::Flying);
            tracing::warn!("HEARTBEAT back: re-planning from the measured position and velocity");
            self.policy.request_resume();
        }
        self.expire_estimates();
        self.warn_slow_autopilot_clock(tau);
        if self.holding {
            return;
        }
        if let Some(m) = self.measured {
            let e = tracking_error_m(&self.active, tau, [m.pos[0], m.pos[1]]);
            self.errors.add(e);
            self.policy.on_tracking_error(tau, e);
            self.pace(tau, [m.pos[0], m.pos[1]]);
        }
        if self.replan.is_none() {
            if let Some(reasons) = self.policy.poll(tau) {
                self.replan = self.start_replan(tau, reasons);
            }
        }
    }

    /// Mission mode on PX4: keeps the vehicle on the plan's clock along the current leg
    /// ([`super::pace`]), while the daemon has authority and no re-plan is being switched in.
    fn pace(&mut self, tau: f64, vehicle_pos: [f64; 2]) {
        if self.cfg.mode != RunMode::Mission
            || self.fw != Autopilot::Px4
            || !self.cfg.mission.mission.pace
            || !self.may_command()
            || self.replan.is_some()
            || self.pending.is_some()
        {
            return;
        }
        let (Some(items), Some(c)) = (&self.items, self.current_item) else {
            return;
        };
        let wps = &items.mission.waypoints;
        let Some(i) = wps.iter().position(|w| w.seq == c).filter(|&i| i > 0) else {
            return;
        };
        let (a, b) = (&wps[i - 1], &wps[i]);
        if a.hold_s > 0.0 && tau - self.active.t0_s < a.departure_s() {
            return;
        }
        let leg = super::pace::PacedLeg {
            seq: b.seq,
            from: [a.x_m, a.y_m],
            to: [b.x_m, b.y_m],
            speed_mps: b.speed_mps,
            arrival_s: b.arrival_s + self.active.t0_s,
        };
        let plan_pos = self.active.sample(tau).pos;
        let autopilot_cap = match self.checks.kinematics(self.fw) {
            crate::mission::legs::LegKinematics::Px4(k) => k.command_cap_mps(),
            _ => f64::INFINITY,
        };
        let limits = super::pace::PaceLimits {
            v_max_mps: self.cfg.mission.vehicle.v_max_mps,
            autopilot_cap_mps: autopilot_cap,
            ground_speed_mps: self.measured.map_or(0.0, |m| m.vel[0].hypot(m.vel[1])),
        };
        self.pacer
            .tick(&self.link, tau, leg, plan_pos, vehicle_pos, limits);
    }

    /// The HEARTBEAT stopped: stop streaming and leave the vehicle to its own failsafe
    /// (ArduCopter: FS_GCS_ENABLE, and in GUIDED the last target holds; GUID_TIMEOUT for
    /// velocity targets; PX4: COM_OF_LOSS_T then COM_OBL_RC_ACT in OFFBOARD). Never a stale
    /// hold point to fly back to. Re-plans wait for the HEARTBEAT.
    fn on_heartbeat_lost(&mut self) {
        self.holding = true;
        self.hb_losses += 1;
        self.set_state(FlightState::Holding);
        if self.cfg.mode == RunMode::Guided {
            if let Some(t) = self.stream_task.take() {
                t.abort();
            }
            self.stream = None;
            tracing::error!("HEARTBEAT lost for more than 3 s: setpoint stream stopped; the vehicle's own failsafe acts (ArduCopter FS_GCS_ENABLE / GUID_TIMEOUT, PX4 COM_OF_LOSS_T / COM_OBL_RC_ACT)");
        } else {
            tracing::error!("HEARTBEAT lost for more than 3 s: re-plans suspended (the autopilot keeps flying its mission)");
        }
    }

    /// One line for a supervisor (systemd's STATUS=): state, plan time, tracking error,
    /// re-plans, authority.
    fn pulse_state(&self) -> String {
        let tau = self.tau();
        let err = match (tau, self.measured) {
            (Some(t), Some(m)) => Some(tracking_error_m(&self.active, t, [m.pos[0], m.pos[1]])),
            _ => None,
        };
        format!(
            "{:?}: plan time {} s, tracking error {} m, {} re-plan(s), authority {}",
            self.state,
            tau.map_or("-".into(), |t| format!("{t:.0}")),
            err.map_or("-".into(), |e| format!("{e:.1}")),
            self.records.len(),
            self.authority.as_str()
        )
    }

    pub(crate) fn print_status(&mut self) {
        if !self.cfg.status_json {
            return;
        }
        self.running_score = self.recorder.running();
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
            authority: self.authority.as_str(),
            flown_avg_throughput_bps: self.running_score.map(|r| r.flown_avg_throughput_bps),
            planned_avg_throughput_bps: self.running_score.map(|r| r.planned_avg_throughput_bps),
            flown_ratio: self.running_score.map(|r| r.ratio),
        };
        if let Ok(line) = serde_json::to_string(&StatusLine::Status(&st)) {
            println!("{line}");
        }
    }

    /// Whether the daemon may send setpoints or missions now.
    pub(crate) fn may_command(&self) -> bool {
        self.authority.holds()
    }
}

/// A line on stdout: a status line or the final summary.
#[derive(serde::Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum StatusLine<'a> {
    Status(&'a Status),
    Summary(&'a RunSummary),
}

/// Whether a guided stream may start: never below a vehicle that is still climbing. The vehicle
/// is armed and either within 10 % of the plan's height `h` or its climb has ended (vertical
/// speed under 0.3 m/s) above 2 m.
pub(super) fn climb_done(alt_m: f64, climb_mps: f64, h: f64) -> bool {
    alt_m >= 0.9 * h || (alt_m > 2.0 && climb_mps.abs() < 0.3)
}

#[cfg(test)]
mod tests {
    use super::climb_done;

    #[test]
    fn the_stream_waits_for_the_climb() {
        // On the ground, or climbing at 2 m/s through 10 m toward 30 m: wait.
        assert!(!climb_done(0.1, 0.0, 30.0));
        assert!(!climb_done(10.0, 2.0, 30.0));
        // Near the plan's height, or a climb that ended lower (a pilot's takeoff to 10 m).
        assert!(climb_done(27.5, 1.0, 30.0));
        assert!(climb_done(10.0, 0.1, 30.0));
    }
}
