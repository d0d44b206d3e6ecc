//! Surface e: the upload and download state machines (`UploadMachine`, `DownloadMachine`),
//! driven as the driver drives them, against a simple honest vehicle (ArduPilot-like: stores
//! items in place, NACKs out-of-sequence items; or PX4-like: double-buffered, ignores them)
//! behind an adversarial link: messages lost, duplicated, delayed (reordered), and, when
//! forging is on, rewritten (wrong seq, wrong type, wrong mission type, other results) or
//! injected; spurious and real reboots; a vehicle that falls silent for good.
//!
//! Properties:
//! - no panic; bounded: every run ends in success, failure or the driver's deadline within
//!   [`MAX_EVENTS`] events, and a vehicle that falls silent is given up on within the
//!   silence budget (never left to the overall deadline);
//! - NO FALSE SUCCESS, upload: the machine says ACCEPTED (without asking for a read-back) only
//!   after it sent every item and a request for the last item and then an ACCEPTED came in;
//!   with nothing forged, only when the honest vehicle really completed with exactly these
//!   items. An upload that needs a read-back (lost ACK, early ACCEPTED) is run through the
//!   download and `compare_missions`, as `mission::upload` does: whatever that pipeline calls
//!   success, the vehicle holds exactly the items.
//! - NO FALSE SUCCESS, download: every item received with its seq, as many as a COUNT said;
//!   with nothing forged, exactly the vehicle's mission.

// ArduPilot speaks MISSION_REQUEST; the vehicle model must too.
#![allow(deprecated)]

use super::{Kind, Rng, Violation};
use mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MISSION_ACK_DATA,
    MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA,
    STATUSTEXT_DATA,
};
use proptest::prelude::*;
use skyrelay::autopilot::Autopilot;
use skyrelay::mavlink::mission::{
    compare_missions, AckState, Action, DownloadMachine, Event, UploadConfig, UploadMachine,
};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::time::Duration;

/// Events handled by the machines in one run before it counts as a hang.
pub const MAX_EVENTS: usize = 200_000;
const MT: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;
const GCS: (u8, u8) = (1, 191);
const VEHICLE: (u8, u8) = (1, 1);

#[derive(Debug, Clone)]
pub struct Net {
    pub drop_up: u8,
    pub drop_down: u8,
    pub dup: u8,
    pub delay: u8,
    pub max_delay_ms: u32,
    pub base_ms: u32,
    pub forge: u8,
    pub inject: u8,
    pub reboot_at_ms: Option<u32>,
    pub spurious_reboot_ms: Option<u32>,
    pub silent_after_ms: Option<u32>,
}

#[derive(Debug, Clone)]
pub struct CfgSeed {
    pub count_ms: u64,
    pub ack_ms: u64,
    pub item_ms: u64,
    pub adaptive: bool,
    pub retries: u32,
    pub verify: bool,
    pub speculative: bool,
    pub window: u16,
    pub restarts: u32,
}

impl CfgSeed {
    pub fn config(&self) -> UploadConfig {
        UploadConfig {
            count_timeout: Duration::from_millis(self.count_ms),
            ack_timeout: Duration::from_millis(self.ack_ms),
            item_timeout: Duration::from_millis(self.item_ms),
            adaptive_timeout: self.adaptive,
            min_item_timeout: Duration::from_millis(20.min(self.item_ms)),
            retries: self.retries,
            deadline: None,
            verify: self.verify,
            speculative_next: self.speculative,
            download_window: self.window,
            // The same seed spread over 1..=29: the upload's send window, 1 (one item per
            // request) included.
            upload_window: (self.window - 1) * 4 + 1,
            max_restarts: self.restarts,
            mission_type: MT,
            target_timeout: Duration::from_secs(5),
        }
    }
}

#[derive(Debug, Clone)]
pub struct Case {
    /// Items to upload (upload), or the vehicle's mission (download).
    pub items: usize,
    pub px4: bool,
    pub cfg: CfgSeed,
    pub net: Net,
    pub seed: u64,
}

