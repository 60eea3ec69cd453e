//! Reading a flight log back (`vouch replay --mcap`): the configuration, the frames with the
//! sensors aligned to them and their images, the chain events, and the poses the run sent.

use super::{
    Event, FlightLogError, TOPIC_ATTITUDE, TOPIC_CAMERA, TOPIC_CONFIG, TOPIC_EVENT, TOPIC_POSE,
};
use crate::core::Attitude;
use crate::tracker::sensors::{SensorSource, Unavailable};
use base64::Engine;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// The largest flight log read, bytes (it is read into memory).
pub const MAX_LOG_BYTES: u64 = 8 << 30;

/// The sensor values a frame's step read, as recorded.
#[derive(Clone, Copy, Debug)]
pub struct RecordedSensors {
    pub attitude: Result<Attitude, Unavailable>,
    pub height_m: Result<f64, Unavailable>,
    pub velocity_ne_m_s: Option<[f64; 2]>,
    /// What holding or interpolating a value added to the attitude's and height's variances (0
    /// in a log written before it was recorded).
    pub held_var: [f64; 4],
}

impl SensorSource for RecordedSensors {
    fn attitude_at(&self, _t_us: u64) -> Result<Attitude, Unavailable> {
        self.attitude
    }
    fn height_at(&self, _t_us: u64) -> Result<f64, Unavailable> {
        self.height_m
    }
    fn velocity_at(&self, _t_us: u64) -> Option<[f64; 2]> {
        self.velocity_ne_m_s
    }
    fn held_var_at(&self, _t_us: u64) -> [f64; 4] {
        self.held_var
    }
}

/// One recorded frame.
#[derive(Clone, Debug)]
pub struct RecordedFrame {
    pub now_us: u64,
    pub seq: u64,
    pub capture_time_us: u64,
    pub sensors: RecordedSensors,
    /// The encoded image (PNG or JPEG), when it was recorded.
    pub image: Option<Vec<u8>>,
    /// The pose the run sent for this frame, when it sent one.
    pub pose: Option<RecordedPose>,
}

/// A pose the run sent.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecordedPose {
    pub seq: u64,
    pub position_ned_m: [f64; 3],
    /// Variances of north and east, m².
    pub var_ne_m2: [f64; 2],
}

/// What replay needs, in the file's order.
#[derive(Clone, Debug)]
pub enum Item {
    Event(u64, Event),
    Frame(RecordedFrame),
}

/// A flight log as read.
#[derive(Debug, Default)]
pub struct Recording {
    pub config_toml: Option<String>,
    pub items: Vec<Item>,
    /// Poses sent (each is also its frame's [`RecordedFrame::pose`]).
    pub poses: u64,
    /// Poses whose frame is not in the log (cut before it, or a corrupt frame record): counted,
    /// not compared.
    pub poses_without_frame: u64,
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages of vouch's topics that did not parse (skipped, counted).
    pub bad_messages: u64,
    /// Why reading stopped before the end (a file cut by a power loss, a corrupt record): what
    /// came before is kept.
    pub truncated: Option<String>,
}

fn f64_at(v: &Value, k: &str) -> Option<f64> {
    v.get(k).and_then(Value::as_f64).filter(|x| x.is_finite())
}

fn unavailable(v: &Value, k: &str) -> Unavailable {
    match v.get(k).and_then(Value::as_str) {
        Some("stale") => Unavailable::Stale,
        _ => Unavailable::NoData,
    }
}

fn frame_of(v: &Value) -> Option<RecordedFrame> {
    let attitude = match v.get("attitude").filter(|a| !a.is_null()) {
        Some(a) => Ok(Attitude {
            roll_rad: f64_at(a, "roll_rad")?,
            pitch_rad: f64_at(a, "pitch_rad")?,
            yaw_rad: f64_at(a, "yaw_rad")?,
        }),
        None => Err(unavailable(v, "attitude_unavailable")),
    };
    let height_m = match f64_at(v, "height_m") {
        Some(h) => Ok(h),
        None => Err(unavailable(v, "height_unavailable")),
    };
    let velocity_ne_m_s = v
        .get("velocity_ne_m_s")
        .and_then(Value::as_array)
        .and_then(|a| Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?]));
    let mut held_var = [0.0; 4];
    if let Some(a) = v.get("held_var").filter(|a| !a.is_null()) {
        // present, it must be four variances: otherwise the record is corrupt (counted)
        let a = a.as_array().filter(|a| a.len() == held_var.len())?;
        for (h, x) in held_var.iter_mut().zip(a) {
            *h = x.as_f64().filter(|x| x.is_finite() && *x >= 0.0)?;
        }
    }
    Some(RecordedFrame {
        now_us: v.get("now_us")?.as_u64()?,
        seq: v.get("seq")?.as_u64()?,
        capture_time_us: v.get("capture_time_us")?.as_u64()?,
        sensors: RecordedSensors {
            attitude,
            height_m,
            velocity_ne_m_s,
            held_var,
        },
        image: None,
        pose: None,
    })
}

fn event_of(v: &Value) -> Option<(u64, Event)> {
    let t = v.get("t_us")?.as_u64()?;
    let e = match v.get("kind")?.as_str()? {
        "restart" => {
            let s = v.get("start_ne_m")?.as_array()?;
            Event::Restart {
                start_ne_m: [s.first()?.as_f64()?, s.get(1)?.as_f64()?],
            }
        }
        "interrupt" => Event::Interrupt,
        "camera_timeout" => Event::CameraTimeout,
        _ => return None,
    };
    Some((t, e))
}

