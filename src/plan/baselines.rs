//! The paper's two baselines (Section V-D) and the SCA's initial trajectories.
//!
//! * Static relaying: hover at `planner.static_x_m` (default: the FSO/RF balance point) for the
//!   whole horizon.
//! * Data ferrying: hover inside the d1 zone of S loading, fly to the d2 zone of D at V_max/A_max
//!   without communicating, hover there unloading. Communication happens only while hovering
//!   inside the zones (the reading that lands on the paper's 5.6175e7 bit/s). The hover points
//!   inside the zones and the departure slot are chosen to maximise the delivered data.
//!
//! Both use an unlimited buffer and are scored by the same exact LP as every plan.

use super::problem::{Problem, Trajectory};
use super::PlanError;

/// Accelerations (m/s², one per slot) of the shortest symmetric trapezoidal move over `dist_m`
/// (signed) from rest to rest within V_max/A_max on the slot grid: accelerate for m slots,
/// cruise for c, decelerate for m, with |a| = dist/(δt²·m·(m+c)).
pub(crate) fn rest_to_rest_move(dist_m: f64, vmax: f64, amax: f64, dt: f64) -> Vec<f64> {
    let d = dist_m.abs();
    if d < 1e-9 {
        return Vec::new();
    }
    let mut best: Option<(usize, usize, usize)> = None;
    let m_hi = ((d / (amax * dt * dt)).sqrt().ceil() as usize + 1).max(1);
    for m in 1..=m_hi {
        let mf = m as f64;
        let c1 = d / (amax * dt * dt * mf) - mf;
        let c2 = d / (vmax * dt) - mf;
        let c = c1.max(c2).max(0.0);
        // Guard against rounding pushing a hair over the limits.
        let c = (c - 1e-9).ceil().max(0.0) as usize;
        let k = 2 * m + c;
        if best.is_none_or(|(bk, _, _)| k < bk) {
            best = Some((k, m, c));
        }
    }
    let Some((_, m, c)) = best else {
        return Vec::new();
    };
    let a = dist_m / (dt * dt * m as f64 * (m + c) as f64);
    let mut acc = vec![a; m];
    acc.extend(std::iter::repeat_n(0.0, c));
    acc.extend(std::iter::repeat_n(-a, m));
    acc
}

/// Static relaying at `x_m` (y = 0) for slots 0..N+1.
pub(crate) fn static_hover(p: &Problem, x_m: f64) -> Trajectory {
    Trajectory::hover(x_m, 0.0, p.n + 2)
}

/// A data-ferrying trajectory and its communication masks.
pub struct Ferry {
    pub trajectory: Trajectory,
    pub(crate) sr: Vec<bool>,
    pub(crate) rd: Vec<bool>,
}

/// Hover at x1 until slot `n_dep`, fly rest-to-rest to x2, hover there until N+1.
fn ferry_path(p: &Problem, x1: f64, n_dep: usize, acc: &[f64]) -> Trajectory {
    let n = p.n;
    let mut ax = vec![0.0; n + 1];
    for (i, a) in acc.iter().enumerate() {
        if n_dep + i <= n {
            ax[n_dep + i] = *a;
        }
    }
    let ay = vec![0.0; n + 1];
    Trajectory::integrate([x1, 0.0, 0.0, 0.0], &ax, &ay, p.dt)
}

/// The best data-ferrying trajectory for zones d1 (around S) and d2 (around D), metres.
pub fn ferry(p: &Problem, d1_m: f64, d2_m: f64) -> Result<Ferry, PlanError> {
    let n = p.n;
    let l = p.links.l_m;
    let vmax = p.vmax * 1e3 / p.dt;
    let amax = p.amax * 1e3 / (p.dt * p.dt);
    let mut best: Option<(f64, f64, f64, usize)> = None;
    let grid = 8;
    for i in 0..=grid {
        let x1 = d1_m.min(l) * i as f64 / grid as f64;
        let rf = p.links.r_fso(x1, 0.0) * p.dt;
        for j in 0..=grid {
            let x2 = l - d2_m.min(l) * j as f64 / grid as f64;
            let rr = p.links.r_rf(x2, 0.0) * p.dt;
            let k = rest_to_rest_move(x2 - x1, vmax, amax, p.dt).len();
            if k > n {
                continue;
            }
            // Loading slots 1..=n_dep (v = 0 at n_dep), unloading slots n_dep+k..=N.
            for n_dep in 1..=n.saturating_sub(k) {
                let loaded = p.q0 * 1e6 + n_dep as f64 * rf;
                let first = (n_dep + k).max(2);
                let slots = (n + 1).saturating_sub(first) as f64;
                let delivered = loaded.min(slots * rr);
                if best.is_none_or(|b| delivered > b.0) {
                    best = Some((delivered, x1, x2, n_dep));
                }
            }
        }
    }
    let Some((_, x1, x2, n_dep)) = best else {
        return Err(PlanError::Infeasible {
            status: "not solved: kinematic pre-check".into(),
            what: format!(
                "data ferrying: the flight between the d1 and d2 zones does not fit in the \
                 horizon of {n} slots"
            ),
        });
    };
    let acc = rest_to_rest_move(x2 - x1, vmax, amax, p.dt);
    let trajectory = ferry_path(p, x1, n_dep, &acc);
    let hover = |k: usize| trajectory.vx[k].abs() < 1e-9 && trajectory.vy[k].abs() < 1e-9;
    let sr = (0..n + 2)
        .map(|k| hover(k) && trajectory.x[k].hypot(trajectory.y[k]) <= d1_m + 1e-9)
        .collect();
    let rd = (0..n + 2)
        .map(|k| hover(k) && (trajectory.x[k] - l).hypot(trajectory.y[k]) <= d2_m + 1e-9)
        .collect();
    Ok(Ferry { trajectory, sr, rd })
}

