//! A recorded track: time, local position (x toward D, y left, z height above S) and velocity,
//! SI units, with what was in force when each sample was taken (the plan, its rates and queue,
//! the link estimates). Readers for the CSV formats; resampling onto the mission's slots.

use super::RecordError;
use crate::config::Geodetic;
use crate::mission::geo::LocalFrame;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The link estimates in force at a sample (the daemon's FSO_VIS / RF_SNR, or the mission's
/// values until one arrives).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkEstimates {
    /// FSO visibility V, km.
    pub visibility_km: f64,
    /// RF reference SNR with the UAV above D, dB.
    pub rf_snr_db: f64,
}

/// The plan in force at a sample, evaluated at the sample's time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanInForce {
    /// Plan number: 0 = the first plan, then one per adopted re-plan.
    pub id: u32,
    /// The plan's position at this time, local frame, m.
    pub x_m: f64,
    pub y_m: f64,
    /// The plan's slot in progress: exact link rates and planned transmit rates, bit/s.
    pub r_fso_bps: f64,
    pub r_rf_bps: f64,
    pub c_sr_bps: f64,
    pub c_rd_bps: f64,
    /// The plan's queue Q after the slot in progress, bits.
    pub queue_bits: f64,
}

/// One recorded sample, SI units, local frame of the mission (origin S).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackSample {
    /// Time, s (the flight record: mission time, 0 at the first plan's slot 0).
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    /// Height above S, m.
    pub z_m: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub vz_mps: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<PlanInForce>,
    /// The relay's measured queue (BUF_BITS), bits, when one was reported.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub queue_bits: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimates: Option<LinkEstimates>,
}

impl TrackSample {
    /// A bare position sample (velocity zero until [`Track::new`] estimates it).
    pub fn at(t_s: f64, pos: [f64; 3]) -> TrackSample {
        TrackSample {
            t_s,
            x_m: pos[0],
            y_m: pos[1],
            z_m: pos[2],
            vx_mps: 0.0,
            vy_mps: 0.0,
            vz_mps: 0.0,
            plan: None,
            queue_bits: None,
            estimates: None,
        }
    }

    /// The sample's position in the local frame, metres.
    pub fn pos(&self) -> [f64; 3] {
        [self.x_m, self.y_m, self.z_m]
    }
}

/// How a geodetic altitude becomes the local z.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AltitudeRef {
    /// Altitude above mean sea level: z = alt − S's altitude.
    Msl,
    /// Height above the vehicle's home, taken as height above S (z = alt).
    AboveHome,
}

/// One geodetic position fix, as telemetry carries it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeoFix {
    /// Time, s (any origin).
    pub t_s: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Altitude, m, above MSL or home per [`AltitudeRef`].
    pub alt_m: f64,
    /// Velocity north, east, down, m/s, when the source has it.
    pub(crate) vel_ned_mps: Option<[f64; 3]>,
}

/// A recorded track: samples in strictly increasing time, all values finite.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    samples: Vec<TrackSample>,
}

/// How densely a track samples time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sampling {
    pub samples: usize,
    /// Median time between samples, s.
    pub median_interval_s: f64,
    /// Largest time between two samples, s.
    pub max_gap_s: f64,
}

impl Track {
    /// Checks the samples (finite, strictly increasing time; at least 2). When every velocity
    /// is zero (a position-only source), velocities are estimated by central differences.
    pub fn new(mut samples: Vec<TrackSample>) -> Result<Track, RecordError> {
        if samples.len() < 2 {
            return Err(RecordError::Track(format!(
                "{} sample(s): a track needs at least 2",
                samples.len()
            )));
        }
        for (i, s) in samples.iter().enumerate() {
            let vals = [
                ("t_s", s.t_s),
                ("x_m", s.x_m),
                ("y_m", s.y_m),
                ("z_m", s.z_m),
                ("vx_mps", s.vx_mps),
                ("vy_mps", s.vy_mps),
                ("vz_mps", s.vz_mps),
            ];
            if let Some((f, v)) = vals.iter().find(|(_, v)| !v.is_finite()) {
                return Err(RecordError::Track(format!(
                    "sample {i}: {f} = {v} is not finite"
                )));
            }
            if i > 0 && s.t_s <= samples[i - 1].t_s {
                return Err(RecordError::Track(format!(
                    "sample {i}: t_s = {} does not follow t_s = {} of sample {}: times must \
                     increase strictly",
                    s.t_s,
                    samples[i - 1].t_s,
                    i - 1
                )));
            }
        }
        if samples
            .iter()
            .all(|s| s.vx_mps == 0.0 && s.vy_mps == 0.0 && s.vz_mps == 0.0)
        {
            let v = central_differences(&samples);
            for (s, v) in samples.iter_mut().zip(v) {
                [s.vx_mps, s.vy_mps, s.vz_mps] = v;
            }
        }
        Ok(Track { samples })
    }

