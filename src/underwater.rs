//! Forward / underwater visual odometry (thesis section 2.3.3, eq 2.17–2.23) and dataset
//! evaluation: the SUBVO layout (image folder, ground-truth CSV, OpenCV FileStorage calibration),
//! calibration validation, the underwater preprocessing, essential-matrix VO, and trajectory
//! metrics (eq 2.18 RMSE; ATE after SE(2) and Sim(2) alignment).

use crate::frontend::Preprocess;
use nalgebra::{Matrix2, Matrix3, Matrix4, Vector2, Vector3};
use opencv::core::{self as cvcore, Mat, Point2f, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};
use std::path::{Path, PathBuf};

/// Dataset problems.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("dataset {path}: {msg}")]
    Bad { path: PathBuf, msg: String },
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

fn bad(path: &Path, msg: impl Into<String>) -> DatasetError {
    DatasetError::Bad {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

/// Camera calibration as read.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// Row-major camera matrix.
    pub k: [[f64; 3]; 3],
    pub dist: Vec<f64>,
}

impl Calibration {
    /// Reads `camera_matrix` and `dist_coeff` from an OpenCV FileStorage YAML/XML file.
    ///
    /// # Errors
    /// Missing file or nodes, wrong shapes.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        if !path.exists() {
            return Err(bad(path, "no such file"));
        }
        let fs =
            cvcore::FileStorage::new(path.as_os_str(), cvcore::FileStorage_Mode::READ as i32, "")?;
        let km = fs.get("camera_matrix")?.mat()?;
        if km.rows() != 3 || km.cols() != 3 {
            return Err(bad(
                path,
                format!("camera_matrix is {}×{}, expected 3×3", km.rows(), km.cols()),
            ));
        }
        let mut k = [[0.0; 3]; 3];
        for (r, row) in k.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = *km.at_2d::<f64>(r as i32, c as i32)?;
            }
        }
        let dm = fs.get("dist_coeff")?.mat()?;
        let mut dist = Vec::new();
        for i in 0..dm.total() as i32 {
            dist.push(*dm.at::<f64>(i)?);
        }
        Ok(Self { k, dist })
    }

    /// Plausibility checks for an image of `w × h`: field of view, aspect of the focal lengths,
    /// principal point inside (and near the middle of) the image, distortion magnitude. Returns the
    /// warnings (with the numbers); empty when the calibration looks usable.
    pub fn validate(&self, w: u32, h: u32) -> Vec<String> {
        let (fx, fy, cx, cy) = (self.k[0][0], self.k[1][1], self.k[0][2], self.k[1][2]);
        let (wf, hf) = (f64::from(w), f64::from(h));
        let mut out = Vec::new();
        let hfov = 2.0 * (wf / (2.0 * fx)).atan().to_degrees();
        if !(15.0..=170.0).contains(&hfov) {
            out.push(format!("horizontal field of view {hfov:.1}° (fx = {fx:.1} px for {w} px wide) is implausible for a VO camera"));
        }
        if fy <= 0.0 || (fx / fy - 1.0).abs() > 0.05 {
            out.push(format!(
                "fx/fy = {:.3} (fx {fx:.1}, fy {fy:.1}): pixels far from square",
                fx / fy
            ));
        }
        if !(0.0..wf).contains(&cx) || !(0.0..hf).contains(&cy) {
            out.push(format!(
                "principal point ({cx:.1}, {cy:.1}) outside the {w}×{h} image"
            ));
        } else if (cx - wf / 2.0).abs() > 0.2 * wf || (cy - hf / 2.0).abs() > 0.2 * hf {
            out.push(format!(
                "principal point ({cx:.1}, {cy:.1}) far from the centre ({:.0}, {:.0})",
                wf / 2.0,
                hf / 2.0
            ));
        }
        if self.dist.iter().take(2).any(|d| d.abs() > 2.0) {
            out.push(format!(
                "radial distortion k1 = {:.3}, k2 = {:.3}: far beyond a real lens",
                self.dist.first().copied().unwrap_or(0.0),
                self.dist.get(1).copied().unwrap_or(0.0)
            ));
        }
        out
    }
}

/// Nominal pinhole camera matrix from a horizontal field of view, principal point at the centre.
pub fn nominal_k(w: u32, h: u32, hfov_deg: f64) -> [[f64; 3]; 3] {
    let f = f64::from(w) / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
    [
        [f, 0.0, f64::from(w) / 2.0],
        [0.0, f, f64::from(h) / 2.0],
        [0.0, 0.0, 1.0],
    ]
}

/// Ground-truth CSV layout.
#[derive(Clone, Debug, PartialEq)]
pub struct GtFormat {
    /// Column of the lateral coordinate and of the forward coordinate (0-based).
    pub x_col: usize,
    pub z_col: usize,
    /// Metres per unit of the file (SUBVO: cm → 0.01).
    pub m_per_unit: f64,
    pub header_lines: usize,
}

impl Default for GtFormat {
    fn default() -> Self {
        Self {
            x_col: 0,
            z_col: 1,
            m_per_unit: 0.01,
            header_lines: 1,
        }
    }
}

/// A dataset: sorted frames and the ground truth per frame (x lateral, z forward, m).
#[derive(Clone, Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub images: Vec<PathBuf>,
    pub gt_m: Vec<[f64; 2]>,
    pub calibration: Option<Calibration>,
}

