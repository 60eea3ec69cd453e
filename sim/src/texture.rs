//! Ground textures: a real photograph with its ground sample distance, or a seeded procedural
//! pattern with structure at every scale (noise octaves, edges, blobs) so every detector has work.

use crate::rng::SplitMix64;
use crate::SimError;
use opencv::core::{self as cvcore, Mat, Point, Rect, Scalar, Size, CV_32F, CV_8U};
use opencv::imgcodecs;
use opencv::imgproc;
use opencv::prelude::*;

/// A gray ground texture; its centre is the world origin, image-up is north, image-right east.
#[derive(Debug)]
pub struct GroundTexture {
    /// 8-bit gray.
    pub image: Mat,
    /// Ground size of one texture pixel, m.
    pub m_per_px: f64,
}

impl GroundTexture {
    /// Loads an image file as the ground.
    ///
    /// # Errors
    /// Missing or undecodable file, non-positive scale.
    pub fn from_file(path: &std::path::Path, m_per_px: f64) -> Result<Self, SimError> {
        if !(m_per_px > 0.0 && m_per_px.is_finite()) {
            return Err(SimError::Invalid(format!(
                "texture metres per pixel must be positive, got {m_per_px}"
            )));
        }
        if !path.exists() {
            return Err(SimError::Texture {
                path: path.display().to_string(),
                msg: "no such file".into(),
            });
        }
        let image = vouch_hal::image::read(path, imgcodecs::IMREAD_GRAYSCALE).map_err(|e| {
            SimError::Texture {
                path: path.display().to_string(),
                msg: e.to_string(),
            }
        })?;
        Ok(Self { image, m_per_px })
    }

    /// A seeded procedural texture of `size_px`² pixels.
    ///
    /// # Errors
    /// OpenCV errors.
    pub fn procedural(seed: u64, size_px: i32, m_per_px: f64) -> Result<Self, SimError> {
        let mut rng = SplitMix64::new(seed);
        // value-noise octaves from 4×4 to size/4 cells, weight 0.8 per octave, into a float
        // field kept per thread: a Monte Carlo worker makes one texture per flight, and fresh
        // 64 MB buffers cost more in page faults than the arithmetic
        thread_local! {
            static SCRATCH: std::cell::RefCell<[Mat; 4]> =
                std::cell::RefCell::new(Default::default());
        }
        let mut img = Mat::default();
        SCRATCH.with(|sc| -> Result<(), SimError> {
            let [field, acc, up_coarse, up_full] = &mut *sc.borrow_mut();
            octaves(&mut rng, size_px, field, acc, up_coarse, up_full)?;
            // stretched to 30–200 gray levels in the one conversion to 8 bits
            let (mut lo, mut hi) = (0.0f64, 0.0f64);
            cvcore::min_max_loc(
                &*field,
                Some(&mut lo),
                Some(&mut hi),
                None,
                None,
                &cvcore::no_array(),
            )?;
            let alpha = if hi > lo { 170.0 / (hi - lo) } else { 0.0 };
            field.convert_to(&mut img, CV_8U, alpha, 30.0 - lo * alpha)?;
            Ok(())
        })?;
        let mut tmp = Mat::default();
        // edges and blobs
        let n_shapes = (size_px as f64 * size_px as f64 / 6000.0) as usize;
        for _ in 0..n_shapes {
            let x = rng.range(0.0, f64::from(size_px)) as i32;
            let y = rng.range(0.0, f64::from(size_px)) as i32;
            let r = rng.range(3.0, f64::from(size_px) / 40.0) as i32;
            let g = rng.range(0.0, 255.0);
            if rng.uniform() < 0.5 {
                imgproc::circle(
                    &mut img,
                    Point::new(x, y),
                    r,
                    Scalar::all(g),
                    -1,
                    imgproc::LINE_AA,
                    0,
                )?;
            } else {
                let w = rng.range(3.0, f64::from(r) * 2.0 + 4.0) as i32;
                imgproc::rectangle(
                    &mut img,
                    Rect::new(x, y, w, r),
                    Scalar::all(g),
                    -1,
                    imgproc::LINE_8,
                    0,
                )?;
            }
        }
        // a light blur so edges are not aliased when rendered
        imgproc::gaussian_blur_def(&img, &mut tmp, Size::new(3, 3), 0.7)?;
        Ok(Self {
            image: tmp,
            m_per_px,
        })
    }
}

impl GroundTexture {
    /// A tiled floor of `size_px`² pixels: square tiles of `tile_m` with bright grout lines
    /// (12 % of the period, gray 190), each tile's gray drawn from N(70, 3²) and a fine
    /// noise of σ 4 gray levels over it, lightly blurred. A pool's floor: texture that
    /// repeats every `tile_m`, so a match one tile off fits as well as the true one, and
    /// little else to tell them apart.
    ///
    /// # Errors
    /// A tile shorter than 4 texture pixels or longer than the texture; OpenCV errors.
    pub fn tiles(seed: u64, size_px: i32, m_per_px: f64, tile_m: f64) -> Result<Self, SimError> {
        let period = tile_m / m_per_px;
        if !(period.is_finite() && period >= 4.0 && period <= f64::from(size_px)) {
            return Err(SimError::Invalid(format!(
                "a tile of {tile_m} m is {period:.1} texture pixels: it must be 4 to {size_px}"
            )));
        }
        let mut rng = SplitMix64::new(seed ^ 0x711E_5EED);
        let n_tiles = (f64::from(size_px) / period).ceil() as usize + 1;
        let tile_gray: Vec<f64> = (0..n_tiles * n_tiles)
            .map(|_| 70.0 + 3.0 * rng.normal())
            .collect();
        let grout = 0.12 * period;
        let n = size_px as usize;
        let mut img = Mat::new_rows_cols_with_default(size_px, size_px, CV_8U, Scalar::all(0.0))?;
        for (y, row) in img.data_bytes_mut()?.chunks_exact_mut(n).enumerate() {
            let (ty, fy) = ((y as f64 / period) as usize, (y as f64 % period) < grout);
            for (x, px) in row.iter_mut().enumerate() {
                let (tx, fx) = ((x as f64 / period) as usize, (x as f64 % period) < grout);
                let g = if fy || fx {
                    190.0
                } else {
                    tile_gray[ty * n_tiles + tx]
                };
                *px = (g + 4.0 * rng.normal()).round().clamp(0.0, 255.0) as u8;
            }
        }
        let mut out = Mat::default();
        imgproc::gaussian_blur_def(&img, &mut out, Size::new(3, 3), 0.7)?;
        Ok(Self {
            image: out,
            m_per_px,
        })
    }
}

