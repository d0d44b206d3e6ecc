//! The daemon: fly the plan, watch telemetry, re-plan on drift and on new link estimates.
//!
//! Parts: [`policy`] (when to re-plan), [`replan`] (the plan clock, tracking error and the
//! re-plan Mission), [`estimates`] (NAMED_VALUE_FLOAT and JSON-line link estimates),
//! [`status`] (status lines and summary). The run loop wires the planner, the mission
//! builder and the MAVLink link; it owns time.

pub mod estimates;
pub mod policy;
pub mod replan;
pub mod run;
pub mod status;
pub mod wiring;

pub use run::{run, DaemonError, RunConfig, RunMode};
