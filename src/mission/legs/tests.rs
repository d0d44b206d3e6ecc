use super::*;
use std::collections::BTreeMap;
use std::f64::consts::PI;

fn straight(length_m: f64, speed_mps: f64) -> Leg {
    Leg {
        length_m,
        speed_mps,
        hold_s: 0.0,
        turn_alpha: PI,
    }
}

#[test]
fn brake_speed_by_hand() {
    // b = 4·3²/4 = 9, c = −2·3·30 = −180: (−9 + √(81 + 720)) / 2 = 9.6510.
    assert!((brake_speed(4.0, 3.0, 30.0, 0.0) - 9.651_0).abs() < 1e-3);
    // At the waypoint with 2 m/s to keep: PX4's formula keeps a 2a/j braking delay, so
    // with c = −4: (−9 + √97) / 2 = 0.4244.
    assert!((brake_speed(4.0, 3.0, 0.0, 2.0) - 0.424_4).abs() < 1e-3);
}

#[test]
fn corner_speed_by_hand() {
    // A right angle, 1.5 m/s², 2 m: √(1.5 · 2 · tan 45°) = √3.
    assert!((corner_speed(PI / 2.0, 1.5, 2.0) - 3f64.sqrt()).abs() < 1e-9);
    // Straight on: no limit worth the name.
    assert!(corner_speed(PI, 1.5, 2.0) > 100.0);
}

#[test]
fn no_drag_follows_the_jerk_limited_trajectory() {
    // 0 → 5 m/s at 3 m/s², 4 m/s³: 0.75 s of jerk each end, (5 − 2·1.125) / 3 = 0.917 s at
    // 3 m/s²; 2.417 s in all, covering 5 · 2.417 / 2 = 6.04 m. After it: x = 5 t − 6.04.
    let k = Px4Kinematics::default();
    let legs = [straight(300.0, 5.0)];
    let pred = px4_predict(&k, &legs, Px4State::start(0.0, 0.0, &k), 20.0);
    let at = |t: f64| pred[(t / DT).round() as usize - 1].2;
    for t in [5.0, 10.0, 20.0] {
        let want = 5.0 * t - 6.04;
        assert!(
            (at(t) - want).abs() < 0.5,
            "t = {t}: {} m, by hand {want} m",
            at(t)
        );
    }
}

#[test]
fn drag_makes_the_vehicle_lag_and_the_timing_commands_more() {
    let drag = Px4Kinematics {
        drag_per_s: 1.0,
        ..Px4Kinematics::default()
    };
    // Commanded 7.5 m/s against drag 1/s: well behind a 7.5 m/s vehicle after 10 s.
    let legs = [straight(400.0, 7.5)];
    let pred = px4_predict(&drag, &legs, Px4State::start(0.0, 0.0, &drag), 10.0);
    let s10 = pred.last().unwrap().2;
    assert!(s10 < 7.5 * 10.0 - 3.6 - 8.0, "{s10} m after 10 s");
    // Timed against a plan from rest at 2 m/s² to 7.5 m/s (3.75 s, 14.06 m), then cruising
    // (two 150 m legs): the first leg is commanded above 7.5 m/s to catch up, and the model
    // then stays within 5 m of the plan (it catches up, overshoots a little, settles).
    let plan = |t: f64| {
        if t < 3.75 {
            t * t
        } else {
            14.0625 + 7.5 * (t - 3.75)
        }
    };
    let mut legs = [straight(150.0, 0.0), straight(150.0, 0.0)];
    let window = |from: f64, to: f64, off: f64| -> Vec<(f64, f64)> {
        (1..=((to - from) * 4.0) as usize)
            .map(|j| {
                let t = from + j as f64 * 0.25;
                (t, plan(t) - off)
            })
            .collect()
    };
    let windows = [window(0.0, 21.6, 0.0), window(21.6, 41.6, 150.0)];
    let start = Px4State::start(0.0, 0.0, &drag);
    time_legs(&drag, &mut legs, &windows, start, 0.5);
    assert!(legs[0].speed_mps > 7.5, "{legs:?}");
    let pred = px4_predict(&drag, &legs, start, 39.0);
    for &(t, leg, s) in pred.iter() {
        let along = s + 150.0 * leg as f64;
        let bound = 5.0;
        assert!(
            (along - plan(t)).abs() < bound,
            "t = {t}: {along} m, plan {} m",
            plan(t)
        );
    }
}

