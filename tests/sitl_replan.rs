//! Re-plans on the real PX4 (tests/common/sitl.rs), judged from the test's own telemetry:
//! a drift re-plan (the test lowers PX4's MPC_XY_VEL_MAX mid-flight on its link, so the vehicle
//! falls behind the 10 m/s plan: SIH has no wind in 1.14, this is the forced offset) and a
//! link-estimate re-plan (fog: FSO_VIS 0.8 -> 0.2 km, as a UDP JSON line on --estimates and as a
//! NAMED_VALUE_FLOAT from the vehicle's system), after which the vehicle flies closer to S.

mod common;

use common::sitl::*;
use mavlink::dialects::common::{MavMessage, NAMED_VALUE_FLOAT_DATA};
use serde_json::Value;
use std::time::{Duration, Instant};

/// drift_m and drift_hold_s of tests/data/daemon-short.toml.
const DRIFT_M: f64 = 25.0;
const DRIFT_HOLD_S: f64 = 3.0;

fn replans_with(summary: &Value, what: &str) -> Vec<Value> {
    summary["replans"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|r| r["reason"].as_str().unwrap_or("").contains(what))
                .cloned()
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn sitl_px4_drift_replan() {
    let test = "sitl_px4_drift_replan";
    let Some(mut fl) = Flight::start(Stack::Px4, FlyMode::Guided, Start::Arm, &[], test) else {
        return;
    };
    assert!(
        fl.daemon.wait_plan_time(5.0, Duration::from_secs(150)),
        "{test}: never flying\n{}",
        fl.explain()
    );
    assert!(
        fl.link.set_param("MPC_XY_VEL_MAX", 4.0),
        "{test}: PARAM_SET MPC_XY_VEL_MAX not echoed"
    );
    let (code, _) = fl.finish();
    let summary = fl.daemon.summary().unwrap_or_default();
    let drift = replans_with(&summary, "drift");
    assert!(
        !drift.is_empty(),
        "{test}: no drift re-plan: {summary}\n{}",
        fl.explain()
    );
    let at = drift[0]["triggered_s"]
        .as_f64()
        .or(drift[0]["at_s"].as_f64())
        .unwrap();
    // From the test's telemetry: when the vehicle first went beyond drift_m from the plan
    // and stayed there up to the trigger.
    let epoch = fl.daemon.plan_epoch().expect("plan epoch");
    let mut since: Option<f64> = None;
    for (t, p) in fl.link.positions() {
        let Some(pt) = t.checked_duration_since(epoch).map(|d| d.as_secs_f64()) else {
            continue;
        };
        if pt > at {
            break;
        }
        let Some(q) = fl.plan.at(pt) else { continue };
        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        if d > DRIFT_M {
            since.get_or_insert(pt);
        } else {
            since = None;
        }
    }
    println!(
        "SITL-DRIFT stack=px4 triggered_s={at:.2} beyond_drift_since_s={since:?} daemon_drift_since_s={} \
         exit={code:?} outcome={} test={test}",
        drift[0]["drift_since_s"], summary["outcome"]
    );
    let since = since.unwrap_or_else(|| {
        panic!("{test}: the vehicle was never {DRIFT_M} m off the plan before the re-plan at {at:.1} s")
    });
    let lag = at - since;
    assert!(
        (DRIFT_HOLD_S - 1.0..=DRIFT_HOLD_S + 2.0).contains(&lag),
        "{test}: re-plan {lag:.2} s after the vehicle went beyond {DRIFT_M} m (hold {DRIFT_HOLD_S} s)"
    );
    assert!(
        matches!(summary["outcome"].as_str(), Some("horizon_end")),
        "{test}: {summary}"
    );
}

/// The fog re-plan; `inject` sends the estimate at plan time 8 s.
fn fog_replan(test: &str, extra: &[&str], inject: impl FnOnce(&Flight)) {
    let Some(mut fl) = Flight::start(Stack::Px4, FlyMode::Guided, Start::Arm, extra, test) else {
        return;
    };
    assert!(
        fl.daemon.wait_plan_time(8.0, Duration::from_secs(150)),
        "{test}: never flying\n{}",
        fl.explain()
    );
    let t_sent = Instant::now();
    let sent_s = fl.daemon.plan_time().unwrap();
    inject(&fl);
    let (code, _) = fl.finish();
    let summary = fl.daemon.summary().unwrap_or_default();
    let fog = replans_with(&summary, "visibility");
    assert!(
        !fog.is_empty(),
        "{test}: no visibility re-plan: {summary}\n{}",
        fl.explain()
    );
    let at = fog[0]["at_s"].as_f64().unwrap();
    // The vehicle, from the test's telemetry, flies closer to S than the first plan would
    // have over the rest of the flight (from 8 s after the re-plan to the end).
    let epoch = fl.daemon.plan_epoch().expect("plan epoch");
    let (mut dv, mut dp, mut n) = (0.0, 0.0, 0);
    for (t, p) in fl.link.positions() {
        if t < t_sent {
            continue;
        }
        let pt = t.duration_since(epoch).as_secs_f64();
        if pt < at + 8.0 {
            continue;
        }
        let Some(q) = fl.plan.at(pt) else { continue };
        dv += p[0].hypot(p[1]);
        dp += q[0].hypot(q[1]);
        n += 1;
    }
    assert!(n > 50, "{test}: {n} positions after the re-plan");
    let (dv, dp) = (dv / n as f64, dp / n as f64);
    println!(
        "SITL-FOG stack=px4 sent_s={sent_s:.2} replan_at_s={at:.2} vehicle_mean_dist_from_S_m={dv:.1} \
         first_plan_mean_dist_m={dp:.1} exit={code:?} outcome={} test={test}",
        summary["outcome"]
    );
    assert!(
        at - sent_s < 5.0,
        "{test}: re-plan at {at:.1} s for an estimate sent at {sent_s:.1} s"
    );
    assert!(
        dv < dp - 5.0,
        "{test}: after the fog re-plan the vehicle is {dv:.1} m from S on average, the first plan {dp:.1} m"
    );
    assert_eq!(code, Some(0), "{test}\n{}", fl.explain());
}

#[test]
fn sitl_px4_fog_replan_from_udp_json() {
    let port = common::free_udp_port();
    let est = format!("udp:127.0.0.1:{port}");
    fog_replan(
        "sitl_px4_fog_replan_from_udp_json",
        &["--estimates", &est],
        |_| {
            let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            s.send_to(b"{\"FSO_VIS\": 0.2}\n", ("127.0.0.1", port))
                .unwrap();
        },
    );
}

/// NAMED_VALUE_FLOAT "FSO_VIS" from component 191 of the vehicle's system (an onboard sensor
/// process), injected by the relay into the daemon's link next to the vehicle's own traffic.
#[test]
fn sitl_px4_fog_replan_from_named_value_float() {
    fog_replan("sitl_px4_fog_replan_from_named_value_float", &[], |fl| {
        let msg = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: 0,
            value: 0.2,
            name: "FSO_VIS".into(),
        });
        for _ in 0..3 {
            fl.relay.inject_to_daemon(fl.link.target.0, 191, &msg);
            std::thread::sleep(Duration::from_millis(200));
        }
    });
}