fn net() -> impl Strategy<Value = Net> {
    (
        prop_oneof![2 => Just(0u8), 2 => 0u8..30, 1 => 30u8..80, 1 => Just(100u8)],
        prop_oneof![2 => Just(0u8), 2 => 0u8..30, 1 => 30u8..80, 1 => Just(100u8)],
        prop_oneof![Just(0u8), 0u8..40],
        prop_oneof![Just(0u8), 0u8..50],
        prop_oneof![Just(0u32), 0u32..1500],
        1u32..60,
        prop_oneof![3 => Just(0u8), 1 => 0u8..30],
        prop_oneof![3 => Just(0u8), 1 => 0u8..10],
        proptest::option::weighted(0.15, 0u32..20_000),
        proptest::option::weighted(0.1, 0u32..20_000),
        proptest::option::weighted(0.2, 0u32..15_000),
    )
        .prop_map(
            |(
                drop_up,
                drop_down,
                dup,
                delay,
                max_delay_ms,
                base_ms,
                forge,
                inject,
                reboot_at_ms,
                spurious_reboot_ms,
                silent_after_ms,
            )| Net {
                drop_up,
                drop_down,
                dup,
                delay,
                max_delay_ms,
                base_ms,
                forge,
                inject,
                reboot_at_ms,
                spurious_reboot_ms,
                silent_after_ms,
            },
        )
}

fn cfg() -> impl Strategy<Value = CfgSeed> {
    (
        prop::sample::select(vec![200u64, 500, 1500]),
        prop::sample::select(vec![200u64, 500, 1500]),
        prop::sample::select(vec![30u64, 100, 250]),
        any::<bool>(),
        0u32..=5,
        any::<bool>(),
        any::<bool>(),
        1u16..=8,
        0u32..=2,
    )
        .prop_map(
            |(
                count_ms,
                ack_ms,
                item_ms,
                adaptive,
                retries,
                verify,
                speculative,
                window,
                restarts,
            )| CfgSeed {
                count_ms,
                ack_ms,
                item_ms,
                adaptive,
                retries,
                verify,
                speculative,
                window,
                restarts,
            },
        )
}

pub fn strategy() -> BoxedStrategy<Case> {
    (
        prop_oneof![1 => Just(0usize), 1 => Just(1usize), 6 => 2usize..=16],
        any::<bool>(),
        cfg(),
        net(),
        any::<u64>(),
    )
        .prop_map(|(items, px4, cfg, net, seed)| Case {
            items,
            px4,
            cfg,
            net,
            seed,
        })
        .boxed()
}

pub fn mission(n: usize, salt: u64) -> Vec<MISSION_ITEM_INT_DATA> {
    (0..n)
        .map(|i| MISSION_ITEM_INT_DATA {
            // A whole number (ArduPilot keeps DO_CHANGE_SPEED's param1 and NAV_WAYPOINT's
            // hold as integers): two missions of different salt differ in what it stores.
            param1: ((salt % 89) + i as u64) as f32,
            param2: f32::NAN,
            param3: 0.0,
            param4: salt as f32,
            x: 473_977_420 + i as i32 * 100 + salt as i32,
            y: 85_455_940 - i as i32 * 50,
            z: 30.0 + i as f32,
            seq: i as u16,
            command: if i % 4 == 1 {
                MavCmd::MAV_CMD_DO_CHANGE_SPEED
            } else {
                MavCmd::MAV_CMD_NAV_WAYPOINT
            },
            target_system: VEHICLE.0,
            target_component: VEHICLE.1,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            current: 0,
            autocontinue: 1,
            mission_type: MT,
        })
        .collect()
}

/// The fields a vehicle stores, equal (NaN == NaN; targets ignored).
fn same_item(a: &MISSION_ITEM_INT_DATA, b: &MISSION_ITEM_INT_DATA) -> bool {
    let mut a = a.clone();
    let mut b = b.clone();
    a.target_system = 0;
    a.target_component = 0;
    b.target_system = 0;
    b.target_component = 0;
    super::wpl::same_item(&a, &b)
}

fn same_list(a: &[MISSION_ITEM_INT_DATA], b: &[MISSION_ITEM_INT_DATA]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| same_item(x, y))
}

fn ack(r: MavMissionResult) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: GCS.0,
        target_component: GCS.1,
        mavtype: r,
        mission_type: MT,
        opaque_id: 0,
    })
}

/// The honest vehicle.
struct Vehicle {
    px4: bool,
    /// What it holds (ArduPilot writes in place; PX4 swaps on completion).
    stored: Vec<MISSION_ITEM_INT_DATA>,
    rx: Option<Rx>,
    /// The last mission it received completely.
    completed: Option<Vec<MISSION_ITEM_INT_DATA>>,
}

struct Rx {
    count: u16,
    items: Vec<MISSION_ITEM_INT_DATA>,
    last_progress: u64,
    last_request: u64,
}

