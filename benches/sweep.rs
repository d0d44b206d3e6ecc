//! The reference sweep (issue 11; harness = false): seeded random missions over the planner's
//! parameter space (`plan::sweep`), each planned by the production planner and by the
//! exhaustive reference mode of the same code (every start, no pruning, 1000 iterations,
//! tolerance 1e-7); prints one row per mission and the worst ratio.
//!
//! Run: `cargo bench --bench sweep` (seeds 1..=32); `-- --count=N` for seeds 1..=N,
//! `-- --seeds=3,17` for given seeds, `-- --list` to print the missions without planning;
//! `-- --production [--trace]` times the production planner alone (with each start's IPM
//! iterations and per-iteration gains), `-- --production --mission=FILE` on a mission file.

use skyrelay::config::Scheme;
use skyrelay::plan::sweep::{machine_reference_ms, random_mission, run_case};

fn main() {
    let arg = |k: &str| std::env::args().find_map(|a| a.strip_prefix(k).map(String::from));
    let count: u64 = arg("--count=").and_then(|v| v.parse().ok()).unwrap_or(32);
    let seeds: Vec<u64> = arg("--seeds=")
        .map(|v| v.split(',').filter_map(|s| s.trim().parse().ok()).collect())
        .unwrap_or_else(|| (1..=count).collect());
    let list = std::env::args().any(|a| a == "--list");
    let production_only = std::env::args().any(|a| a == "--production");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!("skyrelay reference sweep ({cores} cores, release build)");
    println!(
        "machine-speed reference: {:.1} ms (6 SCA iterations, paper default P1, one thread)\n",
        machine_reference_ms()
    );
    println!(
        "{:>4} {:>2} {:>5} {:>4} {:>5} {:>4} {:>4} {:>4} {:>5} {:>8} {:>5} {:>11} {:>11} {:>8} {:>5} {:>5} {:>4} {:>9} {:>9} feasible / starts",
        "seed", "P", "N", "dt", "L m", "H m", "V", "A", "vis", "L_Q", "L_req", "prod bit/s",
        "ref bit/s", "ratio", "p its", "r its", "conv", "prod ms", "ref ms"
    );
    let mut worst: Option<(f64, u64)> = None;
    let mut bad = 0;
    let mut unconverged = 0;
    // `--mission=FILE` (with `--production`): plan that mission file instead of the seeds.
    let file = arg("--mission=");
    let seeds = if file.is_some() { vec![0] } else { seeds };
    for &seed in &seeds {
        let m = match &file {
            Some(f) => {
                let text = std::fs::read_to_string(f).unwrap_or_else(|e| panic!("{f}: {e}"));
                skyrelay::config::Mission::from_toml_str(&text)
                    .unwrap_or_else(|e| panic!("{f}: {e}"))
            }
            None => random_mission(seed),
        };
        let head = format!(
            "{:>4} {:>2} {:>5} {:>4} {:>5} {:>4} {:>4} {:>4} {:>5} {:>8} {:>5}",
            seed,
            if m.planner.scheme == Scheme::DelayLimited {
                "P1"
            } else {
                "P2"
            },
            m.slots(),
            m.horizon.slot_s,
            m.destination_distance_m(),
            m.site.altitude_m,
            m.vehicle.v_max_mps,
            m.vehicle.a_max_mps2,
            m.fso.visibility_km,
            if m.buffer.size_bits.is_finite() {
                format!("{:.2e}", m.buffer.size_bits)
            } else {
                "inf".into()
            },
            m.buffer
                .delay_limit_slots
                .map_or("-".into(), |l| format!("{l}")),
        );
        if list {
            println!("{head}");
            continue;
        }
        if production_only {
            let t = std::time::Instant::now();
            match skyrelay::plan::make_plan_report(&m) {
                Ok((p, rep)) => {
                    if std::env::args().any(|a| a == "--trace") {
                        let tagged = rep.coarse.iter().map(|s| ("coarse ", s));
                        for (tag, s) in tagged.chain(rep.starts.iter().map(|s| ("", s))) {
                            let c = &s.convergence;
                            let rel: Vec<String> = c
                                .windows(2)
                                .map(|w| format!("{:.0e}", (w[1] - w[0]) / w[1].abs().max(1.0)))
                                .collect();
                            println!(
                                "  {tag}{} first {:.4e} last {:.4e} ipm {:?} ms {:.0} | {}",
                                s.name,
                                c.first().copied().unwrap_or(f64::NAN),
                                c.last().copied().unwrap_or(f64::NAN),
                                s.ipm_iterations,
                                s.iteration_ms.iter().sum::<f64>(),
                                rel.join(" ")
                            );
                        }
                    }
                    let ipm: u32 = rep
                        .starts
                        .iter()
                        .map(|s| s.ipm_iterations.iter().sum::<u32>())
                        .sum();
                    let sca: usize = rep.starts.iter().map(|s| s.convergence.len()).sum();
                    let c_ipm: u32 = rep
                        .coarse
                        .iter()
                        .map(|s| s.ipm_iterations.iter().sum::<u32>())
                        .sum();
                    let c_sca: usize = rep.coarse.iter().map(|s| s.convergence.len()).sum();
                    // Interior-point work in N = 200 equivalents (an IPM iteration's cost is
                    // linear in N): load-independent, comparable across the coarse levels.
                    let work: f64 = rep.coarse.iter().chain(&rep.starts).map(work_of).sum();
                    let (chain, winner) = chains(&rep);
                    let coarse = if rep.coarse.is_empty() {
                        String::new()
                    } else {
                        format!(
                            " (+ coarse ×{}: SCA its {c_sca} IPM its {c_ipm})",
                            rep.coarse_factor
                        )
                    };
                    println!(
                        "{head} {:>11.4e} {:>9.0} ms conv {} SCA its {sca} IPM its {ipm}{coarse} work {work:.0} chain {chain:.0} winner's chain {winner:.0} | {}",
                        p.summary.avg_throughput_bps,
                        t.elapsed().as_secs_f64() * 1e3,
                        p.summary.converged,
                        p.summary
                            .starts
                            .iter()
                            .map(|s| format!(
                                "{}{}{} {:.5e}",
                                s.name,
                                if s.best {
                                    "*"
                                } else if s.pruned {
                                    "x"
                                } else {
                                    ""
                                },
                                s.iterations,
                                s.exact_bps.unwrap_or(f64::NAN)
                            ))
                            .collect::<Vec<_>>()
                            .join(", ")
                    );
                }
                Err(e) => println!("{head} failed: {e}"),
            }
            continue;
        }
        match run_case(&m) {
            Ok(c) => {
                if worst.is_none_or(|w| c.ratio < w.0) {
                    worst = Some((c.ratio, seed));
                }
                if c.ratio < 0.995 || c.feasible.is_err() || !c.scores_below_sca.is_empty() {
                    bad += 1;
                }
                if !c.production.summary.converged {
                    unconverged += 1;
                }
                let starts: Vec<String> = c
                    .production
                    .summary
                    .starts
                    .iter()
                    .map(|s| {
                        let tag = if s.best {
                            "*"
                        } else if s.pruned {
                            "x"
                        } else {
                            ""
                        };
                        format!("{}{tag}{}", &s.name[..3.min(s.name.len())], s.iterations)
                    })
                    .collect();
                let best_ref = c.reference.summary.starts.iter().find(|s| s.best);
                println!(
                    "{head} {:>11.4e} {:>11.4e} {:>8.5} {:>5} {:>5} {:>4} {:>9.0} {:>9.0} {} | {} | ref best {}",
                    c.production.summary.avg_throughput_bps,
                    c.reference.summary.avg_throughput_bps,
                    c.ratio,
                    c.production_iterations,
                    c.reference_iterations,
                    if c.production.summary.converged { "yes" } else { "NO" },
                    c.production_ms,
                    c.reference_ms,
                    match (&c.feasible, c.scores_below_sca.is_empty()) {
                        (Ok(()), true) => "ok".to_string(),
                        (Ok(()), false) => format!("scored below SCA: {}", c.scores_below_sca.join("; ")),
                        (Err(e), _) => e.clone(),
                    },
                    starts.join(" "),
                    best_ref.map_or("-".to_string(), |s| format!("{} ({} its)", s.name, s.iterations)),
                );
            }
            Err(e) => {
                bad += 1;
                println!("{head} failed: {e}");
            }
        }
    }
    if let Some((r, s)) = worst {
        println!(
            "\n{} missions: worst ratio {r:.5} (seed {s}); {bad} below 0.995, infeasible, scored below SCA or failed; \
             {unconverged} production plans unconverged",
            seeds.len()
        );
    }
}