impl Dataset {
    /// Reads `DIR/images/*` (sorted by name), `DIR/gt*.csv` and `DIR/camera_calibration.yaml`.
    ///
    /// # Errors
    /// Missing folder or files, unparsable rows, a frame/ground-truth count mismatch.
    pub fn load(dir: &Path, fmt: &GtFormat) -> Result<Self, DatasetError> {
        let img_dir = dir.join("images");
        let rd = std::fs::read_dir(&img_dir).map_err(|e| bad(&img_dir, e.to_string()))?;
        let mut images: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(
                        e.to_ascii_lowercase().as_str(),
                        "jpg" | "jpeg" | "png" | "bmp"
                    )
                })
            })
            .collect();
        images.sort();
        if images.len() < 2 {
            return Err(bad(
                &img_dir,
                format!("{} images; need at least 2", images.len()),
            ));
        }
        let gt_path = std::fs::read_dir(dir)
            .map_err(|e| bad(dir, e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("gt") && n.ends_with(".csv"))
            })
            .ok_or_else(|| bad(dir, "no gt*.csv ground truth"))?;
        let text = std::fs::read_to_string(&gt_path).map_err(|e| bad(&gt_path, e.to_string()))?;
        let mut gt_m = Vec::new();
        for (ln, line) in text.lines().enumerate().skip(fmt.header_lines) {
            if line.trim().is_empty() {
                continue;
            }
            let cols: Vec<&str> = line.split(',').collect();
            let get = |c: usize| -> Result<f64, DatasetError> {
                cols.get(c)
                    .and_then(|v| v.trim().parse::<f64>().ok())
                    .ok_or_else(|| {
                        bad(
                            &gt_path,
                            format!("line {}: column {c} is not a number: {line:?}", ln + 1),
                        )
                    })
            };
            gt_m.push([
                get(fmt.x_col)? * fmt.m_per_unit,
                get(fmt.z_col)? * fmt.m_per_unit,
            ]);
        }
        if gt_m.len() != images.len() {
            return Err(bad(
                &gt_path,
                format!(
                    "{} ground-truth rows for {} images",
                    gt_m.len(),
                    images.len()
                ),
            ));
        }
        let cal = dir.join("camera_calibration.yaml");
        let calibration = if cal.exists() {
            Some(Calibration::load(&cal)?)
        } else {
            None
        };
        Ok(Self {
            root: dir.to_path_buf(),
            images,
            gt_m,
            calibration,
        })
    }
}

/// Eq 2.17: RGB → LAB, histogram equalisation of L, back to RGB, red channel 0.75·I + 50.
#[derive(Default)]
pub struct UnderwaterPreprocess {
    lab: Mat,
    ch: Vector<Mat>,
    eq: Mat,
}

impl Preprocess for UnderwaterPreprocess {
    fn apply(&mut self, src: &Mat, dst: &mut Mat) -> opencv::Result<()> {
        if src.channels() == 1 {
            // a gray camera: the L part of eq 2.17 (there is no red channel to lift)
            return imgproc::equalize_hist(src, dst);
        }
        if src.channels() != 3 {
            return src.copy_to(dst);
        }
        imgproc::cvt_color(src, &mut self.lab, imgproc::COLOR_BGR2Lab, 0)?;
        cvcore::split(&self.lab, &mut self.ch)?;
        let l = self.ch.get(0)?;
        imgproc::equalize_hist(&l, &mut self.eq)?;
        self.ch.set(0, self.eq.clone())?;
        cvcore::merge(&self.ch, &mut self.lab)?;
        imgproc::cvt_color(&self.lab, dst, imgproc::COLOR_Lab2BGR, 0)?;
        // OpenCV's order is BGR: the red channel is index 2
        cvcore::split(&*dst, &mut self.ch)?;
        let r = self.ch.get(2)?;
        let mut r2 = Mat::default();
        r.convert_to(&mut r2, cvcore::CV_8U, 0.75, 50.0)?;
        self.ch.set(2, r2)?;
        cvcore::merge(&self.ch, dst)
    }
}

/// A 3×3 `CV_64F` matrix as nalgebra's.
fn mat3(m: &Mat) -> opencv::Result<Matrix3<f64>> {
    let mut out = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            out[(i, j)] = *m.at_2d::<f64>(i as i32, j as i32)?;
        }
    }
    Ok(out)
}

/// A 3-element `CV_64F` vector as nalgebra's.
fn vec3(m: &Mat) -> opencv::Result<Vector3<f64>> {
    Ok(Vector3::new(
        *m.at::<f64>(0)?,
        *m.at::<f64>(1)?,
        *m.at::<f64>(2)?,
    ))
}

/// One essential-matrix step.
#[derive(Clone, Copy, Debug)]
pub struct EssentialStep {
    /// Rotation and unit translation of the later camera in the earlier camera's frame.
    pub r: Matrix3<f64>,
    pub t_unit: Vector3<f64>,
    pub inliers: usize,
    /// Rotation angles were clipped to ±`clip_deg` (eq 2.21).
    pub clipped: bool,
}

/// Relative pose from correspondences by the essential matrix (RANSAC, threshold `tau_px`) and
/// recoverPose, Euler angles clipped to ±`clip_deg`.
///
/// # Errors
/// OpenCV errors; `Ok(None)` when there is no usable solution.
pub fn essential_step(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &[[f64; 3]; 3],
    tau_px: f64,
    clip_deg: f64,
    method: i32,
) -> opencv::Result<Option<EssentialStep>> {
    if src.len() < 8 {
        return Ok(None);
    }
    let km = Mat::from_slice_2d(k)?;
    let mut mask = Mat::default();
    let e = calib3d::find_essential_mat(src, dst, &km, method, 0.999, tau_px, 1000, &mut mask)?;
    if e.rows() != 3 || e.cols() != 3 {
        return Ok(None);
    }
    let (mut r, mut t) = (Mat::default(), Mat::default());
    let inl = calib3d::recover_pose_estimated(&e, src, dst, &km, &mut r, &mut t, &mut mask)?;
    if inl < 8 {
        return Ok(None);
    }
    let (rm, tv) = (mat3(&r)?, vec3(&t)?);
    // recoverPose gives x2 = R·x1 + t; the later camera in the earlier frame: Rᵀ, −Rᵀ·t
    let r_c = rm.transpose();
    let t_c = -(r_c * tv);
    // eq 2.21: clip the Euler angles (ZYX) to ±clip
    let lim = clip_deg.to_radians();
    let pitch = (-r_c[(2, 0)]).clamp(-1.0, 1.0).asin();
    let roll = r_c[(2, 1)].atan2(r_c[(2, 2)]);
    let yaw = r_c[(1, 0)].atan2(r_c[(0, 0)]);
    let clipped = roll.abs() > lim || pitch.abs() > lim || yaw.abs() > lim;
    let r_c = if clipped {
        let a = crate::core::Attitude {
            roll_rad: roll.clamp(-lim, lim),
            pitch_rad: pitch.clamp(-lim, lim),
            yaw_rad: yaw.clamp(-lim, lim),
        };
        a.r_body_to_ned()
    } else {
        r_c
    };
    Ok(Some(EssentialStep {
        r: r_c,
        t_unit: t_c / t_c.norm().max(1e-12),
        inliers: inl as usize,
        clipped,
    }))
}

