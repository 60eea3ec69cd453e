//! The reliability findings, one test each: trust only the autopilot, reject absurd values at
//! every input, count what is corrupt, never panic, hang or exit 0 with a meaningless result.
//! Each of these failed before the fixes it names.

mod common;

use mavlink::dialects::ardupilotmega::*;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use vouch::mavlink::Bridge;
use vouch_hal::mavio::{pipe, ByteQueue, MavEncoder};

fn vouch() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vouch"))
}

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vouch-rel-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

fn heartbeat(autopilot: MavAutopilot, mavtype: MavType) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        autopilot,
        mavtype,
        ..Default::default()
    })
}

fn attitude(ms: u32, roll: f32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: ms,
        roll,
        ..Default::default()
    })
}

fn distance(ms: u32, cm: u16, min_cm: u16) -> MavMessage {
    MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
        time_boot_ms: ms,
        min_distance: min_cm,
        max_distance: 4000,
        current_distance: cm,
        orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
        ..Default::default()
    })
}

/// A bridge fed by hand: (system, component) → bytes.
struct Feed {
    q: ByteQueue,
    bridge: Bridge<ByteQueue, ByteQueue>,
}

impl Feed {
    fn new() -> Self {
        let q = ByteQueue::default();
        Self {
            bridge: Bridge::new(q.clone(), ByteQueue::default()),
            q,
        }
    }
    fn send(&mut self, sys: u8, comp: u8, m: &MavMessage) {
        MavEncoder::new(sys, comp)
            .encode(m, &mut self.q)
            .expect("encode");
    }
    fn at(&mut self, now_us: u64) {
        self.bridge.receive(now_us);
    }
}

/// A second system sending ATTITUDE (and a sonar component with its own clock) neither drags
/// the attitude nor reboots the autopilot's clock: only the locked autopilot is heard, the rest
/// is counted per sender. Before: taken from anyone, one clock for all.
#[test]
fn only_the_autopilot_is_trusted() {
    let mut f = Feed::new();
    // a ground station and a companion announce themselves first: not autopilots
    f.send(
        255,
        190,
        &heartbeat(MavAutopilot::MAV_AUTOPILOT_INVALID, MavType::MAV_TYPE_GCS),
    );
    f.send(
        7,
        1,
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_GCS,
        ),
    );
    f.send(
        1,
        1,
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        ),
    );
    for k in 0..50u32 {
        f.send(1, 1, &attitude(10_000 + k * 20, 0.1));
        // another system with a wild attitude, a sonar 1.1 s behind
        f.send(2, 1, &attitude(10_000 + k * 20, 1.2));
        f.send(1, 194, &attitude(8_900 + k * 20, -0.9));
        f.at(5_000_000 + u64::from(k) * 20_000);
    }
    let b = &f.bridge;
    assert_eq!(b.target(), Some((1, 1)));
    assert_eq!(b.stats.autopilot_reboots, 0, "{:?}", b.stats);
    let a = b.attitude_at(5_000_000 + 49 * 20_000).expect("attitude");
    assert!((a.roll_rad - 0.1).abs() < 1e-6, "{a:?}");
    assert_eq!(b.stats.ignored, 100);
    let senders: Vec<(u8, u8, u64)> = b
        .stats
        .ignored_by_sender
        .iter()
        .map(|c| (c.system_id, c.component_id, c.messages))
        .collect();
    assert_eq!(senders, vec![(2, 1, 50), (1, 194, 50)]);
}

