//! The position covariance and its one owner.
//!
//! [`Cov2`] is a 2×2 north/east covariance that can only grow by adding outer products
//! `g·gᵀ·σ²` or other `Cov2`s, so it is symmetric and positive semi-definite by construction
//! (checked in debug builds). [`PositionUncertainty`] owns the estimator's covariance and is the
//! only place where it changes.

use nalgebra::{Matrix2, SMatrix, Vector2};

/// North/east covariance, m².
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cov2 {
    m: Matrix2<f64>,
}

impl Default for Cov2 {
    fn default() -> Self {
        Self::zero()
    }
}

/// The larger eigenvalue of the symmetric 2×2 matrix [[a, b], [b, d]].
pub fn major_var(a: f64, d: f64, b: f64) -> f64 {
    0.5 * (a + d) + (0.5 * (a - d)).hypot(b)
}

impl Cov2 {
    pub fn zero() -> Self {
        Self {
            m: Matrix2::zeros(),
        }
    }
    /// Diagonal covariance from standard deviations (m).
    pub fn from_sigmas(sigma_n_m: f64, sigma_e_m: f64) -> Self {
        Self {
            m: Matrix2::new(sigma_n_m * sigma_n_m, 0.0, 0.0, sigma_e_m * sigma_e_m),
        }
    }
    /// Adds `g·gᵀ·var` (one uncertainty source with sensitivity `g` and variance `var`).
    pub fn add_outer(&mut self, g: &Vector2<f64>, var: f64) {
        debug_assert!(var >= 0.0, "negative variance {var}");
        let v = var.max(0.0);
        self.m += g * g.transpose() * v;
        self.check();
    }
    /// Adds `J·diag(vars)·Jᵀ`.
    pub fn add_jdj<const K: usize>(&mut self, j: &SMatrix<f64, 2, K>, vars: &[f64; K]) {
        for (k, var) in vars.iter().enumerate() {
            self.add_outer(&j.column(k).into_owned(), *var);
        }
    }
    /// Adds `J·S·Jᵀ` for a symmetric PSD 2×2 `S` (given as a `Cov2`).
    pub fn add_jsj(&mut self, j: &Matrix2<f64>, s: &Cov2) {
        let add = j * s.m * j.transpose();
        self.m += (add + add.transpose()) * 0.5;
        self.check();
    }
    pub fn add(&mut self, o: &Cov2) {
        self.m += o.m;
        self.check();
    }
    /// Multiplies by a non-negative factor.
    pub fn scaled(&self, f: f64) -> Cov2 {
        Cov2 {
            m: self.m * f.max(0.0),
        }
    }
    /// A covariance from a sample second-moment matrix (caller guarantees it is a sum of outer
    /// products); symmetrised and clipped to PSD.
    pub fn from_sample(m: Matrix2<f64>) -> Cov2 {
        let s = (m + m.transpose()) * 0.5;
        let mut c = Cov2 { m: s };
        c.clip_psd();
        c
    }
    pub fn matrix(&self) -> Matrix2<f64> {
        self.m
    }
    pub fn var_n_m2(&self) -> f64 {
        self.m[(0, 0)]
    }
    pub fn var_e_m2(&self) -> f64 {
        self.m[(1, 1)]
    }
    pub fn sigma_n_m(&self) -> f64 {
        self.m[(0, 0)].max(0.0).sqrt()
    }
    pub fn sigma_e_m(&self) -> f64 {
        self.m[(1, 1)].max(0.0).sqrt()
    }
    pub fn cov_ne_m2(&self) -> f64 {
        self.m[(0, 1)]
    }
    /// The variance along the ellipse's major axis (the larger eigenvalue), m²: the smallest
    /// one variance that, applied to north and east alike, covers every direction.
    pub fn major_var_m2(&self) -> f64 {
        major_var(self.m[(0, 0)], self.m[(1, 1)], self.m[(0, 1)])
    }
    /// (var_n, var_e, cov_ne).
    pub fn triple(&self) -> [f64; 3] {
        [self.m[(0, 0)], self.m[(1, 1)], self.m[(0, 1)]]
    }
    /// Clips to PSD: negative variances to 0, |cov| to σn·σe. Not-finite entries stay as
    /// they are (they are rejected where a covariance leaves the estimator, never clamped).
    fn clip_psd(&mut self) {
        let a = self.m[(0, 0)].max(0.0);
        let d = self.m[(1, 1)].max(0.0);
        let lim = (a * d).sqrt();
        let b = self.m[(0, 1)];
        let b = if lim.is_finite() && b.is_finite() {
            b.clamp(-lim, lim)
        } else {
            b
        };
        self.m = Matrix2::new(a, b, b, d);
    }

