//! RF link R→D (paper Section II-B): LoS-probability-averaged gain with the homogeneous
//! approximation P̂_LoS ≈ P̄_LoS, Jensen-averaged rate (paper eq. (Rate_RF_4)).
//!
//! Readings (they reproduce the paper's static-relaying figure): the paper's "α = 2.2" is the
//! path-loss exponent α̃, so the rate uses (d²)^(α̃/2) = (d²)^1.1; the reference SNR is the
//! received SNR with the UAV right above D (distance H, elevation 90°), so
//! γ0 = SNR_ref·H^α̃·P̂(θ_ref)/P̂(90°), which is SNR_ref·H^α̃ at the paper's θ_ref = 90°.

use std::f64::consts::LN_2;

/// LoS probability P_LoS(θ) = 1/(1 + C·exp(−D(θ − C))), θ in degrees (paper, below (R_RF_0)).
pub(crate) fn p_los(theta_deg: f64, c: f64, d: f64) -> f64 {
    1.0 / (1.0 + c * (-d * (theta_deg - c)).exp())
}

/// P̂_LoS = P_LoS + (1 − P_LoS)·κ (paper, below (R_RF_0)).
pub(crate) fn p_los_hat(theta_deg: f64, c: f64, d: f64, kappa: f64) -> f64 {
    let p = p_los(theta_deg, c, d);
    p + (1.0 - p) * kappa
}

/// R_RF(z) = B/ln2 · ln(1 + γ0/z^α), z = |q_D − q_R|² in m², α = α̃/2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RfLink {
    /// B_RF/ln 2, bit/s per nat.
    pub(crate) scale_bps: f64,
    /// γ0 = γ̃0·P̄_LoS, in m^α̃.
    pub(crate) gamma0: f64,
    /// α = α̃/2.
    pub(crate) alpha: f64,
}

impl RfLink {
    /// Builds the model from the mission's `[rf]` values and the flight altitude H (m).
    pub fn new(
        bandwidth_hz: f64,
        reference_snr_db: f64,
        path_loss_exponent: f64,
        los: (f64, f64, f64),
        los_elevation_deg: f64,
        altitude_m: f64,
    ) -> RfLink {
        let (c, d, kappa) = los;
        let ratio = p_los_hat(los_elevation_deg, c, d, kappa) / p_los_hat(90.0, c, d, kappa);
        RfLink {
            scale_bps: bandwidth_hz / LN_2,
            gamma0: 10f64.powf(reference_snr_db / 10.0)
                * altitude_m.powf(path_loss_exponent)
                * ratio,
            alpha: path_loss_exponent / 2.0,
        }
    }

    /// R_RF at squared distance `z_m2` (paper eq. (Rate_RF_4)), bit/s.
    pub fn rate(&self, z_m2: f64) -> f64 {
        self.scale_bps * (self.gamma0 / z_m2.powf(self.alpha)).ln_1p()
    }

    /// The paper's Taylor bound in z = |q − q_D|² at z0 (Section III-B, A^k and B^k):
    /// returns (A, B) with R_RF(z) ≥ A − B·(z − z0), B ≥ 0, both in bit/s (per m² for B).
    ///
    /// Valid globally because R_RF is convex in z (d²R/dz² = B/ln2·αγ0((α+1)z^α + γ0)
    /// /(z^(α+1) + γ0 z)² > 0), and concave in position because z is convex in q and B ≥ 0.
    pub(crate) fn taylor(&self, z0_m2: f64) -> (f64, f64) {
        let za = z0_m2.powf(self.alpha);
        let b = self.scale_bps * self.gamma0 * self.alpha / ((self.gamma0 + za) * z0_m2);
        (self.rate(z0_m2), b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> RfLink {
        RfLink::new(1e8, 6.0, 2.2, (10.0, 0.6, 0.2), 90.0, 100.0)
    }

    #[test]
    fn reference_snr_right_above_d() {
        let r = paper();
        let want = 1e8 * (1.0 + 10f64.powf(0.6)).log2();
        assert!((r.rate(100.0 * 100.0) - want).abs() < 1e-6 * want);
    }

    #[test]
    fn taylor_bound_is_global_and_tight() {
        let r = paper();
        for d0 in [100.0, 300.0, 1000.0, 2000.0] {
            let z0 = d0 * d0;
            let (a, b) = r.taylor(z0);
            assert!((a - r.rate(z0)).abs() < 1e-9 * a);
            for i in 0..300 {
                let d = 100.0 + 10.0 * i as f64;
                let z = d * d;
                assert!(a - b * (z - z0) <= r.rate(z) * (1.0 + 1e-12) + 1e-9);
            }
        }
    }

    #[test]
    fn los_probability_near_one_at_zenith() {
        assert!(p_los(90.0, 10.0, 0.6) > 0.999);
        assert!(p_los_hat(0.0, 10.0, 0.6, 0.2) < 0.21);
    }
}
