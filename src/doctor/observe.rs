//! Everything the doctor learns from the messages on a link or in a log, per sender, with the
//! autopilot picked as vouch's bridge picks it: the first HEARTBEAT whose `autopilot` is not
//! INVALID and whose type is not a ground station or an onboard controller (or the
//! `companion.autopilot_system_id`/`_component_id` configured).
//!
//! Messages are kept per (system, component) from the first one on, so a parameter or a stream
//! that arrived before the autopilot's first HEARTBEAT still counts once the autopilot is known.

use super::Vehicle;
use crate::mavlink::firmware::{Family, Version};
use crate::mavlink::COMPONENT_ID;
use mavlink::dialects::ardupilotmega::*;
use mavlink::Message;
use std::collections::{BTreeMap, BTreeSet};
use vouch_hal::mavio::MavHeader;

/// ODOMETRY covariances kept to state vouch's σ (a one-hour log at 50 Hz is 180 000).
const MAX_POSE_SAMPLES: usize = 1_000_000;

/// Fewer messages than this are not a stream (no rate).
pub const MIN_STREAM_COUNT: u64 = 3;
/// Messages all within this are not a stream (no rate), µs.
pub const MIN_STREAM_SPAN_US: u64 = 1_000_000;

/// Count and first/last arrival of one message type from one sender.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StreamStats {
    pub count: u64,
    pub first_us: u64,
    pub last_us: u64,
}

impl StreamStats {
    fn add(&mut self, t_us: u64) {
        if self.count == 0 {
            self.first_us = t_us;
        }
        self.count += 1;
        self.last_us = self.last_us.max(t_us);
    }

    /// Messages per second between the first and the last; 0 for what is not a stream (fewer
    /// than [`MIN_STREAM_COUNT`] messages, or all within [`MIN_STREAM_SPAN_US`]: two answers to
    /// one request are not a rate).
    pub fn rate_hz(&self) -> f64 {
        let span_us = self.last_us.saturating_sub(self.first_us);
        if self.count < MIN_STREAM_COUNT || span_us < MIN_STREAM_SPAN_US {
            0.0
        } else {
            (self.count - 1) as f64 / (span_us as f64 * 1e-6)
        }
    }

    /// Seconds between the first and the last.
    pub fn span_s(&self) -> f64 {
        self.last_us.saturating_sub(self.first_us) as f64 * 1e-6
    }
}

/// DISTANCE_SENSOR from one sender.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DistanceStats {
    /// Messages by MAV_SENSOR_ORIENTATION (25 = down).
    pub by_orientation: BTreeMap<u8, u64>,
    /// Smallest and largest current_distance, cm.
    pub min_cm: Option<u16>,
    pub max_cm: Option<u16>,
}

impl DistanceStats {
    pub fn count(&self) -> u64 {
        self.by_orientation.values().sum()
    }
    /// Messages facing down (MAV_SENSOR_ROTATION_PITCH_270 = 25), the only ones vouch uses.
    pub fn down(&self) -> u64 {
        self.by_orientation.get(&DOWN).copied().unwrap_or(0)
    }
}

/// MAV_SENSOR_ROTATION_PITCH_270: facing down.
pub const DOWN: u8 = 25;

/// The EKF origin as GPS_GLOBAL_ORIGIN states it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Origin {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
}

/// What one (system, component) said.
#[derive(Clone, Debug, Default)]
pub struct Sender {
    /// Its first HEARTBEAT: (MAV_AUTOPILOT, MAV_TYPE).
    pub heartbeat: Option<(MavAutopilot, MavType)>,
    pub streams: BTreeMap<&'static str, StreamStats>,
    /// PARAM_VALUE by name, the last value heard.
    pub params: BTreeMap<String, f32>,
    /// PARAM_VALUE.param_count, the last heard.
    pub param_count: Option<u16>,
    /// Indices of the PARAM_VALUEs heard (65535 = an answer to PARAM_SET, not counted).
    pub param_indices: BTreeSet<u16>,
    pub last_param_us: Option<u64>,
    /// AUTOPILOT_VERSION.flight_sw_version (0 = not reported, not kept).
    pub flight_sw_version: Option<u32>,
    /// A version announced in STATUSTEXT ("ArduSub V4.1.1 BETA5 (66c674c1)") and that text.
    pub statustext_version: Option<(Version, String)>,
    pub distance: DistanceStats,
    pub origin: Option<Origin>,
    pub home: bool,
}

