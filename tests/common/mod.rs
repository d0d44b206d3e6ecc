//! Test harness shared by skyrelay's integration tests: starts the Python test peers
//! (`sitl/mock_autopilot.py`, `sitl/mavsdk_vehicle.py`) on free loopback ports and runs the
//! skyrelay binary with a bound on its run time; also one-shot Python helpers
//! (`run_python`, `mavwp_load`) for the export tests.
//!
//! Use from a test crate with `mod common;`. Every peer is bounded by its own `--duration`
//! and killed (and reaped) when its handle is dropped, so a failing test leaves no process.
//!
//! Python comes from env `SKYRELAY_PYTHON`, else `sitl/.venv/bin/python` under the crate
//! (created by `bash scripts/test.sh`).
#![allow(dead_code)]

pub mod sitl;

use std::io::{BufRead, BufReader, Read};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::thread;
use std::time::{Duration, Instant};

/// How long a peer may take to print READY (Python start-up on a loaded 2-core box).
pub const READY_TIMEOUT: Duration = Duration::from_secs(30);
/// Default `--duration` given to a peer when the test does not pass one.
pub const DEFAULT_PEER_DURATION_S: u32 = 180;

/// Root of the crate (where `sitl/` lives).
pub fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The Python interpreter that has pymavlink and mavsdk installed.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("SKYRELAY_PYTHON") {
        if !p.is_empty() {
            return PathBuf::from(p);
        }
    }
    let p = manifest_dir().join("sitl/.venv/bin/python");
    assert!(
        p.exists(),
        "no Python for the test peers: set SKYRELAY_PYTHON or run `bash scripts/test.sh` \
         (it creates {}).",
        p.display()
    );
    p
}

/// A UDP port on 127.0.0.1 that was free a moment ago.
/// RC_CHANNELS_OVERRIDE of a pilot's mode switch alone: channel 5 at `us` µs, channels 1–8
/// otherwise UINT16_MAX (left to the radio), 9–18 zero (ignored), to `target`.
pub fn mode_switch_override(target: (u8, u8), us: u16) -> mavlink::dialects::common::MavMessage {
    use mavlink::dialects::common::{MavMessage, RC_CHANNELS_OVERRIDE_DATA};
    let keep = u16::MAX;
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        chan1_raw: keep,
        chan2_raw: keep,
        chan3_raw: keep,
        chan4_raw: keep,
        chan5_raw: us,
        chan6_raw: keep,
        chan7_raw: keep,
        chan8_raw: keep,
        target_system: target.0,
        target_component: target.1,
        ..RC_CHANNELS_OVERRIDE_DATA::default()
    })
}

pub fn free_udp_port() -> u16 {
    let s = UdpSocket::bind("127.0.0.1:0").expect("bind an ephemeral UDP port on 127.0.0.1");
    s.local_addr().expect("local addr").port()
}

/// A running Python peer: kills and reaps the process on drop.
struct Peer {
    child: Option<Child>,
    stderr_path: PathBuf,
    name: &'static str,
}

impl Peer {
    /// Spawn `python script args...`, wait for the READY line on stdout.
    fn spawn(
        name: &'static str,
        script: &str,
        args: &[String],
        dir: &Path,
    ) -> Result<Peer, String> {
        let stderr_path = dir.join(format!("{name}.stderr"));
        let stderr = std::fs::File::create(&stderr_path).map_err(|e| e.to_string())?;
        let mut child = Command::new(python())
            .arg(manifest_dir().join("sitl").join(script))
            .args(args)
            .env("MAVLINK20", "1")
            .env("PYTHONUNBUFFERED", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(stderr))
            .spawn()
            .map_err(|e| format!("cannot start {} {script}: {e}", python().display()))?;
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = mpsc::channel();
        thread::spawn(move || {
            let mut r = BufReader::new(stdout);
            let mut line = String::new();
            loop {
                line.clear();
                match r.read_line(&mut line) {
                    Ok(0) | Err(_) => break,
                    Ok(_) => {
                        if line.trim() == "READY" {
                            let _ = tx.send(());
                        }
                    }
                }
            }
        });
        let mut peer = Peer {
            child: Some(child),
            stderr_path,
            name,
        };
        let deadline = Instant::now() + READY_TIMEOUT;
        loop {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(()) => return Ok(peer),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => {}
            }
            if let Some(status) = peer.try_wait() {
                return Err(format!(
                    "{name} exited ({status}) before READY; stderr:\n{}",
                    peer.stderr()
                ));
            }
            if Instant::now() > deadline {
                return Err(format!(
                    "{name} printed no READY within {READY_TIMEOUT:?}; stderr:\n{}",
                    peer.stderr()
                ));
            }
        }
    }

    fn try_wait(&mut self) -> Option<ExitStatus> {
        self.child
            .as_mut()
            .and_then(|c| c.try_wait().ok().flatten())
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        self.stop();
    }
}

