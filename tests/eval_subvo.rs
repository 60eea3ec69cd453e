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
            "--motion",
            "essential",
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
    // measured 0.17 m at stride 2 (0.11 m at stride 1); with the matcher's output piling up
    // over the sequence (a fixed bug) 0.6 m — that regression fails this
    assert!(rmse < 0.25, "RMSE {rmse} m");
    assert!(out.join("trajectory_orb.csv").exists());
    assert!(out.join("trajectory_orb.png").exists());
    // per frame the CSV also says what the tracker saw: VO's heading, the step's inliers, its
    // status (the heading's meaning is checked with the defaults, below)
    let csv = std::fs::read_to_string(out.join("trajectory_orb.csv")).expect("csv");
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("frame,gt_x_m,gt_z_m,est_x_m,est_z_m,vo_heading_deg,inliers,status")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 55);
    assert_eq!(rows[0][7], "start");
    assert!(rows[1..]
        .iter()
        .all(|r| r[7] == "ok" && r[6].parse::<usize>().is_ok_and(|n| n >= 8)));
    // the stated covariance of this mode and its measured coverage are reported
    assert!(
        r["coverage_k2"]
            .as_f64()
            .is_some_and(|c| (0.0..=1.0).contains(&c)),
        "{r}"
    );
    assert!(r["final_sigma_m"].as_f64().is_some_and(|s| s > 0.0), "{r}");
    // relative error per travelled distance (the crawler drives ≈ 3 m in part 1)
    let path = r["path_m"].as_f64().expect("path");
    assert!((2.0..4.0).contains(&path), "{r}");
    assert!(
        r["final_error_pct_of_path"]
            .as_f64()
            .is_some_and(f64::is_finite),
        "{r}"
    );
    // our ATE against evo's (an independent implementation, PyPI) on the same trajectory file
    let peer = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/evo_ate.py");
    let e = Command::new(common::python())
        .arg(peer)
        .arg(out.join("trajectory_orb.csv"))
        .output()
        .expect("python3");
    assert!(
        e.status.success(),
        "evo failed (pip install evo): {}",
        String::from_utf8_lossy(&e.stderr)
    );
    let ev: serde_json::Value = serde_json::from_slice(&e.stdout).expect("evo json");
    for (ours, theirs) in [("ate_se2_m", "ate_se3_m"), ("ate_sim2_m", "ate_sim3_m")] {
        let (a, b) = (r[ours].as_f64().unwrap(), ev[theirs].as_f64().unwrap());
        // the CSV carries 6 decimals: agreement to 1e-5 m
        assert!((a - b).abs() < 1e-5, "{ours} {a} vs evo {theirs} {b}");
    }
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

fn eval_json(args: &[&str]) -> (serde_json::Value, String) {
    let (j, err, _) = eval_json_csv(args, None);
    (j, err)
}

/// [`eval_json`], and the text of `trajectory_<detector>.csv` (empty without a detector).
fn eval_json_csv(args: &[&str], detector: Option<&str>) -> (serde_json::Value, String, String) {
    let ds = common::shared_data("subvo-part1");
    let out = std::env::temp_dir().join(format!(
        "vouch-eval-{}-{}",
        std::process::id(),
        args.join("").replace(['-', ':'], "")
    ));
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .arg("eval")
        .args(args)
        .args(["--json", "--dataset"])
        .arg(&ds)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "{err}");
    let csv = detector.map_or_else(String::new, |d| {
        std::fs::read_to_string(out.join(format!("trajectory_{d}.csv"))).expect("csv")
    });
    let _ = std::fs::remove_dir_all(&out);
    (serde_json::from_slice(&o.stdout).expect("json"), err, csv)
}

