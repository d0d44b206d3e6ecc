//! Link estimates: FSO visibility, RF reference SNR and the relay's queue, from NAMED_VALUE_FLOAT
//! (any component of the vehicle's own system; with signing on, the transport has already
//! dropped every unsigned frame) or from JSON lines on a local UDP port (127.0.0.1 unless the
//! user names another address).
//!
//! Every value is range-checked before it reaches the planner: a modem daemon that sends
//! garbage gets a clear rejection in the log, never a panic or a plan built on NaN. Accepted
//! values live in an [`EstimateStore`] and expire after `estimates.max_age_s`: an expired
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
pub fn from_named_value(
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
pub struct Expired {
    pub kind: EstimateKind,
    pub value: f64,
    pub age: Duration,
}

/// The latest accepted value of each estimate, each with the time it arrived. A value is used
/// while it is younger than `max_age`; after that it is gone and the mission's own value (the
/// caller's fallback) applies again.
#[derive(Debug, Clone)]
pub struct EstimateStore {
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
    pub fn for_mission(m: &crate::config::Mission) -> Self {
        Self::new(Duration::from_secs_f64(m.estimates.max_age_s))
    }

    pub fn max_age(&self) -> Duration {
        self.max_age
    }

    /// Records an accepted estimate, received at `at`.
    pub fn accept(&mut self, e: &Estimate, at: Instant) {
        self.latest[slot(e.kind)] = Some((e.value, at));
    }

    /// The value of `kind` if one arrived less than `max_age` before `now`.
    pub fn fresh(&self, kind: EstimateKind, now: Instant) -> Option<f64> {
        let (v, at) = self.latest[slot(kind)]?;
        (now.saturating_duration_since(at) < self.max_age).then_some(v)
    }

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
    pub fn expire_and_log(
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
pub fn mission_value(m: &crate::config::Mission, kind: EstimateKind) -> f64 {
    match kind {
        EstimateKind::FsoVisibilityKm => m.fso.visibility_km,
        EstimateKind::RfSnrDb => m.rf.reference_snr_db,
        EstimateKind::BufferBits => m.buffer.initial_bits,
    }
}

/// Receives JSON-line estimates on a UDP socket and forwards the accepted ones. Ends when the
/// receiver is dropped. Datagrams may carry several lines; each is judged on its own.
pub async fn udp_listener(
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
mod tests {
    use super::*;

    #[test]
    fn named_values_map_to_kinds_and_ignore_others() {
        let e = from_named_value("FSO_VIS", 0.2, 1, 42, 1e9)
            .unwrap()
            .unwrap();
        assert_eq!(e.kind, EstimateKind::FsoVisibilityKm);
        assert!((e.value - 0.2).abs() < 1e-6);
        assert_eq!(
            e.source,
            EstimateSource::Mavlink {
                system: 1,
                component: 42
            }
        );
        assert!(from_named_value("BATT_V", 12.0, 1, 1, 1e9)
            .unwrap()
            .is_none());
        assert!(matches!(
            from_named_value("RF_SNR", f32::NAN, 1, 1, 1e9),
            Err(EstimateError::OutOfRange { .. })
        ));
        assert!(from_named_value("BUF_BITS", 2e9, 1, 1, 1e9).is_err());
    }

    #[test]
    fn json_lines_both_shapes_and_strict_keys() {
        let v = parse_json_line(r#"{"name":"FSO_VIS","value":0.2}"#, 1e9).unwrap();
        assert_eq!(v.len(), 1);
        assert_eq!(v[0].kind, EstimateKind::FsoVisibilityKm);
        let v = parse_json_line(r#"{"RF_SNR": 3.5, "BUF_BITS": 1e6}"#, 1e9).unwrap();
        assert_eq!(v.len(), 2);
        let e = parse_json_line(r#"{"FSO_VSI": 0.2}"#, 1e9).unwrap_err();
        assert!(e.to_string().contains("FSO_VSI"), "{e}");
        let e = parse_json_line(r#"{"FSO_VIS": 0.0}"#, 1e9).unwrap_err();
        assert!(e.to_string().contains("[0.01, 100]"), "{e}");
        assert!(parse_json_line("not json", 1e9).is_err());
        assert!(parse_json_line("[1,2]", 1e9).is_err());
        assert!(parse_json_line(r#"{"FSO_VIS": "0.2"}"#, 1e9).is_err());
        assert!(parse_json_line(r#"{"name":"FSO_VIS","value":1,"x":2}"#, 1e9).is_err());
    }

    #[test]
    fn source_spec() {
        assert_eq!(
            parse_source("udp:127.0.0.1:14600").unwrap(),
            "127.0.0.1:14600".parse::<SocketAddr>().unwrap()
        );
        assert!(parse_source("tcp:127.0.0.1:1").is_err());
        assert!(parse_source("udp:localhost").is_err());
        assert!(parse_source("udp:0").is_err());
        assert!(parse_source("udp:127.0.0.1:0").is_err());
        assert!(parse_source("udp:65536").is_err());
    }

    #[test]
    fn a_bare_port_binds_loopback_and_only_an_explicit_address_is_exposed() {
        let a = parse_source("udp:14600").unwrap();
        assert_eq!(a, "127.0.0.1:14600".parse::<SocketAddr>().unwrap());
        assert!(!is_exposed(&a));
        assert!(!is_exposed(&parse_source("udp:[::1]:14600").unwrap()));
        let any = parse_source("udp:0.0.0.0:14600").unwrap();
        assert!(is_exposed(&any));
        assert!(is_exposed(&parse_source("udp:192.168.1.5:14600").unwrap()));
        assert!(is_exposed(&parse_source("udp:[::]:14600").unwrap()));
    }

    fn nvf(sys: u32, comp: u8, name: &str, value: f32) -> (MavHeader, MavMessage) {
        let mut n = ::mavlink::dialects::common::NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: 0,
            value,
            ..Default::default()
        };
        n.name = name.into();
        (
            MavHeader {
                system_id: sys,
                component_id: comp,
                sequence: 0,
            },
            MavMessage::NAMED_VALUE_FLOAT(n),
        )
    }

    #[test]
    fn named_values_only_from_the_vehicles_system() {
        let (h, m) = nvf(1, 42, "FSO_VIS", 0.3);
        let e = from_received(&h, &m, 1, 1e9).unwrap().unwrap();
        assert_eq!(
            e.source,
            EstimateSource::Mavlink {
                system: 1,
                component: 42
            }
        );
        // A GCS (255) or another vehicle (2) on the same router: refused, named.
        for sys in [2, 255] {
            let (h, m) = nvf(sys, 1, "BUF_BITS", 1e6);
            let err = from_received(&h, &m, 1, 1e9).unwrap_err();
            assert!(
                matches!(err, EstimateError::ForeignSystem { system, vehicle: 1, .. } if system == sys),
                "{err}"
            );
            assert!(err.to_string().contains("BUF_BITS"), "{err}");
        }
        // Not ours: ignored from anyone.
        let (h, m) = nvf(9, 1, "BATT_V", 12.0);
        assert_eq!(from_received(&h, &m, 1, 1e9).unwrap(), None);
        let hb = MavMessage::HEARTBEAT(Default::default());
        assert_eq!(from_received(&h, &hb, 1, 1e9).unwrap(), None);
    }

    #[test]
    fn estimates_expire_after_max_age_and_fall_back() {
        let t0 = Instant::now();
        let mut s = EstimateStore::new(Duration::from_secs(10));
        let e = check(EstimateKind::BufferBits, 5e6, EstimateSource::Udp, 1e9).unwrap();
        s.accept(&e, t0);
        let at = |secs: f64| t0 + Duration::from_secs_f64(secs);
        assert_eq!(s.fresh(EstimateKind::BufferBits, at(9.9)), Some(5e6));
        assert_eq!(s.value_or(EstimateKind::BufferBits, at(9.9), 0.0), 5e6);
        assert_eq!(s.fresh(EstimateKind::BufferBits, at(10.0)), None);
        assert_eq!(s.value_or(EstimateKind::BufferBits, at(10.0), 7.0), 7.0);
        assert_eq!(s.fresh(EstimateKind::RfSnrDb, at(0.0)), None);
        assert!(s.expire(at(9.0)).is_empty());
        let x = s.expire_and_log(at(12.0), |_| 0.0);
        assert_eq!(x.len(), 1);
        assert_eq!((x[0].kind, x[0].value), (EstimateKind::BufferBits, 5e6));
        assert_eq!(x[0].age, Duration::from_secs(12));
        // Reported once only.
        assert!(s.expire(at(20.0)).is_empty());
        // A new value lives again.
        s.accept(&e, at(20.0));
        assert_eq!(s.fresh(EstimateKind::BufferBits, at(25.0)), Some(5e6));
    }

    #[test]
    fn store_for_mission_reads_max_age_and_mission_values() {
        let mut m = crate::config::Mission::from_toml_str(
            "name = \"t\"\n[site]\nsource = { lat_deg = 1.0, lon_deg = 2.0, alt_m = 0.0 }\n\
             destination = { distance_m = 1000.0, bearing_deg = 0.0 }\n[buffer]\ndelay_limit_slots = 5.0\n[estimates]\nmax_age_s = 4.5\n",
        )
        .unwrap();
        assert_eq!(
            EstimateStore::for_mission(&m).max_age(),
            Duration::from_secs_f64(4.5)
        );
        m.fso.visibility_km = 0.7;
        assert_eq!(mission_value(&m, EstimateKind::FsoVisibilityKm), 0.7);
        assert_eq!(
            mission_value(&m, EstimateKind::RfSnrDb),
            m.rf.reference_snr_db
        );
    }

    /// With signing on, what reaches the estimates is signed and from the vehicle's system:
    /// an unsigned NAMED_VALUE_FLOAT claiming the vehicle's id and a signed one from another
    /// system never become estimates; the signed one from the vehicle does.
    #[tokio::test]
    async fn signed_link_takes_estimates_only_signed_and_from_the_vehicle() {
        use crate::mavlink::transport::{Link, LinkConfig};
        use ::mavlink::{MAVLinkV2MessageRaw, SigningConfig, SigningData};
        let key = [9u8; 32];
        let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let port = sock.local_addr().unwrap().port();
        drop(sock);
        let mut cfg = LinkConfig::new(format!("udpin:127.0.0.1:{port}"));
        cfg.signing_key = Some(key);
        cfg.target = Some((1, 1));
        let link = Link::connect(cfg).await.unwrap();
        let mut rx = link.subscribe();
        let signer = SigningData::from_config(SigningConfig::new(key, 0, true, false));
        let frame = |sys: u32, comp: u8, seq: u8, m: &MavMessage, signed: bool| {
            let h = MavHeader {
                system_id: sys,
                component_id: comp,
                sequence: seq,
            };
            let mut raw = MAVLinkV2MessageRaw::new();
            if signed {
                raw.serialize_message_for_signing(h, m);
                signer.sign_message(&mut raw);
            } else {
                raw.serialize_message(h, m);
            }
            raw.raw_bytes().to_vec()
        };
        let hb = MavMessage::HEARTBEAT(::mavlink::dialects::common::HEARTBEAT_DATA {
            autopilot: ::mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            mavtype: ::mavlink::dialects::common::MavType::MAV_TYPE_QUADROTOR,
            ..Default::default()
        });
        let inj = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let to = ("127.0.0.1", port);
        inj.send_to(&frame(1, 1, 0, &hb, true), to).await.unwrap();
        link.wait_for_target(Duration::from_secs(5)).await.unwrap();
        let (_, unsigned) = nvf(1, 1, "FSO_VIS", 0.11);
        let (_, foreign) = nvf(2, 1, "FSO_VIS", 0.22);
        let (_, good) = nvf(1, 1, "FSO_VIS", 0.33);
        inj.send_to(&frame(1, 1, 1, &unsigned, false), to)
            .await
            .unwrap();
        inj.send_to(&frame(2, 1, 0, &foreign, true), to)
            .await
            .unwrap();
        inj.send_to(&frame(1, 1, 2, &good, true), to).await.unwrap();
        let mut got = Vec::new();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
        while let Ok(Ok(m)) = tokio::time::timeout_at(deadline, rx.recv()).await {
            if let Ok(Some(e)) = from_received(&m.0, &m.1, 1, 1e9) {
                got.push(e.value);
                if (e.value - 0.33).abs() < 1e-6 {
                    break;
                }
            }
        }
        assert_eq!(got.len(), 1, "{got:?}");
        assert!((got[0] - 0.33).abs() < 1e-6, "{got:?}");
        assert!(link.stats().unsigned_dropped >= 1, "{:?}", link.stats());
    }

    #[tokio::test]
    async fn udp_listener_forwards_good_lines_and_skips_bad_ones() {
        let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let addr = sock.local_addr().unwrap();
        let (tx, mut rx) = tokio::sync::mpsc::channel(8);
        let task = tokio::spawn(udp_listener(sock, 1e9, tx));
        let out = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
        out.send_to(b"garbage\n{\"FSO_VIS\":0.3}\n", addr)
            .await
            .unwrap();
        let e = tokio::time::timeout(std::time::Duration::from_secs(5), rx.recv())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(e.kind, EstimateKind::FsoVisibilityKm);
        assert_eq!(e.source, EstimateSource::Udp);
        drop(rx);
        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), task).await;
    }
}
