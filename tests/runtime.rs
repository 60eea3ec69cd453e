//! The companion runtime end to end: real iceoryx2 `ipc` services between the roles, real
//! MAVLink bytes over UDP loopback to a simulated autopilot, and the faults a vehicle meets —
//! a role process killed and restarted, stale attitude/altitude, a stalled camera.

use nalgebra::{Matrix3, Vector3};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vouch_hal::link::{split, UdpServer};
use vouch_sim::autopilot::SimAutopilot;
use vouch_sim::sensors::{AltimeterModel, ImuModel};
use vouch_sim::{CameraModel, GroundTexture, Renderer, TruthState};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_vouch")
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn prefix(tag: &str) -> String {
    format!("vt{}{}_", tag, std::process::id())
}

fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    f()
}

fn stop(mut c: Child) -> (bool, String) {
    // SAFETY: kill(2) on a child we own.
    unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
    let t0 = Instant::now();
    while c.try_wait().ok().flatten().is_none() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = c.kill();
    let st = c.wait().map(|s| s.success()).unwrap_or(false);
    let mut out = String::new();
    if let Some(mut o) = c.stdout.take() {
        let _ = o.read_to_string(&mut out);
    }
    (st, out)
}

#[test]
fn sim_run_end_to_end_with_a_monitor() {
    let p = prefix("a");
    let monitor = Command::new(bin())
        .args([
            "monitor",
            "--json",
            "--duration-s",
            "14",
            "--ipc-prefix",
            &p,
        ])
        .current_dir(root())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let run = Command::new(bin())
        .args([
            "run",
            "--config",
            "configs/companion/sim.toml",
            "--duration-s",
            "12",
            "--ipc-prefix",
            &p,
            "--json",
        ])
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // a second run on the same prefix is refused with the reason, not an iceoryx2 error
    let ipc = vouch::runtime::ipc::IpcSettings::load(
        Some(&root().join("configs/iceoryx2.toml")),
        Some(&p),
    )
    .unwrap();
    assert!(
        wait_until(Duration::from_secs(20), || {
            vouch::runtime::ipc::live_vouch_nodes(&ipc)
                .iter()
                .any(|n| n.name == "vouch-bridge")
        }),
        "the first run's bridge never appeared"
    );
    let second = Command::new(bin())
        .args([
            "run",
            "--config",
            "configs/companion/sim.toml",
            "--duration-s",
            "1",
            "--ipc-prefix",
            &p,
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert_eq!(second.status.code(), Some(2));
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("another vouch run") && err.contains(&p) && err.contains("--ipc-prefix"),
        "{err}"
    );
    let out = run.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["errors"].as_array().unwrap().len(), 0, "{s}");
    let w = &s["world"];
    let received = w["poses_received"].as_u64().unwrap();
    assert!(
        received >= 30,
        "only {received} poses reached the autopilot in 12 s: {s}"
    );
    assert_eq!(
        w["poses_accepted_by_ekf"].as_u64().unwrap(),
        received,
        "{s}"
    );
    assert!(w["rmse_m"].as_f64().unwrap() < 1.5, "{s}");
    let b = &s["bridge_role"];
    assert_eq!(b["stats"]["bad_frames"], 0);
    assert!(
        b["stats"]["attitude"].as_u64().unwrap() > 300,
        "ATTITUDE at 50 Hz: {b}"
    );
    // every pose the estimator published was sent (up to the ones in flight at stop)
    let e = &s["estimator_role"];
    let (ep, bp) = (
        e["poses"].as_u64().unwrap(),
        b["poses_sent"].as_u64().unwrap(),
    );
    assert!(ep >= bp && ep - bp <= 2, "estimator {ep}, bridge {bp}");
    assert!(
        bp >= received && bp - received <= 2,
        "bridge {bp}, autopilot {received}"
    );
    assert!(b["e2e_latency_ms_p99"].as_f64().unwrap() > 0.0);
    let delay = b["viso_delay_ms"].as_f64().unwrap();
    assert!(
        delay > 0.0 && delay <= b["e2e_latency_ms_p50"].as_f64().unwrap(),
        "{b}"
    );
    // the firmware was identified, the origin of sim.toml set once, the ground station told
    let st = &b["stats"];
    assert_eq!(st["firmware"]["family"], "ardu_pilot", "{st}");
    assert_eq!(st["firmware"]["version"]["minor"], 6, "{st}");
    assert_eq!(st["ingest_rule"], "cbrt_sum_squares");
    assert_eq!(st["origin"]["sent"], 1, "{st}");
    assert!(w["companion"]["origin"].is_array(), "{w}");
    let texts: Vec<&str> = w["companion"]["statustexts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t[1].as_str().unwrap())
        .collect();
    assert!(texts.contains(&"vouch: tracking"), "{texts:?}");
    assert!(
        w["companion"]["named_values"].as_u64().unwrap() >= 10,
        "{w}"
    );
    // the monitor, another process, saw poses and the health of all three roles
    let (_, mon) = stop(monitor);
    let lines: Vec<serde_json::Value> = mon
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    assert!(
        lines.iter().filter(|l| l["type"] == "pose").count() >= 10,
        "{mon}"
    );
    for role in ["camera", "bridge", "estimator"] {
        assert!(
            lines
                .iter()
                .any(|l| l["type"] == "health" && l["role"] == role),
            "no health from {role}: {mon}"
        );
    }
}

/// Renders `n` frames of a hover-and-drift over a procedural ground into `dir`.
fn render_frames(dir: &Path, n: usize, w: i32, h: i32, f: f64) {
    std::fs::create_dir_all(dir).unwrap();
    let tex = GroundTexture::procedural(7, 2048, 0.05).unwrap();
    let r = Renderer::new(&tex).unwrap();
    let cam = CameraModel {
        focal_px: f,
        cx_px: f64::from(w) / 2.0,
        cy_px: f64::from(h) / 2.0,
        width_px: w,
        height_px: h,
        r_cam_to_body: Matrix3::identity(),
    };
    let mut img = opencv::core::Mat::default();
    for i in 0..n {
        let pos = Vector3::new(0.25 * i as f64, 0.0, -30.0);
        r.render(&pos, &Matrix3::identity(), &cam, &mut img)
            .unwrap();
        opencv::imgcodecs::imwrite_def(dir.join(format!("f{i:04}.png")).to_str().unwrap(), &img)
            .unwrap();
    }
}

struct Autopilot {
    addr: std::net::SocketAddr,
    poses: Arc<AtomicU64>,
    paused: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
}

/// A simulated ArduCopter hovering at 30 m, on UDP, stepped at 200 Hz in real time.
fn autopilot() -> Autopilot {
    let server = UdpServer::bind(([127, 0, 0, 1], 0).into()).unwrap();
    let addr = server.local_addr().unwrap();
    let (rx, tx) = split(server);
    let poses = Arc::new(AtomicU64::new(0));
    let paused = Arc::new(AtomicBool::new(false));
    let stop = Arc::new(AtomicBool::new(false));
    let (p, pa, s) = (poses.clone(), paused.clone(), stop.clone());
    std::thread::spawn(move || {
        let imu = ImuModel {
            u_roll_deg: 0.025,
            u_pitch_deg: 0.025,
            u_yaw_deg: 0.15,
            rate_hz: 50.0,
            latency_us: 0,
        };
        let alt = AltimeterModel {
            u_m: 0.03,
            rate_hz: 20.0,
            latency_us: 0,
        };
        let mut ap = SimAutopilot::new(rx, tx, 3, imu, alt);
        let t0 = Instant::now();
        while !s.load(Ordering::SeqCst) {
            let t = t0.elapsed().as_micros() as u64;
            let truth = TruthState {
                t_us: t,
                pos_ned_m: Vector3::new(0.0, 0.0, -30.0),
                vel_ned_m_s: Vector3::zeros(),
                roll_rad: 0.0,
                pitch_rad: 0.0,
                yaw_rad: 0.0,
                vo: true,
            };
            if !pa.load(Ordering::SeqCst) {
                ap.step(t, &truth);
            }
            ap.receive(t);
            p.fetch_add(ap.received.drain(..).count() as u64, Ordering::SeqCst);
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    Autopilot {
        addr,
        poses,
        paused,
        stop,
    }
}

fn role(p: &str, cfg: &Path, args: &[&str]) -> Child {
    Command::new(bin())
        .args([
            "run",
            "--config",
            cfg.to_str().unwrap(),
            "--ipc-prefix",
            p,
            "--json",
        ])
        .args(args)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

#[test]
fn roles_as_processes_survive_restarts_stale_sensors_and_camera_stalls() {
    let dir: PathBuf = std::env::temp_dir().join(format!("vouch-rt-{}", std::process::id()));
    let frames = dir.join("frames");
    render_frames(&frames, 200, 320, 240, 277.0);
    let cfg = dir.join("vouch.toml");
    std::fs::write(
        &cfg,
        format!(
            "[camera]\nwidth_px = 320\nheight_px = 240\nfocal_px = 277.0\n[companion]\niceoryx2_config = \"{}\"\ncamera_timeout_ms = 400\nhealth_period_ms = 200\n",
            root().join("configs/iceoryx2.toml").display()
        ),
    )
    .unwrap();
    let p = prefix("b");
    let ap = autopilot();
    let cam_arg = format!("images:{}@8", frames.display());
    let link_arg = format!("udpout:{}", ap.addr);
    let monitor = Command::new(bin())
        .args([
            "monitor",
            "--json",
            "--ipc-prefix",
            &p,
            "--config",
            cfg.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let est = role(&p, &cfg, &["--role", "estimator"]);
    let mut bridge = role(&p, &cfg, &["--role", "bridge", "--link", &link_arg]);
    let camera = role(&p, &cfg, &["--role", "camera", "--camera", &cam_arg]);
    let count = || ap.poses.load(Ordering::SeqCst);
    assert!(
        wait_until(Duration::from_secs(30), || count() >= 5),
        "no poses at the autopilot"
    );

    // 1. the estimator process is killed and restarted: the others carry on
    let mut est = est;
    est.kill().unwrap();
    let _ = est.wait();
    std::thread::sleep(Duration::from_millis(300));
    let before = count();
    let est2 = role(&p, &cfg, &["--role", "estimator"]);
    assert!(
        wait_until(Duration::from_secs(30), || count() >= before + 5),
        "no poses after the estimator restarted"
    );
    assert!(bridge.try_wait().unwrap().is_none(), "bridge died");

    // 2. the autopilot stops streaming: no pose is sent on stale attitude/altitude, and poses
    //    resume by themselves
    ap.paused.store(true, Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(900));
    let c0 = count();
    std::thread::sleep(Duration::from_millis(1200));
    let c1 = count();
    assert_eq!(
        c0, c1,
        "poses were sent while attitude and altitude were stale"
    );
    ap.paused.store(false, Ordering::SeqCst);
    assert!(
        wait_until(Duration::from_secs(30), || count() >= c1 + 3),
        "poses did not resume after the sensors returned"
    );

    // 3. the camera dies: the estimator's deadline fires, no poses; a new camera brings them back
    let mut camera = camera;
    camera.kill().unwrap();
    let _ = camera.wait();
    std::thread::sleep(Duration::from_millis(800));
    let c2 = count();
    std::thread::sleep(Duration::from_millis(800));
    assert_eq!(count(), c2, "poses without frames");
    let camera2 = role(&p, &cfg, &["--role", "camera", "--camera", &cam_arg]);
    assert!(
        wait_until(Duration::from_secs(30), || count() >= c2 + 3),
        "poses did not resume with the new camera"
    );

    let (ok_e, out_e) = stop(est2);
    let (ok_c, _) = stop(camera2);
    let (ok_b, out_b) = stop(bridge);
    let (_, mon) = stop(monitor);
    ap.stop.store(true, Ordering::SeqCst);
    assert!(
        ok_e && ok_c && ok_b,
        "a role did not exit cleanly on SIGTERM"
    );
    let e: serde_json::Value = serde_json::from_str(&out_e).unwrap();
    let er = &e["estimator_role"];
    assert!(er["stale_attitude"].as_u64().unwrap() >= 1, "{er}");
    assert!(er["camera_stalls"].as_u64().unwrap() >= 1, "{er}");
    let b: serde_json::Value = serde_json::from_str(&out_b).unwrap();
    assert_eq!(b["bridge_role"]["stats"]["bad_frames"], 0);
    // health told why, as it happened
    for why in ["attitude stale", "camera stalled"] {
        assert!(mon.contains(why), "monitor never reported '{why}'");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_simulated_camera_passes_the_hal_conformance_suite() {
    let mut cfg = vouch::config::Config::default();
    cfg.camera.width_px = 320;
    cfg.camera.height_px = 240;
    cfg.camera.focal_px = Some(277.0);
    let mut a = vouch::cli::sim::SimArgs::with_defaults("delivery", 4, PathBuf::new());
    a.fps = 20.0;
    let mut s = vouch::cli::sim::settings(&a).unwrap();
    s.config = cfg;
    let ws = vouch::sitl::world_settings(&s).unwrap();
    let world = vouch_sim::world::World::start(&ws).unwrap();
    let mut cam = world.camera().unwrap();
    let n = vouch_hal::conformance::frame_source(&mut cam, 10).unwrap();
    assert_eq!(n, 10);
    world.finish();
}

#[test]
fn a_missing_camera_is_one_clear_error() {
    let o = Command::new(bin())
        .args([
            "run",
            "--config",
            "configs/companion/ardupilot-udp.toml",
            "--camera",
            "v4l2:/dev/video-none",
            "--link",
            "udpout:127.0.0.1:9",
            "--duration-s",
            "1",
            "--ipc-prefix",
            &prefix("c"),
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("/dev/video-none") && err.contains("ardupilot-udp.toml"),
        "{err}"
    );
    let o = Command::new(bin())
        .args([
            "run",
            "--config",
            "configs/companion/ardupilot-serial.toml",
            "--link",
            "serial:/dev/ttyNONE0:57600",
            "--camera",
            "images:/nonexistent@2",
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("/nonexistent"), "{err}");
    // a DroneCAN rangefinder on an interface that does not exist
    let cfg = std::env::temp_dir().join(format!("vouch-can-{}.toml", std::process::id()));
    std::fs::write(
        &cfg,
        "[camera]\nfocal_px = 500.0\n[companion]\nrangefinder = \"can:vcannone9\"\n",
    )
    .unwrap();
    let o = Command::new(bin())
        .args(["run", "--config"])
        .arg(&cfg)
        .args([
            "--link",
            "udpout:127.0.0.1:9",
            "--duration-s",
            "1",
            "--camera",
        ])
        .arg(format!(
            "images:{}@2",
            root().join("../shared/data/subvo-part1/images").display()
        ))
        .current_dir(root())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("rangefinder 'can:vcannone9'"), "{err}");
    // and without a focal length the estimator cannot run: a usage error naming the key
    let o = Command::new(bin())
        .args([
            "run",
            "--link",
            "udpout:127.0.0.1:9",
            "--camera",
            "images:/tmp@2",
        ])
        .current_dir(root())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("camera.focal_px"));
}
