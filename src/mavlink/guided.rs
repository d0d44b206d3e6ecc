//! Commands and setpoints: arming, mode changes (ArduPilot Copter custom modes, PX4 main/sub
//! modes), takeoff, message rates, and SET_POSITION_TARGET_LOCAL_NED setpoints.
//! Knows nothing of the paper.

use super::telemetry::{classify, Heartbeat, Telemetry};
use super::transport::{Link, LinkError};
use crate::autopilot::Autopilot;
use mavlink::dialects::common::MavResult;
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavModeFlag, PositionTargetTypemask,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{broadcast, watch};

/// The flight modes the daemon commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FlightMode {
    /// ArduPilot AUTO (3) / PX4 AUTO.MISSION (4/4).
    Mission,
    /// ArduPilot GUIDED (4) / PX4 OFFBOARD (6).
    Guided,
    /// ArduPilot BRAKE (17) / PX4 AUTO.LOITER (4/3).
    Brake,
    /// ArduPilot LOITER (5) / PX4 AUTO.LOITER (4/3).
    Loiter,
}

pub(crate) const ARDUCOPTER_AUTO: u32 = 3;
pub(crate) const ARDUCOPTER_GUIDED: u32 = 4;
pub(crate) const ARDUCOPTER_LOITER: u32 = 5;
pub(crate) const ARDUCOPTER_BRAKE: u32 = 17;
pub(crate) const PX4_MAIN_AUTO: u32 = 4;
pub(crate) const PX4_MAIN_OFFBOARD: u32 = 6;
pub(crate) const PX4_SUB_AUTO_LOITER: u32 = 3;
pub(crate) const PX4_SUB_AUTO_MISSION: u32 = 4;

/// HEARTBEAT.custom_mode for a mode: ArduPilot's mode number, or PX4's packed
/// `(main << 16) | (sub << 24)`.
pub fn custom_mode(fw: Autopilot, mode: FlightMode) -> u32 {
    match (fw, mode) {
        (Autopilot::Ardupilot, FlightMode::Mission) => ARDUCOPTER_AUTO,
        (Autopilot::Ardupilot, FlightMode::Guided) => ARDUCOPTER_GUIDED,
        (Autopilot::Ardupilot, FlightMode::Brake) => ARDUCOPTER_BRAKE,
        (Autopilot::Ardupilot, FlightMode::Loiter) => ARDUCOPTER_LOITER,
        (Autopilot::Px4, FlightMode::Mission) => {
            (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_MISSION << 24)
        }
        (Autopilot::Px4, FlightMode::Guided) => PX4_MAIN_OFFBOARD << 16,
        (Autopilot::Px4, FlightMode::Brake | FlightMode::Loiter) => {
            (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_LOITER << 24)
        }
    }
}

/// Does this HEARTBEAT show the vehicle in `mode`?
pub fn in_mode(fw: Autopilot, hb: &Heartbeat, mode: FlightMode) -> bool {
    if !hb.custom_mode_enabled {
        return false;
    }
    match fw {
        Autopilot::Ardupilot => hb.custom_mode == custom_mode(fw, mode),
        // PX4: compare main and sub (OFFBOARD has no sub mode; ignore the low 16 bits).
        Autopilot::Px4 => {
            let want = custom_mode(fw, mode);
            let main = |m: u32| (m >> 16) & 0xff;
            let sub = |m: u32| (m >> 24) & 0xff;
            main(hb.custom_mode) == main(want)
                && (main(want) == PX4_MAIN_OFFBOARD || sub(hb.custom_mode) == sub(want))
        }
    }
}

