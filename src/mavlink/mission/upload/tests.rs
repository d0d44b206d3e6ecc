//! The send window and the loss fixes of the upload machine: unit tests, and a simulated
//! vehicle (ArduCopter's loop-pass processing or PX4's one-by-one) over an in-order link.

use super::super::{Action, Event, UploadConfig};
use super::{AckState, UploadMachine, UploadOutcome};
use crate::autopilot::Autopilot;
use ::mavlink::dialects::common::{
    MavCmd, MavFrame, MavMessage, MavMissionResult, MavMissionType, MISSION_ACK_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
};
use std::collections::VecDeque;
use std::time::Duration;

const TGT: (u8, u8) = (1, 1);
const MT: MavMissionType = MavMissionType::MAV_MISSION_TYPE_MISSION;

fn ms(v: f64) -> Duration {
    Duration::from_secs_f64(v / 1000.0)
}

fn mission(n: u16) -> Vec<MISSION_ITEM_INT_DATA> {
    (0..n)
        .map(|seq| MISSION_ITEM_INT_DATA {
            param1: 0.0,
            param2: 0.0,
            param3: 0.0,
            param4: 0.0,
            x: 473_977_420 + i32::from(seq),
            y: 85_455_940,
            z: 20.0,
            seq,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: 0,
            target_component: 0,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            current: 0,
            autocontinue: 1,
            mission_type: MT,
        })
        .collect()
}

fn req(seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: 1,
        target_component: 191,
        mission_type: MT,
    })
}

fn ack(r: MavMissionResult) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 1,
        target_component: 191,
        mavtype: r,
        mission_type: MT,
        opaque_id: 0,
    })
}

fn items_sent(a: &[Action<UploadOutcome>]) -> Vec<u16> {
    a.iter()
        .filter_map(|x| match x {
            Action::Send(MavMessage::MISSION_ITEM_INT(i)) => Some(i.seq),
            _ => None,
        })
        .collect()
}

fn armed(a: &[Action<UploadOutcome>]) -> Option<Duration> {
    a.iter().rev().find_map(|x| match x {
        Action::Arm(d) => Some(*d),
        _ => None,
    })
}

fn finished(a: &[Action<UploadOutcome>]) -> Option<&UploadOutcome> {
    a.iter().find_map(|x| match x {
        Action::Finish(Ok(o)) => Some(o),
        _ => None,
    })
}

