//! Tests of the test peers themselves: the harness starts and stops them, and the mock
//! autopilot behaves on the wire as documented (speaks only after a peer is heard, answers
//! with its personality's HEARTBEAT, logs what it receives, honours its faults).

// ArduPilot requests items with the deprecated MISSION_REQUEST; the tests must name it.
#![allow(deprecated)]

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

fn item(seq: u16, target: (u8, u8), frame: mav::MavFrame) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(mav::MISSION_ITEM_INT_DATA {
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        x: -353_632_620 + i32::from(seq) * 100,
        y: 1_491_652_370,
        z: 20.0,
        seq,
        command: mav::MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: target.0,
        target_component: target.1,
        frame,
        current: 0,
        autocontinue: 1,
        mission_type: mav::MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

fn count(n: u16) -> MavMessage {
    MavMessage::MISSION_COUNT(mav::MISSION_COUNT_DATA {
        count: n,
        target_system: 1,
        target_component: 1,
        mission_type: mav::MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    })
}

/// Receive until `f` picks a message, or `None` after `timeout`.
async fn recv_until<T>(
    conn: &mavlink::AsyncConnection<MavMessage>,
    timeout: Duration,
    mut f: impl FnMut(&MavMessage) -> Option<T>,
) -> Option<T> {
    let deadline = tokio::time::Instant::now() + timeout;
    while let Ok(Ok((_, m))) = tokio::time::timeout_at(deadline, conn.recv()).await {
        if let Some(v) = f(&m) {
            return Some(v);
        }
    }
    None
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_acks_with_a_crc32_opaque_id_and_streams_it() {
    let mock = Mock::start(&["--personality", "px4", "--duration", "60"]);
    exchange_heartbeat(&mock.url(), Duration::from_secs(15))
        .await
        .expect("mock up");
    let conn = mavlink::connect_async::<MavMessage>(&mock.url())
        .await
        .unwrap();
    let h = gcs_header();
    conn.send(&h, &count(3)).await.unwrap();
    let frame = mav::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    let mut opaque = None;
    for _ in 0..20 {
        let got = recv_until(&conn, Duration::from_secs(2), |m| match m {
            MavMessage::MISSION_REQUEST_INT(r) => Some(Ok(r.seq)),
            MavMessage::MISSION_REQUEST(_) => panic!("PX4 requests with MISSION_REQUEST_INT"),
            MavMessage::MISSION_ACK(a) => Some(Err(a.clone())),
            _ => None,
        })
        .await
        .expect("request or ACK");
        match got {
            Ok(seq) => {
                conn.send(&h, &item(seq, (1, 1), frame)).await.unwrap();
            }
            Err(ack) => {
                assert_eq!(ack.mavtype, mav::MavMissionResult::MAV_MISSION_ACCEPTED);
                opaque = Some(ack.opaque_id);
                break;
            }
        }
    }
    let opaque = opaque.expect("final ACK");
    assert_ne!(opaque, 0, "PX4 gives a CRC32 opaque_id");
    let streamed = recv_until(&conn, Duration::from_secs(3), |m| match m {
        MavMessage::MISSION_CURRENT(c) => Some((c.mission_id, c.total)),
        _ => None,
    })
    .await
    .expect("MISSION_CURRENT");
    assert_eq!(streamed, (opaque, 3));
    let st = common::wait_until(Duration::from_secs(3), || {
        mock.state().filter(|s| s["uploads_accepted"] == 1)
    })
    .expect("state file shows the accepted upload");
    assert_eq!(st["mission"].as_array().map(|m| m.len()), Some(3));
    assert_eq!(st["opaque_id"], opaque);
    assert_eq!(st["armed"], false);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_requests_with_mission_request_and_nacks_out_of_sequence() {
    let mock = Mock::start(&["--personality", "ardupilot", "--duration", "60"]);
    exchange_heartbeat(&mock.url(), Duration::from_secs(15))
        .await
        .expect("mock up");
    let conn = mavlink::connect_async::<MavMessage>(&mock.url())
        .await
        .unwrap();
    let h = gcs_header();
    conn.send(&h, &count(3)).await.unwrap();
    let first = recv_until(&conn, Duration::from_secs(3), |m| match m {
        MavMessage::MISSION_REQUEST(r) => Some(r.seq),
        MavMessage::MISSION_REQUEST_INT(_) => panic!("ArduPilot requests with MISSION_REQUEST"),
        _ => None,
    })
    .await;
    assert_eq!(first, Some(0));
    let frame = mav::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    conn.send(&h, &item(2, (1, 1), frame)).await.unwrap();
    let nack = recv_until(&conn, Duration::from_secs(3), |m| match m {
        MavMessage::MISSION_ACK(a) => Some(a.mavtype),
        _ => None,
    })
    .await;
    assert_eq!(
        nack,
        Some(mav::MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)
    );
    // the upload goes on: the awaited item is still stored
    conn.send(&h, &item(0, (1, 1), frame)).await.unwrap();
    let next = recv_until(&conn, Duration::from_secs(3), |m| match m {
        MavMessage::MISSION_REQUEST(r) if r.seq != 0 => Some(r.seq),
        _ => None,
    })
    .await;
    assert_eq!(next, Some(1));
}
