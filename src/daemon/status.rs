//! What the user sees: one JSON status line per second (`--status-json`) and the final summary.

use super::estimates::Estimate;
use serde::Serialize;

/// The daemon's flight state, as logged and reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightState {
    Connecting,
    Preparing,
    /// Waiting for the pilot (no `--arm`) or the takeoff to finish.
    WaitingForStart,
    Flying,
    /// The vehicle's HEARTBEAT is lost: nothing is commanded, the vehicle's own failsafe acts.
    Holding,
    /// Someone else changed the mode, disarmed or landed the vehicle: nothing more is commanded.
    PilotInControl,
    Finished,
    Stopped,
}

/// The last estimate received and how old it is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LastEstimate {
    pub name: &'static str,
    pub value: f64,
    pub(crate) age_s: f64,
}

impl LastEstimate {
    /// The status line's view of `e`, `age_s` old.
    pub fn new(e: &Estimate, age_s: f64) -> Self {
        LastEstimate {
            name: e.kind.wire_name(),
            value: e.value,
            age_s,
        }
    }
}

/// One `--status-json` line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// Mission time, seconds (None before the plan's clock starts).
    pub plan_time_s: Option<f64>,
    pub state: FlightState,
    pub tracking_error_m: Option<f64>,
    /// Mission item the vehicle reports as current (mission mode).
    pub(crate) current_item: Option<u16>,
    pub replans: u32,
    pub plan_generation: u32,
    pub last_estimate: Option<LastEstimate>,
    pub(crate) heartbeat_age_s: Option<f64>,
    /// Whether the daemon holds control authority (it commands nothing without it).
    pub authority: &'static str,
    /// The running flown score (exact, over the slots flown so far) beside the first plan's.
    pub flown_avg_throughput_bps: Option<f64>,
    pub planned_avg_throughput_bps: Option<f64>,
    pub(crate) flown_ratio: Option<f64>,
}

/// Accumulates tracking-error statistics over a flight.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub(crate) struct ErrorStats {
    pub samples: u64,
    pub max_m: f64,
    sum_m: f64,
}

impl ErrorStats {
    /// Adds one tracking error, metres (a non-finite one is ignored).
    pub fn add(&mut self, e: f64) {
        if e.is_finite() {
            self.samples += 1;
            self.sum_m += e;
            self.max_m = self.max_m.max(e);
        }
    }
    /// The mean tracking error so far, metres (0 before any sample).
    pub fn mean_m(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            self.sum_m / self.samples as f64
        }
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The plan's horizon ended.
    HorizonEnd,
    /// SIGINT/SIGTERM.
    Signal,
    /// The vehicle's heartbeat never came back before the horizon ended.
    HeartbeatLost,
    /// Someone else (a pilot, a ground station, a failsafe) changed the mode, disarmed or
    /// landed the vehicle: the daemon stopped commanding at once.
    PilotTookOver,
    /// A command or an upload the flight needed failed after the flight had begun.
    Fault,
}

/// One re-plan, as recorded in the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplanRecord {
    /// Mission time the new plan took over (mission mode: set-current confirmed).
    pub at_s: f64,
    /// Mission time the re-plan was triggered.
    pub triggered_s: f64,
    /// For a drift re-plan: when the tracking error went above `drift_m` (and stayed there).
    pub drift_since_s: Option<f64>,
    pub reason: String,
    pub solve_ms: f64,
    /// Trigger to new mission acknowledged (mission mode) or stream switched (guided), ms.
    pub(crate) latency_ms: f64,
    pub avg_throughput_bps: f64,
    pub items_uploaded: usize,
    /// Mean ground distance from S of the remaining plan before / after, metres.
    pub mean_distance_before_m: f64,
    pub mean_distance_after_m: f64,
}

