//! Attitude-compensated model (thesis section 2.2.7, eq 2.10–2.15) and its uncertainty (eq 2.16).
//!
//! For a keypoint seen at (ε, η) the camera ray β = [ε−ε_o, η−η_o, c] (camera frame, divided by c)
//! is rotated into NED by the mounting and the attitude R(φ, θ, γ) and intersected with the
//! ground plane a depth d below the camera: g = d·r/r_z, the keypoint's horizontal offset from
//! the camera. The ground point is fixed, so P_i = P_{i−1} + g_{i−1} − g_i (the structure of
//! eq 2.15, with its sign typos resolved geometrically), and the displacement is the mean over
//! all inlier keypoints.
//!
//! The 15 sensitivity coefficients of eq 2.16 are exact partial derivatives, computed in one
//! pass with forward-mode dual numbers ([`super::dual::Dual`]); a test checks them against
//! central finite differences.

use super::covariance::{Cov2, StepTerms};
use super::dual::{Dual, Scalar};
use super::geometry::{matmul3, mul3, pixel_ray, rotation_zyx, rows_of, Intrinsics};
use super::model::{Contributions, FrameInput, ModelInput, ModelStep};
use super::observation::{KeypointPair, NoEstimate, PairObservation};
use super::sources::{DepthSource, PixelAveraging, PixelSigma, SOURCE_NAMES};
use nalgebra::{Matrix2, SMatrix, Vector2};

/// Number of inputs of eq 2.15 (the sources of eq 2.16, b1…b15).
pub const N_INPUTS: usize = 15;
pub const D_PREV: usize = 0;
pub const D_CUR: usize = 1;
pub const EPS_CUR: usize = 2;
pub const EPS_PREV: usize = 3;
pub const ETA_CUR: usize = 4;
pub const ETA_PREV: usize = 5;
pub const EPS_O: usize = 6;
pub const ETA_O: usize = 7;
pub const FOCAL: usize = 8;
pub const YAW_CUR: usize = 9;
pub const PITCH_CUR: usize = 10;
pub const ROLL_CUR: usize = 11;
pub const YAW_PREV: usize = 12;
pub const PITCH_PREV: usize = 13;
pub const ROLL_PREV: usize = 14;

const PIXEL_INPUTS: [usize; 4] = [EPS_CUR, EPS_PREV, ETA_CUR, ETA_PREV];
/// Smallest downward component of a unit-z ray that still counts as reaching the ground.
const MIN_RAY_DOWN: f64 = 1e-3;

/// Horizontal offset (north, east, m) of the ground point seen at pixel (u, v), from the camera.
#[allow(clippy::too_many_arguments)]
pub fn ground_offset<T: Scalar>(
    u: T,
    v: T,
    cx: T,
    cy: T,
    focal: T,
    roll: T,
    pitch: T,
    yaw: T,
    depth: T,
    r_cam_to_body: &[[T; 3]; 3],
) -> Option<[T; 2]> {
    let ray_c = pixel_ray(u, v, cx, cy, focal);
    let r_cam_to_ned = matmul3(&rotation_zyx(roll, pitch, yaw), r_cam_to_body);
    let r = mul3(&r_cam_to_ned, &ray_c);
    if r[2].val() < MIN_RAY_DOWN {
        return None;
    }
    let s = depth / r[2];
    Some([r[0] * s, r[1] * s])
}

/// Eq 2.15 for one keypoint: P_i − P_{i−1} = g_{i−1} − g_i, as a function of the 15 inputs.
pub fn keypoint_displacement<T: Scalar>(
    x: &[T; N_INPUTS],
    r_cam_to_body: &[[T; 3]; 3],
) -> Option<[T; 2]> {
    let gp = ground_offset(
        x[EPS_PREV],
        x[ETA_PREV],
        x[EPS_O],
        x[ETA_O],
        x[FOCAL],
        x[ROLL_PREV],
        x[PITCH_PREV],
        x[YAW_PREV],
        x[D_PREV],
        r_cam_to_body,
    )?;
    let gc = ground_offset(
        x[EPS_CUR],
        x[ETA_CUR],
        x[EPS_O],
        x[ETA_O],
        x[FOCAL],
        x[ROLL_CUR],
        x[PITCH_CUR],
        x[YAW_CUR],
        x[D_CUR],
        r_cam_to_body,
    )?;
    Some([gp[0] - gc[0], gp[1] - gc[1]])
}

