//! When to re-plan: drift held above `drift_m` for `drift_hold_s` (re-armed only once the error
//! falls below `hysteresis · drift_m`), a visibility change beyond `visibility_rel` (relative) or
//! an SNR change beyond `snr_db` against the values the flying plan was made for, never two
//! re-plans closer than `min_interval_s`, and failed attempts retried with bounded backoff.
//!
//! Pure: time is plan time in seconds, passed in. The daemon feeds it and asks [`Policy::poll`].

use crate::autopilot::Autopilot;
use crate::config::Replan;
use serde::Serialize;

/// Below this ground speed the vehicle is at rest: a restarted leg costs it nothing.
pub(crate) const AT_REST_MPS: f64 = 1.0;

/// Whether storing a mission now restarts the leg the vehicle flies: on ArduPilot in mission
/// mode, every item stored while AUTO flies restarts the current NAV command, whatever its
/// content or seq (ArduCopter 4.5.7 SITL, 2026-12-21: an identical 23-item re-upload gave 23
/// "Auto mission changed, restarted command", one identical item written beyond the change
/// detector's window gave one), and a restart mid-leg re-starts WPNAV's S-curve from the
/// stopping point at zero speed (at 8 m/s: 2.6 m/s 3 s later, 3.6 m/s 5.5 s later). PX4 keeps
/// the current item and flies on.
pub(crate) fn upload_restarts_leg(fw: Autopilot, mission_mode: bool, speed_mps: f64) -> bool {
    // An unknown speed (NaN) counts as moving.
    let at_rest = speed_mps < AT_REST_MPS;
    fw == Autopilot::Ardupilot && mission_mode && !at_rest
}

/// Why a re-plan was started (several can hold at once).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub(crate) struct Reasons {
    pub drift: bool,
    pub visibility: bool,
    pub(crate) snr: bool,
    /// Heartbeat came back after a hold: the plan must restart from where the vehicle is.
    pub(crate) resume: bool,
    /// A cold multi-start re-plan after a warm one (`replan.refine`): kept only if better.
    pub refine: bool,
}

impl Reasons {
    /// Whether any trigger fired.
    pub fn any(&self) -> bool {
        self.drift || self.visibility || self.snr || self.resume || self.refine
    }
    /// Only a refinement: no condition of the flight asks for a new plan.
    pub(crate) fn refine_only(&self) -> bool {
        self.refine && !(self.drift || self.visibility || self.snr || self.resume)
    }
    /// Whether the re-plan is worth restarting the leg being flown: the link estimates moved
    /// (the plan must change) or the flight resumes after a hold. A drift or a refinement is
    /// not: in mission mode the drift is the autopilot's own pace along its legs, which a new
    /// plan does not change, and the restart costs the vehicle its speed.
    pub(crate) fn worth_a_restart(&self) -> bool {
        self.visibility || self.snr || self.resume
    }
}

impl std::fmt::Display for Reasons {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut parts = vec![];
        if self.drift {
            parts.push("drift");
        }
        if self.visibility {
            parts.push("visibility");
        }
        if self.snr {
            parts.push("snr");
        }
        if self.resume {
            parts.push("resume");
        }
        if self.refine {
            parts.push("refine");
        }
        if parts.is_empty() {
            parts.push("none");
        }
        f.write_str(&parts.join("+"))
    }
}

/// Bounded exponential backoff for failed re-plans and uploads.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Backoff {
    pub(crate) base_s: f64,
    pub(crate) max_s: f64,
    /// Consecutive failures after which the trigger is dropped (it fires again only when its
    /// condition is met anew).
    pub(crate) max_attempts: u32,
    failures: u32,
    not_before: f64,
}

impl Backoff {
    /// A backoff from `base_s`, doubling to at most `max_s`, giving up after `max_attempts`
    /// failures.
    pub fn new(base_s: f64, max_s: f64, max_attempts: u32) -> Self {
        Backoff {
            base_s,
            max_s,
            max_attempts,
            failures: 0,
            not_before: f64::NEG_INFINITY,
        }
    }
    /// Records a failure at `t`; returns the delay before the next attempt, or `None` when the
    /// attempt budget is spent (the counter then restarts).
    pub fn fail(&mut self, t: f64) -> Option<f64> {
        self.failures += 1;
        if self.failures >= self.max_attempts {
            self.failures = 0;
            self.not_before = t + self.max_s;
            return None;
        }
        let d = (self.base_s * 2f64.powi(self.failures as i32 - 1)).min(self.max_s);
        self.not_before = t + d;
        Some(d)
    }
    /// Resets the backoff after a success.
    pub fn succeed(&mut self) {
        self.failures = 0;
        self.not_before = f64::NEG_INFINITY;
    }
    /// Whether a new attempt may start at time `t`.
    pub fn ready(&self, t: f64) -> bool {
        t >= self.not_before
    }
    #[cfg(test)]
    pub fn failures(&self) -> u32 {
        self.failures
    }
}

