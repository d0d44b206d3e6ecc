//! The reference sweep (issue 11): seeded random missions over the planner's parameter space,
//! each planned by the production planner and by the exhaustive reference mode of the same
//! code (`Search::reference`: every start, no pruning, 1000 iterations, tolerance 1e-7), and
//! an independent feasibility check of the production plan. Used by `benches/sweep.rs` (the
//! whole table) and `tests/planner_sweep.rs` (a CI-sized subset).

use super::{make_plan_search, PlanError, PlanReport, Search};
use crate::config::{Mission, Scheme};
use crate::link::Links;
use crate::trajectory::Plan;
use std::time::Instant;

/// The parameter space the sweep draws from (uniform unless noted).
pub(crate) const T_S: (f64, f64) = (30.0, 1200.0);
pub(crate) const SLOT_S: (f64, f64) = (0.5, 2.0);
/// Log-uniform.
pub(crate) const L_M: (f64, f64) = (500.0, 5000.0);
pub(crate) const H_M: (f64, f64) = (50.0, 300.0);
pub(crate) const V_MAX: (f64, f64) = (5.0, 60.0);
pub(crate) const A_MAX: (f64, f64) = (1.0, 10.0);
/// Log-uniform.
pub(crate) const VISIBILITY_KM: (f64, f64) = (0.2, 2.0);
/// Log-uniform; one mission in five has an unlimited buffer.
pub(crate) const BUFFER_BITS: (f64, f64) = (1e8, 1e11);
/// Delay-limited missions only; delay-tolerant ones have none.
pub(crate) const DELAY_SLOTS: (f64, f64) = (2.0, 50.0);

/// SplitMix64: a small, well-mixed, seedable generator (no dependency needed).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn uniform(&mut self, (lo, hi): (f64, f64)) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    fn log_uniform(&mut self, (lo, hi): (f64, f64)) -> f64 {
        (lo.ln() + (hi.ln() - lo.ln()) * self.unit()).exp()
    }
}

/// Rounds to `digits` significant digits (readable mission tables).
fn sig(x: f64, digits: i32) -> f64 {
    let e = x.abs().log10().floor() as i32;
    let f = 10f64.powi(digits - 1 - e);
    (x * f).round() / f
}

/// The sweep's mission number `seed`: the paper default's link constants with every parameter
/// of the space drawn at random (reproducible from the seed alone).
pub fn random_mission(seed: u64) -> Mission {
    let mut m = Mission::from_toml_str(include_str!("../../missions/paper-default.toml"))
        .expect("bundled mission");
    let mut r = Rng(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0x5EED);
    let slot = (r.uniform(SLOT_S) * 20.0).round() / 20.0;
    let t = r.uniform(T_S);
    let n = (t / slot).round().max(3.0);
    m.name = format!("sweep-{seed}");
    m.horizon.slot_s = slot;
    m.horizon.duration_s = n * slot;
    m.site.destination = crate::config::Destination::Relative {
        distance_m: sig(r.log_uniform(L_M), 3),
        bearing_deg: 90.0,
    };
    m.site.altitude_m = sig(r.uniform(H_M), 3);
    m.vehicle.v_max_mps = sig(r.uniform(V_MAX), 3);
    m.vehicle.a_max_mps2 = sig(r.uniform(A_MAX), 3);
    m.fso.visibility_km = sig(r.log_uniform(VISIBILITY_KM), 3);
    let unlimited = r.unit() < 0.2;
    let bits = sig(r.log_uniform(BUFFER_BITS), 3);
    m.buffer.size_bits = if unlimited { f64::INFINITY } else { bits };
    let delay_limited = r.unit() < 0.5;
    let delay = sig(r.uniform(DELAY_SLOTS), 3);
    if delay_limited {
        m.planner.scheme = Scheme::DelayLimited;
        m.buffer.delay_limit_slots = Some(delay);
    } else {
        m.planner.scheme = Scheme::DelayTolerant;
        m.buffer.delay_limit_slots = None;
    }
    m
}

