//! The uploader against the real peers: `sitl/mock_autopilot.py` (ArduPilot and PX4 mission
//! protocols, fault injection on the datagrams) and `sitl/mavsdk_vehicle.py` (C++ MAVSDK's
//! MissionRawServer). Short item timeouts on loopback keep the lossy 1000-item uploads to
//! seconds; every deadline in an assertion is generous (a loaded 2-core CI box).
//!
//! Every upload prints one `UPLOAD ...` line on stderr (`cargo test --test upload_mock --
//! --nocapture` shows them): the figures of issue 4's loss matrix.

mod common;

use common::{run_skyrelay, MavsdkVehicle, Mock};
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MavModeFlag,
    MavState, MavType, HEARTBEAT_DATA, MISSION_ACK_DATA, MISSION_ITEM_INT_DATA,
    MISSION_REQUEST_INT_DATA,
};
use skyrelay::mavlink::mission::{
    self, AckState, MissionError, PreviousMission, Step, UploadConfig, UploadReport,
};
use skyrelay::mavlink::transport::{Link, LinkConfig};
use std::time::{Duration, Instant};

/// Mock home (ArduPilot SITL's).
const HOME: (f64, f64, f32) = (-35.363262, 149.165237, 584.0);

fn test_cfg() -> UploadConfig {
    UploadConfig {
        count_timeout: Duration::from_millis(400),
        ack_timeout: Duration::from_millis(600),
        item_timeout: Duration::from_millis(50),
        retries: 5,
        deadline: Some(Duration::from_secs(150)),
        ..UploadConfig::default()
    }
}

fn e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

/// A mission of `n` items in the layout skyrelay uploads: ArduPilot starts with home (seq 0,
/// frame GLOBAL, AMSL); then NAV_WAYPOINTs (relative altitude, hold in whole seconds) with a
/// DO_CHANGE_SPEED every fifth item.
fn mission(n: u16, ardupilot: bool) -> Vec<MISSION_ITEM_INT_DATA> {
    let base = MISSION_ITEM_INT_DATA {
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        x: 0,
        y: 0,
        z: 0.0,
        seq: 0,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 0,
        target_component: 0,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    };
    (0..n)
        .map(|seq| {
            let i = f64::from(seq);
            if seq == 0 && ardupilot {
                MISSION_ITEM_INT_DATA {
                    x: e7(HOME.0),
                    y: e7(HOME.1),
                    z: HOME.2,
                    frame: MavFrame::MAV_FRAME_GLOBAL,
                    current: 1,
                    ..base.clone()
                }
            } else if seq % 5 == 4 {
                MISSION_ITEM_INT_DATA {
                    seq,
                    command: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
                    frame: MavFrame::MAV_FRAME_MISSION,
                    param1: 1.0,
                    param2: 2.5 + 0.125 * f32::from(seq % 40),
                    param3: -1.0,
                    ..base.clone()
                }
            } else {
                MISSION_ITEM_INT_DATA {
                    seq,
                    param1: f32::from(seq % 3),
                    param2: 2.0,
                    x: e7(HOME.0 + 1e-5 * i) + i32::from(seq % 7),
                    y: e7(HOME.1 - 1.3e-5 * i),
                    z: 20.0 + 0.01 * f32::from(seq % 100),
                    current: u8::from(seq == 0),
                    ..base.clone()
                }
            }
        })
        .collect()
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime")
}

async fn connect(url: String) -> Link {
    connect_cfg(LinkConfig::new(url)).await
}

async fn connect_cfg(cfg: LinkConfig) -> Link {
    let link = Link::connect(cfg).await.expect("open the link");
    link.wait_for_target(Duration::from_secs(20))
        .await
        .expect("the mock's HEARTBEAT");
    link
}

fn report_line(what: &str, n: u16, r: &Result<UploadReport, MissionError>) {
    match r {
        Ok(r) => eprintln!(
            "UPLOAD {what} items={n} ok seconds={:.2} upload_seconds={:.2} retries={} verified={} ack={:?} restarts={}",
            r.seconds, r.upload_seconds, r.retries, r.verified, r.ack, r.restarts
        ),
        Err(e) => eprintln!("UPLOAD {what} items={n} FAILED: {e}"),
    }
}

