//! The MAVLink link: one connection (`udpin:`, `udpout:`, `tcpout:` as rust-mavlink spells them),
//! a receive task that filters by the target system and checks signatures, a 1 Hz HEARTBEAT task
//! identifying skyrelay as an onboard computer, target discovery, and a generic COMMAND_LONG with
//! COMMAND_ACK matching. [`Link`] is a cheap, cloneable handle; the tasks stop when the last
//! clone is dropped.
//!
//! Framing is rust-mavlink's (CRC, MAVLink 1 and 2 accepted in, MAVLink 2 out). Frames are read
//! and written raw so that this module can (a) count what it drops and why, and (b) sign outgoing
//! frames itself with its own sequence counter (rust-mavlink's own `send` overwrites the sequence
//! and hides signature drops).
//!
//! UDP is this module's own socket (framing still rust-mavlink's `MavlinkReader`, one reader per
//! datagram, so a corrupted length can never swallow the next datagram). rust-mavlink's `udpin`
//! replies to whoever sent the last datagram, so one garbage or foreign (or, with signing,
//! unsigned) datagram would redirect the upload; here `udpin` replies to the address the
//! target's own valid frames come from (before a target is known: the last valid frame's).
//! TCP (`tcpout:`) is rust-mavlink's async connection.

use ::mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState, MavType, COMMAND_LONG_DATA,
    HEARTBEAT_DATA,
};
use ::mavlink::{
    AsyncConnection, AsyncMavConnection, MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader,
    MavlinkVersion, Message, SigningConfig, SigningData,
};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use thiserror::Error;
use tokio::sync::{broadcast, watch, Mutex};
use tokio::task::JoinHandle;

/// MAV_COMP_ID_ONBOARD_COMPUTER.
pub const ONBOARD_COMPUTER_COMPONENT: u8 = 191;
/// Capacity of the broadcast channel behind [`Link::subscribe`]; a subscriber that falls this
/// far behind sees `Lagged` and skips ahead.
const SUBSCRIBER_CAPACITY: usize = 8192;
/// How long `tcpout:` may take to connect.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// A received message with its header, shared between subscribers.
pub type Received = Arc<(MavHeader, MavMessage)>;

/// Errors of the link layer.
#[derive(Debug, Error)]
pub enum LinkError {
    #[error("bad connection string {url:?}: {reason} (use udpin:HOST:PORT, udpout:HOST:PORT or tcpout:HOST:PORT)")]
    BadUrl { url: String, reason: String },
    #[error("cannot open {url}: {source}")]
    Connect {
        url: String,
        #[source]
        source: std::io::Error,
    },
    #[error("signing key {path}: {reason}")]
    SigningKey { path: String, reason: String },
    #[error("bad --target {value:?}: {reason} (expected SYS:COMP, each 1..=255)")]
    BadTarget { value: String, reason: String },
    #[error("no autopilot HEARTBEAT{which} within {timeout:?}")]
    NoTarget { which: String, timeout: Duration },
    #[error("no peer yet on this udpin link (nothing received), message not sent")]
    NoPeer,
    #[error("send failed: {0}")]
    Send(String),
    #[error("the link is closed (receive error: {0})")]
    Closed(String),
    #[error("{command} not acknowledged after {attempts} attempts ({timeout:?} each)")]
    CommandTimeout {
        command: String,
        attempts: u32,
        timeout: Duration,
    },
}

/// How to open a [`Link`].
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// `udpin:HOST:PORT`, `udpout:HOST:PORT` or `tcpout:HOST:PORT`.
    pub url: String,
    /// `(system, component)` of the autopilot; `None` discovers it from the first HEARTBEAT of
    /// an autopilot component (autopilot != MAV_AUTOPILOT_INVALID).
    pub target: Option<(u8, u8)>,
    /// MAVLink 2 signing secret. With a key, every outgoing frame is signed and every unsigned
    /// or badly signed incoming frame is dropped and counted.
    pub signing_key: Option<[u8; 32]>,
    /// Signing link id written into outgoing signatures.
    pub signing_link_id: u8,
    /// Our system id. Default 1: the companion-computer convention is the vehicle's system id
    /// (1 on a stock vehicle) with component 191; never the autopilot's own component 1.
    pub own_system: u8,
    /// Our component id (default 191, MAV_COMP_ID_ONBOARD_COMPUTER).
    pub own_component: u8,
    /// HEARTBEAT period (default 1 s).
    pub heartbeat_period: Duration,
}

