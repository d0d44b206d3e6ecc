//! The multi-start SCA: the initial trajectories, their runs with pruning of coinciding starts
//! (decided in rounds, as if the starts advanced in lock-step), exact scoring of the survivors,
//! and the best of them.

use super::problem::{Problem, Trajectory};
use super::score::{self, Score};
use super::{baselines, sca, subproblem, PlanError, Search};
use crate::config::Mission;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};

/// One SCA start's outcome.
#[derive(Debug, Clone)]
pub struct StartReport {
    pub name: &'static str,
    /// SCA objective per iteration, bit/s.
    pub convergence: Vec<f64>,
    /// Clarabel IPM iterations per SCA iteration.
    pub ipm_iterations: Vec<u32>,
    /// Wall-clock per SCA iteration (update + solve), ms.
    pub iteration_ms: Vec<f64>,
    pub setup_ms: f64,
    /// Slots N of the problem this start ran on (the coarse stage's are fewer).
    pub slots: usize,
    /// Exact score of the start's final trajectory, bit/s (`None` if pruned or failed).
    pub exact_bps: Option<f64>,
    /// Dropped early as dominated by another start.
    pub pruned: bool,
    /// Stopped on the tolerance (not on the iteration limit, a failure or a prune).
    pub converged: bool,
    /// Why the start produced no plan: its SCA failed on its first iteration, or its final
    /// trajectory could not be scored (`None` when it ran and was scored, or was pruned).
    pub error: Option<String>,
}

impl StartReport {
    /// Whether the start's exact score is below its final SCA objective, a certified lower bound
    /// of it (the rate bounds under-estimate the exact rates, so the subproblem's own transmit
    /// rates are feasible for the scoring LP), by more than the solvers' tolerance
    /// (`SCORE_BELOW_SCA`): an inaccurate scoring LP, not the trajectory's worth.
    pub fn scored_below_sca(&self) -> bool {
        match (self.exact_bps, self.convergence.last()) {
            (Some(exact), Some(&sca)) => exact < sca * (1.0 - SCORE_BELOW_SCA),
            _ => false,
        }
    }
}