/// The final summary (printed as JSON on stdout at exit).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    pub outcome: Outcome,
    pub mode: &'static str,
    /// The clock the plan was flown on (`companion` or `autopilot`) and, on the autopilot's,
    /// its rate against the wall as last fitted.
    pub clock: &'static str,
    pub clock_rate: Option<f64>,
    pub flown_s: f64,
    pub replans: Vec<ReplanRecord>,
    pub replan_failures: u32,
    pub upload_failures: u32,
    pub tracking_error_mean_m: f64,
    pub tracking_error_max_m: f64,
    pub heartbeat_losses: u32,
    /// Mission-mode pace commands sent (MAV_CMD_DO_CHANGE_SPEED, PX4: `daemon::pace`).
    pub pace_commands: u32,
    /// Why pacing stopped during the flight, if it did.
    pub pace_off: Option<String>,
    /// Average throughput of the plan flying at the end (its own horizon), bit/s.
    pub(crate) final_plan_avg_throughput_bps: f64,
    pub estimates_received: u32,
    pub(crate) estimates_rejected: u32,
    /// Refinements (cold re-plans after a warm one) that did not beat the flying plan.
    pub refinements_rejected: u32,
    /// Guided mode: setpoints sent.
    pub(crate) setpoints_sent: u64,
    /// Why the daemon stopped commanding, when someone else took control.
    pub takeover: Option<String>,
    /// The vehicle's STATUSTEXTs from 3 s before the takeover to 0.5 s after it, oldest first
    /// (empty when it said nothing, or without a takeover).
    pub takeover_texts: Vec<String>,
    /// What the vehicle holds at the end, when an upload did not complete cleanly.
    pub vehicle_mission: Option<String>,
    /// The last error, for `Fault`.
    pub error: Option<String>,
    /// The trajectory actually flown, scored with the planner's exact scorer (under the link
    /// estimates in force), beside the first plan's own score, bit/s; and the record's path.
    pub flown_avg_throughput_bps: Option<f64>,
    pub planned_avg_throughput_bps: Option<f64>,
    pub(crate) flown_ratio: Option<f64>,
    pub(crate) flight_record: Option<String>,
}

impl RunSummary {
    /// The summary of a run that ended before its flight started (nothing was flown).
    pub(crate) fn not_flown(
        outcome: Outcome,
        mode: &'static str,
        clock: &'static str,
    ) -> RunSummary {
        RunSummary {
            outcome,
            mode,
            clock,
            clock_rate: None,
            flown_s: 0.0,
            replans: vec![],
            replan_failures: 0,
            upload_failures: 0,
            tracking_error_mean_m: 0.0,
            tracking_error_max_m: 0.0,
            heartbeat_losses: 0,
            pace_commands: 0,
            pace_off: None,
            final_plan_avg_throughput_bps: f64::NAN,
            estimates_received: 0,
            estimates_rejected: 0,
            refinements_rejected: 0,
            setpoints_sent: 0,
            takeover: None,
            takeover_texts: vec![],
            vehicle_mission: None,
            error: None,
            flown_avg_throughput_bps: None,
            planned_avg_throughput_bps: None,
            flown_ratio: None,
            flight_record: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_stats_ignore_non_finite() {
        let mut s = ErrorStats::default();
        for e in [1.0, 3.0, f64::NAN, f64::INFINITY] {
            s.add(e);
        }
        assert_eq!(s.samples, 2);
        assert_eq!(s.max_m, 3.0);
        assert_eq!(s.mean_m(), 2.0);
    }

    #[test]
    fn status_line_is_one_json_object() {
        let st = Status {
            plan_time_s: Some(1.5),
            state: FlightState::Flying,
            tracking_error_m: Some(2.0),
            current_item: Some(4),
            replans: 1,
            plan_generation: 1,
            last_estimate: Some(LastEstimate {
                name: "FSO_VIS",
                value: 0.2,
                age_s: 0.5,
            }),
            heartbeat_age_s: Some(0.2),
            authority: "held",
            flown_avg_throughput_bps: None,
            planned_avg_throughput_bps: None,
            flown_ratio: None,
        };
        let line = serde_json::to_string(&st).unwrap();
        assert!(!line.contains('\n'));
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["state"], "flying");
        assert_eq!(v["last_estimate"]["name"], "FSO_VIS");
        assert_eq!(v["current_item"], 4);
    }
}