impl LinkConfig {
    pub fn new(url: impl Into<String>) -> Self {
        Self {
            url: url.into(),
            target: None,
            signing_key: None,
            signing_link_id: 1,
            own_system: 1,
            own_component: ONBOARD_COMPUTER_COMPONENT,
            heartbeat_period: Duration::from_secs(1),
        }
    }
}

/// The autopilot this link talks to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub system: u8,
    pub component: u8,
    pub autopilot: MavAutopilot,
    pub mav_type: MavType,
}

/// Counters since the link opened.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkStats {
    /// Frames accepted from the target system and passed to subscribers.
    pub received: u64,
    /// Frames from other systems (or before a target was known), not passed on.
    pub foreign_dropped: u64,
    /// With signing on: MAVLink 1 or unsigned MAVLink 2 frames dropped.
    pub unsigned_dropped: u64,
    /// With signing on: signed frames whose signature or timestamp failed.
    pub bad_signature_dropped: u64,
    /// CRC-valid frames whose payload did not decode (unknown enum value, unknown id).
    pub undecodable: u64,
    /// Frames handed to the socket.
    pub sent: u64,
}

#[derive(Default)]
struct Counters {
    received: AtomicU64,
    foreign_dropped: AtomicU64,
    unsigned_dropped: AtomicU64,
    bad_signature_dropped: AtomicU64,
    undecodable: AtomicU64,
    sent: AtomicU64,
}

/// The byte transport under the link.
enum Io {
    Udp {
        socket: tokio::net::UdpSocket,
        /// Where to send: fixed for udpout, learned for udpin.
        dest: std::sync::Mutex<Option<std::net::SocketAddr>>,
        listen: bool,
    },
    Stream(Box<AsyncConnection<MavMessage>>),
}

struct Inner {
    io: Io,
    config: LinkConfig,
    signing: Option<SigningData>,
    /// Serialises (sequence number, write) so sequence numbers follow write order.
    send_seq: Mutex<u8>,
    peer_known: AtomicBool,
    tx: broadcast::Sender<Received>,
    target: watch::Sender<Option<Target>>,
    last_heartbeat: std::sync::Mutex<Option<Instant>>,
    closed: watch::Sender<Option<String>>,
    counters: Counters,
}

struct Tasks(Vec<JoinHandle<()>>);

impl Drop for Tasks {
    fn drop(&mut self) {
        for t in &self.0 {
            t.abort();
        }
    }
}

/// A cloneable handle on one MAVLink connection.
#[derive(Clone)]
pub struct Link {
    inner: Arc<Inner>,
    _tasks: Arc<Tasks>,
}

/// Parses `SYS:COMP`.
pub fn parse_target(value: &str) -> Result<(u8, u8), LinkError> {
    let bad = |reason: &str| LinkError::BadTarget {
        value: value.to_string(),
        reason: reason.to_string(),
    };
    let (s, c) = value.split_once(':').ok_or_else(|| bad("missing ':'"))?;
    let s: u8 = s.trim().parse().map_err(|_| bad("system is not 1..=255"))?;
    let c: u8 = c
        .trim()
        .parse()
        .map_err(|_| bad("component is not 1..=255"))?;
    if s == 0 || c == 0 {
        return Err(bad("0 is the broadcast id, not a target"));
    }
    Ok((s, c))
}

/// Reads a MAVLink 2 signing key: a file of exactly 32 raw bytes, or 64 hex digits (surrounding
/// whitespace allowed).
pub fn read_signing_key(path: &Path) -> Result<[u8; 32], LinkError> {
    let err = |reason: String| LinkError::SigningKey {
        path: path.display().to_string(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    if bytes.len() == 32 {
        let mut key = [0u8; 32];
        key.copy_from_slice(&bytes);
        return Ok(key);
    }
    let text = std::str::from_utf8(&bytes).map(str::trim).map_err(|_| {
        err(format!(
            "{} bytes; expected 32 raw bytes or 64 hex digits",
            bytes.len()
        ))
    })?;
    if text.len() != 64 || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(err(format!(
            "{} bytes; expected 32 raw bytes or 64 hex digits",
            bytes.len()
        )));
    }
    let mut key = [0u8; 32];
    for (i, k) in key.iter_mut().enumerate() {
        *k = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).map_err(|e| err(e.to_string()))?;
    }
    Ok(key)
}

