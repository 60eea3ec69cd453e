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

/// A parsed camera string (DESIGN.md "Command line").
#[derive(Clone, Debug, PartialEq)]
pub enum CameraSpec {
    /// `v4l2:/dev/video0[@WxH]`.
    V4l2 {
        device: PathBuf,
        size: Option<(u32, u32)>,
    },
    /// `video:FILE[@FPS]` (FPS defaults to the file's own).
    Video { path: PathBuf, fps: Option<f64> },
    /// `images:DIR[@FPS]` (default 10 fps).
    Images { dir: PathBuf, fps: f64 },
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
                    "camera '{s}': {why} (forms: v4l2:/dev/video0[@WxH], video:FILE[@FPS], images:DIR[@FPS], sim)"
                ),
            )
        };
        if s == "sim" {
            return Ok(Self::Sim);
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
                let size = match suffix {
                    None => None,
                    Some(x) => {
                        let (w, h) = x
                            .split_once('x')
                            .ok_or_else(|| bad(&format!("size '{x}' is not WxH")))?;
                        Some((
                            w.parse().map_err(|_| bad("width is not a number"))?,
                            h.parse().map_err(|_| bad("height is not a number"))?,
                        ))
                    }
                };
                Ok(Self::V4l2 {
                    device: path.into(),
                    size,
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
        CameraSpec::V4l2 { device, size } => Box::new(V4l2Camera::open(device, *size)?),
        CameraSpec::Video { path, fps } => Box::new(VideoFile::open(path, *fps)?),
        CameraSpec::Images { dir, fps } => Box::new(ImageFolder::open(dir, *fps)?),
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
        let first = read_gray(&files[0])?;
        Ok(Self {
            size: (first.cols() as u32, first.rows() as u32),
            files,
            next: 0,
            pacer: Pacer::new(fps),
        })
    }
}

fn read_gray(p: &Path) -> HalResult<Mat> {
    crate::image::read(p, opencv::imgcodecs::IMREAD_GRAYSCALE)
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
        let img = read_gray(p)?;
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

/// Pixel formats the V4L2 back end converts to gray.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PixFmt {
    Grey,
    Yuyv,
    Mjpeg,
}

/// A V4L2 camera: mmap streaming with 4 buffers; GREY, YUYV (the Y plane) or MJPEG (decoded to
/// gray); the driver's capture timestamps (CLOCK_MONOTONIC for UVC and most CSI drivers).
pub struct V4l2Camera {
    stream: v4l::io::mmap::Stream<'static>,
    size: (u32, u32),
    fmt: PixFmt,
    name: String,
    _dev: v4l::Device,
}

impl V4l2Camera {
    /// Opens `device`, asks for `size` (or keeps the current size) in GREY, YUYV or MJPEG.
    ///
    /// # Errors
    /// Missing device, permission (video group), busy, or no format this back end converts.
    pub fn open(device: &Path, size: Option<(u32, u32)>) -> HalResult<Self> {
        use v4l::video::Capture;
        let name = device.display().to_string();
        let dev = v4l::Device::with_path(device).map_err(|e| HalError::io(&name, &e))?;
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
                format!("{name}: offers none of GREY, YUYV, MJPG"),
            )
        })?;
        let stream = v4l::io::mmap::Stream::with_buffers(&dev, v4l::buffer::Type::VideoCapture, 4)
            .map_err(|e| HalError::io(&name, &e))?;
        Ok(Self {
            stream,
            size: (got.width, got.height),
            fmt: pf,
            name,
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
        }
        let ts = meta.timestamp;
        Ok(FrameMeta {
            capture_time_us: ts.sec as u64 * 1_000_000 + ts.usec as u64,
            seq: u64::from(meta.sequence),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
                size: Some((1280, 720))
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
        ] {
            let e = CameraSpec::parse(bad).unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Config, "{bad}");
        }
    }
}
