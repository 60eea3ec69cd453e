//! Nadir model (thesis section 2.2.1, eq 2.1–2.6).
//!
//! Δ = −(h/c)·R(ψ)·M·Δp̄ with Δp̄ the mean inlier disparity (px), h the altitude (m), c the focal
//! length in px (= f/μ), M the camera-to-body block of the mounting and R(ψ) the heading. The
//! minus sign: the image of the ground moves opposite to the camera. Uncertainty:
//! Σ_Δ = J·Σ_Δp·Jᵀ (J = ∂(n,e)/∂(u,v) = −(h/c)·R(ψ)·M, which carries heading and the u–v
//! coupling) plus the altimeter (u_h, via ∂Δ/∂h = Δ/h), the focal length (u_f, via
//! ∂Δ/∂c = −Δ/c) and the heading (u_ψ, via ∂Δ/∂ψ = [−Δe, Δn]).
//! The model assumes the optical axis is vertical: camera tilt biases it (the attitude model
//! does not).

use super::covariance::{Cov2, StepTerms};
use super::geometry::wrap_pi;
use super::geometry::{Intrinsics, Mount};
use super::model::{Contributions, FrameInput, ModelInput, ModelStep};
use super::observation::NoEstimate;
use super::sources::DisparityStatistic;
use nalgebra::{Matrix2, SMatrix, Vector2};

/// J = ∂(n, e)/∂(u, v) of eq 2.1 for altitude `h_m`, heading `yaw_rad`.
pub fn jacobian(h_m: f64, yaw_rad: f64, intr: &Intrinsics, mount: &Mount) -> Matrix2<f64> {
    let m = mount.r_cam_to_body.fixed_view::<2, 2>(0, 0).into_owned();
    let (s, c) = yaw_rad.sin_cos();
    let r = Matrix2::new(c, -s, s, c);
    -(h_m / intr.focal_px) * r * m
}

/// Displacement and uncertainty terms of one frame pair by the nadir model.
///
/// # Errors
/// [`NoEstimate::TooFewInliers`] with fewer than two inliers (no spread to estimate),
/// [`NoEstimate::InvalidSensorInput`] for a non-finite or non-positive altitude.
pub fn step(input: &ModelInput<'_>) -> Result<ModelStep, NoEstimate> {
    let (obs, prev, cur) = input.valid()?;
    let (intr, mount, model) = (input.intrinsics, input.mount, input.uncertainty);
    let n = obs.pairs.len();
    if n < 2 {
        return Err(NoEstimate::TooFewInliers);
    }
    let h = 0.5 * (prev.depth_m + cur.depth_m);
    let yaw = prev.attitude.yaw_rad + 0.5 * wrap_pi(cur.attitude.yaw_rad - prev.attitude.yaw_rad);
    let j = jacobian(h, yaw, intr, mount);
    let dp = Vector2::new(obs.mean_disparity_px[0], obs.mean_disparity_px[1]);
    if !dp.iter().all(|v| v.is_finite()) {
        return Err(NoEstimate::TooFewInliers);
    }
    let disp = j * dp;
    let c = obs.disparity_cov_px2;
    let spread = Cov2::from_sample(Matrix2::new(c[0][0], c[0][1], c[1][0], c[1][1]));
    let sigma_dp = match model.disparity {
        DisparityStatistic::Spread => spread,
        DisparityStatistic::StandardError => spread.scaled(1.0 / n as f64),
    }
    .scaled(model.pixel_scale * model.pixel_scale);
    let mut independent = Cov2::zero();
    independent.add_jsj(&j, &sigma_dp);

    let s = &model.sigmas;
    // h = (h_prev + h_cur)/2 and ψ likewise, so each frame carries half the sensitivity.
    let g_h = disp / (2.0 * h);
    let g_yaw = Vector2::new(-disp.y, disp.x) * 0.5;
    let zero = Vector2::zeros();
    let frame = SMatrix::<f64, 2, 4>::from_columns(&[g_yaw, zero, zero, g_h]);
    let u_c = s.u_focal_rel * intr.focal_px;
    let g_c = -disp / intr.focal_px;
    // the model reads yaw and depth only
    let frame_vars = |f: &FrameInput| {
        [
            s.u_yaw_rad.powi(2) + f.held_var[0],
            0.0,
            0.0,
            s.u_depth_m.powi(2) + f.held_var[3],
        ]
    };
    let terms = StepTerms {
        independent,
        prev_frame: frame,
        cur_frame: frame,
        prev_vars: frame_vars(prev),
        cur_vars: frame_vars(cur),
        calib: SMatrix::<f64, 2, 3>::from_columns(&[g_c, zero, zero]),
        calib_vars: [u_c * u_c, 0.0, 0.0],
    };
    let mut contributions = Contributions::new();
    let mut one = |name: &'static str, g: &Vector2<f64>, var: f64| {
        let mut c = Cov2::zero();
        c.add_outer(g, 2.0 * var);
        let _ = contributions.push((name, c.triple()));
    };
    one("altitude", &g_h, s.u_depth_m.powi(2));
    one("yaw", &g_yaw, s.u_yaw_rad.powi(2));
    one("focal", &g_c, u_c * u_c / 2.0);
    let _ = contributions.push(("disparity", independent.triple()));
    Ok(ModelStep {
        displacement_ne_m: disp,
        terms,
        contributions,
        keypoints_used: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_angles() {
        assert!((wrap_pi(3.5 * std::f64::consts::PI) + 0.5 * std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.1) + 0.1).abs() < 1e-15);
    }

    #[test]
    fn jacobian_at_yaw_zero_maps_image_right_to_west() {
        let intr = Intrinsics::centred(1000.0, 640, 480);
        let j = jacobian(50.0, 0.0, &intr, &Mount::downward());
        // +u (image right) motion of the scene = camera moved east... in reverse: west
        assert!((j[(1, 0)] + 0.05).abs() < 1e-12);
        // +v (image down) scene motion = camera moved north
        assert!((j[(0, 1)] - 0.05).abs() < 1e-12);
        assert_eq!(j[(0, 0)], 0.0);
    }
}
