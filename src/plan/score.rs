//! The exact score of a FIXED trajectory: the best average throughput its exact link rates can
//! carry, with the relay's queue, buffer and delay constraints. A linear program over the
//! transmit rates, solved with Clarabel. Every plan (SCA or baseline) is scored by it.
//!
//! ```text
//! max (1/(N−1)) Σ_{n=2..N} C_RD[n]   (paper eq. (AverageThroughput))
//! s.t. 0 ≤ C_SR[n] ≤ R_FSO[n], n = 1..N;  0 ≤ C_RD[n] ≤ R_RF[n], n = 2..N;
//!      Q[n] = Q[n−1] + (C_SR[n] − C_RD[n])·δt  (Q[0] given, C_RD[1] = 0)   (eq. (Q[n]))
//!      0 ≤ Q[n] ≤ L_Q (no upper rows when L_Q = ∞);  Σ Q[n] ≤ L_req·δt·Σ C_SR[n] (P1 only).
//! ```
//! Q ≥ 0 is the causality constraint `C_RD[n] ≤ Q[n−1]/δt + C_SR[n]` of eq. (C_RD).
//! A tiny cost ε·Σ C_SR picks, among the optimal solutions, the one that does not pull data
//! it will never deliver (it cannot lower the throughput: each delivered bit needs one sent).

use super::problem::{infeasible, settings, usable, Problem, Rows, Trajectory};
use super::subproblem::queue_unit_mbit;
use super::PlanError;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSolver, IPSolver};

/// The result of scoring a trajectory, SI units; vectors have one entry per slot 0..N+1.
#[derive(Debug, Clone, PartialEq)]
pub struct Score {
    pub r_fso_bps: Vec<f64>,
    pub r_rf_bps: Vec<f64>,
    pub c_sr_bps: Vec<f64>,
    pub c_rd_bps: Vec<f64>,
    pub queue_bits: Vec<f64>,
    pub avg_throughput_bps: f64,
    pub avg_delay_slots: f64,
    /// Interior-point iterations of the LP.
    pub ipm_iterations: u32,
}

/// Which slots may carry traffic on each hop (the ferry baseline communicates only while
/// hovering inside its zones); `None` means every slot.
pub struct Masks<'a> {
    pub(crate) sr: &'a [bool],
    pub(crate) rd: &'a [bool],
}

const EPS_SR: f64 = 1e-6;

/// Scores `traj` (slots 0..N+1) under the exact rates.
pub fn score(p: &Problem, traj: &Trajectory, masks: Option<Masks>) -> Result<Score, PlanError> {
    let n = p.n;
    if traj.len() != n + 2 {
        return Err(PlanError::Solver(format!(
            "trajectory has {} slots, expected N+2 = {}",
            traj.len(),
            n + 2
        )));
    }
    let r_fso: Vec<f64> = (0..n + 2)
        .map(|k| p.links.r_fso(traj.x[k], traj.y[k]))
        .collect();
    let r_rf: Vec<f64> = (0..n + 2)
        .map(|k| p.links.r_rf(traj.x[k], traj.y[k]))
        .collect();
    score_rates(p, r_fso, r_rf, masks)
}

