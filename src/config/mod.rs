//! The mission file: TOML, SI units, every field validated.
//!
//! A mission file describes the site (backhaul terminal S, user terminal D, flight altitude),
//! the vehicle limits, the planning horizon, both links, the relay buffer, the planner, the
//! MAVLink mission export and the daemon's re-plan policy. Every section but `[site]` has the
//! paper's defaults (Lee, Park, Ko, Alouini, Section V), so a minimal file names a site and a
//! name. Unknown keys are rejected; every numeric field is range-checked and a failure names
//! the field, its value and the allowed range ([`ConfigError::OutOfRange`]).

mod sections;
mod validate;

pub use sections::{
    Buffer, Destination, EstimatesConfig, Fso, Geodetic, Horizon, MissionExport, PlanarState,
    Planner, Replan, Rf, Scheme, Site, Vehicle,
};

use serde::{Deserialize, Serialize};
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
mod tests;
