#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]
//! vouch-hal: capability traits and their back ends. Byte links are `std::io::Read + Write`;
//! MAVLink framing over any of them is in [`mavio`].

pub mod mavio;
