//! Software-in-the-loop flight: the simulated vehicle, its IMU and altimeter, the rendered
//! camera and vouch's per-frame step ([`FrameStep`], the one the vehicle runs), stepped in
//! lock-step on a simulated clock (no sleeps, no wall clock in the loop: the same seed gives the
//! same trajectory).
//!
//! The simulated world realises every uncertainty source the model states: the camera's true
//! focal length and principal point differ from the configured ones by draws of u_c and u_pp,
//! the IMU and altimeter carry their stated noise, and the estimate starts from the true position
//! plus a draw of u_x0, u_y0. Coverage over seeds then tests the propagation, not a tautology.

use crate::config::{Config, ConfigError};
use crate::core::{Attitude, FrameInput};
use crate::eval::record::{summarize_track, Epoch, TrackSummary};
use crate::flightlog::{transition_text, Event, Recorder, Tee};
use crate::mavlink::{Bridge, BridgeStats};
use crate::tracker::sensors::{Given, SensorSource, Unavailable};
use crate::tracker::{FrameStatus, FrameStep, TrackerError};
use nalgebra::Vector2;
use opencv::core::Mat;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;
use vouch_hal::mavio::pipe;
use vouch_sim::autopilot::SimAutopilot;
use vouch_sim::conditions::{apply as apply_conditions, ImageConditions};
use vouch_sim::ekf_ingest::{
    Ingest, Offered, MAV_ESTIMATOR_TYPE_VIO, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_FRD,
};
use vouch_sim::sensors::{latest_sample, normals, AltimeterModel, ImuModel};
use vouch_sim::world::WorldSettings;
use vouch_sim::{
    CameraModel, Mission, Renderer, SimError, TextureSpec, TruthState, Vehicle, VehicleParams,
    DT_US,
};

const SENSOR_IMU: u64 = 1;
const SENSOR_ALT: u64 = 2;
const SENSOR_CALIB: u64 = 3;
const SENSOR_START: u64 = 4;
const SENSOR_MOUNT: u64 = 5;
/// A mission is flown for at most this long of simulated time, µs (1 h).
pub const MAX_MISSION_US: u64 = 3_600_000_000;
/// The fastest simulated camera, Hz (the vehicle is stepped at 200 Hz).
pub const MAX_FPS: f64 = 200.0;

/// Why a simulated flight could not be flown.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    #[error(transparent)]
    World(#[from] SimError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Tracker(#[from] TrackerError),
    #[error("{0}")]
    Invalid(String),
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
    /// The simulated autopilot's firmware and EKF parameters.
    pub autopilot: vouch_sim::ekf_ingest::IngestParams,
    /// Write every delivered frame here as a dataset `vouch eval` reads (SUBVO layout).
    pub frames_out: Option<std::path::PathBuf>,
    /// Cut the autopilot's MAVLink stream periodically (`SensorPath::Mavlink` only).
    pub link_outage: Option<LinkOutage>,
}

/// A periodic cut of the autopilot's MAVLink stream: nothing it sends in the last `len_us` of
/// every `every_us` reaches vouch (a loose connector, a radio fade).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LinkOutage {
    pub every_us: u64,
    pub len_us: u64,
}