/// The mock's stored mission (its state file, written at 5 Hz) must be what was sent.
fn assert_mock_holds(mock: &Mock, sent: &[MISSION_ITEM_INT_DATA], ardupilot: bool) {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let st = mock.state();
        let held = st
            .as_ref()
            .and_then(|s| s["mission"].as_array().cloned())
            .unwrap_or_default();
        let uploading = st.as_ref().map(|s| s["uploading"] == true).unwrap_or(true);
        let matches = !uploading
            && held.len() == sent.len()
            && sent.iter().zip(&held).all(|(s, h)| {
                (ardupilot && s.seq == 0)
                    || s.command == MavCmd::MAV_CMD_DO_CHANGE_SPEED
                    || (h["x"].as_i64() == Some(i64::from(s.x))
                        && h["y"].as_i64() == Some(i64::from(s.y))
                        && h["command"].as_u64() == Some(s.command as u64))
            });
        if matches {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "the mock holds {} items (uploading: {uploading}), {} were sent",
            held.len(),
            sent.len()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Uploads each size in turn over one link to one mock; all must succeed and verify.
fn matrix(personality: &str, drop: &str, sizes: &[u16], seed: &str) {
    let ardupilot = personality == "ardupilot";
    let mut args = vec![
        "--personality",
        personality,
        "--drop",
        drop,
        "--seed",
        seed,
        "--capacity",
        "2000",
    ];
    if !ardupilot {
        args.push("--px4-opaque-id"); // the CRC32 of PX4 >= 1.15 (1.14 sends 0)
    }
    let mock = Mock::start(&args);
    let rt = runtime();
    rt.block_on(async {
        let link = connect(mock.url()).await;
        for &n in sizes {
            let items = mission(n, ardupilot);
            let r = mission::upload(&link, &items, &test_cfg()).await;
            report_line(
                &format!("personality={personality} drop={drop} seed={seed}"),
                n,
                &r,
            );
            let r = r.unwrap_or_else(|e| {
                panic!(
                    "{personality} drop {drop}: {n} items: {e}\nmock stderr:\n{}",
                    mock.stderr()
                )
            });
            assert!(r.verified, "{r:?}");
            assert_eq!(r.items, usize::from(n));
            if personality == "px4" && r.ack == AckState::Accepted {
                assert_ne!(r.opaque_id, 0, "PX4 gives a CRC32 opaque_id");
            }
            if ardupilot {
                assert_eq!(r.opaque_id, 0, "ArduPilot gives no opaque_id");
            }
            assert_mock_holds(&mock, &items, ardupilot);
        }
    });
}

#[test]
fn ardupilot_no_loss_1_200_1000() {
    matrix("ardupilot", "0", &[1, 200, 1000], "1");
}

#[test]
fn px4_no_loss_1_200_1000() {
    matrix("px4", "0", &[1, 200, 1000], "2");
}

#[test]
fn ardupilot_10_percent_loss_1_200_1000() {
    matrix("ardupilot", "0.1", &[1, 200, 1000], "3");
}

#[test]
fn px4_10_percent_loss_1_200_1000() {
    matrix("px4", "0.1", &[1, 200, 1000], "4");
}

#[test]
fn ardupilot_30_percent_loss_200() {
    matrix("ardupilot", "0.3", &[200, 200], "5");
}

#[test]
fn px4_30_percent_loss_200() {
    matrix("px4", "0.3", &[200, 200], "6");
}

/// Duplicated, reordered and bit-flipped datagrams (CRC fails: garbage) on top of 10 % loss.
/// The send window against the mock, as seen on ArduCopter 4.5.7 SITL (2026-12-21): every
/// queued MISSION_ITEM_INT whose turn has come is stored in order, so items sent ahead of the
/// request cost nothing on a lossless link: no resend (a few at most from the mock's own
/// stalls), the mission read back exact.
/// One item per request (`upload_window` 1) gives the same mission.
#[test]
fn send_window_uploads_exactly_without_resends() {
    let rt = runtime();
    for personality in ["ardupilot", "px4"] {
        let ap = personality == "ardupilot";
        for window in [32u16, 1] {
            let mock = Mock::start(&["--personality", personality, "--capacity", "2000"]);
            let items = mission(500, ap);
            let cfg = UploadConfig {
                upload_window: window,
                ..test_cfg()
            };
            let r = rt.block_on(async {
                let link = connect(mock.url()).await;
                mission::upload(&link, &items, &cfg).await
            });
            report_line(
                &format!("personality={personality} window={window}"),
                500,
                &r,
            );
            let r = r.unwrap();
            assert!(r.verified);
            // On the SITL: none. The Python mock on a loaded box can stall past the 20 ms timer
            // floor now and then (a spurious resend; 37 seen with 5 SITLs and two builds on 2
            // cores); a window resending what is in flight would cost hundreds.
            assert!(r.retries <= 100, "{personality} window {window}: {r:?}");
            assert_mock_holds(&mock, &items, ap);
        }
    }
}

#[test]
fn duplicates_reordering_and_corruption_are_survived() {
    for personality in ["ardupilot", "px4"] {
        let ardupilot = personality == "ardupilot";
        let mock = Mock::start(&[
            "--personality",
            personality,
            "--drop",
            "0.1",
            "--dup",
            "0.05",
            "--reorder",
            "0.05",
            "--corrupt",
            "0.03",
            "--seed",
            "7",
        ]);
        let rt = runtime();
        rt.block_on(async {
            let link = connect(mock.url()).await;
            let items = mission(200, ardupilot);
            let r = mission::upload(&link, &items, &test_cfg()).await;
            report_line(
                &format!("personality={personality} drop=0.1 dup=0.05 reorder=0.05 corrupt=0.03"),
                200,
                &r,
            );
            let r = r.unwrap_or_else(|e| panic!("{personality}: {e}"));
            assert!(r.verified);
            assert_mock_holds(&mock, &items, ardupilot);
        });
    }
}

/// The real C++ MAVSDK vehicle, no loss: what it received is what was sent, item by item.
#[test]
fn mavsdk_vehicle_receives_exactly_what_was_sent() {
    let v = MavsdkVehicle::start(&[]);
    let rt = runtime();
    let items = mission(200, false);
    rt.block_on(async {
        let link = connect(v.url()).await;
        let r = mission::upload(&link, &items, &test_cfg()).await;
        report_line("peer=mavsdk", 200, &r);
        let r = r.unwrap_or_else(|e| panic!("{e}\nvehicle stderr:\n{}", v.stderr()));
        assert!(r.verified);
        assert_eq!(r.ack, AckState::Accepted);
    });
    let missions = v.wait_missions(1, Duration::from_secs(10));
    let last = missions.last().expect("MAVSDK recorded the mission");
    let got = last["items"].as_array().expect("items");
    assert_eq!(got.len(), items.len());
    for (s, g) in items.iter().zip(got) {
        assert_eq!(g["seq"].as_u64(), Some(u64::from(s.seq)));
        assert_eq!(
            g["command"].as_u64(),
            Some(s.command as u64),
            "item {}",
            s.seq
        );
        assert_eq!(g["frame"].as_u64(), Some(s.frame as u64), "item {}", s.seq);
        assert_eq!(g["x"].as_i64(), Some(i64::from(s.x)), "item {}", s.seq);
        assert_eq!(g["y"].as_i64(), Some(i64::from(s.y)), "item {}", s.seq);
        let z = g["z"].as_f64().expect("z") as f32;
        assert_eq!(z, s.z, "item {}", s.seq);
        let p2 = g["param2"].as_f64().expect("param2") as f32;
        assert_eq!(p2, s.param2, "item {}", s.seq);
        assert_eq!(g["mission_type"].as_u64(), Some(0));
    }
}

fn variant(e: &MissionError) -> String {
    match e {
        MissionError::Rejected { result, .. } => match e.invalid_param() {
            Some(n) => format!("INVALID_PARAM{n}"),
            None => format!("{result:?}")
                .trim_start_matches("MAV_MISSION_")
                .to_string(),
        },
        other => format!("{other:?}"),
    }
}

/// Every MAV_MISSION_RESULT NACK (injected by the mock at MISSION_COUNT) is its own error, names
/// the step and says the previous mission is in place; the mock still holds it.
#[test]
fn every_nack_is_its_own_error() {
    let cases: [(u8, &str); 14] = [
        (1, "ERROR"),
        (2, "UNSUPPORTED_FRAME"),
        (3, "UNSUPPORTED"),
        (4, "NO_SPACE"),
        (5, "INVALID"),
        (6, "INVALID_PARAM1"),
        (7, "INVALID_PARAM2"),
        (8, "INVALID_PARAM3"),
        (9, "INVALID_PARAM4"),
        (10, "INVALID_PARAM5"),
        (11, "INVALID_PARAM6"),
        (12, "INVALID_PARAM7"),
        (14, "DENIED"),
        (15, "OPERATION_CANCELLED"),
    ];
    let rt = runtime();
    for (code, name) in cases {
        let personality = if code % 2 == 0 { "ardupilot" } else { "px4" };
        let code_s = code.to_string();
        let mock = Mock::start(&[
            "--personality",
            personality,
            "--nack-uploads-after",
            "1",
            "--nack-result",
            &code_s,
        ]);
        rt.block_on(async {
            let link = connect(mock.url()).await;
            let ardupilot = personality == "ardupilot";
            let first = mission(12, ardupilot);
            mission::upload(&link, &first, &test_cfg())
                .await
                .unwrap_or_else(|e| panic!("first upload: {e}"));
            let second = mission(30, ardupilot);
            let e = mission::upload(&link, &second, &test_cfg())
                .await
                .expect_err("the mock NACKs the second upload");
            assert_eq!(variant(&e), name, "code {code}: {e}");
            assert_eq!(e.step(), Some(Step::Count), "{e}");
            assert_eq!(e.previous(), Some(PreviousMission::Intact), "{e}");
            assert!(
                e.to_string().contains("previous mission is still in place"),
                "{e}"
            );
            assert_mock_holds(&mock, &first, ardupilot);
        });
    }
}

/// NACKs the vehicle produces itself: NO_SPACE above its capacity, PX4's UNSUPPORTED_FRAME for a
/// local frame and UNSUPPORTED for a spline waypoint (mid-upload: PX4's old mission survives).
#[test]
fn vehicle_side_rejections() {
    let rt = runtime();
    let mock = Mock::start(&["--personality", "ardupilot", "--capacity", "50"]);
    rt.block_on(async {
        let link = connect(mock.url()).await;
        let e = mission::upload(&link, &mission(51, true), &test_cfg())
            .await
            .expect_err("above capacity");
        assert!(
            matches!(
                e,
                MissionError::Rejected {
                    result: MavMissionResult::MAV_MISSION_NO_SPACE,
                    step: Step::Count,
                    ..
                }
            ),
            "{e:?}"
        );
        assert_eq!(e.previous(), Some(PreviousMission::Intact));
    });
    let mock = Mock::start(&["--personality", "px4"]);
    rt.block_on(async {
        let link = connect(mock.url()).await;
        let good = mission(10, false);
        mission::upload(&link, &good, &test_cfg())
            .await
            .expect("good mission");
        let mut local = mission(10, false);
        local[6].frame = MavFrame::MAV_FRAME_LOCAL_NED;
        let e = mission::upload(&link, &local, &test_cfg())
            .await
            .expect_err("local frame");
        assert!(
            matches!(
                e,
                MissionError::Rejected {
                    result: MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
                    step: Step::Items,
                    seq: Some(6),
                    ..
                }
            ),
            "{e:?}"
        );
        assert_eq!(e.previous(), Some(PreviousMission::Intact), "PX4 is atomic");
        let mut spline = mission(10, false);
        spline[3].command = MavCmd::MAV_CMD_NAV_SPLINE_WAYPOINT;
        let e = mission::upload(&link, &spline, &test_cfg())
            .await
            .expect_err("spline");
        assert!(
            matches!(
                e,
                MissionError::Rejected {
                    result: MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    ..
                }
            ),
            "{e:?}"
        );
        assert_mock_holds(&mock, &good, false);
    });
}

/// A vehicle that stops answering: a Timeout error naming the step, within the configured bound.
#[test]
fn silent_vehicle_times_out_within_the_bound() {
    let mock = Mock::start(&["--personality", "ardupilot", "--silence-after", "15"]);
    let rt = runtime();
    rt.block_on(async {
        let link = connect(mock.url()).await;
        // wait until it has gone quiet
        let mut last = link.stats().received;
        loop {
            tokio::time::sleep(Duration::from_millis(700)).await;
            let now = link.stats().received;
            if now == last {
                break;
            }
            last = now;
        }
        let cfg = test_cfg();
        let t0 = Instant::now();
        let e = mission::upload(&link, &mission(20, true), &cfg)
            .await
            .expect_err("silent vehicle");
        let took = t0.elapsed();
        assert!(
            matches!(
                e,
                MissionError::Timeout {
                    step: Step::Count,
                    ..
                }
            ),
            "{e:?}"
        );
        let bound = cfg.count_timeout * (cfg.retries + 1);
        assert!(took >= bound, "gave up after {took:?}, before {bound:?}");
        assert!(
            took < bound + Duration::from_secs(2),
            "took {took:?}, bound {bound:?}"
        );
        eprintln!("UPLOAD silent vehicle: timeout after {took:?} (bound {bound:?}): {e}");
    });
}

/// A reboot in the middle of an upload is detected and the upload restarted (or reported):
/// never a success without the whole mission on the vehicle.
#[test]
fn reboot_mid_upload_is_restarted_never_false_success() {
    for personality in ["ardupilot", "px4"] {
        let ardupilot = personality == "ardupilot";
        let mock = Mock::start(&["--personality", personality, "--reboot-after-items", "60"]);
        let rt = runtime();
        rt.block_on(async {
            let link = connect(mock.url()).await;
            let items = mission(200, ardupilot);
            let r = mission::upload(&link, &items, &test_cfg()).await;
            report_line(
                &format!("personality={personality} reboot-after-items=60"),
                200,
                &r,
            );
            match r {
                Ok(r) => {
                    assert!(r.verified);
                    assert!(r.restarts >= 1, "the reboot went unnoticed: {r:?}");
                    assert_mock_holds(&mock, &items, ardupilot);
                }
                Err(e) => assert!(matches!(e, MissionError::VehicleRebooted { .. }), "{e:?}"),
            }
        });
    }
}

fn heartbeat(autopilot: MavAutopilot) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn frame(sys: u32, comp: u8, seq: u8, m: &MavMessage) -> Vec<u8> {
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        mavlink::MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: seq,
        },
        m,
    );
    raw.raw_bytes().to_vec()
}

