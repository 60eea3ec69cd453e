//! The flight log: an MCAP file (`--record FILE.mcap` of `vouch run`, `vouch sim`, `vouch replay`)
//! that Foxglove, Rerun or the `mcap` tools open as is, and that `vouch replay --mcap` re-runs the
//! estimator on.
//!
//! Every message is JSON with a JSON Schema (MCAP's `json` / `jsonschema` encodings). The
//! channels:
//!
//! | topic | schema | what |
//! |---|---|---|
//! | `/vouch/pose` | `foxglove.PoseInFrame` + `covariance` | every pose sent to the autopilot, with its 6×6 covariance |
//! | `/vouch/step` | `vouch.Step` | every frame: status, inliers, the estimate and its 2×2 covariance |
//! | `/vouch/attitude` | `vouch.AlignedSensors` | the attitude, height and velocity aligned to each frame (what the step used) |
//! | `/vouch/camera` | `foxglove.CompressedImage` | frames (PNG: lossless; or JPEG), every `image_every`-th |
//! | `/vouch/health` | `vouch.Health` | the estimator's health flags and counters |
//! | `/vouch/mavlink/out` | `vouch.MavlinkFrame` | every MAVLink frame vouch sent (name, id, raw bytes) |
//! | `/vouch/log` | `foxglove.Log` | warnings and state changes |
//! | `/vouch/event` | `vouch.Event` | chain restarts, interruptions, camera stalls (replay needs them) |
//! | `/vouch/config` | `vouch.Config` | the configuration the run used (TOML), once |
//!
//! Recording happens on its own thread: the caller's side only copies (a frame is cloned when it
//! is to be recorded). With `blocking = false` (`vouch run`) a writer that falls behind first
//! sheds images (the frame's records are still written, counted as `images_shed`), and a full
//! queue drops the message and counts it, so a slow disk never stalls the estimator; the
//! simulator blocks instead, so its recording is complete.

pub mod read;

use crate::core::Attitude;
use crate::tracker::sensors::{SensorSource, Unavailable};
use crate::tracker::{FrameReport, Transition};
use base64::Engine;
use mcap::records::MessageHeader;
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use vouch_hal::payload::{flags, Health, PoseSample};

pub const TOPIC_POSE: &str = "/vouch/pose";
pub const TOPIC_STEP: &str = "/vouch/step";
pub const TOPIC_ATTITUDE: &str = "/vouch/attitude";
pub const TOPIC_CAMERA: &str = "/vouch/camera";
pub const TOPIC_HEALTH: &str = "/vouch/health";
pub const TOPIC_MAVLINK_OUT: &str = "/vouch/mavlink/out";
pub const TOPIC_LOG: &str = "/vouch/log";
pub const TOPIC_EVENT: &str = "/vouch/event";
pub const TOPIC_CONFIG: &str = "/vouch/config";

/// The frame id of poses: the estimator's local north/east/down frame at the VO origin.
pub const FRAME_NED: &str = "vouch_ned";

/// Messages queued between the caller and the writer thread.
const QUEUE: usize = 256;

/// Flight log problems.
#[derive(Debug, thiserror::Error)]
pub enum FlightLogError {
    #[error("flight log {path}: {msg}")]
    File { path: PathBuf, msg: String },
    #[error("flight log: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("flight log: OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("flight log: {0}")]
    Io(#[from] std::io::Error),
    #[error("flight log: the writer thread stopped: {0}")]
    Writer(String),
}

/// How frames are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageFormat {
    /// Lossless: `vouch replay --mcap` reproduces the run's poses exactly.
    Png,
    /// Smaller (quality 90); a replay is then close to the run, not identical.
    Jpeg,
}

impl ImageFormat {
    fn ext(self) -> &'static str {
        match self {
            ImageFormat::Png => ".png",
            ImageFormat::Jpeg => ".jpg",
        }
    }
    fn name(self) -> &'static str {
        match self {
            ImageFormat::Png => "png",
            ImageFormat::Jpeg => "jpeg",
        }
    }
}

