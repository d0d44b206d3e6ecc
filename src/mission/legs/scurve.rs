//! One-dimensional S-curves as ArduPilot's `SCurve` (AP_Math/SCurve.cpp) builds them for a
//! straight leg: speed changes made of raised-cosine jerk pulses (`add_segments_jerk`), and a
//! leg profile of acceleration, speed change, cruise and deceleration (`add_segments`,
//! `set_speed_max`). Closed forms only; pure.

use std::f64::consts::PI;

/// The jerk limits of a path (SCurve `jerk_max`, `snap_max`, `accel_max`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JerkLimits {
    /// Largest jerk, m/s³ (AC_WPNav `_scurve_jerk_max_msss`).
    pub jerk: f64,
    /// Largest snap, m/s⁴ (AC_WPNav `_scurve_snap_max_mssss`).
    pub snap: f64,
    /// Largest acceleration, m/s² (WPNAV_ACCEL).
    pub accel: f64,
}

impl JerkLimits {
    /// SCurve `calculate_path`'s raised-cosine rise time tj = Jm·π / (2·Sm), s.
    fn tj(&self) -> f64 {
        self.jerk * PI / (2.0 * self.snap)
    }
}

/// A speed change v0 → v1: a jerk pulse up to ±`am` (rise `tj`, hold `t2`, fall `tj`), `t4` at
/// ±`am`, the mirror pulse down (SCurve `calculate_path` without its length limit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    pub v0: f64,
    pub v1: f64,
    am: f64,
    jm: f64,
    tj: f64,
    t2: f64,
    t4: f64,
}

impl Ramp {
    /// SCurve `calculate_path`: the times of a change from `v0` to `v1` under `lim`.
    pub fn new(v0: f64, v1: f64, lim: &JerkLimits) -> Ramp {
        let dv = (v1 - v0).abs();
        let tj = lim.tj();
        let (jm, am) = (lim.jerk, lim.accel);
        let none = Ramp {
            v0,
            v1,
            am: 0.0,
            jm: 0.0,
            tj: 0.0,
            t2: 0.0,
            t4: 0.0,
        };
        if dv <= 1e-9 || jm <= 0.0 || am <= 0.0 || tj <= 0.0 {
            return Ramp { v1: v0, ..none };
        }
        let ramp = |am: f64, jm: f64, t2: f64, t4: f64| Ramp {
            am,
            jm,
            tj,
            t2,
            t4,
            ..none
        };
        if am >= jm * tj {
            // Jerk pulses with a hold at Jm ("solution 7": t2, t4 > 0, or "5": t4 = 0).
            let t4 = dv / am - tj - am / jm;
            if t4 >= 0.0 {
                return ramp(am, jm, am / jm - tj, t4);
            }
            let a = 0.5 * jm * (-tj + (tj * tj + 4.0 * dv / jm).sqrt());
            if a >= jm * tj {
                return ramp(a, jm, a / jm - tj, 0.0);
            }
        }
        // Small changes: fixed tj, the jerk lowered to fit ("solution 2" / "0").
        let a = am.min(dv / (2.0 * tj));
        ramp(a, a / tj, 0.0, (dv / a - 2.0 * tj).max(0.0))
    }

    /// Duration, s.
    pub fn duration(&self) -> f64 {
        if self.am <= 0.0 {
            0.0
        } else {
            2.0 * (2.0 * self.tj + self.t2) + self.t4
        }
    }

    /// Distance covered, m (the speed is point-symmetric about the ramp's middle).
    pub fn distance(&self) -> f64 {
        0.5 * (self.v0 + self.v1) * self.duration()
    }

    /// (speed, distance) `t` seconds into the ramp (after it: at v1).
    pub fn at(&self, t: f64) -> (f64, f64) {
        let d = self.duration();
        if t <= 0.0 {
            return (self.v0, 0.0);
        }
        if t >= d {
            return (self.v1, self.distance() + self.v1 * (t - d));
        }
        let sign = if self.v1 >= self.v0 { 1.0 } else { -1.0 };
        let (tj, t2, t4, jm) = (self.tj, self.t2, self.t4, sign * self.jm);
        // Segments of (kind, duration, jerk): 0 rising raised cosine, 1 constant, 2 falling.
        let segs = [
            (0, tj, jm),
            (1, t2, jm),
            (2, tj, jm),
            (1, t4, 0.0),
            (0, tj, -jm),
            (1, t2, -jm),
            (2, tj, -jm),
        ];
        let (mut a, mut v, mut s, mut left) = (0.0, self.v0, 0.0, t);
        for (kind, dur, j) in segs {
            let h = left.min(dur);
            let (a1, v1, s1) = segment(kind, dur, j, h, a, v, s);
            (a, v, s) = (a1, v1, s1);
            left -= h;
            if left <= 0.0 {
                break;
            }
        }
        (v, s)
    }
}

