//! What a real survey's metadata is worth: the standard uncertainty of each source `vouch eval`
//! takes from a photo log (heading, roll and pitch, height, focal length), per kind of platform,
//! with where each value comes from.
//!
//! The configuration's defaults are datasheet values for an IMU and altimeter sampled with the
//! camera, as on the vehicle (`vouch run` stamps MAVLink attitude at each frame). A photo's
//! metadata is not that: the angles are the autopilot's near the exposure, the heading may be
//! the course over ground, the height is above the take-off point and the focal length is the
//! EXIF's nominal one. None of these values is fitted to a data set; each follows from the
//! platform's physics and specifications, stated in [`Source::why`].

use super::survey::{CameraMount, SurveyFrame};
use crate::config::UncertaintyConfig;
use serde::Serialize;

/// The uncertainty sources `vouch eval` states for a nadir flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Platform {
    /// fixed-wing-log for a body-fixed camera, gimbal-log for a gimbal (as --camera-mount
    /// resolves); the default unless --config is given.
    Auto,
    /// The configuration's [uncertainty] values as they are (datasheet values for an IMU and
    /// altimeter sampled with the camera: what `vouch run` has on the vehicle); the default
    /// with --config.
    Config,
    /// A survey fixed-wing's photo log (senseFly, eBee class): body-fixed camera, the
    /// autopilot's angles near the exposure, the heading possibly the course over ground,
    /// barometric height above take-off, EXIF focal length.
    FixedWingLog,
    /// A consumer multicopter's photo log (DJI class): a stabilised gimbal, compass heading,
    /// barometric height above take-off, EXIF focal length.
    GimbalLog,
}

/// A source of a survey pair's error.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// Heading, degrees (`uncertainty.u_yaw_deg`).
    Yaw,
    /// Roll, degrees.
    Roll,
    /// Pitch, degrees.
    Pitch,
    /// Height above the surface, m (`uncertainty.u_depth_m`).
    Height,
    /// Focal length, fraction (`uncertainty.u_focal_rel`).
    Focal,
}

/// One source's standard uncertainty and where it comes from.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Source {
    pub source: SourceKind,
    pub value: f64,
    pub unit: &'static str,
    pub why: &'static str,
}

/// Every frame's height comes from a rangefinder.
fn ranged(frames: &[SurveyFrame]) -> bool {
    frames.iter().all(|f| f.range_m.is_some_and(|r| r > 0.0))
}

/// The heading's source of [`Platform::FixedWingLog`] once each photo's crab comes from the
/// wind ([`super::wind::apply_crab`]), replacing the 15° that covers an unknown crab.
pub const MOUNT_YAW: Source = Source {
    source: SourceKind::Yaw,
    value: 3.0,
    unit: "deg",
    why: "the logged course plus each photo's crab from the wind its speeds give (the crab's own u is stated per photo on top of this: summary.json's crab); what remains is the camera's uncalibrated mounting yaw in the airframe, 2–3° for a compact camera fixed by hand",
};

const RANGEFINDER_M: Source = Source {
    source: SourceKind::Height,
    value: 0.3,
    unit: "m",
    why: "a laser rangefinder (range_m in every row): centimetres on bare ground, but over crops and canopy its spot lands on the tops or between them",
};

impl Platform {
    /// `Auto` decided for a camera `mount` (already resolved).
    pub fn resolve(self, mount: CameraMount) -> Self {
        match (self, mount) {
            (Platform::Auto, CameraMount::Gimbal) => Platform::GimbalLog,
            (Platform::Auto, _) => Platform::FixedWingLog,
            (p, _) => p,
        }
    }

    /// The sources of this platform (resolved) for `frames`; `None` for [`Platform::Config`]
    /// (the configuration's values stand).
    pub fn sources(self, frames: &[SurveyFrame]) -> Option<Vec<Source>> {
        let mut s = match self {
            Platform::Auto | Platform::Config => return None,
            Platform::FixedWingLog => vec![
                Source {
                    source: SourceKind::Yaw,
                    value: 15.0,
                    unit: "deg",
                    why: "the logged heading may be the course over ground (senseFly writes GPSTrack): it differs from where the camera points by the crab angle asin(crosswind / airspeed), 12–20° rms over all line directions for a 10–14 m/s survey fixed-wing in a 4–5 m/s wind; plus the camera's uncalibrated mounting yaw",
                },
                Source {
                    source: SourceKind::Roll,
                    value: 2.0,
                    unit: "deg",
                    why: "the autopilot's angle written near, not at, the exposure: a small fixed-wing rolls at 10–20°/s in light turbulence, so 0.1 s of offset is 1–2°; plus ~1° of uncalibrated camera mounting",
                },
                Source {
                    source: SourceKind::Pitch,
                    value: 2.0,
                    unit: "deg",
                    why: "as roll: angle near the exposure and uncalibrated mounting",
                },
                Source {
                    source: SourceKind::Height,
                    value: 3.0,
                    unit: "m",
                    why: "barometric height above the take-off point: 1–2 m of drift over a 20-minute flight, and the surface under the camera is not at the take-off's height (a few metres of relief over farmland)",
                },
                Source {
                    source: SourceKind::Focal,
                    value: 0.03,
                    unit: "fraction",
                    why: "the EXIF's nominal focal length of an uncalibrated compact camera (rounded to 0.1 mm) and its unmodelled wide-angle radial distortion",
                },
            ],
            Platform::GimbalLog => vec![
                Source {
                    source: SourceKind::Yaw,
                    value: 3.0,
                    unit: "deg",
                    why: "a consumer compass after calibration is good to 2–3° away from steel and power lines; the gimbal's yaw follows it",
                },
                Source {
                    source: SourceKind::Roll,
                    value: 0.5,
                    unit: "deg",
                    why: "the gimbal holds the camera to ±0.02° about its reference, but the reference is the multicopter's AHRS (0.3–1°)",
                },
                Source {
                    source: SourceKind::Pitch,
                    value: 0.5,
                    unit: "deg",
                    why: "as roll: the gimbal's reference is the AHRS's",
                },
                Source {
                    source: SourceKind::Height,
                    value: 3.0,
                    unit: "m",
                    why: "barometric RelativeAltitude above the take-off point: 1–2 m of drift over a flight, and the surface under the camera is not at the take-off's height",
                },
                Source {
                    source: SourceKind::Focal,
                    value: 0.02,
                    unit: "fraction",
                    why: "the EXIF's nominal focal length of a factory-calibrated but not user-calibrated camera",
                },
            ],
        };
        if ranged(frames) {
            for x in s.iter_mut().filter(|x| x.source == SourceKind::Height) {
                *x = RANGEFINDER_M;
            }
        }
        Some(s)
    }

