//! From the ground (or wherever the vehicle is) to the plan's start, per autopilot.
//!
//! With `--arm` (checked on ArduCopter 4.5.7 and PX4 1.14 SITL):
//! - ArduCopter, mission mode: GUIDED, arm, AUTO, then MAV_CMD_MISSION_START (armed in AUTO on
//!   the ground it waits for MISSION_START or throttle and disarms after DISARM_DELAY); the
//!   mission's NAV_TAKEOFF climbs, then it flies to the start waypoint.
//! - ArduCopter, guided mode: GUIDED, arm, NAV_TAKEOFF; no setpoint until the climb is done (a
//!   position target sent while it climbs replaces the takeoff, and one at ground level keeps
//!   it on the ground), then the stream holds at the plan's start point.
//! - PX4, mission mode: arm, AUTO.MISSION (it takes off by itself).
//! - PX4, guided mode: the stream holds at the plan's start point (OFFBOARD needs a stream
//!   before the switch), OFFBOARD, arm: it takes off toward the setpoint.
//!
//! Without `--arm` the daemon waits for a pilot to arm the vehicle in the daemon's mode (the
//! hand-over) and commands nothing before that, but for PX4 guided, whose stream must run
//! before a pilot can select OFFBOARD (PX4 ignores it in any other mode).
//! Every wait is bounded by `start_timeout`, cancelled by a signal, and ends the run when the
//! vehicle leaves the daemon's mode.

use super::flight::{climb_done, Flight, Rx};
use super::shutdown::Shutdown;
use super::status::{FlightState, Outcome};
use super::stream::hold_source;
use super::{DaemonError, RunMode};
use crate::autopilot::Autopilot;
use crate::mavlink::guided::{self, FlightMode};
use crate::mavlink::transport::LinkError;
use std::time::Duration;
use tokio::time::Instant;

impl Flight {
    /// Runs `fut` (a command sequence step) unless a signal comes first.
    async fn step<T>(
        shutdown: &mut Shutdown,
        fut: impl std::future::Future<Output = Result<T, guided::CommandError>>,
    ) -> Result<Option<T>, DaemonError> {
        match shutdown.or_cancel(fut).await {
            None => Ok(None),
            Some(r) => r.map(Some).map_err(DaemonError::from),
        }
    }