/// What is recorded.
#[derive(Clone, Copy, Debug)]
pub struct RecordOptions {
    /// Record every n-th frame's image (1 = all; 0 = none). The per-frame records (step,
    /// sensors) are always written.
    pub image_every: u32,
    pub image_format: ImageFormat,
    /// Block the caller when the queue is full (offline runs) instead of dropping (live runs).
    pub blocking: bool,
}

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            image_every: 1,
            image_format: ImageFormat::Png,
            blocking: false,
        }
    }
}

/// A chain event the replay needs to reproduce the run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    /// A new VO segment starting at this north/east position, m.
    Restart { start_ne_m: [f64; 2] },
    /// The input had a gap: the next frame starts a new chain.
    Interrupt,
    /// No frame within the camera timeout.
    CameraTimeout,
}

/// Severity of a log line (foxglove.Log levels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Info = 2,
    Warning = 3,
    Error = 4,
}

/// The operator's line for a change of the estimator's state at frame `seq`.
pub fn transition_text(t: &Transition, seq: u64) -> (Level, String) {
    match t {
        Transition::SensorStale(s) => (
            Level::Warning,
            format!("{} stale at frame {seq}: no pose", s.as_str()),
        ),
        Transition::TrackingLost(why) => (Level::Warning, format!("no estimate: {}", why.as_str())),
        Transition::Tracking => (Level::Info, "tracking again".into()),
    }
}

struct FrameRec {
    now_us: u64,
    seq: u64,
    capture_time_us: u64,
    attitude: Result<Attitude, Unavailable>,
    height_m: Result<f64, Unavailable>,
    velocity_ne_m_s: Option<[f64; 2]>,
    held_var: [f64; 4],
    status: &'static str,
    inliers: usize,
    pos_ne_m: [f64; 2],
    cov_ne_m2: [f64; 3],
    reset_counter: u32,
    pose: Option<PoseSample>,
    image: Option<Mat>,
}

enum Rec {
    Config(String),
    Frame(Box<FrameRec>),
    Health(Health),
    Mavlink {
        t_us: u64,
        bytes: Vec<u8>,
    },
    Log {
        t_us: u64,
        level: Level,
        msg: String,
    },
    Event {
        t_us: u64,
        event: Event,
    },
}

/// What a finished recording holds.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LogSummary {
    pub path: PathBuf,
    /// Messages written per topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages dropped because the writer could not keep up (live runs only).
    pub dropped: u64,
    /// Frames recorded without their image because the writer was behind (live runs only: a
    /// slow disk or image encoder sheds images first, so the per-frame records stay complete).
    pub images_shed: u64,
    /// Frames whose image could not be encoded (recorded without image).
    pub image_errors: u64,
    pub bytes: u64,
}

/// The caller's handle: cheap to clone, one per thread that records.
#[derive(Clone)]
pub struct Recorder {
    tx: SyncSender<Rec>,
    blocking: bool,
    image_every: u32,
    counts: Arc<Counts>,
}

/// What the callers and the writer thread count together.
#[derive(Default)]
struct Counts {
    dropped: AtomicU64,
    images_shed: AtomicU64,
    /// Messages queued and not yet written.
    pending: std::sync::atomic::AtomicUsize,
}

