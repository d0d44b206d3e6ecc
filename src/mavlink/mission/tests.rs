//! State-machine tests without a socket: a discrete-time simulation of ArduPilot- and PX4-like
//! vehicles (as their sources behave on the wire) behind a lossy, duplicating channel.

use super::driver::RebootWatch;
use super::*;
use ::mavlink::dialects::common::MavFrame;
use ::mavlink::dialects::common::{MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_REQUEST_INT_DATA};

const TGT: (u8, u8) = (1, 1);

fn item(seq: u16) -> MISSION_ITEM_INT_DATA {
    #[allow(deprecated)]
    let frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT;
    MISSION_ITEM_INT_DATA {
        param1: 0.0,
        param2: 2.0,
        param3: 0.0,
        param4: f32::NAN,
        x: 473_977_420 + i32::from(seq) * 17,
        y: 85_455_940 - i32::from(seq) * 31,
        z: 30.0 + f32::from(seq) * 0.25,
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 0,
        target_component: 0,
        frame,
        current: u8::from(seq == 0),
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }
}

fn mission(n: u16) -> Vec<MISSION_ITEM_INT_DATA> {
    (0..n).map(item).collect()
}

fn fast_cfg() -> UploadConfig {
    UploadConfig {
        count_timeout: Duration::from_millis(300),
        ack_timeout: Duration::from_millis(600),
        item_timeout: Duration::from_millis(50),
        retries: 5,
        // One item per request: the machine as the spec's client (the send window has its own
        // tests in upload/tests.rs).
        upload_window: 1,
        ..UploadConfig::default()
    }
}

/// xorshift64*: deterministic loss.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Kind {
    ArduPilot,
    Px4,
}

/// A vehicle-side mission protocol, as ArduPilot's MissionItemProtocol / PX4's
/// mavlink_mission behave on the wire.
struct Vehicle {
    kind: Kind,
    capacity: usize,
    stored: Vec<MISSION_ITEM_INT_DATA>,
    receiving: Option<(u16, u16)>, // (count, expected)
    incoming: Vec<MISSION_ITEM_INT_DATA>,
    last_progress_ms: u64,
    last_request_ms: u64,
    /// Answer nothing at all.
    silent: bool,
    /// NACK every item with this.
    nack_with: Option<MavMissionResult>,
    /// Never send the final ACK.
    swallow_final_ack: bool,
    /// Reboot (forget the upload) when this item is first stored.
    reboot_at: Option<u16>,
    rebooted: bool,
    /// Re-request only every 3 s (our timer must drive the upload).
    slow_rerequest: bool,
}

impl Vehicle {
    fn new(kind: Kind) -> Self {
        Self {
            kind,
            capacity: 5000,
            stored: Vec::new(),
            receiving: None,
            incoming: Vec::new(),
            last_progress_ms: 0,
            last_request_ms: 0,
            silent: false,
            nack_with: None,
            swallow_final_ack: false,
            reboot_at: None,
            rebooted: false,
            slow_rerequest: false,
        }
    }

    fn ack(&self, r: MavMissionResult) -> MavMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: 1,
            target_component: 191,
            mavtype: r,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: if self.kind == Kind::Px4 && r == MavMissionResult::MAV_MISSION_ACCEPTED {
                0xC0FFEE
            } else {
                0
            },
        })
    }

    fn request(&self, seq: u16) -> MavMessage {
        match self.kind {
            Kind::ArduPilot => {
                MavMessage::MISSION_REQUEST(::mavlink::dialects::common::MISSION_REQUEST_DATA {
                    seq,
                    target_system: 1,
                    target_component: 191,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                })
            }
            Kind::Px4 => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 191,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }),
        }
    }

    fn rerequest_ms(&self) -> u64 {
        match self.kind {
            Kind::ArduPilot => 1000,
            Kind::Px4 => 250,
        }
    }

    fn give_up_ms(&self) -> u64 {
        match self.kind {
            Kind::ArduPilot => 8000,
            Kind::Px4 => 5000,
        }
    }

    fn handle(&mut self, now: u64, m: &MavMessage) -> Vec<MavMessage> {
        if self.silent {
            return vec![];
        }
        let mut out = vec![];
        match m {
            MavMessage::MISSION_COUNT(c) => {
                if usize::from(c.count) > self.capacity {
                    out.push(self.ack(MavMissionResult::MAV_MISSION_NO_SPACE));
                } else if c.count == 0 {
                    self.stored.clear();
                    out.push(self.ack(MavMissionResult::MAV_MISSION_ACCEPTED));
                } else {
                    self.receiving = Some((c.count, 0));
                    self.incoming = Vec::new();
                    self.last_progress_ms = now;
                    self.last_request_ms = now;
                    out.push(self.request(0));
                }
            }
            MavMessage::MISSION_ITEM_INT(it) => match self.receiving {
                Some((count, expected)) => {
                    if let Some(r) = self.nack_with {
                        out.push(self.ack(r));
                        self.receiving = None;
                        return out;
                    }
                    if it.seq == expected {
                        if self.reboot_at == Some(it.seq) && !self.rebooted {
                            self.rebooted = true;
                            self.receiving = None;
                            return out;
                        }
                        if self.kind == Kind::ArduPilot {
                            // written in place
                            let i = usize::from(it.seq);
                            if i < self.stored.len() {
                                self.stored[i] = it.clone();
                            } else {
                                self.stored.push(it.clone());
                            }
                        } else {
                            self.incoming.push(it.clone());
                        }
                        self.last_progress_ms = now;
                        self.last_request_ms = now;
                        if expected + 1 == count {
                            self.receiving = None;
                            if self.kind == Kind::ArduPilot {
                                self.stored.truncate(usize::from(count));
                            } else {
                                self.stored = std::mem::take(&mut self.incoming);
                            }
                            if !self.swallow_final_ack {
                                out.push(self.ack(MavMissionResult::MAV_MISSION_ACCEPTED));
                            }
                        } else {
                            self.receiving = Some((count, expected + 1));
                            out.push(self.request(expected + 1));
                        }
                    } else if self.kind == Kind::ArduPilot {
                        out.push(self.ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE));
                    }
                }
                None => {
                    // PX4 re-ACKs a duplicate last item after completion.
                    if self.kind == Kind::Px4
                        && !self.swallow_final_ack
                        && usize::from(it.seq) + 1 == self.stored.len()
                    {
                        out.push(self.ack(MavMissionResult::MAV_MISSION_ACCEPTED));
                    }
                }
            },
            MavMessage::MISSION_REQUEST_LIST(_) => {
                out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: self.stored.len() as u16,
                    target_system: 1,
                    target_component: 191,
                    mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                    opaque_id: 0,
                }));
            }
            MavMessage::MISSION_REQUEST_INT(r) => {
                if let Some(it) = self.stored.get(usize::from(r.seq)) {
                    let mut it = it.clone();
                    if self.kind == Kind::ArduPilot {
                        // plain frame back, altitude in cm, home at seq 0
                        it.frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
                        it.z = (it.z * 100.0).round() / 100.0;
                        it.param2 = 0.0;
                        it.param4 = 0.0;
                        if r.seq == 0 {
                            it.x = 1;
                            it.y = 2;
                            it.z = 584.0;
                        }
                    }
                    out.push(MavMessage::MISSION_ITEM_INT(it));
                }
            }
            _ => {}
        }
        out
    }

    fn tick(&mut self, now: u64) -> Vec<MavMessage> {
        if self.silent {
            return vec![];
        }
        let mut out = vec![];
        if let Some((_, expected)) = self.receiving {
            if now.saturating_sub(self.last_progress_ms) >= self.give_up_ms() {
                self.receiving = None;
                if self.kind == Kind::ArduPilot {
                    out.push(self.ack(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED));
                }
            } else if now.saturating_sub(self.last_request_ms)
                >= if self.slow_rerequest {
                    3000
                } else {
                    self.rerequest_ms()
                }
            {
                self.last_request_ms = now;
                out.push(self.request(expected));
            }
        }
        out
    }
}

