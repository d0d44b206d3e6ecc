//! The vehicle's own limits and fence, read from its parameters, against a plan.
//!
//! [`VehicleLimits::from_params`] turns the autopilot's parameters (names and units as each
//! autopilot keeps them) into SI limits that remember where they came from; [`check_plan`]
//! refuses a plan beyond them, naming the parameter, its raw value and the slot; [`clamp`]
//! lowers V_max / A_max to what the vehicle allows (for a mission file asking
//! `vehicle.limits = "clamp"`, or `--vehicle-limits clamp`). A fence is never clamped: a plan
//! that leaves it is refused.
//!
//! | limit | ArduCopter 4.5 | PX4 1.14 |
//! |---|---|---|
//! | horizontal speed | WPNAV_SPEED (cm/s) | MPC_XY_VEL_MAX (m/s) |
//! | horizontal acceleration | WPNAV_ACCEL (cm/s²) | MPC_ACC_HOR (m/s²) |
//! | climb / descent | WPNAV_SPEED_UP / WPNAV_SPEED_DN (cm/s) | MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN (m/s) |
//! | tilt | ANGLE_MAX (centidegrees) | MPC_TILTMAX_AIR (degrees) |
//! | fence | FENCE_ENABLE, FENCE_TYPE (1 altitude, 2 circle), FENCE_RADIUS (m), FENCE_ALT_MAX (m) | GF_ACTION (0 = none), GF_MAX_HOR_DIST (m, 0 = off), GF_MAX_VER_DIST (m, 0 = off) |
//! | airframe drag (simulators only) | — | SIH_KDV (N/(m/s)) / SIH_MASS (kg) |
//!
//! Tilt: a multirotor makes a horizontal specific force f = a + k·v (the plan's acceleration
//! plus the drag k·v it must overcome, k = drag / mass) by tilting atan(|f| / g); the plan is
//! refused where that exceeds the tilt limit. Without a known drag k = 0. Pure: no I/O.

use crate::autopilot::Autopilot;
use crate::config::{Geodetic, Mission};
use crate::mission::geo::LocalFrame;
use crate::mission::legs::{AcKinematics, LegKinematics, Px4Kinematics};
use crate::trajectory::Plan;
use std::collections::BTreeMap;
use std::fmt;

/// Standard gravity, m/s².
pub(crate) const G: f64 = 9.80665;

/// The parameters [`VehicleLimits::from_params`] reads, per autopilot: the limits, and the
/// waypoint kinematics missions are timed with ([`crate::mission::legs`]).
pub fn param_names(ap: Autopilot) -> Vec<&'static str> {
    let mut v: Vec<&'static str> = limit_param_names(ap).to_vec();
    let kinematic = match ap {
        Autopilot::Px4 => crate::mission::legs::PX4_PARAMS,
        Autopilot::Ardupilot => crate::mission::legs::ARDUCOPTER_PARAMS,
    };
    for n in kinematic {
        if !v.contains(n) {
            v.push(n);
        }
    }
    v
}

/// The limits' own parameters, per autopilot.
fn limit_param_names(ap: Autopilot) -> &'static [&'static str] {
    match ap {
        Autopilot::Ardupilot => &[
            "WPNAV_SPEED",
            "WPNAV_ACCEL",
            "WPNAV_SPEED_UP",
            "WPNAV_SPEED_DN",
            "ANGLE_MAX",
            "FENCE_ENABLE",
            "FENCE_TYPE",
            "FENCE_RADIUS",
            "FENCE_ALT_MAX",
        ],
        Autopilot::Px4 => &[
            "MPC_XY_VEL_MAX",
            "MPC_ACC_HOR",
            "MPC_Z_VEL_MAX_UP",
            "MPC_Z_VEL_MAX_DN",
            "MPC_TILTMAX_AIR",
            "GF_ACTION",
            "GF_MAX_HOR_DIST",
            "GF_MAX_VER_DIST",
            "SIH_KDV",
            "SIH_MASS",
        ],
    }
}