fn has_flag(args: &[&str], flag: &str) -> bool {
    args.iter()
        .any(|a| *a == flag || a.starts_with(&format!("{flag}=")))
}

/// The value given to `flag` in `args`, as `--flag VALUE` or `--flag=VALUE`.
fn flag_value(args: &[&str], flag: &str) -> Option<String> {
    let eq = format!("{flag}=");
    for (i, a) in args.iter().enumerate() {
        if *a == flag {
            return args.get(i + 1).map(|v| v.to_string());
        }
        if let Some(v) = a.strip_prefix(&eq) {
            return Some(v.to_string());
        }
    }
    None
}

/// Start a peer on a fresh port, retrying a few times if the port was taken meanwhile.
fn start_with_port<F>(
    name: &'static str,
    script: &str,
    make_args: F,
) -> (Peer, u16, tempfile::TempDir)
where
    F: Fn(u16, &Path) -> Vec<String>,
{
    let mut last = String::new();
    for _ in 0..3 {
        let dir = tempfile::tempdir().expect("temp dir");
        let port = free_udp_port();
        let args = make_args(port, dir.path());
        match Peer::spawn(name, script, &args, dir.path()) {
            Ok(p) => return (p, port, dir),
            Err(e) => last = e,
        }
    }
    panic!("could not start {name}: {last}");
}

/// `sitl/mock_autopilot.py` on a free loopback port.
pub struct Mock {
    peer: Peer,
    port: u16,
    listening: bool,
    log: PathBuf,
    state: PathBuf,
    dir: tempfile::TempDir,
}

impl Mock {
    /// Start the mock listening (`udpin`) on a free port of 127.0.0.1. `args` are passed on
    /// (e.g. `&["--personality", "px4", "--drop", "0.1"]`); the harness adds `--connect`,
    /// `--log` and `--duration` unless they are given. Waits for READY; panics with the mock's
    /// stderr if it does not start.
    pub fn start(args: &[&str]) -> Mock {
        Self::start_inner(args, true)
    }

    /// Start the mock in `udpout` mode: it sends to a free port on 127.0.0.1, where skyrelay
    /// listens (`mock.url()` is then `udpin:127.0.0.1:PORT`).
    pub fn start_udpout(args: &[&str]) -> Mock {
        Self::start_inner(args, false)
    }

    fn start_inner(args: &[&str], listening: bool) -> Mock {
        let user: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        let own_connect = has_flag(args, "--connect");
        let own_log = has_flag(args, "--log");
        let own_duration = has_flag(args, "--duration");
        let own_state = has_flag(args, "--state");
        let (peer, port, dir) =
            start_with_port("mock_autopilot", "mock_autopilot.py", |port, dir| {
                let mut a = user.clone();
                if !own_connect {
                    let mode = if listening { "udpin" } else { "udpout" };
                    a.push("--connect".into());
                    a.push(format!("{mode}:127.0.0.1:{port}"));
                }
                if !own_log {
                    a.push("--log".into());
                    a.push(dir.join("mock.jsonl").display().to_string());
                }
                if !own_duration {
                    a.push("--duration".into());
                    a.push(DEFAULT_PEER_DURATION_S.to_string());
                }
                if !own_state {
                    a.push("--state".into());
                    a.push(dir.join("state.json").display().to_string());
                }
                a
            });
        let state = flag_value(args, "--state")
            .map(PathBuf::from)
            .unwrap_or_else(|| dir.path().join("state.json"));
        let log = flag_value(args, "--log")
            .map(PathBuf::from)
            .unwrap_or_else(|| dir.path().join("mock.jsonl"));
        Mock {
            peer,
            port,
            listening,
            log,
            state,
            dir,
        }
    }

