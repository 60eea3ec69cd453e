//! Tracking gaps: frames that give no estimate cost a step, not the track, and the stated σ
//! through a gap contains the motion the vehicle really made.
//!
//! Rendered over the real Caliterra photograph at 50 m, 10 frames/s, flying north-east at
//! 5 m/s; the truth is known at every frame.

mod common;

use common::*;
use nalgebra::{Vector2, Vector3};
use opencv::core::{Mat, Scalar, CV_8UC1};
use opencv::prelude::*;
use vouch::core::{
    Attitude, Estimator, FrameInput, FrameSample, ModelKind, NoEstimate, StepInput, StepOutput,
    StepStatus,
};
use vouch::frontend::FrontEndConfig;
use vouch::tracker::VoTracker;

const ALT_M: f64 = 50.0;
const W: i32 = 640;
const H: i32 = 480;
const FOCAL_PX: f64 = 554.0;
const DT_US: u64 = 100_000;
/// North/east velocity, m/s.
const V: [f64; 2] = [4.0, 3.0];

fn truth(i: u64) -> Vector2<f64> {
    let t = i as f64 * DT_US as f64 * 1e-6;
    Vector2::new(V[0] * t, V[1] * t)
}

/// The procedural ground the ground-tracker tests fly over.
fn ground_texture() -> vouch_sim::GroundTexture {
    vouch_sim::GroundTexture::procedural(7, 4096, 0.05).expect("texture")
}

/// The default configuration with the test camera's focal length and the given frame size
/// (0 × 0: taken from the first frame).
fn ground_config(width_px: u32, height_px: u32) -> vouch::config::Config {
    let mut cfg = vouch::config::Config::default();
    cfg.camera.width_px = width_px;
    cfg.camera.height_px = height_px;
    cfg.camera.focal_px = Some(FOCAL_PX);
    cfg
}

fn input() -> FrameInput {
    FrameInput {
        attitude: Attitude::from_deg(0.0, 0.0, 20.0),
        depth_m: ALT_M,
        held_var: [0.0; 4],
    }
}

/// Flies `n` frames through a ground tracker with front-end settings `fe`; frame `i` is the
/// rendered view unless `bad(i)` gives a replacement. Returns every frame's step.
fn fly(fe: FrontEndConfig, n: u64, bad: impl Fn(u64) -> Option<Mat>) -> Vec<Option<StepOutput>> {
    let tex = caliterra(0.05);
    let scene = Scene::new(&tex, W, H, FOCAL_PX);
    let est = estimator_config(ModelKind::Attitude, scene.intr);
    let mut t = VoTracker::new(est, fe, None, Vector2::zeros()).expect("tracker");
    (0..n)
        .map(|i| {
            let p = truth(i);
            let img = bad(i).unwrap_or_else(|| {
                scene.render(
                    Vector3::new(p.x, p.y, -ALT_M),
                    Attitude::from_deg(0.0, 0.0, 20.0),
                )
            });
            t.process(i, i * DT_US, &img, input(), None)
                .expect("process")
        })
        .collect()
}

/// The frames (after the first) that gave no update.
fn failed_frames(out: &[Option<StepOutput>]) -> Vec<usize> {
    (1..out.len())
        .filter(|&i| {
            out[i]
                .as_ref()
                .is_some_and(|o| o.status != StepStatus::Updated)
        })
        .collect()
}

/// A frame of uniform noise: texture enough for features, nothing to match.
fn noise(i: u64) -> Mat {
    let mut m = Mat::new_rows_cols_with_default(H, W, CV_8UC1, Scalar::all(0.0)).expect("mat");
    let mut rng = opencv::core::RNG::new(1000 + i).expect("rng");
    rng.fill(
        &mut m,
        opencv::core::RNG_UNIFORM,
        &Scalar::all(0.0),
        &Scalar::all(255.0),
        false,
    )
    .expect("fill");
    m
}

fn dark() -> Mat {
    Mat::new_rows_cols_with_default(H, W, CV_8UC1, Scalar::all(3.0)).expect("mat")
}

/// |estimate − truth| / σ per axis at frame `i`.
fn normalised(o: &StepOutput, i: u64) -> [f64; 2] {
    let e = o.pos_ne_m - truth(i);
    [e.x.abs() / o.cov.sigma_n_m(), e.y.abs() / o.cov.sigma_e_m()]
}

