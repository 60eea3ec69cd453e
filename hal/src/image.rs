//! Image files read safely: the size is read from the header and capped before anything is
//! decoded (a 431 kB PNG can claim 20 000 × 20 000 pixels), and a JPEG or PNG that is cut short
//! is an error, not a picture with a grey bottom (OpenCV decodes what is there and only warns).

use crate::{ErrorKind, HalError, HalResult};
use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use std::path::{Path, PathBuf};

/// The largest image decoded, pixels (e.g. 12 000 × 8 000).
pub const MAX_IMAGE_PIXELS: u64 = 100_000_000;
/// The largest image file read, bytes.
pub const MAX_IMAGE_BYTES: u64 = 256 << 20;
/// The longest side of an image, px (what a 16-bit size field holds).
pub const MAX_SIDE_PX: u32 = 65_535;

fn invalid(what: &str, msg: impl std::fmt::Display) -> HalError {
    HalError::new(ErrorKind::InvalidData, format!("{what}: {msg}"))
}

/// Width and height from an image's header, without decoding it.
pub fn dims(bytes: &[u8]) -> Option<(u64, u64)> {
    imagesize::blob_size(bytes)
        .ok()
        .map(|s| (s.width as u64, s.height as u64))
}

/// A JPEG ends with its EOI marker (FF D9; a few padding bytes after it are tolerated), a PNG
/// with its IEND chunk. Other formats are not checked.
pub fn is_complete(bytes: &[u8]) -> bool {
    if bytes.starts_with(&[0xFF, 0xD8]) {
        let tail = &bytes[bytes.len().saturating_sub(64)..];
        return tail.windows(2).any(|w| w == [0xFF, 0xD9]);
    }
    if bytes.starts_with(&[0x89, b'P', b'N', b'G']) {
        let tail = &bytes[bytes.len().saturating_sub(12)..];
        return tail.windows(4).any(|w| w == b"IEND");
    }
    true
}

/// Decodes image bytes (`flags`: OpenCV's IMREAD_COLOR / IMREAD_GRAYSCALE) after the checks:
/// a readable header, at most [`MAX_IMAGE_PIXELS`], not cut short.
///
/// The pixels are returned as stored, whatever a JPEG's EXIF orientation says
/// (`IMREAD_IGNORE_ORIENTATION` is always added): the stored axes are the sensor's, the ones its
/// focal-plane resolution, principal point and a logged heading (image up) refer to, and the
/// header's size is the stored one, so the decoded size can be checked against it. Turning the
/// pixels for display would swap the image's axes against all of these.
///
/// # Errors
/// `InvalidData` naming `what` and the reason.
pub fn decode(bytes: &[u8], flags: i32, what: &str) -> HalResult<Mat> {
    decode_with(bytes, flags, what, &mut WideGain::default())
}

/// [`decode`], with a wide image's samples mapped to 8 bits by `gain` (held along a sequence;
/// [`decode`] maps each image on its own).
///
/// # Errors
/// As [`decode`].
pub fn decode_with(bytes: &[u8], flags: i32, what: &str, gain: &mut WideGain) -> HalResult<Mat> {
    // IMREAD_UNCHANGED (−1) never turns the pixels and stays −1; the other modes keep a 16-bit
    // or float image's samples (OpenCV would otherwise keep only a 16-bit sample's top byte:
    // a radiometric thermal frame's few hundred counts of scene become one or two grey levels)
    let unchanged = flags < 0;
    let flags = if unchanged {
        flags
    } else {
        flags | opencv::imgcodecs::IMREAD_ANYDEPTH
    } | opencv::imgcodecs::IMREAD_IGNORE_ORIENTATION;
    let (w, h) =
        dims(bytes).ok_or_else(|| invalid(what, "not a decodable image (no readable header)"))?;
    if w == 0 || h == 0 || w.saturating_mul(h) > MAX_IMAGE_PIXELS {
        return Err(invalid(
            what,
            format!("{w}×{h} pixels: beyond the {MAX_IMAGE_PIXELS} vouch decodes"),
        ));
    }
    if !is_complete(bytes) {
        return Err(invalid(what, "the file is cut short (truncated)"));
    }
    let v = Vector::<u8>::from_slice(bytes);
    let m = opencv::imgcodecs::imdecode(&v, flags).map_err(|e| invalid(what, e))?;
    if m.empty() {
        return Err(invalid(what, "not a decodable image"));
    }
    if m.cols() as u64 != w || m.rows() as u64 != h {
        return Err(invalid(
            what,
            format!("header says {w}×{h}, decoded {}×{}", m.cols(), m.rows()),
        ));
    }
    if unchanged || m.depth() == opencv::core::CV_8U {
        return Ok(m);
    }
    gain.map(&m).map_err(|e| invalid(what, e))
}

