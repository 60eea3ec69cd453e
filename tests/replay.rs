//! `vouch replay` over the real ArduSub tlog, and over damaged copies of it: counted, skipped,
//! resynchronised, never a panic.

mod common;

use std::process::Command;

fn replay(path: &std::path::Path) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["replay", "--as-fast-as-possible", "--json", "--tlog"])
        .arg(path)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("json")
}

#[test]
fn real_ardusub_tlog_and_damaged_copies() {
    let tlog = common::shared_data("tlogs/ardusub_small.tlog");
    let j = replay(&tlog);
    let msgs = j["messages"].as_u64().expect("messages");
    let dur = j["duration_s"].as_f64().expect("duration");
    assert!((262.0..265.0).contains(&dur), "duration {dur}");
    assert!(msgs > 35_000, "{msgs} messages");
    assert!(j["bad_frames"].as_u64().expect("bad") < msgs / 100, "{j}");
    // ATTITUDE at ~20 Hz (data README), and the other streams the README lists
    let att = j["counts"]["ATTITUDE"].as_f64().expect("attitude");
    assert!(
        (att / dur - 20.0).abs() < 1.0,
        "ATTITUDE at {} Hz",
        att / dur
    );
    for k in [
        "RAW_IMU",
        "GLOBAL_POSITION_INT",
        "LOCAL_POSITION_NED",
        "SYSTEM_TIME",
        "TIMESYNC",
        "HEARTBEAT",
    ] {
        assert!(j["counts"][k].as_u64().unwrap_or(0) > 0, "{k} missing");
    }
    assert_eq!(
        j["bridge"]["attitude"].as_u64(),
        Some(att as u64),
        "every ATTITUDE reached the bridge"
    );
    // damaged copies: truncated mid-record, and 200 bytes overwritten in the middle
    let bytes = std::fs::read(&tlog).expect("read");
    let dir = std::env::temp_dir();
    let cut = dir.join(format!("vouch-cut-{}.tlog", std::process::id()));
    std::fs::write(&cut, &bytes[..bytes.len() / 2 + 7]).expect("write");
    let jc = replay(&cut);
    assert!(
        jc["messages"].as_u64().expect("m") < msgs
            && jc["messages"].as_u64().expect("m") > msgs / 3
    );
    let mut bad = bytes.clone();
    let mid = bad.len() / 2;
    for (i, b) in bad[mid..mid + 200].iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(37);
    }
    let corrupt = dir.join(format!("vouch-corrupt-{}.tlog", std::process::id()));
    std::fs::write(&corrupt, &bad).expect("write");
    let jb = replay(&corrupt);
    let lost = msgs - jb["messages"].as_u64().expect("m");
    assert!(
        lost > 0 && lost < 50,
        "lost {lost} messages to 200 corrupt bytes"
    );
    assert!(jb["skipped_bytes"].as_u64().expect("s") > j["skipped_bytes"].as_u64().expect("s"));
    // a missing file is a clear error
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["replay", "--tlog", "/nonexistent.tlog"])
        .output()
        .expect("run");
    assert!(
        !o.status.success() && String::from_utf8_lossy(&o.stderr).contains("/nonexistent.tlog")
    );
    let _ = (std::fs::remove_file(&cut), std::fs::remove_file(&corrupt));
}

/// Frames rendered along the real log's track and attitude (LOCAL_POSITION_NED, ATTITUDE via
/// the bridge), VO on them, the estimate against the log's own track.
#[test]
fn real_tlog_replayed_with_rendered_frames_and_vo() {
    let log = common::shared_data("tlogs/ardusub_small.tlog");
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args([
            "replay",
            "--as-fast-as-possible",
            "--render",
            "--fps",
            "2",
            "--json",
            "--tlog",
        ])
        .arg(&log)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(j["bad_frames"], 4);
    let vo = &j["vo"];
    // 263 s at 2 fps
    assert!(vo["frames"].as_u64().unwrap() > 500, "{vo}");
    assert!(vo["poses"].as_u64().unwrap() > 480, "{vo}");
    // the log's track is a 1.6 m × 0.6 m jitter; measured RMSE 2.3 cm at 5 fps
    assert!(vo["rmse_m"].as_f64().unwrap() < 0.1, "{vo}");
    assert!(vo["coverage_k2"].as_f64().unwrap() > 0.9, "{vo}");
}
