//! Runs a pure state machine over a [`Link`]: sends its messages, keeps its one timer, feeds it
//! the target's messages and detects a vehicle reboot (time_boot_ms going backwards).

use super::super::transport::{Link, LinkError, Received, Target};
use super::download::{DownloadMachine, Downloaded};
use super::error::{MissionError, Step};
use super::upload::{UploadMachine, UploadOutcome};
use super::{Action, Event, UploadConfig};
use ::mavlink::dialects::common::MavMessage;
use std::time::Duration;
use tokio::sync::broadcast;

/// Tracks the vehicle's boot clock to detect reboots.
#[derive(Debug, Default)]
pub(crate) struct RebootWatch {
    last_boot_ms: Option<u32>,
}

impl RebootWatch {
    /// True when `time_boot_ms` went backwards by more than a second.
    pub(crate) fn observe(&mut self, m: &MavMessage) -> bool {
        let t = match m {
            MavMessage::GLOBAL_POSITION_INT(d) => d.time_boot_ms,
            MavMessage::LOCAL_POSITION_NED(d) => d.time_boot_ms,
            MavMessage::ATTITUDE(d) => d.time_boot_ms,
            MavMessage::SYSTEM_TIME(d) => d.time_boot_ms,
            _ => return false,
        };
        let rebooted = matches!(self.last_boot_ms, Some(last) if t.saturating_add(1000) < last);
        self.last_boot_ms = Some(t);
        rebooted
    }
}

pub(crate) trait Machine {
    type Output;
    fn step_at(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<Self::Output>>;
    fn deadline_error(&self, deadline: Duration) -> MissionError;
    fn step_name_for_link(&self) -> Step;
}

impl Machine for UploadMachine {
    type Output = UploadOutcome;
    fn step_at(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<UploadOutcome>> {
        UploadMachine::step_at(self, now, ev)
    }
    fn deadline_error(&self, d: Duration) -> MissionError {
        UploadMachine::deadline_error(self, d)
    }
    fn step_name_for_link(&self) -> Step {
        self.step_name()
    }
}

impl Machine for DownloadMachine {
    type Output = Downloaded;
    fn step_at(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<Downloaded>> {
        DownloadMachine::step_at(self, now, ev)
    }
    fn deadline_error(&self, d: Duration) -> MissionError {
        DownloadMachine::deadline_error(self, d)
    }
    fn step_name_for_link(&self) -> Step {
        self.step_name()
    }
}

/// Whether a received message is from the target component and addressed to us.
pub(crate) fn relevant(link: &Link, target: (u8, u8), r: &Received) -> bool {
    let (h, m) = &**r;
    if h.system_id != u32::from(target.0) || h.component_id != target.1 {
        return false;
    }
    use ::mavlink::Message;
    match (m.target_system_id(), m.target_component_id()) {
        (Some(s), Some(c)) => link.is_for_us(s, c),
        _ => true,
    }
}

fn trace_send(m: MavMessage) -> MavMessage {
    tracing::trace!("mission send {m:?}");
    m
}

/// Runs a machine over the link until it finishes or `deadline` passes.
pub(crate) async fn drive<M: Machine>(
    link: &Link,
    target: (u8, u8),
    machine: &mut M,
    rx: &mut broadcast::Receiver<Received>,
    deadline: Duration,
    started: tokio::time::Instant,
) -> Result<M::Output, MissionError> {
    let end = started + deadline;
    let mut timer: Option<tokio::time::Instant> = None;
    let mut reboot = RebootWatch::default();
    let mut actions = machine.step_at(started.elapsed(), Event::Start);
    loop {
        for a in actions.drain(..) {
            match a {
                Action::Send(m) => match link.send(&trace_send(m)).await {
                    Ok(()) => {}
                    // A datagram that could not go out is a lost datagram: the timer resends.
                    Err(e @ (LinkError::NoPeer | LinkError::Send(_))) => {
                        tracing::debug!("mission message not sent: {e}");
                    }
                    Err(source) => {
                        return Err(MissionError::Link {
                            step: machine.step_name_for_link(),
                            source,
                        })
                    }
                },
                Action::Arm(d) => timer = Some(tokio::time::Instant::now() + d),
                Action::Finish(r) => return r,
            }
        }
        let wake = timer.map_or(end, |t| t.min(end));
        tokio::select! {
            _ = tokio::time::sleep_until(wake) => {
                if tokio::time::Instant::now() >= end {
                    return Err(machine.deadline_error(deadline));
                }
                timer = None;
                tracing::trace!("mission timeout");
                actions = machine.step_at(started.elapsed(), Event::Timeout);
            }
            r = rx.recv() => match r {
                Ok(msg) => {
                    if msg.0.system_id == u32::from(target.0)
                        && msg.0.component_id == target.1
                        && reboot.observe(&msg.1)
                    {
                        tracing::warn!("vehicle reboot detected (time_boot_ms went backwards)");
                        actions = machine.step_at(started.elapsed(), Event::Rebooted);
                    } else if relevant(link, target, &msg) {
                        tracing::trace!("mission recv {:?}", msg.1);
                        actions = machine.step_at(started.elapsed(), Event::Message(&msg.1));
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    tracing::warn!("mission driver lagged, {n} messages skipped");
                }
                Err(broadcast::error::RecvError::Closed) => {
                    return Err(MissionError::Link {
                        step: machine.step_name_for_link(),
                        source: LinkError::Closed("link dropped".into()),
                    });
                }
            }
        }
    }
}

pub(crate) async fn target_of(link: &Link, cfg: &UploadConfig) -> Result<Target, MissionError> {
    match link.target() {
        Some(t) => Ok(t),
        None => link
            .wait_for_target(cfg.target_timeout)
            .await
            .map_err(|source| MissionError::Link {
                step: Step::Target,
                source,
            }),
    }
}
