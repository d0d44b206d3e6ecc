//! Time-stamped MISSION_ITEM_INT lists for ArduPilot Copter and PX4.
//!
//! A mission item carries no time stamp, so the plan's timing is carried by legs flown at
//! commanded ground speeds: before each NAV_WAYPOINT a DO_CHANGE_SPEED sets
//! speed = leg length / leg duration (never above V_max), and where the plan hovers the
//! waypoint's hold time (param1) holds it. The leg model is: the vehicle departs waypoint k at
//! `arrival_s + hold_s`, flies straight at the leg's commanded speed and arrives at waypoint
//! k+1 exactly at its `arrival_s` (the autopilot's own acceleration limits and turn behaviour
//! come on top and are the daemon's tracking problem).
//!
//! Leg boundaries come from a time-aware simplification of the plan: the greedy extends each
//! leg as far as every check sample — every slot, plus three sub-slot samples between slots —
//! stays within `tolerance_m` of where the leg model puts the vehicle at that sample's time
//! (synchronised distance, as in TD-TR trajectory compression). Every slot is thus within the
//! tolerance at its own time, and so is the path between slots. ArduCopter stores hold times
//! in whole seconds, so for ArduPilot holds are rounded down and the vehicle leaves the
//! fraction earlier, with the next leg checked from that earlier departure.
//!
//! With [`LegKinematics::Px4`] (PX4 missions: the vehicle's own kinematics, read after connect,
//! or PX4's defaults) the legs are instead the path simplified in space (every sample within
//! half the tolerance of its leg) and cut into legs of at most 12 s, and each
//! DO_CHANGE_SPEED is what PX4's modelled flight needs to follow the plan
//! ([`crate::mission::legs`]); `worst_deviation_m` is then the modelled vehicle's distance to
//! the plan, reported, not refused.
//!
//! Layout (ArduPilot): seq 0 home (MAV_FRAME_GLOBAL, AMSL), \[NAV_TAKEOFF\], start waypoint at
//! the plan's position at `start_s`, then per leg DO_CHANGE_SPEED + NAV_WAYPOINT.
//! PX4: the same without the home item. NAV items use `WAYPOINT_FRAME`, DO items
//! MAV_FRAME_MISSION.

use crate::autopilot::Autopilot;
use crate::config::{Geodetic, Mission};
use crate::mission::geo::{deg_to_e7, LocalFrame};
use crate::mission::legs::LegKinematics;
use crate::trajectory::Plan;
use mavlink::dialects::common::{MavCmd, MavFrame, MavMissionType, MISSION_ITEM_INT_DATA};

/// The frame of NAV items: altitude relative to home. `MAV_FRAME_GLOBAL_RELATIVE_ALT` (3) is
/// what MISSION_ITEM_INT, QGC's .plan and WPL files use today; its `_INT` twin (6) is
/// deprecated as a synonym and accepted by both autopilots.
pub(crate) const WAYPOINT_FRAME: MavFrame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;

/// Sub-slot check samples per slot (besides the slot itself).
const SUBSAMPLES: usize = 3;

/// Why a plan could not be turned into a mission.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WaypointError {
    #[error("the plan has no slots")]
    EmptyPlan,
    #[error("start time {start_s} s is outside the plan [{first_s}, {end_s}) s")]
    StartOutsidePlan {
        start_s: f64,
        first_s: f64,
        end_s: f64,
    },
    #[error("slot {slot}: {field} is not finite")]
    NonFinite { slot: usize, field: &'static str },
    #[error(
        "mission.tolerance_m = {tolerance_m} m cannot be met: even a one-slot leg leaves the \
         plan {deviation_m:.3} m away at t = {t_s:.2} s (slot {slot}); allow at least \
         {deviation_m:.3} m"
    )]
    Tolerance {
        slot: usize,
        t_s: f64,
        deviation_m: f64,
        tolerance_m: f64,
    },
    #[error(
        "slot {slot}: the leg ending there needs {speed_mps:.3} m/s, above V_max = {v_max_mps} m/s"
    )]
    Speed {
        slot: usize,
        speed_mps: f64,
        v_max_mps: f64,
    },
    #[error("the mission needs {count} items: a MAVLink mission holds at most 65535")]
    TooManyItems { count: usize },
}

