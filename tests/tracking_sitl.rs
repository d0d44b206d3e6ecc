//! The vehicle's limits and the tracking on the real PX4 1.14 SITL (SIH) from `../shared/sitl`
//! (or `SKYRELAY_SITL_DIR`), instance `SKYRELAY_TRACK_PX4_INSTANCE` (default 7). Without the
//! SITL each test prints one `SKIP` line and passes; with `CI=true` a missing SITL fails.
//!
//! - `px4_limits_from_parameters`: reads the limit parameters over MAVLink
//!   (`skyrelay::mavlink::params`), checks the decoding against the values this build is known to
//!   hold, and that the bundled short mission (10 m/s, 2 m/s²) is refused by the pure check
//!   (SIH's drag: atan((2 + 1·10)/g) = 50.7° > MPC_TILTMAX_AIR = 45°) and passes once clamped.
//! - `px4_guided_tracking`: flies `skyrelay run --mode guided --arm` with the clamped mission and
//!   judges from its own link (the GCS port): vehicle position (GLOBAL_POSITION_INT) against the
//!   dry run's plan at the plan time of the daemon's status lines. Prints one `TRACKING` line.

mod common;

use common::manifest_dir;
use mavlink::dialects::common::MavMessage;
use skyrelay::config::{Autopilot, Mission};
use skyrelay::mavlink::guided::Firmware;
use skyrelay::mavlink::params::{read_param, read_params, ParamError};
use skyrelay::mavlink::transport::{Link, LinkConfig};
use skyrelay::mission::limits::{check_plan, clamp, param_names, VehicleLimits};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// CMAC, the site of tests/data/daemon-short.toml.
const HOME: (&str, &str, &str) = ("-35.363262", "149.165237", "584");

fn sitl_dir() -> PathBuf {
    std::env::var_os("SKYRELAY_SITL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest_dir().join("../shared/sitl"))
}

fn instance() -> u16 {
    std::env::var("SKYRELAY_TRACK_PX4_INSTANCE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(7)
}

/// The start script, or None after printing why the test is skipped (panics with CI=true).
fn px4_script(test: &str) -> Option<PathBuf> {
    let p = sitl_dir().join("start-px4");
    if p.exists() {
        return Some(p);
    }
    let why = format!("{test}: SKIP no PX4 SITL at {}", p.display());
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{why} (CI=true: the SITL is required)");
    }
    println!("{why}");
    None
}

/// A running PX4 SITL, stopped (SIGTERM to its pid) when dropped.
struct Px4 {
    child: Child,
    instance: u16,
}

impl Px4 {
    fn start(script: &PathBuf) -> Px4 {
        let i = instance();
        let log =
            std::fs::File::create(std::env::temp_dir().join(format!("skyrelay-track-px4-{i}.log")))
                .expect("log file");
        let child = Command::new(script)
            .arg(i.to_string())
            .env("PX4_HOME_LAT", HOME.0)
            .env("PX4_HOME_LON", HOME.1)
            .env("PX4_HOME_ALT", HOME.2)
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("log"))
            .stderr(log)
            .spawn()
            .expect("start-px4");
        Px4 { child, instance: i }
    }
    fn api_url(&self) -> String {
        format!("udpin:127.0.0.1:{}", 14540 + self.instance)
    }
    fn gcs_url(&self) -> String {
        format!("udpout:127.0.0.1:{}", 18570 + self.instance)
    }
}

impl Drop for Px4 {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .arg("-15")
            .arg(self.child.id().to_string())
            .status();
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(10) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A position fix: arrival time, (north, east) from S in metres.
type Fix = (Instant, [f64; 2]);

/// One SITL instance at a time: the tests of this file share its ports.
static SITL: Mutex<()> = Mutex::new(());

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

async fn connect(url: &str) -> Link {
    let mut cfg = LinkConfig::new(url);
    cfg.own_system = 250; // a ground station's id, not the daemon's
    cfg.own_component = 190;
    let link = Link::connect(cfg).await.expect("link");
    link.wait_for_target(Duration::from_secs(60))
        .await
        .expect("PX4 HEARTBEAT within 60 s");
    link
}

fn short_mission() -> Mission {
    Mission::load(manifest_dir().join("tests/data/daemon-short.toml")).unwrap()
}

/// Reads the limit parameters; retries the first read while PX4 is still booting its params.
async fn read_limits(link: &Link) -> VehicleLimits {
    let t = Instant::now();
    while read_param(
        link,
        Firmware::Px4,
        "MPC_XY_VEL_MAX",
        Duration::from_millis(500),
        1,
    )
    .await
    .is_err()
    {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "no PARAM_VALUE in 30 s"
        );
    }
    let set = read_params(
        link,
        Firmware::Px4,
        param_names(Autopilot::Px4),
        Duration::from_millis(1000),
        2,
    )
    .await
    .expect("parameters");
    // This PX4 1.14 build has every one of them (MPC_Z_VEL_MAX_DN included).
    assert!(set.missing.is_empty(), "unanswered: {:?}", set.missing);
    println!("PX4 PARAMS {:?}", set.values);
    VehicleLimits::from_params(Autopilot::Px4, &set.values)
}