/// The crawler looks obliquely at a flat pool floor: the floor's homography with the normal
/// the sequence agrees on (no ground truth, no tilt given) gives each step's rotation and
/// direction better than E (ORB: measured 0.053 m against 0.110 m, GT step length as scale in
/// both).
#[test]
fn subvo_floor_motion_beats_the_essential_matrix() {
    let (e, _) = eval_json(&["--detector", "orb", "--motion", "essential"]);
    let (f, err) = eval_json(&["--detector", "orb", "--motion", "floor"]);
    assert!(err.contains("floor normal from the sequence"), "{err}");
    let (re, rf) = (
        e["results"][0]["rmse_m"].as_f64().expect("rmse"),
        f["results"][0]["rmse_m"].as_f64().expect("rmse"),
    );
    println!("ORB RMSE: E {re:.3} m, floor {rf:.3} m");
    assert!(rf < re, "floor {rf:.3} m vs E {re:.3} m");
    assert_eq!(f["results"][0]["failed_pairs"], 0);
    // the calibration is rejected, so the sequence is asked for its focal length; the crawler's
    // floor motion is far from rigid (measured: 6× each pair's own homography's residual), so
    // the estimate is refused and the nominal camera kept, with the reason
    let focal = &f["results"][0]["focal"];
    assert_eq!(focal["source"], "nominal", "{focal}");
    let why = focal["self_calibration"].as_str().unwrap_or_default();
    assert!(why.contains("not rigid"), "{focal}");
    // and `vouch calibrate --sequence` refuses it with the same reason, exit status 1
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["calibrate", "--sequence"])
        .arg(common::shared_data("subvo-part1"))
        .output()
        .expect("run");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("not rigid"), "{err}");
}

/// The per-step noise of real frames is mostly not in the residuals: on SUBVO part 1 (MEF,
/// floor motion) each step's translation direction scatters by ≈ 5° where the floor step's
/// residuals state ≈ 0.3°. The default (`--step-noise sequence`) raises each step's covariance
/// to the Type A spread of consecutive steps; measured NEES 46.2 → 17.9, k2 0.390 → 0.422 (both
/// with the floor step's cluster-robust covariance and the run-wide sources: the assumed floor
/// normal and the nominal camera's principal point, u 1 % of the width, which took the
/// residuals' NEES from 934 to 447 to 119 to 46 and the spread's from 27 to 17.9; still not
/// honest: what persists over many steps, docs/underwater.md). The trajectory is the same.
#[test]
fn subvo_sequence_spread_states_the_per_step_noise() {
    let base = [
        "--detector",
        "mef",
        "--motion",
        "floor",
        "--width-px",
        "640",
    ];
    let (d, _) = eval_json(&base);
    let mut res = base.to_vec();
    res.extend(["--step-noise", "residuals"]);
    let (r, _) = eval_json(&res);
    let (d, r) = (&d["results"][0], &r["results"][0]);
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().expect(k);
    println!(
        "NEES {:.1} (sequence) vs {:.1} (residuals); k2 {:.3} vs {:.3}",
        f(d, "nees_mean"),
        f(r, "nees_mean"),
        f(d, "coverage_k2"),
        f(r, "coverage_k2")
    );
    assert_eq!(f(d, "ate_sim2_m"), f(r, "ate_sim2_m"));
    assert!(f(d, "nees_mean") * 2.0 < f(r, "nees_mean"), "{d} {r}");
    assert!(f(d, "coverage_k2") > f(r, "coverage_k2"), "{d} {r}");
    assert!(f(d, "final_sigma_m") > f(r, "final_sigma_m"), "{d} {r}");
}

/// Metric scale from the floor homography and a known camera height, on rendered frames of a
/// tilted camera over a flat floor: the step length is recovered without ground truth (measured
/// 0.1 / 0.2 / 0.9 % with SIFT at full resolution; ORB's coarser keypoints gave 0.6–3.3 %).
#[test]
fn floor_homography_gives_the_metric_step() {
    use vouch::core::{Attitude, Mount};
    use vouch::frontend::{DetectorKind, FrontEnd, FrontEndConfig};
    let tex = vouch_sim::GroundTexture::procedural(3, 4096, 0.002).expect("texture");
    let scene = common::Scene::new(&tex, 640, 480, 554.0);
    let k = vouch::core::Intrinsics::centred(554.0, 640, 480).k();
    for (pitch_deg, step_m, height_m) in [(0.0, 0.10, 3.0), (-20.0, 0.08, 1.5), (25.0, 0.15, 2.0)] {
        let att = Attitude::from_deg(3.0, pitch_deg, 40.0);
        let mut fe = FrontEnd::new(
            FrontEndConfig {
                detector: DetectorKind::Sift,
                ratio_test: 0.8,
                max_features: 1000,
                detect_scale: 1.0,
                ..FrontEndConfig::default()
            },
            None,
        )
        .expect("front end");
        let yaw = 40f64.to_radians();
        for i in 0..2 {
            let d = step_m * f64::from(i);
            let pos = nalgebra::Vector3::new(d * yaw.cos(), d * yaw.sin(), -height_m);
            fe.push_frame(&scene.render(pos, att)).expect("push");
        }
        let (src, dst) = fe.correspondences();
        // the floor's normal (NED down) in the camera frame
        let r_cam_to_ned = Mount::downward().r_cam_to_ned(&att);
        let n_cam = r_cam_to_ned.transpose() * nalgebra::Vector3::new(0.0, 0.0, 1.0);
        // the perpendicular distance from the camera to the floor is the height
        let (s, _) = vouch::frontend::solvers::plane_scale(
            &mut Default::default(),
            src,
            dst,
            &k,
            &n_cam,
            height_m,
        )
        .expect("opencv")
        .expect("a floor solution");
        assert!(
            (s - step_m).abs() / step_m < 0.03,
            "pitch {pitch_deg}°: step {s:.4} m, true {step_m} m"
        );
    }
}

