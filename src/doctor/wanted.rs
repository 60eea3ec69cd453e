//! The autopilot parameters vouch wants, per firmware and vehicle, with why: the one table the
//! doctor's checks judge by and the shipped parameter files (`configs/params/*.parm`,
//! `configs/params/px4-vouch.params`) are written from (a test holds every line of those files
//! to this table).
//!
//! Sources (see docs/doctor.md): ArduPilot `libraries/AP_VisualOdom/AP_VisualOdom.cpp`
//! (VISO_* meanings, ranges, defaults), `AP_VisualOdom_MAV.cpp` (`handle_pose_estimate`: the
//! noise floors, VISO_QUAL_MIN), `libraries/AP_NavEKF/AP_NavEKF_Source.cpp` (EK3_SRCn_*),
//! `libraries/GCS_MAVLink/GCS_Common.cpp` (`handle_odometry`); PX4
//! `src/modules/ekf2/params_external_vision.yaml` and `EKF2.cpp` (`UpdateExtVisionSample`).

use super::Severity;
use crate::doctor::Vehicle;
use crate::mavlink::firmware::{Family, Version};

/// vouch's capture → ODOMETRY-written latency assumed when none is given (`--latency-ms`, or a
/// run summary): measured on the SITL run (`vouch run --config configs/companion/sim.toml`, the
/// 70 s delivery flight, UDP loopback; README "Measured", docs/one-code-path.md): p50 9.4 ms,
/// p99 14.8 ms, so 10 ms. VISO_DELAY_MS wants the minimum, which is below the median: a measured
/// value for the vehicle's own camera and computer is better.
pub const DEFAULT_LATENCY_MS: f64 = 10.0;

/// How a found value is judged.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Accept {
    /// Exactly the wanted value.
    Equal,
    /// Any of these.
    OneOf(&'static [f32]),
    /// Anything but these.
    NoneOf(&'static [f32]),
    /// Judged by its own check in `checks.rs` (it depends on other parameters, vouch's latency
    /// or what was heard); the value is what the parameter files ship.
    Custom,
}

/// Which ArduPilot vehicles an entry is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scope {
    All,
    /// ArduSub only.
    Sub,
    /// Everything but ArduSub.
    NotSub,
}

/// One wanted parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wanted {
    pub name: &'static str,
    /// The value the parameter files ship (and that [`Accept::Equal`] wants).
    pub value: f32,
    pub accept: Accept,
    /// How bad a value it does not accept is.
    pub severity: Severity,
    /// Why this value, and the fix.
    pub why: &'static str,
    /// What some other values mean (said before the why).
    pub meanings: &'static [(f32, &'static str)],
    pub scope: Scope,
    /// The first and last (major, minor) release that has this parameter; `None` = open.
    pub since: Option<(u8, u8)>,
    pub until: Option<(u8, u8)>,
    /// Absent from a complete parameter list is a problem (this firmware lacks the feature).
    pub core: bool,
    /// Written in the shipped parameter files.
    pub in_files: bool,
}

const fn w(name: &'static str, value: f32, accept: Accept, severity: Severity) -> Wanted {
    Wanted {
        name,
        value,
        accept,
        severity,
        why: "",
        meanings: &[],
        scope: Scope::All,
        since: None,
        until: None,
        core: false,
        in_files: true,
    }
}

