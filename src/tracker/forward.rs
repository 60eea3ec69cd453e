//! The forward/oblique camera's tracker (`model = "essential"`, thesis 2.3.3): what `vouch run`
//! flies and what `vouch eval` measures on datasets.
//!
//! Each frame pair gives a step of the later camera in the earlier camera's frame:
//! - **floor motion** (default over a floor): the floor's homography between the frames, solved
//!   for rotation and t/d with the floor normal known (from the autopilot's roll and pitch, or
//!   the level vehicle's mount), by Gauss–Newton
//!   ([`crate::core::forward::refine_floor_step`], in buffers kept between frames).
//!   Over a flat floor the essential matrix is ambiguous; on rendered oblique frames its
//!   translation direction was off by more than 10° in 13 of 19 steps (`tests/forward.rs`).
//! - **essential matrix** (RANSAC/USAC, recoverPose, rotation clipped per eq 2.21): the
//!   direction when no floor is found, or always with `motion = "essential"`.
//!
//! Its length: the floor's (`scale = "floor"`, the rangefinder's height), speed × Δt (`speed`),
//! or given per frame (`given`: evaluation against ground truth only).
//!
//! Its heading: the autopilot's attitude at the earlier frame (`rotation = "attitude"`, the
//! default on a vehicle), or, without an attitude source (`rotation = "vo"`: datasets, a crawler),
//! the vehicle taken as level and its heading integrated from each step's rotation.
//!
//! Covariance of each step, first order, every term from the data or a configured value: the
//! solver's own (floor: Σθ = σ²(JᵀJ)⁻¹ of the transfer residuals, at least the cluster-robust
//! covariance over regions of the image; E: the 5-dof Sampson one),
//! raised by default (`step_noise = "sequence"`) to the sequence's Type A spread of consecutive
//! steps, the height's u_d, the autopilot's roll and pitch moving the floor normal per step,
//! roll/pitch/yaw turning the step (measured heading) or the integrated heading's own error
//! carried forward, the unobserved-motion σ for a step without a measured length, and as
//! systematic sources of the run the camera's calibration and, with VO's rotation, the assumed
//! floor normal — all through one owner, [`ForwardUncertainty`].

use crate::config::{Config, EssentialConfig, MotionModel, RotationSource, StepNoise, StepScale};
use crate::core::forward::{
    essential_covariance, essential_jacobian, tangent_basis, with_spread, EssentialStep,
    ForwardUncertainty, ImagePoint, PlaneStep, StepCov, StepSpread, RUN_SOURCES,
};
use crate::core::{
    Attitude, Cov2, FrameInput, Intrinsics, Mount, NoEstimate, StepOutput, StepStatus,
};
use crate::frontend::solvers::{
    essential_step, image_points, FloorWork, RobustKind, UnderwaterPreprocess,
};
use crate::frontend::{
    AssocPath, FrameOutcome, FrontEnd, FrontEndConfig, FrontEndError, StageTimes,
};
use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3};
use opencv::core::{Mat, Point2f, Vector};

/// What the forward tracker did over a run.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct ForwardStats {
    pub steps: u64,
    /// Pairs without an essential matrix (too few matches or inliers), or whose essential step
    /// had no covariance to state (see `no_direction_cov`).
    pub no_essential: u64,
    /// With `scale = "floor"`: pairs without a plausible floor homography, whose length was
    /// not measured (the step takes the recent speed, with the unobserved-motion uncertainty).
    pub no_floor: u64,
    /// With floor motion: pairs whose floor step failed and whose direction came from E.
    pub essential_fallback: u64,
    /// Solutions whose residuals gave no covariance (singular normal matrix; a pair may count
    /// twice, its floor step and then its essential step): a floor step is then measured by E
    /// instead, an essential step stated with the sequence's spread alone where it states every
    /// parameter (never with `step_noise = "residuals"`), else refused.
    pub no_direction_cov: u64,
    /// Floor steps whose covariance could not be raised to the cluster-robust one (it is the
    /// pooled residuals' alone: fewer than two image regions, or a non-finite matrix).
    pub no_cluster_cov: u64,
    /// Steps with no direction (a zero translation) that could not be given their length.
    pub no_direction: u64,
    /// Steps refused as longer than the maximum speed allows (`implausible_motion`).
    pub implausible_motion: u64,
}

/// What the front end made of one frame, before any model.
#[derive(Clone, Debug)]
pub enum Matched {
    /// The first usable frame of a chain.
    First,
    /// Tentative correspondences with the earlier frame (undistorted).
    Pair(Vector<Point2f>, Vector<Point2f>),
    /// No correspondences; with `usable` the frame starts the next pair.
    Failed { reason: NoEstimate, usable: bool },
}

#[derive(Clone, Copy)]
struct Prev {
    t_us: u64,
    sensors: FrameInput,
}

/// The step of one pair in the earlier camera's frame, before it is turned into north/east.
struct CamStep {
    /// The later camera's centre, m.
    t_m: Vector3<f64>,
    /// Rotation of the later camera.
    r_cam1_to_cam0: Matrix3<f64>,
    /// Covariance of (t_m, δφ) (δφ: left rotation perturbation, camera 0 axes).
    cov: SMatrix<f64, 6, 6>,
    /// ∂(t_m, δφ)/∂(the run-wide sources, [`RUN_SOURCES`]: relative focal length, principal
    /// point x, y, the assumed floor normal's two tangent components).
    calib: SMatrix<f64, 6, RUN_SOURCES>,
    inliers: usize,
}

