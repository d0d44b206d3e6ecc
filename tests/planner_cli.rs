//! `skyrelay plan` end to end: the summary, `--json`, `--out plan.json`, `--scheme`.

use std::process::Command;

fn skyrelay() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skyrelay"))
}

fn mission_path() -> String {
    format!("{}/missions/paper-default.toml", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn plan_json_summary_and_plan_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plan.json");
    let o = skyrelay()
        .args([
            "plan",
            &mission_path(),
            "--scheme",
            "static",
            "--json",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let obj = s.as_object().unwrap();
    let mut keys: Vec<&str> = obj.keys().map(|k| k.as_str()).collect();
    keys.sort();
    assert_eq!(
        keys,
        [
            "avg_delay_slots",
            "avg_throughput_bps",
            "coarse_factor",
            "converged",
            "iterations",
            "scheme",
            "solve_ms"
        ]
    );
    assert_eq!(obj["converged"], true);
    assert_eq!(obj["scheme"], "static");
    let thr = obj["avg_throughput_bps"].as_f64().unwrap();
    assert!((thr / 2.0203e7 - 1.0).abs() < 5e-3, "{thr}");
    assert_eq!(obj["iterations"], 0);

    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let slots = plan["slots"].as_array().unwrap();
    assert_eq!(slots.len(), 202);
    let want = [
        "n",
        "t_s",
        "x_m",
        "y_m",
        "vx_mps",
        "vy_mps",
        "ax_mps2",
        "ay_mps2",
        "r_fso_bps",
        "r_rf_bps",
        "c_sr_bps",
        "c_rd_bps",
        "queue_bits",
    ];
    for k in want {
        assert!(slots[7].get(k).is_some(), "slot key {k}");
    }
    assert!(plan.get("parameters").is_some() && plan.get("convergence").is_some());
    assert_eq!(plan["summary"]["scheme"], "static");
}

#[test]
fn plan_text_summary_for_the_sca() {
    let o = skyrelay()
        .args(["plan", &mission_path(), "--scheme", "delay-tolerant"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    for k in [
        "scheme",
        "delay-tolerant",
        "avg throughput",
        "bit/s",
        "avg delay",
        "SCA iterations",
        "converged           yes",
        "solve time",
    ] {
        assert!(text.contains(k), "{k} missing in:\n{text}");
    }
}

/// `--json --verbose` lists every SCA start (name, iterations, exact score, pruned, converged,
/// best) and plan.json carries the same records; exactly one start is the kept one and its
/// score is the plan's.
#[test]
fn plan_json_verbose_lists_every_start() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plan.json");
    let o = skyrelay()
        .args(["plan", &mission_path(), "--json", "--verbose", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["converged"], true);
    // N = 200 with L_req = 5: the coarse stage at 2 s slots (the delay limit keeps 2.5 of them),
    // after a pre-stage at 3 s slots (1.67 of them); coarse_factor is the coarsest level.
    assert_eq!(s["coarse_factor"], 3);
    let starts = s["starts"].as_array().expect("starts");
    assert!(starts.len() >= 4, "{starts:?}");
    let mut names = Vec::new();
    for r in starts {
        for k in [
            "name",
            "iterations",
            "coarse_iterations",
            "exact_bps",
            "pruned",
            "converged",
            "best",
        ] {
            assert!(r.get(k).is_some(), "start key {k} in {r}");
        }
        names.push(r["name"].as_str().unwrap().to_string());
        // A start stopped early has no exact score and did not converge.
        if r["pruned"] == true {
            assert!(r["exact_bps"].is_null() && r["converged"] == false, "{r}");
        }
    }
    assert!(names.iter().any(|n| n == "hover"), "{names:?}");
    let best: Vec<_> = starts.iter().filter(|r| r["best"] == true).collect();
    assert_eq!(best.len(), 1);
    assert_eq!(best[0]["exact_bps"], s["avg_throughput_bps"]);
    assert_eq!(best[0]["iterations"], s["iterations"]);
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(plan["summary"]["starts"], s["starts"]);
    assert_eq!(plan["summary"]["converged"], true);
}

/// A plan cut off at max_iterations while still improving says so: `converged` false in the
/// JSON summary and plan.json, "converged NO" in the text, and a warning on stderr.
#[test]
fn unconverged_plan_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("m.toml");
    let text = std::fs::read_to_string(mission_path())
        .unwrap()
        .replace("max_iterations = 100", "max_iterations = 2");
    std::fs::write(&m, text).unwrap();
    let out = dir.path().join("plan.json");
    let o = skyrelay()
        .arg("plan")
        .arg(&m)
        .args(["--json", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["converged"], false);
    assert_eq!(s["iterations"], 2);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("did not converge") && err.contains("planner.max_iterations"),
        "{err}"
    );
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(plan["summary"]["converged"], false);
    let o = skyrelay().arg("plan").arg(&m).output().unwrap();
    assert!(String::from_utf8_lossy(&o.stdout).contains("converged           NO"));
}

#[test]
fn plan_reports_bad_scheme_and_bad_file() {
    let o = skyrelay()
        .args(["plan", &mission_path(), "--scheme", "hover"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("delay-limited | delay-tolerant"));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(mission_path())
        .unwrap()
        .replace("v_max_mps = 50.0", "v_max_mps = -3.0");
    std::fs::write(&bad, text).unwrap();
    let o = skyrelay().arg("plan").arg(&bad).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("vehicle.v_max_mps") && err.contains("-3"),
        "{err}"
    );
}
