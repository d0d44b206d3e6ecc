//! The plan the vehicle flies, its clock, the tracking error, and the Mission a re-plan solves.
//!
//! Mission time τ runs from 0 (the start of the original plan) to the original horizon T. A
//! plan made at mission time t0 covers [t0, t0 + N'·δt] with N' the whole slots left; its own
//! slot times start at 0, so plan time = τ − t0.

use crate::config::{Mission, PlanarState};
use crate::trajectory::{Kinematics, Plan};

/// Fewer whole slots than this left: no re-plan (the planner needs room to act).
pub(crate) const MIN_REPLAN_SLOTS: usize = 5;

/// A plan and the mission time its slot 0 sits at.
#[derive(Debug, Clone)]
pub struct ActivePlan {
    pub plan: Plan,
    /// Mission time of the plan's slot 0, seconds.
    pub(crate) t0_s: f64,
    /// How many re-plans led to this one (0 = the plan made on the ground).
    pub(crate) generation: u32,
}

impl ActivePlan {
    /// `plan` flying from mission time `t0_s`, the `generation`-th plan of the run.
    pub fn new(plan: Plan, t0_s: f64, generation: u32) -> Self {
        ActivePlan {
            plan,
            t0_s,
            generation,
        }
    }
    /// Mission time at which this plan ends.
    pub fn end_s(&self) -> f64 {
        self.t0_s + self.plan.end_time_s()
    }
    /// Planned state at mission time `tau` (clamped to the plan's span).
    pub fn sample(&self, tau: f64) -> Kinematics {
        self.plan.sample(tau - self.t0_s)
    }
    /// The plan's own queue bookkeeping Q at mission time `tau` (the slot in progress).
    pub fn queue_bits_at(&self, tau: f64) -> f64 {
        let dt = self.plan.slot_s();
        let k = ((tau - self.t0_s) / dt).floor();
        let k = if k.is_finite() && k > 0.0 {
            k as usize
        } else {
            0
        };
        self.plan
            .slots
            .get(k.min(self.plan.slots.len().saturating_sub(1)))
            .map_or(0.0, |s| s.queue_bits)
    }
    /// The plan's own planned delivery rate (mean C_RD) over its communication slots from
    /// mission time `tau` + 1.5 slots on, bit/s: what it delivers over the slots a plan made
    /// at `tau` averages (its n = 2..N'). NaN when no such slot is left.
    pub(crate) fn planned_throughput_after(&self, tau: f64) -> f64 {
        let dt = self.plan.slot_s();
        let from = tau - self.t0_s + 1.5 * dt;
        let last = self.plan.last_data_slot().map_or(0, |s| s.n);
        let (sum, n) = self
            .plan
            .slots
            .iter()
            .filter(|s| s.n >= 2 && s.n <= last && s.t_s >= from)
            .fold((0.0, 0usize), |(a, n), s| (a + s.c_rd_bps, n + 1));
        if n == 0 {
            f64::NAN
        } else {
            sum / n as f64
        }
    }

    /// Mean ground distance from S of the plan's slots at or after mission time `tau`, metres.
    pub(crate) fn mean_distance_from_source_after(&self, tau: f64) -> f64 {
        let rel = tau - self.t0_s - 1e-9;
        let (sum, n) = self
            .plan
            .slots
            .iter()
            .filter(|s| s.t_s >= rel)
            .fold((0.0, 0usize), |(a, n), s| (a + s.x_m.hypot(s.y_m), n + 1));
        if n == 0 {
            f64::NAN
        } else {
            sum / n as f64
        }
    }
}

/// Tracking error: horizontal distance between the vehicle and the plan at mission time `tau`.
pub fn tracking_error_m(plan: &ActivePlan, tau: f64, pos: [f64; 2]) -> f64 {
    let k = plan.sample(tau);
    (pos[0] - k.pos[0]).hypot(pos[1] - k.pos[1])
}

/// Why no re-plan mission can be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplanError {
    #[error("only {slots} whole slots left before the horizon ends (at least {MIN_REPLAN_SLOTS} needed)")]
    TooLate { slots: usize },
    #[error("re-plan mission is invalid: {0}")]
    Invalid(String),
}

/// What a re-plan starts from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplanStart {
    /// Mission time at which the new plan's slot 0 sits.
    pub tau_s: f64,
    /// Vehicle state at `tau_s` (local frame).
    pub state: PlanarState,
    /// Queue at the relay, bits.
    pub queue_bits: f64,
    pub visibility_km: f64,
    pub reference_snr_db: f64,
}

