//! The flown score (issue 13): the plan's own trajectory scores exactly as the planner scored
//! it, a track away from the plan scores lower, and the readers (record, CSV, tlog) and the
//! `skyrelay score` CLI agree with the library.

mod common;

use mavlink::dialects::common::*;
use mavlink::MavHeader;
use skyrelay::config::Mission;
use skyrelay::mission::geo::LocalFrame;
use skyrelay::record::recorder::Sample;
use skyrelay::record::tlog::{self, TlogWriter};
use skyrelay::record::{
    score_track, FlightRecord, FlightRecorder, LinkEstimates, LinkSource, Track, TrackSample,
};
use skyrelay::trajectory::Plan;
use std::path::Path;
use std::sync::OnceLock;
use std::time::Duration;

fn short_mission() -> Mission {
    Mission::load(common::manifest_dir().join("tests/data/daemon-short.toml")).unwrap()
}

/// The daemon-short plan (40 slots, delay-limited), planned once per test binary.
fn short_plan() -> &'static Plan {
    static P: OnceLock<Plan> = OnceLock::new();
    P.get_or_init(|| skyrelay::plan::make_plan(&short_mission()).expect("daemon-short plans"))
}

/// The plan's trajectory sampled every `step_s` from `t_from_s` (plan time), at height H,
/// shifted by `off` (m) and delayed by `lag_s`.
fn plan_track(p: &Plan, t_from_s: f64, step_s: f64, off: [f64; 2], lag_s: f64) -> Track {
    let h = p.parameters.site.altitude_m;
    let end = p.end_time_s() + 0.5;
    let mut v = Vec::new();
    let mut t = t_from_s;
    while t <= end {
        let k = p.sample(t - lag_s);
        let mut s = TrackSample::at(t, [k.pos[0] + off[0], k.pos[1] + off[1], h]);
        [s.vx_mps, s.vy_mps] = k.vel;
        v.push(s);
        t += step_s;
    }
    Track::new(v).unwrap()
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
fn the_plans_own_trajectory_scores_as_the_planner_scored_it() {
    let p = short_plan();
    let m = &p.parameters;
    let planned = p.summary.avg_throughput_bps;
    // 4 Hz from t = -0.5 s: the slot instants are samples.
    let s = score_track(
        m,
        &plan_track(p, -0.5, 0.25, [0.0; 2], 0.0),
        0.0,
        LinkSource::Mission,
    )
    .unwrap();
    println!(
        "planned {planned:.6e} bit/s, own trajectory at 4 Hz {:.6e}",
        s.avg_throughput_bps
    );
    assert!(
        rel(s.avg_throughput_bps, planned) < 1e-6,
        "{} vs {planned}",
        s.avg_throughput_bps
    );
    assert_eq!(s.covered_slots, m.slots());
    // Off-grid 10 Hz samples: the slot positions are interpolated (the path is quadratic
    // within a slot, so linear interpolation over 0.1 s is off by < a_max·0.1²/8 = 2.5 mm).
    let s = score_track(
        m,
        &plan_track(p, -0.463, 0.1, [0.0; 2], 0.0),
        0.0,
        LinkSource::Mission,
    )
    .unwrap();
    assert!(
        rel(s.avg_throughput_bps, planned) < 1e-4,
        "{} vs {planned}",
        s.avg_throughput_bps
    );
    // Its per-slot rates are the plan's.
    for (f, ps) in s.slots.iter().zip(&p.slots).skip(1).take(m.slots()) {
        assert!(rel(f.r_rf_bps, ps.r_rf_bps) < 1e-4, "slot {}", ps.n);
    }
}

#[test]
fn a_track_away_from_the_plan_scores_lower() {
    let p = short_plan();
    let m = &p.parameters;
    let planned = p.summary.avg_throughput_bps;
    let score = |off: [f64; 2], lag: f64| {
        score_track(
            m,
            &plan_track(p, -0.5, 0.25, off, lag),
            0.0,
            LinkSource::Mission,
        )
        .unwrap()
        .avg_throughput_bps
    };
    let mut last = f64::INFINITY;
    for dy in [10.0, 50.0, 150.0] {
        let s = score([0.0, dy], 0.0);
        println!(
            "{dy} m sideways: {s:.4e} bit/s = {:.4} of planned",
            s / planned
        );
        assert!(
            s < planned * (1.0 - 1e-4) && s < last,
            "{dy} m: {s} vs {planned}"
        );
        last = s;
    }
    let lagged = score([0.0, 0.0], 4.0);
    println!("4 s late: {:.4}", lagged / planned);
    assert!(lagged < planned * (1.0 - 1e-4));
    // A track that stops half-way delivers nothing in the slots it does not reach.
    let full = plan_track(p, -0.5, 0.25, [0.0; 2], 0.0);
    let half = Track::new(
        full.samples()
            .iter()
            .filter(|s| s.t_s <= 20.0)
            .copied()
            .collect(),
    )
    .unwrap();
    let h = score_track(m, &half, 0.0, LinkSource::Mission).unwrap();
    assert_eq!(h.covered_slots, 21, "slots 1..=21 (20 + the one-slot hold)");
    assert!(
        h.avg_throughput_bps < 0.8 * planned,
        "{}",
        h.avg_throughput_bps
    );
    // A flight lower than planned: both links are longer.
    let low: Vec<_> = full
        .samples()
        .iter()
        .map(|s| TrackSample {
            z_m: s.z_m + 40.0,
            ..*s
        })
        .collect();
    let s = score_track(m, &Track::new(low).unwrap(), 0.0, LinkSource::Mission).unwrap();
    assert!(s.avg_throughput_bps < planned * (1.0 - 1e-4));
}

#[test]
fn estimates_in_force_score_piecewise() {
    let p = short_plan();
    let m = &p.parameters;
    let fog = LinkEstimates {
        visibility_km: 0.3,
        rf_snr_db: m.rf.reference_snr_db - 10.0,
    };
    let mut v = plan_track(p, -0.5, 0.25, [0.0; 2], 0.0).samples().to_vec();
    for s in v.iter_mut().filter(|s| s.t_s >= 20.0) {
        s.estimates = Some(fog);
    }
    let t = Track::new(v).unwrap();
    let est = score_track(m, &t, 0.0, LinkSource::EstimatesInForce).unwrap();
    let nominal = score_track(m, &t, 0.0, LinkSource::Mission).unwrap();
    println!(
        "fog from t = 20 s: {:.4e} vs {:.4e}",
        est.avg_throughput_bps, nominal.avg_throughput_bps
    );
    assert_eq!(est.links, LinkSource::EstimatesInForce);
    assert!(rel(nominal.avg_throughput_bps, p.summary.avg_throughput_bps) < 1e-6);
    assert!(est.avg_throughput_bps < nominal.avg_throughput_bps * 0.999);
    // Before the fog the rates are the mission's, after it lower.
    assert!(rel(est.slots[10].r_fso_bps, nominal.slots[10].r_fso_bps) < 1e-12);
    assert!(est.slots[30].r_fso_bps < 0.9 * nominal.slots[30].r_fso_bps);
    assert!(est.slots[30].r_rf_bps < 0.9 * nominal.slots[30].r_rf_bps);
}

#[test]
fn the_recorder_writes_a_record_that_scores_the_same_everywhere() {
    let p = short_plan();
    let m = short_mission();
    let mut rec = FlightRecorder::new(&m);
    rec.set_plan(p, 0.0);
    let track = plan_track(p, -1.0, 0.2, [0.0, 8.0], 0.0);
    let mut running = Vec::new();
    for s in track.samples() {
        rec.push(Sample {
            t_s: s.t_s,
            pos_m: s.pos(),
            vel_mps: [s.vx_mps, s.vy_mps, s.vz_mps],
            queue_bits: None,
            estimates: None,
        });
        if let Some(r) = rec.running() {
            running.push(r);
        }
    }
    rec.push_text(12.5, 5, "Fence Breached");
    let dir = tempfile::tempdir().unwrap();
    let score = rec.finish(dir.path()).unwrap().expect("scored");
    println!("recorded: {score:?}");
    let direct = score_track(&p.parameters, &track, 0.0, LinkSource::Mission).unwrap();
    assert_eq!(score.flown_avg_throughput_bps, direct.avg_throughput_bps);
    assert_eq!(
        score.planned_avg_throughput_bps,
        p.summary.avg_throughput_bps
    );
    assert!(score.ratio < 1.0 && score.ratio > 0.9, "{}", score.ratio);
    // The running score grows slot by slot and ends at the full score.
    assert!(running.len() > 30, "{}", running.len());
    assert!(running.windows(2).all(|w| w[1].slots >= w[0].slots));
    let last = running.last().unwrap();
    assert_eq!(last.slots, m.slots());
    assert!(
        rel(
            last.flown_avg_throughput_bps,
            score.flown_avg_throughput_bps
        ) < 1e-9
    );
    assert!(
        rel(
            last.planned_avg_throughput_bps,
            score.planned_avg_throughput_bps
        ) < 1e-6
    );
    // flight.json reads back with the plan in force on every sample; flight.svg is drawn.
    let back = FlightRecord::read(&dir.path().join("flight.json")).unwrap();
    assert_eq!(back.samples.len(), track.samples().len());
    let mid = &back.samples[100];
    let plan_at = p.sample(mid.t_s).pos;
    let pf = mid.plan.expect("plan in force");
    assert_eq!((pf.id, pf.x_m, pf.y_m), (0, plan_at[0], plan_at[1]));
    assert_eq!(back.score.as_ref(), Some(&score));
    assert_eq!(
        back.texts,
        vec![skyrelay::record::VehicleText {
            t_s: 12.5,
            severity: 5,
            text: "Fence Breached".into()
        }]
    );
    assert_eq!(back.texts_dropped, 0);
    let svg = std::fs::read_to_string(dir.path().join("flight.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("x flown") && svg.contains("C_RD planned"));
    // The CLI on the record: the same figures, the planned one from the record.
    let mission_path = common::manifest_dir().join("tests/data/daemon-short.toml");
    let out = cli_json(&mission_path, &dir.path().join("flight.json"), &[]);
    assert_eq!(out["planned_source"], "the record's first plan");
    assert!(
        rel(
            out["flown_avg_throughput_bps"].as_f64().unwrap(),
            score.flown_avg_throughput_bps
        ) < 1e-12
    );
    assert_eq!(out["format"], "record");
}

fn cli_json(mission: &Path, track: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "score",
        mission.to_str().unwrap(),
        "--track",
        track.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let out = common::run_skyrelay(&args, Duration::from_secs(120));
    assert!(
        out.success(),
        "skyrelay score failed: {}\n{}",
        out.stderr,
        out.stdout
    );
    serde_json::from_str(out.stdout.trim()).unwrap_or_else(|e| panic!("{e}: {}", out.stdout))
}

/// A lat/lon/alt CSV: 10 s of climb at S from the ground, then `p`'s trajectory at 4 Hz from
/// t = 10 s.
fn plan_csv(p: &Plan, m: &Mission) -> String {
    let f = LocalFrame::from_mission(m);
    let mut csv = String::from("# climb at S, then the plan\ntime_s,lat_deg,lon_deg,alt_m\n");
    // 10 s of climb at S from the ground (auto start: the first sample at flight height).
    for i in 0..40 {
        let g = f.local_to_geodetic([0.0, 0.0, (i as f64 * 0.5).min(20.0)]);
        csv += &format!(
            "{},{:.9},{:.9},{:.3}\n",
            i as f64 * 0.25,
            g.lat_deg,
            g.lon_deg,
            g.alt_m
        );
    }
    let t0 = 10.0;
    for i in 0..=(41 * 4) {
        let t = i as f64 * 0.25;
        let k = p.sample(t).pos;
        let g = f.local_to_geodetic([k[0], k[1], 20.0]);
        csv += &format!(
            "{},{:.9},{:.9},{:.3}\n",
            t0 + t,
            g.lat_deg,
            g.lon_deg,
            g.alt_m
        );
    }
    csv
}

#[test]
fn a_csv_of_lat_lon_alt_scores_like_the_plan() {
    let p = short_plan();
    let m = short_mission();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("track.csv");
    std::fs::write(&path, plan_csv(p, &m)).unwrap();
    let mission_path = common::manifest_dir().join("tests/data/daemon-short.toml");
    let out = cli_json(&mission_path, &path, &[]);
    println!("{out}");
    assert_eq!(out["format"], "csv");
    assert_eq!(out["planned_source"], "planned now");
    // Slot 0 = the first sample at 19 m or more: t = 9.5 s (z = 19 m), not the 10 s the plan
    // starts at; --start 10 puts it right.
    assert_eq!(out["start_s"].as_f64().unwrap(), 9.5);
    let exact = cli_json(&mission_path, &path, &["--start", "10"]);
    let ratio = exact["ratio"].as_f64().unwrap();
    assert!((ratio - 1.0).abs() < 1e-5, "{exact}");
    assert!(out["ratio"].as_f64().unwrap() < ratio);
    // Bad input: the error names the file, the line and the column.
    std::fs::write(
        &path,
        "t_s,lat_deg,lon_deg,alt_m\n0,-35.36,149.16,600\n1,-35.36,149.16,\n",
    )
    .unwrap();
    let out = common::run_skyrelay(
        &[
            "score",
            mission_path.to_str().unwrap(),
            "--track",
            path.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert!(!out.success());
    assert!(
        out.stderr.contains("line 3") && out.stderr.contains("alt_m"),
        "{}",
        out.stderr
    );
}

#[test]
fn a_track_scores_against_a_plan_file() {
    // The short mission clamped to 7 m/s (as `--vehicle-limits clamp` would plan it), flown
    // exactly: against its plan.json it scores 1; against the mission file (10 m/s, planned
    // now) the same track scores below 1.
    let mut m = short_mission();
    m.vehicle.v_max_mps = 7.0;
    let p = skyrelay::plan::make_plan(&m).expect("the 7 m/s mission plans");
    let dir = tempfile::tempdir().unwrap();
    let track = dir.path().join("track.csv");
    std::fs::write(&track, plan_csv(&p, &m)).unwrap();
    let plan_path = dir.path().join("plan.json");
    std::fs::write(&plan_path, serde_json::to_string(&p).unwrap()).unwrap();
    let out = cli_json(&plan_path, &track, &["--start", "10"]);
    assert_eq!(out["planned_source"], "the plan file", "{out}");
    let planned = out["planned_avg_throughput_bps"].as_f64().unwrap();
    assert_eq!(planned, p.summary.avg_throughput_bps, "{out}");
    let ratio = out["ratio"].as_f64().unwrap();
    assert!((ratio - 1.0).abs() < 1e-5, "{out}");
    let mission_path = common::manifest_dir().join("tests/data/daemon-short.toml");
    let fast = cli_json(&mission_path, &track, &["--start", "10"]);
    assert_eq!(fast["planned_source"], "planned now", "{fast}");
    assert!(fast["ratio"].as_f64().unwrap() < 0.95 * ratio, "{fast}");
    // Not a plan: the error names the file.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{\"name\": 1}").unwrap();
    let out = common::run_skyrelay(
        &[
            "score",
            bad.to_str().unwrap(),
            "--track",
            track.to_str().unwrap(),
        ],
        Duration::from_secs(60),
    );
    assert_eq!(out.code, Some(1), "{out:?}");
    assert!(
        out.stderr.contains("bad.json is not a plan file"),
        "{}",
        out.stderr
    );
}

fn hb(mavtype: MavType, autopilot: MavAutopilot) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype,
        autopilot,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn gpi(ms: u32, frame: &LocalFrame, pos: [f64; 3], alt0: f64) -> MavMessage {
    let g = frame.local_to_geodetic(pos);
    MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
        time_boot_ms: ms,
        lat: (g.lat_deg * 1e7).round() as i32,
        lon: (g.lon_deg * 1e7).round() as i32,
        alt: ((alt0 + pos[2]) * 1e3).round() as i32,
        relative_alt: (pos[2] * 1e3).round() as i32,
        vx: 0,
        vy: 0,
        vz: 0,
        hdg: 0,
    })
}

/// A tlog of the plan flown by system 1, with a ground station, a second vehicle far away,
/// garbage, a frame of another dialect and a truncated tail.
fn write_test_tlog(path: &Path, p: &Plan, m: &Mission) -> usize {
    let f = LocalFrame::from_mission(m);
    let mut w = TlogWriter::new(Vec::new());
    let h = |sys: u32, comp: u8| MavHeader {
        system_id: sys,
        component_id: comp,
        sequence: 0,
    };
    let t0: u64 = 1_765_000_000_000_000;
    let mut n = 0;
    for i in 0..=(42 * 4) {
        let t = i as f64 * 0.25 - 0.5;
        let us = t0 + (i as u64) * 250_000;
        if i % 4 == 0 {
            w.write(
                us,
                h(1, 1),
                &hb(
                    MavType::MAV_TYPE_QUADROTOR,
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                ),
            )
            .unwrap();
            w.write(
                us + 10,
                h(255, 190),
                &hb(MavType::MAV_TYPE_GCS, MavAutopilot::MAV_AUTOPILOT_INVALID),
            )
            .unwrap();
        }
        let k = p.sample(t).pos;
        w.write(
            us + 20,
            h(1, 1),
            &gpi(1000 + i * 250, &f, [k[0], k[1], 20.0], m.site.source.alt_m),
        )
        .unwrap();
        n += 1;
        // The same message again (two links into the logger): dropped as a repeat.
        if i % 7 == 0 {
            w.write(
                us + 25,
                h(1, 1),
                &gpi(1000 + i * 250, &f, [k[0], k[1], 20.0], m.site.source.alt_m),
            )
            .unwrap();
        }
        // Another vehicle 300 m to the side.
        w.write(
            us + 30,
            h(2, 1),
            &gpi(5000 + i * 250, &f, [k[0], 300.0, 20.0], m.site.source.alt_m),
        )
        .unwrap();
        if i == 50 {
            w.write_raw(us + 40, b"\xfd\x09garbage bytes \xfe\x03 not a frame")
                .unwrap();
        }
        if i == 60 {
            // A well-formed frame with a message id the common dialect does not know.
            let mut fr = vec![
                0xFD, 4, 0, 0, 7, 1, 1, 0xAA, 0xD1, 0x00, 1, 2, 3, 4, 0x12, 0x34,
            ];
            fr.truncate(16);
            w.write_raw(us + 50, &fr).unwrap();
        }
    }
    let mut bytes = w.into_inner();
    // A truncated last record.
    bytes.extend_from_slice(&(t0 + 99_000_000).to_be_bytes());
    bytes.extend_from_slice(&[0xFD, 28, 0, 0, 9, 1, 1, 33, 0]);
    std::fs::write(path, bytes).unwrap();
    n
}

#[test]
fn a_tlog_is_read_and_scored() {
    let p = short_plan();
    let m = short_mission();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("flight.tlog");
    let written = write_test_tlog(&path, p, &m);
    let pos = tlog::read_positions(&path, None).unwrap();
    println!("{:?}", pos.stats);
    assert_eq!(pos.system_id, 1);
    assert_eq!(
        pos.msl.len(),
        written,
        "one fix per distinct time_boot_ms of system 1"
    );
    assert!(pos.stats.truncated && pos.stats.skipped_bytes > 20);
    assert_eq!(pos.stats.undecoded_frames, 1);
    let mission_path = common::manifest_dir().join("tests/data/daemon-short.toml");
    // Slot 0 at the first fix at flight height = the first fix (t = -0.5 s of the plan), so
    // the plan's t = 0 is 0.5 s after it.
    let out = cli_json(&mission_path, &path, &["--start", "0.5"]);
    println!("{out}");
    assert_eq!(out["format"], "tlog");
    assert_eq!(out["tlog"]["system_id"], 1);
    let ratio = out["ratio"].as_f64().unwrap();
    assert!((ratio - 1.0).abs() < 1e-5, "{out}");
    // The other vehicle, 300 m to the side, scores far lower.
    let other = cli_json(&mission_path, &path, &["--start", "0.5", "--sysid", "2"]);
    assert!(other["ratio"].as_f64().unwrap() < 0.9 * ratio, "{other}");
    // Not a tlog at all.
    let junk = dir.path().join("junk.tlog");
    std::fs::write(&junk, vec![0x55u8; 5000]).unwrap();
    let e = tlog::read_positions(&junk, None).unwrap_err().to_string();
    assert!(e.contains("no MAVLink frame"), "{e}");
}

#[test]
fn the_recorder_keeps_a_bounded_number_of_vehicle_texts_and_counts_the_rest() {
    let p = short_plan();
    let mut rec = FlightRecorder::new(&short_mission());
    rec.set_plan(p, 0.0);
    for k in 0..4100 {
        rec.push_text(k as f64 * 0.01, 4, &format!("text {k}"));
    }
    let (r, _, _) = rec.record();
    assert_eq!(r.texts.len(), 4000);
    assert_eq!(r.texts.last().map(|t| t.text.as_str()), Some("text 3999"));
    assert_eq!(r.texts_dropped, 100);
    // A record without texts has neither field (older readers' files stay as they were).
    let (r, _, _) = FlightRecorder::new(&short_mission()).record();
    let json = serde_json::to_string(&r).unwrap();
    assert!(!json.contains("\"texts"), "{json}");
}