/// P ← P·T with T = [R, s·t] (eq 2.22–2.23).
pub fn compose(p: &Matrix4<f64>, s: &EssentialStep, scale_m: f64) -> Matrix4<f64> {
    let mut t = Matrix4::identity();
    t.fixed_view_mut::<3, 3>(0, 0).copy_from(&s.r);
    t.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&(s.t_unit * scale_m));
    p * t
}

/// 2-D alignment of `est` onto `gt` (Umeyama): rotation, translation and, with `with_scale`,
/// scale. Returns the aligned estimate and the scale.
pub fn align_2d(
    est: &[Vector2<f64>],
    gt: &[Vector2<f64>],
    with_scale: bool,
) -> (Vec<Vector2<f64>>, f64) {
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
    let s = if with_scale && var_e > 1e-15 {
        (svd.singular_values[0] * d[(0, 0)] + svd.singular_values[1] * d[(1, 1)]) / var_e
    } else {
        1.0
    };
    let t = mg - r * me * s;
    (est.iter().map(|e| r * e * s + t).collect(), s)
}

/// Eq 2.18 RMSE and the mean and standard deviation of the per-frame error, m.
pub fn error_stats(est: &[Vector2<f64>], gt: &[Vector2<f64>]) -> (f64, f64, f64) {
    let errs: Vec<f64> = est.iter().zip(gt).map(|(e, g)| (e - g).norm()).collect();
    let n = errs.len().max(1) as f64;
    let rmse = (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    let mean = errs.iter().sum::<f64>() / n;
    let std = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
    (rmse, mean, std)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Identical steps have no spread; steps whose translation direction alternates ±a about
    /// a constant one give 2a² (half the mean square of their 2a differences: for white noise
    /// of variance σ² the estimate is σ², an alternating jitter is its worst case), and the
    /// rotation's stays zero.
    #[test]
    fn step_spread_measures_the_jitter_of_consecutive_steps() {
        let mut sp = StepSpread::default();
        let base = EssentialStep {
            r: Matrix3::identity(),
            t_unit: Vector3::z(),
            inliers: 100,
            clipped: false,
        };
        let mut last = None;
        for _ in 0..10 {
            last = sp.update(&base);
        }
        assert!(last.expect("spread").norm() < 1e-15);
        let a = 0.01;
        let mut sp = StepSpread::default();
        for i in 0..20 {
            let s = if i % 2 == 0 { a } else { -a };
            let st = EssentialStep {
                t_unit: Vector3::new(s, 0.0, 1.0).normalize(),
                ..base
            };
            last = sp.update(&st);
        }
        let v = last.expect("spread");
        let tangent = v[3] + v[4];
        assert!((tangent / (a * a) - 2.0).abs() < 0.05, "spread {v:?}");
        assert!(v[0] + v[1] + v[2] < 1e-15);
    }

    /// Candidates near one normal and scattered others: the one most agree on wins, averaged.
    #[test]
    fn consensus_normal_picks_the_shared_floor() {
        let floor = Vector3::new(0.0, 0.5f64.cos(), 0.5f64.sin());
        let mut c = vec![
            Vector3::new(0.3, 0.9, 0.1).normalize(),
            Vector3::new(-0.5, 0.6, 0.4).normalize(),
            Vector3::new(0.1, 0.2, 0.9).normalize(),
        ];
        for i in 0..5 {
            let d = 0.01 * (f64::from(i) - 2.0);
            c.push((floor + Vector3::new(d, 0.0, -d)).normalize());
        }
        let (n, agree) = consensus_normal(&c, 5.0).expect("normal");
        assert_eq!(agree, 5);
        assert!(n.dot(&floor) > 0.9999, "{n:?}");
        assert!(consensus_normal(&[], 5.0).is_none());
    }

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
        assert!(error_stats(&al, &gt).0 < 1e-9);
        let (al, _) = align_2d(&est, &gt, false);
        assert!(error_stats(&al, &gt).0 > 0.1, "SE(2) cannot undo a scale");
    }

    #[test]
    fn subvo_calibration_is_flagged() {
        let c = Calibration {
            k: [[12572.3, 0.0, 651.8], [0.0, 9841.8, 107.4], [0.0, 0.0, 1.0]],
            dist: vec![-5.07, -255.9, 0.72, -0.06, -4.58],
        };
        let w = c.validate(1280, 720);
        assert!(w.iter().any(|m| m.contains("field of view")), "{w:?}");
        assert!(w.iter().any(|m| m.contains("fx/fy")), "{w:?}");
        assert!(w.iter().any(|m| m.contains("principal point")), "{w:?}");
        assert!(w.iter().any(|m| m.contains("distortion")), "{w:?}");
        let ok = Calibration {
            k: nominal_k(1280, 720, 80.0),
            dist: vec![0.0; 5],
        };
        assert!(ok.validate(1280, 720).is_empty());
    }
}