/// The start that was kept, with the record of every start.
pub(super) struct Best {
    pub(super) name: &'static str,
    pub(super) convergence: Vec<f64>,
    pub(super) converged: bool,
    pub(super) all: Vec<StartReport>,
    /// The final iterate of every start that was not pruned and scored, in start order.
    pub(super) finals: Vec<(&'static str, Trajectory)>,
}

/// The SCA's initial trajectories (positions, metres): hover at the balance point, the
/// ferry-like sweep, oscillations about the balance point, and with a finite buffer or a delay
/// limit a full-length shuttle and ferry cycles at the buffer's period.
///
/// Ferry cycles (what wins on long horizons with a binding buffer): load over S until the
/// buffer is full, carry it to D, unload it, come back. The load time is the buffer's fill time
/// L_Q/R_FSO(0), capped by a delay limit at L_req slots (an average delay of L_req slots allows
/// about that much loading per cycle), and the unload time is that data over R_RF(L).
pub(super) fn starts(p: &Problem, m: &Mission) -> Vec<(&'static str, Vec<(f64, f64)>)> {
    let l = p.links.l_m;
    let xb = p.links.balance_point_m();
    let mut out = vec![("hover", vec![(xb, 0.0); p.n + 2])];
    if let Ok(f) = baselines::ferry(p, m.planner.ferry_d1_m, m.planner.ferry_d2_m) {
        let pos = f.trajectory.x.iter().map(|&x| (x, 0.0)).collect();
        out.push(("ferry-sweep", pos));
    }
    let amp = xb.min(l - xb).max(0.25 * l);
    out.push(("oscillation", baselines::oscillation(p, xb, amp)));
    if p.lq.is_some() || p.lreq.is_some() {
        out.push(("shuttle", baselines::shuttle(p, 0.0, l)));
    }
    if let Some(c) = ferry_cycle_start(p) {
        out.push(("ferry-cycles", c));
    }
    out
}

/// The ferry-cycle start (see [`starts`]), when a cycle is shorter than the horizon.
fn ferry_cycle_start(p: &Problem) -> Option<Vec<(f64, f64)>> {
    let l = p.links.l_m;
    let (r_load, r_unload) = (p.links.r_fso(0.0, 0.0), p.links.r_rf(l, 0.0));
    let mut bits = p.lq.map(|b| b * 1e6)?;
    if let Some(lreq) = p.lreq {
        bits = bits.min(r_load * lreq * p.dt);
    }
    let load = (bits / (r_load * p.dt)).ceil().max(1.0) as usize;
    let unload = (bits / (r_unload * p.dt)).ceil().max(1.0) as usize;
    let (vmax, amax) = (p.vmax * 1e3 / p.dt, p.amax * 1e3 / (p.dt * p.dt));
    let transit = baselines::rest_to_rest_move(l, vmax, amax, p.dt).len();
    (load + unload + 2 * transit < p.n).then(|| baselines::ferry_cycles(p, 0.0, l, load, unload))
}

/// No start is dropped on its trend (a start that climbs slowly early may still win on a long
/// horizon): a start only stops early when its iterate has come within [`COINCIDE_M`] of a
/// better run's everywhere, after at least [`COINCIDE_AFTER`] iterations, i.e. both are
/// converging to the same fixed point. The prunes are decided round by round as if the starts
/// advanced in lock-step ([`run_starts`]), so this is deterministic.
pub(super) const COINCIDE_AFTER: usize = 3;

/// Two iterates closer than this everywhere (metres) are taken to converge to the same point.
const COINCIDE_M: f64 = 10.0;

/// How far (relative) an exact score may fall below its start's SCA objective, a certified lower
/// bound of it, before the score is reported as inaccurate: the solvers' tolerances (the
/// subproblem's gap 1e-6, the scoring LP's 1e-9 / 1e-7).
pub const SCORE_BELOW_SCA: f64 = 2e-6;

/// Largest horizontal distance between two trajectories over their common slots, metres.
fn max_deviation_m(a: &Trajectory, b: &Trajectory) -> f64 {
    (0..a.len().min(b.len()))
        .map(|k| (a.x[k] - b.x[k]).hypot(a.y[k] - b.y[k]))
        .fold(0.0, f64::max)
}

/// Runs the SCA from each of `starts` ([`run_starts`]: one thread per core), prunes the
/// dominated ones, scores the survivors exactly and keeps the best.
pub(super) fn best_of(
    p: &Problem,
    starts: Vec<(&'static str, Vec<(f64, f64)>)>,
    search: Search,
) -> Result<(Trajectory, Score, Best), PlanError> {
    let max_it = search.max_iterations;
    let tol = search.tolerance;
    let names: Vec<&'static str> = starts.iter().map(|s| s.0).collect();
    let mut states: Vec<sca::ScaState> = starts
        .into_iter()
        .map(|(_, init)| {
            let st = sca::ScaState::new(p, init, max_it, tol);
            if search.extrapolate {
                st
            } else {
                st.without_extrapolation()
            }
        })
        .collect();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (pruned, mut scores) = run_starts(p, &mut states, search.prune, threads);
    let mut all = Vec::new();
    let mut finals = Vec::new();
    let mut best: Option<(Trajectory, Score, &'static str, Vec<f64>, bool)> = None;
    // The error reported when no start succeeds: the first infeasibility if any start proved
    // one (a numerical failure of another start says less), else the first error.
    let mut first_err: Option<PlanError> = None;
    let note = |e: PlanError, first: &mut Option<PlanError>| {
        let infeasible = matches!(e, PlanError::Infeasible { .. });
        if first.is_none() || (infeasible && !matches!(first, Some(PlanError::Infeasible { .. }))) {
            *first = Some(e);
        }
    };
    // Every start's run, then the exact scores of those that ran to their end (scored by
    // [`run_starts`] as each one's run was settled, on a core the steps left idle; one LP each,
    // as costly as one or two SCA iterations: 5 of them were 5–8 % of a plan's time when scored
    // one after another), read back in start order.
    let runs: Vec<(&'static str, bool, bool, Result<sca::ScaRun, PlanError>)> = states
        .into_iter()
        .zip(names)
        .zip(pruned)
        .map(|((st, name), was_pruned)| (name, was_pruned, st.converged(), st.finish()))
        .collect();
    for (i, (name, was_pruned, converged, run)) in runs.into_iter().enumerate() {
        let run = match run {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!("SCA start {name} failed: {e}");
                all.push(StartReport {
                    name,
                    convergence: Vec::new(),
                    ipm_iterations: Vec::new(),
                    iteration_ms: Vec::new(),
                    setup_ms: 0.0,
                    slots: p.n,
                    exact_bps: None,
                    pruned: was_pruned,
                    converged: false,
                    error: Some(e.to_string()),
                });
                note(e, &mut first_err);
                continue;
            }
        };
        let conv: Vec<f64> = run.iterations.iter().map(|i| i.objective_bps).collect();
        let mut rep = StartReport {
            name,
            convergence: conv.clone(),
            ipm_iterations: run.iterations.iter().map(|i| i.ipm_iterations).collect(),
            iteration_ms: run.iterations.iter().map(|i| i.ms).collect(),
            setup_ms: run.setup_ms,
            slots: p.n,
            exact_bps: None,
            pruned: was_pruned,
            converged,
            error: None,
        };
        if !was_pruned {
            let scored = scores[i]
                .take()
                .unwrap_or_else(|| Err(PlanError::Solver("a start's score went missing".into())));
            match scored {
                Ok(sc) => {
                    rep.exact_bps = Some(sc.avg_throughput_bps);
                    if rep.scored_below_sca() {
                        tracing::warn!(
                            "SCA start {name}: exact score {:.6e} bit/s is below its certified \
                             SCA objective {:.6e} bit/s (the scoring LP was inaccurate)",
                            sc.avg_throughput_bps,
                            conv.last().copied().unwrap_or(f64::NAN)
                        );
                    }
                    finals.push((name, run.trajectory.clone()));
                    if best
                        .as_ref()
                        .is_none_or(|b| sc.avg_throughput_bps > b.1.avg_throughput_bps)
                    {
                        best = Some((run.trajectory, sc, name, conv, converged));
                    }
                }
                // An unscored start is reported (its record has no exact score), never
                // silently replaced by the runner-up.
                Err(e) => {
                    tracing::warn!(
                        "SCA start {name}: its final trajectory could not be scored: {e}"
                    );
                    rep.error = Some(format!("scoring: {e}"));
                    note(e, &mut first_err)
                }
            }
        }
        all.push(rep);
    }
    match best {
        Some((t, s, name, convergence, converged)) => Ok((
            t,
            s,
            Best {
                name,
                convergence,
                converged,
                all,
                finals,
            },
        )),
        None => Err(explain(p, first_err)),
    }
}

/// How many steps a start may run ahead of the last round whose prunes are decided. A start
/// stepping ahead of the others keeps both cores busy where a round's barrier idled one (the
/// round's slowest solve, a level's last starts); a step found wasted (its start is pruned at
/// an earlier round) is dropped from the record, so the plan is the lock-step one to the bit.
const AHEAD: usize = 2;

/// Runs its closure when dropped during a panic.
struct OnPanic<F: FnMut()>(F);

impl<F: FnMut()> Drop for OnPanic<F> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            (self.0)();
        }
    }
}

