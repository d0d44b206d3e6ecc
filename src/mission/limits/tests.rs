use super::*;
use crate::config::Mission;
use crate::mission::synthetic::{plan_from_accelerations, transfer_accelerations};

fn mission() -> Mission {
    Mission::from_toml_str(
        r#"
name = "t"
[site]
source = { lat_deg = -35.363262, lon_deg = 149.165237, alt_m = 584.0 }
destination = { distance_m = 600.0, bearing_deg = 90.0 }
altitude_m = 20.0
[vehicle]
v_max_mps = 10.0
a_max_mps2 = 2.0
[planner]
scheme = "static"
"#,
    )
    .unwrap()
}

/// 0 → 10 m/s at 2 m/s², cruise, 10 → 0: ends ~ 350 m out.
fn plan(m: &Mission) -> Plan {
    let acc = transfer_accelerations(350.0, 10.0, 2.0, 1.0, 45, 0);
    plan_from_accelerations(m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc)
}

fn params(kv: &[(&str, f64)]) -> BTreeMap<String, f64> {
    kv.iter().map(|(k, v)| (k.to_string(), *v)).collect()
}

/// PX4 1.14 SIH defaults as read from the SITL (GF_ACTION decoded from its bytewise INT32).
fn px4_sih() -> VehicleLimits {
    VehicleLimits::from_params(
        Autopilot::Px4,
        &params(&[
            ("MPC_XY_VEL_MAX", 12.0),
            ("MPC_ACC_HOR", 3.0),
            ("MPC_Z_VEL_MAX_UP", 3.0),
            ("MPC_TILTMAX_AIR", 45.0),
            ("GF_ACTION", 2.0),
            ("GF_MAX_HOR_DIST", 0.0),
            ("GF_MAX_VER_DIST", 0.0),
            ("SIH_KDV", 1.0),
            ("SIH_MASS", 1.0),
        ]),
    )
}

#[test]
fn units_and_sources_per_autopilot() {
    let ap = VehicleLimits::from_params(
        Autopilot::Ardupilot,
        &params(&[
            ("WPNAV_SPEED", 1000.0),
            ("WPNAV_ACCEL", 250.0),
            ("WPNAV_SPEED_UP", 250.0),
            ("WPNAV_SPEED_DN", 150.0),
            ("ANGLE_MAX", 3000.0),
            ("FENCE_ENABLE", 1.0),
            ("FENCE_TYPE", 3.0),
            ("FENCE_RADIUS", 300.0),
            ("FENCE_ALT_MAX", 100.0),
        ]),
    );
    assert_eq!(ap.speed_xy.unwrap().si, 10.0);
    assert_eq!(ap.accel_xy.unwrap().si, 2.5);
    assert_eq!(ap.speed_down.unwrap().si, 1.5);
    assert_eq!(ap.tilt_max.unwrap().si, 30.0);
    assert_eq!(ap.fence.radius.unwrap().si, 300.0);
    assert_eq!(ap.climb_time_s(20.0), Some(8.0));
    // FENCE_TYPE 1: altitude only; disabled fence: nothing.
    let alt_only = VehicleLimits::from_params(
        Autopilot::Ardupilot,
        &params(&[
            ("FENCE_ENABLE", 1.0),
            ("FENCE_TYPE", 1.0),
            ("FENCE_RADIUS", 300.0),
            ("FENCE_ALT_MAX", 100.0),
        ]),
    );
    assert!(alt_only.fence.radius.is_none() && alt_only.fence.alt_max.is_some());
    let off = VehicleLimits::from_params(
        Autopilot::Ardupilot,
        &params(&[("FENCE_ENABLE", 0.0), ("FENCE_RADIUS", 300.0)]),
    );
    assert_eq!(off.fence, Fence::default());

    let px = px4_sih();
    assert_eq!(px.speed_xy.unwrap().param, "MPC_XY_VEL_MAX");
    assert_eq!(px.drag_per_s, 1.0);
    // GF_MAX_* = 0 means off even with GF_ACTION set.
    assert!(px.fence.radius.is_none() && px.fence.alt_max.is_none());
    // SIH at 45°: top speed g·tan45 / 1 = 9.81 m/s.
    assert!((px.top_speed_mps().unwrap() - G).abs() < 1e-9);
    // Unanswered parameters: no limit.
    let none = VehicleLimits::from_params(Autopilot::Px4, &BTreeMap::new());
    assert!(none.speed_xy.is_none() && none.tilt_max.is_none() && none.drag_per_s == 0.0);
}

