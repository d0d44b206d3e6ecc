//! The real autopilots for the flight tests: ArduCopter 4.5 and PX4 1.14 (SIH) SITL from
//! `../shared/sitl` (or env `SKYRELAY_SITL_DIR`), each start on its own instance with a fresh
//! TMPDIR, killed and reaped when dropped.
//!
//! - [`Sitl::start`] finds the SITL (missing: a failure under `CI=true`, else one "skipped"
//!   line and `None`), takes a CPU slot and an instance by `flock` on lock files in
//!   `/tmp/skyrelay-sitl-locks/` (instances named in env `SKYRELAY_SITL_SKIP`, a comma list, are
//!   never used; an instance whose ports are taken is passed over), and starts it with its home
//!   at the mission's S.
//! - [`Link`]: the test's own second telemetry link (ArduCopter: its TCP port 5760+10·I;
//!   PX4: its GCS link, UDP 18570+I, which answers whoever sends to it). It records what the
//!   vehicle says (position, mode, armed, STATUSTEXT, acks) with timestamps, and flies as a pilot
//!   (arm, takeoff, modes, mission start, PARAM_SET).
//! - [`Relay`]: a recording UDP relay between the daemon and the vehicle's daemon port
//!   (ArduCopter 14550+10·I, PX4 14540+I), so a test can say what the daemon sent and when.
//! - [`Daemon`]: `skyrelay run` with its stdout lines timestamped (the status lines give the
//!   plan's clock), and [`PlannedPath`] + [`tracking`]: the distance vehicle ↔ plan from the
//!   test's own telemetry.
//!
//! Readiness is never a fixed sleep: [`Link::wait_ready`] retries arming (and disarms at once)
//! until the vehicle accepts, reading the STATUSTEXT reasons, bounded.
#![allow(dead_code)]

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavParamType, MavResult, MavState, MavType,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MANUAL_CONTROL_DATA, NAMED_VALUE_FLOAT_DATA, PARAM_SET_DATA,
};
use mavlink::{MavHeader, MavlinkReader};
use serde_json::Value;
use skyrelay::config::{Geodetic, Mission};
use skyrelay::mission::geo::LocalFrame;
use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::os::unix::io::AsRawFd;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU16, AtomicU8, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

extern "C" {
    fn flock(fd: i32, operation: i32) -> i32;
    fn kill(pid: i32, sig: i32) -> i32;
}
const LOCK_EX: i32 = 2;
const LOCK_NB: i32 = 4;
pub const SIGINT: i32 = 2;
pub const SIGKILL: i32 = 9;
pub const SIGTERM: i32 = 15;

/// Our pilot / observer: a ground station, system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER).
pub const PILOT_SYSTEM: u8 = 255;
pub const PILOT_COMPONENT: u8 = 190;

/// ArduCopter's readiness bound: EKF3 takes 20–45 s to use GPS (more on a loaded machine).
pub const ARDUCOPTER_READY_TIMEOUT: Duration = Duration::from_secs(120);
/// PX4 is ready to arm after about 8 s.
pub const PX4_READY_TIMEOUT: Duration = Duration::from_secs(60);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stack {
    ArduCopter,
    Px4,
}

impl Stack {
    /// The daemon's `--clock` for this stack: PX4 SIH keeps its own lockstep clock (0.87–0.99
    /// of the wall on a loaded machine), so the plan is flown on the autopilot's clock there;
    /// ArduCopter SITL runs on the wall (`--speedup 1`) and flies on the default, the
    /// companion's.
    pub fn daemon_clock(self) -> &'static str {
        match self {
            Stack::ArduCopter => "companion",
            Stack::Px4 => "autopilot",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Stack::ArduCopter => "arducopter",
            Stack::Px4 => "px4",
        }
    }

    /// Instances this stack may use. ArduCopter: not 0 (its UDP 14550 is where every PX4
    /// instance's GCS link sends until it has a partner) and not 3 (its UDP 14580 is PX4
    /// instance 0's API port).
    fn candidates(self) -> Vec<u8> {
        match self {
            Stack::ArduCopter => vec![1, 2, 4, 5, 6, 7, 8, 9],
            Stack::Px4 => (0..=9).collect(),
        }
    }

    /// (UDP ports, TCP ports) instance `i` binds or listens on; all must be free to use it.
    fn ports(self, i: u8) -> (Vec<u16>, Vec<u16>) {
        let i = i as u16;
        match self {
            Stack::ArduCopter => (
                vec![14550 + 10 * i, 5501 + 10 * i],
                vec![5760 + 10 * i, 5763 + 10 * i],
            ),
            Stack::Px4 => (
                vec![
                    14540 + i,
                    14580 + i,
                    18570 + i,
                    14280 + i,
                    13030 + i,
                    19450 + i,
                ],
                vec![],
            ),
        }
    }

    /// Custom mode numbers. ArduCopter: the mode number. PX4: main mode << 16 | sub mode << 24.
    pub fn custom_mode(self, m: Mode) -> u32 {
        let px4 = |main: u32, sub: u32| (main << 16) | (sub << 24);
        match (self, m) {
            (Stack::ArduCopter, Mode::Guided) => 4,
            (Stack::ArduCopter, Mode::Auto) => 3,
            (Stack::ArduCopter, Mode::Loiter) => 5,
            (Stack::ArduCopter, Mode::Brake) => 17,
            (Stack::ArduCopter, Mode::Land) => 9,
            (Stack::ArduCopter, Mode::Takeoff) => 4,
            (Stack::ArduCopter, Mode::Position) => 16,
            (Stack::ArduCopter, Mode::Rtl) => 6,
            (Stack::Px4, Mode::Guided) => px4(6, 0),
            (Stack::Px4, Mode::Auto) => px4(4, 4),
            (Stack::Px4, Mode::Loiter) | (Stack::Px4, Mode::Brake) => px4(4, 3),
            (Stack::Px4, Mode::Land) => px4(4, 6),
            (Stack::Px4, Mode::Takeoff) => px4(4, 2),
            (Stack::Px4, Mode::Position) => px4(3, 0),
            (Stack::Px4, Mode::Rtl) => px4(4, 5),
        }
    }

    /// DO_SET_MODE parameters 1–3 for mode `m`.
    fn set_mode_params(self, m: Mode) -> [f32; 3] {
        let c = self.custom_mode(m);
        match self {
            Stack::ArduCopter => [1.0, c as f32, 0.0],
            Stack::Px4 => [1.0, ((c >> 16) & 0xff) as f32, (c >> 24) as f32],
        }
    }

    /// A readable name of a custom mode (for messages).
    pub fn mode_name(self, custom_mode: u32) -> String {
        for m in [
            Mode::Guided,
            Mode::Auto,
            Mode::Loiter,
            Mode::Brake,
            Mode::Land,
            Mode::Takeoff,
            Mode::Position,
            Mode::Rtl,
        ] {
            if self.custom_mode(m) == custom_mode {
                return format!("{m:?}");
            }
        }
        format!("custom_mode {custom_mode}")
    }
}

/// Flight modes by what they do; [`Stack::custom_mode`] maps them (Guided = GUIDED / OFFBOARD,
/// Auto = AUTO / AUTO.MISSION, Loiter = LOITER / AUTO.LOITER, Brake = BRAKE / AUTO.LOITER,
/// Takeoff = GUIDED / AUTO.TAKEOFF, Position = POSHOLD / POSCTL: a pilot's stick-flown hold,
/// Rtl = RTL / AUTO.RTL).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Guided,
    Auto,
    Loiter,
    Brake,
    Land,
    Takeoff,
    Position,
    Rtl,
}

// ---------------------------------------------------------------------------------------------
// Finding the SITL, locks

/// The SITL folder, or None (after printing the one "skipped" line) when it is missing and
/// CI is not set. Panics under `CI=true` when it is missing.
pub fn sitl_dir(test: &str) -> Option<PathBuf> {
    let dir = match std::env::var_os("SKYRELAY_SITL_DIR") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/sitl"),
    };
    let ok = dir.join("start-arducopter").exists() && dir.join("start-px4").exists();
    if ok {
        return Some(dir);
    }
    if std::env::var("CI").map(|v| v == "true").unwrap_or(false) {
        panic!(
            "{test}: no SITL at {} (start-arducopter and start-px4 expected); CI=true needs the \
             real autopilots: set SKYRELAY_SITL_DIR",
            dir.display()
        );
    }
    println!(
        "{test}: skipped: no SITL at {} (set SKYRELAY_SITL_DIR)",
        dir.display()
    );
    None
}

fn lock_dir() -> PathBuf {
    let d = std::env::temp_dir().join("skyrelay-sitl-locks");
    let _ = std::fs::create_dir_all(&d);
    d
}

/// An exclusive `flock` held as long as the file is open.
pub struct LockFile(File);

fn try_lock(path: &Path) -> Option<LockFile> {
    let f = File::options()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)
        .ok()?;
    // SAFETY: flock on a file descriptor we own; no memory is shared.
    let r = unsafe { flock(f.as_raw_fd(), LOCK_EX | LOCK_NB) };
    (r == 0).then_some(LockFile(f))
}

fn skipped_instances() -> Vec<u8> {
    std::env::var("SKYRELAY_SITL_SKIP")
        .unwrap_or_default()
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect()
}

fn ports_free(udp: &[u16], tcp: &[u16]) -> bool {
    udp.iter().all(|p| UdpSocket::bind(("0.0.0.0", *p)).is_ok())
        && tcp
            .iter()
            .all(|p| TcpListener::bind(("0.0.0.0", *p)).is_ok())
}

/// How many SITLs may run at once on this machine (env `SKYRELAY_SITL_PARALLEL`, default 5):
/// each takes ~12 % of a core, and the daemon and the test beside it more. Measured on 2 cores
/// beside other builds (load average 7-10): 5 at once keep PX4's lockstep clock at 0.993-0.995
/// of the wall clock and ArduCopter's guided tracking at 0.5 m, and overlap ArduCopter's
/// 43 s boots.
fn parallel_slots() -> usize {
    std::env::var("SKYRELAY_SITL_PARALLEL")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|n: &usize| *n >= 1)
        .unwrap_or(5)
}

/// Wait (bounded) for a CPU slot, then for a free instance of `stack`.
fn allocate(stack: Stack) -> (LockFile, u8, LockFile) {
    let deadline = Instant::now() + Duration::from_secs(25 * 60);
    let slot = loop {
        if let Some(l) =
            (0..parallel_slots()).find_map(|k| try_lock(&lock_dir().join(format!("slot-{k}.lock"))))
        {
            break l;
        }
        assert!(
            Instant::now() < deadline,
            "no SITL slot free in 25 min ({} slots in {})",
            parallel_slots(),
            lock_dir().display()
        );
        thread::sleep(Duration::from_millis(500));
    };
    let skip = skipped_instances();
    loop {
        for i in stack.candidates() {
            if skip.contains(&i) {
                continue;
            }
            let Some(l) = try_lock(&lock_dir().join(format!("{}-{i}.lock", stack.name()))) else {
                continue;
            };
            let (udp, tcp) = stack.ports(i);
            if ports_free(&udp, &tcp) {
                return (slot, i, l);
            }
        }
        assert!(
            Instant::now() < deadline,
            "no free {} instance (SKYRELAY_SITL_SKIP={skip:?})",
            stack.name()
        );
        thread::sleep(Duration::from_millis(500));
    }
}

// ---------------------------------------------------------------------------------------------
// The SITL process

/// A running SITL instance; SIGTERM then SIGKILL (bounded) to its process group on drop.
pub struct Sitl {
    pub stack: Stack,
    pub instance: u8,
    pub home: Geodetic,
    child: Option<Child>,
    dir: tempfile::TempDir,
    _instance_lock: LockFile,
    _slot: LockFile,
    pub started: Instant,
}

impl Sitl {
    /// Starts `stack` with its home at `home` (the mission's S). None: skipped (no SITL).
    pub fn start(stack: Stack, home: Geodetic, test: &str) -> Option<Sitl> {
        let root = sitl_dir(test)?;
        let (slot, instance, lock) = allocate(stack);
        let dir = tempfile::tempdir().expect("temp dir");
        let log = File::create(dir.path().join("sitl.log")).expect("sitl log");
        let mut cmd = Command::new(root.join(format!("start-{}", stack.name())));
        cmd.arg(instance.to_string())
            .env("TMPDIR", dir.path())
            .stdin(Stdio::null())
            .stdout(Stdio::from(log.try_clone().expect("dup")))
            .stderr(Stdio::from(log))
            .process_group(0);
        match stack {
            Stack::ArduCopter => {
                cmd.env(
                    "SITL_HOME",
                    format!("{},{},{},0", home.lat_deg, home.lon_deg, home.alt_m),
                );
            }
            Stack::Px4 => {
                cmd.env("PX4_HOME_LAT", home.lat_deg.to_string())
                    .env("PX4_HOME_LON", home.lon_deg.to_string())
                    .env("PX4_HOME_ALT", home.alt_m.to_string());
            }
        }
        let child = cmd.spawn().expect("start the SITL script");
        println!(
            "{test}: {} instance {instance} started (pid {}, folder {})",
            stack.name(),
            child.id(),
            dir.path().display()
        );
        Some(Sitl {
            stack,
            instance,
            home,
            child: Some(child),
            dir,
            _instance_lock: lock,
            _slot: slot,
            started: Instant::now(),
        })
    }

