//! `skyrelay run` flying the real autopilots (ArduCopter 4.5.7, PX4 1.14 SIH; see
//! tests/common/sitl.rs), each flight judged from the test's own second telemetry link and a
//! recording relay between the daemon and the vehicle, never from the daemon's view of itself.
//!
//! One test per stack; each runs its flights in parallel threads, each flight on its own SITL
//! instance (`SKYRELAY_SITL_PARALLEL` bounds how many fly at once, so boots overlap; pick
//! flights with `SKYRELAY_SITL_ONLY=name,…`). Both tests of this binary run side by side.
//!
//! - The matrix (issue 9 item 2): {mission, guided} × {`--arm`, a pilot (the test arms, takes
//!   off and switches modes on its own link; the daemon runs without `--arm`)}, each to the
//!   horizon's end (outcome horizon_end, exit 0, then holding at height). Each prints
//!   `SITL-FLIGHT stack=… mode=… start=… track_mean_m=… track_max_m=… flown_bps=…
//!   planned_bps=… ratio=…`: tracking against the daemon's first plan (its dry run) from the
//!   judge link, and the flown score (issue 13): the judge link's telemetry written as a
//!   `.tlog` and scored with `skyrelay::record::score_file` against the mission.
//! - Takeover (issue 10): mid-flight the test's link switches to a hold mode (DO_SET_MODE; on
//!   ArduCopter also the RC mode switch, by RC_CHANNELS_OVERRIDE of channel 5; on PX4 also
//!   the sticks, a joystick's MANUAL_CONTROL, in mission mode); the relay shows
//!   nothing but HEARTBEAT from the daemon after it has seen the switch, the vehicle stays in
//!   the pilot's mode and holds, the daemon exits 5 (pilot_took_over).
//! - SIGTERM mid-flight (PX4 guided; ArduCopter mission mode after a drift re-plan deferred
//!   under SIM_WIND_SPD/DIR set on the judge link: nothing uploaded, no leg restart): exit 0,
//!   outcome signal, the vehicle ends holding in BRAKE/LOITER (not descending, not flying on).
//! - SIGTERM during connect, planning, the initial upload and arming (PX4): exit 0 within
//!   10 s, nothing commanded after it, the vehicle stays on the ground; after the upload phase
//!   the vehicle holds the previous mission or the whole new one (never a part).
//! - Clamping (PX4 mission mode): `--vehicle-limits clamp` with the 10 m/s mission PX4 SIH's
//!   tilt limit refuses, judged against the dry run clamped to the same parameters.
//! - Uploads (`skyrelay upload`, both stacks): a 101-item WPL file and the planned mission,
//!   verified, and the vehicle's MISSION_COUNT on the test's link matches (from sitl_upload.rs).
//! - Re-plans on PX4: drift (MPC_XY_VEL_MAX lowered mid-flight: SIH 1.14 has no wind) and fog
//!   (FSO_VIS as a UDP JSON line and as a NAMED_VALUE_FLOAT); on ArduCopter in mission mode,
//!   fog (UDP JSON), the upload restarting the leg, judged against the re-plan itself.

mod common;

use common::sitl::*;
use mavlink::dialects::common::{MavMessage, NAMED_VALUE_FLOAT_DATA};
use serde_json::Value;
use std::time::{Duration, Instant};

/// ArduCopter mission mode, to the horizon's end, both starts, and a fog re-plan. ArduCopter
/// 4.5.7 restarts the leg it flies at every mission item stored while AUTO runs (whatever the
/// item), so the daemon uploads no drift re-plan in flight: no "Auto mission changed" on the
/// judge link in the matrix flights (flown/planned 0.37 when each drift upload restarted the
/// leg). Legs are timed with ArduCopter's S-curves (issue 9's 5 / 15 m met). A link-estimate
/// re-plan is uploaded and planned for the restart. See docs/flight-tests.md
/// "Flights on the real autopilots".
#[test]
fn sitl_arducopter_mission() {
    let s = Stack::ArduCopter;
    fly_all(vec![
        (
            "arducopter_mission_arm",
            Box::new(move || {
                matrix_flight(s, FlyMode::Mission, Start::Arm, "arducopter_mission_arm")
            }),
        ),
        (
            "arducopter_mission_pilot",
            Box::new(move || {
                matrix_flight(
                    s,
                    FlyMode::Mission,
                    Start::Pilot,
                    "arducopter_mission_pilot",
                )
            }),
        ),
        (
            "arducopter_mission_fog_replan",
            Box::new(|| arducopter_mission_fog_replan("arducopter_mission_fog_replan")),
        ),
    ]);
}

#[test]
fn sitl_arducopter() {
    let s = Stack::ArduCopter;
    fly_all(vec![
        (
            "arducopter_guided_arm",
            Box::new(move || {
                matrix_flight(s, FlyMode::Guided, Start::Arm, "arducopter_guided_arm")
            }),
        ),
        (
            "arducopter_guided_pilot",
            Box::new(move || {
                matrix_flight(s, FlyMode::Guided, Start::Pilot, "arducopter_guided_pilot")
            }),
        ),
        (
            "arducopter_upload_waypoints",
            Box::new(move || upload_waypoints(s, "arducopter_upload_waypoints")),
        ),
        (
            "arducopter_upload_planned",
            Box::new(move || upload_planned(s, "arducopter_upload_planned")),
        ),
        (
            "arducopter_takeover",
            Box::new(move || takeover(s, Switch::Command, "arducopter_takeover")),
        ),
        (
            "arducopter_rc_takeover",
            Box::new(move || takeover(s, Switch::Rc, "arducopter_rc_takeover")),
        ),
        (
            "arducopter_fence_takeover",
            Box::new(move || fence_takeover(s, "arducopter_fence_takeover")),
        ),
        (
            "arducopter_wind_drift_then_sigterm",
            Box::new(|| arducopter_wind_drift_then_sigterm("arducopter_wind_drift_then_sigterm")),
        ),
    ]);
}

