//! A recorded forward/oblique sequence (SUBVO layout) through the tracker `vouch run` flies with
//! `model = "essential"`: the frames go through [`FrameStep`], the same per-frame step as on the
//! vehicle. A dataset has no autopilot: the tracker runs with `rotation = "vo"` (the vehicle
//! level on its mount, the heading integrated from VO), the camera's tilt given or estimated
//! from the sequence's floor homographies, and the height given (`floor:H`) or not needed.

use super::dataset::{Dataset, DatasetError, GtFormat};
use super::metrics::median;
use crate::config::{Config, MotionModel, RotationSource, StepNoise, StepScale};
use crate::core::forward::{consensus_normal, floor_normal_candidates};
use crate::core::selfcal::{estimate_focal, FocalFit, PairPx};
use crate::core::{Attitude, FrameInput, Intrinsics};
use crate::frontend::solvers::{floor_homography, RobustKind};
use crate::frontend::{DetectorKind, StageTimes};
use crate::tracker::sensors::Given;
use crate::tracker::{ForwardStats, ForwardTracker, FrameStatus, FrameStep, Matched, TrackerError};
use nalgebra::{Matrix2, Vector2, Vector3};
use opencv::core::Mat;
use opencv::prelude::*;
use std::path::Path;
use std::time::Instant;

/// Frames of a dataset whose file names carry no time are this far apart, µs.
pub const FRAME_PERIOD_US: u64 = 1_000_000;

/// Why a sequence could not be evaluated.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Tracker(#[from] TrackerError),
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error(transparent)]
    Image(#[from] vouch_hal::HalError),
    #[error("{0}")]
    Invalid(String),
}

/// Reads an image file (colour as captured).
///
/// # Errors
/// A missing file or one that does not decode.
pub fn read_image(p: &Path) -> Result<Mat, EvalError> {
    Ok(vouch_hal::image::read(p, opencv::imgcodecs::IMREAD_COLOR)?)
}

/// A dataset ready for the forward tracker: every `stride`-th frame, the processing scale, the
/// camera (the dataset's calibration if it passes validation, else a nominal camera).
pub struct Prepared {
    pub ds: Dataset,
    /// Frames are downscaled by this before processing.
    pub scale_px: f64,
    /// The camera at the processing size.
    pub intrinsics: Intrinsics,
    /// The calibration's distortion coefficients (when it is used).
    pub distortion: Vec<f64>,
    /// What was decided about the calibration, and why.
    pub calib_note: Vec<String>,
    /// The calibration was rejected (its reasons are in `calib_note`).
    pub calib_rejected: bool,
    /// The frames' size on disk (the first frame's), px.
    pub source_size: (u32, u32),
    /// A wide (16-bit) frame's gain, held along the sequence in the order frames are read.
    pub gain: std::sync::Mutex<vouch_hal::image::WideGain>,
}

impl Prepared {
    /// The dataset's calibration is in use (present and not rejected): otherwise the camera is
    /// the nominal one, its principal point assumed at the centre.
    pub fn calibrated(&self) -> bool {
        self.ds.calibration.is_some() && !self.calib_rejected
    }
}

/// # Errors
/// Unreadable dataset, stride 0, implausible field of view.
pub fn prepare(
    dir: &Path,
    stride: usize,
    width_px: u32,
    hfov_deg: f64,
) -> Result<Prepared, EvalError> {
    if stride == 0 {
        return Err(EvalError::Invalid("--stride must be ≥ 1".into()));
    }
    let mut ds = Dataset::load(dir, &GtFormat::default())?;
    ds.stride(stride);
    if ds.images.len() < 2 {
        return Err(EvalError::Invalid(format!(
            "--stride {stride} leaves {} frame(s); at least 2 are needed",
            ds.images.len()
        )));
    }
    prepare_dataset(ds, width_px, hfov_deg)
}

