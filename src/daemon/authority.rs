//! Control authority: the daemon commands the vehicle only while it is in the mode the daemon
//! put it in or was handed (GUIDED / AUTO on ArduCopter, OFFBOARD / MISSION on PX4), armed.
//! The moment anyone else changes the mode or disarms it, authority is lost for good: no mode
//! command, setpoint or upload follows. Pure: fed HEARTBEATs, it answers what is allowed.

use crate::autopilot::Autopilot;
use crate::mavlink::guided::{in_mode, FlightMode};
use crate::mavlink::telemetry::Heartbeat;
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Why authority was lost.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Lost {
    /// The vehicle left the daemon's mode (custom_mode as its HEARTBEAT reports it, and the
    /// stack's name for it when it has one).
    ModeChanged {
        custom_mode: u32,
        name: Option<&'static str>,
    },
    /// The vehicle was disarmed (by a pilot, a failsafe or a landing).
    Disarmed,
}

impl std::fmt::Display for Lost {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Lost::ModeChanged {
                custom_mode,
                name: Some(name),
            } => write!(
                f,
                "the vehicle left the daemon's mode for {name} (HEARTBEAT custom_mode {custom_mode})"
            ),
            Lost::ModeChanged {
                custom_mode,
                name: None,
            } => write!(
                f,
                "the vehicle left the daemon's mode (HEARTBEAT custom_mode {custom_mode}, a mode \
                 this stack does not name)"
            ),
            Lost::Disarmed => f.write_str("the vehicle was disarmed"),
        }
    }
}

/// How far back, and how long after the HEARTBEAT that lost authority, the vehicle's own
/// STATUSTEXTs are kept as its account of the takeover. Measured on the SITL builds: ArduCopter
/// 4.5.7 sends "Fence Breached" in the same millisecond as its RTL HEARTBEAT and *after* it
/// (the fence enabled mid-flight above FENCE_ALT_MAX); PX4 1.14 says "Pilot took over using
/// sticks" 0.28 s before its next 1 Hz HEARTBEAT shows POSCTL, and "Failsafe activated" 0.62 s
/// after a joystick went quiet, up to a second before the HEARTBEAT.
pub(crate) const TEXTS_BEFORE: Duration = Duration::from_secs(3);
pub(crate) const TEXTS_AFTER: Duration = Duration::from_millis(500);
/// At most this many texts are kept (a vehicle reporting a fault may repeat itself).
const TEXTS_KEPT: usize = 8;

/// The vehicle's latest STATUSTEXTs, newest last, none older than [`TEXTS_BEFORE`] plus
/// [`TEXTS_AFTER`] before the newest (so a text heard after the loss keeps those of the 3 s
/// before it) and at most [`TEXTS_KEPT`].
#[derive(Debug, Default)]
pub(crate) struct RecentTexts {
    texts: VecDeque<(Instant, String)>,
}

impl RecentTexts {
    pub(crate) fn push(&mut self, at: Instant, text: String) {
        while self
            .texts
            .front()
            .is_some_and(|(t, _)| at.saturating_duration_since(*t) > TEXTS_BEFORE + TEXTS_AFTER)
        {
            self.texts.pop_front();
        }
        if self.texts.len() == TEXTS_KEPT {
            self.texts.pop_front();
        }
        self.texts.push_back((at, text));
    }

    /// The texts received from [`TEXTS_BEFORE`] before `lost_at` on, oldest first.
    pub(crate) fn around(&self, lost_at: Instant) -> Vec<String> {
        let from = lost_at.checked_sub(TEXTS_BEFORE).unwrap_or(lost_at);
        self.texts
            .iter()
            .filter(|(t, _)| *t >= from)
            .map(|(_, s)| s.clone())
            .collect()
    }
}

/// HEARTBEATs queued before the daemon's own confirmed mode change may still show the old
/// mode, or disarmed before the arming step (a mode change waits up to 5 s for its
/// confirmation at 1 Hz HEARTBEATs, arming as long again).
const STALE_HEARTBEATS: u8 = 10;

/// The authority state.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Authority {
    /// Not (yet) handed control: the daemon only watches.
    NotYet,
    /// The vehicle is armed in `mode`: the daemon may command it. `stale` counts the
    /// HEARTBEATs still allowed to show the previous mode after the daemon's own mode change
    /// (they were queued before the change was confirmed); 0 once a HEARTBEAT shows `mode`.
    Held { mode: FlightMode, stale: u8 },
    /// Someone else took control; the daemon commands nothing more.
    Lost(Lost),
}

impl Authority {
    /// Whether skyrelay holds control of the vehicle.
    pub fn holds(&self) -> bool {
        matches!(self, Authority::Held { .. })
    }

