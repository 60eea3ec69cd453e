//! Missions: waypoint lists with altitude and speed, built in (`delivery`, `square`) or read from
//! a TOML file or a QGroundControl `.plan`.
//!
//! TOML format (every key per waypoint; `vo` marks the legs *ending* at that waypoint on which
//! visual odometry runs; `vehicle` is optional):
//!
//! ```toml
//! name = "my-mission"
//! vehicle = "multicopter"  # or "crawler": stays level, no gusts
//! [[waypoint]]
//! n_m = 0.0        # north of the start, m
//! e_m = 0.0        # east of the start, m
//! alt_m = 50.0     # height above the ground, m
//! speed_m_s = 2.5  # speed on the leg to this waypoint, m/s
//! vo = false
//! ```
//!
//! The vehicle starts on the ground at (0, 0).

use crate::SimError;
use serde::Deserialize;
use std::path::Path;

/// One waypoint.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    pub n_m: f64,
    pub e_m: f64,
    /// Height above the ground, m.
    pub alt_m: f64,
    /// Speed on the leg to this waypoint, m/s.
    pub speed_m_s: f64,
    /// Visual odometry runs on the leg to this waypoint.
    #[serde(default)]
    pub vo: bool,
}

impl Waypoint {
    /// A waypoint `n_m` north, `e_m` east, `alt_m` above the ground, reached at `speed_m_s`,
    /// with VO on the leg to it when `vo`.
    pub const fn new(n_m: f64, e_m: f64, alt_m: f64, speed_m_s: f64, vo: bool) -> Self {
        Self {
            n_m,
            e_m,
            alt_m,
            speed_m_s,
            vo,
        }
    }
}

/// Slowest and fastest leg speed a mission may ask for, m/s.
pub const MIN_SPEED_M_S: f64 = 0.1;
pub const MAX_SPEED_M_S: f64 = 100.0;
/// Highest waypoint above the ground, m.
pub const MAX_ALT_M: f64 = 10_000.0;
/// Farthest waypoint from the start, m.
pub const MAX_DISTANCE_M: f64 = 100_000.0;
/// Most waypoints in a mission.
pub const MAX_WAYPOINTS: usize = 10_000;
/// Longest mission simulated (at the legs' speeds), s; the lock-step flight stops at 1 h.
pub const MAX_DURATION_S: f64 = 3000.0;

/// What flies (or drives) the mission.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleKind {
    /// A multirotor: it tilts into each acceleration and wind gusts push it.
    #[default]
    Multicopter,
    /// A crawler on the floor (or a ROV held level on it): it stays level, no gusts; the
    /// waypoints' `alt_m` is the camera's height above the floor.
    Crawler,
}

/// A mission.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mission {
    pub name: String,
    /// `vehicle = "multicopter"` (default) or `"crawler"`.
    #[serde(default)]
    pub vehicle: VehicleKind,
    #[serde(rename = "waypoint")]
    pub waypoints: Vec<Waypoint>,
}

impl Mission {
    /// Thesis section 2.2.3: take off to 50 m, 60 m along x (north) at 5 m/s, land; VO during
    /// the cruise only.
    pub fn delivery() -> Self {
        Self {
            name: "delivery".into(),
            vehicle: VehicleKind::Multicopter,
            waypoints: vec![
                Waypoint::new(0.0, 0.0, 50.0, 2.5, false),
                Waypoint::new(60.0, 0.0, 50.0, 5.0, true),
                Waypoint::new(60.0, 0.0, 0.0, 2.0, false),
            ],
        }
    }

    /// Thesis section 2.2.9: a closed square loop at 50 m (40 m sides at 5 m/s), VO on all four
    /// sides.
    pub fn square() -> Self {
        let side = 40.0;
        let corner = |n: f64, e: f64| Waypoint::new(n, e, 50.0, 5.0, true);
        Self {
            name: "square".into(),
            vehicle: VehicleKind::Multicopter,
            waypoints: vec![
                Waypoint::new(0.0, 0.0, 50.0, 2.5, false),
                corner(side, 0.0),
                corner(side, side),
                corner(0.0, side),
                corner(0.0, 0.0),
                Waypoint {
                    n_m: 0.0,
                    e_m: 0.0,
                    alt_m: 0.0,
                    speed_m_s: 2.0,
                    vo: false,
                },
            ],
        }
    }