/// The fraction of a wide image's samples at each end of the range a [`WideGain`] is fitted to.
pub const WIDE_CLIP_FRACTION: f64 = 0.01;
/// At most this many samples are sorted to find a wide image's quantiles (a strided subset).
const WIDE_SAMPLES: usize = 200_000;
/// A [`WideGain`]'s window is the range it is fitted to widened by this fraction of it each
/// side (the range then spans half of the 256 grey levels).
const WIDE_MARGIN: f64 = 0.5;
/// A frame whose range is less than this fraction of the held window fits a new one (it would
/// keep fewer than ~75 grey levels).
const WIDE_MIN_FILL: f64 = 0.3;
/// A frame with more than this fraction of its samples outside the held window fits a new one.
const WIDE_MAX_OUTSIDE: f64 = 0.05;
/// The narrowest window of a 16-bit image, counts (at most 4 grey levels per count).
const WIDE_MIN_WINDOW_COUNTS: f64 = 64.0;

/// How the samples of images wider than 8 bits (a 16-bit radiometric thermal frame, a 16-bit
/// PNG, a float TIFF) become 8 bits, as a thermal camera's own 8-bit output does it, but with
/// the gain held along a sequence: the first frame's [`WIDE_CLIP_FRACTION`] and
/// 1 − [`WIDE_CLIP_FRACTION`] quantiles (all channels together), widened by [`WIDE_MARGIN`] of
/// their span each side, map linearly onto 0–255, and later frames keep that mapping while at
/// most [`WIDE_MAX_OUTSIDE`] of their samples fall outside it (saturated at 0 or 255) and their
/// own range fills at least [`WIDE_MIN_FILL`] of it. A radiometric
/// frame's counts are the scene's temperature, so a held mapping keeps a surface's grey level
/// from frame to frame, as KLT needs (a gain fitted to each frame on its own changes it whenever
/// the view's hottest or coldest part changes). A frame outside the window fits a new one (one
/// step in brightness, counted). A 16-bit window is at least [`WIDE_MIN_WINDOW_COUNTS`] wide, so
/// a flat frame's noise stays a few grey levels (the front end calls it featureless); a float
/// frame with no spread goes through the held window, or becomes uniform grey (128) when there
/// is none. Non-finite samples become 0. 8-bit images pass unchanged.
#[derive(Debug, Default, Clone)]
pub struct WideGain {
    window: Option<(f64, f64)>,
    wide: u64,
    fits: u64,
}

impl WideGain {
    /// Frames mapped from wider than 8 bits so far.
    pub fn wide_frames(&self) -> u64 {
        self.wide
    }

    /// How many times a window was fitted (the first wide frame's included).
    pub fn fits(&self) -> u64 {
        self.fits
    }