/// [`prepare`] for a dataset already read (e.g. [`Dataset::frames`], which has at least 2
/// frames).
///
/// # Errors
/// No frames, an unreadable first frame, an implausible field of view.
pub fn prepare_dataset(ds: Dataset, width_px: u32, hfov_deg: f64) -> Result<Prepared, EvalError> {
    if !(hfov_deg > 1.0 && hfov_deg < 179.0) {
        return Err(EvalError::Invalid(format!(
            "--hfov-deg {hfov_deg}: a field of view between 1° and 179° is needed"
        )));
    }
    let first = ds
        .images
        .first()
        .ok_or_else(|| EvalError::Invalid("no frames".into()))
        .and_then(|p| read_image(p))?;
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
    let mut calib_rejected = false;
    let (intrinsics, distortion) = match &ds.calibration {
        Some(c) => {
            let warn = c.validate(w0, h0);
            if warn.is_empty() {
                calib_note.push("calibration used (fx; square pixels assumed)".to_string());
                (
                    Intrinsics {
                        focal_px: c.k[0][0] * scale_px,
                        cx_px: c.k[0][2] * scale_px,
                        cy_px: c.k[1][2] * scale_px,
                        width_px: w,
                        height_px: h,
                    },
                    c.dist.clone(),
                )
            } else {
                calib_rejected = true;
                calib_note.extend(warn);
                calib_note.push(format!("using a nominal camera: HFOV {hfov_deg}°, principal point at the centre (u {} % of the width), no distortion", 100.0 * NOMINAL_PRINCIPAL_U_REL));
                (Intrinsics::from_hfov(w, h, hfov_deg), Vec::new())
            }
        }
        None => {
            calib_note.push(format!("no calibration: nominal HFOV {hfov_deg}°, principal point at the centre (u {} % of the width)", 100.0 * NOMINAL_PRINCIPAL_U_REL));
            (Intrinsics::from_hfov(w, h, hfov_deg), Vec::new())
        }
    };
    Ok(Prepared {
        ds,
        scale_px,
        intrinsics,
        distortion,
        calib_note,
        calib_rejected,
        source_size: (w0, h0),
        gain: std::sync::Mutex::new(vouch_hal::image::WideGain::default()),
    })
}

impl Prepared {
    /// Frame `i` at the processing size.
    ///
    /// # Errors
    /// Unreadable image, OpenCV errors.
    pub fn frame(&self, i: usize) -> Result<Mat, EvalError> {
        let path =
            self.ds.images.get(i).ok_or_else(|| {
                EvalError::Invalid(format!("frame {i} of {}", self.ds.images.len()))
            })?;
        let raw = {
            // a poisoned lock is a panic elsewhere; the gain itself is still whole
            let mut g = self
                .gain
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            vouch_hal::image::read_with(path, opencv::imgcodecs::IMREAD_COLOR, &mut g)?
        };
        let size = (raw.cols().max(0) as u32, raw.rows().max(0) as u32);
        if size != self.source_size {
            // one camera's frames: another size would be stretched to the first's, or measured
            // with its focal length
            return Err(EvalError::Invalid(format!(
                "{}: {}×{} px, but the sequence's first frame is {}×{}: one camera's frames are expected",
                path.display(),
                size.0,
                size.1,
                self.source_size.0,
                self.source_size.1
            )));
        }
        if self.scale_px >= 1.0 {
            return Ok(raw);
        }
        let mut img = Mat::default();
        opencv::imgproc::resize(
            &raw,
            &mut img,
            opencv::core::Size::new(
                self.intrinsics.width_px as i32,
                self.intrinsics.height_px as i32,
            ),
            0.0,
            0.0,
            opencv::imgproc::INTER_AREA,
        )?;
        Ok(img)
    }

    /// Capture time of frame `i`: from the file names, else [`FRAME_PERIOD_US`] apart, µs.
    pub fn time_us(&self, i: usize) -> u64 {
        self.ds
            .times_us
            .as_ref()
            .and_then(|t| t.get(i).copied())
            .unwrap_or(i as u64 * FRAME_PERIOD_US)
    }

    /// The ground truth's positions (x lateral, z forward), m.
    pub fn truth(&self) -> Vec<Vector2<f64>> {
        self.ds
            .gt_m
            .iter()
            .map(|g| Vector2::new(g[0], g[1]))
            .collect()
    }
}

/// How each step gets its length in an evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EvalScale {
    /// The ground truth's step length (evaluation only).
    Truth,
    /// A constant, m per frame.
    Fixed(f64),
    /// The floor's homography with the camera this many metres above a flat floor.
    Floor(f64),
}

/// What `vouch eval` runs the tracker with.
#[derive(Clone, Debug)]
pub struct SequenceSettings {
    pub detector: DetectorKind,
    pub ransac_threshold_px: f64,
    pub robust: RobustKind,
    pub motion: MotionModel,
    pub scale: EvalScale,
    /// The optical axis's angle below the floor, degrees; `None`: estimated from the sequence.
    pub camera_tilt_deg: Option<f64>,
    pub u_focal_rel: f64,
    pub step_noise: StepNoise,
    pub preprocess: bool,
    /// σ of the motion while a pair gives no step, m/s per axis (the configuration's
    /// `unobserved_speed_sigma_m_s`).
    pub unobserved_speed_m_s: f64,
}

