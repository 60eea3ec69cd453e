//! The simulated autopilot and vouch's bridge over real MAVLink bytes: round trips byte for byte,
//! ArduCopter's stream behaviour, staleness, reboot, corrupt bytes, and UDP loopback.

mod common;
use common::hovering_vehicle as truth;
use mavlink::dialects::ardupilotmega::*;
use std::io::Write;
use vouch::core::{Attitude, Cov2};
use vouch::mavlink::{Bridge, COMPONENT_ID};
use vouch::tracker::pose::pose_cov21;
use vouch::tracker::sensors::Unavailable;
use vouch_hal::mavio::{pipe, ByteQueue, MavDecoder, MavEncoder, PipeEnd, UdpLink};
use vouch_sim::autopilot::SimAutopilot;
use vouch_sim::sensors::{AltimeterModel, ImuModel};

/// The pose sample the estimator would publish.
fn pose(
    t_us: u64,
    pos_ned_m: [f64; 3],
    c21: &[f32; 21],
    att: &Attitude,
    reset_counter: u32,
    quality: u32,
) -> vouch_hal::payload::PoseSample {
    vouch_hal::payload::PoseSample {
        capture_time_us: t_us,
        published_us: t_us,
        position_ned_m: pos_ned_m,
        attitude_rad: [att.roll_rad, att.pitch_rad, att.yaw_rad],
        pose_covariance: *c21,
        reset_counter,
        quality,
        inliers: quality,
    }
}

fn noiseless() -> (ImuModel, AltimeterModel) {
    (
        ImuModel {
            u_roll_deg: 0.0,
            u_pitch_deg: 0.0,
            u_yaw_deg: 0.0,
            ..ImuModel::default()
        },
        AltimeterModel {
            u_m: 0.0,
            ..AltimeterModel::default()
        },
    )
}

type Ap = SimAutopilot<ByteQueue, ByteQueue>;
type Br = Bridge<ByteQueue, ByteQueue>;

fn pair() -> (Ap, Br) {
    let (a, b): (PipeEnd, PipeEnd) = pipe();
    let (imu, alt) = noiseless();
    (
        SimAutopilot::new(a.rx, a.tx, 1, imu, alt),
        Bridge::new(b.rx, b.tx),
    )
}

fn run(ap: &mut Ap, br: &mut Br, from_us: u64, to_us: u64) {
    let mut t = from_us;
    while t <= to_us {
        ap.step(t, &truth(t));
        br.receive(t);
        br.poll_out(t);
        ap.receive(t);
        t += 5_000;
    }
}

#[test]
fn autopilot_streams_nothing_until_asked_then_the_bridge_decodes_its_values() {
    let (mut ap, mut br) = pair();
    // before the bridge asks: heartbeats only
    ap.step(0, &truth(0));
    ap.step(100_000, &truth(100_000));
    br.receive(100_000);
    assert_eq!(br.stats.attitude, 0);
    assert_eq!(br.target(), Some((1, 1)));
    assert_eq!(br.attitude_at(100_000), Err(Unavailable::NoData));
    run(&mut ap, &mut br, 105_000, 2_000_000);
    assert_eq!(ap.interval_us(30), Some(20_000));
    assert_eq!(ap.interval_us(132), Some(50_000));
    assert!(ap.companion_heartbeats >= 2);
    // ~50 Hz attitude over ~1.9 s
    assert!(
        (90..=100).contains(&br.stats.attitude),
        "attitude messages {}",
        br.stats.attitude
    );
    let a = br.attitude_at(2_000_000).expect("attitude");
    assert!(
        (a.roll_rad - 0.05).abs() < 1e-6
            && (a.pitch_rad + 0.08).abs() < 1e-6
            && (a.yaw_rad - 1.2).abs() < 1e-6
    );
    // the range is the slant along body z, converted back to the vertical 42 m (cm resolution)
    let h = br.height_at(2_000_000).expect("height");
    assert!((h - 42.0).abs() < 0.006, "height {h}");
    // GLOBAL_POSITION_INT's velocity (5 m/s north; the simulated EKF's error is 0.5 m/s bias
    // and 0.3 m/s noise per axis): what predicts the position through a tracking gap
    let v = br.rings().velocity_at(2_000_000).expect("velocity");
    assert!(
        (v[0] - 5.0).abs() < 2.0 && v[1].abs() < 2.0 && (v[0] - 5.0).abs() > 1e-3,
        "velocity {v:?}"
    );
    assert_eq!(br.rings().velocity_at(3_100_000), None, "older than 1 s");
    // stale after 500 ms without messages
    assert_eq!(br.attitude_at(2_600_000), Err(Unavailable::Stale));
}

