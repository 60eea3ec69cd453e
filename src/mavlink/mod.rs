//! The MAVLink side: the bridge to the autopilot ([`bridge`]), the autopilot-to-companion
//! clock ([`timesync`]) and MAVLink's representations of vouch's quantities ([`convert`]).

pub mod bridge;
pub mod convert;
pub mod firmware;
pub mod status;
pub mod timesync;

pub use bridge::{Bridge, BridgeStats, COMPONENT_ID};