/// The 5 degrees of freedom of one essential-matrix step: a rotation perturbation ω (R' =
/// exp(ω)·R) and two tangent components of the translation direction.
pub type StepCov = nalgebra::SMatrix<f64, 5, 5>;

/// recoverPose's convention of a step (x₂ = R·x₁ + t) from the later-camera-in-earlier-frame
/// form stored in [`EssentialStep`].
fn epipolar_rt(st: &EssentialStep) -> (Matrix3<f64>, Vector3<f64>) {
    let r = st.r.transpose();
    (r, -(r * st.t_unit))
}

fn tangent_basis(t: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if t.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let b1 = t.cross(&a).normalize();
    (b1, t.cross(&b1).normalize())
}

/// (R, t) perturbed by θ = (ω, a, b).
fn perturbed(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    th: &nalgebra::SVector<f64, 5>,
) -> (Matrix3<f64>, Vector3<f64>) {
    let (b1, b2) = tangent_basis(t);
    let rr = nalgebra::Rotation3::new(Vector3::new(th[0], th[1], th[2])).into_inner() * r;
    (rr, (t + b1 * th[3] + b2 * th[4]).normalize())
}

/// Sampson distances (px) of the correspondences under the step (R, t) and camera K.
fn sampson_px(
    src: &[Point2f],
    dst: &[Point2f],
    kinv: &Matrix3<f64>,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    out: &mut Vec<f64>,
) {
    let f = kinv.transpose() * t.cross_matrix() * r * kinv;
    out.clear();
    for (p, q) in src.iter().zip(dst) {
        let x1 = Vector3::new(f64::from(p.x), f64::from(p.y), 1.0);
        let x2 = Vector3::new(f64::from(q.x), f64::from(q.y), 1.0);
        let fx1 = f * x1;
        let ftx2 = f.transpose() * x2;
        let d = (fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y).sqrt();
        out.push(if d > 1e-15 { x2.dot(&fx1) / d } else { 0.0 });
    }
}

/// Covariance of a step's 5 dof from the data: the inliers' Sampson residuals (px) give the
/// pixel noise σ² = Σr²/(N − 5), and the Gauss–Newton normal matrix of those residuals at the
/// solution carries it to the pose: Σθ = σ²·(JᵀJ)⁻¹ (J by central differences). Returns
/// (Σθ, ∂θ/∂(relative focal length), σ px, inliers), `None` when fewer than 8 inliers or a
/// singular normal matrix. The focal sensitivity comes from the implicit function theorem at the
/// solution: ∂θ/∂f = −(JᵀJ)⁻¹·Jᵀ·∂r/∂f.
pub fn step_covariance(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &[[f64; 3]; 3],
    st: &EssentialStep,
    tau_px: f64,
) -> Option<(StepCov, nalgebra::SVector<f64, 5>, f64, usize)> {
    let km = Matrix3::from_fn(|i, j| k[i][j]);
    let kinv = km.try_inverse()?;
    let (r, t) = epipolar_rt(st);
    let (s, d): (Vec<Point2f>, Vec<Point2f>) = (src.to_vec(), dst.to_vec());
    let mut res = Vec::with_capacity(s.len());
    sampson_px(&s, &d, &kinv, &r, &t, &mut res);
    let keep: Vec<usize> = (0..res.len())
        .filter(|&i| res[i].abs() <= tau_px.max(0.5) * 2.0)
        .collect();
    let n = keep.len();
    if n < 8 {
        return None;
    }
    let (s, d): (Vec<Point2f>, Vec<Point2f>) = (
        keep.iter().map(|&i| s[i]).collect(),
        keep.iter().map(|&i| d[i]).collect(),
    );
    sampson_px(&s, &d, &kinv, &r, &t, &mut res);
    let sigma2 = res.iter().map(|v| v * v).sum::<f64>() / (n as f64 - 5.0);
    let mut j = nalgebra::DMatrix::<f64>::zeros(n, 5);
    let h = 1e-6;
    let (mut rp, mut rm) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for c in 0..5 {
        let mut th = nalgebra::SVector::<f64, 5>::zeros();
        th[c] = h;
        let (r1, t1) = perturbed(&r, &t, &th);
        sampson_px(&s, &d, &kinv, &r1, &t1, &mut rp);
        th[c] = -h;
        let (r2, t2) = perturbed(&r, &t, &th);
        sampson_px(&s, &d, &kinv, &r2, &t2, &mut rm);
        for i in 0..n {
            j[(i, c)] = (rp[i] - rm[i]) / (2.0 * h);
        }
    }
    let jtj: StepCov = (j.transpose() * &j).fixed_view::<5, 5>(0, 0).into_owned();
    let inv = jtj.try_inverse()?;
    // residuals' sensitivity to a relative change of the focal length (fx, fy together)
    let kf = |e: f64| {
        let mut m = km;
        m[(0, 0)] *= 1.0 + e;
        m[(1, 1)] *= 1.0 + e;
        m.try_inverse()
    };
    let (kp, kn) = (kf(h)?, kf(-h)?);
    sampson_px(&s, &d, &kp, &r, &t, &mut rp);
    sampson_px(&s, &d, &kn, &r, &t, &mut rm);
    let rf = nalgebra::DVector::from_iterator(n, (0..n).map(|i| (rp[i] - rm[i]) / (2.0 * h)));
    let jtr: nalgebra::SVector<f64, 5> = (j.transpose() * rf).fixed_view::<5, 1>(0, 0).into_owned();
    let dtheta_df = -(inv * jtr);
    Some((inv * sigma2, dtheta_df, sigma2.sqrt(), n))
}

