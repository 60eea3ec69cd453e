//! MAVLink's representations of vouch's quantities: attitude as a quaternion (w, x, y, z) of the
//! ZYX Euler angles, through nalgebra.

use crate::core::Attitude;
use nalgebra::{Quaternion, UnitQuaternion};

/// Quaternion (w, x, y, z) of a ZYX attitude (body FRD → NED).
pub fn quaternion(a: &Attitude) -> [f32; 4] {
    let q = UnitQuaternion::from_euler_angles(a.roll_rad, a.pitch_rad, a.yaw_rad);
    [q.w as f32, q.i as f32, q.j as f32, q.k as f32]
}

/// ZYX attitude of a quaternion (w, x, y, z), normalised; `None` when it is not finite or
/// has (almost) zero length.
pub fn from_quaternion(q: [f32; 4]) -> Option<Attitude> {
    let [w, x, y, z] = q.map(f64::from);
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !(n.is_finite() && n > 1e-6) {
        return None;
    }
    let (roll_rad, pitch_rad, yaw_rad) = UnitQuaternion::from_quaternion(q).euler_angles();
    Some(Attitude {
        roll_rad,
        pitch_rad,
        yaw_rad,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_of_yaw() {
        let q = quaternion(&Attitude::from_deg(0.0, 0.0, 90.0));
        assert!((q[0] - 0.70710677).abs() < 1e-6 && (q[3] - 0.70710677).abs() < 1e-6);
    }

    #[test]
    fn quaternion_round_trip() {
        let a = Attitude::from_deg(10.0, -20.0, 135.0);
        let b = from_quaternion(quaternion(&a)).expect("unit");
        for (x, y) in [
            (a.roll_rad, b.roll_rad),
            (a.pitch_rad, b.pitch_rad),
            (a.yaw_rad, b.yaw_rad),
        ] {
            assert!((x - y).abs() < 1e-6);
        }
        // the quaternion's matrix is the attitude's
        let r = UnitQuaternion::from_euler_angles(a.roll_rad, a.pitch_rad, a.yaw_rad)
            .to_rotation_matrix()
            .into_inner();
        assert!((r - a.r_body_to_ned()).norm() < 1e-12);
        assert!(from_quaternion([0.0; 4]).is_none());
        assert!(from_quaternion([f32::NAN, 0.0, 0.0, 1.0]).is_none());
    }
}
