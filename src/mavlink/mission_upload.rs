//! The mission protocol, vehicle side driven, as explicit state machines with an async driver.
//!
//! [`UploadMachine`] and [`DownloadMachine`] are pure: `step(event) -> actions`, no socket, no
//! clock (timer expiries are events), so every path is unit-tested without a network. The async
//! functions [`upload`], [`download`], [`clear`] and [`set_current`] drive them over a [`Link`].
//!
//! Upload, beyond the MAVLink spec's client (and MAVSDK's, QGC's, MAVProxy's):
//! - MISSION_COUNT is resent on the short timer until the first request arrives.
//! - Retransmission runs on our own short timer: every `item_timeout` without a new request the
//!   pending item (the one the vehicle asked for last) is resent, followed in order by the ones
//!   after it up to one past the highest sent (`speculative_next`: two items, one more per
//!   timeout, up to 32 while the vehicle answers without progress, 4 while it is silent): ArduPilot stores the item whose seq it waits for whenever it comes and
//!   NACKs any other with a harmless INVALID_SEQUENCE, PX4 ignores out-of-sequence items, so when
//!   the vehicle's request was the datagram lost, the upload moves on without waiting for the
//!   vehicle's own 1 s re-request. Success is ACCEPTED after every item was requested; if the
//!   last item went out in a burst before its request, ACCEPTED counts only after a read-back.
//! - MISSION_REQUEST and MISSION_REQUEST_INT are both answered with MISSION_ITEM_INT; a duplicate
//!   request for the pending item is answered again, older (stale) requests and requests beyond
//!   anything sent + 1 are ignored, as are messages of another mission_type.
//! - INVALID_SEQUENCE NACKs are tolerated (ArduPilot sends them for duplicated items); every
//!   other MAV_MISSION_RESULT ends the upload with its own error variant.
//! - The retry budget counts silence, not loss: a step fails when nothing of this transfer was
//!   heard from the vehicle for `(retries + 1)` × its passive timeout (count/ack timeout, the
//!   spec's 1500 ms), while resends go out every `item_timeout` meanwhile. A 30 %-lossy link
//!   therefore slows the upload down but does not end it; a silent vehicle ends it in bounded
//!   time. An overall deadline bounds everything.
//! - A lost final ACK is settled by reading the mission back; a vehicle reboot mid-upload is
//!   detected (time_boot_ms going backwards) and the upload restarted from MISSION_COUNT.
//! - Success is ACCEPTED after every item was requested, then (by default) a download compared
//!   item by item within the encoding's precision (ArduPilot: seq 0 is home and is skipped).

// ArduPilot requests items with the deprecated MISSION_REQUEST, and MISSION_SET_CURRENT is the
// fallback for vehicles without MAV_CMD_DO_SET_MISSION_CURRENT: both must be spoken here.
#![allow(deprecated)]

use super::transport::{Link, LinkError, Received};
use crate::autopilot::Autopilot;
use ::mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MavResult, MISSION_ACK_DATA,
    MISSION_CLEAR_ALL_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
    MISSION_REQUEST_LIST_DATA, MISSION_SET_CURRENT_DATA,
};
use std::fmt;
use std::time::Duration;
use thiserror::Error;
use tokio::sync::broadcast;

/// Most items sent in one resend burst (see [`UploadConfig::speculative_next`]).
pub const SPECULATION_WINDOW: u16 = 32;
/// Most items in a resend burst while the vehicle says nothing at all.
pub const SILENT_BURST: u16 = 4;

/// Timeouts, retry budget and options of the mission protocol.
#[derive(Debug, Clone)]
pub struct UploadConfig {
    /// Passive wait for the first request after MISSION_COUNT (and for MISSION_COUNT after
    /// MISSION_REQUEST_LIST), the unit of that step's silence budget. Spec default 1500 ms.
    /// COUNT itself is resent every `item_timeout` meanwhile.
    pub count_timeout: Duration,
    /// Passive wait for the final MISSION_ACK, and the unit of the silence budget while items
    /// flow. Spec default 1500 ms.
    pub ack_timeout: Duration,
    /// Resend period of the pending item (upload) or of outstanding requests (download).
    /// Spec default 250 ms.
    pub item_timeout: Duration,
    /// A step fails after `(retries + 1)` passive timeouts without any message of this transfer
    /// from the vehicle. Spec default 5.
    pub retries: u32,
    /// Overall bound of one call (upload including its verification, or a download). `None`:
    /// 30 s + 0.5 s per item.
    pub deadline: Option<Duration>,
    /// Download the mission after the upload and compare it item by item.
    pub verify: bool,
    /// On a resend, also send the items after the pending one, up to one past the highest sent
    /// and at most [`SPECULATION_WINDOW`] in all (see the module notes).
    pub speculative_next: bool,
    /// Outstanding MISSION_REQUEST_INTs during a download.
    pub download_window: u16,
    /// Uploads restarted after a detected vehicle reboot before giving up.
    pub max_restarts: u32,
    pub mission_type: MavMissionType,
    /// How long to wait for the target's HEARTBEAT if the link has not seen it yet.
    pub target_timeout: Duration,
}

impl Default for UploadConfig {
    fn default() -> Self {
        Self {
            count_timeout: Duration::from_millis(1500),
            ack_timeout: Duration::from_millis(1500),
            item_timeout: Duration::from_millis(250),
            retries: 5,
            deadline: None,
            verify: true,
            speculative_next: true,
            download_window: 8,
            max_restarts: 2,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            target_timeout: Duration::from_secs(5),
        }
    }
}

impl UploadConfig {
    /// Checks every field; errors name the field and the allowed range.
    pub fn validate(&self) -> Result<(), MissionError> {
        let check = |field: &'static str, d: Duration| {
            if d < Duration::from_millis(1) || d > Duration::from_secs(600) {
                Err(MissionError::BadConfig {
                    field,
                    value: format!("{d:?}"),
                    allowed: "1 ms ..= 600 s",
                })
            } else {
                Ok(())
            }
        };
        check("count_timeout", self.count_timeout)?;
        check("ack_timeout", self.ack_timeout)?;
        check("item_timeout", self.item_timeout)?;
        check("target_timeout", self.target_timeout)?;
        if let Some(d) = self.deadline {
            if d < Duration::from_millis(10) || d > Duration::from_secs(86_400) {
                return Err(MissionError::BadConfig {
                    field: "deadline",
                    value: format!("{d:?}"),
                    allowed: "10 ms ..= 24 h",
                });
            }
        }
        if self.retries > 1000 {
            return Err(MissionError::BadConfig {
                field: "retries",
                value: self.retries.to_string(),
                allowed: "0 ..= 1000",
            });
        }
        if self.download_window == 0 || self.download_window > 64 {
            return Err(MissionError::BadConfig {
                field: "download_window",
                value: self.download_window.to_string(),
                allowed: "1 ..= 64",
            });
        }
        if self.max_restarts > 10 {
            return Err(MissionError::BadConfig {
                field: "max_restarts",
                value: self.max_restarts.to_string(),
                allowed: "0 ..= 10",
            });
        }
        Ok(())
    }

    /// The overall deadline for a transfer of `items` items.
    pub fn deadline_for(&self, items: usize) -> Duration {
        self.deadline
            .unwrap_or(Duration::from_secs(30) + Duration::from_millis(500) * items as u32)
    }

    /// How often COUNT / REQUEST_LIST are resent while waiting for the first answer: the short
    /// timer (a duplicate COUNT before any item restarts the transfer at seq 0 on ArduPilot and
    /// PX4, so it is harmless), never slower than the passive timeout.
    fn resend_period(&self) -> Duration {
        self.item_timeout.min(self.count_timeout)
    }

    fn silence_budget(&self, passive: Duration) -> Duration {
        passive * (self.retries + 1)
    }
}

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

