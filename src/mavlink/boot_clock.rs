//! The autopilot's own clock as seen over the link: its `time_boot_ms` against the arrival
//! times of the messages that carry it. A real autopilot's boot clock runs at the wall clock's
//! rate (a crystal, tens of ppm); PX4's SIH runs in lockstep with its simulated physics and
//! fell to 0.87–0.98 of the wall (0.975 alone on a quiet 2-core machine, its 0.5 s rate
//! between 0.90 and 1.00), so a plan paced on the companion computer's clock ran ahead of the
//! simulated vehicle. [`BootClock`] estimates the boot clock at any instant:
//! - its rate: a least-squares line through the last [`RATE_WINDOW_S`] seconds of
//!   (arrival, time_boot_ms) pairs, within [`RATE_RANGE`];
//! - where it stands: the most advanced sample of the last [`OFFSET_WINDOW_S`] seconds
//!   carried forward at that rate (a message is never early, only late: the least delayed one
//!   says most), so a change of the simulator's pace is followed within half a second (a
//!   5 s line alone is 0.07 s ahead 3 s after the pace drops from 1.0 to 0.85);
//! - never more than [`max_lead_s`] past the newest sample: a simulator that stalls sends
//!   nothing, and its clock stands still meanwhile.

use std::collections::VecDeque;
use std::time::Instant;

/// Seconds of samples the rate is fitted over.
pub const RATE_WINDOW_S: f64 = 5.0;
/// Seconds of the newest samples the clock's position is taken from.
pub const OFFSET_WINDOW_S: f64 = 0.5;
/// A fitted rate is used only once the samples span this long; before, the rate is 1.
const MIN_SPAN_S: f64 = 2.0;
/// The fitted rate is kept within this range (a fit outside it is a broken clock or a burst of
/// delayed samples, not a simulator: PX4 SIH was seen at 0.87–0.999).
pub const RATE_RANGE: (f64, f64) = (0.5, 1.05);
/// time_boot_ms going back by more than this is a reboot: the samples are dropped.
const REBOOT_BACK_MS: u32 = 1000;

/// How far past its newest sample the estimate runs: three mean sample intervals, at least
/// 0.1 s (PX4 sends GLOBAL_POSITION_INT at 50 Hz on its API link; ArduCopter at the rate the
/// daemon asks, 10 Hz).
pub fn max_lead_s(mean_interval_s: f64) -> f64 {
    (3.0 * mean_interval_s).max(0.1)
}

/// Estimate of the autopilot's boot clock (seconds) against the arrival clock.
#[derive(Debug, Clone)]
pub struct BootClock {
    origin: Option<Instant>,
    /// (arrival − origin, time_boot) in seconds; time_boot unwrapped past u32 ms.
    samples: VecDeque<(f64, f64)>,
    last_ms: Option<u32>,
    /// Added to time_boot_ms once it wrapped (49.7 days), seconds.
    wraps_s: f64,
    /// Increments on every reset (a reboot): readings of two generations are not comparable.
    generation: u64,
    fit: Option<Fit>,
}

#[derive(Debug, Clone, Copy)]
struct Fit {
    rate: f64,
    /// Boot time at arrival 0 of the most advanced recent sample's line, seconds.
    offset: f64,
    /// The newest sample's (arrival, boot) and the furthest the estimate runs past it.
    newest: (f64, f64),
    max_lead_s: f64,
}

impl Default for BootClock {
    fn default() -> Self {
        Self::new()
    }
}

impl BootClock {
    pub fn new() -> Self {
        Self {
            origin: None,
            samples: VecDeque::new(),
            last_ms: None,
            wraps_s: 0.0,
            generation: 0,
            fit: None,
        }
    }