/// A start's exact score: `None` for a start not scored (pruned, or no iterate).
type StartScore = Option<Result<Score, PlanError>>;

/// A start's state after one of its steps, kept until that step's round is decided.
struct Snap {
    step: usize,
    done: bool,
    converged: bool,
    /// Iterations recorded, and the last one's interior-point iterations (a step that ends on
    /// the fixed point adds its solve to the last record).
    len: usize,
    last_ipm: Option<u32>,
    objective: Option<f64>,
    trajectory: Option<Trajectory>,
}

impl Snap {
    fn of(st: &sca::ScaState, step: usize) -> Snap {
        Snap {
            step,
            done: st.done(),
            converged: st.converged(),
            len: st.iterations.len(),
            last_ipm: st.iterations.last().map(|r| r.ipm_iterations),
            objective: st.objective(),
            trajectory: st.trajectory().cloned(),
        }
    }
}

/// The shared book of [`run_starts`]: which start steps next, and the rounds decided so far.
struct Book {
    /// Steps each start has completed.
    steps: Vec<usize>,
    running: Vec<bool>,
    /// The step after which the start stopped on its own (converged, limit, failure).
    final_step: Vec<Option<usize>>,
    /// Pruned at a decided round: its record then (iterations, the last one's IPM iterations).
    pruned: Vec<Option<(usize, Option<u32>)>>,
    /// Snapshots of the steps not yet decided, and of the final step.
    hist: Vec<Vec<Snap>>,
    /// Rounds 1..=decided have had their prunes decided.
    decided: usize,
    /// Each start's speculative plain step for its running step, and whether a thread took it.
    specs: Vec<Option<(Arc<Plain>, bool)>>,
    /// The round at which each pruned start was pruned.
    pruned_round: Vec<usize>,
    /// Each settled start's exact score (`Some(None)` while it is being scored).
    scores: Vec<Option<StartScore>>,
    /// A thread panicked outside the solver (a bug): the others stop, and the scope re-raises it.
    aborted: bool,
    /// Tests: step the last start with the most steps first (as far ahead as allowed), so the
    /// prunes are found after the pruned start ran on.
    run_ahead: bool,
}

