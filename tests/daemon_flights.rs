//! The daemon (`skyrelay run`) against sitl/mock_autopilot.py with the real planner: short
//! flights (40 s horizons, 20 m flight height) in mission and guided mode, with wind, fog,
//! a refused upload, a lost heartbeat, a signed link and a mission without a start state.
//! Each test is one flight of about a minute.

mod common;

use common::*;
use serde_json::Value;
use std::time::Duration;

/// What one daemon run printed.
struct Flight {
    out: RunOutput,
    status: Vec<Value>,
    summary: Value,
}

impl Flight {
    fn explain(&self, mock: &Mock) -> String {
        format!(
            "exit {:?} after {:?}\n--- daemon stderr (tail)\n{}\n--- mock stderr (tail)\n{}",
            self.out.code,
            self.out.elapsed,
            tail(&self.out.stderr, 40),
            tail(&mock.stderr(), 15)
        )
    }
    /// Status lines from mission time `t0` on (flying only).
    fn status_after(&self, t0: f64) -> impl Iterator<Item = &Value> {
        self.status
            .iter()
            .filter(move |s| s["plan_time_s"].as_f64().is_some_and(|t| t >= t0))
    }
}

fn tail(s: &str, n: usize) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn mission(name: &str) -> String {
    manifest_dir()
        .join("tests/data")
        .join(name)
        .display()
        .to_string()
}

