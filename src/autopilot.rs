//! The one autopilot type: which flight stack the vehicle runs (ArduPilot Copter or PX4), its
//! HEARTBEAT `MAV_AUTOPILOT` code, its mission dialect (home item at seq 0 or not, atomic or
//! in-place uploads, what MISSION_CURRENT reports) and its flight-mode names. Every module that
//! needs to know which autopilot it speaks to uses this type.
//!
//! Behaviour claims here were checked on the real stacks in `../shared/sitl` (ArduCopter 4.5.7,
//! PX4 1.14), not on the mock.

use mavlink::dialects::common::MavAutopilot;
use serde::{Deserialize, Serialize};

/// Which autopilot the vehicle runs (and whose mission dialect to write).
/// In mission files: `autopilot = "ardupilot"` or `"px4"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Autopilot {
    /// ArduPilot Copter (ArduCopter).
    Ardupilot,
    /// PX4 (multicopter).
    Px4,
}

/// ArduCopter's flight-mode numbers (HEARTBEAT.custom_mode) and names.
const ARDUCOPTER_MODES: [(u32, &str); 26] = [
    (0, "STABILIZE"),
    (1, "ACRO"),
    (2, "ALT_HOLD"),
    (3, "AUTO"),
    (4, "GUIDED"),
    (5, "LOITER"),
    (6, "RTL"),
    (7, "CIRCLE"),
    (9, "LAND"),
    (11, "DRIFT"),
    (13, "SPORT"),
    (14, "FLIP"),
    (15, "AUTOTUNE"),
    (16, "POSHOLD"),
    (17, "BRAKE"),
    (18, "THROW"),
    (19, "AVOID_ADSB"),
    (20, "GUIDED_NOGPS"),
    (21, "SMART_RTL"),
    (22, "FLOWHOLD"),
    (23, "FOLLOW"),
    (24, "ZIGZAG"),
    (25, "SYSTEMID"),
    (26, "AUTOROTATE"),
    (27, "AUTO_RTL"),
    (28, "TURTLE"),
];

/// PX4's main modes (custom_mode bits 16..24).
const PX4_MAIN_MODES: [(u32, &str); 9] = [
    (1, "MANUAL"),
    (2, "ALTCTL"),
    (3, "POSCTL"),
    (4, "AUTO"),
    (5, "ACRO"),
    (6, "OFFBOARD"),
    (7, "STABILIZED"),
    (8, "RATTITUDE"),
    (9, "TERMINATION"),
];

/// PX4's AUTO sub-modes (custom_mode bits 24..32).
const PX4_AUTO_SUB_MODES: [(u32, &str); 9] = [
    (1, "AUTO.READY"),
    (2, "AUTO.TAKEOFF"),
    (3, "AUTO.LOITER"),
    (4, "AUTO.MISSION"),
    (5, "AUTO.RTL"),
    (6, "AUTO.LAND"),
    (8, "AUTO.FOLLOW_TARGET"),
    (9, "AUTO.PRECLAND"),
    (10, "AUTO.VTOL_TAKEOFF"),
];

