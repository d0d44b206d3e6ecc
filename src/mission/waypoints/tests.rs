use super::*;
use crate::mission::synthetic::{plan_from_accelerations, transfer_accelerations};

fn mission(extra: &str) -> Mission {
    Mission::from_toml_str(&format!(
        r#"
name = "t"
[site]
source = {{ lat_deg = 45.695, lon_deg = -118.841, alt_m = 450.0 }}
destination = {{ distance_m = 2000.0, bearing_deg = 90.0 }}
[planner]
scheme = "static"
{extra}
"#
    ))
    .unwrap()
}

/// The mission's options with constant-speed legs (the time-aware simplification these tests
/// are about; ArduPilot's default is its S-curve model).
fn constant_speed(m: &Mission, plan: &Plan) -> MissionOptions {
    MissionOptions {
        kinematics: LegKinematics::ConstantSpeed,
        ..MissionOptions::from_mission(m, plan)
    }
}

/// Hover, accelerate to 30 m/s along x, cruise, brake, hover; then a circular arc.
fn curvy_plan(m: &Mission) -> Plan {
    let mut acc = transfer_accelerations(1500.0, 30.0, 5.0, 1.0, 80, 5);
    // A turn: at ~0 speed we are hovering; kick sideways and orbit with |a| = v²/r.
    let v = 20.0_f64;
    let r = 200.0_f64;
    let w = v / r;
    // Ramp to v along +y in 4 slots, then centripetal acceleration.
    for _ in 0..4 {
        acc.push([0.0, 5.0]);
    }
    for k in 0..40 {
        let th = w * k as f64;
        // Velocity direction rotates from +y toward -x; acceleration points inward.
        acc.push([-(v * w) * th.cos(), -(v * w) * th.sin()]);
    }
    plan_from_accelerations(m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc)
}

#[test]
fn every_sample_within_tolerance_and_timing_kept() {
    let m = mission("");
    let plan = curvy_plan(&m);
    let mp = build_mission(&plan, &constant_speed(&m, &plan)).unwrap();
    assert!(
        mp.worst_deviation_m <= m.mission.tolerance_m,
        "{}",
        mp.worst_deviation_m
    );
    // Much fewer waypoints than slots, but more than two (there is a turn).
    assert!(
        mp.waypoints.len() > 3 && mp.waypoints.len() < plan.slots.len() / 3,
        "{}",
        mp.waypoints.len()
    );
    for s in &plan.slots {
        let d = dist([s.x_m, s.y_m], mp.legs_position(s.t_s));
        assert!(d <= m.mission.tolerance_m + 1e-9, "slot {}: {d}", s.n);
    }
    // Arrival times are slot times, increasing; every waypoint on its slot's position.
    for w in mp.waypoints.windows(2) {
        assert!(w[1].arrival_s > w[0].departure_s() - 1e-9);
    }
    for w in &mp.waypoints[1..] {
        let s = &plan.slots[w.slot.unwrap()];
        assert_eq!(w.arrival_s, s.t_s);
        assert!(dist([w.x_m, w.y_m], [s.x_m, s.y_m]) < 1e-9);
        assert!(w.speed_mps <= m.vehicle.v_max_mps);
    }
    // The hover at the start is a hold on the start waypoint.
    assert!(mp.waypoints[0].hold_s >= 4.0, "{:?}", mp.waypoints[0]);
}

#[test]
fn tighter_tolerance_gives_more_waypoints_and_stays_within() {
    let plan = curvy_plan(&mission(""));
    let mut counts = vec![];
    for tol in [20.0, 5.0, 1.0] {
        let m = mission(&format!("[mission]\ntolerance_m = {tol}"));
        let mp = build_mission(&plan, &constant_speed(&m, &plan)).unwrap();
        assert!(
            mp.worst_deviation_m <= tol,
            "tol {tol}: {}",
            mp.worst_deviation_m
        );
        counts.push(mp.waypoints.len());
    }
    assert!(counts[0] < counts[1] && counts[1] < counts[2], "{counts:?}");
}

#[test]
fn impossible_tolerance_names_slot_and_deviation() {
    let m = mission("[mission]\ntolerance_m = 0.01");
    let plan = curvy_plan(&m);
    let e = build_mission(&plan, &constant_speed(&m, &plan)).unwrap_err();
    match &e {
        WaypointError::Tolerance {
            slot, deviation_m, ..
        } => {
            assert!(*deviation_m > 0.01);
            // The first slots hover: the failure is where the plan first accelerates.
            assert!(*slot >= 5, "{e}");
        }
        other => panic!("{other}"),
    }
    assert!(e.to_string().contains("slot"), "{e}");
}

