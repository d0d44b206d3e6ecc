//! Link estimates: FSO visibility, RF reference SNR and the relay's queue, from NAMED_VALUE_FLOAT
//! (any component of the vehicle's system) or from JSON lines on a local UDP port.
//!
//! Every value is range-checked before it reaches the planner: a modem daemon that sends
//! garbage gets a clear rejection in the log, never a panic or a plan built on NaN.

use serde::Serialize;
use std::net::SocketAddr;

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

/// Parses an `--estimates` source: `udp:HOST:PORT`.
pub fn parse_source(spec: &str) -> Result<SocketAddr, String> {
    let rest = spec
        .strip_prefix("udp:")
        .ok_or_else(|| format!("--estimates {spec:?}: expected udp:HOST:PORT"))?;
    rest.parse::<SocketAddr>().map_err(|e| {
        format!("--estimates {spec:?}: {e} (expected udp:HOST:PORT, e.g. udp:127.0.0.1:14600)")
    })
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
