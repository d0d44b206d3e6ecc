//! The vehicle's home position, for checks before a mission is sent: HOME_POSITION (requested
//! with MAV_CMD_REQUEST_MESSAGE), else GPS_GLOBAL_ORIGIN, else the first GLOBAL_POSITION_INT
//! (a vehicle on the ground sits at its home). Bounded in time; knows nothing of the paper.

use super::transport::{Link, LinkError};
use ::mavlink::dialects::common::{MavCmd, MavMessage, HOME_POSITION_DATA};
use ::mavlink::MessageData as _;
use std::time::Duration;

/// Which message gave the home.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum HomeSource {
    /// The first GLOBAL_POSITION_INT with a fix (the least exact: the vehicle's position).
    GlobalPosition,
    GpsGlobalOrigin,
    HomePosition,
}

impl HomeSource {
    /// The message's name.
    pub fn message(self) -> &'static str {
        match self {
            HomeSource::HomePosition => "HOME_POSITION",
            HomeSource::GpsGlobalOrigin => "GPS_GLOBAL_ORIGIN",
            HomeSource::GlobalPosition => "GLOBAL_POSITION_INT",
        }
    }
}

/// The vehicle's home: WGS-84 degrees, metres above MSL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleHome {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_msl_m: f64,
    pub from: HomeSource,
}

/// A position in 1e-7 degrees and millimetres, if it is one (in range, not the (0, 0) that
/// autopilots send before they have a fix).
fn position(lat_e7: i32, lon_e7: i32, alt_mm: i32, from: HomeSource) -> Option<VehicleHome> {
    let (lat, lon) = (f64::from(lat_e7) * 1e-7, f64::from(lon_e7) * 1e-7);
    if (lat_e7, lon_e7) == (0, 0) || lat.abs() > 90.0 || lon.abs() > 180.0 {
        return None;
    }
    Some(VehicleHome {
        lat_deg: lat,
        lon_deg: lon,
        alt_msl_m: f64::from(alt_mm) * 1e-3,
        from,
    })
}

/// The home a message gives, if it is one of the three.
pub(crate) fn home_from_message(msg: &MavMessage) -> Option<VehicleHome> {
    match msg {
        MavMessage::HOME_POSITION(h) => position(
            h.latitude,
            h.longitude,
            h.altitude,
            HomeSource::HomePosition,
        ),
        MavMessage::GPS_GLOBAL_ORIGIN(o) => position(
            o.latitude,
            o.longitude,
            o.altitude,
            HomeSource::GpsGlobalOrigin,
        ),
        MavMessage::GLOBAL_POSITION_INT(g) => position(
            g.lat,
            g.lon,
            g.alt - g.relative_alt,
            HomeSource::GlobalPosition,
        ),
        _ => None,
    }
}

/// Waits up to `timeout` for the vehicle's home. HOME_POSITION ends the wait at once; the
/// lesser sources are kept and the best one is returned after `grace` (or at the timeout).
/// `Ok(None)`: nothing within `timeout`.
pub async fn vehicle_home(
    link: &Link,
    timeout: Duration,
    grace: Duration,
) -> Result<Option<VehicleHome>, LinkError> {
    let target = link.target().ok_or(LinkError::NoTarget {
        which: String::new(),
        timeout: Duration::ZERO,
    })?;
    let mut rx = link.subscribe();
    let start = tokio::time::Instant::now();
    let deadline = start + timeout;
    let grace_end = start + grace.min(timeout);
    // HOME_POSITION on request; its COMMAND_ACK is not needed (PX4 streams it anyway).
    let request = link.command_long(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [HOME_POSITION_DATA::ID as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        Duration::from_millis(500),
        2,
    );
    tokio::pin!(request);
    let mut requested = false;
    let mut best: Option<VehicleHome> = None;
    loop {
        let wake = if best.is_some() { grace_end } else { deadline };
        tokio::select! {
            r = &mut request, if !requested => {
                requested = true;
                if let Err(e) = r {
                    tracing::debug!(error = %e, "HOME_POSITION request not acknowledged");
                }
            }
            m = rx.recv() => match m {
                Ok(m) => {
                    let (h, msg) = &*m;
                    if h.system_id != u32::from(target.system) || h.component_id != target.component {
                        continue;
                    }
                    if let Some(home) = home_from_message(msg) {
                        if home.from == HomeSource::HomePosition {
                            return Ok(Some(home));
                        }
                        if best.is_none_or(|b| home.from > b.from) {
                            best = Some(home);
                        }
                    }
                }
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                Err(tokio::sync::broadcast::error::RecvError::Closed) => {
                    return Err(LinkError::Closed("link dropped".into()));
                }
            },
            _ = tokio::time::sleep_until(wake) => return Ok(best),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::mavlink::dialects::common::{
        GLOBAL_POSITION_INT_DATA, GPS_GLOBAL_ORIGIN_DATA, HOME_POSITION_DATA,
    };

    #[test]
    fn each_message_gives_its_home() {
        let h = home_from_message(&MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: -353632620,
            longitude: 1491652370,
            altitude: 584_000,
            ..Default::default()
        }))
        .unwrap();
        assert_eq!(h.from, HomeSource::HomePosition);
        assert!((h.lat_deg + 35.363262).abs() < 1e-9 && (h.lon_deg - 149.165237).abs() < 1e-9);
        assert!((h.alt_msl_m - 584.0).abs() < 1e-9);
        let o = home_from_message(&MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
            latitude: 10,
            longitude: 20,
            altitude: 0,
            ..Default::default()
        }))
        .unwrap();
        assert_eq!(o.from, HomeSource::GpsGlobalOrigin);
        // GLOBAL_POSITION_INT: the altitude of home is alt - relative_alt.
        let g = home_from_message(&MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            lat: 456950000,
            lon: -1188410000,
            alt: 470_000,
            relative_alt: 20_000,
            ..Default::default()
        }))
        .unwrap();
        assert_eq!(g.from, HomeSource::GlobalPosition);
        assert!((g.alt_msl_m - 450.0).abs() < 1e-9);
        // No fix and out-of-range values are not a home.
        assert!(home_from_message(&MavMessage::GLOBAL_POSITION_INT(Default::default())).is_none());
        assert!(
            home_from_message(&MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                latitude: 950_000_000,
                longitude: 1,
                ..Default::default()
            }))
            .is_none()
        );
        assert!(HomeSource::HomePosition > HomeSource::GpsGlobalOrigin);
        assert!(HomeSource::GpsGlobalOrigin > HomeSource::GlobalPosition);
    }
}
