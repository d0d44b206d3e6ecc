//! The end of a run: drain the re-plan in flight (or cut it and record what the vehicle may
//! hold), stop the stream with a hold where authority allows, drain the owned tasks, write
//! the flight record, and build the summary; and the restore of the last valid mission after
//! a cut or failed upload (ArduPilot).

use super::flight::{log_state, Flight};
use super::status::{FlightState, Outcome, RunSummary};
use super::wiring;
use crate::autopilot::Autopilot;
use std::time::Duration;

/// Bound on draining the tasks (estimates listener, stream) at the end.
const TASK_DRAIN: Duration = Duration::from_secs(2);

impl Flight {
    /// Ends the run: drains the re-plan (or cuts it), stops the stream with a hold where
    /// authority allows, drains the tasks, and returns the summary.
    pub async fn finish(mut self, outcome: Outcome) -> RunSummary {
        self.drain_replan().await;
        self.stop_with_hold(outcome).await;
        self.state = log_state(
            self.state,
            match outcome {
                Outcome::HorizonEnd => FlightState::Finished,
                Outcome::PilotTookOver => FlightState::PilotInControl,
                _ => FlightState::Stopped,
            },
        );
        self.drain_tasks().await;
        self.write_record();
        self.summary(outcome)
    }

    /// Writes the flight record into `record_dir` and keeps its score for the summary.
    fn write_record(&mut self) {
        let Some(dir) = self.cfg.record_dir.clone() else {
            return;
        };
        if self.epoch.is_none() {
            return; // nothing was flown
        }
        match self.recorder.finish(&dir) {
            Ok(Some(s)) => {
                tracing::info!(
                    flown_avg_throughput_bps = s.flown_avg_throughput_bps,
                    planned_avg_throughput_bps = s.planned_avg_throughput_bps,
                    ratio = s.ratio,
                    dir = %dir.display(),
                    "flight record written"
                );
                self.flown_score = Some(s);
            }
            Ok(None) => {
                tracing::info!(dir = %dir.display(), "flight record written (too short to score)")
            }
            Err(e) => tracing::warn!(error = %e, "flight record"),
        }
    }

    /// Stops without a summary (an error before the flight): no hold unless authority.
    pub async fn stop(&mut self) {
        self.drain_replan().await;
        self.stop_with_hold(Outcome::Fault).await;
        self.drain_tasks().await;
    }

    async fn drain_tasks(&mut self) {
        if let Some(t) = self.stream_task.take() {
            t.abort();
        }
        self.stream = None;
        self.tasks.abort_all();
        let _ = tokio::time::timeout(TASK_DRAIN, async {
            while self.tasks.join_next().await.is_some() {}
        })
        .await;
    }

    /// A re-plan in flight at the end: an upload may complete within the drain bound (then
    /// the vehicle holds the new mission); else it is cut and the vehicle's holding recorded.
    async fn drain_replan(&mut self) {
        let Some(mut r) = self.replan.take() else {
            return;
        };
        if !self.authority.holds() {
            if let Some(held) = r.abort(self.fw) {
                self.vehicle_mission = Some(held);
            }
            return;
        }
        match tokio::time::timeout(super::startup::UPLOAD_DRAIN, r.join()).await {
            Ok(Some(d)) => self.finish_replan(d).await,
            Ok(None) => {}
            Err(_) => {
                if let Some(held) = r.abort(self.fw) {
                    tracing::error!(vehicle_holds = %held, "re-plan upload cut at the stop");
                    self.vehicle_mission = Some(held);
                }
            }
        }
    }

    pub fn summary(&self, outcome: Outcome) -> RunSummary {
        RunSummary {
            outcome,
            mode: self.cfg.mode.as_str(),
            clock: self.cfg.clock.as_str(),
            clock_rate: self.clock.rate(),
            flown_s: self.flown_s,
            replans: self.records.clone(),
            replan_failures: self.replan_failures,
            upload_failures: self.upload_failures,
            tracking_error_mean_m: self.errors.mean_m(),
            tracking_error_max_m: self.errors.max_m,
            heartbeat_losses: self.hb_losses,
            pace_commands: self.pacer.sent,
            pace_off: self.pacer.off.clone(),
            final_plan_avg_throughput_bps: self.active.plan.summary.avg_throughput_bps,
            estimates_received: self.estimates_received,
            estimates_rejected: self.estimates_rejected,
            refinements_rejected: self.refines_rejected,
            setpoints_sent: self
                .stream_stats
                .sent
                .load(std::sync::atomic::Ordering::Relaxed),
            takeover: self.takeover.clone(),
            takeover_texts: self.takeover_texts(),
            vehicle_mission: self.vehicle_mission.clone(),
            error: self.error.clone(),
            flown_avg_throughput_bps: self
                .flown_score
                .as_ref()
                .map(|s| s.flown_avg_throughput_bps),
            planned_avg_throughput_bps: self
                .flown_score
                .as_ref()
                .map(|s| s.planned_avg_throughput_bps),
            flown_ratio: self.flown_score.as_ref().map(|s| s.ratio),
            flight_record: self
                .flown_score
                .as_ref()
                .and(self.cfg.record_dir.as_ref())
                .map(|d| d.join("flight.json").display().to_string()),
        }
    }

    /// Re-uploads the last valid mission after a cut or failed upload, where authority allows
    /// (ArduPilot writes items in place; PX4 keeps its previous mission and needs nothing).
    pub async fn restore_mission(&mut self) {
        if self.fw != Autopilot::Ardupilot || !self.may_command() {
            return;
        }
        let Some(items) = self.items.clone() else {
            return;
        };
        match tokio::time::timeout(
            super::startup::UPLOAD_DRAIN,
            wiring::upload(&self.link, &items, true),
        )
        .await
        {
            Ok(Ok(up)) => {
                tracing::warn!(
                    items = up.items,
                    "the last valid mission was restored on the vehicle"
                );
                self.vehicle_mission =
                    Some("the last valid mission (restored after a failed upload)".into());
            }
            Ok(Err(e)) => {
                tracing::error!(error = %e, "restoring the last valid mission failed");
                self.vehicle_mission = Some(format!(
                    "unknown: restoring the last valid mission failed: {e}"
                ));
            }
            Err(_) => {
                self.vehicle_mission =
                    Some("unknown: restoring the last valid mission timed out".into());
            }
        }
    }
}