/// The 15 input values for one keypoint pair.
pub fn inputs(
    p: &KeypointPair,
    prev: &FrameInput,
    cur: &FrameInput,
    intr: &Intrinsics,
) -> [f64; N_INPUTS] {
    let mut x = [0.0; N_INPUTS];
    x[D_PREV] = prev.depth_m;
    x[D_CUR] = cur.depth_m;
    x[EPS_CUR] = p.cur_px[0];
    x[EPS_PREV] = p.prev_px[0];
    x[ETA_CUR] = p.cur_px[1];
    x[ETA_PREV] = p.prev_px[1];
    x[EPS_O] = intr.cx_px;
    x[ETA_O] = intr.cy_px;
    x[FOCAL] = intr.focal_px;
    x[YAW_CUR] = cur.attitude.yaw_rad;
    x[PITCH_CUR] = cur.attitude.pitch_rad;
    x[ROLL_CUR] = cur.attitude.roll_rad;
    x[YAW_PREV] = prev.attitude.yaw_rad;
    x[PITCH_PREV] = prev.attitude.pitch_rad;
    x[ROLL_PREV] = prev.attitude.roll_rad;
    x
}

/// Value and the 2×15 sensitivity matrix (rows: north, east) of eq 2.15 for one keypoint.
pub fn sensitivities(
    x: &[f64; N_INPUTS],
    r_cam_to_body: &[[f64; 3]; 3],
) -> Option<([f64; 2], SMatrix<f64, 2, N_INPUTS>)> {
    let mut xd = [Dual::<N_INPUTS>::cst(0.0); N_INPUTS];
    for (i, v) in x.iter().enumerate() {
        xd[i] = Dual::var(*v, i);
    }
    let mut r = [[Dual::<N_INPUTS>::cst(0.0); 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, e) in row.iter_mut().enumerate() {
            *e = Dual::cst(r_cam_to_body[i][j]);
        }
    }
    let d = keypoint_displacement(&xd, &r)?;
    let mut jac = SMatrix::<f64, 2, N_INPUTS>::zeros();
    for k in 0..N_INPUTS {
        jac[(0, k)] = d[0].d[k];
        jac[(1, k)] = d[1].d[k];
    }
    Some(([d[0].v, d[1].v], jac))
}

/// Per-axis keypoint localisation uncertainty (u_ε, u_η) for this pair, px.
pub fn pixel_sigmas(obs: &PairObservation, sigma: &PixelSigma) -> [f64; 2] {
    match *sigma {
        PixelSigma::Fixed { u_eps_px, u_eta_px } => [u_eps_px, u_eta_px],
        PixelSigma::Measured { floor_px } => {
            let s = obs.residual_sigma_px;
            let f = |v: f64| {
                if v.is_finite() {
                    (v / std::f64::consts::SQRT_2).max(floor_px)
                } else {
                    floor_px
                }
            };
            [f(s[0]), f(s[1])]
        }
    }
}