#[test]
fn odometry_round_trip_is_byte_for_byte() {
    let (mut ap, mut br) = pair();
    run(&mut ap, &mut br, 0, 500_000);
    let mut cov = Cov2::from_sigmas(0.3, 0.2);
    cov.add_outer(&nalgebra::Vector2::new(0.05, -0.02), 1.0);
    let c21 = pose_cov21(&cov, 0.03f64.powi(2), [1e-7, 1e-7, 7e-6]);
    let att = Attitude::from_deg(2.0, -3.0, 45.0);
    // capture the bridge's bytes on their way
    let (tap_a, tap_b) = pipe();
    let mut tap_bridge = Bridge::new(tap_a.rx.clone(), tap_a.tx.clone());
    tap_bridge.send_pose(
        1_234_567,
        &pose(1_234_567, [10.5, -3.25, -42.0], &c21, &att, 3, 77),
    );
    let mut raw = Vec::new();
    let mut q = tap_b.rx.clone();
    std::io::Read::read_to_end(&mut q, &mut raw).ok();
    // the autopilot's parser
    let mut dec = MavDecoder::new(&raw[..]);
    let (h, m) = dec.poll().expect("decoded");
    assert_eq!(h.component_id, COMPONENT_ID);
    let MavMessage::ODOMETRY(o) = &m else {
        panic!("expected ODOMETRY, got {m:?}")
    };
    assert_eq!(o.time_usec, 1_234_567);
    assert_eq!((o.x, o.y, o.z), (10.5, -3.25, -42.0));
    assert_eq!(o.pose_covariance, c21);
    assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_FRD);
    assert_eq!(o.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
    assert_eq!((o.reset_counter, o.quality), (3, 77));
    // re-encoding what was parsed gives the same bytes
    let mut enc = MavEncoder::new(h.system_id as u8, h.component_id);
    let mut again = Vec::new();
    enc.encode(&m, &mut again).expect("encode");
    assert_eq!(again, raw, "re-encoded ODOMETRY differs");
    // and through the live pipe the autopilot (ArduCopter 4.6, which the bridge identified)
    // accepts it under EKF3's rules, with the stated σ (the ellipse's semi-major axis)
    br.send_pose(
        600_000,
        &pose(600_000, [1.0, 2.0, -42.0], &c21, &att, 0, 90),
    );
    ap.receive(600_000);
    let r = ap.received.last().expect("received");
    assert!(r.verdict.accepted, "{:?}", r.verdict);
    let stated = cov.major_var_m2().sqrt();
    assert!(
        (r.verdict.pos_err_m - stated).abs() < 1e-5,
        "{:?}",
        r.verdict
    );
}

#[test]
fn late_repeated_and_early_poses_are_not_sent() {
    let (mut ap, mut br) = pair();
    run(&mut ap, &mut br, 0, 500_000);
    let c21 = pose_cov21(&Cov2::from_sigmas(0.3, 0.2), 0.0009, [1e-7, 1e-7, 7e-6]);
    let att = Attitude::from_deg(2.0, -3.0, 45.0);
    let mut sent = |br: &mut Br, now_us: u64, t_us: u64| {
        let before = br.stats.odometry_sent;
        br.send_pose(now_us, &pose(t_us, [1.0, 2.0, -42.0], &c21, &att, 0, 90));
        ap.receive(now_us);
        br.stats.odometry_sent > before
    };
    assert!(sent(&mut br, 600_000, 580_000), "a fresh pose");
    // the same capture time again, and an earlier one
    assert!(!sent(&mut br, 610_000, 580_000));
    assert!(!sent(&mut br, 620_000, 570_000));
    // a backlog: the frame was captured 0.7 s before the bridge had its pose
    assert!(!sent(&mut br, 1_300_000, 600_000));
    assert_eq!(br.stats.poses_late, 1);
    // captured 0.2 s in the companion's future: another clock
    assert!(!sent(&mut br, 1_330_000, 1_530_000));
    assert_eq!(br.stats.poses_out_of_time, 3);
    // at the limits: 0.5 s old, then a few ms ahead
    assert!(sent(&mut br, 1_400_000, 900_000));
    assert!(sent(&mut br, 1_410_000, 1_420_000));
    assert_eq!(br.stats.odometry_sent, 3);
    assert_eq!(br.stats.poses_late, 1);
    assert_eq!(br.stats.poses_out_of_time, 3);
    let got: Vec<u64> = ap.received.iter().map(|r| r.t_us).collect();
    assert_eq!(got, [580_000, 900_000, 1_420_000], "what the autopilot got");
}

