//! The mission protocol, vehicle side driven, as explicit state machines with an async driver.
//!
//! Rooms: [`upload`](UploadMachine) and [`download`](DownloadMachine) are pure state machines
//! (`step(event) -> actions`, no socket, no clock: timer expiries are events), so every path is
//! unit-tested without a network; `driver` runs one over a [`Link`] (timers, I/O, reboot
//! detection); `verify` knows what each autopilot stores and reports; `error` is the one
//! [`MissionError`]. This file is the async API: [`upload`], [`download`], [`clear`],
//! [`set_current`].
//!
//! Upload, beyond the MAVLink spec's client (and MAVSDK's, QGC's, MAVProxy's):
//! - MISSION_COUNT is resent on the short timer until the first request arrives.
//! - Retransmission runs on our own short timer: every `item_timeout` without a new request the
//!   pending item (the one the vehicle asked for last) is resent, followed in order by the ones
//!   after it up to one past the highest sent (`speculative_next`: two items, one more per
//!   timeout, up to 32 while the vehicle answers without progress, 4 while it is silent): ArduPilot stores the item whose seq it waits for whenever it comes and
//!   NACKs any other with a harmless INVALID_SEQUENCE, PX4 ignores out-of-sequence items, so when
//!   the vehicle's request was the datagram lost, the upload moves on without waiting for the
//!   vehicle's own 1 s re-request. Success is ACCEPTED after every item was requested; if the
//!   last item went out in a burst before its request, ACCEPTED counts only after a read-back.
//! - MISSION_REQUEST and MISSION_REQUEST_INT are both answered with MISSION_ITEM_INT; a duplicate
//!   request for the pending item is answered again, older (stale) requests and requests beyond
//!   anything sent + 1 are ignored, as are messages of another mission_type.
//! - INVALID_SEQUENCE NACKs are tolerated (ArduPilot sends them for duplicated items); every
//!   other MAV_MISSION_RESULT ends the upload with its own error variant.
//! - The retry budget counts silence, not loss: a step fails when nothing of this transfer was
//!   heard from the vehicle for `(retries + 1)` × its passive timeout (count/ack timeout, the
//!   spec's 1500 ms), while resends go out every `item_timeout` meanwhile. A 30 %-lossy link
//!   therefore slows the upload down but does not end it; a silent vehicle ends it in bounded
//!   time. An overall deadline bounds everything.
//! - A lost final ACK is settled by reading the mission back; a vehicle reboot mid-upload is
//!   detected (time_boot_ms going backwards) and the upload restarted from MISSION_COUNT.
//! - Success is ACCEPTED after every item was requested, then (by default) a download compared
//!   item by item within the encoding's precision (ArduPilot: seq 0 is home and is skipped).

// ArduPilot requests items with the deprecated MISSION_REQUEST, and MISSION_SET_CURRENT is the
// fallback for vehicles without MAV_CMD_DO_SET_MISSION_CURRENT: both must be spoken here.
#![allow(deprecated)]

mod download;
mod driver;
mod error;
mod rtt;
mod upload;
mod upload_window;
mod verify;

pub use download::{DownloadMachine, Downloaded};
pub use error::{MissionError, PreviousMission, Step};
pub use rtt::RttEstimator;
pub use upload::{AckState, UploadMachine, UploadOutcome, SILENT_BURST, SPECULATION_WINDOW};
pub use upload_window::SendWindow;
pub use verify::{compare_missions, confirms_current, next_nav};

use super::transport::{recv_before, Link, LinkError};
use crate::autopilot::Autopilot;
use ::mavlink::dialects::common::{
    MavCmd, MavMessage, MavMissionResult, MavMissionType, MavResult, MISSION_CLEAR_ALL_DATA,
    MISSION_ITEM_INT_DATA, MISSION_SET_CURRENT_DATA,
};
use driver::{drive, relevant, target_of};
use std::time::Duration;

/// First resend of MISSION_COUNT / MISSION_REQUEST_LIST before any round trip is measured
/// (doubled per resend, twice at most, up to the item timeout). A repeated COUNT before any item restarts the
/// transfer at seq 0 on ArduPilot and PX4, and on an in-order link every copy arrives before
/// item 0, so an early resend costs one request at most.
pub const FIRST_ANSWER_TIMER: Duration = Duration::from_millis(50);

