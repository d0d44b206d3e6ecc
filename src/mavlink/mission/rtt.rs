//! The item timeout from the measured round trip, as TCP's retransmission timer (RFC 6298):
//! smoothed RTT plus four times its variation, with a floor, doubled per timeout in a row
//! without progress, never above the configured fixed timeout. Samples come from
//! request/response pairs whose request went out once (Karn's rule). Pure: times are given.

use std::time::Duration;

/// Smoothed round-trip time and its variation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RttEstimator {
    srtt: Option<Duration>,
    rttvar: Duration,
    samples: u32,
}

impl RttEstimator {
    /// Adds one round-trip sample (RFC 6298 §2: alpha = 1/8, beta = 1/4).
    pub fn sample(&mut self, r: Duration) {
        self.samples += 1;
        match self.srtt {
            None => {
                self.srtt = Some(r);
                self.rttvar = r / 2;
            }
            Some(s) => {
                let dev = s.abs_diff(r);
                self.rttvar = (self.rttvar * 3 + dev) / 4;
                self.srtt = Some((s * 7 + r) / 8);
            }
        }
    }

    /// Samples taken so far.
    pub fn samples(&self) -> u32 {
        self.samples
    }

    /// The smoothed round trip, once measured.
    pub fn srtt(&self) -> Option<Duration> {
        self.srtt
    }

    /// RTO = SRTT + 4 RTTVAR (RFC 6298 §2.3), at least `floor`; `None` before any sample.
    pub(crate) fn rto(&self, floor: Duration) -> Option<Duration> {
        self.srtt.map(|s| (s + self.rttvar * 4).max(floor))
    }

    /// The timer to arm: the RTO doubled per timeout in a row (`backoff`, counted up to 4),
    /// within `floor ..= ceiling`; `ceiling` (the fixed timeout) before any sample.
    pub fn timer(&self, floor: Duration, ceiling: Duration, backoff: u32) -> Duration {
        match self.rto(floor) {
            Some(rto) => (rto * (1u32 << backoff.min(4)))
                .min(ceiling)
                .max(floor.min(ceiling)),
            None => ceiling,
        }
    }
}

/// When each seq was first sent, and whether it was sent again (then it gives no sample).
#[derive(Debug, Clone, Default)]
pub(crate) struct SendTimes {
    first: Vec<Option<Duration>>,
    again: Vec<bool>,
}

impl SendTimes {
    /// Send times for `n` items.
    pub fn new(n: usize) -> Self {
        Self {
            first: vec![None; n],
            again: vec![false; n],
        }
    }

    /// Records a send of `seq` at `now`.
    pub fn sent(&mut self, seq: u16, now: Duration) {
        let i = usize::from(seq);
        if i >= self.first.len() {
            return;
        }
        if self.first[i].is_some() {
            self.again[i] = true;
        } else {
            self.first[i] = Some(now);
        }
    }

    /// The round trip of `seq` answered at `now`, if it went out once.
    pub fn answered(&self, seq: u16, now: Duration) -> Option<Duration> {
        let i = usize::from(seq);
        match (self.first.get(i), self.again.get(i)) {
            (Some(Some(t)), Some(false)) if now >= *t => Some(now - *t),
            _ => None,
        }
    }

    /// Forgets every send time.
    pub fn clear(&mut self) {
        self.first.iter_mut().for_each(|t| *t = None);
        self.again.iter_mut().for_each(|a| *a = false);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: u64) -> Duration {
        Duration::from_millis(v)
    }

    #[test]
    fn rto_follows_rfc6298_and_is_bounded() {
        let mut e = RttEstimator::default();
        assert_eq!(e.rto(ms(20)), None);
        assert_eq!(
            e.timer(ms(20), ms(250), 0),
            ms(250),
            "fixed timeout before a sample"
        );
        e.sample(ms(40));
        // First sample: SRTT = 40, RTTVAR = 20, RTO = 40 + 80.
        assert_eq!(e.rto(ms(20)), Some(ms(120)));
        e.sample(ms(40));
        // RTTVAR = 3/4 * 20 = 15, SRTT = 40: RTO = 100.
        assert_eq!(e.rto(ms(20)), Some(ms(100)));
        for _ in 0..50 {
            e.sample(ms(2));
        }
        assert!(e.srtt().unwrap() < ms(3), "{:?}", e.srtt());
        assert_eq!(
            e.rto(ms(20)),
            Some(ms(20)),
            "the floor holds on a fast link"
        );
        assert_eq!(e.timer(ms(20), ms(250), 1), ms(40));
        assert_eq!(e.timer(ms(20), ms(250), 3), ms(160));
        assert_eq!(
            e.timer(ms(20), ms(250), 9),
            ms(250),
            "never above the fixed timeout"
        );
    }

    #[test]
    fn karn_no_sample_from_a_resent_request() {
        let mut t = SendTimes::new(3);
        t.sent(0, ms(10));
        t.sent(1, ms(12));
        t.sent(1, ms(60));
        assert_eq!(t.answered(0, ms(15)), Some(ms(5)));
        assert_eq!(t.answered(1, ms(70)), None);
        assert_eq!(t.answered(2, ms(70)), None, "never sent");
        assert_eq!(t.answered(7, ms(70)), None, "beyond the mission");
        t.clear();
        assert_eq!(t.answered(0, ms(15)), None);
    }
}
