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

/// The properties can fail: a machine that turns failures into success is caught as a false
/// success, one that never reports an end as a hang (over the same generated cases).
#[test]
fn a_sabotaged_machine_is_caught() {
    use machines::Sabotage;
    let mut runner = TestRunner::new(Config {
        failure_persistence: None,
        ..Config::default()
    });
    let strategy = machines::strategy();
    let (mut lies, mut stalls, mut down_lies) = (0, 0, 0);
    for _ in 0..3000 {
        let case = strategy.new_tree(&mut runner).unwrap().current();
        let kind = |r: Result<(), fuzz_support::Violation>| r.err().map(|v| v.kind);
        use fuzz_support::Kind::{FalseSuccess, Hang};
        lies += usize::from(
            kind(machines::check_upload_sabotaged(&case, Sabotage::Lie)) == Some(FalseSuccess),
        );
        stalls += usize::from(
            kind(machines::check_upload_sabotaged(&case, Sabotage::Stall)) == Some(Hang),
        );
        down_lies += usize::from(
            kind(machines::check_download_sabotaged(&case, Sabotage::Lie)) == Some(FalseSuccess),
        );
    }
    assert!(
        lies > 50 && stalls > 50 && down_lies > 50,
        "lies {lies}, stalls {stalls}, download lies {down_lies}"
    );
}

/// Every bundled mission is among the mutation bases.
#[test]
fn every_bundled_mission_is_fuzzed() {
    let root = env!("CARGO_MANIFEST_DIR");
    let mut on_disk: Vec<String> = ["missions", "tests/data"]
        .iter()
        .flat_map(|d| std::fs::read_dir(format!("{root}/{d}")).unwrap())
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    let mut bundled: Vec<String> = config::BUNDLED.iter().map(|(n, _)| n.to_string()).collect();
    on_disk.sort();
    bundled.sort();
    assert_eq!(on_disk, bundled);
}
