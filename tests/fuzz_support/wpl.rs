//! Surface b: QGC WPL 110 files (`mission::wpl::parse_wpl`).
//!
//! Inputs: arbitrary text and bytes (lossy UTF-8, as `read_file` sees them after decoding),
//! and exports of random item lists (`to_wpl_string`) with line mutations: lines deleted,
//! duplicated, swapped, a column replaced by a hostile token, tabs to spaces, CRLF, a BOM,
//! a cut at any byte. Properties: no panic; an error names its line; every accepted list
//! writes back to a file that reads back to the same list; every list `check_items` accepts
//! round-trips through the writer and the reader.

use super::{same_f32, Violation};
use mavlink::dialects::common::{MavCmd, MavFrame, MavMissionType, MISSION_ITEM_INT_DATA};
use num_traits::FromPrimitive;
use proptest::prelude::*;
use skyrelay::mission::wpl::{check_items, parse_wpl, to_wpl_string};

#[derive(Debug, Clone)]
pub struct ItemSeed {
    pub frame: u32,
    pub command: u32,
    pub params: [f32; 4],
    pub x: i32,
    pub y: i32,
    pub z: f32,
    pub current: u8,
    pub autocontinue: u8,
}

#[derive(Debug, Clone)]
pub enum LineMutation {
    Delete(usize),
    Duplicate(usize),
    Swap(usize, usize),
    Column {
        line: usize,
        column: usize,
        token: String,
    },
    TabsToSpaces,
    Crlf,
    Bom,
    Cut(usize),
    Insert(usize, String),
}

#[derive(Debug, Clone)]
pub enum Input {
    Text(String),
    Bytes(Vec<u8>),
    Export {
        items: Vec<ItemSeed>,
        mutations: Vec<LineMutation>,
    },
}

fn hostile_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        Just(f32::NAN),
        Just(f32::INFINITY),
        Just(f32::MAX),
        Just(f32::MIN),
        Just(f32::MIN_POSITIVE),
        Just(1e-45f32),
        Just(-0.0f32),
        Just(0.0f32),
        any::<f32>(),
        -1e4f32..1e4,
    ]
}

fn hostile_i32() -> impl Strategy<Value = i32> {
    prop_oneof![
        Just(i32::MIN),
        Just(i32::MAX),
        Just(900_000_000),
        Just(-900_000_000),
        Just(1_800_000_000),
        any::<i32>(),
        -900_000_000i32..900_000_000,
    ]
}

fn item_seed() -> impl Strategy<Value = ItemSeed> {
    (
        prop_oneof![0u32..=21, Just(3u32), Just(6u32), Just(1u32), Just(2u32)],
        prop_oneof![
            Just(16u32),
            Just(22u32),
            Just(178u32),
            Just(21u32),
            Just(19u32),
            Just(177u32),
            Just(201u32),
            Just(206u32),
            0u32..700,
        ],
        [hostile_f32(), hostile_f32(), hostile_f32(), hostile_f32()],
        hostile_i32(),
        hostile_i32(),
        hostile_f32(),
        prop_oneof![4 => 0u8..=1, 1 => any::<u8>()],
        prop_oneof![4 => 0u8..=1, 1 => any::<u8>()],
    )
        .prop_map(
            |(frame, command, params, x, y, z, current, autocontinue)| ItemSeed {
                frame,
                command,
                params,
                x,
                y,
                z,
                current,
                autocontinue,
            },
        )
}

fn token() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("nan".to_string()),
        Just("NaN".to_string()),
        Just("-nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("infinity".to_string()),
        Just("1e39".to_string()),
        Just("-3.5e38".to_string()),
        Just("1e400".to_string()),
        Just("1e-50".to_string()),
        Just("-0".to_string()),
        Just("+5".to_string()),
        Just("0x10".to_string()),
        Just("4294967296".to_string()),
        Just("65536".to_string()),
        Just("18446744073709551616".to_string()),
        Just("-1".to_string()),
        Just("91.0".to_string()),
        Just("-180.0000001".to_string()),
        Just("214748.3648".to_string()),
        Just("-214748.3648".to_string()),
        Just("2147483648".to_string()),
        Just("-2147483648".to_string()),
        Just("\u{0661}".to_string()),
        Just(String::new()),
        "\\PC{1,6}",
        any::<f64>().prop_map(|v| format!("{v}")),
        any::<i64>().prop_map(|v| format!("{v}")),
    ]
}

fn line_mutation() -> impl Strategy<Value = LineMutation> {
    prop_oneof![
        1 => any::<usize>().prop_map(LineMutation::Delete),
        1 => any::<usize>().prop_map(LineMutation::Duplicate),
        1 => (any::<usize>(), any::<usize>()).prop_map(|(a, b)| LineMutation::Swap(a, b)),
        4 => (any::<usize>(), 0usize..13, token())
            .prop_map(|(line, column, token)| LineMutation::Column { line, column, token }),
        1 => Just(LineMutation::TabsToSpaces),
        1 => Just(LineMutation::Crlf),
        1 => Just(LineMutation::Bom),
        1 => any::<usize>().prop_map(LineMutation::Cut),
        1 => (any::<usize>(), prop_oneof![Just("# comment".to_string()), Just(String::new()), "\\PC{0,30}"])
            .prop_map(|(i, s)| LineMutation::Insert(i, s)),
    ]
}

