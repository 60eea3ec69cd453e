//! Frame sources: a capability trait and the back ends that need no simulator (V4L2 camera,
//! video file, image folder). The simulated camera is in `vouch-sim`'s world, behind the same
//! trait.
//!
//! Frames are 8-bit gray, row-major, no padding. A source writes each frame straight into the
//! memory it is given — for `vouch run` that is an iceoryx2 sample loaned in shared memory, so
//! the estimator's detector reads the bytes the capture conversion wrote, with no copy between.

use crate::clock::monotonic_us;
use crate::error::{ErrorKind, HalError, HalResult};
use opencv::core::{Mat, CV_8UC1};
use opencv::prelude::*;
use std::mem::MaybeUninit;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What a source says about a frame it wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameMeta {
    /// Capture time on the companion clock (CLOCK_MONOTONIC), µs.
    pub capture_time_us: u64,
    /// Sequence number of the frame at the source (gaps = frames the source dropped).
    pub seq: u64,
}

/// A camera-like source of 8-bit gray frames of one fixed size.
pub trait FrameSource: Send {
    /// Width and height, px.
    fn size(&self) -> (u32, u32);
    /// Waits for the next frame and writes all `width × height` bytes of it into `dst`
    /// (`dst.len()` must be exactly that). On `Ok` every byte of `dst` is initialised.
    ///
    /// # Errors
    /// [`ErrorKind::EndOfStream`] at the end of a file or folder, [`ErrorKind::Timeout`] when
    /// the device delivered nothing in time, [`ErrorKind::InvalidData`] for a frame that
    /// cannot be decoded (the caller counts it and asks again), others for a dead device.
    fn next_into(&mut self, dst: &mut [MaybeUninit<u8>]) -> HalResult<FrameMeta>;
}

/// Fixed exposure and gain for a V4L2 camera (auto exposure moves the image's brightness between
/// the frames of a pair, which costs VO matches): `None` leaves the driver's setting.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct V4l2Controls {
    /// Manual exposure time, ms (V4L2 counts it in 100 µs units).
    pub exposure_ms: Option<f64>,
    /// Manual analogue gain, in the driver's units (auto gain is turned off).
    pub gain: Option<i64>,
}

/// V4L2 control ids (linux/v4l2-controls.h).
mod cid {
    pub const AUTOGAIN: u32 = 0x0098_0912;
    pub const GAIN: u32 = 0x0098_0913;
    pub const EXPOSURE_AUTO: u32 = 0x009a_0901;
    pub const EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
    /// `V4L2_EXPOSURE_MANUAL`.
    pub const EXPOSURE_MANUAL: i64 = 1;
}

/// A parsed camera string (DESIGN.md "Command line").
#[derive(Clone, Debug, PartialEq)]
pub enum CameraSpec {
    /// `v4l2:/dev/video0[@WxH][,exposure=MS][,gain=G]`.
    V4l2 {
        device: PathBuf,
        size: Option<(u32, u32)>,
        controls: V4l2Controls,
    },
    /// `video:FILE[@FPS]` (FPS defaults to the file's own).
    Video { path: PathBuf, fps: Option<f64> },
    /// `images:DIR[@FPS]` (default 10 fps).
    Images { dir: PathBuf, fps: f64 },
    /// `rtsp://HOST[:PORT]/PATH` (or `rtsp:rtsp://…`): an RTSP camera (IP cameras, BlueOS),
    /// decoded by OpenCV's FFmpeg back end.
    Rtsp { url: String },
    /// `gst:PIPELINE`: a GStreamer pipeline through OpenCV's GStreamer back end (ending in
    /// `appsink`; one is appended when it does not).
    Gst { pipeline: String },
    /// `sim`: the simulated world's camera.
    Sim,
}

