//! The upload's send window: how many items go out ahead of the vehicle's request. ArduCopter
//! stores every queued MISSION_ITEM_INT whose turn has come in one pass of its loop (PX4 one by
//! one as they arrive), so W items in flight carry W items per round trip instead of one.
//!
//! The size adapts, as a transport's congestion window does: it starts at 2 and doubles each
//! round while the delivered rate grows by at
//! least a quarter (BBR's start-up, "full pipe" after two rounds without that growth; a round
//! is `max(W, 8)` items of progress); the window of the best rate is then its ceiling — beyond
//! it items only queue (in a slow radio's buffer, or behind a vehicle reading one datagram per
//! loop), and every early copy costs a NACK back on a lost item. A loss (our item timer
//! expiring, the vehicle re-requesting, a round with too many INVALID_SEQUENCE NACKs) halves
//! it (multiplicative decrease), never below 2 (RFC 5681's floor of ssthresh, 2 segments: with
//! one item in flight every lost request stalls the upload for a timeout, with two the next
//! request supersedes it, for one NACK per lost item); each later round without loss adds
//! one, up to the ceiling (additive increase). A maximum of 1 is the spec's client: one item
//! per request. Pure: times are given.

use std::time::Duration;

/// Items of progress a rate measurement spans at least.
pub const MIN_ROUND_ITEMS: u16 = 8;
/// Growth of the delivered rate over the best so far that counts as "still growing" (BBR: 1.25).
pub const GROWTH: f64 = 1.25;
/// Rounds in a row without that growth before the probing stops (BBR uses 3).
pub const FLAT_ROUNDS: u8 = 2;

/// A round whose NACKs exceed 1/NACK_SHARE_DIV of its items shrinks the window like a loss.
pub const NACK_SHARE_DIV: u32 = 4;

/// The adaptive send window of one upload attempt.
#[derive(Debug, Clone, PartialEq)]
pub struct SendWindow {
    size: u16,
    max: u16,
    /// Still doubling (no loss, rate still growing).
    probing: bool,
    /// Where the current round started: (time, highest requested seq).
    round: Option<(Duration, u16)>,
    /// Best delivered rate (items/s) so far and the window that gave it.
    best: Option<(f64, u16)>,
    flat: u8,
    /// INVALID_SEQUENCE NACKs in the current round.
    nacks: u16,
    /// Ceiling of the additive increase: the window of the best rate, or `max`.
    ceiling: u16,
    losses: u32,
}

impl SendWindow {
    /// A window of 2 (1 if `max` is 1) growing up to `max` (at least 1).
    pub fn new(max: u16) -> Self {
        let max = max.max(1);
        Self {
            size: Self::floor_of(max),
            max,
            probing: max > 1,
            round: None,
            best: None,
            flat: 0,
            nacks: 0,
            ceiling: max,
            losses: 0,
        }
    }

    /// The smallest window: 2 (RFC 5681's 2-segment floor), 1 when that is the maximum.
    fn floor_of(max: u16) -> u16 {
        max.min(2)
    }

    /// Items to keep in flight ahead of the vehicle's request (1 = one per request).
    pub fn size(&self) -> u16 {
        self.size
    }

    /// Whether the window is still probing upwards.
    pub fn probing(&self) -> bool {
        self.probing
    }

    /// Loss events seen.
    pub fn losses(&self) -> u32 {
        self.losses
    }

    /// The vehicle asked for `seq`, beyond anything it asked for before, at `now`.
    pub fn on_progress(&mut self, now: Duration, seq: u16) {
        let Some((t0, s0)) = self.round else {
            self.round = Some((now, seq));
            return;
        };
        let items = seq.saturating_sub(s0);
        if items < self.size.max(MIN_ROUND_ITEMS) {
            return;
        }
        let dt = now.saturating_sub(t0).as_secs_f64().max(1e-6);
        let rate = f64::from(items) / dt;
        self.round = Some((now, seq));
        let nacks = std::mem::take(&mut self.nacks);
        if u32::from(nacks) * NACK_SHARE_DIV > u32::from(items) {
            // More than one early or late copy NACKed per NACK_SHARE_DIV items stored: the
            // window costs the link more than it carries.
            self.on_loss();
            self.round = Some((now, seq));
            return;
        }
        if self.probing {
            match self.best {
                Some((b, _)) if rate < b * GROWTH => self.flat += 1,
                _ => {
                    self.best = Some((rate, self.size));
                    self.flat = 0;
                }
            }
            if self.flat >= FLAT_ROUNDS {
                // Full pipe: larger windows did not deliver more. Settle on the window of the
                // best rate.
                self.probing = false;
                let w = self.best.map_or(self.size, |(_, w)| w);
                self.ceiling = w;
                self.size = w;
            } else if self.size == self.max {
                // Nothing left to probe; the next rounds keep the maximum.
                self.probing = false;
                self.ceiling = self.max;
            } else {
                self.size = self.size.saturating_mul(2).min(self.max);
            }
        } else if self.size < self.ceiling {
            self.size += 1;
        }
    }