/// How to build a mission from a plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MissionOptions {
    /// Mission dialect: the config's `mission.autopilot`, or what the vehicle's HEARTBEAT says.
    pub autopilot: Autopilot,
    /// Start with NAV_TAKEOFF (first missions); re-plans in the air pass `false`.
    pub takeoff: bool,
    /// `mission.tolerance_m`.
    pub tolerance_m: f64,
    /// Home, as the autopilot knows it: relative altitudes are relative to it. Default S.
    pub home: Geodetic,
    /// Plan time the mission starts from (re-plans: the current plan time).
    pub start_s: f64,
    /// How the autopilot flies the legs: the vehicle's own kinematics when read after
    /// connect, else [`LegKinematics::default_for`] the autopilot.
    pub kinematics: LegKinematics,
}

impl MissionOptions {
    /// The mission file's settings, home at S, starting at the plan's first slot.
    pub fn from_mission(m: &Mission, plan: &Plan) -> Self {
        MissionOptions {
            autopilot: m.mission.autopilot,
            takeoff: m.mission.takeoff,
            tolerance_m: m.mission.tolerance_m,
            home: m.site.source,
            start_s: plan.slots.first().map_or(0.0, |s| s.t_s),
            kinematics: LegKinematics::default_for(m.mission.autopilot),
        }
    }
}

/// One NAV_WAYPOINT of a mission with its planned timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Item seq of the NAV_WAYPOINT.
    pub seq: u16,
    /// Item seq of the DO_CHANGE_SPEED that starts the leg to this waypoint (None for the
    /// start waypoint).
    pub(crate) speed_seq: Option<u16>,
    /// Planned arrival time (plan time), seconds.
    pub arrival_s: f64,
    /// Hold at the waypoint (param1), seconds.
    pub hold_s: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude relative to home, metres.
    pub rel_alt_m: f64,
    /// Local frame position, metres.
    pub x_m: f64,
    pub y_m: f64,
    /// Commanded ground speed of the leg ending here, m/s (0 for the start waypoint).
    pub speed_mps: f64,
    /// The plan slot this waypoint sits on (None for a start between slots).
    pub slot: Option<usize>,
}

impl Waypoint {
    /// When the vehicle leaves this waypoint.
    pub(crate) fn departure_s(&self) -> f64 {
        self.arrival_s + self.hold_s
    }
}

/// A flyable mission: the items to upload and the waypoints with their timing.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionPlan {
    pub autopilot: Autopilot,
    pub home: Geodetic,
    pub start_s: f64,
    pub tolerance_m: f64,
    /// The upload list, seq = index.
    pub items: Vec<MISSION_ITEM_INT_DATA>,
    pub waypoints: Vec<Waypoint>,
    /// Largest distance between plan and leg model over the check samples up to the last rate
    /// slot N (`horizon_end_s`), metres.
    pub worst_deviation_m: f64,
    /// Plan time of that largest distance, seconds.
    pub(crate) worst_deviation_t_s: f64,
    /// Mean distance between plan and leg model over the same samples, metres.
    pub mean_deviation_m: f64,
    /// Largest distance over the samples after slot N, on the way to the final state q[N+1]
    /// (paper Section II: slots 1..N carry data, N+1 is the final slot), where the mission's
    /// last waypoint brings the vehicle to rest while the plan may still move; metres.
    pub final_stop_deviation_m: f64,
    /// Time of the last slot that carries data (slot N), seconds.
    pub horizon_end_s: f64,
    /// Seconds after the vehicle is seen to start the mission (PX4: MISSION_CURRENT at the
    /// start waypoint; ArduPilot: the start waypoint completed) at which the plan's clock
    /// reads 0: a head start for the autopilot's slower, jerk-limited start from rest (0 for a
    /// mission that does not take off and for constant-speed legs; on ArduPilot less the
    /// first leg's own head start,
    /// [`AcKinematics::start_lead_s`](crate::mission::legs::arducopter::AcKinematics::start_lead_s),
    /// negative when that is the larger: the plan's clock has then already run).
    pub clock_delay_s: f64,
    /// Where the modelled vehicle, setting off from the start waypoint, is a short way along
    /// the first leg, and when (PX4 missions that take off; `None` otherwise).
    pub departure: Option<Departure>,
}

