//! The convex SCA subproblem (P1*) / (P2*) as Clarabel data, linearised at a trajectory.
//!
//! The subproblem's data are assembled ONCE with a fixed sparsity pattern; between iterations
//! only the linearisation coefficients change, written in place with `update_A` / `update_b`
//! (presolve is off so updates are always accepted; an unlimited buffer simply has no upper-bound
//! rows, so no infinity ever enters b). Units: km, the velocity in [`velocity_unit_km`]
//! (A_max·δt², km per slot), Mbit/s, and the queue in [`queue_unit_mbit`] (a mission's own unit,
//! 1 Mbit to 1 Gbit).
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
use clarabel::solver::{DefaultInfo, DefaultSolver, IPSolver, SolverStatus};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

const NONE: usize = usize::MAX;
const LIMIT_MARGIN: f64 = 1e-4;
/// Interior-point gap tolerance of the subproblems. (A looser tolerance in early iterations
/// was tried: it saves ~5 % of the IPM iterations but its solutions overstate the objective by
/// up to 3e-5, so the SCA record was no longer monotone. Not worth it.)
const GAP_TOL: f64 = 1e-6;
/// Interior-point iterations per subproblem at most. The subproblems take 17–30; a cap of 100
/// once stopped a badly scaled one (sweep seed 118 with the queue in Mbit, which needed 229)
/// AlmostSolved far from its optimum, and the SCA took that lower objective for its fixed point.
/// The queue's unit ([`queue_unit_mbit`]) removed the cause; the higher cap stays as a margin.
const MAX_IPM_ITERATIONS: u32 = 500;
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

/// The persistent convex subproblem: Clarabel solver plus the map of the entries the
/// linearisation rewrites.
pub(crate) struct Subproblem<'a> {
    p: &'a Problem,
    solver: DefaultSolver<f64>,
    nz: Vec<f64>,
    b: Vec<f64>,
    vars: Vars,
    fso: Vec<FsoCone>,
    rf: Vec<RfCone>,
    /// Scale of the rotated cone's second side, Mbit/s (order of the largest RF rate).
    u0: f64,
    /// The velocity columns' unit, km per slot ([`velocity_unit_km`]).
    v_unit: f64,
    /// The objective (bit/s, as `f64` bits) below which the solve in progress is of no use
    /// ([`Self::solve_unless_below`]); NaN: none.
    useless_below: Arc<AtomicU64>,
}

/// A solve given up early by [`Subproblem::solve_unless_below`]: its dual bound showed that
/// its optimum is below the threshold, after this many interior-point iterations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct BelowThreshold {
    pub ipm_iterations: u32,
}

/// The dual residual (Clarabel's relative `res_dual`) at or below which the dual cost is taken
/// as an upper bound of the subproblem's optimum. By weak duality the dual cost of a
/// dual-feasible point bounds the optimum; an interior-point iterate is dual feasible only to
/// its residual, so this is a bound only up to that residual, not a proof. A wrong stop would
/// cost the SCA an extrapolated step (it then solves the plain step), never a wrong plan; it
/// has not happened: of 10 116 solves stopped in the production and reference runs of all 122
/// sweep missions, each solved again to its end, none ended at or above its threshold (the
/// closest 2.1e-6 below it), and one of the 9 195 feasible ones ended above the bound it was
/// stopped on (by 1.1e-5, at a residual of 2.3e-7; [`BOUND_PER_RES_DUAL`]). Session 8 tried a
/// looser test (residuals up to 1e-4, with the units of that time) and saw a dual cost 1 %
/// below where its solve went on to end.
const BOUND_RES_DUAL: f64 = 1e-6;

/// The fixed part of how far (relative) below a threshold the dual bound must lie before a
/// solve is given up: the solve's own gap tolerance (a solve run to its end reports its
/// objective to within [`GAP_TOL`]). [`proves_below`] adds [`BOUND_PER_RES_DUAL`] times the
/// dual residual, the bound's own error (weak duality holds up to the residual times the size
/// of the solution).
const BOUND_MARGIN: f64 = 2.0 * GAP_TOL;

/// The bound's error per unit of dual residual allowed for in [`proves_below`]: the one stopped
/// solve that ended above its bound (see [`BOUND_RES_DUAL`]) did so by 1.1e-5 at a residual of
/// 2.3e-7, 48 per unit; this allows twice that.
const BOUND_PER_RES_DUAL: f64 = 100.0;

