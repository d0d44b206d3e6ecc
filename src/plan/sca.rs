//! Successive convex approximation (paper Algorithm 1) of (P1) and (P2): each iteration solves
//! the convex subproblem (P1*) (with the average-delay row Σ Q ≤ L_req·δt·Σ t_S) or (P2*)
//! (without it) around the previous trajectory, with Clarabel.
//!
//! The subproblem's data are assembled ONCE with a fixed sparsity pattern; between iterations
//! only the linearisation coefficients change, written in place with `update_A` / `update_b`
//! (presolve is off so updates are always accepted; an unlimited buffer simply has no upper-bound
//! rows, so no infinity ever enters b). Units: km, km/slot, km/slot², Mbit/s, Mbit.
//!
//! Rate bounds (both global under-estimators that are tight at the linearisation point, so the
//! previous solution stays feasible and the SCA objective cannot decrease):
//! * RF: the paper's Taylor bound in z = |q − q_D|²: t_D ≤ A − c·(z − z_k), as the rotated cone
//!   c·|p − p_D|² ≤ (α − t_D)·1 with α = A + c·(z_k − H²);
//! * FSO: the tangent of the exact rate in the distance d = |q − q_S| (R_FSO is convex in d):
//!   t_S ≤ a − b·d, as the cone b·|(x, y, H)| ≤ a − t_S. The paper's high-SNR bound is not used:
//!   at k1 ≈ 4.3 it is negative beyond ≈ 900 m (see `link::fso`).
//!
//! Elastic rows (exact L1 penalty, so they are zero whenever the true row can hold): with a fixed
//! start/end state the FSO/RF bounds carry slacks; with a delay limit and a backlog Q[0] > 0 the
//! average-delay row carries one too, so no linearisation makes a subproblem infeasible. A slack
//! still positive at convergence means the SCA found no feasible trajectory; the exact scoring
//! LP of the final trajectory then decides, and reports Infeasible if it is.

use super::problem::{infeasible, settings, usable, Problem, Rows, Trajectory};
use super::PlanError;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSolver, IPSolver};
use std::time::Instant;

const NONE: usize = usize::MAX;
const LIMIT_MARGIN: f64 = 1e-4;
/// Interior-point gap tolerance of the subproblems. (A looser tolerance in early iterations
/// was tried: it saves ~5 % of the IPM iterations but its solutions overstate the objective by
/// up to 3e-5, so the SCA record was no longer monotone. Not worth it.)
const GAP_TOL: f64 = 1e-6;
/// Penalty on the elastic slacks, relative to the objective weight of t_D. Any value > 1 makes
/// the penalty exact: a slot whose bound is negative then carries t = 0.
const ELASTIC_PENALTY: f64 = 10.0;

/// Column indices of the subproblem's variables, by slot.
struct Vars {
    x: Vec<usize>,
    y: Vec<usize>,
    vx: Vec<usize>,
    vy: Vec<usize>,
    td: Vec<usize>,
    q: Vec<usize>,
    /// Elastic slacks of the FSO / RF bounds (only with a fixed start or end state).
    es: Vec<usize>,
    ed: Vec<usize>,
    /// Elastic slack of the average-delay row (only with a delay limit and Q[0] > 0).
    el: usize,
    count: usize,
}

impl Vars {
    fn new(n: usize, planar: bool, elastic: bool, elastic_delay: bool) -> Vars {
        let mut v = Vars {
            x: vec![NONE; n + 2],
            y: vec![NONE; n + 2],
            vx: vec![NONE; n + 2],
            vy: vec![NONE; n + 2],
            td: vec![NONE; n + 2],
            q: vec![NONE; n + 2],
            es: vec![NONE; n + 2],
            ed: vec![NONE; n + 2],
            el: NONE,
            count: 0,
        };
        let mut c = 0;
        let mut take = || {
            c += 1;
            c - 1
        };
        // Interleaved by slot, so the KKT matrix is banded (plus the delay row).
        for k in 0..n + 2 {
            v.x[k] = take();
            if !planar {
                v.y[k] = take();
            }
            v.vx[k] = take();
            if !planar {
                v.vy[k] = take();
            }
            if (1..=n).contains(&k) {
                v.q[k] = take();
            }
            if (2..=n).contains(&k) {
                v.td[k] = take();
            }
            if elastic && (1..=n).contains(&k) {
                v.es[k] = take();
            }
            if elastic && (2..=n).contains(&k) {
                v.ed[k] = take();
            }
        }
        if elastic_delay {
            v.el = take();
        }
        v.count = c;
        v
    }
}