impl CameraSpec {
    /// Parses a camera string.
    ///
    /// # Errors
    /// Unknown scheme or a malformed suffix, with the accepted forms in the message.
    pub fn parse(s: &str) -> HalResult<Self> {
        let bad = |why: &str| {
            HalError::new(
                ErrorKind::Config,
                format!(
                    "camera '{s}': {why} (forms: v4l2:/dev/video0[@WxH], video:FILE[@FPS], images:DIR[@FPS], rtsp://HOST/PATH, gst:PIPELINE, sim)"
                ),
            )
        };
        if s == "sim" {
            return Ok(Self::Sim);
        }
        // URLs and pipelines keep their ':' and '@' (user:password@host, caps)
        let url = s
            .strip_prefix("rtsp:")
            .filter(|u| u.starts_with("rtsp"))
            .unwrap_or(s);
        if url.starts_with("rtsp://") || url.starts_with("rtsps://") {
            if url.len() <= "rtsp://".len() + 1 {
                return Err(bad("no host in the RTSP URL"));
            }
            return Ok(Self::Rtsp { url: url.into() });
        }
        if let Some(p) = s.strip_prefix("gst:") {
            if p.trim().is_empty() {
                return Err(bad("empty GStreamer pipeline"));
            }
            return Ok(Self::Gst {
                pipeline: p.trim().into(),
            });
        }
        let (scheme, rest) = s.split_once(':').ok_or_else(|| bad("no scheme"))?;
        let (path, suffix) = match rest.rsplit_once('@') {
            Some((p, x)) => (p, Some(x)),
            None => (rest, None),
        };
        if path.is_empty() {
            return Err(bad("empty path"));
        }
        let fps = |x: &str| -> HalResult<f64> {
            x.parse::<f64>()
                .ok()
                .filter(|f| *f > 0.0 && f.is_finite())
                .ok_or_else(|| bad(&format!("frame rate '{x}' is not a positive number")))
        };
        match scheme {
            "v4l2" => {
                let (mut size, mut controls) = (None, V4l2Controls::default());
                for x in suffix.iter().flat_map(|x| x.split(',')) {
                    if let Some(v) = x.strip_prefix("exposure=") {
                        controls.exposure_ms = Some(
                            v.parse::<f64>()
                                .ok()
                                .filter(|e| e.is_finite() && *e > 0.0 && *e <= 10_000.0)
                                .ok_or_else(|| {
                                    bad(&format!("exposure '{v}' is not a time in (0, 10000] ms"))
                                })?,
                        );
                    } else if let Some(v) = x.strip_prefix("gain=") {
                        controls.gain = Some(
                            v.parse::<i64>()
                                .ok()
                                .filter(|g| (0..=1_000_000).contains(g))
                                .ok_or_else(|| {
                                    bad(&format!("gain '{v}' is not a whole number ≥ 0"))
                                })?,
                        );
                    } else {
                        let (w, h) = x.split_once('x').ok_or_else(|| {
                            bad(&format!("'{x}' is not WxH, exposure=MS or gain=G"))
                        })?;
                        size = Some((
                            w.parse().map_err(|_| bad("width is not a number"))?,
                            h.parse().map_err(|_| bad("height is not a number"))?,
                        ));
                    }
                }
                Ok(Self::V4l2 {
                    device: path.into(),
                    size,
                    controls,
                })
            }
            "video" => Ok(Self::Video {
                path: path.into(),
                fps: suffix.map(fps).transpose()?,
            }),
            "images" => Ok(Self::Images {
                dir: path.into(),
                fps: suffix.map(fps).transpose()?.unwrap_or(10.0),
            }),
            _ => Err(bad(&format!("unknown scheme '{scheme}'"))),
        }
    }
}

/// Opens a non-simulated camera.
///
/// # Errors
/// Missing device/file/folder, unsupported format, or `sim` (opened by the simulator).
pub fn open(spec: &CameraSpec) -> HalResult<Box<dyn FrameSource>> {
    Ok(match spec {
        CameraSpec::V4l2 {
            device,
            size,
            controls,
        } => Box::new(V4l2Camera::open_with(device, *size, *controls)?),
        CameraSpec::Video { path, fps } => Box::new(VideoFile::open(path, *fps)?),
        CameraSpec::Images { dir, fps } => Box::new(ImageFolder::open(dir, *fps)?),
        CameraSpec::Rtsp { url } => Box::new(StreamCamera::open_rtsp(url)?),
        CameraSpec::Gst { pipeline } => Box::new(StreamCamera::open_gst(pipeline)?),
        CameraSpec::Sim => {
            return Err(HalError::new(
                ErrorKind::Unsupported,
                "camera 'sim' is provided by the simulated world, not the HAL",
            ))
        }
    })
}

fn cv(what: &str, e: opencv::Error) -> HalError {
    HalError::new(ErrorKind::InvalidData, format!("{what}: {e}"))
}

