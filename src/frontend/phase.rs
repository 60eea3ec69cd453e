//! The motion prior's translation corrected by phase correlation before KLT starts from it.
//!
//! KLT's tracks on dim, noisy frames keep part of where they started (docs/real-imagery.md, "The
//! motion prior leaked into the measurement"): a prior built from an autopilot's velocity, which
//! an EKF can have biased for a whole flight, then biases every step the same way. The earlier
//! frame is warped by the prior onto a central square of the later one and the two are phase
//! correlated at half resolution: the peak's offset is what the prior missed, measured from the
//! images alone, so the corrected start no longer carries the prior's error (only the
//! correlation's own, which does not persist from pair to pair).

use crate::core::geometry::matmul3;
use opencv::core::{self as cvcore, Mat, Point2d, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;

/// Side of the central square that is correlated, px of the half-resolution images (at most
/// half the frame's shorter side): large enough to hold texture on a sparse scene, small
/// enough for a few 256² transforms per pair. The square is taken at half resolution: the
/// halving's low-pass drops the frequencies a noisy frame's noise rules, which the
/// correlation's whitening would otherwise weigh as much as the texture's (on the degraded
/// square's frames the peak's response 0.2–0.4 at full resolution, 0.4–0.8 at half).
pub const PHASE_CROP_PX: i32 = 256;
/// Smallest square worth correlating, px at half resolution.
const PHASE_MIN_CROP_PX: i32 = 64;
/// A correction is kept only within this fraction of the square's side: the Hann window leaves
/// little of the overlap beyond it, and a larger miss is the coarse fallback's to find.
const PHASE_MAX_SHIFT_FRAC: f64 = 0.25;
/// The response (OpenCV's 5×5 sum about the peak of the normalised cross-power correlation, 1
/// for a single clean peak) that a correction must reach, times the square's side n: for two
/// unrelated n² squares the surface is noise of σ ≈ 1/n per cell, and its largest 5×5 sum was
/// at most ≈ 30/n over 120 pairs of unrelated textures at each of three frame sizes (0.11 at
/// n = 256, 0.12 at 240, 0.20 at 150); twice that is required. The degraded square's frames
/// (sunset, 20 dB, 1 px blur; n = 240) give 0.41–0.79.
pub const PHASE_MIN_RESPONSE_TIMES_N: f64 = 60.0;

/// Buffers of the correlation, reused between frames.
#[derive(Default)]
pub struct PhaseAligner {
    warped: Mat,
    half: Mat,
    a: Mat,
    b: Mat,
    window: Mat,
    /// Corrections kept since the front end was made.
    pub corrected: u64,
    /// Corrections refused (a weak peak, or an offset past [`PHASE_MAX_SHIFT_FRAC`]).
    pub refused: u64,
}

/// What one correlation found: the offset of the later frame against the earlier one warped by
/// the prior (px) and the peak's response.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhaseShift {
    pub dx: f64,
    pub dy: f64,
    pub response: f64,
    /// The response a kept correction needs at this square's size
    /// ([`PHASE_MIN_RESPONSE_TIMES_N`]).
    pub min_response: f64,
    /// Side of the correlated square in the frame, px.
    pub side_px: f64,
}

impl PhaseAligner {
    /// The offset of `cur` against `prev` warped by `h` (earlier-frame px → later-frame px),
    /// over the central square of `cur`; `None` when the images are too small for it.
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn measure(
        &mut self,
        prev: &Mat,
        cur: &Mat,
        h: &[[f64; 3]; 3],
    ) -> Result<Option<PhaseShift>, opencv::Error> {
        let n = PHASE_CROP_PX.min(cur.cols() / 2).min(cur.rows() / 2);
        if n < PHASE_MIN_CROP_PX || prev.empty() {
            return Ok(None);
        }
        let side = 2 * n;
        let (ox, oy) = ((cur.cols() - side) / 2, (cur.rows() - side) / 2);
        // earlier-frame px → square px: the square's origin subtracted after h
        let m = Mat::from_slice_2d(&then_translated(h, -f64::from(ox), -f64::from(oy)))?;
        imgproc::warp_perspective(
            prev,
            &mut self.warped,
            &m,
            Size::new(side, side),
            imgproc::INTER_LINEAR,
            cvcore::BORDER_CONSTANT,
            Scalar::default(),
        )?;
        let square = Mat::roi(cur, Rect::new(ox, oy, side, side))?;
        imgproc::pyr_down_def(&self.warped, &mut self.half)?;
        self.half
            .convert_to(&mut self.a, cvcore::CV_32F, 1.0, 0.0)?;
        imgproc::pyr_down_def(&square, &mut self.half)?;
        self.half
            .convert_to(&mut self.b, cvcore::CV_32F, 1.0, 0.0)?;
        if self.window.rows() != n || self.window.cols() != n {
            imgproc::create_hanning_window(&mut self.window, Size::new(n, n), cvcore::CV_32F)?;
        }
        let mut response = 0.0;
        let Point2d { x, y } =
            imgproc::phase_correlate(&self.a, &self.b, &self.window, Some(&mut response))?;
        Ok(
            (x.is_finite() && y.is_finite() && response.is_finite()).then_some(PhaseShift {
                dx: 2.0 * x,
                dy: 2.0 * y,
                response,
                min_response: PHASE_MIN_RESPONSE_TIMES_N / f64::from(n),
                side_px: f64::from(side),
            }),
        )
    }

