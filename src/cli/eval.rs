//! `vouch eval`: forward/underwater VO on a dataset (SUBVO layout) with the essential-matrix
//! pipeline of thesis section 2.3.3, against ground truth.

use super::CliError;
use crate::frontend::{DetectorKind, FrontEnd};
use crate::underwater::{
    align_2d, compose, coverage_2d, error_stats, essential_step, nominal_k, rotation_about_first,
    step_covariance, Dataset, GtFormat, PoseCovariance, UnderwaterPreprocess,
};
use clap::Args;
use nalgebra::{Matrix4, Vector2};
use opencv::core::{Point2f, Vector};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Dataset folder: images/, gt*.csv, camera_calibration.yaml.
    #[arg(long)]
    pub dataset: PathBuf,
    /// Detector (default akaze, the thesis's best underwater).
    #[arg(long, default_value = "akaze")]
    pub detector: String,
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
    /// With --scale floor:H or --motion floor: the optical axis's angle below the horizontal,
    /// degrees. Not given: the floor's normal is estimated from the sequence (the normal most
    /// pairs' homography decompositions agree on).
    #[arg(long)]
    pub camera_tilt_deg: Option<f64>,
    /// Horizontal field of view for the nominal camera used when the calibration fails validation, degrees.
    #[arg(long, default_value_t = 80.0)]
    pub hfov_deg: f64,
    /// Relative standard uncertainty of the focal length used (a rejected calibration means a
    /// nominal camera: 0.15 ≈ ±12° on an 80° field of view), for the stated covariance.
    #[arg(long, default_value_t = 0.15)]
    pub u_focal_rel: f64,
    /// Use every Nth frame (a wider baseline between the frames of a pair).
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// Robust estimator for E: "usac" (OpenCV's USAC_DEFAULT, default: same accuracy on SUBVO
    /// at a sixth of the time) or "ransac" (the thesis's; OpenCV 4.6 runs all 1000 iterations of
    /// the 5-point solver at low inlier ratios, ≈ 1.8 s per 640×360 frame here).
    #[arg(long, default_value = "usac", value_parser = ["ransac", "usac"])]
    pub estimator: String,
    /// Sign prior on the translation direction of each step: "none" (recoverPose's cheirality
    /// decides, the thesis's pipeline), "smooth" (flip t when it points against the previous
    /// step's), or "forward" (t along +z, the optical axis).
    #[arg(long, default_value = "none", value_parser = ["smooth", "forward", "none"])]
    pub sign_prior: String,
    /// Per-step noise of the stated covariance: "residuals" (the inliers' Sampson residuals
    /// through the pose solution) or "sequence" (at least the Type A spread of consecutive steps'
    /// parameters along the sequence, causal, no ground truth).
    #[arg(long, default_value = "residuals", value_parser = ["residuals", "sequence"])]
    pub step_noise: String,
    /// Motion of each step: "essential" (E, recoverPose: the thesis's) or "floor" (the
    /// floor's homography with a fixed normal — --camera-tilt-deg, or the sequence's —,
    /// rotation and t/d by Gauss–Newton: for a camera over a planar floor, where E is
    /// ambiguous; E where the floor gives no step).
    #[arg(long, default_value = "essential", value_parser = ["essential", "floor"])]
    pub motion: String,
    /// Skip the underwater preprocessing (eq 2.17).
    #[arg(long)]
    pub no_preprocess: bool,
    /// Processing width (frames are downscaled to it), px; 0 = full size.
    #[arg(long, default_value_t = 640)]
    pub width_px: i32,
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

struct Run {
    detector: String,
    est: Vec<Vector2<f64>>,
    failed: usize,
    /// Front end (load, detect, match) and essential-matrix step, ms per frame.
    ms: Vec<f64>,
    ms_e: Vec<f64>,
    /// Steps whose translation sign the prior flipped.
    flips: usize,
    cov2: Vec<nalgebra::Matrix2<f64>>,
    no_cov: usize,
    no_floor: usize,
    sigma_px: f64,
}

/// The matched keypoints of every consecutive pair (independent of τ: computed once, reused by
/// every τ the tuner tries), with the front end's time per frame.
pub struct PairMatches {
    pub pairs: Vec<(Vector<Point2f>, Vector<Point2f>)>,
    pub ms: Vec<f64>,
}