/// Interior-point work (N = 200 equivalents) of one start's record.
fn work_of(s: &skyrelay::plan::StartReport) -> f64 {
    s.ipm_iterations.iter().sum::<u32>() as f64 * s.slots as f64 / 200.0
}

/// Lower bounds on the wall time that pruning and parallelism alone could reach, in work
/// units: summed over the levels (coarse levels and the mission's own slots, told apart by
/// their slot counts), the longest start's work (no core count or pruning rule removes it: the
/// start that creeps longest has to run its iterations one after the other), and the eventual
/// winner's own work (an oracle that ran only the winner).
fn chains(rep: &skyrelay::plan::PlanReport) -> (f64, f64) {
    let all: Vec<&skyrelay::plan::StartReport> = rep.coarse.iter().chain(&rep.starts).collect();
    let mut levels: Vec<usize> = all.iter().map(|s| s.slots).collect();
    levels.dedup();
    let (mut chain, mut winner) = (0.0, 0.0);
    for n in levels {
        let level = all.iter().filter(|s| s.slots == n);
        chain += level.clone().map(|s| work_of(s)).fold(0.0, f64::max);
        winner += level
            .filter(|s| Some(s.name) == rep.best)
            .map(|s| work_of(s))
            .sum::<f64>();
    }
    (chain, winner)
}