    /// One message stamped `time_boot_ms` arrived at `arrival`. A sample older than the last
    /// (reordered) is ignored; one more than a second older is a reboot (the estimate starts
    /// again, [`BootClock::generation`] increments).
    pub fn observe(&mut self, arrival: Instant, time_boot_ms: u32) {
        if let Some(last) = self.last_ms {
            if time_boot_ms < last {
                let back = last - time_boot_ms;
                if back > u32::MAX / 2 {
                    self.wraps_s += (u32::MAX as f64 + 1.0) * 1e-3;
                } else if back > REBOOT_BACK_MS {
                    self.reset();
                } else {
                    return;
                }
            }
        }
        let origin = *self.origin.get_or_insert(arrival);
        let w = arrival.saturating_duration_since(origin).as_secs_f64();
        self.last_ms = Some(time_boot_ms);
        self.samples
            .push_back((w, time_boot_ms as f64 * 1e-3 + self.wraps_s));
        while self
            .samples
            .front()
            .is_some_and(|&(w0, _)| w - w0 > RATE_WINDOW_S)
        {
            self.samples.pop_front();
        }
        self.fit = Some(fit(&self.samples));
    }

    fn reset(&mut self) {
        self.samples.clear();
        self.last_ms = None;
        self.wraps_s = 0.0;
        self.generation += 1;
        self.fit = None;
    }

    /// The boot clock at `at`, seconds (carried forward at the fitted rate, at most
    /// [`max_lead_s`] past the newest sample); `None` before the first sample (or the first
    /// after a reboot).
    pub fn read(&self, at: Instant) -> Option<f64> {
        let (origin, f) = (self.origin?, self.fit?);
        let w = match at.checked_duration_since(origin) {
            Some(d) => d.as_secs_f64(),
            None => -origin.duration_since(at).as_secs_f64(),
        };
        let w = w.min(f.newest.0 + f.max_lead_s);
        Some(f.offset + f.rate * w)
    }

    /// The boot clock's rate against the arrival clock (1 until the samples span
    /// `MIN_SPAN_S`), within [`RATE_RANGE`].
    pub fn rate(&self) -> Option<f64> {
        self.fit.map(|f| f.rate)
    }

    /// Increments on each reboot seen.
    pub fn generation(&self) -> u64 {
        self.generation
    }
}

