//! The forward/oblique camera's model (thesis section 2.3.3, and the floor's homography),
//! OpenCV-free: the essential-matrix step and its covariance from the Sampson residuals, the
//! floor step (rotation and t/d by Gauss–Newton on the plane-induced transfer residuals) and its
//! covariance, and [`ForwardUncertainty`], the one owner of the forward pipeline's position
//! covariance. The OpenCV solvers that find the inliers and the initial solutions live in
//! `frontend::solvers`; everything here is plain data in, estimates out.
//!
//! Frames: camera 0 is the earlier frame, camera 1 the later one; camera axes x right, y down,
//! z along the optical axis. A step is the later camera's pose in the earlier camera's frame,
//! `r_cam1_to_cam0` and `t_cam1_in_cam0`. OpenCV's convention (x₁ = R·x₀ + t for a point's
//! coordinates) is `r_cam0_to_cam1`, `t_cam0_to_cam1`.

use super::covariance::Cov2;
use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Rotation3, SMatrix, SVector, Vector2, Vector3};

/// A keypoint position, px (x right, y down, from the top-left pixel's centre).
pub type ImagePoint = [f64; 2];

/// The 5 degrees of freedom of one essential-matrix step: a rotation perturbation ω of
/// `r_cam0_to_cam1` (R' = exp(ω)·R) and two tangent components of the translation direction.
pub type StepCov = SMatrix<f64, 5, 5>;

/// One essential-matrix step (up to scale).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EssentialStep {
    pub r_cam1_to_cam0: Matrix3<f64>,
    /// Unit direction of the later camera's centre in the earlier camera's frame (of a clipped
    /// step, the centre with the clipped rotation: −R'ᵀ·t of OpenCV's t, not recoverPose's).
    pub t_cam1_in_cam0_unit: Vector3<f64>,
    pub inliers: usize,
    /// Rotation angles were clipped (eq 2.21).
    pub clipped: bool,
}

impl EssentialStep {
    /// The step from OpenCV's `recoverPose` convention (x₁ = R·x₀ + t), eq 2.21's Euler clip at
    /// ±`clip_deg` applied to the rotation (the centre then follows the clipped rotation, so that
    /// the step stays a pair with OpenCV's t).
    pub fn from_recover_pose(
        r_cam0_to_cam1: &Matrix3<f64>,
        t_cam0_to_cam1: &Vector3<f64>,
        inliers: usize,
        clip_deg: f64,
    ) -> Self {
        let (r, clipped) = clip_euler(&r_cam0_to_cam1.transpose(), clip_deg);
        // the centre from the rotation kept, so that the step stays OpenCV's (R', t) pair with
        // t as measured (the step's residuals and covariance are formed from that pair)
        let t = -(r * t_cam0_to_cam1);
        Self {
            r_cam1_to_cam0: r,
            t_cam1_in_cam0_unit: t / t.norm().max(1e-12),
            inliers,
            clipped,
        }
    }

    /// OpenCV's convention of this step: (r_cam0_to_cam1, unit t_cam0_to_cam1).
    fn epipolar(&self) -> (Matrix3<f64>, Vector3<f64>) {
        let r = self.r_cam1_to_cam0.transpose();
        (r, -(r * self.t_cam1_in_cam0_unit))
    }
}

/// Eq 2.21: the ZYX Euler angles of `r` clipped to ±`clip_deg`; whether any was.
pub fn clip_euler(r: &Matrix3<f64>, clip_deg: f64) -> (Matrix3<f64>, bool) {
    let lim = clip_deg.to_radians();
    let (roll, pitch, yaw) = Rotation3::from_matrix_unchecked(*r).euler_angles();
    let clipped = roll.abs() > lim || pitch.abs() > lim || yaw.abs() > lim;
    if !clipped {
        return (*r, false);
    }
    let c = Rotation3::from_euler_angles(
        roll.clamp(-lim, lim),
        pitch.clamp(-lim, lim),
        yaw.clamp(-lim, lim),
    );
    (c.into_inner(), true)
}

/// An orthonormal basis of the plane perpendicular to the unit vector `t`.
pub fn tangent_basis(t: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if t.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let b1 = t.cross(&a).normalize();
    (b1, t.cross(&b1).normalize())
}

/// (R, t) in OpenCV's convention perturbed by θ = (ω, a, b).
fn perturbed(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    th: &SVector<f64, 5>,
) -> (Matrix3<f64>, Vector3<f64>) {
    let (b1, b2) = tangent_basis(t);
    let rr = Rotation3::new(Vector3::new(th[0], th[1], th[2])).into_inner() * r;
    (rr, (t + b1 * th[3] + b2 * th[4]).normalize())
}

fn homogeneous(p: &ImagePoint) -> Vector3<f64> {
    Vector3::new(p[0], p[1], 1.0)
}

/// Sampson distances (px) of the correspondences under (R, t) (OpenCV's convention) and K⁻¹.
fn sampson_px(
    src: &[ImagePoint],
    dst: &[ImagePoint],
    kinv: &Matrix3<f64>,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    out: &mut Vec<f64>,
) {
    let f = kinv.transpose() * t.cross_matrix() * r * kinv;
    out.clear();
    for (p, q) in src.iter().zip(dst) {
        let (x1, x2) = (homogeneous(p), homogeneous(q));
        let fx1 = f * x1;
        let ftx2 = f.transpose() * x2;
        let d = (fx1.x * fx1.x + fx1.y * fx1.y + ftx2.x * ftx2.x + ftx2.y * ftx2.y).sqrt();
        out.push(if d > 1e-15 { x2.dot(&fx1) / d } else { 0.0 });
    }
}

/// Finite-difference step of the numeric Jacobians.
const EPS: f64 = 1e-6;

/// The covariance of an essential-matrix step from its data.
#[derive(Clone, Copy, Debug)]
pub struct EssentialCov {
    /// Σθ of the step's 5 dof ([`StepCov`]).
    pub sigma_theta: StepCov,
    /// ∂θ/∂(relative focal length, principal point x px, y px): the camera's calibration.
    pub dtheta_dcalib: SMatrix<f64, 5, 3>,
    /// Residual standard deviation, px.
    pub sigma_px: f64,
    pub inliers: usize,
}

/// Covariance of a step's 5 dof from the data: the inliers' Sampson residuals (px) give the
/// pixel noise σ² = Σr²/(N − 5), and the Gauss–Newton normal matrix of those residuals at the
/// solution carries it to the pose: Σθ = σ²·(JᵀJ)⁻¹ (J by central differences). `None` when
/// fewer than 8 inliers or a singular normal matrix. The calibration's sensitivity (focal length,
/// principal point) comes from the implicit function theorem at the solution:
/// ∂θ/∂p = −(JᵀJ)⁻¹·Jᵀ·∂r/∂p.
pub fn essential_covariance(
    src: &[ImagePoint],
    dst: &[ImagePoint],
    k: &Matrix3<f64>,
    st: &EssentialStep,
    tau_px: f64,
) -> Option<EssentialCov> {
    let kinv = k.try_inverse()?;
    let (r, t) = st.epipolar();
    let mut res = Vec::with_capacity(src.len());
    sampson_px(src, dst, &kinv, &r, &t, &mut res);
    let keep: Vec<usize> = (0..res.len())
        .filter(|&i| res[i].abs() <= tau_px.max(0.5) * 2.0)
        .collect();
    let n = keep.len();
    if n < 8 {
        return None;
    }
    let s: Vec<ImagePoint> = keep.iter().map(|&i| src[i]).collect();
    let d: Vec<ImagePoint> = keep.iter().map(|&i| dst[i]).collect();
    sampson_px(&s, &d, &kinv, &r, &t, &mut res);
    let sigma2 = res.iter().map(|v| v * v).sum::<f64>() / (n as f64 - 5.0);
    let mut j = DMatrix::<f64>::zeros(n, 5);
    let (mut rp, mut rm) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for c in 0..5 {
        let mut th = SVector::<f64, 5>::zeros();
        th[c] = EPS;
        let (r1, t1) = perturbed(&r, &t, &th);
        sampson_px(&s, &d, &kinv, &r1, &t1, &mut rp);
        th[c] = -EPS;
        let (r2, t2) = perturbed(&r, &t, &th);
        sampson_px(&s, &d, &kinv, &r2, &t2, &mut rm);
        for i in 0..n {
            j[(i, c)] = (rp[i] - rm[i]) / (2.0 * EPS);
        }
    }
    let jtj: StepCov = (j.transpose() * &j).fixed_view::<5, 5>(0, 0).into_owned();
    let inv = jtj.try_inverse()?;
    // the residuals' sensitivity to the calibration: a relative change of the focal length
    // (fx, fy together), the principal point's x and y (px)
    let mut dtheta_dcalib = SMatrix::<f64, 5, 3>::zeros();
    for col in 0..3 {
        let kp = |e: f64| {
            let mut m = *k;
            match col {
                0 => {
                    m[(0, 0)] *= 1.0 + e;
                    m[(1, 1)] *= 1.0 + e;
                }
                1 => m[(0, 2)] += e,
                _ => m[(1, 2)] += e,
            }
            m.try_inverse()
        };
        let (kp, kn) = (kp(EPS)?, kp(-EPS)?);
        sampson_px(&s, &d, &kp, &r, &t, &mut rp);
        sampson_px(&s, &d, &kn, &r, &t, &mut rm);
        let rf = DVector::from_iterator(n, (0..n).map(|i| (rp[i] - rm[i]) / (2.0 * EPS)));
        let jtr: SVector<f64, 5> = (j.transpose() * rf).fixed_view::<5, 1>(0, 0).into_owned();
        dtheta_dcalib.set_column(col, &(-(inv * jtr)));
    }
    Some(EssentialCov {
        sigma_theta: inv * sigma2,
        dtheta_dcalib,
        sigma_px: sigma2.sqrt(),
        inliers: n,
    })
}