/// Forward-camera VO with a north/east output and its covariance.
pub struct ForwardTracker {
    fe: FrontEnd,
    cfg: EssentialConfig,
    k: Matrix3<f64>,
    tau_px: f64,
    mount: Mount,
    var_att: [f64; 3],
    u_depth_m: f64,
    unobserved_speed_sigma_m_s: f64,
    /// With `rotation = "vo"`: σ of the yaw rate through a pair without a step, rad/s.
    unobserved_yaw_rate_sigma_rad_s: f64,
    /// The vehicle's maximum speed: a longer step between two frames is refused, m/s.
    max_speed_m_s: f64,
    prev: Option<Prev>,
    /// The time up to which the stated covariance accounts for the vehicle's motion (a
    /// measured step, or the unobserved motion of a pair without one, of an interruption, of a
    /// restarted chain); `None` before the first frame of a segment.
    accounted_us: Option<u64>,
    pos_ne_m: Vector2<f64>,
    unc: ForwardUncertainty,
    reset_counter: u32,
    last_speed_m_s: Option<f64>,
    /// With `rotation = "vo"`: the heading integrated from the steps, rad.
    heading_rad: f64,
    /// With `scale = "given"`: the next step's length, m.
    given_length_m: Option<f64>,
    spread: StepSpread,
    pts: (Vec<ImagePoint>, Vec<ImagePoint>),
    /// The floor step's buffers (reused between frames).
    floor: FloorWork,
    stats: ForwardStats,
}

/// The front end the forward pipeline runs for a camera of `intr`: detection downscaled to
/// `detect_width_px`, eq 2.17 preprocessing, the configured distortion removed.
///
/// # Errors
/// A front-end setting OpenCV rejects.
pub fn forward_frontend(cfg: &Config, intr: &Intrinsics) -> Result<FrontEnd, FrontEndError> {
    let e = &cfg.essential;
    let mut fe = FrontEnd::new(
        FrontEndConfig::for_essential(
            e.detector,
            e.association,
            e.max_features,
            e.ratio_test,
            detect_scale(e, intr),
            e.mask_rect,
        ),
        cfg.undistort(intr),
    )?;
    if e.preprocess {
        fe.set_preprocess(Box::new(UnderwaterPreprocess::default()));
    }
    Ok(fe)
}

fn detect_scale(e: &EssentialConfig, intr: &Intrinsics) -> f64 {
    if e.detect_width_px > 0 && e.detect_width_px < intr.width_px {
        f64::from(e.detect_width_px) / f64::from(intr.width_px)
    } else {
        1.0
    }
}

impl ForwardTracker {
    /// A tracker for frames of the configured camera (`intr`), starting at `start_ne_m`.
    ///
    /// # Errors
    /// A front-end setting OpenCV rejects.
    pub fn new(
        cfg: &Config,
        intr: &Intrinsics,
        start_ne_m: Vector2<f64>,
    ) -> Result<Self, FrontEndError> {
        let e = cfg.essential.clone();
        let u = cfg.uncertainty_model();
        let initial = Cov2::from_sigmas(u.sigmas.u_x0_m, u.sigmas.u_y0_m);
        // the assumed floor normal (rotation = "vo": the level vehicle on its mount, or a
        // dataset's sequence normal) errs by one value for the whole run; with the autopilot's
        // attitude it is measured at every frame (a per-step source, not this one)
        let level = if e.rotation == RotationSource::Vo {
            e.u_level_deg.to_radians().powi(2)
        } else {
            0.0
        };
        let calib_vars = [
            u.sigmas.u_focal_rel.powi(2),
            u.sigmas.u_principal_px.powi(2),
            u.sigmas.u_principal_px.powi(2),
            level,
            level,
        ];
        Ok(Self {
            fe: forward_frontend(cfg, intr)?,
            tau_px: e.ransac_threshold_px / detect_scale(&e, intr),
            cfg: e,
            k: intr.k(),
            mount: cfg.mount(),
            var_att: [
                u.sigmas.u_roll_rad.powi(2),
                u.sigmas.u_pitch_rad.powi(2),
                u.sigmas.u_yaw_rad.powi(2),
            ],
            u_depth_m: u.sigmas.u_depth_m,
            unobserved_speed_sigma_m_s: u.unobserved_speed_sigma_m_s,
            unobserved_yaw_rate_sigma_rad_s: u.unobserved_yaw_rate_sigma_rad_s,
            max_speed_m_s: u.max_speed_m_s,
            prev: None,
            accounted_us: None,
            pos_ne_m: start_ne_m,
            unc: ForwardUncertainty::new(initial, calib_vars),
            reset_counter: 0,
            last_speed_m_s: None,
            heading_rad: 0.0,
            given_length_m: None,
            spread: StepSpread::default(),
            pts: (Vec::new(), Vec::new()),
            floor: FloorWork::with_capacity(cfg.essential.max_features),
            stats: ForwardStats::default(),
        })
    }

    pub fn stats(&self) -> ForwardStats {
        self.stats
    }

    /// Where the front end's time went on the last frame.
    pub fn last_stages(&self) -> StageTimes {
        self.fe.last_stages()
    }

    /// Measured pairs by the path their correspondences took ([`FrontEnd::path_counts`]).
    pub fn path_counts(&self) -> Vec<(AssocPath, u64)> {
        self.fe.path_counts()
    }

    /// KLT passes whose earlier frame's grey levels were matched to the later one's
    /// ([`FrontEnd::gain_matches`]).
    pub fn gain_matches(&self) -> u64 {
        self.fe.gain_matches()
    }

    pub fn position_ne_m(&self) -> Vector2<f64> {
        self.pos_ne_m
    }

    /// With `rotation = "vo"`: the heading integrated so far, rad (0 at the start).
    pub fn heading_rad(&self) -> f64 {
        self.heading_rad
    }

    /// The heading VO measured itself (`rotation = "vo"`), rad; `None` when the autopilot's
    /// attitude gives it.
    pub fn vo_heading_rad(&self) -> Option<f64> {
        (self.cfg.rotation == RotationSource::Vo).then_some(self.heading_rad)
    }

