//! The flight record: what a flight loop feeds while it flies ([`FlightRecorder`]) and what it
//! leaves in the run's output folder: `flight.json` ([`FlightRecord`], the format documented
//! in README "Scoring a flight") and `flight.svg`.

use super::score::{self, flight_score, FlightScore, FlownScore};
use super::track::{LinkEstimates, PlanInForce, Track, TrackSample};
use super::RecordError;
use crate::config::Mission;
use crate::trajectory::Plan;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The `format` value of a flight record.
pub(crate) const FORMAT: &str = "skyrelay-flight-record";
/// The record version this build writes and reads.
pub(crate) const VERSION: u32 = 1;

/// A plan adopted during the flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanRef {
    /// 0 = the first plan, then one per adopted re-plan.
    pub id: u32,
    /// Mission time of the plan's slot 0, s.
    pub(crate) t0_s: f64,
    /// The plan's own exact average throughput over its slots, bit/s.
    pub avg_throughput_bps: f64,
    /// The plan's slots as `[t_s, x_m, y_m, vx_mps, vy_mps]` (mission time, local frame):
    /// what the vehicle was asked to fly while this plan was in force.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub slots: Vec<[f64; 5]>,
}

/// A STATUSTEXT the vehicle sent during the flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleText {
    /// Mission time it arrived at, s (negative before the first plan's slot 0).
    pub t_s: f64,
    /// MAV_SEVERITY: 0 emergency … 4 warning, 5 notice, 6 info, 7 debug.
    pub severity: u8,
    pub text: String,
}

/// At most this many vehicle texts are recorded (a vehicle repeating a fault at 1 Hz fills
/// it in over an hour); later ones are counted, not kept.
pub(crate) const TEXTS_RECORDED: usize = 4000;

/// `flight.json`: the mission scored under, the first plan, the plans adopted, the score, the
/// recorded samples (mission time, 0 at the first plan's slot 0) and the vehicle's texts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlightRecord {
    /// Always `FORMAT`.
    pub format: String,
    /// Always `VERSION`.
    pub version: u32,
    /// The mission the flight is scored under (the first plan's effective parameters).
    pub mission: Mission,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_plan: Option<Plan>,
    #[serde(default)]
    pub plans: Vec<PlanRef>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<FlightScore>,
    pub samples: Vec<TrackSample>,
    /// The vehicle's STATUSTEXTs on the daemon's link, in arrival order (the first
    /// [`TEXTS_RECORDED`]); absent when there were none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub texts: Vec<VehicleText>,
    /// Texts beyond [`TEXTS_RECORDED`], not kept.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub texts_dropped: u64,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl FlightRecord {
    /// Reads and checks a `flight.json`.
    pub fn read(path: &Path) -> Result<FlightRecord, RecordError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| RecordError::Io {
            path: name.clone(),
            source,
        })?;
        Self::parse(&text, &name)
    }

    /// [`read`](Self::read) on text; `name` names the source in errors.
    pub fn parse(text: &str, name: &str) -> Result<FlightRecord, RecordError> {
        let r: FlightRecord = serde_json::from_str(text).map_err(|e| RecordError::Parse {
            path: name.into(),
            location: format!("line {} column {}", e.line(), e.column()),
            message: e.to_string(),
        })?;
        if r.format != FORMAT || r.version != VERSION {
            return Err(RecordError::Format {
                path: name.into(),
                message: format!(
                    "format = {:?}, version = {}: allowed format {FORMAT:?}, version {VERSION}",
                    r.format, r.version
                ),
            });
        }
        r.mission.validate()?;
        Ok(r)
    }

    /// The recorded track.
    pub fn track(&self) -> Result<Track, RecordError> {
        Track::new(self.samples.clone())
    }

    /// Mission time of the first plan's slot 0 (slot 0 of the score), s.
    pub fn start_s(&self) -> f64 {
        self.plans.first().map_or(0.0, |p| p.t0_s)
    }
}

/// One telemetry sample as a flight loop has it (local frame of the mission, SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Mission time, s.
    pub t_s: f64,
    pub pos_m: [f64; 3],
    pub vel_mps: [f64; 3],
    /// The relay's measured queue, bits, if reported.
    pub queue_bits: Option<f64>,
    /// The link estimates in force, if any were received.
    pub estimates: Option<LinkEstimates>,
}

