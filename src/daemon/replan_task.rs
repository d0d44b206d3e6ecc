//! The re-plan task: one at a time, owned by the flight (never detached): solve on a blocking
//! thread, check the plan on the dry run's path, build the mission, upload it, make the right
//! item current. Its typed errors carry what the vehicle holds afterwards.

use super::flight::{Flight, MAX_LEAD_S, MIN_LEAD_S};
use super::policy::{upload_restarts_leg, Reasons};
use super::replan::{self, propagate, ActivePlan, ReplanStart};
use super::status::ReplanRecord;
use super::wiring::{self, MissionItems};
use super::RunMode;
use crate::autopilot::Autopilot;
use crate::config::PlanarState;
use crate::mavlink::mission::{MissionError, PreviousMission};
use crate::mission::legs::LegKinematics;
use crate::trajectory::Plan;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;
use tokio::task::JoinHandle;
use tokio::time::Instant;

/// How a re-plan failed.
#[derive(Debug, thiserror::Error)]
pub(super) enum ReplanError {
    #[error("solve: {0}")]
    Solve(String),
    #[error("plan refused by the flight checks: {0}")]
    Check(String),
    #[error("mission: {0}")]
    Mission(String),
    #[error("upload: {0}")]
    Upload(MissionError),
    #[error("set current {seq}: {source}")]
    SetCurrent { seq: u16, source: MissionError },
    #[error("mission start after set current {seq}: {source}")]
    Resume {
        seq: u16,
        source: crate::mavlink::guided::CommandError,
    },
}

impl ReplanError {
    /// Whether the vehicle's mission was touched (an upload or set-current failure).
    fn is_upload(&self) -> bool {
        matches!(
            self,
            ReplanError::Upload(_) | ReplanError::SetCurrent { .. } | ReplanError::Resume { .. }
        )
    }
    /// What the vehicle holds after this failure.
    fn previous(&self) -> PreviousMission {
        match self {
            ReplanError::Upload(e) => e.previous().unwrap_or(PreviousMission::MaybeChanged),
            // The upload completed: the vehicle holds the new mission, current item unknown.
            ReplanError::SetCurrent { .. } | ReplanError::Resume { .. } => {
                PreviousMission::Replaced
            }
            _ => PreviousMission::Intact,
        }
    }
}

/// The result of one re-plan task.
pub(super) struct ReplanDone {
    reasons: Reasons,
    triggered_s: f64,
    drift_since_s: Option<f64>,
    started: Instant,
    start: ReplanStart,
    result: Result<ReplanOutcome, ReplanError>,
}

/// A finished re-plan's trigger and start.
struct DoneInfo {
    reasons: Reasons,
    triggered_s: f64,
    drift_since_s: Option<f64>,
    start: ReplanStart,
}

/// A re-plan's new plan.
struct Planned {
    ap: ActivePlan,
    items: Option<MissionItems>,
    solve_ms: f64,
    n_items: usize,
}

/// What a re-plan task that did not fail produced.
enum ReplanOutcome {
    /// A new plan, on the vehicle (mission mode, with its items) or ready to stream.
    Planned(Box<Planned>),
    /// A refinement that did not beat the flying plan by `replan.refine_gain` over the same
    /// slots: nothing was uploaded.
    NotBetter {
        new_bps: f64,
        flying_bps: f64,
        solve_ms: f64,
    },
}

/// Phases of the task, for what an abort leaves on the vehicle.
const PHASE_SOLVING: u8 = 0;
const PHASE_UPLOADING: u8 = 1;
const PHASE_DONE: u8 = 2;

/// A running re-plan: its task and its phase.
pub(super) struct ReplanTask {
    handle: JoinHandle<ReplanDone>,
    phase: Arc<AtomicU8>,
}

impl ReplanTask {
    /// Waits for the task (None if it panicked or was aborted).
    pub async fn join(&mut self) -> Option<ReplanDone> {
        (&mut self.handle).await.ok()
    }

    /// Cuts the task now. Returns what the vehicle may hold when an upload was in progress.
    pub(crate) fn abort(self, fw: Autopilot) -> Option<String> {
        self.handle.abort();
        (self.phase.load(Ordering::SeqCst) == PHASE_UPLOADING).then(|| wiring::held_after_cut(fw))
    }
}

/// Whether a refinement delivering `new_bps` replaces a flying plan delivering `flying_bps`
/// over the same slots: only by more than the relative `gain` (never when either is unknown).
fn refinement_wins(new_bps: f64, flying_bps: f64, gain: f64) -> bool {
    new_bps.is_finite() && flying_bps.is_finite() && new_bps > flying_bps * (1.0 + gain)
}

