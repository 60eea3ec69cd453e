//! After warm-up, the per-frame code allocates nothing on the Rust heap: the model and
//! uncertainty code per frame pair, and the runtime's per-frame path (MAVLink bridge in and
//! out, sensor interpolation, VO tracker). A counting global allocator observes every
//! allocation, per thread (tests run in parallel).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

fn allocs() -> usize {
    ALLOCS.with(Cell::get)
}

fn count() {
    ALLOCS.with(|n| n.set(n.get() + 1));
}

// SAFETY: delegates to the system allocator and only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

use vouch::core::{
    Attitude, Estimator, EstimatorConfig, FrameInput, FrameSample, Intrinsics, KeypointPair,
    ModelKind, Mount, PairObservation, StepInput, UncertaintyModel,
};

#[test]
fn model_and_uncertainty_allocate_nothing_after_warm_up() {
    for model in [ModelKind::Attitude, ModelKind::Nadir] {
        let cfg = EstimatorConfig {
            model,
            intrinsics: Intrinsics::centred(1109.0, 1920, 1080),
            mount: Mount::downward(),
            uncertainty: UncertaintyModel::default(),
        };
        let mut est = Estimator::new(cfg);
        let mut obs = PairObservation::with_capacity(512);
        let frame = |id: u64| FrameSample {
            frame_id: id,
            t_us: id * 250_000,
            sensors: FrameInput {
                attitude: Attitude::from_deg(1.0, -2.0, 30.0),
                depth_m: 50.0,
                held_var: [0.0; 4],
            },
        };
        let run = |est: &mut Estimator, obs: &mut PairObservation, i: u64| {
            // refill the caller-owned inlier buffer as the front end does
            obs.pairs.clear();
            for k in 0..400 {
                let x = f64::from(k % 40) * 45.0 + 20.0;
                let y = f64::from(k / 40) * 100.0 + 30.0;
                obs.pairs.push(KeypointPair {
                    prev_px: [x, y],
                    cur_px: [x + 3.0 + 0.01 * (k % 7) as f64, y - 25.0],
                });
            }
            obs.residual_sigma_px = [0.3, 0.4];
            obs.update_disparity_stats();
            let out = est.step(&StepInput {
                prev: frame(i),
                cur: frame(i + 1),
                observation: Ok(obs),
                link_velocity_ne_m_s: None,
            });
            assert_eq!(out.status, vouch::core::StepStatus::Updated);
        };
        for i in 0..3 {
            run(&mut est, &mut obs, i);
        }
        let before = allocs();
        for i in 3..50 {
            run(&mut est, &mut obs, i);
        }
        let after = allocs();
        assert_eq!(
            after - before,
            0,
            "{model:?}: {} heap allocations in 47 steps",
            after - before
        );
    }
}

#[test]
fn bridge_and_vo_tracker_allocate_nothing_per_frame_after_warm_up() {
    use mavlink::dialects::ardupilotmega::*;
    use std::io::Read;
    use vouch::mavlink::Bridge;
    use vouch::tracker::FrameStep;
    use vouch_hal::mavio::{pipe, MavEncoder};

    let scene = common::Scene::new(
        &vouch_sim::GroundTexture::procedural(5, 2048, 0.05).unwrap(),
        640,
        480,
        554.0,
    );
    let mut cfg = vouch::config::Config::default();
    cfg.camera.width_px = scene.intr.width_px;
    cfg.camera.height_px = scene.intr.height_px;
    cfg.camera.focal_px = Some(scene.intr.focal_px);
    let att = Attitude::from_deg(1.0, -1.0, 20.0);
    // frames rendered and autopilot bytes encoded up front: only vouch's per-frame path is counted
    let frames: Vec<opencv::core::Mat> = (0..40)
        .map(|i| scene.render(nalgebra::Vector3::new(0.4 * f64::from(i), 0.0, -40.0), att))
        .collect();
    let mut enc = MavEncoder::new(1, 1);
    let mut feed: Vec<Vec<u8>> = Vec::new();
    for i in 0..40u32 {
        let mut b = Vec::new();
        if i % 5 == 0 {
            enc.encode(
                &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    ..Default::default()
                }),
                &mut b,
            )
            .unwrap();
        }
        for k in 0..5 {
            let ms = i * 100 + k * 20;
            enc.encode(
                &MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: ms,
                    roll: att.roll_rad as f32,
                    pitch: att.pitch_rad as f32,
                    yaw: att.yaw_rad as f32,
                    ..Default::default()
                }),
                &mut b,
            )
            .unwrap();
        }
        enc.encode(
            &MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                time_boot_ms: i * 100,
                min_distance: 20,
                max_distance: 10000,
                current_distance: 4000,
                orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                ..Default::default()
            }),
            &mut b,
        )
        .unwrap();
        feed.push(b);
    }
    let (mut ap, br) = pipe();
    let mut bridge = Bridge::new(br.rx, br.tx);
    // the per-frame step the estimator role runs (sensor alignment, VO, pose packaging)
    let mut step = FrameStep::new(&cfg);
    let mut sink = [0u8; 4096];
    // the in-process pipe stands in for the UDP/serial link: grow its buffer once (a real link
    // keeps no Rust-side buffer), so only the bridge itself is counted
    std::io::Write::write_all(&mut ap.rx, &[0u8; 8192]).unwrap();
    while ap.rx.read(&mut sink).is_ok_and(|n| n > 0) {}
    let mut counted = 0;
    let mut poses = 0;
    for (i, (img, bytes)) in frames.iter().zip(feed.iter()).enumerate() {
        std::io::Write::write_all(&mut ap.tx, bytes).unwrap();
        let t = 1_000_000 + i as u64 * 100_000;
        let before = allocs();
        bridge.receive(t + 1);
        let b1 = allocs();
        bridge.drain_samples(|_| {});
        bridge.poll_out(t + 1);
        bridge.attitude_at(t).unwrap();
        bridge.height_at(t).unwrap();
        let b2 = allocs();
        let rep = step.on_frame(t, i as u64, t, img, bridge.rings()).unwrap();
        let b3 = allocs();
        if let Some(p) = rep.pose {
            bridge.send_pose(t, &p);
            poses += 1;
        }
        let after = allocs();
        if i >= 10 && after > before {
            eprintln!(
                "frame {i}: bridge in {}, poll/interpolation {}, VO {}, pose out {}",
                b1 - before,
                b2 - b1,
                b3 - b2,
                after - b3
            );
        }
        while ap.rx.read(&mut sink).is_ok_and(|n| n > 0) {}
        if i >= 10 {
            counted += after - before;
        }
    }
    assert!(poses >= 30, "{poses} poses");
    assert_eq!(
        counted, 0,
        "{counted} Rust heap allocations in 30 frames of bridge + per-frame step"
    );
}

