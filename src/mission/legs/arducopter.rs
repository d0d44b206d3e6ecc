//! ArduCopter 4.5 mission kinematics along the track (AC_WPNav with SCurve legs), and the leg
//! speeds that keep its modelled flight on the plan.
//!
//! What the model holds (read from ArduPilot's source, checked on ArduCopter 4.5.7 SITL,
//! docs/flight-tests.md "Tracking on the real autopilots"):
//! - Each straight leg is an S-curve from rest to rest ([`LegProfile`]): jerk
//!   `_scurve_jerk_max_msss` = min(WPNAV_JERK, ATC_RATE_R/P_MAX·g), snap from ATC_INPUT_TC,
//!   acceleration WPNAV_ACCEL, peak speed the position controller's speed when the leg's path
//!   was computed, lowered on legs too short for it.
//! - Fast waypoints (no hold, a next waypoint): the next leg's S-curve starts once this leg
//!   decelerates and will end before the next leg's acceleration does (SCurve
//!   `advance_target_along_track`); the two add up, so on a straight track the speed carries
//!   through the waypoint. The leg switches (MISSION_CURRENT moves on) half-way through that
//!   overlap. At a turn the legs blend only if the turn's midpoint stays within WPNAV_RADIUS,
//!   else the vehicle stops at the waypoint.
//! - The next leg's path is computed when this leg starts, at this leg's speed. A
//!   DO_CHANGE_SPEED between two waypoints runs when the leg to the second starts (AP_Mission
//!   starts the DO items before a NAV item with it; measured: not one leg early) and
//!   `AC_WPNav::set_speed_NE` → `SCurve::set_speed_max` changes the running leg: a higher
//!   speed is reached with a speed-change S-curve after the leg's acceleration from rest, a
//!   lower one lowers that acceleration.
//! - A hold (param1 > 0) stops at the waypoint; the next leg starts from rest after it.
//! - The vehicle follows the target [`AcKinematics::lag_s`] behind (measured).
//!
//! Pure: no I/O.

use super::scurve::{JerkLimits, LegProfile};
use super::{Leg, DT};
use std::collections::BTreeMap;
use std::f64::consts::PI;

/// Standard gravity as ArduPilot uses it (GRAVITY_MSS), m/s².
const GRAVITY_MSS: f64 = 9.80665;

/// ArduCopter 4.5 waypoint kinematics (names: its parameters; defaults: 4.5.7's).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcKinematics {
    /// WPNAV_SPEED, m/s: the speed before the first DO_CHANGE_SPEED, and the largest commanded.
    pub speed_mps: f64,
    /// WPNAV_ACCEL, m/s².
    pub accel_mps2: f64,
    /// AC_WPNav `calc_scurve_jerk_and_snap`: min(WPNAV_JERK, ATC_RATE_R/P_MAX·g), m/s³.
    pub jerk_mps3: f64,
    /// AC_WPNav `calc_scurve_jerk_and_snap`: ½·min(jerk·π / (2·max(ATC_INPUT_TC, 0.1)),
    /// ATC_ACCEL_R/P_MAX·g), m/s⁴.
    pub snap_mps4: f64,
    /// WPNAV_RADIUS, m.
    pub radius_m: f64,
    /// Seconds the vehicle follows its position target behind: measured on ArduCopter 4.5.7
    /// SITL at 4–10 m/s (PSC_POSXY_P = 1), 0.25 s.
    pub lag_s: f64,
    /// PSC_POSXY_P, 1/s: the position controller's gain, which sets its stopping point.
    pub pos_p: f64,
    /// Seconds the first leg's S-curve has already run when a start waypoint without a hold,
    /// reached straight after a takeoff at it, completes: ArduCopter blends the first leg into
    /// the end of the leg to the start waypoint (what is left of the climb) and reports the
    /// waypoint done (MISSION_ITEM_REACHED, MISSION_CURRENT moving on) part-way through that
    /// overlap. Measured on ArduCopter 4.5.7 SITL (`daemon-short`, home at S, 2026-12-23):
    /// with the plan's clock started at MISSION_ITEM_REACHED plus the clock delay this model
    /// gave without it (1.17 s), both starts flew 0.50 s ahead of the plan from 10 s on; the
    /// speed 0.64 s after MISSION_ITEM_REACHED, 0.6 m/s, is a 1 m/s³ ramp begun 0.46 s
    /// before it.
    pub start_lead_s: f64,
}

impl Default for AcKinematics {
    /// ArduCopter 4.5.7's defaults (ATC_INPUT_TC 0.15 s, ATC_ACCEL_R/P_MAX 1100 deg/s²).
    fn default() -> Self {
        AcKinematics::from_params(&BTreeMap::new())
    }
}

