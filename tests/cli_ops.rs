//! Operations on a companion computer (issue 10, items 5-7): the exit-code table in --help,
//! log filters (--log, RUST_LOG, strictness, default info for `run`, no timestamps under
//! journald), a missing mission file's OS error printed once, --own-system on `run`,
//! --estimates binding, sd_notify from `run`, the systemd unit, and the home-distance check of
//! `upload` against the mock.

mod common;

use common::{
    change_speeds, free_udp_port, run_skyrelay, run_skyrelay_env, wait_until, Mock, Skyrelay,
};
use std::time::Duration;

const T: Duration = Duration::from_secs(60);

fn mission(name: &str) -> String {
    common::manifest_dir().join(name).display().to_string()
}

#[test]
fn help_prints_the_one_exit_code_table() {
    for args in [
        vec!["--help"],
        vec!["run", "--help"],
        vec!["upload", "--help"],
        vec!["download", "--help"],
        vec!["plan", "--help"],
    ] {
        let out = run_skyrelay(&args, T);
        assert_eq!(out.code, Some(0), "{args:?}: {out:?}");
        for line in skyrelay::ops::exit::TABLE.lines() {
            assert!(out.stdout.contains(line), "{args:?}: {line:?} missing");
        }
    }
    // The README carries the same table.
    let readme = std::fs::read_to_string(common::manifest_dir().join("README.md")).unwrap();
    for e in skyrelay::ops::exit::Exit::ALL {
        let row = format!("| {} | {} |", e.code(), e.meaning());
        assert!(readme.contains(&row), "README lacks {row:?}");
    }
}

#[test]
fn bad_arguments_exit_1_not_clap_2() {
    let out = run_skyrelay(&["plan", "--no-such-flag", "x.toml"], T);
    assert_eq!(out.code, Some(1), "{out:?}");
    let out = run_skyrelay(
        &[
            "run",
            "m.toml",
            "--connect",
            "udpout:127.0.0.1:1",
            "--own-system",
            "0",
        ],
        T,
    );
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(out.stderr.contains("own-system"), "{}", out.stderr);
}

#[test]
fn bad_log_filters_are_refused_naming_their_source() {
    let m = mission("missions/short-flight.toml");
    let out = run_skyrelay(&["--log", "infoo", "plan", &m], T);
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(
        out.stderr.contains("--log = \"infoo\"") && out.stderr.contains("not a level"),
        "{}",
        out.stderr
    );
    let out = run_skyrelay_env(&["plan", &m], &[("RUST_LOG", "skyrelay=loud")], T);
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(
        out.stderr.contains("RUST_LOG = \"skyrelay=loud\""),
        "{}",
        out.stderr
    );
    // A good one is accepted (that it is honoured: run_honours_rust_log_and_journald).
    let out = run_skyrelay_env(&["plan", &m], &[("RUST_LOG", "warn,skyrelay=debug")], T);
    assert_eq!(out.code, Some(0), "{out:?}");
}

#[test]
fn a_missing_mission_file_prints_its_os_error_once() {
    for sub in ["plan", "upload"] {
        let mut args = vec![sub, "/nonexistent/mission.toml"];
        if sub == "upload" {
            args.extend(["--connect", "udpout:127.0.0.1:9"]);
        }
        let out = run_skyrelay(&args, T);
        assert_eq!(out.code, Some(1), "{out:?}");
        assert_eq!(
            out.stderr.matches("No such file or directory").count(),
            1,
            "{}",
            out.stderr
        );
        assert!(
            out.stderr.contains("/nonexistent/mission.toml"),
            "{}",
            out.stderr
        );
    }
}

#[test]
fn new_mission_fields_are_range_checked_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(mission("missions/short-flight.toml")).unwrap();
    for (extra, field) in [
        (
            "[estimates]\nmax_age_s = 0.0\n",
            "estimates.max_age_s = 0 is out of range: allowed [0.5, 3600]",
        ),
        ("[estimates]\nmax_age_s = 1e9\n", "estimates.max_age_s"),
        ("[estimates]\nmax_age_z = 5.0\n", "max_age_z"),
    ] {
        let p = dir.path().join("m.toml");
        std::fs::write(&p, format!("{base}\n{extra}")).unwrap();
        let out = run_skyrelay(&["plan", p.to_str().unwrap()], T);
        assert_eq!(out.code, Some(1), "{extra}: {out:?}");
        assert!(out.stderr.contains(field), "{extra}: {}", out.stderr);
    }
    let with_site = base.replace("[site]\n", "[site]\nmax_home_distance_m = 0.5\n");
    assert_ne!(with_site, base, "the mission has a [site] header line");
    let p = dir.path().join("s.toml");
    std::fs::write(&p, with_site).unwrap();
    let out = run_skyrelay(&["plan", p.to_str().unwrap()], T);
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(
        out.stderr
            .contains("site.max_home_distance_m = 0.5 is out of range: allowed [1, inf]"),
        "{}",
        out.stderr
    );
}

