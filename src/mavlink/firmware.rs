//! Which autopilot firmware is on the other end, and how that firmware turns ODOMETRY's pose
//! covariance into the noise its EKF uses (the rules are the firmware's own source; see
//! docs/autopilots.md for the releases they were read from).
//!
//! - ArduPilot (AP_VisualOdom via GCS_MAVLINK::handle_odometry) folds the 21-float covariance
//!   into one scalar `posErr` for x, y and z and one `angErr`: 4.1 – 4.7 compute
//!   `posErr = ∛(c0² + c6² + c11²)` (a quantity that is not a length: it grows as σ^{4/3});
//!   since PR #32084 (merged Feb 2026, releases from 4.8) `posErr = √(c0 + c6 + c11)`.
//!   Either is then clamped to [VISO_POS_M_NSE, 100 m] (angErr to [VISO_YAW_M_NSE, 1.5 rad]),
//!   and EKF3 uses posErr² as the variance of *each* position axis.
//! - PX4 (mavlink_receiver → EKF2) keeps the per-axis variances c0, c6, c11 (and c15, c18,
//!   c20), floored at EKF2_EVP_NOISE² (EKF2_EVA_NOISE²), when estimator_type is not NAIVE.
//!
//! So a covariance sent as it is reaches PX4 as stated, but reaches ArduPilot as a different
//! σ. [`ekf_covariance`] rescales the position and attitude blocks so that the firmware's
//! formula gives back the stated σ: the horizontal ellipse's semi-major axis for position
//! (EKF3 applies one value to north and east; only the major axis covers every direction,
//! the larger diagonal σ does not when north and east are correlated) and the yaw σ for
//! attitude (EKF3 fuses only yaw from it).

use crate::tracker::pose::{PITCH, ROLL, XX, XY, YAW, YY, ZZ};
use serde::{Deserialize, Serialize};

/// MAV_AUTOPILOT_ARDUPILOTMEGA.
pub const MAV_AUTOPILOT_ARDUPILOTMEGA: u8 = 3;
/// MAV_AUTOPILOT_PX4.
pub const MAV_AUTOPILOT_PX4: u8 = 12;
/// AUTOPILOT_VERSION's message id (asked for with MAV_CMD_REQUEST_MESSAGE).
pub const AUTOPILOT_VERSION_ID: u32 = 148;

/// The autopilot's family, from HEARTBEAT.autopilot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    #[default]
    Unknown,
    ArduPilot,
    Px4,
    /// Another autopilot type (the HEARTBEAT's MAV_AUTOPILOT value).
    Other(u8),
}

impl Family {
    /// The family of a HEARTBEAT's `autopilot` field.
    pub fn of_heartbeat(autopilot: u8) -> Self {
        match autopilot {
            MAV_AUTOPILOT_ARDUPILOTMEGA => Family::ArduPilot,
            MAV_AUTOPILOT_PX4 => Family::Px4,
            0 | 8 => Family::Unknown, // GENERIC, INVALID
            a => Family::Other(a),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Family::Unknown => "unknown",
            Family::ArduPilot => "ArduPilot",
            Family::Px4 => "PX4",
            Family::Other(_) => "other",
        }
    }
}

/// A firmware version as AUTOPILOT_VERSION.flight_sw_version encodes it (ArduPilot and PX4
/// alike): major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Version {
    pub major: u8,
    pub minor: u8,
    pub patch: u8,
    /// FIRMWARE_VERSION_TYPE: 0 dev, 64.. alpha, 128.. beta, 192.. rc, 255 official.
    pub kind: u8,
}

impl Version {
    /// The version of a `flight_sw_version`; `None` for 0 (not reported).
    pub fn from_flight_sw(v: u32) -> Option<Self> {
        (v != 0).then(|| {
            let [major, minor, patch, kind] = v.to_be_bytes();
            Self {
                major,
                minor,
                patch,
                kind,
            }
        })
    }

    /// `dev`, `alpha`, `beta`, `rc` or `official`.
    pub fn kind_name(&self) -> &'static str {
        match self.kind {
            0..=63 => "dev",
            64..=127 => "alpha",
            128..=191 => "beta",
            192..=254 => "rc",
            255 => "official",
        }
    }

    /// At least `major.minor`.
    pub fn at_least(&self, major: u8, minor: u8) -> bool {
        (self.major, self.minor) >= (major, minor)
    }
}

impl std::fmt::Display for Version {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)?;
        if self.kind != 255 {
            write!(f, "-{}", self.kind_name())?;
        }
        Ok(())
    }
}

/// What the bridge knows about the autopilot it locked onto.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct Firmware {
    pub family: Family,
    /// From AUTOPILOT_VERSION, once it arrived.
    pub version: Option<Version>,
}

