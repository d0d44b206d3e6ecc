//! QGC WPL 110 interop with a real third-party parser: pymavlink's `mavwp.MAVWPLoader` loads
//! what we write (same count, commands, frames, coordinates to 1e-7°), and we read what it
//! writes.

mod common;

use mavlink::dialects::common::{MavCmd, MavFrame, MavMissionType, MISSION_ITEM_INT_DATA};
use num_traits::ToPrimitive;
use skyrelay::mission::wpl;

fn items() -> Vec<MISSION_ITEM_INT_DATA> {
    let mut v = Vec::new();
    let base = MISSION_ITEM_INT_DATA {
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: f32::NAN,
        x: 0,
        y: 0,
        z: 0.0,
        seq: 0,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 0,
        target_component: 0,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    };
    // Home, takeoff, then alternating speed changes and waypoints with awkward coordinates
    // (both hemispheres, last-digit precision, near the antimeridian).
    v.push(MISSION_ITEM_INT_DATA {
        frame: MavFrame::MAV_FRAME_GLOBAL,
        current: 1,
        param4: 0.0,
        x: -337_512_345,
        y: 1_512_345_671,
        z: 31.5,
        ..base
    });
    v.push(MISSION_ITEM_INT_DATA {
        command: MavCmd::MAV_CMD_NAV_TAKEOFF,
        x: -337_512_345,
        y: 1_512_345_671,
        z: 100.0,
        ..base
    });
    for k in 0..20i32 {
        v.push(MISSION_ITEM_INT_DATA {
            command: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            frame: MavFrame::MAV_FRAME_MISSION,
            param1: 1.0,
            param2: 3.0 + k as f32 * 2.371,
            param3: -1.0,
            param4: 0.0,
            ..base
        });
        v.push(MISSION_ITEM_INT_DATA {
            param1: (k % 3) as f32 * 1.5,
            x: -337_512_345 + k * 1_234_567 + 7,
            y: 1_799_999_999 - k * 97_531,
            z: 100.0 + k as f32 * 0.25,
            ..base
        });
    }
    for (i, it) in v.iter_mut().enumerate() {
        it.seq = i as u16;
    }
    v
}

#[test]
fn pymavlink_loads_what_we_write_with_same_items_to_1e7_degree() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.waypoints");
    let ours = items();
    wpl::write_file(&path, &ours).unwrap();
    let py = common::mavwp_load(&path);
    assert_eq!(py.len(), ours.len());
    for (a, b) in ours.iter().zip(&py) {
        assert_eq!(b.seq, a.seq as u32);
        assert_eq!(b.command, a.command.to_u32().unwrap(), "seq {}", a.seq);
        assert_eq!(b.frame, a.frame.to_u32().unwrap(), "seq {}", a.seq);
        assert_eq!(b.current, a.current as u32);
        assert_eq!(b.autocontinue, a.autocontinue as u32);
        if a.frame != MavFrame::MAV_FRAME_MISSION {
            assert!(
                (b.x - a.x as f64 * 1e-7).abs() < 1e-7 * 0.5,
                "lat seq {}",
                a.seq
            );
            assert!(
                (b.y - a.y as f64 * 1e-7).abs() < 1e-7 * 0.5,
                "lon seq {}",
                a.seq
            );
        }
        assert_eq!(b.z as f32, a.z, "alt seq {}", a.seq);
        let ps = [a.param1, a.param2, a.param3, a.param4];
        for (p, q) in ps.iter().zip(&b.params) {
            match q {
                None => assert!(p.is_nan(), "seq {}: pymavlink NaN, ours {p}", a.seq),
                Some(q) => assert_eq!(*q as f32, *p, "seq {}", a.seq),
            }
        }
    }
}

#[test]
fn we_read_what_pymavlink_writes() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ours.waypoints");
    let dst = dir.path().join("theirs.waypoints");
    let ours = items();
    wpl::write_file(&src, &ours).unwrap();
    common::run_python(
        "import sys\nfrom pymavlink import mavwp\nw = mavwp.MAVWPLoader()\nw.load(sys.argv[1])\nw.save(sys.argv[2])\n",
        &[src.to_str().unwrap(), dst.to_str().unwrap()],
    );
    let back = wpl::read_file(&dst).unwrap();
    assert_eq!(back.len(), ours.len());
    for (a, b) in ours.iter().zip(&back) {
        assert_eq!((a.seq, a.command, a.frame), (b.seq, b.command, b.frame));
        // pymavlink writes "%f": 6 decimals.
        assert!((a.x - b.x).abs() <= 5, "seq {}: {} vs {}", a.seq, a.x, b.x);
        assert!((a.y - b.y).abs() <= 5, "seq {}: {} vs {}", a.seq, a.y, b.y);
        assert!((a.z - b.z).abs() < 1e-5);
        assert_eq!(a.param4.is_nan(), b.param4.is_nan());
    }
    wpl::check_items(&back).unwrap();
}