/// Whether Clarabel's iterate `info` shows the optimum (bit/s) below `threshold`: an upper
/// bound of the SCA objective (the negated dual cost of the minimisation, bit/s) below it by
/// [`BOUND_MARGIN`] plus [`BOUND_PER_RES_DUAL`] times the residual, at a dual residual of at
/// most [`BOUND_RES_DUAL`]. (An infeasible subproblem's dual cost runs to −∞, so it is given up
/// too, before Clarabel would report it infeasible; the SCA treats both alike.)
fn proves_below(info: &DefaultInfo<f64>, threshold: f64) -> bool {
    threshold.is_finite()
        && info.res_dual <= BOUND_RES_DUAL
        && -info.cost_dual * 1e6
            < threshold - (BOUND_MARGIN + BOUND_PER_RES_DUAL * info.res_dual) * threshold.abs()
}

/// The solver's unit of the queue Q, Mbit: a tenth of the range Q can take — the buffer L_Q,
/// the delay limit's L_req·δt·R_max, or half the horizon's data N·δt·R_max/2, whichever is
/// least, with R_max the larger of the FSO rate above S and the RF rate above D — between 1 Mbit
/// and 1 Gbit. With Q in Mbit a long delay-tolerant horizon put Q at 1e4 and more beside
/// positions of order 1 km: on sweep seed 118 (P2, N = 903, unlimited buffer) the subproblems
/// then took 60–250 interior-point iterations and stopped "Solved" with their objective still
/// 20 % from its optimum, and the plan ended at 0.968 of its reference (0.81 of what it reaches
/// now). A fixed Gbit unit did as well there but cost sweep seed 25 (Q of a few Mbit) 0.5 %;
/// without the Gbit ceiling seed 118's unit (7.9 Gbit) left one start at 129–368 iterations.
/// The scoring LP (`score`) carries Q in the same unit (with Q in Mbit it misreported sweep
/// seed 121's trajectories by up to 9 %).
pub(super) fn queue_unit_mbit(p: &Problem) -> f64 {
    let r_max = p.links.r_fso(0.0, 0.0).max(p.links.r_rf(p.links.l_m, 0.0)) / 1e6;
    let mut range = r_max * p.dt * p.n as f64 / 2.0;
    if let Some(lq) = p.lq {
        range = range.min(lq);
    }
    if let Some(l) = p.lreq {
        range = range.min(l * p.dt * r_max);
    }
    (range / 10.0).clamp(1.0, 1e3)
}

