//! The mission file's sections: one struct per TOML table, each with its one `Default` (the
//! paper's values, Section V) so that a missing table or key takes it.

use crate::autopilot::Autopilot;
use serde::{Deserialize, Serialize};
use std::fmt;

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

/// The `[site]` table: where S and D are and how high the relay flies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Site {
    /// Backhaul terminal S: origin of the local frame.
    pub source: Geodetic,
    /// User terminal D.
    pub destination: Destination,
    /// UAV altitude H above S, metres.
    #[serde(default = "Site::default_altitude_m")]
    pub altitude_m: f64,
    /// `upload` and `run` refuse a mission whose S is farther than this from the vehicle's
    /// home (horizontal great-circle distance), metres; `inf` turns the check off.
    #[serde(
        default = "Site::default_max_home_distance_m",
        deserialize_with = "de_inf_if_null"
    )]
    pub max_home_distance_m: f64,
}

impl Site {
    /// Default `altitude_m` (the paper's H = 100 m).
    fn default_altitude_m() -> f64 {
        100.0
    }
    /// Default `max_home_distance_m`.
    fn default_max_home_distance_m() -> f64 {
        5000.0
    }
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

/// The `[vehicle]` table: V_max, A_max and optional start and end states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Vehicle {
    pub v_max_mps: f64,
    pub a_max_mps2: f64,
    /// Optional initial state q_I, v_I (the paper's (qI), (qF)); used by re-plans.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start: Option<PlanarState>,
    /// Optional final state q_F, v_F.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end: Option<PlanarState>,
}

impl Default for Vehicle {
    fn default() -> Self {
        Vehicle {
            v_max_mps: 50.0,
            a_max_mps2: 5.0,
            start: None,
            end: None,
        }
    }
}

/// The `[horizon]` table: T and δt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Horizon {
    /// T, seconds.
    pub duration_s: f64,
    /// delta_t, seconds.
    pub slot_s: f64,
}

impl Default for Horizon {
    fn default() -> Self {
        Horizon {
            duration_s: 200.0,
            slot_s: 1.0,
        }
    }
}

/// The `[fso]` table: the S→R optical link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Fso {
    /// Visibility V, km (Kim model).
    pub visibility_km: f64,
    /// Wavelength lambda_0, nm.
    pub(crate) wavelength_nm: f64,
    /// B_FSO, Hz.
    pub(crate) bandwidth_hz: f64,
    /// Average electrical SNR gamma_FSO, dB.
    pub(crate) asnr_db: f64,
    /// Average-to-peak ratio alpha_0, in (0, 1).
    pub average_to_peak: f64,
}

impl Default for Fso {
    fn default() -> Self {
        Fso {
            visibility_km: 0.8,
            wavelength_nm: 1550.0,
            bandwidth_hz: 1e8,
            asnr_db: 5.0,
            average_to_peak: 0.1,
        }
    }
}

/// The `[rf]` table: the R→D radio link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Rf {
    /// B_RF, Hz.
    pub(crate) bandwidth_hz: f64,
    /// Reference received SNR gamma with the UAV right above D, dB.
    pub reference_snr_db: f64,
    /// Path-loss exponent alpha-tilde (the RF rate uses (d^2)^(alpha-tilde/2)).
    pub(crate) path_loss_exponent: f64,
    /// LoS-probability parameter C.
    pub(crate) los_c: f64,
    /// LoS-probability parameter D.
    pub(crate) los_d: f64,
    /// NLoS attenuation kappa, in (0, 1].
    pub(crate) nlos_kappa: f64,
    /// Elevation angle at which the homogeneous LoS probability P_LoS-bar is taken, degrees.
    pub(crate) los_elevation_deg: f64,
}

impl Default for Rf {
    fn default() -> Self {
        Rf {
            bandwidth_hz: 1e8,
            reference_snr_db: 6.0,
            path_loss_exponent: 2.2,
            los_c: 10.0,
            los_d: 0.6,
            nlos_kappa: 0.2,
            los_elevation_deg: 90.0,
        }
    }
}