    /// `m` in 8 bits (unchanged when it already is).
    ///
    /// # Errors
    /// OpenCV failures, or a wide image without a finite sample.
    pub fn map(&mut self, m: &Mat) -> Result<Mat, String> {
        let depth = m.depth();
        if depth == opencv::core::CV_8U {
            return m.try_clone().map_err(|e| e.to_string());
        }
        // 16-bit samples are read as they are (no float copy of a large frame); other depths
        // through 32-bit float, their non-finite samples set to the lowest finite value (so
        // they map to 0 whatever the platform's conversion makes of NaN and infinity)
        let wide16 = depth == opencv::core::CV_16U;
        let owned;
        let src: &Mat = if wide16 && m.is_continuous() {
            m
        } else {
            owned = if wide16 {
                // a copy is continuous
                m.try_clone().map_err(|e| e.to_string())?
            } else {
                let mut f = Mat::default();
                m.convert_to(&mut f, opencv::core::CV_32F, 1.0, 0.0)
                    .map_err(|e| e.to_string())?;
                for b in f
                    .data_bytes_mut()
                    .map_err(|e| e.to_string())?
                    .chunks_exact_mut(4)
                {
                    if !f32::from_ne_bytes([b[0], b[1], b[2], b[3]]).is_finite() {
                        b.copy_from_slice(&f32::MIN.to_ne_bytes());
                    }
                }
                f
            };
            &owned
        };
        let bytes = src.data_bytes().map_err(|e| e.to_string())?;
        let width = if wide16 { 2 } else { 4 };
        // whole pixels, every channel of each (a stride over samples could land on one channel)
        let pixel = width * src.channels().max(1) as usize;
        let stride = (bytes.len() / pixel).div_ceil(WIDE_SAMPLES).max(1);
        let mut v: Vec<f32> = bytes
            .chunks_exact(pixel)
            .step_by(stride)
            .flat_map(|px| px.chunks_exact(width))
            .map(|b| match *b {
                [x, y] => f32::from(u16::from_ne_bytes([x, y])),
                [x, y, z, w] => f32::from_ne_bytes([x, y, z, w]),
                _ => f32::NAN,
            })
            .filter(|x| x.is_finite() && *x > f32::MIN)
            .collect();
        if v.is_empty() {
            return Err("no finite sample in the image".into());
        }
        v.sort_unstable_by(f32::total_cmp);
        let at = |q: f64| f64::from(v[((v.len() - 1) as f64 * q).round() as usize]);
        let (lo, hi) = (at(WIDE_CLIP_FRACTION), at(1.0 - WIDE_CLIP_FRACTION));
        self.wide += 1;
        let span = hi - lo;
        // integer counts: at most 255 / WIDE_MIN_WINDOW_COUNTS grey levels per count, so a flat
        // frame's few counts of noise are not spread over the whole range
        let min_window = if wide16 { WIDE_MIN_WINDOW_COUNTS } else { 0.0 };
        if span > 0.0 || min_window > 0.0 {
            let fits = self.window.is_some_and(|(a, b)| {
                let below = v.partition_point(|&x| f64::from(x) < a);
                let above = v.len() - v.partition_point(|&x| f64::from(x) <= b);
                (below + above) as f64 <= WIDE_MAX_OUTSIDE * v.len() as f64
                    && (span >= WIDE_MIN_FILL * (b - a) || b - a <= min_window)
            });
            if !fits {
                let half = (0.5 * (1.0 + 2.0 * WIDE_MARGIN) * span).max(0.5 * min_window);
                let c = 0.5 * (lo + hi);
                self.window = Some((c - half, c + half));
                self.fits += 1;
            }
        }
        // a float frame with no spread: through the held window, or uniform grey
        let (alpha, beta) = match self.window {
            Some((a, b)) if b > a => {
                let g = 255.0 / (b - a);
                (g, -a * g)
            }
            _ => (0.0, 128.0),
        };
        let mut out = Mat::default();
        src.convert_to(&mut out, opencv::core::CV_8U, alpha, beta)
            .map_err(|e| e.to_string())?;
        Ok(out)
    }
}

/// Reads and decodes an image file ([`decode`]), at most [`MAX_IMAGE_BYTES`].
///
/// # Errors
/// A missing or unreadable file (`NotFound`, …), or `InvalidData` as [`decode`].
pub fn read(path: &Path, flags: i32) -> HalResult<Mat> {
    read_with(path, flags, &mut WideGain::default())
}

