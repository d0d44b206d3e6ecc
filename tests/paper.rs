//! The paper's Table, the weather result and the plan invariants (issue 2, "Tests").

use skyrelay::config::{Mission, PlanarState, Scheme};
use skyrelay::link::Links;
use skyrelay::plan::{make_plan, make_plan_report, PlanError};
use skyrelay::trajectory::Plan;

fn mission(scheme: Scheme, lq: f64, lreq: Option<f64>) -> Mission {
    let mut m = Mission::from_toml_str(include_str!("../missions/paper-default.toml")).unwrap();
    m.planner.scheme = scheme;
    m.buffer.size_bits = lq;
    m.buffer.delay_limit_slots = lreq;
    m
}

/// Every plan: N+2 slots, |v| ≤ V_max at every slot, |a| ≤ A_max for n = 0..N, discrete
/// dynamics to 1e-6 relative, 0 ≤ Q ≤ L_Q, rates within the exact link rates, the queue
/// recursion, the delay limit, and the SCA record (non-decreasing, at most the exact score).
fn check_invariants(p: &Plan) {
    let m = &p.parameters;
    let n = m.slots();
    assert_eq!(p.slots.len(), n + 2);
    let vmax = m.vehicle.v_max_mps;
    let amax = m.vehicle.a_max_mps2;
    let dt = m.horizon.slot_s;
    let lq = m.buffer.size_bits;
    for (k, s) in p.slots.iter().enumerate() {
        assert_eq!(s.n, k);
        assert!(
            s.vx_mps.hypot(s.vy_mps) <= vmax * (1.0 + 1e-6),
            "slot {k}: speed {}",
            s.vx_mps.hypot(s.vy_mps)
        );
        if k <= n {
            assert!(
                s.ax_mps2.hypot(s.ay_mps2) <= amax * (1.0 + 1e-6),
                "slot {k}: accel {}",
                s.ax_mps2.hypot(s.ay_mps2)
            );
        }
        assert!(
            s.queue_bits >= 0.0 && s.queue_bits <= lq * (1.0 + 1e-9),
            "slot {k}: Q {}",
            s.queue_bits
        );
        assert!(s.c_sr_bps >= 0.0 && s.c_sr_bps <= s.r_fso_bps * (1.0 + 1e-9));
        assert!(s.c_rd_bps >= 0.0 && s.c_rd_bps <= s.r_rf_bps * (1.0 + 1e-9));
        let l = Links::from_mission(m).unwrap();
        assert!((s.r_fso_bps - l.r_fso(s.x_m, s.y_m)).abs() <= 1e-9 * s.r_fso_bps.max(1.0));
        assert!((s.r_rf_bps - l.r_rf(s.x_m, s.y_m)).abs() <= 1e-9 * s.r_rf_bps.max(1.0));
    }
    assert_eq!(p.slots[0].c_sr_bps, 0.0);
    assert_eq!(p.slots[1].c_rd_bps, 0.0);
    // Queue recursion Q[n] = Q[n-1] + (C_SR - C_RD)·δt, to the LP's tolerance (1e-6 of L_Q or
    // of one slot's traffic).
    let scale = p
        .slots
        .iter()
        .map(|s| s.r_fso_bps.max(s.r_rf_bps))
        .fold(0.0, f64::max)
        * dt;
    for k in 1..=n {
        let (a, b) = (&p.slots[k - 1], &p.slots[k]);
        let want = a.queue_bits + (b.c_sr_bps - b.c_rd_bps) * dt;
        assert!(
            (b.queue_bits - want).abs() <= 1e-5 * scale,
            "queue at {k}: {} vs {want}",
            b.queue_bits
        );
    }
    let res = p.dynamics_residual();
    assert!(res <= 1e-6, "dynamics residual {res}");
    // Exact throughput recomputed from the slots.
    let sum: f64 = p.slots[2..=n].iter().map(|s| s.c_rd_bps).sum();
    let avg = sum / (n as f64 - 1.0);
    assert!((avg - p.summary.avg_throughput_bps).abs() <= 1e-9 * avg.max(1.0));
    if m.planner.scheme == Scheme::DelayLimited {
        let lreq = m.buffer.delay_limit_slots.unwrap();
        assert!(
            p.summary.avg_delay_slots <= lreq * (1.0 + 1e-5),
            "delay {}",
            p.summary.avg_delay_slots
        );
    }
    let c = &p.convergence;
    if matches!(
        m.planner.scheme,
        Scheme::DelayLimited | Scheme::DelayTolerant
    ) {
        assert!(!c.is_empty());
        assert_eq!(c.len() as u32, p.summary.iterations);
        for w in c.windows(2) {
            assert!(
                w[1] >= w[0] * (1.0 - 1e-6),
                "SCA objective decreased: {} -> {}",
                w[0],
                w[1]
            );
        }
        let last = *c.last().unwrap();
        assert!(
            p.summary.avg_throughput_bps >= last * (1.0 - 1e-6),
            "exact {} < SCA {}",
            p.summary.avg_throughput_bps,
            last
        );
    }
    assert!(p.summary.solve_ms > 0.0);
}