    /// `h` with its translation corrected by the correlation, when the peak is clear and the
    /// offset within reach; `None` (the prior kept as it is) otherwise.
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn refine(
        &mut self,
        prev: &Mat,
        cur: &Mat,
        h: &[[f64; 3]; 3],
    ) -> Result<Option<[[f64; 3]; 3]>, opencv::Error> {
        let Some(s) = self.measure(prev, cur, h)? else {
            return Ok(None);
        };
        if s.response < s.min_response || s.dx.hypot(s.dy) > PHASE_MAX_SHIFT_FRAC * s.side_px {
            self.refused += 1;
            return Ok(None);
        }
        self.corrected += 1;
        Ok(Some(then_translated(h, s.dx, s.dy)))
    }
}

/// `h` followed by the image translation (tx, ty): T(tx, ty) · h.
fn then_translated(h: &[[f64; 3]; 3], tx: f64, ty: f64) -> [[f64; 3]; 3] {
    matmul3(&[[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]], h)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture, 400×300 (blurred uniform noise drawn from `seed`).
    fn texture(seed: i32) -> Mat {
        cvcore::set_rng_seed(seed).expect("seed");
        let mut n = Mat::new_rows_cols_with_default(300, 400, cvcore::CV_8U, Scalar::all(0.0))
            .expect("mat");
        cvcore::randu(&mut n, &Scalar::all(0.0), &Scalar::all(255.0)).expect("randu");
        let mut out = Mat::default();
        imgproc::gaussian_blur_def(&n, &mut out, Size::new(0, 0), 2.0).expect("blur");
        out
    }

    /// `img` moved by (sx, sy) px (its content lands sx to the right, sy down).
    fn shifted(img: &Mat, sx: f64, sy: f64) -> Mat {
        let m = Mat::from_slice_2d(&[[1.0, 0.0, sx], [0.0, 1.0, sy]]).expect("m");
        let mut out = Mat::default();
        imgproc::warp_affine(
            img,
            &mut out,
            &m,
            img.size().expect("size"),
            imgproc::INTER_LINEAR,
            cvcore::BORDER_REFLECT,
            Scalar::default(),
        )
        .expect("warp");
        out
    }

    const ID: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    #[test]
    fn the_prior_s_miss_is_measured_with_its_sign() {
        let prev = texture(1);
        let cur = shifted(&prev, 3.4, -2.2);
        let mut p = PhaseAligner::default();
        // the prior says 1 px right: the correlation owes 2.4 right, 2.2 up
        let h = [[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let s = p.measure(&prev, &cur, &h).expect("cv").expect("shift");
        // at half resolution OpenCV's 5×5 centroid leans towards whole half-resolution pixels:
        // up to ≈ 0.5 frame px (the sweep below)
        assert!(
            (s.dx - 2.4).abs() < 0.6 && (s.dy + 2.2).abs() < 0.6,
            "{s:?}"
        );
        assert!(s.response > s.min_response, "{s:?}");
        let r = p.refine(&prev, &cur, &h).expect("cv").expect("kept");
        assert!(
            (r[0][2] - 3.4).abs() < 0.6 && (r[1][2] + 2.2).abs() < 0.6,
            "{r:?}"
        );
    }

    #[test]
    fn the_correction_leans_little_and_not_with_the_prior() {
        // a prior's miss swept over 6 px in quarter pixels: each correction within 0.6 px (the
        // centroid's lean towards whole half-resolution pixels, which repeats every 2 px of
        // miss, whatever its size: measured up to 0.46 px; a full snap would be 1 px), and the
        // leans mostly cancel over the sweep — what a flight's prior errors, spread over many
        // fractions of a pixel, see
        let prev = texture(4);
        let mut p = PhaseAligner::default();
        let (mut sum, mut k) = (0.0, 0.0);
        for i in -12..=12 {
            let miss = 0.25 * f64::from(i);
            let cur = shifted(&prev, miss, 0.5);
            let s = p.measure(&prev, &cur, &ID).expect("cv").expect("shift");
            assert!(
                (s.dx - miss).abs() < 0.6 && (s.dy - 0.5).abs() < 0.6,
                "{miss}: {s:?}"
            );
            sum += s.dx - miss;
            k += 1.0;
        }
        eprintln!("mean lean over the sweep {:+.3} px", sum / k);
        assert!((sum / k).abs() < 0.15, "mean error {:.3} px", sum / k);
    }

    #[test]
    fn unrelated_squares_are_refused() {
        let mut p = PhaseAligner::default();
        for seed in 2..8 {
            let prev = texture(seed);
            let cur = texture(seed + 100);
            let s = p.measure(&prev, &cur, &ID).expect("cv").expect("shift");
            assert!(s.response < s.min_response, "seed {seed}: {s:?}");
            assert!(p.refine(&prev, &cur, &ID).expect("cv").is_none());
        }
    }

    #[test]
    fn too_small_an_image_is_left_alone() {
        let mut p = PhaseAligner::default();
        let img = Mat::roi(&texture(1), Rect::new(0, 0, 48, 48))
            .expect("roi")
            .try_clone()
            .expect("clone");
        assert!(p.measure(&img, &img, &ID).expect("cv").is_none());
    }
}