/// Timeouts, retry budget and options of the mission protocol.
#[derive(Debug, Clone)]
pub struct UploadConfig {
    /// Passive wait for the first request after MISSION_COUNT (and for MISSION_COUNT after
    /// MISSION_REQUEST_LIST), the unit of that step's silence budget. Spec default 1500 ms.
    /// COUNT itself is resent every `item_timeout` meanwhile.
    pub count_timeout: Duration,
    /// Passive wait for the final MISSION_ACK, and the unit of the silence budget while items
    /// flow. Spec default 1500 ms.
    pub ack_timeout: Duration,
    /// Resend period of the pending item (upload) or of outstanding requests (download).
    /// Spec default 250 ms. With `adaptive_timeout`, the ceiling of the measured timeout.
    pub item_timeout: Duration,
    /// Resend on the measured round trip instead of the fixed `item_timeout`: smoothed RTT +
    /// 4 x its variation (TCP's RTO, from request/response pairs sent once), at least
    /// `min_item_timeout`, doubled per timeout in a row, at most `item_timeout`.
    pub adaptive_timeout: bool,
    /// Floor of the adaptive item timeout. Default 20 ms.
    pub min_item_timeout: Duration,
    /// A step fails after `(retries + 1)` passive timeouts without any message of this transfer
    /// from the vehicle. Spec default 5.
    pub retries: u32,
    /// Overall bound of one call (upload including its verification, or a download). `None`:
    /// 30 s + 0.5 s per item.
    pub deadline: Option<Duration>,
    /// Download the mission after the upload and compare it item by item.
    pub verify: bool,
    /// On a resend, also send the items after the pending one, up to one past the highest sent
    /// and at most [`SPECULATION_WINDOW`] in all (see the module notes).
    pub speculative_next: bool,
    /// Outstanding MISSION_REQUEST_INTs during a download.
    pub download_window: u16,
    /// Most items an upload keeps in flight ahead of the vehicle's request (the adaptive
    /// window's maximum, see [`SendWindow`]); 1 = one item per request. Default 32.
    pub upload_window: u16,
    /// Uploads restarted after a detected vehicle reboot before giving up.
    pub max_restarts: u32,
    pub mission_type: MavMissionType,
    /// How long to wait for the target's HEARTBEAT if the link has not seen it yet.
    pub target_timeout: Duration,
}

impl Default for UploadConfig {
    fn default() -> Self {
        Self {
            count_timeout: Duration::from_millis(1500),
            ack_timeout: Duration::from_millis(1500),
            item_timeout: Duration::from_millis(250),
            adaptive_timeout: true,
            min_item_timeout: Duration::from_millis(20),
            retries: 5,
            deadline: None,
            verify: true,
            speculative_next: true,
            download_window: 8,
            upload_window: 32,
            max_restarts: 2,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            target_timeout: Duration::from_secs(5),
        }
    }
}

impl UploadConfig {
    /// The item timer to arm: measured from `rtt`, doubled per timeout in a row (`backoff`),
    /// when [`Self::adaptive_timeout`] is on, else the fixed `item_timeout`.
    pub(crate) fn item_timer(&self, rtt: &RttEstimator, backoff: u32) -> Duration {
        if self.adaptive_timeout {
            rtt.timer(self.min_item_timeout, self.item_timeout, backoff)
        } else {
            self.item_timeout
        }
    }