impl Flight {
    /// Whether a re-plan for `reasons` solves cold (the multi-start set) instead of warm from
    /// the flying plan: a refinement, and every re-plan uploaded in ArduPilot's AUTO. There a
    /// refinement is never uploaded (it would restart the leg again), so the one upload must
    /// carry the best plan: a warm fog re-plan reached 95.4 % of the cold plan's throughput in
    /// the replan bench (2026-12-22), and the ~5 s the restart costs dwarf a cold solve's
    /// extra tenths of a second (the state is propagated over the cold lead).
    fn solves_cold(&self, reasons: Reasons) -> bool {
        reasons.refine_only() || self.ardupilot_auto()
    }

    /// Mission mode on ArduPilot: every item stored while AUTO flies restarts the current NAV
    /// command.
    fn ardupilot_auto(&self) -> bool {
        self.fw == Autopilot::Ardupilot && self.cfg.mode == RunMode::Mission
    }
}

/// Where and how much later a plan flown after an upload that restarts the leg (vehicle in
/// `state` at the restart) sets off: ArduCopter brakes to its stopping point, settles, and its
/// S-curve from rest trails a plan that sets off at `a_max` (toward up to `v_max`): the plan
/// starts there at rest, that many seconds later. Other kinematics keep `state`, no wait.
fn restart_start(
    state: PlanarState,
    k: LegKinematics,
    a_max: f64,
    v_max: f64,
) -> (PlanarState, f64) {
    match k {
        LegKinematics::ArduCopter(ac) => {
            let (pos, vel) = ([state.x_m, state.y_m], [state.vx_mps, state.vy_mps]);
            let p = ac.stopping_point(pos, vel);
            let wait = ac.restart_settle_s(vel[0].hypot(vel[1])) + ac.start_lag_s(v_max, a_max);
            let rest = PlanarState {
                x_m: p[0],
                y_m: p[1],
                vx_mps: 0.0,
                vy_mps: 0.0,
            };
            (rest, wait)
        }
        _ => (state, 0.0),
    }
}

impl Flight {
    /// The state a re-plan starts from at mission time `tau_s` = now + `lead`.
    fn replan_state(&self, reasons: Reasons, lead: f64) -> Option<PlanarState> {
        let guided = self.cfg.mode == RunMode::Guided;
        let v_max = self.cfg.mission.vehicle.v_max_mps;
        if guided && !reasons.resume && self.stream.is_some() {
            // Guided: start from the commanded state at the switch time (no jump).
            let base = self.pending.clone().unwrap_or_else(|| self.active.clone());
            let k = base.sample(self.tau()? + lead);
            return Some(PlanarState {
                x_m: k.pos[0],
                y_m: k.pos[1],
                vx_mps: k.vel[0],
                vy_mps: k.vel[1],
            });
        }
        // Mission mode, or a resume after a heartbeat loss: the measured position and
        // velocity, propagated over the lead and the measurement's age.
        let m = self.measured?;
        let age = m.at.elapsed().as_secs_f64();
        Some(propagate(
            PlanarState {
                x_m: m.pos[0],
                y_m: m.pos[1],
                vx_mps: m.vel[0],
                vy_mps: m.vel[1],
            },
            lead + age,
            v_max,
        ))
    }

    /// The queue a re-plan starts with: a fresh BUF_BITS estimate, else the plan's own.
    fn replan_queue_bits(&self, tau_s: f64) -> f64 {
        let base = self.pending.clone().unwrap_or_else(|| self.active.clone());
        self.queue_bits.unwrap_or_else(|| base.queue_bits_at(tau_s))
    }