/// Sends, until `stop`, garbage, an autopilot HEARTBEAT and mission messages from system 42,
/// and (optionally) unsigned messages claiming to be the vehicle, to our udpin port.
fn spawn_injector(
    port: u16,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    claim_vehicle: bool,
) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        let sock = std::net::UdpSocket::bind("127.0.0.1:0").expect("injector socket");
        let mut sent = 0u64;
        let mut seq = 0u8;
        let mut noise = 0x1234_5678u32;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let mut garbage = vec![0u8; 40];
            for b in &mut garbage {
                noise ^= noise << 13;
                noise ^= noise >> 17;
                noise ^= noise << 5;
                *b = noise as u8;
            }
            garbage[0] = 0xFD; // looks like a MAVLink 2 start
            let sys = if claim_vehicle { 1 } else { 42 };
            let msgs = [
                heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA),
                MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                    seq: 3,
                    target_system: 1,
                    target_component: 191,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                }),
                MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                    target_system: 1,
                    target_component: 191,
                    mavtype: MavMissionResult::MAV_MISSION_DENIED,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                    opaque_id: 0,
                }),
            ];
            let _ = sock.send_to(&garbage, ("127.0.0.1", port));
            for m in &msgs {
                seq = seq.wrapping_add(1);
                let _ = sock.send_to(&frame(sys, 1, seq, m), ("127.0.0.1", port));
                sent += 1;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        sent
    })
}

