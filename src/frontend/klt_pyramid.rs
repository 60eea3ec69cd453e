//! A frame's KLT pyramid, with the Scharr derivatives computed only where KLT reads them.
//!
//! OpenCV's `buildOpticalFlowPyramid(withDerivatives = true)` differentiates every pixel of
//! every level; at 1080p the base level's derivatives are most of the pyramid's cost (measured
//! in docs/speed.md). KLT reads an earlier frame's derivatives only in each tracked point's
//! window at each level (`LKTrackerInvoker`: the window's top-left is
//! ⌊p / 2ˡ − (w − 1)/2⌋ and it reads w + 1 pixels each way for the bilinear weights). So the
//! level images are OpenCV's, without derivatives, and [`KltPyramid::ensure`] computes the
//! derivatives of the tiles that the windows of a point set cover, once per frame and tile,
//! into buffers laid out as OpenCV's (CV_16SC2, padded by the window with zeros). The values
//! are OpenCV's own: the same Scharr sums as its `calcScharrDeriv`, the image's border read
//! from the pyramid's reflected padding as OpenCV's reflection gives it
//! (`a_sparse_pyramid_has_opencv_s_derivatives_where_klt_reads_them` compares them).

use opencv::core::{self as cvcore, Mat, Point2f, Scalar, Size, Vec2s, Vector};
use opencv::prelude::*;
use opencv::video;

/// Side of a derivative tile, px (an 11 px window reads 12 × 12 px: four to nine tiles; 16 px
/// and 4 px tiles measured no faster).
const TILE: i32 = 8;

/// One level's derivative buffer and which of its tiles hold this frame's values.
#[derive(Default)]
struct Level {
    /// `rows + 2w` × `cols + 2w`, CV_16SC2, zero outside the image (never written there).
    full: Mat,
    /// Tiles computed for the current frame, row-major over `tiles_x`.
    done: Vec<bool>,
    /// Scratch of [`KltPyramid::ensure`]: the tiles to compute now, and the tile rows with any.
    need: Vec<bool>,
    rows_needing: Vec<bool>,
    /// Scratch: one tile row's runs of needed tiles, as pixel columns.
    runs: Vec<std::ops::Range<i32>>,
    tiles_x: i32,
}

/// The KLT pyramid of one frame: `pyr` is what `calcOpticalFlowPyrLK` takes (image and
/// derivatives per level, OpenCV's layout), its derivatives valid where [`Self::ensure`] made
/// them (everywhere when built dense).
#[derive(Default)]
pub struct KltPyramid {
    /// Image, derivatives, image, derivatives, … from the base level up.
    pub pyr: Vector<Mat>,
    /// The level images (OpenCV's padded pyramid, without derivatives).
    imgs: Vector<Mat>,
    levels: Vec<Level>,
    /// Derivatives computed on demand (else `pyr` is OpenCV's with every derivative).
    sparse: bool,
    win: i32,
}

impl KltPyramid {
    /// The pyramid of `img` for a `win` px window and `max_level` levels above the base
    /// (fewer on a small image, as OpenCV decides). Dense: every derivative now, as OpenCV
    /// builds them; sparse: none until [`Self::ensure`]. The base level is always the pyramid's
    /// own copy of `img`.
    ///
    /// # Errors
    /// OpenCV failures.
    pub fn build(
        &mut self,
        img: &Mat,
        win: i32,
        max_level: i32,
        sparse: bool,
    ) -> opencv::Result<()> {
        self.sparse = sparse;
        self.win = win;
        let size = Size::new(win, win);
        if !sparse {
            video::build_optical_flow_pyramid(
                img,
                &mut self.pyr,
                size,
                max_level,
                true,
                cvcore::BORDER_REFLECT_101,
                cvcore::BORDER_CONSTANT,
                // never the caller's memory (a frame in shared memory is released after the call)
                false,
            )?;
            return Ok(());
        }
        video::build_optical_flow_pyramid(
            img,
            &mut self.imgs,
            size,
            max_level,
            false,
            cvcore::BORDER_REFLECT_101,
            cvcore::BORDER_CONSTANT,
            false,
        )?;
        let n = self.imgs.len();
        self.levels.resize_with(n, Level::default);
        self.pyr.clear();
        for (l, lv) in self.levels.iter_mut().enumerate() {
            let im = self.imgs.get(l)?;
            let (w, h) = (im.cols(), im.rows());
            let (fw, fh) = (w + 2 * win, h + 2 * win);
            if lv.full.cols() != fw || lv.full.rows() != fh || lv.full.typ() != cvcore::CV_16SC2 {
                lv.full =
                    Mat::new_rows_cols_with_default(fh, fw, cvcore::CV_16SC2, Scalar::all(0.0))?;
            }
            lv.tiles_x = (w + TILE - 1) / TILE;
            let tiles = (lv.tiles_x * ((h + TILE - 1) / TILE)) as usize;
            lv.done.clear();
            lv.done.resize(tiles, false);
            // the most runs a tile row can hold (no allocation in `ensure`)
            lv.runs.reserve((lv.tiles_x as usize).div_ceil(2));
            // the image-sized view of the padded buffer, as OpenCV's own derivative levels are
            let mut view = lv.full.adjust_roi(0, 0, 0, 0)?;
            let d = view.adjust_roi(-win, -win, -win, -win)?;
            self.pyr.push(im);
            self.pyr.push(d);
        }
        Ok(())
    }

