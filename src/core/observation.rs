//! What the front end hands to the models for one frame pair: plain data, no OpenCV types.

/// One inlier correspondence, in undistorted pixel coordinates (origin top-left, px).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct KeypointPair {
    /// (ε, η) in the earlier frame i−1, px.
    pub prev_px: [f64; 2],
    /// (ε, η) in the later frame i, px.
    pub cur_px: [f64; 2],
}

/// Why a frame pair gives no estimate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NoEstimate {
    /// An image is smaller than the front end can work with.
    TooSmall,
    /// Mean intensity too low.
    Dark,
    /// Mean intensity too high.
    Saturated,
    /// Almost no intensity variation.
    Featureless,
    /// The images differ in size.
    SizeMismatch,
    TooFewFeatures,
    TooFewMatches,
    TooFewInliers,
    /// RANSAC gave no homography, or one that is not a plausible ground-plane motion.
    DegenerateHomography,
    /// A keypoint ray does not reach the ground (attitude beyond the horizon).
    RayMissesGround,
    /// Altitude or attitude missing, not finite, or outside its physical range.
    InvalidSensorInput,
    /// The model's displacement or covariance came out not finite or absurd (inputs at the
    /// edge of what floating point holds): nothing is stated.
    NotFinite,
    /// The measured step is longer than the vehicle can move between the frames (its
    /// configured maximum speed, `uncertainty.max_speed_m_s`): a fit to a few wrong
    /// correspondences, not motion.
    ImplausibleMotion,
}

impl NoEstimate {
    pub fn as_str(&self) -> &'static str {
        match self {
            NoEstimate::TooSmall => "too_small",
            NoEstimate::Dark => "dark",
            NoEstimate::Saturated => "saturated",
            NoEstimate::Featureless => "featureless",
            NoEstimate::SizeMismatch => "size_mismatch",
            NoEstimate::TooFewFeatures => "too_few_features",
            NoEstimate::TooFewMatches => "too_few_matches",
            NoEstimate::TooFewInliers => "too_few_inliers",
            NoEstimate::DegenerateHomography => "degenerate_homography",
            NoEstimate::RayMissesGround => "ray_misses_ground",
            NoEstimate::InvalidSensorInput => "invalid_sensor_input",
            NoEstimate::NotFinite => "not_finite",
            NoEstimate::ImplausibleMotion => "implausible_motion",
        }
    }
}

impl NoEstimate {
    /// Every reason, in code order.
    pub const ALL: [NoEstimate; 13] = [
        NoEstimate::TooSmall,
        NoEstimate::Dark,
        NoEstimate::Saturated,
        NoEstimate::Featureless,
        NoEstimate::SizeMismatch,
        NoEstimate::TooFewFeatures,
        NoEstimate::TooFewMatches,
        NoEstimate::TooFewInliers,
        NoEstimate::DegenerateHomography,
        NoEstimate::RayMissesGround,
        NoEstimate::InvalidSensorInput,
        NoEstimate::NotFinite,
        NoEstimate::ImplausibleMotion,
    ];

    /// A small nonzero code for the health payload (0 is "no reason").
    pub fn code(self) -> u32 {
        Self::ALL
            .iter()
            .position(|r| *r == self)
            .map_or(0, |i| i as u32 + 1)
    }

    /// The reason of a code; `None` for 0 or an unknown code.
    pub fn from_code(c: u32) -> Option<Self> {
        c.checked_sub(1)
            .and_then(|i| Self::ALL.get(i as usize))
            .copied()
    }

    /// What it means for an operator, short enough for a STATUSTEXT.
    pub fn explain(self) -> &'static str {
        match self {
            NoEstimate::TooSmall => "image too small",
            NoEstimate::Dark => "image too dark",
            NoEstimate::Saturated => "image saturated",
            NoEstimate::Featureless => "no texture",
            NoEstimate::SizeMismatch => "frame size changed",
            NoEstimate::TooFewFeatures => "too few features",
            NoEstimate::TooFewMatches => "too few matches",
            NoEstimate::TooFewInliers => "too few inliers",
            NoEstimate::DegenerateHomography => "no ground motion fit",
            NoEstimate::RayMissesGround => "camera above horizon",
            NoEstimate::InvalidSensorInput => "bad attitude/range",
            NoEstimate::NotFinite => "estimate not finite",
            NoEstimate::ImplausibleMotion => "step beyond max speed",
        }
    }
}

