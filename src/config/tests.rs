use super::*;

const MIN: &str = r#"
name = "t"
[site]
source = { lat_deg = 47.0, lon_deg = 8.0, alt_m = 400.0 }
destination = { distance_m = 2000.0, bearing_deg = 90.0 }
[buffer]
delay_limit_slots = 5.0
"#;

#[test]
fn minimal_file_gets_paper_defaults() {
    let m = Mission::from_toml_str(MIN).unwrap();
    assert_eq!(m.slots(), 200);
    assert_eq!(m.vehicle.v_max_mps, 50.0);
    assert_eq!(m.planner.scheme, Scheme::DelayLimited);
    assert_eq!(m.destination_distance_m(), 2000.0);
    let again = Mission::from_toml_str(&m.to_toml_string()).unwrap();
    assert_eq!(again, m);
}

#[test]
fn unknown_field_rejected() {
    let e = Mission::from_toml_str(&format!("{MIN}\n[fso]\nvisiblity_km = 1.0\n")).unwrap_err();
    assert!(e.to_string().contains("visiblity_km"), "{e}");
}

#[test]
fn out_of_range_names_field_value_and_range() {
    let text = MIN.replace(
        "delay_limit_slots = 5.0",
        "delay_limit_slots = 5.0\nsize_bits = -1.0",
    );
    let e = Mission::from_toml_str(&text).unwrap_err().to_string();
    assert!(
        e.contains("buffer.size_bits") && e.contains("-1") && e.contains("(0, inf]"),
        "{e}"
    );
    let text = format!("{MIN}\n[vehicle]\na_max_mps2 = 0.0\n");
    let e = Mission::from_toml_str(&text).unwrap_err().to_string();
    assert!(
        e.contains("vehicle.a_max_mps2") && e.contains("(0, 100]"),
        "{e}"
    );
}

#[test]
fn infinite_buffer_allowed() {
    let text = MIN.replace("delay_limit_slots = 5.0", "size_bits = inf");
    let text = format!("{text}\n[planner]\nscheme = \"delay-tolerant\"\n");
    let m = Mission::from_toml_str(&text).unwrap();
    assert!(m.buffer.size_bits.is_infinite());
    // JSON writes inf as null; it reads back as inf.
    let json = serde_json::to_string(&m).unwrap();
    assert!(json.contains("\"size_bits\":null"), "{json}");
    let back: Mission = serde_json::from_str(&json).unwrap();
    assert_eq!(back, m);
}

#[test]
fn absolute_destination_gives_distance_and_bearing() {
    let text = MIN.replace(
        "destination = { distance_m = 2000.0, bearing_deg = 90.0 }",
        "destination = { lat_deg = 47.0, lon_deg = 8.02, alt_m = 400.0 }",
    );
    let m = Mission::from_toml_str(&text).unwrap();
    let d = m.destination_distance_m();
    assert!((d - 1520.0).abs() < 5.0, "{d}");
    assert!((m.destination_bearing_deg() - 90.0).abs() < 0.1);
}

#[test]
fn horizon_must_be_whole_slots() {
    let text = format!("{MIN}\n[horizon]\nduration_s = 10.5\n");
    let e = Mission::from_toml_str(&text).unwrap_err().to_string();
    assert!(e.contains("horizon.duration_s"), "{e}");
}

#[test]
fn empty_tables_and_missing_tables_take_the_same_defaults() {
    let absent = Mission::from_toml_str(MIN).unwrap();
    let text = format!(
        "{MIN}\n[vehicle]\n[horizon]\n[fso]\n[rf]\n[planner]\n[mission]\n[replan]\n[estimates]\n"
    );
    let empty = Mission::from_toml_str(&text).unwrap();
    assert_eq!(empty, absent);
    assert_eq!(absent.fso, Fso::default());
    assert_eq!(absent.replan, Replan::default());
    assert_eq!(absent.site.altitude_m, 100.0);
    assert_eq!(absent.site.max_home_distance_m, 5000.0);
    // One key given: the others keep their defaults.
    let one = Mission::from_toml_str(&format!("{MIN}\n[rf]\nlos_c = 12.0\n")).unwrap();
    assert_eq!(
        one.rf,
        Rf {
            los_c: 12.0,
            ..Rf::default()
        }
    );
}