    /// Capture time of the frame the next one is paired with (the chain's last frame that
    /// reached the front end usable), µs; `None` before the first or after an interruption.
    pub fn reference_time_us(&self) -> Option<u64> {
        self.prev.map(|p| p.t_us)
    }

    /// With `scale = "given"`: the length of the next step, m (evaluation against ground
    /// truth: `vouch eval --scale gt`).
    pub fn set_given_step_length(&mut self, len_m: Option<f64>) {
        self.given_length_m = len_m;
    }

    /// Re-initialises at `start_ne_m` with the initial uncertainty (a new VO segment;
    /// reset_counter + 1).
    pub fn restart(&mut self, start_ne_m: Vector2<f64>) {
        self.pos_ne_m = start_ne_m;
        self.unc.reset();
        self.heading_rad = 0.0;
        self.reset_counter += 1;
        self.interrupt();
        self.accounted_us = None;
    }

    /// Forgets the frames (sensor gap, camera stall); the estimate and covariance are kept, and
    /// the covariance grows by the motion unobserved until the next frame.
    pub fn interrupt(&mut self) {
        self.fe.reset();
        self.prev = None;
        self.spread.clear();
    }

    /// Segments restarted since the tracker was made ([`Self::restart`]).
    pub fn reset_counter(&self) -> u32 {
        self.reset_counter
    }

    /// The stated position covariance now.
    pub fn covariance(&self) -> Cov2 {
        self.unc.cov_ne()
    }

    /// The stated position covariance at `t_us` if nothing is measured until then: grown by the
    /// motion unobserved since the last frame (a frame the tracker is not given, e.g. with the
    /// sensors stale).
    pub fn covariance_at(&self, t_us: u64) -> Cov2 {
        let mut unc = self.unc;
        self.grow(&mut unc, self.unaccounted_s(t_us));
        unc.cov_ne()
    }

    /// The time since the covariance last accounted for the motion, s.
    fn unaccounted_s(&self, t_us: u64) -> f64 {
        self.accounted_us
            .map_or(0.0, |a| t_us.saturating_sub(a) as f64 * 1e-6)
    }

    /// `unc` grown by `dt_s` of unobserved motion (and, with VO's own heading, of unobserved
    /// yaw); the position σ it adds per axis.
    fn grow(&self, unc: &mut ForwardUncertainty, dt_s: f64) -> f64 {
        let s = self.unobserved_speed_sigma_m_s * dt_s;
        unc.add_unobserved(s);
        if self.cfg.rotation == RotationSource::Vo {
            unc.add_unobserved_heading(self.unobserved_yaw_rate_sigma_rad_s * dt_s);
        }
        s
    }

