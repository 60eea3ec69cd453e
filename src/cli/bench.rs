//! `vouch bench transport`: frame transport camera → estimator through iceoryx2 (loaned shared
//! memory, event wake-up — the runtime's path) beside a copying baseline (a Unix socket), in
//! the same run, at several frame sizes.

use super::CliError;
use crate::eval::metrics::{percentile, sorted_finite};
use crate::runtime::ipc::{err, IpcError, IpcSettings};
use clap::{Args, Subcommand};
use iceoryx2::prelude::*;
use serde::Serialize;
use std::io::{Read, Write};
use std::time::Duration;
use vouch_hal::clock::monotonic_ns as now_ns;

#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

#[derive(Subcommand, Debug, Clone)]
pub enum BenchWhat {
    /// Frame transport latency: iceoryx2 zero-copy vs a Unix-socket copy.
    Transport(TransportArgs),
    /// The front end on a folder of frames, one OpenCV thread, per-stage times.
    Frontend(super::bench_frontend::FrontendBenchArgs),
    /// The forward tracker (eq 2.17, KLT, floor step, covariance) on a folder of frames, one
    /// OpenCV thread, per-stage times.
    Forward(super::bench_forward::ForwardBenchArgs),
}

#[derive(Args, Debug, Clone)]
pub struct TransportArgs {
    /// Frame sizes, WxH, comma-separated (8-bit gray).
    #[arg(long, default_value = "640x480,1920x1080,3840x2160")]
    pub sizes: String,
    /// Frames per size and transport.
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    /// Interval between frames, ms (frames are not sent back to back: no queueing).
    #[arg(long, default_value_t = 5.0)]
    pub interval_ms: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("vouch::BenchHeader")]
#[repr(C)]
struct BenchHeader {
    sent_ns: u64,
}

#[derive(Debug, Serialize)]
pub struct TransportRow {
    pub width_px: u32,
    pub height_px: u32,
    pub bytes: usize,
    pub iceoryx2_us_p50: f64,
    pub iceoryx2_us_p99: f64,
    pub socket_us_p50: f64,
    pub socket_us_p99: f64,
}

/// The largest frame side benchmarked, px.
const MAX_SIDE_PX: u32 = 8192;

/// Why a transport benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("socket: {0}")]
    Io(#[from] std::io::Error),
    #[error("the {0} thread panicked")]
    Thread(&'static str),
}

fn sorted_us(v: Vec<f64>) -> Vec<f64> {
    sorted_finite(v)
}

fn iceoryx2_latencies(n: usize, frames: usize, interval: Duration) -> Result<Vec<f64>, BenchError> {
    let prefix = format!("vbench{}_", std::process::id());
    let ipc = IpcSettings::load(None, Some(&prefix))?;
    let name = format!("vouch/bench/{n}");
    let name_ev = format!("vouch/bench/{n}/event");
    let node = ipc.node("vouch-bench-pub")?;
    let svc = node
        .service_builder(&ServiceName::new(&name).map_err(|x| err("name", x))?)
        .publish_subscribe::<[u8]>()
        .user_header::<BenchHeader>()
        .subscriber_max_buffer_size(2)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|x| err("service", x))?;
    let publisher = svc
        .publisher_builder()
        .initial_max_slice_len(n)
        .max_loaned_samples(2)
        .create()
        .map_err(|x| err("publisher", x))?;
    let notifier = node
        .service_builder(&ServiceName::new(&name_ev).map_err(|x| err("name", x))?)
        .event()
        .open_or_create()
        .map_err(|x| err("event", x))?
        .notifier_builder()
        .create()
        .map_err(|x| err("notifier", x))?;
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<()>();
    let ipc2 = ipc.clone();
    let (name2, name_ev2) = (name.clone(), name_ev.clone());
    let rx = std::thread::spawn(move || -> Result<Vec<f64>, BenchError> {
        let node = ipc2.node("vouch-bench-sub")?;
        let sub = node
            .service_builder(&ServiceName::new(&name2).map_err(|x| err("subscriber side", x))?)
            .publish_subscribe::<[u8]>()
            .user_header::<BenchHeader>()
            .subscriber_max_buffer_size(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|x| err("subscriber side", x))?
            .subscriber_builder()
            .create()
            .map_err(|x| err("subscriber side", x))?;
        let listener = node
            .service_builder(&ServiceName::new(&name_ev2).map_err(|x| err("subscriber side", x))?)
            .event()
            .open_or_create()
            .map_err(|x| err("subscriber side", x))?
            .listener_builder()
            .create()
            .map_err(|x| err("subscriber side", x))?;
        // the publisher only waits for this (with a timeout)
        let _ = ready_tx.send(());
        let mut out = Vec::with_capacity(frames);
        let mut checksum = 0u64;
        while out.len() < frames {
            listener
                .timed_wait(|_| {}, Duration::from_secs(2))
                .map_err(|x| err("listener", x))?;
            while let Ok(Some(s)) = sub.receive() {
                let t = now_ns();
                // touch the frame as a detector would start to (first and last row)
                let px = s.payload();
                checksum = checksum.wrapping_add(u64::from(px[0]) + u64::from(px[px.len() - 1]));
                out.push((t.saturating_sub(s.user_header().sent_ns)) as f64 / 1000.0);
            }
        }
        std::hint::black_box(checksum);
        Ok(out)
    });
    // a subscriber that is not ready after 5 s shows as missing frames, not as a hang
    let _ = ready_rx.recv_timeout(Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(50));
    for i in 0..frames {
        let mut s = publisher.loan_slice_uninit(n).map_err(|x| err("loan", x))?;
        // the camera writes the frame into the loaned memory (not timed: capture cost)
        for (k, b) in s.payload_mut().iter_mut().enumerate() {
            b.write((k + i) as u8);
        }
        // SAFETY: every byte was written just above.
        let mut s = unsafe { s.assume_init() };
        s.user_header_mut().sent_ns = now_ns();
        s.send().map_err(|x| err("send", x))?;
        notifier.notify().map_err(|x| err("notify", x))?;
        std::thread::sleep(interval);
    }
    rx.join().map_err(|_| BenchError::Thread("subscriber"))?
}