#[test]
fn a_dark_second_is_bridged() {
    // frames 10..20 dark: one second without an image
    let out = fly(FrontEndConfig::default(), 30, |i| {
        (10..20).contains(&i).then(dark)
    });
    for (i, o) in out.iter().enumerate().skip(1) {
        let o = o.as_ref().expect("a step per frame after the first");
        let gap = (10..20).contains(&(i as u64));
        match o.status {
            StepStatus::NoEstimate(NoEstimate::Dark) => assert!(gap, "frame {i}: dark"),
            StepStatus::Updated => assert!(!gap, "frame {i} in the gap updated"),
            s => panic!("frame {i}: {s:?}"),
        }
        // through the gap and after it, the truth is inside the stated 2σ
        let z = normalised(o, i as u64);
        assert!(z[0] < 2.0 && z[1] < 2.0, "frame {i}: |error|/σ {z:?}");
    }
    let after = out[20].as_ref().expect("frame 20");
    assert_eq!(after.bridged, 10, "frame 20 measured against frame 9");
    assert!((after.bridge_s - 1.1).abs() < 1e-9, "{}", after.bridge_s);
    // bridged, not predicted: the error after the gap is the measurement's (a few cm at this
    // step), not the prediction's
    let e = (after.pos_ne_m - truth(20)).norm();
    assert!(e < 0.25, "error after the bridge {e:.3} m");
}

#[test]
fn frames_that_match_nothing_are_bridged_from_the_last_good_keyframe() {
    // frames 10, 11, 12 pass the image checks (texture everywhere) and match nothing: each
    // becomes the previous frame of the next pair, and frame 13 fails against frame 12 but is
    // measured against frame 9, the anchor
    let bad = |i: u64| (10..13).contains(&i).then(|| noise(i));
    let out = fly(FrontEndConfig::default(), 20, bad);
    let failed = failed_frames(&out);
    assert_eq!(failed, vec![10, 11, 12]);
    let o = out[13].as_ref().expect("frame 13");
    assert_eq!(o.bridged, 3);
    let z = normalised(o, 13);
    assert!(z[0] < 2.0 && z[1] < 2.0, "|error|/σ {z:?}");
    // without the anchor the same frames cost four steps, and the track is not bridged
    let cfg = FrontEndConfig {
        gap_frames: 0,
        ..FrontEndConfig::default()
    };
    let out = fly(cfg, 20, bad);
    let failed = failed_frames(&out);
    assert_eq!(failed, vec![10, 11, 12, 13]);
    assert!(out.iter().flatten().all(|o| o.bridged == 0));
}

/// Estimator-level: ten measured steps at `v0`, then `n` steps without an estimate while the
/// vehicle flies at `v1`; at gap frame `i` the autopilot reports `link(i)` (or nothing). The
/// largest |error|/σ per axis over the gap, and whether σ never shrank from frame to frame.
fn worst_through_gap(
    v0: [f64; 2],
    v1: [f64; 2],
    link: impl Fn(u64) -> Option<[f64; 2]>,
    n: u64,
) -> (f64, bool) {
    let intr = vouch::core::Intrinsics::centred(FOCAL_PX, W as u32, H as u32);
    let cfg = estimator_config(ModelKind::Attitude, intr);
    let mut est = Estimator::new(cfg);
    let frame = |id: u64| FrameSample {
        frame_id: id,
        t_us: id * DT_US,
        sensors: FrameInput {
            attitude: Attitude::default(),
            depth_m: ALT_M,
            held_var: [0.0; 4],
        },
    };
    // a measured step of v0·dt: keypoints shifted by the ground motion in pixels (camera x =
    // east, y = south for a level downward camera at yaw 0)
    let px_per_m = FOCAL_PX / ALT_M;
    let dt = DT_US as f64 * 1e-6;
    let mut obs = vouch::core::PairObservation::with_capacity(64);
    for k in 0..40 {
        let (x, y) = (20.0 + 15.0 * (k % 8) as f64, 20.0 + 40.0 * (k / 8) as f64);
        let jitter = 0.3 * ((k * 7919) % 11) as f64 / 11.0 - 0.15;
        obs.pairs.push(vouch::core::KeypointPair {
            prev_px: [x, y],
            cur_px: [
                x - v0[1] * dt * px_per_m + jitter,
                y + v0[0] * dt * px_per_m - jitter,
            ],
        });
    }
    obs.update_disparity_stats();
    let mut truth = Vector2::zeros();
    for i in 1..=10 {
        let o = est.step(&StepInput {
            prev: frame(i - 1),
            cur: frame(i),
            observation: Ok(&obs),
            link_velocity_ne_m_s: None,
        });
        assert_eq!(o.status, StepStatus::Updated);
        truth += Vector2::new(v0[0], v0[1]) * dt;
    }
    // the estimate's own error before the gap (small), so the gap's σ is what is tested
    let start_err = est.position_ne_m() - truth;
    assert!(
        start_err.norm() < 0.02 * truth.norm(),
        "the measured steps are v0's: {start_err:?}"
    );
    let mut worst: f64 = 0.0;
    let (mut last_sigma, mut grows) = (0.0, true);
    for i in 11..=10 + n {
        truth += Vector2::new(v1[0], v1[1]) * dt;
        let o = est.step(&StepInput {
            prev: frame(10),
            cur: frame(i),
            observation: Err(NoEstimate::Dark),
            link_velocity_ne_m_s: link(i).map(|l| Vector2::new(l[0], l[1])),
        });
        let e = o.pos_ne_m - truth - start_err;
        worst = worst
            .max(e.x.abs() / o.cov.sigma_n_m())
            .max(e.y.abs() / o.cov.sigma_e_m());
        let sigma = o.cov.sigma_n_m().min(o.cov.sigma_e_m());
        grows &= sigma >= last_sigma;
        last_sigma = sigma;
    }
    (worst, grows)
}

