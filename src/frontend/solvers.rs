//! The OpenCV solvers of the forward/oblique pipeline behind plain structs: the essential
//! matrix (RANSAC/USAC + `recoverPose`), the floor's homography and its decompositions
//! (`findHomography` + `decomposeHomographyMat`), keypoint undistortion. What they find goes to
//! the OpenCV-free model in [`crate::core::forward`].

use crate::core::forward::{
    nearest_floor, refine_floor_step, EssentialStep, FloorFitBuffers, FloorSolution, ImagePoint,
    PlaneStep,
};
use nalgebra::{Matrix3, Vector3};
use opencv::core::{self as cvcore, Mat, Point2f, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};

/// Robust estimator for the essential matrix.
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum RobustKind {
    /// OpenCV's USAC_DEFAULT (default: the same accuracy on SUBVO at a sixth of RANSAC's time).
    #[default]
    Usac,
    /// Plain RANSAC (the thesis's; OpenCV 4.6 runs all 1000 iterations of the 5-point solver at
    /// low inlier ratios).
    Ransac,
}

impl RobustKind {
    /// The OpenCV method flag.
    pub fn method(self) -> i32 {
        match self {
            RobustKind::Usac => calib3d::USAC_DEFAULT,
            RobustKind::Ransac => calib3d::RANSAC,
        }
    }
}

/// Minimum correspondences and inliers for either solver.
pub const MIN_POINTS: usize = 8;
/// RANSAC threshold of the floor homography, px.
pub const FLOOR_RANSAC_PX: f64 = 2.0;
/// A decomposition's normal must be within ~25° (cos > 0.9) of the expected floor normal.
pub const FLOOR_NORMAL_MIN_COS: f64 = 0.9;

/// A 3×3 `CV_64F` matrix as nalgebra's.
///
/// # Errors
/// A Mat that is not 3×3 `CV_64F`.
pub fn mat3(m: &Mat) -> opencv::Result<Matrix3<f64>> {
    let mut out = Matrix3::zeros();
    for i in 0..3 {
        for j in 0..3 {
            out[(i, j)] = *m.at_2d::<f64>(i as i32, j as i32)?;
        }
    }
    Ok(out)
}

/// A 3-element `CV_64F` vector as nalgebra's.
///
/// # Errors
/// A Mat with fewer than 3 `CV_64F` elements.
pub fn vec3(m: &Mat) -> opencv::Result<Vector3<f64>> {
    Ok(Vector3::new(
        *m.at::<f64>(0)?,
        *m.at::<f64>(1)?,
        *m.at::<f64>(2)?,
    ))
}

