//! Start-up: connect, discover the autopilot, telemetry rates, the estimates listener, the
//! initial plan, a position fix and home, and (mission mode) the initial upload. Every step is
//! bounded; the caller cancels the whole of it on a signal (nothing here commands the vehicle
//! but telemetry rates and the upload).

use super::estimates::{self, Estimate};
use super::flight::{Flight, Rx};
use super::replan::ActivePlan;
use super::shutdown::Shutdown;
use super::status::FlightState;
use super::{wiring, DaemonError, LimitsPolicy, RunConfig, RunMode};
use crate::autopilot::Autopilot;
use crate::config::{Geodetic, PlanarState};
use crate::mavlink::guided;
use crate::mavlink::home::{home_from_message, HomeSource};

use crate::mavlink::transport::{Link, LinkError};
use crate::mission::geo::LocalFrame;
use crate::mission::limits::{clamp, VehicleLimits};
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};
use mavlink::MessageData as _;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::Instant;

/// Telemetry rates requested with MAV_CMD_SET_MESSAGE_INTERVAL (message id, Hz):
/// GLOBAL_POSITION_INT, LOCAL_POSITION_NED, MISSION_CURRENT, HEARTBEAT.
const RATES: [(u32, f32); 4] = [
    (
        mavlink::dialects::common::GLOBAL_POSITION_INT_DATA::ID,
        10.0,
    ),
    (mavlink::dialects::common::LOCAL_POSITION_NED_DATA::ID, 10.0),
    (mavlink::dialects::common::MISSION_CURRENT_DATA::ID, 2.0),
    (mavlink::dialects::common::HEARTBEAT_DATA::ID, 1.0),
];
/// How long start-up waits for a position fix.
const POSITION_TIMEOUT: Duration = Duration::from_secs(15);
/// How long it waits for HOME_POSITION after asking for it.
const HOME_TIMEOUT: Duration = Duration::from_secs(3);
/// How long an upload in progress at a signal may take to complete before it is cut.
pub(super) const UPLOAD_DRAIN: Duration = Duration::from_secs(10);

/// Everything up to the first upload; returns the flight state and its two receivers.
pub(super) async fn start(
    mut cfg: RunConfig,
) -> Result<(Flight, Rx, mpsc::Receiver<Estimate>), DaemonError> {
    let mut state = FlightState::Connecting;
    tracing::info!(url = %cfg.link.url, mode = cfg.mode.as_str(), arm = cfg.arm, "connecting");
    let link = Link::connect(cfg.link.clone()).await?;
    let target = link.wait_for_target(cfg.target_timeout).await?;
    let fw =
        Autopilot::from_mav(target.autopilot).ok_or(DaemonError::Autopilot(target.autopilot))?;
    tracing::info!(system = target.system, component = target.component, firmware = ?fw, "autopilot found");
    let want = cfg.mission.mission.autopilot;
    if want != fw {
        tracing::warn!(mission_file = ?want, heartbeat = ?fw, "mission.autopilot overridden by the vehicle's HEARTBEAT");
    }
    let rx = link.subscribe();
    request_rates(&link).await;
    let limits = read_limits(&link, fw, cfg.limits).await?;
    note_stick_override(&link, fw, cfg.mode).await;
    if let (LimitsPolicy::Clamp, Some(l)) = (cfg.limits, &limits) {
        let v = &mut cfg.mission.vehicle;
        let c = clamp(v.v_max_mps, v.a_max_mps2, l, cfg.mode == RunMode::Mission);
        for change in &c.changes {
            tracing::warn!(%change, "planning within the vehicle's limits (--vehicle-limits clamp)");
        }
        v.v_max_mps = c.v_max_mps;
        v.a_max_mps2 = c.a_max_mps2;
    }
    let checks = wiring::PlanChecks { limits, home: None };

    let mut tasks = tokio::task::JoinSet::new();
    let (est_tx, est_rx) = mpsc::channel::<Estimate>(64);
    if let Some(addr) = cfg.estimates {
        let sock = tokio::net::UdpSocket::bind(addr)
            .await
            .map_err(|source| DaemonError::Estimates { addr, source })?;
        tracing::info!(%addr, "listening for JSON-line estimates");
        tasks.spawn(estimates::udp_listener(
            sock,
            cfg.mission.buffer.size_bits,
            est_tx.clone(),
        ));
    }
    drop(est_tx);

    state = super::flight::log_state(state, FlightState::Preparing);
    let m = cfg.mission.clone();
    let t = std::time::Instant::now();
    let planner = cfg.planner.clone();
    let plan = tokio::task::spawn_blocking(move || planner(&m, None))
        .await
        .map_err(|e| DaemonError::Plan(e.to_string()))?
        .map_err(DaemonError::Plan)?;
    let initial_solve_s = t.elapsed().as_secs_f64();
    wiring::check_plan(&plan, &checks)?;
    tracing::info!(
        solve_ms = initial_solve_s * 1e3,
        avg_throughput_bps = plan.summary.avg_throughput_bps,
        slots = plan.slots.len(),
        "initial plan"
    );
    let frame = LocalFrame::from_mission(&cfg.mission);
    let mut f = Flight::new(
        cfg,
        link,
        target,
        fw,
        frame,
        ActivePlan::new(plan, 0.0, 0),
        initial_solve_s,
        state,
        tasks,
    );
    f.checks = checks;
    let mut rx = rx;
    f.wait_for_position(&mut rx).await?;
    let home_from = f.acquire_home(&mut rx).await;
    f.check_geography(home_from)?;
    f.plan_from_home().await?;
    // The plan that will fly, against the vehicle's limits and the fence about its home.
    let used = wiring::check_plan(&f.active.plan, &f.checks)?;
    if let (Some(used), Some(l), RunMode::Mission) = (used, &f.checks.limits, f.cfg.mode) {
        if let Some(w) = crate::mission::limits::mission_leg_cap_exceeded(&used, l) {
            tracing::warn!("{w}");
        }
    }
    Ok((f, rx, est_rx))
}