impl Recorder {
    fn send(&self, r: Rec) {
        let sent = if self.blocking {
            self.tx.send(r).is_ok()
        } else {
            match self.tx.try_send(r) {
                Ok(()) => true,
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => false,
            }
        };
        if sent {
            self.counts.pending.fetch_add(1, Ordering::Relaxed);
        } else {
            self.counts.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// One frame and what the step made of it. `sensors` is the source the step read (it is
    /// asked again for the same time, which gives the same answers).
    pub fn frame(
        &self,
        now_us: u64,
        seq: u64,
        capture_time_us: u64,
        img: &Mat,
        sensors: &dyn SensorSource,
        rep: &FrameReport,
    ) {
        let t = capture_time_us;
        let mut want = self.image_every > 0 && seq.is_multiple_of(u64::from(self.image_every));
        if want && !self.blocking && self.counts.pending.load(Ordering::Relaxed) > QUEUE / 2 {
            // the writer is behind: keep the records, shed the image
            self.counts.images_shed.fetch_add(1, Ordering::Relaxed);
            want = false;
        }
        let image = want.then(|| img.try_clone().ok()).flatten();
        self.send(Rec::Frame(Box::new(FrameRec {
            now_us,
            seq,
            capture_time_us,
            attitude: sensors.attitude_at(t),
            height_m: sensors.height_at(t),
            velocity_ne_m_s: sensors.velocity_at(t),
            held_var: sensors.held_var_at(t),
            status: rep.status.label(),
            inliers: rep.inliers,
            pos_ne_m: [rep.pos_ne_m.x, rep.pos_ne_m.y],
            cov_ne_m2: rep.cov.triple(),
            reset_counter: rep.reset_counter,
            pose: rep.pose,
            image,
        })));
    }

    pub fn health(&self, h: &Health) {
        self.send(Rec::Health(*h));
    }

    /// Bytes vouch wrote to the autopilot link at `t_us` (whole MAVLink frames).
    pub fn mavlink_out(&self, t_us: u64, bytes: &[u8]) {
        if !bytes.is_empty() {
            self.send(Rec::Mavlink {
                t_us,
                bytes: bytes.to_vec(),
            });
        }
    }

    pub fn log(&self, t_us: u64, level: Level, msg: impl Into<String>) {
        self.send(Rec::Log {
            t_us,
            level,
            msg: msg.into(),
        });
    }

    pub fn event(&self, t_us: u64, event: Event) {
        self.send(Rec::Event { t_us, event });
    }
}

/// An open recording: [`FlightLog::recorder`] hands out handles, [`FlightLog::finish`] closes the
/// file (the summary and index MCAP readers seek to).
pub struct FlightLog {
    rec: Option<Recorder>,
    join: Option<JoinHandle<Result<LogSummary, FlightLogError>>>,
}

impl FlightLog {
    /// Creates `path` and starts the writer thread; `config_toml` is recorded first.
    ///
    /// # Errors
    /// The file cannot be created.
    pub fn create(
        path: &Path,
        opts: RecordOptions,
        config_toml: &str,
    ) -> Result<Self, FlightLogError> {
        let file = std::fs::File::create(path).map_err(|e| FlightLogError::File {
            path: path.to_path_buf(),
            msg: format!("cannot create: {e}"),
        })?;
        let mut w = McapOut::new(BufWriter::new(file), opts.image_format)?;
        let (tx, rx) = sync_channel(QUEUE);
        let counts = Arc::new(Counts::default());
        let rec = Recorder {
            tx,
            blocking: opts.blocking,
            image_every: opts.image_every,
            counts: counts.clone(),
        };
        rec.send(Rec::Config(config_toml.to_string()));
        let p = path.to_path_buf();
        let join = std::thread::Builder::new()
            .name("vouch-record".into())
            .spawn(move || {
                let r = w.drain(&rx, &counts.pending);
                let fin = w.finish();
                let mut sum = r.and(fin)?;
                sum.path = p.clone();
                sum.dropped = counts.dropped.load(Ordering::Relaxed);
                sum.images_shed = counts.images_shed.load(Ordering::Relaxed);
                sum.bytes = std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
                Ok(sum)
            })
            .map_err(FlightLogError::Io)?;
        Ok(Self {
            rec: Some(rec),
            join: Some(join),
        })
    }

    /// A handle for one more recording thread.
    pub fn recorder(&self) -> Option<Recorder> {
        self.rec.clone()
    }

    /// The log's own handle, for the thread that owns it (released by [`Self::finish`]).
    pub fn handle(&self) -> Option<&Recorder> {
        self.rec.as_ref()
    }

    /// Waits for everything queued to be written and closes the file. Handles still held by
    /// other threads must be dropped first (this waits for them).
    ///
    /// # Errors
    /// A write failed.
    pub fn finish(mut self) -> Result<LogSummary, FlightLogError> {
        self.rec = None;
        match self.join.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(FlightLogError::Writer("panicked".into())),
            None => Err(FlightLogError::Writer("already finished".into())),
        }
    }
}

struct McapOut<W: Write + Seek> {
    w: mcap::Writer<W>,
    channels: BTreeMap<&'static str, (u16, u32)>,
    format: ImageFormat,
    sum: LogSummary,
}

fn ts(t_us: u64) -> Value {
    json!({ "sec": t_us / 1_000_000, "nsec": (t_us % 1_000_000) * 1000 })
}

fn unavailable(u: Unavailable) -> &'static str {
    match u {
        Unavailable::NoData => "no_data",
        Unavailable::Stale => "stale",
    }
}

