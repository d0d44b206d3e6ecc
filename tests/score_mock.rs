//! A .tlog recorded from a mock flight (sitl/mock_autopilot.py): a pymavlink ground-station
//! script takes off in GUIDED, streams the plan as position+velocity setpoints and logs every
//! message it receives as pymavlink's `mavfile.recv_msg` and MAVProxy write a tlog
//! (`struct.pack('>Q', usec) + msg.get_msgbuf()`); the log is read and scored.

mod common;

use skyrelay::config::Mission;
use skyrelay::mission::geo::LocalFrame;
use skyrelay::record::track::AltitudeRef;
use skyrelay::record::{score, tlog, LinkSource, Track};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The ground station: takes off to the flight height in GUIDED, then streams the setpoints
/// of argv[3] (JSON [[t, n, e, d, vn, ve, vd], ...]) at their times; logs to argv[2].
const GCS: &str = r#"
import json, struct, sys, time
from pymavlink import mavutil
port, out, sp_path, alt = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
sps = json.load(open(sp_path))
m = mavutil.mavlink_connection("udpout:127.0.0.1:" + port, source_system=255,
                               source_component=190)
log = open(out, "wb")
def recv(timeout):
    msg = m.recv_match(blocking=True, timeout=timeout)
    if msg is not None and msg.get_type() != "BAD_DATA":
        log.write(struct.pack(">Q", int(time.time() * 1.0e6) & ~3) + msg.get_msgbuf())
    return msg
deadline = time.time() + 90
def hb():
    m.mav.heartbeat_send(6, 8, 0, 0, 4)
hb()
first = None
end = time.time() + 20
while first is None and time.time() < end:
    msg = recv(0.5)
    if msg is not None and msg.get_type() == "HEARTBEAT":
        first = msg
    elif msg is None:
        hb()
if first is None:
    sys.exit("no heartbeat from the mock")
sysid, comp = first.get_srcSystem(), first.get_srcComponent()
def cmd(c, *p):
    p = list(p) + [0] * (7 - len(p))
    m.mav.command_long_send(sysid, comp, c, 0, *p)
def until(pred, what, timeout):
    end = time.time() + timeout
    last = 0
    while time.time() < min(end, deadline):
        if time.time() - last > 0.5:
            hb(); last = time.time()
        msg = recv(0.2)
        if msg is not None and pred(msg):
            return msg
    sys.exit("timed out waiting for " + what)
cmd(176, 1, 4)  # GUIDED
until(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == sysid
      and x.custom_mode == 4, "GUIDED", 10)
cmd(400, 1)  # arm
until(lambda x: x.get_type() == "HEARTBEAT" and x.get_srcSystem() == sysid
      and x.base_mode & 128, "armed", 10)
cmd(22, 0, 0, 0, 0, 0, 0, alt)  # take off
until(lambda x: x.get_type() == "GLOBAL_POSITION_INT" and x.relative_alt >= (alt - 0.2) * 1e3,
      "the flight height", 30)
t0 = time.time()
print("STREAM", int(t0 * 1e6), flush=True)
i, last = 0, 0
while i < len(sps) and time.time() < deadline:
    now = time.time() - t0
    while i < len(sps) and sps[i][0] <= now:
        t, n, e, d, vn, ve, vd = sps[i]
        m.mav.set_position_target_local_ned_send(0, sysid, comp, 1, 3520, n, e, d, vn, ve, vd,
                                                 0, 0, 0, 0, 0)
        i += 1
    if time.time() - last > 0.5:
        hb(); last = time.time()
    recv(0.02)
end = time.time() + 1.5
while time.time() < end:
    recv(0.05)
log.close()
print("DONE", flush=True)
"#;