/// A point of the modelled departure: the vehicle `distance_m` along the first leg (from
/// the start waypoint `from_m`, towards the unit vector `dir`) at plan time `plan_time_s`.
/// The daemon starts the plan's clock when the vehicle gets there: the position telemetry
/// comes many times a second, MISSION_CURRENT (what the start waits for otherwise) is late
/// by up to 0.7 s on PX4 1.14's API link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Departure {
    pub from_m: [f64; 2],
    pub dir: [f64; 2],
    pub distance_m: f64,
    pub plan_time_s: f64,
}

impl Departure {
    /// Whether a vehicle at `pos` (local x, y) moving at `vel` has departed: at least
    /// `distance_m` along the first leg (and not more than `distance_m` + `tol_m` beyond
    /// it), within `tol_m` of its line, moving along it.
    pub fn reached(&self, pos: [f64; 2], vel: [f64; 2], tol_m: f64) -> bool {
        let (rx, ry) = (pos[0] - self.from_m[0], pos[1] - self.from_m[1]);
        let along = rx * self.dir[0] + ry * self.dir[1];
        let across = (rx * self.dir[1] - ry * self.dir[0]).abs();
        let v_along = vel[0] * self.dir[0] + vel[1] * self.dir[1];
        along >= self.distance_m
            && along <= self.distance_m + tol_m
            && across < tol_m
            && v_along > 0.0
    }
}

/// How far along the first leg [`Departure`] is taken: beyond a hovering vehicle's wobble,
/// at most half the leg.
const DEPARTURE_M: f64 = 1.5;

/// The [`Departure`] of the modelled flight `pred` (model time, leg, distance along it) whose
/// time 0 is plan time `model_t0`.
fn departure(pred: &[(f64, usize, f64)], raw: &[RawWaypoint], model_t0: f64) -> Option<Departure> {
    let (a, b) = (raw.first()?.p, raw.get(1)?.p);
    let l = dist(a, b);
    if l <= 0.0 {
        return None;
    }
    let distance_m = DEPARTURE_M.min(0.5 * l);
    let &(t, _, _) = pred
        .iter()
        .find(|(_, leg, s)| *leg > 0 || *s >= distance_m)?;
    Some(Departure {
        from_m: a,
        dir: [(b[0] - a[0]) / l, (b[1] - a[1]) / l],
        distance_m,
        plan_time_s: model_t0 + t,
    })
}

impl MissionPlan {
    /// The item seq the vehicle should fly next at plan time `t_s` (for
    /// MAV_CMD_DO_SET_MISSION_CURRENT): during a leg, the DO_CHANGE_SPEED that starts it (so
    /// the leg's speed is set, then the autopilot continues to its waypoint); during a hold,
    /// the waypoint held (its hold restarts); before the start, the start waypoint; after the
    /// end, the last waypoint.
    pub(crate) fn next_seq(&self, t_s: f64) -> u16 {
        for w in &self.waypoints {
            if t_s < w.arrival_s {
                return w.speed_seq.unwrap_or(w.seq);
            }
            if t_s < w.departure_s() {
                return w.seq;
            }
        }
        self.waypoints.last().map_or(0, |w| w.seq)
    }

    /// Where the leg model puts the vehicle at plan time `t_s` (local x, y).
    pub fn legs_position(&self, t_s: f64) -> [f64; 2] {
        fly_legs(&self.waypoints, t_s)
    }