/// One limit in SI units, with the parameter it came from and its raw value.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limit {
    pub param: &'static str,
    pub raw: f64,
    pub si: f64,
}

impl fmt::Display for Limit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} = {}", self.param, self.raw)
    }
}

/// The vehicle's fence as far as a plan can leave it (a circle about home and a ceiling).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Fence {
    /// Largest horizontal distance from home, metres (None: no circular fence active).
    pub radius: Option<Limit>,
    /// Largest height above home, metres (None: no ceiling active).
    pub(crate) alt_max: Option<Limit>,
    /// What enables it, e.g. "FENCE_ENABLE = 1, FENCE_TYPE = 7" or "GF_ACTION = 2".
    pub enabled_by: Option<String>,
}

/// The limits read from a vehicle (None where the parameter was not answered or is off).
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleLimits {
    pub autopilot: Autopilot,
    /// Horizontal speed, m/s.
    pub speed_xy: Option<Limit>,
    /// Horizontal acceleration, m/s².
    pub(crate) accel_xy: Option<Limit>,
    /// Climb speed, m/s.
    pub(crate) speed_up: Option<Limit>,
    /// Descent speed, m/s.
    pub(crate) speed_down: Option<Limit>,
    /// Largest lean angle, degrees.
    pub tilt_max: Option<Limit>,
    /// Linear drag per unit mass k, 1/s (PX4 SIH: SIH_KDV / SIH_MASS); 0 when unknown.
    pub drag_per_s: f64,
    pub fence: Fence,
    /// How the vehicle flies mission legs (PX4: its MPC_* / NAV_ACC_RAD parameters;
    /// ArduCopter: WPNAV_* / ATC_*).
    pub kinematics: LegKinematics,
}

impl VehicleLimits {
    /// From the parameters read (name → value, integers already decoded).
    pub fn from_params(ap: Autopilot, p: &BTreeMap<String, f64>) -> Self {
        let lim = |name: &'static str, scale: f64| {
            p.get(name)
                .filter(|v| v.is_finite() && **v > 0.0)
                .map(|&raw| Limit {
                    param: name,
                    raw,
                    si: raw * scale,
                })
        };
        match ap {
            Autopilot::Ardupilot => {
                let enable = p.get("FENCE_ENABLE").copied().unwrap_or(0.0);
                // Copter's FENCE_TYPE default is 7 (altitude, circle, polygon).
                let ty = p.get("FENCE_TYPE").copied().unwrap_or(7.0) as i64;
                let on = enable >= 1.0;
                let fence = Fence {
                    radius: lim("FENCE_RADIUS", 1.0).filter(|_| on && ty & 2 != 0),
                    alt_max: lim("FENCE_ALT_MAX", 1.0).filter(|_| on && ty & 1 != 0),
                    enabled_by: on.then(|| format!("FENCE_ENABLE = {enable}, FENCE_TYPE = {ty}")),
                };
                VehicleLimits {
                    autopilot: ap,
                    speed_xy: lim("WPNAV_SPEED", 0.01),
                    accel_xy: lim("WPNAV_ACCEL", 0.01),
                    speed_up: lim("WPNAV_SPEED_UP", 0.01),
                    speed_down: lim("WPNAV_SPEED_DN", 0.01),
                    tilt_max: lim("ANGLE_MAX", 0.01),
                    drag_per_s: 0.0,
                    fence,
                    kinematics: LegKinematics::ArduCopter(AcKinematics::from_params(p)),
                }
            }
            Autopilot::Px4 => {
                let action = p.get("GF_ACTION").copied().unwrap_or(0.0);
                let on = action >= 1.0;
                let fence = Fence {
                    radius: lim("GF_MAX_HOR_DIST", 1.0).filter(|_| on),
                    alt_max: lim("GF_MAX_VER_DIST", 1.0).filter(|_| on),
                    enabled_by: on.then(|| format!("GF_ACTION = {action}")),
                };
                let drag = match (p.get("SIH_KDV"), p.get("SIH_MASS")) {
                    (Some(&k), Some(&m)) if k >= 0.0 && m > 0.0 => k / m,
                    _ => 0.0,
                };
                VehicleLimits {
                    autopilot: ap,
                    speed_xy: lim("MPC_XY_VEL_MAX", 1.0),
                    accel_xy: lim("MPC_ACC_HOR", 1.0),
                    speed_up: lim("MPC_Z_VEL_MAX_UP", 1.0),
                    speed_down: lim("MPC_Z_VEL_MAX_DN", 1.0),
                    tilt_max: lim("MPC_TILTMAX_AIR", 1.0),
                    drag_per_s: drag,
                    fence,
                    kinematics: LegKinematics::Px4(Px4Kinematics::from_params(p)),
                }
            }
        }
    }

    /// Largest horizontal specific force the tilt limit allows, m/s² (g·tan θ_max).
    pub(crate) fn max_specific_force_mps2(&self) -> Option<f64> {
        self.tilt_max
            .filter(|t| t.si < 89.0)
            .map(|t| G * t.si.to_radians().tan())
    }

    /// Level-flight top speed the tilt limit allows against the drag, m/s (None without drag).
    pub fn top_speed_mps(&self) -> Option<f64> {
        let f = self.max_specific_force_mps2()?;
        (self.drag_per_s > 0.0).then(|| f / self.drag_per_s)
    }

    /// Seconds to climb `height_m` at the vehicle's climb speed (None if unknown).
    pub fn climb_time_s(&self, height_m: f64) -> Option<f64> {
        self.speed_up.map(|v| height_m.max(0.0) / v.si)
    }
}

