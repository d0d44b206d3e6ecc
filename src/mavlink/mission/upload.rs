//! The upload state machine: MISSION_COUNT, items on request and up to a send window ahead of
//! it (see [`super::upload_window`]), resends and speculative bursts on our own short timer,
//! the final MISSION_ACK. Pure: no socket, no clock. The vehicle's answers (MISSION_ACK and the
//! rest) are handled in `upload/ack.rs`, what goes out when (the window, go-back-N) in
//! `upload/send.rs`.

mod ack;
mod send;

use super::error::{MissionError, PreviousMission, Step};
use super::rtt::{RttEstimator, SendTimes};
use super::upload_window::SendWindow;
use super::{Action, Event, UploadConfig};
use crate::autopilot::Autopilot;
use ::mavlink::dialects::common::{
    MavMessage, MavMissionResult, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA,
};
use std::time::Duration;

/// Most items sent in one resend burst (see [`UploadConfig::speculative_next`]).
pub const SPECULATION_WINDOW: u16 = 32;
/// Most items in a resend burst while the vehicle says nothing at all.
pub const SILENT_BURST: u16 = 4;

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
    pub(crate) nacks_tolerated: u32,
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
    /// The time of the event being handled (see [`UploadMachine::step_at`]).
    clock: Option<Duration>,
    rtt: RttEstimator,
    sends: SendTimes,
    /// When MISSION_COUNT last went out in this attempt, and whether it was resent.
    count_at: Option<Duration>,
    count_resent: bool,
    /// Timeouts in a row without progress (doubles the adaptive timer).
    backoff: u32,
    /// ArduPilot answered MISSION_COUNT with NO_SPACE since the last timeout.
    no_space: bool,
    /// ArduPilot said "Only 0 items are supported" since the last timeout: it is still booting
    /// (its mission storage is not up yet), so its NO_SPACE is transient.
    booting: bool,
    /// Items kept in flight ahead of the vehicle's request.
    window: SendWindow,
    /// Per seq, the last send in this attempt: (send number, time).
    last_tx: Vec<Option<(u64, Duration)>>,
    tx_count: u64,
    /// A stale request (seq below the highest requested) and when it came first.
    stale: Option<(u16, Duration)>,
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
            clock: None,
            rtt: RttEstimator::default(),
            sends: SendTimes::new(items.len()),
            count_at: None,
            count_resent: false,
            backoff: 0,
            window: SendWindow::new(cfg.window_max()),
            last_tx: vec![None; items.len()],
            tx_count: 0,
            stale: None,
        })
    }

    /// The items as they go on the wire.
    pub fn items(&self) -> &[MISSION_ITEM_INT_DATA] {
        &self.items
    }

    /// Whether the upload has ended (done or failed).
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

    pub(crate) fn step_name(&self) -> Step {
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

    /// The round-trip estimate so far.
    pub fn rtt(&self) -> RttEstimator {
        self.rtt
    }

    /// The send window now (items in flight ahead of the vehicle's request).
    pub fn window(&self) -> u16 {
        self.window.size()
    }

    /// The item timer: measured (see [`UploadConfig::adaptive_timeout`]) or fixed.
    fn item_timer(&self) -> Duration {
        self.cfg.item_timer(&self.rtt, self.backoff)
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
        self.sends.clear();
        self.last_tx.iter_mut().for_each(|t| *t = None);
        self.stale = None;
        self.window = SendWindow::new(self.cfg.window_max());
        self.count_at = self.clock;
        self.count_resent = false;
        self.backoff = 0;
        out.push(Action::Send(self.count_msg()));
        let t = self.cfg.first_answer_timer(&self.rtt, 0);
        self.arm(out, t);
    }

    /// Advances the machine by one event that happened at `now` (time since any fixed
    /// instant): the times give the round-trip samples of the adaptive timer.
    pub fn step_at(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<UploadOutcome>> {
        self.clock = Some(now);
        self.step(ev)
    }

    /// Advances the machine by one event (at the time of the last [`Self::step_at`], if any).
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
                    let e = MissionError::rejected(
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
                        Some(r) => {
                            MissionError::rejected(Step::Count, r, None, PreviousMission::Intact)
                        }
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
                self.count_resent = true;
                self.count_at = self.clock;
                out.push(Action::Send(self.count_msg()));
                self.backoff += 1;
                let t = self.cfg.first_answer_timer(&self.rtt, self.backoff);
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
                // Doubled per silent timeout in a row only: a vehicle that answered since
                // (NACKs, a stale request) is there, the loss was random, and waiting longer
                // for it buys nothing (the cost measured at 30 % loss).
                if !self.heard {
                    self.backoff += 1;
                }
                self.heard = false;
                self.window.on_loss();
                let t = self.item_timer();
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
                self.backoff += 1;
                let t = self.item_timer().min(self.cfg.ack_timeout);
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
            Some(r) if seq < r => {
                // Stale: the vehicle already asked for a later one. Unless it asks again,
                // later than a link's duplicate: then it restarted (a delayed MISSION_COUNT
                // copy restarts ArduPilot's transfer at 0) and waits for `seq`. Go back.
                let again = match (self.stale, self.clock) {
                    (Some((s, t)), Some(now)) => {
                        s == seq && now.saturating_sub(t) >= self.cfg.min_item_timeout
                    }
                    _ => false,
                };
                if !again {
                    if self.stale.map(|(s, _)| s) != Some(seq) {
                        self.stale = Some((seq, self.clock.unwrap_or_default()));
                    }
                    return;
                }
                tracing::debug!(
                    "vehicle asks again for item {seq} (had asked for {r}): going back"
                );
                self.stale = None;
                self.requested_max = Some(seq);
                self.silent = Duration::ZERO;
                self.backoff = 0;
                self.burst = 2;
                self.window.on_loss();
                self.send_from(seq, true, out);
            }
            Some(r) if seq == r => {
                self.silent = Duration::ZERO;
                // A copy of a request we answered moments ago (the link duplicated it, or it
                // crossed our copy): the item is on its way. Otherwise the vehicle asks again.
                let fresh = match (self.clock, self.last_tx[usize::from(seq)]) {
                    (Some(now), Some((_, t))) => now.saturating_sub(t) < self.cfg.min_item_timeout,
                    _ => false,
                };
                if fresh {
                    return;
                }
                self.send_from(seq, true, out); // duplicate request: answer again
            }
            _ => {
                // A round-trip sample: the item this request follows (or COUNT, for the
                // first), if it went out once.
                if let Some(now) = self.clock {
                    let sample = match (self.requested_max, seq) {
                        (None, 0) if !self.count_resent => self.count_at.map(|t| now - t),
                        // COUNT went out more than once: the answer may be to an earlier copy
                        // (Karn), but without any estimate the item timer would sit at its
                        // ceiling (250 ms per lost item, seen at 30 % loss). Take the time
                        // since the last copy as the first estimate only: an underestimate
                        // costs a spurious resend, and silent timeouts double it.
                        (None, 0) if self.rtt.samples() == 0 => self.count_at.map(|t| now - t),
                        (_, 0) => None,
                        (_, s) => self.sends.answered(s - 1, now),
                    };
                    if let Some(r) = sample {
                        self.rtt.sample(r);
                    }
                    self.window.on_progress(now, seq);
                }
                self.backoff = 0;
                self.requested_max = Some(seq);
                self.stale = None;
                self.silent = Duration::ZERO;
                self.burst = 2;
                self.heard = false; // progress, not "answering without progress"
                let resend = self.last_tx[usize::from(seq)].is_some();
                if self.needs_copy(seq) {
                    self.send_from(seq, resend, out);
                } else {
                    // In flight already: only the window's new items.
                    let top = self.sent_max.map_or(0, |m| m.saturating_add(1));
                    let hi = seq
                        .saturating_add(self.window.size().max(1) - 1)
                        .min(self.count() - 1);
                    for s in top..=hi {
                        let m = self.item_msg(s);
                        out.push(Action::Send(m));
                    }
                }
            }
        }
        if seq == self.count() - 1 {
            if self.state != UpState::FinalAck {
                self.state = UpState::FinalAck;
                self.in_final = Duration::ZERO;
            }
            let t = self.item_timer().min(self.cfg.ack_timeout);
            self.arm(out, t);
        } else {
            self.state = UpState::Items;
            let t = self.item_timer();
            self.arm(out, t);
        }
    }
}

#[cfg(test)]
mod tests;