/// The configuration the tracker runs with on a dataset: the forward pipeline with the VO
/// heading, the mount from the floor normal (camera frame) or level, detection at the
/// processing size (which `--width-px` already chose), SUBVO's overlay masked.
pub fn sequence_config(
    p: &Prepared,
    s: &SequenceSettings,
    normal_cam: Option<Vector3<f64>>,
) -> Config {
    let mut c = Config {
        model: crate::config::ModelChoice::Essential,
        ..Config::default()
    };
    c.camera.width_px = p.intrinsics.width_px;
    c.camera.height_px = p.intrinsics.height_px;
    c.camera.focal_px = Some(p.intrinsics.focal_px);
    c.camera.cx_px = Some(p.intrinsics.cx_px);
    c.camera.cy_px = Some(p.intrinsics.cy_px);
    c.camera.distortion = p.distortion.clone();
    c.camera.mount = crate::config::MountKind::Forward;
    if let Some(n) = normal_cam {
        // a forward mount pitched by p and rolled by r sees the floor's normal (sin r·cos p,
        // cos r·cos p, −sin p) in the camera frame
        c.camera.mount_pitch_deg = (-n.z.clamp(-1.0, 1.0).asin()).to_degrees();
        c.camera.mount_roll_deg = n.x.atan2(n.y).to_degrees();
    }
    let e = &mut c.essential;
    e.detector = s.detector;
    e.detect_width_px = 0;
    e.max_features = 1000;
    e.ratio_test = 0.8;
    e.ransac_threshold_px = s.ransac_threshold_px;
    e.robust = s.robust;
    e.preprocess = s.preprocess;
    e.mask_rect = Some(Dataset::SUBVO_OVERLAY);
    e.rotation = RotationSource::Vo;
    e.motion = match s.motion {
        MotionModel::Auto => MotionModel::Essential,
        m => m,
    };
    e.step_noise = s.step_noise;
    e.scale = match s.scale {
        EvalScale::Truth => StepScale::Given,
        EvalScale::Fixed(m) => {
            e.speed_m_s = m;
            StepScale::Speed
        }
        EvalScale::Floor(_) => StepScale::Floor,
    };
    c.uncertainty.u_focal_rel = s.u_focal_rel;
    if !p.calibrated() {
        // the nominal camera's principal point is the centre, known to the u a lens centred on
        // its sensor has (the value self-calibration and `vouch calibrate` state), not the
        // configuration's 1 px of a calibrated camera
        c.uncertainty.u_principal_px = NOMINAL_PRINCIPAL_U_REL * f64::from(p.intrinsics.width_px);
    }
    c.uncertainty.unobserved_speed_sigma_m_s = s.unobserved_speed_m_s;
    // the start is the origin of the evaluation: no initial uncertainty
    c.uncertainty.u_x0_m = 0.0;
    c.uncertainty.u_y0_m = 0.0;
    c
}

/// The floor's normal (camera frame) the sequence's pairs agree on: the decompositions of their
/// homographies that put the floor below and in front of the camera, the normal most of them
/// share within 5° (a spurious solution moves with the motion, the floor does not). Returns
/// (normal, agreeing, candidates).
///
/// # Errors
/// Unreadable frames, OpenCV errors.
pub fn sequence_normal(
    p: &Prepared,
    cfg: &Config,
) -> Result<Option<(Vector3<f64>, usize, usize)>, EvalError> {
    Ok(floor_pairs(p, &match_sequence(p, cfg)?)?.normal)
}

/// What the floor's homographies of a sequence's pairs say: their inliers (for
/// [`crate::core::selfcal`]) and the normal their decompositions agree on, as
/// [`sequence_normal`] returns it.
pub struct FloorPairs {
    pub pairs: Vec<PairPx>,
    pub normal: Option<(Vector3<f64>, usize, usize)>,
}

/// The floor's homography of every matched pair (RANSAC: the inliers are the same whatever the
/// camera), decomposed with the camera of `p`.
///
/// # Errors
/// OpenCV errors.
pub fn floor_pairs(p: &Prepared, matches: &[Matched]) -> Result<FloorPairs, EvalError> {
    let k = p.intrinsics.k();
    let mut cands = Vec::new();
    let mut pairs = Vec::new();
    for m in matches {
        if let Matched::Pair(src, dst) = m {
            if let Some(fh) = floor_homography(src, dst, &k)? {
                cands.extend(floor_normal_candidates(&fh.solutions, 0.02));
                pairs.push(PairPx::new(fh.src, fh.dst, &fh.h));
            }
        }
    }
    Ok(FloorPairs {
        pairs,
        normal: consensus_normal(&cands, 5.0).map(|(n, agree)| (n, agree, cands.len())),
    })
}

