use super::*;
use ::mavlink::dialects::common::{MavModeFlag, MavState};
use ::mavlink::MAVLinkV2MessageRaw;

#[test]
fn a_false_start_does_not_hide_the_next_frame() {
    // Found by tests/fuzz.rs: a stray 0xFD whose length byte claims more bytes than the
    // datagram has left made rust-mavlink's reader wait for bytes that never come, and
    // the valid HEARTBEAT after it was lost.
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 7,
    };
    let mut frame = Vec::new();
    ::mavlink::write_versioned_msg(&mut frame, ::mavlink::MavlinkVersion::V2, header, &hb).unwrap();
    let mut datagram = vec![0xFD, 0xFF, 0, 0, 1];
    datagram.extend_from_slice(&frame);
    // rust-mavlink's reader alone, on the whole datagram: nothing.
    let mut plain = ::mavlink::MavlinkReader::new(&datagram[..]);
    assert!(plain.read_any_raw_message::<MavMessage>().is_err());
    let got = frames_in_datagram(&datagram);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].message_id(), 0);
    assert_eq!(got[0].sequence(), 7);
    // Two frames, garbage between and a false start at the end: both, in order, once.
    let mut two = frame.clone();
    two.extend_from_slice(&[0x55, 0xFE, 0x10]);
    two.extend_from_slice(&frame);
    two.extend_from_slice(&[0xFD, 0xFF]);
    assert_eq!(frames_in_datagram(&two).len(), 2);
    assert!(frames_in_datagram(&[0xFD; 600]).is_empty());
}

#[test]
fn urls_are_checked() {
    assert_eq!(
        check_url("udpin:0.0.0.0:14550").unwrap(),
        ("udpin:0.0.0.0:14550".to_string(), true)
    );
    assert_eq!(
        check_url("udpout://127.0.0.1:14555").unwrap(),
        ("udpout:127.0.0.1:14555".to_string(), false)
    );
    assert!(check_url("tcpout:localhost:5760").is_ok());
    for bad in [
        "serial:/dev/ttyS0:57600",
        "udpin",
        "udp:1.2.3.4:5",
        "udpout:1.2.3.4",
        "udpout::5",
        "tcpout:h:0",
        "udpin:h:99999",
    ] {
        assert!(check_url(bad).is_err(), "{bad} accepted");
    }
}

#[test]
fn targets_are_parsed() {
    assert_eq!(parse_target("1:1").unwrap(), (1, 1));
    assert_eq!(parse_target("42:190").unwrap(), (42, 190));
    for bad in ["1", "0:1", "1:0", "256:1", "a:b", ""] {
        assert!(parse_target(bad).is_err(), "{bad} accepted");
    }
}

#[test]
fn signing_keys_raw_or_hex() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw.key");
    std::fs::write(&raw, [7u8; 32]).unwrap();
    assert_eq!(read_signing_key(&raw).unwrap(), [7u8; 32]);
    let hex = dir.path().join("hex.key");
    std::fs::write(&hex, format!("{}\n", "0a".repeat(32))).unwrap();
    assert_eq!(read_signing_key(&hex).unwrap(), [10u8; 32]);
    let short = dir.path().join("short.key");
    std::fs::write(&short, [1u8; 31]).unwrap();
    let e = read_signing_key(&short).unwrap_err().to_string();
    assert!(e.contains("31 bytes"), "{e}");
    assert!(read_signing_key(&dir.path().join("missing")).is_err());
}

#[test]
fn autopilot_heartbeats_are_recognised() {
    let mut hb = HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    };
    assert!(is_autopilot_heartbeat(&hb));
    hb.autopilot = MavAutopilot::MAV_AUTOPILOT_INVALID;
    assert!(!is_autopilot_heartbeat(&hb));
    hb.autopilot = MavAutopilot::MAV_AUTOPILOT_PX4;
    hb.mavtype = MavType::MAV_TYPE_GCS;
    assert!(!is_autopilot_heartbeat(&hb));
}

