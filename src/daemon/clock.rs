//! The clock the plan is flown on. The plan is a function of time; which time is the user's
//! choice ([`ClockSource`]):
//! - the companion computer's monotonic clock (default): the clock of the world the link rates
//!   live in. A real autopilot's boot clock runs at the same rate (a crystal, tens of ppm).
//! - the autopilot's own boot clock (`--clock autopilot`), estimated from its
//!   GLOBAL_POSITION_INT time_boot_ms ([`crate::mavlink::boot_clock`]): for a simulator whose
//!   physics keeps its own clock. PX4 SIH runs in lockstep and fell to 0.87–0.97 of the wall on
//!   a loaded 2-core machine; a guided stream paced on the wall then asked the simulated
//!   vehicle for up to 1.23 × V_max on its own clock and tracked 1.06 m mean against the 1 m
//!   goal (CI at d678c1f, clock 0.967), and in mission mode a vehicle lagging the wall set off
//!   drift re-plans (CI at 0b14310, clock 0.866).
//!
//! [`PlanClock::now`] reads either as an `Instant`, so the daemon's epochs and
//! durations stay `Instant`s: on the autopilot's clock an instant of a *virtual* clock that
//! agrees with the wall when first read and then advances as the autopilot's boot clock does
//! (monotonic: never behind its last reading; at the wall's rate while the autopilot's clock
//! is unknown, e.g. just after a reboot).

use crate::mavlink::transport::Link;
use std::sync::Mutex;
use std::time::Duration;
use tokio::time::Instant;

/// Which clock the plan's time follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ClockSource {
    /// The companion computer's monotonic clock.
    #[default]
    Companion,
    /// The autopilot's boot clock (time_boot_ms of its GLOBAL_POSITION_INT): for simulators
    /// with their own clock (PX4 SIH lockstep).
    Autopilot,
}

impl ClockSource {
    /// The source as the CLI spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            ClockSource::Companion => "companion",
            ClockSource::Autopilot => "autopilot",
        }
    }
}

/// The plan's clock (see the module docs).
pub struct PlanClock {
    source: ClockSource,
    /// The link whose autopilot's clock is read: followed on [`ClockSource::Autopilot`], only
    /// watched for [`PlanClock::slow_autopilot_clock`] on the companion's.
    link: Option<Link>,
    state: Mutex<Virtual>,
}

/// On the companion's clock, an autopilot clock this far from the wall's rate is worth a
/// warning: a lockstep simulator (PX4 SIH at 0.967 put guided flights 3 % behind). ArduCopter
/// SITL read 1.000; through 50 ms of radio jitter the 5 s fit should spread by about 0.5 %
/// (estimated, not measured).
pub const RATE_WARNING: f64 = 0.02;

/// Whether a fitted autopilot clock rate calls for [`PlanClock::slow_autopilot_clock`]'s
/// warning.
pub fn rate_is_off(rate: f64) -> bool {
    (rate - 1.0).abs() > RATE_WARNING
}

/// The virtual clock of [`ClockSource::Autopilot`].
#[derive(Debug, Clone, Copy, Default)]
struct Virtual {
    /// (virtual instant, boot seconds, reboot generation) the reading is measured from.
    anchor: Option<(Instant, f64, u64)>,
    /// The last reading and the wall instant it was made at.
    last: Option<(Instant, Instant)>,
}

impl Virtual {
    /// The virtual instant at wall instant `wall`, the autopilot's boot clock reading `boot`
    /// (seconds, reboot generation) there, `None` when unknown.
    fn read(&mut self, wall: Instant, boot: Option<(f64, u64)>) -> Instant {
        // Where the clock stands at the wall's rate since the last reading.
        let coasted = self
            .last
            .map_or(wall, |(v, w)| v + wall.saturating_duration_since(w));
        let v = match (boot, self.anchor) {
            (None, _) => coasted,
            (Some((b, g)), Some((va, ba, ga))) if g == ga => {
                let d = b - ba;
                if d >= 0.0 {
                    va + Duration::from_secs_f64(d)
                } else {
                    va.checked_sub(Duration::from_secs_f64(-d)).unwrap_or(va)
                }
            }
            (Some((b, g)), _) => {
                // First reading, or the autopilot rebooted: carry on from where the clock is.
                self.anchor = Some((coasted, b, g));
                coasted
            }
        };
        let v = self.last.map_or(v, |(l, _)| v.max(l));
        self.last = Some((v, wall));
        v
    }
}

impl PlanClock {
    /// A clock of `source`; `link` is read for the autopilot's clock.
    pub fn new(source: ClockSource, link: &Link) -> Self {
        PlanClock {
            source,
            link: Some(link.clone()),
            state: Mutex::new(Virtual::default()),
        }
    }

