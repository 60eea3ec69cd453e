//! Shared helpers for integration tests: a rendered camera over a texture, and the pair pipeline.
#![allow(dead_code)]

use nalgebra::{Matrix3, Vector2, Vector3};
use opencv::core::Mat;
use std::path::PathBuf;
use vouch::core::{
    Attitude, Estimator, EstimatorConfig, FrameInput, Intrinsics, ModelKind, ModelStep, Mount,
    UncertaintyModel,
};
use vouch::frontend::{DetectorKind, FrameOutcome, FrontEnd, FrontEndConfig};
use vouch::tracker::ground::pair_step;
use vouch_sim::{CameraModel, GroundTexture, Renderer};

/// The Python the test peers run in (`scripts/test` sets VOUCH_PYTHON to the venv
/// scripts/test-peers makes; otherwise the `python3` on the path).
pub fn python() -> String {
    std::env::var("VOUCH_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// `../shared/data/...` relative to the project root; fails with a clear message when missing.
pub fn shared_data(rel: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel);
    assert!(
        p.exists(),
        "test data {} is missing: this test needs ../shared/data beside the project",
        p.display()
    );
    p
}

pub struct Scene {
    pub renderer: Renderer,
    pub cam: CameraModel,
    pub intr: Intrinsics,
}

impl Scene {
    pub fn new(tex: &GroundTexture, width: i32, height: i32, focal_px: f64) -> Self {
        let intr = Intrinsics::centred(focal_px, width as u32, height as u32);
        let cam = CameraModel {
            focal_px,
            cx_px: intr.cx_px,
            cy_px: intr.cy_px,
            width_px: width,
            height_px: height,
            r_cam_to_body: Mount::downward().r_cam_to_body,
        };
        Self {
            renderer: Renderer::new(tex).expect("renderer"),
            cam,
            intr,
        }
    }
    pub fn render(&self, pos: Vector3<f64>, att: Attitude) -> Mat {
        let mut out = Mat::default();
        self.renderer
            .render(&pos, &att.r_body_to_ned(), &self.cam, &mut out)
            .expect("render");
        out
    }
}

pub fn caliterra(m_per_px: f64) -> GroundTexture {
    GroundTexture::from_file(&shared_data("textures/caliterra_IMG_9400.jpg"), m_per_px)
        .expect("caliterra texture")
}

pub fn estimator_config(model: ModelKind, intr: Intrinsics) -> EstimatorConfig {
    EstimatorConfig {
        model,
        intrinsics: intr,
        mount: Mount::downward(),
        uncertainty: UncertaintyModel::default(),
    }
}

/// Front end + model on two images; the model step or the reason for none.
pub fn measure_pair(
    fe_cfg: FrontEndConfig,
    est: &EstimatorConfig,
    a: &Mat,
    b: &Mat,
    fa: FrameInput,
    fb: FrameInput,
) -> Result<(ModelStep, usize), String> {
    let mut fe = FrontEnd::new(fe_cfg, None).map_err(|e| e.to_string())?;
    match fe.push_frame(a).map_err(|e| e.to_string())? {
        FrameOutcome::First { .. } => {}
        o => return Err(format!("first frame: {o:?}")),
    }
    let s = pair_step(&mut fe, &Estimator::new(*est), b, &fa, &fb)
        .map_err(|e| e.to_string())?
        .map_err(|r| r.to_string())?;
    Ok((s, fe.observation().inliers()))
}

pub fn detector_config(d: DetectorKind) -> FrontEndConfig {
    FrontEndConfig {
        detector: d,
        ..FrontEndConfig::default()
    }
}

pub fn ne(v: &Vector3<f64>) -> Vector2<f64> {
    Vector2::new(v.x, v.y)
}

pub fn identity() -> Matrix3<f64> {
    Matrix3::identity()
}

/// A vehicle hovering at 42 m, north-east of the origin, level but for a small roll and pitch,
/// heading 1.2 rad, moving north at 5 m/s (what the simulated autopilot reports at `t_us`).
pub fn hovering_vehicle(t_us: u64) -> vouch_sim::TruthState {
    vouch_sim::TruthState {
        t_us,
        pos_ned_m: Vector3::new(3.0, -2.0, -42.0),
        vel_ned_m_s: Vector3::new(5.0, 0.0, 0.0),
        roll_rad: 0.05,
        pitch_rad: -0.08,
        yaw_rad: 1.2,
        vo: true,
    }
}