/// A Mat header over `dst` (8UC1, `w × h`): OpenCV writes into it in place.
///
/// # Safety
/// `dst` must outlive the Mat and hold exactly `w·h` bytes (checked); nothing may read the
/// Mat before every pixel was written.
///
/// # Errors
/// Wrong buffer size.
pub unsafe fn mat_over(dst: &mut [MaybeUninit<u8>], w: u32, h: u32) -> HalResult<Mat> {
    if dst.len() != (w as usize) * (h as usize) {
        return Err(HalError::new(
            ErrorKind::Config,
            format!(
                "frame buffer holds {} bytes, {w}×{h} needs {}",
                dst.len(),
                w * h
            ),
        ));
    }
    Mat::new_rows_cols_with_data_unsafe(
        h as i32,
        w as i32,
        CV_8UC1,
        dst.as_mut_ptr().cast(),
        w as usize,
    )
    .map_err(|e| cv("frame buffer", e))
}

/// Converts any 8-bit image to gray directly into `dst`, checking its size.
fn gray_into(img: &Mat, dst: &mut [MaybeUninit<u8>], w: u32, h: u32, what: &str) -> HalResult<()> {
    if img.cols() != w as i32 || img.rows() != h as i32 {
        return Err(HalError::new(
            ErrorKind::InvalidData,
            format!(
                "{what}: {}×{} px, the stream is {w}×{h}",
                img.cols(),
                img.rows()
            ),
        ));
    }
    if img.depth() != opencv::core::CV_8U {
        return Err(HalError::new(
            ErrorKind::InvalidData,
            format!("{what}: not an 8-bit image"),
        ));
    }
    // SAFETY: dst has w·h bytes (checked in mat_over) and outlives `out`; cvtColor/copyTo
    // write every pixel of the pre-sized 8UC1 destination without reallocating it.
    let mut out = unsafe { mat_over(dst, w, h)? };
    let ptr = out.data();
    match img.channels() {
        1 => img.copy_to(&mut out),
        3 => opencv::imgproc::cvt_color_def(img, &mut out, opencv::imgproc::COLOR_BGR2GRAY),
        4 => opencv::imgproc::cvt_color_def(img, &mut out, opencv::imgproc::COLOR_BGRA2GRAY),
        c => {
            return Err(HalError::new(
                ErrorKind::InvalidData,
                format!("{what}: {c} channels"),
            ))
        }
    }
    .map_err(|e| cv(what, e))?;
    if out.data() != ptr {
        // OpenCV reallocated: the frame did not land in dst
        return Err(HalError::new(
            ErrorKind::InvalidData,
            format!("{what}: conversion did not write in place"),
        ));
    }
    Ok(())
}

/// Paces a finite source at a frame rate on the monotonic clock.
struct Pacer {
    start_us: Option<u64>,
    period_us: u64,
}

impl Pacer {
    fn new(fps: f64) -> Self {
        Self {
            start_us: None,
            period_us: (1e6 / fps).round().max(1.0) as u64,
        }
    }
    /// Sleeps until frame `seq`'s time; returns it.
    fn wait(&mut self, seq: u64) -> u64 {
        let now = monotonic_us();
        let start = *self.start_us.get_or_insert(now);
        let due = start + seq * self.period_us;
        if due > now {
            std::thread::sleep(Duration::from_micros(due - now));
        }
        due.max(now)
    }
}

/// A folder of images (sorted by name: png, jpg, jpeg, bmp, tif, tiff, pgm), paced.
pub struct ImageFolder {
    files: Vec<PathBuf>,
    /// A wide (16-bit) frame's gain, held along the folder.
    gain: crate::image::WideGain,
    next: usize,
    size: (u32, u32),
    pacer: Pacer,
}

/// Image files of a folder, sorted by name.
///
/// # Errors
/// A missing or unreadable folder, or one without images.
pub fn list_images(dir: &Path) -> HalResult<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| HalError::io(&dir.display().to_string(), &e))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|x| x.to_str())
                .map(|x| x.to_ascii_lowercase())
                .is_some_and(|x| {
                    matches!(
                        x.as_str(),
                        "png" | "jpg" | "jpeg" | "bmp" | "tif" | "tiff" | "pgm"
                    )
                })
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(HalError::new(
            ErrorKind::NotFound,
            format!("{}: no images (png, jpg, bmp, tif, pgm)", dir.display()),
        ));
    }
    Ok(files)
}

impl ImageFolder {
    /// Opens `dir`; the first readable image sets the frame size.
    ///
    /// # Errors
    /// Missing folder, no images, or a first image that cannot be read.
    pub fn open(dir: &Path, fps: f64) -> HalResult<Self> {
        let files = list_images(dir)?;
        let first = read_gray(&files[0], &mut crate::image::WideGain::default())?;
        Ok(Self {
            size: (first.cols() as u32, first.rows() as u32),
            files,
            gain: crate::image::WideGain::default(),
            next: 0,
            pacer: Pacer::new(fps),
        })
    }
}