/// How steps are turned into a trajectory.
#[derive(Clone, Debug)]
pub struct Solve {
    pub tau_px: f64,
    /// OpenCV method (USAC_DEFAULT or RANSAC).
    pub method: i32,
    /// "smooth", "forward" or "none".
    pub sign_prior: String,
    /// Metres per step; `None` = the ground truth's step length (evaluation only).
    pub fixed_scale_m: Option<f64>,
    /// Scale from the floor homography: (camera height above the floor m, expected floor
    /// normal in the camera frame). Takes precedence over `fixed_scale_m`.
    pub floor: Option<(f64, nalgebra::Vector3<f64>)>,
    /// Relative standard uncertainty of the focal length in use.
    pub u_focal_rel: f64,
    /// Raise each step's covariance to the sequence's Type A spread ([`StepSpread`]).
    pub sequence_spread: bool,
    /// Rotation and direction of each step from the floor's homography with this normal
    /// (camera frame) instead of from E.
    pub floor_motion: Option<nalgebra::Vector3<f64>>,
}

/// Detects and matches every consecutive pair of the dataset.
///
/// # Errors
/// Unreadable images, OpenCV errors.
pub fn match_pairs(
    ds: &Dataset,
    det: DetectorKind,
    preprocess: bool,
    scale_px: f64,
) -> Result<PairMatches, CliError> {
    // SUBVO burns a timestamp into the top-left corner
    let cfg =
        crate::underwater::essential_frontend(det, 1000, 0.8, 1.0, Some([0.0, 0.0, 0.45, 0.12]));
    let mut fe = FrontEnd::new(cfg, None).map_err(|e| CliError::usage(e.to_string()))?;
    if preprocess {
        fe.set_preprocess(Box::new(UnderwaterPreprocess::default()));
    }
    let mut out = PairMatches {
        pairs: Vec::with_capacity(ds.images.len()),
        ms: Vec::with_capacity(ds.images.len()),
    };
    for (i, path) in ds.images.iter().enumerate() {
        let raw = super::pair::read_image(path)?;
        let mut img = opencv::core::Mat::default();
        if scale_px < 1.0 {
            opencv::imgproc::resize(
                &raw,
                &mut img,
                opencv::core::Size::new(0, 0),
                scale_px,
                scale_px,
                opencv::imgproc::INTER_AREA,
            )
            .map_err(|e| CliError::failed(e.to_string()))?;
        } else {
            img = raw;
        }
        let t0 = Instant::now();
        fe.push_frame(&img)
            .map_err(|e| CliError::failed(e.to_string()))?;
        if i == 0 {
            continue;
        }
        out.ms.push(t0.elapsed().as_secs_f64() * 1e3);
        let (src, dst) = fe.correspondences();
        out.pairs.push((src.clone(), dst.clone()));
    }
    Ok(out)
}