impl std::fmt::Display for Firmware {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.version {
            Some(v) => write!(f, "{} {v}", self.family.name()),
            None => write!(f, "{} (version not reported)", self.family.name()),
        }
    }
}

/// How a firmware turns the pose covariance into its EKF's noise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IngestRule {
    /// ArduPilot 4.1 – 4.7: posErr = ∛(c0² + c6² + c11²), angErr = ∛(c15² + c18² + c20²).
    CbrtSumSquares,
    /// ArduPilot from 4.8 (master since Feb 2026): posErr = √(c0 + c6 + c11),
    /// angErr = √(c15 + c18 + c20).
    SqrtSum,
    /// PX4: the per-axis variances as they are.
    PerAxis,
}

impl IngestRule {
    /// The rule of `fw`: ArduPilot by version (an unreported or 4.7 version is taken as the
    /// older rule: when unsure, the one whose error errs on the pessimistic side for σ below
    /// 3 m), PX4 per axis, anything else per axis (sent as stated).
    pub fn of(fw: &Firmware) -> Self {
        match fw.family {
            Family::ArduPilot => match fw.version {
                Some(v) if v.at_least(4, 8) => IngestRule::SqrtSum,
                _ => IngestRule::CbrtSumSquares,
            },
            _ => IngestRule::PerAxis,
        }
    }

    /// The (position, attitude) noise σ this rule derives from `cov21`, before the firmware's
    /// floors; for [`IngestRule::PerAxis`] the σ vouch states: the horizontal ellipse's
    /// semi-major axis, and the yaw σ.
    pub fn noise(self, c: &[f32; 21]) -> (f64, f64) {
        let v = |i: usize| f64::from(c[i]);
        let (pos, ang) = ([XX, YY, ZZ], [ROLL, PITCH, YAW]);
        match self {
            IngestRule::CbrtSumSquares => (
                pos.iter().map(|i| v(*i).powi(2)).sum::<f64>().cbrt(),
                ang.iter().map(|i| v(*i).powi(2)).sum::<f64>().cbrt(),
            ),
            IngestRule::SqrtSum => (
                pos.iter().map(|i| v(*i)).sum::<f64>().sqrt(),
                ang.iter().map(|i| v(*i)).sum::<f64>().sqrt(),
            ),
            IngestRule::PerAxis => (
                crate::core::covariance::major_var(v(XX), v(YY), v(XY)).sqrt(),
                v(YAW).sqrt(),
            ),
        }
    }
}

pub use crate::config::CovarianceMode;

impl CovarianceMode {
    /// The rule the covariance is prepared for, given the firmware found.
    pub fn rule(self, fw: &Firmware) -> IngestRule {
        match self {
            CovarianceMode::Auto => IngestRule::of(fw),
            CovarianceMode::Cbrt => IngestRule::CbrtSumSquares,
            CovarianceMode::Sqrt => IngestRule::SqrtSum,
            CovarianceMode::AsStated => IngestRule::PerAxis,
        }
    }
}

/// Indices of the position (x, y, z) and attitude (roll, pitch, yaw) states.
const POS: [usize; 3] = [0, 1, 2];