/// Normalises and checks a connection string; returns it in rust-mavlink's spelling and whether
/// it is `udpin`.
pub fn check_url(url: &str) -> Result<(String, bool), LinkError> {
    let bad = |reason: &str| LinkError::BadUrl {
        url: url.to_string(),
        reason: reason.to_string(),
    };
    let (proto, rest) = url.split_once(':').ok_or_else(|| bad("no protocol"))?;
    let rest = rest.strip_prefix("//").unwrap_or(rest);
    if !matches!(proto, "udpin" | "udpout" | "tcpout") {
        return Err(bad(&format!("unsupported protocol {proto:?}")));
    }
    let (host, port) = rest.rsplit_once(':').ok_or_else(|| bad("missing :PORT"))?;
    if host.is_empty() {
        return Err(bad("missing HOST"));
    }
    let port: u16 = port.parse().map_err(|_| bad("PORT is not 0..=65535"))?;
    if port == 0 && proto != "udpin" {
        return Err(bad("PORT 0 is only meaningful to listen on"));
    }
    Ok((format!("{proto}:{host}:{port}"), proto == "udpin"))
}

fn is_autopilot_heartbeat(hb: &HEARTBEAT_DATA) -> bool {
    hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
        && !matches!(
            hb.mavtype,
            MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
        )
}

impl Link {
    /// Opens the connection and starts the receive and HEARTBEAT tasks. Needs a tokio runtime.
    pub async fn connect(config: LinkConfig) -> Result<Link, LinkError> {
        let (url, udpin) = check_url(&config.url)?;
        let io = open_io(&url).await?;
        let signing = config.signing_key.map(|k| {
            SigningData::from_config(SigningConfig::new(k, config.signing_link_id, true, false))
        });
        let (tx, _) = broadcast::channel(SUBSCRIBER_CAPACITY);
        let initial_target = None;
        let (target, _) = watch::channel(initial_target);
        let (closed, _) = watch::channel(None);
        let inner = Arc::new(Inner {
            io,
            signing,
            send_seq: Mutex::new(0),
            peer_known: AtomicBool::new(!udpin),
            tx,
            target,
            last_heartbeat: std::sync::Mutex::new(None),
            closed,
            counters: Counters::default(),
            config,
        });
        let rx_task = tokio::spawn(receive_loop(inner.clone()));
        let hb_task = tokio::spawn(heartbeat_loop(inner.clone()));
        Ok(Link {
            inner,
            _tasks: Arc::new(Tasks(vec![rx_task, hb_task])),
        })
    }

    /// The configuration this link was opened with.
    pub fn config(&self) -> &LinkConfig {
        &self.inner.config
    }

    /// Our (system, component) ids.
    pub fn own_ids(&self) -> (u8, u8) {
        (
            self.inner.config.own_system,
            self.inner.config.own_component,
        )
    }

    /// The target if known (discovered from its HEARTBEAT).
    pub fn target(&self) -> Option<Target> {
        *self.inner.target.borrow()
    }

    /// When the target's last HEARTBEAT arrived.
    pub fn last_target_heartbeat(&self) -> Option<Instant> {
        self.inner.last_heartbeat.lock().ok().and_then(|g| *g)
    }

    /// Waits until the target autopilot's HEARTBEAT has been seen (the one named by
    /// `LinkConfig::target`, else the first autopilot component heard).
    pub async fn wait_for_target(&self, timeout: Duration) -> Result<Target, LinkError> {
        let mut rx = self.inner.target.subscribe();
        let mut closed = self.inner.closed.subscribe();
        let which = match self.inner.config.target {
            Some((s, c)) => format!(" from {s}:{c}"),
            None => String::new(),
        };
        let wait = async {
            tokio::select! {
                r = rx.wait_for(|t| t.is_some()) => match r {
                    Ok(t) => Ok((*t).expect("checked by wait_for")),
                    Err(_) => Err(LinkError::Closed("link dropped".into())),
                },
                r = closed.wait_for(|c| c.is_some()) => Err(LinkError::Closed(
                    r.ok().and_then(|c| c.clone()).unwrap_or_default(),
                )),
            }
        };
        match tokio::time::timeout(timeout, wait).await {
            Ok(r) => r,
            Err(_) => Err(LinkError::NoTarget { which, timeout }),
        }
    }

