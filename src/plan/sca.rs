//! Successive convex approximation (paper Algorithm 1) of (P1) and (P2): each iteration solves
//! the convex subproblem (P1*) (with the average-delay row Σ Q ≤ L_req·δt·Σ t_S) or (P2*)
//! (without it) around the previous trajectory, with Clarabel (`Subproblem`, assembled once
//! and updated in place).

use super::problem::{Problem, Trajectory};
use super::subproblem::{BelowThreshold, Subproblem};
use super::PlanError;
use std::time::Instant;

/// One SCA iteration's record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationRecord {
    /// SCA objective: average of t_D over n = 2..N, bit/s.
    pub(crate) objective_bps: f64,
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

/// Algorithm 1 from one start, advanced one SCA iteration at a time (so several starts can be
/// compared round by round, deterministically).
///
/// Extrapolated linearisation: after an improving iteration the next subproblem is linearised
/// at x_k + β·(x_k − x_{k−1}) instead of x_k. The bounds are global under-estimators wherever
/// they are linearised, so the extrapolated solution is feasible for the true problem and its
/// objective is still a certified lower bound; it is kept only when it beats the last iterate's
/// objective, otherwise the plain step at x_k is solved (and β halved). The extrapolated solve
/// stops as soon as its dual bound shows that it cannot beat x_k
/// ([`Subproblem::solve_unless_below`]): on the paper default P1 its rejected solves take a fifth
/// fewer interior-point iterations. A kept step grows β
/// (to at most [`BETA_MAX`]). On long horizons, where plain SCA creeps by ~1e-4 per iteration,
/// this cuts the iterations to convergence several-fold; the record stays monotone.
pub(crate) struct ScaState<'a> {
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
    /// The KKT sizes of the solver once [`Self::release_solver`] dropped it.
    kkt_nnz: (usize, usize),
}

/// First extrapolation factor, its growth per kept step and its cap.
const BETA_START: f64 = 1.0;
const BETA_GROWTH: f64 = 1.5;
pub(crate) const BETA_MAX: f64 = 8.0;

