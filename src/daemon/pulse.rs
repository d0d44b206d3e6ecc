//! The run's pulse, for a supervisor: the control loop beats on every tick and leaves a
//! one-line state; whoever supervises the process (the binary's systemd watchdog) reads it.
//! Knows nothing of systemd.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Shared between the run (writer) and its supervisor (reader).
#[derive(Debug)]
pub struct Pulse {
    t0: Instant,
    /// Milliseconds since `t0` of the control loop's last beat.
    last_beat_ms: AtomicU64,
    /// Whether the control loop runs (between the plan's clock start and the run's end).
    looping: AtomicBool,
    state: Mutex<String>,
}

impl Default for Pulse {
    fn default() -> Self {
        Pulse {
            t0: Instant::now(),
            last_beat_ms: AtomicU64::new(0),
            looping: AtomicBool::new(false),
            state: Mutex::new(String::new()),
        }
    }
}

impl Pulse {
    /// The control loop ran now.
    pub fn beat(&self) {
        let ms = self.t0.elapsed().as_millis() as u64;
        self.last_beat_ms.store(ms, Ordering::Relaxed);
    }

    /// The control loop starts (`true`, with a beat) or has ended (`false`).
    pub fn set_looping(&self, on: bool) {
        if on {
            self.beat();
        }
        self.looping.store(on, Ordering::Relaxed);
    }

    /// A one-line state for the supervisor (e.g. systemd's STATUS=).
    pub fn set_state(&self, s: String) {
        if let Ok(mut g) = self.state.lock() {
            *g = s;
        }
    }

    /// The last state set (empty before the first).
    pub fn state(&self) -> String {
        self.state.lock().map(|g| g.clone()).unwrap_or_default()
    }

    /// Whether the run is alive for a watchdog pinged every `period`: outside the control
    /// loop, yes (each start-up and end step is bounded by its own timeout); inside it, only
    /// if the loop beat within the last `period`.
    pub fn alive(&self, period: Duration) -> bool {
        if !self.looping.load(Ordering::Relaxed) {
            return true;
        }
        let now = self.t0.elapsed().as_millis() as u64;
        let last = self.last_beat_ms.load(Ordering::Relaxed);
        alive_at(now, last, period)
    }
}

/// The control loop is alive at `now_ms` if its last beat `last_ms` is within `period`.
fn alive_at(now_ms: u64, last_ms: u64, period: Duration) -> bool {
    now_ms.saturating_sub(last_ms) <= period.as_millis() as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alive_only_while_the_loop_beats_within_the_period() {
        let p = Duration::from_secs(5);
        assert!(alive_at(10_000, 6_000, p));
        assert!(alive_at(10_000, 5_000, p));
        assert!(!alive_at(10_001, 5_000, p));
        assert!(alive_at(0, 0, p));
    }

    #[test]
    fn outside_the_loop_the_run_counts_as_alive() {
        let pulse = Pulse::default();
        assert!(pulse.alive(Duration::ZERO));
        pulse.set_looping(true);
        assert!(pulse.alive(Duration::from_secs(1)));
        std::thread::sleep(Duration::from_millis(30));
        assert!(!pulse.alive(Duration::from_millis(5)), "stale beat counted");
        pulse.beat();
        assert!(pulse.alive(Duration::from_millis(20)));
        pulse.set_looping(false);
        std::thread::sleep(Duration::from_millis(30));
        assert!(pulse.alive(Duration::from_millis(5)));
        pulse.set_state("flying".into());
        assert_eq!(pulse.state(), "flying");
    }
}