/// On the real ArduSub log (a camera, a companion and a ground station beside the autopilot):
/// the autopilot's HEARTBEAT is locked onto, no false reboots, and from then on the attitude is
/// there 0.98 of the time (with a sonar component 1.1 s behind, the audit saw 898 false reboots
/// and 0.90).
#[test]
fn the_real_log_gives_no_false_reboots() {
    let o = vouch()
        .args(["replay", "--as-fast-as-possible", "--json", "--tlog"])
        .arg(common::shared_data("tlogs/ardusub_small.tlog"))
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let reboots = j["bridge"]["autopilot_reboots"].as_u64().expect("reboots");
    let avail = j["attitude_available_fraction_after_lock"]
        .as_f64()
        .expect("fraction");
    println!(
        "reboots {reboots}, attitude available {avail:.3} after the lock, ignored {}",
        j["bridge"]["ignored"]
    );
    assert_eq!(j["autopilot"]["system_id"], 1);
    assert_eq!(j["autopilot"]["component_id"], 1);
    assert_eq!(reboots, 0);
    assert!(avail > 0.98, "attitude available {avail}");
    assert!(j["bridge"]["ignored"].as_u64().is_some_and(|n| n > 0));
}

/// Absurd ranges never become a height: RANGEFINDER 3e38 m and 1e6 m, DISTANCE_SENSOR 0 cm with
/// min 0, a reading above the ceiling. Before: x ≈ 9e37 m sent to the autopilot.
#[test]
fn absurd_ranges_are_rejected() {
    let mut f = Feed::new();
    f.send(
        1,
        1,
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        ),
    );
    f.send(1, 1, &attitude(1_000, 0.0));
    for d in [3.0e38f32, 1.0e6, f32::NAN, -5.0, 0.0] {
        f.send(
            1,
            1,
            &MavMessage::RANGEFINDER(RANGEFINDER_DATA {
                distance: d,
                voltage: 0.0,
            }),
        );
    }
    f.send(1, 1, &distance(1_010, 0, 0));
    f.send(1, 1, &distance(1_020, 3999, 20)); // inside the sensor's limits: taken
    f.at(2_000_000);
    let b = &f.bridge;
    assert_eq!(b.stats.range_rejected, 6, "{:?}", b.stats);
    let h = b.height_at(2_000_000).expect("the one valid range");
    assert!((h - 39.99).abs() < 1e-6, "{h}");
}

/// 49.7 days of autopilot uptime: `time_boot_ms` wraps without a reboot, and a time that steps
/// back once (a corrupt field) is rejected, not a reboot. Before: an overflow panic in debug,
/// a false reboot per message in release.
#[test]
fn boot_time_wrap_and_a_lone_step_back_are_not_reboots() {
    let mut f = Feed::new();
    f.send(
        1,
        1,
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        ),
    );
    let start = u32::MAX - 400;
    for k in 0..40u32 {
        f.send(1, 1, &attitude(start.wrapping_add(k * 20), 0.05));
        if k == 20 {
            // a corrupt field: 100 s back
            f.send(
                1,
                1,
                &attitude(start.wrapping_add(k * 20).wrapping_sub(100_000), 0.05),
            );
        }
        f.at(9_000_000 + u64::from(k) * 20_000);
    }
    let b = &f.bridge;
    assert_eq!(b.stats.autopilot_reboots, 0, "{:?}", b.stats);
    assert_eq!(b.stats.time_rejected, 1);
    assert!(b.attitude_at(9_000_000 + 39 * 20_000).is_ok());
}