struct Link2 {
    loss_up: f64,
    loss_down: f64,
    dup: f64,
    rng: Rng,
}

impl Link2 {
    fn pass(&mut self, loss: f64, m: MavMessage, q: &mut Vec<MavMessage>) {
        if self.rng.next() < loss {
            return;
        }
        q.push(m.clone());
        if self.rng.next() < self.dup {
            q.push(m);
        }
    }
}

struct SimResult<T> {
    result: Result<T, MissionError>,
    elapsed_ms: u64,
    sent: usize,
}

/// Runs a machine against a vehicle; 1 ms steps, messages delivered in the next step.
fn simulate<T>(
    mut step: impl FnMut(Event<'_>) -> Vec<Action<T>>,
    vehicle: &mut Vehicle,
    link: &mut Link2,
    limit_ms: u64,
) -> SimResult<T> {
    simulate_at(|_, e| step(e), vehicle, link, limit_ms)
}

/// As [`simulate`], the machine told the simulated time of every event (`step_at`).
fn simulate_at<T>(
    mut step_at: impl FnMut(Duration, Event<'_>) -> Vec<Action<T>>,
    vehicle: &mut Vehicle,
    link: &mut Link2,
    limit_ms: u64,
) -> SimResult<T> {
    let ms = Duration::from_millis;
    let clock = std::cell::Cell::new(0u64);
    let mut step = |e: Event<'_>| step_at(ms(clock.get()), e);
    let mut timer: Option<u64> = None;
    let mut to_vehicle: Vec<MavMessage> = vec![];
    let mut to_gcs: Vec<MavMessage> = vec![];
    let mut sent = 0;
    let mut pending = step(Event::Start);
    let mut rebooted_seen = false;
    for now in 0..limit_ms {
        clock.set(now);
        // gcs actions
        loop {
            let mut more = vec![];
            for a in pending.drain(..) {
                match a {
                    Action::Send(m) => {
                        sent += 1;
                        let loss = link.loss_up;
                        link.pass(loss, m, &mut to_vehicle);
                    }
                    Action::Arm(d) => timer = Some(now + d.as_millis() as u64),
                    Action::Finish(r) => {
                        return SimResult {
                            result: r,
                            elapsed_ms: now,
                            sent,
                        }
                    }
                }
            }
            if more.is_empty() {
                break;
            }
            pending.append(&mut more);
        }
        // vehicle
        let inbox = std::mem::take(&mut to_vehicle);
        for m in inbox {
            for r in vehicle.handle(now, &m) {
                let loss = link.loss_down;
                link.pass(loss, r, &mut to_gcs);
            }
        }
        for r in vehicle.tick(now) {
            let loss = link.loss_down;
            link.pass(loss, r, &mut to_gcs);
        }
        if vehicle.rebooted && !rebooted_seen {
            rebooted_seen = true;
            pending.extend(step(Event::Rebooted));
        }
        // gcs receives
        let inbox = std::mem::take(&mut to_gcs);
        for m in inbox {
            pending.extend(step(Event::Message(&m)));
        }
        if timer == Some(now) {
            timer = None;
            pending.extend(step(Event::Timeout));
        }
    }
    panic!("simulation did not finish in {limit_ms} ms");
}

fn lossless() -> Link2 {
    Link2 {
        loss_up: 0.0,
        loss_down: 0.0,
        dup: 0.0,
        rng: Rng(1),
    }
}

fn lossy(loss: f64, dup: f64, seed: u64) -> Link2 {
    Link2 {
        loss_up: loss,
        loss_down: loss,
        dup,
        rng: Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1),
    }
}

fn run_upload(
    kind: Kind,
    n: u16,
    cfg: &UploadConfig,
    vehicle: &mut Vehicle,
    link: &mut Link2,
) -> SimResult<UploadOutcome> {
    let flavor = match kind {
        Kind::ArduPilot => Some(Autopilot::Ardupilot),
        Kind::Px4 => Some(Autopilot::Px4),
    };
    let items = mission(n);
    let mut m = UploadMachine::new(&items, TGT, flavor, cfg).unwrap();
    simulate(|e| m.step(e), vehicle, link, 600_000)
}

fn run_download(
    cfg: &UploadConfig,
    vehicle: &mut Vehicle,
    link: &mut Link2,
) -> SimResult<Downloaded> {
    let mut m = DownloadMachine::new(TGT, cfg).unwrap();
    simulate(|e| m.step(e), vehicle, link, 600_000)
}

#[test]
fn lossless_upload_both_flavours() {
    for kind in [Kind::ArduPilot, Kind::Px4] {
        let mut v = Vehicle::new(kind);
        let r = run_upload(kind, 50, &fast_cfg(), &mut v, &mut lossless());
        let o = r.result.unwrap();
        assert_eq!(o.ack, AckState::Accepted);
        assert_eq!(o.resends, 0, "{kind:?}");
        assert_eq!(v.stored.len(), 50);
        assert_eq!(v.stored[49].seq, 49);
        assert_eq!(r.sent, 51, "COUNT + one item each, nothing extra");
        let expected_opaque = if kind == Kind::Px4 { 0xC0FFEE } else { 0 };
        assert_eq!(o.opaque_id, expected_opaque);
        // verify by download
        let d = run_download(&fast_cfg(), &mut v, &mut lossless())
            .result
            .unwrap();
        let flavor = if kind == Kind::Px4 {
            Some(Autopilot::Px4)
        } else {
            Some(Autopilot::Ardupilot)
        };
        let mut sent = mission(50);
        for it in &mut sent {
            it.target_system = 1;
            it.target_component = 1;
        }
        compare_missions(&sent, &d.items, flavor).unwrap();
    }
}

#[test]
fn lossy_uploads_succeed_at_30_percent_both_ways_with_duplicates() {
    let cfg = fast_cfg();
    let mut slowest = 0;
    for kind in [Kind::ArduPilot, Kind::Px4] {
        for seed in 0..12 {
            let mut v = Vehicle::new(kind);
            let r = run_upload(kind, 200, &cfg, &mut v, &mut lossy(0.30, 0.05, seed));
            let o = r
                .result
                .unwrap_or_else(|e| panic!("{kind:?} seed {seed}: {e}"));
            assert!(o.resends > 0);
            // ACK lost is allowed; the vehicle must hold every item either way.
            assert_eq!(v.stored.len(), 200, "{kind:?} seed {seed}");
            for (i, it) in v.stored.iter().enumerate() {
                assert_eq!(usize::from(it.seq), i);
            }
            slowest = slowest.max(r.elapsed_ms);
        }
    }
    // 200 items at 50 ms resend and 30 % loss: well under the vehicles' give-up times per item.
    assert!(slowest < 120_000, "slowest simulated upload {slowest} ms");
}

#[test]
fn own_timer_alone_completes_lossy_uploads() {
    // An ArduPilot-like vehicle that re-requests only every 3 s (not 1 s), 30 % loss both ways:
    // our resend bursts, widened by its INVALID_SEQUENCE NACKs, must find the item it waits for
    // even after several lost requests in a row. (A PX4-like vehicle ignores out-of-sequence
    // items silently and re-requests every 250 ms, so its own re-request does this.)
    for kind in [Kind::ArduPilot] {
        for seed in 0..6 {
            let mut v = Vehicle::new(kind);
            v.slow_rerequest = true;
            let r = run_upload(
                kind,
                200,
                &fast_cfg(),
                &mut v,
                &mut lossy(0.3, 0.0, 100 + seed),
            );
            let o = r
                .result
                .unwrap_or_else(|e| panic!("{kind:?} seed {seed}: {e}"));
            if o.ack == AckState::Accepted && !o.verify_required {
                // a plain success: the vehicle requested the last item
            }
            assert_eq!(v.stored.len(), 200);
            assert!(
                r.elapsed_ms < 60_000,
                "{kind:?} seed {seed}: {} ms",
                r.elapsed_ms
            );
        }
    }
}

#[test]
fn speculation_beats_ardupilot_rerequest_when_requests_are_lost() {
    // Loss only on the vehicle → us direction: with speculation the upload never waits for the
    // vehicle's 1 s re-request; without, it often does.
    let mut with = 0;
    let mut without = 0;
    for seed in 0..5 {
        let mut cfg = fast_cfg();
        let mut v = Vehicle::new(Kind::ArduPilot);
        let mut l = lossy(0.0, 0.0, seed);
        l.loss_down = 0.3;
        with += run_upload(Kind::ArduPilot, 100, &cfg, &mut v, &mut l).elapsed_ms;
        cfg.speculative_next = false;
        let mut v = Vehicle::new(Kind::ArduPilot);
        let mut l = lossy(0.0, 0.0, seed);
        l.loss_down = 0.3;
        let r = run_upload(Kind::ArduPilot, 100, &cfg, &mut v, &mut l);
        without += r.elapsed_ms;
    }
    assert!(with * 2 < without, "with {with} ms, without {without} ms");
}

#[test]
fn every_nack_has_its_own_error() {
    use MavMissionResult::*;
    let cases = [
        (MAV_MISSION_ERROR, "VehicleError"),
        (MAV_MISSION_UNSUPPORTED_FRAME, "UnsupportedFrame"),
        (MAV_MISSION_UNSUPPORTED, "Unsupported"),
        (MAV_MISSION_NO_SPACE, "NoSpace"),
        (MAV_MISSION_INVALID, "Invalid"),
        (MAV_MISSION_INVALID_PARAM1, "InvalidParam1"),
        (MAV_MISSION_INVALID_PARAM2, "InvalidParam2"),
        (MAV_MISSION_INVALID_PARAM3, "InvalidParam3"),
        (MAV_MISSION_INVALID_PARAM4, "InvalidParam4"),
        (MAV_MISSION_INVALID_PARAM5_X, "InvalidParam5"),
        (MAV_MISSION_INVALID_PARAM6_Y, "InvalidParam6"),
        (MAV_MISSION_INVALID_PARAM7, "InvalidParam7"),
        (MAV_MISSION_DENIED, "Denied"),
        (MAV_MISSION_OPERATION_CANCELLED, "Cancelled"),
    ];
    for (res, name) in cases {
        let mut v = Vehicle::new(Kind::Px4);
        v.nack_with = Some(res);
        let e = run_upload(Kind::Px4, 10, &fast_cfg(), &mut v, &mut lossless())
            .result
            .unwrap_err();
        let got = match &e {
            MissionError::Rejected { result, .. } => match e.invalid_param() {
                Some(n) => format!("InvalidParam{n}"),
                None => match result {
                    MAV_MISSION_ERROR => "VehicleError".into(),
                    MAV_MISSION_UNSUPPORTED_FRAME => "UnsupportedFrame".into(),
                    MAV_MISSION_UNSUPPORTED => "Unsupported".into(),
                    MAV_MISSION_NO_SPACE => "NoSpace".into(),
                    MAV_MISSION_INVALID => "Invalid".into(),
                    MAV_MISSION_DENIED => "Denied".into(),
                    MAV_MISSION_OPERATION_CANCELLED => "Cancelled".into(),
                    other => format!("{other:?}"),
                },
            },
            other => format!("{other:?}"),
        };
        assert_eq!(got, name);
        assert_eq!(e.step(), Some(Step::Items));
        // PX4 is double-buffered: the old mission survives.
        assert_eq!(e.previous(), Some(PreviousMission::Intact));
        assert!(
            e.to_string().contains("previous mission is still in place"),
            "{e}"
        );
    }
    // INVALID_SEQUENCE mid-upload is tolerated, not an error.
    let mut m =
        UploadMachine::new(&mission(3), TGT, Some(Autopilot::Ardupilot), &fast_cfg()).unwrap();
    m.step(Event::Start);
    let req = MavMessage::MISSION_REQUEST(::mavlink::dialects::common::MISSION_REQUEST_DATA {
        seq: 0,
        target_system: 1,
        target_component: 191,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    let a = m.step(Event::Message(&req));
    assert!(matches!(&a[0], Action::Send(MavMessage::MISSION_ITEM_INT(i)) if i.seq == 0));
    let nack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 191,
        mavtype: MAV_MISSION_INVALID_SEQUENCE,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    assert!(m.step(Event::Message(&nack)).is_empty());
    assert!(!m.is_done());
}

#[test]
fn no_space_at_count_and_ardupilot_partial_write_is_reported() {
    let mut v = Vehicle::new(Kind::ArduPilot);
    v.capacity = 100;
    let e = run_upload(Kind::ArduPilot, 101, &fast_cfg(), &mut v, &mut lossless())
        .result
        .unwrap_err();
    assert!(
        matches!(
            e,
            MissionError::Rejected {
                result: MavMissionResult::MAV_MISSION_NO_SPACE,
                step: Step::Count,
                ..
            }
        ),
        "{e:?}"
    );
    assert_eq!(e.previous(), Some(PreviousMission::Intact));
    // ArduPilot NACKing mid-upload: items were written in place, so the old mission may be gone.
    let mut v = Vehicle::new(Kind::ArduPilot);
    v.nack_with = Some(MavMissionResult::MAV_MISSION_INVALID_PARAM1);
    let e = run_upload(Kind::ArduPilot, 10, &fast_cfg(), &mut v, &mut lossless())
        .result
        .unwrap_err();
    assert_eq!(e.previous(), Some(PreviousMission::MaybeChanged));
    assert!(e.to_string().contains("may be partly overwritten"), "{e}");
}

#[test]
fn silent_vehicle_times_out_within_the_budget() {
    let cfg = fast_cfg();
    let mut v = Vehicle::new(Kind::ArduPilot);
    v.silent = true;
    let r = run_upload(Kind::ArduPilot, 10, &cfg, &mut v, &mut lossless());
    let e = r.result.unwrap_err();
    assert!(
        matches!(
            e,
            MissionError::Timeout {
                step: Step::Count,
                ..
            }
        ),
        "{e:?}"
    );
    let bound = cfg.count_timeout.as_millis() as u64 * u64::from(cfg.retries + 1);
    assert!(
        r.elapsed_ms <= bound + bound / 10,
        "{} ms > {bound} ms",
        r.elapsed_ms
    );
    assert!(
        r.elapsed_ms + 2 >= bound,
        "gave up early: {} ms",
        r.elapsed_ms
    );
    let period = cfg.item_timeout.as_millis() as u64;
    assert_eq!(
        r.sent as u64,
        bound / period,
        "COUNT resent every item_timeout"
    );
}

#[test]
fn vehicle_going_silent_mid_upload_times_out_in_items() {
    let cfg = fast_cfg();
    let items = mission(40);
    let mut m = UploadMachine::new(&items, TGT, Some(Autopilot::Px4), &cfg).unwrap();
    m.step(Event::Start);
    let req = |seq| {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 1,
            target_component: 191,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        })
    };
    m.step(Event::Message(&req(0)));
    m.step(Event::Message(&req(1)));
    let mut ticks = 0;
    let err = loop {
        ticks += 1;
        assert!(ticks < 1000);
        let mut a = m.step(Event::Timeout);
        if let Some(Action::Finish(_)) = a.last() {
            match a.pop() {
                Some(Action::Finish(Err(e))) => break e,
                other => panic!("{other:?}"),
            }
        }
        // resends the pending item (1) and speculatively the next (2)
        let seqs: Vec<u16> = a
            .iter()
            .filter_map(|x| match x {
                Action::Send(MavMessage::MISSION_ITEM_INT(i)) => Some(i.seq),
                _ => None,
            })
            .collect();
        // a silent vehicle: pending first, consecutive, at most 4 (no flood)
        assert_eq!(seqs, (1..=(ticks as u16 + 1).min(4)).collect::<Vec<u16>>());
    };
    assert!(
        matches!(
            err,
            MissionError::Timeout {
                step: Step::Items,
                seq: Some(1),
                ..
            }
        ),
        "{err:?}"
    );
    // (retries + 1) × ack_timeout of silence, in item_timeout ticks
    let expected = (cfg.ack_timeout * (cfg.retries + 1)).as_millis() / cfg.item_timeout.as_millis();
    assert_eq!(ticks as u128, expected);
}

#[test]
fn resend_burst_grows_only_while_the_vehicle_answers() {
    let cfg = fast_cfg();
    let mut m = UploadMachine::new(&mission(60), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    m.step(Event::Start);
    let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 0,
        target_system: 1,
        target_component: 191,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    m.step(Event::Message(&req));
    let nack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 191,
        mavtype: MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    let sent = |a: &[Action<UploadOutcome>]| -> Vec<u16> {
        a.iter()
            .filter_map(|x| match x {
                Action::Send(MavMessage::MISSION_ITEM_INT(i)) => Some(i.seq),
                _ => None,
            })
            .collect()
    };
    assert_eq!(sent(&m.step(Event::Timeout)), vec![0, 1]);
    // NACKs: the vehicle is there but waits for something else: widen.
    m.step(Event::Message(&nack));
    assert_eq!(sent(&m.step(Event::Timeout)), vec![0, 1, 2]);
    m.step(Event::Message(&nack));
    assert_eq!(sent(&m.step(Event::Timeout)), vec![0, 1, 2, 3]);
    assert_eq!(sent(&m.step(Event::Timeout)), vec![0, 1, 2, 3, 4]);
    // silence: no wider than it is (above the silent cap of 4)
    assert_eq!(sent(&m.step(Event::Timeout)), vec![0, 1, 2, 3, 4]);
    assert_eq!(sent(&m.step(Event::Timeout)), vec![0, 1, 2, 3, 4]);
    // progress resets to two
    let req5 = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 4,
        ..match req {
            MavMessage::MISSION_REQUEST_INT(ref r) => r.clone(),
            _ => unreachable!(),
        }
    });
    // Item 4's last copy went out after item 3's: on an in-order link it reaches the vehicle
    // after whatever copy of 3 it stored, so the request for 4 is not answered again.
    assert_eq!(sent(&m.step(Event::Message(&req5))), Vec::<u16>::new());
    assert_eq!(sent(&m.step(Event::Timeout)), vec![4, 5]);
    assert_eq!(sent(&m.step(Event::Timeout)), vec![4, 5, 6]);
}