impl LinkOutage {
    /// Whether the stream is cut at `t_us`.
    pub fn cut(&self, t_us: u64) -> bool {
        self.every_us > 0 && t_us % self.every_us >= self.every_us.saturating_sub(self.len_us)
    }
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

/// A finished flight.
#[derive(Clone, Debug)]
pub struct SimOutput {
    pub epochs: Vec<Epoch>,
    pub accepted_by_ekf: f64,
    /// The autopilot's ingest record (offered, accepted, rejections by reason, timeouts, resets).
    pub ekf: Ingest,
    /// What crossed the MAVLink link (empty in direct mode).
    pub bridge: Option<BridgeStats>,
    pub failed_pairs: usize,
    /// The tracking gaps: bridged, and how the position was predicted through them.
    pub gaps: GapSummary,
    /// How often the motion prior's translation was corrected by phase correlation.
    pub prior_phase: PriorPhaseSummary,
    /// Measured pairs by the path their correspondences took (klt, klt_coarse, coarse, …).
    pub paths: BTreeMap<String, u64>,
    /// KLT passes whose earlier frame's grey levels were matched to the later one's.
    pub gain_matched: u64,
    /// True focal length and principal point of the simulated camera.
    pub true_camera: CameraModel,
    pub configured_focal_px: f64,
    /// Per-source variance contributions c_k²·u_k² of every updated step, each source alone and
    /// summed over the flight (the thesis's eq 2.16 view): (name, [var_n, var_e, cov_ne]) m².
    pub contributions: Vec<(&'static str, [f64; 3])>,
    /// The same, cumulated, at each epoch (in `epochs` order; zeros before the first update).
    pub contributions_by_epoch: Vec<Vec<f64>>,
    /// With the forward pipeline: what it did.
    pub forward: Option<crate::tracker::ForwardStats>,
    /// The vehicle finished the mission (false: cut at [`MAX_MISSION_US`]).
    pub mission_complete: bool,
    /// With the forward pipeline's own rotation (`rotation = "vo"`): each turn on the spot, the
    /// true heading change against VO's.
    pub turns: Vec<Turn>,
}

/// One turn of a flight whose heading VO measures itself: the true change of heading over it
/// and VO's, from the last frame before the turn to the first after it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Turn {
    /// Time of the frame before the turn, µs.
    pub t_us: u64,
    pub true_deg: f64,
    pub vo_deg: f64,
    /// VO − true, deg.
    pub error_deg: f64,
    /// |error| scaled to a 90° turn, deg.
    pub error_per_90_deg: f64,
}

/// Smallest heading change between frames that counts as turning, deg.
const TURNING_DEG: f64 = 0.5;
/// Frames without turning that still belong to the same turn.
const TURN_PAUSE_FRAMES: usize = 2;
/// Smallest turn reported, deg.
const MIN_TURN_DEG: f64 = 30.0;

/// The turns of a flight, from each frame's true heading and VO's (`None` without VO's own
/// heading) and its VO segment (a restart begins a new one: headings are compared within one).
pub fn turns_of(frames: &[(u64, f64, Option<f64>, u32)]) -> Vec<Turn> {
    use crate::core::geometry::wrap_pi;
    let turning: Vec<bool> = (0..frames.len())
        .map(|j| j > 0 && wrap_pi(frames[j].1 - frames[j - 1].1).to_degrees().abs() > TURNING_DEG)
        .collect();
    let mut out = Vec::new();
    let mut j = 1;
    while j < frames.len() {
        if !turning[j] {
            j += 1;
            continue;
        }
        // the turn: from frame j − 1 to the last turning frame before a longer pause
        let start = j - 1;
        let mut end = j;
        let mut k = j + 1;
        while k < frames.len() && k <= end + TURN_PAUSE_FRAMES + 1 {
            if turning[k] {
                end = k;
            }
            k += 1;
        }
        j = end + 1;
        let (a, b) = (&frames[start], &frames[end]);
        let (Some(va), Some(vb)) = (a.2, b.2) else {
            continue;
        };
        if a.3 != b.3 {
            continue;
        }
        // the true change summed frame by frame (a turn may pass 180°)
        let truth: f64 = (start + 1..=end)
            .map(|i| wrap_pi(frames[i].1 - frames[i - 1].1))
            .sum();
        if truth.to_degrees().abs() < MIN_TURN_DEG {
            continue;
        }
        let err = wrap_pi(vb - va - truth);
        let vo = truth + err;
        out.push(Turn {
            t_us: a.0,
            true_deg: truth.to_degrees(),
            vo_deg: vo.to_degrees(),
            error_deg: err.to_degrees(),
            error_per_90_deg: err.to_degrees().abs() * 90.0 / truth.to_degrees().abs(),
        });
    }
    out
}

/// The rendered frames as a dataset in the SUBVO layout `vouch eval` reads: `images/` named by
/// capture time (`frame_HH_MM_SS.mmm.png`, lossless), `gt1.csv` (the vehicle's east and north,
/// cm, one row per image) and `camera_truth.json` (the true camera the frames were rendered
/// with; not a calibration file: `vouch eval` does not read it, so the dataset is evaluated as
/// an uncalibrated one would be).
struct FramesOut {
    dir: std::path::PathBuf,
    gt: std::io::BufWriter<std::fs::File>,
    gt_path: std::path::PathBuf,
}

impl FramesOut {
    fn io(p: &std::path::Path, e: impl std::fmt::Display) -> SitlError {
        SitlError::Invalid(format!("--frames-out {}: {e}", p.display()))
    }
    fn create(dir: &std::path::Path, cam: &CameraModel) -> Result<Self, SitlError> {
        let images = dir.join("images");
        std::fs::create_dir_all(&images).map_err(|e| Self::io(&images, e))?;
        if std::fs::read_dir(&images)
            .map_err(|e| Self::io(&images, e))?
            .next()
            .is_some()
        {
            return Err(Self::io(
                &images,
                "not empty (a dataset is written into an empty folder)",
            ));
        }
        let m = cam.r_cam_to_body;
        let mount: Vec<[f64; 3]> = (0..3).map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]]).collect();
        let truth = serde_json::json!({
            "what": "the camera these frames were rendered with (vouch sim --frames-out); not read by vouch eval",
            "focal_px": cam.focal_px, "cx_px": cam.cx_px, "cy_px": cam.cy_px,
            "width_px": cam.width_px, "height_px": cam.height_px,
            "r_cam_to_body": mount,
        });
        let p = dir.join("camera_truth.json");
        std::fs::write(&p, truth.to_string()).map_err(|e| Self::io(&p, e))?;
        let gt_path = dir.join("gt1.csv");
        let mut gt = std::io::BufWriter::new(
            std::fs::File::create(&gt_path).map_err(|e| Self::io(&gt_path, e))?,
        );
        use std::io::Write as _;
        writeln!(gt, "X Position (cm),Z Position (cm)").map_err(|e| Self::io(&gt_path, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            gt,
            gt_path,
        })
    }
    fn push(&mut self, t_us: u64, truth: &TruthState, img: &Mat) -> Result<(), SitlError> {
        let ms = t_us / 1000;
        let name = format!(
            "frame_{:02}_{:02}_{:02}.{:03}.png",
            ms / 3_600_000,
            ms / 60_000 % 60,
            ms / 1000 % 60,
            ms % 1000
        );
        let p = self.dir.join("images").join(name);
        let written = opencv::imgcodecs::imwrite(&p, img, &opencv::core::Vector::new())
            .map_err(|e| Self::io(&p, e))?;
        if !written {
            return Err(Self::io(&p, "the image was not written"));
        }
        use std::io::Write as _;
        writeln!(
            self.gt,
            "{:.4},{:.4}",
            truth.pos_ned_m.y * 100.0,
            truth.pos_ned_m.x * 100.0
        )
        .and_then(|()| self.gt.flush())
        .map_err(|e| Self::io(&self.gt_path, e))
    }
}