/// Where the SCA-dependent coefficients of one FSO cone live.
struct FsoCone {
    r0: usize,
    /// −c_k: the constant of t_S[k] = E_k + c_k moved to the cone's first b entry.
    b0_shift: f64,
    r_h: usize,
    nz_x: usize,
    nz_y: Option<usize>,
}

/// Where the SCA-dependent coefficients of one RF cone live.
struct RfCone {
    r0: usize,
    r1: usize,
    r3: usize,
    nz_x: usize,
    nz_y: Option<usize>,
}

/// One SCA iteration's record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationRecord {
    /// SCA objective: average of t_D over n = 2..N, bit/s.
    pub objective_bps: f64,
    /// Clarabel interior-point iterations.
    pub ipm_iterations: u32,
    /// Wall-clock time of update + solve, ms.
    pub ms: f64,
}

/// The result of one SCA run from one start.
#[derive(Debug, Clone)]
pub struct ScaRun {
    pub trajectory: Trajectory,
    pub iterations: Vec<IterationRecord>,
    /// Time to assemble the data and create the solver, ms.
    pub setup_ms: f64,
    /// Nonzeros of the KKT matrix and of its LDL factor (Clarabel's linear-solver info).
    pub kkt_nnz: (usize, usize),
}

/// The persistent convex subproblem: Clarabel solver plus the map of the entries the
/// linearisation rewrites.
pub struct Subproblem<'a> {
    p: &'a Problem,
    solver: DefaultSolver<f64>,
    nz: Vec<f64>,
    b: Vec<f64>,
    vars: Vars,
    fso: Vec<FsoCone>,
    rf: Vec<RfCone>,
    /// Scale of the rotated cone's second side, Mbit/s (order of the largest RF rate).
    u0: f64,
}

/// FSO tangent in solver units at (x, y) km: (a Mbit/s, b Mbit/s per km).
fn fso_coef(p: &Problem, x_km: f64, y_km: f64) -> (f64, f64) {
    let d = p.links.dist_s(x_km * 1e3, y_km * 1e3);
    let (a, b) = p.links.fso.tangent(d);
    (a / 1e6, b / 1e3)
}

/// RF Taylor bound in solver units at (x, y) km: (α Mbit/s, sqrt(c·u0)).
fn rf_coef(p: &Problem, x_km: f64, y_km: f64, u0: f64) -> (f64, f64) {
    let z = p.links.dist2_d(x_km * 1e3, y_km * 1e3);
    let (a, c) = p.links.rf.taylor(z);
    // A in Mbit/s; c in bit/s per m² equals Mbit/s per km².
    let a = a / 1e6;
    let z_km2 = z / 1e6;
    let alpha = a + c * (z_km2 - p.h_km * p.h_km);
    (alpha, (c * u0).sqrt())
}