    /// Number of levels (the base included).
    pub fn len(&self) -> usize {
        self.pyr.len() / 2
    }

    /// Whether the pyramid has no level (not built).
    pub fn is_empty(&self) -> bool {
        self.pyr.is_empty()
    }

    /// The image of level `l` (a view).
    ///
    /// # Errors
    /// `l` beyond the pyramid.
    pub fn image(&self, l: usize) -> opencv::Result<Mat> {
        self.pyr.get(2 * l)
    }

    /// Derivatives wherever KLT reads them for `pts` (base-level px) on levels 0 to
    /// `top_level`, this frame being the earlier one. Nothing to do on a dense pyramid.
    ///
    /// # Errors
    /// OpenCV failures; a pyramid image without its padding (an internal error).
    pub fn ensure(&mut self, pts: &Vector<Point2f>, top_level: i32) -> opencv::Result<()> {
        if !self.sparse || self.levels.is_empty() {
            return Ok(());
        }
        let half = (self.win - 1) as f32 * 0.5;
        let top = (top_level.max(0) as usize).min(self.levels.len() - 1);
        for l in 0..=top {
            let im = self.imgs.get(l)?;
            let (w, h) = (im.cols(), im.rows());
            // the padded image: one pixel beyond each side is read
            let (all, sstep, origin) = padded(im)?;
            let src = all.data_bytes()?;
            let lv = &mut self.levels[l];
            let dstep = (w + 2 * self.win) as usize;
            let dorigin = self.win as usize * dstep + self.win as usize;
            let dst = lv.full.data_typed_mut::<Vec2s>()?;
            let s = 1.0f32 / (1u32 << l) as f32;
            let tiles_y = (h + TILE - 1) / TILE;
            lv.need.clear();
            lv.need.resize(lv.done.len(), false);
            lv.rows_needing.clear();
            lv.rows_needing.resize(tiles_y as usize, false);
            for p in pts.as_slice() {
                // the window's first pixel as OpenCV computes it; it reads w + 1 pixels each way
                let (qx, qy) = (p.x * s - half, p.y * s - half);
                if !(qx.is_finite() && qy.is_finite()) {
                    continue;
                }
                let (ix, iy) = (qx.floor() as i32, qy.floor() as i32);
                let (x0, x1) = (ix.max(0), ix.saturating_add(self.win).min(w - 1));
                let (y0, y1) = (iy.max(0), iy.saturating_add(self.win).min(h - 1));
                if x0 > x1 || y0 > y1 {
                    continue;
                }
                for ty in (y0 / TILE)..=(y1 / TILE) {
                    for tx in (x0 / TILE)..=(x1 / TILE) {
                        let k = (ty * lv.tiles_x + tx) as usize;
                        if !lv.done[k] {
                            lv.done[k] = true;
                            lv.need[k] = true;
                            lv.rows_needing[ty as usize] = true;
                        }
                    }
                }
            }
            // in raster order, runs of needed tiles at a time: the buffers' rows are read and
            // written in sequence, not a page per tile row
            for ty in 0..tiles_y {
                if !lv.rows_needing[ty as usize] {
                    continue;
                }
                let row = (ty * lv.tiles_x) as usize..((ty + 1) * lv.tiles_x) as usize;
                lv.runs.clear();
                let need = &lv.need[row];
                let mut tx = 0usize;
                while tx < need.len() {
                    if !need[tx] {
                        tx += 1;
                        continue;
                    }
                    let start = tx;
                    while tx < need.len() && need[tx] {
                        tx += 1;
                    }
                    lv.runs.push(start as i32 * TILE..(tx as i32 * TILE).min(w));
                }
                for y in ty * TILE..(ty * TILE + TILE).min(h) {
                    for xs in &lv.runs {
                        scharr_row(src, sstep, origin, dst, dstep, dorigin, xs.clone(), y);
                    }
                }
            }
        }
        Ok(())
    }
}

