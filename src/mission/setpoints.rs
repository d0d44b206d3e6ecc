//! SET_POSITION_TARGET_LOCAL_NED streams sampled exactly from a plan.
//!
//! Each setpoint is the plan's exact state at its time ([`Plan::sample`]: constant
//! acceleration within a slot), so its speed lies between the two slot speeds and its
//! acceleration is the slot's: a plan within V_max/A_max gives a stream within them, and
//! `check_limits` proves it sample by sample. Positions are NED relative to S plus the
//! caller's offset of S from the vehicle's LOCAL_NED origin (the EKF origin; the mock uses
//! home); the flight height is constant, so the vertical velocity and acceleration are 0.
//! The MAVLink message itself is built by the protocol layer (`mavlink::guided::setpoint`).

use crate::mission::geo::LocalFrame;
use crate::trajectory::Plan;

/// Relative slack of the V_max / A_max checks.
pub(crate) const LIMIT_SLACK: f64 = 1e-6;

/// One setpoint: plan time and the NED state in the vehicle's LOCAL_NED frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    pub t_s: f64,
    pub pos_ned: [f64; 3],
    pub vel_ned: [f64; 3],
    pub acc_ned: [f64; 3],
}

impl Setpoint {
    /// Horizontal speed, m/s.
    pub fn speed_mps(&self) -> f64 {
        self.vel_ned[0]
            .hypot(self.vel_ned[1])
            .hypot(self.vel_ned[2])
    }

    /// Acceleration magnitude, m/s².
    pub(crate) fn accel_mps2(&self) -> f64 {
        self.acc_ned[0]
            .hypot(self.acc_ned[1])
            .hypot(self.acc_ned[2])
    }
}

/// The plan's exact state at `t_s` (clamped to the plan's span) as a setpoint; `offset_ned`
/// is S's position in the vehicle's LOCAL_NED frame. The plan must have slots (planner
/// output always does; [`setpoints`] returns an empty stream for an empty plan).
pub(crate) fn setpoint_at(
    plan: &Plan,
    frame: &LocalFrame,
    t_s: f64,
    offset_ned: [f64; 3],
) -> Setpoint {
    let k = plan.sample(t_s);
    let p = frame.local_to_ned([k.pos[0], k.pos[1], frame.altitude_m]);
    // `+ 0.0` turns the -0.0 of a negated zero into 0.0 (clean CSVs).
    let clean = |v: [f64; 3]| v.map(|x| x + 0.0);
    Setpoint {
        t_s: k.t_s,
        pos_ned: clean([
            p[0] + offset_ned[0],
            p[1] + offset_ned[1],
            p[2] + offset_ned[2],
        ]),
        vel_ned: clean(frame.vec_to_ned([k.vel[0], k.vel[1], 0.0])),
        acc_ned: clean(frame.vec_to_ned([k.acc[0], k.acc[1], 0.0])),
    }
}

/// The acceleration to feed forward with a setpoint: the plan's, plus the drag the vehicle must
/// overcome at the plan's velocity, horizontally (f = a + k·v, k = drag / mass in 1/s; 0 when
/// the airframe's drag is unknown). PX4's position controller models no drag: without this
/// term its velocity integrator carries the drag, and the vehicle lags the plan (PX4 SIH:
/// k = SIH_KDV / SIH_MASS = 1 /s; measured 1.02 / 3.55 m mean / max without, 0.53 / 1.04 m with).
pub(crate) fn feed_forward_accel(
    acc_ned: [f64; 3],
    vel_ned: [f64; 3],
    drag_per_s: f64,
) -> [f64; 3] {
    let k = if drag_per_s.is_finite() && drag_per_s > 0.0 {
        drag_per_s
    } else {
        0.0
    };
    [
        acc_ned[0] + k * vel_ned[0],
        acc_ned[1] + k * vel_ned[1],
        acc_ned[2],
    ]
}

/// Setpoint times from `from_s` to the plan's end at `hz` (k/hz steps, no accumulated drift).
pub(crate) fn setpoint_times(plan: &Plan, from_s: f64, hz: f64) -> impl Iterator<Item = f64> {
    let end = plan.end_time_s();
    let start = from_s.max(plan.slots.first().map_or(0.0, |s| s.t_s));
    let n = if hz > 0.0 && end >= start {
        ((end - start) * hz + 1e-9).floor() as usize + 1
    } else {
        0
    };
    (0..n).map(move |k| start + k as f64 / hz)
}