/// One way a plan breaks the vehicle's limits: the worst slot for that limit.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    /// "speed", "acceleration", "tilt", "fence radius", "fence altitude".
    pub what: &'static str,
    pub slot: usize,
    pub t_s: f64,
    /// What the plan needs, in `unit`.
    pub needed: f64,
    pub unit: &'static str,
    /// The limit in `unit`.
    pub allowed: f64,
    /// Where the limit comes from, e.g. "MPC_XY_VEL_MAX = 12" or
    /// "MPC_TILTMAX_AIR = 45 with SIH_KDV / SIH_MASS = 1 /s".
    pub source: String,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} {:.3} {} at slot {} (t = {:.1} s) exceeds the vehicle's {:.3} {} ({})",
            self.what,
            self.needed,
            self.unit,
            self.slot,
            self.t_s,
            self.allowed,
            self.unit,
            self.source
        )
    }
}

/// The plan breaks the vehicle's limits; every limit broken is listed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct LimitsError {
    pub violations: Vec<Violation>,
}

impl fmt::Display for LimitsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "the plan exceeds the vehicle's limits: ")?;
        for (i, v) in self.violations.iter().enumerate() {
            if i > 0 {
                write!(f, "; ")?;
            }
            write!(f, "{v}")?;
        }
        write!(
            f,
            " (lower vehicle.v_max_mps / vehicle.a_max_mps2, or ask for clamping to the vehicle's limits)"
        )
    }
}

/// Where the vehicle's home is, seen from the plan: its position in the plan's local frame
/// (x, y from S, metres) and the flight height above it (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomeInPlan {
    pub(crate) xy_m: [f64; 2],
    pub(crate) flight_height_m: f64,
}

impl HomeInPlan {
    /// The vehicle's home `home` seen from `mission`'s plan (local frame `frame`): its
    /// position from S and the flight height above it.
    pub fn of(mission: &Mission, frame: &LocalFrame, home: &Geodetic) -> Self {
        let p = frame.geodetic_to_local(home);
        HomeInPlan {
            xy_m: [p[0], p[1]],
            flight_height_m: mission.site.source.alt_m + mission.site.altitude_m - home.alt_m,
        }
    }
}

/// What the plan uses of the vehicle's limits (its peaks).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LimitsUsed {
    pub speed_mps: f64,
    pub(crate) accel_mps2: f64,
    pub tilt_deg: f64,
    pub(crate) home_distance_m: f64,
}

