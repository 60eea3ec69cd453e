//! `vouch bench frontend --frames DIR`: a folder of frames streamed through the front end `vouch
//! run` uses (its configuration's, or `--detector`), OpenCV held to one thread, each frame's
//! time split by stage. Decoding and the gray conversion are outside the timing: the camera
//! role delivers gray frames.

use super::CliError;
use crate::config::Config;
use crate::eval::metrics::{median, percentile, sorted_finite};
use crate::frontend::{DetectorKind, FrameOutcome, FrontEnd};
use clap::Args;
use opencv::prelude::*;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Args, Debug, Clone)]
pub struct FrontendBenchArgs {
    /// Folder of frames (jpg, png), in name order: one sequence.
    #[arg(long)]
    pub frames: PathBuf,
    /// Detector (default: the configuration's, MEF + KLT).
    #[arg(long, value_parser = DetectorKind::parse)]
    pub detector: Option<DetectorKind>,
    /// TOML configuration (its [frontend]).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub stream: Stream,
}

/// How a folder of frames is streamed, for both front-end benches.
#[derive(Args, Debug, Clone)]
pub struct Stream {
    /// At most this many frames.
    #[arg(long, default_value_t = 1000)]
    pub max_frames: usize,
    /// Passes over the frames (the first one's times are dropped: caches warm up).
    #[arg(long, default_value_t = 3)]
    pub passes: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

impl Stream {
    /// # Errors
    /// Passes outside 1–10, fewer than 2 frames allowed.
    pub fn check(&self) -> Result<(), CliError> {
        if !(1..=10).contains(&self.passes) || self.max_frames < 2 {
            return Err(CliError::usage(
                "--passes must be 1–10 and --max-frames at least 2",
            ));
        }
        Ok(())
    }