/// The simulated camera's true intrinsics: the configured ones plus draws of u_c and u_pp
/// (unless `draw_calibration_error` is off). A forward camera whose tracker assumes the vehicle
/// level on its mount (`essential.rotation = "vo"`) is also mounted off by a roll and a pitch
/// drawn from `essential.u_level_deg` each: the assumption's error, one for the flight.
pub fn true_camera(s: &SimSettings, est_cfg: &crate::core::EstimatorConfig) -> CameraModel {
    let intr = est_cfg.intrinsics;
    let unc = est_cfg.uncertainty;
    let calib = if s.draw_calibration_error {
        normals::<3>(s.seed, SENSOR_CALIB, 0)
    } else {
        [0.0; 3]
    };
    let level_assumed = s.config.model == crate::config::ModelChoice::Essential
        && s.config.essential.rotation == crate::config::RotationSource::Vo;
    let r_cam_to_body = if s.draw_calibration_error && level_assumed {
        let [roll, pitch] = normals::<2>(s.seed, SENSOR_MOUNT, 0)
            .map(|z| z * s.config.essential.u_level_deg.to_radians());
        *nalgebra::Rotation3::from_euler_angles(roll, pitch, 0.0).matrix()
            * est_cfg.mount.r_cam_to_body
    } else {
        est_cfg.mount.r_cam_to_body
    };
    CameraModel {
        focal_px: intr.focal_px * (1.0 + unc.sigmas.u_focal_rel * calib[0]),
        cx_px: intr.cx_px + unc.sigmas.u_principal_px * calib[1],
        cy_px: intr.cy_px + unc.sigmas.u_principal_px * calib[2],
        width_px: intr.width_px as i32,
        height_px: intr.height_px as i32,
        r_cam_to_body,
    }
}