#[test]
fn sigma_through_a_gap_covers_the_motion() {
    // straight on at 5 m/s: the last velocity predicts it
    let (w, _) = worst_through_gap([4.0, 3.0], [4.0, 3.0], |_| None, 20);
    assert!(w < 0.5, "constant velocity: {w:.2}");
    // slowing from 5 to 2.5 m/s for 2 s (a change below the stated 2 m/s per axis)
    let (w, _) = worst_through_gap([4.0, 3.0], [2.0, 1.5], |_| None, 20);
    assert!(w < 2.0, "slowing: {w:.2}");
    // the autopilot's velocity, 0.5 m/s off per axis (its stated σ is 1 m/s), through a turn
    // VO's last velocity knows nothing of
    let (w, _) = worst_through_gap([4.0, 3.0], [-3.0, 4.0], |_| Some([-2.5, 4.5]), 20);
    assert!(w < 1.0, "turn, with the autopilot's velocity: {w:.2}");
    // the same turn without it: VO's last velocity is 7 m/s wrong per axis, beyond what a gap
    // is stated to allow (2 m/s): the prediction does not cover it, and this test says so
    let (w, _) = worst_through_gap([4.0, 3.0], [-3.0, 4.0], |_| None, 20);
    assert!(w > 2.0, "a turn the prediction cannot know: {w:.2}");
}

#[test]
fn a_velocity_that_turns_up_in_a_gap_does_not_shrink_its_sigma() {
    // the same turn, the autopilot's velocity lost for the gap's first second and back for the
    // second: what VO's last velocity predicted before it returned is still as uncertain (its
    // 2 m/s per axis over 1 s), the autopilot's 1 m/s only predicts from then on
    let back = |i: u64| (i > 20).then_some([-2.5, 4.5]);
    let (w, grows) = worst_through_gap([4.0, 3.0], [-3.0, 4.0], back, 20);
    assert!(grows, "σ shrank when the autopilot's velocity came back");
    // the prediction's own error stays what it was before the velocity returned (the turn
    // VO's last velocity cannot know, 7 m/s per axis for 1 s against 2 m/s stated)
    assert!(w < 4.0, "covered to {w:.2}σ");
    // and the autopilot's velocity lost for good in the middle: VO's last velocity predicts
    // the rest, and σ keeps growing from where it was
    let lost = |i: u64| (i <= 20).then_some([4.0, 3.0]);
    let (w, grows) = worst_through_gap([4.0, 3.0], [4.0, 3.0], lost, 20);
    assert!(grows, "σ shrank when the autopilot's velocity was lost");
    assert!(w < 0.5, "constant velocity: {w:.2}");
}