#[test]
fn stale_and_out_of_range_requests_are_ignored() {
    let cfg = fast_cfg();
    let mut m = UploadMachine::new(&mission(5), TGT, Some(Autopilot::Px4), &cfg).unwrap();
    m.step(Event::Start);
    let req = |seq, mt| {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 1,
            target_component: 191,
            mission_type: mt,
        })
    };
    let mission_t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    // beyond the next item: ignored
    assert!(m.step(Event::Message(&req(3, mission_t))).is_empty());
    // other mission type: ignored
    assert!(m
        .step(Event::Message(&req(
            0,
            MavMissionType::MAV_MISSION_TYPE_FENCE
        )))
        .is_empty());
    // seq 0 answered, then a duplicate answered again, then stale after progress ignored
    assert_eq!(m.step(Event::Message(&req(0, mission_t))).len(), 2);
    assert_eq!(m.step(Event::Message(&req(0, mission_t))).len(), 2);
    assert_eq!(m.step(Event::Message(&req(1, mission_t))).len(), 2);
    assert!(m.step(Event::Message(&req(0, mission_t))).is_empty());
    // beyond the mission: ignored
    assert!(m.step(Event::Message(&req(9, mission_t))).is_empty());
    // ACCEPTED before every item was requested: protocol error, never success
    let ack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 191,
        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
        mission_type: mission_t,
        opaque_id: 0,
    });
    let a = m.step(Event::Message(&ack));
    assert!(
        matches!(&a[..], [Action::Finish(Err(MissionError::Protocol { .. }))]),
        "{a:?}"
    );
}