#[test]
fn the_window_sends_ahead_once_the_rate_grows_and_never_twice_what_is_in_flight() {
    let cfg = UploadConfig::default();
    let mut m = UploadMachine::new(&mission(100), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    m.step_at(ms(0.0), Event::Start);
    // Two items in flight from the start: the first request brings its item and the next;
    // every later request only the one new item (the one it asks for is on its way).
    let mut t = 5.0;
    let sent = |m: &mut UploadMachine, t: f64, s: u16| {
        items_sent(&m.step_at(ms(t), Event::Message(&req(s))))
    };
    assert_eq!(sent(&mut m, t, 0), vec![0, 1]);
    for s in 1..8 {
        t += 5.0;
        assert_eq!(sent(&mut m, t, s), vec![s + 1]);
    }
    // Round over (8 items at 200/s): window 4. The next request brings three new items.
    t += 2.5;
    assert_eq!(sent(&mut m, t, 8), vec![9, 10, 11]);
    assert_eq!(m.window(), 4);
    t += 2.5;
    assert_eq!(sent(&mut m, t, 9), vec![12]);
    // The rate grows with the window (a vehicle storing a window per loop pass): it doubles.
    for s in 10..60 {
        t += 5.0 / f64::from(m.window());
        m.step_at(ms(t), Event::Message(&req(s)));
    }
    assert!(m.window() >= 16, "window {}", m.window());
    assert_eq!(m.resends, 0, "nothing sent twice");
}

#[test]
fn a_resent_item_brings_the_window_after_it_again() {
    let cfg = UploadConfig {
        upload_window: 4,
        ..UploadConfig::default()
    };
    let mut m = UploadMachine::new(&mission(50), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    m.step_at(ms(0.0), Event::Start);
    let mut t = 0.0;
    for s in 0..30 {
        t += 4.0 / f64::from(m.window());
        m.step_at(ms(t), Event::Message(&req(s)));
    }
    assert_eq!(m.window(), 4);
    // Items 30..=32 are in flight; 30 was lost: the timer resends it and the items after it
    // that went out before (each was NACKed as early by ArduPilot), in order; the window
    // halves.
    let a = m.step_at(ms(t + 30.0), Event::Timeout);
    assert_eq!(items_sent(&a), vec![29, 30]);
    assert_eq!(m.window(), 2);
    // The vehicle stored 29's copy again (a late one, NACKed) and 30: asks for 31, whose
    // last copy went out before 30's: 31 and the window after it go out again.
    let a = m.step_at(ms(t + 32.0), Event::Message(&req(30)));
    assert!(
        items_sent(&a).is_empty(),
        "30 just went out: {:?}",
        items_sent(&a)
    );
    let a = m.step_at(ms(t + 34.0), Event::Message(&req(31)));
    assert_eq!(items_sent(&a), vec![31, 32]);
}

#[test]
fn a_duplicate_request_moments_after_our_answer_is_not_answered_again() {
    let cfg = UploadConfig::default();
    let mut m = UploadMachine::new(&mission(10), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    m.step_at(ms(0.0), Event::Start);
    let sent =
        |m: &mut UploadMachine, t: f64| items_sent(&m.step_at(ms(t), Event::Message(&req(0))));
    assert_eq!(sent(&mut m, 5.0), vec![0, 1]);
    // The link duplicated the request: the item is on its way.
    assert!(sent(&mut m, 5.1).is_empty());
    // The vehicle asks again much later: answered, with the window after it (ArduPilot
    // NACKed item 1 as early).
    assert_eq!(sent(&mut m, 900.0), vec![0, 1]);
}

#[test]
fn count_is_resent_soon_then_doubled_twice_at_most() {
    let cfg = UploadConfig::default();
    let mut m = UploadMachine::new(&mission(10), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    let mut t = 0.0;
    let mut timers = vec![armed(&m.step_at(ms(t), Event::Start)).unwrap()];
    for _ in 0..4 {
        t += timers.last().unwrap().as_secs_f64() * 1000.0;
        timers.push(armed(&m.step_at(ms(t), Event::Timeout)).unwrap());
    }
    assert_eq!(
        timers,
        vec![ms(50.0), ms(100.0), ms(200.0), ms(200.0), ms(200.0)]
    );
    // Fixed timers: the item timeout, as before.
    let fixed = UploadConfig {
        adaptive_timeout: false,
        ..UploadConfig::default()
    };
    let mut m = UploadMachine::new(&mission(10), TGT, None, &fixed).unwrap();
    assert_eq!(armed(&m.step_at(ms(0.0), Event::Start)), Some(ms(250.0)));
}

#[test]
fn the_item_timer_doubles_only_while_the_vehicle_is_silent() {
    let cfg = UploadConfig::default();
    let mut m = UploadMachine::new(&mission(20), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    m.step_at(ms(0.0), Event::Start);
    let mut t = 0.0;
    for s in 0..10 {
        t += 2.0;
        m.step_at(ms(t), Event::Message(&req(s)));
    }
    let base = armed(&m.step_at(ms(t + 1.0), Event::Message(&req(10)))).unwrap();
    assert_eq!(base, cfg.min_item_timeout, "fast link: the floor");
    t += 30.0;
    // The vehicle answers (NACKs) between timeouts: the timer stays.
    for _ in 0..3 {
        m.step_at(
            ms(t),
            Event::Message(&ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE)),
        );
        assert_eq!(armed(&m.step_at(ms(t), Event::Timeout)), Some(base));
        t += 30.0;
    }
    // Silent: doubles.
    assert_eq!(armed(&m.step_at(ms(t), Event::Timeout)), Some(base * 2));
    assert_eq!(
        armed(&m.step_at(ms(t + 50.0), Event::Timeout)),
        Some(base * 4)
    );
}

#[test]
fn ardupilot_error_after_the_last_item_settles_by_reading_back_at_once() {
    let cfg = UploadConfig::default();
    for final_requested in [false, true] {
        let mut m =
            UploadMachine::new(&mission(12), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
        m.step_at(ms(0.0), Event::Start);
        let mut t = 0.0;
        let last = if final_requested { 11 } else { 10 };
        for s in 0..=last {
            t += 1.0;
            m.step_at(ms(t), Event::Message(&req(s)));
        }
        // Make sure the last item went out (a resend burst, or its request).
        let mut n = 0;
        while m.sent_max != Some(11) && n < 10 {
            t += 30.0;
            m.step_at(ms(t), Event::Timeout);
            n += 1;
        }
        let a = m.step_at(
            ms(t + 1.0),
            Event::Message(&ack(MavMissionResult::MAV_MISSION_ERROR)),
        );
        let o = finished(&a).expect("settled at once");
        assert_eq!(o.ack, AckState::Missing);
        assert!(o.verify_required);
    }
    // Before the last item went out, ERROR still restarts the upload.
    let mut m = UploadMachine::new(&mission(12), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    m.step_at(ms(0.0), Event::Start);
    m.step_at(ms(1.0), Event::Message(&req(0)));
    let a = m.step_at(
        ms(2.0),
        Event::Message(&ack(MavMissionResult::MAV_MISSION_ERROR)),
    );
    assert!(finished(&a).is_none());
    assert_eq!(m.restarts, 1);
}

#[test]
fn a_vehicle_asking_again_for_an_older_item_gets_it() {
    // A delayed MISSION_COUNT copy restarted ArduPilot's transfer at 0 after item 2 was stored.
    let cfg = UploadConfig::default();
    let mut m = UploadMachine::new(&mission(10), TGT, Some(Autopilot::Ardupilot), &cfg).unwrap();
    m.step_at(ms(0.0), Event::Start);
    for s in 0..3 {
        m.step_at(ms(1.0 + f64::from(s)), Event::Message(&req(s)));
    }
    let sent = |m: &mut UploadMachine, t: f64, s: u16| {
        items_sent(&m.step_at(ms(t), Event::Message(&req(s))))
    };
    // Once: a stale request (a late copy): ignored.
    assert!(sent(&mut m, 5.0, 0).is_empty());
    // A link duplicate of it: ignored too.
    assert!(sent(&mut m, 5.5, 0).is_empty());
    // The vehicle's own re-request a second later: go back to 0, with the window after it.
    assert_eq!(sent(&mut m, 1005.0, 0), vec![0, 1]);
    // 1 is on its way again; 2 went out before it: resent, with the window after it.
    assert!(sent(&mut m, 1010.0, 1).is_empty());
    assert_eq!(sent(&mut m, 1015.0, 2), vec![2, 3]);
}

/// A vehicle over an in-order link with `delay` each way. ArduCopter (`pass` = its loop
/// period): at each pass it handles every message that has arrived, in order, storing the
/// item it waits for and NACKing the others with INVALID_SEQUENCE; PX4 (`pass` = None): each
/// message as it arrives, out-of-sequence items ignored. Returns the simulated upload time,
/// the items sent and the NACKs.
fn simulate(n: u16, window: u16, pass: Option<f64>, delay: f64) -> (f64, usize, usize) {
    let cfg = UploadConfig {
        upload_window: window,
        ..UploadConfig::default()
    };
    let ap = pass.is_some();
    let autopilot = if ap {
        Autopilot::Ardupilot
    } else {
        Autopilot::Px4
    };
    let mut m = UploadMachine::new(&mission(n), TGT, Some(autopilot), &cfg).unwrap();
    let mut to_vehicle: VecDeque<(f64, MavMessage)> = VecDeque::new();
    let mut to_gcs: VecDeque<(f64, MavMessage)> = VecDeque::new();
    let mut timer: Option<f64> = None;
    let mut t = 0.0;
    let mut next_pass = 0.0;
    let mut want: Option<u16> = None;
    let (mut sent, mut nacks) = (0, 0);
    let mut actions = m.step_at(ms(t), Event::Start);
    for _ in 0..200_000 {
        for a in actions.drain(..) {
            match a {
                Action::Send(msg) => {
                    if matches!(msg, MavMessage::MISSION_ITEM_INT(_)) {
                        sent += 1;
                    }
                    to_vehicle.push_back((t + delay, msg));
                }
                Action::Arm(d) => timer = Some(t + d.as_secs_f64() * 1000.0),
                Action::Finish(r) => {
                    assert!(r.is_ok(), "{r:?}");
                    return (t, sent, nacks);
                }
            }
        }
        // The vehicle: ArduCopter at its next loop pass, PX4 at the next arrival.
        let vt = match pass {
            Some(p) => {
                while next_pass < t {
                    next_pass += p;
                }
                next_pass
            }
            None => to_vehicle.front().map_or(f64::INFINITY, |x| x.0),
        };
        let gcs_t = to_gcs.front().map_or(f64::INFINITY, |x| x.0);
        let timer_t = timer.unwrap_or(f64::INFINITY);
        if vt <= gcs_t && vt <= timer_t && !to_vehicle.is_empty() {
            t = vt;
            while to_vehicle.front().is_some_and(|x| x.0 <= t) {
                let (_, msg) = to_vehicle.pop_front().unwrap();
                let reply = match msg {
                    MavMessage::MISSION_COUNT(_) => {
                        want = Some(0);
                        Some(req(0))
                    }
                    MavMessage::MISSION_ITEM_INT(it) => match want {
                        Some(w) if it.seq == w && w + 1 == n => {
                            want = None;
                            Some(ack(MavMissionResult::MAV_MISSION_ACCEPTED))
                        }
                        Some(w) if it.seq == w => {
                            want = Some(w + 1);
                            Some(req(w + 1))
                        }
                        Some(_) if ap => {
                            nacks += 1;
                            Some(ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE))
                        }
                        _ => None,
                    },
                    _ => None,
                };
                if let Some(r) = reply {
                    to_gcs.push_back((t + delay, r));
                }
            }
            if let Some(p) = pass {
                next_pass += p;
            }
            continue;
        }
        if gcs_t <= timer_t && gcs_t.is_finite() {
            let (at, msg) = to_gcs.pop_front().unwrap();
            t = at;
            actions = m.step_at(ms(t), Event::Message(&msg));
            continue;
        }
        if timer_t.is_finite() {
            t = timer_t;
            timer = None;
            actions = m.step_at(ms(t), Event::Timeout);
            continue;
        }
        if pass.is_some() && !to_vehicle.is_empty() {
            continue;
        }
        panic!("simulation stalled at {t} ms");
    }
    panic!("simulation did not end");
}

#[test]
fn simulated_arducopter_uploads_500_items_far_faster_with_the_window() {
    // ArduCopter's 400 Hz loop, 0.1 ms each way (a local TCP link).
    let (t1, sent1, nacks1) = simulate(500, 1, Some(2.5), 0.1);
    let (tw, sentw, nacksw) = simulate(500, 32, Some(2.5), 0.1);
    assert_eq!(
        (sent1, nacks1),
        (500, 0),
        "one request per item, each item once"
    );
    assert_eq!(sentw, 500, "every item sent once, none resent");
    assert_eq!(nacksw, 0, "no early copies on an in-order link");
    assert!(t1 > 1000.0, "window 1: a loop pass per item ({t1:.0} ms)");
    assert!(
        500.0 / (tw / 1000.0) > 1000.0,
        "window: over 1000 items/s ({tw:.0} ms)"
    );
    // A slow link (20 ms each way, a radio): the window still helps, nothing is resent.
    let (t1, _, _) = simulate(200, 1, Some(2.5), 20.0);
    let (tw, sentw, nacksw) = simulate(200, 32, Some(2.5), 20.0);
    assert!(tw < t1 / 4.0, "{tw:.0} ms vs {t1:.0} ms");
    assert_eq!((sentw, nacksw), (200, 0));
}

#[test]
fn simulated_px4_is_no_slower_with_the_window() {
    let (t1, _, _) = simulate(500, 1, None, 0.1);
    let (tw, sentw, _) = simulate(500, 32, None, 0.1);
    assert!(tw <= t1, "{tw:.1} ms vs {t1:.1} ms");
    assert_eq!(sentw, 500);
}