/// The padded buffer behind a pyramid level's image view (a view of all of it), its row step
/// and the offset of pixel (0, 0); at least one pixel of padding on every side is checked.
fn padded(mut im: Mat) -> opencv::Result<(Mat, usize, usize)> {
    let mut whole = Size::default();
    let mut ofs = cvcore::Point::default();
    im.locate_roi(&mut whole, &mut ofs)?;
    let (below, right) = (
        whole.height - ofs.y - im.rows(),
        whole.width - ofs.x - im.cols(),
    );
    if ofs.x < 1 || ofs.y < 1 || below < 1 || right < 1 || im.typ() != cvcore::CV_8UC1 {
        return Err(opencv::Error::new(
            cvcore::StsAssert,
            "KLT pyramid level without its padding",
        ));
    }
    // the whole padded level, a continuous buffer of its own (OpenCV allocates each level)
    let all = im.adjust_roi(ofs.y, below, ofs.x, right)?;
    if !all.is_continuous() || all.cols() != whole.width || all.rows() != whole.height {
        return Err(opencv::Error::new(
            cvcore::StsAssert,
            "KLT pyramid level not a continuous buffer",
        ));
    }
    let step = whole.width as usize;
    Ok((all, step, ofs.y as usize * step + ofs.x as usize))
}

/// Scharr derivatives (∂x, ∂y) of the pixels `xs` of row `y` of an image (`src`, row step
/// `sstep`, pixel (0, 0) at `origin`, readable one pixel beyond each side) into `dst` (row
/// step `dstep`, pixel (0, 0) at `dorigin`): OpenCV's `calcScharrDeriv` sums, a vertical pass
/// (3, 10, 3) and (−1, 0, 1) then a horizontal one, in the same 16-bit arithmetic (no sum
/// overflows: |∂| ≤ 16 · 255).
#[allow(clippy::too_many_arguments)]
fn scharr_row(
    src: &[u8],
    sstep: usize,
    origin: usize,
    dst: &mut [Vec2s],
    dstep: usize,
    dorigin: usize,
    xs: std::ops::Range<i32>,
    y: i32,
) {
    let (x0, n) = (xs.start as usize, (xs.end - xs.start).max(0) as usize);
    let y = y as usize;
    // rows y − 1, y, y + 1 from pixel x0 − 1 (the padding holds the reflection at the edges)
    let at = origin + y * sstep + x0 - 1;
    let d = dorigin + y * dstep + x0;
    let (Some(r0), Some(r1), Some(r2), Some(out)) = (
        src.get(at - sstep..at - sstep + n + 2),
        src.get(at..at + n + 2),
        src.get(at + sstep..at + sstep + n + 2),
        dst.get_mut(d..d + n),
    ) else {
        return;
    };
    // sixteen pixels at a time, then eight, then one by one
    let mut i = 0;
    while i + 16 <= n {
        scharr_chunk::<16>(&r0[i..], &r1[i..], &r2[i..], &mut out[i..i + 16]);
        i += 16;
    }
    if i + 8 <= n {
        scharr_chunk::<8>(&r0[i..], &r1[i..], &r2[i..], &mut out[i..i + 8]);
        i += 8;
    }
    while i < n {
        scharr_chunk::<1>(&r0[i..], &r1[i..], &r2[i..], &mut out[i..=i]);
        i += 1;
    }
}

