//! telemetry (to be built).