    /// The connection string for skyrelay: `udpout:127.0.0.1:PORT` when the mock listens,
    /// `udpin:127.0.0.1:PORT` when the mock was started with [`Mock::start_udpout`].
    pub fn url(&self) -> String {
        if self.listening {
            format!("udpout:127.0.0.1:{}", self.port)
        } else {
            format!("udpin:127.0.0.1:{}", self.port)
        }
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    /// The mock's JSON-lines log of received messages.
    pub fn log_path(&self) -> &Path {
        &self.log
    }

    /// A scratch directory that lives as long as the mock (for key files, waypoint files...).
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Every message the mock has received so far, one JSON object each:
    /// `t` (unix seconds), `src_system`, `src_component`, `type` (message name) and the
    /// message's fields (its own `type` field is renamed `mavtype`). A partly written last
    /// line is skipped.
    pub fn log_messages(&self) -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        text.lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// The logged messages of one type, e.g. `"SET_POSITION_TARGET_LOCAL_NED"`.
    pub fn messages_of_type(&self, ty: &str) -> Vec<serde_json::Value> {
        self.log_messages()
            .into_iter()
            .filter(|m| m["type"] == ty)
            .collect()
    }

    /// The vehicle's true state as the mock last wrote it (5 Hz, and only while running):
    /// `t`, `armed`, `custom_mode`, `behaviour` ("AUTO", "GUIDED", "LOITER", ...), `landed`,
    /// `pos_ned` / `vel_ned` (m, m/s, NED from home), `current` (mission item), `mission_state`
    /// ("not_started", "started", "complete"), `uploading`, `uploads_accepted`, `opaque_id`,
    /// `wp_speed`, and `mission` (the stored items, as they would read back). `None` before
    /// the first write.
    pub fn state(&self) -> Option<serde_json::Value> {
        let text = std::fs::read_to_string(&self.state).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// The mock's stderr so far (diagnostics, exit statistics).
    pub fn stderr(&self) -> String {
        self.peer.stderr()
    }

    /// `Some(status)` once the mock has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.peer.try_wait()
    }

    /// Kill the mock now (it is also killed on drop).
    pub fn stop(&mut self) {
        self.peer.stop();
    }
}

/// `sitl/mavsdk_vehicle.py`: the real MAVSDK `MissionRawServer` acting as a vehicle.
pub struct MavsdkVehicle {
    peer: Peer,
    port: u16,
    out: PathBuf,
    dir: tempfile::TempDir,
}

impl MavsdkVehicle {
    /// Start the vehicle listening on a free port of 127.0.0.1 (system 1, component 1 unless
    /// `--sysid` / `--compid` are in `args`). Waits for READY.
    pub fn start(args: &[&str]) -> MavsdkVehicle {
        let user: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        let own_duration = has_flag(args, "--duration");
        let (peer, port, dir) =
            start_with_port("mavsdk_vehicle", "mavsdk_vehicle.py", |port, dir| {
                let mut a = user.clone();
                a.push("--port".into());
                a.push(port.to_string());
                a.push("--out".into());
                a.push(dir.join("missions.json").display().to_string());
                if !own_duration {
                    a.push("--duration".into());
                    a.push(DEFAULT_PEER_DURATION_S.to_string());
                }
                a
            });
        let out = dir.path().join("missions.json");
        MavsdkVehicle {
            peer,
            port,
            out,
            dir,
        }
    }