    /// Now on this clock.
    pub fn now(&self) -> Instant {
        let wall = Instant::now();
        let (ClockSource::Autopilot, Some(link)) = (self.source, &self.link) else {
            return wall;
        };
        let boot = link
            .target_boot_clock(wall.into_std())
            .map(|(b, _, g)| (b, g));
        match self.state.lock() {
            Ok(mut s) => s.read(wall, boot),
            Err(_) => wall,
        }
    }

    /// Seconds since `epoch` on this clock, negative while it is still ahead.
    pub fn reading(&self, epoch: Instant) -> f64 {
        let now = self.now();
        match now.checked_duration_since(epoch) {
            Some(d) => d.as_secs_f64(),
            None => -(epoch - now).as_secs_f64(),
        }
    }

    /// The autopilot's boot clock rate against the wall, as last fitted (`None` on the
    /// companion's clock or before the first GLOBAL_POSITION_INT).
    pub fn rate(&self) -> Option<f64> {
        (self.source == ClockSource::Autopilot)
            .then(|| self.autopilot_rate())
            .flatten()
    }

    fn autopilot_rate(&self) -> Option<f64> {
        let link = self.link.as_ref()?;
        link.target_boot_clock(std::time::Instant::now())
            .map(|(_, r, _)| r)
    }

    /// On the companion's clock: the autopilot clock's fitted rate when it is off the wall's
    /// by more than [`RATE_WARNING`] (`None` otherwise, and always on the autopilot's clock).
    pub fn slow_autopilot_clock(&self) -> Option<f64> {
        (self.source == ClockSource::Companion)
            .then(|| self.autopilot_rate().filter(|r| rate_is_off(*r)))
            .flatten()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t0: Instant, x: f64) -> Instant {
        t0 + Duration::from_secs_f64(x)
    }

    fn secs(a: Instant, b: Instant) -> f64 {
        a.duration_since(b).as_secs_f64()
    }

    #[test]
    fn the_virtual_clock_starts_at_the_wall_and_advances_with_the_boot_clock() {
        let t0 = Instant::now();
        let mut v = Virtual::default();
        // Unknown boot clock: the wall.
        assert_eq!(v.read(t0, None), t0);
        // First boot reading: continues from the wall's reading.
        let a = v.read(s(t0, 1.0), Some((100.0, 0)));
        assert!((secs(a, t0) - 1.0).abs() < 1e-9);
        // The boot clock at 0.9 of the wall: 10 wall seconds are 9 on the plan's clock.
        let b = v.read(s(t0, 11.0), Some((109.0, 0)));
        assert!((secs(b, a) - 9.0).abs() < 1e-9);
        // A boot estimate that steps back never takes the clock back.
        let c = v.read(s(t0, 11.1), Some((108.9, 0)));
        assert_eq!(c, b);
    }

    #[test]
    fn after_a_reboot_the_clock_coasts_then_follows_the_new_boot_clock() {
        let t0 = Instant::now();
        let mut v = Virtual::default();
        v.read(t0, Some((50.0, 0)));
        let a = v.read(s(t0, 5.0), Some((55.0, 0)));
        // Rebooted: no estimate for a second, the clock runs at the wall's rate.
        let b = v.read(s(t0, 6.0), None);
        assert!((secs(b, a) - 1.0).abs() < 1e-9);
        // The new generation reads 0.5 s: the clock carries on from b, not back to 0.5.
        let c = v.read(s(t0, 6.5), Some((0.5, 1)));
        assert!((secs(c, b) - 0.5).abs() < 1e-9);
        let d = v.read(s(t0, 8.5), Some((2.5, 1)));
        assert!((secs(d, c) - 2.0).abs() < 1e-9);
    }

    #[test]
    fn a_rate_two_percent_off_the_wall_is_worth_a_warning() {
        assert!(rate_is_off(0.967) && rate_is_off(0.8) && rate_is_off(1.03));
        assert!(!rate_is_off(1.0) && !rate_is_off(0.985) && !rate_is_off(1.015));
    }

    #[test]
    fn the_companion_clock_is_the_wall() {
        // The companion's clock with no autopilot heard.
        let c = PlanClock {
            source: ClockSource::Companion,
            link: None,
            state: Mutex::new(Virtual::default()),
        };
        let before = Instant::now();
        let n = c.now();
        assert!(n >= before && n <= Instant::now());
        assert!(c.rate().is_none() && c.slow_autopilot_clock().is_none());
        assert!(c.reading(before) >= 0.0);
        assert!(c.reading(Instant::now() + Duration::from_secs(5)) < -4.0);
    }
}
