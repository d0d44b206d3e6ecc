//! The Plan: the planner's output, one state per slot n = 0..N+1, and exact continuous-time
//! sampling between slots.
//!
//! The discrete dynamics are the paper's (P1) constraints:
//! `v[n+1] = v[n] + a[n]·δt` and `q[n+1] = q[n] + v[n]·δt + ½·a[n]·δt²`, n = 0..N.
//! Between slot n and n+1 the acceleration is `a[n]`, constant, so the continuous-time path that
//! matches the slots exactly is the piecewise-quadratic one sampled by [`Plan::sample`]. Its
//! speed is linear in time within a slot, so |v(t)| never exceeds the larger of the two slot
//! speeds, and `|a(t)| = |a[n]|`: a plan within V_max/A_max at its slots is within them everywhere.

use crate::config::{Mission, Scheme};
use serde::{Deserialize, Serialize};

/// One slot of a plan, SI units. `a` is the acceleration applied from this slot to the next;
/// the rates are the exact link rates at this position and the planned transmit rates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Slot {
    pub n: usize,
    pub t_s: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub vx_mps: f64,
    pub vy_mps: f64,
    pub ax_mps2: f64,
    pub ay_mps2: f64,
    /// Exact R_FSO at this position, bit/s.
    pub r_fso_bps: f64,
    /// Exact R_RF at this position, bit/s.
    pub r_rf_bps: f64,
    /// Planned S→R transmit rate `C_SR[n]`, bit/s.
    pub c_sr_bps: f64,
    /// Planned R→D transmit rate `C_RD[n]`, bit/s.
    pub c_rd_bps: f64,
    /// Queue `Q[n]` at the relay after slot n, bits.
    pub queue_bits: f64,
}

/// The headline figures of a plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub scheme: Scheme,
    /// Exact average throughput (1/(N−1))·Σ_{n=2..N} `C_RD[n]` under the exact rates, bit/s
    /// (paper eq. (AverageThroughput)).
    pub avg_throughput_bps: f64,
    /// Average delay L' = Σ `Q[n]` / Σ `C_SR[n]`, slots.
    pub avg_delay_slots: f64,
    /// SCA iterations of the best start (0 for the baselines).
    pub iterations: u32,
    /// Wall-clock planning time, milliseconds.
    pub solve_ms: f64,
    /// Whether the kept SCA start, and every other start that was not stopped early, stopped
    /// on the tolerance (false: one ended at `planner.max_iterations` or on a solver failure
    /// while still improving). True for the baselines, which do not iterate.
    #[serde(default = "converged_default")]
    pub converged: bool,
    /// Slot factor f of the coarse stage (long horizons: the SCA first ran at f·δt and its
    /// surviving starts were refined at δt); 1 when planned directly.
    #[serde(default = "one")]
    pub coarse_factor: u32,
    /// One record per SCA start (empty for the baselines).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub starts: Vec<StartRecord>,
}

fn one() -> u32 {
    1
}

fn converged_default() -> bool {
    true
}

/// What one SCA start of a plan did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartRecord {
    pub name: String,
    /// SCA iterations the start ran (on the mission's own slots).
    pub iterations: u32,
    /// SCA iterations it ran before on the coarse-slot problem (0: planned directly; see
    /// `Summary::coarse_factor`).
    #[serde(default)]
    pub coarse_iterations: u32,
    /// Exact score of its final trajectory, bit/s (`None` when stopped early or failed).
    pub exact_bps: Option<f64>,
    /// Stopped early (its iterate coincided with a better run's).
    pub pruned: bool,
    /// Stopped on the tolerance.
    pub converged: bool,
    /// The kept start.
    pub best: bool,
    /// Why the start produced no plan (its SCA failed, or its trajectory could not be scored);
    /// absent when it ran and was scored, or was pruned.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// A complete plan: parameters, summary, convergence record and the slot states.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The mission the plan was made for (effective parameters, SI units).
    pub parameters: Mission,
    pub summary: Summary,
    /// SCA objective (average throughput lower bound, bit/s) after each iteration.
    pub convergence: Vec<f64>,
    /// Slots n = 0..N+1.
    pub slots: Vec<Slot>,
}

/// Position, velocity and acceleration at one instant, local frame (x toward D, y left), SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kinematics {
    pub t_s: f64,
    pub pos: [f64; 2],
    pub vel: [f64; 2],
    pub acc: [f64; 2],
}

impl Plan {
    /// Slot length δt, seconds.
    pub fn slot_s(&self) -> f64 {
        self.parameters.horizon.slot_s
    }

