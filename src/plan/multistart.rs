//! The multi-start SCA: the initial trajectories, their lock-step runs with pruning of
//! coinciding starts, exact scoring of the survivors, and the best of them.

use super::problem::{Problem, Trajectory};
use super::score::{self, Score};
use super::{baselines, sca, subproblem, PlanError, Search};
use crate::config::Mission;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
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
/// converging to the same fixed point. The starts advance in lock-step, so this is
/// deterministic.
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

/// Runs the SCA from each of `starts` in lock-step (one thread per live start), prunes the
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
    let prune = search.prune;
    let mut pruned = vec![false; states.len()];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    // Each start's second solver for the speculative plain step (built from the same start on
    // first use) and its stop flag.
    let inits: Vec<Vec<(f64, f64)>> = states.iter().map(|s| s.init().to_vec()).collect();
    let twins: Vec<Mutex<Option<subproblem::Subproblem>>> =
        states.iter().map(|_| Mutex::new(None)).collect();
    let stops: Vec<Arc<AtomicBool>> = states.iter().map(|_| Arc::default()).collect();
    while states.iter().any(|s| !s.done()) {
        // One thread per core (more threads than cores would only time-slice the cores and
        // thrash their caches), each taking the next live start not yet stepped this round: a
        // start's step costs one or two solves (a rejected extrapolation), so a fixed share per
        // thread left one core idle while the other finished its share. Each start steps
        // exactly once per round on its own solver, so the result does not depend on which
        // thread stepped it. A thread left without a start to step runs the plain step of a
        // start whose extrapolated solve is still running (`Plain`), which that start takes
        // if its extrapolation is rejected: on the paper default P1 a fifth of the time was
        // spent in rounds with one live start and one idle core.
        // Only a round with no more live starts than threads speculates: with more, a core is
        // spare only at the round's tail, and speculating there too saved no time (3200 slots:
        // 41.3 / 41.5 s, paper default P1 320 / 325 ms median, seeds 38, 40, 24, 11, 1 within
        // ±5 % either way) for up to one more solver per start (peak 231–254 MB instead of
        // 182 MB at 3200 slots).
        let speculate = threads > 1 && states.iter().filter(|s| !s.done()).count() <= threads;
        let live: Vec<(Mutex<&mut sca::ScaState>, Option<Plain>, usize)> = states
            .iter_mut()
            .enumerate()
            .filter(|(_, s)| !s.done())
            .map(|(i, s)| {
                let plain = (speculate && s.will_extrapolate())
                    .then(|| s.plain_point())
                    .flatten()
                    .map(|at| {
                        stops[i].store(false, Ordering::Relaxed);
                        Plain::new(at, stops[i].clone())
                    });
                (Mutex::new(s), plain, i)
            })
            .collect();
        let next = AtomicUsize::new(0);
        let spare = live.iter().filter(|l| l.1.is_some()).count();
        std::thread::scope(|sc| {
            for _ in 0..threads.min(live.len() + spare) {
                sc.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some((st, plain, _)) = live.get(i) else {
                            break;
                        };
                        let spec = plain.as_ref().map(|s| s as &dyn sca::Speculation);
                        st.lock().unwrap_or_else(|e| e.into_inner()).step_with(spec);
                    }
                    for (_, plain, i) in &live {
                        if let Some(pl) = plain {
                            pl.run(p, &inits[*i], &twins[*i]);
                        }
                    }
                });
            }
        });
        drop(live);
        // A finished start's solvers are not needed again (≈ 20 MB each at 3200 slots).
        for (st, twin) in states.iter_mut().zip(&twins) {
            if st.done() {
                st.release_solver();
                *twin.lock().unwrap_or_else(|e| e.into_inner()) = None;
            }
        }
        // Two starts whose iterates have come within COINCIDE_M of each other everywhere are
        // converging to the same fixed point: the one behind in objective (the later one on a
        // tie) stops, once it has run COINCIDE_AFTER iterations. Its partner is either converged
        // or still running, so one run always carries on to the common point.
        let snapshot: Vec<Option<(f64, Trajectory)>> = states
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let keep = s.converged() || !s.done();
                (keep && !pruned[i])
                    .then(|| Some((s.objective()?, s.trajectory()?.clone())))
                    .flatten()
            })
            .collect();
        let mut stopped = vec![false; states.len()];
        for i in 0..states.len() {
            let st = &states[i];
            if !prune || st.done() || st.iterations.len() < COINCIDE_AFTER {
                continue;
            }
            let Some((obj, t)) = &snapshot[i] else {
                continue;
            };
            let ahead = |j: usize| {
                snapshot[j].as_ref().is_some_and(|(o, f)| {
                    j != i
                        && !stopped[j]
                        && (*o > *obj || (*o == *obj && j < i))
                        && max_deviation_m(t, f) < COINCIDE_M
                })
            };
            if (0..states.len()).any(ahead) {
                stopped[i] = true;
            }
        }
        for (i, st) in states.iter_mut().enumerate() {
            if stopped[i] {
                st.stop();
                pruned[i] = true;
            }
        }
    }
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
    // Every start's run, then the exact scores of those that ran to their end, scored in
    // parallel (one LP each, as costly as one or two SCA iterations: 5 of them were 5–8 % of a
    // plan's time when scored one after another) and read back in start order.
    let runs: Vec<(&'static str, bool, bool, Result<sca::ScaRun, PlanError>)> = states
        .into_iter()
        .zip(names)
        .zip(pruned)
        .map(|((st, name), was_pruned)| (name, was_pruned, st.converged(), st.finish()))
        .collect();
    let to_score: Vec<&Trajectory> = runs
        .iter()
        .filter(|r| !r.1)
        .filter_map(|r| r.3.as_ref().ok().map(|run| &run.trajectory))
        .collect();
    let mut scores = parallel_map(&to_score, threads, |t| score::score(p, t, None)).into_iter();
    for (name, was_pruned, converged, run) in runs {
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
            let scored = scores
                .next()
                .flatten()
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

/// `f` of every item, on at most `threads` threads, each taking the next item not yet taken;
/// the results in the items' order (`None` for an item whose call did not return).
fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<Option<R>> {
    let slots: Vec<Mutex<Option<R>>> = items.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    std::thread::scope(|sc| {
        for _ in 0..threads.clamp(1, items.len().max(1)) {
            sc.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                let r = f(item);
                *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            });
        }
    });
    slots
        .into_iter()
        .map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()))
        .collect()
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

    /// A start stepped with its plain steps run speculatively on a twin solver (here always,
    /// and before the extrapolated solve) gives the same record and iterates to the bit as the
    /// start stepped alone, and the rejected extrapolations did take the twin's result.
    #[test]
    fn speculative_plain_steps_give_the_same_run_to_the_bit() {
        let mut m =
            Mission::from_toml_str(include_str!("../../missions/paper-default.toml")).unwrap();
        m.horizon.duration_s = 60.0;
        let p = Problem::new(&m, m.planner.scheme).unwrap();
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
        let record = |s: &sca::ScaState| -> Vec<(u64, u32)> {
            s.iterations
                .iter()
                .map(|r| (r.objective_bps.to_bits(), r.ipm_iterations))
                .collect()
        };
        assert_eq!(record(&alone), record(&paired));
        assert!(alone.converged() && paired.converged());
        assert!(taken.get() >= 1, "no extrapolation was rejected");
    }
}
