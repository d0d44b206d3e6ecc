use super::multistart::COINCIDE_AFTER;
use super::warm::links_moved;
use super::*;
use crate::config::PlanarState;

fn paper_default() -> Mission {
    Mission::from_toml_str(include_str!("../../missions/paper-default.toml"))
        .expect("bundled mission")
}

/// The re-plan mission at whole slot `k` of `plan`, built as `daemon::replan` builds it:
/// measured state = the plan's slot-k state, Q[0] = its queue there, the whole slots left.
fn replan_at(m: &Mission, plan: &Plan, k: usize) -> Mission {
    let s = &plan.slots[k];
    let mut r = m.clone();
    r.horizon.duration_s = m.horizon.duration_s - s.t_s;
    r.vehicle.start = Some(PlanarState {
        x_m: s.x_m,
        y_m: s.y_m,
        vx_mps: s.vx_mps,
        vy_mps: s.vy_mps,
    });
    r.buffer.initial_bits = s.queue_bits;
    r.validate().expect("valid re-plan mission");
    r
}

/// Checks a plan against its mission: V/A limits, dynamics, 0 ≤ Q ≤ L_Q, delay limit.
pub(super) fn assert_valid(m: &Mission, p: &Plan) {
    let (vmax, amax) = (m.vehicle.v_max_mps, m.vehicle.a_max_mps2);
    for s in &p.slots {
        assert!(
            s.vx_mps.hypot(s.vy_mps) <= vmax * (1.0 + 1e-6),
            "slot {}",
            s.n
        );
        assert!(
            s.ax_mps2.hypot(s.ay_mps2) <= amax * (1.0 + 1e-6),
            "slot {}",
            s.n
        );
        assert!(s.queue_bits >= -1.0 && s.queue_bits <= m.buffer.size_bits * (1.0 + 1e-9));
    }
    assert!(p.dynamics_residual() < 1e-6, "{}", p.dynamics_residual());
    if let Some(l) = m.buffer.delay_limit_slots {
        assert!(p.summary.avg_delay_slots <= l * (1.0 + 1e-6));
    }
    assert!(p.summary.avg_throughput_bps > 0.0);
}

/// Two runs from the same start coincide from their first iterate: the later one stops
/// after COINCIDE_AFTER iterations and the earlier one reaches exactly what it reaches alone.
#[test]
fn coinciding_starts_stop_early() {
    let mut m = paper_default();
    m.horizon.duration_s = 60.0;
    let p = Problem::new(&m, Scheme::DelayLimited).unwrap();
    let init = vec![(p.links.balance_point_m(), 0.0); p.n + 2];
    let s = Search::production(&m);
    let (_, alone, a) = best_of(&p, vec![("a", init.clone())], s).unwrap();
    let (_, both, b) = best_of(&p, vec![("a", init.clone()), ("b", init)], s).unwrap();
    assert_eq!(b.name, "a");
    assert_eq!(both.avg_throughput_bps, alone.avg_throughput_bps);
    assert_eq!(b.convergence, a.convergence);
    let second = &b.all[1];
    assert!(second.pruned && second.exact_bps.is_none());
    assert!(
        a.convergence.len() > COINCIDE_AFTER,
        "{}",
        a.convergence.len()
    );
    assert_eq!(second.convergence.len(), COINCIDE_AFTER);
}

#[test]
fn hover_guard_only_when_links_moved() {
    let m = paper_default();
    let mut r = m.clone();
    assert!(!links_moved(&r, &m));
    r.fso.visibility_km = m.fso.visibility_km * (1.0 + 0.5 * GUARD_VISIBILITY_REL);
    r.rf.reference_snr_db += 0.5 * GUARD_SNR_DB;
    assert!(
        !links_moved(&r, &m),
        "small estimate noise is not a link change"
    );
    r.fso.visibility_km = m.fso.visibility_km * (1.0 - 2.0 * GUARD_VISIBILITY_REL);
    assert!(links_moved(&r, &m));
    let mut r = m.clone();
    r.rf.reference_snr_db -= 2.0 * GUARD_SNR_DB;
    assert!(links_moved(&r, &m));
}

/// A warm re-plan after the fog clears (0.8 → 2 km, the hover guard runs) at t = 20 s is
/// valid and within 1 % of the cold multi-start plan.
#[test]
fn warm_replan_after_a_link_change_matches_cold() {
    let m = paper_default();
    let base = make_plan(&m).expect("paper default plan");
    let mut r = replan_at(&m, &base, 20);
    r.fso.visibility_km = 2.0;
    assert!(links_moved(&r, &base.parameters));
    let cold = make_plan(&r).expect("cold re-plan");
    let warm = make_plan_warm(&r, &base, 20.0).expect("warm re-plan");
    println!(
        "fog clears at t = 20 s: cold {} it {:.4e} bit/s; warm {} it {:.4e} bit/s",
        cold.summary.iterations,
        cold.summary.avg_throughput_bps,
        warm.summary.iterations,
        warm.summary.avg_throughput_bps
    );
    assert_valid(&r, &warm);
    assert!(
        warm.summary.avg_throughput_bps >= 0.99 * cold.summary.avg_throughput_bps,
        "warm {} < 0.99 x cold {}",
        warm.summary.avg_throughput_bps,
        cold.summary.avg_throughput_bps
    );
}

