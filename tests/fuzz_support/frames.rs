//! Surface d: MAVLink bytes into the transport (`mavlink::transport::frames_in_datagram`, the
//! UDP receive path, then `MavMessage::parse` as the receive task does).
//!
//! Inputs: datagrams made of valid frames (MAVLink 1 and 2, typed messages written with the
//! `mavlink` crate, and CRC-valid frames with random payloads of known ids, some with a
//! signature block), random garbage between them, truncated and corrupted frames, frames
//! concatenated. Properties: no panic; bounded (the decoder returns, at most one frame per
//! 8 bytes); every intact frame is decoded, in order, and a typed one decodes to its message.

use super::Violation;
use mavlink::dialects::common::{
    MavAutopilot, MavMessage, MavMissionResult, MavMissionType, MavModeFlag, MavState, MavType,
    HEARTBEAT_DATA, MISSION_ACK_DATA, MISSION_REQUEST_INT_DATA, NAMED_VALUE_FLOAT_DATA,
};
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkVersion, Message};
use proptest::prelude::*;
use skyrelay::mavlink::transport::frames_in_datagram;

#[derive(Debug, Clone)]
pub enum Body {
    Heartbeat(u32, u8),
    RequestInt(u16),
    Ack(u8),
    Named(f32),
    /// A CRC-valid frame with this message id and arbitrary payload bytes.
    RawPayload {
        id: u32,
        payload: Vec<u8>,
        incompat: u8,
        signature: Option<[u8; 13]>,
    },
}

#[derive(Debug, Clone)]
pub enum Damage {
    None,
    Truncate(usize),
    Flip(usize, u8),
}

#[derive(Debug, Clone)]
pub enum Segment {
    Frame {
        v2: bool,
        sys: u8,
        comp: u8,
        seq: u8,
        body: Body,
        damage: Damage,
    },
    Garbage(Vec<u8>),
}

pub type Input = Vec<Segment>;

const IDS: [u32; 16] = [
    0, 1, 22, 24, 30, 33, 39, 40, 42, 44, 47, 51, 73, 74, 251, 253,
];

fn body() -> impl Strategy<Value = Body> {
    prop_oneof![
        1 => (any::<u32>(), any::<u8>()).prop_map(|(m, s)| Body::Heartbeat(m, s)),
        1 => any::<u16>().prop_map(Body::RequestInt),
        1 => (0u8..16).prop_map(Body::Ack),
        1 => (-1e6f32..1e6).prop_map(Body::Named),
        3 => (
            prop_oneof![prop::sample::select(IDS.to_vec()), any::<u32>().prop_map(|x| x & 0xFF_FFFF)],
            proptest::collection::vec(any::<u8>(), 0..=255),
            prop_oneof![3 => Just(0u8), 1 => Just(1u8), 1 => any::<u8>()],
            proptest::option::of(any::<[u8; 13]>()),
        )
            .prop_map(|(id, payload, incompat, signature)| Body::RawPayload {
                id,
                payload,
                incompat,
                signature
            }),
    ]
}

fn garbage() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..40),
        // Stray markers with long claimed lengths: false starts.
        proptest::collection::vec(
            prop_oneof![Just(0xFDu8), Just(0xFEu8), Just(0xFFu8), any::<u8>()],
            0..12
        ),
    ]
}

fn segment() -> impl Strategy<Value = Segment> {
    prop_oneof![
        4 => (
            any::<bool>(),
            any::<u8>(),
            any::<u8>(),
            any::<u8>(),
            body(),
            prop_oneof![
                6 => Just(Damage::None),
                1 => any::<usize>().prop_map(Damage::Truncate),
                1 => (any::<usize>(), 1u8..=255).prop_map(|(p, x)| Damage::Flip(p, x)),
            ]
        )
            .prop_map(|(v2, sys, comp, seq, body, damage)| Segment::Frame { v2, sys, comp, seq, body, damage }),
        2 => garbage().prop_map(Segment::Garbage),
    ]
}

pub fn strategy() -> BoxedStrategy<Input> {
    prop_oneof![
        1 => proptest::collection::vec(any::<u8>(), 0..600).prop_map(|b| vec![Segment::Garbage(b)]),
        5 => proptest::collection::vec(segment(), 0..8),
    ]
    .boxed()
}

fn typed(body: &Body) -> Option<MavMessage> {
    Some(match body {
        Body::Heartbeat(mode, status) => MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: *mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::from_bits_truncate(*status),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }),
        Body::RequestInt(seq) => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: *seq,
            target_system: 1,
            target_component: 191,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }),
        Body::Ack(r) => MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: 1,
            target_component: 191,
            mavtype: num_traits::FromPrimitive::from_u8(*r)
                .unwrap_or(MavMissionResult::MAV_MISSION_ERROR),
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        }),
        Body::Named(v) => MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            value: *v,
            time_boot_ms: 1234,
            ..Default::default()
        }),
        Body::RawPayload { .. } => return None,
    })
}