/// The rotation vector of `a·bᵀ` (the left perturbation taking `b` to `a`).
fn rotation_between(a: &Matrix3<f64>, b: &Matrix3<f64>) -> Vector3<f64> {
    Rotation3::from_matrix_unchecked(a * b.transpose()).scaled_axis()
}

/// ∂(t_cam1_in_cam0_unit, δφ)/∂θ of an essential step: how the later camera's unit
/// translation and its rotation (a left perturbation of `r_cam1_to_cam0`, camera 0's axes)
/// move with the step's 5 dof θ of [`essential_covariance`] (central differences).
pub fn essential_jacobian(st: &EssentialStep) -> SMatrix<f64, 6, 5> {
    let (r, t) = st.epipolar();
    let mut j = SMatrix::<f64, 6, 5>::zeros();
    for k in 0..5 {
        let mut y = [SVector::<f64, 6>::zeros(); 2];
        for (out, sign) in y.iter_mut().zip([1.0, -1.0]) {
            let mut th = SVector::<f64, 5>::zeros();
            th[k] = sign * EPS;
            let (r1, t1) = perturbed(&r, &t, &th);
            let rc = r1.transpose();
            out.fixed_view_mut::<3, 1>(0, 0).copy_from(&(-(rc * t1)));
            out.fixed_view_mut::<3, 1>(3, 0)
                .copy_from(&rotation_between(&rc, &st.r_cam1_to_cam0));
        }
        j.set_column(k, &((y[0] - y[1]) / (2.0 * EPS)));
    }
    j
}

/// A solution of the floor's homography H ∝ K·(R + τ·nᵀ)·K⁻¹ in OpenCV's convention
/// (x₁ = R·x₀ + t, τ = t/d, n the floor's unit normal in camera 0, d its distance).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FloorSolution {
    pub r_cam0_to_cam1: Matrix3<f64>,
    pub tau: Vector3<f64>,
    pub normal_cam0: Vector3<f64>,
}

impl FloorSolution {
    /// θ = (ω, δτ, normal tangent) applied.
    fn perturbed(&self, th: &SVector<f64, 8>) -> Self {
        let (b1, b2) = tangent_basis(&self.normal_cam0);
        Self {
            r_cam0_to_cam1: Rotation3::new(Vector3::new(th[0], th[1], th[2])).into_inner()
                * self.r_cam0_to_cam1,
            tau: self.tau + Vector3::new(th[3], th[4], th[5]),
            normal_cam0: (self.normal_cam0 + b1 * th[6] + b2 * th[7]).normalize(),
        }
    }

    /// The later camera's centre in the earlier camera's frame, m, for a floor `height_m`
    /// away.
    pub fn t_cam1_in_cam0_m(&self, height_m: f64) -> Vector3<f64> {
        -(self.r_cam0_to_cam1.transpose() * self.tau) * height_m
    }

    /// (t_cam1_in_cam0_m, δφ of r_cam1_to_cam0 relative to `base`), the step's output.
    fn output(&self, height_m: f64, base: &Matrix3<f64>) -> SVector<f64, 6> {
        let mut y = SVector::<f64, 6>::zeros();
        y.fixed_view_mut::<3, 1>(0, 0)
            .copy_from(&self.t_cam1_in_cam0_m(height_m));
        y.fixed_view_mut::<3, 1>(3, 0)
            .copy_from(&rotation_between(&self.r_cam0_to_cam1.transpose(), base));
        y
    }
}

/// Forward transfer residuals (x, y per point, px) of the plane-induced homography.
fn transfer_px(
    s: &[ImagePoint],
    d: &[ImagePoint],
    km: &Matrix3<f64>,
    kinv: &Matrix3<f64>,
    f: &FloorSolution,
    out: &mut Vec<f64>,
) {
    let h = km * (f.r_cam0_to_cam1 + f.tau * f.normal_cam0.transpose()) * kinv;
    out.clear();
    for (p, q) in s.iter().zip(d) {
        let x = h * homogeneous(p);
        let w = if x.z.abs() > 1e-12 { x.z } else { 1e-12 };
        out.push(x.x / w - q[0]);
        out.push(x.y / w - q[1]);
    }
}

/// A step measured on the floor's homography: with the camera `height_m` above a flat
/// floor, H ∝ K·(R + τ·nᵀ)·K⁻¹ fixes the whole metric step.
#[derive(Clone, Copy, Debug)]
pub struct PlaneStep {
    pub t_cam1_in_cam0_m: Vector3<f64>,
    pub r_cam1_to_cam0: Matrix3<f64>,
    /// The floor's unit normal used, camera 0.
    pub normal_cam0: Vector3<f64>,
    pub inliers: usize,
    /// Covariance of (t_cam1_in_cam0_m, δφ) — the step and a left rotation perturbation of
    /// `r_cam1_to_cam0`, camera 0's axes — from the inliers' transfer residuals
    /// (Σθ = σ²(JᵀJ)⁻¹ over the solved parameters, raised to cover the cluster-robust
    /// covariance over 4×4 regions of the image), without the height's uncertainty; `None` if
    /// singular.
    pub cov_m2: Option<SMatrix<f64, 6, 6>>,
    /// Residual standard deviation, px.
    pub sigma_px: f64,
    /// The covariance was raised to the cluster-robust one (false: that one could not be
    /// formed — fewer than two regions, a non-finite matrix, no decomposition — and `cov_m2`
    /// is the pooled residuals' alone).
    pub cluster_raised: bool,
    /// ∂(t, δφ)/∂(relative focal length, principal point x px, y px): the camera's
    /// calibration, one value for a whole run (systematic), by the implicit function theorem at
    /// the solution.
    pub calib_sens: SMatrix<f64, 6, 3>,
    /// With a known normal: ∂(t, δφ)/∂(the normal's two tangent components, rad).
    pub normal_sens: SMatrix<f64, 6, 2>,
}

impl PlaneStep {
    /// Covariance of the step's translation alone, m².
    pub fn cov_t_m2(&self) -> Option<Matrix3<f64>> {
        self.cov_m2.map(|c| c.fixed_view::<3, 3>(0, 0).into_owned())
    }
}

/// Least-squares problem of the floor step over the inliers.
struct PlaneFit<'a> {
    s: &'a [ImagePoint],
    d: &'a [ImagePoint],
    km: Matrix3<f64>,
    kinv: Matrix3<f64>,
    /// Parameters solved: 8 (ω, τ, n) or 6 (ω, τ; the normal known).
    np: usize,
}