impl Wanted {
    const fn why(mut self, why: &'static str) -> Self {
        self.why = why;
        self
    }
    const fn meanings(mut self, m: &'static [(f32, &'static str)]) -> Self {
        self.meanings = m;
        self
    }
    const fn scope(mut self, s: Scope) -> Self {
        self.scope = s;
        self
    }
    const fn since(mut self, major: u8, minor: u8) -> Self {
        self.since = Some((major, minor));
        self
    }
    const fn until(mut self, major: u8, minor: u8) -> Self {
        self.until = Some((major, minor));
        self
    }
    const fn core(mut self) -> Self {
        self.core = true;
        self
    }
    const fn not_in_files(mut self) -> Self {
        self.in_files = false;
        self
    }

    /// `v` is fine by [`Self::accept`] (always for [`Accept::Custom`]: its check decides).
    pub fn accepts(&self, v: f32) -> bool {
        match self.accept {
            Accept::Equal => v == self.value,
            Accept::OneOf(a) => a.contains(&v),
            Accept::NoneOf(a) => !a.contains(&v),
            Accept::Custom => true,
        }
    }

    /// The wanted value in words: `6`, `0, 5 or 7`, `not 3`.
    pub fn wanted_text(&self) -> String {
        let list = |a: &[f32]| -> String {
            let s: Vec<String> = a.iter().map(|v| v.to_string()).collect();
            match s.split_last() {
                Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
                _ => s.join(""),
            }
        };
        match self.accept {
            Accept::Equal | Accept::Custom => self.value.to_string(),
            Accept::OneOf(a) => list(a),
            Accept::NoneOf(a) => format!("not {}", list(a)),
        }
    }

    /// What `v` means for this parameter, if the table says.
    pub fn meaning(&self, v: f32) -> Option<&'static str> {
        self.meanings.iter().find(|(k, _)| *k == v).map(|(_, m)| *m)
    }

    /// For this vehicle (ArduPilot) and release (an unknown release: every entry applies, the
    /// parameter's presence decides).
    pub fn applies(&self, vehicle: Vehicle, version: Option<Version>) -> bool {
        let sub = vehicle == Vehicle::Submarine;
        let scope = match self.scope {
            Scope::All => true,
            Scope::Sub => sub,
            Scope::NotSub => !sub,
        };
        let Some(v) = version else {
            return scope;
        };
        let mm = (v.major, v.minor);
        scope && self.since.is_none_or(|s| mm >= s) && self.until.is_none_or(|u| mm <= u)
    }
}

use Accept::{Custom, Equal, NoneOf, OneOf};
use Severity::{Error, Info, Warning};

