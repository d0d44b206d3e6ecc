//! The planner: SCA over Clarabel (paper Section III), baselines and exact scoring.
//!
//! [`make_plan`] is the entry point: it validates the mission, plans its scheme (P1 for
//! `delay-limited`, P2 for `delay-tolerant`, or a baseline), scores the result with the exact
//! LP ([`score`]) and returns a [`Plan`] whose every slot carries the exact link rates, the
//! planned transmit rates and the queue.

pub mod baselines;
pub mod problem;
pub mod sca;
pub mod score;
pub mod sweep;

use crate::config::{ConfigError, Mission, Scheme};
use crate::trajectory::{Plan, Slot, StartRecord, Summary};
use problem::{Problem, Trajectory};
use score::{Masks, Score};
use std::time::Instant;

/// Why planning failed.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The mission file failed validation.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A parameter is valid on its own but unusable for this plan.
    #[error("{field} = {value} cannot be planned: allowed {allowed}")]
    BadParameter {
        field: String,
        value: String,
        allowed: String,
    },
    /// The problem has no feasible point.
    #[error("infeasible ({status}): {what}")]
    Infeasible { status: String, what: String },
    /// The solver stopped without a usable solution.
    #[error("numerical failure in the {context}: solver status {status}")]
    Numerical { status: String, context: String },
    /// The solver rejected its data or settings (a bug in assembly, reported, not panicked).
    #[error("solver error: {0}")]
    Solver(String),
}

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
    /// Exact score of the start's final trajectory, bit/s (`None` if pruned or failed).
    pub exact_bps: Option<f64>,
    /// Dropped early as dominated by another start.
    pub pruned: bool,
    /// Stopped on the tolerance (not on the iteration limit, a failure or a prune).
    pub converged: bool,
}

/// How hard the planner searches: the production settings come from the mission's
/// `[planner]`; [`Search::reference`] is the exhaustive mode the sweep compares against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Search {
    /// SCA iterations per start at most.
    pub max_iterations: u32,
    /// Relative improvement of the SCA objective below which a start has converged.
    pub tolerance: f64,
    /// Stop a start whose iterate coincides with a better run's (see [`COINCIDE_M`]).
    pub prune: bool,
    /// Extrapolated linearisation points (see [`sca::ScaState`]); off: plain Algorithm 1.
    pub extrapolate: bool,
}

impl Search {
    /// The mission's own `planner.max_iterations` / `planner.tolerance`, with pruning.
    pub fn production(m: &Mission) -> Search {
        Search {
            max_iterations: m.planner.max_iterations,
            tolerance: m.planner.tolerance,
            prune: true,
            extrapolate: std::env::var_os("SKYRELAY_PLAIN_SCA").is_none(),
        }
    }

    /// Every start to convergence: no pruning, 1000 iterations, tolerance 1e-7.
    pub fn reference() -> Search {
        Search {
            max_iterations: 1000,
            tolerance: 1e-7,
            prune: false,
            extrapolate: true,
        }
    }
}

/// What [`make_plan_report`] measured besides the plan.
#[derive(Debug, Clone, Default)]
pub struct PlanReport {
    pub starts: Vec<StartReport>,
    /// Name of the start that was kept.
    pub best: Option<&'static str>,
}

/// Plans the mission's scheme and returns the plan with its exact score.
pub fn make_plan(mission: &Mission) -> Result<Plan, PlanError> {
    make_plan_report(mission).map(|(p, _)| p)
}

/// [`make_plan`] with the per-start SCA record (for benchmarks and diagnostics).
pub fn make_plan_report(mission: &Mission) -> Result<(Plan, PlanReport), PlanError> {
    make_plan_search(mission, Search::production(mission))
}