/// The real-time world of `vouch run` for these settings: the same mission, vehicle, sensors,
/// texture and true camera as the lock-step flight.
///
/// # Errors
/// The camera size or focal length is not configured.
pub fn world_settings(s: &SimSettings) -> Result<WorldSettings, SitlError> {
    let c = &s.config.camera;
    let ec = s.config.camera_geometry(c.width_px, c.height_px)?;
    Ok(WorldSettings {
        mission: s.mission.clone(),
        vehicle: s.vehicle,
        imu: s.imu,
        altimeter: s.altimeter,
        seed: s.seed,
        fps: s.fps,
        texture: s.texture.clone(),
        camera: true_camera(s, &ec),
        autopilot: s.autopilot,
    })
}

fn truth_at(hist: &[TruthState], t_us: u64) -> Option<&TruthState> {
    hist.get((t_us / DT_US) as usize)
}

/// Flies the mission. `progress(done, total)` is called once per camera frame.
///
/// # Errors
/// Texture, configuration or OpenCV errors.
pub fn run(
    s: &SimSettings,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<SimOutput, SitlError> {
    run_recorded(s, progress, None)
}

/// [`run`], recording the flight to a flight log ([`crate::flightlog`]): every frame, the
/// sensors aligned to it, the poses, the estimator's health once per simulated second, and every
/// MAVLink frame vouch sent.
///
/// # Errors
/// As [`run`].
pub fn run_recorded(
    s: &SimSettings,
    progress: &mut dyn FnMut(usize, usize),
    rec: Option<&Recorder>,
) -> Result<SimOutput, SitlError> {
    let cfg = &s.config;
    let (w, h) = (cfg.camera.width_px, cfg.camera.height_px);
    if w == 0 || h == 0 {
        return Err(SitlError::Invalid(
            "camera.width_px and height_px must be set for a simulated camera".into(),
        ));
    }
    if !(s.fps.is_finite() && s.fps > 0.0 && s.fps <= MAX_FPS) {
        return Err(SitlError::Invalid(format!(
            "fps must be in (0, {MAX_FPS}] Hz, got {}",
            s.fps
        )));
    }
    // the camera's geometry and calibration uncertainty (any model); the tracker is the model's
    let est_cfg = cfg.camera_geometry(w, h)?;
    let intr = est_cfg.intrinsics;
    let unc = est_cfg.uncertainty;
    let true_cam = true_camera(s, &est_cfg);
    let tex = s.texture.load()?;
    let renderer = Renderer::new(&tex)?;

    // fly the whole mission first (cheap), keeping the truth history for the sensors
    let mut vehicle = Vehicle::new(&s.mission, s.vehicle, s.seed);
    let mut hist = vec![*vehicle.state()];
    while !vehicle.done() && vehicle.state().t_us < MAX_MISSION_US {
        vehicle.step(DT_US);
        hist.push(*vehicle.state());
    }
    let mission_complete = vehicle.done();
    if !mission_complete {
        tracing::warn!(
            "sim: the mission was cut at {} s of simulated time",
            MAX_MISSION_US / 1_000_000
        );
    }
    // frames at multiples of the period, on the vehicle's 5 ms steps
    let period_us = ((1e6 / s.fps / DT_US as f64).round().max(1.0) as u64) * DT_US;
    let is_frame = |t: u64, st: &TruthState| t.is_multiple_of(period_us) && st.vo;
    let total = hist
        .iter()
        .enumerate()
        .filter(|(j, st)| is_frame(*j as u64 * DT_US, st))
        .count();
    if total < 2 {
        return Err(SitlError::Invalid(format!(
            "the mission gives {total} camera frame(s) with visual odometry at {} Hz: no step to measure",
            s.fps
        )));
    }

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
    autopilot.set_params(s.autopilot);
    let mut bridge = Bridge::new(br_end.rx, Tee::new(br_end.tx, rec.is_some()));
    let mavlink = s.link == SensorPath::Mavlink;
    let mut step = FrameStep::new(cfg);
    let mut epochs = Vec::with_capacity(total);
    let mut ingest = Ingest::new(s.autopilot);
    let mut failed = 0;
    let mut img = Mat::default();
    let mut scratch = vouch_sim::conditions::ConditionBuffers::default();
    let mut last_t: Option<u64> = None;
    let mut i = 0usize;
    let mut next_health_us = 0u64;
    let mut contributions: Vec<(&'static str, [f64; 3])> = Vec::new();
    let mut contributions_by_epoch: Vec<Vec<f64>> = Vec::new();
    // per frame: time, true heading, VO's own heading, VO segment
    let mut headings: Vec<(u64, f64, Option<f64>, u32)> = Vec::new();
    let mut segment = 0u32;
    let mut dataset = s
        .frames_out
        .as_deref()
        .map(|d| FramesOut::create(d, &true_cam))
        .transpose()?;
    for (j, truth) in hist.iter().enumerate() {
        let t = j as u64 * DT_US;
        if mavlink {
            let lag = (s.imu.latency_us / DT_US) as usize;
            if !s.link_outage.is_some_and(|o| o.cut(t)) {
                autopilot.step(t, &hist[j.saturating_sub(lag)]);
            }
            bridge.receive(t);
            bridge.poll_out(t);
            autopilot.receive(t);
            if let Some(r) = rec {
                r.mavlink_out(t, &bridge.writer_mut().take());
            }
        }
        if let Some(r) = rec {
            if t >= next_health_us {
                next_health_us = t + 1_000_000;
                let mut h = step.health();
                h.time_us = t;
                r.health(&h);
            }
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
            let start = Vector2::new(
                truth.pos_ned_m.x + unc.sigmas.u_x0_m * n0[0],
                truth.pos_ned_m.y + unc.sigmas.u_y0_m * n0[1],
            );
            step.restart(start);
            segment += 1;
            if let Some(r) = rec {
                r.event(
                    t,
                    Event::Restart {
                        start_ne_m: [start.x, start.y],
                    },
                );
            }
        }
        if s.conditions.dropped(s.seed, t) {
            // the camera never delivers it: the next frame's sequence number jumps
            continue;
        }
        renderer.render(
            &truth.pos_ned_m,
            &truth.r_body_to_ned(),
            &true_cam,
            &mut img,
        )?;
        renderer.apply_water(
            &s.conditions,
            s.seed,
            t as f64 * 1e-6,
            &truth.pos_ned_m,
            &truth.r_body_to_ned(),
            &true_cam,
            &mut img,
        )?;
        let mut frame_conditions = s.conditions;
        frame_conditions.exposure_gain = s.conditions.exposure_at(s.seed, t);
        apply_conditions(
            &frame_conditions,
            &mut img,
            s.seed ^ t.wrapping_mul(0x2545_F491_4F6C_DD1D),
            &mut scratch,
        )?;
        if let Some(ds) = &mut dataset {
            ds.push(t, &truth, &img)?;
        }
        let direct;
        let sensors: &dyn SensorSource = if mavlink {
            bridge.rings()
        } else {
            direct = Given(
                imu(t)
                    .zip(altimeter(t))
                    .map(|(attitude, depth_m)| FrameInput {
                        attitude,
                        depth_m,
                        held_var: [0.0; 4],
                    })
                    .ok_or(Unavailable::NoData),
            );
            &direct
        };
        let started = Instant::now();
        let rep = step.on_frame(t, i as u64, t, &img, sensors)?;
        if let Some(r) = rec {
            r.frame(t, i as u64, t, &img, sensors, &rep);
            if let Some((level, text)) = rep.transition.map(|tr| transition_text(&tr, i as u64)) {
                r.log(t, level, text);
            }
        }
        if mavlink {
            bridge.set_estimator_health(step.flags(), step.reason().map_or(0, |r| r.code()));
        }
        if let Some(p) = rep.pose {
            if mavlink {
                bridge.send_pose(t, &p);
                autopilot.receive(t);
                if let Some(r) = rec {
                    r.mavlink_out(t, &bridge.writer_mut().take());
                }
            } else {
                // direct mode: no bridge, so the covariance is offered as stated
                ingest.offer(&Offered {
                    t_us: t,
                    frame_id: MAV_FRAME_LOCAL_FRD,
                    child_frame_id: MAV_FRAME_BODY_FRD,
                    cov21: &p.pose_covariance,
                    reset_counter: p.reset_counter as u8,
                    quality: Some(p.quality.min(100) as i8),
                    estimator_type: MAV_ESTIMATOR_TYPE_VIO,
                });
            }
        }
        let ms = started.elapsed().as_secs_f64() * 1e3;
        if rep.status == FrameStatus::Updated {
            let last = step
                .tracker()
                .and_then(|tr| tr.ground())
                .and_then(|g| g.estimator().last_model_step());
            for (name, c) in last.iter().flat_map(|ms| ms.contributions.iter()) {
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
        contributions_by_epoch.push(contributions.iter().map(|(_, c)| c[0] + c[1]).collect());
        let stale = matches!(rep.status, FrameStatus::Stale(..));
        if stale || matches!(rep.status, FrameStatus::NoEstimate(_)) {
            failed += 1;
        }
        let down = rep.sensors.map_or(f64::NAN, |f| -f.depth_m);
        headings.push((
            t,
            truth.yaw_rad,
            step.tracker()
                .and_then(|tr| tr.forward())
                .and_then(|f| f.vo_heading_rad()),
            segment,
        ));
        epochs.push(Epoch {
            t_us: t,
            truth_ned_m: [truth.pos_ned_m.x, truth.pos_ned_m.y, truth.pos_ned_m.z],
            est_ned_m: [rep.pos_ne_m.x, rep.pos_ne_m.y, down],
            sigma_n_m: rep.cov.sigma_n_m(),
            sigma_e_m: rep.cov.sigma_e_m(),
            cov_ne_m2: rep.cov.cov_ne_m2(),
            inliers: rep.inliers,
            status: rep.status.label(),
            ms: if stale { 0.0 } else { ms },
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
        gaps: GapSummary::of(&step.counts()),
        prior_phase: step.tracker().and_then(|t| t.ground()).map_or_else(
            PriorPhaseSummary::default,
            |g| {
                let (corrected, refused) = g.phase_corrections();
                PriorPhaseSummary { corrected, refused }
            },
        ),
        paths: step
            .tracker()
            .map(|t| {
                t.path_counts()
                    .into_iter()
                    .map(|(p, n)| (p.as_str().to_string(), n))
                    .collect()
            })
            .unwrap_or_default(),
        gain_matched: step.tracker().map_or(0, |t| t.gain_matches()),
        true_camera: true_cam,
        configured_focal_px: intr.focal_px,
        contributions,
        contributions_by_epoch,
        forward: step.tracker().and_then(|t| t.forward()).map(|f| f.stats()),
        mission_complete,
        turns: turns_of(&headings),
    })
}

/// The tracking gaps of a flight: how many were bridged (a later frame measured against the
/// last good keyframe), the frames they spanned, the longest, and how the position was
/// predicted at the frames without an estimate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct GapSummary {
    pub bridged: u64,
    pub frames_bridged: u64,
    pub longest_bridge_s: f64,
    pub predicted_link_velocity: u64,
    pub predicted_last_velocity: u64,
    pub held: u64,
}

impl GapSummary {
    pub fn of(c: &crate::tracker::FrameCounts) -> Self {
        Self {
            bridged: c.gaps_bridged,
            frames_bridged: c.gap_frames_bridged,
            longest_bridge_s: c.longest_bridge_s,
            predicted_link_velocity: c.gap_link_velocity,
            predicted_last_velocity: c.gap_last_velocity,
            held: c.gap_held,
        }
    }
}

/// The frames whose motion prior phase correlation corrected before KLT started from it, and
/// those whose correlation was refused (a weak peak or a large offset: the prior kept);
/// `frontend.klt_prior_phase`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct PriorPhaseSummary {
    pub corrected: u64,
    pub refused: u64,
}

/// Figures of merit of a flight (DESIGN.md definitions).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Summary {
    #[serde(flatten)]
    pub track: TrackSummary,
    pub failed_pairs: usize,
    #[serde(default)]
    pub gaps: GapSummary,
    #[serde(default)]
    pub prior_phase: PriorPhaseSummary,
    /// Measured pairs by the path their correspondences took: `klt` the fast path, the rest
    /// fallbacks (`klt_coarse`, `coarse`) or descriptor paths.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub paths: BTreeMap<String, u64>,
    /// KLT passes whose earlier frame's grey levels were matched to the later one's first (an
    /// exposure change between them, `frontend.klt_gain`).
    #[serde(default)]
    pub gain_matched: u64,
    /// Fraction of estimates ArduPilot 4.7's EKF3 ingest rules accept (frame ids, covariance,
    /// rate, time order; not its innovation gate).
    pub accepted_by_ekf: f64,
    /// The vehicle finished the mission (false: cut at 1 h of simulated time).
    #[serde(default = "complete")]
    pub mission_complete: bool,
    /// With VO's own heading: each turn, true against measured.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub turns: Vec<Turn>,
}

fn complete() -> bool {
    true
}

/// Computes the summary.
pub fn summarize(o: &SimOutput) -> Summary {
    Summary {
        track: summarize_track(&o.epochs),
        failed_pairs: o.failed_pairs,
        gaps: o.gaps,
        prior_phase: o.prior_phase,
        paths: o.paths.clone(),
        gain_matched: o.gain_matched,
        accepted_by_ekf: o.accepted_by_ekf,
        mission_complete: o.mission_complete,
        turns: o.turns.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A straight leg, a 90° turn at 3° per frame with a one-frame pause inside, a leg, a
    /// turn through ±180° that VO under-measures by 2°, and a turn cut by a restart.
    #[test]
    fn turns_are_found_and_compared() {
        let mut f: Vec<(u64, f64, Option<f64>, u32)> = Vec::new();
        let mut push = |truth_deg: f64, vo_deg: f64, seg: u32| {
            let t = f.len() as u64 * 100_000;
            f.push((
                t,
                crate::core::geometry::wrap_pi(truth_deg.to_radians()),
                Some(crate::core::geometry::wrap_pi(vo_deg.to_radians())),
                seg,
            ));
        };
        for _ in 0..5 {
            push(0.0, 0.0, 0);
        }
        for k in 1..=30 {
            let d = 3.0 * f64::from(k);
            push(d, d * 1.01, 0);
            if k == 15 {
                push(d, d * 1.01, 0);
            }
        }
        for _ in 0..5 {
            push(90.0, 90.9, 0);
        }
        // 150° → 270° (through 180°), VO 2° short
        for k in 1..=40 {
            let d = 90.0 + 4.5 * f64::from(k);
            push(d, 90.9 + (4.5 - 0.05) * f64::from(k), 0);
        }
        for _ in 0..5 {
            push(270.0, 268.9, 0);
        }
        // a turn across a restart: not compared
        for k in 1..=20 {
            push(270.0 + 3.0 * f64::from(k), 0.0, 1);
        }
        push(330.0, 0.0, 1);
        let t = turns_of(&f);
        assert_eq!(t.len(), 2, "{t:?}");
        assert!((t[0].true_deg - 90.0).abs() < 1e-9, "{t:?}");
        assert!((t[0].error_deg - 0.9).abs() < 1e-9, "{t:?}");
        assert!((t[0].error_per_90_deg - 0.9).abs() < 1e-9, "{t:?}");
        assert!((t[1].true_deg - 180.0).abs() < 1e-9, "{t:?}");
        assert!((t[1].error_deg + 2.0).abs() < 1e-9, "{t:?}");
        assert!((t[1].error_per_90_deg - 1.0).abs() < 1e-9, "{t:?}");
    }
}