/// Runs `skyrelay run MISSION --connect <mock> --arm --status-json EXTRA...` to its end.
fn fly(mock: &Mock, mission_file: &str, extra: &[&str]) -> Flight {
    let url = mock.url();
    let mut args = vec![
        "--log",
        "info",
        "run",
        mission_file,
        "--connect",
        &url,
        "--arm",
        "--status-json",
    ];
    args.extend_from_slice(extra);
    let out = run_skyrelay(&args, Duration::from_secs(150));
    let mut status = vec![];
    let mut summary = Value::Null;
    for l in out.stdout.lines() {
        let Ok(v) = serde_json::from_str::<Value>(l) else {
            continue;
        };
        match v["type"].as_str() {
            Some("status") => status.push(v),
            Some("summary") => summary = v,
            _ => {}
        }
    }
    Flight {
        out,
        status,
        summary,
    }
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// The mock's log entries of one message type within [t0, t1] (unix seconds).
fn logged(mock: &Mock, ty: &str) -> Vec<Value> {
    mock.messages_of_type(ty)
}

#[test]
fn mission_mode_without_disturbance_tracks_the_plan_and_ends_at_the_horizon() {
    let mock = Mock::start(&["--duration", "150"]);
    let fl = fly(&mock, &mission("daemon-short.toml"), &[]);
    assert!(fl.out.success(), "{}", fl.explain(&mock));
    let s = &fl.summary;
    assert_eq!(s["outcome"], "horizon_end", "{}", fl.explain(&mock));
    assert!(f(&s["flown_s"]) >= 40.0 && f(&s["flown_s"]) < 41.0, "{s}");
    assert_eq!(s["replans"].as_array().map(|a| a.len()), Some(0), "{s}");
    // Tolerance 5 m plus the mock's control lag: V_max 10 m/s x (0.3 s velocity loop + 0.2 s
    // of position-loop settling) = 5 m, plus 3 m for the start: the legs are timed for
    // ArduCopter's S-curves, whose first leg blends in during the approach from home
    // (measured on SITL), while the mock starts it from rest at the start waypoint (10.4 m
    // measured here).
    let bound = 5.0 + 10.0 * 0.5 + 3.0;
    let max = f(&s["tracking_error_max_m"]);
    assert!(max < bound, "max tracking error {max} m >= {bound} m");
    assert!(fl.status.len() >= 38, "{} status lines", fl.status.len());
    for st in &fl.status {
        let e = f(&st["tracking_error_m"]);
        assert!(e < bound, "status {st}");
    }
    // The mock holds the uploaded mission and flew it: the last waypoint is current and the
    // vehicle is near the plan's end point (384 m east at this mission's limits).
    let state = mock.state().expect("mock state");
    let items = state["mission"].as_array().unwrap();
    assert!(items.len() >= 5, "{state}");
    assert_eq!(
        state["current"].as_u64(),
        Some(items.len() as u64 - 1),
        "{state}"
    );
    assert!(state["armed"].as_bool().unwrap());
    // Exactly one upload: MISSION_COUNT of that size.
    let counts = logged(&mock, "MISSION_COUNT");
    assert!(!counts.is_empty());
    assert!(counts
        .iter()
        .all(|c| c["count"].as_u64() == Some(items.len() as u64)));
}

/// A mission file without `vehicle.start` (the planner would start the plan 395 m out, moving
/// at 9 m/s) is planned again from the vehicle's home at rest, so the plan covers the
/// transit: the flight tracks it within the no-disturbance bound and needs no re-plan.
#[test]
fn a_mission_without_a_start_state_is_planned_from_home() {
    let mock = Mock::start(&["--duration", "150"]);
    let fl = fly(&mock, &mission("daemon-free-start.toml"), &[]);
    assert!(fl.out.success(), "{}", fl.explain(&mock));
    let s = &fl.summary;
    assert_eq!(s["outcome"], "horizon_end", "{}", fl.explain(&mock));
    assert!(
        fl.out
            .stderr
            .contains("planned again from the vehicle's home at rest"),
        "{}",
        fl.explain(&mock)
    );
    assert_eq!(s["replans"].as_array().map(|a| a.len()), Some(0), "{s}");
    let bound = 5.0 + 10.0 * 0.5 + 3.0; // as in the no-disturbance flight
    let max = f(&s["tracking_error_max_m"]);
    assert!(max < bound, "max tracking error {max} m >= {bound} m");
}

/// A signed link (MAVLink 2 signing, the mock drops anything unsigned) to a vehicle at system
/// id 7 named with `--target`: the flight runs to the horizon's end on the uploaded mission,
/// every mission message addressed to 7:1.
#[test]
fn signed_flight_to_an_explicit_target_flies_the_mission() {
    let dir = tempfile::tempdir().expect("tmp");
    let key = write_signing_key(dir.path(), "link.key", &[0x3cu8; 32]);
    let key_arg = key.display().to_string();
    let mock = Mock::start(&[
        "--duration",
        "150",
        "--sysid",
        "7",
        "--signing-key",
        &key_arg,
    ]);
    let fl = fly(
        &mock,
        &mission("daemon-short.toml"),
        &["--target", "7:1", "--signing-key", &key_arg],
    );
    assert!(fl.out.success(), "{}", fl.explain(&mock));
    assert_eq!(
        fl.summary["outcome"],
        "horizon_end",
        "{}",
        fl.explain(&mock)
    );
    let state = mock.state().expect("mock state");
    assert!(state["uploads_accepted"].as_u64().unwrap() >= 1, "{state}");
    assert!(state["armed"].as_bool().unwrap(), "{state}");
    let counts = logged(&mock, "MISSION_COUNT");
    assert!(!counts.is_empty());
    for c in &counts {
        assert_eq!(c["target_system"], 7, "{c}");
        assert_eq!(c["target_component"], 1, "{c}");
    }
}

/// Mission mode on PX4, which keeps the current item when a mission is stored while it flies:
/// the drift re-plan is uploaded and made current. (On ArduPilot it is not uploaded: below.)
#[test]
fn wind_drift_replans_within_hold_plus_two_seconds_and_the_error_falls_back() {
    // 5 m/s from the south (drift north = the plan's +y, across the S->D line), starting
    // about 8 s into the flight.
    let mock = Mock::start(&[
        "--duration",
        "150",
        "--personality",
        "px4",
        "--wind",
        "5,0",
        "--wind-after",
        "18",
    ]);
    let fl = fly(&mock, &mission("daemon-short.toml"), &[]);
    assert!(fl.out.success(), "{}", fl.explain(&mock));
    let s = &fl.summary;
    let replans = s["replans"].as_array().expect("replans");
    let drift: Vec<&Value> = replans
        .iter()
        .filter(|r| r["reason"].as_str().unwrap_or("").contains("drift"))
        .collect();
    assert!(
        !drift.is_empty(),
        "no drift re-plan: {s}\n{}",
        fl.explain(&mock)
    );
    let first = drift[0];
    let since = f(&first["drift_since_s"]);
    let at = f(&first["at_s"]);
    // drift_hold_s = 3 in the mission file.
    assert!(
        at - since <= 3.0 + 2.0,
        "re-plan {at} s, drift since {since} s"
    );
    assert!(at - since >= 3.0 - 0.2, "re-plan before the hold: {first}");
    // The error was above drift_m before the re-plan and falls back under it after.
    let above = fl
        .status
        .iter()
        .any(|st| f(&st["tracking_error_m"]) > 25.0 && f(&st["plan_time_s"]) < at);
    assert!(above, "no status line above drift_m before the re-plan");
    let back = fl
        .status_after(at)
        .take(3)
        .any(|st| f(&st["tracking_error_m"]) < 25.0);
    assert!(
        back,
        "error did not fall back under drift_m after the re-plan"
    );
    // The new mission is on the mock, and current: a second upload of a different mission
    // and a DO_SET_MISSION_CURRENT the mock followed.
    assert!(logged(&mock, "MISSION_COUNT").len() >= 2);
    let set_current: Vec<Value> = logged(&mock, "COMMAND_LONG")
        .into_iter()
        .filter(|c| c["command"] == 224)
        .collect();
    assert!(!set_current.is_empty(), "no MAV_CMD_DO_SET_MISSION_CURRENT");
    let state = mock.state().expect("mock state");
    assert!(state["uploads_accepted"].as_u64().unwrap() >= 2, "{state}");
    let has_takeoff = state["mission"]
        .as_array()
        .unwrap()
        .iter()
        .any(|it| it["command"] == 22);
    assert!(
        !has_takeoff,
        "the mock still holds the first mission: {state}"
    );
    assert!(
        f(&first["items_uploaded"]) >= 3.0,
        "items uploaded: {first}"
    );
    // A refinement (a cold multi-start re-plan, min_interval_s after the warm drift re-plan)
    // ran: kept only if it beat the flying plan by replan.refine_gain, else counted.
    let refined: Vec<&Value> = replans
        .iter()
        .filter(|r| r["reason"].as_str().unwrap_or("").contains("refine"))
        .collect();
    let rejected = s["refinements_rejected"]
        .as_u64()
        .expect("refinements_rejected");
    assert!(
        !refined.is_empty() || rejected >= 1,
        "no refinement after the drift re-plan: {s}\n{}",
        fl.explain(&mock)
    );
    for r in refined {
        assert!(
            f(&r["at_s"]) >= at + 5.0 - 0.2,
            "refinement before min_interval_s: {r}"
        );
    }
}

/// Mission mode on ArduPilot under the same wind: the drift re-plan falls due, but every item
/// stored while AUTO flies restarts the leg (ArduCopter 4.5.7; the mock now slows down as
/// the SITL did), so nothing is uploaded: one MISSION_COUNT, no leg restart, the vehicle flies
/// its mission to the horizon's end and the deferral is logged.
#[test]
fn ardupilot_mission_mode_uploads_no_drift_replan_while_auto_flies() {
    let mock = Mock::start(&["--duration", "150", "--wind", "5,0", "--wind-after", "18"]);
    let fl = fly(&mock, &mission("daemon-short.toml"), &[]);
    assert!(fl.out.success(), "{}", fl.explain(&mock));
    let s = &fl.summary;
    assert_eq!(s["outcome"], "horizon_end", "{}", fl.explain(&mock));
    let above = fl
        .status
        .iter()
        .filter(|st| f(&st["tracking_error_m"]) > 25.0)
        .count();
    assert!(
        above >= 4,
        "the drift never held above drift_m: {above} status lines"
    );
    let deferred = fl
        .out
        .stderr
        .lines()
        .filter(|l| l.contains("re-plan not uploaded") && l.contains("reason=drift"))
        .count();
    assert!(deferred >= 1, "no deferral logged\n{}", fl.explain(&mock));
    assert_eq!(
        s["replans"].as_array().map(|a| a.len()),
        Some(0),
        "{s}\n{}",
        fl.explain(&mock)
    );
    assert_eq!(logged(&mock, "MISSION_COUNT").len(), 1, "uploads");
    let state = mock.state().expect("mock state");
    assert_eq!(state["restarts_total"].as_u64(), Some(0), "{state}");
    assert_eq!(state["uploads_accepted"].as_u64(), Some(1), "{state}");
}

#[test]
fn fog_mid_flight_replans_and_the_remaining_plan_moves_toward_the_source() {
    // FSO_VIS 0.8 km -> 0.2 km about 17 s into the flight (mock time 28 s).
    let mock = Mock::start(&[
        "--duration",
        "150",
        "--estimates",
        "0:FSO_VIS=0.8,28:FSO_VIS=0.2",
    ]);
    let fl = fly(&mock, &mission("daemon-fog.toml"), &[]);
    assert!(fl.out.success(), "{}", fl.explain(&mock));
    let s = &fl.summary;
    let replans = s["replans"].as_array().expect("replans");
    let fog: Vec<&Value> = replans
        .iter()
        .filter(|r| r["reason"].as_str().unwrap_or("").contains("visibility"))
        .collect();
    assert_eq!(fog.len(), 1, "one visibility re-plan expected: {s}");
    let r = fog[0];
    let before = f(&r["mean_distance_before_m"]);
    let after = f(&r["mean_distance_after_m"]);
    assert!(
        after < before - 5.0,
        "remaining plan's mean distance from S: before {before} m, after {after} m"
    );
    assert!(f(&r["avg_throughput_bps"]) > 0.0);
    assert!(s["estimates_received"].as_u64().unwrap() >= 10, "{s}");
    // The last estimate shown in the status is the fog value.
    let last = fl.status.last().unwrap();
    assert_eq!(last["last_estimate"]["name"], "FSO_VIS");
    assert!((f(&last["last_estimate"]["value"]) - 0.2).abs() < 1e-6);
}

#[test]
fn guided_mode_streams_within_limits_at_rate_without_a_jump_at_a_replan() {
    let mock = Mock::start(&[
        "--duration",
        "150",
        "--estimates",
        "0:FSO_VIS=0.8,28:FSO_VIS=0.2",
    ]);
    let fl = fly(&mock, &mission("daemon-fog.toml"), &["--mode", "guided"]);
    assert!(fl.out.success(), "{}", fl.explain(&mock));
    let s = &fl.summary;
    let replans = s["replans"].as_array().expect("replans");
    assert!(!replans.is_empty(), "no re-plan in guided mode: {s}");
    let sp = logged(&mock, "SET_POSITION_TARGET_LOCAL_NED");
    assert!(sp.len() > 300, "{} setpoints", sp.len());
    let t = |m: &Value| f(&m["t"]);
    // Rate over the whole stream and in every 5 s window.
    let span = t(sp.last().unwrap()) - t(&sp[0]);
    let rate = (sp.len() - 1) as f64 / span;
    assert!(rate >= 9.5, "setpoint rate {rate} Hz");
    let mut w0 = 0;
    for i in 0..sp.len() {
        while t(&sp[i]) - t(&sp[w0]) > 5.0 {
            w0 += 1;
        }
        if t(&sp[i]) - t(&sp[0]) >= 5.0 {
            let n = i - w0;
            assert!(
                n as f64 >= 9.5 * 5.0 - 2.0,
                "only {n} setpoints in 5 s ending {}",
                t(&sp[i])
            );
        }
    }
    // Limits: V_max 10 m/s, A_max 2 m/s^2 (float32 on the wire).
    for m in &sp {
        assert_eq!(m["type_mask"], 3072);
        assert_eq!(m["coordinate_frame"], 1);
        let v = f(&m["vx"]).hypot(f(&m["vy"])).hypot(f(&m["vz"]));
        let a = f(&m["afx"]).hypot(f(&m["afy"])).hypot(f(&m["afz"]));
        assert!(v <= 10.0 * (1.0 + 1e-5), "speed {v} in {m}");
        assert!(a <= 2.0 * (1.0 + 1e-5), "accel {a} in {m}");
    }
    // No jump anywhere (a re-plan included): consecutive setpoints agree with the
    // commanded motion within what A_max allows between them.
    let mut worst_p: f64 = 0.0;
    let mut worst_v: f64 = 0.0;
    let mut worst_at = String::new();
    for w in sp.windows(2) {
        let dt = (f(&w[1]["time_boot_ms"]) - f(&w[0]["time_boot_ms"])) * 1e-3;
        if dt <= 0.0 || dt > 1.0 {
            continue;
        }
        // Two holds (zero velocity and acceleration) in a row are targets, not motion: the
        // ground hold before takeoff becomes the start point in the air.
        let still = |m: &Value| {
            ["vx", "vy", "vz", "afx", "afy", "afz"]
                .iter()
                .all(|k| f(&m[*k]) == 0.0)
        };
        if still(&w[0]) && still(&w[1]) {
            continue;
        }
        let mut dp: f64 = 0.0;
        let mut dv: f64 = 0.0;
        for (p, v, a) in [("x", "vx", "afx"), ("y", "vy", "afy"), ("z", "vz", "afz")] {
            let pred = f(&w[0][p]) + f(&w[0][v]) * dt + 0.5 * f(&w[0][a]) * dt * dt;
            dp = dp.hypot(f(&w[1][p]) - pred);
            dv = dv.hypot(f(&w[1][v]) - f(&w[0][v]));
        }
        if dp > worst_p {
            worst_p = dp;
            worst_at = format!("{}\n{}", w[0], w[1]);
        }
        worst_v = worst_v.max(dv / dt);
    }
    // A position jump would show as metres; a velocity jump as > A_max.
    assert!(
        worst_p < 0.5,
        "largest position step off the commanded motion: {worst_p} m at\n{worst_at}"
    );
    assert!(
        worst_v <= 2.0 * 1.05 + 0.5,
        "largest velocity change rate {worst_v} m/s^2"
    );
    // On stopping in guided mode the daemon commanded a hold (BRAKE = 17).
    let modes: Vec<Value> = logged(&mock, "COMMAND_LONG")
        .into_iter()
        .filter(|c| c["command"] == 176)
        .collect();
    assert!(
        modes.iter().any(|c| f(&c["param2"]) == 17.0),
        "no BRAKE at the end"
    );
}

#[test]
fn upload_refused_during_a_replan_keeps_the_old_mission() {
    // The mock accepts the first upload, refuses (DENIED) every later one.
    let mock = Mock::start(&[
        "--duration",
        "150",
        "--nack-uploads-after",
        "1",
        "--estimates",
        "0:FSO_VIS=0.8,28:FSO_VIS=0.2",
    ]);
    let fl = fly(&mock, &mission("daemon-fog.toml"), &[]);
    assert!(fl.out.success(), "{}", fl.explain(&mock));
    let s = &fl.summary;
    assert!(s["upload_failures"].as_u64().unwrap() >= 1, "{s}");
    assert_eq!(s["replans"].as_array().unwrap().len(), 0, "{s}");
    assert!(
        fl.out.stderr.contains("last valid plan keeps flying"),
        "{}",
        fl.explain(&mock)
    );
    // Retried with backoff, bounded: a few attempts, not one per tick.
    let counts = logged(&mock, "MISSION_COUNT").len();
    assert!((2..=8).contains(&counts), "{counts} MISSION_COUNTs");
    // The mock still holds the first mission (with its takeoff) and flew it to the end.
    let state = mock.state().expect("mock state");
    assert_eq!(state["uploads_accepted"].as_u64(), Some(1), "{state}");
    let items = state["mission"].as_array().unwrap();
    assert!(items.iter().any(|it| it["command"] == 22), "{state}");
    assert_eq!(state["current"].as_u64(), Some(items.len() as u64 - 1));
}

#[test]
fn heartbeat_loss_stops_the_stream_and_leaves_the_vehicle_to_its_failsafe() {
    // HEARTBEAT stops 21 s after the mock starts; telemetry keeps coming.
    let mock = Mock::start(&["--duration", "150", "--heartbeat-stop-after", "21"]);
    let started = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    let fl = fly(&mock, &mission("daemon-short.toml"), &["--mode", "guided"]);
    assert_eq!(
        fl.out.code,
        Some(skyrelay::ops::exit::Exit::NoLink.code() as i32),
        "exit code 2 expected (horizon end with the heartbeat lost)\n{}",
        fl.explain(&mock)
    );
    let s = &fl.summary;
    assert_eq!(s["outcome"], "heartbeat_lost");
    assert!(s["heartbeat_losses"].as_u64().unwrap() >= 1);
    assert!(fl.out.stderr.contains("HEARTBEAT lost"));
    assert!(fl.status.iter().any(|st| st["state"] == "holding"));
    // Setpoints: the stream moved, then stopped within the loss timeout (3 s) plus a tick of
    // the heartbeat stop; nothing is streamed toward a stale point afterwards.
    let sp = logged(&mock, "SET_POSITION_TARGET_LOCAL_NED");
    let moving = sp
        .iter()
        .filter(|m| f(&m["vx"]).hypot(f(&m["vy"])) > 1.0)
        .count();
    assert!(moving > 20, "the stream never moved");
    let last_t = f(&sp.last().unwrap()["t"]);
    assert!(
        last_t <= started + 21.0 + 3.0 + 1.5,
        "setpoints went on {:.1} s after the heartbeat stopped",
        last_t - started - 21.0
    );
    // And the vehicle stopped at its last target: its speed at the end is near zero.
    let state = mock.state().unwrap();
    let v = &state["vel_ned"];
    let speed = f(&v[0]).hypot(f(&v[1]));
    assert!(speed < 0.5, "vehicle still moving at {speed} m/s: {state}");
}

#[test]
fn px4_guided_takes_udp_estimates_and_holds_on_sigint() {
    let mock = Mock::start(&["--duration", "150", "--personality", "px4"]);
    let est_port = free_udp_port();
    let est = format!("udp:127.0.0.1:{est_port}");
    let url = mock.url();
    let daemon = Skyrelay::spawn(&[
        "--log",
        "info",
        "run",
        &mission("daemon-short.toml"),
        "--connect",
        &url,
        "--arm",
        "--mode",
        "guided",
        "--status-json",
        "--estimates",
        &est,
    ]);
    // Airborne at the flight height (20 m): the plan's clock is running.
    let flying = wait_until(Duration::from_secs(60), || {
        let st = mock.state()?;
        (f(&st["pos_ned"][2]) < -18.0).then_some(())
    });
    assert!(flying.is_some(), "never reached the flight height");
    std::thread::sleep(Duration::from_secs(3));
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.send_to(b"{\"FSO_VISS\": 0.2}\n", ("127.0.0.1", est_port))
        .unwrap(); // a typo: rejected, logged
    sock.send_to(b"{\"FSO_VIS\": 0.2}\n", ("127.0.0.1", est_port))
        .unwrap();
    std::thread::sleep(Duration::from_secs(6));
    let before_signal = mock.messages_of_type("COMMAND_LONG").len();
    daemon.signal(2);
    let out = daemon.wait(Duration::from_secs(30));
    assert_eq!(
        out.code,
        Some(0),
        "{}\n{}",
        tail(&out.stderr, 40),
        mock.stderr()
    );
    let summary: Value = out
        .stdout
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .find(|v| v["type"] == "summary")
        .expect("summary line");
    assert_eq!(summary["outcome"], "signal");
    assert!(f(&summary["flown_s"]) < 25.0, "{summary}");
    let replans = summary["replans"].as_array().unwrap();
    assert!(
        replans
            .iter()
            .any(|r| r["reason"].as_str().unwrap().contains("visibility")),
        "no visibility re-plan from the UDP estimate: {summary}"
    );
    assert_eq!(summary["estimates_received"].as_u64(), Some(1), "{summary}");
    assert!(out.stderr.contains("FSO_VISS"), "typo not reported");
    // COM_RC_OVERRIDE = 1 (PX4 1.14's default, the mock's): a pilot's sticks do not take the
    // vehicle out of OFFBOARD, and the daemon says so at start-up.
    assert!(
        out.stderr.contains(
            "COM_RC_OVERRIDE = 1: a pilot's sticks do not take the vehicle out of OFFBOARD"
        ),
        "no stick-override warning: {}",
        tail(&out.stderr, 40)
    );
    // After the signal: a hold mode, PX4 AUTO.LOITER (DO_SET_MODE main 4, sub 3).
    let after: Vec<Value> = mock.messages_of_type("COMMAND_LONG")[before_signal..].to_vec();
    assert!(
        after
            .iter()
            .any(|c| c["command"] == 176 && f(&c["param2"]) == 4.0 && f(&c["param3"]) == 3.0),
        "no AUTO.LOITER after SIGINT: {after:?}"
    );
    assert!(
        out.stderr.contains("hold commanded"),
        "{}",
        tail(&out.stderr, 20)
    );
    // The mock's state file is rewritten at 5 Hz: give it a moment.
    let loiter = wait_until(Duration::from_secs(3), || {
        let st = mock.state()?;
        (st["behaviour"] == "LOITER").then_some(())
    });
    assert!(loiter.is_some(), "mock not in LOITER: {:?}", mock.state());
}

/// Unix time now, s (the mock logs what it receives in unix seconds).
fn unix_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// A pilot switches the mode `switch_s` after the mock started: the daemon must end with
/// outcome pilot_took_over (exit 5) and send nothing but HEARTBEAT once it has seen the new
/// mode: ArduPilot announces it at once (a HEARTBEAT within ms, as ArduCopter 4.5.7 SITL
/// does), so 0.4 s of grace; PX4 in its next 1 Hz HEARTBEAT, so 1 s plus 0.6 s of grace.
fn assert_takeover(personality: &str, mode_flag: &str, pilot_mode: &str, switch_s: f64) -> Flight {
    let at = format!("{switch_s}:{pilot_mode}");
    assert_taken_over(
        personality,
        mode_flag,
        &["--pilot-mode-at", &at],
        &[],
        switch_s,
    )
}

/// [`assert_takeover`] by whatever `mock_args` make the vehicle leave the daemon's mode at
/// `switch_s`; `daemon_args` go to the daemon after its `--mode`.
fn assert_taken_over(
    personality: &str,
    mode_flag: &str,
    mock_args: &[&str],
    daemon_args: &[&str],
    switch_s: f64,
) -> Flight {
    let mut args = vec!["--duration", "150", "--personality", personality];
    args.extend_from_slice(mock_args);
    let mock = Mock::start(&args);
    // The mock started before this instant, so its switch happens before `started + switch_s`.
    let started = unix_now();
    let mut daemon = vec!["--mode", mode_flag];
    daemon.extend_from_slice(daemon_args);
    let fl = fly(&mock, &mission("daemon-short.toml"), &daemon);
    assert_eq!(
        fl.out.code,
        Some(5),
        "exit 5 expected\n{}",
        fl.explain(&mock)
    );
    let s = &fl.summary;
    assert_eq!(s["outcome"], "pilot_took_over", "{s}");
    assert!(s["takeover"].as_str().unwrap().contains("mode"), "{s}");
    assert!(
        f(&s["flown_s"]) > 1.0,
        "the takeover came before the flight: {s}"
    );
    assert!(fl.status.iter().any(|st| st["authority"] == "lost"));
    let shown_within_s = if personality == "ardupilot" { 0.4 } else { 1.6 };
    let deadline = started + switch_s + shown_within_s;
    let late: Vec<Value> = mock
        .log_messages()
        .into_iter()
        .filter(|m| m["type"] != "HEARTBEAT" && f(&m["t"]) > deadline)
        .collect();
    assert!(
        late.is_empty(),
        "{} messages after the takeover, first: {}\n{}",
        late.len(),
        late[0],
        fl.explain(&mock)
    );
    fl
}

#[test]
fn a_pilots_mode_change_in_guided_mode_stops_every_command_arducopter() {
    // Half a HEARTBEAT period after the mock's 1 Hz schedule: only an announced mode reaches
    // the daemon within 0.4 s.
    let fl = assert_takeover("ardupilot", "guided", "5", 25.5);
    // The takeover names the mode (ArduCopter 5, LOITER); the pilot's switch says nothing.
    let said = fl.summary["takeover"].as_str().unwrap_or_default();
    assert!(said.contains("for LOITER ("), "{said}");
    assert_eq!(
        fl.summary["takeover_texts"],
        serde_json::json!([]),
        "{}",
        fl.summary
    );
}

/// ArduCopter's own failsafe takes the vehicle as a pilot's switch does: a ground station
/// enables the altitude fence below the flight height at 25.5 s, and the vehicle breaches it
/// as ArduCopter 4.5.7 SITL does (RTL with its HEARTBEAT at once, then STATUSTEXT "Fence
/// Breached"). The daemon stops commanding as for a pilot, names RTL, and reports the
/// vehicle's own words, which reach it after the HEARTBEAT.
#[test]
fn a_fence_breach_stops_every_command_and_the_summary_says_why_arducopter() {
    let out = tempfile::tempdir().expect("tmp");
    let out_arg = out.path().display().to_string();
    let fl = assert_taken_over(
        "ardupilot",
        "guided",
        &[
            "--param",
            "FENCE_TYPE=1",
            "--param-at",
            "25.5:FENCE_ALT_MAX=15,25.5:FENCE_ENABLE=1",
        ],
        &["--out", &out_arg],
        25.5,
    );
    let s = &fl.summary;
    let said = s["takeover"].as_str().unwrap_or_default();
    assert!(said.contains("for RTL ("), "{s}");
    let texts: Vec<&str> = s["takeover_texts"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    assert!(texts.contains(&"Fence Breached"), "{s}");
    assert!(
        fl.out.stderr.contains("the vehicle said") && fl.out.stderr.contains("Fence Breached"),
        "{}",
        tail(&fl.out.stderr, 20)
    );
    // The flight record keeps it too, at its mission time (NOTICE, 5), with the vehicle's
    // other texts of the flight; a NOTICE is logged at info, not as a warning.
    let path = s["flight_record"].as_str().expect("a flight record");
    let rec = skyrelay::record::FlightRecord::read(std::path::Path::new(path)).expect("record");
    let breach = rec
        .texts
        .iter()
        .find(|t| t.text == "Fence Breached")
        .unwrap_or_else(|| panic!("not in flight.json: {:?}", rec.texts));
    let flown = f(&s["flown_s"]);
    assert!(
        breach.severity == 5 && (flown - 1.0..flown + 1.0).contains(&breach.t_s),
        "{breach:?}, flown {flown} s"
    );
    assert!(
        !fl.out
            .stderr
            .contains("WARN skyrelay::daemon::flight: vehicle STATUSTEXT"),
        "{}",
        tail(&fl.out.stderr, 20)
    );
}

/// PX4's geofence, as PX4 1.14 SIH breached it: the height limit lowered below the flight
/// (GF_MAX_VER_DIST 15 at 30 s, GF_ACTION at its default 2), Hold: AUTO.LOITER in the next 1 Hz
/// HEARTBEAT. Its texts go only to a ground station's link, so the daemon (an onboard
/// controller) stops on the mode alone and its summary carries no text; the mock said them
/// to nobody.
#[test]
fn a_geofence_breach_stops_every_command_and_px4_tells_the_daemon_nothing() {
    let fl = assert_taken_over(
        "px4",
        "guided",
        &["--param-at", "30:GF_MAX_VER_DIST=15"],
        &[],
        30.0,
    );
    let s = &fl.summary;
    let said = s["takeover"].as_str().unwrap_or_default();
    assert!(said.contains("for AUTO.LOITER ("), "{s}");
    assert_eq!(s["takeover_texts"], serde_json::json!([]), "{s}");
}

#[test]
fn a_pilots_mode_change_in_mission_mode_stops_every_command_px4() {
    let fl = assert_takeover("px4", "mission", "4.3", 30.0);
    let said = fl.summary["takeover"].as_str().unwrap_or_default();
    assert!(said.contains("for AUTO.LOITER ("), "{said}");
}

/// Mission mode on PX4: a vehicle that holds only 85 % of each leg's commanded speed (PX4 1.14
/// SIH holds 95–98 %) is kept on the plan's clock by the daemon's pace commands
/// (MAV_CMD_DO_CHANGE_SPEED along each leg); with `mission.pace = false` it falls behind
/// further.
#[test]
fn px4_mission_pacing_keeps_a_slow_vehicle_on_the_plans_clock() {
    let dir = tempfile::tempdir().expect("tmp");
    let base = std::fs::read_to_string(mission("daemon-short-px4.toml")).expect("mission");
    let off = dir.path().join("no-pace.toml");
    std::fs::write(&off, format!("{base}\n[mission]\npace = false\n")).expect("write");
    let slow = [
        "--duration",
        "150",
        "--personality",
        "px4",
        "--speed-efficiency",
        "0.85",
    ];
    let mut results = vec![];
    for file in [mission("daemon-short-px4.toml"), off.display().to_string()] {
        let mock = Mock::start(&slow);
        let fl = fly(&mock, &file, &[]);
        assert!(fl.out.success(), "{}", fl.explain(&mock));
        let paces: Vec<Value> = logged(&mock, "COMMAND_LONG")
            .into_iter()
            .filter(|c| c["command"] == 178)
            .collect();
        results.push((fl.summary.clone(), paces));
    }
    let (on, on_cmds) = &results[0];
    let (off, off_cmds) = &results[1];
    let mean = |s: &Value| f(&s["tracking_error_mean_m"]);
    assert!(
        on["pace_commands"].as_u64().unwrap_or(0) >= 2 && on["pace_off"].is_null(),
        "{on}"
    );
    assert_eq!(on_cmds.len() as u64, on["pace_commands"].as_u64().unwrap());
    // Ground speed (param1 = 1), faster than any leg's own speed at 85 % would need.
    assert!(
        on_cmds.iter().all(|c| f(&c["param1"]) == 1.0),
        "{on_cmds:?}"
    );
    assert!(on_cmds.iter().any(|c| f(&c["param2"]) > 7.6), "{on_cmds:?}");
    assert!(off_cmds.is_empty() && off["pace_commands"] == 0, "{off}");
    println!(
        "PACE tracking mean with pacing {:.2} m ({} commands), without {:.2} m",
        mean(on),
        on_cmds.len(),
        mean(off)
    );
    // Measured 2026-12-22: 4.76 / 11.22 m quiet, 5.64 / 11.17 m and 6.79 / 10.94 m with the
    // other flight tests beside it (CI); the mock's start is not PX4's jerk-limited one.
    assert!(
        mean(on) < 0.8 * mean(off),
        "tracking mean with pacing {} m, without {} m",
        mean(on),
        mean(off)
    );
}

/// A simulator whose clock runs slow (the mock at `--clock-rate 0.8`, as PX4 SIH's lockstep
/// clock at 0.87–0.97 of the wall on a loaded machine): with `--clock autopilot` the daemon
/// flies the plan on the vehicle's clock (the horizon ends after 40 / 0.8 = 50 s of wall, the
/// summary's fitted `clock_rate` is 0.8) and tracks it as on a vehicle at the wall's rate; on the companion's
/// clock the same stream asks the vehicle for 1.25 × the plan's speeds on its own clock and
/// it falls behind, and the daemon warns that the autopilot's clock runs at 0.8 of its own.
#[test]
fn guided_on_the_autopilots_clock_follows_a_simulator_that_runs_slow() {
    // Both flights at once (each on its own mock): about a minute of wall.
    let runs: Vec<_> = std::thread::scope(|sc| {
        let hs: Vec<_> = ["autopilot", "companion"]
            .map(|clock| {
                sc.spawn(move || {
                    let mock = Mock::start(&[
                        "--duration",
                        "150",
                        "--personality",
                        "px4",
                        "--clock-rate",
                        "0.8",
                    ]);
                    let fl = fly(
                        &mock,
                        &mission("daemon-short-px4.toml"),
                        &["--mode", "guided", "--clock", clock],
                    );
                    assert!(fl.out.success(), "{}", fl.explain(&mock));
                    assert_eq!(
                        fl.summary["outcome"],
                        "horizon_end",
                        "{}",
                        fl.explain(&mock)
                    );
                    // Wall seconds the plan's clock ran: status lines are 1 s apart on the wall.
                    let flying = fl.status.iter().filter(|s| s["state"] == "flying").count();
                    let mean = f(&fl.summary["tracking_error_mean_m"]);
                    println!(
                        "CLOCK {clock}: {flying} flying status lines, tracking mean {mean:.2} m"
                    );
                    assert_eq!(fl.summary["clock"], clock, "{}", fl.summary);
                    let warned = fl.out.stderr.contains("the autopilot's clock runs at 0.8");
                    (
                        flying,
                        mean,
                        fl.summary["clock_rate"].as_f64(),
                        warned,
                        fl.explain(&mock),
                    )
                })
            })
            .into();
        hs.into_iter()
            .map(|h| h.join().expect("flight thread"))
            .collect()
    });
    let (a_wall, a_mean, a_rate, a_warned, a_explain) = &runs[0];
    let (c_wall, c_mean, c_rate, c_warned, c_explain) = &runs[1];
    // On the companion's clock the daemon says the vehicle's clock is off and what to use.
    assert!(*c_warned && !*a_warned, "slow clock warning\n{c_explain}");
    let rate = a_rate.expect("clock_rate in the summary");
    assert!((rate - 0.8).abs() < 0.01, "fitted rate {rate}\n{a_explain}");
    assert!(c_rate.is_none(), "the companion's clock has no fitted rate");
    assert!(
        (47..=53).contains(a_wall),
        "{a_wall} s of wall on the autopilot's clock"
    );
    assert!(
        (38..=42).contains(c_wall),
        "{c_wall} s of wall on the companion's clock"
    );
    assert!(
        *a_mean < 1.0 && *a_mean < 0.5 * c_mean,
        "tracking mean {a_mean} m on the autopilot's clock, {c_mean} m on the companion's"
    );
}
