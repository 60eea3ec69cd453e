//! `vouch bench frontend` on a folder of rendered frames: the report a script reads (JSON keys,
//! every stage timed), and clear errors for a bad folder.
//! Times are reported, never asserted against a target (the machine is shared).

mod common;

use common::*;
use nalgebra::Vector3;
use opencv::core::Vector;
use std::process::Command;
use vouch::core::Attitude;

#[test]
fn frontend_bench_reports_per_stage_times() {
    let dir = std::env::temp_dir().join(format!("vouch-bench-fe-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let tex = caliterra(0.05);
    let scene = Scene::new(&tex, 640, 480, 554.0);
    for k in 0..6 {
        let img = scene.render(
            Vector3::new(0.4 * f64::from(k), 0.2 * f64::from(k), -50.0),
            Attitude::from_deg(0.0, 0.0, 0.5 * f64::from(k)),
        );
        opencv::imgcodecs::imwrite(
            dir.join(format!("f{k}.png")).to_str().expect("path"),
            &img,
            &Vector::new(),
        )
        .expect("write");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["bench", "frontend", "--passes", "2", "--json", "--frames"])
        .arg(&dir)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j["frames"], 6);
    assert_eq!(j["failed"], 0);
    assert_eq!(j["opencv_threads"], 1);
    assert_eq!(
        (j["width_px"].as_i64(), j["height_px"].as_i64()),
        (Some(640), Some(480))
    );
    let ms = j["ms_median"].as_f64().expect("ms_median");
    let p90 = j["ms_p90"].as_f64().expect("ms_p90");
    assert!(ms > 0.0 && p90 >= ms, "{j}");
    for k in ["load_ms_median", "associate_ms_median"] {
        let v = j[k].as_f64().expect("stage");
        assert!(v.is_finite() && v > 0.0, "{k}: {j}");
    }
    // the derivatives are part of the tracking stage
    let d = j["derivatives_ms_median"].as_f64().expect("derivatives");
    let a = j["associate_ms_median"].as_f64().expect("associate");
    assert!(d.is_finite() && d > 0.0 && d < a, "{j}");
    // track and replenish: the tracks of a smooth sequence carry on, so detection (which the
    // first frame always runs) is skipped on some later frames, and both kinds are timed
    let v = j["detect_ms_median"].as_f64().expect("detect");
    assert!(v.is_finite() && v >= 0.0, "{j}");
    let detected = j["detection_frames"].as_u64().expect("detection_frames");
    assert!(detected < 5, "detection on every frame: {j}");
    assert!(j["tracked_frame_ms_median"].as_f64().is_some(), "{j}");
    let pairs = j["pairs"].as_array().expect("pairs");
    assert_eq!(pairs.len(), 5, "{j}");
    assert_eq!(
        (pairs[0]["prev"].as_u64(), pairs[0]["cur"].as_u64()),
        (Some(0), Some(1))
    );
    // with replenishing off, every frame detects
    let cfg = dir.join("detect-always.toml");
    std::fs::write(&cfg, "[frontend]\nreplenish_below = 0.0\n").expect("cfg");
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["bench", "frontend", "--passes", "1", "--json", "--config"])
        .arg(&cfg)
        .arg("--frames")
        .arg(&dir)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j["detection_frames"], 5, "{j}");
    std::fs::remove_file(&cfg).expect("rm");
    assert!(
        j["residual_px_median"].as_f64().expect("residual") < 1.0,
        "{j}"
    );
    // one frame is not a sequence
    for f in 1..6 {
        std::fs::remove_file(dir.join(format!("f{f}.png"))).expect("rm");
    }
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["bench", "frontend", "--frames"])
        .arg(&dir)
        .output()
        .expect("run");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("a pair needs two"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// `vouch bench forward` on real underwater colour frames (the first 10 of SUBVO part 1): the
/// forward tracker's report (every stage timed, eq 2.17 among them), and the errors.
#[test]
fn forward_bench_reports_per_stage_times_on_real_frames() {
    let dir = std::env::temp_dir().join(format!("vouch-bench-fw-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    let mut src: Vec<_> = std::fs::read_dir(shared_data("subvo-part1").join("images"))
        .expect("SUBVO images")
        .map(|e| e.expect("entry").path())
        .collect();
    src.sort();
    for f in src.iter().take(10) {
        std::fs::copy(f, dir.join(f.file_name().expect("name"))).expect("copy");
    }
    let bench = |extra: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
            .args(["bench", "forward", "--passes", "1", "--json", "--frames"])
            .arg(&dir)
            .args(extra)
            .output()
            .expect("run");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice::<serde_json::Value>(&o.stdout).expect("json")
    };
    let j = bench(&["--camera-tilt-deg", "30"]);
    assert_eq!(j["frames"], 10);
    assert_eq!(j["failed"], 0, "{j}");
    assert_eq!(j["opencv_threads"], 1);
    assert_eq!(
        (j["width_px"].as_u64(), j["height_px"].as_u64()),
        (Some(640), Some(360))
    );
    assert_eq!(j["detect_width_px"], 320);
    let ms = j["ms_median"].as_f64().expect("ms_median");
    let p90 = j["ms_p90"].as_f64().expect("ms_p90");
    assert!(ms > 0.0 && p90 >= ms, "{j}");
    let st = &j["stage_ms_median"];
    for k in ["preprocess", "load", "associate", "model"] {
        let v = st[k].as_f64().expect("stage");
        assert!(v.is_finite() && v > 0.0, "{k}: {j}");
    }
    assert!(st["detect"].as_f64().expect("detect") >= 0.0, "{j}");
    // the preprocessing is part of the load stage
    assert!(st["preprocess"].as_f64() <= st["load"].as_f64(), "{j}");
    assert!(j["detection_frames"].as_u64().expect("detection_frames") >= 1);
    // without eq 2.17 nothing is timed for it
    let j = bench(&["--camera-tilt-deg", "30", "--no-preprocess"]);
    assert_eq!(j["stage_ms_median"]["preprocess"], 0.0, "{j}");
    assert_eq!(j["preprocess"], false);
    // detection on a few pixels, or a tilt that is no angle below the floor: usage errors
    for bad in [["--detect-width-px", "5"], ["--camera-tilt-deg", "120"]] {
        let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
            .args(["bench", "forward", "--frames"])
            .arg(&dir)
            .args(bad)
            .output()
            .expect("run");
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(bad[0]),
            "{bad:?}"
        );
    }
    // an empty folder is a usage error that says what it needs
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).expect("dir");
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["bench", "forward", "--frames"])
        .arg(&empty)
        .output()
        .expect("run");
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("--frames"));
    let _ = std::fs::remove_dir_all(&dir);
}