/// The score of the flight so far: the exact score of its first `slots` communication slots
/// beside the first plan's over the same slots.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunningScore {
    pub slots: usize,
    pub flown_avg_throughput_bps: f64,
    pub planned_avg_throughput_bps: f64,
    pub ratio: f64,
}

/// Records a flight as it is flown and writes its record at the end.
///
/// ```text
/// let mut rec = FlightRecorder::new(&mission);
/// rec.set_plan(&first_plan, 0.0);                // and on every adopted re-plan
/// rec.push(Sample { t_s, pos_m, vel_mps, .. });   // every position telemetry (≥ slot rate)
/// let now = rec.running();                        // for the status line (one LP per new slot)
/// let score = rec.finish(out_dir)?;               // flight.json + flight.svg
/// ```
#[derive(Debug, Clone)]
pub struct FlightRecorder {
    mission: Mission,
    first: Option<Plan>,
    current: Option<(u32, f64, Plan)>,
    plans: Vec<PlanRef>,
    samples: Vec<TrackSample>,
    texts: Vec<VehicleText>,
    texts_dropped: u64,
    running: Option<RunningScore>,
    running_slots: usize,
}

impl FlightRecorder {
    /// A recorder for a flight of `mission` (scored under the first plan's parameters once a
    /// plan is set).
    pub fn new(mission: &Mission) -> Self {
        FlightRecorder {
            mission: mission.clone(),
            first: None,
            current: None,
            plans: Vec::new(),
            samples: Vec::new(),
            texts: Vec::new(),
            texts_dropped: 0,
            running: None,
            running_slots: 0,
        }
    }

    /// Records one of the vehicle's STATUSTEXTs, arrived at mission time `t_s`.
    pub fn push_text(&mut self, t_s: f64, severity: u8, text: &str) {
        if self.texts.len() >= TEXTS_RECORDED {
            self.texts_dropped += 1;
            return;
        }
        self.texts.push(VehicleText {
            t_s,
            severity,
            text: text.to_string(),
        });
    }

    /// The plan in force from now on, its slot 0 at mission time `t0_s`. The first plan set is
    /// the planned figure and the score's slot grid.
    pub fn set_plan(&mut self, plan: &Plan, t0_s: f64) {
        let id = self.plans.len() as u32;
        self.plans.push(PlanRef {
            id,
            t0_s,
            avg_throughput_bps: plan.summary.avg_throughput_bps,
            slots: plan
                .slots
                .iter()
                .map(|k| [t0_s + k.t_s, k.x_m, k.y_m, k.vx_mps, k.vy_mps])
                .collect(),
        });
        if self.first.is_none() {
            self.first = Some(plan.clone());
            self.mission = plan.parameters.clone();
        }
        self.current = Some((id, t0_s, plan.clone()));
    }

    /// Records one sample; ignored when not finite or not later than the previous one.
    pub fn push(&mut self, s: Sample) {
        let finite = s.t_s.is_finite() && s.pos_m.iter().chain(&s.vel_mps).all(|v| v.is_finite());
        if !finite || self.samples.last().is_some_and(|l| s.t_s <= l.t_s) {
            return;
        }
        let plan = self.current.as_ref().and_then(|(id, t0, p)| {
            let tau = s.t_s - t0;
            let k = (tau / p.slot_s()).floor().max(0.0) as usize;
            let slot = p.slots.get(k.min(p.slots.len().checked_sub(1)?))?;
            let at = p.sample(tau).pos;
            Some(PlanInForce {
                id: *id,
                x_m: at[0],
                y_m: at[1],
                r_fso_bps: slot.r_fso_bps,
                r_rf_bps: slot.r_rf_bps,
                c_sr_bps: slot.c_sr_bps,
                c_rd_bps: slot.c_rd_bps,
                queue_bits: slot.queue_bits,
            })
        });
        self.samples.push(TrackSample {
            t_s: s.t_s,
            x_m: s.pos_m[0],
            y_m: s.pos_m[1],
            z_m: s.pos_m[2],
            vx_mps: s.vel_mps[0],
            vy_mps: s.vel_mps[1],
            vz_mps: s.vel_mps[2],
            plan,
            queue_bits: s.queue_bits.filter(|q| q.is_finite()),
            estimates: s.estimates,
        });
    }