fn read_gray(p: &Path, gain: &mut crate::image::WideGain) -> HalResult<Mat> {
    crate::image::read_with(p, opencv::imgcodecs::IMREAD_GRAYSCALE, gain)
}

impl FrameSource for ImageFolder {
    fn size(&self) -> (u32, u32) {
        self.size
    }
    fn next_into(&mut self, dst: &mut [MaybeUninit<u8>]) -> HalResult<FrameMeta> {
        let Some(p) = self.files.get(self.next) else {
            return Err(HalError::new(
                ErrorKind::EndOfStream,
                "image folder: no more images",
            ));
        };
        let seq = self.next as u64;
        self.next += 1;
        let t = self.pacer.wait(seq);
        let img = read_gray(p, &mut self.gain)?;
        gray_into(
            &img,
            dst,
            self.size.0,
            self.size.1,
            &p.display().to_string(),
        )?;
        Ok(FrameMeta {
            capture_time_us: t,
            seq,
        })
    }
}

/// A video file (anything OpenCV's videoio decodes here), paced at its own or a given rate.
pub struct VideoFile {
    cap: opencv::videoio::VideoCapture,
    name: String,
    size: (u32, u32),
    seq: u64,
    pacer: Pacer,
    frame: Mat,
}

impl VideoFile {
    /// Opens `path`.
    ///
    /// # Errors
    /// Missing file or one videoio cannot open.
    pub fn open(path: &Path, fps: Option<f64>) -> HalResult<Self> {
        use opencv::videoio::{
            VideoCapture, CAP_ANY, CAP_PROP_FPS, CAP_PROP_FRAME_HEIGHT, CAP_PROP_FRAME_WIDTH,
        };
        let name = path.display().to_string();
        if !path.is_file() {
            return Err(HalError::new(
                ErrorKind::NotFound,
                format!("{name}: no such file"),
            ));
        }
        let cap = VideoCapture::from_file(&name, CAP_ANY).map_err(|e| cv(&name, e))?;
        if !cap.is_opened().unwrap_or(false) {
            return Err(HalError::new(
                ErrorKind::Unsupported,
                format!("{name}: OpenCV cannot decode this video"),
            ));
        }
        let g = |p| cap.get(p).unwrap_or(0.0);
        let own = g(CAP_PROP_FPS);
        let fps = fps.unwrap_or(if own > 0.0 && own.is_finite() {
            own
        } else {
            30.0
        });
        let (w, h) = (g(CAP_PROP_FRAME_WIDTH), g(CAP_PROP_FRAME_HEIGHT));
        if !(w >= 1.0 && h >= 1.0 && w * h <= crate::image::MAX_IMAGE_PIXELS as f64) {
            return Err(HalError::new(
                ErrorKind::InvalidData,
                format!(
                    "{name}: {w}×{h} px frames (at most {} pixels are read)",
                    crate::image::MAX_IMAGE_PIXELS
                ),
            ));
        }
        Ok(Self {
            size: (w as u32, h as u32),
            cap,
            name,
            seq: 0,
            pacer: Pacer::new(fps),
            frame: Mat::default(),
        })
    }
}

impl FrameSource for VideoFile {
    fn size(&self) -> (u32, u32) {
        self.size
    }
    fn next_into(&mut self, dst: &mut [MaybeUninit<u8>]) -> HalResult<FrameMeta> {
        let ok = self
            .cap
            .read(&mut self.frame)
            .map_err(|e| cv(&self.name, e))?;
        if !ok || self.frame.empty() {
            return Err(HalError::new(
                ErrorKind::EndOfStream,
                format!("{}: end of video", self.name),
            ));
        }
        let seq = self.seq;
        self.seq += 1;
        let t = self.pacer.wait(seq);
        gray_into(&self.frame, dst, self.size.0, self.size.1, &self.name)?;
        Ok(FrameMeta {
            capture_time_us: t,
            seq,
        })
    }
}

/// How long opening a network stream may take, ms.
pub const STREAM_OPEN_TIMEOUT_MS: i32 = 5000;
/// How long a live stream may deliver nothing before the read fails (and the camera role
/// reopens it), ms.
pub const STREAM_READ_TIMEOUT_MS: i32 = 2000;
/// A source clock further than this from the companion's arrival times is re-anchored, µs.
const STREAM_CLOCK_SLACK_US: u64 = 500_000;

