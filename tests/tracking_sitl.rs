//! The vehicle's limits read from the real autopilots, and guided tracking within them, on the
//! SITLs of `../shared/sitl` (tests/common/sitl.rs: instances by lock, skipped with one line
//! without a SITL, a failure with `CI=true`).
//!
//! - `sitl_px4_limits` / `sitl_arducopter_limits`: read the limit parameters over MAVLink with
//!   `skyrelay::mavlink::params` on the daemon's port, check the decoding (PX4 bytewise
//!   integers, ArduPilot cast, unit conversions) and judge the bundled short mission (10 m/s,
//!   2 m/s²) with the pure check: PX4 SIH refuses it (its drag SIH_KDV / SIH_MASS = 1 /s at
//!   MPC_TILTMAX_AIR = 45°: atan((2 + 10)/g) = 50.7°) and accepts it clamped; ArduCopter's
//!   defaults accept it.
//! - `sitl_px4_guided_clamped_tracking`: flies `skyrelay run --arm --mode guided` with the
//!   mission clamped to the vehicle's limits and judges from the test's own link. Prints
//!   `TRACKING autopilot=px4 mode=guided ...`.

mod common;

use common::sitl::*;
use skyrelay::autopilot::Autopilot;
use skyrelay::config::Mission;
use skyrelay::mavlink::params::{read_param, read_params, ParamError};
use skyrelay::mavlink::transport::{Link as MavLink, LinkConfig};
use skyrelay::mission::geo::LocalFrame;
use skyrelay::mission::limits::{check_plan, clamp, param_names, VehicleLimits};
use std::time::{Duration, Instant};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// Reads the limit parameters on the daemon's port (nothing else listens there yet).
fn read_limits(sitl: &Sitl, ap: Autopilot) -> (VehicleLimits, Vec<String>) {
    rt().block_on(async {
        let link = MavLink::connect(LinkConfig::new(sitl.daemon_url()))
            .await
            .expect("link");
        link.wait_for_target(Duration::from_secs(60))
            .await
            .expect("autopilot HEARTBEAT within 60 s");
        // Parameters may not be served in the first seconds after boot: retry, bounded.
        let t = Instant::now();
        let first = param_names(ap)[0];
        while read_param(&link, ap, first, Duration::from_millis(500), 1)
            .await
            .is_err()
        {
            assert!(
                t.elapsed() < Duration::from_secs(45),
                "no PARAM_VALUE for {first} in 45 s"
            );
        }
        let set = read_params(&link, ap, &param_names(ap), Duration::from_millis(1000), 2)
            .await
            .expect("parameters");
        println!("PARAMS {ap:?} {:?} missing {:?}", set.values, set.missing);
        // An unknown name is never answered: NoAnswer after (retries + 1) × timeout.
        let t = Instant::now();
        let e = read_param(&link, ap, "SKYRELAY_NOPE", Duration::from_millis(300), 1)
            .await
            .unwrap_err();
        assert!(matches!(e, ParamError::NoAnswer { attempts: 2, .. }), "{e}");
        assert!(t.elapsed() < Duration::from_secs(2), "{:?}", t.elapsed());
        (VehicleLimits::from_params(ap, &set.values), set.missing)
    })
}

fn short() -> (String, Mission) {
    let f = short_mission_file();
    let m = load_mission(&f);
    (f, m)
}

fn clamped(m: &Mission, lim: &VehicleLimits) -> (Mission, Vec<String>) {
    // As `run --mode guided` clamps (mission mode would also cap V_max at PX4's fastest leg).
    let c = clamp(m.vehicle.v_max_mps, m.vehicle.a_max_mps2, lim, false);
    let mut m2 = m.clone();
    m2.vehicle.v_max_mps = c.v_max_mps;
    m2.vehicle.a_max_mps2 = c.a_max_mps2;
    (m2, c.changes)
}

#[test]
fn sitl_px4_limits() {
    let (_, m) = short();
    let Some(sitl) = Sitl::start(Stack::Px4, m.site.source, "sitl_px4_limits") else {
        return;
    };
    let (lim, missing) = read_limits(&sitl, Autopilot::Px4);
    assert!(missing.is_empty(), "PX4 1.14 SIH has them all: {missing:?}");
    // sitl/README: MPC_XY_VEL_MAX 12 m/s; SIH's airframe: 1 N/(m/s) of drag on 1 kg.
    assert_eq!(lim.speed_xy.unwrap().si, 12.0);
    assert_eq!(lim.tilt_max.unwrap().si, 45.0);
    assert_eq!(lim.drag_per_s, 1.0);
    // GF_ACTION (INT32, bytewise): a small whole number after decoding, not 2.8e-45.
    assert!(lim
        .fence
        .enabled_by
        .as_deref()
        .is_some_and(|s| s.starts_with("GF_ACTION = ")));

    let plan = skyrelay::plan::make_plan(&m).unwrap();
    let err = check_plan(&plan, &lim, None).unwrap_err();
    assert_eq!(err.violations.len(), 1, "{err}");
    assert_eq!(err.violations[0].what, "tilt", "{err}");
    assert!(err.to_string().contains("MPC_TILTMAX_AIR = 45"), "{err}");
    let (m2, changes) = clamped(&m, &lim);
    let used = check_plan(&skyrelay::plan::make_plan(&m2).unwrap(), &lim, None).unwrap();
    println!(
        "LIMITS px4 refused: {err}\nLIMITS px4 clamped: {changes:?} -> tilt {:.1}°",
        used.tilt_deg
    );
}