#[test]
fn table_static_relaying() {
    // At the paper's x_s = 1568 m.
    let mut m = mission(Scheme::Static, 2.5e9, Some(5.0));
    m.planner.static_x_m = Some(1568.0);
    let p = make_plan(&m).unwrap();
    check_invariants(&p);
    let r = p.summary.avg_throughput_bps / 2.0203e7;
    assert!(
        (r - 1.0).abs() < 5e-4,
        "static at 1568 m: {}",
        p.summary.avg_throughput_bps
    );
    // At our own balance point (default): within 0.5 % of the Table, and no worse than 1568 m.
    m.planner.static_x_m = None;
    let q = make_plan(&m).unwrap();
    check_invariants(&q);
    let r = q.summary.avg_throughput_bps / 2.0203e7;
    assert!(
        (r - 1.0).abs() < 5e-3,
        "static at balance: {}",
        q.summary.avg_throughput_bps
    );
    assert!(q.summary.avg_throughput_bps >= p.summary.avg_throughput_bps);
    assert!(q
        .slots
        .iter()
        .all(|s| (s.x_m - q.slots[0].x_m).abs() < 1e-9));
}

#[test]
fn table_data_ferrying() {
    let m = mission(Scheme::Ferry, 2.5e9, Some(5.0));
    let p = make_plan(&m).unwrap();
    check_invariants(&p);
    let r = p.summary.avg_throughput_bps / 5.6175e7;
    assert!(
        (r - 1.0).abs() < 0.03,
        "ferry: {}",
        p.summary.avg_throughput_bps
    );
    // Communicates only while hovering inside its zones.
    for s in &p.slots {
        if s.c_sr_bps > 0.0 {
            assert!(s.x_m.hypot(s.y_m) <= 300.0 + 1e-6 && s.vx_mps == 0.0);
        }
        if s.c_rd_bps > 0.0 {
            assert!((2000.0 - s.x_m).abs() <= 300.0 + 1e-6 && s.vx_mps == 0.0);
        }
    }
}

#[test]
fn table_p1_delay_limited() {
    let m = mission(Scheme::DelayLimited, 2.5e9, Some(5.0));
    let p = make_plan(&m).unwrap();
    check_invariants(&p);
    assert!(
        p.summary.avg_throughput_bps >= 0.99 * 2.28e7,
        "P1: {}",
        p.summary.avg_throughput_bps
    );
}

#[test]
fn table_p2_finite_buffer() {
    let m = mission(Scheme::DelayTolerant, 2.5e9, None);
    let p = make_plan(&m).unwrap();
    check_invariants(&p);
    assert!(
        p.summary.avg_throughput_bps >= 0.99 * 4.08e7,
        "P2: {}",
        p.summary.avg_throughput_bps
    );
}

#[test]
fn table_p2_infinite_buffer() {
    let m = mission(Scheme::DelayTolerant, f64::INFINITY, None);
    let (p, rep) = make_plan_report(&m).unwrap();
    check_invariants(&p);
    assert!(
        p.summary.avg_throughput_bps >= 0.99 * 7.08e7,
        "P2 inf: {}",
        p.summary.avg_throughput_bps
    );
    // Several starts ran (the coarse stage's included) and the best was kept.
    assert!(rep.starts.len() + rep.coarse.len() >= 3);
    assert!(p.summary.starts.len() >= 3);
    let best = rep
        .starts
        .iter()
        .filter_map(|s| s.exact_bps)
        .fold(0.0, f64::max);
    assert_eq!(best, p.summary.avg_throughput_bps);
}

#[test]
fn weather_moves_balance_point_and_time_toward_s() {
    // The paper's Fig. (weather): delay-tolerant, unlimited buffer.
    let mut prev: Option<(f64, f64)> = None;
    for vis in [2.0, 0.8, 0.5, 0.2] {
        let mut m = mission(Scheme::DelayTolerant, f64::INFINITY, None);
        m.fso.visibility_km = vis;
        let xb = Links::from_mission(&m).unwrap().balance_point_m();
        let p = make_plan(&m).unwrap();
        check_invariants(&p);
        let near_s =
            p.slots.iter().filter(|s| s.x_m < 1000.0).count() as f64 / p.slots.len() as f64;
        if let Some((pxb, pshare)) = prev {
            assert!(xb < pxb, "balance point at {vis} km: {xb} !< {pxb}");
            assert!(
                near_s > pshare,
                "time share near S at {vis} km: {near_s} !> {pshare}"
            );
        }
        prev = Some((xb, near_s));
    }
}