#[test]
fn late_error_nack_at_count_is_tolerated_a_lasting_one_reported() {
    let cfg = fast_cfg();
    let err = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 191,
        mavtype: MavMissionResult::MAV_MISSION_ERROR,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    let req0 = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 0,
        target_system: 1,
        target_component: 191,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    let mut m = UploadMachine::new(&mission(5), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    m.step(Event::Start);
    assert!(m.step(Event::Message(&err)).is_empty());
    assert!(!m.is_done());
    let a = m.step(Event::Message(&req0));
    assert!(matches!(&a[0], Action::Send(MavMessage::MISSION_ITEM_INT(i)) if i.seq == 0));
    // a vehicle that answers every COUNT with ERROR: reported as ERROR after the budget
    let mut m = UploadMachine::new(&mission(5), TGT, Some(Autopilot::Px4), &cfg).unwrap();
    m.step(Event::Start);
    let e = loop {
        m.step(Event::Message(&err));
        if let Some(Action::Finish(r)) = m.step(Event::Timeout).pop() {
            break r.unwrap_err();
        }
    };
    assert!(
        matches!(
            e,
            MissionError::Rejected {
                result: MavMissionResult::MAV_MISSION_ERROR,
                step: Step::Count,
                ..
            }
        ),
        "{e:?}"
    );
    assert_eq!(e.previous(), Some(PreviousMission::Intact));
}

#[test]
fn stale_ack_before_any_request_is_ignored() {
    let mut m = UploadMachine::new(&mission(5), TGT, Some(Autopilot::Px4), &fast_cfg()).unwrap();
    m.step(Event::Start);
    let ack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 191,
        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 7,
    });
    assert!(m.step(Event::Message(&ack)).is_empty());
    assert!(!m.is_done());
}