#[test]
fn autopilot_messages_round_trip_through_the_bridge_decoder() {
    // every message type the autopilot sends parses and re-encodes to the same bytes
    let (a, b) = pipe();
    let (imu, alt) = noiseless();
    let mut ap = SimAutopilot::new(a.rx, a.tx, 1, imu, alt);
    // ask for all streams directly
    let mut enc = MavEncoder::new(1, COMPONENT_ID);
    let mut w = b.tx.clone();
    for id in [30u32, 132, 33, 2] {
        let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: id as f32,
            param2: 100_000.0,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        enc.encode(&cmd, &mut w).expect("encode");
    }
    ap.receive(0);
    ap.step(0, &truth(0));
    let mut raw = Vec::new();
    std::io::Read::read_to_end(&mut b.rx.clone(), &mut raw).ok();
    let mut dec = MavDecoder::new(&raw[..]);
    let mut off = 0;
    let mut kinds = Vec::new();
    while let Some((h, m)) = dec.poll() {
        let mut again = Vec::new();
        MavEncoder::new(h.system_id as u8, h.component_id)
            .encode(&m, &mut again)
            .ok();
        // sequence numbers differ between encoders: compare with it patched in
        again[4] = h.sequence;
        let crc_free = |v: &[u8]| v[..v.len() - 2].to_vec();
        assert_eq!(
            crc_free(&again),
            crc_free(&raw[off..off + again.len()]),
            "{m:?}"
        );
        off += again.len();
        kinds.push(format!("{m:?}").split('(').next().unwrap_or("").to_string());
    }
    for k in [
        "HEARTBEAT",
        "COMMAND_ACK",
        "ATTITUDE",
        "DISTANCE_SENSOR",
        "GLOBAL_POSITION_INT",
        "SYSTEM_TIME",
    ] {
        assert!(kinds.iter().any(|x| x == k), "{k} missing from {kinds:?}");
    }
    assert_eq!(dec.bad_frames, 0);
}

#[test]
fn reboot_and_corrupt_bytes_are_survived() {
    let (a, b) = pipe();
    let (imu, alt) = noiseless();
    let mut noisy_tx = a.tx.clone();
    let mut ap = SimAutopilot::new(a.rx, a.tx, 1, imu, alt);
    let mut br = Bridge::new(b.rx, b.tx);
    run(&mut ap, &mut br, 0, 3_000_000);
    // garbage on the wire: a truncated frame and random bytes
    noisy_tx
        .write_all(&[0xFD, 0x1C, 0x00, 0x00, 0x07, 0x01, 0x01, 0x1E])
        .expect("w");
    noisy_tx
        .write_all(
            &(0..300u32)
                .map(|i| (i * 97 % 251) as u8)
                .collect::<Vec<_>>(),
        )
        .expect("w");
    run(&mut ap, &mut br, 3_005_000, 4_000_000);
    assert!(
        br.attitude_at(4_000_000).is_ok(),
        "attitude resumes after garbage"
    );
    // reboot: time_boot_ms restarts; streams stop until asked again
    let before = br.stats.autopilot_reboots;
    assert!(
        br.stats.firmware.version.is_some(),
        "{:?}",
        br.stats.firmware
    );
    let old = br.stats.firmware.version;
    // flashed with other firmware while the companion ran (BlueOS updates it so): its version
    // is asked again and the covariance prepared for the new one
    ap.ingest.params.firmware = vouch_sim::ekf_ingest::SimFirmware::ArduPilot48;
    ap.reboot(4_000_000);
    run(&mut ap, &mut br, 4_005_000, 8_000_000);
    assert_ne!(br.stats.firmware.version, old, "{:?}", br.stats.firmware);
    assert!(
        ap.interval_us(30).is_some(),
        "the bridge asked for the streams again"
    );
    // the clock offset (companion − autopilot boot) follows the reboot: 4 s, from our TIMESYNC
    // round trips (one 5 ms simulation step each way at most)
    let off = br.clock_offset_us().expect("offset");
    assert!((off - 4_000_000).abs() <= 5_000, "offset {off} µs");
    assert!(br.stats.timesync > 0);
    let a = br.attitude_at(8_000_000).expect("attitude after reboot");
    assert!((a.yaw_rad - 1.2).abs() < 1e-6);
    assert_eq!(
        br.stats.autopilot_reboots,
        before + 1,
        "reboot detected from time_boot_ms"
    );
}

#[test]
fn udp_loopback_link() {
    let any: std::net::SocketAddr = "127.0.0.1:0".parse().expect("addr");
    let ap_link = UdpLink::new(any, any).expect("bind");
    let br_link = UdpLink::new(any, ap_link.local_addr().expect("addr")).expect("bind");
    ap_link
        .connect(br_link.local_addr().expect("addr"))
        .expect("connect");
    let (imu, alt) = noiseless();
    let mut ap = SimAutopilot::new(ap_link.try_clone().expect("clone"), ap_link, 1, imu, alt);
    let mut br = Bridge::new(br_link.try_clone().expect("clone"), br_link);
    // lock-step over real sockets: each step waits (bounded) until the datagrams have arrived,
    // so nothing depends on scheduling luck
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let mut t = 0u64;
    while br.stats.attitude < 20 && std::time::Instant::now() < deadline {
        ap.step(t, &truth(t));
        br.receive(t);
        br.poll_out(t);
        ap.receive(t);
        std::thread::sleep(std::time::Duration::from_micros(200));
        t += 5_000;
    }
    assert_eq!(br.target(), Some((1, 1)), "heartbeat over UDP loopback");
    assert!(
        br.stats.attitude >= 20,
        "ATTITUDE stream over UDP: {} messages",
        br.stats.attitude
    );
    let a = br.attitude_at(t).expect("attitude");
    assert!((a.roll_rad - 0.05).abs() < 1e-6);
}