/// Flies `cfg`'s tracker through the per-frame step over `scene` at 10 fps, 0.3 m per frame
/// north at `alt_m`, the sensors stale for frames 10–29 (2 s): the σ north of each frame's report
/// and the reset counter at frame 15.
fn stale_second(cfg: &vouch::config::Config, scene: &Scene, alt_m: f64) -> (Vec<f64>, u32) {
    use vouch::tracker::sensors::{Given, Unavailable};
    use vouch::tracker::{FrameStatus, FrameStep};
    let att = Attitude::from_deg(0.0, 0.0, 0.0);
    let mut step = FrameStep::new(cfg);
    let mut sigmas = Vec::new();
    let mut counter_in_gap = u32::MAX;
    for i in 0..36u64 {
        let img = scene.render(Vector3::new(0.3 * i as f64, 0.0, -alt_m), att);
        let stale = (10..30).contains(&i);
        let given = Given(if stale {
            Err(Unavailable::Stale)
        } else {
            Ok(FrameInput {
                attitude: att,
                depth_m: alt_m,
                held_var: [0.0; 4],
            })
        });
        let t = 1_000_000 + i * DT_US;
        let rep = step.on_frame(t, i, t, &img, &given).expect("frame");
        if stale {
            assert!(matches!(rep.status, FrameStatus::Stale(..)), "{i}");
            assert!(rep.pose.is_none());
        }
        if i == 0 {
            step.restart(Vector2::zeros());
        }
        if i == 15 {
            counter_in_gap = rep.reset_counter;
        }
        sigmas.push(rep.cov.sigma_n_m());
    }
    (sigmas, counter_in_gap)
}

/// While the sensors are stale no frame is measured and no pose is sent; what the reports
/// state is the motion not seen: σ grows through the stale frames (it was held at the last
/// update's), and keeps what it grew to when tracking resumes. Both trackers, the reset counter
/// the segment's.
#[test]
fn stale_sensors_grow_sigma_instead_of_freezing_it() {
    let tex = ground_texture();
    // the ground tracker, downward camera at 50 m: VO's last velocity predicts the motion
    // (no velocity from the autopilot), with its 2 m/s per axis unobserved
    let cfg = ground_config(W as u32, H as u32);
    let scene = Scene::new(&tex, W, H, FOCAL_PX);
    let (s, counter) = stale_second(&cfg, &scene, ALT_M);
    assert!(s[10] > s[9] && s[29] > s[10], "ground σ: {:?}", &s[8..32]);
    assert!(s.windows(2).skip(9).take(21).all(|w| w[1] >= w[0]), "{s:?}");
    // 2 s unobserved: at least what the slowest gap model states (the last velocity's 2 m/s)
    assert!(
        s[29] >= 2.0 * 1.9,
        "ground σ after the stale second: {:.2} m",
        s[29]
    );
    // the first measured frames after it keep the grown σ (the chain restarts from it)
    assert!(s[31] >= s[29] * 0.99, "{:?}", &s[28..]);
    assert_eq!(counter, 1, "the reset counter of the restarted segment");
    // the forward tracker, 45° down at 20 m: the held position with the unobserved motion
    let mut fwd = cfg.clone();
    fwd.model = vouch::config::ModelChoice::Essential;
    fwd.camera.mount = vouch::config::MountKind::Forward;
    fwd.camera.mount_pitch_deg = -45.0;
    let mut scene = Scene::new(&tex, W, H, FOCAL_PX);
    scene.cam.r_cam_to_body = fwd.mount().r_cam_to_body;
    let (s, counter) = stale_second(&fwd, &scene, 20.0);
    assert!(s[10] > s[9] && s[29] > s[10], "forward σ: {:?}", &s[8..32]);
    let u = fwd.uncertainty_model().unobserved_speed_sigma_m_s;
    assert!(
        s[29] >= u * 1.9,
        "forward σ after the stale second: {:.2} m",
        s[29]
    );
    assert!(s[31] >= s[29] * 0.99, "{:?}", &s[28..]);
    assert_eq!(counter, 1);
}

/// A camera that changes its resolution in flight: the intrinsics are the first frames', so a
/// frame of another size is refused (counted, no pose), not measured with the wrong focal
/// length and centre; frames of the first size go on.
#[test]
fn a_frame_of_another_size_is_refused() {
    use vouch::tracker::sensors::Given;
    use vouch::tracker::{FrameStatus, FrameStep};
    let tex = ground_texture();
    let cfg = ground_config(0, 0);
    let scene = Scene::new(&tex, W, H, FOCAL_PX);
    let given = Given(Ok(input()));
    let mut step = FrameStep::new(&cfg);
    let mut statuses = Vec::new();
    for i in 0..10u64 {
        let full = scene.render(Vector3::new(0.4 * i as f64, 0.0, -ALT_M), input().attitude);
        let img = if (4..7).contains(&i) {
            let mut half = Mat::default();
            opencv::imgproc::resize(
                &full,
                &mut half,
                opencv::core::Size::new(W / 2, H / 2),
                0.0,
                0.0,
                opencv::imgproc::INTER_AREA,
            )
            .expect("resize");
            half
        } else {
            full
        };
        let t = 1_000_000 + i * DT_US;
        let rep = step.on_frame(t, i, t, &img, &given).expect("frame");
        if (4..7).contains(&i) {
            assert!(rep.pose.is_none(), "frame {i}");
        }
        statuses.push(rep.status);
    }
    // (the half-size frames were paired with one another before, at the first size's focal
    // length and centre)
    assert!(
        statuses[4..7]
            .iter()
            .all(|s| *s == FrameStatus::NoEstimate(NoEstimate::SizeMismatch)),
        "{statuses:?}"
    );
    assert!(
        statuses[7..].iter().all(|s| *s == FrameStatus::Updated),
        "{statuses:?}"
    );
    assert_eq!(step.counts().size_mismatch, 3);
}

