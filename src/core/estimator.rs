//! The real-time estimator: a pure `step(input) -> output`. No I/O, no clock reads, no
//! heap allocation per step (the inlier set is borrowed from the caller).

use super::covariance::{Cov2, PositionUncertainty};
use super::geometry::{Intrinsics, Mount};
use super::model::{FrameInput, ModelInput, ModelKind, ModelStep};
use super::observation::{NoEstimate, PairObservation};
use super::sources::UncertaintyModel;
use super::{attitude, nadir};
use nalgebra::Vector2;

/// Everything the estimator is configured with.
#[derive(Clone, Copy, Debug)]
pub struct EstimatorConfig {
    pub model: ModelKind,
    pub intrinsics: Intrinsics,
    pub mount: Mount,
    pub uncertainty: UncertaintyModel,
}

/// One frame as the estimator sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameSample {
    /// Sequence number of the frame (consecutive frames differ by 1).
    pub frame_id: u64,
    /// Capture time, µs (companion clock).
    pub t_us: u64,
    pub sensors: FrameInput,
}

/// Input of one step: two frames and what the front end found between them.
#[derive(Clone, Copy, Debug)]
pub struct StepInput<'a> {
    pub prev: FrameSample,
    pub cur: FrameSample,
    pub observation: Result<&'a PairObservation, NoEstimate>,
    /// The autopilot's horizontal velocity estimate at the later frame, north/east m/s, where
    /// the link gives one: predicts the position through a gap.
    pub link_velocity_ne_m_s: Option<Vector2<f64>>,
}

/// Outcome of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepStatus {
    /// The position was updated from the frame pair.
    Updated,
    /// No estimate from this pair; position held, covariance grown by the unobserved motion.
    NoEstimate(NoEstimate),
}

/// Estimate after one step.
#[derive(Clone, Copy, Debug)]
pub struct StepOutput {
    /// Capture time of the later frame, µs.
    pub t_us: u64,
    /// Position north/east relative to the start, m.
    pub pos_ne_m: Vector2<f64>,
    pub cov: Cov2,
    /// Displacement of this step (zero without an estimate), m.
    pub displacement_ne_m: Vector2<f64>,
    /// Covariance of this step's displacement alone, m².
    pub displacement_cov: Cov2,
    pub status: StepStatus,
    pub inliers: usize,
    /// Times the estimate was re-initialised.
    pub reset_counter: u32,
    /// With an update: the failed frames since the keyframe it was measured from (0: no gap;
    /// n: a gap of n frames bridged).
    pub bridged: u32,
    /// With `bridged > 0`: the time from the keyframe to this frame, s.
    pub bridge_s: f64,
}

/// What predicts the position through a gap (the frames since the keyframe without an
/// estimate).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum GapPrediction {
    /// The autopilot's velocity (σ `link_velocity_sigma_m_s`).
    Link,
    /// The last velocity VO measured (its own σ plus `unobserved_speed_sigma_m_s`).
    LastVelocity,
    /// No velocity known: held, σ the maximum speed (`max_speed_m_s`).
    Held,
}

/// The estimate at the front end's keyframe: the earlier frame the next pair is measured from.
#[derive(Clone, Debug)]
struct Keyframe {
    frame_id: u64,
    pos_ne_m: Vector2<f64>,
    unc: PositionUncertainty,
    /// Frames since this keyframe without an estimate.
    failed: u32,
    /// The displacement predicted since it, integrated up to `pred_t_us`, m.
    pred_ne_m: Vector2<f64>,
    pred_t_us: u64,
    /// The prediction's σ per axis from the velocities' isotropic errors, summed interval by
    /// interval up to `pred_t_us` (each velocity's error taken as constant: σ grows linearly),
    /// m; with VO's last velocity, the time predicted with it, s (its covariance × that²).
    pred_sigma_m: f64,
    pred_vo_s: f64,
}

impl Keyframe {
    fn at(f: &FrameSample, pos_ne_m: Vector2<f64>, unc: &PositionUncertainty) -> Self {
        Self {
            frame_id: f.frame_id,
            pos_ne_m,
            unc: unc.clone(),
            failed: 0,
            pred_ne_m: Vector2::zeros(),
            pred_t_us: f.t_us,
            pred_sigma_m: 0.0,
            pred_vo_s: 0.0,
        }
    }
}

