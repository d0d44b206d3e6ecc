//! Signals (issue 10 item 2): the first SIGTERM during the initial upload lets it complete
//! (for up to 10 s); a second one ends the process at once with status 130.

mod common;

use common::*;
use std::time::{Duration, Instant};

#[test]
fn a_second_signal_during_the_upload_drain_exits_at_once_with_130() {
    // 400 ms each way: every item of the upload takes about 0.8 s, so the upload is still
    // running when the signals come.
    let mock = Mock::start(&["--duration", "60", "--delay-ms", "400"]);
    let url = mock.url();
    let m = manifest_dir()
        .join("tests/data/daemon-short.toml")
        .display()
        .to_string();
    let daemon = Skyrelay::spawn(&["--log", "info", "run", &m, "--connect", &url]);
    let uploading = wait_until(Duration::from_secs(40), || {
        (!mock.messages_of_type("MISSION_COUNT").is_empty()).then_some(())
    });
    assert!(uploading.is_some(), "no upload started");
    daemon.signal(15);
    std::thread::sleep(Duration::from_millis(500));
    let second = Instant::now();
    daemon.signal(15);
    let out = daemon.wait(Duration::from_secs(15));
    let after = second.elapsed();
    assert_eq!(out.code, Some(130), "{}", out.stderr);
    assert!(
        after < Duration::from_secs(2),
        "exited {after:?} after the second signal"
    );
    assert!(
        out.stderr.contains("letting it complete") && out.stderr.contains("second signal"),
        "{}",
        out.stderr
    );
}