/// A live stream through OpenCV's videoio: RTSP (FFmpeg back end) or a GStreamer pipeline.
///
/// Capture times: the stream's own presentation times (`CAP_PROP_POS_MSEC`) anchored to the
/// companion clock at the first frame (its arrival), so network jitter does not reach the
/// estimator; re-anchored when they drift more than 0.5 s from arrival (a source restart), and
/// kept strictly increasing. The first frame's transport latency is not known and not removed:
/// RTSP/H.264 adds about 100–300 ms (the decoder's buffer), a raw GStreamer source about a frame.
pub struct StreamCamera {
    cap: opencv::videoio::VideoCapture,
    name: String,
    size: (u32, u32),
    seq: u64,
    frame: Mat,
    /// The first frame, read at open to learn the size.
    pending: bool,
    /// A finite pipeline (a test source with num-buffers) ends; a network stream that stops is
    /// a lost connection.
    finite: bool,
    ended: bool,
    anchor: Option<(u64, f64)>,
    last_us: u64,
}

impl StreamCamera {
    /// Opens an RTSP URL (FFmpeg back end, with open and read timeouts).
    ///
    /// # Errors
    /// The stream does not open within [`STREAM_OPEN_TIMEOUT_MS`], or delivers no frame.
    pub fn open_rtsp(url: &str) -> HalResult<Self> {
        use opencv::videoio::{CAP_FFMPEG, CAP_PROP_OPEN_TIMEOUT_MSEC, CAP_PROP_READ_TIMEOUT_MSEC};
        let params = opencv::core::Vector::<i32>::from_slice(&[
            CAP_PROP_OPEN_TIMEOUT_MSEC,
            STREAM_OPEN_TIMEOUT_MS,
            CAP_PROP_READ_TIMEOUT_MSEC,
            STREAM_READ_TIMEOUT_MS,
        ]);
        let cap = opencv::videoio::VideoCapture::from_file_with_params(url, CAP_FFMPEG, &params)
            .map_err(|e| cv(url, e))?;
        Self::start(cap, url.to_string(), false, "RTSP (FFmpeg)")
    }

    /// Opens a GStreamer pipeline; `appsink` is appended (after a conversion to gray) when the
    /// pipeline has none.
    ///
    /// # Errors
    /// GStreamer cannot build or start the pipeline, or it delivers no frame.
    pub fn open_gst(pipeline: &str) -> HalResult<Self> {
        let p = if pipeline.contains("appsink") {
            pipeline.to_string()
        } else {
            format!("{pipeline} ! videoconvert ! video/x-raw,format=GRAY8 ! appsink drop=true max-buffers=2")
        };
        let cap = opencv::videoio::VideoCapture::from_file(&p, opencv::videoio::CAP_GSTREAMER)
            .map_err(|e| cv(&p, e))?;
        let finite = p.contains("num-buffers");
        Self::start(cap, p, finite, "GStreamer")
    }

    fn start(
        cap: opencv::videoio::VideoCapture,
        name: String,
        finite: bool,
        backend: &str,
    ) -> HalResult<Self> {
        if !cap.is_opened().unwrap_or(false) {
            return Err(HalError::new(
                ErrorKind::Unsupported,
                format!("{name}: OpenCV's {backend} back end cannot open it (is the stream up? `gst-launch-1.0 uridecodebin uri=URL ! fakesink` or `gst-launch-1.0 PIPELINE ! fakesink` shows GStreamer's own error)"),
            ));
        }
        let mut me = Self {
            cap,
            name,
            size: (0, 0),
            seq: 0,
            frame: Mat::default(),
            pending: false,
            finite,
            ended: false,
            anchor: None,
            last_us: 0,
        };
        let ok = me.cap.read(&mut me.frame).map_err(|e| cv(&me.name, e))?;
        if !ok || me.frame.empty() {
            return Err(HalError::new(
                ErrorKind::Disconnected,
                format!("{}: opened, but no frame arrived", me.name),
            ));
        }
        let (w, h) = (me.frame.cols(), me.frame.rows());
        if !(w >= 1 && h >= 1 && (w as u64) * (h as u64) <= crate::image::MAX_IMAGE_PIXELS) {
            return Err(HalError::new(
                ErrorKind::InvalidData,
                format!("{}: {w}×{h} px frames", me.name),
            ));
        }
        me.size = (w as u32, h as u32);
        me.pending = true;
        Ok(me)
    }