    /// Largest commanded leg speed, m/s.
    pub fn max_speed_mps(&self) -> f64 {
        self.waypoints
            .iter()
            .map(|w| w.speed_mps)
            .fold(0.0, f64::max)
    }

    /// Mean commanded speed over the moving legs, m/s (QGC's hoverSpeed).
    pub(crate) fn mean_speed_mps(&self) -> f64 {
        let v: Vec<f64> = self
            .waypoints
            .iter()
            .map(|w| w.speed_mps)
            .filter(|&s| s > 0.0)
            .collect();
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    }
}

/// The leg model: position at plan time `t_s` of a vehicle that holds at each waypoint for its
/// hold time and flies each leg straight at constant speed, arriving on time. Before the first
/// arrival it is at the first waypoint, after the last at the last one.
pub fn fly_legs(waypoints: &[Waypoint], t_s: f64) -> [f64; 2] {
    let Some(first) = waypoints.first() else {
        return [0.0, 0.0];
    };
    if t_s <= first.arrival_s {
        return [first.x_m, first.y_m];
    }
    for w in waypoints.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if t_s <= a.departure_s() {
            return [a.x_m, a.y_m];
        }
        if t_s <= b.arrival_s {
            let span = b.arrival_s - a.departure_s();
            let f = if span > 0.0 {
                (t_s - a.departure_s()) / span
            } else {
                1.0
            };
            return [a.x_m + f * (b.x_m - a.x_m), a.y_m + f * (b.y_m - a.y_m)];
        }
    }
    let last = waypoints.last().unwrap_or(first);
    [last.x_m, last.y_m]
}