/// Scores fixed per-slot exact link rates (bit/s, slots 0..N+1; entries 0 and N+1 are not
/// used): the LP of [`score`] without the geometry, for rates that `p.links` alone does not
/// give (a flown track at its own altitude, link estimates that change during the flight).
pub(crate) fn score_rates(
    p: &Problem,
    r_fso: Vec<f64>,
    r_rf: Vec<f64>,
    masks: Option<Masks>,
) -> Result<Score, PlanError> {
    let n = p.n;
    if r_fso.len() != n + 2 || r_rf.len() != n + 2 {
        return Err(PlanError::Solver(format!(
            "rates for {} / {} slots, expected N+2 = {}",
            r_fso.len(),
            r_rf.len(),
            n + 2
        )));
    }
    let allow_sr = |k: usize| masks.as_ref().is_none_or(|m| m.sr.get(k) == Some(&true));
    let allow_rd = |k: usize| masks.as_ref().is_none_or(|m| m.rd.get(k) == Some(&true));

    // Variables per slot k = 1..N: tS, Q, and tD for k >= 2.
    let mut col = 0usize;
    let mut ts = vec![usize::MAX; n + 1];
    let mut td = vec![usize::MAX; n + 1];
    let mut qv = vec![usize::MAX; n + 1];
    for k in 1..=n {
        ts[k] = col;
        qv[k] = col + 1;
        col += 2;
        if k >= 2 {
            td[k] = col;
            col += 1;
        }
    }
    let ncols = col;
    let dt = p.dt;
    // Q in the mission's queue unit, as in the SCA subproblem (`queue_unit_mbit`): with Q in
    // Mbit a long horizon with a large or unlimited buffer put Q at 1e4–1e5 beside rates of
    // order 10, and the LP misreported — on sweep seed 121 (P2, N = 1231, unlimited buffer) it
    // stopped AlmostSolved after 200 iterations at tolerance 1e-9 and then ended "Solved" at
    // 1e-7 8 % below a trajectory's SCA objective, a certified lower bound of its score.
    let qs = queue_unit_mbit(p);
    let mut rows = Rows::default();
    for k in 1..=n {
        let mut e = vec![(qv[k], qs), (ts[k], -dt)];
        if k >= 2 {
            e.push((qv[k - 1], -qs));
            e.push((td[k], dt));
        }
        rows.zero(&e, if k == 1 { p.q0 } else { 0.0 });
    }
    for k in 1..=n {
        let rs = if allow_sr(k) { r_fso[k] / 1e6 } else { 0.0 };
        rows.nonneg(&[(ts[k], -1.0)], 0.0);
        rows.nonneg(&[(ts[k], 1.0)], rs);
        if k >= 2 {
            let rd = if allow_rd(k) { r_rf[k] / 1e6 } else { 0.0 };
            rows.nonneg(&[(td[k], -1.0)], 0.0);
            rows.nonneg(&[(td[k], 1.0)], rd);
        }
        rows.nonneg(&[(qv[k], -1.0)], 0.0);
        if let Some(lq) = p.lq {
            rows.nonneg(&[(qv[k], 1.0)], lq / qs);
        }
    }
    if let Some(lreq) = p.lreq {
        let mut e = Vec::with_capacity(2 * n);
        for k in 1..=n {
            e.push((qv[k], qs));
            e.push((ts[k], -lreq * dt));
        }
        rows.nonneg(&e, 0.0);
    }
    let mut q = vec![0.0; ncols];
    let w = 1.0 / (n as f64 - 1.0);
    for k in 1..=n {
        q[ts[k]] = EPS_SR * w;
        if k >= 2 {
            q[td[k]] = -w;
        }
    }
    let a = rows.matrix(ncols);
    let pmat = CscMatrix::<f64>::zeros((ncols, ncols));
    let sol = solve_lp(&pmat, &q, &a, &rows.b, &rows.cones)?;
    let x = &sol.x;
    let mut c_sr = vec![0.0; n + 2];
    let mut c_rd = vec![0.0; n + 2];
    let mut queue = vec![0.0; n + 2];
    queue[0] = p.q0 * 1e6;
    let (mut sum_rd, mut sum_sr, mut sum_q) = (0.0, 0.0, 0.0);
    for k in 1..=n {
        // Clip the interior-point solution into its box (it is feasible to ~1e-8).
        let sr_max = if allow_sr(k) { r_fso[k] / 1e6 } else { 0.0 };
        let sr = x[ts[k]].clamp(0.0, sr_max);
        c_sr[k] = sr * 1e6;
        sum_sr += sr;
        if k >= 2 {
            let rd_max = if allow_rd(k) { r_rf[k] / 1e6 } else { 0.0 };
            let rd = x[td[k]].clamp(0.0, rd_max);
            c_rd[k] = rd * 1e6;
            sum_rd += rd;
        }
        let qk = (x[qv[k]] * qs).clamp(0.0, p.lq.unwrap_or(f64::MAX));
        queue[k] = qk * 1e6;
        sum_q += qk;
    }
    queue[n + 1] = queue[n];
    Ok(Score {
        r_fso_bps: r_fso,
        r_rf_bps: r_rf,
        c_sr_bps: c_sr,
        c_rd_bps: c_rd,
        queue_bits: queue,
        avg_throughput_bps: sum_rd * 1e6 * w,
        avg_delay_slots: if sum_sr > 0.0 {
            sum_q / (sum_sr * dt)
        } else {
            0.0
        },
        ipm_iterations: sol.iterations,
    })
}

/// Tolerances of the scoring LP, tightest first: 1e-9, and when that does not end `Solved` (and
/// not infeasible) the same LP again at 1e-7. On sweep seed 14 (P1, unlimited buffer, N = 143)
/// the LP of the winning trajectory reached a relative gap of 2.8e-9 after 22 iterations and
/// then stalled, its complementarity collapsing (μ → 1e-143) until MaxIterations at 200: the
/// start was dropped unscored and the plan kept the runner-up, 3.4 % lower.
const LP_TOLERANCES: [f64; 2] = [1e-9, 1e-7];

