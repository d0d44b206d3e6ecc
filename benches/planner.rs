//! Planner benchmark (harness = false): prints two tables.
//!
//! 1. Whole plan, paper default (N = 200), P1 and P2, all starts, wall-clock over several runs.
//! 2. Per-SCA-iteration cost for N = 200 … 3200 (T = N·1 s, P1, hover start, a fixed number of
//!    SCA iterations): SCA iterations, interior-point iterations per SCA iteration, ms.
//!
//! Run: `cargo bench --bench planner` (add `-- --quick` for fewer repetitions, `-- --whole` for
//! table 1 only). `-- --sizes=1600`
//! runs only table 2 at the given N (comma-separated), e.g. under
//! `valgrind --tool=cachegrind` to count instructions, which, unlike wall time on a shared VM,
//! are exactly reproducible.

use skyrelay::config::{Mission, Scheme};
use skyrelay::plan::problem::Problem;
use skyrelay::plan::{make_plan_report, sca};
use std::time::Instant;

fn mission() -> Mission {
    Mission::from_toml_str(include_str!("../missions/paper-default.toml")).expect("bundled mission")
}

/// Process CPU time (user + system, all threads), ms, from /proc/self/stat (Linux; the kernel's
/// USER_HZ is 100 on every mainstream distribution). `None` elsewhere.
fn cpu_ms() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks * 10.0)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let only: Option<Vec<usize>> = std::env::args()
        .find_map(|a| a.strip_prefix("--sizes=").map(String::from))
        .map(|v| v.split(',').filter_map(|n| n.trim().parse().ok()).collect());
    let reps = if quick { 3 } else { 7 };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!("skyrelay planner benchmark ({cores} cores available, release build)");
    println!(
        "machine-speed reference: {:.1} ms (6 SCA iterations, paper default P1, one thread; \
         33–80 ms on the project's 2-core VMs: compare figures taken at similar readings)\n",
        skyrelay::plan::sweep::machine_reference_ms()
    );
    if only.is_none() {
        whole_plans(reps);
    }
    if std::env::args().any(|a| a == "--whole") {
        return;
    }
    let default_sizes: &[usize] = if quick {
        &[200, 400, 800, 1600]
    } else {
        &[200, 400, 800, 1600, 3200]
    };
    scaling(only.as_deref().unwrap_or(default_sizes));
}

fn whole_plans(reps: usize) {
    println!("Whole plan, paper default N = 200, all starts ({reps} runs; goal ≤ 150 ms each)");
    println!(
        "{:<22} {:>12} {:>9} {:>8} {:>8} {:>8} {:>7} {:>8} {:>7} {:>8} {:>3} {:>6}  starts (own-slot SCA its, x = pruned, ! = unconverged)",
        "case", "exact bit/s", "median ms", "min ms", "max ms", "CPU ms", "SCA its", "IPM its",
        "c. SCA", "c. IPM", "f", "work",
    );
    println!(
        "  (SCA / IPM its: all starts on the mission's own slots; c.: the coarse stage at slot ×f; \
         work: all IPM iterations in N = 200 equivalents)"
    );
    let cases = [
        ("P1 LQ=2.5e9 Lreq=5", Scheme::DelayLimited, 2.5e9, Some(5.0)),
        ("P2 LQ=2.5e9", Scheme::DelayTolerant, 2.5e9, None),
        ("P2 LQ=inf", Scheme::DelayTolerant, f64::INFINITY, None),
    ];
    for (name, scheme, lq, lreq) in cases {
        let mut m = mission();
        m.planner.scheme = scheme;
        m.buffer.size_bits = lq;
        m.buffer.delay_limit_slots = lreq;
        let mut ms = Vec::new();
        let mut last = None;
        let cpu0 = cpu_ms();
        for _ in 0..reps {
            let t = Instant::now();
            let r = make_plan_report(&m);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            last = Some(r);
        }
        let cpu = match (cpu0, cpu_ms()) {
            (Some(a), Some(b)) => format!("{:.0}", (b - a) / reps as f64),
            _ => "n/a".into(),
        };
        let (plan, rep) = match last {
            Some(Ok(x)) => x,
            Some(Err(e)) => {
                println!("{name:<26} failed: {e}");
                continue;
            }
            None => continue,
        };
        let starts: Vec<String> = rep
            .starts
            .iter()
            .map(|s| {
                let tag = if s.pruned { "x" } else { "" };
                let conv = if s.converged || s.pruned { "" } else { "!" };
                format!("{}{tag}({}{conv})", &s.name[..3], s.convergence.len())
            })
            .collect();
        let (lo, hi) = (
            ms.iter().copied().fold(f64::MAX, f64::min),
            ms.iter().copied().fold(0.0, f64::max),
        );
        let ipm: u32 = rep
            .starts
            .iter()
            .map(|s| s.ipm_iterations.iter().sum::<u32>())
            .sum();
        // The coarse stage (δt·f, N/f slots): its SCA and IPM iterations, and all the IPM work
        // in N = 200 equivalents (an IPM iteration costs ∝ N).
        let c_sca: usize = rep.coarse.iter().map(|s| s.convergence.len()).sum();
        let c_ipm: u32 = rep
            .coarse
            .iter()
            .map(|s| s.ipm_iterations.iter().sum::<u32>())
            .sum();
        let work: f64 = rep
            .coarse
            .iter()
            .chain(&rep.starts)
            .map(|s| s.ipm_iterations.iter().sum::<u32>() as f64 * s.slots as f64 / 200.0)
            .sum();
        let fine_sca: usize = rep.starts.iter().map(|s| s.convergence.len()).sum();
        println!(
            "{:<22} {:>12.5e} {:>9.1} {:>8.1} {:>8.1} {:>8} {:>7} {:>8} {:>7} {:>8} {:>3} {:>6.0}  {}",
            name,
            plan.summary.avg_throughput_bps,
            median(&mut ms),
            lo,
            hi,
            cpu,
            fine_sca,
            ipm,
            c_sca,
            c_ipm,
            rep.coarse_factor.max(1),
            work,
            starts.join(" ")
        );
    }
}