#[test]
fn sitl_px4() {
    let s = Stack::Px4;
    fly_all(vec![
        (
            "px4_mission_arm",
            Box::new(move || matrix_flight(s, FlyMode::Mission, Start::Arm, "px4_mission_arm")),
        ),
        (
            "px4_mission_pilot",
            Box::new(move || matrix_flight(s, FlyMode::Mission, Start::Pilot, "px4_mission_pilot")),
        ),
        (
            "px4_guided_arm",
            Box::new(move || matrix_flight(s, FlyMode::Guided, Start::Arm, "px4_guided_arm")),
        ),
        (
            "px4_guided_pilot",
            Box::new(move || matrix_flight(s, FlyMode::Guided, Start::Pilot, "px4_guided_pilot")),
        ),
        (
            "px4_mission_clamped",
            Box::new(|| px4_mission_clamped("px4_mission_clamped")),
        ),
        (
            "px4_upload_waypoints",
            Box::new(move || upload_waypoints(s, "px4_upload_waypoints")),
        ),
        (
            "px4_upload_planned",
            Box::new(move || upload_planned(s, "px4_upload_planned")),
        ),
        (
            "px4_takeover",
            Box::new(move || takeover(s, Switch::Command, "px4_takeover")),
        ),
        (
            "px4_stick_takeover",
            Box::new(move || takeover(s, Switch::Sticks, "px4_stick_takeover")),
        ),
        (
            "px4_fence_takeover",
            Box::new(move || fence_takeover(s, "px4_fence_takeover")),
        ),
        (
            "px4_sigterm_mid_flight",
            Box::new(move || sigterm_mid_flight(s, FlyMode::Guided, "px4_sigterm_mid_flight")),
        ),
        (
            "px4_sigterm_before_flight",
            Box::new(|| px4_sigterm_before_flight("px4_sigterm_before_flight")),
        ),
        (
            "px4_drift_replan",
            Box::new(|| px4_drift_replan("px4_drift_replan")),
        ),
        (
            "px4_fog_replan_udp_json",
            Box::new(|| fog_replan_udp_json("px4_fog_replan_udp_json")),
        ),
        (
            "px4_fog_replan_named_value_float",
            Box::new(|| fog_replan_named_value_float("px4_fog_replan_named_value_float")),
        ),
    ]);
}

// ---------------------------------------------------------------------------------------------
// Authority and shutdown (issue 10 items 1, 2, 8)

/// How long the daemon may take to react to a mode change it has been shown (one HEARTBEAT
/// passed to it): messages already queued (a 10 Hz stream: one or two setpoints).
const REACTION: Duration = Duration::from_millis(500);

fn describe(recs: &[Rec]) -> Vec<String> {
    recs.iter()
        .take(8)
        .map(|r| format!("{} {:?}", r.name(), r.msg))
        .collect()
}

/// How the pilot takes over in [`takeover`].
#[derive(Clone, Copy, PartialEq, Eq)]
enum Switch {
    /// A ground station's DO_SET_MODE on the test's link (guided flight; to BRAKE /
    /// AUTO.LOITER).
    Command,
    /// The RC mode switch (ArduCopter, guided flight): channel 5 overridden from the radio's
    /// position 6 (1800 µs, FLTMODE6) to position 5 (1685 µs), FLTMODE5 set to BRAKE
    /// beforehand.
    Rc,
    /// The sticks (PX4, mission flight): a joystick on the test's link (MANUAL_CONTROL),
    /// centred from before the switch, then pitched 60 % forward, beyond COM_RC_STICK_OV
    /// (30 %): PX4 1.14's default COM_RC_OVERRIDE = 1 hands an auto mode to the pilot in
    /// POSCTL ("Pilot took over using sticks"; OFFBOARD only with bit 2, not by default).
    Sticks,
}

impl Switch {
    /// The daemon's flight: guided, but a mission for the sticks (PX4 hands OFFBOARD to them
    /// only with COM_RC_OVERRIDE bit 1).
    fn flight(self) -> FlyMode {
        match self {
            Switch::Sticks => FlyMode::Mission,
            Switch::Command | Switch::Rc => FlyMode::Guided,
        }
    }

    /// The pilot's hold mode after the switch.
    fn pilot_mode(self) -> Mode {
        match self {
            Switch::Sticks => Mode::Position,
            Switch::Command | Switch::Rc => Mode::Brake,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Switch::Command => "command",
            Switch::Rc => "rc",
            Switch::Sticks => "sticks",
        }
    }
}

/// The mode switch's position 5 (FLTMODE5: 1621–1749 µs) and BRAKE's mode number.
const RC_POSITION_5_US: u16 = 1685;
const ARDUCOPTER_BRAKE: f32 = 17.0;
/// A joystick's sticks centred (x, y, r 0; throttle z at its centre, 500) and pitched forward.
const STICKS_CENTRED: [i16; 4] = [0, 0, 500, 0];
const STICKS_FORWARD: [i16; 4] = [600, 0, 500, 0];

