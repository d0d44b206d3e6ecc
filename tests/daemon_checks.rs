//! One check path (issue 10 item 4): a re-plan that fails the dry run's checks is never sent.
//! The daemon runs in-process against sitl/mock_autopilot.py with the real planner for its
//! first plan and a planner that returns an unflyable plan (the real one with its velocities
//! doubled: above V_max and off the dynamics) for every re-plan; a fog estimate triggers the
//! re-plan. The vehicle must hold only the first mission, and the summary must count the
//! failure.

mod common;

use common::*;
use skyrelay::config::Mission;
use skyrelay::daemon::{default_planner, shutdown, RunConfig, RunMode};
use skyrelay::mavlink::transport::LinkConfig;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replan_failing_the_checks_is_never_uploaded() {
    let log = Log::default();
    let writer = log.clone();
    tracing_subscriber::fmt()
        .with_max_level(tracing::Level::INFO)
        .with_ansi(false)
        .with_writer(move || writer.clone())
        .init();
    let mock = Mock::start(&["--duration", "120"]);
    let mission = Mission::load(manifest_dir().join("tests/data/daemon-short.toml")).unwrap();
    let real = default_planner();
    let calls = Arc::new(AtomicU32::new(0));
    let c = calls.clone();
    let mut cfg = RunConfig::new(mission, LinkConfig::new(mock.url()), RunMode::Mission);
    cfg.arm = true;
    cfg.planner = Arc::new(move |m, warm| {
        let mut p = real(m, warm)?;
        if c.fetch_add(1, Ordering::SeqCst) > 0 {
            for s in &mut p.slots {
                s.vx_mps *= 2.0;
                s.vy_mps *= 2.0;
            }
        }
        Ok(p)
    });
    let est_port = free_udp_port();
    cfg.estimates = Some(format!("127.0.0.1:{est_port}").parse().unwrap());
    let (trigger, token) = shutdown::channel();
    let run = tokio::spawn(skyrelay::daemon::run(cfg, token));
    let airborne = wait_until_async(Duration::from_secs(60), || {
        mock.state()
            .and_then(|st| (st["pos_ned"][2].as_f64()? < -18.0).then_some(()))
    })
    .await;
    assert!(airborne.is_some(), "never reached the flight height");
    tokio::time::sleep(Duration::from_secs(2)).await;
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.send_to(b"{\"FSO_VIS\": 0.2}\n", ("127.0.0.1", est_port))
        .unwrap();
    // The re-plan (and its retries with backoff, 1 + 2 s) fail the checks.
    tokio::time::sleep(Duration::from_secs(5)).await;
    trigger.trigger();
    let summary = tokio::time::timeout(Duration::from_secs(30), run)
        .await
        .expect("the run stops within 30 s of the shutdown")
        .unwrap()
        .expect("the run ends with a summary");
    assert!(calls.load(Ordering::SeqCst) >= 2, "no re-plan was solved");
    assert!(
        summary.replan_failures >= 1,
        "the unflyable re-plan was not counted: {summary:?}"
    );
    assert!(summary.replans.is_empty(), "{summary:?}");
    let text = log.text();
    assert!(
        text.contains("plan refused by the flight checks")
            && text.contains("exceeds vehicle.v_max_mps"),
        "the re-plan failed for another reason:\n{text}"
    );
    let counts = mock.messages_of_type("MISSION_COUNT").len();
    assert_eq!(counts, 1, "a mission upload after the first");
    let state = mock.state().expect("mock state");
    assert_eq!(state["uploads_accepted"].as_u64(), Some(1), "{state}");
}

/// `wait_until` for async tests: polls `f` every 50 ms without blocking the runtime.
async fn wait_until_async<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = tokio::time::Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if tokio::time::Instant::now() >= deadline {
            return None;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// The daemon's log, captured in memory.
#[derive(Clone, Default)]
struct Log(Arc<std::sync::Mutex<Vec<u8>>>);

impl Log {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().unwrap()).into_owned()
    }
}

impl std::io::Write for Log {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}
