//! The daemon against the vehicle's own limits, fence and home (issue 10 items 3 and 5),
//! with sitl/mock_autopilot.py answering PARAM_REQUEST_READ as both SITLs do (their default
//! values, overridden per test with `--param NAME=VALUE`): a plan beyond a limit is refused
//! before anything is commanded, naming the parameter; `--vehicle-limits clamp` plans within
//! it; a mission whose S is far from home is refused; link estimates expire after
//! `estimates.max_age_s`.

mod common;

use common::*;
use serde_json::Value;
use std::time::Duration;

fn short() -> String {
    manifest_dir()
        .join("tests/data/daemon-short.toml")
        .display()
        .to_string()
}

/// Runs `skyrelay run daemon-short.toml --connect <mock> --arm EXTRA...` to its end.
fn run(mock: &Mock, extra: &[&str]) -> RunOutput {
    let url = mock.url();
    let m = short();
    let mut args = vec!["--log", "info", "run", &m, "--connect", &url, "--arm"];
    args.extend_from_slice(extra);
    run_skyrelay(&args, Duration::from_secs(90))
}

/// What the daemon sent the mock that commands it (anything but HEARTBEAT, parameter reads,
/// telemetry-rate and home requests).
fn commands(mock: &Mock) -> Vec<Value> {
    mock.log_messages()
        .into_iter()
        .filter(|m| {
            let ty = m["type"].as_str().unwrap_or("");
            let cmd = m["command"].as_u64().unwrap_or(0);
            !(ty == "HEARTBEAT"
                || ty == "PARAM_REQUEST_READ"
                || ty == "COMMAND_LONG" && (cmd == 511 || cmd == 512))
        })
        .collect()
}

fn explain(out: &RunOutput, mock: &Mock) -> String {
    format!(
        "exit {:?}\n--- daemon stderr\n{}\n--- mock stderr\n{}",
        out.code,
        out.stderr,
        mock.stderr()
    )
}

#[test]
fn a_plan_beyond_the_vehicles_speed_limit_is_refused_before_anything_is_commanded() {
    // PX4 holding MPC_XY_VEL_MAX = 5 m/s; the mission plans up to 10 m/s.
    let mock = Mock::start(&[
        "--duration",
        "60",
        "--personality",
        "px4",
        "--param",
        "MPC_XY_VEL_MAX=5",
    ]);
    let out = run(&mock, &["--mode", "guided"]);
    assert_eq!(out.code, Some(4), "{}", explain(&out, &mock));
    assert!(
        out.stderr.contains("MPC_XY_VEL_MAX = 5") && out.stderr.contains("speed"),
        "{}",
        explain(&out, &mock)
    );
    let sent = commands(&mock);
    assert!(sent.is_empty(), "commanded after a refusal: {sent:?}");
}

/// `run --vehicle-limits clamp` (mission mode, no --arm) against the mock as `personality`
/// holding `param`: the daemon's stderr must name `change`; returns the uploaded mission's
/// DO_CHANGE_SPEED speeds and their largest (the daemon is stopped once the mission is on the
/// vehicle).
fn clamped_mission_speeds(personality: &str, param: &str, change: &str) -> (Vec<f64>, f64) {
    mission_speeds(personality, param, "clamp", change)
}

/// [`clamped_mission_speeds`] with `--vehicle-limits limits`, the daemon's stderr naming `said`.
fn mission_speeds(personality: &str, param: &str, limits: &str, said: &str) -> (Vec<f64>, f64) {
    let mock = Mock::start(&[
        "--duration",
        "60",
        "--personality",
        personality,
        "--param",
        param,
    ]);
    let url = mock.url();
    let m = short();
    let daemon = Skyrelay::spawn(&[
        "--log",
        "info",
        "run",
        &m,
        "--connect",
        &url,
        "--vehicle-limits",
        limits,
    ]);
    // Without --arm the daemon uploads, then waits for a pilot: stop it once the mission is on
    // the vehicle.
    let uploaded = wait_until(Duration::from_secs(40), || {
        let st = mock.state()?;
        (st["uploads_accepted"].as_u64()? >= 1).then_some(st)
    });
    daemon.signal(15);
    let out = daemon.wait(Duration::from_secs(20));
    let st = uploaded.unwrap_or_else(|| panic!("no upload\n{}", explain(&out, &mock)));
    assert_eq!(out.code, Some(0), "{}", explain(&out, &mock));
    assert!(out.stderr.contains(said), "{}", explain(&out, &mock));
    let (speeds, top) = change_speeds(&st);
    assert!(!speeds.is_empty(), "no DO_CHANGE_SPEED: {st}");
    (speeds, top)
}

