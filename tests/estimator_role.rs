//! The estimator role's step in lock-step, without threads, sleeps or iceoryx2: sensor samples
//! and frames go into `EstimatorCore` on a hand-set clock, and its poses and health come out.
//! A stale attitude, a camera gap and a restarted role each behave as the runtime promises.

mod common;

use opencv::prelude::*;
use vouch::runtime::estimator::EstimatorCore;
use vouch_hal::clock::{Clock, ManualClock};
use vouch_hal::payload::{
    flags, AltitudeSample, AltitudeSource, AttitudeSample, FrameHeader, PoseSample,
};

const FRAME_US: u64 = 100_000; // 10 fps
const HEIGHT_M: f64 = 40.0;
const SPEED_M_S: f64 = 5.0;

struct Rig {
    scene: common::Scene,
    clock: ManualClock,
    seq: u64,
}

impl Rig {
    fn new() -> Self {
        let tex = vouch_sim::GroundTexture::procedural(11, 2048, 0.05).expect("texture");
        Self {
            scene: common::Scene::new(&tex, 640, 480, 554.0),
            clock: ManualClock::default(),
            seq: 0,
        }
    }

    /// The sensors between the last frame and the frame at `t_us`: attitude at 50 Hz, range at
    /// 20 Hz (unless switched off).
    fn sensors(&self, core: &mut EstimatorCore, t_us: u64, attitude: bool, range: bool) {
        for k in 0..5 {
            let ts = t_us.saturating_sub(FRAME_US) + (k + 1) * 20_000;
            if attitude {
                core.on_attitude(&AttitudeSample {
                    time_us: ts,
                    roll_rad: 0.01,
                    pitch_rad: -0.02,
                    yaw_rad: 0.3,
                });
            }
            if range && k % 2 == 0 {
                core.on_altitude(&AltitudeSample {
                    time_us: ts,
                    range_m: HEIGHT_M / (0.01f64.cos() * 0.02f64.cos()),
                    source: AltitudeSource::DistanceSensor.code(),
                    _pad: 0,
                });
            }
        }
    }

    /// The frame captured at `t_us`, handed over once the clock is 5 ms past it.
    fn frame(&mut self, core: &mut EstimatorCore, t_us: u64) -> Option<PoseSample> {
        let north = SPEED_M_S * t_us as f64 * 1e-6;
        let att = vouch::core::Attitude {
            roll_rad: 0.01,
            pitch_rad: -0.02,
            yaw_rad: 0.3,
        };
        let img = self
            .scene
            .render(nalgebra::Vector3::new(north, 0.0, -HEIGHT_M), att);
        let px = img.data_bytes().expect("gray bytes").to_vec();
        self.clock.set_us(t_us + 5_000);
        let hd = FrameHeader {
            capture_time_us: t_us,
            published_us: t_us + 1_000,
            seq: self.seq,
            width_px: 640,
            height_px: 480,
        };
        self.seq += 1;
        core.on_frame(self.clock.now_us(), &hd, &px)
            .expect("a frame of the announced size")
    }
}

/// The header of a 640×480 frame captured and published at `t_us`.
fn vga_header(t_us: u64, seq: u64) -> FrameHeader {
    FrameHeader {
        capture_time_us: t_us,
        published_us: t_us,
        seq,
        width_px: 640,
        height_px: 480,
    }
}

fn config() -> vouch::config::Config {
    let mut c = vouch::config::Config::default();
    c.camera.width_px = 640;
    c.camera.height_px = 480;
    c.camera.focal_px = Some(554.0);
    c
}