    /// Every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.m.iter().all(|v| v.is_finite())
    }
    fn check(&self) {
        if !self.is_finite() {
            return; // rejected where it leaves the estimator
        }
        debug_assert!(
            (self.m[(0, 1)] - self.m[(1, 0)]).abs() <= 1e-9 * (1.0 + self.m.abs().max()),
            "covariance not symmetric: {:?}",
            self.m
        );
        debug_assert!(
            self.m[(0, 0)] >= -1e-12
                && self.m[(1, 1)] >= -1e-12
                && self.m.determinant() >= -1e-9 * (1.0 + self.m.abs().max().powi(2)),
            "covariance not PSD: {:?}",
            self.m
        );
    }
}

/// Number of per-frame common sources tracked across epochs: yaw, pitch, roll, depth.
pub const FRAME_SOURCES: usize = 4;
/// Number of constant calibration sources: focal length c, principal point ε_o, η_o.
pub const CALIB_SOURCES: usize = 3;

/// How the uncertainty of successive epochs is combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EpochCorrelation {
    /// Exact linear propagation: a frame's attitude and depth errors enter the displacement into
    /// that frame (−) and out of it (+), so they are carried as a sensitivity and partly cancel;
    /// calibration errors (c, ε_o, η_o) are the same in every epoch, so their sensitivities add
    /// linearly, not in quadrature.
    Tracked,
    /// The thesis's eq 2.4/2.16 recursion: every source of every step independent of all others.
    Independent,
}

/// What one displacement step contributes, as sensitivities (m per unit of source).
#[derive(Clone, Copy, Debug, Default)]
pub struct StepTerms {
    /// Sources independent of everything else (pixel noise, …), already combined.
    pub independent: Cov2,
    /// Sensitivities to the earlier frame's yaw, pitch, roll (rad) and depth (m).
    pub prev_frame: SMatrix<f64, 2, FRAME_SOURCES>,
    /// Sensitivities to the later frame's yaw, pitch, roll and depth.
    pub cur_frame: SMatrix<f64, 2, FRAME_SOURCES>,
    /// Variances of the earlier frame's sources (rad², m²).
    pub prev_vars: [f64; FRAME_SOURCES],
    /// Variances of the later frame's sources: the same as the earlier one's unless one of
    /// them was held or interpolated ([`super::model::FrameInput::held_var`]).
    pub cur_vars: [f64; FRAME_SOURCES],
    /// Sensitivities to c (px), ε_o (px), η_o (px).
    pub calib: SMatrix<f64, 2, CALIB_SOURCES>,
    /// Variances of the calibration sources (px²).
    pub calib_vars: [f64; CALIB_SOURCES],
}

impl StepTerms {
    /// The step's own covariance, every source independent (the displacement's covariance).
    pub fn displacement_cov(&self) -> Cov2 {
        let mut c = self.independent;
        c.add_jdj(&self.prev_frame, &self.prev_vars);
        c.add_jdj(&self.cur_frame, &self.cur_vars);
        c.add_jdj(&self.calib, &self.calib_vars);
        c
    }
}

/// The owner of the position covariance.
///
/// Σ_P = Σ_settled + A·Σ_calib·Aᵀ + B·Σ_frame·Bᵀ, where A is the accumulated sensitivity of the
/// position to the calibration, and B the sensitivity to the latest frame's attitude and depth
/// (not yet settled, because the next displacement out of that frame depends on them too).
#[derive(Clone, Debug)]
pub struct PositionUncertainty {
    mode: EpochCorrelation,
    settled: Cov2,
    calib_sens: SMatrix<f64, 2, CALIB_SOURCES>,
    calib_vars: [f64; CALIB_SOURCES],
    last_sens: SMatrix<f64, 2, FRAME_SOURCES>,
    last_vars: [f64; FRAME_SOURCES],
    last_frame: Option<u64>,
}

impl PositionUncertainty {
    /// Starts from the initial position covariance (u_x0, u_y0).
    pub fn new(mode: EpochCorrelation, initial: Cov2) -> Self {
        Self {
            mode,
            settled: initial,
            calib_sens: SMatrix::zeros(),
            calib_vars: [0.0; CALIB_SOURCES],
            last_sens: SMatrix::zeros(),
            last_vars: [0.0; FRAME_SOURCES],
            last_frame: None,
        }
    }

