//! Legs timed with the autopilot's own kinematics ([`crate::mission::legs`]): the path
//! simplified in space, cut into legs of at most [`MAX_KINEMATIC_LEG_S`], each leg's
//! DO_CHANGE_SPEED chosen so that the modelled vehicle passes its end when the plan does.

use super::{dist, MissionOptions, RawWaypoint, Sample, WaypointError, SUBSAMPLES};
use crate::autopilot::Autopilot;
use crate::mission::geo::LocalFrame;
use crate::mission::legs::{self, AcKinematics, Leg, Px4Kinematics, Px4State};
use crate::trajectory::Plan;

/// Longest leg (plan time) of a mission timed with the autopilot's kinematics: each
/// DO_CHANGE_SPEED corrects the modelled vehicle's timing, so straight runs are cut into
/// legs this long (a last leg up to 1.5 times).
pub(crate) const MAX_KINEMATIC_LEG_S: f64 = 12.0;

/// Slowest commanded speed of a kinematically timed leg, m/s.
const MIN_COMMAND_MPS: f64 = 0.5;

/// Legs for a kinematically timed mission: the path simplified in space (every sample within
/// half the tolerance of its leg's segment), legs at most [`MAX_KINEMATIC_LEG_S`] long, a
/// hold wherever the plan hovers (as [`simplify`]); speeds are set by [`time_px4_legs`].
pub(super) fn spatial_legs(
    plan: &Plan,
    opts: &MissionOptions,
    samples: &[Sample],
) -> Result<Vec<RawWaypoint>, WaypointError> {
    let tol = 0.5 * opts.tolerance_m;
    let hold_eps = (0.5 * opts.tolerance_m).min(0.5);
    let step = SUBSAMPLES + 1;
    let n_keys = (samples.len() - 1) / step + 1;
    let key = |k: usize| &samples[k * step];
    let k0 = key(0);
    let end_t = key(n_keys - 1).t;
    let whole_seconds = opts.autopilot == Autopilot::Ardupilot;
    let quantize = |h: f64| {
        if whole_seconds {
            (h + 1e-6).floor().max(0.0)
        } else {
            h
        }
    };
    let mut out = vec![RawWaypoint::start(plan, k0)];
    // Whether the plan hovers at key `k` over the next slot.
    let hovers_from = |k: usize, w: [f64; 2]| {
        k + 1 < n_keys
            && samples[k * step + 1..=(k + 1) * step]
                .iter()
                .all(|s| dist(s.p, w) < hold_eps)
    };
    let mut cur = 0usize;
    while cur + 1 < n_keys {
        let w = out.last().map(|r| r.p).unwrap_or(k0.p);
        let mut hold_end = cur;
        while hovers_from(hold_end, w) {
            hold_end += 1;
        }
        if hold_end > cur {
            if let Some(last) = out.last_mut() {
                last.hold = quantize(key(hold_end).t - last.arrival);
            }
            cur = hold_end;
            continue;
        }
        let t_dep = key(cur).t;
        let mut best = cur + 1;
        for j in cur + 1..n_keys {
            let e = key(j).p;
            let within = samples[cur * step..=j * step]
                .iter()
                .all(|s| segment_distance(s.p, w, e) <= tol);
            let short = key(j).t - t_dep <= MAX_KINEMATIC_LEG_S + 1e-9
                || end_t - t_dep <= 1.5 * MAX_KINEMATIC_LEG_S + 1e-9;
            if !(within && short) {
                break;
            }
            best = j;
            if hovers_from(j, e) {
                break;
            }
        }
        let kj = key(best);
        out.push(RawWaypoint {
            arrival: kj.t,
            hold: 0.0,
            p: kj.p,
            speed: 0.0,
            slot: Some(kj.slot),
        });
        cur = best;
    }
    Ok(out)
}

/// Distance from `p` to the segment a–b.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let l2 = dx * dx + dy * dy;
    let f = if l2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist(p, [a[0] + f * dx, a[1] + f * dy])
}

