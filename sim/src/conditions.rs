//! Image conditions (thesis section 2.2.8): the five lighting presets as illumination and
//! contrast changes with a shading gradient from the sun's azimuth, additive Gaussian noise at a
//! given SNR, and Gaussian blur.

use crate::SimError;
use opencv::core::{self as cvcore, Mat, Scalar, Size, CV_32F, CV_8U};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

/// Lighting presets, by sun altitude/azimuth as in the thesis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Lighting {
    /// Sun altitude 90°, azimuth 180° (ideal).
    #[default]
    Noon,
    /// Altitude 0°, azimuth 360°.
    Sunrise,
    /// Altitude 0°, azimuth 180°.
    Sunset,
    /// Altitude 40°, azimuth 270°.
    Morning,
    /// Altitude 40°, azimuth 220°.
    PreSunset,
}

pub const ALL_LIGHTING: [Lighting; 5] = [
    Lighting::Noon,
    Lighting::Sunrise,
    Lighting::Sunset,
    Lighting::Morning,
    Lighting::PreSunset,
];

impl Lighting {
    /// Sun altitude and azimuth, degrees.
    pub fn sun_deg(&self) -> (f64, f64) {
        match self {
            Lighting::Noon => (90.0, 180.0),
            Lighting::Sunrise => (0.0, 360.0),
            Lighting::Sunset => (0.0, 180.0),
            Lighting::Morning => (40.0, 270.0),
            Lighting::PreSunset => (40.0, 220.0),
        }
    }
    pub fn as_str(&self) -> &'static str {
        match self {
            Lighting::Noon => "noon",
            Lighting::Sunrise => "sunrise",
            Lighting::Sunset => "sunset",
            Lighting::Morning => "morning",
            Lighting::PreSunset => "pre_sunset",
        }
    }
    /// # Errors
    /// An unknown name (the message lists the presets).
    pub fn parse(s: &str) -> Result<Self, String> {
        ALL_LIGHTING
            .iter()
            .copied()
            .find(|l| l.as_str() == s.replace('-', "_"))
            .ok_or_else(|| {
                format!(
                    "unknown lighting '{s}'; presets: noon, sunrise, sunset, morning, pre_sunset"
                )
            })
    }
}

/// What happens to a rendered frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageConditions {
    pub lighting: Lighting,
    /// Signal-to-noise ratio of additive Gaussian noise, dB (signal power = mean of I²); none
    /// when absent.
    pub snr_db: Option<f64>,
    /// Gaussian blur standard deviation, px; 0 = none.
    pub blur_px: f64,
}

impl Default for ImageConditions {
    fn default() -> Self {
        Self {
            lighting: Lighting::Noon,
            snr_db: None,
            blur_px: 0.0,
        }
    }
}

/// Applies the conditions to `img` (8-bit gray) in place; `seed` draws the noise.
///
/// # Errors
/// OpenCV errors, invalid values.
pub fn apply(
    c: &ImageConditions,
    img: &mut Mat,
    seed: u64,
    scratch: &mut Mat,
) -> Result<(), SimError> {
    let (alt_deg, az_deg) = c.lighting.sun_deg();
    let alt = alt_deg.to_radians();
    // direct sun scales with sin(altitude); sky light keeps a floor; low sun lowers contrast
    let gain = 0.35 + 0.65 * alt.sin();
    let contrast = 0.6 + 0.4 * alt.sin();
    let mean = cvcore::mean(img, &cvcore::no_array())?[0];
    let mut f = Mat::default();
    img.convert_to(&mut f, CV_32F, 1.0, 0.0)?;
    // I' = gain·(mean + contrast·(I − mean))
    f.convert_to(
        scratch,
        CV_32F,
        gain * contrast,
        gain * mean * (1.0 - contrast),
    )?;
    // shading gradient across the image towards the sun's azimuth, stronger for a low sun
    let shade = 0.25 * alt.cos();
    if shade > 1e-6 {
        let (w, h) = (scratch.cols(), scratch.rows());
        let az = az_deg.to_radians();
        // image-up = north, image-right = east
        let (dx, dy) = (az.sin(), -az.cos());
        let mut grad = Mat::new_rows_cols_with_default(h, w, CV_32F, Scalar::all(0.0))?;
        let (cx, cy) = (f64::from(w) / 2.0, f64::from(h) / 2.0);
        let norm = cx.hypot(cy);
        for r in 0..h {
            let row = grad.at_row_mut::<f32>(r)?;
            for (col, v) in row.iter_mut().enumerate() {
                let t = ((col as f64 - cx) * dx + (f64::from(r) - cy) * dy) / norm;
                *v = (1.0 + shade * t) as f32;
            }
        }
        let mut out = Mat::default();
        cvcore::multiply(scratch, &grad, &mut out, 1.0, -1)?;
        *scratch = out;
    }
    if c.blur_px > 0.0 {
        let mut out = Mat::default();
        imgproc::gaussian_blur(
            scratch,
            &mut out,
            Size::new(0, 0),
            c.blur_px,
            c.blur_px,
            cvcore::BORDER_REFLECT_101,
        )?;
        *scratch = out;
    }
    if let Some(snr) = c.snr_db {
        if !snr.is_finite() {
            return Err(SimError::Invalid(format!(
                "snr_db must be finite, got {snr}"
            )));
        }
        let mut sq = Mat::default();
        cvcore::multiply(scratch, scratch, &mut sq, 1.0, -1)?;
        let power = cvcore::mean(&sq, &cvcore::no_array())?[0];
        let sigma = (power / 10f64.powf(snr / 10.0)).sqrt();
        let mut noise = Mat::new_rows_cols_with_default(
            scratch.rows(),
            scratch.cols(),
            CV_32F,
            Scalar::all(0.0),
        )?;
        let mut rng = cvcore::RNG::new(seed | 1)?;
        rng.fill(
            &mut noise,
            cvcore::RNG_NORMAL,
            &Scalar::all(0.0),
            &Scalar::all(sigma),
            false,
        )?;
        let mut out = Mat::default();
        cvcore::add(scratch, &noise, &mut out, &cvcore::no_array(), -1)?;
        *scratch = out;
    }
    scratch.convert_to(img, CV_8U, 1.0, 0.0)?;
    Ok(())
}