impl std::fmt::Display for NoEstimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Statistics of one frame pair (Type A evidence) and its inlier set.
///
/// `pairs` is caller-owned and reused: cleared and refilled within its capacity each pair.
#[derive(Debug, Default)]
pub struct PairObservation {
    pub pairs: Vec<KeypointPair>,
    /// Features detected in the earlier frame.
    pub features_prev: usize,
    /// Tentative correspondences (matches or tracks) before RANSAC.
    pub matches: usize,
    /// Mean pixel disparity Δp̄ = mean(cur − prev) over inliers, (u, v) px.
    pub mean_disparity_px: [f64; 2],
    /// Sample covariance of the individual disparities, px² (row-major 2×2). The covariance of
    /// the mean is this divided by the inlier count.
    pub disparity_cov_px2: [[f64; 2]; 2],
    /// Per-axis standard deviation of the homography transfer residuals, px
    /// (residual = cur − H·prev, so it carries the localisation noise of both frames).
    pub residual_sigma_px: [f64; 2],
    /// Homography mapping prev → cur, row-major.
    pub homography: [[f64; 3]; 3],
}

impl Clone for PairObservation {
    fn clone(&self) -> Self {
        let mut c = Self::with_capacity(self.pairs.len());
        c.clone_from(self);
        c
    }

    /// Field by field, `pairs` within its own capacity: no allocation once it holds as many
    /// (a derived `clone_from` would allocate a new `Vec` every time).
    fn clone_from(&mut self, source: &Self) {
        self.pairs.clone_from(&source.pairs);
        self.features_prev = source.features_prev;
        self.matches = source.matches;
        self.mean_disparity_px = source.mean_disparity_px;
        self.disparity_cov_px2 = source.disparity_cov_px2;
        self.residual_sigma_px = source.residual_sigma_px;
        self.homography = source.homography;
    }
}

impl PairObservation {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            pairs: Vec::with_capacity(n),
            ..Default::default()
        }
    }
    pub fn inliers(&self) -> usize {
        self.pairs.len()
    }
    /// Recomputes the disparity statistics from `pairs` (no allocation).
    pub fn update_disparity_stats(&mut self) {
        let n = self.pairs.len();
        if n == 0 {
            self.mean_disparity_px = [f64::NAN; 2];
            self.disparity_cov_px2 = [[f64::NAN; 2]; 2];
            return;
        }
        let (mut su, mut sv) = (0.0, 0.0);
        for p in &self.pairs {
            su += p.cur_px[0] - p.prev_px[0];
            sv += p.cur_px[1] - p.prev_px[1];
        }
        let nf = n as f64;
        let (mu, mv) = (su / nf, sv / nf);
        let (mut cuu, mut cvv, mut cuv) = (0.0, 0.0, 0.0);
        for p in &self.pairs {
            let du = p.cur_px[0] - p.prev_px[0] - mu;
            let dv = p.cur_px[1] - p.prev_px[1] - mv;
            cuu += du * du;
            cvv += dv * dv;
            cuv += du * dv;
        }
        let dof = (nf - 1.0).max(1.0);
        self.mean_disparity_px = [mu, mv];
        self.disparity_cov_px2 = [[cuu / dof, cuv / dof], [cuv / dof, cvv / dof]];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clone_from_copies_every_field_within_the_capacity_it_has() {
        let mut src = PairObservation::with_capacity(8);
        for i in 0..5 {
            let x = f64::from(i);
            src.pairs.push(KeypointPair {
                prev_px: [x, 2.0 * x],
                cur_px: [x + 1.0, 2.0 * x - 1.0],
            });
        }
        src.features_prev = 7;
        src.matches = 6;
        src.residual_sigma_px = [0.1, 0.2];
        src.homography = [[1.0, 0.0, 1.0], [0.0, 1.0, -1.0], [0.0, 0.0, 1.0]];
        src.update_disparity_stats();
        let mut dst = PairObservation::with_capacity(8);
        let before = dst.pairs.as_ptr();
        dst.clone_from(&src);
        assert_eq!(
            dst.pairs.as_ptr(),
            before,
            "the pairs' buffer was reallocated"
        );
        assert_eq!(dst.pairs, src.pairs);
        assert_eq!((dst.features_prev, dst.matches), (7, 6));
        assert_eq!(dst.mean_disparity_px, src.mean_disparity_px);
        assert_eq!(dst.disparity_cov_px2, src.disparity_cov_px2);
        assert_eq!(dst.residual_sigma_px, src.residual_sigma_px);
        assert_eq!(dst.homography, src.homography);
        let c = src.clone();
        assert_eq!(c.pairs, src.pairs);
        assert_eq!(c.homography, src.homography);
    }
}