    /// Starts a re-plan task at mission time `tau`, unless the daemon may not command.
    pub(super) fn start_replan(&mut self, tau: f64, reasons: Reasons) -> Option<ReplanTask> {
        if !self.may_command() {
            return None;
        }
        let speed = self.measured.map_or(f64::NAN, |m| m.vel[0].hypot(m.vel[1]));
        let mission_mode = self.cfg.mode == RunMode::Mission;
        let ap_mission = self.ardupilot_auto();
        let restarts = upload_restarts_leg(self.fw, mission_mode, speed);
        if !reasons.worth_a_restart() && (restarts || (ap_mission && reasons.refine_only())) {
            // Mid-leg that costs the vehicle its speed; a drift (its own pace along the legs)
            // or a refinement is not worth that. A refinement is not uploaded at rest either:
            // it follows a re-plan the vehicle is about to set off on (measured on SITL: a
            // refinement stored then held the vehicle 4 s at the re-plan's start).
            tracing::info!(reason = %reasons, tau, speed_mps = speed,
                "re-plan not uploaded: every mission item stored while ArduPilot's AUTO flies a leg restarts that leg; the vehicle flies on with its mission");
            self.policy.deferred(reasons);
            return None;
        }
        let lead = if self.solves_cold(reasons) {
            self.lead_s.max(self.cold_lead_s)
        } else {
            self.lead_s
        };
        let mut tau_s = tau + lead;
        let mut state = self.replan_state(reasons, lead)?;
        if ap_mission {
            // The upload will restart the leg (about when the solve ends): ArduPilot brakes to
            // its stopping point and sets off from rest on an S-curve, so the new plan starts
            // there, at rest, when the vehicle will be off the mark (a vehicle at rest: where
            // it is, after the S-curve's start lag).
            let a_max = self.cfg.mission.vehicle.a_max_mps2;
            let v_max = self.cfg.mission.vehicle.v_max_mps;
            let (rest, wait_s) =
                restart_start(state, self.checks.kinematics(self.fw), a_max, v_max);
            tracing::info!(reason = %reasons, x_m = rest.x_m, y_m = rest.y_m, wait_s,
                "the upload restarts ArduPilot's leg: the re-plan starts at its stopping point, at rest");
            state = rest;
            tau_s += wait_s;
        }
        let (vis, snr) = self.policy.latest();
        let start = ReplanStart {
            tau_s,
            state,
            queue_bits: self.replan_queue_bits(tau_s),
            visibility_km: vis,
            reference_snr_db: snr,
        };
        self.spawn_replan(tau, reasons, start)
    }

    fn spawn_replan(
        &mut self,
        tau: f64,
        reasons: Reasons,
        start: ReplanStart,
    ) -> Option<ReplanTask> {
        let mission = match replan::replan_mission(&self.cfg.mission, &start) {
            Ok(m) => m,
            Err(e) if reasons.refine_only() => {
                // Too late to refine (or nothing to refine): the flying plan is valid.
                tracing::info!(error = %e, "refinement skipped");
                self.policy.refine_rejected();
                return None;
            }
            Err(e) => {
                tracing::warn!(reason = %reasons, error = %e, "no re-plan");
                self.replan_failures += 1;
                let _ = self.policy.failed(tau, reasons);
                return None;
            }
        };
        tracing::info!(reason = %reasons, tau, start_s = start.tau_s, x_m = start.state.x_m, y_m = start.state.y_m,
            queue_bits = start.queue_bits, visibility_km = start.visibility_km, snr_db = start.reference_snr_db, "re-plan started");
        let drift_since_s = if reasons.drift {
            self.policy.drift_since()
        } else {
            None
        };
        let link = self.link.clone();
        let fw = self.fw;
        let home = self.home.unwrap_or(self.cfg.mission.site.source);
        let checks = self.checks.clone();
        let original = self.cfg.mission.clone();
        let mission_mode = self.cfg.mode == RunMode::Mission;
        let generation = self.active.generation + 1;
        let epoch = self.epoch;
        let clock = self.clock.clone();
        let started = Instant::now();
        let prev = self.active.plan.clone();
        // The new plan's slot 0 on the flying plan's clock.
        let t_prev_s = start.tau_s - self.active.t0_s;
        let planner = self.cfg.planner.clone();
        // A refinement solves cold (the multi-start set) and must beat what the flying plan
        // delivers over the same slots.
        let refine = reasons.refine_only();
        let cold = self.solves_cold(reasons);
        let flying_bps = self.active.planned_throughput_after(start.tau_s);
        let gain = self.cfg.mission.replan.refine_gain;
        let phase = Arc::new(AtomicU8::new(PHASE_SOLVING));
        let ph = phase.clone();
        let handle = tokio::spawn(async move {
            let result = async {
                let t = std::time::Instant::now();
                let plan: Plan = tokio::task::spawn_blocking(move || {
                    planner(&mission, (!cold).then_some((&prev, t_prev_s)))
                })
                .await
                .map_err(|e| ReplanError::Solve(format!("planner task: {e}")))?
                .map_err(ReplanError::Solve)?;
                let solve_ms = t.elapsed().as_secs_f64() * 1e3;
                wiring::check_plan(&plan, &checks)
                    .map_err(|e| ReplanError::Check(e.to_string()))?;
                let new_bps = plan.summary.avg_throughput_bps;
                if refine && !refinement_wins(new_bps, flying_bps, gain) {
                    return Ok(ReplanOutcome::NotBetter {
                        new_bps,
                        flying_bps,
                        solve_ms,
                    });
                }
                let ap = ActivePlan::new(plan, start.tau_s, generation);
                if !mission_mode {
                    return Ok(ReplanOutcome::Planned(Box::new(Planned {
                        ap,
                        items: None,
                        solve_ms,
                        n_items: 0,
                    })));
                }
                let items = wiring::build_items(
                    &ap,
                    &original,
                    fw,
                    home,
                    false,
                    start.tau_s,
                    checks.kinematics(fw),
                )
                .map_err(ReplanError::Mission)?;
                ph.store(PHASE_UPLOADING, Ordering::SeqCst);
                let up = wiring::upload(&link, &items, false)
                    .await
                    .map_err(ReplanError::Upload)?;
                let now = epoch.map_or(start.tau_s, |e| clock.reading(e));
                let seq = items.item_to_fly_next(now);
                wiring::set_current(&link, seq)
                    .await
                    .map_err(|source| ReplanError::SetCurrent { seq, source })?;
                if fw == Autopilot::Ardupilot {
                    // An item stored while AUTO flies can put a DO item at the NAV index being
                    // flown; ArduCopter 4.5.7 then reports "Auto mission changed but failed to
                    // restart command", ends the mission and holds where it is, and a set-current
                    // leaves it stopped at the new item (SITL, 2026-12-22). MISSION_START resumes
                    // a stopped mission there and leaves a running one alone.
                    wiring::resume_mission(&link)
                        .await
                        .map_err(|source| ReplanError::Resume { seq, source })?;
                }
                Ok(ReplanOutcome::Planned(Box::new(Planned {
                    ap,
                    items: Some(items),
                    solve_ms,
                    n_items: up.items,
                })))
            }
            .await;
            ph.store(PHASE_DONE, Ordering::SeqCst);
            ReplanDone {
                reasons,
                triggered_s: tau,
                drift_since_s,
                started,
                start,
                result,
            }
        });
        Some(ReplanTask { handle, phase })
    }

