//! Real-texture pairs: a camera rendered over the Caliterra aerial photograph and a procedural
//! texture, moved by a known translation at a known altitude. Every detector must recover the
//! displacement within 1 % of truth and inside its own k = 2 bound.

mod common;

use common::*;
use nalgebra::Vector3;
use vouch::core::{Attitude, FrameInput, ModelKind};
use vouch::frontend::{DetectorKind, FrontEnd, ALL_DETECTORS};
use vouch_sim::GroundTexture;

const ALT_M: f64 = 50.0;
const W: i32 = 640;
const H: i32 = 480;
const FOCAL_PX: f64 = 554.0;

fn check_texture(name: &str, tex: &GroundTexture) {
    let scene = Scene::new(tex, W, H, FOCAL_PX);
    let truth = Vector3::new(3.1, -2.3, 0.0);
    let att = Attitude::from_deg(0.0, 0.0, 20.0);
    let pa = Vector3::new(0.0, 0.0, -ALT_M);
    let pb = pa + truth;
    let a = scene.render(pa, att);
    let b = scene.render(pb, att);
    let fa = FrameInput {
        attitude: att,
        depth_m: ALT_M,
        held_var: [0.0; 4],
    };
    let mut failures = Vec::new();
    for det in ALL_DETECTORS {
        for model in [ModelKind::Attitude, ModelKind::Nadir] {
            let est = estimator_config(model, scene.intr);
            match measure_pair(detector_config(det), &est, &a, &b, fa, fa) {
                Ok((s, inliers)) => {
                    let err = s.displacement_ne_m - ne(&truth);
                    let cov = s.terms.displacement_cov();
                    let rel = err.norm() / ne(&truth).norm();
                    let (kn, ke) = (err.x.abs() / cov.sigma_n_m(), err.y.abs() / cov.sigma_e_m());
                    println!(
                        "{name:10} {:6} {:8} inliers {inliers:4} err {:+.4} {:+.4} m rel {:.3}% sigma {:.4} {:.4} |e|/s {kn:.2} {ke:.2}",
                        det.as_str(),
                        model.as_str(),
                        err.x,
                        err.y,
                        100.0 * rel,
                        cov.sigma_n_m(),
                        cov.sigma_e_m()
                    );
                    if rel > 0.01 || kn > 2.0 || ke > 2.0 {
                        failures.push(format!(
                            "{} {}: rel {:.3}%, |e|/σ {kn:.2} {ke:.2}",
                            det.as_str(),
                            model.as_str(),
                            100.0 * rel
                        ));
                    }
                }
                Err(e) => failures.push(format!(
                    "{} {}: no estimate: {e}",
                    det.as_str(),
                    model.as_str()
                )),
            }
        }
    }
    assert!(failures.is_empty(), "{name}: {failures:#?}");
}

#[test]
fn caliterra_pairs_every_detector_within_1_percent_and_k2() {
    check_texture("caliterra", &caliterra(0.08));
}

#[test]
fn procedural_pairs_every_detector_within_1_percent_and_k2() {
    check_texture(
        "procedural",
        &GroundTexture::procedural(7, 2048, 0.08).expect("texture"),
    );
}

/// The nadir model's reading of a tilted pair, predicted without images: a grid of ground points
/// projected through both cameras gives the exact disparities the nadir model averages.
fn nadir_prediction(
    scene: &Scene,
    pa: &Vector3<f64>,
    aa: Attitude,
    pb: &Vector3<f64>,
    ab: Attitude,
) -> nalgebra::Vector2<f64> {
    use vouch::core::{KeypointPair, PairObservation};
    use vouch_sim::project_ground_point;
    let mut obs = PairObservation::with_capacity(4096);
    for i in -40..=40 {
        for j in -40..=40 {
            let g = nalgebra::Vector2::new(f64::from(i), f64::from(j)) * 0.5 + ne(pa);
            let (Some(p), Some(q)) = (
                project_ground_point(&g, pa, &aa.r_body_to_ned(), &scene.cam),
                project_ground_point(&g, pb, &ab.r_body_to_ned(), &scene.cam),
            ) else {
                continue;
            };
            let inside = |v: &nalgebra::Vector2<f64>| {
                v.x >= 0.0 && v.y >= 0.0 && v.x < f64::from(W) && v.y < f64::from(H)
            };
            if inside(&p) && inside(&q) {
                obs.pairs.push(KeypointPair {
                    prev_px: [p.x, p.y],
                    cur_px: [q.x, q.y],
                });
            }
        }
    }
    obs.update_disparity_stats();
    let est = estimator_config(ModelKind::Nadir, scene.intr);
    let fa = FrameInput {
        attitude: aa,
        depth_m: -pa.z,
        held_var: [0.0; 4],
    };
    let fb = FrameInput {
        attitude: ab,
        depth_m: -pb.z,
        held_var: [0.0; 4],
    };
    vouch::core::Estimator::new(est)
        .evaluate(&fa, &fb, &obs)
        .expect("nadir prediction")
        .displacement_ne_m
}

