//! The mission file: TOML, SI units, every field validated.
//!
//! A mission file describes the site (backhaul terminal S, user terminal D, flight altitude),
//! the vehicle limits, the planning horizon, both links, the relay buffer, the planner, the
//! MAVLink mission export and the daemon's re-plan policy. Every section but `[site]` has the
//! paper's defaults (Lee, Park, Ko, Alouini, Section V), so a minimal file names a site and a
//! name. Unknown keys are rejected; every numeric field is range-checked and a failure names
//! the field, its value and the allowed range ([`ConfigError::OutOfRange`]).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// Errors raised while reading or validating a mission file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The OS error is printed once, in this message (it is not also a `source`, so an
    /// error chain printed with `{:#}` does not repeat it).
    #[error("cannot read mission file {path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("mission file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("{field} = {value} is out of range: allowed {allowed}")]
    OutOfRange {
        field: String,
        value: String,
        allowed: String,
    },
    #[error("{field}: {message}")]
    Invalid { field: String, message: String },
}

/// A geodetic position (WGS-84 latitude/longitude in degrees, altitude above MSL in metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Geodetic {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

/// Where the user terminal D is: either relative to S or as a geodetic position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Destination {
    Relative { distance_m: f64, bearing_deg: f64 },
    Absolute(Geodetic),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Site {
    /// Backhaul terminal S: origin of the local frame.
    pub source: Geodetic,
    /// User terminal D.
    pub destination: Destination,
    /// UAV altitude H above S, metres.
    #[serde(default = "d_altitude")]
    pub altitude_m: f64,
    /// `upload` and `run` refuse a mission whose S is farther than this from the vehicle's
    /// home (horizontal great-circle distance), metres; `inf` turns the check off.
    #[serde(default = "d_max_home_distance", deserialize_with = "de_inf_if_null")]
    pub max_home_distance_m: f64,
}

