//! The command line as a script uses it: JSON out, clear errors and exit codes.

mod common;

use std::process::Command;

fn vouch() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vouch"))
}

fn tmpdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("vouch-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

#[test]
fn model_recursive_reproduces_figure_2_7() {
    let out = vouch()
        .args([
            "model",
            "recursive",
            "--focal-mm",
            "24",
            "--pixel-um",
            "21.8",
            "--altitude-m",
            "50",
            "--u0-m",
            "0.1",
        ])
        .args(["--u-dp-px", "10", "--steps", "20", "--k", "3", "--json"])
        .output()
        .expect("run vouch");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    let arr = v.as_array().expect("array");
    assert_eq!(arr.len(), 21);
    let last = &arr[20];
    assert_eq!(last["step"], 20);
    let big_u = last["U_m"].as_f64().expect("U_m");
    assert!(
        big_u > 5.0 && (big_u - 6.1007).abs() < 1e-3,
        "U after 20 = {big_u}"
    );
}

#[test]
fn pair_json_on_rendered_images() {
    use opencv::imgcodecs;
    let dir = tmpdir("pair");
    let scene = common::Scene::new(&common::caliterra(0.08), 640, 480, 554.0);
    let att = vouch::core::Attitude::from_deg(0.0, 0.0, 0.0);
    let a = scene.render(nalgebra::Vector3::new(0.0, 0.0, -50.0), att);
    let b = scene.render(nalgebra::Vector3::new(2.0, 1.5, -50.0), att);
    let (pa, pb) = (dir.join("a.png"), dir.join("b.png"));
    imgcodecs::imwrite_def(pa.to_str().expect("utf8"), &a).expect("write a");
    imgcodecs::imwrite_def(pb.to_str().expect("utf8"), &b).expect("write b");
    for model in ["attitude", "nadir"] {
        let out = vouch()
            .args([
                "pair",
                "--a",
                pa.to_str().expect("p"),
                "--b",
                pb.to_str().expect("p"),
                "--altitude-m",
                "50",
            ])
            .args([
                "--focal-px",
                "554",
                "--model",
                model,
                "--detector",
                "orb",
                "--json",
            ])
            .output()
            .expect("run vouch");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
        let (dn, de) = (
            v["dn_m"].as_f64().expect("dn"),
            v["de_m"].as_f64().expect("de"),
        );
        assert!(
            (dn - 2.0).abs() < 0.025 && (de - 1.5).abs() < 0.025,
            "{model}: {v}"
        );
        for k in ["sigma_n_m", "sigma_e_m", "cov_ne_m2", "inliers", "ms"] {
            assert!(v[k].is_number(), "{model}: missing {k} in {v}");
        }
    }
    // a black image: reasoned JSON error, exit code 3
    let black = opencv::core::Mat::new_rows_cols_with_default(
        480,
        640,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(0.0),
    )
    .expect("mat");
    let pk = dir.join("black.png");
    imgcodecs::imwrite_def(pk.to_str().expect("utf8"), &black).expect("write");
    let out = vouch()
        .args([
            "pair",
            "--a",
            pa.to_str().expect("p"),
            "--b",
            pk.to_str().expect("p"),
            "--altitude-m",
            "50",
            "--focal-px",
            "554",
            "--json",
        ])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(3));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["error"], "dark");
}

#[test]
fn bad_input_is_a_clear_error() {
    let dir = tmpdir("bad");
    // missing image
    let out = vouch()
        .args([
            "pair",
            "--a",
            "/nonexistent/a.png",
            "--b",
            "/nonexistent/b.png",
            "--altitude-m",
            "5",
        ])
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/a.png: no such file"));
    // corrupt image
    let junk = dir.join("junk.jpg");
    std::fs::write(&junk, b"\xff\xd8\xff not really a jpeg").expect("write");
    let out = vouch()
        .args([
            "pair",
            "--a",
            junk.to_str().expect("p"),
            "--b",
            junk.to_str().expect("p"),
            "--altitude-m",
            "5",
        ])
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("not a decodable image"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // a focal length below 1 px is refused by vouch run as by the config and vouch pair
    let out = vouch()
        .args([
            "run",
            "--focal-px",
            "0.5",
            "--link",
            "udpin:127.0.0.1:14999",
        ])
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--focal-px must be between 1 and"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // unknown config key names file and key
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "[uncertainty]\nu_depth = 0.03\n").expect("write");
    let out = vouch()
        .args([
            "pair",
            "--a",
            "x",
            "--b",
            "y",
            "--altitude-m",
            "5",
            "--config",
            cfg.to_str().expect("p"),
        ])
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2));
    assert!(err.contains("bad.toml") && err.contains("u_depth"), "{err}");
    // an unavailable detector says why
    let out = vouch()
        .args([
            "pair",
            "--a",
            "x",
            "--b",
            "y",
            "--altitude-m",
            "5",
            "--detector",
            "surf",
        ])
        .output()
        .expect("run");
    assert!(String::from_utf8_lossy(&out.stderr).contains("xfeatures2d"));
}

#[test]
fn sim_defaults_in_code_match_the_command_line() {
    use clap::Parser;
    let cli = vouch::cli::Cli::parse_from(["vouch", "sim", "--json"]);
    let vouch::cli::Command::Sim(parsed) = cli.command else {
        panic!("not sim")
    };
    let code =
        vouch::cli::sim::SimArgs::with_defaults("delivery", 1, std::path::PathBuf::from("out/sim"));
    assert_eq!(format!("{parsed:?}"), format!("{code:?}"));
}

/// A ground-model command given the forward pipeline's configuration says which commands run
/// it, with a usage exit code.
#[test]
fn a_ground_command_with_the_essential_model_is_a_usage_error() {
    let img = common::shared_data("subvo-part1/images/frame_00_00_21.000.jpg");
    let cfg = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/companion/sim-forward.toml"
    );
    let out = vouch()
        .args(["pair", "--config", cfg, "--altitude-m", "1", "--a"])
        .arg(&img)
        .arg("--b")
        .arg(&img)
        .output()
        .expect("run vouch");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("forward-camera pipeline of `vouch run`"),
        "{err}"
    );
}
