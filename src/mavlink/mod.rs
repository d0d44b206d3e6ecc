//! MAVLink transport and protocols: connection strings, heartbeats, target discovery, signing
//! (transport), the mission protocol (mission: pure upload/download state machines, their driver,
//! per-autopilot verification), telemetry as typed
//! events (telemetry), and commands and setpoint streaming (guided). Knows nothing of the paper.

pub mod guided;
pub mod home;
pub mod mission;
/// The mission protocol's former name, kept while the daemon moves to [`mission`].
pub use mission as mission_upload;
pub mod params;
pub mod telemetry;
pub mod transport;
