//! `skyrelay run` flying the real autopilots (ArduCopter 4.5.7, PX4 1.14 SIH; see
//! tests/common/sitl.rs), each flight judged from the test's own second telemetry link, not
//! from the daemon's view of itself: the vehicle's positions against the daemon's first plan
//! (the dry run of the same mission), its mode and armed state, and how it ends.
//!
//! Every flight prints one greppable line:
//! `SITL-TRACKING stack=… mode=… start=… mean_m=… max_m=… samples=… goal_mean_m=… goal_max_m=…`.
//! The tracking goals of issue 9 (guided ≤ 1 m mean / 3 m max, mission ≤ 5 m / 15 m) are
//! printed beside the figure; what is asserted is a safety bound (the vehicle follows the plan
//! at all, ends holding at height), so a flight that is flown but not yet tracked to the goal
//! still tells its figure.

mod common;

use common::sitl::*;

#[test]
fn sitl_px4_guided_arm() {
    matrix_flight(
        Stack::Px4,
        FlyMode::Guided,
        Start::Arm,
        "sitl_px4_guided_arm",
    );
}

#[test]
fn sitl_px4_guided_pilot() {
    matrix_flight(
        Stack::Px4,
        FlyMode::Guided,
        Start::Pilot,
        "sitl_px4_guided_pilot",
    );
}
