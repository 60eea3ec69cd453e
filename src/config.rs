//! Typed configuration, loaded from TOML. Every key carries its unit in its name; degrees in the
//! file, radians inside. Unknown or ill-typed keys are errors that name the file, the key and what
//! was expected.

use crate::core::{
    Attitude, DepthSource, DisparityStatistic, EpochCorrelation, EstimatorConfig, Intrinsics,
    ModelKind, Mount, PixelAveraging, PixelSigma, SourceSigmas, UncertaintyModel,
};
use crate::frontend::pipeline::Undistort;
use crate::frontend::FrontEndConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Configuration error with the place it came from.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("config {path}: key `{key}`: {msg}")]
    Key {
        path: PathBuf,
        key: String,
        msg: String,
    },
    /// A configuration that parsed but cannot run this command or these images.
    #[error("{key}: {msg}")]
    Unusable { key: &'static str, msg: String },
}

/// The default ceiling on ranges from the rangefinder, m (`companion.max_range_m`).
pub const DEFAULT_MAX_RANGE_M: f64 = 500.0;

/// The message the pose goes out as.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseOutput {
    /// ODOMETRY (331), frames LOCAL_FRD/BODY_FRD, covariance, reset_counter, quality.
    #[default]
    Odometry,
    /// VISION_POSITION_ESTIMATE (102) with covariance and reset_counter.
    VisionPositionEstimate,
}

/// Whole configuration file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Measurement model: "attitude" (eq 2.10–2.16, default) or "nadir" (eq 2.1–2.6).
    pub model: ModelChoice,
    pub camera: CameraConfig,
    pub frontend: FrontEndConfig,
    pub uncertainty: UncertaintyConfig,
    /// The forward-camera pipeline (`model = "essential"`).
    pub essential: EssentialConfig,
    /// `vouch run`: links, camera, services (ignored by the offline commands).
    pub companion: CompanionConfig,
}

/// The companion runtime (`vouch run`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompanionConfig {
    /// Autopilot link: `serial:DEV:BAUD`, `udpin:HOST:PORT`, `udpout:HOST:PORT`,
    /// `tcpout:HOST:PORT`, `tlog:FILE[@fast]`, or `sim` (the simulated autopilot, over UDP
    /// loopback).
    pub link: String,
    /// Camera: `v4l2:/dev/video0[@WxH][,exposure=MS][,gain=G]`, `rtsp://HOST[:PORT]/PATH`,
    /// `gst:PIPELINE`, `video:FILE[@FPS]`, `images:DIR[@FPS]`, `sim`.
    pub camera: String,
    /// "odometry" (ODOMETRY 331) or "vision_position_estimate" (102).
    pub output: PoseOutput,
    /// iceoryx2 configuration file, relative to this file's folder (iceoryx2 does not look in
    /// configs/ by itself); empty = iceoryx2's built-in defaults.
    pub iceoryx2_config: String,
    /// No frame for this long: the camera counts as stalled (health flag, VO chain restarts), ms.
    pub camera_timeout_ms: u64,
    /// Health sample period of every role, ms.
    pub health_period_ms: u64,
    /// Downward rangefinder read by vouch itself instead of the autopilot's DISTANCE_SENSOR:
    /// "" (none) or "can:IFACE" (DroneCAN range_sensor.Measurement over SocketCAN).
    pub rangefinder: String,
    /// The autopilot's MAVLink system and component ids; unset: the first HEARTBEAT of an
    /// autopilot on the link (not a ground station, not a companion) is locked onto. Sensor
    /// messages from anyone else are counted and ignored.
    pub autopilot_system_id: Option<u8>,
    pub autopilot_component_id: Option<u8>,
    /// A component of the autopilot's system whose DISTANCE_SENSOR is taken too (a
    /// rangefinder, DVL or sonar speaking MAVLink itself); unset: only the autopilot's.
    pub rangefinder_component_id: Option<u8>,
    /// Ranges above this are rejected (counted), m.
    pub max_range_m: f64,
    /// MAVLink 2 signing: 64 hex digits or "passphrase:TEXT"; unsigned input is then rejected
    /// and counted, and vouch signs what it sends. Unset: no signing.
    pub signing_key: Option<String>,
    /// How the pose covariance is sent: "auto" (rescaled so the firmware found makes the
    /// stated σ of it: ArduPilot 4.1–4.7 and 4.8+ read it differently, PX4 per axis), "cbrt" /
    /// "sqrt" (as ArduPilot ≤ 4.7 / ≥ 4.8 reads it, whatever is reported), "as_stated".
    pub ekf_covariance: CovarianceMode,
    /// EKF origin [latitude °, longitude °, altitude m AMSL] set when the autopilot has none
    /// (GNSS-denied: ArduPilot needs one before it fuses the poses); unset: not set.
    pub origin: Option<[f64; 3]>,
    /// The simulated world behind `camera = "sim"` / `link = "sim"`.
    pub sim: CompanionSim,
}

impl CompanionConfig {
    /// `origin` as an [`Origin`].
    pub fn origin(&self) -> Option<Origin> {
        self.origin.map(|[lat_deg, lon_deg, alt_m]| Origin {
            lat_deg,
            lon_deg,
            alt_m,
        })
    }
}

impl Default for CompanionConfig {
    fn default() -> Self {
        Self {
            link: "sim".into(),
            camera: "sim".into(),
            output: PoseOutput::Odometry,
            iceoryx2_config: String::new(),
            camera_timeout_ms: 500,
            health_period_ms: 1000,
            rangefinder: String::new(),
            autopilot_system_id: None,
            autopilot_component_id: None,
            rangefinder_component_id: None,
            max_range_m: DEFAULT_MAX_RANGE_M,
            signing_key: None,
            ekf_covariance: CovarianceMode::Auto,
            origin: None,
            sim: CompanionSim::default(),
        }
    }
}

/// Simulated world of `vouch run` (real time, unlike the lock-step `vouch sim`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompanionSim {
    /// `delivery`, `square` or a mission file.
    pub mission: String,
    pub seed: u64,
    /// Camera rate, Hz.
    pub fps: f64,
    /// Ground texture image (empty = procedural from the seed).
    pub texture: String,
    /// Ground size of one texture pixel, m.
    pub texture_m_per_px: f64,
    /// The simulated autopilot's firmware: "ardupilot-4.6", "ardupilot-4.8" or "px4-1.15".
    pub autopilot: vouch_sim::ekf_ingest::SimFirmware,
}

