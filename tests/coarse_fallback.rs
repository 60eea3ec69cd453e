//! The front end's coarse fallback: when KLT from the attitude prior cannot reach the answer (a
//! shift of a large part of the frame, a turn the prior does not know of), a coarse
//! rotation-invariant match finds the motion and KLT tracks again from it. Rendered over the
//! real Caliterra photograph, with the truth known; the same pairs with the fallback off fail.
//! Descriptor pairs (ORB) that fail take the coarse match's own correspondences.

mod common;

use common::*;
use nalgebra::Vector3;
use vouch::core::{Attitude, Estimator, FrameInput, ModelKind};
use vouch::frontend::{AssocPath, FrameOutcome, FrontEnd, FrontEndConfig};

const ALT_M: f64 = 50.0;
const W: i32 = 640;
const H: i32 = 480;
const FOCAL_PX: f64 = 554.0;

/// The pair (a at yaw `ya`, b at yaw `yb` moved by `d`) through a default front end with the
/// fallback `on`, the prior `prior` (None: no attitude prior at all); the displacement error
/// relative to the truth and |error| / σ per axis, or the reason for none; and the path.
fn pair(
    d: Vector3<f64>,
    ya: f64,
    yb: f64,
    prior: Option<(f64, f64)>,
    on: bool,
) -> (Result<(f64, [f64; 2]), String>, AssocPath) {
    pair_with(FrontEndConfig::default(), d, ya, yb, prior, on)
}

/// [`pair`] through a front end configured by `base` (its fallback set to `on`).
fn pair_with(
    base: FrontEndConfig,
    d: Vector3<f64>,
    ya: f64,
    yb: f64,
    prior: Option<(f64, f64)>,
    on: bool,
) -> (Result<(f64, [f64; 2]), String>, AssocPath) {
    let tex = caliterra(0.05);
    let scene = Scene::new(&tex, W, H, FOCAL_PX);
    let (atta, attb) = (
        Attitude::from_deg(0.0, 0.0, ya),
        Attitude::from_deg(0.0, 0.0, yb),
    );
    let pa = Vector3::new(0.0, 0.0, -ALT_M);
    let (a, b) = (scene.render(pa, atta), scene.render(pa + d, attb));
    let est = estimator_config(ModelKind::Attitude, scene.intr);
    let cfg = FrontEndConfig {
        coarse_fallback: on,
        ..base
    };
    let mut fe = FrontEnd::new(cfg, None).expect("front end");
    assert!(matches!(
        fe.push_frame(&a).expect("a"),
        FrameOutcome::First { .. }
    ));
    fe.set_motion_prior(prior.map(|(pa_deg, pb_deg)| {
        vouch::core::geometry::rotation_homography(
            &est.intrinsics,
            &est.mount,
            &Attitude::from_deg(0.0, 0.0, pa_deg),
            &Attitude::from_deg(0.0, 0.0, pb_deg),
        )
    }));
    let out = fe.push_frame(&b).expect("b");
    let path = fe.last_path();
    let r = match out {
        FrameOutcome::Pair { .. } => {
            let (fa, fb) = (
                FrameInput {
                    attitude: atta,
                    depth_m: ALT_M,
                    held_var: [0.0; 4],
                },
                FrameInput {
                    attitude: attb,
                    depth_m: ALT_M,
                    held_var: [0.0; 4],
                },
            );
            Estimator::new(est)
                .evaluate(&fa, &fb, fe.observation())
                .map(|s| {
                    let e = s.displacement_ne_m - ne(&d);
                    let c = s.terms.displacement_cov();
                    (
                        e.norm() / ne(&d).norm(),
                        [e.x.abs() / c.sigma_n_m(), e.y.abs() / c.sigma_e_m()],
                    )
                })
                .map_err(|e| e.to_string())
        }
        FrameOutcome::NoEstimate { reason, .. } => Err(reason.to_string()),
        o => Err(format!("{o:?}")),
    };
    (r, path)
}

/// The error of the pair within 3 of its stated σ per axis, and under `rel_max` of the step.
fn honest(r: Result<(f64, [f64; 2]), String>, rel_max: f64) {
    let (rel, k) = r.expect("the fallback finds it");
    assert!(rel < rel_max, "relative error {rel}");
    assert!(k[0] <= 3.0 && k[1] <= 3.0, "|error| / σ north, east: {k:?}");
}

