//! Schedule keeping in mission mode (PX4): an uploaded mission carries speeds, not times, and
//! the autopilot keeps no clock. Each leg's DO_CHANGE_SPEED is timed with the autopilot's
//! modelled kinematics ([`crate::mission::legs`]); what the model misses (on PX4 1.14 SIH the
//! vehicle holds 95–98 % of the commanded speed on a straight leg, so it fell 5–9 m behind
//! the plan over 40 s) the daemon corrects while the leg is flown: about once a second it
//! measures how far the vehicle is behind the plan along the current leg and, when that
//! changes the speed by more than [`PACE_DEADBAND_MPS`], sends MAV_CMD_DO_CHANGE_SPEED
//! (ground speed) for the rest of the leg. The next leg's own DO_CHANGE_SPEED item replaces
//! it at the waypoint. Only while the daemon has authority; a refused command turns pacing
//! off for the flight.
//!
//! Not on ArduCopter: its S-curve legs are already timed within 2–4 m mean on the SITL, and a
//! speed change mid-leg re-shapes its S-curve (not measured).

use crate::mavlink::guided::{self, CommandError};
use crate::mavlink::transport::Link;
use mavlink::dialects::common::MavCmd;
use std::time::{Duration, Instant};
use tokio::task::JoinHandle;

/// Speed correction per metre behind the plan, (m/s)/m.
pub(crate) const PACE_GAIN_PER_S: f64 = 0.25;
/// A new speed is sent only when it differs from the last one by more than this, m/s.
pub(crate) const PACE_DEADBAND_MPS: f64 = 0.25;
/// Least time between two pace commands.
const PACE_PERIOD: Duration = Duration::from_secs(1);
/// A leg is paced only while the plan has at least this long left on it, seconds.
const PACE_MIN_LEFT_S: f64 = 2.0;
/// Pace commands that may fail (no ACK) before pacing stops for the flight.
const PACE_MAX_FAILURES: u32 = 3;

/// The speed that brings a vehicle `lag_m` metres behind the plan (negative: ahead) back onto
/// it over about 1/[`PACE_GAIN_PER_S`] seconds, on a leg planned at `leg_mps`: within
/// [max(0.5, leg/2), max(leg, `cap_mps`)] (see [`pace_cap_mps`]).
pub fn pace_speed(leg_mps: f64, lag_m: f64, cap_mps: f64) -> f64 {
    let lo = (0.5 * leg_mps).max(0.5);
    let hi = leg_mps.max(cap_mps).max(lo);
    (leg_mps + PACE_GAIN_PER_S * lag_m).clamp(lo, hi)
}

/// The fastest pace command: [`PACE_OVER_V_MAX`] × the mission's V_max (the vehicle flies
/// below the commanded speed: a command at V_max leaves it behind a plan at V_max), within
/// the autopilot's own cap for commanded speeds (PX4: 0.9 × MPC_XY_VEL_MAX, as the leg
/// timing), and within the command in force + (V_max − the ground speed): a vehicle that
/// flies at most the commanded speed is never driven past V_max (one that flies faster is
/// slowed back to it), without a switch between bounds that would make the pace oscillate.
pub fn pace_cap_mps(
    v_max_mps: f64,
    autopilot_cap_mps: f64,
    in_force_mps: f64,
    ground_speed_mps: f64,
) -> f64 {
    (PACE_OVER_V_MAX * v_max_mps)
        .min(autopilot_cap_mps)
        .min(in_force_mps + (v_max_mps - ground_speed_mps))
}

/// See [`pace_cap_mps`]: PX4 1.14 SIH holds 95–98 % of the commanded speed.
pub(crate) const PACE_OVER_V_MAX: f64 = 1.25;

/// Distance of `p` along the leg `a` → `b` (from `a`, metres; negative behind it) and the
/// leg's length.
pub fn along_leg(a: [f64; 2], b: [f64; 2], p: [f64; 2]) -> (f64, f64) {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l = dx.hypot(dy);
    if l <= 0.0 {
        return (0.0, 0.0);
    }
    (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l, l)
}

/// One leg as the pacer sees it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PacedLeg {
    /// Seq of the leg's end waypoint (MISSION_CURRENT while it is flown).
    pub seq: u16,
    pub from: [f64; 2],
    pub to: [f64; 2],
    /// The leg's DO_CHANGE_SPEED, m/s.
    pub speed_mps: f64,
    /// Plan time the plan reaches `to`, seconds.
    pub arrival_s: f64,
}

/// What bounds a pace command (see [`pace_cap_mps`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PaceLimits {
    pub v_max_mps: f64,
    pub autopilot_cap_mps: f64,
    pub ground_speed_mps: f64,
}

/// The pacer's state over a flight.
#[derive(Default)]
pub(crate) struct Pacer {
    /// The last speed in force: (leg seq, m/s, when sent).
    last: Option<(u16, f64, Option<Instant>)>,
    task: Option<JoinHandle<Result<(), CommandError>>>,
    pub(crate) sent: u32,
    failures: u32,
    pub(crate) off: Option<String>,
}

