//! Pinhole renderer over a flat ground plane (z = 0 in NED, the camera at z = −altitude).
//!
//! A camera pixel x = [u, v, 1] looks along r = R_cam→NED·K⁻¹·x and hits the ground at
//! p + d·r/r_z (d = altitude). The texture pixel of that ground point is a homography of x, so a
//! frame is one `warpPerspective` with bilinear sampling, mirrored beyond the texture's edge.
//! The texture is pre-filtered (a pyramid level close to the camera's ground sample distance) so
//! high altitudes do not alias.

use crate::texture::GroundTexture;
use crate::SimError;
use nalgebra::{Matrix3, Vector2, Vector3};
use opencv::core::{Mat, Scalar, Size, BORDER_REFLECT_101};
use opencv::imgproc;
use opencv::prelude::*;

/// A pinhole camera with its mounting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraModel {
    pub focal_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    pub width_px: i32,
    pub height_px: i32,
    /// Rotation camera → body FRD.
    pub r_cam_to_body: Matrix3<f64>,
}

impl CameraModel {
    pub fn k(&self) -> Matrix3<f64> {
        let (f, cx, cy) = (self.focal_px, self.cx_px, self.cy_px);
        Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0)
    }
}

/// Renders frames of one ground texture.
pub struct Renderer {
    levels: Vec<(Mat, f64)>,
}

impl Renderer {
    /// Builds the pre-filtered pyramid (each level half the previous).
    ///
    /// # Errors
    /// OpenCV errors.
    pub fn new(tex: &GroundTexture) -> Result<Self, SimError> {
        let mut levels = vec![(tex.image.clone(), tex.m_per_px)];
        while levels.len() < 6 {
            let (last, m) = &levels[levels.len() - 1];
            if last.cols() < 64 || last.rows() < 64 {
                break;
            }
            let mut down = Mat::default();
            imgproc::pyr_down_def(last, &mut down)?;
            let scale = f64::from(last.cols()) / f64::from(down.cols());
            let m = *m * scale;
            levels.push((down, m));
        }
        Ok(Self { levels })
    }

    /// Homography camera px → texture px at pyramid `level`.
    pub fn homography(
        &self,
        level: usize,
        pos_ned_m: &Vector3<f64>,
        r_body_to_ned: &Matrix3<f64>,
        cam: &CameraModel,
    ) -> Option<Matrix3<f64>> {
        let (img, m) = self.levels.get(level)?;
        let kinv = cam.k().try_inverse()?;
        let mm = r_body_to_ned * cam.r_cam_to_body * kinv;
        let d = -pos_ned_m.z;
        let m0 = mm.row(0);
        let m1 = mm.row(1);
        let m2 = mm.row(2);
        let g = Matrix3::from_rows(&[
            m0 * d + m2 * pos_ned_m.x,
            m1 * d + m2 * pos_ned_m.y,
            m2.into_owned(),
        ]);
        let c0 = (f64::from(img.cols()) - 1.0) / 2.0;
        let r0 = (f64::from(img.rows()) - 1.0) / 2.0;
        let a = Matrix3::new(0.0, 1.0 / m, c0, -1.0 / m, 0.0, r0, 0.0, 0.0, 1.0);
        Some(a * g)
    }

    /// Renders one 8-bit gray frame into `out` (reused).
    ///
    /// # Errors
    /// The camera above the ground is required (`pos.z < 0`); OpenCV errors.
    pub fn render(
        &self,
        pos_ned_m: &Vector3<f64>,
        r_body_to_ned: &Matrix3<f64>,
        cam: &CameraModel,
        out: &mut Mat,
    ) -> Result<(), SimError> {
        if pos_ned_m.z >= 0.0 {
            return Err(SimError::Invalid(format!(
                "camera must be above the ground (z < 0), got z = {}",
                pos_ned_m.z
            )));
        }
        // ground sample distance at the image centre, m/px
        let gsd = -pos_ned_m.z / cam.focal_px;
        let base = self.levels[0].1;
        let mut level = 0;
        while level + 1 < self.levels.len() && self.levels[level + 1].1 <= gsd * 1.01 {
            level += 1;
        }
        let _ = base;
        let h = self
            .homography(level, pos_ned_m, r_body_to_ned, cam)
            .ok_or_else(|| SimError::Invalid("singular camera matrix".into()))?;
        let hm = Mat::from_slice_2d(&[
            [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
            [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
            [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
        ])?;
        imgproc::warp_perspective(
            &self.levels[level].0,
            out,
            &hm,
            Size::new(cam.width_px, cam.height_px),
            imgproc::INTER_LINEAR | imgproc::WARP_INVERSE_MAP,
            BORDER_REFLECT_101,
            Scalar::all(0.0),
        )?;
        Ok(())
    }
}

/// Projects the ground point `g_ne_m` (on z = 0) into the camera; `None` if behind it.
pub fn project_ground_point(
    g_ne_m: &Vector2<f64>,
    pos_ned_m: &Vector3<f64>,
    r_body_to_ned: &Matrix3<f64>,
    cam: &CameraModel,
) -> Option<Vector2<f64>> {
    let r_ned_to_cam = (r_body_to_ned * cam.r_cam_to_body).transpose();
    let x = r_ned_to_cam * (Vector3::new(g_ne_m.x, g_ne_m.y, 0.0) - pos_ned_m);
    if x.z <= 1e-9 {
        return None;
    }
    Some(Vector2::new(
        cam.focal_px * x.x / x.z + cam.cx_px,
        cam.focal_px * x.y / x.z + cam.cy_px,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn down() -> Matrix3<f64> {
        Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn centre_pixel_sees_the_point_below() {
        let tex = GroundTexture::procedural(1, 256, 0.1).expect("texture");
        let r = Renderer::new(&tex).expect("renderer");
        let cam = CameraModel {
            focal_px: 100.0,
            cx_px: 50.0,
            cy_px: 40.0,
            width_px: 100,
            height_px: 80,
            r_cam_to_body: down(),
        };
        let h = r
            .homography(
                0,
                &Vector3::new(1.0, 2.0, -10.0),
                &Matrix3::identity(),
                &cam,
            )
            .expect("h");
        let p = h * Vector3::new(50.0, 40.0, 1.0);
        let (col, row) = (p.x / p.z, p.y / p.z);
        // north 1 m = 10 px up from the centre row; east 2 m = 20 px right
        assert!((col - (127.5 + 20.0)).abs() < 1e-9, "col {col}");
        assert!((row - (127.5 - 10.0)).abs() < 1e-9, "row {row}");
        // and projection is its inverse
        let g = Vector2::new(1.0 + 0.3, 2.0 - 0.5);
        let px = project_ground_point(
            &g,
            &Vector3::new(1.0, 2.0, -10.0),
            &Matrix3::identity(),
            &cam,
        )
        .expect("in front");
        let q = h * Vector3::new(px.x, px.y, 1.0);
        assert!((q.x / q.z - (127.5 + 15.0)).abs() < 1e-9);
        assert!((q.y / q.z - (127.5 - 13.0)).abs() < 1e-9);
    }
}