/// MAV_CMD_COMPONENT_ARM_DISARM parameters (p1 = 1 arm / 0 disarm; never forced).
pub(crate) fn arm_params(arm: bool) -> (MavCmd, [f32; 7]) {
    (
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [if arm { 1.0 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// MAV_CMD_DO_SET_MODE parameters: p1 = CUSTOM_MODE_ENABLED, p2 = ArduPilot mode or PX4 main
/// mode, p3 = PX4 sub mode.
pub fn set_mode_params(fw: Autopilot, mode: FlightMode) -> (MavCmd, [f32; 7]) {
    let base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
    let cm = custom_mode(fw, mode);
    let (p2, p3) = match fw {
        Autopilot::Ardupilot => (cm as f32, 0.0),
        Autopilot::Px4 => (((cm >> 16) & 0xff) as f32, ((cm >> 24) & 0xff) as f32),
    };
    (
        MavCmd::MAV_CMD_DO_SET_MODE,
        [base, p2, p3, 0.0, 0.0, 0.0, 0.0],
    )
}

/// MAV_CMD_NAV_TAKEOFF to `alt_rel_m` above home (p7); position and yaw unchanged (NaN).
pub(crate) fn takeoff_params(alt_rel_m: f32) -> (MavCmd, [f32; 7]) {
    (
        MavCmd::MAV_CMD_NAV_TAKEOFF,
        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, alt_rel_m],
    )
}

/// MAV_CMD_SET_MESSAGE_INTERVAL: message `id` at `hz` (interval in µs).
pub(crate) fn message_interval_params(id: u32, hz: f32) -> (MavCmd, [f32; 7]) {
    let us = if hz > 0.0 { 1e6 / hz } else { -1.0 };
    (
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [id as f32, us, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
}

/// Position + velocity + acceleration feed-forward, yaw and yaw rate ignored: 3072 =
/// YAW_IGNORE (1024) | YAW_RATE_IGNORE (2048), FORCE_SET (512) clear so the acceleration is
/// an acceleration.
pub(crate) const TYPE_MASK_PVA: u16 = 3072;

/// One SET_POSITION_TARGET_LOCAL_NED setpoint in MAV_FRAME_LOCAL_NED (relative to the EKF
/// origin): position, velocity and acceleration feed-forward (type_mask 3072). Accepted as
/// position + velocity + acceleration by ArduCopter 4.5 (GUIDED) and PX4 1.14 (OFFBOARD; its
/// POSITION_TARGET_LOCAL_NED echo shows all three used); both SITLs flown with it.
/// Drag compensation, where the airframe's drag is known, goes into `acc_ned` before this
/// (`crate::mission::setpoints::feed_forward_accel`).
pub fn setpoint(
    target: (u8, u8),
    time_boot_ms: u32,
    pos_ned: [f64; 3],
    vel_ned: [f64; 3],
    acc_ned: [f64; 3],
) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: pos_ned[0] as f32,
        y: pos_ned[1] as f32,
        z: pos_ned[2] as f32,
        vx: vel_ned[0] as f32,
        vy: vel_ned[1] as f32,
        vz: vel_ned[2] as f32,
        afx: acc_ned[0] as f32,
        afy: acc_ned[1] as f32,
        afz: acc_ned[2] as f32,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_truncate(TYPE_MASK_PVA),
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    })
}

/// Why a confirmed command failed.
#[derive(Debug, thiserror::Error)]
pub enum CommandError {
    #[error("{step}: {source}")]
    Link {
        step: &'static str,
        #[source]
        source: LinkError,
    },
    #[error("{step}: the vehicle answered {result:?}")]
    Refused {
        step: &'static str,
        result: MavResult,
    },
    #[error(
        "arm: the vehicle answered MAV_RESULT_TEMPORARILY_REJECTED {attempts} times; its \
         reasons: {reasons}"
    )]
    ArmRejected { attempts: u32, reasons: String },
    #[error("{step}: accepted, but the vehicle's HEARTBEAT did not show it within {timeout:?}")]
    NotConfirmed {
        step: &'static str,
        timeout: Duration,
    },
}

/// COMMAND_LONG timeout per attempt and retries (the spec's 1500 ms, 3 resends).
pub(crate) const COMMAND_TIMEOUT: Duration = Duration::from_millis(1500);
pub(crate) const COMMAND_RETRIES: u32 = 3;

