//! Leg speeds timed with the autopilot's own waypoint kinematics (issue 9 item 4).
//!
//! A mission item carries no time, so a mission keeps the plan's clock only if the vehicle
//! flies each leg when the plan does. [`LegKinematics::ConstantSpeed`] is the old model: each
//! leg flown straight at its commanded speed, arriving on time, the autopilot's accelerations
//! on top. [`Px4Kinematics`] models how PX4 1.14 flies a multicopter mission along the track,
//! and [`time_legs`] picks each leg's DO_CHANGE_SPEED so that the modelled vehicle passes each
//! waypoint when the plan does.
//!
//! What the PX4 model holds (read from PX4 1.14's source and checked on its SIH):
//! - FlightTaskAuto / PositionSmoothing: the trajectory's velocity goes jerk-limited
//!   (MPC_JERK_AUTO, MPC_ACC_HOR) toward min(cruise speed, the speed from which it can still
//!   brake to the waypoint's exit speed: TrajMath `computeMaxSpeedFromDistance`); the exit speed
//!   is the corner speed `computeMaxSpeedInWaypoint` at a turn (`computeXYSpeedFromWaypoints`),
//!   0 before a hold and at the last waypoint; where the track goes straight on the vehicle
//!   keeps its speed through the waypoint (measured: no slow-down) and brakes only for the
//!   next leg's end. The cruise speed is the last DO_CHANGE_SPEED, capped at MPC_XY_VEL_MAX.
//! - The trajectory's clock slows by 1 − e / MPC_XY_ERR_MAX while the vehicle is e metres
//!   behind it (PositionSmoothing's time stretch).
//! - PositionControl: velocity setpoint = trajectory velocity + MPC_XY_P · position error;
//!   acceleration = MPC_XY_VEL_P_ACC · velocity error + integral (MPC_XY_VEL_I_ACC) −
//!   MPC_XY_VEL_D_ACC · acceleration + the trajectory's acceleration.
//! - The airframe: a linear drag k·v (SIH_KDV / SIH_MASS on PX4's SIH; 0 when unknown).
//!   PX4's position control feeds no drag forward: on SIH the vehicle first reaches about 80 %
//!   of the commanded speed and the integrator closes the rest over ~20 s, which was most of
//!   the lag measured in mission mode (docs/flight-tests.md, "Tracking on the real autopilots").
//! - Navigator: a waypoint is passed when the vehicle is within NAV_ACC_RAD; the next leg's
//!   DO_CHANGE_SPEED applies from then. The first leg after NAV_TAKEOFF starts
//!   [`Px4Kinematics::start_lag_s`] after MISSION_CURRENT reaches the start waypoint.
//!
//! [`arducopter`] models ArduCopter 4.5's S-curve legs ([`scurve`]) the same way.
//!
//! Pure: no I/O.

use crate::autopilot::Autopilot;

pub mod arducopter;
pub mod scurve;

pub use arducopter::{AcKinematics, ARDUCOPTER_PARAMS};

/// PX4 1.14 multicopter mission kinematics (names: its parameters; defaults: its defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Kinematics {
    /// MPC_XY_VEL_MAX, m/s: the cruise speed's cap.
    pub vel_max_mps: f64,
    /// MPC_ACC_HOR, m/s².
    pub acc_mps2: f64,
    /// MPC_JERK_AUTO, m/s³.
    pub jerk_mps3: f64,
    /// NAV_ACC_RAD, m: where a waypoint counts as passed.
    pub accept_radius_m: f64,
    /// MPC_XY_ERR_MAX, m: the trajectory stops while the vehicle is that far behind.
    pub err_max_m: f64,
    /// MPC_XY_TRAJ_P: share of MPC_ACC_HOR used in turns.
    pub traj_p: f64,
    /// MPC_XY_P, 1/s.
    pub pos_p: f64,
    /// MPC_XY_VEL_P_ACC, 1/s.
    pub vel_p: f64,
    /// MPC_XY_VEL_I_ACC, 1/s².
    pub vel_i: f64,
    /// MPC_XY_VEL_D_ACC (dimensionless: m/s² per m/s²).
    pub vel_d: f64,
    /// Airframe drag per unit mass, 1/s (SIH_KDV / SIH_MASS; 0 when unknown).
    pub drag_per_s: f64,
    /// Seconds from MISSION_CURRENT = the start waypoint after NAV_TAKEOFF (the daemon's plan
    /// epoch) to the vehicle leaving it: the rest of the climb within NAV_MC_ALT_RAD and the
    /// trajectory's axis synchronisation. Measured on PX4 1.14 SIH: 0.7–1.0 s.
    pub start_lag_s: f64,
}