impl Book {
    fn alive_at(&self, i: usize, round: usize) -> bool {
        self.pruned[i].is_none() && self.final_step[i].is_none_or(|k| k >= round)
    }

    /// Whether every start's part in the run is settled: pruned or stopped on its own with every
    /// round up to that decided, and no step running.
    fn finished(&self) -> bool {
        self.aborted
            || !self.running.iter().any(|&r| r)
                && (0..self.steps.len()).all(|i| !self.alive_at(i, self.decided + 1))
                && self.to_score().is_none()
                && !self.scores.iter().any(|s| matches!(s, Some(None)))
    }

    /// A start whose run is settled (stopped on its own, every round before its last decided,
    /// not pruned) and not yet scored: its final iterate is what the plan may keep.
    fn to_score(&self) -> Option<usize> {
        (0..self.steps.len()).find(|&i| {
            self.scores[i].is_none()
                && self.pruned[i].is_none()
                && self.final_step[i].is_some_and(|k| self.decided + 1 >= k)
                && self.hist[i]
                    .iter()
                    .any(|s| s.done && s.trajectory.is_some())
        })
    }

    /// The final iterate of start `i` (see [`Self::to_score`]).
    fn final_trajectory(&self, i: usize) -> Option<Trajectory> {
        self.hist[i]
            .iter()
            .find(|s| s.done)
            .and_then(|s| s.trajectory.clone())
    }

    /// The next start to step: not stopped, not running, within [`AHEAD`] of the decided
    /// rounds; the one with the fewest steps first (then in start order), so the undecided
    /// round's steps come first.
    fn pick(&self) -> Option<usize> {
        let ready = (0..self.steps.len()).filter(|&i| {
            !self.running[i]
                && self.pruned[i].is_none()
                && self.final_step[i].is_none()
                && self.steps[i] < self.decided + AHEAD
        });
        if self.run_ahead {
            ready.max_by_key(|&i| (self.steps[i], i))
        } else {
            ready.min_by_key(|&i| (self.steps[i], i))
        }
    }

    /// A registered speculative plain step no thread has taken yet.
    fn spare_spec(&mut self) -> Option<(usize, Arc<Plain>)> {
        self.specs
            .iter_mut()
            .enumerate()
            .find_map(|(i, s)| match s {
                Some((pl, taken @ false)) => {
                    *taken = true;
                    Some((i, pl.clone()))
                }
                _ => None,
            })
    }

    fn record(&mut self, i: usize, snap: Snap) {
        self.steps[i] = snap.step;
        if snap.done {
            self.final_step[i] = Some(snap.step);
        }
        self.hist[i].push(snap);
    }

    /// The snapshot of start `i` for `round`: after that step, or its final one before it.
    fn snap(&self, i: usize, round: usize) -> Option<&Snap> {
        let step = self.final_step[i].map_or(round, |k| k.min(round));
        self.hist[i].iter().find(|s| s.step == step)
    }

    /// Decides every round whose steps are all in, as the lock-step rounds did (see
    /// [`COINCIDE_AFTER`]): two starts whose iterates have come within COINCIDE_M of each
    /// other everywhere are converging to the same fixed point; the one behind in objective
    /// (the later one on a tie) stops, once it has run COINCIDE_AFTER iterations. Its partner
    /// is either converged or still running, so one run always carries on to the common point.
    fn decide(&mut self, prune: bool) {
        let n = self.steps.len();
        loop {
            let r = self.decided + 1;
            let alive: Vec<usize> = (0..n).filter(|&i| self.alive_at(i, r)).collect();
            if alive.is_empty() || alive.iter().any(|&i| self.steps[i] < r) {
                return;
            }
            // Every start still in the running or converged, as it stood after round r.
            let snapshot: Vec<Option<(f64, &Trajectory)>> = (0..n)
                .map(|i| {
                    let s = self.snap(i, r).filter(|_| self.pruned[i].is_none())?;
                    (s.converged || !s.done)
                        .then(|| Some((s.objective?, s.trajectory.as_ref()?)))
                        .flatten()
                })
                .collect();
            let mut stopped = vec![false; n];
            for &i in &alive {
                let Some(s) = self.snap(i, r) else { continue };
                if !prune || s.done || s.len < COINCIDE_AFTER {
                    continue;
                }
                let Some((obj, t)) = snapshot[i] else {
                    continue;
                };
                let ahead = |j: usize| {
                    snapshot[j].is_some_and(|(o, f)| {
                        j != i
                            && !stopped[j]
                            && (o > obj || (o == obj && j < i))
                            && max_deviation_m(t, f) < COINCIDE_M
                    })
                };
                if (0..n).any(ahead) {
                    stopped[i] = true;
                }
            }
            for i in (0..n).filter(|&i| stopped[i]) {
                self.pruned[i] = self.snap(i, r).map(|s| (s.len, s.last_ipm));
                self.pruned_round[i] = r;
            }
            self.decided = r;
            for h in &mut self.hist {
                h.retain(|s| s.step > r || s.done);
            }
        }
    }
}

