//! Re-plan latency, trigger to new mission acknowledged, against sitl/mock_autopilot.py on
//! loopback: the daemon's own path (re-plan Mission from a measured state, solve, build the
//! items, upload, set-current confirmed by MISSION_CURRENT), 200-slot remaining horizon, the
//! plan's own queue carried over, warm start from the flying plan (`plan::make_plan_warm`, as
//! the daemon does), 20 re-plans, median and spread printed per phase; refused re-plans (no
//! delay-feasible plan, the daemon keeps the old one) are listed and not timed as re-plans.
//! Goal: median under 250 ms.
//!
//! Re-plan k happens at mission time τ_k = 5 + 9k s of a paper-default mission whose horizon
//! is τ_k + 200 s, so 200 slots are left and the flying plan covers them (as in a flight:
//! the daemon re-plans the rest of its own horizon). The triggers alternate as in a flight:
//! even k a drift trigger (the vehicle 30 m off the plan across and 10 m along it, at 80 % of
//! the planned velocity, links unchanged), odd k a fog estimate (FSO_VIS 0.8 → 0.5 km) with
//! the vehicle 3 m off the plan (GPS and tracking noise). The flying plans are planned cold
//! and uploaded before each timed re-plan (not timed).
//!
//! Run: `bash scripts/test.sh --lib` once (creates sitl/.venv), then
//! `SKYRELAY_PYTHON=sitl/.venv/bin/python cargo bench --bench replan`.

use skyrelay::autopilot::Autopilot;
use skyrelay::config::{Mission, PlanarState};
use skyrelay::daemon::replan::{replan_mission, ActivePlan, ReplanStart};
use skyrelay::daemon::wiring;
use skyrelay::mavlink::transport::{Link, LinkConfig};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const RUNS: usize = 20;