/// `run` with nobody at the other end: info progress by default, exit 2 (no vehicle),
/// HEARTBEATs sent with --own-system, a warning for an exposed --estimates address, and
/// READY / STATUS / WATCHDOG datagrams on $NOTIFY_SOCKET.
#[test]
fn run_without_a_vehicle_logs_notifies_and_exits_2() {
    let m = mission("tests/data/daemon-short.toml");
    let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    vehicle
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let url = format!("udpout:{}", vehicle.local_addr().unwrap());
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sd = std::os::unix::net::UnixDatagram::bind(&sock_path).unwrap();
    sd.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let est = format!("udp:0.0.0.0:{}", free_udp_port());
    let args = [
        "run",
        m.as_str(),
        "--connect",
        url.as_str(),
        "--own-system",
        "42",
        "--heartbeat-timeout-s",
        "2",
        "--estimates",
        est.as_str(),
    ];
    let env = [
        ("RUST_LOG", ""),
        ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
        ("WATCHDOG_USEC", "400000"),
    ];
    let daemon = std::thread::spawn({
        let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        let env: Vec<(String, String)> = env
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        move || {
            let a: Vec<&str> = args.iter().map(String::as_str).collect();
            let e: Vec<(&str, &str)> = env.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
            run_skyrelay_env(&a, &e, Duration::from_secs(60))
        }
    });
    // Our HEARTBEAT: MAVLink 2 (0xFD), system id 42, component 191.
    let mut buf = [0u8; 512];
    let (n, _) = vehicle
        .recv_from(&mut buf)
        .expect("a HEARTBEAT from skyrelay");
    assert!(n >= 10 && buf[0] == 0xFD, "{:?}", &buf[..n]);
    assert_eq!((buf[5], buf[6]), (42, 191), "{:?}", &buf[..n]);
    let mut got = Vec::new();
    while let Ok(n) = sd.recv(&mut buf) {
        got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        // All three, in whatever order they come (CI at a459a83 saw READY and WATCHDOG
        // before the first STATUS on a loaded machine). Bounded by the socket's read timeout.
        if got.iter().any(|s| s == "WATCHDOG=1")
            && got.iter().any(|s| s == "READY=1")
            && got.iter().any(|s| s.starts_with("STATUS="))
        {
            break;
        }
    }
    let out = daemon.join().unwrap();
    assert_eq!(out.code, Some(2), "{out:?}");
    assert!(got.contains(&"READY=1".to_string()), "{got:?}");
    assert!(got.contains(&"WATCHDOG=1".to_string()), "{got:?}");
    assert!(got.iter().any(|s| s.starts_with("STATUS=")), "{got:?}");
    assert!(
        out.stderr.contains(" INFO ") && out.stderr.contains("connecting"),
        "{}",
        out.stderr
    );
    assert!(out.stderr.contains("non-loopback"), "{}", out.stderr);
    assert!(out.stderr.contains("HEARTBEAT"), "{}", out.stderr);
}

/// RUST_LOG=warn silences the info progress; JOURNAL_STREAM drops the timestamps.
#[test]
fn run_honours_rust_log_and_journald() {
    let m = mission("tests/data/daemon-short.toml");
    let url = format!("udpout:127.0.0.1:{}", free_udp_port());
    let args = [
        "run",
        m.as_str(),
        "--connect",
        url.as_str(),
        "--heartbeat-timeout-s",
        "1",
    ];
    let out = run_skyrelay_env(&args, &[("RUST_LOG", "warn")], T);
    assert_eq!(out.code, Some(2), "{out:?}");
    assert!(!out.stderr.contains(" INFO "), "{}", out.stderr);
    let out = run_skyrelay_env(
        &args,
        &[("RUST_LOG", "info"), ("JOURNAL_STREAM", "8:1234")],
        T,
    );
    assert_eq!(out.code, Some(2), "{out:?}");
    let first = out.stderr.lines().next().unwrap_or("");
    assert!(
        first.starts_with(" INFO") || first.starts_with("INFO"),
        "{first:?}"
    );
    assert!(
        !out.stderr.contains('\u{1b}'),
        "ANSI escapes: {:?}",
        out.stderr
    );
    let out = run_skyrelay_env(&args, &[("RUST_LOG", "info")], T);
    let first = out.stderr.lines().next().unwrap_or("");
    assert!(first.starts_with("20"), "a timestamp first: {first:?}");
}