/// ArduPilot (ArduCopter, ArduSub, Rover, ArduPlane) taking vouch's ODOMETRY with VISO_TYPE 1.
pub static ARDUPILOT: &[Wanted] = &[
    w("AHRS_EKF_TYPE", 3.0, Equal, Error)
        .why("EKF3 is the filter whose EK3_SRC parameters take external navigation: set AHRS_EKF_TYPE 3")
        .meanings(&[(0.0, "DCM, no EKF: no external navigation"), (2.0, "EKF2, whose external-navigation path is not the one set up here")])
        .core(),
    w("EK2_ENABLE", 0.0, Equal, Info)
        .why("EKF2 is not used (AHRS_EKF_TYPE 3): disabling it frees CPU and memory (optional)"),
    w("EK3_ENABLE", 1.0, Equal, Error)
        .why("EKF3 must run to take external navigation: set EK3_ENABLE 1 and reboot")
        .core(),
    w("VISO_TYPE", 1.0, Equal, Error)
        .why("vouch sends MAVLink ODOMETRY: set VISO_TYPE 1 and reboot (the type is read at boot; the other VISO_* parameters appear after it)")
        .meanings(&[
            (0.0, "poses are ignored (VISO_TYPE 0 = no visual odometry)"),
            (2.0, "the IntelT265 backend rotates and yaw-aligns the poses and drops them for 1 s after each reset"),
            (3.0, "the VOXL backend applies its own frame and jump handling"),
        ])
        .core(),
    w("VISO_POS_X", 0.0, Custom, Info)
        .why("the camera's offset from the IMU/CG, forward, m (EKF3 CorrectExtNavForSensorOffset): set it to your mount"),
    w("VISO_POS_Y", 0.0, Custom, Info)
        .why("the camera's offset from the IMU/CG, right, m: set it to your mount"),
    w("VISO_POS_Z", 0.0, Custom, Info)
        .why("the camera's offset from the IMU/CG, down, m: set it to your mount"),
    w("VISO_SCALE", 1.0, Equal, Warning)
        .why("VISO_SCALE multiplies vouch's positions, which are already in metres: set 1"),
    w("VISO_DELAY_MS", 10.0, Custom, Warning)
        .why("the capture-to-arrival delay, ms (0..250): ArduPilot maps ODOMETRY.time_usec onto its clock with the smallest arrival − stamp of each 100 messages (JitterCorrection), so the constant part of vouch's latency is left for VISO_DELAY_MS"),
    w("VISO_POS_M_NSE", 0.1, Custom, Warning)
        .why("a floor on posErr (default 0.2 m, minimum 0.1): below it EKF3 uses the floor, not vouch's σ"),
    w("VISO_YAW_M_NSE", 0.2, Custom, Info)
        .why("a floor on angErr, used only when EK3_SRC1_YAW = 6; vouch's yaw is the autopilot's own attitude echoed and EKF3 floors it at 5° anyway: leave the default 0.2"),
    w("VISO_QUAL_MIN", 0.0, Custom, Warning)
        .why("ODOMETRY with quality below VISO_QUAL_MIN is dropped; vouch's quality is its inlier count capped at 100 (it never sends −1)")
        .since(4, 5),
    w("EK3_SRC1_POSXY", 6.0, Custom, Error)
        .why("set EK3_SRC1_POSXY 6 (ExternalNav) for GPS-denied use (or put 6 in source set 2 or 3 and switch with an RCx_OPTION 90 switch or MAV_CMD_SET_EKF_SOURCE_SET)")
        .meanings(&[
            (0.0, "no horizontal position source"),
            (3.0, "GPS is the position source: vouch's poses are not used for position"),
            (4.0, "beacons are the position source: vouch's poses are not used for position"),
        ])
        .core(),
    w("EK3_SRC1_VELXY", 0.0, OneOf(&[0.0, 5.0, 7.0]), Warning)
        .why("vouch sends no velocity (NaN in ODOMETRY): 0 (none), or 5/7 when optical flow or wheel encoders give velocity")
        .meanings(&[
            (3.0, "GPS velocity, fused beside vouch's position while a GPS gives it and missing without one"),
            (6.0, "ExternalNav velocity: vouch sends none, so this source never arrives"),
        ]),
    w("EK3_SRC1_POSZ", 1.0, OneOf(&[1.0, 2.0]), Warning)
        .why("vouch's z is not a height measurement: 1 (barometer), or 2 (rangefinder) over flat ground")
        .meanings(&[
            (0.0, "no height source (pre-arm fails: \"Check EK3_SRCn_POSZ\")"),
            (3.0, "GPS height: none without a GPS"),
            (6.0, "ExternalNav height: vouch's z echoes the autopilot's own rangefinder"),
        ])
        .scope(Scope::NotSub),
    w("EK3_SRC1_POSZ", 1.0, Equal, Warning)
        .why("vouch's z is not a height measurement: 1 (barometer = the depth sensor on ArduSub)")
        .meanings(&[
            (0.0, "no height source (pre-arm fails: \"Check EK3_SRCn_POSZ\")"),
            (2.0, "rangefinder height: the distance to the bottom, not depth"),
            (6.0, "ExternalNav height: vouch's z echoes the autopilot's own rangefinder"),
        ])
        .scope(Scope::Sub),
    w("EK3_SRC1_VELZ", 0.0, Equal, Warning)
        .why("vouch sends no velocity: 0 (none); height and climb rate come from EK3_SRC1_POSZ")
        .meanings(&[
            (3.0, "GPS vertical velocity: none arrives without a GPS"),
            (6.0, "ExternalNav vertical velocity: vouch sends none"),
        ]),
    w("EK3_SRC1_YAW", 1.0, Custom, Error)
        .why("vouch echoes the autopilot's own attitude, so yaw must come from elsewhere: set EK3_SRC1_YAW 1 (compass)")
        .meanings(&[
            (0.0, "no yaw source"),
            (2.0, "GPS yaw needs a dual-antenna GPS: not GNSS-denied"),
            (3.0, "GPS yaw (compass fallback) needs a dual-antenna GPS"),
            (6.0, "ExternalNav yaw feeds EKF3 its own yaw back through vouch (no information; the heading drifts)"),
            (8.0, "GSF yaw needs GPS velocity: not GNSS-denied"),
        ])
        .core(),
    w("COMPASS_USE", 1.0, Equal, Warning)
        .why("EK3_SRC1_YAW 1 takes the compass: the heading vouch's north/east frame follows"),
    w("GPS_TYPE", 0.0, Custom, Warning)
        .why("GNSS-denied: 0 (no GPS); a GPS can stay if the EKF sources switch (EK3_SRC2_POSXY 3)")
        .until(4, 5),
    w("GPS1_TYPE", 0.0, Custom, Warning)
        .why("GNSS-denied: 0 (no GPS; GPS_TYPE was renamed GPS1_TYPE in 4.6); a GPS can stay if the EKF sources switch (EK3_SRC2_POSXY 3)")
        .since(4, 6),
    w("RNGFND1_ORIENT", 25.0, Custom, Error)
        .why("vouch needs the height above the ground: a rangefinder facing down (25)"),
    w("RNGFND1_TYPE", 23.0, Custom, Error)
        .why("a downward range: the Blue Robotics Ping sonar is type 23, on a serial port with SERIALn_PROTOCOL 9 (Rangefinder)")
        .scope(Scope::Sub),
];