    /// Applies a finished re-plan: switches plans, or records the failure (restoring the last
    /// valid mission where an upload may have left a mix and authority allows).
    pub(super) async fn finish_replan(&mut self, d: ReplanDone) {
        let tau = self.tau().unwrap_or(0.0);
        let latency = d.started.elapsed().as_secs_f64();
        if !self.may_command() {
            tracing::warn!("re-plan finished after the daemon lost authority: discarded");
            return;
        }
        let ReplanDone {
            reasons,
            triggered_s,
            drift_since_s,
            started: _,
            start,
            result,
        } = d;
        let d = DoneInfo {
            reasons,
            triggered_s,
            drift_since_s,
            start,
        };
        match result {
            Ok(ReplanOutcome::NotBetter {
                new_bps,
                flying_bps,
                solve_ms,
            }) => {
                self.refines_rejected += 1;
                self.policy.refine_rejected();
                tracing::info!(
                    solve_ms,
                    refined_bps = new_bps,
                    flying_bps,
                    gain = self.cfg.mission.replan.refine_gain,
                    "refinement found no better plan; the flying plan stays"
                );
            }
            Ok(ReplanOutcome::Planned(planned)) => self.switch_to(*planned, &d, tau, latency),
            Err(e) => {
                let held = e.previous();
                if e.is_upload() {
                    self.upload_failures += 1;
                } else {
                    self.replan_failures += 1;
                }
                let retry = self.policy.failed(tau, d.reasons);
                tracing::error!(reason = %d.reasons, error = %e, vehicle_holds = %held, retry_in_s = ?retry,
                    "re-plan failed; the last valid plan keeps flying");
                match held {
                    PreviousMission::Intact => {}
                    PreviousMission::MaybeChanged => self.restore_mission().await,
                    PreviousMission::Replaced => {
                        // Uploaded, but the current item is not confirmed: the vehicle flies
                        // the new items from an unknown point; the plan clock stays the old
                        // plan's (the new items follow the same trajectory from tau_s).
                        self.vehicle_mission = Some(format!(
                            "the re-planned mission (generation {}), current item unconfirmed",
                            self.active.generation + 1
                        ));
                    }
                }
            }
        }
    }