/// A role's health as JSON (the flight log's `/vouch/health`, the live view's roles table).
pub fn health_json(h: &Health) -> Value {
    json!({
        "timestamp": ts(h.time_us), "role": vouch_hal::payload::role_name(h.role),
        "flags": h.flags, "status": flags::describe(h.flags), "frames": h.frames,
        "poses": h.poses, "no_estimate": h.no_estimate, "stale_attitude": h.stale_attitude,
        "stale_altitude": h.stale_altitude, "camera_timeouts": h.camera_timeouts,
        "bad_input": h.bad_input, "link_reconnects": h.link_reconnects, "dropped": h.dropped,
        "reset_counter": h.reset_counter, "reason": h.reason,
    })
}

/// The full 6×6 matrix (row-major) of MAVLink's 21-element upper triangle.
pub fn full_covariance(c21: &[f32; 21]) -> [f64; 36] {
    let mut m = [0.0; 36];
    let mut k = 0;
    for r in 0..6 {
        for c in r..6 {
            let v = f64::from(c21[k]);
            m[6 * r + c] = v;
            m[6 * c + r] = v;
            k += 1;
        }
    }
    m
}

impl<W: Write + Seek> McapOut<W> {
    fn new(out: W, format: ImageFormat) -> Result<Self, FlightLogError> {
        let opts = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(format!("vouch {}", env!("CARGO_PKG_VERSION")));
        let mut w = opts.create(out)?;
        let mut meta = BTreeMap::new();
        meta.insert(
            "vouch_version".to_string(),
            env!("CARGO_PKG_VERSION").into(),
        );
        meta.insert("frame_id".to_string(), FRAME_NED.into());
        w.write_metadata(&mcap::records::Metadata {
            name: "vouch".into(),
            metadata: meta,
        })?;
        let mut me = Self {
            w,
            channels: BTreeMap::new(),
            format,
            sum: LogSummary::default(),
        };
        for (topic, name, schema) in schemas::ALL {
            let sid = me.w.add_schema(name, "jsonschema", schema.as_bytes())?;
            let cid = me.w.add_channel(sid, topic, "json", &BTreeMap::new())?;
            me.channels.insert(topic, (cid, 0));
        }
        Ok(me)
    }

    fn put(&mut self, topic: &'static str, t_us: u64, v: &Value) -> Result<(), FlightLogError> {
        let Some((id, seq)) = self.channels.get_mut(topic) else {
            return Err(FlightLogError::Writer(format!("no channel {topic}")));
        };
        *seq += 1;
        let hdr = MessageHeader {
            channel_id: *id,
            sequence: *seq,
            log_time: t_us.saturating_mul(1000),
            publish_time: t_us.saturating_mul(1000),
        };
        let data = serde_json::to_vec(v).map_err(|e| FlightLogError::Writer(e.to_string()))?;
        self.w.write_to_known_channel(&hdr, &data)?;
        *self.sum.messages.entry(topic.to_string()).or_default() += 1;
        Ok(())
    }

