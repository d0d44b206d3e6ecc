//! The reference sweep's CI subset (issue 11): seeded random missions from `plan::sweep`, each
//! planned by the production planner and by the exhaustive reference mode of the same code
//! (every start, no pruning, 1000 iterations, tolerance 1e-7). Every production plan must reach
//! ≥ 99.5 % of its reference, pass the independent feasibility check and report convergence.
//! The whole table (32 missions) is `cargo bench --bench sweep`.

use skyrelay::plan::sweep::{random_mission, run_case};

/// Short missions (N < 200) from the sweep's seeds, both schemes.
const SHORT: &[u64] = &[32, 33, 44, 6, 53];
/// Missions of 100–1000 slots, which start from the coarse stage at slot ×2–4 (seed 2: P2,
/// N = 142, ×2; seed 28: P1, N = 137, ×2; seed 8: P2, N = 431, ×4; seed 25: P1, N = 869 with
/// L_req = 3.51 slots, which caps the coarse stage below ×2, so only the pre-stage at ×2 runs
/// (1.75 coarse delay slots; at ×3, 1.17 slots, the plan ended at 0.99494 of its reference);
/// seed 118: P2, N = 903, unlimited buffer, visibility 0.339 km, whose own-slot subproblems need
/// 229 interior-point iterations: at a cap of 100 the plan ended at 0.968 of its reference;
/// seed 14: P1, N = 143, ×2, unlimited buffer, whose winning start's scoring LP stalled at a
/// relative gap of 3e-9 at the tolerance 1e-9 and hit MaxIterations: the start went unscored and
/// the plan kept the runner-up, 3.4 % lower; seed 113: P1, N = 543, L_req 8.51 at ×4, 2.13
/// coarse delay slots, where the coarse stage led every start to a lower optimum, 0.98923 of
/// its reference, until the level's delay limit kept the mission's delay beyond one slot).
const MEDIUM: &[u64] = &[2, 28, 8, 25, 118, 14, 113];
/// Missions of at least 1000 slots: the two of seeds 1–40 whose reference runs cheapest
/// (22:50 UTC, load average ≈ 5: seed 38 9 s + 91 s, seed 40 40 s + 76 s; seed 24 107 s +
/// 138 s, seeds 11 and 19 several minutes).
const LONG: &[u64] = &[38, 40];

/// Checks one seed; returns the production plan's coarse factor.
fn check(seed: u64) -> u32 {
    let m = random_mission(seed);
    let c = run_case(&m).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
    println!(
        "seed {seed}: {} N = {}: production {:.6e} bit/s ({} its, {:.0} ms), reference {:.6e} \
         ({} its, {:.0} ms), ratio {:.5}",
        m.planner.scheme,
        m.slots(),
        c.production.summary.avg_throughput_bps,
        c.production_iterations,
        c.production_ms,
        c.reference.summary.avg_throughput_bps,
        c.reference_iterations,
        c.reference_ms,
        c.ratio
    );
    assert!(c.feasible.is_ok(), "seed {seed}: {:?}", c.feasible);
    assert!(
        c.scores_below_sca.is_empty(),
        "seed {seed}: exact scores below their certified SCA objectives: {:?}",
        c.scores_below_sca
    );
    assert!(c.ratio >= 0.995, "seed {seed}: ratio {}", c.ratio);
    assert!(c.production.summary.converged, "seed {seed}: not converged");
    // Every start has its record, and the kept one is the best exact score among them.
    let s = &c.production.summary;
    assert!(
        s.starts.len() >= 3,
        "seed {seed}: {} starts",
        s.starts.len()
    );
    let best = s
        .starts
        .iter()
        .filter_map(|r| r.exact_bps)
        .fold(0.0, f64::max);
    assert_eq!(best, s.avg_throughput_bps, "seed {seed}");
    assert_eq!(s.starts.iter().filter(|r| r.best).count(), 1, "seed {seed}");
    // Every start that ran to its end (not pruned) was scored: none is dropped unscored.
    for r in s.starts.iter().filter(|r| !r.pruned) {
        assert!(
            r.exact_bps.is_some(),
            "seed {seed}: {r:?} has no exact score"
        );
    }
    // Long horizons run the coarse stage first and every start's record says how far it got
    // there; short ones are planned directly.
    if m.slots() >= 1000 {
        assert!(
            s.coarse_factor >= 2,
            "seed {seed}: coarse factor {}",
            s.coarse_factor
        );
    }
    if s.coarse_factor > 1 {
        assert!(
            s.starts.iter().all(|r| r.coarse_iterations > 0),
            "seed {seed}: {:?}",
            s.starts
        );
    } else {
        assert_eq!(s.coarse_factor, 1, "seed {seed}");
        assert!(
            s.starts.iter().all(|r| r.coarse_iterations == 0),
            "seed {seed}"
        );
    }
    // The reference is planned directly, every start to the end.
    assert_eq!(c.reference.summary.coarse_factor, 1, "seed {seed}");
    s.coarse_factor
}

