//! Reading the autopilot's parameters: PARAM_REQUEST_READ by name, answered by PARAM_VALUE.
//!
//! Every request waits at most `timeout` for its PARAM_VALUE and is resent at most `retries`
//! times; a name the vehicle does not know is never answered (ArduCopter 4.5 and PX4 1.14 both
//! stay silent), so it ends as [`ParamError::NoAnswer`] after `(retries + 1) × timeout`.
//!
//! Value encoding: PARAM_VALUE carries a float. PX4 packs integer parameters *bytewise* (the
//! int32's bits in the float: INT32 2 arrives as 2.8e-45), ArduPilot *casts* them (2 arrives as
//! 2.0). Both seen on the SITLs of this project (PX4 GF_ACTION, MAV_PARAM_TYPE_INT32).
//! Knows nothing of the paper.

use super::transport::{Link, LinkError};
use crate::autopilot::Autopilot;
use mavlink::dialects::common::{MavMessage, MavParamType, PARAM_REQUEST_READ_DATA};
use std::collections::BTreeMap;
use std::time::Duration;
use tokio::sync::broadcast;

/// Per-request timeout and resends used by the daemon (the MAVLink parameter protocol's
/// suggested values are of the same order).
pub(crate) const PARAM_TIMEOUT: Duration = Duration::from_millis(1000);
pub(crate) const PARAM_RETRIES: u32 = 2;

/// Why a parameter could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    #[error("parameter {name:?}: name longer than 16 characters")]
    BadName { name: String },
    #[error("parameter {name}: no PARAM_VALUE after {attempts} request(s) of {timeout:?} each (the vehicle does not have it, or the link is lossy)")]
    NoAnswer {
        name: String,
        attempts: u32,
        timeout: Duration,
    },
    #[error("parameter {name}: {source}")]
    Link {
        name: String,
        #[source]
        source: LinkError,
    },
}

/// How integer parameters travel in PARAM_VALUE's float field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ParamEncoding {
    /// The integer's bits in the float (PX4; MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
    Bytewise,
    /// The integer converted to float (ArduPilot; PARAM_ENCODE_C_CAST).
    CCast,
}

impl ParamEncoding {
    /// The encoding `fw` uses for integer parameters.
    pub fn of(fw: Autopilot) -> Self {
        match fw {
            Autopilot::Px4 => ParamEncoding::Bytewise,
            Autopilot::Ardupilot => ParamEncoding::CCast,
        }
    }
}

/// The parameter's value as a number, decoded per its type and the autopilot's encoding.
pub(crate) fn decode_value(value: f32, ty: MavParamType, enc: ParamEncoding) -> f64 {
    use MavParamType::*;
    if enc == ParamEncoding::CCast {
        return f64::from(value);
    }
    let bits = value.to_bits();
    match ty {
        MAV_PARAM_TYPE_UINT8 => f64::from(bits as u8),
        MAV_PARAM_TYPE_INT8 => f64::from(bits as u8 as i8),
        MAV_PARAM_TYPE_UINT16 => f64::from(bits as u16),
        MAV_PARAM_TYPE_INT16 => f64::from(bits as u16 as i16),
        MAV_PARAM_TYPE_UINT32 => f64::from(bits),
        MAV_PARAM_TYPE_INT32 => f64::from(bits as i32),
        _ => f64::from(value),
    }
}

/// The 16-byte, NUL-padded param_id of a name.
pub fn param_id(name: &str) -> Option<[u8; 16]> {
    let b = name.as_bytes();
    if b.is_empty() || b.len() > 16 {
        return None;
    }
    let mut id = [0u8; 16];
    id[..b.len()].copy_from_slice(b);
    Some(id)
}