/// The model's legs between consecutive waypoints of `raw`.
fn model_legs(raw: &[RawWaypoint]) -> Vec<Leg> {
    (1..raw.len())
        .map(|i| {
            let (a, b) = (raw[i - 1].p, raw[i].p);
            let turn_alpha = match raw.get(i + 1) {
                Some(c) => {
                    angle_between([a[0] - b[0], a[1] - b[1]], [c.p[0] - b[0], c.p[1] - b[1]])
                }
                None => std::f64::consts::PI,
            };
            Leg {
                length_m: dist(a, b),
                speed_mps: 0.0,
                hold_s: raw[i].hold,
                turn_alpha,
            }
        })
        .collect()
}

/// Sets the commanded speeds of `raw` with PX4's kinematics ([`legs::time_legs`]): each leg
/// timed so that the modelled vehicle passes its end waypoint (within NAV_ACC_RAD) when the
/// plan passes that point. Returns the plan time of the model's time 0, the modelled flight
/// and the clock delay ([`clock_delay`]).
pub(super) fn time_px4_legs(
    plan: &Plan,
    opts: &MissionOptions,
    k: &Px4Kinematics,
    samples: &[Sample],
    raw: &mut [RawWaypoint],
) -> (f64, Vec<(f64, usize, f64)>, f64) {
    let mut legs = model_legs(raw);
    // The model's clock starts when the vehicle leaves the start waypoint: after the start
    // lag of a mission that takes off, after the start waypoint's hold.
    let lag = if opts.takeoff { k.start_lag_s } else { 0.0 };
    let base = opts.start_s + lag + raw.first().map_or(0.0, |r| r.hold);
    let v0 = match (raw.first(), raw.get(1)) {
        (Some(a), Some(b)) if !opts.takeoff && a.hold <= 0.0 => {
            let st = plan.sample(opts.start_s);
            let (dx, dy) = (b.p[0] - a.p[0], b.p[1] - a.p[1]);
            let l = dx.hypot(dy);
            if l > 0.0 {
                ((st.vel[0] * dx + st.vel[1] * dy) / l).max(0.0)
            } else {
                0.0
            }
        }
        _ => 0.0,
    };
    let start = Px4State::start(0.0, v0, k);
    let delay = if opts.takeoff {
        // The first CLOCK_DELAY_LEGS legs' error, timed with one leg more (the model's last
        // leg brakes to its end).
        let n = legs.len().min(CLOCK_DELAY_LEGS);
        let timed = (legs.len()).min(CLOCK_DELAY_LEGS + 1);
        clock_delay(|d| {
            let mut first = legs[..timed].to_vec();
            let windows = leg_windows(samples, raw, k.accept_radius_m, base - d, timed);
            legs::time_legs(k, &mut first, &windows, start, MIN_COMMAND_MPS);
            legs::px4_window_cost(k, &first[..n], &windows[..n], start)
        })
    } else {
        0.0
    };
    let t0 = base - delay;
    let windows = leg_windows(samples, raw, k.accept_radius_m, t0, legs.len());
    legs::time_legs(k, &mut legs, &windows, start, MIN_COMMAND_MPS);
    for (r, l) in raw.iter_mut().skip(1).zip(&legs) {
        r.speed = l.speed_mps;
    }
    let until = samples.last().map_or(0.0, |s| s.t) - t0 + 10.0;
    (t0, legs::px4_predict(k, &legs, start, until), delay)
}

/// Legs whose error chooses the clock delay.
const CLOCK_DELAY_LEGS: usize = 2;
/// Longest clock delay, seconds.
pub(crate) const MAX_CLOCK_DELAY_S: f64 = 3.0;