    /// Sets `u`'s source values to this platform's (resolved) for `frames`, and returns the
    /// sources in use: this platform's, or with [`Platform::Config`] the configuration's values
    /// in `u`, left as they are.
    pub fn apply(self, u: &mut UncertaintyConfig, frames: &[SurveyFrame]) -> Vec<Source> {
        let Some(sources) = self.sources(frames) else {
            const WHY: &str = "the configuration's [uncertainty] value";
            let s = |source, value, unit| Source {
                source,
                value,
                unit,
                why: WHY,
            };
            return vec![
                s(SourceKind::Yaw, u.u_yaw_deg, "deg"),
                s(SourceKind::Roll, u.u_roll_deg, "deg"),
                s(SourceKind::Pitch, u.u_pitch_deg, "deg"),
                s(SourceKind::Height, u.u_depth_m, "m"),
                s(SourceKind::Focal, u.u_focal_rel, "fraction"),
            ];
        };
        for s in &sources {
            let slot = match s.source {
                SourceKind::Yaw => &mut u.u_yaw_deg,
                SourceKind::Roll => &mut u.u_roll_deg,
                SourceKind::Pitch => &mut u.u_pitch_deg,
                SourceKind::Height => &mut u.u_depth_m,
                SourceKind::Focal => &mut u.u_focal_rel,
            };
            *slot = s.value;
        }
        sources
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Platform::Auto => "auto",
            Platform::Config => "config",
            Platform::FixedWingLog => "fixed-wing-log",
            Platform::GimbalLog => "gimbal-log",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(range_m: Option<f64>) -> SurveyFrame {
        SurveyFrame {
            file: "a.jpg".into(),
            lat_deg: 41.0,
            lon_deg: -83.0,
            rel_alt_m: 70.0,
            gimbal_pitch_deg: Some(-90.0),
            gimbal_yaw_deg: Some(30.0),
            flight_yaw_deg: Some(30.0),
            flight_roll_deg: Some(0.0),
            flight_pitch_deg: Some(0.0),
            focal_px: 1400.0,
            width_px: 2000,
            height_px: 1500,
            range_m,
            crab_deg: 0.0,
            crab_var_rad2: 0.0,
            ground_speed_mps: None,
            air_speed_mps: None,
        }
    }

    #[test]
    fn auto_follows_the_mount_and_config_keeps_the_configuration() {
        assert_eq!(
            Platform::Auto.resolve(CameraMount::Body),
            Platform::FixedWingLog
        );
        assert_eq!(
            Platform::Auto.resolve(CameraMount::Gimbal),
            Platform::GimbalLog
        );
        assert_eq!(
            Platform::Config.resolve(CameraMount::Gimbal),
            Platform::Config
        );
        let mut u = UncertaintyConfig::default();
        let before = u.clone();
        let used = Platform::Config.apply(&mut u, &[frame(None)]);
        assert!(Platform::Config.sources(&[frame(None)]).is_none());
        assert_eq!(u, before);
        assert_eq!(used[0].source, SourceKind::Yaw);
        assert_eq!(used[0].value, before.u_yaw_deg);
    }

    #[test]
    fn a_preset_sets_every_source_it_states() {
        let mut u = UncertaintyConfig::default();
        let sources = Platform::FixedWingLog.apply(&mut u, &[frame(None), frame(None)]);
        assert_eq!(sources.len(), 5);
        assert_eq!(u.u_yaw_deg, 15.0);
        assert_eq!(u.u_roll_deg, 2.0);
        assert_eq!(u.u_pitch_deg, 2.0);
        assert_eq!(u.u_depth_m, 3.0);
        assert_eq!(u.u_focal_rel, 0.03);
        assert!(sources.iter().all(|s| !s.why.is_empty()));
    }

    #[test]
    fn a_rangefinder_in_every_row_sets_the_height_source() {
        let mut u = UncertaintyConfig::default();
        Platform::GimbalLog.apply(&mut u, &[frame(Some(60.0)), frame(Some(61.0))]);
        assert_eq!(u.u_depth_m, 0.3);
        let mut u = UncertaintyConfig::default();
        Platform::GimbalLog.apply(&mut u, &[frame(Some(60.0)), frame(None)]);
        assert_eq!(u.u_depth_m, 3.0);
    }
}