/// With no flags `vouch eval` on a sequence measures what `vouch run` flies with a forward
/// camera: MEF corners tracked by KLT and the floor's motion (measured: ATE Sim(2) 0.0586 m
/// with the ground truth's step length, where the thesis's AKAZE + E gives 0.143 m).
#[test]
fn subvo_eval_defaults_are_what_flies() {
    let (d, err, csv) = eval_json_csv(&[], Some("mef"));
    // the trajectory's VO heading column: degrees, positive to the right. The crawler turns
    // left by ≈ 92° in part 1 (the ground truth's course at the end); measured −74°
    let last: f64 = csv
        .lines()
        .last()
        .and_then(|l| l.split(',').nth(5))
        .and_then(|h| h.parse().ok())
        .expect("heading");
    assert!((-120.0..-40.0).contains(&last), "last VO heading {last}°");
    assert_eq!(d["results"][0]["detector"], "mef", "{err}");
    assert_eq!(d["motion"], "floor");
    assert_eq!(d["results"][0]["failed_pairs"], 0);
    let ate = d["results"][0]["ate_sim2_m"].as_f64().expect("ate");
    assert!(ate < 0.07, "ATE Sim(2) {ate} m");
}

/// `--camera-offset-m auto` fits the camera's sideways motion in proportion to its yaw (a camera
/// ahead of the point its ground truth follows swings sideways in every turn; the crawler moves
/// along its heading, so no ground truth is needed) and scores the point behind the camera.
/// Measured on part 1 (MEF, floor scale at H = 1 m): L 0.908 (u 0.149) in the track's units,
/// ATE Sim(2) 0.192 → 0.090 m. On SUBVO the fitted L also takes in the turns' own sideways
/// error (docs/underwater.md): this checks the fit and the move, not that 0.090 m flies.
#[test]
fn subvo_lever_arm_from_the_turns_takes_the_floor_scale_track_to_the_vehicle() {
    let (plain, _) = eval_json(&["--scale", "floor:1"]);
    let (moved, err) = eval_json(&["--scale", "floor:1", "--camera-offset-m", "auto"]);
    assert!(err.contains("ahead of the ground truth's point"), "{err}");
    let ate = |j: &serde_json::Value| j["results"][0]["ate_sim2_m"].as_f64().expect("ate");
    let fit = &moved["results"][0]["camera_offset"]["fit"];
    let (l, u) = (
        fit["l_m"].as_f64().expect("l"),
        fit["u_m"].as_f64().expect("u"),
    );
    println!(
        "lever arm {l:.3} (u {u:.3}); ATE Sim(2) {:.4} -> {:.4} m",
        ate(&plain),
        ate(&moved)
    );
    assert!(l > 3.0 * u, "a lever arm the turns resolve: {l} ± {u}");
    assert!(
        ate(&moved) < 0.6 * ate(&plain),
        "{} vs {}",
        ate(&moved),
        ate(&plain)
    );
    // with the ground truth's step lengths the camera's steps are not the camera's: refused
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["eval", "--camera-offset-m", "auto", "--dataset"])
        .arg(common::shared_data("subvo-part1"))
        .output()
        .expect("run");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("floor's own scale"));
}

