//! The flight log: a simulated flight recorded to MCAP is read by the `mcap` Python package
//! (Foxglove's reader, independent of vouch's writer: `scripts/test` installs it in its venv),
//! and `vouch replay --mcap` re-runs the estimator on it and reproduces the poses.

mod common;

use common::python;
use std::path::{Path, PathBuf};
use std::process::Command;

fn vouch() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vouch"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vouch-flightlog-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

fn record_sim(dir: &Path, extra: &[&str]) -> PathBuf {
    let log = dir.join("flight.mcap");
    let out = vouch()
        .args(["sim", "--json", "--out"])
        .arg(dir)
        .arg("--record")
        .arg(&log)
        .args(extra)
        .output()
        .expect("vouch sim");
    assert!(
        out.status.success(),
        "vouch sim --record failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    log
}

fn replay(log: &Path, check: bool) -> (std::process::Output, Option<serde_json::Value>) {
    let mut c = vouch();
    c.args(["replay", "--json", "--mcap"]).arg(log);
    if check {
        c.arg("--check");
    }
    let out = c.output().expect("vouch replay");
    let j = serde_json::from_slice(&out.stdout).ok();
    (out, j)
}

#[test]
fn a_recorded_flight_opens_in_the_mcap_reader_and_replays_to_the_same_poses() {
    let dir = tmp("sim");
    let log = record_sim(&dir, &[]);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/mcap_read.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(&log)
        .output()
        .expect("python");
    assert!(
        out.status.success(),
        "the mcap reader failed (scripts/test installs `mcap` in its venv): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("reader JSON");
    assert_eq!(j["errors"], serde_json::json!([]), "{}", j["errors"]);
    let topic = |t: &str| j["topics"][t].clone();
    let pose = topic("/vouch/pose");
    assert_eq!(pose["schema"], "foxglove.PoseInFrame");
    assert_eq!(pose["schema_encoding"], "jsonschema");
    assert_eq!(pose["schema_has_covariance"], true);
    let poses = pose["count"].as_u64().expect("count");
    assert!(poses >= 50, "{poses} poses recorded");
    assert_eq!(pose["decoded"], pose["count"], "every pose decodes");
    for t in [
        "/vouch/attitude",
        "/vouch/health",
        "/vouch/step",
        "/vouch/camera",
        "/vouch/mavlink/out",
    ] {
        assert!(
            topic(t)["count"].as_u64().unwrap_or(0) > 0,
            "{t} empty: {}",
            topic(t)
        );
        assert_eq!(topic(t)["decoded"], topic(t)["count"], "{t}");
    }
    assert_eq!(topic("/vouch/camera")["schema"], "foxglove.CompressedImage");
    // the recorded track is the one vouch sim reports
    let sum: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary"))
            .expect("summary JSON");
    assert_eq!(
        sum["mavlink"]["odometry_sent"].as_u64(),
        Some(poses),
        "one recorded pose per ODOMETRY sent"
    );
    let mav = j["topics"]["/vouch/mavlink/out"]["count"]
        .as_u64()
        .unwrap_or(0);
    assert!(
        mav >= poses,
        "{mav} MAVLink frames recorded for {poses} poses"
    );

    // the estimator re-run on the recording gives the same poses
    let (out, r) = replay(&log, true);
    let r = r.expect("replay JSON");
    assert!(
        out.status.success(),
        "replay --check: {r} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(r["same_poses"], true);
    assert_eq!(r["poses_recorded"].as_u64(), Some(poses));
    assert_eq!(r["poses_matched"].as_u64(), Some(poses));
    assert!(
        r["max_position_difference_m"].as_f64().expect("diff") < 1e-6,
        "{r}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_decimated_recording_is_replayed_and_said_to_differ() {
    let dir = tmp("decimated");
    let log = record_sim(
        &dir,
        &["--record-image-every", "2", "--record-format", "jpeg"],
    );
    let (out, r) = replay(&log, true);
    let r = r.expect("replay JSON");
    assert!(!out.status.success(), "--check must fail: {r}");
    assert!(r["frames_without_image"].as_u64().unwrap_or(0) > 30, "{r}");
    assert_eq!(r["same_poses"], false);
    // without --check the replay itself succeeds
    let (out, _) = replay(&log, false);
    assert!(out.status.success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_corrupt_or_foreign_file_is_a_clear_error() {
    let dir = tmp("corrupt");
    let log = record_sim(&dir, &[]);
    let bytes = std::fs::read(&log).expect("log");
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    // a log cut short (power lost in flight) replays up to the cut, and says so
    let (out, r) = replay(&cut, false);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let r = r.expect("replay JSON");
    assert!(r["truncated"].is_string(), "{r}");
    assert!(err.contains("ends early"), "{err}");
    let n = r["frames"].as_u64().unwrap_or(0);
    assert!(n > 0 && n < 72, "{n} frames before the cut");
    // every pose before the cut is reproduced (the last one's frame may be past the cut)
    let (matched, recorded) = (r["poses_matched"].as_u64(), r["poses_recorded"].as_u64());
    assert!(
        matched
            .zip(recorded)
            .is_some_and(|(m, n)| m > 0 && m + 1 >= n),
        "{r}"
    );
    let foreign = dir.join("foreign.mcap");
    std::fs::write(&foreign, b"not a flight log at all").expect("write");
    let (out, _) = replay(&foreign, false);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("not an MCAP file"), "{err}");
    let (out, _) = replay(&dir.join("missing.mcap"), false);
    assert_eq!(out.status.code(), Some(1));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A camera reopened in flight numbers its frames from 0 again: each recorded pose is its own
/// frame's (not the last frame with its number), and a replay whose poses differ from the
/// recording's is said to differ, however many of them also match.
#[test]
fn frames_numbered_again_are_compared_each_with_its_own_pose() {
    let dir = tmp("twice");
    let log = record_sim(&dir, &[]);
    let twice = dir.join("twice.mcap");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/mcap_twice.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(&log)
        .arg(&twice)
        .output()
        .expect("python");
    assert!(
        out.status.success(),
        "mcap_twice.py (scripts/test installs `mcap` in its venv): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (_, once) = replay(&log, true);
    let once = once.expect("replay JSON");
    assert_eq!(once["same_poses"], true, "{once}");
    // the second copy continues from the first's estimate 100 s later: its poses are not the
    // ones recorded (which were the first run's)
    let (out, r) = replay(&twice, true);
    let r = r.expect("replay JSON");
    assert!(!out.status.success(), "--check must fail: {r}");
    assert_eq!(r["same_poses"], false, "{r}");
    let twice_recorded = once["poses_recorded"].as_u64().map(|n| 2 * n);
    assert_eq!(r["poses_recorded"].as_u64(), twice_recorded, "{r}");
    assert!(r["poses_differing"].as_u64().unwrap_or(0) > 0, "{r}");
    // the first copy still matches pose for pose
    assert!(
        r["poses_matched"].as_u64() >= once["poses_matched"].as_u64(),
        "{r}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