    /// The samples recorded so far.
    pub fn samples(&self) -> &[TrackSample] {
        &self.samples
    }

    /// The running score, recomputed when a slot instant has been passed since the last call
    /// (two LPs of the slots so far: flown and the first plan's); `None` before 3 slots.
    pub fn running(&mut self) -> Option<RunningScore> {
        let first = self.first.as_ref()?;
        let start = self.plans.first()?.t0_s;
        let last = self.samples.last()?.t_s;
        let k = (((last - start) / self.mission.horizon.slot_s)
            .floor()
            .max(0.0) as usize)
            .min(self.mission.slots());
        if k == self.running_slots || k < 3 || self.samples.len() < 2 {
            return self.running;
        }
        self.running_slots = k;
        let r = (|| -> Result<Option<RunningScore>, RecordError> {
            let p = score::problem(&self.mission)?;
            let track = Track::new(self.samples.clone())?;
            let (fso, rf) = score::track_rates(&self.mission, &track, start)?;
            let pf: Vec<f64> = first.slots.iter().map(|s| s.r_fso_bps).collect();
            let pr: Vec<f64> = first.slots.iter().map(|s| s.r_rf_bps).collect();
            let (Some(flown), Some(planned)) = (
                score::prefix_score(&p, &fso, &rf, k)?,
                score::prefix_score(&p, &pf, &pr, k)?,
            ) else {
                return Ok(None);
            };
            Ok(Some(RunningScore {
                slots: k,
                flown_avg_throughput_bps: flown,
                planned_avg_throughput_bps: planned,
                ratio: score::ratio(flown, planned),
            }))
        })();
        match r {
            Ok(Some(s)) => self.running = Some(s),
            Ok(None) => {}
            Err(e) => tracing::debug!("running score: {e}"),
        }
        self.running
    }

    /// The record as it stands, scored when it can be (a plan set, ≥ 2 samples reaching the
    /// horizon).
    pub fn record(&self) -> (FlightRecord, Option<FlownScore>, Option<RecordError>) {
        let mut rec = FlightRecord {
            format: FORMAT.into(),
            version: VERSION,
            mission: self.mission.clone(),
            first_plan: self.first.clone(),
            plans: self.plans.clone(),
            score: None,
            samples: self.samples.clone(),
            texts: self.texts.clone(),
            texts_dropped: self.texts_dropped,
        };
        let Some(first) = &self.first else {
            return (rec, None, None);
        };
        if self.samples.len() < 2 {
            return (rec, None, None);
        }
        let scored = rec.track().and_then(|t| {
            flight_score(
                &self.mission,
                &t,
                rec.start_s(),
                first.summary.avg_throughput_bps,
            )
        });
        match scored {
            Ok((s, flown)) => {
                rec.score = Some(s);
                (rec, Some(flown), None)
            }
            Err(e) => (rec, None, Some(e)),
        }
    }

    /// Writes `flight.json` (always) and `flight.svg` (when scored) into `dir`, creating it;
    /// returns the score, `None` when there was nothing to score (no plan, < 2 samples).
    pub fn finish(&self, dir: &Path) -> Result<Option<FlightScore>, RecordError> {
        let (rec, flown, err) = self.record();
        write_record(&rec, flown.as_ref(), dir)?;
        match err {
            Some(e) => Err(e),
            None => Ok(rec.score),
        }
    }
}

/// Writes `flight.json` and, with a score, `flight.svg` into `dir`; returns the paths written.
pub(crate) fn write_record(
    rec: &FlightRecord,
    flown: Option<&FlownScore>,
    dir: &Path,
) -> Result<Vec<PathBuf>, RecordError> {
    let werr = |p: &Path, e: &dyn std::fmt::Display| RecordError::Write {
        path: p.display().to_string(),
        message: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(|e| werr(dir, &e))?;
    let json_path = dir.join("flight.json");
    let json = serde_json::to_string_pretty(rec).map_err(|e| werr(&json_path, &e))?;
    std::fs::write(&json_path, json).map_err(|e| werr(&json_path, &e))?;
    let mut out = vec![json_path];
    if let Some(f) = flown {
        let svg_path = dir.join("flight.svg");
        let svg = super::svg::flight_svg(rec, f)?;
        std::fs::write(&svg_path, svg).map_err(|e| werr(&svg_path, &e))?;
        out.push(svg_path);
    }
    Ok(out)
}