/// The trajectory of pairs `range` (positions in the first camera's frame projected onto their
/// own best-fit plane), for one τ.
///
/// # Errors
/// OpenCV errors.
pub fn solve_trajectory(
    m: &PairMatches,
    ds: &Dataset,
    k: &[[f64; 3]; 3],
    sv: &Solve,
    range: std::ops::Range<usize>,
) -> Result<Trajectory, CliError> {
    let mut p = Matrix4::identity();
    let mut pos3 = vec![nalgebra::Vector3::zeros()];
    let mut pc = PoseCovariance::new(sv.u_focal_rel);
    let mut cov3 = vec![nalgebra::Matrix3::zeros()];
    let (mut no_cov, mut sigma_px) = (0usize, Vec::new());
    let (mut no_floor, mut last_floor_m) = (0usize, 0.0f64);
    let (mut failed, mut ms_e) = (0, Vec::new());
    let mut prev_t: Option<nalgebra::Vector3<f64>> = None;
    let mut flips = 0usize;
    let mut spread = crate::underwater::StepSpread::default();
    for i in range {
        let (src, dst) = &m.pairs[i];
        let t1 = Instant::now();
        let mut step = None;
        if let Some(n) = sv.floor_motion {
            // the floor's step with the configured normal: rotation and direction from the
            // plane (E of a planar scene is ambiguous; a turn on the spot leaves E undefined)
            let fl = crate::underwater::plane_step(
                src,
                dst,
                k,
                &n,
                1.0,
                Some(&nalgebra::Matrix3::identity()),
            )
            .map_err(|e| CliError::failed(e.to_string()))?;
            if let Some(f) = fl {
                let t = f.c_m.norm();
                step = Some(crate::underwater::EssentialStep {
                    r: f.r,
                    t_unit: if t > 1e-12 { f.c_m / t } else { f.c_m },
                    inliers: f.inliers,
                    clipped: false,
                });
            }
        }
        // E: the thesis's motion, and the fallback when the floor gives none
        if step.is_none() {
            step = essential_step(src, dst, k, sv.tau_px, 40.0, sv.method)
                .map_err(|e| CliError::failed(e.to_string()))?;
        }
        let s_m = match sv.floor {
            Some((h, n)) => {
                // the length from the pair's own floor solution (its normal free; the fixed
                // sequence normal of --motion floor gave worse lengths: Sim(2) ATE 0.17–0.33 m
                // against 0.075–0.11 m on SUBVO)
                let s = crate::underwater::plane_scale(src, dst, k, &n, h)
                    .map_err(|e| CliError::failed(e.to_string()))?
                    .map(|(s, _)| s);
                if s.is_none() {
                    no_floor += 1;
                }
                // no floor found in this pair: the last metric step length is kept
                let s = s.unwrap_or(last_floor_m);
                last_floor_m = s;
                s
            }
            None => sv.fixed_scale_m.unwrap_or_else(|| {
                let (g0, g1) = (ds.gt_m[i], ds.gt_m[i + 1]);
                (g1[0] - g0[0]).hypot(g1[1] - g0[1])
            }),
        };
        match step {
            Some(mut st) => {
                let flip = match sv.sign_prior.as_str() {
                    "forward" => st.t_unit.z < 0.0,
                    "smooth" => {
                        prev_t.is_some_and(|pt: nalgebra::Vector3<f64>| st.t_unit.dot(&pt) < 0.0)
                    }
                    _ => false,
                };
                if flip {
                    st.t_unit = -st.t_unit;
                    flips += 1;
                }
                prev_t = Some(st.t_unit);
                let spread_var = spread.update(&st);
                let mut c = step_covariance(src, dst, k, &st, sv.tau_px);
                if let (true, Some(v), Some(c)) = (sv.sequence_spread, spread_var, c.as_mut()) {
                    c.0 = crate::underwater::with_spread(&c.0, &v);
                }
                if let Some((_, _, s_px, _)) = c {
                    sigma_px.push(s_px);
                } else {
                    no_cov += 1;
                }
                pc.step(&p, &st, s_m, c.as_ref().map(|c| (&c.0, &c.1)));
                p = compose(&p, &st, s_m)
            }
            None => failed += 1,
        }
        ms_e.push(t1.elapsed().as_secs_f64() * 1e3);
        pos3.push(nalgebra::Vector3::new(p[(0, 3)], p[(1, 3)], p[(2, 3)]));
        cov3.push(pc.position());
    }
    let (est, basis) = plane_projection(&pos3);
    let cov2 = cov3.iter().map(|c| basis * c * basis.transpose()).collect();
    sigma_px.sort_by(f64::total_cmp);
    Ok(Trajectory {
        est,
        cov2,
        failed,
        flips,
        ms_e,
        steps_without_covariance: no_cov,
        steps_without_floor: no_floor,
        sigma_px_median: sigma_px
            .get(sigma_px.len() / 2)
            .copied()
            .unwrap_or(f64::NAN),
    })
}

/// A solved trajectory with its stated covariance.
pub struct Trajectory {
    /// Positions on the motion plane (first camera at the origin), m.
    pub est: Vec<Vector2<f64>>,
    /// Their covariance on the same plane axes, m².
    pub cov2: Vec<nalgebra::Matrix2<f64>>,
    pub failed: usize,
    pub flips: usize,
    pub ms_e: Vec<f64>,
    pub steps_without_covariance: usize,
    /// Steps whose floor homography gave no scale (the previous step length was used).
    pub steps_without_floor: usize,
    /// Median Sampson residual σ of the steps, px.
    pub sigma_px_median: f64,
}