/// Reads the vehicle's limits from its parameters (all names requested at once; bounded by
/// `PARAM_TIMEOUT × (PARAM_RETRIES + 1)`). Names the vehicle does not answer leave that
/// limit unchecked, with a warning. None with `--vehicle-limits ignore`.
async fn read_limits(
    link: &Link,
    fw: Autopilot,
    policy: LimitsPolicy,
) -> Result<Option<VehicleLimits>, DaemonError> {
    if policy == LimitsPolicy::Ignore {
        tracing::warn!("the vehicle's own limits are not read (--vehicle-limits ignore)");
        return Ok(None);
    }
    let l = wiring::read_vehicle_limits(link, fw)
        .await
        .map_err(|e| DaemonError::Limits(e.to_string()))?;
    tracing::info!(
        speed_xy_mps = l.speed_xy.map(|x| x.si),
        accel_xy_mps2 = l.accel_xy.map(|x| x.si),
        tilt_max_deg = l.tilt_max.map(|x| x.si),
        fence_radius_m = l.fence.radius.map(|x| x.si),
        fence_alt_max_m = l.fence.alt_max.map(|x| x.si),
        drag_per_s = l.drag_per_s,
        "vehicle limits read"
    );
    Ok(Some(l))
}

/// PX4: says whether a pilot's sticks take the vehicle out of the daemon's mode
/// (COM_RC_OVERRIDE, [`super::authority::px4_sticks_take_over`]): a warning where they do not,
/// or where the vehicle does not answer. Bounded by the parameter read's timeout and retries.
async fn note_stick_override(link: &Link, fw: Autopilot, mode: RunMode) {
    use crate::mavlink::params;
    if fw != Autopilot::Px4 {
        return;
    }
    let name = "COM_RC_OVERRIDE";
    match params::read_param(link, fw, name, params::PARAM_TIMEOUT, params::PARAM_RETRIES).await {
        Ok(v) => match super::authority::px4_stick_override_warning(mode, v) {
            Some(w) => tracing::warn!("{w}"),
            None => tracing::info!(
                com_rc_override = v,
                "a pilot's sticks take the vehicle out of the daemon's mode"
            ),
        },
        Err(e) => tracing::warn!(
            error = %e,
            "whether a pilot's sticks take over is unknown (COM_RC_OVERRIDE not read)"
        ),
    }
}

/// Asks for the telemetry rates the loop needs. A refusal is not an error: PX4 answers
/// MAV_RESULT_FAILED for streams it does not let a link change (seen on PX4 1.14 SITL) and
/// keeps its own rate, which the loop works with.
async fn request_rates(link: &Link) {
    for (id, hz) in RATES {
        let (cmd, params) = guided::message_interval_params(id, hz);
        match link
            .command_long(cmd, params, guided::COMMAND_TIMEOUT, 1)
            .await
        {
            Ok(MavResult::MAV_RESULT_ACCEPTED) => {}
            other => {
                tracing::info!(message_id = id, result = ?other, "message rate request not accepted; using the vehicle's own rate")
            }
        }
    }
}