/// One line of the sweep's table.
#[derive(Debug, Clone)]
pub struct CaseResult {
    pub mission: Mission,
    pub production: Plan,
    pub reference: Plan,
    /// Production exact score over the reference's.
    pub ratio: f64,
    pub production_ms: f64,
    pub reference_ms: f64,
    /// SCA iterations over all starts.
    pub production_iterations: u32,
    pub reference_iterations: u32,
    /// `Err` names the first constraint the production plan violates.
    pub feasible: Result<(), String>,
    /// Starts of either plan (every level) whose exact score is below their SCA objective, a
    /// certified lower bound of it: an inaccurate scoring LP (empty when every score holds).
    pub scores_below_sca: Vec<String>,
}

/// The starts of `rep` (every level) scored below their final SCA objective
/// ([`super::StartReport::scored_below_sca`]), each as "name on N slots: exact < SCA",
/// prefixed with `which` plan.
fn scores_below_sca(which: &str, rep: &PlanReport) -> Vec<String> {
    rep.coarse
        .iter()
        .chain(&rep.starts)
        .filter(|s| s.scored_below_sca())
        .map(|s| {
            format!(
                "{which} {} on {} slots: {:.6e} < {:.6e}",
                s.name,
                s.slots,
                s.exact_bps.unwrap_or(f64::NAN),
                s.convergence.last().copied().unwrap_or(f64::NAN)
            )
        })
        .collect()
}

/// Plans `m` both ways and checks the production plan.
pub fn run_case(m: &Mission) -> Result<CaseResult, PlanError> {
    let t = Instant::now();
    let (production, prod_rep) = make_plan_search(m, Search::production(m))?;
    let production_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let (reference, ref_rep) = make_plan_search(m, Search::reference())?;
    let reference_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut below = scores_below_sca("production", &prod_rep);
    below.extend(scores_below_sca("reference", &ref_rep));
    let total = |p: &Plan| p.summary.starts.iter().map(|s| s.iterations).sum();
    Ok(CaseResult {
        mission: m.clone(),
        ratio: production.summary.avg_throughput_bps / reference.summary.avg_throughput_bps,
        production_iterations: total(&production),
        reference_iterations: total(&reference),
        feasible: check_feasible(m, &production),
        scores_below_sca: below,
        production,
        reference,
        production_ms,
        reference_ms,
    })
}

