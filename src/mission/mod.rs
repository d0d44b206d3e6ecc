//! From plan to flyable mission: geodesy, time-stamped MAVLink waypoints, setpoint streams,
//! and the dry-run exports. Knows the Plan, not the paper's physics, and no sockets.

pub mod export;
pub mod geo;
pub mod home_check;
pub mod legs;
pub mod limits;
pub mod paramfile;
pub(crate) mod plot;
pub mod setpoints;
pub mod synthetic;
pub mod waypoints;
pub mod wpl;