/// The `[buffer]` table: the relay's queue size L_Q, delay limit L_req and initial queue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Buffer {
    /// L_Q, bits; `inf` for an unlimited buffer. JSON has no infinity: serde_json writes it
    /// as `null`, which reads back as `inf` (so a plan.json round-trips).
    #[serde(deserialize_with = "de_inf_if_null")]
    pub size_bits: f64,
    /// L_req, slots; absent means delay-tolerant.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delay_limit_slots: Option<f64>,
    /// `Q[0]`, bits.
    pub initial_bits: f64,
}

impl Default for Buffer {
    fn default() -> Self {
        Buffer {
            size_bits: 2.5e9,
            delay_limit_slots: None,
            initial_bits: 0.0,
        }
    }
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
    /// Every scheme, in the order the CLI lists them.
    pub const ALL: [Scheme; 4] = [
        Scheme::DelayLimited,
        Scheme::DelayTolerant,
        Scheme::Static,
        Scheme::Ferry,
    ];
    /// The scheme as mission files spell it.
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

/// The `[planner]` table: which scheme, its baseline parameters and the SCA's stopping rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Planner {
    pub scheme: Scheme,
    /// Hover point of static relaying; default: the FSO/RF rate-balance point.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub static_x_m: Option<f64>,
    pub(crate) ferry_d1_m: f64,
    pub(crate) ferry_d2_m: f64,
    pub max_iterations: u32,
    /// Relative improvement of the SCA objective below which the loop stops.
    pub tolerance: f64,
}

impl Default for Planner {
    fn default() -> Self {
        Planner {
            scheme: Scheme::DelayLimited,
            static_x_m: None,
            ferry_d1_m: 300.0,
            ferry_d2_m: 300.0,
            max_iterations: 100,
            tolerance: 1e-5,
        }
    }
}

/// The `[mission]` table: how the plan becomes a MAVLink mission and a setpoint stream.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MissionExport {
    /// Largest allowed distance, at any slot time, between the plan and the flown legs, metres.
    pub tolerance_m: f64,
    /// Setpoint stream rate, Hz.
    pub setpoint_hz: f64,
    pub autopilot: Autopilot,
    /// Start the mission with NAV_TAKEOFF.
    pub takeoff: bool,
    /// Mission mode on PX4: keep the vehicle on the plan's clock along each leg with
    /// MAV_CMD_DO_CHANGE_SPEED (the daemon's pacing, `daemon::pace`).
    pub pace: bool,
}

impl Default for MissionExport {
    fn default() -> Self {
        MissionExport {
            tolerance_m: 5.0,
            setpoint_hz: 10.0,
            autopilot: Autopilot::Ardupilot,
            takeoff: true,
            pace: true,
        }
    }
}

/// The `[replan]` table: the daemon's re-plan triggers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Replan {
    /// Tracking error that counts as drift, metres.
    pub drift_m: f64,
    /// How long the error must stay above `drift_m` before a re-plan, seconds.
    pub drift_hold_s: f64,
    /// The drift trigger re-arms only once the error falls below this fraction of `drift_m`.
    pub(crate) hysteresis: f64,
    /// Minimum time between two re-plans, seconds.
    pub min_interval_s: f64,
    /// Relative visibility change that triggers a re-plan.
    pub(crate) visibility_rel: f64,
    /// Reference-SNR change that triggers a re-plan, dB.
    pub(crate) snr_db: f64,
    /// After each warm re-plan, re-plan once more from the cold multi-start set
    /// `min_interval_s` later and keep that plan only when it beats the flying one by
    /// `refine_gain` (a warm start can settle on a poorer local optimum).
    pub refine: bool,
    /// Relative throughput gain a refinement must bring to replace the flying plan.
    pub refine_gain: f64,
}

impl Default for Replan {
    fn default() -> Self {
        Replan {
            drift_m: 25.0,
            drift_hold_s: 3.0,
            hysteresis: 0.6,
            min_interval_s: 5.0,
            visibility_rel: 0.2,
            snr_db: 1.0,
            refine: true,
            refine_gain: 0.005,
        }
    }
}

/// Link estimates (NAMED_VALUE_FLOAT, `--estimates` JSON lines).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatesConfig {
    /// An estimate older than this is dropped and the mission's own value used again, seconds.
    pub max_age_s: f64,
}

impl Default for EstimatesConfig {
    fn default() -> Self {
        EstimatesConfig { max_age_s: 30.0 }
    }
}
