//! The wire under a [`super::Link`]: the socket (own UDP, or rust-mavlink's TCP), signing
//! and sequence numbers on the way out, and on the way in the checks of each frame (signature,
//! decoding, target filter, reply address) before it is published to the subscribers.

use super::{is_autopilot_heartbeat, LinkConfig, LinkError, Received, Target, CONNECT_TIMEOUT};
use crate::mavlink::boot_clock::BootClock;
use ::mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavModeFlag, MavState, MavType, HEARTBEAT_DATA,
};
use ::mavlink::{
    AsyncConnectable, AsyncConnection, AsyncMavConnection, MAVLinkMessageRaw, MAVLinkV2MessageRaw,
    MavHeader, MavlinkVersion, Message, SigningData,
};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, watch, Mutex};

/// Longest a write on a stream (TCP) may block before the message counts as not sent.
const STREAM_SEND_TIMEOUT: Duration = Duration::from_secs(2);

/// What the link received, dropped and sent (read out by [`super::Link::stats`]).
#[derive(Default)]
pub(super) struct Counters {
    pub(super) received: AtomicU64,
    pub(super) foreign_dropped: AtomicU64,
    pub(super) unsigned_dropped: AtomicU64,
    pub(super) bad_signature_dropped: AtomicU64,
    pub(super) undecodable: AtomicU64,
    pub(super) sent: AtomicU64,
}

/// The byte transport under the link.
pub(super) enum Io {
    Udp {
        socket: tokio::net::UdpSocket,
        /// Where to send: fixed for udpout, learned for udpin.
        dest: std::sync::Mutex<Option<std::net::SocketAddr>>,
        listen: bool,
    },
    Stream(Box<AsyncConnection<MavMessage>>),
}

/// What the link's handle and its tasks share.
pub(super) struct Inner {
    pub(super) io: Io,
    pub(super) config: LinkConfig,
    pub(super) signing: Option<SigningData>,
    /// Serialises (sequence number, write) so sequence numbers follow write order.
    pub(super) send_seq: Mutex<u8>,
    pub(super) peer_known: AtomicBool,
    pub(super) tx: broadcast::Sender<Received>,
    pub(super) target: watch::Sender<Option<Target>>,
    pub(super) last_heartbeat: std::sync::Mutex<Option<Instant>>,
    /// The target's boot clock, from its GLOBAL_POSITION_INT time_boot_ms at arrival.
    pub(super) boot_clock: std::sync::Mutex<BootClock>,
    pub(super) closed: watch::Sender<Option<String>>,
    pub(super) counters: Counters,
}

pub(super) async fn send_on(inner: &Inner, msg: &MavMessage) -> Result<(), LinkError> {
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
            // A stream whose peer stopped reading fills up and blocks the write: bounded.
            let n = tokio::time::timeout(
                STREAM_SEND_TIMEOUT,
                conn.send_raw(&MAVLinkMessageRaw::V2(raw)),
            )
            .await
            .map_err(|_| {
                LinkError::Send(format!("stream write blocked for {STREAM_SEND_TIMEOUT:?}"))
            })?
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

pub(super) async fn heartbeat_loop(inner: Arc<Inner>) {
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
pub(super) async fn open_io(url: &str) -> Result<Io, LinkError> {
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
        "tcpout" => {
            // Our own connect, so that the socket gets TCP_NODELAY: a window of small items
            // must not wait for the vehicle's delayed ACK (Nagle).
            let open = async {
                let s = tokio::net::TcpStream::connect(addr).await?;
                s.set_nodelay(true)?;
                let std = s.into_std()?;
                ::mavlink::TcpConfig::from_stream(std)?
                    .connect_async::<MavMessage>()
                    .await
            };
            stream_within_timeout(open, err).await
        }
        _ => {
            let open = ::mavlink::connect_async::<MavMessage>(url);
            stream_within_timeout(open, err).await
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
    if header.component_id == target.component {
        if let MavMessage::GLOBAL_POSITION_INT(g) = &msg {
            if let Ok(mut c) = inner.boot_clock.lock() {
                c.observe(Instant::now(), g.time_boot_ms);
            }
        }
    }
    c.received.fetch_add(1, Ordering::Relaxed);
    let _ = inner.tx.send(Arc::new((header, msg)));
    Verdict::FromTarget
}

/// Every CRC-valid frame in one UDP datagram, in order (framing and CRC are rust-mavlink's).
/// Garbage between frames is skipped. A false start (a stray magic byte whose claimed length
/// runs past the datagram's end) makes rust-mavlink's reader wait for bytes that never come;
/// decoding then resumes one byte past that start, so a valid frame after it is still found.
/// Bounded: every restart moves past a marker in the datagram's last frame length.
pub fn frames_in_datagram(buf: &[u8]) -> Vec<MAVLinkMessageRaw> {
    let mut out = Vec::new();
    let mut pos = 0;
    while pos < buf.len() {
        let rest = &buf[pos..];
        let mut reader = ::mavlink::MavlinkReader::new(rest);
        // End of the last frame decoded in `rest`.
        let mut end = 0;
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            let bytes = match &raw {
                MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
                MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
            };
            if let Some(at) = rest[end..]
                .windows(bytes.len().max(1))
                .position(|w| w == bytes)
            {
                end += at + bytes.len();
            }
            out.push(raw);
        }
        // The reader stopped at the end of the datagram, possibly inside a false start within
        // the last frame length: resume one byte past the first marker there.
        let tail = end.max(rest.len().saturating_sub(::mavlink::consts::MAX_FRAME_SIZE));
        let marker = rest[tail..]
            .iter()
            .position(|&b| b == ::mavlink::MAV_STX || b == ::mavlink::MAV_STX_V2);
        match marker {
            Some(p) => pos += tail + p + 1,
            None => break,
        }
    }
    out
}

pub(super) async fn receive_loop(inner: Arc<Inner>) {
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
                let from = listen.then_some(from);
                for raw in frames_in_datagram(&buf[..n]) {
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

/// Waits at most CONNECT_TIMEOUT for a stream connection (TCP, serial...) and sets it to
/// speak MAVLink 2 while accepting either version.
async fn stream_within_timeout(
    open: impl std::future::Future<Output = std::io::Result<AsyncConnection<MavMessage>>>,
    err: impl Fn(std::io::Error) -> LinkError,
) -> Result<Io, LinkError> {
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