/// Type A spread of the steps' 5 dof along the sequence (causal): for a vehicle whose motion
/// changes little from one frame to the next, half the mean squared difference of consecutive
/// steps' parameters (rotation vector; translation direction in the current step's tangent
/// basis) estimates each parameter's per-step noise, whatever its cause (calibration, rolling
/// shutter, bad matches) — and counts true changes of the motion too (conservative).
#[derive(Clone, Debug, Default)]
pub struct StepSpread {
    prev: Option<(Vector3<f64>, Vector3<f64>)>,
    diffs: std::collections::VecDeque<nalgebra::SVector<f64, 5>>,
}

impl StepSpread {
    /// Differences kept.
    pub const WINDOW: usize = 16;
    /// Differences needed before a spread is stated.
    pub const MIN: usize = 4;

    /// Adds a step; returns the per-parameter variances once `MIN` differences are seen.
    pub fn update(&mut self, st: &EssentialStep) -> Option<nalgebra::SVector<f64, 5>> {
        let (r, t) = epipolar_rt(st);
        let w = nalgebra::Rotation3::from_matrix_unchecked(r).scaled_axis();
        if let Some((pw, pt)) = self.prev {
            let (b1, b2) = tangent_basis(&t);
            let dt = t - pt;
            let d = nalgebra::SVector::<f64, 5>::from_column_slice(&[
                w.x - pw.x,
                w.y - pw.y,
                w.z - pw.z,
                b1.dot(&dt),
                b2.dot(&dt),
            ]);
            if self.diffs.len() == Self::WINDOW {
                self.diffs.pop_front();
            }
            self.diffs.push_back(d);
        }
        self.prev = Some((w, t));
        if self.diffs.len() < Self::MIN {
            return None;
        }
        let n = self.diffs.len() as f64;
        Some(
            self.diffs
                .iter()
                .map(|d| d.component_mul(d))
                .sum::<nalgebra::SVector<f64, 5>>()
                / (2.0 * n),
        )
    }
}

/// A step covariance raised, parameter by parameter, to at least the sequence's spread.
pub fn with_spread(c: &StepCov, spread: &nalgebra::SVector<f64, 5>) -> StepCov {
    let mut out = *c;
    for i in 0..5 {
        out[(i, i)] += (spread[i] - c[(i, i)]).max(0.0);
    }
    out
}

/// ∂t_c/∂θ: how the later camera's unit translation in the earlier camera's frame (the
/// [`EssentialStep`] form) moves with the step's 5 dof θ = (ω, a, b) of [`step_covariance`]
/// (central differences through the same perturbation). With Σθ, Σ_t = J·Σθ·Jᵀ.
pub fn direction_jacobian(st: &EssentialStep) -> nalgebra::SMatrix<f64, 3, 5> {
    let (r, t) = epipolar_rt(st);
    let mut j = nalgebra::SMatrix::<f64, 3, 5>::zeros();
    let h = 1e-6;
    for k in 0..5 {
        let mut th = nalgebra::SVector::<f64, 5>::zeros();
        th[k] = h;
        let (r1, t1) = perturbed(&r, &t, &th);
        th[k] = -h;
        let (r2, t2) = perturbed(&r, &t, &th);
        let (c1, c2) = (-(r1.transpose() * t1), -(r2.transpose() * t2));
        j.set_column(k, &((c1 - c2) / (2.0 * h)));
    }
    j
}

/// The front end of the essential-matrix pipeline: descriptors matched brute force with a
/// ratio test, no ground-plane preprocessing (eq 2.17 is a separate step), optional mask.
pub fn essential_frontend(
    det: crate::frontend::DetectorKind,
    max_features: usize,
    ratio_test: f32,
    detect_scale: f64,
    mask_rect: Option<[f64; 4]>,
) -> crate::frontend::FrontEndConfig {
    crate::frontend::FrontEndConfig {
        detector: det,
        association: crate::frontend::Association::Descriptor,
        detect_scale,
        max_features,
        ratio_test,
        min_inliers: 8,
        preprocess: crate::frontend::PreprocessKind::None,
        mask_rect,
        ..crate::frontend::FrontEndConfig::default()
    }
}

/// Position and orientation covariance of the composed camera pose (δp, δφ: world-frame
/// position error and left rotation perturbation), propagated step by step by first-order
/// propagation: the previous pose's error moves the new position through the step, and the
/// step's own Σθ enters through the numeric Jacobian of the composition.
///
/// The focal length is one value for the whole run: its effect is carried as a sensitivity
/// vector that accumulates through the steps (a systematic error adds linearly), and enters
/// the covariance once, as u_f²·s·sᵀ.
#[derive(Clone, Debug)]
pub struct PoseCovariance {
    /// From the per-step (independent) noise.
    pub sigma: nalgebra::SMatrix<f64, 6, 6>,
    /// ∂(δp, δφ)/∂(relative focal length).
    pub focal_sensitivity: nalgebra::SVector<f64, 6>,
    /// Relative standard uncertainty of the focal length.
    pub u_focal_rel: f64,
}

impl PoseCovariance {
    pub fn new(u_focal_rel: f64) -> Self {
        Self {
            sigma: nalgebra::SMatrix::zeros(),
            focal_sensitivity: nalgebra::SVector::zeros(),
            u_focal_rel,
        }
    }
}