/// Runs the SCA of every start to its end, pruning coinciding ones; returns which were pruned.
///
/// One thread per core (more threads than cores would only time-slice the cores and thrash
/// their caches), each taking the live start with the fewest steps. The prunes are decided in
/// rounds exactly as when the starts advanced in lock-step (every start one step per round):
/// a start's steps depend only on its own start, so a start may step up to [`AHEAD`] rounds
/// before the others' steps of the round are in, and a prune found later truncates its record
/// to the round ([`sca::ScaState::stop_at`]); the plan does not depend on the timing. A thread
/// left without a step runs the plain step (linearised at x_k) of a start whose extrapolated
/// solve is running, on a second solver built from the same start data; the start takes that
/// result if its extrapolation is rejected (about one step in three) and stops it through
/// Clarabel's termination callback if it is kept. A start registers that speculation only while
/// no more starts are live than threads (with more, a core is spare only at a round's tail, and
/// speculating there too saved no time in session 14 for up to one more solver per start: peak
/// 231–254 MB instead of 182 MB at 3200 slots).
fn run_starts(
    p: &Problem,
    states: &mut [sca::ScaState],
    prune: bool,
    threads: usize,
) -> (Vec<bool>, Vec<StartScore>) {
    let (pruned, scores, _) = run_starts_in(p, states, prune, threads, false);
    (pruned, scores)
}

