//! `vouch pair`: the camera's displacement between two images, with its uncertainty.

use super::CliError;
use crate::config::Config;
use crate::core::{Attitude, Estimator, FrameInput};
use crate::frontend::{FrameOutcome, FrontEnd};
use crate::tracker::ground::pair_step;
use clap::Args;
use opencv::core::Mat;
use opencv::imgcodecs;
use opencv::prelude::*;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;
use vouch_hal::image::WideGain;

#[derive(Args, Debug)]
pub struct PairArgs {
    /// Earlier image.
    #[arg(long)]
    pub a: PathBuf,
    /// Later image.
    #[arg(long)]
    pub b: PathBuf,
    /// Height of the camera above the ground at image A, m (and at B unless --altitude-b-m).
    #[arg(long)]
    pub altitude_m: f64,
    /// Height above the ground at image B, m.
    #[arg(long)]
    pub altitude_b_m: Option<f64>,
    /// TOML configuration (camera, front end, uncertainty); see configs/default.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Roll at A[,B], degrees (default 0).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub roll_deg: Vec<f64>,
    /// Pitch at A[,B], degrees (default 0), e.g. --pitch-deg -2,-1.5.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub pitch_deg: Vec<f64>,
    /// Yaw (heading) at A[,B], degrees (default 0); at yaw 0 image-up is north.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub yaw_deg: Vec<f64>,
    /// Measurement model (overrides the config).
    #[arg(long, value_enum)]
    pub model: Option<super::GroundModel>,
    /// Detector (overrides the config): orb, sift, akaze, kaze, brisk, fast, harris, mef.
    #[arg(long, value_parser = crate::frontend::DetectorKind::parse)]
    pub detector: Option<crate::frontend::DetectorKind>,
    /// Focal length c, px (overrides the config).
    #[arg(long)]
    pub focal_px: Option<f64>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

fn pick(v: &[f64], i: usize) -> f64 {
    v.get(i).or(v.first()).copied().unwrap_or(0.0)
}

/// Reads an image, with a clear error for missing or undecodable files.
///
/// # Errors
/// Missing file, unreadable or undecodable image.
pub fn read_image(p: &Path) -> Result<Mat, CliError> {
    read_image_with(p, &mut WideGain::default())
}

/// [`read_image`] of one of a sequence's images: a wide (16-bit) image's gain held by `gain`.
///
/// # Errors
/// As [`read_image`].
pub fn read_image_with(p: &Path, gain: &mut WideGain) -> Result<Mat, CliError> {
    vouch_hal::image::read_with(p, imgcodecs::IMREAD_COLOR, gain)
        .map_err(|e| CliError::failed(format!("image {e}")))
}

/// # Errors
/// Bad arguments, config or images; a "no estimate" prints its reason and exits with code 3.
pub fn run(a: &PairArgs) -> Result<(), CliError> {
    let mut cfg = match &a.config {
        Some(p) => Config::load(p).map_err(|e| CliError::usage(e.to_string()))?,
        None => Config::default(),
    };
    super::apply_overrides(&mut cfg, a.detector, a.model);
    if let Some(f) = a.focal_px {
        if !crate::config::FOCAL_PX_RANGE.contains(&f) {
            return Err(CliError::usage(format!(
                "--focal-px must be between 1 and 1e6 px, got {f}"
            )));
        }
        cfg.camera.focal_px = Some(f);
        cfg.camera.focal_mm = None;
        cfg.camera.pixel_um = None;
    }
    let alt_b = a.altitude_b_m.unwrap_or(a.altitude_m);
    for v in [a.altitude_m, alt_b] {
        if !(v.is_finite() && v > 0.0 && v <= crate::core::model::MAX_DEPTH_M) {
            return Err(CliError::usage(format!(
                "altitude must be in (0, {}] m, got {v}",
                crate::core::model::MAX_DEPTH_M
            )));
        }
    }
    for (name, v) in [
        ("--roll-deg", &a.roll_deg),
        ("--pitch-deg", &a.pitch_deg),
        ("--yaw-deg", &a.yaw_deg),
    ] {
        if let Some(x) = v.iter().find(|x| !(x.is_finite() && x.abs() <= 360.0)) {
            return Err(CliError::usage(format!(
                "{name} must be finite degrees within ±360, got {x}"
            )));
        }
    }
    // one gain for both: a wide pair's grey levels stay comparable
    let mut gain = WideGain::default();
    let img_a = read_image_with(&a.a, &mut gain)?;
    let img_b = read_image_with(&a.b, &mut gain)?;
    let est_cfg = cfg
        .estimator(img_a.cols() as u32, img_a.rows() as u32)
        .map_err(|e| CliError::usage(e.to_string()))?;
    let undistort = cfg.undistort(&est_cfg.intrinsics);
    let mut fe = FrontEnd::new(cfg.frontend.clone(), undistort)
        .map_err(|e| CliError::usage(e.to_string()))?;
    let fa = FrameInput {
        attitude: Attitude::from_deg(
            pick(&a.roll_deg, 0),
            pick(&a.pitch_deg, 0),
            pick(&a.yaw_deg, 0),
        ),
        depth_m: a.altitude_m,
        held_var: [0.0; 4],
    };
    let fb = FrameInput {
        attitude: Attitude::from_deg(
            pick(&a.roll_deg, 1),
            pick(&a.pitch_deg, 1),
            pick(&a.yaw_deg, 1),
        ),
        depth_m: alt_b,
        held_var: [0.0; 4],
    };
    let t0 = Instant::now();
    let est = Estimator::new(est_cfg);
    let result = match fe
        .push_frame(&img_a)
        .map_err(|e| CliError::failed(e.to_string()))?
    {
        FrameOutcome::First { .. } => pair_step(&mut fe, &est, &img_b, &fa, &fb)
            .map_err(|e| CliError::failed(e.to_string()))?,
        FrameOutcome::NoEstimate { reason, .. } => Err(reason),
        FrameOutcome::Pair { .. } => Err(crate::core::NoEstimate::TooFewFeatures),
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let obs = fe.observation();
    let k = est_cfg.uncertainty.coverage_k;
    match result {
        Ok(step) => {
            let cov = step.terms.displacement_cov();
            let d = step.displacement_ne_m;
            if a.json {
                let j = json!({
                    "dn_m": d.x, "de_m": d.y,
                    "sigma_n_m": cov.sigma_n_m(), "sigma_e_m": cov.sigma_e_m(), "cov_ne_m2": cov.cov_ne_m2(),
                    "k": k, "U_n_m": k * cov.sigma_n_m(), "U_e_m": k * cov.sigma_e_m(),
                    "inliers": obs.inliers(), "matches": obs.matches, "features": obs.features_prev,
                    "residual_sigma_px": obs.residual_sigma_px,
                    "model": est_cfg.model.as_str(), "detector": cfg.frontend.detector.as_str(),
                    "ms": ms,
                });
                println!("{j}");
            } else {
                println!(
                    "displacement north {:+.3} m, east {:+.3} m  (σ {:.3} / {:.3} m, U(k={k}) {:.3} / {:.3} m)",
                    d.x,
                    d.y,
                    cov.sigma_n_m(),
                    cov.sigma_e_m(),
                    k * cov.sigma_n_m(),
                    k * cov.sigma_e_m()
                );
                println!(
                    "{} model, {} detector: {} inliers of {} matches, {ms:.1} ms",
                    est_cfg.model.as_str(),
                    cfg.frontend.detector.as_str(),
                    obs.inliers(),
                    obs.matches
                );
            }
            Ok(())
        }
        Err(reason) => {
            if a.json {
                println!(
                    "{}",
                    json!({"error": reason.as_str(), "inliers": obs.inliers(), "matches": obs.matches, "ms": ms})
                );
            } else {
                eprintln!("no estimate: {reason}");
            }
            Err(CliError {
                msg: String::new(),
                code: 3,
            })
        }
    }
}