impl PlaneFit<'_> {
    /// The sum of squared transfer residuals at `sol` (px²; NaN where they are not finite).
    fn cost(&self, sol: &FloorSolution, b: &mut FloorFitBuffers) -> f64 {
        transfer_px(self.s, self.d, &self.km, &self.kinv, sol, &mut b.res);
        b.res.iter().map(|v| v * v).sum()
    }

    /// Residuals at `base` into `b.res` and their Jacobian (central differences) into `b.j`,
    /// column-major (column c at `c·n..(c+1)·n`, n = the residual count).
    fn jacobian(&self, base: &FloorSolution, b: &mut FloorFitBuffers) {
        transfer_px(self.s, self.d, &self.km, &self.kinv, base, &mut b.res);
        let n = b.res.len();
        b.j.clear();
        for c in 0..self.np {
            let mut th = SVector::<f64, 8>::zeros();
            for (sign, out) in [(1.0, &mut b.s0), (-1.0, &mut b.s1)] {
                th[c] = sign * EPS;
                transfer_px(
                    self.s,
                    self.d,
                    &self.km,
                    &self.kinv,
                    &base.perturbed(&th),
                    out,
                );
            }
            b.j.extend(
                b.s0.iter()
                    .zip(&b.s1)
                    .take(n)
                    .map(|(p, q)| (p - q) / (2.0 * EPS)),
            );
        }
    }
}

/// Reused buffers of [`refine_floor_step`]: the residuals, two perturbed copies of them and
/// the Jacobian (no Rust heap allocation per call while the points fit the capacity).
#[derive(Clone, Debug, Default)]
pub struct FloorFitBuffers {
    res: Vec<f64>,
    s0: Vec<f64>,
    s1: Vec<f64>,
    j: Vec<f64>,
}

impl FloorFitBuffers {
    /// Buffers for up to `points` correspondences.
    pub fn with_capacity(points: usize) -> Self {
        Self {
            res: Vec::with_capacity(2 * points),
            s0: Vec::with_capacity(2 * points),
            s1: Vec::with_capacity(2 * points),
            j: Vec::with_capacity(16 * points),
        }
    }
}

/// Jᵀ·v over the first `np` columns of the column-major Jacobian `j` (n rows), padded to 8.
fn jt_times(j: &[f64], np: usize, v: &[f64]) -> SVector<f64, 8> {
    let n = v.len();
    let mut out = SVector::<f64, 8>::zeros();
    if n == 0 {
        return out;
    }
    for (c, col) in j.chunks_exact(n).take(np).enumerate() {
        out[c] = col.iter().zip(v).map(|(a, b)| a * b).sum();
    }
    out
}

/// (JᵀJ)⁻¹ for the first `np` columns, as the top-left block of an 8×8 matrix whose other
/// diagonal entries are 1 (so the padding never makes it singular and stays out of every
/// product with a padded vector); `None` if JᵀJ is singular.
fn normal_inverse(j: &[f64], np: usize, n: usize) -> Option<SMatrix<f64, 8, 8>> {
    if n == 0 || j.len() < np * n {
        return None;
    }
    let mut jtj = SMatrix::<f64, 8, 8>::identity();
    for (a, ca) in j.chunks_exact(n).take(np).enumerate() {
        for (b, cb) in j.chunks_exact(n).take(a + 1).enumerate() {
            let v: f64 = ca.iter().zip(cb).map(|(x, y)| x * y).sum();
            jtj[(a, b)] = v;
            jtj[(b, a)] = v;
        }
    }
    jtj.try_inverse()
}

/// The floor step from the floor homography's inliers and an initial solution `init`: with
/// `normal_known`, the normal of `init` is kept and the rotation and τ are refined by
/// Gauss–Newton (6 parameters); otherwise `init` is taken as it is (8 parameters in the
/// covariance). The perpendicular distance to the floor is `height_m`. `None` when the
/// problem is degenerate (K singular, a singular normal matrix during the iterations). The
/// buffers `b` are reused between calls.
pub fn refine_floor_step(
    b: &mut FloorFitBuffers,
    src: &[ImagePoint],
    dst: &[ImagePoint],
    k: &Matrix3<f64>,
    init: FloorSolution,
    normal_known: bool,
    height_m: f64,
) -> Option<PlaneStep> {
    if !(height_m > 0.0 && height_m.is_finite()) {
        return None;
    }
    let kinv = k.try_inverse()?;
    let m = src.len().min(dst.len());
    let fit = PlaneFit {
        s: src,
        d: dst,
        km: *k,
        kinv,
        np: if normal_known { 6 } else { 8 },
    };
    let np = fit.np;
    let n = 2 * m;
    if n < np {
        // fewer residuals than parameters: no step
        return None;
    }
    let mut sol = init;
    if normal_known {
        // Gauss–Newton on (ω, τ) with the normal fixed, each step halved (up to 8 times)
        // until the sum of squared residuals does not rise, and the iteration ended where none
        // does (from a poor start, e.g. R known and τ = 0, an undamped step can overshoot)
        let mut cost = fit.cost(&sol, b);
        if !cost.is_finite() {
            return None;
        }
        let mut moved_any = false;
        for _ in 0..10 {
            fit.jacobian(&sol, b);
            let inv = normal_inverse(&b.j, np, n)?;
            // the padded entries of Jᵀr are 0, so are the step's
            let full = -(inv * jt_times(&b.j, np, &b.res));
            let mut next = None;
            let mut a = 1.0;
            for _ in 0..8 {
                let step = full * a;
                let trial = sol.perturbed(&step);
                let c = fit.cost(&trial, b);
                if c <= cost {
                    next = Some((trial, c, step.norm()));
                    break;
                }
                a *= 0.5;
            }
            let Some((trial, c, moved)) = next else {
                break;
            };
            sol = trial;
            cost = c;
            moved_any = true;
            if moved < 1e-10 {
                break;
            }
        }
        if !moved_any && init.tau == Vector3::zeros() {
            // from the known rotation and no translation, no step lowered the residuals: the
            // start is not a measurement (a zero step would be stated as one)
            return None;
        }
    }
    // covariance from the inliers' transfer residuals at the solution
    fit.jacobian(&sol, b);
    let sigma2 = b.res.iter().map(|v| v * v).sum::<f64>() / (n as f64 - np as f64).max(1.0);
    let base_r = sol.r_cam0_to_cam1.transpose();
    // ∂y/∂θ over all 8 (the normal's columns for its sensitivity when it is known)
    let mut jy = SMatrix::<f64, 6, 8>::zeros();
    for c in 0..8 {
        let mut th = SVector::<f64, 8>::zeros();
        th[c] = EPS;
        let p = sol.perturbed(&th).output(height_m, &base_r);
        th[c] = -EPS;
        let q = sol.perturbed(&th).output(height_m, &base_r);
        jy.set_column(c, &((p - q) / (2.0 * EPS)));
    }
    // the solved parameters' columns (the others zero: the padded inverse's block is theirs)
    let mut jys = jy;
    for c in np..8 {
        jys.column_mut(c).fill(0.0);
    }
    let mut cov = None;
    let mut cluster_raised = false;
    let mut calib_sens = SMatrix::<f64, 6, 3>::zeros();
    let mut normal_sens = SMatrix::<f64, 6, 2>::zeros();
    if let Some(inv) = normal_inverse(&b.j, np, n) {
        // the pooled residuals' σ²(JᵀJ)⁻¹, raised to cover the cluster-robust one: the smallest
        // upward change that contains both (the positive part of their difference added)
        let mut theta = inv * sigma2;
        if let Some(v) = cluster_robust(src, &b.j, &b.res, np, &inv) {
            let mut d = v - theta;
            // the padded block is neither's: zero, so the decomposition spends nothing on it
            for c in np..8 {
                d.row_mut(c).fill(0.0);
                d.column_mut(c).fill(0.0);
            }
            // a bounded decomposition, and none of a non-finite matrix (nalgebra's unbounded
            // one never ends on NaN)
            let e = d
                .iter()
                .all(|x| x.is_finite())
                .then(|| nalgebra::SymmetricEigen::try_new(d, f64::EPSILON, 100))
                .flatten();
            cluster_raised = e.is_some();
            for (l, c) in e
                .iter()
                .flat_map(|e| e.eigenvalues.iter().zip(e.eigenvectors.column_iter()))
            {
                if *l > 0.0 {
                    theta += c * c.transpose() * *l;
                }
            }
        }
        cov = Some(jys * theta * jys.transpose());
        // the solution follows a change of p: ∂θ/∂p = −(JᵀJ)⁻¹Jᵀ∂r/∂p
        let mut follow =
            |kp: &Matrix3<f64>, kn: &Matrix3<f64>, a: &FloorSolution, c: &FloorSolution| {
                let (Some(ip), Some(inn)) = (kp.try_inverse(), kn.try_inverse()) else {
                    return SVector::<f64, 6>::zeros();
                };
                transfer_px(src, dst, kp, &ip, a, &mut b.s0);
                transfer_px(src, dst, kn, &inn, c, &mut b.s1);
                for (p, q) in b.s0.iter_mut().zip(&b.s1) {
                    *p = (*p - q) / (2.0 * EPS);
                }
                let dth = -(inv * jt_times(&b.j, np, &b.s0));
                jys * dth
            };
        for (col, (row, entry, rel)) in [(0, 0, true), (0, 2, false), (1, 2, false)]
            .into_iter()
            .enumerate()
        {
            let kp = |e: f64| {
                let mut mm = *k;
                if rel {
                    mm[(0, 0)] *= 1.0 + e;
                    mm[(1, 1)] *= 1.0 + e;
                } else {
                    mm[(row, entry)] += e;
                }
                mm
            };
            let v = follow(&kp(EPS), &kp(-EPS), &sol, &sol);
            calib_sens.set_column(col, &v);
        }
        if np == 6 {
            for c in 0..2 {
                let mut th = SVector::<f64, 8>::zeros();
                th[6 + c] = EPS;
                let p = sol.perturbed(&th);
                th[6 + c] = -EPS;
                let q = sol.perturbed(&th);
                let v = follow(k, k, &p, &q) + jy.column(6 + c);
                normal_sens.set_column(c, &v);
            }
        }
    }
    Some(PlaneStep {
        t_cam1_in_cam0_m: sol.t_cam1_in_cam0_m(height_m),
        r_cam1_to_cam0: base_r,
        normal_cam0: sol.normal_cam0,
        inliers: m,
        cov_m2: cov,
        sigma_px: sigma2.sqrt(),
        cluster_raised,
        calib_sens,
        normal_sens,
    })
}

