//! Flight records and the flown score: what the trajectory the vehicle really flew would have
//! delivered, judged by the planner's own exact scorer, beside what the plan promised.
//!
//! - [`track`]: a recorded track (time, local position and velocity, and optionally the plan,
//!   rates, queue and link estimates in force), its readers (the flight record JSON, a CSV of
//!   time/lat/lon/alt or time/x/y/z) and its resampling onto the mission's slots.
//! - [`score`]: the flown score: the resampled track's exact link rates through
//!   `crate::plan::score::score_rates` (the fixed-trajectory LP with the buffer and delay
//!   limits), the planned figure and their ratio, and the running score of a flight in progress.
//! - [`tlog`]: MAVLink telemetry logs (`.tlog`, as QGroundControl and MAVProxy write them):
//!   framing only, it knows nothing of the paper.
//! - [`recorder`]: the flight-record writer a flight loop feeds ([`recorder::FlightRecorder`]),
//!   and `flight.json` / `flight.svg` ([`svg`]).
//!
//! This module knows the mission, the plan and the link models; it knows nothing of the daemon.

pub mod recorder;
pub mod score;
pub mod svg;
pub mod tlog;
pub mod track;

pub use recorder::{FlightRecord, FlightRecorder, RunningScore, VehicleText};
pub use score::{score_track, FlightScore, FlownScore, LinkSource};
pub use track::{LinkEstimates, Track, TrackSample};

use crate::config::ConfigError;
use crate::plan::PlanError;

/// Why a track could not be read or scored.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A line (CSV) or sample (record) with a bad field.
    #[error("{path} {location}: {message}")]
    Parse {
        path: String,
        /// "line 7" or `samples[3]`.
        location: String,
        message: String,
    },
    /// A whole file that is not of the expected format.
    #[error("{path}: {message}")]
    Format { path: String, message: String },
    /// The track cannot be scored as it is (too few samples, no overlap with the horizon).
    #[error("track: {0}")]
    Track(String),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("scoring: {0}")]
    Plan(#[from] PlanError),
    #[error("writing {path}: {message}")]
    Write { path: String, message: String },
}

use crate::config::Mission;
use crate::mission::geo::LocalFrame;
use std::path::Path;
use track::AltitudeRef;

/// A track file's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackFormat {
    /// `flight.json`, as [`FlightRecorder::finish`] writes it.
    Record,
    /// A CSV of t_s with lat_deg/lon_deg/alt_m (or rel_alt_m), or with x_m/y_m/z_m.
    Csv,
    /// A MAVLink telemetry log.
    Tlog,
}

impl TrackFormat {
    /// Guesses the format: by extension (.json, .csv, .tlog), else by content (`{` → record,
    /// printable text → CSV, otherwise a tlog).
    pub(crate) fn detect(path: &Path) -> Result<TrackFormat, RecordError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("json") => return Ok(TrackFormat::Record),
            Some("csv") => return Ok(TrackFormat::Csv),
            Some("tlog") => return Ok(TrackFormat::Tlog),
            _ => {}
        }
        let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let head = &bytes[..bytes.len().min(512)];
        let text = head
            .iter()
            .all(|&b| b.is_ascii_graphic() || b.is_ascii_whitespace());
        Ok(match head.iter().find(|b| !b.is_ascii_whitespace()) {
            Some(b'{') if text => TrackFormat::Record,
            _ if text && !head.is_empty() => TrackFormat::Csv,
            _ => TrackFormat::Tlog,
        })
    }

    /// The format as `--format` spells it.
    pub fn as_str(self) -> &'static str {
        match self {
            TrackFormat::Record => "record",
            TrackFormat::Csv => "csv",
            TrackFormat::Tlog => "tlog",
        }
    }
}

/// Where slot 0 sits on the track's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StartTime {
    /// A flight record: its first plan's slot 0. A CSV or tlog: the first sample at the
    /// mission's flight height (within max(1 m, 5 %)), else the first sample.
    Auto,
    /// The first sample.
    First,
    /// This many seconds after the first sample.
    After(f64),
}

/// A track read from a file, with what the file says beside it.
#[derive(Debug, Clone)]
pub struct LoadedTrack {
    pub format: TrackFormat,
    pub track: Track,
    /// The record's own start (its first plan's slot 0), for a flight record.
    pub(crate) record_start_s: Option<f64>,
    /// The record's first plan, for a flight record that has one.
    pub first_plan: Option<crate::trajectory::Plan>,
    /// The vehicle's system id and what the reader skipped, for a tlog.
    pub tlog: Option<(u32, tlog::TlogStats)>,
}