    fn drain(
        &mut self,
        rx: &Receiver<Rec>,
        pending: &std::sync::atomic::AtomicUsize,
    ) -> Result<(), FlightLogError> {
        while let Ok(r) = rx.recv() {
            let done = self.write(r);
            pending.fetch_sub(1, Ordering::Relaxed);
            done?;
        }
        Ok(())
    }

    fn write(&mut self, r: Rec) -> Result<(), FlightLogError> {
        match r {
            Rec::Config(toml) => self.put(
                TOPIC_CONFIG,
                0,
                &json!({ "vouch_version": env!("CARGO_PKG_VERSION"), "toml": toml }),
            ),
            Rec::Frame(f) => self.frame(*f),
            Rec::Health(h) => self.put(TOPIC_HEALTH, h.time_us, &health_json(&h)),
            Rec::Mavlink { t_us, bytes } => {
                for frame in mavlink_frames(&bytes) {
                    let (id, name) = mavlink_name(frame);
                    let v = json!({
                        "timestamp": ts(t_us), "msgid": id, "name": name,
                        "bytes": base64::engine::general_purpose::STANDARD.encode(frame),
                    });
                    self.put(TOPIC_MAVLINK_OUT, t_us, &v)?;
                }
                Ok(())
            }
            Rec::Log { t_us, level, msg } => self.put(
                TOPIC_LOG,
                t_us,
                &json!({
                    "timestamp": ts(t_us), "level": level as u8, "message": msg,
                    "name": "vouch", "file": "", "line": 0,
                }),
            ),
            Rec::Event { t_us, event } => {
                let (kind, start) = match event {
                    Event::Restart { start_ne_m } => ("restart", Some(start_ne_m)),
                    Event::Interrupt => ("interrupt", None),
                    Event::CameraTimeout => ("camera_timeout", None),
                };
                let mut v = json!({ "timestamp": ts(t_us), "t_us": t_us, "kind": kind });
                if let (Some(s), Some(m)) = (start, v.as_object_mut()) {
                    m.insert("start_ne_m".into(), json!(s));
                }
                self.put(TOPIC_EVENT, t_us, &v)
            }
        }
    }

    fn frame(&mut self, f: FrameRec) -> Result<(), FlightLogError> {
        let t = f.capture_time_us;
        let att = f.attitude.ok().map(
            |a| json!({ "roll_rad": a.roll_rad, "pitch_rad": a.pitch_rad, "yaw_rad": a.yaw_rad }),
        );
        self.put(
            TOPIC_ATTITUDE,
            t,
            &json!({
                "timestamp": ts(t), "seq": f.seq, "capture_time_us": t, "now_us": f.now_us,
                "attitude": att,
                "attitude_unavailable": f.attitude.err().map(unavailable),
                "height_m": f.height_m.ok(),
                "height_unavailable": f.height_m.err().map(unavailable),
                "velocity_ne_m_s": f.velocity_ne_m_s,
                "held_var": f.held_var,
            }),
        )?;
        let [n, e] = f.pos_ne_m;
        let [vn, ve, cne] = f.cov_ne_m2;
        self.put(
            TOPIC_STEP,
            t,
            &json!({
                "timestamp": ts(t), "seq": f.seq, "status": f.status, "inliers": f.inliers,
                "north_m": finite(n), "east_m": finite(e),
                "sigma_north_m": finite(vn.max(0.0).sqrt()), "sigma_east_m": finite(ve.max(0.0).sqrt()),
                "cov_ne_m2": [finite(vn), finite(cne), finite(cne), finite(ve)],
                "reset_counter": f.reset_counter,
            }),
        )?;
        if let Some(p) = f.pose {
            let [w, x, y, z] = crate::mavlink::convert::quaternion(&Attitude {
                roll_rad: p.attitude_rad[0],
                pitch_rad: p.attitude_rad[1],
                yaw_rad: p.attitude_rad[2],
            });
            let [px, py, pz] = p.position_ned_m;
            self.put(
                TOPIC_POSE,
                t,
                &json!({
                    "timestamp": ts(p.capture_time_us), "frame_id": FRAME_NED,
                    "pose": {
                        "position": { "x": px, "y": py, "z": pz },
                        "orientation": { "x": x, "y": y, "z": z, "w": w },
                    },
                    "covariance": full_covariance(&p.pose_covariance).iter().map(|v| finite(*v)).collect::<Vec<_>>(),
                    "seq": f.seq, "published_us": p.published_us,
                    "reset_counter": p.reset_counter, "quality": p.quality, "inliers": p.inliers,
                }),
            )?;
        }
        if let Some(img) = f.image {
            let mut buf = Vector::<u8>::new();
            let params = match self.format {
                ImageFormat::Png => {
                    Vector::<i32>::from_slice(&[opencv::imgcodecs::IMWRITE_PNG_COMPRESSION, 1])
                }
                ImageFormat::Jpeg => {
                    Vector::<i32>::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, 90])
                }
            };
            match opencv::imgcodecs::imencode(self.format.ext(), &img, &mut buf, &params) {
                Ok(true) => {
                    let v = json!({
                        "timestamp": ts(t), "frame_id": "camera", "format": self.format.name(),
                        "data": base64::engine::general_purpose::STANDARD.encode(buf.as_slice()),
                        "seq": f.seq,
                    });
                    self.put(TOPIC_CAMERA, t, &v)?;
                }
                _ => self.sum.image_errors += 1,
            }
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<LogSummary, FlightLogError> {
        self.w.finish()?;
        Ok(std::mem::take(&mut self.sum))
    }
}