/// The value-noise field of [`GroundTexture::procedural`] into `field` (`size_px`², f32). The
/// octaves whose cells span 16 px or more are summed on a quarter-size image (still 4+ px per
/// cell) and upsampled once; only the two finest are interpolated at full size: the same
/// smooth field for a fraction of the memory traffic.
fn octaves(
    rng: &mut SplitMix64,
    size_px: i32,
    field: &mut Mat,
    acc: &mut Mat,
    up_coarse: &mut Mat,
    up_full: &mut Mat,
) -> Result<(), SimError> {
    // each buffer keeps one size from flight to flight (a buffer resized between the coarse
    // and the full size would be freed and faulted in anew, 64 MB at 4096 px, every flight)
    let size = Size::new(size_px, size_px);
    let coarse_px = (size_px / 4).max(16);
    let coarse_size = Size::new(coarse_px, coarse_px);
    if acc.size()? == coarse_size && acc.typ() == CV_32F {
        acc.set_to(&Scalar::all(0.0), &cvcore::no_array())?;
    } else {
        *acc = Mat::new_size_with_default(coarse_size, CV_32F, Scalar::all(0.0))?;
    }
    let mut cells = 4;
    let mut weight = 1.0;
    let mut at_full = false;
    while cells <= size_px / 4 {
        if !at_full && size_px / cells < 16 {
            imgproc::resize(&*acc, field, size, 0.0, 0.0, imgproc::INTER_CUBIC)?;
            at_full = true;
        }
        let mut grid = Mat::new_rows_cols_with_default(cells, cells, CV_32F, Scalar::all(0.0))?;
        // row-major, one slice (not a checked element access per cell)
        for v in grid.data_typed_mut::<f32>()? {
            *v = (rng.uniform() * weight) as f32;
        }
        let (to, up) = if at_full {
            (size, &mut *up_full)
        } else {
            (coarse_size, &mut *up_coarse)
        };
        imgproc::resize(&grid, up, to, 0.0, 0.0, imgproc::INTER_CUBIC)?;
        let dst = if at_full { &mut *field } else { &mut *acc };
        imgproc::accumulate(&*up, dst, &cvcore::no_array())?;
        cells *= 2;
        weight *= 0.8;
    }
    if !at_full {
        imgproc::resize(&*acc, field, size, 0.0, 0.0, imgproc::INTER_CUBIC)?;
    }
    Ok(())
}

/// Ground texture of the world.
#[derive(Clone, Debug, PartialEq)]
pub enum TextureSpec {
    File {
        path: std::path::PathBuf,
        m_per_px: f64,
    },
    Procedural {
        seed: u64,
        size_px: i32,
        m_per_px: f64,
    },
    /// [`GroundTexture::tiles`].
    Tiles {
        seed: u64,
        size_px: i32,
        m_per_px: f64,
        tile_m: f64,
    },
}

impl TextureSpec {
    /// Loads or generates the texture.
    ///
    /// # Errors
    /// Unreadable file, bad size.
    pub fn load(&self) -> Result<GroundTexture, crate::SimError> {
        match self {
            TextureSpec::File { path, m_per_px } => GroundTexture::from_file(path, *m_per_px),
            TextureSpec::Procedural {
                seed,
                size_px,
                m_per_px,
            } => GroundTexture::procedural(*seed, *size_px, *m_per_px),
            TextureSpec::Tiles {
                seed,
                size_px,
                m_per_px,
                tile_m,
            } => GroundTexture::tiles(*seed, *size_px, *m_per_px, *tile_m),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tiled floor repeats with its tile: shifted by one tile (25 px here) it differs from
    /// itself by its noise alone, by half a tile by the grout's contrast; the noise and the
    /// tiles' spread are what was asked for. Tiles under 4 px are refused.
    #[test]
    fn the_tiled_floor_repeats_every_tile() {
        let t = GroundTexture::tiles(3, 512, 0.001, 0.025).expect("tiles");
        let img = t.image.data_bytes().expect("bytes");
        let n = 512usize;
        let diff = |dx: usize| {
            let (mut s, mut c) = (0.0, 0.0);
            for y in 0..n {
                for x in 0..n - dx {
                    s += (f64::from(img[y * n + x]) - f64::from(img[y * n + x + dx])).abs();
                    c += 1.0;
                }
            }
            s / c
        };
        let (one, half) = (diff(25), diff(12));
        println!("mean |difference|: one tile {one:.2}, half a tile {half:.2}");
        assert!(one < 6.0, "one tile {one}");
        assert!(half > 4.0 * one, "half {half}, one {one}");
        assert!(GroundTexture::tiles(3, 512, 0.001, 0.003).is_err());
        assert!(GroundTexture::tiles(3, 512, 0.001, f64::NAN).is_err());
    }
}