/// A shuttle: rest-to-rest moves at V_max/A_max back and forth between x1 and x2 (starting at
/// x1), without dwelling (positions only: an SCA start for store-and-carry with a finite buffer).
pub(crate) fn shuttle(p: &Problem, x1: f64, x2: f64) -> Vec<(f64, f64)> {
    let vmax = p.vmax * 1e3 / p.dt;
    let amax = p.amax * 1e3 / (p.dt * p.dt);
    let there = rest_to_rest_move(x2 - x1, vmax, amax, p.dt);
    let back: Vec<f64> = there.iter().map(|a| -a).collect();
    let mut ax = Vec::with_capacity(p.n + 1);
    while ax.len() < p.n + 1 && !there.is_empty() {
        ax.extend_from_slice(&there);
        ax.extend_from_slice(&back);
    }
    ax.resize(p.n + 1, 0.0);
    let ay = vec![0.0; p.n + 1];
    let t = Trajectory::integrate([x1, 0.0, 0.0, 0.0], &ax, &ay, p.dt);
    t.x.into_iter().map(|x| (x, 0.0)).collect()
}

/// Ferry cycles: hover at x1 for `load` slots, move rest-to-rest at V_max/A_max to x2, hover
/// there for `unload` slots, move back, and so on over the horizon (positions only: an SCA start
/// whose cycle period matches the buffer's fill and drain times).
pub(crate) fn ferry_cycles(
    p: &Problem,
    x1: f64,
    x2: f64,
    load: usize,
    unload: usize,
) -> Vec<(f64, f64)> {
    let vmax = p.vmax * 1e3 / p.dt;
    let amax = p.amax * 1e3 / (p.dt * p.dt);
    let there = rest_to_rest_move(x2 - x1, vmax, amax, p.dt);
    let back: Vec<f64> = there.iter().map(|a| -a).collect();
    let mut ax = Vec::with_capacity(p.n + 1);
    while ax.len() < p.n + 1 {
        ax.extend(std::iter::repeat_n(0.0, load.max(1)));
        ax.extend_from_slice(&there);
        ax.extend(std::iter::repeat_n(0.0, unload.max(1)));
        ax.extend_from_slice(&back);
    }
    ax.truncate(p.n + 1);
    let ay = vec![0.0; p.n + 1];
    let t = Trajectory::integrate([x1, 0.0, 0.0, 0.0], &ax, &ay, p.dt);
    t.x.into_iter().map(|x| (x, 0.0)).collect()
}

/// An oscillation x(t) = x_c + A·sin(ω·t) within V_max/A_max (positions only: an SCA start).
pub fn oscillation(p: &Problem, x_c: f64, amp: f64) -> Vec<(f64, f64)> {
    let vmax = p.vmax * 1e3 / p.dt;
    let amax = p.amax * 1e3 / (p.dt * p.dt);
    let amp = amp.max(1.0);
    let w = (vmax / amp).min((amax / amp).sqrt());
    (0..p.n + 2)
        .map(|k| (x_c + amp * (w * k as f64 * p.dt).sin(), 0.0))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rest_to_rest_move_reaches_target_within_limits() {
        for (d, dt) in [
            (1400.0, 1.0),
            (2000.0, 1.0),
            (37.0, 0.5),
            (-800.0, 1.0),
            (3.0, 1.0),
        ] {
            let acc = rest_to_rest_move(d, 50.0, 5.0, dt);
            let (mut x, mut v) = (0.0, 0.0);
            for a in &acc {
                assert!(a.abs() <= 5.0 + 1e-9);
                x += v * dt + 0.5 * a * dt * dt;
                v += a * dt;
                assert!(v.abs() <= 50.0 + 1e-9);
            }
            assert!((x - d).abs() < 1e-6 && v.abs() < 1e-9, "d={d}: x={x} v={v}");
        }
        // 2000 m at 50 m/s, 5 m/s²: 10 s up, 30 s cruise, 10 s down.
        assert_eq!(rest_to_rest_move(2000.0, 50.0, 5.0, 1.0).len(), 50);
    }
}
