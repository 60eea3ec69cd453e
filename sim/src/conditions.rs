//! Image conditions (thesis section 2.2.8): the five lighting presets as illumination and
//! contrast changes with a shading gradient from the sun's azimuth, additive Gaussian noise at a
//! given SNR, and Gaussian blur.

use crate::SimError;
use opencv::core::{self as cvcore, Mat, Size, CV_8U};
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
    /// Water between the camera and the floor: the attenuation coefficient β, 1/m (0 = clear
    /// air; a clear pool 0.1–0.3, coastal water 0.5–2). Applied with the scene's geometry by
    /// [`crate::Renderer::apply_water`], not by [`apply`].
    pub turbidity_per_m: f64,
    /// Caustics on the floor, their amplitude (0 = none; 0.3 a sunny pool, peaks ≈ 3× the mean
    /// light): sunlight focused by surface waves into a moving pattern, applied with
    /// [`Self::turbidity_per_m`] by [`crate::Renderer::apply_water`].
    pub caustics: f64,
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
            turbidity_per_m: 0.0,
            caustics: 0.0,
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

/// Reusable buffers for [`apply`]: the blurred frame and the shading map (built once per image
/// size and lighting).
#[derive(Default)]
pub struct ConditionBuffers {
    blurred: Mat,
    grad: Vec<f32>,
    grad_key: Option<(i32, i32, Lighting)>,
    row: Vec<f32>,
}

/// Entries of the noise table: standard-normal quantiles at (i + ½)/N, so a uniform 12-bit index
/// draws a Gaussian value (tails cut at ±3.7σ, where a Gaussian has 2·10⁻⁴ of its mass).
const NOISE_TABLE_BITS: u32 = 12;

/// The standard-normal quantile table, scaled to unit variance exactly (the cut tails would
/// otherwise leave it 0.2 % short).
fn noise_table() -> &'static [f32] {
    static T: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let n = 1usize << NOISE_TABLE_BITS;
        let q: Vec<f64> = (0..n)
            .map(|i| normal_quantile((i as f64 + 0.5) / n as f64))
            .collect();
        let var = q.iter().map(|v| v * v).sum::<f64>() / n as f64;
        q.iter().map(|v| (v / var.sqrt()) as f32).collect()
    })
}

