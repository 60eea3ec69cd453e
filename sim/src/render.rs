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
    /// The texture's mean gray: the light the water scatters back ([`Self::apply_water`]).
    mean_gray: f64,
}

/// Surface waves that focus sunlight into caustics on the floor.
const CAUSTIC_WAVES: usize = 3;

/// The mean of the caustic pattern s = (½ + Σᵢ cos φᵢ / 6)⁴ over independent uniform phases
/// φ₁…φ₃: 1/16 + 6·¼·E[Y²] + E[Y⁴] with Y = Σ cos φᵢ / 6, E[Y²] = 1/24, E[Y⁴] = (45/8)/6⁴.
const CAUSTIC_MEAN: f64 = 1.0 / 16.0 + 1.5 / 24.0 + 45.0 / 8.0 / 1296.0;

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
        let mean_gray = opencv::core::mean(&tex.image, &opencv::core::no_array())?[0];
        Ok(Self { levels, mean_gray })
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

impl Renderer {
    /// Puts water between the camera and the floor of a frame [`Self::render`] made with the
    /// same pose and camera, in place: caustics on the floor, then attenuation and backscatter
    /// along each pixel's ray (the single-scattering image model: a floor point of radiance J at
    /// range r is seen as J·e^(−βr) + B·(1 − e^(−βr)), B the texture's mean gray). A ray that
    /// does not reach the floor sees B alone. The caustics multiply the floor's light by
    /// 1 + a·(s/E[s] − 1), s = (½ + Σᵢ cos(kᵢ·p − ωᵢt + φᵢ)/6)⁴ over three surface waves of
    /// 0.2–0.35 m wavelength moving at 0.15–0.35 m/s, their directions and phases drawn from
    /// `seed` (one pool per flight), p the floor point in metres, `t_s` the frame's time.
    /// Gray frames have no colour cast: the red light water absorbs first shows as the loss of
    /// contrast β gives. Nothing is done when both are zero.
    ///
    /// # Errors
    /// A frame that is not continuous 8-bit gray of the camera's size; non-finite or negative
    /// settings.
    #[allow(clippy::too_many_arguments)]
    pub fn apply_water(
        &self,
        c: &crate::ImageConditions,
        seed: u64,
        t_s: f64,
        pos_ned_m: &Vector3<f64>,
        r_body_to_ned: &Matrix3<f64>,
        cam: &CameraModel,
        img: &mut Mat,
    ) -> Result<(), SimError> {
        let (beta, amp) = (c.turbidity_per_m, c.caustics);
        if !(beta.is_finite() && beta >= 0.0 && amp.is_finite() && (0.0..=1.0).contains(&amp)) {
            return Err(SimError::Invalid(format!(
                "turbidity must be ≥ 0 per m and caustics in 0–1, got {beta} and {amp}"
            )));
        }
        if beta == 0.0 && amp == 0.0 {
            return Ok(());
        }
        if img.typ() != opencv::core::CV_8U
            || !img.is_continuous()
            || img.cols() != cam.width_px
            || img.rows() != cam.height_px
        {
            return Err(SimError::Invalid(
                "water applies to the continuous 8-bit gray frame the camera rendered".into(),
            ));
        }
        let kinv = cam
            .k()
            .try_inverse()
            .ok_or_else(|| SimError::Invalid("singular camera matrix".into()))?;
        let m = r_body_to_ned * cam.r_cam_to_body * kinv;
        let d = -pos_ned_m.z;
        let mut rng = crate::rng::SplitMix64::new(seed ^ 0xCA05_71C5);
        let base = rng.range(0.0, std::f64::consts::TAU);
        let waves: Vec<[f64; 3]> = (0..CAUSTIC_WAVES)
            .map(|i| {
                let dir = base
                    + i as f64 * std::f64::consts::TAU / CAUSTIC_WAVES as f64
                    + rng.range(-0.3, 0.3);
                let k = std::f64::consts::TAU / rng.range(0.2, 0.35);
                let omega = k * rng.range(0.15, 0.35);
                let phase = rng.range(0.0, std::f64::consts::TAU) - omega * t_s;
                [k * dir.cos(), k * dir.sin(), phase]
            })
            .collect();
        let b = self.mean_gray;
        let backscatter = b.round().clamp(0.0, 255.0) as u8;
        let w = cam.width_px as usize;
        let data = img.data_bytes_mut()?;
        if d <= 0.0 {
            // at or under the floor: no ray reaches it
            data.fill(backscatter);
            return Ok(());
        }
        let du = m.column(0).into_owned();
        for (v, row) in data.chunks_exact_mut(w).enumerate() {
            let r0 = m * Vector3::new(0.0, v as f64, 1.0);
            for (u, px) in row.iter_mut().enumerate() {
                let r = r0 + du * u as f64;
                if r.z <= 1e-9 {
                    *px = backscatter;
                    continue;
                }
                let s = d / r.z;
                let range = s * r.norm();
                let mut light = f64::from(*px);
                if amp > 0.0 {
                    let (n, e) = (pos_ned_m.x + s * r.x, pos_ned_m.y + s * r.y);
                    let sum: f64 = waves
                        .iter()
                        .map(|k| (k[0] * n + k[1] * e + k[2]).cos())
                        .sum();
                    let q = 0.5 + sum / (2.0 * CAUSTIC_WAVES as f64);
                    light *= 1.0 + amp * (q.powi(4) / CAUSTIC_MEAN - 1.0);
                }
                let t = (-beta * range).exp();
                *px = (light * t + b * (1.0 - t)).round().clamp(0.0, 255.0) as u8;
            }
        }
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

    /// A forward camera tilted 45° down, 0.4 m above the floor (the pool crawler's).
    fn pool_camera() -> (CameraModel, Matrix3<f64>, Vector3<f64>) {
        // camera x right, y down, z forward → body FRD: z along body x, tilted 45° down
        let fwd = Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        let tilt = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), -45f64.to_radians());
        let cam = CameraModel {
            focal_px: 277.0,
            cx_px: 160.0,
            cy_px: 120.0,
            width_px: 320,
            height_px: 240,
            r_cam_to_body: tilt.matrix() * fwd,
        };
        (cam, Matrix3::identity(), Vector3::new(0.0, 0.0, -0.4))
    }

    #[test]
    fn turbid_water_fades_the_far_floor_into_the_backscatter() {
        let tex = GroundTexture::procedural(3, 1024, 0.002).expect("texture");
        let r = Renderer::new(&tex).expect("renderer");
        let (cam, att, pos) = pool_camera();
        let mut clear = Mat::default();
        r.render(&pos, &att, &cam, &mut clear).expect("render");
        let mut murky = clear.clone();
        let c = crate::ImageConditions {
            turbidity_per_m: 1.5,
            ..crate::ImageConditions::default()
        };
        r.apply_water(&c, 1, 0.0, &pos, &att, &cam, &mut murky)
            .expect("water");
        let (a, b) = (
            clear.data_bytes().expect("a"),
            murky.data_bytes().expect("b"),
        );
        let kinv = cam.k().try_inverse().expect("k");
        let m = att * cam.r_cam_to_body * kinv;
        // every pixel: J·e^(−βr) + B·(1 − e^(−βr)) with r the range along its ray, to the rounding
        for (i, (&j, &seen)) in a.iter().zip(b).enumerate() {
            let (u, v) = ((i % 320) as f64, (i / 320) as f64);
            let ray = m * Vector3::new(u, v, 1.0);
            assert!(ray.z > 0.0, "the whole frame sees the floor");
            let range = 0.4 / ray.z * ray.norm();
            let t = (-1.5 * range).exp();
            let want = f64::from(j) * t + r.mean_gray * (1.0 - t);
            assert!((f64::from(seen) - want).abs() <= 0.5 + 1e-9, "pixel {i}");
        }
        // the far (top) rows keep less of their contrast than the near (bottom) rows
        let spread = |img: &[u8], rows: std::ops::Range<usize>| {
            let px: Vec<f64> = rows
                .flat_map(|v| img[v * 320..(v + 1) * 320].iter().map(|&p| f64::from(p)))
                .collect();
            let mu = px.iter().sum::<f64>() / px.len() as f64;
            (px.iter().map(|p| (p - mu).powi(2)).sum::<f64>() / px.len() as f64).sqrt()
        };
        let top = spread(b, 0..20) / spread(a, 0..20);
        let bottom = spread(b, 220..240) / spread(a, 220..240);
        assert!(
            top < bottom && top < 0.25 && bottom > 0.45,
            "{top} {bottom}"
        );
        // a ray above the horizon sees the backscatter alone
        let mut sky = clear.clone();
        let up = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        r.apply_water(&c, 1, 0.0, &pos, &up, &cam, &mut sky)
            .expect("water");
        let b0 = r.mean_gray.round() as u8;
        assert!(sky.data_bytes().expect("sky").iter().all(|&p| p == b0));
    }

    #[test]
    fn caustics_move_over_the_floor_and_keep_its_mean_light() {
        let (cam, att, pos) = pool_camera();
        // a floor of even gray, so the pattern is all there is
        let flat = GroundTexture {
            image: Mat::new_rows_cols_with_default(
                512,
                512,
                opencv::core::CV_8U,
                Scalar::all(60.0),
            )
            .expect("flat"),
            m_per_px: 0.002,
        };
        let r = Renderer::new(&flat).expect("renderer");
        let c = crate::ImageConditions {
            caustics: 0.3,
            ..crate::ImageConditions::default()
        };
        let lit = |seed: u64, t_s: f64| {
            let mut img = Mat::default();
            r.render(&pos, &att, &cam, &mut img).expect("render");
            r.apply_water(&c, seed, t_s, &pos, &att, &cam, &mut img)
                .expect("water");
            img.data_bytes().expect("img").to_vec()
        };
        let (a, again, later, other) = (lit(1, 0.0), lit(1, 0.0), lit(1, 0.5), lit(2, 0.0));
        assert_eq!(a, again, "seeded: the same pool at the same time");
        let mean = a.iter().map(|&p| f64::from(p)).sum::<f64>() / a.len() as f64;
        assert!((mean - 60.0).abs() < 6.0, "mean light {mean}");
        let (lo, hi) = (a.iter().min().copied(), a.iter().max().copied());
        assert!(lo < Some(45) && hi > Some(110), "pattern {lo:?}..{hi:?}");
        let moved = a
            .iter()
            .zip(&later)
            .filter(|(x, y)| x.abs_diff(**y) > 5)
            .count();
        assert!(moved > a.len() / 4, "{moved} pixels changed in 0.5 s");
        assert_ne!(a, other, "another flight, another pool");
    }
}
