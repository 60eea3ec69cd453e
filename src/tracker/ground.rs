//! The ground models' tracker (nadir, attitude-compensated): front end + estimator + the few
//! recent frame samples the front end may still pair with. One frame in (image, attitude and
//! height at its capture time), at most one step out.

use crate::core::geometry::{plane_homography, rotation_homography};
use crate::core::{
    Estimator, EstimatorConfig, FrameInput, FrameSample, ModelStep, NoEstimate, StepInput,
    StepOutput, StepStatus,
};
use crate::frontend::pipeline::Undistort;
use crate::frontend::{AssocPath, FrameOutcome, FrontEnd, FrontEndConfig, FrontEndError};
use nalgebra::{Vector2, Vector3};
use opencv::core::Mat;

/// A frame's step: `None` for the first frame of a chain; errors are OpenCV failures.
pub type StepResult = Result<Option<StepOutput>, FrontEndError>;

/// One pair, not chained: `cur` (captured with `cur_in`) after the front end's earlier frame
/// (captured with `prev_in`), the attitude prior between the two set first, and the model's
/// step between them or the reason for none. What `vouch pair` and the survey evaluation
/// measure per pair.
///
/// # Errors
/// OpenCV failures (not bad images: those are no-estimates).
pub fn pair_step(
    fe: &mut FrontEnd,
    est: &Estimator,
    cur: &Mat,
    prev_in: &FrameInput,
    cur_in: &FrameInput,
) -> Result<Result<ModelStep, NoEstimate>, FrontEndError> {
    let cfg = est.config();
    fe.set_motion_prior(Some(rotation_homography(
        &cfg.intrinsics,
        &cfg.mount,
        &prev_in.attitude,
        &cur_in.attitude,
    )));
    Ok(match fe.push_frame(cur)? {
        FrameOutcome::Pair { .. } => est.evaluate(prev_in, cur_in, fe.observation()),
        FrameOutcome::NoEstimate { reason, .. } => Err(reason),
        FrameOutcome::First { .. } => Err(NoEstimate::TooFewFeatures),
    })
}

/// Frame samples kept for pairing (the front end pairs with its last usable frame).
const KEPT: usize = 8;

/// Front end, estimator and the recent frames.
pub struct VoTracker {
    fe: FrontEnd,
    est: Estimator,
    cfg: EstimatorConfig,
    samples: heapless::Vec<(u64, FrameSample), KEPT>,
    /// The last frame measured (or the first of the chain): the front end's anchor while a gap
    /// is open.
    keyframe: Option<(u64, FrameSample)>,
}

impl VoTracker {
    /// A tracker whose estimate starts at `start_ne_m`.
    ///
    /// # Errors
    /// A front-end configuration OpenCV rejects.
    pub fn new(
        cfg: EstimatorConfig,
        frontend: FrontEndConfig,
        undistort: Option<Undistort>,
        start_ne_m: Vector2<f64>,
    ) -> Result<Self, FrontEndError> {
        Ok(Self {
            fe: FrontEnd::new(frontend, undistort)?,
            est: Estimator::new_at(cfg, start_ne_m),
            cfg,
            samples: heapless::Vec::new(),
            keyframe: None,
        })
    }

    pub fn estimator(&self) -> &Estimator {
        &self.est
    }

    /// Motion priors the front end corrected by phase correlation, and correlations it
    /// refused, since the tracker was made ([`FrontEnd::phase_corrections`]).
    pub fn phase_corrections(&self) -> (u64, u64) {
        self.fe.phase_corrections()
    }

    /// Measured pairs by the path their correspondences took ([`FrontEnd::path_counts`]).
    pub fn path_counts(&self) -> Vec<(AssocPath, u64)> {
        self.fe.path_counts()
    }

    /// KLT passes whose earlier frame's grey levels were matched to the later one's
    /// ([`FrontEnd::gain_matches`]).
    pub fn gain_matches(&self) -> u64 {
        self.fe.gain_matches()
    }

    /// Re-initialises the estimate at `start_ne_m` (a new VO segment; reset_counter + 1).
    pub fn restart(&mut self, start_ne_m: Vector2<f64>) {
        self.est.reset(start_ne_m);
        self.interrupt();
    }