#[test]
fn a_long_step_and_a_turn_the_prior_gets_wrong() {
    // 18 m north (40 % of the frame) while the vehicle turned 35° that the prior does not see
    // (a heading off by degrees, as logged headings are on the real survey). With the base-level
    // forward–backward check the fast path alone reaches 25° at this step; 35° it does not.
    let d = Vector3::new(18.0, 3.0, 0.0);
    let (off, _) = pair(d, 0.0, 35.0, Some((0.0, 0.0)), false);
    assert!(
        off.is_err(),
        "the fast path alone should fail here: {off:?}"
    );
    let (on, path) = pair(d, 0.0, 35.0, Some((0.0, 0.0)), true);
    assert!(
        matches!(path, AssocPath::KltCoarse | AssocPath::Coarse),
        "{path:?}"
    );
    honest(on, 0.02);
}

#[test]
fn a_half_turn_the_prior_does_not_know_of() {
    // the vehicle turned 180° between the frames; the front end has no attitude prior (the
    // estimator has the true attitudes)
    let d = Vector3::new(4.0, -3.0, 0.0);
    let (off, _) = pair(d, 20.0, 200.0, None, false);
    assert!(off.is_err(), "KLT cannot track a half turn: {off:?}");
    let (on, path) = pair(d, 20.0, 200.0, None, true);
    // KLT's window does not turn: the coarse match's own correspondences
    assert_eq!(path, AssocPath::Coarse);
    honest(on, 0.03);
}

#[test]
fn the_fast_path_is_untouched_where_it_works() {
    let (r, path) = pair(
        Vector3::new(3.0, -2.0, 0.0),
        20.0,
        21.0,
        Some((20.0, 21.0)),
        true,
    );
    honest(r, 0.01);
    assert_eq!(path, AssocPath::Klt);
}

#[test]
fn a_descriptor_pair_the_configured_match_loses() {
    // ORB's 300 features, 28 m north (65 % of the frame): the configured match's homography
    // comes out degenerate; the coarse match's own correspondences (1500 features) give it
    let orb = FrontEndConfig {
        detector: vouch::frontend::DetectorKind::Orb,
        ..FrontEndConfig::default()
    };
    let d = Vector3::new(28.0, 3.0, 0.0);
    let (off, path) = pair_with(orb.clone(), d, 0.0, 0.0, Some((0.0, 0.0)), false);
    assert!(off.is_err(), "{off:?}");
    assert_eq!(path, AssocPath::Descriptor);
    let (on, path) = pair_with(orb, d, 0.0, 0.0, Some((0.0, 0.0)), true);
    assert_eq!(path, AssocPath::Coarse);
    honest(on, 0.01);
}

/// The image translation (px, x and y) the front end measures for the pair (`a`, `b`) when the
/// motion prior is the pure image translation `seed_px`, tracking again from the consensus
/// when it lands more than `retrack_px` from the seed (0: never), the seed corrected by phase
/// correlation first with `phase`.
fn measured_shift(
    a: &opencv::core::Mat,
    b: &opencv::core::Mat,
    seed_px: [f64; 2],
    retrack_px: f64,
    phase: bool,
) -> [f64; 2] {
    let cfg = FrontEndConfig {
        klt_retrack_px: retrack_px,
        klt_prior_phase: phase,
        coarse_fallback: false,
        ..FrontEndConfig::default()
    };
    let mut fe = FrontEnd::new(cfg, None).expect("front end");
    assert!(matches!(
        fe.push_frame(a).expect("a"),
        FrameOutcome::First { .. }
    ));
    fe.set_motion_prior(Some([
        [1.0, 0.0, seed_px[0]],
        [0.0, 1.0, seed_px[1]],
        [0.0, 0.0, 1.0],
    ]));
    let out = fe.push_frame(b).expect("b");
    assert!(matches!(out, FrameOutcome::Pair { .. }), "{out:?}");
    centre_shift(&fe.observation().homography)
}

/// Where the image centre went under `h`, less where it was: the shift at the centre, px.
fn centre_shift(h: &[[f64; 3]; 3]) -> [f64; 2] {
    let (cx, cy) = (f64::from(W) / 2.0, f64::from(H) / 2.0);
    let w = h[2][0] * cx + h[2][1] * cy + h[2][2];
    [
        (h[0][0] * cx + h[0][1] * cy + h[0][2]) / w - cx,
        (h[1][0] * cx + h[1][1] * cy + h[1][2]) / w - cy,
    ]
}

