//! The forward/oblique camera pipeline (`model = "essential"`): rendered frames of a camera
//! looking forward and 45° down over a flat ground, the lock-step SITL flight, its stated
//! covariance over seeds, and `vouch run` end to end.

mod common;

use nalgebra::{Vector2, Vector3};
use opencv::prelude::*;
use std::path::Path;
use std::process::Command;
use vouch::config::{Config, ModelChoice, MountKind};
use vouch::core::{Attitude, FrameInput, StepStatus};
use vouch::tracker::ForwardTracker as EssentialTracker;

fn forward_config(tilt_deg: f64) -> Config {
    let mut c = Config {
        model: ModelChoice::Essential,
        ..Config::default()
    };
    c.camera.width_px = 640;
    c.camera.height_px = 480;
    c.camera.focal_px = Some(554.0);
    c.camera.mount = MountKind::Forward;
    c.camera.mount_pitch_deg = -tilt_deg;
    c
}

struct Rig {
    scene: common::Scene,
    tracker: EssentialTracker,
}

impl Rig {
    /// Frame `i` (10 fps) with the attitude and height it was taken at.
    fn feed(
        &mut self,
        i: u32,
        img: &opencv::core::Mat,
        att: Attitude,
        h: f64,
    ) -> Option<vouch::core::StepOutput> {
        self.feed_input(
            i,
            img,
            FrameInput {
                attitude: att,
                depth_m: h,
                held_var: [0.0; 4],
            },
        )
    }

    /// Frame `i` (10 fps) with the sensor input given.
    fn feed_input(
        &mut self,
        i: u32,
        img: &opencv::core::Mat,
        input: FrameInput,
    ) -> Option<vouch::core::StepOutput> {
        self.tracker
            .process(u64::from(i) * 100_000, img, input)
            .expect("process")
    }
}

fn rig(cfg: &Config) -> Rig {
    let tex = vouch_sim::GroundTexture::procedural(3, 4096, 0.05).expect("texture");
    let mut scene = common::Scene::new(&tex, 640, 480, 554.0);
    scene.cam.r_cam_to_body = cfg.mount().r_cam_to_body;
    let intr = cfg.intrinsics(640, 480).expect("intrinsics");
    let tracker = EssentialTracker::new(cfg, &intr, Vector2::zeros()).expect("tracker");
    Rig { scene, tracker }
}

/// 1 m per frame at 30 m, heading 30°: the floor step (rangefinder height + the floor's
/// homography, normal from the attitude) follows the track to 0.3 % of the distance (measured
/// 0.057 m after 19 m), inside its stated 3σ.
#[test]
fn floor_steps_follow_an_oblique_flight() {
    let cfg = forward_config(45.0);
    let mut r = rig(&cfg);
    let yaw = 30f64.to_radians();
    let att = Attitude::from_deg(1.0, -3.0, 30.0);
    let h = 30.0;
    let mut last = None;
    for i in 0..20u32 {
        let d = f64::from(i);
        let pos = Vector3::new(d * yaw.cos(), d * yaw.sin(), -h);
        let img = r.scene.render(pos, att);
        let out = r.feed(i, &img, att, h);
        if let Some(o) = out {
            assert_eq!(o.status, StepStatus::Updated, "frame {i}");
            last = Some((o, pos));
        }
    }
    let (o, truth) = last.expect("steps");
    let err = (o.pos_ne_m - Vector2::new(truth.x, truth.y)).norm();
    println!(
        "error {err:.3} m after 19 m; σ {:.3}/{:.3} m",
        o.cov.sigma_n_m(),
        o.cov.sigma_e_m()
    );
    assert!(err < 0.19, "error {err:.3} m after 19 m (1 % = 0.19 m)");
    assert!(err < 3.0 * o.cov.sigma_n_m().max(o.cov.sigma_e_m()));
    assert_eq!(r.tracker.stats().no_floor, 0);
}