/// At plan time 8 s the pilot takes over (see [`Switch`]); the daemon flies guided `--arm`
/// (mission `--arm` for the sticks). The pilot's mode holds: ArduCopter BRAKE (its LOITER
/// follows the throttle stick, which SITL leaves at the bottom: it would descend), PX4
/// AUTO.LOITER, or POSCTL with the sticks centred again.
fn takeover(stack: Stack, switch: Switch, test: &str) {
    let Some(mut fl) = Flight::start(stack, switch.flight(), Start::Arm, &[], test) else {
        return;
    };
    match switch {
        Switch::Rc => assert!(
            fl.link.set_param("FLTMODE5", ARDUCOPTER_BRAKE),
            "{test}: FLTMODE5 = BRAKE not acknowledged\n{}",
            fl.explain()
        ),
        Switch::Sticks => fl.link.sticks(STICKS_CENTRED),
        Switch::Command => {}
    }
    fl.wait_flying(8.0);
    let t_switch = Instant::now();
    match switch {
        Switch::Command => fl
            .link
            .set_mode(Mode::Brake)
            .unwrap_or_else(|e| panic!("{test}: pilot's hold mode: {e}\n{}", fl.explain())),
        Switch::Rc => fl.link.rc_mode_switch(RC_POSITION_5_US),
        Switch::Sticks => fl.link.sticks(STICKS_FORWARD),
    }
    let pilot_mode = stack.custom_mode(switch.pilot_mode());
    // The relay's copy of the HEARTBEAT may come a little after the judge link's.
    let seen = wait_for(Duration::from_secs(3), || {
        fl.relay.daemon_saw_mode(pilot_mode, t_switch)
    })
    .unwrap_or_else(|| panic!("{test}: the relay passed no heartbeat of the pilot's mode"));
    if switch == Switch::Sticks {
        fl.link.sticks(STICKS_CENTRED);
        let texts = fl.link.statustexts_since(t_switch);
        assert!(
            texts.iter().any(|t| t.contains("took over using sticks")),
            "{test}: no \"Pilot took over using sticks\": {texts:?}"
        );
    }
    let (code, timed_out) = fl.daemon.wait(Duration::from_secs(20));
    let after = fl.relay.commands_since(seen + REACTION);
    let summary = fl.daemon.summary().unwrap_or_default();
    println!(
        "SITL-TAKEOVER stack={} switch={} daemon_commands_after_takeover={} exit={code:?} \
         outcome={} seen_after_s={:.2} test={test}",
        stack.name(),
        switch.name(),
        after.len(),
        summary["outcome"],
        seen.duration_since(t_switch).as_secs_f64()
    );
    assert_stopped_commanding(&fl, &after, seen.duration_since(t_switch), timed_out);
    // The vehicle stayed in the pilot's mode, armed, and holds.
    assert_stayed_in(&fl, seen + REACTION, pilot_mode);
    fl.assert_holding(4.0);
    assert_eq!(
        summary["outcome"],
        "pilot_took_over",
        "{test}: {summary}\n{}",
        fl.explain()
    );
    assert_eq!(code, Some(5), "{test}: exit code\n{}", fl.explain());
    // Still nothing but HEARTBEAT, over the whole hold.
    let after = fl.relay.commands_since(seen + REACTION);
    assert!(after.is_empty(), "{test}: later: {:?}", describe(&after));
}

