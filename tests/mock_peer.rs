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

// ---------------------------------------------------------------------------------------------
// Behaviours checked against the real autopilots (ArduCopter 4.5.7 and PX4 1.14 SITL in
// ../shared/sitl; sitl/README.md lists how). Each test fails against the mock as it was before.

/// A ground station on its own link to a mock: send, wait for messages, command, upload.
struct Gcs {
    conn: std::sync::Arc<mavlink::AsyncConnection<MavMessage>>,
    target: (u8, u8),
    /// A ground station's 1 Hz HEARTBEAT (MAV_TYPE_GCS: PX4 sends its STATUSTEXTs only to a
    /// link where one is heard).
    beat: tokio::task::JoinHandle<()>,
}

impl Drop for Gcs {
    fn drop(&mut self) {
        self.beat.abort();
    }
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
        mavtype: mav::MavType::MAV_TYPE_GCS,
        ..match heartbeat() {
            MavMessage::HEARTBEAT(h) => h,
            _ => unreachable!(),
        }
    })
}

/// ArduCopter's custom modes and PX4's main/sub modes used below.
const AP_AUTO: f32 = 3.0;
const PX4_AUTO_LOITER: u32 = (4 << 16) | (3 << 24);

/// Local NED metres from the mock's default home to MISSION_ITEM_INT lat/lon (1e-7 deg).
fn latlon_e7(north_m: f64, east_m: f64) -> (i32, i32) {
    let (lat0, lon0) = (-35.363262f64, 149.165237f64);
    let lat = lat0 + north_m / 111_319.5;
    let lon = lon0 + east_m / (111_319.5 * lat0.to_radians().cos());
    ((lat * 1e7).round() as i32, (lon * 1e7).round() as i32)
}