/// PX4 (EKF2) taking vouch's ODOMETRY.
pub static PX4: &[Wanted] = &[
    w("EKF2_EV_CTRL", 1.0, Custom, Error)
        .why("bit 0 fuses vouch's horizontal position; vouch echoes PX4's own attitude (bit 3, yaw, would feed it back), sends no velocity (bit 2) and its z is not a height (bit 1): 1")
        .since(1, 14)
        .core(),
    w("EKF2_AID_MASK", 8.0, Custom, Error)
        .why("PX4 ≤ 1.13: bit 3 (8) fuses vision position; bit 4 (16, vision yaw) would feed PX4's own yaw back: 8 (plus bit 0 only if a GPS is used)")
        .until(1, 13)
        .core()
        .not_in_files(),
    w("EKF2_EV_DELAY", 0.0, Custom, Warning)
        .why("the vision delay relative to the IMU, ms (0..300)"),
    w("EKF2_EV_NOISE_MD", 0.0, Equal, Warning)
        .why("0: EKF2 uses ODOMETRY's variance, floored by EKF2_EVP_NOISE (vouch's σ is the point)")
        .meanings(&[(1.0, "the parameters replace vouch's stated variance")]),
    w("EKF2_EVP_NOISE", 0.1, Custom, Warning)
        .why("a floor on the position σ (default 0.1 m): below it EKF2 uses the floor, not vouch's σ"),
    w("EKF2_EV_QMIN", 0.0, Custom, Warning)
        .why("vision is fused only with quality ≥ EKF2_EV_QMIN (≤ 0 disables the test); vouch's quality is its inlier count capped at 100"),
    w("EKF2_HGT_REF", 0.0, NoneOf(&[3.0]), Warning)
        .why("vouch's z is not a height measurement: 0 (barometer), 1 (GPS) or 2 (rangefinder)")
        .meanings(&[(3.0, "vision height: vouch's z echoes the autopilot's rangefinder")])
        .since(1, 14),
    w("EKF2_HGT_MODE", 0.0, NoneOf(&[3.0]), Warning)
        .why("PX4 ≤ 1.13: vouch's z is not a height measurement: not 3 (vision)")
        .meanings(&[(3.0, "vision height: vouch's z echoes the autopilot's rangefinder")])
        .until(1, 13)
        .not_in_files(),
    w("EKF2_GPS_CTRL", 0.0, Equal, Warning)
        .why("GNSS-denied: 0 (no GPS fusion); GPS beside vouch works while it has fixes")
        .since(1, 14),
    w("EKF2_EV_POS_X", 0.0, Custom, Info)
        .why("the camera's offset from the IMU, forward, m: set it to your mount"),
    w("EKF2_EV_POS_Y", 0.0, Custom, Info)
        .why("the camera's offset from the IMU, right, m: set it to your mount"),
    w("EKF2_EV_POS_Z", 0.0, Custom, Info)
        .why("the camera's offset from the IMU, down, m: set it to your mount"),
];

/// The table of a firmware family (empty for an unknown one).
pub fn table(family: Family) -> &'static [Wanted] {
    match family {
        Family::ArduPilot => ARDUPILOT,
        Family::Px4 => PX4,
        _ => &[],
    }
}

/// The entry for `name` on this vehicle and release.
pub fn lookup(
    family: Family,
    vehicle: Vehicle,
    version: Option<Version>,
    name: &str,
) -> Option<&'static Wanted> {
    table(family)
        .iter()
        .find(|e| e.name == name && e.applies(vehicle, version))
}