    /// Checks every field; errors name the field and the allowed range.
    pub fn validate(&self) -> Result<(), MissionError> {
        let check = |field: &'static str, d: Duration| {
            if d < Duration::from_millis(1) || d > Duration::from_secs(600) {
                Err(MissionError::BadConfig {
                    field,
                    value: format!("{d:?}"),
                    allowed: "1 ms ..= 600 s",
                })
            } else {
                Ok(())
            }
        };
        check("count_timeout", self.count_timeout)?;
        check("ack_timeout", self.ack_timeout)?;
        check("item_timeout", self.item_timeout)?;
        if self.min_item_timeout < Duration::from_millis(1)
            || self.min_item_timeout > self.item_timeout
        {
            return Err(MissionError::BadConfig {
                field: "min_item_timeout",
                value: format!("{:?}", self.min_item_timeout),
                allowed: "1 ms ..= item_timeout",
            });
        }
        check("target_timeout", self.target_timeout)?;
        if let Some(d) = self.deadline {
            if d < Duration::from_millis(10) || d > Duration::from_secs(86_400) {
                return Err(MissionError::BadConfig {
                    field: "deadline",
                    value: format!("{d:?}"),
                    allowed: "10 ms ..= 24 h",
                });
            }
        }
        if self.retries > 1000 {
            return Err(MissionError::BadConfig {
                field: "retries",
                value: self.retries.to_string(),
                allowed: "0 ..= 1000",
            });
        }
        if self.download_window == 0 || self.download_window > 64 {
            return Err(MissionError::BadConfig {
                field: "download_window",
                value: self.download_window.to_string(),
                allowed: "1 ..= 64",
            });
        }
        if self.upload_window == 0 || self.upload_window > 64 {
            return Err(MissionError::BadConfig {
                field: "upload_window",
                value: self.upload_window.to_string(),
                allowed: "1 ..= 64",
            });
        }
        if self.max_restarts > 10 {
            return Err(MissionError::BadConfig {
                field: "max_restarts",
                value: self.max_restarts.to_string(),
                allowed: "0 ..= 10",
            });
        }
        Ok(())
    }

    /// The overall deadline for a transfer of `items` items.
    pub fn deadline_for(&self, items: usize) -> Duration {
        self.deadline
            .unwrap_or(Duration::from_secs(30) + Duration::from_millis(500) * items as u32)
    }

    /// How often COUNT / REQUEST_LIST are resent while waiting for the first answer: the short
    /// timer (a duplicate COUNT before any item restarts the transfer at seq 0 on ArduPilot and
    /// PX4, so it is harmless), never slower than the passive timeout.
    pub(crate) fn resend_period(&self) -> Duration {
        self.item_timeout.min(self.count_timeout)
    }

    /// The upload's send-window maximum.
    pub(crate) fn window_max(&self) -> u16 {
        self.upload_window
    }

    /// When to resend MISSION_COUNT / MISSION_REQUEST_LIST the `tries`-th time: on the
    /// measured round trip if there is one (a restarted upload, a read-back after its upload),
    /// else from [`FIRST_ANSWER_TIMER`] doubled per resend; never above [`Self::resend_period`].
    pub(crate) fn first_answer_timer(&self, rtt: &RttEstimator, tries: u32) -> Duration {
        let ceiling = self.resend_period();
        if !self.adaptive_timeout {
            return ceiling;
        }
        // Doubled twice at most: COUNT and REQUEST_LIST are small, and at 30 % loss each way
        // half the round trips fail, so longer waits are the common case, not congestion.
        let tries = tries.min(2);
        if rtt.samples() > 0 {
            return rtt.timer(self.min_item_timeout, ceiling, tries);
        }
        (FIRST_ANSWER_TIMER * (1u32 << tries))
            .max(self.min_item_timeout)
            .min(ceiling)
    }

    pub(crate) fn silence_budget(&self, passive: Duration) -> Duration {
        passive * (self.retries + 1)
    }
}

/// Input of a state machine.
#[derive(Debug, Clone, Copy)]
pub enum Event<'a> {
    Start,
    /// The timer last armed expired.
    Timeout,
    /// A message from the target autopilot, addressed to us (or broadcast).
    Message(&'a MavMessage),
    /// The vehicle rebooted (its time_boot_ms went backwards).
    Rebooted,
}

/// Output of a state machine.
#[derive(Debug)]
#[allow(clippy::large_enum_variant)] // short-lived, one per event: boxing buys nothing
pub enum Action<T> {
    Send(MavMessage),
    /// (Re)arm the single timer; replaces the previous one.
    Arm(Duration),
    Finish(Result<T, MissionError>),
}

/// What an upload did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct UploadReport {
    pub items: usize,
    /// Wall time of the upload and its verification.
    pub seconds: f64,
    /// Seconds of the upload alone (MISSION_COUNT to the final ACK).
    pub upload_seconds: f64,
    /// Messages resent (COUNT, items, download requests).
    pub retries: u32,
    /// The vehicle's mission was downloaded and matched what was sent.
    pub verified: bool,
    /// The final ACK's opaque_id (0: the vehicle gives none, e.g. ArduPilot).
    pub opaque_id: u32,
    pub ack: AckState,
    pub(crate) nacks_tolerated: u32,
    pub restarts: u32,
}

