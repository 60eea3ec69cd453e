//! What the real-time front end costs in accuracy: seeded random 1920×1080 pairs (thesis camera
//! c = 1109 px, 50 m, 1.25 m moves = 5 m/s at 4 fps, roll/pitch within ±5°, ±2° change per
//! frame) on the Caliterra photograph and a procedural texture, attitude model with the true
//! attitude. Prints one row per configuration; the last four columns test whether the
//! inliers' position errors are independent, against the true plane-induced homography of each
//! pair: the spread of the keypoints' true errors (kp_sd_px) beside the residual σ the front
//! end states (resid_px), the mean |mean error| of a pair's keypoints (mean_px), and the mean
//! over pairs of z² = |mean error|² / (sd² / N) summed over both axes: 2 if the keypoints'
//! errors are independent (what σ/√N assumes), larger if they share a part.
//!
//! `cargo run --release --example frontend_accuracy [PAIRS] [degraded]` (`degraded`: every
//! frame in the degraded square's conditions, sunset, SNR 20 dB, blur σ 1 px)

use nalgebra::{Vector2, Vector3};
use opencv::core::Mat;
use std::time::Instant;
use vouch::core::geometry::rotation_homography;
use vouch::core::{
    Attitude, Estimator, EstimatorConfig, FrameInput, Intrinsics, ModelKind, Mount,
    UncertaintyModel,
};
use vouch::frontend::{Association, DetectorKind, FrameOutcome, FrontEnd, FrontEndConfig};
use vouch_sim::rng::SplitMix64;
use vouch_sim::{CameraModel, GroundTexture, Renderer};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    opencv::core::set_num_threads(1)?;
    let pairs: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(40);
    // `degraded`: each frame in the degraded square's conditions (sunset, SNR 20 dB, blur 1 px)
    let degraded = std::env::args().nth(2).is_some_and(|a| a == "degraded");
    let cond = vouch_sim::ImageConditions {
        lighting: vouch_sim::Lighting::Sunset,
        snr_db: Some(20.0),
        blur_px: 1.0,
        ..Default::default()
    };
    let mut cbuf = vouch_sim::conditions::ConditionBuffers::default();
    let mut draw = 0u64;
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/textures/caliterra_IMG_9400.jpg");
    let textures = [
        ("caliterra", GroundTexture::from_file(&data, 0.045)?),
        ("procedural", GroundTexture::procedural(5, 4096, 0.045)?),
    ];
    let (w, h, f) = (1920, 1080, 1109.0);
    let intr = Intrinsics::centred(f, w as u32, h as u32);
    let cam = CameraModel {
        focal_px: f,
        cx_px: 960.0,
        cy_px: 540.0,
        width_px: w,
        height_px: h,
        r_cam_to_body: Mount::downward().r_cam_to_body,
    };
    let d = FrontEndConfig::default();
    let configs: Vec<(&str, FrontEndConfig)> = vec![
        ("default (mef, klt 11px/3, detect@640)", d.clone()),
        (
            "mef, klt 21px/4, detect@full",
            FrontEndConfig {
                detect_scale: 1.0,
                klt_window_px: 21,
                klt_levels: 4,
                ..d.clone()
            },
        ),
        (
            "mef, klt 11px/3, no fb check",
            FrontEndConfig {
                klt_fb_max_px: 0.0,
                ..d.clone()
            },
        ),
        (
            "orb descriptors, detect@full",
            FrontEndConfig {
                detector: DetectorKind::Orb,
                detect_scale: 1.0,
                ..d.clone()
            },
        ),
        (
            "orb descriptors, detect@640 (--detector orb)",
            FrontEndConfig {
                detector: DetectorKind::Orb,
                ..d.clone()
            },
        ),
        (
            "orb + klt, detect@640",
            FrontEndConfig {
                detector: DetectorKind::Orb,
                association: Association::Klt,
                ..d.clone()
            },
        ),
        (
            "akaze descriptors, detect@640",
            FrontEndConfig {
                detector: DetectorKind::Akaze,
                ..d.clone()
            },
        ),
    ];
    let est = Estimator::new(EstimatorConfig {
        model: ModelKind::Attitude,
        intrinsics: intr,
        mount: Mount::downward(),
        uncertainty: UncertaintyModel::default(),
    });
    println!(
        "{pairs} pairs per texture, 1920x1080, one OpenCV thread{}",
        if degraded {
            ", sunset, SNR 20 dB, blur 1 px"
        } else {
            ""
        }
    );
    println!(
        "{:44} {:>10} {:>10} {:>10} {:>8} {:>8} {:>9} {:>9} {:>9} {:>9} {:>8}",
        "configuration",
        "rms_err_m",
        "rms_err_%",
        "max_err_m",
        "failed",
        "inliers",
        "ms_pair",
        "kp_sd_px",
        "resid_px",
        "mean_px",
        "z2_mean"
    );
    for (name, cfg) in configs {
        let (mut se, mut se_rel, mut max, mut failed, mut inl, mut n) =
            (0.0, 0.0, 0.0f64, 0, 0usize, 0);
        let mut times = Vec::new();
        let (mut zsum, mut sdsum, mut mean_abs, mut rs, mut zn) = (0.0, 0.0, 0.0, 0.0, 0usize);
        for (_, tex) in &textures {
            let r = Renderer::new(tex)?;
            let mut rng = SplitMix64::new(42);
            let mut fe = FrontEnd::new(cfg.clone(), None)?;
            let (mut a, mut b) = (Mat::default(), Mat::default());
            for _ in 0..pairs {
                let p0 = Vector3::new(rng.range(-30.0, 30.0), rng.range(-30.0, 30.0), -50.0);
                let dir = rng.range(0.0, std::f64::consts::TAU);
                let step = Vector3::new(1.25 * dir.cos(), 1.25 * dir.sin(), rng.range(-0.05, 0.05));
                let yaw = rng.range(-180.0, 180.0);
                let a0 = Attitude::from_deg(rng.range(-5.0, 5.0), rng.range(-5.0, 5.0), yaw);
                let a1 = Attitude::from_deg(
                    a0.roll_rad.to_degrees() + rng.range(-2.0, 2.0),
                    a0.pitch_rad.to_degrees() + rng.range(-2.0, 2.0),
                    yaw + rng.range(-2.0, 2.0),
                );
                r.render(&p0, &a0.r_body_to_ned(), &cam, &mut a)?;
                r.render(&(p0 + step), &a1.r_body_to_ned(), &cam, &mut b)?;
                if degraded {
                    vouch_sim::conditions::apply(&cond, &mut a, draw, &mut cbuf)?;
                    vouch_sim::conditions::apply(&cond, &mut b, draw + 1, &mut cbuf)?;
                    draw += 2;
                }
                fe.reset();
                fe.push_frame(&a)?;
                fe.set_motion_prior(Some(rotation_homography(
                    &intr,
                    &Mount::downward(),
                    &a0,
                    &a1,
                )));
                let t = Instant::now();
                let o = fe.push_frame(&b)?;
                times.push(t.elapsed().as_secs_f64() * 1e3);
                let fa = FrameInput {
                    attitude: a0,
                    depth_m: -p0.z,
                    held_var: [0.0; 4],
                };
                let fb = FrameInput {
                    attitude: a1,
                    depth_m: -(p0.z + step.z),
                    held_var: [0.0; 4],
                };
                {
                    let ht = vouch::core::geometry::plane_homography(
                        &intr,
                        &Mount::downward(),
                        &a0,
                        &a1,
                        &step,
                        -p0.z,
                    );
                    let ps = &fe.observation().pairs;
                    if let FrameOutcome::Pair { .. } = o {
                        if ps.len() > 8 {
                            let mut es = Vec::new();
                            for kp in ps {
                                let (x, y) = (kp.prev_px[0], kp.prev_px[1]);
                                let w = ht[2][0] * x + ht[2][1] * y + ht[2][2];
                                let hx = (ht[0][0] * x + ht[0][1] * y + ht[0][2]) / w;
                                let hy = (ht[1][0] * x + ht[1][1] * y + ht[1][2]) / w;
                                es.push((kp.cur_px[0] - hx, kp.cur_px[1] - hy));
                            }
                            let nk = es.len() as f64;
                            let (mx, my) = (
                                es.iter().map(|e| e.0).sum::<f64>() / nk,
                                es.iter().map(|e| e.1).sum::<f64>() / nk,
                            );
                            let (vx, vy) = (
                                es.iter().map(|e| (e.0 - mx).powi(2)).sum::<f64>() / (nk - 1.0),
                                es.iter().map(|e| (e.1 - my).powi(2)).sum::<f64>() / (nk - 1.0),
                            );
                            zsum += mx * mx / (vx / nk) + my * my / (vy / nk);
                            sdsum += (vx.sqrt() + vy.sqrt()) / 2.0;
                            mean_abs += (mx.abs() + my.abs()) / 2.0;
                            rs += (fe.observation().residual_sigma_px[0]
                                + fe.observation().residual_sigma_px[1])
                                / 2.0;
                            zn += 1;
                        }
                    }
                }
                let res = match o {
                    FrameOutcome::Pair { .. } => est.evaluate(&fa, &fb, fe.observation()).ok(),
                    _ => None,
                };
                match res {
                    Some(s) => {
                        let e = (s.displacement_ne_m - Vector2::new(step.x, step.y)).norm();
                        se += e * e;
                        se_rel += (e / 1.25).powi(2);
                        max = max.max(e);
                        inl += fe.observation().inliers();
                        n += 1;
                    }
                    None => failed += 1,
                }
            }
        }
        times.sort_by(f64::total_cmp);
        let zf = zn.max(1) as f64;
        let nn = n.max(1) as f64;
        println!(
            "{name:44} {:>10.4} {:>10.3} {:>10.4} {:>8} {:>8.0} {:>9.1} {:>9.3} {:>9.3} {:>9.4} {:>8.2}",
            (se / nn).sqrt(),
            100.0 * (se_rel / nn).sqrt(),
            max,
            failed,
            inl as f64 / nn,
            times[times.len() / 2],
            sdsum / zf,
            rs / zf,
            mean_abs / zf,
            zsum / zf
        );
    }
    Ok(())
}
