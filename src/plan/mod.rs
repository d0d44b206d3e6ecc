//! The planner: SCA over Clarabel (paper Section III), baselines and exact scoring.
//!
//! [`make_plan`] is the entry point: it validates the mission, plans its scheme (P1 for
//! `delay-limited`, P2 for `delay-tolerant`, or a baseline), scores the result with the exact
//! LP ([`score`]) and returns a [`Plan`] whose every slot carries the exact link rates, the
//! planned transmit rates and the queue.

pub(crate) mod baselines;
mod coarse;
mod multistart;
pub mod problem;
pub mod sca;
pub mod score;
pub(crate) mod subproblem;
pub mod sweep;
mod warm;

pub use multistart::StartReport;
pub use warm::{
    make_plan_warm, GUARD_MARGIN, GUARD_SNR_DB, GUARD_VISIBILITY_REL, WARM_BLEND_SLOTS,
};

use crate::config::{ConfigError, Mission, Scheme};
use crate::trajectory::{Plan, Slot, StartRecord, Summary};
use multistart::{best_of, starts};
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

/// How hard the planner searches: the production settings come from the mission's
/// `[planner]`; [`Search::reference`] is the exhaustive mode the sweep compares against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Search {
    /// SCA iterations per start at most.
    pub max_iterations: u32,
    /// Relative improvement of the SCA objective below which a start has converged.
    pub tolerance: f64,
    /// Stop a start whose iterate coincides with a better run's (within 10 m of it everywhere).
    pub(crate) prune: bool,
    /// Extrapolated linearisation points (see [`sca::ScaState`]); off: plain Algorithm 1.
    pub(crate) extrapolate: bool,
    /// Long horizons start from a coarse-slot SCA's survivors (see [`coarse`]).
    pub(crate) coarse: bool,
}

impl Search {
    /// The mission's own `planner.max_iterations` / `planner.tolerance`, with pruning.
    pub fn production(m: &Mission) -> Search {
        Search {
            max_iterations: m.planner.max_iterations,
            tolerance: m.planner.tolerance,
            prune: true,
            extrapolate: std::env::var_os("SKYRELAY_PLAIN_SCA").is_none(),
            coarse: std::env::var_os("SKYRELAY_NO_COARSE").is_none(),
        }
    }

    /// Every start to convergence: no pruning, 1000 iterations, tolerance 1e-7.
    pub fn reference() -> Search {
        Search {
            max_iterations: 1000,
            tolerance: 1e-7,
            prune: false,
            extrapolate: true,
            coarse: false,
        }
    }
}

/// What [`make_plan_report`] measured besides the plan.
#[derive(Debug, Clone, Default)]
pub struct PlanReport {
    pub starts: Vec<StartReport>,
    /// Name of the start that was kept.
    pub best: Option<&'static str>,
    /// The coarse stage's starts (empty when planned directly), with its slot factor; on long
    /// horizons also those of the cascade's intermediate levels (each with its `slots`).
    pub coarse: Vec<StartReport>,
    pub coarse_factor: u32,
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
pub(crate) fn make_plan_search(
    mission: &Mission,
    search: Search,
) -> Result<(Plan, PlanReport), PlanError> {
    let t0 = Instant::now();
    let scheme = mission.planner.scheme;
    let p = Problem::new(mission, scheme)?;
    let mut report = PlanReport::default();
    let mut converged = true;
    let mut coarse_factor = 1;
    let mut coarse_its: Vec<(&'static str, u32)> = Vec::new();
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
            let levels = coarse::levels(mission);
            let initial = match levels.first().filter(|_| search.coarse) {
                Some(&f) => match coarse::coarse_starts(mission, &p, &levels, search) {
                    Ok(c) => {
                        coarse_factor = c.factor as u32;
                        coarse_its = c.iterations;
                        report.coarse = c.reports;
                        report.coarse_factor = coarse_factor;
                        c.starts
                    }
                    Err(e) => {
                        tracing::warn!("coarse stage (slot ×{f}) failed ({e}); planning directly");
                        starts(&p, mission)
                    }
                },
                None => starts(&p, mission),
            };
            let (t, s, rep) = best_of(&p, initial, search)?;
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
            coarse_factor,
            starts: records(&report.starts, report.best, &coarse_its, &report.coarse),
        },
        solve_ms,
    );
    warn_unconverged(&plan);
    Ok((plan, report))
}

/// The per-start records of a plan's summary.
///
/// `coarse` lists the coarse stage's starts and their iterations: a start pruned there has a
/// record with 0 fine iterations; one that failed there (`coarse_reports`) carries its error.
pub(super) fn records(
    all: &[StartReport],
    best: Option<&'static str>,
    coarse: &[(&'static str, u32)],
    coarse_reports: &[StartReport],
) -> Vec<StartRecord> {
    let coarse_of = |name: &str| coarse.iter().find(|c| c.0 == name).map_or(0, |c| c.1);
    let mut out: Vec<StartRecord> = all
        .iter()
        .map(|s| StartRecord {
            name: s.name.to_string(),
            iterations: s.convergence.len() as u32,
            coarse_iterations: coarse_of(s.name),
            exact_bps: s.exact_bps,
            pruned: s.pruned,
            converged: s.converged,
            best: Some(s.name) == best,
            error: s.error.clone(),
        })
        .collect();
    // Starts that ended in the coarse stage (pruned there, or failed) never reached the fine
    // SCA: their records say so.
    for &(name, its) in coarse {
        if !all.iter().any(|s| s.name == name) {
            let error = coarse_reports
                .iter()
                .filter(|r| r.name == name)
                .find_map(|r| r.error.clone());
            out.push(StartRecord {
                name: name.to_string(),
                iterations: 0,
                coarse_iterations: its,
                exact_bps: None,
                pruned: error.is_none(),
                converged: false,
                best: false,
                error,
            });
        }
    }
    out
}

/// Logs a warning when the kept start stopped before converging.
pub(super) fn warn_unconverged(plan: &Plan) {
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

/// The SCA record a plan carries.
pub(super) struct Record {
    pub(super) convergence: Vec<f64>,
    pub(super) iterations: u32,
    pub(super) converged: bool,
    pub(super) coarse_factor: u32,
    pub(super) starts: Vec<StartRecord>,
}

pub(super) fn build_plan(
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
            coarse_factor: rec.coarse_factor,
            starts: rec.starts,
        },
        convergence: rec.convergence,
        slots,
    }
}

#[cfg(test)]
mod tests;