    /// Slot N, the last slot that carries data (slots run 0..N+1; N+1 is the final state,
    /// paper Section II), or the only slot of a one-slot plan.
    pub fn last_data_slot(&self) -> Option<&Slot> {
        let mut rev = self.slots.iter().rev();
        let last = rev.next();
        rev.next().or(last)
    }

    /// Time of the last slot, seconds.
    pub fn end_time_s(&self) -> f64 {
        self.slots.last().map_or(0.0, |s| s.t_s)
    }

    /// Exact state at time `t_s` (clamped to the plan's span), integrating the slot's constant
    /// acceleration from the slot's start.
    pub fn sample(&self, t_s: f64) -> Kinematics {
        let first = &self.slots[0];
        let t = t_s.clamp(first.t_s, self.end_time_s());
        let dt = self.slot_s();
        let last = self.slots.len() - 1;
        let i = (((t - first.t_s) / dt).floor() as usize).min(last);
        let s = &self.slots[i];
        let tau = t - s.t_s;
        // The last slot has no successor: hold its velocity with zero acceleration.
        let (ax, ay) = if i == last {
            (0.0, 0.0)
        } else {
            (s.ax_mps2, s.ay_mps2)
        };
        Kinematics {
            t_s: t,
            pos: [
                s.x_m + s.vx_mps * tau + 0.5 * ax * tau * tau,
                s.y_m + s.vy_mps * tau + 0.5 * ay * tau * tau,
            ],
            vel: [s.vx_mps + ax * tau, s.vy_mps + ay * tau],
            acc: [ax, ay],
        }
    }

    /// Largest relative violation of the discrete dynamics over all slot pairs
    /// (position residual over V_max·δt, velocity residual over A_max·δt).
    pub fn dynamics_residual(&self) -> f64 {
        let dt = self.slot_s();
        let vmax = self.parameters.vehicle.v_max_mps;
        let amax = self.parameters.vehicle.a_max_mps2;
        self.slots
            .windows(2)
            .map(|w| {
                let (a, b) = (&w[0], &w[1]);
                let px = b.x_m - (a.x_m + a.vx_mps * dt + 0.5 * a.ax_mps2 * dt * dt);
                let py = b.y_m - (a.y_m + a.vy_mps * dt + 0.5 * a.ay_mps2 * dt * dt);
                let vx = b.vx_mps - (a.vx_mps + a.ax_mps2 * dt);
                let vy = b.vy_mps - (a.vy_mps + a.ay_mps2 * dt);
                (px.hypot(py) / (vmax * dt)).max(vx.hypot(vy) / (amax * dt))
            })
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan_with(slots: Vec<Slot>) -> Plan {
        let mission = Mission::from_toml_str(
            r#"
name = "t"
[site]
source = { lat_deg = 47.0, lon_deg = 8.0, alt_m = 400.0 }
destination = { distance_m = 2000.0, bearing_deg = 90.0 }
[planner]
scheme = "static"
"#,
        )
        .unwrap();
        Plan {
            parameters: mission,
            summary: Summary {
                scheme: Scheme::Static,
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

    fn slot(n: usize, x: f64, vx: f64, ax: f64) -> Slot {
        Slot {
            n,
            t_s: n as f64,
            x_m: x,
            y_m: 0.0,
            vx_mps: vx,
            vy_mps: 0.0,
            ax_mps2: ax,
            ay_mps2: 0.0,
            r_fso_bps: 0.0,
            r_rf_bps: 0.0,
            c_sr_bps: 0.0,
            c_rd_bps: 0.0,
            queue_bits: 0.0,
        }
    }

    #[test]
    fn sample_integrates_constant_acceleration_and_hits_next_slot() {
        // x0 = 0, v0 = 0, a0 = 2 -> x1 = 1, v1 = 2.
        let p = plan_with(vec![
            slot(0, 0.0, 0.0, 2.0),
            slot(1, 1.0, 2.0, 0.0),
            slot(2, 3.0, 2.0, 0.0),
        ]);
        let k = p.sample(0.5);
        assert!((k.pos[0] - 0.25).abs() < 1e-12);
        assert!((k.vel[0] - 1.0).abs() < 1e-12);
        let k1 = p.sample(1.0);
        assert!((k1.pos[0] - 1.0).abs() < 1e-12 && (k1.vel[0] - 2.0).abs() < 1e-12);
        assert!(p.dynamics_residual() < 1e-12);
        // Beyond the end: clamped to the last slot.
        assert_eq!(p.sample(10.0).pos[0], 3.0);
    }

    #[test]
    fn dynamics_residual_detects_a_broken_slot() {
        let p = plan_with(vec![slot(0, 0.0, 0.0, 2.0), slot(1, 5.0, 2.0, 0.0)]);
        assert!(p.dynamics_residual() > 0.01);
    }
}
