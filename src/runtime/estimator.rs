//! Estimator role: wakes on the camera's frame event, reads the newest frame in place from
//! shared memory, looks up attitude and height at its capture time, runs the VO step and
//! publishes pose + covariance. A frame deadline detects a stalled camera.

use super::ipc::{self, IpcSettings};
use super::{percentile, Stop};
use crate::bridge::{pose_cov21, Sample, SensorRings, Unavailable};
use crate::config::Config;
use crate::core::{FrameInput, StepStatus};
use crate::vo::Tracker;
use iceoryx2::prelude::*;
use nalgebra::Vector2;
use opencv::core::Mat;
use serde::Serialize;
use std::time::{Duration, Instant};
use vouch_hal::clock::monotonic_us;
use vouch_hal::payload::{flags, service, Health, PoseSample, ROLE_ESTIMATOR};

/// What the estimator role did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct EstimatorReport {
    pub frames: u64,
    /// Frames skipped because a newer one was already waiting (the estimator was busy).
    pub frames_skipped: u64,
    pub poses: u64,
    pub no_estimate: u64,
    pub stale_attitude: u64,
    pub stale_altitude: u64,
    pub camera_stalls: u64,
    pub reset_counter: u32,
    /// Front end + estimator time per frame, ms.
    pub step_ms_p50: f64,
    pub step_ms_p99: f64,
    pub final_sigma_n_m: f64,
    pub final_sigma_e_m: f64,
    /// With `model = "essential"`: what the forward pipeline did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub forward: Option<crate::forward::ForwardStats>,
}

const STEP_KEEP: usize = 1 << 16;

