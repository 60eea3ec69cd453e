//! `vouch characterize` (Table 2.4 procedure) gives finite Type A values inside the search
//! radius, and "n.a." when keypoints cannot be found often enough.

use std::process::Command;

fn run(extra: &[&str]) -> serde_json::Value {
    let out =
        std::env::temp_dir().join(format!("vouch-char-{}-{}", std::process::id(), extra.len()));
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "characterize",
            "--copies",
            "20",
            "--detectors",
            "mef,orb",
            "--out",
        ])
        .arg(&out)
        .args(extra)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j = serde_json::from_str(
        &std::fs::read_to_string(out.join("characterize.json")).expect("json"),
    )
    .expect("parse");
    let _ = std::fs::remove_dir_all(&out);
    j
}

#[test]
fn type_a_values_and_not_available() {
    let j = run(&[]);
    for d in j["detectors"].as_array().expect("list") {
        let (ue, un) = (
            d["u_eps_px"].as_f64().expect("u_eps"),
            d["u_eta_px"].as_f64().expect("u_eta"),
        );
        assert!(ue > 0.0 && ue < 5.0 && un > 0.0 && un < 5.0, "{d}");
        assert!(d["keypoints"].as_u64().expect("n") >= 10, "{d}");
    }
    // a featureless image: no keypoint to find again → n.a.
    let flat = std::env::temp_dir().join(format!("vouch-char-flat-{}.png", std::process::id()));
    let m = opencv::core::Mat::new_rows_cols_with_default(
        240,
        320,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(120.0),
    )
    .expect("mat");
    opencv::imgcodecs::imwrite_def(flat.to_str().expect("utf8"), &m).expect("write");
    let j = run(&["--image", flat.to_str().expect("utf8")]);
    for d in j["detectors"].as_array().expect("list") {
        assert!(d["u_eps_px"].is_null() && d["keypoints"] == 0, "{d}");
    }
    let _ = std::fs::remove_file(&flat);
}
