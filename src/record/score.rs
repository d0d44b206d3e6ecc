//! The flown score: the planner's exact scorer applied to the trajectory the vehicle flew.
//!
//! How a flown track is turned into the scorer's slots, and why. The paper (Section II) models
//! the flight at the slot instants: `q_R[n] = q_R(n·δt)`, n = 0..N+1, and the rate of slot n is
//! the exact rate at `q_R[n]` (eqs. (Rate_FSO), (Rate_RF_4)), held for the slot's δt; the queue
//! (eq. (`Q[n]`)), the causality bound (eq. (C_RD)) and the average (eq. (AverageThroughput))
//! then run over those per-slot rates. `plan::score` evaluates a plan exactly so. A flown
//! track is therefore **point-sampled at the slot instants** t_n = t_0 + n·δt: the position is
//! interpolated linearly between the two recorded samples around t_n (telemetry at 4–10 Hz
//! against δt = 1 s: the interpolation error is far below the tracking error being measured),
//! the exact rates are taken there, and the same LP with the same buffer and delay limits
//! scores them. No averaging over the slot: averaging the rate over [t_n, t_n+δt) would score
//! the plan's own trajectory differently from the planner, so flown and planned would no
//! longer be compared like for like; point sampling reproduces the planner's score of its own
//! trajectory to solver precision, and any difference is then where the vehicle was.
//!
//! Two extensions of the paper's model, both identity on the plan's own trajectory:
//! - the rates use the flown 3-D position: z (height above S) replaces the fixed H in both
//!   link distances |q_R − q_S| and |q_D − q_R| (the RF reference SNR stays calibrated at the
//!   mission's H, as the mission file defines it);
//! - with [`LinkSource::EstimatesInForce`], slot n uses the FSO visibility and RF reference SNR
//!   in force at t_n (the last estimate recorded at or before t_n), piecewise constant.
//!
//! Slots the track does not reach (more than one δt before its first or after its last
//! sample) carry no rate: the flight did not relay there. They are counted, never hidden.

use super::track::{LinkEstimates, Sampling, Track};
use super::RecordError;
use crate::config::Mission;
use crate::link::Links;
use crate::plan::problem::Problem;
use crate::plan::score::{score_rates, Score};
use serde::{Deserialize, Serialize};

/// Which link model the flown track is scored under.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LinkSource {
    /// The mission file's `[fso]` / `[rf]` values for every slot.
    Mission,
    /// The link estimates recorded in the track, piecewise constant (the mission's values
    /// before the first one).
    EstimatesInForce,
}

/// One slot of a scored track, SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FlownSlot {
    pub n: usize,
    /// Time on the track's clock, s.
    pub t_s: f64,
    /// Whether the track reaches this slot instant (else no rate).
    pub covered: bool,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub r_fso_bps: f64,
    pub r_rf_bps: f64,
    pub c_sr_bps: f64,
    pub c_rd_bps: f64,
    pub queue_bits: f64,
}

/// The exact score of a flown track.
#[derive(Debug, Clone, PartialEq)]
pub struct FlownScore {
    /// `(1/(N−1))·Σ_{n=2..N} C_RD[n]` of the flown track, bit/s (eq. (AverageThroughput)).
    pub avg_throughput_bps: f64,
    pub avg_delay_slots: f64,
    pub links: LinkSource,
    /// Track time of slot 0, s.
    pub start_s: f64,
    /// Slots 0..N+1.
    pub slots: Vec<FlownSlot>,
    /// Communication slots 1..N the track reaches.
    pub covered_slots: usize,
    pub sampling: Sampling,
}

/// The headline figures of a flight: flown beside planned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlightScore {
    /// Exact average throughput of the flown track, bit/s.
    pub flown_avg_throughput_bps: f64,
    /// Exact average throughput of the first plan, bit/s.
    pub planned_avg_throughput_bps: f64,
    /// flown / planned.
    pub ratio: f64,
    /// The link model of `flown_avg_throughput_bps`.
    pub links: LinkSource,
    /// The flown track under the mission's links, when `links` is the estimates in force.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flown_mission_links_avg_throughput_bps: Option<f64>,
    /// N, and how many of the slots 1..N the track reaches.
    pub slots: usize,
    pub covered_slots: usize,
    /// Track time of slot 0, s.
    pub start_s: f64,
    pub sampling: Sampling,
}