#[test]
fn tilted_camera_attitude_model_within_1_percent_nadir_biased_as_predicted() {
    let scene = Scene::new(&caliterra(0.08), W, H, FOCAL_PX);
    let truth = Vector3::new(3.1, -2.3, 0.0);
    let (aa, ab) = (
        Attitude::from_deg(7.0, -5.0, 20.0),
        Attitude::from_deg(-5.0, 9.0, 23.0),
    );
    let pa = Vector3::new(0.0, 0.0, -ALT_M);
    let pb = pa + truth;
    let (a, b) = (scene.render(pa, aa), scene.render(pb, ab));
    let fa = FrameInput {
        attitude: aa,
        depth_m: ALT_M,
        held_var: [0.0; 4],
    };
    let fb = FrameInput {
        attitude: ab,
        depth_m: ALT_M,
        held_var: [0.0; 4],
    };
    let predicted = nadir_prediction(&scene, &pa, aa, &pb, ab);
    let predicted_bias = predicted - ne(&truth);
    // first order: a tilt change δ moves the image by c·tan δ, read as h·tan δ on the ground
    let first_order = ALT_M * (12.0f64.to_radians().tan().hypot(14.0f64.to_radians().tan()));
    println!(
        "predicted nadir bias {:.3} m (first-order {:.3} m) for a {:.3} m move",
        predicted_bias.norm(),
        first_order,
        ne(&truth).norm()
    );
    assert!(predicted_bias.norm() > 0.5 * first_order && predicted_bias.norm() < 1.5 * first_order);
    let mut failures = Vec::new();
    for det in ALL_DETECTORS {
        let att = measure_pair(
            detector_config(det),
            &estimator_config(ModelKind::Attitude, scene.intr),
            &a,
            &b,
            fa,
            fb,
        );
        let nad = measure_pair(
            detector_config(det),
            &estimator_config(ModelKind::Nadir, scene.intr),
            &a,
            &b,
            fa,
            fb,
        );
        match (att, nad) {
            (Ok((sa, n)), Ok((sn, _))) => {
                let err = sa.displacement_ne_m - ne(&truth);
                let cov = sa.terms.displacement_cov();
                let rel = err.norm() / ne(&truth).norm();
                let bias = sn.displacement_ne_m - ne(&truth);
                let miss = (bias - predicted_bias).norm() / predicted_bias.norm();
                println!(
                    "{:6} inliers {n:4} attitude err {:.4} m ({:.3}%, |e|/σ {:.2} {:.2}); nadir bias {:.3} m, {:.1}% off prediction",
                    det.as_str(),
                    err.norm(),
                    100.0 * rel,
                    err.x.abs() / cov.sigma_n_m(),
                    err.y.abs() / cov.sigma_e_m(),
                    bias.norm(),
                    100.0 * miss
                );
                if rel > 0.01
                    || err.x.abs() > 2.0 * cov.sigma_n_m()
                    || err.y.abs() > 2.0 * cov.sigma_e_m()
                {
                    failures.push(format!(
                        "{}: attitude model error {:.3}%",
                        det.as_str(),
                        100.0 * rel
                    ));
                }
                // the nadir model must be wrong by the predicted amount and direction
                if miss > 0.1 || bias.norm() < 0.5 * ne(&truth).norm() {
                    failures.push(format!(
                        "{}: nadir bias {:.3} m vs predicted {:.3} m",
                        det.as_str(),
                        bias.norm(),
                        predicted_bias.norm()
                    ));
                }
            }
            (a, n) => failures.push(format!(
                "{}: no estimate: {:?} / {:?}",
                det.as_str(),
                a.err(),
                n.err()
            )),
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A stream of frames through a descriptor detector: each pair's correspondences come from that
/// pair only (OpenCV's matchers append to their output; a regression once let every frame's
/// matches pile onto the next pair's, and indices of old frames ran out of range).
#[test]
fn descriptor_matches_do_not_pile_up_over_a_stream() {
    let tex = common::caliterra(0.05);
    let scene = common::Scene::new(&tex, 640, 480, 554.0);
    for (d, ratio) in [
        (DetectorKind::Orb, 0.0),
        (DetectorKind::Orb, 0.8),
        (DetectorKind::Akaze, 0.8),
    ] {
        // both matcher paths: cross-checked best match, and k-NN with the ratio test
        let cfg = vouch::frontend::FrontEndConfig {
            ratio_test: ratio,
            ..common::detector_config(d)
        };
        let mut fe = FrontEnd::new(cfg, None).expect("front end");
        let mut sizes = Vec::new();
        for i in 0..6 {
            let img = scene.render(
                nalgebra::Vector3::new(0.5 * f64::from(i), 0.0, -40.0),
                Attitude::from_deg(0.0, 0.0, 0.0),
            );
            fe.push_frame(&img).expect("push");
            if i > 0 {
                let n = fe.correspondences().0.len();
                assert!(
                    n <= fe.features_in_last_frame(),
                    "{d:?} frame {i}: {n} correspondences from {} features",
                    fe.features_in_last_frame()
                );
                sizes.push(n);
            }
        }
        assert!(sizes.iter().all(|n| *n > 20), "{d:?}: {sizes:?}");
    }
}
