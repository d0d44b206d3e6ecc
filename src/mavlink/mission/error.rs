//! One result type for every way a mission operation ends badly: [`MissionError`], with the
//! protocol [`Step`] it happened in and what it left on the vehicle ([`PreviousMission`]).

use super::super::transport::LinkError;
use ::mavlink::dialects::common::MavMissionResult;
use std::fmt;
use std::time::Duration;
use thiserror::Error;

/// What a failed operation left on the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PreviousMission {
    Intact,
    MaybeChanged,
    Replaced,
}

impl fmt::Display for PreviousMission {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            PreviousMission::Intact => "the vehicle's previous mission is still in place",
            PreviousMission::MaybeChanged => {
                "the vehicle's previous mission may be partly overwritten (it writes items in place); re-upload or clear it"
            }
            PreviousMission::Replaced => "the vehicle now holds the new mission (or a changed one)",
        })
    }
}

/// The protocol step an error happened in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    Target,
    /// MISSION_COUNT sent, waiting for the first request.
    Count,
    /// Items flowing.
    Items,
    /// Every item sent, waiting for MISSION_ACK.
    FinalAck,
    /// MISSION_REQUEST_LIST sent, waiting for MISSION_COUNT.
    DownloadCount,
    DownloadItems,
    Verify,
    Clear,
    SetCurrent,
}

impl fmt::Display for Step {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Step::Target => "waiting for the target's HEARTBEAT",
            Step::Count => "upload: MISSION_COUNT (waiting for the first request)",
            Step::Items => "upload: sending items",
            Step::FinalAck => "upload: waiting for the final MISSION_ACK",
            Step::DownloadCount => "download: MISSION_REQUEST_LIST (waiting for MISSION_COUNT)",
            Step::DownloadItems => "download: requesting items",
            Step::Verify => "verify: comparing the downloaded mission",
            Step::Clear => "clear: MISSION_CLEAR_ALL",
            Step::SetCurrent => "set current: MAV_CMD_DO_SET_MISSION_CURRENT",
        })
    }
}

/// Every way a mission operation ends badly. Every NACK the vehicle can send is
/// [`MissionError::Rejected`] with its MAV_MISSION_RESULT.
#[derive(Debug, Error)]
pub enum MissionError {
    #[error("{field} = {value} is out of range (allowed {allowed})")]
    BadConfig {
        field: &'static str,
        value: String,
        allowed: &'static str,
    },
    #[error("invalid mission, not sent: {0}; the vehicle's previous mission is still in place")]
    InvalidMission(String),
    /// The vehicle answered with a MAV_MISSION_RESULT other than ACCEPTED.
    #[error("{step}: vehicle answered {}{}; {previous}", result_text(*result), at(*seq))]
    Rejected {
        result: MavMissionResult,
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: nothing heard from the vehicle for {silent:?} ({resends} resends){}; {previous}", at(*seq))]
    Timeout {
        step: Step,
        seq: Option<u16>,
        silent: Duration,
        resends: u32,
        previous: PreviousMission,
    },
    #[error("{step}: overall deadline of {deadline:?} passed; {previous}")]
    Deadline {
        step: Step,
        deadline: Duration,
        previous: PreviousMission,
    },
    #[error("{step}: the vehicle rebooted {restarts} time(s) during the upload (restart budget spent); {previous}")]
    VehicleRebooted {
        step: Step,
        restarts: u32,
        previous: PreviousMission,
    },
    #[error("{step}: protocol error: {detail}; {previous}")]
    Protocol {
        step: Step,
        detail: String,
        previous: PreviousMission,
    },
    #[error("verify: the vehicle holds {got} items, {expected} were uploaded; {previous}")]
    CountMismatch {
        expected: usize,
        got: usize,
        previous: PreviousMission,
    },
    #[error("verify: item {seq} differs in {field}: sent {sent}, vehicle holds {got}; {previous}")]
    Mismatch {
        seq: u16,
        field: &'static str,
        sent: String,
        got: String,
        previous: PreviousMission,
    },
    #[error("{step}: {source}")]
    Link {
        step: Step,
        #[source]
        source: LinkError,
    },
}

fn at(seq: Option<u16>) -> String {
    seq.map(|s| format!(" at item {s}")).unwrap_or_default()
}

/// A MAV_MISSION_RESULT's name and, where it helps, what it means.
fn result_text(r: MavMissionResult) -> String {
    use MavMissionResult::*;
    let name = format!("{r:?}");
    let meaning = match r {
        MAV_MISSION_ERROR => " (generic failure)",
        MAV_MISSION_UNSUPPORTED => " (command not supported)",
        MAV_MISSION_NO_SPACE => " (mission too long for it)",
        MAV_MISSION_DENIED => " (busy with another transfer, or another uploader)",
        MAV_MISSION_OPERATION_CANCELLED => " (it cancelled the transfer, e.g. its own timeout)",
        _ => "",
    };
    match invalid_param(r) {
        Some(n) => format!("{name} (param{n} out of range)"),
        None => format!("{name}{meaning}"),
    }
}

/// The param number a MAV_MISSION_INVALID_PARAMn names.
fn invalid_param(r: MavMissionResult) -> Option<u8> {
    use MavMissionResult::*;
    match r {
        MAV_MISSION_INVALID_PARAM1 => Some(1),
        MAV_MISSION_INVALID_PARAM2 => Some(2),
        MAV_MISSION_INVALID_PARAM3 => Some(3),
        MAV_MISSION_INVALID_PARAM4 => Some(4),
        MAV_MISSION_INVALID_PARAM5_X => Some(5),
        MAV_MISSION_INVALID_PARAM6_Y => Some(6),
        MAV_MISSION_INVALID_PARAM7 => Some(7),
        _ => None,
    }
}

impl MissionError {
    /// The error for a NACK (any MAV_MISSION_RESULT but ACCEPTED).
    pub fn rejected(
        step: Step,
        result: MavMissionResult,
        seq: Option<u16>,
        previous: PreviousMission,
    ) -> MissionError {
        MissionError::Rejected {
            result,
            step,
            seq,
            previous,
        }
    }

