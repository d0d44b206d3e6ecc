//! Coarse-to-fine starts for every horizon of 100 slots or more: the SCA runs first on the same
//! mission at a coarser slot (f·δt, the same horizon, buffer and average-delay limit in seconds),
//! where an iteration costs about 1/f as much; every coarse start that survives (converged, not
//! coinciding with a better one) is resampled to the mission's own slots and becomes a start
//! of the fine SCA, which then only has to refine it.
//!
//! The coarse problem is the paper's (P1)/(P2) with δt' = f·δt: the double integrator is exact
//! at any slot length, so V_max/A_max carry over; the delay limit L_req slots becomes L_req/f
//! coarse slots (the same seconds), or, below [`LOOSEN_BELOW_SLOTS`] coarse slots on a mission
//! without a pre-stage, (L_req − 1)/f + 1 ([`coarse_delay_slots`]). What it cannot represent
//! is a delay limit shorter than two coarse slots (data wait at least one slot), so the factor
//! is capped there. When that cap
//! binds (the paper default P1: L_req = 5 allows ×2, not ×4), a pre-stage runs first at the
//! uncapped factor limited to ⌊L_req / 1.5⌋ (≥ 1.5 coarse slots of delay, [`PRE_DELAY_SLOTS`]):
//! its optimum is only a start,
//! refined at the capped factor (or at δt when the cap leaves no coarse stage), so the
//! coarse model's distortion of a delay of 1–2 coarse slots does not reach the plan.
//!
//! Long horizons cascade: between the coarse stage and the mission's own slots the survivors are
//! refined at the intermediate factors f/2, f/4, … ≥ 2 whose problems still have at least
//! [`CASCADE_SLOTS`] slots (e.g. N = 1022: ×5 → ×2 → ×1; N = 3200: ×16 → ×8 → ×4 → ×2 → ×1).
//! The SCA creeps (1e-5–5e-4 per iteration) at every level toward the optimum of that level's
//! resolution; each intermediate level moves most of that creep to half the cost.

use super::multistart::{best_of, starts};
use super::problem::{Problem, Trajectory};
use super::{PlanError, Search};
use crate::config::Mission;

/// Long horizons: at most this many coarse slots (a coarse SCA iteration then costs about what
/// an iteration of the paper default, N = 200, costs).
const COARSE_SLOTS: usize = 200;

/// Short horizons: a coarse problem of at least this many slots, with a factor of at most
/// [`SHORT_FACTOR`]. The SCA needs about as many iterations at any slot count (the paper default
/// P2, all starts: 99 at N = 200, 77 at N = 50), so its creeping part runs where an iteration is
/// cheap and the mission's own slots only refine (7–25 iterations there on the paper default).
const SHORT_SLOTS: usize = 50;
const SHORT_FACTOR: usize = 4;

/// An intermediate level of the cascade has at least this many slots (below, the mission's own
/// slots are cheap enough: on the sweep's missions of 400–800 slots a ×2 level saved −18 % to
/// +13 % of the work, on those of 800–1550 slots 14–43 %).
const CASCADE_SLOTS: usize = 400;

/// The pre-stage keeps at least this many coarse slots of delay limit. At 1 (until session 12)
/// seed 25 of the sweep (L_req 3.51, ×3: 1.17 coarse slots) reached 0.99494 of its reference:
/// a delay limit barely above one slot makes the pre-stage's optimum forward each slot's data
/// in that slot, a different basin than the mission's. At 1.5 (×2: 1.75 slots) it reaches
/// 1.00000; over the 62 sweep missions only seeds 25 and 22 change (22: −0.04 %, 1.00000 of its
/// reference), the work +2.4 %, the paper default P1's pre-stage ×4 → ×3 (work 1210 → 1258,
/// the same value).
const PRE_DELAY_SLOTS: f64 = 1.5;

/// A level whose delay limit is fewer coarse slots than this gets the looser limit of
/// [`coarse_delay_slots`] (when its mission has no pre-stage). A coarse level holds every rate
/// for f slots, so it cannot shape the queue within a few seconds the way the mission's slots
/// can, and with a delay limit of only a few coarse slots that restriction binds hardest: sweep
/// seed 113 (P1, N = 543, L_req 8.51, ×4: 2.13 coarse slots) led every start to optima
/// 1.1–2.6 % below the shuttle run on the mission's own slots and planned at 0.98923 of its
/// reference. Keeping the mission's delay beyond one slot, (8.51 − 1)/4 + 1 = 2.88 coarse slots,
/// it plans at 1.00041 (session 13). Loosening at every level instead moved seed 105 (L_req 44.5,
/// 11.1 coarse slots) to 0.97003; below 3 or 4 slots all 62 sweep missions stay ≥ 0.9994 of
/// their references (4: work −3.3 %; 6: −0.4 %). A mission with a pre-stage keeps l/f: on the
/// paper default P1 loosening its ×3 and ×2 levels gave the same value at +49 % work.
const LOOSEN_BELOW_SLOTS: f64 = 4.0;