/// The whole stream from `from_s` to the plan's end at `hz`.
pub fn setpoints(plan: &Plan, from_s: f64, hz: f64, offset_ned: [f64; 3]) -> Vec<Setpoint> {
    if plan.slots.is_empty() {
        return Vec::new();
    }
    let frame = LocalFrame::from_mission(&plan.parameters);
    setpoint_times(plan, from_s, hz)
        .map(|t| setpoint_at(plan, &frame, t, offset_ned))
        .collect()
}

/// A speed or acceleration above the vehicle's limit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LimitError {
    #[error("slot {slot} (t = {t_s} s): speed {value_mps} m/s exceeds vehicle.v_max_mps = {limit_mps} m/s")]
    Speed {
        slot: usize,
        t_s: f64,
        value_mps: f64,
        limit_mps: f64,
    },
    #[error("slot {slot} (t = {t_s} s): acceleration {value_mps2} m/s² exceeds vehicle.a_max_mps2 = {limit_mps2} m/s²")]
    Accel {
        slot: usize,
        t_s: f64,
        value_mps2: f64,
        limit_mps2: f64,
    },
}

/// The largest speed and acceleration found, with their times.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LimitsUsed {
    pub max_speed_mps: f64,
    pub(crate) max_speed_t_s: f64,
    pub(crate) max_accel_mps2: f64,
    pub(crate) max_accel_t_s: f64,
}

/// `value <= limit` within the relative slack; false for NaN.
fn within(value: f64, limit: f64) -> bool {
    value <= limit * (1.0 + LIMIT_SLACK)
}

fn slot_of(plan: &Plan, t_s: f64) -> usize {
    let first = plan.slots.first().map_or(0.0, |s| s.t_s);
    let i = ((t_s - first) / plan.slot_s()).floor().max(0.0) as usize;
    plan.slots
        .get(i.min(plan.slots.len().saturating_sub(1)))
        .map_or(0, |s| s.n)
}

/// Checks every setpoint against V_max / A_max (relative slack [`LIMIT_SLACK`]); the error
/// names the slot and the value.
pub(crate) fn check_limits(plan: &Plan, stream: &[Setpoint]) -> Result<LimitsUsed, LimitError> {
    check_samples(
        plan,
        stream
            .iter()
            .map(|s| (slot_of(plan, s.t_s), s.t_s, s.speed_mps(), s.accel_mps2())),
    )
}

/// Checks the plan's own slots (speed at each slot, acceleration applied from it) against
/// V_max / A_max. Within a slot the speed is linear in time, so this bounds the whole path.
pub(crate) fn check_plan_limits(plan: &Plan) -> Result<LimitsUsed, LimitError> {
    let last = plan.slots.len().saturating_sub(1);
    check_samples(
        plan,
        plan.slots.iter().enumerate().map(|(i, s)| {
            // The last slot's acceleration is never applied.
            let a = if i == last {
                0.0
            } else {
                s.ax_mps2.hypot(s.ay_mps2)
            };
            (s.n, s.t_s, s.vx_mps.hypot(s.vy_mps), a)
        }),
    )
}