/// A step longer than the vehicle can move between two frames is no measurement: the same
/// flight at 10 m/s (1 m per frame at 10 fps) with a maximum speed of 5 m/s configured has
/// every pair refused as implausible motion, the position held, its σ growing; at 15 m/s the
/// first pairs are steps.
#[test]
fn a_step_beyond_the_maximum_speed_is_refused() {
    for (max_speed, refused) in [(5.0, true), (15.0, false)] {
        let mut cfg = forward_config(45.0);
        cfg.uncertainty.max_speed_m_s = max_speed;
        let mut r = rig(&cfg);
        let att = Attitude::from_deg(0.0, -2.0, 0.0);
        let mut sigma = 0.0;
        for i in 0..4u32 {
            let pos = Vector3::new(f64::from(i), 0.0, -30.0);
            let img = r.scene.render(pos, att);
            let Some(o) = r.feed(i, &img, att, 30.0) else {
                continue;
            };
            if refused {
                assert_eq!(
                    o.status,
                    StepStatus::NoEstimate(vouch::core::NoEstimate::ImplausibleMotion),
                    "frame {i}"
                );
                assert_eq!(o.pos_ne_m, Vector2::zeros());
                assert!(
                    o.cov.sigma_n_m() > sigma,
                    "σ grows through the refused steps"
                );
                sigma = o.cov.sigma_n_m();
            } else {
                assert_eq!(o.status, StepStatus::Updated, "frame {i}");
            }
        }
        assert_eq!(r.tracker.stats().implausible_motion > 0, refused);
    }
}

/// A hovering camera (no translation, the attitude wobbling): the floor normal is not
/// observable from the homography then; with the attitude's normal the step is solved anyway
/// and is zero (before the normal was taken from the attitude, every hover pair failed).
#[test]
fn a_hovering_camera_gives_zero_steps() {
    let cfg = forward_config(45.0);
    let mut r = rig(&cfg);
    let pos = Vector3::new(5.0, -3.0, -20.0);
    let mut updated = 0;
    let mut last = Vector2::zeros();
    for i in 0..10u32 {
        let w = f64::from(i).sin();
        let att = Attitude::from_deg(0.5 * w, -2.0 + 0.5 * w, 10.0 + w);
        let img = r.scene.render(pos, att);
        if let Some(o) = r.feed(i, &img, att, 20.0) {
            updated += usize::from(o.status == StepStatus::Updated);
            last = o.pos_ne_m;
        }
    }
    assert_eq!(updated, 9, "every hover pair gives a step");
    assert!(last.norm() < 0.05, "hover drift {:.3} m", last.norm());
}

/// The essential matrix on the same oblique floor flight: the reason the floor step is used
/// over a floor. E's translation direction, compared with the truth's, is printed per step;
/// the floor step must be the better of the two.
#[test]
fn over_a_floor_the_homography_beats_the_essential_matrix() {
    let cfg = forward_config(45.0);
    let r = rig(&cfg);
    let mut fe = vouch::frontend::FrontEnd::new(
        vouch::frontend::FrontEndConfig::for_essential(
            vouch::frontend::DetectorKind::Akaze,
            vouch::frontend::Association::Auto,
            1000,
            0.8,
            0.5,
            None,
        ),
        None,
    )
    .expect("front end");
    let k = vouch::core::Intrinsics::centred(554.0, 640, 480).k();
    let att = Attitude::from_deg(1.0, -3.0, 30.0);
    let r_nc = cfg.mount().r_cam_to_ned(&att);
    let yaw = 30f64.to_radians();
    let truth_dir = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let (mut e_bad, mut f_bad, mut steps) = (0, 0, 0);
    for i in 0..20u32 {
        let d = f64::from(i);
        let img = r
            .scene
            .render(Vector3::new(d * yaw.cos(), d * yaw.sin(), -30.0), att);
        fe.push_frame(&img).expect("push");
        if i == 0 {
            continue;
        }
        let (src, dst) = fe.correspondences();
        let (src, dst) = (src.clone(), dst.clone());
        steps += 1;
        let e = vouch::frontend::solvers::essential_step(
            &src,
            &dst,
            &k,
            2.0,
            40.0,
            vouch::frontend::solvers::RobustKind::Usac,
        )
        .expect("opencv");
        let e_deg = e.map_or(180.0, |s| {
            (r_nc * s.t_cam1_in_cam0_unit)
                .dot(&truth_dir)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        });
        let n_cam = r_nc.transpose() * Vector3::z();
        let f = vouch::frontend::solvers::plane_step(
            &mut Default::default(),
            &src,
            &dst,
            &k,
            &n_cam,
            30.0,
            Some(&nalgebra::Matrix3::identity()),
        )
        .expect("opencv");
        let f_deg = f.map_or(180.0, |p| {
            (r_nc * p.t_cam1_in_cam0_m.normalize())
                .dot(&truth_dir)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees()
        });
        println!("step {i}: direction error E {e_deg:6.1}°, floor {f_deg:5.2}°");
        e_bad += usize::from(e_deg > 10.0);
        f_bad += usize::from(f_deg > 10.0);
    }
    println!("steps off by more than 10°: E {e_bad} of {steps}, floor {f_bad} of {steps}");
    assert_eq!(f_bad, 0);
    assert!(e_bad > f_bad);
}