impl<'a> ScaState<'a> {
    /// A run of at most `max_iter` iterations from the positions `init` (metres), stopping on
    /// the relative improvement `tol`.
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
            kkt_nnz: (0, 0),
        }
    }

    /// Plain Algorithm 1 (every subproblem linearised at the last iterate).
    pub(crate) fn without_extrapolation(mut self) -> Self {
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

    /// Drops a finished run's solver (its memory; a run of 3200 slots holds ≈ 20 MB).
    pub(crate) fn release_solver(&mut self) {
        if self.done {
            if let Some(sub) = self.sub.take() {
                self.kkt_nnz = sub.kkt_nnz();
            }
        }
    }

    /// Stops the run as it stood after its first `len` iterations, the last of them recorded
    /// with `last_ipm` interior-point iterations (a dominated start found so only after it had
    /// stepped on: the same record as if it had been stopped then). The latest iterate is not
    /// rolled back: a stopped start's trajectory is never scored or handed on.
    pub(crate) fn stop_at(&mut self, len: usize, last_ipm: Option<u32>) {
        self.iterations.truncate(len);
        if let (Some(rec), Some(ipm)) = (self.iterations.last_mut(), last_ipm) {
            rec.ipm_iterations = ipm;
        }
        self.done = true;
        self.converged = false;
    }

    /// The latest SCA objective, bit/s.
    pub fn objective(&self) -> Option<f64> {
        self.iterations.last().map(|r| r.objective_bps)
    }

    /// Whether the next [`Self::step`] first solves at an extrapolated point (and so may need
    /// a plain solve at x_k after it: what [`Speculation`] can run beside it).
    pub(crate) fn will_extrapolate(&self) -> bool {
        !self.done
            && self.extrapolate
            && self.beta > 0.0
            && self.latest.is_some()
            && self.prev.is_some()
            && self.objective().is_some()
    }

    /// x_k + β·(x_k − x_{k−1}) (metres) when [`Self::will_extrapolate`].
    fn extrapolated_point(&self) -> Option<Vec<(f64, f64)>> {
        let (Some(x), Some(x0), true) = (&self.latest, &self.prev, self.will_extrapolate()) else {
            return None;
        };
        let b = self.beta;
        Some(
            (0..x.len())
                .map(|k| {
                    (
                        x.x[k] + b * (x.x[k] - x0.x[k]),
                        x.y[k] + b * (x.y[k] - x0.y[k]),
                    )
                })
                .collect(),
        )
    }

    /// The start's positions (metres), from which its solver was built.
    pub(crate) fn init(&self) -> &[(f64, f64)] {
        &self.init
    }

    /// The positions of the latest iterate x_k (where the plain step is linearised), metres.
    pub(crate) fn plain_point(&self) -> Option<Vec<(f64, f64)>> {
        let t = self.latest.as_ref()?;
        Some(t.x.iter().copied().zip(t.y.iter().copied()).collect())
    }

    /// One SCA iteration: (re-)linearise at the last iterate (or at the extrapolated point),
    /// solve, record, test convergence. A numerical failure after the first iteration keeps
    /// the last good iterate and stops.
    pub fn step(&mut self) {
        self.step_with(None);
    }

    /// [`Self::step`], taking the plain step after a rejected extrapolation from `spec` when
    /// that ran it (on another solver built from the same start, so the result is the same
    /// to the bit; see [`Speculation`]).
    pub(crate) fn step_with(&mut self, spec: Option<&dyn Speculation>) {
        if self.done {
            return;
        }
        let t = Instant::now();
        let last = self.objective();
        let mut wasted = 0;
        let mut r = None;
        if let (Some(y), Some(last)) = (self.extrapolated_point(), last) {
            // The extrapolated solve is given up as soon as its dual bound shows it cannot beat
            // x_k (its result would be rejected anyway).
            match self.guarded(Some(y), Some(last)) {
                Ok(Ok((traj, obj, ipm, acc))) if obj > last => {
                    self.beta = (self.beta * BETA_GROWTH).min(BETA_MAX);
                    r = Some(Ok((traj, obj, ipm, acc)));
                    if let Some(s) = spec {
                        s.cancel();
                    }
                }
                Ok(Ok((_, _, ipm, _)))
                | Ok(Err(BelowThreshold {
                    ipm_iterations: ipm,
                })) => {
                    wasted = ipm;
                    self.beta *= 0.5;
                }
                // Linearised far out, the rate bounds can leave no reachable position
                // where they are non-negative (PrimalInfeasible): a step too long, not a
                // reason to stop extrapolating (turning it off for good left seed 21 of
                // the sweep creeping at 5e-4 per iteration to max_iterations, 0.8 % short).
                Err(_) => self.beta *= 0.5,
            }
        }
        let r = match r {
            Some(r) => r,
            None => match spec.and_then(|s| s.take()) {
                Some(r) => r,
                None => self.guarded(None, None).and_then(|r| {
                    r.map_err(|_| PlanError::Solver("a plain step had a threshold".into()))
                }),
            },
        };
        match r {
            // The plain step from x_k did not improve on it (the subproblem admits x_k itself,
            // so only the solver's tolerance can make it lower): x_k is the fixed point. Keep
            // it, so the record stays monotone and the run returns its best iterate. That holds
            // only for a solve that met the full tolerances: one that stopped AlmostSolved may
            // be short of the subproblem's optimum (seed 118 of the sweep, before the queue
            // unit, stopped 20 % short), so the run stops there unconverged and says so.
            Ok((_, obj, ipm, accurate)) if last.is_some_and(|l| obj < l) => {
                if let Some(rec) = self.iterations.last_mut() {
                    rec.ipm_iterations += ipm + wasted;
                }
                self.done = true;
                self.converged = accurate;
                if !self.converged {
                    tracing::warn!(
                        "SCA iteration {} solved only approximately and did not improve; \
                         stopping unconverged at iteration {}",
                        self.iterations.len() + 1,
                        self.iterations.len()
                    );
                }
            }
            Ok((traj, obj, ipm, _)) => {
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

    /// [`Self::step_inner`] with a panic inside the solver turned into an error of this start
    /// (it must not take the caller, the daemon, down).
    fn guarded(
        &mut self,
        at: Option<Vec<(f64, f64)>>,
        useless_below: Option<f64>,
    ) -> Result<Result<Solved, BelowThreshold>, PlanError> {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.step_inner(at, useless_below)
        }))
        .unwrap_or_else(|_| Err(PlanError::Solver("the solver panicked".into())))
    }

    /// Solves the subproblem linearised at `at` (default: the last iterate; the start on the
    /// first call); with `useless_below`, given up once its optimum is shown to be below that
    /// objective (bit/s, [`Subproblem::solve_unless_below`]).
    fn step_inner(
        &mut self,
        at: Option<Vec<(f64, f64)>>,
        useless_below: Option<f64>,
    ) -> Result<Result<Solved, BelowThreshold>, PlanError> {
        let pos = at.or_else(|| self.plain_point());
        match (&mut self.sub, pos) {
            (None, _) => {
                let t0 = Instant::now();
                self.sub = Some(Subproblem::new(self.p, &self.init)?);
                self.setup_ms = t0.elapsed().as_secs_f64() * 1e3;
            }
            (Some(sub), Some(pos)) => sub.relinearize(&pos)?,
            (Some(_), None) => return Err(PlanError::Solver("no iterate".into())),
        }
        let Some(sub) = &mut self.sub else {
            return Err(PlanError::Solver("no subproblem".into()));
        };
        match useless_below {
            None => solve(sub).map(Ok),
            Some(t) => Ok(sub
                .solve_unless_below(t)?
                .map(|(traj, obj, ipm)| (traj, obj, ipm, sub.solved_accurately()))),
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
            kkt_nnz: self.sub.as_ref().map_or(self.kkt_nnz, Subproblem::kkt_nnz),
        })
    }
}

/// A subproblem's solution: the trajectory, the SCA objective (bit/s), the interior-point
/// iterations, and whether the solve met the full tolerances (`Solved`, not `AlmostSolved`).
pub(crate) type Solved = (Trajectory, f64, u32, bool);

/// Solves `sub` as it stands.
pub(crate) fn solve(sub: &mut Subproblem) -> Result<Solved, PlanError> {
    let (t, obj, ipm) = sub.solve()?;
    Ok((t, obj, ipm, sub.solved_accurately()))
}

/// The plain step at x_k run beside a step's extrapolated solve, on a second solver of the same
/// start: when the extrapolation is rejected (about one step in three), its result is ready
/// sooner than a solve after the rejection would be. Clarabel's solve is a pure function of
/// the data (no warm start), and a solver built from the same start data has the same
/// equilibration, so the step's result does not depend on whether the speculation ran.
pub(crate) trait Speculation {
    /// The extrapolated step was kept: the plain step is not needed (stop it if it runs).
    fn cancel(&self);
    /// The plain step's result when the speculation ran or runs (waiting for it), `None`
    /// when it never started (it will not start after this).
    fn take(&self) -> Option<Result<Solved, PlanError>>;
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