/// [`run_starts`], with the test's order ([`Book::run_ahead`]); also returns the steps wasted.
fn run_starts_in(
    p: &Problem,
    states: &mut [sca::ScaState],
    prune: bool,
    threads: usize,
    run_ahead: bool,
) -> (Vec<bool>, Vec<StartScore>, usize) {
    let n = states.len();
    let inits: Vec<Vec<(f64, f64)>> = states.iter().map(|s| s.init().to_vec()).collect();
    let twins: Vec<Mutex<Option<subproblem::Subproblem>>> =
        (0..n).map(|_| Mutex::new(None)).collect();
    let stops: Vec<Arc<AtomicBool>> = (0..n).map(|_| Arc::default()).collect();
    let mut book = Book {
        steps: vec![0; n],
        running: vec![false; n],
        final_step: vec![None; n],
        pruned: vec![None; n],
        hist: (0..n).map(|_| Vec::new()).collect(),
        decided: 0,
        specs: (0..n).map(|_| None).collect(),
        pruned_round: vec![0; n],
        scores: (0..n).map(|_| None).collect(),
        aborted: false,
        run_ahead,
    };
    for (i, st) in states.iter().enumerate() {
        if st.done() {
            book.record(i, Snap::of(st, 0));
        }
    }
    let book = Mutex::new(book);
    let wake = Condvar::new();
    let cells: Vec<Mutex<&mut sca::ScaState>> = states.iter_mut().map(Mutex::new).collect();
    let lock_book = || book.lock().unwrap_or_else(|e| e.into_inner());
    enum Task {
        /// Start, its step number, and how many starts are live.
        Step(usize, usize, usize),
        Score(usize, Trajectory),
        Spec(usize, Arc<Plain>),
    }
    std::thread::scope(|sc| {
        for _ in 0..threads.clamp(1, n.max(1)) {
            sc.spawn(|| loop {
                // A panic in this thread (outside the solver, which is guarded) would leave its
                // task running for ever and the other threads waiting: stop them instead.
                let _abort = OnPanic(|| {
                    lock_book().aborted = true;
                    wake.notify_all();
                });
                let task = {
                    let mut b = lock_book();
                    loop {
                        if b.finished() {
                            break None;
                        }
                        if let Some(i) = b.pick() {
                            b.running[i] = true;
                            let live = (0..n).filter(|&j| b.alive_at(j, b.steps[j] + 1)).count();
                            break Some(Task::Step(i, b.steps[i] + 1, live));
                        }
                        if let Some(i) = b.to_score() {
                            if let Some(t) = b.final_trajectory(i) {
                                b.scores[i] = Some(None);
                                break Some(Task::Score(i, t));
                            }
                        }
                        if let Some((i, pl)) = b.spare_spec() {
                            break Some(Task::Spec(i, pl));
                        }
                        b = wake.wait(b).unwrap_or_else(|e| e.into_inner());
                    }
                };
                match task {
                    None => {
                        wake.notify_all();
                        break;
                    }
                    Some(Task::Spec(i, pl)) => pl.run(p, &inits[i], &twins[i]),
                    Some(Task::Score(i, t)) => {
                        let scored = std::panic::catch_unwind(|| score::score(p, &t, None))
                            .unwrap_or_else(|_| {
                                Err(PlanError::Solver("the scoring LP panicked".into()))
                            });
                        lock_book().scores[i] = Some(Some(scored));
                        wake.notify_all();
                    }
                    Some(Task::Step(i, step, live)) => {
                        let mut st = cells[i].lock().unwrap_or_else(|e| e.into_inner());
                        let plain = (threads > 1 && live <= threads && st.will_extrapolate())
                            .then(|| st.plain_point())
                            .flatten()
                            .map(|at| {
                                stops[i].store(false, Ordering::Relaxed);
                                let pl = Arc::new(Plain::new(at, stops[i].clone()));
                                lock_book().specs[i] = Some((pl.clone(), false));
                                wake.notify_all();
                                pl
                            });
                        st.step_with(plain.as_deref().map(|s| s as &dyn sca::Speculation));
                        if let Some(pl) = &plain {
                            // Not taken: no thread may start it now; taken or running: let a
                            // cancelled twin solve stop before the next step resets the flag.
                            sca::Speculation::cancel(pl.as_ref());
                            pl.settle();
                        }
                        let snap = Snap::of(&st, step);
                        if st.done() {
                            // A finished start's solvers are not needed again (≈ 20 MB each
                            // at 3200 slots).
                            st.release_solver();
                            *twins[i].lock().unwrap_or_else(|e| e.into_inner()) = None;
                        }
                        drop(st);
                        let mut b = lock_book();
                        b.specs[i] = None;
                        b.running[i] = false;
                        if b.pruned[i].is_none() {
                            b.record(i, snap);
                        } else {
                            b.steps[i] = snap.step;
                        }
                        b.decide(prune);
                        drop(b);
                        wake.notify_all();
                    }
                }
            });
        }
    });
    drop(cells);
    let b = book.into_inner().unwrap_or_else(|e| e.into_inner());
    for (st, pr) in states.iter_mut().zip(&b.pruned) {
        if let Some((len, last_ipm)) = *pr {
            st.stop_at(len, last_ipm);
            st.release_solver();
        }
    }
    // Steps run by starts already pruned at an earlier round (dropped from their records).
    let wasted = (0..n)
        .filter(|&i| b.pruned[i].is_some())
        .map(|i| b.steps[i] - b.pruned_round[i])
        .sum();
    let scores = b.scores.into_iter().map(Option::flatten).collect();
    (
        b.pruned.iter().map(Option::is_some).collect(),
        scores,
        wasted,
    )
}

/// A start's speculative plain step for one round (see [`sca::Speculation`]).
struct Plain {
    /// x_k, where the plain step is linearised (metres).
    at: Vec<(f64, f64)>,
    state: Mutex<PlainState>,
    ready: Condvar,
    /// Stops the twin solver's solve when the extrapolation was kept.
    stop: Arc<AtomicBool>,
}

enum PlainState {
    /// Not started; the start may still need it.
    Idle,
    Running,
    Done(Result<sca::Solved, PlanError>),
    /// Not needed, or taken.
    Gone,
}

