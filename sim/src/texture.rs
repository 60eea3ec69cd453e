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
        let size = Size::new(size_px, size_px);
        let mut acc = Mat::new_size_with_default(size, CV_32F, Scalar::all(0.0))?;
        let mut up = Mat::default();
        let mut tmp = Mat::default();
        // value-noise octaves from 4×4 to size/4 cells
        let mut cells = 4;
        let mut weight = 1.0;
        while cells <= size_px / 4 {
            let mut grid = Mat::new_rows_cols_with_default(cells, cells, CV_32F, Scalar::all(0.0))?;
            for r in 0..cells {
                for c in 0..cells {
                    *grid.at_2d_mut::<f32>(r, c)? = rng.uniform() as f32;
                }
            }
            imgproc::resize(&grid, &mut up, size, 0.0, 0.0, imgproc::INTER_CUBIC)?;
            cvcore::add_weighted(&acc, 1.0, &up, weight, 0.0, &mut tmp, -1)?;
            std::mem::swap(&mut acc, &mut tmp);
            cells *= 2;
            weight *= 0.8;
        }
        let mut img = Mat::default();
        cvcore::normalize(
            &acc,
            &mut tmp,
            30.0,
            200.0,
            cvcore::NORM_MINMAX,
            CV_32F,
            &cvcore::no_array(),
        )?;
        tmp.convert_to(&mut img, CV_8U, 1.0, 0.0)?;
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
