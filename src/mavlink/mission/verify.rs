//! What each autopilot stores and reports: the read-back comparison after an upload
//! ([`compare_missions`], with ArduPilot's storage rules) and the MISSION_CURRENT that confirms
//! a set-current ([`confirms_current`]). Every rule here was seen on the real stacks.

use super::error::{MissionError, PreviousMission};
use crate::autopilot::Autopilot;
use ::mavlink::dialects::common::{MavCmd, MavFrame, MISSION_ITEM_INT_DATA};

/// Whether ArduPilot's AP_Mission stores `cmd` with a location (and so keeps its frame);
/// every other command reads back with MAV_FRAME_GLOBAL and x = y = z = 0.
fn ardupilot_stores_location(cmd: MavCmd) -> bool {
    use MavCmd::*;
    matches!(
        cmd,
        MAV_CMD_NAV_WAYPOINT
            | MAV_CMD_NAV_LOITER_UNLIM
            | MAV_CMD_NAV_LOITER_TURNS
            | MAV_CMD_NAV_LOITER_TIME
            | MAV_CMD_NAV_RETURN_TO_LAUNCH
            | MAV_CMD_NAV_LAND
            | MAV_CMD_NAV_TAKEOFF
            | MAV_CMD_NAV_CONTINUE_AND_CHANGE_ALT
            | MAV_CMD_NAV_LOITER_TO_ALT
            | MAV_CMD_NAV_SPLINE_WAYPOINT
            | MAV_CMD_NAV_GUIDED_ENABLE
            | MAV_CMD_NAV_PAYLOAD_PLACE
            | MAV_CMD_NAV_VTOL_TAKEOFF
            | MAV_CMD_NAV_VTOL_LAND
            | MAV_CMD_DO_SET_HOME
            | MAV_CMD_DO_LAND_START
            | MAV_CMD_DO_GO_AROUND
            | MAV_CMD_DO_SET_ROI
    )
}

fn same_frame(a: MavFrame, b: MavFrame) -> bool {
    use MavFrame::*;
    #[allow(deprecated)]
    fn norm(f: MavFrame) -> MavFrame {
        match f {
            MAV_FRAME_GLOBAL_INT => MAV_FRAME_GLOBAL,
            MAV_FRAME_GLOBAL_RELATIVE_ALT_INT => MAV_FRAME_GLOBAL_RELATIVE_ALT,
            MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => MAV_FRAME_GLOBAL_TERRAIN_ALT,
            other => other,
        }
    }
    norm(a) == norm(b)
}

fn close(a: f32, b: f32, abs: f32, rel: f32) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() <= abs + rel * a.abs().max(b.abs())
}