impl Vehicle {
    fn request(&self, seq: u16) -> MavMessage {
        if self.px4 {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: GCS.0,
                target_component: GCS.1,
                mission_type: MT,
            })
        } else {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq,
                target_system: GCS.0,
                target_component: GCS.1,
                mission_type: MT,
            })
        }
    }

    fn item(&self, seq: u16) -> MavMessage {
        let mut it = self.stored[usize::from(seq)].clone();
        it.seq = seq;
        it.target_system = GCS.0;
        it.target_component = GCS.1;
        MavMessage::MISSION_ITEM_INT(it)
    }

    /// Handles one message at `now` (µs); returns the answers.
    fn on_message(&mut self, m: &MavMessage, now: u64) -> Vec<MavMessage> {
        match m {
            MavMessage::MISSION_COUNT(c) if c.mission_type == MT => {
                if !self.px4 {
                    // ArduPilot truncates (or extends) its mission to the new count at once.
                    let filler = self
                        .stored
                        .first()
                        .cloned()
                        .unwrap_or_else(|| mission(1, 999)[0].clone());
                    self.stored.resize(usize::from(c.count), filler);
                }
                if c.count == 0 {
                    self.stored.clear();
                    self.completed = Some(Vec::new());
                    self.rx = None;
                    return vec![ack(MavMissionResult::MAV_MISSION_ACCEPTED)];
                }
                self.rx = Some(Rx {
                    count: c.count,
                    items: Vec::new(),
                    last_progress: now,
                    last_request: now,
                });
                vec![self.request(0)]
            }
            MavMessage::MISSION_ITEM_INT(it) if it.mission_type == MT => match &mut self.rx {
                Some(rx) if usize::from(it.seq) == rx.items.len() => {
                    rx.items.push(it.clone());
                    rx.last_progress = now;
                    rx.last_request = now;
                    if !self.px4 {
                        self.stored[usize::from(it.seq)] = it.clone();
                    }
                    if rx.items.len() == usize::from(rx.count) {
                        let done = std::mem::take(&mut rx.items);
                        self.rx = None;
                        self.stored = done.clone();
                        self.completed = Some(done);
                        vec![ack(MavMissionResult::MAV_MISSION_ACCEPTED)]
                    } else {
                        let next = rx.items.len() as u16;
                        vec![self.request(next)]
                    }
                }
                Some(_) if !self.px4 => vec![ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)],
                Some(_) => Vec::new(),
                None if !self.px4 => vec![ack(MavMissionResult::MAV_MISSION_ERROR)],
                None => match &self.completed {
                    // PX4 re-ACKs a duplicate last item.
                    Some(c) if !c.is_empty() && usize::from(it.seq) == c.len() - 1 => {
                        vec![ack(MavMissionResult::MAV_MISSION_ACCEPTED)]
                    }
                    _ => Vec::new(),
                },
            },
            MavMessage::MISSION_REQUEST_LIST(r) if r.mission_type == MT => {
                vec![MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: self.stored.len() as u16,
                    target_system: GCS.0,
                    target_component: GCS.1,
                    mission_type: MT,
                    opaque_id: 0,
                })]
            }
            MavMessage::MISSION_REQUEST_INT(r) if r.mission_type == MT => {
                if usize::from(r.seq) < self.stored.len() {
                    vec![self.item(r.seq)]
                } else {
                    vec![ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)]
                }
            }
            _ => Vec::new(),
        }
    }

    /// The vehicle's own 1 s re-request, and its give-up after 8 s without progress.
    fn on_tick(&mut self, now: u64) -> Vec<MavMessage> {
        let Some(rx) = &mut self.rx else {
            return Vec::new();
        };
        if now - rx.last_progress >= 8_000_000 {
            self.rx = None;
            return Vec::new();
        }
        if now - rx.last_request >= 1_000_000 {
            rx.last_request = now;
            let next = rx.items.len() as u16;
            return vec![self.request(next)];
        }
        Vec::new()
    }
}

enum Ev {
    /// To the machine; `forged` when the adversary wrote it.
    ToMachine(MavMessage, bool),
    ToVehicle(MavMessage),
    VehicleTick,
    Timer(u64),
    Reboot {
        real: bool,
    },
}

struct Sim {
    rng: Rng,
    net: Net,
    now: u64,
    order: u64,
    heap: BinaryHeap<(Reverse<u64>, Reverse<u64>, usize)>,
    slots: Vec<Option<Ev>>,
    vehicle: Vehicle,
    timer_gen: u64,
    forged_delivered: bool,
    silent_since: Option<u64>,
    n_items: usize,
    trace: bool,
}

impl Sim {
    fn push(&mut self, at: u64, ev: Ev) {
        self.order += 1;
        self.slots.push(Some(ev));
        self.heap
            .push((Reverse(at), Reverse(self.order), self.slots.len() - 1));
    }

    fn latency(&mut self) -> u64 {
        let mut ms = 1 + self.rng.below(u64::from(self.net.base_ms.max(1)));
        if self.net.max_delay_ms > 0 && self.rng.percent(self.net.delay) {
            ms += self.rng.below(u64::from(self.net.max_delay_ms));
        }
        ms * 1000
    }

