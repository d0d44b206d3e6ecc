use super::super::scurve::{JerkLimits, LegProfile, Ramp};
use super::*;

fn straight(length_m: f64, speed_mps: f64) -> Leg {
    Leg {
        length_m,
        speed_mps,
        hold_s: 0.0,
        turn_alpha: PI,
    }
}

fn sitl_limits() -> JerkLimits {
    let k = AcKinematics::default();
    JerkLimits {
        jerk: k.jerk_mps3,
        snap: k.snap_mps4,
        accel: k.accel_mps2,
    }
}

#[test]
fn defaults_are_arducopter_4_5_7s() {
    let k = AcKinematics::default();
    assert_eq!(k.speed_mps, 10.0);
    assert_eq!(k.accel_mps2, 2.5);
    assert_eq!(k.jerk_mps3, 1.0);
    assert_eq!(k.radius_m, 2.0);
    // ½ · 1 · π / (2 · 0.15): the attitude time constant, not ATC_ACCEL_*_MAX, limits it.
    assert!((k.snap_mps4 - 0.5 * PI / 0.3).abs() < 1e-9);
}

/// AP_Math `stopping_distance` by hand (PSC_POSXY_P 1/s, WPNAV_ACCEL 2.5 m/s²): below
/// accel/p = 2.5 m/s the linear part v/p, above it ½·a/p² + v²/2a.
#[test]
fn the_stopping_point_is_ardupilots() {
    assert!((stopping_distance(2.0, 1.0, 2.5) - 2.0).abs() < 1e-12);
    assert!((stopping_distance(8.0, 1.0, 2.5) - (1.25 + 64.0 / 5.0)).abs() < 1e-12);
    assert!((stopping_distance(4.0, 0.0, 2.0) - 4.0).abs() < 1e-12);
    assert!((stopping_distance(4.0, 2.0, 0.0) - 2.0).abs() < 1e-12);
    assert_eq!(stopping_distance(4.0, 0.0, 0.0), 0.0);
    let k = AcKinematics::default();
    assert_eq!(k.pos_p, 1.0);
    // 8 m/s along (0.6, 0.8): 14.05 m along the velocity.
    let sp = k.stopping_point([10.0, -5.0], [4.8, 6.4]);
    assert!((sp[0] - (10.0 + 0.6 * 14.05)).abs() < 1e-9, "{sp:?}");
    assert!((sp[1] - (-5.0 + 0.8 * 14.05)).abs() < 1e-9, "{sp:?}");
    assert_eq!(k.stopping_point([3.0, 4.0], [0.0, 0.0]), [3.0, 4.0]);
}

/// The restart's settling time and the S-curve start's lag behind an A_max start, by hand
/// (4.5.7's defaults: WPNAV_ACCEL 2.5 m/s², PSC_POSXY_P 1/s, jerk 1 m/s³).
#[test]
fn a_restart_settles_and_a_start_from_rest_lags() {
    let k = AcKinematics::default();
    assert!((k.restart_settle_s(9.8) - (7.3 / 2.5 + 1.0)).abs() < 1e-12);
    assert!((k.restart_settle_s(2.0) - 1.0).abs() < 1e-12);
    assert_eq!(k.restart_settle_s(0.0), 0.0);
    let ramp = Ramp::new(0.0, 10.0, &sitl_limits());
    let lag = k.start_lag_s(10.0, 2.0);
    assert!(
        (lag - (0.5 * ramp.duration() + 0.25 - 2.5)).abs() < 1e-12,
        "{lag}"
    );
    // A 6.5-7 s ramp to 10 m/s: about a second behind a plan at 2 m/s².
    assert!(lag > 0.6 && lag < 1.6, "{lag}");
    // Capped at WPNAV_SPEED; never negative (a plan slower off the mark than the autopilot).
    assert_eq!(k.start_lag_s(20.0, 2.0), lag);
    assert_eq!(k.start_lag_s(1.0, 0.01), 0.0);
}