    /// Every message from the target system from now on (nothing before the target is known).
    pub fn subscribe(&self) -> broadcast::Receiver<Received> {
        self.inner.tx.subscribe()
    }

    /// Sends one message as MAVLink 2 (signed if a key is set) with our ids.
    pub async fn send(&self, msg: &MavMessage) -> Result<(), LinkError> {
        send_on(&self.inner, msg).await
    }

    /// Counters since the link opened.
    pub fn stats(&self) -> LinkStats {
        let c = &self.inner.counters;
        LinkStats {
            received: c.received.load(Ordering::Relaxed),
            foreign_dropped: c.foreign_dropped.load(Ordering::Relaxed),
            unsigned_dropped: c.unsigned_dropped.load(Ordering::Relaxed),
            bad_signature_dropped: c.bad_signature_dropped.load(Ordering::Relaxed),
            undecodable: c.undecodable.load(Ordering::Relaxed),
            sent: c.sent.load(Ordering::Relaxed),
        }
    }

    /// Whether a message addressed with these target fields is meant for us (ours or broadcast).
    pub fn is_for_us(&self, target_system: u8, target_component: u8) -> bool {
        let (s, c) = self.own_ids();
        (target_system == 0 || target_system == s)
            && (target_component == 0 || target_component == c)
    }

    /// Sends COMMAND_LONG to the target and waits for its COMMAND_ACK. On each timeout the
    /// command is resent with `confirmation` bumped, `retries` times at most; MAV_RESULT_IN_PROGRESS
    /// re-arms the wait without resending (bounded by the same budget). Returns the vehicle's
    /// MavResult, whatever it is: the caller decides what DENIED means for it.
    pub async fn command_long(
        &self,
        command: MavCmd,
        params: [f32; 7],
        timeout: Duration,
        retries: u32,
    ) -> Result<MavResult, LinkError> {
        let target = self.target().ok_or(LinkError::NoTarget {
            which: String::new(),
            timeout: Duration::ZERO,
        })?;
        let mut rx = self.subscribe();
        let mut attempts = 0u32;
        let mut waits = 0u32;
        let mut send_next = true;
        loop {
            if send_next {
                if attempts > retries {
                    return Err(LinkError::CommandTimeout {
                        command: format!("{command:?}"),
                        attempts,
                        timeout,
                    });
                }
                let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1: params[0],
                    param2: params[1],
                    param3: params[2],
                    param4: params[3],
                    param5: params[4],
                    param6: params[5],
                    param7: params[6],
                    command,
                    target_system: target.system,
                    target_component: target.component,
                    confirmation: attempts.min(255) as u8,
                });
                self.send(&msg).await?;
                attempts += 1;
            }
            waits += 1;
            if waits > 2 * (retries + 1) + 8 {
                return Err(LinkError::CommandTimeout {
                    command: format!("{command:?} (kept IN_PROGRESS)"),
                    attempts,
                    timeout,
                });
            }
            let deadline = tokio::time::Instant::now() + timeout;
            send_next = true;
            loop {
                let got = tokio::time::timeout_at(deadline, rx.recv()).await;
                match got {
                    Err(_) => break,
                    Ok(Err(broadcast::error::RecvError::Lagged(_))) => continue,
                    Ok(Err(broadcast::error::RecvError::Closed)) => {
                        return Err(LinkError::Closed("link dropped".into()))
                    }
                    Ok(Ok(m)) => {
                        let (h, msg) = &*m;
                        if h.system_id != u32::from(target.system) {
                            continue;
                        }
                        if let MavMessage::COMMAND_ACK(ack) = msg {
                            if ack.command != command
                                || !self.is_for_us(ack.target_system, ack.target_component)
                            {
                                continue;
                            }
                            if ack.result == MavResult::MAV_RESULT_IN_PROGRESS {
                                send_next = false;
                                break;
                            }
                            return Ok(ack.result);
                        }
                    }
                }
            }
        }
    }
}