/// The shared check behind [`check_limits`] and [`check_plan_limits`]: samples of
/// (slot, t, speed, acceleration) against the plan's V_max / A_max, recording the largest used.
fn check_samples(
    plan: &Plan,
    samples: impl Iterator<Item = (usize, f64, f64, f64)>,
) -> Result<LimitsUsed, LimitError> {
    let vmax = plan.parameters.vehicle.v_max_mps;
    let amax = plan.parameters.vehicle.a_max_mps2;
    let mut used = LimitsUsed::default();
    for (slot, t_s, v, a) in samples {
        if !within(v, vmax) {
            return Err(LimitError::Speed {
                slot,
                t_s,
                value_mps: v,
                limit_mps: vmax,
            });
        }
        if !within(a, amax) {
            return Err(LimitError::Accel {
                slot,
                t_s,
                value_mps2: a,
                limit_mps2: amax,
            });
        }
        if v > used.max_speed_mps {
            used.max_speed_mps = v;
            used.max_speed_t_s = t_s;
        }
        if a > used.max_accel_mps2 {
            used.max_accel_mps2 = a;
            used.max_accel_t_s = t_s;
        }
    }
    Ok(used)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Mission;
    use crate::mission::synthetic::{plan_from_accelerations, transfer_accelerations};

    fn mission() -> Mission {
        Mission::from_toml_str(
            r#"
name = "t"
[site]
source = { lat_deg = 45.695, lon_deg = -118.841, alt_m = 450.0 }
destination = { distance_m = 2000.0, bearing_deg = 90.0 }
[planner]
scheme = "static"
"#,
        )
        .unwrap()
    }

    #[test]
    fn stream_rate_span_and_exact_states() {
        let m = mission();
        let acc = transfer_accelerations(1800.0, 50.0, 5.0, 1.0, 100, 3);
        let plan = plan_from_accelerations(&m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc);
        let s = setpoints(&plan, 0.0, 10.0, [1.0, 2.0, 3.0]);
        assert_eq!(s.len(), 1001);
        assert!((s[1].t_s - 0.1).abs() < 1e-12 && (s[1000].t_s - 100.0).abs() < 1e-9);
        // Bearing 90: x is east. Height 100 m above S: down = -100 + offset.
        let k = plan.sample(12.3);
        let sp = setpoint_at(&plan, &LocalFrame::from_mission(&m), 12.3, [1.0, 2.0, 3.0]);
        assert!((sp.pos_ned[1] - (k.pos[0] + 2.0)).abs() < 1e-9);
        assert!((sp.pos_ned[0] - (k.pos[1] + 1.0)).abs() < 1e-9);
        assert!((sp.pos_ned[2] - (-100.0 + 3.0)).abs() < 1e-9);
        assert!((sp.vel_ned[1] - k.vel[0]).abs() < 1e-12);
        let used = check_limits(&plan, &s).unwrap();
        assert!(used.max_speed_mps > 40.0 && used.max_speed_mps <= 50.0 + 1e-9);
        assert!(used.max_accel_mps2 > 4.0 && used.max_accel_mps2 <= 5.0 + 1e-9);
        // A re-plan stream starts where asked.
        let r = setpoints(&plan, 42.05, 10.0, [0.0; 3]);
        assert!((r[0].t_s - 42.05).abs() < 1e-12);
        assert_eq!(r.len(), 580);
    }

    #[test]
    fn limit_violation_names_slot_and_value() {
        let m = mission();
        let mut acc = vec![[0.0, 0.0]; 20];
        acc[7] = [5.2, 0.0]; // 4 % over A_max at slot 7
        let plan = plan_from_accelerations(&m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc);
        let e = check_limits(&plan, &setpoints(&plan, 0.0, 10.0, [0.0; 3])).unwrap_err();
        assert!(matches!(e, LimitError::Accel { slot: 7, .. }), "{e}");
        assert!(
            e.to_string().contains("5.2") && e.to_string().contains("slot 7"),
            "{e}"
        );
        let e = check_plan_limits(&plan).unwrap_err();
        assert!(matches!(e, LimitError::Accel { slot: 7, .. }), "{e}");

        let plan = plan_from_accelerations(&m, 0.0, [0.0, 0.0], [50.1, 0.0], &acc[..3]);
        let e = check_plan_limits(&plan).unwrap_err();
        assert!(matches!(e, LimitError::Speed { slot: 0, .. }), "{e}");
        // Within the 1e-6 relative slack: accepted.
        let plan =
            plan_from_accelerations(&m, 0.0, [0.0, 0.0], [50.0 * (1.0 + 5e-7), 0.0], &acc[..3]);
        assert!(check_plan_limits(&plan).is_ok());
    }

    #[test]
    fn drag_feed_forward_adds_k_times_velocity_horizontally() {
        let f = feed_forward_accel([0.5, -0.5, 0.1], [10.0, 2.0, -1.0], 1.0);
        assert_eq!(f, [10.5, 1.5, 0.1]);
        // Unknown or bad drag: the plan's acceleration unchanged.
        for k in [0.0, -1.0, f64::NAN] {
            assert_eq!(
                feed_forward_accel([0.5, -0.5, 0.1], [10.0, 2.0, -1.0], k),
                [0.5, -0.5, 0.1]
            );
        }
    }
}