/// [`make_plan_report`] with explicit search settings (e.g. [`Search::reference`]).
pub fn make_plan_search(
    mission: &Mission,
    search: Search,
) -> Result<(Plan, PlanReport), PlanError> {
    let t0 = Instant::now();
    let scheme = mission.planner.scheme;
    let p = Problem::new(mission, scheme)?;
    let mut report = PlanReport::default();
    let mut converged = true;
    let (traj, score, convergence, iterations) = match scheme {
        Scheme::Static | Scheme::Ferry => {
            no_fixed_states(mission, scheme)?;
            if scheme == Scheme::Static {
                let x = mission
                    .planner
                    .static_x_m
                    .unwrap_or_else(|| p.links.balance_point_m());
                let t = baselines::static_hover(&p, x);
                let s = score::score(&p, &t, None)?;
                (t, s, Vec::new(), 0)
            } else {
                let f =
                    baselines::ferry(&p, mission.planner.ferry_d1_m, mission.planner.ferry_d2_m)?;
                let s = score::score(
                    &p,
                    &f.trajectory,
                    Some(Masks {
                        sr: &f.sr,
                        rd: &f.rd,
                    }),
                )?;
                (f.trajectory, s, Vec::new(), 0)
            }
        }
        Scheme::DelayLimited | Scheme::DelayTolerant => {
            let (t, s, rep) = best_of(&p, starts(&p, mission), search)?;
            let conv = rep.convergence.clone();
            let it = conv.len() as u32;
            // Converged only when every start that ran to its end stopped on the tolerance: a
            // start cut off at max_iterations while still climbing might have won.
            converged = rep.converged
                && rep
                    .all
                    .iter()
                    .all(|r| r.pruned || r.converged || r.exact_bps.is_none());
            report.best = Some(rep.name);
            report.starts = rep.all;
            (t, s, conv, it)
        }
    };
    let solve_ms = t0.elapsed().as_secs_f64() * 1e3;
    // The effective parameters: the baselines plan with an unlimited buffer and no delay limit.
    let mut effective = mission.clone();
    if matches!(scheme, Scheme::Static | Scheme::Ferry) {
        effective.buffer.size_bits = f64::INFINITY;
        effective.buffer.delay_limit_slots = None;
    }
    let plan = build_plan(
        &effective,
        &p,
        &traj,
        &score,
        Record {
            convergence,
            iterations,
            converged,
            starts: records(&report.starts, report.best),
        },
        solve_ms,
    );
    warn_unconverged(&plan);
    Ok((plan, report))
}

/// The per-start records of a plan's summary.
fn records(all: &[StartReport], best: Option<&'static str>) -> Vec<StartRecord> {
    all.iter()
        .map(|s| StartRecord {
            name: s.name.to_string(),
            iterations: s.convergence.len() as u32,
            exact_bps: s.exact_bps,
            pruned: s.pruned,
            converged: s.converged,
            best: Some(s.name) == best,
        })
        .collect()
}

/// Logs a warning when the kept start stopped before converging.
fn warn_unconverged(plan: &Plan) {
    let s = &plan.summary;
    if !s.converged {
        let c = &plan.convergence;
        let gain = match c.as_slice() {
            [.., a, b] if b.abs() > 0.0 => (b - a) / b.abs(),
            _ => f64::NAN,
        };
        tracing::warn!(
            "the plan did not converge: its SCA stopped after {} iterations (planner.max_iterations              = {}) still improving by {gain:.2e} per iteration (planner.tolerance = {:e})",
            s.iterations,
            plan.parameters.planner.max_iterations,
            plan.parameters.planner.tolerance
        );
    }
}