#[test]
fn lost_final_ack_is_reported_as_missing_for_readback() {
    for kind in [Kind::ArduPilot, Kind::Px4] {
        let mut v = Vehicle::new(kind);
        v.swallow_final_ack = true;
        let r = run_upload(kind, 20, &fast_cfg(), &mut v, &mut lossless());
        let o = r.result.unwrap();
        assert_eq!(o.ack, AckState::Missing, "{kind:?}");
        assert_eq!(v.stored.len(), 20);
    }
    // PX4 re-ACKs a duplicate last item: one lost ACK is recovered without readback.
    let mut m = UploadMachine::new(&mission(2), TGT, Some(Autopilot::Px4), &fast_cfg()).unwrap();
    m.step(Event::Start);
    for s in 0..2 {
        m.step(Event::Message(&MavMessage::MISSION_REQUEST_INT(
            MISSION_REQUEST_INT_DATA {
                seq: s,
                target_system: 1,
                target_component: 191,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        )));
    }
    let a = m.step(Event::Timeout);
    assert!(matches!(&a[0], Action::Send(MavMessage::MISSION_ITEM_INT(i)) if i.seq == 1));
}

#[test]
fn reboot_mid_upload_restarts_then_gives_up() {
    let mut v = Vehicle::new(Kind::ArduPilot);
    v.reboot_at = Some(30);
    let r = run_upload(Kind::ArduPilot, 60, &fast_cfg(), &mut v, &mut lossless());
    let o = r.result.unwrap();
    assert_eq!(o.restarts, 1);
    assert_eq!(v.stored.len(), 60);
    // Budget 0: the reboot is reported, never success.
    let cfg = UploadConfig {
        max_restarts: 0,
        ..fast_cfg()
    };
    let mut v = Vehicle::new(Kind::ArduPilot);
    v.reboot_at = Some(30);
    let e = run_upload(Kind::ArduPilot, 60, &cfg, &mut v, &mut lossless())
        .result
        .unwrap_err();
    assert!(matches!(e, MissionError::VehicleRebooted { .. }), "{e:?}");
}

#[test]
fn empty_upload_is_a_clear() {
    let mut v = Vehicle::new(Kind::Px4);
    v.stored = mission(3);
    let o = run_upload(Kind::Px4, 0, &fast_cfg(), &mut v, &mut lossless())
        .result
        .unwrap();
    assert_eq!(o.ack, AckState::Accepted);
    assert!(v.stored.is_empty());
}

#[test]
fn bad_missions_are_refused_before_sending() {
    let cfg = fast_cfg();
    let mut items = mission(3);
    items[2].seq = 5;
    assert!(matches!(
        UploadMachine::new(&items, TGT, Some(Autopilot::Px4), &cfg),
        Err(MissionError::InvalidMission(_))
    ));
    let mut items = mission(3);
    items[1].mission_type = MavMissionType::MAV_MISSION_TYPE_FENCE;
    assert!(UploadMachine::new(&items, TGT, Some(Autopilot::Px4), &cfg).is_err());
    let mut items = mission(3);
    items[1].param1 = f32::INFINITY;
    assert!(UploadMachine::new(&items, TGT, Some(Autopilot::Px4), &cfg).is_err());
    let bad = UploadConfig {
        item_timeout: Duration::ZERO,
        ..cfg.clone()
    };
    let e = UploadMachine::new(&mission(3), TGT, Some(Autopilot::Px4), &bad).unwrap_err();
    assert!(e.to_string().contains("item_timeout"), "{e}");
}

#[test]
fn lossy_download_pipelines_and_completes() {
    let mut v = Vehicle::new(Kind::Px4);
    v.stored = mission(300);
    let mut cfg = fast_cfg();
    let lossless_ms = run_download(&cfg, &mut v, &mut lossless()).elapsed_ms;
    // 300 items, 8 in flight, one message per simulated ms each way: far less than 300 round trips
    assert!(lossless_ms < 150, "{lossless_ms} ms");
    for seed in 0..6 {
        let r = run_download(&cfg, &mut v, &mut lossy(0.3, 0.05, seed));
        let d = r.result.unwrap();
        assert_eq!(d.items.len(), 300);
        assert!(d
            .items
            .iter()
            .enumerate()
            .all(|(i, it)| usize::from(it.seq) == i));
    }
    cfg.download_window = 1;
    let r = run_download(&cfg, &mut v, &mut lossless());
    assert_eq!(r.result.unwrap().items.len(), 300);
}

#[test]
fn download_tolerates_busy_and_stale_nacks_then_reports_them() {
    let cfg = fast_cfg();
    let nack = |r| {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: 1,
            target_component: 191,
            mavtype: r,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        })
    };
    // A late ERROR (for an item of the upload just finished) does not end the download.
    let mut m = DownloadMachine::new(TGT, &cfg).unwrap();
    m.step(Event::Start);
    assert!(m
        .step(Event::Message(&nack(MavMissionResult::MAV_MISSION_ERROR)))
        .is_empty());
    let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 1,
        target_system: 1,
        target_component: 191,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    let a = m.step(Event::Message(&count));
    assert!(matches!(&a[0], Action::Send(MavMessage::MISSION_REQUEST_INT(r)) if r.seq == 0));
    // A vehicle that stays busy: DENIED reported once the budget is spent.
    let mut m = DownloadMachine::new(TGT, &cfg).unwrap();
    m.step(Event::Start);
    let mut ticks = 0;
    let e = loop {
        ticks += 1;
        assert!(ticks < 1000);
        m.step(Event::Message(&nack(MavMissionResult::MAV_MISSION_DENIED)));
        if let Some(Action::Finish(r)) = m.step(Event::Timeout).pop() {
            break r.unwrap_err();
        }
    };
    assert!(
        matches!(
            e,
            MissionError::Rejected {
                result: MavMissionResult::MAV_MISSION_DENIED,
                step: Step::DownloadCount,
                ..
            }
        ),
        "{e:?}"
    );
    // Any other NACK ends it at once.
    let mut m = DownloadMachine::new(TGT, &cfg).unwrap();
    m.step(Event::Start);
    let a = m.step(Event::Message(&nack(
        MavMissionResult::MAV_MISSION_UNSUPPORTED,
    )));
    assert!(matches!(
        &a[..],
        [Action::Finish(Err(MissionError::Rejected {
            result: MavMissionResult::MAV_MISSION_UNSUPPORTED,
            ..
        }))]
    ));
}