    /// The state's name in status lines.
    pub fn as_str(&self) -> &'static str {
        match self {
            Authority::NotYet => "not_yet",
            Authority::Held { .. } => "held",
            Authority::Lost(_) => "lost",
        }
    }

    /// The daemon itself put the vehicle in `mode` (a confirmed mode change of its own).
    pub fn took(&mut self, mode: FlightMode) {
        if !matches!(self, Authority::Lost(_)) {
            *self = Authority::Held {
                mode,
                stale: STALE_HEARTBEATS,
            };
        }
    }

    /// Feeds one HEARTBEAT. Without authority yet, a vehicle armed in the daemon's `handed`
    /// mode hands it over. With authority, any other mode or a disarm loses it. Returns the
    /// loss when this HEARTBEAT caused it.
    pub(crate) fn on_heartbeat(
        &mut self,
        fw: Autopilot,
        hb: &Heartbeat,
        handed: FlightMode,
    ) -> Option<Lost> {
        match self {
            Authority::NotYet => {
                if hb.armed && in_mode(fw, hb, handed) {
                    *self = Authority::Held {
                        mode: handed,
                        stale: 0,
                    };
                }
                None
            }
            Authority::Held { mode, stale } => {
                if hb.armed && in_mode(fw, hb, *mode) {
                    *stale = 0;
                    return None;
                }
                if *stale > 0 {
                    *stale -= 1;
                    return None;
                }
                let lost = if !hb.armed {
                    Lost::Disarmed
                } else {
                    Lost::ModeChanged {
                        custom_mode: hb.custom_mode,
                        name: fw.mode_name(hb.custom_mode),
                    }
                };
                *self = Authority::Lost(lost.clone());
                Some(lost)
            }
            Authority::Lost(_) => None,
        }
    }
}

/// PX4's COM_RC_OVERRIDE, the stick override (PX4 1.14): bit 0 (1) lets a pilot's sticks
/// moved beyond COM_RC_STICK_OV take an auto mode (MISSION) into POSCTL, bit 1 (2) OFFBOARD.
/// Measured on PX4 1.14 SIH (2026-12-25, a joystick's MANUAL_CONTROL pitched 60 %): the
/// default is 1; in AUTO.LOITER "Pilot took over using sticks" and POSCTL followed, in
/// OFFBOARD nothing until COM_RC_OVERRIDE = 3. ArduCopter has no such override: its pilot
/// takes over with the mode switch.
const PX4_STICKS_AUTO: i64 = 1;
const PX4_STICKS_OFFBOARD: i64 = 2;

/// The PX4 mode the daemon flies in `mode`, and the COM_RC_OVERRIDE bit that hands it to the
/// sticks.
fn px4_stick_bit(mode: super::RunMode) -> (&'static str, i64) {
    match mode {
        super::RunMode::Mission => ("MISSION", PX4_STICKS_AUTO),
        super::RunMode::Guided => ("OFFBOARD", PX4_STICKS_OFFBOARD),
    }
}

/// Whether a pilot's sticks take a PX4 vehicle out of the daemon's `mode`, by COM_RC_OVERRIDE.
pub(crate) fn px4_sticks_take_over(mode: super::RunMode, com_rc_override: f64) -> bool {
    com_rc_override as i64 & px4_stick_bit(mode).1 != 0
}