#[test]
fn within_limits_passes_and_reports_peaks() {
    let m = mission();
    let p = plan(&m);
    let mut l = px4_sih();
    l.drag_per_s = 0.0; // no drag: 2 m/s² needs 11.5° of tilt
    let used = check_plan(&p, &l, None).unwrap();
    assert!((used.speed_mps - 10.0).abs() < 1e-6, "{used:?}");
    assert!((used.accel_mps2 - 2.0).abs() < 1e-6);
    assert!((used.tilt_deg - (2.0 / G).atan().to_degrees()).abs() < 1e-6);
}

#[test]
fn speed_accel_and_tilt_violations_name_the_parameters() {
    let m = mission();
    let p = plan(&m);
    let ap = VehicleLimits::from_params(
        Autopilot::Ardupilot,
        &params(&[
            ("WPNAV_SPEED", 500.0),
            ("WPNAV_ACCEL", 100.0),
            ("ANGLE_MAX", 3000.0),
        ]),
    );
    let e = check_plan(&p, &ap, None).unwrap_err();
    let whats: Vec<_> = e.violations.iter().map(|v| v.what).collect();
    assert_eq!(whats, ["speed", "acceleration"], "{e}");
    let s = e.to_string();
    assert!(
        s.contains("WPNAV_SPEED = 500") && s.contains("10.000 m/s"),
        "{s}"
    );
    assert!(
        s.contains("WPNAV_ACCEL = 100") && s.contains("1.000 m/s²"),
        "{s}"
    );
    // The SIH airframe: 10 m/s against 1 /s of drag plus 2 m/s² needs atan(12/g) = 50.7°.
    let e = check_plan(&p, &px4_sih(), None).unwrap_err();
    assert_eq!(e.violations.len(), 1, "{e}");
    let v = &e.violations[0];
    assert_eq!(v.what, "tilt");
    assert!(
        (v.needed - (12.0 / G).atan().to_degrees()).abs() < 0.05,
        "{v}"
    );
    assert!(
        v.source.contains("MPC_TILTMAX_AIR = 45") && v.source.contains("SIH_KDV"),
        "{v}"
    );
}

#[test]
fn fence_radius_and_ceiling() {
    let m = mission();
    let p = plan(&m);
    let px = VehicleLimits::from_params(
        Autopilot::Px4,
        &params(&[
            ("GF_ACTION", 1.0),
            ("GF_MAX_HOR_DIST", 200.0),
            ("GF_MAX_VER_DIST", 15.0),
        ]),
    );
    let home = HomeInPlan {
        xy_m: [0.0, 0.0],
        flight_height_m: 20.0,
    };
    let e = check_plan(&p, &px, Some(home)).unwrap_err();
    assert_eq!(e.violations.len(), 2, "{e}");
    let r = &e.violations[0];
    assert!(r.needed > 340.0 && r.allowed == 200.0, "{r}");
    assert!(r.source.contains("GF_MAX_HOR_DIST = 200") && r.source.contains("GF_ACTION = 1"));
    assert!(e.violations[1].to_string().contains("GF_MAX_VER_DIST = 15"));
    // Home half-way along the path: the farthest slot is ~175 m away, inside 200 m.
    let mid = HomeInPlan {
        xy_m: [175.0, 0.0],
        flight_height_m: 10.0,
    };
    let used = check_plan(&p, &px, Some(mid)).unwrap();
    assert!(used.home_distance_m < 200.0, "{used:?}");
    // Without a home the fence is not checked.
    assert!(check_plan(&p, &px, None).is_ok());
}