/// Standard uncertainty of a nominal camera's principal point (the image centre), per axis, as
/// a fraction of the image width: a lens centred on its sensor to about 1 % (calibrations of
/// consumer and machine-vision cameras put it 0.5–2 % off the centre).
pub const NOMINAL_PRINCIPAL_U_REL: f64 = 0.01;

/// What a sequence says about its camera's focal length ([`self_calibrate`]).
pub struct SelfCalibration {
    /// The floor normal the pairs' decompositions agree on, as [`sequence_normal`] returns it.
    pub consensus: Option<(Vector3<f64>, usize, usize)>,
    /// The fit, when one could be made.
    pub fit: Option<FocalFit>,
    /// Why the focal length is not to be used (or could not be estimated); `None`: use it.
    pub refused: Option<String>,
}

/// A fit's figures for a report (`vouch eval`'s `focal`, `vouch calibrate --sequence`'s JSON),
/// at the processing size `width_px`.
pub fn fit_json(fit: &FocalFit, width_px: u32, normal_fitted: bool) -> serde_json::Value {
    serde_json::json!({
        "focal_px": fit.focal_px, "hfov_deg": Intrinsics::hfov_deg_of(fit.focal_px, width_px),
        "u_rel": fit.u_rel, "u_rel_residuals": fit.u_rel_residuals,
        "u_rel_jackknife": fit.u_rel_jackknife, "u_rel_principal_point": fit.u_rel_principal,
        "homography_rms_px": fit.homography_rms_px, "rms_px": fit.rms_px, "pairs": fit.pairs,
        "points": fit.points, "turned_deg": fit.turned_deg,
        "normal_cam": [fit.normal_cam.x, fit.normal_cam.y, fit.normal_cam.z],
        "normal_fitted": normal_fitted,
    })
}

/// The focal length from the sequence's floor motion ([`crate::core::selfcal`]) with the camera
/// of `p` as the start, the floor normal `given` (kept) or the one the pairs agree on (fitted);
/// refused unless the camera passes the plausibility check of a calibration
/// ([`crate::calib::plausibility`]: the field of view), the floor's motion is rigid
/// ([`FocalFit::not_rigid`]) and u below `u_nominal_rel`, the start's.
///
/// # Errors
/// Unreadable frames, OpenCV errors.
pub fn self_calibrate(
    p: &Prepared,
    cfg: &Config,
    given: Option<Vector3<f64>>,
    u_nominal_rel: f64,
) -> Result<SelfCalibration, EvalError> {
    let fp = floor_pairs(p, &match_sequence(p, cfg)?)?;
    let start = given.or(fp.normal.map(|n| n.0));
    let mut out = SelfCalibration {
        consensus: fp.normal,
        fit: None,
        refused: None,
    };
    let Some(n0) = start else {
        out.refused = Some("no pair's homography gives a floor normal".into());
        return Ok(out);
    };
    let i = p.intrinsics;
    let fit = match estimate_focal(
        &fp.pairs,
        i.cx_px,
        i.cy_px,
        i.focal_px,
        n0,
        given.is_some(),
        NOMINAL_PRINCIPAL_U_REL * f64::from(i.width_px),
    ) {
        Ok(f) => f,
        Err(why) => {
            out.refused = Some(why);
            return Ok(out);
        }
    };
    let (f, cx, cy) = (fit.focal_px, i.cx_px, i.cy_px);
    let implausible = crate::calib::plausibility(
        &[[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]],
        &[],
        i.width_px,
        i.height_px,
    );
    out.refused = if !implausible.is_empty() {
        Some(implausible.join("; "))
    } else if let Some(why) = fit.not_rigid() {
        Some(why)
    } else {
        (fit.u_rel >= u_nominal_rel).then(|| {
            format!(
                "u {:.1} % is not below the starting camera's {:.1} %",
                100.0 * fit.u_rel,
                100.0 * u_nominal_rel
            )
        })
    };
    out.fit = Some(fit);
    Ok(out)
}