/// `cov21` prepared for `rule`: the position block scaled by `kp` and the attitude block by
/// `ka` (cross terms by √(kp·ka), so the matrix stays positive semi-definite) such that the
/// firmware's formula returns the stated σ: the horizontal semi-major axis for position, √c20
/// for attitude.
/// [`IngestRule::PerAxis`] returns the covariance unchanged; so does a block that is all zero
/// or not finite (nothing to scale).
pub fn ekf_covariance(cov21: &[f32; 21], rule: IngestRule) -> [f32; 21] {
    if rule == IngestRule::PerAxis {
        return *cov21;
    }
    let (want_pos, want_ang) = IngestRule::PerAxis.noise(cov21);
    let (got_pos, got_ang) = rule.noise(cov21);
    // the formula is homogeneous: of degree 1/2 in the variances (√Σ) or 2/3 (∛Σ²)
    let degree = match rule {
        IngestRule::CbrtSumSquares => 2.0 / 3.0,
        _ => 0.5,
    };
    let scale = |want: f64, got: f64| {
        let k = (want / got).powf(1.0 / degree);
        if k.is_finite() && k > 0.0 {
            k
        } else {
            1.0
        }
    };
    let (kp, ka) = (scale(want_pos, got_pos), scale(want_ang, got_ang));
    let mut out = *cov21;
    let mut i = 0;
    for r in 0..6 {
        for c in r..6 {
            let k = match (POS.contains(&r), POS.contains(&c)) {
                (true, true) => kp,
                (false, false) => ka,
                _ => (kp * ka).sqrt(),
            };
            out[i] = (f64::from(cov21[i]) * k) as f32;
            i += 1;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::Cov2;
    use crate::tracker::pose::pose_cov21;

    fn cov() -> [f32; 21] {
        // σn 0.3 m, σe 0.2 m, correlated; σd 0.1 m; roll/pitch/yaw σ 0.01/0.02/0.05 rad
        let h = Cov2::from_sample(nalgebra::Matrix2::new(0.09, 0.01, 0.01, 0.04));
        pose_cov21(&h, 0.01, [1e-4, 4e-4, 2.5e-3])
    }

    #[test]
    fn version_of_flight_sw() {
        // the real ArduSub log: 67174784 = 0x04010180, "ArduSub V4.1.1 BETA5"
        let v = Version::from_flight_sw(67_174_784).expect("reported");
        assert_eq!((v.major, v.minor, v.patch, v.kind), (4, 1, 1, 128));
        assert_eq!(v.to_string(), "4.1.1-beta");
        assert!(Version::from_flight_sw(0).is_none());
        assert_eq!(
            Version::from_flight_sw(0x0406_03FF).map(|v| v.to_string()),
            Some("4.6.3".into())
        );
    }

    #[test]
    fn rules_by_firmware() {
        let ap = |v: u32| Firmware {
            family: Family::ArduPilot,
            version: Version::from_flight_sw(v),
        };
        assert_eq!(IngestRule::of(&ap(0)), IngestRule::CbrtSumSquares);
        assert_eq!(IngestRule::of(&ap(0x0406_03FF)), IngestRule::CbrtSumSquares);
        assert_eq!(IngestRule::of(&ap(0x0407_00FF)), IngestRule::CbrtSumSquares);
        assert_eq!(IngestRule::of(&ap(0x0408_0000)), IngestRule::SqrtSum);
        let px4 = Firmware {
            family: Family::Px4,
            version: None,
        };
        assert_eq!(IngestRule::of(&px4), IngestRule::PerAxis);
        assert_eq!(Family::of_heartbeat(3), Family::ArduPilot);
        assert_eq!(Family::of_heartbeat(12), Family::Px4);
    }

    #[test]
    fn as_stated_reaches_ardupilot_as_another_sigma() {
        let c = cov();
        let (p_old, _) = IngestRule::CbrtSumSquares.noise(&c);
        let (p_new, _) = IngestRule::SqrtSum.noise(&c);
        // stated: 0.303 m (the semi-major axis); 4.1–4.7 would use 0.214 m (overconfident),
        // 4.8 0.374 m
        assert!((p_old - 0.2140).abs() < 1e-3, "{p_old}");
        assert!((p_new - 0.3742).abs() < 1e-3, "{p_new}");
    }

    #[test]
    fn rescaled_covariance_gives_the_stated_sigma_back() {
        let c = cov();
        for rule in [IngestRule::CbrtSumSquares, IngestRule::SqrtSum] {
            let s = ekf_covariance(&c, rule);
            let (p, a) = rule.noise(&s);
            // the semi-major axis of [[0.09, 0.01], [0.01, 0.04]]
            let major = (0.065f64 + 0.025f64.hypot(0.01)).sqrt();
            assert!((p - major).abs() < 1e-5, "{rule:?}: posErr {p}");
            assert!((a - 0.05).abs() < 1e-5, "{rule:?}: angErr {a}");
            // ratios within each block and the correlation are kept
            let r = f64::from(s[YY]) / f64::from(s[XX]);
            assert!((r - 0.04 / 0.09).abs() < 1e-5);
            assert!((f64::from(s[ZZ]) / f64::from(s[XX]) - 0.01 / 0.09).abs() < 1e-5);
            assert!((f64::from(s[ROLL]) / f64::from(s[YAW]) - 0.04).abs() < 1e-5);
            assert!(f64::from(s[PITCH]) > 0.0);
        }
        assert_eq!(ekf_covariance(&c, IngestRule::PerAxis), c);
        // an ellipse along the north-east diagonal, σ 1 m × 0.1 m: each diagonal σ is 0.71 m,
        // ArduPilot's one σ for both axes must be the 1 m of the major axis
        let h = Cov2::from_sample(nalgebra::Matrix2::new(0.505, 0.495, 0.495, 0.505));
        let d = pose_cov21(&h, 0.01, [1e-4, 4e-4, 2.5e-3]);
        for rule in [IngestRule::CbrtSumSquares, IngestRule::SqrtSum] {
            let (p, _) = rule.noise(&ekf_covariance(&d, rule));
            assert!((p - 1.0).abs() < 1e-5, "{rule:?}: posErr {p}");
        }
        // nothing to scale: a zero block stays zero, nothing becomes NaN
        let z = [0.0f32; 21];
        assert_eq!(ekf_covariance(&z, IngestRule::SqrtSum), z);
    }
}
