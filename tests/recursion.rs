//! The estimator's recursion reproduces the closed form of eq 2.6 (thesis Figure 2.7), and the
//! covariance behaves as it must: grows with every step, grows while tracking is lost.

use vouch::core::recursive::{closed_form, metres_per_px};
use vouch::core::{
    Attitude, DisparityStatistic, EpochCorrelation, Estimator, EstimatorConfig, FrameInput,
    FrameSample, Intrinsics, KeypointPair, ModelKind, Mount, NoEstimate, PairObservation,
    SourceSigmas, StepInput, UncertaintyModel,
};

/// An observation whose disparities have sample standard deviation exactly `u_px` on both axes.
fn observation(u_px: f64, shift_px: [f64; 2]) -> PairObservation {
    let mut obs = PairObservation::with_capacity(64);
    // four points at ±u·√(3/4)… simpler: ±a symmetric, 4 points per axis gives s² = 4a²/3
    let a = u_px * (3.0f64 / 4.0).sqrt();
    for (du, dv) in [(a, a), (-a, -a), (a, -a), (-a, a)] {
        obs.pairs.push(KeypointPair {
            prev_px: [100.0, 100.0],
            cur_px: [100.0 + shift_px[0] + du, 100.0 + shift_px[1] + dv],
        });
    }
    obs.update_disparity_stats();
    obs
}

fn frame(id: u64, depth_m: f64) -> FrameSample {
    FrameSample {
        frame_id: id,
        t_us: id * 250_000,
        sensors: FrameInput {
            attitude: Attitude::default(),
            depth_m,
            held_var: [0.0; 4],
        },
    }
}

#[test]
fn nadir_recursion_matches_eq_2_6() {
    let focal_px = 24.0e-3 / 21.8e-6;
    let u = UncertaintyModel {
        sigmas: SourceSigmas {
            u_depth_m: 0.0,
            u_focal_rel: 0.0,
            u_yaw_rad: 0.0,
            u_x0_m: 0.1,
            u_y0_m: 0.1,
            ..SourceSigmas::default()
        },
        disparity: DisparityStatistic::Spread,
        epochs: EpochCorrelation::Independent,
        ..UncertaintyModel::default()
    };
    let cfg = EstimatorConfig {
        model: ModelKind::Nadir,
        intrinsics: Intrinsics::centred(focal_px, 1920, 1080),
        mount: Mount::downward(),
        uncertainty: u,
    };
    let m = metres_per_px(24.0, 21.8, 50.0);
    for u_dp in [2.0, 10.0, 18.0] {
        let mut est = Estimator::new(cfg);
        let obs = observation(u_dp, [0.0, -20.0]);
        assert!((obs.disparity_cov_px2[0][0].sqrt() - u_dp).abs() < 1e-9);
        for i in 1..=20u64 {
            let out = est.step(&StepInput {
                prev: frame(i - 1, 50.0),
                cur: frame(i, 50.0),
                observation: Ok(&obs),
                link_velocity_ne_m_s: None,
            });
            let want = closed_form(i as u32, u_dp, m, 0.1);
            assert!(
                (out.cov.sigma_n_m() - want).abs() < 1e-9,
                "step {i}: {} vs {want}",
                out.cov.sigma_n_m()
            );
            assert!((out.cov.sigma_e_m() - want).abs() < 1e-9);
        }
        if u_dp == 10.0 {
            assert!(
                3.0 * est.covariance().sigma_n_m() > 5.0,
                "Figure 2.7: U > 5 m after 20 estimates at 10 px"
            );
        }
    }
}

#[test]
fn covariance_grows_each_step_and_while_lost() {
    let cfg = EstimatorConfig {
        model: ModelKind::Attitude,
        intrinsics: Intrinsics::centred(1109.0, 1920, 1080),
        mount: Mount::downward(),
        uncertainty: UncertaintyModel::default(),
    };
    let mut est = Estimator::new(cfg);
    let obs = observation(0.5, [5.0, 3.0]);
    let mut last = est.covariance().var_n_m2() + est.covariance().var_e_m2();
    let mut last_d = nalgebra::Vector2::zeros();
    for i in 1..=10u64 {
        let out = est.step(&StepInput {
            prev: frame(i - 1, 50.0),
            cur: frame(i, 50.0),
            observation: Ok(&obs),
            link_velocity_ne_m_s: None,
        });
        let tr = out.cov.var_n_m2() + out.cov.var_e_m2();
        assert!(tr > last, "trace must grow without aiding");
        last = tr;
        last_d = out.displacement_ne_m;
    }
    let p = est.position_ne_m();
    let out = est.step(&StepInput {
        prev: frame(10, 50.0),
        cur: frame(11, 50.0),
        observation: Err(NoEstimate::TooFewInliers),
        link_velocity_ne_m_s: None,
    });
    // no measurement: predicted one frame on with the last velocity VO measured
    assert!(
        (out.pos_ne_m - (p + last_d)).norm() < 1e-9,
        "predicted with the last velocity: {:?} vs {:?}",
        out.pos_ne_m,
        p + last_d
    );
    assert!(
        out.cov.var_n_m2() + out.cov.var_e_m2() > last,
        "covariance keeps growing while lost"
    );
    // invalid altitude is refused with a reason
    let out = est.step(&StepInput {
        prev: frame(11, f64::NAN),
        cur: frame(12, 50.0),
        observation: Ok(&obs),
        link_velocity_ne_m_s: None,
    });
    assert_eq!(
        out.status,
        vouch::core::StepStatus::NoEstimate(NoEstimate::InvalidSensorInput)
    );
}
