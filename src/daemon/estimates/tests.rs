use super::*;

#[test]
fn named_values_map_to_kinds_and_ignore_others() {
    let e = from_named_value("FSO_VIS", 0.2, 1, 42, 1e9)
        .unwrap()
        .unwrap();
    assert_eq!(e.kind, EstimateKind::FsoVisibilityKm);
    assert!((e.value - 0.2).abs() < 1e-6);
    assert_eq!(
        e.source,
        EstimateSource::Mavlink {
            system: 1,
            component: 42
        }
    );
    assert!(from_named_value("BATT_V", 12.0, 1, 1, 1e9)
        .unwrap()
        .is_none());
    assert!(matches!(
        from_named_value("RF_SNR", f32::NAN, 1, 1, 1e9),
        Err(EstimateError::OutOfRange { .. })
    ));
    assert!(from_named_value("BUF_BITS", 2e9, 1, 1, 1e9).is_err());
}

#[test]
fn json_lines_both_shapes_and_strict_keys() {
    let v = parse_json_line(r#"{"name":"FSO_VIS","value":0.2}"#, 1e9).unwrap();
    assert_eq!(v.len(), 1);
    assert_eq!(v[0].kind, EstimateKind::FsoVisibilityKm);
    let v = parse_json_line(r#"{"RF_SNR": 3.5, "BUF_BITS": 1e6}"#, 1e9).unwrap();
    assert_eq!(v.len(), 2);
    let e = parse_json_line(r#"{"FSO_VSI": 0.2}"#, 1e9).unwrap_err();
    assert!(e.to_string().contains("FSO_VSI"), "{e}");
    let e = parse_json_line(r#"{"FSO_VIS": 0.0}"#, 1e9).unwrap_err();
    assert!(e.to_string().contains("[0.01, 100]"), "{e}");
    assert!(parse_json_line("not json", 1e9).is_err());
    assert!(parse_json_line("[1,2]", 1e9).is_err());
    assert!(parse_json_line(r#"{"FSO_VIS": "0.2"}"#, 1e9).is_err());
    assert!(parse_json_line(r#"{"name":"FSO_VIS","value":1,"x":2}"#, 1e9).is_err());
}

#[test]
fn source_spec() {
    assert_eq!(
        parse_source("udp:127.0.0.1:14600").unwrap(),
        "127.0.0.1:14600".parse::<SocketAddr>().unwrap()
    );
    assert!(parse_source("tcp:127.0.0.1:1").is_err());
    assert!(parse_source("udp:localhost").is_err());
    assert!(parse_source("udp:0").is_err());
    assert!(parse_source("udp:127.0.0.1:0").is_err());
    assert!(parse_source("udp:65536").is_err());
}

#[test]
fn a_bare_port_binds_loopback_and_only_an_explicit_address_is_exposed() {
    let a = parse_source("udp:14600").unwrap();
    assert_eq!(a, "127.0.0.1:14600".parse::<SocketAddr>().unwrap());
    assert!(!is_exposed(&a));
    assert!(!is_exposed(&parse_source("udp:[::1]:14600").unwrap()));
    let any = parse_source("udp:0.0.0.0:14600").unwrap();
    assert!(is_exposed(&any));
    assert!(is_exposed(&parse_source("udp:192.168.1.5:14600").unwrap()));
    assert!(is_exposed(&parse_source("udp:[::]:14600").unwrap()));
}

fn nvf(sys: u32, comp: u8, name: &str, value: f32) -> (MavHeader, MavMessage) {
    let mut n = ::mavlink::dialects::common::NAMED_VALUE_FLOAT_DATA {
        time_boot_ms: 0,
        value,
        ..Default::default()
    };
    n.name = name.into();
    (
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: 0,
        },
        MavMessage::NAMED_VALUE_FLOAT(n),
    )
}

#[test]
fn named_values_only_from_the_vehicles_system() {
    let (h, m) = nvf(1, 42, "FSO_VIS", 0.3);
    let e = from_received(&h, &m, 1, 1e9).unwrap().unwrap();
    assert_eq!(
        e.source,
        EstimateSource::Mavlink {
            system: 1,
            component: 42
        }
    );
    // A GCS (255) or another vehicle (2) on the same router: refused, named.
    for sys in [2, 255] {
        let (h, m) = nvf(sys, 1, "BUF_BITS", 1e6);
        let err = from_received(&h, &m, 1, 1e9).unwrap_err();
        assert!(
            matches!(err, EstimateError::ForeignSystem { system, vehicle: 1, .. } if system == sys),
            "{err}"
        );
        assert!(err.to_string().contains("BUF_BITS"), "{err}");
    }
    // Not ours: ignored from anyone.
    let (h, m) = nvf(9, 1, "BATT_V", 12.0);
    assert_eq!(from_received(&h, &m, 1, 1e9).unwrap(), None);
    let hb = MavMessage::HEARTBEAT(Default::default());
    assert_eq!(from_received(&h, &hb, 1, 1e9).unwrap(), None);
}

#[test]
fn estimates_expire_after_max_age_and_fall_back() {
    let t0 = Instant::now();
    let mut s = EstimateStore::new(Duration::from_secs(10));
    let e = check(EstimateKind::BufferBits, 5e6, EstimateSource::Udp, 1e9).unwrap();
    s.accept(&e, t0);
    let at = |secs: f64| t0 + Duration::from_secs_f64(secs);
    assert_eq!(s.fresh(EstimateKind::BufferBits, at(9.9)), Some(5e6));
    assert_eq!(s.value_or(EstimateKind::BufferBits, at(9.9), 0.0), 5e6);
    assert_eq!(s.fresh(EstimateKind::BufferBits, at(10.0)), None);
    assert_eq!(s.value_or(EstimateKind::BufferBits, at(10.0), 7.0), 7.0);
    assert_eq!(s.fresh(EstimateKind::RfSnrDb, at(0.0)), None);
    assert!(s.expire(at(9.0)).is_empty());
    let x = s.expire_and_log(at(12.0), |_| 0.0);
    assert_eq!(x.len(), 1);
    assert_eq!((x[0].kind, x[0].value), (EstimateKind::BufferBits, 5e6));
    assert_eq!(x[0].age, Duration::from_secs(12));
    // Reported once only.
    assert!(s.expire(at(20.0)).is_empty());
    // A new value lives again.
    s.accept(&e, at(20.0));
    assert_eq!(s.fresh(EstimateKind::BufferBits, at(25.0)), Some(5e6));
}

#[test]
fn store_for_mission_reads_max_age_and_mission_values() {
    let mut m = crate::config::Mission::from_toml_str(
        "name = \"t\"\n[site]\nsource = { lat_deg = 1.0, lon_deg = 2.0, alt_m = 0.0 }\n\
         destination = { distance_m = 1000.0, bearing_deg = 0.0 }\n[buffer]\ndelay_limit_slots = 5.0\n[estimates]\nmax_age_s = 4.5\n",
    )
    .unwrap();
    assert_eq!(
        EstimateStore::for_mission(&m).max_age(),
        Duration::from_secs_f64(4.5)
    );
    m.fso.visibility_km = 0.7;
    assert_eq!(mission_value(&m, EstimateKind::FsoVisibilityKm), 0.7);
    assert_eq!(
        mission_value(&m, EstimateKind::RfSnrDb),
        m.rf.reference_snr_db
    );
}

/// With signing on, what reaches the estimates is signed and from the vehicle's system:
/// an unsigned NAMED_VALUE_FLOAT claiming the vehicle's id and a signed one from another
/// system never become estimates; the signed one from the vehicle does.
#[tokio::test]
async fn signed_link_takes_estimates_only_signed_and_from_the_vehicle() {
    use crate::mavlink::transport::{Link, LinkConfig};
    use ::mavlink::{MAVLinkV2MessageRaw, SigningConfig, SigningData};
    let key = [9u8; 32];
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    drop(sock);
    let mut cfg = LinkConfig::new(format!("udpin:127.0.0.1:{port}"));
    cfg.signing_key = Some(key);
    cfg.target = Some((1, 1));
    let link = Link::connect(cfg).await.unwrap();
    let mut rx = link.subscribe();
    let signer = SigningData::from_config(SigningConfig::new(key, 0, true, false));
    let frame = |sys: u32, comp: u8, seq: u8, m: &MavMessage, signed: bool| {
        let h = MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: seq,
        };
        let mut raw = MAVLinkV2MessageRaw::new();
        if signed {
            raw.serialize_message_for_signing(h, m);
            signer.sign_message(&mut raw);
        } else {
            raw.serialize_message(h, m);
        }
        raw.raw_bytes().to_vec()
    };
    let hb = MavMessage::HEARTBEAT(::mavlink::dialects::common::HEARTBEAT_DATA {
        autopilot: ::mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        mavtype: ::mavlink::dialects::common::MavType::MAV_TYPE_QUADROTOR,
        ..Default::default()
    });
    let inj = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let to = ("127.0.0.1", port);
    inj.send_to(&frame(1, 1, 0, &hb, true), to).await.unwrap();
    link.wait_for_target(Duration::from_secs(5)).await.unwrap();
    let (_, unsigned) = nvf(1, 1, "FSO_VIS", 0.11);
    let (_, foreign) = nvf(2, 1, "FSO_VIS", 0.22);
    let (_, good) = nvf(1, 1, "FSO_VIS", 0.33);
    inj.send_to(&frame(1, 1, 1, &unsigned, false), to)
        .await
        .unwrap();
    inj.send_to(&frame(2, 1, 0, &foreign, true), to)
        .await
        .unwrap();
    inj.send_to(&frame(1, 1, 2, &good, true), to).await.unwrap();
    let mut got = Vec::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    while let Ok(Ok(m)) = tokio::time::timeout_at(deadline, rx.recv()).await {
        if let Ok(Some(e)) = from_received(&m.0, &m.1, 1, 1e9) {
            got.push(e.value);
            if (e.value - 0.33).abs() < 1e-6 {
                break;
            }
        }
    }
    assert_eq!(got.len(), 1, "{got:?}");
    assert!((got[0] - 0.33).abs() < 1e-6, "{got:?}");
    assert!(link.stats().unsigned_dropped >= 1, "{:?}", link.stats());
}

#[tokio::test]
async fn udp_listener_forwards_good_lines_and_skips_bad_ones() {
    let sock = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let addr = sock.local_addr().unwrap();
    let (tx, mut rx) = tokio::sync::mpsc::channel(8);
    let task = tokio::spawn(udp_listener(sock, 1e9, tx));
    let out = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    out.send_to(b"garbage\n{\"FSO_VIS\":0.3}\n", addr)
        .await
        .unwrap();
    let e = tokio::time::timeout(std::time::Duration::from_secs(5), rx.recv())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(e.kind, EstimateKind::FsoVisibilityKm);
    assert_eq!(e.source, EstimateSource::Udp);
    drop(rx);
    let _ = tokio::time::timeout(std::time::Duration::from_secs(5), task).await;
}
