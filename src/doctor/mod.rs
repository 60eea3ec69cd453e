//! `vouch doctor`: is the autopilot set up to take vouch's poses? From what the autopilot says on
//! a link (live) or said in a telemetry log, each problem and its fix for the firmware found.
//!
//! - [`observe`]: every message into [`Observations`] (who the autopilot is, its firmware and
//!   version, its parameters, the rate of each stream, the rangefinder, the EKF origin, vouch's
//!   own ODOMETRY if it was on the link).
//! - [`wanted`]: the values vouch wants per firmware and vehicle, with why: one table that the
//!   checks and the shipped parameter files (`configs/params/`) both follow.
//! - [`checks`]: pure functions from the observations and vouch's side of the setup (its
//!   configuration and latency) to a list of [`Problem`]s.
//! - [`live`]: what vouch says on a live link to learn all that (heartbeat, AUTOPILOT_VERSION,
//!   the parameter list, GPS_GLOBAL_ORIGIN, the streams vouch needs), and when it has heard
//!   enough.
//!
//! The advice follows how ArduPilot (AP_VisualOdom, GCS_MAVLINK, EKF3) and PX4 (EKF2) take
//! external navigation, as read from their source (docs/doctor.md lists the files, functions and
//! pull requests); what was not verified for a release is said to be unverified in the text.

pub mod checks;
pub mod live;
pub mod observe;
pub mod wanted;

pub use checks::{check, Latency, VouchSide};
pub use observe::{Observations, StreamStats};

use mavlink::dialects::ardupilotmega::MavType;
use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};

/// How bad a problem is for vouch's poses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    /// The poses will not be used (or nothing can be said without the fix).
    Error,
    /// The poses are used, but worse than they could be.
    Warning,
    /// Worth knowing; nothing to fix.
    Info,
}

impl Severity {
    pub fn name(self) -> &'static str {
        match self {
            Severity::Error => "error",
            Severity::Warning => "warning",
            Severity::Info => "info",
        }
    }
}

/// What a problem is about: an autopilot (or vouch) parameter, or a MAVLink stream.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Subject {
    Parameter(String),
    Stream(String),
}

impl Subject {
    pub fn name(&self) -> &str {
        match self {
            Subject::Parameter(s) | Subject::Stream(s) => s,
        }
    }
}

/// The value found: a number, a text, or nothing.
#[derive(Clone, Debug, PartialEq)]
pub enum Found {
    Number(f64),
    Text(String),
    Missing,
}

impl Found {
    /// A parameter's value as the autopilot sent it (an f32), as its shortest decimal: 0.2, not
    /// 0.200000003.
    pub fn param(v: f32) -> Self {
        Found::Number(param_f64(v))
    }
}

/// `v` as the f64 with the same shortest decimal representation (0.2f32 → 0.2).
pub fn param_f64(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(f64::from(v))
}

impl std::fmt::Display for Found {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Found::Number(v) => write!(f, "{v}"),
            Found::Text(s) => write!(f, "{s}"),
            Found::Missing => write!(f, "missing"),
        }
    }
}

impl Serialize for Found {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Found::Number(v) if v.is_finite() => s.serialize_f64(*v),
            Found::Number(v) => s.serialize_str(&v.to_string()),
            Found::Text(t) => s.serialize_str(t),
            Found::Missing => s.serialize_str("missing"),
        }
    }
}

/// One thing to fix (or know) about the autopilot's setup for vouch's poses.
#[derive(Clone, Debug, PartialEq)]
pub struct Problem {
    pub subject: Subject,
    pub found: Found,
    /// The value or state wanted, in words.
    pub wanted: String,
    /// Why, and the fix: one or two sentences.
    pub why: String,
    pub severity: Severity,
}

impl Problem {
    fn new(
        subject: Subject,
        found: Found,
        wanted: impl Into<String>,
        why: impl Into<String>,
        severity: Severity,
    ) -> Self {
        Self {
            subject,
            found,
            wanted: wanted.into(),
            why: why.into(),
            severity,
        }
    }

    /// A problem with an autopilot (or vouch) parameter.
    pub fn param(
        name: &str,
        found: Found,
        wanted: impl Into<String>,
        why: impl Into<String>,
        severity: Severity,
    ) -> Self {
        Self::new(
            Subject::Parameter(name.into()),
            found,
            wanted,
            why,
            severity,
        )
    }

    /// A problem with a MAVLink stream.
    pub fn stream(
        name: &str,
        found: Found,
        wanted: impl Into<String>,
        why: impl Into<String>,
        severity: Severity,
    ) -> Self {
        Self::new(Subject::Stream(name.into()), found, wanted, why, severity)
    }
}

impl std::fmt::Display for Problem {
    /// `error    VISO_TYPE = 0, wanted 1: poses are ignored …`
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:<8} {} = {}, wanted {}: {}",
            self.severity.name(),
            self.subject.name(),
            self.found,
            self.wanted,
            self.why
        )
    }
}

