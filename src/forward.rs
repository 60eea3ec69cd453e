//! The forward/oblique camera VO of `vouch run` (`model = "essential"`, thesis 2.3.3).
//!
//! Over a flat floor (`scale = "floor"`, default) the floor's homography between consecutive
//! frames, solved for rotation and t/d with the floor normal the autopilot's attitude predicts
//! and scaled by the rangefinder's height, gives the whole metric step
//! ([`crate::underwater::plane_step`]). The
//! essential matrix is not used there: for a planar scene E is two-fold ambiguous, and on
//! rendered oblique frames its translation direction was off by more than 10° in 11 of 19 steps
//! (`tests/forward.rs`). E (RANSAC/USAC, recoverPose, rotation clipped per eq 2.21) gives the
//! direction when no floor is found, or always with `scale = "speed"` (step = speed × Δt:
//! a scene that is not a floor). The autopilot's attitude at the earlier frame turns the step
//! (camera frame) into north/east.
//!
//! Covariance of each step, first order, every term from the data or a configured datasheet
//! value: the floor step's 6-dof Gauss–Newton covariance from the inliers' transfer residuals
//! (or E's 5-dof one from the Sampson residuals, [`crate::underwater::step_covariance`]); the
//! height's u_d (the step scales with it); the step length's u for a configured speed, or the
//! unobserved-motion σ when a floor step failed; roll, pitch and yaw turning the step; the
//! camera's calibration (focal length, principal point) as systematic sources of the run, whose
//! sensitivities accumulate linearly.

use crate::config::{Config, EssentialConfig, RobustKind, StepScale};
use crate::core::{Cov2, FrameInput, Intrinsics, Mount, NoEstimate, StepOutput, StepStatus};
use crate::frontend::{FrameOutcome, FrontEnd, FrontEndError};
use crate::underwater::{
    direction_jacobian, essential_frontend, essential_step, plane_step, step_covariance,
    UnderwaterPreprocess,
};
use nalgebra::{Matrix2, Matrix3, SMatrix, Vector2, Vector3};
use opencv::core::{Mat, Point2f, Vector};
use opencv::prelude::*;

/// What the forward tracker did over a run.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct ForwardStats {
    pub steps: u64,
    /// Pairs without an essential matrix (too few matches or inliers).
    pub no_essential: u64,
    /// Pairs without a plausible floor homography: the step length was not measured (the
    /// step takes the recent speed, with the unobserved-motion uncertainty).
    pub no_floor: u64,
    /// Steps whose direction had no covariance (singular normal matrix).
    pub no_direction_cov: u64,
}

#[derive(Clone, Copy)]
struct Prev {
    t_us: u64,
    sensors: FrameInput,
}

/// Essential-matrix VO with a NED output and its covariance.
pub struct EssentialTracker {
    fe: FrontEnd,
    cfg: EssentialConfig,
    k: [[f64; 3]; 3],
    undistort: Option<(Mat, Mat)>,
    tau_px: f64,
    method: i32,
    mount: Mount,
    var_att: [f64; 3],
    u_depth_m: f64,
    u_focal_rel: f64,
    u_principal_px: f64,
    unobserved_speed_sigma_m_s: f64,
    prev: Option<Prev>,
    pos_ne_m: Vector2<f64>,
    /// Independent part of the position covariance.
    cov: Cov2,
    /// The start's (u_x0, u_y0).
    initial: Cov2,
    /// ∂(north, east)/∂(relative focal error, principal point x, y px), accumulated over the
    /// run (the calibration is one value for the whole run).
    calib_sens: SMatrix<f64, 2, 3>,
    reset_counter: u32,
    last_speed_m_s: Option<f64>,
    src_u: Vector<Point2f>,
    dst_u: Vector<Point2f>,
    stats: ForwardStats,
}