/// Two links on loopback: discovery, filtering, signing drops, stats, command_long.
#[tokio::test]
async fn loopback_pair_discovers_signs_and_acks() {
    // The "vehicle" listens; the companion sends to it.
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    drop(sock);
    let key = [3u8; 32];
    let mut vcfg = LinkConfig::new(format!("udpin:127.0.0.1:{port}"));
    vcfg.own_system = 1;
    vcfg.own_component = 1;
    vcfg.target = Some((1, 191));
    vcfg.signing_key = Some(key);
    let vehicle = Link::connect(vcfg).await.unwrap();
    let mut ccfg = LinkConfig::new(format!("udpout:127.0.0.1:{port}"));
    ccfg.signing_key = Some(key);
    ccfg.heartbeat_period = Duration::from_millis(50);
    let companion = Link::connect(ccfg).await.unwrap();
    // The vehicle link sees the companion's heartbeats (signed) and learns it as target.
    let t = vehicle
        .wait_for_target(Duration::from_secs(5))
        .await
        .unwrap();
    assert_eq!((t.system, t.component), (1, 191));
    assert_eq!(t.mav_type, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    // Vehicle heartbeats make the companion discover it (autopilot != INVALID).
    let vhb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    });
    vehicle.send(&vhb).await.unwrap();
    // Discovery of the vehicle, which is 1:1. The companion's own heartbeats are MAV_TYPE
    // ONBOARD_CONTROLLER so they never count as an autopilot.
    let ct = companion
        .wait_for_target(Duration::from_secs(5))
        .await
        .unwrap();
    assert_eq!((ct.system, ct.component), (1, 1));
    assert_eq!(ct.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);

    // An unsigned injector sending to the vehicle's port is dropped and counted.
    let inj = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        },
        &vhb,
    );
    for _ in 0..5 {
        inj.send_to(raw.raw_bytes(), ("127.0.0.1", port)).unwrap();
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        vehicle.stats().unsigned_dropped >= 5,
        "{:?}",
        vehicle.stats()
    );

    // command_long: the vehicle answers the second attempt only (first one "lost").
    let v2 = vehicle.clone();
    let mut vrx = v2.subscribe();
    let responder = tokio::spawn(async move {
        let mut confirmations = vec![];
        loop {
            let m = vrx.recv().await.unwrap();
            if let MavMessage::COMMAND_LONG(c) = &m.1 {
                confirmations.push(c.confirmation);
                if c.confirmation >= 1 {
                    let ack =
                        MavMessage::COMMAND_ACK(::mavlink::dialects::common::COMMAND_ACK_DATA {
                            command: c.command,
                            result: MavResult::MAV_RESULT_ACCEPTED,
                            progress: 0,
                            result_param2: 0,
                            target_system: 1,
                            target_component: 191,
                        });
                    v2.send(&ack).await.unwrap();
                    return confirmations;
                }
            }
        }
    });
    // The injector's datagrams must not have moved the vehicle's udpin reply address
    // (rust-mavlink's own udpin would now answer the injector): the ACK reaches us at once.
    let r = companion
        .command_long(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            Duration::from_millis(300),
            3,
        )
        .await
        .unwrap();
    assert_eq!(r, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(responder.await.unwrap(), vec![0, 1]);
    let s = companion.stats();
    assert!(s.sent >= 3 && s.received >= 2, "{s:?}");
    assert_eq!(s.unsigned_dropped + s.bad_signature_dropped, 0, "{s:?}");
}

/// tcpout through rust-mavlink: a TCP "vehicle" sending a MAVLink 1 HEARTBEAT is discovered
/// (MAVLink 1 accepted in), and what we send arrives as MAVLink 2.
#[tokio::test]
async fn tcpout_discovers_and_sends_v2() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = tokio::spawn(async move {
        let (mut sock, _) = listener.accept().await.unwrap();
        let mut raw = ::mavlink::MAVLinkV1MessageRaw::new();
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        });
        raw.serialize_message(
            MavHeader {
                system_id: 7,
                component_id: 1,
                sequence: 0,
            },
            &hb,
        );
        sock.write_all(raw.raw_bytes()).await.unwrap();
        let mut buf = [0u8; 64];
        sock.read_exact(&mut buf[..1]).await.unwrap();
        buf[0]
    });
    let mut cfg = LinkConfig::new(format!("tcpout:127.0.0.1:{port}"));
    cfg.heartbeat_period = Duration::from_millis(20);
    let link = Link::connect(cfg).await.unwrap();
    let t = link.wait_for_target(Duration::from_secs(5)).await.unwrap();
    assert_eq!(
        (t.system, t.component, t.autopilot),
        (7, 1, MavAutopilot::MAV_AUTOPILOT_PX4)
    );
    assert_eq!(server.await.unwrap(), 0xFD, "MAVLink 2 magic");
}

#[tokio::test]
async fn udpin_sends_nothing_before_a_peer() {
    let link = Link::connect(LinkConfig::new("udpin:127.0.0.1:0"))
        .await
        .unwrap();
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    assert!(matches!(link.send(&hb).await, Err(LinkError::NoPeer)));
    assert_eq!(link.stats().sent, 0);
}
