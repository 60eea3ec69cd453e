//! Frames, rotations and the pinhole camera.
//!
//! World: local NED (x north, y east, z down), metres. Body: FRD. Camera: x right, y down,
//! z along the optical axis. Angles in radians.

use super::dual::Scalar;
use nalgebra::{Matrix3, Vector3};

/// Wraps an angle difference to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let mut x = a % std::f64::consts::TAU;
    if x > std::f64::consts::PI {
        x -= std::f64::consts::TAU;
    } else if x <= -std::f64::consts::PI {
        x += std::f64::consts::TAU;
    }
    x
}

/// Vehicle attitude, body FRD relative to local NED (ZYX Euler: yaw, then pitch, then roll).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Attitude {
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
}

impl Attitude {
    pub fn from_deg(roll_deg: f64, pitch_deg: f64, yaw_deg: f64) -> Self {
        Self {
            roll_rad: roll_deg.to_radians(),
            pitch_rad: pitch_deg.to_radians(),
            yaw_rad: yaw_deg.to_radians(),
        }
    }
    /// Rotation taking body-frame vectors into NED.
    pub fn r_body_to_ned(&self) -> Matrix3<f64> {
        let m = rotation_zyx(self.roll_rad, self.pitch_rad, self.yaw_rad);
        Matrix3::from_fn(|r, c| m[r][c])
    }
}

/// ZYX rotation matrix `Rz(yaw)·Ry(pitch)·Rx(roll)` as rows, for any scalar (value or dual).
pub fn rotation_zyx<T: Scalar>(roll: T, pitch: T, yaw: T) -> [[T; 3]; 3] {
    let (sr, cr) = (roll.sin(), roll.cos());
    let (sp, cp) = (pitch.sin(), pitch.cos());
    let (sy, cy) = (yaw.sin(), yaw.cos());
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// Pinhole intrinsics in pixels (after undistortion).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    /// Focal length c, px.
    pub focal_px: f64,
    /// Principal point ε_o (column), px from the left edge.
    pub cx_px: f64,
    /// Principal point η_o (row), px from the top edge.
    pub cy_px: f64,
    pub width_px: u32,
    pub height_px: u32,
}

impl Intrinsics {
    /// Focal length in px from millimetres and the pixel pitch in micrometres (f/μ).
    pub fn focal_px_from_mm(focal_mm: f64, pixel_um: f64) -> f64 {
        focal_mm * 1e-3 / (pixel_um * 1e-6)
    }
    /// Camera matrix K (square pixels).
    pub fn k(&self) -> Matrix3<f64> {
        let (f, cx, cy) = (self.focal_px, self.cx_px, self.cy_px);
        Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0)
    }
    /// K⁻¹ (the focal length is positive for every configuration that validates).
    pub fn k_inv(&self) -> Matrix3<f64> {
        let (g, cx, cy) = (1.0 / self.focal_px, self.cx_px, self.cy_px);
        Matrix3::new(g, 0.0, -cx * g, 0.0, g, -cy * g, 0.0, 0.0, 1.0)
    }
    /// The horizontal field of view of focal length `focal_px` on an image `width_px` wide,
    /// degrees (the inverse of [`Self::from_hfov`]).
    pub fn hfov_deg_of(focal_px: f64, width_px: u32) -> f64 {
        2.0 * (f64::from(width_px) / 2.0 / focal_px).atan().to_degrees()
    }
    /// A nominal camera of horizontal field of view `hfov_deg`, principal point at the centre.
    pub fn from_hfov(width_px: u32, height_px: u32, hfov_deg: f64) -> Self {
        let f = f64::from(width_px) / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
        Self::centred(f, width_px, height_px)
    }
    /// Centred principal point, given focal and resolution.
    pub fn centred(focal_px: f64, width_px: u32, height_px: u32) -> Self {
        Self {
            focal_px,
            cx_px: f64::from(width_px) / 2.0,
            cy_px: f64::from(height_px) / 2.0,
            width_px,
            height_px,
        }
    }
}

/// Camera-to-body mounting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mount {
    /// Rotation taking camera-frame vectors into body FRD.
    pub r_cam_to_body: Matrix3<f64>,
}

impl Mount {
    /// The standard downward camera: optical axis along body +z (down), image right along body +y
    /// (right), image up along body +x (forward). At yaw 0 image-up is north and image-right east.
    pub fn downward() -> Self {
        Self {
            r_cam_to_body: Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
        }
    }
    /// The downward mount followed by a small mounting rotation (roll, pitch, yaw of the camera
    /// relative to its nominal downward orientation, applied in the body frame).
    pub fn downward_with_offset(offset: Attitude) -> Self {
        Self::downward().with_offset(offset)
    }
    /// This mount followed by a small mounting rotation applied in the body frame.
    pub fn with_offset(self, offset: Attitude) -> Self {
        Self {
            r_cam_to_body: offset.r_body_to_ned() * self.r_cam_to_body,
        }
    }
    /// Camera → NED rotation at attitude `att`.
    pub fn r_cam_to_ned(&self, att: &Attitude) -> Matrix3<f64> {
        att.r_body_to_ned() * self.r_cam_to_body
    }
    /// Forward-looking camera: optical axis along body +x, image right = body +y, image down = body +z.
    pub fn forward() -> Self {
        Self {
            r_cam_to_body: Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        }
    }
}

