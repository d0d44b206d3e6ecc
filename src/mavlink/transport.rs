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

mod io;

use super::boot_clock::BootClock;
use ::mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavResult, MavType, COMMAND_LONG_DATA, HEARTBEAT_DATA,
};
use ::mavlink::{MavHeader, SigningConfig, SigningData};
pub use io::frames_in_datagram;
use io::{heartbeat_loop, open_io, receive_loop, send_on, Counters, Inner};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use thiserror::Error;
use tokio::sync::{broadcast, watch, Mutex};
use tokio::task::JoinHandle;

/// MAV_COMP_ID_ONBOARD_COMPUTER.
pub(crate) const ONBOARD_COMPUTER_COMPONENT: u8 = 191;
/// Capacity of the broadcast channel behind [`Link::subscribe`]; a subscriber that falls this
/// far behind sees `Lagged` and skips ahead.
const SUBSCRIBER_CAPACITY: usize = 8192;
/// How long `tcpout:` may take to connect.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// A received message with its header, shared between subscribers.
pub(crate) type Received = Arc<(MavHeader, MavMessage)>;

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
    pub(crate) signing_link_id: u8,
    /// Our system id. Default 1: the companion-computer convention is the vehicle's system id
    /// (1 on a stock vehicle) with component 191; never the autopilot's own component 1.
    pub own_system: u8,
    /// Our component id (default 191, MAV_COMP_ID_ONBOARD_COMPUTER).
    pub(crate) own_component: u8,
    /// HEARTBEAT period (default 1 s).
    pub(crate) heartbeat_period: Duration,
}

impl LinkConfig {
    /// A link to `url` with the default ids, heartbeat period and no signing.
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
    pub(crate) mav_type: MavType,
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
    pub(crate) bad_signature_dropped: u64,
    /// CRC-valid frames whose payload did not decode (unknown enum value, unknown id).
    pub(crate) undecodable: u64,
    /// Frames handed to the socket.
    pub sent: u64,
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

/// The next message on `rx` before `end`, or `None` once `end` passes; a receiver that lagged
/// skips ahead, a closed link is [`LinkError::Closed`].
pub(crate) async fn recv_before(
    rx: &mut broadcast::Receiver<Received>,
    end: tokio::time::Instant,
) -> Result<Option<Received>, LinkError> {
    loop {
        match tokio::time::timeout_at(end, rx.recv()).await {
            Err(_) => return Ok(None),
            Ok(Err(broadcast::error::RecvError::Lagged(_))) => continue,
            Ok(Err(broadcast::error::RecvError::Closed)) => {
                return Err(LinkError::Closed("link dropped".into()))
            }
            Ok(Ok(r)) => return Ok(Some(r)),
        }
    }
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
            boot_clock: std::sync::Mutex::new(BootClock::new()),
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
    pub(crate) fn own_ids(&self) -> (u8, u8) {
        (
            self.inner.config.own_system,
            self.inner.config.own_component,
        )
    }

    /// The target if known (discovered from its HEARTBEAT).
    pub fn target(&self) -> Option<Target> {
        *self.inner.target.borrow()
    }

    /// The target's boot clock (its GLOBAL_POSITION_INT time_boot_ms against their arrival,
    /// see [`BootClock`]) at `at`: (seconds, rate against the wall, reboot generation);
    /// `None` before the first GLOBAL_POSITION_INT.
    pub(crate) fn target_boot_clock(&self, at: Instant) -> Option<(f64, f64, u64)> {
        let c = self.inner.boot_clock.lock().ok()?;
        Some((c.read(at)?, c.rate()?, c.generation()))
    }

    /// When the target's last HEARTBEAT arrived.
    pub(crate) fn last_target_heartbeat(&self) -> Option<Instant> {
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
    pub(crate) fn subscribe(&self) -> broadcast::Receiver<Received> {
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
    pub(crate) fn is_for_us(&self, target_system: u8, target_component: u8) -> bool {
        let (s, c) = self.own_ids();
        (target_system == 0 || target_system == s)
            && (target_component == 0 || target_component == c)
    }

    /// Sends COMMAND_LONG to the target and waits for its COMMAND_ACK. On each timeout the
    /// command is resent with `confirmation` bumped, `retries` times at most; MAV_RESULT_IN_PROGRESS
    /// re-arms the wait without resending (bounded by the same budget). Returns the vehicle's
    /// MavResult, whatever it is: the caller decides what DENIED means for it.
    pub(crate) async fn command_long(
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
            while let Some(m) = recv_before(&mut rx, deadline).await? {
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

#[cfg(test)]
mod tests;
