//! Helpers shared by the export tests: the Python test peer and synthetic plans.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

/// The Python interpreter of the test venv: env SKYRELAY_PYTHON, else sitl/.venv/bin/python.
/// Panics with a clear message when neither exists (run `bash scripts/test.sh` once).
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("SKYRELAY_PYTHON") {
        return PathBuf::from(p);
    }
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("sitl/.venv/bin/python");
    assert!(
        p.exists(),
        "no Python test peer: set SKYRELAY_PYTHON or run `bash scripts/test.sh` to create {}",
        p.display()
    );
    p
}

/// Runs a Python snippet with `args`, returns its stdout; panics with stderr on failure.
pub fn run_python(code: &str, args: &[&str]) -> String {
    let out = Command::new(python())
        .arg("-c")
        .arg(code)
        .args(args)
        .env("MAVLINK20", "1")
        .output()
        .expect("cannot start the Python test peer");
    assert!(
        out.status.success(),
        "python failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("python printed non-UTF-8")
}

/// One item as pymavlink's `mavwp.MAVWPLoader` loaded it.
#[derive(Debug, serde::Deserialize)]
pub struct PyItem {
    pub seq: u32,
    pub frame: u32,
    pub command: u32,
    pub current: u32,
    pub autocontinue: u32,
    /// param1..4, `None` for NaN.
    pub params: [Option<f64>; 4],
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// Loads a .waypoints file with pymavlink's MAVWPLoader.
pub fn mavwp_load(path: &std::path::Path) -> Vec<PyItem> {
    const CODE: &str = r#"
import json, math, sys
from pymavlink import mavwp
w = mavwp.MAVWPLoader()
n = w.load(sys.argv[1])
nan = lambda v: None if math.isnan(v) else v
out = [dict(seq=p.seq, frame=p.frame, command=p.command, current=p.current,
            autocontinue=p.autocontinue,
            params=[nan(p.param1), nan(p.param2), nan(p.param3), nan(p.param4)],
            x=p.x, y=p.y, z=p.z) for p in (w.wp(i) for i in range(w.count()))]
assert n == len(out)
print(json.dumps(out))
"#;
    let text = run_python(CODE, &[path.to_str().expect("utf-8 path")]);
    serde_json::from_str(&text).expect("pymavlink output is JSON")
}
