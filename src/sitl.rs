//! Software-in-the-loop flight: the simulated vehicle, its IMU and altimeter, the rendered
//! downward camera and vouch's front end and estimator, stepped in lock-step on a simulated
//! clock (no sleeps, no wall clock in the loop: the same seed gives the same trajectory).
//!
//! The simulated world realises every uncertainty source the model states: the camera's true
//! focal length and principal point differ from the configured ones by draws of u_c and u_pp,
//! the IMU and altimeter carry their stated noise, and the estimate starts from the true position
//! plus a draw of u_x0, u_y0. Coverage over seeds then tests the propagation, not a tautology.

use crate::bridge::{pose_cov21, Bridge};
use crate::config::Config;
use crate::core::{Attitude, FrameInput, StepStatus};
use crate::vo::Tracker;
use nalgebra::Vector2;
use opencv::core::Mat;
use serde::Serialize;
use std::time::Instant;
use vouch_hal::mavio::pipe;
use vouch_sim::autopilot::SimAutopilot;
use vouch_sim::conditions::{apply as apply_conditions, ImageConditions};
use vouch_sim::ekf_ingest::{Ingest, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_FRD};
use vouch_sim::sensors::{latest_sample, normals, AltimeterModel, ImuModel};
use vouch_sim::{
    CameraModel, GroundTexture, Mission, Renderer, SimError, TruthState, Vehicle, VehicleParams,
};

/// Simulation step of the vehicle, µs (200 Hz).
pub const DT_US: u64 = 5_000;
const SENSOR_IMU: u64 = 1;
const SENSOR_ALT: u64 = 2;
const SENSOR_CALIB: u64 = 3;
const SENSOR_START: u64 = 4;

/// Ground texture of the world.
#[derive(Clone, Debug, PartialEq)]
pub enum TextureSpec {
    File {
        path: std::path::PathBuf,
        m_per_px: f64,
    },
    Procedural {
        seed: u64,
        size_px: i32,
        m_per_px: f64,
    },
}

/// Everything a simulated flight needs.
#[derive(Clone, Debug)]
pub struct SimSettings {
    pub mission: Mission,
    pub texture: TextureSpec,
    pub conditions: ImageConditions,
    pub seed: u64,
    /// Camera frame rate, Hz.
    pub fps: f64,
    pub vehicle: VehicleParams,
    pub imu: ImuModel,
    pub altimeter: AltimeterModel,
    /// Draw the camera's true intrinsics from the configured u_c and u_pp.
    pub draw_calibration_error: bool,
    /// Camera, front end, uncertainty and model (the camera size must be set).
    pub config: Config,
    /// How attitude and height reach the estimator and the pose reaches the autopilot.
    pub link: SensorPath,
}

/// The path between the simulated autopilot and vouch.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorPath {
    /// Real MAVLink 2 bytes through an in-process pipe: the simulated autopilot streams
    /// ATTITUDE and DISTANCE_SENSOR once asked, vouch's bridge decodes them, interpolates to the
    /// frame time and sends ODOMETRY back, which the autopilot takes through EKF3's rules.
    Mavlink,
    /// The sensor models sampled directly at frame time (no wire format).
    Direct,
}

/// One camera epoch during visual odometry.
#[derive(Clone, Debug, Serialize)]
pub struct Epoch {
    pub t_us: u64,
    pub truth_ned_m: [f64; 3],
    pub est_ned_m: [f64; 3],
    pub sigma_n_m: f64,
    pub sigma_e_m: f64,
    pub cov_ne_m2: f64,
    pub inliers: usize,
    pub status: &'static str,
    /// Wall-clock time of the front end and estimator for this frame, ms (not in the CSV).
    #[serde(skip)]
    pub ms: f64,
}

impl Epoch {
    /// Normalised estimation error squared of the horizontal position, eᵀΣ⁻¹e (χ², 2 dof when
    /// the stated covariance is honest); `None` for a singular covariance.
    pub fn nees(&self) -> Option<f64> {
        let (dn, de) = (
            self.est_ned_m[0] - self.truth_ned_m[0],
            self.est_ned_m[1] - self.truth_ned_m[1],
        );
        crate::core::nees_2d(
            dn,
            de,
            self.sigma_n_m.powi(2),
            self.cov_ne_m2,
            self.sigma_e_m.powi(2),
        )
    }
}

