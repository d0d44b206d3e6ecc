use super::*;
use crate::config::{Mission, PlanarState, Scheme};
use crate::plan::sca::run;

fn problem(planar: bool) -> Problem {
    let mut m = Mission::from_toml_str(include_str!("../../../missions/paper-default.toml"))
        .expect("bundled mission");
    m.horizon.duration_s = 40.0;
    if !planar {
        m.vehicle.start = Some(PlanarState {
            x_m: 1000.0,
            y_m: 50.0,
            vx_mps: 5.0,
            vy_mps: 0.0,
        });
    }
    Problem::new(&m, Scheme::DelayLimited).expect("valid")
}

/// Positions x0 + dx·k, y for every slot k = 0..N+1 (metres).
fn line(p: &Problem, x0: f64, dx: f64, y: f64) -> Vec<(f64, f64)> {
    (0..p.n + 2).map(|k| (x0 + dx * k as f64, y)).collect()
}

/// Updating the linearisation in place gives the same subproblem as assembling it afresh
/// at the new point (so the fixed sparsity pattern and the nz-index map are right).
#[test]
fn in_place_update_equals_fresh_assembly() {
    for planar in [true, false] {
        let p = problem(planar);
        let a = line(&p, 1568.0, -5.0, 0.0);
        let b = line(&p, 800.0, 20.0, 30.0);
        let mut updated = Subproblem::new(&p, &a).unwrap();
        updated.solve().unwrap();
        updated.relinearize(&b).unwrap();
        let (_, o1, _) = updated.solve().unwrap();
        let mut fresh = Subproblem::new(&p, &b).unwrap();
        let (_, o2, _) = fresh.solve().unwrap();
        // (The optimal trajectories need not be unique; the optimal values are.)
        assert!(
            (o1 - o2).abs() <= 1e-5 * o2.abs(),
            "planar={planar}: {o1} vs {o2}"
        );
        assert_eq!(updated.nz, fresh.nz);
        assert_eq!(updated.b, fresh.b);
    }
}

/// A backlog Q[0] under a delay limit, linearised where the FSO bound is weak (the vehicle
/// near D, no fixed start state so no rate slacks): the elastic delay row keeps the first
/// subproblem feasible, and the SCA then reaches a plan the exact LP accepts.
#[test]
fn backlog_under_delay_limit_is_feasible_from_a_bad_linearisation() {
    let mut m = Mission::from_toml_str(include_str!("../../../missions/paper-default.toml"))
        .expect("bundled mission");
    m.horizon.duration_s = 60.0;
    m.buffer.initial_bits = 9e8;
    let p = Problem::new(&m, Scheme::DelayLimited).expect("valid");
    assert!(p.start.is_none() && p.end.is_none());
    let at_d: Vec<(f64, f64)> = vec![(2000.0, 0.0); p.n + 2];
    let mut s = Subproblem::new(&p, &at_d).unwrap();
    let (_, obj, _) = s.solve().expect("first subproblem feasible");
    assert!(obj.is_finite());
    let run = run(&p, &at_d, 100, 1e-5).expect("SCA");
    let sc = crate::plan::score::score(&p, &run.trajectory, None).expect("exact LP feasible");
    assert!(sc.avg_throughput_bps > 0.0);
    assert!(
        sc.avg_delay_slots <= 5.0 * (1.0 + 1e-6),
        "{}",
        sc.avg_delay_slots
    );
}

/// The subproblem's objective at the linearisation point's own solution is a lower bound
/// of the exact rates: every t_S, t_D sits below R_FSO, R_RF at the solved positions.
#[test]
fn solution_rates_stay_below_exact_rates() {
    let p = problem(true);
    let a: Vec<(f64, f64)> = vec![(1568.0, 0.0); p.n + 2];
    let mut s = Subproblem::new(&p, &a).unwrap();
    s.solve().unwrap();
    let x = s.solver.solution.x.clone();
    let v = &s.vars;
    let q_unit = super::queue_unit_mbit(&p);
    for k in 1..=p.n {
        let (px, py) = (x[v.x[k]] * 1e3, 0.0);
        // t_S[k] from the queue recursion (it has no column of its own).
        // Q in the solver's unit (`queue_unit_mbit`), Q[0] in Mbit.
        let q_prev = if k == 1 { p.q0 } else { x[v.q[k - 1]] * q_unit };
        let td = if k >= 2 { x[v.td[k]] } else { 0.0 };
        let ts = (x[v.q[k]] * q_unit - q_prev) / p.dt + td;
        assert!(ts >= -1e-7, "slot {k}: t_S = {ts}");
        assert!(ts <= p.links.r_fso(px, py) / 1e6 * (1.0 + 1e-7) + 1e-9);
        if k >= 2 {
            assert!(x[v.td[k]] <= p.links.r_rf(px, py) / 1e6 * (1.0 + 1e-7) + 1e-9);
        }
    }
}

