//! Re-plan latency, trigger to new mission acknowledged, against sitl/mock_autopilot.py on
//! loopback: the daemon's own path (re-plan Mission from a measured state, solve, build the
//! items, upload, set-current confirmed by MISSION_CURRENT), 200-slot remaining horizon, the
//! plan's own queue carried over, warm start from the flying plan (`plan::make_plan_warm`, as
//! the daemon does), 20 re-plans, median and spread printed per phase; refused re-plans (no
//! delay-feasible plan, the daemon keeps the old one) are listed and not timed as re-plans.
//! Goal: median under 250 ms.
//!
//! Run: `bash scripts/test.sh --lib` once (creates sitl/.venv), then
//! `SKYRELAY_PYTHON=sitl/.venv/bin/python cargo bench --bench replan`.

use skyrelay::config::{Mission, PlanarState};
use skyrelay::daemon::replan::{replan_mission, ActivePlan, ReplanStart};
use skyrelay::daemon::wiring;
use skyrelay::mavlink::guided::Firmware;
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
        let fw = Firmware::from_autopilot(target.autopilot).unwrap();
        let base = skyrelay::plan::make_plan(&mission).expect("initial plan");
        let base = ActivePlan::new(base, 0.0, 0);
        let items = wiring::build_items(&base, &mission, fw, home, true, 0.0).unwrap();
        wiring::upload(&link, &items, true)
            .await
            .expect("first upload");

        let (mut total, mut solve, mut build, mut upload, mut current) =
            (vec![], vec![], vec![], vec![], vec![]);
        let mut n_items = vec![];
        let mut refused = vec![];
        let mut cold = vec![];
        for k in 0..RUNS {
            // A measured state off the plan (as after a gust) at plan time tau, with the plan's
            // own queue there and a fog estimate, re-planned over a full 200 slots (the new
            // plan's clock starts at 0); warm started from the flying plan at tau (the daemon's
            // planner hook), which holds its last state past its end at 200 s.
            let tau = 5.0 + 9.0 * k as f64;
            let at = base.sample(tau);
            let start = ReplanStart {
                tau_s: 0.0,
                state: PlanarState {
                    x_m: at.pos[0] + 20.0,
                    y_m: at.pos[1] + 15.0,
                    vx_mps: at.vel[0] * 0.8,
                    vy_mps: at.vel[1] * 0.8,
                },
                queue_bits: base.queue_bits_at(tau),
                visibility_km: if k % 2 == 0 { 0.5 } else { 0.8 },
                reference_snr_db: mission.rf.reference_snr_db,
            };
            let t0 = Instant::now();
            let m = replan_mission(&mission, &start).expect("re-plan mission");
            assert_eq!(m.slots(), 200);
            let plan = match skyrelay::plan::make_plan_warm(&m, &base.plan, tau) {
                Ok(p) => p,
                Err(e) => {
                    // The daemon keeps flying the last plan; counted, not timed as a re-plan.
                    let ms = t0.elapsed().as_secs_f64() * 1e3;
                    println!(
                        "re-plan {k} (tau {tau} s, queue {:.3e} bit, FSO_VIS {} km) refused \
                         after {ms:.0} ms: {e}",
                        start.queue_bits, start.visibility_km
                    );
                    refused.push(ms);
                    continue;
                }
            };
            let t1 = Instant::now();
            let ap = ActivePlan::new(plan, 0.0, 1);
            let items = wiring::build_items(&ap, &mission, fw, home, false, 0.0).unwrap();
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
            if skyrelay::plan::make_plan(&m).is_ok() {
                cold.push(tc.elapsed().as_secs_f64() * 1e3);
            }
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