    /// A track from geodetic fixes in `frame` (sorted by time; fixes at a time already seen
    /// are dropped, as a log holding one message twice has them).
    pub fn from_fixes(
        frame: &LocalFrame,
        fixes: &[GeoFix],
        alt: AltitudeRef,
    ) -> Result<Track, RecordError> {
        let mut f: Vec<GeoFix> = fixes.to_vec();
        f.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        f.dedup_by(|b, a| b.t_s <= a.t_s);
        let has_vel = f.iter().all(|x| x.vel_ned_mps.is_some());
        let samples = f
            .iter()
            .map(|x| {
                let alt_msl = match alt {
                    AltitudeRef::Msl => x.alt_m,
                    AltitudeRef::AboveHome => frame.origin.alt_m + x.alt_m,
                };
                let p = frame.geodetic_to_local(&Geodetic {
                    lat_deg: x.lat_deg,
                    lon_deg: x.lon_deg,
                    alt_m: alt_msl,
                });
                let mut s = TrackSample::at(x.t_s, p);
                if let (true, Some(v)) = (has_vel, x.vel_ned_mps) {
                    [s.vx_mps, s.vy_mps, s.vz_mps] = frame.ned_to_local(v);
                }
                s
            })
            .collect();
        Track::new(samples)
    }

    /// The samples, in time order.
    pub fn samples(&self) -> &[TrackSample] {
        &self.samples
    }

    /// Time of the first sample, s.
    pub fn start_s(&self) -> f64 {
        self.samples[0].t_s
    }

    /// Time of the last sample, s.
    pub fn end_s(&self) -> f64 {
        self.samples[self.samples.len() - 1].t_s
    }

    pub fn sampling(&self) -> Sampling {
        let mut d: Vec<f64> = self
            .samples
            .windows(2)
            .map(|w| w[1].t_s - w[0].t_s)
            .collect();
        d.sort_by(f64::total_cmp);
        Sampling {
            samples: self.samples.len(),
            median_interval_s: d[d.len() / 2],
            max_gap_s: d[d.len() - 1],
        }
    }

    /// Position at time `t`: linear between the two samples around it; the first/last sample
    /// held for up to `hold_s` before/after the track; `None` farther out.
    pub(crate) fn position_at(&self, t: f64, hold_s: f64) -> Option<[f64; 3]> {
        let s = &self.samples;
        if t < s[0].t_s - hold_s || t > s[s.len() - 1].t_s + hold_s || !t.is_finite() {
            return None;
        }
        let i = s.partition_point(|x| x.t_s <= t);
        if i == 0 {
            return Some(s[0].pos());
        }
        if i == s.len() {
            return Some(s[i - 1].pos());
        }
        let (a, b) = (&s[i - 1], &s[i]);
        let w = (t - a.t_s) / (b.t_s - a.t_s);
        let (pa, pb) = (a.pos(), b.pos());
        Some([0, 1, 2].map(|j| pa[j] + w * (pb[j] - pa[j])))
    }

    /// The link estimates in force at `t`: those of the last sample at or before `t` that
    /// carries estimates (they hold until the next one), else `None`.
    pub(crate) fn estimates_at(&self, t: f64) -> Option<LinkEstimates> {
        let i = self.samples.partition_point(|x| x.t_s <= t);
        self.samples[..i].iter().rev().find_map(|s| s.estimates)
    }

    /// Whether any sample carries link estimates.
    pub(crate) fn has_estimates(&self) -> bool {
        self.samples.iter().any(|s| s.estimates.is_some())
    }

