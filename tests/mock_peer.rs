//! Tests of the test peers themselves: the harness starts and stops them, and the mock
//! autopilot behaves on the wire as documented (speaks only after a peer is heard, answers
//! with its personality's HEARTBEAT, logs what it receives, honours its faults).

mod common;

use std::time::Duration;

use common::{MavsdkVehicle, Mock};
use mavlink::dialects::common::{self as mav, MavMessage};
use mavlink::{AsyncMavConnection, MavHeader};

fn gcs_header() -> MavHeader {
    MavHeader {
        system_id: 245,
        component_id: 191,
        sequence: 0,
    }
}

fn heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mav::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: mav::MavModeFlag::empty(),
        system_status: mav::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Send HEARTBEATs to `url` until a HEARTBEAT comes back (or `timeout`); return it with its header.
async fn exchange_heartbeat(
    url: &str,
    timeout: Duration,
) -> Option<(MavHeader, mav::HEARTBEAT_DATA)> {
    let conn = mavlink::connect_async::<MavMessage>(url).await.ok()?;
    let deadline = tokio::time::Instant::now() + timeout;
    while tokio::time::Instant::now() < deadline {
        conn.send(&gcs_header(), &heartbeat()).await.ok()?;
        let until = tokio::time::Instant::now() + Duration::from_millis(500);
        while let Ok(Ok((h, m))) = tokio::time::timeout_at(until, conn.recv()).await {
            if let MavMessage::HEARTBEAT(hb) = m {
                return Some((h, hb));
            }
        }
    }
    None
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_answers_a_heartbeat_and_logs_ours() {
    let mock = Mock::start(&[
        "--personality",
        "ardupilot",
        "--sysid",
        "7",
        "--duration",
        "60",
    ]);
    let (h, hb) = exchange_heartbeat(&mock.url(), Duration::from_secs(15))
        .await
        .unwrap_or_else(|| panic!("no HEARTBEAT from the mock; stderr:\n{}", mock.stderr()));
    assert_eq!(h.system_id, 7);
    assert_eq!(h.component_id, 1);
    assert_eq!(hb.autopilot, mav::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
    assert_eq!(hb.mavtype, mav::MavType::MAV_TYPE_QUADROTOR);
    assert_eq!(hb.custom_mode, 0, "ArduCopter boots in STABILIZE");
    assert!(!hb
        .base_mode
        .contains(mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
    let logged = common::wait_until(Duration::from_secs(5), || {
        let hbs = mock.messages_of_type("HEARTBEAT");
        (!hbs.is_empty()).then_some(hbs)
    })
    .expect("our HEARTBEAT in the mock's log");
    assert_eq!(logged[0]["src_system"], 245);
    assert_eq!(logged[0]["src_component"], 191);
    assert_eq!(logged[0]["mavtype"], 18, "MAV_TYPE_ONBOARD_CONTROLLER");
    assert!(logged[0]["t"].as_f64().unwrap() > 1.6e9);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_identifies_as_px4() {
    let mock = Mock::start(&["--personality", "px4", "--duration", "60"]);
    let (_, hb) = exchange_heartbeat(&mock.url(), Duration::from_secs(15))
        .await
        .unwrap_or_else(|| panic!("no HEARTBEAT from the mock; stderr:\n{}", mock.stderr()));
    assert_eq!(hb.autopilot, mav::MavAutopilot::MAV_AUTOPILOT_PX4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_mock_sends_nothing() {
    // --silence-after 0: the mock hears us (and logs it) but never answers.
    let mock = Mock::start(&["--silence-after", "0", "--duration", "60"]);
    let got = exchange_heartbeat(&mock.url(), Duration::from_secs(3)).await;
    assert!(got.is_none(), "a silenced mock answered");
    assert!(
        !mock.messages_of_type("HEARTBEAT").is_empty(),
        "the mock should still log what it receives"
    );
}

#[test]
fn mock_is_killed_on_drop_and_bounded_by_duration() {
    let mut mock = Mock::start(&["--duration", "1"]);
    let exited = common::wait_until(Duration::from_secs(20), || mock.exited());
    assert!(exited.is_some(), "the mock did not exit after --duration");
    let mock = Mock::start(&["--duration", "60"]);
    let port = mock.port();
    drop(mock);
    // once killed, its port can be bound again
    let again = common::wait_until(Duration::from_secs(5), || {
        std::net::UdpSocket::bind(("127.0.0.1", port)).ok()
    });
    assert!(again.is_some(), "port {port} still held after drop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mavsdk_vehicle_starts_and_answers_a_heartbeat() {
    let v = MavsdkVehicle::start(&["--duration", "60"]);
    let (h, hb) = exchange_heartbeat(&v.url(), Duration::from_secs(20))
        .await
        .unwrap_or_else(|| {
            panic!(
                "no HEARTBEAT from the MAVSDK vehicle; stderr:\n{}",
                v.stderr()
            )
        });
    assert_eq!(h.system_id, 1);
    assert_eq!(h.component_id, 1);
    assert_ne!(hb.mavtype, mav::MavType::MAV_TYPE_GCS);
    assert!(v.missions().is_empty());
}