#[test]
fn a_wrong_motion_prior_does_not_leak_into_the_measurement() {
    // dim, noisy, blurred frames (the degraded square's sunset, 20 dB, 1 px): some tracks end
    // where the prior started them, so a prior 3 px off moves the measured shift towards it.
    // Tracked again from the pair's own consensus, the prior's error leaks only as that
    // consensus' error does; with the prior's translation corrected by phase correlation
    // first (the default), the start no longer depends on the prior. Measured as the
    // difference between priors 3 px ahead of and behind the true shift (a common bias
    // cancels), over several noise draws.
    use vouch_sim::conditions::{apply, ConditionBuffers};
    let tex = caliterra(0.05);
    let scene = Scene::new(&tex, W, H, FOCAL_PX);
    let att = Attitude::from_deg(0.0, 0.0, 0.0);
    let pa = Vector3::new(0.0, 0.0, -ALT_M);
    let d = Vector3::new(0.0, 0.9, 0.0); // ≈ 10 px east: +x in the image
    let (clean_a, clean_b) = (scene.render(pa, att), scene.render(pa + d, att));
    let truth = measured_shift(&clean_a, &clean_b, [0.0, 0.0], 0.0, false);
    let cond = vouch_sim::ImageConditions {
        lighting: vouch_sim::Lighting::Sunset,
        snr_db: Some(20.0),
        blur_px: 1.0,
        ..Default::default()
    };
    let mut buf = ConditionBuffers::default();
    let (mut leak_once, mut leak_retracked, mut leak_phase) = (0.0, 0.0, 0.0);
    let draws = 6;
    for k in 0..draws {
        let (mut a, mut b) = (clean_a.clone(), clean_b.clone());
        apply(&cond, &mut a, 2 * k + 11, &mut buf).expect("conditions a");
        apply(&cond, &mut b, 2 * k + 12, &mut buf).expect("conditions b");
        for (retrack, phase, leak) in [
            (0.0, false, &mut leak_once),
            (0.5, false, &mut leak_retracked),
            (0.5, true, &mut leak_phase),
        ] {
            let ahead = measured_shift(&a, &b, [truth[0] + 3.0, truth[1]], retrack, phase);
            let behind = measured_shift(&a, &b, [truth[0] - 3.0, truth[1]], retrack, phase);
            // the fraction of the prior's 3 px error that reached the measurement
            *leak += (ahead[0] - behind[0]) / 6.0 / draws as f64;
        }
    }
    eprintln!(
        "leak of the prior's error: once {leak_once:.3}, tracked again {leak_retracked:.3}, \
         from the phase-corrected prior {leak_phase:.3}"
    );
    assert!(
        leak_once > 0.02,
        "the frames are not degraded enough to show the leak: {leak_once:.3}"
    );
    assert!(
        leak_retracked.abs() < 0.5 * leak_once,
        "tracked again from the consensus the leak should shrink: {leak_retracked:.3} vs {leak_once:.3}"
    );
    // what is left is the correlation's own lean towards whole half-resolution pixels, which
    // differs a little between the two priors (measured: 0.011 against 0.076 tracked again)
    assert!(
        leak_phase.abs() < 0.25 * leak_retracked.abs(),
        "from the phase-corrected prior almost none of its error should reach the step: \
         {leak_phase:.3} vs {leak_retracked:.3}"
    );
}

#[test]
fn a_descriptor_pair_without_matches_is_tracked_from_the_prior() {
    // ORB whose ratio test lets almost no match through (as dim, noisy or repetitive ground
    // does to real matches): the pair's keypoints are tracked by KLT from the motion prior
    let orb = FrontEndConfig {
        detector: vouch::frontend::DetectorKind::Orb,
        ratio_test: 0.05,
        ..FrontEndConfig::default()
    };
    let d = Vector3::new(1.5, -0.5, 0.0);
    let (off, path) = pair_with(orb.clone(), d, 10.0, 11.0, Some((10.0, 11.0)), false);
    assert!(off.is_err(), "{off:?}");
    assert_eq!(path, AssocPath::Descriptor);
    let (on, path) = pair_with(orb, d, 10.0, 11.0, Some((10.0, 11.0)), true);
    assert_eq!(path, AssocPath::DescriptorKlt);
    honest(on, 0.01);
}

