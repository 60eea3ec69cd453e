//! Sensor models: IMU attitude and altimeter with configurable noise, rate and latency. A sample
//! is a pure function of (seed, sensor, sample index, truth at the sample time), so the readings
//! do not depend on how often they are queried.

use crate::rng::SplitMix64;
use serde::{Deserialize, Serialize};

/// Attitude sensor (AHRS output), thesis datasheet noise by default.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuModel {
    pub u_roll_deg: f64,
    pub u_pitch_deg: f64,
    pub u_yaw_deg: f64,
    pub rate_hz: f64,
    /// Delay from measurement to availability, µs.
    pub latency_us: u64,
}

impl Default for ImuModel {
    fn default() -> Self {
        Self {
            u_roll_deg: 0.025,
            u_pitch_deg: 0.025,
            u_yaw_deg: 0.15,
            rate_hz: 100.0,
            latency_us: 0,
        }
    }
}

/// Downward altimeter / LiDAR: vertical height above the ground.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AltimeterModel {
    pub u_m: f64,
    pub rate_hz: f64,
    pub latency_us: u64,
}

impl Default for AltimeterModel {
    fn default() -> Self {
        Self {
            u_m: 0.03,
            rate_hz: 20.0,
            latency_us: 0,
        }
    }
}

/// Sample schedule of a sensor: the index and time of the newest sample available at `t_us`.
pub fn latest_sample(t_us: u64, rate_hz: f64, latency_us: u64) -> Option<(u64, u64)> {
    let period_us = (1e6 / rate_hz.max(1e-3)).round().max(1.0) as u64;
    let avail = t_us.checked_sub(latency_us)?;
    let k = avail / period_us;
    Some((k, k * period_us))
}

/// Standard normal draws for sample `k` of sensor `sensor` (deterministic).
pub fn normals<const N: usize>(seed: u64, sensor: u64, k: u64) -> [f64; N] {
    let mut r = SplitMix64::new(
        seed ^ sensor.wrapping_mul(0x9E37_79B9) ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03),
    );
    let mut out = [0.0; N];
    for v in &mut out {
        *v = r.normal();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_and_determinism() {
        assert_eq!(latest_sample(250_000, 100.0, 0), Some((25, 250_000)));
        assert_eq!(latest_sample(255_000, 20.0, 10_000), Some((4, 200_000)));
        assert_eq!(latest_sample(5_000, 20.0, 10_000), None);
        assert_eq!(normals::<3>(1, 2, 3), normals::<3>(1, 2, 3));
        assert_ne!(normals::<3>(1, 2, 3), normals::<3>(1, 2, 4));
        // unit variance, roughly
        let n = 20000;
        let v: f64 = (0..n)
            .map(|k| normals::<1>(9, 1, k)[0].powi(2))
            .sum::<f64>()
            / n as f64;
        assert!((v - 1.0).abs() < 0.05, "{v}");
    }
}