/// Every way a mission operation ends badly. Each MAV_MISSION_RESULT has its own variant.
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
    #[error("{step}: vehicle answered MAV_MISSION_ERROR (generic failure){}; {previous}", at(*seq))]
    VehicleError {
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle answered MAV_MISSION_UNSUPPORTED_FRAME{}; {previous}", at(*seq))]
    UnsupportedFrame {
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle answered MAV_MISSION_UNSUPPORTED (command not supported){}; {previous}", at(*seq))]
    Unsupported {
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle answered MAV_MISSION_NO_SPACE (mission too long for it){}; {previous}", at(*seq))]
    NoSpace {
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle answered MAV_MISSION_INVALID{}; {previous}", at(*seq))]
    Invalid {
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle answered MAV_MISSION_INVALID_PARAM{param} (param{param} out of range){}; {previous}", at(*seq))]
    InvalidParam {
        step: Step,
        param: u8,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle answered MAV_MISSION_INVALID_SEQUENCE{}; {previous}", at(*seq))]
    InvalidSequence {
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle answered MAV_MISSION_DENIED (busy with another transfer, or another uploader){}; {previous}", at(*seq))]
    Denied {
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle cancelled the transfer (MAV_MISSION_OPERATION_CANCELLED, e.g. its own timeout){}; {previous}", at(*seq))]
    Cancelled {
        step: Step,
        seq: Option<u16>,
        previous: PreviousMission,
    },
    #[error("{step}: vehicle answered unknown MAV_MISSION_RESULT {code}; {previous}")]
    UnknownResult {
        step: Step,
        code: u32,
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

impl MissionError {
    /// What the failure left on the vehicle, when known.
    pub fn previous(&self) -> Option<PreviousMission> {
        use MissionError::*;
        match self {
            BadConfig { .. } | InvalidMission(_) => Some(PreviousMission::Intact),
            VehicleError { previous, .. }
            | UnsupportedFrame { previous, .. }
            | Unsupported { previous, .. }
            | NoSpace { previous, .. }
            | Invalid { previous, .. }
            | InvalidParam { previous, .. }
            | InvalidSequence { previous, .. }
            | Denied { previous, .. }
            | Cancelled { previous, .. }
            | UnknownResult { previous, .. }
            | Timeout { previous, .. }
            | Deadline { previous, .. }
            | VehicleRebooted { previous, .. }
            | Protocol { previous, .. }
            | CountMismatch { previous, .. }
            | Mismatch { previous, .. } => Some(*previous),
            Link { .. } => None,
        }
    }

    /// The step that failed.
    pub fn step(&self) -> Option<Step> {
        use MissionError::*;
        match self {
            BadConfig { .. } | InvalidMission(_) => None,
            VehicleError { step, .. }
            | UnsupportedFrame { step, .. }
            | Unsupported { step, .. }
            | NoSpace { step, .. }
            | Invalid { step, .. }
            | InvalidParam { step, .. }
            | InvalidSequence { step, .. }
            | Denied { step, .. }
            | Cancelled { step, .. }
            | UnknownResult { step, .. }
            | Timeout { step, .. }
            | Deadline { step, .. }
            | VehicleRebooted { step, .. }
            | Protocol { step, .. }
            | Link { step, .. } => Some(*step),
            CountMismatch { .. } | Mismatch { .. } => Some(Step::Verify),
        }
    }
}

/// The error for a NACK (any MAV_MISSION_RESULT but ACCEPTED).
pub fn nack_error(
    step: Step,
    result: MavMissionResult,
    seq: Option<u16>,
    previous: PreviousMission,
) -> MissionError {
    use MavMissionResult::*;
    use MissionError as E;
    let p = |n: u8| E::InvalidParam {
        step,
        param: n,
        seq,
        previous,
    };
    match result {
        MAV_MISSION_ERROR => E::VehicleError {
            step,
            seq,
            previous,
        },
        MAV_MISSION_UNSUPPORTED_FRAME => E::UnsupportedFrame {
            step,
            seq,
            previous,
        },
        MAV_MISSION_UNSUPPORTED => E::Unsupported {
            step,
            seq,
            previous,
        },
        MAV_MISSION_NO_SPACE => E::NoSpace {
            step,
            seq,
            previous,
        },
        MAV_MISSION_INVALID => E::Invalid {
            step,
            seq,
            previous,
        },
        MAV_MISSION_INVALID_PARAM1 => p(1),
        MAV_MISSION_INVALID_PARAM2 => p(2),
        MAV_MISSION_INVALID_PARAM3 => p(3),
        MAV_MISSION_INVALID_PARAM4 => p(4),
        MAV_MISSION_INVALID_PARAM5_X => p(5),
        MAV_MISSION_INVALID_PARAM6_Y => p(6),
        MAV_MISSION_INVALID_PARAM7 => p(7),
        MAV_MISSION_INVALID_SEQUENCE => E::InvalidSequence {
            step,
            seq,
            previous,
        },
        MAV_MISSION_DENIED => E::Denied {
            step,
            seq,
            previous,
        },
        MAV_MISSION_OPERATION_CANCELLED => E::Cancelled {
            step,
            seq,
            previous,
        },
        MAV_MISSION_ACCEPTED => E::UnknownResult {
            step,
            code: 0,
            previous,
        },
    }
}

/// Input of a state machine.
#[derive(Debug, Clone, Copy)]
pub enum Event<'a> {
    Start,
    /// The timer last armed expired.
    Timeout,
    /// A message from the target autopilot, addressed to us (or broadcast).
    Message(&'a MavMessage),
    /// The vehicle rebooted (its time_boot_ms went backwards).
    Rebooted,
}

/// Output of a state machine.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // short-lived, one per event: boxing buys nothing
pub enum Action<T> {
    Send(MavMessage),
    /// (Re)arm the single timer; replaces the previous one.
    Arm(Duration),
    Finish(Result<T, MissionError>),
}

/// How the upload's final acknowledgement went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AckState {
    Accepted,
    /// Every item was requested but the final MISSION_ACK never came: settle by reading back.
    Missing,
}

/// Result of the upload machine (before verification).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UploadOutcome {
    pub ack: AckState,
    pub opaque_id: u32,
    /// Messages we resent: COUNT repeats, item resends on our timer, answers to duplicate
    /// requests.
    pub resends: u32,
    pub nacks_tolerated: u32,
    pub restarts: u32,
    /// ACCEPTED came before the last item was requested (it went out in a resend burst): the
    /// upload counts only after a read-back matches.
    pub verify_required: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum UpState {
    Idle,
    Count,
    Items,
    FinalAck,
    Done,
}

/// The upload state machine. Pure: feed it [`Event`]s, perform the [`Action`]s it returns.
#[derive(Debug, Clone)]
pub struct UploadMachine {
    items: Vec<MISSION_ITEM_INT_DATA>,
    target: (u8, u8),
    autopilot: Option<Autopilot>,
    cfg: UploadConfig,
    state: UpState,
    /// Highest seq the vehicle has requested in this attempt.
    requested_max: Option<u16>,
    /// Highest seq we have sent in this attempt.
    sent_max: Option<u16>,
    /// Silence (no transfer message from the vehicle) accumulated from timer expiries.
    silent: Duration,
    /// Time spent in FinalAck.
    in_final: Duration,
    final_resent: bool,
    armed: Duration,
    resends: u32,
    nacks_tolerated: u32,
    restarts: u32,
    count_sent: bool,
    /// An ERROR NACK seen while waiting for the first request.
    count_nack: Option<MavMissionResult>,
    /// Items per resend burst (2 after progress, +1 per timeout in which the vehicle answered).
    burst: u16,
    /// A message of this transfer arrived since the last timeout.
    heard: bool,
    /// ArduPilot answered MISSION_COUNT with NO_SPACE since the last timeout.
    no_space: bool,
    /// ArduPilot said "Only 0 items are supported" since the last timeout: it is still booting
    /// (its mission storage is not up yet), so its NO_SPACE is transient.
    booting: bool,
}

impl UploadMachine {
    /// Checks the items (seq 0..n-1, mission_type, at most 65535) and fills in the target and
    /// mission_type fields.
    pub fn new(
        items: &[MISSION_ITEM_INT_DATA],
        target: (u8, u8),
        autopilot: Option<Autopilot>,
        cfg: &UploadConfig,
    ) -> Result<Self, MissionError> {
        cfg.validate()?;
        if items.len() > usize::from(u16::MAX) {
            return Err(MissionError::InvalidMission(format!(
                "{} items, at most 65535 fit MISSION_COUNT",
                items.len()
            )));
        }
        let mut own = items.to_vec();
        for (i, it) in own.iter_mut().enumerate() {
            if usize::from(it.seq) != i {
                return Err(MissionError::InvalidMission(format!(
                    "item at position {i} has seq {} (must be 0..n-1 in order)",
                    it.seq
                )));
            }
            if it.mission_type != cfg.mission_type {
                return Err(MissionError::InvalidMission(format!(
                    "item {i} has mission_type {:?}, the transfer is {:?}",
                    it.mission_type, cfg.mission_type
                )));
            }
            if [it.param1, it.param2, it.param3, it.param4, it.z]
                .iter()
                .any(|v| v.is_infinite())
            {
                return Err(MissionError::InvalidMission(format!(
                    "item {i} has an infinite param or z (NaN is allowed, infinity is not)"
                )));
            }
            it.target_system = target.0;
            it.target_component = target.1;
        }
        Ok(Self {
            items: own,
            target,
            autopilot,
            cfg: cfg.clone(),
            state: UpState::Idle,
            requested_max: None,
            sent_max: None,
            silent: Duration::ZERO,
            in_final: Duration::ZERO,
            final_resent: false,
            armed: Duration::ZERO,
            resends: 0,
            nacks_tolerated: 0,
            restarts: 0,
            count_sent: false,
            count_nack: None,
            burst: 2,
            heard: false,
            no_space: false,
            booting: false,
        })
    }

    /// The items as they go on the wire.
    pub fn items(&self) -> &[MISSION_ITEM_INT_DATA] {
        &self.items
    }

    pub fn is_done(&self) -> bool {
        self.state == UpState::Done
    }

    fn count(&self) -> u16 {
        self.items.len() as u16
    }

    /// What a failure now would leave on the vehicle.
    pub fn previous(&self) -> PreviousMission {
        // ArduPilot truncates its mission to the new count when MISSION_COUNT arrives, then
        // writes items in place; PX4 fills an inactive slot.
        if !self.count_sent {
            return PreviousMission::Intact;
        }
        match self.autopilot {
            Some(a) if a.atomic_upload() => PreviousMission::Intact,
            _ => PreviousMission::MaybeChanged,
        }
    }

    fn step_name(&self) -> Step {
        match self.state {
            UpState::Idle | UpState::Count => Step::Count,
            UpState::Items => Step::Items,
            UpState::FinalAck | UpState::Done => Step::FinalAck,
        }
    }

    /// The error for the overall deadline passing now.
    pub fn deadline_error(&self, deadline: Duration) -> MissionError {
        MissionError::Deadline {
            step: self.step_name(),
            deadline,
            previous: self.previous(),
        }
    }

    fn count_msg(&self) -> MavMessage {
        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.count(),
            target_system: self.target.0,
            target_component: self.target.1,
            mission_type: self.cfg.mission_type,
            opaque_id: 0,
        })
    }

    fn item_msg(&mut self, seq: u16) -> MavMessage {
        self.sent_max = Some(self.sent_max.map_or(seq, |m| m.max(seq)));
        MavMessage::MISSION_ITEM_INT(self.items[usize::from(seq)].clone())
    }

    fn arm(&mut self, out: &mut Vec<Action<UploadOutcome>>, d: Duration) {
        self.armed = d;
        out.push(Action::Arm(d));
    }

    fn finish(
        &mut self,
        out: &mut Vec<Action<UploadOutcome>>,
        r: Result<UploadOutcome, MissionError>,
    ) {
        self.state = UpState::Done;
        out.push(Action::Finish(r));
    }

    fn outcome(&self, ack: AckState, opaque_id: u32) -> UploadOutcome {
        UploadOutcome {
            ack,
            opaque_id,
            resends: self.resends,
            nacks_tolerated: self.nacks_tolerated,
            restarts: self.restarts,
            verify_required: false,
        }
    }

    fn start_count(&mut self, out: &mut Vec<Action<UploadOutcome>>) {
        self.state = UpState::Count;
        self.requested_max = None;
        self.sent_max = None;
        self.silent = Duration::ZERO;
        self.in_final = Duration::ZERO;
        self.final_resent = false;
        self.count_sent = true;
        self.count_nack = None;
        out.push(Action::Send(self.count_msg()));
        let t = self.cfg.resend_period();
        self.arm(out, t);
    }

    /// Advances the machine by one event.
    pub fn step(&mut self, ev: Event<'_>) -> Vec<Action<UploadOutcome>> {
        let mut out = Vec::new();
        if self.state == UpState::Done {
            return out;
        }
        match ev {
            Event::Start => {
                if self.state == UpState::Idle {
                    self.start_count(&mut out);
                }
            }
            Event::Rebooted => {
                if self.state == UpState::Idle {
                    return out;
                }
                if self.restarts >= self.cfg.max_restarts {
                    let e = MissionError::VehicleRebooted {
                        step: self.step_name(),
                        restarts: self.restarts + 1,
                        previous: self.previous(),
                    };
                    self.finish(&mut out, Err(e));
                } else {
                    self.restarts += 1;
                    self.start_count(&mut out);
                }
            }
            Event::Timeout => self.on_timeout(&mut out),
            Event::Message(m) => self.on_message(m, &mut out),
        }
        out
    }

    fn on_timeout(&mut self, out: &mut Vec<Action<UploadOutcome>>) {
        self.silent += self.armed;
        match self.state {
            UpState::Idle | UpState::Done => {}
            UpState::Count => {
                if self.no_space && !self.booting {
                    // A NO_SPACE not explained by a vehicle still booting: the mission is too
                    // long for it.
                    let e = nack_error(
                        Step::Count,
                        MavMissionResult::MAV_MISSION_NO_SPACE,
                        None,
                        PreviousMission::Intact,
                    );
                    return self.finish(out, Err(e));
                }
                self.no_space = false;
                self.booting = false;
                if self.silent >= self.cfg.silence_budget(self.cfg.count_timeout) {
                    let e = match self.count_nack {
                        Some(r) => nack_error(Step::Count, r, None, PreviousMission::Intact),
                        None => MissionError::Timeout {
                            step: Step::Count,
                            seq: None,
                            silent: self.silent,
                            resends: self.resends,
                            previous: self.previous(),
                        },
                    };
                    return self.finish(out, Err(e));
                }
                self.resends += 1;
                out.push(Action::Send(self.count_msg()));
                let t = self.cfg.resend_period();
                self.arm(out, t);
            }
            UpState::Items => {
                let budget = self.cfg.silence_budget(self.cfg.ack_timeout);
                if self.sent_max == Some(self.count() - 1) && self.silent >= budget {
                    // The last item went out in a burst and the vehicle fell silent for the
                    // whole budget (a vehicle still receiving would have re-requested): it may
                    // have completed with its ACK lost. Settle by reading back.
                    let mut o = self.outcome(AckState::Missing, 0);
                    o.verify_required = true;
                    return self.finish(out, Ok(o));
                }
                if self.silent >= budget {
                    let e = MissionError::Timeout {
                        step: Step::Items,
                        seq: self.requested_max,
                        silent: self.silent,
                        resends: self.resends,
                        previous: self.previous(),
                    };
                    return self.finish(out, Err(e));
                }
                // The vehicle waits for some seq in pending ..= sent_max + 1 (it can't have
                // stored what we never sent). Send that range in order, capped: whichever item
                // it waits for arrives first, and the ones after it are then in order too. The
                // range grows by one per silent timeout, so two lost requests in a row cost two
                // short timeouts, not the vehicle's own re-request. The last item goes out
                // unrequested only once everything before it was sent; an ACCEPTED after that
                // is then only believed after reading the mission back.
                // The burst grows to 32 only while the vehicle answers (NACKs, repeated requests)
                // without progressing; a silent vehicle (rebooting, out of range, or ignoring
                // out-of-sequence items like PX4) gets at most 4 items per timeout, not a flood
                // a slow radio could not carry.
                let pending = self.requested_max.unwrap_or(0);
                let mut hi = pending;
                if self.cfg.speculative_next && self.count() >= 2 {
                    let top = self.sent_max.map_or(pending, |m| m.saturating_add(1));
                    hi = top
                        .min(self.count() - 1)
                        .min(pending.saturating_add(self.burst - 1))
                        .max(pending);
                }
                for seq in pending..=hi {
                    self.resends += 1;
                    let m = self.item_msg(seq);
                    out.push(Action::Send(m));
                }
                // Next burst: one wider, up to the full window while the vehicle answers, up
                // to SILENT_BURST while it says nothing.
                let cap = if self.heard {
                    SPECULATION_WINDOW
                } else {
                    SILENT_BURST
                };
                if self.burst < cap {
                    self.burst += 1;
                }
                self.heard = false;
                let t = self.cfg.item_timeout;
                self.arm(out, t);
            }
            UpState::FinalAck => {
                self.in_final += self.armed;
                if self.in_final >= self.cfg.ack_timeout {
                    // Every item was requested and sent; the ACK is lost or never sent.
                    let o = self.outcome(AckState::Missing, 0);
                    return self.finish(out, Ok(o));
                }
                // PX4 re-ACKs a duplicate last item; others ignore or NACK it harmlessly.
                self.resends += 1;
                self.final_resent = true;
                let last = self.count() - 1;
                let m = self.item_msg(last);
                out.push(Action::Send(m));
                let t = self.cfg.item_timeout.min(self.cfg.ack_timeout);
                self.arm(out, t);
            }
        }
    }

    fn on_request(&mut self, seq: u16, out: &mut Vec<Action<UploadOutcome>>) {
        if seq >= self.count() {
            return; // beyond the mission: ignore (a stale request of a longer mission)
        }
        let limit = self.sent_max.map_or(0, |m| m.saturating_add(1));
        if seq > limit {
            return; // beyond the next item: ignore
        }
        match self.requested_max {
            Some(r) if seq < r => return, // stale: the vehicle already asked for a later one
            Some(r) if seq == r => {
                self.resends += 1; // duplicate request: answer again
                self.silent = Duration::ZERO;
            }
            _ => {
                self.requested_max = Some(seq);
                self.silent = Duration::ZERO;
                self.burst = 2;
                self.heard = false; // progress, not "answering without progress"
            }
        }
        let m = self.item_msg(seq);
        out.push(Action::Send(m));
        if seq == self.count() - 1 {
            if self.state != UpState::FinalAck {
                self.state = UpState::FinalAck;
                self.in_final = Duration::ZERO;
            }
            let t = self.cfg.item_timeout.min(self.cfg.ack_timeout);
            self.arm(out, t);
        } else {
            self.state = UpState::Items;
            let t = self.cfg.item_timeout;
            self.arm(out, t);
        }
    }

    fn on_message(&mut self, m: &MavMessage, out: &mut Vec<Action<UploadOutcome>>) {
        let mt = self.cfg.mission_type;
        self.heard |= match m {
            MavMessage::MISSION_REQUEST_INT(r) => r.mission_type == mt,
            MavMessage::MISSION_REQUEST(r) => r.mission_type == mt,
            MavMessage::MISSION_ACK(a) => a.mission_type == mt,
            _ => false,
        };
        match m {
            MavMessage::MISSION_REQUEST_INT(r)
                if r.mission_type == mt && self.state != UpState::Idle =>
            {
                self.on_request(r.seq, out)
            }
            MavMessage::MISSION_REQUEST(r)
                if r.mission_type == mt && self.state != UpState::Idle =>
            {
                self.on_request(r.seq, out)
            }
            MavMessage::MISSION_ACK(a) if a.mission_type == mt => self.on_ack(a, out),
            MavMessage::STATUSTEXT(t) if self.state == UpState::Count => {
                let n = t.text.iter().position(|&b| b == 0).unwrap_or(t.text.len());
                if t.text[..n].starts_with(b"Only 0 items are supported") {
                    self.booting = true;
                }
            }
            _ => {}
        }
    }

    fn on_ack(&mut self, a: &MISSION_ACK_DATA, out: &mut Vec<Action<UploadOutcome>>) {
        use MavMissionResult::*;
        match (self.state, a.mavtype) {
            (UpState::Idle | UpState::Done, _) => {}
            (UpState::Count, MAV_MISSION_ACCEPTED) => {
                if self.count() == 0 {
                    let o = self.outcome(AckState::Accepted, a.opaque_id);
                    self.finish(out, Ok(o));
                }
                // count > 0: a stale ACK of an earlier transfer; nothing was requested yet.
            }
            (UpState::Items, MAV_MISSION_ACCEPTED) if self.sent_max == Some(self.count() - 1) => {
                // Our resend burst carried the last item before its request arrived: every
                // item went out in order, but the vehicle's word alone is not enough.
                let mut o = self.outcome(AckState::Accepted, a.opaque_id);
                o.verify_required = true;
                self.finish(out, Ok(o));
            }
            (UpState::Items, MAV_MISSION_ACCEPTED) => {
                let e = MissionError::Protocol {
                    step: Step::Items,
                    detail: format!(
                        "MISSION_ACK ACCEPTED before every item was requested (highest requested {:?} of {})",
                        self.requested_max,
                        self.count()
                    ),
                    previous: PreviousMission::MaybeChanged,
                };
                self.finish(out, Err(e));
            }
            (UpState::FinalAck, MAV_MISSION_ACCEPTED) => {
                let o = self.outcome(AckState::Accepted, a.opaque_id);
                self.finish(out, Ok(o));
            }
            (_, MAV_MISSION_INVALID_SEQUENCE) => {
                // ArduPilot answers duplicated/out-of-order items with it; not fatal.
                self.nacks_tolerated += 1;
                self.silent = Duration::ZERO;
            }
            (UpState::FinalAck, r) if r == MAV_MISSION_ERROR || self.final_resent => {
                // ArduPilot answers an item after its upload completed (our resend, or a
                // duplicated datagram overtaking the ACK) with ERROR: ambiguous. Keep waiting
                // for the ACK; without one the final-ACK timeout settles by reading back.
                // Not vehicle activity: the silence budget keeps running.
                self.nacks_tolerated += 1;
            }
            (UpState::Items, MAV_MISSION_ERROR) if self.sent_max == Some(self.count() - 1) => {
                // The same, after a resend burst carried the last item.
                self.nacks_tolerated += 1;
            }
            (UpState::Items, MAV_MISSION_ERROR) if self.restarts < self.cfg.max_restarts => {
                // ArduPilot answers items with ERROR when no upload is in progress: it
                // rebooted or gave up. Start over (within the restart budget); a vehicle that
                // keeps failing is reported below.
                tracing::warn!(
                    "vehicle answered MAV_MISSION_ERROR at item {:?}: restarting the upload",
                    self.requested_max
                );
                self.restarts += 1;
                self.start_count(out);
            }
            (UpState::Count, MAV_MISSION_NO_SPACE)
                if self.autopilot == Some(Autopilot::Ardupilot) =>
            {
                // ArduCopter answers every MISSION_COUNT with NO_SPACE while it boots (then
                // STATUSTEXT "Only 0 items are supported"); seen on 4.5.7 SITL until about 2 s
                // after "ArduPilot Ready". Decided at the next resend: booting, COUNT goes out
                // again (bounded by this step's silence budget, the NACK reported when it runs
                // out); not booting, the NO_SPACE stands.
                self.nacks_tolerated += 1;
                self.no_space = true;
                self.count_nack = Some(MAV_MISSION_NO_SPACE);
            }
            (UpState::Count, MAV_MISSION_ERROR) => {
                // A late ERROR for an item of the previous transfer (or of this one before a
                // restart), or PX4's "busy": keep resending COUNT; if the budget runs out, this
                // NACK is the error reported.
                self.nacks_tolerated += 1;
                self.count_nack = Some(MAV_MISSION_ERROR);
            }
            (state, result) => {
                let (step, previous) = match state {
                    // The vehicle refused the count: nothing was replaced.
                    UpState::Count => (Step::Count, PreviousMission::Intact),
                    UpState::Items => (Step::Items, self.previous()),
                    _ => (Step::FinalAck, self.previous()),
                };
                let e = nack_error(step, result, self.requested_max, previous);
                self.finish(out, Err(e));
            }
        }
    }
}

/// Result of the download machine.
#[derive(Debug, Clone, PartialEq)]
pub struct Downloaded {
    pub items: Vec<MISSION_ITEM_INT_DATA>,
    pub opaque_id: u32,
    pub resends: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DownState {
    Idle,
    List,
    Items,
    Done,
}

/// The download state machine: MISSION_REQUEST_LIST → MISSION_COUNT → pipelined
/// MISSION_REQUEST_INT (up to `download_window` outstanding) → MISSION_ACK(ACCEPTED).
#[derive(Debug, Clone)]
pub struct DownloadMachine {
    target: (u8, u8),
    cfg: UploadConfig,
    state: DownState,
    count: u16,
    opaque_id: u32,
    got: Vec<Option<MISSION_ITEM_INT_DATA>>,
    /// Next seq never requested yet.
    next_new: u16,
    received: usize,
    silent: Duration,
    armed: Duration,
    resends: u32,
    last_nack: Option<MavMissionResult>,
}

impl DownloadMachine {
    pub fn new(target: (u8, u8), cfg: &UploadConfig) -> Result<Self, MissionError> {
        cfg.validate()?;
        Ok(Self {
            target,
            cfg: cfg.clone(),
            state: DownState::Idle,
            count: 0,
            opaque_id: 0,
            got: Vec::new(),
            next_new: 0,
            received: 0,
            silent: Duration::ZERO,
            armed: Duration::ZERO,
            resends: 0,
            last_nack: None,
        })
    }

    pub fn is_done(&self) -> bool {
        self.state == DownState::Done
    }

    pub fn deadline_error(&self, deadline: Duration) -> MissionError {
        MissionError::Deadline {
            step: self.step_name(),
            deadline,
            previous: PreviousMission::Intact,
        }
    }

    fn step_name(&self) -> Step {
        match self.state {
            DownState::Idle | DownState::List => Step::DownloadCount,
            _ => Step::DownloadItems,
        }
    }

    fn list_msg(&self) -> MavMessage {
        MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: self.target.0,
            target_component: self.target.1,
            mission_type: self.cfg.mission_type,
        })
    }

    fn req_msg(&self, seq: u16) -> MavMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: self.target.0,
            target_component: self.target.1,
            mission_type: self.cfg.mission_type,
        })
    }

    fn ack_msg(&self) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: self.target.0,
            target_component: self.target.1,
            mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type: self.cfg.mission_type,
            opaque_id: 0,
        })
    }

    fn arm(&mut self, out: &mut Vec<Action<Downloaded>>, d: Duration) {
        self.armed = d;
        out.push(Action::Arm(d));
    }

    fn finish(&mut self, out: &mut Vec<Action<Downloaded>>, r: Result<Downloaded, MissionError>) {
        self.state = DownState::Done;
        out.push(Action::Finish(r));
    }

    fn complete(&mut self, out: &mut Vec<Action<Downloaded>>) {
        out.push(Action::Send(self.ack_msg()));
        let items = self.got.iter().flatten().cloned().collect();
        let d = Downloaded {
            items,
            opaque_id: self.opaque_id,
            resends: self.resends,
        };
        self.finish(out, Ok(d));
    }

    fn outstanding(&self) -> usize {
        (0..self.next_new)
            .filter(|&s| self.got[usize::from(s)].is_none())
            .count()
    }

    fn fill_window(&mut self, out: &mut Vec<Action<Downloaded>>) {
        let window = usize::from(self.cfg.download_window);
        let mut outstanding = self.outstanding();
        while outstanding < window && self.next_new < self.count {
            out.push(Action::Send(self.req_msg(self.next_new)));
            self.next_new += 1;
            outstanding += 1;
        }
    }

    pub fn step(&mut self, ev: Event<'_>) -> Vec<Action<Downloaded>> {
        let mut out = Vec::new();
        match (self.state, ev) {
            (DownState::Done, _) => {}
            (DownState::Idle, Event::Start) => {
                self.state = DownState::List;
                out.push(Action::Send(self.list_msg()));
                let t = self.cfg.resend_period();
                self.arm(&mut out, t);
            }
            (DownState::Idle, _) => {}
            (_, Event::Start) => {}
            (_, Event::Rebooted) => {
                // Restart the listing: what the vehicle holds after a reboot is what counts.
                self.state = DownState::Idle;
                self.got.clear();
                self.next_new = 0;
                self.received = 0;
                self.resends += 1;
                return self.step(Event::Start);
            }
            (state, Event::Timeout) => {
                self.silent += self.armed;
                let passive = if state == DownState::List {
                    self.cfg.count_timeout
                } else {
                    self.cfg.ack_timeout
                };
                if self.silent >= self.cfg.silence_budget(passive) {
                    let first_missing = self.got.iter().position(Option::is_none).map(|p| p as u16);
                    let e = match self.last_nack {
                        Some(r) => {
                            nack_error(self.step_name(), r, first_missing, PreviousMission::Intact)
                        }
                        None => MissionError::Timeout {
                            step: self.step_name(),
                            seq: first_missing,
                            silent: self.silent,
                            resends: self.resends,
                            previous: PreviousMission::Intact,
                        },
                    };
                    self.finish(&mut out, Err(e));
                    return out;
                }
                self.resends += 1;
                if state == DownState::List {
                    out.push(Action::Send(self.list_msg()));
                    let t = self.cfg.resend_period();
                    self.arm(&mut out, t);
                } else {
                    // Re-request the missing ones among those already asked for.
                    let window = usize::from(self.cfg.download_window);
                    let missing: Vec<u16> = (0..self.next_new)
                        .filter(|&s| self.got[usize::from(s)].is_none())
                        .take(window)
                        .collect();
                    for s in missing {
                        out.push(Action::Send(self.req_msg(s)));
                    }
                    self.fill_window(&mut out);
                    let t = self.cfg.item_timeout;
                    self.arm(&mut out, t);
                }
            }
            (state, Event::Message(m)) => self.on_message(state, m, &mut out),
        }
        out
    }

    fn on_message(&mut self, state: DownState, m: &MavMessage, out: &mut Vec<Action<Downloaded>>) {
        let mt = self.cfg.mission_type;
        match m {
            MavMessage::MISSION_COUNT(c) if c.mission_type == mt => {
                if state != DownState::List {
                    return; // duplicate COUNT
                }
                self.silent = Duration::ZERO;
                self.count = c.count;
                self.opaque_id = c.opaque_id;
                if c.count == 0 {
                    return self.complete(out);
                }
                self.got = vec![None; usize::from(c.count)];
                self.state = DownState::Items;
                self.fill_window(out);
                let t = self.cfg.item_timeout;
                self.arm(out, t);
            }
            MavMessage::MISSION_ITEM_INT(it) if it.mission_type == mt => {
                if state != DownState::Items || it.seq >= self.count {
                    return;
                }
                self.silent = Duration::ZERO;
                let slot = &mut self.got[usize::from(it.seq)];
                if slot.is_none() {
                    *slot = Some(it.clone());
                    self.received += 1;
                }
                if self.received == usize::from(self.count) {
                    return self.complete(out);
                }
                self.fill_window(out);
                let t = self.cfg.item_timeout;
                self.arm(out, t);
            }
            MavMessage::MISSION_ACK(a) if a.mission_type == mt => {
                use MavMissionResult::*;
                match a.mavtype {
                    MAV_MISSION_ACCEPTED | MAV_MISSION_INVALID_SEQUENCE => {} // stale or harmless
                    // Busy (an upload still in progress: ArduPilot DENIED, PX4 ERROR) or a
                    // late ERROR for an item of the upload just finished: keep asking until
                    // the silence budget ends, then report this NACK.
                    MAV_MISSION_ERROR | MAV_MISSION_DENIED => self.last_nack = Some(a.mavtype),
                    other => {
                        let e = nack_error(self.step_name(), other, None, PreviousMission::Intact);
                        self.finish(out, Err(e));
                    }
                }
            }
            _ => {}
        }
    }
}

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