#[test]
fn clamp_plans_within_the_vehicles_limits() {
    // ArduCopter holding WPNAV_SPEED = 600 cm/s: the mission's 10 m/s is lowered to 6 m/s.
    let (speeds, top) = clamped_mission_speeds(
        "ardupilot",
        "WPNAV_SPEED=600",
        "vehicle.v_max_mps 10 -> 6 m/s (WPNAV_SPEED = 600)",
    );
    assert!(
        top <= 6.0 + 1e-3 && top > 3.0,
        "mission speeds {speeds:?} (clamped V_max 6 m/s)"
    );
}

#[test]
fn clamp_for_px4_mission_mode_plans_within_its_fastest_leg() {
    // PX4 holding MPC_XY_VEL_MAX = 10 m/s: the mission's 10 m/s is within it, but PX4's mission
    // legs are commanded at most 0.9 × 10 m/s, so V_max is lowered to 9 m/s.
    let (speeds, top) = clamped_mission_speeds(
        "px4",
        "MPC_XY_VEL_MAX=10",
        "vehicle.v_max_mps 10 -> 9.000 m/s (0.9·MPC_XY_VEL_MAX: the fastest mission leg)",
    );
    assert!(
        top <= 9.0 + 1e-3 && top > 4.0,
        "mission speeds {speeds:?} (clamped V_max 9 m/s)"
    );
}

#[test]
fn a_px4_mission_faster_than_its_fastest_leg_is_flown_with_a_warning() {
    // MPC_XY_VEL_MAX = 10 m/s holds the 10 m/s plan (refuse passes it), but PX4 commands its
    // mission legs at most 9 m/s: uploaded with its fastest legs at that cap, with a warning
    // that it will lag.
    let (speeds, top) = mission_speeds(
        "px4",
        "MPC_XY_VEL_MAX=10",
        "refuse",
        "above the fastest mission leg the vehicle commands (0.9·MPC_XY_VEL_MAX = 9.000 m/s)",
    );
    assert!(
        top > 8.9 && top <= 9.0 + 1e-3,
        "mission speeds {speeds:?} (planned V_max 10 m/s, legs at most 9 m/s)"
    );
}

#[test]
fn a_plan_leaving_the_fence_is_refused() {
    // A 100 m circular fence about home; the plan flies hundreds of metres toward D.
    let mock = Mock::start(&[
        "--duration",
        "60",
        "--param",
        "FENCE_ENABLE=1",
        "--param",
        "FENCE_RADIUS=100",
    ]);
    let out = run(&mock, &[]);
    assert_eq!(out.code, Some(4), "{}", explain(&out, &mock));
    assert!(
        out.stderr.contains("fence radius") && out.stderr.contains("FENCE_RADIUS = 100"),
        "{}",
        explain(&out, &mock)
    );
    let sent = commands(&mock);
    assert!(sent.is_empty(), "commanded after a refusal: {sent:?}");
}

#[test]
fn a_mission_far_from_the_vehicles_home_is_refused() {
    // Home 0.1° (about 11 km) north of the mission's S; max_home_distance_m defaults to 5 km.
    let mock = Mock::start(&["--duration", "60", "--home=-35.263262,149.165237,584.0"]);
    let out = run(&mock, &[]);
    assert_eq!(out.code, Some(4), "{}", explain(&out, &mock));
    assert!(
        out.stderr.contains("max_home_distance_m"),
        "{}",
        explain(&out, &mock)
    );
    let sent = commands(&mock);
    assert!(sent.is_empty(), "commanded after a refusal: {sent:?}");
}

#[test]
fn a_queue_estimate_expires_after_its_max_age() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("short-expiring.toml");
    let text = std::fs::read_to_string(short()).unwrap() + "\n[estimates]\nmax_age_s = 2.0\n";
    std::fs::write(&file, text).unwrap();
    let out_dir = dir.path().join("out");
    let mock = Mock::start(&["--duration", "120"]);
    let est_port = free_udp_port();
    let est = format!("udp:127.0.0.1:{est_port}");
    let url = mock.url();
    let (f, o) = (file.display().to_string(), out_dir.display().to_string());
    let daemon = Skyrelay::spawn(&[
        "--log",
        "info",
        "run",
        &f,
        "--connect",
        &url,
        "--arm",
        "--estimates",
        &est,
        "--out",
        &o,
    ]);
    let flying = wait_until(Duration::from_secs(60), || {
        let st = mock.state()?;
        (st["pos_ned"][2].as_f64()? < -18.0).then_some(())
    });
    assert!(flying.is_some(), "never reached the flight height");
    std::thread::sleep(Duration::from_secs(2));
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.send_to(b"{\"BUF_BITS\": 1000000}\n", ("127.0.0.1", est_port))
        .unwrap();
    std::thread::sleep(Duration::from_secs(5));
    daemon.signal(15);
    let out = daemon.wait(Duration::from_secs(20));
    assert_eq!(out.code, Some(0), "{}", explain(&out, &mock));
    assert!(
        out.stderr.contains("estimate expired") && out.stderr.contains("BUF_BITS"),
        "{}",
        explain(&out, &mock)
    );
    let rec: Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("flight.json")).unwrap())
            .unwrap();
    let samples = rec["samples"].as_array().unwrap();
    let with_q: Vec<f64> = samples
        .iter()
        .filter(|s| s["queue_bits"].as_f64() == Some(1e6))
        .map(|s| s["t_s"].as_f64().unwrap())
        .collect();
    assert!(!with_q.is_empty(), "the queue estimate never applied");
    let first = with_q[0];
    let last = with_q.last().copied().unwrap();
    // In force for its max age (2 s, one 100 ms tick of grace), then gone for good.
    assert!(
        last - first <= 2.0 + 0.3 && last - first >= 1.5,
        "in force {first}..{last} s"
    );
    let after: Vec<&Value> = samples
        .iter()
        .filter(|s| s["t_s"].as_f64().unwrap() > last + 0.05)
        .collect();
    assert!(
        after.len() >= 10,
        "{} samples after the expiry",
        after.len()
    );
    assert!(
        after.iter().all(|s| s["queue_bits"].is_null()),
        "queue value reused after its expiry"
    );
}

