//! Trajectory records: one [`Epoch`] per camera frame (truth, estimate, stated covariance,
//! status), written as CSV through serde, and the figures of merit of a whole track
//! ([`TrackSummary`], DESIGN.md definitions). The simulator, replay and the dataset
//! evaluations all produce these; the plots read them.

use super::metrics::{nees_2d, percentile, sorted_finite, Consistency};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One camera epoch: where the vehicle was, where vouch said it was, and how sure it was.
#[derive(Clone, Debug, PartialEq)]
pub struct Epoch {
    /// Capture time, µs (or the frame index × 10⁶ for datasets without times).
    pub t_us: u64,
    pub truth_ned_m: [f64; 3],
    pub est_ned_m: [f64; 3],
    pub sigma_n_m: f64,
    pub sigma_e_m: f64,
    pub cov_ne_m2: f64,
    pub inliers: usize,
    /// "ok", "start", "stale_sensor" or a no-estimate reason.
    pub status: &'static str,
    /// Wall-clock time of the front end and estimator for this frame, ms (not in the CSV).
    pub ms: f64,
}

impl Epoch {
    /// Horizontal error (north, east) of the estimate, m.
    pub fn error_ne_m(&self) -> (f64, f64) {
        (
            self.est_ned_m[0] - self.truth_ned_m[0],
            self.est_ned_m[1] - self.truth_ned_m[1],
        )
    }

    /// Normalised estimation error squared of the horizontal position, eᵀΣ⁻¹e (χ², 2 dof when
    /// the stated covariance is honest); `None` for a singular covariance.
    pub fn nees(&self) -> Option<f64> {
        let (dn, de) = self.error_ne_m();
        nees_2d(
            dn,
            de,
            self.sigma_n_m.powi(2),
            self.cov_ne_m2,
            self.sigma_e_m.powi(2),
        )
    }
}

/// One CSV row (the columns of `trajectory.csv`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct EpochRow {
    pub t_us: u64,
    pub truth_n_m: f64,
    pub truth_e_m: f64,
    pub truth_d_m: f64,
    pub est_n_m: f64,
    pub est_e_m: f64,
    pub est_d_m: f64,
    pub sigma_n_m: f64,
    pub sigma_e_m: f64,
    pub cov_ne_m2: f64,
    pub inliers: usize,
    pub status: String,
}

impl From<&Epoch> for EpochRow {
    fn from(e: &Epoch) -> Self {
        Self {
            t_us: e.t_us,
            truth_n_m: e.truth_ned_m[0],
            truth_e_m: e.truth_ned_m[1],
            truth_d_m: e.truth_ned_m[2],
            est_n_m: e.est_ned_m[0],
            est_e_m: e.est_ned_m[1],
            est_d_m: e.est_ned_m[2],
            sigma_n_m: e.sigma_n_m,
            sigma_e_m: e.sigma_e_m,
            cov_ne_m2: e.cov_ne_m2,
            inliers: e.inliers,
            status: e.status.to_string(),
        }
    }
}

/// Serialises `rows` as CSV with a header (deterministic: the same rows give the same bytes).
///
/// # Errors
/// A row serde cannot write as CSV.
pub fn to_csv<T: Serialize>(rows: impl IntoIterator<Item = T>) -> Result<String, csv::Error> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows {
        w.serialize(r)?;
    }
    let bytes = w.into_inner().map_err(|e| e.into_error())?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

/// The trajectory as CSV (`t_us,truth_n_m,…,inliers,status`).
///
/// # Errors
/// As [`to_csv`].
pub fn trajectory_csv(epochs: &[Epoch]) -> Result<String, csv::Error> {
    to_csv(epochs.iter().map(EpochRow::from))
}

/// A record that could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Csv {
        path: std::path::PathBuf,
        source: csv::Error,
    },
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}