/// Tracks the vehicle's boot clock to detect reboots.
#[derive(Debug, Default)]
struct RebootWatch {
    last_boot_ms: Option<u32>,
}

impl RebootWatch {
    /// True when `time_boot_ms` went backwards by more than a second.
    fn observe(&mut self, m: &MavMessage) -> bool {
        let t = match m {
            MavMessage::GLOBAL_POSITION_INT(d) => d.time_boot_ms,
            MavMessage::LOCAL_POSITION_NED(d) => d.time_boot_ms,
            MavMessage::ATTITUDE(d) => d.time_boot_ms,
            MavMessage::SYSTEM_TIME(d) => d.time_boot_ms,
            _ => return false,
        };
        let rebooted = matches!(self.last_boot_ms, Some(last) if t.saturating_add(1000) < last);
        self.last_boot_ms = Some(t);
        rebooted
    }
}

trait Machine {
    type Output;
    fn step(&mut self, ev: Event<'_>) -> Vec<Action<Self::Output>>;
    fn deadline_error(&self, deadline: Duration) -> MissionError;
    fn step_name_for_link(&self) -> Step;
}

impl Machine for UploadMachine {
    type Output = UploadOutcome;
    fn step(&mut self, ev: Event<'_>) -> Vec<Action<UploadOutcome>> {
        UploadMachine::step(self, ev)
    }
    fn deadline_error(&self, d: Duration) -> MissionError {
        UploadMachine::deadline_error(self, d)
    }
    fn step_name_for_link(&self) -> Step {
        self.step_name()
    }
}

impl Machine for DownloadMachine {
    type Output = Downloaded;
    fn step(&mut self, ev: Event<'_>) -> Vec<Action<Downloaded>> {
        DownloadMachine::step(self, ev)
    }
    fn deadline_error(&self, d: Duration) -> MissionError {
        DownloadMachine::deadline_error(self, d)
    }
    fn step_name_for_link(&self) -> Step {
        self.step_name()
    }
}

/// Whether a received message is from the target component and addressed to us.
fn relevant(link: &Link, target: (u8, u8), r: &Received) -> bool {
    let (h, m) = &**r;
    if h.system_id != u32::from(target.0) || h.component_id != target.1 {
        return false;
    }
    use ::mavlink::Message;
    match (m.target_system_id(), m.target_component_id()) {
        (Some(s), Some(c)) => link.is_for_us(s, c),
        _ => true,
    }
}

fn trace_send(m: MavMessage) -> MavMessage {
    tracing::trace!("mission send {m:?}");
    m
}

/// Runs a machine over the link until it finishes or `deadline` passes.
async fn drive<M: Machine>(
    link: &Link,
    target: (u8, u8),
    machine: &mut M,
    rx: &mut broadcast::Receiver<Received>,
    deadline: Duration,
    started: tokio::time::Instant,
) -> Result<M::Output, MissionError> {
    let end = started + deadline;
    let mut timer: Option<tokio::time::Instant> = None;
    let mut reboot = RebootWatch::default();
    let mut actions = machine.step(Event::Start);
    loop {
        for a in actions.drain(..) {
            match a {
                Action::Send(m) => match link.send(&trace_send(m)).await {
                    Ok(()) => {}
                    // A datagram that could not go out is a lost datagram: the timer resends.
                    Err(e @ (LinkError::NoPeer | LinkError::Send(_))) => {
                        tracing::debug!("mission message not sent: {e}");
                    }
                    Err(source) => {
                        return Err(MissionError::Link {
                            step: machine.step_name_for_link(),
                            source,
                        })
                    }
                },
                Action::Arm(d) => timer = Some(tokio::time::Instant::now() + d),
                Action::Finish(r) => return r,
            }
        }
        let wake = timer.map_or(end, |t| t.min(end));
        tokio::select! {
            _ = tokio::time::sleep_until(wake) => {
                if tokio::time::Instant::now() >= end {
                    return Err(machine.deadline_error(deadline));
                }
                timer = None;
                tracing::trace!("mission timeout");
                actions = machine.step(Event::Timeout);
            }
            r = rx.recv() => match r {
                Ok(msg) => {
                    if msg.0.system_id == u32::from(target.0)
                        && msg.0.component_id == target.1
                        && reboot.observe(&msg.1)
                    {
                        tracing::warn!("vehicle reboot detected (time_boot_ms went backwards)");
                        actions = machine.step(Event::Rebooted);
                    } else if relevant(link, target, &msg) {
                        tracing::trace!("mission recv {:?}", msg.1);
                        actions = machine.step(Event::Message(&msg.1));
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!("mission driver lagged, {n} messages skipped");
                }
                Err(broadcast::error::RecvError::Closed) => {
                    return Err(MissionError::Link {
                        step: machine.step_name_for_link(),
                        source: LinkError::Closed("link dropped".into()),
                    });
                }
            }
        }
    }
}

async fn target_of(
    link: &Link,
    cfg: &UploadConfig,
) -> Result<super::transport::Target, MissionError> {
    match link.target() {
        Some(t) => Ok(t),
        None => link
            .wait_for_target(cfg.target_timeout)
            .await
            .map_err(|source| MissionError::Link {
                step: Step::Target,
                source,
            }),
    }
}

/// What an upload did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct UploadReport {
    pub items: usize,
    /// Wall time of the upload and its verification.
    pub seconds: f64,
    /// Seconds of the upload alone (MISSION_COUNT to the final ACK).
    pub upload_seconds: f64,
    /// Messages resent (COUNT, items, download requests).
    pub retries: u32,
    /// The vehicle's mission was downloaded and matched what was sent.
    pub verified: bool,
    /// The final ACK's opaque_id (0: the vehicle gives none, e.g. ArduPilot).
    pub opaque_id: u32,
    pub ack: AckState,
    pub nacks_tolerated: u32,
    pub restarts: u32,
}

/// Uploads `items` (seq 0..n-1) to the link's target, then (if `cfg.verify`, and always when
/// the final ACK was lost) downloads and compares them.
pub async fn upload(
    link: &Link,
    items: &[MISSION_ITEM_INT_DATA],
    cfg: &UploadConfig,
) -> Result<UploadReport, MissionError> {
    cfg.validate()?;
    let t0 = tokio::time::Instant::now();
    let target = target_of(link, cfg).await?;
    let autopilot = Autopilot::from_mav(target.autopilot);
    let tgt = (target.system, target.component);
    let mut machine = UploadMachine::new(items, tgt, autopilot, cfg)?;
    let deadline = cfg.deadline_for(items.len());
    let mut rx = link.subscribe();
    let outcome = drive(link, tgt, &mut machine, &mut rx, deadline, t0).await?;
    let upload_seconds = t0.elapsed().as_secs_f64();
    let mut retries = outcome.resends;
    let mut verified = false;
    if cfg.verify || outcome.ack == AckState::Missing || outcome.verify_required {
        let mut dm = DownloadMachine::new(tgt, cfg)?;
        // After an ACCEPTED the vehicle holds the new mission; after a lost ACK, who knows.
        let after = if outcome.ack == AckState::Accepted {
            PreviousMission::Replaced
        } else {
            machine.previous()
        };
        let got = drive(link, tgt, &mut dm, &mut rx, deadline, t0)
            .await
            .map_err(|e| match e {
                MissionError::Timeout {
                    step,
                    seq,
                    silent,
                    resends,
                    ..
                } => MissionError::Timeout {
                    step,
                    seq,
                    silent,
                    resends,
                    previous: after,
                },
                MissionError::Deadline { step, deadline, .. } => MissionError::Deadline {
                    step,
                    deadline,
                    previous: after,
                },
                other => other,
            })?;
        retries += got.resends;
        let prev_if_missing = |e: MissionError| {
            if outcome.ack == AckState::Missing {
                // No ACK and a different mission on the vehicle: it may hold a partial one.
                match e {
                    MissionError::CountMismatch { expected, got, .. } => {
                        MissionError::CountMismatch {
                            expected,
                            got,
                            previous: machine.previous(),
                        }
                    }
                    MissionError::Mismatch {
                        seq,
                        field,
                        sent,
                        got,
                        ..
                    } => MissionError::Mismatch {
                        seq,
                        field,
                        sent,
                        got,
                        previous: machine.previous(),
                    },
                    other => other,
                }
            } else {
                e
            }
        };
        compare_missions(machine.items(), &got.items, autopilot).map_err(prev_if_missing)?;
        verified = true;
    }
    Ok(UploadReport {
        items: items.len(),
        seconds: t0.elapsed().as_secs_f64(),
        upload_seconds,
        retries,
        verified,
        opaque_id: outcome.opaque_id,
        ack: outcome.ack,
        nacks_tolerated: outcome.nacks_tolerated,
        restarts: outcome.restarts,
    })
}

/// Downloads the mission the target holds.
pub async fn download(
    link: &Link,
    cfg: &UploadConfig,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, MissionError> {
    download_full(link, cfg).await.map(|d| d.items)
}

/// Downloads the mission the target holds, with its opaque_id and the resend count.
pub async fn download_full(link: &Link, cfg: &UploadConfig) -> Result<Downloaded, MissionError> {
    cfg.validate()?;
    let t0 = tokio::time::Instant::now();
    let target = target_of(link, cfg).await?;
    let tgt = (target.system, target.component);
    let mut dm = DownloadMachine::new(tgt, cfg)?;
    let mut rx = link.subscribe();
    // The count is unknown before the listing: bound by the default for 1000 items.
    let deadline = cfg.deadline_for(1000);
    drive(link, tgt, &mut dm, &mut rx, deadline, t0).await
}

/// Clears the mission (MISSION_CLEAR_ALL, resent on timeout, until MISSION_ACK). ArduPilot
/// refuses while in AUTO (MAV_MISSION_ERROR); upload an empty or one-item mission over it instead.
pub async fn clear(link: &Link, cfg: &UploadConfig) -> Result<(), MissionError> {
    cfg.validate()?;
    let target = target_of(link, cfg).await?;
    let tgt = (target.system, target.component);
    let mut rx = link.subscribe();
    let msg = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: tgt.0,
        target_component: tgt.1,
        mission_type: cfg.mission_type,
    });
    let link_err = |source| MissionError::Link {
        step: Step::Clear,
        source,
    };
    for attempt in 0..=cfg.retries {
        link.send(&msg).await.map_err(link_err)?;
        let end = tokio::time::Instant::now() + cfg.ack_timeout;
        loop {
            match tokio::time::timeout_at(end, rx.recv()).await {
                Err(_) => break,
                Ok(Err(broadcast::error::RecvError::Lagged(_))) => continue,
                Ok(Err(broadcast::error::RecvError::Closed)) => {
                    return Err(link_err(LinkError::Closed("link dropped".into())))
                }
                Ok(Ok(r)) => {
                    if !relevant(link, tgt, &r) {
                        continue;
                    }
                    if let MavMessage::MISSION_ACK(a) = &r.1 {
                        if a.mission_type != cfg.mission_type {
                            continue;
                        }
                        return match a.mavtype {
                            MavMissionResult::MAV_MISSION_ACCEPTED => Ok(()),
                            res => Err(nack_error(Step::Clear, res, None, PreviousMission::Intact)),
                        };
                    }
                }
            }
        }
        tracing::debug!("MISSION_CLEAR_ALL attempt {} unanswered", attempt + 1);
    }
    Err(MissionError::Timeout {
        step: Step::Clear,
        seq: None,
        silent: cfg.ack_timeout * (cfg.retries + 1),
        resends: cfg.retries,
        previous: PreviousMission::Intact,
    })
}

