//! `vouch bench forward --frames DIR`: a folder of forward/oblique camera frames through the
//! forward tracker `vouch run` flies with `model = "essential"` (eq 2.17 preprocessing, KLT
//! tracks replenished on the grid, the floor step, the covariance), OpenCV held to one thread by
//! default, each frame's time split by stage. The frames are decoded and scaled beforehand:
//! decoding is the camera's work, not the estimator's.

use super::CliError;
use crate::config::{MotionModel, StepNoise};
use crate::eval::dataset::Dataset;
use crate::eval::metrics::{median, percentile, sorted_finite};
use crate::eval::sequence::{
    prepare_dataset, run_frames, sequence_config, sequence_normal, stage_medians, tilt_normal,
    EvalScale, SequenceSettings, StageMedians,
};
use crate::frontend::solvers::RobustKind;
use crate::frontend::{DetectorKind, StageTimes};
use clap::Args;
use opencv::prelude::*;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args, Debug, Clone)]
pub struct ForwardBenchArgs {
    /// Folder of frames (jpg, png, bmp; or its `images/`), in name order: one sequence.
    #[arg(long)]
    pub frames: PathBuf,
    /// Frames wider than this are scaled down to it before processing, px (0: as they are).
    /// Every frame is held decoded in memory (a 640×360 colour frame: 0.7 MB).
    #[arg(long, default_value_t = 640)]
    pub width_px: u32,
    /// Corners detected on the frame scaled to this width, px (0: the processing width, as
    /// `vouch eval` does; 320 is `vouch run`'s default).
    #[arg(long, default_value_t = 320)]
    pub detect_width_px: u32,
    /// Detector (default MEF corners tracked by KLT, the forward default).
    #[arg(long, value_parser = DetectorKind::parse, default_value = "mef")]
    pub detector: DetectorKind,
    /// The camera's horizontal field of view, degrees (the sequence has no calibration here).
    #[arg(long, default_value_t = 80.0)]
    pub hfov_deg: f64,
    /// The optical axis's angle below the floor, degrees (default: the one the sequence's floor
    /// homographies agree on, found in an untimed pass first).
    #[arg(long)]
    pub camera_tilt_deg: Option<f64>,
    /// Skip eq 2.17's underwater preprocessing.
    #[arg(long)]
    pub no_preprocess: bool,
    /// OpenCV threads (1: one core, as the targets are stated).
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
    #[command(flatten)]
    pub stream: super::bench_frontend::Stream,
}

#[derive(Debug, Serialize)]
pub struct ForwardBench {
    pub frames: usize,
    pub width_px: u32,
    pub height_px: u32,
    /// The width detection ran at, px.
    pub detect_width_px: u32,
    pub detector: &'static str,
    pub preprocess: bool,
    pub opencv_threads: i32,
    /// The whole per-frame step (front end + model), over the timed passes.
    pub ms_median: f64,
    pub ms_p90: f64,
    /// Pairs without a step (first pass).
    pub failed: usize,
    pub stage_ms_median: StageMedians,
    /// Frames of the first pass on which detection ran (the first frame excluded).
    pub detection_frames: usize,
    pub detection_frame_ms_median: Option<f64>,
    pub tracked_frame_ms_median: Option<f64>,
}