/// The track's slot instants t_n = start + n·δt, n = 0..N+1, and the interpolated position
/// at each (`None` where the track does not reach, see the module doc).
pub(crate) fn resample(m: &Mission, track: &Track, start_s: f64) -> Vec<Option<[f64; 3]>> {
    let dt = m.horizon.slot_s;
    (0..m.slots() + 2)
        .map(|k| track.position_at(start_s + k as f64 * dt, dt))
        .collect()
}

/// The mission's links with the estimates `e` in force.
fn links_with(m: &Mission, e: Option<LinkEstimates>, t: f64) -> Result<Links, RecordError> {
    let mut mm = m.clone();
    if let Some(e) = e {
        mm.fso.visibility_km = e.visibility_km;
        mm.rf.reference_snr_db = e.rf_snr_db;
        mm.validate()
            .map_err(|err| RecordError::Track(format!("estimates in force at t = {t} s: {err}")))?;
    }
    Links::from_mission(&mm).ok_or_else(|| {
        RecordError::Track("fso.average_to_peak: allowed (0, 0.5) or (0.5, 1)".into())
    })
}

/// Exact per-slot rates (bit/s, slots 0..N+1) at the resampled positions, 0 where uncovered.
fn slot_rates(
    m: &Mission,
    track: &Track,
    start_s: f64,
    pos: &[Option<[f64; 3]>],
    links: LinkSource,
) -> Result<(Vec<f64>, Vec<f64>), RecordError> {
    let base = links_with(m, None, 0.0)?;
    let dt = m.horizon.slot_s;
    let mut cache: Option<(LinkEstimates, Links)> = None;
    let mut r_fso = Vec::with_capacity(pos.len());
    let mut r_rf = Vec::with_capacity(pos.len());
    for (k, p) in pos.iter().enumerate() {
        let Some(p) = p else {
            r_fso.push(0.0);
            r_rf.push(0.0);
            continue;
        };
        let t = start_s + k as f64 * dt;
        let mut l = match (links, track.estimates_at(t)) {
            (LinkSource::EstimatesInForce, Some(e)) => match cache {
                Some((ce, cl)) if ce == e => cl,
                _ => {
                    let l = links_with(m, Some(e), t)?;
                    cache = Some((e, l));
                    l
                }
            },
            _ => base,
        };
        // The flown height replaces H in both distances (the module doc).
        l.altitude_m = p[2];
        r_fso.push(l.r_fso(p[0], p[1]));
        r_rf.push(l.r_rf(p[0], p[1]));
    }
    Ok((r_fso, r_rf))
}

/// The scoring problem of the mission (its scheme's buffer and delay limits).
pub fn problem(m: &Mission) -> Result<Problem, RecordError> {
    Ok(Problem::new(m, m.planner.scheme)?)
}