    /// The covariance grown by the motion unobserved up to `t_us`; the σ added per axis.
    fn account_unobserved(&mut self, t_us: u64) -> f64 {
        let mut unc = self.unc;
        let s = self.grow(&mut unc, self.unaccounted_s(t_us));
        self.unc = unc;
        self.accounted_us = Some(self.accounted_us.map_or(t_us, |a| a.max(t_us)));
        s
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
            bridged: 0,
            bridge_s: 0.0,
        }
    }

    /// No step measured: the position is held and its covariance grows by the motion
    /// unobserved since it last accounted for it; with VO's own heading, the heading too (held,
    /// its variance grown by the unobserved yaw rate: a turn through a failed pair is not seen).
    fn no_estimate(&mut self, t_us: u64, why: NoEstimate) -> StepOutput {
        self.spread.gap();
        let s = self.account_unobserved(t_us);
        self.output(
            t_us,
            StepStatus::NoEstimate(why),
            Vector2::zeros(),
            Cov2::from_sigmas(s, s),
            0,
        )
    }

    /// The front end's correspondences of frame `img` with the earlier frame.
    ///
    /// # Errors
    /// OpenCV failures (bad images are [`Matched::Failed`]).
    pub fn match_frame(&mut self, img: &Mat) -> Result<Matched, FrontEndError> {
        Ok(match self.fe.push_frame(img)? {
            FrameOutcome::First { .. } => Matched::First,
            FrameOutcome::Pair { .. }
            // the matches exist; only the front end's ground-plane homography failed
            | FrameOutcome::NoEstimate {
                reason: NoEstimate::DegenerateHomography | NoEstimate::TooFewInliers,
                ..
            } => {
                let (s, d) = self.fe.undistorted_correspondences();
                Matched::Pair(s.clone(), d.clone())
            }
            FrameOutcome::NoEstimate { reason, usable, .. } => Matched::Failed { reason, usable },
        })
    }

    /// One frame with the attitude and height at its capture time `t_us`: [`Self::match_frame`]
    /// then [`Self::solve`]. `None` for the first frame of a chain.
    ///
    /// # Errors
    /// OpenCV failures (bad images are no-estimates).
    pub fn process(
        &mut self,
        t_us: u64,
        img: &Mat,
        sensors: FrameInput,
    ) -> Result<Option<StepOutput>, FrontEndError> {
        let m = self.match_frame(img)?;
        self.solve(t_us, &m, sensors)
    }

    /// The step of a frame whose correspondences are known (the model stage of
    /// [`Self::process`]; `vouch tune` re-solves cached matches with it).
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn solve(
        &mut self,
        t_us: u64,
        m: &Matched,
        sensors: FrameInput,
    ) -> Result<Option<StepOutput>, FrontEndError> {
        let Some(prev) = self.prev else {
            // a new chain: after an interruption the motion since the last frame is not
            // observed (at a segment's first frame there is none)
            self.account_unobserved(t_us);
            if !matches!(m, Matched::Failed { usable: false, .. }) {
                self.prev = Some(Prev { t_us, sensors });
            }
            return Ok(None);
        };
        let dt_s = t_us.saturating_sub(prev.t_us) as f64 * 1e-6;
        let (src, dst) = match m {
            Matched::Pair(s, d) => (s, d),
            Matched::First => {
                // the front end started a new chain: so do we; the motion since the last
                // frame is not measured
                self.account_unobserved(t_us);
                self.prev = Some(Prev { t_us, sensors });
                self.spread.clear();
                return Ok(None);
            }
            Matched::Failed { reason, usable } => {
                if *usable {
                    self.prev = Some(Prev { t_us, sensors });
                }
                return Ok(Some(self.no_estimate(t_us, *reason)));
            }
        };
        self.prev = Some(Prev { t_us, sensors });
        let vo_heading = self.cfg.rotation == RotationSource::Vo;
        // the earlier and later attitudes: the autopilot's, or a level vehicle on the VO heading
        let (att0, att1) = if vo_heading {
            let a = Attitude {
                roll_rad: 0.0,
                pitch_rad: 0.0,
                yaw_rad: self.heading_rad,
            };
            (a, a)
        } else {
            (prev.sensors.attitude, sensors.attitude)
        };
        let r_nc = self.mount.r_cam_to_ned(&att0);
        // the step joins the sequence's spread only once it is accepted (below)
        self.spread.discard();
        let Some(step) = self.cam_step(src, dst, &prev, &att0, &att1, dt_s)? else {
            return Ok(Some(self.no_estimate(t_us, NoEstimate::TooFewInliers)));
        };
        // a few wrong correspondences (caustics, backscatter, noise in murky water) can fit a
        // step of any length: one the vehicle cannot fly is no measurement
        let len = step.t_m.norm();
        // (the rotation too: a non-finite one would leave the integrated heading NaN for the
        // rest of the run)
        let finite = |m: &[f64]| m.iter().all(|v| v.is_finite());
        if !(len.is_finite()
            && finite(step.cov.as_slice())
            && finite(step.r_cam1_to_cam0.as_slice())
            && finite(step.calib.as_slice()))
        {
            return Ok(Some(self.no_estimate(t_us, NoEstimate::NotFinite)));
        }
        if !self.flyable(len, dt_s) {
            self.stats.implausible_motion += 1;
            return Ok(Some(self.no_estimate(t_us, NoEstimate::ImplausibleMotion)));
        }
        self.stats.steps += 1;
        self.spread.accept();
        let d3 = r_nc * step.t_m;
        let d = Vector2::new(d3.x, d3.y);

        let dc = if vo_heading {
            // (Δn, Δe, Δψ): the first two rows of r_nc on the step, its third on the rotation
            let mut a = SMatrix::<f64, 3, 6>::zeros();
            a.fixed_view_mut::<1, 3>(0, 0).copy_from(&r_nc.row(0));
            a.fixed_view_mut::<1, 3>(1, 0).copy_from(&r_nc.row(1));
            a.fixed_view_mut::<1, 3>(2, 3).copy_from(&r_nc.row(2));
            let q = a * step.cov * a.transpose();
            self.unc
                .add_integrated_heading_step(&d, &q, &(a * step.calib));
            // the heading change: the step's rotation seen in the level frame
            let r_ned = r_nc * step.r_cam1_to_cam0 * r_nc.transpose();
            self.heading_rad = crate::core::geometry::wrap_pi(
                self.heading_rad + r_ned[(1, 0)].atan2(r_ned[(0, 0)]),
            );
            Cov2::from_sample(q.fixed_view::<2, 2>(0, 0).into_owned())
        } else {
            let mut m3 = r_nc * step.cov.fixed_view::<3, 3>(0, 0) * r_nc.transpose();
            // attitude: a small rotation δφ (NED axes) turns the step, δd = −[d]×·δφ, with each
            // angle's error about its own ZYX axis in NED
            let skew = d3.cross_matrix();
            let var_ned = attitude_cov_ned(&self.att_vars(&prev.sensors), &att0);
            m3 += skew * var_ned * skew.transpose();
            let dc = Cov2::from_sample(m3.fixed_view::<2, 2>(0, 0).into_owned());
            let g = r_nc * step.calib.fixed_view::<3, RUN_SOURCES>(0, 0);
            self.unc
                .add_measured_heading_step(&dc, &g.fixed_view::<2, RUN_SOURCES>(0, 0).into_owned());
            dc
        };
        self.pos_ne_m += d;
        self.accounted_us = Some(t_us);
        Ok(Some(self.output(
            t_us,
            StepStatus::Updated,
            d,
            dc,
            step.inliers,
        )))
    }

    /// Roll, pitch and yaw variances of frame `f`'s attitude, rad²: the autopilot's u and what
    /// holding or interpolating the attitude left unstated ([`FrameInput::held_var`]).
    fn att_vars(&self, f: &FrameInput) -> [f64; 3] {
        let [yaw, pitch, roll, _] = f.held_var;
        [
            self.var_att[0] + roll,
            self.var_att[1] + pitch,
            self.var_att[2] + yaw,
        ]
    }

    /// The variance of frame `f`'s height, m²: the altimeter's u and what holding or
    /// interpolating the range left unstated.
    fn depth_var(&self, f: &FrameInput) -> f64 {
        self.u_depth_m.powi(2) + f.held_var[3]
    }

    /// A step of `len_m` in `dt_s` is one the vehicle can make (`uncertainty.max_speed_m_s`).
    fn flyable(&self, len_m: f64, dt_s: f64) -> bool {
        len_m <= self.max_speed_m_s * dt_s
    }

    /// The step in the earlier camera's frame with its covariance, or `None` without one (no
    /// solution, no covariance to state, or a step with no direction to give a length).
    fn cam_step(
        &mut self,
        src: &Vector<Point2f>,
        dst: &Vector<Point2f>,
        prev: &Prev,
        att0: &Attitude,
        att1: &Attitude,
        dt_s: f64,
    ) -> Result<Option<CamStep>, FrontEndError> {
        let vo_heading = self.cfg.rotation == RotationSource::Vo;
        let r_nc = self.mount.r_cam_to_ned(att0);
        let h = prev.sensors.depth_m;
        let n_cam = r_nc.transpose() * Vector3::z();
        let floor_motion = match self.cfg.motion {
            MotionModel::Floor => true,
            MotionModel::Essential => false,
            MotionModel::Auto => self.cfg.scale == StepScale::Floor,
        };
        // the rotation between the frames the attitude predicts (x₁ = R·x₀); none for VO
        let r_known = if vo_heading {
            Matrix3::identity()
        } else {
            self.mount.r_cam_to_ned(att1).transpose() * r_nc
        };
        // the floor's homography of the pair, once for the floor step and the floor scale
        if (floor_motion || self.cfg.scale == StepScale::Floor) && h > 0.0 && h.is_finite() {
            self.floor.measure(src, dst, &self.k)?;
        } else {
            self.floor.forget();
        }
        let mut raw: Option<CamStep> = None;
        // the floor step measured the whole metric step (its length too)
        let mut own_length = false;
        // the floor step's length with the assumed normal, m
        let mut floor_len: Option<f64> = None;
        if floor_motion {
            // a floor step whose covariance cannot be formed (a singular normal matrix) is not
            // stated as exact: E measures the pair instead
            let step = self.floor.step(&self.k, &n_cam, h, Some(&r_known));
            if step.is_some_and(|p| p.cov_m2.is_none()) {
                self.stats.no_direction_cov += 1;
            }
            match step.and_then(|p| Some((p, p.cov_m2?))) {
                Some((p, mut cov)) => {
                    if !p.cluster_raised {
                        self.stats.no_cluster_cov += 1;
                    }
                    // the normal comes from roll and pitch: the autopilot's at every frame (a
                    // per-step source), or with VO's own rotation the level-vehicle
                    // assumption's, one error for the run (a run-wide source; the vehicle's
                    // own tilting from frame to frame is in the sequence's spread, the default,
                    // and not covered with step_noise = "residuals")
                    let ns = p.normal_sens;
                    let mut calib = SMatrix::<f64, 6, RUN_SOURCES>::zeros();
                    calib.fixed_view_mut::<6, 3>(0, 0).copy_from(&p.calib_sens);
                    if vo_heading {
                        calib.fixed_view_mut::<6, 2>(0, 3).copy_from(&ns);
                    } else {
                        let var_normal =
                            normal_tangent_cov(&self.mount, att0, &self.att_vars(&prev.sensors));
                        cov += ns * var_normal * ns.transpose();
                    }
                    if self.cfg.step_noise == StepNoise::Sequence {
                        self.raise_to_spread(&mut cov, &p.r_cam1_to_cam0, &p.t_cam1_in_cam0_m);
                    }
                    raw = Some(CamStep {
                        t_m: p.t_cam1_in_cam0_m,
                        r_cam1_to_cam0: p.r_cam1_to_cam0,
                        cov,
                        calib,
                        inliers: p.inliers,
                    });
                    own_length = !vo_heading;
                    floor_len = Some(p.t_cam1_in_cam0_m.norm());
                }
                None => self.stats.essential_fallback += 1,
            }
        }
        let Some(mut s) = (match raw {
            Some(s) => Some(s),
            None => essential_step(
                src,
                dst,
                &self.k,
                self.tau_px,
                self.cfg.clip_deg,
                self.cfg.robust,
            )?
            .and_then(|st| self.essential_cam_step(src, dst, &st)),
        }) else {
            self.stats.no_essential += 1;
            return Ok(None);
        };
        // no length measured: the recent speed, with the unobserved-motion σ
        let unmeasured = (
            self.last_speed_m_s.unwrap_or(0.0) * dt_s,
            (self.unobserved_speed_sigma_m_s * dt_s).powi(2),
        );
        // with the normal only assumed (a level vehicle) each pair's own floor normal gives the
        // better length (docs/underwater.md, "floor motion + floor scale"); without parallax (a
        // turn on the spot, a stop) it has no solution, and the floor step with the assumed
        // normal measures the length (a few tenths of a mm), not the recent speed: its own
        // length then, with the sensitivities it has (to the normal, the focal length)
        // (l, the variance of l from the pair's own transfer residuals, m²)
        let pair_len = if self.cfg.scale == StepScale::Floor && vo_heading {
            self.floor
                .step(&self.k, &n_cam, h, None)
                .and_then(|p| length_of(&p))
        } else {
            None
        };
        if self.cfg.scale == StepScale::Floor && vo_heading && pair_len.is_none() {
            own_length = floor_len.is_some();
        }
        let len = match self.cfg.scale {
            StepScale::Given => Some(self.given_length_m.map_or(unmeasured, |l| (l, 0.0))),
            StepScale::Speed => Some((
                self.cfg.speed_m_s * dt_s,
                (self.cfg.u_speed_m_s * dt_s).powi(2),
            )),
            StepScale::Floor if own_length => {
                // the floor step is metric: the height scales all of it
                let t = s.t_m;
                let mut c = s.cov.fixed_view_mut::<3, 3>(0, 0);
                c += t * t.transpose() * (self.depth_var(&prev.sensors) / h.max(1e-3).powi(2));
                None
            }
            StepScale::Floor => {
                let l = if vo_heading {
                    pair_len
                } else if floor_motion {
                    None // the floor step with the attitude's normal failed or had no covariance
                } else {
                    self.floor
                        .step(&self.k, &n_cam, h, Some(&r_known))
                        .and_then(|p| length_of(&p))
                };
                match l {
                    Some((l, var_px)) => {
                        own_length = true;
                        // the height's error scales it, and the floor step's pixels' noise
                        // along it is the length's (the direction's is the step's it scales)
                        Some((
                            l,
                            l * l * self.depth_var(&prev.sensors) / h.max(1e-3).powi(2) + var_px,
                        ))
                    }
                    None => Some(unmeasured),
                }
            }
        };
        if self.cfg.scale == StepScale::Floor && !own_length {
            self.stats.no_floor += 1;
        }
        if let Some((l, var_l)) = len {
            // a step with no direction cannot be given a length
            let Some(r) = rescaled(&s, l, var_l) else {
                self.stats.no_direction += 1;
                return Ok(None);
            };
            s = r;
        }
        // (a step the vehicle cannot fly is refused by the caller and sets no speed)
        if own_length && dt_s > 0.0 && self.flyable(s.t_m.norm(), dt_s) {
            self.last_speed_m_s = Some(s.t_m.norm() / dt_s);
        }
        Ok(Some(s))
    }

    /// A floor step's covariance of (t, δφ) raised, parameter by parameter, to at least the
    /// sequence's Type A spread ([`StepSpread`], which the step joins once it is accepted):
    /// the rotation's three axes and the translation's two directions across it (the length is
    /// the floor's and the height's, not a per-step noise of the direction).
    fn raise_to_spread(
        &mut self,
        cov: &mut SMatrix<f64, 6, 6>,
        r_cam1_to_cam0: &Matrix3<f64>,
        t_m: &Vector3<f64>,
    ) {
        let len = t_m.norm();
        if !(len > 1e-12 && len.is_finite()) {
            return;
        }
        // the spread is kept in OpenCV's convention, the essential steps'
        let r = r_cam1_to_cam0.transpose();
        let t_epi = -(r * t_m / len);
        let Some(v) = self.spread.propose_epipolar(&r, &t_epi, Some(len)) else {
            return;
        };
        let (b1, b2) = tangent_basis(&t_epi);
        let mut dirs = [SVector::<f64, 6>::zeros(); 5];
        for (i, d) in dirs.iter_mut().take(3).enumerate() {
            d[3 + i] = 1.0;
        }
        // t_epi moved along b moves the later camera's centre along −Rᵀ·b, × the length
        for (d, b) in dirs.iter_mut().skip(3).zip([b1, b2]) {
            d.fixed_rows_mut::<3>(0)
                .copy_from(&(-(r_cam1_to_cam0 * b) * len));
        }
        for (d, var) in dirs.iter().zip(v.iter()) {
            // the stated variance of the parameter that moves the step by d per unit
            let n2 = d.norm_squared();
            let stated = (d.transpose() * *cov * d)[0] / (n2 * n2);
            *cov += d * d.transpose() * (var - stated).max(0.0);
        }
    }

    /// The essential step's unit direction and rotation with their covariance; `None` when the
    /// residuals give no covariance (a singular normal matrix) nor the sequence's spread one
    /// that states every parameter: a step is not stated as exact.
    fn essential_cam_step(
        &mut self,
        src: &Vector<Point2f>,
        dst: &Vector<Point2f>,
        st: &EssentialStep,
    ) -> Option<CamStep> {
        image_points(src, &mut self.pts.0);
        image_points(dst, &mut self.pts.1);
        let spread = match self.cfg.step_noise {
            StepNoise::Sequence => self.spread.propose(st),
            StepNoise::Residuals => None,
        };
        let j = essential_jacobian(st);
        let mut calib = SMatrix::<f64, 6, RUN_SOURCES>::zeros();
        let sig = match essential_covariance(&self.pts.0, &self.pts.1, &self.k, st, self.tau_px) {
            Some(c) => {
                calib
                    .fixed_view_mut::<6, 3>(0, 0)
                    .copy_from(&(j * c.dtheta_dcalib));
                match spread {
                    Some(v) => with_spread(&c.sigma_theta, &v),
                    None => c.sigma_theta,
                }
            }
            None => {
                self.stats.no_direction_cov += 1;
                // the sequence's spread alone (the calibration's sensitivities are unknown),
                // where it states every parameter (the direction's entries stay 0 until enough
                // essential steps were differenced with one another)
                let v = spread.filter(|v| v.iter().all(|x| x.is_finite() && *x > 0.0))?;
                with_spread(&StepCov::zeros(), &v)
            }
        };
        let cov = j * sig * j.transpose();
        Some(CamStep {
            t_m: st.t_cam1_in_cam0_unit,
            r_cam1_to_cam0: st.r_cam1_to_cam0,
            cov,
            calib,
            inliers: st.inliers,
        })
    }
}