/// A black frame in the middle is a counted no-estimate, not an error, and the next frame
/// pairs with the last good one.
#[test]
fn a_dark_frame_is_a_no_estimate_and_tracking_resumes() {
    let cfg = forward_config(45.0);
    let mut r = rig(&cfg);
    let att = Attitude::from_deg(0.0, 0.0, 0.0);
    let mut statuses = Vec::new();
    for i in 0..4u32 {
        let pos = Vector3::new(0.5 * f64::from(i), 0.0, -20.0);
        let mut img = r.scene.render(pos, att);
        if i == 2 {
            img.set_to(&opencv::core::Scalar::all(0.0), &opencv::core::no_array())
                .expect("black");
        }
        let out = r.feed(i, &img, att, 20.0);
        statuses.push(out.map(|o| o.status));
    }
    assert_eq!(statuses[0], None);
    assert_eq!(statuses[1], Some(StepStatus::Updated));
    assert!(
        matches!(statuses[2], Some(StepStatus::NoEstimate(n)) if n.as_str() == "dark"),
        "{statuses:?}"
    );
    assert_eq!(statuses[3], Some(StepStatus::Updated));
    // frame 3 paired with frame 1: 1 m north in one step
    let p = r.tracker.position_ne_m();
    assert!((p.x - 1.5).abs() < 0.05 && p.y.abs() < 0.05, "{p:?}");
}