/// Re-plans warm: the SCA runs from the previous plan's own trajectory instead of the cold
/// multi-start set.
///
/// `mission` is the re-plan mission (start state = the measured state, Q[0], the whole slots
/// left, the latest link estimates); `t_now_s` is the time of its slot 0 on `previous`'s clock.
/// The warm start is `previous` sampled at t_now + k·δt (held at its last state past its end),
/// shifted in its first [`WARM_BLEND_SLOTS`] slots by a linearly fading offset so that it starts
/// at the measured position. It is only a linearisation point: the subproblem imposes the start
/// state and V/A limits itself (with its elastic rate slacks), so the start need not be
/// kinematically feasible.
///
/// When the link estimates have moved since `previous` was planned (visibility by more than
/// [`GUARD_VISIBILITY_REL`] or the reference SNR by more than [`GUARD_SNR_DB`]), a hover at the
/// balance point runs beside the warm start (lock-step, the dominated or coinciding run
/// stopped early) as a guard against a stale previous plan; when it scores better than the warm
/// run by more than [`GUARD_MARGIN`] (the previous plan is then no longer a good start) the rest
/// of the cold set runs and the best of it and the hover run is kept. A drift re-plan (links
/// unchanged) runs the warm start alone: the plan it starts from was the best for these links.
///
/// Falls back to the cold multi-start [`make_plan`] when the warm run fails. Only
/// delay-limited and delay-tolerant plans use a warm start; the baselines are planned as by
/// [`make_plan`].
pub fn make_plan_warm(mission: &Mission, previous: &Plan, t_now_s: f64) -> Result<Plan, PlanError> {
    let scheme = mission.planner.scheme;
    if !matches!(scheme, Scheme::DelayLimited | Scheme::DelayTolerant)
        || previous.slots.is_empty()
        || !t_now_s.is_finite()
    {
        return make_plan(mission);
    }
    let t0 = Instant::now();
    let p = Problem::new(mission, scheme)?;
    let mut set = vec![("warm", warm_start(&p, previous, t_now_s, mission))];
    let guard = links_moved(mission, &previous.parameters);
    if guard {
        set.push(("hover", vec![(p.links.balance_point_m(), 0.0); p.n + 2]));
    }
    let search = Search::production(mission);
    let (traj, score, best) = match best_of(&p, set, search) {
        Ok((t, s, b)) if b.name == "hover" && hover_beats_warm(&s, &b) => {
            // The previous plan is no longer a good start: the rest of the cold set, against
            // the hover run already in hand.
            tracing::info!("warm start scored below a hover start; re-planning cold");
            let rest: Vec<_> = starts(&p, mission)
                .into_iter()
                .filter(|s| s.0 != "hover")
                .collect();
            match best_of(&p, rest, search) {
                Ok(c) if c.1.avg_throughput_bps > s.avg_throughput_bps => c,
                _ => (t, s, b),
            }
        }
        Ok(r) => r,
        Err(e) => {
            tracing::info!("warm start failed ({e}); re-planning cold");
            return make_plan(mission);
        }
    };
    let solve_ms = t0.elapsed().as_secs_f64() * 1e3;
    let it = best.convergence.len() as u32;
    let plan = build_plan(
        mission,
        &p,
        &traj,
        &score,
        Record {
            convergence: best.convergence,
            iterations: it,
            converged: best.converged && best.all.iter().all(|r| r.pruned || r.converged),
            starts: records(&best.all, Some(best.name)),
        },
        solve_ms,
    );
    warn_unconverged(&plan);
    Ok(plan)
}

/// Slots over which the warm start blends from the measured position onto the previous plan.
pub const WARM_BLEND_SLOTS: usize = 10;

/// A relative change of the visibility beyond this since the previous plan adds the hover guard.
pub const GUARD_VISIBILITY_REL: f64 = 0.05;
/// A change of the reference SNR beyond this (dB) since the previous plan adds the hover guard.
pub const GUARD_SNR_DB: f64 = 0.5;
/// The hover guard re-plans cold only when it beats the warm run by more than this (relative):
/// a smaller lead means both runs reached the same optimum.
pub const GUARD_MARGIN: f64 = 1e-3;

/// Whether the link estimates of `m` differ from those `previous` was planned with by more than
/// the guard thresholds.
fn links_moved(m: &Mission, previous: &Mission) -> bool {
    let (v, v0) = (m.fso.visibility_km, previous.fso.visibility_km);
    (v - v0).abs() > GUARD_VISIBILITY_REL * v0
        || (m.rf.reference_snr_db - previous.rf.reference_snr_db).abs() > GUARD_SNR_DB
}

/// Whether the hover run (`s`, the best of the two) beat the warm run by more than
/// [`GUARD_MARGIN`]: against the warm run's exact score, or its last SCA objective (a lower
/// bound of it) when it was stopped early.
fn hover_beats_warm(s: &Score, b: &Best) -> bool {
    let warm = b.all.iter().find(|r| r.name == "warm");
    let warm_bps = warm.and_then(|r| r.exact_bps.or(r.convergence.last().copied()));
    warm_bps.is_none_or(|w| s.avg_throughput_bps > w * (1.0 + GUARD_MARGIN))
}

/// The warm start's positions (metres, slots 0..N+1): `previous` re-timed to the new slots,
/// offset to the measured start position with a linear fade over [`WARM_BLEND_SLOTS`] slots.
fn warm_start(p: &Problem, previous: &Plan, t_now_s: f64, m: &Mission) -> Vec<(f64, f64)> {
    let at = |k: usize| previous.sample(t_now_s + k as f64 * p.dt).pos;
    let first = at(0);
    let (dx, dy) = m
        .vehicle
        .start
        .as_ref()
        .map_or((0.0, 0.0), |s| (s.x_m - first[0], s.y_m - first[1]));
    (0..p.n + 2)
        .map(|k| {
            let w = 1.0 - (k as f64 / WARM_BLEND_SLOTS as f64).min(1.0);
            let q = at(k);
            let y = if p.planar { 0.0 } else { q[1] + w * dy };
            (q[0] + w * dx, y)
        })
        .collect()
}

