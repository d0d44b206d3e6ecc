//! The dry run's `note` line: why the modelled mission-mode flight strays beyond
//! `mission.tolerance_m`, and the vehicle parameters a dry run can be given.

use super::Exports;
use crate::autopilot::Autopilot;
use crate::mission::legs::LegKinematics;

/// Why the modelled mission-mode flight of `ex` strays beyond `mission.tolerance_m`, for the
/// dry run's summary, first of: the plan's speed or acceleration beyond the parameters the
/// legs were modelled with (`vehicle`'s, else the autopilot's defaults; `run` checks a plan
/// against the vehicle's own values of the same parameters); its speed above the fastest leg
/// the autopilot's mission is commanded ([`LegKinematics::command_cap`]); else the modelled
/// vehicle's own start, stops and turns. `None` within the tolerance.
pub fn mission_mode_note(ex: &Exports, vehicle: Option<&DryRunVehicle>) -> Option<String> {
    let mp = &ex.mission;
    if mp.worst_deviation_m <= mp.tolerance_m {
        return None;
    }
    let params = match (vehicle, mp.autopilot) {
        (Some(v), _) => format!("the parameters in {}", v.source),
        (None, Autopilot::Ardupilot) => "ArduCopter 4.5.7's default parameters".to_string(),
        (None, Autopilot::Px4) => "PX4 1.14's default parameters".to_string(),
    };
    let [(speed_name, speed), (accel_name, accel)] = ex.kinematics.horizontal_params()?;
    let used = &ex.limits;
    let over = |x: f64, cap: f64| x > cap * (1.0 + 1e-9);
    let mut beyond = Vec::new();
    if over(used.max_speed_mps, speed) {
        beyond.push(format!(
            "speed {:.3} m/s > {speed_name} {speed:.3} m/s",
            used.max_speed_mps
        ));
    }
    if over(used.max_accel_mps2, accel) {
        beyond.push(format!(
            "acceleration {:.3} m/s² > {accel_name} {accel:.3} m/s²",
            used.max_accel_mps2
        ));
    }
    let worst = mp.worst_deviation_m;
    if !beyond.is_empty() {
        return Some(format!(
            "the plan is beyond {params} ({}), so mission mode, modelled with them, strays \
             {worst:.3} m from it; `run` reads the vehicle's own and refuses such a plan in \
             either mode (exit 4), or plans within them with `--vehicle-limits clamp`",
            beyond.join(", ")
        ));
    }
    if let Some((cap_name, cap)) = ex.kinematics.command_cap() {
        if over(used.max_speed_mps, cap) {
            return Some(format!(
                "mission mode, modelled with {params}, commands its legs at most {cap_name} = \
                 {cap:.3} m/s (faster, PX4 1.14 brakes before every waypoint), below the plan's \
                 {:.3} m/s, and strays {worst:.3} m from it; lower vehicle.v_max_mps to {cap:.3} \
                 m/s for mission mode, or fly guided mode",
                used.max_speed_mps
            ));
        }
    }
    let jerk = ex.kinematics.jerk().map_or(String::new(), |(name, j)| {
        format!("; its jerk {name} {j:.3} m/s³")
    });
    Some(format!(
        "mission mode, modelled with {params}, strays {worst:.3} m from the plan at t = {:.1} s \
         (how the autopilot starts, stops and turns{jerk}); guided mode's setpoints follow the \
         plan",
        mp.worst_deviation_t_s
    ))
}

/// A vehicle's own parameters for a dry run (read from a parameter file): the mission's legs
/// are modelled with its kinematics, and the summary says where they came from.
#[derive(Debug, Clone)]
pub struct DryRunVehicle {
    pub kinematics: LegKinematics,
    /// Where the parameters came from (the file), for the note.
    pub source: String,
    /// One line for the summary: the file and what the plan uses of the vehicle's limits.
    pub summary: String,
}
