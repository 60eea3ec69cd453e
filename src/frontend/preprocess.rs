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
