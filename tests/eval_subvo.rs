//! `vouch eval` on the real SUBVO frames: the dataset reader, the calibration check (SUBVO's file
//! is implausible and must be rejected with its numbers), the essential-matrix pipeline, and a
//! regression bound on its error.

mod common;

use std::process::Command;

#[test]
fn subvo_eval_rejects_the_calibration_and_tracks_the_crawler() {
    let ds = common::shared_data("subvo-part1");
    let out = std::env::temp_dir().join(format!("vouch-eval-{}", std::process::id()));
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "eval",
            "--detector",
            "orb",
            "--stride",
            "2",
            "--json",
            "--dataset",
        ])
        .arg(&ds)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("calibration rejected: horizontal field of view 5.8°"),
        "{err}"
    );
    assert!(err.contains("radial distortion"), "{err}");
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let r = &j["results"][0];
    assert_eq!(r["frames"], 55);
    assert_eq!(r["failed_pairs"], 0);
    let rmse = r["rmse_m"].as_f64().expect("rmse");
    // measured 0.28 m at stride 2 (0.24 m at stride 1); without the sign prior 0.6 m — a
    // regression back to random translation signs fails this
    assert!(rmse < 0.4, "RMSE {rmse} m");
    assert!(out.join("trajectory_orb.csv").exists());
    // a count mismatch is a clear error
    let bad = std::env::temp_dir().join(format!("vouch-eval-bad-{}", std::process::id()));
    std::fs::create_dir_all(bad.join("images")).expect("dir");
    for f in ["frame_a.jpg", "frame_b.jpg", "frame_c.jpg"] {
        std::fs::copy(
            ds.join("images/frame_00_00_21.000.jpg"),
            bad.join("images").join(f),
        )
        .expect("copy");
    }
    std::fs::write(bad.join("gt1.csv"), "X,Z\n0,0\n1,1\n").expect("gt");
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["eval", "--dataset"])
        .arg(&bad)
        .output()
        .expect("run");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("2 ground-truth rows for 3 images"));
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&bad);
}
