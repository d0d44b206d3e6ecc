//! Local frame (origin S, x toward D, y left, z up) <-> WGS-84 and NED.
//!
//! The plan's local frame: origin at the backhaul terminal S (`site.source`), x along the
//! bearing from S to D (`Mission::destination_bearing_deg`), y 90° to its left, z up. x and y
//! are coordinates in the plane tangent to the WGS-84 ellipsoid at S (ENU at S, via `map_3d`);
//! z is height above S's ellipsoidal height, i.e. what an altimeter and a MAVLink relative
//! altitude measure, not the tangent-plane "up" (the two differ by the Earth's curvature,
//! d²/2R: 0.3 m at 2 km, 31 m at 20 km). The NED frame "relative to S" uses the same
//! convention: north/east rotated from x/y, down = -z, like ArduPilot's flat-earth LOCAL_NED.

use crate::config::{Geodetic, Mission};
use map_3d::Ellipsoid;

/// The plan's local frame, anchored at S.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    /// S: the frame's origin.
    pub origin: Geodetic,
    /// Bearing of the +x axis, degrees clockwise from north.
    pub bearing_deg: f64,
    /// The UAV's flight height above S, metres (`site.altitude_m`).
    pub altitude_m: f64,
    cos_b: f64,
    sin_b: f64,
}

impl LocalFrame {
    /// A frame at `origin` with +x along `bearing_deg` and the flight height `altitude_m`.
    pub fn new(origin: Geodetic, bearing_deg: f64, altitude_m: f64) -> Self {
        let b = bearing_deg.to_radians();
        LocalFrame {
            origin,
            bearing_deg,
            altitude_m,
            cos_b: b.cos(),
            sin_b: b.sin(),
        }
    }

    /// The frame of a mission: S, the bearing S→D, and the flight height.
    pub fn from_mission(m: &Mission) -> Self {
        Self::new(
            m.site.source,
            m.destination_bearing_deg(),
            m.site.altitude_m,
        )
    }

    /// Local (x, y) → (north, east) relative to S, metres (a rotation).
    pub(crate) fn xy_to_ne(&self, x: f64, y: f64) -> [f64; 2] {
        [
            x * self.cos_b + y * self.sin_b,
            x * self.sin_b - y * self.cos_b,
        ]
    }

    /// (north, east) relative to S → local (x, y), metres.
    pub(crate) fn ne_to_xy(&self, n: f64, e: f64) -> [f64; 2] {
        [
            n * self.cos_b + e * self.sin_b,
            n * self.sin_b - e * self.cos_b,
        ]
    }

    /// Local (x, y, z) → NED relative to S (down = -z).
    pub fn local_to_ned(&self, p: [f64; 3]) -> [f64; 3] {
        let [n, e] = self.xy_to_ne(p[0], p[1]);
        [n, e, -p[2]]
    }

    /// NED relative to S → local (x, y, z).
    pub(crate) fn ned_to_local(&self, ned: [f64; 3]) -> [f64; 3] {
        let [x, y] = self.ne_to_xy(ned[0], ned[1]);
        [x, y, -ned[2]]
    }

    /// A local vector (velocity, acceleration) → NED components.
    pub fn vec_to_ned(&self, v: [f64; 3]) -> [f64; 3] {
        self.local_to_ned(v)
    }

    /// Local (x, y, z) → WGS-84. The horizontal position is the point whose ENU at S is
    /// (e, n, u) with u chosen so that its ellipsoidal height is S's (solved by fixed point,
    /// converging in 2–3 steps); the altitude is S's plus z.
    pub fn local_to_geodetic(&self, p: [f64; 3]) -> Geodetic {
        let [n, e] = self.xy_to_ne(p[0], p[1]);
        let (lat0, lon0, h0) = self.origin_rad();
        // u: the tangent-plane height of the ellipsoidal-height-h0 surface at (e, n).
        let mut u = -(n * n + e * e) / (2.0 * 6_371_000.0);
        let mut lat = lat0;
        let mut lon = lon0;
        for _ in 0..6 {
            let (la, lo, h) = map_3d::enu2geodetic(e, n, u, lat0, lon0, h0, Ellipsoid::WGS84);
            lat = la;
            lon = lo;
            let dh = h - h0;
            u -= dh;
            if dh.abs() < 1e-6 {
                break;
            }
        }
        Geodetic {
            lat_deg: lat.to_degrees(),
            lon_deg: wrap_lon_deg(lon.to_degrees()),
            alt_m: self.origin.alt_m + p[2],
        }
    }

