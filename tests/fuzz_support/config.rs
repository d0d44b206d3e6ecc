//! Surface a: the mission TOML (`Mission::from_toml_str`: parse + validate).
//!
//! Inputs: arbitrary text, and the bundled missions with 1–3 structured mutations (a field
//! deleted, its type swapped, a hostile number: NaN, ±inf, huge, negative, tiny; an unknown key).
//! Properties: no panic; an error names a mutated field (or the field its check is tied to);
//! an accepted mission is finite and in range, validates again and round-trips through TOML.

use super::Violation;
use proptest::prelude::*;
use skyrelay::config::Mission;
use toml::{Table, Value};

/// Every bundled mission (missions/*.toml, tests/data/*.toml).
pub const BUNDLED: &[(&str, &str)] = &[
    (
        "paper-default",
        include_str!("../../missions/paper-default.toml"),
    ),
    (
        "delay-limited",
        include_str!("../../missions/delay-limited.toml"),
    ),
    (
        "delay-tolerant",
        include_str!("../../missions/delay-tolerant.toml"),
    ),
    ("heavy-fog", include_str!("../../missions/heavy-fog.toml")),
    ("light-fog", include_str!("../../missions/light-fog.toml")),
    (
        "moderate-fog",
        include_str!("../../missions/moderate-fog.toml"),
    ),
    (
        "short-flight",
        include_str!("../../missions/short-flight.toml"),
    ),
    ("thin-fog", include_str!("../../missions/thin-fog.toml")),
    ("daemon-fog", include_str!("../data/daemon-fog.toml")),
    (
        "daemon-free-start",
        include_str!("../data/daemon-free-start.toml"),
    ),
    ("daemon-short", include_str!("../data/daemon-short.toml")),
    (
        "daemon-short-px4",
        include_str!("../data/daemon-short-px4.toml"),
    ),
];

/// A value put in place of a field.
#[derive(Debug, Clone)]
pub enum Hostile {
    Float(f64),
    Int(i64),
    Str(String),
    Bool(bool),
    EmptyArray,
    EmptyTable,
}

impl Hostile {
    fn value(&self) -> Value {
        match self {
            Hostile::Float(v) => Value::Float(*v),
            Hostile::Int(v) => Value::Integer(*v),
            Hostile::Str(s) => Value::String(s.clone()),
            Hostile::Bool(b) => Value::Boolean(*b),
            Hostile::EmptyArray => Value::Array(vec![]),
            Hostile::EmptyTable => Value::Table(Table::new()),
        }
    }
}

/// One structured mutation; `path` picks a field by index (modulo the mission's field count).
#[derive(Debug, Clone)]
pub enum Mutation {
    Delete {
        path: usize,
    },
    Set {
        path: usize,
        to: Hostile,
    },
    /// Scale a numeric field (x -1, x 1e6, x 1e-9, ...), keeping its type.
    Scale {
        path: usize,
        by: f64,
    },
    Unknown {
        table: usize,
        key: String,
    },
}

#[derive(Debug, Clone)]
pub enum Input {
    Text(String),
    Mutated {
        base: usize,
        mutations: Vec<Mutation>,
    },
}

pub fn hostile_float() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(f64::MAX),
        Just(-f64::MAX),
        Just(1e300),
        Just(-1.0),
        Just(0.0),
        Just(-0.0),
        Just(f64::MIN_POSITIVE),
        Just(5e-324),
        Just(0.5),
        Just(1e9),
        any::<f64>(),
        -1e6f64..1e6,
    ]
}

fn hostile() -> impl Strategy<Value = Hostile> {
    prop_oneof![
        4 => hostile_float().prop_map(Hostile::Float),
        1 => prop_oneof![Just(i64::MAX), Just(i64::MIN), Just(-1i64), Just(0i64), any::<i64>()]
            .prop_map(Hostile::Int),
        1 => prop_oneof![
            Just(String::new()),
            Just("nan".to_string()),
            Just("delay-limited".to_string()),
            Just("ardupilot".to_string()),
            "\\PC{0,12}",
        ]
        .prop_map(Hostile::Str),
        1 => any::<bool>().prop_map(Hostile::Bool),
        1 => Just(Hostile::EmptyArray),
        1 => Just(Hostile::EmptyTable),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        2 => any::<usize>().prop_map(|path| Mutation::Delete { path }),
        5 => (any::<usize>(), hostile()).prop_map(|(path, to)| Mutation::Set { path, to }),
        2 => (
            any::<usize>(),
            prop_oneof![Just(-1.0), Just(1e6), Just(1e-9), Just(1e300), Just(0.0), Just(1.5)]
        )
            .prop_map(|(path, by)| Mutation::Scale { path, by }),
        1 => (any::<usize>(), "[a-z_]{1,10}").prop_map(|(table, key)| Mutation::Unknown { table, key }),
    ]
}

