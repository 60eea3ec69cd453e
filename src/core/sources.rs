//! Uncertainty sources and the modelling choices that combine them. SI units and radians here;
//! the config file states degrees and converts at load.

use serde::{Deserialize, Serialize};

pub use super::covariance::EpochCorrelation;

/// How the per-keypoint pixel uncertainty becomes the uncertainty of the mean displacement.
///
/// The displacement is the mean over N inlier keypoints of the per-keypoint displacement of
/// eq 2.15. Its sensitivity to a source shared by all keypoints (attitude, altimeter depth,
/// c, ε_o, η_o) is the mean of the per-keypoint sensitivities. For the keypoint coordinates
/// (ε, η) of each keypoint this choice decides:
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PixelAveraging {
    /// Each keypoint's localisation error is independent of the others: the mean's variance is
    /// Σ_j (c_j/N)²·u², about u²·c²/N — the GUM's standard uncertainty of a mean.
    Independent,
    /// All keypoints err together (one shared error): the mean's variance is (Σ_j c_j/N)²·u²,
    /// about the variance of a single keypoint — the literal reading of eq 2.16 for one point.
    Correlated,
}

/// Where u_ε, u_η come from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum PixelSigma {
    /// Measured per frame pair (Type A) from the homography transfer residuals: the residual
    /// cur − H·prev carries both frames' localisation noise, so u = s_residual/√2 per axis,
    /// never below `floor_px`.
    Measured { floor_px: f64 },
    /// Fixed values in px (e.g. Table 2.4 for the detector, or `vouch characterize`).
    Fixed { u_eps_px: f64, u_eta_px: f64 },
}

/// Whether depth is one altimeter value for all keypoints or measured per keypoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthSource {
    /// One altitude for every keypoint: its error is shared (fully correlated).
    Altimeter,
    /// LiDAR / RGB-D depth per keypoint: errors independent between keypoints.
    PerKeypoint,
}

/// Which statistic of the disparities is the Type A uncertainty of the nadir model's Δp̄.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisparityStatistic {
    /// Standard deviation of the mean, s/√N (GUM Type A of a mean).
    StandardError,
    /// Standard deviation of the individual disparities, s (thesis section 2.2.5).
    Spread,
}

/// Standard uncertainties of the inputs (SI, radians).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SourceSigmas {
    pub u_roll_rad: f64,
    pub u_pitch_rad: f64,
    pub u_yaw_rad: f64,
    /// Depth / altitude, m.
    pub u_depth_m: f64,
    /// Focal length, as a fraction of c.
    pub u_focal_rel: f64,
    /// Principal point ε_o, η_o, px.
    pub u_principal_px: f64,
    /// Initial position, m.
    pub u_x0_m: f64,
    pub u_y0_m: f64,
}

impl Default for SourceSigmas {
    /// The thesis's datasheet values (section 2.2.8): u_θ = u_γ = 0.025°, u_φ = 0.15°,
    /// u_d = 0.03 m, u_c = 0.01·c, u_x0 = u_y0 = 0.1 m. The thesis gives no principal-point
    /// value; 1 px is a typical calibration result.
    fn default() -> Self {
        Self {
            u_roll_rad: 0.025f64.to_radians(),
            u_pitch_rad: 0.025f64.to_radians(),
            u_yaw_rad: 0.15f64.to_radians(),
            u_depth_m: 0.03,
            u_focal_rel: 0.01,
            u_principal_px: 1.0,
            u_x0_m: 0.1,
            u_y0_m: 0.1,
        }
    }
}

/// All modelling choices of the uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UncertaintyModel {
    pub sigmas: SourceSigmas,
    pub pixel_sigma: PixelSigma,
    pub pixel_averaging: PixelAveraging,
    pub depth_source: DepthSource,
    pub epochs: EpochCorrelation,
    pub disparity: DisparityStatistic,
    /// Coverage factor k for expanded uncertainties U = k·σ.
    pub coverage_k: f64,
    /// Through a tracking gap without the autopilot's velocity: the σ per axis of the vehicle's
    /// change of velocity from the last one VO measured, m/s (the position is predicted with
    /// that last velocity).
    pub unobserved_speed_sigma_m_s: f64,
    /// Through a tracking gap with the autopilot's velocity (GLOBAL_POSITION_INT): its σ per
    /// axis, m/s (the position is predicted with it).
    pub link_velocity_sigma_m_s: f64,
    /// Through a tracking gap with no velocity known at all (tracking never started): the
    /// vehicle's maximum horizontal speed, taken as the σ per axis, m/s (the position is held).
    /// The forward pipeline refuses a step longer than it allows (`implausible_motion`).
    pub max_speed_m_s: f64,
    /// With the heading integrated from VO (the forward pipeline's `rotation = "vo"`): the σ of
    /// the vehicle's yaw rate while a pair gives no step, rad/s. The heading is held through
    /// the pair and its variance grows by (σ·Δt)², so a turn VO does not see is stated, not
    /// lost silently.
    pub unobserved_yaw_rate_sigma_rad_s: f64,
    /// Factor on the keypoint/disparity uncertainty (1 = as measured or configured); for
    /// what-if analysis.
    pub pixel_scale: f64,
}

impl Default for UncertaintyModel {
    fn default() -> Self {
        Self {
            sigmas: SourceSigmas::default(),
            pixel_sigma: PixelSigma::Measured { floor_px: 0.05 },
            pixel_averaging: PixelAveraging::Independent,
            depth_source: DepthSource::Altimeter,
            epochs: EpochCorrelation::Tracked,
            disparity: DisparityStatistic::StandardError,
            coverage_k: 2.0,
            unobserved_speed_sigma_m_s: 2.0,
            link_velocity_sigma_m_s: 1.0,
            max_speed_m_s: 15.0,
            unobserved_yaw_rate_sigma_rad_s: 30f64.to_radians(),
            pixel_scale: 1.0,
        }
    }
}

/// Table 2.4 of the thesis: Type A keypoint uncertainty u_ε = u_η per detector, px.
/// `None` where the thesis has no value (FAST: n.a.; detectors it did not characterise).
pub fn table_2_4_px(detector: &str) -> Option<f64> {
    match detector {
        "orb" => Some(2.0),
        "harris" => Some(4.0),
        "mef" | "shi_tomasi" | "gftt" => Some(4.0),
        "surf" => Some(3.0),
        "sift" => Some(2.0),
        _ => None,
    }
}

/// Names of the sources, in the order of eq 2.16 (b1…b15), then the nadir model's own.
pub const SOURCE_NAMES: [&str; 15] = [
    "depth_prev",
    "depth_cur",
    "eps_cur",
    "eps_prev",
    "eta_cur",
    "eta_prev",
    "eps_o",
    "eta_o",
    "focal",
    "yaw_cur",
    "pitch_cur",
    "roll_cur",
    "yaw_prev",
    "pitch_prev",
    "roll_prev",
];
