//! Trajectory alignment for evaluation (Umeyama's least-squares similarity in 2-D, as ov_eval
//! and evo do): the estimate is expressed in its own start frame, the truth in the dataset's.

use super::metrics::{error_stats, ErrorStats};
use nalgebra::{Matrix2, Vector2};

/// A 2-D similarity p ↦ s·R·p + t.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity2 {
    pub r: Matrix2<f64>,
    pub t: Vector2<f64>,
    pub scale: f64,
}

impl Similarity2 {
    pub fn apply(&self, p: &Vector2<f64>) -> Vector2<f64> {
        self.r * p * self.scale + self.t
    }
}

/// Umeyama alignment of `est` onto `gt`: rotation, translation and, with `with_scale`, scale
/// (SE(2) or Sim(2)).
pub fn umeyama_2d(est: &[Vector2<f64>], gt: &[Vector2<f64>], with_scale: bool) -> Similarity2 {
    let n = est.len().min(gt.len()).max(1) as f64;
    let me = est.iter().sum::<Vector2<f64>>() / n;
    let mg = gt.iter().sum::<Vector2<f64>>() / n;
    let mut cov = Matrix2::zeros();
    let mut var_e = 0.0;
    for (e, g) in est.iter().zip(gt) {
        cov += (g - mg) * (e - me).transpose();
        var_e += (e - me).norm_squared();
    }
    cov /= n;
    var_e /= n;
    let svd = cov.svd(true, true);
    let (u, vt) = (
        svd.u.unwrap_or_else(Matrix2::identity),
        svd.v_t.unwrap_or_else(Matrix2::identity),
    );
    let mut d = Matrix2::identity();
    if (u * vt).determinant() < 0.0 {
        d[(1, 1)] = -1.0;
    }
    let r = u * d * vt;
    let scale = if with_scale && var_e > 1e-15 {
        (svd.singular_values[0] * d[(0, 0)] + svd.singular_values[1] * d[(1, 1)]) / var_e
    } else {
        1.0
    };
    Similarity2 {
        r,
        t: mg - r * me * scale,
        scale,
    }
}

/// `est` aligned onto `gt` ([`umeyama_2d`]) and the scale used.
pub fn align_2d(
    est: &[Vector2<f64>],
    gt: &[Vector2<f64>],
    with_scale: bool,
) -> (Vec<Vector2<f64>>, f64) {
    let s = umeyama_2d(est, gt, with_scale);
    (est.iter().map(|e| s.apply(e)).collect(), s.scale)
}

/// The mirror image x ↦ −x of a trajectory (a dataset's handedness is not always stated).
pub fn mirrored(est: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    est.iter().map(|v| Vector2::new(-v.x, v.y)).collect()
}

/// SE(2) alignment scored by eq 2.18, trying the mirrored axes too.
#[derive(Clone, Debug)]
pub struct Se2Score {
    pub stats: ErrorStats,
    /// The estimate aligned onto the truth.
    pub aligned: Vec<Vector2<f64>>,
    /// The mirrored estimate fitted better.
    pub mirrored: bool,
}

/// RMSE (eq 2.18) after SE(2) alignment onto the ground truth, the mirror image tried too.
pub fn se2_score(est: &[Vector2<f64>], gt: &[Vector2<f64>]) -> Se2Score {
    let m = mirrored(est);
    let (a, _) = align_2d(est, gt, false);
    let (b, _) = align_2d(&m, gt, false);
    let (ea, eb) = (error_stats(&a, gt), error_stats(&b, gt));
    if ea.rmse_m <= eb.rmse_m {
        Se2Score {
            stats: ea,
            aligned: a,
            mirrored: false,
        }
    } else {
        Se2Score {
            stats: eb,
            aligned: b,
            mirrored: true,
        }
    }
}

/// Rotation about the first point that best maps `est` onto `gt` (least squares; the first
/// camera's heading in the ground truth's frame is the one unknown): for measuring coverage
/// with the start anchored, where the stated covariance is zero.
pub fn rotation_about_first(est: &[Vector2<f64>], gt: &[Vector2<f64>]) -> Matrix2<f64> {
    let (e0, g0) = (
        est.first().copied().unwrap_or_default(),
        gt.first().copied().unwrap_or_default(),
    );
    let (mut dot, mut cross) = (0.0, 0.0);
    for (e, g) in est.iter().zip(gt) {
        let (a, b) = (e - e0, g - g0);
        dot += a.dot(&b);
        cross += a.x * b.y - a.y * b.x;
    }
    let th = cross.atan2(dot);
    let (sn, cs) = th.sin_cos();
    Matrix2::new(cs, -sn, sn, cs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_recovers_a_similarity() {
        let gt: Vec<Vector2<f64>> = (0..20)
            .map(|i| Vector2::new(f64::from(i) * 0.1, (f64::from(i) * 0.3).sin()))
            .collect();
        let (c, s) = (0.7f64.cos(), 0.7f64.sin());
        let est: Vec<Vector2<f64>> = gt
            .iter()
            .map(|g| Matrix2::new(c, -s, s, c) * g * 2.5 + Vector2::new(3.0, -1.0))
            .collect();
        let (al, scale) = align_2d(&est, &gt, true);
        assert!((scale - 0.4).abs() < 1e-9, "{scale}");
        assert!(error_stats(&al, &gt).rmse_m < 1e-9);
        let (al, _) = align_2d(&est, &gt, false);
        assert!(
            error_stats(&al, &gt).rmse_m > 0.1,
            "SE(2) cannot undo a scale"
        );
        let m = se2_score(&mirrored(&gt), &gt);
        assert!(m.mirrored && m.stats.rmse_m < 1e-9);
    }
}
