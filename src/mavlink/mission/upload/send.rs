//! What the upload machine sends: each item copy is recorded (send order and time, for the
//! round-trip samples and for telling whether the vehicle may still be waiting for a copy),
//! and the window after a resent item goes out again in order (go-back-N).

use super::{UploadMachine, UploadOutcome};
use crate::mavlink::mission::Action;
use ::mavlink::dialects::common::MavMessage;

impl UploadMachine {
    pub(super) fn item_msg(&mut self, seq: u16) -> MavMessage {
        let now = self.clock.unwrap_or_default();
        if self.clock.is_some() {
            self.sends.sent(seq, now);
        }
        self.tx_count += 1;
        self.last_tx[usize::from(seq)] = Some((self.tx_count, now));
        self.sent_max = Some(self.sent_max.map_or(seq, |m| m.max(seq)));
        MavMessage::MISSION_ITEM_INT(self.items[usize::from(seq)].clone())
    }

    /// Whether the vehicle, asking for `seq` now, may not hold a copy of it on the way: never
    /// sent, or its last copy went out before the last copy of `seq - 1` (on an in-order link
    /// a copy sent after the one the vehicle stored arrives when the vehicle waits for it).
    pub(super) fn needs_copy(&self, seq: u16) -> bool {
        let i = usize::from(seq);
        match (
            self.last_tx[i],
            i.checked_sub(1).and_then(|p| self.last_tx[p]),
        ) {
            (None, _) => true,
            (Some((n, _)), Some((prev, _))) => n < prev,
            (Some(_), None) => false,
        }
    }

    /// Sends `seq` and the window after it: items up to `seq + window - 1` that were never
    /// sent or that went out before this copy of `seq` (go-back-N), in order.
    pub(super) fn send_from(
        &mut self,
        seq: u16,
        resend: bool,
        out: &mut Vec<Action<UploadOutcome>>,
    ) {
        let hi = seq
            .saturating_add(self.window.size().max(1) - 1)
            .min(self.count() - 1);
        let before = self.tx_count;
        if resend {
            self.resends += 1;
        }
        let m = self.item_msg(seq);
        out.push(Action::Send(m));
        for s in seq.saturating_add(1)..=hi {
            match self.last_tx[usize::from(s)] {
                None => {}
                Some((n, _)) if n <= before => self.resends += 1,
                Some(_) => continue,
            }
            let m = self.item_msg(s);
            out.push(Action::Send(m));
        }
    }
}