/// The vehicle's own failsafe takes it: guided `--arm`, and at plan time 8 s the test's link
/// puts the altitude fence below the flight's 20 m. ArduCopter: FENCE_TYPE 1, FENCE_ALT_MAX 15,
/// FENCE_ACTION 1, then FENCE_ENABLE 1; measured on its SITL (2026-12-25): RTL and its HEARTBEAT
/// 8 ms after FENCE_ENABLE, then "Fence Breached" in the same millisecond. PX4: GF_MAX_VER_DIST
/// 15 (GF_ACTION at its default 2, Hold); measured in AUTO.LOITER: "Maximum altitude above home
/// reached (15.00000)" 0.21 s after it, then "Failsafe activated". The daemon must stop
/// commanding as for a pilot (nothing after it has seen the failsafe's mode), exit 5, name that
/// mode in its summary and (ArduCopter; PX4 says nothing on the daemon's link) carry the
/// vehicle's own words in `takeover_texts`; the vehicle stays in the failsafe's mode.
fn fence_takeover(stack: Stack, test: &str) {
    let Some(mut fl) = Flight::start(stack, FlyMode::Guided, Start::Arm, &[], test) else {
        return;
    };
    let (setup, enable, mode, name, text): (&[(&str, f32)], _, _, _, _) = match stack {
        Stack::ArduCopter => (
            &[
                ("FENCE_TYPE", 1.0),
                ("FENCE_ALT_MAX", 15.0),
                ("FENCE_ACTION", 1.0),
            ],
            ("FENCE_ENABLE", 1.0),
            Mode::Rtl,
            "for RTL (",
            "Fence Breached",
        ),
        Stack::Px4 => (
            &[],
            ("GF_MAX_VER_DIST", 15.0),
            Mode::Loiter,
            "for AUTO.LOITER (",
            "Maximum altitude above home reached",
        ),
    };
    fl.wait_flying(8.0);
    for &(p, v) in setup {
        assert!(
            fl.link.set_param(p, v),
            "{test}: {p} = {v} not acknowledged\n{}",
            fl.explain()
        );
    }
    let t_switch = Instant::now();
    assert!(
        fl.link.set_param(enable.0, enable.1),
        "{test}: {} = {} not acknowledged\n{}",
        enable.0,
        enable.1,
        fl.explain()
    );
    let failsafe_mode = stack.custom_mode(mode);
    let seen = wait_for(Duration::from_secs(5), || {
        fl.relay.daemon_saw_mode(failsafe_mode, t_switch)
    })
    .unwrap_or_else(|| {
        panic!(
            "{test}: the relay passed no {mode:?} heartbeat\n{}",
            fl.explain()
        )
    });
    let (code, timed_out) = fl.daemon.wait(Duration::from_secs(20));
    let after = fl.relay.commands_since(seen + REACTION);
    let summary = fl.daemon.summary().unwrap_or_default();
    let texts = fl.link.statustexts_since(t_switch);
    if std::env::var_os("SKYRELAY_SITL_DUMP").is_some() {
        eprintln!("--- {test}: daemon stderr\n{}", fl.daemon.stderr());
    }
    println!(
        "SITL-TAKEOVER stack={} switch=fence daemon_commands_after_takeover={} exit={code:?} \
         outcome={} seen_after_s={:.2} takeover_texts={} test={test}",
        stack.name(),
        after.len(),
        summary["outcome"],
        seen.duration_since(t_switch).as_secs_f64(),
        summary["takeover_texts"]
    );
    assert!(
        texts.iter().any(|t| t.contains(text)),
        "{test}: the judge link heard no {text:?}: {texts:?}"
    );
    assert_stopped_commanding(&fl, &after, seen.duration_since(t_switch), timed_out);
    assert_eq!(code, Some(5), "{test}: exit code\n{}", fl.explain());
    assert_eq!(summary["outcome"], "pilot_took_over", "{test}: {summary}");
    let said = summary["takeover"].as_str().unwrap_or_default();
    assert!(said.contains(name), "{test}: {summary}");
    let kept: Vec<&str> = summary["takeover_texts"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    // PX4 1.14 SIH sends no STATUSTEXT on its API link, the daemon's (measured: the judge link
    // on its GCS port hears the fence's texts, the daemon none), so there the summary names the
    // mode only.
    if stack == Stack::ArduCopter {
        assert!(
            kept.iter().any(|t| t.contains(text)),
            "{test}: the summary lacks the vehicle's own words: {summary}"
        );
    }
    // The vehicle stays in its failsafe's mode, and the daemon stays silent.
    std::thread::sleep(Duration::from_secs(3));
    assert_stayed_in(&fl, seen + REACTION, failsafe_mode);
    let after = fl.relay.commands_since(seen + REACTION);
    assert!(after.is_empty(), "{test}: later: {:?}", describe(&after));
}

/// After a takeover the daemon seen `seen_after` after the switch: it sent nothing after
/// (`after`, the relay's record) and ended within the 20 s waited for (not `timed_out`).
fn assert_stopped_commanding(fl: &Flight, after: &[Rec], seen_after: Duration, timed_out: bool) {
    let test = &fl.test;
    assert!(
        after.is_empty(),
        "{test}: the daemon kept commanding after the vehicle left its mode (seen {:.2} s after \
         the switch): {} messages, first {:?}\n{}",
        seen_after.as_secs_f64(),
        after.len(),
        describe(after),
        fl.explain()
    );
    assert!(
        !timed_out,
        "{test}: still running 20 s after the takeover\n{}",
        fl.explain()
    );
}

/// The vehicle's HEARTBEATs on the judge link since `since` all show `custom_mode`.
fn assert_stayed_in(fl: &Flight, since: Instant, custom_mode: u32) {
    let left = fl
        .link
        .heartbeats()
        .into_iter()
        .find(|(t, _, m)| *t > since && *m != custom_mode);
    assert!(
        left.is_none(),
        "{}: the vehicle left {}: {:?}\n{}",
        fl.test,
        fl.stack.mode_name(custom_mode),
        left.map(|l| fl.stack.mode_name(l.2)),
        fl.explain()
    );
}

/// SIGTERM to a flying daemon; it must end with exit 0, outcome signal, the vehicle holding.
fn sigterm_now(fl: &mut Flight, phase: &str) {
    let test = fl.test.clone();
    let stack = fl.stack;
    let t_sig = Instant::now();
    fl.daemon.signal(SIGTERM);
    let (code, timed_out) = fl.daemon.wait(Duration::from_secs(30));
    let took = t_sig.elapsed().as_secs_f64();
    assert!(
        !timed_out,
        "{test}: no exit 30 s after SIGTERM\n{}",
        fl.explain()
    );
    let summary = fl.daemon.summary().unwrap_or_default();
    println!(
        "SITL-SIGTERM stack={} mode={} phase={phase} exit={code:?} exit_after_s={took:.2} \
         outcome={} test={test}",
        stack.name(),
        fl.mode.arg(),
        summary["outcome"]
    );
    assert_eq!(code, Some(0), "{test}: exit code\n{}", fl.explain());
    assert_eq!(summary["outcome"], "signal", "{test}: {summary}");
    // Ends holding: not descending, not flying on, in a hold mode the daemon commanded.
    fl.assert_holding(4.0);
    let m = fl.link.custom_mode().unwrap_or(0);
    assert!(
        m == stack.custom_mode(Mode::Brake) || m == stack.custom_mode(Mode::Loiter),
        "{test}: mode after SIGTERM {}",
        stack.mode_name(m)
    );
}

fn sigterm_mid_flight(stack: Stack, mode: FlyMode, test: &str) {
    let Some(mut fl) = Flight::start(stack, mode, Start::Arm, &[], test) else {
        return;
    };
    fl.wait_flying(10.0);
    sigterm_now(&mut fl, "flight");
}

/// ArduCopter, mission mode `--arm`: at plan time 2 s the judge link sets SIM_WIND_SPD 10 m/s
/// from the east (SIM_WIND_DIR 90, where the air comes from: a headwind, the plan flies east;
/// since the legs are timed with ArduCopter's S-curves a 10 m/s wind from the north no longer
/// drifts it 25 m: 0 re-plans due in 40 s, 01:50 UTC 2026-12-22). The vehicle falls behind the plan, the
/// daemon's drift trigger fires and, since every item stored while AUTO flies restarts the leg
/// on ArduCopter, uploads nothing: the vehicle flies on in AUTO with no leg restart. 3 s after
/// the first deferred drift re-plan, SIGTERM: the vehicle ends holding in the wind.
fn arducopter_wind_drift_then_sigterm(test: &str) {
    let Some(mut fl) = Flight::start(Stack::ArduCopter, FlyMode::Mission, Start::Arm, &[], test)
    else {
        return;
    };
    fl.wait_flying(2.0);
    let wind_s = fl.daemon.plan_time().unwrap_or(2.0);
    assert!(
        fl.link.set_param("SIM_WIND_DIR", 90.0) && fl.link.set_param("SIM_WIND_SPD", 10.0),
        "{test}: PARAM_SET SIM_WIND_* not echoed"
    );
    const DEFERRED: &str = "re-plan not uploaded";
    let deferred = wait_for(Duration::from_secs(40), || {
        fl.daemon
            .stderr()
            .lines()
            .find(|l| l.contains(DEFERRED) && l.contains("reason=drift"))
            .map(str::to_string)
    });
    assert!(
        deferred.is_some(),
        "{test}: no drift re-plan due within 40 s of the wind\n{}",
        fl.explain()
    );
    std::thread::sleep(Duration::from_secs(3));
    let speed = fl.link.ground_speed().unwrap_or(0.0);
    let auto = fl.link.in_mode(Mode::Auto);
    let restarts = fl.link.leg_restarts();
    sigterm_now(&mut fl, "flight-after-deferred-drift-replan");
    let summary = fl.daemon.summary().unwrap_or_default();
    let n_deferred = fl
        .daemon
        .stderr()
        .lines()
        .filter(|l| l.contains(DEFERRED))
        .count();
    println!(
        "SITL-DRIFT stack=arducopter wind_set_s={wind_s:.1} drift_replans_deferred={n_deferred} \
         replans_uploaded={} leg_restarts={} speed_after_mps={speed:.1} test={test}",
        summary["replans"].as_array().map_or(0, |a| a.len()),
        restarts.len()
    );
    assert!(
        restarts.is_empty(),
        "{test}: the leg was restarted: {restarts:?}"
    );
    assert!(
        auto && speed > 2.0,
        "{test}: 3 s after the deferred drift re-plan: AUTO {auto}, {speed:.1} m/s"
    );
    assert_eq!(
        replans_with(&summary, "drift").len(),
        0,
        "{test}: a drift re-plan was uploaded: {summary}"
    );
}

/// SIGTERM while connecting (no vehicle on the port), then on PX4 just after it found the
/// autopilot (planning), at the daemon's first MISSION_COUNT (the initial upload, seen on the
/// relay) and at its first arm command: each a clean exit (code 0, not the signal's default
/// action) within 10 s, nothing flies, and after the upload phase the vehicle holds the mission
/// it held before (seeded by a first flightless run) or the whole new one.
fn px4_sigterm_before_flight(test: &str) {
    let mission_file = short_mission_file_for(Stack::Px4);
    let dir = tempfile::tempdir().unwrap();
    // Connect: nobody answers.
    {
        let port = common::free_udp_port();
        let url = format!("udpin:127.0.0.1:{port}");
        let mut d = Daemon::spawn(
            &[
                "--log",
                "info",
                "run",
                &mission_file,
                "--connect",
                &url,
                "--arm",
            ],
            dir.path(),
        );
        assert!(
            wait_for(Duration::from_secs(10), || d
                .stderr()
                .contains("connecting")
                .then_some(()))
            .is_some(),
            "{test}: no 'connecting' log line\n{}",
            d.explain()
        );
        std::thread::sleep(Duration::from_millis(300));
        let t = Instant::now();
        d.signal(SIGTERM);
        let (code, timed_out) = d.wait(Duration::from_secs(10));
        println!(
            "SITL-SIGTERM phase=connect exit={code:?} exit_after_s={:.2} test={test}",
            t.elapsed().as_secs_f64()
        );
        assert!(
            !timed_out && code == Some(0),
            "{test}: connect phase: exit {code:?}\n{}",
            d.explain()
        );
    }
    let mission = load_mission(&mission_file);
    let Some(sitl) = Sitl::start(Stack::Px4, mission.site.source, test) else {
        return;
    };
    let link = sitl.link(skyrelay::mission::geo::LocalFrame::from_mission(&mission));
    link.wait_ready(&sitl);
    let before = link.mission_count();
    for phase in ["planning", "upload", "arming"] {
        let relay = Relay::start(&sitl);
        let url = relay.daemon_url();
        let mut d = Daemon::spawn(
            &[
                "--log",
                "info",
                "run",
                &mission_file,
                "--connect",
                &url,
                "--arm",
                "--mode",
                "mission",
                "--status-json",
            ],
            dir.path(),
        );
        let hit = wait_for(Duration::from_secs(60), || match phase {
            "planning" => d.stderr().contains("autopilot found").then_some(()),
            _ => relay
                .daemon_sent()
                .into_iter()
                .find(|r| match (&r.msg, phase) {
                    (MavMessage::MISSION_COUNT(_), "upload") => true,
                    (MavMessage::COMMAND_LONG(c), "arming") => c.command as u32 == 400,
                    _ => false,
                })
                .map(|_| ()),
        });
        assert!(
            hit.is_some(),
            "{test}: {phase}: never reached\n{}",
            d.explain()
        );
        let t = Instant::now();
        d.signal(SIGTERM);
        let (code, timed_out) = d.wait(Duration::from_secs(10));
        let summary = d.summary().unwrap_or_default();
        println!(
            "SITL-SIGTERM stack=px4 phase={phase} exit={code:?} exit_after_s={:.2} outcome={} \
             vehicle_mission={} test={test}",
            t.elapsed().as_secs_f64(),
            summary["outcome"],
            summary["vehicle_mission"]
        );
        assert!(
            !timed_out && code == Some(0),
            "{test}: {phase} phase: exit {code:?}\n{}",
            d.explain()
        );
        // Nothing flies: no takeoff / mission start / arming / mode change sent after the
        // signal, and the vehicle stays on the ground.
        let late: Vec<Rec> = relay
            .commands_since(t + REACTION)
            .into_iter()
            .filter(|r| {
                matches!(&r.msg, MavMessage::COMMAND_LONG(c)
                if matches!(c.command as u32, 22 | 300 | 176 | 400))
            })
            .collect();
        assert!(
            late.is_empty(),
            "{test}: {phase}: sent after SIGTERM: {:?}",
            describe(&late)
        );
        let h = link.height().unwrap_or(0.0);
        assert!(
            h < 1.0,
            "{test}: {phase}: the vehicle is {h:.1} m up after SIGTERM"
        );
        // What the vehicle holds after the phase: before the upload, what it held; after a
        // cut upload, that or the whole mission (PX4 swaps in a mission only when complete).
        let now = link.mission_count();
        match phase {
            "planning" => assert_eq!(now, before, "{test}: planning: the mission changed"),
            "upload" => assert!(
                now == before || now.is_some_and(|n| n > 2),
                "{test}: upload: the vehicle holds {now:?} items (before {before:?})"
            ),
            _ => {}
        }
        // Disarmed (the daemon disarms what it armed, or PX4 after COM_DISARM_PRFLT).
        let disarmed = wait_for(Duration::from_secs(15), || (!link.armed()).then_some(()));
        assert!(
            disarmed.is_some(),
            "{test}: {phase}: still armed 15 s after SIGTERM"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Re-plans on PX4

/// drift_m and drift_hold_s of tests/data/daemon-short.toml.
const DRIFT_M: f64 = 25.0;
const DRIFT_HOLD_S: f64 = 3.0;

/// The first re-plan whose reason names `what`; panics naming the test when there is none.
fn first_replan_with(fl: &Flight, summary: &Value, what: &str) -> Value {
    replans_with(summary, what)
        .into_iter()
        .next()
        .unwrap_or_else(|| {
            panic!(
                "{}: no {what} re-plan: {summary}\n{}",
                fl.test,
                fl.explain()
            )
        })
}

fn replans_with(summary: &Value, what: &str) -> Vec<Value> {
    summary["replans"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter(|r| r["reason"].as_str().unwrap_or("").contains(what))
                .cloned()
                .collect()
        })
        .unwrap_or_default()
}

/// Guided `--arm`; at plan time 5 s the test's link lowers MPC_XY_VEL_MAX to 4 m/s, the
/// vehicle falls behind the 10 m/s plan: a drift re-plan drift_hold_s after it went beyond
/// drift_m, seen from the judge link.
fn px4_drift_replan(test: &str) {
    let Some(mut fl) = Flight::start(Stack::Px4, FlyMode::Guided, Start::Arm, &[], test) else {
        return;
    };
    fl.wait_flying(5.0);
    assert!(
        fl.link.set_param("MPC_XY_VEL_MAX", 4.0),
        "{test}: PARAM_SET MPC_XY_VEL_MAX not echoed"
    );
    let (code, _) = fl.finish();
    let summary = fl.daemon.summary().unwrap_or_default();
    let drift = replans_with(&summary, "drift");
    assert!(
        !drift.is_empty(),
        "{test}: no drift re-plan: {summary}\n{}",
        fl.explain()
    );
    let at = drift[0]["triggered_s"]
        .as_f64()
        .or(drift[0]["at_s"].as_f64())
        .unwrap();
    // From the test's telemetry (on the clock the daemon flies on: PX4's own): when the
    // vehicle first went beyond drift_m from the plan and stayed there up to the trigger.
    let epoch = fl.daemon.plan_epoch().expect("plan epoch");
    let mut since: Option<f64> = None;
    for (t, p) in fl.judged_positions() {
        let Some(pt) = t.checked_duration_since(epoch).map(|d| d.as_secs_f64()) else {
            continue;
        };
        if pt > at {
            break;
        }
        let Some(q) = fl.plan.at(pt) else { continue };
        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        if d > DRIFT_M {
            since.get_or_insert(pt);
        } else {
            since = None;
        }
    }
    println!(
        "SITL-DRIFT stack=px4 triggered_s={at:.2} beyond_drift_since_s={since:?} \
         daemon_drift_since_s={} exit={code:?} outcome={} test={test}",
        drift[0]["drift_since_s"], summary["outcome"]
    );
    let since = since.unwrap_or_else(|| {
        panic!(
            "{test}: the vehicle was never {DRIFT_M} m off the plan before the re-plan at {at:.1} s"
        )
    });
    let lag = at - since;
    assert!(
        (DRIFT_HOLD_S - 1.0..=DRIFT_HOLD_S + 2.0).contains(&lag),
        "{test}: re-plan {lag:.2} s after the vehicle went beyond {DRIFT_M} m (hold {DRIFT_HOLD_S} s)"
    );
    assert!(
        matches!(summary["outcome"].as_str(), Some("horizon_end")),
        "{test}: {summary}"
    );
}

/// The fog re-plan; `inject` sends FSO_VIS 0.2 km at plan time 8 s; afterwards the vehicle,
/// from the judge link, flies closer to S than the first plan would have.
///
/// The bundled 10 m/s mission with `--vehicle-limits ignore`: the 7.5 m/s PX4 copy flies at
/// its speed limit all the way under fog too (the re-plan does not change its shape: 199.9 m
/// against 200.0 m from S), the 10 m/s one turns back toward S.
fn fog_replan(test: &str, extra: &[&str], inject: impl FnOnce(&Flight)) {
    let mut args = vec!["--vehicle-limits", "ignore"];
    args.extend_from_slice(extra);
    let Some(mut fl) = Flight::start_mission(
        Stack::Px4,
        FlyMode::Guided,
        Start::Arm,
        &args,
        test,
        &short_mission_file(),
    ) else {
        return;
    };
    fl.wait_flying(8.0);
    let t_sent = Instant::now();
    let sent_s = fl.daemon.plan_time().unwrap();
    inject(&fl);
    let (code, _) = fl.finish();
    let summary = fl.daemon.summary().unwrap_or_default();
    let fog = first_replan_with(&fl, &summary, "visibility");
    let at = fog["at_s"].as_f64().unwrap();
    let epoch = fl.daemon.plan_epoch().expect("plan epoch");
    let (mut dv, mut dp, mut n) = (0.0, 0.0, 0);
    for (t, p) in fl.judged_positions() {
        if t < t_sent {
            continue;
        }
        let pt = t.duration_since(epoch).as_secs_f64();
        if pt < at + 8.0 {
            continue;
        }
        let Some(q) = fl.plan.at(pt) else { continue };
        dv += p[0].hypot(p[1]);
        dp += q[0].hypot(q[1]);
        n += 1;
    }
    assert!(n > 50, "{test}: {n} positions after the re-plan");
    let (dv, dp) = (dv / n as f64, dp / n as f64);
    println!(
        "SITL-FOG stack=px4 sent_s={sent_s:.2} replan_at_s={at:.2} vehicle_mean_dist_from_S_m={dv:.1} \
         first_plan_mean_dist_m={dp:.1} exit={code:?} outcome={} test={test}",
        summary["outcome"]
    );
    assert!(
        at - sent_s < 5.0,
        "{test}: re-plan at {at:.1} s for an estimate sent at {sent_s:.1} s"
    );
    assert!(
        dv < dp - 5.0,
        "{test}: after the fog re-plan the vehicle is {dv:.1} m from S on average, the first plan {dp:.1} m"
    );
    assert_eq!(code, Some(0), "{test}\n{}", fl.explain());
}

/// ArduCopter mission `--arm`; FSO_VIS 0.2 as UDP JSON at plan time 8 s: the re-plan is
/// uploaded while AUTO flies a leg. ArduCopter 4.5.7 restarts the leg at every item stored
/// (firmware: docs/flight-tests.md "Flights on the real autopilots"), braking to its stopping point and
/// setting off from rest, so the re-plan starts there, at rest, when the vehicle leaves it;
/// a mission the upload stopped ("failed to restart command") is resumed. Judged from the
/// test's link against the re-plan itself (flight.json `plans[1]`) over its span until the
/// next plan: before, the vehicle flew 61 m mean / 96 m max behind (it turned back to the
/// re-plan's first waypoint, which it had passed, and never made the time up).
fn arducopter_mission_fog_replan(test: &str) {
    let port = common::free_udp_port();
    let est = format!("udp:127.0.0.1:{port}");
    let Some(mut fl) = Flight::start(
        Stack::ArduCopter,
        FlyMode::Mission,
        Start::Arm,
        &["--estimates", &est],
        test,
    ) else {
        return;
    };
    fl.wait_flying(8.0);
    let sent_s = fl.daemon.plan_time().unwrap();
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.send_to(b"{\"FSO_VIS\": 0.2}\n", ("127.0.0.1", port))
        .unwrap();
    let (code, summary) = fl.finish();
    let fog = first_replan_with(&fl, &summary, "visibility");
    let at = fog["at_s"].as_f64().unwrap();
    let items = fog["items_uploaded"].as_u64().unwrap_or(0) as usize;
    let path = summary["flight_record"].as_str().expect("flight_record");
    let record: Value = serde_json::from_str(&std::fs::read_to_string(path).expect("flight.json"))
        .expect("flight.json parses");
    let mission = load_mission(&fl.mission_file);
    let frame = skyrelay::mission::geo::LocalFrame::from_mission(&mission);
    let replan = PlannedPath::from_record(&record, 1, &frame, mission.site.altitude_m)
        .unwrap_or_else(|| {
            panic!(
                "{test}: no re-plan in {path}: plans {}, summary {summary}\n{}",
                record["plans"],
                fl.explain()
            )
        });
    let from_s = replan.rows[0][0];
    let to_s = record["plans"][2]["t0_s"]
        .as_f64()
        .unwrap_or(f64::INFINITY)
        .min(replan.end_s());
    let epoch = fl.daemon.plan_epoch().expect("plan epoch");
    let tr = tracking(&replan, epoch, &fl.link.positions(), from_s, to_s)
        .unwrap_or_else(|| panic!("{test}: no positions over the re-plan\n{}", fl.explain()));
    let restarts = fl.link.leg_restarts();
    let stopped = restarts.iter().filter(|r| r.1.contains("failed")).count();
    let sc = fl
        .judged_score()
        .unwrap_or_else(|e| panic!("{test}: flown score: {e}\n{}", fl.explain()));
    println!(
        "SITL-FOG stack=arducopter mode=mission sent_s={sent_s:.2} replan_at_s={at:.2} \
         plan_start_s={from_s:.2} judged_s={from_s:.1}..{to_s:.1} track_mean_m={:.2} track_max_m={:.2} \
         samples={} leg_restarts={} failed_restarts={stopped} items_uploaded={items} flown_bps={:.4e} \
         planned_bps={:.4e} ratio={:.4} exit={code:?} outcome={} test={test}",
        tr.mean_m,
        tr.max_m,
        tr.samples,
        restarts.len(),
        sc.flown_bps,
        sc.planned_bps,
        sc.ratio,
        summary["outcome"]
    );
    assert_eq!(code, Some(0), "{test}\n{}", fl.explain());
    assert_eq!(summary["outcome"], "horizon_end", "{test}: {summary}");
    assert!(
        at - sent_s < 5.0,
        "{test}: re-plan at {at:.1} s for an estimate sent at {sent_s:.1} s"
    );
    assert!(
        tr.samples >= 30 && tr.samples as f64 >= 5.0 * (tr.to_s - tr.from_s),
        "{test}: only {} positions over the re-plan ({from_s:.0}..{to_s:.0} s)",
        tr.samples
    );
    // One restart per item stored at most (the firmware's), plus the set-current.
    assert!(
        restarts.len() <= items + 1,
        "{test}: {} leg restarts for {items} items uploaded",
        restarts.len()
    );
    let (bm, bx) = AC_FOG_TRACK_M;
    assert!(
        tr.mean_m <= bm && tr.max_m <= bx,
        "{test}: after the re-plan the vehicle tracked it at {:.1} m mean / {:.1} m max \
         (asserted {bm} / {bx} m)\n{}",
        tr.mean_m,
        tr.max_m,
        fl.explain()
    );
}

/// Tracking bound (mean, max; m) of the ArduCopter mission-mode re-plan flight: mission
/// mode's goal (issue 9: 5 / 15 m).
const AC_FOG_TRACK_M: (f64, f64) = (5.0, 15.0);

fn fog_replan_udp_json(test: &str) {
    let port = common::free_udp_port();
    let est = format!("udp:127.0.0.1:{port}");
    fog_replan(test, &["--estimates", &est], |_| {
        let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        s.send_to(b"{\"FSO_VIS\": 0.2}\n", ("127.0.0.1", port))
            .unwrap();
    });
}

/// NAMED_VALUE_FLOAT "FSO_VIS" from component 191 of the vehicle's system (an onboard sensor
/// process), injected by the relay into the daemon's link next to the vehicle's own traffic.
fn fog_replan_named_value_float(test: &str) {
    fog_replan(test, &[], |fl| {
        let msg = MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
            time_boot_ms: 0,
            value: 0.2,
            name: "FSO_VIS".into(),
        });
        for _ in 0..3 {
            fl.relay.inject_to_daemon(fl.link.target.0, 191, &msg);
            std::thread::sleep(Duration::from_millis(200));
        }
    });
}

// ---------------------------------------------------------------------------------------------
// Uploads (`skyrelay upload`): a 101-item QGC WPL file and the planned mission, verified by
// skyrelay; the vehicle, asked on the test's own link (MISSION_REQUEST_LIST), holds that many.

/// 101 items: item 0 at home (ArduPilot's home slot), 100 NAV_WAYPOINTs 5 m apart eastward
/// at 20 m above home.
fn write_wpl(path: &std::path::Path, home: &skyrelay::config::Geodetic) {
    let mut s = String::from("QGC WPL 110\n");
    s.push_str(&format!(
        "0\t1\t0\t16\t0\t0\t0\t0\t{:.7}\t{:.7}\t{:.2}\t1\n",
        home.lat_deg, home.lon_deg, home.alt_m
    ));
    let m_per_deg_lon = 111_320.0 * home.lat_deg.to_radians().cos();
    for k in 1..=100 {
        let lon = home.lon_deg + 5.0 * k as f64 / m_per_deg_lon;
        s.push_str(&format!(
            "{k}\t0\t3\t16\t0\t0\t0\t0\t{:.7}\t{lon:.7}\t20.00\t1\n",
            home.lat_deg
        ));
    }
    std::fs::write(path, s).expect("write WPL");
}

fn upload_waypoints(stack: Stack, test: &str) {
    let mission = load_mission(&short_mission_file());
    let home = mission.site.source;
    let Some(sitl) = Sitl::start(stack, home, test) else {
        return;
    };
    let link = sitl.link(skyrelay::mission::geo::LocalFrame::from_mission(&mission));
    link.wait_ready(&sitl);
    let dir = tempfile::tempdir().unwrap();
    let wp = dir.path().join("m.waypoints");
    write_wpl(&wp, &home);
    let wp_s = wp.display().to_string();
    let url = sitl.daemon_url();
    let out = common::run_skyrelay(
        &["upload", "--waypoints", &wp_s, "--connect", &url, "--json"],
        Duration::from_secs(90),
    );
    assert!(
        out.success(),
        "{test}: upload failed: {out:?}\n{}",
        sitl.log_tail(20)
    );
    let j: serde_json::Value = serde_json::from_str(out.stdout.trim()).expect("one JSON object");
    assert_eq!(j["ok"], true, "{j}");
    assert_eq!(j["verified"], true, "{j}");
    assert_eq!(j["items"], 101, "{j}");
    println!(
        "SITL-UPLOAD stack={} items=101 seconds={} retries={}",
        stack.name(),
        j["seconds"],
        j["retries"]
    );
    // The vehicle's own word, asked on the test's link: it holds all 101 items.
    let n = link.mission_count();
    assert_eq!(
        n,
        Some(101),
        "{test}: the vehicle's MISSION_COUNT after the upload"
    );
}

/// `skyrelay upload MISSION.toml`: the planned mission (NAV_TAKEOFF, DO_CHANGE_SPEED and
/// timed NAV_WAYPOINTs), verified by skyrelay's read-back; the vehicle, asked on the test's
/// link, holds as many items as skyrelay reports. The mission is the one each stack can fly:
/// `upload` refuses a plan beyond the vehicle's limits, as `run` does (PX4 SIH's drag and tilt
/// limit refuse the 10 m/s one).
fn upload_planned(stack: Stack, test: &str) {
    let mission_file = short_mission_file_for(stack);
    let mission = load_mission(&mission_file);
    let Some(sitl) = Sitl::start(stack, mission.site.source, test) else {
        return;
    };
    let link = sitl.link(skyrelay::mission::geo::LocalFrame::from_mission(&mission));
    link.wait_ready(&sitl);
    let url = sitl.daemon_url();
    let out = common::run_skyrelay(
        &["upload", &mission_file, "--connect", &url, "--json"],
        Duration::from_secs(90),
    );
    assert!(
        out.success(),
        "{test}: upload failed: {out:?}\n{}",
        sitl.log_tail(20)
    );
    let j: serde_json::Value = serde_json::from_str(out.stdout.trim()).expect("one JSON object");
    assert_eq!(j["ok"], true, "{j}");
    assert_eq!(j["verified"], true, "{j}");
    let items = j["items"].as_u64().expect("items") as u16;
    assert!(items >= 5, "{j}");
    println!(
        "SITL-UPLOAD stack={} mission={} items={items} seconds={}",
        stack.name(),
        std::path::Path::new(&mission_file)
            .file_stem()
            .map_or(String::new(), |s| s.to_string_lossy().into_owned()),
        j["seconds"]
    );
    assert_eq!(
        link.mission_count(),
        Some(items),
        "{test}: the vehicle's MISSION_COUNT"
    );
}

// ---------------------------------------------------------------------------------------------
// Vehicle limits

/// `run --vehicle-limits clamp --mode mission --arm` with the 10 m/s short mission, which PX4
/// SIH's tilt limit refuses (MPC_TILTMAX_AIR = 45° with the airframe's drag): the daemon lowers
/// V_max to what the vehicle's own parameters allow and flies it. Judged as a matrix flight
/// against the dry run of the same file with PX4 SIH's parameters (tests/data/px4-1.14.params
/// plus SIH_KDV = SIH_MASS = 1) clamped alike; the daemon must log the change the dry run
/// logs.
fn px4_mission_clamped(test: &str) {
    let file = short_mission_file();
    let dir = tempfile::tempdir().expect("tmp");
    let params = dir.path().join("px4-sih.params");
    let base = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/px4-1.14.params"),
    )
    .expect("px4-1.14.params");
    std::fs::write(
        &params,
        format!("{base}1\t1\tSIH_KDV\t1\t9\n1\t1\tSIH_MASS\t1\t9\n"),
    )
    .unwrap();
    let params = params.display().to_string();
    let clamp = ["--vehicle-limits", "clamp"];
    let mut dry = vec![
        "--mode",
        "mission",
        "--autopilot",
        "px4",
        "--params",
        &params,
    ];
    dry.extend_from_slice(&clamp);
    let plan = PlannedPath::dry_run_with(&file, &dry);
    // Scored against the clamped plan the dry run made (the mission file's own plan is at
    // 10 m/s: flown/planned 0.71 when scored against it).
    let clamped = plan.mission();
    assert!(
        (clamped.vehicle.v_max_mps - 7.807).abs() < 1e-3,
        "{test}: the dry run's clamped V_max {}",
        clamped.vehicle.v_max_mps
    );
    let Some(mut fl) = Flight::start_judged(
        Stack::Px4,
        FlyMode::Mission,
        Start::Arm,
        &clamp,
        test,
        &file,
        plan,
    ) else {
        return;
    };
    fl.score_mission = Some(clamped);
    let change = "vehicle.v_max_mps 10 -> 7.807 m/s (MPC_TILTMAX_AIR = 45";
    let seen = wait_for(Duration::from_secs(60), || {
        fl.daemon.stderr().contains(change).then_some(())
    });
    assert!(
        seen.is_some(),
        "{test}: the daemon did not clamp as the dry run does ({change})\n{}",
        fl.explain()
    );
    judge_flight(fl);
}