    /// Arms / takes off / switches mode (with --arm) or waits for the pilot, then starts the
    /// plan's clock. Returns `Some(outcome)` if the run ended before the flight started.
    pub(super) async fn start_flight(
        &mut self,
        rx: &mut Rx,
        shutdown: &mut Shutdown,
    ) -> Result<Option<Outcome>, DaemonError> {
        let guided = self.cfg.mode == RunMode::Guided;
        let h = self.cfg.mission.site.altitude_m;
        // Whether the stream's target is the plan's start (else: no stream yet).
        let mut start_hold_set = false;
        if guided && self.fw == Autopilot::Px4 {
            let sp = self.plan_start_setpoint();
            self.start_stream(hold_source(sp.pos));
            start_hold_set = true;
            // PX4 wants about 1 s of stream before it accepts OFFBOARD.
            if shutdown
                .or_cancel(tokio::time::sleep(Duration::from_millis(1200)))
                .await
                .is_none()
            {
                return Ok(Some(Outcome::Signal));
            }
        }
        if self.cfg.arm {
            // Each step: cancelled by a signal; then the telemetry queued meanwhile is applied
            // (a pilot's mode change during the sequence ends it).
            macro_rules! step {
                ($fut:expr) => {{
                    let v = match Self::step(shutdown, $fut).await? {
                        Some(v) => v,
                        None => return Ok(Some(Outcome::Signal)),
                    };
                    self.drain(rx);
                    if let Some(t) = &self.takeover {
                        return Err(DaemonError::TakenOver(t.clone()));
                    }
                    v
                }};
            }
            let link = self.link.clone();
            let fw = self.fw;
            match (fw, guided) {
                (Autopilot::Ardupilot, _) => {
                    // took() first: HEARTBEATs queued during the change may still show the
                    // old mode (tolerated), the new one confirms it.
                    self.authority.took(FlightMode::Guided);
                    step!(guided::set_mode(&link, fw, FlightMode::Guided));
                    tracing::info!("mode GUIDED");
                    step!(guided::arm(&link));
                    tracing::info!("armed");
                    let airborne = self.measured.is_some_and(|m| m.pos[2] > 0.5 * h);
                    if guided && airborne {
                        // Already flying (a takeoff would be refused): the stream starts once
                        // the climb, if any, is done.
                        tracing::info!("already airborne: no takeoff");
                    } else if guided {
                        let (rel, _) = self.home_relative_alt(h);
                        step!(guided::command_accepted(
                            &link,
                            "takeoff",
                            guided::takeoff_params(rel as f32)
                        ));
                        tracing::info!(
                            alt_m = rel,
                            "takeoff commanded; no setpoint until the climb is done"
                        );
                    } else {
                        self.authority.took(FlightMode::Mission);
                        step!(guided::set_mode(&link, fw, FlightMode::Mission));
                        tracing::info!("mode AUTO");
                        step!(super::wiring::resume_mission(&link));
                        tracing::info!("MAV_CMD_MISSION_START accepted");
                    }
                }
                (Autopilot::Px4, true) => {
                    self.authority.took(FlightMode::Guided);
                    step!(guided::set_mode(&link, fw, FlightMode::Guided));
                    step!(guided::arm(&link));
                    tracing::info!("OFFBOARD, armed");
                }
                (Autopilot::Px4, false) => {
                    step!(guided::arm(&link));
                    self.authority.took(FlightMode::Mission);
                    step!(guided::set_mode(&link, fw, FlightMode::Mission));
                    tracing::info!("armed, AUTO.MISSION");
                }
            }
        }
        self.set_state(FlightState::WaitingForStart);
        let timeout = self.cfg.start_timeout;
        let deadline = Instant::now() + timeout;
        let tol = self.cfg.mission.mission.tolerance_m.max(2.0);
        let start_xy = self.active.sample(0.0).pos;
        let mut last_log = Instant::now();
        let clock_ran_s = loop {
            let m = tokio::select! {
                _ = shutdown.wait() => return Ok(Some(Outcome::Signal)),
                r = tokio::time::timeout_at(deadline, Self::recv(rx)) => r,
            };
            let m = m
                .map_err(|_| DaemonError::Timeout {
                    step: "flight start (pilot arming / takeoff / reaching the start point)",
                    timeout,
                })?
                .ok_or(DaemonError::Link(LinkError::Closed("link dropped".into())))?;
            self.on_message(&m);
            if let Some(t) = &self.takeover {
                return Err(DaemonError::TakenOver(t.clone()));
            }
            let Some(hb) = self.last_hb else { continue };
            let Some(meas) = self.measured else { continue };
            if guided
                && !start_hold_set
                && self.authority.holds()
                && climb_done(meas.pos[2], meas.climb_mps, h)
            {
                let sp = self.plan_start_setpoint();
                self.start_stream(hold_source(sp.pos));
                start_hold_set = true;
                tracing::info!(
                    alt_m = meas.pos[2],
                    "climb done: holding at the plan's start point"
                );
            }
            // Seconds the plan's clock has run when it starts now (None: not yet).
            let started = if !self.authority.holds() {
                None
            } else if guided {
                // Armed in GUIDED/OFFBOARD, holding at the start point.
                (start_hold_set
                    && at_guided_start(
                        meas.pos[2] - h,
                        meas.climb_mps,
                        (meas.pos[0] - start_xy[0]).hypot(meas.pos[1] - start_xy[1]),
                        tol,
                    ))
                .then_some(0.0)
            } else {
                self.mission_started(meas.pos, meas.vel, start_xy, tol)
            };
            if let Some(since) = started {
                break since;
            }
            if last_log.elapsed() > Duration::from_secs(10) {
                last_log = Instant::now();
                tracing::info!(
                    armed = hb.armed,
                    custom_mode = hb.custom_mode,
                    alt_m = meas.pos[2],
                    authority = self.authority.as_str(),
                    "waiting for the flight to start"
                );
            }
        };
        let now = self.clock.now();
        self.epoch = Some(if clock_ran_s >= 0.0 {
            now.checked_sub(Duration::from_secs_f64(clock_ran_s))
                .unwrap_or(now)
        } else {
            now + Duration::from_secs_f64(-clock_ran_s)
        });
        self.recorder.set_plan(&self.active.plan, self.active.t0_s);
        if guided {
            let src = self.follow_source(self.active.clone(), None);
            self.set_source(src);
        }
        self.set_state(FlightState::Flying);
        Ok(None)
    }