/// Scores `track` against mission `m` with slot 0 at track time `start_s`.
///
/// `links` = [`LinkSource::EstimatesInForce`] on a track without estimates scores under the
/// mission's links (and says so in the result).
pub fn score_track(
    m: &Mission,
    track: &Track,
    start_s: f64,
    links: LinkSource,
) -> Result<FlownScore, RecordError> {
    let p = problem(m)?;
    let links = if track.has_estimates() {
        links
    } else {
        LinkSource::Mission
    };
    let pos = resample(m, track, start_s);
    let covered_slots = pos[1..=p.n].iter().filter(|x| x.is_some()).count();
    if covered_slots == 0 {
        return Err(RecordError::Track(format!(
            "the track ({} s to {} s) does not reach any slot of the horizon ({} s to {} s \
             on the track's clock): check the start time",
            track.start_s(),
            track.end_s(),
            start_s,
            start_s + (p.n + 1) as f64 * p.dt
        )));
    }
    let (r_fso, r_rf) = slot_rates(m, track, start_s, &pos, links)?;
    let s: Score = score_rates(&p, r_fso, r_rf, None)?;
    let slots = pos
        .iter()
        .enumerate()
        .map(|(k, q)| {
            let q = q.unwrap_or([f64::NAN; 3]);
            FlownSlot {
                n: k,
                t_s: start_s + k as f64 * p.dt,
                covered: q[0].is_finite(),
                x_m: q[0],
                y_m: q[1],
                z_m: q[2],
                r_fso_bps: s.r_fso_bps[k],
                r_rf_bps: s.r_rf_bps[k],
                c_sr_bps: s.c_sr_bps[k],
                c_rd_bps: s.c_rd_bps[k],
                queue_bits: s.queue_bits[k],
            }
        })
        .collect();
    Ok(FlownScore {
        avg_throughput_bps: s.avg_throughput_bps,
        avg_delay_slots: s.avg_delay_slots,
        links,
        start_s,
        slots,
        covered_slots,
        sampling: track.sampling(),
    })
}

/// Scores the flown track and sets it beside `planned_bps` (the first plan's exact score).
pub(crate) fn flight_score(
    m: &Mission,
    track: &Track,
    start_s: f64,
    planned_bps: f64,
) -> Result<(FlightScore, FlownScore), RecordError> {
    let flown = score_track(m, track, start_s, LinkSource::EstimatesInForce)?;
    let nominal = match flown.links {
        LinkSource::EstimatesInForce => {
            Some(score_track(m, track, start_s, LinkSource::Mission)?.avg_throughput_bps)
        }
        LinkSource::Mission => None,
    };
    Ok((
        FlightScore {
            flown_avg_throughput_bps: flown.avg_throughput_bps,
            planned_avg_throughput_bps: planned_bps,
            ratio: ratio(flown.avg_throughput_bps, planned_bps),
            links: flown.links,
            flown_mission_links_avg_throughput_bps: nominal,
            slots: m.slots(),
            covered_slots: flown.covered_slots,
            start_s,
            sampling: flown.sampling,
        },
        flown,
    ))
}

/// flown / planned; NaN when the planned figure is not positive.
pub fn ratio(flown: f64, planned: f64) -> f64 {
    if planned > 0.0 {
        flown / planned
    } else {
        f64::NAN
    }
}

/// The exact score of the first `k` communication slots alone (slots 0..k+1 of `r_fso`,
/// `r_rf`): the running figure of a flight in progress. `None` for k < 3.
pub(crate) fn prefix_score(
    p: &Problem,
    r_fso: &[f64],
    r_rf: &[f64],
    k: usize,
) -> Result<Option<f64>, RecordError> {
    let k = k.min(p.n);
    if k < 3 || r_fso.len() < k + 2 || r_rf.len() < k + 2 {
        return Ok(None);
    }
    let mut q = p.clone();
    q.n = k;
    let s = score_rates(&q, r_fso[..k + 2].to_vec(), r_rf[..k + 2].to_vec(), None)?;
    Ok(Some(s.avg_throughput_bps))
}

/// The flown track's exact rates at the slots (for the running score): slots 0..N+1.
pub(crate) fn track_rates(
    m: &Mission,
    track: &Track,
    start_s: f64,
) -> Result<(Vec<f64>, Vec<f64>), RecordError> {
    let pos = resample(m, track, start_s);
    slot_rates(m, track, start_s, &pos, LinkSource::EstimatesInForce)
}

/// The time the vehicle first reaches the mission's flight height (within max(1 m, 5 %) of H):
/// slot 0 for a track that includes the take-off (a .tlog, a CSV from another tool).
pub fn airborne_start_s(track: &Track, altitude_m: f64) -> Option<f64> {
    let tol = (0.05 * altitude_m).max(1.0);
    track
        .samples()
        .iter()
        .find(|s| s.z_m >= altitude_m - tol)
        .map(|s| s.t_s)
}