/// Uploads `items` (seq 0..n-1) to the link's target, then (if `cfg.verify`, and always when
/// the final ACK was lost) downloads and compares them.
pub async fn upload(
    link: &Link,
    items: &[MISSION_ITEM_INT_DATA],
    cfg: &UploadConfig,
) -> Result<UploadReport, MissionError> {
    cfg.validate()?;
    let t0 = tokio::time::Instant::now();
    let target = target_of(link, cfg).await?;
    let autopilot = Autopilot::from_mav(target.autopilot);
    let tgt = (target.system, target.component);
    let mut machine = UploadMachine::new(items, tgt, autopilot, cfg)?;
    let deadline = cfg.deadline_for(items.len());
    let mut rx = link.subscribe();
    let outcome = drive(link, tgt, &mut machine, &mut rx, deadline, t0).await?;
    let upload_seconds = t0.elapsed().as_secs_f64();
    let mut retries = outcome.resends;
    let mut verified = false;
    if cfg.verify || outcome.ack == AckState::Missing || outcome.verify_required {
        let mut dm = DownloadMachine::new(tgt, cfg)?;
        dm.seed_rtt(machine.rtt());
        // After an ACCEPTED the vehicle holds the new mission; after a lost ACK, who knows.
        let after = if outcome.ack == AckState::Accepted {
            PreviousMission::Replaced
        } else {
            machine.previous()
        };
        let got = drive(link, tgt, &mut dm, &mut rx, deadline, t0)
            .await
            .map_err(|e| e.with_previous(after))?;
        retries += got.resends;
        // No ACK and a different mission on the vehicle: it may hold a partial one.
        let prev_if_missing = |e: MissionError| match outcome.ack {
            AckState::Missing => e.with_previous(machine.previous()),
            AckState::Accepted => e,
        };
        compare_missions(machine.items(), &got.items, autopilot).map_err(prev_if_missing)?;
        verified = true;
    }
    Ok(UploadReport {
        items: items.len(),
        seconds: t0.elapsed().as_secs_f64(),
        upload_seconds,
        retries,
        verified,
        opaque_id: outcome.opaque_id,
        ack: outcome.ack,
        nacks_tolerated: outcome.nacks_tolerated,
        restarts: outcome.restarts,
    })
}

/// Downloads the mission the target holds.
pub async fn download(
    link: &Link,
    cfg: &UploadConfig,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, MissionError> {
    download_full(link, cfg).await.map(|d| d.items)
}

/// Downloads the mission the target holds, with its opaque_id and the resend count.
pub async fn download_full(link: &Link, cfg: &UploadConfig) -> Result<Downloaded, MissionError> {
    cfg.validate()?;
    let t0 = tokio::time::Instant::now();
    let target = target_of(link, cfg).await?;
    let tgt = (target.system, target.component);
    let mut dm = DownloadMachine::new(tgt, cfg)?;
    let mut rx = link.subscribe();
    // The count is unknown before the listing: bound by the default for 1000 items.
    let deadline = cfg.deadline_for(1000);
    drive(link, tgt, &mut dm, &mut rx, deadline, t0).await
}

/// Clears the mission (MISSION_CLEAR_ALL, resent on timeout, until MISSION_ACK). ArduPilot
/// refuses while in AUTO (MAV_MISSION_ERROR); upload an empty or one-item mission over it instead.
pub async fn clear(link: &Link, cfg: &UploadConfig) -> Result<(), MissionError> {
    cfg.validate()?;
    let target = target_of(link, cfg).await?;
    let tgt = (target.system, target.component);
    let mut rx = link.subscribe();
    let msg = MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: tgt.0,
        target_component: tgt.1,
        mission_type: cfg.mission_type,
    });
    let link_err = |source| MissionError::Link {
        step: Step::Clear,
        source,
    };
    for attempt in 0..=cfg.retries {
        link.send(&msg).await.map_err(link_err)?;
        let end = tokio::time::Instant::now() + cfg.ack_timeout;
        while let Some(r) = recv_before(&mut rx, end).await.map_err(link_err)? {
            if !relevant(link, tgt, &r) {
                continue;
            }
            if let MavMessage::MISSION_ACK(a) = &r.1 {
                if a.mission_type != cfg.mission_type {
                    continue;
                }
                return match a.mavtype {
                    MavMissionResult::MAV_MISSION_ACCEPTED => Ok(()),
                    res => Err(MissionError::rejected(
                        Step::Clear,
                        res,
                        None,
                        PreviousMission::Intact,
                    )),
                };
            }
        }
        tracing::debug!("MISSION_CLEAR_ALL attempt {} unanswered", attempt + 1);
    }
    Err(MissionError::Timeout {
        step: Step::Clear,
        seq: None,
        silent: cfg.ack_timeout * (cfg.retries + 1),
        resends: cfg.retries,
        previous: PreviousMission::Intact,
    })
}