/// A frame the front end cannot use (here a black one) is skipped, and the next step spans it:
/// with the ground truth's step lengths that step is given the distance from the frame before
/// the gap, not from the skipped frame (which would make it about half as long).
#[test]
fn a_step_across_an_unusable_frame_gets_the_truths_length_across_it() {
    use opencv::prelude::*;
    use vouch::config::StepNoise;
    use vouch::eval::sequence::{
        prepare, run_frames, sequence_config, tilt_normal, EvalScale, SequenceSettings,
    };
    let mut p = prepare(&common::shared_data("subvo-part1"), 1, 640, 80.0).expect("SUBVO");
    p.ds.images.truncate(24);
    p.ds.gt_m.truncate(24);
    let s = SequenceSettings {
        detector: vouch::frontend::DetectorKind::Mef,
        ransac_threshold_px: 1.0,
        robust: Default::default(),
        motion: vouch::config::MotionModel::Floor,
        scale: EvalScale::Truth,
        camera_tilt_deg: Some(30.0),
        u_focal_rel: 0.05,
        step_noise: StepNoise::Sequence,
        preprocess: true,
        unobserved_speed_m_s: 0.5,
    };
    let cfg = sequence_config(&p, &s, Some(tilt_normal(30.0)));
    let gap = 16;
    let first = p.frame(0).expect("frame");
    let r = run_frames(&p, &cfg, EvalScale::Truth, |i| {
        if i == gap {
            Ok(opencv::core::Mat::zeros_size(first.size()?, first.typ())?.to_mat()?)
        } else {
            p.frame(i)
        }
    })
    .expect("run");
    assert!(!matches!(r.status[gap], "ok" | "start"), "{:?}", r.status);
    assert_eq!(r.status[gap + 1], "ok", "{:?}", r.status);
    let gt = |i: usize| nalgebra::Vector2::new(p.ds.gt_m[i][0], p.ds.gt_m[i][1]);
    let across = (gt(gap + 1) - gt(gap - 1)).norm();
    let last = (gt(gap + 1) - gt(gap)).norm();
    let step = (r.est[gap + 1] - r.est[gap - 1]).norm();
    assert!(
        across > 1.5 * last,
        "the test needs a moving crawler: {across} vs {last} m"
    );
    // the step is given the 3-D length; its horizontal part is a little shorter
    assert!(
        step > 0.9 * across && step <= across * (1.0 + 1e-9),
        "step across the gap {step:.4} m, the truth's across it {across:.4} m (one frame {last:.4} m)"
    );
}

/// A sequence is one camera's frames: a frame of another size among them is an error naming it
/// (it was stretched to the first frame's size and measured with its camera).
#[test]
fn a_frame_of_another_size_in_a_sequence_is_an_error() {
    let src = common::shared_data("subvo-part1");
    let dir = std::env::temp_dir().join(format!("vouch-seq-size-{}", std::process::id()));
    let img = dir.join("images");
    std::fs::create_dir_all(&img).expect("dir");
    let mut names: Vec<_> = std::fs::read_dir(src.join("images"))
        .expect("images")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    names.sort();
    for (i, p) in names.iter().take(4).enumerate() {
        let to = img.join(p.file_name().expect("name"));
        if i == 2 {
            let m =
                opencv::imgcodecs::imread(&*p.to_string_lossy(), opencv::imgcodecs::IMREAD_COLOR)
                    .expect("read");
            let mut half = opencv::core::Mat::default();
            opencv::imgproc::resize(
                &m,
                &mut half,
                opencv::core::Size::new(640, 360),
                0.0,
                0.0,
                opencv::imgproc::INTER_AREA,
            )
            .expect("resize");
            opencv::imgcodecs::imwrite(&*to.to_string_lossy(), &half, &opencv::core::Vector::new())
                .expect("write");
        } else {
            std::fs::copy(p, &to).expect("copy");
        }
    }
    std::fs::write(
        dir.join("gt1.csv"),
        "X Position (cm),Z Position (cm)\n0,0\n0,3\n0,6\n0,9\n",
    )
    .expect("gt");
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "eval",
            "--camera-tilt-deg",
            "30",
            "--focal",
            "nominal",
            "--dataset",
        ])
        .arg(&dir)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("640×360 px")
            && err.contains("1280×720")
            && err.contains(&*names[2].file_name().expect("name").to_string_lossy()),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