/// The floor normal of a camera whose optical axis is `tilt_deg` below the horizontal.
pub fn tilt_normal(tilt_deg: f64) -> Vector3<f64> {
    let t = tilt_deg.to_radians();
    Vector3::new(0.0, t.cos(), t.sin())
}

/// A trajectory the tracker gave on a sequence.
#[derive(Clone, Debug)]
pub struct SequenceRun {
    /// Positions (north = the first camera's forward direction, east = its right), m; one per
    /// frame, the first at the origin.
    pub est: Vec<Vector2<f64>>,
    /// Their stated covariance, m².
    pub cov: Vec<Matrix2<f64>>,
    /// Per frame: VO's own heading since the first frame, rad (positive to the right; `None`
    /// where the autopilot's attitude gives it), the step's inliers, its status label.
    pub heading_rad: Vec<Option<f64>>,
    pub inliers: Vec<usize>,
    pub status: Vec<&'static str>,
    /// Pairs without a step.
    pub failed: usize,
    /// Wall-clock time of the per-frame step (front end + model), ms, one per pair.
    pub ms: Vec<f64>,
    /// The front end's part of each of them, by stage.
    pub stages: Vec<StageTimes>,
    pub stats: ForwardStats,
}

/// Where the per-frame step's time went: medians over frames, ms.
#[derive(Debug, serde::Serialize)]
pub struct StageMedians {
    /// Eq 2.17 (part of `load`).
    pub preprocess: f64,
    /// Preprocessing, gray conversion, image checks, the KLT pyramid.
    pub load: f64,
    /// KLT forward–backward, the homography RANSAC, the fallbacks.
    pub associate: f64,
    /// Replenishing detection (0 on a frame that only tracked).
    pub detect: f64,
    /// The step and its covariance (floor homography or essential matrix, the uncertainty).
    pub model: f64,
}

/// The stage medians of frames whose whole step took `ms` and whose front end's stages were
/// `stages` (one each); the model is what the front end's stages leave of the step.
pub fn stage_medians(ms: &[f64], stages: &[StageTimes]) -> StageMedians {
    let stage = |f: fn(&StageTimes) -> f64| median(stages.iter().map(f));
    StageMedians {
        preprocess: stage(|s| s.preprocess_ms),
        load: stage(|s| s.load_ms),
        associate: stage(|s| s.associate_ms),
        detect: stage(|s| s.detect_ms),
        model: median(
            ms.iter()
                .zip(stages)
                .map(|(t, s)| t - s.load_ms - s.associate_ms - s.detect_ms),
        ),
    }
}

/// Runs every frame of `p` through the per-frame step with configuration `cfg` (from
/// [`sequence_config`]); the truth's step lengths are given with `EvalScale::Truth`, the floor
/// height with `EvalScale::Floor`.
///
/// # Errors
/// Unreadable frames, a tracker that cannot be made, OpenCV errors.
pub fn run_sequence(
    p: &Prepared,
    cfg: &Config,
    scale: EvalScale,
) -> Result<SequenceRun, EvalError> {
    run_frames(p, cfg, scale, |i| p.frame(i))
}

/// [`run_sequence`] with the frames (at the processing size) from `frame` (e.g. decoded
/// beforehand, for timing).
///
/// # Errors
/// Unreadable frames, a tracker that cannot be made, OpenCV errors.
pub fn run_frames(
    p: &Prepared,
    cfg: &Config,
    scale: EvalScale,
    mut frame: impl FnMut(usize) -> Result<Mat, EvalError>,
) -> Result<SequenceRun, EvalError> {
    let height_m = match scale {
        EvalScale::Floor(h) => h,
        _ => 1.0,
    };
    let sensors = Given(Ok(FrameInput {
        attitude: Attitude::default(),
        depth_m: height_m,
        held_var: [0.0; 4],
    }));
    let mut step = FrameStep::new(cfg);
    let gt = &p.ds.gt_m;
    let n = p.ds.images.len();
    let mut out = SequenceRun {
        est: Vec::with_capacity(n),
        cov: Vec::with_capacity(n),
        heading_rad: Vec::with_capacity(n),
        inliers: Vec::with_capacity(n),
        status: Vec::with_capacity(n),
        failed: 0,
        ms: Vec::with_capacity(n),
        stages: Vec::with_capacity(n),
        stats: ForwardStats::default(),
    };
    // the frame the tracker pairs the next one with: not always the one before it (a frame
    // the front end could not use is skipped, and the step spans it)
    let mut reference: Option<usize> = None;
    for i in 0..n {
        let img = frame(i)?;
        if scale == EvalScale::Truth {
            step.set_given_step_length(truth_step_m(gt, reference, i));
        }
        let t = p.time_us(i);
        let started = Instant::now();
        let rep = step.on_frame(t, i as u64, t, &img, &sensors)?;
        let held = step
            .tracker()
            .and_then(|t| t.forward())
            .and_then(|f| f.reference_time_us());
        follow_reference(&mut reference, held, t, i);
        if i > 0 {
            out.ms.push(started.elapsed().as_secs_f64() * 1e3);
            // a frame the sensors refused never reached the front end: no stages of its own
            let ran = !matches!(rep.status, FrameStatus::Stale(..));
            out.stages.push(
                step.tracker()
                    .and_then(|t| t.forward())
                    .filter(|_| ran)
                    .map(|f| f.last_stages())
                    .unwrap_or_default(),
            );
        }
        if matches!(
            rep.status,
            FrameStatus::NoEstimate(_) | FrameStatus::Stale(..)
        ) {
            out.failed += 1;
        }
        out.est.push(rep.pos_ne_m);
        out.cov.push(rep.cov.matrix());
        out.heading_rad.push(
            step.tracker()
                .and_then(|t| t.forward())
                .and_then(|f| f.vo_heading_rad()),
        );
        out.inliers.push(rep.inliers);
        out.status.push(rep.status.label());
    }
    out.stats = step
        .tracker()
        .and_then(|t| t.forward())
        .map(|f| f.stats())
        .unwrap_or_default();
    Ok(out)
}