/// The cluster-robust (sandwich) covariance of the floor step's parameters, the points grouped
/// by a 4×4 grid over their bounding box in the earlier image: (JᵀJ)⁻¹·(G/(G−1)·Σ_g s_g·s_gᵀ)·
/// (JᵀJ)⁻¹ with s_g = J_gᵀ·r_g over the residuals of group g. Residuals that share an error
/// within a region of the image (a floor that is not flat there, a wall, the lens) count once
/// per region, not once per point. `None` with fewer than 2 groups.
fn cluster_robust(
    src: &[ImagePoint],
    j: &[f64],
    res: &[f64],
    np: usize,
    inv: &SMatrix<f64, 8, 8>,
) -> Option<SMatrix<f64, 8, 8>> {
    const G: usize = 4;
    let n = res.len();
    let m = n / 2;
    if m == 0 || j.len() < np * n {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &src[..m] {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    let cell = |v: f64, lo: f64, hi: f64| {
        if hi > lo {
            (((v - lo) / (hi - lo) * G as f64) as usize).min(G - 1)
        } else {
            0
        }
    };
    let mut sg = [SVector::<f64, 8>::zeros(); G * G];
    let mut used = [false; G * G];
    for (i, p) in src[..m].iter().enumerate() {
        let g = cell(p[1], y0, y1) * G + cell(p[0], x0, x1);
        used[g] = true;
        for c in 0..np {
            let col = &j[c * n..(c + 1) * n];
            sg[g][c] += col[2 * i] * res[2 * i] + col[2 * i + 1] * res[2 * i + 1];
        }
    }
    let groups = used.iter().filter(|u| **u).count();
    if groups < 2 {
        return None;
    }
    let mut meat = SMatrix::<f64, 8, 8>::zeros();
    for s in &sg {
        meat += s * s.transpose();
    }
    meat *= groups as f64 / (groups as f64 - 1.0);
    // the padded block is zero: `inv` is block-diagonal and `meat` has no padded entries
    Some(inv * meat * inv)
}

/// The decomposition's solution whose normal is nearest `expected` (unit, camera 0), with the
/// cosine between them.
pub fn nearest_floor(
    solutions: &[FloorSolution],
    expected: &Vector3<f64>,
) -> Option<(f64, FloorSolution)> {
    solutions
        .iter()
        .map(|f| (f.normal_cam0.dot(expected), *f))
        .reduce(|a, b| if b.0 > a.0 { b } else { a })
}

/// The floor normals (unit, camera frame) a decomposition allows with the floor below the
/// camera (y down: n_y > 0) and in front of it (n_z ≥ 0); pairs with too little translation
/// (|t/d| < `min_tau`) tell nothing about the normal.
pub fn floor_normal_candidates(solutions: &[FloorSolution], min_tau: f64) -> Vec<Vector3<f64>> {
    solutions
        .iter()
        .filter(|f| f.tau.norm() >= min_tau && f.normal_cam0.y > 0.0 && f.normal_cam0.z >= 0.0)
        .map(|f| f.normal_cam0)
        .collect()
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

/// Type A spread of the steps' 5 dof along the sequence (causal): for a vehicle whose motion
/// changes little from one frame to the next, the consecutive steps' parameters (rotation
/// vector; translation direction in the current step's tangent basis) differ by √2 × each
/// parameter's per-step noise, whatever its cause (calibration, rolling shutter, bad matches).
/// The spread is taken robustly, from the median |difference| over the window (σ = median /
/// 0.6745 for normal noise): a true change of the motion (a turn starting or ending, a stop) is
/// one or two large differences among the window's, which a mean of squares would count as noise
/// for the whole window (measured in the murky pool, SITL: k2 0.986 with the mean of squares,
/// 0.969 with the median; docs/underwater.md).
///
/// Where a step's length is known (the floor step is metric) the translation is differenced
/// as the step itself, L·t across the later step's direction, in metres, and stated for the
/// direction as that over L²: the floor's pixels give a step an error across the track of a
/// few tenths of a millimetre whatever its length, so a stop or a turn on the spot (a step of
/// almost no length, whose direction is that error over nothing) is not read as noise in the
/// steps after it, as the difference of unit directions read it (the pool crawler in clear
/// water with its start known to 1 cm, SITL, 20 flights: k2 0.984 and final-epoch NEES 0.98
/// with unit directions, 0.974 and 2.23 differenced as steps; over 60 flights with the default
/// start the two differ little, 0.952 and 0.946; docs/underwater.md).
/// The essential matrix's steps have no length when they are proposed: they are differenced
/// as unit directions, and only with one another.
#[derive(Clone, Debug)]
pub struct StepSpread {
    prev: Option<SpreadStep>,
    diffs: std::collections::VecDeque<SpreadDiff>,
    /// The step last [proposed](Self::propose_epipolar) and its difference from `prev`, until
    /// it is accepted or discarded.
    pending: Option<(SpreadStep, Option<SpreadDiff>)>,
}

/// One step of a [`StepSpread`]: rotation vector, unit direction, length when known (m).
#[derive(Clone, Copy, Debug)]
struct SpreadStep {
    w: Vector3<f64>,
    t: Vector3<f64>,
    len: Option<f64>,
}

/// The difference of two consecutive steps: the rotation vectors', and the translations'
/// across the later one (metric: both lengths known, m; else unit directions); `metric` says
/// which, `None` when one step's length is known and the other's not (its translation is not
/// compared).
#[derive(Clone, Copy, Debug)]
struct SpreadDiff {
    d: SVector<f64, 5>,
    metric: Option<bool>,
}

impl Default for StepSpread {
    /// An empty sequence, its window allocated up front (none per frame afterwards).
    fn default() -> Self {
        Self {
            prev: None,
            diffs: std::collections::VecDeque::with_capacity(Self::WINDOW),
            pending: None,
        }
    }
}

impl StepSpread {
    /// Differences kept.
    pub const WINDOW: usize = 16;
    /// Differences needed before a spread is stated.
    pub const MIN: usize = 4;

    /// Adds a step; returns the per-parameter variances once `MIN` differences are seen.
    pub fn update(&mut self, st: &EssentialStep) -> Option<SVector<f64, 5>> {
        let v = self.propose(st);
        self.accept();
        v
    }

    /// [`Self::propose_epipolar`] of an essential step (a unit direction: no length).
    pub fn propose(&mut self, st: &EssentialStep) -> Option<SVector<f64, 5>> {
        let (r, t) = st.epipolar();
        self.propose_epipolar(&r, &t, None)
    }

    /// [`Self::update`] for a step in OpenCV's convention: `r` = r_cam0_to_cam1, `t` the unit
    /// t_cam0_to_cam1 (what the floor step gives, converted, so that a sequence mixing floor
    /// steps and the essential matrix's fallback steps is differenced in one convention), `len`
    /// the step's length where it is known, m.
    pub fn update_epipolar(
        &mut self,
        r: &Matrix3<f64>,
        t: &Vector3<f64>,
        len: Option<f64>,
    ) -> Option<SVector<f64, 5>> {
        let v = self.propose_epipolar(r, t, len);
        self.accept();
        v
    }

    /// The per-parameter variances as if the step (OpenCV's convention, as
    /// [`Self::update_epipolar`]) joined the sequence, without joining it: it joins on
    /// [`Self::accept`], so that a step refused afterwards (one the vehicle cannot fly, a
    /// non-finite one) is not counted as the sequence's noise. A later proposal replaces it.
    /// The translation's two variances are of the unit direction whatever `len` is (with a
    /// length, the metric spread over len²); 0 where fewer than `MIN` differences compare.
    pub fn propose_epipolar(
        &mut self,
        r: &Matrix3<f64>,
        t: &Vector3<f64>,
        len: Option<f64>,
    ) -> Option<SVector<f64, 5>> {
        let len = len.filter(|l| *l > 1e-12 && l.is_finite());
        let step = SpreadStep {
            w: Rotation3::from_matrix_unchecked(*r).scaled_axis(),
            t: *t,
            len,
        };
        let d = self.prev.map(|p| {
            let (b1, b2) = tangent_basis(&step.t);
            let (dt, metric) = match (step.len, p.len) {
                (Some(l), Some(pl)) => (step.t * l - p.t * pl, Some(true)),
                (None, None) => (step.t - p.t, Some(false)),
                _ => (Vector3::zeros(), None),
            };
            let dw = step.w - p.w;
            SpreadDiff {
                d: SVector::<f64, 5>::from_column_slice(&[
                    dw.x,
                    dw.y,
                    dw.z,
                    b1.dot(&dt),
                    b2.dot(&dt),
                ]),
                metric,
            }
        });
        self.pending = Some((step, d));
        // the window as it would be: the oldest difference out when it is full
        let drop = usize::from(d.is_some() && self.diffs.len() == Self::WINDOW);
        let m = self.diffs.len() - drop + usize::from(d.is_some());
        if m < Self::MIN {
            return None;
        }
        let kind = Some(step.len.is_some());
        let mut abs = [0.0f64; Self::WINDOW];
        let mut out = SVector::<f64, 5>::zeros();
        for (i, o) in out.iter_mut().enumerate() {
            // the rotation's differences all count; the translation's those of the same kind
            let mut n = 0;
            for x in self.diffs.iter().skip(drop).chain(d.iter()) {
                if i < 3 || x.metric == kind {
                    abs[n] = x.d[i].abs();
                    n += 1;
                }
            }
            if n < Self::MIN {
                continue;
            }
            let v = &mut abs[..n];
            v.sort_unstable_by(f64::total_cmp);
            let med = if n % 2 == 1 {
                v[n / 2]
            } else {
                0.5 * (v[n / 2 - 1] + v[n / 2])
            };
            // a difference of two steps has twice a step's variance
            *o = (med / MEDIAN_ABS_PER_SIGMA).powi(2) / 2.0;
            if i >= 3 {
                if let Some(l) = step.len {
                    *o /= l * l;
                }
            }
        }
        Some(out)
    }

    /// The step last proposed joins the sequence (nothing without one).
    pub fn accept(&mut self) {
        let Some((step, d)) = self.pending.take() else {
            return;
        };
        if let Some(d) = d {
            if self.diffs.len() == Self::WINDOW {
                self.diffs.pop_front();
            }
            self.diffs.push_back(d);
        }
        self.prev = Some(step);
    }

    /// The step last proposed does not join the sequence.
    pub fn discard(&mut self) {
        self.pending = None;
    }

    /// A pair gave no step: the next step is not differenced against the one before the gap
    /// (that difference would span two pairs' change), the differences seen are kept.
    pub fn gap(&mut self) {
        self.prev = None;
        self.pending = None;
    }

    /// Forgets the sequence (a new chain of frames).
    pub fn clear(&mut self) {
        self.prev = None;
        self.diffs.clear();
        self.pending = None;
    }
}

/// The median of |x| for x ~ N(0, σ²), in σ.
const MEDIAN_ABS_PER_SIGMA: f64 = 0.674_489_750_196_081_7;

/// A step covariance raised, parameter by parameter, to at least the sequence's spread.
pub fn with_spread(c: &StepCov, spread: &SVector<f64, 5>) -> StepCov {
    let mut out = *c;
    for i in 0..5 {
        out[(i, i)] += (spread[i] - c[(i, i)]).max(0.0);
    }
    out
}

/// The forward pipeline's run-wide systematic sources, one value for a whole run: the camera's
/// relative focal length, its principal point x and y (px), and the floor normal's two tangent
/// components (rad) where the normal is assumed (a level vehicle on its mount, or the normal a
/// dataset's sequence agrees on) rather than measured per frame by the autopilot.
pub const RUN_SOURCES: usize = 5;

/// The forward pipeline's position covariance and its one owner: the horizontal position
/// (north, east) and the heading, (n, e, ψ).
///
/// - Each step's own covariance is added once (independent between steps).
/// - With the heading measured by the autopilot, a step's heading error is part of that step
///   (it does not carry over); with the heading integrated from VO, the heading error carries
///   into every later step: Σ ← F·Σ·Fᵀ + Q with F = ∂(n, e, ψ)ₖ/∂(n, e, ψ)ₖ₋₁.
/// - The run-wide sources ([`RUN_SOURCES`]: the camera's calibration — relative focal length,
///   principal point x, y — and an assumed floor normal's two tangent components) are one value
///   for the whole run: their sensitivities accumulate linearly and enter once, S·diag(u²)·Sᵀ.
/// - While no step is measured the position grows by the unobserved motion.
///
/// It only grows by outer products and congruences of PSD matrices, so it stays symmetric PSD.
#[derive(Clone, Copy, Debug)]
pub struct ForwardUncertainty {
    /// Independent part, (n, e, ψ), m² / m·rad / rad².
    sigma: Matrix3<f64>,
    /// ∂(n, e, ψ)/∂(the run-wide sources, [`RUN_SOURCES`]).
    calib_sens: SMatrix<f64, 3, RUN_SOURCES>,
    calib_vars: [f64; RUN_SOURCES],
    initial: Matrix3<f64>,
}

impl ForwardUncertainty {
    /// Starts from the initial position uncertainty (`initial`, north/east) with the run-wide
    /// sources' variances (relative focal length², principal point x px², y px², the assumed
    /// normal's two tangent components rad²; 0 for a source that is not one).
    pub fn new(initial: Cov2, calib_vars: [f64; RUN_SOURCES]) -> Self {
        let mut i = Matrix3::zeros();
        i.fixed_view_mut::<2, 2>(0, 0).copy_from(&initial.matrix());
        Self {
            sigma: i,
            calib_sens: SMatrix::zeros(),
            calib_vars,
            initial: i,
        }
    }

    /// Back to the initial uncertainty (a new VO segment).
    pub fn reset(&mut self) {
        self.sigma = self.initial;
        self.calib_sens = SMatrix::zeros();
    }

    /// A step of the horizontal displacement with its covariance `step` (north/east, every
    /// per-step source included, m²) and run-wide sources' sensitivity `calib_ne`, the heading
    /// measured independently at every frame (the autopilot's).
    pub fn add_measured_heading_step(
        &mut self,
        step: &Cov2,
        calib_ne: &SMatrix<f64, 2, RUN_SOURCES>,
    ) {
        let mut q = Matrix3::zeros();
        q.fixed_view_mut::<2, 2>(0, 0).copy_from(&step.matrix());
        self.sigma += q;
        let mut s = self.calib_sens.fixed_view_mut::<2, RUN_SOURCES>(0, 0);
        s += calib_ne;
    }

    /// A step `d_ne_m` (north, east) whose heading change VO measured: the earlier heading's
    /// error turns the step, `q` is the step's own covariance of (Δn, Δe, Δψ) and `calib` its
    /// run-wide sources' sensitivity.
    pub fn add_integrated_heading_step(
        &mut self,
        d_ne_m: &Vector2<f64>,
        q: &Matrix3<f64>,
        calib: &SMatrix<f64, 3, RUN_SOURCES>,
    ) {
        // a heading error δψ turns the step: δd = (−d_e, d_n)·δψ
        let f = Matrix3::new(1.0, 0.0, -d_ne_m.y, 0.0, 1.0, d_ne_m.x, 0.0, 0.0, 1.0);
        let s = f * self.sigma * f.transpose() + q;
        self.sigma = (s + s.transpose()) * 0.5;
        self.calib_sens = f * self.calib_sens + calib;
    }

    /// No step measured over a time in which the integrated heading may have turned by
    /// `sigma_rad` (1σ): the heading is held and its variance grows; later steps carry it.
    pub fn add_unobserved_heading(&mut self, sigma_rad: f64) {
        self.sigma[(2, 2)] += sigma_rad * sigma_rad;
    }

    /// No step measured over a time in which the vehicle may have moved `sigma_m` (1σ, per
    /// horizontal axis).
    pub fn add_unobserved(&mut self, sigma_m: f64) {
        let v = sigma_m * sigma_m;
        self.sigma[(0, 0)] += v;
        self.sigma[(1, 1)] += v;
    }

    /// The stated horizontal covariance: the independent part plus the run-wide sources'.
    pub fn cov_ne(&self) -> Cov2 {
        let s = self
            .calib_sens
            .fixed_view::<2, RUN_SOURCES>(0, 0)
            .into_owned();
        let mut m: Matrix2<f64> = self.sigma.fixed_view::<2, 2>(0, 0).into_owned();
        for (k, v) in self.calib_vars.iter().enumerate() {
            let g = s.column(k);
            m += g * g.transpose() * v.max(0.0);
        }
        Cov2::from_sample(m)
    }

    /// The heading's variance (integrated from VO), rad².
    pub fn var_heading_rad2(&self) -> f64 {
        let g = self.calib_sens.row(2);
        self.sigma[(2, 2)]
            + (0..RUN_SOURCES)
                .map(|k| g[k] * g[k] * self.calib_vars[k].max(0.0))
                .sum::<f64>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A floor step seen by a camera 45° down, 30 m up: the exact correspondences of a known
    /// step give it back with reused buffers, the same on a second call, and no correspondences
    /// are no step (not a panic).
    #[test]
    fn the_floor_step_in_reused_buffers() {
        let h_m = 30.0;
        let t = Vector3::new(0.3, -0.1, 1.0);
        let (k, hm, init) = floor_camera(h_m, &t);
        let (src, dst) = floor_grid(&hm, (10, 40.0, 60.0), (8, 250.0, 30.0), |_, _| [0.0; 2]);
        let mut b = FloorFitBuffers::default();
        let first = refine_floor_step(&mut b, &src, &dst, &k, init, true, h_m).expect("a step");
        assert!(
            (first.t_cam1_in_cam0_m - t).norm() < 1e-6,
            "{}",
            first.t_cam1_in_cam0_m
        );
        let again = refine_floor_step(&mut b, &src, &dst, &k, init, true, h_m).expect("a step");
        assert_eq!(first.t_cam1_in_cam0_m, again.t_cam1_in_cam0_m);
        for known in [true, false] {
            let none = refine_floor_step(&mut b, &[], &[], &k, init, known, h_m);
            assert!(none.is_none(), "{none:?}");
            // two points: four residuals for six or eight parameters
            let none = refine_floor_step(&mut b, &src[..2], &dst[..2], &k, init, known, h_m);
            assert!(none.is_none(), "{none:?}");
        }
    }

    /// From a poor start (the identity and τ = 0, as when the homography's decomposition has
    /// no floor-like solution) with a large true rotation and a few gross outliers, the
    /// Gauss–Newton returns a step that lowered the residuals, or none: never one whose
    /// residuals are as bad as its start's or worse (the undamped loop ended worse in 50 of
    /// these 200 pairs, up to 10⁴×), and not none for most pairs.
    #[test]
    fn the_floor_gauss_newton_never_ends_worse_than_it_started() {
        let h_m = 2.0;
        let mut g = normals(5);
        let mut b = FloorFitBuffers::default();
        fn cost(
            b: &mut FloorFitBuffers,
            s: &[ImagePoint],
            d: &[ImagePoint],
            km: Matrix3<f64>,
            sol: &FloorSolution,
        ) -> f64 {
            let kinv = km.try_inverse().unwrap();
            PlaneFit {
                s,
                d,
                km,
                kinv,
                np: 6,
            }
            .cost(sol, b)
        }
        let (mut worse, mut none) = (0, 0);
        for trial in 0..200 {
            let t = Vector3::new(0.3 * g(), 0.3 * g(), 0.3 * g());
            let (k, _, init) = floor_camera(h_m, &t);
            let r = Rotation3::new(Vector3::new(0.3 * g(), 0.5 * g(), 0.3 * g())).into_inner();
            let n = init.normal_cam0;
            let hm = k * (r - r * t * n.transpose() / h_m) * k.try_inverse().unwrap();
            let (src, mut dst) =
                floor_grid(&hm, (8, 40.0, 80.0), (6, 250.0, 40.0), |_, _| [0.0; 2]);
            for d in dst.iter_mut().take(1 + trial % 6) {
                d[0] += 300.0 * g();
                d[1] += 300.0 * g();
            }
            let Some(st) = refine_floor_step(&mut b, &src, &dst, &k, init, true, h_m) else {
                none += 1;
                continue;
            };
            let end = FloorSolution {
                r_cam0_to_cam1: st.r_cam1_to_cam0.transpose(),
                tau: -(st.r_cam1_to_cam0.transpose() * st.t_cam1_in_cam0_m) / h_m,
                normal_cam0: n,
            };
            let (c0, c1) = (
                cost(&mut b, &src, &dst, k, &init),
                cost(&mut b, &src, &dst, k, &end),
            );
            if c1 >= c0 * (1.0 - 1e-9) || c1.is_nan() {
                worse += 1;
                println!("trial {trial}: start {c0:.3e}, end {c1:.3e}");
            }
        }
        println!("{none} of 200 pairs without a step");
        assert_eq!(worse, 0);
        assert!(none < 20, "{none} of 200 pairs without a step");
    }

    /// A pair without a step while the heading is VO's: the heading is held, its variance
    /// grows by the unobserved yaw rate's, and the next step carries it across the track
    /// (10 m north with 0.1 rad of heading σ: 1 m east); without it nothing would.
    #[test]
    fn a_heading_held_through_a_failed_pair_is_stated_and_turns_the_next_step() {
        let zero = Cov2::from_sigmas(0.0, 0.0);
        let mut u = ForwardUncertainty::new(zero, [0.0; RUN_SOURCES]);
        u.add_unobserved_heading(0.1);
        assert!((u.var_heading_rad2() - 0.01).abs() < 1e-15);
        let step = Vector2::new(10.0, 0.0);
        u.add_integrated_heading_step(&step, &Matrix3::zeros(), &SMatrix::zeros());
        let c = u.cov_ne().matrix();
        assert!(
            c[(0, 0)].abs() < 1e-12 && (c[(1, 1)] - 1.0).abs() < 1e-12,
            "{c}"
        );
        let mut held = ForwardUncertainty::new(zero, [0.0; RUN_SOURCES]);
        held.add_integrated_heading_step(&step, &Matrix3::zeros(), &SMatrix::zeros());
        assert!(held.cov_ne().matrix()[(1, 1)].abs() < 1e-12);
    }

    /// A 640×480 camera (554 px) 45° down, `h_m` above the floor, and its step `t` (camera 0's
    /// axes, no rotation): K, the floor's homography x₁ ∝ K(I − t·nᵀ/h)K⁻¹x₀, and the floor
    /// step's start (no motion, the normal known).
    fn floor_camera(h_m: f64, t: &Vector3<f64>) -> (Matrix3<f64>, Matrix3<f64>, FloorSolution) {
        let k = Matrix3::new(554.0, 0.0, 320.0, 0.0, 554.0, 240.0, 0.0, 0.0, 1.0);
        let c = std::f64::consts::FRAC_1_SQRT_2;
        let n = Vector3::new(0.0, c, c);
        let hm = k * (Matrix3::identity() - t * n.transpose() / h_m) * k.try_inverse().unwrap();
        let init = FloorSolution {
            r_cam0_to_cam1: Matrix3::identity(),
            tau: Vector3::zeros(),
            normal_cam0: n,
        };
        (k, hm, init)
    }

    /// Correspondences of a grid of image points (columns: count, first x, spacing; rows: the
    /// same in y) through the homography `hm`, each later point moved by `err(x, y)`, px.
    fn floor_grid(
        hm: &Matrix3<f64>,
        cols: (u32, f64, f64),
        rows: (u32, f64, f64),
        mut err: impl FnMut(f64, f64) -> [f64; 2],
    ) -> (Vec<ImagePoint>, Vec<ImagePoint>) {
        let (mut src, mut dst) = (Vec::new(), Vec::new());
        for yy in 0..rows.0 {
            for xx in 0..cols.0 {
                let (x, y) = (
                    cols.1 + cols.2 * f64::from(xx),
                    rows.1 + rows.2 * f64::from(yy),
                );
                let q = hm * Vector3::new(x, y, 1.0);
                let e = err(x, y);
                src.push([x, y]);
                dst.push([q.x / q.z + e[0], q.y / q.z + e[1]]);
            }
        }
        (src, dst)
    }

    /// A seeded standard-normal generator for the tests (an LCG and Box–Muller).
    fn normals(seed: u64) -> impl FnMut() -> f64 {
        let mut state = seed;
        let mut uniform = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        move || {
            let (u1, u2) = (uniform(), uniform());
            (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
        }
    }

    /// The floor step's stated covariance against the spread of its estimates over 200 seeded
    /// trials of one step (a camera 45° down, 320 floor points): with independent noise per
    /// point (0.5 px) it states what the trials show, 10–20 % high (error/stated 0.84–0.91: the
    /// larger of two estimates of one variance), and
    /// with an error shared by nearby points (a smooth random field of 0.5 px and ~400 px
    /// wavelength over the image — a lens, a floor that is not flat — plus 0.1 px per point)
    /// the cluster-robust part takes the under-statement from 6.7× (the pooled residuals
    /// alone, measured) to 2.1×: an error correlated over more than the 4×4 regions is still
    /// under-stated, which this test shows rather than hides.
    #[test]
    fn the_floor_step_states_errors_shared_by_regions_of_the_image() {
        let h_m = 2.0;
        let t = Vector3::new(0.02, -0.01, 0.1);
        let (k, hm, init) = floor_camera(h_m, &t);
        let mut b = FloorFitBuffers::default();
        for (shared_px, own_px) in [(0.0, 0.5), (0.5, 0.1)] {
            let mut g = normals(if shared_px > 0.0 { 11 } else { 7 });
            let (mut err2, mut stated2) = (Vector3::<f64>::zeros(), Vector3::<f64>::zeros());
            let trials = 200;
            for _ in 0..trials {
                // the shared field: two plane waves of ~400 px wavelength, random direction
                // and phase, per axis
                let waves: Vec<[f64; 4]> = (0..4)
                    .map(|_| [g(), g(), g() * 3.0, shared_px * g()])
                    .collect();
                let field = |x: f64, y: f64, axis: usize| -> f64 {
                    waves[2 * axis..2 * axis + 2]
                        .iter()
                        .map(|w| {
                            let (a, bb) = (w[0], w[1]);
                            let kk = 2.0 * std::f64::consts::PI / 400.0 / a.hypot(bb).max(1e-9);
                            w[3] * (kk * (a * x + bb * y) + w[2]).sin()
                        })
                        .sum::<f64>()
                };
                let (src, dst) = floor_grid(&hm, (20, 16.0, 32.0), (16, 248.0, 14.0), |x, y| {
                    [field(x, y, 0) + own_px * g(), field(x, y, 1) + own_px * g()]
                });
                let st = refine_floor_step(&mut b, &src, &dst, &k, init, true, h_m).expect("step");
                let cov = st.cov_m2.expect("covariance");
                let e = st.t_cam1_in_cam0_m - t;
                for i in 0..3 {
                    err2[i] += e[i] * e[i];
                    stated2[i] += cov[(i, i)];
                }
            }
            // independent noise: honest; the shared field: under-stated less than 3× (6.7×
            // without the cluster-robust part)
            let band = if shared_px > 0.0 {
                0.6..=3.0
            } else {
                0.75..=1.15
            };
            for i in 0..3 {
                let ratio = (err2[i] / stated2[i]).sqrt();
                println!(
                    "shared {shared_px} px, own {own_px} px, axis {i}: error/stated {ratio:.2}"
                );
                assert!(
                    band.contains(&ratio),
                    "axis {i}: RMS error {:.2e} m, stated {:.2e} m (shared {shared_px} px)",
                    (err2[i] / f64::from(trials)).sqrt(),
                    (stated2[i] / f64::from(trials)).sqrt()
                );
            }
        }
    }

    /// Identical steps have no spread; steps whose translation direction alternates ±a about
    /// a constant one give (2a / 0.6745)² / 2 (every difference is 2a: the median |difference|
    /// read as that of normal noise), and the rotation's stays zero.
    #[test]
    fn step_spread_measures_the_jitter_of_consecutive_steps() {
        let mut sp = StepSpread::default();
        let base = EssentialStep {
            r_cam1_to_cam0: Matrix3::identity(),
            t_cam1_in_cam0_unit: Vector3::z(),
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
                t_cam1_in_cam0_unit: Vector3::new(s, 0.0, 1.0).normalize(),
                ..base
            };
            last = sp.update(&st);
        }
        let v = last.expect("spread");
        let tangent = v[3] + v[4];
        let expected = (2.0 * a / MEDIAN_ABS_PER_SIGMA).powi(2) / 2.0;
        assert!((tangent / expected - 1.0).abs() < 0.05, "spread {v:?}");
        assert!(v[0] + v[1] + v[2] < 1e-15);
    }

    /// Across a failed pair no difference is formed: with constant steps before a gap and a
    /// different constant after it (the motion changed while no step was measured), only the
    /// differences within each run are kept, not the one across the change.
    #[test]
    fn step_spread_does_not_difference_across_a_gap() {
        let st = |x: f64| EssentialStep {
            r_cam1_to_cam0: Matrix3::identity(),
            t_cam1_in_cam0_unit: Vector3::new(x, 0.0, 1.0).normalize(),
            inliers: 100,
            clipped: false,
        };
        for gap in [true, false] {
            let mut sp = StepSpread::default();
            for _ in 0..4 {
                sp.update(&st(0.0));
            }
            if gap {
                sp.gap();
            }
            let mut last = None;
            for _ in 0..3 {
                last = sp.update(&st(0.2));
            }
            // 3 differences before and 2 after the gap, all zero; without it a sixth, across
            // the change (the median still reads 0 with one such difference in six)
            assert!(last.expect("spread").norm() < 1e-15, "gap {gap}");
            assert_eq!(sp.diffs.len(), if gap { 5 } else { 6 }, "gap {gap}");
            let across = sp.diffs.iter().filter(|d| d.d.norm() > 1e-12).count();
            assert_eq!(across, usize::from(!gap), "gap {gap}");
        }
    }

    /// A step proposed and then refused (discarded, or replaced by the next proposal before
    /// it was accepted) does not join the sequence: the spreads that follow are those of the
    /// sequence without it, where one that joined would have shifted every window it is in.
    #[test]
    fn a_refused_step_does_not_join_the_spread() {
        let mut normal = normals(0x9e37_79b9_7f4a_7c15);
        let step = |x: f64| EssentialStep {
            r_cam1_to_cam0: Matrix3::identity(),
            t_cam1_in_cam0_unit: Vector3::new(x, 0.0, 1.0).normalize(),
            inliers: 100,
            clipped: false,
        };
        let xs: Vec<f64> = (0..40).map(|_| 0.01 * normal()).collect();
        let (mut kept, mut plain) = (StepSpread::default(), StepSpread::default());
        for x in &xs[..12] {
            assert_eq!(kept.update(&step(*x)), plain.update(&step(*x)));
        }
        let mut joined = kept.clone();
        let outlier = step(0.5);
        joined.update(&outlier);
        kept.propose(&outlier);
        kept.discard();
        kept.propose(&outlier);
        // the next proposal replaces the outlier's, and it is the one accepted
        let (mut same, mut moved) = (true, false);
        for x in &xs[12..] {
            let a = kept.propose(&step(*x));
            kept.accept();
            let b = plain.update(&step(*x));
            same &= a == b;
            moved |= joined.update(&step(*x)) != b;
        }
        assert!(same, "a refused step changed the spread");
        assert!(
            moved,
            "the test's outlier moves no spread: it tests nothing"
        );
    }

    /// Steps with white noise of σ on the heading's rotation: the spread, averaged over the
    /// sequence, is σ² (to the estimator's small bias at 16 differences); a turn starting (the
    /// rotation per step jumping from 0 to 5° and staying there) leaves it near σ² in every
    /// window, where the mean of squares would read the jump as noise.
    #[test]
    fn step_spread_is_the_noise_and_ignores_a_turn_starting() {
        let mut normal = normals(0x2545_f491_4f6c_dd1d);
        let sigma = 0.002; // rad per step
        let step = |yaw: f64| EssentialStep {
            r_cam1_to_cam0: *Rotation3::from_axis_angle(&Vector3::y_axis(), yaw).matrix(),
            t_cam1_in_cam0_unit: Vector3::z(),
            inliers: 100,
            clipped: false,
        };
        let mut sp = StepSpread::default();
        let (mut sum, mut n) = (0.0, 0);
        for _ in 0..4000 {
            if let Some(v) = sp.update(&step(sigma * normal())) {
                sum += v[1];
                n += 1;
            }
        }
        let mean = sum / f64::from(n);
        assert!(
            (mean / (sigma * sigma) - 1.0).abs() < 0.15,
            "{mean} vs {}",
            sigma * sigma
        );
        // a turn starts: 20 steps at 0, then 5° per step, each with the noise
        let mut sp = StepSpread::default();
        let turn = 5f64.to_radians();
        let mut worst: f64 = 0.0;
        for i in 0..40 {
            let yaw = if i < 20 { 0.0 } else { turn } + sigma * normal();
            if let Some(v) = sp.update(&step(yaw)) {
                worst = worst.max(v[1]);
            }
        }
        // the jump alone would be a mean of squares of turn²/16/2 per window: 60× σ²
        assert!(worst < 4.0 * sigma * sigma, "{worst} vs {}", sigma * sigma);
    }

    /// A crawler driving straight (3 cm steps, 0.3 mm of noise across the track), stopping
    /// and turning on the spot for 12 steps (steps of 0.1 mm whose direction is their noise),
    /// then driving on: with the steps' lengths the spread of the direction on the leg after
    /// the stop is the driving noise's; differenced as unit directions, the stop's random
    /// directions fill the window and state the next leg's direction many times too loosely.
    #[test]
    fn a_stop_does_not_loosen_the_direction_of_the_steps_after_it() {
        let mut normal = normals(0x5851_f42d_4c95_7f2d);
        let (noise_m, drive_m, stop_m) = (3e-4, 0.03, 1e-4);
        let mut steps = Vec::new();
        for i in 0..60 {
            let stopped = (20..32).contains(&i);
            let len = if stopped { stop_m } else { drive_m };
            // the step's error across the track is the floor's pixels', whatever its length
            let t = Vector3::new(normal() * noise_m, normal() * noise_m, len);
            steps.push((t.normalize(), t.norm()));
        }
        let (mut metric, mut unit) = (StepSpread::default(), StepSpread::default());
        let (mut worst_metric, mut worst_unit): (f64, f64) = (0.0, 0.0);
        for (i, (t, len)) in steps.iter().enumerate() {
            let m = metric.update_epipolar(&Matrix3::identity(), t, Some(*len));
            let u = unit.update_epipolar(&Matrix3::identity(), t, None);
            if (32..48).contains(&i) {
                // the direction's variance in metres across the track, on the leg after
                let across =
                    |v: Option<SVector<f64, 5>>| v.map_or(0.0, |v| (v[3] + v[4]) / 2.0 * len * len);
                worst_metric = worst_metric.max(across(m));
                worst_unit = worst_unit.max(across(u));
            }
        }
        let noise2 = noise_m * noise_m;
        assert!(
            worst_metric < 3.0 * noise2,
            "metric: {worst_metric:e} vs {noise2:e}"
        );
        assert!(
            worst_unit > 10.0 * noise2,
            "unit directions are not loosened by the stop: the test tests nothing ({worst_unit:e})"
        );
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

    /// Eq 2.21 clips only rotations beyond the limit, and the step's conversion from OpenCV's
    /// convention puts the later camera where it is.
    #[test]
    fn essential_step_conversion_and_clip() {
        let r = Rotation3::from_euler_angles(0.0, 0.1, 0.2).into_inner();
        let (c, clipped) = clip_euler(&r, 40.0);
        assert!(!clipped && (c - r).norm() < 1e-12);
        let big = Rotation3::from_euler_angles(0.0, 0.0, 1.2).into_inner();
        let (c, clipped) = clip_euler(&big, 40.0);
        let yaw = Rotation3::from_matrix_unchecked(c).euler_angles().2;
        assert!(clipped && (yaw - 40f64.to_radians()).abs() < 1e-9);
        // camera 1 one metre along camera 0's z, not rotated: x₁ = x₀ − (0, 0, 1)
        let st = EssentialStep::from_recover_pose(&Matrix3::identity(), &-Vector3::z(), 50, 40.0);
        assert!((st.t_cam1_in_cam0_unit - Vector3::z()).norm() < 1e-12);
        // a clipped step is still a consistent pair: OpenCV's t comes back with the clipped R
        let t_cv = Vector3::new(0.3, -0.1, 0.9).normalize();
        let st = EssentialStep::from_recover_pose(&big, &t_cv, 50, 40.0);
        assert!(st.clipped);
        let (r_back, t_back) = st.epipolar();
        // (a pure yaw: clipping its inverse and inverting back is clipping it)
        assert!((r_back - c).norm() < 1e-9);
        assert!((t_back - t_cv).norm() < 1e-12, "{t_back} vs {t_cv}");
    }

    /// With the heading integrated, a heading error made early turns every later step: the
    /// cross-track variance after two 1 m steps north with σψ on the first is (1 m · σψ)².
    #[test]
    fn integrated_heading_error_carries_over() {
        let mut u = ForwardUncertainty::new(Cov2::zero(), [0.0; RUN_SOURCES]);
        let d = Vector2::new(1.0, 0.0);
        let q = Matrix3::from_diagonal(&Vector3::new(0.0, 0.0, 0.01));
        u.add_integrated_heading_step(&d, &q, &SMatrix::zeros());
        u.add_integrated_heading_step(&d, &Matrix3::zeros(), &SMatrix::zeros());
        assert!((u.cov_ne().var_e_m2() - 0.01).abs() < 1e-12);
        assert!((u.var_heading_rad2() - 0.01).abs() < 1e-12);
        let mut m = ForwardUncertainty::new(Cov2::from_sigmas(0.1, 0.1), [0.0; RUN_SOURCES]);
        m.add_measured_heading_step(&Cov2::from_sigmas(0.3, 0.4), &SMatrix::zeros());
        assert!((m.cov_ne().var_n_m2() - 0.1).abs() < 1e-12);
        m.reset();
        assert!((m.cov_ne().var_e_m2() - 0.01).abs() < 1e-12);
    }
}
