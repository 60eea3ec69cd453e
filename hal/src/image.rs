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
    // IMREAD_UNCHANGED (−1) never turns the pixels and stays −1
    let flags = flags | opencv::imgcodecs::IMREAD_IGNORE_ORIENTATION;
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
    Ok(m)
}

/// Reads and decodes an image file ([`decode`]), at most [`MAX_IMAGE_BYTES`].
///
/// # Errors
/// A missing or unreadable file (`NotFound`, …), or `InvalidData` as [`decode`].
pub fn read(path: &Path, flags: i32) -> HalResult<Mat> {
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
    decode(&bytes, flags, &what)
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