/// The front end's correspondences of every frame of `p` (computed once; `vouch tune`
/// re-solves them for every τ it tries with [`solve_matches`]).
///
/// # Errors
/// Unreadable frames, OpenCV errors.
pub fn match_sequence(p: &Prepared, cfg: &Config) -> Result<Vec<Matched>, EvalError> {
    let mut tr =
        ForwardTracker::new(cfg, &p.intrinsics, Vector2::zeros()).map_err(TrackerError::from)?;
    (0..p.ds.images.len())
        .map(|i| Ok(tr.match_frame(&p.frame(i)?).map_err(TrackerError::from)?))
        .collect()
}

/// The model stage of the tracker ([`ForwardTracker::solve`]) over cached matches of frames
/// `range` (inclusive of both ends' frames), with the truth's step lengths: the positions.
///
/// # Errors
/// OpenCV errors.
pub fn solve_matches(
    p: &Prepared,
    cfg: &Config,
    matches: &[Matched],
    range: std::ops::RangeInclusive<usize>,
) -> Result<Vec<Vector2<f64>>, EvalError> {
    let mut tr =
        ForwardTracker::new(cfg, &p.intrinsics, Vector2::zeros()).map_err(TrackerError::from)?;
    let sensors = FrameInput {
        attitude: Attitude::default(),
        depth_m: 1.0,
        held_var: [0.0; 4],
    };
    let gt = &p.ds.gt_m;
    let mut est = Vec::new();
    let first = *range.start();
    let mut reference = None;
    for i in range {
        // the range starts a chain (a frame the front end could not use starts none: the next
        // one does)
        let m = match matches.get(i) {
            Some(f @ Matched::Failed { usable: false, .. }) => f,
            _ if i == first => &Matched::First,
            Some(m) => m,
            None => &Matched::First,
        };
        tr.set_given_step_length(truth_step_m(gt, reference, i));
        let t = p.time_us(i);
        tr.solve(t, m, sensors).map_err(TrackerError::from)?;
        follow_reference(&mut reference, tr.reference_time_us(), t, i);
        est.push(tr.position_ne_m());
    }
    Ok(est)
}

/// The ground truth's distance from frame `from` (the tracker's reference frame) to frame `to`,
/// m: a step's given length.
fn truth_step_m(gt: &[[f64; 2]], from: Option<usize>, to: usize) -> Option<f64> {
    let (g0, g1) = (gt.get(from?)?, gt.get(to)?);
    Some((g1[0] - g0[0]).hypot(g1[1] - g0[1]))
}

/// After frame `i` (captured at `t_us`): the frame the tracker will pair the next one with,
/// from the capture time of the reference it `holds` — frame `i` itself, or still the earlier
/// one when frame `i` was unusable (the next step then spans it), or none after a restart.
fn follow_reference(reference: &mut Option<usize>, holds: Option<u64>, t_us: u64, i: usize) {
    match holds {
        Some(r) if r == t_us => *reference = Some(i),
        Some(_) => {}
        None => *reference = None,
    }
}
