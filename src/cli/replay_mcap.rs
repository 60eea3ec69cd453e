//! `vouch replay --mcap FILE`: re-runs the estimator on a flight log — the recorded frames with
//! the sensors the run aligned to them, its chain events, its configuration (or another one, for
//! a what-if) — and compares the poses with the ones the run sent: the regression test of a
//! real flight.

use super::CliError;
use crate::config::Config;
use crate::flightlog::read::{read, Item};
use crate::flightlog::Event;
use crate::tracker::FrameStep;
use nalgebra::Vector2;
use opencv::core::Vector;
use opencv::prelude::*;
use serde_json::json;
use std::path::Path;

/// A replayed pose that differs from the recorded one by more than this is a mismatch, m.
pub const SAME_POSE_M: f64 = 1e-3;

/// # Errors
/// Unreadable or corrupt log, a configuration that does not load, OpenCV failures; with
/// `check`, poses that differ from the recording.
pub fn run(
    path: &Path,
    config: Option<&Path>,
    check: bool,
    json_out: bool,
    record: &super::RecordArgs,
) -> Result<(), CliError> {
    let rec = read(path).map_err(|e| CliError::failed(e.to_string()))?;
    let cfg = match (config, &rec.config_toml) {
        (Some(p), _) => Config::load(p).map_err(|e| CliError::usage(e.to_string()))?,
        (None, Some(t)) => Config::parse(t, Path::new("(the flight log's configuration)"))
            .map_err(|e| CliError::failed(e.to_string()))?,
        (None, None) => {
            return Err(CliError::failed(format!(
                "{}: no /vouch/config message (not a vouch flight log?); give --config",
                path.display()
            )))
        }
    };
    let frames = rec
        .items
        .iter()
        .filter(|i| matches!(i, Item::Frame(_)))
        .count();
    if frames == 0 {
        return Err(CliError::failed(format!(
            "{}: no frames recorded (/vouch/attitude is empty)",
            path.display()
        )));
    }
    if let Some(why) = &rec.truncated {
        eprintln!(
            "replay: {} ends early or is corrupt ({why}): replaying the {frames} frames before that",
            path.display()
        );
    }
    let log = record.open(&cfg, true)?;
    let recorder = log.as_ref().and_then(|l| l.handle());
    let mut step = FrameStep::new(&cfg);
    let (mut replayed, mut without_image, mut undecodable) = (0u64, 0u64, 0u64);
    let (mut poses, mut matched, mut missing, mut extra) = (0u64, 0u64, 0u64, 0u64);
    let (mut differing, mut recorded_unreplayed) = (0u64, 0u64);
    let mut max_diff_m: f64 = 0.0;
    let mut max_sigma_rel: f64 = 0.0;
    let mut first_mismatch: Option<u64> = None;
    for item in &rec.items {
        match item {
            Item::Event(t, e) => {
                match e {
                    Event::Restart { start_ne_m } => {
                        step.restart(Vector2::new(start_ne_m[0], start_ne_m[1]))
                    }
                    Event::Interrupt => step.interrupt(),
                    Event::CameraTimeout => {
                        step.on_camera_timeout();
                    }
                }
                if let Some(r) = recorder {
                    r.event(*t, *e);
                }
            }
            Item::Frame(f) => {
                let Some(bytes) = &f.image else {
                    without_image += 1;
                    recorded_unreplayed += u64::from(f.pose.is_some());
                    continue;
                };
                let buf = Vector::<u8>::from_slice(bytes);
                let img =
                    match opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_GRAYSCALE) {
                        Ok(m) if !m.empty() => m,
                        _ => {
                            undecodable += 1;
                            recorded_unreplayed += u64::from(f.pose.is_some());
                            continue;
                        }
                    };
                let rep = step
                    .on_frame(f.now_us, f.seq, f.capture_time_us, &img, &f.sensors)
                    .map_err(|e| CliError::failed(e.to_string()))?;
                replayed += 1;
                if let Some(r) = recorder {
                    r.frame(f.now_us, f.seq, f.capture_time_us, &img, &f.sensors, &rep);
                }
                match (rep.pose, f.pose.as_ref()) {
                    (Some(p), Some(q)) => {
                        poses += 1;
                        let d = (0..3)
                            .map(|k| (p.position_ned_m[k] - q.position_ned_m[k]).powi(2))
                            .sum::<f64>()
                            .sqrt();
                        max_diff_m = max_diff_m.max(d);
                        let c = crate::flightlog::full_covariance(&p.pose_covariance);
                        for (now, was) in [(c[0], q.var_ne_m2[0]), (c[7], q.var_ne_m2[1])] {
                            if was > 0.0 {
                                max_sigma_rel =
                                    max_sigma_rel.max((now.sqrt() / was.sqrt() - 1.0).abs());
                            }
                        }
                        if d <= SAME_POSE_M {
                            matched += 1;
                        } else {
                            differing += 1;
                            first_mismatch.get_or_insert(f.seq);
                        }
                    }
                    (Some(_), None) => {
                        poses += 1;
                        extra += 1;
                        first_mismatch.get_or_insert(f.seq);
                    }
                    (None, Some(_)) => {
                        missing += 1;
                        first_mismatch.get_or_insert(f.seq);
                    }
                    (None, None) => {}
                }
            }
        }
    }
    let record_summary = super::finish_record(log)?;
    let recorded = rec.poses;
    // every recorded pose replayed and within the tolerance, nothing more
    let same = matched == recorded && differing == 0 && extra == 0 && missing == 0;
    let j = json!({
        "file": path.display().to_string(),
        "configuration": if config.is_some() { "given (--config)" } else { "the flight log's" },
        "frames": frames, "frames_replayed": replayed, "frames_without_image": without_image,
        "frames_undecodable": undecodable, "bad_messages": rec.bad_messages,
        "truncated": rec.truncated,
        "poses_recorded": recorded, "poses_replayed": poses, "poses_matched": matched,
        "poses_missing": missing, "poses_extra": extra, "poses_differing": differing,
        "poses_not_replayed": recorded_unreplayed,
        "poses_without_frame": rec.poses_without_frame,
        "max_position_difference_m": max_diff_m, "max_sigma_difference_rel": max_sigma_rel,
        "first_mismatch_seq": first_mismatch, "same_poses": same,
        "same_pose_tolerance_m": SAME_POSE_M,
        "messages": rec.messages, "record": record_summary,
    });
    if json_out {
        println!(
            "{}",
            serde_json::to_string_pretty(&j).map_err(|e| CliError::failed(e.to_string()))?
        );
    } else {
        println!(
            "replay {}: {replayed} of {frames} frames replayed ({without_image} without image, {undecodable} undecodable)",
            path.display()
        );
        println!(
            "poses: {poses} replayed, {recorded} recorded, {matched} within {SAME_POSE_M} m, {differing} further, {missing} missing, {extra} extra; largest difference {max_diff_m:.2e} m, σ {:.2e} relative",
            max_sigma_rel
        );
        if recorded_unreplayed + rec.poses_without_frame > 0 {
            println!(
                "note: {recorded_unreplayed} recorded poses belong to frames that could not be replayed (no image, undecodable), {} to no frame in the log: they are not reproduced",
                rec.poses_without_frame
            );
        }
        if without_image > 0 {
            println!(
                "note: frames recorded without image (--record-image-every > 1) are skipped: the replay pairs frames further apart than the run did"
            );
        }
        println!(
            "{}",
            if same {
                "the replay reproduces the recorded poses"
            } else {
                "the replay differs from the recording"
            }
        );
    }
    if check && !same {
        return Err(CliError::failed(format!(
            "--check: the replay differs from the recording ({})",
            first_mismatch.map_or_else(
                || format!(
                    "{} recorded poses not replayed",
                    recorded_unreplayed + rec.poses_without_frame
                ),
                |s| format!("first at frame {s}")
            )
        )));
    }
    Ok(())
}