impl EssentialTracker {
    /// A tracker for frames of the configured camera (`intr`), starting at `start_ne_m`.
    ///
    /// # Errors
    /// A front-end setting OpenCV rejects.
    pub fn new(cfg: &Config, intr: &Intrinsics, start_ne_m: Vector2<f64>) -> Result<Self, String> {
        let e = cfg.essential.clone();
        let detect_scale = if e.detect_width_px > 0 && e.detect_width_px < intr.width_px {
            f64::from(e.detect_width_px) / f64::from(intr.width_px)
        } else {
            1.0
        };
        let mut fe = FrontEnd::new(
            essential_frontend(
                e.detector,
                e.max_features,
                e.ratio_test,
                detect_scale,
                e.mask_rect,
            ),
            None,
        )
        .map_err(|er| er.to_string())?;
        if e.preprocess {
            fe.set_preprocess(Box::new(UnderwaterPreprocess::default()));
        }
        let k = [
            [intr.focal_px, 0.0, intr.cx_px],
            [0.0, intr.focal_px, intr.cy_px],
            [0.0, 0.0, 1.0],
        ];
        let undistort = match cfg.undistort(intr) {
            Some(u) => Some((
                Mat::from_slice_2d(&u.k).map_err(|er| er.to_string())?,
                Mat::from_slice(&u.dist)
                    .and_then(|m| m.try_clone())
                    .map_err(|er| er.to_string())?,
            )),
            None => None,
        };
        let u = cfg.uncertainty_model();
        let initial = Cov2::from_sigmas(u.sigmas.u_x0_m, u.sigmas.u_y0_m);
        Ok(Self {
            fe,
            tau_px: e.ransac_threshold_px / detect_scale,
            method: match e.robust {
                RobustKind::Usac => opencv::calib3d::USAC_DEFAULT,
                RobustKind::Ransac => opencv::calib3d::RANSAC,
            },
            cfg: e,
            k,
            undistort,
            mount: cfg.mount(),
            var_att: [
                u.sigmas.u_roll_rad.powi(2),
                u.sigmas.u_pitch_rad.powi(2),
                u.sigmas.u_yaw_rad.powi(2),
            ],
            u_depth_m: u.sigmas.u_depth_m,
            u_focal_rel: u.sigmas.u_focal_rel,
            u_principal_px: u.sigmas.u_principal_px,
            unobserved_speed_sigma_m_s: u.unobserved_speed_sigma_m_s,
            prev: None,
            pos_ne_m: start_ne_m,
            cov: initial,
            initial,
            calib_sens: SMatrix::zeros(),
            reset_counter: 0,
            last_speed_m_s: None,
            src_u: Vector::new(),
            dst_u: Vector::new(),
            stats: ForwardStats::default(),
        })
    }

    pub fn stats(&self) -> ForwardStats {
        self.stats
    }

    pub fn position_ne_m(&self) -> Vector2<f64> {
        self.pos_ne_m
    }

    /// Re-initialises at `start_ne_m` with the initial uncertainty (a new VO segment;
    /// reset_counter + 1).
    pub fn restart(&mut self, start_ne_m: Vector2<f64>) {
        self.pos_ne_m = start_ne_m;
        self.cov = self.initial;
        self.calib_sens = SMatrix::zeros();
        self.reset_counter += 1;
        self.interrupt();
    }

    /// Forgets the frames (sensor gap, camera stall); the estimate and covariance are kept.
    pub fn interrupt(&mut self) {
        self.fe.reset();
        self.prev = None;
    }

    /// The stated position covariance now: independent part plus the calibration's.
    pub fn covariance(&self) -> Cov2 {
        let mut c = self.cov;
        c.add_jdj(
            &self.calib_sens,
            &[
                self.u_focal_rel.powi(2),
                self.u_principal_px.powi(2),
                self.u_principal_px.powi(2),
            ],
        );
        c
    }

    fn output(
        &self,
        t_us: u64,
        status: StepStatus,
        d: Vector2<f64>,
        dc: Cov2,
        n: usize,
    ) -> StepOutput {
        StepOutput {
            t_us,
            pos_ne_m: self.pos_ne_m,
            cov: self.covariance(),
            displacement_ne_m: d,
            displacement_cov: dc,
            status,
            inliers: n,
            reset_counter: self.reset_counter,
        }
    }

    /// No step measured: the position is held and its covariance grows by the unobserved
    /// motion over `dt_s`.
    fn no_estimate(&mut self, t_us: u64, dt_s: f64, why: NoEstimate) -> StepOutput {
        let s = self.unobserved_speed_sigma_m_s * dt_s;
        let grow = Cov2::from_sigmas(s, s);
        self.cov.add(&grow);
        self.output(t_us, StepStatus::NoEstimate(why), Vector2::zeros(), grow, 0)
    }

