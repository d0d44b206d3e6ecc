//! Hostile input at scale: 10^6 generated inputs per surface (the generators and properties
//! of `tests/fuzz.rs`), each run under `catch_unwind`. Prints per surface: inputs, panics,
//! hangs (step bound hit, or a silent vehicle not given up on), false successes, other
//! property failures, wall time and inputs/s, and the first failure of each kind.
//!
//!     cargo bench --bench fuzz                          # 10^6 per surface
//!     cargo bench --bench fuzz -- --count 10000         # or FUZZ_COUNT=10000
//!     cargo bench --bench fuzz -- --surface upload      # one surface (or FUZZ_SURFACE)
//!     cargo bench --bench fuzz -- --seed 7              # another stream of inputs
//!
//! Exit status 1 if any input panicked, hung or succeeded falsely.

#[path = "../tests/fuzz_support/mod.rs"]
mod fuzz_support;

use fuzz_support::{config, estimates, frames, machines, wpl, Kind, Violation};
use proptest::strategy::{Strategy, ValueTree};
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

#[derive(Default)]
struct Tally {
    inputs: u64,
    panics: u64,
    hangs: u64,
    false_successes: u64,
    other: u64,
    first: Vec<String>,
}

fn surface<T>(
    name: &str,
    count: u64,
    seed: u64,
    strategy: impl Strategy<Value = T>,
    check: impl Fn(&T) -> Result<(), Violation>,
) -> (Tally, f64) {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..8 + name.len().min(24)].copy_from_slice(&name.as_bytes()[..name.len().min(24)]);
    let mut runner = TestRunner::new_with_rng(
        Config {
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::from_seed(RngAlgorithm::ChaCha, &key),
    );
    let mut t = Tally::default();
    let t0 = Instant::now();
    for _ in 0..count {
        let Ok(tree) = strategy.new_tree(&mut runner) else {
            continue;
        };
        let input = tree.current();
        t.inputs += 1;
        match catch_unwind(AssertUnwindSafe(|| check(&input))) {
            Ok(Ok(())) => {}
            Ok(Err(v)) => {
                match v.kind {
                    Kind::Hang => t.hangs += 1,
                    Kind::FalseSuccess => t.false_successes += 1,
                    Kind::Property => t.other += 1,
                }
                if t.first.len() < 3 {
                    t.first.push(format!("{name}: {v}"));
                }
            }
            Err(p) => {
                t.panics += 1;
                if t.first.len() < 3 {
                    let msg = p
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_default();
                    t.first.push(format!("{name}: panic {msg}"));
                }
            }
        }
    }
    (t, t0.elapsed().as_secs_f64())
}

fn arg(args: &[String], flag: &str, env: &str) -> Option<String> {
    args.iter()
        .position(|a| a == flag)
        .and_then(|i| args.get(i + 1).cloned())
        .or_else(|| std::env::var(env).ok())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let count: u64 = arg(&args, "--count", "FUZZ_COUNT")
        .map(|s| s.parse().expect("--count N"))
        .unwrap_or(1_000_000);
    let seed: u64 = arg(&args, "--seed", "FUZZ_SEED")
        .map(|s| s.parse().expect("--seed N"))
        .unwrap_or(1);
    let only = arg(&args, "--surface", "FUZZ_SURFACE");
    // Panics are counted, not printed one by one.
    std::panic::set_hook(Box::new(|_| {}));
    let want = |s: &str| only.as_deref().is_none_or(|o| o == s);
    let mut rows = Vec::new();
    if want("toml") {
        rows.push((
            "mission TOML",
            surface("toml", count, seed, config::strategy(), config::check),
        ));
    }
    if want("wpl") {
        rows.push((
            "WPL file",
            surface("wpl", count, seed, wpl::strategy(), wpl::check),
        ));
    }
    if want("estimates") {
        rows.push((
            "estimate JSON line",
            surface(
                "estimates",
                count,
                seed,
                estimates::strategy(),
                estimates::check,
            ),
        ));
    }
    if want("frames") {
        rows.push((
            "MAVLink datagram",
            surface("frames", count, seed, frames::strategy(), frames::check),
        ));
    }
    if want("upload") {
        rows.push((
            "upload machine",
            surface(
                "upload",
                count,
                seed,
                machines::strategy(),
                machines::check_upload,
            ),
        ));
    }
    if want("download") {
        rows.push((
            "download machine",
            surface(
                "download",
                count,
                seed,
                machines::strategy(),
                machines::check_download,
            ),
        ));
    }
    let _ = std::panic::take_hook();
    println!("| surface | inputs | panics | hangs | false successes | other failures | wall (s) | inputs/s |");
    println!("|---|---:|---:|---:|---:|---:|---:|---:|");
    let mut bad = false;
    for (name, (t, secs)) in &rows {
        println!(
            "| {name} | {} | {} | {} | {} | {} | {secs:.1} | {:.0} |",
            t.inputs,
            t.panics,
            t.hangs,
            t.false_successes,
            t.other,
            t.inputs as f64 / secs.max(1e-9)
        );
        bad |= t.panics + t.hangs + t.false_successes + t.other > 0;
    }
    for (_, (t, _)) in &rows {
        for f in &t.first {
            println!(
                "first failure: {}",
                f.chars().take(2000).collect::<String>()
            );
        }
    }
    if bad {
        std::process::exit(1);
    }
}