/// A planar state in the local frame (x toward D, y to its left), SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanarState {
    pub x_m: f64,
    pub y_m: f64,
    #[serde(default)]
    pub vx_mps: f64,
    #[serde(default)]
    pub vy_mps: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Vehicle {
    #[serde(default = "d_vmax")]
    pub v_max_mps: f64,
    #[serde(default = "d_amax")]
    pub a_max_mps2: f64,
    /// Optional initial state q_I, v_I (the paper's (qI), (qF)); used by re-plans.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<PlanarState>,
    /// Optional final state q_F, v_F.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub end: Option<PlanarState>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Horizon {
    /// T, seconds.
    #[serde(default = "d_duration")]
    pub duration_s: f64,
    /// delta_t, seconds.
    #[serde(default = "d_slot")]
    pub slot_s: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fso {
    /// Visibility V, km (Kim model).
    #[serde(default = "d_visibility")]
    pub visibility_km: f64,
    /// Wavelength lambda_0, nm.
    #[serde(default = "d_wavelength")]
    pub wavelength_nm: f64,
    /// B_FSO, Hz.
    #[serde(default = "d_bandwidth")]
    pub bandwidth_hz: f64,
    /// Average electrical SNR gamma_FSO, dB.
    #[serde(default = "d_asnr")]
    pub asnr_db: f64,
    /// Average-to-peak ratio alpha_0, in (0, 1).
    #[serde(default = "d_apr")]
    pub average_to_peak: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rf {
    /// B_RF, Hz.
    #[serde(default = "d_bandwidth")]
    pub bandwidth_hz: f64,
    /// Reference received SNR gamma with the UAV right above D, dB.
    #[serde(default = "d_ref_snr")]
    pub reference_snr_db: f64,
    /// Path-loss exponent alpha-tilde (the RF rate uses (d^2)^(alpha-tilde/2)).
    #[serde(default = "d_ple")]
    pub path_loss_exponent: f64,
    /// LoS-probability parameter C.
    #[serde(default = "d_los_c")]
    pub los_c: f64,
    /// LoS-probability parameter D.
    #[serde(default = "d_los_d")]
    pub los_d: f64,
    /// NLoS attenuation kappa, in (0, 1].
    #[serde(default = "d_kappa")]
    pub nlos_kappa: f64,
    /// Elevation angle at which the homogeneous LoS probability P_LoS-bar is taken, degrees.
    #[serde(default = "d_los_elev")]
    pub los_elevation_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Buffer {
    /// L_Q, bits; `inf` for an unlimited buffer. JSON has no infinity: serde_json writes it
    /// as `null`, which reads back as `inf` (so a plan.json round-trips).
    #[serde(default = "d_buffer", deserialize_with = "de_inf_if_null")]
    pub size_bits: f64,
    /// L_req, slots; absent means delay-tolerant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay_limit_slots: Option<f64>,
    /// Q[0], bits.
    #[serde(default)]
    pub initial_bits: f64,
}

/// A number, or `null` for +infinity (how serde_json writes an infinite f64).
fn de_inf_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

/// Which trajectory the planner produces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scheme {
    /// (P1): average delay at most L_req.
    DelayLimited,
    /// (P2): no delay constraint.
    DelayTolerant,
    /// Static relaying: hover at `static_x_m`.
    Static,
    /// Data ferrying: load near S, carry, unload near D.
    Ferry,
}

impl Scheme {
    pub const ALL: [Scheme; 4] = [
        Scheme::DelayLimited,
        Scheme::DelayTolerant,
        Scheme::Static,
        Scheme::Ferry,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            Scheme::DelayLimited => "delay-limited",
            Scheme::DelayTolerant => "delay-tolerant",
            Scheme::Static => "static",
            Scheme::Ferry => "ferry",
        }
    }
}

impl fmt::Display for Scheme {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Scheme {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Scheme::ALL
            .into_iter()
            .find(|x| x.as_str() == s)
            .ok_or_else(|| {
                format!(
                    "unknown scheme {s:?}: allowed delay-limited | delay-tolerant | static | ferry"
                )
            })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Planner {
    #[serde(default = "d_scheme")]
    pub scheme: Scheme,
    /// Hover point of static relaying; default: the FSO/RF rate-balance point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub static_x_m: Option<f64>,
    #[serde(default = "d_ferry")]
    pub ferry_d1_m: f64,
    #[serde(default = "d_ferry")]
    pub ferry_d2_m: f64,
    #[serde(default = "d_max_iter")]
    pub max_iterations: u32,
    /// Relative improvement of the SCA objective below which the loop stops.
    #[serde(default = "d_tol")]
    pub tolerance: f64,
}

use crate::autopilot::Autopilot;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionExport {
    /// Largest allowed distance, at any slot time, between the plan and the flown legs, metres.
    #[serde(default = "d_wp_tol")]
    pub tolerance_m: f64,
    /// Setpoint stream rate, Hz.
    #[serde(default = "d_sp_hz")]
    pub setpoint_hz: f64,
    #[serde(default = "d_autopilot")]
    pub autopilot: Autopilot,
    /// Start the mission with NAV_TAKEOFF.
    #[serde(default = "d_true")]
    pub takeoff: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Replan {
    /// Tracking error that counts as drift, metres.
    #[serde(default = "d_drift")]
    pub drift_m: f64,
    /// How long the error must stay above `drift_m` before a re-plan, seconds.
    #[serde(default = "d_drift_hold")]
    pub drift_hold_s: f64,
    /// The drift trigger re-arms only once the error falls below this fraction of `drift_m`.
    #[serde(default = "d_hysteresis")]
    pub hysteresis: f64,
    /// Minimum time between two re-plans, seconds.
    #[serde(default = "d_min_interval")]
    pub min_interval_s: f64,
    /// Relative visibility change that triggers a re-plan.
    #[serde(default = "d_vis_rel")]
    pub visibility_rel: f64,
    /// Reference-SNR change that triggers a re-plan, dB.
    #[serde(default = "d_snr_db")]
    pub snr_db: f64,
    /// After each warm re-plan, re-plan once more from the cold multi-start set
    /// `min_interval_s` later and keep that plan only when it beats the flying one by
    /// `refine_gain` (a warm start can settle on a poorer local optimum).
    #[serde(default = "d_refine")]
    pub refine: bool,
    /// Relative throughput gain a refinement must bring to replace the flying plan.
    #[serde(default = "d_refine_gain")]
    pub refine_gain: f64,
}

/// Link estimates (NAMED_VALUE_FLOAT, `--estimates` JSON lines).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatesConfig {
    /// An estimate older than this is dropped and the mission's own value used again, seconds.
    #[serde(default = "d_estimate_max_age")]
    pub max_age_s: f64,
}

/// A whole mission file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mission {
    pub name: String,
    pub site: Site,
    #[serde(default)]
    pub vehicle: Vehicle,
    #[serde(default)]
    pub horizon: Horizon,
    #[serde(default)]
    pub fso: Fso,
    #[serde(default)]
    pub rf: Rf,
    #[serde(default)]
    pub buffer: Buffer,
    #[serde(default)]
    pub planner: Planner,
    #[serde(default)]
    pub mission: MissionExport,
    #[serde(default)]
    pub replan: Replan,
    #[serde(default)]
    pub estimates: EstimatesConfig,
}

fn d_altitude() -> f64 {
    100.0
}
fn d_max_home_distance() -> f64 {
    5000.0
}
fn d_estimate_max_age() -> f64 {
    30.0
}
fn d_vmax() -> f64 {
    50.0
}
fn d_amax() -> f64 {
    5.0
}
fn d_duration() -> f64 {
    200.0
}
fn d_slot() -> f64 {
    1.0
}
fn d_visibility() -> f64 {
    0.8
}
fn d_wavelength() -> f64 {
    1550.0
}
fn d_bandwidth() -> f64 {
    1e8
}
fn d_asnr() -> f64 {
    5.0
}
fn d_apr() -> f64 {
    0.1
}
fn d_ref_snr() -> f64 {
    6.0
}
fn d_ple() -> f64 {
    2.2
}
fn d_los_c() -> f64 {
    10.0
}
fn d_los_d() -> f64 {
    0.6
}
fn d_kappa() -> f64 {
    0.2
}
fn d_los_elev() -> f64 {
    90.0
}
fn d_buffer() -> f64 {
    2.5e9
}
fn d_scheme() -> Scheme {
    Scheme::DelayLimited
}
fn d_ferry() -> f64 {
    300.0
}
fn d_max_iter() -> u32 {
    100
}
fn d_tol() -> f64 {
    1e-5
}
fn d_wp_tol() -> f64 {
    5.0
}
fn d_sp_hz() -> f64 {
    10.0
}
fn d_autopilot() -> Autopilot {
    Autopilot::Ardupilot
}
fn d_true() -> bool {
    true
}
fn d_drift() -> f64 {
    25.0
}
fn d_drift_hold() -> f64 {
    3.0
}
fn d_hysteresis() -> f64 {
    0.6
}
fn d_min_interval() -> f64 {
    5.0
}
fn d_vis_rel() -> f64 {
    0.2
}
fn d_snr_db() -> f64 {
    1.0
}
fn d_refine() -> bool {
    true
}
fn d_refine_gain() -> f64 {
    0.005
}

macro_rules! default_from_fns {
    ($t:ty { $($f:ident : $e:expr),* $(,)? }) => {
        impl Default for $t {
            fn default() -> Self {
                Self { $($f: $e),* }
            }
        }
    };
}

default_from_fns!(EstimatesConfig {
    max_age_s: d_estimate_max_age()
});
default_from_fns!(Vehicle {
    v_max_mps: d_vmax(),
    a_max_mps2: d_amax(),
    start: None,
    end: None
});
default_from_fns!(Horizon {
    duration_s: d_duration(),
    slot_s: d_slot()
});
default_from_fns!(Fso {
    visibility_km: d_visibility(),
    wavelength_nm: d_wavelength(),
    bandwidth_hz: d_bandwidth(),
    asnr_db: d_asnr(),
    average_to_peak: d_apr(),
});
default_from_fns!(Rf {
    bandwidth_hz: d_bandwidth(),
    reference_snr_db: d_ref_snr(),
    path_loss_exponent: d_ple(),
    los_c: d_los_c(),
    los_d: d_los_d(),
    nlos_kappa: d_kappa(),
    los_elevation_deg: d_los_elev(),
});
default_from_fns!(Buffer {
    size_bits: d_buffer(),
    delay_limit_slots: None,
    initial_bits: 0.0
});
default_from_fns!(Planner {
    scheme: d_scheme(),
    static_x_m: None,
    ferry_d1_m: d_ferry(),
    ferry_d2_m: d_ferry(),
    max_iterations: d_max_iter(),
    tolerance: d_tol(),
});
default_from_fns!(MissionExport {
    tolerance_m: d_wp_tol(),
    setpoint_hz: d_sp_hz(),
    autopilot: d_autopilot(),
    takeoff: true,
});
default_from_fns!(Replan {
    drift_m: d_drift(),
    drift_hold_s: d_drift_hold(),
    hysteresis: d_hysteresis(),
    min_interval_s: d_min_interval(),
    visibility_rel: d_vis_rel(),
    snr_db: d_snr_db(),
    refine: d_refine(),
    refine_gain: d_refine_gain(),
});

/// Checks `lo <= value <= hi` (bounds inclusive unless `open_lo`/`open_hi`), and finiteness
/// unless `hi` is infinite.
fn check(
    field: &str,
    value: f64,
    lo: f64,
    hi: f64,
    open_lo: bool,
    open_hi: bool,
) -> Result<(), ConfigError> {
    let lo_ok = if open_lo { value > lo } else { value >= lo };
    let hi_ok = if open_hi { value < hi } else { value <= hi };
    let finite_ok = value.is_finite() || (value == f64::INFINITY && hi == f64::INFINITY);
    if lo_ok && hi_ok && finite_ok && !value.is_nan() {
        return Ok(());
    }
    let fmt_b = |b: f64| {
        if b.is_infinite() {
            if b > 0.0 { "inf" } else { "-inf" }.to_string()
        } else {
            format!("{b}")
        }
    };
    Err(ConfigError::OutOfRange {
        field: field.to_string(),
        value: format!("{value}"),
        allowed: format!(
            "{}{}, {}{}",
            if open_lo { "(" } else { "[" },
            fmt_b(lo),
            fmt_b(hi),
            if open_hi { ")" } else { "]" }
        ),
    })
}

/// `lo <= v <= hi`, finite.
fn closed(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    check(field, v, lo, hi, false, false)
}
/// `0 < v <= hi`, finite.
fn positive(field: &str, v: f64, hi: f64) -> Result<(), ConfigError> {
    check(field, v, 0.0, hi, true, false)
}

impl Mission {
    /// Reads, parses and validates a mission file.
    pub fn load(path: impl AsRef<Path>) -> Result<Mission, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|error| ConfigError::Io {
            path: path.display().to_string(),
            error,
        })?;
        Self::from_toml_str(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: path.display().to_string(),
                message,
            },
            other => other,
        })
    }

    /// Parses and validates a mission from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Mission, ConfigError> {
        let m: Mission = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: "<text>".into(),
            message: e.to_string(),
        })?;
        m.validate()?;
        Ok(m)
    }

    /// Serialises the mission back to TOML (used when a re-plan writes its effective mission).
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).expect("a validated mission always serialises")
    }

    /// Checks every field against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.name.trim().is_empty() {
            return Err(ConfigError::Invalid {
                field: "name".into(),
                message: "must not be empty".into(),
            });
        }
        let s = &self.site;
        closed("site.source.lat_deg", s.source.lat_deg, -90.0, 90.0)?;
        closed("site.source.lon_deg", s.source.lon_deg, -180.0, 180.0)?;
        closed("site.source.alt_m", s.source.alt_m, -500.0, 9000.0)?;
        match s.destination {
            Destination::Relative {
                distance_m,
                bearing_deg,
            } => {
                positive("site.destination.distance_m", distance_m, 20_000.0)?;
                closed("site.destination.bearing_deg", bearing_deg, -360.0, 360.0)?;
            }
            Destination::Absolute(g) => {
                closed("site.destination.lat_deg", g.lat_deg, -90.0, 90.0)?;
                closed("site.destination.lon_deg", g.lon_deg, -180.0, 180.0)?;
                closed("site.destination.alt_m", g.alt_m, -500.0, 9000.0)?;
            }
        }
        positive("site.altitude_m", s.altitude_m, 5000.0)?;
        check(
            "site.max_home_distance_m",
            s.max_home_distance_m,
            1.0,
            f64::INFINITY,
            false,
            false,
        )?;
        closed("estimates.max_age_s", self.estimates.max_age_s, 0.5, 3600.0)?;

        let v = &self.vehicle;
        positive("vehicle.v_max_mps", v.v_max_mps, 200.0)?;
        positive("vehicle.a_max_mps2", v.a_max_mps2, 100.0)?;
        for (which, st) in [("start", &v.start), ("end", &v.end)] {
            if let Some(st) = st {
                closed(&format!("vehicle.{which}.x_m"), st.x_m, -50_000.0, 50_000.0)?;
                closed(&format!("vehicle.{which}.y_m"), st.y_m, -50_000.0, 50_000.0)?;
                let speed = st.vx_mps.hypot(st.vy_mps);
                closed(
                    &format!("vehicle.{which}.|(vx_mps, vy_mps)|"),
                    speed,
                    0.0,
                    v.v_max_mps,
                )?;
            }
        }

        let h = &self.horizon;
        positive("horizon.slot_s", h.slot_s, 60.0)?;
        check(
            "horizon.duration_s",
            h.duration_s,
            h.slot_s,
            86_400.0,
            false,
            false,
        )?;
        let n = h.duration_s / h.slot_s;
        if (n - n.round()).abs() > 1e-9 * n.max(1.0) {
            return Err(ConfigError::Invalid {
                field: "horizon.duration_s".into(),
                message: format!(
                    "{} s is not a whole number of slots of {} s",
                    h.duration_s, h.slot_s
                ),
            });
        }
        closed(
            "horizon.duration_s / horizon.slot_s",
            n.round(),
            2.0,
            20_000.0,
        )?;

        let f = &self.fso;
        check(
            "fso.visibility_km",
            f.visibility_km,
            0.01,
            100.0,
            false,
            false,
        )?;
        closed("fso.wavelength_nm", f.wavelength_nm, 400.0, 12_000.0)?;
        check("fso.bandwidth_hz", f.bandwidth_hz, 1.0, 1e12, false, false)?;
        closed("fso.asnr_db", f.asnr_db, -30.0, 80.0)?;
        check(
            "fso.average_to_peak",
            f.average_to_peak,
            0.0,
            1.0,
            true,
            true,
        )?;
        if (f.average_to_peak - 0.5).abs() < 1e-12 {
            return Err(ConfigError::OutOfRange {
                field: "fso.average_to_peak".into(),
                value: "0.5".into(),
                allowed: "(0, 0.5) or (0.5, 1): k1 is defined piecewise and not at 0.5".into(),
            });
        }

        let r = &self.rf;
        check("rf.bandwidth_hz", r.bandwidth_hz, 1.0, 1e12, false, false)?;
        closed("rf.reference_snr_db", r.reference_snr_db, -30.0, 80.0)?;
        closed("rf.path_loss_exponent", r.path_loss_exponent, 2.0, 6.0)?;
        positive("rf.los_c", r.los_c, 1000.0)?;
        positive("rf.los_d", r.los_d, 100.0)?;
        positive("rf.nlos_kappa", r.nlos_kappa, 1.0)?;
        positive("rf.los_elevation_deg", r.los_elevation_deg, 90.0)?;

        let b = &self.buffer;
        check(
            "buffer.size_bits",
            b.size_bits,
            0.0,
            f64::INFINITY,
            true,
            false,
        )?;
        if let Some(l) = b.delay_limit_slots {
            check("buffer.delay_limit_slots", l, 0.0, 1e6, true, false)?;
        }
        let cap = if b.size_bits.is_finite() {
            b.size_bits
        } else {
            1e18
        };
        closed("buffer.initial_bits", b.initial_bits, 0.0, cap)?;

        let p = &self.planner;
        if let Some(x) = p.static_x_m {
            closed("planner.static_x_m", x, -50_000.0, 50_000.0)?;
        }
        check(
            "planner.ferry_d1_m",
            p.ferry_d1_m,
            0.0,
            50_000.0,
            false,
            false,
        )?;
        check(
            "planner.ferry_d2_m",
            p.ferry_d2_m,
            0.0,
            50_000.0,
            false,
            false,
        )?;
        closed(
            "planner.max_iterations",
            p.max_iterations as f64,
            1.0,
            10_000.0,
        )?;
        check("planner.tolerance", p.tolerance, 0.0, 1.0, true, true)?;
        if p.scheme == Scheme::DelayLimited && b.delay_limit_slots.is_none() {
            return Err(ConfigError::Invalid {
                field: "buffer.delay_limit_slots".into(),
                message: "planner.scheme = \"delay-limited\" needs a delay limit (slots, > 0)"
                    .into(),
            });
        }

        let m = &self.mission;
        check(
            "mission.tolerance_m",
            m.tolerance_m,
            0.01,
            1000.0,
            false,
            false,
        )?;
        check(
            "mission.setpoint_hz",
            m.setpoint_hz,
            0.1,
            100.0,
            false,
            false,
        )?;

        let q = &self.replan;
        positive("replan.drift_m", q.drift_m, 10_000.0)?;
        closed("replan.drift_hold_s", q.drift_hold_s, 0.0, 3600.0)?;
        check("replan.hysteresis", q.hysteresis, 0.0, 1.0, false, false)?;
        closed("replan.min_interval_s", q.min_interval_s, 0.0, 3600.0)?;
        positive("replan.visibility_rel", q.visibility_rel, 100.0)?;
        positive("replan.snr_db", q.snr_db, 100.0)?;
        closed("replan.refine_gain", q.refine_gain, 0.0, 1.0)?;
        Ok(())
    }

    /// Number of slots N = T / delta_t.
    pub fn slots(&self) -> usize {
        (self.horizon.duration_s / self.horizon.slot_s).round() as usize
    }

    /// Distance |S D| projected on the ground, metres (the paper's L).
    pub fn destination_distance_m(&self) -> f64 {
        match self.site.destination {
            Destination::Relative { distance_m, .. } => distance_m,
            Destination::Absolute(g) => ground_distance_bearing(&self.site.source, &g).0,
        }
    }

    /// Bearing from S to D, degrees clockwise from north.
    pub fn destination_bearing_deg(&self) -> f64 {
        match self.site.destination {
            Destination::Relative { bearing_deg, .. } => bearing_deg,
            Destination::Absolute(g) => ground_distance_bearing(&self.site.source, &g).1,
        }
    }
}

