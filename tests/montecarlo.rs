//! `vouch montecarlo` as a script uses it: summary keys at the top level, plots, and resuming
//! without flying finished flights again.

use std::process::Command;

#[test]
fn montecarlo_writes_summary_and_resumes() {
    let out = std::env::temp_dir().join(format!("vouch-mc-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = || {
        Command::new(env!("CARGO_BIN_EXE_vouch"))
            .args([
                "montecarlo",
                "--flights",
                "2",
                "--detectors",
                "mef",
                "--lighting",
                "noon",
                "--jobs",
                "2",
                "--out",
            ])
            .arg(&out)
            .output()
            .expect("run vouch")
    };
    let first = run();
    let err = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{err}");
    assert!(err.contains("0 already done, 2 to fly"), "{err}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    for k in [
        "coverage_k2",
        "nees_mean",
        "coverage_k1",
        "coverage_k3",
        "nees_final_interval_95",
    ] {
        assert!(!s[k].is_null(), "summary.json lacks {k}: {s}");
    }
    let c2 = s["coverage_k2"].as_f64().expect("number");
    assert!((0.0..=1.0).contains(&c2));
    assert!(out.join("drift_boxplot.png").exists() && out.join("uncertainty_growth.png").exists());
    // resume: nothing to fly; remove one flight and only that one is flown again
    let again = run();
    assert!(String::from_utf8_lossy(&again.stderr).contains("2 already done, 0 to fly"));
    let one = std::fs::read_dir(out.join("flights"))
        .expect("flights")
        .next()
        .expect("a flight")
        .expect("entry")
        .path();
    std::fs::remove_file(&one).expect("remove");
    let third = run();
    assert!(String::from_utf8_lossy(&third.stderr).contains("1 already done, 1 to fly"));
    // a corrupt flight file is an error that says what to do, not a panic
    std::fs::write(&one, b"{ not json").expect("write");
    let bad = run();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("delete it to fly again"));
    let _ = std::fs::remove_dir_all(&out);
}