/// nalgebra's 3×3 as a `CV_64F` Mat.
///
/// # Errors
/// OpenCV allocation errors.
pub fn mat_of(k: &Matrix3<f64>) -> opencv::Result<Mat> {
    let rows: [[f64; 3]; 3] = [
        [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
        [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
        [k[(2, 0)], k[(2, 1)], k[(2, 2)]],
    ];
    Mat::from_slice_2d(&rows)
}

/// OpenCV points as the model's [`ImagePoint`]s (into a buffer the caller keeps).
pub fn image_points(v: &Vector<Point2f>, out: &mut Vec<ImagePoint>) {
    out.clear();
    out.extend(v.iter().map(|p| [f64::from(p.x), f64::from(p.y)]));
}

/// Relative pose from correspondences by the essential matrix (`method`, threshold `tau_px`)
/// and `recoverPose`, Euler angles clipped to ±`clip_deg` (eq 2.21).
///
/// # Errors
/// OpenCV errors; `Ok(None)` when there is no usable solution.
pub fn essential_step(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &Matrix3<f64>,
    tau_px: f64,
    clip_deg: f64,
    robust: RobustKind,
) -> opencv::Result<Option<EssentialStep>> {
    if src.len() < MIN_POINTS {
        return Ok(None);
    }
    let km = mat_of(k)?;
    let mut mask = Mat::default();
    let e = calib3d::find_essential_mat(
        src,
        dst,
        &km,
        robust.method(),
        0.999,
        tau_px,
        1000,
        &mut mask,
    )?;
    if e.rows() != 3 || e.cols() != 3 {
        return Ok(None);
    }
    let (mut r, mut t) = (Mat::default(), Mat::default());
    let inl = calib3d::recover_pose_estimated(&e, src, dst, &km, &mut r, &mut t, &mut mask)?;
    if inl < MIN_POINTS as i32 {
        return Ok(None);
    }
    Ok(Some(EssentialStep::from_recover_pose(
        &mat3(&r)?,
        &vec3(&t)?,
        inl as usize,
        clip_deg,
    )))
}

/// The floor's homography between two frames (RANSAC, [`FLOOR_RANSAC_PX`]) and its
/// decompositions.
#[derive(Clone, Debug)]
pub struct FloorHomography {
    /// The inlier correspondences.
    pub src: Vec<ImagePoint>,
    pub dst: Vec<ImagePoint>,
    /// The homography (src → dst, pixels).
    pub h: Matrix3<f64>,
    pub solutions: Vec<FloorSolution>,
}

/// Finds the floor's homography (at least [`MIN_POINTS`] inliers) and decomposes it.
///
/// # Errors
/// OpenCV errors.
pub fn floor_homography(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &Matrix3<f64>,
) -> opencv::Result<Option<FloorHomography>> {
    let mut fh = FloorHomography::empty();
    Ok(floor_homography_into(src, dst, k, &mut fh)?.then_some(fh))
}

impl FloorHomography {
    /// No inliers, no solutions (a buffer for [`floor_homography_into`]).
    pub fn empty() -> Self {
        Self {
            src: Vec::new(),
            dst: Vec::new(),
            h: Matrix3::zeros(),
            solutions: Vec::new(),
        }
    }
}

/// [`floor_homography`] into `fh`'s buffers (reused: no Rust heap allocation while the points
/// fit their capacity); false when there is none (`fh` then holds no inliers).
///
/// # Errors
/// OpenCV errors.
pub fn floor_homography_into(
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &Matrix3<f64>,
    fh: &mut FloorHomography,
) -> opencv::Result<bool> {
    fh.src.clear();
    fh.dst.clear();
    fh.solutions.clear();
    if src.len() < MIN_POINTS {
        return Ok(false);
    }
    let mut mask = Mat::default();
    let h = calib3d::find_homography(src, dst, &mut mask, calib3d::RANSAC, FLOOR_RANSAC_PX)?;
    if h.rows() != 3 || h.cols() != 3 || (cvcore::count_non_zero(&mask)? as usize) < MIN_POINTS {
        return Ok(false);
    }
    let km = mat_of(k)?;
    let (mut rs, mut ts, mut ns) = (
        Vector::<Mat>::new(),
        Vector::<Mat>::new(),
        Vector::<Mat>::new(),
    );
    let n = calib3d::decompose_homography_mat(&h, &km, &mut rs, &mut ts, &mut ns)?;
    for i in 0..n.max(0) as usize {
        fh.solutions.push(FloorSolution {
            r_cam0_to_cam1: mat3(&rs.get(i)?)?,
            tau: vec3(&ts.get(i)?)?,
            normal_cam0: vec3(&ns.get(i)?)?.normalize(),
        });
    }
    for i in 0..src.len() {
        if *mask.at::<u8>(i as i32)? != 0 {
            let (p, q) = (src.get(i)?, dst.get(i)?);
            fh.src.push([f64::from(p.x), f64::from(p.y)]);
            fh.dst.push([f64::from(q.x), f64::from(q.y)]);
        }
    }
    fh.h = mat3(&h)?;
    Ok(true)
}

/// Reused buffers of [`plane_step`] and [`plane_scale`]: the floor homography's inliers
/// and the Gauss–Newton's residuals and Jacobian.
pub struct FloorWork {
    fh: FloorHomography,
    /// `fh` holds the last measured pair's homography.
    measured: bool,
    fit: FloorFitBuffers,
}

impl Default for FloorWork {
    fn default() -> Self {
        Self::with_capacity(0)
    }
}

impl FloorWork {
    /// Buffers for up to `points` correspondences (a tracker's feature count): no Rust heap
    /// allocation per frame while a pair's points fit.
    pub fn with_capacity(points: usize) -> Self {
        let mut fh = FloorHomography::empty();
        fh.src.reserve(points);
        fh.dst.reserve(points);
        // decomposeHomographyMat gives at most 4 solutions
        fh.solutions.reserve(4);
        Self {
            fh,
            measured: false,
            fit: FloorFitBuffers::with_capacity(points),
        }
    }
}

/// The floor's step between two frames.
///
/// The floor's homography selects the inliers. With `known_rotation` (x₁ = R·x₀, e.g. from the
/// autopilot's attitude), the floor normal `normal_cam0` (unit, earlier camera frame, pointing
/// at the floor) is taken as known and only the rotation and τ are solved, by Gauss–Newton from
/// the decomposition's solution nearest that normal or, when there is none (a hovering camera
/// makes the normal unobservable), from `known_rotation` and τ = 0. Without it, the
/// decomposition's solution whose normal is nearest `normal_cam0` is taken as it is (normal
/// within ~25° of the expected one, else `None`). The perpendicular distance to the floor is
/// `height_m`. The buffers `w` are reused between calls (OpenCV's own buffers aside, no heap
/// allocation while the points fit their capacity).
///
/// # Errors
/// OpenCV errors.
pub fn plane_step(
    w: &mut FloorWork,
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &Matrix3<f64>,
    normal_cam0: &Vector3<f64>,
    height_m: f64,
    known_rotation: Option<&Matrix3<f64>>,
) -> opencv::Result<Option<PlaneStep>> {
    if !(height_m > 0.0 && height_m.is_finite()) {
        return Ok(None);
    }
    w.measure(src, dst, k)?;
    Ok(w.step(k, normal_cam0, height_m, known_rotation))
}

/// The step length of [`plane_step`] without a known rotation (the pair's own floor normal
/// nearest `normal_cam0`) and that normal.
///
/// # Errors
/// OpenCV errors.
pub fn plane_scale(
    w: &mut FloorWork,
    src: &Vector<Point2f>,
    dst: &Vector<Point2f>,
    k: &Matrix3<f64>,
    normal_cam0: &Vector3<f64>,
    height_m: f64,
) -> opencv::Result<Option<(f64, Vector3<f64>)>> {
    w.measure(src, dst, k)?;
    Ok(w.scale(k, normal_cam0, height_m))
}

impl FloorWork {
    /// The floor's homography of a pair and its decompositions into the buffers ([`FloorWork::step`]
    /// and [`FloorWork::scale`] read them, any number of times); false when there is none.
    ///
    /// # Errors
    /// OpenCV errors.
    pub fn measure(
        &mut self,
        src: &Vector<Point2f>,
        dst: &Vector<Point2f>,
        k: &Matrix3<f64>,
    ) -> opencv::Result<bool> {
        // not measured until it is (an OpenCV error below leaves no earlier pair's flag)
        self.measured = false;
        self.measured = floor_homography_into(src, dst, k, &mut self.fh)?;
        Ok(self.measured)
    }

    /// No pair measured (a step or scale is then `None`).
    pub fn forget(&mut self) {
        self.measured = false;
    }

    /// [`plane_step`] of the pair last [measured](FloorWork::measure).
    pub fn step(
        &mut self,
        k: &Matrix3<f64>,
        normal_cam0: &Vector3<f64>,
        height_m: f64,
        known_rotation: Option<&Matrix3<f64>>,
    ) -> Option<PlaneStep> {
        if !(self.measured && height_m > 0.0 && height_m.is_finite()) {
            return None;
        }
        let fh = &self.fh;
        // the floor must be recognisably the floor, on the expected side
        let plausible =
            nearest_floor(&fh.solutions, normal_cam0).filter(|b| b.0 > FLOOR_NORMAL_MIN_COS);
        let init = match (plausible, known_rotation) {
            (Some((_, f)), Some(_)) => FloorSolution {
                normal_cam0: *normal_cam0,
                ..f
            },
            (None, Some(r0)) => FloorSolution {
                r_cam0_to_cam1: *r0,
                tau: Vector3::zeros(),
                normal_cam0: *normal_cam0,
            },
            (Some((_, f)), None) => f,
            (None, None) => return None,
        };
        refine_floor_step(
            &mut self.fit,
            &fh.src,
            &fh.dst,
            k,
            init,
            known_rotation.is_some(),
            height_m,
        )
    }

    /// [`plane_scale`] of the pair last [measured](FloorWork::measure).
    pub fn scale(
        &mut self,
        k: &Matrix3<f64>,
        normal_cam0: &Vector3<f64>,
        height_m: f64,
    ) -> Option<(f64, Vector3<f64>)> {
        self.step(k, normal_cam0, height_m, None)
            .map(|p| (p.t_cam1_in_cam0_m.norm(), p.normal_cam0))
    }
}

/// Eq 2.17: RGB → LAB, histogram equalisation of L, back to RGB, red channel 0.75·I + 50.
#[derive(Default)]
pub struct UnderwaterPreprocess {
    lab: Mat,
    ch: Vector<Mat>,
    eq: Mat,
    red: Mat,
}

impl super::Preprocess for UnderwaterPreprocess {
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
        r.convert_to(&mut self.red, cvcore::CV_8U, 0.75, 50.0)?;
        self.ch.set(2, self.red.clone())?;
        cvcore::merge(&self.ch, dst)
    }
}
