//! `vouch replay`: reads a telemetry log (tlog: 8-byte big-endian µs time stamp + one MAVLink frame
//! per record), counts what it holds and what was corrupt, and feeds the messages through vouch's
//! bridge as if they had arrived live.

use super::CliError;
use crate::bridge::Bridge;
use clap::Args;
use mavlink::Message;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;
use vouch_hal::mavio::{read_tlog, ByteQueue, MavEncoder};

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The tlog file.
    #[arg(long)]
    pub tlog: PathBuf,
    /// Do not pace the replay at the log's own rate (the summary is the same either way).
    #[arg(long)]
    pub as_fast_as_possible: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// # Errors
/// Missing or unreadable file.
pub fn run(a: &ReplayArgs) -> Result<(), CliError> {
    let bytes = std::fs::read(&a.tlog)
        .map_err(|e| CliError::failed(format!("tlog {}: {e}", a.tlog.display())))?;
    let (recs, st) = read_tlog(&bytes);
    let mut counts: BTreeMap<&'static str, u64> = BTreeMap::new();
    for r in &recs {
        *counts.entry(r.message.message_name()).or_default() += 1;
    }
    // feed everything through the bridge on the log's own clock
    let (rx, tx) = (ByteQueue::default(), ByteQueue::default());
    let mut feed = rx.clone();
    let mut bridge = Bridge::new(rx, tx);
    let t0 = recs.first().map_or(0, |r| r.t_us);
    let started = std::time::Instant::now();
    let mut attitude_ok = 0u64;
    for r in &recs {
        let t = r.t_us.saturating_sub(t0);
        if !a.as_fast_as_possible {
            let due = std::time::Duration::from_micros(t);
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        let mut enc = MavEncoder::new(r.header.system_id as u8, r.header.component_id);
        let _ = enc.encode(&r.message, &mut feed);
        bridge.receive(t);
        if bridge.attitude_at(t).is_ok() {
            attitude_ok += 1;
        }
    }
    let duration_s = recs
        .last()
        .map_or(0.0, |r| (r.t_us.saturating_sub(t0)) as f64 * 1e-6);
    let j = json!({
        "tlog": a.tlog.display().to_string(),
        "bytes": bytes.len(),
        "messages": st.records,
        "bad_frames": st.bad_frames,
        "skipped_bytes": st.skipped_bytes,
        "duration_s": duration_s,
        "counts": counts,
        "bridge": bridge.stats,
        "attitude_available_fraction": if recs.is_empty() { f64::NAN } else { attitude_ok as f64 / recs.len() as f64 },
        "vo": null,
        "note": "frames (--frames DIR / --render) are not replayed yet: no VO result",
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&j).unwrap_or_default());
    } else {
        println!(
            "{}: {} messages over {duration_s:.1} s, {} bad frames, {} bytes skipped",
            a.tlog.display(),
            st.records,
            st.bad_frames,
            st.skipped_bytes
        );
        for (k, v) in &counts {
            println!("{v:>8} {k}");
        }
    }
    Ok(())
}
