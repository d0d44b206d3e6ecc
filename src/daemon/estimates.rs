//! Link estimates: FSO visibility, RF reference SNR and the relay's queue, from NAMED_VALUE_FLOAT
//! (any component of the vehicle's own system; with signing on, the transport has already
//! dropped every unsigned frame) or from JSON lines on a local UDP port (127.0.0.1 unless the
//! user names another address).
//!
//! Every value is range-checked before it reaches the planner: a modem daemon that sends
//! garbage gets a clear rejection in the log, never a panic or a plan built on NaN. Accepted
//! values live in an `EstimateStore` and expire after `estimates.max_age_s`: an expired
//! value is dropped (logged) and the mission's own value applies again.

use ::mavlink::dialects::common::MavMessage;
use ::mavlink::MavHeader;
use serde::Serialize;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::time::{Duration, Instant};

/// Which quantity an estimate measures. The MAVLink names are the wire names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum EstimateKind {
    /// `FSO_VIS`: visibility V, km (the Kim model's input).
    FsoVisibilityKm,
    /// `RF_SNR`: reference received SNR gamma with the UAV above D, dB.
    RfSnrDb,
    /// `BUF_BITS`: the relay's queue Q, bits.
    BufferBits,
}

impl EstimateKind {
    /// The wire name (NAMED_VALUE_FLOAT.name, JSON key).
    pub fn wire_name(self) -> &'static str {
        match self {
            EstimateKind::FsoVisibilityKm => "FSO_VIS",
            EstimateKind::RfSnrDb => "RF_SNR",
            EstimateKind::BufferBits => "BUF_BITS",
        }
    }

    /// The kind for a wire name, if it is one of ours.
    pub fn from_wire_name(name: &str) -> Option<EstimateKind> {
        match name.trim_end_matches('\0').trim() {
            "FSO_VIS" => Some(EstimateKind::FsoVisibilityKm),
            "RF_SNR" => Some(EstimateKind::RfSnrDb),
            "BUF_BITS" => Some(EstimateKind::BufferBits),
            _ => None,
        }
    }

    /// Allowed range (inclusive); the same ranges as the mission file's fields.
    pub fn allowed(self, buffer_size_bits: f64) -> (f64, f64) {
        match self {
            EstimateKind::FsoVisibilityKm => (0.01, 100.0),
            EstimateKind::RfSnrDb => (-30.0, 80.0),
            EstimateKind::BufferBits => (
                0.0,
                if buffer_size_bits.is_finite() {
                    buffer_size_bits
                } else {
                    1e18
                },
            ),
        }
    }
}

/// Where an estimate came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "via", rename_all = "snake_case")]
pub enum EstimateSource {
    Mavlink { system: u8, component: u8 },
    Udp,
}

/// One accepted estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub kind: EstimateKind,
    pub value: f64,
    pub source: EstimateSource,
}

/// Why an estimate was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimateError {
    #[error("estimate {name} = {value} is out of range: allowed [{lo}, {hi}]")]
    OutOfRange {
        name: &'static str,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error("estimate line is not valid JSON: {0}")]
    Json(String),
    #[error("estimate line: {0}")]
    Shape(String),
    #[error(
        "NAMED_VALUE_FLOAT {name} from system {system} ignored: estimates are taken from the \
         vehicle's system {vehicle} only"
    )]
    ForeignSystem {
        name: String,
        system: u32,
        vehicle: u8,
    },
}

/// Checks a value against its kind's range.
pub fn check(
    kind: EstimateKind,
    value: f64,
    source: EstimateSource,
    buffer_size_bits: f64,
) -> Result<Estimate, EstimateError> {
    let (lo, hi) = kind.allowed(buffer_size_bits);
    if !(value.is_finite() && value >= lo && value <= hi) {
        return Err(EstimateError::OutOfRange {
            name: kind.wire_name(),
            value,
            lo,
            hi,
        });
    }
    Ok(Estimate {
        kind,
        value,
        source,
    })
}

/// A NAMED_VALUE_FLOAT from the vehicle's system: `Ok(None)` when the name is not ours.
pub(crate) fn from_named_value(
    name: &str,
    value: f32,
    system: u8,
    component: u8,
    buffer_size_bits: f64,
) -> Result<Option<Estimate>, EstimateError> {
    match EstimateKind::from_wire_name(name) {
        None => Ok(None),
        Some(kind) => check(
            kind,
            value as f64,
            EstimateSource::Mavlink { system, component },
            buffer_size_bits,
        )
        .map(Some),
    }
}