/// A check sample: plan time, planned position, and the slot it is (or follows).
#[derive(Debug, Clone, Copy)]
struct Sample {
    t: f64,
    p: [f64; 2],
    slot: usize,
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Largest deviation of samples `range` from the leg (t0, w) → (t1, e); returns (dev, index).
fn leg_deviation(
    samples: &[Sample],
    range: std::ops::RangeInclusive<usize>,
    t0: f64,
    w: [f64; 2],
    t1: f64,
    e: [f64; 2],
) -> (f64, usize) {
    let span = t1 - t0;
    let mut worst = (0.0, *range.start());
    for i in range {
        let s = &samples[i];
        let f = if span > 0.0 {
            ((s.t - t0) / span).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let m = [w[0] + f * (e[0] - w[0]), w[1] + f * (e[1] - w[1])];
        let d = dist(s.p, m);
        if d > worst.0 {
            worst = (d, i);
        }
    }
    worst
}

/// A leg of the simplified path, before it becomes items.
#[derive(Debug, Clone, Copy)]
struct RawWaypoint {
    arrival: f64,
    hold: f64,
    p: [f64; 2],
    speed: f64,
    slot: Option<usize>,
}

impl RawWaypoint {
    /// The start waypoint at the first check sample (on its slot when it sits on one).
    fn start(plan: &Plan, k0: &Sample) -> RawWaypoint {
        RawWaypoint {
            arrival: k0.t,
            hold: 0.0,
            p: k0.p,
            speed: 0.0,
            slot: (plan.slots.iter().any(|s| (s.t_s - k0.t).abs() < 1e-9)).then_some(k0.slot),
        }
    }
}

/// Builds the mission for `plan` from `opts.start_s` to the plan's end.
pub fn build_mission(plan: &Plan, opts: &MissionOptions) -> Result<MissionPlan, WaypointError> {
    let m = &plan.parameters;
    let frame = LocalFrame::from_mission(m);
    let samples = check_samples(plan, opts.start_s)?;
    let (raw, model_t0, predicted, clock_delay_s) = match &opts.kinematics {
        LegKinematics::ConstantSpeed => (simplify(plan, opts)?, 0.0, None, 0.0),
        LegKinematics::Px4(k) => {
            let mut raw = timed::spatial_legs(plan, opts, &samples)?;
            let (t0, pred, delay) = timed::time_px4_legs(plan, opts, k, &samples, &mut raw);
            (raw, t0, Some(pred), delay)
        }
        LegKinematics::ArduCopter(k) => {
            let mut raw = timed::spatial_legs(plan, opts, &samples)?;
            let (t0, pred, delay) = timed::time_ac_legs(plan, opts, k, &samples, &mut raw);
            (raw, t0, Some(pred), delay)
        }
    };

    let rel_alt = (m.site.source.alt_m + m.site.altitude_m - opts.home.alt_m) as f32;
    let mut items = Vec::new();
    let push = |items: &mut Vec<MISSION_ITEM_INT_DATA>, it: MISSION_ITEM_INT_DATA| {
        let seq = items.len() as u16;
        items.push(MISSION_ITEM_INT_DATA { seq, ..it });
        seq
    };
    let base = MISSION_ITEM_INT_DATA {
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        x: 0,
        y: 0,
        z: 0.0,
        seq: 0,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 0,
        target_component: 0,
        frame: WAYPOINT_FRAME,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    };
    let (home_x, home_y) = (deg_to_e7(opts.home.lat_deg), deg_to_e7(opts.home.lon_deg));
    // Yaw of NAV items: PX4 reads NaN as "keep the heading mode"; ArduCopter does not store
    // the yaw of NAV_TAKEOFF / NAV_WAYPOINT (WP_YAW_BEHAVIOR rules) and reads it back as 0,
    // so send 0 there and a read-back compares like with like.
    let yaw = match opts.autopilot {
        Autopilot::Ardupilot => 0.0,
        Autopilot::Px4 => f32::NAN,
    };
    if opts.autopilot == Autopilot::Ardupilot {
        push(
            &mut items,
            MISSION_ITEM_INT_DATA {
                frame: MavFrame::MAV_FRAME_GLOBAL,
                x: home_x,
                y: home_y,
                z: opts.home.alt_m as f32,
                ..base
            },
        );
    }
    if opts.takeoff {
        push(
            &mut items,
            MISSION_ITEM_INT_DATA {
                command: MavCmd::MAV_CMD_NAV_TAKEOFF,
                param4: yaw,
                x: home_x,
                y: home_y,
                z: rel_alt,
                ..base
            },
        );
    }
    let mut waypoints = Vec::with_capacity(raw.len());
    for (k, r) in raw.iter().enumerate() {
        let speed_seq = if k == 0 {
            None
        } else {
            Some(push(
                &mut items,
                MISSION_ITEM_INT_DATA {
                    command: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
                    frame: MavFrame::MAV_FRAME_MISSION,
                    param1: 1.0, // ground speed
                    param2: r.speed as f32,
                    param3: -1.0, // throttle unchanged
                    param4: 0.0,  // absolute speed
                    ..base
                },
            ))
        };
        let g = frame.plan_to_geodetic(r.p[0], r.p[1]);
        let (x, y) = (deg_to_e7(g.lat_deg), deg_to_e7(g.lon_deg));
        let seq = push(
            &mut items,
            MISSION_ITEM_INT_DATA {
                param1: r.hold as f32,
                param4: yaw,
                x,
                y,
                z: rel_alt,
                ..base
            },
        );
        waypoints.push(Waypoint {
            seq,
            speed_seq,
            arrival_s: r.arrival,
            hold_s: r.hold,
            lat_deg: x as f64 * 1e-7,
            lon_deg: y as f64 * 1e-7,
            rel_alt_m: rel_alt as f64,
            x_m: r.p[0],
            y_m: r.p[1],
            speed_mps: r.speed,
            slot: r.slot,
        });
    }
    if items.len() > u16::MAX as usize {
        return Err(WaypointError::TooManyItems { count: items.len() });
    }
    if let Some(first) = items.first_mut() {
        first.current = 1;
    }
    // Independent check of the result: fly the legs (constant speed, or the autopilot's
    // modelled flight) and compare at every sample. Samples after the last rate slot N (the
    // way to the final state q[N+1], where the mission's last waypoint stops the vehicle and
    // no data is planned) are reported apart, as the final stop.
    let horizon_end_s = plan.last_data_slot().map_or(0.0, |s| s.t_s);
    let mut worst = (0.0, opts.start_s);
    let mut final_stop = 0.0_f64;
    let (mut sum, mut count) = (0.0, 0usize);
    for s in &samples {
        let p = match &predicted {
            None => fly_legs(&waypoints, s.t),
            Some(pred) => timed::predicted_position(pred, &raw, s.t - model_t0),
        };
        let d = dist(s.p, p);
        if s.t > horizon_end_s + 1e-9 {
            final_stop = final_stop.max(d);
            continue;
        }
        sum += d;
        count += 1;
        if d > worst.0 {
            worst = (d, s.t);
        }
    }
    Ok(MissionPlan {
        autopilot: opts.autopilot,
        home: opts.home,
        start_s: opts.start_s,
        tolerance_m: opts.tolerance_m,
        items,
        waypoints,
        worst_deviation_m: worst.0,
        worst_deviation_t_s: worst.1,
        mean_deviation_m: sum / count.max(1) as f64,
        final_stop_deviation_m: final_stop,
        horizon_end_s,
        clock_delay_s,
        departure: match (&predicted, opts.kinematics, opts.takeoff) {
            (Some(pred), LegKinematics::Px4(_), true) => departure(pred, &raw, model_t0),
            _ => None,
        },
    })
}

/// Slot samples from `start_s` on (the first at `start_s` itself), with SUBSAMPLES sub-slot
/// samples between consecutive ones. Returns the samples; key points are every
/// (SUBSAMPLES+1)-th.
fn check_samples(plan: &Plan, start_s: f64) -> Result<Vec<Sample>, WaypointError> {
    let first = plan.slots.first().ok_or(WaypointError::EmptyPlan)?;
    let end = plan.end_time_s();
    for s in &plan.slots {
        for (v, name) in [
            (s.t_s, "t_s"),
            (s.x_m, "x_m"),
            (s.y_m, "y_m"),
            (s.vx_mps, "vx_mps"),
            (s.vy_mps, "vy_mps"),
            (s.ax_mps2, "ax_mps2"),
            (s.ay_mps2, "ay_mps2"),
        ] {
            if !v.is_finite() {
                return Err(WaypointError::NonFinite {
                    slot: s.n,
                    field: name,
                });
            }
        }
    }
    if !(start_s >= first.t_s && (start_s < end || plan.slots.len() == 1)) {
        return Err(WaypointError::StartOutsidePlan {
            start_s,
            first_s: first.t_s,
            end_s: end,
        });
    }
    // Key times: start_s, then every slot strictly after it.
    let mut keys: Vec<(f64, usize)> = Vec::new();
    let start_slot = plan
        .slots
        .iter()
        .rev()
        .find(|s| s.t_s <= start_s + 1e-9)
        .map_or(first.n, |s| s.n);
    keys.push((start_s, start_slot));
    for s in &plan.slots {
        if s.t_s > start_s + 1e-9 {
            keys.push((s.t_s, s.n));
        }
    }
    let mut out = Vec::with_capacity(keys.len() * (SUBSAMPLES + 1));
    for (i, &(t, slot)) in keys.iter().enumerate() {
        out.push(Sample {
            t,
            p: plan.sample(t).pos,
            slot,
        });
        if let Some(&(t1, _)) = keys.get(i + 1) {
            for j in 1..=SUBSAMPLES {
                let ts = t + (t1 - t) * j as f64 / (SUBSAMPLES + 1) as f64;
                out.push(Sample {
                    t: ts,
                    p: plan.sample(ts).pos,
                    slot,
                });
            }
        }
    }
    Ok(out)
}

/// The greedy time-aware simplification (see the module doc).
fn simplify(plan: &Plan, opts: &MissionOptions) -> Result<Vec<RawWaypoint>, WaypointError> {
    let samples = check_samples(plan, opts.start_s)?;
    let tol = opts.tolerance_m;
    let vmax = plan.parameters.vehicle.v_max_mps;
    // Moves shorter than this are flown as a hold at the current waypoint.
    let hold_eps = (0.5 * tol).min(0.5);
    let step = SUBSAMPLES + 1;
    let n_keys = (samples.len() - 1) / step + 1;
    let key = |k: usize| &samples[k * step];

    let k0 = key(0);
    let mut out = vec![RawWaypoint::start(plan, k0)];
    // ArduCopter stores a waypoint's hold (param1) in whole seconds: round holds down there
    // and let the vehicle leave the fraction earlier (the next leg is checked from then on).
    let whole_seconds = opts.autopilot == Autopilot::Ardupilot;
    let quantize = |h: f64| {
        if whole_seconds {
            (h + 1e-6).floor().max(0.0)
        } else {
            h
        }
    };
    let mut cur = 0usize; // key index the plan has been covered to
    let mut td = k0.t; // departure time from the current waypoint
    while cur + 1 < n_keys {
        let w = out.last().map(|r| r.p).unwrap_or(k0.p);
        // First sample the vehicle is in motion for: after the departure.
        let first = samples.partition_point(|s| s.t <= td + 1e-9).max(1);
        // Where the plan hovers (every sample within hold_eps of the waypoint), hold.
        let mut hold_end = cur;
        while hold_end + 1 < n_keys
            && samples[hold_end * step + 1..=(hold_end + 1) * step]
                .iter()
                .all(|s| dist(s.p, w) < hold_eps)
        {
            hold_end += 1;
        }
        if hold_end > cur {
            if let Some(last) = out.last_mut() {
                last.hold = quantize(key(hold_end).t - last.arrival);
                td = last.arrival + last.hold;
            }
            cur = hold_end;
            continue;
        }
        // Try to end the leg at key j; returns (feasible, is_hold, end, speed, worst, at).
        let eval = |j: usize, allow_hold: bool| {
            let kj = key(j);
            let hold = allow_hold && dist(kj.p, w) < hold_eps;
            let e = if hold { w } else { kj.p };
            let lo = first.min(j * step);
            let (dev, at) = leg_deviation(&samples, lo..=j * step, td, w, kj.t, e);
            let speed = if hold { 0.0 } else { dist(e, w) / (kj.t - td) };
            (dev <= tol, hold, e, speed, dev, at)
        };
        let mut best = None;
        for j in cur + 1..n_keys {
            let mut r = eval(j, true);
            if !r.0 && r.1 {
                r = eval(j, false);
            }
            let speed_ok = r.3 <= vmax * (1.0 + 1e-9);
            if r.0 && speed_ok {
                best = Some((j, r));
            } else {
                if j == cur + 1 {
                    let kj = key(j);
                    if !speed_ok {
                        return Err(WaypointError::Speed {
                            slot: kj.slot,
                            speed_mps: r.3,
                            v_max_mps: vmax,
                        });
                    }
                    let s = &samples[r.5];
                    return Err(WaypointError::Tolerance {
                        slot: s.slot,
                        t_s: s.t,
                        deviation_m: r.4,
                        tolerance_m: tol,
                    });
                }
                break;
            }
        }
        let Some((j, (_, hold, e, speed, _, _))) = best else {
            break;
        };
        let kj = key(j);
        if hold {
            if let Some(last) = out.last_mut() {
                last.hold = quantize(kj.t - last.arrival);
                td = last.arrival + last.hold;
            }
        } else {
            out.push(RawWaypoint {
                arrival: kj.t,
                hold: 0.0,
                p: e,
                speed,
                slot: Some(kj.slot),
            });
            td = kj.t;
        }
        cur = j;
    }
    Ok(out)
}

mod timed;

#[cfg(test)]
mod tests;