/// The parameters [`AcKinematics::from_params`] reads.
pub const ARDUCOPTER_PARAMS: &[&str] = &[
    "WPNAV_SPEED",
    "WPNAV_ACCEL",
    "WPNAV_JERK",
    "WPNAV_RADIUS",
    "ATC_INPUT_TC",
    "ATC_RATE_R_MAX",
    "ATC_RATE_P_MAX",
    "ATC_ACCEL_R_MAX",
    "ATC_ACCEL_P_MAX",
    "PSC_POSXY_P",
];

impl AcKinematics {
    /// From the vehicle's parameters (name → value, ArduPilot's units); a parameter not
    /// answered (or out of range) keeps ArduCopter 4.5.7's default.
    pub fn from_params(p: &BTreeMap<String, f64>) -> Self {
        let get = |name: &str, dflt: f64| {
            p.get(name)
                .copied()
                .filter(|v| v.is_finite() && *v > 0.0)
                .unwrap_or(dflt)
        };
        // 0 = no limit (ATC_RATE_*_MAX, deg/s; ATC_ACCEL_*_MAX, cdeg/s²).
        let limit = |a: &str, b: &str, scale: f64| {
            [a, b]
                .iter()
                .filter_map(|n| p.get(*n).copied())
                .filter(|v| v.is_finite() && *v > 0.0)
                .map(|v| (v * scale).to_radians() * GRAVITY_MSS)
                .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.min(v))))
        };
        let jerk_max = get("WPNAV_JERK", 1.0);
        let jerk =
            limit("ATC_RATE_R_MAX", "ATC_RATE_P_MAX", 1.0).map_or(jerk_max, |j| j.min(jerk_max));
        let tc = get("ATC_INPUT_TC", 0.15).max(0.1);
        let mut snap = jerk * PI / (2.0 * tc);
        let accel_snap = match (p.get("ATC_ACCEL_R_MAX"), p.get("ATC_ACCEL_P_MAX")) {
            (None, None) => Some((1100.0f64).to_radians() * GRAVITY_MSS),
            _ => limit("ATC_ACCEL_R_MAX", "ATC_ACCEL_P_MAX", 0.01),
        };
        if let Some(s) = accel_snap {
            snap = snap.min(s);
        }
        AcKinematics {
            speed_mps: 0.01 * get("WPNAV_SPEED", 1000.0),
            accel_mps2: 0.01 * get("WPNAV_ACCEL", 250.0),
            jerk_mps3: jerk,
            snap_mps4: 0.5 * snap,
            radius_m: 0.01 * get("WPNAV_RADIUS", 200.0),
            lag_s: 0.25,
            pos_p: get("PSC_POSXY_P", 1.0),
            start_lead_s: 0.5,
        }
    }

    /// Where AC_PosControl `get_stopping_point_xy_cm` puts the vehicle's stopping point from
    /// position `pos` and velocity `vel` (m, m/s) with WPNAV_ACCEL as its acceleration: the
    /// point a leg restarted in flight starts from, at zero speed (AC_WPNav
    /// `wp_and_spline_init`, run when a mission item is stored while AUTO flies a leg).
    pub fn stopping_point(&self, pos: [f64; 2], vel: [f64; 2]) -> [f64; 2] {
        let v = vel[0].hypot(vel[1]);
        if v.is_nan() || v <= 0.0 {
            return pos;
        }
        let d = stopping_distance(v, self.pos_p, self.accel_mps2);
        [pos[0] + vel[0] / v * d, pos[1] + vel[1] / v * d]
    }

    /// Seconds from a leg restarted in flight at `speed` until the vehicle sits at its stopping
    /// point: the sqrt controller brakes at WPNAV_ACCEL down to accel/p, then one time
    /// constant 1/p of its linear part. ArduCopter 4.5.7 SITL from 9.8 m/s: within
    /// WPNAV_RADIUS after 3.1 s, below 1 m/s after 3.7 s; this model 3.9 s.
    pub fn restart_settle_s(&self, speed: f64) -> f64 {
        let (a, p) = (self.accel_mps2, self.pos_p);
        if [speed, a, p].iter().any(|x| x.is_nan() || *x <= 0.0) {
            return 0.0;
        }
        (speed - a / p).max(0.0) / a + 1.0 / p
    }

    /// Seconds by which a leg from rest to `speed` trails a plan that sets off from rest at
    /// `a_max`: half the S-curve's ramp (point-symmetric: it covers half the distance of the
    /// same time at `speed`) plus the follow lag, less the plan's own v/2a. Never negative.
    pub fn start_lag_s(&self, speed: f64, a_max: f64) -> f64 {
        let v = speed.min(self.speed_mps);
        if [v, a_max].iter().any(|x| x.is_nan() || *x <= 0.0) {
            return 0.0;
        }
        let ramp = super::scurve::Ramp::new(0.0, v, &self.limits());
        (0.5 * ramp.duration() + self.lag_s - v / (2.0 * a_max)).max(0.0)
    }

    fn limits(&self) -> JerkLimits {
        JerkLimits {
            jerk: self.jerk_mps3,
            snap: self.snap_mps4,
            accel: self.accel_mps2,
        }
    }
}

