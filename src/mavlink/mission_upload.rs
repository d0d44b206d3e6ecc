//! mission_upload (to be built).