    /// Reads a CSV track (see README "Scoring a flight"): a header naming the columns, then
    /// one sample per line. Time `t_s` (or `time_s`), and either `lat_deg`, `lon_deg` with
    /// `alt_m` (above MSL) or `rel_alt_m` (above home), or local `x_m`, `y_m`, `z_m`;
    /// optional `vx_mps`, `vy_mps`, `vz_mps` (local frame). `#` lines and blank lines are
    /// skipped; other columns are ignored.
    pub(crate) fn read_csv(path: &Path, frame: &LocalFrame) -> Result<Track, RecordError> {
        let text = std::fs::read_to_string(path).map_err(|source| RecordError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Track::parse_csv(&text, &path.display().to_string(), frame)
    }

    /// [`read_csv`](Self::read_csv) on text; `name` names the source in errors.
    pub(crate) fn parse_csv(
        text: &str,
        name: &str,
        frame: &LocalFrame,
    ) -> Result<Track, RecordError> {
        let err = |line: usize, message: String| RecordError::Parse {
            path: name.to_string(),
            location: format!("line {line}"),
            message,
        };
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let Some((hline, header)) = lines.next() else {
            return Err(RecordError::Format {
                path: name.into(),
                message: "empty CSV: expected a header line (t_s,lat_deg,lon_deg,alt_m or \
                          t_s,x_m,y_m,z_m)"
                    .into(),
            });
        };
        let cols: Vec<String> = header
            .split(',')
            .map(|c| c.trim().trim_matches('"').to_ascii_lowercase())
            .collect();
        let find = |names: &[&str]| cols.iter().position(|c| names.contains(&c.as_str()));
        let time = find(&["t_s", "time_s"]).ok_or_else(|| {
            err(
                hline,
                format!("header {header:?} has no time column: expected t_s or time_s"),
            )
        })?;
        enum Layout {
            Geo {
                lat: usize,
                lon: usize,
                alt: usize,
                reference: AltitudeRef,
            },
            Local([usize; 3]),
        }
        let layout = match (
            find(&["lat_deg"]),
            find(&["lon_deg"]),
            find(&["alt_m"]),
            find(&["rel_alt_m"]),
            find(&["x_m"]),
            find(&["y_m"]),
            find(&["z_m"]),
        ) {
            (Some(lat), Some(lon), Some(alt), ..) => Layout::Geo {
                lat,
                lon,
                alt,
                reference: AltitudeRef::Msl,
            },
            (Some(lat), Some(lon), None, Some(alt), ..) => Layout::Geo {
                lat,
                lon,
                alt,
                reference: AltitudeRef::AboveHome,
            },
            (.., Some(x), Some(y), Some(z)) => Layout::Local([x, y, z]),
            _ => {
                return Err(err(
                    hline,
                    format!(
                        "header {header:?}: expected lat_deg,lon_deg with alt_m or rel_alt_m, \
                         or x_m,y_m,z_m"
                    ),
                ))
            }
        };
        let vel = [find(&["vx_mps"]), find(&["vy_mps"]), find(&["vz_mps"])];
        let mut fixes = Vec::new();
        let mut local = Vec::new();
        for (ln, line) in lines {
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            let num = |c: usize, allowed: (f64, f64)| -> Result<f64, RecordError> {
                let raw = f.get(c).copied().ok_or_else(|| {
                    err(
                        ln,
                        format!("column {} is missing ({} fields)", cols[c], f.len()),
                    )
                })?;
                let v: f64 = raw
                    .parse()
                    .map_err(|_| err(ln, format!("column {}: {raw:?} is not a number", cols[c])))?;
                if !(allowed.0..=allowed.1).contains(&v) {
                    return Err(err(
                        ln,
                        format!(
                            "{} = {v} is out of range: allowed [{}, {}]",
                            cols[c], allowed.0, allowed.1
                        ),
                    ));
                }
                Ok(v)
            };
            const ANY: (f64, f64) = (-1e9, 1e9);
            let t = num(time, (-1e12, 1e12))?;
            match layout {
                Layout::Geo {
                    lat,
                    lon,
                    alt,
                    reference,
                } => {
                    let v = match vel {
                        [Some(a), Some(b), Some(c)] => {
                            let l = [num(a, ANY)?, num(b, ANY)?, num(c, ANY)?];
                            Some(frame.local_to_ned(l))
                        }
                        _ => None,
                    };
                    fixes.push((
                        GeoFix {
                            t_s: t,
                            lat_deg: num(lat, (-90.0, 90.0))?,
                            lon_deg: num(lon, (-180.0, 180.0))?,
                            alt_m: num(alt, (-1e5, 1e5))?,
                            vel_ned_mps: v,
                        },
                        reference,
                    ));
                }
                Layout::Local([x, y, z]) => {
                    let mut s = TrackSample::at(t, [num(x, ANY)?, num(y, ANY)?, num(z, ANY)?]);
                    if let [Some(a), Some(b), Some(c)] = vel {
                        [s.vx_mps, s.vy_mps, s.vz_mps] = [num(a, ANY)?, num(b, ANY)?, num(c, ANY)?];
                    }
                    if let Some(prev) = local.last().map(|p: &TrackSample| p.t_s) {
                        if t <= prev {
                            return Err(err(
                                ln,
                                format!("t_s = {t} does not follow {prev}: times must increase"),
                            ));
                        }
                    }
                    local.push(s);
                }
            }
        }
        if let Layout::Geo { reference, .. } = layout {
            if let Some(w) = fixes.windows(2).position(|w| w[1].0.t_s <= w[0].0.t_s) {
                return Err(RecordError::Track(format!(
                    "{name}: data row {}: t_s does not increase",
                    w + 2
                )));
            }
            let f: Vec<GeoFix> = fixes.into_iter().map(|(f, _)| f).collect();
            return Track::from_fixes(frame, &f, reference);
        }
        Track::new(local)
    }
}

/// Velocities by central differences (one-sided at the ends), local frame, m/s.
fn central_differences(s: &[TrackSample]) -> Vec<[f64; 3]> {
    (0..s.len())
        .map(|i| {
            let (a, b) = (&s[i.saturating_sub(1)], &s[(i + 1).min(s.len() - 1)]);
            let dt = b.t_s - a.t_s;
            let (pa, pb) = (a.pos(), b.pos());
            [0, 1, 2].map(|j| (pb[j] - pa[j]) / dt)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> LocalFrame {
        LocalFrame::new(
            Geodetic {
                lat_deg: -35.363262,
                lon_deg: 149.165237,
                alt_m: 584.0,
            },
            90.0,
            20.0,
        )
    }

    #[test]
    fn interpolates_holds_and_stops() {
        let t = Track::new(vec![
            TrackSample::at(0.0, [0.0, 0.0, 20.0]),
            TrackSample::at(2.0, [10.0, -4.0, 20.0]),
        ])
        .unwrap();
        assert_eq!(t.position_at(0.5, 0.0), Some([2.5, -1.0, 20.0]));
        assert_eq!(t.position_at(2.5, 1.0), Some([10.0, -4.0, 20.0]));
        assert_eq!(t.position_at(3.5, 1.0), None);
        assert_eq!(t.position_at(-0.1, 0.0), None);
        // Velocities estimated from positions.
        assert_eq!(t.samples()[0].vx_mps, 5.0);
        assert_eq!(t.samples()[1].vy_mps, -2.0);
    }

    #[test]
    fn csv_errors_name_line_and_column() {
        let f = frame();
        let e = Track::parse_csv(
            "t_s,lat_deg,lon_deg,alt_m\n0,-35.36,149.16,600\n1,-35.36,abc,600\n",
            "x.csv",
            &f,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("x.csv line 3") && e.contains("lon_deg") && e.contains("\"abc\""),
            "{e}"
        );
        let e = Track::parse_csv("t_s,lat_deg,lon_deg,alt_m\n0,95,149.16,600\n", "x.csv", &f)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 2") && e.contains("lat_deg = 95") && e.contains("[-90, 90]"),
            "{e}"
        );
        let e = Track::parse_csv("time,lat\n", "x.csv", &f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 1") && e.contains("t_s or time_s"), "{e}");
        let e = Track::parse_csv("t_s,x_m,y_m,z_m\n0,1,2,3\n0,1,2,3\n", "x.csv", &f)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("increase"), "{e}");
    }

    #[test]
    fn csv_geodetic_lands_in_the_local_frame() {
        let f = frame();
        let g = f.local_to_geodetic([300.0, -20.0, 20.0]);
        let h = f.local_to_geodetic([310.0, -20.0, 21.0]);
        let text = format!(
            "# a comment\nt_s,lat_deg,lon_deg,alt_m\n0,{},{},{}\n\n1,{},{},{}\n",
            g.lat_deg, g.lon_deg, g.alt_m, h.lat_deg, h.lon_deg, h.alt_m
        );
        let t = Track::parse_csv(&text, "x.csv", &f).unwrap();
        let p = t.samples()[0].pos();
        assert!(
            (p[0] - 300.0).abs() < 1e-6 && (p[1] + 20.0).abs() < 1e-6 && (p[2] - 20.0).abs() < 1e-9
        );
        assert!((t.samples()[1].vx_mps - 10.0).abs() < 1e-5);
    }
}
