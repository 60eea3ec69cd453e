//! Interop: every kind of message vouch sends is decoded by pymavlink (an independent MAVLink
//! implementation, from PyPI: scripts/test-peers installs it in its venv) and its fields checked.

mod common;

use mavlink::dialects::ardupilotmega::*;
use std::io::Read;
use vouch::config::PoseOutput;
use vouch::core::{Attitude, Cov2};
use vouch::mavlink::bridge::{BridgeConfig, Origin};
use vouch::mavlink::firmware::{ekf_covariance, IngestRule};
use vouch::mavlink::Bridge;
use vouch::tracker::pose::pose_cov21;
use vouch_hal::mavio::{pipe, MavEncoder};

#[test]
fn pymavlink_decodes_everything_vouch_sends() {
    let (mut ap, br) = pipe();
    let origin = Origin {
        lat_deg: 47.397742,
        lon_deg: 8.545594,
        alt_m: 488.0,
    };
    let cfg = BridgeConfig {
        origin: Some(origin),
        ..BridgeConfig::default()
    };
    let mut bridge = Bridge::with_config(br.rx, br.tx, cfg);
    // the autopilot: a heartbeat (so vouch knows its target) and a TIMESYNC request
    let mut enc = MavEncoder::new(1, 1);
    let heartbeat = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    });
    enc.encode(&heartbeat, &mut ap.tx).unwrap();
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
    // heartbeat, TIMESYNC request, 3 × SET_MESSAGE_INTERVAL, REQUEST_MESSAGE for
    // AUTOPILOT_VERSION and GPS_GLOBAL_ORIGIN, the first STATUSTEXT
    bridge.poll_out(now);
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
            inliers: quality,
        }
    };
    bridge.send_pose(4_900_000, &pose(4_900_000, [12.5, -3.25, -50.0], 3, 87));
    bridge.output = PoseOutput::VisionPositionEstimate;
    bridge.send_pose(4_950_000, &pose(4_950_000, [12.75, -3.0, -50.0], 4, 90));
    // no origin came back within 3 s: SET_GPS_GLOBAL_ORIGIN + COMMAND_INT; the state is now
    // "tracking" (a STATUSTEXT) and the NAMED_VALUE_FLOATs are due (the heartbeat is not:
    // one per second)
    enc.encode(&heartbeat, &mut ap.tx).unwrap();
    bridge.receive(8_000_000);
    bridge.send_pose(8_050_000, &pose(8_050_000, [13.0, -3.0, -50.0], 4, 90));
    bridge.poll_out(8_100_000);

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
    let out = std::process::Command::new(common::python())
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
    assert_eq!(hb.len(), 2);
    assert_eq!(hb[0]["type"], 18);
    assert_eq!(hb[0]["autopilot"], 8);
    // STANDBY before the first pose, ACTIVE once tracking
    assert_eq!(hb[0]["system_status"], 3);
    assert_eq!(hb[1]["system_status"], 4);
    let cmds = of("COMMAND_LONG");
    let ids = |command: i64| {
        let mut v: Vec<i64> = cmds
            .iter()
            .filter(|c| c["command"] == command)
            .map(|c| {
                assert_eq!(c["target_system"], 1);
                c["param1"].as_f64().unwrap() as i64
            })
            .collect();
        v.sort();
        // repeated until answered (nothing answers here)
        v.dedup();
        v
    };
    assert_eq!(ids(511), vec![30, 33, 132], "SET_MESSAGE_INTERVAL");
    assert_eq!(ids(512), vec![49, 148], "REQUEST_MESSAGE");
    let st: Vec<&str> = of("STATUSTEXT")
        .iter()
        .map(|m| m["text"].as_str().unwrap())
        .collect();
    assert_eq!(
        st,
        [
            "vouch: started, waiting for a first pose",
            "vouch: tracking"
        ]
    );
    let nv = of("NAMED_VALUE_FLOAT");
    let names: Vec<&str> = nv.iter().map(|m| m["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["VO_SIG_M", "VO_INLIER"]);
    let sigma = h.major_var_m2().sqrt();
    assert!((nv[0]["value"].as_f64().unwrap() - sigma).abs() < 1e-5);
    assert_eq!(nv[1]["value"].as_f64().unwrap(), 90.0);
    let so = of("SET_GPS_GLOBAL_ORIGIN");
    assert_eq!(so.len(), 1);
    assert_eq!(so[0]["latitude"], 473_977_420);
    assert_eq!(so[0]["longitude"], 85_455_940);
    assert_eq!(so[0]["altitude"], 488_000);
    let ci = of("COMMAND_INT");
    assert_eq!(ci.len(), 1);
    assert_eq!(ci[0]["command"], 611);
    assert_eq!(ci[0]["x"], 473_977_420);
    assert!((ci[0]["z"].as_f64().unwrap() - 488.0).abs() < 1e-3);
    let ts = of("TIMESYNC");
    assert!(
        ts.iter()
            .any(|t| t["ts1"] == 777_000 && t["tc1"] == 5_000_000_000i64),
        "answer: {ts:?}"
    );
    assert!(ts.iter().any(|t| t["tc1"] == 0), "our request: {ts:?}");
    let od = of("ODOMETRY");
    assert_eq!(od.len(), 1);
    // an ArduPilot of unreported version reads the covariance as 4.1–4.7 do: sent rescaled so
    // that its ∛Σc² gives the stated σ
    let sent = ekf_covariance(&c21, IngestRule::CbrtSumSquares);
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
    let pos_err = (pc[0].powi(2) + pc[6].powi(2) + pc[11].powi(2)).cbrt();
    let stated = h.major_var_m2().sqrt();
    assert!((pos_err - stated).abs() < 1e-5, "{pos_err} vs {stated}");
    for (a, b) in pc.iter().zip(sent.iter()) {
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
    assert_eq!(vpe.len(), 2);
    assert_eq!(vpe[0]["usec"], 4_950_000);
    assert_eq!(vpe[0]["reset_counter"], 4);
    assert!((vpe[0]["yaw"].as_f64().unwrap() - 45f64.to_radians()).abs() < 1e-5);
    assert!((vpe[0]["covariance"][0].as_f64().unwrap() - f64::from(sent[0])).abs() < 1e-6);
}