impl Sender {
    /// Parameters heard of `param_count`, by index.
    pub fn params_complete(&self) -> bool {
        self.param_count
            .is_some_and(|n| n > 0 && self.param_indices.len() >= usize::from(n))
    }
}

/// vouch's own poses on the link (component 197), if any: what the autopilot was given.
#[derive(Clone, Debug, Default)]
pub struct VouchPoses {
    pub odometry: StreamStats,
    pub vision_position_estimate: StreamStats,
    /// Diagonal of the pose covariance per pose: var x, y, z, roll, pitch, yaw.
    pub diagonals: Vec<[f32; 6]>,
    /// ODOMETRY.quality per pose.
    pub quality: Vec<i8>,
    /// ODOMETRY with a frame ArduPilot drops (frame_id not LOCAL_FRD or child not BODY_FRD).
    pub wrong_frames: u64,
    /// The (system) vouch used.
    pub system: Option<u8>,
}

/// The autopilot the doctor found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Autopilot {
    pub system: u8,
    pub component: u8,
    pub family: Family,
    pub mav_type: MavType,
    pub vehicle: Vehicle,
}

/// Where the version came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VersionSource {
    AutopilotVersion,
    Statustext,
}

/// Everything heard, per sender.
#[derive(Clone, Debug, Default)]
pub struct Observations {
    pub senders: BTreeMap<(u8, u8), Sender>,
    /// The autopilot, once its HEARTBEAT was heard.
    autopilot: Option<(u8, u8)>,
    /// A configured autopilot (companion.autopilot_system_id / _component_id).
    configured: Option<(u8, u8)>,
    /// Messages fed, and the time of the first and the last, µs.
    pub messages: u64,
    pub first_us: Option<u64>,
    pub last_us: u64,
    pub vouch: VouchPoses,
    /// Messages whose system id does not fit a byte (MAVLink 2 never sends one; counted).
    pub bad_system_ids: u64,
}

impl Observations {
    /// Observations that take `(system, component)` as the autopilot (its HEARTBEAT still
    /// gives the family and type).
    pub fn with_autopilot(ids: Option<(u8, u8)>) -> Self {
        Self {
            configured: ids,
            ..Self::default()
        }
    }

    /// Feeds one message that arrived (or was logged) at `t_us`.
    pub fn add(&mut self, t_us: u64, h: &MavHeader, m: &MavMessage) {
        let Ok(system) = u8::try_from(h.system_id) else {
            self.bad_system_ids += 1;
            return;
        };
        let from = (system, h.component_id);
        self.messages += 1;
        self.first_us.get_or_insert(t_us);
        self.last_us = self.last_us.max(t_us);
        if h.component_id == COMPONENT_ID {
            self.vouch_pose(t_us, system, m);
        }
        let s = self.senders.entry(from).or_default();
        s.streams.entry(m.message_name()).or_default().add(t_us);
        match m {
            MavMessage::HEARTBEAT(hb) => {
                if s.heartbeat.is_none() {
                    s.heartbeat = Some((hb.autopilot, hb.mavtype));
                }
                let is_autopilot = hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
                    && !matches!(
                        hb.mavtype,
                        MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER
                    );
                let wanted = self.configured.is_none_or(|c| c == from);
                if self.autopilot.is_none() && is_autopilot && wanted {
                    self.autopilot = Some(from);
                }
            }
            MavMessage::PARAM_VALUE(p) => {
                if let Some(name) = param_name(&p.param_id) {
                    s.params.insert(name, p.param_value);
                    s.param_count = Some(p.param_count);
                    if p.param_index != u16::MAX {
                        s.param_indices.insert(p.param_index);
                    }
                    s.last_param_us = Some(t_us);
                }
            }
            MavMessage::AUTOPILOT_VERSION(v) if v.flight_sw_version != 0 => {
                s.flight_sw_version = Some(v.flight_sw_version);
            }
            MavMessage::STATUSTEXT(st) if s.statustext_version.is_none() => {
                let text = String::from_utf8_lossy(&st.text[..])
                    .trim_end_matches('\0')
                    .to_string();
                if let Some(v) = version_from_statustext(&text) {
                    s.statustext_version = Some((v, text));
                }
            }
            MavMessage::DISTANCE_SENSOR(d) => {
                let o = d.orientation as u8;
                *s.distance.by_orientation.entry(o).or_default() += 1;
                let c = d.current_distance;
                s.distance.min_cm = Some(s.distance.min_cm.map_or(c, |m| m.min(c)));
                s.distance.max_cm = Some(s.distance.max_cm.map_or(c, |m| m.max(c)));
            }
            MavMessage::GPS_GLOBAL_ORIGIN(g) => {
                s.origin = Some(Origin {
                    lat_deg: f64::from(g.latitude) * 1e-7,
                    lon_deg: f64::from(g.longitude) * 1e-7,
                    alt_m: f64::from(g.altitude) * 1e-3,
                });
            }
            MavMessage::HOME_POSITION(_) => s.home = true,
            _ => {}
        }
    }

