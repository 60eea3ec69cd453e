//! Interop: every kind of message vouch sends is decoded by pymavlink (an independent MAVLink
//! implementation, from PyPI: `.ci/run` installs it) and its fields checked.

use mavlink::dialects::ardupilotmega::*;
use std::io::Read;
use vouch::config::PoseOutput;
use vouch::core::{Attitude, Cov2};
use vouch::mavlink::Bridge;
use vouch::tracker::pose::pose_cov21;
use vouch_hal::mavio::{pipe, MavEncoder};

#[test]
fn pymavlink_decodes_everything_vouch_sends() {
    let (mut ap, br) = pipe();
    let mut bridge = Bridge::new(br.rx, br.tx);
    // the autopilot: a heartbeat (so vouch knows its target) and a TIMESYNC request
    let mut enc = MavEncoder::new(1, 1);
    enc.encode(
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }),
        &mut ap.tx,
    )
    .unwrap();
    enc.encode(
        &MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: 777_000,
            ..Default::default()
        }),
        &mut ap.tx,
    )
    .unwrap();
    let now = 5_000_000;
    bridge.receive(now);
    bridge.poll_out(now); // heartbeat, TIMESYNC request, 3 × SET_MESSAGE_INTERVAL
    let mut h = Cov2::from_sigmas(0.5, 0.7);
    h.add_outer(&nalgebra::Vector2::new(0.2, -0.1), 1.0);
    let c21 = pose_cov21(&h, 0.0009, [1e-5, 2e-5, 3e-5]);
    let att = Attitude::from_deg(2.0, -3.0, 45.0);
    let pose = |t_us: u64, pos: [f64; 3], reset_counter: u32, quality: u32| {
        vouch_hal::payload::PoseSample {
            capture_time_us: t_us,
            published_us: t_us,
            position_ned_m: pos,
            attitude_rad: [att.roll_rad, att.pitch_rad, att.yaw_rad],
            pose_covariance: c21,
            reset_counter,
            quality,
            _pad: 0,
        }
    };
    bridge.send_pose(&pose(4_900_000, [12.5, -3.25, -50.0], 3, 87));
    bridge.output = PoseOutput::VisionPositionEstimate;
    bridge.send_pose(&pose(4_950_000, [12.75, -3.0, -50.0], 4, 90));

    let mut bytes = Vec::new();
    ap.rx.read_to_end(&mut bytes).ok();
    assert!(!bytes.is_empty());
    let dir = std::env::temp_dir().join(format!("vouch-pymavlink-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let f = dir.join("out.bin");
    std::fs::write(&f, &bytes).unwrap();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/peers/pymavlink_decode.py"
    );
    let out = std::process::Command::new("python3")
        .arg(script)
        .arg(&f)
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "pymavlink failed (install it: pip install 'pymavlink<3'): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let msgs: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let of = |t: &str| {
        msgs.iter()
            .filter(|m| m["mavpackettype"] == t)
            .collect::<Vec<_>>()
    };
    for m in &msgs {
        assert_eq!(m["_comp"], 197, "{m}");
        assert_eq!(m["_sys"], 1, "{m}");
        assert_eq!(m["_v2"], true, "{m}");
    }
    let hb = of("HEARTBEAT");
    assert_eq!(hb.len(), 1);
    assert_eq!(hb[0]["type"], 18);
    assert_eq!(hb[0]["autopilot"], 8);
    let cmds = of("COMMAND_LONG");
    let mut ids: Vec<i64> = cmds
        .iter()
        .map(|c| {
            assert_eq!(c["command"], 511);
            assert_eq!(c["target_system"], 1);
            c["param1"].as_f64().unwrap() as i64
        })
        .collect();
    ids.sort();
    assert_eq!(ids, vec![30, 33, 132]);
    let ts = of("TIMESYNC");
    assert!(
        ts.iter()
            .any(|t| t["ts1"] == 777_000 && t["tc1"] == 5_000_000_000i64),
        "answer: {ts:?}"
    );
    assert!(ts.iter().any(|t| t["tc1"] == 0), "our request: {ts:?}");
    let od = of("ODOMETRY");
    assert_eq!(od.len(), 1);
    let o = od[0];
    assert_eq!(o["time_usec"], 4_900_000);
    assert_eq!(o["frame_id"], 20);
    assert_eq!(o["child_frame_id"], 12);
    assert_eq!(o["reset_counter"], 3);
    assert_eq!(o["quality"], 87);
    assert_eq!(o["estimator_type"], 3);
    assert!((o["x"].as_f64().unwrap() - 12.5).abs() < 1e-6);
    assert!((o["y"].as_f64().unwrap() + 3.25).abs() < 1e-6);
    let pc: Vec<f64> = o["pose_covariance"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(pc.len(), 21);
    for (a, b) in pc.iter().zip(c21.iter()) {
        assert!(
            (a - f64::from(*b)).abs() <= 1e-6 * a.abs().max(1e-9),
            "{pc:?}"
        );
    }
    // unknown velocity: NaN (null here), as ArduPilot expects
    assert!(o["vx"].is_null(), "{o}");
    let q: Vec<f64> = o["q"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let qn: f64 = q.iter().map(|v| v * v).sum();
    assert!((qn - 1.0).abs() < 1e-5);
    let vpe = of("VISION_POSITION_ESTIMATE");
    assert_eq!(vpe.len(), 1);
    assert_eq!(vpe[0]["usec"], 4_950_000);
    assert_eq!(vpe[0]["reset_counter"], 4);
    assert!((vpe[0]["yaw"].as_f64().unwrap() - 45f64.to_radians()).abs() < 1e-5);
    assert!((vpe[0]["covariance"][0].as_f64().unwrap() - f64::from(c21[0])).abs() < 1e-6);
}