/// Propagates a measured state `lead_s` seconds ahead at constant velocity (the time the
/// solve and upload take), and clamps the speed to V_max so the paper's initial-state
/// constraint |v_I| <= V_max is feasible.
pub(crate) fn propagate(state: PlanarState, lead_s: f64, v_max: f64) -> PlanarState {
    let lead = if lead_s.is_finite() {
        lead_s.max(0.0)
    } else {
        0.0
    };
    let speed = state.vx_mps.hypot(state.vy_mps);
    let k = if speed > v_max && speed > 0.0 {
        v_max / speed
    } else {
        1.0
    };
    let (vx, vy) = (state.vx_mps * k, state.vy_mps * k);
    PlanarState {
        x_m: state.x_m + vx * lead,
        y_m: state.y_m + vy * lead,
        vx_mps: vx,
        vy_mps: vy,
    }
}

/// A re-plan's start speed is capped at this share of V_max (see [`replan_mission`]).
const START_SPEED_MARGIN: f64 = 0.999;

/// The Mission a re-plan solves: the original mission with the start state q_I, v_I set to
/// `start`, the queue `Q[0]` set, the horizon shortened to the whole slots left before the
/// original horizon T, and the latest link estimates. Validated like a mission file.
pub fn replan_mission(original: &Mission, start: &ReplanStart) -> Result<Mission, ReplanError> {
    let dt = original.horizon.slot_s;
    let left = original.horizon.duration_s - start.tau_s;
    let slots = if left.is_finite() && left > 0.0 {
        (left / dt + 1e-9).floor() as usize
    } else {
        0
    };
    if slots < MIN_REPLAN_SLOTS {
        return Err(ReplanError::TooLate { slots });
    }
    let mut m = original.clone();
    m.horizon.duration_s = slots as f64 * dt;
    let v_max = m.vehicle.v_max_mps;
    // A start exactly at V_max puts the speed cone's boundary at slot 0, and the interior
    // point's answer then misses the plan's own dynamics by ~2e-5 (relative; the check allows
    // 1e-6): every re-plan of a vehicle flying at V_max failed. 0.1 % below V_max: 3e-8.
    m.vehicle.start = Some(propagate(start.state, 0.0, v_max * START_SPEED_MARGIN));
    let cap = if m.buffer.size_bits.is_finite() {
        m.buffer.size_bits
    } else {
        1e18
    };
    m.buffer.initial_bits = if start.queue_bits.is_finite() {
        start.queue_bits.clamp(0.0, cap)
    } else {
        0.0
    };
    m.fso.visibility_km = start.visibility_km;
    m.rf.reference_snr_db = start.reference_snr_db;
    m.validate()
        .map_err(|e| ReplanError::Invalid(e.to_string()))?;
    Ok(m)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::Scheme;
    use crate::trajectory::{Slot, Summary};

    pub(crate) fn mission() -> Mission {
        Mission::from_toml_str(
            r#"
name = "t"
[site]
source = { lat_deg = 47.0, lon_deg = 8.0, alt_m = 400.0 }
destination = { distance_m = 2000.0, bearing_deg = 90.0 }
[horizon]
duration_s = 40.0
[buffer]
delay_limit_slots = 5.0
size_bits = 1e9
"#,
        )
        .unwrap()
    }

    /// A straight-line plan at constant speed `v` along x, slots 0..=n.
    pub(crate) fn line_plan(m: &Mission, n: usize, v: f64) -> Plan {
        let slots = (0..=n)
            .map(|i| Slot {
                n: i,
                t_s: i as f64,
                x_m: v * i as f64,
                y_m: 0.0,
                vx_mps: v,
                vy_mps: 0.0,
                ax_mps2: 0.0,
                ay_mps2: 0.0,
                r_fso_bps: 0.0,
                r_rf_bps: 0.0,
                c_sr_bps: 0.0,
                c_rd_bps: 0.0,
                queue_bits: 1000.0 * i as f64,
            })
            .collect();
        Plan {
            parameters: m.clone(),
            summary: Summary {
                scheme: Scheme::DelayLimited,
                avg_throughput_bps: 0.0,
                avg_delay_slots: 0.0,
                iterations: 0,
                solve_ms: 0.0,
                converged: true,
                coarse_factor: 1,
                starts: vec![],
            },
            convergence: vec![],
            slots,
        }
    }

    #[test]
    fn clock_offset_tracking_error_and_queue() {
        let m = mission();
        let p = ActivePlan::new(line_plan(&m, 30, 10.0), 10.0, 1);
        assert_eq!(p.end_s(), 40.0);
        assert!((p.sample(15.0).pos[0] - 50.0).abs() < 1e-9);
        assert!((tracking_error_m(&p, 15.0, [53.0, 4.0]) - 5.0).abs() < 1e-9);
        assert_eq!(p.queue_bits_at(12.5), 2000.0);
        assert_eq!(p.queue_bits_at(-5.0), 0.0);
        assert_eq!(p.queue_bits_at(f64::NAN), 0.0);
        assert_eq!(p.queue_bits_at(1e9), 30_000.0);
        // Slots at t >= 5 s: x = 50..300 -> mean 175.
        assert!((p.mean_distance_from_source_after(15.0) - 175.0).abs() < 1e-9);
    }

    /// The flying plan's delivery over the slots a plan made at τ averages: its own slots
    /// n = 2..N from τ + 2 slots on (the last slot, N + 1, carries no traffic).
    #[test]
    fn planned_throughput_counts_the_slots_a_replan_averages() {
        let m = mission();
        let mut plan = line_plan(&m, 30, 10.0);
        for s in &mut plan.slots {
            s.c_rd_bps = if s.n >= 2 && s.n <= 29 {
                1e6 * s.n as f64
            } else {
                0.0
            };
        }
        let p = ActivePlan::new(plan, 10.0, 1);
        // τ = 20 s is plan time 10: slots 12..=29 -> mean (12 + 29) / 2 = 20.5 Mbit/s.
        assert!((p.planned_throughput_after(20.0) - 20.5e6).abs() < 1e-6);
        // Before the plan: all its slots 2..=29.
        assert!((p.planned_throughput_after(0.0) - 15.5e6).abs() < 1e-6);
        assert!(p.planned_throughput_after(45.0).is_nan());
    }

    #[test]
    fn a_replan_of_a_vehicle_at_v_max_keeps_its_own_dynamics() {
        // tests/data/daemon-short.toml (V_max 10 m/s) 18 s in, flying at V_max: from V_max
        // itself the plan missed its dynamics by 1.7e-5 (the check allows 1e-6).
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/daemon-short.toml");
        let m = Mission::load(path).unwrap();
        let start = ReplanStart {
            tau_s: 18.0,
            state: PlanarState {
                x_m: 130.0,
                y_m: 8.0,
                vx_mps: 10.0,
                vy_mps: 0.0,
            },
            queue_bits: 0.0,
            visibility_km: m.fso.visibility_km,
            reference_snr_db: m.rf.reference_snr_db,
        };
        let r = replan_mission(&m, &start).unwrap();
        let plan = crate::plan::make_plan(&r).unwrap();
        crate::mission::export::check_flyable(&plan).unwrap();
    }

    #[test]
    fn replan_mission_sets_start_queue_horizon_and_links() {
        let m = mission();
        let start = ReplanStart {
            tau_s: 12.4,
            state: PlanarState {
                x_m: 120.0,
                y_m: -3.0,
                vx_mps: 60.0, // above V_max = 50: clamped
                vy_mps: 0.0,
            },
            queue_bits: 5e9, // above L_Q: clamped
            visibility_km: 0.2,
            reference_snr_db: 4.0,
        };
        let r = replan_mission(&m, &start).unwrap();
        assert_eq!(r.horizon.duration_s, 27.0);
        let s = r.vehicle.start.unwrap();
        assert!(s.vx_mps <= 50.0 * START_SPEED_MARGIN + 1e-9 && s.vx_mps > 49.9);
        assert_eq!((s.x_m, s.y_m), (120.0, -3.0));

        assert_eq!(r.buffer.initial_bits, 1e9);
        assert_eq!(r.fso.visibility_km, 0.2);
        assert_eq!(r.rf.reference_snr_db, 4.0);
        assert_eq!(r.vehicle.end, m.vehicle.end);
        let late = ReplanStart {
            tau_s: 36.0,
            ..start
        };
        assert_eq!(
            replan_mission(&m, &late),
            Err(ReplanError::TooLate { slots: 4 })
        );
        let bad = ReplanStart {
            visibility_km: 0.0,
            ..start
        };
        let e = replan_mission(&m, &bad).unwrap_err().to_string();
        assert!(e.contains("fso.visibility_km"), "{e}");
    }

    #[test]
    fn propagate_moves_and_clamps() {
        let s = propagate(
            PlanarState {
                x_m: 0.0,
                y_m: 0.0,
                vx_mps: 30.0,
                vy_mps: 40.0,
            },
            0.5,
            25.0,
        );
        assert!((s.vx_mps.hypot(s.vy_mps) - 25.0).abs() < 1e-9);
        assert!((s.x_m - 7.5).abs() < 1e-9 && (s.y_m - 10.0).abs() < 1e-9);
        let s2 = propagate(s, f64::NAN, 25.0);
        assert_eq!((s2.x_m, s2.y_m), (s.x_m, s.y_m));
    }
}