/// AP_Math `stopping_distance`: how far the position controller's sqrt controller (gain `p`,
/// 1/s; acceleration `accel`, m/s²) takes to stop from `speed`, m.
pub fn stopping_distance(speed: f64, p: f64, accel: f64) -> f64 {
    match (p > 0.0, accel > 0.0) {
        (false, true) => speed * speed / (2.0 * accel),
        (true, false) => speed / p,
        (false, false) => 0.0,
        (true, true) if speed < accel / p => speed / p,
        (true, true) => 0.5 * accel / (p * p) + speed * speed / (2.0 * accel),
    }
}

/// A leg's S-curve and its own clock.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Running {
    prof: LegProfile,
    tau: f64,
}

impl Running {
    fn s(&self) -> f64 {
        self.prof.at(self.tau).1
    }
    fn finished(&self) -> bool {
        self.tau >= self.prof.end()
    }
}

/// The modelled target along leg `leg` (the leg MISSION_CURRENT names).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AcState {
    /// Model time, seconds (0: the vehicle leaves the start waypoint).
    pub t: f64,
    pub leg: usize,
    prev: Option<Running>,
    this: Running,
    next: Option<Running>,
    /// The commanded speed in force (the last DO_CHANGE_SPEED, else WPNAV_SPEED).
    speed: f64,
    /// Seconds of hold left at this leg's end.
    hold_left: Option<f64>,
    /// Whether this leg ends at a stop (a hold, a turn too sharp to blend, the last leg).
    stops: bool,
    /// The next leg's S-curve at `speed`, once asked for on this leg (it depends on nothing
    /// that changes before the switch; rebuilding it every step cost most of a re-plan's
    /// item build).
    next_prof: Option<LegProfile>,
    pub done: bool,
}

impl AcState {
    /// The target's distance along leg `leg` from its start (the legs before and after
    /// added where their S-curves overlap this one's).
    pub fn s(&self) -> f64 {
        self.prev.map_or(0.0, |p| p.s() - p.prof.length)
            + self.this.s()
            + self.next.map_or(0.0, |n| n.s())
    }

    /// At model time 0, when MISSION_CURRENT moves from the start waypoint to the first leg's
    /// end. `approach_m`: how far the start waypoint is from where the vehicle ended its
    /// takeoff (0: no approach, e.g. a mission started in the air), flown at WPNAV_SPEED with
    /// the first leg blended in (its DO_CHANGE_SPEED runs at the switch); `approach_alpha`:
    /// the angle between the approach and the first leg at the start waypoint.
    pub fn depart(k: &AcKinematics, legs: &[Leg], approach_m: f64, approach_alpha: f64) -> Self {
        let lim = k.limits();
        let first = legs.first().copied().unwrap_or(Leg {
            length_m: 0.0,
            speed_mps: k.speed_mps,
            hold_s: 0.0,
            turn_alpha: PI,
        });
        if approach_m < 0.01 {
            let v = first.speed_mps;
            let mut x = AcState {
                t: 0.0,
                leg: 0,
                prev: None,
                this: Running {
                    prof: LegProfile::new(first.length_m, v, v, &lim),
                    tau: 0.0,
                },
                next: None,
                speed: v,
                hold_left: None,
                stops: false,
                next_prof: None,
                done: legs.is_empty(),
            };
            x.stops = stops_at_end(k, legs, &x);
            return x;
        }
        let mut with = Vec::with_capacity(legs.len() + 1);
        with.push(Leg {
            length_m: approach_m,
            speed_mps: k.speed_mps,
            hold_s: 0.0,
            turn_alpha: approach_alpha,
        });
        with.extend_from_slice(legs);
        let v = k.speed_mps;
        let mut x = AcState {
            t: 0.0,
            leg: 0,
            prev: None,
            this: Running {
                prof: LegProfile::new(approach_m, v, v, &lim),
                tau: 0.0,
            },
            next: None,
            speed: v,
            hold_left: None,
            stops: false,
            next_prof: None,
            done: false,
        };
        x.stops = stops_at_end(k, &with, &x);
        // Bounded: an approach of any length ends within its S-curve's time.
        let until = x.this.prof.end() + 60.0;
        while x.leg == 0 && !x.done && x.t < until {
            ac_step(k, &with, &mut x);
        }
        x.t = 0.0;
        x.leg = x.leg.saturating_sub(1);
        x.next_prof = None;
        x
    }
}