    /// skyrelay's connection string for this vehicle: `udpout:127.0.0.1:PORT`.
    pub fn url(&self) -> String {
        format!("udpout:127.0.0.1:{}", self.port)
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// Every mission the vehicle has received so far, oldest first. Each is
    /// `{"t": unix_s, "result": "SUCCESS"|..., "items": [{seq, frame, command, current,
    /// autocontinue, param1..param4, x, y, z, mission_type}, ...]}`.
    pub fn missions(&self) -> Vec<serde_json::Value> {
        let text = std::fs::read_to_string(&self.out).unwrap_or_default();
        match serde_json::from_str::<serde_json::Value>(&text) {
            Ok(serde_json::Value::Array(v)) => v,
            _ => Vec::new(),
        }
    }

    /// Wait up to `timeout` for at least `n` received missions.
    pub fn wait_missions(&self, n: usize, timeout: Duration) -> Vec<serde_json::Value> {
        let deadline = Instant::now() + timeout;
        loop {
            let m = self.missions();
            if m.len() >= n || Instant::now() > deadline {
                return m;
            }
            thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn stderr(&self) -> String {
        self.peer.stderr()
    }

    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.peer.try_wait()
    }

    pub fn stop(&mut self) {
        self.peer.stop();
    }
}

/// What a bounded run of the skyrelay binary produced.
#[derive(Debug)]
pub struct RunOutput {
    /// `None` when it was killed at the timeout.
    pub code: Option<i32>,
    pub timed_out: bool,
    pub stdout: String,
    pub stderr: String,
    pub elapsed: Duration,
}

impl RunOutput {
    pub fn success(&self) -> bool {
        self.code == Some(0)
    }
}

/// Waits for `child` to exit until `timeout` after `start`, then kills it: (exit status if it
/// exited by itself, whether it was killed).
fn wait_or_kill(
    child: &mut Child,
    start: Instant,
    timeout: Duration,
) -> (Option<ExitStatus>, bool) {
    loop {
        if let Ok(Some(s)) = child.try_wait() {
            return (Some(s), false);
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            return (None, true);
        }
        thread::sleep(Duration::from_millis(20));
    }
}

/// Run the skyrelay binary with `args`; killed after `timeout`.
pub fn run_skyrelay(args: &[&str], timeout: Duration) -> RunOutput {
    run_skyrelay_env(args, &[], timeout)
}

/// Like [`run_skyrelay`] with extra environment variables.
pub fn run_skyrelay_env(args: &[&str], env: &[(&str, &str)], timeout: Duration) -> RunOutput {
    let start = Instant::now();
    let (args, _out_dir) = own_out(args);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_skyrelay"));
    cmd.args(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("start the skyrelay binary");
    let out = drain(child.stdout.take());
    let err = drain(child.stderr.take());
    let (status, timed_out) = wait_or_kill(&mut child, start, timeout);
    RunOutput {
        code: status.and_then(|s| s.code()),
        timed_out,
        stdout: out.join().unwrap_or_default(),
        stderr: err.join().unwrap_or_default(),
        elapsed: start.elapsed(),
    }
}

/// A running skyrelay process (e.g. the daemon) that the test stops itself; killed on drop.
pub struct Skyrelay {
    child: Option<Child>,
    out: Option<thread::JoinHandle<String>>,
    err: Option<thread::JoinHandle<String>>,
    /// The flight record's folder of a `run` (see [`own_out`]), removed with the daemon.
    _out_dir: Option<tempfile::TempDir>,
}

/// `args` with `--out <a temporary folder>` added to a `run` that names no `--out`, and that
/// folder: every daemon a test starts writes its flight record there, not into the crate's
/// `out/` (where the tests running at once overwrote each other's record and a newcomer's dry
/// run).
fn own_out(args: &[&str]) -> (Vec<String>, Option<tempfile::TempDir>) {
    if !needs_out(args) {
        return (args.iter().map(|s| s.to_string()).collect(), None);
    }
    let dir = tempfile::tempdir().expect("temp dir for the flight record");
    (with_out(args, &dir.path().join("out")), Some(dir))
}

/// Whether `args` are a `run` that names no `--out` (and so would write the default `out/`).
pub fn needs_out(args: &[&str]) -> bool {
    args.contains(&"run") && !args.contains(&"--out")
}

/// `args` with `--out out` added where [`needs_out`].
pub fn with_out(args: &[&str], out: &std::path::Path) -> Vec<String> {
    let mut a: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    if needs_out(args) {
        a.push("--out".into());
        a.push(out.display().to_string());
    }
    a
}

impl Skyrelay {
    pub fn spawn(args: &[&str]) -> Skyrelay {
        Self::spawn_env(args, &[])
    }

    /// As [`Skyrelay::spawn`], with extra environment variables.
    pub fn spawn_env(args: &[&str], env: &[(&str, &str)]) -> Skyrelay {
        let (args, out_dir) = own_out(args);
        let mut child = Command::new(env!("CARGO_BIN_EXE_skyrelay"))
            .args(&args)
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start the skyrelay binary");
        let out = Some(drain(child.stdout.take()));
        let err = Some(drain(child.stderr.take()));
        Skyrelay {
            child: Some(child),
            out,
            err,
            _out_dir: out_dir,
        }
    }

    /// The OS process id (to send SIGINT/SIGTERM with `kill`).
    pub fn id(&self) -> u32 {
        self.child.as_ref().map(|c| c.id()).unwrap_or(0)
    }

    /// Send a signal by number (2 = SIGINT, 15 = SIGTERM) with the `kill` utility.
    pub fn signal(&self, sig: i32) {
        let _ = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(self.id().to_string())
            .status();
    }

    /// Wait up to `timeout` for the process to exit by itself (killed after that).
    pub fn wait(mut self, timeout: Duration) -> RunOutput {
        let start = Instant::now();
        let mut child = self.child.take().expect("child");
        let (status, timed_out) = wait_or_kill(&mut child, start, timeout);
        RunOutput {
            code: status.and_then(|s| s.code()),
            timed_out,
            stdout: self
                .out
                .take()
                .map(|h| h.join().unwrap_or_default())
                .unwrap_or_default(),
            stderr: self
                .err
                .take()
                .map(|h| h.join().unwrap_or_default())
                .unwrap_or_default(),
            elapsed: start.elapsed(),
        }
    }
}

impl Drop for Skyrelay {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn drain<R: Read + Send + 'static>(r: Option<R>) -> thread::JoinHandle<String> {
    thread::spawn(move || {
        let mut s = String::new();
        if let Some(mut r) = r {
            let mut buf = Vec::new();
            let _ = r.read_to_end(&mut buf);
            s = String::from_utf8_lossy(&buf).into_owned();
        }
        s
    })
}

/// Poll `f` every 50 ms until it returns `Some`, or `None` after `timeout`.
pub fn wait_until<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() > deadline {
            return None;
        }
        thread::sleep(Duration::from_millis(50));
    }
}

/// Write a 32-byte MAVLink signing key (raw bytes) to `dir/name` and return its path.
pub fn write_signing_key(dir: &Path, name: &str, key: &[u8; 32]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, key).expect("write key file");
    p
}

// ---- Python one-shot helpers (used by the export tests) ----

/// Runs a Python snippet with `args`, returns its stdout; panics with stderr on failure.
pub fn run_python(code: &str, args: &[&str]) -> String {
    let out = Command::new(python())
        .arg("-c")
        .arg(code)
        .args(args)
        .env("MAVLINK20", "1")
        .output()
        .expect("cannot start the Python test peer");
    assert!(
        out.status.success(),
        "python failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("python printed non-UTF-8")
}

/// One item as pymavlink's `mavwp.MAVWPLoader` loaded it.
#[derive(Debug, serde::Deserialize)]
pub struct PyItem {
    pub seq: u32,
    pub frame: u32,
    pub command: u32,
    pub current: u32,
    pub autocontinue: u32,
    /// param1..4, `None` for NaN.
    pub params: [Option<f64>; 4],
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// Loads a .waypoints file with pymavlink's MAVWPLoader.
pub fn mavwp_load(path: &std::path::Path) -> Vec<PyItem> {
    const CODE: &str = r#"
import json, math, sys
from pymavlink import mavwp
w = mavwp.MAVWPLoader()
n = w.load(sys.argv[1])
nan = lambda v: None if math.isnan(v) else v
out = [dict(seq=p.seq, frame=p.frame, command=p.command, current=p.current,
            autocontinue=p.autocontinue,
            params=[nan(p.param1), nan(p.param2), nan(p.param3), nan(p.param4)],
            x=p.x, y=p.y, z=p.z) for p in (w.wp(i) for i in range(w.count()))]
assert n == len(out)
print(json.dumps(out))
"#;
    let text = run_python(CODE, &[path.to_str().expect("utf-8 path")]);
    serde_json::from_str(&text).expect("pymavlink output is JSON")
}

/// Validates a JSON file against a JSON schema with Python's `jsonschema`; returns the error
/// message, or None when valid.
pub fn jsonschema_errors(doc: &std::path::Path, schema: &std::path::Path) -> Option<String> {
    const CODE: &str = r#"
import json, sys, jsonschema
doc = json.load(open(sys.argv[1]))
schema = json.load(open(sys.argv[2]))
cls = jsonschema.validators.validator_for(schema)
cls.check_schema(schema)
errs = sorted(cls(schema).iter_errors(doc), key=lambda e: list(e.path))
print("\n".join("%s: %s" % (list(e.path), e.message) for e in errs))
"#;
    let out = run_python(CODE, &[doc.to_str().unwrap(), schema.to_str().unwrap()]);
    let out = out.trim();
    (!out.is_empty()).then(|| out.to_string())
}

/// A mission at the default site (Pendleton, bearing east) with `extra` TOML appended.
pub fn mission(extra: &str) -> skyrelay::config::Mission {
    skyrelay::config::Mission::from_toml_str(&format!(
        r#"
name = "synthetic"
[site]
source = {{ lat_deg = 45.695, lon_deg = -118.841, alt_m = 450.0 }}
destination = {{ distance_m = 2000.0, bearing_deg = 90.0 }}
[planner]
scheme = "static"
{extra}
"#
    ))
    .unwrap()
}

/// A plan flown like the paper's: hover at S, accelerate toward D at A_max to V_max, brake,
/// hover, with a sideways excursion and a turn; integrated from accelerations.
pub fn synthetic_plan(m: &skyrelay::config::Mission) -> skyrelay::trajectory::Plan {
    use skyrelay::mission::synthetic::{plan_from_accelerations, transfer_accelerations};
    let a = m.vehicle.a_max_mps2;
    let v = m.vehicle.v_max_mps;
    let mut acc = transfer_accelerations(1800.0, v, a, m.horizon.slot_s, 90, 8);
    // Sideways out and back (rest to rest) with a circular-ish wiggle.
    for k in 0..40 {
        let th = k as f64 / 40.0 * std::f64::consts::TAU;
        acc.push([0.6 * a * th.sin(), 0.8 * a * th.cos()]);
    }
    acc.resize(200, [0.0, 0.0]);
    plan_from_accelerations(m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc)
}

/// The DO_CHANGE_SPEED speeds (m/s) of the mission in a [`Mock::state`], and their largest.
pub fn change_speeds(state: &serde_json::Value) -> (Vec<f64>, f64) {
    let speeds: Vec<f64> = state["mission"]
        .as_array()
        .map(|items| {
            items
                .iter()
                .filter(|it| it["command"] == 178)
                .filter_map(|it| it["param2"].as_f64())
                .collect()
        })
        .unwrap_or_default();
    let top = speeds.iter().cloned().fold(0.0, f64::max);
    (speeds, top)
}
