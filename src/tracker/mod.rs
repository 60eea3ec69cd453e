//! The one per-frame step from frame to pose, called alike by the estimator role of `vouch run`,
//! the lock-step `vouch sim`, `vouch replay` and every dataset evaluation ([`FrameStep`]).
//!
//! It is the only place that aligns the sensors to a frame ([`sensors`]), decides whether a
//! frame is stale, interrupted or gives no estimate, runs the configured model's tracker
//! ([`ground`] for the nadir and attitude models, [`forward`] for the forward camera) and
//! packages the pose the autopilot receives. No I/O, no clock reads: the caller passes the time.

pub mod forward;
pub mod ground;
pub mod pose;
pub mod sensors;

use crate::config::{Config, ConfigError, ModelChoice};
use crate::core::{Cov2, FrameInput, GapPrediction, NoEstimate, StepOutput, StepStatus};
use crate::frontend::FrontEndError;
use nalgebra::Vector2;
use opencv::core::Mat;
use opencv::prelude::MatTraitConst;
use pose::pose_cov21;
use sensors::{SensorSource, Unavailable};
use vouch_hal::payload::{flags, PoseSample};

pub use forward::{ForwardStats, ForwardTracker, Matched};
pub use ground::{StepResult, VoTracker};

/// Why the step failed (not a property of the frames: those are statuses).
#[derive(Debug, thiserror::Error)]
pub enum TrackerError {
    #[error("estimator configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("front end: {0}")]
    FrontEnd(#[from] FrontEndError),
}

/// The VO of the configured model: the ground models' tracker or the forward camera's.
pub enum Tracker {
    Ground(Box<VoTracker>),
    Forward(Box<ForwardTracker>),
}

impl Tracker {
    /// The tracker of `cfg.model` for frames of `w × h`, starting at `start_ne_m`.
    ///
    /// # Errors
    /// No focal length, front-end settings OpenCV rejects.
    pub fn new(
        cfg: &Config,
        w: u32,
        h: u32,
        start_ne_m: Vector2<f64>,
    ) -> Result<Self, TrackerError> {
        if cfg.model == ModelChoice::Essential {
            let intr = cfg.intrinsics(w, h)?;
            return Ok(Tracker::Forward(Box::new(ForwardTracker::new(
                cfg, &intr, start_ne_m,
            )?)));
        }
        let ec = cfg.estimator(w, h)?;
        let v = VoTracker::new(
            ec,
            cfg.frontend.clone(),
            cfg.undistort(&ec.intrinsics),
            start_ne_m,
        )?;
        Ok(Tracker::Ground(Box::new(v)))
    }

    /// The ground tracker, if this is one.
    pub fn ground(&self) -> Option<&VoTracker> {
        match self {
            Tracker::Ground(v) => Some(v),
            Tracker::Forward(_) => None,
        }
    }

    /// The forward tracker, if this is one.
    pub fn forward(&self) -> Option<&ForwardTracker> {
        match self {
            Tracker::Forward(f) => Some(f),
            Tracker::Ground(_) => None,
        }
    }

    /// Measured pairs by the path their correspondences took (klt, klt_coarse, coarse, …),
    /// since the tracker was made.
    pub fn path_counts(&self) -> Vec<(crate::frontend::AssocPath, u64)> {
        match self {
            Tracker::Ground(v) => v.path_counts(),
            Tracker::Forward(f) => f.path_counts(),
        }
    }

    /// KLT passes whose earlier frame's grey levels were matched to the later one's (an
    /// exposure change), since the tracker was made.
    pub fn gain_matches(&self) -> u64 {
        match self {
            Tracker::Ground(v) => v.gain_matches(),
            Tracker::Forward(f) => f.gain_matches(),
        }
    }

    pub fn position_ne_m(&self) -> Vector2<f64> {
        match self {
            Tracker::Ground(v) => v.estimator().position_ne_m(),
            Tracker::Forward(f) => f.position_ne_m(),
        }
    }

    pub fn covariance(&self) -> Cov2 {
        match self {
            Tracker::Ground(v) => v.estimator().covariance(),
            Tracker::Forward(f) => f.covariance(),
        }
    }