    fn vouch_pose(&mut self, t_us: u64, system: u8, m: &MavMessage) {
        let v = &mut self.vouch;
        let cov = match m {
            MavMessage::ODOMETRY(o) => {
                v.odometry.add(t_us);
                if o.frame_id != MavFrame::MAV_FRAME_LOCAL_FRD
                    || o.child_frame_id != MavFrame::MAV_FRAME_BODY_FRD
                {
                    v.wrong_frames += 1;
                }
                if v.quality.len() < MAX_POSE_SAMPLES {
                    v.quality.push(o.quality);
                }
                o.pose_covariance
            }
            MavMessage::VISION_POSITION_ESTIMATE(p) => {
                v.vision_position_estimate.add(t_us);
                p.covariance
            }
            _ => return,
        };
        v.system.get_or_insert(system);
        if v.diagonals.len() < MAX_POSE_SAMPLES {
            use crate::tracker::pose::{PITCH, ROLL, XX, YAW, YY, ZZ};
            v.diagonals
                .push([XX, YY, ZZ, ROLL, PITCH, YAW].map(|i| cov[i]));
        }
    }

    /// The autopilot, once its HEARTBEAT was heard.
    pub fn autopilot(&self) -> Option<Autopilot> {
        let (system, component) = self.autopilot?;
        let (ap, mav_type) = self.senders.get(&(system, component))?.heartbeat?;
        Some(Autopilot {
            system,
            component,
            family: Family::of_heartbeat(ap as u8),
            mav_type,
            vehicle: Vehicle::of(mav_type),
        })
    }

    /// What the autopilot said (empty before its HEARTBEAT).
    pub fn autopilot_sender(&self) -> Option<&Sender> {
        self.senders.get(&self.autopilot?)
    }

    /// The autopilot's firmware version: AUTOPILOT_VERSION, else a version STATUSTEXT.
    pub fn version(&self) -> Option<(Version, VersionSource)> {
        let s = self.autopilot_sender()?;
        if let Some(v) = s.flight_sw_version.and_then(Version::from_flight_sw) {
            return Some((v, VersionSource::AutopilotVersion));
        }
        s.statustext_version
            .as_ref()
            .map(|(v, _)| (*v, VersionSource::Statustext))
    }

    /// The autopilot's parameter `name`.
    pub fn param(&self, name: &str) -> Option<f32> {
        self.autopilot_sender()?.params.get(name).copied()
    }

    /// The autopilot's stream `name` (a message name: `ATTITUDE`).
    pub fn stream(&self, name: &str) -> Option<StreamStats> {
        self.autopilot_sender()?.streams.get(name).copied()
    }

    /// Every other sender that sent a HEARTBEAT: ((system, component), autopilot, type).
    pub fn others(&self) -> Vec<((u8, u8), MavAutopilot, MavType)> {
        self.senders
            .iter()
            .filter(|(k, _)| Some(**k) != self.autopilot)
            .filter_map(|(k, s)| s.heartbeat.map(|(a, t)| (*k, a, t)))
            .collect()
    }

    /// Senders (other than the autopilot) of message `name`, with their stream.
    pub fn senders_of(&self, name: &str) -> Vec<((u8, u8), StreamStats)> {
        self.senders
            .iter()
            .filter(|(k, _)| Some(**k) != self.autopilot)
            .filter_map(|(k, s)| s.streams.get(name).map(|st| (*k, *st)))
            .collect()
    }

    /// Seconds between the first and the last message.
    pub fn duration_s(&self) -> f64 {
        self.last_us.saturating_sub(self.first_us.unwrap_or(0)) as f64 * 1e-6
    }