/// The vehicle moves in a plane that the (tilted) camera sees obliquely: camera positions
/// projected onto their own best-fit plane (the two principal directions), not onto the
/// camera's x–z plane — no ground truth involved.
pub fn plane_projection(
    pos3: &[nalgebra::Vector3<f64>],
) -> (Vec<Vector2<f64>>, nalgebra::Matrix2x3<f64>) {
    let n = pos3.len().max(1) as f64;
    let mean = pos3.iter().sum::<nalgebra::Vector3<f64>>() / n;
    let mut cov = nalgebra::Matrix3::zeros();
    for q in pos3 {
        cov += (q - mean) * (q - mean).transpose();
    }
    let eig = cov.symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let (e1, e2) = (
        eig.eigenvectors.column(idx[0]).into_owned(),
        eig.eigenvectors.column(idx[1]).into_owned(),
    );
    let basis = nalgebra::Matrix2x3::from_rows(&[e1.transpose(), e2.transpose()]);
    (
        pos3.iter()
            .map(|q| Vector2::new((q - mean).dot(&e1), (q - mean).dot(&e2)))
            .collect(),
        basis,
    )
}

/// RMSE (eq 2.18) after SE(2) alignment onto the ground truth, trying the mirrored axes too:
/// (rmse, mean, std, aligned estimate, mirrored).
pub fn se2_score(
    est: &[Vector2<f64>],
    gt: &[Vector2<f64>],
) -> ((f64, f64, f64), Vec<Vector2<f64>>, bool) {
    let mirrored: Vec<Vector2<f64>> = est.iter().map(|v| Vector2::new(-v.x, v.y)).collect();
    let (se2a, _) = align_2d(est, gt, false);
    let (se2b, _) = align_2d(&mirrored, gt, false);
    let (ea, eb) = (error_stats(&se2a, gt), error_stats(&se2b, gt));
    if ea.0 <= eb.0 {
        (ea, se2a, false)
    } else {
        (eb, se2b, true)
    }
}

/// The OpenCV method of `--estimator`.
pub fn method_of(name: &str) -> i32 {
    if name == "usac" {
        opencv::calib3d::USAC_DEFAULT
    } else {
        opencv::calib3d::RANSAC
    }
}

/// `--scale floor:H`: the camera H m above a flat floor.
fn floor_of(a: &EvalArgs) -> Result<Option<f64>, CliError> {
    let Some(h) = a.scale.strip_prefix("floor:") else {
        if a.scale != "gt" && a.scale.parse::<f64>().is_err() {
            return Err(CliError::usage(format!(
                "--scale '{}': expected gt, a number of metres per frame, or floor:HEIGHT_M",
                a.scale
            )));
        }
        return Ok(None);
    };
    let h: f64 =
        h.parse().ok().filter(|v: &f64| *v > 0.0).ok_or_else(|| {
            CliError::usage(format!("--scale floor:{h}: height must be positive, m"))
        })?;
    Ok(Some(h))
}

/// The floor's normal (camera frame) the sequence's pairs agree on: the decompositions of
/// their homographies that put the floor below and in front of the camera, the normal most of
/// them share within 5° (a spurious solution moves with the motion, the floor does not).
fn sequence_normal(
    m: &PairMatches,
    k: &[[f64; 3]; 3],
    det: DetectorKind,
) -> Result<nalgebra::Vector3<f64>, CliError> {
    let mut cands = Vec::new();
    for (src, dst) in &m.pairs {
        cands.extend(
            crate::underwater::floor_normal_candidates(src, dst, k, 0.02)
                .map_err(|e| CliError::failed(e.to_string()))?,
        );
    }
    let (n, agree) = crate::underwater::consensus_normal(&cands, 5.0).ok_or_else(|| {
        CliError::failed(
            "no pair's homography gives a floor normal: give --camera-tilt-deg".to_string(),
        )
    })?;
    eprintln!(
        "eval: {}: floor normal from the sequence ({agree} of {} candidates agree within 5°): optical axis {:.1}° below the floor's plane, roll {:.1}°",
        det.as_str(),
        cands.len(),
        n.z.atan2(n.y).to_degrees(),
        n.x.atan2(n.y).to_degrees()
    );
    Ok(n)
}