#[test]
fn download_of_silent_vehicle_times_out() {
    let mut v = Vehicle::new(Kind::Px4);
    v.silent = true;
    let e = run_download(&fast_cfg(), &mut v, &mut lossless())
        .result
        .unwrap_err();
    assert!(
        matches!(
            e,
            MissionError::Timeout {
                step: Step::DownloadCount,
                ..
            }
        ),
        "{e:?}"
    );
}

#[test]
fn compare_respects_precision_and_ardupilot_home() {
    let sent = mission(4);
    let mut got = sent.clone();
    compare_missions(&sent, &got, Some(Autopilot::Px4)).unwrap();
    got[0].x += 100; // home overwritten: fine on ArduPilot only
    compare_missions(&sent, &got, Some(Autopilot::Ardupilot)).unwrap();
    assert!(compare_missions(&sent, &got, Some(Autopilot::Px4)).is_err());
    let mut got = sent.clone();
    got[2].z += 0.004; // below cm storage precision
    got[2].frame = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT;
    compare_missions(&sent, &got, Some(Autopilot::Px4)).unwrap();
    got[2].z += 0.05;
    let e = compare_missions(&sent, &got, Some(Autopilot::Px4)).unwrap_err();
    assert!(
        matches!(
            e,
            MissionError::Mismatch {
                seq: 2,
                field: "z",
                ..
            }
        ),
        "{e:?}"
    );
    let mut got = sent.clone();
    got[3].y += 2;
    assert!(matches!(
        compare_missions(&sent, &got, Some(Autopilot::Px4)),
        Err(MissionError::Mismatch {
            seq: 3,
            field: "y",
            ..
        })
    ));
    let mut got = sent.clone();
    got[1].command = MavCmd::MAV_CMD_NAV_LOITER_TIME;
    assert!(compare_missions(&sent, &got, Some(Autopilot::Ardupilot)).is_err());
    let mut got = sent.clone();
    got[1].param4 = 0.0; // ArduPilot Copter drops NAV_WAYPOINT yaw
    compare_missions(&sent, &got, Some(Autopilot::Ardupilot)).unwrap();
    assert!(compare_missions(&sent, &got, Some(Autopilot::Px4)).is_err());
    assert!(matches!(
        compare_missions(&sent, &sent[..3], Some(Autopilot::Px4)),
        Err(MissionError::CountMismatch {
            expected: 4,
            got: 3,
            ..
        })
    ));
}