/// A line of a parameter file that is not `NAME VALUE`.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("line {line}: '{text}' is not NAME VALUE (or QGC's SYS COMP NAME VALUE TYPE)")]
pub struct ParamFileError {
    pub line: usize,
    pub text: String,
}

/// The (name, value) lines of a parameter file: Mission Planner / MAVProxy `.parm` (`NAME VALUE`
/// or `NAME,VALUE`) or QGroundControl `.params` (tab-separated `SYS COMP NAME VALUE TYPE`);
/// `#` starts a comment line.
///
/// # Errors
/// A line that is neither form.
pub fn parse_param_file(text: &str) -> Result<Vec<(String, f32)>, ParamFileError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .collect();
        let (name, value) = match f[..] {
            [n, v] => (n, v),
            [_, _, n, v, _] => (n, v),
            _ => ("", ""),
        };
        let ok_name = !name.is_empty()
            && name.len() <= 16
            && name
                .chars()
                .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_');
        match value.parse::<f32>() {
            Ok(v) if ok_name && v.is_finite() => out.push((name.to_string(), v)),
            _ => {
                return Err(ParamFileError {
                    line: i + 1,
                    text: raw.to_string(),
                })
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_accepts_its_own_value_and_names_fit_mavlink() {
        for e in ARDUPILOT.iter().chain(PX4) {
            assert!(e.accepts(e.value), "{}", e.name);
            assert!(e.name.len() <= 16, "{}", e.name);
            assert!(!e.why.is_empty(), "{}", e.name);
            for (v, _) in e.meanings {
                assert!(!e.accepts(*v) || e.accept == Custom, "{} {v}", e.name);
            }
        }
    }

    #[test]
    fn entries_by_vehicle_and_release() {
        let v = |s: u32| Version::from_flight_sw(s);
        let sub = Vehicle::Submarine;
        let copter = Vehicle::Copter;
        let posz = lookup(Family::ArduPilot, sub, None, "EK3_SRC1_POSZ").expect("sub");
        assert!(!posz.accepts(2.0));
        let posz = lookup(Family::ArduPilot, copter, None, "EK3_SRC1_POSZ").expect("copter");
        assert!(posz.accepts(2.0));
        assert_eq!(posz.wanted_text(), "1 or 2");
        assert!(lookup(Family::ArduPilot, copter, v(0x0406_00FF), "GPS_TYPE").is_none());
        assert!(lookup(Family::ArduPilot, copter, v(0x0406_00FF), "GPS1_TYPE").is_some());
        assert!(lookup(Family::ArduPilot, copter, v(0x0405_07FF), "GPS_TYPE").is_some());
        assert!(lookup(Family::ArduPilot, copter, v(0x0404_00FF), "VISO_QUAL_MIN").is_none());
        assert!(lookup(Family::ArduPilot, copter, None, "RNGFND1_TYPE").is_none());
        assert!(lookup(Family::Px4, copter, v(0x010D_00FF), "EKF2_AID_MASK").is_some());
        assert!(lookup(Family::Px4, copter, v(0x010E_00FF), "EKF2_AID_MASK").is_none());
        assert!(lookup(Family::Unknown, copter, None, "VISO_TYPE").is_none());
        let velxy = lookup(Family::ArduPilot, copter, None, "EK3_SRC1_VELXY").expect("velxy");
        assert_eq!(velxy.wanted_text(), "0, 5 or 7");
    }

    #[test]
    fn parameter_files_parse_both_forms_and_refuse_junk() {
        let p =
            parse_param_file("# c\nVISO_TYPE 1\nEK3_SRC1_POSXY,6\n\n1\t1\tEKF2_EV_CTRL\t1\t6\n")
                .expect("parse");
        assert_eq!(
            p,
            vec![
                ("VISO_TYPE".into(), 1.0),
                ("EK3_SRC1_POSXY".into(), 6.0),
                ("EKF2_EV_CTRL".into(), 1.0)
            ]
        );
        for bad in [
            "VISO_TYPE",
            "viso_type 1",
            "VISO_TYPE one",
            "A B C",
            "X nan",
        ] {
            assert!(parse_param_file(bad).is_err(), "{bad}");
        }
        assert_eq!(
            parse_param_file("# ok\nVISO_TYPE 1 # trailing\n").map_err(|e| e.line),
            Err(2)
        );
    }
}