    /// The vehicle's system id (ArduCopter 1, PX4 1+I).
    pub fn sysid(&self) -> u8 {
        match self.stack {
            Stack::ArduCopter => 1,
            Stack::Px4 => 1 + self.instance,
        }
    }

    /// The UDP port the vehicle sends its daemon link to (where the daemon or a relay listens).
    pub fn daemon_port(&self) -> u16 {
        let i = self.instance as u16;
        match self.stack {
            Stack::ArduCopter => 14550 + 10 * i,
            Stack::Px4 => 14540 + i,
        }
    }

    /// The connection string a daemon uses without a relay.
    pub fn daemon_url(&self) -> String {
        format!("udpin:127.0.0.1:{}", self.daemon_port())
    }

    pub fn dir(&self) -> &Path {
        self.dir.path()
    }

    /// The SITL's console output so far (tail).
    pub fn log_tail(&self, n: usize) -> String {
        let s = std::fs::read_to_string(self.dir.path().join("sitl.log")).unwrap_or_default();
        tail(&s, n)
    }

    /// Opens the test's own telemetry link (see [`Link`]).
    pub fn link(&self, frame: LocalFrame) -> Link {
        Link::open(self, frame)
    }

    /// Whether the SITL process still runs.
    pub fn running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| c.try_wait().ok().flatten().is_none())
    }

    pub fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let pg = c.id() as i32;
            // SAFETY: signals to the process group we created (process_group(0)).
            unsafe { kill(-pg, SIGTERM) };
            let t = Instant::now();
            while t.elapsed() < Duration::from_secs(5) {
                if let Ok(Some(_)) = c.try_wait() {
                    break;
                }
                thread::sleep(Duration::from_millis(50));
            }
            // SAFETY: as above; the group may already be gone.
            unsafe { kill(-pg, SIGKILL) };
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Sitl {
    fn drop(&mut self) {
        self.stop();
    }
}

pub fn tail(s: &str, n: usize) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

// ---------------------------------------------------------------------------------------------
// MAVLink framing helpers

fn frame(sys: u8, comp: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut buf = Vec::with_capacity(300);
    let h = MavHeader {
        system_id: sys.into(),
        component_id: comp,
        sequence: seq,
    };
    mavlink::write_v2_msg(&mut buf, h, msg).expect("serialize MAVLink");
    buf
}

/// Every frame in one datagram.
fn parse_datagram(d: &[u8]) -> Vec<(MavHeader, MavMessage)> {
    let mut r = MavlinkReader::new(d);
    let mut out = vec![];
    while let Ok(x) = r.read_any_message::<MavMessage>() {
        out.push(x);
    }
    out
}

/// One recorded message.
#[derive(Clone, Debug)]
pub struct Rec {
    pub t: Instant,
    pub sys: u8,
    pub comp: u8,
    pub msg: MavMessage,
}

impl Rec {
    pub fn name(&self) -> &'static str {
        use mavlink::Message;
        self.msg.message_name()
    }
}

pub fn cmd_long(target: (u8, u8), command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system: target.0,
        target_component: target.1,
        confirmation: 0,
    })
}

pub fn text_of(msg: &MavMessage) -> Option<String> {
    match msg {
        MavMessage::STATUSTEXT(s) => {
            let b: &[u8] = &s.text[..];
            let end = b.iter().position(|&c| c == 0).unwrap_or(b.len());
            Some(String::from_utf8_lossy(&b[..end]).into_owned())
        }
        _ => None,
    }
}

// ---------------------------------------------------------------------------------------------
// The test's own link: observer and pilot

enum Tx {
    Udp(UdpSocket, SocketAddr),
    Tcp(TcpStream),
}

struct LinkInner {
    tx: Mutex<Tx>,
    seq: AtomicU8,
    log: Mutex<Vec<Rec>>,
    stop: AtomicBool,
    /// The pilot's RC mode switch (channel 5, µs) overridden on this link, 0 while untouched
    /// ([`Link::rc_mode_switch`]).
    rc_mode_us: AtomicU16,
    /// A pilot's joystick (MANUAL_CONTROL x, y, z, r), None until connected
    /// ([`Link::sticks`]).
    sticks: Mutex<Option<[i16; 4]>>,
}

impl LinkInner {
    /// RC_CHANNELS_OVERRIDE of the mode switch alone (channel 5; UINT16_MAX leaves channels
    /// 1–8 to the radio, 0 channels 9–18), when one is set.
    fn send_rc_override(&self, target: (u8, u8)) {
        let us = self.rc_mode_us.load(Ordering::Relaxed);
        if us == 0 {
            return;
        }
        self.send(&super::mode_switch_override(target, us));
    }

    /// MANUAL_CONTROL of the joystick's sticks, when one is connected.
    fn send_sticks(&self, target: (u8, u8)) {
        let Some([x, y, z, r]) = *self.sticks.lock().unwrap() else {
            return;
        };
        self.send(&MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x,
            y,
            z,
            r,
            target: target.0,
            ..MANUAL_CONTROL_DATA::default()
        }));
    }

    fn send(&self, msg: &MavMessage) {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed);
        let b = frame(PILOT_SYSTEM, PILOT_COMPONENT, seq, msg);
        let mut tx = self.tx.lock().unwrap();
        let _ = match &mut *tx {
            Tx::Udp(s, to) => s.send_to(&b, *to).map(|_| ()),
            Tx::Tcp(s) => s.write_all(&b),
        };
    }
}

/// Messages worth recording (the rest of the telemetry is dropped).
fn keep(msg: &MavMessage) -> bool {
    matches!(
        msg,
        MavMessage::HEARTBEAT(_)
            | MavMessage::GLOBAL_POSITION_INT(_)
            | MavMessage::LOCAL_POSITION_NED(_)
            | MavMessage::STATUSTEXT(_)
            | MavMessage::COMMAND_ACK(_)
            | MavMessage::MISSION_CURRENT(_)
            | MavMessage::MISSION_ITEM_REACHED(_)
            | MavMessage::PARAM_VALUE(_)
            | MavMessage::EXTENDED_SYS_STATE(_)
            | MavMessage::HOME_POSITION(_)
            | MavMessage::MISSION_ACK(_)
            | MavMessage::MISSION_COUNT(_)
    )
}

/// The test's own telemetry link to the vehicle (see the module doc). Readers stop on drop.
pub struct Link {
    inner: Arc<LinkInner>,
    threads: Vec<thread::JoinHandle<()>>,
    pub stack: Stack,
    pub target: (u8, u8),
    pub frame: LocalFrame,
    tcp: Option<TcpStream>,
}

