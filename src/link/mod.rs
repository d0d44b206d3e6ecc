//! FSO and RF link-rate models (paper Section II), in SI units: positions in metres in the local
//! frame (S at the origin on the ground, D at (L, 0) on the ground, the UAV at altitude H), rates
//! in bit/s. The planner converts to km / Mbit/s internally.

pub mod fso;
pub mod rf;

pub use fso::FsoLink;
pub use rf::RfLink;

use crate::config::Mission;

/// Both links of a mission, with the geometry they need.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Links {
    pub fso: FsoLink,
    pub rf: RfLink,
    /// UAV altitude H above S and D, m.
    pub altitude_m: f64,
    /// Ground distance L from S to D, m.
    pub(crate) l_m: f64,
}

impl Links {
    /// The mission's link models; `None` only if `fso.average_to_peak` is 0.5 or outside (0, 1)
    /// (validation rejects that).
    pub fn from_mission(m: &Mission) -> Option<Links> {
        let f = &m.fso;
        let r = &m.rf;
        Some(Links {
            fso: FsoLink::new(
                f.visibility_km,
                f.wavelength_nm,
                f.bandwidth_hz,
                f.asnr_db,
                f.average_to_peak,
            )?,
            rf: RfLink::new(
                r.bandwidth_hz,
                r.reference_snr_db,
                r.path_loss_exponent,
                (r.los_c, r.los_d, r.nlos_kappa),
                r.los_elevation_deg,
                m.site.altitude_m,
            ),
            altitude_m: m.site.altitude_m,
            l_m: m.destination_distance_m(),
        })
    }

    /// |q_R − q_S| (3-D), m.
    pub(crate) fn dist_s(&self, x: f64, y: f64) -> f64 {
        (x * x + y * y + self.altitude_m * self.altitude_m).sqrt()
    }

    /// |q_D − q_R|² (3-D), m².
    pub(crate) fn dist2_d(&self, x: f64, y: f64) -> f64 {
        let dx = x - self.l_m;
        dx * dx + y * y + self.altitude_m * self.altitude_m
    }

    /// Exact R_FSO with the UAV at (x, y), bit/s.
    pub fn r_fso(&self, x: f64, y: f64) -> f64 {
        self.fso.rate(self.dist_s(x, y))
    }

    /// Exact R_RF with the UAV at (x, y), bit/s.
    pub fn r_rf(&self, x: f64, y: f64) -> f64 {
        self.rf.rate(self.dist2_d(x, y))
    }

    /// The FSO/RF rate-balance point on the segment S–D: the x in [0, L] that maximises
    /// min(R_FSO, R_RF) (R_FSO falls and R_RF rises along the segment, so it is the crossing
    /// when there is one, otherwise an end), m.
    pub fn balance_point_m(&self) -> f64 {
        let g = |x: f64| self.r_fso(x, 0.0) - self.r_rf(x, 0.0);
        if g(0.0) <= 0.0 {
            return 0.0;
        }
        if g(self.l_m) >= 0.0 {
            return self.l_m;
        }
        let (mut lo, mut hi) = (0.0, self.l_m);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if g(mid) > 0.0 {
                lo = mid
            } else {
                hi = mid
            }
        }
        0.5 * (lo + hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_links(vis: f64) -> Links {
        let mut m = Mission::from_toml_str(include_str!("../../missions/paper-default.toml"))
            .expect("bundled mission is valid");
        m.fso.visibility_km = vis;
        Links::from_mission(&m).unwrap()
    }

    #[test]
    fn paper_static_figure_and_balance_point() {
        let l = paper_links(0.8);
        let xb = l.balance_point_m();
        assert!((xb - 1568.0).abs() < 1.0, "balance point {xb}");
        // The paper's Table: static relaying at x_s = 1568 m gives 2.0203e7 bit/s.
        let r = l.r_fso(1568.0, 0.0).min(l.r_rf(1568.0, 0.0));
        assert!((r / 2.0203e7 - 1.0).abs() < 5e-5, "{r}");
    }

    #[test]
    fn balance_point_moves_toward_s_as_visibility_falls() {
        let xs: Vec<f64> = [2.0, 0.8, 0.5, 0.2]
            .iter()
            .map(|&v| paper_links(v).balance_point_m())
            .collect();
        assert!(xs.windows(2).all(|w| w[1] < w[0]), "{xs:?}");
    }
}