impl Default for Px4Kinematics {
    /// PX4 1.14's defaults, no drag.
    fn default() -> Self {
        Px4Kinematics {
            vel_max_mps: 12.0,
            acc_mps2: 3.0,
            jerk_mps3: 4.0,
            accept_radius_m: 2.0,
            err_max_m: 2.0,
            traj_p: 0.5,
            pos_p: 0.95,
            vel_p: 1.8,
            vel_i: 0.4,
            vel_d: 0.2,
            drag_per_s: 0.0,
            start_lag_s: 0.8,
        }
    }
}

/// The parameters [`Px4Kinematics::from_params`] reads.
pub const PX4_PARAMS: &[&str] = &[
    "MPC_XY_VEL_MAX",
    "MPC_ACC_HOR",
    "MPC_JERK_AUTO",
    "NAV_ACC_RAD",
    "MPC_XY_ERR_MAX",
    "MPC_XY_TRAJ_P",
    "MPC_XY_P",
    "MPC_XY_VEL_P_ACC",
    "MPC_XY_VEL_I_ACC",
    "MPC_XY_VEL_D_ACC",
    "SIH_KDV",
    "SIH_MASS",
];

impl Px4Kinematics {
    /// From the vehicle's parameters (name → value); a parameter not answered (or not
    /// positive where it must be) keeps PX4's default.
    pub fn from_params(p: &std::collections::BTreeMap<String, f64>) -> Self {
        let d = Px4Kinematics::default();
        let pos = |name: &str, dflt: f64| {
            p.get(name)
                .copied()
                .filter(|v| v.is_finite() && *v > 0.0)
                .unwrap_or(dflt)
        };
        let nonneg = |name: &str, dflt: f64| {
            p.get(name)
                .copied()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .unwrap_or(dflt)
        };
        let drag = match (p.get("SIH_KDV"), p.get("SIH_MASS")) {
            (Some(&k), Some(&m)) if k >= 0.0 && m > 0.0 => k / m,
            _ => 0.0,
        };
        Px4Kinematics {
            vel_max_mps: pos("MPC_XY_VEL_MAX", d.vel_max_mps),
            acc_mps2: pos("MPC_ACC_HOR", d.acc_mps2),
            jerk_mps3: pos("MPC_JERK_AUTO", d.jerk_mps3),
            accept_radius_m: pos("NAV_ACC_RAD", d.accept_radius_m),
            err_max_m: nonneg("MPC_XY_ERR_MAX", d.err_max_m),
            traj_p: pos("MPC_XY_TRAJ_P", d.traj_p),
            pos_p: nonneg("MPC_XY_P", d.pos_p),
            vel_p: pos("MPC_XY_VEL_P_ACC", d.vel_p),
            vel_i: nonneg("MPC_XY_VEL_I_ACC", d.vel_i),
            vel_d: nonneg("MPC_XY_VEL_D_ACC", d.vel_d),
            drag_per_s: drag,
            start_lag_s: d.start_lag_s,
        }
    }

    /// Largest speed [`time_legs`] commands: below MPC_XY_VEL_MAX (PX4 1.14 SIH was seen
    /// braking before every waypoint with the cruise speed at its cap).
    pub fn command_cap_mps(&self) -> f64 {
        0.9 * self.vel_max_mps
    }
}

/// How the autopilot flies a mission's legs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LegKinematics {
    /// Straight legs at constant commanded speeds, arriving on time; the autopilot's
    /// accelerations and turns come on top.
    ConstantSpeed,
    /// PX4 1.14's mission kinematics and position control.
    Px4(Px4Kinematics),
    /// ArduCopter 4.5's S-curve waypoint navigation ([`arducopter`]).
    ArduCopter(AcKinematics),
}

