#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
//! vouch-sim: the software-in-the-loop world. Ground textures (image files or procedural,
//! seeded), a pinhole renderer for a camera over flat ground at any attitude, image conditions
//! (lighting, noise, blur), missions, a kinematic multirotor, sensor models, and ArduPilot's
//! external-navigation ingest rules.

pub mod autopilot;
pub mod conditions;
pub mod ekf_ingest;
pub mod mission;
pub mod render;
pub mod rng;
pub mod sensors;
pub mod texture;
pub mod vehicle;
pub mod world;

pub use conditions::{ImageConditions, Lighting};
pub use mission::{Mission, VehicleKind, Waypoint};
pub use render::{project_ground_point, CameraModel, Renderer};
pub use texture::{GroundTexture, TextureSpec};
pub use vehicle::{TruthState, Vehicle, VehicleParams, YawMode, DT_US};

/// Errors of the simulated world.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("cannot read texture {path}: {msg}")]
    Texture { path: String, msg: String },
    #[error("{0}")]
    Invalid(String),
}