#[test]
fn px4_limits_from_parameters() {
    let Some(script) = px4_script("px4_limits_from_parameters") else {
        return;
    };
    let _one = SITL.lock().unwrap_or_else(|e| e.into_inner());
    let px4 = Px4::start(&script);
    rt().block_on(async {
        let link = connect(&px4.api_url()).await;
        let lim = read_limits(&link).await;
        // The SITL's documented defaults (sitl/README: MPC_XY_VEL_MAX 12 m/s).
        assert_eq!(lim.speed_xy.unwrap().si, 12.0);
        assert_eq!(lim.tilt_max.unwrap().si, 45.0);
        assert!(lim.drag_per_s > 0.0, "SIH_KDV / SIH_MASS");
        // GF_ACTION is an INT32, sent bytewise: decoded it is a small whole number, not 2.8e-45.
        let gf = read_param(&link, Firmware::Px4, "GF_ACTION", Duration::from_secs(1), 2)
            .await
            .unwrap();
        assert!(
            gf.fract() == 0.0 && (0.0..=5.0).contains(&gf),
            "GF_ACTION {gf}"
        );
        // An unknown name is never answered: NoAnswer after (retries + 1) × timeout, bounded.
        let t = Instant::now();
        let e = read_param(
            &link,
            Firmware::Px4,
            "SKYRELAY_NOPE",
            Duration::from_millis(300),
            1,
        )
        .await
        .unwrap_err();
        assert!(matches!(e, ParamError::NoAnswer { attempts: 2, .. }), "{e}");
        assert!(t.elapsed() < Duration::from_secs(2));

        // The bundled short mission is beyond this airframe; clamped, it is within.
        let m = short_mission();
        let plan = skyrelay::plan::make_plan(&m).unwrap();
        let err = check_plan(&plan, &lim, None).unwrap_err();
        assert_eq!(err.violations[0].what, "tilt", "{err}");
        assert!(err.to_string().contains("MPC_TILTMAX_AIR = 45"), "{err}");
        let c = clamp(m.vehicle.v_max_mps, m.vehicle.a_max_mps2, &lim);
        let mut m2 = m.clone();
        m2.vehicle.v_max_mps = c.v_max_mps;
        m2.vehicle.a_max_mps2 = c.a_max_mps2;
        let plan2 = skyrelay::plan::make_plan(&m2).unwrap();
        let used = check_plan(&plan2, &lim, None).unwrap();
        println!(
            "LIMITS px4 refused: {err}\nLIMITS px4 clamped: {:?} -> tilt {:.1}°",
            c.changes, used.tilt_deg
        );
    });
}

/// The dry run's setpoints.csv: (t, north, east) relative to S.
fn dry_run_plan(mission: &std::path::Path, out: &std::path::Path) -> Vec<[f64; 3]> {
    let st = Command::new(env!("CARGO_BIN_EXE_skyrelay"))
        .args([
            "run",
            &mission.display().to_string(),
            "--dry-run",
            "--autopilot",
            "px4",
            "--out",
        ])
        .arg(out)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    let text = std::fs::read_to_string(out.join("setpoints.csv")).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').take(3).map(|x| x.parse().unwrap()).collect();
            [f[0], f[1], f[2]]
        })
        .collect()
}

fn plan_at(p: &[[f64; 3]], t: f64) -> [f64; 2] {
    let i = p.partition_point(|r| r[0] <= t);
    if i == 0 {
        return [p[0][1], p[0][2]];
    }
    if i >= p.len() {
        let l = p[p.len() - 1];
        return [l[1], l[2]];
    }
    let (a, b) = (p[i - 1], p[i]);
    let f = (t - a[0]) / (b[0] - a[0]);
    [a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2])]
}