/// Displacement and uncertainty terms of one frame pair by the attitude-compensated model.
///
/// # Errors
/// [`NoEstimate::TooFewInliers`] with no inliers, [`NoEstimate::RayMissesGround`] when no inlier
/// ray reaches the ground, [`NoEstimate::InvalidSensorInput`] for non-finite inputs.
pub fn step(input: &ModelInput<'_>) -> Result<ModelStep, NoEstimate> {
    let (obs, prev, cur) = input.valid()?;
    let (intr, mount, model) = (input.intrinsics, input.mount, input.uncertainty);
    if obs.pairs.is_empty() {
        return Err(NoEstimate::TooFewInliers);
    }
    let r_cb: [[f64; 3]; 3] = rows_of(&mount.r_cam_to_body);
    let mut sum = Vector2::zeros();
    let mut sum_jac = SMatrix::<f64, 2, N_INPUTS>::zeros();
    // Σ_j g_j·g_jᵀ for the sources that are independent per keypoint.
    let mut sq = [Matrix2::<f64>::zeros(); N_INPUTS];
    let mut used = 0usize;
    for p in &obs.pairs {
        let x = inputs(p, prev, cur, intr);
        let Some((d, jac)) = sensitivities(&x, &r_cb) else {
            continue;
        };
        used += 1;
        sum += Vector2::new(d[0], d[1]);
        sum_jac += jac;
        for k in PIXEL_INPUTS.iter().copied().chain([D_PREV, D_CUR]) {
            let g = jac.column(k);
            sq[k] += g * g.transpose();
        }
    }
    if used == 0 {
        return Err(NoEstimate::RayMissesGround);
    }
    let n = used as f64;
    let disp = sum / n;
    let mean_jac = sum_jac / n;
    let s = &model.sigmas;
    let [u_eps, u_eta] = pixel_sigmas(obs, &model.pixel_sigma).map(|u| u * model.pixel_scale);
    let mut var = [0.0; N_INPUTS];
    var[EPS_CUR] = u_eps * u_eps;
    var[EPS_PREV] = u_eps * u_eps;
    var[ETA_CUR] = u_eta * u_eta;
    var[ETA_PREV] = u_eta * u_eta;
    var[D_PREV] = s.u_depth_m * s.u_depth_m + prev.held_var[3];
    var[D_CUR] = s.u_depth_m * s.u_depth_m + cur.held_var[3];
    var[EPS_O] = s.u_principal_px * s.u_principal_px;
    var[ETA_O] = var[EPS_O];
    let u_c = s.u_focal_rel * intr.focal_px;
    var[FOCAL] = u_c * u_c;
    // a frame's attitude and depth: the source's u, and what holding a value added
    var[YAW_CUR] = s.u_yaw_rad * s.u_yaw_rad + cur.held_var[0];
    var[YAW_PREV] = s.u_yaw_rad * s.u_yaw_rad + prev.held_var[0];
    var[PITCH_CUR] = s.u_pitch_rad * s.u_pitch_rad + cur.held_var[1];
    var[PITCH_PREV] = s.u_pitch_rad * s.u_pitch_rad + prev.held_var[1];
    var[ROLL_CUR] = s.u_roll_rad * s.u_roll_rad + cur.held_var[2];
    var[ROLL_PREV] = s.u_roll_rad * s.u_roll_rad + prev.held_var[2];

    let per_keypoint = |k: usize| -> bool {
        PIXEL_INPUTS.contains(&k)
            || (model.depth_source == DepthSource::PerKeypoint && (k == D_PREV || k == D_CUR))
    };
    let mut contributions = Contributions::new();
    let mut independent = Cov2::zero();
    for k in 0..N_INPUTS {
        let mut c = Cov2::zero();
        if per_keypoint(k)
            && (model.pixel_averaging == PixelAveraging::Independent || !PIXEL_INPUTS.contains(&k))
        {
            c = Cov2::from_sample(sq[k] * (var[k] / (n * n)));
        } else {
            c.add_outer(&mean_jac.column(k).into_owned(), var[k]);
        }
        if per_keypoint(k) {
            independent.add(&c);
        }
        // capacity is N_INPUTS + spare, so this never fails
        let _ = contributions.push((SOURCE_NAMES[k], c.triple()));
    }
    let col = |k: usize| mean_jac.column(k).into_owned();
    let zero = Vector2::zeros();
    let depth_col = |k: usize| {
        if model.depth_source == DepthSource::Altimeter {
            col(k)
        } else {
            zero
        }
    };
    let terms = StepTerms {
        independent,
        prev_frame: SMatrix::from_columns(&[
            col(YAW_PREV),
            col(PITCH_PREV),
            col(ROLL_PREV),
            depth_col(D_PREV),
        ]),
        cur_frame: SMatrix::from_columns(&[
            col(YAW_CUR),
            col(PITCH_CUR),
            col(ROLL_CUR),
            depth_col(D_CUR),
        ]),
        prev_vars: [var[YAW_PREV], var[PITCH_PREV], var[ROLL_PREV], var[D_PREV]],
        cur_vars: [var[YAW_CUR], var[PITCH_CUR], var[ROLL_CUR], var[D_CUR]],
        calib: SMatrix::from_columns(&[col(FOCAL), col(EPS_O), col(ETA_O)]),
        calib_vars: [var[FOCAL], var[EPS_O], var[ETA_O]],
    };
    Ok(ModelStep {
        displacement_ne_m: disp,
        terms,
        contributions,
        keypoints_used: used,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::geometry::{Attitude, Mount};

    fn finite_difference(x: &[f64; N_INPUTS], r: &[[f64; 3]; 3], k: usize) -> [f64; 2] {
        let h = 1e-6 * x[k].abs().max(1.0);
        let mut xp = *x;
        let mut xm = *x;
        xp[k] += h;
        xm[k] -= h;
        let fp = keypoint_displacement(&xp, r).expect("ray hits ground");
        let fm = keypoint_displacement(&xm, r).expect("ray hits ground");
        [(fp[0] - fm[0]) / (2.0 * h), (fp[1] - fm[1]) / (2.0 * h)]
    }

    #[test]
    fn sensitivities_match_finite_differences_at_several_attitudes() {
        let intr = Intrinsics::centred(1109.0, 1920, 1080);
        let attitudes = [
            (
                Attitude::from_deg(0.0, 0.0, 0.0),
                Attitude::from_deg(0.0, 0.0, 0.0),
            ),
            (
                Attitude::from_deg(5.0, -3.0, 30.0),
                Attitude::from_deg(4.0, -2.0, 31.0),
            ),
            (
                Attitude::from_deg(-10.0, 8.0, -120.0),
                Attitude::from_deg(-7.0, 10.0, -118.0),
            ),
            (
                Attitude::from_deg(2.0, 15.0, 179.0),
                Attitude::from_deg(-3.0, 12.0, -179.0),
            ),
        ];
        for mount in [
            Mount::downward(),
            Mount::downward_with_offset(Attitude::from_deg(3.0, -4.0, 10.0)),
        ] {
            let r: [[f64; 3]; 3] = rows_of(&mount.r_cam_to_body);
            for (a, b) in attitudes {
                let prev = FrameInput {
                    attitude: a,
                    depth_m: 50.0,
                    held_var: [0.0; 4],
                };
                let cur = FrameInput {
                    attitude: b,
                    depth_m: 49.2,
                    held_var: [0.0; 4],
                };
                for kp in [
                    KeypointPair {
                        prev_px: [100.0, 200.0],
                        cur_px: [140.0, 260.0],
                    },
                    KeypointPair {
                        prev_px: [1500.0, 900.0],
                        cur_px: [1480.0, 850.0],
                    },
                    KeypointPair {
                        prev_px: [960.0, 540.0],
                        cur_px: [961.0, 541.0],
                    },
                ] {
                    let x = inputs(&kp, &prev, &cur, &intr);
                    let (_, jac) = sensitivities(&x, &r).expect("ray hits ground");
                    for k in 0..N_INPUTS {
                        let fd = finite_difference(&x, &r, k);
                        for axis in 0..2 {
                            let an = jac[(axis, k)];
                            let rel =
                                (an - fd[axis]).abs() / an.abs().max(fd[axis].abs()).max(1e-3);
                            assert!(
                                rel < 1e-6,
                                "source {} axis {axis}: dual {an} vs fd {} (rel {rel:e})",
                                SOURCE_NAMES[k],
                                fd[axis]
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn level_flight_reduces_to_the_nadir_formula() {
        // At zero attitude, eq 2.15 gives Δ = -(d/c)·(pixel motion) rotated into NED.
        let intr = Intrinsics::centred(1000.0, 640, 480);
        let f = FrameInput {
            attitude: Attitude::default(),
            depth_m: 50.0,
            held_var: [0.0; 4],
        };
        let kp = KeypointPair {
            prev_px: [300.0, 200.0],
            cur_px: [310.0, 220.0],
        };
        let r: [[f64; 3]; 3] = rows_of(&Mount::downward().r_cam_to_body);
        let d = keypoint_displacement(&inputs(&kp, &f, &f, &intr), &r).expect("hits");
        // image moved right (+u) and down (+v): camera moved west and north
        assert!((d[0] - 20.0 * 0.05).abs() < 1e-12, "north {}", d[0]);
        assert!((d[1] + 10.0 * 0.05).abs() < 1e-12, "east {}", d[1]);
    }
}