impl Default for CompanionSim {
    fn default() -> Self {
        Self {
            mission: "delivery".into(),
            seed: 1,
            fps: 10.0,
            texture: String::new(),
            texture_m_per_px: 0.05,
            autopilot: vouch_sim::ekf_ingest::SimFirmware::default(),
        }
    }
}

/// The measurement model of a configuration: one of the two ground models (downward or
/// oblique camera over a flat ground, [`ModelKind`]) or the essential-matrix pipeline of a
/// forward/oblique camera (thesis 2.3.3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ModelChoice {
    /// Eq 2.1–2.6.
    Nadir,
    /// Eq 2.10–2.16 (default).
    #[default]
    Attitude,
    /// Eq 2.17–2.23: essential matrix between consecutive frames, step length from the floor
    /// or a configured speed (`[essential]`). `vouch run` only (datasets: `vouch eval`).
    Essential,
}

impl ModelChoice {
    pub fn as_str(self) -> &'static str {
        match self {
            ModelChoice::Nadir => "nadir",
            ModelChoice::Attitude => "attitude",
            ModelChoice::Essential => "essential",
        }
    }

    /// The ground model, or why there is none.
    ///
    /// # Errors
    /// `essential`, which is not a ground model.
    pub fn ground(self) -> Result<ModelKind, ConfigError> {
        match self {
            ModelChoice::Nadir => Ok(ModelKind::Nadir),
            ModelChoice::Attitude => Ok(ModelKind::Attitude),
            ModelChoice::Essential => Err(ConfigError::Unusable {
                key: "model",
                msg: "model = \"essential\" is the forward-camera pipeline of `vouch run`, `vouch sim` and \
                 `vouch montecarlo` (datasets: `vouch eval`); this command runs the ground models: \
                 set model = \"attitude\" or \"nadir\""
                    .into(),
            }),
        }
    }
}

/// How the essential-matrix pipeline gets the length of a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StepScale {
    /// The altitude (rangefinder / DVL / altimeter height above a flat floor) through the
    /// floor's homography between the two frames (default).
    #[default]
    Floor,
    /// `speed_m_s` × the time between the frames.
    Speed,
    /// Given with each frame by the caller: evaluation against ground truth only (`vouch eval
    /// --scale gt`); a vehicle has no such input.
    Given,
}

/// Where the forward pipeline's heading comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RotationSource {
    /// The autopilot's attitude at each frame (default on a vehicle: the AHRS's rotation is
    /// better than a frame-to-frame one and needs no initial alignment).
    #[default]
    Attitude,
    /// No attitude source (datasets, a crawler): the vehicle is taken as level on its mount and
    /// its heading is integrated from each step's rotation; the heading's error carries forward.
    Vo,
}

/// Which solver gives each step's direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum MotionModel {
    /// "floor" with `scale = "floor"`, otherwise "essential" (default).
    #[default]
    Auto,
    /// The floor's homography with the floor normal known (rotation and t/d by Gauss–Newton);
    /// E where no floor is found.
    Floor,
    /// The essential matrix (thesis 2.3.3).
    Essential,
}

/// The per-step noise of the forward pipeline's step covariance.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum StepNoise {
    /// The solver's residuals alone (E: the inliers' Sampson residuals through the pose
    /// solution; floor: the transfer residuals through the Gauss–Newton).
    Residuals,
    /// The residuals' covariance raised, parameter by parameter, to at least the Type A spread
    /// of consecutive steps' parameters along the sequence (causal, robust: the median
    /// difference), default: on real frames the residuals miss most of the per-step noise
    /// (docs/underwater.md).
    #[default]
    Sequence,
}

/// `model = "essential"`: the forward/oblique camera pipeline of `vouch run`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EssentialConfig {
    /// Detector: MEF corners tracked by KLT (as fast as the downward front end; in SITL as
    /// accurate as AKAZE, the thesis's best underwater, at a seventh of the cost: docs/underwater.md).
    pub detector: crate::frontend::DetectorKind,
    /// "auto": descriptors matched for the detectors that have them (AKAZE, ORB, SIFT, …), KLT
    /// for the corner detectors (MEF, Harris, FAST), whose tracks carry from frame to frame and
    /// are re-detected only when they run low, with ORB on small images re-acquiring a pair KLT
    /// loses; "descriptor": ORB descriptors at the corners instead; "klt".
    pub association: crate::frontend::Association,
    /// Features are detected on the frame downscaled to this width (keypoints are mapped back);
    /// 0 = full size. 320 keeps AKAZE real time on one core.
    pub detect_width_px: u32,
    pub max_features: usize,
    /// Lowe ratio test of the brute-force matching.
    pub ratio_test: f32,
    /// RANSAC threshold τ for E, px at the detection resolution.
    pub ransac_threshold_px: f64,
    pub robust: crate::frontend::solvers::RobustKind,
    /// Eq 2.17 on colour frames (gray frames: histogram equalisation only).
    pub preprocess: bool,
    /// No features in this rectangle, fractions of the image [x0, y0, x1, y1] (a burned-in overlay).
    pub mask_rect: Option<[f64; 4]>,
    /// Eq 2.21: rotation angles clipped to ± this, degrees.
    pub clip_deg: f64,
    /// "floor" (altitude + floor homography), "speed", or "given" (evaluation only).
    pub scale: StepScale,
    /// "attitude" (the autopilot's) or "vo" (a level vehicle, heading integrated from VO).
    pub rotation: RotationSource,
    /// "auto", "floor" or "essential".
    pub motion: MotionModel,
    /// "residuals" or "sequence".
    pub step_noise: StepNoise,
    /// With scale = "speed": the vehicle's speed and its standard uncertainty, m/s.
    pub speed_m_s: f64,
    pub u_speed_m_s: f64,
    /// With rotation = "vo": standard uncertainty of the level-vehicle assumption (roll and
    /// pitch each), deg: the floor normal's error, which turns each floor step and its rotation
    /// (without an attitude source the IMU's σ says nothing about it); one error for the run,
    /// a systematic source of the covariance.
    pub u_level_deg: f64,
}

