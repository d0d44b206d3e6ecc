//! Dry-run exports: plan.json, .waypoints, .plan, CSVs, GeoJSON, SVG.
//!
//! [`prepare`] turns a plan into everything a flight needs (mission items, waypoint timing,
//! the setpoint stream) and checks it: plan dynamics, V_max/A_max at every slot and every
//! setpoint, and the waypoint tolerance. [`write_dir`] writes the files into a temporary
//! folder next to the output folder and renames it into place, so a failure leaves either the
//! previous folder or nothing, never a part. [`dry_run`] does both.

use crate::autopilot::Autopilot;
use crate::config::Scheme;
use crate::mission::geo::LocalFrame;
use crate::mission::legs::LegKinematics;
use crate::mission::plot::{self, Line, Panel};
use crate::mission::setpoints::{self, LimitError, LimitsUsed, Setpoint};
use crate::mission::waypoints::{self, MissionOptions, MissionPlan, WaypointError};
use crate::mission::wpl;
use crate::trajectory::{Plan, Slot};
use num_traits::ToPrimitive;
use serde_json::{json, Value};

mod note;
pub use note::{mission_mode_note, DryRunVehicle};
use std::fmt::{self, Write as _};
use std::path::{Path, PathBuf};

/// The files a dry run writes, in order.
pub const FILES: [&str; 7] = [
    "plan.json",
    "mission.waypoints",
    "mission.plan",
    "waypoints.csv",
    "setpoints.csv",
    "trajectory.geojson",
    "plan.svg",
];

/// Largest relative dynamics residual accepted in a plan (see `Plan::dynamics_residual`).
pub(crate) const MAX_DYNAMICS_RESIDUAL: f64 = 1e-6;

