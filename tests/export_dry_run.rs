//! The dry-run exports: every file written, loadable by third-party parsers (pymavlink for the
//! .waypoints, a JSON schema for QGC's .plan), nothing written in part on error.

mod common;

use num_traits::ToPrimitive;
use skyrelay::autopilot::Autopilot;
use skyrelay::mission::export::{self, ExportError, FILES};
use skyrelay::trajectory::Plan;
use std::path::Path;

fn schema() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/qgc-plan.schema.json")
}

fn check_all_files(plan: &Plan, out: &Path, autopilot: Autopilot) {
    for f in FILES {
        let p = out.join(f);
        assert!(
            p.is_file() && std::fs::metadata(&p).unwrap().len() > 0,
            "{f} missing or empty"
        );
    }
    let ex = export::prepare(plan, Some(autopilot)).unwrap();

    // plan.json: the plan unchanged.
    let back: Plan =
        serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
    assert_eq!(&back, plan);

    // mission.waypoints through pymavlink.
    let py = common::mavwp_load(&out.join("mission.waypoints"));
    assert_eq!(py.len(), ex.mission.items.len());
    for (a, b) in ex.mission.items.iter().zip(&py) {
        assert_eq!(b.command, a.command.to_u32().unwrap(), "seq {}", a.seq);
        assert_eq!(b.frame, a.frame.to_u32().unwrap(), "seq {}", a.seq);
        assert!((b.x - a.x as f64 * 1e-7).abs() < 1e-7, "seq {}", a.seq);
        assert!((b.y - a.y as f64 * 1e-7).abs() < 1e-7, "seq {}", a.seq);
        assert!((b.z - a.z as f64).abs() < 1e-4, "seq {}", a.seq);
    }
    // Waypoint coordinates in the file are the plan's positions to 1e-7°.
    let frame = skyrelay::mission::geo::LocalFrame::from_mission(&plan.parameters);
    for w in &ex.mission.waypoints {
        let g = frame.plan_to_geodetic(w.x_m, w.y_m);
        let b = &py[w.seq as usize];
        assert!((b.x - g.lat_deg).abs() <= 0.51e-7 && (b.y - g.lon_deg).abs() <= 0.51e-7);
    }

    // mission.plan against the schema; the schema itself rejects a broken file.
    let plan_path = out.join("mission.plan");
    assert_eq!(common::jsonschema_errors(&plan_path, &schema()), None);
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plan_path).unwrap()).unwrap();
    let fw = match autopilot {
        Autopilot::Ardupilot => 3,
        Autopilot::Px4 => 12,
    };
    assert_eq!(doc["mission"]["firmwareType"], fw);
    let n_items = doc["mission"]["items"].as_array().unwrap().len();
    let home = usize::from(autopilot == Autopilot::Ardupilot);
    assert_eq!(n_items + home, ex.mission.items.len());
    // PX4's NaN yaw is written as null; ArduPilot items carry no NaN.
    let yaw = &doc["mission"]["items"][0]["params"][3];
    match autopilot {
        Autopilot::Px4 => assert!(yaw.is_null(), "NaN yaw as null: {yaw}"),
        Autopilot::Ardupilot => assert_eq!(yaw, 0.0),
    }
    let mut broken = doc.clone();
    broken["mission"]["items"][1]["params"] = serde_json::json!([1, 2]);
    broken.as_object_mut().unwrap().remove("fileType");
    let bp = out.parent().unwrap().join("broken.plan");
    std::fs::write(&bp, broken.to_string()).unwrap();
    let errs = common::jsonschema_errors(&bp, &schema()).expect("broken plan must fail the schema");
    assert!(
        errs.contains("fileType") && errs.contains("params"),
        "{errs}"
    );

    // CSVs: header + one row per waypoint / setpoint.
    let wcsv = std::fs::read_to_string(out.join("waypoints.csv")).unwrap();
    assert_eq!(wcsv.lines().count(), 1 + ex.mission.waypoints.len());
    assert!(wcsv.starts_with("seq,arrival_s,lat_deg,lon_deg,rel_alt_m,x_m,y_m,speed_mps,hold_s\n"));
    let scsv = std::fs::read_to_string(out.join("setpoints.csv")).unwrap();
    assert_eq!(scsv.lines().count(), 1 + ex.setpoints.len());
    assert_eq!(ex.setpoints.len(), 200 * 10 + 1);

    // GeoJSON: the path has one vertex per slot and one time per vertex.
    let gj: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("trajectory.geojson")).unwrap())
            .unwrap();
    let path = &gj["features"][0];
    assert_eq!(path["geometry"]["type"], "LineString");
    assert_eq!(
        path["geometry"]["coordinates"].as_array().unwrap().len(),
        plan.slots.len()
    );
    assert_eq!(
        path["properties"]["times_s"].as_array().unwrap().len(),
        plan.slots.len()
    );

    let svg = std::fs::read_to_string(out.join("plan.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("queue Q (Mbit)") && svg.contains("R_FSO"));
}

/// A plan within both autopilots' default speed and acceleration: no parameter is named, and
/// any note left is the modelled vehicle's own lag, with its distance and time.
#[test]
fn dry_run_note_names_no_parameter_for_a_plan_within_the_defaults() {
    use skyrelay::mission::synthetic::{plan_from_accelerations, transfer_accelerations};
    let m = common::mission("[vehicle]\nv_max_mps = 8.0\na_max_mps2 = 2.0\n");
    // 600 m out along S–D and back, rest to rest.
    let mut acc = transfer_accelerations(600.0, 8.0, 2.0, m.horizon.slot_s, 100, 8);
    acc.extend(acc.clone().iter().map(|a| [-a[0], -a[1]]));
    let plan = plan_from_accelerations(&m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc);
    let dir = tempfile::tempdir().unwrap();
    for ap in [Autopilot::Ardupilot, Autopilot::Px4] {
        let r = export::dry_run(&plan, &dir.path().join("out"), Some(ap)).unwrap();
        let within = r.worst_deviation_m <= r.tolerance_m;
        match r.mission_mode_note.as_deref() {
            None => assert!(within, "{ap:?}: no note at {} m", r.worst_deviation_m),
            Some(note) => {
                assert!(!within, "{ap:?}: a note within the tolerance: {note}");
                assert!(
                    !note.contains("beyond") && note.contains("strays") && note.contains("guided"),
                    "{ap:?}: {note}"
                );
                assert!(
                    note.contains(&format!("{:.3} m", r.worst_deviation_m)),
                    "{note}"
                );
            }
        }
    }
}

#[test]
fn dry_run_writes_every_file_loadable_by_third_parties() {
    let m = common::mission("");
    let plan = common::synthetic_plan(&m);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let report = export::dry_run(&plan, &out, None).unwrap();
    check_all_files(&plan, &out, Autopilot::Ardupilot);
    let text = report.to_string();
    for s in [
        "scheme",
        "static",
        "waypoints",
        "setpoints",
        "max speed",
        "plan.svg",
    ] {
        assert!(text.contains(s), "summary lacks {s:?}:\n{text}");
    }
    assert!(report.limits.max_speed_mps <= m.vehicle.v_max_mps * (1.0 + 1e-6));
    // ArduPilot legs are timed with ArduCopter 4.5.7's default kinematics (WPNAV_ACCEL
    // 2.5 m/s², WPNAV_JERK 1 m/s³): this 50 m/s, 5 m/s² plan is beyond them, and the reported
    // deviation is the modelled vehicle's distance to the plan, not the tolerance.
    assert!(
        report.worst_deviation_m.is_finite() && report.worst_deviation_m > m.mission.tolerance_m
    );
    // The summary says why, naming the parameters the plan exceeds and what `run` does.
    let note = report.mission_mode_note.as_deref().unwrap_or_default();
    for s in [
        "WPNAV_SPEED 10.000 m/s",
        "WPNAV_ACCEL 2.500 m/s²",
        "exit 4",
        "clamp",
    ] {
        assert!(note.contains(s), "note lacks {s:?}: {note:?}");
    }
    assert!(text.contains(&format!("note         {note}")), "{text}");

    // A second run replaces the folder of the first (and leaves no temporary folder behind).
    let out_px4 = dir.path().join("out");
    let px4 = export::dry_run(&plan, &out_px4, Some(Autopilot::Px4)).unwrap();
    check_all_files(&plan, &out_px4, Autopilot::Px4);
    let note = px4.mission_mode_note.as_deref().unwrap_or_default();
    for s in ["MPC_XY_VEL_MAX 12.000 m/s", "MPC_ACC_HOR 3.000 m/s²"] {
        assert!(note.contains(s), "note lacks {s:?}: {note:?}");
    }
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn nothing_written_in_part_on_error() {
    let m = common::mission("");
    let good = common::synthetic_plan(&m);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");

    // A plan 1 % over A_max at slot 30: an error naming slot and value, no folder.
    let mut bad = good.clone();
    bad.slots[30].ax_mps2 = 5.05;
    let e = export::dry_run(&bad, &out, None).unwrap_err();
    assert!(matches!(e, ExportError::Limits(_)), "{e}");
    assert!(
        e.to_string().contains("slot 30") && e.to_string().contains("5.05"),
        "{e}"
    );
    assert!(!out.exists());

    // A previous export stays whole when the next one fails (a slot that is not finite).
    export::dry_run(&good, &out, None).unwrap();
    let before = std::fs::read_to_string(out.join("mission.waypoints")).unwrap();
    let mut tight = good.clone();
    tight.slots[12].x_m = f64::NAN;
    let e = export::dry_run(&tight, &out, None).unwrap_err();
    assert!(matches!(e, ExportError::Waypoints(_)), "{e}");
    assert!(e.to_string().contains("slot"), "{e}");
    assert_eq!(
        std::fs::read_to_string(out.join("mission.waypoints")).unwrap(),
        before
    );
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");

    // A folder holding someone else's file is not replaced.
    let other = dir.path().join("notes");
    std::fs::create_dir(&other).unwrap();
    std::fs::write(other.join("flight-notes.txt"), "keep me").unwrap();
    let e = export::dry_run(&good, &other, None).unwrap_err();
    assert!(e.to_string().contains("flight-notes.txt"), "{e}");
    assert_eq!(
        std::fs::read_to_string(other.join("flight-notes.txt")).unwrap(),
        "keep me"
    );
    assert!(!other.join("plan.json").exists());
}

/// `skyrelay ARGS` from the crate's root: (exit code, stdout, stderr).
fn cli(args: &[&str]) -> (i32, String, String) {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_skyrelay"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `skyrelay run MISSION --dry-run ARGS`.
fn dry_run_cli(mission: &str, args: &[&str]) -> (i32, String, String) {
    cli(&[&["run", mission, "--dry-run"], args].concat())
}

/// The legs figure of a dry-run summary ("legs within X m of the plan").
fn legs_within_m(stdout: &str) -> f64 {
    let rest = stdout.split("legs within ").nth(1).expect(stdout);
    rest.split(' ').next().unwrap().parse().unwrap()
}

/// `--params FILE` does in a dry run what `run` does with the vehicle's parameters: refuse a
/// plan beyond its limits (exit 4, nothing written), or clamp V_max / A_max and model the legs
/// with the file's kinematics.
#[test]
fn dry_run_with_a_parameter_file_checks_and_models_the_vehicle() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out_s = out.to_str().unwrap();
    let mission = "missions/paper-default.toml";
    let ac = "tests/data/arducopter-4.5.7.parm";

    // Refused: the 50 m/s, 5 m/s² plan is beyond ArduCopter's WPNAV_SPEED / WPNAV_ACCEL.
    let (code, stdout, stderr) = dry_run_cli(mission, &["--params", ac, "--out", out_s]);
    assert_eq!(code, 4, "{stdout}\n{stderr}");
    for s in [
        "WPNAV_SPEED = 1000",
        "WPNAV_ACCEL = 250",
        ac,
        "nothing written",
    ] {
        assert!(stderr.contains(s), "stderr lacks {s:?}:\n{stderr}");
    }
    assert!(!out.exists(), "a refused dry run wrote {}", out.display());

    // Clamped: planned at 10 m/s and 2.5 m/s², within the limits, the file named.
    let (code, stdout, stderr) = dry_run_cli(
        mission,
        &["--params", ac, "--vehicle-limits", "clamp", "--out", out_s],
    );
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(
        stderr.contains("vehicle.v_max_mps 50 -> 10 m/s (WPNAV_SPEED = 1000)"),
        "{stderr}"
    );
    assert!(
        stdout.contains(&format!("vehicle      parameters from {ac}: speed"))
            && stdout.contains("within the limits"),
        "{stdout}"
    );
    let plan: Plan =
        serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap()).unwrap();
    assert_eq!(plan.parameters.vehicle.v_max_mps, 10.0);
    assert_eq!(plan.parameters.vehicle.a_max_mps2, 2.5);
    assert!(plan.summary.avg_throughput_bps > 0.0);

    // The file's kinematics model the legs: the same 50 m/s plan is within a vehicle allowed
    // 50 m/s, 5 m/s² and 45° (the default's WPNAV_JERK kept), and its mission mode strays far
    // less than with the defaults' 2.5 m/s².
    let fast_file = dir.path().join("fast.parm");
    let fast: String = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(ac))
        .unwrap()
        .lines()
        .map(|l| match l.split_whitespace().next() {
            Some("WPNAV_SPEED") => "WPNAV_SPEED 5000\n".to_string(),
            Some("WPNAV_ACCEL") => "WPNAV_ACCEL 500\n".to_string(),
            Some("ANGLE_MAX") => "ANGLE_MAX 4500\n".to_string(),
            _ => format!("{l}\n"),
        })
        .collect();
    std::fs::write(&fast_file, fast).unwrap();
    let (code, with_file, stderr) = dry_run_cli(
        mission,
        &["--params", fast_file.to_str().unwrap(), "--out", out_s],
    );
    assert_eq!(code, 0, "{with_file}\n{stderr}");
    let (code, defaults, stderr) = dry_run_cli(mission, &["--out", out_s]);
    assert_eq!(code, 0, "{defaults}\n{stderr}");
    let (a, b) = (legs_within_m(&with_file), legs_within_m(&defaults));
    assert!(
        a < 0.7 * b,
        "legs within {a} m with the file, {b} m with the defaults"
    );
    assert!(
        with_file.contains("the parameters in") && with_file.contains("WPNAV_JERK 1.000 m/s³"),
        "{with_file}"
    );

    // PX4 (QGroundControl's format) clamped as `run` clamps: for mission mode (the default) to
    // the fastest leg PX4's mission is commanded, 0.9·MPC_XY_VEL_MAX; for guided mode to
    // MPC_XY_VEL_MAX, and the note then says mission mode's legs cannot keep up.
    let px4 = |mode: &str| {
        dry_run_cli(
            mission,
            &[
                "--params",
                "tests/data/px4-1.14.params",
                "--autopilot",
                "px4",
                "--vehicle-limits",
                "clamp",
                "--mode",
                mode,
                "--out",
                out_s,
            ],
        )
    };
    let (code, stdout, stderr) = px4("mission");
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(
        stderr.contains("vehicle.v_max_mps 12 -> 10.800 m/s (0.9·MPC_XY_VEL_MAX"),
        "{stderr}"
    );
    assert!(stdout.contains("(V_max 10.8"), "{stdout}");
    assert!(!stdout.contains("commands its legs at most"), "{stdout}");
    let (code, stdout, stderr) = px4("guided");
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert!(stdout.contains("(V_max 12 m/s)"), "{stdout}");
    assert!(
        stdout.contains("commands its legs at most 0.9·MPC_XY_VEL_MAX = 10.800 m/s")
            && stdout.contains("11.999 m/s"),
        "{stdout}"
    );
}