impl Default for EssentialConfig {
    fn default() -> Self {
        Self {
            detector: crate::frontend::DetectorKind::Mef,
            association: crate::frontend::Association::Auto,
            detect_width_px: 320,
            max_features: 1000,
            ratio_test: 0.8,
            ransac_threshold_px: 1.0,
            robust: crate::frontend::solvers::RobustKind::Usac,
            preprocess: true,
            mask_rect: None,
            clip_deg: 40.0,
            scale: StepScale::Floor,
            rotation: RotationSource::Attitude,
            motion: MotionModel::Auto,
            step_noise: StepNoise::Sequence,
            speed_m_s: 0.0,
            u_speed_m_s: 0.0,
            u_level_deg: 1.0,
        }
    }
}

/// Which way the camera looks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MountKind {
    /// Optical axis along body +z; image-up = forward.
    #[default]
    Down,
    /// Optical axis along body +x; image-down = body +z.
    Forward,
}

/// Camera intrinsics and mounting.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image size, px; 0 = take it from the images.
    pub width_px: u32,
    pub height_px: u32,
    /// Focal length c in px. Give this, or `focal_mm` with `pixel_um`.
    pub focal_px: Option<f64>,
    /// Focal length f, mm (with `pixel_um`).
    pub focal_mm: Option<f64>,
    /// Pixel pitch μ, µm.
    pub pixel_um: Option<f64>,
    /// Principal point (ε_o, η_o), px from the top-left corner; default the image centre.
    pub cx_px: Option<f64>,
    pub cy_px: Option<f64>,
    /// OpenCV distortion coefficients k1, k2, p1, p2[, k3]; empty = none. Keypoints are
    /// undistorted before the models see them.
    pub distortion: Vec<f64>,
    /// A calibration file, relative to this file's folder: OpenCV FileStorage, ROS
    /// `camera_info` or Kalibr camchain YAML (told apart by content, [`crate::calib`];
    /// `vouch calibrate` makes one). It supplies `focal_px`, `cx_px`, `cy_px`, `distortion` and,
    /// where it states it, the image size; giving any of those here too is an error (a size
    /// here must agree with the file's, and serves a file that has none). vouch's camera has one
    /// focal length: the file's fx and fy are averaged (a file with them more than 5 % apart is
    /// refused as implausible, with the other checks of [`crate::calib::plausibility`]).
    pub calibration: Option<String>,
    /// With a Kalibr camchain in `calibration`: the camera taken (default "cam0").
    ///
    /// Both are cleared once the file's intrinsics are in the keys above (a loaded
    /// configuration serialises to one that needs no file).
    pub calibration_cam: Option<String>,
    pub mount: MountKind,
    /// Small mounting rotation relative to the nominal mount, degrees.
    pub mount_roll_deg: f64,
    pub mount_pitch_deg: f64,
    pub mount_yaw_deg: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width_px: 0,
            height_px: 0,
            focal_px: None,
            focal_mm: None,
            pixel_um: None,
            cx_px: None,
            cy_px: None,
            distortion: Vec::new(),
            calibration: None,
            calibration_cam: None,
            mount: MountKind::Down,
            mount_roll_deg: 0.0,
            mount_pitch_deg: 0.0,
            mount_yaw_deg: 0.0,
        }
    }
}

/// How u_ε, u_η are obtained.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PixelSigmaKind {
    /// Type A per frame pair from the RANSAC residuals (default).
    #[default]
    Measured,
    /// Thesis Table 2.4 for the configured detector (error where the table has no value).
    Table,
    /// `u_pixel_px`.
    Fixed,
}

/// Uncertainty sources (units in the key names) and modelling choices.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UncertaintyConfig {
    /// Coverage factor k: U = k·σ (2 ≈ 95 %, 3 ≈ 99.7 % for a Gaussian).
    pub coverage_k: f64,
    pub u_roll_deg: f64,
    pub u_pitch_deg: f64,
    pub u_yaw_deg: f64,
    /// Altimeter / depth, m.
    pub u_depth_m: f64,
    /// Focal length, fraction of c (0.01 = 1 %).
    pub u_focal_rel: f64,
    /// Principal point, px.
    pub u_principal_px: f64,
    /// Initial position, m.
    pub u_x0_m: f64,
    pub u_y0_m: f64,
    pub pixel_sigma: PixelSigmaKind,
    /// With `pixel_sigma = "fixed"`: u_ε = u_η, px.
    pub u_pixel_px: f64,
    /// With `pixel_sigma = "measured"`: lower bound, px.
    pub pixel_floor_px: f64,
    /// "independent" (u/√N for the mean of N keypoints, default) or "correlated" (no reduction).
    pub pixel_averaging: PixelAveraging,
    /// "altimeter" (one depth, shared) or "per_keypoint" (LiDAR / RGB-D).
    pub depth_source: DepthSource,
    /// "tracked" (exact propagation of shared frame and calibration errors, default) or
    /// "independent" (the thesis's eq 2.16 recursion).
    pub epochs: EpochCorrelation,
    /// Nadir model: "standard_error" (s/√N, default) or "spread" (s, thesis 2.2.5).
    pub disparity: DisparityStatistic,
    /// Through a tracking gap without the autopilot's velocity: σ per axis of the change of
    /// velocity from the last one VO measured (the position is predicted with it), m/s.
    pub unobserved_speed_sigma_m_s: f64,
    /// Through a tracking gap with the autopilot's velocity (GLOBAL_POSITION_INT): its σ per
    /// axis, m/s.
    pub link_velocity_sigma_m_s: f64,
    /// Through a tracking gap with no velocity known: the vehicle's maximum horizontal speed,
    /// m/s (σ per axis; the position is held). The forward pipeline also refuses a step longer
    /// than this speed × the frame interval (`implausible_motion`).
    pub max_speed_m_s: f64,
    /// With the heading integrated from VO (`essential.rotation = "vo"`): σ of the yaw rate
    /// while a pair gives no step, °/s (the heading is held, its variance grows by (σ·Δt)²).
    pub unobserved_yaw_rate_sigma_deg_s: f64,
    /// Factor on u_ε, u_η (and the nadir disparity uncertainty); 1 = as measured. For what-if
    /// analysis (`vouch sensitivity`).
    pub pixel_scale: f64,
}

