//! Hostile input, fuzzed (CI-sized): property tests with proptest over the mission TOML, WPL
//! files, estimate JSON lines, MAVLink datagrams into the transport, and the upload/download
//! state machines against an honest vehicle behind an adversarial link. The properties and
//! generators live in `fuzz_support/` and are shared with `benches/fuzz.rs`, which runs 10^6
//! inputs per surface. Case counts are fixed here (`FUZZ_CASES_SCALE=0.1` scales them); failures are
//! not persisted to files (a failing case prints its input and its seed).

mod fuzz_support;

use fuzz_support::{config, estimates, frames, machines, wpl};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

fn runner(cases: u32) -> TestRunner {
    let scale: f64 = std::env::var("FUZZ_CASES_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1.0);
    TestRunner::new(Config {
        cases: ((cases as f64 * scale).round() as u32).max(1),
        failure_persistence: None,
        max_shrink_iters: 2000,
        ..Config::default()
    })
}

fn run<T: std::fmt::Debug>(
    cases: u32,
    strategy: impl Strategy<Value = T>,
    check: impl Fn(&T) -> Result<(), fuzz_support::Violation>,
) {
    let mut r = runner(cases);
    let result = r.run(&strategy, |input| {
        check(&input).map_err(|v| TestCaseError::fail(v.to_string()))
    });
    if let Err(e) = result {
        panic!("{e}");
    }
}

#[test]
fn mission_toml_hostile() {
    run(10_000, config::strategy(), config::check);
}

#[test]
fn wpl_hostile() {
    run(10_000, wpl::strategy(), wpl::check);
}

#[test]
fn estimate_lines_hostile() {
    run(20_000, estimates::strategy(), estimates::check);
}

#[test]
fn mavlink_datagrams_hostile() {
    run(20_000, frames::strategy(), frames::check);
}

#[test]
fn upload_machine_adversarial_link() {
    run(20_000, machines::strategy(), machines::check_upload);
}

#[test]
fn download_machine_adversarial_link() {
    run(20_000, machines::strategy(), machines::check_download);
}
