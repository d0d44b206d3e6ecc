//! QGC WPL 110 files <-> MISSION_ITEM_INT lists.
//!
//! The format (mavlink.io/en/file_formats): a `QGC WPL 110` header line, then one
//! tab-separated line per item:
//! `INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 X/LAT Y/LON Z/ALT AUTOCONTINUE`.
//! Latitude and longitude are decimal degrees; MISSION_ITEM_INT carries them as degE7, so the
//! writer prints them with exactly 7 decimals from the integer (no rounding on the way out) and
//! the reader rounds to the nearest 1e-7°. Line 0 is home for ArduPilot lists (the convention of
//! ArduPilot, MAVProxy and Mission Planner); the writer writes exactly the items it is given, in
//! order, so a file round-trips to the same upload list. NaN parameters are written `nan`.
//!
//! Non-global frames: in MISSION_ITEM_INT, local frames carry x/y as metres·1e4 and
//! `MAV_FRAME_MISSION` items carry param5/6 as plain integers; the file always holds the
//! unscaled values (metres, or the parameter itself).

use mavlink::dialects::common::{MavCmd, MavFrame, MavMissionType, MISSION_ITEM_INT_DATA};
use num_traits::{FromPrimitive, ToPrimitive};
use std::path::Path;

/// The header line every QGC WPL 110 file starts with.
pub(crate) const HEADER: &str = "QGC WPL 110";

/// Why a waypoint file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum WplError {
    #[error("cannot read waypoint file {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write waypoint file {path}: {source}")]
    Write {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("line 1: expected the header {HEADER:?}, found {found:?}")]
    Header { found: String },
    #[error("line {line}: expected 12 tab-separated columns, found {found}")]
    Columns { line: usize, found: usize },
    #[error("line {line}, column {column} ({name}): {message}")]
    Field {
        line: usize,
        column: usize,
        name: &'static str,
        message: String,
    },
    #[error("item {seq}: {message}")]
    Item { seq: usize, message: String },
}

const COLUMNS: [&str; 12] = [
    "index",
    "current",
    "frame",
    "command",
    "param1",
    "param2",
    "param3",
    "param4",
    "x/lat",
    "y/lon",
    "z/alt",
    "autocontinue",
];

/// How MISSION_ITEM_INT encodes x/y in `frame`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum XyScale {
    /// Global frames: degrees · 1e7.
    DegE7,
    /// Local frames: metres · 1e4.
    MetresE4,
    /// Everything else (e.g. MAV_FRAME_MISSION): the parameter as an integer.
    Plain,
}

fn xy_scale(frame: MavFrame) -> XyScale {
    use MavFrame::*;
    #[allow(deprecated)]
    match frame {
        MAV_FRAME_GLOBAL
        | MAV_FRAME_GLOBAL_RELATIVE_ALT
        | MAV_FRAME_GLOBAL_INT
        | MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        | MAV_FRAME_GLOBAL_TERRAIN_ALT
        | MAV_FRAME_GLOBAL_TERRAIN_ALT_INT => XyScale::DegE7,
        MAV_FRAME_LOCAL_NED
        | MAV_FRAME_LOCAL_ENU
        | MAV_FRAME_LOCAL_OFFSET_NED
        | MAV_FRAME_BODY_NED
        | MAV_FRAME_BODY_OFFSET_NED
        | MAV_FRAME_BODY_FRD
        | MAV_FRAME_LOCAL_FRD
        | MAV_FRAME_LOCAL_FLU => XyScale::MetresE4,
        _ => XyScale::Plain,
    }
}

/// Writes an integer scaled by 10^digits as an exact decimal string.
fn fixed_point(v: i32, digits: u32) -> String {
    let scale = 10_i64.pow(digits);
    let v = v as i64;
    let sign = if v < 0 { "-" } else { "" };
    let a = v.unsigned_abs() as i64;
    format!(
        "{sign}{}.{:0width$}",
        a / scale,
        a % scale,
        width = digits as usize
    )
}

fn float_str(v: f32) -> String {
    if v.is_nan() {
        "nan".to_string()
    } else {
        // Shortest representation that reads back to the same f32.
        format!("{v}")
    }
}