/// The frame's bytes: typed messages through the `mavlink` crate's writer, raw ones by hand.
fn frame_bytes(v2: bool, sys: u8, comp: u8, seq: u8, body: &Body) -> Vec<u8> {
    let header = MavHeader {
        system_id: sys.into(),
        component_id: comp,
        sequence: seq,
    };
    if let Some(msg) = typed(body) {
        let mut out = Vec::new();
        let version = if v2 {
            MavlinkVersion::V2
        } else {
            MavlinkVersion::V1
        };
        mavlink::write_versioned_msg(&mut out, version, header, &msg).expect("write to a Vec");
        return out;
    }
    let Body::RawPayload {
        id,
        payload,
        incompat,
        signature,
    } = body
    else {
        unreachable!()
    };
    let id = if v2 { *id } else { *id & 0xFF };
    let extra = MavMessage::extra_crc(id);
    let mut f = Vec::new();
    if v2 {
        let signed = incompat & 1 != 0;
        f.extend_from_slice(&[0xFD, payload.len() as u8, *incompat, 0, seq, sys, comp]);
        f.extend_from_slice(&id.to_le_bytes()[..3]);
        f.extend_from_slice(payload);
        let crc = mavlink::calculate_crc(&f[1..], extra);
        f.extend_from_slice(&crc.to_le_bytes());
        if signed {
            f.extend_from_slice(&signature.unwrap_or([7; 13]));
        }
    } else {
        f.extend_from_slice(&[0xFE, payload.len() as u8, seq, sys, comp, id as u8]);
        f.extend_from_slice(payload);
        let crc = mavlink::calculate_crc(&f[1..], extra);
        f.extend_from_slice(&crc.to_le_bytes());
    }
    f
}

/// Whether a receiver must find this frame: typed ones always; raw ones when their id is in
/// the dialect (its CRC seed is known) and their flags are plain or signed.
fn must_decode(v2: bool, body: &Body) -> bool {
    match body {
        Body::RawPayload { id, incompat, .. } => {
            let id = if v2 { *id } else { *id & 0xFF };
            MavMessage::default_message_from_id(id).is_some() && (!v2 || *incompat <= 1)
        }
        _ => true,
    }
}

fn raw_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes(),
        MAVLinkMessageRaw::V2(m) => m.raw_bytes(),
    }
}

pub fn check(input: &Input) -> Result<(), Violation> {
    let mut datagram = Vec::new();
    // Intact frames: offset, bytes and, for typed ones, the message they carry.
    let mut intact: Vec<(usize, Vec<u8>, Option<MavMessage>)> = Vec::new();
    for seg in input {
        match seg {
            Segment::Garbage(g) => datagram.extend_from_slice(g),
            Segment::Frame {
                v2,
                sys,
                comp,
                seq,
                body,
                damage,
            } => {
                let mut f = frame_bytes(*v2, *sys, *comp, *seq, body);
                match damage {
                    Damage::None if must_decode(*v2, body) => {
                        intact.push((datagram.len(), f.clone(), typed(body)))
                    }
                    Damage::None => {}
                    Damage::Truncate(at) => f.truncate(at % f.len().max(1)),
                    Damage::Flip(at, x) => {
                        let i = at % f.len();
                        f[i] ^= x;
                    }
                }
                datagram.extend_from_slice(&f);
            }
        }
    }
    let frames = frames_in_datagram(&datagram);
    if frames.len() > datagram.len() / 8 + 1 {
        return Err(Violation::property(format!(
            "{} frames out of {} bytes",
            frames.len(),
            datagram.len()
        )));
    }
    // Where each decoded frame sits (decoded frames come in order and do not overlap).
    let mut spans: Vec<(usize, usize, Option<MavMessage>)> = Vec::new();
    let mut from = 0;
    for raw in &frames {
        let parsed = MavMessage::parse(raw.version(), raw.message_id(), raw.payload()).ok();
        let bytes = raw_bytes(raw);
        let Some(p) = datagram[from..]
            .windows(bytes.len())
            .position(|w| w == bytes)
        else {
            return Err(Violation::property(format!(
                "decoded frame {bytes:02x?} is not in the datagram {datagram:02x?}"
            )));
        };
        spans.push((from + p, from + p + bytes.len(), parsed));
        from += p + bytes.len();
    }
    // Every intact frame is decoded where it is, unless a valid frame that starts earlier
    // covers its start (a truncated frame completed by the next bytes, or a valid frame in
    // the garbage: the stream has two readings and the first one wins).
    for (at, bytes, msg) in &intact {
        if let Some((_, _, parsed)) = spans
            .iter()
            .find(|(s, e, _)| s == at && e - s == bytes.len())
        {
            if let Some(m) = msg {
                if parsed.as_ref() != Some(m) {
                    return Err(Violation::property(format!(
                        "frame decoded to {parsed:?}, sent {m:?}"
                    )));
                }
            }
            continue;
        }
        if spans.iter().any(|(s, e, _)| s < at && e > at) {
            continue;
        }
        return Err(Violation::property(format!(
            "intact frame {bytes:02x?} at byte {at} not decoded from datagram {datagram:02x?}"
        )));
    }
    Ok(())
}