    /// The vehicle NACKed an item with INVALID_SEQUENCE (a copy early or late).
    pub fn on_nack(&mut self) {
        self.nacks = self.nacks.saturating_add(1);
    }

    /// A loss: the item timer expired, the vehicle re-requested, or NACKs showed an item
    /// missing. Halves the window (at least 2, or the maximum if below), ends the probing,
    /// restarts the round.
    pub fn on_loss(&mut self) {
        self.losses += 1;
        if self.probing {
            self.probing = false;
            // The window that saw the loss is too large: it is the ceiling now.
            self.ceiling = self.size.max(1);
        }
        self.size = (self.size / 2).max(Self::floor_of(self.max));
        self.round = None;
        self.nacks = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: f64) -> Duration {
        Duration::from_secs_f64(v / 1000.0)
    }

    /// Drives the window over a link delivering `rate(w)` items/s at window `w`, for `items`
    /// items of progress; returns the window sizes seen.
    fn run(win: &mut SendWindow, items: u16, rate: impl Fn(u16) -> f64) -> Vec<u16> {
        let mut t = 0.0;
        let mut seen = vec![win.size()];
        for seq in 0..items {
            win.on_progress(ms(t), seq);
            t += 1000.0 / rate(win.size());
            if seen.last() != Some(&win.size()) {
                seen.push(win.size());
            }
        }
        seen
    }

    #[test]
    fn grows_while_the_rate_grows_up_to_the_max() {
        // ArduCopter over TCP: ~170 items/s per window item, up to 64 (measured 2026-12-21).
        let mut w = SendWindow::new(32);
        let seen = run(&mut w, 400, |w| 170.0 * f64::from(w));
        assert_eq!(seen, vec![2, 4, 8, 16, 32]);
        assert!(!w.probing());
        assert_eq!(w.size(), 32);
    }

    #[test]
    fn stops_at_the_full_pipe() {
        // A link that carries at most 1,600 items/s: the rate stops growing at W = 8; W = 16
        // and 32 bring nothing, so the window settles back at 8.
        let mut w = SendWindow::new(32);
        let seen = run(&mut w, 400, |w| (200.0 * f64::from(w)).min(1600.0));
        assert_eq!(seen, vec![2, 4, 8, 16, 32, 8]);
        assert_eq!(w.size(), 8);
        assert!(!w.probing());
        // A 57,600-baud radio: ~110 items/s whatever the window: stays at the floor.
        let mut w = SendWindow::new(32);
        run(&mut w, 300, |_| 110.0);
        assert_eq!(w.size(), 2, "no growth at all: two items in flight");
    }

    #[test]
    fn halves_on_loss_and_regrows_one_per_round_to_the_ceiling() {
        let mut w = SendWindow::new(32);
        run(&mut w, 400, |w| 170.0 * f64::from(w));
        assert_eq!(w.size(), 32);
        w.on_loss();
        assert_eq!(w.size(), 16);
        w.on_loss();
        w.on_loss();
        w.on_loss();
        w.on_loss();
        w.on_loss();
        assert_eq!(w.size(), 2, "never below 2");
        assert_eq!(w.losses(), 6);
        // Additive increase: +1 per round of max(W, 8) items, never past the ceiling (32).
        let seen = run(&mut w, 200, |w| 170.0 * f64::from(w));
        assert_eq!(&seen[..4], &[2, 3, 4, 5], "{seen:?}");
        assert!(w.size() <= 32);
    }

    #[test]
    fn a_loss_while_probing_caps_the_window() {
        let mut w = SendWindow::new(32);
        run(&mut w, 30, |w| 170.0 * f64::from(w));
        let before = w.size();
        assert!(before > 1 && w.probing());
        w.on_loss();
        assert!(!w.probing());
        run(&mut w, 400, |w| 170.0 * f64::from(w));
        assert_eq!(
            w.size(),
            before,
            "regrows to the window that saw the loss, not past it"
        );
    }

    #[test]
    fn nack_overhead_shrinks_the_window() {
        let mut w = SendWindow::new(32);
        run(&mut w, 400, |w| 170.0 * f64::from(w));
        assert_eq!(w.size(), 32);
        // A round of 32 items with 4 NACKs (1/8) is fine; with 9 (> 1/4) it halves.
        let mut t = 10.0;
        let mut seq = 1000;
        let mut round = |w: &mut SendWindow, nacks: u16| {
            for _ in 0..nacks {
                w.on_nack();
            }
            seq += 32;
            t += 0.01;
            w.on_progress(Duration::from_secs_f64(t), seq);
        };
        round(&mut w, 0);
        round(&mut w, 4);
        assert_eq!(w.size(), 32);
        round(&mut w, 9);
        assert_eq!(w.size(), 16);
        assert_eq!(w.losses(), 1);
    }

    #[test]
    fn window_of_one_never_moves() {
        let mut w = SendWindow::new(1);
        assert!(!w.probing());
        run(&mut w, 100, |w| 170.0 * f64::from(w));
        assert_eq!(w.size(), 1);
        w.on_loss();
        assert_eq!(w.size(), 1);
    }
}