fn lookup(table: &[(u32, &'static str)], n: u32) -> Option<&'static str> {
    table.iter().find(|(k, _)| *k == n).map(|(_, v)| *v)
}

impl Autopilot {
    /// From a HEARTBEAT's autopilot field; `None` for autopilots skyrelay does not fly.
    pub fn from_mav(a: MavAutopilot) -> Option<Autopilot> {
        match a {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Autopilot::Ardupilot),
            MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Autopilot::Px4),
            _ => None,
        }
    }

    /// The HEARTBEAT autopilot code of this stack.
    pub fn mav(self) -> MavAutopilot {
        match self {
            Autopilot::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
        }
    }

    /// The stack's name as users know it.
    pub fn name(self) -> &'static str {
        match self {
            Autopilot::Ardupilot => "ArduPilot",
            Autopilot::Px4 => "PX4",
        }
    }

    /// Mission dialect: seq 0 is the home position (written by the vehicle, not flown), so the
    /// mission proper starts at seq 1. PX4's seq 0 is a real item.
    pub fn home_at_seq0(self) -> bool {
        self == Autopilot::Ardupilot
    }

    /// Mission dialect: an upload replaces the stored mission only when it completes (PX4 fills
    /// an inactive slot). ArduPilot truncates to the new count at MISSION_COUNT and writes items
    /// in place, so a failed upload leaves a partly overwritten mission.
    pub(crate) fn atomic_upload(self) -> bool {
        self == Autopilot::Px4
    }

    /// Mission dialect: MISSION_CURRENT reports the current NAV command only; making a DO_* /
    /// CONDITION_* item current starts the next NAV command after it (ArduPilot, checked on
    /// ArduCopter 4.5.7 SITL). PX4 reports the item set, whatever its command.
    pub(crate) fn current_is_nav_only(self) -> bool {
        self == Autopilot::Ardupilot
    }

    /// The name of a HEARTBEAT custom_mode (ArduCopter's mode number, PX4's packed
    /// `(main << 16) | (sub << 24)`), or `None` for a number this stack does not define.
    pub fn mode_name(self, custom_mode: u32) -> Option<&'static str> {
        match self {
            Autopilot::Ardupilot => lookup(&ARDUCOPTER_MODES, custom_mode),
            Autopilot::Px4 => {
                let main = (custom_mode >> 16) & 0xff;
                let sub = (custom_mode >> 24) & 0xff;
                if main == 4 && sub != 0 {
                    lookup(&PX4_AUTO_SUB_MODES, sub)
                } else {
                    lookup(&PX4_MAIN_MODES, main)
                }
            }
        }
    }
}

impl std::fmt::Display for Autopilot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heartbeat_codes_round_trip_and_others_are_none() {
        for a in [Autopilot::Ardupilot, Autopilot::Px4] {
            assert_eq!(Autopilot::from_mav(a.mav()), Some(a));
        }
        assert_eq!(
            Autopilot::from_mav(MavAutopilot::MAV_AUTOPILOT_GENERIC),
            None
        );
        assert_eq!(
            Autopilot::from_mav(MavAutopilot::MAV_AUTOPILOT_INVALID),
            None
        );
    }

    #[test]
    fn mode_names_follow_each_stacks_numbering() {
        assert_eq!(Autopilot::Ardupilot.mode_name(3), Some("AUTO"));
        assert_eq!(Autopilot::Ardupilot.mode_name(4), Some("GUIDED"));
        assert_eq!(Autopilot::Ardupilot.mode_name(17), Some("BRAKE"));
        assert_eq!(Autopilot::Ardupilot.mode_name(8), None);
        assert_eq!(Autopilot::Px4.mode_name(6 << 16), Some("OFFBOARD"));
        assert_eq!(
            Autopilot::Px4.mode_name((4 << 16) | (4 << 24)),
            Some("AUTO.MISSION")
        );
        assert_eq!(
            Autopilot::Px4.mode_name((4 << 16) | (3 << 24)),
            Some("AUTO.LOITER")
        );
        assert_eq!(Autopilot::Px4.mode_name(4 << 16), Some("AUTO"));
        assert_eq!(Autopilot::Px4.mode_name(99 << 16), None);
    }

    #[test]
    fn mission_files_spell_it_in_lowercase() {
        #[derive(Deserialize)]
        struct W {
            a: Autopilot,
        }
        let w: W = toml::from_str("a = \"px4\"").unwrap();
        assert_eq!(w.a, Autopilot::Px4);
        let w: W = toml::from_str("a = \"ardupilot\"").unwrap();
        assert_eq!(w.a, Autopilot::Ardupilot);
        assert!(toml::from_str::<W>("a = \"ArduPilot\"").is_err());
    }
}