impl PoseCovariance {
    /// Adds a step taken from pose `p` (before composing) with scale `scale_m` and step
    /// covariance `cov` (`None`: a step without a covariance adds none — counted by the caller).
    pub fn step(
        &mut self,
        p: &Matrix4<f64>,
        st: &EssentialStep,
        scale_m: f64,
        cov: Option<(&StepCov, &nalgebra::SVector<f64, 5>)>,
    ) {
        let rw: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
        let dp = rw * st.t_unit * scale_m;
        let mut f = nalgebra::SMatrix::<f64, 6, 6>::identity();
        // p_k = p + exp(δφ)·Rw·(s t_c): ∂p_k/∂δφ = −[dp]×
        f.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-dp.cross_matrix()));
        let mut sig = f * self.sigma * f.transpose();
        self.focal_sensitivity = f * self.focal_sensitivity;
        if let Some((c, df)) = cov {
            let (r, t) = epipolar_rt(st);
            let rk = rw * st.r;
            let mut g = nalgebra::SMatrix::<f64, 6, 5>::zeros();
            let h = 1e-6;
            for k in 0..5 {
                let mut out = [nalgebra::SVector::<f64, 6>::zeros(); 2];
                for (o, sgn) in out.iter_mut().zip([1.0, -1.0]) {
                    let mut th = nalgebra::SVector::<f64, 5>::zeros();
                    th[k] = sgn * h;
                    let (r1, t1) = perturbed(&r, &t, &th);
                    let rc = r1.transpose();
                    let tc = -(rc * t1);
                    let pk = rw * tc * scale_m;
                    let rot = nalgebra::Rotation3::from_matrix_unchecked(rw * rc * rk.transpose())
                        .scaled_axis();
                    o.fixed_view_mut::<3, 1>(0, 0).copy_from(&pk);
                    o.fixed_view_mut::<3, 1>(3, 0).copy_from(&rot);
                }
                g.set_column(k, &((out[0] - out[1]) / (2.0 * h)));
            }
            sig += g * c * g.transpose();
            self.focal_sensitivity += g * df;
        }
        self.sigma = (sig + sig.transpose()) * 0.5;
    }

    /// Position covariance: independent part plus the focal length's.
    pub fn position(&self) -> Matrix3<f64> {
        let s = self.focal_sensitivity.fixed_view::<3, 1>(0, 0).into_owned();
        self.sigma.fixed_view::<3, 3>(0, 0).into_owned()
            + s * s.transpose() * self.u_focal_rel.powi(2)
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

/// Coverage of the stated 2-D covariances: per-axis fraction with |error| ≤ 2σ, and the mean
/// NEES (eᵀΣ⁻¹e, 2 dof: honest → 2), over epochs with a non-singular covariance (the anchored
/// start, whose covariance is zero, is left out).
pub fn coverage_2d(
    est: &[Vector2<f64>],
    gt: &[Vector2<f64>],
    cov: &[Matrix2<f64>],
) -> (f64, f64, usize) {
    let mut c = crate::core::Consistency::default();
    for ((e, g), m) in est.iter().zip(gt).zip(cov) {
        if m.determinant() <= 1e-18 {
            continue;
        }
        let d = e - g;
        c.add_var(d.x, d.y, m[(0, 0)], m[(0, 1)], m[(1, 1)]);
    }
    (c.coverage(2), c.nees_mean(), c.nees_count())
}

/// A step measured on the floor's homography: with the camera `height_m` above a flat
/// floor, H ∝ K·(R + τ·nᵀ)·K⁻¹ (τ = t/d, x₂ = R·x₁ + t) fixes the whole metric step.
#[derive(Clone, Copy, Debug)]
pub struct PlaneStep {
    /// The later camera's centre in the earlier camera's frame, m.
    pub c_m: Vector3<f64>,
    /// Rotation of the later camera in the earlier camera's frame.
    pub r: Matrix3<f64>,
    /// The floor's unit normal used, earlier camera frame.
    pub normal: Vector3<f64>,
    pub inliers: usize,
    /// Covariance of `c_m` from the inliers' transfer residuals (Σθ = σ²(JᵀJ)⁻¹ over the
    /// solved parameters), without the height's uncertainty; `None` if singular.
    pub cov_c_m2: Option<Matrix3<f64>>,
    /// Residual standard deviation, px.
    pub sigma_px: f64,
    /// ∂c_m/∂(relative focal length, principal point x px, y px): the camera's calibration,
    /// one value for a whole run (systematic), by the implicit function theorem at the solution.
    pub calib_sens: Matrix3<f64>,
    /// With a known normal: ∂c_m/∂(the normal's two tangent components, rad).
    pub normal_sens: nalgebra::SMatrix<f64, 3, 2>,
}

/// A floor solution (R, τ, n).
type Floor = (Matrix3<f64>, Vector3<f64>, Vector3<f64>);

/// The floor's parameters θ = (ω, τ, n tangent) applied to (R, τ, n).
fn plane_params(
    r: &Matrix3<f64>,
    tau: &Vector3<f64>,
    n: &Vector3<f64>,
    th: &nalgebra::SVector<f64, 8>,
) -> Floor {
    let (b1, b2) = tangent_basis(n);
    let rr = nalgebra::Rotation3::new(Vector3::new(th[0], th[1], th[2])).into_inner() * r;
    let tt = tau + Vector3::new(th[3], th[4], th[5]);
    (rr, tt, (n + b1 * th[6] + b2 * th[7]).normalize())
}

/// Forward transfer residuals (x, y per point, px) of the plane-induced homography.
fn transfer_px(
    s: &[Point2f],
    d: &[Point2f],
    km: &Matrix3<f64>,
    kinv: &Matrix3<f64>,
    (r, tau, n): Floor,
    out: &mut Vec<f64>,
) {
    let h = km * (r + tau * n.transpose()) * kinv;
    out.clear();
    for (p, q) in s.iter().zip(d) {
        let x = h * Vector3::new(f64::from(p.x), f64::from(p.y), 1.0);
        let w = if x.z.abs() > 1e-12 { x.z } else { 1e-12 };
        out.push(x.x / w - f64::from(q.x));
        out.push(x.y / w - f64::from(q.y));
    }
}

/// Least-squares problem of the floor step over the inliers.
struct PlaneFit<'a> {
    s: &'a [Point2f],
    d: &'a [Point2f],
    km: Matrix3<f64>,
    kinv: Matrix3<f64>,
    /// Parameters solved: 8 (ω, τ, n) or 6 (ω, τ; the normal known).
    np: usize,
}

