//! Every bundled mission: it loads, and its plan becomes a mission whose legs stay within
//! `mission.tolerance_m` of the plan at every slot (checked by flying the legs), and a setpoint
//! stream within V_max/A_max at every sample; pymavlink loads its .waypoints. Prints the
//! figures per mission (run with --nocapture to see them).

mod common;

use skyrelay::config::Mission;
use skyrelay::mission::export;
use skyrelay::mission::legs::LegKinematics;
use skyrelay::mission::waypoints::{build_mission, fly_legs, MissionOptions};
use skyrelay::trajectory::Plan;
use std::path::{Path, PathBuf};

fn missions() -> Vec<(PathBuf, Mission)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions");
    let mut v: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    v.sort();
    v.into_iter()
        .map(|p| {
            let m = Mission::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            (p, m)
        })
        .collect()
}

/// The planner's plan.
fn plan_for(m: &Mission) -> Plan {
    skyrelay::plan::make_plan(m).unwrap_or_else(|e| panic!("{}: planner failed: {e}", m.name))
}

#[test]
fn bundled_missions_load_and_are_named_after_their_files() {
    let ms = missions();
    let names: Vec<_> = ms.iter().map(|(_, m)| m.name.clone()).collect();
    for want in [
        "paper-default",
        "heavy-fog",
        "moderate-fog",
        "light-fog",
        "thin-fog",
        "delay-limited",
        "delay-tolerant",
        "short-flight",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "missing mission {want}: {names:?}"
        );
    }
    for (p, m) in &ms {
        assert_eq!(p.file_stem().unwrap().to_string_lossy(), m.name);
        let text = std::fs::read_to_string(p).unwrap();
        assert!(
            text.contains("# Site:") && text.contains("# Shows:"),
            "{}: say where and what",
            p.display()
        );
    }
    let short = &ms.iter().find(|(_, m)| m.name == "short-flight").unwrap().1;
    assert!((40.0..=60.0).contains(&short.horizon.duration_s));
}