/// Ground distance (m) and bearing (deg from north) from `a` to `b` in the tangent plane at `a`
/// (WGS-84, via ENU): the local frame the whole mission uses.
fn ground_distance_bearing(a: &Geodetic, b: &Geodetic) -> (f64, f64) {
    let (e, n, _u) = map_3d::geodetic2enu(
        b.lat_deg.to_radians(),
        b.lon_deg.to_radians(),
        b.alt_m,
        a.lat_deg.to_radians(),
        a.lon_deg.to_radians(),
        a.alt_m,
        map_3d::Ellipsoid::WGS84,
    );
    (e.hypot(n), e.atan2(n).to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: &str = r#"
name = "t"
[site]
source = { lat_deg = 47.0, lon_deg = 8.0, alt_m = 400.0 }
destination = { distance_m = 2000.0, bearing_deg = 90.0 }
[buffer]
delay_limit_slots = 5.0
"#;

    #[test]
    fn minimal_file_gets_paper_defaults() {
        let m = Mission::from_toml_str(MIN).unwrap();
        assert_eq!(m.slots(), 200);
        assert_eq!(m.vehicle.v_max_mps, 50.0);
        assert_eq!(m.planner.scheme, Scheme::DelayLimited);
        assert_eq!(m.destination_distance_m(), 2000.0);
        let again = Mission::from_toml_str(&m.to_toml_string()).unwrap();
        assert_eq!(again, m);
    }

    #[test]
    fn unknown_field_rejected() {
        let e = Mission::from_toml_str(&format!("{MIN}\n[fso]\nvisiblity_km = 1.0\n")).unwrap_err();
        assert!(e.to_string().contains("visiblity_km"), "{e}");
    }

    #[test]
    fn out_of_range_names_field_value_and_range() {
        let text = MIN.replace(
            "delay_limit_slots = 5.0",
            "delay_limit_slots = 5.0\nsize_bits = -1.0",
        );
        let e = Mission::from_toml_str(&text).unwrap_err().to_string();
        assert!(
            e.contains("buffer.size_bits") && e.contains("-1") && e.contains("(0, inf]"),
            "{e}"
        );
        let text = format!("{MIN}\n[vehicle]\na_max_mps2 = 0.0\n");
        let e = Mission::from_toml_str(&text).unwrap_err().to_string();
        assert!(
            e.contains("vehicle.a_max_mps2") && e.contains("(0, 100]"),
            "{e}"
        );
    }

    #[test]
    fn infinite_buffer_allowed() {
        let text = MIN.replace("delay_limit_slots = 5.0", "size_bits = inf");
        let text = format!("{text}\n[planner]\nscheme = \"delay-tolerant\"\n");
        let m = Mission::from_toml_str(&text).unwrap();
        assert!(m.buffer.size_bits.is_infinite());
        // JSON writes inf as null; it reads back as inf.
        let json = serde_json::to_string(&m).unwrap();
        assert!(json.contains("\"size_bits\":null"), "{json}");
        let back: Mission = serde_json::from_str(&json).unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn absolute_destination_gives_distance_and_bearing() {
        let text = MIN.replace(
            "destination = { distance_m = 2000.0, bearing_deg = 90.0 }",
            "destination = { lat_deg = 47.0, lon_deg = 8.02, alt_m = 400.0 }",
        );
        let m = Mission::from_toml_str(&text).unwrap();
        let d = m.destination_distance_m();
        assert!((d - 1520.0).abs() < 5.0, "{d}");
        assert!((m.destination_bearing_deg() - 90.0).abs() < 0.1);
    }

    #[test]
    fn horizon_must_be_whole_slots() {
        let text = format!("{MIN}\n[horizon]\nduration_s = 10.5\n");
        let e = Mission::from_toml_str(&text).unwrap_err().to_string();
        assert!(e.contains("horizon.duration_s"), "{e}");
    }
}