/// The floor's normal in the camera frame (x right, y down, z forward) for an optical axis
/// `tilt_deg` below the horizontal.
fn tilt_normal(tilt_deg: f64) -> nalgebra::Vector3<f64> {
    let t = tilt_deg.to_radians();
    nalgebra::Vector3::new(0.0, t.cos(), t.sin())
}

fn eval_one(
    a: &EvalArgs,
    ds: &Dataset,
    det: DetectorKind,
    k: &[[f64; 3]; 3],
    scale_px: f64,
) -> Result<Run, CliError> {
    let m = match_pairs(ds, det, !a.no_preprocess, scale_px)?;
    let floor_h = floor_of(a)?;
    let normal = if floor_h.is_some() || a.motion == "floor" {
        Some(match a.camera_tilt_deg {
            Some(t) => tilt_normal(t),
            None => sequence_normal(&m, k, det)?,
        })
    } else {
        None
    };
    let sv = Solve {
        tau_px: a.ransac_threshold,
        method: method_of(&a.estimator),
        sign_prior: a.sign_prior.clone(),
        fixed_scale_m: a.scale.parse::<f64>().ok(),
        floor: floor_h.zip(normal),
        u_focal_rel: a.u_focal_rel,
        sequence_spread: a.step_noise == "sequence",
        floor_motion: if a.motion == "floor" { normal } else { None },
    };
    let tr = solve_trajectory(&m, ds, k, &sv, 0..m.pairs.len())?;
    Ok(Run {
        detector: det.as_str().into(),
        est: tr.est,
        cov2: tr.cov2,
        failed: tr.failed,
        ms: m.ms,
        ms_e: tr.ms_e,
        flips: tr.flips,
        no_cov: tr.steps_without_covariance,
        no_floor: tr.steps_without_floor,
        sigma_px: tr.sigma_px_median,
    })
}

/// A dataset ready for the essential-matrix pipeline: every `stride`-th frame, the processing
/// scale for `width_px`, and the camera matrix (the dataset's calibration if it passes
/// validation, else a nominal camera of `hfov_deg`, with the reasons in `calib_note`).
pub struct Prepared {
    pub ds: Dataset,
    pub scale_px: f64,
    pub w: u32,
    pub h: u32,
    pub k: [[f64; 3]; 3],
    pub calib_note: Vec<String>,
}

/// # Errors
/// Unreadable dataset, stride 0.
pub fn prepare(
    dir: &std::path::Path,
    stride: usize,
    width_px: i32,
    hfov_deg: f64,
    cmd: &str,
) -> Result<Prepared, CliError> {
    let mut ds =
        Dataset::load(dir, &GtFormat::default()).map_err(|e| CliError::failed(e.to_string()))?;
    if stride == 0 {
        return Err(CliError::usage("--stride must be ≥ 1"));
    }
    ds.images = ds.images.iter().step_by(stride).cloned().collect();
    ds.gt_m = ds.gt_m.iter().step_by(stride).copied().collect();
    let first = super::pair::read_image(&ds.images[0])?;
    use opencv::prelude::MatTraitConst;
    let (w0, h0) = (first.cols() as u32, first.rows() as u32);
    let scale_px = if width_px > 0 {
        (f64::from(width_px) / f64::from(w0)).min(1.0)
    } else {
        1.0
    };
    let (w, h) = (
        (f64::from(w0) * scale_px).round() as u32,
        (f64::from(h0) * scale_px).round() as u32,
    );
    let mut calib_note = Vec::new();
    let k = match &ds.calibration {
        Some(c) => {
            let warn = c.validate(w0, h0);
            if warn.is_empty() {
                let mut k = c.k;
                for row in k.iter_mut().take(2) {
                    for v in row.iter_mut() {
                        *v *= scale_px;
                    }
                }
                calib_note.push("calibration used".to_string());
                k
            } else {
                for m in &warn {
                    eprintln!("{cmd}: calibration rejected: {m}");
                }
                calib_note.extend(warn);
                calib_note.push(format!("using a nominal camera: HFOV {hfov_deg}°, principal point at the centre, no distortion"));
                nominal_k(w, h, hfov_deg)
            }
        }
        None => {
            calib_note.push(format!("no calibration: nominal HFOV {hfov_deg}°"));
            nominal_k(w, h, hfov_deg)
        }
    };
    Ok(Prepared {
        ds,
        scale_px,
        w,
        h,
        k,
        calib_note,
    })
}