impl<'a> Subproblem<'a> {
    /// Assembles the subproblem linearised at `pos` (metres, slots 0..N+1) and creates the solver.
    #[allow(clippy::needless_range_loop)] // slot-indexed maths reads best with slot indices
    pub fn new(p: &'a Problem, pos: &[(f64, f64)]) -> Result<Subproblem<'a>, PlanError> {
        let n = p.n;
        let elastic = p.start.is_some() || p.end.is_some();
        let elastic_delay = p.lreq.is_some() && p.q0 > 0.0;
        let v = Vars::new(n, p.planar, elastic, elastic_delay);
        // Speed and acceleration limits with a 1e-4 relative margin, so that the interior-point
        // solution (feasible to ~1e-8 in these units) is within the true limits.
        let (vmax, amax) = (p.vmax * (1.0 - LIMIT_MARGIN), p.amax * (1.0 - LIMIT_MARGIN));
        let km: Vec<(f64, f64)> = pos.iter().map(|&(x, y)| (x / 1e3, y / 1e3)).collect();
        let u0 = (p.links.rf.rate(p.links.altitude_m.powi(2)) / 1e6).max(1e-6);
        let mut rows = Rows::default();

        // --- zero cone: dynamics (paper (C_q&v&a_P0)), start/end states, queue recursion.
        // The acceleration is eliminated: a[n]·δt² = v̂[n+1] − v̂[n], so the position equation
        // q[n+1] = q[n] + v̂[n] + ½â[n] becomes q[n+1] = q[n] + ½(v̂[n] + v̂[n+1]).
        for k in 0..=n {
            rows.zero(
                &[
                    (v.x[k + 1], 1.0),
                    (v.x[k], -1.0),
                    (v.vx[k], -0.5),
                    (v.vx[k + 1], -0.5),
                ],
                0.0,
            );
            if !p.planar {
                rows.zero(
                    &[
                        (v.y[k + 1], 1.0),
                        (v.y[k], -1.0),
                        (v.vy[k], -0.5),
                        (v.vy[k + 1], -0.5),
                    ],
                    0.0,
                );
            }
        }
        for (state, k) in [(p.start, 0), (p.end, n + 1)] {
            if let Some(s) = state {
                rows.zero(&[(v.x[k], 1.0)], s[0]);
                rows.zero(&[(v.vx[k], 1.0)], s[2]);
                if !p.planar {
                    rows.zero(&[(v.y[k], 1.0)], s[1]);
                    rows.zero(&[(v.vy[k], 1.0)], s[3]);
                }
            }
        }
        // The queue recursion (paper (C_Q)) Q[n] = Q[n−1] + δt·(t_S[n] − t_D[n]) eliminates t_S:
        // t_S[n] = (Q[n] − Q[n−1])/δt + t_D[n] (t_D[1] ≡ 0, Q[0] the constant Q0), so t_S has
        // no column and the recursion no row (a tenth of the KKT system). `ts_of(k)` is t_S[k]
        // as (entries, constant).
        let dt = p.dt;
        let ts_of = |k: usize| -> (Vec<(usize, f64)>, f64) {
            let mut e = vec![(v.q[k], 1.0 / dt)];
            if k >= 2 {
                e.push((v.q[k - 1], -1.0 / dt));
                e.push((v.td[k], 1.0));
            }
            (e, if k == 1 { -p.q0 / dt } else { 0.0 })
        };
        let neg =
            |e: &[(usize, f64)]| -> Vec<(usize, f64)> { e.iter().map(|&(j, a)| (j, -a)).collect() };

        // --- nonnegative cone: rates ≥ 0, 0 ≤ Q ≤ L_Q, delay, and the 1-D speed/accel boxes.
        for k in 1..=n {
            // t_S[k] ≥ 0: −E_k ≤ c_k.
            let (e, c) = ts_of(k);
            rows.nonneg(&neg(&e), c);
            if k >= 2 {
                rows.nonneg(&[(v.td[k], -1.0)], 0.0);
            }
            rows.nonneg(&[(v.q[k], -1.0)], 0.0);
            if let Some(lq) = p.lq {
                rows.nonneg(&[(v.q[k], 1.0)], lq);
            }
        }
        if let Some(lreq) = p.lreq {
            // Σ Q[n] ≤ L_req·δt·Σ t_S[n] (paper (C_delay)), where δt·Σ t_S telescopes to
            // Q[N] − Q0 + δt·Σ_{n≥2} t_D[n]: Σ Q − L_req·Q[N] − L_req·δt·Σ t_D ≤ −L_req·Q0.
            let mut e = Vec::with_capacity(2 * n);
            for k in 1..=n {
                let c = if k == n { 1.0 - lreq } else { 1.0 };
                e.push((v.q[k], c));
                if k >= 2 {
                    e.push((v.td[k], -lreq * dt));
                }
            }
            // With a backlog Q[0] > 0 the row can be infeasible at a poor linearisation (the
            // backlog must be drained through slots whose rate bounds are still small there):
            // Σ Q − L_req·δt·Σ t_S ≤ L_req·δt·e with e ≥ 0 (Mbit/s, like one slot's t_S) and
            // an exact penalty on e.
            if elastic_delay {
                e.push((v.el, -lreq * dt));
            }
            rows.nonneg(&e, -lreq * p.q0);
            if elastic_delay {
                rows.nonneg(&[(v.el, -1.0)], 0.0);
            }
        }
        if elastic {
            for k in 1..=n {
                rows.nonneg(&[(v.es[k], -1.0)], 0.0);
                if k >= 2 {
                    rows.nonneg(&[(v.ed[k], -1.0)], 0.0);
                }
            }
        }
        if p.planar {
            // |v[n]| ≤ V_max at every slot n = 0..N+1, |a[n]| ≤ A_max for n = 0..N.
            for k in 0..n + 2 {
                rows.nonneg(&[(v.vx[k], 1.0)], vmax);
                rows.nonneg(&[(v.vx[k], -1.0)], vmax);
                if k <= n {
                    rows.nonneg(&[(v.vx[k + 1], 1.0), (v.vx[k], -1.0)], amax);
                    rows.nonneg(&[(v.vx[k + 1], -1.0), (v.vx[k], 1.0)], amax);
                }
            }
        } else {
            for k in 0..n + 2 {
                rows.soc(&[
                    (&[], vmax),
                    (&[(v.vx[k], -1.0)], 0.0),
                    (&[(v.vy[k], -1.0)], 0.0),
                ]);
                if k <= n {
                    rows.soc(&[
                        (&[], amax),
                        (&[(v.vx[k + 1], -1.0), (v.vx[k], 1.0)], 0.0),
                        (&[(v.vy[k + 1], -1.0), (v.vy[k], 1.0)], 0.0),
                    ]);
                }
            }
        }

        // --- second-order cones: the FSO and RF rate bounds.
        // With a fixed start/end state the trajectory may have to pass where a bound is
        // negative (far from the linearisation point); elastic slacks e ≥ 0 with an exact
        // penalty keep the subproblem feasible: t ≤ bound + e.
        // The FSO head t_S − e ≤ a + …: with t_S = E_k + c_k the constant moves to b (`b0_shift`).
        let fso_head = |k: usize| -> Vec<(usize, f64)> {
            let mut e = ts_of(k).0;
            if elastic {
                e.push((v.es[k], -1.0));
            }
            e
        };
        let rf_head = |k: usize| -> Vec<(usize, f64)> {
            if elastic {
                vec![(v.td[k], 0.5), (v.ed[k], -0.5)]
            } else {
                vec![(v.td[k], 0.5)]
            }
        };
        let mut fso_rows = Vec::with_capacity(n);
        for k in 1..=n {
            let (a, b) = fso_coef(p, km[k].0, km[k].1);
            let a = a - ts_of(k).1;
            let head = fso_head(k);
            let r0 = if p.planar {
                rows.soc(&[(&head, a), (&[(v.x[k], -b)], 0.0), (&[], b * p.h_km)])
            } else {
                rows.soc(&[
                    (&head, a),
                    (&[(v.x[k], -b)], 0.0),
                    (&[(v.y[k], -b)], 0.0),
                    (&[], b * p.h_km),
                ])
            };
            fso_rows.push((k, r0));
        }
        let mut rf_rows = Vec::with_capacity(n);
        for k in 2..=n {
            let (alpha, s) = rf_coef(p, km[k].0, km[k].1, u0);
            let head = rf_head(k);
            let r0 = if p.planar {
                rows.soc(&[
                    (&head, 0.5 * (alpha + u0)),
                    (&[(v.x[k], -s)], -s * p.l_km),
                    (&head, 0.5 * (alpha - u0)),
                ])
            } else {
                rows.soc(&[
                    (&head, 0.5 * (alpha + u0)),
                    (&[(v.x[k], -s)], -s * p.l_km),
                    (&[(v.y[k], -s)], 0.0),
                    (&head, 0.5 * (alpha - u0)),
                ])
            };
            rf_rows.push((k, r0));
        }

        let a = rows.matrix(v.count);
        let missing = || PlanError::Solver("sparsity pattern lost an entry".into());
        let find = |r: usize, c: usize| super::problem::nz_index(&a, r, c).ok_or_else(missing);
        let dim = if p.planar { 3 } else { 4 };
        let mut fso = Vec::with_capacity(n);
        for &(k, r0) in &fso_rows {
            fso.push(FsoCone {
                r0,
                b0_shift: if k == 1 { p.q0 / p.dt } else { 0.0 },
                r_h: r0 + dim - 1,
                nz_x: find(r0 + 1, v.x[k])?,
                nz_y: if p.planar {
                    None
                } else {
                    Some(find(r0 + 2, v.y[k])?)
                },
            });
        }
        let mut rf = Vec::with_capacity(n);
        for &(k, r0) in &rf_rows {
            rf.push(RfCone {
                r0,
                r1: r0 + 1,
                r3: r0 + dim - 1,
                nz_x: find(r0 + 1, v.x[k])?,
                nz_y: if p.planar {
                    None
                } else {
                    Some(find(r0 + 2, v.y[k])?)
                },
            });
        }
        let mut q = vec![0.0; v.count];
        let w = 1.0 / (n as f64 - 1.0);
        for k in 2..=n {
            q[v.td[k]] = -w;
        }
        if elastic {
            for k in 1..=n {
                q[v.es[k]] = ELASTIC_PENALTY * w;
                if k >= 2 {
                    q[v.ed[k]] = ELASTIC_PENALTY * w;
                }
            }
        }
        if elastic_delay {
            q[v.el] = ELASTIC_PENALTY * w;
        }
        let pm = CscMatrix::<f64>::zeros((v.count, v.count));
        let solver = DefaultSolver::new(
            &pm,
            &q,
            &a,
            &rows.b,
            &rows.cones,
            settings(100, GAP_TOL, false)?,
        )
        .map_err(|e| PlanError::Solver(format!("SCA subproblem: {e}")))?;
        Ok(Subproblem {
            p,
            solver,
            nz: a.nzval.clone(),
            b: rows.b,
            vars: v,
            fso,
            rf,
            u0,
        })
    }

    /// Rewrites the linearisation at `pos` (metres, slots 0..N+1) in place.
    pub fn relinearize(&mut self, pos: &[(f64, f64)]) -> Result<(), PlanError> {
        let p = self.p;
        for (i, c) in self.fso.iter().enumerate() {
            let k = i + 1;
            let (a, b) = fso_coef(p, pos[k].0 / 1e3, pos[k].1 / 1e3);
            self.b[c.r0] = a + c.b0_shift;
            self.b[c.r_h] = b * p.h_km;
            self.nz[c.nz_x] = -b;
            if let Some(j) = c.nz_y {
                self.nz[j] = -b;
            }
        }
        for (i, c) in self.rf.iter().enumerate() {
            let k = i + 2;
            let (alpha, s) = rf_coef(p, pos[k].0 / 1e3, pos[k].1 / 1e3, self.u0);
            self.b[c.r0] = 0.5 * (alpha + self.u0);
            self.b[c.r1] = -s * p.l_km;
            self.b[c.r3] = 0.5 * (alpha - self.u0);
            self.nz[c.nz_x] = -s;
            if let Some(j) = c.nz_y {
                self.nz[j] = -s;
            }
        }
        let err = |e: clarabel::solver::DataUpdateError| PlanError::Solver(format!("update: {e}"));
        self.solver.update_A(&self.nz).map_err(err)?;
        self.solver.update_b(&self.b).map_err(err)?;
        Ok(())
    }

    /// Nonzeros of the KKT matrix and of its LDL factor.
    pub fn kkt_nnz(&self) -> (usize, usize) {
        let i = &self.solver.info.linsolver;
        (i.nnzA, i.nnzL)
    }

    /// Solves the current subproblem; returns the trajectory (SI, integrated exactly from the
    /// solution's accelerations), the objective (bit/s) and the IPM iteration count.
    pub fn solve(&mut self) -> Result<(Trajectory, f64, u32), PlanError> {
        self.solver.solve();
        let sol = &self.solver.solution;
        if !usable(sol.status) {
            let status = format!("{:?}", sol.status);
            return Err(if infeasible(sol.status) {
                PlanError::Infeasible {
                    status,
                    what: String::new(),
                }
            } else {
                PlanError::Numerical {
                    status,
                    context: "SCA subproblem".into(),
                }
            });
        }
        let p = self.p;
        let v = &self.vars;
        let x = &sol.x;
        let n = p.n;
        let dt = p.dt;
        // The plan keeps the solver's positions (the rates were optimised there) and velocities;
        // accelerations are the velocity differences, so the velocity equation holds exactly and
        // the position equation to the solver's residual. (Re-integrating the accelerations
        // instead would drift by centimetres over N slots and move the rates off their optimum.)
        let km = |c: usize| if c == NONE { 0.0 } else { x[c] * 1e3 };
        let to_v = 1e3 / dt;
        let len = n + 2;
        let mut traj = Trajectory::hover(0.0, 0.0, len);
        for k in 0..len {
            traj.x[k] = km(v.x[k]);
            traj.y[k] = km(v.y[k]);
            traj.vx[k] = km(v.vx[k]) / dt;
            traj.vy[k] = km(v.vy[k]) / dt;
        }
        if let Some(s) = p.start {
            traj.x[0] = s[0] * 1e3;
            traj.y[0] = s[1] * 1e3;
            traj.vx[0] = s[2] * to_v;
            traj.vy[0] = s[3] * to_v;
        }
        if let Some(s) = p.end {
            traj.x[n + 1] = s[0] * 1e3;
            traj.y[n + 1] = s[1] * 1e3;
            traj.vx[n + 1] = s[2] * to_v;
            traj.vy[n + 1] = s[3] * to_v;
        }
        for k in 0..=n {
            traj.ax[k] = (traj.vx[k + 1] - traj.vx[k]) / dt;
            traj.ay[k] = (traj.vy[k + 1] - traj.vy[k]) / dt;
        }
        // The SCA objective: average t_D minus the elastic penalty (zero once the trajectory
        // is inside the bounds' positive region), bit/s. A lower bound of the exact score.
        let obj = -sol.obj_val * 1e6;
        Ok((traj, obj, sol.iterations))
    }
}

/// Algorithm 1 from one start, advanced one SCA iteration at a time (so several starts can run
/// in lock-step and be compared deterministically).
///
/// Extrapolated linearisation: after an improving iteration the next subproblem is linearised
/// at x_k + β·(x_k − x_{k−1}) instead of x_k. The bounds are global under-estimators wherever
/// they are linearised, so the extrapolated solution is feasible for the true problem and its
/// objective is still a certified lower bound; it is kept only when it beats the last iterate's
/// objective, otherwise the plain step at x_k is solved (and β halved). A kept step grows β
/// (to at most [`BETA_MAX`]). On long horizons, where plain SCA creeps by ~1e-4 per iteration,
/// this cuts the iterations to convergence several-fold; the record stays monotone.
pub struct ScaState<'a> {
    p: &'a Problem,
    init: Vec<(f64, f64)>,
    sub: Option<Subproblem<'a>>,
    pub iterations: Vec<IterationRecord>,
    /// The latest iterate (what [`Self::trajectory`] and [`Self::finish`] return).
    latest: Option<Trajectory>,
    /// The iterate before `latest` (for the extrapolation).
    prev: Option<Trajectory>,
    /// Extrapolation factor β; 0 turns the extrapolation off.
    beta: f64,
    extrapolate: bool,
    error: Option<PlanError>,
    done: bool,
    max_iter: u32,
    tol: f64,
    setup_ms: f64,
    converged: bool,
}