#[test]
fn params_in_arducopters_units() {
    let p: BTreeMap<String, f64> = [
        ("WPNAV_SPEED", 600.0),
        ("WPNAV_ACCEL", 100.0),
        ("WPNAV_JERK", 5.0),
        ("WPNAV_RADIUS", 500.0),
        ("ATC_RATE_R_MAX", 10.0), // deg/s: 10·π/180·g = 1.71 m/s³ < WPNAV_JERK
        ("ATC_RATE_P_MAX", 0.0),  // 0: no limit
        ("ATC_INPUT_TC", 0.05),   // below the 0.1 s floor
        ("PSC_POSXY_P", 1.5),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let k = AcKinematics::from_params(&p);
    assert_eq!(k.speed_mps, 6.0);
    assert_eq!(k.accel_mps2, 1.0);
    assert_eq!(k.radius_m, 5.0);
    assert_eq!(k.pos_p, 1.5);
    let j = 10f64.to_radians() * 9.80665;
    assert!((k.jerk_mps3 - j).abs() < 1e-9, "{}", k.jerk_mps3);
    assert!((k.snap_mps4 - 0.5 * j * PI / 0.2).abs() < 1e-9);
    // Unanswered or nonsense values keep the defaults.
    let bad: BTreeMap<String, f64> = [("WPNAV_SPEED".to_string(), f64::NAN)].into();
    assert_eq!(AcKinematics::from_params(&bad), AcKinematics::default());
}

#[test]
fn a_ramp_reaches_its_speed_within_its_limits() {
    let lim = sitl_limits();
    for (v0, v1) in [(0.0, 4.0), (4.0, 10.0), (10.0, 0.0), (3.0, 3.2)] {
        let r = Ramp::new(v0, v1, &lim);
        let d = r.duration();
        assert!(
            (r.at(d).0 - v1).abs() < 1e-6,
            "{v0}->{v1}: ends at {}",
            r.at(d).0
        );
        // Point-symmetric: half-way in time, half-way in speed.
        assert!((r.at(0.5 * d).0 - 0.5 * (v0 + v1)).abs() < 1e-6);
        assert!((r.at(d).1 - r.distance()).abs() < 1e-6);
        // Acceleration within WPNAV_ACCEL, jerk within the jerk limit.
        let h = 1e-3;
        let acc: Vec<f64> = (0..(d / h) as usize)
            .map(|i| (r.at((i + 1) as f64 * h).0 - r.at(i as f64 * h).0) / h)
            .collect();
        assert!(
            acc.iter().all(|a| a.abs() <= lim.accel + 1e-3),
            "{v0}->{v1}"
        );
        assert!(acc
            .windows(2)
            .all(|w| ((w[1] - w[0]) / h).abs() <= lim.jerk * 1.01 + 1e-6));
    }
    // 0 -> 10 m/s at 1 m/s³ and 2.5 m/s²: 10 / 2.5 + 2.5 / 1 = 6.5 s, plus the snap's
    // raised-cosine rise tj = 1 · π / (2 · 5.236) = 0.3 s; 5 m/s on average.
    let r = Ramp::new(0.0, 10.0, &lim);
    assert!((r.duration() - 6.8).abs() < 1e-9, "{}", r.duration());
    assert!((r.distance() - 34.0).abs() < 1e-9);
}

#[test]
fn a_short_leg_lowers_its_speed_as_measured_on_sitl() {
    // ArduCopter 4.5.7 SITL flew the 16 m leg commanded 4 m/s at 3.79 m/s at most.
    let p = LegProfile::new(16.0, 4.0, 4.0, &sitl_limits());
    assert!((p.cruise() - 3.79).abs() < 0.03, "{}", p.cruise());
    assert!((p.at(p.end()).1 - 16.0).abs() < 1e-6);
    // A long leg keeps the commanded speed.
    let p = LegProfile::new(300.0, 10.0, 10.0, &sitl_limits());
    assert!((p.cruise() - 10.0).abs() < 1e-9);
    assert!((p.at(p.end()).1 - 300.0).abs() < 1e-6);
}

/// The model's target speed at each DT (model time 0 = departure).
fn speeds(k: &AcKinematics, legs: &[Leg], approach: f64, until: f64) -> Vec<(f64, usize, f64)> {
    let mut x = AcState::depart(k, legs, approach, PI);
    let mut out = Vec::new();
    let mut prev = x.s();
    while x.t < until && !x.done {
        ac_step(k, legs, &mut x);
        let s = x.s();
        let ds = if out.last().is_some_and(|o: &(f64, usize, f64)| o.1 != x.leg) {
            out.last().map_or(0.0, |o| o.2) * DT
        } else {
            s - prev
        };
        out.push((x.t, x.leg, ds / DT));
        prev = s;
    }
    out
}

#[test]
fn the_sitl_flight_of_the_old_mission() {
    // The daemon's constant-speed mission for daemon-short, flown on ArduCopter 4.5.7 SITL
    // (home 0.63 m from the start waypoint): MISSION_CURRENT moved from the 16 m leg to the
    // next 5.69 s after the vehicle left the start waypoint, the speed stayed 3.8-4.0 m/s
    // until 2.7 s after that switch, then rose to 9.9 m/s over about 5.5 s.
    let k = AcKinematics::default();
    let legs = [straight(16.0, 4.0), straight(368.4, 9.957)];
    let v = speeds(&k, &legs, 0.65, 40.0);
    let switch = v.iter().find(|o| o.1 == 1).map(|o| o.0).unwrap();
    assert!((switch - 5.69).abs() < 0.4, "switch at {switch}");
    let at = |t: f64| v[(t / DT).round() as usize - 1].2;
    for dt in [0.5, 1.5, 2.3] {
        assert!(
            (at(switch + dt) - 3.9).abs() < 0.25,
            "{} at +{dt}",
            at(switch + dt)
        );
    }
    assert!(
        at(switch + 5.0) > 7.0 && at(switch + 5.0) < 9.5,
        "{}",
        at(switch + 5.0)
    );
    assert!((at(switch + 9.0) - 9.957).abs() < 0.05);
}

#[test]
fn straight_fast_waypoints_keep_the_speed() {
    let k = AcKinematics::default();
    let legs = [
        straight(100.0, 8.0),
        straight(100.0, 8.0),
        straight(100.0, 8.0),
    ];
    let v = speeds(&k, &legs, 0.0, 60.0);
    let cruise: Vec<f64> = v
        .iter()
        .filter(|o| o.0 > 10.0 && o.0 < 25.0)
        .map(|o| o.2)
        .collect();
    assert!(cruise.iter().all(|s| (s - 8.0).abs() < 0.1), "{cruise:?}");
    // Stops at the last waypoint, 300 m from the start.
    let mut x = AcState::depart(&k, &legs, 0.0, PI);
    while !x.done && x.t < 100.0 {
        ac_step(&k, &legs, &mut x);
    }
    assert!(x.done && x.leg == 2 && (x.s() - 100.0).abs() < 1e-6);
}

#[test]
fn a_hold_or_a_sharp_turn_stops_at_the_waypoint() {
    let k = AcKinematics::default();
    let mut held = [straight(50.0, 5.0), straight(50.0, 5.0)];
    held[0].hold_s = 2.0;
    let mut sharp = [straight(50.0, 5.0), straight(50.0, 5.0)];
    sharp[0].turn_alpha = PI / 2.0;
    let mut gentle = sharp;
    gentle[0].turn_alpha = PI - 2f64.to_radians();
    for (legs, stop_s) in [(&held, 2.0), (&sharp, 0.0), (&gentle, -1.0)] {
        let v = speeds(&k, legs, 0.0, 40.0);
        let stopped = v.iter().filter(|o| o.0 > 3.0 && o.2.abs() < 1e-9).count() as f64 * DT;
        if stop_s < 0.0 {
            assert!(stopped < 0.1, "a 2° turn blends: stopped {stopped} s");
        } else {
            assert!(
                (stopped - stop_s).abs() < 0.1,
                "stopped {stopped} s, want {stop_s}"
            );
        }
    }
}

#[test]
fn timed_legs_follow_a_constant_speed_plan() {
    // A plan at 6 m/s from rest (the vehicle behind at first): the model keeps the cruise legs
    // near 6 m/s and ends within a few metres of the plan.
    let k = AcKinematics::default();
    let mut legs = [
        straight(72.0, 0.0),
        straight(72.0, 0.0),
        straight(72.0, 0.0),
    ];
    let windows: Vec<Vec<(f64, f64)>> = (0..3)
        .map(|i| {
            (1..=48)
                .map(|j| {
                    let t = 12.0 * i as f64 + 0.25 * j as f64;
                    (t, 6.0 * t - 72.0 * i as f64)
                })
                .collect()
        })
        .collect();
    ac_time_legs(&k, &mut legs, &windows, (0.0, PI), (0.5, k.speed_mps));
    for l in &legs[1..] {
        assert!((l.speed_mps - 6.0).abs() < 0.6, "{legs:?}");
    }
    let pred = ac_predict(&k, &legs, (0.0, PI), 36.0);
    let at = |t: f64| {
        let (_, leg, s) = pred[(t / DT).round() as usize - 1];
        72.0 * leg as f64 + s
    };
    for t in [15.0, 20.0, 30.0] {
        assert!(
            (at(t) - 6.0 * t).abs() < 4.0,
            "t {t}: {} vs {}",
            at(t),
            6.0 * t
        );
    }
}