/// The name in a PARAM_VALUE's param_id (up to the first NUL).
pub(crate) fn id_name(id: &[u8]) -> String {
    let end = id.iter().position(|&c| c == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

/// Reads one parameter of the link's target.
pub async fn read_param(
    link: &Link,
    fw: Autopilot,
    name: &str,
    timeout: Duration,
    retries: u32,
) -> Result<f64, ParamError> {
    let set = read_params(link, fw, &[name], timeout, retries).await?;
    if let Some(&v) = set.values.get(name) {
        return Ok(v);
    }
    Err(ParamError::NoAnswer {
        name: name.into(),
        attempts: retries + 1,
        timeout,
    })
}

/// What [`read_params`] found: the values read, and the names that stayed unanswered.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ParamSet {
    pub values: BTreeMap<String, f64>,
    pub missing: Vec<String>,
}

/// Reads several parameters at once: every name is requested, answers are collected for
/// `timeout`, and the names still unanswered are requested again, at most `retries` times —
/// so the whole read takes at most `(retries + 1) × timeout`, however many names are missing
/// (one request at a time would cost that per missing name). A name the vehicle does not
/// answer goes to `missing`; a link error ends the call.
pub async fn read_params(
    link: &Link,
    fw: Autopilot,
    names: &[&str],
    timeout: Duration,
    retries: u32,
) -> Result<ParamSet, ParamError> {
    let mut ids = Vec::with_capacity(names.len());
    for &n in names {
        ids.push((
            n,
            param_id(n).ok_or_else(|| ParamError::BadName { name: n.into() })?,
        ));
    }
    let first = names.first().copied().unwrap_or_default();
    let target = link.target().ok_or_else(|| ParamError::Link {
        name: first.into(),
        source: LinkError::NoTarget {
            which: String::new(),
            timeout: Duration::ZERO,
        },
    })?;
    let enc = ParamEncoding::of(fw);
    let mut rx = link.subscribe();
    let mut out = ParamSet::default();
    for _round in 0..=retries {
        let pending: Vec<_> = ids
            .iter()
            .filter(|(n, _)| !out.values.contains_key(*n))
            .collect();
        if pending.is_empty() {
            break;
        }
        for (n, id) in &pending {
            let request = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: target.system,
                target_component: target.component,
                param_id: (*id).into(),
            });
            link.send(&request)
                .await
                .map_err(|source| ParamError::Link {
                    name: (*n).into(),
                    source,
                })?;
        }
        let deadline = tokio::time::Instant::now() + timeout;
        while out.values.len() < ids.len() {
            match tokio::time::timeout_at(deadline, rx.recv()).await {
                Err(_) => break,
                Ok(Err(broadcast::error::RecvError::Lagged(_))) => continue,
                Ok(Err(broadcast::error::RecvError::Closed)) => {
                    return Err(ParamError::Link {
                        name: first.into(),
                        source: LinkError::Closed("link dropped".into()),
                    })
                }
                Ok(Ok(m)) => {
                    let (h, msg) = &*m;
                    if h.system_id != u32::from(target.system) {
                        continue;
                    }
                    if let MavMessage::PARAM_VALUE(v) = msg {
                        let got = id_name(&v.param_id[..]);
                        if let Some((n, _)) = ids.iter().find(|(n, _)| *n == got) {
                            out.values.insert(
                                (*n).to_string(),
                                decode_value(v.param_value, v.param_type, enc),
                            );
                        }
                    }
                }
            }
        }
    }
    out.missing = names
        .iter()
        .filter(|n| !out.values.contains_key(**n))
        .map(|n| n.to_string())
        .collect();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use MavParamType::*;

    #[test]
    fn px4_integers_are_bytewise_ardupilot_cast() {
        // PX4 1.14 SITL sends GF_ACTION = 2 (INT32) as the float with bits 0x00000002.
        let px4 = f32::from_bits(2);
        assert_eq!(
            decode_value(px4, MAV_PARAM_TYPE_INT32, ParamEncoding::Bytewise),
            2.0
        );
        assert_eq!(
            decode_value(
                f32::from_bits((-3i32) as u32),
                MAV_PARAM_TYPE_INT32,
                ParamEncoding::Bytewise
            ),
            -3.0
        );
        assert_eq!(
            decode_value(
                f32::from_bits(0xff),
                MAV_PARAM_TYPE_INT8,
                ParamEncoding::Bytewise
            ),
            -1.0
        );
        assert_eq!(
            decode_value(
                f32::from_bits(0xffff),
                MAV_PARAM_TYPE_UINT16,
                ParamEncoding::Bytewise
            ),
            65535.0
        );
        // Floats are floats in both encodings.
        assert_eq!(
            decode_value(12.0, MAV_PARAM_TYPE_REAL32, ParamEncoding::Bytewise),
            12.0
        );
        // ArduPilot: FENCE_ENABLE = 1 (INT8) arrives as 1.0.
        assert_eq!(
            decode_value(1.0, MAV_PARAM_TYPE_INT8, ParamEncoding::CCast),
            1.0
        );
        assert_eq!(
            decode_value(1000.0, MAV_PARAM_TYPE_INT16, ParamEncoding::CCast),
            1000.0
        );
        assert_eq!(ParamEncoding::of(Autopilot::Px4), ParamEncoding::Bytewise);
    }

    #[test]
    fn param_ids_are_nul_padded_16_bytes() {
        let id = param_id("MPC_XY_VEL_MAX").unwrap();
        assert_eq!(&id[..14], b"MPC_XY_VEL_MAX");
        assert_eq!(&id[14..], &[0, 0]);
        assert_eq!(id_name(&id), "MPC_XY_VEL_MAX");
        // A 16-character name has no terminator.
        let full = param_id("ABCDEFGHIJKLMNOP").unwrap();
        assert_eq!(id_name(&full), "ABCDEFGHIJKLMNOP");
        assert!(param_id("ABCDEFGHIJKLMNOPQ").is_none());
        assert!(param_id("").is_none());
    }
}