/// # Errors
/// Unreadable dataset or images, bad arguments.
pub fn run(a: &EvalArgs) -> Result<(), CliError> {
    let Prepared {
        ds,
        scale_px,
        w,
        h,
        k,
        calib_note,
    } = prepare(&a.dataset, a.stride, a.width_px, a.hfov_deg, "eval")?;
    let dets: Vec<DetectorKind> = if a.all_detectors {
        vec![
            DetectorKind::Orb,
            DetectorKind::Sift,
            DetectorKind::Brisk,
            DetectorKind::Kaze,
            DetectorKind::Akaze,
        ]
    } else {
        vec![DetectorKind::parse(&a.detector).map_err(CliError::usage)?]
    };
    std::fs::create_dir_all(&a.out)
        .map_err(|e| CliError::failed(format!("{}: {e}", a.out.display())))?;
    let gt: Vec<Vector2<f64>> = ds.gt_m.iter().map(|g| Vector2::new(g[0], g[1])).collect();
    let scale_label = if a.scale.parse::<f64>().is_ok() {
        format!("constant {} m per frame", a.scale)
    } else if let Some(h) = a.scale.strip_prefix("floor:") {
        format!(
            "floor homography, camera {h} m above a flat floor, {} (metric, no ground truth)",
            a.camera_tilt_deg
                .map_or("floor normal from the sequence".to_string(), |t| format!(
                    "tilted {t}° down"
                ))
        )
    } else {
        "ground-truth step length (evaluation only)".to_string()
    };
    let mut rows = Vec::new();
    if !a.json {
        println!(
            "{} frames, scale: {scale_label}, τ = {} px, {}×{}",
            ds.images.len(),
            a.ransac_threshold,
            w,
            h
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
    for det in dets {
        let r = eval_one(a, &ds, det, &k, scale_px)?;
        // eq 2.18 on the trajectory in the ground truth's frame: the estimate is expressed in the
        // first camera's frame, so it is rotated into the ground truth's (SE(2), no scale) first;
        // the camera's mirror image is tried too (the ground truth's handedness is not stated)
        let (stats, se2, mirror) = se2_score(&r.est, &gt);
        let est: Vec<Vector2<f64>> = if mirror {
            r.est.iter().map(|v| Vector2::new(-v.x, v.y)).collect()
        } else {
            r.est.clone()
        };
        let (sim2, s) = align_2d(&est, &gt, true);
        // coverage of the stated covariance with the start anchored (the covariance is zero
        // there) and the first camera's heading fitted: rotation about the first point
        let m = if mirror {
            nalgebra::Matrix2::new(-1.0, 0.0, 0.0, 1.0)
        } else {
            nalgebra::Matrix2::identity()
        };
        let rot = rotation_about_first(&est, &gt);
        let anchored: Vec<Vector2<f64>> = est.iter().map(|e| rot * (e - est[0]) + gt[0]).collect();
        let cov_al: Vec<nalgebra::Matrix2<f64>> = r
            .cov2
            .iter()
            .map(|c| rot * m * c * m.transpose() * rot.transpose())
            .collect();
        let (cov_k2, nees, n_cov) = coverage_2d(&anchored, &gt, &cov_al);
        let final_sigma = cov_al.last().map_or(f64::NAN, |c| c.trace().sqrt());
        let ate_sim2 = error_stats(&sim2, &gt).0;
        // relative error per travelled distance: the final error over the true path length
        let path_m: f64 = gt.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
        let final_err = match (se2.last(), gt.last()) {
            (Some(e), Some(g)) => (e - g).norm(),
            _ => f64::NAN,
        };
        let med = |v: &[f64]| {
            let mut m = v.to_vec();
            m.sort_by(f64::total_cmp);
            m.get(m.len() / 2).copied().unwrap_or(f64::NAN)
        };
        let ms_med = med(&r.ms) + med(&r.ms_e);
        eprintln!(
            "eval: {}: front end {:.1} ms, essential matrix {:.1} ms per frame (median); {} of {} translation signs flipped by the prior",
            r.detector,
            med(&r.ms),
            med(&r.ms_e),
            r.flips,
            r.est.len().saturating_sub(1)
        );
        if !a.json {
            println!(
                "{:7} {:>8.3} {:>8.3} {:>8.3} {:>10.3} {:>10.3} {:>7} {:>9.1}",
                r.detector, stats.0, stats.1, stats.2, stats.0, ate_sim2, r.failed, ms_med
            );
        }
        let mut csv = String::from("frame,gt_x_m,gt_z_m,est_x_m,est_z_m\n");
        for (i, (g, e)) in gt.iter().zip(&se2).enumerate() {
            csv.push_str(&format!(
                "{i},{:.6},{:.6},{:.6},{:.6}\n",
                g.x, g.y, e.x, e.y
            ));
        }
        std::fs::write(a.out.join(format!("trajectory_{}.csv", r.detector)), csv)
            .map_err(|e| CliError::failed(e.to_string()))?;
        // the figure shows what the coverage is computed on: start anchored, heading fitted;
        // the dataset's Z is drawn as north (up), X as east (right); the time axis is frames
        let epochs: Vec<crate::sitl::Epoch> = anchored
            .iter()
            .zip(&gt)
            .enumerate()
            .map(|(i, (e, g))| {
                let c = cov_al
                    .get(i)
                    .copied()
                    .unwrap_or_else(nalgebra::Matrix2::zeros);
                crate::sitl::Epoch {
                    t_us: i as u64 * 1_000_000,
                    truth_ned_m: [g.y, g.x, 0.0],
                    est_ned_m: [e.y, e.x, 0.0],
                    sigma_n_m: c[(1, 1)].max(0.0).sqrt(),
                    sigma_e_m: c[(0, 0)].max(0.0).sqrt(),
                    cov_ne_m2: c[(0, 1)],
                    inliers: 0,
                    status: "ok",
                    ms: 0.0,
                }
            })
            .collect();
        let png = a.out.join(format!("trajectory_{}.png", r.detector));
        crate::plot::trajectory_png(
            &png,
            &epochs,
            2.0,
            &format!(
                "{} on {}: RMSE {:.3} m (SE(2)); drawn with the start anchored and the heading fitted; Z up, X right",
                r.detector,
                a.dataset.display(),
                stats.0
            ),
            "frame",
        )
        .map_err(|e| CliError::failed(format!("{}: {e}", png.display())))?;
        rows.push(json!({
            "detector": r.detector, "frames": ds.images.len(), "failed_pairs": r.failed,
            "rmse_m": stats.0, "mean_m": stats.1, "std_m": stats.2, "ate_se2_m": stats.0, "ate_sim2_m": ate_sim2, "sim2_scale": s,
            "ms_per_frame": ms_med, "mirrored_axes": mirror, "coverage_k2": cov_k2, "nees_mean": nees,
            "coverage_epochs": n_cov, "path_m": path_m, "final_error_m": final_err,
            "final_error_pct_of_path": 100.0 * final_err / path_m, "final_sigma_m": final_sigma, "steps_without_covariance": r.no_cov, "steps_without_floor": r.no_floor,
            "sampson_sigma_px_median": r.sigma_px, "sign_flips": r.flips,
        }));
    }
    let j = json!({
        "dataset": a.dataset.display().to_string(), "scale": scale_label, "ransac_threshold_px": a.ransac_threshold,
        "preprocess": !a.no_preprocess, "processing_size": [w, h], "calibration": calib_note,
        "protocol": "eq 2.18 RMSE after SE(2) alignment of the first-camera frame onto the ground truth (no scale); ate_sim2 also fits one global scale",
        "results": rows,
        "covariance": "per step from the inliers' Sampson residuals through the pose solution (Gauss-Newton, 5 dof), propagated through the composition to first order; no scale uncertainty (the scale is the ground truth's step length here). coverage_k2 / nees_mean: start anchored, first camera heading fitted (rotation about the first point)",
        "step_noise": if a.step_noise == "sequence" { "residuals, raised per parameter to the Type A spread of consecutive steps (window 16, causal)" } else { "residuals" },
    });
    let text = serde_json::to_string_pretty(&j).unwrap_or_default();
    std::fs::write(a.out.join("summary.json"), &text)
        .map_err(|e| CliError::failed(e.to_string()))?;
    if a.json {
        println!("{text}");
    }
    Ok(())
}