    /// Seconds the autopilot has been heard (first to last of its messages).
    pub fn autopilot_heard_s(&self) -> f64 {
        let Some(s) = self.autopilot_sender() else {
            return 0.0;
        };
        let first = s.streams.values().map(|x| x.first_us).min().unwrap_or(0);
        let last = s.streams.values().map(|x| x.last_us).max().unwrap_or(0);
        last.saturating_sub(first) as f64 * 1e-6
    }
}

/// A 16-byte NUL-padded parameter name as text; `None` for an empty or non-ASCII name.
pub fn param_name(id: &[u8; 16]) -> Option<String> {
    let end = id.iter().position(|b| *b == 0).unwrap_or(id.len());
    let name = &id[..end];
    (!name.is_empty() && name.iter().all(|b| b.is_ascii_graphic()))
        .then(|| String::from_utf8_lossy(name).into_owned())
}

/// The version in a firmware banner STATUSTEXT: "ArduSub V4.1.1 BETA5 (66c674c1)" →
/// 4.1.1-beta, "ArduCopter V4.6.2 (…)" → 4.6.2 official, "PX4 v1.15.0-rc1" → 1.15.0-rc. The
/// word after the number (or its suffix) gives FIRMWARE_VERSION_TYPE: dev, alpha, beta, rc,
/// none = official.
pub fn version_from_statustext(text: &str) -> Option<Version> {
    let banner = ["Ardu", "Rover", "Antenna", "Blimp", "PX4"];
    if !banner.iter().any(|b| text.starts_with(b)) {
        return None;
    }
    let mut words = text.split_whitespace();
    let num = words.find_map(|w| {
        let w = w.strip_prefix(['V', 'v'])?;
        w.starts_with(|c: char| c.is_ascii_digit()).then_some(w)
    })?;
    let (num, suffix) = match num.split_once('-') {
        Some((n, s)) => (n, Some(s.to_string())),
        None => (num, words.next().map(str::to_string)),
    };
    let parts: Vec<u8> = num
        .split('.')
        .map(str::parse)
        .collect::<Result<_, _>>()
        .ok()?;
    let [major, minor, patch] = parts[..] else {
        return None;
    };
    let s = suffix.unwrap_or_default().to_ascii_lowercase();
    let kind = if s.starts_with("dev") {
        0
    } else if s.starts_with("alpha") {
        64
    } else if s.starts_with("beta") {
        128
    } else if s.starts_with("rc") {
        192
    } else {
        255
    };
    Some(Version {
        major,
        minor,
        patch,
        kind,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdr(sys: u32, comp: u8) -> MavHeader {
        MavHeader {
            system_id: sys,
            component_id: comp,
            sequence: 0,
        }
    }

    fn hb(autopilot: MavAutopilot, t: MavType) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            autopilot,
            mavtype: t,
            ..Default::default()
        })
    }

    #[test]
    fn banners_give_the_version() {
        let v = version_from_statustext("ArduSub V4.1.1 BETA5 (66c674c1)").expect("sub");
        // the real log's AUTOPILOT_VERSION says the same: 67174784 = 4.1.1 beta
        assert_eq!(Some(v), Version::from_flight_sw(67_174_784));
        let v = version_from_statustext("ArduCopter V4.6.2 (a1b2c3d4)").expect("copter");
        assert_eq!(v.to_string(), "4.6.2");
        let v = version_from_statustext("PX4 v1.15.0-rc1").expect("px4");
        assert_eq!(v.to_string(), "1.15.0-rc");
        assert!(version_from_statustext("IMU0: fast sampling enabled 8.0kHz").is_none());
        assert!(version_from_statustext("ArduSub V4.x").is_none());
        assert!(version_from_statustext("Frame: VECTORED_6DOF").is_none());
    }

    #[test]
    fn the_autopilot_is_the_first_autopilot_heartbeat_and_keeps_earlier_messages() {
        let mut o = Observations::default();
        let mut id = [0u8; 16];
        id[..9].copy_from_slice(b"VISO_TYPE");
        // a parameter before any HEARTBEAT, then a GCS, a camera (INVALID), the autopilot
        o.add(
            1,
            &hdr(1, 1),
            &MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_id: id.into(),
                param_value: 1.0,
                param_count: 2,
                param_index: 0,
                ..Default::default()
            }),
        );
        o.add(
            2,
            &hdr(255, 190),
            &hb(MavAutopilot::MAV_AUTOPILOT_INVALID, MavType::MAV_TYPE_GCS),
        );
        o.add(
            3,
            &hdr(1, 100),
            &hb(
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                MavType::MAV_TYPE_CAMERA,
            ),
        );
        // a GCS that claims to be an autopilot type is still a GCS
        o.add(
            4,
            &hdr(250, 1),
            &hb(MavAutopilot::MAV_AUTOPILOT_PX4, MavType::MAV_TYPE_GCS),
        );
        assert!(o.autopilot().is_none());
        o.add(
            5,
            &hdr(1, 1),
            &hb(
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                MavType::MAV_TYPE_SUBMARINE,
            ),
        );
        let ap = o.autopilot().expect("autopilot");
        assert_eq!((ap.system, ap.component), (1, 1));
        assert_eq!(ap.family, Family::ArduPilot);
        assert_eq!(ap.vehicle, Vehicle::Submarine);
        assert_eq!(o.param("VISO_TYPE"), Some(1.0));
        assert!(!o.autopilot_sender().expect("sender").params_complete());
        assert_eq!(o.others().len(), 3);
        // a configured autopilot wins over the first one heard
        let mut c = Observations::with_autopilot(Some((2, 1)));
        c.add(
            1,
            &hdr(1, 1),
            &hb(MavAutopilot::MAV_AUTOPILOT_PX4, MavType::MAV_TYPE_QUADROTOR),
        );
        assert!(c.autopilot().is_none());
        c.add(
            2,
            &hdr(2, 1),
            &hb(MavAutopilot::MAV_AUTOPILOT_PX4, MavType::MAV_TYPE_QUADROTOR),
        );
        assert_eq!(c.autopilot().map(|a| a.system), Some(2));
    }

    #[test]
    fn rates_distance_and_vouch_poses() {
        let mut o = Observations::default();
        for k in 0..51u64 {
            o.add(
                k * 20_000,
                &hdr(1, 1),
                &MavMessage::ATTITUDE(ATTITUDE_DATA::default()),
            );
        }
        let down = MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270;
        let fwd = MavSensorOrientation::MAV_SENSOR_ROTATION_NONE;
        for (k, orientation) in [(0u64, down), (1, down), (2, fwd)] {
            o.add(
                k * 100_000,
                &hdr(1, 1),
                &MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                    current_distance: 100 + k as u16,
                    orientation,
                    ..Default::default()
                }),
            );
        }
        let mut cov = [0.0f32; 21];
        cov[0] = 0.04;
        o.add(
            7,
            &hdr(1, COMPONENT_ID),
            &MavMessage::ODOMETRY(ODOMETRY_DATA {
                pose_covariance: cov,
                quality: 42,
                ..Default::default()
            }),
        );
        o.add(
            8,
            &hdr(1, 1),
            &hb(
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                MavType::MAV_TYPE_QUADROTOR,
            ),
        );
        let att = o.stream("ATTITUDE").expect("attitude");
        assert_eq!(att.count, 51);
        assert!((att.rate_hz() - 50.0).abs() < 1e-9, "{}", att.rate_hz());
        let d = &o.autopilot_sender().expect("ap").distance;
        assert_eq!((d.count(), d.down()), (3, 2));
        assert_eq!((d.min_cm, d.max_cm), (Some(100), Some(102)));
        assert_eq!(o.vouch.odometry.count, 1);
        assert_eq!(o.vouch.diagonals[0][0], 0.04);
        assert_eq!(o.vouch.quality, vec![42]);
        // ODOMETRY_DATA's default frames are not LOCAL_FRD / BODY_FRD
        assert_eq!(o.vouch.wrong_frames, 1);
        // a single message has no rate
        assert_eq!(o.stream("HEARTBEAT").map(|s| s.rate_hz()), Some(0.0));
    }

    #[test]
    fn odd_names_and_system_ids_do_not_panic() {
        assert_eq!(param_name(&[0u8; 16]), None);
        assert_eq!(param_name(&[b'A'; 16]).as_deref(), Some("AAAAAAAAAAAAAAAA"));
        let mut bad = [0u8; 16];
        bad[0] = 0xFF;
        assert_eq!(param_name(&bad), None);
        let mut o = Observations::default();
        o.add(
            0,
            &hdr(70_000, 1),
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        assert_eq!((o.messages, o.bad_system_ids), (0, 1));
    }
}