/// [`read`], with a wide image's samples mapped to 8 bits by `gain` (held along a sequence).
///
/// # Errors
/// As [`read`].
pub fn read_with(path: &Path, flags: i32, gain: &mut WideGain) -> HalResult<Mat> {
    let what = path.display().to_string();
    if !path.exists() {
        return Err(HalError::new(
            ErrorKind::NotFound,
            format!("{what}: no such file"),
        ));
    }
    let meta = std::fs::metadata(path).map_err(|e| HalError::io(&what, &e))?;
    if meta.len() > MAX_IMAGE_BYTES {
        return Err(invalid(
            &what,
            format!(
                "{} bytes: beyond the {MAX_IMAGE_BYTES} vouch reads",
                meta.len()
            ),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| HalError::io(&what, &e))?;
    decode_with(&bytes, flags, &what, gain)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png(w: i32, h: i32) -> Vec<u8> {
        let m = Mat::new_rows_cols_with_default(h, w, opencv::core::CV_8UC1, 128.0.into())
            .expect("mat");
        let mut out = Vector::<u8>::new();
        opencv::imgcodecs::imencode(".png", &m, &mut out, &Vector::new()).expect("png");
        out.to_vec()
    }

    #[test]
    fn headers_are_checked_before_decoding() {
        let good = png(64, 48);
        let m = decode(&good, opencv::imgcodecs::IMREAD_GRAYSCALE, "a.png").expect("decodes");
        assert_eq!((m.cols(), m.rows()), (64, 48));
        // a PNG that claims 20 000 × 20 000: the IHDR width and height fields rewritten
        let mut huge = good.clone();
        huge[16..20].copy_from_slice(&20_000u32.to_be_bytes());
        huge[20..24].copy_from_slice(&20_000u32.to_be_bytes());
        let e = decode(&huge, opencv::imgcodecs::IMREAD_GRAYSCALE, "huge.png")
            .expect_err("too big")
            .to_string();
        assert!(e.contains("20000×20000"), "{e}");
        // cut short
        let cut = &good[..good.len() - 20];
        let e = decode(cut, opencv::imgcodecs::IMREAD_GRAYSCALE, "cut.png")
            .expect_err("truncated")
            .to_string();
        assert!(e.contains("cut short"), "{e}");
        assert!(decode(b"not an image", 0, "x").is_err());
    }

    /// A 16-bit frame: a ramp of `span` counts from `base` across 200 columns, plus `patch`
    /// counts on its first `cols` columns of every row.
    fn wide_cols(base: f64, span: f64, patch: f64, cols: i32) -> Mat {
        let mut m = Mat::new_rows_cols_with_default(50, 200, opencv::core::CV_16UC1, 0.0.into())
            .expect("mat");
        for r in 0..50 {
            for c in 0..200 {
                let v = base + span * f64::from(c) / 199.0 + if c < cols { patch } else { 0.0 };
                *m.at_2d_mut::<u16>(r, c).expect("px") = v.round() as u16;
            }
        }
        m
    }

    /// [`wide_cols`] with the patch on the first 10 columns (5 % of the samples).
    fn wide(base: f64, span: f64, patch: f64) -> Mat {
        wide_cols(base, span, patch, 10)
    }

    fn px(m: &Mat, c: i32) -> u8 {
        *m.at_2d::<u8>(25, c).expect("px")
    }

    #[test]
    fn sixteen_bit_frames_keep_their_contrast_and_a_held_gain() {
        // decoded from a 16-bit PNG: OpenCV alone would keep the top byte (30 000–31 000 → 117–121)
        let mut png = Vector::<u8>::new();
        opencv::imgcodecs::imencode(
            ".png",
            &wide(30_000.0, 1_000.0, 0.0),
            &mut png,
            &Vector::new(),
        )
        .expect("png");
        let m =
            decode(png.as_slice(), opencv::imgcodecs::IMREAD_GRAYSCALE, "t.png").expect("decodes");
        assert_eq!(m.depth(), opencv::core::CV_8U);
        // the range spans half the grey levels, centred (the window's margins)
        let (lo, hi) = (px(&m, 2), px(&m, 197));
        assert!(
            (60..=68).contains(&lo) && (187..=195).contains(&hi),
            "{lo}..{hi}"
        );
        let mut g = WideGain::default();
        let a = g.map(&wide(30_000.0, 1_000.0, 0.0)).expect("a");
        // the window is 29 500–31 500; the next frame sees a warm patch beyond the first frame's
        // range, inside the window: the same counts stay the same grey level
        let b = g.map(&wide(30_000.0, 1_000.0, 1_200.0)).expect("b");
        assert_eq!((g.wide_frames(), g.fits()), (2, 1));
        assert_eq!(px(&a, 100), px(&b, 100));
        assert_eq!(px(&a, 150), px(&b, 150));
        assert!(px(&b, 5) > px(&a, 5) + 100);
        // a hot patch beyond the window on 4 % of the samples: kept (saturated there) ...
        let h = g
            .map(&wide_cols(30_000.0, 1_000.0, 3_000.0, 8))
            .expect("4 %");
        assert_eq!((g.fits(), px(&h, 3), px(&h, 100)), (1, 255, px(&a, 100)));
        // ... on 6 %: a new window
        let _ = g
            .map(&wide_cols(30_000.0, 1_000.0, 3_000.0, 12))
            .expect("6 %");
        assert_eq!(g.fits(), 2);
        // a frame far outside the window fits a new one
        let c = g.map(&wide(40_000.0, 1_000.0, 0.0)).expect("c");
        assert_eq!(g.fits(), 3);
        assert_eq!((px(&c, 2), px(&c, 197)), (lo, hi));
        // so does one whose range is a small part of it
        let _ = g.map(&wide(40_400.0, 100.0, 0.0)).expect("d");
        assert_eq!(g.fits(), 4);
        // a flat frame's 6 counts of noise: at most 4 grey levels per count (the window's
        // narrowest, 64 counts), not the whole range
        let n = g.map(&wide(35_000.0, 6.0, 0.0)).expect("noise");
        assert_eq!(g.fits(), 5);
        let spread = px(&n, 199) - px(&n, 0);
        assert!((20..=26).contains(&spread), "{spread} grey levels");
        // no spread, inside the held window: through it (the noise frame's grey at the count)
        let u = g.map(&wide(35_000.0, 0.0, 0.0)).expect("u");
        assert_eq!(
            (px(&u, 0), px(&u, 199), g.fits()),
            (px(&n, 0), px(&n, 0), 5)
        );
        // no spread, outside it: a window of its own, centred (mid-grey)
        let u = g.map(&wide(50_000.0, 0.0, 0.0)).expect("u");
        assert_eq!((px(&u, 0), px(&u, 199), g.fits()), (128, 128, 6));
        // 8 bits pass as they are, not counted
        let e = g.map(&png_mat()).expect("8 bit");
        assert_eq!((px(&e, 3), g.wide_frames()), (128, 9));
    }

    /// A colour 16-bit frame's quantiles are of all its channels: a stride over samples that
    /// is a multiple of 3 would read the first channel alone.
    #[test]
    fn every_channel_of_a_colour_frame_is_sampled() {
        // 3000 × 400 px (above the 200 000 samples taken: a stride of 18 samples, 6 pixels),
        // blue at 1 000 counts, green and red ramps over 30 000–31 000: sampled together, the
        // window spans both, so neither saturates (blue alone: green and red at 255)
        let mut m = Mat::new_rows_cols_with_default(400, 3000, opencv::core::CV_16UC3, 0.0.into())
            .expect("mat");
        for r in 0..400 {
            for c in 0..3000 {
                let v = (30_000 + c / 3) as u16;
                *m.at_2d_mut::<opencv::core::Vec3w>(r, c).expect("px") =
                    opencv::core::Vec3w::from([1_000, v, v]);
            }
        }
        let mut g = WideGain::default();
        let out = g.map(&m).expect("maps");
        let p = |c: i32| *out.at_2d::<opencv::core::Vec3b>(200, c).expect("px");
        let (b, g1, r1) = (p(1500)[0], p(2999)[1], p(2999)[2]);
        assert!(
            b > 0 && g1 < 255 && r1 < 255,
            "blue {b}, green {g1}, red {r1}"
        );
    }
    fn png_mat() -> Mat {
        Mat::new_rows_cols_with_default(50, 200, opencv::core::CV_8UC1, 128.0.into()).expect("mat")
    }

    #[test]
    fn float_frames_skip_non_finite_samples() {
        let mut m = Mat::new_rows_cols_with_default(10, 10, opencv::core::CV_32FC1, 20.5.into())
            .expect("mat");
        for c in 0..10 {
            *m.at_2d_mut::<f32>(0, c).expect("px") = f32::NAN;
            *m.at_2d_mut::<f32>(9, c).expect("px") = 21.5;
        }
        let mut g = WideGain::default();
        let out = g.map(&m).expect("maps");
        assert_eq!(out.depth(), opencv::core::CV_8U);
        assert!(*out.at_2d::<u8>(9, 0).expect("px") > *out.at_2d::<u8>(5, 0).expect("px"));
        let nan = Mat::new_rows_cols_with_default(4, 4, opencv::core::CV_32FC1, f64::NAN.into())
            .expect("mat");
        let e = g.map(&nan).expect_err("no finite sample");
        assert!(e.contains("no finite sample"), "{e}");
        // NaN and infinity become 0
        assert_eq!(*out.at_2d::<u8>(0, 3).expect("px"), 0);
        let mut inf = m.try_clone().expect("mat");
        *inf.at_2d_mut::<f32>(0, 0).expect("px") = f32::INFINITY;
        *inf.at_2d_mut::<f32>(0, 1).expect("px") = f32::NEG_INFINITY;
        let o = g.map(&inf).expect("maps");
        assert_eq!(
            (
                *o.at_2d::<u8>(0, 0).expect("px"),
                *o.at_2d::<u8>(0, 1).expect("px")
            ),
            (0, 0)
        );
        // no spread: through the held window (20.5 where it was before), not reset
        let flat = Mat::new_rows_cols_with_default(10, 10, opencv::core::CV_32FC1, 20.5.into())
            .expect("mat");
        let fl = g.map(&flat).expect("flat");
        assert_eq!(
            *fl.at_2d::<u8>(4, 4).expect("px"),
            *out.at_2d::<u8>(5, 0).expect("px")
        );
    }
}

/// The files directly in `dir` whose ending is one of `endings` (case-insensitive, without the
/// dot), sorted by name.
///
/// # Errors
/// The folder cannot be read.
pub fn files_ending(dir: &Path, endings: &[&str]) -> std::io::Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| endings.iter().any(|x| e.eq_ignore_ascii_case(x)))
        })
        .collect();
    v.sort();
    Ok(v)
}
