//! skyrelay: throughput-optimal trajectories for a buffered, full-duplex decode-and-forward
//! FSO/RF UAV relay (Lee, Park, Ko, Alouini), flown through MAVLink.
//!
//! The modules follow the data's path: [`config`] (the mission file) → [`link`] (FSO and RF
//! rate models) → [`plan`] (successive convex approximation over Clarabel, baselines, exact
//! scoring) → [`trajectory`] (the Plan and its continuous-time sampling) → [`mission`]
//! (geodesy, MAVLink waypoints and setpoints, dry-run exports) → [`mavlink`] (transport,
//! mission protocol, telemetry) → [`daemon`] (the run loop that wires them). The physics knows
//! nothing of MAVLink, the protocol code nothing of the paper.

pub mod autopilot;
pub mod config;
pub mod daemon;
pub mod link;
pub mod mavlink;
pub mod mission;
pub mod ops;
pub mod plan;
pub mod record;
pub mod trajectory;