/// Makes `seq` the current item; see [`set_current_in`]. Without the mission at hand, an
/// ArduPilot vehicle's confirmation is any MISSION_CURRENT at or after `seq` sent after its
/// COMMAND_ACK (it reports the NAV command it now flies, see [`confirms_current`]).
pub async fn set_current(link: &Link, seq: u16, cfg: &UploadConfig) -> Result<(), MissionError> {
    set_current_in(link, None, seq, cfg).await.map(|_| ())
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

/// Makes `seq` the current item: MAV_CMD_DO_SET_MISSION_CURRENT (falling back to the older
/// MISSION_SET_CURRENT message when the command is unsupported or unanswered, as on PX4 1.14),
/// confirmed only by a MISSION_CURRENT that [`confirms_current`]. `mission`, when given, is
/// what the vehicle holds; it makes ArduPilot's confirmation exact. Returns the seq the vehicle
/// reports current (ArduPilot: the NAV command at or after `seq`).
pub async fn set_current_in(
    link: &Link,
    mission: Option<&[MISSION_ITEM_INT_DATA]>,
    seq: u16,
    cfg: &UploadConfig,
) -> Result<u16, MissionError> {
    cfg.validate()?;
    let target = target_of(link, cfg).await?;
    let tgt = (target.system, target.component);
    let autopilot = Autopilot::from_mav(target.autopilot);
    let link_err = |source| MissionError::Link {
        step: Step::SetCurrent,
        source,
    };
    let mut rx = link.subscribe();
    let r = link
        .command_long(
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            [f32::from(seq), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            cfg.ack_timeout,
            cfg.retries,
        )
        .await;
    let use_legacy = match r {
        Ok(MavResult::MAV_RESULT_ACCEPTED) => false,
        Ok(MavResult::MAV_RESULT_UNSUPPORTED) | Err(LinkError::CommandTimeout { .. }) => true,
        Ok(other) => {
            return Err(MissionError::Protocol {
                step: Step::SetCurrent,
                detail: format!("vehicle answered {other:?} for item {seq}"),
                previous: PreviousMission::Replaced,
            })
        }
        Err(e) => return Err(link_err(e)),
    };
    let legacy = MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
        seq,
        target_system: tgt.0,
        target_component: tgt.1,
    });
    // On the command path, MISSION_CURRENTs queued before the COMMAND_ACK tell the old state.
    let mut acked = use_legacy;
    for _ in 0..=cfg.retries {
        if use_legacy {
            link.send(&legacy).await.map_err(link_err)?;
        }
        let end = tokio::time::Instant::now() + cfg.ack_timeout;
        loop {
            match tokio::time::timeout_at(end, rx.recv()).await {
                Err(_) => break,
                Ok(Err(broadcast::error::RecvError::Lagged(_))) => continue,
                Ok(Err(broadcast::error::RecvError::Closed)) => {
                    return Err(link_err(LinkError::Closed("link dropped".into())))
                }
                Ok(Ok(r)) => {
                    if r.0.system_id != u32::from(tgt.0) {
                        continue;
                    }
                    match &r.1 {
                        MavMessage::COMMAND_ACK(a)
                            if a.command == MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT
                                && a.result == MavResult::MAV_RESULT_ACCEPTED
                                && link.is_for_us(a.target_system, a.target_component) =>
                        {
                            acked = true;
                        }
                        MavMessage::MISSION_CURRENT(c)
                            if acked
                                && confirms_current(
                                    autopilot,
                                    mission,
                                    seq,
                                    !use_legacy,
                                    c.seq,
                                ) =>
                        {
                            return Ok(c.seq);
                        }
                        _ => {}
                    }
                }
            }
        }
        if !use_legacy {
            // ACCEPTED but no MISSION_CURRENT yet: keep waiting, the command stands.
            acked = true;
            continue;
        }
    }
    Err(MissionError::Timeout {
        step: Step::SetCurrent,
        seq: Some(seq),
        silent: cfg.ack_timeout * (cfg.retries + 1),
        resends: if use_legacy { cfg.retries } else { 0 },
        previous: PreviousMission::Replaced,
    })
}

#[cfg(test)]
mod tests;