impl LegKinematics {
    /// What a mission for `ap` assumes without a vehicle to read (dry runs): each autopilot's
    /// defaults (PX4 1.14, ArduCopter 4.5.7).
    pub fn default_for(ap: Autopilot) -> Self {
        match ap {
            Autopilot::Px4 => LegKinematics::Px4(Px4Kinematics::default()),
            Autopilot::Ardupilot => LegKinematics::ArduCopter(AcKinematics::default()),
        }
    }

    /// The fastest leg this model commands, below the vehicle's speed limit, as (what, m/s):
    /// PX4's 0.9·MPC_XY_VEL_MAX ([`Px4Kinematics::command_cap_mps`]). ArduCopter's
    /// DO_CHANGE_SPEED is not capped below WPNAV_SPEED's limit: `None`, as for constant-speed
    /// legs.
    pub fn command_cap(&self) -> Option<(&'static str, f64)> {
        match self {
            LegKinematics::Px4(k) => Some(("0.9·MPC_XY_VEL_MAX", k.command_cap_mps())),
            _ => None,
        }
    }

    /// The jerk this model's legs are limited to, as (parameter, m/s³): ArduCopter's S-curve
    /// jerk (WPNAV_JERK, or less from ATC_RATE_R/P_MAX), PX4's MPC_JERK_AUTO.
    pub fn jerk(&self) -> Option<(&'static str, f64)> {
        match self {
            LegKinematics::ConstantSpeed => None,
            LegKinematics::Px4(k) => Some(("MPC_JERK_AUTO", k.jerk_mps3)),
            LegKinematics::ArduCopter(k) => Some(("WPNAV_JERK", k.jerk_mps3)),
        }
    }

    /// The horizontal speed and acceleration parameters this model was built from, as
    /// (name, value in SI): the same parameters `run` checks a plan against
    /// ([`crate::mission::limits`]). `None` for constant-speed legs.
    pub fn horizontal_params(&self) -> Option<[(&'static str, f64); 2]> {
        match self {
            LegKinematics::ConstantSpeed => None,
            LegKinematics::Px4(k) => Some([
                ("MPC_XY_VEL_MAX", k.vel_max_mps),
                ("MPC_ACC_HOR", k.acc_mps2),
            ]),
            LegKinematics::ArduCopter(k) => {
                Some([("WPNAV_SPEED", k.speed_mps), ("WPNAV_ACCEL", k.accel_mps2)])
            }
        }
    }
}

/// PX4 TrajMath `computeMaxSpeedFromDistance`: the largest speed from which a jerk- and
/// acceleration-limited brake ends at `final_v` after `dist` metres.
pub fn brake_speed(jerk: f64, acc: f64, dist: f64, final_v: f64) -> f64 {
    let b = 4.0 * acc * acc / jerk;
    let c = -2.0 * acc * dist.max(0.0) - final_v * final_v;
    0.5 * (-b + (b * b - 4.0 * c).max(0.0).sqrt())
}

/// PX4 TrajMath `computeMaxSpeedInWaypoint`: tangential speed on the circle joining two
/// legs that meet at angle `alpha` (π: straight on), `d` metres from the corner.
pub fn corner_speed(alpha: f64, acc: f64, d: f64) -> f64 {
    let a = alpha.clamp(0.0, std::f64::consts::PI - 1e-6);
    (acc * d * (a / 2.0).tan()).max(0.0).sqrt()
}

/// One leg as the model flies it, along its own track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    pub length_m: f64,
    /// Commanded speed (DO_CHANGE_SPEED before the leg), m/s.
    pub speed_mps: f64,
    /// Hold at the leg's end waypoint, seconds.
    pub hold_s: f64,
    /// Angle between this leg and the next at the end waypoint (π: straight on).
    pub turn_alpha: f64,
}

/// The modelled vehicle, along leg `leg` (metres from its start).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4State {
    /// Mission time, seconds.
    pub t: f64,
    pub leg: usize,
    /// Vehicle position and speed along the leg.
    pub s: f64,
    pub v: f64,
    /// Trajectory position, speed, acceleration along the leg.
    st: f64,
    vt: f64,
    at: f64,
    /// Velocity integrator, m/s².
    integ: f64,
    v_prev: f64,
    /// Seconds of hold left at the leg's end (None: not holding).
    hold_left: Option<f64>,
    /// The mission's end is reached (last leg, within the acceptance radius).
    pub done: bool,
}