    /// The companion-clock capture time of the frame just read, arrived at `now_us`.
    fn capture_time(&mut self, now_us: u64) -> u64 {
        let pts_ms = self
            .cap
            .get(opencv::videoio::CAP_PROP_POS_MSEC)
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0);
        let t = match (pts_ms, self.anchor) {
            (Some(p), Some((a_us, a_ms))) if p >= a_ms => {
                let t = a_us + ((p - a_ms) * 1e3) as u64;
                if t > now_us || now_us - t > STREAM_CLOCK_SLACK_US {
                    self.anchor = Some((now_us, p));
                    now_us
                } else {
                    t
                }
            }
            (Some(p), _) => {
                self.anchor = Some((now_us, p));
                now_us
            }
            (None, _) => now_us,
        };
        let t = t.max(self.last_us + 1);
        self.last_us = t;
        t
    }
}

impl FrameSource for StreamCamera {
    fn size(&self) -> (u32, u32) {
        self.size
    }
    fn next_into(&mut self, dst: &mut [MaybeUninit<u8>]) -> HalResult<FrameMeta> {
        if self.ended {
            return Err(HalError::new(
                ErrorKind::EndOfStream,
                format!("{}: ended", self.name),
            ));
        }
        if !self.pending {
            let ok = self
                .cap
                .read(&mut self.frame)
                .map_err(|e| cv(&self.name, e))?;
            if !ok || self.frame.empty() {
                if self.finite {
                    self.ended = true;
                    return Err(HalError::new(
                        ErrorKind::EndOfStream,
                        format!("{}: end of stream", self.name),
                    ));
                }
                return Err(HalError::new(
                    ErrorKind::Disconnected,
                    format!(
                        "{}: no frame for {STREAM_READ_TIMEOUT_MS} ms or the stream closed",
                        self.name
                    ),
                ));
            }
        }
        self.pending = false;
        let t = self.capture_time(monotonic_us());
        let seq = self.seq;
        self.seq += 1;
        gray_into(&self.frame, dst, self.size.0, self.size.1, &self.name)?;
        Ok(FrameMeta {
            capture_time_us: t,
            seq,
        })
    }
}

/// Pixel formats the V4L2 back end converts to gray.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PixFmt {
    Grey,
    Yuyv,
    Mjpeg,
    Y16,
}

/// A V4L2 camera: mmap streaming with 4 buffers; GREY, YUYV (the Y plane), MJPEG (decoded to
/// gray) or, where a camera offers none of these, Y16 (a thermal core's raw 16-bit counts,
/// mapped to 8 bits by a gain held along the stream, [`crate::image::WideGain`]); the driver's
/// capture timestamps (CLOCK_MONOTONIC for UVC and most CSI drivers).
pub struct V4l2Camera {
    stream: v4l::io::mmap::Stream<'static>,
    size: (u32, u32),
    fmt: PixFmt,
    name: String,
    /// Y16 frames' gain, held along the stream.
    gain: crate::image::WideGain,
    _dev: v4l::Device,
}

impl V4l2Camera {
    /// Opens `device`, asks for `size` (or keeps the current size) in GREY, YUYV, MJPEG or Y16.
    ///
    /// # Errors
    /// Missing device, permission (video group), busy, or no format this back end converts.
    pub fn open(device: &Path, size: Option<(u32, u32)>) -> HalResult<Self> {
        Self::open_with(device, size, V4l2Controls::default())
    }