#[test]
fn item_layout_ardupilot_and_px4() {
    let m = mission("");
    let plan = curvy_plan(&m);
    let mut opts = constant_speed(&m, &plan);
    let ap = build_mission(&plan, &opts).unwrap();
    assert_eq!(ap.items[0].frame, MavFrame::MAV_FRAME_GLOBAL);
    assert_eq!(ap.items[0].current, 1);
    assert_eq!(ap.items[1].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
    assert_eq!(ap.items[1].z, 100.0);
    assert_eq!(ap.items[2].command, MavCmd::MAV_CMD_NAV_WAYPOINT);
    assert_eq!(ap.items[3].command, MavCmd::MAV_CMD_DO_CHANGE_SPEED);
    assert_eq!(ap.items[3].frame, MavFrame::MAV_FRAME_MISSION);
    assert_eq!(ap.items.len(), 3 + 2 * (ap.waypoints.len() - 1));
    for (i, it) in ap.items.iter().enumerate() {
        assert_eq!(it.seq as usize, i);
    }
    for w in &ap.waypoints {
        let it = &ap.items[w.seq as usize];
        assert_eq!(it.command, MavCmd::MAV_CMD_NAV_WAYPOINT);
        assert_eq!(it.frame, WAYPOINT_FRAME);
        assert_eq!(it.param1, w.hold_s as f32);
        if let Some(s) = w.speed_seq {
            assert_eq!(ap.items[s as usize].param2, w.speed_mps as f32);
            assert_eq!(s + 1, w.seq);
        }
    }
    assert!(
        ap.items.iter().all(|i| !i.param4.is_nan()),
        "ArduPilot: no NaN yaw"
    );
    opts.autopilot = Autopilot::Px4;
    opts.takeoff = false;
    let px = build_mission(&plan, &opts).unwrap();
    assert!(px
        .waypoints
        .iter()
        .all(|w| px.items[w.seq as usize].param4.is_nan()));
    assert_eq!(px.items[0].command, MavCmd::MAV_CMD_NAV_WAYPOINT);
    assert_eq!(px.items[0].frame, WAYPOINT_FRAME);
    assert_eq!(px.items.len(), ap.items.len() - 2);
}

#[test]
fn relative_altitude_follows_home() {
    let m = mission("");
    let plan = curvy_plan(&m);
    let mut opts = constant_speed(&m, &plan);
    opts.home.alt_m += 12.0; // home 12 m above S: fly 12 m less above home
    let mp = build_mission(&plan, &opts).unwrap();
    assert!(mp
        .waypoints
        .iter()
        .all(|w| (w.rel_alt_m - 88.0).abs() < 1e-6));
}

#[test]
fn start_mid_plan_and_next_seq() {
    let m = mission("");
    let plan = curvy_plan(&m);
    let full = build_mission(&plan, &constant_speed(&m, &plan)).unwrap();
    // next_seq: during the start hover, the start waypoint; mid-leg, the leg's speed item.
    assert_eq!(full.next_seq(1.0), full.waypoints[0].seq);
    let w2 = full.waypoints[2];
    let t = 0.5 * (full.waypoints[1].departure_s() + w2.arrival_s);
    assert_eq!(full.next_seq(t), w2.speed_seq.unwrap());
    assert_eq!(full.next_seq(1e9), full.waypoints.last().unwrap().seq);

    let mut opts = constant_speed(&m, &plan);
    opts.start_s = 37.25;
    opts.takeoff = false;
    let re = build_mission(&plan, &opts).unwrap();
    let w0 = re.waypoints[0];
    assert_eq!(w0.arrival_s, 37.25);
    let k = plan.sample(37.25);
    assert!(dist([w0.x_m, w0.y_m], k.pos) < 1e-9);
    assert!(re.worst_deviation_m <= m.mission.tolerance_m);
    assert!(re.waypoints.iter().all(|w| w.arrival_s >= 37.25));

    opts.start_s = 1e4;
    assert!(matches!(
        build_mission(&plan, &opts),
        Err(WaypointError::StartOutsidePlan { .. })
    ));
}

#[test]
fn ardupilot_holds_are_whole_seconds_from_a_fractional_start() {
    let m = mission("");
    let plan = curvy_plan(&m);
    let mut opts = constant_speed(&m, &plan);
    opts.start_s = 0.4; // inside the first hover
    opts.takeoff = false;
    let ap = build_mission(&plan, &opts).unwrap();
    assert!(ap.waypoints[0].hold_s >= 3.0, "{:?}", ap.waypoints[0]);
    for w in &ap.waypoints {
        assert_eq!(w.hold_s.fract(), 0.0, "{w:?}");
        assert_eq!(ap.items[w.seq as usize].param1.fract(), 0.0);
    }
    assert!(
        ap.worst_deviation_m <= m.mission.tolerance_m,
        "{}",
        ap.worst_deviation_m
    );
    opts.autopilot = Autopilot::Px4;
    let px = build_mission(&plan, &opts).unwrap();
    assert!(
        (px.waypoints[0].hold_s.fract() - 0.6).abs() < 1e-9,
        "{:?}",
        px.waypoints[0]
    );
}

#[test]
fn static_hover_is_one_waypoint_with_the_whole_hold() {
    let m = mission("");
    let plan = plan_from_accelerations(&m, 0.0, [700.0, 0.0], [0.0, 0.0], &vec![[0.0, 0.0]; 200]);
    let mp = build_mission(&plan, &constant_speed(&m, &plan)).unwrap();
    assert_eq!(mp.waypoints.len(), 1);
    assert_eq!(mp.waypoints[0].hold_s, 200.0);
    assert_eq!(mp.worst_deviation_m, 0.0);
}

#[test]
fn a_departure_is_reached_along_the_first_leg_moving_forward() {
    let d = Departure {
        from_m: [0.0, 0.0],
        dir: [1.0, 0.0],
        distance_m: 1.5,
        plan_time_s: 1.05,
    };
    assert!(d.reached([1.6, 0.3], [1.0, 0.0], 5.0));
    // Not yet 1.5 m out; beside the leg; moving back towards the start; far past it.
    assert!(!d.reached([1.2, 0.0], [1.0, 0.0], 5.0));
    assert!(!d.reached([2.0, 6.0], [1.0, 0.0], 5.0));
    assert!(!d.reached([2.0, 0.0], [-1.0, 0.0], 5.0));
    assert!(!d.reached([9.0, 0.0], [1.0, 0.0], 5.0));
}

#[test]
fn a_px4_mission_that_takes_off_gets_a_clock_delay_that_cuts_the_models_error() {
    // A straight 40 s flight from rest at A_max = 2 m/s² to 7.5 m/s (as daemon-short-px4).
    let m = mission("[vehicle]\nv_max_mps = 7.5\na_max_mps2 = 2.0\n[mission]\nautopilot = \"px4\"");
    let acc = transfer_accelerations(300.0, 7.5, 2.0, 1.0, 40, 0);
    let plan = plan_from_accelerations(&m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc);
    let px4 = |delay: bool| {
        let k = crate::mission::legs::Px4Kinematics {
            drag_per_s: 1.0,
            ..Default::default()
        };
        let opts = MissionOptions {
            kinematics: LegKinematics::Px4(k),
            takeoff: delay,
            ..MissionOptions::from_mission(&m, &plan)
        };
        build_mission(&plan, &opts).unwrap()
    };
    let with = px4(true);
    assert!(
        with.clock_delay_s > 0.2 && with.clock_delay_s < 3.0,
        "{}",
        with.clock_delay_s
    );
    let dep = with.departure.expect("departure");
    assert_eq!(dep.dir, [1.0, 0.0]);
    assert!((dep.distance_m - 1.5).abs() < 1e-12);
    // Without a takeoff (the vehicle already at the start): no delay, no departure point.
    let without = px4(false);
    assert_eq!(without.clock_delay_s, 0.0);
    assert!(without.departure.is_none());
    assert!(with.mean_deviation_m < 2.0, "{}", with.mean_deviation_m);
}

#[test]
fn an_arducopter_mission_that_takes_off_gets_a_clock_delay_that_cuts_the_models_error() {
    // A straight 40 s flight from rest at A_max = 2 m/s² to 10 m/s (as daemon-short): the
    // S-curve from rest (WPNAV_JERK 1 m/s³) cannot keep up with the plan's start at A_max and
    // the 10 m/s legs cannot make it up.
    let m = mission(
        "[vehicle]\nv_max_mps = 10.0\na_max_mps2 = 2.0\n[mission]\nautopilot = \"ardupilot\"",
    );
    let acc = transfer_accelerations(300.0, 10.0, 2.0, 1.0, 40, 0);
    let plan = plan_from_accelerations(&m, 0.0, [0.0, 0.0], [0.0, 0.0], &acc);
    let ac = |takeoff: bool| {
        let opts = MissionOptions {
            kinematics: LegKinematics::ArduCopter(Default::default()),
            takeoff,
            ..MissionOptions::from_mission(&m, &plan)
        };
        build_mission(&plan, &opts).unwrap()
    };
    let with = ac(true);
    let without = ac(false);
    // 1.17 s for the model less the first leg's 0.5 s head start (AcKinematics::start_lead_s).
    assert!(
        with.clock_delay_s > 0.2 && with.clock_delay_s < 3.0 - 0.5,
        "{}",
        with.clock_delay_s
    );
    assert_eq!(without.clock_delay_s, 0.0);
    assert!(without.departure.is_none() && with.departure.is_none());
    // The delay lets the modelled vehicle fly the plan closer than starting the clock at once.
    assert!(
        with.mean_deviation_m < 0.6 * without.mean_deviation_m,
        "{} vs {}",
        with.mean_deviation_m,
        without.mean_deviation_m
    );
}