/// Runs per size in table 2: the iterates are identical each time, so the median only takes
/// out this shared VM's timing noise.
const SCALING_RUNS: usize = 3;

fn scaling(sizes: &[usize]) {
    println!(
        "\nPer SCA iteration, P1 (L_Q = 2.5e9, L_req = 5), T = N s, oscillation start, single \
         thread; median of {SCALING_RUNS} runs of 6 SCA iterations (the same iterates each run)"
    );
    println!(
        "{:>6} {:>9} {:>10} {:>12} {:>12} {:>12} {:>12} {:>10} {:>10} {:>10}",
        "N",
        "SCA its",
        "IPM its",
        "IPM/SCA it",
        "ms/SCA it",
        "ms/IPM it",
        "setup ms",
        "nnz(KKT)",
        "nnz(L)",
        "ns/nnz(L)"
    );
    for &n in sizes {
        let mut m = mission();
        m.horizon.duration_s = n as f64;
        let p = match Problem::new(&m, Scheme::DelayLimited) {
            Ok(p) => p,
            Err(e) => {
                println!("{n:>6} failed: {e}");
                continue;
            }
        };
        let xb = p.links.balance_point_m();
        let init: Vec<(f64, f64)> = (0..n + 2)
            .map(|k| (xb + 300.0 * (k as f64 * 0.05).sin(), 0.0))
            .collect();
        let its = 6;
        // tol = 0: run exactly `its` iterations.
        let runs: Vec<_> = (0..SCALING_RUNS)
            .map(|_| sca::run(&p, &init, its, 0.0))
            .collect();
        let mut times: Vec<f64> = runs
            .iter()
            .filter_map(|r| r.as_ref().ok())
            .map(|r| r.iterations.iter().map(|i| i.ms).sum())
            .collect();
        let mut setups: Vec<f64> = runs
            .iter()
            .filter_map(|r| r.as_ref().ok())
            .map(|r| r.setup_ms)
            .collect();
        match runs.into_iter().next().expect("SCALING_RUNS > 0") {
            Ok(run) => {
                let k = run.iterations.len();
                let ipm: u32 = run.iterations.iter().map(|i| i.ipm_iterations).sum();
                let ms = median(&mut times);
                let (nnz_a, nnz_l) = run.kkt_nnz;
                println!(
                    "{:>6} {:>9} {:>10} {:>12.1} {:>12.2} {:>12.3} {:>12.2} {:>10} {:>10} {:>10.1}",
                    n,
                    k,
                    ipm,
                    ipm as f64 / k as f64,
                    ms / k as f64,
                    ms / ipm as f64,
                    median(&mut setups),
                    nnz_a,
                    nnz_l,
                    ms / ipm as f64 * 1e6 / nnz_l.max(1) as f64
                );
            }
            Err(e) => println!("{n:>6} failed: {e}"),
        }
    }
}
