#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
//! vouch-sim: the software-in-the-loop world. Ground textures (image files or procedural,
//! seeded), a pinhole renderer for a camera over flat ground at any attitude, and helpers to
//! project ground points for synthetic tests.

pub mod render;
pub mod rng;
pub mod texture;

pub use render::{project_ground_point, CameraModel, Renderer};
pub use texture::GroundTexture;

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