/// Writes [`trajectory_csv`] to `path`.
///
/// # Errors
/// Serialisation or file errors, naming the file.
pub fn write_trajectory_csv(path: &Path, epochs: &[Epoch]) -> Result<(), RecordError> {
    let text = trajectory_csv(epochs).map_err(|source| RecordError::Csv {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text).map_err(|source| RecordError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Figures of merit of a track (DESIGN.md definitions).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct TrackSummary {
    pub frames: usize,
    /// Truth path length over the epochs, m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub distance_m: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub rmse_m: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub max_error_m: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub final_error_m: f64,
    /// The final error less the first epoch's (vector difference): the error of the
    /// displacement since the start, what the track added to the start's own error, m. Not
    /// a number in a summary written before it was kept.
    #[serde(default = "not_kept", deserialize_with = "f64_or_nan")]
    pub final_error_from_start_m: f64,
    /// The absolute trajectory error of the displacement since the start: the RMS over the
    /// epochs of each epoch's error less the first epoch's (vector difference), m. Not a
    /// number in a summary written before it was kept.
    #[serde(default = "not_kept", deserialize_with = "f64_or_nan")]
    pub rmse_from_start_m: f64,
    /// (estimated path length − true path length) / true path length, %.
    #[serde(deserialize_with = "f64_or_nan")]
    pub length_error_pct: f64,
    /// Fraction of (epoch, axis) samples, axes north and east, with |error| ≤ N·σ_axis.
    #[serde(deserialize_with = "f64_or_nan")]
    pub coverage_k1: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub coverage_k2: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub coverage_k3: f64,
    /// Mean of eᵀΣ⁻¹e for the horizontal error (χ², 2 dof: honest → 2).
    #[serde(deserialize_with = "f64_or_nan")]
    pub nees_mean: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub ms_per_frame_median: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub ms_per_frame_p99: f64,
    /// Final stated σ north / east, m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub final_sigma_n_m: f64,
    #[serde(deserialize_with = "f64_or_nan")]
    pub final_sigma_e_m: f64,
}

/// The value of a figure a summary written before it was kept lacks.
pub fn not_kept() -> f64 {
    f64::NAN
}

/// A figure that may be not a number: JSON writes it as `null`, which reads back as NaN (a
/// hover's length error, a track without epochs), so a summary written is a summary read.
///
/// # Errors
/// Neither a number nor `null`.
pub fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// Computes the [`TrackSummary`] of `ep`.
pub fn summarize_track(ep: &[Epoch]) -> TrackSummary {
    let mut sq = 0.0;
    let mut sq_from_start = 0.0;
    let start = ep.first().map(Epoch::error_ne_m);
    let mut max = 0.0f64;
    let mut cons = Consistency::default();
    let (mut lt, mut le) = (0.0, 0.0);
    for (i, e) in ep.iter().enumerate() {
        let (dn, de) = e.error_ne_m();
        let err = dn.hypot(de);
        sq += err * err;
        if let Some((sn, se)) = start {
            sq_from_start += (dn - sn).powi(2) + (de - se).powi(2);
        }
        max = max.max(err);
        cons.add(dn, de, e.sigma_n_m, e.sigma_e_m, e.cov_ne_m2);
        if i > 0 {
            let p = &ep[i - 1];
            lt += (e.truth_ned_m[0] - p.truth_ned_m[0]).hypot(e.truth_ned_m[1] - p.truth_ned_m[1]);
            le += (e.est_ned_m[0] - p.est_ned_m[0]).hypot(e.est_ned_m[1] - p.est_ned_m[1]);
        }
    }
    let n = ep.len().max(1) as f64;
    let ms = sorted_finite(ep.iter().map(|e| e.ms));
    let last = ep.last();
    TrackSummary {
        frames: ep.len(),
        distance_m: lt,
        rmse_m: (sq / n).sqrt(),
        max_error_m: max,
        final_error_m: last.map_or(f64::NAN, |e| {
            let (dn, de) = e.error_ne_m();
            dn.hypot(de)
        }),
        final_error_from_start_m: match (ep.first(), last) {
            (Some(a), Some(b)) => {
                let ((an, ae), (bn, be)) = (a.error_ne_m(), b.error_ne_m());
                (bn - an).hypot(be - ae)
            }
            _ => f64::NAN,
        },
        rmse_from_start_m: if ep.is_empty() {
            f64::NAN
        } else {
            (sq_from_start / n).sqrt()
        },
        length_error_pct: if lt > 0.0 {
            100.0 * (le - lt) / lt
        } else {
            f64::NAN
        },
        coverage_k1: cons.coverage(1),
        coverage_k2: cons.coverage(2),
        coverage_k3: cons.coverage(3),
        nees_mean: cons.nees_mean(),
        ms_per_frame_median: percentile(&ms, 0.5),
        ms_per_frame_p99: percentile(&ms, 0.99),
        final_sigma_n_m: last.map_or(f64::NAN, |e| e.sigma_n_m),
        final_sigma_e_m: last.map_or(f64::NAN, |e| e.sigma_e_m),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_has_the_documented_columns_and_round_trips() {
        let e = Epoch {
            t_us: 250_000,
            truth_ned_m: [1.0, 2.0, -50.0],
            est_ned_m: [1.5, 2.0, -50.0],
            sigma_n_m: 0.5,
            sigma_e_m: 0.5,
            cov_ne_m2: 0.0,
            inliers: 120,
            status: "ok",
            ms: 3.0,
        };
        let text = trajectory_csv(std::slice::from_ref(&e)).expect("csv");
        assert!(text.starts_with("t_us,truth_n_m,truth_e_m,truth_d_m,est_n_m,est_e_m,est_d_m,sigma_n_m,sigma_e_m,cov_ne_m2,inliers,status\n"), "{text}");
        let mut r = csv::Reader::from_reader(text.as_bytes());
        let row: EpochRow = r.deserialize().next().expect("row").expect("parse");
        assert_eq!(row, EpochRow::from(&e));
        assert!((e.nees().expect("nees") - 1.0).abs() < 1e-12);
        let s = summarize_track(&[e]);
        assert_eq!(s.frames, 1);
        assert!((s.rmse_m - 0.5).abs() < 1e-12);
    }

    #[test]
    fn the_drift_from_the_start_takes_the_start_error_out() {
        let at = |truth: [f64; 2], err: [f64; 2]| Epoch {
            t_us: 0,
            truth_ned_m: [truth[0], truth[1], -10.0],
            est_ned_m: [truth[0] + err[0], truth[1] + err[1], -10.0],
            sigma_n_m: 1.0,
            sigma_e_m: 1.0,
            cov_ne_m2: 0.0,
            inliers: 100,
            status: "ok",
            ms: 1.0,
        };
        // the start 0.3 m north of the truth; the track adds 0.4 m east by the end
        let ep = [
            at([0.0, 0.0], [0.3, 0.0]),
            at([5.0, 0.0], [0.3, 0.2]),
            at([10.0, 0.0], [0.3, 0.4]),
        ];
        let s = summarize_track(&ep);
        assert!((s.final_error_m - 0.5).abs() < 1e-12, "{}", s.final_error_m);
        assert!(
            (s.final_error_from_start_m - 0.4).abs() < 1e-12,
            "{}",
            s.final_error_from_start_m
        );
        // the errors since the start are 0, 0.2 and 0.4 m east: RMS √(0.2/3)
        let ate = (0.2f64 / 3.0).sqrt();
        assert!(
            (s.rmse_from_start_m - ate).abs() < 1e-12,
            "{}",
            s.rmse_from_start_m
        );
        assert!(s.rmse_m > s.rmse_from_start_m);
        assert!(summarize_track(&[]).final_error_from_start_m.is_nan());
        assert!(summarize_track(&[]).rmse_from_start_m.is_nan());
    }

    #[test]
    fn a_summary_with_figures_that_are_not_numbers_reads_back() {
        // a track without epochs: every figure NaN, written as null
        let s = summarize_track(&[]);
        let text = serde_json::to_string(&s).expect("json");
        assert!(text.contains("null"), "{text}");
        let back: TrackSummary = serde_json::from_str(&text).expect("read back");
        assert!(back.final_error_m.is_nan() && back.length_error_pct.is_nan());
        assert_eq!(back.frames, 0);
        // a summary written before final_error_from_start_m was kept
        let mut v: serde_json::Value = serde_json::from_str(&text).expect("value");
        v.as_object_mut()
            .expect("object")
            .remove("final_error_from_start_m");
        v.as_object_mut()
            .expect("object")
            .remove("rmse_from_start_m");
        let old: TrackSummary = serde_json::from_value(v).expect("old layout");
        assert!(old.final_error_from_start_m.is_nan() && old.rmse_from_start_m.is_nan());
        // a string is still refused
        assert!(serde_json::from_str::<TrackSummary>(&text.replacen("null", "\"x\"", 1)).is_err());
    }
}