/// The standard normal's quantile function (Acklam's rational approximation, relative error
/// below 1.2·10⁻⁹ on (0, 1)).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Applies the conditions to `img` (8-bit gray) in place; `seed` draws the noise.
///
/// In order: the optics' Gaussian blur (on the 8-bit frame: blur is linear and the shading
/// below varies over the whole image, so blurring first is the same image to within the
/// rounding), the light — I' = gain·(mean + contrast·(I − mean))·shade(x, y) — and the
/// sensor's additive Gaussian noise at the requested SNR (signal power = mean of I'²), rounded
/// and clipped to 8 bits once. The noise is fresh per pixel and frame: 12-bit uniform indices
/// from a seeded SplitMix64 into a table of Gaussian quantiles.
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
    if let Some(snr) = c.snr_db {
        if !snr.is_finite() {
            return Err(SimError::Invalid(format!(
                "snr_db must be finite, got {snr}"
            )));
        }
    }
    if img.typ() != CV_8U || !img.is_continuous() {
        return Err(SimError::Invalid(format!(
            "conditions apply to a continuous 8-bit gray frame, got OpenCV type {}",
            img.typ()
        )));
    }
    let (alt_deg, az_deg) = c.lighting.sun_deg();
    let alt = alt_deg.to_radians();
    // direct sun scales with sin(altitude); sky light keeps a floor; low sun lowers contrast
    let gain = (0.35 + 0.65 * alt.sin()) * c.exposure_gain;
    let contrast = 0.6 + 0.4 * alt.sin();
    let mean = cvcore::mean(img, &cvcore::no_array())?[0];
    // I' = a·I + b, then times the shading
    let (a, b) = (
        (gain * contrast) as f32,
        (gain * mean * (1.0 - contrast)) as f32,
    );
    let blurred = c.blur_px > 0.0;
    if blurred {
        imgproc::gaussian_blur(
            img,
            &mut buf.blurred,
            Size::new(0, 0),
            c.blur_px,
            c.blur_px,
            cvcore::BORDER_REFLECT_101,
        )?;
    }
    let (w, h) = (img.cols(), img.rows());
    // shading gradient across the image towards the sun's azimuth, stronger for a low sun
    let shade = 0.25 * alt.cos();
    let shaded = shade > 1e-6;
    if shaded && buf.grad_key != Some((w, h, c.lighting)) {
        let az = az_deg.to_radians();
        // image-up = north, image-right = east
        let (dx, dy) = (az.sin(), -az.cos());
        let (cx, cy) = (f64::from(w) / 2.0, f64::from(h) / 2.0);
        let norm = cx.hypot(cy);
        buf.grad.clear();
        for r in 0..h {
            for col in 0..w {
                let t = ((f64::from(col) - cx) * dx + (f64::from(r) - cy) * dy) / norm;
                buf.grad.push((1.0 + shade * t) as f32);
            }
        }
        buf.grad_key = Some((w, h, c.lighting));
    }
    let n = (w as usize) * (h as usize);
    let wu = w as usize;
    let src: Option<&[u8]> = if blurred {
        Some(buf.blurred.data_bytes()?)
    } else {
        None
    };
    let dst = img.data_bytes_mut()?;
    if dst.len() != n || src.is_some_and(|s| s.len() != n) || (shaded && buf.grad.len() != n) {
        return Err(SimError::Invalid("frame buffers of unequal size".into()));
    }
    // one row of I' at a time (the frame is read before it is written: in place without blur)
    let row = &mut buf.row;
    row.resize(wu, 0.0);
    let lit = |r: usize, dst: &[u8], row: &mut [f32]| {
        let span = r * wu..(r + 1) * wu;
        let px = src.map_or(&dst[span.clone()], |s| &s[span.clone()]);
        for (x, &v) in row.iter_mut().zip(px) {
            *x = a * f32::from(v) + b;
        }
        if shaded {
            for (x, g) in row.iter_mut().zip(&buf.grad[span]) {
                *x *= g;
            }
        }
    };
    let sigma = match c.snr_db {
        Some(snr) => {
            // signal power mean(I'²), summed per row in f32 and over rows in f64
            let mut power = 0.0f64;
            for r in 0..h as usize {
                lit(r, dst, row);
                // eight partial sums: a sum the compiler may vectorise
                let mut acc = [0.0f32; 8];
                let mut chunks = row.chunks_exact(8);
                for ch in &mut chunks {
                    for (s, x) in acc.iter_mut().zip(ch) {
                        *s += x * x;
                    }
                }
                let tail: f32 = chunks.remainder().iter().map(|x| x * x).sum();
                power += f64::from(acc.iter().sum::<f32>() + tail);
            }
            power /= n as f64;
            (power / 10f64.powf(snr / 10.0)).sqrt() as f32
        }
        None => 0.0,
    };
    let table = noise_table();
    let mask = (1u64 << NOISE_TABLE_BITS) - 1;
    let per_draw = 64 / NOISE_TABLE_BITS;
    let mut rng = crate::rng::SplitMix64::new(seed ^ 0x5EED_0FA0_15E0);
    for r in 0..h as usize {
        lit(r, dst, row);
        if sigma > 0.0 {
            for chunk in row.chunks_mut(per_draw as usize) {
                let mut bits = rng.next_u64();
                for x in chunk {
                    *x += sigma * table[(bits & mask) as usize];
                    bits >>= NOISE_TABLE_BITS;
                }
            }
        }
        for (d, x) in dst[r * wu..(r + 1) * wu].iter_mut().zip(row.iter()) {
            // round half up of the clipped value (a truncating conversion: no libm call)
            *d = (x.clamp(0.0, 255.0) + 0.5) as u8;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Scalar, CV_32F};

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

    #[test]
    fn noise_is_fresh_gaussian_and_white() {
        // a flat frame: what comes back is the noise alone (plus 8-bit rounding)
        let noise = |seed: u64| -> Vec<f64> {
            let mut m =
                Mat::new_rows_cols_with_default(300, 400, CV_8U, Scalar::all(128.0)).expect("m");
            let c = ImageConditions {
                snr_db: Some(20.0),
                ..ImageConditions::default()
            };
            apply(&c, &mut m, seed, &mut ConditionBuffers::default()).expect("apply");
            m.data_bytes()
                .expect("px")
                .iter()
                .map(|&v| f64::from(v) - 128.0)
                .collect()
        };
        let (a, b) = (noise(1), noise(2));
        let n = a.len() as f64;
        let var = a.iter().map(|x| x * x).sum::<f64>() / n;
        // 20 dB of a 128 signal: σ = 12.8 gray levels (rounding adds 1/12)
        assert!((var.sqrt() - 12.8).abs() < 0.2, "σ {}", var.sqrt());
        let kurt = a.iter().map(|x| x.powi(4)).sum::<f64>() / n / (var * var);
        assert!((kurt - 3.0).abs() < 0.1, "kurtosis {kurt}");
        let corr = |x: &[f64], y: &[f64]| {
            x.iter().zip(y).map(|(p, q)| p * q).sum::<f64>() / x.len() as f64 / var
        };
        // neighbours along a row, the next row, and another frame's noise: uncorrelated
        assert!(corr(&a[..a.len() - 1], &a[1..]).abs() < 0.02);
        assert!(corr(&a[..a.len() - 400], &a[400..]).abs() < 0.02);
        assert!(corr(&a, &b).abs() < 0.02);
        assert_eq!(noise(1), a, "the same seed draws the same noise");
    }
}
