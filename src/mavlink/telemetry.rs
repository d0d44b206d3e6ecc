//! Telemetry as typed events: what the daemon needs from the vehicle's message stream, checked
//! for sanity (finite, in range) and filtered to the target system. Knows nothing of the paper.

use mavlink::dialects::common::{MavAutopilot, MavMessage, MavModeFlag, MavResult, MavType};
use mavlink::MavHeader;

/// A vehicle's HEARTBEAT, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heartbeat {
    pub autopilot: MavAutopilot,
    pub mavtype: MavType,
    pub armed: bool,
    pub(crate) custom_mode_enabled: bool,
    pub custom_mode: u32,
}

/// GLOBAL_POSITION_INT in SI units: WGS-84 degrees, metres, NED m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GlobalPosition {
    pub time_boot_ms: u32,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude above MSL, metres.
    pub alt_msl_m: f64,
    /// Altitude above home, metres.
    pub rel_alt_m: f64,
    pub(crate) vel_ned_mps: [f64; 3],
}

/// LOCAL_POSITION_NED (relative to the vehicle's EKF origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LocalPosition {
    pub time_boot_ms: u32,
    pub(crate) pos_ned_m: [f64; 3],
    pub(crate) vel_ned_mps: [f64; 3],
}

/// One event the daemon acts on.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Telemetry {
    Heartbeat(Heartbeat),
    Global(GlobalPosition),
    Local(LocalPosition),
    /// MISSION_CURRENT: the item being flown (`total` 0 = not reported, u16::MAX = no mission).
    MissionCurrent {
        seq: u16,
        total: u16,
    },
    MissionItemReached {
        seq: u16,
    },
    /// NAMED_VALUE_FLOAT from any component of the target system.
    NamedValue {
        component: u8,
        name: String,
        value: f32,
    },
    CommandAck {
        command: u32,
        result: MavResult,
    },
    StatusText {
        severity: u8,
        text: String,
    },
}

