//! The planning problem in the solver's units, and the small sparse-assembly helpers shared by
//! the SCA subproblem and the scoring LP.
//!
//! Units inside the solver (the team rule, and Clarabel's equilibration needs it: raw bit/s and
//! bits give false infeasibility): positions in km, velocities in km per slot (v·δt), accelerations
//! in km per slot² (a·δt²), rates in Mbit/s, queue in Mbit. Everything a user sees is SI.

use super::PlanError;
use crate::config::{Mission, Scheme};
use crate::link::Links;
use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSettingsBuilder, SolverStatus, SupportedConeT};

/// Solver-unit description of one planning problem.
#[derive(Debug, Clone)]
pub struct Problem {
    /// N: communication slots n = 1..N; trajectory slots n = 0..N+1.
    pub n: usize,
    /// δt, s.
    pub dt: f64,
    pub links: Links,
    /// L, km.
    pub(crate) l_km: f64,
    /// H, km.
    pub(crate) h_km: f64,
    /// V_max·δt, km per slot.
    pub vmax: f64,
    /// A_max·δt², km per slot².
    pub amax: f64,
    /// True when y ≡ 0 is optimal (no start/end state off the S–D line): the problem is then
    /// solved in x only. Moving off the line only lengthens both links and y's dynamics are
    /// separate, so y = 0 loses nothing.
    pub(crate) planar: bool,
    /// Initial state (x km, y km, vx km/slot, vy km/slot).
    pub start: Option<[f64; 4]>,
    /// Final state, same units.
    pub end: Option<[f64; 4]>,
    /// L_Q, Mbit; `None` for an unlimited buffer (no upper-bound rows at all).
    pub lq: Option<f64>,
    /// L_req, slots; `None` for delay-tolerant (P2*).
    pub lreq: Option<f64>,
    /// Q[0], Mbit.
    pub(crate) q0: f64,
}

fn bad(field: &str, value: f64, allowed: &str) -> PlanError {
    PlanError::BadParameter {
        field: field.to_string(),
        value: format!("{value}"),
        allowed: allowed.to_string(),
    }
}

impl Problem {
    /// Validates the mission and converts it into solver units for `scheme`. The baselines
    /// (static, ferry) use an unlimited buffer and no delay limit, as in the paper's Table.
    pub fn new(m: &Mission, scheme: Scheme) -> Result<Problem, PlanError> {
        m.validate()?;
        let n = m.slots();
        if n < 3 {
            return Err(bad(
                "horizon.duration_s / horizon.slot_s",
                n as f64,
                "[3, 20000] slots (C_RD runs over n = 2..N)",
            ));
        }
        let links = Links::from_mission(m).ok_or_else(|| {
            bad(
                "fso.average_to_peak",
                m.fso.average_to_peak,
                "(0, 0.5) or (0.5, 1)",
            )
        })?;
        if links.l_m < 1.0 {
            return Err(bad(
                "site.destination (distance S-D, m)",
                links.l_m,
                "[1, 20000] m",
            ));
        }
        let dt = m.horizon.slot_s;
        let v = &m.vehicle;
        let scale = |s: &crate::config::PlanarState| {
            [
                s.x_m / 1e3,
                s.y_m / 1e3,
                s.vx_mps * dt / 1e3,
                s.vy_mps * dt / 1e3,
            ]
        };
        let off_line = |s: &Option<crate::config::PlanarState>| {
            s.as_ref().is_some_and(|s| s.y_m != 0.0 || s.vy_mps != 0.0)
        };
        let (lq, lreq) = match scheme {
            Scheme::Static | Scheme::Ferry => (None, None),
            Scheme::DelayTolerant => (finite(m.buffer.size_bits), None),
            Scheme::DelayLimited => {
                let l = m
                    .buffer
                    .delay_limit_slots
                    .ok_or_else(|| PlanError::BadParameter {
                        field: "buffer.delay_limit_slots".into(),
                        value: "absent".into(),
                        allowed: "(0, 1e6] slots: the delay-limited scheme needs a delay limit"
                            .into(),
                    })?;
                (finite(m.buffer.size_bits), Some(l))
            }
        };
        Ok(Problem {
            n,
            dt,
            l_km: links.l_m / 1e3,
            h_km: links.altitude_m / 1e3,
            links,
            vmax: v.v_max_mps * dt / 1e3,
            amax: v.a_max_mps2 * dt * dt / 1e3,
            planar: !off_line(&v.start) && !off_line(&v.end),
            start: v.start.as_ref().map(scale),
            end: v.end.as_ref().map(scale),
            lq: lq.map(|b| b / 1e6),
            lreq,
            q0: m.buffer.initial_bits / 1e6,
        })
    }
}

fn finite(bits: f64) -> Option<f64> {
    bits.is_finite().then_some(bits)
}

/// A planned trajectory in SI units, slots n = 0..N+1 (a[N+1] = 0, it is never applied).
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    pub(crate) ax: Vec<f64>,
    pub(crate) ay: Vec<f64>,
}