fn xy_str(v: i32, scale: XyScale) -> String {
    match scale {
        XyScale::DegE7 => fixed_point(v, 7),
        XyScale::MetresE4 => fixed_point(v, 4),
        XyScale::Plain => format!("{v}"),
    }
}

/// One file line (without the newline) for `item`, written at position `index`.
pub(crate) fn item_line(index: usize, item: &MISSION_ITEM_INT_DATA) -> String {
    let scale = xy_scale(item.frame);
    let cols = [
        index.to_string(),
        item.current.to_string(),
        item.frame.to_u32().unwrap_or(0).to_string(),
        item.command.to_u32().unwrap_or(0).to_string(),
        float_str(item.param1),
        float_str(item.param2),
        float_str(item.param3),
        float_str(item.param4),
        xy_str(item.x, scale),
        xy_str(item.y, scale),
        float_str(item.z),
        item.autocontinue.to_string(),
    ];
    cols.join("\t")
}

/// The whole file text for `items` (header, one line per item, trailing newline).
pub fn to_wpl_string(items: &[MISSION_ITEM_INT_DATA]) -> String {
    let mut s = String::with_capacity(64 + items.len() * 96);
    s.push_str(HEADER);
    s.push('\n');
    for (i, it) in items.iter().enumerate() {
        s.push_str(&item_line(i, it));
        s.push('\n');
    }
    s
}

/// Writes `items` to `path` as QGC WPL 110.
pub fn write_file(path: impl AsRef<Path>, items: &[MISSION_ITEM_INT_DATA]) -> Result<(), WplError> {
    let path = path.as_ref();
    std::fs::write(path, to_wpl_string(items)).map_err(|source| WplError::Write {
        path: path.display().to_string(),
        source,
    })
}

/// Reads a QGC WPL 110 file into a MISSION_ITEM_INT list (seq = position in the file,
/// mission_type MISSION, targets 0: the uploader fills them in).
pub fn read_file(path: impl AsRef<Path>) -> Result<Vec<MISSION_ITEM_INT_DATA>, WplError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| WplError::Read {
        path: path.display().to_string(),
        source,
    })?;
    parse_wpl(&text)
}

struct LineCtx {
    line: usize,
}

impl LineCtx {
    fn err(&self, column: usize, message: impl Into<String>) -> WplError {
        WplError::Field {
            line: self.line,
            column: column + 1,
            name: COLUMNS[column],
            message: message.into(),
        }
    }

    fn uint<T: TryFrom<u64>>(&self, column: usize, s: &str, max: u64) -> Result<T, WplError> {
        let v: u64 = s
            .parse()
            .map_err(|_| self.err(column, format!("{s:?} is not a non-negative integer")))?;
        if v > max {
            return Err(self.err(column, format!("{v} is out of range: allowed [0, {max}]")));
        }
        T::try_from(v).map_err(|_| self.err(column, format!("{v} is out of range")))
    }

    fn float(&self, column: usize, s: &str) -> Result<f64, WplError> {
        let v: f64 = s
            .parse()
            .map_err(|_| self.err(column, format!("{s:?} is not a number")))?;
        Ok(v)
    }

    fn param(&self, column: usize, s: &str) -> Result<f32, WplError> {
        let v = self.float(column, s)?;
        if v.is_nan() {
            return Ok(f32::NAN);
        }
        // Whatever rounds to a finite f32 (the writer's shortest text for f32::MAX,
        // 3.4028235e38, is a little above f32::MAX as f64 and rounds back to it).
        if !v.is_finite() || (v as f32).is_infinite() {
            return Err(self.err(column, format!("{s:?} does not fit a 32-bit float")));
        }
        Ok(v as f32)
    }

    fn xy(&self, column: usize, s: &str, scale: XyScale) -> Result<i32, WplError> {
        let v = self.float(column, s)?;
        if !v.is_finite() {
            return Err(self.err(column, format!("{s:?} must be finite")));
        }
        let (scaled, range) = match scale {
            XyScale::DegE7 => {
                let lim = if column == 8 { 90.0 } else { 180.0 };
                if v.abs() > lim {
                    return Err(self.err(
                        column,
                        format!("{v} degrees is out of range: allowed [-{lim}, {lim}]"),
                    ));
                }
                ((v * 1e7).round(), "degrees")
            }
            XyScale::MetresE4 => ((v * 1e4).round(), "metres"),
            XyScale::Plain => (v.round(), "units"),
        };
        if !(i32::MIN as f64..=i32::MAX as f64).contains(&scaled) {
            return Err(self.err(
                column,
                format!("{v} {range} does not fit MISSION_ITEM_INT's 32-bit field"),
            ));
        }
        Ok(scaled as i32)
    }
}