/// Garbage bytes and a foreign system (HEARTBEAT, requests, NACKs from sysid 42) sent to our
/// udpin port during the upload change nothing: the upload succeeds and verifies, and the
/// foreign frames are counted as dropped.
#[test]
fn garbage_and_foreign_system_are_ignored() {
    let mock = Mock::start_udpout(&["--personality", "ardupilot", "--drop", "0.05"]);
    let rt = runtime();
    rt.block_on(async {
        let link = connect(mock.url()).await;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let inj = spawn_injector(mock.port(), stop.clone(), false);
        let items = mission(200, true);
        let r = mission::upload(&link, &items, &test_cfg()).await;
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let injected = inj.join().expect("injector");
        report_line(
            "personality=ardupilot drop=0.05 + foreign sysid 42 + garbage",
            200,
            &r,
        );
        let r = r.unwrap_or_else(|e| panic!("{e}"));
        assert!(r.verified);
        assert_eq!(link.target().map(|t| t.system), Some(1));
        let s = link.stats();
        assert!(injected > 30, "the injector ran ({injected} frames)");
        assert!(
            s.foreign_dropped >= injected / 2,
            "{s:?}, {injected} injected"
        );
        assert_mock_holds(&mock, &items, true);
    });
}

/// Signing: with the mock's key the upload works and an unsigned injector (claiming to be the
/// vehicle) is dropped and counted; without the key the mock drops everything skyrelay sends.
#[test]
fn signed_link_rejects_unsigned_injector() {
    let key_dir = tempfile::tempdir().expect("tmp");
    let key_path = key_dir.path().join("link.key");
    std::fs::write(&key_path, [0x5au8; 32]).expect("key file");
    let key_arg = key_path.display().to_string();
    let mock = Mock::start_udpout(&["--personality", "px4", "--signing-key", &key_arg]);
    let rt = runtime();
    rt.block_on(async {
        let mut cfg = LinkConfig::new(mock.url());
        cfg.signing_key = Some([0x5au8; 32]);
        let link = connect_cfg(cfg).await;
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let inj = spawn_injector(mock.port(), stop.clone(), true);
        let items = mission(100, false);
        let r = mission::upload(&link, &items, &test_cfg()).await;
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let injected = inj.join().expect("injector");
        report_line("personality=px4 signed + unsigned injector", 100, &r);
        let r = r.unwrap_or_else(|e| panic!("{e}"));
        assert!(r.verified);
        let s = link.stats();
        assert!(
            s.unsigned_dropped >= injected / 2,
            "{s:?}, {injected} injected"
        );
        assert_mock_holds(&mock, &items, false);
    });
    drop(mock);
    // No key: the vehicle's signed frames are readable, but it ignores our unsigned ones.
    let mock = Mock::start_udpout(&["--personality", "px4", "--signing-key", &key_arg]);
    rt.block_on(async {
        let link = connect(mock.url()).await;
        let e = mission::upload(&link, &mission(10, false), &test_cfg())
            .await
            .expect_err("unsigned uploader");
        assert!(
            matches!(
                e,
                MissionError::Timeout {
                    step: Step::Count,
                    ..
                }
            ),
            "{e:?}"
        );
    });
}