/// Why an export failed. Nothing is written in part.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("the plan has no slots")]
    EmptyPlan,
    #[error(
        "the plan breaks its own dynamics: relative residual {residual:.3e} exceeds {MAX_DYNAMICS_RESIDUAL:e}"
    )]
    Dynamics { residual: f64 },
    #[error(transparent)]
    Limits(#[from] LimitError),
    #[error(transparent)]
    Waypoints(#[from] WaypointError),
    #[error(transparent)]
    Wpl(#[from] wpl::WplError),
    #[error("output folder {path}: {message}")]
    OutDir { path: String, message: String },
    #[error("cannot write {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot serialise {what}: {message}")]
    Serialise { what: &'static str, message: String },
    #[error("cannot draw plan.svg: {0}")]
    Plot(String),
}

/// Everything a flight needs, checked.
#[derive(Debug, Clone)]
pub struct Exports {
    pub mission: MissionPlan,
    pub setpoints: Vec<Setpoint>,
    /// Largest speed and acceleration over the setpoint stream.
    pub limits: LimitsUsed,
    pub setpoint_hz: f64,
    /// How the mission's legs were modelled (the autopilot's defaults unless a vehicle's own
    /// parameters were given).
    pub kinematics: LegKinematics,
}

/// Checks the plan and builds its mission and setpoint stream (from the plan's start; NED
/// relative to S). `autopilot` overrides `mission.autopilot`.
/// The checks every plan passes before it is exported or flown (the dry run and the daemon
/// call this one function): not empty, V_max / A_max at every slot, the dynamics residual.
pub(crate) fn check_flyable(plan: &Plan) -> Result<setpoints::LimitsUsed, ExportError> {
    if plan.slots.is_empty() {
        return Err(ExportError::EmptyPlan);
    }
    let used = setpoints::check_plan_limits(plan)?;
    let residual = plan.dynamics_residual();
    if residual.is_nan() || residual > MAX_DYNAMICS_RESIDUAL {
        return Err(ExportError::Dynamics { residual });
    }
    Ok(used)
}

/// Builds and checks everything a flight of `plan` needs (see the module doc); `autopilot`
/// overrides the mission's.
pub fn prepare(plan: &Plan, autopilot: Option<Autopilot>) -> Result<Exports, ExportError> {
    prepare_with(plan, autopilot, None)
}

/// [`prepare`], the mission's legs modelled with `kinematics` (a vehicle's own parameters)
/// instead of the autopilot's defaults.
pub fn prepare_with(
    plan: &Plan,
    autopilot: Option<Autopilot>,
    kinematics: Option<LegKinematics>,
) -> Result<Exports, ExportError> {
    check_flyable(plan)?;
    let m = &plan.parameters;
    let mut opts = MissionOptions::from_mission(m, plan);
    if let Some(a) = autopilot {
        opts.autopilot = a;
        opts.kinematics = LegKinematics::default_for(a);
    }
    if let Some(k) = kinematics {
        opts.kinematics = k;
    }
    let mission = waypoints::build_mission(plan, &opts)?;
    wpl::check_items(&mission.items)?;
    let hz = m.mission.setpoint_hz;
    let stream = setpoints::setpoints(plan, opts.start_s, hz, [0.0; 3]);
    let limits = setpoints::check_limits(plan, &stream)?;
    Ok(Exports {
        mission,
        setpoints: stream,
        limits,
        setpoint_hz: hz,
        kinematics: opts.kinematics,
    })
}

/// What a dry run did, for the human summary.
#[derive(Debug, Clone)]
pub struct DryRunReport {
    pub(crate) mission_name: String,
    pub scheme: Scheme,
    pub autopilot: Autopilot,
    pub avg_throughput_bps: f64,
    pub avg_delay_slots: f64,
    pub waypoints: usize,
    pub items: usize,
    pub setpoints: usize,
    pub setpoint_hz: f64,
    pub limits: LimitsUsed,
    pub v_max_mps: f64,
    pub a_max_mps2: f64,
    pub(crate) max_leg_speed_mps: f64,
    pub worst_deviation_m: f64,
    /// The modelled stop at the final waypoint after the last data slot
    /// ([`MissionPlan::final_stop_deviation_m`]), metres, and that slot's time, seconds.
    pub final_stop_deviation_m: f64,
    pub horizon_end_s: f64,
    /// The plan's speed at its final slot N+1, m/s.
    pub final_speed_mps: f64,
    pub tolerance_m: f64,
    /// Why the modelled mission-mode flight strays beyond the tolerance, when it does.
    pub mission_mode_note: Option<String>,
    /// The vehicle parameters the dry run used, when given ([`DryRunVehicle::summary`]).
    pub vehicle: Option<String>,
    pub out_dir: PathBuf,
    pub files: Vec<PathBuf>,
}

impl fmt::Display for DryRunReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ap = match self.autopilot {
            Autopilot::Ardupilot => "ArduPilot",
            Autopilot::Px4 => "PX4",
        };
        writeln!(f, "mission      {}", self.mission_name)?;
        writeln!(f, "scheme       {}", self.scheme)?;
        writeln!(
            f,
            "throughput   {:.6e} bit/s average (delay {:.3} slots)",
            self.avg_throughput_bps, self.avg_delay_slots
        )?;
        writeln!(
            f,
            "waypoints    {} ({} {ap} mission items), legs within {:.3} m of the plan (tolerance {} m), fastest leg {:.3} m/s",
            self.waypoints, self.items, self.worst_deviation_m, self.tolerance_m, self.max_leg_speed_mps
        )?;
        if let Some(note) = &self.mission_mode_note {
            writeln!(f, "note         {note}")?;
        }
        // Only when it is the one figure beyond the tolerance (a plan whose legs already stray
        // has its note, and its stop strays with it).
        if self.worst_deviation_m <= self.tolerance_m
            && self.final_stop_deviation_m > self.tolerance_m
        {
            writeln!(
                f,
                "final stop   mission mode's last waypoint brings the vehicle to rest after the \
                 last data slot (t = {} s), up to {:.3} m from the plan, which still moves at \
                 {:.3} m/s; no data is planned there",
                milli(self.horizon_end_s),
                self.final_stop_deviation_m,
                self.final_speed_mps
            )?;
        }
        if let Some(v) = &self.vehicle {
            writeln!(f, "vehicle      {v}")?;
        }
        writeln!(
            f,
            "setpoints    {} at {} Hz",
            self.setpoints, self.setpoint_hz
        )?;
        writeln!(
            f,
            "max speed    {:.3} m/s (V_max {} m/s), max acceleration {:.3} m/s² (A_max {} m/s²)",
            self.limits.max_speed_mps,
            milli(self.v_max_mps),
            self.limits.max_accel_mps2,
            milli(self.a_max_mps2)
        )?;
        write!(f, "files        {}", self.out_dir.display())?;
        for p in &self.files {
            write!(
                f,
                "\n  {}",
                p.file_name().map_or(p.display().to_string(), |n| n
                    .to_string_lossy()
                    .into_owned())
            )?;
        }
        Ok(())
    }
}

/// Checks, builds and writes every export of `plan` into `out_dir`.
pub fn dry_run(
    plan: &Plan,
    out_dir: &Path,
    autopilot: Option<Autopilot>,
) -> Result<DryRunReport, ExportError> {
    dry_run_for(plan, out_dir, autopilot, None)
}

/// [`dry_run`], the mission's legs modelled with `vehicle`'s parameters when given.
pub fn dry_run_for(
    plan: &Plan,
    out_dir: &Path,
    autopilot: Option<Autopilot>,
    vehicle: Option<&DryRunVehicle>,
) -> Result<DryRunReport, ExportError> {
    let ex = prepare_with(plan, autopilot, vehicle.map(|v| v.kinematics))?;
    let files = write_dir(plan, &ex, out_dir)?;
    let m = &plan.parameters;
    Ok(DryRunReport {
        mission_name: m.name.clone(),
        scheme: plan.summary.scheme,
        autopilot: ex.mission.autopilot,
        avg_throughput_bps: plan.summary.avg_throughput_bps,
        avg_delay_slots: plan.summary.avg_delay_slots,
        waypoints: ex.mission.waypoints.len(),
        items: ex.mission.items.len(),
        setpoints: ex.setpoints.len(),
        setpoint_hz: ex.setpoint_hz,
        limits: ex.limits,
        v_max_mps: m.vehicle.v_max_mps,
        a_max_mps2: m.vehicle.a_max_mps2,
        max_leg_speed_mps: ex.mission.max_speed_mps(),
        worst_deviation_m: ex.mission.worst_deviation_m,
        final_stop_deviation_m: ex.mission.final_stop_deviation_m,
        horizon_end_s: ex.mission.horizon_end_s,
        final_speed_mps: plan.slots.last().map_or(0.0, |s| s.vx_mps.hypot(s.vy_mps)),
        tolerance_m: ex.mission.tolerance_m,
        mission_mode_note: mission_mode_note(&ex, vehicle),
        vehicle: vehicle.map(|v| v.summary.clone()),
        out_dir: out_dir.to_path_buf(),
        files,
    })
}

/// Writes all [`FILES`] into `out_dir` atomically: into a fresh temporary folder next to it,
/// then renamed into place. An existing `out_dir` is replaced only if it holds nothing but
/// files of a previous export (so a mistyped `--out` cannot delete someone's data).
pub fn write_dir(plan: &Plan, ex: &Exports, out_dir: &Path) -> Result<Vec<PathBuf>, ExportError> {
    let contents = render_all(plan, ex)?;
    let out_err = |message: String| ExportError::OutDir {
        path: out_dir.display().to_string(),
        message,
    };
    let name = out_dir
        .file_name()
        .ok_or_else(|| out_err("has no folder name".into()))?
        .to_string_lossy()
        .into_owned();
    let parent = match out_dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if out_dir.exists() {
        if !out_dir.is_dir() {
            return Err(out_err("exists and is not a folder".into()));
        }
        let entries = std::fs::read_dir(out_dir).map_err(|e| out_err(e.to_string()))?;
        for e in entries {
            let e = e.map_err(|e| out_err(e.to_string()))?;
            let f = e.file_name().to_string_lossy().into_owned();
            if !FILES.contains(&f.as_str()) {
                return Err(out_err(format!(
                    "holds {f:?}, which is not a dry-run export: refusing to replace it (choose another --out)"
                )));
            }
        }
    } else if !parent.is_dir() {
        std::fs::create_dir_all(&parent).map_err(|source| ExportError::Io {
            path: parent.display().to_string(),
            source,
        })?;
    }
    let pid = std::process::id();
    let tmp = parent.join(format!(".{name}.partial-{pid}"));
    let old = parent.join(format!(".{name}.previous-{pid}"));
    let _ = std::fs::remove_dir_all(&tmp);
    let result = (|| {
        std::fs::create_dir(&tmp).map_err(|source| ExportError::Io {
            path: tmp.display().to_string(),
            source,
        })?;
        for (file, text) in FILES.iter().zip(&contents) {
            let p = tmp.join(file);
            std::fs::write(&p, text).map_err(|source| ExportError::Io {
                path: p.display().to_string(),
                source,
            })?;
        }
        let had_old = out_dir.exists();
        if had_old {
            std::fs::rename(out_dir, &old).map_err(|source| ExportError::Io {
                path: out_dir.display().to_string(),
                source,
            })?;
        }
        if let Err(source) = std::fs::rename(&tmp, out_dir) {
            if had_old {
                let _ = std::fs::rename(&old, out_dir);
            }
            return Err(ExportError::Io {
                path: out_dir.display().to_string(),
                source,
            });
        }
        if had_old {
            let _ = std::fs::remove_dir_all(&old);
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result?;
    Ok(FILES.iter().map(|f| out_dir.join(f)).collect())
}

/// Every file's contents, in [`FILES`] order.
pub(crate) fn render_all(plan: &Plan, ex: &Exports) -> Result<Vec<String>, ExportError> {
    Ok(vec![
        plan_json(plan)?,
        wpl::to_wpl_string(&ex.mission.items),
        qgc_plan(plan, &ex.mission)?,
        waypoints_csv(&ex.mission),
        setpoints_csv(&ex.setpoints),
        geojson(plan, &ex.mission)?,
        plan_svg(plan, &ex.mission)?,
    ])
}

/// plan.json: the planner's Plan, unchanged (serde).
pub(crate) fn plan_json(plan: &Plan) -> Result<String, ExportError> {
    serde_json::to_string_pretty(plan).map_err(|e| ExportError::Serialise {
        what: "plan.json",
        message: e.to_string(),
    })
}

fn num(v: f64) -> Value {
    // NaN params are written as null (QGC's convention); serde_json does the same for inf.
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

/// mission.plan: QGroundControl plan JSON (fileType Plan, mission version 2, SimpleItems).
/// ArduPilot's home item is not an item in a .plan: it is `plannedHomePosition`.
pub(crate) fn qgc_plan(plan: &Plan, mp: &MissionPlan) -> Result<String, ExportError> {
    let firmware = match mp.autopilot {
        Autopilot::Ardupilot => 3, // MAV_AUTOPILOT_ARDUPILOTMEGA
        Autopilot::Px4 => 12,      // MAV_AUTOPILOT_PX4
    };
    let skip = usize::from(mp.autopilot == Autopilot::Ardupilot);
    let mut items = Vec::new();
    for (k, it) in mp.items.iter().skip(skip).enumerate() {
        let global = it.frame != mavlink::dialects::common::MavFrame::MAV_FRAME_MISSION;
        let (p5, p6) = if global {
            (it.x as f64 * 1e-7, it.y as f64 * 1e-7)
        } else {
            (it.x as f64, it.y as f64)
        };
        let params = [
            it.param1 as f64,
            it.param2 as f64,
            it.param3 as f64,
            it.param4 as f64,
            p5,
            p6,
            it.z as f64,
        ];
        let mut o = json!({
            "type": "SimpleItem",
            "command": it.command.to_u32().unwrap_or(0),
            "frame": it.frame.to_u32().unwrap_or(0),
            "params": params.iter().map(|&v| num(v)).collect::<Vec<_>>(),
            "autoContinue": it.autocontinue != 0,
            "doJumpId": k + 1,
        });
        if global {
            o["Altitude"] = num(it.z as f64);
            o["AltitudeMode"] = json!(1); // QGC AltMode: Relative (frame 3)
            o["AMSLAltAboveTerrain"] = Value::Null;
        }
        items.push(o);
    }
    let speed = mp.mean_speed_mps().max(0.1);
    let doc = json!({
        "fileType": "Plan",
        "version": 1,
        "groundStation": "skyrelay",
        "mission": {
            "version": 2,
            "firmwareType": firmware,
            "vehicleType": 2, // MAV_TYPE_QUADROTOR
            "cruiseSpeed": speed,
            "hoverSpeed": speed,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [mp.home.lat_deg, mp.home.lon_deg, mp.home.alt_m],
            "items": items,
        },
        "geoFence": { "circles": [], "polygons": [], "version": 2 },
        "rallyPoints": { "points": [], "version": 2 },
        "skyrelay": {
            "mission": plan.parameters.name,
            "scheme": plan.summary.scheme.as_str(),
            "waypointArrival_s": mp.waypoints.iter().map(|w| json!({"seq": w.seq, "arrival_s": w.arrival_s})).collect::<Vec<_>>(),
        },
    });
    serde_json::to_string_pretty(&doc).map_err(|e| ExportError::Serialise {
        what: "mission.plan",
        message: e.to_string(),
    })
}

/// waypoints.csv: one row per NAV_WAYPOINT with its planned timing.
pub(crate) fn waypoints_csv(mp: &MissionPlan) -> String {
    let mut s = String::from("seq,arrival_s,lat_deg,lon_deg,rel_alt_m,x_m,y_m,speed_mps,hold_s\n");
    for w in &mp.waypoints {
        let _ = writeln!(
            s,
            "{},{:.3},{:.7},{:.7},{:.3},{:.3},{:.3},{:.4},{:.3}",
            w.seq,
            w.arrival_s,
            w.lat_deg,
            w.lon_deg,
            w.rel_alt_m,
            w.x_m,
            w.y_m,
            w.speed_mps,
            w.hold_s
        );
    }
    s
}

/// setpoints.csv: the stream, NED relative to S (add S's offset from the EKF origin to fly it).
pub(crate) fn setpoints_csv(stream: &[Setpoint]) -> String {
    let mut s =
        String::from("t_s,north_m,east_m,down_m,vn_mps,ve_mps,vd_mps,an_mps2,ae_mps2,ad_mps2\n");
    for p in stream {
        let _ = writeln!(
            s,
            "{:.3},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.6},{:.6},{:.6}",
            p.t_s,
            p.pos_ned[0],
            p.pos_ned[1],
            p.pos_ned[2],
            p.vel_ned[0],
            p.vel_ned[1],
            p.vel_ned[2],
            p.acc_ned[0],
            p.acc_ned[1],
            p.acc_ned[2]
        );
    }
    s
}

/// trajectory.geojson: the planned path (LineString, a time per vertex), the mission legs
/// and the waypoints, for map review. Coordinates [lon, lat, alt AMSL].
pub fn geojson(plan: &Plan, mp: &MissionPlan) -> Result<String, ExportError> {
    let m = &plan.parameters;
    let frame = LocalFrame::from_mission(m);
    let coord = |x: f64, y: f64| {
        let g = frame.plan_to_geodetic(x, y);
        json!([
            round7(g.lon_deg),
            round7(g.lat_deg),
            (g.alt_m * 1e3).round() / 1e3
        ])
    };
    let path: Vec<Value> = plan.slots.iter().map(|s| coord(s.x_m, s.y_m)).collect();
    let times: Vec<f64> = plan.slots.iter().map(|s| s.t_s).collect();
    let legs: Vec<Value> = mp.waypoints.iter().map(|w| coord(w.x_m, w.y_m)).collect();
    let mut features = vec![
        json!({
            "type": "Feature",
            "properties": {"name": "planned path", "mission": m.name, "scheme": plan.summary.scheme.as_str(), "times_s": times},
            "geometry": {"type": "LineString", "coordinates": path},
        }),
        json!({
            "type": "Feature",
            "properties": {"name": "mission legs", "tolerance_m": mp.tolerance_m, "worst_deviation_m": mp.worst_deviation_m, "final_stop_deviation_m": mp.final_stop_deviation_m},
            "geometry": {"type": "LineString", "coordinates": legs},
        }),
    ];
    for w in &mp.waypoints {
        features.push(json!({
            "type": "Feature",
            "properties": {"name": format!("waypoint {}", w.seq), "seq": w.seq, "arrival_s": w.arrival_s, "hold_s": w.hold_s, "speed_mps": w.speed_mps},
            "geometry": {"type": "Point", "coordinates": coord(w.x_m, w.y_m)},
        }));
    }
    let src = m.site.source;
    features.push(json!({
        "type": "Feature",
        "properties": {"name": "S (backhaul terminal)"},
        "geometry": {"type": "Point", "coordinates": [src.lon_deg, src.lat_deg, src.alt_m]},
    }));
    let d = frame.local_to_geodetic([m.destination_distance_m(), 0.0, 0.0]);
    features.push(json!({
        "type": "Feature",
        "properties": {"name": "D (user terminal)"},
        "geometry": {"type": "Point", "coordinates": [round7(d.lon_deg), round7(d.lat_deg), src.alt_m]},
    }));
    let doc = json!({"type": "FeatureCollection", "features": features});
    serde_json::to_string(&doc).map_err(|e| ExportError::Serialise {
        what: "trajectory.geojson",
        message: e.to_string(),
    })
}

fn round7(v: f64) -> f64 {
    (v * 1e7).round() / 1e7
}

/// plan.svg: x(t) and y(t) with the mission's waypoints (like the paper's trajectory figures),
/// the relay queue Q(t), and both links' rates over time.
pub(crate) fn plan_svg(plan: &Plan, mp: &MissionPlan) -> Result<String, ExportError> {
    use plotters::style::{Color, RGBColor, BLACK, BLUE, CYAN, GREEN, MAGENTA, RED};
    let slots = &plan.slots;
    let t0 = slots.first().map_or(0.0, |s| s.t_s);
    let t1 = plan.end_time_s().max(t0 + 1e-3);
    let title = format!(
        "{} — {} — {:.4e} bit/s average throughput",
        plan.parameters.name, plan.summary.scheme, plan.summary.avg_throughput_bps
    );
    let series = |f: fn(&Slot) -> f64| slots.iter().map(|s| (s.t_s, f(s))).collect::<Vec<_>>();
    let dist = plan.parameters.destination_distance_m();

    // (a) trajectory.
    let legs: Vec<(f64, f64)> = mp
        .waypoints
        .iter()
        .flat_map(|w| [(w.arrival_s, w.x_m), (w.departure_s(), w.x_m)])
        .collect();
    let trajectory = Panel::new(
        "position (m)",
        plot::span(slots.iter().flat_map(|s| [s.x_m, s.y_m]).chain([0.0, dist])),
        vec![
            Line::new("x(t): toward D", BLUE, 1, series(|s| s.x_m)),
            Line::new("y(t)", GREEN, 1, series(|s| s.y_m)),
            Line::new(
                format!("mission legs x ({} waypoints)", mp.waypoints.len()),
                RED,
                1,
                legs,
            )
            .with_dots(mp.waypoints.iter().map(|w| (w.arrival_s, w.x_m)).collect()),
            Line::new("D", BLACK.mix(0.4), 1, vec![(t0, dist), (t1, dist)]),
        ],
    );

    // (b) queue.
    let (_, qhi) = plot::span(slots.iter().map(|s| s.queue_bits / 1e6).chain([0.0]));
    let queue = Panel::new(
        "queue Q (Mbit)",
        (0.0, qhi.max(1e-3)),
        vec![Line::new(
            "Q(t)",
            MAGENTA,
            1,
            series(|s| s.queue_bits / 1e6),
        )],
    );

    // (c) rates.
    let (_, rhi) = plot::span(
        slots
            .iter()
            .flat_map(|s| [s.r_fso_bps, s.r_rf_bps, s.c_sr_bps, s.c_rd_bps])
            .map(|v| v / 1e6)
            .chain([0.0]),
    );
    let rates = Panel::new(
        "rate (Mbit/s)",
        (0.0, rhi.max(1e-3)),
        vec![
            Line::new("R_FSO (S→R link)", BLUE, 1, series(|s| s.r_fso_bps / 1e6)),
            Line::new("R_RF (R→D link)", RED, 1, series(|s| s.r_rf_bps / 1e6)),
            Line::new("C_SR (planned)", CYAN, 1, series(|s| s.c_sr_bps / 1e6)),
            Line::new(
                "C_RD (planned)",
                RGBColor(255, 140, 0),
                1,
                series(|s| s.c_rd_bps / 1e6),
            ),
        ],
    );
    plot::stacked_svg(&title, "t (s)", (t0, t1), &[trajectory, queue, rates])
        .map_err(ExportError::Plot)
}

/// `x` rounded to three decimals for display, without trailing zeros (10, 7.807): a clamped
/// V_max such as (g·tan θ − A_max)/k prints as 7.807, not 7.806649999999998.
fn milli(x: f64) -> f64 {
    (x * 1e3).round() / 1e3
}