/// JSON has no NaN: a non-finite number is written as null.
fn finite(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

/// The whole MAVLink 2 frames of `bytes` (as vouch's encoder writes them), in order.
fn mavlink_frames(bytes: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 12 <= bytes.len() {
        if bytes[i] != 0xFD {
            i += 1;
            continue;
        }
        let len = usize::from(bytes[i + 1]);
        let signed = bytes[i + 2] & 1 == 1;
        let total = 12 + len + if signed { 13 } else { 0 };
        match bytes.get(i..i + total) {
            Some(f) => out.push(f),
            None => break,
        }
        i += total;
    }
    out
}

/// The message id and name of one frame (`"?"` when it does not decode).
fn mavlink_name(frame: &[u8]) -> (u32, String) {
    let id = frame.get(7..10).map_or(0, |b| {
        u32::from(b[0]) | u32::from(b[1]) << 8 | u32::from(b[2]) << 16
    });
    let mut dec = vouch_hal::mavio::MavDecoder::new(frame);
    let name = dec.poll().map_or_else(
        || "?".to_string(),
        |(_, m)| ::mavlink::Message::message_name(&m).to_string(),
    );
    (id, name)
}

/// A writer that also keeps a copy of what passes through it (the bytes vouch sends the
/// autopilot, for the flight log).
pub struct Tee<W: Write> {
    pub inner: W,
    pub copy: Option<Vec<u8>>,
}

impl<W: Write> Tee<W> {
    pub fn new(inner: W, keep: bool) -> Self {
        Self {
            inner,
            copy: keep.then(Vec::new),
        }
    }
    /// The bytes written since the last call.
    pub fn take(&mut self) -> Vec<u8> {
        self.copy.as_mut().map(std::mem::take).unwrap_or_default()
    }
}

impl<W: Write> Write for Tee<W> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        if let Some(c) = self.copy.as_mut() {
            c.extend_from_slice(&buf[..n]);
        }
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

mod schemas {
    macro_rules! with_time {
        ($s:expr) => {
            concat!(
                r#"{"type":"object","properties":{"timestamp":{"type":"object","title":"time","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}},"#,
                $s,
                "}}"
            )
        };
    }

    pub const POSE: &str = with_time!(
        r#""frame_id":{"type":"string"},"pose":{"type":"object","properties":{"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}},"covariance":{"type":"array","items":{"type":["number","null"]},"minItems":36,"maxItems":36,"description":"6x6 row-major: x, y, z (m) then roll, pitch, yaw (rad), NED"},"seq":{"type":"integer"},"published_us":{"type":"integer"},"reset_counter":{"type":"integer"},"quality":{"type":"integer"},"inliers":{"type":"integer"}"#
    );
    pub const STEP: &str = with_time!(
        r#""seq":{"type":"integer"},"status":{"type":"string"},"inliers":{"type":"integer"},"north_m":{"type":["number","null"]},"east_m":{"type":["number","null"]},"sigma_north_m":{"type":["number","null"]},"sigma_east_m":{"type":["number","null"]},"cov_ne_m2":{"type":"array","items":{"type":["number","null"]}},"reset_counter":{"type":"integer"}"#
    );
    pub const SENSORS: &str = with_time!(
        r#""seq":{"type":"integer"},"capture_time_us":{"type":"integer"},"now_us":{"type":"integer"},"attitude":{"type":["object","null"],"properties":{"roll_rad":{"type":"number"},"pitch_rad":{"type":"number"},"yaw_rad":{"type":"number"}}},"attitude_unavailable":{"type":["string","null"]},"height_m":{"type":["number","null"]},"height_unavailable":{"type":["string","null"]},"velocity_ne_m_s":{"type":["array","null"],"items":{"type":"number"}},"held_var":{"type":["array","null"],"items":{"type":"number"}}"#
    );
    pub const IMAGE: &str = with_time!(
        r#""frame_id":{"type":"string"},"format":{"type":"string"},"data":{"type":"string","contentEncoding":"base64"},"seq":{"type":"integer"}"#
    );
    pub const HEALTH: &str = with_time!(
        r#""role":{"type":"string"},"flags":{"type":"integer"},"status":{"type":"string"},"frames":{"type":"integer"},"poses":{"type":"integer"},"no_estimate":{"type":"integer"},"stale_attitude":{"type":"integer"},"stale_altitude":{"type":"integer"},"camera_timeouts":{"type":"integer"},"bad_input":{"type":"integer"},"link_reconnects":{"type":"integer"},"dropped":{"type":"integer"},"reset_counter":{"type":"integer"},"reason":{"type":"integer"}"#
    );
    pub const MAVLINK: &str = with_time!(
        r#""msgid":{"type":"integer"},"name":{"type":"string"},"bytes":{"type":"string","contentEncoding":"base64"}"#
    );
    pub const LOG: &str = with_time!(
        r#""level":{"type":"integer"},"message":{"type":"string"},"name":{"type":"string"},"file":{"type":"string"},"line":{"type":"integer"}"#
    );
    pub const EVENT: &str = with_time!(
        r#""t_us":{"type":"integer"},"kind":{"type":"string","enum":["restart","interrupt","camera_timeout"]},"start_ne_m":{"type":"array","items":{"type":"number"}}"#
    );
    pub const CONFIG: &str = r#"{"type":"object","properties":{"vouch_version":{"type":"string"},"toml":{"type":"string"}}}"#;

    /// (topic, schema name, JSON Schema).
    pub const ALL: [(&str, &str, &str); 9] = [
        (super::TOPIC_CONFIG, "vouch.Config", CONFIG),
        (super::TOPIC_POSE, "foxglove.PoseInFrame", POSE),
        (super::TOPIC_STEP, "vouch.Step", STEP),
        (super::TOPIC_ATTITUDE, "vouch.AlignedSensors", SENSORS),
        (super::TOPIC_CAMERA, "foxglove.CompressedImage", IMAGE),
        (super::TOPIC_HEALTH, "vouch.Health", HEALTH),
        (super::TOPIC_MAVLINK_OUT, "vouch.MavlinkFrame", MAVLINK),
        (super::TOPIC_LOG, "foxglove.Log", LOG),
        (super::TOPIC_EVENT, "vouch.Event", EVENT),
    ];

    #[cfg(test)]
    #[test]
    fn every_schema_is_json() {
        for (_, name, s) in ALL {
            let v: serde_json::Value = serde_json::from_str(s).expect(name);
            assert!(v.is_object(), "{name}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_triangle_unfolds_symmetric() {
        let mut c = [0.0f32; 21];
        for (i, v) in c.iter_mut().enumerate() {
            *v = i as f32;
        }
        let m = full_covariance(&c);
        assert_eq!(m[0], 0.0);
        assert_eq!(m[1], 1.0);
        assert_eq!(m[6], 1.0);
        assert_eq!(m[7], 6.0);
        assert_eq!(m[35], 20.0);
        for r in 0..6 {
            for k in 0..6 {
                assert_eq!(m[6 * r + k], m[6 * k + r]);
            }
        }
    }

    #[test]
    fn a_live_recording_accounts_for_every_frame() {
        use crate::tracker::sensors::Given;
        use crate::tracker::FrameStatus;
        let path = std::env::temp_dir().join(format!("vouch-live-rec-{}.mcap", std::process::id()));
        let opts = RecordOptions {
            image_every: 1,
            image_format: ImageFormat::Png,
            blocking: false,
        };
        let log = FlightLog::create(&path, opts, "").expect("create");
        let rec = log.recorder().expect("recorder");
        // noisy 640x480 frames as fast as the caller can: the writer (PNG) may fall behind
        let mut img = Mat::new_rows_cols_with_default(480, 640, opencv::core::CV_8UC1, 0.into())
            .expect("mat");
        opencv::core::randu(&mut img, &0.0, &255.0).expect("noise");
        let rep = FrameReport {
            status: FrameStatus::First,
            pos_ne_m: nalgebra::Vector2::zeros(),
            cov: crate::core::Cov2::zero(),
            inliers: 0,
            reset_counter: 0,
            sensors: None,
            pose: None,
            transition: None,
        };
        let n = 600u64;
        for seq in 0..n {
            rec.frame(seq, seq, seq, &img, &Given(Err(Unavailable::NoData)), &rep);
        }
        drop(rec);
        let sum = log.finish().expect("finish");
        let r = read::read(&path).expect("read");
        let _ = std::fs::remove_file(&path);
        let count = |t: &str| sum.messages.get(t).copied().unwrap_or(0);
        // every frame is a record or a counted drop (the config message may be dropped too)
        let frames = count(TOPIC_ATTITUDE);
        assert!(
            frames <= n && frames + sum.dropped >= n,
            "{frames} + {} of {n}",
            sum.dropped
        );
        assert_eq!(count(TOPIC_STEP), frames);
        // every recorded frame has its image, or its image was shed (counted); a shed frame
        // whose record was then dropped as well counts in both
        assert!(count(TOPIC_CAMERA) <= frames);
        assert!(
            count(TOPIC_CAMERA) + sum.images_shed >= frames,
            "{} images, {} shed, {frames} frames",
            count(TOPIC_CAMERA),
            sum.images_shed
        );
        assert_eq!(sum.image_errors, 0);
        assert_eq!(r.items.len() as u64, frames, "what the reader finds");
    }

    #[test]
    fn frames_are_split_and_named() {
        use ::mavlink::dialects::ardupilotmega::{MavMessage, HEARTBEAT_DATA};
        let mut enc = vouch_hal::mavio::MavEncoder::new(1, 197);
        let mut bytes = Vec::new();
        for _ in 0..2 {
            enc.encode(
                &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
                &mut bytes,
            )
            .expect("encode");
        }
        bytes.extend_from_slice(&[0xFD, 9]); // a cut frame at the end is not a frame
        let f = mavlink_frames(&bytes);
        assert_eq!(f.len(), 2);
        assert_eq!(mavlink_name(f[0]), (0, "HEARTBEAT".to_string()));
    }
}
