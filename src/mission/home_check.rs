//! Is the mission where the vehicle is? `upload` and `run` refuse a mission whose backhaul
//! terminal S is farther than `site.max_home_distance_m` from the vehicle's home: a mission
//! file for another site (Oregon flown from a vehicle in Australia) must never be flown.

use crate::config::Geodetic;

/// WGS-84 mean Earth radius (IUGG R1), metres.
const MEAN_EARTH_RADIUS_M: f64 = 6_371_008.8;

/// Horizontal great-circle distance between two positions (haversine formula on the mean
/// radius, within 0.5 % of the ellipsoidal distance), metres. Altitudes are ignored.
pub(crate) fn ground_distance_m(a: &Geodetic, b: &Geodetic) -> f64 {
    let (p1, p2) = (a.lat_deg.to_radians(), b.lat_deg.to_radians());
    let dp = p2 - p1;
    let dl = (b.lon_deg - a.lon_deg).to_radians();
    let h = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
    // clamp (not min, which drops a NaN) keeps a non-finite position's distance NaN.
    2.0 * MEAN_EARTH_RADIUS_M * h.sqrt().clamp(0.0, 1.0).asin()
}

/// A mission refused because its S is too far from the vehicle's home.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error(
    "the mission's S ({:.6}, {:.6}) is {:.0} m from the vehicle's home ({:.6}, {:.6}, from {}): \
     allowed at most site.max_home_distance_m = {:.0} m (is this the mission for this vehicle?)",
    s.lat_deg, s.lon_deg, distance_m, home.lat_deg, home.lon_deg, home_from, max_m
)]
pub struct TooFarFromHome {
    /// The mission's S.
    pub s: Geodetic,
    pub home: Geodetic,
    /// Which message gave the home (HOME_POSITION, GPS_GLOBAL_ORIGIN, GLOBAL_POSITION_INT).
    pub home_from: String,
    pub distance_m: f64,
    pub max_m: f64,
}

/// Checks S against the vehicle's home: `Ok(distance_m)` when within `max_m` (an infinite
/// `max_m` accepts any home), else [`TooFarFromHome`] naming both positions and the distance.
/// A non-finite position (which telemetry never passes on) is refused too.
pub fn check_home_distance(
    source: &Geodetic,
    home: &Geodetic,
    home_from: &str,
    max_m: f64,
) -> Result<f64, TooFarFromHome> {
    let d = ground_distance_m(source, home);
    if d <= max_m || (max_m == f64::INFINITY && !d.is_nan()) {
        return Ok(d);
    }
    Err(TooFarFromHome {
        s: *source,
        home: *home,
        home_from: home_from.to_string(),
        distance_m: d,
        max_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g(lat: f64, lon: f64) -> Geodetic {
        Geodetic {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: 0.0,
        }
    }

    #[test]
    fn distances_match_known_values() {
        // One degree of latitude: 111.2 km on the mean sphere.
        let d = ground_distance_m(&g(0.0, 0.0), &g(1.0, 0.0));
        assert!((d - 111_195.0).abs() < 10.0, "{d}");
        // One degree of longitude at 60 deg N: half of it.
        let d = ground_distance_m(&g(60.0, 10.0), &g(60.0, 11.0));
        assert!((d - 55_597.0).abs() < 50.0, "{d}");
        // Antipodes: half the circumference, no NaN.
        let d = ground_distance_m(&g(10.0, 20.0), &g(-10.0, -160.0));
        assert!(
            (d - std::f64::consts::PI * MEAN_EARTH_RADIUS_M).abs() < 1.0,
            "{d}"
        );
        assert_eq!(ground_distance_m(&g(45.0, 7.0), &g(45.0, 7.0)), 0.0);
        // Across the antimeridian: short.
        let d = ground_distance_m(&g(0.0, 179.999), &g(0.0, -179.999));
        assert!(d < 300.0, "{d}");
    }

    #[test]
    fn oregon_mission_refused_for_an_australian_home() {
        let s = g(45.6950, -118.8410); // missions/paper-default.toml
        let home = g(-35.363262, 149.165237); // ArduPilot SITL's CMAC
        let e = check_home_distance(&s, &home, "HOME_POSITION", 5000.0).unwrap_err();
        let msg = e.to_string();
        for part in [
            "45.695000",
            "-118.841000",
            "-35.363262",
            "149.165237",
            "HOME_POSITION",
            "site.max_home_distance_m = 5000 m",
        ] {
            assert!(msg.contains(part), "{part} missing: {msg}");
        }
        assert!(e.distance_m > 12_000_000.0, "{}", e.distance_m);
        // inf turns the check off.
        assert!(check_home_distance(&s, &home, "HOME_POSITION", f64::INFINITY).is_ok());
    }

    #[test]
    fn nearby_home_accepted_with_its_distance() {
        let s = g(-35.363262, 149.165237);
        let home = g(-35.36, 149.165237); // ~363 m north
        let d = check_home_distance(&s, &home, "GLOBAL_POSITION_INT", 5000.0).unwrap();
        assert!((d - 362.9).abs() < 1.0, "{d}");
        assert!(check_home_distance(&s, &home, "x", 300.0).is_err());
        let nan = g(f64::NAN, 0.0);
        assert!(check_home_distance(&s, &nan, "x", f64::INFINITY).is_err());
    }
}