    /// [`Self::open`], then fixes exposure and gain as `controls` says (auto exposure / auto
    /// gain off first).
    ///
    /// # Errors
    /// As [`Self::open`]; a control the driver refuses is an error naming it (a camera without
    /// manual exposure says so instead of running on auto unnoticed).
    pub fn open_with(
        device: &Path,
        size: Option<(u32, u32)>,
        controls: V4l2Controls,
    ) -> HalResult<Self> {
        use v4l::video::Capture;
        let name = device.display().to_string();
        let dev = v4l::Device::with_path(device).map_err(|e| HalError::io(&name, &e))?;
        let set = |id: u32, v: i64, what: &str| {
            dev.set_control(v4l::control::Control {
                id,
                value: v4l::control::Value::Integer(v),
            })
            .map_err(|e| {
                HalError::new(
                    ErrorKind::Unsupported,
                    format!("{name}: cannot set {what} ({e}); `v4l2-ctl -d {name} --list-ctrls` shows what it offers"),
                )
            })
        };
        if let Some(ms) = controls.exposure_ms {
            set(cid::EXPOSURE_AUTO, cid::EXPOSURE_MANUAL, "manual exposure")?;
            set(
                cid::EXPOSURE_ABSOLUTE,
                (ms * 10.0).round().max(1.0) as i64,
                "exposure_time_absolute",
            )?;
        }
        if let Some(g) = controls.gain {
            // not every driver has an auto-gain switch; the gain itself must take
            let _ = set(cid::AUTOGAIN, 0, "autogain");
            set(cid::GAIN, g, "gain")?;
        }
        let mut fmt = dev.format().map_err(|e| HalError::io(&name, &e))?;
        if let Some((w, h)) = size {
            fmt.width = w;
            fmt.height = h;
        }
        let mut chosen = None;
        for (cc, pf) in [
            (b"GREY", PixFmt::Grey),
            (b"YUYV", PixFmt::Yuyv),
            (b"MJPG", PixFmt::Mjpeg),
            (b"Y16 ", PixFmt::Y16),
        ] {
            fmt.fourcc = v4l::FourCC::new(cc);
            if let Ok(got) = dev.set_format(&fmt) {
                if got.fourcc == fmt.fourcc {
                    chosen = Some((got, pf));
                    break;
                }
            }
        }
        let (got, pf) = chosen.ok_or_else(|| {
            HalError::new(
                ErrorKind::Unsupported,
                format!("{name}: offers none of GREY, YUYV, MJPG, Y16"),
            )
        })?;
        let stream = v4l::io::mmap::Stream::with_buffers(&dev, v4l::buffer::Type::VideoCapture, 4)
            .map_err(|e| HalError::io(&name, &e))?;
        Ok(Self {
            stream,
            size: (got.width, got.height),
            fmt: pf,
            name,
            gain: crate::image::WideGain::default(),
            _dev: dev,
        })
    }
}

impl FrameSource for V4l2Camera {
    fn size(&self) -> (u32, u32) {
        self.size
    }
    fn next_into(&mut self, dst: &mut [MaybeUninit<u8>]) -> HalResult<FrameMeta> {
        use v4l::io::traits::CaptureStream;
        let (w, h) = self.size;
        let n = (w as usize) * (h as usize);
        if dst.len() != n {
            return Err(HalError::new(
                ErrorKind::Config,
                "frame buffer size mismatch",
            ));
        }
        let (buf, meta) = self
            .stream
            .next()
            .map_err(|e| HalError::io(&self.name, &e))?;
        let used = (meta.bytesused as usize).min(buf.len());
        let buf = &buf[..used];
        match self.fmt {
            PixFmt::Grey => {
                if buf.len() < n {
                    return Err(HalError::new(
                        ErrorKind::InvalidData,
                        format!("{}: short GREY frame", self.name),
                    ));
                }
                for (d, s) in dst.iter_mut().zip(buf.iter()) {
                    d.write(*s);
                }
            }
            PixFmt::Yuyv => {
                if buf.len() < 2 * n {
                    return Err(HalError::new(
                        ErrorKind::InvalidData,
                        format!("{}: short YUYV frame", self.name),
                    ));
                }
                for (d, s) in dst.iter_mut().zip(buf.iter().step_by(2)) {
                    d.write(*s);
                }
            }
            PixFmt::Mjpeg => {
                let img = crate::image::decode(
                    buf,
                    opencv::imgcodecs::IMREAD_GRAYSCALE,
                    &format!("{}: MJPEG frame", self.name),
                )?;
                gray_into(&img, dst, w, h, &self.name)?;
            }
            PixFmt::Y16 => y16_into(buf, w, h, &mut self.gain, dst, &self.name)?,
        }
        let ts = meta.timestamp;
        Ok(FrameMeta {
            capture_time_us: ts.sec as u64 * 1_000_000 + ts.usec as u64,
            seq: u64::from(meta.sequence),
        })
    }
}

