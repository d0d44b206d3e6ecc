//! MAVLink transport and protocols: connection strings, heartbeats, target discovery, signing
//! (transport), the mission upload/download state machines (mission_upload), telemetry as typed
//! events (telemetry), and commands and setpoint streaming (guided). Knows nothing of the paper.

pub mod guided;
pub mod mission_upload;
pub mod telemetry;
pub mod transport;