/// Reads a track file in `mission`'s local frame. A tlog's GLOBAL_POSITION_INT give z as
/// `relative_alt` (height above home, taken as height above S); `system_id` picks the vehicle
/// (default: the first that sent a vehicle HEARTBEAT).
pub(crate) fn load_track(
    mission: &Mission,
    path: &Path,
    format: Option<TrackFormat>,
    system_id: Option<u32>,
) -> Result<LoadedTrack, RecordError> {
    let format = match format {
        Some(f) => f,
        None => TrackFormat::detect(path)?,
    };
    let frame = LocalFrame::from_mission(mission);
    Ok(match format {
        TrackFormat::Record => {
            let r = FlightRecord::read(path)?;
            LoadedTrack {
                format,
                track: r.track().map_err(|e| RecordError::Format {
                    path: path.display().to_string(),
                    message: format!("samples: {e}"),
                })?,
                record_start_s: Some(r.start_s()),
                first_plan: r.first_plan,
                tlog: None,
            }
        }
        TrackFormat::Csv => LoadedTrack {
            format,
            track: Track::read_csv(path, &frame)?,
            record_start_s: None,
            first_plan: None,
            tlog: None,
        },
        TrackFormat::Tlog => {
            let p = tlog::read_positions(path, system_id)?;
            LoadedTrack {
                format,
                track: Track::from_fixes(&frame, &p.above_home, AltitudeRef::AboveHome)?,
                record_start_s: None,
                first_plan: None,
                tlog: Some((p.system_id, p.stats)),
            }
        }
    })
}

/// Whether two missions score a trajectory identically (same site, horizon, links, buffer and
/// scheme; start/end states and flight options do not enter the score).
pub(crate) fn same_scoring(a: &Mission, b: &Mission) -> bool {
    a.site == b.site
        && a.horizon == b.horizon
        && a.fso == b.fso
        && a.rf == b.rf
        && a.buffer == b.buffer
        && a.planner.scheme == b.planner.scheme
}

/// A scored track file.
#[derive(Debug, Clone)]
pub struct FileScore {
    pub score: FlightScore,
    pub flown: FlownScore,
    pub loaded: LoadedTrack,
    /// Where the planned figure comes from: "the record's first plan", "the plan file" or
    /// "planned now".
    pub planned_source: &'static str,
}

/// Reads and scores a track file against `mission`: the flown score, and the planned figure
/// (the record's first plan when it was made for the same scoring problem, else the mission
/// planned now with [`crate::plan::make_plan`]).
pub fn score_file(
    mission: &Mission,
    path: &Path,
    format: Option<TrackFormat>,
    start: StartTime,
    system_id: Option<u32>,
) -> Result<FileScore, RecordError> {
    score_file_against(mission, None, path, format, start, system_id)
}

/// [`score_file`] with the planned figure given (bit/s, e.g. a plan file's own summary: what
/// the track is compared with), or, with `None`, found as [`score_file`] finds it.
pub fn score_file_against(
    mission: &Mission,
    planned_bps: Option<f64>,
    path: &Path,
    format: Option<TrackFormat>,
    start: StartTime,
    system_id: Option<u32>,
) -> Result<FileScore, RecordError> {
    let loaded = load_track(mission, path, format, system_id)?;
    let first = loaded.track.start_s();
    let start_s = match start {
        StartTime::First => first,
        StartTime::After(s) => first + s,
        StartTime::Auto => loaded.record_start_s.unwrap_or_else(|| {
            score::airborne_start_s(&loaded.track, mission.site.altitude_m).unwrap_or(first)
        }),
    };
    let (planned_bps, planned_source) = match (planned_bps, &loaded.first_plan) {
        (Some(bps), _) => (bps, "the plan file"),
        (None, Some(p)) if same_scoring(&p.parameters, mission) => {
            (p.summary.avg_throughput_bps, "the record's first plan")
        }
        (None, _) => (
            crate::plan::make_plan(mission)?.summary.avg_throughput_bps,
            "planned now",
        ),
    };
    let (score, flown) = score::flight_score(mission, &loaded.track, start_s, planned_bps)?;
    Ok(FileScore {
        score,
        flown,
        loaded,
        planned_source,
    })
}

/// Scores a `.tlog` against a mission (slot 0 at the first fix at flight height): the one
/// call a SITL flight test needs.
pub fn score_tlog(mission: &Mission, tlog: &Path) -> Result<FileScore, RecordError> {
    score_file(
        mission,
        tlog,
        Some(TrackFormat::Tlog),
        StartTime::Auto,
        None,
    )
}