/// Garbage on a live UDP link is counted; datagrams larger than 2 KiB arrive whole. Before: 0
/// counted after 36 000 garbage datagrams; 51 of 100 large datagrams' frames decoded.
#[test]
fn corrupt_and_large_datagrams_on_udp() {
    use vouch_hal::link::{LinkSpec, ReconnectingLink};
    let rx = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
    let addr = rx.local_addr().expect("addr");
    drop(rx);
    let link = ReconnectingLink::open(LinkSpec::UdpIn(addr)).expect("udpin");
    let mut bridge = Bridge::new(link.clone(), link.clone());
    let tx = std::net::UdpSocket::bind("127.0.0.1:0").expect("tx");
    tx.connect(addr).expect("connect");
    let mut rng = vouch_sim::rng::SplitMix64::new(7);
    // the socket's buffer holds a few hundred kB: read as it is sent
    let pump = |bridge: &mut Bridge<ReconnectingLink, ReconnectingLink>| {
        for _ in 0..50 {
            bridge.receive(vouch_hal::clock::monotonic_us());
        }
    };
    for _ in 0..200 {
        let junk: Vec<u8> = (0..300).map(|_| rng.next_u64() as u8).collect();
        tx.send(&junk).expect("send junk");
        pump(&mut bridge);
    }
    // 100 datagrams of ~8 KB, each of 200 frames
    let mut enc = MavEncoder::new(1, 1);
    let mut hb = Vec::new();
    enc.encode(
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        ),
        &mut hb,
    )
    .expect("hb");
    tx.send(&hb).expect("send hb");
    for d in 0..100u32 {
        let mut dg = Vec::new();
        for k in 0..200u32 {
            let m = MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: 1000 + (d * 200 + k) * 2,
                roll: 0.1,
                pitch: 0.2,
                yaw: 0.3,
                rollspeed: 0.01,
                pitchspeed: 0.02,
                yawspeed: 0.03,
            });
            enc.encode(&m, &mut dg).expect("encode");
        }
        assert!(dg.len() > 2048);
        tx.send(&dg).expect("send");
        pump(&mut bridge);
    }
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while bridge.stats.attitude < 20_000 && std::time::Instant::now() < deadline {
        bridge.receive(vouch_hal::clock::monotonic_us());
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert_eq!(bridge.stats.attitude, 20_000, "{:?}", bridge.stats);
    assert!(
        bridge.stats.skipped_bytes >= 200 * 300 / 2,
        "{:?}",
        bridge.stats
    );
    assert!(bridge.stats.bad_frames > 0, "{:?}", bridge.stats);
}

/// With a signing key, unsigned frames are rejected and counted; signed ones flow both ways
/// (the simulated autopilot signs and verifies like ArduPilot with SIGNING set up).
#[test]
fn signed_links_reject_unsigned_frames() {
    use vouch_sim::autopilot::SimAutopilot;
    use vouch_sim::sensors::{AltimeterModel, ImuModel};
    let key = vouch::config::signing_key("passphrase:vouch test").expect("key");
    let (ap_end, br_end) = pipe();
    let mut ap = SimAutopilot::new(
        ap_end.rx.clone(),
        ap_end.tx.clone(),
        3,
        ImuModel::default(),
        AltimeterModel::default(),
    );
    ap.sign_with(key);
    let cfg = vouch::mavlink::bridge::BridgeConfig {
        signing_key: Some(key),
        ..Default::default()
    };
    let mut br = Bridge::with_config(br_end.rx.clone(), br_end.tx.clone(), cfg);
    let truth = vouch_sim::TruthState {
        t_us: 0,
        pos_ned_m: nalgebra::Vector3::new(0.0, 0.0, -30.0),
        vel_ned_m_s: nalgebra::Vector3::zeros(),
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad: 0.3,
        vo: true,
    };
    // an unsigned ATTITUDE injected on the link before anything else
    let mut inject = ap_end.tx.clone();
    MavEncoder::new(1, 1)
        .encode(&attitude(5, 1.0), &mut inject)
        .expect("encode");
    for k in 0..200u64 {
        let t = k * 5_000;
        ap.step(t, &vouch_sim::TruthState { t_us: t, ..truth });
        br.receive(t);
        br.poll_out(t);
        ap.receive(t);
    }
    assert!(br.stats.unsigned_rejected >= 1, "{:?}", br.stats);
    assert!(br.stats.attitude >= 40, "{:?}", br.stats);
    let a = br.attitude_at(995_000).expect("attitude");
    assert!((a.yaw_rad - 0.3).abs() < 0.05, "{a:?}");
    // and what vouch sends is accepted: the autopilot heard no unsigned frame from us
    assert_eq!(ap.unsigned_rejected(), 0);
    assert!(ap.companion_heartbeats > 0);
    // an unsigned bridge is not heard by a signing autopilot
    let (a2, b2) = pipe();
    let mut ap2 = SimAutopilot::new(
        a2.rx,
        a2.tx,
        3,
        ImuModel::default(),
        AltimeterModel::default(),
    );
    ap2.sign_with(key);
    let mut plain = Bridge::new(b2.rx, b2.tx);
    for k in 0..50u64 {
        plain.poll_out(k * 20_000);
        ap2.receive(k * 20_000);
    }
    assert!(ap2.unsigned_rejected() > 0 && ap2.companion_heartbeats == 0);
}