#[test]
fn speed_scale_needs_a_speed() {
    let text = "model = \"essential\"\n[essential]\nscale = \"speed\"\n";
    let e = Config::parse(text, Path::new("f.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("essential.speed_m_s"), "{e}");
    let e = Config::parse("[essential]\ndetecter = \"orb\"\n", Path::new("f.toml"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("detecter"), "{e}");
}

fn sim_settings(seed: u64) -> vouch::sitl::SimSettings {
    let mut a = vouch::cli::sim::SimArgs::with_defaults("delivery", seed, std::env::temp_dir());
    a.config =
        Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/companion/sim-forward.toml"));
    a.fps = 10.0;
    vouch::cli::sim::settings(&a).expect("settings")
}

/// The lock-step SITL delivery flight with the forward camera: measured RMSE 0.205 m over 60 m,
/// length error +0.33 %, no failed pair (hover at both ends included).
#[test]
fn sitl_delivery_with_the_forward_camera() {
    let o = vouch::sitl::run(&sim_settings(1), &mut |_, _| {}).expect("flight");
    let s = vouch::sitl::summarize(&o);
    println!("{s:?}");
    assert_eq!(s.failed_pairs, 0);
    assert!(s.track.rmse_m < 0.5, "RMSE {:.3} m", s.track.rmse_m);
    assert!(
        s.track.length_error_pct.abs() < 1.0,
        "{:.2} %",
        s.track.length_error_pct
    );
    assert_eq!(s.accepted_by_ekf, 1.0);
}

/// The stated covariance of the forward pipeline over 10 seeded flights (each with its own
/// calibration error, sensor noise and texture): measured k2 0.967, NEES 1.89 over 20 flights
/// (`vouch montecarlo --config configs/companion/sim-forward.toml --detectors akaze`).
#[test]
fn forward_k2_coverage_over_10_seeds_between_090_and_099() {
    let (mut c2, mut nees) = (0.0, 0.0);
    let n = 10;
    for seed in 0..n {
        let o = vouch::sitl::run(&sim_settings(500 + seed), &mut |_, _| {}).expect("flight");
        let s = vouch::sitl::summarize(&o);
        println!(
            "seed {}: final err {:.3} m, σ {:.3}/{:.3}, k2 {:.3}, NEES {:.2}",
            500 + seed,
            s.track.final_error_m,
            s.track.final_sigma_n_m,
            s.track.final_sigma_e_m,
            s.track.coverage_k2,
            s.track.nees_mean
        );
        c2 += s.track.coverage_k2;
        nees += s.track.nees_mean;
    }
    let nf = n as f64;
    println!("over {n} seeds: k2 {:.3}, NEES {:.2}", c2 / nf, nees / nf);
    assert!((0.90..=0.99).contains(&(c2 / nf)), "k2 {:.3}", c2 / nf);
}

/// The pool crawler (configs/missions/pool-crawler.toml: level, 0.4 m above the floor, three
/// 90° turns on the spot) with VO's own rotation: each turn is found and VO's heading change
/// compared with the truth. Over 20 seeded flights the error was 0.21° per 90° median, 0.65° at
/// worst (docs/underwater.md; measured with an exact mount, before flights with VO's rotation
/// drew a mount error from u_level_deg); each turn of one flight must be within the target's 1°
/// per 90°.
/// The path's length must be right to 3 %: while the crawler turns on the spot, a step without
/// parallax once took the recent speed as its length (+4 to +11 % over 20 flights; now −1.4 to
/// +1.3 %). With the autopilot's attitude no turn is reported (VO does not measure the heading).
#[test]
fn turns_of_the_pool_crawler_are_measured() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (cfg, vo) in [
        ("sim-forward-vo-rotation.toml", true),
        ("sim-forward.toml", false),
    ] {
        let mission = root.join("configs/missions/pool-crawler.toml");
        let mut a = vouch::cli::sim::SimArgs::with_defaults(
            mission.to_str().expect("path"),
            1000,
            std::env::temp_dir(),
        );
        a.config = Some(root.join("configs/companion").join(cfg));
        a.texture_m_per_px = 0.001;
        let st = vouch::cli::sim::settings(&a).expect("settings");
        let o = vouch::sitl::run(&st, &mut |_, _| {}).expect("flight");
        let s = vouch::sitl::summarize(&o);
        println!("{cfg}: {:?}", s.turns);
        assert_eq!(s.failed_pairs, 0, "{cfg}");
        if !vo {
            assert!(s.turns.is_empty(), "{cfg}: {:?}", s.turns);
            continue;
        }
        assert_eq!(s.turns.len(), 3, "{:?}", s.turns);
        for t in &s.turns {
            assert!((85.0..95.0).contains(&t.true_deg.abs()), "{t:?}");
            assert!(t.error_per_90_deg < 1.0, "{t:?}");
        }
        assert!(
            s.track.length_error_pct.abs() < 3.0,
            "length error {:.2} %",
            s.track.length_error_pct
        );
    }
}

/// `vouch run` with `model = "essential"` over iceoryx2 and MAVLink to the simulated autopilot.
#[test]
fn vouch_run_with_the_forward_camera() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let p = format!("vf{}_", std::process::id());
    let out = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "run",
            "--config",
            "configs/companion/sim-forward.toml",
            "--duration-s",
            "12",
            "--ipc-prefix",
            &p,
            "--json",
        ])
        .current_dir(root)
        .output()
        .expect("vouch run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(s["errors"].as_array().map(Vec::len), Some(0), "{s}");
    let w = &s["world"];
    let received = w["poses_received"].as_u64().unwrap_or(0);
    assert!(received >= 30, "only {received} poses in 12 s: {s}");
    assert_eq!(w["poses_accepted_by_ekf"].as_u64(), Some(received), "{s}");
    assert!(w["rmse_m"].as_f64().unwrap_or(f64::NAN) < 1.0, "{s}");
    assert!(
        s["estimator_role"]["forward"]["steps"]
            .as_u64()
            .unwrap_or(0)
            >= 30,
        "{s}"
    );
}