/// The keyframe's prediction carried on to `t_us` (no-op for an earlier time): the velocity
/// integrated over the interval since its last prediction, and its error with it (each
/// velocity's error taken as constant through its interval: σ grows linearly, not as a random
/// walk). Returns the prediction's covariance since the keyframe and how it was predicted.
fn predict(
    k: &mut Keyframe,
    u: &UncertaintyModel,
    vo_v: Option<(Vector2<f64>, Cov2)>,
    t_us: u64,
    link_v: Option<Vector2<f64>>,
) -> (Cov2, GapPrediction) {
    let dt = t_us.saturating_sub(k.pred_t_us) as f64 * 1e-6;
    let (v, how) = match (link_v, vo_v) {
        (Some(v), _) => {
            k.pred_sigma_m += u.link_velocity_sigma_m_s * dt;
            (v, GapPrediction::Link)
        }
        (None, Some((v, _))) => {
            k.pred_sigma_m += u.unobserved_speed_sigma_m_s * dt;
            k.pred_vo_s += dt;
            (v, GapPrediction::LastVelocity)
        }
        (None, None) => {
            k.pred_sigma_m += u.max_speed_m_s * dt;
            (Vector2::zeros(), GapPrediction::Held)
        }
    };
    k.pred_ne_m += v * dt;
    k.pred_t_us = k.pred_t_us.max(t_us);
    let s = k.pred_sigma_m;
    let mut cov = Cov2::from_sigmas(s, s);
    if let Some((_, cv)) = vo_v {
        cov.add(&cv.scaled(k.pred_vo_s * k.pred_vo_s));
    }
    (cov, how)
}

/// Position estimator with its recursive uncertainty.
///
/// Through a gap (pairs without an estimate) the position is predicted from the keyframe's
/// estimate over the time since it, and its covariance grows from the keyframe's by the
/// prediction's; when a later frame is measured against the keyframe, the gap is bridged: the
/// prediction is dropped and the estimate is the keyframe's plus the measured displacement.
#[derive(Clone, Debug)]
pub struct Estimator {
    cfg: EstimatorConfig,
    pos_ne_m: Vector2<f64>,
    unc: PositionUncertainty,
    reset_counter: u32,
    last_step: Option<ModelStep>,
    keyframe: Option<Keyframe>,
    /// The estimate predicted at a frame that failed and yet starts the next pair.
    chain: Option<Keyframe>,
    /// The last velocity VO measured (north/east m/s) and its covariance.
    velocity: Option<(Vector2<f64>, Cov2)>,
    prediction: Option<GapPrediction>,
}

impl Estimator {
    pub fn new(cfg: EstimatorConfig) -> Self {
        let s = &cfg.uncertainty.sigmas;
        let unc = PositionUncertainty::new(
            cfg.uncertainty.epochs,
            Cov2::from_sigmas(s.u_x0_m, s.u_y0_m),
        );
        Self {
            cfg,
            pos_ne_m: Vector2::zeros(),
            unc,
            reset_counter: 0,
            last_step: None,
            keyframe: None,
            chain: None,
            velocity: None,
            prediction: None,
        }
    }

    /// Starts at `pos_ne_m` (e.g. the last known fix) with the initial uncertainty.
    pub fn new_at(cfg: EstimatorConfig, pos_ne_m: Vector2<f64>) -> Self {
        let mut e = Self::new(cfg);
        e.pos_ne_m = pos_ne_m;
        e
    }

    pub fn config(&self) -> &EstimatorConfig {
        &self.cfg
    }
    pub fn position_ne_m(&self) -> Vector2<f64> {
        self.pos_ne_m
    }
    pub fn covariance(&self) -> Cov2 {
        self.unc.cov()
    }
    /// Segments restarted since the estimator was made ([`Self::reset`]).
    pub fn reset_counter(&self) -> u32 {
        self.reset_counter
    }
    /// The last successful model evaluation (per-source contributions for sensitivity analysis).
    pub fn last_model_step(&self) -> Option<&ModelStep> {
        self.last_step.as_ref()
    }