    /// The vehicle's NACK, if this is one.
    pub fn result(&self) -> Option<MavMissionResult> {
        match self {
            MissionError::Rejected { result, .. } => Some(*result),
            _ => None,
        }
    }

    /// The param a MAV_MISSION_INVALID_PARAMn NACK names (1..=7).
    pub fn invalid_param(&self) -> Option<u8> {
        self.result().and_then(invalid_param)
    }

    /// What the failure left on the vehicle, when known.
    pub fn previous(&self) -> Option<PreviousMission> {
        use MissionError::*;
        match self {
            BadConfig { .. } | InvalidMission(_) => Some(PreviousMission::Intact),
            Rejected { previous, .. }
            | Timeout { previous, .. }
            | Deadline { previous, .. }
            | VehicleRebooted { previous, .. }
            | Protocol { previous, .. }
            | CountMismatch { previous, .. }
            | Mismatch { previous, .. } => Some(*previous),
            Link { .. } => None,
        }
    }

    /// The same error, saying it left `p` on the vehicle (for the errors whose meaning for the
    /// vehicle's mission depends on what ran before: timeouts, deadlines, verify mismatches).
    pub(crate) fn with_previous(self, p: PreviousMission) -> MissionError {
        use MissionError::*;
        match self {
            Timeout {
                step,
                seq,
                silent,
                resends,
                ..
            } => Timeout {
                step,
                seq,
                silent,
                resends,
                previous: p,
            },
            Deadline { step, deadline, .. } => Deadline {
                step,
                deadline,
                previous: p,
            },
            CountMismatch { expected, got, .. } => CountMismatch {
                expected,
                got,
                previous: p,
            },
            Mismatch {
                seq,
                field,
                sent,
                got,
                ..
            } => Mismatch {
                seq,
                field,
                sent,
                got,
                previous: p,
            },
            other => other,
        }
    }

    /// The step that failed.
    pub fn step(&self) -> Option<Step> {
        use MissionError::*;
        match self {
            BadConfig { .. } | InvalidMission(_) => None,
            Rejected { step, .. }
            | Timeout { step, .. }
            | Deadline { step, .. }
            | VehicleRebooted { step, .. }
            | Protocol { step, .. }
            | Link { step, .. } => Some(*step),
            CountMismatch { .. } | Mismatch { .. } => Some(Step::Verify),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejected_names_the_result_step_item_and_what_stays() {
        let e = MissionError::rejected(
            Step::Count,
            MavMissionResult::MAV_MISSION_NO_SPACE,
            None,
            PreviousMission::Intact,
        );
        assert_eq!(
            e.to_string(),
            "upload: MISSION_COUNT (waiting for the first request): vehicle answered \
             MAV_MISSION_NO_SPACE (mission too long for it); the vehicle's previous mission is \
             still in place"
        );
        let e = MissionError::rejected(
            Step::Items,
            MavMissionResult::MAV_MISSION_INVALID_PARAM5_X,
            Some(7),
            PreviousMission::MaybeChanged,
        );
        assert_eq!(e.invalid_param(), Some(5));
        assert_eq!(e.step(), Some(Step::Items));
        assert_eq!(e.previous(), Some(PreviousMission::MaybeChanged));
        let s = e.to_string();
        assert!(
            s.contains("MAV_MISSION_INVALID_PARAM5_X (param5 out of range) at item 7"),
            "{s}"
        );
        let t = MissionError::Timeout {
            step: Step::DownloadItems,
            seq: None,
            silent: Duration::from_secs(9),
            resends: 3,
            previous: PreviousMission::Intact,
        };
        assert_eq!(
            t.with_previous(PreviousMission::Replaced).previous(),
            Some(PreviousMission::Replaced)
        );
    }
}