/// The velocity in its own unit (`velocity_unit_km`, A_max·δt²): six SCA iterations of the
/// paper default (N = 200, P1) from hover and from the shuttle take at most 125 interior-point
/// iterations (116 and 116 measured; with the velocity in km per slot 134 and 158), and the
/// solution keeps V_max and A_max in SI.
#[test]
fn velocity_unit_keeps_subproblems_short_and_limits_exact() {
    let m = Mission::from_toml_str(include_str!("../../../missions/paper-default.toml"))
        .expect("bundled mission");
    let p = Problem::new(&m, Scheme::DelayLimited).expect("valid");
    assert_eq!(p.n, 200);
    let l = p.links.l_m;
    let xb = p.links.balance_point_m();
    for (name, at) in [
        ("hover", vec![(xb, 0.0); p.n + 2]),
        ("shuttle", crate::plan::baselines::shuttle(&p, 0.0, l)),
    ] {
        let r = run(&p, &at, 6, 0.0).unwrap();
        let ipm: Vec<u32> = r.iterations.iter().map(|i| i.ipm_iterations).collect();
        let total: u32 = ipm.iter().sum();
        assert!(total <= 125, "{name}: {ipm:?}");
        let t = r.trajectory;
        for k in 0..t.len() {
            let v = t.vx[k].hypot(t.vy[k]);
            assert!(
                v <= m.vehicle.v_max_mps * (1.0 + 1e-6),
                "{name} slot {k}: {v} m/s"
            );
            if k + 1 < t.len() {
                let a = t.ax[k].hypot(t.ay[k]);
                assert!(
                    a <= m.vehicle.a_max_mps2 * (1.0 + 1e-6),
                    "{name} slot {k}: {a} m/s²"
                );
            }
        }
    }
}

/// A solve depends only on the data, not on the solver's earlier solves, and a stop flag that
/// stays clear changes nothing: the speculative plain step (`multistart::Plain`) runs on a
/// second solver built from the same start and must give the start's own solver's result to
/// the bit. A set flag stops the solve.
#[test]
fn a_solve_does_not_depend_on_earlier_solves_or_a_clear_stop_flag() {
    for planar in [true, false] {
        let p = problem(planar);
        let init = line(&p, 1568.0, -5.0, 0.0);
        let b = line(&p, 800.0, 20.0, 30.0);
        let c = line(&p, 1200.0, 3.0, -10.0);
        let mut own = Subproblem::new(&p, &init).unwrap();
        own.solve().unwrap();
        own.relinearize(&b).unwrap();
        own.solve().unwrap();
        own.relinearize(&c).unwrap();
        let (t1, o1, i1) = own.solve().unwrap();
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let mut twin = Subproblem::new(&p, &init).unwrap();
        twin.stop_when(stop.clone());
        twin.relinearize(&c).unwrap();
        let (t2, o2, i2) = twin.solve().unwrap();
        assert_eq!(o1.to_bits(), o2.to_bits(), "{o1} vs {o2}");
        assert_eq!(i1, i2);
        assert_eq!(t1, t2);
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        twin.relinearize(&b).unwrap();
        assert!(
            matches!(twin.solve(), Err(PlanError::Numerical { ref status, .. }) if status == "CallbackTerminated")
        );
    }
}

/// A solve with a threshold above its optimum is given up on its dual bound, sooner than the
/// full solve ends; one with a threshold below its optimum runs to the full solve's result to
/// the bit; and a threshold is used by that solve only.
#[test]
fn a_solve_is_given_up_only_when_its_dual_bound_is_below_the_threshold() {
    for planar in [true, false] {
        let p = problem(planar);
        let init = line(&p, 1568.0, -5.0, 0.0);
        let b = line(&p, 800.0, 20.0, 30.0);
        let mut full = Subproblem::new(&p, &init).unwrap();
        full.relinearize(&b).unwrap();
        let (t1, o1, i1) = full.solve().unwrap();
        let mut sub = Subproblem::new(&p, &init).unwrap();
        sub.relinearize(&b).unwrap();
        match sub.solve_unless_below(o1 * 1.01).unwrap() {
            Err(BelowThreshold { ipm_iterations }) => {
                assert!(ipm_iterations < i1, "{ipm_iterations} of {i1}")
            }
            Ok((_, o, _)) => panic!("planar={planar}: not given up, solved to {o} < {}", o1),
        }
        // Just above the reported optimum is within the margin: the solve runs to its end.
        let (t2, o2, i2) = sub.solve_unless_below(o1).unwrap().expect("solved");
        assert_eq!((o1.to_bits(), i1), (o2.to_bits(), i2), "{o1} vs {o2}");
        assert_eq!(t1, t2);
        let (_, o3, i3) = sub.solve_unless_below(o1 * 0.99).unwrap().expect("solved");
        assert_eq!((o1.to_bits(), i1), (o3.to_bits(), i3));
        // The threshold is gone after its solve, also after a solve that gave up.
        sub.solve_unless_below(o1 * 1.01)
            .unwrap()
            .expect_err("given up");
        let (_, o4, i4) = sub.solve().unwrap();
        assert_eq!((o1.to_bits(), i1), (o4.to_bits(), i4));
    }
}