/// ArduPilot forwards every heartbeat it hears: an antenna tracker's (which reports
/// ArduPilot as its autopilot) arriving first is not locked onto, and a second vehicle's,
/// after ours, is counted and never used.
#[test]
fn a_tracker_or_another_vehicle_is_not_the_autopilot() {
    let mut f = Feed::new();
    f.send(
        2,
        1,
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_ANTENNA_TRACKER,
        ),
    );
    f.send(
        1,
        1,
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        ),
    );
    f.send(
        3,
        1,
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_FIXED_WING,
        ),
    );
    f.send(3, 1, &attitude(100, 0.7));
    f.send(1, 1, &attitude(100, 0.1));
    f.at(200_000);
    assert_eq!(f.bridge.target(), Some((1, 1)));
    assert_eq!(f.bridge.stats.other_autopilot_heartbeats, 1);
    let a = f.bridge.attitude_at(200_000).expect("attitude");
    assert!((a.roll_rad - 0.1).abs() < 1e-6, "{a:?}");
}

/// The signature timestamps of the signed MAVLink 2 frames in `bytes`, in order.
fn signature_timestamps(bytes: &[u8]) -> Vec<u64> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 10 <= bytes.len() {
        if bytes[i] != 0xFD {
            i += 1;
            continue;
        }
        let len = usize::from(bytes[i + 1]);
        let signed = bytes[i + 2] & 0x01 != 0;
        let end = i + 10 + len + 2 + if signed { 13 } else { 0 };
        if end > bytes.len() {
            break;
        }
        if signed {
            let ts = &bytes[i + 10 + len + 3..i + 10 + len + 9];
            let mut b = [0u8; 8];
            b[..6].copy_from_slice(ts);
            out.push(u64::from_le_bytes(b));
        }
        i = end;
    }
    out
}

/// A signed link's receiver refuses a sender whose timestamps run more than a minute behind its
/// own (ArduPilot's and mavlink's signature check): a companion without a clock, booted in the
/// past, must sign no earlier than the newest timestamp it has received, or the autopilot
/// ignores it for good. One signing state serves both ways.
#[test]
fn a_signed_link_sends_no_earlier_than_it_received() {
    use std::io::Read;
    let key = vouch::config::signing_key("passphrase:vouch test").expect("key");
    let (inp, out) = (ByteQueue::default(), ByteQueue::default());
    let cfg = vouch::mavlink::bridge::BridgeConfig {
        signing_key: Some(key),
        ..Default::default()
    };
    let mut br = Bridge::with_config(inp.clone(), out.clone(), cfg);
    // the autopilot's clock a day ahead of this computer's (10 µs units since 2015)
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_micros();
    let ahead = ((now - 1_420_070_400_000_000) / 10) as u64 + 86_400 * 100_000;
    let mut raw = mavlink::MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(
        mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        },
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        ),
    );
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&ahead.to_le_bytes()[..6]);
    *raw.signature_link_id_mut() = 0;
    let mut sig = [0u8; 6];
    raw.calculate_signature(&key, &mut sig);
    raw.signature_value_mut().copy_from_slice(&sig);
    inp.clone().write_all(raw.raw_bytes()).expect("write");
    br.receive(1_000_000);
    assert_eq!(
        br.stats.heartbeats, 1,
        "the signed heartbeat is heard: {:?}",
        br.stats
    );
    for k in 0..5u64 {
        br.poll_out(1_000_000 + k * 500_000);
    }
    // (the queue says WouldBlock once it is empty, as a non-blocking socket)
    let (mut sent, mut buf, mut q) = (Vec::new(), [0u8; 4096], out.clone());
    while let Ok(n @ 1..) = q.read(&mut buf) {
        sent.extend_from_slice(&buf[..n]);
    }
    let ts = signature_timestamps(&sent);
    assert!(!ts.is_empty(), "nothing signed was sent");
    assert!(
        ts.iter().all(|t| *t >= ahead),
        "sent at {:?}, received {ahead}",
        &ts[..ts.len().min(4)]
    );
}