impl Default for UncertaintyConfig {
    fn default() -> Self {
        let s = SourceSigmas::default();
        let m = UncertaintyModel::default();
        let floor = match m.pixel_sigma {
            PixelSigma::Measured { floor_px } => floor_px,
            PixelSigma::Fixed { .. } => 0.0,
        };
        Self {
            coverage_k: m.coverage_k,
            u_roll_deg: s.u_roll_rad.to_degrees(),
            u_pitch_deg: s.u_pitch_rad.to_degrees(),
            u_yaw_deg: s.u_yaw_rad.to_degrees(),
            u_depth_m: s.u_depth_m,
            u_focal_rel: s.u_focal_rel,
            u_principal_px: s.u_principal_px,
            u_x0_m: s.u_x0_m,
            u_y0_m: s.u_y0_m,
            pixel_sigma: PixelSigmaKind::Measured,
            u_pixel_px: 2.0,
            pixel_floor_px: floor,
            pixel_averaging: m.pixel_averaging,
            depth_source: m.depth_source,
            epochs: m.epochs,
            disparity: m.disparity,
            unobserved_speed_sigma_m_s: m.unobserved_speed_sigma_m_s,
            link_velocity_sigma_m_s: m.link_velocity_sigma_m_s,
            max_speed_m_s: m.max_speed_m_s,
            unobserved_yaw_rate_sigma_deg_s: m.unobserved_yaw_rate_sigma_rad_s.to_degrees(),
            pixel_scale: m.pixel_scale,
        }
    }
}

/// A mask rectangle: fractions of the image, x0 < x1, y0 < y1, all in [0, 1].
fn mask_ok(path: &Path, key: &str, m: Option<[f64; 4]>) -> Result<(), ConfigError> {
    match m {
        Some([x0, y0, x1, y1])
            if !([x0, y0, x1, y1].iter().all(|v| v.is_finite() && (0.0..=1.0).contains(v))
                && x0 < x1
                && y0 < y1) =>
        {
            Err(key_err(
                path,
                key,
                format!("[x0, y0, x1, y1] must be fractions of the image with x0 < x1 and y0 < y1, got {:?}", [x0, y0, x1, y1]),
            ))
        }
        _ => Ok(()),
    }
}

/// A MAVLink 2 signing key: 64 hex digits, or `passphrase:TEXT` (its SHA-256, as MAVProxy's
/// `signing setup TEXT` makes it).
///
/// # Errors
/// Neither form.
pub fn signing_key(s: &str) -> Result<[u8; 32], String> {
    if let Some(p) = s.strip_prefix("passphrase:") {
        use sha2::Digest;
        if p.is_empty() {
            return Err("an empty passphrase".into());
        }
        return Ok(sha2::Sha256::digest(p.as_bytes()).into());
    }
    let h = s.trim();
    if h.len() != 64 || !h.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err("expected 64 hex digits (32 bytes) or \"passphrase:TEXT\"".into());
    }
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = u8::from_str_radix(&h[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
    }
    Ok(k)
}

fn key_err(path: &Path, key: &str, msg: impl Into<String>) -> ConfigError {
    ConfigError::Key {
        path: path.to_path_buf(),
        key: key.to_string(),
        msg: msg.into(),
    }
}