/// Sends a command and requires MAV_RESULT_ACCEPTED.
pub(crate) async fn command_accepted(
    link: &Link,
    step: &'static str,
    (command, params): (MavCmd, [f32; 7]),
) -> Result<(), CommandError> {
    let result = link
        .command_long(command, params, COMMAND_TIMEOUT, COMMAND_RETRIES)
        .await
        .map_err(|source| CommandError::Link { step, source })?;
    if result == MavResult::MAV_RESULT_ACCEPTED {
        Ok(())
    } else {
        Err(CommandError::Refused { step, result })
    }
}

/// The target's STATUSTEXTs already queued on `rx` (received since it subscribed); waits for
/// nothing.
fn status_texts(
    link: &Link,
    rx: &mut broadcast::Receiver<super::transport::Received>,
) -> Vec<String> {
    let Some(target) = link.target() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    loop {
        match rx.try_recv() {
            Ok(m) => {
                let (h, msg) = &*m;
                if let Some(Telemetry::StatusText { text, .. }) =
                    classify(h, msg, target.system, target.component)
                {
                    out.push(text.trim().to_string());
                }
            }
            Err(broadcast::error::TryRecvError::Lagged(_)) => continue,
            Err(_) => return out,
        }
    }
}

/// Waits until a HEARTBEAT of the target satisfies `pred`, up to `timeout`.
pub(crate) async fn wait_heartbeat(
    link: &Link,
    timeout: Duration,
    mut pred: impl FnMut(&Heartbeat) -> bool,
) -> Option<Heartbeat> {
    let target = link.target()?;
    let mut rx = link.subscribe();
    let wait = async {
        loop {
            match rx.recv().await {
                Ok(m) => {
                    let (h, msg) = &*m;
                    if let Some(Telemetry::Heartbeat(hb)) =
                        classify(h, msg, target.system, target.component)
                    {
                        if pred(&hb) {
                            return Some(hb);
                        }
                    }
                }
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => return None,
            }
        }
    };
    tokio::time::timeout(timeout, wait).await.ok().flatten()
}

/// How long a mode change or arming may take to show in the HEARTBEAT (it comes at 1 Hz).
pub(crate) const CONFIRM_TIMEOUT: Duration = Duration::from_secs(5);

/// Sets a flight mode: MAV_CMD_DO_SET_MODE accepted, then a HEARTBEAT in that mode.
pub async fn set_mode(link: &Link, fw: Autopilot, mode: FlightMode) -> Result<(), CommandError> {
    let step = match mode {
        FlightMode::Mission => "set mode AUTO/MISSION",
        FlightMode::Guided => "set mode GUIDED/OFFBOARD",
        FlightMode::Brake => "set mode BRAKE",
        FlightMode::Loiter => "set mode LOITER",
    };
    command_accepted(link, step, set_mode_params(fw, mode)).await?;
    wait_heartbeat(link, CONFIRM_TIMEOUT, |hb| in_mode(fw, hb, mode))
        .await
        .map(|_| ())
        .ok_or(CommandError::NotConfirmed {
            step,
            timeout: CONFIRM_TIMEOUT,
        })
}

/// Arming attempts while the vehicle answers MAV_RESULT_TEMPORARILY_REJECTED ("valid, but
/// cannot be executed at this time; retrying later should work", MAVLink common.xml), and
/// the pause between them. PX4 1.14 answers every denied arming so (Commander: TRANSITION_DENIED),
/// e.g. for a health check that has not yet come good. Seen on its SIH on a loaded 2-core
/// machine right after a mission upload: "Preflight Fail: No valid data from Baro 0 /
/// Compass 0" (the simulator starved of CPU) for more than 3 s; 10 attempts bound it at ~12 s.
pub(crate) const ARM_ATTEMPTS: u32 = 10;
pub(crate) const ARM_RETRY_PAUSE: Duration = Duration::from_millis(1000);