/// A received MAVLink message as an estimate: `Ok(None)` when it is not a NAMED_VALUE_FLOAT of
/// ours; an error when it is one of ours from any system but the vehicle's (`vehicle_system`),
/// or out of range. Signing is the transport's: with a key set, unsigned and badly signed
/// frames never reach here.
pub fn from_received(
    header: &MavHeader,
    msg: &MavMessage,
    vehicle_system: u8,
    buffer_size_bits: f64,
) -> Result<Option<Estimate>, EstimateError> {
    let MavMessage::NAMED_VALUE_FLOAT(n) = msg else {
        return Ok(None);
    };
    let name = n.name.to_str().unwrap_or("").trim().to_string();
    if EstimateKind::from_wire_name(&name).is_none() {
        return Ok(None);
    }
    if header.system_id != u32::from(vehicle_system) {
        return Err(EstimateError::ForeignSystem {
            name,
            system: header.system_id,
            vehicle: vehicle_system,
        });
    }
    from_named_value(
        &name,
        n.value,
        vehicle_system,
        header.component_id,
        buffer_size_bits,
    )
}

/// Parses one JSON line from a modem daemon. Two shapes are accepted:
/// `{"name": "FSO_VIS", "value": 0.2}` and `{"FSO_VIS": 0.2, "RF_SNR": 4.5}`.
/// Any unknown key rejects the whole line (a typo must not pass silently).
pub fn parse_json_line(line: &str, buffer_size_bits: f64) -> Result<Vec<Estimate>, EstimateError> {
    let v: serde_json::Value =
        serde_json::from_str(line).map_err(|e| EstimateError::Json(e.to_string()))?;
    let obj = v
        .as_object()
        .ok_or_else(|| EstimateError::Shape("expected a JSON object".into()))?;
    let num = |key: &str, x: &serde_json::Value| {
        x.as_f64()
            .ok_or_else(|| EstimateError::Shape(format!("{key} must be a number")))
    };
    let unknown = |key: &str| {
        EstimateError::Shape(format!(
            "unknown key {key:?}: allowed FSO_VIS, RF_SNR, BUF_BITS (or name/value)"
        ))
    };
    if obj.contains_key("name") {
        if obj.len() != 2 || !obj.contains_key("value") {
            return Err(EstimateError::Shape(
                "a {\"name\", \"value\"} line must have exactly those two keys".into(),
            ));
        }
        let name = obj["name"]
            .as_str()
            .ok_or_else(|| EstimateError::Shape("name must be a string".into()))?;
        let kind = EstimateKind::from_wire_name(name).ok_or_else(|| unknown(name))?;
        let value = num("value", &obj["value"])?;
        return Ok(vec![check(
            kind,
            value,
            EstimateSource::Udp,
            buffer_size_bits,
        )?]);
    }
    if obj.is_empty() {
        return Err(EstimateError::Shape("empty object".into()));
    }
    let mut out = Vec::with_capacity(obj.len());
    for (key, x) in obj {
        let kind = EstimateKind::from_wire_name(key).ok_or_else(|| unknown(key))?;
        out.push(check(
            kind,
            num(key, x)?,
            EstimateSource::Udp,
            buffer_size_bits,
        )?);
    }
    Ok(out)
}

/// Parses an `--estimates` source: `udp:PORT` (binds 127.0.0.1), or `udp:ADDR:PORT` with an
/// explicit IP address (`udp:[::1]:PORT` for IPv6). Binding anything but loopback is the
/// user's explicit choice; [`is_exposed`] tells the caller to warn about it.
pub fn parse_source(spec: &str) -> Result<SocketAddr, String> {
    let rest = spec.strip_prefix("udp:").ok_or_else(|| {
        format!("--estimates {spec:?}: expected udp:PORT or udp:ADDR:PORT (e.g. udp:14600)")
    })?;
    if let Ok(port) = rest.parse::<u16>() {
        if port == 0 {
            return Err(format!(
                "--estimates {spec:?}: port 0 is out of range: allowed 1..=65535"
            ));
        }
        return Ok(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port));
    }
    let addr = rest.parse::<SocketAddr>().map_err(|e| {
        format!(
            "--estimates {spec:?}: {e} (expected udp:PORT or udp:ADDR:PORT with an IP address, \
             e.g. udp:14600 or udp:127.0.0.1:14600)"
        )
    })?;
    if addr.port() == 0 {
        return Err(format!(
            "--estimates {spec:?}: port 0 is out of range: allowed 1..=65535"
        ));
    }
    Ok(addr)
}

/// True when an estimates socket bound to `addr` takes datagrams from other hosts: the
/// estimates are unauthenticated, so anyone who can reach it can trigger re-plans.
pub fn is_exposed(addr: &SocketAddr) -> bool {
    !addr.ip().is_loopback()
}

/// An estimate that reached its maximum age and was dropped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Expired {
    pub kind: EstimateKind,
    pub value: f64,
    pub age: Duration,
}

/// The latest accepted value of each estimate, each with the time it arrived. A value is used
/// while it is younger than `max_age`; after that it is gone and the mission's own value (the
/// caller's fallback) applies again.
#[derive(Debug, Clone)]
pub(crate) struct EstimateStore {
    max_age: Duration,
    latest: [Option<(f64, Instant)>; 3],
}

