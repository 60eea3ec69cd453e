//! The focal length from the sequence (`vouch eval --focal auto`) on frames the simulated world
//! rendered with a known camera: the pool crawler (`vouch sim --frames-out`), evaluated with a
//! nominal 80° camera where the true one has about 60°.

use std::path::Path;
use std::process::Command;

fn vouch(args: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(args)
        .output()
        .expect("run vouch");
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "vouch {args:?}: {err}");
    err
}

fn eval(ds: &Path, out: &Path, focal: &str) -> (serde_json::Value, String) {
    let err = vouch(&[
        "eval",
        "--dataset",
        &ds.to_string_lossy(),
        "--motion",
        "floor",
        "--detector",
        "mef",
        "--focal",
        focal,
        "--json",
        "--out",
        &out.to_string_lossy(),
    ]);
    let text = std::fs::read_to_string(out.join("summary.json")).expect("summary");
    let j: serde_json::Value = serde_json::from_str(&text).expect("json");
    (j["results"][0].clone(), err)
}

#[test]
fn a_rendered_pool_sequence_gives_its_focal_length() {
    let dir = std::env::temp_dir().join(format!("vouch-selfcal-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let ds = dir.join("ds");
    vouch(&[
        "sim",
        "--config",
        "configs/companion/sim-forward-vo-rotation.toml",
        "--mission",
        "configs/missions/pool-crawler.toml",
        "--texture-m-per-px",
        "0.001",
        "--snr-db",
        "20",
        "--blur-px",
        "1",
        "--seed",
        "3",
        "--frames-out",
        &ds.to_string_lossy(),
        "--out",
        &dir.join("sim").to_string_lossy(),
        "--json",
    ]);
    let truth: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(ds.join("camera_truth.json")).expect("truth"),
    )
    .expect("json");
    let f_true = truth["focal_px"].as_f64().expect("focal");
    // writing into a dataset that has frames is refused
    let again = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["sim", "--mission", "delivery", "--frames-out"])
        .arg(&ds)
        .arg("--out")
        .arg(dir.join("sim2"))
        .output()
        .expect("run");
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));

    let (auto, err) = eval(&ds, &dir.join("auto"), "auto");
    let focal = &auto["focal"];
    assert_eq!(focal["source"], "self-calibration", "{focal}\n{err}");
    assert!(err.contains("focal length from the sequence"), "{err}");
    let f = focal["focal_px"].as_f64().expect("estimate");
    let u = focal["u_rel"].as_f64().expect("u");
    let rel = f / f_true - 1.0;
    println!(
        "focal {f:.1} px, truth {f_true:.1} px: {:.2} % (u {:.2} %)",
        100.0 * rel,
        100.0 * u
    );
    // the nominal camera is 32 % off; the estimate within 2 u of the truth, u a few per cent
    assert!(rel.abs() <= 2.0 * u, "{focal}");
    assert!(u < 0.03, "{focal}");
    assert!(
        focal["rms_px"].as_f64().expect("rms")
            < 1.5 * focal["homography_rms_px"].as_f64().expect("h")
    );

    // the trajectory with it against the nominal camera's (measured on seed 3: see
    // docs/underwater.md): the turns come out right
    let (nominal, _) = eval(&ds, &dir.join("nominal"), "nominal");
    assert_eq!(nominal["focal"]["source"], "nominal");
    let (a, n) = (
        auto["ate_sim2_m"].as_f64().expect("ate"),
        nominal["ate_sim2_m"].as_f64().expect("ate"),
    );
    println!("ATE Sim(2): self-calibrated {a:.4} m, nominal {n:.4} m");
    assert!(a < n / 3.0, "self-calibrated {a} m vs nominal {n} m");

    // the same fit as a calibration to configure: `vouch calibrate --sequence`
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["calibrate", "--json", "--sequence"])
        .arg(&ds)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let (fc, uc) = (
        c["focal_px"].as_f64().expect("focal"),
        c["u_focal_rel"].as_f64().expect("u"),
    );
    assert!((fc / f_true - 1.0).abs() <= 2.0 * uc, "{c}");
    let toml = c["toml"].as_str().expect("toml");
    assert!(
        toml.contains("focal_px = ") && toml.contains("u_focal_rel = "),
        "{toml}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