impl Px4State {
    /// At the first leg's start with speed `v` along it, the integrator at the drag's
    /// steady state, idle until `t` (a negative `t` is the start lag).
    pub fn start(t: f64, v: f64, k: &Px4Kinematics) -> Self {
        Px4State {
            t,
            leg: 0,
            s: 0.0,
            v,
            st: 0.0,
            vt: v,
            at: 0.0,
            integ: k.drag_per_s * v,
            v_prev: v,
            hold_left: None,
            done: false,
        }
    }
}

/// Model time step, seconds (PX4's position loop runs at 50 Hz on SIH).
pub const DT: f64 = 0.02;

/// One model step of `DT` (see the module doc).
pub fn px4_step(k: &Px4Kinematics, legs: &[Leg], x: &mut Px4State) {
    if x.t < 0.0 {
        x.t += DT;
        return;
    }
    let Some(leg) = legs.get(x.leg) else {
        x.done = true;
        return;
    };
    let last = x.leg + 1 == legs.len();
    let cruise = leg.speed_mps.min(k.vel_max_mps).max(0.0);
    let to_go = (leg.length_m - x.st).max(0.0);
    let brake = |d: f64, v: f64| brake_speed(k.jerk_mps3, k.acc_mps2, d, v);
    let target = match legs.get(x.leg + 1) {
        Some(next) if leg.hold_s <= 0.0 => {
            let turn = corner_speed(leg.turn_alpha, k.traj_p * k.acc_mps2, k.accept_radius_m);
            if turn >= cruise {
                // Straight on (as seen on PX4 1.14 SIH: no slow-down at a waypoint that
                // continues straight): brake only for where the next leg ends.
                cruise.min(brake(to_go + next.length_m, 0.0))
            } else {
                let exit_v = turn.min(brake(next.length_m, 0.0));
                cruise.min(brake(to_go, exit_v))
            }
        }
        _ => cruise.min(brake(to_go, 0.0)),
    };
    // VelocitySmoothing: jerk-limited toward the target speed.
    let dv = target - x.vt;
    let a_des = dv.signum() * k.acc_mps2.min((2.0 * k.jerk_mps3 * dv.abs()).sqrt());
    let da = (a_des - x.at).clamp(-k.jerk_mps3 * DT, k.jerk_mps3 * DT);
    // PositionSmoothing's time stretch while the vehicle is behind.
    let err = x.st - x.s;
    let stretch = if k.err_max_m > 0.0 && err * x.vt >= 0.0 {
        1.0 - (err / k.err_max_m).clamp(0.0, 1.0)
    } else {
        1.0
    };
    let h = DT * stretch;
    x.at += da * stretch;
    x.vt = (x.vt + x.at * h).max(0.0);
    x.st += x.vt * h;
    // PositionControl against the airframe's drag.
    let vsp = x.vt + k.pos_p * (x.st - x.s);
    let verr = vsp - x.v;
    let vdot = (x.v - x.v_prev) / DT;
    x.v_prev = x.v;
    let acc = k.vel_p * verr + x.integ - k.vel_d * vdot + x.at;
    x.integ += k.vel_i * verr * DT;
    x.v += (acc - k.drag_per_s * x.v) * DT;
    x.s += x.v * DT;
    x.t += DT;
    // Navigator: the waypoint is passed within NAV_ACC_RAD (after its hold).
    if leg.length_m - x.s < k.accept_radius_m {
        if last {
            x.done = true;
            return;
        }
        if leg.hold_s > 0.0 {
            let left = x.hold_left.get_or_insert(leg.hold_s);
            *left -= DT;
            if *left > 0.0 {
                return;
            }
        }
        x.hold_left = None;
        x.s -= leg.length_m;
        x.st -= leg.length_m;
        x.leg += 1;
    }
}

/// Runs the model until it leaves leg `leg` (or the mission ends), at most `until` seconds.
fn run_leg(k: &Px4Kinematics, legs: &[Leg], x: &mut Px4State, until: f64) {
    let leg = x.leg;
    while x.leg == leg && !x.done && x.t < until {
        px4_step(k, legs, x);
    }
}