impl Pacer {
    /// One control tick: plan time `tau`, the plan's and the vehicle's positions, the leg
    /// being flown. Sends at most one command (as a task, bounded by the link's command
    /// timeout and retries).
    pub(crate) fn tick(
        &mut self,
        link: &Link,
        tau: f64,
        leg: PacedLeg,
        plan_pos: [f64; 2],
        vehicle_pos: [f64; 2],
        limits: PaceLimits,
    ) {
        if self.off.is_some() || !self.collect() {
            return;
        }
        let (s_plan, l) = along_leg(leg.from, leg.to, plan_pos);
        let (s_veh, _) = along_leg(leg.from, leg.to, vehicle_pos);
        if l <= 0.0 || tau < 0.0 || leg.arrival_s - tau < PACE_MIN_LEFT_S || s_veh < 0.0 {
            return;
        }
        // Beyond the leg's end the plan is on the next leg: count only this one.
        let lag = s_plan.min(l) - s_veh;
        let (in_force, since) = match self.last {
            Some((seq, v0, at)) if seq == leg.seq => (v0, at),
            // A new leg: its DO_CHANGE_SPEED item is in force.
            _ => (leg.speed_mps, None),
        };
        let cap = pace_cap_mps(
            limits.v_max_mps,
            limits.autopilot_cap_mps,
            in_force,
            limits.ground_speed_mps,
        );
        let v = pace_speed(leg.speed_mps, lag, cap);
        self.last = Some((leg.seq, in_force, since));
        if (v - in_force).abs() <= PACE_DEADBAND_MPS
            || since.is_some_and(|t| t.elapsed() < PACE_PERIOD)
        {
            return;
        }
        tracing::debug!(
            seq = leg.seq,
            lag_m = lag,
            speed_mps = v,
            "pace: DO_CHANGE_SPEED"
        );
        let link = link.clone();
        let params = [1.0, v as f32, -1.0, 0.0, 0.0, 0.0, 0.0];
        self.task = Some(tokio::spawn(async move {
            guided::command_accepted(
                &link,
                "pace (DO_CHANGE_SPEED)",
                (MavCmd::MAV_CMD_DO_CHANGE_SPEED, params),
            )
            .await
        }));
        self.last = Some((leg.seq, v, Some(Instant::now())));
        self.sent += 1;
    }

    /// Whether no command is in flight (collecting the last one's result).
    fn collect(&mut self) -> bool {
        if self.task.as_ref().is_some_and(|t| !t.is_finished()) {
            return false;
        }
        let Some(t) = self.task.take() else {
            return true;
        };
        match futures_now(t) {
            Some(Ok(())) => {}
            Some(Err(CommandError::Refused { result, .. })) => {
                let why = format!("DO_CHANGE_SPEED refused ({result:?})");
                tracing::warn!(%why, "pacing off for this flight");
                self.off = Some(why);
            }
            Some(Err(e)) => {
                self.failures += 1;
                tracing::warn!(error = %e, failures = self.failures, "pace command failed");
                if self.failures >= PACE_MAX_FAILURES {
                    self.off = Some(format!("{} pace commands unanswered", self.failures));
                    tracing::warn!("pacing off for this flight");
                }
            }
            None => {}
        }
        true
    }

    /// A new mission is in force (its legs and seqs are new).
    pub(crate) fn reset(&mut self) {
        self.last = None;
    }

    /// Stops a command in flight (authority lost, the flight ends).
    pub(crate) fn stop(&mut self) {
        if let Some(t) = self.task.take() {
            t.abort();
        }
    }
}

/// The result of a finished task, without waiting.
fn futures_now<T>(t: JoinHandle<T>) -> Option<T> {
    use std::future::Future;
    use std::pin::pin;
    use std::task::{Context, Poll, Waker};
    let mut t = pin!(t);
    match t.as_mut().poll(&mut Context::from_waker(Waker::noop())) {
        Poll::Ready(Ok(v)) => Some(v),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pace_speeds_up_behind_and_slows_ahead_within_bounds() {
        // 4 m behind on a 7.4 m/s leg: +1 m/s, up to the cap.
        assert!((pace_speed(7.4, 4.0, 7.5) - 7.5).abs() < 1e-9, "capped");
        assert!((pace_speed(7.0, 4.0, 10.0) - 8.0).abs() < 1e-9);
        // 2 m ahead: 0.5 m/s slower.
        assert!((pace_speed(7.0, -2.0, 10.0) - 6.5).abs() < 1e-9);
        // Far ahead: never below half the leg's speed.
        assert!((pace_speed(7.0, -100.0, 10.0) - 3.5).abs() < 1e-9);
        // A leg planned above the cap (the model's catch-up) keeps its own speed as the cap.
        assert!((pace_speed(8.5, 10.0, 7.5) - 8.5).abs() < 1e-9);
        // Slow legs: at least 0.5 m/s.
        assert!((pace_speed(0.6, -10.0, 7.5) - 0.5).abs() < 1e-9);
    }

    #[test]
    fn the_cap_is_a_quarter_above_v_max_within_the_autopilots() {
        // Accelerating from rest: 1.25 V_max, within the autopilot's cap.
        assert!((pace_cap_mps(7.5, 10.8, 8.5, 0.0) - 9.375).abs() < 1e-9);
        assert!((pace_cap_mps(10.0, 10.8, 8.0, 2.0) - 10.8).abs() < 1e-9);
        // At V_max under 8.8 m/s in force (a vehicle at 85 %): no higher.
        assert!((pace_cap_mps(7.5, 10.8, 8.8, 7.5) - 8.8).abs() < 1e-9);
        // Past V_max (a tailwind, or a vehicle that holds its speed): slowed back.
        assert!((pace_cap_mps(7.5, 10.8, 8.5, 8.0) - 8.0).abs() < 1e-9);
    }

    #[test]
    fn along_the_leg() {
        let (s, l) = along_leg([0.0, 0.0], [10.0, 0.0], [4.0, 3.0]);
        assert!((s - 4.0).abs() < 1e-12 && (l - 10.0).abs() < 1e-12);
        let (s, _) = along_leg([0.0, 0.0], [0.0, 10.0], [1.0, -2.0]);
        assert!((s + 2.0).abs() < 1e-12);
        assert_eq!(along_leg([1.0, 1.0], [1.0, 1.0], [5.0, 5.0]), (0.0, 0.0));
    }
}
