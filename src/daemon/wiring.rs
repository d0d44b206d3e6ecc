//! The daemon's calls into the mission builder and the mission protocol, in one place.

use super::replan::ActivePlan;
use crate::autopilot::Autopilot;
use crate::config::{Geodetic, Mission};
use crate::mavlink::mission::{self, UploadConfig};
use crate::mavlink::transport::Link;
use crate::mission::geo::LocalFrame;
use crate::mission::legs::LegKinematics;
use crate::mission::limits::{HomeInPlan, VehicleLimits};
use crate::mission::waypoints::{build_mission, MissionOptions, MissionPlan};
use mavlink::dialects::common::MavCmd;

/// A mission built from a plan, with what the daemon needs to know about it.
#[derive(Debug, Clone)]
pub struct MissionItems {
    pub mission: MissionPlan,
    /// Mission time of the plan's time 0.
    pub(crate) t0_s: f64,
    /// Seq of the NAV_TAKEOFF item, if the mission has one.
    pub takeoff_seq: Option<u16>,
    /// Seq of the start waypoint (the plan's position at its time 0, the first NAV_WAYPOINT).
    pub(crate) start_seq: Option<u16>,
}

impl MissionItems {
    /// Number of mission items.
    pub fn len(&self) -> usize {
        self.mission.items.len()
    }
    /// Whether the mission has no item.
    pub fn is_empty(&self) -> bool {
        self.mission.items.is_empty()
    }
    /// Seq of the item to make current at mission time `tau`.
    pub fn item_to_fly_next(&self, tau: f64) -> u16 {
        self.mission.next_seq(tau - self.t0_s)
    }
}

/// Builds the mission for `plan` from mission time `from_tau` on, relative altitudes to `home`,
/// its legs timed with `kinematics` ([`PlanChecks::kinematics`]).
pub fn build_items(
    plan: &ActivePlan,
    mission: &Mission,
    fw: Autopilot,
    home: Geodetic,
    with_takeoff: bool,
    from_tau: f64,
    kinematics: LegKinematics,
) -> Result<MissionItems, String> {
    let opts = MissionOptions {
        autopilot: fw,
        takeoff: with_takeoff,
        tolerance_m: mission.mission.tolerance_m,
        home,
        start_s: (from_tau - plan.t0_s).max(0.0),
        kinematics,
    };
    let mp = build_mission(&plan.plan, &opts).map_err(|e| e.to_string())?;
    crate::mission::wpl::check_items(&mp.items).map_err(|e| e.to_string())?;
    let start_seq = mp.waypoints.first().map(|w| w.seq);
    let takeoff_seq = mp
        .items
        .iter()
        .position(|i| i.command == MavCmd::MAV_CMD_NAV_TAKEOFF)
        .map(|i| i as u16);
    Ok(MissionItems {
        mission: mp,
        t0_s: plan.t0_s,
        takeoff_seq,
        start_seq,
    })
}

/// What an upload reported.
#[derive(Debug, Clone)]
pub struct Uploaded {
    pub items: usize,
    pub seconds: f64,
    pub verified: bool,
}

/// The protocol settings the daemon uses: the spec's defaults, verification on for the first
/// upload. In-flight re-plans skip the read-back (the ACK after every item was requested is
/// the proof; a lost final ACK is still settled by reading back) to keep the switch fast.
pub fn upload_config(verify: bool) -> UploadConfig {
    UploadConfig {
        verify,
        ..UploadConfig::default()
    }
}

/// Reads the vehicle's limits and mission kinematics from its parameters
/// ([`crate::mission::limits::param_names`]: every name requested at once, the unanswered asked
/// again, bounded by `PARAM_TIMEOUT × (PARAM_RETRIES + 1)`). Names the vehicle does not answer
/// leave that limit unchecked, with a warning. `run` and `upload` both read them so.
pub async fn read_vehicle_limits(
    link: &Link,
    fw: Autopilot,
) -> Result<VehicleLimits, crate::mavlink::params::ParamError> {
    use crate::mavlink::params;
    let set = params::read_params(
        link,
        fw,
        &crate::mission::limits::param_names(fw),
        params::PARAM_TIMEOUT,
        params::PARAM_RETRIES,
    )
    .await?;
    if !set.missing.is_empty() {
        tracing::warn!(missing = ?set.missing, "parameters not answered by the vehicle: those limits are not checked");
    }
    Ok(VehicleLimits::from_params(fw, &set.values))
}