/// Text that looks like TOML more often than random text does.
fn tomlish() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("[site]\n".to_string()),
        Just("name = \"x\"\n".to_string()),
        Just("source = { lat_deg = 1.0, lon_deg = 2.0, alt_m = 3.0 }\n".to_string()),
        Just("destination = { distance_m = 600.0, bearing_deg = 90.0 }\n".to_string()),
        Just("[vehicle]\n".to_string()),
        Just("v_max_mps = nan\n".to_string()),
        Just("[horizon]\nduration_s = 1e308\nslot_s = 5e-324\n".to_string()),
        Just("[[site]]\n".to_string()),
        Just("=\n".to_string()),
        Just("\"\\u0000\" = 1\n".to_string()),
        "\\PC{0,16}",
    ];
    proptest::collection::vec(token, 0..10).prop_map(|v| v.concat())
}

pub fn strategy() -> BoxedStrategy<Input> {
    prop_oneof![
        1 => "\\PC{0,200}".prop_map(Input::Text),
        1 => tomlish().prop_map(Input::Text),
        6 => (0..BUNDLED.len(), proptest::collection::vec(mutation(), 1..=3))
            .prop_map(|(base, mutations)| Input::Mutated { base, mutations }),
    ]
    .boxed()
}

/// Dotted paths of every leaf (and every table) of `t`.
fn paths(t: &Table, prefix: &str, leaves: &mut Vec<String>, tables: &mut Vec<String>) {
    for (k, v) in t {
        let p = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            Value::Table(sub) => {
                tables.push(p.clone());
                paths(sub, &p, leaves, tables);
            }
            _ => leaves.push(p),
        }
    }
}

fn table_at<'a>(root: &'a mut Table, path: &str) -> Option<&'a mut Table> {
    let mut t = root;
    if path.is_empty() {
        return Some(t);
    }
    for part in path.split('.') {
        t = t.get_mut(part)?.as_table_mut()?;
    }
    Some(t)
}

fn split_last(path: &str) -> (&str, &str) {
    match path.rsplit_once('.') {
        Some((a, b)) => (a, b),
        None => ("", path),
    }
}

/// Applies `m` to `root`; returns the dotted path it touched.
fn apply(root: &mut Table, m: &Mutation) -> Option<String> {
    let (mut leaves, mut tables) = (Vec::new(), Vec::new());
    paths(root, "", &mut leaves, &mut tables);
    let mut all = leaves.clone();
    all.extend(tables.iter().cloned());
    match m {
        Mutation::Delete { path } => {
            let p = all.get(path % all.len().max(1))?.clone();
            let (parent, key) = split_last(&p);
            table_at(root, parent)?.remove(key);
            Some(p)
        }
        Mutation::Set { path, to } => {
            let p = leaves.get(path % leaves.len().max(1))?.clone();
            let (parent, key) = split_last(&p);
            table_at(root, parent)?.insert(key.to_string(), to.value());
            Some(p)
        }
        Mutation::Scale { path, by } => {
            let p = leaves.get(path % leaves.len().max(1))?.clone();
            let (parent, key) = split_last(&p);
            let t = table_at(root, parent)?;
            let v = match t.get(key)? {
                Value::Float(x) => Value::Float(x * by),
                Value::Integer(x) => Value::Integer((*x as f64 * by) as i64),
                _ => return None,
            };
            t.insert(key.to_string(), v);
            Some(p)
        }
        Mutation::Unknown { table, key } => {
            let mut ts = tables.clone();
            ts.push(String::new());
            let parent = ts[table % ts.len()].clone();
            let t = table_at(root, &parent)?;
            if t.contains_key(key) {
                return None;
            }
            t.insert(key.clone(), Value::Integer(1));
            Some(if parent.is_empty() {
                key.clone()
            } else {
                format!("{parent}.{key}")
            })
        }
    }
}

/// Words an error about `path` may name: its own key, or the key its check is tied to.
fn names_for(path: &str) -> Vec<String> {
    let key = split_last(path).1.to_string();
    let mut v = vec![key.clone(), path.to_string()];
    let tied: &[&str] = match key.as_str() {
        "slot_s" => &["duration_s"],
        "duration_s" => &["slot_s"],
        "v_max_mps" => &["vx_mps"],
        "size_bits" => &["initial_bits"],
        "scheme" => &["delay_limit_slots"],
        _ => &[],
    };
    v.extend(tied.iter().map(|s| s.to_string()));
    // Destination is an untagged enum (relative or geodetic): serde names the enum, not the
    // leaf it could not match.
    if path.starts_with("site.destination") {
        v.push("destination".into());
    }
    v
}