/// Keeps the largest value of one quantity with its slot and time.
#[derive(Clone, Copy, Default)]
struct Peak {
    v: f64,
    slot: usize,
    t: f64,
}

impl Peak {
    fn feed(&mut self, v: f64, slot: usize, t: f64) {
        if v > self.v {
            *self = Peak { v, slot, t };
        }
    }
}

/// Slack on every comparison (relative): the planner keeps its own 1e-4 margin inside V_max.
const SLACK: f64 = 1e-6;

/// Checks the plan against the vehicle's limits and fence. Within a slot the velocity is linear
/// and the acceleration constant, so speed and specific force peak at slot ends: both ends of
/// every slot are checked; distances from home are checked at every slot.
pub fn check_plan(
    plan: &Plan,
    limits: &VehicleLimits,
    home: Option<HomeInPlan>,
) -> Result<LimitsUsed, LimitsError> {
    let k = limits.drag_per_s;
    let (mut speed, mut accel, mut force, mut dist) = (
        Peak::default(),
        Peak::default(),
        Peak::default(),
        Peak::default(),
    );
    let slots = &plan.slots;
    for (i, s) in slots.iter().enumerate() {
        speed.feed(s.vx_mps.hypot(s.vy_mps), s.n, s.t_s);
        if let Some(h) = home {
            dist.feed((s.x_m - h.xy_m[0]).hypot(s.y_m - h.xy_m[1]), s.n, s.t_s);
        }
        // The last slot's acceleration is never applied.
        if i + 1 == slots.len() {
            continue;
        }
        let (ax, ay) = (s.ax_mps2, s.ay_mps2);
        accel.feed(ax.hypot(ay), s.n, s.t_s);
        let next = &slots[i + 1];
        for (vx, vy) in [(s.vx_mps, s.vy_mps), (next.vx_mps, next.vy_mps)] {
            // Specific force the tilt must make: f = a + k·v.
            force.feed((ax + k * vx).hypot(ay + k * vy), s.n, s.t_s);
        }
    }
    let mut out = Vec::new();
    let mut over = |what, p: Peak, unit, allowed: f64, source: String| {
        if p.v.is_nan() || p.v > allowed * (1.0 + SLACK) {
            out.push(Violation {
                what,
                slot: p.slot,
                t_s: p.t,
                needed: p.v,
                unit,
                allowed,
                source,
            });
        }
    };
    if let Some(l) = limits.speed_xy {
        over("speed", speed, "m/s", l.si, l.to_string());
    }
    if let Some(l) = limits.accel_xy {
        over("acceleration", accel, "m/s²", l.si, l.to_string());
    }
    let tilt_deg = (force.v / G).atan().to_degrees();
    if let Some(l) = limits.tilt_max {
        let src = if k > 0.0 {
            format!("{l}, with the airframe's drag SIH_KDV / SIH_MASS = {k} /s")
        } else {
            l.to_string()
        };
        let p = Peak {
            v: tilt_deg,
            ..force
        };
        over("tilt", p, "°", l.si, src);
    }
    if let Some(h) = home {
        let fence_src = |l: &Limit| match &limits.fence.enabled_by {
            Some(e) => format!("{l}, {e}"),
            None => l.to_string(),
        };
        if let Some(l) = limits.fence.radius {
            over(
                "fence radius: distance from home",
                dist,
                "m",
                l.si,
                fence_src(&l),
            );
        }
        if let Some(l) = limits.fence.alt_max {
            let p = Peak {
                v: h.flight_height_m,
                slot: slots.first().map_or(0, |s| s.n),
                t: slots.first().map_or(0.0, |s| s.t_s),
            };
            over(
                "fence altitude: height above home",
                p,
                "m",
                l.si,
                fence_src(&l),
            );
        }
    }
    if out.is_empty() {
        Ok(LimitsUsed {
            speed_mps: speed.v,
            accel_mps2: accel.v,
            tilt_deg,
            home_distance_m: dist.v,
        })
    } else {
        Err(LimitsError { violations: out })
    }
}