/// SCurve `calc_javp_for_segment_{const,incr,decr}_jerk`: (a, v, s) after `h` seconds of a
/// segment of `dur` seconds and peak jerk `j` from (a, v, s).
fn segment(kind: u8, dur: f64, j: f64, h: f64, a: f64, v: f64, s: f64) -> (f64, f64, f64) {
    // The motion at constant acceleration, the jerk's part added below.
    let (v_a, s_a) = (v + a * h, s + v * h + 0.5 * a * h * h);
    match kind {
        1 => (a + j * h, v_a + 0.5 * j * h * h, s_a + j * h * h * h / 6.0),
        _ if dur <= 0.0 => (a, v, s),
        0 => {
            // j(t) = J/2·(1 − cos(πt/tj))
            let (c, w) = (dur / PI, PI / dur);
            let half = 0.5 * j;
            (
                a + half * (h - c * (w * h).sin()),
                v_a + half * (0.5 * h * h + c * c * ((w * h).cos() - 1.0)),
                s_a + half * (h * h * h / 6.0 - c * c * h + c * c * c * (w * h).sin()),
            )
        }
        _ => {
            // j(t) = J/2·(1 + cos(πt/tj))
            let (c, w) = (dur / PI, PI / dur);
            let half = 0.5 * j;
            (
                a + half * (h + c * (w * h).sin()),
                v_a + half * (0.5 * h * h - c * c * ((w * h).cos() - 1.0)),
                s_a + half * (h * h * h / 6.0 + c * c * h - c * c * c * (w * h).sin()),
            )
        }
    }
}

/// A straight leg's S-curve from rest to rest: accelerate to `accel_to`, change to `cruise`
/// (SCurve's speed-change segments 8–14, where `set_speed_max` puts a new speed once the
/// acceleration has begun), cruise, decelerate to a stop at `length`. Speeds too high for the
/// length are scaled down together until the three ramps fit (`calculate_path`'s L/2 limits).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LegProfile {
    pub length: f64,
    accel: Ramp,
    change: Ramp,
    decel: Ramp,
    cruise_s: f64,
}

impl LegProfile {
    pub fn new(length: f64, accel_to: f64, cruise: f64, lim: &JerkLimits) -> LegProfile {
        let build = |f: f64| {
            let (a, c) = (f * accel_to.max(0.0), f * cruise.max(0.0));
            (
                Ramp::new(0.0, a, lim),
                Ramp::new(a, c, lim),
                Ramp::new(c, 0.0, lim),
            )
        };
        let used = |r: &(Ramp, Ramp, Ramp)| r.0.distance() + r.1.distance() + r.2.distance();
        let length = length.max(0.0);
        let mut r = build(1.0);
        if used(&r) > length {
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..40 {
                let mid = 0.5 * (lo + hi);
                if used(&build(mid)) > length {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            r = build(lo);
        }
        let cruise_v = r.1.v1;
        let cruise_s = if cruise_v > 1e-9 {
            ((length - used(&r)) / cruise_v).max(0.0)
        } else {
            0.0
        };
        LegProfile {
            length,
            accel: r.0,
            change: r.1,
            decel: r.2,
            cruise_s,
        }
    }

    /// SCurve `time_accel_end`: when the acceleration from rest ends, s.
    pub fn accel_end(&self) -> f64 {
        self.accel.duration()
    }

    /// SCurve `time_decel_start`, s.
    pub fn decel_start(&self) -> f64 {
        self.accel.duration() + self.change.duration() + self.cruise_s
    }

    /// SCurve `time_end`, s.
    pub fn end(&self) -> f64 {
        self.decel_start() + self.decel.duration()
    }

    /// Cruise speed after the change, m/s.
    pub fn cruise(&self) -> f64 {
        self.change.v1
    }

    /// Peak speed of the acceleration from rest, m/s.
    pub fn accel_to(&self) -> f64 {
        self.accel.v1
    }

    /// (speed, distance from the leg's start) at `t` seconds of the leg's own time.
    pub fn at(&self, t: f64) -> (f64, f64) {
        if t <= 0.0 {
            return (0.0, 0.0);
        }
        let t1 = self.accel.duration();
        if t < t1 {
            return self.accel.at(t);
        }
        let s1 = self.accel.distance();
        let t2 = t1 + self.change.duration();
        if t < t2 {
            let (v, s) = self.change.at(t - t1);
            return (v, s1 + s);
        }
        let s2 = s1 + self.change.distance();
        let t3 = self.decel_start();
        if t < t3 {
            return (self.cruise(), s2 + self.cruise() * (t - t2));
        }
        if t < self.end() {
            let (v, s) = self.decel.at(t - t3);
            return (v, self.length - self.decel.distance() + s);
        }
        (0.0, self.length)
    }
}