/// max(⌊N/200⌋, min(⌊N/50⌋, 4)): the coarse factor before any delay cap.
fn uncapped_factor(n: usize) -> usize {
    (n / COARSE_SLOTS).max((n / SHORT_SLOTS).min(SHORT_FACTOR))
}

/// The coarsening factor for `m`: max(⌊N/200⌋, min(⌊N/50⌋, 4)), capped so that a delay limit
/// keeps at least two coarse slots; `None` below a factor of 2 (N < 100 is planned directly).
pub(super) fn factor(m: &Mission) -> Option<usize> {
    let mut f = uncapped_factor(m.slots());
    if m.planner.scheme == crate::config::Scheme::DelayLimited {
        if let Some(l) = m.buffer.delay_limit_slots {
            f = f.min((l / 2.0).floor().max(0.0) as usize);
        }
    }
    (f >= 2).then_some(f)
}

/// The pre-stage's factor when a delay limit caps [`factor`] (see the module doc): the uncapped
/// factor, limited to ⌊L_req / 1.5⌋ so that the delay limit keeps at least 1.5 coarse slots; `None`
/// when the cap does not bind or leaves less than ×2.
pub(super) fn pre_factor(m: &Mission) -> Option<usize> {
    if m.planner.scheme != crate::config::Scheme::DelayLimited {
        return None;
    }
    let l = m.buffer.delay_limit_slots?;
    let pre = uncapped_factor(m.slots()).min((l / PRE_DELAY_SLOTS).floor().max(0.0) as usize);
    (pre >= 2 && pre > factor(m).unwrap_or(1)).then_some(pre)
}

/// Every level of the coarse stage, coarsest first: the pre-stage (if any), the factor and the
/// cascade's intermediate factors; empty when the mission is planned directly.
pub(super) fn levels(m: &Mission) -> Vec<usize> {
    let mut out: Vec<usize> = pre_factor(m).into_iter().collect();
    if let Some(f) = factor(m) {
        out.push(f);
        out.extend(cascade(m.slots(), f));
    }
    out
}

/// The cascade's intermediate factors after the coarse factor `f` for a mission of `n` slots:
/// f/2, f/4, … (integer halving) while ≥ 2 and n/factor ≥ [`CASCADE_SLOTS`], coarsest first.
pub(super) fn cascade(n: usize, f: usize) -> Vec<usize> {
    std::iter::successors(Some(f / 2), |g| Some(g / 2))
        .take_while(|&g| g >= 2 && n / g >= CASCADE_SLOTS)
        .collect()
}

/// The delay limit of a level at slot factor `f`, in its coarse slots, for a mission's limit of
/// `l` slots: the same seconds, l/f; where that is fewer than [`LOOSEN_BELOW_SLOTS`] coarse
/// slots and `loosen` (the mission has no pre-stage), the mission's delay beyond one slot in
/// the same seconds, (l − 1)/f + 1 (see [`LOOSEN_BELOW_SLOTS`]).
fn coarse_delay_slots(l: f64, f: usize, loosen: bool) -> f64 {
    let f = f as f64;
    if loosen && l / f < LOOSEN_BELOW_SLOTS {
        (l - 1.0) / f + 1.0
    } else {
        l / f
    }
}

/// `m` at slot f·δt over (about) the same horizon, its delay limit in the same seconds (or a
/// little looser, [`coarse_delay_slots`]).
pub(super) fn coarse_mission(m: &Mission, f: usize) -> Mission {
    let mut c = m.clone();
    let fine_n = m.slots() as f64;
    c.horizon.slot_s = m.horizon.slot_s * f as f64;
    c.horizon.duration_s = (fine_n / f as f64).round().max(3.0) * c.horizon.slot_s;
    let loosen = pre_factor(m).is_none();
    if let Some(l) = c.buffer.delay_limit_slots.as_mut() {
        *l = coarse_delay_slots(*l, f, loosen);
    }
    c
}

/// Positions (metres) of `t` (slots `dt_c` apart, constant acceleration within a slot) at the
/// times k·dt, k = 0..len; past its last slot it holds there.
pub(super) fn resample(t: &Trajectory, dt_c: f64, dt: f64, len: usize) -> Vec<(f64, f64)> {
    let last = t.len() - 1;
    (0..len)
        .map(|k| {
            let time = k as f64 * dt;
            let kc = ((time / dt_c).floor() as usize).min(last);
            if kc == last {
                return (t.x[last], t.y[last]);
            }
            let tau = time - kc as f64 * dt_c;
            let at =
                |p: &[f64], v: &[f64], a: &[f64]| p[kc] + v[kc] * tau + 0.5 * a[kc] * tau * tau;
            (at(&t.x, &t.vx, &t.ax), at(&t.y, &t.vy, &t.ay))
        })
        .collect()
}