pub fn strategy() -> BoxedStrategy<Input> {
    prop_oneof![
        1 => "\\PC{0,300}".prop_map(Input::Text),
        1 => "QGC WPL 110\n[0-9\\t .eE+-]{0,200}".prop_map(Input::Text),
        1 => proptest::collection::vec(any::<u8>(), 0..300).prop_map(Input::Bytes),
        6 => (
            proptest::collection::vec(item_seed(), 0..12),
            proptest::collection::vec(line_mutation(), 0..4)
        )
            .prop_map(|(items, mutations)| Input::Export { items, mutations }),
    ]
    .boxed()
}

pub fn item(seq: usize, s: &ItemSeed) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: s.params[0],
        param2: s.params[1],
        param3: s.params[2],
        param4: s.params[3],
        x: s.x,
        y: s.y,
        z: s.z,
        seq: seq as u16,
        command: MavCmd::from_u32(s.command).unwrap_or(MavCmd::MAV_CMD_NAV_WAYPOINT),
        target_system: 0,
        target_component: 0,
        frame: MavFrame::from_u32(s.frame).unwrap_or(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT),
        current: s.current,
        autocontinue: s.autocontinue,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }
}

/// The file-carried fields equal (NaN == NaN).
pub fn same_item(a: &MISSION_ITEM_INT_DATA, b: &MISSION_ITEM_INT_DATA) -> bool {
    same_f32(a.param1, b.param1)
        && same_f32(a.param2, b.param2)
        && same_f32(a.param3, b.param3)
        && same_f32(a.param4, b.param4)
        && same_f32(a.z, b.z)
        && a.x == b.x
        && a.y == b.y
        && a.seq == b.seq
        && a.command == b.command
        && a.frame == b.frame
        && a.current == b.current
        && a.autocontinue == b.autocontinue
        && a.mission_type == b.mission_type
}

fn mutate(text: &str, muts: &[LineMutation]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut crlf = false;
    let mut bom = false;
    let mut cut = None;
    for m in muts {
        let n = lines.len().max(1);
        match m {
            LineMutation::Delete(i) if !lines.is_empty() => {
                lines.remove(i % n);
            }
            LineMutation::Duplicate(i) if !lines.is_empty() => {
                let l = lines[i % n].clone();
                lines.insert(i % n, l);
            }
            LineMutation::Swap(a, b) if !lines.is_empty() => lines.swap(a % n, b % n),
            LineMutation::Column {
                line,
                column,
                token,
            } if !lines.is_empty() => {
                let l = &mut lines[line % n];
                let mut cols: Vec<String> = l.split('\t').map(str::to_string).collect();
                if *column < cols.len() {
                    cols[*column] = token.clone();
                } else {
                    cols.push(token.clone());
                }
                *l = cols.join("\t");
            }
            LineMutation::TabsToSpaces => {
                for l in &mut lines {
                    *l = l.replace('\t', "   ");
                }
            }
            LineMutation::Crlf => crlf = true,
            LineMutation::Bom => bom = true,
            LineMutation::Cut(at) => cut = Some(*at),
            LineMutation::Insert(i, s) => {
                let at = i % (lines.len() + 1);
                lines.insert(at, s.clone());
            }
            _ => {}
        }
    }
    let mut out = lines.join(if crlf { "\r\n" } else { "\n" });
    out.push('\n');
    if bom {
        out.insert(0, '\u{feff}');
    }
    if let Some(at) = cut {
        let mut at = at % (out.len() + 1);
        while !out.is_char_boundary(at) {
            at -= 1;
        }
        out.truncate(at);
    }
    out
}

fn round_trip(items: &[MISSION_ITEM_INT_DATA], what: &str) -> Result<(), Violation> {
    let text = to_wpl_string(items);
    match parse_wpl(&text) {
        Ok(back) => {
            if back.len() == items.len() && back.iter().zip(items).all(|(a, b)| same_item(a, b)) {
                Ok(())
            } else {
                Err(Violation::property(format!(
                    "{what}: written and read back differs\n--- file ---\n{text}"
                )))
            }
        }
        Err(e) => Err(Violation::property(format!(
            "{what}: the writer's own file is refused: {e}\n--- file ---\n{text}"
        ))),
    }
}

fn parse_checked(text: &str) -> Result<(), Violation> {
    match parse_wpl(text) {
        Ok(items) => {
            for (i, it) in items.iter().enumerate() {
                if usize::from(it.seq) != i {
                    return Err(Violation::property(format!(
                        "item {i} read with seq {}",
                        it.seq
                    )));
                }
            }
            round_trip(&items, "accepted file")
        }
        Err(e) => {
            let msg = e.to_string();
            if msg.contains("line ") {
                Ok(())
            } else {
                Err(Violation::property(format!("error names no line: {msg}")))
            }
        }
    }
}

pub fn check(input: &Input) -> Result<(), Violation> {
    match input {
        Input::Text(t) => parse_checked(t),
        Input::Bytes(b) => parse_checked(&String::from_utf8_lossy(b)),
        Input::Export { items, mutations } => {
            let items: Vec<MISSION_ITEM_INT_DATA> =
                items.iter().enumerate().map(|(i, s)| item(i, s)).collect();
            if check_items(&items).is_ok() {
                round_trip(&items, "a list check_items accepts")?;
            }
            parse_checked(&mutate(&to_wpl_string(&items), mutations))
        }
    }
}
