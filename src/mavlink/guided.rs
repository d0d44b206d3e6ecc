//! guided (to be built).