fn python(root: &std::path::Path) -> PathBuf {
    std::env::var_os("SKYRELAY_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("sitl/.venv/bin/python"))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let mission = Mission::load(root.join("missions/paper-default.toml")).expect("mission");
    assert_eq!(mission.slots(), 200);
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free port")
        .port();
    let home = mission.site.source;
    let mut mock = Command::new(python(&root))
        .arg(root.join("sitl/mock_autopilot.py"))
        .arg(format!("--connect=udpin:127.0.0.1:{port}"))
        .arg(format!(
            "--home={},{},{}",
            home.lat_deg, home.lon_deg, home.alt_m
        ))
        .args(["--duration", "300"])
        .env("MAVLINK20", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start sitl/mock_autopilot.py (set SKYRELAY_PYTHON to a python with pymavlink)");
    let mut ready = String::new();
    BufReader::new(mock.stdout.take().unwrap())
        .read_line(&mut ready)
        .expect("mock READY");
    assert!(ready.contains("READY"), "mock did not start: {ready:?}");

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let link = Link::connect(LinkConfig::new(format!("udpout:127.0.0.1:{port}")))
            .await
            .expect("link");
        let target = link
            .wait_for_target(Duration::from_secs(10))
            .await
            .expect("mock heartbeat");
        let fw = Autopilot::from_mav(target.autopilot).unwrap();

        let (mut total, mut solve, mut build, mut upload, mut current) =
            (vec![], vec![], vec![], vec![], vec![]);
        let mut n_items = vec![];
        let mut refused = vec![];
        let mut cold = vec![];
        // (drift?, total ms, warm exact / cold exact) per planned re-plan.
        let mut per_trigger: Vec<(bool, f64, f64)> = vec![];
        for k in 0..RUNS {
            let tau = 5.0 + 9.0 * k as f64;
            let mut flying = mission.clone();
            flying.horizon.duration_s = tau + 200.0;
            let base = skyrelay::plan::make_plan(&flying).expect("flying plan");
            let base = ActivePlan::new(base, 0.0, 0);
            let items = wiring::build_items(
                &base,
                &flying,
                fw,
                home,
                true,
                0.0,
                skyrelay::mission::legs::LegKinematics::default_for(fw),
            )
            .unwrap();
            wiring::upload(&link, &items, true)
                .await
                .expect("upload of the flying plan");
            let at = base.sample(tau);
            let drift = k % 2 == 0;
            let (dx, dy, vk, vis) = if drift {
                (10.0, 30.0, 0.8, mission.fso.visibility_km)
            } else {
                (3.0, 0.0, 1.0, 0.5)
            };
            let start = ReplanStart {
                tau_s: tau,
                state: PlanarState {
                    x_m: at.pos[0] + dx,
                    y_m: at.pos[1] + dy,
                    vx_mps: at.vel[0] * vk,
                    vy_mps: at.vel[1] * vk,
                },
                queue_bits: base.queue_bits_at(tau),
                visibility_km: vis,
                reference_snr_db: mission.rf.reference_snr_db,
            };
            let t0 = Instant::now();
            let m = replan_mission(&flying, &start).expect("re-plan mission");
            assert_eq!(m.slots(), 200);
            let plan = match skyrelay::plan::make_plan_warm(&m, &base.plan, tau) {
                Ok(p) => p,
                Err(e) => {
                    // The daemon keeps flying the last plan; counted, not timed as a re-plan.
                    let ms = t0.elapsed().as_secs_f64() * 1e3;
                    println!(
                        "re-plan {k} ({}, tau {tau} s, queue {:.3e} bit, FSO_VIS {} km) refused \
                         after {ms:.0} ms: {e}",
                        if drift { "drift" } else { "fog" },
                        start.queue_bits,
                        start.visibility_km
                    );
                    refused.push(ms);
                    continue;
                }
            };
            let t1 = Instant::now();
            let ap = ActivePlan::new(plan, tau, 1);
            let items = wiring::build_items(
                &ap,
                &flying,
                fw,
                home,
                false,
                tau,
                skyrelay::mission::legs::LegKinematics::default_for(fw),
            )
            .unwrap();
            let t2 = Instant::now();
            wiring::upload(&link, &items, false).await.expect("upload");
            let t3 = Instant::now();
            let seq = items.item_to_fly_next(0.5);
            wiring::set_current(&link, seq).await.expect("set current");
            let t4 = Instant::now();
            let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
            total.push(ms(t0, t4));
            solve.push(ms(t0, t1));
            build.push(ms(t1, t2));
            upload.push(ms(t2, t3));
            current.push(ms(t3, t4));
            n_items.push(items.len() as f64);
            // For comparison (not part of the latency): the cold multi-start solve.
            let tc = Instant::now();
            let winner = |p: &skyrelay::trajectory::Plan| {
                p.summary
                    .starts
                    .iter()
                    .find(|s| s.best)
                    .map_or("-".to_string(), |s| s.name.clone())
            };
            let (cold_bps, cold_best) = match skyrelay::plan::make_plan(&m) {
                Ok(c) => {
                    cold.push(tc.elapsed().as_secs_f64() * 1e3);
                    (c.summary.avg_throughput_bps, winner(&c))
                }
                Err(_) => (f64::NAN, "-".to_string()),
            };
            per_trigger.push((
                drift,
                ms(t0, t4),
                ap.plan.summary.avg_throughput_bps / cold_bps,
            ));
            println!(
                "re-plan {k:>2} {:<5} tau {tau:>5.1} s: solve {:>6.1} ms, {:>2} SCA its, \
                 {:.5e} bit/s ({:.2} % of cold), total {:>6.1} ms, kept {} (cold: {})",
                if drift { "drift" } else { "fog" },
                ms(t0, t1),
                ap.plan.summary.iterations,
                ap.plan.summary.avg_throughput_bps,
                100.0 * ap.plan.summary.avg_throughput_bps / cold_bps,
                ms(t0, t4),
                winner(&ap.plan),
                cold_best
            );
        }
        if total.is_empty() {
            println!("every re-plan was refused: no latency figures");
            return;
        }
        let max = |v: &[f64]| v.iter().cloned().fold(f64::NAN, f64::max);
        let min = |v: &[f64]| v.iter().cloned().fold(f64::NAN, f64::min);
        println!(
            "re-plan latency, trigger -> new mission acknowledged and current ({} of {RUNS} \
             re-plans planned, {} refused; 200-slot remaining horizon, paper-default mission, \
             warm start, ArduPilot mock on loopback)",
            total.len(),
            refused.len()
        );
        println!("{:<28}{:>10}{:>10}{:>10}", "phase", "median", "min", "max");
        for (name, v) in [
            ("solve (ms)", &mut solve),
            ("build items (ms)", &mut build),
            ("upload (ms)", &mut upload),
            ("set current (ms)", &mut current),
            ("total (ms)", &mut total),
        ] {
            let (lo, hi) = (min(v), max(v));
            println!("{:<28}{:>10.1}{:>10.1}{:>10.1}", name, median(v), lo, hi);
        }
        println!("items per mission: median {:.0}", median(&mut n_items));
        for (label, d) in [("drift", true), ("fog", false)] {
            let mut t: Vec<f64> = per_trigger
                .iter()
                .filter(|r| r.0 == d)
                .map(|r| r.1)
                .collect();
            let mut q: Vec<f64> = per_trigger
                .iter()
                .filter(|r| r.0 == d)
                .map(|r| r.2)
                .collect();
            if !t.is_empty() {
                println!(
                    "{label} re-plans ({}): total median {:.1} ms, max {:.1} ms; warm / cold \
                     exact throughput median {:.2} %, min {:.2} %",
                    t.len(),
                    median(&mut t),
                    max(&t),
                    100.0 * median(&mut q),
                    100.0 * min(&q)
                );
            }
        }
        if !cold.is_empty() {
            let (lo, hi) = (min(&cold), max(&cold));
            println!(
                "for comparison, cold multi-start solve (make_plan) of the same missions (ms): \
                 median {:.1}, min {lo:.1}, max {hi:.1}",
                median(&mut cold)
            );
        }
        let med = median(&mut total);
        println!(
            "goal: median total < 250 ms -> {}",
            if med < 250.0 { "met" } else { "NOT met" }
        );
    });
    let _ = mock.kill();
    let _ = mock.wait();
}