/// Invariants every accepted mission must hold, checked independently of `validate`.
pub fn invariants(m: &Mission) -> Result<(), Violation> {
    let bad = |what: String| Err(Violation::property(format!("accepted mission: {what}")));
    if m.name.trim().is_empty() {
        return bad("empty name".into());
    }
    if let Err(e) = m.validate() {
        return bad(format!("validates no longer: {e}"));
    }
    // Every number finite, except the two fields documented to take `inf`.
    let v = Value::try_from(m).map_err(|e| Violation::property(format!("serialise: {e}")))?;
    fn walk(v: &Value, path: &str, out: &mut Vec<String>) {
        match v {
            Value::Float(x) if !x.is_finite() => out.push(format!("{path} = {x}")),
            Value::Table(t) => {
                for (k, x) in t {
                    walk(x, &format!("{path}.{k}"), out);
                }
            }
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(x, &format!("{path}[{i}]"), out);
                }
            }
            _ => {}
        }
    }
    let mut nonfinite = Vec::new();
    walk(&v, "", &mut nonfinite);
    nonfinite.retain(|s| {
        !s.starts_with(".buffer.size_bits =") && !s.starts_with(".site.max_home_distance_m = inf")
    });
    if !nonfinite.is_empty() {
        return bad(format!("non-finite {nonfinite:?}"));
    }
    let s = &m.site;
    let ranges = [
        ("site.source.lat_deg", s.source.lat_deg, -90.0, 90.0),
        ("site.source.lon_deg", s.source.lon_deg, -180.0, 180.0),
        ("site.altitude_m", s.altitude_m, 5e-324, 5000.0),
        ("vehicle.v_max_mps", m.vehicle.v_max_mps, 5e-324, 200.0),
        ("vehicle.a_max_mps2", m.vehicle.a_max_mps2, 5e-324, 100.0),
        ("horizon.slot_s", m.horizon.slot_s, 5e-324, 60.0),
        ("horizon.duration_s", m.horizon.duration_s, 5e-324, 86_400.0),
        ("fso.visibility_km", m.fso.visibility_km, 0.01, 100.0),
        ("destination distance", m.destination_distance_m(), 0.0, 1e7),
        (
            "buffer.initial_bits",
            m.buffer.initial_bits,
            0.0,
            if m.buffer.size_bits.is_finite() {
                m.buffer.size_bits
            } else {
                1e18
            },
        ),
        ("buffer.size_bits", m.buffer.size_bits, 0.0, f64::INFINITY),
    ];
    for (name, x, lo, hi) in ranges {
        if !(x >= lo && x <= hi) {
            return bad(format!("{name} = {x} outside [{lo}, {hi}]"));
        }
    }
    let n = m.slots();
    if !(2..=20_000).contains(&n) {
        return bad(format!("{n} slots"));
    }
    if !m.destination_bearing_deg().is_finite() {
        return bad("bearing not finite".into());
    }
    // The effective mission a re-plan writes must read back as the same mission.
    let text = m.to_toml_string();
    match Mission::from_toml_str(&text) {
        Ok(back) if back == *m => Ok(()),
        Ok(_) => bad("does not round-trip through to_toml_string".into()),
        Err(e) => bad(format!("its own TOML is refused: {e}")),
    }
}

pub fn check(input: &Input) -> Result<(), Violation> {
    let (text, touched) = match input {
        Input::Text(t) => (t.clone(), Vec::new()),
        Input::Mutated { base, mutations } => {
            let mut root: Table = BUNDLED[*base]
                .1
                .parse()
                .map_err(|e| Violation::property(format!("bundled mission unreadable: {e}")))?;
            let touched: Vec<String> = mutations
                .iter()
                .filter_map(|m| apply(&mut root, m))
                .collect();
            match toml::to_string(&root) {
                Ok(t) => (t, touched),
                Err(_) => return Ok(()), // not representable as TOML text: nothing to feed
            }
        }
    };
    match Mission::from_toml_str(&text) {
        Ok(m) => invariants(&m),
        Err(e) => {
            let msg = e.to_string();
            if touched.is_empty() {
                return Ok(());
            }
            let named = touched
                .iter()
                .flat_map(|p| names_for(p))
                .any(|n| msg.contains(&n));
            if named {
                Ok(())
            } else {
                Err(Violation::property(format!(
                    "error does not name a mutated field {touched:?}: {msg}\n--- input ---\n{text}"
                )))
            }
        }
    }
}