#[test]
fn a_tlog_of_a_mock_flight_is_read_and_scored() {
    let mut m = Mission::load(common::manifest_dir().join("tests/data/daemon-short.toml")).unwrap();
    m.horizon.duration_s = 20.0;
    m.site.altitude_m = 10.0;
    m.validate().unwrap();
    let plan = skyrelay::plan::make_plan(&m).unwrap();
    let frame = LocalFrame::from_mission(&m);
    // The mock's home is S: its LOCAL_NED is NED relative to S.
    let h = m.site.altitude_m;
    let mut sps = Vec::new();
    let mut t = 0.0;
    while t <= plan.end_time_s() {
        let k = plan.sample(t);
        let p = frame.local_to_ned([k.pos[0], k.pos[1], h]);
        let v = frame.vec_to_ned([k.vel[0], k.vel[1], 0.0]);
        sps.push([t, p[0], p[1], p[2], v[0], v[1], v[2]]);
        t += 0.1;
    }
    let dir = tempfile::tempdir().unwrap();
    let sp_path = dir.path().join("setpoints.json");
    std::fs::write(&sp_path, serde_json::to_string(&sps).unwrap()).unwrap();
    let tlog_path = dir.path().join("mock.tlog");
    let mock = common::Mock::start(&["--duration", "150"]);
    let started = Instant::now();
    let mut child = Command::new(common::python())
        .arg("-c")
        .arg(GCS)
        .arg(mock.port().to_string())
        .arg(&tlog_path)
        .arg(&sp_path)
        .arg(h.to_string())
        .env("MAVLINK20", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the ground-station script");
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the ground-station script did not finish in 120 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        status.success(),
        "ground station failed: {stdout}\n{}\nmock: {}",
        String::from_utf8_lossy(&out.stderr),
        mock.stderr()
    );
    let stream_us: u64 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("STREAM "))
        .and_then(|v| v.trim().parse().ok())
        .expect("STREAM time printed");

    let pos = tlog::read_positions(&tlog_path, None).unwrap();
    println!(
        "tlog: {:?}, {} fixes from system {}",
        pos.stats,
        pos.msl.len(),
        pos.system_id
    );
    assert_eq!(pos.system_id, 1);
    assert!(
        !pos.stats.truncated && pos.stats.skipped_bytes == 0,
        "{:?}",
        pos.stats
    );
    let track = Track::from_fixes(&frame, &pos.above_home, AltitudeRef::AboveHome).unwrap();
    let sm = track.sampling();
    println!("{sm:?}");
    assert!(
        sm.median_interval_s <= 0.3,
        "GLOBAL_POSITION_INT at 4 Hz: {sm:?}"
    );
    // Slot 0 when the setpoint stream began; the auto start (first fix at flight height) is
    // within a second of it.
    let start = (stream_us as f64 - pos.t0_us as f64) * 1e-6;
    let auto = score::airborne_start_s(&track, h).unwrap();
    assert!(
        (auto - start).abs() < 1.5,
        "auto start {auto} vs stream start {start}"
    );
    let flown = score::score_track(&plan.parameters, &track, start, LinkSource::Mission).unwrap();
    let planned = plan.summary.avg_throughput_bps;
    let ratio = flown.avg_throughput_bps / planned;
    println!(
        "mock flight: flown {:.4e} / planned {planned:.4e} bit/s = {ratio:.4} ({} of {} slots)",
        flown.avg_throughput_bps,
        flown.covered_slots,
        m.slots()
    );
    assert_eq!(flown.covered_slots, m.slots());
    // Close to 1 either way: the plan is a local optimum and the vehicle flies a little off
    // it (lag, height), which can cost or, slightly, gain.
    assert!(ratio > 0.9 && ratio < 1.02, "{ratio}");
    // The same log through the CLI (auto start).
    let mission_path = dir.path().join("mission.toml");
    std::fs::write(&mission_path, m.to_toml_string()).unwrap();
    let cli = common::run_skyrelay(
        &[
            "score",
            mission_path.to_str().unwrap(),
            "--track",
            tlog_path.to_str().unwrap(),
            "--json",
        ],
        Duration::from_secs(60),
    );
    assert!(cli.success(), "{}", cli.stderr);
    let v: serde_json::Value = serde_json::from_str(cli.stdout.trim()).unwrap();
    println!("{v}");
    assert!(v["ratio"].as_f64().unwrap() > 0.85, "{v}");
}