#[test]
fn sweep_short_missions_reach_the_reference() {
    for &seed in SHORT {
        assert!(random_mission(seed).slots() < 200, "seed {seed}");
        check(seed);
    }
}

#[test]
fn sweep_medium_missions_reach_the_reference() {
    for &seed in MEDIUM {
        let m = random_mission(seed);
        assert!((100..1000).contains(&m.slots()), "seed {seed}");
        assert!(check(seed) >= 2, "seed {seed}: planned directly");
    }
}

/// About 30 s on a quiet machine, a few minutes beside CI's SITL flights.
#[test]
fn sweep_long_missions_reach_the_reference() {
    for &seed in LONG {
        assert!(random_mission(seed).slots() >= 1000, "seed {seed}");
        check(seed);
    }
}

/// Seed 118 (P2, N = 903, unlimited buffer): with the queue carried in Mbit (1e4–1e5 there,
/// beside positions of order 1 km) its subproblems took 60–250 interior-point iterations and
/// stopped far from their optimum; in the mission's own unit (`subproblem::queue_unit_mbit`)
/// they take 17–67 per SCA iteration (a rejected extrapolation and its plain step included).
#[test]
fn sweep_seed_118_subproblems_stay_well_conditioned() {
    let m = random_mission(118);
    let (_, rep) = skyrelay::plan::make_plan_report(&m).expect("plan");
    for s in rep.coarse.iter().chain(&rep.starts) {
        let worst = s.ipm_iterations.iter().copied().max().unwrap_or(0);
        assert!(
            worst <= 120,
            "{} on {} slots: an SCA iteration took {worst} interior-point iterations ({:?})",
            s.name,
            s.slots,
            s.ipm_iterations
        );
    }
}

/// The plan's own rates, scored without an LP: on a delay-tolerant mission with an unlimited
/// buffer the scoring LP's optimum is greedy — receive at the full FSO rate in every slot and
/// deliver all the queue and the RF rate allow, C_RD[n] = min(R_RF[n], Q[n−1]/δt + C_SR[n]) (a bit
/// delivered earlier never stands in the way of a later one).
fn greedy_bps(m: &skyrelay::config::Mission, plan: &skyrelay::trajectory::Plan) -> f64 {
    let (n, dt) = (m.slots(), m.horizon.slot_s);
    let mut q = m.buffer.initial_bits;
    let mut sum = 0.0;
    for s in &plan.slots[1..=n] {
        let inflow = s.r_fso_bps * dt;
        let out = if s.n >= 2 {
            s.r_rf_bps.min((q + inflow) / dt)
        } else {
            0.0
        };
        q += inflow - out * dt;
        sum += out;
    }
    sum / (n as f64 - 1.0)
}

/// Every scored start's exact score is at least its final SCA objective (a certified lower
/// bound of it: the rate bounds under-estimate the exact rates, so the subproblem's own transmit
/// rates are feasible for the scoring LP; `StartReport::scored_below_sca` allows the solvers'
/// tolerance, 2e-6), and on sweep seed 121 (P2, N = 1231, unlimited buffer) the
/// plan's score is the greedy optimum of its rates. With the queue carried in Mbit in the scoring
/// LP (tens of Gbit there beside rates of order 10 Mbit/s) the LPs of seed 121's hover and
/// ferry-sweep starts stopped AlmostSolved after 200 iterations at tolerance 1e-9 and then ended
/// "Solved" at 1e-7 9 % below their SCA objectives: the plan kept another start, 2.2 % lower.
/// Seed 20 (P1, N = 528, unlimited buffer): four of its LPs stopped short of `Solved` at 1e-9.
#[test]
fn exact_scores_are_never_below_the_certified_sca_objective() {
    for seed in [121, 20] {
        let m = random_mission(seed);
        let (plan, rep) = skyrelay::plan::make_plan_report(&m).expect("plan");
        for s in rep.coarse.iter().chain(&rep.starts) {
            assert!(
                !s.scored_below_sca(),
                "seed {seed}: {} on {} slots scored {:?} bit/s, below its SCA objective {:?}",
                s.name,
                s.slots,
                s.exact_bps,
                s.convergence.last()
            );
        }
        if m.buffer.size_bits.is_infinite() && m.buffer.delay_limit_slots.is_none() {
            let want = greedy_bps(&m, &plan);
            let got = plan.summary.avg_throughput_bps;
            assert!(
                (got - want).abs() <= 1e-7 * want,
                "seed {seed}: scored {got:.9e} bit/s, greedy {want:.9e}"
            );
        }
    }
}