/// Whether the leg `x` flies stops at its end waypoint: a hold, the last leg, or a turn whose
/// blend midpoint would leave WPNAV_RADIUS (SCurve `advance_target_along_track`'s test).
fn stops_at_end(k: &AcKinematics, legs: &[Leg], x: &AcState) -> bool {
    let Some(leg) = legs.get(x.leg) else {
        return true;
    };
    let Some(next) = legs.get(x.leg + 1) else {
        return true;
    };
    if leg.hold_s > 0.0 {
        return true;
    }
    let theta = PI - leg.turn_alpha.clamp(0.0, PI);
    if theta < 1f64.to_radians() {
        return false;
    }
    // The turn's midpoint: this leg's last half-overlap and the next leg's first.
    let p = &x.this.prof;
    let np = LegProfile::new(next.length_m, x.speed, x.speed, &k.limits());
    let half = 0.5 * (p.end() - p.decel_start()).min(np.accel_end());
    let r1 = p.length - p.at(p.end() - half).1;
    let r2 = np.at(half).1;
    let d = (r1 * r1 + r2 * r2 + 2.0 * r1 * r2 * theta.cos())
        .max(0.0)
        .sqrt();
    // turn_pos = −u1·r1 + u2·r2 has |·|² = r1² + r2² − 2·r1·r2·cos(π − θ).
    d >= k.radius_m
}

/// One model step of `DT` (see the module doc).
pub fn ac_step(k: &AcKinematics, legs: &[Leg], x: &mut AcState) {
    if x.done {
        return;
    }
    x.t += DT;
    let adv = |r: &mut Running| r.tau = (r.tau + DT).min(r.prof.end());
    adv(&mut x.this);
    if let Some(p) = x.prev.as_mut() {
        adv(p);
    }
    if let Some(n) = x.next.as_mut() {
        adv(n);
    }
    let lim = k.limits();
    let Some(leg) = legs.get(x.leg) else {
        x.done = true;
        return;
    };
    if x.stops {
        if !x.this.finished() {
            return;
        }
        if x.leg + 1 >= legs.len() {
            x.done = true;
            return;
        }
        let left = x.hold_left.get_or_insert(leg.hold_s);
        *left -= DT;
        if *left > 0.0 {
            return;
        }
        // The next NAV item starts after its DO_CHANGE_SPEED: a new path from rest.
        let next = legs[x.leg + 1];
        x.speed = next.speed_mps;
        x.prev = None;
        x.this = Running {
            prof: LegProfile::new(next.length_m, x.speed, x.speed, &lim),
            tau: 0.0,
        };
        x.leg += 1;
        x.hold_left = None;
        x.next_prof = None;
        x.stops = stops_at_end(k, legs, x);
        return;
    }
    let Some(next_leg) = legs.get(x.leg + 1) else {
        x.stops = true;
        return;
    };
    if x.next.is_none() && x.this.tau >= x.this.prof.decel_start() {
        let np = *x
            .next_prof
            .get_or_insert_with(|| LegProfile::new(next_leg.length_m, x.speed, x.speed, &lim));
        if x.this.prof.end() - x.this.tau <= np.accel_end() + 1e-9 {
            x.next = Some(Running { prof: np, tau: 0.0 });
        }
    }
    if let Some(n) = x.next {
        if n.tau >= x.this.prof.end() - x.this.tau {
            // The switch: DO_CHANGE_SPEED before the next waypoint runs now
            // (SCurve::set_speed_max on the running next leg).
            let v = next_leg.speed_mps;
            let accel_to = if v >= x.speed { n.prof.accel_to() } else { v };
            x.prev = Some(x.this);
            x.this = Running {
                prof: LegProfile::new(next_leg.length_m, accel_to, v, &lim),
                tau: n.tau,
            };
            x.next = None;
            x.next_prof = None;
            x.speed = v;
            x.leg += 1;
            x.stops = stops_at_end(k, legs, x);
        }
    }
}