async fn send_on(inner: &Inner, msg: &MavMessage) -> Result<(), LinkError> {
    if !inner.peer_known.load(Ordering::Acquire) {
        return Err(LinkError::NoPeer);
    }
    let mut seq = inner.send_seq.lock().await;
    let header = MavHeader {
        system_id: u32::from(inner.config.own_system),
        component_id: inner.config.own_component,
        sequence: *seq,
    };
    let mut raw = MAVLinkV2MessageRaw::new();
    match &inner.signing {
        Some(s) => {
            raw.serialize_message_for_signing(header, msg);
            s.sign_message(&mut raw);
        }
        None => raw.serialize_message(header, msg),
    }
    match &inner.io {
        Io::Udp { socket, dest, .. } => {
            let to = dest.lock().ok().and_then(|d| *d).ok_or(LinkError::NoPeer)?;
            socket
                .send_to(raw.raw_bytes(), to)
                .await
                .map_err(|e| LinkError::Send(format!("to {to}: {e}")))?;
        }
        Io::Stream(conn) => {
            let n = conn
                .send_raw(&MAVLinkMessageRaw::V2(raw))
                .await
                .map_err(|e| LinkError::Send(e.to_string()))?;
            if n == 0 {
                return Err(LinkError::NoPeer);
            }
        }
    }
    *seq = seq.wrapping_add(1);
    inner.counters.sent.fetch_add(1, Ordering::Relaxed);
    Ok(())
}

async fn heartbeat_loop(inner: Arc<Inner>) {
    let mut tick =
        tokio::time::interval(inner.config.heartbeat_period.max(Duration::from_millis(10)));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    loop {
        tick.tick().await;
        if inner.closed.borrow().is_some() {
            return;
        }
        // Before a peer is known on udpin there is no one to send to: skip, don't error.
        if inner.peer_known.load(Ordering::Acquire) {
            if let Err(e) = send_on(&inner, &hb).await {
                tracing::debug!("heartbeat not sent: {e}");
            }
        }
    }
}

/// Checks a frame against the signing policy; `Err(true)` = unsigned, `Err(false)` = bad signature.
fn signature_ok(signing: &SigningData, raw: &MAVLinkMessageRaw) -> Result<(), bool> {
    match raw {
        MAVLinkMessageRaw::V1(_) => Err(true),
        MAVLinkMessageRaw::V2(v2) => {
            if v2.incompatibility_flags() & ::mavlink::consts::v2::IFLAG_SIGNED == 0 {
                Err(true)
            } else if signing.verify_signature(v2) {
                Ok(())
            } else {
                Err(false)
            }
        }
    }
}

/// Opens the transport for a checked URL.
async fn open_io(url: &str) -> Result<Io, LinkError> {
    let err = |source: std::io::Error| LinkError::Connect {
        url: url.to_string(),
        source,
    };
    let (proto, addr) = url.split_once(':').unwrap_or(("", url));
    match proto {
        "udpin" | "udpout" => {
            let resolved = tokio::net::lookup_host(addr)
                .await
                .map_err(err)?
                .next()
                .ok_or_else(|| {
                    err(std::io::Error::new(
                        std::io::ErrorKind::AddrNotAvailable,
                        "host resolves to no address",
                    ))
                })?;
            if proto == "udpin" {
                let socket = tokio::net::UdpSocket::bind(resolved).await.map_err(err)?;
                Ok(Io::Udp {
                    socket,
                    dest: std::sync::Mutex::new(None),
                    listen: true,
                })
            } else {
                let local: std::net::SocketAddr = if resolved.is_ipv6() {
                    "[::]:0".parse().expect("literal")
                } else {
                    "0.0.0.0:0".parse().expect("literal")
                };
                let socket = tokio::net::UdpSocket::bind(local).await.map_err(err)?;
                Ok(Io::Udp {
                    socket,
                    dest: std::sync::Mutex::new(Some(resolved)),
                    listen: false,
                })
            }
        }
        _ => {
            let open = ::mavlink::connect_async::<MavMessage>(url);
            let mut conn = match tokio::time::timeout(CONNECT_TIMEOUT, open).await {
                Ok(Ok(c)) => c,
                Ok(Err(source)) => return Err(err(source)),
                Err(_) => {
                    return Err(err(std::io::Error::new(
                        std::io::ErrorKind::TimedOut,
                        format!("no connection within {CONNECT_TIMEOUT:?}"),
                    )))
                }
            };
            conn.set_protocol_version(MavlinkVersion::V2);
            conn.set_allow_recv_any_version(true);
            Ok(Io::Stream(Box::new(conn)))
        }
    }
}