#[test]
fn ardupilot_reads_do_items_back_in_frame_global_without_location() {
    // What ArduCopter 4.5.7 SITL returns for a DO_CHANGE_SPEED sent in MAV_FRAME_MISSION.
    let mut sent = mission(4);
    sent[2].command = MavCmd::MAV_CMD_DO_CHANGE_SPEED;
    sent[2].frame = MavFrame::MAV_FRAME_MISSION;
    sent[2].param1 = 1.0;
    sent[2].param2 = 7.5;
    sent[2].param3 = -1.0;
    let mut got = sent.clone();
    got[2].frame = MavFrame::MAV_FRAME_GLOBAL;
    got[2].x = 0;
    got[2].y = 0;
    got[2].z = 0.0;
    compare_missions(&sent, &got, Some(Autopilot::Ardupilot)).unwrap();
    // PX4 (and an unknown autopilot) keep the frame: the same read-back is a mismatch.
    for other in [Some(Autopilot::Px4), None] {
        let e = compare_missions(&sent, &got, other).unwrap_err();
        assert!(
            matches!(
                e,
                MissionError::Mismatch {
                    seq: 2,
                    field: "frame",
                    ..
                }
            ),
            "{e:?}"
        );
    }
    // A NAV item keeps its frame on ArduPilot too.
    let mut got = sent.clone();
    got[1].frame = MavFrame::MAV_FRAME_GLOBAL;
    let e = compare_missions(&sent, &got, Some(Autopilot::Ardupilot)).unwrap_err();
    assert!(
        matches!(
            e,
            MissionError::Mismatch {
                seq: 1,
                field: "frame",
                ..
            }
        ),
        "{e:?}"
    );
    // The DO item's stored params are still compared.
    let mut got = sent.clone();
    got[2].frame = MavFrame::MAV_FRAME_GLOBAL;
    got[2].param2 = 5.0;
    let e = compare_missions(&sent, &got, Some(Autopilot::Ardupilot)).unwrap_err();
    assert!(
        matches!(
            e,
            MissionError::Mismatch {
                seq: 2,
                field: "param2",
                ..
            }
        ),
        "{e:?}"
    );
}

#[test]
fn reboot_watch_detects_boot_clock_going_back() {
    use ::mavlink::dialects::common::GLOBAL_POSITION_INT_DATA;
    let gp = |t| {
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms: t,
            ..Default::default()
        })
    };
    let mut w = RebootWatch::default();
    assert!(!w.observe(&gp(50_000)));
    assert!(!w.observe(&gp(50_100)));
    assert!(!w.observe(&gp(49_500))); // reordering, not a reboot
    assert!(w.observe(&gp(200)));
    assert!(!w.observe(&gp(400)));
}

#[test]
fn set_current_confirmation_follows_each_autopilot() {
    // home, takeoff, wp, DO_CHANGE_SPEED, wp, DO_CHANGE_SPEED (the daemon-short layout, cut).
    let mut m = mission(6);
    m[1].command = MavCmd::MAV_CMD_NAV_TAKEOFF;
    m[3].command = MavCmd::MAV_CMD_DO_CHANGE_SPEED;
    m[5].command = MavCmd::MAV_CMD_DO_CHANGE_SPEED;
    assert_eq!(next_nav(&m, 3), Some(4));
    assert_eq!(next_nav(&m, 4), Some(4));
    assert_eq!(next_nav(&m, 5), None);
    let ap = Some(Autopilot::Ardupilot);
    let px = Some(Autopilot::Px4);
    // ArduCopter 4.5.7 SITL: the command to DO item 3 is answered with MISSION_CURRENT 4.
    assert!(confirms_current(ap, Some(&m), 3, true, 4));
    assert!(confirms_current(ap, Some(&m), 3, true, 3));
    assert!(!confirms_current(ap, Some(&m), 3, true, 2));
    assert!(!confirms_current(ap, Some(&m), 3, true, 5));
    assert!(!confirms_current(ap, Some(&m), 2, true, 4));
    // Without the mission: at or after the seq asked for.
    assert!(confirms_current(ap, None, 3, true, 4));
    assert!(!confirms_current(ap, None, 3, true, 2));
    // The MISSION_SET_CURRENT message is echoed by ArduPilot; PX4 reports what was set.
    assert!(confirms_current(ap, Some(&m), 3, false, 3));
    assert!(!confirms_current(ap, Some(&m), 3, false, 4));
    assert!(confirms_current(px, Some(&m), 3, true, 3));
    assert!(!confirms_current(px, Some(&m), 3, true, 4));
    assert!(!confirms_current(None, None, 3, true, 4));
}

