#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
//! vouch-hal: capability traits and their Linux back ends.
//!
//! - [`clock`]: the companion clock (CLOCK_MONOTONIC µs).
//! - [`camera`]: [`camera::FrameSource`] — V4L2, video file, image folder.
//! - [`link`]: byte links (`Read + Write`) — serial, UDP, TCP, tlog — and link strings.
//! - [`can`]: DroneCAN rangefinder over SocketCAN (`embedded_can` frames).
//! - [`mavio`]: MAVLink framing over any byte link.
//! - [`payload`]: the iceoryx2 payload types shared by the runtime's roles.
//!
//! Every back end reports failures as one [`error::HalError`] with a [`error::ErrorKind`].

pub mod camera;
pub mod can;
pub mod clock;
pub mod conformance;
pub mod error;
pub mod image;
pub mod link;
pub mod mavio;
pub mod payload;

pub use error::{ErrorKind, HalError, HalResult};
