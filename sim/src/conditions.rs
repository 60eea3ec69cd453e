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
    /// Auto-exposure steps: every [`EXPOSURE_STEP_S`] the camera's gain jumps to a new level in
    /// [`EXPOSURE_RANGE`] (a sequence-level setting; see [`Self::exposure_at`]).
    pub exposure_steps: bool,
    /// Fraction of frames the camera drops (never delivered), 0–0.5 (see [`Self::dropped`]).
    pub dropped_fraction: f64,
    /// The gain of this frame (1 = as rendered): what [`apply`] multiplies by; set per frame
    /// from [`Self::exposure_at`].
    pub exposure_gain: f64,
}

/// Time between auto-exposure steps, s.
pub const EXPOSURE_STEP_S: f64 = 2.0;
/// The gains an exposure step jumps between.
pub const EXPOSURE_RANGE: (f64, f64) = (0.6, 1.5);

impl Default for ImageConditions {
    fn default() -> Self {
        Self {
            lighting: Lighting::Noon,
            snr_db: None,
            blur_px: 0.0,
            exposure_steps: false,
            dropped_fraction: 0.0,
            exposure_gain: 1.0,
        }
    }
}

impl ImageConditions {
    /// The exposure gain at `t_us` of a flight seeded `seed`: 1 without exposure steps, else the
    /// level of the current [`EXPOSURE_STEP_S`] segment (the first segment at 1).
    pub fn exposure_at(&self, seed: u64, t_us: u64) -> f64 {
        let k = (t_us as f64 * 1e-6 / EXPOSURE_STEP_S) as u64;
        if !self.exposure_steps || k == 0 {
            return 1.0;
        }
        let mut r = crate::rng::SplitMix64::new(seed ^ 0xE7F0_5E75 ^ k.wrapping_mul(0x2545_F491));
        r.range(EXPOSURE_RANGE.0, EXPOSURE_RANGE.1)
    }

    /// Whether the camera drops the frame captured at `t_us` of a flight seeded `seed`.
    pub fn dropped(&self, seed: u64, t_us: u64) -> bool {
        if self.dropped_fraction <= 0.0 {
            return false;
        }
        let mut r =
            crate::rng::SplitMix64::new(seed ^ 0xD209_F4A3 ^ t_us.wrapping_mul(0x9E37_79B9));
        r.uniform() < self.dropped_fraction
    }
}

/// Reusable buffers for [`apply`]: the float image and the shading map (built once per image size
/// and lighting).
#[derive(Default)]
pub struct ConditionBuffers {
    float: Mat,
    grad: Mat,
    grad_key: Option<(i32, i32, Lighting)>,
    tmp: Mat,
    noise: Mat,
}