/// First extrapolation factor, its growth per kept step and its cap.
const BETA_START: f64 = 1.0;
const BETA_GROWTH: f64 = 1.5;
pub const BETA_MAX: f64 = 8.0;

impl<'a> ScaState<'a> {
    pub fn new(p: &'a Problem, init: Vec<(f64, f64)>, max_iter: u32, tol: f64) -> ScaState<'a> {
        ScaState {
            p,
            init,
            sub: None,
            iterations: Vec::new(),
            latest: None,
            prev: None,
            beta: BETA_START,
            extrapolate: true,
            error: None,
            done: max_iter == 0,
            max_iter,
            tol,
            setup_ms: 0.0,
            converged: false,
        }
    }

    /// Plain Algorithm 1 (every subproblem linearised at the last iterate).
    pub fn without_extrapolation(mut self) -> Self {
        self.extrapolate = false;
        self
    }

    /// Whether the run stopped on the relative-improvement tolerance (not on the iteration
    /// limit, a failure or [`Self::stop`]).
    pub fn converged(&self) -> bool {
        self.converged
    }

    /// The latest iterate.
    pub fn trajectory(&self) -> Option<&Trajectory> {
        self.latest.as_ref()
    }

    /// Whether the run has stopped (converged, iteration limit, failure or [`Self::stop`]).
    pub fn done(&self) -> bool {
        self.done
    }

    /// Stops the run here (a dominated start); its last iterate is kept.
    pub fn stop(&mut self) {
        self.done = true;
    }

    /// The latest SCA objective, bit/s.
    pub fn objective(&self) -> Option<f64> {
        self.iterations.last().map(|r| r.objective_bps)
    }

    /// One SCA iteration: (re-)linearise at the last iterate (or at the extrapolated point),
    /// solve, record, test convergence. A numerical failure after the first iteration keeps
    /// the last good iterate and stops.
    pub fn step(&mut self) {
        if self.done {
            return;
        }
        let t = Instant::now();
        // A panic inside the solver must not take the caller (the daemon) down: it becomes an
        // error of this start.
        let guarded = |st: &mut Self, at: Option<Vec<(f64, f64)>>| {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| st.step_inner(at)))
                .unwrap_or_else(|_| Err(PlanError::Solver("the solver panicked".into())))
        };
        let last = self.objective();
        let mut wasted = 0;
        let mut r = None;
        if let (Some(x), Some(x0), Some(last)) = (&self.latest, &self.prev, last) {
            if self.extrapolate && self.beta > 0.0 {
                let b = self.beta;
                let y: Vec<(f64, f64)> = (0..x.len())
                    .map(|k| {
                        (
                            x.x[k] + b * (x.x[k] - x0.x[k]),
                            x.y[k] + b * (x.y[k] - x0.y[k]),
                        )
                    })
                    .collect();
                match guarded(self, Some(y)) {
                    Ok((traj, obj, ipm)) if obj > last => {
                        self.beta = (self.beta * BETA_GROWTH).min(BETA_MAX);
                        r = Some(Ok((traj, obj, ipm)));
                    }
                    Ok((_, _, ipm)) => {
                        wasted = ipm;
                        self.beta *= 0.5;
                    }
                    Err(_) => self.beta = 0.0,
                }
            }
        }
        let r = r.unwrap_or_else(|| guarded(self, None));
        match r {
            Ok((traj, obj, ipm)) => {
                self.iterations.push(IterationRecord {
                    objective_bps: obj,
                    ipm_iterations: ipm + wasted,
                    ms: t.elapsed().as_secs_f64() * 1e3,
                });
                self.prev = self.latest.replace(traj);
                let k = self.iterations.len();
                if k as u32 >= self.max_iter {
                    self.done = true;
                } else if k >= 2 {
                    let prev = self.iterations[k - 2].objective_bps;
                    if obj - prev <= self.tol * obj.abs().max(1.0) {
                        self.done = true;
                        self.converged = true;
                    }
                }
            }
            Err(e) => {
                if self.latest.is_some() {
                    tracing::warn!(
                        "SCA iteration {} failed ({e}); keeping iteration {}",
                        self.iterations.len() + 1,
                        self.iterations.len()
                    );
                } else {
                    self.error = Some(e);
                }
                self.done = true;
            }
        }
    }

    /// Solves the subproblem linearised at `at` (default: the last iterate; the start on the
    /// first call).
    fn step_inner(
        &mut self,
        at: Option<Vec<(f64, f64)>>,
    ) -> Result<(Trajectory, f64, u32), PlanError> {
        match (&mut self.sub, &self.latest) {
            (None, _) => {
                let t0 = Instant::now();
                self.sub = Some(Subproblem::new(self.p, &self.init)?);
                self.setup_ms = t0.elapsed().as_secs_f64() * 1e3;
            }
            (Some(sub), Some(traj)) => {
                let pos: Vec<(f64, f64)> = at.unwrap_or_else(|| {
                    traj.x.iter().copied().zip(traj.y.iter().copied()).collect()
                });
                sub.relinearize(&pos)?;
            }
            (Some(_), None) => return Err(PlanError::Solver("no iterate".into())),
        }
        match &mut self.sub {
            Some(sub) => sub.solve(),
            None => Err(PlanError::Solver("no subproblem".into())),
        }
    }

    /// The run's result: its last iterate and record, or the error of its first iteration.
    pub fn finish(self) -> Result<ScaRun, PlanError> {
        if let Some(e) = self.error {
            return Err(e);
        }
        let trajectory = self
            .latest
            .ok_or_else(|| PlanError::Solver("no SCA iteration ran".into()))?;
        Ok(ScaRun {
            trajectory,
            iterations: self.iterations,
            setup_ms: self.setup_ms,
            kkt_nnz: self.sub.as_ref().map_or((0, 0), Subproblem::kkt_nnz),
        })
    }
}