/// The forward tracker (`model = "essential"`: eq 2.17 on colour frames, KLT tracks
/// replenished on the grid, the floor step by Gauss–Newton with its covariance) allocates
/// nothing per frame after warm-up either: a camera 45° down flying over a floor, 1 m per frame
/// at 30 m.
#[test]
fn forward_tracker_allocates_nothing_per_frame_after_warm_up() {
    use vouch::config::{ModelChoice, MountKind};
    let mut cfg = vouch::config::Config {
        model: ModelChoice::Essential,
        ..vouch::config::Config::default()
    };
    cfg.camera.width_px = 640;
    cfg.camera.height_px = 480;
    cfg.camera.focal_px = Some(554.0);
    cfg.camera.mount = MountKind::Forward;
    cfg.camera.mount_pitch_deg = -45.0;
    let tex = vouch_sim::GroundTexture::procedural(3, 4096, 0.05).unwrap();
    let mut scene = common::Scene::new(&tex, 640, 480, 554.0);
    scene.cam.r_cam_to_body = cfg.mount().r_cam_to_body;
    let intr = cfg.intrinsics(640, 480).unwrap();
    let mut tracker =
        vouch::tracker::ForwardTracker::new(&cfg, &intr, nalgebra::Vector2::zeros()).unwrap();
    let att = Attitude::from_deg(1.0, -3.0, 30.0);
    let yaw = 30f64.to_radians();
    let h = 30.0;
    // colour frames, so eq 2.17 runs as on a real underwater camera
    let frames: Vec<opencv::core::Mat> = (0..40)
        .map(|i| {
            let d = f64::from(i);
            let gray = scene.render(
                nalgebra::Vector3::new(d * yaw.cos(), d * yaw.sin(), -h),
                att,
            );
            let mut bgr = opencv::core::Mat::default();
            opencv::imgproc::cvt_color(&gray, &mut bgr, opencv::imgproc::COLOR_GRAY2BGR, 0)
                .unwrap();
            bgr
        })
        .collect();
    let (mut counted, mut steps) = (0, 0);
    for (i, img) in frames.iter().enumerate() {
        let before = allocs();
        let out = tracker
            .process(
                i as u64 * 100_000,
                img,
                FrameInput {
                    attitude: att,
                    depth_m: h,
                    held_var: [0.0; 4],
                },
            )
            .unwrap();
        let after = allocs();
        if let Some(o) = out {
            assert_eq!(o.status, vouch::core::StepStatus::Updated, "frame {i}");
            steps += 1;
        }
        if i >= 10 {
            if after > before {
                eprintln!("frame {i}: {} allocations", after - before);
            }
            counted += after - before;
        }
    }
    assert_eq!(steps, 39);
    assert_eq!(
        counted, 0,
        "{counted} Rust heap allocations in 30 frames of the forward tracker"
    );
}