#[test]
fn the_systemd_unit_has_the_promised_settings() {
    let unit =
        std::fs::read_to_string(common::manifest_dir().join("deploy/skyrelay.service")).unwrap();
    for line in [
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "StartLimitBurst=",
        "StartLimitIntervalSec=",
        "RestartPreventExitStatus=1 4 5",
        "StandardError=journal",
    ] {
        assert!(unit.lines().any(|l| l.starts_with(line)), "{line} missing");
    }
    // The never-restart code is the enum's.
    assert_eq!(skyrelay::ops::exit::Exit::PilotTookOver.code(), 5);
    assert_eq!(skyrelay::ops::exit::Exit::BadInput.code(), 1);
    assert_eq!(skyrelay::ops::exit::Exit::Refused.code(), 4);
    // systemd's own check, where systemd-analyze exists.
    if std::process::Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_ok()
    {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("skyrelay.service");
        std::fs::write(
            &p,
            unit.replace("/usr/local/bin/skyrelay", env!("CARGO_BIN_EXE_skyrelay")),
        )
        .unwrap();
        let o = std::process::Command::new("systemd-analyze")
            .arg("verify")
            .arg(&p)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.success() && !err.contains(&*p.display().to_string()),
            "systemd-analyze verify: {err}"
        );
    } else {
        eprintln!("systemd-analyze not installed: unit checked by its lines only");
    }
}

/// `upload MISSION.toml` refuses a mission for another site (paper-default.toml is in Oregon,
/// the mock's home at CMAC, Australia) with exit 4 naming both positions and the distance, and
/// uploads one for the mock's own site.
#[test]
fn upload_refuses_a_mission_far_from_the_vehicles_home() {
    let mock = Mock::start(&["--personality", "ardupilot"]);
    let url = mock.url();
    let far = mission("missions/paper-default.toml");
    let out = run_skyrelay(
        &["upload", &far, "--connect", &url],
        Duration::from_secs(120),
    );
    assert_eq!(out.code, Some(4), "{out:?}");
    for part in [
        "45.695000",
        "-118.841000",
        "-35.363262",
        "149.165237",
        "site.max_home_distance_m = 5000 m",
        " m from the vehicle's home",
    ] {
        assert!(out.stderr.contains(part), "{part} missing: {}", out.stderr);
    }
    assert!(
        mock.messages_of_type("MISSION_COUNT").is_empty(),
        "a refused mission was sent"
    );
    let near = mission("tests/data/daemon-short.toml");
    let out = run_skyrelay(
        &["upload", &near, "--connect", &url],
        Duration::from_secs(120),
    );
    assert_eq!(out.code, Some(0), "{out:?}");
    assert!(out.stdout.contains("verified"), "{}", out.stdout);
}