    /// `delivery`, `square`, or a file (`.toml` or QGroundControl `.plan`).
    ///
    /// # Errors
    /// Unknown name, unreadable or invalid file.
    pub fn from_arg(arg: &str) -> Result<Self, SimError> {
        match arg {
            "delivery" => Ok(Self::delivery()),
            "square" => Ok(Self::square()),
            path => Self::load(Path::new(path)),
        }
    }

    /// Reads a mission file.
    ///
    /// # Errors
    /// Unreadable, unparsable or invalid.
    pub fn load(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            SimError::Invalid(format!(
                "mission {}: {e} (built in: delivery, square)",
                path.display()
            ))
        })?;
        let m = if path.extension().is_some_and(|e| e == "plan") {
            Self::from_qgc_plan(&text)
                .map_err(|e| SimError::Invalid(format!("mission {}: {e}", path.display())))?
        } else {
            toml::from_str::<Mission>(&text).map_err(|e| {
                SimError::Invalid(format!(
                    "mission {}: {}",
                    path.display(),
                    e.to_string().trim()
                ))
            })?
        };
        m.validate()
            .map_err(|e| SimError::Invalid(format!("mission {}: {e}", path.display())))?;
        Ok(m)
    }

    /// QGroundControl `.plan` (JSON): NAV_WAYPOINT (16), NAV_TAKEOFF (22) and NAV_LAND (21)
    /// items, positions relative to `plannedHomePosition` (equirectangular, fine over a few km),
    /// altitudes relative to home. The mission speed comes from DO_CHANGE_SPEED (178) items or
    /// `cruiseSpeed`. VO runs on every level leg (equal altitude at both ends, above 1 m).
    ///
    /// # Errors
    /// Malformed JSON or missing fields.
    pub fn from_qgc_plan(text: &str) -> Result<Self, String> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
        let mission = v.get("mission").ok_or("no \"mission\" object")?;
        let home = mission
            .get("plannedHomePosition")
            .and_then(|h| h.as_array())
            .ok_or("no mission.plannedHomePosition")?;
        let num = |x: Option<&serde_json::Value>| x.and_then(|y| y.as_f64());
        let (lat0, lon0) = (
            num(home.first()).ok_or("bad home latitude")?,
            num(home.get(1)).ok_or("bad home longitude")?,
        );
        let mut speed = num(mission.get("cruiseSpeed")).unwrap_or(5.0);
        let items = mission
            .get("items")
            .and_then(|i| i.as_array())
            .ok_or("no mission.items")?;
        const R_EARTH_M: f64 = 6_371_000.0;
        let mut wps: Vec<Waypoint> = Vec::new();
        for (i, it) in items.iter().enumerate() {
            let cmd = it.get("command").and_then(|c| c.as_u64()).unwrap_or(0);
            let p = it.get("params").and_then(|p| p.as_array());
            match cmd {
                178 => {
                    if let Some(s) = p.and_then(|p| num(p.get(1))) {
                        if s > 0.0 {
                            speed = s;
                        }
                    }
                }
                16 | 21 | 22 => {
                    let p = p.ok_or(format!("item {i}: no params"))?;
                    let lat = num(p.get(4)).unwrap_or(lat0);
                    let lon = num(p.get(5)).unwrap_or(lon0);
                    let alt = if cmd == 21 {
                        0.0
                    } else {
                        num(p.get(6)).ok_or(format!("item {i}: no altitude"))?
                    };
                    let n = (lat - lat0).to_radians() * R_EARTH_M;
                    let e = (lon - lon0).to_radians() * R_EARTH_M * lat0.to_radians().cos();
                    let (n, e) = if cmd == 22 {
                        wps.last().map(|w| (w.n_m, w.e_m)).unwrap_or((0.0, 0.0))
                    } else {
                        (n, e)
                    };
                    let level = wps
                        .last()
                        .is_some_and(|w| (w.alt_m - alt).abs() < 0.5 && alt > 1.0);
                    wps.push(Waypoint {
                        n_m: n,
                        e_m: e,
                        alt_m: alt,
                        speed_m_s: if cmd == 16 { speed } else { 2.0 },
                        vo: level,
                    });
                }
                _ => {}
            }
        }
        let m = Mission {
            name: "qgc-plan".into(),
            vehicle: VehicleKind::Multicopter,
            waypoints: wps,
        };
        m.validate()?;
        Ok(m)
    }

    /// The simulated time the mission needs at its legs' speeds (climbs, cruise, landing,
    /// without acceleration), s.
    pub fn duration_s(&self) -> f64 {
        let mut prev = (0.0, 0.0, 0.0);
        let mut t = 0.0;
        for w in &self.waypoints {
            let d =
                ((w.n_m - prev.0).powi(2) + (w.e_m - prev.1).powi(2) + (w.alt_m - prev.2).powi(2))
                    .sqrt();
            t += d / w.speed_m_s;
            prev = (w.n_m, w.e_m, w.alt_m);
        }
        t
    }

    /// # Errors
    /// An empty mission, a speed outside [`MIN_SPEED_M_S`, `MAX_SPEED_M_S`], an altitude outside
    /// [0, `MAX_ALT_M`], a position beyond `MAX_DISTANCE_M`, a mission longer than
    /// `MAX_DURATION_S` of flight.
    pub fn validate(&self) -> Result<(), String> {
        if self.waypoints.is_empty() {
            return Err("no waypoints".into());
        }
        if self.waypoints.len() > MAX_WAYPOINTS {
            return Err(format!(
                "{} waypoints: at most {MAX_WAYPOINTS}",
                self.waypoints.len()
            ));
        }
        for (i, w) in self.waypoints.iter().enumerate() {
            if !(w.speed_m_s.is_finite() && (MIN_SPEED_M_S..=MAX_SPEED_M_S).contains(&w.speed_m_s))
            {
                return Err(format!(
                    "waypoint {i}: speed_m_s must be between {MIN_SPEED_M_S} and {MAX_SPEED_M_S} m/s, got {}",
                    w.speed_m_s
                ));
            }
            if !(w.alt_m.is_finite() && (0.0..=MAX_ALT_M).contains(&w.alt_m)) {
                return Err(format!(
                    "waypoint {i}: alt_m must be between 0 and {MAX_ALT_M} m, got {}",
                    w.alt_m
                ));
            }
            if !(w.n_m.is_finite()
                && w.e_m.is_finite()
                && w.n_m.abs() <= MAX_DISTANCE_M
                && w.e_m.abs() <= MAX_DISTANCE_M)
            {
                return Err(format!(
                    "waypoint {i}: n_m, e_m must be within ±{MAX_DISTANCE_M} m, got {}, {}",
                    w.n_m, w.e_m
                ));
            }
        }
        let t = self.duration_s();
        if t > MAX_DURATION_S {
            return Err(format!(
                "the mission needs {:.0} s of flight: at most {MAX_DURATION_S} s are simulated",
                t
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qgc_plan_import() {
        let plan = r#"{"fileType":"Plan","mission":{"cruiseSpeed":4,"plannedHomePosition":[30.0,-98.0,200],
          "items":[{"command":22,"params":[0,0,0,null,30.0,-98.0,50]},
                   {"command":16,"params":[0,0,0,null,30.0005,-98.0,50]},
                   {"command":178,"params":[1,6,-1,0,0,0,0]},
                   {"command":16,"params":[0,0,0,null,30.0005,-97.9995,50]},
                   {"command":21,"params":[0,0,0,null,30.0005,-97.9995,0]}]}}"#;
        let m = Mission::from_qgc_plan(plan).expect("plan");
        assert_eq!(m.waypoints.len(), 4);
        assert!(
            (m.waypoints[1].n_m - 55.6).abs() < 0.1,
            "{:?}",
            m.waypoints[1]
        );
        assert!(m.waypoints[1].vo && m.waypoints[2].vo && !m.waypoints[0].vo && !m.waypoints[3].vo);
        assert_eq!(m.waypoints[1].speed_m_s, 4.0);
        assert_eq!(m.waypoints[2].speed_m_s, 6.0);
        assert!(Mission::from_qgc_plan("{}").is_err());
    }

    #[test]
    fn toml_mission_and_errors() {
        let m: Mission = toml::from_str(
            "name = \"x\"\n[[waypoint]]\nn_m = 1.0\ne_m = 2.0\nalt_m = 10.0\nspeed_m_s = 3.0\nvo = true\n",
        )
        .expect("toml");
        assert!(m.validate().is_ok());
        let bad = Mission {
            name: "b".into(),
            vehicle: VehicleKind::Multicopter,
            waypoints: vec![Waypoint {
                speed_m_s: 0.0,
                ..m.waypoints[0]
            }],
        };
        assert!(bad.validate().is_err());
    }
}