    /// WGS-84 → local (x, y, z): the exact inverse of [`local_to_geodetic`](Self::local_to_geodetic).
    pub fn geodetic_to_local(&self, g: &Geodetic) -> [f64; 3] {
        let (lat0, lon0, h0) = self.origin_rad();
        let (e, n, _u) = map_3d::geodetic2enu(
            g.lat_deg.to_radians(),
            g.lon_deg.to_radians(),
            h0,
            lat0,
            lon0,
            h0,
            Ellipsoid::WGS84,
        );
        let [x, y] = self.ne_to_xy(n, e);
        [x, y, g.alt_m - self.origin.alt_m]
    }

    /// S's position in the NED frame of a vehicle whose LOCAL_NED origin (EKF origin, or home
    /// for the mock) is `local_origin`: the offset to add to NED-relative-to-S positions
    /// (setpoints) so they are in the vehicle's LOCAL_NED. Same convention as
    /// [`local_to_ned`](Self::local_to_ned): horizontal in S's tangent plane, down from heights.
    pub fn origin_offset_ned(&self, local_origin: &Geodetic) -> [f64; 3] {
        let o = self.local_to_ned(self.geodetic_to_local(local_origin));
        [-o[0] + 0.0, -o[1] + 0.0, -o[2] + 0.0]
    }

    /// A planar plan position at the flight height → WGS-84.
    pub fn plan_to_geodetic(&self, x: f64, y: f64) -> Geodetic {
        self.local_to_geodetic([x, y, self.altitude_m])
    }

    fn origin_rad(&self) -> (f64, f64, f64) {
        (
            self.origin.lat_deg.to_radians(),
            self.origin.lon_deg.to_radians(),
            self.origin.alt_m,
        )
    }
}

fn wrap_lon_deg(lon: f64) -> f64 {
    let mut l = lon;
    while l > 180.0 {
        l -= 360.0;
    }
    while l < -180.0 {
        l += 360.0;
    }
    l
}