    fn silent(&self, at: u64) -> bool {
        self.net
            .silent_after_ms
            .is_some_and(|s| at >= u64::from(s) * 1000)
    }

    /// The machine sends `m` toward the vehicle.
    fn send_down(&mut self, m: MavMessage) {
        let copies = if self.rng.percent(self.net.dup) { 2 } else { 1 };
        for _ in 0..copies {
            if self.rng.percent(self.net.drop_down) {
                continue;
            }
            let at = self.now + self.latency();
            self.push(at, Ev::ToVehicle(m.clone()));
        }
    }

    /// The vehicle sends `m` toward the machine, through the adversary.
    fn send_up(&mut self, m: MavMessage) {
        let copies = if self.rng.percent(self.net.dup) { 2 } else { 1 };
        for _ in 0..copies {
            if self.rng.percent(self.net.drop_up) {
                continue;
            }
            let (msg, forged) = if self.rng.percent(self.net.forge) {
                (self.rewrite(&m), true)
            } else {
                (m.clone(), false)
            };
            let at = self.now + self.latency();
            self.push(at, Ev::ToMachine(msg, forged));
        }
        if self.rng.percent(self.net.inject) {
            let msg = self.random_message();
            let at = self.now + self.latency();
            self.push(at, Ev::ToMachine(msg, true));
        }
    }

    fn random_result(&mut self) -> MavMissionResult {
        num_traits::FromPrimitive::from_u64(self.rng.below(16))
            .unwrap_or(MavMissionResult::MAV_MISSION_ERROR)
    }

    fn random_seq(&mut self) -> u16 {
        match self.rng.below(4) {
            0 => self.rng.below(u64::from(u16::MAX) + 1) as u16,
            _ => self.rng.below(self.n_items as u64 + 3) as u16,
        }
    }

    fn random_message(&mut self) -> MavMessage {
        let seq = self.random_seq();
        match self.rng.below(7) {
            0 => MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq,
                target_system: GCS.0,
                target_component: GCS.1,
                mission_type: MT,
            }),
            1 => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: GCS.0,
                target_component: GCS.1,
                mission_type: MT,
            }),
            2 => {
                let r = self.random_result();
                ack(r)
            }
            3 => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: seq,
                target_system: GCS.0,
                target_component: GCS.1,
                mission_type: MT,
                opaque_id: 0,
            }),
            4 => {
                let mut it = mission(1, self.rng.below(1000))[0].clone();
                it.seq = seq;
                MavMessage::MISSION_ITEM_INT(it)
            }
            5 => {
                let mut t = STATUSTEXT_DATA::default();
                let s = b"Only 0 items are supported";
                t.text[..s.len()].copy_from_slice(s);
                MavMessage::STATUSTEXT(t)
            }
            _ => ack(MavMissionResult::MAV_MISSION_ACCEPTED),
        }
    }

    /// The adversary's rewrite of a vehicle message: wrong seq, type, mission type or result.
    fn rewrite(&mut self, m: &MavMessage) -> MavMessage {
        let mut m = m.clone();
        match self.rng.below(4) {
            0 => match &mut m {
                MavMessage::MISSION_REQUEST(r) => r.seq = self.random_seq(),
                MavMessage::MISSION_REQUEST_INT(r) => r.seq = self.random_seq(),
                MavMessage::MISSION_ITEM_INT(it) => it.seq = self.random_seq(),
                MavMessage::MISSION_COUNT(c) => c.count = self.random_seq(),
                MavMessage::MISSION_ACK(a) => a.mavtype = self.random_result(),
                _ => {}
            },
            1 => {
                let other = MavMissionType::MAV_MISSION_TYPE_FENCE;
                match &mut m {
                    MavMessage::MISSION_REQUEST(r) => r.mission_type = other,
                    MavMessage::MISSION_REQUEST_INT(r) => r.mission_type = other,
                    MavMessage::MISSION_ITEM_INT(it) => it.mission_type = other,
                    MavMessage::MISSION_COUNT(c) => c.mission_type = other,
                    MavMessage::MISSION_ACK(a) => a.mission_type = other,
                    _ => {}
                }
            }
            2 => {
                // Same seq, another type (a request becomes an item, an ACK a request...).
                let seq = match &m {
                    MavMessage::MISSION_REQUEST(r) => r.seq,
                    MavMessage::MISSION_REQUEST_INT(r) => r.seq,
                    MavMessage::MISSION_ITEM_INT(it) => it.seq,
                    MavMessage::MISSION_COUNT(c) => c.count,
                    _ => 0,
                };
                m = match self.rng.below(4) {
                    0 => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                        seq,
                        target_system: GCS.0,
                        target_component: GCS.1,
                        mission_type: MT,
                    }),
                    1 => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                        count: seq,
                        target_system: GCS.0,
                        target_component: GCS.1,
                        mission_type: MT,
                        opaque_id: 0,
                    }),
                    2 => {
                        let mut it = mission(1, 7)[0].clone();
                        it.seq = seq;
                        MavMessage::MISSION_ITEM_INT(it)
                    }
                    _ => {
                        let r = self.random_result();
                        ack(r)
                    }
                };
            }
            _ => m = self.random_message(),
        }
        m
    }

    fn pop(&mut self) -> Option<Ev> {
        let (Reverse(at), _, i) = self.heap.pop()?;
        self.now = at;
        self.slots[i].take()
    }
}

