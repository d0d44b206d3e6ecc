//! FSO link S→R (paper Section II-A): Beer–Lambert attenuation with the Kim visibility model
//! and the intensity-channel capacity lower bound of the paper's reference \[System_4\].
//!
//! Readings (they reproduce the paper's static-relaying figure 2.0203e7 bit/s and x_s = 1568 m):
//! * `asnr_db` is a power ratio on γ_FSO itself: γ_FSO = 10^(asnr_db/10), so γ_FSO² = 10 at 5 dB;
//! * β = β_dB·ln10/10⁴ per metre, exactly as printed;
//! * the link distance is the 3-D distance from S (on the ground) to the UAV at altitude H.

use std::f64::consts::{E, LN_2, PI};

/// Size-distribution coefficient p of the Kim model for visibility `v_km` (paper: [System_3]).
pub(crate) fn kim_p(v_km: f64) -> f64 {
    if v_km > 50.0 {
        1.6
    } else if v_km > 6.0 {
        1.3
    } else if v_km > 1.0 {
        0.16 * v_km + 0.34
    } else if v_km > 0.5 {
        v_km - 0.5
    } else {
        0.0
    }
}

/// β_dB = 3.91/V · (λ0/550 nm)^(−p), dB/km (paper, below (channel_FSO)).
pub(crate) fn beta_db_per_km(v_km: f64, wavelength_nm: f64) -> f64 {
    3.91 / v_km * (wavelength_nm / 550.0).powf(-kim_p(v_km))
}

/// β = β_dB·ln10/10⁴, 1/m (paper, below (channel_FSO), as printed).
pub(crate) fn beta_per_m(v_km: f64, wavelength_nm: f64) -> f64 {
    beta_db_per_km(v_km, wavelength_nm) * std::f64::consts::LN_10 / 1e4
}

/// μ*: the root of α0 = 1/μ − e^(−μ)/(1 − e^(−μ)) for 0 < α0 < 1/2 (paper, below (k1)).
/// The right-hand side falls monotonically from 1/2 (μ→0) to 0 (μ→∞); solved by bisection.
pub(crate) fn mu_star(alpha0: f64) -> Option<f64> {
    if !(alpha0 > 0.0 && alpha0 < 0.5) {
        return None;
    }
    let g = |mu: f64| 1.0 / mu - 1.0 / mu.exp_m1() - alpha0;
    let (mut lo, mut hi) = (1e-6_f64, 1.0_f64);
    while g(hi) > 0.0 {
        hi *= 2.0;
        if hi > 1e12 {
            return None;
        }
    }
    if g(lo) < 0.0 {
        return None;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(mid) > 0.0 {
            lo = mid
        } else {
            hi = mid
        }
    }
    Some(0.5 * (lo + hi))
}

/// k1 (paper eq. (k1)) from the average-to-peak ratio α0 and γ_FSO².
pub(crate) fn k1(alpha0: f64, gamma_sq: f64) -> Option<f64> {
    if alpha0 > 0.0 && alpha0 < 0.5 {
        let mu = mu_star(alpha0)?;
        let r = (-(-mu).exp_m1()) / mu;
        Some((2.0 * alpha0 * mu).exp() / (2.0 * PI * E) * r * r * gamma_sq / (alpha0 * alpha0))
    } else if alpha0 > 0.5 && alpha0 < 1.0 {
        Some(gamma_sq / (2.0 * PI * E * alpha0 * alpha0))
    } else {
        None
    }
}

/// The FSO rate model R_FSO(d) = B/(2 ln2) · ln(1 + k1·e^(−k2·d)), d = |q_R − q_S| in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FsoLink {
    /// B_FSO/(2 ln 2), bit/s per nat.
    pub(crate) scale_bps: f64,
    pub(crate) k1: f64,
    /// k2 = 2β, 1/m (paper eq. (k2)).
    pub(crate) k2_per_m: f64,
}

impl FsoLink {
    /// Builds the model from the mission's `[fso]` values; `None` if α0 is outside (0,½)∪(½,1).
    pub fn new(
        visibility_km: f64,
        wavelength_nm: f64,
        bandwidth_hz: f64,
        asnr_db: f64,
        average_to_peak: f64,
    ) -> Option<FsoLink> {
        let gamma = 10f64.powf(asnr_db / 10.0);
        Some(FsoLink {
            scale_bps: bandwidth_hz / (2.0 * LN_2),
            k1: k1(average_to_peak, gamma * gamma)?,
            k2_per_m: 2.0 * beta_per_m(visibility_km, wavelength_nm),
        })
    }

