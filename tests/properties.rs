//! Properties that must hold for any input in range (proptest): the stated covariance is finite
//! and positive semi-definite whatever the (finite, physically possible) pair and sensors, or
//! there is no estimate; the autopilot-to-companion time mapping never overflows or panics and
//! keeps a steady clock steady; a pose that is sent is finite and bounded.

use nalgebra::Vector2;
use proptest::prelude::*;
use vouch::core::{
    Attitude, Cov2, Estimator, EstimatorConfig, FrameInput, FrameSample, Intrinsics, KeypointPair,
    ModelKind, Mount, PairObservation, StepInput, StepStatus, UncertaintyModel,
};
use vouch::mavlink::timesync::TimeSync;

fn psd(c: &Cov2) -> bool {
    let m = c.matrix();
    m.iter().all(|v| v.is_finite())
        && m[(0, 0)] >= -1e-9
        && m[(1, 1)] >= -1e-9
        && m.determinant() >= -1e-6 * (1.0 + m.abs().max().powi(2))
}

prop_compose! {
    fn attitude()(r in -3.0f64..3.0, p in -1.5f64..1.5, y in -6.0f64..6.0) -> Attitude {
        Attitude { roll_rad: r, pitch_rad: p, yaw_rad: y }
    }
}

prop_compose! {
    fn observation(w: f64, h: f64)(pts in prop::collection::vec(
        ((0.0..w, 0.0..h), (-200.0f64..200.0, -200.0f64..200.0)), 0..60)) -> PairObservation {
        let mut o = PairObservation::with_capacity(pts.len());
        for ((u, v), (du, dv)) in pts {
            o.pairs.push(KeypointPair { prev_px: [u, v], cur_px: [u + du, v + dv] });
        }
        o.residual_sigma_px = [0.5, 0.5];
        o.update_disparity_stats();
        o
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    /// Any finite, in-range pair: an update whose covariance is finite and PSD, or a reasoned
    /// no-estimate; never a NaN, never a panic.
    #[test]
    fn covariance_is_finite_and_psd(
        obs in observation(640.0, 480.0),
        a0 in attitude(), a1 in attitude(),
        d0 in 0.01f64..1.0e5, d1 in 0.01f64..1.0e5,
        focal in 1.0f64..1.0e6,
        nadir in any::<bool>(),
    ) {
        let cfg = EstimatorConfig {
            model: if nadir { ModelKind::Nadir } else { ModelKind::Attitude },
            intrinsics: Intrinsics::centred(focal, 640, 480),
            mount: Mount::downward(),
            uncertainty: UncertaintyModel::default(),
        };
        let mut est = Estimator::new_at(cfg, Vector2::zeros());
        let frame = |id: u64, att: Attitude, d: f64| FrameSample {
            frame_id: id,
            t_us: id * 100_000,
            sensors: FrameInput { attitude: att, depth_m: d, held_var: [0.0; 4], },
        };
        let out = est.step(&StepInput {
            prev: frame(0, a0, d0),
            cur: frame(1, a1, d1),
            observation: Ok(&obs),
    link_velocity_ne_m_s: None,
        });
        prop_assert!(psd(&out.cov), "{:?} {:?}", out.status, out.cov);
        if out.status == StepStatus::Updated {
            prop_assert!(out.pos_ne_m.x.is_finite() && out.pos_ne_m.y.is_finite());
            prop_assert!(psd(&out.displacement_cov));
        }
    }

    /// The boot clock of any sequence of (arrival, boot time) maps without overflow to a time
    /// that is finite; a steady autopilot clock stays steady (no reboot, offsets preserved).
    #[test]
    fn time_mapping_never_overflows(
        start_ms in any::<u32>(),
        arrivals in prop::collection::vec((0u64..50_000, any::<u32>(), any::<bool>()), 1..200),
    ) {
        let mut ts = TimeSync::default();
        let mut now = 1_000_000u64;
        let mut boot = start_ms;
        let mut steady = true;
        for (dt_us, random_ms, use_random) in arrivals {
            now += dt_us;
            boot = if use_random {
                steady = false;
                random_ms
            } else {
                boot.wrapping_add((dt_us / 1000) as u32)
            };
            let _ = ts.on_message(now, boot);
        }
        if steady {
            prop_assert_eq!(ts.reboots, 0);
            prop_assert_eq!(ts.rejected, 0);
        }
        prop_assert!(ts.offset_us().is_some());
    }

    /// What FrameStep's pose check lets through is finite and bounded.
    #[test]
    fn sent_poses_are_finite_and_bounded(
        x in prop::num::f64::ANY, y in prop::num::f64::ANY,
        vn in prop::num::f32::ANY, ve in prop::num::f32::ANY, cne in prop::num::f32::ANY,
    ) {
        let mut c = [0.0f32; 21];
        c[vouch::tracker::pose::XX] = vn;
        c[vouch::tracker::pose::YY] = ve;
        c[vouch::tracker::pose::XY] = cne;
        c[vouch::tracker::pose::ZZ] = 0.01;
        let p = vouch_hal::payload::PoseSample {
            position_ned_m: [x, y, -10.0],
            pose_covariance: c,
            ..Default::default()
        };
        if vouch::tracker::pose::check(&p).is_ok() {
            prop_assert!(x.is_finite() && y.is_finite());
            prop_assert!(vn > 0.0 && ve > 0.0 && vn.is_finite() && ve.is_finite());
            prop_assert!(f64::from(cne).abs() <= (f64::from(vn) * f64::from(ve)).sqrt() * 1.0001);
        }
    }
}
