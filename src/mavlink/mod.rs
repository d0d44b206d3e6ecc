//! MAVLink transport and protocols: connection strings, heartbeats, target discovery, signing
//! (transport), the autopilot's boot clock seen over the link (boot_clock), the mission protocol (mission: pure upload/download state machines, their driver,
//! per-autopilot verification), telemetry as typed
//! events (telemetry), and commands and setpoint streaming (guided). Knows nothing of the paper.

pub mod boot_clock;
pub mod guided;
pub mod home;
pub mod mission;
pub mod params;
pub mod telemetry;
pub mod transport;