/// The covariance of a small attitude error δφ in NED axes from the variances of roll, pitch
/// and yaw at attitude `att` (ZYX angles: roll about the body's forward axis, pitch about the
/// level right axis, yaw about down).
fn attitude_cov_ned(var_att: &[f64; 3], att: &Attitude) -> Matrix3<f64> {
    let rz = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), att.yaw_rad);
    let ry = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), att.pitch_rad);
    let e = Matrix3::from_columns(&[rz * (ry * Vector3::x()), rz * Vector3::y(), Vector3::z()]);
    e * Matrix3::from_diagonal(&Vector3::from(*var_att)) * e.transpose()
}

/// A floor step's length and that length's variance from its transfer residuals (the
/// covariance of the translation along its own direction), m and m²; `None` without a
/// covariance or a direction (the length is then not stated as exact).
fn length_of(p: &PlaneStep) -> Option<(f64, f64)> {
    let t = p.t_cam1_in_cam0_m;
    let l = t.norm();
    let c = p.cov_t_m2()?;
    // (a non-finite variance makes the step's covariance so, which refuses the step)
    (l > 1e-12).then(|| (l, (t.transpose() * c * t)[(0, 0)] / (l * l)))
}

/// The covariance of the floor normal's two tangent components (camera frame, along
/// [`tangent_basis`] of the normal, as [`PlaneStep::normal_sens`]) from the autopilot's roll and
/// pitch variances at attitude `att`: the normal's motion under each angle, through the mount.
fn normal_tangent_cov(mount: &Mount, att: &Attitude, var_att: &[f64; 3]) -> Matrix2<f64> {
    let normal = |roll: f64, pitch: f64| {
        let a = Attitude {
            roll_rad: att.roll_rad + roll,
            pitch_rad: att.pitch_rad + pitch,
            ..*att
        };
        mount.r_cam_to_ned(&a).transpose() * Vector3::z()
    };
    let (b1, b2) = tangent_basis(&normal(0.0, 0.0));
    const E: f64 = 1e-6;
    let mut j = Matrix2::zeros();
    for (c, (dr, dp)) in [(E, 0.0), (0.0, E)].into_iter().enumerate() {
        let d = (normal(dr, dp) - normal(-dr, -dp)) / (2.0 * E);
        j[(0, c)] = b1.dot(&d);
        j[(1, c)] = b2.dot(&d);
    }
    j * Matrix2::from_diagonal(&Vector2::new(var_att[0], var_att[1])) * j.transpose()
}