/// Classifies one received message. Position, heartbeat and mission state are taken only
/// from the target autopilot (`target_system`, `target_component`); named values from any
/// component of the target system; everything else is `None`. Values that are not finite or
/// out of their physical range are dropped.
pub(crate) fn classify(
    header: &MavHeader,
    msg: &MavMessage,
    target_system: u8,
    target_component: u8,
) -> Option<Telemetry> {
    if header.system_id != target_system as u32 {
        return None;
    }
    let from_autopilot = header.component_id == target_component;
    match msg {
        MavMessage::HEARTBEAT(h) if from_autopilot => Some(Telemetry::Heartbeat(Heartbeat {
            autopilot: h.autopilot,
            mavtype: h.mavtype,
            armed: h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode_enabled: h
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            custom_mode: h.custom_mode,
        })),
        MavMessage::GLOBAL_POSITION_INT(g) if from_autopilot => {
            let lat = g.lat as f64 * 1e-7;
            let lon = g.lon as f64 * 1e-7;
            if !(-90.0..=90.0).contains(&lat) || !(-180.0..=180.0).contains(&lon) {
                return None;
            }
            if g.lat == 0 && g.lon == 0 {
                // No fix yet (ArduPilot sends zeros before its EKF has an origin).
                return None;
            }
            Some(Telemetry::Global(GlobalPosition {
                time_boot_ms: g.time_boot_ms,
                lat_deg: lat,
                lon_deg: lon,
                alt_msl_m: g.alt as f64 * 1e-3,
                rel_alt_m: g.relative_alt as f64 * 1e-3,
                vel_ned_mps: [g.vx as f64 * 0.01, g.vy as f64 * 0.01, g.vz as f64 * 0.01],
            }))
        }
        MavMessage::LOCAL_POSITION_NED(l) if from_autopilot => {
            let v = [l.x, l.y, l.z, l.vx, l.vy, l.vz].map(|x| x as f64);
            if v.iter().any(|x| !x.is_finite() || x.abs() > 1e7) {
                return None;
            }
            Some(Telemetry::Local(LocalPosition {
                time_boot_ms: l.time_boot_ms,
                pos_ned_m: [v[0], v[1], v[2]],
                vel_ned_mps: [v[3], v[4], v[5]],
            }))
        }
        MavMessage::MISSION_CURRENT(c) if from_autopilot => Some(Telemetry::MissionCurrent {
            seq: c.seq,
            total: c.total,
        }),
        MavMessage::MISSION_ITEM_REACHED(r) if from_autopilot => {
            Some(Telemetry::MissionItemReached { seq: r.seq })
        }
        MavMessage::COMMAND_ACK(a) if from_autopilot => Some(Telemetry::CommandAck {
            command: a.command as u32,
            result: a.result,
        }),
        MavMessage::STATUSTEXT(s) if from_autopilot => Some(Telemetry::StatusText {
            severity: s.severity as u8,
            text: String::from_utf8_lossy(
                &s.text[..s.text.iter().position(|&b| b == 0).unwrap_or(s.text.len())],
            )
            .into_owned(),
        }),
        MavMessage::NAMED_VALUE_FLOAT(n) => Some(Telemetry::NamedValue {
            component: header.component_id,
            name: n.name.to_str().unwrap_or("").trim().to_string(),
            value: n.value,
        }),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn hdr(sys: u8, comp: u8) -> MavHeader {
        MavHeader {
            system_id: sys as u32,
            component_id: comp,
            sequence: 0,
        }
    }

    #[test]
    fn heartbeat_only_from_target_autopilot() {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        match classify(&hdr(1, 1), &hb, 1, 1) {
            Some(Telemetry::Heartbeat(h)) => {
                assert!(h.armed && h.custom_mode_enabled);
                assert_eq!(h.custom_mode, 4);
            }
            other => panic!("{other:?}"),
        }
        assert!(classify(&hdr(2, 1), &hb, 1, 1).is_none());
        assert!(classify(&hdr(1, 191), &hb, 1, 1).is_none());
    }

    #[test]
    fn global_position_scaled_and_sanity_checked() {
        let mut g = GLOBAL_POSITION_INT_DATA {
            time_boot_ms: 10,
            lat: 470_000_000,
            lon: 80_000_000,
            alt: 500_000,
            relative_alt: 100_000,
            vx: 150,
            vy: -20,
            vz: 5,
            hdg: 0,
        };
        match classify(
            &hdr(1, 1),
            &MavMessage::GLOBAL_POSITION_INT(g.clone()),
            1,
            1,
        ) {
            Some(Telemetry::Global(p)) => {
                assert!((p.lat_deg - 47.0).abs() < 1e-12);
                assert_eq!(p.alt_msl_m, 500.0);
                assert_eq!(p.rel_alt_m, 100.0);
                assert_eq!(p.vel_ned_mps, [1.5, -0.2, 0.05]);
            }
            other => panic!("{other:?}"),
        }
        g.lat = 950_000_000;
        assert!(classify(
            &hdr(1, 1),
            &MavMessage::GLOBAL_POSITION_INT(g.clone()),
            1,
            1
        )
        .is_none());
        g.lat = 0;
        g.lon = 0;
        assert!(classify(&hdr(1, 1), &MavMessage::GLOBAL_POSITION_INT(g), 1, 1).is_none());
    }

    #[test]
    fn local_position_rejects_nan() {
        let l = LOCAL_POSITION_NED_DATA {
            time_boot_ms: 0,
            x: f32::NAN,
            y: 0.0,
            z: 0.0,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
        };
        assert!(classify(&hdr(1, 1), &MavMessage::LOCAL_POSITION_NED(l), 1, 1).is_none());
    }

    #[test]
    fn named_values_from_any_component_of_the_system() {
        let n = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: 0,
            value: 0.2,
            name: "FSO_VIS".into(),
        });
        match classify(&hdr(1, 42), &n, 1, 1) {
            Some(Telemetry::NamedValue {
                component,
                name,
                value,
            }) => {
                assert_eq!(component, 42);
                assert_eq!(name, "FSO_VIS");
                assert!((value - 0.2).abs() < 1e-7);
            }
            other => panic!("{other:?}"),
        }
        assert!(classify(&hdr(7, 42), &n, 1, 1).is_none());
        // A full 10-byte name without NUL is read whole; invalid UTF-8 gives an empty name.
        let n = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: 0,
            value: 1.0,
            name: [0xffu8; 10].into(),
        });
        match classify(&hdr(1, 1), &n, 1, 1) {
            Some(Telemetry::NamedValue { name, .. }) => assert!(name.is_empty()),
            other => panic!("{other:?}"),
        }
    }
}