#[test]
fn dry_run_parameter_file_errors_are_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.parm");
    std::fs::write(&bad, "WPNAV_SPEED 1000\nWPNAV_ACCEL fast\n").unwrap();
    let bad_s = bad.to_str().unwrap();
    let mission = "missions/paper-default.toml";
    let out = dir.path().join("out");
    let out_s = out.to_str().unwrap();
    let (code, _, stderr) = dry_run_cli(mission, &["--params", bad_s, "--out", out_s]);
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.contains("line 2") && stderr.contains("WPNAV_ACCEL"),
        "{stderr}"
    );
    let (code, _, stderr) = dry_run_cli(
        mission,
        &[
            "--params",
            "tests/data/arducopter-4.5.7.parm",
            "--vehicle-limits",
            "ignore",
            "--out",
            out_s,
        ],
    );
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("allowed: refuse, clamp"), "{stderr}");
    // PX4's file for an ArduPilot mission: none of ArduCopter's parameters in it.
    let (code, _, stderr) = dry_run_cli(
        mission,
        &["--params", "tests/data/px4-1.14.params", "--out", out_s],
    );
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.contains("none of the ArduPilot parameters") && stderr.contains("WPNAV_SPEED"),
        "{stderr}"
    );
    assert!(!out.exists());
    // Flying reads the vehicle's own parameters: --params is for dry runs only.
    let (code, _, stderr) = cli(&[
        "run",
        mission,
        "--connect",
        "udpin:127.0.0.1:9",
        "--params",
        bad_s,
    ]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("--dry-run"), "{stderr}");
}

