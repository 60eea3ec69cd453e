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
}

/// Position estimator with its recursive uncertainty.
#[derive(Clone, Debug)]
pub struct Estimator {
    cfg: EstimatorConfig,
    pos_ne_m: Vector2<f64>,
    unc: PositionUncertainty,
    reset_counter: u32,
    last_step: Option<ModelStep>,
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
                };
                self.last_step = Some(ms);
                out
            }
            Err(reason) => {
                let dt_s = input.cur.t_us.saturating_sub(input.prev.t_us) as f64 * 1e-6;
                let s = self.cfg.uncertainty.unobserved_speed_sigma_m_s * dt_s;
                self.unc.add_unobserved(&Cov2::from_sigmas(s, s));
                StepOutput {
                    t_us: input.cur.t_us,
                    pos_ne_m: self.pos_ne_m,
                    cov: self.unc.cov(),
                    displacement_ne_m: Vector2::zeros(),
                    displacement_cov: Cov2::zero(),
                    status: StepStatus::NoEstimate(reason),
                    inliers: input.observation.map(|o| o.inliers()).unwrap_or(0),
                    reset_counter: self.reset_counter,
                }
            }
        }
    }
}