    /// Whether pass `pass`'s times count (the first is dropped unless it is the only one).
    pub fn timed(&self, pass: usize) -> bool {
        pass > 0 || self.passes == 1
    }
}

#[derive(Debug, Serialize)]
pub struct FrontendBench {
    pub frames: usize,
    pub width_px: i32,
    pub height_px: i32,
    pub detector: &'static str,
    pub opencv_threads: i32,
    /// Per frame (all stages), over the timed passes.
    pub ms_median: f64,
    pub ms_p90: f64,
    /// Pairs without an estimate (first pass).
    pub failed: usize,
    pub load_ms_median: f64,
    pub associate_ms_median: f64,
    /// The part of `associate_ms_median` the KLT pyramids' derivatives took (median of the
    /// per-frame part).
    pub derivatives_ms_median: f64,
    pub detect_ms_median: f64,
    /// Median disparity residual of the RANSAC inliers (first pass), px.
    pub residual_px_median: f64,
    /// Frames of the first pass on which detection ran (track and replenish detects only when
    /// the tracks run low, or after a failed pair), the chain's first frame excluded.
    pub detection_frames: usize,
    /// Frames of the first pass whose tracks were tracked again from the pair's own consensus
    /// (it landed away from the motion prior: `frontend.klt_retrack_px`).
    pub retracked_frames: usize,
    /// Frames of the first pass whose motion prior phase correlation corrected, and frames
    /// whose correlation was refused (a weak peak or a large offset: the prior kept),
    /// `frontend.klt_prior_phase`.
    pub phase_corrected_frames: usize,
    pub phase_refused_frames: usize,
    /// Median cost of a frame that detected, and of one that only tracked (timed passes), ms.
    pub detection_frame_ms_median: Option<f64>,
    pub tracked_frame_ms_median: Option<f64>,
    /// Each measured pair of the first pass: frame indices and homography (earlier px → later
    /// px), for comparing against a known motion.
    pub pairs: Vec<BenchPair>,
}

#[derive(Debug, Serialize)]
pub struct BenchPair {
    pub prev: u64,
    pub cur: u64,
    pub h: [[f64; 3]; 3],
}

fn images(dir: &std::path::Path) -> Result<Vec<PathBuf>, CliError> {
    vouch_hal::image::files_ending(dir, &["jpg", "jpeg", "png"])
        .map_err(|e| CliError::usage(format!("--frames {}: {e}", dir.display())))
}

/// # Errors
/// No or unreadable frames, frames of different sizes, a configuration OpenCV rejects.
pub fn run(a: &FrontendBenchArgs) -> Result<(), CliError> {
    let mut cfg = match &a.config {
        Some(p) => Config::load(p).map_err(|e| CliError::usage(e.to_string()))?,
        None => Config::default(),
    };
    super::apply_overrides(&mut cfg, a.detector, None);
    a.stream.check()?;
    let mut files = images(&a.frames)?;
    files.truncate(a.stream.max_frames);
    if files.len() < 2 {
        return Err(CliError::usage(format!(
            "--frames {}: {} jpg/png frames there, a pair needs two",
            a.frames.display(),
            files.len()
        )));
    }
    let mut gray = Vec::with_capacity(files.len());
    for f in &files {
        let img = vouch_hal::image::read(f, opencv::imgcodecs::IMREAD_GRAYSCALE)
            .map_err(|e| CliError::usage(format!("{}: {e}", f.display())))?;
        if let Some(first) = gray.first() {
            let first: &opencv::core::Mat = first;
            if img.size().ok() != first.size().ok() {
                return Err(CliError::usage(format!(
                    "{}: {}×{} px, the first frame is {}×{}",
                    f.display(),
                    img.cols(),
                    img.rows(),
                    first.cols(),
                    first.rows()
                )));
            }
        }
        gray.push(img);
    }
    opencv::core::set_num_threads(1).map_err(|e| CliError::failed(e.to_string()))?;
    let threads = opencv::core::get_num_threads().unwrap_or(-1);
    let passes = a.stream.passes.max(1);
    let (mut total, mut load, mut assoc, mut deriv, mut detect) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut failed, mut residuals) = (0usize, Vec::new());
    let mut retracked_frames = 0usize;
    let (mut phase_corrected_frames, mut phase_refused_frames) = (0usize, 0usize);
    let (mut detected_frames, mut det_ms, mut trk_ms, mut pairs) =
        (0usize, Vec::new(), Vec::new(), Vec::new());
    for pass in 0..passes {
        let mut fe = FrontEnd::new(cfg.frontend.clone(), None)
            .map_err(|e| CliError::usage(e.to_string()))?;
        for img in &gray {
            let retracks = fe.retracks();
            let phase = fe.phase_corrections();
            let t = std::time::Instant::now();
            let out = fe
                .push_frame(img)
                .map_err(|e| CliError::failed(e.to_string()))?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            let first_frame = matches!(out, FrameOutcome::First { .. });
            if pass == 0 {
                match out {
                    FrameOutcome::NoEstimate { .. } => failed += 1,
                    FrameOutcome::Pair {
                        prev_index,
                        cur_index,
                    } => {
                        let r = fe.observation().residual_sigma_px;
                        residuals.push(r[0].hypot(r[1]));
                        pairs.push(BenchPair {
                            prev: prev_index,
                            cur: cur_index,
                            h: fe.observation().homography,
                        });
                    }
                    FrameOutcome::First { .. } => {}
                }
                if !first_frame && fe.last_stages().detected {
                    detected_frames += 1;
                }
                if fe.retracks() > retracks {
                    retracked_frames += 1;
                }
                let (corrected, refused) = fe.phase_corrections();
                phase_corrected_frames += usize::from(corrected > phase.0);
                phase_refused_frames += usize::from(refused > phase.1);
            }
            // the first pass warms caches; a chain's first frame has no pair
            if a.stream.timed(pass) && !first_frame {
                let s = fe.last_stages();
                total.push(ms);
                load.push(s.load_ms);
                assoc.push(s.associate_ms);
                deriv.push(s.derivatives_ms);
                detect.push(s.detect_ms);
                if s.detected {
                    det_ms.push(ms);
                } else {
                    trk_ms.push(ms);
                }
            }
        }
    }
    let sorted = sorted_finite(total.clone());
    let r = FrontendBench {
        frames: gray.len(),
        width_px: gray[0].cols(),
        height_px: gray[0].rows(),
        detector: cfg.frontend.detector.as_str(),
        opencv_threads: threads,
        ms_median: median(total.iter().copied()),
        ms_p90: percentile(&sorted, 0.9),
        failed,
        load_ms_median: median(load),
        associate_ms_median: median(assoc),
        derivatives_ms_median: median(deriv),
        detect_ms_median: median(detect),
        residual_px_median: median(residuals),
        detection_frames: detected_frames,
        retracked_frames,
        phase_corrected_frames,
        phase_refused_frames,
        detection_frame_ms_median: (!det_ms.is_empty()).then(|| median(det_ms)),
        tracked_frame_ms_median: (!trk_ms.is_empty()).then(|| median(trk_ms)),
        pairs,
    };
    if a.stream.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&r).map_err(|e| CliError::failed(e.to_string()))?
        );
    } else {
        println!(
            "{} frames {}×{}, {} front end, {} OpenCV thread: {:.2} ms per frame median, {:.2} p90; failed pairs {}",
            r.frames, r.width_px, r.height_px, r.detector, r.opencv_threads, r.ms_median, r.ms_p90, r.failed
        );
        println!(
            "stages (median): load + pyramid {:.2} ms, track/match + RANSAC {:.2} ms (of which the pyramids' derivatives {:.2} ms), detection {:.2} ms; inlier residual {:.3} px",
            r.load_ms_median, r.associate_ms_median, r.derivatives_ms_median, r.detect_ms_median, r.residual_px_median
        );
        let opt = |v: Option<f64>| v.map_or_else(|| "—".to_string(), |m| format!("{m:.2} ms"));
        println!(
            "detection ran on {} of {} frames (track and replenish); a detecting frame {}, a tracking-only frame {}",
            r.detection_frames,
            r.frames.saturating_sub(1),
            opt(r.detection_frame_ms_median),
            opt(r.tracked_frame_ms_median)
        );
        println!(
            "the motion prior corrected by phase correlation on {} frames (refused on {}); tracked again from the pair's own consensus (away from the prior) on {} frames",
            r.phase_corrected_frames, r.phase_refused_frames, r.retracked_frames
        );
    }
    Ok(())
}