/// Commanded speeds for `legs` (their `speed_mps` is overwritten) as
/// [`super::time_legs`] picks them for PX4: leg by leg, each minimising the squared distance
/// between the modelled vehicle and the plan over `windows[i]` = (model time, the plan's
/// distance along leg i), golden-section between `min_mps` and `max_mps`. `approach`:
/// [`AcState::depart`]'s distance and angle.
pub fn ac_time_legs(
    k: &AcKinematics,
    legs: &mut [Leg],
    windows: &[Vec<(f64, f64)>],
    approach: (f64, f64),
    (min_mps, max_mps): (f64, f64),
) {
    let cap = max_mps.max(min_mps);
    let mut x: Option<AcState> = None;
    for i in 0..legs.len() {
        // This leg's window and the next one's: a new speed shows only after the next leg's
        // acceleration, so a leg judged alone over-corrects.
        let w: Vec<(f64, f64, usize)> = (i..(i + 2).min(legs.len()))
            .flat_map(|j| windows[j].iter().map(move |&(t, s)| (t, s, j)))
            .collect();
        let cost = |legs: &mut [Leg], c: f64| {
            legs[i].speed_mps = c;
            if let Some(n) = legs.get_mut(i + 1) {
                n.speed_mps = c;
            }
            let mut y = x.unwrap_or_else(|| AcState::depart(k, legs, approach.0, approach.1));
            squared_errors(k, legs, &w, &mut y)
        };
        let best = super::golden_section_min(|c| cost(legs, c), min_mps, cap, 30);
        legs[i].speed_mps = best;
        if let Some(n) = legs.get_mut(i + 1) {
            n.speed_mps = best;
        }
        // The next leg's speed acts at the switch: keep the state one step before it.
        let mut y = x.unwrap_or_else(|| AcState::depart(k, legs, approach.0, approach.1));
        let until = windows[i].last().map_or(y.t, |p| p.0) + 120.0;
        while y.t < until {
            let mut z = y;
            ac_step(k, legs, &mut z);
            if z.leg != y.leg || z.done {
                break;
            }
            y = z;
        }
        x = Some(y);
    }
}

/// Sum over `windows` (as [`ac_time_legs`] takes them, one per leg of `legs`) of the squared
/// along-track distance between the modelled vehicle (`lag_s` behind its target), flown
/// from [`AcState::depart`], and the plan, m².
pub fn ac_window_cost(
    k: &AcKinematics,
    legs: &[Leg],
    windows: &[Vec<(f64, f64)>],
    approach: (f64, f64),
) -> f64 {
    let w: Vec<(f64, f64, usize)> = windows
        .iter()
        .take(legs.len())
        .enumerate()
        .flat_map(|(j, w)| w.iter().map(move |&(t, s)| (t, s, j)))
        .collect();
    let mut y = AcState::depart(k, legs, approach.0, approach.1);
    squared_errors(k, legs, &w, &mut y)
}

/// Flies the model `y` through the window points `w` = (model time, the plan's distance
/// along leg j, j) in time order, summing the squared along-track distance between the
/// vehicle (`lag_s` behind the target) and the plan, m².
fn squared_errors(k: &AcKinematics, legs: &[Leg], w: &[(f64, f64, usize)], y: &mut AcState) -> f64 {
    let mut sum = 0.0;
    for &(t, s_plan, j) in w {
        while y.t < t - k.lag_s - 0.5 * DT && !y.done {
            ac_step(k, legs, y);
        }
        // Distance along leg j (the state may still be on leg j − 1, or already on j + 1).
        let s = match y.leg.cmp(&j) {
            std::cmp::Ordering::Equal => y.s(),
            std::cmp::Ordering::Greater => y.s() + legs[j].length_m,
            std::cmp::Ordering::Less => y.s() - legs[y.leg].length_m,
        };
        sum += (s - s_plan).powi(2);
    }
    sum
}

/// The modelled vehicle's flight of `legs` (`lag_s` behind the target): (model time, leg,
/// distance along it) every `DT`, until `until` seconds.
pub fn ac_predict(
    k: &AcKinematics,
    legs: &[Leg],
    approach: (f64, f64),
    until: f64,
) -> Vec<(f64, usize, f64)> {
    let mut x = AcState::depart(k, legs, approach.0, approach.1);
    let lag_steps = (k.lag_s / DT).round() as usize;
    let mut target = Vec::new();
    let mut t = 0.0;
    while t < until {
        ac_step(k, legs, &mut x);
        t += DT;
        target.push((x.leg.min(legs.len().saturating_sub(1)), x.s()));
    }
    (0..target.len())
        .map(|i| {
            let (leg, s) = if i >= lag_steps {
                target[i - lag_steps]
            } else {
                (0, 0.0)
            };
            ((i + 1) as f64 * DT, leg, s)
        })
        .collect()
}

#[cfg(test)]
mod tests;