    /// Re-initialises at `pos_ne_m` with the initial uncertainty; increments the reset counter.
    pub fn reset(&mut self, pos_ne_m: Vector2<f64>) {
        let s = &self.cfg.uncertainty.sigmas;
        self.pos_ne_m = pos_ne_m;
        self.unc = PositionUncertainty::new(
            self.cfg.uncertainty.epochs,
            Cov2::from_sigmas(s.u_x0_m, s.u_y0_m),
        );
        self.reset_counter += 1;
        self.keyframe = None;
        self.chain = None;
        self.velocity = None;
    }

    /// Frame `f` gave no estimate and yet starts the next pair (the front end measures the
    /// next frame against it): the estimate predicted to it is kept for that pair.
    pub fn hold(&mut self, f: &FrameSample) {
        self.chain = Some(Keyframe::at(f, self.pos_ne_m, &self.unc));
    }

    /// How the position was predicted at the last step without an estimate.
    pub fn gap_prediction(&self) -> Option<GapPrediction> {
        self.prediction
    }

    /// Frame `f` starts a new chain (the first frame, or the first after an interruption) and
    /// becomes the keyframe the next pair is measured from: the estimate is predicted to its
    /// time from the old keyframe, if any, and kept there.
    pub fn rebase(&mut self, f: &FrameSample, link_velocity_ne_m_s: Option<Vector2<f64>>) {
        self.coast(f.t_us, link_velocity_ne_m_s);
        self.keyframe = Some(Keyframe::at(f, self.pos_ne_m, &self.unc));
    }

    /// The velocity the gap model predicts with: the autopilot's where given, else VO's last
    /// (zero without either), north/east m/s. A prior for tracking.
    pub fn predicted_velocity(&self, link_velocity_ne_m_s: Option<Vector2<f64>>) -> Vector2<f64> {
        link_velocity_ne_m_s
            .or(self.velocity.map(|(v, _)| v))
            .unwrap_or_else(Vector2::zeros)
    }

    /// The displacement from the keyframe to `t_us` that the gap model predicts (the
    /// autopilot's velocity or VO's last one times the time; zero without either), north/east m.
    /// A prior for tracking.
    pub fn predicted_since_keyframe(
        &self,
        t_us: u64,
        link_velocity_ne_m_s: Option<Vector2<f64>>,
    ) -> Vector2<f64> {
        let Some(k) = self.keyframe.as_ref() else {
            return Vector2::zeros();
        };
        let dt = t_us.saturating_sub(k.pred_t_us) as f64 * 1e-6;
        k.pred_ne_m + self.predicted_velocity(link_velocity_ne_m_s) * dt
    }

    /// The position and covariance at `t_us` predicted from the keyframe (no-op without one):
    /// the velocity integrated since the last prediction, and its error with it, interval by
    /// interval (each velocity's error taken as constant through its interval: σ grows
    /// linearly, not as a random walk). A source that turns up in the middle of a gap (the
    /// autopilot's velocity after a dropout) predicts from then on; it does not shrink the σ of
    /// what was predicted before it.
    fn coast(&mut self, t_us: u64, link_v: Option<Vector2<f64>>) {
        let vo_v = self.velocity;
        let Some(k) = self.keyframe.as_mut() else {
            return;
        };
        let (cov, how) = predict(k, &self.cfg.uncertainty, vo_v, t_us, link_v);
        self.pos_ne_m = k.pos_ne_m + k.pred_ne_m;
        self.unc = k.unc.clone();
        self.unc.add_unobserved(&cov);
        self.prediction = Some(how);
    }

    /// The position and covariance at `t_us` if no frame is measured until then (the gap
    /// model's prediction from the keyframe, as a failed pair would state it), without
    /// changing the state: what a frame the estimator is not given (the sensors stale) states.
    pub fn predicted_at(
        &self,
        t_us: u64,
        link_velocity_ne_m_s: Option<Vector2<f64>>,
    ) -> (Vector2<f64>, Cov2) {
        let Some(mut k) = self.keyframe.clone() else {
            return (self.pos_ne_m, self.unc.cov());
        };
        let (cov, _) = predict(
            &mut k,
            &self.cfg.uncertainty,
            self.velocity,
            t_us,
            link_velocity_ne_m_s,
        );
        let mut unc = k.unc;
        unc.add_unobserved(&cov);
        (k.pos_ne_m + k.pred_ne_m, unc.cov())
    }