impl Plain {
    fn new(at: Vec<(f64, f64)>, stop: Arc<AtomicBool>) -> Plain {
        Plain {
            at,
            state: Mutex::new(PlainState::Idle),
            ready: Condvar::new(),
            stop,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, PlainState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Waits until no thread is solving it (a cancelled solve stops at its next iteration).
    fn settle(&self) {
        let mut s = self.lock();
        while matches!(*s, PlainState::Running) {
            s = self.ready.wait(s).unwrap_or_else(|e| e.into_inner());
        }
    }

    /// Runs the plain step on `twin` (built from `init`, as the start's own solver was) unless
    /// it was taken or is no longer needed.
    fn run<'a>(
        &self,
        p: &'a Problem,
        init: &[(f64, f64)],
        twin: &Mutex<Option<subproblem::Subproblem<'a>>>,
    ) {
        {
            let mut s = self.lock();
            if !matches!(*s, PlainState::Idle) {
                return;
            }
            *s = PlainState::Running;
        }
        let solve = || -> Result<sca::Solved, PlanError> {
            let mut guard = twin.lock().unwrap_or_else(|e| e.into_inner());
            if guard.is_none() {
                let mut sub = subproblem::Subproblem::new(p, init)?;
                sub.stop_when(self.stop.clone());
                *guard = Some(sub);
            }
            let sub = guard
                .as_mut()
                .ok_or_else(|| PlanError::Solver("no twin subproblem".into()))?;
            sub.relinearize(&self.at)?;
            sca::solve(sub)
        };
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(solve))
            .unwrap_or_else(|_| Err(PlanError::Solver("the solver panicked".into())));
        *self.lock() = PlainState::Done(r);
        self.ready.notify_all();
    }
}

impl sca::Speculation for Plain {
    fn cancel(&self) {
        let mut s = self.lock();
        match *s {
            PlainState::Idle => *s = PlainState::Gone,
            PlainState::Running => self.stop.store(true, Ordering::Relaxed),
            _ => {}
        }
    }

    fn take(&self) -> Option<Result<sca::Solved, PlanError>> {
        let mut s = self.lock();
        loop {
            match std::mem::replace(&mut *s, PlainState::Gone) {
                PlainState::Idle | PlainState::Gone => return None,
                PlainState::Done(r) => return Some(r),
                PlainState::Running => {
                    *s = PlainState::Running;
                    s = self.ready.wait(s).unwrap_or_else(|e| e.into_inner());
                }
            }
        }
    }
}

/// Names what is infeasible when every start failed as infeasible: the kinematics (an end state
/// out of reach) or the queue/delay constraints.
fn explain(p: &Problem, err: Option<PlanError>) -> PlanError {
    match err {
        Some(PlanError::Infeasible { status, .. }) => {
            let what = if p.end.is_some() && !kinematics_feasible(p) {
                "vehicle.end is out of reach from the start within the horizon under \
                 V_max/A_max"
                    .to_string()
            } else if p.q0 > 0.0 && p.lreq.is_some() {
                "buffer.initial_bits cannot be drained within buffer.delay_limit_slots".to_string()
            } else {
                "the trajectory constraints".to_string()
            };
            PlanError::Infeasible { status, what }
        }
        Some(e) => e,
        None => PlanError::Solver("no SCA start was run".into()),
    }
}