impl PlaneFit<'_> {
    const EPS: f64 = 1e-6;
    /// Residuals and their Jacobian (central differences) at (r, tau, n).
    fn jacobian(
        &self,
        base: Floor,
        k: (&Matrix3<f64>, &Matrix3<f64>),
        res: &mut Vec<f64>,
        scratch: &mut (Vec<f64>, Vec<f64>),
    ) -> nalgebra::DMatrix<f64> {
        let (r, tau, n) = base;
        transfer_px(self.s, self.d, k.0, k.1, base, res);
        let mut j = nalgebra::DMatrix::<f64>::zeros(res.len(), self.np);
        for c in 0..self.np {
            let mut th = nalgebra::SVector::<f64, 8>::zeros();
            for (sign, out) in [(1.0, &mut scratch.0), (-1.0, &mut scratch.1)] {
                th[c] = sign * Self::EPS;
                transfer_px(
                    self.s,
                    self.d,
                    k.0,
                    k.1,
                    plane_params(&r, &tau, &n, &th),
                    out,
                );
            }
            for i in 0..res.len() {
                j[(i, c)] = (scratch.0[i] - scratch.1[i]) / (2.0 * Self::EPS);
            }
        }
        j
    }
}

/// The floor's homography between two frames (RANSAC, 2 px; at least 8 inliers) and the
/// solutions (R, τ, n) of its decomposition (`decomposeHomographyMat`), with the inlier mask.
///
/// # Errors
/// OpenCV errors.
fn floor_homography(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &[[f64; 3]; 3],
) -> opencv::Result<Option<(Mat, Vec<Floor>)>> {
    if src.len() < 8 {
        return Ok(None);
    }
    let mut mask = Mat::default();
    let h = calib3d::find_homography(src, dst, &mut mask, calib3d::RANSAC, 2.0)?;
    if h.rows() != 3 || h.cols() != 3 || cvcore::count_non_zero(&mask)? < 8 {
        return Ok(None);
    }
    let km = Mat::from_slice_2d(k)?;
    let (mut rs, mut ts, mut ns) = (
        Vector::<Mat>::new(),
        Vector::<Mat>::new(),
        Vector::<Mat>::new(),
    );
    let n = calib3d::decompose_homography_mat(&h, &km, &mut rs, &mut ts, &mut ns)?;
    let mut out = Vec::with_capacity(n.max(0) as usize);
    for i in 0..n.max(0) as usize {
        out.push((
            mat3(&rs.get(i)?)?,
            vec3(&ts.get(i)?)?,
            vec3(&ns.get(i)?)?.normalize(),
        ));
    }
    Ok(Some((mask, out)))
}

