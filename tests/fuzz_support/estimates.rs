//! Surface c: estimate JSON lines (`daemon::estimates::parse_json_line`).
//!
//! Inputs: arbitrary text; lines built from the accepted shapes with hostile keys (unknown,
//! near misses, duplicates) and values (NaN, ±inf literals, 1e400, huge, negative, strings,
//! null, nested); several buffer sizes. Properties: no panic; every accepted value is finite
//! and within its kind's range; a line of known keys with in-range numbers is accepted whole.

use super::Violation;
use proptest::prelude::*;
use skyrelay::daemon::estimates::{parse_json_line, EstimateKind};

#[derive(Debug, Clone)]
pub enum Val {
    /// A number written with `{:?}` (round-trips exactly).
    Num(f64),
    /// Raw JSON (or not-JSON) text in the value position.
    Raw(String),
}

#[derive(Debug, Clone)]
pub enum Input {
    Text(String, f64),
    Map(Vec<(String, Val)>, f64),
    Named(String, Val, Vec<(String, Val)>, f64),
}

const KNOWN: [&str; 3] = ["FSO_VIS", "RF_SNR", "BUF_BITS"];

fn key() -> impl Strategy<Value = String> {
    prop_oneof![
        6 => prop::sample::select(KNOWN.to_vec()).prop_map(str::to_string),
        1 => prop::sample::select(vec!["fso_vis", " FSO_VIS", "FSO_VIS\\u0000", "FSO_VIS ", "name", "value", "", "RF_SNR2"])
            .prop_map(str::to_string),
        1 => "[A-Za-z_]{0,8}",
    ]
}

fn val() -> impl Strategy<Value = Val> {
    prop_oneof![
        6 => prop_oneof![
            0.01f64..100.0,
            -30.0f64..80.0,
            0.0f64..3e9,
            super::config::hostile_float(),
            Just(1e18),
        ]
        .prop_map(Val::Num),
        2 => prop::sample::select(vec![
            "NaN", "Infinity", "-Infinity", "1e400", "-1e400", "1e-400", "null", "true", "\"0.2\"",
            "[0.2]", "{\"v\":1}", "0.2.3", "", "-", "1e", "00.5", "-0", "18446744073709551616",
        ])
        .prop_map(|s| Val::Raw(s.to_string())),
    ]
}

fn buffer() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::INFINITY),
        Just(2.5e9),
        Just(0.0),
        Just(1.0),
        Just(1e18),
        Just(1e30),
    ]
}

pub fn strategy() -> BoxedStrategy<Input> {
    prop_oneof![
        1 => ("\\PC{0,80}", buffer()).prop_map(|(t, b)| Input::Text(t, b)),
        4 => (proptest::collection::vec((key(), val()), 0..5), buffer())
            .prop_map(|(kv, b)| Input::Map(kv, b)),
        2 => (
            prop_oneof![3 => prop::sample::select(KNOWN.to_vec()).prop_map(str::to_string), 1 => key()],
            val(),
            proptest::collection::vec((key(), val()), 0..2),
            buffer()
        )
            .prop_map(|(n, v, extra, b)| Input::Named(n, v, extra, b)),
    ]
    .boxed()
}

fn text_of(v: &Val) -> String {
    match v {
        Val::Num(x) if x.is_finite() => format!("{x:?}"),
        Val::Num(x) if x.is_nan() => "NaN".into(),
        Val::Num(x) if *x > 0.0 => "1e999".into(),
        Val::Num(_) => "-1e999".into(),
        Val::Raw(s) => s.clone(),
    }
}

fn object(kv: &[(String, Val)]) -> String {
    let body: Vec<String> = kv
        .iter()
        .map(|(k, v)| format!("\"{k}\": {}", text_of(v)))
        .collect();
    format!("{{{}}}", body.join(", "))
}

fn in_range(kind: EstimateKind, x: f64, buffer: f64) -> bool {
    let (lo, hi) = kind.allowed(buffer);
    x.is_finite() && x >= lo && x <= hi
}

pub fn check(input: &Input) -> Result<(), Violation> {
    let (line, buffer) = match input {
        Input::Text(t, b) => (t.clone(), *b),
        Input::Map(kv, b) => (object(kv), *b),
        Input::Named(n, v, extra, b) => {
            let mut kv = vec![
                ("name".to_string(), Val::Raw(format!("\"{n}\""))),
                ("value".to_string(), v.clone()),
            ];
            kv.extend(extra.iter().cloned());
            (object(&kv), *b)
        }
    };
    let result = parse_json_line(&line, buffer);
    if let Ok(list) = &result {
        if list.is_empty() {
            return Err(Violation::property(format!(
                "{line:?}: accepted with no estimate"
            )));
        }
        for e in list {
            if !in_range(e.kind, e.value, buffer) {
                return Err(Violation::property(format!(
                    "{line:?} (buffer {buffer}): accepted {:?} = {} out of range",
                    e.kind, e.value
                )));
            }
        }
    }
    // Completeness: distinct known keys, each an in-range finite number, must be accepted
    // with exactly those values.
    if let Input::Map(kv, b) = input {
        let mut seen = std::collections::HashSet::new();
        let plain = !kv.is_empty()
            && kv.iter().all(|(k, v)| {
                let kind = EstimateKind::from_wire_name(k);
                matches!((kind, v), (Some(kind), Val::Num(x)) if KNOWN.contains(&k.as_str()) && in_range(kind, *x, *b))
                    && seen.insert(k.clone())
            });
        if plain {
            match &result {
                Ok(list)
                    if list.len() == kv.len()
                        && kv.iter().all(|(k, v)| {
                            let Val::Num(x) = v else { return false };
                            list.iter()
                                .any(|e| e.kind.wire_name() == k && e.value == *x)
                        }) => {}
                other => {
                    return Err(Violation::property(format!(
                        "{line:?} (buffer {b}): a valid line was not accepted as written: {other:?}"
                    )))
                }
            }
        }
    }
    Ok(())
}