    /// The position and covariance at `t_us` if nothing is measured until then (a frame the
    /// tracker is not given: the sensors stale): the ground tracker's gap prediction, the
    /// forward tracker's held position with the unobserved motion's covariance.
    pub fn predicted_at(
        &self,
        t_us: u64,
        link_velocity_ne_m_s: Option<Vector2<f64>>,
    ) -> (Vector2<f64>, Cov2) {
        match self {
            Tracker::Ground(v) => v.estimator().predicted_at(t_us, link_velocity_ne_m_s),
            Tracker::Forward(f) => (f.position_ne_m(), f.covariance_at(t_us)),
        }
    }

    /// Segments restarted since the tracker was made.
    pub fn reset_counter(&self) -> u32 {
        match self {
            Tracker::Ground(v) => v.estimator().reset_counter(),
            Tracker::Forward(f) => f.reset_counter(),
        }
    }

    /// A new VO segment at `start_ne_m`.
    pub fn restart(&mut self, start_ne_m: Vector2<f64>) {
        match self {
            Tracker::Ground(v) => v.restart(start_ne_m),
            Tracker::Forward(f) => f.restart(start_ne_m),
        }
    }

    /// Forgets the frames; the estimate is kept.
    pub fn interrupt(&mut self) {
        match self {
            Tracker::Ground(v) => v.interrupt(),
            Tracker::Forward(f) => f.interrupt(),
        }
    }

    /// One frame (see [`VoTracker::process`]).
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn process(
        &mut self,
        id: u64,
        t_us: u64,
        img: &Mat,
        s: FrameInput,
        link_velocity_ne_m_s: Option<Vector2<f64>>,
    ) -> StepResult {
        match self {
            Tracker::Ground(v) => v.process(id, t_us, img, s, link_velocity_ne_m_s),
            Tracker::Forward(f) => f.process(t_us, img, s),
        }
    }
}

/// The report of a frame the tracker is not given (the sensors stale, another size): what the
/// estimate is worth at its time `t`, the motion since the last frame not observed; no pose.
fn unmeasured(
    tracker: &Tracker,
    sensors: &dyn SensorSource,
    t: u64,
    status: FrameStatus,
    transition: Option<Transition>,
) -> FrameReport {
    let link_v = sensors.velocity_at(t).map(|v| Vector2::new(v[0], v[1]));
    let (pos_ne_m, cov) = tracker.predicted_at(t, link_v);
    FrameReport {
        status,
        pos_ne_m,
        cov,
        inliers: 0,
        reset_counter: tracker.reset_counter(),
        sensors: None,
        pose: None,
        transition,
    }
}

/// Which sensor was stale at a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StaleSensor {
    Attitude,
    Altitude,
}

impl StaleSensor {
    pub fn as_str(self) -> &'static str {
        match self {
            StaleSensor::Attitude => "attitude",
            StaleSensor::Altitude => "altitude",
        }
    }
}

/// What became of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrameStatus {
    /// The first frame of a chain: nothing to pair with yet.
    First,
    /// The position was updated.
    Updated,
    /// No estimate from this pair (position held, covariance grown).
    NoEstimate(NoEstimate),
    /// The attitude or height at the capture time was stale or missing: no step, the chain
    /// restarts when they return.
    Stale(StaleSensor, Unavailable),
}

impl FrameStatus {
    /// The label used in trajectory records: "ok", "start", "stale_sensor" or the reason.
    pub fn label(&self) -> &'static str {
        match self {
            FrameStatus::First => "start",
            FrameStatus::Updated => "ok",
            FrameStatus::NoEstimate(r) => r.as_str(),
            FrameStatus::Stale(..) => "stale_sensor",
        }
    }
}

/// A change of the estimator's state worth telling the operator (logged by the roles).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Transition {
    /// The attitude or altitude went stale (not merely absent before the first sample).
    SensorStale(StaleSensor),
    /// A pair gave no estimate after poses were flowing.
    TrackingLost(NoEstimate),
    /// Poses flow again.
    Tracking,
}