/// A Y16 frame (little-endian 16-bit samples, row after row) to gray in `dst`, through `gain`.
fn y16_into(
    buf: &[u8],
    w: u32,
    h: u32,
    gain: &mut crate::image::WideGain,
    dst: &mut [MaybeUninit<u8>],
    what: &str,
) -> HalResult<()> {
    let n = (w as usize) * (h as usize);
    if buf.len() < 2 * n {
        return Err(HalError::new(
            ErrorKind::InvalidData,
            format!("{what}: short Y16 frame ({} of {} bytes)", buf.len(), 2 * n),
        ));
    }
    let fail = |e: String| HalError::new(ErrorKind::InvalidData, format!("{what}: Y16 frame: {e}"));
    let mut m =
        Mat::new_rows_cols_with_default(h as i32, w as i32, opencv::core::CV_16UC1, 0.0.into())
            .map_err(|e| fail(e.to_string()))?;
    let px = m.data_typed_mut::<u16>().map_err(|e| fail(e.to_string()))?;
    for (d, s) in px.iter_mut().zip(buf.chunks_exact(2)) {
        *d = u16::from_le_bytes([s[0], s[1]]);
    }
    let img = gain.map(&m).map_err(fail)?;
    gray_into(&img, dst, w, h, what)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn y16_frames_keep_their_contrast_and_a_held_gain() {
        // a 64×8 ramp of 64 counts above 30 000, then the same scene 20 counts warmer
        let frame = |base: u16| -> Vec<u8> {
            (0..8)
                .flat_map(|_| (0..64u16).flat_map(move |c| (base + c).to_le_bytes()))
                .collect()
        };
        let mut gain = crate::image::WideGain::default();
        let mut dst = vec![MaybeUninit::<u8>::uninit(); 64 * 8];
        let mut grey = |buf: &[u8], gain: &mut crate::image::WideGain| {
            y16_into(buf, 64, 8, gain, &mut dst, "cam").expect("y16");
            // SAFETY: y16_into wrote every pixel
            dst.iter()
                .map(|p| unsafe { p.assume_init() })
                .collect::<Vec<u8>>()
        };
        let a = grey(&frame(30_000), &mut gain);
        // the 64 counts span half the grey levels, in order
        assert!(
            a[63] > a[0] + 100 && a[63] < 200 && a[0] > 50,
            "{} .. {}",
            a[0],
            a[63]
        );
        assert!(a.windows(2).take(63).all(|p| p[1] >= p[0]));
        // 20 counts warmer: the same counts keep their grey level (the window is held)
        let b = grey(&frame(30_020), &mut gain);
        assert_eq!(b[10], a[30]);
        assert_eq!(gain.fits(), 1);
        let short = y16_into(&[0u8; 10], 64, 8, &mut gain, &mut dst, "cam").expect_err("short");
        assert!(short.to_string().contains("short Y16 frame"), "{short}");
    }

    #[test]
    fn camera_strings() {
        assert_eq!(
            CameraSpec::parse("images:/data/run@4").unwrap(),
            CameraSpec::Images {
                dir: "/data/run".into(),
                fps: 4.0
            }
        );
        assert_eq!(
            CameraSpec::parse("v4l2:/dev/video0@1280x720").unwrap(),
            CameraSpec::V4l2 {
                device: "/dev/video0".into(),
                size: Some((1280, 720)),
                controls: V4l2Controls::default(),
            }
        );
        assert_eq!(
            CameraSpec::parse("v4l2:/dev/video2@640x480,exposure=2.5,gain=16").unwrap(),
            CameraSpec::V4l2 {
                device: "/dev/video2".into(),
                size: Some((640, 480)),
                controls: V4l2Controls {
                    exposure_ms: Some(2.5),
                    gain: Some(16)
                },
            }
        );
        assert_eq!(
            CameraSpec::parse("rtsp://192.168.2.2:8554/video_stream__dev_video2").unwrap(),
            CameraSpec::Rtsp {
                url: "rtsp://192.168.2.2:8554/video_stream__dev_video2".into()
            }
        );
        assert_eq!(
            CameraSpec::parse("rtsp:rtsp://user:pw@cam/h264").unwrap(),
            CameraSpec::Rtsp {
                url: "rtsp://user:pw@cam/h264".into()
            }
        );
        assert_eq!(
            CameraSpec::parse("gst:libcamerasrc ! video/x-raw,width=1280,height=720").unwrap(),
            CameraSpec::Gst {
                pipeline: "libcamerasrc ! video/x-raw,width=1280,height=720".into()
            }
        );
        assert_eq!(
            CameraSpec::parse("video:a.mp4").unwrap(),
            CameraSpec::Video {
                path: "a.mp4".into(),
                fps: None
            }
        );
        assert_eq!(CameraSpec::parse("sim").unwrap(), CameraSpec::Sim);
        for bad in [
            "",
            "webcam",
            "foo:bar",
            "images:",
            "images:d@-1",
            "v4l2:/dev/video0@12",
            "v4l2:/dev/video0@exposure=-1",
            "v4l2:/dev/video0@gain=x",
            "gst:",
            "rtsp://",
        ] {
            let e = CameraSpec::parse(bad).unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Config, "{bad}");
        }
    }
}