/// The start-up warning when a PX4 pilot's sticks would not take over the daemon's `mode`
/// (None when they would): the parameter, what it means, and what to set.
pub(crate) fn px4_stick_override_warning(
    mode: super::RunMode,
    com_rc_override: f64,
) -> Option<String> {
    if px4_sticks_take_over(mode, com_rc_override) {
        return None;
    }
    let (px4_mode, bit) = px4_stick_bit(mode);
    let v = com_rc_override as i64;
    Some(format!(
        "PX4 COM_RC_OVERRIDE = {v}: a pilot's sticks do not take the vehicle out of {px4_mode}; \
         only a mode switch or a ground station's mode command does (set COM_RC_OVERRIDE = {} \
         to let the sticks take over)",
        v | bit
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavlink::guided::custom_mode;
    use mavlink::dialects::common::{MavAutopilot, MavType};

    fn hb(fw: Autopilot, mode: FlightMode, armed: bool) -> Heartbeat {
        Heartbeat {
            autopilot: match fw {
                Autopilot::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            },
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            armed,
            custom_mode_enabled: true,
            custom_mode: custom_mode(fw, mode),
        }
    }

    #[test]
    fn handed_only_when_armed_in_the_mode_then_lost_on_any_other_mode() {
        for fw in [Autopilot::Ardupilot, Autopilot::Px4] {
            let mut a = Authority::NotYet;
            // Disarmed in GUIDED, or armed in LOITER: not handed.
            assert_eq!(
                a.on_heartbeat(fw, &hb(fw, FlightMode::Guided, false), FlightMode::Guided),
                None
            );
            assert_eq!(
                a.on_heartbeat(fw, &hb(fw, FlightMode::Loiter, true), FlightMode::Guided),
                None
            );
            assert!(!a.holds());
            a.on_heartbeat(fw, &hb(fw, FlightMode::Guided, true), FlightMode::Guided);
            assert!(a.holds());
            assert_eq!(
                a.on_heartbeat(fw, &hb(fw, FlightMode::Guided, true), FlightMode::Guided),
                None
            );
            let lost = a.on_heartbeat(fw, &hb(fw, FlightMode::Loiter, true), FlightMode::Guided);
            assert!(matches!(lost, Some(Lost::ModeChanged { .. })), "{fw:?}");
            // The takeover names the mode the vehicle went to.
            let said = lost.unwrap().to_string();
            let loiter = if fw == Autopilot::Px4 {
                "for AUTO.LOITER ("
            } else {
                "for LOITER ("
            };
            assert!(said.contains(loiter), "{said}");
            // Lost for good: back in GUIDED does not hand it back, took() does not either.
            a.on_heartbeat(fw, &hb(fw, FlightMode::Guided, true), FlightMode::Guided);
            a.took(FlightMode::Guided);
            assert!(!a.holds());
        }
    }

    #[test]
    fn a_mode_without_a_name_says_so() {
        let said = Lost::ModeChanged {
            custom_mode: 8,
            name: Autopilot::Ardupilot.mode_name(8),
        }
        .to_string();
        assert!(
            said.contains("custom_mode 8, a mode this stack does not name"),
            "{said}"
        );
    }

    #[test]
    fn the_texts_kept_for_a_takeover_span_3_s_before_it_and_the_moments_after() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut r = RecentTexts::default();
        r.push(at(0), "old".into());
        r.push(at(1_000), "EKF3 IMU0 is using GPS".into());
        r.push(at(4_500), "Failsafe activated".into());
        // Authority lost at 5 s; ArduCopter's own text follows its HEARTBEAT.
        r.push(at(5_008), "Fence Breached".into());
        assert_eq!(
            r.around(at(5_000)),
            vec!["Failsafe activated".to_string(), "Fence Breached".into()]
        );
        // 3 s before the loss exactly is still in, and a text heard 0.4 s after the loss keeps
        // one from 2.9 s before it.
        let mut r = RecentTexts::default();
        r.push(at(1_000), "3 s before".into());
        r.push(at(1_100), "2.9 s before".into());
        r.push(at(4_400), "0.4 s after".into());
        assert_eq!(r.around(at(4_000)).len(), 3);
        r.push(at(4_550), "0.55 s after".into());
        assert_eq!(r.around(at(4_000))[0], "2.9 s before");
        // A vehicle repeating itself: the newest TEXTS_KEPT only.
        for k in 0..20 {
            r.push(at(6_000 + k), format!("text {k}"));
        }
        let kept = r.around(at(6_000));
        assert_eq!(kept.len(), TEXTS_KEPT);
        assert_eq!(kept.last().map(String::as_str), Some("text 19"));
    }

    #[test]
    fn a_disarm_loses_authority() {
        let fw = Autopilot::Ardupilot;
        let mut a = Authority::NotYet;
        a.took(FlightMode::Mission);
        a.on_heartbeat(fw, &hb(fw, FlightMode::Mission, true), FlightMode::Mission);
        let lost = a.on_heartbeat(fw, &hb(fw, FlightMode::Mission, false), FlightMode::Mission);
        assert_eq!(lost, Some(Lost::Disarmed));
        assert_eq!(a.as_str(), "lost");
    }

    #[test]
    fn the_daemons_own_mode_change_moves_the_held_mode() {
        // ArduCopter mission mode with --arm: GUIDED to arm, then AUTO.
        let fw = Autopilot::Ardupilot;
        let mut a = Authority::NotYet;
        a.took(FlightMode::Guided);
        a.took(FlightMode::Mission);
        // A HEARTBEAT queued before the change still shows GUIDED: not a takeover.
        assert_eq!(
            a.on_heartbeat(fw, &hb(fw, FlightMode::Guided, true), FlightMode::Mission),
            None
        );
        assert_eq!(
            a.on_heartbeat(fw, &hb(fw, FlightMode::Mission, true), FlightMode::Mission),
            None
        );
        assert!(a
            .on_heartbeat(fw, &hb(fw, FlightMode::Guided, true), FlightMode::Mission)
            .is_some());
    }

    #[test]
    fn px4_sticks_take_over_missions_by_bit_0_and_offboard_by_bit_1() {
        use crate::daemon::RunMode::{Guided, Mission};
        // PX4 1.14's default, 1: MISSION only.
        assert!(px4_sticks_take_over(Mission, 1.0));
        assert!(!px4_sticks_take_over(Guided, 1.0));
        for (v, mission, guided) in [(0.0, false, false), (2.0, false, true), (3.0, true, true)] {
            assert_eq!(px4_sticks_take_over(Mission, v), mission, "{v}");
            assert_eq!(px4_sticks_take_over(Guided, v), guided, "{v}");
        }
        let w = px4_stick_override_warning(Guided, 1.0).expect("OFFBOARD at the default");
        assert!(
            w.contains("COM_RC_OVERRIDE = 1") && w.contains("OFFBOARD"),
            "{w}"
        );
        assert!(w.contains("set COM_RC_OVERRIDE = 3"), "{w}");
        let w = px4_stick_override_warning(Mission, 2.0).expect("MISSION without bit 0");
        assert!(
            w.contains("MISSION") && w.contains("set COM_RC_OVERRIDE = 3"),
            "{w}"
        );
        assert_eq!(px4_stick_override_warning(Mission, 1.0), None);
        assert_eq!(px4_stick_override_warning(Guided, 3.0), None);
    }
}