/// `C` pixels of [`scharr_row`] (`C` ≤ 16; the rows from pixel x − 1, at least `C` + 2 long):
/// fixed lengths, so one bounds check per row and a loop the compiler vectorises.
fn scharr_chunk<const C: usize>(r0: &[u8], r1: &[u8], r2: &[u8], out: &mut [Vec2s]) {
    const { assert!(C <= 16) };
    let (Some(a), Some(b), Some(c)) = (r0.get(..C + 2), r1.get(..C + 2), r2.get(..C + 2)) else {
        return;
    };
    let mut t0 = [0i16; 18];
    let mut t1 = [0i16; 18];
    for k in 0..C + 2 {
        let (a, b, c) = (i16::from(a[k]), i16::from(b[k]), i16::from(c[k]));
        t0[k] = (a + c) * 3 + b * 10;
        t1[k] = c - a;
    }
    for (k, o) in out.iter_mut().take(C).enumerate() {
        *o = Vec2s::from([t0[k + 2] - t0[k], (t1[k + 2] + t1[k]) * 3 + t1[k + 1] * 10]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::TermCriteria;
    use opencv::imgproc;

    /// Where KLT reads an earlier frame's derivatives for a point set, a sparse pyramid holds
    /// OpenCV's own values (every level, windows cut by the image's edges included), and
    /// KLT from it tracks exactly as from OpenCV's pyramid; a point's window that was never
    /// asked for is not computed (the tiles are sparse).
    #[test]
    fn a_sparse_pyramid_has_opencv_s_derivatives_where_klt_reads_them() {
        let (w, h, win, levels) = (333, 257, 11, 3);
        // a blurred noise image of an odd size (tiles cut by both edges)
        let a = crate::frontend::corners::tests::texture(w, h, 7, 1.5);
        // the next frame: the same texture shifted by (2.6, −1.3) px
        let m = Mat::from_slice_2d(&[[1.0f64, 0.0, 2.6], [0.0, 1.0, -1.3]]).expect("m");
        let mut b = Mat::default();
        imgproc::warp_affine(
            &a,
            &mut b,
            &m,
            Size::new(w, h),
            imgproc::INTER_LINEAR,
            cvcore::BORDER_REFLECT_101,
            Scalar::all(0.0),
        )
        .expect("warp");
        let mut pts = Vector::<Point2f>::new();
        for (x, y) in [
            (0.0, 0.0),
            (3.2, 250.9),
            (332.9, 1.5),
            (331.0, 256.0),
            (166.4, 128.7),
            (40.5, 200.25),
            (300.1, 30.0),
            (-3.0, 100.0),
            (120.0, 260.0),
        ] {
            pts.push(Point2f::new(x, y));
        }
        let mut dense = KltPyramid::default();
        dense.build(&a, win, levels, false).expect("dense");
        let mut sparse = KltPyramid::default();
        sparse.build(&a, win, levels, true).expect("sparse");
        sparse.ensure(&pts, levels).expect("ensure");
        assert_eq!(dense.len(), sparse.len());
        let mut compared = 0usize;
        let half = (win - 1) as f32 * 0.5;
        for l in 0..dense.len() {
            let dd = dense.pyr.get(2 * l + 1).expect("dense level");
            let sd = sparse.pyr.get(2 * l + 1).expect("sparse level");
            let (lw, lh) = (dd.cols(), dd.rows());
            assert_eq!((lw, lh), (sd.cols(), sd.rows()));
            let s = 1.0f32 / (1u32 << l) as f32;
            for p in pts.as_slice() {
                let (ix, iy) = (
                    (p.x * s - half).floor() as i32,
                    (p.y * s - half).floor() as i32,
                );
                for y in iy.max(0)..=(iy + win).min(lh - 1) {
                    for x in ix.max(0)..=(ix + win).min(lw - 1) {
                        let (u, v) = (
                            *dd.at_2d::<Vec2s>(y, x).expect("px"),
                            *sd.at_2d::<Vec2s>(y, x).expect("px"),
                        );
                        assert_eq!(u, v, "level {l} at ({x}, {y})");
                        compared += 1;
                    }
                }
            }
        }
        assert!(compared > 1500, "{compared} pixels compared");
        // only tiles near the points were computed: most of the base level was not
        let lv = &sparse.levels[0];
        let done = lv.done.iter().filter(|&&d| d).count();
        assert!(
            done > 0 && done * 4 < lv.done.len(),
            "{done} of {}",
            lv.done.len()
        );
        // points that are not numbers or far outside the image ask for nothing
        let mut absurd = Vector::<Point2f>::new();
        for (x, y) in [
            (f32::NAN, 5.0),
            (5.0, f32::INFINITY),
            (1e30, 1e30),
            (-1e30, 10.0),
            (f32::MAX, f32::MIN),
        ] {
            absurd.push(Point2f::new(x, y));
        }
        let count = |k: &KltPyramid| -> Vec<usize> {
            k.levels
                .iter()
                .map(|lv| lv.done.iter().filter(|&&d| d).count())
                .collect()
        };
        let before = count(&sparse);
        sparse.ensure(&absurd, levels).expect("absurd points");
        assert_eq!(before, count(&sparse));
        // KLT from either pyramid gives the same tracks, to the bit
        let mut next = KltPyramid::default();
        next.build(&b, win, levels, false).expect("next");
        let crit = TermCriteria::new(
            cvcore::TermCriteria_COUNT + cvcore::TermCriteria_EPS,
            30,
            0.01,
        )
        .expect("crit");
        let track = |p: &KltPyramid| {
            let mut out = Vector::<Point2f>::new();
            let mut st = Vector::<u8>::new();
            let mut err = Vector::<f32>::new();
            video::calc_optical_flow_pyr_lk(
                &p.pyr,
                &next.pyr,
                &pts,
                &mut out,
                &mut st,
                &mut err,
                Size::new(win, win),
                levels,
                crit,
                0,
                1e-4,
            )
            .expect("klt");
            (out.to_vec(), st.to_vec(), err.to_vec())
        };
        let (dt, st) = (track(&dense), track(&sparse));
        assert_eq!(dt, st);
        // and they track: the centre point moved by the shift
        let c = dt.0[4];
        assert!(
            (c.x - 166.4 - 2.6).abs() < 0.05 && (c.y - 128.7 + 1.3).abs() < 0.05,
            "{c:?}"
        );
    }
}