#[test]
fn a_hold_stops_the_vehicle_for_its_time() {
    let k = Px4Kinematics::default();
    let legs = [
        Leg {
            hold_s: 5.0,
            ..straight(50.0, 5.0)
        },
        straight(50.0, 5.0),
    ];
    let pred = px4_predict(&k, &legs, Px4State::start(0.0, 0.0, &k), 40.0);
    let arrive = pred.iter().find(|p| 50.0 - p.2 < 2.0).unwrap().0;
    let leave = pred.iter().find(|p| p.1 == 1).unwrap().0;
    assert!((leave - arrive - 5.0).abs() < 0.05, "{arrive} → {leave}");
}

#[test]
fn start_lag_idles_first() {
    let k = Px4Kinematics::default();
    let pred = px4_predict(
        &k,
        &[straight(100.0, 5.0)],
        Px4State::start(-1.0, 0.0, &k),
        2.0,
    );
    assert!(pred.iter().filter(|p| p.0 <= 0.0).all(|p| p.2 == 0.0));
    assert!(pred.last().unwrap().2 > 0.0);
}

#[test]
fn params_from_the_vehicle_and_defaults() {
    let mut p = BTreeMap::new();
    p.insert("MPC_XY_VEL_MAX".to_string(), 10.0);
    p.insert("MPC_ACC_HOR".to_string(), 2.5);
    p.insert("MPC_JERK_AUTO".to_string(), -1.0); // invalid: default
    p.insert("SIH_KDV".to_string(), 2.0);
    p.insert("SIH_MASS".to_string(), 4.0);
    let k = Px4Kinematics::from_params(&p);
    assert_eq!(k.vel_max_mps, 10.0);
    assert_eq!(k.acc_mps2, 2.5);
    assert_eq!(k.jerk_mps3, 4.0);
    assert_eq!(k.drag_per_s, 0.5);
    assert_eq!(k.accept_radius_m, 2.0);
    assert_eq!(
        Px4Kinematics::from_params(&BTreeMap::new()),
        Px4Kinematics::default()
    );
    assert_eq!(k.command_cap_mps(), 9.0);
}

#[test]
fn straight_through_a_waypoint_keeps_the_speed() {
    // Collinear legs at 8 m/s (measured on PX4 1.14 SIH: no slow-down at such a waypoint): the
    // speed stays within 0.2 m/s of it across the switch.
    let k = Px4Kinematics::default();
    let legs = [
        straight(80.0, 8.0),
        straight(80.0, 8.0),
        straight(80.0, 8.0),
    ];
    let mut x = Px4State::start(0.0, 0.0, &k);
    let mut min_v = f64::INFINITY;
    while x.leg < 2 {
        px4_step(&k, &legs, &mut x);
        if x.t > 6.0 {
            min_v = min_v.min(x.v);
        }
    }
    assert!(min_v > 7.8, "{min_v} m/s");
}

#[test]
fn golden_section_finds_the_minimum_of_a_unimodal_function() {
    let x = super::golden_section_min(|x| (x - 2.0).powi(2), 0.0, 5.0, 40);
    assert!((x - 2.0).abs() < 1e-6, "{x}");
    // At a bound when the minimum lies outside the bracket.
    let x = super::golden_section_min(|x| x, 1.0, 3.0, 40);
    assert!((x - 1.0).abs() < 1e-6, "{x}");
}
