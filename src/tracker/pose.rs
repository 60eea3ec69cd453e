//! The pose as the autopilot receives it: the 6×6 pose covariance (x, y, z, roll, pitch, yaw)
//! as its 21-float upper triangle, row-major — MAVLink's ODOMETRY / VISION_POSITION_ESTIMATE
//! layout, which the iceoryx2 pose payload carries too. The one conversion each way.

use crate::core::Cov2;

/// Index of each element of the upper triangle: (row, col) ↦ row·6 − row(row−1)/2 + col − row.
pub const fn cov21_index(row: usize, col: usize) -> usize {
    row * 6 - row * (row.saturating_sub(1)) / 2 + col - row
}

/// x–x (north), x–y, y–y (east), z–z (down), roll, pitch, yaw variances in the triangle.
pub const XX: usize = cov21_index(0, 0);
pub const XY: usize = cov21_index(0, 1);
pub const YY: usize = cov21_index(1, 1);
pub const ZZ: usize = cov21_index(2, 2);
pub const ROLL: usize = cov21_index(3, 3);
pub const PITCH: usize = cov21_index(4, 4);
pub const YAW: usize = cov21_index(5, 5);

/// The 21-float upper triangle (row-major) of the 6×6 pose covariance from the horizontal
/// 2×2, the vertical variance and the angle variances (what each firmware makes of it:
/// [`crate::mavlink::firmware`]).
pub fn pose_cov21(h: &Cov2, var_d_m2: f64, var_ang_rad2: [f64; 3]) -> [f32; 21] {
    let mut m = [[0.0f64; 6]; 6];
    m[0][0] = h.var_n_m2();
    m[1][1] = h.var_e_m2();
    m[0][1] = h.cov_ne_m2();
    m[1][0] = h.cov_ne_m2();
    m[2][2] = var_d_m2;
    for (i, v) in var_ang_rad2.iter().enumerate() {
        m[3 + i][3 + i] = *v;
    }
    let mut out = [0.0f32; 21];
    for (r, row) in m.iter().enumerate() {
        for (c, v) in row.iter().enumerate().skip(r) {
            out[cov21_index(r, c)] = *v as f32;
        }
    }
    out
}

/// The horizontal 2×2 of a 21-float pose covariance (the inverse of [`pose_cov21`]'s
/// horizontal part; clipped to PSD).
pub fn cov2_of_cov21(c: &[f32; 21]) -> Cov2 {
    let (a, b, d) = (f64::from(c[XX]), f64::from(c[XY]), f64::from(c[YY]));
    Cov2::from_sample(nalgebra::Matrix2::new(a, b, b, d))
}

/// A horizontal position beyond this from the start is not an estimate, m.
pub const MAX_POSITION_M: f64 = 1.0e6;
/// A stated position variance beyond this (σ = 10 km) is not a measurement, m².
pub const MAX_POSITION_VAR_M2: f64 = 1.0e8;

/// Why a pose must not reach the autopilot.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum PoseRejected {
    #[error("position not finite or beyond {MAX_POSITION_M} m: {0:?}")]
    Position([f64; 3]),
    #[error("attitude not finite: {0:?}")]
    Attitude([f64; 3]),
    #[error("covariance not finite, not positive, or beyond {MAX_POSITION_VAR_M2} m² (x {xx}, y {yy}, z {zz})")]
    Covariance { xx: f32, yy: f32, zz: f32 },
}

/// Checks that a pose may be sent: finite and bounded position and attitude, a finite, positive,
/// bounded covariance (positive variances, |c_xy| ≤ σx·σy).
///
/// # Errors
/// What is wrong with it.
pub fn check(p: &vouch_hal::payload::PoseSample) -> Result<(), PoseRejected> {
    let [x, y, z] = p.position_ned_m;
    if !(x.is_finite() && y.is_finite() && z.is_finite())
        || x.abs().max(y.abs()).max(z.abs()) > MAX_POSITION_M
    {
        return Err(PoseRejected::Position(p.position_ned_m));
    }
    if !p.attitude_rad.iter().all(|a| a.is_finite()) {
        return Err(PoseRejected::Attitude(p.attitude_rad));
    }
    let c = &p.pose_covariance;
    let (xx, yy, zz) = (c[XX], c[YY], c[ZZ]);
    let var_ok = |v: f32| v.is_finite() && v > 0.0 && f64::from(v) <= MAX_POSITION_VAR_M2;
    let angles_ok = [c[ROLL], c[PITCH], c[YAW]]
        .iter()
        .all(|v| v.is_finite() && *v >= 0.0);
    let corr_ok = c[XY].is_finite()
        && f64::from(c[XY]).abs() <= (f64::from(xx) * f64::from(yy)).sqrt() * (1.0 + 1e-5);
    if !(var_ok(xx)
        && var_ok(yy)
        && var_ok(zz)
        && angles_ok
        && corr_ok
        && c.iter().all(|v| v.is_finite()))
    {
        return Err(PoseRejected::Covariance { xx, yy, zz });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_layout_matches_ardupilot_pos_err() {
        let mut h = Cov2::from_sigmas(0.3, 0.4);
        h.add_outer(&nalgebra::Vector2::new(0.1, 0.1), 1.0);
        let c = pose_cov21(&h, 0.0009, [1e-6, 2e-6, 3e-6]);
        let pos_err = (f64::from(c[0]) + f64::from(c[6]) + f64::from(c[11])).sqrt();
        let want = (h.var_n_m2() + h.var_e_m2() + 0.0009).sqrt();
        assert!((pos_err - want).abs() < 1e-6);
        assert!((f64::from(c[1]) - h.cov_ne_m2()).abs() < 1e-7);
        assert!((f64::from(c[15]) - 1e-6).abs() < 1e-12 && (f64::from(c[18]) - 2e-6).abs() < 1e-12);
        assert!((f64::from(c[20]) - 3e-6).abs() < 1e-12);
        // angErr as ArduPilot reads it
        let ang = (f64::from(c[15]) + f64::from(c[18]) + f64::from(c[20])).sqrt();
        assert!((ang - 6e-6f64.sqrt()).abs() < 1e-6);
        assert_eq!(
            [XX, XY, YY, ZZ, ROLL, PITCH, YAW],
            [0, 1, 6, 11, 15, 18, 20]
        );
        let mut p = vouch_hal::payload::PoseSample {
            position_ned_m: [1.0, 2.0, -3.0],
            pose_covariance: c,
            ..Default::default()
        };
        assert_eq!(check(&p), Ok(()));
        p.position_ned_m[0] = 9e37;
        assert!(matches!(check(&p), Err(PoseRejected::Position(_))));
        p.position_ned_m[0] = 1.0;
        p.pose_covariance[XX] = f32::INFINITY;
        assert!(matches!(check(&p), Err(PoseRejected::Covariance { .. })));
        p.pose_covariance[XX] = 0.0;
        assert!(check(&p).is_err(), "a zero variance claims certainty");
        p.pose_covariance[XX] = c[XX];
        p.pose_covariance[XY] = 10.0;
        assert!(
            check(&p).is_err(),
            "|c_xy| beyond σx·σy is not a covariance"
        );
        let back = cov2_of_cov21(&c);
        assert!((back.var_n_m2() - h.var_n_m2()).abs() < 1e-6);
        assert!((back.cov_ne_m2() - h.cov_ne_m2()).abs() < 1e-6);
        assert!((back.var_e_m2() - h.var_e_m2()).abs() < 1e-6);
    }
}