/// The clock delay of a mission that takes off: how long after the daemon sees the vehicle
/// start (PX4: MISSION_CURRENT at the start waypoint; ArduPilot: past it) the plan's clock
/// starts, in [0, [`MAX_CLOCK_DELAY_S`]], minimising `first_legs_cost(delay)` (the modelled
/// vehicle's squared error over the first legs). The plan sets off from rest at A_max, the
/// autopilot jerk-limited and a moment later: without a delay the vehicle starts behind the
/// plan and the first legs cannot make it up (PX4 1.14 SIH, `daemon-short-px4`: 7.5 m behind
/// 5 s after the start, in the model and on the vehicle).
fn clock_delay(first_legs_cost: impl FnMut(f64) -> f64) -> f64 {
    legs::golden_section_min(first_legs_cost, 0.0, MAX_CLOCK_DELAY_S, 24)
}

/// Plan time at which the plan passes the point `radius` before `b` on the leg a → b (its
/// projection onto the leg); `b`'s arrival if the leg is shorter than `radius`.
fn pass_time(samples: &[Sample], a: &RawWaypoint, b: &RawWaypoint, radius: f64) -> f64 {
    let (dx, dy) = (b.p[0] - a.p[0], b.p[1] - a.p[1]);
    let l = dx.hypot(dy);
    let x = l - radius;
    if x <= 0.0 {
        return b.arrival;
    }
    let proj = |p: [f64; 2]| ((p[0] - a.p[0]) * dx + (p[1] - a.p[1]) * dy) / l;
    let from = a.arrival + a.hold;
    let mut prev: Option<(f64, f64)> = None;
    for s in samples
        .iter()
        .filter(|s| s.t >= from - 1e-9 && s.t <= b.arrival + 1e-9)
    {
        let q = proj(s.p);
        if q >= x {
            return match prev {
                Some((t0, q0)) if q > q0 => t0 + (x - q0) / (q - q0) * (s.t - t0),
                _ => s.t,
            };
        }
        prev = Some((s.t, q));
    }
    b.arrival
}

/// Where the modelled flight puts the vehicle at model time `t` (local x, y).
pub(super) fn predicted_position(
    pred: &[(f64, usize, f64)],
    raw: &[RawWaypoint],
    t: f64,
) -> [f64; 2] {
    let first = raw.first().map_or([0.0, 0.0], |r| r.p);
    if t <= 0.0 || pred.is_empty() || raw.len() < 2 {
        return first;
    }
    let i = ((t / legs::DT).round() as usize).min(pred.len() - 1);
    let (_, leg, s) = pred[i];
    let (a, b) = (raw[leg].p, raw[leg + 1].p);
    let l = dist(a, b);
    let f = if l > 0.0 {
        (s / l).clamp(-1.0, 1.0)
    } else {
        1.0
    };
    [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])]
}