/// Arms: MAV_CMD_COMPONENT_ARM_DISARM accepted, then an armed HEARTBEAT. A temporary
/// rejection is retried up to `ARM_ATTEMPTS` times, `ARM_RETRY_PAUSE` apart; the
/// vehicle's STATUSTEXTs meanwhile (its reasons) are logged and go into the final error.
pub async fn arm(link: &Link) -> Result<(), CommandError> {
    let step = "arm";
    let mut attempt = 1;
    loop {
        let mut rx = link.subscribe();
        let result = command_accepted(link, step, arm_params(true)).await;
        match result {
            Err(CommandError::Refused {
                result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                ..
            }) => {
                tokio::time::sleep(Duration::from_millis(100)).await;
                let reasons = status_texts(link, &mut rx).join("; ");
                if attempt >= ARM_ATTEMPTS {
                    return Err(CommandError::ArmRejected {
                        attempts: attempt,
                        reasons: if reasons.is_empty() {
                            "no STATUSTEXT on this link (PX4 1.14 sends its texts only to \
                             links where a ground station's HEARTBEAT is heard)"
                                .into()
                        } else {
                            reasons
                        },
                    });
                }
                tracing::warn!(
                    attempt,
                    of = ARM_ATTEMPTS,
                    reasons = %reasons,
                    "arming temporarily rejected; retrying in {ARM_RETRY_PAUSE:?}"
                );
                tokio::time::sleep(ARM_RETRY_PAUSE).await;
                attempt += 1;
            }
            other => {
                other?;
                break;
            }
        }
    }
    wait_heartbeat(link, CONFIRM_TIMEOUT, |hb| hb.armed)
        .await
        .map(|_| ())
        .ok_or(CommandError::NotConfirmed {
            step,
            timeout: CONFIRM_TIMEOUT,
        })
}

/// Commands a hold: BRAKE, else LOITER (ArduPilot); AUTO.LOITER (PX4).
pub async fn hold(link: &Link, fw: Autopilot) -> Result<FlightMode, CommandError> {
    match set_mode(link, fw, FlightMode::Brake).await {
        Ok(()) => Ok(FlightMode::Brake),
        Err(e) if fw == Autopilot::Ardupilot => {
            tracing::warn!(error = %e, "BRAKE refused, trying LOITER");
            set_mode(link, fw, FlightMode::Loiter)
                .await
                .map(|()| FlightMode::Loiter)
        }
        Err(e) => Err(e),
    }
}

/// One setpoint in the vehicle's LOCAL_NED frame (relative to its EKF origin).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SetpointNed {
    pub pos: [f64; 3],
    pub vel: [f64; 3],
    pub acc: [f64; 3],
}

impl SetpointNed {
    /// Zero-velocity, zero-acceleration hold at `pos`.
    pub fn hold(pos: [f64; 3]) -> Self {
        SetpointNed {
            pos,
            vel: [0.0; 3],
            acc: [0.0; 3],
        }
    }
    fn is_finite(&self) -> bool {
        self.pos
            .iter()
            .chain(&self.vel)
            .chain(&self.acc)
            .all(|x| x.is_finite())
    }
}

/// What the stream sends: a function of the stream clock (seconds since the stream's epoch).
pub(crate) type SetpointSource = Arc<dyn Fn(f64) -> SetpointNed + Send + Sync>;

/// Counters of a setpoint stream.
#[derive(Debug, Default)]
pub(crate) struct StreamStats {
    pub sent: AtomicU64,
    pub(crate) send_errors: AtomicU64,
    pub(crate) non_finite_skipped: AtomicU64,
}