/// The re-plan trigger state machine.
#[derive(Debug, Clone)]
pub(crate) struct Policy {
    cfg: Replan,
    /// Drift trigger armed (error has been below hysteresis·drift_m since the last drift re-plan).
    drift_armed: bool,
    /// Since when the error has been above drift_m continuously.
    above_since: Option<f64>,
    /// Drift re-plans in a row after which the error never fell below the hysteresis (a
    /// drift that persists: each re-triggers after a doubled hold, so it is never ignored).
    persisting: u32,
    last_replan: Option<f64>,
    /// Values the flying plan was made for.
    basis_vis_km: f64,
    basis_snr_db: f64,
    /// Latest measured values.
    vis_km: f64,
    snr_db: f64,
    resume: bool,
    /// A refinement is due (set by a successful warm re-plan).
    refine: bool,
    pub backoff: Backoff,
}

impl Policy {
    /// A policy with the `[replan]` settings and the link estimates the flying plan was made with.
    pub fn new(cfg: Replan, vis_km: f64, snr_db: f64) -> Self {
        Policy {
            cfg,
            drift_armed: true,
            above_since: None,
            persisting: 0,
            last_replan: None,
            basis_vis_km: vis_km,
            basis_snr_db: snr_db,
            vis_km,
            snr_db,
            resume: false,
            refine: false,
            backoff: Backoff::new(1.0, 16.0, 6),
        }
    }

    /// Feeds one tracking-error sample at plan time `t`.
    pub(crate) fn on_tracking_error(&mut self, t: f64, err_m: f64) {
        if !err_m.is_finite() {
            return;
        }
        if err_m > self.cfg.drift_m {
            self.above_since.get_or_insert(t);
        } else {
            self.above_since = None;
        }
        if err_m < self.cfg.hysteresis * self.cfg.drift_m {
            self.drift_armed = true;
            self.persisting = 0;
        }
    }

    /// How long a drift must be held to trigger: `drift_hold_s` when armed; for a drift that
    /// persists after a drift re-plan, max(drift_hold_s, min_interval_s) doubled per re-plan
    /// in a row (up to 16x).
    fn drift_hold_needed_s(&self) -> f64 {
        if self.drift_armed {
            self.cfg.drift_hold_s
        } else {
            let base = self.cfg.drift_hold_s.max(self.cfg.min_interval_s);
            base * f64::from(1u32 << self.persisting.saturating_sub(1).min(4))
        }
    }

    pub(crate) fn on_visibility(&mut self, vis_km: f64) {
        self.vis_km = vis_km;
    }
    pub(crate) fn on_snr(&mut self, snr_db: f64) {
        self.snr_db = snr_db;
    }
    /// Asks for a re-plan from the measured state (after a heartbeat-loss hold).
    pub(crate) fn request_resume(&mut self) {
        self.resume = true;
    }

    /// Since when the tracking error has been above `drift_m` without a break, if it is.
    pub(crate) fn drift_since(&self) -> Option<f64> {
        self.above_since
    }

    /// The latest measured visibility and SNR (what a re-plan should use).
    pub fn latest(&self) -> (f64, f64) {
        (self.vis_km, self.snr_db)
    }

    /// Which conditions hold at `t`, ignoring the interval and backoff gates.
    pub(crate) fn conditions(&self, t: f64) -> Reasons {
        let hold = self.drift_hold_needed_s();
        let drift = self.above_since.is_some_and(|t0| t - t0 >= hold);
        let visibility =
            (self.vis_km - self.basis_vis_km).abs() > self.cfg.visibility_rel * self.basis_vis_km;
        let snr = (self.snr_db - self.basis_snr_db).abs() > self.cfg.snr_db;
        Reasons {
            drift,
            visibility,
            snr,
            resume: self.resume,
            refine: self.refine,
        }
    }

