//! The upload machine's side of the vehicle's answers: requests are dispatched to
//! `on_request`, MISSION_ACK (final ACCEPTED, the tolerated NACKs, the errors that end or
//! restart the upload) and ArduPilot's boot-time STATUSTEXT are decided here.

use super::{AckState, UpState, UploadMachine, UploadOutcome};
use crate::autopilot::Autopilot;
use crate::mavlink::mission::error::{MissionError, PreviousMission, Step};
use crate::mavlink::mission::Action;
use ::mavlink::dialects::common::{MavMessage, MavMissionResult, MISSION_ACK_DATA};
use std::time::Duration;

impl UploadMachine {
    pub(super) fn on_message(&mut self, m: &MavMessage, out: &mut Vec<Action<UploadOutcome>>) {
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
                // ArduPilot answers duplicated/out-of-order items with it; not fatal, but
                // overhead the send window answers for.
                self.nacks_tolerated += 1;
                self.silent = Duration::ZERO;
                self.window.on_nack();
            }
            (UpState::FinalAck | UpState::Items, MAV_MISSION_ERROR)
                if self.autopilot == Some(Autopilot::Ardupilot)
                    && self.sent_max == Some(self.count() - 1) =>
            {
                // ArduPilot answers an item with ERROR only when no upload is in progress
                // (GCS_MAVLINK::handle_mission_item): once every item went out, an ERROR says
                // it finished (its ACCEPTED lost or overtaken) or gave up. Settle by reading
                // back now instead of waiting out the final-ACK timeout or the silence budget
                // (seen on ArduCopter 4.5.7 SITL at 30 % loss: 8 s of ERRORs, then the budget).
                self.nacks_tolerated += 1;
                let mut o = self.outcome(AckState::Missing, 0);
                o.verify_required = true;
                self.finish(out, Ok(o));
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
                let e = MissionError::rejected(step, result, self.requested_max, previous);
                self.finish(out, Err(e));
            }
        }
    }
}