fn mission_item(
    seq: u16,
    command: mav::MavCmd,
    frame: mav::MavFrame,
    p: [f32; 4],
    ne: (f64, f64),
    z: f32,
) -> MavMessage {
    let (x, y) = if ne == (0.0, 0.0) {
        (0, 0)
    } else {
        latlon_e7(ne.0, ne.1)
    };
    MavMessage::MISSION_ITEM_INT(mav::MISSION_ITEM_INT_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        x,
        y,
        z,
        seq,
        command,
        target_system: 1,
        target_component: 1,
        frame,
        current: 0,
        autocontinue: 1,
        mission_type: mav::MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

/// A short mission: [ArduPilot's home,] NAV_TAKEOFF to `alt`, waypoints at `wps` (north, east
/// m) with a DO_CHANGE_SPEED (frame MAV_FRAME_MISSION, 4 m/s) after the first.
fn short_mission(ardupilot: bool, alt: f32, wps: &[(f64, f64)]) -> Vec<MavMessage> {
    use mav::MavCmd::*;
    let rel = mav::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    let mut v = Vec::new();
    if ardupilot {
        v.push((
            MAV_CMD_NAV_WAYPOINT,
            mav::MavFrame::MAV_FRAME_GLOBAL,
            [0.0; 4],
            (0.0, 0.0),
            584.0,
        ));
    }
    v.push((MAV_CMD_NAV_TAKEOFF, rel, [0.0; 4], (0.0, 0.0), alt));
    for (i, &ne) in wps.iter().enumerate() {
        v.push((MAV_CMD_NAV_WAYPOINT, rel, [0.0; 4], ne, alt));
        if i == 0 {
            let mission = mav::MavFrame::MAV_FRAME_MISSION;
            v.push((
                MAV_CMD_DO_CHANGE_SPEED,
                mission,
                [1.0, 4.0, -1.0, 0.0],
                (0.0, 0.0),
                0.0,
            ));
        }
    }
    v.into_iter()
        .enumerate()
        .map(|(i, (c, f, p, ne, z))| mission_item(i as u16, c, f, p, ne, z))
        .collect()
}

impl Gcs {
    async fn connect(mock: &Mock) -> Gcs {
        exchange_heartbeat(&mock.url(), Duration::from_secs(15))
            .await
            .unwrap_or_else(|| panic!("no HEARTBEAT from the mock; stderr:\n{}", mock.stderr()));
        let conn = std::sync::Arc::new(
            mavlink::connect_async::<MavMessage>(&mock.url())
                .await
                .unwrap(),
        );
        let link = conn.clone();
        let beat = tokio::spawn(async move {
            loop {
                let _ = link.send(&gcs_header(), &gcs_heartbeat()).await;
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        });
        let g = Gcs {
            conn,
            target: (1, 1),
            beat,
        };
        g.send(heartbeat()).await; // the mock now streams to this link
        g
    }

    async fn send(&self, m: MavMessage) {
        self.conn.send(&gcs_header(), &m).await.unwrap();
    }

    /// MISSION_SET_CURRENT `seq` (the message, not the command).
    async fn set_current(&self, seq: u16) {
        self.send(MavMessage::MISSION_SET_CURRENT(
            mav::MISSION_SET_CURRENT_DATA {
                seq,
                target_system: self.target.0,
                target_component: self.target.1,
            },
        ))
        .await;
    }

    async fn until<T>(
        &self,
        timeout: Duration,
        f: impl FnMut(&MavMessage) -> Option<T>,
    ) -> Option<T> {
        recv_until(&self.conn, timeout, f).await
    }

    /// COMMAND_LONG; its result and the STATUSTEXTs that came before its COMMAND_ACK.
    async fn command_and_texts(
        &self,
        command: mav::MavCmd,
        p: [f32; 7],
    ) -> (Option<mav::MavResult>, Vec<String>) {
        self.send(MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: self.target.0,
            target_component: self.target.1,
            confirmation: 0,
        }))
        .await;
        let mut texts = Vec::new();
        let result = self
            .until(Duration::from_secs(3), |m| match m {
                MavMessage::STATUSTEXT(s) => {
                    texts.push(text_of(s));
                    None
                }
                MavMessage::COMMAND_ACK(a) if a.command == command => Some(a.result),
                _ => None,
            })
            .await;
        (result, texts)
    }

    async fn command(&self, command: mav::MavCmd, p: [f32; 7]) -> Option<mav::MavResult> {
        self.command_and_texts(command, p).await.0
    }

    async fn set_mode(&self, custom: f32, sub: f32) -> Option<mav::MavResult> {
        self.command(
            mav::MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, custom, sub, 0.0, 0.0, 0.0, 0.0],
        )
        .await
    }

    async fn arm(&self) -> Option<mav::MavResult> {
        self.command(
            mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await
    }

    /// Uploads `items` answering each request; the kinds of request seen (true = _INT) and the
    /// final MISSION_ACK. Every item is sent as MISSION_ITEM_INT.
    async fn upload(&self, items: &[MavMessage]) -> (Vec<bool>, Option<mav::MISSION_ACK_DATA>) {
        self.send(count(items.len() as u16)).await;
        let mut kinds = Vec::new();
        for _ in 0..(3 * items.len() + 10) {
            let got = self
                .until(Duration::from_secs(3), |m| match m {
                    MavMessage::MISSION_REQUEST_INT(r) => Some(Ok((true, r.seq))),
                    MavMessage::MISSION_REQUEST(r) => Some(Ok((false, r.seq))),
                    MavMessage::MISSION_ACK(a) => Some(Err(a.clone())),
                    _ => None,
                })
                .await;
            match got {
                Some(Ok((int, seq))) => {
                    kinds.push(int);
                    self.send(items[usize::from(seq)].clone()).await;
                }
                Some(Err(ack)) => return (kinds, Some(ack)),
                None => break,
            }
        }
        (kinds, None)
    }

    async fn upload_ok(&self, items: &[MavMessage]) -> Vec<bool> {
        let (kinds, ack) = self.upload(items).await;
        let ack = ack.expect("a final MISSION_ACK");
        assert_eq!(ack.mavtype, mav::MavMissionResult::MAV_MISSION_ACCEPTED);
        kinds
    }

    /// Waits up to `timeout` for a HEARTBEAT whose armed flag is `armed`.
    async fn wait_armed(&self, armed: bool, timeout: Duration) -> bool {
        self.until(timeout, |m| match m {
            MavMessage::HEARTBEAT(h)
                if h.base_mode
                    .contains(mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
                    == armed =>
            {
                Some(())
            }
            _ => None,
        })
        .await
        .is_some()
    }

    async fn mission_current(&self) -> mav::MISSION_CURRENT_DATA {
        self.until(Duration::from_secs(3), |m| match m {
            MavMessage::MISSION_CURRENT(c) => Some(c.clone()),
            _ => None,
        })
        .await
        .expect("MISSION_CURRENT")
    }
}

fn text_of(s: &mav::STATUSTEXT_DATA) -> String {
    let end = s.text.iter().position(|&b| b == 0).unwrap_or(s.text.len());
    String::from_utf8_lossy(&s.text[..end]).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_requests_items_in_the_kind_it_last_received() {
    // PX4 1.14 SITL: MISSION_REQUEST for item 0, MISSION_REQUEST_INT once a MISSION_ITEM_INT
    // came (also for the next upload); ACK and MISSION_CURRENT carry no opaque_id / total.
    let mock = Mock::start(&["--personality", "px4", "--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let items = short_mission(false, 5.0, &[(10.0, 0.0)]);
    let (kinds, ack) = g.upload(&items).await;
    let ack = ack.expect("final ACK");
    assert_eq!(ack.mavtype, mav::MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!(kinds, vec![false, true, true], "REQUEST, then REQUEST_INT");
    assert_eq!(ack.opaque_id, 0, "PX4 1.14 sends no opaque_id");
    let kinds = g.upload_ok(&items).await;
    assert_eq!(kinds, vec![true, true, true]);
    let c = g.mission_current().await;
    assert_eq!(
        (c.seq, c.total, c.mission_id),
        (0, 0, 0),
        "PX4 1.14 fills only seq"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_with_px4_opaque_id_acks_with_a_crc32_and_streams_it() {
    let mock = Mock::start(&[
        "--personality",
        "px4",
        "--px4-opaque-id",
        "--duration",
        "60",
    ]);
    let g = Gcs::connect(&mock).await;
    let items = short_mission(false, 5.0, &[(10.0, 0.0)]);
    let (_, ack) = g.upload(&items).await;
    let ack = ack.expect("final ACK");
    assert_eq!(ack.mavtype, mav::MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_ne!(ack.opaque_id, 0, "a CRC32 opaque_id");
    let c = g.mission_current().await;
    assert_eq!((c.mission_id, c.total), (ack.opaque_id, 3));
    let st = common::wait_until(Duration::from_secs(3), || {
        mock.state().filter(|s| s["uploads_accepted"] == 1)
    })
    .expect("state file shows the accepted upload");
    assert_eq!(st["mission"].as_array().map(|m| m.len()), Some(3));
    assert_eq!(st["opaque_id"], ack.opaque_id);
    assert_eq!(st["armed"], false);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_boots_in_hold_and_refuses_what_px4_1_14_refuses() {
    let mock = Mock::start(&["--personality", "px4", "--duration", "60"]);
    let (_, hb) = exchange_heartbeat(&mock.url(), Duration::from_secs(15))
        .await
        .expect("mock up");
    assert_eq!(hb.custom_mode, PX4_AUTO_LOITER, "PX4 boots in AUTO.LOITER");
    let g = Gcs::connect(&mock).await;
    let interval = |id: f32| {
        g.command(
            mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [id, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    };
    use mav::MavResult::*;
    assert_eq!(interval(0.0).await, Some(MAV_RESULT_FAILED), "HEARTBEAT");
    assert_eq!(
        interval(42.0).await,
        Some(MAV_RESULT_FAILED),
        "MISSION_CURRENT"
    );
    assert_eq!(
        interval(33.0).await,
        Some(MAV_RESULT_ACCEPTED),
        "GLOBAL_POSITION_INT"
    );
    g.upload_ok(&short_mission(false, 5.0, &[(10.0, 0.0)]))
        .await;
    let r = g
        .command(
            mav::MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(
        r,
        Some(MAV_RESULT_UNSUPPORTED),
        "1.14 has only MISSION_SET_CURRENT"
    );
    g.set_current(1).await;
    let seq = g
        .until(Duration::from_secs(3), |m| match m {
            MavMessage::MISSION_CURRENT(c) if c.seq != 0 => Some(c.seq),
            _ => None,
        })
        .await;
    assert_eq!(seq, Some(1));
}

/// Seconds from each COMMAND_ACK of six commanded mode changes, each sent 0.3 s after a
/// HEARTBEAT, to the first HEARTBEAT in the new mode. `Gcs::command` reads up to the ACK, so
/// a HEARTBEAT sent before its ACK is missed and the next one counts.
async fn mode_shown_after_ack_s(g: &Gcs, modes: [(f32, f32, u32); 2]) -> Vec<f64> {
    let mut out = Vec::new();
    for i in 0..6 {
        let (custom, sub, want) = modes[i % 2];
        g.until(Duration::from_secs(3), |m| {
            matches!(m, MavMessage::HEARTBEAT(_)).then_some(())
        })
        .await
        .expect("a HEARTBEAT");
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(
            g.set_mode(custom, sub).await,
            Some(mav::MavResult::MAV_RESULT_ACCEPTED),
            "mode {custom}/{sub}"
        );
        let acked = std::time::Instant::now();
        g.until(Duration::from_secs(3), |m| match m {
            MavMessage::HEARTBEAT(h) if h.custom_mode == want => Some(()),
            _ => None,
        })
        .await
        .unwrap_or_else(|| panic!("no HEARTBEAT in mode {want:#x}"));
        out.push(acked.elapsed().as_secs_f64());
    }
    out
}

/// As measured on the SITL builds (session 22): ArduCopter 4.5.7 sends a HEARTBEAT on all its
/// links within a few ms of every mode change, after the COMMAND_ACK (12 switches, 0.7–6.2 ms;
/// another link saw them 0.6–6.4 ms after the command), so a pilot's takeover reaches the
/// daemon at once; PX4 1.14 shows a new mode only in its next 1 Hz HEARTBEAT (0.20–0.91 s).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_announces_a_mode_change_at_once_and_px4_at_its_next_heartbeat() {
    let ap = Mock::start(&["--personality", "ardupilot", "--duration", "60"]);
    let px4 = Mock::start(&["--personality", "px4", "--duration", "60"]);
    let (ga, gp) = (Gcs::connect(&ap).await, Gcs::connect(&px4).await);
    // ArduCopter STABILIZE ↔ ALT_HOLD; PX4 POSCTL ↔ AUTO.LOITER.
    let (a, p) = tokio::join!(
        mode_shown_after_ack_s(&ga, [(2.0, 0.0, 2), (0.0, 0.0, 0)]),
        mode_shown_after_ack_s(&gp, [(3.0, 0.0, 3 << 16), (4.0, 3.0, PX4_AUTO_LOITER)]),
    );
    eprintln!("mode shown after the ACK: ArduPilot {a:.3?} s, PX4 {p:.3?} s");
    assert!(a.iter().all(|&s| s < 0.15), "ArduPilot: {a:?}");
    // The switch went 0.3 s after a HEARTBEAT: PX4's next one is ≈ 0.7 s later.
    assert!(p.iter().all(|&s| s > 0.3), "PX4: {p:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_disarms_a_vehicle_armed_and_not_flown() {
    // COM_DISARM_PRFLT: the SITL disarmed 11 s after arming in Hold.
    let mock = Mock::start(&["--personality", "px4", "--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    assert_eq!(g.arm().await, Some(mav::MavResult::MAV_RESULT_ACCEPTED));
    let armed_at = std::time::Instant::now();
    assert!(g.wait_armed(true, Duration::from_secs(3)).await);
    assert!(
        g.wait_armed(false, Duration::from_secs(15)).await,
        "still armed 15 s after arming"
    );
    let after = armed_at.elapsed().as_secs_f64();
    assert!((9.0..13.0).contains(&after), "disarmed after {after:.1} s");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_repeats_item_reached_and_keeps_the_current_item_on_upload() {
    let mock = Mock::start(&["--personality", "px4", "--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let items = short_mission(false, 3.0, &[(30.0, 0.0), (30.0, 30.0)]);
    g.upload_ok(&items).await;
    assert_eq!(
        g.set_mode(4.0, 4.0).await,
        Some(mav::MavResult::MAV_RESULT_ACCEPTED)
    );
    assert_eq!(g.arm().await, Some(mav::MavResult::MAV_RESULT_ACCEPTED));
    // the takeoff (seq 0) is reported about ten times, 0.1 s apart
    let mut copies = 0;
    let past = g
        .until(Duration::from_secs(20), |m| match m {
            MavMessage::MISSION_ITEM_REACHED(r) if r.seq == 0 => {
                copies += 1;
                None
            }
            MavMessage::MISSION_CURRENT(c) if c.seq >= 1 && copies > 0 => {
                // let the repeats come in before stopping
                (copies >= 10).then_some(c.seq)
            }
            _ => None,
        })
        .await;
    assert!(
        past.is_some(),
        "MISSION_ITEM_REACHED(0) came {copies} times"
    );
    assert!(copies >= 10, "MISSION_ITEM_REACHED(0) came {copies} times");
    // the same mission again while flying item 1: PX4 keeps its current item
    g.upload_ok(&items).await;
    for _ in 0..3 {
        let c = g.mission_current().await;
        assert!(c.seq >= 1, "the upload reset the current item to {}", c.seq);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_can_refuse_uploads_just_after_boot() {
    // ArduCopter SITL answered MISSION_COUNT with NO_SPACE ("Only 0 items are supported") for
    // its first ~2 s; the mock does it with --boot-no-space-s.
    let mock = Mock::start(&["--boot-no-space-s", "3", "--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let items = short_mission(true, 5.0, &[(10.0, 0.0)]);
    let (kinds, ack) = g.upload(&items).await;
    assert!(kinds.is_empty());
    assert_eq!(
        ack.map(|a| a.mavtype),
        Some(mav::MavMissionResult::MAV_MISSION_NO_SPACE)
    );
    let text = g
        .until(Duration::from_secs(3), |m| match m {
            MavMessage::STATUSTEXT(s) => Some(text_of(s)),
            _ => None,
        })
        .await;
    assert_eq!(text.as_deref(), Some("Only 0 items are supported"));
    tokio::time::sleep(Duration::from_secs(3)).await;
    g.upload_ok(&items).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_reports_states_and_refusals_like_arducopter() {
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let c = g.mission_current().await;
    assert_eq!(c.mission_mode, 0, "ArduCopter: 0 outside AUTO");
    g.upload_ok(&short_mission(true, 5.0, &[(10.0, 0.0)])).await;
    assert_eq!(
        g.set_mode(AP_AUTO, 0.0).await,
        Some(mav::MavResult::MAV_RESULT_ACCEPTED)
    );
    let c = g
        .until(Duration::from_secs(3), |m| match m {
            MavMessage::MISSION_CURRENT(c) if c.mission_mode == 1 => Some(c.clone()),
            _ => None,
        })
        .await
        .expect("MISSION_CURRENT in AUTO");
    assert_eq!(
        c.mission_state,
        mav::MissionState::MISSION_STATE_ACTIVE,
        "ArduCopter: ACTIVE in AUTO, disarmed"
    );
    let (result, texts) = g
        .command_and_texts(
            mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(result, Some(mav::MavResult::MAV_RESULT_FAILED));
    assert_eq!(texts, vec!["Arm: AUTO mode not armable".to_string()]);
}

const AP_GUIDED: f32 = 4.0;

impl Gcs {
    async fn takeoff(&self, alt: f32) -> Option<mav::MavResult> {
        self.command(
            mav::MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt],
        )
        .await
    }

    /// The next GLOBAL_POSITION_INT: (north, east, up) m from the default home, (vn, ve) m/s.
    async fn position(&self) -> ([f64; 3], [f64; 2]) {
        self.until(Duration::from_secs(3), |m| match m {
            MavMessage::GLOBAL_POSITION_INT(g) => {
                let n = (f64::from(g.lat) * 1e-7 + 35.363262) * 111_319.5;
                let e = (f64::from(g.lon) * 1e-7 - 149.165237)
                    * 111_319.5
                    * (-35.363262f64).to_radians().cos();
                Some((
                    [n, e, f64::from(g.relative_alt) * 1e-3],
                    [f64::from(g.vx) * 0.01, f64::from(g.vy) * 0.01],
                ))
            }
            _ => None,
        })
        .await
        .expect("GLOBAL_POSITION_INT")
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_reports_the_nav_command_as_current() {
    // ArduCopter SITL: set current to a DO item -> MISSION_CURRENT shows the NAV item after it;
    // the MISSION_SET_CURRENT message is echoed once with the seq asked for.
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    // 0 home, 1 takeoff, 2 wp, 3 DO_CHANGE_SPEED, 4 wp
    g.upload_ok(&short_mission(true, 5.0, &[(10.0, 0.0), (10.0, 10.0)]))
        .await;
    let r = g
        .command(
            mav::MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            [3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await;
    assert_eq!(r, Some(mav::MavResult::MAV_RESULT_ACCEPTED));
    let c = g.mission_current().await;
    assert_eq!(
        c.seq, 4,
        "MISSION_CURRENT names the NAV item after the DO item"
    );
    g.set_current(3).await;
    let echo = g.mission_current().await;
    assert_eq!(echo.seq, 3, "the message is echoed");
    let next = g.mission_current().await;
    assert_eq!(next.seq, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_upload_in_auto_restarts_the_current_command() {
    // ArduCopter SITL, AUTO flying to item 6: an upload moving item 6 elsewhere gave "Auto
    // mission changed, restarted command" once per item and it turned to the new item at once.
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let north = short_mission(true, 5.0, &[(200.0, 0.0)]);
    g.upload_ok(&north).await;
    let ok = Some(mav::MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(g.set_mode(AP_GUIDED, 0.0).await, ok);
    assert_eq!(g.arm().await, ok);
    assert_eq!(g.takeoff(5.0).await, ok);
    let t = std::time::Instant::now();
    while g.position().await.0[2] < 4.6 {
        assert!(t.elapsed() < Duration::from_secs(10), "no takeoff");
    }
    assert_eq!(g.set_mode(AP_AUTO, 0.0).await, ok);
    while g.position().await.1[0] < 2.0 {
        assert!(t.elapsed() < Duration::from_secs(20), "not flying north");
    }
    let east = short_mission(true, 5.0, &[(0.0, 200.0)]);
    g.send(count(east.len() as u16)).await;
    let mut restarts = 0;
    let mut acked = false;
    while !acked {
        let got = g
            .until(Duration::from_secs(3), |m| match m {
                MavMessage::MISSION_REQUEST(r) => Some(Ok(r.seq)),
                MavMessage::MISSION_ACK(a) => Some(Err(a.mavtype)),
                MavMessage::STATUSTEXT(s)
                    if text_of(s) == "Auto mission changed, restarted command" =>
                {
                    restarts += 1;
                    None
                }
                _ => None,
            })
            .await
            .expect("request or ACK");
        match got {
            Ok(seq) => g.send(east[usize::from(seq)].clone()).await,
            Err(r) => {
                assert_eq!(r, mav::MavMissionResult::MAV_MISSION_ACCEPTED);
                acked = true;
            }
        }
    }
    assert!(
        restarts >= east.len() - 1,
        "{restarts} restarts for {} items",
        east.len()
    );
    // it turns to the new item 2 at once (the old mock flew the old leg to its end, 200 m on)
    let t = std::time::Instant::now();
    let mut v = [0.0, 0.0];
    while t.elapsed() < Duration::from_secs(10) && !(v[1] > 3.0 && v[0] < 1.0) {
        v = g.position().await.1;
    }
    assert!(
        v[1] > 3.0 && v[0] < 1.0,
        "still flying the old leg 10 s after the upload: velocity N {:.1} E {:.1}",
        v[0],
        v[1]
    );
}

/// `wps` as [`short_mission`] at 8 m/s (its DO_CHANGE_SPEED), uploaded; GUIDED, armed, a
/// takeoff to 5 m, then AUTO. Returns the items.
async fn fly_at_8_mps(g: &Gcs, wps: &[(f64, f64)]) -> Vec<MavMessage> {
    let mut items = short_mission(true, 5.0, wps);
    items[3] = speed_item(3, 8.0);
    g.upload_ok(&items).await;
    let ok = Some(mav::MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(g.set_mode(AP_GUIDED, 0.0).await, ok);
    assert_eq!(g.arm().await, ok);
    assert_eq!(g.takeoff(5.0).await, ok);
    let t = std::time::Instant::now();
    while g.position().await.0[2] < 4.6 {
        assert!(t.elapsed() < Duration::from_secs(10), "no takeoff");
    }
    assert_eq!(g.set_mode(AP_AUTO, 0.0).await, ok);
    items
}

/// DO_CHANGE_SPEED (ground speed) to `mps` as item `seq`, frame MAV_FRAME_MISSION.
fn speed_item(seq: u16, mps: f32) -> MavMessage {
    mission_item(
        seq,
        mav::MavCmd::MAV_CMD_DO_CHANGE_SPEED,
        mav::MavFrame::MAV_FRAME_MISSION,
        [1.0, mps, -1.0, 0.0],
        (0.0, 0.0),
        0.0,
    )
}

/// ArduCopter 4.5.7 SITL, AUTO at 8 m/s mid-leg: re-uploading the very mission it flies (and,
/// through MISSION_WRITE_PARTIAL_LIST, one identical item far beyond the change detector's
/// window) restarted the leg: "Auto mission changed, restarted command" per item stored, and
/// the speed fell to 2.6 m/s within 3 s (WPNAV starts the leg again from zero speed), 3.6 m/s
/// 5.5 s after. The mock before restarted the command and flew on at 8 m/s.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_identical_upload_in_auto_restarts_the_leg_from_zero_speed() {
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let items = fly_at_8_mps(&g, &[(0.0, 0.0), (400.0, 0.0)]).await;
    let t = std::time::Instant::now();
    while g.position().await.1[0] < 7.8 {
        assert!(t.elapsed() < Duration::from_secs(30), "never at 8 m/s");
    }
    let before = mock.state().expect("state")["restarts_total"]
        .as_u64()
        .unwrap();
    g.upload_ok(&items).await;
    let t = std::time::Instant::now();
    let mut slowest = f64::INFINITY;
    while t.elapsed() < Duration::from_secs(3) {
        let v = g.position().await.1;
        slowest = slowest.min(v[0].hypot(v[1]));
    }
    std::thread::sleep(Duration::from_millis(300));
    let restarts = mock.state().expect("state")["restarts_total"]
        .as_u64()
        .unwrap()
        - before;
    assert!(
        slowest < 4.0,
        "still {slowest:.1} m/s within 3 s of the restart (SITL: 2.6 m/s)"
    );
    assert_eq!(restarts, items.len() as u64, "one restart per item stored");
    // It flies the same leg on, speeding up again.
    let t = std::time::Instant::now();
    let mut v = [0.0, 0.0];
    while t.elapsed() < Duration::from_secs(10) && v[0] < 5.0 {
        v = g.position().await.1;
    }
    assert!(
        v[0] >= 5.0 && v[1].abs() < 1.0,
        "not back on the leg 10 s after the restart: velocity N {:.1} E {:.1}",
        v[0],
        v[1]
    );
}

/// ArduCopter 4.5.7 SITL (`sitl/probe_auto_restarts.py PORT stop`, 2026-12-22): flying NAV
/// item 6 at 8 m/s, an upload of 7 items that leaves a DO_CHANGE_SPEED at seq 6 and no NAV item
/// after it ends with "Auto mission changed but failed to restart command": the vehicle stops
/// (7.8 → 0.2 m/s within 3 s) and holds; MISSION_SET_CURRENT 1 leaves it holding; then
/// MAV_CMD_MISSION_START is ACCEPTED and it flies item 1 (7.2 m/s 5 s later); a second one while
/// running is ACCEPTED and restarts nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_a_failed_restart_ends_the_mission_until_mission_start() {
    use mav::MavCmd::*;
    let mock = Mock::start(&["--duration", "90"]);
    let g = Gcs::connect(&mock).await;
    let wps: Vec<(f64, f64)> = (1..=6).map(|k| (60.0 * k as f64, 0.0)).collect();
    let items = fly_at_8_mps(&g, &wps).await;
    let ok = Some(mav::MavResult::MAV_RESULT_ACCEPTED);
    let t = std::time::Instant::now();
    while g.mission_current().await.seq < 5 || g.position().await.1[0] < 7.0 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "never on item 5 at 7 m/s"
        );
    }
    // 0 home, 1 takeoff, 2 waypoint, 3 DO, 4..: the short mission is home, waypoints at 1 and
    // 3, and DO items at 2 and 4: item 5's index holds no NAV item and none follows.
    let rel = mav::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    let speed = |seq| speed_item(seq, 8.0);
    let short = vec![
        items[0].clone(),
        mission_item(1, MAV_CMD_NAV_WAYPOINT, rel, [0.0; 4], (400.0, 0.0), 5.0),
        speed(2),
        mission_item(3, MAV_CMD_NAV_WAYPOINT, rel, [0.0; 4], (460.0, 0.0), 5.0),
        speed(4),
        speed(5),
    ];
    let (_, ack) = g.upload(&short).await;
    assert_eq!(
        ack.map(|a| a.mavtype),
        Some(mav::MavMissionResult::MAV_MISSION_ACCEPTED)
    );
    let t = std::time::Instant::now();
    let mut slowest = f64::INFINITY;
    while t.elapsed() < Duration::from_secs(5) {
        let v = g.position().await.1;
        slowest = slowest.min(v[0].hypot(v[1]));
    }
    assert!(
        slowest < 0.5,
        "still {slowest:.1} m/s: the mission did not end"
    );
    g.set_current(1).await;
    let t = std::time::Instant::now();
    let mut fastest: f64 = 0.0;
    while t.elapsed() < Duration::from_secs(3) {
        let v = g.position().await.1;
        fastest = fastest.max(v[0].hypot(v[1]));
    }
    assert!(
        fastest < 0.5,
        "{fastest:.1} m/s after a set-current: it resumed"
    );
    assert_eq!(g.command(MAV_CMD_MISSION_START, [0.0; 7]).await, ok);
    let t = std::time::Instant::now();
    let mut v = [0.0, 0.0];
    while t.elapsed() < Duration::from_secs(10) && v[0] < 4.0 {
        v = g.position().await.1;
    }
    assert!(v[0] >= 4.0, "not flying item 1 after MISSION_START: {v:?}");
    let before = mock.state().expect("state")["restarts_total"]
        .as_u64()
        .unwrap();
    assert_eq!(g.command(MAV_CMD_MISSION_START, [0.0; 7]).await, ok);
    std::thread::sleep(Duration::from_millis(300));
    let after = mock.state().expect("state")["restarts_total"]
        .as_u64()
        .unwrap();
    assert_eq!(
        after, before,
        "MISSION_START while running restarted something"
    );
    assert!(
        g.position().await.1[0] > 4.0,
        "slowed by a MISSION_START while running"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_stores_do_items_in_frame_0() {
    // ArduCopter SITL: DO_CHANGE_SPEED sent with MAV_FRAME_MISSION (2) read back with frame 0,
    // the NAV items with the frame sent (3).
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    g.upload_ok(&short_mission(true, 5.0, &[(10.0, 0.0), (10.0, 10.0)]))
        .await;
    let mut frames = Vec::new();
    for seq in [2u16, 3] {
        g.send(MavMessage::MISSION_REQUEST_INT(
            mav::MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
                mission_type: mav::MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        ))
        .await;
        let it = g
            .until(Duration::from_secs(3), |m| match m {
                MavMessage::MISSION_ITEM_INT(i) if i.seq == seq => Some((i.command, i.frame)),
                _ => None,
            })
            .await
            .expect("MISSION_ITEM_INT");
        frames.push(it);
    }
    use mav::MavFrame::*;
    assert_eq!(
        frames,
        vec![
            (
                mav::MavCmd::MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT
            ),
            (mav::MavCmd::MAV_CMD_DO_CHANGE_SPEED, MAV_FRAME_GLOBAL),
        ]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mock_pilot_switches_modes_and_disarms_on_schedule() {
    // --pilot-mode-at / --pilot-disarm-at: a pilot's RC switches, for the daemon's takeover tests.
    let mock = Mock::start(&[
        "--pilot-mode-at",
        "3:5",
        "--pilot-disarm-at",
        "5",
        "--duration",
        "60",
    ]);
    let g = Gcs::connect(&mock).await;
    assert_eq!(g.arm().await, Some(mav::MavResult::MAV_RESULT_ACCEPTED));
    let mode = g
        .until(Duration::from_secs(6), |m| match m {
            MavMessage::HEARTBEAT(h) if h.custom_mode != 0 => Some(h.custom_mode),
            _ => None,
        })
        .await;
    assert_eq!(mode, Some(5), "the pilot's LOITER");
    assert!(
        g.wait_armed(false, Duration::from_secs(6)).await,
        "the pilot's disarm"
    );
    let st = common::wait_until(Duration::from_secs(3), || {
        mock.state()
            .filter(|s| s["pilot_events"].as_array().is_some_and(|e| e.len() == 2))
    })
    .expect("both pilot events in the state file");
    assert_eq!(st["pilot_events"][0]["custom_mode"], 5);
    assert_eq!(st["pilot_events"][1]["event"], "disarm");
    let px4 = Mock::start(&[
        "--personality",
        "px4",
        "--pilot-mode-at",
        "2:4.5",
        "--duration",
        "60",
    ]);
    let g = Gcs::connect(&px4).await;
    let rtl = (4 << 16) | (5 << 24);
    let mode = g
        .until(Duration::from_secs(6), |m| match m {
            MavMessage::HEARTBEAT(h) if h.custom_mode == rtl => Some(()),
            _ => None,
        })
        .await;
    assert!(mode.is_some(), "PX4 mock never showed the pilot's AUTO.RTL");
}

fn position_target(ned: [f32; 3]) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: 0,
        x: ned[0],
        y: ned[1],
        z: ned[2],
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        // position only
        type_mask: mav::PositionTargetTypemask::from_bits_truncate(3576),
        target_system: 1,
        target_component: 1,
        coordinate_frame: mav::MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_auto_on_the_ground_waits_for_mission_start() {
    // ArduCopter SITL: armed in GUIDED, switched to AUTO, it stays on the ground ("Mission: 1
    // Takeoff") until MAV_CMD_MISSION_START.
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    g.upload_ok(&short_mission(true, 5.0, &[(10.0, 0.0)])).await;
    let ok = Some(mav::MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(g.set_mode(AP_GUIDED, 0.0).await, ok);
    assert_eq!(g.arm().await, ok);
    assert_eq!(g.set_mode(AP_AUTO, 0.0).await, ok);
    let t = std::time::Instant::now();
    let mut highest: f64 = 0.0;
    while t.elapsed() < Duration::from_secs(3) {
        highest = highest.max(g.position().await.0[2]);
    }
    assert!(
        highest < 0.3,
        "AUTO took off without MISSION_START: {highest:.1} m"
    );
    let start = g
        .command(mav::MavCmd::MAV_CMD_MISSION_START, [0.0; 7])
        .await;
    assert_eq!(start, ok);
    let t = std::time::Instant::now();
    while t.elapsed() < Duration::from_secs(6) && highest < 1.0 {
        highest = highest.max(g.position().await.0[2]);
    }
    assert!(
        highest >= 1.0,
        "no climb after MISSION_START: {highest:.1} m"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_disarms_in_auto_when_never_started() {
    // ArduCopter SITL: 9 s after arming (DISARM_DELAY 10 s), "Disarming motors".
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    g.upload_ok(&short_mission(true, 5.0, &[(10.0, 0.0)])).await;
    let ok = Some(mav::MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(g.set_mode(AP_GUIDED, 0.0).await, ok);
    assert_eq!(g.arm().await, ok);
    let armed_at = std::time::Instant::now();
    assert_eq!(g.set_mode(AP_AUTO, 0.0).await, ok);
    assert!(
        g.wait_armed(false, Duration::from_secs(15)).await,
        "still armed 15 s after arming in AUTO"
    );
    let after = armed_at.elapsed().as_secs_f64();
    assert!((8.0..13.0).contains(&after), "disarmed after {after:.1} s");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_guided_target_replaces_the_takeoff() {
    // ArduCopter SITL: takeoff to 10 m, a target 20 m up sent at 3 m: it went to 20 m.
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let ok = Some(mav::MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(g.set_mode(AP_GUIDED, 0.0).await, ok);
    assert_eq!(g.arm().await, ok);
    assert_eq!(g.takeoff(10.0).await, ok);
    let t = std::time::Instant::now();
    while g.position().await.0[2] < 2.0 {
        assert!(t.elapsed() < Duration::from_secs(8), "no climb");
    }
    g.send(position_target([15.0, 0.0, -20.0])).await;
    let mut reached = false;
    while t.elapsed() < Duration::from_secs(25) && !reached {
        let p = g.position().await.0;
        reached = p[2] > 18.0 && p[0] > 10.0;
    }
    assert!(
        reached,
        "the target sent during the takeoff was not flown to"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_ground_level_target_keeps_it_down_until_it_disarms() {
    // ArduCopter SITL: takeoff to 10 m, then targets at ground level at 4 Hz: it stayed at
    // 0.03 m and disarmed 10 s after arming.
    let mock = Mock::start(&["--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let ok = Some(mav::MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(g.set_mode(AP_GUIDED, 0.0).await, ok);
    assert_eq!(g.arm().await, ok);
    let armed_at = std::time::Instant::now();
    assert_eq!(g.takeoff(10.0).await, ok);
    let mut highest: f64 = 0.0;
    while armed_at.elapsed() < Duration::from_secs(5) {
        g.send(position_target([0.0, 0.0, 0.0])).await;
        highest = highest.max(g.position().await.0[2]);
    }
    assert!(
        highest < 1.0,
        "climbed to {highest:.1} m under ground-level targets"
    );
    assert!(
        g.wait_armed(false, Duration::from_secs(10)).await,
        "still armed 15 s after arming"
    );
    let after = armed_at.elapsed().as_secs_f64();
    assert!((8.0..13.0).contains(&after), "disarmed after {after:.1} s");
}

/// PX4's POSCTL and AUTO.OFFBOARD custom modes.
const PX4_POSCTL: u32 = 3 << 16;
const PX4_OFFBOARD: u32 = 6 << 16;

/// Sends `msgs` at 10 Hz for `secs` or until `pick` takes something from the messages
/// received meanwhile; what it took first, and the seconds from the start to it.
async fn stream_until<T>(
    g: &Gcs,
    msgs: &[MavMessage],
    secs: f64,
    mut pick: impl FnMut(&MavMessage) -> Option<T>,
) -> Option<(T, f64)> {
    let t0 = std::time::Instant::now();
    let live = || t0.elapsed().as_secs_f64() < secs;
    let done = std::cell::Cell::new(false);
    let send = async {
        while !done.get() && live() {
            for m in msgs {
                g.send(m.clone()).await;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    };
    let mut got = None;
    let watch = async {
        while got.is_none() && live() {
            if let Ok(Ok((_, m))) =
                tokio::time::timeout(Duration::from_millis(100), g.conn.recv()).await
            {
                got = pick(&m).map(|v| (v, t0.elapsed().as_secs_f64()));
            }
        }
        done.set(true);
    };
    tokio::join!(send, watch);
    got
}

/// A [`stream_until`] pick: a HEARTBEAT in custom mode `want`.
fn heartbeat_in(want: u32) -> impl FnMut(&MavMessage) -> Option<()> {
    move |m| match m {
        MavMessage::HEARTBEAT(h) if h.custom_mode == want => Some(()),
        _ => None,
    }
}

/// [`stream_until`] of the joystick's sticks `xyzr` (none: the joystick gone) and with
/// `setpoints` a hold setpoint (for OFFBOARD); what `pick` took.
async fn sticks_for<T>(
    g: &Gcs,
    xyzr: Option<[i16; 4]>,
    setpoints: bool,
    secs: f64,
    pick: impl FnMut(&MavMessage) -> Option<T>,
) -> Option<T> {
    let mut msgs = Vec::new();
    if let Some([x, y, z, r]) = xyzr {
        msgs.push(MavMessage::MANUAL_CONTROL(mav::MANUAL_CONTROL_DATA {
            x,
            y,
            z,
            r,
            target: g.target.0,
            ..mav::MANUAL_CONTROL_DATA::default()
        }));
    }
    if setpoints {
        msgs.push(MavMessage::SET_POSITION_TARGET_LOCAL_NED(
            mav::SET_POSITION_TARGET_LOCAL_NED_DATA {
                target_system: g.target.0,
                target_component: g.target.1,
                coordinate_frame: mav::MavFrame::MAV_FRAME_LOCAL_NED,
                type_mask: mav::PositionTargetTypemask::from_bits_truncate(0b1101_1111_1000),
                z: -3.0,
                ..mav::SET_POSITION_TARGET_LOCAL_NED_DATA::default()
            },
        ));
    }
    stream_until(g, &msgs, secs, pick).await.map(|(v, _)| v)
}

/// As measured on PX4 1.14 SIH (2026-12-25, a joystick's MANUAL_CONTROL on the API link,
/// centred, then pitched 60 %): in AUTO.LOITER "Pilot took over using sticks" and POSCTL
/// (COM_RC_OVERRIDE = 1, the default); in OFFBOARD no change until COM_RC_OVERRIDE = 3; the
/// joystick gone, "Failsafe activated, entering Hold for 5 seconds" 0.6 s later and Hold.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_hands_auto_modes_to_the_sticks_not_offboard_and_fails_safe_without_them() {
    let centred = Some([0, 0, 500, 0]);
    let forward = Some([600, 0, 500, 0]);
    let text_has = |want: &'static str| {
        move |m: &MavMessage| match m {
            MavMessage::STATUSTEXT(s) if text_of(s).contains(want) => Some(()),
            _ => None,
        }
    };
    for (override_bits, offboard_taken) in [(None, false), (Some("COM_RC_OVERRIDE=3"), true)] {
        let mut args = vec!["--personality", "px4", "--duration", "60"];
        if let Some(p) = override_bits {
            args.extend(["--param", p]);
        }
        let mock = Mock::start(&args);
        let g = Gcs::connect(&mock).await;
        assert_eq!(g.arm().await, Some(mav::MavResult::MAV_RESULT_ACCEPTED));
        assert_eq!(
            g.set_mode(4.0, 2.0).await,
            Some(mav::MavResult::MAV_RESULT_ACCEPTED),
            "AUTO.TAKEOFF"
        );
        // OFFBOARD: a setpoint stream first, then the mode, with the joystick centred.
        sticks_for(&g, centred, true, 1.5, |_| None::<()>).await;
        assert_eq!(
            g.set_mode(6.0, 0.0).await,
            Some(mav::MavResult::MAV_RESULT_ACCEPTED),
            "OFFBOARD"
        );
        sticks_for(&g, centred, true, 1.5, |_| None::<()>).await;
        let taken = sticks_for(&g, forward, true, 2.5, heartbeat_in(PX4_POSCTL)).await;
        assert_eq!(
            taken.is_some(),
            offboard_taken,
            "OFFBOARD with {override_bits:?}"
        );
        if !offboard_taken {
            let still = sticks_for(&g, centred, true, 1.5, heartbeat_in(PX4_OFFBOARD)).await;
            assert!(still.is_some(), "OFFBOARD left with {override_bits:?}");
            // AUTO.LOITER: taken at the default too.
            assert_eq!(
                g.set_mode(4.0, 3.0).await,
                Some(mav::MavResult::MAV_RESULT_ACCEPTED)
            );
            sticks_for(&g, centred, false, 1.0, |_| None::<()>).await;
            let said = sticks_for(&g, forward, false, 2.5, text_has("took over using sticks"));
            assert!(said.await.is_some(), "no takeover text in AUTO.LOITER");
            let taken = sticks_for(&g, centred, false, 2.0, heartbeat_in(PX4_POSCTL)).await;
            assert!(taken.is_some(), "AUTO.LOITER not handed to the sticks");
        }
        // The joystick gone: Hold (AUTO.LOITER) after COM_RC_LOSS_T.
        let gone = std::time::Instant::now();
        let failsafe = sticks_for(&g, None, false, 3.0, text_has("Failsafe activated")).await;
        let after = gone.elapsed().as_secs_f64();
        assert!(failsafe.is_some(), "no failsafe without the joystick");
        assert!(
            (0.4..1.5).contains(&after),
            "failsafe {after:.2} s after the last sticks"
        );
        let hold = sticks_for(&g, None, false, 2.0, heartbeat_in(PX4_AUTO_LOITER)).await;
        assert!(hold.is_some(), "not in Hold after the joystick's loss");
    }
}

/// Sends RC_CHANNELS_OVERRIDE of the mode switch (channel 5 at `us`, the others left alone)
/// at 10 Hz for `secs`; the seconds from the first one to the first HEARTBEAT in mode `want`.
async fn mode_switch_for(g: &Gcs, us: Option<u16>, secs: f64, want: u32) -> Option<f64> {
    let msgs: Vec<MavMessage> = us
        .map(|us| common::mode_switch_override(g.target, us))
        .into_iter()
        .collect();
    stream_until(g, &msgs, secs, heartbeat_in(want))
        .await
        .map(|(_, s)| s)
}

/// As measured on ArduCopter 4.5.7 SITL (2026-12-25): channel 5 overridden to 1300 µs
/// (position 2, FLTMODE2 = LAND) from SYSID_MYGCS switched modes 0.19–0.31 s after the first
/// override, announced at once; from another system nothing happened; the override stopped,
/// the switch fell back to the radio's position 6 (STABILIZE) 3.2 s after the last one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_takes_the_mode_switch_from_its_gcs_and_lapses_after_3_s() {
    const LAND: u32 = 9;
    const STABILIZE: u32 = 0;
    // The test's GCS is system 245: not SYSID_MYGCS (255) by default.
    let mock = Mock::start(&["--personality", "ardupilot", "--duration", "60"]);
    let g = Gcs::connect(&mock).await;
    let ignored = mode_switch_for(&g, Some(1300), 2.0, LAND).await;
    assert_eq!(
        ignored, None,
        "an override from a foreign system switched modes"
    );
    drop(g);
    let mock = Mock::start(&[
        "--personality",
        "ardupilot",
        "--duration",
        "60",
        "--param",
        "SYSID_MYGCS=245",
    ]);
    let g = Gcs::connect(&mock).await;
    let switched = mode_switch_for(&g, Some(1300), 3.0, LAND).await;
    let switched = switched.expect("no LAND after the mode switch moved");
    assert!(
        (0.15..0.45).contains(&switched),
        "LAND {switched:.3} s after the switch moved"
    );
    let lapsed = mode_switch_for(&g, None, 6.0, STABILIZE).await;
    let lapsed = lapsed.expect("the override never lapsed back to STABILIZE");
    assert!(
        (2.7..3.6).contains(&lapsed),
        "STABILIZE {lapsed:.2} s after the last override"
    );
}

/// The ArduPilot mock's altitude fence, as ArduCopter 4.5.7 SITL breaches it (2026-12-25, in
/// GUIDED at 20 m, FENCE_TYPE 1, FENCE_ALT_MAX 15, FENCE_ENABLE set in flight): RTL and its
/// HEARTBEAT 8 ms after the parameter, then STATUSTEXT NOTICE "Fence Breached" in the same
/// millisecond, after the HEARTBEAT. Here a ground station's PARAM_SET at 14 s (`--param-at`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_mock_breaches_its_altitude_fence_as_arducopter_does() {
    const RTL: u32 = 6;
    let mock = Mock::start(&[
        "--duration",
        "60",
        "--param",
        "FENCE_TYPE=1",
        "--param-at",
        "14:FENCE_ALT_MAX=15,14:FENCE_ENABLE=1",
    ]);
    let g = Gcs::connect(&mock).await;
    let ok = Some(mav::MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(g.set_mode(AP_GUIDED, 0.0).await, ok);
    assert_eq!(g.arm().await, ok);
    assert_eq!(g.takeoff(20.0).await, ok);
    // In order: the RTL HEARTBEAT, then the text; nothing of either before the breach.
    let mut seen: Vec<String> = Vec::new();
    let mut alt_m = 0.0;
    let t = std::time::Instant::now();
    while t.elapsed() < Duration::from_secs(30) && !seen.iter().any(|s| s.starts_with("text")) {
        let Ok(Ok((_, m))) = tokio::time::timeout(Duration::from_millis(200), g.conn.recv()).await
        else {
            continue;
        };
        match &m {
            MavMessage::GLOBAL_POSITION_INT(p) => alt_m = p.relative_alt as f64 * 1e-3,
            MavMessage::HEARTBEAT(h) if h.custom_mode == RTL && seen.is_empty() => {
                seen.push(format!("rtl at {alt_m:.1} m"));
            }
            MavMessage::STATUSTEXT(s) if text_of(s).contains("Fence") => {
                seen.push(format!("text {} {:?}", text_of(s), s.severity));
            }
            _ => {}
        }
    }
    assert_eq!(seen.len(), 2, "{seen:?}");
    assert!(seen[0].starts_with("rtl at "), "{seen:?}");
    let alt: f64 = seen[0]["rtl at ".len()..]
        .trim_end_matches(" m")
        .parse()
        .unwrap();
    assert!(alt > 15.0, "RTL below the fence: {seen:?}");
    assert_eq!(
        seen[1], "text Fence Breached MAV_SEVERITY_NOTICE",
        "{seen:?}"
    );
}

/// PX4 1.14 sends its STATUSTEXTs only to a link where a ground station's HEARTBEAT is heard
/// (measured on its SIH, 2026-12-25: a probe arming and disarming on the API link heard "Armed
/// / Disarmed by external command" with MAV_TYPE_GCS heartbeats, nothing with
/// MAV_TYPE_ONBOARD_CONTROLLER ones, the daemon's); ArduPilot to every link.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_mock_sends_its_texts_only_where_a_ground_station_is_heard() {
    let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    for personality in ["px4", "ardupilot"] {
        let mock = Mock::start(&[
            "--personality",
            personality,
            "--duration",
            "30",
            "--arm-reject",
            "5",
        ]);
        let g = Gcs::connect(&mock).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let cmd = mav::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM;
        let (_, texts) = g.command_and_texts(cmd, arm).await;
        assert!(
            texts.iter().any(|t| t.contains("mock --arm-reject")),
            "{personality}: with a ground station heard: {texts:?}"
        );
        // The ground station goes quiet: only the onboard controller's HEARTBEAT remains.
        g.beat.abort();
        tokio::time::sleep(Duration::from_millis(3500)).await;
        g.send(heartbeat()).await;
        let (result, texts) = g.command_and_texts(cmd, arm).await;
        assert!(result.is_some(), "{personality}: no COMMAND_ACK");
        let heard = texts.iter().any(|t| t.contains("mock --arm-reject"));
        assert_eq!(
            heard,
            personality == "ardupilot",
            "{personality}: without a ground station: {texts:?}"
        );
    }
}
