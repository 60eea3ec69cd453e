//! Estimator role: wakes on the camera's frame event, reads the newest frame in place from
//! shared memory and hands it with the sensor samples to [`EstimatorCore`] — the per-frame step
//! without the middleware, which a test drives in lock-step — and publishes what it returns.
//! A frame deadline detects a stalled camera.

use super::ipc::{self, IpcError, IpcSettings};
use super::Stop;
use crate::config::Config;
use crate::eval::metrics::{percentile, sorted_finite};
use crate::flightlog::{transition_text, Event, Level, Recorder};
use crate::tracker::sensors::{Sample, SensorRings};
use crate::tracker::{FrameCounts, FrameStatus, FrameStep, TrackerError};
use iceoryx2::prelude::*;
use opencv::core::Mat;
use serde::Serialize;
use std::time::Duration;
use vouch_hal::clock::Clock;
use vouch_hal::payload::{
    service, AltitudeSample, AltitudeSource, AttitudeSample, FrameHeader, Health, PoseSample,
    VelocitySample,
};

/// What the estimator role did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct EstimatorReport {
    #[serde(flatten)]
    pub counts: FrameCounts,
    /// Frames skipped because a newer one was already waiting (the estimator was busy).
    pub frames_skipped: u64,
    pub reset_counter: u32,
    /// Front end + estimator time per frame, ms.
    pub step_ms_p50: f64,
    pub step_ms_p99: f64,
    pub final_sigma_n_m: f64,
    pub final_sigma_e_m: f64,
    /// Poses, health samples or events that could not be published (counted, none silent).
    pub send_errors: u64,
    /// Altitude samples of a source code this build does not know.
    pub unknown_altitude_source: u64,
    /// Frames the role could not process (a sample whose size does not match its header, an
    /// OpenCV failure on its pixels): skipped, counted and logged (after an OpenCV failure the
    /// chain restarts with the next frame; after a wrong size it pairs with the last good one).
    pub frame_errors: u64,
    /// With `model = "essential"`: what the forward pipeline did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub forward: Option<crate::tracker::ForwardStats>,
}

