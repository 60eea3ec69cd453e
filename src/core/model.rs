//! Types shared by the measurement models.

use super::covariance::StepTerms;
use super::geometry::Attitude;
use nalgebra::Vector2;
use serde::{Deserialize, Serialize};

/// Per-frame sensor values at the frame's capture time.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameInput {
    pub attitude: Attitude,
    /// Vertical distance from the camera down to the ground plane, m (altimeter / LiDAR).
    pub depth_m: f64,
    /// Variance added to this frame's yaw, pitch, roll (rad²) and depth (m²), in the order of
    /// the frame sources ([`super::covariance::FRAME_SOURCES`]), because a value was held past
    /// its newest sample or interpolated across a gap rather than measured at the frame
    /// ([`crate::tracker::sensors::SensorRings::held_var_at`]); 0 for a value measured at the
    /// frame.
    pub held_var: [f64; 4],
}

/// The deepest depth (height above the ground) a frame may have, m.
pub const MAX_DEPTH_M: f64 = 1.0e5;

impl FrameInput {
    /// Finite sensors inside their physical range: depth in (0, [`MAX_DEPTH_M`]], |roll| ≤ π,
    /// |pitch| ≤ π/2, |yaw| ≤ 2π; held variances finite and not negative.
    pub fn is_valid(&self) -> bool {
        use std::f64::consts::{FRAC_PI_2, PI};
        let a = &self.attitude;
        self.depth_m.is_finite()
            && self.depth_m > 0.0
            && self.depth_m <= MAX_DEPTH_M
            && a.roll_rad.is_finite()
            && a.pitch_rad.is_finite()
            && a.yaw_rad.is_finite()
            && a.roll_rad.abs() <= PI + 1e-9
            && a.pitch_rad.abs() <= FRAC_PI_2 + 1e-9
            && a.yaw_rad.abs() <= 2.0 * PI + 1e-9
            && self.held_var.iter().all(|v| v.is_finite() && *v >= 0.0)
    }
}

/// What a ground model's step reads: the pair the front end measured, the sensors at both
/// frames, and the camera and its uncertainty sources.
#[derive(Clone, Copy, Debug)]
pub struct ModelInput<'a> {
    pub obs: &'a super::observation::PairObservation,
    pub prev: &'a FrameInput,
    pub cur: &'a FrameInput,
    pub intrinsics: &'a super::geometry::Intrinsics,
    pub mount: &'a super::geometry::Mount,
    pub uncertainty: &'a super::sources::UncertaintyModel,
}

impl<'a> ModelInput<'a> {
    /// The pair and both frames' sensors, when the sensors are finite and the depth positive.
    ///
    /// # Errors
    /// [`super::observation::NoEstimate::InvalidSensorInput`].
    pub fn valid(
        &self,
    ) -> Result<
        (
            &'a super::observation::PairObservation,
            &'a FrameInput,
            &'a FrameInput,
        ),
        super::observation::NoEstimate,
    > {
        if self.prev.is_valid() && self.cur.is_valid() {
            Ok((self.obs, self.prev, self.cur))
        } else {
            Err(super::observation::NoEstimate::InvalidSensorInput)
        }
    }
}

/// Which measurement model turns a frame pair into a displacement.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// Section 2.2.1, eq 2.1–2.6: mean disparity scaled by altitude; assumes a nadir camera.
    Nadir,
    /// Section 2.2.7, eq 2.10–2.15: per-keypoint rays with attitude, intersected with the ground.
    Attitude,
}

impl ModelKind {
    pub fn as_str(&self) -> &'static str {
        match self {
            ModelKind::Nadir => "nadir",
            ModelKind::Attitude => "attitude",
        }
    }
}

/// Per-source contributions to the step covariance, (name, [var_n, var_e, cov_ne]), each source
/// taken alone (c_k²·u_k² of eq 2.16 and its cross term). Fixed capacity, no heap.
pub type Contributions = heapless::Vec<(&'static str, [f64; 3]), 16>;

/// The result of one model evaluation.
#[derive(Clone, Debug)]
pub struct ModelStep {
    /// Displacement of the camera from the earlier to the later frame, north/east, m.
    pub displacement_ne_m: Vector2<f64>,
    pub terms: StepTerms,
    pub contributions: Contributions,
    pub keypoints_used: usize,
}
