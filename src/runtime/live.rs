//! The live view (`vouch run --http ADDR`): a small web page served from the companion computer —
//! health of each role, frame and pose rates, the track with its 2σ ellipses, inliers, the last
//! frame as a thumbnail. It is one more iceoryx2 subscriber (poses, health, frames), so it works
//! beside roles in other processes too, and costs the estimator nothing.
//!
//! Routes: `/` the page (plain HTML and JavaScript, no build step), `/events` server-sent events
//! (the track as it grows, health, rates), `/thumb.jpg` the last frame, `/state.json` a snapshot,
//! `/register_service` what BlueOS lists an extension by.
//! Off by default; bind it to 127.0.0.1 unless the vehicle's network is trusted: there is no
//! authentication.

use super::ipc::{self, IpcError, IpcSettings};
use super::Stop;
use opencv::core::{Mat, Size, Vector};
use opencv::prelude::*;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use vouch_hal::payload::{role_name, PoseSample};

/// The page.
const PAGE: &str = include_str!("live.html");
/// Poses kept; beyond this the track is thinned to every other pose (clients resynchronise).
const MAX_TRACK: usize = 100_000;
/// Clients served at once (more get 503).
const MAX_CLIENTS: usize = 16;
/// Thumbnail width, px, and how often it is refreshed.
const THUMB_W: i32 = 320;
const THUMB_PERIOD: Duration = Duration::from_millis(500);

/// What the live view did.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct LiveReport {
    pub address: String,
    pub requests: u64,
    pub clients_refused: u64,
    pub poses: u64,
}

#[derive(Default)]
struct State {
    version: u64,
    /// Bumped when the track is thinned: clients start over.
    epoch: u64,
    /// [t_s, n, e, d, var_n, var_e, cov_ne, quality, reset_counter] per pose.
    track: Vec<[f64; 9]>,
    health: BTreeMap<&'static str, Value>,
    pose_times: std::collections::VecDeque<f64>,
    frame_rate_hz: f64,
    frame_size: Option<(u32, u32)>,
    thumb: Option<Vec<u8>>,
    thumb_version: u64,
    ended: bool,
    requests: u64,
    refused: u64,
}

struct Shared {
    state: Mutex<State>,
    changed: Condvar,
    clients: AtomicUsize,
    t0: Instant,
    info: Value,
}

impl Shared {
    fn update(&self, f: impl FnOnce(&mut State)) {
        if let Ok(mut s) = self.state.lock() {
            f(&mut s);
            s.version += 1;
        }
        self.changed.notify_all();
    }
}

/// Binds the live view's address (before the roles start, so a bad address is a usage error).
///
/// # Errors
/// The address cannot be bound.
pub fn bind(addr: &str) -> std::io::Result<TcpListener> {
    let l = TcpListener::bind(addr)?;
    l.set_nonblocking(true)?;
    Ok(l)
}

fn pose_row(p: &PoseSample, t0_us: u64) -> [f64; 9] {
    let c = crate::tracker::pose::cov2_of_cov21(&p.pose_covariance);
    [
        p.capture_time_us.saturating_sub(t0_us) as f64 * 1e-6,
        p.position_ned_m[0],
        p.position_ned_m[1],
        p.position_ned_m[2],
        c.var_n_m2(),
        c.var_e_m2(),
        c.cov_ne_m2(),
        f64::from(p.quality),
        f64::from(p.reset_counter),
    ]
}