/// The outcome of one frame.
#[derive(Clone, Copy, Debug)]
pub struct FrameReport {
    pub status: FrameStatus,
    /// The estimate after this frame (held when not updated), north/east, m.
    pub pos_ne_m: Vector2<f64>,
    pub cov: Cov2,
    pub inliers: usize,
    pub reset_counter: u32,
    /// The attitude and height aligned to the frame (`None` when stale).
    pub sensors: Option<FrameInput>,
    /// The pose for the autopilot, only when the position was updated.
    pub pose: Option<PoseSample>,
    pub transition: Option<Transition>,
}

/// What the step has seen since it started.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct FrameCounts {
    pub frames: u64,
    pub poses: u64,
    pub no_estimate: u64,
    pub stale_attitude: u64,
    pub stale_altitude: u64,
    pub camera_stalls: u64,
    /// Frames missing from the camera's sequence numbers.
    pub dropped: u64,
    /// Frames of another size than the first (refused: the intrinsics are for the first size).
    pub size_mismatch: u64,
    /// Updated steps whose pose was not sendable (not finite, not positive, out of bounds):
    /// counted, never sent.
    pub poses_rejected: u64,
    /// Gaps (frames without an estimate) closed by measuring a later frame against the last
    /// good keyframe, the frames they spanned, and the longest, s.
    pub gaps_bridged: u64,
    pub gap_frames_bridged: u64,
    pub longest_bridge_s: f64,
    /// Frames without an estimate predicted from the autopilot's velocity, from VO's last
    /// velocity, or held (no velocity known).
    pub gap_link_velocity: u64,
    pub gap_last_velocity: u64,
    pub gap_held: u64,
}

/// The one per-frame step: sensors aligned to the frame, stale/gap policy, the model's tracker,
/// the pose packaged for the autopilot.
pub struct FrameStep {
    cfg: Config,
    tracker: Option<Tracker>,
    start_ne_m: Vector2<f64>,
    /// Variances echoed in the pose covariance: vertical (the rangefinder's u_d), m², and
    /// roll, pitch, yaw, rad².
    var_d_m2: f64,
    var_att_rad2: [f64; 3],
    /// Health flags of the estimator ([`flags`]).
    flags: u32,
    /// Why the last pair gave no estimate (while [`flags::TRACKING_LOST`] is set).
    reason: Option<NoEstimate>,
    counts: FrameCounts,
    last_seq: Option<u64>,
    given_step_length_m: Option<f64>,
    /// The frame size the tracker (its camera's intrinsics) was made for.
    frame_size: (u32, u32),
}

impl FrameStep {
    /// A step for the configuration; the tracker is made at the first frame (its size).
    pub fn new(cfg: &Config) -> Self {
        let u = cfg.uncertainty_model();
        Self {
            cfg: cfg.clone(),
            tracker: None,
            start_ne_m: Vector2::zeros(),
            var_d_m2: u.sigmas.u_depth_m.powi(2),
            var_att_rad2: [
                u.sigmas.u_roll_rad.powi(2),
                u.sigmas.u_pitch_rad.powi(2),
                u.sigmas.u_yaw_rad.powi(2),
            ],
            flags: 0,
            reason: None,
            counts: FrameCounts::default(),
            last_seq: None,
            given_step_length_m: None,
            frame_size: (0, 0),
        }
    }

    pub fn tracker(&self) -> Option<&Tracker> {
        self.tracker.as_ref()
    }

    pub fn counts(&self) -> FrameCounts {
        self.counts
    }

    /// The estimator's health flags ([`flags`]: camera stalled, attitude/altitude stale,
    /// tracking lost).
    pub fn flags(&self) -> u32 {
        self.flags
    }

    /// Why the last pair gave no estimate, while tracking is lost.
    pub fn reason(&self) -> Option<NoEstimate> {
        self.reason
    }

    /// The estimator's health sample (time left 0 for the caller to stamp).
    pub fn health(&self) -> vouch_hal::payload::Health {
        let c = self.counts;
        vouch_hal::payload::Health {
            role: vouch_hal::payload::ROLE_ESTIMATOR,
            flags: self.flags,
            frames: c.frames,
            poses: c.poses,
            no_estimate: c.no_estimate,
            stale_attitude: c.stale_attitude,
            stale_altitude: c.stale_altitude,
            camera_timeouts: c.camera_stalls,
            dropped: c.dropped,
            reset_counter: u64::from(self.tracker.as_ref().map_or(0, Tracker::reset_counter)),
            reason: self.reason.map_or(0, |r| r.code()),
            ..vouch_hal::payload::Health::default()
        }
    }

