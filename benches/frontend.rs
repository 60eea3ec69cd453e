//! Per-stage timings of the front end and the models, for every detector at three resolutions.
//! OpenCV is held to one thread so the figures are per core.
//!
//! `cargo bench --bench frontend` runs all; `cargo bench --bench frontend -- 1920x1080/mef` one
//! group. Stages: `detect` (gray conversion, checks, detection, bucketing, descriptors),
//! `associate` (matching or KLT), `ransac` (homography + inlier statistics), `pair` (a whole
//! frame pushed in stream mode = the per-frame-pair cost), `model` (eq 2.15 values),
//! `uncertainty` (the attitude model step with its 15 exact sensitivities and their combination)
//! and, for the default, `prior_phase` (the motion prior's translation corrected by phase
//! correlation before KLT: part of `pair`) and `pair_exposure` (`pair` with the later frame at
//! 1.4 times the gain: the earlier frame's grey levels matched to it before KLT,
//! `frontend.klt_gain`).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::Vector3;
use opencv::core::Mat;
use opencv::prelude::MatTraitConst;
use std::hint::black_box;
use std::time::Duration;
use vouch::core::attitude::{inputs, keypoint_displacement};
use vouch::core::geometry::rows_of;
use vouch::core::{
    Attitude, Estimator, EstimatorConfig, FrameInput, Intrinsics, ModelKind, Mount,
    UncertaintyModel,
};
use vouch::frontend::phase::PhaseAligner;
use vouch::frontend::{FrontEnd, FrontEndConfig, ALL_DETECTORS};
use vouch_sim::{CameraModel, GroundTexture, Renderer};

const RESOLUTIONS: [(i32, i32); 3] = [(640, 480), (1280, 720), (1920, 1080)];

fn frames(tex: &GroundTexture, w: i32, h: i32) -> (Mat, Mat, Intrinsics) {
    // the thesis camera's field of view (c = 1109 px at 1920 wide), at any resolution
    let focal = 1109.0 * f64::from(w) / 1920.0;
    let intr = Intrinsics::centred(focal, w as u32, h as u32);
    let cam = CameraModel {
        focal_px: focal,
        cx_px: intr.cx_px,
        cy_px: intr.cy_px,
        width_px: w,
        height_px: h,
        r_cam_to_body: Mount::downward().r_cam_to_body,
    };
    let r = Renderer::new(tex).expect("renderer");
    let att = Attitude::from_deg(1.0, -1.5, 10.0).r_body_to_ned();
    let mut a = Mat::default();
    let mut b = Mat::default();
    // delivery cruise: 5 m/s at 4 fps, 50 m up
    r.render(&Vector3::new(0.0, 0.0, -50.0), &att, &cam, &mut a)
        .expect("render");
    r.render(&Vector3::new(1.25, 0.1, -50.0), &att, &cam, &mut b)
        .expect("render");
    (a, b, intr)
}

fn configs() -> Vec<(String, FrontEndConfig)> {
    let mut v = vec![("default".to_string(), FrontEndConfig::default())];
    for d in ALL_DETECTORS {
        v.push((
            d.as_str().to_string(),
            FrontEndConfig {
                detector: d,
                ..FrontEndConfig::default()
            },
        ));
    }
    v
}

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