#[test]
fn px4_guided_tracking() {
    let Some(script) = px4_script("px4_guided_tracking") else {
        return;
    };
    let _one = SITL.lock().unwrap_or_else(|e| e.into_inner());
    let px4 = Px4::start(&script);
    let dir = tempfile_dir();
    let rt = rt();
    // Our own telemetry link first (PX4's GCS link answers the first peer it hears).
    let judge = rt.block_on(connect(&px4.gcs_url()));
    let lim = rt.block_on(read_limits(&judge));
    let m = short_mission();
    let c = clamp(m.vehicle.v_max_mps, m.vehicle.a_max_mps2, &lim);
    let mut m2 = m.clone();
    m2.vehicle.v_max_mps = c.v_max_mps;
    m2.vehicle.a_max_mps2 = c.a_max_mps2;
    let mfile = dir.join("tracking.toml");
    std::fs::write(&mfile, m2.to_toml_string()).unwrap();
    let plan = dry_run_plan(&mfile, &dir.join("dry"));

    // Record the vehicle's positions (north, east from S) with their arrival times.
    let s = m.site.source;
    let fixes: Arc<Mutex<Vec<Fix>>> = Arc::default();
    let f2 = fixes.clone();
    let mut rx = judge.subscribe();
    rt.spawn(async move {
        let r = 6_378_137.0_f64;
        while let Ok(msg) = rx.recv().await {
            if let MavMessage::GLOBAL_POSITION_INT(g) = &msg.1 {
                let n = (g.lat as f64 * 1e-7 - s.lat_deg).to_radians() * r;
                let e = (g.lon as f64 * 1e-7 - s.lon_deg).to_radians()
                    * r
                    * s.lat_deg.to_radians().cos();
                f2.lock().unwrap().push((Instant::now(), [n, e]));
            }
        }
    });

    let started = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_skyrelay"))
        .args(["--log", "info", "run"])
        .arg(&mfile)
        .args([
            "--arm",
            "--mode",
            "guided",
            "--autopilot",
            "px4",
            "--status-json",
            "--connect",
        ])
        .arg(px4.api_url())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let err = child.stderr.take().unwrap();
    let err_t = std::thread::spawn(move || {
        let mut s = String::new();
        for l in BufReader::new(err).lines().map_while(Result::ok) {
            s.push_str(&l);
            s.push('\n');
        }
        s
    });
    // (arrival, plan_time_s) of every status line with a plan time.
    let mut clock: Vec<(Instant, f64)> = vec![];
    let mut summary = String::new();
    for l in BufReader::new(child.stdout.take().unwrap())
        .lines()
        .map_while(Result::ok)
    {
        let now = Instant::now();
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&l) else {
            continue;
        };
        if let Some(t) = v["plan_time_s"].as_f64() {
            clock.push((now, t));
        }
        if v["type"] == "summary" {
            summary = l.clone();
        }
        assert!(
            started.elapsed() < Duration::from_secs(240),
            "flight too long"
        );
    }
    let _ = child.wait();
    let stderr = err_t.join().unwrap();
    assert!(
        !clock.is_empty(),
        "no plan time in the status lines\n{stderr}"
    );
    // Plan time = arrival − offset (median over the status lines).
    let mut offs: Vec<f64> = clock
        .iter()
        .map(|(w, t)| w.duration_since(started).as_secs_f64() - t)
        .collect();
    offs.sort_by(f64::total_cmp);
    let off = offs[offs.len() / 2];
    let end = plan.last().unwrap()[0];
    let errs: Vec<f64> = fixes
        .lock()
        .unwrap()
        .iter()
        .filter_map(|(w, p)| {
            let t = w.saturating_duration_since(started).as_secs_f64() - off;
            (0.0..=end).contains(&t).then(|| {
                let q = plan_at(&plan, t);
                (p[0] - q[0]).hypot(p[1] - q[1])
            })
        })
        .collect();
    assert!(errs.len() > 100, "{} samples\n{stderr}", errs.len());
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let max = errs.iter().cloned().fold(0.0, f64::max);
    println!(
        "TRACKING autopilot=px4 mode=guided mission=daemon-short v_max={:.2} a_max={:.2} mean_m={mean:.2} max_m={max:.2} samples={} (own GCS link, plan clock from status lines, spread {:.3} s)",
        c.v_max_mps,
        c.a_max_mps2,
        errs.len(),
        offs[offs.len() - 1] - offs[0]
    );
    println!("daemon summary: {summary}");
    // Regression bounds (the goal is 1 m / 3 m: see the README's tracking table).
    assert!(
        mean <= 3.0 && max <= 8.0,
        "mean {mean:.2} m, max {max:.2} m\n{stderr}"
    );
}

fn tempfile_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("skyrelay-tracking-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}