/// What the coarse stage hands the fine SCA: its surviving starts resampled to the fine slots,
/// and the coarse SCA iterations each start ran.
pub(super) struct CoarseStarts {
    pub(super) starts: Vec<(&'static str, Vec<(f64, f64)>)>,
    pub(super) iterations: Vec<(&'static str, u32)>,
    pub(super) factor: usize,
    /// Every coarse start's record.
    pub(super) reports: Vec<super::StartReport>,
}

/// Runs the multi-start SCA on the coarse mission at `levels[0]`, refines its survivors through
/// the further `levels` (see [`levels`]) and resamples the last level's survivors for `p`.
pub(super) fn coarse_starts(
    m: &Mission,
    p: &Problem,
    levels: &[usize],
    search: Search,
) -> Result<CoarseStarts, PlanError> {
    let f = *levels
        .first()
        .ok_or_else(|| PlanError::Solver("no coarse level".into()))?;
    let cm = coarse_mission(m, f);
    let cp = Problem::new(&cm, cm.planner.scheme)?;
    let (_, _, best) = best_of(&cp, starts(&cp, &cm), search)?;
    let mut iterations: Vec<(&'static str, u32)> = best
        .all
        .iter()
        .map(|r| (r.name, r.convergence.len() as u32))
        .collect();
    let (mut finals, mut reports, mut dt_c) = (best.finals, best.all, cp.dt);
    for &g in &levels[1..] {
        let gm = coarse_mission(m, g);
        let Ok(gp) = Problem::new(&gm, gm.planner.scheme) else {
            break;
        };
        let init = finals
            .iter()
            .map(|(name, t)| (*name, resample(t, dt_c, gp.dt, gp.n + 2)))
            .collect();
        // A level that fails hands on the previous level's survivors.
        let level = match best_of(&gp, init, search) {
            Ok((_, _, level)) => level,
            Err(e) => {
                tracing::warn!(
                    "cascade level (slot ×{g}) failed ({e}); refining the previous level"
                );
                break;
            }
        };
        for r in &level.all {
            if let Some(e) = iterations.iter_mut().find(|e| e.0 == r.name) {
                e.1 += r.convergence.len() as u32;
            }
        }
        finals = level.finals;
        reports.extend(level.all);
        dt_c = gp.dt;
    }
    Ok(CoarseStarts {
        starts: finals
            .iter()
            .map(|(name, t)| (*name, resample(t, dt_c, p.dt, p.n + 2)))
            .collect(),
        iterations,
        factor: f,
        reports,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mission(duration_s: f64, slot_s: f64, delay: Option<f64>) -> Mission {
        let mut m = Mission::from_toml_str(include_str!("../../missions/paper-default.toml"))
            .expect("bundled mission");
        m.horizon.duration_s = duration_s;
        m.horizon.slot_s = slot_s;
        m.buffer.delay_limit_slots = delay;
        if delay.is_none() {
            m.planner.scheme = crate::config::Scheme::DelayTolerant;
        }
        m
    }

    #[test]
    fn factor_targets_50_to_200_coarse_slots_and_keeps_two_delay_slots() {
        assert_eq!(factor(&mission(200.0, 1.0, Some(5.0))), Some(2));
        assert_eq!(factor(&mission(200.0, 1.0, None)), Some(4));
        assert_eq!(factor(&mission(100.0, 1.0, None)), Some(2));
        assert_eq!(factor(&mission(99.0, 1.0, None)), None);
        assert_eq!(factor(&mission(600.0, 1.0, None)), Some(4));
        assert_eq!(factor(&mission(1000.0, 1.0, None)), Some(5));
        assert_eq!(factor(&mission(1000.0, 1.0, Some(6.9))), Some(3));
        assert_eq!(factor(&mission(1000.0, 1.0, Some(3.0))), None);
        assert_eq!(factor(&mission(3200.0, 0.5, None)), Some(32));
    }

    #[test]
    fn a_binding_delay_cap_adds_a_pre_stage_with_one_and_a_half_coarse_delay_slots() {
        // The paper default P1: L_req = 5 caps ×4 at ×2; the pre-stage runs at ⌊5/1.5⌋ = 3
        // (1.67 slots).
        assert_eq!(levels(&mission(200.0, 1.0, Some(5.0))), vec![3, 2]);
        // The cap leaves no coarse stage (⌊3.51/2⌋ = 1): the pre-stage alone, at
        // ⌊3.51/1.5⌋ = 2 (1.75 slots; ×3 at 1.17 slots stalled sweep seed 25 at 0.995).
        assert_eq!(levels(&mission(869.0, 1.0, Some(3.51))), vec![2]);
        // A pre-stage is no coarser than one with 1.5 delay slots: ⌊4.4/1.5⌋ = 2 = the cap.
        assert_eq!(levels(&mission(869.0, 1.0, Some(4.4))), vec![2]);
        assert_eq!(
            levels(&mission(1000.0, 1.0, Some(1.9))),
            Vec::<usize>::new()
        );
        // A cap that does not bind, or no delay limit: as before.
        assert_eq!(levels(&mission(1000.0, 1.0, Some(10.7))), vec![5, 2]);
        assert_eq!(levels(&mission(200.0, 1.0, None)), vec![4]);
        assert_eq!(levels(&mission(99.0, 1.0, Some(5.0))), Vec::<usize>::new());
        assert_eq!(levels(&mission(3200.0, 1.0, None)), vec![16, 8, 4, 2]);
    }

    #[test]
    fn a_short_coarse_delay_limit_keeps_the_missions_delay_beyond_one_slot() {
        // Sweep seed 113's shape: L_req 8.51 at ×4 is 2.13 coarse slots, loosened to 2.88.
        assert!((coarse_delay_slots(8.51, 4, true) - 2.8775).abs() < 1e-12);
        // Four coarse slots or more, or a mission with a pre-stage: the same seconds.
        assert!((coarse_delay_slots(44.5, 4, true) - 11.125).abs() < 1e-12);
        assert!((coarse_delay_slots(8.0, 2, true) - 4.0).abs() < 1e-12);
        assert!((coarse_delay_slots(5.0, 2, false) - 2.5).abs() < 1e-12);
        // Through coarse_mission: the paper default P1 (pre-stage ×3, then ×2) keeps l/f...
        let paper = mission(200.0, 1.0, Some(5.0));
        for f in [3, 2] {
            let c = coarse_mission(&paper, f);
            assert!((c.buffer.delay_limit_slots.unwrap() - 5.0 / f as f64).abs() < 1e-12);
        }
        // ...a 543-slot mission with L_req 8.51 (×4, no pre-stage) is loosened.
        let m = mission(678.75, 1.25, Some(8.51));
        assert_eq!(levels(&m), vec![4]);
        let c = coarse_mission(&m, 4);
        assert!((c.buffer.delay_limit_slots.unwrap() - 2.8775).abs() < 1e-12);
    }

    #[test]
    fn cascade_halves_while_levels_keep_400_slots() {
        assert_eq!(cascade(200, 4), Vec::<usize>::new());
        assert_eq!(cascade(799, 4), Vec::<usize>::new());
        assert_eq!(cascade(818, 4), vec![2]);
        assert_eq!(cascade(1022, 5), vec![2]);
        assert_eq!(cascade(1548, 7), vec![3]);
        assert_eq!(cascade(3200, 16), vec![8, 4, 2]);
        assert_eq!(cascade(1000, 3), Vec::<usize>::new());
    }

    #[test]
    fn coarse_mission_keeps_the_horizon_and_the_delay_in_seconds() {
        let m = mission(1000.0, 0.8, Some(20.0));
        let c = coarse_mission(&m, 4);
        assert_eq!(c.slots(), 313);
        assert!((c.horizon.slot_s - 3.2).abs() < 1e-12);
        assert!((c.horizon.duration_s - 313.0 * 3.2).abs() < 1e-9);
        let secs = |m: &Mission| m.buffer.delay_limit_slots.unwrap() * m.horizon.slot_s;
        assert!((secs(&c) - secs(&m)).abs() < 1e-9);
    }

    #[test]
    fn resample_follows_the_slot_kinematics_and_holds_at_the_end() {
        // 0 → 1 s: from rest at 10 m with a = 2 m/s²; then coasting at 2 m/s.
        let t = Trajectory::integrate([10.0, 0.0, 0.0, 0.0], &[2.0, 0.0], &[0.0, 0.0], 1.0);
        let r = resample(&t, 1.0, 0.25, 12);
        assert!(
            (r[2].0 - (10.0 + 0.5 * 2.0 * 0.25)).abs() < 1e-12,
            "{:?}",
            r[2]
        );
        assert!((r[4].0 - 11.0).abs() < 1e-12);
        assert!((r[6].0 - 12.0).abs() < 1e-12);
        assert!((r[8].0 - 13.0).abs() < 1e-12);
        assert!((r[11].0 - 13.0).abs() < 1e-12, "holds at the last slot");
    }
}