/// What one frame turned out to be.
#[derive(PartialEq, Eq)]
enum Verdict {
    /// From the target (or, before one is known, any valid frame): a valid reply address.
    FromTarget,
    Other,
}

/// Checks, decodes, filters and publishes one frame.
/// `from`: the datagram's source on udpin, made the reply address (before anything is
/// published) when the frame is from the target.
fn handle_frame(
    inner: &Inner,
    raw: &MAVLinkMessageRaw,
    from: Option<std::net::SocketAddr>,
) -> Verdict {
    let learn = || {
        if let (Some(addr), Io::Udp { dest, .. }) = (from, &inner.io) {
            if let Ok(mut d) = dest.lock() {
                *d = Some(addr);
            }
            inner.peer_known.store(true, Ordering::Release);
        }
    };
    let c = &inner.counters;
    if let Some(s) = &inner.signing {
        match signature_ok(s, raw) {
            Ok(()) => {}
            Err(true) => {
                c.unsigned_dropped.fetch_add(1, Ordering::Relaxed);
                return Verdict::Other;
            }
            Err(false) => {
                c.bad_signature_dropped.fetch_add(1, Ordering::Relaxed);
                return Verdict::Other;
            }
        }
    }
    let msg = match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
        Ok(m) => m,
        Err(e) => {
            tracing::trace!("undecodable frame id {}: {e}", raw.message_id());
            c.undecodable.fetch_add(1, Ordering::Relaxed);
            return Verdict::Other;
        }
    };
    let header = MavHeader {
        system_id: raw.system_id(),
        component_id: raw.component_id(),
        sequence: raw.sequence(),
    };
    let current = *inner.target.borrow();
    let target = match current {
        Some(t) => t,
        None => {
            let MavMessage::HEARTBEAT(hb) = &msg else {
                c.foreign_dropped.fetch_add(1, Ordering::Relaxed);
                learn(); // a valid peer, the best address we have yet
                return Verdict::FromTarget;
            };
            let Ok(sys) = u8::try_from(header.system_id) else {
                c.foreign_dropped.fetch_add(1, Ordering::Relaxed);
                learn();
                return Verdict::FromTarget;
            };
            let wanted = match inner.config.target {
                Some((s, comp)) => s == sys && comp == header.component_id,
                None => is_autopilot_heartbeat(hb),
            };
            if !wanted {
                c.foreign_dropped.fetch_add(1, Ordering::Relaxed);
                learn();
                return Verdict::FromTarget;
            }
            learn();
            let t = Target {
                system: sys,
                component: header.component_id,
                autopilot: hb.autopilot,
                mav_type: hb.mavtype,
            };
            tracing::info!(
                "target autopilot {}:{} ({:?}, {:?})",
                t.system,
                t.component,
                t.autopilot,
                t.mav_type
            );
            inner.target.send_replace(Some(t));
            t
        }
    };
    if header.system_id != u32::from(target.system) {
        c.foreign_dropped.fetch_add(1, Ordering::Relaxed);
        return Verdict::Other;
    }
    learn();
    if header.component_id == target.component && matches!(msg, MavMessage::HEARTBEAT(_)) {
        if let Ok(mut g) = inner.last_heartbeat.lock() {
            *g = Some(Instant::now());
        }
    }
    c.received.fetch_add(1, Ordering::Relaxed);
    let _ = inner.tx.send(Arc::new((header, msg)));
    Verdict::FromTarget
}