/// The step `s` with its translation rescaled to length `len_m` (direction kept) and the
/// length's variance `var_len_m2` added along it; `None` for a step with no direction (a zero
/// translation).
fn rescaled(s: &CamStep, len_m: f64, var_len_m2: f64) -> Option<CamStep> {
    let n = s.t_m.norm();
    // (a NaN one goes on, to be refused as not finite)
    if n <= 1e-12 {
        return None;
    }
    let u = s.t_m / n;
    // ∂(L·t/|t|)/∂t = L/|t|·(I − u·uᵀ)
    let mut a = SMatrix::<f64, 6, 6>::identity();
    let p = (Matrix3::identity() - u * u.transpose()) * (len_m / n);
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&p);
    let mut cov = a * s.cov * a.transpose();
    let mut c = cov.fixed_view_mut::<3, 3>(0, 0);
    c += u * u.transpose() * var_len_m2;
    Some(CamStep {
        t_m: u * len_m,
        r_cam1_to_cam0: s.r_cam1_to_cam0,
        cov,
        calib: a * s.calib,
        inliers: s.inliers,
    })
}

impl RobustKind {
    /// The configured estimator's name.
    pub fn as_str(self) -> &'static str {
        match self {
            RobustKind::Usac => "usac",
            RobustKind::Ransac => "ransac",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane_step(t: Vector3<f64>, cov: Option<SMatrix<f64, 6, 6>>) -> PlaneStep {
        PlaneStep {
            t_cam1_in_cam0_m: t,
            r_cam1_to_cam0: Matrix3::identity(),
            normal_cam0: Vector3::y(),
            inliers: 50,
            cov_m2: cov,
            sigma_px: 0.5,
            cluster_raised: true,
            calib_sens: SMatrix::zeros(),
            normal_sens: SMatrix::zeros(),
        }
    }

    /// An essential step whose residuals give no covariance (here: no points at all) and
    /// before the sequence has a spread is refused, not stated as exact; it is counted.
    #[test]
    fn an_essential_step_without_a_covariance_is_not_stated_exact() {
        let cfg = Config {
            model: crate::config::ModelChoice::Essential,
            ..Config::default()
        };
        let intr = Intrinsics::centred(554.0, 640, 480);
        let mut tr = ForwardTracker::new(&cfg, &intr, Vector2::zeros()).expect("tracker");
        let st = EssentialStep::from_recover_pose(&Matrix3::identity(), &-Vector3::z(), 50, 40.0);
        let none = Vector::<Point2f>::new();
        assert!(tr.essential_cam_step(&none, &none, &st).is_none());
        assert_eq!(tr.stats().no_direction_cov, 1);
        // a spread of metric floor steps only states the rotation's noise, no unit direction's:
        // still refused
        let turn = |i: i32| {
            nalgebra::Rotation3::new(Vector3::new(1e-3, 2e-3, 1e-3) * f64::from(i % 2)).into_inner()
        };
        for i in 0..6 {
            let t = Vector3::new(0.01 * f64::from(i % 2), 0.0, 1.0).normalize();
            tr.spread.update_epipolar(&turn(i), &t, Some(0.03));
        }
        let v = tr.spread.propose(&st).expect("a spread");
        tr.spread.discard();
        assert!(
            v.iter().take(3).all(|x| *x > 0.0) && v[3] == 0.0 && v[4] == 0.0,
            "{v}"
        );
        assert!(tr.essential_cam_step(&none, &none, &st).is_none());
        // with essential steps differenced among themselves, the spread alone states it
        for i in 0..6 {
            let t = Vector3::new(0.01 * f64::from(i % 2), 0.001, 1.0).normalize();
            tr.spread.update_epipolar(&turn(i), &t, None);
        }
        let s = tr
            .essential_cam_step(&none, &none, &st)
            .expect("the spread's");
        let tangent = s.cov.fixed_view::<3, 3>(0, 0).into_owned();
        assert!(tangent[(0, 0)] > 0.0 && tangent[(1, 1)] > 0.0, "{tangent}");
    }

    #[test]
    fn roll_and_pitch_errors_turn_with_the_heading() {
        let v = [4.0, 1.0, 9.0];
        let at = |roll: f64, pitch: f64, yaw: f64| Attitude {
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rad: yaw,
        };
        let north = attitude_cov_ned(&v, &at(0.0, 0.0, 0.0));
        assert!((north - Matrix3::from_diagonal(&Vector3::new(4.0, 1.0, 9.0))).norm() < 1e-12);
        // heading east: the vehicle's forward axis (roll's) is east, its right axis south
        let east = attitude_cov_ned(&v, &at(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        assert!((east - Matrix3::from_diagonal(&Vector3::new(1.0, 4.0, 9.0))).norm() < 1e-12);
        // nose up 30°: roll is about the pitched forward axis (cos 30°, 0, −sin 30°)
        let p = 30f64.to_radians();
        let up = attitude_cov_ned(&[1.0, 0.0, 0.0], &at(0.0, p, 0.0));
        let x = Vector3::new(p.cos(), 0.0, -p.sin());
        assert!((up - x * x.transpose()).norm() < 1e-12, "{up}");
        // each angle's error through a ZYX rotation: numerically (central differences),
        // δφ from R(a + δa)·R(a)ᵀ
        let a = at(0.1, -0.4, 2.0);
        let r0 = a.r_body_to_ned();
        for (k, unit) in [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            .iter()
            .enumerate()
        {
            let e = 1e-5;
            let turn = |s: f64| {
                let b = at(
                    a.roll_rad + s * e * unit[0],
                    a.pitch_rad + s * e * unit[1],
                    a.yaw_rad + s * e * unit[2],
                );
                // the small rotation's vector from its skew part (acos of the trace loses
                // precision at this size)
                let m = b.r_body_to_ned() * r0.transpose();
                Vector3::new(
                    m[(2, 1)] - m[(1, 2)],
                    m[(0, 2)] - m[(2, 0)],
                    m[(1, 0)] - m[(0, 1)],
                ) / 2.0
            };
            let w = (turn(1.0) - turn(-1.0)) / (2.0 * e);
            let mut only = [0.0; 3];
            only[k] = 1.0;
            let c = attitude_cov_ned(&only, &a);
            assert!(
                (c - w * w.transpose()).norm() < 1e-6,
                "angle {k}: {c} vs {w}"
            );
        }
    }

    /// The autopilot's roll and pitch move a forward camera's floor normal along the tangent
    /// basis's two directions: pitch along the first (a tilt about the camera's x axis), roll
    /// along the second (sideways), each by its own variance.
    #[test]
    fn roll_and_pitch_move_the_floor_normal_through_the_mount() {
        // the covariance of (roll only, pitch only) at an attitude: each against its diagonal
        let check = |mount: &Mount, att: &Attitude, roll: [f64; 2], pitch: [f64; 2]| {
            for (var, want) in [([1.0, 0.0, 0.0], roll), ([0.0, 1.0, 0.0], pitch)] {
                let c = normal_tangent_cov(mount, att, &var);
                let d = Matrix2::from_diagonal(&Vector2::new(want[0], want[1]));
                assert!((c - d).norm() < 1e-6, "{var:?}: {c} vs {d}");
            }
        };
        let mount = Mount::forward().with_offset(Attitude::from_deg(0.0, -45.0, 0.0));
        let level = Attitude::default();
        check(&mount, &level, [0.0, 1.0], [1.0, 0.0]);
        // the vehicle nose up 20°: roll turns about the pitched forward axis, which is 20° off
        // the floor's plane, so it moves the normal by cos 20° per radian
        let c2 = 20f64.to_radians().cos().powi(2);
        check(
            &mount,
            &Attitude::from_deg(0.0, 20.0, 0.0),
            [0.0, c2],
            [1.0, 0.0],
        );
        // a camera looking to the right: the vehicle's pitch tilts the floor sideways in the
        // image, its roll towards the camera
        let right = Mount::forward().with_offset(Attitude::from_deg(0.0, -45.0, 90.0));
        check(&right, &level, [1.0, 0.0], [0.0, 1.0]);
    }

    /// A step with no direction (a zero translation) is not given a length, which would state
    /// a zero step with zero covariance.
    #[test]
    fn a_step_with_no_direction_is_not_rescaled() {
        let s = CamStep {
            t_m: Vector3::zeros(),
            r_cam1_to_cam0: Matrix3::identity(),
            cov: SMatrix::identity(),
            calib: SMatrix::zeros(),
            inliers: 40,
        };
        assert!(rescaled(&s, 0.03, 1e-6).is_none());
        let s = CamStep {
            t_m: Vector3::new(0.0, 0.0, 2.0),
            ..s
        };
        let r = rescaled(&s, 0.03, 1e-6).expect("a direction");
        assert!((r.t_m - Vector3::new(0.0, 0.0, 0.03)).norm() < 1e-15);
        assert!((r.cov[(2, 2)] - 1e-6).abs() < 1e-15);
    }

    #[test]
    fn a_floor_steps_length_carries_its_own_noise_along_it() {
        // a step along camera z (forward), 3 cm; σ 2 mm along z, 5 mm across (x), and a
        // rotation variance that is not the length's
        let t = Vector3::new(0.0, 0.0, 0.03);
        let mut c = SMatrix::<f64, 6, 6>::zeros();
        c[(0, 0)] = 0.005f64.powi(2);
        c[(2, 2)] = 0.002f64.powi(2);
        c[(5, 5)] = 0.01;
        let (l, var) = length_of(&plane_step(t, Some(c))).expect("a length");
        assert!((l - 0.03).abs() < 1e-15);
        assert!((var - 4e-6).abs() < 1e-15, "{var}");
        // oblique: the variance along the step's own direction
        let t = Vector3::new(0.03, 0.0, 0.04);
        let (l, var) = length_of(&plane_step(t, Some(c))).expect("a length");
        let u = t / 0.05;
        let want = u.x * u.x * 25e-6 + u.z * u.z * 4e-6;
        assert!(
            (l - 0.05).abs() < 1e-15 && (var - want).abs() < 1e-15,
            "{var} vs {want}"
        );
        // no covariance, or no direction: no length stated
        assert!(length_of(&plane_step(t, None)).is_none());
        assert!(length_of(&plane_step(Vector3::zeros(), Some(c))).is_none());
    }
}