fn short_px4() -> String {
    manifest_dir()
        .join("tests/data/daemon-short-px4.toml")
        .display()
        .to_string()
}

/// The arming commands (MAV_CMD_COMPONENT_ARM_DISARM with param1 = 1) the mock received.
fn arm_commands(mock: &Mock) -> usize {
    commands(mock)
        .iter()
        .filter(|m| m["command"] == 400 && m["param1"].as_f64() == Some(1.0))
        .count()
}

#[test]
fn a_temporarily_rejected_arming_is_retried_and_the_flight_goes_on() {
    // PX4 answers a denied arming with TEMPORARILY_REJECTED (seen once on its SIH in CI);
    // the mock does so twice, then accepts.
    let mock = Mock::start(&[
        "--duration",
        "60",
        "--personality",
        "px4",
        "--arm-reject",
        "2",
    ]);
    let url = mock.url();
    let m = short_px4();
    let daemon = Skyrelay::spawn(&[
        "--log",
        "info",
        "run",
        &m,
        "--connect",
        &url,
        "--arm",
        "--mode",
        "mission",
    ]);
    let armed = wait_until(Duration::from_secs(40), || {
        let st = mock.state()?;
        st["armed"].as_bool()?.then_some(())
    });
    daemon.signal(15);
    let out = daemon.wait(Duration::from_secs(20));
    assert!(armed.is_some(), "never armed\n{}", explain(&out, &mock));
    assert_eq!(out.code, Some(0), "{}", explain(&out, &mock));
    assert_eq!(
        out.stderr.matches("arming temporarily rejected").count(),
        2,
        "{}",
        explain(&out, &mock)
    );
    // The daemon is an onboard controller: PX4 (and the mock's PX4) sends it no STATUSTEXT,
    // so no reason reaches its log.
    assert!(
        !out.stderr.contains("Preflight Fail: mock --arm-reject"),
        "a PX4 text reached an onboard controller's link\n{}",
        explain(&out, &mock)
    );
    assert_eq!(arm_commands(&mock), 3, "{}", explain(&out, &mock));
}

#[test]
fn an_arming_rejected_every_time_ends_the_run_after_10_attempts_saying_why_no_reason_came() {
    let mock = Mock::start(&[
        "--duration",
        "60",
        "--personality",
        "px4",
        "--arm-reject",
        "100",
    ]);
    let url = mock.url();
    let m = short_px4();
    let out = run_skyrelay(
        &[
            "--log",
            "info",
            "run",
            &m,
            "--connect",
            &url,
            "--arm",
            "--mode",
            "mission",
        ],
        Duration::from_secs(60),
    );
    assert_eq!(out.code, Some(6), "{}", explain(&out, &mock));
    assert!(
        out.stderr
            .contains("arm: the vehicle answered MAV_RESULT_TEMPORARILY_REJECTED 10 times")
            && out.stderr.contains(
                "no STATUSTEXT on this link (PX4 1.14 sends its texts only to links where a \
                 ground station's HEARTBEAT is heard)"
            ),
        "{}",
        explain(&out, &mock)
    );
    // Bounded: ten attempts, then nothing that flies (no mode change or takeoff).
    assert_eq!(arm_commands(&mock), 10, "{}", explain(&out, &mock));
    let flying: Vec<Value> = commands(&mock)
        .into_iter()
        .filter(|m| {
            m["type"] == "COMMAND_LONG" && matches!(m["command"].as_u64(), Some(22 | 176 | 300))
        })
        .collect();
    assert!(flying.is_empty(), "commanded after the refusal: {flying:?}");
}
