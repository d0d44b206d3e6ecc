//! Range checks of a parsed mission: every numeric field against its allowed range, and a
//! failure that names the field, its value and the range.

use super::{ConfigError, Destination, Mission, Scheme};

/// Checks `lo <= value <= hi` (bounds inclusive unless `open_lo`/`open_hi`), and finiteness
/// unless `hi` is infinite.
fn check(
    field: &str,
    value: f64,
    lo: f64,
    hi: f64,
    open_lo: bool,
    open_hi: bool,
) -> Result<(), ConfigError> {
    let lo_ok = if open_lo { value > lo } else { value >= lo };
    let hi_ok = if open_hi { value < hi } else { value <= hi };
    let finite_ok = value.is_finite() || (value == f64::INFINITY && hi == f64::INFINITY);
    if lo_ok && hi_ok && finite_ok && !value.is_nan() {
        return Ok(());
    }
    let fmt_b = |b: f64| {
        if b.is_infinite() {
            if b > 0.0 { "inf" } else { "-inf" }.to_string()
        } else {
            format!("{b}")
        }
    };
    Err(ConfigError::OutOfRange {
        field: field.to_string(),
        value: format!("{value}"),
        allowed: format!(
            "{}{}, {}{}",
            if open_lo { "(" } else { "[" },
            fmt_b(lo),
            fmt_b(hi),
            if open_hi { ")" } else { "]" }
        ),
    })
}

/// `lo <= v <= hi`, finite.
fn closed(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    check(field, v, lo, hi, false, false)
}
/// `0 < v <= hi`, finite.
fn positive(field: &str, v: f64, hi: f64) -> Result<(), ConfigError> {
    check(field, v, 0.0, hi, true, false)
}