/// Degrees → degE7 as MISSION_ITEM_INT carries them (nearest integer).
pub(crate) fn deg_to_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames() -> Vec<LocalFrame> {
        vec![
            // Pendleton (the default mission), bearing east.
            LocalFrame::new(
                Geodetic {
                    lat_deg: 45.695,
                    lon_deg: -118.841,
                    alt_m: 450.0,
                },
                90.0,
                100.0,
            ),
            // Southern hemisphere, odd bearing.
            LocalFrame::new(
                Geodetic {
                    lat_deg: -33.75,
                    lon_deg: 151.2,
                    alt_m: 30.0,
                },
                217.3,
                60.0,
            ),
            // High latitude, near the antimeridian.
            LocalFrame::new(
                Geodetic {
                    lat_deg: 64.8,
                    lon_deg: 179.99,
                    alt_m: 0.0,
                },
                10.0,
                120.0,
            ),
        ]
    }

    fn points() -> Vec<[f64; 3]> {
        let mut v = Vec::new();
        for &r in &[0.0, 1.0, 250.0, 2000.0, 7_500.0, 20_000.0] {
            for k in 0..8 {
                let a = k as f64 * std::f64::consts::FRAC_PI_4 + 0.3;
                v.push([r * a.cos(), r * a.sin(), 100.0 + 10.0 * k as f64]);
            }
        }
        v
    }

    #[test]
    fn axes_follow_the_bearing() {
        let f = frames()[0]; // bearing 90: x east, y north (left of east).
        let [n, e] = f.xy_to_ne(10.0, 0.0);
        assert!((n - 0.0).abs() < 1e-12 && (e - 10.0).abs() < 1e-12);
        let [n, e] = f.xy_to_ne(0.0, 10.0);
        assert!((n - 10.0).abs() < 1e-12 && e.abs() < 1e-12);
        let g = f.plan_to_geodetic(1000.0, 0.0);
        assert!(g.lon_deg > f.origin.lon_deg && (g.lat_deg - f.origin.lat_deg).abs() < 1e-6);
        assert!((g.alt_m - 550.0).abs() < 1e-9);
    }

    #[test]
    fn origin_offset_moves_setpoints_into_the_vehicle_frame() {
        let f = frames()[0];
        // Vehicle origin 300 m east and 40 m north of S, 12 m lower.
        let origin = f.local_to_geodetic([300.0, 40.0, -12.0]);
        let off = f.origin_offset_ned(&origin);
        assert!(
            (off[0] - -40.0).abs() < 1e-3 && (off[1] - -300.0).abs() < 1e-3,
            "{off:?}"
        );
        assert!((off[2] - -12.0).abs() < 1e-9, "{off:?}");
        // A point 100 m above S is 112 m above the origin: down = -112.
        let p = f.local_to_ned([0.0, 0.0, 100.0]);
        assert!((p[2] + off[2] - -112.0).abs() < 1e-9);
        assert_eq!(f.origin_offset_ned(&f.origin), [0.0, 0.0, 0.0]);
    }

    #[test]
    fn round_trips_within_0_1_m_out_to_20_km() {
        for f in frames() {
            for p in points() {
                let g = f.local_to_geodetic(p);
                let q = f.geodetic_to_local(&g);
                let err =
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                assert!(err < 1e-3, "{p:?} -> {g:?} -> {q:?}: {err} m");
                let ned = f.local_to_ned(p);
                let back = f.ned_to_local(ned);
                assert!((back[0] - p[0]).abs() < 1e-9 && (back[1] - p[1]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn agrees_with_map_3d_geodetic2ned_within_0_1_m() {
        for f in frames() {
            let (lat0, lon0, h0) = f.origin_rad();
            for p in points() {
                let g = f.local_to_geodetic(p);
                // map_3d's NED at S of the point: horizontal must match ours; its down is the
                // tangent-plane one, ours is height above S: they differ by the curvature drop.
                let (n, e, d) = map_3d::geodetic2ned(
                    g.lat_deg.to_radians(),
                    g.lon_deg.to_radians(),
                    g.alt_m,
                    lat0,
                    lon0,
                    h0,
                    Ellipsoid::WGS84,
                );
                let ours = f.local_to_ned(p);
                let r2 = ours[0] * ours[0] + ours[1] * ours[1];
                // At height z the horizontal ENU coordinates scale by (1 + z/R).
                let scale = 1.0 + p[2] / 6_371_000.0;
                let dn = n - ours[0] * scale;
                let de = e - ours[1] * scale;
                assert!(dn.hypot(de) < 0.1, "{p:?}: horizontal {dn} {de}");
                // The same point at S's height: its map_3d "down" is the curvature drop, which
                // must be about r²/2R; the rest of "down" is our height above S.
                let (_, _, d0) = map_3d::geodetic2ned(
                    g.lat_deg.to_radians(),
                    g.lon_deg.to_radians(),
                    h0,
                    lat0,
                    lon0,
                    h0,
                    Ellipsoid::WGS84,
                );
                let drop = r2 / (2.0 * 6_371_000.0);
                assert!(
                    (d0 - drop).abs() < 0.01 * drop + 1e-6,
                    "{p:?}: drop {d0} vs {drop}"
                );
                assert!(
                    (d - d0 - ours[2]).abs() < 0.1,
                    "{p:?}: down {d} vs {} + {d0}",
                    ours[2]
                );
            }
        }
    }

    #[test]
    fn flat_earth_sanity_within_0_5_percent() {
        // ArduPilot's flat-earth scaling (AP_Math/location.h): 0.011131884502145034 m per
        // 1e-7 degree of latitude; longitude scaled by cos(lat).
        const SCALE: f64 = 0.011131884502145034;
        for f in frames() {
            for p in points() {
                let r = p[0].hypot(p[1]);
                if r < 100.0 {
                    continue;
                }
                let g = f.local_to_geodetic(p);
                let mut dlon = g.lon_deg - f.origin.lon_deg;
                if dlon > 180.0 {
                    dlon -= 360.0;
                } else if dlon < -180.0 {
                    dlon += 360.0;
                }
                let n = (g.lat_deg - f.origin.lat_deg) * 1e7 * SCALE;
                let mid = 0.5 * (g.lat_deg + f.origin.lat_deg);
                let e = dlon * 1e7 * SCALE * mid.to_radians().cos();
                let ours = f.xy_to_ne(p[0], p[1]);
                let err = (n - ours[0]).hypot(e - ours[1]);
                assert!(
                    err < 0.005 * r + 0.5,
                    "{p:?}: flat earth off by {err} m at {r} m"
                );
            }
        }
    }
}