async fn receive_loop(inner: Arc<Inner>) {
    match &inner.io {
        Io::Udp { socket, listen, .. } => {
            let mut buf = vec![0u8; 65_536];
            loop {
                let (n, from) = match socket.recv_from(&mut buf).await {
                    Ok(x) => x,
                    Err(e) => {
                        // ICMP "port unreachable" and the like surface here on some systems:
                        // not fatal for a datagram socket.
                        tracing::debug!("UDP receive error: {e}");
                        tokio::time::sleep(Duration::from_millis(10)).await;
                        continue;
                    }
                };
                let mut reader = ::mavlink::MavlinkReader::new(&buf[..n]);
                let from = listen.then_some(from);
                while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
                    handle_frame(&inner, &raw, from);
                }
            }
        }
        Io::Stream(conn) => loop {
            match conn.recv_raw().await {
                Ok(raw) => {
                    handle_frame(&inner, &raw, None);
                }
                Err(e) => {
                    tracing::warn!("MAVLink receive stopped: {e}");
                    inner.closed.send_replace(Some(e.to_string()));
                    return;
                }
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_are_checked() {
        assert_eq!(
            check_url("udpin:0.0.0.0:14550").unwrap(),
            ("udpin:0.0.0.0:14550".to_string(), true)
        );
        assert_eq!(
            check_url("udpout://127.0.0.1:14555").unwrap(),
            ("udpout:127.0.0.1:14555".to_string(), false)
        );
        assert!(check_url("tcpout:localhost:5760").is_ok());
        for bad in [
            "serial:/dev/ttyS0:57600",
            "udpin",
            "udp:1.2.3.4:5",
            "udpout:1.2.3.4",
            "udpout::5",
            "tcpout:h:0",
            "udpin:h:99999",
        ] {
            assert!(check_url(bad).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn targets_are_parsed() {
        assert_eq!(parse_target("1:1").unwrap(), (1, 1));
        assert_eq!(parse_target("42:190").unwrap(), (42, 190));
        for bad in ["1", "0:1", "1:0", "256:1", "a:b", ""] {
            assert!(parse_target(bad).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn signing_keys_raw_or_hex() {
        let dir = tempfile::tempdir().unwrap();
        let raw = dir.path().join("raw.key");
        std::fs::write(&raw, [7u8; 32]).unwrap();
        assert_eq!(read_signing_key(&raw).unwrap(), [7u8; 32]);
        let hex = dir.path().join("hex.key");
        std::fs::write(&hex, format!("{}\n", "0a".repeat(32))).unwrap();
        assert_eq!(read_signing_key(&hex).unwrap(), [10u8; 32]);
        let short = dir.path().join("short.key");
        std::fs::write(&short, [1u8; 31]).unwrap();
        let e = read_signing_key(&short).unwrap_err().to_string();
        assert!(e.contains("31 bytes"), "{e}");
        assert!(read_signing_key(&dir.path().join("missing")).is_err());
    }

    #[test]
    fn autopilot_heartbeats_are_recognised() {
        let mut hb = HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        };
        assert!(is_autopilot_heartbeat(&hb));
        hb.autopilot = MavAutopilot::MAV_AUTOPILOT_INVALID;
        assert!(!is_autopilot_heartbeat(&hb));
        hb.autopilot = MavAutopilot::MAV_AUTOPILOT_PX4;
        hb.mavtype = MavType::MAV_TYPE_GCS;
        assert!(!is_autopilot_heartbeat(&hb));
    }

    /// Two links on loopback: discovery, filtering, signing drops, stats, command_long.
    #[tokio::test]
    async fn loopback_pair_discovers_signs_and_acks() {
        // The "vehicle" listens; the companion sends to it.
        let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let port = sock.local_addr().unwrap().port();
        drop(sock);
        let key = [3u8; 32];
        let mut vcfg = LinkConfig::new(format!("udpin:127.0.0.1:{port}"));
        vcfg.own_system = 1;
        vcfg.own_component = 1;
        vcfg.target = Some((1, 191));
        vcfg.signing_key = Some(key);
        let vehicle = Link::connect(vcfg).await.unwrap();
        let mut ccfg = LinkConfig::new(format!("udpout:127.0.0.1:{port}"));
        ccfg.signing_key = Some(key);
        ccfg.heartbeat_period = Duration::from_millis(50);
        let companion = Link::connect(ccfg).await.unwrap();
        // The vehicle link sees the companion's heartbeats (signed) and learns it as target.
        let t = vehicle
            .wait_for_target(Duration::from_secs(5))
            .await
            .unwrap();
        assert_eq!((t.system, t.component), (1, 191));
        assert_eq!(t.mav_type, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
        // Vehicle heartbeats make the companion discover it (autopilot != INVALID).
        let vhb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        });
        vehicle.send(&vhb).await.unwrap();
        // Discovery of the vehicle, which is 1:1. The companion's own heartbeats are MAV_TYPE
        // ONBOARD_CONTROLLER so they never count as an autopilot.
        let ct = companion
            .wait_for_target(Duration::from_secs(5))
            .await
            .unwrap();
        assert_eq!((ct.system, ct.component), (1, 1));
        assert_eq!(ct.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);

        // An unsigned injector sending to the vehicle's port is dropped and counted.
        let inj = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(
            MavHeader {
                system_id: 1,
                component_id: 191,
                sequence: 0,
            },
            &vhb,
        );
        for _ in 0..5 {
            inj.send_to(raw.raw_bytes(), ("127.0.0.1", port)).unwrap();
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        assert!(
            vehicle.stats().unsigned_dropped >= 5,
            "{:?}",
            vehicle.stats()
        );

        // command_long: the vehicle answers the second attempt only (first one "lost").
        let v2 = vehicle.clone();
        let mut vrx = v2.subscribe();
        let responder = tokio::spawn(async move {
            let mut confirmations = vec![];
            loop {
                let m = vrx.recv().await.unwrap();
                if let MavMessage::COMMAND_LONG(c) = &m.1 {
                    confirmations.push(c.confirmation);
                    if c.confirmation >= 1 {
                        let ack = MavMessage::COMMAND_ACK(
                            ::mavlink::dialects::common::COMMAND_ACK_DATA {
                                command: c.command,
                                result: MavResult::MAV_RESULT_ACCEPTED,
                                progress: 0,
                                result_param2: 0,
                                target_system: 1,
                                target_component: 191,
                            },
                        );
                        v2.send(&ack).await.unwrap();
                        return confirmations;
                    }
                }
            }
        });
        // The injector's datagrams must not have moved the vehicle's udpin reply address
        // (rust-mavlink's own udpin would now answer the injector): the ACK reaches us at once.
        let r = companion
            .command_long(
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                Duration::from_millis(300),
                3,
            )
            .await
            .unwrap();
        assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(responder.await.unwrap(), vec![0, 1]);
        let s = companion.stats();
        assert!(s.sent >= 3 && s.received >= 2, "{s:?}");
        assert_eq!(s.unsigned_dropped + s.bad_signature_dropped, 0, "{s:?}");
    }

    /// tcpout through rust-mavlink: a TCP "vehicle" sending a MAVLink 1 HEARTBEAT is discovered
    /// (MAVLink 1 accepted in), and what we send arrives as MAVLink 2.
    #[tokio::test]
    async fn tcpout_discovers_and_sends_v2() {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let server = tokio::spawn(async move {
            let (mut sock, _) = listener.accept().await.unwrap();
            let mut raw = ::mavlink::MAVLinkV1MessageRaw::new();
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_STANDBY,
                mavlink_version: 3,
            });
            raw.serialize_message(
                MavHeader {
                    system_id: 7,
                    component_id: 1,
                    sequence: 0,
                },
                &hb,
            );
            sock.write_all(raw.raw_bytes()).await.unwrap();
            let mut buf = [0u8; 64];
            sock.read_exact(&mut buf[..1]).await.unwrap();
            buf[0]
        });
        let mut cfg = LinkConfig::new(format!("tcpout:127.0.0.1:{port}"));
        cfg.heartbeat_period = Duration::from_millis(20);
        let link = Link::connect(cfg).await.unwrap();
        let t = link.wait_for_target(Duration::from_secs(5)).await.unwrap();
        assert_eq!(
            (t.system, t.component, t.autopilot),
            (7, 1, MavAutopilot::MAV_AUTOPILOT_PX4)
        );
        assert_eq!(server.await.unwrap(), 0xFD, "MAVLink 2 magic");
    }

    #[tokio::test]
    async fn udpin_sends_nothing_before_a_peer() {
        let link = Link::connect(LinkConfig::new("udpin:127.0.0.1:0"))
            .await
            .unwrap();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        assert!(matches!(link.send(&hb).await, Err(LinkError::NoPeer)));
        assert_eq!(link.stats().sent, 0);
    }
}