/// Why the estimator role stopped.
#[derive(Debug, thiserror::Error)]
pub enum EstimatorError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Tracker(#[from] TrackerError),
    #[error("frame of {w}×{h} px in a sample of {bytes} bytes")]
    FrameSize { w: u32, h: u32, bytes: usize },
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

/// Capacity of the step-time record (the first this many frames).
const STEP_KEEP: usize = 1 << 16;

/// The estimator role without iceoryx2: sensor samples and frames in, poses and health out.
pub struct EstimatorCore {
    step: FrameStep,
    rings: SensorRings,
    rep: EstimatorReport,
    step_ms: Vec<f32>,
    recorder: Option<Recorder>,
}

impl EstimatorCore {
    pub fn new(cfg: &Config) -> Self {
        Self {
            step: FrameStep::new(cfg),
            rings: SensorRings::default(),
            rep: EstimatorReport::default(),
            step_ms: Vec::with_capacity(STEP_KEEP),
            recorder: None,
        }
    }

    /// An attitude sample from the bridge.
    pub fn on_attitude(&mut self, a: &AttitudeSample) {
        self.rings.push(Sample::Attitude {
            t_us: a.time_us,
            att: crate::core::Attitude {
                roll_rad: a.roll_rad,
                pitch_rad: a.pitch_rad,
                yaw_rad: a.yaw_rad,
            },
        });
    }

    /// An altitude sample from the bridge.
    pub fn on_altitude(&mut self, a: &AltitudeSample) {
        let Some(source) = AltitudeSource::from_code(a.source) else {
            self.rep.unknown_altitude_source += 1;
            return;
        };
        self.rings.push(Sample::Range {
            t_us: a.time_us,
            range_m: a.range_m,
            source,
        });
    }

    /// A velocity sample from the bridge (the autopilot's estimate).
    pub fn on_velocity(&mut self, v: &VelocitySample) {
        self.rings.push(Sample::Velocity {
            t_us: v.time_us,
            v_ne_m_s: [v.v_north_m_s, v.v_east_m_s],
        });
    }

    /// No frame within the camera timeout, at companion time `now_us`. Before the first frame
    /// the camera is starting, not stalled: nothing is flagged or logged.
    pub fn on_camera_timeout(&mut self, now_us: u64, timeout_ms: u64) {
        if self.step.counts().frames == 0 {
            return;
        }
        if self.step.on_camera_timeout() {
            tracing::warn!("estimator: no frame for {timeout_ms} ms: camera stalled");
            if let Some(rec) = &self.recorder {
                rec.log(
                    now_us,
                    Level::Warning,
                    format!("no frame for {timeout_ms} ms: camera stalled"),
                );
            }
        }
        if let Some(rec) = &self.recorder {
            rec.event(now_us, Event::CameraTimeout);
        }
    }

    /// One frame of `hd.width_px × hd.height_px` gray pixels `px` at companion time `now_us`:
    /// the pose to publish, if the step gave one.
    ///
    /// # Errors
    /// A sample whose size does not match its header, a configuration that cannot make a
    /// tracker, OpenCV failures.
    pub fn on_frame(
        &mut self,
        now_us: u64,
        hd: &FrameHeader,
        px: &[u8],
    ) -> Result<Option<PoseSample>, EstimatorError> {
        let (w, h) = (hd.width_px, hd.height_px);
        if px.len() != (w as usize) * (h as usize) || w == 0 || h == 0 {
            return Err(EstimatorError::FrameSize {
                w,
                h,
                bytes: px.len(),
            });
        }
        // SAFETY: a read-only Mat header over `px`, which outlives `img` (dropped at the end of
        // this function); the front end only reads it (and copies the gray frame it keeps for
        // the next pair). The size was checked above.
        let img = unsafe {
            Mat::new_rows_cols_with_data_unsafe(
                h as i32,
                w as i32,
                opencv::core::CV_8UC1,
                px.as_ptr() as *mut std::ffi::c_void,
                w as usize,
            )
        }?;
        let r = self
            .step
            .on_frame(now_us, hd.seq, hd.capture_time_us, &img, &self.rings)?;
        let transition = r.transition.map(|t| transition_text(&t, hd.seq));
        if let Some((level, text)) = &transition {
            match level {
                Level::Info => tracing::info!("estimator: {text}"),
                _ => tracing::warn!("estimator: {text}"),
            }
        }
        if let Some(rec) = &self.recorder {
            rec.frame(now_us, hd.seq, hd.capture_time_us, &img, &self.rings, &r);
            if let Some((level, text)) = transition {
                rec.log(hd.capture_time_us, level, text);
            }
        }
        if r.status == FrameStatus::Updated {
            self.rep.reset_counter = r.reset_counter;
            self.rep.final_sigma_n_m = r.cov.sigma_n_m();
            self.rep.final_sigma_e_m = r.cov.sigma_e_m();
        }
        Ok(r.pose)
    }

    /// [`Self::on_frame`], with a frame the role cannot process skipped instead of ending the
    /// role: a sample whose size does not match its header (the next frame pairs with the
    /// last good one), or an OpenCV failure on its pixels (the chain restarts with the next
    /// frame, as after a camera stall), is counted (`frame_errors`) and logged (the first and
    /// then every power of two). One bad frame costs a step, not the flight's VO.
    ///
    /// # Errors
    /// What no later frame can mend: a configuration that cannot make a tracker.
    pub fn on_frame_or_skip(
        &mut self,
        now_us: u64,
        hd: &FrameHeader,
        px: &[u8],
    ) -> Result<Option<PoseSample>, EstimatorError> {
        match self.on_frame(now_us, hd, px) {
            Err(
                e @ (EstimatorError::FrameSize { .. }
                | EstimatorError::OpenCv(_)
                | EstimatorError::Tracker(TrackerError::FrontEnd(_))),
            ) => {
                self.rep.frame_errors += 1;
                if !matches!(e, EstimatorError::FrameSize { .. }) {
                    // the front end may have stopped half way through the frame
                    self.step.interrupt();
                }
                let n = self.rep.frame_errors;
                if n.is_power_of_two() {
                    let text = format!("frame {} skipped ({n} so far): {e}", hd.seq);
                    tracing::warn!("estimator: {text}");
                    if let Some(rec) = &self.recorder {
                        rec.log(hd.capture_time_us, Level::Warning, text);
                    }
                }
                Ok(None)
            }
            r => r,
        }
    }

    /// The time the last step took, ms (measured by the role on its clock).
    pub fn record_step_ms(&mut self, ms: f64) {
        if self.step_ms.len() < STEP_KEEP {
            self.step_ms.push(ms as f32);
        }
    }

    /// A frame skipped because a newer one was waiting.
    pub fn skipped_frame(&mut self) {
        self.rep.frames_skipped += 1;
    }

    /// A failed publication.
    pub fn send_error(&mut self) {
        self.rep.send_errors += 1;
    }

    /// The role's health now.
    pub fn health(&self) -> Health {
        self.step.health()
    }

    /// Records every frame, its sensors, pose and state changes to a flight log from now on.
    pub fn record_to(&mut self, rec: Recorder) {
        self.recorder = Some(rec);
    }

    /// The flight log's handle, if recording.
    pub fn recorder(&self) -> Option<&Recorder> {
        self.recorder.as_ref()
    }

    /// The report of the run so far.
    pub fn report(&self) -> EstimatorReport {
        let mut rep = self.rep.clone();
        rep.counts = self.step.counts();
        let s = sorted_finite(self.step_ms.iter().map(|v| f64::from(*v)));
        rep.step_ms_p50 = percentile(&s, 0.5);
        rep.step_ms_p99 = percentile(&s, 0.99);
        rep.forward = self
            .step
            .tracker()
            .and_then(|t| t.forward())
            .map(|f| f.stats());
        rep
    }
}

/// Runs the estimator role until `stop`, on `clock`.
///
/// # Errors
/// Configuration the estimator cannot use (no focal length), iceoryx2 or OpenCV failures.
pub fn run(
    ipc_settings: &IpcSettings,
    cfg: &Config,
    stop: &Stop,
    clock: &dyn Clock,
    recorder: Option<Recorder>,
) -> Result<EstimatorReport, EstimatorError> {
    let node = ipc_settings.node("vouch-estimator")?;
    let frames = ipc::frames(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("frame subscriber", e))?;
    let att_sub = ipc::attitude(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("attitude subscriber", e))?;
    let alt_sub = ipc::altitude(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("altitude subscriber", e))?;
    let vel_sub = ipc::velocity(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("velocity subscriber", e))?;
    let pose_pub = ipc::pose(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| ipc::err("pose publisher", e))?;
    let pose_note = ipc::notifier(&node, service::POSE_EVENT)?;
    let frame_listener = ipc::listener(&node, service::FRAMES_EVENT)?;
    let mut health = ipc::HealthPublisher::new(&node, cfg.companion.health_period_ms)?;
    let waitset = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Svc>()
        .map_err(|e| ipc::err("waitset", e))?;
    let timeout_ms = cfg.companion.camera_timeout_ms.max(10);
    let frame_guard = waitset
        .attach_deadline(&frame_listener, Duration::from_millis(timeout_ms))
        .map_err(|e| ipc::err("waitset attach", e))?;
    let _health_interval = waitset
        .attach_interval(Duration::from_millis(
            cfg.companion.health_period_ms.max(10),
        ))
        .map_err(|e| ipc::err("waitset interval", e))?;
    let mut core = EstimatorCore::new(cfg);
    if let Some(r) = recorder {
        core.record_to(r);
    }
    let failure: std::cell::RefCell<Option<EstimatorError>> = std::cell::RefCell::new(None);
    tracing::info!("estimator: waiting for frames on {}", service::FRAMES);

    let mut on_event = |id: WaitSetAttachmentId<ipc::Svc>| -> CallbackProgression {
        while let Ok(Some(s)) = att_sub.receive() {
            core.on_attitude(s.payload());
        }
        while let Ok(Some(s)) = alt_sub.receive() {
            core.on_altitude(s.payload());
        }
        while let Ok(Some(s)) = vel_sub.receive() {
            core.on_velocity(s.payload());
        }
        if id.has_missed_deadline(&frame_guard) {
            core.on_camera_timeout(clock.now_us(), timeout_ms);
        }
        if id.has_event_from(&frame_guard) {
            // the wake-up itself is the information; its count is not needed
            let _ = frame_listener.try_wait(|_| {});
            // the newest frame; older ones still queued are skipped (counted)
            let mut newest = None;
            while let Ok(Some(f)) = frames.receive() {
                if newest.is_some() {
                    core.skipped_frame();
                }
                newest = Some(f);
            }
            if let Some(f) = newest {
                let started = clock.now_us();
                match core.on_frame_or_skip(started, f.user_header(), f.payload()) {
                    Ok(Some(pose)) => {
                        if pose_pub.send_copy(pose).is_err() || pose_note.notify().is_err() {
                            core.send_error();
                        }
                    }
                    Ok(None) => {}
                    Err(e) => {
                        *failure.borrow_mut() = Some(e);
                        return CallbackProgression::Stop;
                    }
                }
                core.record_step_ms(clock.now_us().saturating_sub(started) as f64 / 1e3);
            }
        }
        // every wake-up (frame, deadline or the health interval) ticks the health publisher
        if let Some(h) = health.tick(clock.now_us(), &core.health()) {
            if let Some(r) = core.recorder() {
                r.health(&h);
            }
        }
        CallbackProgression::Continue
    };
    while !stop.is_set() && failure.borrow().is_none() {
        waitset
            .wait_and_process_once_with_timeout(&mut on_event, Duration::from_millis(100))
            .map_err(|e| ipc::err("wait", e))?;
    }
    if let Some(f) = failure.into_inner() {
        return Err(f);
    }
    let mut rep = core.report();
    rep.send_errors += health.send_errors;
    Ok(rep)
}