/// The CLI end to end: upload a WPL file (JSON summary), download it back, exit codes.
#[test]
fn cli_upload_download_and_exit_codes() {
    let mock = Mock::start(&["--personality", "ardupilot", "--drop", "0.1"]);
    let dir = tempfile::tempdir().expect("tmp");
    let wp = dir.path().join("m.waypoints");
    let items = mission(120, true);
    skyrelay::mission::wpl::write_file(&wp, &items).expect("write WPL");
    let url = mock.url();
    let wp_s = wp.display().to_string();
    let timeouts = [
        "--item-timeout-ms",
        "50",
        "--ack-timeout-ms",
        "600",
        "--count-timeout-ms",
        "400",
    ];
    let mut args = vec!["upload", "--waypoints", &wp_s, "--connect", &url, "--json"];
    args.extend(timeouts);
    let out = run_skyrelay(&args, Duration::from_secs(90));
    assert!(out.success(), "{out:?}");
    let j: serde_json::Value = serde_json::from_str(out.stdout.trim()).expect("one JSON object");
    assert_eq!(j["ok"], true, "{j}");
    assert_eq!(j["verified"], true, "{j}");
    assert_eq!(j["items"], 120, "{j}");
    assert!(
        j["seconds"].as_f64().is_some() && j["retries"].as_u64().is_some(),
        "{j}"
    );

    let back = dir.path().join("back.waypoints");
    let back_s = back.display().to_string();
    let mut args = vec!["download", "--connect", &url, "--out", &back_s];
    args.extend(timeouts);
    let out = run_skyrelay(&args, Duration::from_secs(60));
    assert!(out.success(), "{out:?}");
    assert!(
        out.stdout.contains("downloaded 120 items"),
        "{}",
        out.stdout
    );
    let got = skyrelay::mission::wpl::read_file(&back).expect("read back");
    mission::compare_missions(
        &items,
        &got,
        Some(skyrelay::autopilot::Autopilot::Ardupilot),
    )
    .expect("downloaded file matches");
    // Plain summary line.
    let mut args = vec!["upload", "--waypoints", &wp_s, "--connect", &url];
    args.extend(timeouts);
    let out = run_skyrelay(&args, Duration::from_secs(90));
    assert!(out.success(), "{out:?}");
    assert!(
        out.stdout.starts_with("uploaded 120 items") && out.stdout.contains("verified"),
        "{}",
        out.stdout
    );
    drop(mock);

    // A NACKing vehicle: exit 3, the message names the step and the previous mission.
    let mock = Mock::start(&[
        "--personality",
        "px4",
        "--nack-uploads-after",
        "0",
        "--nack-result",
        "4",
    ]);
    let url = mock.url();
    let mut args = vec!["upload", "--waypoints", &wp_s, "--connect", &url];
    args.extend(timeouts);
    let out = run_skyrelay(&args, Duration::from_secs(60));
    assert_eq!(out.code, Some(3), "{out:?}");
    assert!(
        out.stderr.contains("MISSION_COUNT") && out.stderr.contains("NO_SPACE"),
        "{}",
        out.stderr
    );
    assert!(
        out.stderr.contains("previous mission is still in place"),
        "{}",
        out.stderr
    );
    drop(mock);

    // Nobody there: exit 2 after the heartbeat timeout.
    let port = common::free_udp_port().to_string();
    let nobody = format!("udpout:127.0.0.1:{port}");
    let out = run_skyrelay(
        &[
            "upload",
            "--waypoints",
            &wp_s,
            "--connect",
            &nobody,
            "--heartbeat-timeout-s",
            "1",
        ],
        Duration::from_secs(30),
    );
    assert_eq!(out.code, Some(2), "{out:?}");
    assert!(out.stderr.contains("HEARTBEAT"), "{}", out.stderr);
    // Bad input: exit 1 naming the problem.
    let out = run_skyrelay(
        &[
            "upload",
            "--waypoints",
            &wp_s,
            "--connect",
            "serial:/dev/null:57600",
        ],
        Duration::from_secs(30),
    );
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(
        out.stderr.contains("unsupported protocol"),
        "{}",
        out.stderr
    );
}

