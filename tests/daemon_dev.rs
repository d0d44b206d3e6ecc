mod common;
use common::*;
use skyrelay::config::Mission;
use skyrelay::daemon::{RunConfig, RunMode};
use skyrelay::mavlink::transport::LinkConfig;
use skyrelay::mission::synthetic::{plan_from_accelerations, transfer_accelerations};
use std::sync::Arc;
use std::time::Duration;

fn synthetic() -> skyrelay::daemon::run::Planner {
    Arc::new(|m: &Mission, _w| {
        let s = m.vehicle.start.unwrap();
        let n = m.slots();
        let acc = if s.vx_mps == 0.0 {
            transfer_accelerations(300.0, 8.0, 2.0, 1.0, n, 2)
        } else {
            vec![[0.0, 0.0]; n]
        };
        Ok(plan_from_accelerations(
            m,
            0.0,
            [s.x_m, s.y_m],
            [s.vx_mps, s.vy_mps],
            &acc,
        ))
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dev_mission_flight() {
    let mock = Mock::start(&["--home=-35.363262,149.165237,584.0", "--duration", "120"]);
    let m = Mission::load(manifest_dir().join("tests/data/daemon-short.toml")).unwrap();
    let mut cfg = RunConfig::new(m, LinkConfig::new(mock.url()), RunMode::Mission);
    cfg.arm = true;
    cfg.status_json = true;
    cfg.planner = synthetic();
    let s = tokio::time::timeout(
        Duration::from_secs(100),
        skyrelay::daemon::run(cfg, std::future::pending()),
    )
    .await
    .unwrap();
    eprintln!("{s:#?}");
    eprintln!("{}", mock.stderr());
    s.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dev_guided_flight() {
    let mock = Mock::start(&["--home=-35.363262,149.165237,584.0", "--duration", "120"]);
    let m = Mission::load(manifest_dir().join("tests/data/daemon-short.toml")).unwrap();
    let mut cfg = RunConfig::new(m, LinkConfig::new(mock.url()), RunMode::Guided);
    cfg.arm = true;
    cfg.status_json = true;
    cfg.planner = synthetic();
    let s = tokio::time::timeout(
        Duration::from_secs(100),
        skyrelay::daemon::run(cfg, std::future::pending()),
    )
    .await
    .unwrap();
    eprintln!("{s:#?}");
    let sp = mock.messages_of_type("SET_POSITION_TARGET_LOCAL_NED");
    eprintln!("setpoints {}", sp.len());
    s.unwrap();
}
