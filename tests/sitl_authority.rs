//! Shutdown on the real autopilots (issue 10 item 8; tests/common/sitl.rs): SIGTERM mid-flight,
//! after which the vehicle, seen on the test's own link, ends holding in a hold mode (not
//! descending, not flying on).

mod common;

use common::sitl::*;
use std::time::{Duration, Instant};

fn sigterm_mid_flight(stack: Stack, mode: FlyMode, test: &str) {
    let Some(mut fl) = Flight::start(stack, mode, Start::Arm, &[], test) else {
        return;
    };
    assert!(
        fl.daemon.wait_plan_time(10.0, Duration::from_secs(150)),
        "{test}: never flying\n{}",
        fl.explain()
    );
    let t_sig = Instant::now();
    fl.daemon.signal(SIGTERM);
    let (code, timed_out) = fl.daemon.wait(Duration::from_secs(40));
    let took = t_sig.elapsed().as_secs_f64();
    assert!(
        !timed_out,
        "{test}: no exit 40 s after SIGTERM\n{}",
        fl.explain()
    );
    let summary = fl.daemon.summary().unwrap_or_default();
    println!(
        "SITL-SIGTERM stack={} mode={} phase=flight exit={code:?} exit_after_s={took:.2} \
         outcome={} test={test}",
        stack.name(),
        mode.arg(),
        summary["outcome"]
    );
    assert_eq!(code, Some(0), "{test}: exit code\n{}", fl.explain());
    assert_eq!(summary["outcome"], "signal", "{test}: {summary}");
    // Ends holding: not descending, not flying on, in a hold mode the daemon commanded.
    fl.assert_holding(5.0);
    let m = fl.link.custom_mode().unwrap_or(0);
    assert!(
        m == stack.custom_mode(Mode::Brake) || m == stack.custom_mode(Mode::Loiter),
        "{test}: mode after SIGTERM {}",
        stack.mode_name(m)
    );
}

#[test]
fn sitl_px4_sigterm_mid_flight_holds() {
    sigterm_mid_flight(
        Stack::Px4,
        FlyMode::Guided,
        "sitl_px4_sigterm_mid_flight_holds",
    );
}
