//! The warm re-plan: the SCA from the previous plan's own trajectory, with a hover guard when
//! the link estimates have moved.

use super::multistart::{best_of, starts, Best};
use super::problem::Problem;
use super::score::Score;
use super::{build_plan, make_plan, records, warn_unconverged, PlanError, Record, Search};
use crate::config::{Mission, Scheme};
use crate::trajectory::Plan;
use std::time::Instant;

/// Re-plans warm: the SCA runs from the previous plan's own trajectory instead of the cold
/// multi-start set.
///
/// `mission` is the re-plan mission (start state = the measured state, `Q[0]`, the whole slots
/// left, the latest link estimates); `t_now_s` is the time of its slot 0 on `previous`'s clock.
/// The warm start is `previous` sampled at t_now + k·δt (held at its last state past its end),
/// shifted in its first [`WARM_BLEND_SLOTS`] slots by a linearly fading offset so that it starts
/// at the measured position. It is only a linearisation point: the subproblem imposes the start
/// state and V/A limits itself (with its elastic rate slacks), so the start need not be
/// kinematically feasible.
///
/// When the link estimates have moved since `previous` was planned (visibility by more than
/// [`GUARD_VISIBILITY_REL`] or the reference SNR by more than [`GUARD_SNR_DB`]), a hover at the
/// balance point runs beside the warm start (the dominated or coinciding run stopped
/// early) as a guard against a stale previous plan; when it scores better than the warm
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
    // The warm run (and its hover guard) take plain SCA steps: from a start already near a
    // fixed point the extrapolation's rejected trial steps are wasted solves. Measured with the
    // replan bench (one machine, 20 re-plans): with extrapolation the solve took 693 ms median,
    // plain 377 ms, at the same values (fog re-plans 95.40-95.42 % of the cold plan, drift
    // re-plans 97.95 %, both ways). The cold fallback below keeps the production search.
    let search = Search::production(mission);
    let warm_search = Search {
        extrapolate: false,
        ..search
    };
    let (traj, score, best) = match best_of(&p, set, warm_search) {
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
            coarse_factor: 1,
            starts: records(&best.all, Some(best.name), &[], &[]),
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
pub(super) fn links_moved(m: &Mission, previous: &Mission) -> bool {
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