    /// Forgets the frames (sensor gap, camera stall): the next frame starts a new pair chain;
    /// the estimate and its covariance are kept.
    pub fn interrupt(&mut self) {
        self.fe.reset();
        self.samples.clear();
        self.keyframe = None;
    }

    fn find(&self, idx: u64) -> Option<FrameSample> {
        self.samples
            .iter()
            .chain(self.keyframe.iter())
            .find(|(k, _)| *k == idx)
            .map(|(_, f)| *f)
    }

    /// The tracking prior from frame `from` to a frame with `cur`: the attitude change and the
    /// predicted displacement `d_ne_m` over the ground at `from`'s height.
    fn prior(&self, from: &FrameSample, cur: &FrameInput, d_ne_m: Vector2<f64>) -> [[f64; 3]; 3] {
        plane_homography(
            &self.cfg.intrinsics,
            &self.cfg.mount,
            &from.sensors.attitude,
            &cur.attitude,
            &Vector3::new(d_ne_m.x, d_ne_m.y, 0.0),
            from.sensors.depth_m,
        )
    }

    fn keep(&mut self, idx: u64, s: FrameSample) {
        if self.samples.is_full() {
            self.samples.remove(0);
        }
        let _ = self.samples.push((idx, s));
    }

    /// One frame captured at `t_us` with the attitude and height at that time. `None` for the
    /// first frame of a chain; otherwise the estimator's step (updated or a reasoned no-estimate,
    /// in which case the covariance still grows by the step's prior).
    ///
    /// # Errors
    /// OpenCV failures (not bad images: those are no-estimates).
    pub fn process(
        &mut self,
        frame_id: u64,
        t_us: u64,
        img: &Mat,
        s: FrameInput,
        link_velocity_ne_m_s: Option<Vector2<f64>>,
    ) -> StepResult {
        let sensors = s;
        let link_v = link_velocity_ne_m_s;
        let sample = FrameSample {
            frame_id,
            t_us,
            sensors,
        };
        // the attitude change and the motion predicted since the previous frame, and since the
        // last good keyframe while a gap is open
        if let Some((_, prev)) = self.samples.last() {
            let dt_s = t_us.saturating_sub(prev.t_us) as f64 * 1e-6;
            let d = self.est.predicted_velocity(link_v) * dt_s;
            self.fe
                .set_motion_prior(Some(self.prior(prev, &sensors, d)));
        }
        if let Some(kf) = self.fe.anchor_index().and_then(|i| self.find(i)) {
            let d = self.est.predicted_since_keyframe(t_us, link_v);
            self.fe.set_anchor_prior(Some(self.prior(&kf, &sensors, d)));
        }
        let out = match self.fe.push_frame(img)? {
            FrameOutcome::First { index } => {
                // a new chain: after an interruption the estimate is predicted to this frame
                self.keep(index, sample);
                self.keyframe = Some((index, sample));
                self.est.rebase(&sample, link_v);
                None
            }
            FrameOutcome::Pair {
                prev_index,
                cur_index,
            } => {
                let prev = self.find(prev_index);
                self.keep(cur_index, sample);
                self.keyframe = Some((cur_index, sample));
                prev.map(|prev| {
                    self.est.step(&StepInput {
                        prev,
                        cur: sample,
                        observation: Ok(self.fe.observation()),
                        link_velocity_ne_m_s: link_v,
                    })
                })
            }
            FrameOutcome::NoEstimate {
                prev_index,
                cur_index,
                reason,
                usable,
            } => {
                let prev = prev_index.and_then(|p| self.find(p)).unwrap_or(sample);
                let out = self.est.step(&StepInput {
                    prev,
                    cur: sample,
                    observation: Err(reason),
                    link_velocity_ne_m_s: link_v,
                });
                if usable {
                    // the next pair starts from this frame (and from the anchor, if one is kept);
                    // the estimate there is the prediction of this step
                    self.keep(cur_index, sample);
                    self.est.hold(&sample);
                }
                Some(out)
            }
        };
        Ok(out)
    }

    /// True when the last output was an update.
    pub fn updated(out: &Option<StepOutput>) -> bool {
        out.as_ref()
            .is_some_and(|o| o.status == StepStatus::Updated)
    }
}
