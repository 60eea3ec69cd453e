//! Preprocessing hook applied to each input image before gray conversion.

use opencv::core::Mat;
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// Built-in preprocessing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PreprocessKind {
    /// CLAHE for detectors with absolute thresholds (ORB, SIFT, AKAZE, KAZE, BRISK, FAST); none
    /// for Harris/MEF, whose quality threshold is relative to the strongest corner of the image.
    #[default]
    Auto,
    /// Gray conversion only.
    None,
    /// Global histogram equalisation of the gray image.
    Equalize,
    /// Contrast-limited adaptive histogram equalisation (clip 2, 8×8 tiles): lifts low-contrast
    /// ground (sand, grass, dirt) to where fixed detector thresholds find features.
    Clahe,
}

/// A user-supplied preprocessing step: `src` (BGR or gray, as captured) → `dst` (any type the
/// gray conversion accepts).
pub trait Preprocess: Send {
    /// # Errors
    /// OpenCV errors.
    fn apply(&mut self, src: &Mat, dst: &mut Mat) -> opencv::Result<()>;
}

/// Converts any 1-, 3- or 4-channel 8-bit image to gray into `dst`.
///
/// # Errors
/// OpenCV errors (unsupported type).
pub fn to_gray(src: &Mat, dst: &mut Mat) -> opencv::Result<()> {
    match src.channels() {
        1 => src.copy_to(dst),
        3 => imgproc::cvt_color(src, dst, imgproc::COLOR_BGR2GRAY, 0),
        4 => imgproc::cvt_color(src, dst, imgproc::COLOR_BGRA2GRAY, 0),
        n => Err(opencv::Error::new(
            opencv::core::StsBadArg,
            format!("image has {n} channels; expected 1, 3 or 4"),
        )),
    }
}

/// Applies a built-in gray-level step in place (through `tmp`).
///
/// # Errors
/// OpenCV errors.
pub fn apply_builtin(
    kind: PreprocessKind,
    clahe: &mut Option<opencv::core::Ptr<imgproc::CLAHE>>,
    gray: &mut Mat,
    tmp: &mut Mat,
) -> opencv::Result<()> {
    match kind {
        PreprocessKind::None | PreprocessKind::Auto => Ok(()),
        PreprocessKind::Clahe => {
            if clahe.is_none() {
                *clahe = Some(imgproc::create_clahe(2.0, opencv::core::Size::new(8, 8))?);
            }
            if let Some(c) = clahe.as_mut() {
                c.apply(gray, tmp)?;
                std::mem::swap(gray, tmp);
            }
            Ok(())
        }
        PreprocessKind::Equalize => {
            imgproc::equalize_hist(gray, tmp)?;
            std::mem::swap(gray, tmp);
            Ok(())
        }
    }
}

/// The fraction of a gray image's pixels [`stretch_contrast`] saturates at each end.
pub const STRETCH_CLIP_FRACTION: f64 = 0.01;
/// [`stretch_contrast`]'s narrowest range, grey levels: a gain of at most 255 / 8, so an
/// image that is two or three levels of noise is not turned into salt and pepper.
pub const STRETCH_MIN_SPAN: f64 = 8.0;

/// A gray 8-bit image's contrast stretched linearly so its [`STRETCH_CLIP_FRACTION`] and
/// 1 − [`STRETCH_CLIP_FRACTION`] quantiles become 0 and 255, into `dst` (a global, monotonic
/// map: unlike CLAHE it keeps every region's relative grey levels, and an image already spread
/// over the range is left nearly as it is), the gain at most 255 / [`STRETCH_MIN_SPAN`]. An
/// image with less than one grey level between the quantiles, or not gray 8-bit, is copied.
///
/// # Errors
/// OpenCV errors.
pub fn stretch_contrast(src: &Mat, dst: &mut Mat) -> opencv::Result<()> {
    if src.typ() != opencv::core::CV_8UC1 || src.empty() {
        return src.copy_to(dst);
    }
    let owned;
    let c = if src.is_continuous() {
        src
    } else {
        owned = src.try_clone()?;
        &owned
    };
    let mut hist = [0u64; 256];
    for &b in c.data_bytes()? {
        hist[usize::from(b)] += 1;
    }
    let n: u64 = hist.iter().sum();
    let quantile = |f: f64| {
        let t = (n as f64 * f) as u64;
        let mut acc = 0;
        for (i, h) in hist.iter().enumerate() {
            acc += h;
            if acc > t {
                return i as f64;
            }
        }
        255.0
    };
    let (lo, hi) = (
        quantile(STRETCH_CLIP_FRACTION),
        quantile(1.0 - STRETCH_CLIP_FRACTION),
    );
    if hi - lo < 1.0 {
        return src.copy_to(dst);
    }
    let g = 255.0 / (hi - lo).max(STRETCH_MIN_SPAN);
    src.convert_to(dst, opencv::core::CV_8U, g, -lo * g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_low_contrast_image_is_stretched_to_the_range() {
        // a ramp over 20 grey levels (100–119) across 200 columns
        let mut m = Mat::new_rows_cols_with_default(20, 200, opencv::core::CV_8UC1, 0.0.into())
            .expect("mat");
        for r in 0..20 {
            for c in 0..200 {
                *m.at_2d_mut::<u8>(r, c).expect("px") = 100 + (c / 10) as u8;
            }
        }
        let mut out = Mat::default();
        stretch_contrast(&m, &mut out).expect("stretch");
        let px = |c: i32| *out.at_2d::<u8>(5, c).expect("px");
        assert_eq!((px(0), px(199)), (0, 255));
        // monotonic, each level apart
        assert!((1..200).all(|c| px(c) >= px(c - 1)));
        assert!(px(105) > px(95) + 10);
        // two grey levels of noise (100 and 102): at most the narrowest range's gain
        for r in 0..20 {
            for c in 0..200 {
                *m.at_2d_mut::<u8>(r, c).expect("px") = if (r + c) % 2 == 0 { 100 } else { 102 };
            }
        }
        stretch_contrast(&m, &mut out).expect("noise");
        let (a, b) = (
            *out.at_2d::<u8>(0, 0).expect("px"),
            *out.at_2d::<u8>(0, 1).expect("px"),
        );
        assert_eq!((a, b), (0, 64), "{a} {b}");
        // uniform: copied
        let u =
            Mat::new_rows_cols_with_default(8, 8, opencv::core::CV_8UC1, 77.0.into()).expect("mat");
        stretch_contrast(&u, &mut out).expect("uniform");
        assert_eq!(*out.at_2d::<u8>(3, 3).expect("px"), 77);
    }
}