/// The rate (least squares over `s`; 1 while the samples span less than `MIN_SPAN_S`) and
/// the most advanced line at that rate through the samples of the last `OFFSET_WINDOW_S`.
fn fit(s: &VecDeque<(f64, f64)>) -> Fit {
    let n = s.len() as f64;
    let newest = *s.back().expect("fit of at least one sample");
    let oldest = *s.front().expect("fit of at least one sample");
    let span = newest.0 - oldest.0;
    let rate = if span >= MIN_SPAN_S {
        let w_mean = s.iter().map(|p| p.0).sum::<f64>() / n;
        let b_mean = s.iter().map(|p| p.1).sum::<f64>() / n;
        let sww: f64 = s.iter().map(|p| (p.0 - w_mean).powi(2)).sum();
        let swb: f64 = s.iter().map(|p| (p.0 - w_mean) * (p.1 - b_mean)).sum();
        (swb / sww).clamp(RATE_RANGE.0, RATE_RANGE.1)
    } else {
        1.0
    };
    let offset = s
        .iter()
        .rev()
        .take_while(|p| newest.0 - p.0 <= OFFSET_WINDOW_S)
        .map(|p| p.1 - rate * p.0)
        .fold(f64::NEG_INFINITY, f64::max);
    let mean_interval = if s.len() > 1 { span / (n - 1.0) } else { 0.0 };
    Fit {
        rate,
        offset,
        newest,
        max_lead_s: max_lead_s(mean_interval),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn at(t0: Instant, s: f64) -> Instant {
        t0 + Duration::from_secs_f64(s)
    }

    /// A deterministic jitter in [0, j) seconds (arrivals are late, never early).
    fn jitter(k: u32, j: f64) -> f64 {
        j * (((k as u64 * 2_654_435_761) % 1000) as f64 / 1000.0)
    }

    #[test]
    fn a_slow_simulator_clock_is_measured_through_arrival_jitter() {
        let t0 = Instant::now();
        let mut c = BootClock::new();
        // 10 Hz, the boot clock at 0.9 of the wall from 5000 ms, arrivals up to 30 ms late.
        for k in 0..300u32 {
            let wall = k as f64 * 0.1;
            c.observe(
                at(t0, wall + jitter(k, 0.03)),
                (5000.0 + 900.0 * wall).round() as u32,
            );
        }
        let r = c.rate().unwrap();
        assert!((r - 0.9).abs() < 0.003, "rate {r}");
        // At wall 30 s the boot clock read 5 + 27 s; the estimate is late by the least latency
        // of the last half second's samples.
        let b = c.read(at(t0, 30.0)).unwrap();
        assert!((b - 32.0).abs() < 0.02, "boot {b}");
        // Carried forward at the fitted rate, but no more than 3 sample intervals (0.3 s) past
        // the newest sample (29.9 s + its latency).
        let b2 = c.read(at(t0, 32.0)).unwrap();
        let newest = 29.9 + jitter(299, 0.03);
        assert!((b2 - (5.0 + 0.9 * (newest + 0.3))).abs() < 0.02, "{b2}");
        assert!(c.read(at(t0, 30.1)).unwrap() > b);
    }

    /// The truth for the next two tests: 50 Hz, arrivals up to 20 ms late, the boot clock
    /// advancing by `rate(wall)` per wall second.
    fn feed(c: &mut BootClock, t0: Instant, until: f64, rate: impl Fn(f64) -> f64) -> f64 {
        let mut b = 100.0;
        let mut k = 0u32;
        loop {
            let wall = k as f64 * 0.02;
            if wall > until {
                return b;
            }
            if rate(wall) > 0.0 {
                c.observe(at(t0, wall + jitter(k, 0.02)), (b * 1000.0).round() as u32);
            }
            b += 0.02 * rate(wall);
            k += 1;
        }
    }

    #[test]
    fn a_change_of_pace_is_followed_within_half_a_second() {
        let t0 = Instant::now();
        let mut c = BootClock::new();
        // 1.0 of the wall for 7 s, then 0.85: a line through the last 5 s alone is about
        // 0.07 s ahead at 10 s.
        let truth = feed(&mut c, t0, 10.0, |w| if w < 7.0 { 1.0 } else { 0.85 });
        let b = c.read(at(t0, 10.0)).unwrap();
        assert!((b - truth).abs() < 0.04, "boot {b}, truth {truth}");
    }

    #[test]
    fn a_radio_links_jitter_moves_the_fitted_rate_by_under_one_per_cent() {
        // A real autopilot (rate 1) behind a telemetry radio: GLOBAL_POSITION_INT at 10 Hz,
        // arrivals up to 50 ms late, and every 17th one 250 ms late (a retransmission burst).
        // After the first 5 s the fitted rate stays within 0.85 % of 1 (0.9915–1.0045 over the
        // 115 s, 5th–95th percentile 0.9929–1.0038) and the estimate within 40 ms of the
        // truth (the README's "Flying" figures): a radio link is what the companion's clock,
        // the default, is for.
        let t0 = Instant::now();
        let mut c = BootClock::new();
        let (mut worst_rate, mut worst_lag) = (0.0f64, 0.0f64);
        for k in 0..1200u32 {
            let wall = k as f64 * 0.1;
            let delay = jitter(k, 0.05) + if k % 17 == 5 { 0.25 } else { 0.0 };
            c.observe(
                at(t0, wall + delay),
                (7000.0 + 1000.0 * wall).round() as u32,
            );
            if wall >= 5.0 {
                worst_rate = worst_rate.max((c.rate().unwrap() - 1.0).abs());
                // Read between two samples, where a plan's setpoint would be taken.
                let now = wall + 0.06;
                let lag = 7.0 + now - c.read(at(t0, now)).unwrap();
                worst_lag = worst_lag.max(lag.abs());
            }
        }
        eprintln!("radio jitter: worst rate error {worst_rate:.5}, worst lag {worst_lag:.3} s");
        assert!(worst_rate < 0.01, "rate off by {worst_rate}");
        assert!(worst_lag < 0.06, "estimate {worst_lag} s off the truth");
    }

    #[test]
    fn a_stalled_simulator_stops_the_clock_and_the_clock_picks_up_after_it() {
        let t0 = Instant::now();
        let mut c = BootClock::new();
        // Nothing sent from 6 to 7 s: the simulator stalled, its clock standing still.
        let truth = feed(&mut c, t0, 6.0, |_| 1.0);
        let during = c.read(at(t0, 6.9)).unwrap();
        assert!(
            during - truth < 0.1 + 1e-6,
            "{during} vs {truth} at the stall"
        );
        let mut c2 = BootClock::new();
        let truth = feed(&mut c2, t0, 8.0, |w| {
            if (6.0..7.0).contains(&w) {
                0.0
            } else {
                1.0
            }
        });
        let b = c2.read(at(t0, 8.0)).unwrap();
        assert!(
            (b - truth).abs() < 0.03,
            "boot {b}, truth {truth} a second after the stall"
        );
    }

    #[test]
    fn the_rate_is_one_until_the_samples_span_two_seconds_and_stays_in_range() {
        let t0 = Instant::now();
        let mut c = BootClock::new();
        assert!(c.read(t0).is_none());
        c.observe(t0, 1000);
        c.observe(at(t0, 1.0), 1300); // 0.3 of the wall, over 1 s only
        assert_eq!(c.rate(), Some(1.0));
        c.observe(at(t0, 2.5), 1450);
        assert_eq!(c.rate(), Some(RATE_RANGE.0));
        let mut f = BootClock::new();
        f.observe(t0, 0);
        f.observe(at(t0, 3.0), 9000);
        assert_eq!(f.rate(), Some(RATE_RANGE.1));
    }

    #[test]
    fn the_window_forgets_an_old_rate() {
        let t0 = Instant::now();
        let mut c = BootClock::new();
        let mut b = 0.0f64;
        for k in 0..400u32 {
            let wall = k as f64 * 0.1;
            b += if wall < 20.0 { 0.1 } else { 0.095 };
            c.observe(at(t0, wall), (b * 1000.0).round() as u32);
        }
        let r = c.rate().unwrap();
        assert!((r - 0.95).abs() < 0.002, "rate {r}");
    }

    #[test]
    fn a_reordered_sample_is_ignored_and_a_reboot_starts_again() {
        let t0 = Instant::now();
        let mut c = BootClock::new();
        for k in 0..50u32 {
            c.observe(at(t0, k as f64 * 0.1), 60_000 + k * 100);
        }
        let before = c.read(at(t0, 5.0)).unwrap();
        c.observe(at(t0, 5.0), 60_000 + 40 * 100); // 0.9 s old: reordered
        assert_eq!(c.generation(), 0);
        assert!((c.read(at(t0, 5.0)).unwrap() - before).abs() < 1e-9);
        c.observe(at(t0, 5.1), 200); // boot clock back at 0.2 s: a reboot
        assert_eq!(c.generation(), 1);
        let b = c.read(at(t0, 5.1)).unwrap();
        assert!((b - 0.2).abs() < 1e-9, "{b}");
    }

    #[test]
    fn time_boot_ms_wrapping_keeps_counting() {
        let t0 = Instant::now();
        let mut c = BootClock::new();
        let start = u32::MAX - 500;
        for k in 0..30u32 {
            c.observe(at(t0, k as f64 * 0.1), start.wrapping_add(k * 100));
        }
        assert_eq!(c.generation(), 0);
        let b = c.read(at(t0, 2.9)).unwrap();
        let want = (start as f64 + 2900.0) * 1e-3;
        assert!((b - want).abs() < 1e-6, "{b} vs {want}");
    }
}