/// Parses QGC WPL 110 text. Blank lines, `#` comment lines (as pymavlink reads them) and a
/// UTF-8 BOM are ignored; every other line must
/// have the 12 columns (tabs; runs of spaces are accepted as MAVProxy does), and its index must
/// equal its position. Errors name the line (1-based, counting the header) and the column.
pub fn parse_wpl(text: &str) -> Result<Vec<MISSION_ITEM_INT_DATA>, WplError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate();
    let header = lines.next().map(|(_, l)| l.trim()).unwrap_or("");
    if header != HEADER {
        return Err(WplError::Header {
            found: header.chars().take(40).collect(),
        });
    }
    let mut items = Vec::new();
    for (i, raw) in lines {
        let cx = LineCtx { line: i + 1 };
        let raw = raw.trim();
        if raw.is_empty() || raw.starts_with('#') {
            continue;
        }
        let cols: Vec<&str> = raw.split_whitespace().collect();
        if cols.len() != 12 {
            return Err(WplError::Columns {
                line: cx.line,
                found: cols.len(),
            });
        }
        let index: usize = cx.uint(0, cols[0], u16::MAX as u64)?;
        if index != items.len() {
            return Err(cx.err(
                0,
                format!("index {index} out of sequence: expected {}", items.len()),
            ));
        }
        let current: u8 = cx.uint(1, cols[1], 1)?;
        let frame_n: u32 = cx.uint(2, cols[2], u32::MAX as u64)?;
        let frame = MavFrame::from_u32(frame_n)
            .ok_or_else(|| cx.err(2, format!("{frame_n} is not a MAV_FRAME")))?;
        let cmd_n: u32 = cx.uint(3, cols[3], u16::MAX as u64)?;
        let command = MavCmd::from_u32(cmd_n)
            .ok_or_else(|| cx.err(3, format!("{cmd_n} is not a MAV_CMD of the common dialect")))?;
        let scale = xy_scale(frame);
        let z = cx.param(10, cols[10])?;
        let autocontinue: u8 = cx.uint(11, cols[11], 1)?;
        items.push(MISSION_ITEM_INT_DATA {
            param1: cx.param(4, cols[4])?,
            param2: cx.param(5, cols[5])?,
            param3: cx.param(6, cols[6])?,
            param4: cx.param(7, cols[7])?,
            x: cx.xy(8, cols[8], scale)?,
            y: cx.xy(9, cols[9], scale)?,
            z,
            seq: index as u16,
            command,
            target_system: 0,
            target_component: 0,
            frame,
            current,
            autocontinue,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
    }
    Ok(items)
}

/// Checks an item list before it is written or uploaded: seq equals position, coordinates of
/// global items within ±90°/±180°, and at most one item marked current.
pub fn check_items(items: &[MISSION_ITEM_INT_DATA]) -> Result<(), WplError> {
    if items.len() > u16::MAX as usize {
        return Err(WplError::Item {
            seq: items.len(),
            message: format!("{} items: at most {} allowed", items.len(), u16::MAX),
        });
    }
    let mut current = 0;
    for (i, it) in items.iter().enumerate() {
        if it.seq as usize != i {
            return Err(WplError::Item {
                seq: i,
                message: format!("seq field is {}, expected {i}", it.seq),
            });
        }
        if xy_scale(it.frame) == XyScale::DegE7
            && (it.x.unsigned_abs() > 900_000_000 || it.y.unsigned_abs() > 1_800_000_000)
        {
            return Err(WplError::Item {
                seq: i,
                message: format!("latitude/longitude {} / {} degE7 out of range", it.x, it.y),
            });
        }
        // What the reader accepts back (found by tests/fuzz.rs: the writer wrote `inf` and
        // `current` 2, which its own reader refuses): NaN or finite params, flags 0 or 1.
        if [it.param1, it.param2, it.param3, it.param4, it.z]
            .iter()
            .any(|v| v.is_infinite())
        {
            return Err(WplError::Item {
                seq: i,
                message: "an infinite param or z (NaN is allowed, infinity is not)".into(),
            });
        }
        if it.current > 1 || it.autocontinue > 1 {
            return Err(WplError::Item {
                seq: i,
                message: format!(
                    "current = {} and autocontinue = {}: each must be 0 or 1",
                    it.current, it.autocontinue
                ),
            });
        }
        current += usize::from(it.current != 0);
    }
    if current > 1 {
        return Err(WplError::Item {
            seq: 0,
            message: format!("{current} items are marked current: at most 1 allowed"),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn item(
        seq: u16,
        frame: MavFrame,
        command: MavCmd,
        x: i32,
        y: i32,
        z: f32,
    ) -> MISSION_ITEM_INT_DATA {
        MISSION_ITEM_INT_DATA {
            param1: 0.0,
            param2: 0.0,
            param3: 0.0,
            param4: f32::NAN,
            x,
            y,
            z,
            seq,
            command,
            target_system: 0,
            target_component: 0,
            frame,
            current: 0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }
    }

    fn sample() -> Vec<MISSION_ITEM_INT_DATA> {
        let mut home = item(
            0,
            MavFrame::MAV_FRAME_GLOBAL,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            456_950_001,
            -1_188_410_009,
            450.25,
        );
        home.current = 1;
        home.param4 = 0.0;
        let mut speed = item(
            1,
            MavFrame::MAV_FRAME_MISSION,
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            0,
            0,
            0.0,
        );
        speed.param1 = 1.0;
        speed.param2 = 12.345_678;
        speed.param3 = -1.0;
        speed.param4 = 0.0;
        let mut wp = item(
            2,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            -1,
            1_799_999_999,
            100.0,
        );
        wp.param1 = 3.5;
        vec![home, speed, wp]
    }

    fn same(a: &MISSION_ITEM_INT_DATA, b: &MISSION_ITEM_INT_DATA) -> bool {
        let p = |x: f32, y: f32| (x.is_nan() && y.is_nan()) || x == y;
        p(a.param1, b.param1)
            && p(a.param2, b.param2)
            && p(a.param3, b.param3)
            && p(a.param4, b.param4)
            && a.x == b.x
            && a.y == b.y
            && a.z == b.z
            && a.seq == b.seq
            && a.command == b.command
            && a.frame == b.frame
            && a.current == b.current
            && a.autocontinue == b.autocontinue
    }

    #[test]
    fn round_trip_is_exact_including_nan_and_deg_e7() {
        let items = sample();
        let text = to_wpl_string(&items);
        assert!(text.starts_with("QGC WPL 110\n0\t1\t0\t16\t"), "{text}");
        assert!(
            text.contains("45.6950001\t-118.8410009\t450.25\t1"),
            "{text}"
        );
        assert!(text.contains("-0.0000001\t179.9999999"), "{text}");
        assert!(text.contains("\tnan\t"), "{text}");
        let back = parse_wpl(&text).unwrap();
        assert_eq!(back.len(), items.len());
        for (a, b) in items.iter().zip(&back) {
            assert!(same(a, b), "{a:?} != {b:?}");
        }
    }

    #[test]
    fn fixed_point_formats_signs_and_padding() {
        assert_eq!(fixed_point(-1, 7), "-0.0000001");
        assert_eq!(fixed_point(1_234_567_890, 7), "123.4567890");
        assert_eq!(fixed_point(0, 4), "0.0000");
        assert_eq!(fixed_point(i32::MIN, 7), "-214.7483648");
    }

    #[test]
    fn errors_name_line_and_column() {
        let good = to_wpl_string(&sample());
        let bad = good.replace("12.345678", "fast");
        let e = parse_wpl(&bad).unwrap_err().to_string();
        assert!(
            e.contains("line 3") && e.contains("column 6") && e.contains("param2"),
            "{e}"
        );

        let bad = good.replace("179.9999999", "181.0");
        let e = parse_wpl(&bad).unwrap_err().to_string();
        assert!(
            e.contains("line 4") && e.contains("column 10") && e.contains("[-180, 180]"),
            "{e}"
        );

        let bad = good.replacen("\t16\t", "\t9999\t", 1);
        let e = parse_wpl(&bad).unwrap_err().to_string();
        assert!(
            e.contains("line 2") && e.contains("command") && e.contains("9999"),
            "{e}"
        );

        let e = parse_wpl("QGC WPL 120\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("QGC WPL 120"), "{e}");

        let e = parse_wpl("QGC WPL 110\n0\t1\t0\t16\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("found 4"), "{e}");

        let bad = good.replacen("\n2\t", "\n5\t", 1);
        let e = parse_wpl(&bad).unwrap_err().to_string();
        assert!(e.contains("line 4") && e.contains("expected 2"), "{e}");
    }

    #[test]
    fn reads_space_separated_and_blank_lines() {
        let text = "QGC WPL 110\r\n# home\r\n0 1 0 16 0 0 0 0 45.1 8.2 400 1\r\n\r\n1 0 3 16 0 0 0 nan 45.2 8.3 100 1\r\n";
        let items = parse_wpl(text).unwrap();
        assert_eq!(items.len(), 2);
        assert_eq!(items[1].x, 452_000_000);
        assert_eq!(items[1].y, 83_000_000);
        assert!(items[1].param4.is_nan());
    }

    #[test]
    fn check_items_rejects_bad_seq_and_two_current() {
        let mut items = sample();
        assert!(check_items(&items).is_ok());
        items[2].current = 1;
        assert!(check_items(&items)
            .unwrap_err()
            .to_string()
            .contains("2 items are marked current"));
        items[2].current = 0;
        items[1].seq = 7;
        assert!(check_items(&items)
            .unwrap_err()
            .to_string()
            .contains("item 1"));
    }

    #[test]
    fn i32_min_in_local_and_plain_frames_round_trips() {
        // Found by tests/fuzz.rs: the reader refused -2147483648 (|v| > i32::MAX) although
        // the writer writes it for x = i32::MIN (-214748.3648 m in a local frame).
        let items = vec![
            item(
                0,
                MavFrame::MAV_FRAME_LOCAL_NED,
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                i32::MIN,
                i32::MIN,
                1.0,
            ),
            item(
                1,
                MavFrame::MAV_FRAME_MISSION,
                MavCmd::MAV_CMD_DO_CHANGE_SPEED,
                i32::MIN,
                i32::MAX,
                0.0,
            ),
        ];
        let back = parse_wpl(&to_wpl_string(&items)).unwrap();
        assert!(back.iter().zip(&items).all(|(a, b)| same(a, b)), "{back:?}");
        // One unit beyond i32 is still refused.
        let text = to_wpl_string(&items).replace("-2147483648", "-2147483649");
        assert!(parse_wpl(&text).is_err());
    }

    #[test]
    fn check_items_refuses_what_the_reader_would_refuse() {
        // Found by tests/fuzz.rs: these passed check_items, were written, and their own file
        // was refused on reading.
        let mut a = item(
            0,
            MavFrame::MAV_FRAME_GLOBAL,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            0,
            0,
            1.0,
        );
        // Found by tests/fuzz.rs: f32::MAX is written 340282350000000000000000000000000000000
        // and was refused as "does not fit a 32-bit float" on reading.
        a.param1 = f32::MAX;
        a.z = f32::MIN;
        let back = parse_wpl(&to_wpl_string(&[a.clone()])).unwrap();
        assert_eq!((back[0].param1, back[0].z), (f32::MAX, f32::MIN));
        assert!(parse_wpl(
            &to_wpl_string(&[a.clone()])
                .replace("340282350000000000000000000000000000000", "3.5e38")
        )
        .is_err());
        a.param1 = 0.0;
        a.z = 1.0;
        a.param4 = f32::INFINITY;
        assert!(check_items(&[a.clone()]).is_err());
        a.param4 = f32::NAN;
        assert!(check_items(&[a.clone()]).is_ok());
        a.z = f32::NEG_INFINITY;
        assert!(check_items(&[a.clone()]).is_err());
        a.z = 1.0;
        a.current = 2;
        assert!(check_items(&[a.clone()]).is_err());
        a.current = 0;
        a.autocontinue = 2;
        assert!(check_items(&[a]).is_err());
    }
}