/// `upload MISSION.toml` reads the vehicle's limits as `run` does and refuses a plan beyond
/// them with exit 4 before anything is sent; `--vehicle-limits ignore` uploads it.
#[test]
fn upload_refuses_a_plan_beyond_the_vehicles_limits() {
    // PX4 holding MPC_XY_VEL_MAX = 5 m/s; the mission plans up to 10 m/s.
    let mock = Mock::start(&["--personality", "px4", "--param", "MPC_XY_VEL_MAX=5"]);
    let url = mock.url();
    let m = mission("tests/data/daemon-short.toml");
    let out = run_skyrelay(&["upload", &m, "--connect", &url], Duration::from_secs(120));
    assert_eq!(out.code, Some(4), "{out:?}");
    for part in ["MPC_XY_VEL_MAX = 5", "speed", "nothing sent"] {
        assert!(out.stderr.contains(part), "{part} missing: {}", out.stderr);
    }
    assert!(
        mock.messages_of_type("MISSION_COUNT").is_empty(),
        "a refused mission was sent"
    );
    let out = run_skyrelay(
        &[
            "upload",
            &m,
            "--connect",
            &url,
            "--vehicle-limits",
            "ignore",
        ],
        Duration::from_secs(120),
    );
    assert_eq!(out.code, Some(0), "{out:?}");
    assert!(out.stdout.contains("verified"), "{}", out.stdout);
    // Clamped: planned after the limits are read, at PX4's fastest mission leg 0.9 × 5 m/s.
    let out = run_skyrelay(
        &["upload", &m, "--connect", &url, "--vehicle-limits", "clamp"],
        Duration::from_secs(120),
    );
    assert_eq!(out.code, Some(0), "{out:?}");
    assert!(out.stdout.contains("verified"), "{}", out.stdout);
    assert!(
        out.stderr
            .contains("vehicle.v_max_mps 5 -> 4.500 m/s (0.9·MPC_XY_VEL_MAX"),
        "{}",
        out.stderr
    );
    // The mock writes its state at 5 Hz: wait for the second accepted upload (ignore, then clamp).
    let st = wait_until(Duration::from_secs(5), || {
        let st = mock.state()?;
        (st["uploads_accepted"].as_u64()? >= 2).then_some(st)
    })
    .expect("the clamped upload in the mock's state");
    let (speeds, top) = change_speeds(&st);
    assert!(
        top <= 4.5 + 1e-3 && top > 2.0,
        "DO_CHANGE_SPEED {speeds:?} (clamped V_max 4.5 m/s)"
    );
}

#[test]
fn upload_warns_of_a_plan_faster_than_px4s_fastest_mission_leg() {
    // MPC_XY_VEL_MAX = 10 m/s holds the 10 m/s plan, but PX4 commands mission legs at most
    // 0.9 × 10 m/s: uploaded, with a warning that it will lag.
    let mock = Mock::start(&["--personality", "px4", "--param", "MPC_XY_VEL_MAX=10"]);
    let url = mock.url();
    let m = mission("tests/data/daemon-short.toml");
    let out = run_skyrelay(&["upload", &m, "--connect", &url], Duration::from_secs(120));
    assert_eq!(out.code, Some(0), "{out:?}");
    assert!(
        out.stderr.contains(
            "above the fastest mission leg the vehicle commands (0.9·MPC_XY_VEL_MAX = 9.000 m/s)"
        ),
        "{}",
        out.stderr
    );
    // The same mission clamped plans within it: no warning.
    let out = run_skyrelay(
        &["upload", &m, "--connect", &url, "--vehicle-limits", "clamp"],
        Duration::from_secs(120),
    );
    assert_eq!(out.code, Some(0), "{out:?}");
    assert!(
        !out.stderr
            .contains("fastest mission leg the vehicle commands"),
        "{}",
        out.stderr
    );
}

/// In flight the control loop feeds systemd: STATUS= lines with the flight's state, plan time
/// and tracking error, and WATCHDOG=1 pings while the loop beats (guided flight on the mock).
#[test]
fn a_flight_reports_its_state_and_pings_the_watchdog_from_the_control_loop() {
    let mock = Mock::start(&["--duration", "90"]);
    let m = mission("tests/data/daemon-short.toml");
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sd = std::os::unix::net::UnixDatagram::bind(&sock_path).unwrap();
    sd.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let url = mock.url();
    let daemon = Skyrelay::spawn_env(
        &["run", &m, "--connect", &url, "--arm", "--mode", "guided"],
        &[
            ("RUST_LOG", "warn"),
            ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "400000"),
        ],
    );
    let mut got = Vec::new();
    let mut buf = [0u8; 512];
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    // Until two flying states with different plan times, and pings after the first.
    let flying = |g: &[String]| {
        g.iter()
            .filter(|s| s.starts_with("STATUS=Flying: plan time "))
            .collect::<std::collections::BTreeSet<_>>()
            .len()
    };
    while std::time::Instant::now() < deadline && flying(&got) < 2 {
        if let Ok(n) = sd.recv(&mut buf) {
            got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
        }
    }
    let first = got
        .iter()
        .position(|s| s.starts_with("STATUS=Flying"))
        .unwrap_or(got.len());
    daemon.signal(15);
    let out = daemon.wait(Duration::from_secs(20));
    assert!(flying(&got) >= 2, "{got:?}\n{}", out.stderr);
    assert!(
        got[first..].iter().any(|s| s == "WATCHDOG=1"),
        "no ping in flight: {got:?}"
    );
    assert!(
        got.iter()
            .any(|s| s.contains("tracking error") && s.contains("authority held")),
        "{got:?}"
    );
    assert_eq!(out.code, Some(0), "{}", out.stderr);
}