impl Link {
    fn open(sitl: &Sitl, frame: LocalFrame) -> Link {
        let i = sitl.instance as u16;
        let target = (sitl.sysid(), 1u8);
        let deadline = Instant::now() + Duration::from_secs(40);
        let (tx, rx_udp, tcp) = match sitl.stack {
            Stack::ArduCopter => {
                let port = 5760 + 10 * i;
                let s = loop {
                    match TcpStream::connect(("127.0.0.1", port)) {
                        Ok(s) => break s,
                        Err(e) => {
                            assert!(
                                Instant::now() < deadline,
                                "ArduCopter TCP {port}: {e}\n{}",
                                sitl.log_tail(20)
                            );
                            thread::sleep(Duration::from_millis(200));
                        }
                    }
                };
                s.set_nodelay(true).ok();
                (Tx::Tcp(s.try_clone().expect("dup")), None, Some(s))
            }
            Stack::Px4 => {
                let s = UdpSocket::bind("127.0.0.1:0").expect("bind");
                s.set_read_timeout(Some(Duration::from_millis(200))).ok();
                let to: SocketAddr = format!("127.0.0.1:{}", 18570 + i).parse().unwrap();
                (Tx::Udp(s.try_clone().expect("dup"), to), Some(s), None)
            }
        };
        let inner = Arc::new(LinkInner {
            tx: Mutex::new(tx),
            seq: AtomicU8::new(0),
            log: Mutex::new(Vec::new()),
            stop: AtomicBool::new(false),
            rc_mode_us: AtomicU16::new(0),
            sticks: Mutex::new(None),
        });
        let mut threads = vec![];
        // Reader.
        {
            let inner = inner.clone();
            let tcp_r = tcp.as_ref().map(|s| s.try_clone().expect("dup"));
            threads.push(thread::spawn(move || {
                let push = |h: MavHeader, m: MavMessage| {
                    if keep(&m) {
                        inner.log.lock().unwrap().push(Rec {
                            t: Instant::now(),
                            sys: h.system_id as u8,
                            comp: h.component_id,
                            msg: m,
                        });
                    }
                };
                if let Some(s) = rx_udp {
                    let mut buf = vec![0u8; 65536];
                    while !inner.stop.load(Ordering::Relaxed) {
                        if let Ok((n, _)) = s.recv_from(&mut buf) {
                            for (h, m) in parse_datagram(&buf[..n]) {
                                push(h, m);
                            }
                        }
                    }
                } else if let Some(s) = tcp_r {
                    let mut r = MavlinkReader::new(BufReader::new(s));
                    loop {
                        match r.read_any_message::<MavMessage>() {
                            Ok((h, m)) => push(h, m),
                            Err(mavlink::error::MessageReadError::Io(_)) => break,
                            Err(_) => {}
                        }
                        if inner.stop.load(Ordering::Relaxed) {
                            break;
                        }
                    }
                }
            }));
        }
        // Heartbeat at 1 Hz, the streams we need (ArduCopter's TCP port streams nothing
        // until asked; PX4's GCS link streams by default), and a pilot's RC mode switch at
        // 10 Hz once set (an override lapses after RC_OVERRIDE_TIME, 3 s: the switch would
        // fall back to the radio's position, another mode), and a joystick's sticks at 10 Hz
        // once connected (PX4 takes 0.5 s without them, COM_RC_LOSS_T, for a lost link and
        // fails safe: Hold, then RTL).
        {
            let inner = inner.clone();
            let stack = sitl.stack;
            threads.push(thread::spawn(move || {
                let mut k = 0u32;
                while !inner.stop.load(Ordering::Relaxed) {
                    if k.is_multiple_of(10) {
                        inner.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                            custom_mode: 0,
                            mavtype: MavType::MAV_TYPE_GCS,
                            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                            base_mode: MavModeFlag::empty(),
                            system_status: MavState::MAV_STATE_ACTIVE,
                            mavlink_version: 3,
                        }));
                    }
                    if stack == Stack::ArduCopter && k.is_multiple_of(50) {
                        // SET_MESSAGE_INTERVAL on this channel: GLOBAL_POSITION_INT 10 Hz,
                        // MISSION_CURRENT 2 Hz, EXTENDED_SYS_STATE 2 Hz.
                        for (id, us) in [(33.0, 100_000.0), (42.0, 500_000.0), (245.0, 500_000.0)] {
                            inner.send(&cmd_long(
                                target,
                                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                                [id, us, 0.0, 0.0, 0.0, 0.0, 0.0],
                            ));
                        }
                    }
                    inner.send_rc_override(target);
                    inner.send_sticks(target);
                    k += 1;
                    thread::sleep(Duration::from_millis(100));
                }
            }));
        }
        let link = Link {
            inner,
            threads,
            stack: sitl.stack,
            target,
            frame,
            tcp,
        };
        let hb = wait_for(Duration::from_secs(40), || {
            link.last_heartbeat().map(|_| ())
        });
        assert!(
            hb.is_some(),
            "no HEARTBEAT from {} instance {} on the test's link\n{}",
            sitl.stack.name(),
            sitl.instance,
            sitl.log_tail(30)
        );
        link
    }

    pub fn send(&self, msg: &MavMessage) {
        self.inner.send(msg);
    }

    /// Everything recorded so far.
    pub fn log(&self) -> Vec<Rec> {
        self.inner.log.lock().unwrap().clone()
    }

    fn is_autopilot(&self, r: &Rec) -> bool {
        r.sys == self.target.0 && r.comp == self.target.1
    }

    /// The vehicle's last HEARTBEAT and when it came.
    pub fn last_heartbeat(&self) -> Option<(Instant, HEARTBEAT_DATA)> {
        let log = self.inner.log.lock().unwrap();
        log.iter().rev().find_map(|r| match &r.msg {
            MavMessage::HEARTBEAT(h) if r.sys == self.target.0 && r.comp == self.target.1 => {
                Some((r.t, h.clone()))
            }
            _ => None,
        })
    }

    pub fn armed(&self) -> bool {
        self.last_heartbeat().is_some_and(|(_, h)| {
            h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        })
    }

    pub fn custom_mode(&self) -> Option<u32> {
        self.last_heartbeat().map(|(_, h)| h.custom_mode)
    }

    pub fn in_mode(&self, m: Mode) -> bool {
        self.custom_mode() == Some(self.stack.custom_mode(m))
    }

    /// (time, armed, custom_mode) for every vehicle HEARTBEAT.
    pub fn heartbeats(&self) -> Vec<(Instant, bool, u32)> {
        self.log()
            .into_iter()
            .filter(|r| self.is_autopilot(r))
            .filter_map(|r| match r.msg {
                MavMessage::HEARTBEAT(h) => Some((
                    r.t,
                    h.base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                    h.custom_mode,
                )),
                _ => None,
            })
            .collect()
    }

    /// The vehicle's positions, NED relative to S (from GLOBAL_POSITION_INT: lat/lon in S's
    /// tangent plane, down = -height above home, home being S), with their arrival times.
    pub fn positions(&self) -> Vec<(Instant, [f64; 3])> {
        self.log()
            .into_iter()
            .filter(|r| self.is_autopilot(r))
            .filter_map(|r| match r.msg {
                MavMessage::GLOBAL_POSITION_INT(p) => {
                    let g = Geodetic {
                        lat_deg: p.lat as f64 * 1e-7,
                        lon_deg: p.lon as f64 * 1e-7,
                        alt_m: self.frame.origin.alt_m + p.relative_alt as f64 * 1e-3,
                    };
                    let local = self.frame.geodetic_to_local(&g);
                    Some((r.t, self.frame.local_to_ned(local)))
                }
                _ => None,
            })
            .collect()
    }

    /// The vehicle's positions as [`Link::positions`], each stamped with the vehicle's own
    /// clock instead of its arrival: `anchor` + (time_boot_ms − the vehicle's time_boot_ms at
    /// `anchor`, from the sample that arrived nearest it). PX4's lockstep SIH runs at 0.99 of
    /// the wall clock on a loaded machine; a vehicle flying an uploaded mission flies on its own
    /// clock, so on that clock the legs' timing is judged without the simulator's slowdown.
    pub fn positions_on_vehicle_clock(&self, anchor: Instant) -> Vec<(Instant, [f64; 3])> {
        let Some(on_vehicle) = self.vehicle_clock(anchor) else {
            return Vec::new();
        };
        self.positions()
            .into_iter()
            .zip(self.boot_stamps())
            .filter_map(|((_, p), (_, b))| Some((on_vehicle(b)?, p)))
            .collect()
    }

    /// time_boot_ms → the instant it stands for on the vehicle's clock anchored at `anchor`
    /// (see [`Link::positions_on_vehicle_clock`]); `None` without a GLOBAL_POSITION_INT.
    pub fn vehicle_clock(&self, anchor: Instant) -> Option<impl Fn(u32) -> Option<Instant>> {
        let signed = |a: Instant, b: Instant| {
            if a >= b {
                a.duration_since(b).as_secs_f64()
            } else {
                -b.duration_since(a).as_secs_f64()
            }
        };
        let (t0, b0) = self.boot_stamps().into_iter().min_by(|x, y| {
            signed(x.0, anchor)
                .abs()
                .total_cmp(&signed(y.0, anchor).abs())
        })?;
        // The vehicle's time_boot_ms at `anchor`, ms.
        let b_anchor = b0 as f64 + 1e3 * signed(anchor, t0);
        Some(move |b: u32| {
            let dt = (b as f64 - b_anchor) * 1e-3;
            if dt >= 0.0 {
                Some(anchor + Duration::from_secs_f64(dt))
            } else {
                anchor.checked_sub(Duration::from_secs_f64(-dt))
            }
        })
    }

    /// (arrival, time_boot_ms) of each GLOBAL_POSITION_INT from the autopilot.
    fn boot_stamps(&self) -> Vec<(Instant, u32)> {
        self.log()
            .into_iter()
            .filter(|r| self.is_autopilot(r))
            .filter_map(|r| match r.msg {
                MavMessage::GLOBAL_POSITION_INT(p) => Some((r.t, p.time_boot_ms)),
                _ => None,
            })
            .collect()
    }

    /// The vehicle's clock rate against the wall clock over the link's recording
    /// (GLOBAL_POSITION_INT time_boot_ms vs arrival): PX4's lockstep SIH slows under load.
    pub fn clock_factor(&self) -> Option<f64> {
        let v = self.boot_stamps();
        let (a, b) = (v.first()?, v.last()?);
        let wall = b.0.duration_since(a.0).as_secs_f64();
        (wall > 10.0).then(|| (b.1 as f64 - a.1 as f64) * 1e-3 / wall)
    }

    /// The last position (NED relative to S).
    pub fn position(&self) -> Option<[f64; 3]> {
        self.positions().last().map(|p| p.1)
    }

    /// Height above home of the last position, metres.
    pub fn height(&self) -> Option<f64> {
        self.position().map(|p| -p[2])
    }

    /// Horizontal speed from the last two positions at least 0.5 s apart, m/s.
    pub fn ground_speed(&self) -> Option<f64> {
        let p = self.positions();
        let last = p.last()?;
        let prev = p
            .iter()
            .rev()
            .find(|q| last.0.duration_since(q.0) >= Duration::from_millis(500))?;
        let dt = last.0.duration_since(prev.0).as_secs_f64();
        Some((last.1[0] - prev.1[0]).hypot(last.1[1] - prev.1[1]) / dt)
    }

    /// The vehicle's largest horizontal speed as it reports it (GLOBAL_POSITION_INT vx, vy),
    /// m/s, with when it was seen.
    pub fn peak_ground_speed(&self) -> Option<(Instant, f64)> {
        self.log()
            .into_iter()
            .filter(|r| self.is_autopilot(r))
            .filter_map(|r| match r.msg {
                MavMessage::GLOBAL_POSITION_INT(p) => {
                    Some((r.t, (p.vx as f64).hypot(p.vy as f64) / 100.0))
                }
                _ => None,
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// STATUSTEXTs from the vehicle (any component), with times.
    pub fn statustexts(&self) -> Vec<(Instant, String)> {
        self.log()
            .into_iter()
            .filter(|r| r.sys == self.target.0)
            .filter_map(|r| text_of(&r.msg).map(|t| (r.t, t)))
            .collect()
    }

    /// Arrival of the first MISSION_ITEM_REACHED from the vehicle with a seq at or above
    /// `seq` (ArduCopter reports the last item completed in a step: the start waypoint's
    /// DO_CHANGE_SPEED after it).
    pub fn item_reached_from(&self, seq: u16) -> Option<Instant> {
        self.log()
            .into_iter()
            .filter(|r| self.is_autopilot(r))
            .find_map(|r| match r.msg {
                MavMessage::MISSION_ITEM_REACHED(m) if m.seq >= seq => Some(r.t),
                _ => None,
            })
    }

    /// ArduCopter's "Auto mission changed, restarted command" (and "... but failed to restart
    /// command"): each a restart of the NAV command being flown after a mission change (its
    /// AP_Mission_ChangeDetector), as the vehicle reports it on this link.
    pub fn leg_restarts(&self) -> Vec<(Instant, String)> {
        self.statustexts()
            .into_iter()
            .filter(|(_, s)| s.starts_with("Auto mission changed"))
            .collect()
    }

    pub fn statustexts_since(&self, t0: Instant) -> Vec<String> {
        self.statustexts()
            .into_iter()
            .filter(|(t, _)| *t >= t0)
            .map(|(_, s)| s)
            .collect()
    }

    /// Sends COMMAND_LONG until the vehicle acknowledges it (resent each second), bounded.
    pub fn command(&self, command: MavCmd, p: [f32; 7], timeout: Duration) -> Option<MavResult> {
        let t0 = Instant::now();
        let deadline = t0 + timeout;
        let mut next = t0;
        loop {
            if Instant::now() >= next {
                self.send(&cmd_long(self.target, command, p));
                next = Instant::now() + Duration::from_secs(1);
            }
            let ack = self.log().into_iter().rev().find_map(|r| match &r.msg {
                MavMessage::COMMAND_ACK(a)
                    if r.t >= t0 && a.command == command && r.sys == self.target.0 =>
                {
                    Some(a.result)
                }
                _ => None,
            });
            if let Some(a) = ack {
                if a != MavResult::MAV_RESULT_IN_PROGRESS {
                    return Some(a);
                }
            }
            if Instant::now() > deadline {
                return None;
            }
            thread::sleep(Duration::from_millis(20));
        }
    }

    /// DO_SET_MODE until acknowledged and the HEARTBEAT shows the mode (bounded, 10 s).
    pub fn set_mode(&self, m: Mode) -> Result<(), String> {
        let p = self.stack.set_mode_params(m);
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut last = None;
        while Instant::now() < deadline {
            last = self.command(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [p[0], p[1], p[2], 0.0, 0.0, 0.0, 0.0],
                Duration::from_secs(3),
            );
            if last == Some(MavResult::MAV_RESULT_ACCEPTED)
                && wait_for(Duration::from_secs(2), || self.in_mode(m).then_some(())).is_some()
            {
                return Ok(());
            }
            thread::sleep(Duration::from_millis(300));
        }
        Err(format!(
            "mode {m:?} refused: last ack {last:?}, mode now {:?}; texts {:?}",
            self.custom_mode().map(|c| self.stack.mode_name(c)),
            tail_vec(&self.statustexts(), 5)
        ))
    }

    /// MAV_CMD_COMPONENT_ARM_DISARM once; the result.
    pub fn arm(&self, arm: bool) -> Option<MavResult> {
        self.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [if arm { 1.0 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            Duration::from_secs(3),
        )
    }

    /// Readiness: retry arming (each refusal's STATUSTEXT read) until the vehicle arms, then
    /// disarm at once; bounded by the stack's timeout. ArduCopter is put in GUIDED first
    /// (arming in its default STABILIZE would need throttle). Returns the time it took.
    pub fn wait_ready(&self, sitl: &Sitl) -> Duration {
        let bound = match self.stack {
            Stack::ArduCopter => ARDUCOPTER_READY_TIMEOUT,
            Stack::Px4 => PX4_READY_TIMEOUT,
        };
        let deadline = sitl.started + bound;
        loop {
            if self.stack == Stack::ArduCopter && !self.in_mode(Mode::Guided) {
                let p = self.stack.set_mode_params(Mode::Guided);
                self.command(
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    [p[0], p[1], p[2], 0.0, 0.0, 0.0, 0.0],
                    Duration::from_secs(2),
                );
            }
            if self.arm(true) == Some(MavResult::MAV_RESULT_ACCEPTED)
                && wait_for(Duration::from_secs(3), || self.armed().then_some(())).is_some()
            {
                let disarmed = wait_for(Duration::from_secs(10), || {
                    self.arm(false);
                    (!self.armed()).then_some(())
                });
                assert!(disarmed.is_some(), "the readiness check could not disarm");
                let took = sitl.started.elapsed();
                println!(
                    "{} instance {}: ready to arm {:.1} s after start",
                    self.stack.name(),
                    sitl.instance,
                    took.as_secs_f64()
                );
                return took;
            }
            assert!(
                Instant::now() < deadline,
                "{} instance {} not ready to arm within {bound:?}; last texts: {:?}\n{}",
                self.stack.name(),
                sitl.instance,
                tail_vec(&self.statustexts(), 8),
                sitl.log_tail(20)
            );
            thread::sleep(Duration::from_millis(1000));
        }
    }

    /// The pilot's takeoff to `height_m` above home: ArduCopter GUIDED + arm + NAV_TAKEOFF;
    /// PX4 arm + NAV_TAKEOFF (AUTO.TAKEOFF to an AMSL altitude). Waits (bounded) until the
    /// vehicle is within 1 m of the height (ArduCopter), or has left AUTO.TAKEOFF within 2 m of
    /// it (PX4: the takeoff ends once within NAV_MC_ALT_RAD = 0.8 m and AUTO.LOITER then holds
    /// where it ended; seen holding at 18.93 m after a takeoff to 20 m in CI on 2026-12-22).
    pub fn takeoff(&self, height_m: f64) -> Result<(), String> {
        if self.stack == Stack::ArduCopter {
            self.set_mode(Mode::Guided)?;
        }
        let r = self.arm(true);
        if r != Some(MavResult::MAV_RESULT_ACCEPTED) {
            return Err(format!(
                "arming refused: {r:?}; {:?}",
                tail_vec(&self.statustexts(), 5)
            ));
        }
        let alt = match self.stack {
            Stack::ArduCopter => height_m as f32,
            Stack::Px4 => (self.frame.origin.alt_m + height_m) as f32,
        };
        let r = self.command(
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, alt],
            Duration::from_secs(5),
        );
        if r != Some(MavResult::MAV_RESULT_ACCEPTED) {
            return Err(format!(
                "takeoff refused: {r:?}; {:?}",
                tail_vec(&self.statustexts(), 5)
            ));
        }
        let climbed = || match self.stack {
            Stack::ArduCopter => self.height().is_some_and(|h| h > height_m - 1.0),
            Stack::Px4 => {
                self.height().is_some_and(|h| h > height_m - 2.0)
                    && self
                        .custom_mode()
                        .is_some_and(|c| c != self.stack.custom_mode(Mode::Takeoff))
            }
        };
        wait_for(Duration::from_secs(40), || climbed().then_some(())).ok_or_else(|| {
            format!(
                "takeoff to {height_m} m not reached: height {:?}, armed {}, texts {:?}",
                self.height(),
                self.armed(),
                tail_vec(&self.statustexts(), 5)
            )
        })
    }

    /// MAV_CMD_MISSION_START (first item to last).
    pub fn mission_start(&self) -> Option<MavResult> {
        self.command(
            MavCmd::MAV_CMD_MISSION_START,
            [0.0; 7],
            Duration::from_secs(5),
        )
    }

    /// A pilot moves the RC mode switch (channel 5, FLTMODE_CH) to `us` µs: an
    /// RC_CHANNELS_OVERRIDE from this link (system 255 = ArduCopter's SYSID_MYGCS) now and
    /// every 100 ms while the link lives, the path a radio's switch takes (debounced by the
    /// autopilot). ArduCopter only; the switch's positions select FLTMODE1–6.
    pub fn rc_mode_switch(&self, us: u16) {
        self.inner.rc_mode_us.store(us, Ordering::Relaxed);
        self.inner.send_rc_override(self.target);
    }

    /// A pilot's joystick on this link (MANUAL_CONTROL, PX4's COM_RC_IN_MODE 1 = joystick, its
    /// 1.14 default): the sticks at `xyzr` (x, y, r −1000..1000, z the throttle 0..1000, 500 its
    /// centre), sent now and every 100 ms while the link lives.
    pub fn sticks(&self, xyzr: [i16; 4]) {
        *self.inner.sticks.lock().unwrap() = Some(xyzr);
        self.inner.send_sticks(self.target);
    }

    /// PARAM_SET (float), waiting for the PARAM_VALUE echo (bounded, resent each second).
    pub fn set_param(&self, name: &str, value: f32) -> bool {
        let t0 = Instant::now();
        for _ in 0..5 {
            self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: value,
                target_system: self.target.0,
                target_component: self.target.1,
                param_id: name.into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }));
            let ok = wait_for(Duration::from_secs(1), || {
                self.log().into_iter().rev().find_map(|r| match &r.msg {
                    MavMessage::PARAM_VALUE(p)
                        if r.t >= t0
                            && p.param_id.to_str().unwrap_or("").trim_end_matches('\0') == name
                            && (p.param_value - value).abs() < 1e-3 =>
                    {
                        Some(())
                    }
                    _ => None,
                })
            });
            if ok.is_some() {
                return true;
            }
        }
        false
    }

    /// How many mission items the vehicle holds, asked on this link (MISSION_REQUEST_LIST ->
    /// MISSION_COUNT, closed with a MISSION_ACK), resent each second, bounded.
    pub fn mission_count(&self) -> Option<u16> {
        use mavlink::dialects::common::{
            MavMissionResult, MavMissionType, MISSION_ACK_DATA, MISSION_REQUEST_LIST_DATA,
        };
        let t0 = Instant::now();
        for _ in 0..5 {
            self.send(&MavMessage::MISSION_REQUEST_LIST(
                MISSION_REQUEST_LIST_DATA {
                    target_system: self.target.0,
                    target_component: self.target.1,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                },
            ));
            let n = wait_for(Duration::from_secs(1), || {
                self.log().into_iter().rev().find_map(|r| match &r.msg {
                    MavMessage::MISSION_COUNT(c) if r.t >= t0 && r.sys == self.target.0 => {
                        Some(c.count)
                    }
                    _ => None,
                })
            });
            if let Some(n) = n {
                self.send(&MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                    target_system: self.target.0,
                    target_component: self.target.1,
                    mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                    opaque_id: 0,
                }));
                return Some(n);
            }
        }
        None
    }

    /// A NAMED_VALUE_FLOAT on this link (broadcast).
    pub fn named_value(&self, name: &str, value: f32) {
        self.send(&MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: 0,
            value,
            name: name.into(),
        }));
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.inner.stop.store(true, Ordering::Relaxed);
        if let Some(s) = &self.tcp {
            let _ = s.shutdown(std::net::Shutdown::Both);
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn tail_vec(v: &[(Instant, String)], n: usize) -> Vec<String> {
    v[v.len().saturating_sub(n)..]
        .iter()
        .map(|x| x.1.clone())
        .collect()
}

/// Poll `f` every 50 ms until `Some`, or `None` after `timeout`.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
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

// ---------------------------------------------------------------------------------------------
// The recording relay between the daemon and the vehicle

struct RelayInner {
    from_daemon: Mutex<Vec<Rec>>,
    /// (arrival, armed, custom_mode) of each vehicle HEARTBEAT passed to the daemon.
    vehicle_heartbeats: Mutex<Vec<(Instant, bool, u32)>>,
    vehicle_addr: Mutex<Option<SocketAddr>>,
    stop: AtomicBool,
    seq: AtomicU8,
    /// Datagrams on the daemon side that did not come from the daemon (dropped).
    foreign: AtomicUsize,
}

/// A UDP relay: binds the vehicle's daemon port, forwards to a daemon listening on
/// `daemon_url()`, records every message the daemon sends.
pub struct Relay {
    inner: Arc<RelayInner>,
    daemon_side: UdpSocket,
    daemon_port: u16,
    threads: Vec<thread::JoinHandle<()>>,
}

impl Relay {
    pub fn start(sitl: &Sitl) -> Relay {
        let vehicle_side =
            UdpSocket::bind(("127.0.0.1", sitl.daemon_port())).expect("bind the vehicle's port");
        let daemon_side = UdpSocket::bind("127.0.0.1:0").expect("bind");
        let daemon_port = super::free_udp_port();
        for s in [&vehicle_side, &daemon_side] {
            s.set_read_timeout(Some(Duration::from_millis(200))).ok();
        }
        let inner = Arc::new(RelayInner {
            from_daemon: Mutex::new(vec![]),
            vehicle_heartbeats: Mutex::new(vec![]),
            vehicle_addr: Mutex::new(None),
            stop: AtomicBool::new(false),
            seq: AtomicU8::new(0),
            foreign: AtomicUsize::new(0),
        });
        let to_daemon: SocketAddr = format!("127.0.0.1:{daemon_port}").parse().unwrap();
        let mut threads = vec![];
        {
            let inner = inner.clone();
            let v = vehicle_side.try_clone().unwrap();
            let d = daemon_side.try_clone().unwrap();
            threads.push(thread::spawn(move || {
                let mut buf = vec![0u8; 65536];
                while !inner.stop.load(Ordering::Relaxed) {
                    if let Ok((n, from)) = v.recv_from(&mut buf) {
                        *inner.vehicle_addr.lock().unwrap() = Some(from);
                        let _ = d.send_to(&buf[..n], to_daemon);
                        let t = Instant::now();
                        for (h, m) in parse_datagram(&buf[..n]) {
                            if let MavMessage::HEARTBEAT(hb) = m {
                                if h.component_id == 1 {
                                    inner.vehicle_heartbeats.lock().unwrap().push((
                                        t,
                                        hb.base_mode
                                            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                                        hb.custom_mode,
                                    ));
                                }
                            }
                        }
                    }
                }
            }));
        }
        {
            let inner = inner.clone();
            let v = vehicle_side;
            let d = daemon_side.try_clone().unwrap();
            threads.push(thread::spawn(move || {
                let mut buf = vec![0u8; 65536];
                while !inner.stop.load(Ordering::Relaxed) {
                    if let Ok((n, from)) = d.recv_from(&mut buf) {
                        // Only the daemon's own datagrams (it sends from the port it listens
                        // on). This socket's ephemeral port can be one another test's link used
                        // a moment ago, and a SITL still streaming to that address once put
                        // its telemetry (SYS_STATUS, GLOBAL_POSITION_INT, …) into this record
                        // as if the daemon had sent it (px4_takeover, "later: [SYS_STATUS …]").
                        if from.port() != daemon_port {
                            inner.foreign.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        let t = Instant::now();
                        let msgs = parse_datagram(&buf[..n]);
                        {
                            let mut log = inner.from_daemon.lock().unwrap();
                            for (h, m) in msgs {
                                log.push(Rec {
                                    t,
                                    sys: h.system_id as u8,
                                    comp: h.component_id,
                                    msg: m,
                                });
                            }
                        }
                        let to = *inner.vehicle_addr.lock().unwrap();
                        if let Some(to) = to {
                            let _ = v.send_to(&buf[..n], to);
                        }
                    }
                }
            }));
        }
        Relay {
            inner,
            daemon_side,
            daemon_port,
            threads,
        }
    }

    /// The daemon's `--connect`.
    pub fn daemon_url(&self) -> String {
        format!("udpin:127.0.0.1:{}", self.daemon_port)
    }

    /// Everything the daemon sent so far.
    pub fn daemon_sent(&self) -> Vec<Rec> {
        self.inner.from_daemon.lock().unwrap().clone()
    }

    /// When the daemon was first passed a vehicle HEARTBEAT with `custom_mode`, at or after `t0`.
    pub fn daemon_saw_mode(&self, custom_mode: u32, t0: Instant) -> Option<Instant> {
        self.inner
            .vehicle_heartbeats
            .lock()
            .unwrap()
            .iter()
            .find(|(t, _, m)| *t >= t0 && *m == custom_mode)
            .map(|x| x.0)
    }

    /// Commanding messages (anything but HEARTBEAT, TIMESYNC, SYSTEM_TIME)
    /// the daemon sent at or after `t0`.
    pub fn commands_since(&self, t0: Instant) -> Vec<Rec> {
        self.daemon_sent()
            .into_iter()
            .filter(|r| r.t >= t0)
            .filter(|r| {
                !matches!(
                    r.msg,
                    MavMessage::HEARTBEAT(_) | MavMessage::TIMESYNC(_) | MavMessage::SYSTEM_TIME(_)
                )
            })
            .collect()
    }

    /// Sends `msg` to the daemon as if from the vehicle's system, component `comp`.
    pub fn inject_to_daemon(&self, sys: u8, comp: u8, msg: &MavMessage) {
        let seq = self.inner.seq.fetch_add(1, Ordering::Relaxed);
        let b = frame(sys, comp, seq, msg);
        let _ = self
            .daemon_side
            .send_to(&b, ("127.0.0.1", self.daemon_port));
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.inner.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        let foreign = self.inner.foreign.load(Ordering::Relaxed);
        if foreign > 0 {
            eprintln!(
                "relay: dropped {foreign} datagrams not from the daemon (port {})",
                self.daemon_port
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The daemon, its plan, and tracking from the test's telemetry

/// `skyrelay` running in the background: stdout lines timestamped, stderr to a file.
pub struct Daemon {
    child: Option<Child>,
    lines: Arc<Mutex<Vec<(Instant, String)>>>,
    reader: Option<thread::JoinHandle<()>>,
    stderr_path: PathBuf,
    pub started: Instant,
    pub code: Option<i32>,
}

impl Daemon {
    pub fn spawn(args: &[&str], dir: &Path) -> Daemon {
        let n = super::free_udp_port();
        let stderr_path = dir.join(format!("daemon-{n}.stderr"));
        let err = File::create(&stderr_path).expect("stderr file");
        // A flight record of its own in `dir` (not the default `out/` of the test's working
        // directory, which every concurrent flight shares: the fog re-plan flight read the
        // record of another flight that finished after it, and failed on "no re-plan").
        let args = super::with_out(args, &dir.join(format!("out-{n}")));
        let mut child = Command::new(env!("CARGO_BIN_EXE_skyrelay"))
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::from(err))
            .spawn()
            .expect("start the skyrelay binary");
        let out = child.stdout.take().unwrap();
        let lines = Arc::new(Mutex::new(vec![]));
        let l2 = lines.clone();
        let reader = thread::spawn(move || {
            for l in BufReader::new(out).lines() {
                match l {
                    Ok(l) => l2.lock().unwrap().push((Instant::now(), l)),
                    Err(_) => break,
                }
            }
        });
        Daemon {
            child: Some(child),
            lines,
            reader: Some(reader),
            stderr_path,
            started: Instant::now(),
            code: None,
        }
    }

    pub fn pid(&self) -> i32 {
        self.child.as_ref().map(|c| c.id() as i32).unwrap_or(0)
    }

    pub fn signal(&self, sig: i32) {
        if let Some(c) = &self.child {
            // SAFETY: a signal to our own child process.
            unsafe { kill(c.id() as i32, sig) };
        }
    }

    /// The JSON lines on stdout, with their arrival times.
    pub fn json_lines(&self) -> Vec<(Instant, Value)> {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .filter_map(|(t, l)| serde_json::from_str(l).ok().map(|v| (*t, v)))
            .collect()
    }

    pub fn status(&self) -> Vec<(Instant, Value)> {
        self.json_lines()
            .into_iter()
            .filter(|(_, v)| v["type"] == "status")
            .collect()
    }

    pub fn summary(&self) -> Option<Value> {
        self.json_lines()
            .into_iter()
            .map(|x| x.1)
            .find(|v| v["type"] == "summary")
    }

    /// The state of the last status line.
    pub fn state(&self) -> Option<String> {
        self.status()
            .last()
            .and_then(|(_, v)| v["state"].as_str().map(String::from))
    }

    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    /// The latest plan time in the status lines.
    pub fn plan_time(&self) -> Option<f64> {
        self.status()
            .last()
            .and_then(|(_, v)| v["plan_time_s"].as_f64())
    }

    /// Waits (bounded) until the status lines show plan time >= `t_s`.
    pub fn wait_plan_time(&self, t_s: f64, timeout: Duration) -> bool {
        wait_for(timeout, || {
            self.plan_time().filter(|t| *t >= t_s).map(|_| ())
        })
        .is_some()
    }

    /// Exit code when it has exited (None while running, or killed by a signal).
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.as_mut()?.try_wait().ok().flatten()
    }

    /// Waits up to `timeout` for the exit; killed after that. Returns (exit code, timed out).
    pub fn wait(&mut self, timeout: Duration) -> (Option<i32>, bool) {
        let Some(mut c) = self.child.take() else {
            return (self.code, false);
        };
        let t0 = Instant::now();
        let mut timed_out = false;
        let status = loop {
            if let Ok(Some(s)) = c.try_wait() {
                break Some(s);
            }
            if t0.elapsed() > timeout {
                let _ = c.kill();
                let _ = c.wait();
                timed_out = true;
                break None;
            }
            thread::sleep(Duration::from_millis(20));
        };
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        self.code = status.and_then(|s| s.code());
        (self.code, timed_out)
    }

    /// A short account for assertion messages.
    pub fn explain(&self) -> String {
        format!(
            "daemon exit {:?}, last status {:?}\n--- daemon stderr (tail)\n{}",
            self.code,
            self.status().last().map(|x| x.1.to_string()),
            tail(&self.stderr(), 40)
        )
    }

    /// When the plan's clock read 0, from the status lines (each printed just after its
    /// plan_time_s was taken: the earliest `arrival - plan_time_s`), over the first plan only.
    pub fn plan_epoch(&self) -> Option<Instant> {
        let mut best: Option<Instant> = None;
        for (t, v) in self.status() {
            if v["plan_generation"].as_u64().unwrap_or(0) != 0 {
                break;
            }
            if let Some(pt) = v["plan_time_s"].as_f64() {
                // Negative before the epoch (a mission's clock delay).
                let e = if pt >= 0.0 {
                    t.checked_sub(Duration::from_secs_f64(pt))?
                } else {
                    t + Duration::from_secs_f64(-pt)
                };
                best = Some(best.map_or(e, |b: Instant| b.min(e)));
            }
        }
        best
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The daemon's first plan as the dry run writes it (setpoints.csv, NED relative to S, 10 Hz):
/// the same mission file with a start state plans the same path.
pub struct PlannedPath {
    /// t_s, north, east, down.
    pub rows: Vec<[f64; 4]>,
    pub dir: tempfile::TempDir,
}

impl PlannedPath {
    pub fn dry_run(mission_file: &str) -> PlannedPath {
        Self::dry_run_with(mission_file, &[])
    }

    /// [`Self::dry_run`] with more `run --dry-run` arguments (e.g. `--params FILE
    /// --vehicle-limits clamp`).
    pub fn dry_run_with(mission_file: &str, extra: &[&str]) -> PlannedPath {
        let dir = tempfile::tempdir().expect("tmp");
        let out = dir.path().join("out");
        let o = Command::new(env!("CARGO_BIN_EXE_skyrelay"))
            .args(["run", mission_file, "--dry-run", "--out"])
            .arg(&out)
            .args(extra)
            .output()
            .expect("dry run");
        assert!(
            o.status.success(),
            "dry run failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let csv = std::fs::read_to_string(out.join("setpoints.csv")).expect("setpoints.csv");
        let rows = csv
            .lines()
            .skip(1)
            .filter_map(|l| {
                let v: Vec<f64> = l.split(',').filter_map(|x| x.parse().ok()).collect();
                (v.len() >= 4).then(|| [v[0], v[1], v[2], v[3]])
            })
            .collect::<Vec<_>>();
        assert!(rows.len() > 10, "setpoints.csv too short");
        PlannedPath { rows, dir }
    }

    /// The mission the dry run planned, as its plan.json's effective `parameters` (e.g. with
    /// V_max clamped to a parameter file's limits).
    pub fn mission(&self) -> skyrelay::config::Mission {
        let path = self.dir.path().join("out").join("plan.json");
        let text = std::fs::read_to_string(&path).expect("plan.json");
        let v: Value = serde_json::from_str(&text).expect("plan.json is JSON");
        serde_json::from_value(v["parameters"].clone()).expect("plan.json parameters")
    }

    /// Plan `id` of a flight record (`flight.json`'s `plans[id].slots`: mission time, local
    /// x, y, vx, vy) at 10 Hz, NED at `height_m` above S: each slot interval a cubic through
    /// both ends' positions and velocities (exact for the paper's constant acceleration per
    /// slot). None when the record has no such plan.
    pub fn from_record(
        record: &Value,
        id: usize,
        frame: &LocalFrame,
        height_m: f64,
    ) -> Option<Self> {
        let slots: Vec<[f64; 5]> = record["plans"][id]["slots"]
            .as_array()?
            .iter()
            .filter_map(|r| {
                let v: Vec<f64> = r.as_array()?.iter().filter_map(Value::as_f64).collect();
                (v.len() == 5).then(|| [v[0], v[1], v[2], v[3], v[4]])
            })
            .collect();
        let mut rows = Vec::new();
        for w in slots.windows(2) {
            let (a, b) = (w[0], w[1]);
            let h = b[0] - a[0];
            if h.is_nan() || h <= 0.0 {
                continue;
            }
            let steps = (h / 0.1).round().max(1.0) as usize;
            for i in 0..steps {
                let u = i as f64 / steps as f64;
                let (h00, h10, h01, h11) = (
                    2.0 * u.powi(3) - 3.0 * u * u + 1.0,
                    u.powi(3) - 2.0 * u * u + u,
                    -2.0 * u.powi(3) + 3.0 * u * u,
                    u.powi(3) - u * u,
                );
                let x = h00 * a[1] + h10 * h * a[3] + h01 * b[1] + h11 * h * b[3];
                let y = h00 * a[2] + h10 * h * a[4] + h01 * b[2] + h11 * h * b[4];
                let n = frame.local_to_ned([x, y, height_m]);
                rows.push([a[0] + u * h, n[0], n[1], n[2]]);
            }
        }
        let last = slots.last()?;
        let n = frame.local_to_ned([last[1], last[2], height_m]);
        rows.push([last[0], n[0], n[1], n[2]]);
        (rows.len() > 10).then(|| PlannedPath {
            rows,
            dir: tempfile::tempdir().expect("tmp"),
        })
    }

    pub fn end_s(&self) -> f64 {
        self.rows.last().unwrap()[0]
    }

    /// The planned position at plan time `t` (linear between rows), None outside the plan.
    pub fn at(&self, t: f64) -> Option<[f64; 3]> {
        if t < self.rows[0][0] || t > self.end_s() {
            return None;
        }
        let k = self.rows.partition_point(|r| r[0] <= t).max(1) - 1;
        let a = self.rows[k];
        let b = *self.rows.get(k + 1).unwrap_or(&a);
        let f = if b[0] > a[0] {
            (t - a[0]) / (b[0] - a[0])
        } else {
            0.0
        };
        Some([
            a[1] + f * (b[1] - a[1]),
            a[2] + f * (b[2] - a[2]),
            a[3] + f * (b[3] - a[3]),
        ])
    }

    /// Horizontal speed over the plan's last row interval, m/s.
    pub fn end_speed(&self) -> f64 {
        let n = self.rows.len();
        let (a, b) = (self.rows[n - 2], self.rows[n - 1]);
        let dt = (b[0] - a[0]).max(1e-9);
        (b[1] - a[1]).hypot(b[2] - a[2]) / dt
    }

    /// The plan's end point.
    pub fn end(&self) -> [f64; 3] {
        let r = self.rows.last().unwrap();
        [r[1], r[2], r[3]]
    }
}

/// Distance vehicle ↔ plan over a flight, from the test's own telemetry.
#[derive(Debug, Clone, Copy)]
pub struct Tracking {
    pub mean_m: f64,
    pub max_m: f64,
    pub samples: usize,
    pub from_s: f64,
    pub to_s: f64,
}

/// Tracking over plan times [from_s, to_s]: each vehicle position against the plan at the
/// same plan time (epoch from the daemon's status lines).
pub fn tracking(
    plan: &PlannedPath,
    epoch: Instant,
    positions: &[(Instant, [f64; 3])],
    from_s: f64,
    to_s: f64,
) -> Option<Tracking> {
    let mut sum = 0.0;
    let mut max: f64 = 0.0;
    let mut n = 0;
    for (t, p) in positions {
        let Some(pt) = t.checked_duration_since(epoch).map(|d| d.as_secs_f64()) else {
            continue;
        };
        if pt < from_s || pt > to_s {
            continue;
        }
        let Some(q) = plan.at(pt) else { continue };
        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        sum += d;
        max = max.max(d);
        n += 1;
    }
    (n > 0).then(|| Tracking {
        mean_m: sum / n as f64,
        max_m: max,
        samples: n,
        from_s,
        to_s,
    })
}

/// How far behind the plan the vehicle flies along it, at plan times 0, 5, 10, ... s: for the
/// position nearest each time, the lag t − τ of the plan time τ ∈ [t − 15, t + 5] whose point
/// is nearest that position (negative: ahead), and that nearest distance (the cross-track
/// part). A diagnostic for where a mission's legs lose time.
pub fn lag_profile(
    plan: &PlannedPath,
    epoch: Instant,
    positions: &[(Instant, [f64; 3])],
    to_s: f64,
) -> Vec<(f64, f64, f64)> {
    let dist = |a: [f64; 3], b: [f64; 3]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let mut out = Vec::new();
    let mut t = 0.0;
    while t <= to_s {
        let near = positions
            .iter()
            .filter_map(|(i, p)| Some((i.checked_duration_since(epoch)?.as_secs_f64(), *p)))
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()));
        if let Some((tp, p)) = near.filter(|(tp, _)| (tp - t).abs() < 0.5) {
            let mut best = (f64::INFINITY, 0.0);
            let mut tau = (tp - 15.0).max(0.0);
            while tau <= tp + 5.0 {
                if let Some(q) = plan.at(tau) {
                    let d = dist(p, q);
                    if d < best.0 {
                        best = (d, tau);
                    }
                }
                tau += 0.05;
            }
            if best.0.is_finite() {
                out.push((t, tp - best.1, best.0));
            }
        }
        t += 5.0;
    }
    out
}

/// The bundled short mission (home of both SITLs is its S).
pub fn short_mission_file() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/daemon-short.toml")
        .display()
        .to_string()
}

/// The short mission a stack can fly: PX4 SIH's drag and tilt limit need V_max 7.5 m/s
/// (tests/data/daemon-short-px4.toml; the daemon refuses the 10 m/s plan there).
pub fn short_mission_file_for(stack: Stack) -> String {
    let name = match stack {
        Stack::Px4 => "daemon-short-px4.toml",
        _ => "daemon-short.toml",
    };
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
        .display()
        .to_string()
}

pub fn load_mission(path: &str) -> Mission {
    Mission::load(path).expect("mission file")
}

// ---------------------------------------------------------------------------------------------
// One daemon flight on a SITL, judged from the test's own link (used by tests/sitl_*.rs)

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlyMode {
    Mission,
    Guided,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// The daemon arms and takes off (`--arm`).
    Arm,
    /// The test's pilot arms, takes off and switches modes on its own link.
    Pilot,
}

impl FlyMode {
    pub fn arg(self) -> &'static str {
        match self {
            FlyMode::Mission => "mission",
            FlyMode::Guided => "guided",
        }
    }
    /// (mean, max) tracking goals of issue 9, metres.
    pub fn goal(self) -> (f64, f64) {
        match self {
            FlyMode::Mission => (5.0, 15.0),
            FlyMode::Guided => (1.0, 3.0),
        }
    }
    /// Safety bounds asserted today (mean, max), metres: the vehicle follows the plan at all
    /// (a vehicle 2.5 s behind a 10 m/s plan is 25 m off; the plan spans 600 m). Measured on
    /// PX4 guided: 10–15 m mean, 18–26 m max on this loaded 2-core machine.
    pub fn safety(self) -> (f64, f64) {
        match self {
            FlyMode::Mission => (40.0, 90.0),
            FlyMode::Guided => (25.0, 50.0),
        }
    }
}

impl Start {
    pub fn arg(self) -> &'static str {
        match self {
            Start::Arm => "arm",
            Start::Pilot => "pilot",
        }
    }
}

impl FlyMode {
    /// Flown / planned throughput goal of issue 13 (guided 98 %, mission 95 %).
    pub fn ratio_goal(self) -> f64 {
        match self {
            FlyMode::Mission => 0.95,
            FlyMode::Guided => 0.98,
        }
    }
}

/// What a matrix flight asserts: the goals (tracking of issue 9, flown/planned of issue 13)
/// where the stack meets them, else a looser bound that still fails a broken flight (the
/// goal is printed beside the figure). Measured on this 2-core machine, see docs/flight-tests.md
/// "Flights on the real autopilots".
#[derive(Debug, Clone, Copy)]
pub struct Bounds {
    pub mean_m: f64,
    pub max_m: f64,
    pub ratio: f64,
}

impl Bounds {
    pub fn of(stack: Stack, mode: FlyMode) -> Bounds {
        let (gm, gx) = mode.goal();
        let goal = Bounds {
            mean_m: gm,
            max_m: gx,
            ratio: mode.ratio_goal(),
        };
        // Measured 19:05-19:45 UTC (load average 7-10): ArduCopter guided 0.50-0.51 / 1.80-1.96 m,
        // ratio 1.002 (goals met); PX4 guided (daemon-short-px4.toml, 7.5 m/s, drag fed forward) 0.60-0.71 /
        // 1.34-2.96 m, ratio 0.998-0.999; PX4 mission (constant-speed legs) 15.2-15.4 /
        // 28.3-28.4 m, ratio 0.835.
        match (stack, mode) {
            (Stack::ArduCopter, FlyMode::Guided) => goal,
            // PX4 guided keeps a 5 m max over the 3 m goal: since the plan's clock starts at
            // the start point (session 9) CI at fc3bf15, c3c115b and 7d30757 and four flights
            // 2026-12-22 11:25-11:30 UTC read 1.19-2.54 m, but the whole binary on a slow host
            // (machine-speed reference 160-197 ms, 11:44-11:50 UTC) read 1.11 / 3.91 m on --arm, with
            // SIH's lockstep clock lagging the setpoint stream's (its mission flights there:
            // 2.7 / 9-12 m on the wall clock, 0.8-1.0 / 2.8-3.2 m on the vehicle's). Asserting
            // the goal (tried in d45bfbb) would fail CI on that simulator artefact.
            (Stack::Px4, FlyMode::Guided) => Bounds {
                mean_m: gm,
                max_m: 5.0,
                ratio: mode.ratio_goal(),
            },
            // PX4 mission with legs timed by PX4's own kinematics (src/mission/legs.rs), the
            // plan's clock from the modelled departure with its clock delay, and the daemon's
            // pacing (src/daemon/pace.rs), judged on the vehicle's clock: 4 flights 2026-12-22
            // 04:09-04:58 UTC (load 3-5): 1.12-1.43 / 2.32-2.89 m, ratio 0.991-1.006 (wall
            // clock 1.11-3.69 / 2.71-6.80 m). Without pacing and the departure start: 10
            // flights 00:20-01:00 UTC, 2.34-6.39 / 6.38-13.59 m, the mean goal met in 7.
            // Asserted: the goals (5 / 15 m, 95 %).
            (Stack::Px4, FlyMode::Mission) => goal,
            // Legs timed with ArduCopter's S-curve kinematics (src/mission/legs/arducopter.rs),
            // the plan's clock from MISSION_CURRENT leaving the start waypoint: 3 runs of both
            // starts 00:55-01:40 UTC 2026-12-22 (load average 4-6), no re-plan, 0 leg restarts:
            // --arm 1.87-1.94 / 3.31-3.36 m, ratio 0.985-0.986; pilot 3.00-3.74 / 4.31-4.98 m,
            // 0.973-0.978. Since the restart-aware start (session 8), in CI 2026-12-22 at
            // fc3bf15 and a9dc498 (load 2-3), judged on the vehicle's clock: --arm 1.79-1.88 /
            // 3.18-3.84 m, pilot 2.24-2.26 / 3.60-3.77 m, ratio 0.983-0.986. Asserted: the
            // goals (5 / 15 m, 95 %; the mean had 1 m over the goal until then). Constant-speed
            // legs (52.8-53.3 / 64.8-65.6 m, 0.68) fail all three; a crawl (every re-plan upload
            // restarting the leg) scored 0.37.
            (Stack::ArduCopter, FlyMode::Mission) => goal,
        }
    }
}

/// The vehicle's own peak horizontal speed (GLOBAL_POSITION_INT) a judged flight may reach,
/// relative to the plan's V_max. The guided setpoints respect V_max (PX4's mission legs are
/// commanded up to 13 % above it where its kinematics need that to arrive on time); the
/// vehicles overshoot it: on 2026-12-24 (session 18) PX4 guided 8.17–8.66 m/s at V_max 7.5
/// (1.09–1.15), mostly 1.5–6 s after the plan's acceleration to V_max ends (an acceleration
/// feed-forward 0.2 s early and A_max 1 m/s² did not remove it), PX4 mission 7.88–8.14
/// (1.05–1.09), PX4 clamped mission 8.24–8.41 at 7.807 (1.06–1.08), ArduCopter guided 10.31–10.32
/// at 10 (1.03), mission 10.0. A bound against a vehicle that runs away, not a goal.
pub const PEAK_SPEED_OVER_V_MAX: f64 = 1.3;

/// Flight height of tests/data/daemon-short.toml.
pub const HEIGHT_M: f64 = 20.0;

pub struct Flight {
    pub stack: Stack,
    pub mode: FlyMode,
    pub start: Start,
    pub sitl: Sitl,
    pub link: Link,
    pub relay: Relay,
    pub daemon: Daemon,
    pub plan: PlannedPath,
    pub test: String,
    /// The mission file flown.
    pub mission_file: String,
    /// The mission the flown score is judged against, when not `mission_file`'s (a clamped
    /// flight: the dry run's effective parameters, [`PlannedPath::mission`]).
    pub score_mission: Option<skyrelay::config::Mission>,
}

impl Flight {
    /// Starts the SITL, waits for it to be ready, starts the recording relay and the daemon.
    /// None: skipped (no SITL).
    pub fn start(
        stack: Stack,
        mode: FlyMode,
        start: Start,
        extra: &[&str],
        test: &str,
    ) -> Option<Self> {
        Self::start_mission(
            stack,
            mode,
            start,
            extra,
            test,
            &short_mission_file_for(stack),
        )
    }

    /// [`Flight::start`] with another mission file.
    pub fn start_mission(
        stack: Stack,
        mode: FlyMode,
        start: Start,
        extra: &[&str],
        test: &str,
        mission_file: &str,
    ) -> Option<Self> {
        let plan = PlannedPath::dry_run(mission_file);
        Self::start_judged(stack, mode, start, extra, test, mission_file, plan)
    }

    /// [`Flight::start_mission`] judged against `plan` (what the daemon is expected to fly).
    pub fn start_judged(
        stack: Stack,
        mode: FlyMode,
        start: Start,
        extra: &[&str],
        test: &str,
        mission_file: &str,
        plan: PlannedPath,
    ) -> Option<Self> {
        let mission_file = mission_file.to_string();
        let mission = load_mission(&mission_file);
        let sitl = Sitl::start(stack, mission.site.source, test)?;
        let link = sitl.link(LocalFrame::from_mission(&mission));
        link.wait_ready(&sitl);
        let relay = Relay::start(&sitl);
        let url = relay.daemon_url();
        let mut args = vec![
            "--log",
            "info",
            "run",
            &mission_file,
            "--connect",
            &url,
            "--mode",
            mode.arg(),
            "--status-json",
            "--start-timeout-s",
            "90",
            "--clock",
            stack.daemon_clock(),
        ];
        if start == Start::Arm {
            args.push("--arm");
        }
        args.extend_from_slice(extra);
        let daemon = Daemon::spawn(&args, sitl.dir());
        Some(Flight {
            stack,
            mode,
            start,
            sitl,
            link,
            relay,
            daemon,
            plan,
            test: test.to_string(),
            mission_file,
            score_mission: None,
        })
    }

    /// The mission the flight is judged against: [`Flight::score_mission`], else the file's.
    pub fn judged_mission(&self) -> Mission {
        self.score_mission
            .clone()
            .unwrap_or_else(|| load_mission(&self.mission_file))
    }

    pub fn explain(&self) -> String {
        format!(
            "{}\nvehicle: armed {}, mode {:?}, height {:?} m, position {:?}\nlast texts: {:?}",
            self.daemon.explain(),
            self.link.armed(),
            self.link.custom_mode().map(|c| self.stack.mode_name(c)),
            self.link.height(),
            self.link.position(),
            last_texts(&self.link, 12)
        )
    }

    /// The pilot's part (no `--arm`): once the daemon waits for the start, take off to the
    /// flight height on the test's link and hand over in the daemon's mode.
    pub fn pilot_start(&self) {
        // The status line's state, or the log's state change (status lines may start later).
        let waiting = wait_for(Duration::from_secs(60), || {
            (self.daemon.state().as_deref() == Some("waiting_for_start")
                || self.daemon.stderr().contains("WaitingForStart"))
            .then_some(())
        });
        assert!(
            waiting.is_some(),
            "{}: the daemon never waited for the start\n{}",
            self.test,
            self.explain()
        );
        self.link
            .takeoff(HEIGHT_M)
            .unwrap_or_else(|e| panic!("{}: pilot takeoff: {e}\n{}", self.test, self.explain()));
        match self.mode {
            FlyMode::Mission => {
                self.link
                    .set_mode(Mode::Auto)
                    .unwrap_or_else(|e| panic!("{}: {e}\n{}", self.test, self.explain()));
                if self.stack == Stack::ArduCopter {
                    // AUTO while flying starts the mission by itself; MISSION_START is harmless.
                    self.link.mission_start();
                }
            }
            FlyMode::Guided => {
                if self.stack == Stack::Px4 {
                    self.link
                        .set_mode(Mode::Guided)
                        .unwrap_or_else(|e| panic!("{}: {e}\n{}", self.test, self.explain()));
                }
            }
        }
    }

    /// Waits (bounded, 150 s) until the daemon's plan clock reads `t_s`; panics naming the
    /// test when it never does.
    pub fn wait_flying(&self, t_s: f64) {
        assert!(
            self.daemon.wait_plan_time(t_s, Duration::from_secs(150)),
            "{}: never flying\n{}",
            self.test,
            self.explain()
        );
    }

    /// Waits for the daemon to end (bounded), returns (code, summary).
    pub fn finish(&mut self) -> (Option<i32>, Value) {
        let (code, timed_out) = self.daemon.wait(Duration::from_secs(200));
        assert!(
            !timed_out,
            "{}: the daemon did not end\n{}",
            self.test,
            self.explain()
        );
        let summary = self.daemon.summary().unwrap_or(Value::Null);
        (code, summary)
    }

    /// Mission mode, after the daemon has ended: waits (bounded by `timeout`) until the judge
    /// link's vehicle clock has passed the horizon (`horizon_s` after the plan's epoch). The
    /// daemon ends at the horizon on its own clock and commands nothing there in mission mode;
    /// the vehicle flies the rest of its mission on its own clock, which on PX4 SIH lags the
    /// wall when the machine is loaded (0.924 / 0.951 in CI at 0b8af37 with a concurrent build:
    /// the judge's record then ended 2 slots early on the vehicle's clock, covered 38 of 40
    /// slots and scored 0.89-0.90). Returns whether it got there.
    pub fn await_vehicle_clock_end(&self, horizon_s: f64, timeout: Duration) -> bool {
        let Some(epoch) = self.daemon.plan_epoch() else {
            return false;
        };
        let end = epoch + Duration::from_secs_f64(horizon_s);
        wait_for(timeout, || {
            let clock = self.link.vehicle_clock(epoch)?;
            let (_, last) = *self.link.boot_stamps().last()?;
            (clock(last)? >= end).then_some(())
        })
        .is_some()
    }

    /// ArduCopter mission mode: (seconds from the start waypoint's completion, the vehicle's
    /// MISSION_ITEM_REACHED on the judge link, to the daemon's plan epoch; the mission's clock
    /// delay as the daemon logged it at the upload). The two agree when the daemon started
    /// the clock on that message, not on the 2 Hz MISSION_CURRENT (up to 0.5 s later).
    pub fn start_timing(&self) -> Option<(f64, f64)> {
        if self.stack != Stack::ArduCopter || self.mode != FlyMode::Mission {
            return None;
        }
        let epoch = self.daemon.plan_epoch()?;
        // Seq 2: home, takeoff, the start waypoint.
        let done = self.link.item_reached_from(2)?;
        let late = if epoch >= done {
            (epoch - done).as_secs_f64()
        } else {
            -(done - epoch).as_secs_f64()
        };
        let err = self.daemon.stderr();
        let line = err.lines().find(|l| l.contains("mission uploaded"))?;
        let delay = line
            .split_whitespace()
            .find_map(|w| w.strip_prefix("clock_delay_s="))?
            .parse()
            .ok()?;
        Some((late, delay))
    }

    /// Whether the flight is judged on the vehicle's own clock: an uploaded mission is flown
    /// on it, and so is a setpoint stream when the daemon runs on the autopilot's clock
    /// (`--clock autopilot`, [`Stack::daemon_clock`]); otherwise on the wall (arrival).
    pub fn judged_on_vehicle_clock(&self) -> bool {
        self.mode == FlyMode::Mission || self.stack.daemon_clock() == "autopilot"
    }

    /// The judge link's positions stamped on the clock the flight is judged on
    /// ([`Flight::judged_on_vehicle_clock`]; anchored at the plan's epoch).
    pub fn judged_positions(&self) -> Vec<(Instant, [f64; 3])> {
        match self.daemon.plan_epoch() {
            Some(epoch) if self.judged_on_vehicle_clock() => {
                self.link.positions_on_vehicle_clock(epoch)
            }
            _ => self.link.positions(),
        }
    }

    /// Tracking from the test's telemetry over the first plan (to `to_s` or its end).
    pub fn tracking(&self, to_s: f64) -> Option<Tracking> {
        let epoch = self.daemon.plan_epoch()?;
        tracking(
            &self.plan,
            epoch,
            &self.link.positions(),
            0.0,
            to_s.min(self.plan.end_s()),
        )
    }

    /// As [`Flight::tracking`], the positions on the vehicle's own clock
    /// ([`Link::positions_on_vehicle_clock`], anchored at the plan's epoch).
    pub fn tracking_on_vehicle_clock(&self, to_s: f64) -> Option<Tracking> {
        let epoch = self.daemon.plan_epoch()?;
        tracking(
            &self.plan,
            epoch,
            &self.link.positions_on_vehicle_clock(epoch),
            0.0,
            to_s.min(self.plan.end_s()),
        )
    }

    pub fn print_tracking(&self, tr: &Option<Tracking>, summary: &Value) {
        if let (Some(epoch), Some(t)) = (self.daemon.plan_epoch(), tr) {
            let positions = self.judged_positions();
            let prof: Vec<String> = lag_profile(&self.plan, epoch, &positions, t.to_s)
                .iter()
                .map(|(t, lag, off)| format!("{t:.0}:{lag:.2}s/{off:.1}m"))
                .collect();
            if let Some((late, delay)) = self.start_timing() {
                println!(
                    "SITL-EPOCH stack={} start={:?} epoch_after_start_wp_done_s={late:.3} \
                     clock_delay_s={delay:.3} test={}",
                    self.stack.name(),
                    self.start,
                    self.test
                );
            }
            println!(
                "SITL-LAG stack={} mode={} start={:?} plan_t:lag/off={} test={}",
                self.stack.name(),
                self.mode.arg(),
                self.start,
                prof.join(","),
                self.test
            );
        }
        let (gm, gx) = self.mode.goal();
        let vclock = tr.and_then(|t| self.tracking_on_vehicle_clock(t.to_s));
        match tr {
            Some(t) => println!(
                "SITL-TRACKING stack={} mode={} start={:?} mean_m={:.2} max_m={:.2} samples={} \
                 window_s={:.0}..{:.0} goal_mean_m={gm} goal_max_m={gx} goal_met={} \
                 daemon_mean_m={} daemon_max_m={} outcome={} replans={} vehicle_clock={:.3} \
                 vclock_mean_m={:.2} vclock_max_m={:.2} test={}",
                self.stack.name(),
                self.mode.arg(),
                self.start,
                t.mean_m,
                t.max_m,
                t.samples,
                t.from_s,
                t.to_s,
                t.mean_m <= gm && t.max_m <= gx,
                summary["tracking_error_mean_m"],
                summary["tracking_error_max_m"],
                summary["outcome"],
                summary["replans"].as_array().map_or(0, |a| a.len()),
                self.link.clock_factor().unwrap_or(f64::NAN),
                vclock.map_or(f64::NAN, |v| v.mean_m),
                vclock.map_or(f64::NAN, |v| v.max_m),
                self.test
            ),
            None => println!(
                "SITL-TRACKING stack={} mode={} start={:?} no-samples test={}",
                self.stack.name(),
                self.mode.arg(),
                self.start,
                self.test
            ),
        }
    }

    /// After the daemon's end: the vehicle comes to rest (bounded: braking from V_max) and then
    /// holds: armed, at height, not moving, over `secs` seconds of telemetry.
    pub fn assert_holding(&self, secs: f64) {
        let stopped = wait_for(Duration::from_secs(25), || {
            self.link.ground_speed().filter(|v| *v < 0.5).map(|_| ())
        });
        assert!(
            stopped.is_some(),
            "{}: still moving {:?} m/s 25 s after the end (mode {:?})\n{}",
            self.test,
            self.link.ground_speed(),
            self.link.custom_mode().map(|c| self.stack.mode_name(c)),
            self.explain()
        );
        let t0 = Instant::now();
        std::thread::sleep(Duration::from_secs_f64(secs));
        let p: Vec<(Instant, [f64; 3])> = self
            .link
            .positions()
            .into_iter()
            .filter(|(t, _)| *t >= t0)
            .collect();
        assert!(p.len() > 5, "{}: no telemetry after the end", self.test);
        let first = p.first().unwrap().1;
        let last = p.last().unwrap().1;
        let moved = (last[0] - first[0]).hypot(last[1] - first[1]);
        let climb = first[2] - last[2];
        assert!(
            self.link.armed(),
            "{}: disarmed after the end\n{}",
            self.test,
            self.explain()
        );
        assert!(
            -last[2] > HEIGHT_M - 5.0,
            "{}: not holding at height: {:.1} m\n{}",
            self.test,
            -last[2],
            self.explain()
        );
        assert!(
            moved < 3.0 && climb.abs() < 1.5,
            "{}: not holding: moved {moved:.1} m, height change {climb:.1} m over {secs} s \
             (mode {:?})\n{}",
            self.test,
            self.link.custom_mode().map(|c| self.stack.mode_name(c)),
            self.explain()
        );
    }
}

/// Mission time the first re-plan took over (summary `replans[0].at_s`).
pub fn first_replan_s(summary: &Value) -> Option<f64> {
    summary["replans"]
        .as_array()?
        .iter()
        .filter_map(|r| r["at_s"].as_f64())
        .reduce(f64::min)
}

pub fn last_texts(link: &Link, n: usize) -> Vec<String> {
    let t = link.statustexts();
    t[t.len().saturating_sub(n)..]
        .iter()
        .map(|x| x.1.clone())
        .collect()
}

/// One flight of the matrix to the horizon's end.
pub fn matrix_flight(stack: Stack, mode: FlyMode, start: Start, test: &str) {
    let Some(fl) = Flight::start(stack, mode, start, &[], test) else {
        return;
    };
    judge_flight(fl);
}

/// The matrix flight's judgement of a started [`Flight`] (the pilot's part first for a pilot
/// start): flown to the horizon's end, tracking and flown score within [`Bounds::of`], the
/// vehicle at the plan's end and holding; prints SITL-FLIGHT.
/// The last plan the daemon adopted, from its flight record, when it re-planned (None when it
/// did not, or the record has no such plan).
fn last_adopted_plan(fl: &Flight, summary: &Value) -> Option<PlannedPath> {
    if summary["replans"].as_array().is_none_or(|a| a.is_empty()) {
        return None;
    }
    let path = summary["flight_record"].as_str()?;
    let record: Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let last = record["plans"].as_array()?.len().checked_sub(1)?;
    let mission = load_mission(&fl.mission_file);
    let frame = skyrelay::mission::geo::LocalFrame::from_mission(&mission);
    PlannedPath::from_record(&record, last, &frame, mission.site.altitude_m)
}

pub fn judge_flight(mut fl: Flight) {
    let (stack, mode, start) = (fl.stack, fl.mode, fl.start);
    let test = fl.test.clone();
    let test = test.as_str();
    if start == Start::Pilot {
        fl.pilot_start();
    }
    let (code, summary) = fl.finish();
    // Judged against the first plan only: up to the first re-plan taking over, if any.
    let mut to_s = first_replan_s(&summary).unwrap_or(f64::INFINITY);
    if mode == FlyMode::Mission {
        // The record runs on to the horizon on the vehicle's clock, and tracking ends there
        // (the plan's rows past the horizon are its terminal slots, which the mission's last
        // waypoint does not fly: with a459a83 the judge tracked them, 5.3-5.8 m max).
        let horizon_s = load_mission(&fl.mission_file).horizon.duration_s;
        if !fl.await_vehicle_clock_end(horizon_s, Duration::from_secs(15)) {
            println!("{test}: the vehicle's clock did not reach the horizon within 15 s");
        }
        to_s = to_s.min(horizon_s);
    }
    let tr = fl.tracking(to_s);
    fl.print_tracking(&tr, &summary);
    assert_eq!(code, Some(0), "{test}: exit code\n{}", fl.explain());
    if stack == Stack::Px4 {
        // PX4 1.14's COM_RC_OVERRIDE = 1, read by the daemon: the sticks take AUTO.MISSION,
        // not OFFBOARD, and the daemon says which.
        let said = match mode {
            FlyMode::Mission => "a pilot's sticks take the vehicle out of the daemon's mode",
            FlyMode::Guided => {
                "COM_RC_OVERRIDE = 1: a pilot's sticks do not take the vehicle out of OFFBOARD"
            }
        };
        assert!(
            fl.daemon.stderr().contains(said),
            "{test}: the daemon did not say {said:?}\n{}",
            fl.explain()
        );
    }
    assert_eq!(
        summary["outcome"],
        "horizon_end",
        "{test}: {summary}\n{}",
        fl.explain()
    );
    let tr = tr.unwrap_or_else(|| panic!("{test}: no tracking samples\n{}", fl.explain()));
    let sc = fl
        .judged_score()
        .unwrap_or_else(|e| panic!("{test}: flown score: {e}\n{}", fl.explain()));
    let b = Bounds::of(stack, mode);
    let restarts = fl.link.leg_restarts();
    // The vehicle's own peak speed against the plan's V_max (the setpoints and legs respect
    // it; the vehicle's response overshoots it: see PEAK_SPEED_OVER_V_MAX).
    let v_max = fl.judged_mission().vehicle.v_max_mps;
    let (peak_at, peak) = fl
        .link
        .peak_ground_speed()
        .unwrap_or_else(|| panic!("{test}: no GLOBAL_POSITION_INT\n{}", fl.explain()));
    let peak_plan_s = fl.daemon.plan_epoch().map_or(f64::NAN, |e| {
        peak_at.saturating_duration_since(e).as_secs_f64()
    });
    // Mission mode is judged on the vehicle's own clock: an uploaded mission is flown on it,
    // and PX4's lockstep SIH runs at 0.87-0.99 of the wall clock on a loaded machine (0.4 s
    // over the 40 s flight at 0.99: 3 m at 7.5 m/s), which a real vehicle does not. Guided
    // mode is judged on the clock the daemon streams on: PX4's (`--clock autopilot`), the
    // wall on ArduCopter. Both are printed (SITL-TRACKING).
    let vclock = fl.judged_on_vehicle_clock();
    let judged = if vclock {
        fl.tracking_on_vehicle_clock(tr.to_s)
            .unwrap_or_else(|| panic!("{test}: no vehicle-clock samples\n{}", fl.explain()))
    } else {
        tr
    };
    println!(
        "SITL-FLIGHT stack={} mode={} start={} track_mean_m={:.2} track_max_m={:.2} \
         flown_bps={:.4e} planned_bps={:.4e} ratio={:.4} covered_slots={}/{} \
         goal_track_m={}/{} goal_ratio={} asserted_track_m={}/{} asserted_ratio={} \
         replans={} leg_restarts={} judged_track_m={:.2}/{:.2} judged_on={} \
         peak_speed_mps={peak:.2} v_max_mps={v_max:.3} peak_over_v_max={:.3} peak_plan_s={peak_plan_s:.1} \
         tlog={} tlog_epoch_s={:.3} test={test}",
        stack.name(),
        mode.arg(),
        start.arg(),
        tr.mean_m,
        tr.max_m,
        sc.flown_bps,
        sc.planned_bps,
        sc.ratio,
        sc.covered_slots,
        sc.slots,
        mode.goal().0,
        mode.goal().1,
        mode.ratio_goal(),
        b.mean_m,
        b.max_m,
        b.ratio,
        summary["replans"].as_array().map_or(0, |a| a.len()),
        restarts.len(),
        judged.mean_m,
        judged.max_m,
        if vclock { "vehicle_clock" } else { "wall_clock" },
        peak / v_max,
        sc.tlog.display(),
        sc.epoch_in_tlog_s
    );
    // ArduCopter: the plan's clock starts the clock delay after the start waypoint completes
    // (MISSION_ITEM_REACHED, at once); on the 2 Hz MISSION_CURRENT it started 0-0.5 s late,
    // and CI at b852d65 failed a pilot start at 5.8 m mean when the stream's phase fell early.
    if stack == Stack::ArduCopter && mode == FlyMode::Mission {
        let (late, delay) = fl.start_timing().unwrap_or_else(|| {
            panic!(
                "{test}: no start waypoint completion or clock delay seen\n{}",
                fl.explain()
            )
        });
        assert!(
            (late - delay).abs() < 0.15,
            "{test}: the plan's clock started {late:.3} s after the start waypoint completed, \
             its clock delay is {delay:.3} s\n{}",
            fl.explain()
        );
    }
    // ArduCopter restarts the leg at every mission item stored while AUTO flies it: the daemon
    // uploads nothing that would.
    if stack == Stack::ArduCopter && mode == FlyMode::Mission {
        assert!(
            restarts.is_empty(),
            "{test}: {} leg restarts (\"Auto mission changed\"), the first {:?}\n{}",
            restarts.len(),
            restarts.first().map(|r| &r.1),
            fl.explain()
        );
    }
    assert!(
        sc.ratio >= b.ratio,
        "{test}: flown/planned {:.4} below the asserted {} (goal {})\n{}",
        sc.ratio,
        b.ratio,
        mode.ratio_goal(),
        fl.explain()
    );
    // The judge link saw the flight over the window (at least 5 Hz, a window of 5 s or more:
    // the first plan until its first re-plan took over).
    assert!(
        tr.samples >= 30 && tr.samples as f64 >= 5.0 * (tr.to_s - tr.from_s),
        "{test}: only {} positions within the plan ({:.0}..{:.0} s)",
        tr.samples,
        tr.from_s,
        tr.to_s
    );
    assert!(
        peak <= PEAK_SPEED_OVER_V_MAX * v_max,
        "{test}: the vehicle flew {peak:.2} m/s at plan time {peak_plan_s:.1} s, beyond \
         {PEAK_SPEED_OVER_V_MAX} × V_max {v_max:.3} m/s\n{}",
        fl.explain()
    );
    let (sm, sx) = (b.mean_m, b.max_m);
    assert!(
        judged.mean_m <= sm && judged.max_m <= sx,
        "{test}: tracking mean {:.1} m / max {:.1} m beyond the safety bound {sm} / {sx} m \
         (mission mode: on the vehicle's clock)\n{}",
        judged.mean_m,
        judged.max_m,
        fl.explain()
    );
    // The vehicle got to the end of the plan in force at the end (guided: and braked from its
    // final velocity at A_max along it, v²/2a beyond the end): the first plan's, or after a
    // re-plan the last plan adopted (the flight record's last `plans` entry; a drift re-plan
    // from a vehicle that lags the plan, e.g. PX4 SIH's clock at 0.87 of the wall, plans its
    // own free end state: seen 28 and 45 m from the first plan's end in CI, 2026-12-25).
    let last_plan = last_adopted_plan(&fl, &summary);
    let in_force = last_plan.as_ref().unwrap_or(&fl.plan);
    let end = in_force.end();
    let miss_now = || {
        let last = fl.link.position().unwrap();
        (last[0] - end[0]).hypot(last[1] - end[1])
    };
    // Mission mode: no hold at the horizon end (the autopilot finishes its mission and holds
    // at the last waypoint), so a vehicle some seconds behind the plan is given up to 15 s to
    // get there; its lag is judged by the tracking above.
    if mode == FlyMode::Mission {
        wait_for(Duration::from_secs(15), || (miss_now() < 5.0).then_some(()));
    }
    let miss = miss_now();
    let brake_m = match mode {
        FlyMode::Guided => {
            let v = in_force.end_speed();
            v * v / (2.0 * load_mission(&fl.mission_file).vehicle.a_max_mps2)
        }
        FlyMode::Mission => 0.0,
    };
    assert!(
        miss < sx + brake_m,
        "{test}: the vehicle ended {miss:.1} m from the end of the {} plan (braking {brake_m:.1} m)\n{}",
        if last_plan.is_some() { "last adopted" } else { "first" },
        fl.explain()
    );
    // Without --arm the daemon arms nothing and takes off nothing.
    if start == Start::Pilot {
        let arming: Vec<Rec> = fl
            .relay
            .daemon_sent()
            .into_iter()
            .filter(|r| {
                matches!(&r.msg, MavMessage::COMMAND_LONG(c)
                    if matches!(c.command as u32, 400 | 22 | 300))
            })
            .collect();
        assert!(
            arming.is_empty(),
            "{test}: the daemon armed / took off / started without --arm: {:?}",
            arming
                .iter()
                .map(|r| format!("{:?}", r.msg))
                .collect::<Vec<_>>()
        );
    }
    fl.assert_holding(5.0);
}

// ---------------------------------------------------------------------------------------------
// The flown score from the test's own link (issue 13 item 4)

/// Where a flight's judge-link tlog is kept after the test (for `skyrelay score`).
pub fn tlog_dir() -> PathBuf {
    let d = std::env::temp_dir().join("skyrelay-sitl-tlogs");
    let _ = std::fs::create_dir_all(&d);
    d
}

/// The flown score of a flight, judged on the test's own link.
#[derive(Debug, Clone)]
pub struct JudgedScore {
    pub flown_bps: f64,
    pub planned_bps: f64,
    pub ratio: f64,
    pub covered_slots: usize,
    pub slots: usize,
    pub tlog: PathBuf,
    /// The plan's epoch, seconds after the tlog's first fix.
    pub epoch_in_tlog_s: f64,
}

impl Link {
    /// Writes what this link received from the vehicle (its HEARTBEATs, MISSION_CURRENTs and
    /// GLOBAL_POSITION_INTs) as a `.tlog` (8-byte big-endian µs since the Unix
    /// epoch + MAVLink 2 frame) at `path`. Each message is stamped with its arrival, or, with
    /// `vehicle_clock: Some(anchor)`, each GLOBAL_POSITION_INT with its time_boot_ms on the
    /// vehicle's clock anchored there ([`Link::vehicle_clock`]). Returns the time of its
    /// first fix, stamped the same way.
    pub fn write_tlog(
        &self,
        path: &Path,
        vehicle_clock: Option<Instant>,
    ) -> std::io::Result<Option<Instant>> {
        use skyrelay::record::tlog::TlogWriter;
        use std::time::SystemTime;
        let now_i = Instant::now();
        let now_unix = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap_or_default();
        let mut w = TlogWriter::new(std::io::BufWriter::new(File::create(path)?));
        let on_vehicle = vehicle_clock.and_then(|a| self.vehicle_clock(a));
        let mut first_fix = None;
        for r in self.log().into_iter().filter(|r| self.is_autopilot(r)) {
            let mut at = r.t;
            match &r.msg {
                MavMessage::HEARTBEAT(_) | MavMessage::MISSION_CURRENT(_) => {}
                MavMessage::GLOBAL_POSITION_INT(p) => {
                    if let Some(f) = &on_vehicle {
                        at = f(p.time_boot_ms).unwrap_or(r.t);
                    }
                    if p.lat != 0 || p.lon != 0 {
                        first_fix.get_or_insert(at);
                    }
                }
                _ => continue,
            }
            let t = now_unix.saturating_sub(now_i.saturating_duration_since(at));
            let h = MavHeader {
                system_id: r.sys.into(),
                component_id: r.comp,
                sequence: 0,
            };
            w.write(t.as_micros() as u64, h, &r.msg)?;
        }
        w.into_inner().flush()?;
        Ok(first_fix)
    }
}

impl Flight {
    /// Records the judge link's telemetry as a tlog and scores it against the mission with
    /// `skyrelay::record::score_file`, slot 0 at the plan's epoch (status lines). None when
    /// the flight has no epoch or fix. Mission mode is stamped and scored on the vehicle's
    /// own clock (as its tracking: see `matrix_flight`), and so is guided mode on the
    /// autopilot's clock ([`Flight::judged_on_vehicle_clock`]); guided mode otherwise on arrival.
    pub fn judged_score(&self) -> Result<JudgedScore, String> {
        use skyrelay::record::{score_file, StartTime, TrackFormat};
        let path = tlog_dir().join(format!("{}.tlog", self.test));
        let epoch = self.daemon.plan_epoch().ok_or("no plan epoch")?;
        let clock = self.judged_on_vehicle_clock().then_some(epoch);
        let first = self
            .link
            .write_tlog(&path, clock)
            .map_err(|e| format!("tlog {}: {e}", path.display()))?
            .ok_or("no position fix on the judge link")?;
        let after = epoch
            .checked_duration_since(first)
            .ok_or("plan epoch before the first fix")?
            .as_secs_f64();
        let mission = self.judged_mission();
        let s = score_file(
            &mission,
            &path,
            Some(TrackFormat::Tlog),
            StartTime::After(after),
            None,
        )
        .map_err(|e| format!("score {}: {e}", path.display()))?;
        Ok(JudgedScore {
            flown_bps: s.score.flown_avg_throughput_bps,
            planned_bps: s.score.planned_avg_throughput_bps,
            ratio: s.score.ratio,
            covered_slots: s.score.covered_slots,
            slots: s.score.slots,
            tlog: path,
            epoch_in_tlog_s: after,
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Flights in parallel threads (each on its own instance; the CPU slots bound how many fly)

/// A named flight for [`fly_all`].
pub type FlightFn = (&'static str, Box<dyn FnOnce() + Send>);

/// Runs `flights` in parallel threads (each takes a SITL slot and instance as it starts, so
/// `SKYRELAY_SITL_PARALLEL` bounds how many run at once; boots overlap), then fails naming
/// every flight that failed. Env `SKYRELAY_SITL_ONLY` (comma list of substrings) picks
/// flights by name. Prints one `SITL-WALL name=… s=…` line per flight.
pub fn fly_all(flights: Vec<FlightFn>) {
    let only: Vec<String> = std::env::var("SKYRELAY_SITL_ONLY")
        .unwrap_or_default()
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    let t0 = Instant::now();
    let handles: Vec<(&'static str, thread::JoinHandle<f64>)> = flights
        .into_iter()
        .filter(|(n, _)| only.is_empty() || only.iter().any(|o| n.contains(o.as_str())))
        .map(|(name, f)| {
            let h = thread::Builder::new()
                .name(name.to_string())
                .spawn(move || {
                    let t = Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .expect("spawn a flight thread");
            (name, h)
        })
        .collect();
    let mut failed = vec![];
    for (name, h) in handles {
        match h.join() {
            Ok(s) => println!("SITL-WALL name={name} s={s:.1} ok"),
            Err(e) => {
                let msg = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                println!("SITL-WALL name={name} FAILED");
                failed.push(format!("{name}: {}", tail(&msg, 60)));
            }
        }
    }
    println!("SITL-WALL all s={:.1}", t0.elapsed().as_secs_f64());
    assert!(
        failed.is_empty(),
        "{} flight(s) failed:\n{}",
        failed.len(),
        failed.join("\n----\n")
    );
}