#[test]
fn start_end_states_and_initial_queue_are_honoured() {
    let mut m = mission(Scheme::DelayLimited, 2.5e9, Some(5.0));
    m.horizon.duration_s = 60.0;
    let st = PlanarState {
        x_m: 1200.0,
        y_m: 150.0,
        vx_mps: 10.0,
        vy_mps: -5.0,
    };
    let en = PlanarState {
        x_m: 1500.0,
        y_m: 0.0,
        vx_mps: 0.0,
        vy_mps: 0.0,
    };
    m.vehicle.start = Some(st);
    m.vehicle.end = Some(en);
    m.buffer.initial_bits = 2e8;
    let p = make_plan(&m).unwrap();
    check_invariants(&p);
    let (a, b) = (&p.slots[0], p.slots.last().unwrap());
    for (got, want) in [
        (a.x_m, st.x_m),
        (a.y_m, st.y_m),
        (a.vx_mps, st.vx_mps),
        (a.vy_mps, st.vy_mps),
        (b.x_m, en.x_m),
        (b.y_m, en.y_m),
        (b.vx_mps, en.vx_mps),
        (b.vy_mps, en.vy_mps),
    ] {
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }
    assert_eq!(a.queue_bits, 2e8);
    assert!(
        p.slots.iter().any(|s| s.y_m.abs() > 1.0),
        "the plan left y = 0 from the start"
    );
}

#[test]
fn unreachable_end_state_is_infeasible_with_solver_status() {
    let mut m = mission(Scheme::DelayTolerant, 2.5e9, None);
    m.vehicle.start = Some(PlanarState {
        x_m: 0.0,
        y_m: 0.0,
        vx_mps: 0.0,
        vy_mps: 0.0,
    });
    m.vehicle.end = Some(PlanarState {
        x_m: 20_000.0,
        y_m: 0.0,
        vx_mps: 0.0,
        vy_mps: 0.0,
    });
    match make_plan(&m) {
        Err(PlanError::Infeasible { status, what }) => {
            assert!(status.contains("Infeasible"), "{status}");
            assert!(what.contains("vehicle.end"), "{what}");
        }
        other => panic!("expected Infeasible, got {other:?}"),
    }
}

#[test]
fn bad_input_names_its_field() {
    let base = mission(Scheme::DelayLimited, 2.5e9, Some(5.0));
    type Edit = Box<dyn Fn(&mut Mission)>;
    let cases: Vec<(&str, Edit)> = vec![
        (
            "vehicle.v_max_mps",
            Box::new(|m| m.vehicle.v_max_mps = -1.0),
        ),
        (
            "vehicle.a_max_mps2",
            Box::new(|m| m.vehicle.a_max_mps2 = f64::NAN),
        ),
        ("fso.visibility_km", Box::new(|m| m.fso.visibility_km = 0.0)),
        (
            "fso.average_to_peak",
            Box::new(|m| m.fso.average_to_peak = 0.5),
        ),
        ("buffer.size_bits", Box::new(|m| m.buffer.size_bits = 0.0)),
        (
            "buffer.delay_limit_slots",
            Box::new(|m| m.buffer.delay_limit_slots = None),
        ),
        (
            "buffer.initial_bits",
            Box::new(|m| m.buffer.initial_bits = 3e9),
        ),
        (
            "horizon.duration_s / horizon.slot_s",
            Box::new(|m| m.horizon.duration_s = 2.0),
        ),
        (
            "replan.refine_gain",
            Box::new(|m| m.replan.refine_gain = 1.5),
        ),
        ("replan.drift_m", Box::new(|m| m.replan.drift_m = 0.0)),
        (
            "replan.min_interval_s",
            Box::new(|m| m.replan.min_interval_s = -1.0),
        ),
        (
            "vehicle.start.|(vx_mps, vy_mps)|",
            Box::new(|m| {
                m.vehicle.start = Some(PlanarState {
                    x_m: 0.0,
                    y_m: 0.0,
                    vx_mps: 60.0,
                    vy_mps: 0.0,
                })
            }),
        ),
    ];
    for (field, f) in cases {
        let mut m = base.clone();
        f(&mut m);
        let e = make_plan(&m).expect_err(field);
        assert!(e.to_string().contains(field), "{field}: {e}");
    }
    // A baseline cannot start from a given state.
    let mut m = mission(Scheme::Static, 2.5e9, Some(5.0));
    m.vehicle.start = Some(PlanarState {
        x_m: 0.0,
        y_m: 0.0,
        vx_mps: 0.0,
        vy_mps: 0.0,
    });
    assert!(
        matches!(make_plan(&m), Err(PlanError::BadParameter { field, .. }) if field == "vehicle.start")
    );
}