/// The solver's unit of the velocity variables (v·δt, km per slot): A_max·δt², the velocity
/// change of one slot at full acceleration, so the acceleration box is |Δw| ≤ 1 and the speed
/// box |w| ≤ V_max/(A_max·δt) (10 on the paper default). In km per slot the velocities were
/// 0.05 and their slot-to-slot changes 0.005 beside positions of order 1 km: the paper default
/// P1's own-slot subproblems took 29–31 interior-point iterations, now 17–22, and its planning
/// work fell from 1964 to 1210 N = 200-equivalent iterations. Seeds 1–32 of the sweep: −6 %
/// work, −7 % interior-point iterations per SCA iteration (V_max·δt as the unit: −1 %).
fn velocity_unit_km(p: &Problem) -> f64 {
    p.amax.max(1e-12)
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
        let vs = velocity_unit_km(p);
        let (vmax, amax) = (
            p.vmax * (1.0 - LIMIT_MARGIN) / vs,
            p.amax * (1.0 - LIMIT_MARGIN) / vs,
        );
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
                    (v.vx[k], -0.5 * vs),
                    (v.vx[k + 1], -0.5 * vs),
                ],
                0.0,
            );
            if !p.planar {
                rows.zero(
                    &[
                        (v.y[k + 1], 1.0),
                        (v.y[k], -1.0),
                        (v.vy[k], -0.5 * vs),
                        (v.vy[k + 1], -0.5 * vs),
                    ],
                    0.0,
                );
            }
        }
        for (state, k) in [(p.start, 0), (p.end, n + 1)] {
            if let Some(s) = state {
                rows.zero(&[(v.x[k], 1.0)], s[0]);
                rows.zero(&[(v.vx[k], 1.0)], s[2] / vs);
                if !p.planar {
                    rows.zero(&[(v.y[k], 1.0)], s[1]);
                    rows.zero(&[(v.vy[k], 1.0)], s[3] / vs);
                }
            }
        }
        // The queue recursion (paper (C_Q)) Q[n] = Q[n−1] + δt·(t_S[n] − t_D[n]) eliminates t_S:
        // t_S[n] = (Q[n] − Q[n−1])/δt + t_D[n] (t_D[1] ≡ 0, Q[0] the constant Q0), so t_S has
        // no column and the recursion no row (a tenth of the KKT system). `ts_of(k)` is t_S[k]
        // as (entries, constant).
        let dt = p.dt;
        let qs = queue_unit_mbit(p);
        let ts_of = |k: usize| -> (Vec<(usize, f64)>, f64) {
            let mut e = vec![(v.q[k], qs / dt)];
            if k >= 2 {
                e.push((v.q[k - 1], -qs / dt));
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
                rows.nonneg(&[(v.q[k], qs)], lq);
            }
        }
        if let Some(lreq) = p.lreq {
            // Σ Q[n] ≤ L_req·δt·Σ t_S[n] (paper (C_delay)), where δt·Σ t_S telescopes to
            // Q[N] − Q0 + δt·Σ_{n≥2} t_D[n]: Σ Q − L_req·Q[N] − L_req·δt·Σ t_D ≤ −L_req·Q0.
            let mut e = Vec::with_capacity(2 * n);
            for k in 1..=n {
                let c = if k == n { 1.0 - lreq } else { 1.0 };
                e.push((v.q[k], c * qs));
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
            settings(MAX_IPM_ITERATIONS, GAP_TOL, false)?,
        )
        .map_err(|e| PlanError::Solver(format!("SCA subproblem: {e}")))?;
        let mut sub = Subproblem {
            p,
            solver,
            nz: a.nzval.clone(),
            b: rows.b,
            vars: v,
            fso,
            rf,
            u0,
            v_unit: vs,
            useless_below: Arc::new(AtomicU64::new(f64::NAN.to_bits())),
        };
        sub.install_callback(None);
        Ok(sub)
    }

    /// Clarabel's termination callback: stop once `stop` is set, or once the iterate proves the
    /// optimum below [`Self::solve_unless_below`]'s threshold.
    fn install_callback(&mut self, stop: Option<Arc<AtomicBool>>) {
        let below = self.useless_below.clone();
        self.solver.set_termination_callback(move |info| {
            stop.as_ref().is_some_and(|f| f.load(Ordering::Relaxed))
                || proves_below(info, f64::from_bits(below.load(Ordering::Relaxed)))
        });
    }

    /// Rewrites the linearisation at `pos` (metres, slots 0..N+1) in place.
    pub(crate) fn relinearize(&mut self, pos: &[(f64, f64)]) -> Result<(), PlanError> {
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

    /// Makes every later solve stop (status `CallbackTerminated`, an error of [`Self::solve`])
    /// at its next interior-point iteration once `flag` is set; a clear flag changes nothing.
    pub(crate) fn stop_when(&mut self, flag: Arc<AtomicBool>) {
        self.install_callback(Some(flag));
    }

    /// [`Self::solve`], given up as soon as the iterate's dual bound shows the subproblem's
    /// optimum below `threshold` bit/s ([`proves_below`]): `Ok(Err(_))` then, with the
    /// interior-point iterations spent. A solve that is not given up runs to its end as
    /// [`Self::solve`] would, to the same result (the callback only reads the iterate).
    pub fn solve_unless_below(
        &mut self,
        threshold: f64,
    ) -> Result<Result<(Trajectory, f64, u32), BelowThreshold>, PlanError> {
        self.useless_below
            .store(threshold.to_bits(), Ordering::Relaxed);
        let r = self.solve();
        self.useless_below
            .store(f64::NAN.to_bits(), Ordering::Relaxed);
        let sol = &self.solver.solution;
        match r {
            Err(_)
                if sol.status == SolverStatus::CallbackTerminated && {
                    let i = &self.solver.info;
                    proves_below(i, threshold)
                } =>
            {
                Ok(Err(BelowThreshold {
                    ipm_iterations: sol.iterations,
                }))
            }
            r => r.map(Ok),
        }
    }

    /// Nonzeros of the KKT matrix and of its LDL factor.
    pub fn kkt_nnz(&self) -> (usize, usize) {
        let i = &self.solver.info.linsolver;
        (i.nnzA, i.nnzL)
    }

    /// Whether the last solve met the full tolerances (`Solved`), not only Clarabel's reduced
    /// ones (`AlmostSolved`, which [`Self::solve`] also returns).
    pub fn solved_accurately(&self) -> bool {
        self.solver.solution.status == clarabel::solver::SolverStatus::Solved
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
        let vs = self.v_unit;
        let len = n + 2;
        let mut traj = Trajectory::hover(0.0, 0.0, len);
        for k in 0..len {
            traj.x[k] = km(v.x[k]);
            traj.y[k] = km(v.y[k]);
            traj.vx[k] = km(v.vx[k]) * vs / dt;
            traj.vy[k] = km(v.vy[k]) * vs / dt;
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

#[cfg(test)]
mod tests;
