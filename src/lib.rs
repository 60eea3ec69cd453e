#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
//! vouch: monocular visual odometry with a recursively stated position uncertainty.
//!
//! The modules follow the data flow, each importing only those before it:
//! - [`core`]: the measurement models of thesis ch. 2 (nadir, attitude, forward) and their
//!   uncertainty; no I/O, no OpenCV, no clock.
//! - [`frontend`]: OpenCV — preprocessing, detectors, matching/tracking, the solvers.
//! - [`calib`]: camera calibration files (OpenCV, ROS camera_info, Kalibr), checked for what
//!   vouch's camera model can use and for plausibility.
//! - [`config`]: typed TOML configuration of every layer.
//! - [`tracker`]: the one per-frame step from frame to pose.
//! - [`mavlink`], [`eval`]: the autopilot's side; evaluation against ground truth.
//! - [`sitl`], [`runtime`]: the lock-step simulated flight; the iceoryx2 roles of `vouch run`.
//! - [`cli`]: the command line.

pub mod calib;
pub mod cli;
pub mod config;
pub mod core;
pub mod doctor;
pub mod eval;
pub mod flightlog;
pub mod frontend;
pub mod mavlink;
pub mod runtime;
pub mod sitl;
pub mod tracker;