fn bench(c: &mut Criterion) {
    opencv::core::set_num_threads(1).expect("threads");
    let tex = GroundTexture::procedural(11, 4096, 0.03).expect("texture");
    let filter: Option<String> = std::env::var("VOUCH_BENCH_ONLY").ok();
    for (w, h) in RESOLUTIONS {
        let (a, b, intr) = frames(&tex, w, h);
        for (name, cfg) in configs() {
            if filter.as_deref().is_some_and(|f| f != name) {
                continue;
            }
            let mut g = c.benchmark_group(format!("{w}x{h}/{name}"));
            g.sample_size(10)
                .warm_up_time(Duration::from_millis(300))
                .measurement_time(Duration::from_secs(2));
            let mut fe = FrontEnd::new(cfg.clone(), None).expect("front end");
            g.bench_function(BenchmarkId::from_parameter("pair"), |bch| {
                let mut flip = false;
                fe.push_frame(&a).expect("a");
                bch.iter(|| {
                    flip = !flip;
                    // the frames alternate a → b → a: the front end's own constant-velocity
                    // prior would point the wrong way every time, so each pair starts KLT from
                    // no motion (the stream case is `vouch bench frontend`)
                    fe.set_motion_prior(Some(IDENTITY));
                    black_box(fe.push_frame(if flip { &b } else { &a }).expect("push"))
                })
            });
            if name == "default" {
                let mut brighter = Mat::default();
                b.convert_to(&mut brighter, -1, 1.4, 0.0).expect("gain");
                let mut fe = FrontEnd::new(cfg.clone(), None).expect("front end");
                g.bench_function(BenchmarkId::from_parameter("pair_exposure"), |bch| {
                    let mut flip = false;
                    fe.push_frame(&a).expect("a");
                    bch.iter(|| {
                        flip = !flip;
                        fe.set_motion_prior(Some(IDENTITY));
                        black_box(
                            fe.push_frame(if flip { &brighter } else { &a })
                                .expect("push"),
                        )
                    })
                });
                // (a filter may have skipped the entry: then nothing was pushed)
                if fe.gain_matches() == 0 && fe.features_in_last_frame() > 0 {
                    eprintln!("pair_exposure: the exposure step was not matched");
                }
                let mut p = PhaseAligner::default();
                g.bench_function(BenchmarkId::from_parameter("prior_phase"), |bch| {
                    bch.iter(|| black_box(p.refine(&a, &b, &IDENTITY).expect("phase")))
                });
            }
            let mut fe = FrontEnd::new(cfg.clone(), None).expect("front end");
            fe.push_frame(&a).expect("a");
            g.bench_function(BenchmarkId::from_parameter("detect"), |bch| {
                bch.iter(|| {
                    let _ = fe.load(&b).expect("load");
                    fe.detect_cur().expect("detect");
                })
            });
            // the later frame loaded whether or not a filter skipped `detect` (associate reads it)
            let _ = fe.load(&b).expect("load");
            fe.detect_cur().expect("detect");
            g.bench_function(BenchmarkId::from_parameter("associate"), |bch| {
                bch.iter(|| black_box(fe.associate().expect("assoc")))
            });
            let ok = fe.associate().expect("assoc").is_ok();
            g.bench_function(BenchmarkId::from_parameter("ransac"), |bch| {
                bch.iter(|| black_box(fe.fit().expect("fit")))
            });
            if ok && fe.fit().expect("fit").is_ok() {
                let obs = fe.observation().clone();
                let est = Estimator::new(EstimatorConfig {
                    model: ModelKind::Attitude,
                    intrinsics: intr,
                    mount: Mount::downward(),
                    uncertainty: UncertaintyModel::default(),
                });
                let f = FrameInput {
                    attitude: Attitude::from_deg(1.0, -1.5, 10.0),
                    depth_m: 50.0,
                    held_var: [0.0; 4],
                };
                let r: [[f64; 3]; 3] = rows_of(&Mount::downward().r_cam_to_body);
                g.bench_function(BenchmarkId::from_parameter("model"), |bch| {
                    bch.iter(|| {
                        let mut s = [0.0; 2];
                        for p in &obs.pairs {
                            if let Some(d) = keypoint_displacement(&inputs(p, &f, &f, &intr), &r) {
                                s[0] += d[0];
                                s[1] += d[1];
                            }
                        }
                        black_box(s)
                    })
                });
                g.bench_function(BenchmarkId::from_parameter("uncertainty"), |bch| {
                    bch.iter(|| black_box(est.evaluate(&f, &f, &obs).expect("model")))
                });
            }
            g.finish();
        }
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