    /// Evaluates the configured model for one frame pair without changing the state.
    ///
    /// # Errors
    /// The reason no displacement can be computed.
    pub fn evaluate(
        &self,
        prev: &FrameInput,
        cur: &FrameInput,
        obs: &PairObservation,
    ) -> Result<ModelStep, NoEstimate> {
        let c = &self.cfg;
        let input = ModelInput {
            obs,
            prev,
            cur,
            intrinsics: &c.intrinsics,
            mount: &c.mount,
            uncertainty: &c.uncertainty,
        };
        let step = match c.model {
            ModelKind::Nadir => nadir::step(&input),
            ModelKind::Attitude => attitude::step(&input),
        }?;
        // absurd inputs that passed every range check can still overflow: state nothing
        let d = step.displacement_ne_m;
        if !(d.x.is_finite() && d.y.is_finite() && step.terms.displacement_cov().is_finite()) {
            return Err(NoEstimate::NotFinite);
        }
        Ok(step)
    }

    /// One step; the estimate is stamped with the later frame's capture time.
    pub fn step(&mut self, input: &StepInput<'_>) -> StepOutput {
        let result = input.observation.and_then(|obs| {
            self.evaluate(&input.prev.sensors, &input.cur.sensors, obs)
                .map(|s| (s, obs.inliers()))
        });
        match result {
            Ok((ms, inliers)) => {
                let dt_s = input.cur.t_us.saturating_sub(input.prev.t_us) as f64 * 1e-6;
                // measured from the keyframe: a gap since it is bridged, its prediction dropped
                // measured from a frame that failed: from the estimate predicted there
                let mut bridged = 0;
                let from_key = self
                    .keyframe
                    .as_ref()
                    .filter(|k| k.frame_id == input.prev.frame_id);
                let from_chain = self
                    .chain
                    .as_ref()
                    .filter(|k| k.frame_id == input.prev.frame_id);
                if let Some(k) = from_key.or(from_chain) {
                    if from_key.is_some() {
                        bridged = k.failed;
                    }
                    self.pos_ne_m = k.pos_ne_m;
                    self.unc = k.unc.clone();
                }
                self.pos_ne_m += ms.displacement_ne_m;
                self.unc
                    .propagate(input.prev.frame_id, input.cur.frame_id, &ms.terms);
                let out = StepOutput {
                    t_us: input.cur.t_us,
                    pos_ne_m: self.pos_ne_m,
                    cov: self.unc.cov(),
                    displacement_ne_m: ms.displacement_ne_m,
                    displacement_cov: ms.terms.displacement_cov(),
                    status: StepStatus::Updated,
                    inliers,
                    reset_counter: self.reset_counter,
                    bridged,
                    bridge_s: if bridged > 0 { dt_s } else { 0.0 },
                };
                if dt_s > 0.0 {
                    self.velocity = Some((
                        ms.displacement_ne_m / dt_s,
                        ms.terms.displacement_cov().scaled(1.0 / (dt_s * dt_s)),
                    ));
                }
                self.keyframe = Some(Keyframe::at(&input.cur, self.pos_ne_m, &self.unc));
                self.prediction = None;
                self.chain = None;
                self.last_step = Some(ms);
                out
            }
            Err(reason) => {
                if self.keyframe.is_none() {
                    self.rebase(&input.prev, input.link_velocity_ne_m_s);
                }
                self.coast(input.cur.t_us, input.link_velocity_ne_m_s);
                if let Some(k) = self.keyframe.as_mut() {
                    k.failed = k.failed.saturating_add(1);
                }
                StepOutput {
                    t_us: input.cur.t_us,
                    pos_ne_m: self.pos_ne_m,
                    cov: self.unc.cov(),
                    displacement_ne_m: Vector2::zeros(),
                    displacement_cov: Cov2::zero(),
                    status: StepStatus::NoEstimate(reason),
                    inliers: input.observation.map(|o| o.inliers()).unwrap_or(0),
                    reset_counter: self.reset_counter,
                    bridged: 0,
                    bridge_s: 0.0,
                }
            }
        }
    }
}