fn pose_of(v: &Value) -> Option<RecordedPose> {
    let p = v.get("pose")?.get("position")?;
    let c = v.get("covariance")?.as_array()?;
    Some(RecordedPose {
        seq: v.get("seq")?.as_u64()?,
        position_ned_m: [f64_at(p, "x")?, f64_at(p, "y")?, f64_at(p, "z")?],
        var_ne_m2: [c.first()?.as_f64()?, c.get(7)?.as_f64()?],
    })
}

/// Reads a flight log written by vouch.
///
/// A file that ends early or has a corrupt record is read up to there ([`Recording::truncated`]
/// says why it stopped).
///
/// # Errors
/// Missing or oversized file, not an MCAP file.
pub fn read(path: &Path) -> Result<Recording, FlightLogError> {
    let bad = |msg: String| FlightLogError::File {
        path: path.to_path_buf(),
        msg,
    };
    let len = std::fs::metadata(path)
        .map_err(|e| bad(format!("cannot read: {e}")))?
        .len();
    if len > MAX_LOG_BYTES {
        return Err(bad(format!(
            "{len} bytes: the replay reads at most {MAX_LOG_BYTES}"
        )));
    }
    let buf = std::fs::read(path).map_err(|e| bad(format!("cannot read: {e}")))?;
    if !buf.starts_with(b"\x89MCAP0\r\n") {
        return Err(bad("not an MCAP file (no MCAP magic at the start)".into()));
    }
    let stream = mcap::MessageStream::new(&buf).map_err(|e| bad(e.to_string()))?;
    let mut rec = Recording::default();
    // frames by sequence number, for their images and poses (which follow them; a sequence
    // number seen again, after the camera was reopened, is the newer frame's)
    let mut frame_index: BTreeMap<u64, usize> = BTreeMap::new();
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                rec.truncated = Some(e.to_string());
                break;
            }
        };
        let topic = m.channel.topic.as_str();
        *rec.messages.entry(topic.to_string()).or_default() += 1;
        if !topic.starts_with("/vouch/") {
            continue;
        }
        let Ok(v) = serde_json::from_slice::<Value>(&m.data) else {
            rec.bad_messages += 1;
            continue;
        };
        let ok = match topic {
            TOPIC_CONFIG => v
                .get("toml")
                .and_then(Value::as_str)
                .map(|s| rec.config_toml = Some(s.to_string()))
                .is_some(),
            TOPIC_ATTITUDE => frame_of(&v)
                .map(|f| {
                    frame_index.insert(f.seq, rec.items.len());
                    rec.items.push(Item::Frame(f));
                })
                .is_some(),
            TOPIC_CAMERA => {
                let seq = v.get("seq").and_then(Value::as_u64);
                let data = v
                    .get("data")
                    .and_then(Value::as_str)
                    .and_then(|d| base64::engine::general_purpose::STANDARD.decode(d).ok());
                match (seq.and_then(|s| frame_index.get(&s)), data) {
                    (Some(&i), Some(d)) => {
                        if let Some(Item::Frame(f)) = rec.items.get_mut(i) {
                            f.image = Some(d);
                        }
                        true
                    }
                    _ => false,
                }
            }
            TOPIC_EVENT => event_of(&v)
                .map(|(t, e)| rec.items.push(Item::Event(t, e)))
                .is_some(),
            TOPIC_POSE => pose_of(&v)
                .map(|p| {
                    rec.poses += 1;
                    match frame_index.get(&p.seq).and_then(|&i| rec.items.get_mut(i)) {
                        Some(Item::Frame(f)) => f.pose = Some(p),
                        _ => rec.poses_without_frame += 1,
                    }
                })
                .is_some(),
            _ => true,
        };
        if !ok {
            rec.bad_messages += 1;
        }
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A recorded frame's held variances are four finite non-negative numbers or the record is
    /// corrupt; a log written before they were recorded reads as 0.
    #[test]
    fn a_frame_record_s_held_variances_are_read_or_the_record_refused() {
        let rec = |held: Value| {
            let mut v = serde_json::json!({
                "now_us": 2_000_000u64, "seq": 3u64, "capture_time_us": 1_990_000u64,
                "attitude": {"roll_rad": 0.1, "pitch_rad": 0.0, "yaw_rad": 1.0},
                "height_m": 40.0,
            });
            if !held.is_null() {
                v["held_var"] = held;
            }
            frame_of(&v)
        };
        let old = rec(Value::Null).expect("a record without held_var");
        assert_eq!(old.sensors.held_var, [0.0; 4]);
        let f = rec(serde_json::json!([1e-4, 0.0, 2e-4, 0.25])).expect("four variances");
        assert_eq!(f.sensors.held_var, [1e-4, 0.0, 2e-4, 0.25]);
        assert_eq!(
            SensorSource::held_var_at(&f.sensors, 0),
            [1e-4, 0.0, 2e-4, 0.25]
        );
        for bad in [
            serde_json::json!([1e-4, 0.0, 2e-4]),
            serde_json::json!([1e-4, 0.0, -2e-4, 0.25]),
            serde_json::json!([1e-4, "x", 2e-4, 0.25]),
            serde_json::json!("0.1"),
        ] {
            assert!(rec(bad.clone()).is_none(), "{bad} read as variances");
        }
    }
}