    /// Mission mode: when the plan's clock starts, as the seconds it has already run then
    /// (negative: it starts that much later, the mission's clock delay,
    /// [`MissionPlan::clock_delay_s`](crate::mission::waypoints::MissionPlan::clock_delay_s)).
    /// PX4, a mission that takes off: once MISSION_CURRENT has reached the start waypoint
    /// and the vehicle has left it along the first leg as far as the mission's modelled
    /// [`Departure`](crate::mission::waypoints::Departure) (the plan time the model is there;
    /// MISSION_CURRENT alone came up to 0.7 s late on PX4 1.14 SIH's API link, and the
    /// vehicle leaves a moment after it). PX4 otherwise: at the start waypoint (the vehicle
    /// flies there from home at the autopilot's own speed), when the vehicle reaches it or
    /// the current NAV item is already past it (0 s). ArduPilot: when the start waypoint
    /// completes, i.e. when the vehicle leaves it for the first leg (its hold, if any, already
    /// run): on ArduCopter 4.5.7 SITL 2.5 s after MISSION_CURRENT first named it near it, while
    /// it finished the climb and the approach from home. MISSION_ITEM_REACHED says so at once;
    /// MISSION_CURRENT, streamed at 2 Hz, up to 0.5 s later (5 m at 10 m/s: CI at b852d65
    /// failed a pilot-started flight on 5.8 m mean when the stream's phase fell the other
    /// way). The legs are timed from that moment and the plan's clock starts the mission's
    /// clock delay after it ([`crate::mission::legs::arducopter`]). A mission without a waypoint
    /// after the start one starts as on PX4. MISSION_CURRENT reports the current NAV item on
    /// ArduPilot (never a DO item), so the test is on the start waypoint's own seq, not on its
    /// neighbours.
    fn mission_started(
        &self,
        pos: [f64; 3],
        vel: [f64; 2],
        start_xy: [f64; 2],
        tol: f64,
    ) -> Option<f64> {
        let near = (pos[0] - start_xy[0]).hypot(pos[1] - start_xy[1]) < tol;
        let items = self.items.as_ref()?;
        let wps = &items.mission.waypoints;
        let departs = self.fw == Autopilot::Ardupilot && wps.len() > 1;
        let delay = items.mission.clock_delay_s;
        // The first leg's end waypoint: a vehicle already past it started before the daemon.
        let first_leg_end = wps.get(1).map(|w| w.seq);
        // ArduPilot: the start waypoint completed (MISSION_ITEM_REACHED comes at once, with
        // the seq of the last item completed in that step: on ArduCopter 4.5.7 SITL the
        // DO_CHANGE_SPEED after it) or MISSION_CURRENT past it (2 Hz: up to 0.5 s late).
        let left_start = |s: u16| {
            self.current_item.is_some_and(|c| c > s) || self.reached_item.is_some_and(|r| r >= s)
        };
        match (items.start_seq, self.current_item, &items.mission.departure) {
            (Some(s), _, _) if departs => {
                left_start(s).then(|| wps.first().map_or(0.0, |w| w.hold_s) - delay)
            }
            (Some(s), Some(c), Some(dep)) if first_leg_end.is_none_or(|e| c <= e) => {
                (c >= s && dep.reached([pos[0], pos[1]], vel, tol)).then_some(dep.plan_time_s)
            }
            (Some(s), Some(c), _) => (c > s || (c == s && near)).then_some(-delay),
            (None, Some(_), _) => near.then_some(-delay),
            _ => None,
        }
    }

    /// The takeoff altitude relative to home for the plan's height above S.
    pub(super) fn home_relative_alt(&self, h: f64) -> (f64, f64) {
        // origin_ned[2] is the down-offset of the LOCAL_NED origin (home) from S.
        let rel = h + self.origin_ned[2];
        (rel.max(1.0), self.origin_ned[2])
    }
}

/// Guided mode: the plan's clock may start once the vehicle holds at the start point: within
/// [`GUIDED_START_DZ_M`] of the flight height, climbing or sinking slower than
/// [`GUIDED_START_VZ_MPS`], and within `tol_m` of S horizontally. Started at 10 % of the
/// height + 1 m, PX4 was still 3 m below and climbing when the plan set off (SITL-LAG:
/// 3.2 m at plan time 0 of a PX4 `--arm` flight, 01:20 UTC 2026-12-22).
fn at_guided_start(dz_m: f64, climb_mps: f64, horizontal_m: f64, tol_m: f64) -> bool {
    dz_m.abs() < GUIDED_START_DZ_M && climb_mps.abs() < GUIDED_START_VZ_MPS && horizontal_m < tol_m
}

/// See [`at_guided_start`].
const GUIDED_START_DZ_M: f64 = 1.0;
const GUIDED_START_VZ_MPS: f64 = 0.5;

#[cfg(test)]
mod tests {
    use super::at_guided_start;

    #[test]
    fn the_guided_plan_waits_for_the_vehicle_to_hold_at_the_start() {
        // 3 m below, climbing at 2 m/s: the old rule (10 % + 1 m of 20 m) started here.
        assert!(!at_guided_start(-2.9, 2.0, 0.5, 5.0));
        // At height but still climbing through it.
        assert!(!at_guided_start(0.3, 1.0, 0.5, 5.0));
        // Holding: within 1 m, nearly still, near S.
        assert!(at_guided_start(-0.4, 0.2, 0.5, 5.0));
        // Holding at height but away from S.
        assert!(!at_guided_start(0.0, 0.0, 6.0, 5.0));
        // Unknown climb rate (NaN) never counts as holding.
        assert!(!at_guided_start(0.0, f64::NAN, 0.0, 5.0));
    }
}