#[test]
fn sitl_arducopter_limits() {
    let (_, m) = short();
    let Some(sitl) = Sitl::start(Stack::ArduCopter, m.site.source, "sitl_arducopter_limits") else {
        return;
    };
    let (lim, missing) = read_limits(&sitl, Autopilot::Ardupilot);
    assert!(
        missing.is_empty(),
        "ArduCopter 4.5 has them all: {missing:?}"
    );
    // Units: cm/s and centidegrees converted (WPNAV_SPEED in cm/s: si = raw / 100).
    let s = lim.speed_xy.unwrap();
    assert_eq!(s.si * 100.0, s.raw);
    let t = lim.tilt_max.unwrap();
    assert_eq!(t.si * 100.0, t.raw);
    assert!(t.si > 10.0 && t.si < 80.0, "ANGLE_MAX {t:?}");
    assert!(lim.climb_time_s(20.0).is_some_and(|c| c > 0.0 && c < 60.0));
    // The bundled short mission fits ArduCopter's defaults.
    let plan = skyrelay::plan::make_plan(&m).unwrap();
    let used = check_plan(&plan, &lim, None)
        .unwrap_or_else(|e| panic!("ArduCopter defaults refused the short mission: {e}"));
    println!("LIMITS arducopter {lim:?} -> short mission uses {used:?}");
}

#[test]
fn sitl_px4_guided_clamped_tracking() {
    let test = "sitl_px4_guided_clamped_tracking";
    let (_, m) = short();
    let Some(sitl) = Sitl::start(Stack::Px4, m.site.source, test) else {
        return;
    };
    let (lim, _) = read_limits(&sitl, Autopilot::Px4);
    let (m2, changes) = clamped(&m, &lim);
    let file = sitl.dir().join("clamped.toml");
    std::fs::write(&file, m2.to_toml_string()).unwrap();
    let file = file.display().to_string();
    let plan = PlannedPath::dry_run(&file);
    let link = sitl.link(LocalFrame::from_mission(&m2));
    link.wait_ready(&sitl);
    let url = sitl.daemon_url();
    let mut daemon = Daemon::spawn(
        &[
            "--log",
            "info",
            "run",
            &file,
            "--connect",
            &url,
            "--mode",
            "guided",
            "--arm",
            "--status-json",
            "--start-timeout-s",
            "90",
            "--clock",
            Stack::Px4.daemon_clock(),
        ],
        sitl.dir(),
    );
    let (code, timed_out) = daemon.wait(Duration::from_secs(200));
    assert!(
        !timed_out,
        "{test}: daemon did not end\n{}",
        daemon.explain()
    );
    let epoch = daemon.plan_epoch().unwrap_or_else(|| {
        panic!(
            "{test}: no plan clock (exit {code:?})\n{}",
            daemon.explain()
        )
    });
    // On the vehicle's clock, the one the daemon flies on (`--clock autopilot`).
    let tr = tracking(
        &plan,
        epoch,
        &link.positions_on_vehicle_clock(epoch),
        0.0,
        plan.end_s(),
    )
    .unwrap_or_else(|| panic!("{test}: no positions\n{}", daemon.explain()));
    println!(
        "TRACKING autopilot=px4 mode=guided mission=daemon-short-clamped v_max={:.2} a_max={:.2} mean_m={:.2} max_m={:.2} samples={} clock_factor={:?} clamp={changes:?}",
        m2.vehicle.v_max_mps, m2.vehicle.a_max_mps2, tr.mean_m, tr.max_m, tr.samples, link.clock_factor()
    );
    assert!(tr.samples > 100, "{tr:?}");
    // Regression bound (goal 1 m / 3 m, met only with the drag feed-forward wired in: docs/flight-tests.md).
    assert!(
        tr.mean_m <= 3.0 && tr.max_m <= 8.0,
        "{tr:?}\n{}",
        daemon.explain()
    );
}
