//! `vouch eval`: a forward/underwater dataset (SUBVO layout) through the tracker `vouch run`
//! flies with `model = "essential"`, against ground truth; a real nadir flight (frames.csv) goes
//! to [`super::eval_survey`].

use super::CliError;
use crate::config::{MotionModel, StepNoise};
use crate::eval::align::{align_2d, rotation_about_first, se2_score};
use crate::eval::metrics::{error_stats, median, Consistency};
use crate::eval::record::{to_csv, Epoch};
use crate::eval::sequence::{
    fit_json, prepare, run_sequence, self_calibrate, sequence_config, sequence_normal,
    stage_medians, tilt_normal, EvalError, EvalScale, Prepared, SequenceSettings,
};
use crate::frontend::solvers::RobustKind;
use crate::frontend::DetectorKind;
use clap::Args;
use nalgebra::{Matrix2, Vector2, Vector3};
use serde_json::json;
use std::path::PathBuf;

/// Each step's direction in `vouch eval`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalMotion {
    /// E and recoverPose (the thesis's).
    Essential,
    /// The floor's homography with a fixed normal (rotation and t/d by Gauss–Newton); E where
    /// the floor gives no step.
    Floor,
}

/// The focal length of a sequence whose calibration is not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FocalChoice {
    /// Estimated from the sequence where a turn makes it observable (the floor's motion is
    /// rigid only with the right focal length), with its stated uncertainty as u_c; the
    /// nominal camera where it is not.
    Auto,
    /// The nominal camera (--hfov-deg, --u-focal-rel).
    Nominal,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Dataset folder. A forward/underwater sequence (SUBVO layout: images/, gt*.csv,
    /// camera_calibration.yaml), or a real nadir flight whose consecutive pairs go through the
    /// ground tracker against GPS: images/ + frames.csv (GPS, height, angles, focal; the format
    /// of ../shared/data/README.md), or a plain folder of survey JPEGs (or TIFFs, 8 or 16 bits,
    /// as thermal cameras write them) read through their EXIF (GPS, focal length) and XMP
    /// (RelativeAltitude, gimbal and flight angles: DJI, Parrot, …).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Detector (default: the configuration's — on a sequence the forward pipeline's, MEF
    /// corners tracked by KLT, what `vouch run` flies; akaze is the thesis's best underwater).
    #[arg(long, value_parser = DetectorKind::parse)]
    pub detector: Option<DetectorKind>,
    /// Nadir flights: TOML configuration (front end, uncertainty); see configs/default.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Nadir flights: GPS's σ per axis of the displacement between consecutive photos, m, added
    /// to the stated covariance for coverage and NEES (default 0.5: consumer GNSS between photos
    /// is good to 0.3–1 m; RTK: 0.02).
    #[arg(long, default_value_t = crate::eval::survey::DEFAULT_TRUTH_SIGMA_M)]
    pub truth_sigma_m: f64,
    /// Nadir flights from photos without XMP RelativeAltitude: the ground's altitude on the GPS
    /// altitude's datum, m (the height is the GPS altitude minus this).
    #[arg(long, allow_hyphen_values = true)]
    pub ground_alt_m: Option<f64>,
    /// Nadir flights: how the camera's attitude follows from frames.csv (auto: body-fixed when
    /// the gimbal's yaw equals the flight's in every row).
    #[arg(long, value_enum, default_value = "auto")]
    pub camera_mount: crate::eval::survey::CameraMount,
    /// Nadir flights: the stated uncertainty of the photo log's heading, roll, pitch, height
    /// and focal length (default: auto, or config when --config is given). The configuration's
    /// defaults are datasheet values for an IMU sampled with the camera, as on the vehicle; a
    /// photo's metadata is not that. The values and their reasons are printed and written to
    /// summary.json.
    #[arg(long, value_enum)]
    pub platform: Option<crate::eval::platform::Platform>,
    /// Nadir flights with a body-fixed camera and the fixed-wing-log platform: keep the logged
    /// heading as it is. By default, where frames_extra.csv has each photo's ground speed (and
    /// airspeed) and the log's heading is the course over the ground, one wind is fitted to the
    /// speeds and each photo's heading becomes its course plus the crab angle the wind gives,
    /// with the crab's u stated per photo.
    #[arg(long)]
    pub no_crab: bool,
    /// Evaluate orb, sift, brisk, kaze, akaze and print a Table 2.5-style table.
    #[arg(long)]
    pub all_detectors: bool,
    /// Essential-matrix RANSAC threshold τ, px.
    #[arg(long, default_value_t = 1.0)]
    pub ransac_threshold: f64,
    /// Scale of each step: "gt" (the ground truth's step length — evaluation only, labelled so),
    /// a constant in metres per frame, or "floor:H" (the floor's homography with the camera H m
    /// above a flat floor — a metric scale without ground truth).
    #[arg(long, default_value = "gt")]
    pub scale: String,
    /// The optical axis's angle below the horizontal, degrees (the tracker takes the vehicle as
    /// level on its mount). Not given: estimated from the sequence (the floor normal most pairs'
    /// homography decompositions agree on).
    #[arg(long, allow_negative_numbers = true)]
    pub camera_tilt_deg: Option<f64>,
    /// Sequences of a ground vehicle (crawler, wheeled or tracked robot): the camera's distance
    /// ahead of the point the ground truth follows, m, or "auto" to fit it from the sequence's
    /// turns (the vehicle moves along its heading, so the camera's sideways swing in a turn is
    /// the lever arm's; fitted with its u, printed and in the JSON; it also takes in the
    /// sideways error of turns VO under-rotates, so use it where turns are measured well and
    /// give the measured offset otherwise, docs/underwater.md). VO measures the camera's
    /// path; the estimate is moved to that point before it is scored. Needs the floor's own
    /// scale (--scale floor:H): with "gt" or metres per frame each camera step is given a length
    /// that is not the camera's. Not given: the camera is the point (no correction). On a
    /// vehicle the autopilot corrects the lever arm itself (VISO_POS_X, EKF2_EV_POS_X).
    #[arg(long, allow_negative_numbers = true)]
    pub camera_offset_m: Option<String>,
    /// Horizontal field of view for the nominal camera used when the calibration fails
    /// validation, degrees.
    #[arg(long, default_value_t = 80.0)]
    pub hfov_deg: f64,
    /// Sequences whose calibration is missing or rejected: the focal length from the sequence
    /// itself (auto: where it turns; the nominal --hfov-deg camera is the start and the
    /// fallback) or the nominal camera.
    #[arg(long, value_enum, default_value = "auto")]
    pub focal: FocalChoice,
    /// Relative standard uncertainty of the focal length used (a rejected calibration means a
    /// nominal camera: 0.15 ≈ ±12° on an 80° field of view), for the stated covariance.
    #[arg(long, default_value_t = 0.15)]
    pub u_focal_rel: f64,
    /// σ of the vehicle's motion while a pair gives no step, m/s per axis: a failed pair grows
    /// the stated covariance by this × the time between the frames (as on the vehicle; the
    /// default is the configuration's).
    #[arg(long, default_value_t = crate::core::UncertaintyModel::default().unobserved_speed_sigma_m_s)]
    pub unobserved_speed_m_s: f64,
    /// Use every Nth frame (a wider baseline between the frames of a pair).
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Robust estimator for E: usac (OpenCV's USAC_DEFAULT, default: the same accuracy on SUBVO
    /// at a sixth of the time) or ransac (the thesis's; OpenCV 4.6 runs all 1000 iterations of
    /// the 5-point solver at low inlier ratios, ≈ 1.8 s per 640×360 frame here).
    #[arg(long, value_enum, default_value = "usac")]
    pub estimator: RobustKind,
    /// Per-step noise of the stated covariance of each step: sequence (default: the solver's
    /// residuals raised to at least the Type A spread of consecutive steps' parameters along
    /// the sequence — the median difference over the last 16, causal, no ground truth) or
    /// residuals (the solver's residuals alone: E's Sampson, the floor step's transfer).
    #[arg(long, value_enum, default_value = "sequence")]
    pub step_noise: StepNoise,
    /// Motion of each step: floor (default, what `vouch run` flies over a floor: the floor's
    /// homography with a fixed normal — --camera-tilt-deg, or the sequence's —, rotation and
    /// t/d by Gauss–Newton, where E is ambiguous; E where the floor gives no step) or essential
    /// (E, recoverPose: the thesis's).
    #[arg(long, value_enum, default_value = "floor")]
    pub motion: EvalMotion,
    /// Skip the underwater preprocessing (eq 2.17).
    #[arg(long)]
    pub no_preprocess: bool,
    /// Processing width (frames are downscaled to it), px; 0 = full size.
    #[arg(long, default_value_t = 640)]
    pub width_px: u32,
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

fn failed(e: impl std::fmt::Display) -> CliError {
    CliError::failed(e.to_string())
}

/// The eval's error: bad arguments are usage errors (exit 2), the rest failures.
fn eval_err(e: EvalError) -> CliError {
    match e {
        EvalError::Invalid(m) => CliError::usage(m),
        e => failed(e),
    }
}

/// `--camera-offset-m`: the run's estimate moved from the camera to the point the ground truth
/// follows (`r.est` replaced), and what was decided, for the JSON (`null` without the flag).
fn lever_arm(
    a: &EvalArgs,
    scale: EvalScale,
    r: &mut crate::eval::sequence::SequenceRun,
    det: &str,
) -> Result<serde_json::Value, CliError> {
    use crate::eval::lever;
    let Some(v) = &a.camera_offset_m else {
        return Ok(serde_json::Value::Null);
    };
    if !matches!(scale, EvalScale::Floor(_)) {
        return Err(CliError::usage(
            "--camera-offset-m needs the floor's own scale (--scale floor:H): with gt or metres per frame each camera step is given a length that is not the camera's"
                .to_string(),
        ));
    }
    let (l, fit) = if v == "auto" {
        let f = lever::fit(&r.est, &r.heading_rad).ok_or_else(|| {
            failed(format!(
                "--camera-offset-m auto: fewer than 3 steps of VO's own heading that turn ({det}): give the offset in metres"
            ))
        })?;
        eprintln!(
            "eval: {det}: camera {:.3} m ahead of the ground truth's point (u {:.3} m, from the sideways swing of {} turning steps; at the assumed height)",
            f.l_m, f.u_m, f.steps
        );
        (f.l_m, Some(f))
    } else {
        let l: f64 = v
            .parse()
            .ok()
            .filter(|l: &f64| l.is_finite() && l.abs() <= 100.0)
            .ok_or_else(|| {
                CliError::usage(format!(
                    "--camera-offset-m '{v}': expected auto or metres in [-100, 100]"
                ))
            })?;
        (l, None)
    };
    if r.heading_rad.iter().all(Option::is_none) {
        return Err(failed(
            "--camera-offset-m: the run has no VO heading to turn the offset with".to_string(),
        ));
    }
    r.est = lever::to_reference(&r.est, &r.heading_rad, l);
    Ok(json!({"m": l, "fit": fit, "source": if fit.is_some() { "auto" } else { "given" }}))
}

/// `--scale` parsed.
fn scale_of(a: &EvalArgs) -> Result<EvalScale, CliError> {
    if a.scale == "gt" {
        return Ok(EvalScale::Truth);
    }
    if let Some(h) = a.scale.strip_prefix("floor:") {
        let h: f64 = h
            .parse()
            .ok()
            .filter(|v: &f64| *v > 0.0 && v.is_finite())
            .ok_or_else(|| {
                CliError::usage(format!("--scale floor:{h}: height must be positive, m"))
            })?;
        return Ok(EvalScale::Floor(h));
    }
    match a.scale.parse::<f64>() {
        Ok(m) if m > 0.0 && m.is_finite() => Ok(EvalScale::Fixed(m)),
        _ => Err(CliError::usage(format!(
            "--scale '{}': expected gt, a positive number of metres per frame, or floor:HEIGHT_M",
            a.scale
        ))),
    }
}

fn scale_label(a: &EvalArgs, s: EvalScale) -> String {
    match s {
        EvalScale::Truth => "ground-truth step length (evaluation only)".to_string(),
        EvalScale::Fixed(m) => format!("constant {m} m per frame"),
        EvalScale::Floor(h) => format!(
            "floor homography, camera {h} m above a flat floor, {} (metric, no ground truth)",
            a.camera_tilt_deg
                .map_or("floor normal from the sequence".to_string(), |t| format!(
                    "tilted {t}° down"
                ))
        ),
    }
}

/// One CSV row of `trajectory_<detector>.csv`: the ground truth and the SE(2)-aligned estimate,
/// with what the tracker said of the frame: VO's own heading since the first frame (degrees,
/// positive to the camera's right; empty where the autopilot's attitude gives it), the step's
/// inliers and its status ("ok", "start" or why there is no step).
#[derive(serde::Serialize)]
struct TrajRow {
    frame: usize,
    gt_x_m: f64,
    gt_z_m: f64,
    est_x_m: f64,
    est_z_m: f64,
    vo_heading_deg: Option<f64>,
    inliers: usize,
    status: &'static str,
}

/// The floor normal to run with (the camera's tilt: the tracker takes the vehicle as level
/// on its mount): the given tilt's, or the sequence's (`found`: from [`floor_pairs`], when
/// they were computed already).
fn floor_normal(
    a: &EvalArgs,
    p: &Prepared,
    s: &SequenceSettings,
    found: Option<Option<(Vector3<f64>, usize, usize)>>,
) -> Result<Vector3<f64>, CliError> {
    if let Some(t) = a.camera_tilt_deg {
        return Ok(tilt_normal(t));
    }
    let found = match found {
        Some(f) => f,
        None => sequence_normal(p, &sequence_config(p, s, None)).map_err(eval_err)?,
    };
    let (n, agree, cands) = found.ok_or_else(|| {
        CliError::failed("no pair's homography gives a floor normal: give --camera-tilt-deg")
    })?;
    eprintln!(
        "eval: {}: floor normal from the sequence ({agree} of {cands} candidates agree within 5°): optical axis {:.1}° below the floor's plane, roll {:.1}°",
        s.detector.as_str(),
        n.z.atan2(n.y).to_degrees(),
        n.x.atan2(n.y).to_degrees()
    );
    Ok(n)
}

/// The camera of one row: with `--focal auto` and no calibration in use, the focal length the
/// sequence's floor motion gives ([`crate::core::selfcal`]) where it is observable and better
/// known than the nominal one; the floor normal to run with; what was decided, for the JSON.
fn row_camera(
    a: &EvalArgs,
    p: &mut Prepared,
    s: &mut SequenceSettings,
    nominal: crate::core::Intrinsics,
) -> Result<(Vector3<f64>, serde_json::Value), CliError> {
    p.intrinsics = nominal;
    s.u_focal_rel = a.u_focal_rel;
    let calibrated = p.calibrated();
    if calibrated || a.focal == FocalChoice::Nominal {
        let n = floor_normal(a, p, s, None)?;
        let source = if calibrated { "calibration" } else { "nominal" };
        return Ok((
            n,
            json!({"source": source, "focal_px": nominal.focal_px, "u_rel": a.u_focal_rel}),
        ));
    }
    let level = sequence_config(p, s, None);
    let given = a.camera_tilt_deg.map(tilt_normal);
    let sc = self_calibrate(p, &level, given, a.u_focal_rel).map_err(eval_err)?;
    let n0 = floor_normal(a, p, s, Some(sc.consensus))?;
    let fixed = given.is_some();
    let hfov = |f: f64| crate::core::Intrinsics::hfov_deg_of(f, nominal.width_px);
    let det = s.detector.as_str();
    let nominal_json = |why: String| {
        json!({"source": "nominal", "focal_px": nominal.focal_px, "u_rel": a.u_focal_rel,
               "self_calibration": why})
    };
    let Some(fit) = sc.fit else {
        let why = sc.refused.unwrap_or_default();
        eprintln!("eval: {det}: focal length not estimated ({why}); the nominal camera");
        return Ok((n0, nominal_json(why)));
    };
    let fit_json = fit_json(&fit, nominal.width_px, !fixed);
    if let Some(why) = sc.refused {
        eprintln!(
            "eval: {det}: focal length from the sequence {:.0} px (HFOV {:.1}°) not used: {why}",
            fit.focal_px,
            hfov(fit.focal_px)
        );
        let mut j = nominal_json(why);
        j["estimate"] = fit_json;
        return Ok((n0, j));
    }
    eprintln!(
        "eval: {det}: focal length from the sequence: {:.0} px (HFOV {:.1}°, nominal {:.1}°), u {:.1} % (residuals {:.2} %, jackknife {:.1} %, principal point {:.1} %), {} pairs turning {:.0}° in all, {:.2} px RMS (each pair's own homography: {:.2} px)",
        fit.focal_px,
        hfov(fit.focal_px),
        hfov(nominal.focal_px),
        100.0 * fit.u_rel,
        100.0 * fit.u_rel_residuals,
        100.0 * fit.u_rel_jackknife,
        100.0 * fit.u_rel_principal,
        fit.pairs,
        fit.turned_deg,
        fit.rms_px,
        fit.homography_rms_px
    );
    if !fixed {
        let n = fit.normal_cam;
        eprintln!(
            "eval: {det}: the floor normal fitted with it replaces the consensus one: optical axis {:.1}° below the floor's plane, roll {:.1}°",
            n.z.atan2(n.y).to_degrees(),
            n.x.atan2(n.y).to_degrees()
        );
    }
    // what to configure for the camera at its own size (the frames were processed scaled)
    let full = fit.focal_px / p.scale_px;
    eprintln!(
        "eval: {det}: for this camera at its full size ({:.0} px wide): [camera] focal_px = {full:.0} (± {:.0} px, 1σ)",
        f64::from(nominal.width_px) / p.scale_px,
        full * fit.u_rel
    );
    p.intrinsics.focal_px = fit.focal_px;
    s.u_focal_rel = fit.u_rel;
    let mut j = fit_json;
    j["source"] = json!("self-calibration");
    j["focal_px_full_size"] = json!(full);
    Ok((if fixed { n0 } else { fit.normal_cam }, j))
}

/// A real nadir flight: `frames.csv`, or photos (in the folder or its `images/`) with no
/// sequence's ground truth (`gt*.csv`) or calibration beside them.
fn is_survey(dir: &std::path::Path) -> bool {
    if dir.join("frames.csv").is_file() {
        return true;
    }
    let sequence = dir.join("camera_calibration.yaml").is_file()
        || std::fs::read_dir(dir).is_ok_and(|rd| {
            rd.filter_map(Result::ok).any(|e| {
                let n = e.file_name().to_string_lossy().to_ascii_lowercase();
                n.starts_with("gt") && n.ends_with(".csv")
            })
        });
    let photos =
        |d: &std::path::Path| crate::eval::photos::list_photos(d).is_ok_and(|p| !p.is_empty());
    !sequence && (photos(dir) || photos(&dir.join("images")))
}

/// # Errors
/// Unreadable dataset or images, bad arguments.
pub fn run(a: &EvalArgs) -> Result<(), CliError> {
    if is_survey(&a.dataset) {
        return super::eval_survey::run(a);
    }
    let scale = scale_of(a)?;
    if !(a.ransac_threshold > 0.0 && a.ransac_threshold.is_finite()) {
        return Err(CliError::usage(format!(
            "--ransac-threshold must be a positive number of px, got {}",
            a.ransac_threshold
        )));
    }
    if !(a.u_focal_rel >= 0.0 && a.u_focal_rel.is_finite()) {
        return Err(CliError::usage("--u-focal-rel must be ≥ 0"));
    }
    if !(a.unobserved_speed_m_s >= 0.0 && a.unobserved_speed_m_s.is_finite()) {
        return Err(CliError::usage("--unobserved-speed-m-s must be ≥ 0"));
    }
    let mut p = prepare(&a.dataset, a.stride, a.width_px, a.hfov_deg).map_err(eval_err)?;
    let nominal = p.intrinsics;
    if p.ds.times_us.is_none() {
        // the frame interval sets the unobserved motion's growth and the maximum-speed check
        eprintln!("eval: frame times {}", p.ds.times_note);
    }
    if p.calib_rejected {
        for m in &p.calib_note {
            if !m.starts_with("using a nominal camera") {
                eprintln!("eval: calibration rejected: {m}");
            }
        }
    }
    let dets: Vec<DetectorKind> = if a.all_detectors {
        vec![
            DetectorKind::Orb,
            DetectorKind::Sift,
            DetectorKind::Brisk,
            DetectorKind::Kaze,
            DetectorKind::Akaze,
        ]
    } else {
        vec![a
            .detector
            .unwrap_or(crate::config::EssentialConfig::default().detector)]
    };
    std::fs::create_dir_all(&a.out).map_err(|e| failed(format!("{}: {e}", a.out.display())))?;
    let gt = p.truth();
    let (w, h) = (p.intrinsics.width_px, p.intrinsics.height_px);
    let label = scale_label(a, scale);
    if !a.json {
        println!(
            "{} frames, scale: {label}, τ = {} px, {w}×{h}",
            p.ds.images.len(),
            a.ransac_threshold
        );
        println!(
            "{:7} {:>8} {:>8} {:>8} {:>10} {:>10} {:>7} {:>9}",
            "detector",
            "rmse_m",
            "mean_m",
            "std_m",
            "ate_se2_m",
            "ate_sim2_m",
            "failed",
            "ms/frame"
        );
    }
    let mut rows = Vec::new();
    for det in dets {
        let mut s = SequenceSettings {
            detector: det,
            ransac_threshold_px: a.ransac_threshold,
            robust: a.estimator,
            motion: match a.motion {
                EvalMotion::Essential => MotionModel::Essential,
                EvalMotion::Floor => MotionModel::Floor,
            },
            scale,
            camera_tilt_deg: a.camera_tilt_deg,
            u_focal_rel: a.u_focal_rel,
            step_noise: a.step_noise,
            preprocess: !a.no_preprocess,
            unobserved_speed_m_s: a.unobserved_speed_m_s,
        };
        let (normal, focal) = row_camera(a, &mut p, &mut s, nominal)?;
        let cfg = sequence_config(&p, &s, Some(normal));
        let mut r = run_sequence(&p, &cfg, scale).map_err(eval_err)?;
        let lever = lever_arm(a, scale, &mut r, det.as_str())?;
        // eq 2.18 on the trajectory in the ground truth's frame: the estimate is in the first
        // camera's frame, so it is rotated into the ground truth's (SE(2), no scale) first; the
        // camera's mirror image is tried too (the ground truth's handedness is not stated)
        let se2 = se2_score(&r.est, &gt);
        let m = if se2.mirrored {
            Matrix2::new(-1.0, 0.0, 0.0, 1.0)
        } else {
            Matrix2::identity()
        };
        let est: Vec<Vector2<f64>> = r.est.iter().map(|v| m * v).collect();
        let (sim2, sim2_scale) = align_2d(&est, &gt, true);
        // coverage of the stated covariance with the start anchored (the covariance is zero
        // there) and the first camera's heading fitted: rotation about the first point
        let rot = rotation_about_first(&est, &gt);
        let anchored: Vec<Vector2<f64>> = est.iter().map(|e| rot * (e - est[0]) + gt[0]).collect();
        let cov_al: Vec<Matrix2<f64>> = r
            .cov
            .iter()
            .map(|c| rot * m * c * m.transpose() * rot.transpose())
            .collect();
        let mut cons = Consistency::default();
        for ((e, g), c) in anchored.iter().zip(&gt).zip(&cov_al) {
            if c.determinant() > 1e-18 {
                cons.add_matrix(&(e - g), c);
            }
        }
        let final_sigma = cov_al.last().map_or(f64::NAN, |c| c.trace().sqrt());
        let ate_sim2 = error_stats(&sim2, &gt).rmse_m;
        // relative error per travelled distance: the final error over the true path length
        let path_m: f64 = gt.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        let final_err = match (se2.aligned.last(), gt.last()) {
            (Some(e), Some(g)) => (e - g).norm(),
            _ => f64::NAN,
        };
        let ms = median(r.ms.iter().copied());
        let stages = stage_medians(&r.ms, &r.stages);
        let detection_frames = r.stages.iter().filter(|s| s.detected).count();
        let mut stage_json = json!(stages);
        stage_json["detection_frames"] = json!(detection_frames);
        let st = se2.stats;
        eprintln!(
            "eval: {}: {:.1} ms per frame (median: load {:.1} of which eq 2.17 {:.1}, KLT/matching {:.1}, detection {:.1} on {} frames, model {:.1}); {} steps, {} without a floor step (E instead), {} without a direction covariance, {} floor steps without the cluster-robust raise",
            det.as_str(),
            ms,
            stages.load,
            stages.preprocess,
            stages.associate,
            stages.detect,
            detection_frames,
            stages.model,
            r.stats.steps,
            r.stats.essential_fallback,
            r.stats.no_direction_cov,
            r.stats.no_cluster_cov
        );
        if !a.json {
            println!(
                "{:7} {:>8.3} {:>8.3} {:>8.3} {:>10.3} {:>10.3} {:>7} {:>9.1}",
                det.as_str(),
                st.rmse_m,
                st.mean_m,
                st.std_m,
                st.rmse_m,
                ate_sim2,
                r.failed,
                ms
            );
        }
        let csv = to_csv(
            gt.iter()
                .zip(&se2.aligned)
                .enumerate()
                .map(|(i, (g, e))| TrajRow {
                    frame: i,
                    gt_x_m: g.x,
                    gt_z_m: g.y,
                    est_x_m: e.x,
                    est_z_m: e.y,
                    vo_heading_deg: r.heading_rad.get(i).copied().flatten().map(f64::to_degrees),
                    inliers: r.inliers.get(i).copied().unwrap_or(0),
                    status: r.status.get(i).copied().unwrap_or(""),
                }),
        )
        .map_err(failed)?;
        let csv_path = a.out.join(format!("trajectory_{}.csv", det.as_str()));
        std::fs::write(&csv_path, csv)
            .map_err(|e| failed(format!("{}: {e}", csv_path.display())))?;
        // the figure shows what the coverage is computed on: start anchored, heading fitted;
        // the dataset's Z is drawn up, X right; the time axis is frames
        let epochs: Vec<Epoch> = anchored
            .iter()
            .zip(&gt)
            .zip(&cov_al)
            .enumerate()
            .map(|(i, ((e, g), c))| Epoch {
                t_us: i as u64 * 1_000_000,
                truth_ned_m: [g.y, g.x, 0.0],
                est_ned_m: [e.y, e.x, 0.0],
                sigma_n_m: c[(1, 1)].max(0.0).sqrt(),
                sigma_e_m: c[(0, 0)].max(0.0).sqrt(),
                cov_ne_m2: c[(0, 1)],
                inliers: 0,
                status: "ok",
                ms: 0.0,
            })
            .collect();
        let png = a.out.join(format!("trajectory_{}.png", det.as_str()));
        crate::eval::plot::trajectory_png(
            &png,
            &epochs,
            2.0,
            &format!(
                "{} on {}: RMSE {:.3} m (SE(2)); drawn with the start anchored and the heading fitted",
                det.as_str(),
                a.dataset.display(),
                st.rmse_m
            ),
            "frame",
            crate::eval::plot::TrackAxes {
                horizontal: "X",
                vertical: "Z",
            },
        )
        .map_err(|e| failed(format!("{}: {e}", png.display())))?;
        rows.push(json!({
            "detector": det.as_str(), "frames": p.ds.images.len(), "failed_pairs": r.failed,
            "rmse_m": st.rmse_m, "mean_m": st.mean_m, "std_m": st.std_m, "ate_se2_m": st.rmse_m,
            "ate_sim2_m": ate_sim2, "sim2_scale": sim2_scale,
            "ms_per_frame": ms, "stage_ms_median": stage_json, "mirrored_axes": se2.mirrored,
            "coverage_k2": cons.coverage(2), "nees_mean": cons.nees_mean(),
            "coverage_epochs": cons.nees_count(), "path_m": path_m, "final_error_m": final_err,
            "final_error_pct_of_path": 100.0 * final_err / path_m, "final_sigma_m": final_sigma,
            "steps_without_covariance": r.stats.no_direction_cov,
            "steps_without_direction": r.stats.no_direction,
            "floor_steps_without_cluster_covariance": r.stats.no_cluster_cov,
            "steps_without_floor": r.stats.no_floor,
            "floor_steps_replaced_by_e": r.stats.essential_fallback,
            "floor_normal_cam": [normal.x, normal.y, normal.z], "focal": focal,
            "camera_offset": lever,
        }));
    }
    let j = json!({
        "dataset": a.dataset.display().to_string(), "scale": label, "ransac_threshold_px": a.ransac_threshold,
        "preprocess": !a.no_preprocess, "processing_size": [w, h], "calibration": p.calib_note,
        "frame_times": p.ds.times_note,
        "tracker": "the forward tracker of `vouch run` (model = \"essential\") with rotation = \"vo\": the vehicle level on its mount, the heading integrated from the steps",
        "motion": match a.motion {
            EvalMotion::Essential => "essential",
            EvalMotion::Floor => "floor",
        },
        "protocol": "eq 2.18 RMSE after SE(2) alignment of the first-camera frame onto the ground truth (no scale); ate_sim2 also fits one global scale",
        "results": rows,
        "covariance": "the tracker's: per step from the solver's residuals (E: Sampson, 5 dof; floor: transfer residuals, Gauss-Newton, at least the cluster-robust covariance over 4x4 regions), raised to the sequence's spread with step_noise sequence, the camera's focal length and principal point (and with VO's rotation the assumed floor normal) as run-wide systematic sources, the integrated heading's error carried into later steps; no scale uncertainty with the ground truth's step length. coverage_k2 / nees_mean: start anchored, first camera heading fitted (rotation about the first point)",
        "step_noise": match a.step_noise {
            StepNoise::Sequence => "residuals, raised per parameter to the Type A spread of consecutive steps (median difference over the last 16, causal; a floor step's translation differenced as the step in metres, so a stop is not read as noise)",
            StepNoise::Residuals => "residuals",
        },
    });
    let text = serde_json::to_string_pretty(&j).map_err(failed)?;
    std::fs::write(a.out.join("summary.json"), &text).map_err(failed)?;
    if a.json {
        println!("{text}");
    }
    Ok(())
}
