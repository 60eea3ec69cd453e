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

#[test]
fn mixed_conditions_over_real_photos_are_drawn_per_flight_and_recorded() {
    let out = std::env::temp_dir().join(format!("vouch-mc-mixed-{}", std::process::id()));
    let tex = out.join("textures");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&tex).expect("dir");
    for f in ["0009_IMG_0455.jpg", "0089_IMG_0535.jpg"] {
        let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../shared/data/real/seneca_swinglet/images")
            .join(f);
        std::fs::copy(&src, tex.join(f)).expect("copy a real photo");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "montecarlo",
            "--flights",
            "3",
            "--conditions",
            "mixed",
            "--textures",
        ])
        .arg(&tex)
        .args(["--jobs", "2", "--out"])
        .arg(&out)
        .output()
        .expect("run vouch");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(s["conditions"], "mixed");
    let f = s["failed_pairs_fraction"]
        .as_f64()
        .expect("failed_pairs_fraction");
    assert!((0.0..=1.0).contains(&f), "{f}");
    assert!(s["groups"]["mef/mixed"].is_object(), "{s}");
    // each flight records the photo it flew over and what it drew; the draws differ
    let mut draws = Vec::new();
    for e in std::fs::read_dir(out.join("flights")).expect("flights") {
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(e.expect("entry").path()).expect("read"))
                .expect("json");
        let t = r["texture"].as_str().expect("texture");
        assert!(t.ends_with(".jpg"), "{t}");
        let m = &r["mixed"];
        let snr = m["snr_db"].as_f64().expect("snr");
        let blur = m["blur_px"].as_f64().expect("blur");
        assert!(
            (10.0..40.0).contains(&snr) && (0.0..2.0).contains(&blur),
            "{m}"
        );
        draws.push(snr);
    }
    assert_eq!(draws.len(), 3);
    assert!(draws.windows(2).all(|w| w[0] != w[1]), "{draws:?}");
    let _ = std::fs::remove_dir_all(&out);
}