    /// A new VO segment starting at `start_ne_m` (reset_counter + 1 once a tracker runs).
    pub fn restart(&mut self, start_ne_m: Vector2<f64>) {
        self.start_ne_m = start_ne_m;
        if let Some(t) = self.tracker.as_mut() {
            t.restart(start_ne_m);
        }
    }

    /// With `essential.scale = "given"`: the length of the next step, m (evaluation only).
    pub fn set_given_step_length(&mut self, len_m: Option<f64>) {
        self.given_step_length_m = len_m;
    }

    /// Forgets the frames (a gap in the input): the next frame starts a new chain; the
    /// estimate is kept.
    pub fn interrupt(&mut self) {
        if let Some(t) = self.tracker.as_mut() {
            t.interrupt();
        }
    }

    /// No frame arrived within the camera timeout: the chain restarts with the next frame.
    /// Returns true when this is a new stall (for logging).
    pub fn on_camera_timeout(&mut self) -> bool {
        let new = self.flags & flags::CAMERA_STALLED == 0;
        if new {
            self.counts.camera_stalls += 1;
        }
        self.flags |= flags::CAMERA_STALLED;
        if let Some(t) = self.tracker.as_mut() {
            t.interrupt();
        }
        new
    }

    /// One frame `img` captured at `capture_time_us` with camera sequence number `seq`, at
    /// companion time `now_us` (stamped on the pose), the sensors read from `sensors`.
    ///
    /// # Errors
    /// The configuration cannot make a tracker for this frame size, or OpenCV failed. Bad
    /// images, stale sensors and failed pairs are statuses, not errors.
    pub fn on_frame(
        &mut self,
        now_us: u64,
        seq: u64,
        capture_time_us: u64,
        img: &Mat,
        sensors: &dyn SensorSource,
    ) -> Result<FrameReport, TrackerError> {
        self.flags &= !flags::CAMERA_STALLED;
        self.counts.frames += 1;
        if let Some(l) = self.last_seq {
            self.counts.dropped += seq.saturating_sub(l.saturating_add(1));
        }
        self.last_seq = Some(seq);
        let t = capture_time_us;
        let size = (img.cols().max(0) as u32, img.rows().max(0) as u32);
        let tracker = match self.tracker {
            Some(ref mut t) => t,
            None => {
                self.frame_size = size;
                self.tracker
                    .insert(Tracker::new(&self.cfg, size.0, size.1, self.start_ne_m)?)
            }
        };
        if size != self.frame_size {
            // the camera's intrinsics are the first frames': a frame of another size would be
            // measured with another camera's focal length and centre
            let r = NoEstimate::SizeMismatch;
            self.counts.no_estimate += 1;
            if self.counts.size_mismatch == 0 {
                tracing::warn!(
                    "estimator: a {}×{} frame after {}×{} ones: refused (the camera's intrinsics are for the first size)",
                    size.0, size.1, self.frame_size.0, self.frame_size.1
                );
            }
            self.counts.size_mismatch += 1;
            let transition =
                (self.flags & flags::TRACKING_LOST == 0).then_some(Transition::TrackingLost(r));
            self.flags |= flags::TRACKING_LOST;
            self.reason = Some(r);
            return Ok(unmeasured(
                tracker,
                sensors,
                t,
                FrameStatus::NoEstimate(r),
                transition,
            ));
        }
        let aligned = sensors
            .attitude_at(t)
            .map_err(|e| (StaleSensor::Attitude, e))
            .and_then(|a| {
                sensors
                    .height_at(t)
                    .map(|h| FrameInput {
                        attitude: a,
                        depth_m: h,
                        held_var: sensors.held_var_at(t),
                    })
                    .map_err(|e| (StaleSensor::Altitude, e))
            });
        let input = match aligned {
            Ok(i) => i,
            Err((which, why)) => {
                let flag = match which {
                    StaleSensor::Attitude => {
                        self.counts.stale_attitude += 1;
                        flags::ATTITUDE_STALE
                    }
                    StaleSensor::Altitude => {
                        self.counts.stale_altitude += 1;
                        flags::ALTITUDE_STALE
                    }
                };
                let transition = (self.flags & flag == 0 && why != Unavailable::NoData)
                    .then_some(Transition::SensorStale(which));
                self.flags |= flag;
                tracker.interrupt();
                return Ok(unmeasured(
                    tracker,
                    sensors,
                    t,
                    FrameStatus::Stale(which, why),
                    transition,
                ));
            }
        };
        self.flags &= !(flags::ATTITUDE_STALE | flags::ALTITUDE_STALE);
        if let Tracker::Forward(f) = tracker {
            f.set_given_step_length(self.given_step_length_m.take());
        }
        let link_v = sensors.velocity_at(t).map(|v| Vector2::new(v[0], v[1]));
        let out = tracker.process(seq, t, img, input, link_v)?;
        let Some(o) = out else {
            return Ok(FrameReport {
                status: FrameStatus::First,
                pos_ne_m: tracker.position_ne_m(),
                cov: tracker.covariance(),
                inliers: 0,
                reset_counter: tracker.reset_counter(),
                sensors: Some(input),
                pose: None,
                transition: None,
            });
        };
        let mut report = FrameReport {
            status: FrameStatus::Updated,
            pos_ne_m: o.pos_ne_m,
            cov: o.cov,
            inliers: o.inliers,
            reset_counter: o.reset_counter,
            sensors: Some(input),
            pose: None,
            transition: None,
        };
        match o.status {
            StepStatus::Updated => {
                if self.flags & flags::TRACKING_LOST != 0 {
                    report.transition = Some(Transition::Tracking);
                }
                self.flags &= !flags::TRACKING_LOST;
                self.reason = None;
                if o.bridged > 0 {
                    let c = &mut self.counts;
                    c.gaps_bridged += 1;
                    c.gap_frames_bridged += u64::from(o.bridged);
                    let s = o.bridge_s;
                    c.longest_bridge_s = c.longest_bridge_s.max(s);
                }
                let pose = self.pose(now_us, t, &o, &input);
                match pose::check(&pose) {
                    Ok(()) => {
                        self.counts.poses += 1;
                        report.pose = Some(pose);
                    }
                    Err(why) => {
                        self.counts.poses_rejected += 1;
                        if self.counts.poses_rejected == 1 {
                            tracing::warn!("estimator: pose not sent: {why}");
                        }
                    }
                }
            }
            StepStatus::NoEstimate(r) => {
                // tracking lost: no pose; the covariance keeps growing and the front end
                // re-acquires on the next frames
                self.counts.no_estimate += 1;
                let how = tracker
                    .ground()
                    .and_then(|g| g.estimator().gap_prediction());
                match how {
                    Some(GapPrediction::Link) => self.counts.gap_link_velocity += 1,
                    Some(GapPrediction::LastVelocity) => self.counts.gap_last_velocity += 1,
                    Some(GapPrediction::Held) => self.counts.gap_held += 1,
                    None => {}
                }
                if self.flags & flags::TRACKING_LOST == 0 {
                    report.transition = Some(Transition::TrackingLost(r));
                }
                self.flags |= flags::TRACKING_LOST;
                self.reason = Some(r);
                report.status = FrameStatus::NoEstimate(r);
            }
        }
        Ok(report)
    }

    /// The pose sample of an updated step: north/east from VO, down = −height (the
    /// rangefinder's), the autopilot's own attitude echoed, the 21-float covariance, quality =
    /// the inlier count capped at 100.
    fn pose(&self, now_us: u64, t_us: u64, o: &StepOutput, input: &FrameInput) -> PoseSample {
        let a = input.attitude;
        PoseSample {
            capture_time_us: t_us,
            published_us: now_us,
            position_ned_m: [o.pos_ne_m.x, o.pos_ne_m.y, -input.depth_m],
            attitude_rad: [a.roll_rad, a.pitch_rad, a.yaw_rad],
            pose_covariance: pose_cov21(&o.cov, self.var_d_m2, self.var_att_rad2),
            reset_counter: o.reset_counter,
            quality: o.inliers.min(100) as u32,
            inliers: o.inliers.min(u32::MAX as usize) as u32,
        }
    }
}