impl Flight {
    /// Waits for a position fix (and, in guided mode, the LOCAL_NED origin relative to S).
    pub(super) async fn wait_for_position(&mut self, rx: &mut Rx) -> Result<(), DaemonError> {
        let timeout = POSITION_TIMEOUT;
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
    /// with its relative altitude taken off (the vehicle is assumed to sit at home). Returns
    /// where home came from (None: no home).
    pub(super) async fn acquire_home(&mut self, rx: &mut Rx) -> Option<&'static str> {
        let req = self
            .link
            .command_long(
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [
                    mavlink::dialects::common::HOME_POSITION_DATA::ID as f32,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
                guided::COMMAND_TIMEOUT,
                1,
            )
            .await;
        let deadline = Instant::now() + HOME_TIMEOUT;
        if matches!(req, Ok(MavResult::MAV_RESULT_ACCEPTED)) {
            while let Ok(Some(m)) = tokio::time::timeout_at(deadline, Self::recv(rx)).await {
                self.on_message(&m);
                if let Some(h) =
                    home_from_message(&m.1).filter(|h| h.from == HomeSource::HomePosition)
                {
                    tracing::info!(
                        lat = h.lat_deg,
                        lon = h.lon_deg,
                        alt_m = h.alt_msl_m,
                        "home from HOME_POSITION"
                    );
                    self.home = Some(Geodetic {
                        lat_deg: h.lat_deg,
                        lon_deg: h.lon_deg,
                        alt_m: h.alt_msl_m,
                    });
                    return Some(h.from.message());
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
            return Some("GLOBAL_POSITION_INT (no HOME_POSITION)");
        }
        None
    }

    /// Refuses a mission whose S is farther than `site.max_home_distance_m` from the vehicle's
    /// home (the check of `skyrelay upload`). From here on every plan is also checked against
    /// the fence about that home.
    pub(super) fn check_geography(&mut self, from: Option<&str>) -> Result<(), DaemonError> {
        let (Some(home), Some(from)) = (self.home, from) else {
            tracing::warn!("no home position: the geography and fence checks are skipped");
            return Ok(());
        };
        let d = wiring::check_home(&self.cfg.mission, &home, from).map_err(DaemonError::Home)?;
        tracing::info!(
            distance_m = d,
            "S is within site.max_home_distance_m of the vehicle's home"
        );
        self.checks = self.checks.with_home(&self.cfg.mission, &self.frame, &home);
        Ok(())
    }

    /// A mission file without `vehicle.start` leaves the start to the planner (the paper's
    /// free initial state), but a vehicle takes off from its home: plan again from home at
    /// rest, so the plan covers the transit and its clock starts where the vehicle is.
    pub(super) async fn plan_from_home(&mut self) -> Result<(), DaemonError> {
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
        match plan.and_then(|p| {
            wiring::check_plan(&p, &self.checks)
                .map(|_| p)
                .map_err(|e| e.to_string())
        }) {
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

    /// Mission mode: builds, checks and uploads the whole mission (verified by read-back).
    /// A signal during the upload lets it complete for up to [`UPLOAD_DRAIN`]; a cut upload
    /// is recorded in the summary with what the vehicle may hold.
    pub(super) async fn upload_initial(
        &mut self,
        shutdown: &mut Shutdown,
    ) -> Result<(), DaemonError> {
        if self.cfg.mode != RunMode::Mission {
            return Ok(());
        }
        let home = self
            .home
            .ok_or(DaemonError::Mission("no home position".into()))?;
        let items = wiring::build_items(
            &self.active,
            &self.cfg.mission,
            self.fw,
            home,
            self.cfg.mission.mission.takeoff,
            0.0,
            self.checks.kinematics(self.fw),
        )
        .map_err(DaemonError::Mission)?;
        let link = self.link.clone();
        let up_items = items.clone();
        let up = wiring::upload(&link, &up_items, true);
        tokio::pin!(up);
        let r = match shutdown.or_cancel(&mut up).await {
            Some(r) => r,
            None => {
                tracing::info!(
                    drain_s = UPLOAD_DRAIN.as_secs_f64(),
                    "signal during the initial upload: letting it complete"
                );
                match tokio::time::timeout(UPLOAD_DRAIN, &mut up).await {
                    Ok(r) => r,
                    Err(_) => {
                        let held = wiring::held_after_cut(self.fw);
                        tracing::error!(vehicle_holds = %held, "initial upload cut at the signal");
                        self.vehicle_mission = Some(held);
                        return Ok(());
                    }
                }
            }
        };
        let up = r?;
        tracing::info!(
            items = up.items,
            seconds = up.seconds,
            verified = up.verified,
            clock_delay_s = items.mission.clock_delay_s,
            "mission uploaded"
        );
        self.items = Some(items);
        // A MISSION_ITEM_REACHED before this mission was on the vehicle is not about it.
        self.reached_item = None;
        Ok(())
    }
}