fn slot(kind: EstimateKind) -> usize {
    match kind {
        EstimateKind::FsoVisibilityKm => 0,
        EstimateKind::RfSnrDb => 1,
        EstimateKind::BufferBits => 2,
    }
}

const KINDS: [EstimateKind; 3] = [
    EstimateKind::FsoVisibilityKm,
    EstimateKind::RfSnrDb,
    EstimateKind::BufferBits,
];

impl EstimateStore {
    /// A store whose values live `max_age` (the mission's `estimates.max_age_s`).
    pub fn new(max_age: Duration) -> Self {
        EstimateStore {
            max_age,
            latest: [None; 3],
        }
    }

    /// A store for a mission: `estimates.max_age_s`.
    pub(crate) fn for_mission(m: &crate::config::Mission) -> Self {
        Self::new(Duration::from_secs_f64(m.estimates.max_age_s))
    }

    #[cfg(test)]
    pub fn max_age(&self) -> Duration {
        self.max_age
    }

    /// Records an accepted estimate, received at `at`.
    pub fn accept(&mut self, e: &Estimate, at: Instant) {
        self.latest[slot(e.kind)] = Some((e.value, at));
    }

    #[cfg(test)]
    /// The value of `kind` if one arrived less than `max_age` before `now`.
    pub fn fresh(&self, kind: EstimateKind, now: Instant) -> Option<f64> {
        let (v, at) = self.latest[slot(kind)]?;
        (now.saturating_duration_since(at) < self.max_age).then_some(v)
    }

    #[cfg(test)]
    /// The fresh value of `kind`, else `fallback` (the mission's value, or the plan's).
    pub fn value_or(&self, kind: EstimateKind, now: Instant, fallback: f64) -> f64 {
        self.fresh(kind, now).unwrap_or(fallback)
    }

    /// Drops every value `max_age` old or older at `now` and returns them (each once), for
    /// the caller to log and to put the mission's value back.
    pub fn expire(&mut self, now: Instant) -> Vec<Expired> {
        let mut out = Vec::new();
        for kind in KINDS {
            let s = &mut self.latest[slot(kind)];
            if let Some((value, at)) = *s {
                let age = now.saturating_duration_since(at);
                if age >= self.max_age {
                    *s = None;
                    out.push(Expired { kind, value, age });
                }
            }
        }
        out
    }

    /// [`expire`](Self::expire), logging each dropped value with the mission value that
    /// applies again (`mission_value(kind)`).
    pub(crate) fn expire_and_log(
        &mut self,
        now: Instant,
        mission_value: impl Fn(EstimateKind) -> f64,
    ) -> Vec<Expired> {
        let out = self.expire(now);
        for x in &out {
            tracing::info!(
                name = x.kind.wire_name(),
                value = x.value,
                age_s = x.age.as_secs_f64(),
                max_age_s = self.max_age.as_secs_f64(),
                fallback = mission_value(x.kind),
                "estimate expired: the mission's value applies again"
            );
        }
        out
    }
}

/// The mission's own value of each estimate (what applies when none is fresh). The queue has
/// no mission value in flight: the plan's own queue at the current slot is the caller's.
pub(crate) fn mission_value(m: &crate::config::Mission, kind: EstimateKind) -> f64 {
    match kind {
        EstimateKind::FsoVisibilityKm => m.fso.visibility_km,
        EstimateKind::RfSnrDb => m.rf.reference_snr_db,
        EstimateKind::BufferBits => m.buffer.initial_bits,
    }
}

/// Receives JSON-line estimates on a UDP socket and forwards the accepted ones. Ends when the
/// receiver is dropped. Datagrams may carry several lines; each is judged on its own.
pub(crate) async fn udp_listener(
    socket: tokio::net::UdpSocket,
    buffer_size_bits: f64,
    tx: tokio::sync::mpsc::Sender<Estimate>,
) {
    let mut buf = vec![0u8; 65_536];
    loop {
        let (n, from) = tokio::select! {
            r = socket.recv_from(&mut buf) => match r {
                Ok(x) => x,
                Err(e) => {
                    tracing::warn!(error = %e, "estimates socket receive failed");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                    continue;
                }
            },
            _ = tx.closed() => return,
        };
        let text = String::from_utf8_lossy(&buf[..n]);
        for line in text.lines().map(str::trim).filter(|l| !l.is_empty()) {
            match parse_json_line(line, buffer_size_bits) {
                Ok(list) => {
                    for e in list {
                        if tx.send(e).await.is_err() {
                            return;
                        }
                    }
                }
                Err(e) => tracing::warn!(%from, error = %e, "estimate line rejected"),
            }
        }
    }
}

#[cfg(test)]
mod tests;
