//! Figures of merit, each defined once: per-axis coverage and NEES of a stated covariance
//! ([`Consistency`], DESIGN.md definitions), RMSE and error statistics, the percentile used by
//! every report, and χ² quantiles (from `statrs`).

use nalgebra::{Matrix2, Vector2};
use statrs::distribution::{ChiSquared, ContinuousCDF};

/// Normalised estimation error squared eᵀΣ⁻¹e of a horizontal error (dn, de) under the stated
/// covariance [[var_n, cov_ne], [cov_ne, var_e]] (χ², 2 dof when honest); `None` when singular
/// or not finite.
pub fn nees_2d(dn: f64, de: f64, var_n: f64, cov_ne: f64, var_e: f64) -> Option<f64> {
    let det = var_n * var_e - cov_ne * cov_ne;
    let v = (var_e * dn * dn - 2.0 * cov_ne * dn * de + var_n * de * de) / det;
    (det > 0.0 && v.is_finite()).then_some(v)
}

/// Whether stated uncertainties are honest, accumulated over errors (DESIGN.md definitions):
/// per-axis coverage — the fraction of (sample, axis) pairs, axes north and east, with
/// |error| ≤ k·σ_axis — and the mean NEES over samples with a non-singular covariance.
#[derive(Clone, Debug, Default)]
pub struct Consistency {
    axes: usize,
    /// Axis samples within 1σ, 2σ, 3σ.
    within: [usize; 3],
    nees_sum: f64,
    nees_n: usize,
}

impl Consistency {
    /// One horizontal error with its stated σ north/east (m) and covariance (m²).
    pub fn add(&mut self, dn: f64, de: f64, sigma_n: f64, sigma_e: f64, cov_ne: f64) {
        for (d, s) in [(dn, sigma_n), (de, sigma_e)] {
            self.axes += 1;
            let r = d.abs() / s.max(1e-12);
            for (k, w) in self.within.iter_mut().enumerate() {
                *w += usize::from(r <= (k + 1) as f64);
            }
        }
        if let Some(v) = nees_2d(dn, de, sigma_n * sigma_n, cov_ne, sigma_e * sigma_e) {
            self.nees_sum += v;
            self.nees_n += 1;
        }
    }

    /// The same from variances (negative ones count as zero).
    pub fn add_var(&mut self, dn: f64, de: f64, var_n: f64, cov_ne: f64, var_e: f64) {
        self.add(dn, de, var_n.max(0.0).sqrt(), var_e.max(0.0).sqrt(), cov_ne);
    }

    /// One error vector with its 2×2 covariance (axes in the vector's order).
    pub fn add_matrix(&mut self, err: &Vector2<f64>, cov: &Matrix2<f64>) {
        self.add_var(err.x, err.y, cov[(0, 0)], cov[(0, 1)], cov[(1, 1)]);
    }

    /// Coverage at k = 1, 2 or 3; NaN before any sample.
    pub fn coverage(&self, k: usize) -> f64 {
        match (self.axes, self.within.get(k.wrapping_sub(1))) {
            (0, _) | (_, None) => f64::NAN,
            (n, Some(w)) => *w as f64 / n as f64,
        }
    }

    /// Mean NEES; NaN when no sample had a non-singular covariance.
    pub fn nees_mean(&self) -> f64 {
        if self.nees_n == 0 {
            f64::NAN
        } else {
            self.nees_sum / self.nees_n as f64
        }
    }

    /// Samples that entered the NEES.
    pub fn nees_count(&self) -> usize {
        self.nees_n
    }
}

/// The percentile `q` (0–1) of sorted values by the nearest rank, `sorted[round((n−1)·q)]`
/// (so the median of an even count is the upper of the middle two); NaN when empty. The one
/// definition every report uses.
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() || !q.is_finite() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Sorts the finite values of `v` (non-finite ones are dropped) for [`percentile`].
pub fn sorted_finite(v: impl IntoIterator<Item = f64>) -> Vec<f64> {
    let mut s: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
    s.sort_by(f64::total_cmp);
    s
}

/// Median of the finite values ([`percentile`] at 0.5); NaN when there are none.
pub fn median(v: impl IntoIterator<Item = f64>) -> f64 {
    percentile(&sorted_finite(v), 0.5)
}

/// Mean of the finite values; NaN when there are none.
pub fn mean(v: impl IntoIterator<Item = f64>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for x in v.into_iter().filter(|x| x.is_finite()) {
        s += x;
        n += 1;
    }
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// Eq 2.18 RMSE and the mean and standard deviation of the per-point error ‖est − gt‖, m.
pub fn error_stats(est: &[Vector2<f64>], gt: &[Vector2<f64>]) -> ErrorStats {
    let errs: Vec<f64> = est.iter().zip(gt).map(|(e, g)| (e - g).norm()).collect();
    let n = errs.len().max(1) as f64;
    let rmse_m = (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let mean_m = errs.iter().sum::<f64>() / n;
    let std_m =
        (errs.iter().map(|e| (e - mean_m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    ErrorStats {
        rmse_m,
        mean_m,
        std_m,
    }
}

/// Position error statistics of a trajectory against its truth.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    pub rmse_m: f64,
    pub mean_m: f64,
    pub std_m: f64,
}

/// The quantile `p` of the χ² distribution with `dof` degrees of freedom; NaN for invalid
/// arguments.
pub fn chi2_quantile(dof: f64, p: f64) -> f64 {
    match ChiSquared::new(dof) {
        Ok(d) if (0.0..=1.0).contains(&p) => d.inverse_cdf(p),
        _ => f64::NAN,
    }
}

/// Central 95 % interval of the mean of `n` independent χ²(`dof`) values (the mean is
/// χ²(n·dof)/n): what a mean NEES over `n` honest samples falls inside 95 % of the time.
pub fn mean_chi2_interval_95(n: usize, dof: f64) -> [f64; 2] {
    let nf = n as f64;
    [
        chi2_quantile(nf * dof, 0.025) / nf,
        chi2_quantile(nf * dof, 0.975) / nf,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi2_quantiles() {
        // χ²(40): 2.5 % = 24.433, 97.5 % = 59.342 (tables)
        assert!((chi2_quantile(40.0, 0.025) - 24.433).abs() < 0.01);
        assert!((chi2_quantile(40.0, 0.975) - 59.342).abs() < 0.01);
        let [lo, hi] = mean_chi2_interval_95(20, 2.0);
        assert!(lo < 2.0 && hi > 2.0);
        assert!(chi2_quantile(-1.0, 0.5).is_nan());
    }

    #[test]
    fn percentile_is_nearest_rank() {
        let s = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&s, 0.5), 3.0);
        assert_eq!(percentile(&s, 0.0), 1.0);
        assert_eq!(percentile(&s, 1.0), 4.0);
        assert!(percentile(&[], 0.5).is_nan());
        assert_eq!(median([3.0, f64::NAN, 1.0, 2.0]), 2.0);
    }

    #[test]
    fn consistency_of_an_honest_error() {
        let mut c = Consistency::default();
        c.add(1.0, 0.0, 1.0, 1.0, 0.0);
        c.add(0.0, 3.0, 1.0, 1.0, 0.0);
        assert_eq!(c.coverage(1), 0.75);
        assert_eq!(c.coverage(3), 1.0);
        assert!((c.nees_mean() - 5.0).abs() < 1e-12);
        assert!(nees_2d(1.0, 1.0, 0.0, 0.0, 1.0).is_none());
    }
}