/// set_current (confirmed by MISSION_CURRENT), its refusal, clear, and download on its own.
#[test]
fn set_current_clear_and_download() {
    let rt = runtime();
    for personality in ["ardupilot", "px4"] {
        let ardupilot = personality == "ardupilot";
        let mock = Mock::start(&["--personality", personality, "--drop", "0.05"]);
        rt.block_on(async {
            let link = connect(mock.url()).await;
            let cfg = test_cfg();
            let items = mission(20, ardupilot);
            mission::upload(&link, &items, &cfg).await.expect("upload");
            mission::set_current(&link, 7, &cfg)
                .await
                .unwrap_or_else(|e| panic!("{personality}: set_current: {e}"));
            let deadline = Instant::now() + Duration::from_secs(5);
            while mock.state().map(|s| s["current"] != 7).unwrap_or(true) {
                assert!(
                    Instant::now() < deadline,
                    "the mock's current item is not 7"
                );
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            let e = mission::set_current(&link, 500, &cfg)
                .await
                .expect_err("seq beyond the mission");
            assert_eq!(e.step(), Some(Step::SetCurrent), "{e}");
            let got = mission::download(&link, &cfg).await.expect("download");
            mission::compare_missions(
                &items,
                &got,
                if ardupilot {
                    Some(skyrelay::autopilot::Autopilot::Ardupilot)
                } else {
                    Some(skyrelay::autopilot::Autopilot::Px4)
                },
            )
            .expect("download matches the upload");
            mission::clear(&link, &cfg).await.expect("clear");
            let got = mission::download(&link, &cfg)
                .await
                .expect("download after clear");
            // ArduPilot always holds home at seq 0.
            assert_eq!(got.len(), usize::from(ardupilot), "{personality}: {got:?}");
        });
    }
}