/// The short mission ends at 8.9 m/s at its final slot N+1, where no data is planned; mission
/// mode's last waypoint stops the vehicle there (ArduCopter's default jerk and acceleration).
/// That stop is reported on its own line, not in the legs figure, which covers the slots that
/// carry data and stays within the tolerance; a plan whose legs already stray (the paper
/// default, beyond ArduCopter's defaults) keeps its note and no final-stop line.
#[test]
fn dry_run_reports_the_stop_after_the_last_data_slot_apart_from_the_legs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out_s = out.to_str().unwrap();
    let (code, stdout, stderr) = dry_run_cli("tests/data/daemon-short.toml", &["--out", out_s]);
    assert_eq!(code, 0, "{stderr}");
    let legs = legs_within_m(&stdout);
    assert!(legs <= 5.0, "legs within {legs} m:\n{stdout}");
    assert!(!stdout.contains("note "), "{stdout}");
    let line = stdout
        .lines()
        .find(|l| l.starts_with("final stop"))
        .unwrap_or_else(|| panic!("no final-stop line:\n{stdout}"));
    let after = line.split("up to ").nth(1).expect(line);
    let stop: f64 = after.split(' ').next().unwrap().parse().unwrap();
    assert!(stop > 5.0 && stop > legs, "{line}");
    assert!(line.contains("(t = 40 s)"), "{line}");
    // The same figures in the library's report and the GeoJSON.
    let text = std::fs::read_to_string(out.join("trajectory.geojson")).unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let props = doc["features"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| &f["properties"])
        .find(|p| p["name"] == "mission legs")
        .unwrap();
    let g_stop = props["final_stop_deviation_m"].as_f64().unwrap();
    let g_legs = props["worst_deviation_m"].as_f64().unwrap();
    assert!(
        (g_stop - stop).abs() < 1e-3 && (g_legs - legs).abs() < 1e-3,
        "{props}"
    );

    let (code, stdout, stderr) = dry_run_cli("missions/paper-default.toml", &["--out", out_s]);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("note ") && !stdout.contains("final stop"),
        "{stdout}"
    );
}