/// Correspondences that are not numbers (a caller of the public `solve`, as `vouch tune` is,
/// handing over a corrupt cache) never reach the tracker's state: whatever the solvers make of
/// them, the position, its covariance and the integrated heading stay finite, and a good pair
/// afterwards is measured as before.
#[test]
fn non_finite_correspondences_leave_the_state_finite() {
    use opencv::core::{Point2f, Vector};
    use vouch::tracker::Matched;
    let mut cfg = forward_config(45.0);
    cfg.essential.rotation = vouch::config::RotationSource::Vo;
    let intr = cfg.intrinsics(640, 480).expect("intrinsics");
    let mut tr = EssentialTracker::new(&cfg, &intr, Vector2::zeros()).expect("tracker");
    let input = FrameInput {
        attitude: Attitude::from_deg(0.0, 0.0, 0.0),
        depth_m: 2.0,
        held_var: [0.0; 4],
    };
    // a grid of points and the same grid moved 3 px down the image (the floor coming closer)
    let grid: Vec<Point2f> = (0..12)
        .flat_map(|i| {
            (0..8).map(move |j| Point2f::new(40.0 + 50.0 * i as f32, 250.0 + 25.0 * j as f32))
        })
        .collect();
    let moved: Vector<Point2f> = grid.iter().map(|p| Point2f::new(p.x, p.y + 3.0)).collect();
    let grid: Vector<Point2f> = grid.into_iter().collect();
    let nan: Vector<Point2f> = (0..96).map(|_| Point2f::new(f32::NAN, f32::NAN)).collect();
    let inf: Vector<Point2f> = (0..96)
        .map(|i| Point2f::new(f32::INFINITY, i as f32))
        .collect();
    let finite_state = |tr: &EssentialTracker| {
        let c = tr.covariance().matrix();
        tr.position_ne_m().iter().all(|v| v.is_finite())
            && c.iter().all(|v| v.is_finite())
            && tr.heading_rad().is_finite()
    };
    let mut t = 0u64;
    let _ = tr.solve(t, &Matched::First, input);
    for bad in [(&nan, &nan), (&grid, &nan), (&inf, &moved)] {
        t += 100_000;
        // an OpenCV error is an answer too (the runtime skips and counts it): no panic either way
        let _ = tr.solve(t, &Matched::Pair(bad.0.clone(), bad.1.clone()), input);
        assert!(finite_state(&tr), "state after non-finite points");
    }
    t += 100_000;
    let _ = tr.solve(t, &Matched::First, input);
    t += 100_000;
    let out = tr
        .solve(t, &Matched::Pair(grid.clone(), moved.clone()), input)
        .expect("solve");
    assert!(out.is_some(), "a good pair after the bad ones gives a step");
    assert!(finite_state(&tr));
}

/// A held attitude states what it misses in the forward pipeline too. The oblique flight of
/// `floor_steps_follow_an_oblique_flight`, but frame 5 is given a heading 15° behind the truth
/// (an attitude held 150 ms in a 100°/s turn): the step out of it is turned into NED by the
/// wrong heading, a lasting cross-track error of about 1 m · tan 15° = 0.27 m (measured: −0.02
/// → −0.28 m). Given as held (σ 15° on the yaw), the final σ across the track states it (0.27
/// m); given as fresh, it does not (0.10 m, the error 2.7σ).
#[test]
fn a_held_heading_states_the_step_it_turns() {
    let cfg = forward_config(45.0);
    let yaw = 30f64.to_radians();
    let att = Attitude::from_deg(1.0, -3.0, 30.0);
    let h = 30.0;
    let run = |off_deg: f64, held: bool| {
        let mut r = rig(&cfg);
        let mut last = None;
        for i in 0..12u32 {
            let d = f64::from(i);
            let pos = Vector3::new(d * yaw.cos(), d * yaw.sin(), -h);
            let img = r.scene.render(pos, att);
            let (given, held_var) = if i == 5 {
                let v = if held {
                    off_deg.to_radians().powi(2)
                } else {
                    0.0
                };
                (
                    Attitude::from_deg(1.0, -3.0, 30.0 - off_deg),
                    [v, 0.0, 0.0, 0.0],
                )
            } else {
                (att, [0.0; 4])
            };
            let out = r.feed_input(
                i,
                &img,
                FrameInput {
                    attitude: given,
                    depth_m: h,
                    held_var,
                },
            );
            if let Some(o) = out {
                assert_eq!(o.status, StepStatus::Updated, "frame {i}");
                last = Some((o, pos));
            }
        }
        let (o, truth) = last.expect("steps");
        let err = o.pos_ne_m - Vector2::new(truth.x, truth.y);
        // across the track: the direction 90° from the heading
        let across = Vector2::new(-yaw.sin(), yaw.cos());
        let c = o.cov.matrix();
        let sigma = (across.transpose() * c * across)[(0, 0)].sqrt();
        (err.dot(&across), sigma)
    };
    let (e_true, _) = run(0.0, false);
    let (e_fresh, s_fresh) = run(15.0, false);
    let (e_held, s_held) = run(15.0, true);
    println!(
        "across the track: true heading {e_true:.3} m; 15° behind, fresh {e_fresh:.3} m σ \
         {s_fresh:.3} m, held {e_held:.3} m σ {s_held:.3} m"
    );
    assert!((e_held - e_fresh).abs() < 1e-9, "the same estimate");
    assert!(
        (e_held - e_true).abs() > 0.2,
        "the wrong heading displaces it: {e_true:.3} → {e_held:.3} m"
    );
    assert!(
        e_fresh.abs() > 2.0 * s_fresh,
        "given as fresh it is not stated"
    );
    assert!(
        e_held.abs() < 2.0 * s_held,
        "held: {e_held:.3} m, σ {s_held:.3} m"
    );
}