/// The image motion that the attitude change alone causes: the infinite homography
/// H = K·R_cur⊤·R_prev·K⁻¹ (R = camera → NED), mapping earlier-frame pixels to later-frame
/// pixels for points at infinity. A prior for tracking; translation is what remains.
pub fn rotation_homography(
    intr: &Intrinsics,
    mount: &Mount,
    prev: &Attitude,
    cur: &Attitude,
) -> [[f64; 3]; 3] {
    let (k, kinv) = (intr.k(), intr.k_inv());
    let (rp, rc) = (mount.r_cam_to_ned(prev), mount.r_cam_to_ned(cur));
    let h = k * rc.transpose() * rp * kinv;
    let mut out = [[0.0; 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = h[(r, c)] / h[(2, 2)];
        }
    }
    out
}

/// The image motion of the ground plane when the camera also moves `d_ned_m` between the two
/// frames, at `height_m` above the ground at the earlier frame: the plane-induced homography
/// H = K·R_c⊤·(I − d·e_z⊤/h)·R_p·K⁻¹ (R = camera → NED; e_z = down). With no usable height, the
/// rotation alone ([`rotation_homography`]). A prior for tracking.
pub fn plane_homography(
    intr: &Intrinsics,
    mount: &Mount,
    prev: &Attitude,
    cur: &Attitude,
    d_ned_m: &Vector3<f64>,
    height_m: f64,
) -> [[f64; 3]; 3] {
    if !(height_m > 0.0 && height_m.is_finite() && d_ned_m.iter().all(|v| v.is_finite())) {
        return rotation_homography(intr, mount, prev, cur);
    }
    let (k, kinv) = (intr.k(), intr.k_inv());
    let (rp, rc) = (mount.r_cam_to_ned(prev), mount.r_cam_to_ned(cur));
    let plane = Matrix3::identity() - d_ned_m * Vector3::z().transpose() / height_m;
    let h = k * rc.transpose() * plane * rp * kinv;
    let mut out = [[0.0; 3]; 3];
    if h[(2, 2)].abs() < 1e-12 || !h.iter().all(|v| v.is_finite()) {
        return rotation_homography(intr, mount, prev, cur);
    }
    for (r, row) in out.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = h[(r, c)] / h[(2, 2)];
        }
    }
    out
}

/// Direction in the camera frame of the ray through pixel (u, v), with z = 1.
pub fn pixel_ray<T: Scalar>(u: T, v: T, cx: T, cy: T, focal: T) -> [T; 3] {
    [(u - cx) / focal, (v - cy) / focal, T::cst(1.0)]
}

/// `m · v` for a 3×3 of rows.
pub fn mul3<T: Scalar>(m: &[[T; 3]; 3], v: &[T; 3]) -> [T; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// Rows of a nalgebra matrix as constants of scalar type `T`.
pub fn rows_of<T: Scalar>(m: &Matrix3<f64>) -> [[T; 3]; 3] {
    let mut out = [[T::cst(0.0); 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = T::cst(m[(r, c)]);
        }
    }
    out
}

/// `a · b` for 3×3 matrices of rows.
pub fn matmul3<T: Scalar>(a: &[[T; 3]; 3], b: &[[T; 3]; 3]) -> [[T; 3]; 3] {
    let mut out = [[T::cst(0.0); 3]; 3];
    for (r, row) in out.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = a[r][0] * b[0][c] + a[r][1] * b[1][c] + a[r][2] * b[2][c];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn downward_mount_maps_image_axes_to_ned_at_yaw_zero() {
        let m = Mount::downward().r_cam_to_body;
        // image right (cam +x) -> east, image up (cam -y) -> north, optical axis -> down
        assert_eq!(m * Vector3::x(), Vector3::y());
        assert_eq!(m * -Vector3::y(), Vector3::x());
        assert_eq!(m * Vector3::z(), Vector3::z());
        assert!((m.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn yaw_rotates_north_to_east() {
        let r = Attitude::from_deg(0.0, 0.0, 90.0).r_body_to_ned();
        let v = r * Vector3::x();
        assert!((v - Vector3::y()).norm() < 1e-12);
        // positive pitch raises the nose: body +x gets a negative (up) z component
        let p = Attitude::from_deg(0.0, 10.0, 0.0).r_body_to_ned() * Vector3::x();
        assert!(p.z < 0.0);
    }

    #[test]
    fn focal_from_thesis_camera() {
        let f = Intrinsics::focal_px_from_mm(24.0, 21.8);
        assert!((f - 1100.917).abs() < 1e-3);
    }
}