/// Streams SET_POSITION_TARGET_LOCAL_NED at `hz` from whatever source `source` holds at each
/// tick (swapping the source switches plans at the next setpoint). Ends when the source's
/// sender is dropped. A non-finite setpoint is never sent (the previous one is repeated).
/// The stream clock is `now()` − `epoch` (the caller's clock: the wall, or a virtual clock
/// that follows the autopilot's); the ticks are on the wall.
pub(crate) async fn stream_setpoints(
    link: Link,
    hz: f64,
    epoch: tokio::time::Instant,
    now: Arc<dyn Fn() -> tokio::time::Instant + Send + Sync>,
    mut source: watch::Receiver<SetpointSource>,
    stats: Arc<StreamStats>,
) {
    let Some(target) = link.target() else {
        tracing::error!("setpoint stream: no target");
        return;
    };
    let period = Duration::from_secs_f64(1.0 / hz.clamp(0.1, 100.0));
    let mut tick = tokio::time::interval(period);
    let mut last: Option<SetpointNed> = None;
    loop {
        tick.tick().await;
        if source.has_changed().is_err() {
            return; // sender dropped
        }
        let t = now().saturating_duration_since(epoch).as_secs_f64();
        let f = source.borrow_and_update().clone();
        let mut sp = f(t);
        if !sp.is_finite() {
            stats.non_finite_skipped.fetch_add(1, Ordering::Relaxed);
            match last {
                Some(l) => sp = l,
                None => continue,
            }
        }
        last = Some(sp);
        let ms = (t * 1000.0).clamp(0.0, u32::MAX as f64) as u32;
        let msg = setpoint(
            (target.system, target.component),
            ms,
            sp.pos,
            sp.vel,
            sp.acc,
        );
        match link.send(&msg).await {
            Ok(()) => stats.sent.fetch_add(1, Ordering::Relaxed),
            Err(e) => {
                tracing::warn!(error = %e, "setpoint send failed");
                stats.send_errors.fetch_add(1, Ordering::Relaxed)
            }
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::MavAutopilot;
    use mavlink::dialects::common::MavType;

    fn hb(custom: u32) -> Heartbeat {
        Heartbeat {
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            armed: true,
            custom_mode_enabled: true,
            custom_mode: custom,
        }
    }

    #[test]
    fn ardupilot_and_px4_mode_numbers() {
        let (c, p) = set_mode_params(Autopilot::Ardupilot, FlightMode::Guided);
        assert_eq!(c, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!(&p[..3], &[1.0, 4.0, 0.0]);
        let (_, p) = set_mode_params(Autopilot::Ardupilot, FlightMode::Mission);
        assert_eq!(p[1], 3.0);
        let (_, p) = set_mode_params(Autopilot::Px4, FlightMode::Mission);
        assert_eq!(&p[..3], &[1.0, 4.0, 4.0]);
        let (_, p) = set_mode_params(Autopilot::Px4, FlightMode::Guided);
        assert_eq!(&p[..3], &[1.0, 6.0, 0.0]);
    }

    #[test]
    fn heartbeat_mode_decoding() {
        let ap = |m| Heartbeat {
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            ..hb(m)
        };
        assert!(in_mode(Autopilot::Ardupilot, &ap(4), FlightMode::Guided));
        assert!(!in_mode(Autopilot::Ardupilot, &ap(3), FlightMode::Guided));
        // PX4 AUTO.MISSION = main 4, sub 4.
        assert!(in_mode(
            Autopilot::Px4,
            &hb((4 << 16) | (4 << 24)),
            FlightMode::Mission
        ));
        assert!(!in_mode(
            Autopilot::Px4,
            &hb((4 << 16) | (3 << 24)),
            FlightMode::Mission
        ));
        assert!(in_mode(Autopilot::Px4, &hb(6 << 16), FlightMode::Guided));
        let mut h = hb(6 << 16);
        h.custom_mode_enabled = false;
        assert!(!in_mode(Autopilot::Px4, &h, FlightMode::Guided));
    }

    #[test]
    fn setpoint_uses_pva_mask_and_local_ned() {
        match setpoint(
            (1, 1),
            5,
            [1.0, 2.0, -100.0],
            [3.0, 4.0, 0.0],
            [0.5, 0.0, 0.0],
        ) {
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
                assert_eq!(s.type_mask.bits(), 3072);
                assert!(!s
                    .type_mask
                    .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_FORCE_SET));
                assert!(s
                    .type_mask
                    .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE));
                assert_eq!(s.time_boot_ms, 5);
                assert_eq!(s.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
                assert_eq!((s.x, s.y, s.z, s.vx, s.afx), (1.0, 2.0, -100.0, 3.0, 0.5));
            }
            _ => unreachable!(),
        }
        let (_, p) = message_interval_params(33, 10.0);
        assert_eq!(&p[..2], &[33.0, 100_000.0]);
    }
}