    /// R_FSO at link distance `d_m` (paper eq. (Rate_FSO)), bit/s.
    pub fn rate(&self, d_m: f64) -> f64 {
        self.scale_bps * (self.k1 * (-self.k2_per_m * d_m).exp()).ln_1p()
    }

    /// dR_FSO/dd, bit/s per metre (negative).
    pub(crate) fn slope(&self, d_m: f64) -> f64 {
        let s = self.k1 * (-self.k2_per_m * d_m).exp();
        -self.scale_bps * self.k2_per_m * s / (1.0 + s)
    }

    /// The paper's high-SNR "lower bound" B/(2 ln2)·(ln k1 − k2·d) (Section III-B). NOT used by
    /// the planner: with k1 ≈ 4.3 it is not ≫ 1, the bound goes negative beyond a few hundred
    /// metres (ln k1/k2 ≈ 890 m at V = 0.8 km) and would forbid any S→R traffic there. Kept so
    /// the tests can show that.
    pub fn paper_high_snr_bound(&self, d_m: f64) -> f64 {
        self.scale_bps * (self.k1.ln() - self.k2_per_m * d_m)
    }

    /// Concave under-estimator used in the convex step: the tangent of R_FSO in the distance at
    /// `d0_m`, returned as (a, b) with R_FSO(d) ≥ a − b·d for every d ≥ 0, b ≥ 0.
    ///
    /// Why it is valid: with s = k1·e^(−k2 d), d²R/dd² = B/(2 ln2)·k2²·s/(1+s)² > 0, so R_FSO is
    /// convex in d and lies above every tangent. Why it is concave in position: b ≥ 0 and
    /// d = |q − q_S| is convex in q, so a − b·|q − q_S| is concave (a second-order cone).
    /// It is tight (equal to R_FSO) at d0, which is what makes the SCA objective non-decreasing.
    pub fn tangent(&self, d0_m: f64) -> (f64, f64) {
        let b = -self.slope(d0_m);
        (self.rate(d0_m) + b * d0_m, b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> FsoLink {
        FsoLink::new(0.8, 1550.0, 1e8, 5.0, 0.1).unwrap()
    }

    #[test]
    fn k1_is_about_4_3_at_paper_values() {
        let f = paper();
        assert!((f.k1 - 4.3259).abs() < 1e-3, "{}", f.k1);
        // μ* for α0 = 0.1 satisfies its equation.
        let mu = mu_star(0.1).unwrap();
        assert!((1.0 / mu - (-mu).exp() / (1.0 - (-mu).exp()) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn kim_model_branches() {
        assert_eq!(kim_p(0.2), 0.0);
        assert!((kim_p(0.8) - 0.3).abs() < 1e-12);
        assert!((kim_p(2.0) - 0.66).abs() < 1e-12);
        assert_eq!(kim_p(10.0), 1.3);
        assert_eq!(kim_p(60.0), 1.6);
    }

    #[test]
    fn tangent_is_a_global_lower_bound_and_tight() {
        let f = paper();
        for d0 in [100.0, 500.0, 1000.0, 1600.0, 3000.0] {
            let (a, b) = f.tangent(d0);
            assert!(b > 0.0);
            assert!((a - b * d0 - f.rate(d0)).abs() < 1e-6 * f.rate(d0).max(1.0));
            for i in 0..400 {
                let d = 100.0 + 10.0 * i as f64;
                assert!(
                    a - b * d <= f.rate(d) * (1.0 + 1e-12) + 1e-9,
                    "d0={d0} d={d}"
                );
            }
        }
    }

    #[test]
    fn paper_high_snr_bound_goes_negative_near_900_m() {
        let f = paper();
        let zero = f.k1.ln() / f.k2_per_m;
        assert!((850.0..950.0).contains(&zero), "{zero}");
        assert!(f.paper_high_snr_bound(1568.0) < 0.0);
        assert!(f.rate(1568.0) > 1e7);
    }
}