/// A finished flight.
#[derive(Clone, Debug)]
pub struct SimOutput {
    pub epochs: Vec<Epoch>,
    pub accepted_by_ekf: f64,
    /// The autopilot's ingest record (offered, accepted, rejections by reason, timeouts, resets).
    pub ekf: Ingest,
    /// What crossed the MAVLink link (empty in direct mode).
    pub bridge: Option<crate::bridge::BridgeStats>,
    pub failed_pairs: usize,
    /// True focal length and principal point of the simulated camera.
    pub true_camera: CameraModel,
    pub configured_focal_px: f64,
    /// Per-source variance contributions c_k²·u_k² of every updated step, each source alone and
    /// summed over the flight (the thesis's eq 2.16 view): (name, [var_n, var_e, cov_ne]) m².
    pub contributions: Vec<(&'static str, [f64; 3])>,
    /// The same, cumulated, at each epoch (in `epochs` order; zeros before the first update).
    pub contributions_by_epoch: Vec<Vec<f64>>,
}

/// The simulated camera's true intrinsics: the configured ones plus draws of u_c and u_pp
/// (unless `draw_calibration_error` is off).
pub fn true_camera(s: &SimSettings, est_cfg: &crate::core::EstimatorConfig) -> CameraModel {
    let intr = est_cfg.intrinsics;
    let unc = est_cfg.uncertainty;
    let calib = if s.draw_calibration_error {
        normals::<3>(s.seed, SENSOR_CALIB, 0)
    } else {
        [0.0; 3]
    };
    CameraModel {
        focal_px: intr.focal_px * (1.0 + unc.sigmas.u_focal_rel * calib[0]),
        cx_px: intr.cx_px + unc.sigmas.u_principal_px * calib[1],
        cy_px: intr.cy_px + unc.sigmas.u_principal_px * calib[2],
        width_px: intr.width_px as i32,
        height_px: intr.height_px as i32,
        r_cam_to_body: est_cfg.mount.r_cam_to_body,
    }
}

impl TextureSpec {
    /// Loads or generates the texture.
    ///
    /// # Errors
    /// Unreadable file, bad size.
    pub fn load(&self) -> Result<GroundTexture, SimError> {
        match self {
            TextureSpec::File { path, m_per_px } => GroundTexture::from_file(path, *m_per_px),
            TextureSpec::Procedural {
                seed,
                size_px,
                m_per_px,
            } => GroundTexture::procedural(*seed, *size_px, *m_per_px),
        }
    }
}

fn truth_at(hist: &[TruthState], t_us: u64) -> Option<&TruthState> {
    hist.get((t_us / DT_US) as usize)
}

/// Flies the mission. `progress(done, total)` is called once per camera frame.
///
/// # Errors
/// Texture, configuration or OpenCV errors.
pub fn run(s: &SimSettings, progress: &mut dyn FnMut(usize, usize)) -> Result<SimOutput, SimError> {
    let cfg = &s.config;
    let (w, h) = (cfg.camera.width_px, cfg.camera.height_px);
    if w == 0 || h == 0 {
        return Err(SimError::Invalid(
            "camera.width_px and height_px must be set for a simulated camera".into(),
        ));
    }
    if !(s.fps > 0.0 && s.fps.is_finite()) {
        return Err(SimError::Invalid(format!(
            "fps must be positive, got {}",
            s.fps
        )));
    }
    // the camera's geometry and calibration uncertainty (any model); the tracker is the model's
    let est_cfg = cfg.camera_geometry(w, h).map_err(SimError::Invalid)?;
    let intr = est_cfg.intrinsics;
    let unc = est_cfg.uncertainty;
    let true_cam = true_camera(s, &est_cfg);
    let tex = s.texture.load()?;
    let renderer = Renderer::new(&tex)?;

    // fly the whole mission first (cheap), keeping the truth history for the sensors
    let mut vehicle = Vehicle::new(&s.mission, s.vehicle, s.seed);
    let mut hist = vec![*vehicle.state()];
    let limit_us = 3_600_000_000u64;
    while !vehicle.done() && vehicle.state().t_us < limit_us {
        vehicle.step(DT_US);
        hist.push(*vehicle.state());
    }
    let period_us = (1e6 / s.fps).round() as u64;
    let is_frame = |t: u64, st: &TruthState| t.is_multiple_of(period_us) && st.vo;
    let total = hist
        .iter()
        .enumerate()
        .filter(|(j, st)| is_frame(*j as u64 * DT_US, st))
        .count();

    let imu = |t_us: u64| -> Option<Attitude> {
        let (k, ts) = latest_sample(t_us, s.imu.rate_hz, s.imu.latency_us)?;
        let st = truth_at(&hist, ts)?;
        let n = normals::<3>(s.seed, SENSOR_IMU, k);
        Some(Attitude {
            roll_rad: st.roll_rad + s.imu.u_roll_deg.to_radians() * n[0],
            pitch_rad: st.pitch_rad + s.imu.u_pitch_deg.to_radians() * n[1],
            yaw_rad: st.yaw_rad + s.imu.u_yaw_deg.to_radians() * n[2],
        })
    };
    let altimeter = |t_us: u64| -> Option<f64> {
        let (k, ts) = latest_sample(t_us, s.altimeter.rate_hz, s.altimeter.latency_us)?;
        let st = truth_at(&hist, ts)?;
        Some(-st.pos_ned_m.z + s.altimeter.u_m * normals::<1>(s.seed, SENSOR_ALT, k)[0])
    };

    let (ap_end, br_end) = pipe();
    let mut autopilot = SimAutopilot::new(ap_end.rx, ap_end.tx, s.seed, s.imu, s.altimeter);
    let mut bridge = Bridge::new(br_end.rx, br_end.tx);
    let mavlink = s.link == SensorPath::Mavlink;
    let mut vo: Option<Tracker> = None;
    let mut epochs = Vec::with_capacity(total);
    let mut ingest = Ingest::default();
    let mut failed = 0;
    let mut img = Mat::default();
    let mut scratch = vouch_sim::conditions::ConditionBuffers::default();
    let mut last_t: Option<u64> = None;
    let mut i = 0usize;
    let mut contributions: Vec<(&'static str, [f64; 3])> = Vec::new();
    let mut contributions_by_epoch: Vec<Vec<f64>> = Vec::new();
    for (j, truth) in hist.iter().enumerate() {
        let t = j as u64 * DT_US;
        if mavlink {
            let lag = (s.imu.latency_us / DT_US) as usize;
            autopilot.step(t, &hist[j.saturating_sub(lag)]);
            bridge.receive(t);
            bridge.poll_out(t);
            autopilot.receive(t);
        }
        if !is_frame(t, truth) {
            continue;
        }
        progress(i, total);
        i += 1;
        let truth = *truth;
        let contiguous = last_t.is_some_and(|l| t - l == period_us);
        last_t = Some(t);
        if !contiguous {
            // a new VO segment starts from the true position plus the initial uncertainty
            let n0 = normals::<2>(s.seed, SENSOR_START, t);
            let p0 = Vector2::new(
                truth.pos_ned_m.x + unc.sigmas.u_x0_m * n0[0],
                truth.pos_ned_m.y + unc.sigmas.u_y0_m * n0[1],
            );
            match vo.as_mut() {
                Some(v) => v.restart(p0),
                None => vo = Some(Tracker::new(cfg, w, h, p0).map_err(SimError::Invalid)?),
            }
        }
        let Some(vo) = vo.as_mut() else { continue };
        let sensors = if mavlink {
            bridge
                .attitude_at(t)
                .and_then(|a| bridge.height_at(t).map(|h| (a, h)))
                .ok()
        } else {
            imu(t).zip(altimeter(t))
        };
        let truth_ned = [truth.pos_ned_m.x, truth.pos_ned_m.y, truth.pos_ned_m.z];
        let Some((att, depth)) = sensors else {
            // stale or missing attitude/height: no pose, the chain restarts when they return
            failed += 1;
            let c = vo.covariance();
            let p = vo.position_ne_m();
            epochs.push(Epoch {
                t_us: t,
                truth_ned_m: truth_ned,
                est_ned_m: [p.x, p.y, f64::NAN],
                sigma_n_m: c.sigma_n_m(),
                sigma_e_m: c.sigma_e_m(),
                cov_ne_m2: c.cov_ne_m2(),
                inliers: 0,
                status: "stale_sensor",
                ms: 0.0,
            });
            contributions_by_epoch.push(contributions.iter().map(|(_, c)| c[0] + c[1]).collect());
            vo.interrupt();
            continue;
        };
        renderer.render(
            &truth.pos_ned_m,
            &truth.r_body_to_ned(),
            &true_cam,
            &mut img,
        )?;
        apply_conditions(
            &s.conditions,
            &mut img,
            s.seed ^ t.wrapping_mul(0x2545_F491_4F6C_DD1D),
            &mut scratch,
        )?;
        let started = Instant::now();
        let out = vo
            .process(
                i as u64,
                t,
                &img,
                FrameInput {
                    attitude: att,
                    depth_m: depth,
                },
            )
            .map_err(|er| SimError::Invalid(er.to_string()))?;
        let last = vo.ground().and_then(|g| g.estimator().last_model_step());
        if let (Some(o), Some(ms)) = (out.as_ref(), last) {
            if o.status == StepStatus::Updated {
                for (name, c) in ms.contributions.iter() {
                    match contributions.iter_mut().find(|(n, _)| n == name) {
                        Some((_, acc)) => {
                            for k in 0..3 {
                                acc[k] += c[k];
                            }
                        }
                        None => contributions.push((*name, *c)),
                    }
                }
            }
        }
        contributions_by_epoch.push(contributions.iter().map(|(_, c)| c[0] + c[1]).collect());
        let (pos, cov, status, inliers, resets) = match out {
            Some(o) => {
                let st = match o.status {
                    StepStatus::Updated => "ok",
                    StepStatus::NoEstimate(r) => {
                        failed += 1;
                        r.as_str()
                    }
                };
                (o.pos_ne_m, o.cov, st, o.inliers, o.reset_counter)
            }
            None => (vo.position_ne_m(), vo.covariance(), "start", 0, 0),
        };
        if status == "ok" || status == "start" {
            let c21 = pose_cov21(
                &cov,
                s.altimeter.u_m.powi(2),
                [
                    unc.sigmas.u_roll_rad.powi(2),
                    unc.sigmas.u_pitch_rad.powi(2),
                    unc.sigmas.u_yaw_rad.powi(2),
                ],
            );
            // quality 0–100: the inlier count, saturating at 100
            let quality = inliers.min(100) as i8;
            if mavlink {
                bridge.send_odometry(t, [pos.x, pos.y, -depth], &c21, &att, resets as u8, quality);
                autopilot.receive(t);
            } else {
                ingest.offer(
                    t,
                    MAV_FRAME_LOCAL_FRD,
                    MAV_FRAME_BODY_FRD,
                    &c21,
                    resets as u8,
                );
            }
        }
        let ms = started.elapsed().as_secs_f64() * 1e3;
        epochs.push(Epoch {
            t_us: t,
            truth_ned_m: truth_ned,
            est_ned_m: [pos.x, pos.y, -depth],
            sigma_n_m: cov.sigma_n_m(),
            sigma_e_m: cov.sigma_e_m(),
            cov_ne_m2: cov.cov_ne_m2(),
            inliers,
            status,
            ms,
        });
    }
    progress(total, total);
    Ok(SimOutput {
        epochs,
        accepted_by_ekf: if mavlink {
            autopilot.ingest.accepted_fraction()
        } else {
            ingest.accepted_fraction()
        },
        ekf: if mavlink {
            autopilot.ingest.clone()
        } else {
            ingest
        },
        bridge: mavlink.then(|| bridge.stats.clone()),
        failed_pairs: failed,
        true_camera: true_cam,
        configured_focal_px: intr.focal_px,
        contributions,
        contributions_by_epoch,
    })
}

/// Figures of merit of a flight (DESIGN.md definitions).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Summary {
    pub frames: usize,
    pub failed_pairs: usize,
    /// Truth path length over the VO epochs, m.
    pub distance_m: f64,
    pub rmse_m: f64,
    pub max_error_m: f64,
    pub final_error_m: f64,
    /// (estimated path length − true path length) / true path length, %.
    pub length_error_pct: f64,
    /// Fraction of (epoch, axis) samples, axes north and east, with |error| ≤ N·σ_axis.
    pub coverage_k1: f64,
    pub coverage_k2: f64,
    pub coverage_k3: f64,
    /// Mean of eᵀΣ⁻¹e for the horizontal error (χ², 2 dof: honest → 2).
    pub nees_mean: f64,
    pub ms_per_frame_median: f64,
    pub ms_per_frame_p99: f64,
    /// Fraction of estimates ArduPilot 4.7's EKF3 ingest rules accept (frame ids, covariance,
    /// rate, time order; not its innovation gate).
    pub accepted_by_ekf: f64,
    /// Final stated σ north / east, m.
    pub final_sigma_n_m: f64,
    pub final_sigma_e_m: f64,
}

/// Computes the summary.
pub fn summarize(o: &SimOutput) -> Summary {
    let ep = &o.epochs;
    let mut sq = 0.0;
    let mut max = 0.0f64;
    let mut cons = crate::core::Consistency::default();
    let (mut lt, mut le) = (0.0, 0.0);
    for (i, e) in ep.iter().enumerate() {
        let dn = e.est_ned_m[0] - e.truth_ned_m[0];
        let de = e.est_ned_m[1] - e.truth_ned_m[1];
        let err = dn.hypot(de);
        sq += err * err;
        max = max.max(err);
        cons.add(dn, de, e.sigma_n_m, e.sigma_e_m, e.cov_ne_m2);
        if i > 0 {
            let p = &ep[i - 1];
            lt += (e.truth_ned_m[0] - p.truth_ned_m[0]).hypot(e.truth_ned_m[1] - p.truth_ned_m[1]);
            le += (e.est_ned_m[0] - p.est_ned_m[0]).hypot(e.est_ned_m[1] - p.est_ned_m[1]);
        }
    }
    let n = ep.len().max(1) as f64;
    let mut ms: Vec<f64> = ep.iter().map(|e| e.ms).collect();
    ms.sort_by(f64::total_cmp);
    let q = |f: f64| crate::runtime::percentile(&ms, f);
    let last = ep.last();
    Summary {
        frames: ep.len(),
        failed_pairs: o.failed_pairs,
        distance_m: lt,
        rmse_m: (sq / n).sqrt(),
        max_error_m: max,
        final_error_m: last.map_or(f64::NAN, |e| {
            (e.est_ned_m[0] - e.truth_ned_m[0]).hypot(e.est_ned_m[1] - e.truth_ned_m[1])
        }),
        length_error_pct: if lt > 0.0 {
            100.0 * (le - lt) / lt
        } else {
            f64::NAN
        },
        coverage_k1: cons.coverage(1),
        coverage_k2: cons.coverage(2),
        coverage_k3: cons.coverage(3),
        nees_mean: cons.nees_mean(),
        ms_per_frame_median: q(0.5),
        ms_per_frame_p99: q(0.99),
        accepted_by_ekf: o.accepted_by_ekf,
        final_sigma_n_m: last.map_or(f64::NAN, |e| e.sigma_n_m),
        final_sigma_e_m: last.map_or(f64::NAN, |e| e.sigma_e_m),
    }
}

/// The trajectory as CSV (t_us, truth n/e/d, estimate n/e/d, σn, σe, cov_ne, inliers, status).
/// Deterministic: the same seed and config give the same bytes.
pub fn trajectory_csv(o: &SimOutput) -> String {
    let mut s = String::from("t_us,truth_n_m,truth_e_m,truth_d_m,est_n_m,est_e_m,est_d_m,sigma_n_m,sigma_e_m,cov_ne_m2,inliers,status\n");
    for e in &o.epochs {
        s.push_str(&format!(
            "{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.8},{},{}\n",
            e.t_us,
            e.truth_ned_m[0],
            e.truth_ned_m[1],
            e.truth_ned_m[2],
            e.est_ned_m[0],
            e.est_ned_m[1],
            e.est_ned_m[2],
            e.sigma_n_m,
            e.sigma_e_m,
            e.cov_ne_m2,
            e.inliers,
            e.status
        ));
    }
    s
}
