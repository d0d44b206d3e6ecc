//! Guided mode's setpoint source: the plan (and a pending plan from its switch time), the
//! brake after the plan's end, holds; and the stop of the stream with a hold mode where the
//! daemon may command one.

use super::flight::Flight;
use super::replan::ActivePlan;
use super::status::Outcome;
use super::RunMode;
use crate::mavlink::guided::{self, SetpointNed, SetpointSource};
use crate::mission::geo::LocalFrame;
use crate::mission::setpoints::feed_forward_accel;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;

/// Longest brake after the plan's end that the stop waits for.
const MAX_BRAKE_WAIT: Duration = Duration::from_secs(30);

/// The commanded setpoint at mission time `tau` for a plan (NED relative to the vehicle's
/// LOCAL_NED origin). After the plan's end: brake at A_max along the final velocity, then hold
/// (no jump in commanded position or velocity, acceleration within A_max).
pub(super) fn plan_setpoint(
    plan: &ActivePlan,
    frame: &LocalFrame,
    origin: [f64; 3],
    a_max: f64,
    drag_per_s: f64,
    tau: f64,
) -> SetpointNed {
    // S in the vehicle's LOCAL_NED frame is minus the origin's position relative to S.
    let offset = [-origin[0], -origin[1], -origin[2]];
    let end = plan.end_s();
    if tau <= end {
        let sp = crate::mission::setpoints::setpoint_at(&plan.plan, frame, tau - plan.t0_s, offset);
        return SetpointNed {
            pos: sp.pos_ned,
            vel: sp.vel_ned,
            acc: feed_forward_accel(sp.acc_ned, sp.vel_ned, drag_per_s),
        };
    }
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
    let vel = [u[0] * vs, u[1] * vs, 0.0];
    SetpointNed {
        pos,
        vel,
        acc: feed_forward_accel([-u[0] * a_max, -u[1] * a_max, 0.0], vel, drag_per_s),
    }
}

pub(super) fn hold_source(pos: [f64; 3]) -> SetpointSource {
    Arc::new(move |_t: f64| SetpointNed::hold(pos))
}

impl Flight {
    /// The airframe's linear drag per unit mass fed forward with the guided stream's
    /// acceleration, 1/s: PX4 SIH's SIH_KDV / SIH_MASS from the vehicle limits read after
    /// connect (1 /s on PX4 1.14's sihsim_quadx: without it PX4's position controller, which
    /// models no drag, lags the plan); 0 elsewhere and with `--vehicle-limits ignore`.
    fn drag_per_s(&self) -> f64 {
        self.checks.limits.as_ref().map_or(0.0, |l| l.drag_per_s)
    }

    /// Seconds the braking after the active plan's end takes.
    fn brake_time_s(&self) -> f64 {
        let k = self.active.sample(self.active.end_s());
        let a = self.cfg.mission.vehicle.a_max_mps2;
        k.vel[0].hypot(k.vel[1]) / a
    }

    /// A stream source following `old` until `new.t0`, then `new`.
    pub(super) fn follow_source(
        &self,
        old: Arc<ActivePlan>,
        new: Option<Arc<ActivePlan>>,
    ) -> SetpointSource {
        let frame = self.frame;
        let origin = self.origin_ned;
        let a_max = self.cfg.mission.vehicle.a_max_mps2;
        let drag = self.drag_per_s();
        let shift = self
            .epoch
            .map_or(0.0, |e| (e - self.stream_epoch).as_secs_f64());
        Arc::new(move |t: f64| {
            let tau = t - shift;
            let p = match &new {
                Some(n) if tau >= n.t0_s => n,
                _ => &old,
            };
            plan_setpoint(p, &frame, origin, a_max, drag, tau)
        })
    }

    /// The active plan's setpoint at its start (mission time 0), in the vehicle's LOCAL_NED frame.
    pub(super) fn plan_start_setpoint(&self) -> SetpointNed {
        plan_setpoint(
            &self.active,
            &self.frame,
            self.origin_ned,
            self.cfg.mission.vehicle.a_max_mps2,
            self.drag_per_s(),
            0.0,
        )
    }

    /// The measured position in the vehicle's LOCAL_NED frame.
    pub(super) fn measured_ned(&self) -> Option<[f64; 3]> {
        self.measured.map(|m| {
            let p = self.frame.local_to_ned(m.pos);
            [
                p[0] - self.origin_ned[0],
                p[1] - self.origin_ned[1],
                p[2] - self.origin_ned[2],
            ]
        })
    }