fn no_fixed_states(m: &Mission, scheme: Scheme) -> Result<(), PlanError> {
    for (field, s) in [
        ("vehicle.start", &m.vehicle.start),
        ("vehicle.end", &m.vehicle.end),
    ] {
        if let Some(s) = s {
            return Err(PlanError::BadParameter {
                field: field.into(),
                value: format!("{{ x_m = {}, y_m = {} }}", s.x_m, s.y_m),
                allowed: format!(
                    "absent for the {scheme} baseline (it starts at its own hover point); \
                     use delay-limited or delay-tolerant to plan from a given state"
                ),
            });
        }
    }
    Ok(())
}

struct Best {
    name: &'static str,
    convergence: Vec<f64>,
    converged: bool,
    all: Vec<StartReport>,
}

/// The SCA record a plan carries.
struct Record {
    convergence: Vec<f64>,
    iterations: u32,
    converged: bool,
    starts: Vec<StartRecord>,
}

/// The SCA's initial trajectories (positions, metres): hover at the balance point, the
/// ferry-like sweep, oscillations about the balance point, and with a finite buffer or a delay
/// limit a full-length shuttle and ferry cycles at the buffer's period.
///
/// Ferry cycles (what wins on long horizons with a binding buffer): load over S until the
/// buffer is full, carry it to D, unload it, come back. The load time is the buffer's fill time
/// L_Q/R_FSO(0), capped by a delay limit at L_req slots (an average delay of L_req slots allows
/// about that much loading per cycle), and the unload time is that data over R_RF(L).
fn starts(p: &Problem, m: &Mission) -> Vec<(&'static str, Vec<(f64, f64)>)> {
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
const COINCIDE_AFTER: usize = 3;

/// Two iterates closer than this everywhere (metres) are taken to converge to the same point.
const COINCIDE_M: f64 = 10.0;

/// Largest horizontal distance between two trajectories over their common slots, metres.
fn max_deviation_m(a: &Trajectory, b: &Trajectory) -> f64 {
    (0..a.len().min(b.len()))
        .map(|k| (a.x[k] - b.x[k]).hypot(a.y[k] - b.y[k]))
        .fold(0.0, f64::max)
}

/// Runs the SCA from each of `starts` in lock-step (one thread per live start), prunes the
/// dominated ones, scores the survivors exactly and keeps the best.
fn best_of(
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
    while states.iter().any(|s| !s.done()) {
        // One thread per core, each stepping its share of the live starts in turn (more
        // threads than cores would only time-slice the cores and thrash their caches).
        let mut live_states: Vec<&mut sca::ScaState> =
            states.iter_mut().filter(|s| !s.done()).collect();
        let per = live_states.len().div_ceil(threads);
        std::thread::scope(|sc| {
            for chunk in live_states.chunks_mut(per.max(1)) {
                sc.spawn(move || chunk.iter_mut().for_each(|st| st.step()));
            }
        });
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
    for ((st, name), was_pruned) in states.into_iter().zip(names).zip(pruned) {
        let converged = st.converged();
        let run = match st.finish() {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!("SCA start {name} failed: {e}");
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
            exact_bps: None,
            pruned: was_pruned,
            converged,
        };
        if !was_pruned {
            match score::score(p, &run.trajectory, None) {
                Ok(sc) => {
                    rep.exact_bps = Some(sc.avg_throughput_bps);
                    if best
                        .as_ref()
                        .is_none_or(|b| sc.avg_throughput_bps > b.1.avg_throughput_bps)
                    {
                        best = Some((run.trajectory, sc, name, conv, converged));
                    }
                }
                Err(e) => note(e, &mut first_err),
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
            },
        )),
        None => Err(explain(p, first_err)),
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
    match sca::Subproblem::new(&q, &pos) {
        Ok(mut s) => !matches!(s.solve(), Err(PlanError::Infeasible { .. })),
        Err(_) => true,
    }
}

fn build_plan(
    m: &Mission,
    p: &Problem,
    t: &Trajectory,
    s: &Score,
    rec: Record,
    solve_ms: f64,
) -> Plan {
    let slots = (0..p.n + 2)
        .map(|k| Slot {
            n: k,
            t_s: k as f64 * p.dt,
            x_m: t.x[k],
            y_m: t.y[k],
            vx_mps: t.vx[k],
            vy_mps: t.vy[k],
            ax_mps2: t.ax[k],
            ay_mps2: t.ay[k],
            r_fso_bps: s.r_fso_bps[k],
            r_rf_bps: s.r_rf_bps[k],
            c_sr_bps: s.c_sr_bps[k],
            c_rd_bps: s.c_rd_bps[k],
            queue_bits: s.queue_bits[k],
        })
        .collect();
    Plan {
        parameters: m.clone(),
        summary: Summary {
            scheme: m.planner.scheme,
            avg_throughput_bps: s.avg_throughput_bps,
            avg_delay_slots: s.avg_delay_slots,
            iterations: rec.iterations,
            solve_ms,
            converged: rec.converged,
            starts: rec.starts,
        },
        convergence: rec.convergence,
        slots,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PlanarState;

    fn paper_default() -> Mission {
        Mission::from_toml_str(include_str!("../../missions/paper-default.toml"))
            .expect("bundled mission")
    }

    /// The re-plan mission at whole slot `k` of `plan`, built as `daemon::replan` builds it:
    /// measured state = the plan's slot-k state, Q[0] = its queue there, the whole slots left.
    fn replan_at(m: &Mission, plan: &Plan, k: usize) -> Mission {
        let s = &plan.slots[k];
        let mut r = m.clone();
        r.horizon.duration_s = m.horizon.duration_s - s.t_s;
        r.vehicle.start = Some(PlanarState {
            x_m: s.x_m,
            y_m: s.y_m,
            vx_mps: s.vx_mps,
            vy_mps: s.vy_mps,
        });
        r.buffer.initial_bits = s.queue_bits;
        r.validate().expect("valid re-plan mission");
        r
    }

    /// Checks a plan against its mission: V/A limits, dynamics, 0 ≤ Q ≤ L_Q, delay limit.
    pub(super) fn assert_valid(m: &Mission, p: &Plan) {
        let (vmax, amax) = (m.vehicle.v_max_mps, m.vehicle.a_max_mps2);
        for s in &p.slots {
            assert!(
                s.vx_mps.hypot(s.vy_mps) <= vmax * (1.0 + 1e-6),
                "slot {}",
                s.n
            );
            assert!(
                s.ax_mps2.hypot(s.ay_mps2) <= amax * (1.0 + 1e-6),
                "slot {}",
                s.n
            );
            assert!(s.queue_bits >= -1.0 && s.queue_bits <= m.buffer.size_bits * (1.0 + 1e-9));
        }
        assert!(p.dynamics_residual() < 1e-6, "{}", p.dynamics_residual());
        if let Some(l) = m.buffer.delay_limit_slots {
            assert!(p.summary.avg_delay_slots <= l * (1.0 + 1e-6));
        }
        assert!(p.summary.avg_throughput_bps > 0.0);
    }

    /// Two runs from the same start coincide from their first iterate: the later one stops
    /// after COINCIDE_AFTER iterations and the earlier one reaches exactly what it reaches alone.
    #[test]
    fn coinciding_starts_stop_early() {
        let mut m = paper_default();
        m.horizon.duration_s = 60.0;
        let p = Problem::new(&m, Scheme::DelayLimited).unwrap();
        let init = vec![(p.links.balance_point_m(), 0.0); p.n + 2];
        let s = Search::production(&m);
        let (_, alone, a) = best_of(&p, vec![("a", init.clone())], s).unwrap();
        let (_, both, b) = best_of(&p, vec![("a", init.clone()), ("b", init)], s).unwrap();
        assert_eq!(b.name, "a");
        assert_eq!(both.avg_throughput_bps, alone.avg_throughput_bps);
        assert_eq!(b.convergence, a.convergence);
        let second = &b.all[1];
        assert!(second.pruned && second.exact_bps.is_none());
        assert!(
            a.convergence.len() > COINCIDE_AFTER,
            "{}",
            a.convergence.len()
        );
        assert_eq!(second.convergence.len(), COINCIDE_AFTER);
    }

    #[test]
    fn hover_guard_only_when_links_moved() {
        let m = paper_default();
        let mut r = m.clone();
        assert!(!links_moved(&r, &m));
        r.fso.visibility_km = m.fso.visibility_km * (1.0 + 0.5 * GUARD_VISIBILITY_REL);
        r.rf.reference_snr_db += 0.5 * GUARD_SNR_DB;
        assert!(
            !links_moved(&r, &m),
            "small estimate noise is not a link change"
        );
        r.fso.visibility_km = m.fso.visibility_km * (1.0 - 2.0 * GUARD_VISIBILITY_REL);
        assert!(links_moved(&r, &m));
        let mut r = m.clone();
        r.rf.reference_snr_db -= 2.0 * GUARD_SNR_DB;
        assert!(links_moved(&r, &m));
    }

    /// A warm re-plan after the fog clears (0.8 → 2 km, the hover guard runs) at t = 20 s is
    /// valid and within 1 % of the cold multi-start plan.
    #[test]
    fn warm_replan_after_a_link_change_matches_cold() {
        let m = paper_default();
        let base = make_plan(&m).expect("paper default plan");
        let mut r = replan_at(&m, &base, 20);
        r.fso.visibility_km = 2.0;
        assert!(links_moved(&r, &base.parameters));
        let cold = make_plan(&r).expect("cold re-plan");
        let warm = make_plan_warm(&r, &base, 20.0).expect("warm re-plan");
        println!(
            "fog clears at t = 20 s: cold {} it {:.4e} bit/s; warm {} it {:.4e} bit/s",
            cold.summary.iterations,
            cold.summary.avg_throughput_bps,
            warm.summary.iterations,
            warm.summary.avg_throughput_bps
        );
        assert_valid(&r, &warm);
        assert!(
            warm.summary.avg_throughput_bps >= 0.99 * cold.summary.avg_throughput_bps,
            "warm {} < 0.99 x cold {}",
            warm.summary.avg_throughput_bps,
            cold.summary.avg_throughput_bps
        );
    }

    /// A delay-limited re-plan at t = 20 s that carries the relay's queue over (≈ 0.9 Gbit
    /// mid-sweep) is planned, meets the delay limit and delivers.
    #[test]
    fn replan_with_initial_queue_is_feasible() {
        let m = paper_default();
        let base = make_plan(&m).expect("paper default plan");
        let r = replan_at(&m, &base, 20);
        assert!(r.buffer.initial_bits > 1e8, "{}", r.buffer.initial_bits);
        let p = make_plan(&r).expect("re-plan with queue");
        assert_valid(&r, &p);
        let s = r.vehicle.start.unwrap();
        assert_eq!((p.slots[0].x_m, p.slots[0].vx_mps), (s.x_m, s.vx_mps));
        assert!((p.slots[0].queue_bits - r.buffer.initial_bits).abs() < 1.0);
    }

    /// The warm re-plan at t = 20 s (queue carried over, and a measured state off the plan)
    /// is valid and within 1 % of the cold multi-start plan's exact throughput.
    #[test]
    fn warm_replan_matches_cold() {
        let m = paper_default();
        let base = make_plan(&m).expect("paper default plan");
        for (label, off) in [("on plan", 0.0), ("30 m off", 30.0)] {
            let mut r = replan_at(&m, &base, 20);
            if let Some(s) = r.vehicle.start.as_mut() {
                s.x_m += off;
                s.y_m += off;
            }
            let t = Instant::now();
            let cold = make_plan(&r).expect("cold re-plan");
            let cold_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let warm = make_plan_warm(&r, &base, 20.0).expect("warm re-plan");
            let warm_ms = t.elapsed().as_secs_f64() * 1e3;
            println!(
                "t = 20 s re-plan ({label}): cold {cold_ms:.0} ms {} it {:.4e} bit/s; \
                 warm {warm_ms:.0} ms {} it {:.4e} bit/s",
                cold.summary.iterations,
                cold.summary.avg_throughput_bps,
                warm.summary.iterations,
                warm.summary.avg_throughput_bps
            );
            assert_valid(&r, &warm);
            let s = r.vehicle.start.unwrap();
            assert_eq!((warm.slots[0].x_m, warm.slots[0].y_m), (s.x_m, s.y_m));
            assert_eq!(warm.slots.len(), r.slots() + 2);
            assert!(
                warm.summary.avg_throughput_bps >= 0.99 * cold.summary.avg_throughput_bps,
                "{label}: warm {} < 0.99 x cold {}",
                warm.summary.avg_throughput_bps,
                cold.summary.avg_throughput_bps
            );
        }
    }
}