#[test]
fn every_bundled_mission_within_tolerance_and_limits() {
    let dir = tempfile::tempdir().unwrap();
    println!(
        "{:<16} {:>5} {:>4} {:>5} {:>10} {:>10} {:>6} {:>10} {:>11} {:>8}",
        "mission",
        "slots",
        "wps",
        "items",
        "dev@slots",
        "dev@sub",
        "tol",
        "v max",
        "a max",
        "mean x"
    );
    for (_, m) in missions() {
        let plan = plan_for(&m);
        let ex = export::prepare(&plan, None).unwrap_or_else(|e| panic!("{}: {e}", m.name));
        let tol = m.mission.tolerance_m;

        // Tolerance of the waypoint reduction: fly the legs at constant speed (`fly_legs`) and
        // compare at every slot from the mission's start. Judged on the mission built with
        // constant-speed legs, the model `fly_legs` flies: the export itself times
        // ArduPilot's legs for its S-curves (src/mission/legs/arducopter.rs; flown on the
        // SITL by tests/sitl_flights.rs), whose speeds a constant-speed flight does not follow.
        let mut opts = MissionOptions::from_mission(&m, &plan);
        opts.kinematics = LegKinematics::ConstantSpeed;
        let cs = build_mission(&plan, &opts).unwrap_or_else(|e| panic!("{}: {e}", m.name));
        let mut worst: f64 = 0.0;
        for s in plan.slots.iter().filter(|s| s.t_s >= cs.start_s) {
            let p = fly_legs(&cs.waypoints, s.t_s);
            let d = (p[0] - s.x_m).hypot(p[1] - s.y_m);
            assert!(
                d <= tol,
                "{}: slot {} is {d} m from the legs (tolerance {tol} m)",
                m.name,
                s.n
            );
            worst = worst.max(d);
        }
        // Commanded leg speeds within V_max.
        for w in &ex.mission.waypoints {
            assert!(
                w.speed_mps <= m.vehicle.v_max_mps,
                "{}: seq {} at {} m/s",
                m.name,
                w.seq,
                w.speed_mps
            );
        }

        // V/A on every setpoint, recomputed here; and the stream is the plan (positions move
        // by the sampled velocities: trapezoid rule exact for piecewise-linear velocity up to
        // the slot-boundary kinks).
        let (vmax, amax) = (m.vehicle.v_max_mps, m.vehicle.a_max_mps2);
        let hz = m.mission.setpoint_hz;
        assert_eq!(
            ex.setpoints.len(),
            (m.horizon.duration_s * hz).round() as usize
                + 1
                + (m.horizon.slot_s * hz).round() as usize
        );
        let (mut vm, mut am): (f64, f64) = (0.0, 0.0);
        for (k, s) in ex.setpoints.iter().enumerate() {
            let v = s.vel_ned.iter().map(|x| x * x).sum::<f64>().sqrt();
            let a = s.acc_ned.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!(
                v <= vmax * (1.0 + 1e-6),
                "{}: setpoint {k} speed {v}",
                m.name
            );
            assert!(
                a <= amax * (1.0 + 1e-6),
                "{}: setpoint {k} accel {a}",
                m.name
            );
            vm = vm.max(v);
            am = am.max(a);
            if let Some(n) = ex.setpoints.get(k + 1) {
                let dt = n.t_s - s.t_s;
                for i in 0..3 {
                    let pred = s.pos_ned[i] + 0.5 * (s.vel_ned[i] + n.vel_ned[i]) * dt;
                    assert!(
                        (pred - n.pos_ned[i]).abs() < amax * dt * dt,
                        "{}: setpoint {k} jumps",
                        m.name
                    );
                }
            }
        }
        let mean_x = plan.slots.iter().map(|s| s.x_m).sum::<f64>() / plan.slots.len() as f64;
        println!(
            "{:<16} {:>5} {:>4} {:>5} {:>8.3} m {:>8.3} m {:>4} m {:>6.2} m/s {:>6.2} m/s² {:>6.0} m",
            m.name,
            plan.slots.len(),
            ex.mission.waypoints.len(),
            ex.mission.items.len(),
            worst,
            cs.worst_deviation_m,
            tol,
            vm,
            am,
            mean_x
        );
        // The constant-speed mission reports the deviation the test measured (and within the
        // tolerance); the export reports its own leg model's, a finite distance (ArduCopter's
        // default WPNAV_ACCEL / JERK cannot fly these 50 m/s plans: hundreds of metres).
        assert!(
            cs.worst_deviation_m <= tol && worst <= cs.worst_deviation_m + 1e-9,
            "{}: constant-speed legs report {} m, measured {worst} m",
            m.name,
            cs.worst_deviation_m
        );
        assert!(
            ex.mission.worst_deviation_m.is_finite() && ex.mission.worst_deviation_m >= 0.0,
            "{}: the export's deviation {}",
            m.name,
            ex.mission.worst_deviation_m
        );

        // pymavlink loads the exported .waypoints with the same items.
        let out = dir.path().join(&m.name);
        export::write_dir(&plan, &ex, &out).unwrap();
        let back: Plan =
            serde_json::from_str(&std::fs::read_to_string(out.join("plan.json")).unwrap())
                .unwrap_or_else(|e| panic!("{}: plan.json does not read back: {e}", m.name));
        assert_eq!(back, plan, "{}: plan.json is not the plan", m.name);
        let schema = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/qgc-plan.schema.json");
        assert_eq!(
            common::jsonschema_errors(&out.join("mission.plan"), &schema),
            None,
            "{}",
            m.name
        );
        let py = common::mavwp_load(&out.join("mission.waypoints"));
        assert_eq!(py.len(), ex.mission.items.len(), "{}", m.name);
        for (a, b) in ex.mission.items.iter().zip(&py) {
            assert_eq!(
                b.command,
                num_traits::ToPrimitive::to_u32(&a.command).unwrap()
            );
            assert!(
                (b.x - a.x as f64 * 1e-7).abs() < 1e-7 && (b.y - a.y as f64 * 1e-7).abs() < 1e-7
            );
        }
    }
}

#[test]
fn cli_dry_run_on_the_default_mission() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let mission = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/paper-default.toml");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_skyrelay"))
        .args([
            "run",
            mission.to_str().unwrap(),
            "--dry-run",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stdout}\n{stderr}");
    for f in export::FILES {
        assert!(out.join(f).is_file(), "{f} missing");
        assert!(stdout.contains(f), "summary does not list {f}:\n{stdout}");
    }
    for s in [
        "delay-limited",
        "bit/s",
        "waypoints",
        "setpoints",
        "max speed",
        "max acceleration",
        // The bundled 50 m/s missions are beyond ArduCopter's default WPNAV_* parameters.
        "note         the plan is beyond ArduCopter 4.5.7's default parameters",
        "WPNAV_ACCEL 2.500 m/s²",
    ] {
        assert!(stdout.contains(s), "summary lacks {s:?}:\n{stdout}");
    }
}