fn socket_latencies(n: usize, frames: usize, interval: Duration) -> Result<Vec<f64>, BenchError> {
    let (mut a, mut b) = std::os::unix::net::UnixStream::pair()?;
    let rx = std::thread::spawn(move || -> Result<Vec<f64>, BenchError> {
        let mut buf = vec![0u8; n + 8];
        let mut out = Vec::with_capacity(frames);
        for _ in 0..frames {
            b.read_exact(&mut buf)?;
            let t = now_ns();
            let mut h = [0u8; 8];
            h.copy_from_slice(&buf[..8]);
            out.push(t.saturating_sub(u64::from_le_bytes(h)) as f64 / 1000.0);
        }
        Ok(out)
    });
    let mut frame = vec![0u8; n + 8];
    for i in 0..frames {
        for (k, b) in frame[8..].iter_mut().enumerate() {
            *b = (k + i) as u8;
        }
        frame[..8].copy_from_slice(&now_ns().to_le_bytes());
        a.write_all(&frame)?;
        std::thread::sleep(interval);
    }
    rx.join().map_err(|_| BenchError::Thread("socket reader"))?
}

/// # Errors
/// Bad sizes, iceoryx2 or socket failures.
pub fn run(a: &BenchArgs) -> Result<(), CliError> {
    let t = match &a.what {
        BenchWhat::Transport(t) => t,
        BenchWhat::Frontend(f) => return super::bench_frontend::run(f),
        BenchWhat::Forward(f) => return super::bench_forward::run(f),
    };
    let interval = Duration::try_from_secs_f64(t.interval_ms / 1000.0)
        .ok()
        .filter(|_| t.interval_ms <= 10_000.0)
        .ok_or_else(|| {
            CliError::usage(format!(
                "--interval-ms must be between 0 and 10000 ms, got {}",
                t.interval_ms
            ))
        })?;
    if !(1..=100_000).contains(&t.frames) {
        return Err(CliError::usage(format!(
            "--frames must be between 1 and 100000, got {}",
            t.frames
        )));
    }
    let mut rows = Vec::new();
    for s in t.sizes.split(',') {
        let (w, h) = s
            .trim()
            .split_once('x')
            .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
            .filter(|(w, h)| *w > 0 && *h > 0)
            .ok_or_else(|| CliError::usage(format!("--sizes: '{s}' is not WxH")))?;
        if w > MAX_SIDE_PX || h > MAX_SIDE_PX {
            return Err(CliError::usage(format!(
                "--sizes: {w}×{h} is beyond {MAX_SIDE_PX} px a side (8K is 7680×4320)"
            )));
        }
        let n = (w as usize) * (h as usize);
        eprintln!(
            "transport {w}×{h} ({:.1} MB): {} frames each…",
            n as f64 / 1e6,
            t.frames
        );
        let ice = sorted_us(
            iceoryx2_latencies(n, t.frames, interval)
                .map_err(|e| CliError::failed(e.to_string()))?,
        );
        let sock = sorted_us(
            socket_latencies(n, t.frames, interval).map_err(|e| CliError::failed(e.to_string()))?,
        );
        rows.push(TransportRow {
            width_px: w,
            height_px: h,
            bytes: n,
            iceoryx2_us_p50: percentile(&ice, 0.5),
            iceoryx2_us_p99: percentile(&ice, 0.99),
            socket_us_p50: percentile(&sock, 0.5),
            socket_us_p99: percentile(&sock, 0.99),
        });
    }
    if t.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&rows).map_err(|e| CliError::failed(e.to_string()))?
        );
    } else {
        println!("frame        bytes      iceoryx2 p50 / p99 µs    Unix socket p50 / p99 µs");
        for r in &rows {
            println!(
                "{:>4}×{:<5} {:>10}   {:>9.1} / {:<9.1}     {:>9.1} / {:<9.1}",
                r.width_px,
                r.height_px,
                r.bytes,
                r.iceoryx2_us_p50,
                r.iceoryx2_us_p99,
                r.socket_us_p50,
                r.socket_us_p99
            );
        }
    }
    Ok(())
}