    /// A re-plan to start now, if any condition holds and the gates are open.
    pub(crate) fn poll(&mut self, t: f64) -> Option<Reasons> {
        let r = self.conditions(t);
        if !r.any() || !self.backoff.ready(t) {
            return None;
        }
        // A resume re-plan is not a choice: it bypasses the minimum interval.
        if !r.resume
            && self
                .last_replan
                .is_some_and(|t0| t - t0 < self.cfg.min_interval_s)
        {
            return None;
        }
        Some(r)
    }

    /// The re-plan started at `t` for `reasons` succeeded with these link parameters.
    pub fn replanned(&mut self, t: f64, reasons: Reasons, vis_km: f64, snr_db: f64) {
        // Every re-plan but a refinement is warm-started: refine it once, later.
        self.refine = self.cfg.refine && !reasons.refine;
        self.last_replan = Some(t);
        self.basis_vis_km = vis_km;
        self.basis_snr_db = snr_db;
        if reasons.drift {
            self.drift_armed = false;
            self.persisting += 1;
        }
        self.above_since = None;
        self.resume = false;
        self.backoff.succeed();
    }

    /// The re-plan due at `t` for `reasons` was not started: uploading it would restart the
    /// leg being flown ([`upload_restarts_leg`]) for a reason not worth it. Its triggers are
    /// consumed as by a re-plan (a drift that persists fires again after a doubled hold), the
    /// link basis and the minimum interval are left alone.
    pub(crate) fn deferred(&mut self, reasons: Reasons) {
        if reasons.drift {
            self.drift_armed = false;
            self.persisting += 1;
            self.above_since = None;
        }
        if reasons.refine {
            self.refine = false;
        }
    }

    /// The refinement started at `t` found no plan better than the flying one by
    /// `refine_gain`: the flying plan stays, and nothing is retried.
    pub(crate) fn refine_rejected(&mut self) {
        self.refine = false;
    }

