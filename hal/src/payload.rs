//! Payloads of the iceoryx2 services between the roles of `vouch run` (and any other process
//! that subscribes: `vouch monitor`, a logger). Plain `#[repr(C)]` structs of primitives and
//! arrays, units in the field names, a stable `type_name` so processes built separately agree.

use iceoryx2::prelude::*;

/// Service names.
pub mod service {
    /// Frames: user header [`super::FrameHeader`], payload `[u8]` (gray, row-major).
    pub const FRAMES: &str = "vouch/camera/frames";
    pub const ATTITUDE: &str = "vouch/bridge/attitude";
    pub const ALTITUDE: &str = "vouch/bridge/altitude";
    pub const VELOCITY: &str = "vouch/bridge/velocity";
    pub const POSE: &str = "vouch/estimator/pose";
    pub const HEALTH: &str = "vouch/health";
    /// Event service the estimator waits on: the camera notifies after each frame.
    pub const FRAMES_EVENT: &str = "vouch/camera/frames/event";
    /// Event service the bridge may wait on: the estimator notifies after each pose.
    pub const POSE_EVENT: &str = "vouch/estimator/pose/event";
}

/// Header of a frame sample (the pixels are the slice payload).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("vouch::FrameHeader")]
#[repr(C)]
pub struct FrameHeader {
    /// Capture time, companion clock (CLOCK_MONOTONIC), µs.
    pub capture_time_us: u64,
    /// When the camera role published it, µs (capture → publish = conversion cost).
    pub published_us: u64,
    /// Source sequence number.
    pub seq: u64,
    pub width_px: u32,
    pub height_px: u32,
}

/// Autopilot attitude, time mapped to the companion clock.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("vouch::AttitudeSample")]
#[repr(C)]
pub struct AttitudeSample {
    pub time_us: u64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
}

/// Downward range, time mapped to the companion clock.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("vouch::AltitudeSample")]
#[repr(C)]
pub struct AltitudeSample {
    pub time_us: u64,
    /// Along the body z axis (slant when tilted), m.
    pub range_m: f64,
    /// [`AltitudeSource`] as `u32` (`AltitudeSource::code`).
    pub source: u32,
    pub _pad: u32,
}

/// The autopilot's horizontal velocity estimate (GLOBAL_POSITION_INT), time mapped to the
/// companion clock.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("vouch::VelocitySample")]
#[repr(C)]
pub struct VelocitySample {
    pub time_us: u64,
    pub v_north_m_s: f64,
    pub v_east_m_s: f64,
}

/// Where an altitude sample came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum AltitudeSource {
    /// The autopilot's DISTANCE_SENSOR (orientation down).
    DistanceSensor,
    /// The autopilot's RANGEFINDER (no orientation: taken as downward).
    Rangefinder,
    /// vouch's own DroneCAN rangefinder.
    DroneCan,
}

impl AltitudeSource {
    /// The payload's code.
    pub fn code(self) -> u32 {
        match self {
            AltitudeSource::DistanceSensor => 1,
            AltitudeSource::Rangefinder => 2,
            AltitudeSource::DroneCan => 3,
        }
    }

    /// The source of a payload code; `None` for an unknown one.
    pub fn from_code(c: u32) -> Option<Self> {
        match c {
            1 => Some(AltitudeSource::DistanceSensor),
            2 => Some(AltitudeSource::Rangefinder),
            3 => Some(AltitudeSource::DroneCan),
            _ => None,
        }
    }
}

/// Position estimate with its stated uncertainty, ready for ODOMETRY.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("vouch::PoseSample")]
#[repr(C)]
pub struct PoseSample {
    /// Capture time of the frame the pose is for, µs.
    pub capture_time_us: u64,
    /// When the estimator published it, µs.
    pub published_us: u64,
    /// Local NED position relative to the VO origin, m.
    pub position_ned_m: [f64; 3],
    /// The autopilot's attitude at capture time (echoed), rad.
    pub attitude_rad: [f64; 3],
    /// 6×6 pose covariance upper triangle, row-major (MAVLink layout), m² and rad².
    pub pose_covariance: [f32; 21],
    pub reset_counter: u32,
    /// 0–100 (ODOMETRY.quality).
    pub quality: u32,
    /// Inliers of the pair behind this pose (quality is this, capped at 100).
    pub inliers: u32,
}

/// Role health (one sample per role per second, and on every change of state).
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("vouch::Health")]
#[repr(C)]
pub struct Health {
    pub time_us: u64,
    /// 1 camera, 2 bridge, 3 estimator.
    pub role: u32,
    /// Bit set of [`flags`].
    pub flags: u32,
    pub frames: u64,
    pub poses: u64,
    pub no_estimate: u64,
    pub stale_attitude: u64,
    pub stale_altitude: u64,
    pub camera_timeouts: u64,
    pub bad_input: u64,
    pub link_reconnects: u64,
    pub dropped: u64,
    pub reset_counter: u64,
    /// Why there is no estimate while TRACKING_LOST is set: the estimator's reason code
    /// (`vouch::core::NoEstimate::code`), 0 = none.
    pub reason: u32,
    pub _pad: u32,
}

/// Health flags.
pub mod flags {
    pub const ATTITUDE_STALE: u32 = 1;
    pub const ALTITUDE_STALE: u32 = 2;
    pub const CAMERA_STALLED: u32 = 4;
    pub const TRACKING_LOST: u32 = 8;
    pub const LINK_DOWN: u32 = 16;
    pub const NO_AUTOPILOT: u32 = 32;
    pub const ENDED: u32 = 64;

    /// Names of the set flags, for people.
    pub fn describe(f: u32) -> String {
        let names = [
            (ATTITUDE_STALE, "attitude stale"),
            (ALTITUDE_STALE, "altitude stale"),
            (CAMERA_STALLED, "camera stalled"),
            (TRACKING_LOST, "tracking lost"),
            (LINK_DOWN, "link down"),
            (NO_AUTOPILOT, "no autopilot heartbeat"),
            (ENDED, "source ended"),
        ];
        let v: Vec<&str> = names
            .iter()
            .filter(|(b, _)| f & b != 0)
            .map(|(_, n)| *n)
            .collect();
        if v.is_empty() {
            "ok".into()
        } else {
            v.join(", ")
        }
    }
}

pub const ROLE_CAMERA: u32 = 1;
pub const ROLE_BRIDGE: u32 = 2;
pub const ROLE_ESTIMATOR: u32 = 3;

pub fn role_name(r: u32) -> &'static str {
    match r {
        ROLE_CAMERA => "camera",
        ROLE_BRIDGE => "bridge",
        ROLE_ESTIMATOR => "estimator",
        _ => "?",
    }
}