/// Makes `seq` the current item; see `set_current_in`. Without the mission at hand, an
/// ArduPilot vehicle's confirmation is any MISSION_CURRENT at or after `seq` sent after its
/// COMMAND_ACK (it reports the NAV command it now flies, see [`confirms_current`]).
pub async fn set_current(link: &Link, seq: u16, cfg: &UploadConfig) -> Result<(), MissionError> {
    set_current_in(link, None, seq, cfg).await.map(|_| ())
}

/// Makes `seq` the current item: MAV_CMD_DO_SET_MISSION_CURRENT (falling back to the older
/// MISSION_SET_CURRENT message when the command is unsupported or unanswered, as on PX4 1.14),
/// confirmed only by a MISSION_CURRENT that [`confirms_current`]. `mission`, when given, is
/// what the vehicle holds; it makes ArduPilot's confirmation exact. Returns the seq the vehicle
/// reports current (ArduPilot: the NAV command at or after `seq`).
pub(crate) async fn set_current_in(
    link: &Link,
    mission: Option<&[MISSION_ITEM_INT_DATA]>,
    seq: u16,
    cfg: &UploadConfig,
) -> Result<u16, MissionError> {
    cfg.validate()?;
    let target = target_of(link, cfg).await?;
    let tgt = (target.system, target.component);
    let autopilot = Autopilot::from_mav(target.autopilot);
    let link_err = |source| MissionError::Link {
        step: Step::SetCurrent,
        source,
    };
    let mut rx = link.subscribe();
    let r = link
        .command_long(
            MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT,
            [f32::from(seq), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            cfg.ack_timeout,
            cfg.retries,
        )
        .await;
    let use_legacy = match r {
        Ok(MavResult::MAV_RESULT_ACCEPTED) => false,
        Ok(MavResult::MAV_RESULT_UNSUPPORTED) | Err(LinkError::CommandTimeout { .. }) => true,
        Ok(other) => {
            return Err(MissionError::Protocol {
                step: Step::SetCurrent,
                detail: format!("vehicle answered {other:?} for item {seq}"),
                previous: PreviousMission::Replaced,
            })
        }
        Err(e) => return Err(link_err(e)),
    };
    let legacy = MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
        seq,
        target_system: tgt.0,
        target_component: tgt.1,
    });
    // On the command path, MISSION_CURRENTs queued before the COMMAND_ACK tell the old state.
    let mut acked = use_legacy;
    for _ in 0..=cfg.retries {
        if use_legacy {
            link.send(&legacy).await.map_err(link_err)?;
        }
        let end = tokio::time::Instant::now() + cfg.ack_timeout;
        while let Some(r) = recv_before(&mut rx, end).await.map_err(link_err)? {
            if r.0.system_id != u32::from(tgt.0) {
                continue;
            }
            match &r.1 {
                MavMessage::COMMAND_ACK(a)
                    if a.command == MavCmd::MAV_CMD_DO_SET_MISSION_CURRENT
                        && a.result == MavResult::MAV_RESULT_ACCEPTED
                        && link.is_for_us(a.target_system, a.target_component) =>
                {
                    acked = true;
                }
                MavMessage::MISSION_CURRENT(c)
                    if acked && confirms_current(autopilot, mission, seq, !use_legacy, c.seq) =>
                {
                    return Ok(c.seq);
                }
                _ => {}
            }
        }
        if !use_legacy {
            // ACCEPTED but no MISSION_CURRENT yet: keep waiting, the command stands.
            acked = true;
            continue;
        }
    }
    Err(MissionError::Timeout {
        step: Step::SetCurrent,
        seq: Some(seq),
        silent: cfg.ack_timeout * (cfg.retries + 1),
        resends: if use_legacy { cfg.retries } else { 0 },
        previous: PreviousMission::Replaced,
    })
}

#[cfg(test)]
mod tests;
