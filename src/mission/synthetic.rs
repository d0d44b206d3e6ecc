//! Plans built by integrating given accelerations with the paper's slot dynamics: for tests,
//! benchmarks and the mock peers, wherever a known trajectory is needed without the planner.
//!
//! The link-rate and queue columns of a synthetic plan are placeholders (a smooth function of
//! the distance from S and D), not the paper's models: they exist so the exports have
//! something to plot.

use crate::config::Mission;
use crate::trajectory::{Plan, Slot, Summary};

/// A plan whose slot n+1 follows from slot n under `acc[n]` for `slot_s` seconds:
/// `v[n+1] = v[n] + a[n]·δt`, `q[n+1] = q[n] + v[n]·δt + ½·a[n]·δt²` (the paper's (P1) dynamics).
/// Slots n = 0..acc.len() (acc.len() + 1 of them), starting at time `t0_s`.
pub fn plan_from_accelerations(
    mission: &Mission,
    t0_s: f64,
    q0: [f64; 2],
    v0: [f64; 2],
    acc: &[[f64; 2]],
) -> Plan {
    let dt = mission.horizon.slot_s;
    let l = mission.destination_distance_m().max(1.0);
    let rate = |x: f64, y: f64| {
        let ds = x.hypot(y);
        let dd = (x - l).hypot(y);
        (
            1e9 / (1.0 + (ds / 500.0).powi(2)),
            1e9 / (1.0 + (dd / 500.0).powi(2)),
        )
    };
    let mut slots = Vec::with_capacity(acc.len() + 1);
    let (mut q, mut v) = (q0, v0);
    let mut queue = 0.0;
    for n in 0..=acc.len() {
        let a = acc.get(n).copied().unwrap_or([0.0, 0.0]);
        let (r_fso, r_rf) = rate(q[0], q[1]);
        let c = r_fso.min(r_rf);
        queue = (queue + 0.1 * (r_fso - r_rf) * dt).max(0.0);
        slots.push(Slot {
            n,
            t_s: t0_s + n as f64 * dt,
            x_m: q[0],
            y_m: q[1],
            vx_mps: v[0],
            vy_mps: v[1],
            ax_mps2: a[0],
            ay_mps2: a[1],
            r_fso_bps: r_fso,
            r_rf_bps: r_rf,
            c_sr_bps: c,
            c_rd_bps: c,
            queue_bits: queue,
        });
        for k in 0..2 {
            q[k] += v[k] * dt + 0.5 * a[k] * dt * dt;
            v[k] += a[k] * dt;
        }
    }
    let avg = slots.iter().map(|s| s.c_rd_bps).sum::<f64>() / slots.len() as f64;
    Plan {
        parameters: mission.clone(),
        summary: Summary {
            scheme: mission.planner.scheme,
            avg_throughput_bps: avg,
            avg_delay_slots: 0.0,
            iterations: 0,
            solve_ms: 0.0,
            converged: true,
            coarse_factor: 1,
            starts: vec![],
        },
        convergence: vec![],
        slots,
    }
}

/// Accelerations for a rest-to-rest transfer along +x of about `distance_m` after hovering
/// `hover_before` slots: ramp up in whole slots (|a| ≤ `a`), cruise (speed ≤ `v`), ramp down,
/// then hover until `total_slots` accelerations in all.
pub fn transfer_accelerations(
    distance_m: f64,
    v: f64,
    a: f64,
    dt: f64,
    total_slots: usize,
    hover_before: usize,
) -> Vec<[f64; 2]> {
    let mut out = vec![[0.0, 0.0]; hover_before.min(total_slots)];
    // Whole slots: ramp k slots at a' = v'/(k dt), cruise c slots.
    let k = ((v / a) / dt).ceil().max(1.0) as usize;
    let vr = (distance_m / (dt * k as f64)).min(v); // speed reachable in a ramp-cruise-ramp
    let ramp = vr / (k as f64 * dt);
    let ramp_dist = vr * k as f64 * dt; // both ramps together
    let c = ((distance_m - ramp_dist).max(0.0) / (vr * dt)).floor() as usize;
    for _ in 0..k {
        out.push([ramp, 0.0]);
    }
    out.extend(std::iter::repeat_n([0.0, 0.0], c));
    for _ in 0..k {
        out.push([-ramp, 0.0]);
    }
    out.resize(total_slots.max(out.len()), [0.0, 0.0]);
    out.truncate(total_slots);
    out
}