/// What every plan is checked against before it is flown, beside the dry run's own checks:
/// the vehicle's limits read from its parameters (None: not read, `--vehicle-limits ignore`)
/// and where its home is (for the fence; None until home is known).
#[derive(Debug, Clone, Default)]
pub struct PlanChecks {
    pub limits: Option<VehicleLimits>,
    pub home: Option<HomeInPlan>,
}

impl PlanChecks {
    /// How the vehicle flies mission legs: read with its limits, else `fw`'s defaults.
    pub fn kinematics(&self, fw: Autopilot) -> LegKinematics {
        self.limits
            .as_ref()
            .map_or(LegKinematics::default_for(fw), |l| l.kinematics)
    }

    /// The checks with home at `home` for `mission` (local frame `frame`): its position in the
    /// plan's frame and the flight height above it.
    pub(crate) fn with_home(&self, mission: &Mission, frame: &LocalFrame, home: &Geodetic) -> Self {
        PlanChecks {
            limits: self.limits.clone(),
            home: Some(HomeInPlan::of(mission, frame, home)),
        }
    }
}

/// The checks every plan passes before it is flown (initial plan, re-plan, mission or stream):
/// the dry run's own — V_max / A_max at every slot and setpoint, the dynamics residual — then
/// the vehicle's own speed, acceleration, tilt and fence limits ([`PlanChecks`]).
/// Returns what the plan uses of the vehicle's limits (None when they were not read).
pub fn check_plan(
    plan: &crate::trajectory::Plan,
    checks: &PlanChecks,
) -> Result<Option<crate::mission::limits::LimitsUsed>, Refused> {
    crate::mission::export::check_flyable(plan).map_err(|e| Refused::Flyable(e.to_string()))?;
    checks
        .limits
        .as_ref()
        .map(|l| {
            crate::mission::limits::check_plan(plan, l, checks.home)
                .map_err(|e| Refused::Limits(e.to_string()))
        })
        .transpose()
}

/// Why [`check_plan`] refused a plan.
#[derive(Debug, Clone, thiserror::Error)]
pub enum Refused {
    /// The dry run's checks (V_max / A_max at slots and setpoints, dynamics).
    #[error("{0}")]
    Flyable(String),
    /// The vehicle's own limits or fence.
    #[error("{0}")]
    Limits(String),
}

impl From<Refused> for super::DaemonError {
    fn from(r: Refused) -> Self {
        match r {
            Refused::Flyable(e) => super::DaemonError::Plan(e),
            Refused::Limits(e) => super::DaemonError::Limits(e),
        }
    }
}

/// What the vehicle may hold after an upload was cut midway (by a stop or a takeover).
pub(crate) fn held_after_cut(fw: Autopilot) -> String {
    match fw {
        Autopilot::Px4 => "its previous mission (PX4 keeps it until an upload completes)".into(),
        Autopilot::Ardupilot => {
            "possibly a mix of the previous and the new mission (ArduPilot writes items in place)"
                .into()
        }
    }
}

/// Uploads a whole mission (and verifies it by reading it back if `verify`).
pub async fn upload(
    link: &Link,
    items: &MissionItems,
    verify: bool,
) -> Result<Uploaded, mission::MissionError> {
    let r = mission::upload(link, &items.mission.items, &upload_config(verify)).await?;
    Ok(Uploaded {
        items: r.items,
        seconds: r.seconds,
        verified: r.verified,
    })
}

/// Makes `seq` current (MAV_CMD_DO_SET_MISSION_CURRENT, confirmed by MISSION_CURRENT).
pub async fn set_current(link: &Link, seq: u16) -> Result<(), mission::MissionError> {
    mission::set_current(link, seq, &upload_config(false)).await
}

/// MAV_CMD_MISSION_START (all items): ArduCopter armed in AUTO on the ground takes off with
/// it; in flight it resumes a stopped mission at its current item and leaves a running one
/// alone.
pub async fn resume_mission(link: &Link) -> Result<(), crate::mavlink::guided::CommandError> {
    crate::mavlink::guided::command_accepted(
        link,
        "mission start",
        (MavCmd::MAV_CMD_MISSION_START, [0.0; 7]),
    )
    .await
}

/// The geography check of `skyrelay upload`, for the daemon: `Ok(distance_m)` when the
/// mission's S is within `site.max_home_distance_m` of the vehicle's `home` (`from`: the
/// message that gave it), else the refusal naming both positions and the distance.
pub fn check_home(mission: &Mission, home: &Geodetic, from: &str) -> Result<f64, String> {
    crate::mission::home_check::check_home_distance(
        &mission.site.source,
        home,
        from,
        mission.site.max_home_distance_m,
    )
    .map_err(|e| e.to_string())
}