    /// One frame with the attitude and height at its capture time `t_us`. `None` for the first
    /// frame of a chain.
    ///
    /// # Errors
    /// OpenCV failures (bad images are no-estimates).
    pub fn process(
        &mut self,
        t_us: u64,
        img: &Mat,
        sensors: FrameInput,
    ) -> Result<Option<StepOutput>, FrontEndError> {
        let outcome = self.fe.push_frame(img)?;
        let Some(prev) = self.prev else {
            if !matches!(outcome, FrameOutcome::NoEstimate { usable: false, .. }) {
                self.prev = Some(Prev { t_us, sensors });
            }
            return Ok(None);
        };
        let dt_s = t_us.saturating_sub(prev.t_us) as f64 * 1e-6;
        let matched = match outcome {
            FrameOutcome::Pair { .. } => Ok(()),
            FrameOutcome::First { .. } => {
                // the front end started a new chain: so do we
                self.prev = Some(Prev { t_us, sensors });
                return Ok(None);
            }
            // the matches exist; only the front end's ground-plane homography failed
            FrameOutcome::NoEstimate {
                reason: NoEstimate::DegenerateHomography | NoEstimate::TooFewInliers,
                ..
            } => Ok(()),
            FrameOutcome::NoEstimate { reason, usable, .. } => {
                if usable {
                    self.prev = Some(Prev { t_us, sensors });
                }
                Err(reason)
            }
        };
        if let Err(why) = matched {
            return Ok(Some(self.no_estimate(t_us, dt_s, why)));
        }
        self.prev = Some(Prev { t_us, sensors });
        let (src, dst) = {
            let (s, d) = self.fe.correspondences();
            match &self.undistort {
                Some((k, dist)) => {
                    opencv::calib3d::undistort_points(
                        s,
                        &mut self.src_u,
                        k,
                        dist,
                        &opencv::core::no_array(),
                        k,
                    )?;
                    opencv::calib3d::undistort_points(
                        d,
                        &mut self.dst_u,
                        k,
                        dist,
                        &opencv::core::no_array(),
                        k,
                    )?;
                    (self.src_u.clone(), self.dst_u.clone())
                }
                None => (s.clone(), d.clone()),
            }
        };
        let r_nc = self.mount.r_cam_to_ned(&prev.sensors.attitude);
        // the step in the earlier camera's frame (m) and its covariance
        let mut step: Option<(Vector3<f64>, Matrix3<f64>, usize)> = None;
        if self.cfg.scale == StepScale::Floor {
            let h = prev.sensors.depth_m;
            let n_cam = r_nc.transpose() * Vector3::z();
            // the rotation between the frames the autopilot saw (x₂ = R·x₁)
            let r_c = self.mount.r_cam_to_ned(&sensors.attitude).transpose() * r_nc;
            match plane_step(&src, &dst, &self.k, &n_cam, h, Some(&r_c))? {
                Some(p) => {
                    let mut c = p.cov_c_m2.unwrap_or_else(|| {
                        self.stats.no_direction_cov += 1;
                        Matrix3::zeros()
                    });
                    // the height scales the whole step
                    c += p.c_m * p.c_m.transpose() * (self.u_depth_m / h.max(1e-3)).powi(2);
                    // the normal comes from roll and pitch
                    let ns = p.normal_sens;
                    c += ns
                        * Matrix2::from_diagonal(&Vector2::new(self.var_att[0], self.var_att[1]))
                        * ns.transpose();
                    let g = r_nc * p.calib_sens;
                    self.calib_sens += g.fixed_view::<2, 3>(0, 0);
                    if dt_s > 0.0 {
                        self.last_speed_m_s = Some(p.c_m.norm() / dt_s);
                    }
                    step = Some((p.c_m, c, p.inliers));
                }
                None => self.stats.no_floor += 1,
            }
        }
        let step = match step {
            Some(s) => s,
            None => {
                // E gives the direction; the length is configured (or, without a floor, the
                // recent speed with the unobserved-motion uncertainty)
                let Some(st) = essential_step(
                    &src,
                    &dst,
                    &self.k,
                    self.tau_px,
                    self.cfg.clip_deg,
                    self.method,
                )?
                else {
                    self.stats.no_essential += 1;
                    return Ok(Some(self.no_estimate(
                        t_us,
                        dt_s,
                        NoEstimate::TooFewInliers,
                    )));
                };
                let (len_m, var_len) = match self.cfg.scale {
                    StepScale::Speed => (
                        self.cfg.speed_m_s * dt_s,
                        (self.cfg.u_speed_m_s * dt_s).powi(2),
                    ),
                    StepScale::Floor => (
                        self.last_speed_m_s.unwrap_or(0.0) * dt_s,
                        (self.unobserved_speed_sigma_m_s * dt_s).powi(2),
                    ),
                };
                let mut c = st.t_unit * st.t_unit.transpose() * var_len;
                match step_covariance(&src, &dst, &self.k, &st, self.tau_px) {
                    Some((sig5, df, _, _)) => {
                        let jt = direction_jacobian(&st);
                        c += jt * sig5 * jt.transpose() * len_m * len_m;
                        let g = r_nc * (jt * df) * len_m;
                        self.calib_sens[(0, 0)] += g.x;
                        self.calib_sens[(1, 0)] += g.y;
                    }
                    None => self.stats.no_direction_cov += 1,
                }
                (st.t_unit * len_m, c, st.inliers)
            }
        };
        self.stats.steps += 1;
        let (c_cam, cov_cam, inliers) = step;
        let d3 = r_nc * c_cam;
        let d = Vector2::new(d3.x, d3.y);
        let mut m = r_nc * cov_cam * r_nc.transpose();
        // attitude: a small rotation δφ (NED axes) turns the step, δd = −[d]×·δφ
        let skew = d3.cross_matrix();
        m += skew * Matrix3::from_diagonal(&Vector3::from(self.var_att)) * skew.transpose();
        let dc = Cov2::from_sample(m.fixed_view::<2, 2>(0, 0).into_owned());
        self.cov.add(&dc);
        self.pos_ne_m += d;
        Ok(Some(self.output(t_us, StepStatus::Updated, d, dc, inliers)))
    }
}