/// An attitude held past its newest sample states what the vehicle did meanwhile. Rolling at
/// 20°/s over the ground at 50 m, the attitude stream stops 150 ms before frame 10: the frame
/// is measured with the roll of 150 ms earlier, 3° short, which puts it about 2 m east of
/// where it is (50 m · tan 3° = 2.6 m at the image centre; 2.1 m measured). Its σ east states
/// that (it stated 0.19 m before: the held roll was taken as the autopilot's u_roll of
/// 0.025°), and the next frame, its attitude fresh again, is back to the chain's σ and error
/// (a frame's attitude error enters the step into it and the step out of it with opposite
/// signs).
#[test]
fn a_held_attitude_states_the_roll_it_missed() {
    use vouch::tracker::sensors::{Sample, SensorRings};
    use vouch::tracker::FrameStep;
    use vouch_hal::payload::AltitudeSource;
    let tex = ground_texture();
    let cfg = ground_config(W as u32, H as u32);
    let scene = Scene::new(&tex, W, H, FOCAL_PX);
    let t0 = 1_000_000u64;
    let roll_deg = |t_us: u64| 20.0 * (t_us as f64 - t0 as f64) * 1e-6;
    let att = |t_us: u64| Attitude::from_deg(roll_deg(t_us), 0.0, 0.0);
    let mut rings = SensorRings::default();
    let mut step = FrameStep::new(&cfg);
    // the next sample time: 50 Hz from 200 ms before the first frame
    let mut next = t0 - 200_000;
    // (σ east, error east) of frames 9, 10, 11
    let mut seen = Vec::new();
    for i in 0..12u64 {
        let t = t0 + i * DT_US;
        // attitude at 50 Hz and range at 20 Hz up to the frame, but for frame 10 only up to
        // 150 ms before it
        let until = if i == 10 { t - 150_000 } else { t };
        while next <= until {
            rings.push(Sample::Attitude {
                t_us: next,
                att: att(next),
            });
            if next.is_multiple_of(50_000) {
                let slant = ALT_M / roll_deg(next).to_radians().cos();
                rings.push(Sample::Range {
                    t_us: next,
                    range_m: slant,
                    source: AltitudeSource::Rangefinder,
                });
            }
            next += 20_000;
        }
        let img = scene.render(Vector3::new(0.3 * i as f64, 0.0, -ALT_M), att(t));
        let rep = step.on_frame(t, i, t, &img, &rings).expect("frame");
        if i == 0 {
            step.restart(Vector2::zeros());
        }
        if i >= 9 {
            assert!(rep.pose.is_some(), "frame {i}: {:?}", rep.status);
            seen.push((rep.cov.sigma_e_m(), rep.pos_ne_m.y));
        }
    }
    let (s9, e9) = seen[0];
    let (s10, e10) = seen[1];
    let (s11, e11) = seen[2];
    assert!(
        e10.abs() > 1.5,
        "the held roll must displace frame 10 (east {e10:.2} m)"
    );
    assert!(
        e10.abs() <= 2.0 * s10,
        "frame 10: east error {e10:.2} m, σ {s10:.2} m"
    );
    assert!(s10 > 1.0, "σ east {s10:.2} m for 3° of roll at 50 m");
    assert!(
        e11.abs() < 0.5 && e9.abs() < 0.5,
        "errors {e9:.2}, {e11:.2} m"
    );
    assert!(
        s11 < 0.3 * s10 && s9 < 0.3 * s10,
        "σ east {s9:.3}, {s10:.3}, {s11:.3} m"
    );
}