/// Applies the conditions to `img` (8-bit gray) in place; `seed` draws the noise.
///
/// # Errors
/// OpenCV errors, invalid values.
pub fn apply(
    c: &ImageConditions,
    img: &mut Mat,
    seed: u64,
    buf: &mut ConditionBuffers,
) -> Result<(), SimError> {
    if c.lighting == Lighting::Noon
        && c.snr_db.is_none()
        && c.blur_px <= 0.0
        && c.exposure_gain == 1.0
    {
        return Ok(());
    }
    if !(c.exposure_gain > 0.0 && c.exposure_gain.is_finite()) {
        return Err(SimError::Invalid(format!(
            "exposure gain must be positive, got {}",
            c.exposure_gain
        )));
    }
    let scratch = &mut buf.float;
    let (alt_deg, az_deg) = c.lighting.sun_deg();
    let alt = alt_deg.to_radians();
    // direct sun scales with sin(altitude); sky light keeps a floor; low sun lowers contrast
    let gain = (0.35 + 0.65 * alt.sin()) * c.exposure_gain;
    let contrast = 0.6 + 0.4 * alt.sin();
    let mean = cvcore::mean(img, &cvcore::no_array())?[0];
    // I' = gain·(mean + contrast·(I − mean))
    img.convert_to(
        scratch,
        CV_32F,
        gain * contrast,
        gain * mean * (1.0 - contrast),
    )?;
    // shading gradient across the image towards the sun's azimuth, stronger for a low sun
    let shade = 0.25 * alt.cos();
    if shade > 1e-6 {
        let (w, h) = (scratch.cols(), scratch.rows());
        if buf.grad_key != Some((w, h, c.lighting)) {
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
            buf.grad = grad;
            buf.grad_key = Some((w, h, c.lighting));
        }
        cvcore::multiply(scratch, &buf.grad, &mut buf.tmp, 1.0, -1)?;
        std::mem::swap(scratch, &mut buf.tmp);
    }
    if c.blur_px > 0.0 {
        imgproc::gaussian_blur(
            scratch,
            &mut buf.tmp,
            Size::new(0, 0),
            c.blur_px,
            c.blur_px,
            cvcore::BORDER_REFLECT_101,
        )?;
        std::mem::swap(scratch, &mut buf.tmp);
    }
    if let Some(snr) = c.snr_db {
        if !snr.is_finite() {
            return Err(SimError::Invalid(format!(
                "snr_db must be finite, got {snr}"
            )));
        }
        // signal power mean(I²) = mean² + variance
        let mut m = opencv::core::Vector::<f64>::new();
        let mut sd = opencv::core::Vector::<f64>::new();
        cvcore::mean_std_dev(scratch, &mut m, &mut sd, &cvcore::no_array())?;
        let power = m.get(0)?.powi(2) + sd.get(0)?.powi(2);
        let sigma = (power / 10f64.powf(snr / 10.0)).sqrt();
        if buf.noise.size()? != scratch.size()? {
            buf.noise = Mat::new_rows_cols_with_default(
                scratch.rows(),
                scratch.cols(),
                CV_32F,
                Scalar::all(0.0),
            )?;
        }
        let mut rng = cvcore::RNG::new(seed | 1)?;
        rng.fill(
            &mut buf.noise,
            cvcore::RNG_NORMAL,
            &Scalar::all(0.0),
            &Scalar::all(sigma),
            false,
        )?;
        cvcore::add(scratch, &buf.noise, &mut buf.tmp, &cvcore::no_array(), -1)?;
        std::mem::swap(scratch, &mut buf.tmp);
    }
    scratch.convert_to(img, CV_8U, 1.0, 0.0)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exposure_steps_and_dropped_frames_are_seeded_and_bounded() {
        let c = ImageConditions {
            exposure_steps: true,
            dropped_fraction: 0.1,
            ..ImageConditions::default()
        };
        // the first segment is as rendered; later ones step within the range, constant inside
        assert_eq!(c.exposure_at(7, 1_000_000), 1.0);
        let g = c.exposure_at(7, 2_500_000);
        assert!((EXPOSURE_RANGE.0..EXPOSURE_RANGE.1).contains(&g));
        assert_eq!(g, c.exposure_at(7, 3_900_000));
        assert_ne!(g, c.exposure_at(7, 4_100_000));
        assert_eq!(ImageConditions::default().exposure_at(7, 9_000_000), 1.0);
        // about the fraction asked for, the same for the same seed
        let n = (0..10_000u64).filter(|k| c.dropped(3, k * 250_000)).count();
        assert!((800..1200).contains(&n), "{n} of 10000 dropped");
        assert_eq!(c.dropped(3, 750_000), c.dropped(3, 750_000));
        assert!(!(0..1000u64).any(|k| ImageConditions::default().dropped(3, k * 250_000)));
        // a darker exposure darkens the image
        let mut a = flat(128.0);
        let mut b = flat(128.0);
        let mut buf = ConditionBuffers::default();
        let dark = ImageConditions {
            exposure_gain: 0.6,
            ..ImageConditions::default()
        };
        apply(&dark, &mut b, 1, &mut buf).expect("apply");
        apply(&ImageConditions::default(), &mut a, 1, &mut buf).expect("apply");
        let (ma, mb) = (
            cvcore::mean(&a, &cvcore::no_array()).expect("mean")[0],
            cvcore::mean(&b, &cvcore::no_array()).expect("mean")[0],
        );
        assert!((mb / ma - 0.6).abs() < 0.02, "{mb} / {ma}");
    }

    fn flat(v: f64) -> Mat {
        let mut m = Mat::new_rows_cols_with_default(200, 300, CV_8U, Scalar::all(v)).expect("mat");
        // a pattern so contrast is defined
        for r in 0..200 {
            for c in 0..300 {
                *m.at_2d_mut::<u8>(r, c).expect("px") =
                    (v + 40.0 * (((r / 10 + c / 10) % 2) as f64 - 0.5)) as u8;
            }
        }
        m
    }

    fn mean_std(m: &Mat) -> (f64, f64) {
        let mut mean = opencv::core::Vector::<f64>::new();
        let mut std = opencv::core::Vector::<f64>::new();
        cvcore::mean_std_dev(m, &mut mean, &mut std, &cvcore::no_array()).expect("stats");
        (mean.get(0).expect("m"), std.get(0).expect("s"))
    }

    #[test]
    fn low_sun_is_darker_and_flatter_than_noon() {
        let mut scratch = ConditionBuffers::default();
        let mut out = Vec::new();
        for l in ALL_LIGHTING {
            let mut img = flat(128.0);
            apply(
                &ImageConditions {
                    lighting: l,
                    snr_db: None,
                    blur_px: 0.0,
                    ..ImageConditions::default()
                },
                &mut img,
                1,
                &mut scratch,
            )
            .expect("apply");
            out.push((l, mean_std(&img)));
        }
        let noon = out[0].1;
        for (l, (m, s)) in &out[1..] {
            assert!(
                *m < noon.0 && *s < noon.1,
                "{l:?}: mean {m} std {s} vs noon {noon:?}"
            );
        }
        assert!(Lighting::parse("pre-sunset").is_ok() && Lighting::parse("dusk").is_err());
    }

    #[test]
    fn delivered_snr_matches_the_request() {
        let mut scratch = ConditionBuffers::default();
        for snr in [5.0, 10.0, 20.0, 40.0] {
            let clean = flat(128.0);
            let mut noisy = clean.clone();
            apply(
                &ImageConditions {
                    lighting: Lighting::Noon,
                    snr_db: Some(snr),
                    blur_px: 0.0,
                    ..ImageConditions::default()
                },
                &mut noisy,
                9,
                &mut scratch,
            )
            .expect("apply");
            let (mut a, mut b) = (Mat::default(), Mat::default());
            clean.convert_to(&mut a, CV_32F, 1.0, 0.0).expect("f");
            noisy.convert_to(&mut b, CV_32F, 1.0, 0.0).expect("f");
            let mut d = Mat::default();
            cvcore::subtract(&b, &a, &mut d, &cvcore::no_array(), -1).expect("sub");
            let (_, sn) = mean_std(&d);
            let mut sq = Mat::default();
            cvcore::multiply(&a, &a, &mut sq, 1.0, -1).expect("sq");
            let p = cvcore::mean(&sq, &cvcore::no_array()).expect("mean")[0];
            let got = 10.0 * (p / (sn * sn)).log10();
            if snr < 10.0 {
                // at 5 dB the noise σ is ~0.56× the RMS signal: 8-bit clipping at 0 and 255 cuts
                // the tails, so the delivered SNR can only be higher than asked (measured 5.7 dB)
                assert!(
                    got >= snr && got - snr < 1.0,
                    "asked {snr} dB, got {got:.2} dB"
                );
            } else {
                // 8-bit rounding adds ~0.29 gray levels of noise: it matters only near 40 dB
                let tol = if snr >= 40.0 { 2.5 } else { 0.5 };
                assert!((got - snr).abs() < tol, "asked {snr} dB, got {got:.2} dB");
            }
        }
    }
}