    /// The re-plan started at `t` failed (solve or upload). Returns the retry delay, or `None`
    /// when the budget is spent and the trigger is dropped until its condition arises anew.
    pub fn failed(&mut self, t: f64, reasons: Reasons) -> Option<f64> {
        if reasons.refine_only() {
            // The flying plan is valid: a refinement is not retried.
            self.refine = false;
            return None;
        }
        let d = self.backoff.fail(t);
        if d.is_none() {
            // Drop the trigger: drift must be held again, estimates must move again.
            if reasons.drift {
                self.above_since = None;
            }
            if reasons.visibility {
                self.basis_vis_km = self.vis_km;
            }
            if reasons.snr {
                self.basis_snr_db = self.snr_db;
            }
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> Replan {
        Replan {
            drift_m: 25.0,
            drift_hold_s: 3.0,
            hysteresis: 0.6,
            min_interval_s: 5.0,
            visibility_rel: 0.2,
            snr_db: 1.0,
            refine: false,
            refine_gain: 0.005,
        }
    }

    /// A warm re-plan schedules one refinement `min_interval_s` later; the refinement itself,
    /// kept, rejected or failed, schedules none and leaves the backoff alone.
    #[test]
    fn refinement_follows_a_warm_replan_once() {
        let mut p = Policy::new(
            Replan {
                refine: true,
                ..cfg()
            },
            0.8,
            6.0,
        );
        assert_eq!(p.poll(1.0), None);
        let drift = Reasons {
            drift: true,
            ..Reasons::default()
        };
        p.replanned(10.0, drift, 0.8, 6.0);
        assert!(p.conditions(12.0).refine);
        assert_eq!(
            p.poll(12.0),
            None,
            "the minimum interval holds a refinement too"
        );
        let r = p.poll(15.5).expect("refinement due");
        assert!(r.refine_only(), "{r}");
        assert_eq!(r.to_string(), "refine");
        p.replanned(15.5, r, 0.8, 6.0);
        assert_eq!(p.poll(40.0), None, "a refinement is not refined again");
        // Rejected: nothing pending.
        p.replanned(50.0, drift, 0.8, 6.0);
        p.refine_rejected();
        assert_eq!(p.poll(60.0), None);
        // Failed: dropped, not retried, no backoff for the other triggers.
        p.replanned(70.0, drift, 0.8, 6.0);
        let r = p.poll(75.5).expect("refinement due");
        assert_eq!(p.failed(75.5, r), None);
        assert_eq!(p.backoff.failures(), 0);
        assert_eq!(p.poll(80.0), None);
        // Switched off: no refinement at all.
        let mut q = Policy::new(cfg(), 0.8, 6.0);
        q.replanned(10.0, drift, 0.8, 6.0);
        assert_eq!(q.poll(30.0), None);
    }

    #[test]
    fn drift_must_be_held() {
        let mut p = Policy::new(cfg(), 0.8, 6.0);
        let mut t = 0.0;
        // Above for 2.9 s, then a dip: no trigger.
        while t < 2.9 {
            p.on_tracking_error(t, 30.0);
            assert!(p.poll(t).is_none(), "t={t}");
            t += 0.1;
        }
        p.on_tracking_error(t, 20.0);
        assert!(p.poll(t).is_none());
        let t0 = t + 0.1;
        let mut fired = None;
        let mut t = t0;
        while t < t0 + 5.0 {
            p.on_tracking_error(t, 30.0);
            if let Some(r) = p.poll(t) {
                fired = Some((t, r));
                break;
            }
            t += 0.1;
        }
        let (tf, r) = fired.expect("drift held 3 s must fire");
        assert!(r.drift && !r.visibility);
        assert!((tf - t0 - 3.0).abs() < 0.11, "{tf} {t0}");
    }

    #[test]
    fn drift_hysteresis_and_min_interval() {
        let mut p = Policy::new(cfg(), 0.8, 6.0);
        for i in 0..40 {
            p.on_tracking_error(i as f64 * 0.1, 30.0);
        }
        let r = p.poll(4.0).unwrap();
        p.replanned(4.0, r, 0.8, 6.0);
        // Still above drift_m but not re-armed (never fell below 15 m): no trigger, even later.
        for i in 0..100 {
            let t = 4.0 + i as f64 * 0.1;
            p.on_tracking_error(t, 24.0 + (i % 3) as f64 * 2.0);
            assert!(p.poll(t).is_none(), "t={t}");
        }
        // Falls below 15 m: re-armed; then above for 3 s -> fires.
        p.on_tracking_error(14.0, 10.0);
        for i in 0..31 {
            p.on_tracking_error(14.1 + i as f64 * 0.1, 40.0);
        }
        assert!(p.poll(17.2).unwrap().drift);
    }

    #[test]
    fn a_drift_that_persists_after_a_replan_triggers_again_with_a_doubling_hold() {
        let mut p = Policy::new(cfg(), 0.8, 6.0);
        let hold = cfg().drift_hold_s.max(cfg().min_interval_s);
        let mut t = 0.0;
        let mut fired = vec![];
        while t < 60.0 {
            // The vehicle cannot keep up: the error never falls below drift_m.
            p.on_tracking_error(t, 40.0);
            if let Some(r) = p.poll(t) {
                assert!(r.drift);
                fired.push(t);
                p.replanned(t, r, 0.8, 6.0);
            }
            t += 0.1;
        }
        assert!(fired.len() >= 3, "{fired:?}");
        // First after drift_hold_s, then after `hold`, then after 2 * hold.
        assert!((fired[0] - cfg().drift_hold_s).abs() < 0.25, "{fired:?}");
        assert!((fired[1] - fired[0] - hold).abs() < 0.25, "{fired:?}");
        assert!((fired[2] - fired[1] - 2.0 * hold).abs() < 0.25, "{fired:?}");
        // Falling below the hysteresis resets it: the next drift needs drift_hold_s again.
        p.on_tracking_error(t, 1.0);
        let t1 = t + 0.1;
        let mut t2 = t1;
        loop {
            p.on_tracking_error(t2, 40.0);
            if p.poll(t2).is_some() {
                break;
            }
            t2 += 0.1;
            assert!(t2 < t1 + 60.0);
        }
        assert!((t2 - t1 - cfg().drift_hold_s).abs() < 0.25, "{t1} {t2}");
    }

    #[test]
    fn min_interval_delays_but_keeps_an_estimate_trigger() {
        let mut p = Policy::new(cfg(), 0.8, 6.0);
        p.on_visibility(0.2);
        let r = p.poll(1.0).unwrap();
        assert!(r.visibility && !r.snr && !r.drift);
        p.replanned(1.0, r, 0.2, 6.0);
        p.on_snr(4.0);
        assert!(p.poll(3.0).is_none(), "inside min_interval");
        assert!(p.poll(6.1).unwrap().snr);
        // A change that comes back within the threshold before the gate opens is forgotten.
        let mut p = Policy::new(cfg(), 0.8, 6.0);
        p.replanned(0.0, Reasons::default(), 0.8, 6.0);
        p.on_visibility(0.5);
        assert!(p.poll(2.0).is_none());
        p.on_visibility(0.75);
        assert!(p.poll(6.0).is_none());
    }

    #[test]
    fn thresholds_are_relative_for_visibility_and_absolute_for_snr() {
        let mut p = Policy::new(cfg(), 1.0, 6.0);
        p.on_visibility(1.19);
        p.on_snr(6.9);
        assert!(p.poll(0.0).is_none());
        p.on_visibility(0.79);
        assert!(p.poll(0.0).unwrap().visibility);
        p.on_visibility(1.0);
        p.on_snr(4.9);
        assert!(p.poll(0.0).unwrap().snr);
    }

    #[test]
    fn backoff_is_bounded_and_drops_the_trigger() {
        let mut p = Policy::new(cfg(), 0.8, 6.0);
        p.on_visibility(0.2);
        let mut t = 0.0;
        let mut delays = vec![];
        loop {
            let r = p.poll(t).expect("trigger pending");
            match p.failed(t, r) {
                Some(d) => {
                    delays.push(d);
                    assert!(p.poll(t + d * 0.5).is_none());
                    t += d;
                }
                None => break,
            }
            assert!(delays.len() < 10, "unbounded");
        }
        assert_eq!(delays, vec![1.0, 2.0, 4.0, 8.0, 16.0]);
        // Dropped: the basis moved to the measured value.
        assert!(p.poll(t + 100.0).is_none());
        p.on_visibility(0.8);
        assert!(p.poll(t + 100.0).unwrap().visibility);
    }

    /// ArduPilot in mission mode, moving: an upload restarts the leg; at rest, on PX4 or in
    /// guided mode it does not.
    #[test]
    fn uploads_restart_the_leg_only_on_ardupilot_in_mission_mode_while_moving() {
        assert!(upload_restarts_leg(Autopilot::Ardupilot, true, 8.0));
        assert!(upload_restarts_leg(Autopilot::Ardupilot, true, f64::NAN));
        assert!(!upload_restarts_leg(Autopilot::Ardupilot, true, 0.3));
        assert!(!upload_restarts_leg(Autopilot::Ardupilot, false, 8.0));
        assert!(!upload_restarts_leg(Autopilot::Px4, true, 8.0));
        let drift = Reasons {
            drift: true,
            ..Reasons::default()
        };
        assert!(!drift.worth_a_restart());
        let refine = Reasons {
            refine: true,
            ..Reasons::default()
        };
        assert!(!refine.worth_a_restart());
        for r in [
            Reasons {
                visibility: true,
                ..drift
            },
            Reasons {
                snr: true,
                ..Reasons::default()
            },
            Reasons {
                resume: true,
                ..Reasons::default()
            },
        ] {
            assert!(r.worth_a_restart(), "{r}");
        }
    }

    /// A deferred drift re-plan consumes the trigger like a re-plan (a persisting drift fires
    /// again after the doubled hold) but leaves the minimum interval open for an estimate.
    #[test]
    fn a_deferred_drift_fires_again_later_and_leaves_the_interval_open() {
        let mut p = Policy::new(cfg(), 0.8, 6.0);
        let mut t = 0.0;
        let mut fired = vec![];
        while t < 40.0 {
            p.on_tracking_error(t, 40.0);
            if let Some(r) = p.poll(t) {
                assert!(r.drift, "{r}");
                fired.push(t);
                p.deferred(r);
            }
            t += 0.1;
        }
        let hold = cfg().drift_hold_s.max(cfg().min_interval_s);
        assert!(fired.len() >= 3, "{fired:?}");
        assert!((fired[0] - cfg().drift_hold_s).abs() < 0.25, "{fired:?}");
        assert!((fired[1] - fired[0] - hold).abs() < 0.25, "{fired:?}");
        assert!((fired[2] - fired[1] - 2.0 * hold).abs() < 0.25, "{fired:?}");
        // An estimate right after a deferral is not held by min_interval_s.
        p.on_visibility(0.2);
        let r = p.poll(t).expect("visibility re-plan");
        assert!(r.visibility, "{r}");
    }

    #[test]
    fn resume_bypasses_interval() {
        let mut p = Policy::new(cfg(), 0.8, 6.0);
        p.replanned(0.0, Reasons::default(), 0.8, 6.0);
        p.request_resume();
        let r = p.poll(0.5).unwrap();
        assert!(r.resume);
        p.replanned(0.5, r, 0.8, 6.0);
        assert!(p.poll(0.6).is_none());
    }
}