#[test]
fn a_descriptor_pair_is_refined_by_klt_from_its_own_homography() {
    // ORB keypoints on the 640 px detection image's grid (3 full-size pixels at 1920): the
    // match's own fit is off by a large part of a pixel; KLT at full resolution from the
    // match's homography measures the same pair sub-pixel
    let orb = FrontEndConfig {
        detector: vouch::frontend::DetectorKind::Orb,
        ..FrontEndConfig::default()
    };
    let d = Vector3::new(3.0, -2.0, 0.0);
    let raw_cfg = FrontEndConfig {
        descriptor_refine: false,
        ..orb.clone()
    };
    let (raw, path) = pair_with(raw_cfg, d, 20.0, 21.0, Some((20.0, 21.0)), true);
    assert_eq!(path, AssocPath::Descriptor);
    let (refined, path) = pair_with(orb, d, 20.0, 21.0, Some((20.0, 21.0)), true);
    assert_eq!(path, AssocPath::DescriptorRefined);
    let (raw, refined) = (raw.expect("raw match"), refined.expect("refined"));
    println!(
        "relative error: match {:.5}, refined {:.5}",
        raw.0, refined.0
    );
    assert!(
        refined.0 * 3.0 < raw.0,
        "match {raw:?}, refined {refined:?}"
    );
    honest(Ok(refined), 0.002);
}

/// The pair (`a`, `b`) from a motion prior 2 px off the true shift `truth` (a prediction:
/// corrected by phase correlation), KLT's grey-level match on or off, the coarse fallback on:
/// the path it took, its inliers and the shift it measured (px).
fn exposure_pair(
    a: &opencv::core::Mat,
    b: &opencv::core::Mat,
    truth: [f64; 2],
    klt_gain: bool,
) -> (AssocPath, usize, [f64; 2]) {
    let cfg = FrontEndConfig {
        klt_gain,
        ..FrontEndConfig::default()
    };
    let mut fe = FrontEnd::new(cfg, None).expect("front end");
    assert!(matches!(
        fe.push_frame(a).expect("a"),
        FrameOutcome::First { .. }
    ));
    fe.set_motion_prior(Some([
        [1.0, 0.0, truth[0] + 2.0],
        [0.0, 1.0, truth[1] - 2.0],
        [0.0, 0.0, 1.0],
    ]));
    let out = fe.push_frame(b).expect("b");
    assert!(matches!(out, FrameOutcome::Pair { .. }), "{out:?}");
    let shift = centre_shift(&fe.observation().homography);
    (fe.last_path(), fe.observation().inliers(), shift)
}

#[test]
fn an_exposure_step_between_frames_keeps_the_fast_path() {
    // the camera's gain jumps between two frames (auto-exposure, a thermal camera's AGC), as
    // the simulator's exposure steps do: KLT compares grey levels as they are, so without the
    // match the pair falls to the coarse fallback; with it, the fast path tracks it as it
    // tracks the pair at one exposure, to the same shift
    use vouch_sim::conditions::{apply, ConditionBuffers};
    let tex = caliterra(0.05);
    let scene = Scene::new(&tex, W, H, FOCAL_PX);
    let att = Attitude::from_deg(0.0, 0.0, 0.0);
    let pa = Vector3::new(0.0, 0.0, -ALT_M);
    let d = Vector3::new(1.5, 2.0, 0.0); // the ground ≈ 22 px left and 17 px down the image
    let (a, b) = (scene.render(pa, att), scene.render(pa + d, att));
    // the steady pair's own shift is the reference (the prior 2 px off the nominal one)
    let (path, steady, truth) = exposure_pair(&a, &b, [-22.2, 16.6], true);
    assert_eq!(path, AssocPath::Klt);
    let mut buf = ConditionBuffers::default();
    for gain in [0.6, 1.6] {
        let mut stepped = b.clone();
        let cond = vouch_sim::ImageConditions {
            exposure_gain: gain,
            ..Default::default()
        };
        apply(&cond, &mut stepped, 5, &mut buf).expect("exposure");
        let (off_path, _, _) = exposure_pair(&a, &stepped, truth, false);
        let (on_path, inliers, shift) = exposure_pair(&a, &stepped, truth, true);
        eprintln!(
            "gain {gain}: without the match {off_path:?}; with it {on_path:?}, {inliers} inliers \
             (steady {steady}), shift {shift:?} (steady {truth:?})"
        );
        assert_ne!(
            off_path,
            AssocPath::Klt,
            "gain {gain}: the step should defeat KLT without the match"
        );
        assert_eq!(on_path, AssocPath::Klt, "gain {gain}");
        assert!(
            inliers as f64 >= 0.8 * steady as f64,
            "gain {gain}: {inliers} inliers against {steady} at one exposure"
        );
        assert!(
            (shift[0] - truth[0]).hypot(shift[1] - truth[1]) < 0.1,
            "gain {gain}: shift {shift:?} against {truth:?}"
        );
    }
}