    /// Starts the setpoint stream task with `source`.
    pub(super) fn start_stream(&mut self, source: SetpointSource) {
        if let Some(t) = self.stream_task.take() {
            t.abort();
        }
        let (tx, rx) = watch::channel(source);
        self.stream_epoch = self.clock.now();
        let clock = self.clock.clone();
        self.stream_task = Some(tokio::spawn(guided::stream_setpoints(
            self.link.clone(),
            self.cfg.mission.mission.setpoint_hz,
            self.stream_epoch,
            Arc::new(move || clock.now()),
            rx,
            self.stream_stats.clone(),
        )));
        self.stream = Some(tx);
        tracing::info!(
            hz = self.cfg.mission.mission.setpoint_hz,
            "setpoint stream started"
        );
    }

    pub(super) fn set_source(&self, s: SetpointSource) {
        if let Some(tx) = &self.stream {
            let _ = tx.send(s);
        }
    }

    /// The stop. Only with authority: guided mode, at the horizon's end the stream brakes
    /// along the plan's final velocity (no jump), on a signal or a fault it holds where the
    /// vehicle is; then a hold mode
    /// (ArduCopter BRAKE, else LOITER; PX4 AUTO.LOITER) — in mission mode only on a signal or
    /// fault (at the horizon's end the mission's last waypoint holds). Without authority
    /// nothing is sent.
    pub(super) async fn stop_with_hold(&mut self, outcome: Outcome) {
        let guided = self.cfg.mode == RunMode::Guided;
        self.pacer.stop();
        if !self.may_command() || self.holding {
            return;
        }
        if guided && self.stream.is_some() {
            if outcome == Outcome::HorizonEnd {
                let t = Duration::from_secs_f64(self.brake_time_s()).min(MAX_BRAKE_WAIT);
                tokio::time::sleep(t + Duration::from_millis(500)).await;
            } else if let Some(p) = self.measured_ned() {
                self.set_source(hold_source(p));
            }
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
        // A hold mode at the end while authority is held (taken with --arm, or handed by the
        // pilot): a PX4 in OFFBOARD without a stream would otherwise fall to its failsafe
        // (seen on PX4 1.14 SITL: it descended). After a takeover nothing is sent.
        let hold_mode = self.may_command()
            && self.last_hb.is_some_and(|h| h.armed)
            && (guided || outcome != Outcome::HorizonEnd);
        if hold_mode {
            match guided::hold(&self.link, self.fw).await {
                Ok(m) => {
                    self.authority.took(m);
                    tracing::info!(mode = ?m, "hold commanded");
                }
                Err(e) if guided => {
                    tracing::error!(error = %e, "hold mode refused; streaming a zero-velocity hold for 3 s more");
                    tokio::time::sleep(Duration::from_secs(3)).await;
                }
                Err(e) => tracing::error!(error = %e, "hold mode refused"),
            }
        } else if guided && self.stream.is_some() {
            tracing::info!("stream stopped without a mode command (no --arm): the vehicle's own GUIDED/OFFBOARD timeout behaviour follows");
        }
        if let Some(t) = self.stream_task.take() {
            t.abort();
        }
        self.stream = None;
    }
}

#[cfg(test)]
mod tests {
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
        let at = |tau| plan_setpoint(&p, &frame, origin, a_max, 0.0, tau);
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

    #[test]
    fn the_stream_feeds_the_drag_forward_at_the_plans_velocity() {
        let m = mission();
        let frame = LocalFrame::from_mission(&m);
        let p = ActivePlan::new(line_plan(&m, 10, 10.0), 0.0, 0);
        let origin = [0.0; 3];
        for tau in [3.0, 9.5, 11.0] {
            let plain = plan_setpoint(&p, &frame, origin, 2.0, 0.0, tau);
            let fed = plan_setpoint(&p, &frame, origin, 2.0, 1.0, tau);
            assert_eq!(plain.pos, fed.pos);
            assert_eq!(plain.vel, fed.vel);
            for k in 0..2 {
                assert!(
                    (fed.acc[k] - (plain.acc[k] + plain.vel[k])).abs() < 1e-12,
                    "{tau}: {plain:?} {fed:?}"
                );
            }
            assert_eq!(fed.acc[2], plain.acc[2]);
        }
        // Cruising east at 10 m/s: 10 m/s² of drag to overcome.
        let c = plan_setpoint(&p, &frame, origin, 2.0, 1.0, 3.0);
        assert!((c.acc[1] - 10.0).abs() < 1e-6, "{c:?}");
    }
}