/// Runs the live view on `listener` until `stop`; `info` (link, camera) is shown on the page.
///
/// # Errors
/// iceoryx2 failures.
pub fn run(
    ipc_settings: &IpcSettings,
    listener: TcpListener,
    info: Value,
    stop: &Stop,
) -> Result<LiveReport, IpcError> {
    let address = listener
        .local_addr()
        .map(|a| a.to_string())
        .unwrap_or_default();
    let node = ipc_settings.node("vouch-live")?;
    let pose_sub = ipc::pose(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("pose subscriber", e))?;
    let health_sub = ipc::health(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("health subscriber", e))?;
    let frame_sub = ipc::frames(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("frame subscriber", e))?;
    let shared = Arc::new(Shared {
        state: Mutex::new(State::default()),
        changed: Condvar::new(),
        clients: AtomicUsize::new(0),
        t0: Instant::now(),
        info,
    });
    let server = {
        let shared = shared.clone();
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("vouch-live-http".into())
            .spawn(move || serve(&listener, &shared, &stop))
            .map_err(|e| ipc::err("live view thread", e))?
    };
    let mut t0_us: Option<u64> = None;
    let mut next_thumb = Instant::now();
    let mut rate_ref: Option<(Instant, u64)> = None;
    let mut poses = 0u64;
    while !stop.is_set() {
        let mut rows = Vec::new();
        while let Ok(Some(p)) = pose_sub.receive() {
            let p = *p.payload();
            let t0 = *t0_us.get_or_insert(p.capture_time_us);
            rows.push(pose_row(&p, t0));
        }
        let mut hs = Vec::new();
        while let Ok(Some(h)) = health_sub.receive() {
            let h = *h.payload();
            hs.push((role_name(h.role), crate::flightlog::health_json(&h)));
        }
        let mut newest = None;
        while let Ok(Some(f)) = frame_sub.receive() {
            newest = Some(f);
        }
        let mut thumb = None;
        let mut rate = None;
        if let Some(f) = newest {
            let hd = *f.user_header();
            let now = Instant::now();
            match rate_ref {
                Some((t, s)) if now - t >= Duration::from_secs(2) => {
                    rate = Some(hd.seq.saturating_sub(s) as f64 / (now - t).as_secs_f64());
                    rate_ref = Some((now, hd.seq));
                }
                None => rate_ref = Some((now, hd.seq)),
                _ => {}
            }
            if now >= next_thumb {
                next_thumb = now + THUMB_PERIOD;
                thumb = thumbnail(f.payload(), hd.width_px, hd.height_px)
                    .map(|j| (j, (hd.width_px, hd.height_px)));
            }
        }
        if !rows.is_empty() || !hs.is_empty() || thumb.is_some() || rate.is_some() {
            poses += rows.len() as u64;
            let now_s = shared.t0.elapsed().as_secs_f64();
            shared.update(|s| {
                for r in rows {
                    s.track.push(r);
                    s.pose_times.push_back(now_s);
                }
                while s.pose_times.front().is_some_and(|t| now_s - t > 5.0) {
                    s.pose_times.pop_front();
                }
                if s.track.len() > MAX_TRACK {
                    let thinned: Vec<_> = s.track.iter().step_by(2).copied().collect();
                    s.track = thinned;
                    s.epoch += 1;
                }
                for (role, h) in hs {
                    s.health.insert(role, h);
                }
                if let Some(r) = rate {
                    s.frame_rate_hz = r;
                }
                if let Some((j, size)) = thumb {
                    s.thumb = Some(j);
                    s.thumb_version += 1;
                    s.frame_size = Some(size);
                }
            });
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // tell the pages, give them a moment to hear it
    shared.update(|s| s.ended = true);
    std::thread::sleep(Duration::from_millis(300));
    let _ = server.join();
    let (requests, clients_refused) = shared
        .state
        .lock()
        .map(|s| (s.requests, s.refused))
        .unwrap_or_default();
    Ok(LiveReport {
        address,
        requests,
        clients_refused,
        poses,
    })
}

/// The gray frame scaled to [`THUMB_W`] wide, as JPEG.
fn thumbnail(px: &[u8], w: u32, h: u32) -> Option<Vec<u8>> {
    if w == 0 || h == 0 || px.len() != (w as usize) * (h as usize) {
        return None;
    }
    let img = Mat::new_rows_cols_with_data(h as i32, w as i32, px).ok()?;
    let tw = THUMB_W.min(w as i32);
    let th = ((h as f64) * f64::from(tw) / f64::from(w)).round().max(1.0) as i32;
    let mut small = Mat::default();
    opencv::imgproc::resize(
        &img,
        &mut small,
        Size::new(tw, th),
        0.0,
        0.0,
        opencv::imgproc::INTER_AREA,
    )
    .ok()?;
    let mut buf = Vector::<u8>::new();
    let params = Vector::<i32>::from_slice(&[opencv::imgcodecs::IMWRITE_JPEG_QUALITY, 80]);
    opencv::imgcodecs::imencode(".jpg", &small, &mut buf, &params)
        .ok()
        .filter(|ok| *ok)
        .map(|_| buf.to_vec())
}

fn serve(listener: &TcpListener, shared: &Arc<Shared>, stop: &Stop) {
    let mut ended_at: Option<Instant> = None;
    loop {
        let ended = shared.state.lock().map(|s| s.ended).unwrap_or(true);
        if ended {
            let t = *ended_at.get_or_insert_with(Instant::now);
            if t.elapsed() > Duration::from_millis(250) {
                return;
            }
        }
        match listener.accept() {
            Ok((sock, peer)) => {
                if shared.clients.load(Ordering::SeqCst) >= MAX_CLIENTS {
                    shared.update(|s| s.refused += 1);
                    let _ = respond(&sock, "503 Service Unavailable", "text/plain", b"busy");
                    continue;
                }
                shared.clients.fetch_add(1, Ordering::SeqCst);
                let sh = shared.clone();
                let st = stop.clone();
                let spawned = std::thread::Builder::new()
                    .name("vouch-live-client".into())
                    .spawn(move || {
                        handle(sock, peer, &sh, &st);
                        sh.clients.fetch_sub(1, Ordering::SeqCst);
                    });
                if spawned.is_err() {
                    shared.clients.fetch_sub(1, Ordering::SeqCst);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!("live view: accept: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
}

fn respond(mut sock: &TcpStream, status: &str, ctype: &str, body: &[u8]) -> std::io::Result<()> {
    write!(
        sock,
        "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    sock.write_all(body)
}

/// The request's path, from a head of at most 8 KiB read within 5 s.
fn request_path(sock: &mut TcpStream) -> Option<String> {
    sock.set_nonblocking(false).ok()?;
    sock.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 1024];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = sock.read(&mut buf).ok()?;
        if n == 0 || head.len() + n > 8192 {
            return None;
        }
        head.extend_from_slice(&buf[..n]);
    }
    let text = String::from_utf8_lossy(&head);
    let mut parts = text.lines().next()?.split_whitespace();
    (parts.next()? == "GET").then_some(())?;
    parts
        .next()
        .map(|p| p.split('?').next().unwrap_or("/").to_string())
}

fn handle(mut sock: TcpStream, _peer: SocketAddr, shared: &Shared, stop: &Stop) {
    let Some(path) = request_path(&mut sock) else {
        let _ = respond(&sock, "400 Bad Request", "text/plain", b"bad request");
        return;
    };
    shared.update(|s| s.requests += 1);
    let _ = sock.set_write_timeout(Some(Duration::from_secs(5)));
    match path.as_str() {
        "/" | "/index.html" => {
            let _ = respond(&sock, "200 OK", "text/html; charset=utf-8", PAGE.as_bytes());
        }
        "/thumb.jpg" => {
            let t = shared.state.lock().ok().and_then(|s| s.thumb.clone());
            let _ = match t {
                Some(j) => respond(&sock, "200 OK", "image/jpeg", &j),
                None => respond(&sock, "404 Not Found", "text/plain", b"no frame yet"),
            };
        }
        "/state.json" => {
            let v = shared
                .state
                .lock()
                .map(|s| snapshot(&s, shared, 0, None))
                .unwrap_or(Value::Null);
            let _ = respond(
                &sock,
                "200 OK",
                "application/json",
                v.to_string().as_bytes(),
            );
        }
        "/events" => events(sock, shared, stop),
        // BlueOS lists an extension's page from this
        "/register_service" => {
            let v = json!({
                "name": "vouch", "description": "Visual odometry with an honest covariance: live view",
                "icon": "mdi-crosshairs-gps", "company": "vouch", "version": env!("CARGO_PKG_VERSION"),
                "webpage": "", "api": "", "new_page": false,
            });
            let _ = respond(
                &sock,
                "200 OK",
                "application/json",
                v.to_string().as_bytes(),
            );
        }
        _ => {
            let _ = respond(&sock, "404 Not Found", "text/plain", b"not found");
        }
    }
}

/// The state for a client that has the track up to `from` of `epoch` (a different epoch gets
/// the whole track).
fn snapshot(s: &State, shared: &Shared, from: usize, epoch: Option<u64>) -> Value {
    let reset = epoch != Some(s.epoch);
    let from = if reset { 0 } else { from.min(s.track.len()) };
    let rate = if s.pose_times.len() >= 2 {
        let span = s.pose_times.back().copied().unwrap_or(0.0)
            - s.pose_times.front().copied().unwrap_or(0.0);
        if span > 0.0 {
            (s.pose_times.len() - 1) as f64 / span
        } else {
            0.0
        }
    } else {
        0.0
    };
    json!({
        "reset": reset, "epoch": s.epoch, "from": from, "total": s.track.len(),
        "poses": s.track[from..].iter().map(|r| r.iter().map(|v| if v.is_finite() { json!(v) } else { Value::Null }).collect::<Vec<_>>()).collect::<Vec<_>>(),
        "health": s.health, "pose_rate_hz": rate, "frame_rate_hz": s.frame_rate_hz,
        "frame_size": s.frame_size, "thumb_version": s.thumb_version, "ended": s.ended,
        "uptime_s": shared.t0.elapsed().as_secs_f64(), "info": shared.info,
    })
}

fn events(mut sock: TcpStream, shared: &Shared, stop: &Stop) {
    if sock
        .write_all(b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\nConnection: keep-alive\r\n\r\nretry: 2000\n\n")
        .is_err()
    {
        return;
    }
    let (mut sent, mut epoch, mut seen) = (0usize, None, u64::MAX);
    loop {
        let msg = {
            let Ok(guard) = shared.state.lock() else {
                return;
            };
            let (s, _) =
                match shared
                    .changed
                    .wait_timeout_while(guard, Duration::from_secs(1), |s| s.version == seen)
                {
                    Ok(r) => r,
                    Err(_) => return,
                };
            if s.version == seen {
                None
            } else {
                seen = s.version;
                let v = snapshot(&s, shared, sent, epoch);
                sent = s.track.len();
                epoch = Some(s.epoch);
                Some((v.to_string(), s.ended))
            }
        };
        let ok = match &msg {
            Some((m, _)) => write!(sock, "data: {m}\n\n").is_ok(),
            None => sock.write_all(b": keep-alive\n\n").is_ok(),
        };
        let ended = msg.as_ref().is_some_and(|(_, e)| *e);
        if !ok || ended || (stop.is_set() && msg.is_none()) {
            return;
        }
    }
}