/// Solves the scoring LP down [`LP_TOLERANCES`], taking the first `Solved`; a proven
/// infeasibility ends it at once. An `AlmostSolved` stop (Clarabel's reduced tolerances) is
/// taken only when no tolerance ends `Solved`: with the queue in Mbit, sweep seed 20 planned at
/// `planner.tolerance` 2e-5 had LPs stop AlmostSolved at 1e-9 2–7 % below their optimum, and
/// those scores were taken (the plan kept a start 1.1 % lower).
fn solve_lp(
    pmat: &CscMatrix<f64>,
    q: &[f64],
    a: &CscMatrix<f64>,
    b: &[f64],
    cones: &[clarabel::solver::SupportedConeT<f64>],
) -> Result<clarabel::solver::DefaultSolution<f64>, PlanError> {
    let mut last = None;
    let mut almost = None;
    for tol in LP_TOLERANCES {
        let mut solver = DefaultSolver::new(pmat, q, a, b, cones, settings(200, tol, true)?)
            .map_err(|e| PlanError::Solver(format!("scoring LP: {e}")))?;
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| solver.solve()))
            .map_err(|_| PlanError::Solver("the scoring LP solver panicked".into()))?;
        let status = solver.solution.status;
        if status == clarabel::solver::SolverStatus::Solved {
            return Ok(solver.solution);
        }
        if usable(status) {
            almost.get_or_insert(solver.solution);
            continue;
        }
        let text = format!("{status:?}");
        if infeasible(status) {
            return Err(PlanError::Infeasible {
                status: text,
                what: "the queue constraints of the scoring LP (buffer.initial_bits with \
                       buffer.size_bits / buffer.delay_limit_slots)"
                    .into(),
            });
        }
        tracing::debug!("scoring LP stopped {text} at tolerance {tol:e}");
        last = Some(text);
    }
    if let Some(sol) = almost {
        return Ok(sol);
    }
    Err(PlanError::Numerical {
        status: last.unwrap_or_default(),
        context: "scoring LP".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Scheme;
    use crate::plan::sweep::random_mission;

    /// The scoring LP's optimum without an LP, for a delay-tolerant mission with an unlimited
    /// buffer: receive at the full FSO rate in every slot and deliver all the queue and the RF
    /// rate allow, C_RD[n] = min(R_RF[n], Q[n−1]/δt + C_SR[n]). Greedy is optimal for a queue
    /// without a cap: a bit delivered earlier never stands in the way of a later one.
    fn greedy_bps(p: &Problem, s: &Score) -> f64 {
        let mut q = p.q0 * 1e6;
        let mut sum = 0.0;
        for k in 1..=p.n {
            let inflow = s.r_fso_bps[k] * p.dt;
            let out = if k >= 2 {
                s.r_rf_bps[k].min((q + inflow) / p.dt)
            } else {
                0.0
            };
            q += inflow - out * p.dt;
            sum += out;
        }
        sum / (p.n as f64 - 1.0)
    }

    /// Sweep seed 121 (P2, N = 1231, unlimited buffer): a trajectory that loads above S for half
    /// the horizon and unloads above D for the other half holds tens of Gbit, and the LP still
    /// reaches the greedy optimum. (The planned trajectories of that mission, whose LPs failed
    /// with Q in Mbit, are checked in `tests/planner_sweep.rs`.)
    #[test]
    fn a_long_horizon_with_an_unlimited_buffer_scores_its_greedy_optimum() {
        let m = random_mission(121);
        let p = Problem::new(&m, Scheme::DelayTolerant).unwrap();
        assert!(p.lq.is_none() && p.lreq.is_none() && p.n > 1000);
        let mut t = Trajectory::hover(0.0, 0.0, p.n + 2);
        for k in (p.n + 2) / 2..p.n + 2 {
            t.x[k] = p.links.l_m;
        }
        let s = score(&p, &t, None).unwrap();
        let want = greedy_bps(&p, &s);
        let peak = s.queue_bits.iter().fold(0.0, |a: f64, &b| a.max(b));
        assert!(peak > 1e10, "the queue peaks at {peak} bits");
        let rel = (s.avg_throughput_bps - want).abs() / want;
        assert!(
            rel < 1e-7,
            "LP {} bit/s, greedy {want} bit/s ({rel:e})",
            s.avg_throughput_bps
        );
    }
}