#[test]
fn ardupilot_no_space_while_booting_is_retried_a_real_one_is_not() {
    use ::mavlink::dialects::common::{MISSION_REQUEST_DATA, STATUSTEXT_DATA};
    let nack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 191,
        mavtype: MavMissionResult::MAV_MISSION_NO_SPACE,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    let text = |s: &str| {
        let mut t = STATUSTEXT_DATA::default();
        t.text[..s.len()].copy_from_slice(s.as_bytes());
        MavMessage::STATUSTEXT(t)
    };
    let req0 = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq: 0,
        target_system: 1,
        target_component: 191,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    let is_count = |a: &[Action<UploadOutcome>]| {
        a.iter()
            .any(|x| matches!(x, Action::Send(MavMessage::MISSION_COUNT(_))))
    };
    // Booting (what ArduCopter 4.5.7 SITL sends before it is ready): COUNT again, then it
    // requests item 0 and the upload goes on.
    let ap = Some(Autopilot::Ardupilot);
    let mut m = UploadMachine::new(&mission(3), TGT, ap, &fast_cfg()).unwrap();
    assert!(is_count(&m.step(Event::Start)));
    for _ in 0..3 {
        assert!(m.step(Event::Message(&nack)).is_empty());
        m.step(Event::Message(&text("Only 0 items are supported")));
        assert!(is_count(&m.step(Event::Timeout)));
        assert!(!m.is_done());
    }
    let a = m.step(Event::Message(&req0));
    assert!(matches!(&a[0], Action::Send(MavMessage::MISSION_ITEM_INT(i)) if i.seq == 0));
    // A NO_SPACE without the booting text (the mission is too long: "Only 700 items are
    // supported") ends the upload at the next tick, the previous mission intact.
    let mut m = UploadMachine::new(&mission(3), TGT, ap, &fast_cfg()).unwrap();
    m.step(Event::Start);
    m.step(Event::Message(&nack));
    m.step(Event::Message(&text("Only 700 items are supported")));
    let a = m.step(Event::Timeout);
    assert!(
        matches!(
            &a[..],
            [Action::Finish(Err(MissionError::Rejected {
                result: MavMissionResult::MAV_MISSION_NO_SPACE,
                step: Step::Count,
                previous: PreviousMission::Intact,
                ..
            }))]
        ),
        "{a:?}"
    );
    // PX4 has no such state: its NO_SPACE ends the upload at once.
    let mut m = UploadMachine::new(&mission(3), TGT, Some(Autopilot::Px4), &fast_cfg()).unwrap();
    m.step(Event::Start);
    let a = m.step(Event::Message(&nack));
    assert!(
        matches!(
            &a[..],
            [Action::Finish(Err(MissionError::Rejected {
                result: MavMissionResult::MAV_MISSION_NO_SPACE,
                ..
            }))]
        ),
        "{a:?}"
    );
    // A vehicle that keeps booting is bounded by the COUNT step's silence budget.
    let mut m = UploadMachine::new(&mission(3), TGT, ap, &fast_cfg()).unwrap();
    m.step(Event::Start);
    let mut done = None;
    for i in 0..1000 {
        m.step(Event::Message(&nack));
        m.step(Event::Message(&text("Only 0 items are supported")));
        let a = m.step(Event::Timeout);
        if let Some(Action::Finish(r)) = a.into_iter().last() {
            done = Some((i, r));
            break;
        }
    }
    let (i, r) = done.expect("bounded");
    assert!(
        matches!(
            r,
            Err(MissionError::Rejected {
                result: MavMissionResult::MAV_MISSION_NO_SPACE,
                ..
            })
        ),
        "{r:?}"
    );
    // fast_cfg: 300 ms count timeout x 6, resent every 50 ms.
    assert!((30..=40).contains(&i), "{i}");
}

#[test]
fn item_timer_follows_the_measured_round_trip() {
    let ms = Duration::from_millis;
    let req = |seq| {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 1,
            target_component: 191,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        })
    };
    let arm_of = |a: &[Action<UploadOutcome>]| {
        a.iter().find_map(|x| match x {
            Action::Arm(d) => Some(*d),
            _ => None,
        })
    };
    let cfg = UploadConfig {
        upload_window: 1,
        ..UploadConfig::default()
    };
    for (answer_ms, lo, hi) in [(3u64, 20u64, 20u64), (100, 100, 250)] {
        let mut m = UploadMachine::new(&mission(50), TGT, Some(Autopilot::Px4), &cfg).unwrap();
        m.step_at(ms(0), Event::Start);
        let mut t = 0;
        let mut last = None;
        for seq in 0..40u16 {
            t += answer_ms;
            last = arm_of(&m.step_at(ms(t), Event::Message(&req(seq))));
        }
        let armed = last.unwrap();
        assert!(
            armed >= ms(lo) && armed <= ms(hi),
            "{answer_ms} ms answers: {armed:?}"
        );
        assert_eq!(m.rtt().samples(), 40);
        // Timeouts in a row double it, up to the fixed timeout.
        let a1 = arm_of(&m.step_at(ms(t) + armed, Event::Timeout)).unwrap();
        assert_eq!(a1, (armed * 2).min(cfg.item_timeout));
        let mut a = a1;
        for _ in 0..6 {
            a = arm_of(&m.step_at(ms(t), Event::Timeout)).unwrap();
        }
        assert_eq!(a, cfg.item_timeout);
    }
    // A resent item gives no sample (Karn): the vehicle's answer may be to either copy.
    let mut m = UploadMachine::new(&mission(5), TGT, Some(Autopilot::Px4), &cfg).unwrap();
    m.step_at(ms(0), Event::Start);
    m.step_at(ms(3), Event::Message(&req(0)));
    m.step_at(ms(300), Event::Timeout); // item 0 (and 1) resent
    m.step_at(ms(305), Event::Message(&req(1)));
    assert_eq!(m.rtt().samples(), 1, "only COUNT -> request 0");
    // Fixed timer when asked.
    let fixed = UploadConfig {
        adaptive_timeout: false,
        ..UploadConfig::default()
    };
    let mut m = UploadMachine::new(&mission(5), TGT, Some(Autopilot::Px4), &fixed).unwrap();
    m.step_at(ms(0), Event::Start);
    assert_eq!(
        arm_of(&m.step_at(ms(3), Event::Message(&req(0)))),
        Some(ms(250))
    );
}

#[test]
fn adaptive_timer_speeds_up_lossy_uploads_and_downloads() {
    // The simulated vehicles answer within the millisecond: the measured timer sits at its
    // 20 ms floor instead of the fixed 250 ms.
    for kind in [Kind::ArduPilot, Kind::Px4] {
        let mut elapsed = vec![];
        for adaptive in [false, true] {
            let cfg = UploadConfig {
                adaptive_timeout: adaptive,
                ..UploadConfig::default()
            };
            let mut total = 0;
            for seed in 1..=4 {
                let mut v = Vehicle::new(kind);
                let items = mission(100);
                let ap = match kind {
                    Kind::ArduPilot => Autopilot::Ardupilot,
                    Kind::Px4 => Autopilot::Px4,
                };
                let mut m = UploadMachine::new(&items, TGT, Some(ap), &cfg).unwrap();
                let r = simulate_at(
                    |t, e| m.step_at(t, e),
                    &mut v,
                    &mut lossy(0.3, 0.0, seed),
                    600_000,
                );
                r.result.expect("upload");
                let mut d = DownloadMachine::new(TGT, &cfg).unwrap();
                d.seed_rtt(m.rtt());
                let got = simulate_at(
                    |t, e| d.step_at(t, e),
                    &mut v,
                    &mut lossy(0.3, 0.0, seed + 100),
                    600_000,
                );
                assert_eq!(got.result.expect("download").items.len(), 100);
                total += r.elapsed_ms + got.elapsed_ms;
            }
            elapsed.push(total);
        }
        assert!(
            elapsed[1] * 2 < elapsed[0],
            "{kind:?}: fixed {} ms, adaptive {} ms (4 uploads + downloads at 30 % loss)",
            elapsed[0],
            elapsed[1]
        );
    }
}