fn run_fails(args: &[&str], want: &str) {
    let o = vouch().args(args).output().expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && o.status.code() != Some(101),
        "{args:?}: exit {:?}, {err}",
        o.status.code()
    );
    assert!(err.contains(want), "{args:?}: {err}");
}

/// Arguments at the edge of floating point are errors with the flag, never a panic (exit 101)
/// or a hang. Before: `Cov2::clip_psd` and `Duration::from_secs_f64` panicked, `--fps inf`
/// looped forever, `--texture-m-per-px 0` spun in `cv::remap`.
#[test]
fn absurd_arguments_are_errors() {
    let d = tmp("args");
    let img = d.join("a.png");
    let tex = vouch_sim::GroundTexture::procedural(1, 512, 0.05).expect("tex");
    let scene = common::Scene::new(&tex, 320, 240, 277.0);
    let m = scene.render(
        nalgebra::Vector3::new(0.0, 0.0, -20.0),
        vouch::core::Attitude::default(),
    );
    opencv::imgcodecs::imwrite_def(img.to_str().expect("utf8"), &m).expect("write");
    let a = img.to_str().expect("utf8");
    run_fails(
        &[
            "pair",
            "--a",
            a,
            "--b",
            a,
            "--altitude-m",
            "1e300",
            "--focal-px",
            "277",
        ],
        "altitude",
    );
    run_fails(
        &[
            "pair",
            "--a",
            a,
            "--b",
            a,
            "--altitude-m",
            "20",
            "--focal-px",
            "1e-300",
        ],
        "--focal-px",
    );
    run_fails(&["run", "--duration-s", "inf"], "--duration-s");
    run_fails(
        &["bench", "transport", "--interval-ms", "inf"],
        "--interval-ms",
    );
    run_fails(
        &["bench", "transport", "--sizes", "100000x100000"],
        "--sizes",
    );
    run_fails(&["sim", "--fps", "1e7"], "--fps");
    let tlog = common::shared_data("tlogs/ardusub_small.tlog");
    let t = tlog.to_str().expect("utf8");
    run_fails(
        &["replay", "--tlog", t, "--render", "--fps", "inf"],
        "--fps",
    );
    run_fails(
        &["replay", "--tlog", t, "--render", "--height-m", "inf"],
        "--height-m",
    );
    run_fails(
        &["replay", "--tlog", t, "--render", "--texture-m-per-px", "0"],
        "--texture-m-per-px",
    );
    run_fails(&["sim", "--blur-px", "1e6"], "--blur-px");
    run_fails(&["sim", "--turbidity-per-m=-1"], "--turbidity-per-m");
    run_fails(&["sim", "--turbidity-per-m", "NaN"], "--turbidity-per-m");
    run_fails(&["sim", "--caustics", "1.5"], "--caustics");
    run_fails(&["sim", "--floor-tiles-m", "2"], "--floor-tiles-m");
    run_fails(
        &["sim", "--floor-tiles-m", "0.025", "--texture", "x.png"],
        "--floor-tiles-m and --texture",
    );
    run_fails(
        &[
            "montecarlo",
            "--floor-tiles-m",
            "0.025",
            "--textures",
            "x",
            "--flights",
            "1",
        ],
        "--floor-tiles-m and --textures",
    );
    run_fails(&["sim", "--texture-m-per-px", "0"], "--texture-m-per-px");
    let mission = d.join("far.toml");
    std::fs::write(
        &mission,
        "name = \"far\"\n[[waypoint]]\nn_m = 1e12\ne_m = 0.0\nalt_m = 50.0\nspeed_m_s = 5.0\nvo = true\n",
    )
    .expect("mission");
    run_fails(
        &["sim", "--mission", mission.to_str().expect("utf8")],
        "n_m",
    );
    let slow = d.join("slow.toml");
    std::fs::write(
        &slow,
        "name = \"slow\"\n[[waypoint]]\nn_m = 100.0\ne_m = 0.0\nalt_m = 50.0\nspeed_m_s = 0.001\nvo = true\n",
    )
    .expect("mission");
    run_fails(
        &["sim", "--mission", slow.to_str().expect("utf8")],
        "speed_m_s",
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// Out-of-range configuration values name the file and the key (not a CLI flag). Before: NaN
/// principal points, mount angles and distortion were accepted; `sim.fps = 0` gave 0 frames.
#[test]
fn config_values_are_range_checked_with_their_key() {
    let d = tmp("cfg");
    for (text, key) in [
        ("[camera]\ncx_px = nan\n", "camera.cx_px"),
        (
            "[camera]\nmount_pitch_deg = inf\n",
            "camera.mount_pitch_deg",
        ),
        (
            "[camera]\ndistortion = [0.1, nan]\n",
            "camera.distortion[1]",
        ),
        (
            "[frontend]\nmask_rect = [0.5, 0.0, 0.2, 1.0]\n",
            "frontend.mask_rect",
        ),
        ("[essential]\nratio_test = 7.0\n", "essential.ratio_test"),
        (
            "[companion]\ncamera_timeout_ms = 0\n",
            "companion.camera_timeout_ms",
        ),
        ("[companion.sim]\nfps = 0.0\n", "companion.sim.fps"),
        (
            "[companion.sim]\ntexture_m_per_px = 0.0\n",
            "companion.sim.texture_m_per_px",
        ),
        (
            "[uncertainty]\nu_roll_deg = 1e300\n",
            "uncertainty.u_roll_deg",
        ),
        (
            "[companion]\nsigning_key = \"abc\"\n",
            "companion.signing_key",
        ),
    ] {
        let p = d.join("c.toml");
        std::fs::write(&p, text).expect("write");
        let e = vouch::config::Config::load(&p).expect_err(text).to_string();
        assert!(e.contains(key) && e.contains("c.toml"), "{text}: {e}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// Bad files are errors that say what is wrong: a PNG claiming 20 000², a truncated JPEG, a
/// PNG given as a tlog, a calibration claiming a 100 000² matrix, a NaN in the ground truth.
/// Before: 1.66 GB decoded; a displacement from a half-grey frame; exit 0 with "0 messages";
/// an 80 GB allocation; `rmse: null` with exit 0.
#[test]
fn bad_files_are_clear_errors() {
    let d = tmp("files");
    let tex = vouch_sim::GroundTexture::procedural(1, 512, 0.05).expect("tex");
    let scene = common::Scene::new(&tex, 320, 240, 277.0);
    let m = scene.render(
        nalgebra::Vector3::new(0.0, 0.0, -20.0),
        vouch::core::Attitude::default(),
    );
    let png = d.join("a.png");
    opencv::imgcodecs::imwrite_def(png.to_str().expect("utf8"), &m).expect("png");
    let jpg = d.join("a.jpg");
    opencv::imgcodecs::imwrite_def(jpg.to_str().expect("utf8"), &m).expect("jpg");
    // a PNG that claims 20 000 × 20 000
    let mut huge = std::fs::read(&png).expect("read");
    huge[16..20].copy_from_slice(&20_000u32.to_be_bytes());
    huge[20..24].copy_from_slice(&20_000u32.to_be_bytes());
    let huge_p = d.join("huge.png");
    std::fs::write(&huge_p, &huge).expect("write");
    // the JPEG cut in half
    let j = std::fs::read(&jpg).expect("read");
    let cut = d.join("cut.jpg");
    std::fs::write(&cut, &j[..j.len() / 2]).expect("write");
    let p = |x: &Path| x.to_str().expect("utf8").to_string();
    for (bad, want) in [(&huge_p, "20000×20000"), (&cut, "cut short")] {
        run_fails(
            &[
                "pair",
                "--a",
                &p(&png),
                "--b",
                &p(bad),
                "--altitude-m",
                "20",
                "--focal-px",
                "277",
            ],
            want,
        );
    }
    run_fails(&["replay", "--tlog", &p(&png)], "no MAVLink records");
    // a calibration claiming a 100 000 × 100 000 camera matrix
    let cal = d.join("cal.yaml");
    std::fs::write(
        &cal,
        "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 100000\n   cols: 100000\n   dt: d\n   data: [ 1., 0., 0. ]\n",
    )
    .expect("cal");
    let e = vouch::eval::dataset::Calibration::load(&cal)
        .expect_err("too big")
        .to_string();
    assert!(e.contains("100000×100000"), "{e}");
    // NaN in a copy of SUBVO's ground truth
    let ds = d.join("ds");
    std::fs::create_dir_all(ds.join("images")).expect("dir");
    let src = common::shared_data("subvo-part1");
    for f in [
        "frame_00_00_21.000.jpg",
        "frame_00_00_22.000.jpg",
        "frame_00_00_23.000.jpg",
    ] {
        std::fs::copy(src.join("images").join(f), ds.join("images").join(f)).expect("copy");
    }
    std::fs::write(ds.join("gt1.csv"), "X,Z\n0,0\nnan,1\n1,2\n").expect("gt");
    run_fails(
        &["eval", "--dataset", &p(&ds), "--detector", "orb"],
        "line 3",
    );
    std::fs::write(ds.join("gt1.csv"), "X,Z\n0,0\n1,1\n1,2\n").expect("gt");
    for (flag, v) in [
        ("--hfov-deg", "0"),
        ("--hfov-deg", "nan"),
        ("--ransac-threshold", "0"),
        ("--stride", "1000"),
    ] {
        run_fails(
            &["eval", "--dataset", &p(&ds), "--detector", "orb", flag, v],
            flag,
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// Paced replay of a log with a 23 h pause does not sleep 23 h: the pause is shortened to
/// `--max-gap-s` and reported; a flipped bit in the first stamp costs that stamp only.
#[test]
fn paced_replay_skips_long_gaps() {
    let d = tmp("gap");
    let mut log = Vec::new();
    let mut enc = MavEncoder::new(1, 1);
    let mut rec = |t: u64, m: &MavMessage, out: &mut Vec<u8>| {
        out.extend(t.to_be_bytes());
        enc.encode(m, out).expect("encode");
    };
    let t0 = 1_700_000_000_000_000u64;
    rec(
        t0,
        &heartbeat(
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            MavType::MAV_TYPE_QUADROTOR,
        ),
        &mut log,
    );
    for k in 0..20u64 {
        rec(
            t0 + 10_000 + k * 20_000,
            &attitude(1000 + k as u32 * 20, 0.0),
            &mut log,
        );
    }
    for k in 0..20u64 {
        rec(
            t0 + 83_000_000_000 + k * 20_000,
            &attitude(500_000 + k as u32 * 20, 0.0),
            &mut log,
        );
    }
    log[0] ^= 0x20;
    let p = d.join("gap.tlog");
    std::fs::File::create(&p)
        .and_then(|mut f| f.write_all(&log))
        .expect("write");
    let o = vouch()
        .args(["replay", "--json", "--max-gap-s", "0.2", "--tlog"])
        .arg(&p)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j["messages"], 41, "{j}");
    assert_eq!(j["bad_timestamps"], 1, "{j}");
    assert_eq!(j["gaps"], 1, "{j}");
    assert!(
        j["paced_time_skipped_s"].as_f64().expect("skipped") > 82_000.0,
        "{j}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