    pub fn mode(&self) -> EpochCorrelation {
        self.mode
    }

    /// The current position covariance.
    pub fn cov(&self) -> Cov2 {
        let mut c = self.settled;
        c.add_jdj(&self.calib_sens, &self.calib_vars);
        c.add_jdj(&self.last_sens, &self.last_vars);
        c
    }

    /// Adds one displacement from frame `prev_frame_id` to frame `cur_frame_id`.
    pub fn propagate(&mut self, prev_frame_id: u64, cur_frame_id: u64, t: &StepTerms) {
        match self.mode {
            EpochCorrelation::Independent => {
                self.settled.add(&t.displacement_cov());
            }
            EpochCorrelation::Tracked => {
                if self.last_frame == Some(prev_frame_id) {
                    let b = self.last_sens + t.prev_frame;
                    // the shared frame: its variances as this step states them (the same
                    // frame, the same values as when it was the later one)
                    self.settled.add_jdj(&b, &t.prev_vars);
                } else {
                    self.settle_last();
                    self.settled.add_jdj(&t.prev_frame, &t.prev_vars);
                }
                self.last_sens = t.cur_frame;
                self.last_vars = t.cur_vars;
                self.last_frame = Some(cur_frame_id);
                self.calib_sens += t.calib;
                self.calib_vars = t.calib_vars;
                self.settled.add(&t.independent);
            }
        }
    }

    /// Unobserved motion (e.g. while tracking is lost) adds an independent covariance and breaks
    /// the frame chain.
    pub fn add_unobserved(&mut self, c: &Cov2) {
        self.settle_last();
        self.settled.add(c);
    }

    fn settle_last(&mut self) {
        let b = self.last_sens;
        self.settled.add_jdj(&b, &self.last_vars);
        self.last_sens = SMatrix::zeros();
        self.last_frame = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outer_products_stay_psd_and_symmetric() {
        let mut c = Cov2::from_sigmas(0.1, 0.2);
        c.add_outer(&Vector2::new(1.0, -2.0), 0.5);
        let m = c.matrix();
        assert_eq!(m[(0, 1)], m[(1, 0)]);
        assert!(m.determinant() > 0.0);
        assert!((c.cov_ne_m2() + 1.0).abs() < 1e-12);
    }

    /// A unit frame error that enters a step with +g from its earlier frame and −g from its
    /// later one.
    fn telescoping_terms() -> StepTerms {
        let g = SMatrix::<f64, 2, 4>::from_column_slice(&[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        StepTerms {
            prev_frame: g,
            cur_frame: -g,
            prev_vars: [1.0, 0.0, 0.0, 0.0],
            cur_vars: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        }
    }

    #[test]
    fn tracked_frame_errors_telescope() {
        // A frame error that enters one step with +g and the next with -g cancels exactly.
        let t = telescoping_terms();
        let mut tracked = PositionUncertainty::new(EpochCorrelation::Tracked, Cov2::zero());
        let mut indep = PositionUncertainty::new(EpochCorrelation::Independent, Cov2::zero());
        for i in 0..10 {
            tracked.propagate(i, i + 1, &t);
            indep.propagate(i, i + 1, &t);
        }
        // tracked: only the first and last frame remain -> variance 2; independent: 20
        assert!((tracked.cov().var_n_m2() - 2.0).abs() < 1e-12);
        assert!((indep.cov().var_n_m2() - 20.0).abs() < 1e-12);
    }

    #[test]
    fn calibration_errors_add_linearly() {
        let a = SMatrix::<f64, 2, 3>::from_column_slice(&[0.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        let t = StepTerms {
            calib: a,
            calib_vars: [1.0, 0.0, 0.0],
            ..Default::default()
        };
        let mut u = PositionUncertainty::new(EpochCorrelation::Tracked, Cov2::zero());
        for i in 0..5 {
            u.propagate(i, i + 1, &t);
        }
        assert!((u.cov().var_e_m2() - 25.0).abs() < 1e-12);
    }

    #[test]
    fn broken_chain_settles_without_cancelling() {
        let t = telescoping_terms();
        let mut u = PositionUncertainty::new(EpochCorrelation::Tracked, Cov2::zero());
        u.propagate(0, 1, &t);
        u.propagate(5, 6, &t); // frame 1 is not frame 5: nothing cancels
        assert!((u.cov().var_n_m2() - 4.0).abs() < 1e-12);
    }
}
