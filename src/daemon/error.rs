//! Why a run could not start or had to stop.

use crate::mavlink::guided::CommandError;
use crate::mavlink::mission::MissionError;
use crate::mavlink::transport::LinkError;
use std::net::SocketAddr;
use std::time::Duration;

/// Why a run stopped; each variant carries what the vehicle holds where that matters.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error("connect: {0}")]
    Link(#[from] LinkError),
    #[error("initial plan: {0}")]
    Plan(String),
    #[error("initial mission: {0}")]
    Mission(String),
    #[error("initial upload: {0}")]
    Upload(#[from] MissionError),
    #[error("{0}")]
    Command(#[from] CommandError),
    #[error("{step}: nothing within {timeout:?}")]
    Timeout {
        step: &'static str,
        timeout: Duration,
    },
    #[error("estimates socket {addr}: {source}")]
    Estimates {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("autopilot {0:?} is not one skyrelay flies (ArduPilot or PX4 only)")]
    Autopilot(mavlink::dialects::common::MavAutopilot),
    /// The plan is beyond the vehicle's own limits or fence (names the parameters).
    #[error("vehicle limits: {0}")]
    Limits(String),
    /// The mission's S is too far from the vehicle's home (`site.max_home_distance_m`).
    #[error("geography: {0}")]
    Home(String),
    #[error("{0} before the flight started: nothing more is commanded")]
    TakenOver(String),
}