/// Whether the kinematic constraints alone (dynamics, limits, start/end) admit a trajectory:
/// one SCA subproblem with zero rates is that problem, so solve it with the queue unused.
fn kinematics_feasible(p: &Problem) -> bool {
    let mut q = p.clone();
    q.lreq = None;
    q.q0 = 0.0;
    q.lq = None;
    let pos = vec![(q.links.balance_point_m(), 0.0); q.n + 2];
    match subproblem::Subproblem::new(&q, &pos) {
        Ok(mut s) => !matches!(s.solve(), Err(PlanError::Infeasible { .. })),
        Err(_) => true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    /// Counts the plain steps a start took from its speculation.
    struct Counted<'a>(&'a Plain, &'a Cell<u32>);

    impl sca::Speculation for Counted<'_> {
        fn cancel(&self) {
            self.0.cancel()
        }
        fn take(&self) -> Option<Result<sca::Solved, PlanError>> {
            let r = self.0.take();
            if r.is_some() {
                self.1.set(self.1.get() + 1);
            }
            r
        }
    }

    /// The paper default over 60 s (a short problem for the scheduler's tests).
    fn short_paper_default() -> (Mission, Problem) {
        let mut m =
            Mission::from_toml_str(include_str!("../../missions/paper-default.toml")).unwrap();
        m.horizon.duration_s = 60.0;
        let p = Problem::new(&m, m.planner.scheme).unwrap();
        (m, p)
    }

    /// A run's record: each iteration's objective (bits) and interior-point iterations.
    fn record(s: &sca::ScaState) -> Vec<(u64, u32)> {
        s.iterations
            .iter()
            .map(|r| (r.objective_bps.to_bits(), r.ipm_iterations))
            .collect()
    }

    /// A start's converged and done flags and its record.
    type Record = (bool, bool, Vec<(u64, u32)>);

    /// The prunes decided round by round do not depend on the order the starts step in: two
    /// identical starts (the second pruned once it has run COINCIDE_AFTER iterations), stepped
    /// as far ahead as allowed with the pruned one first, give the records of the lock-step
    /// order (one thread, fewest steps first), and the pruned start did run on past its round.
    #[test]
    fn prunes_found_after_a_start_ran_ahead_give_the_lock_step_records() {
        let (_, p) = short_paper_default();
        let init = vec![(p.links.balance_point_m(), 0.0); p.n + 2];
        let run = |threads: usize, run_ahead: bool| {
            let mut states: Vec<sca::ScaState> = (0..2)
                .map(|_| sca::ScaState::new(&p, init.clone(), 60, 1e-7))
                .collect();
            let (pruned, scores, wasted) = run_starts_in(&p, &mut states, true, threads, run_ahead);
            // The kept start was scored as its run settled, the pruned one never.
            assert!(scores[0].as_ref().is_some_and(|s| s.is_ok()));
            assert!(scores[1].is_none());
            let records: Vec<Record> = states
                .iter()
                .map(|s| (s.converged(), s.done(), record(s)))
                .collect();
            (pruned, records, wasted)
        };
        let (pruned, lockstep, wasted) = run(1, false);
        assert_eq!(pruned, vec![false, true]);
        assert_eq!(lockstep[1].2.len(), COINCIDE_AFTER);
        assert!(lockstep[0].2.len() > COINCIDE_AFTER && lockstep[0].0);
        assert_eq!(wasted, 0);
        let (pruned_ahead, ahead, wasted) = run(1, true);
        assert_eq!(pruned_ahead, pruned);
        assert_eq!(ahead, lockstep);
        assert!(wasted >= 1, "the pruned start never ran past its round");
        let (pruned_two, two, _) = run(2, false);
        assert_eq!((pruned_two, two), (pruned, lockstep));
    }

    /// The scheduler's panic guard acts only while its thread unwinds.
    #[test]
    fn the_panic_guard_runs_only_on_a_panic() {
        let ran = std::sync::atomic::AtomicU32::new(0);
        {
            let _quiet = OnPanic(|| {
                ran.fetch_add(1, Ordering::Relaxed);
            });
        }
        assert_eq!(ran.load(Ordering::Relaxed), 0);
        let r = std::panic::catch_unwind(|| {
            let _g = OnPanic(|| {
                ran.fetch_add(1, Ordering::Relaxed);
            });
            panic!("a bug");
        });
        assert!(r.is_err());
        assert_eq!(ran.load(Ordering::Relaxed), 1);
    }

    /// A start stepped with its plain steps run speculatively on a twin solver (here always,
    /// and before the extrapolated solve) gives the same record and iterates to the bit as the
    /// start stepped alone, and the rejected extrapolations did take the twin's result.
    #[test]
    fn speculative_plain_steps_give_the_same_run_to_the_bit() {
        let (m, p) = short_paper_default();
        let (_, init) = starts(&p, &m).swap_remove(0);
        let mut alone = sca::ScaState::new(&p, init.clone(), 60, 1e-7);
        let mut paired = sca::ScaState::new(&p, init.clone(), 60, 1e-7);
        let twin = Mutex::new(None);
        let stop = Arc::new(AtomicBool::new(false));
        let taken = Cell::new(0);
        while !alone.done() || !paired.done() {
            alone.step();
            match paired
                .will_extrapolate()
                .then(|| paired.plain_point())
                .flatten()
            {
                Some(at) => {
                    stop.store(false, Ordering::Relaxed);
                    let plain = Plain::new(at, stop.clone());
                    plain.run(&p, &init, &twin);
                    paired.step_with(Some(&Counted(&plain, &taken)));
                }
                None => paired.step(),
            }
            assert_eq!(alone.iterations.len(), paired.iterations.len());
            assert_eq!(alone.trajectory(), paired.trajectory());
        }
        assert_eq!(record(&alone), record(&paired));
        assert!(alone.converged() && paired.converged());
        assert!(taken.get() >= 1, "no extrapolation was rejected");
    }
}
