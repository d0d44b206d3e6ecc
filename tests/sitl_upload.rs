//! `skyrelay upload` against the real autopilots (ArduCopter 4.5.7 and PX4 1.14 SITL from
//! `../shared/sitl`, see tests/common/sitl.rs): a 101-item QGC WPL file, uploaded and verified
//! by skyrelay, and the vehicle, asked on the test's own second link (MISSION_REQUEST_LIST),
//! confirms it now holds that many items.

mod common;

use common::sitl::*;
use std::time::Duration;

/// 101 items: item 0 at home (ArduPilot's home slot), 100 NAV_WAYPOINTs 5 m apart eastward
/// at 20 m above home.
fn write_wpl(path: &std::path::Path, home: &skyrelay::config::Geodetic) {
    let mut s = String::from("QGC WPL 110\n");
    s.push_str(&format!(
        "0\t1\t0\t16\t0\t0\t0\t0\t{:.7}\t{:.7}\t{:.2}\t1\n",
        home.lat_deg, home.lon_deg, home.alt_m
    ));
    let m_per_deg_lon = 111_320.0 * home.lat_deg.to_radians().cos();
    for k in 1..=100 {
        let lon = home.lon_deg + 5.0 * k as f64 / m_per_deg_lon;
        s.push_str(&format!(
            "{k}\t0\t3\t16\t0\t0\t0\t0\t{:.7}\t{lon:.7}\t20.00\t1\n",
            home.lat_deg
        ));
    }
    std::fs::write(path, s).expect("write WPL");
}

fn upload_waypoints(stack: Stack, test: &str) {
    let mission = load_mission(&short_mission_file());
    let home = mission.site.source;
    let Some(sitl) = Sitl::start(stack, home, test) else {
        return;
    };
    let link = sitl.link(skyrelay::mission::geo::LocalFrame::from_mission(&mission));
    link.wait_ready(&sitl);
    let dir = tempfile::tempdir().unwrap();
    let wp = dir.path().join("m.waypoints");
    write_wpl(&wp, &home);
    let wp_s = wp.display().to_string();
    let url = sitl.daemon_url();
    let out = common::run_skyrelay(
        &["upload", "--waypoints", &wp_s, "--connect", &url, "--json"],
        Duration::from_secs(90),
    );
    assert!(
        out.success(),
        "{test}: upload failed: {out:?}\n{}",
        sitl.log_tail(20)
    );
    let j: serde_json::Value = serde_json::from_str(out.stdout.trim()).expect("one JSON object");
    assert_eq!(j["ok"], true, "{j}");
    assert_eq!(j["verified"], true, "{j}");
    assert_eq!(j["items"], 101, "{j}");
    println!(
        "SITL-UPLOAD stack={} items=101 seconds={} retries={}",
        stack.name(),
        j["seconds"],
        j["retries"]
    );
    // The vehicle's own word, asked on the test's link: it holds all 101 items.
    let n = link.mission_count();
    assert_eq!(
        n,
        Some(101),
        "{test}: the vehicle's MISSION_COUNT after the upload"
    );
}

#[test]
fn sitl_arducopter_upload_waypoints_verified() {
    upload_waypoints(
        Stack::ArduCopter,
        "sitl_arducopter_upload_waypoints_verified",
    );
}

#[test]
fn sitl_px4_upload_waypoints_verified() {
    upload_waypoints(Stack::Px4, "sitl_px4_upload_waypoints_verified");
}

/// `skyrelay upload MISSION.toml`: the planned mission (NAV_TAKEOFF, DO_CHANGE_SPEED and
/// timed NAV_WAYPOINTs), verified by skyrelay's read-back; the vehicle, asked on the test's
/// link, holds as many items as skyrelay reports.
fn upload_planned(stack: Stack, test: &str) {
    let mission_file = short_mission_file();
    let mission = load_mission(&mission_file);
    let Some(sitl) = Sitl::start(stack, mission.site.source, test) else {
        return;
    };
    let link = sitl.link(skyrelay::mission::geo::LocalFrame::from_mission(&mission));
    link.wait_ready(&sitl);
    let url = sitl.daemon_url();
    let out = common::run_skyrelay(
        &["upload", &mission_file, "--connect", &url, "--json"],
        Duration::from_secs(90),
    );
    assert!(
        out.success(),
        "{test}: upload failed: {out:?}\n{}",
        sitl.log_tail(20)
    );
    let j: serde_json::Value = serde_json::from_str(out.stdout.trim()).expect("one JSON object");
    assert_eq!(j["ok"], true, "{j}");
    assert_eq!(j["verified"], true, "{j}");
    let items = j["items"].as_u64().expect("items") as u16;
    assert!(items >= 5, "{j}");
    println!(
        "SITL-UPLOAD stack={} mission=daemon-short items={items} seconds={}",
        stack.name(),
        j["seconds"]
    );
    assert_eq!(
        link.mission_count(),
        Some(items),
        "{test}: the vehicle's MISSION_COUNT"
    );
}

#[test]
fn sitl_arducopter_upload_planned_mission_verified() {
    upload_planned(
        Stack::ArduCopter,
        "sitl_arducopter_upload_planned_mission_verified",
    );
}

#[test]
fn sitl_px4_upload_planned_mission_verified() {
    upload_planned(Stack::Px4, "sitl_px4_upload_planned_mission_verified");
}