impl Config {
    /// Loads and validates a TOML file.
    ///
    /// # Errors
    /// Unreadable file, TOML syntax, unknown key, wrong type, out-of-range value.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses TOML text; `path` names it in errors.
    ///
    /// # Errors
    /// As [`Config::load`].
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let de = toml::de::Deserializer::parse(text)
            .map_err(|e| key_err(path, "(syntax)", e.to_string()))?;
        let mut cfg: Config = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let inner = e.into_inner().to_string();
            key_err(path, &key, inner.trim().replace('\n', " "))
        })?;
        cfg.apply_calibration_file(path)?;
        cfg.validate(path)?;
        Ok(cfg)
    }

    /// `camera.calibration`: reads the file (relative to the folder of `path`) into
    /// `focal_px` (the mean of fx and fy), `cx_px`, `cy_px`, `distortion`, `width_px` and
    /// `height_px`.
    fn apply_calibration_file(&mut self, path: &Path) -> Result<(), ConfigError> {
        let c = &mut self.camera;
        let Some(file) = c.calibration.clone() else {
            if c.calibration_cam.is_some() {
                return Err(key_err(
                    path,
                    "camera.calibration_cam",
                    "chooses a camera of the Kalibr camchain in camera.calibration, which is not set",
                ));
            }
            return Ok(());
        };
        for (key, given) in [
            ("camera.focal_px", c.focal_px.is_some()),
            ("camera.focal_mm", c.focal_mm.is_some()),
            ("camera.pixel_um", c.pixel_um.is_some()),
            ("camera.cx_px", c.cx_px.is_some()),
            ("camera.cy_px", c.cy_px.is_some()),
            ("camera.distortion", !c.distortion.is_empty()),
        ] {
            if given {
                return Err(key_err(
                    path,
                    key,
                    format!(
                        "camera.calibration = {file:?} supplies it: give the file or the key, not both"
                    ),
                ));
            }
        }
        let full = path.parent().unwrap_or(Path::new("")).join(&file);
        let size = (c.width_px != 0 || c.height_px != 0).then_some((c.width_px, c.height_px));
        let cal = crate::calib::read_with(
            &full,
            &crate::calib::ReadOptions {
                camera: c.calibration_cam.clone(),
                size,
            },
        )
        .map_err(|e| key_err(path, "camera.calibration", e.to_string()))?;
        c.focal_px = Some(cal.focal_px());
        c.cx_px = Some(cal.cx);
        c.cy_px = Some(cal.cy);
        c.distortion = cal.distortion;
        (c.width_px, c.height_px) = cal.size;
        // the configuration now holds the intrinsics themselves: written back out (a flight
        // log's copy) it reads again as it is, without the file
        c.calibration = None;
        c.calibration_cam = None;
        Ok(())
    }

    fn validate(&self, path: &Path) -> Result<(), ConfigError> {
        let c = &self.camera;
        let pos = |v: Option<f64>| v.map(|x| x.is_finite() && x > 0.0).unwrap_or(true);
        if !pos(c.focal_px) {
            return Err(key_err(
                path,
                "camera.focal_px",
                "must be a positive number of pixels",
            ));
        }
        if !pos(c.focal_mm) || !pos(c.pixel_um) {
            return Err(key_err(
                path,
                "camera.focal_mm",
                "focal_mm and pixel_um must be positive",
            ));
        }
        if c.focal_mm.is_some() != c.pixel_um.is_some() {
            return Err(key_err(
                path,
                "camera.pixel_um",
                "focal_mm and pixel_um go together",
            ));
        }
        if c.focal_px.is_some() && c.focal_mm.is_some() {
            return Err(key_err(
                path,
                "camera.focal_px",
                "give focal_px or focal_mm + pixel_um, not both",
            ));
        }
        let within = |key: &str, v: f64, lo: f64, hi: f64, unit: &str| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(key_err(
                    path,
                    key,
                    format!("must be between {lo} and {hi}{unit}, got {v}"),
                ))
            }
        };
        let opt = |key: &str, v: Option<f64>, lo: f64, hi: f64, unit: &str| {
            v.map_or(Ok(()), |x| within(key, x, lo, hi, unit))
        };
        // the camera
        within(
            "camera.width_px",
            f64::from(c.width_px),
            0.0,
            16384.0,
            " px",
        )?;
        within(
            "camera.height_px",
            f64::from(c.height_px),
            0.0,
            16384.0,
            " px",
        )?;
        opt(
            "camera.focal_px",
            c.focal_px,
            *FOCAL_PX_RANGE.start(),
            *FOCAL_PX_RANGE.end(),
            " px",
        )?;
        opt("camera.focal_mm", c.focal_mm, 0.1, 5000.0, " mm")?;
        opt("camera.pixel_um", c.pixel_um, 0.1, 100.0, " µm")?;
        opt("camera.cx_px", c.cx_px, 0.0, 16384.0, " px")?;
        opt("camera.cy_px", c.cy_px, 0.0, 16384.0, " px")?;
        within(
            "camera.mount_roll_deg",
            c.mount_roll_deg,
            -180.0,
            180.0,
            "°",
        )?;
        within(
            "camera.mount_pitch_deg",
            c.mount_pitch_deg,
            -90.0,
            90.0,
            "°",
        )?;
        within("camera.mount_yaw_deg", c.mount_yaw_deg, -180.0, 180.0, "°")?;
        for (i, d) in c.distortion.iter().enumerate() {
            within(&format!("camera.distortion[{i}]"), *d, -1.0e3, 1.0e3, "")?;
        }
        let n = c.distortion.len();
        if n > 0 && !crate::calib::OPENCV_DIST_COUNTS.contains(&n) {
            return Err(key_err(
                path,
                "camera.distortion",
                format!(
                    "OpenCV's model takes {:?} coefficients (k1 k2 p1 p2 [k3 ...]), got {n}",
                    crate::calib::OPENCV_DIST_COUNTS
                ),
            ));
        }
        // the uncertainty sources
        let u = &self.uncertainty;
        within("uncertainty.coverage_k", u.coverage_k, 0.1, 10.0, "")?;
        if u.depth_source == DepthSource::PerKeypoint {
            // no input gives a depth per keypoint yet: each would get the one altimeter reading,
            // its error stated as N independent ones (the σ of that source ~√N too small)
            return Err(key_err(
                path,
                "uncertainty.depth_source",
                "\"per_keypoint\" needs a depth per keypoint (LiDAR, RGB-D), which no input gives yet: \
                 every keypoint would have the one altimeter reading, its error stated as independent ones; \
                 use \"altimeter\""
                    .to_string(),
            ));
        }
        for (k, v, hi, unit) in [
            ("u_roll_deg", u.u_roll_deg, 45.0, "°"),
            ("u_pitch_deg", u.u_pitch_deg, 45.0, "°"),
            ("u_yaw_deg", u.u_yaw_deg, 180.0, "°"),
            ("u_depth_m", u.u_depth_m, 1000.0, " m"),
            ("u_focal_rel", u.u_focal_rel, 1.0, ""),
            ("u_principal_px", u.u_principal_px, 1000.0, " px"),
            ("u_x0_m", u.u_x0_m, 1.0e5, " m"),
            ("u_y0_m", u.u_y0_m, 1.0e5, " m"),
            ("u_pixel_px", u.u_pixel_px, 100.0, " px"),
            ("pixel_floor_px", u.pixel_floor_px, 100.0, " px"),
            (
                "unobserved_speed_sigma_m_s",
                u.unobserved_speed_sigma_m_s,
                1000.0,
                " m/s",
            ),
            (
                "link_velocity_sigma_m_s",
                u.link_velocity_sigma_m_s,
                1000.0,
                " m/s",
            ),
            ("max_speed_m_s", u.max_speed_m_s, 1000.0, " m/s"),
            (
                "unobserved_yaw_rate_sigma_deg_s",
                u.unobserved_yaw_rate_sigma_deg_s,
                3600.0,
                " °/s",
            ),
            ("pixel_scale", u.pixel_scale, 100.0, ""),
        ] {
            within(&format!("uncertainty.{k}"), v, 0.0, hi, unit)?;
        }
        // the front end
        let f = &self.frontend;
        within(
            "frontend.max_features",
            f.max_features as f64,
            4.0,
            100_000.0,
            "",
        )?;
        within("frontend.grid_cols", f.grid_cols as f64, 1.0, 256.0, "")?;
        within("frontend.grid_rows", f.grid_rows as f64, 1.0, 256.0, "")?;
        within("frontend.detect_scale", f.detect_scale, 0.0, 1.0, "")?;
        within(
            "frontend.auto_detect_px",
            f64::from(f.auto_detect_px),
            32.0,
            16384.0,
            " px",
        )?;
        within(
            "frontend.min_distance_px",
            f.min_distance_px,
            0.0,
            1000.0,
            " px",
        )?;
        within(
            "frontend.ratio_test",
            f64::from(f.ratio_test),
            0.0,
            0.999,
            "",
        )?;
        within(
            "frontend.klt_window_px",
            f64::from(f.klt_window_px),
            3.0,
            101.0,
            " px",
        )?;
        within("frontend.klt_levels", f64::from(f.klt_levels), 0.0, 8.0, "")?;
        within(
            "frontend.gap_frames",
            f64::from(f.gap_frames),
            0.0,
            1000.0,
            "",
        )?;
        within("frontend.replenish_below", f.replenish_below, 0.0, 1.0, "")?;
        within(
            "frontend.klt_fb_max_px",
            f64::from(f.klt_fb_max_px),
            0.0,
            100.0,
            " px",
        )?;
        within(
            "frontend.klt_retrack_px",
            f.klt_retrack_px,
            0.0,
            100.0,
            " px",
        )?;
        within(
            "frontend.ransac_threshold_px",
            f.ransac_threshold_px,
            0.01,
            100.0,
            " px",
        )?;
        within(
            "frontend.ransac_max_iters",
            f64::from(f.ransac_max_iters),
            1.0,
            1.0e6,
            "",
        )?;
        within(
            "frontend.ransac_confidence",
            f.ransac_confidence,
            0.5,
            0.999_999,
            "",
        )?;
        within(
            "frontend.min_features",
            f.min_features as f64,
            4.0,
            100_000.0,
            "",
        )?;
        within(
            "frontend.min_inliers",
            f.min_inliers as f64,
            4.0,
            100_000.0,
            "",
        )?;
        mask_ok(path, "frontend.mask_rect", f.mask_rect)?;
        // the forward pipeline
        let e = &self.essential;
        within(
            "essential.detect_width_px",
            f64::from(e.detect_width_px),
            0.0,
            16384.0,
            " px",
        )?;
        within(
            "essential.max_features",
            e.max_features as f64,
            8.0,
            100_000.0,
            "",
        )?;
        within(
            "essential.ratio_test",
            f64::from(e.ratio_test),
            0.0,
            0.999,
            "",
        )?;
        within(
            "essential.ransac_threshold_px",
            e.ransac_threshold_px,
            0.01,
            50.0,
            " px",
        )?;
        within("essential.clip_deg", e.clip_deg, 0.1, 180.0, "°")?;
        within("essential.speed_m_s", e.speed_m_s, 0.0, 100.0, " m/s")?;
        within("essential.u_speed_m_s", e.u_speed_m_s, 0.0, 100.0, " m/s")?;
        within("essential.u_level_deg", e.u_level_deg, 0.0, 45.0, "°")?;
        mask_ok(path, "essential.mask_rect", e.mask_rect)?;
        // the companion runtime
        let r = &self.companion;
        within(
            "companion.camera_timeout_ms",
            r.camera_timeout_ms as f64,
            10.0,
            600_000.0,
            " ms",
        )?;
        within(
            "companion.health_period_ms",
            r.health_period_ms as f64,
            10.0,
            600_000.0,
            " ms",
        )?;
        within("companion.max_range_m", r.max_range_m, 0.1, 10_000.0, " m")?;
        if let Some(k) = &r.signing_key {
            signing_key(k).map_err(|m| key_err(path, "companion.signing_key", m))?;
        }
        if let Some(o) = r.origin() {
            o.check()
                .map_err(|m| key_err(path, "companion.origin", m))?;
        }
        let sim = &r.sim;
        within("companion.sim.fps", sim.fps, 0.1, 240.0, " Hz")?;
        within(
            "companion.sim.texture_m_per_px",
            sim.texture_m_per_px,
            1e-4,
            100.0,
            " m",
        )?;
        if self.model == ModelChoice::Essential && e.scale == StepScale::Speed && e.speed_m_s <= 0.0
        {
            return Err(key_err(
                path,
                "essential.speed_m_s",
                "scale = \"speed\" needs the vehicle's speed, m/s (> 0)",
            ));
        }
        if self.uncertainty.pixel_sigma == PixelSigmaKind::Table
            && crate::core::sources::table_2_4_px(self.frontend.detector.as_str()).is_none()
        {
            return Err(key_err(
                path,
                "uncertainty.pixel_sigma",
                format!(
                    "thesis Table 2.4 has no value for detector '{}' (it lists ORB, SIFT, SURF, Harris, MEF; FAST n.a.); \
                     use \"measured\" or \"fixed\"",
                    self.frontend.detector.as_str()
                ),
            ));
        }
        Ok(())
    }

    /// Focal length in px, if configured.
    pub fn focal_px(&self) -> Option<f64> {
        let c = &self.camera;
        c.focal_px
            .or_else(|| Some(Intrinsics::focal_px_from_mm(c.focal_mm?, c.pixel_um?)))
    }

    /// Intrinsics for images of `width × height`.
    ///
    /// # Errors
    /// No focal length, or a configured size that differs from the images.
    pub fn intrinsics(&self, width: u32, height: u32) -> Result<Intrinsics, ConfigError> {
        let c = &self.camera;
        if (c.width_px != 0 && c.width_px != width) || (c.height_px != 0 && c.height_px != height) {
            return Err(ConfigError::Unusable {
                key: "camera.width_px",
                msg: format!(
                    "camera.width_px × height_px is {}×{} but the images are {width}×{height}",
                    c.width_px, c.height_px
                ),
            });
        }
        let focal_px = self.focal_px().ok_or(ConfigError::Unusable {
            key: "camera.focal_px",
            msg: "focal length unknown: set camera.focal_px (or focal_mm + pixel_um) or pass --focal-px"
                .into(),
        })?;
        let (cx_px, cy_px) = (
            c.cx_px.unwrap_or(f64::from(width) / 2.0),
            c.cy_px.unwrap_or(f64::from(height) / 2.0),
        );
        // (a calibration file's principal point is checked against its image by the
        // plausibility checks; a configured one against the frames here)
        for (key, v, side) in [
            ("camera.cx_px", cx_px, width),
            ("camera.cy_px", cy_px, height),
        ] {
            if !(0.0..=f64::from(side)).contains(&v) {
                return Err(ConfigError::Unusable {
                    key,
                    msg: format!("{v} px is outside the {width}×{height} images"),
                });
            }
        }
        Ok(Intrinsics {
            focal_px,
            cx_px,
            cy_px,
            width_px: width,
            height_px: height,
        })
    }

    pub fn mount(&self) -> Mount {
        let c = &self.camera;
        let off = Attitude::from_deg(c.mount_roll_deg, c.mount_pitch_deg, c.mount_yaw_deg);
        let base = match c.mount {
            MountKind::Down => Mount::downward(),
            MountKind::Forward => Mount::forward(),
        };
        base.with_offset(off)
    }

    /// The uncertainty model in SI units.
    pub fn uncertainty_model(&self) -> UncertaintyModel {
        let u = &self.uncertainty;
        let pixel_sigma = match u.pixel_sigma {
            PixelSigmaKind::Measured => PixelSigma::Measured {
                floor_px: u.pixel_floor_px,
            },
            PixelSigmaKind::Fixed => PixelSigma::Fixed {
                u_eps_px: u.u_pixel_px,
                u_eta_px: u.u_pixel_px,
            },
            PixelSigmaKind::Table => {
                let v = crate::core::sources::table_2_4_px(self.frontend.detector.as_str())
                    .unwrap_or(u.u_pixel_px);
                PixelSigma::Fixed {
                    u_eps_px: v,
                    u_eta_px: v,
                }
            }
        };
        UncertaintyModel {
            sigmas: SourceSigmas {
                u_roll_rad: u.u_roll_deg.to_radians(),
                u_pitch_rad: u.u_pitch_deg.to_radians(),
                u_yaw_rad: u.u_yaw_deg.to_radians(),
                u_depth_m: u.u_depth_m,
                u_focal_rel: u.u_focal_rel,
                u_principal_px: u.u_principal_px,
                u_x0_m: u.u_x0_m,
                u_y0_m: u.u_y0_m,
            },
            pixel_sigma,
            pixel_averaging: u.pixel_averaging,
            depth_source: u.depth_source,
            epochs: u.epochs,
            disparity: u.disparity,
            coverage_k: u.coverage_k,
            unobserved_speed_sigma_m_s: u.unobserved_speed_sigma_m_s,
            link_velocity_sigma_m_s: u.link_velocity_sigma_m_s,
            max_speed_m_s: u.max_speed_m_s,
            unobserved_yaw_rate_sigma_rad_s: u.unobserved_yaw_rate_sigma_deg_s.to_radians(),
            pixel_scale: u.pixel_scale,
        }
    }

    /// Estimator configuration for images of `width × height`.
    ///
    /// # Errors
    /// As [`Config::intrinsics`].
    pub fn estimator(&self, width: u32, height: u32) -> Result<EstimatorConfig, ConfigError> {
        self.estimator_for(self.model.ground()?, width, height)
    }

    /// The camera's geometry and uncertainty sources of this configuration whatever its model
    /// (for a simulated camera): as [`Config::estimator`], with the attitude model standing in
    /// for `essential`.
    ///
    /// # Errors
    /// As [`Config::intrinsics`].
    pub fn camera_geometry(&self, width: u32, height: u32) -> Result<EstimatorConfig, ConfigError> {
        self.estimator_for(
            self.model.ground().unwrap_or(ModelKind::Attitude),
            width,
            height,
        )
    }

    fn estimator_for(
        &self,
        model: ModelKind,
        width: u32,
        height: u32,
    ) -> Result<EstimatorConfig, ConfigError> {
        Ok(EstimatorConfig {
            model,
            intrinsics: self.intrinsics(width, height)?,
            mount: self.mount(),
            uncertainty: self.uncertainty_model(),
        })
    }

    /// Keypoint undistortion, when distortion coefficients are configured.
    pub fn undistort(&self, intr: &Intrinsics) -> Option<Undistort> {
        if self.camera.distortion.iter().all(|d| *d == 0.0) {
            return None;
        }
        Some(Undistort {
            k: intr.k(),
            dist: self.camera.distortion.clone(),
        })
    }
}