impl Trajectory {
    /// Integrates accelerations a[0..=N] exactly from (x0, y0, vx0, vy0) with the paper's
    /// dynamics, so the slots satisfy them to rounding.
    pub(crate) fn integrate(start: [f64; 4], ax: &[f64], ay: &[f64], dt: f64) -> Trajectory {
        let len = ax.len() + 1;
        let mut t = Trajectory {
            x: vec![0.0; len],
            y: vec![0.0; len],
            vx: vec![0.0; len],
            vy: vec![0.0; len],
            ax: ax.to_vec(),
            ay: ay.to_vec(),
        };
        t.ax.push(0.0);
        t.ay.push(0.0);
        t.x[0] = start[0];
        t.y[0] = start[1];
        t.vx[0] = start[2];
        t.vy[0] = start[3];
        for i in 0..len - 1 {
            t.x[i + 1] = t.x[i] + t.vx[i] * dt + 0.5 * t.ax[i] * dt * dt;
            t.y[i + 1] = t.y[i] + t.vy[i] * dt + 0.5 * t.ay[i] * dt * dt;
            t.vx[i + 1] = t.vx[i] + t.ax[i] * dt;
            t.vy[i + 1] = t.vy[i] + t.ay[i] * dt;
        }
        t
    }

    /// A hover at (x, y) for slots 0..=n_plus_1.
    pub fn hover(x: f64, y: f64, slots: usize) -> Trajectory {
        Trajectory {
            x: vec![x; slots],
            y: vec![y; slots],
            vx: vec![0.0; slots],
            vy: vec![0.0; slots],
            ax: vec![0.0; slots],
            ay: vec![0.0; slots],
        }
    }

    /// Number of slots.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether there is no slot.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}

/// Row-wise assembly of `A x + s = b, s ∈ K` with cones in the order rows are added;
/// consecutive zero or nonnegative rows merge into one cone.
#[derive(Default)]
pub(crate) struct Rows {
    pub i: Vec<usize>,
    pub j: Vec<usize>,
    pub v: Vec<f64>,
    pub b: Vec<f64>,
    pub(crate) cones: Vec<SupportedConeT<f64>>,
}

impl Rows {
    fn push_row(&mut self, entries: &[(usize, f64)], b: f64) -> usize {
        let r = self.b.len();
        for &(c, val) in entries {
            self.i.push(r);
            self.j.push(c);
            self.v.push(val);
        }
        self.b.push(b);
        r
    }

    /// A row of the zero cone: Σ a_j x_j = b.
    pub fn zero(&mut self, entries: &[(usize, f64)], b: f64) -> usize {
        match self.cones.last_mut() {
            Some(SupportedConeT::ZeroConeT(k)) => *k += 1,
            _ => self.cones.push(SupportedConeT::ZeroConeT(1)),
        }
        self.push_row(entries, b)
    }

    /// A row of the nonnegative cone: Σ a_j x_j ≤ b.
    pub(crate) fn nonneg(&mut self, entries: &[(usize, f64)], b: f64) -> usize {
        match self.cones.last_mut() {
            Some(SupportedConeT::NonnegativeConeT(k)) => *k += 1,
            _ => self.cones.push(SupportedConeT::NonnegativeConeT(1)),
        }
        self.push_row(entries, b)
    }

    /// One second-order cone: s = b − A x with s[0] ≥ |s[1..]|. Returns the first row.
    pub(crate) fn soc(&mut self, rows: &[(&[(usize, f64)], f64)]) -> usize {
        self.cones
            .push(SupportedConeT::SecondOrderConeT(rows.len()));
        let first = self.b.len();
        for (e, b) in rows {
            self.push_row(e, *b);
        }
        first
    }

    /// The rows so far as a sparse matrix with `ncols` columns.
    pub fn matrix(&self, ncols: usize) -> CscMatrix<f64> {
        CscMatrix::new_from_triplets(
            self.b.len(),
            ncols,
            self.i.clone(),
            self.j.clone(),
            self.v.clone(),
        )
    }
}

/// Index into `A.nzval` of entry (row, col); the pattern was built with that entry present.
pub(crate) fn nz_index(a: &CscMatrix<f64>, row: usize, col: usize) -> Option<usize> {
    let (lo, hi) = (a.colptr[col], a.colptr[col + 1]);
    a.rowval[lo..hi].binary_search(&row).ok().map(|k| lo + k)
}

/// Solver settings for every solve: presolve off (so in-place updates are always accepted),
/// single-threaded QDLDL, quiet (set SKYRELAY_VERBOSE to see Clarabel's log).
pub(crate) fn settings(
    max_iter: u32,
    tol: f64,
    refine: bool,
) -> Result<DefaultSettings<f64>, PlanError> {
    DefaultSettingsBuilder::default()
        .verbose(std::env::var_os("SKYRELAY_VERBOSE").is_some())
        .presolve_enable(false)
        .direct_solve_method("qdldl".to_string())
        .max_threads(1)
        .max_iter(max_iter)
        .tol_gap_abs(tol)
        .tol_gap_rel(tol)
        .tol_feas(1e-8_f64.min(tol))
        .iterative_refinement_enable(refine)
        .build()
        .map_err(|e| PlanError::Solver(format!("solver settings: {e}")))
}

/// Whether a Clarabel status carries a usable solution.
pub(crate) fn usable(status: SolverStatus) -> bool {
    matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved)
}

/// Whether a Clarabel status says the problem has no feasible point.
pub fn infeasible(status: SolverStatus) -> bool {
    matches!(
        status,
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible
    )
}