/// V_max / A_max lowered to the vehicle's limits, and what was lowered (for the log).
#[derive(Debug, Clone, PartialEq)]
pub struct Clamped {
    pub v_max_mps: f64,
    pub a_max_mps2: f64,
    /// One line per change, naming the parameter.
    pub changes: Vec<String>,
}

/// Lowers the mission's V_max / A_max to the vehicle's speed and acceleration limits, then V_max
/// so that A_max + k·V_max fits under the tilt limit (the conservative bound of |a + k·v|).
/// For a plan flown in the autopilot's mission mode (`mission_mode`), V_max is lowered further
/// to the fastest leg the mission's kinematics command ([`LegKinematics::command_cap`]: PX4's
/// 0.9·MPC_XY_VEL_MAX; a faster plan leaves its legs behind it: 126 m on the paper default
/// planned at 12 m/s, modelled on PX4 1.14's defaults). Never raises them. The fence is not
/// clamped: [`check_plan`] refuses a plan leaving it.
pub fn clamp(
    v_max_mps: f64,
    a_max_mps2: f64,
    limits: &VehicleLimits,
    mission_mode: bool,
) -> Clamped {
    let mut c = Clamped {
        v_max_mps,
        a_max_mps2,
        changes: Vec::new(),
    };
    if let Some(l) = limits.speed_xy.filter(|l| l.si < c.v_max_mps) {
        c.changes.push(format!(
            "vehicle.v_max_mps {} -> {} m/s ({l})",
            c.v_max_mps, l.si
        ));
        c.v_max_mps = l.si;
    }
    if let Some(l) = limits.accel_xy.filter(|l| l.si < c.a_max_mps2) {
        c.changes.push(format!(
            "vehicle.a_max_mps2 {} -> {} m/s² ({l})",
            c.a_max_mps2, l.si
        ));
        c.a_max_mps2 = l.si;
    }
    if let (Some(f), Some(t)) = (limits.max_specific_force_mps2(), limits.tilt_max) {
        if c.a_max_mps2 > f {
            c.changes.push(format!(
                "vehicle.a_max_mps2 {} -> {f:.3} m/s² ({t})",
                c.a_max_mps2
            ));
            c.a_max_mps2 = f;
        }
        let k = limits.drag_per_s;
        if k > 0.0 {
            let v = (f - c.a_max_mps2) / k;
            if v < c.v_max_mps {
                c.changes.push(format!(
                    "vehicle.v_max_mps {} -> {v:.3} m/s ({t}: A_max + drag {k} /s × V_max within g·tan)",
                    c.v_max_mps
                ));
                c.v_max_mps = v;
            }
        }
    }
    if let Some((what, cap)) = limits.kinematics.command_cap().filter(|_| mission_mode) {
        if cap < c.v_max_mps {
            c.changes.push(format!(
                "vehicle.v_max_mps {} -> {cap:.3} m/s ({what}: the fastest mission leg)",
                c.v_max_mps
            ));
            c.v_max_mps = cap;
        }
    }
    c
}

/// In mission mode, why a plan within the vehicle's limits will still lag: its top speed is
/// above the fastest leg the autopilot commands (PX4: 0.9·MPC_XY_VEL_MAX, see
/// [`LegKinematics::command_cap`](crate::mission::legs::LegKinematics::command_cap)). `None`
/// when the plan is within that cap or the autopilot has none.
pub fn mission_leg_cap_exceeded(used: &LimitsUsed, limits: &VehicleLimits) -> Option<String> {
    let (what, cap) = limits.kinematics.command_cap()?;
    (used.speed_mps > cap * (1.0 + 1e-3)).then(|| {
        format!(
            "the plan's top speed {:.3} m/s is above the fastest mission leg the vehicle \
             commands ({what} = {cap:.3} m/s): in mission mode it will lag the plan (guided mode, \
             or --vehicle-limits clamp, plans within it)",
            used.speed_mps
        )
    })
}

#[cfg(test)]
mod tests;