/// The focal lengths a camera may have, px (a 100 Mpx frame's side is 10⁴ px; 10⁶ is a 0.6°
/// field): `camera.focal_px`, `--focal-px`, a dataset's focal.
pub const FOCAL_PX_RANGE: std::ops::RangeInclusive<f64> = 1.0..=1.0e6;

/// How the covariance is sent, `companion.ekf_covariance`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CovarianceMode {
    /// Rescaled for the firmware found so its EKF uses the stated σ (default).
    #[default]
    Auto,
    /// As ArduPilot 4.1 – 4.7 reads it, whatever the firmware reports.
    Cbrt,
    /// As ArduPilot 4.8+ reads it.
    Sqrt,
    /// As estimated, untouched (PX4, a logger, an EKF that reads the matrix).
    AsStated,
}

/// An EKF origin: latitude, longitude (degrees, WGS84) and altitude (m above mean sea level).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Origin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

impl Origin {
    /// An origin inside the world: |lat| ≤ 90°, |lon| ≤ 180°, −1 000 m ≤ alt ≤ 10 000 m (the
    /// deepest sea floor a vehicle works at is a few km down; the altitude is the surface's),
    /// not (0, 0) (ArduPilot refuses a zero location).
    pub fn check(&self) -> Result<(), String> {
        let ok = self.lat_deg.is_finite()
            && self.lon_deg.is_finite()
            && self.alt_m.is_finite()
            && self.lat_deg.abs() <= 90.0
            && self.lon_deg.abs() <= 180.0
            && (-1_000.0..=10_000.0).contains(&self.alt_m);
        if !ok {
            return Err(format!(
                "[lat, lon, alt] = [{}, {}, {}] is not a place on Earth (|lat| ≤ 90°, |lon| ≤ 180°, alt −1000…10000 m)",
                self.lat_deg, self.lon_deg, self.alt_m
            ));
        }
        if self.lat_deg == 0.0 && self.lon_deg == 0.0 {
            return Err("[0, 0, …] is refused by ArduPilot as \"no location\"".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<Config, ConfigError> {
        Config::parse(s, Path::new("test.toml"))
    }

    #[test]
    fn defaults_and_units() {
        let c = parse("[camera]\nfocal_mm = 24.0\npixel_um = 21.8\n").expect("valid");
        assert!((c.focal_px().expect("focal") - 1100.917).abs() < 1e-3);
        let m = c.uncertainty_model();
        assert!((m.sigmas.u_yaw_rad - 0.15f64.to_radians()).abs() < 1e-15);
        assert_eq!(c.model, ModelChoice::Attitude);
    }

    #[test]
    fn a_depth_per_keypoint_no_input_gives_is_refused() {
        let e = parse("[uncertainty]\ndepth_source = \"per_keypoint\"\n")
            .expect_err("no per-keypoint depth")
            .to_string();
        assert!(e.contains("uncertainty.depth_source"), "{e}");
        assert!(parse("[uncertainty]\ndepth_source = \"altimeter\"\n").is_ok());
    }

    #[test]
    fn distortion_and_principal_point_the_camera_can_have() {
        // three coefficients: no OpenCV model (it failed later, in undistortion)
        let e = parse("[camera]\nfocal_px = 900.0\ndistortion = [-0.05, 0.01, 0.0]\n")
            .expect_err("3 coefficients")
            .to_string();
        assert!(
            e.contains("camera.distortion") && e.contains("got 3"),
            "{e}"
        );
        assert!(
            parse("[camera]\nfocal_px = 900.0\ndistortion = [-0.05, 0.01, 0.0, 0.0]\n").is_ok()
        );
        // a principal point outside the frames
        let c = parse("[camera]\nfocal_px = 900.0\ncx_px = 9000.0\n").expect("parses");
        let e = c.intrinsics(2000, 1500).expect_err("outside").to_string();
        assert!(e.contains("camera.cx_px") && e.contains("2000×1500"), "{e}");
        let c =
            parse("[camera]\nfocal_px = 900.0\ncx_px = 1010.0\ncy_px = 740.0\n").expect("parses");
        assert!(c.intrinsics(2000, 1500).is_ok());
    }

    #[test]
    fn unknown_key_names_file_and_key() {
        let e = parse("[camera]\nfocal_pix = 3.0\n")
            .expect_err("unknown key")
            .to_string();
        assert!(e.contains("test.toml") && e.contains("focal_pix"), "{e}");
        let e = parse("[uncertainty]\nu_depth_m = \"x\"\n")
            .expect_err("wrong type")
            .to_string();
        assert!(
            e.contains("uncertainty.u_depth_m") && e.contains("expected"),
            "{e}"
        );
        let e = parse("[frontend]\ndetector = \"surf\"\n")
            .expect_err("unknown detector")
            .to_string();
        assert!(e.contains("frontend.detector"), "{e}");
        let e = parse("[uncertainty]\nu_roll_deg = -1.0\n")
            .expect_err("negative")
            .to_string();
        assert!(e.contains("uncertainty.u_roll_deg"), "{e}");
        let e = parse("[camera]\nfocal_mm = 24.0\n")
            .expect_err("half a pair")
            .to_string();
        assert!(e.contains("pixel_um"), "{e}");
    }

    #[test]
    fn shipped_configs_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
        let mut n = 0;
        for entry in std::fs::read_dir(dir.join("cameras")).expect("configs/cameras") {
            let p = entry.expect("entry").path();
            if p.extension().is_some_and(|e| e == "toml") {
                Config::load(&p).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 2);
        // default.toml states the defaults: it must load to exactly Config::default()
        let d = Config::load(&dir.join("default.toml")).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(d.companion, CompanionConfig::default());
        for entry in std::fs::read_dir(dir.join("companion")).expect("configs/companion") {
            let p = entry.expect("entry").path();
            let c = Config::load(&p).unwrap_or_else(|e| panic!("{e}"));
            assert!(!c.companion.link.is_empty(), "{}", p.display());
        }
    }

    #[test]
    fn camera_calibration_file_supplies_the_intrinsics() {
        let dir = std::env::temp_dir().join(format!("vouch-config-calib-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("cal")).expect("dir");
        std::fs::write(
            dir.join("cal/down.yaml"),
            "image_width: 1280\nimage_height: 720\ncamera_matrix:\n  rows: 3\n  cols: 3\n  \
             data: [1010, 0, 641.5, 0, 990, 358.5, 0, 0, 1]\ndistortion_model: plumb_bob\n\
             distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.1, 0.02, 0, 0, 0]\n",
        )
        .expect("write");
        let cfg_path = dir.join("vehicle.toml");
        let c = Config::parse("[camera]\ncalibration = \"cal/down.yaml\"\n", &cfg_path)
            .expect("loads the file relative to the config");
        assert_eq!(c.focal_px(), Some(1000.0), "the mean of fx and fy");
        assert_eq!((c.camera.cx_px, c.camera.cy_px), (Some(641.5), Some(358.5)));
        assert_eq!(c.camera.distortion, vec![-0.1, 0.02, 0.0, 0.0, 0.0]);
        assert_eq!((c.camera.width_px, c.camera.height_px), (1280, 720));
        let i = c.intrinsics(1280, 720).expect("intrinsics");
        assert_eq!((i.focal_px, i.cx_px), (1000.0, 641.5));
        assert!(
            c.intrinsics(640, 480).is_err(),
            "the file is for 1280×720 images"
        );
        // written back out (a flight log's copy), it reads again without the file
        let text = toml::to_string(&c).expect("serialises");
        let again = Config::parse(&text, Path::new("elsewhere/copy.toml")).expect("reads again");
        assert_eq!(again, c);
        // the file and a key it supplies
        for extra in [
            "focal_px = 900.0",
            "focal_mm = 4.0\npixel_um = 3.0",
            "cx_px = 600.0",
        ] {
            let e = Config::parse(
                &format!("[camera]\ncalibration = \"cal/down.yaml\"\n{extra}\n"),
                &cfg_path,
            )
            .expect_err("both")
            .to_string();
            assert!(e.contains("vehicle.toml") && e.contains("not both"), "{e}");
        }
        // a size that disagrees, a missing file, a refused model: named with the key
        let e = Config::parse(
            "[camera]\ncalibration = \"cal/down.yaml\"\nwidth_px = 640\nheight_px = 480\n",
            &cfg_path,
        )
        .expect_err("size")
        .to_string();
        assert!(
            e.contains("`camera.calibration`") && e.contains("640×480"),
            "{e}"
        );
        let e = Config::parse("[camera]\ncalibration = \"cal/none.yaml\"\n", &cfg_path)
            .expect_err("missing")
            .to_string();
        assert!(
            e.contains("`camera.calibration`") && e.contains("no such file"),
            "{e}"
        );
        let e = Config::parse("[camera]\ncalibration_cam = \"cam1\"\n", &cfg_path)
            .expect_err("cam without file")
            .to_string();
        assert!(e.contains("`camera.calibration_cam`"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn companion_key_errors_name_the_key() {
        let e = Config::parse("[companion]\nlinks = \"udp\"\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml") && e.contains("links"), "{e}");
        let e = Config::parse("[companion]\noutput = \"mavros\"\n", Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("companion.output"), "{e}");
    }
}