/// Runs plain Algorithm 1 (no extrapolation: a fixed workload, for benchmarks) from the initial
/// positions `init` (metres, slots 0..N+1): solve, re-linearise at the solution, repeat until the
/// objective's relative improvement is below `tol` or after `max_iter` iterations.
pub fn run(p: &Problem, init: &[(f64, f64)], max_iter: u32, tol: f64) -> Result<ScaRun, PlanError> {
    let mut st = ScaState::new(p, init.to_vec(), max_iter, tol).without_extrapolation();
    while !st.done() {
        st.step();
    }
    st.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Mission, PlanarState, Scheme};

    fn problem(planar: bool) -> Problem {
        let mut m = Mission::from_toml_str(include_str!("../../missions/paper-default.toml"))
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

    /// Updating the linearisation in place gives the same subproblem as assembling it afresh
    /// at the new point (so the fixed sparsity pattern and the nz-index map are right).
    #[test]
    fn in_place_update_equals_fresh_assembly() {
        for planar in [true, false] {
            let p = problem(planar);
            let a: Vec<(f64, f64)> = (0..p.n + 2)
                .map(|k| (1568.0 - 5.0 * k as f64, 0.0))
                .collect();
            let b: Vec<(f64, f64)> = (0..p.n + 2)
                .map(|k| (800.0 + 20.0 * k as f64, 30.0))
                .collect();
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
        let mut m = Mission::from_toml_str(include_str!("../../missions/paper-default.toml"))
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
        for k in 1..=p.n {
            let (px, py) = (x[v.x[k]] * 1e3, 0.0);
            // t_S[k] from the queue recursion (it has no column of its own).
            let q_prev = if k == 1 { p.q0 } else { x[v.q[k - 1]] };
            let td = if k >= 2 { x[v.td[k]] } else { 0.0 };
            let ts = (x[v.q[k]] - q_prev) / p.dt + td;
            assert!(ts >= -1e-7, "slot {k}: t_S = {ts}");
            assert!(ts <= p.links.r_fso(px, py) / 1e6 * (1.0 + 1e-7) + 1e-9);
            if k >= 2 {
                assert!(x[v.td[k]] <= p.links.r_rf(px, py) / 1e6 * (1.0 + 1e-7) + 1e-9);
            }
        }
    }
}
