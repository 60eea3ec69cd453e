//! The camera's lever arm on a ground vehicle: VO measures where the camera goes, a sequence's
//! ground truth is where the vehicle's reference point goes. A camera `L` metres ahead of that
//! point swings sideways by L·Δψ whenever the vehicle turns, so a turn on the spot moves the
//! camera and not the vehicle.
//!
//! A crawler, a tracked or wheeled robot moves along its heading, with no sideslip. So each step's
//! sideways motion of the camera is the lever arm's alone, and the sequence gives L by least
//! squares over its steps: lat_k = L·2 sin(Δψ_k / 2), with lat_k the step across the mean
//! heading of its two frames. On the vehicle the autopilot corrects the lever arm itself
//! (ArduPilot `VISO_POS_X`, PX4 `EKF2_EV_POS_X`). Only the evaluation against a ground truth
//! needs it.

use nalgebra::Vector2;

/// The lever arm fitted to a track: L (m, + ahead of the reference point), its standard
/// uncertainty from the fit's residuals, and the steps it used.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct LeverFit {
    pub l_m: f64,
    pub u_m: f64,
    pub steps: usize,
}

/// Steps whose heading changed by less than this say nothing of the lever arm, rad.
const MIN_TURN_RAD: f64 = 1e-4;

/// The camera's direction of travel across the mean heading of a step, and the lever arm's
/// sensitivity to it, for each step whose both ends have a heading.
fn sideways(est: &[Vector2<f64>], heading: &[Option<f64>]) -> Vec<(f64, f64)> {
    est.windows(2)
        .zip(heading.windows(2))
        .filter_map(|(p, h)| {
            let (h0, h1) = (h[0]?, h[1]?);
            let d = p[1] - p[0];
            let dpsi = crate::core::geometry::wrap_pi(h1 - h0);
            let mid = h0 + dpsi / 2.0;
            // north/east, heading from north towards east: across it, to the right
            let lat = -mid.sin() * d.x + mid.cos() * d.y;
            let g = 2.0 * (dpsi / 2.0).sin();
            (lat.is_finite() && g.is_finite()).then_some((lat, g))
        })
        .collect()
}

/// L from the track `est` (north/east, m) and its heading (rad, from north towards east; `None`
/// where there is none), over the steps that turned. `None` without at least three turning
/// steps.
pub fn fit(est: &[Vector2<f64>], heading: &[Option<f64>]) -> Option<LeverFit> {
    let s: Vec<(f64, f64)> = sideways(est, heading)
        .into_iter()
        .filter(|(_, g)| g.abs() > MIN_TURN_RAD)
        .collect();
    if s.len() < 3 {
        return None;
    }
    let sgg: f64 = s.iter().map(|(_, g)| g * g).sum();
    let l = s.iter().map(|(lat, g)| lat * g).sum::<f64>() / sgg;
    let rss: f64 = s.iter().map(|(lat, g)| (lat - l * g).powi(2)).sum();
    let u = (rss / (s.len() as f64 - 1.0) / sgg).sqrt();
    (l.is_finite() && u.is_finite()).then_some(LeverFit {
        l_m: l,
        u_m: u,
        steps: s.len(),
    })
}

/// The track of the reference point `l_m` behind the camera: each position less L along its
/// heading (positions without a heading are kept).
pub fn to_reference(est: &[Vector2<f64>], heading: &[Option<f64>], l_m: f64) -> Vec<Vector2<f64>> {
    est.iter()
        .zip(heading.iter().chain(std::iter::repeat(&None)))
        .map(|(p, h)| match h {
            Some(psi) => p - Vector2::new(psi.cos(), psi.sin()) * l_m,
            None => *p,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic run: the camera's track, its heading, the reference point's track.
    type Run = (Vec<Vector2<f64>>, Vec<Option<f64>>, Vec<Vector2<f64>>);

    /// A crawler that drives 1 m north, turns 90° right on the spot, drives 1 m east, its
    /// camera `l` ahead.
    fn crawler(l: f64, noise: f64) -> Run {
        let mut rng = vouch_sim::rng::SplitMix64::new(7);
        let (mut c, mut psi) = (Vector2::zeros(), 0.0f64);
        let (mut cams, mut hs, mut centres) = (Vec::new(), Vec::new(), Vec::new());
        let mut push = |c: Vector2<f64>, psi: f64, rng: &mut vouch_sim::rng::SplitMix64| {
            let n = Vector2::new(rng.normal(), rng.normal()) * noise;
            cams.push(c + Vector2::new(psi.cos(), psi.sin()) * l + n);
            hs.push(Some(psi));
            centres.push(c);
        };
        for _ in 0..20 {
            push(c, psi, &mut rng);
            c += Vector2::new(psi.cos(), psi.sin()) * 0.05;
        }
        for _ in 0..12 {
            push(c, psi, &mut rng);
            psi += std::f64::consts::FRAC_PI_2 / 12.0;
        }
        for _ in 0..20 {
            push(c, psi, &mut rng);
            c += Vector2::new(psi.cos(), psi.sin()) * 0.05;
        }
        (cams, hs, centres)
    }

    #[test]
    fn the_lever_arm_is_found_and_removed() {
        for l in [0.0, 0.3, -0.2] {
            let (cam, h, centre) = crawler(l, 0.0);
            let f = fit(&cam, &h).expect("fit");
            assert!((f.l_m - l).abs() < 1e-9, "{f:?} for {l}");
            assert_eq!(f.steps, 12);
            let back = to_reference(&cam, &h, f.l_m);
            let worst = back
                .iter()
                .zip(&centre)
                .map(|(a, b)| (a - b).norm())
                .fold(0.0, f64::max);
            assert!(worst < 1e-9, "{worst}");
        }
        // with 2 mm of noise per position: within its stated uncertainty's few multiples
        let (cam, h, _) = crawler(0.3, 0.002);
        let f = fit(&cam, &h).expect("fit");
        assert!((f.l_m - 0.3).abs() < 4.0 * f.u_m && f.u_m < 0.05, "{f:?}");
    }

    #[test]
    fn no_turn_no_lever_arm() {
        let est: Vec<Vector2<f64>> = (0..10)
            .map(|i| Vector2::new(0.1 * f64::from(i), 0.0))
            .collect();
        let h = vec![Some(0.0); 10];
        assert!(fit(&est, &h).is_none());
        // no heading at all (the autopilot's attitude gave it)
        assert!(fit(&est, &[None; 10]).is_none());
        assert_eq!(to_reference(&est, &[None; 10], 0.5), est);
    }
}