/// Runs the estimator role until `stop`.
///
/// # Errors
/// Configuration the estimator cannot use (no focal length), iceoryx2 or OpenCV failures.
pub fn run(
    ipc_settings: &IpcSettings,
    cfg: &Config,
    stop: &Stop,
) -> Result<EstimatorReport, String> {
    let node = ipc_settings.node("vouch-estimator")?;
    let frames = ipc::frames(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("iceoryx2 frame subscriber: {e:?}"))?;
    let att_sub = ipc::attitude(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("iceoryx2 attitude subscriber: {e:?}"))?;
    let alt_sub = ipc::altitude(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("iceoryx2 altitude subscriber: {e:?}"))?;
    let pose_pub = ipc::pose(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| format!("iceoryx2 pose publisher: {e:?}"))?;
    let pose_note = ipc::notifier(&node, service::POSE_EVENT)?;
    let frame_listener = ipc::listener(&node, service::FRAMES_EVENT)?;
    let mut health = ipc::HealthPublisher::new(&node, cfg.companion.health_period_ms)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Svc>()
        .map_err(|e| format!("iceoryx2 waitset: {e:?}"))?;
    let deadline = Duration::from_millis(cfg.companion.camera_timeout_ms.max(10));
    let frame_guard = waitset
        .attach_deadline(&frame_listener, deadline)
        .map_err(|e| format!("iceoryx2 waitset attach: {e:?}"))?;
    let _health_interval = waitset
        .attach_interval(Duration::from_millis(
            cfg.companion.health_period_ms.max(10),
        ))
        .map_err(|e| format!("iceoryx2 waitset interval: {e:?}"))?;

    let u = cfg.uncertainty_model();
    let var_d = u.sigmas.u_depth_m.powi(2);
    let var_ang = [
        u.sigmas.u_roll_rad.powi(2),
        u.sigmas.u_pitch_rad.powi(2),
        u.sigmas.u_yaw_rad.powi(2),
    ];
    let mut rings = SensorRings::default();
    let mut vo: Option<Tracker> = None;
    let mut st = Health {
        role: ROLE_ESTIMATOR,
        ..Health::default()
    };
    let mut rep = EstimatorReport::default();
    let mut step_ms: Vec<f32> = Vec::with_capacity(STEP_KEEP);
    let mut last_seq: Option<u64> = None;
    let failure: std::cell::RefCell<Option<String>> = std::cell::RefCell::new(None);
    tracing::info!("estimator: waiting for frames on {}", service::FRAMES);

    let mut on_event = |id: WaitSetAttachmentId<ipc::Svc>| -> CallbackProgression {
        let now = monotonic_us();
        while let Ok(Some(s)) = att_sub.receive() {
            let a = *s.payload();
            rings.push(Sample::Attitude {
                t_us: a.time_us,
                att: crate::core::Attitude {
                    roll_rad: a.roll_rad,
                    pitch_rad: a.pitch_rad,
                    yaw_rad: a.yaw_rad,
                },
            });
        }
        while let Ok(Some(s)) = alt_sub.receive() {
            let a = *s.payload();
            rings.push(Sample::Range {
                t_us: a.time_us,
                range_m: a.range_m,
            });
        }
        if id.has_missed_deadline(&frame_guard) {
            if st.flags & flags::CAMERA_STALLED == 0 {
                tracing::warn!(
                    "estimator: no frame for {} ms: camera stalled",
                    deadline.as_millis()
                );
                rep.camera_stalls += 1;
                st.camera_timeouts += 1;
            }
            st.flags |= flags::CAMERA_STALLED;
            if let Some(v) = vo.as_mut() {
                v.interrupt();
            }
        }
        if id.has_event_from(&frame_guard) {
            let _ = frame_listener.try_wait(|_| {});
            // the newest frame; older ones still queued are skipped (counted)
            let mut newest = None;
            while let Ok(Some(f)) = frames.receive() {
                if newest.is_some() {
                    rep.frames_skipped += 1;
                }
                newest = Some(f);
            }
            if let Some(f) = newest {
                st.flags &= !flags::CAMERA_STALLED;
                let hd = *f.user_header();
                rep.frames += 1;
                st.frames += 1;
                if last_seq.is_some_and(|l| hd.seq > l + 1) {
                    st.dropped += hd.seq - last_seq.unwrap_or(0) - 1;
                }
                last_seq = Some(hd.seq);
                let t = hd.capture_time_us;
                let sensors = rings
                    .attitude_at(t)
                    .map_err(|e| (e, true))
                    .and_then(|a| rings.height_at(t).map(|h| (a, h)).map_err(|e| (e, false)));
                match sensors {
                    Err((why, is_att)) => {
                        let flag = if is_att {
                            rep.stale_attitude += 1;
                            st.stale_attitude += 1;
                            flags::ATTITUDE_STALE
                        } else {
                            rep.stale_altitude += 1;
                            st.stale_altitude += 1;
                            flags::ALTITUDE_STALE
                        };
                        if st.flags & flag == 0 && why != Unavailable::NoData {
                            tracing::warn!(
                                "estimator: {} stale at frame {}: no pose",
                                if is_att { "attitude" } else { "altitude" },
                                hd.seq
                            );
                        }
                        st.flags |= flag;
                        if let Some(v) = vo.as_mut() {
                            v.interrupt();
                        }
                    }
                    Ok((att, height)) => {
                        st.flags &= !(flags::ATTITUDE_STALE | flags::ALTITUDE_STALE);
                        let (w, h) = (hd.width_px, hd.height_px);
                        if vo.is_none() {
                            match Tracker::new(cfg, w, h, Vector2::zeros()) {
                                Ok(v) => vo = Some(v),
                                Err(e) => {
                                    *failure.borrow_mut() =
                                        Some(format!("estimator configuration: {e}"));
                                    return CallbackProgression::Stop;
                                }
                            }
                        }
                        let started = Instant::now();
                        let px = f.payload();
                        // SAFETY: a read-only Mat header over the sample's shared memory, which
                        // lives until `f` drops at the end of this block; the front end only
                        // reads it (and copies the gray frame it keeps for the next pair).
                        let img = if px.len() == (w as usize) * (h as usize) {
                            unsafe {
                                Mat::new_rows_cols_with_data_unsafe(
                                    h as i32,
                                    w as i32,
                                    opencv::core::CV_8UC1,
                                    px.as_ptr() as *mut std::ffi::c_void,
                                    w as usize,
                                )
                            }
                        } else {
                            Err(opencv::Error::new(0, format!("{} bytes", px.len())))
                        };
                        let out = match (img, vo.as_mut()) {
                            (Ok(img), Some(v)) => v.process(
                                hd.seq,
                                t,
                                &img,
                                FrameInput {
                                    attitude: att,
                                    depth_m: height,
                                },
                            ),
                            (Err(e), _) => {
                                *failure.borrow_mut() = Some(format!("frame of {w}×{h} px: {e}"));
                                return CallbackProgression::Stop;
                            }
                            (_, None) => return CallbackProgression::Continue,
                        };
                        let ms = started.elapsed().as_secs_f64() * 1e3;
                        if step_ms.len() < STEP_KEEP {
                            step_ms.push(ms as f32);
                        }
                        match out {
                            Ok(Some(o)) if o.status == StepStatus::Updated => {
                                st.flags &= !flags::TRACKING_LOST;
                                let pose = PoseSample {
                                    capture_time_us: t,
                                    published_us: monotonic_us(),
                                    position_ned_m: [o.pos_ne_m.x, o.pos_ne_m.y, -height],
                                    attitude_rad: [att.roll_rad, att.pitch_rad, att.yaw_rad],
                                    pose_covariance: pose_cov21(&o.cov, var_d, var_ang),
                                    reset_counter: o.reset_counter,
                                    quality: o.inliers.min(100) as u32,
                                    _pad: 0,
                                };
                                let _ = pose_pub.send_copy(pose);
                                let _ = pose_note.notify();
                                rep.poses += 1;
                                st.poses += 1;
                                rep.reset_counter = o.reset_counter;
                                st.reset_counter = u64::from(o.reset_counter);
                                rep.final_sigma_n_m = o.cov.sigma_n_m();
                                rep.final_sigma_e_m = o.cov.sigma_e_m();
                            }
                            Ok(Some(o)) => {
                                // tracking lost: no pose; the covariance keeps growing and the
                                // front end re-acquires on the next frames
                                rep.no_estimate += 1;
                                st.no_estimate += 1;
                                if st.flags & flags::TRACKING_LOST == 0 {
                                    if let StepStatus::NoEstimate(r) = o.status {
                                        tracing::warn!("estimator: no estimate: {}", r.as_str());
                                    }
                                }
                                st.flags |= flags::TRACKING_LOST;
                            }
                            Ok(None) => {}
                            Err(e) => {
                                *failure.borrow_mut() = Some(format!("front end: {e}"));
                                return CallbackProgression::Stop;
                            }
                        }
                    }
                }
            }
        }
        // every wake-up (frame, deadline or the health interval) ticks the health publisher
        health.tick(now, &st);
        CallbackProgression::Continue
    };
    while !stop.is_set() && failure.borrow().is_none() {
        if let Err(e) =
            waitset.wait_and_process_once_with_timeout(&mut on_event, Duration::from_millis(100))
        {
            return Err(format!("iceoryx2 wait: {e:?}"));
        }
    }
    if let Some(f) = failure.into_inner() {
        return Err(f);
    }
    let mut s: Vec<f64> = step_ms.iter().map(|v| f64::from(*v)).collect();
    s.sort_by(f64::total_cmp);
    rep.step_ms_p50 = percentile(&s, 0.5);
    rep.step_ms_p99 = percentile(&s, 0.99);
    if let Some(Tracker::Forward(f)) = &vo {
        rep.forward = Some(f.stats());
    }
    Ok(rep)
}