impl Mission {
    /// Checks every field against its allowed range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.name.trim().is_empty() {
            return Err(ConfigError::Invalid {
                field: "name".into(),
                message: "must not be empty".into(),
            });
        }
        let s = &self.site;
        closed("site.source.lat_deg", s.source.lat_deg, -90.0, 90.0)?;
        closed("site.source.lon_deg", s.source.lon_deg, -180.0, 180.0)?;
        closed("site.source.alt_m", s.source.alt_m, -500.0, 9000.0)?;
        match s.destination {
            Destination::Relative {
                distance_m,
                bearing_deg,
            } => {
                positive("site.destination.distance_m", distance_m, 20_000.0)?;
                closed("site.destination.bearing_deg", bearing_deg, -360.0, 360.0)?;
            }
            Destination::Absolute(g) => {
                closed("site.destination.lat_deg", g.lat_deg, -90.0, 90.0)?;
                closed("site.destination.lon_deg", g.lon_deg, -180.0, 180.0)?;
                closed("site.destination.alt_m", g.alt_m, -500.0, 9000.0)?;
            }
        }
        positive("site.altitude_m", s.altitude_m, 5000.0)?;
        check(
            "site.max_home_distance_m",
            s.max_home_distance_m,
            1.0,
            f64::INFINITY,
            false,
            false,
        )?;
        closed("estimates.max_age_s", self.estimates.max_age_s, 0.5, 3600.0)?;

        let v = &self.vehicle;
        positive("vehicle.v_max_mps", v.v_max_mps, 200.0)?;
        positive("vehicle.a_max_mps2", v.a_max_mps2, 100.0)?;
        for (which, st) in [("start", &v.start), ("end", &v.end)] {
            if let Some(st) = st {
                closed(&format!("vehicle.{which}.x_m"), st.x_m, -50_000.0, 50_000.0)?;
                closed(&format!("vehicle.{which}.y_m"), st.y_m, -50_000.0, 50_000.0)?;
                let speed = st.vx_mps.hypot(st.vy_mps);
                closed(
                    &format!("vehicle.{which}.|(vx_mps, vy_mps)|"),
                    speed,
                    0.0,
                    v.v_max_mps,
                )?;
            }
        }

        let h = &self.horizon;
        positive("horizon.slot_s", h.slot_s, 60.0)?;
        check(
            "horizon.duration_s",
            h.duration_s,
            h.slot_s,
            86_400.0,
            false,
            false,
        )?;
        let n = h.duration_s / h.slot_s;
        if (n - n.round()).abs() > 1e-9 * n.max(1.0) {
            return Err(ConfigError::Invalid {
                field: "horizon.duration_s".into(),
                message: format!(
                    "{} s is not a whole number of slots of {} s",
                    h.duration_s, h.slot_s
                ),
            });
        }
        closed(
            "horizon.duration_s / horizon.slot_s",
            n.round(),
            2.0,
            20_000.0,
        )?;

        let f = &self.fso;
        check(
            "fso.visibility_km",
            f.visibility_km,
            0.01,
            100.0,
            false,
            false,
        )?;
        closed("fso.wavelength_nm", f.wavelength_nm, 400.0, 12_000.0)?;
        check("fso.bandwidth_hz", f.bandwidth_hz, 1.0, 1e12, false, false)?;
        closed("fso.asnr_db", f.asnr_db, -30.0, 80.0)?;
        check(
            "fso.average_to_peak",
            f.average_to_peak,
            0.0,
            1.0,
            true,
            true,
        )?;
        if (f.average_to_peak - 0.5).abs() < 1e-12 {
            return Err(ConfigError::OutOfRange {
                field: "fso.average_to_peak".into(),
                value: "0.5".into(),
                allowed: "(0, 0.5) or (0.5, 1): k1 is defined piecewise and not at 0.5".into(),
            });
        }

        let r = &self.rf;
        check("rf.bandwidth_hz", r.bandwidth_hz, 1.0, 1e12, false, false)?;
        closed("rf.reference_snr_db", r.reference_snr_db, -30.0, 80.0)?;
        closed("rf.path_loss_exponent", r.path_loss_exponent, 2.0, 6.0)?;
        positive("rf.los_c", r.los_c, 1000.0)?;
        positive("rf.los_d", r.los_d, 100.0)?;
        positive("rf.nlos_kappa", r.nlos_kappa, 1.0)?;
        positive("rf.los_elevation_deg", r.los_elevation_deg, 90.0)?;

        let b = &self.buffer;
        check(
            "buffer.size_bits",
            b.size_bits,
            0.0,
            f64::INFINITY,
            true,
            false,
        )?;
        if let Some(l) = b.delay_limit_slots {
            check("buffer.delay_limit_slots", l, 0.0, 1e6, true, false)?;
        }
        let cap = if b.size_bits.is_finite() {
            b.size_bits
        } else {
            1e18
        };
        closed("buffer.initial_bits", b.initial_bits, 0.0, cap)?;

        let p = &self.planner;
        if let Some(x) = p.static_x_m {
            closed("planner.static_x_m", x, -50_000.0, 50_000.0)?;
        }
        check(
            "planner.ferry_d1_m",
            p.ferry_d1_m,
            0.0,
            50_000.0,
            false,
            false,
        )?;
        check(
            "planner.ferry_d2_m",
            p.ferry_d2_m,
            0.0,
            50_000.0,
            false,
            false,
        )?;
        closed(
            "planner.max_iterations",
            p.max_iterations as f64,
            1.0,
            10_000.0,
        )?;
        check("planner.tolerance", p.tolerance, 0.0, 1.0, true, true)?;
        if p.scheme == Scheme::DelayLimited && b.delay_limit_slots.is_none() {
            return Err(ConfigError::Invalid {
                field: "buffer.delay_limit_slots".into(),
                message: "planner.scheme = \"delay-limited\" needs a delay limit (slots, > 0)"
                    .into(),
            });
        }

        let m = &self.mission;
        check(
            "mission.tolerance_m",
            m.tolerance_m,
            0.01,
            1000.0,
            false,
            false,
        )?;
        check(
            "mission.setpoint_hz",
            m.setpoint_hz,
            0.1,
            100.0,
            false,
            false,
        )?;

        let q = &self.replan;
        positive("replan.drift_m", q.drift_m, 10_000.0)?;
        closed("replan.drift_hold_s", q.drift_hold_s, 0.0, 3600.0)?;
        check("replan.hysteresis", q.hysteresis, 0.0, 1.0, false, false)?;
        closed("replan.min_interval_s", q.min_interval_s, 0.0, 3600.0)?;
        positive("replan.visibility_rel", q.visibility_rel, 100.0)?;
        positive("replan.snr_db", q.snr_db, 100.0)?;
        closed("replan.refine_gain", q.refine_gain, 0.0, 1.0)?;
        Ok(())
    }
}