#[test]
fn clamp_lowers_to_the_vehicle_and_the_clamped_plan_passes() {
    let c = clamp(10.0, 2.0, &px4_sih(), true);
    // 45° at 1 /s of drag: V_max ≤ (g − 2) / 1.
    assert!((c.v_max_mps - (G - 2.0)).abs() < 1e-9, "{c:?}");
    assert_eq!(c.a_max_mps2, 2.0);
    assert_eq!(c.changes.len(), 1);
    assert!(
        c.changes[0].contains("MPC_TILTMAX_AIR = 45"),
        "{:?}",
        c.changes
    );
    // A plan at the clamped limits passes the check.
    let m = mission();
    let acc = transfer_accelerations(300.0, c.v_max_mps, c.a_max_mps2, 1.0, 45, 0);
    let p = plan_from_accelerations(&m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc);
    check_plan(&p, &px4_sih(), None).unwrap();
    // ArduCopter: WPNAV_SPEED / WPNAV_ACCEL lower; never raised.
    let ap = VehicleLimits::from_params(
        Autopilot::Ardupilot,
        &params(&[("WPNAV_SPEED", 500.0), ("WPNAV_ACCEL", 250.0)]),
    );
    let c = clamp(10.0, 2.0, &ap, true);
    assert_eq!((c.v_max_mps, c.a_max_mps2), (5.0, 2.0));
    assert!(c.changes[0].contains("WPNAV_SPEED = 500"));
}

#[test]
fn clamp_for_px4_mission_mode_lowers_v_max_to_the_fastest_leg() {
    // PX4 without drag: MPC_XY_VEL_MAX = 12, the mission's legs at most 0.9 × 12 m/s.
    let px = VehicleLimits::from_params(
        Autopilot::Px4,
        &params(&[("MPC_XY_VEL_MAX", 12.0), ("MPC_ACC_HOR", 3.0)]),
    );
    let guided = clamp(50.0, 5.0, &px, false);
    assert_eq!((guided.v_max_mps, guided.a_max_mps2), (12.0, 3.0));
    let mission = clamp(50.0, 5.0, &px, true);
    assert!((mission.v_max_mps - 10.8).abs() < 1e-9, "{mission:?}");
    assert_eq!(mission.changes.len(), 3, "{:?}", mission.changes);
    assert!(
        mission.changes[2].contains("12 -> 10.800 m/s (0.9·MPC_XY_VEL_MAX"),
        "{:?}",
        mission.changes
    );
    // Already below the cap: nothing more.
    assert_eq!(clamp(8.0, 2.0, &px, true).changes.len(), 0);
    // ArduCopter's mission legs are not capped below WPNAV_SPEED.
    let ap = VehicleLimits::from_params(Autopilot::Ardupilot, &params(&[("WPNAV_SPEED", 1000.0)]));
    assert_eq!(clamp(50.0, 2.0, &ap, true).v_max_mps, 10.0);
}

#[test]
fn a_plan_above_px4s_fastest_mission_leg_is_named_but_within_arducopters() {
    // The 10 m/s plan against MPC_XY_VEL_MAX = 10 (legs at most 9 m/s) and 12 (10.8 m/s).
    let m = mission();
    let p = plan(&m);
    let px = |v: f64| {
        VehicleLimits::from_params(
            Autopilot::Px4,
            &params(&[("MPC_XY_VEL_MAX", v), ("MPC_ACC_HOR", 3.0)]),
        )
    };
    let used = check_plan(&p, &px(10.0), None).unwrap();
    let w = mission_leg_cap_exceeded(&used, &px(10.0)).expect("above 9 m/s");
    assert!(w.contains("0.9·MPC_XY_VEL_MAX = 9.000 m/s"), "{w}");
    let used = check_plan(&p, &px(12.0), None).unwrap();
    assert_eq!(mission_leg_cap_exceeded(&used, &px(12.0)), None);
    let ap = VehicleLimits::from_params(Autopilot::Ardupilot, &params(&[("WPNAV_SPEED", 1000.0)]));
    let used = check_plan(&p, &ap, None).unwrap();
    assert_eq!(mission_leg_cap_exceeded(&used, &ap), None);
}