/// Sets the commanded speeds of `raw` with ArduCopter's kinematics ([`legs::arducopter`]):
/// each leg timed so that the modelled vehicle passes its end waypoint (within WPNAV_RADIUS)
/// when the plan passes that point. The model's time 0 is when the vehicle leaves the start
/// waypoint (MISSION_CURRENT moves on; the daemon starts the plan's clock there, the clock
/// delay later): at the plan's start, after the start waypoint's hold, less the clock delay
/// of a mission that takes off ([`clock_delay`] over the first legs). A mission that takes off
/// approaches the start waypoint from home at WPNAV_SPEED (the first leg blends in). Returns
/// the plan time of the model's time 0 (the first leg's S-curve starts), the modelled flight
/// and the clock delay from the start waypoint's completion (the model's delay less
/// [`AcKinematics::start_lead_s`] where that applies; negative: the plan's clock has run that
/// long when the daemon sees the waypoint complete).
pub(super) fn time_ac_legs(
    plan: &Plan,
    opts: &MissionOptions,
    k: &AcKinematics,
    samples: &[Sample],
    raw: &mut [RawWaypoint],
) -> (f64, Vec<(f64, usize, f64)>, f64) {
    let mut legs = model_legs(raw);
    let hold0 = raw.first().map_or(0.0, |r| r.hold);
    let base = opts.start_s + hold0;
    let approach = match (raw.first(), raw.get(1)) {
        (Some(a), next) if opts.takeoff && hold0 <= 0.0 => {
            let frame = LocalFrame::from_mission(&plan.parameters);
            let h = frame.geodetic_to_local(&opts.home);
            let u = [h[0] - a.p[0], h[1] - a.p[1]];
            let lu = u[0].hypot(u[1]);
            let alpha = match next {
                Some(b) => angle_between(u, [b.p[0] - a.p[0], b.p[1] - a.p[1]]),
                None => std::f64::consts::PI,
            };
            (lu, alpha)
        }
        _ => (0.0, std::f64::consts::PI),
    };
    // DO_CHANGE_SPEED is not bounded by WPNAV_SPEED: up to the plan's V_max when higher (the
    // vehicle-limit check refuses such a plan unless the limits are ignored).
    let cap = k.speed_mps.max(plan.parameters.vehicle.v_max_mps);
    let range = (MIN_COMMAND_MPS, cap);
    // A mission that takes off leaves the start waypoint from rest on a jerk-limited S-curve
    // (WPNAV_JERK 1 m/s³: a 6.5 s ramp to 10 m/s) while the plan sets off at A_max: the
    // plan's clock starts the clock delay later, as on PX4.
    let delay = if opts.takeoff {
        let n = legs.len().min(CLOCK_DELAY_LEGS);
        let timed = legs.len().min(CLOCK_DELAY_LEGS + 1);
        clock_delay(|d| {
            let mut first = legs[..timed].to_vec();
            let windows = leg_windows(samples, raw, k.radius_m, base - d, timed);
            legs::arducopter::ac_time_legs(k, &mut first, &windows, approach, range);
            legs::arducopter::ac_window_cost(k, &first[..n], &windows[..n], approach)
        })
    } else {
        0.0
    };
    let t0 = base - delay;
    let windows = leg_windows(samples, raw, k.radius_m, t0, raw.len());
    legs::arducopter::ac_time_legs(k, &mut legs, &windows, approach, range);
    for (r, l) in raw.iter_mut().skip(1).zip(&legs) {
        r.speed = l.speed_mps;
    }
    let until = samples.last().map_or(0.0, |s| s.t) - t0 + 10.0;
    // The daemon sees the start waypoint complete; after a takeoff at it (no hold, no
    // approach) the first leg's S-curve began `start_lead_s` before that.
    let lead = if opts.takeoff && hold0 <= 0.0 && approach.0 < 0.01 {
        k.start_lead_s
    } else {
        0.0
    };
    let pred = legs::arducopter::ac_predict(k, &legs, approach, until);
    (t0, pred, delay - lead)
}

/// The first `count` legs' windows: each from its departure to when the plan passes its end waypoint (within
/// `radius`), as (model time = plan time − `t0`, the plan's distance along the leg).
fn leg_windows(
    samples: &[Sample],
    raw: &[RawWaypoint],
    radius: f64,
    t0: f64,
    count: usize,
) -> Vec<Vec<(f64, f64)>> {
    (1..raw.len().min(count + 1))
        .map(|i| {
            let (a, b) = (&raw[i - 1], &raw[i]);
            let to = pass_time(samples, a, b, radius);
            let from = a.arrival + a.hold;
            let (dx, dy) = (b.p[0] - a.p[0], b.p[1] - a.p[1]);
            let l = dx.hypot(dy).max(1e-9);
            samples
                .iter()
                .filter(|s| s.t > from + 1e-9 && s.t <= to + 1e-9 && s.t > t0)
                .map(|s| {
                    let q = ((s.p[0] - a.p[0]) * dx + (s.p[1] - a.p[1]) * dy) / l;
                    (s.t - t0, q)
                })
                .collect()
        })
        .collect()
}

/// The angle between two horizontal vectors, radians in [0, π]; π (straight on) when either
/// is zero.
fn angle_between(u: [f64; 2], v: [f64; 2]) -> f64 {
    let (lu, lv) = (u[0].hypot(u[1]), v[0].hypot(v[1]));
    if lu > 0.0 && lv > 0.0 {
        ((u[0] * v[0] + u[1] * v[1]) / (lu * lv))
            .clamp(-1.0, 1.0)
            .acos()
    } else {
        std::f64::consts::PI
    }
}