impl Serialize for Problem {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(5))?;
        match &self.subject {
            Subject::Parameter(p) => m.serialize_entry("parameter", p)?,
            Subject::Stream(p) => m.serialize_entry("stream", p)?,
        }
        m.serialize_entry("found", &self.found)?;
        m.serialize_entry("wanted", &self.wanted)?;
        m.serialize_entry("why", &self.why)?;
        m.serialize_entry("severity", &self.severity)?;
        m.end()
    }
}

/// The kind of vehicle, from HEARTBEAT.type (MAV_TYPE).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Vehicle {
    Copter,
    Submarine,
    Rover,
    Boat,
    Plane,
    Other(MavType),
}

impl Vehicle {
    pub fn of(t: MavType) -> Self {
        use MavType::*;
        match t {
            MAV_TYPE_QUADROTOR | MAV_TYPE_HEXAROTOR | MAV_TYPE_OCTOROTOR | MAV_TYPE_TRICOPTER
            | MAV_TYPE_COAXIAL | MAV_TYPE_HELICOPTER | MAV_TYPE_DODECAROTOR
            | MAV_TYPE_DECAROTOR => Vehicle::Copter,
            MAV_TYPE_SUBMARINE => Vehicle::Submarine,
            MAV_TYPE_GROUND_ROVER => Vehicle::Rover,
            MAV_TYPE_SURFACE_BOAT => Vehicle::Boat,
            MAV_TYPE_FIXED_WING
            | MAV_TYPE_VTOL_TAILSITTER_DUOROTOR
            | MAV_TYPE_VTOL_TAILSITTER_QUADROTOR
            | MAV_TYPE_VTOL_TILTROTOR
            | MAV_TYPE_VTOL_FIXEDROTOR
            | MAV_TYPE_VTOL_TAILSITTER
            | MAV_TYPE_VTOL_TILTWING => Vehicle::Plane,
            other => Vehicle::Other(other),
        }
    }

    /// `copter`, `submarine`, `rover`, `boat`, `plane`, or the MAV_TYPE's own name in lower case.
    pub fn name(self) -> String {
        match self {
            Vehicle::Copter => "copter".into(),
            Vehicle::Submarine => "submarine".into(),
            Vehicle::Rover => "rover".into(),
            Vehicle::Boat => "boat".into(),
            Vehicle::Plane => "plane".into(),
            Vehicle::Other(t) => mav_type_name(t),
        }
    }

    /// The ArduPilot firmware that flies this vehicle (`ArduCopter`, `ArduSub`, …).
    pub fn ardupilot_firmware(self) -> Option<&'static str> {
        match self {
            Vehicle::Copter => Some("ArduCopter"),
            Vehicle::Submarine => Some("ArduSub"),
            Vehicle::Rover | Vehicle::Boat => Some("Rover"),
            Vehicle::Plane => Some("ArduPlane"),
            Vehicle::Other(_) => None,
        }
    }
}

/// A MAV_TYPE as a short lower-case name: MAV_TYPE_GCS → `gcs`.
pub fn mav_type_name(t: MavType) -> String {
    let s = format!("{t:?}");
    s.strip_prefix("MAV_TYPE_").unwrap_or(&s).to_lowercase()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn problems_print_and_serialise_as_the_contract_says() {
        let p = Problem::param(
            "VISO_TYPE",
            Found::param(0.0),
            "1",
            "poses are ignored",
            Severity::Error,
        );
        assert_eq!(
            p.to_string(),
            "error    VISO_TYPE = 0, wanted 1: poses are ignored"
        );
        let j = serde_json::to_value(&p).expect("json");
        assert_eq!(j["parameter"], "VISO_TYPE");
        assert_eq!(j["found"], 0.0);
        assert_eq!(j["severity"], "error");
        assert!(j.get("stream").is_none());
        let s = Problem::stream(
            "ATTITUDE",
            Found::Missing,
            "≥ 20 Hz",
            "x",
            Severity::Warning,
        );
        let j = serde_json::to_value(&s).expect("json");
        assert_eq!(j["stream"], "ATTITUDE");
        assert_eq!(j["found"], "missing");
        // an f32 parameter keeps its short decimal form
        assert_eq!(Found::param(0.2), Found::Number(0.2));
        assert_eq!(Found::param(0.2).to_string(), "0.2");
    }

    #[test]
    fn vehicles_by_mav_type() {
        assert_eq!(Vehicle::of(MavType::MAV_TYPE_SUBMARINE), Vehicle::Submarine);
        assert_eq!(Vehicle::of(MavType::MAV_TYPE_QUADROTOR).name(), "copter");
        assert_eq!(
            Vehicle::of(MavType::MAV_TYPE_SUBMARINE).ardupilot_firmware(),
            Some("ArduSub")
        );
        assert_eq!(Vehicle::of(MavType::MAV_TYPE_GCS).name(), "gcs");
    }
}
