//! Simulator rendering speed: one 1920×1080 frame (flat-ground homography warp of a 4096² texture,
//! bilinear, mirrored), with and without image conditions. OpenCV held to one thread.
//! Target: ≤ 20 ms per 1920×1080 frame on one core.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, Vector3};
use opencv::core::Mat;
use std::time::Duration;
use vouch_sim::conditions::{apply, ImageConditions, Lighting};
use vouch_sim::{CameraModel, GroundTexture, Renderer};

fn bench(c: &mut Criterion) {
    opencv::core::set_num_threads(1).expect("threads");
    let tex = GroundTexture::procedural(3, 4096, 0.05).expect("texture");
    let r = Renderer::new(&tex).expect("renderer");
    let cam = CameraModel {
        focal_px: 1109.0,
        cx_px: 960.0,
        cy_px: 540.0,
        width_px: 1920,
        height_px: 1080,
        r_cam_to_body: Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
    };
    let att = Matrix3::identity();
    let mut out = Mat::default();
    let mut scratch = vouch_sim::conditions::ConditionBuffers::default();
    let mut g = c.benchmark_group("render_1920x1080");
    g.sample_size(20).measurement_time(Duration::from_secs(3));
    g.bench_function("warp", |b| {
        b.iter(|| {
            r.render(&Vector3::new(1.0, 2.0, -50.0), &att, &cam, &mut out)
                .expect("render")
        })
    });
    let cond = ImageConditions {
        lighting: Lighting::Sunset,
        snr_db: Some(20.0),
        blur_px: 2.0,
        ..ImageConditions::default()
    };
    g.bench_function("warp+sunset+snr20+blur2", |b| {
        b.iter(|| {
            r.render(&Vector3::new(1.0, 2.0, -50.0), &att, &cam, &mut out)
                .expect("render");
            apply(&cond, &mut out, 5, &mut scratch).expect("conditions");
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