/// # Errors
/// No or unreadable frames, bad arguments, no floor the tilt can come from.
pub fn run(a: &ForwardBenchArgs) -> Result<(), CliError> {
    a.stream.check()?;
    if !(1..=64).contains(&a.threads) {
        return Err(CliError::usage("--threads must be 1–64"));
    }
    if a.detect_width_px != 0 && a.detect_width_px < 32 {
        return Err(CliError::usage(
            "--detect-width-px must be 0 (the processing width) or at least 32",
        ));
    }
    if a.camera_tilt_deg
        .is_some_and(|t| !(0.0..=90.0).contains(&t))
    {
        return Err(CliError::usage(
            "--camera-tilt-deg must be between 0 and 90 (the optical axis below the floor's plane)",
        ));
    }
    let usage = |e: crate::eval::sequence::EvalError| CliError::usage(e.to_string());
    let failed = |e: crate::eval::sequence::EvalError| CliError::failed(e.to_string());
    let mut ds = Dataset::frames(&a.frames)
        .map_err(|e| CliError::usage(format!("--frames {}: {e}", a.frames.display())))?;
    ds.images.truncate(a.stream.max_frames);
    ds.gt_m.truncate(a.stream.max_frames);
    if let Some(t) = ds.times_us.as_mut() {
        t.truncate(a.stream.max_frames);
    }
    let p = prepare_dataset(ds, a.width_px, a.hfov_deg).map_err(usage)?;
    let s = SequenceSettings {
        detector: a.detector,
        ransac_threshold_px: 1.0,
        robust: RobustKind::Usac,
        motion: MotionModel::Floor,
        // the cost does not depend on the height: a nominal metre
        scale: EvalScale::Floor(1.0),
        camera_tilt_deg: a.camera_tilt_deg,
        u_focal_rel: 0.15,
        step_noise: StepNoise::default(),
        preprocess: !a.no_preprocess,
        unobserved_speed_m_s: 0.3,
    };
    let normal = match a.camera_tilt_deg {
        Some(t) => tilt_normal(t),
        None => {
            eprintln!("bench forward: finding the floor's normal (an untimed pass)…");
            sequence_normal(&p, &sequence_config(&p, &s, None))
                .map_err(failed)?
                .map(|(n, _, _)| n)
                .ok_or_else(|| {
                    CliError::usage(
                        "the frames' floor homographies agree on no floor normal: give --camera-tilt-deg",
                    )
                })?
        }
    };
    let mut cfg = sequence_config(&p, &s, Some(normal));
    cfg.essential.detect_width_px = a.detect_width_px;
    let n = p.ds.images.len();
    eprintln!("bench forward: decoding {n} frames…");
    let frames = (0..n)
        .map(|i| p.frame(i))
        .collect::<Result<Vec<_>, _>>()
        .map_err(usage)?;
    opencv::core::set_num_threads(a.threads).map_err(|e| CliError::failed(e.to_string()))?;
    let threads = opencv::core::get_num_threads().unwrap_or(-1);
    let (mut total, mut stages) = (Vec::new(), Vec::<StageTimes>::new());
    let (mut failed_pairs, mut detection_frames) = (0, 0);
    for pass in 0..a.stream.passes {
        let r = run_frames(&p, &cfg, EvalScale::Floor(1.0), |i| {
            Ok(frames[i].try_clone()?)
        })
        .map_err(failed)?;
        if pass == 0 {
            failed_pairs = r.failed;
            detection_frames = r.stages.iter().filter(|s| s.detected).count();
        }
        if a.stream.timed(pass) {
            total.extend(r.ms);
            stages.extend(r.stages);
        }
    }
    let by = |detected: bool| {
        let v: Vec<f64> = total
            .iter()
            .zip(&stages)
            .filter(|(_, s)| s.detected == detected)
            .map(|(t, _)| *t)
            .collect();
        (!v.is_empty()).then(|| median(v))
    };
    let r = ForwardBench {
        frames: n,
        width_px: p.intrinsics.width_px,
        height_px: p.intrinsics.height_px,
        // the width detection runs at (0 and anything wider: the processing width)
        detect_width_px: if a.detect_width_px == 0 {
            p.intrinsics.width_px
        } else {
            a.detect_width_px.min(p.intrinsics.width_px)
        },
        detector: a.detector.as_str(),
        preprocess: !a.no_preprocess,
        opencv_threads: threads,
        ms_median: median(total.iter().copied()),
        ms_p90: percentile(&sorted_finite(total.clone()), 0.9),
        failed: failed_pairs,
        stage_ms_median: stage_medians(&total, &stages),
        detection_frames,
        detection_frame_ms_median: by(true),
        tracked_frame_ms_median: by(false),
    };
    if a.stream.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&r).map_err(|e| CliError::failed(e.to_string()))?
        );
        return Ok(());
    }
    let st = &r.stage_ms_median;
    println!(
        "{} frames {}×{}, forward tracker, {} detected at {} px, {} OpenCV thread(s): {:.2} ms per frame median, {:.2} p90; failed pairs {}",
        r.frames,
        r.width_px,
        r.height_px,
        r.detector,
        r.detect_width_px,
        r.opencv_threads,
        r.ms_median,
        r.ms_p90,
        r.failed
    );
    println!(
        "stages (median): load {:.2} ms (eq 2.17 {:.2} of it), track + RANSAC {:.2} ms, detection {:.2} ms, model {:.2} ms",
        st.load, st.preprocess, st.associate, st.detect, st.model
    );
    let opt = |v: Option<f64>| v.map_or_else(|| "—".to_string(), |m| format!("{m:.2} ms"));
    println!(
        "detection ran on {} of {} frames; a detecting frame {}, a tracking-only frame {}",
        r.detection_frames,
        r.frames.saturating_sub(1),
        opt(r.detection_frame_ms_median),
        opt(r.tracked_frame_ms_median)
    );
    Ok(())
}