#[test]
fn stale_attitude_camera_gap_and_restart_in_lock_step() {
    let mut rig = Rig::new();
    let mut core = EstimatorCore::new(&config());
    let mut t = 1_000_000u64;
    // 0. deadlines before the first frame: the camera is starting, not stalled
    core.on_camera_timeout(t, 500);
    assert_eq!(core.health().flags & flags::CAMERA_STALLED, 0);
    assert_eq!(core.health().camera_timeouts, 0);
    // 1. sensors and frames: a pose from every frame after the first
    let mut poses = Vec::new();
    for _ in 0..10 {
        rig.sensors(&mut core, t, true, true);
        poses.extend(rig.frame(&mut core, t));
        t += FRAME_US;
    }
    assert_eq!(poses.len(), 9, "every pair after the first gives a pose");
    assert_eq!(core.health().flags, 0);
    let last = poses.last().expect("pose");
    // 0.5 m per frame for 9 frames along the heading 0.3 rad
    let moved = last.position_ned_m[0].hypot(last.position_ned_m[1]);
    assert!((moved - 4.5).abs() < 0.1, "moved {moved:.3} m");
    assert_eq!(last.position_ned_m[2], -HEIGHT_M);
    assert!(last.pose_covariance[0] > 0.0 && last.quality > 0);
    assert_eq!(last.capture_time_us, t - FRAME_US);

    // 2. the attitude stops: after 500 ms no pose, the flag is up, the frames are counted
    let mut during = 0;
    for _ in 0..8 {
        rig.sensors(&mut core, t, false, true);
        during += usize::from(rig.frame(&mut core, t).is_some());
        t += FRAME_US;
    }
    let h = core.health();
    assert!(h.flags & flags::ATTITUDE_STALE != 0, "flags {:#x}", h.flags);
    assert!(h.stale_attitude >= 3, "{} stale frames", h.stale_attitude);
    assert!(during <= 5, "{during} poses without attitude for 800 ms");
    // it resumes by itself: a new chain, then poses
    let mut after = Vec::new();
    for _ in 0..4 {
        rig.sensors(&mut core, t, true, true);
        after.push(rig.frame(&mut core, t).is_some());
        t += FRAME_US;
    }
    assert_eq!(
        after,
        [false, true, true, true],
        "chain restarts on the first frame"
    );
    assert_eq!(core.health().flags & flags::ATTITUDE_STALE, 0);

    // 3. a camera gap: the deadline fires, the chain restarts with the next frame
    let poses_before = core.health().poses;
    core.on_camera_timeout(t, 500);
    core.on_camera_timeout(t, 500);
    let h = core.health();
    assert!(h.flags & flags::CAMERA_STALLED != 0);
    assert_eq!(h.camera_timeouts, 1, "one stall, however many deadlines");
    t += 1_000_000;
    rig.sensors(&mut core, t, true, true);
    assert!(
        rig.frame(&mut core, t).is_none(),
        "first frame after the gap"
    );
    assert_eq!(core.health().flags & flags::CAMERA_STALLED, 0);
    t += FRAME_US;
    rig.sensors(&mut core, t, true, true);
    assert!(rig.frame(&mut core, t).is_some());
    assert_eq!(core.health().poses, poses_before + 1);
    let rep = core.report();
    assert_eq!(rep.counts.camera_stalls, 1);
    assert_eq!(rep.counts.frames, 24);

    // 4. a restarted role: fresh state, the same sensor history feeds it
    let mut core = EstimatorCore::new(&config());
    t += FRAME_US;
    let mut out = Vec::new();
    for _ in 0..3 {
        rig.sensors(&mut core, t, true, true);
        out.push(rig.frame(&mut core, t).is_some());
        t += FRAME_US;
    }
    assert_eq!(out, [false, true, true]);
    // a sample of another size is an error naming it, not a crash
    let hd = vga_header(t, 99);
    let e = core
        .on_frame(t, &hd, &[0u8; 100])
        .expect_err("wrong size")
        .to_string();
    assert!(e.contains("640×480") && e.contains("100 bytes"), "{e}");
}

/// A sample of the wrong size in the middle of a flight (a bad cable, a foreign publisher) is
/// skipped, counted and logged by the role: the next frame pairs with the last good one and
/// poses go on; the role does not end.
#[test]
fn a_bad_frame_costs_a_step_not_the_flight() {
    let mut rig = Rig::new();
    let mut core = EstimatorCore::new(&config());
    let mut t = 1_000_000u64;
    let mut poses = 0;
    for _ in 0..5 {
        rig.sensors(&mut core, t, true, true);
        poses += usize::from(rig.frame(&mut core, t).is_some());
        t += FRAME_US;
    }
    assert_eq!(poses, 4);
    rig.sensors(&mut core, t, true, true);
    let hd = vga_header(t, 1000);
    let skipped = core
        .on_frame_or_skip(t, &hd, &[0u8; 100])
        .expect("skipped, not an error");
    assert!(skipped.is_none());
    assert_eq!(core.report().frame_errors, 1);
    t += FRAME_US;
    let mut after = Vec::new();
    for _ in 0..3 {
        rig.sensors(&mut core, t, true, true);
        after.push(rig.frame(&mut core, t));
        t += FRAME_US;
    }
    assert!(
        after.iter().all(Option::is_some),
        "poses go on after the bad sample"
    );
    // across the skipped frame the step spans two frames: 1 m at 5 m/s and 10 fps
    let p = after[0].expect("pose");
    let moved = p.position_ned_m[0].hypot(p.position_ned_m[1]);
    assert!((moved - 3.0).abs() < 0.1, "moved {moved:.3} m");
    let rep = core.report();
    assert_eq!(rep.frame_errors, 1);
    assert_eq!(
        rep.counts.frames, 8,
        "the bad sample never reached the tracker"
    );
}