/// A delay-limited re-plan at t = 20 s that carries the relay's queue over (≈ 0.9 Gbit
/// mid-sweep) is planned, meets the delay limit and delivers.
#[test]
fn replan_with_initial_queue_is_feasible() {
    let m = paper_default();
    let base = make_plan(&m).expect("paper default plan");
    let r = replan_at(&m, &base, 20);
    assert!(r.buffer.initial_bits > 1e8, "{}", r.buffer.initial_bits);
    let p = make_plan(&r).expect("re-plan with queue");
    assert_valid(&r, &p);
    let s = r.vehicle.start.unwrap();
    assert_eq!((p.slots[0].x_m, p.slots[0].vx_mps), (s.x_m, s.vx_mps));
    assert!((p.slots[0].queue_bits - r.buffer.initial_bits).abs() < 1.0);
}

/// The warm re-plan at t = 20 s (queue carried over, and a measured state off the plan)
/// is valid and within 1 % of the cold multi-start plan's exact throughput.
#[test]
fn warm_replan_matches_cold() {
    let m = paper_default();
    let base = make_plan(&m).expect("paper default plan");
    for (label, off) in [("on plan", 0.0), ("30 m off", 30.0)] {
        let mut r = replan_at(&m, &base, 20);
        if let Some(s) = r.vehicle.start.as_mut() {
            s.x_m += off;
            s.y_m += off;
        }
        let t = Instant::now();
        let cold = make_plan(&r).expect("cold re-plan");
        let cold_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let warm = make_plan_warm(&r, &base, 20.0).expect("warm re-plan");
        let warm_ms = t.elapsed().as_secs_f64() * 1e3;
        println!(
            "t = 20 s re-plan ({label}): cold {cold_ms:.0} ms {} it {:.4e} bit/s; \
             warm {warm_ms:.0} ms {} it {:.4e} bit/s",
            cold.summary.iterations,
            cold.summary.avg_throughput_bps,
            warm.summary.iterations,
            warm.summary.avg_throughput_bps
        );
        assert_valid(&r, &warm);
        let s = r.vehicle.start.unwrap();
        assert_eq!((warm.slots[0].x_m, warm.slots[0].y_m), (s.x_m, s.y_m));
        assert_eq!(warm.slots.len(), r.slots() + 2);
        assert!(
            warm.summary.avg_throughput_bps >= 0.99 * cold.summary.avg_throughput_bps,
            "{label}: warm {} < 0.99 x cold {}",
            warm.summary.avg_throughput_bps,
            cold.summary.avg_throughput_bps
        );
    }
}

/// A start that produced no plan keeps its record with the reason, on the mission's slots and
/// in the coarse stage alike (a coarse failure is not reported as pruned).
#[test]
fn failed_starts_keep_their_records_and_errors() {
    let rep = |name: &'static str, its: usize, error: Option<&str>| StartReport {
        name,
        convergence: vec![1.0; its],
        ipm_iterations: vec![20; its],
        iteration_ms: vec![1.0; its],
        setup_ms: 0.0,
        slots: 200,
        exact_bps: (error.is_none() && its > 0).then_some(2.0e7),
        pruned: false,
        converged: error.is_none(),
        error: error.map(String::from),
    };
    let fine = [rep("hover", 4, None), rep("shuttle", 0, Some("infeasible"))];
    let coarse = [
        rep("hover", 9, None),
        rep("shuttle", 7, None),
        rep("oscillation", 0, Some("numerical failure")),
        rep("ferry-sweep", 5, None),
    ];
    let coarse_its = [
        ("hover", 9),
        ("shuttle", 7),
        ("oscillation", 0),
        ("ferry-sweep", 5),
    ];
    let r = records(&fine, Some("hover"), &coarse_its, &coarse);
    let by = |n: &str| r.iter().find(|s| s.name == n).expect(n);
    assert_eq!(r.len(), 4);
    assert!(by("hover").best && by("hover").error.is_none());
    assert_eq!(by("shuttle").error.as_deref(), Some("infeasible"));
    assert!(!by("shuttle").pruned && by("shuttle").exact_bps.is_none());
    assert_eq!(
        by("oscillation").error.as_deref(),
        Some("numerical failure")
    );
    assert!(!by("oscillation").pruned);
    // Stopped in the coarse stage without a failure: pruned there, no error.
    assert!(by("ferry-sweep").pruned && by("ferry-sweep").error.is_none());
    // The field is left out of plan.json when there is nothing to say.
    let json = serde_json::to_string(by("hover")).unwrap();
    assert!(!json.contains("error"), "{json}");
    assert!(serde_json::to_string(by("shuttle"))
        .unwrap()
        .contains("\"error\":\"infeasible\""));
}
