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
            static SCRATCH: std::cell::RefCell<(Mat, Mat)> =
                std::cell::RefCell::new((Mat::default(), Mat::default()));
        }
        let mut img = Mat::default();
        SCRATCH.with(|sc| -> Result<(), SimError> {
            let (field, up) = &mut *sc.borrow_mut();
            octaves(&mut rng, size_px, field, up)?;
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

/// The value-noise field of [`GroundTexture::procedural`] into `field` (`size_px`², f32). The
/// octaves whose cells span 16 px or more are summed on a quarter-size image (still 4+ px per
/// cell) and upsampled once; only the two finest are interpolated at full size: the same
/// smooth field for a fraction of the memory traffic.
fn octaves(
    rng: &mut SplitMix64,
    size_px: i32,
    field: &mut Mat,
    up: &mut Mat,
) -> Result<(), SimError> {
    let size = Size::new(size_px, size_px);
    let coarse_px = (size_px / 4).max(16);
    let coarse_size = Size::new(coarse_px, coarse_px);
    let mut acc = Mat::new_size_with_default(coarse_size, CV_32F, Scalar::all(0.0))?;
    let mut cells = 4;
    let mut weight = 1.0;
    let mut at_full = false;
    while cells <= size_px / 4 {
        if !at_full && size_px / cells < 16 {
            imgproc::resize(&acc, field, size, 0.0, 0.0, imgproc::INTER_CUBIC)?;
            at_full = true;
        }
        let mut grid = Mat::new_rows_cols_with_default(cells, cells, CV_32F, Scalar::all(0.0))?;
        // row-major, one slice (not a checked element access per cell)
        for v in grid.data_typed_mut::<f32>()? {
            *v = (rng.uniform() * weight) as f32;
        }
        let to = if at_full { size } else { coarse_size };
        imgproc::resize(&grid, up, to, 0.0, 0.0, imgproc::INTER_CUBIC)?;
        let dst = if at_full { &mut *field } else { &mut acc };
        imgproc::accumulate(&*up, dst, &cvcore::no_array())?;
        cells *= 2;
        weight *= 0.8;
    }
    if !at_full {
        imgproc::resize(&acc, field, size, 0.0, 0.0, imgproc::INTER_CUBIC)?;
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
        }
    }
}