/// Checks a plan against its mission independently of the planner: the slot count, V/A
/// limits, the discrete dynamics, the exact link rates, 0 ≤ C ≤ R, the queue recursion
/// (eq. (Q[n])) slot by slot and summed from Q[0], 0 ≤ Q ≤ L_Q, the average delay (C_delay) and
/// the reported throughput.
pub(crate) fn check_feasible(m: &Mission, p: &Plan) -> Result<(), String> {
    let n = m.slots();
    if p.slots.len() != n + 2 {
        return Err(format!("{} slots, expected N+2 = {}", p.slots.len(), n + 2));
    }
    let links = Links::from_mission(m).ok_or("fso.average_to_peak")?;
    let (vmax, amax, dt) = (m.vehicle.v_max_mps, m.vehicle.a_max_mps2, m.horizon.slot_s);
    let lq = m.buffer.size_bits;
    let scale = p
        .slots
        .iter()
        .map(|s| s.r_fso_bps.max(s.r_rf_bps))
        .fold(1.0, f64::max)
        * dt;
    let mut q_prev = m.buffer.initial_bits;
    let mut q_implied = m.buffer.initial_bits;
    let (mut sum_q, mut sum_sr, mut sum_rd) = (0.0, 0.0, 0.0);
    for (k, s) in p.slots.iter().enumerate() {
        let fail = |what: &str, v: f64| Err(format!("slot {k}: {what} = {v}"));
        let speed = s.vx_mps.hypot(s.vy_mps);
        if speed > vmax * (1.0 + 1e-6) {
            return fail("|v| (m/s) above V_max", speed);
        }
        let acc = s.ax_mps2.hypot(s.ay_mps2);
        if k <= n && acc > amax * (1.0 + 1e-6) {
            return fail("|a| (m/s²) above A_max", acc);
        }
        let (rf, rr) = (links.r_fso(s.x_m, s.y_m), links.r_rf(s.x_m, s.y_m));
        if s.c_sr_bps < 0.0 || s.c_sr_bps > rf * (1.0 + 1e-9) + 1e-6 {
            return fail("C_SR (bit/s) outside [0, R_FSO]", s.c_sr_bps);
        }
        if s.c_rd_bps < 0.0 || s.c_rd_bps > rr * (1.0 + 1e-9) + 1e-6 {
            return fail("C_RD (bit/s) outside [0, R_RF]", s.c_rd_bps);
        }
        if s.queue_bits < 0.0 || s.queue_bits > lq * (1.0 + 1e-9) {
            return fail("Q (bits) outside [0, L_Q]", s.queue_bits);
        }
        if (1..=n).contains(&k) {
            // Q[n] = Q[n−1] + (C_SR[n] − C_RD[n])·δt (eq. (Q[n])).
            let want = q_prev + (s.c_sr_bps - s.c_rd_bps) * dt;
            if (s.queue_bits - want).abs() > 1e-5 * scale {
                return fail("queue recursion residual (bits)", s.queue_bits - want);
            }
            // The same recursion summed from Q[0], so that residuals each within the tolerance
            // above cannot add up over N slots to data delivered before it arrived.
            q_implied += (s.c_sr_bps - s.c_rd_bps) * dt;
            if (s.queue_bits - q_implied).abs() > 1e-5 * scale {
                return fail(
                    "queue minus Q[0] + Σ (C_SR − C_RD)·δt (bits)",
                    s.queue_bits - q_implied,
                );
            }
            q_prev = s.queue_bits;
            sum_q += s.queue_bits;
            sum_sr += s.c_sr_bps;
            if k >= 2 {
                sum_rd += s.c_rd_bps;
            }
        }
    }
    let res = p.dynamics_residual();
    if res > 1e-6 {
        return Err(format!("dynamics residual {res}"));
    }
    if m.planner.scheme == Scheme::DelayLimited {
        let lreq = m.buffer.delay_limit_slots.unwrap_or(f64::INFINITY);
        // Σ Q ≤ L_req·δt·Σ C_SR (C_delay).
        if sum_q > lreq * dt * sum_sr * (1.0 + 1e-5) + 1e-6 * scale {
            return Err(format!(
                "average delay {} slots above L_req = {lreq}",
                sum_q / (sum_sr * dt).max(1e-300)
            ));
        }
    }
    let avg = sum_rd / (n as f64 - 1.0);
    if (avg - p.summary.avg_throughput_bps).abs() > 1e-9 * avg.max(1.0) {
        return Err(format!(
            "reported throughput {} != Σ C_RD/(N−1) = {avg}",
            p.summary.avg_throughput_bps
        ));
    }
    Ok(())
}

/// The machine-speed reference printed beside every timing: 6 SCA iterations of the paper
/// default (N = 200, P1) from a fixed oscillation start on one thread, median of 3, ms. Read
/// the other timings against it on this shared, drifting machine.
pub fn machine_reference_ms() -> f64 {
    let m = Mission::from_toml_str(include_str!("../../missions/paper-default.toml"))
        .expect("bundled mission");
    let Ok(p) = super::problem::Problem::new(&m, Scheme::DelayLimited) else {
        return f64::NAN;
    };
    let xb = p.links.balance_point_m();
    let init: Vec<(f64, f64)> = (0..p.n + 2)
        .map(|k| (xb + 300.0 * (k as f64 * 0.05).sin(), 0.0))
        .collect();
    let mut ms: Vec<f64> = (0..3)
        .map(|_| {
            let t = Instant::now();
            let _ = super::sca::run(&p, &init, 6, 0.0);
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    ms[1]
}
