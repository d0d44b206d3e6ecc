//! Vehicle parameter files, so a dry run can check a plan against a vehicle's own parameters
//! without a link to it (`run --dry-run --params FILE`): the limits and mission kinematics that
//! `run` would read over MAVLink ([`crate::mission::limits::param_names`]).
//!
//! Formats, told apart per line (`#` starts a comment, blank lines are skipped):
//! - MAVProxy / ArduPilot `.parm`: `NAME VALUE` (spaces or tabs);
//! - Mission Planner `.param`: `NAME,VALUE`;
//! - QGroundControl `.params`: `VEHICLE<TAB>COMPONENT<TAB>NAME<TAB>VALUE<TAB>TYPE`.
//!
//! Values are the parameters' own (decoded) values: PX4's integer-in-float encoding is a
//! MAVLink matter, not a file one. Pure: [`parse`] does no I/O.

use std::collections::BTreeMap;
use std::path::Path;

/// The longest parameter name MAVLink carries (PARAM_VALUE.param_id).
const NAME_MAX: usize = 16;

/// Why a parameter file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ParamFileError {
    #[error("cannot read parameter file {path}: {err}")]
    Io { path: String, err: std::io::Error },
    #[error("line {line}: {reason}: {text:?}")]
    Line {
        line: usize,
        text: String,
        reason: String,
    },
    #[error("no parameters in the file")]
    Empty,
}

/// Reads `path` with [`parse`]; errors name the file.
pub fn load(path: &Path) -> Result<BTreeMap<String, f64>, ParamFileError> {
    let text = std::fs::read_to_string(path).map_err(|err| ParamFileError::Io {
        path: path.display().to_string(),
        err,
    })?;
    parse(&text)
}

/// Name → value for every parameter line. A line in none of the formats, a name that is not
/// 1–16 of A–Z, 0–9 and _, a value that is not a finite number, or a name given twice, is an
/// error naming the line.
pub fn parse(text: &str) -> Result<BTreeMap<String, f64>, ParamFileError> {
    let mut out = BTreeMap::new();
    let mut first_line: BTreeMap<String, usize> = BTreeMap::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let body = raw.split('#').next().unwrap_or("").trim();
        if body.is_empty() {
            continue;
        }
        let bad = |reason: String| ParamFileError::Line {
            line,
            text: raw.to_string(),
            reason,
        };
        let fields: Vec<&str> = body
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|f| !f.is_empty())
            .collect();
        let (name, value) = match fields.as_slice() {
            [name, value] => (*name, *value),
            [vehicle, component, name, value, _type]
                if vehicle.parse::<u8>().is_ok() && component.parse::<u8>().is_ok() =>
            {
                (*name, *value)
            }
            _ => {
                return Err(bad("expected NAME VALUE, NAME,VALUE or QGroundControl's \
                     VEHICLE COMPONENT NAME VALUE TYPE"
                    .into()))
            }
        };
        let name_ok = (1..=NAME_MAX).contains(&name.len())
            && name
                .bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_');
        if !name_ok {
            return Err(bad(format!(
                "parameter name {name:?} is not 1–{NAME_MAX} characters of A–Z, 0–9 and _"
            )));
        }
        let v: f64 = value
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .ok_or_else(|| bad(format!("value of {name} {value:?} is not a finite number")))?;
        if let Some(prev) = first_line.insert(name.to_string(), line) {
            return Err(bad(format!("{name} given twice (first on line {prev})")));
        }
        out.insert(name.to_string(), v);
    }
    if out.is_empty() {
        return Err(ParamFileError::Empty);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_three_formats_and_skips_comments() {
        let mavproxy = "# ArduCopter\nWPNAV_SPEED     1000\nWPNAV_ACCEL\t250.5 # cm/s/s\n\n";
        let mp = "WPNAV_SPEED,1000\r\nWPNAV_ACCEL,250.5\r\n";
        let qgc =
            "# Onboard parameters for Vehicle 1\n#\n# Vehicle-Id Component-Id Name Value Type\n\
                   1\t1\tWPNAV_SPEED\t1000\t9\n1\t1\tWPNAV_ACCEL\t250.5\t9\n";
        for text in [mavproxy, mp, qgc] {
            let p = parse(text).unwrap();
            assert_eq!(p.len(), 2, "{text:?}");
            assert_eq!(p["WPNAV_SPEED"], 1000.0);
            assert_eq!(p["WPNAV_ACCEL"], 250.5);
        }
    }

    #[test]
    fn errors_name_the_line_and_what_is_wrong() {
        let cases = [
            ("A 1\nWPNAV_SPEED\n", 2, "expected NAME VALUE"),
            ("WPNAV_SPEED ten\n", 1, "not a finite number"),
            ("WPNAV_SPEED NaN\n", 1, "not a finite number"),
            ("wpnav_speed 1000\n", 1, "A–Z"),
            ("THIS_NAME_IS_TOO_LONG 1\n", 1, "1–16"),
            ("X 1\nY 2\nX 3\n", 3, "X given twice (first on line 1)"),
            ("1\t1\tX\t2\n", 1, "expected NAME VALUE"),
        ];
        for (text, line, what) in cases {
            let e = parse(text).unwrap_err();
            match &e {
                ParamFileError::Line { line: l, .. } => assert_eq!(*l, line, "{text:?}: {e}"),
                other => panic!("{text:?}: {other}"),
            }
            assert!(e.to_string().contains(what), "{text:?}: {e}");
        }
        assert!(matches!(parse("# nothing\n\n"), Err(ParamFileError::Empty)));
    }
}