    fn switch_to(&mut self, planned: Planned, d: &DoneInfo, tau: f64, latency: f64) {
        let Planned {
            ap,
            items,
            solve_ms,
            n_items,
        } = planned;
        let guided = self.cfg.mode == RunMode::Guided;
        if guided && tau > d.start.tau_s - 0.5 / self.cfg.mission.mission.setpoint_hz {
            // Too late to switch without a jump: retry with a longer lead.
            self.lead_s = (self.lead_s * 2.0).min(MAX_LEAD_S);
            self.replan_failures += 1;
            let _ = self.policy.failed(tau, d.reasons);
            tracing::warn!(
                latency_s = latency,
                new_lead_s = self.lead_s,
                "re-plan finished after its switch time; discarded, keeping the current plan"
            );
            return;
        }
        let before = self.active.mean_distance_from_source_after(d.start.tau_s);
        let after = ap.mean_distance_from_source_after(d.start.tau_s);
        let avg = ap.plan.summary.avg_throughput_bps;
        let ap = Arc::new(ap);
        self.recorder.set_plan(&ap.plan, ap.t0_s);
        if guided {
            if self.stream.is_none() {
                // Resumed after a heartbeat loss: the stream restarts from where the vehicle is.
                let here = self
                    .measured_ned()
                    .unwrap_or(self.plan_start_setpoint().pos);
                self.start_stream(super::stream::hold_source(here));
            }
            let src = self.follow_source(self.active.clone(), Some(ap.clone()));
            self.set_source(src);
            self.pending = Some(ap);
        } else {
            self.active = ap;
            self.items = items;
            self.pacer.reset();
        }
        // Keep the lead a bit above what (warm / cold) re-plans take.
        if self.solves_cold(d.reasons) {
            self.cold_lead_s = (1.5 * latency).clamp(MIN_LEAD_S, MAX_LEAD_S);
        } else {
            self.lead_s = (1.5 * latency).clamp(MIN_LEAD_S, MAX_LEAD_S);
        }
        self.policy.replanned(
            tau,
            d.reasons,
            d.start.visibility_km,
            d.start.reference_snr_db,
        );
        tracing::info!(
            reason = %d.reasons,
            solve_ms,
            latency_ms = latency * 1e3,
            avg_throughput_bps = avg,
            items_uploaded = n_items,
            mean_distance_before_m = before,
            mean_distance_after_m = after,
            "re-plan done"
        );
        self.records.push(ReplanRecord {
            at_s: tau,
            triggered_s: d.triggered_s,
            drift_since_s: d.drift_since_s,
            reason: d.reasons.to_string(),
            solve_ms,
            latency_ms: latency * 1e3,
            avg_throughput_bps: avg,
            items_uploaded: n_items,
            mean_distance_before_m: before,
            mean_distance_after_m: after,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::{refinement_wins, restart_start};
    use crate::config::PlanarState;
    use crate::mission::legs::{AcKinematics, LegKinematics, Px4Kinematics};

    #[test]
    fn a_restarted_arducopter_leg_starts_at_its_stopping_point_at_rest() {
        let s = PlanarState {
            x_m: 100.0,
            y_m: 0.0,
            vx_mps: 8.0,
            vy_mps: 0.0,
        };
        let ac = AcKinematics::default();
        let (r, wait) = restart_start(s, LegKinematics::ArduCopter(ac), 2.0, 10.0);
        // PSC_POSXY_P 1, WPNAV_ACCEL 2.5 m/s²: ½·2.5 + 64/5 = 14.05 m ahead.
        assert!((r.x_m - 114.05).abs() < 1e-9 && r.y_m == 0.0, "{r:?}");
        assert_eq!((r.vx_mps, r.vy_mps), (0.0, 0.0));
        let expect = ac.restart_settle_s(8.0) + ac.start_lag_s(10.0, 2.0);
        assert!((wait - expect).abs() < 1e-12 && wait > 3.0, "{wait}");
        // PX4 keeps flying its leg: the state is kept.
        let px4 = LegKinematics::Px4(Px4Kinematics::default());
        assert_eq!(restart_start(s, px4, 2.0, 10.0), (s, 0.0));
    }

    #[test]
    fn a_refinement_must_win_by_the_gain() {
        assert!(refinement_wins(2.02e7, 2.0e7, 0.005));
        assert!(!refinement_wins(2.009e7, 2.0e7, 0.005));
        assert!(!refinement_wins(2.0e7, 2.0e7, 0.0));
        assert!(!refinement_wins(f64::NAN, 2.0e7, 0.005));
        assert!(!refinement_wins(2.0e7, f64::NAN, 0.005));
    }
}