/// Compares what was sent with what the vehicle holds, within the encoding's precision:
/// x/y within 1 unit (1e-7 deg), z within 1 cm (ArduPilot stores centimetres), params within
/// f32 rounding (NaN equals NaN), frames `_INT` and plain equal (ArduPilot answers with the
/// plain frame). ArduPilot: seq 0 (home) is skipped, NAV_WAYPOINT and NAV_TAKEOFF keep only
/// param1 as whole seconds, DO_CHANGE_SPEED param1 as an integer and param2/3.
pub fn compare_missions(
    sent: &[MISSION_ITEM_INT_DATA],
    got: &[MISSION_ITEM_INT_DATA],
    autopilot: Option<Autopilot>,
) -> Result<(), MissionError> {
    let previous = PreviousMission::Replaced;
    let ardupilot = autopilot == Some(Autopilot::Ardupilot);
    if sent.len() != got.len() {
        return Err(MissionError::CountMismatch {
            expected: sent.len(),
            got: got.len(),
            previous,
        });
    }
    let mismatch = |seq: u16, field: &'static str, s: String, g: String| MissionError::Mismatch {
        seq,
        field,
        sent: s,
        got: g,
        previous,
    };
    for (s, g) in sent.iter().zip(got) {
        let seq = s.seq;
        if ardupilot && seq == 0 {
            continue;
        }
        if g.seq != s.seq {
            return Err(mismatch(seq, "seq", s.seq.to_string(), g.seq.to_string()));
        }
        if g.command != s.command {
            return Err(mismatch(
                seq,
                "command",
                format!("{:?}", s.command),
                format!("{:?}", g.command),
            ));
        }
        // ArduPilot keeps no frame or location for a command it does not store with a
        // location (DO_CHANGE_SPEED and most DO_* / CONDITION_*): it reads back
        // MAV_FRAME_GLOBAL and 0, 0, 0 whatever was sent (seen on ArduCopter 4.5.7 SITL).
        let located = !ardupilot || ardupilot_stores_location(s.command);
        if located && !same_frame(s.frame, g.frame) {
            return Err(mismatch(
                seq,
                "frame",
                format!("{:?}", s.frame),
                format!("{:?}", g.frame),
            ));
        }
        if (s.autocontinue != 0) != (g.autocontinue != 0) {
            return Err(mismatch(
                seq,
                "autocontinue",
                s.autocontinue.to_string(),
                g.autocontinue.to_string(),
            ));
        }
        if located && (i64::from(s.x) - i64::from(g.x)).abs() > 1 {
            return Err(mismatch(seq, "x", s.x.to_string(), g.x.to_string()));
        }
        if located && (i64::from(s.y) - i64::from(g.y)).abs() > 1 {
            return Err(mismatch(seq, "y", s.y.to_string(), g.y.to_string()));
        }
        if located && !close(s.z, g.z, 0.0101, 1e-6) {
            return Err(mismatch(seq, "z", s.z.to_string(), g.z.to_string()));
        }
        // What AP_Mission stores (read back by ArduPilot): NAV_WAYPOINT / NAV_TAKEOFF keep
        // only param1 in whole seconds; DO_CHANGE_SPEED keeps param1 (integer), 2 and 3.
        #[derive(PartialEq)]
        enum Keep {
            Exact,
            Whole,
            Dropped,
        }
        let keep: [Keep; 4] = match (ardupilot, s.command) {
            (true, MavCmd::MAV_CMD_NAV_WAYPOINT | MavCmd::MAV_CMD_NAV_TAKEOFF) => {
                [Keep::Whole, Keep::Dropped, Keep::Dropped, Keep::Dropped]
            }
            (true, MavCmd::MAV_CMD_DO_CHANGE_SPEED) => {
                [Keep::Whole, Keep::Exact, Keep::Exact, Keep::Dropped]
            }
            _ => [Keep::Exact, Keep::Exact, Keep::Exact, Keep::Exact],
        };
        let params = [
            ("param1", s.param1, g.param1),
            ("param2", s.param2, g.param2),
            ("param3", s.param3, g.param3),
            ("param4", s.param4, g.param4),
        ];
        for ((name, a, b), keep) in params.into_iter().zip(keep) {
            let ok = match keep {
                Keep::Dropped => true,
                Keep::Whole => close(a, b, 1e-4, 1e-5) || (a.is_finite() && b == a.trunc()),
                Keep::Exact => close(a, b, 1e-4, 1e-5),
            };
            if !ok {
                return Err(mismatch(seq, name, a.to_string(), b.to_string()));
            }
        }
    }
    Ok(())
}

/// Which NAV command ArduPilot makes current after being asked for `seq`: the first NAV
/// command at or after `seq` (`None`: none, ArduPilot refuses).
pub fn next_nav(mission: &[MISSION_ITEM_INT_DATA], seq: u16) -> Option<u16> {
    mission
        .iter()
        .filter(|it| it.seq >= seq)
        .find(|it| is_nav(it.command))
        .map(|it| it.seq)
}

/// A NAV command in ArduPilot's sense (ids below MAV_CMD_NAV_LAST = 95).
fn is_nav(cmd: MavCmd) -> bool {
    (cmd as u32) < 95
}

/// Whether a MISSION_CURRENT reporting `reported` confirms a set-current to `seq`.
/// `by_command`: asked with MAV_CMD_DO_SET_MISSION_CURRENT and its COMMAND_ACK was seen before
/// this MISSION_CURRENT (otherwise with the MISSION_SET_CURRENT message).
///
/// Seen on the real stacks: ArduCopter 4.5.7 answers the command with the NAV command it now
/// flies (asked for a DO_CHANGE_SPEED at 3 it reports 4, the waypoint after it), and the
/// message with an echo of `seq`; PX4 1.14 answers the command UNSUPPORTED and reports the
/// item set by the message, whatever its command (it ignores it while its mission is invalid).
pub fn confirms_current(
    autopilot: Option<Autopilot>,
    mission: Option<&[MISSION_ITEM_INT_DATA]>,
    seq: u16,
    by_command: bool,
    reported: u16,
) -> bool {
    let nav_only = autopilot.is_some_and(Autopilot::current_is_nav_only);
    if !(by_command && nav_only) {
        return reported == seq;
    }
    match mission.map(|m| next_nav(m, seq)) {
        // The item itself (a vehicle that reports DO items) or the NAV command after it.
        Some(Some(nav)) => (seq..=nav).contains(&reported),
        Some(None) => reported == seq,
        None => reported >= seq,
    }
}