/// The floor's step between two frames.
///
/// The floor's homography (RANSAC, 2 px) selects the inliers. With `known`, the floor normal
/// `normal_cam` (unit, earlier camera frame, pointing at the floor) is taken as known (e.g.
/// from the autopilot's attitude) and only the rotation and τ are solved, by Gauss–Newton on
/// the transfer residuals from the decomposition's solution nearest that normal or, when there
/// is none (a hovering camera makes the normal unobservable), from the rotation `known`
/// (x₂ = R·x₁) and τ = 0. Without `known`, the decomposition's solution whose normal is nearest
/// `normal_cam` is taken as it is (normal within ~25° of the expected one, else `None`). The
/// perpendicular distance to the floor is `height_m`.
///
/// # Errors
/// OpenCV errors.
pub fn plane_step(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &[[f64; 3]; 3],
    normal_cam: &Vector3<f64>,
    height_m: f64,
    known: Option<&Matrix3<f64>>,
) -> opencv::Result<Option<PlaneStep>> {
    if height_m <= 0.0 {
        return Ok(None);
    }
    let Some((mask, solutions)) = floor_homography(src, dst, k)? else {
        return Ok(None);
    };
    let best = solutions
        .into_iter()
        .map(|f| (f.2.dot(normal_cam), f))
        .reduce(|a, b| if b.0 > a.0 { b } else { a });
    // the floor must be recognisably the floor, on the expected side
    let plausible = best.filter(|b| b.0 > 0.9);
    let (mut r, mut tau, nv) = match (plausible, known) {
        (Some((_, (r, t, _))), Some(_)) => (r, t, *normal_cam),
        (None, Some(r0)) => (*r0, Vector3::zeros(), *normal_cam),
        (Some((_, (r, t, nv))), None) => (r, t, nv),
        (None, None) => return Ok(None),
    };
    let centre = |r: &Matrix3<f64>, tau: &Vector3<f64>| -(r.transpose() * tau) * height_m;
    let kmat = Matrix3::from_fn(|i, j| k[i][j]);
    let Some(kinv) = kmat.try_inverse() else {
        return Ok(None);
    };
    let (mut s_in, mut d_in) = (Vec::with_capacity(src.len()), Vec::new());
    for i in 0..src.len() {
        if *mask.at::<u8>(i as i32)? != 0 {
            s_in.push(src.get(i)?);
            d_in.push(dst.get(i)?);
        }
    }
    let m = s_in.len();
    let fit = PlaneFit {
        s: &s_in,
        d: &d_in,
        km: kmat,
        kinv,
        np: if known.is_some() { 6 } else { 8 },
    };
    let mut res = Vec::with_capacity(2 * m);
    let mut scratch = (Vec::with_capacity(2 * m), Vec::with_capacity(2 * m));
    let kk = (&fit.km, &fit.kinv);
    if known.is_some() {
        // Gauss–Newton on (ω, τ) with the normal fixed
        for _ in 0..10 {
            let j = fit.jacobian((r, tau, nv), kk, &mut res, &mut scratch);
            let rv = nalgebra::DVector::from_column_slice(&res);
            let Some(step) = (j.transpose() * &j)
                .try_inverse()
                .map(|inv| -(inv * (j.transpose() * rv)))
            else {
                return Ok(None);
            };
            let mut th = nalgebra::SVector::<f64, 8>::zeros();
            th.fixed_view_mut::<6, 1>(0, 0)
                .copy_from(&step.fixed_view::<6, 1>(0, 0));
            (r, tau, _) = plane_params(&r, &tau, &nv, &th);
            if step.norm() < 1e-10 {
                break;
            }
        }
    }
    // covariance from the inliers' transfer residuals at the solution
    let np = fit.np;
    let j = fit.jacobian((r, tau, nv), kk, &mut res, &mut scratch);
    let sigma2 = res.iter().map(|v| v * v).sum::<f64>() / ((2 * m) as f64 - np as f64).max(1.0);
    let sigma_px = sigma2.sqrt();
    let eps = PlaneFit::EPS;
    // ∂c/∂θ over all 8 (the normal's columns for its sensitivity when it is known)
    let mut jc = nalgebra::SMatrix::<f64, 3, 8>::zeros();
    for c in 0..8 {
        let mut th = nalgebra::SVector::<f64, 8>::zeros();
        th[c] = eps;
        let p = plane_params(&r, &tau, &nv, &th);
        th[c] = -eps;
        let q = plane_params(&r, &tau, &nv, &th);
        jc.set_column(
            c,
            &((centre(&p.0, &p.1) - centre(&q.0, &q.1)) / (2.0 * eps)),
        );
    }
    let jcs = jc.columns(0, np).into_owned();
    let (mut cov, mut calib_sens) = (None, Matrix3::zeros());
    let mut normal_sens = nalgebra::SMatrix::<f64, 3, 2>::zeros();
    if let Some(inv) = (j.transpose() * &j).try_inverse() {
        cov = Some(&jcs * (&inv * sigma2) * jcs.transpose());
        // the solution follows a change of p: ∂θ/∂p = −(JᵀJ)⁻¹Jᵀ∂r/∂p, and c moves directly too
        let mut dr = |kp: &Matrix3<f64>, kn: &Matrix3<f64>, base: [Floor; 2]| {
            let (Some(ip), Some(inn)) = (kp.try_inverse(), kn.try_inverse()) else {
                return Vector3::zeros();
            };
            transfer_px(&s_in, &d_in, kp, &ip, base[0], &mut scratch.0);
            transfer_px(&s_in, &d_in, kn, &inn, base[1], &mut scratch.1);
            let rp = nalgebra::DVector::from_iterator(
                2 * m,
                (0..2 * m).map(|i| (scratch.0[i] - scratch.1[i]) / (2.0 * eps)),
            );
            let dth = -(&inv * (j.transpose() * rp));
            &jcs * dth
        };
        for (col, (a, b, rel)) in [(0, 0, true), (0, 2, false), (1, 2, false)]
            .into_iter()
            .enumerate()
        {
            let kp = |e: f64| {
                let mut mm = kmat;
                if rel {
                    mm[(0, 0)] *= 1.0 + e;
                    mm[(1, 1)] *= 1.0 + e;
                } else {
                    mm[(a, b)] += e;
                }
                mm
            };
            let v = dr(&kp(eps), &kp(-eps), [(r, tau, nv); 2]);
            calib_sens.set_column(col, &v);
        }
        if np == 6 {
            for c in 0..2 {
                let mut th = nalgebra::SVector::<f64, 8>::zeros();
                th[6 + c] = eps;
                let p = plane_params(&r, &tau, &nv, &th);
                th[6 + c] = -eps;
                let q = plane_params(&r, &tau, &nv, &th);
                let v = dr(&kmat, &kmat, [p, q]) + jc.column(6 + c);
                normal_sens.set_column(c, &v);
            }
        }
    }
    Ok(Some(PlaneStep {
        c_m: centre(&r, &tau),
        r: r.transpose(),
        normal: nv,
        inliers: m,
        cov_c_m2: cov,
        sigma_px,
        calib_sens,
        normal_sens,
    }))
}

/// The floor normals (unit, camera frame) the decomposition of this pair's homography allows
/// with the floor below the camera (y down: n_y > 0) and in front of it (n_z ≥ 0); pairs
/// with too little translation (|t/d| < `min_tau`) tell nothing about the normal.
///
/// # Errors
/// OpenCV errors.
pub fn floor_normal_candidates(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &[[f64; 3]; 3],
    min_tau: f64,
) -> opencv::Result<Vec<Vector3<f64>>> {
    let Some((_, solutions)) = floor_homography(src, dst, k)? else {
        return Ok(Vec::new());
    };
    Ok(solutions
        .into_iter()
        .filter(|(_, t, n)| t.norm() >= min_tau && n.y > 0.0 && n.z >= 0.0)
        .map(|(_, _, n)| n)
        .collect())
}

/// The normal most candidates agree on (within `tol_deg`), averaged over those that agree,
/// with how many did. The floor's true normal is the same in every pair; a decomposition's
/// spurious one moves with the motion.
pub fn consensus_normal(cands: &[Vector3<f64>], tol_deg: f64) -> Option<(Vector3<f64>, usize)> {
    let c = tol_deg.to_radians().cos();
    let best = cands
        .iter()
        .map(|a| (a, cands.iter().filter(|b| a.dot(b) >= c).count()))
        .max_by_key(|(_, n)| *n)?;
    let sum: Vector3<f64> = cands.iter().filter(|b| best.0.dot(b) >= c).sum();
    Some((sum.normalize(), best.1))
}

/// The step length of [`plane_step`] and the floor normal found.
///
/// # Errors
/// OpenCV errors.
pub fn plane_scale(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &[[f64; 3]; 3],
    normal_cam: &Vector3<f64>,
    height_m: f64,
) -> opencv::Result<Option<(f64, Vector3<f64>)>> {
    Ok(plane_step(src, dst, k, normal_cam, height_m, None)?.map(|p| (p.c_m.norm(), p.normal)))
}
