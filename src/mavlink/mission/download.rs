//! The download state machine: MISSION_REQUEST_LIST, MISSION_COUNT, pipelined
//! MISSION_REQUEST_INT, MISSION_ACK. Pure: no socket, no clock.

use super::error::{MissionError, PreviousMission, Step};
use super::rtt::{RttEstimator, SendTimes};
use super::{Action, Event, UploadConfig};
use ::mavlink::dialects::common::{
    MavMessage, MavMissionResult, MISSION_ACK_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA,
};
use std::time::Duration;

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
    clock: Option<Duration>,
    rtt: RttEstimator,
    sends: SendTimes,
    /// Timeouts in a row without a new item (doubles the adaptive timer).
    backoff: u32,
}

impl DownloadMachine {
    /// A download from `target` with `cfg`'s timers and budgets (checked).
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
            clock: None,
            rtt: RttEstimator::default(),
            sends: SendTimes::default(),
            backoff: 0,
        })
    }

    /// Whether the download has ended (done or failed).
    pub fn is_done(&self) -> bool {
        self.state == DownState::Done
    }

    /// Starts from the round trip measured by the upload before it.
    pub fn seed_rtt(&mut self, rtt: RttEstimator) {
        self.rtt = rtt;
    }

    fn item_timer(&self) -> Duration {
        self.cfg.item_timer(&self.rtt, self.backoff)
    }

    /// Advances the machine by one event that happened at `now` (see
    /// [`super::UploadMachine::step_at`]).
    pub fn step_at(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<Downloaded>> {
        self.clock = Some(now);
        self.step(ev)
    }

    /// The error for the overall deadline passing now.
    pub fn deadline_error(&self, deadline: Duration) -> MissionError {
        MissionError::Deadline {
            step: self.step_name(),
            deadline,
            previous: PreviousMission::Intact,
        }
    }

    pub(crate) fn step_name(&self) -> Step {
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

    fn req_msg(&mut self, seq: u16) -> MavMessage {
        if let Some(now) = self.clock {
            self.sends.sent(seq, now);
        }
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
            let m = self.req_msg(self.next_new);
            out.push(Action::Send(m));
            self.next_new += 1;
            outstanding += 1;
        }
    }

    /// Advances the machine by one event; returns what to send and which timer to arm.
    pub fn step(&mut self, ev: Event<'_>) -> Vec<Action<Downloaded>> {
        let mut out = Vec::new();
        match (self.state, ev) {
            (DownState::Done, _) => {}
            (DownState::Idle, Event::Start) => {
                self.state = DownState::List;
                out.push(Action::Send(self.list_msg()));
                self.backoff = 0;
                let t = self.cfg.first_answer_timer(&self.rtt, 0);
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
                        Some(r) => MissionError::rejected(
                            self.step_name(),
                            r,
                            first_missing,
                            PreviousMission::Intact,
                        ),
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
                    self.backoff += 1;
                    let t = self.cfg.first_answer_timer(&self.rtt, self.backoff);
                    self.arm(&mut out, t);
                } else {
                    // Re-request the missing ones among those already asked for.
                    let window = usize::from(self.cfg.download_window);
                    let missing: Vec<u16> = (0..self.next_new)
                        .filter(|&s| self.got[usize::from(s)].is_none())
                        .take(window)
                        .collect();
                    for s in missing {
                        let m = self.req_msg(s);
                        out.push(Action::Send(m));
                    }
                    self.fill_window(&mut out);
                    self.backoff += 1;
                    let t = self.item_timer();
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
                self.sends = SendTimes::new(usize::from(c.count));
                self.backoff = 0;
                self.state = DownState::Items;
                self.fill_window(out);
                let t = self.item_timer();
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
                    self.backoff = 0;
                    if let Some(r) = self.clock.and_then(|now| self.sends.answered(it.seq, now)) {
                        self.rtt.sample(r);
                    }
                }
                if self.received == usize::from(self.count) {
                    return self.complete(out);
                }
                self.fill_window(out);
                let t = self.item_timer();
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
                        let e = MissionError::rejected(
                            self.step_name(),
                            other,
                            None,
                            PreviousMission::Intact,
                        );
                        self.finish(out, Err(e));
                    }
                }
            }
            _ => {}
        }
    }
}