/// Commanded speeds for `legs` (their `speed_mps` is overwritten), one leg at a time from the
/// state the previous legs left: each leg's speed minimises the squared distance between the
/// modelled vehicle and the plan over that leg's window, `windows[i]` = (mission time, the
/// plan's distance along leg i) (golden-section search between `min_mps` and the command
/// cap; the next leg flown at the same speed meanwhile). Returns the state at the start.
pub fn time_legs(
    k: &Px4Kinematics,
    legs: &mut [Leg],
    windows: &[Vec<(f64, f64)>],
    start: Px4State,
    min_mps: f64,
) -> Px4State {
    let cap = k.command_cap_mps().max(min_mps);
    let mut x = start;
    for i in 0..legs.len() {
        let w = &windows[i];
        let cost = |legs: &mut [Leg], c: f64| {
            legs[i].speed_mps = c;
            if let Some(n) = legs.get_mut(i + 1) {
                n.speed_mps = c;
            }
            let mut y = x;
            squared_errors(k, legs, i, w, &mut y)
        };
        legs[i].speed_mps = golden_section_min(|c| cost(legs, c), min_mps, cap, 40);
        let until = w.last().map_or(x.t, |p| p.0) + 120.0;
        run_leg(k, legs, &mut x, until);
    }
    start
}

/// Sum over `windows` (as [`time_legs`] takes them) of the squared along-track distance
/// between the modelled flight of `legs` from `start` and the plan, m².
pub fn px4_window_cost(
    k: &Px4Kinematics,
    legs: &[Leg],
    windows: &[Vec<(f64, f64)>],
    start: Px4State,
) -> f64 {
    let mut y = start;
    let mut sum = 0.0;
    for (i, w) in windows.iter().enumerate().take(legs.len()) {
        sum += squared_errors(k, legs, i, w, &mut y);
    }
    sum
}

/// Flies the model `y` through leg `i`'s window `w`, summing the squared along-track
/// distance to the plan (m²); a vehicle still before the leg counts at its start.
fn squared_errors(
    k: &Px4Kinematics,
    legs: &[Leg],
    i: usize,
    w: &[(f64, f64)],
    y: &mut Px4State,
) -> f64 {
    let mut sum = 0.0;
    for &(t, s_plan) in w {
        while y.t < t - 0.5 * DT {
            px4_step(k, legs, y);
        }
        let s = match y.leg.cmp(&i) {
            std::cmp::Ordering::Equal => y.s,
            std::cmp::Ordering::Greater => y.s + legs[i].length_m,
            std::cmp::Ordering::Less => 0.0,
        };
        sum += (s - s_plan).powi(2);
    }
    sum
}

/// The minimiser of a unimodal `f` on [`lo`, `hi`] by golden-section search, `iters` steps
/// (the bracket shrinks by 0.618 each): the midpoint of the last bracket.
pub(crate) fn golden_section_min(
    mut f: impl FnMut(f64) -> f64,
    lo: f64,
    hi: f64,
    iters: usize,
) -> f64 {
    let (mut a, mut b) = (lo, hi);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut c1, mut c2) = (b - g * (b - a), a + g * (b - a));
    let (mut f1, mut f2) = (f(c1), f(c2));
    for _ in 0..iters {
        if f1 <= f2 {
            b = c2;
            c2 = c1;
            f2 = f1;
            c1 = b - g * (b - a);
            f1 = f(c1);
        } else {
            a = c1;
            c1 = c2;
            f1 = f2;
            c2 = a + g * (b - a);
            f2 = f(c2);
        }
    }
    0.5 * (a + b)
}

/// The modelled flight of `legs` from `start`: (time, leg, distance along it) every `DT`,
/// until the end is reached or `until` seconds.
pub fn px4_predict(
    k: &Px4Kinematics,
    legs: &[Leg],
    start: Px4State,
    until: f64,
) -> Vec<(f64, usize, f64)> {
    let mut x = start;
    let mut out = Vec::new();
    while x.t < until {
        px4_step(k, legs, &mut x);
        out.push((x.t, x.leg.min(legs.len().saturating_sub(1)), x.s));
    }
    out
}

#[cfg(test)]
mod tests;
