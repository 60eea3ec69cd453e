#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
//! vouch: monocular visual odometry with a recursively stated position uncertainty.
//!
//! - [`core`]: the estimator core (models of thesis ch. 2 and their uncertainty), no I/O.
//! - [`frontend`]: the OpenCV front end (detectors, matching/tracking, RANSAC).
//! - [`config`]: typed TOML configuration.
//! - [`cli`]: the command line.

pub mod bridge;
pub mod cli;
pub mod config;
pub mod core;
pub mod forward;
pub mod frontend;
pub mod plot;
pub mod runtime;
pub mod sitl;
pub mod underwater;
pub mod vo;