/// What the machine under test is.
trait Under {
    type Out: std::fmt::Debug;
    fn step(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<Self::Out>>;
    fn deadline_error(&self, d: Duration) -> skyrelay::mavlink::mission::MissionError;
}

impl Under for UploadMachine {
    type Out = skyrelay::mavlink::mission::UploadOutcome;
    fn step(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<Self::Out>> {
        self.step_at(now, ev)
    }
    fn deadline_error(&self, d: Duration) -> skyrelay::mavlink::mission::MissionError {
        UploadMachine::deadline_error(self, d)
    }
}

impl Under for DownloadMachine {
    type Out = skyrelay::mavlink::mission::Downloaded;
    fn step(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<Self::Out>> {
        self.step_at(now, ev)
    }
    fn deadline_error(&self, d: Duration) -> skyrelay::mavlink::mission::MissionError {
        DownloadMachine::deadline_error(self, d)
    }
}

/// A deliberately broken machine, to show that the properties can fail: `Lie` turns every
/// failure into success, `Stall` never reports an end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sabotage {
    None,
    Lie,
    Stall,
}

struct Sabotaged<M: Under> {
    m: M,
    how: Sabotage,
    lie: fn() -> M::Out,
}

impl<M: Under> Under for Sabotaged<M> {
    type Out = M::Out;
    fn step(&mut self, now: Duration, ev: Event<'_>) -> Vec<Action<Self::Out>> {
        let out = self.m.step(now, ev);
        match self.how {
            Sabotage::None => out,
            Sabotage::Lie => out
                .into_iter()
                .map(|a| match a {
                    Action::Finish(Err(_)) => Action::Finish(Ok((self.lie)())),
                    other => other,
                })
                .collect(),
            Sabotage::Stall => out
                .into_iter()
                .filter(|a| !matches!(a, Action::Finish(_)))
                .collect(),
        }
    }
    fn deadline_error(&self, d: Duration) -> skyrelay::mavlink::mission::MissionError {
        self.m.deadline_error(d)
    }
}

/// A success outcome, obtained through the public API (its fields are not all public): an
/// empty mission, ACCEPTED at once.
fn lie_upload() -> skyrelay::mavlink::mission::UploadOutcome {
    let cfg = UploadConfig::default();
    let mut m = UploadMachine::new(&[], VEHICLE, None, &cfg).expect("an empty mission");
    m.step(Event::Start);
    let accepted = ack(MavMissionResult::MAV_MISSION_ACCEPTED);
    m.step(Event::Message(&accepted))
        .into_iter()
        .find_map(|a| match a {
            Action::Finish(Ok(o)) => Some(o),
            _ => None,
        })
        .expect("an empty upload ends on ACCEPTED")
}

fn lie_download() -> skyrelay::mavlink::mission::Downloaded {
    skyrelay::mavlink::mission::Downloaded {
        items: Vec::new(),
        opaque_id: 0,
        resends: 0,
    }
}

/// A log of what the machine saw and did in one drive.
#[derive(Default)]
struct Log {
    sent_items: Vec<bool>,
    /// Highest event index at which a request for the last item was delivered.
    last_requested_at: Option<usize>,
    delivered: usize,
    last_delivered: Option<MavMessage>,
    counts_seen: Vec<u16>,
    items_seen: Vec<MISSION_ITEM_INT_DATA>,
    finished_at: u64,
    silent_ok: bool,
}

enum Ended<T> {
    Finished(Result<T, skyrelay::mavlink::mission::MissionError>),
    Deadline,
    Hang,
}

/// Drives `m` as `mission::driver::drive` does (one timer; the deadline from `t0`), with the
/// vehicle and the adversary in the loop.
fn drive<M: Under>(
    sim: &mut Sim,
    m: &mut M,
    t0: u64,
    deadline: Duration,
    events: &mut usize,
    log: &mut Log,
) -> Ended<M::Out> {
    let end = t0 + deadline.as_micros() as u64;
    sim.timer_gen += 1; // the previous drive's timer is gone
    let mut actions = m.step(Duration::from_micros(sim.now - t0), Event::Start);
    loop {
        for a in actions.drain(..) {
            match a {
                Action::Send(msg) => {
                    if let MavMessage::MISSION_ITEM_INT(it) = &msg {
                        if let Some(s) = log.sent_items.get_mut(usize::from(it.seq)) {
                            *s = true;
                        }
                    }
                    sim.send_down(msg);
                }
                Action::Arm(d) => {
                    sim.timer_gen += 1;
                    let g = sim.timer_gen;
                    let at = sim.now + d.as_micros() as u64;
                    sim.push(at, Ev::Timer(g));
                }
                Action::Finish(r) => {
                    if sim.trace {
                        eprintln!("{:>9} FINISH {r:?}", sim.now);
                    }
                    log.finished_at = sim.now;
                    return Ended::Finished(r);
                }
            }
        }
        *events += 1;
        if *events > MAX_EVENTS {
            return Ended::Hang;
        }
        let Some(&(Reverse(next), _, _)) = sim.heap.peek() else {
            return Ended::Hang; // nothing can ever happen again, and the machine waits
        };
        if next >= end {
            sim.now = end;
            let _ = m.deadline_error(deadline);
            return Ended::Deadline;
        }
        let ev = sim.pop().expect("peeked");
        let now = Duration::from_micros(sim.now - t0);
        if sim.trace {
            match &ev {
                Ev::ToMachine(m, f) => eprintln!("{:>9} -> gcs {m:?} forged={f}", sim.now),
                Ev::ToVehicle(m) => eprintln!("{:>9} -> veh {m:?}", sim.now),
                Ev::Timer(g) if *g == sim.timer_gen => eprintln!("{:>9} timeout", sim.now),
                Ev::Reboot { real } => eprintln!("{:>9} reboot real={real}", sim.now),
                _ => {}
            }
        }
        actions = match ev {
            Ev::Timer(g) if g == sim.timer_gen => m.step(now, Event::Timeout),
            Ev::Timer(_) => Vec::new(),
            Ev::ToVehicle(msg) => {
                if !sim.silent(sim.now) {
                    let answers = sim.vehicle.on_message(&msg, sim.now);
                    for a in answers {
                        sim.send_up(a);
                    }
                }
                Vec::new()
            }
            Ev::VehicleTick => {
                if !sim.silent(sim.now) {
                    let now_us = sim.now;
                    for a in sim.vehicle.on_tick(now_us) {
                        sim.send_up(a);
                    }
                }
                let at = sim.now + 250_000;
                sim.push(at, Ev::VehicleTick);
                Vec::new()
            }
            Ev::Reboot { real } => {
                if real {
                    sim.vehicle.rx = None;
                }
                m.step(now, Event::Rebooted)
            }
            Ev::ToMachine(msg, forged) => {
                if sim.silent(sim.now) {
                    // Sent before the vehicle fell silent but arriving after: lost with it.
                    Vec::new()
                } else {
                    sim.forged_delivered |= forged;
                    log.delivered += 1;
                    match &msg {
                        MavMessage::MISSION_REQUEST(r)
                            if r.mission_type == MT && usize::from(r.seq) + 1 == sim.n_items =>
                        {
                            log.last_requested_at = Some(log.delivered)
                        }
                        MavMessage::MISSION_REQUEST_INT(r)
                            if r.mission_type == MT && usize::from(r.seq) + 1 == sim.n_items =>
                        {
                            log.last_requested_at = Some(log.delivered)
                        }
                        MavMessage::MISSION_COUNT(c) if c.mission_type == MT => {
                            log.counts_seen.push(c.count)
                        }
                        MavMessage::MISSION_ITEM_INT(it) if it.mission_type == MT => {
                            log.items_seen.push(it.clone())
                        }
                        _ => {}
                    }
                    log.last_delivered = Some(msg.clone());
                    m.step(now, Event::Message(&msg))
                }
            }
        };
    }
}

fn new_sim(case: &Case, stored: Vec<MISSION_ITEM_INT_DATA>, n_items: usize) -> Sim {
    let mut sim = Sim {
        rng: Rng::new(case.seed),
        net: case.net.clone(),
        now: 0,
        order: 0,
        heap: BinaryHeap::new(),
        slots: Vec::new(),
        vehicle: Vehicle {
            px4: case.px4,
            stored,
            rx: None,
            completed: None,
        },
        timer_gen: 0,
        forged_delivered: false,
        silent_since: None,
        n_items,
        trace: std::env::var_os("FUZZ_TRACE").is_some(),
    };
    sim.push(250_000, Ev::VehicleTick);
    if let Some(t) = case.net.reboot_at_ms {
        sim.push(u64::from(t) * 1000 + 1, Ev::Reboot { real: true });
    }
    if let Some(t) = case.net.spurious_reboot_ms {
        sim.push(u64::from(t) * 1000 + 2, Ev::Reboot { real: false });
    }
    sim
}

/// The latest time a machine may finish when the vehicle falls silent at `since` (µs): the
/// last answers in flight, then the step's silence budget, plus one timer period of slack.
fn silence_bound(cfg: &UploadConfig, net: &Net, since: u64) -> u64 {
    let flight = u64::from(net.base_ms + net.max_delay_ms + 2) * 1000;
    let passive = cfg.count_timeout.max(cfg.ack_timeout);
    let budget = passive * (cfg.retries + 1) + cfg.ack_timeout + cfg.item_timeout * 2;
    since + flight + budget.as_micros() as u64
}

fn hang(detail: String) -> Violation {
    Violation {
        kind: Kind::Hang,
        detail,
    }
}

fn false_success(detail: String) -> Violation {
    Violation {
        kind: Kind::FalseSuccess,
        detail,
    }
}

/// Whether the silent-vehicle bound applies (no reboot event after the vehicle fell silent,
/// since a reboot restarts the transfer and its budget).
fn silence_applies(case: &Case) -> Option<u64> {
    let s = u64::from(case.net.silent_after_ms?) * 1000;
    let later = |t: Option<u32>| t.is_some_and(|t| u64::from(t) * 1000 + 2 >= s);
    if later(case.net.reboot_at_ms) || later(case.net.spurious_reboot_ms) {
        return None;
    }
    Some(s)
}

fn check_silence(
    case: &Case,
    cfg: &UploadConfig,
    ended_deadline: bool,
    finished_at: u64,
    what: &str,
) -> Result<(), Violation> {
    if let Some(s) = silence_applies(case) {
        let bound = silence_bound(cfg, &case.net, s);
        if ended_deadline && bound < cfg.deadline_for(case.items).as_micros() as u64 {
            return Err(hang(format!("{what}: vehicle silent from {s} µs, machine still waiting at the deadline ({case:?})")));
        }
        if !ended_deadline && finished_at > bound {
            return Err(hang(format!("{what}: vehicle silent from {s} µs, finished only at {finished_at} µs > {bound} ({case:?})")));
        }
    }
    Ok(())
}

/// One upload (and, when needed, its read-back) against the vehicle model.
pub fn check_upload(case: &Case) -> Result<(), Violation> {
    check_upload_sabotaged(case, Sabotage::None)
}

/// [`check_upload`] with the machine under test broken as `how` says.
pub fn check_upload_sabotaged(case: &Case, how: Sabotage) -> Result<(), Violation> {
    let cfg = case.cfg.config();
    let items = mission(case.items, case.seed % 1000);
    let old = mission(3, case.seed % 1000 + 1);
    let mut sim = new_sim(case, old, case.items);
    let autopilot = Some(if case.px4 {
        Autopilot::Px4
    } else {
        Autopilot::Ardupilot
    });
    let um = UploadMachine::new(&items, VEHICLE, autopilot, &cfg)
        .map_err(|e| Violation::property(format!("valid items refused: {e}")))?;
    let mut um = Sabotaged {
        m: um,
        how,
        lie: lie_upload,
    };
    let deadline = cfg.deadline_for(items.len());
    let mut events = 0;
    let mut log = Log {
        sent_items: vec![false; items.len()],
        ..Log::default()
    };
    let outcome = match drive(&mut sim, &mut um, 0, deadline, &mut events, &mut log) {
        Ended::Hang => {
            return Err(hang(format!(
                "upload: {events} events without an end ({case:?})"
            )))
        }
        Ended::Deadline => return check_silence(case, &cfg, true, 0, "upload"),
        Ended::Finished(Err(_)) => {
            return check_silence(case, &cfg, false, log.finished_at, "upload")
        }
        Ended::Finished(Ok(o)) => o,
    };
    check_silence(case, &cfg, false, log.finished_at, "upload")?;
    // The machine's own word: ACCEPTED, no read-back asked for.
    if outcome.ack == AckState::Accepted && !outcome.verify_required {
        if let Some(i) = log.sent_items.iter().position(|s| !s) {
            return Err(false_success(format!(
                "upload ACCEPTED but item {i} never sent ({case:?})"
            )));
        }
        let accepted_last = matches!(&log.last_delivered, Some(MavMessage::MISSION_ACK(a))
            if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED && a.mission_type == MT);
        if !accepted_last {
            return Err(false_success(format!(
                "upload success not on an ACCEPTED: {:?} ({case:?})",
                log.last_delivered
            )));
        }
        if !items.is_empty() && log.last_requested_at.is_none_or(|r| r >= log.delivered) {
            return Err(false_success(format!(
                "upload ACCEPTED before the last item was requested ({case:?})"
            )));
        }
        if !sim.forged_delivered {
            let ok = sim
                .vehicle
                .completed
                .as_ref()
                .is_some_and(|c| same_list(c, &items));
            if !ok {
                return Err(false_success(format!(
                    "upload ACCEPTED, the vehicle never completed these items (holds {} items) ({case:?})",
                    sim.vehicle.stored.len()
                )));
            }
        }
    }
    // The read-back, as mission::upload runs it.
    let needs = cfg.verify || outcome.ack == AckState::Missing || outcome.verify_required;
    if !needs {
        return Ok(());
    }
    let mut dm =
        DownloadMachine::new(VEHICLE, &cfg).map_err(|e| Violation::property(e.to_string()))?;
    dm.seed_rtt(um.m.rtt());
    let mut dlog = Log::default();
    match drive(&mut sim, &mut dm, 0, deadline, &mut events, &mut dlog) {
        Ended::Hang => Err(hang(format!(
            "read-back: {events} events without an end ({case:?})"
        ))),
        Ended::Deadline | Ended::Finished(Err(_)) => Ok(()),
        Ended::Finished(Ok(got)) => {
            if compare_missions(um.m.items(), &got.items, autopilot).is_err() {
                return Ok(()); // the pipeline reports the mismatch: no success
            }
            // ArduPilot's seq 0 is home, the vehicle's own (it is not compared, and a
            // one-item ArduPilot mission is only its count): from seq 1 on ArduPilot.
            let skip = usize::from(!case.px4).min(items.len());
            let held = &sim.vehicle.stored;
            let holds = held.len() == items.len() && same_list(&held[skip..], &items[skip..]);
            if !sim.forged_delivered && !holds {
                return Err(false_success(format!(
                    "upload verified, but the vehicle holds {} other items ({case:?})",
                    sim.vehicle.stored.len()
                )));
            }
            Ok(())
        }
    }
}

/// One download of the vehicle's mission.
pub fn check_download(case: &Case) -> Result<(), Violation> {
    check_download_sabotaged(case, Sabotage::None)
}

/// [`check_download`] with the machine under test broken as `how` says.
pub fn check_download_sabotaged(case: &Case, how: Sabotage) -> Result<(), Violation> {
    let cfg = case.cfg.config();
    let stored = mission(case.items, case.seed % 1000);
    let mut sim = new_sim(case, stored.clone(), case.items);
    let dm = DownloadMachine::new(VEHICLE, &cfg).map_err(|e| Violation::property(e.to_string()))?;
    let mut dm = Sabotaged {
        m: dm,
        how,
        lie: lie_download,
    };
    let deadline = cfg.deadline_for(1000);
    let mut events = 0;
    let mut log = Log::default();
    let got = match drive(&mut sim, &mut dm, 0, deadline, &mut events, &mut log) {
        Ended::Hang => {
            return Err(hang(format!(
                "download: {events} events without an end ({case:?})"
            )))
        }
        Ended::Deadline => return check_silence(case, &cfg, true, 0, "download"),
        Ended::Finished(Err(_)) => {
            return check_silence(case, &cfg, false, log.finished_at, "download")
        }
        Ended::Finished(Ok(d)) => d,
    };
    check_silence(case, &cfg, false, log.finished_at, "download")?;
    for (i, it) in got.items.iter().enumerate() {
        if usize::from(it.seq) != i {
            return Err(false_success(format!(
                "download: position {i} holds seq {} ({case:?})",
                it.seq
            )));
        }
        if !log.items_seen.iter().any(|s| same_item(s, it)) {
            return Err(false_success(format!(
                "download: item {i} was never received ({case:?})"
            )));
        }
    }
    if !log
        .counts_seen
        .iter()
        .any(|&c| usize::from(c) == got.items.len())
    {
        return Err(false_success(format!(
            "download: {} items, no COUNT said so ({case:?})",
            got.items.len()
        )));
    }
    if !sim.forged_delivered && !same_list(&got.items, &stored) {
        return Err(false_success(format!(
            "download: {} items, not the vehicle's {} ({case:?})",
            got.items.len(),
            stored.len()
        )));
    }
    Ok(())
}
