//! The simulated world of `vouch run` in real time: the vehicle flies its mission on the
//! companion clock, the simulated ArduCopter speaks MAVLink over UDP loopback (vouch's bridge
//! connects to it as to ArduPilot SITL), and the simulated camera ([`SimCamera`], a
//! [`FrameSource`]) renders the ground at each capture time straight into the frame memory it
//! is given. Every pose the autopilot received is kept with its error against the truth at its
//! capture time.

use crate::autopilot::SimAutopilot;
use crate::mission::Mission;
use crate::render::{CameraModel, Renderer};
use crate::sensors::{AltimeterModel, ImuModel};
use crate::texture::TextureSpec;
use crate::vehicle::{TruthState, Vehicle, VehicleParams, DT_US};
use serde::Serialize;
use std::collections::VecDeque;
use std::mem::MaybeUninit;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;
use vouch_hal::camera::{mat_over, FrameMeta, FrameSource};
use vouch_hal::clock::monotonic_us;
use vouch_hal::link::{split, UdpServer};
use vouch_hal::{ErrorKind, HalError, HalResult};

/// What the real-time world flies and how its camera and autopilot behave.
#[derive(Clone, Debug)]
pub struct WorldSettings {
    pub mission: Mission,
    pub vehicle: VehicleParams,
    pub imu: ImuModel,
    pub altimeter: AltimeterModel,
    pub seed: u64,
    /// Camera rate, Hz.
    pub fps: f64,
    pub texture: TextureSpec,
    /// The simulated camera's true intrinsics and mount.
    pub camera: CameraModel,
    /// The simulated autopilot's firmware and EKF parameters.
    pub autopilot: crate::ekf_ingest::IngestParams,
}

/// One pose the simulated autopilot received, against the truth at its capture time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseAgainstTruth {
    pub capture_time_us: u64,
    /// Horizontal error (north, east), m.
    pub error_ne_m: [f64; 2],
    /// The pose covariance as received (MAVLink's 21-float upper triangle).
    pub cov21: [f32; 21],
    pub accepted_by_ekf: bool,
    /// The north/east variances the firmware took from the message (before its floor), m².
    pub ekf_var_ne_m2: [f64; 2],
    /// The σ the EKF used (after its floor), m.
    pub ekf_pos_err_m: f64,
}

/// Truth kept for lookups (capture times are at most this old when looked up), steps.
const HISTORY_STEPS: usize = 2000; // 10 s at 200 Hz

struct Shared {
    hist: Mutex<VecDeque<TruthState>>,
    done: AtomicBool,
    stop: AtomicBool,
    t0_us: u64,
}

impl Shared {
    /// Truth at companion time `t_us` (the step at or just before it).
    fn truth_at(&self, t_us: u64) -> Option<TruthState> {
        let rel = t_us.checked_sub(self.t0_us)?;
        let h = self.hist.lock().ok()?;
        let first = h.front()?.t_us;
        let i = (rel.checked_sub(first)? / DT_US) as usize;
        h.get(i).copied()
    }
    fn newest_us(&self) -> Option<u64> {
        self.hist.lock().ok()?.back().map(|s| s.t_us + self.t0_us)
    }
}

/// What the simulated autopilot saw.
#[derive(Clone, Debug, Default, Serialize)]
pub struct WorldReport {
    pub sim_s: f64,
    pub mission_done: bool,
    pub poses_received: u64,
    pub poses_accepted_by_ekf: u64,
    pub ekf: crate::ekf_ingest::Ingest,
    /// What a ground station would have seen from the companion.
    pub companion: crate::autopilot::CompanionView,
    /// How late the world thread ran behind the clock at worst, ms.
    pub max_lag_ms: f64,
    /// Every received pose whose capture time the truth history still held.
    #[serde(skip)]
    pub poses: Vec<PoseAgainstTruth>,
}

/// A running world.
pub struct World {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<WorldReport>>,
    /// Where the simulated autopilot listens (`udpout:` this).
    pub autopilot_addr: SocketAddr,
    settings: WorldSettings,
}

impl World {
    /// Starts the world thread now.
    ///
    /// # Errors
    /// No loopback UDP port.
    pub fn start(settings: &WorldSettings) -> HalResult<Self> {
        let server = UdpServer::bind(([127, 0, 0, 1], 0).into())?;
        let addr = server
            .local_addr()
            .ok_or_else(|| HalError::new(ErrorKind::Io, "simulated autopilot: no local address"))?;
        let (rx, tx) = split(server);
        let s = settings.clone();
        let shared = Arc::new(Shared {
            hist: Mutex::new(VecDeque::with_capacity(HISTORY_STEPS + 1)),
            done: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            t0_us: monotonic_us(),
        });
        let sh = shared.clone();
        let thread = std::thread::Builder::new()
            .name("vouch-world".into())
            .spawn(move || {
                let mut ap = SimAutopilot::new(rx, tx, s.seed, s.imu, s.altimeter);
                ap.set_params(s.autopilot);
                fly(&s, &sh, ap)
            })
            .map_err(|e| HalError::from_io("world thread", e))?;
        Ok(Self {
            shared,
            thread: Some(thread),
            autopilot_addr: addr,
            settings: settings.clone(),
        })
    }

    /// The simulated camera of this world (the settings' true camera).
    ///
    /// # Errors
    /// Texture errors.
    pub fn camera(&self) -> Result<SimCamera, crate::SimError> {
        let tex = self.settings.texture.load()?;
        Ok(SimCamera {
            shared: self.shared.clone(),
            renderer: Renderer::new(&tex)?,
            cam: self.settings.camera,
            period_us: (1e6 / self.settings.fps).round().max(1.0) as u64,
            next_rel_us: 0,
            seq: 0,
        })
    }

    pub fn is_done(&self) -> bool {
        self.shared.done.load(Ordering::SeqCst)
    }

    /// Stops the world and returns its report.
    pub fn finish(mut self) -> WorldReport {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

fn fly<R: std::io::Read, W: std::io::Write>(
    s: &WorldSettings,
    sh: &Shared,
    mut ap: SimAutopilot<R, W>,
) -> WorldReport {
    let mut vehicle = Vehicle::new(&s.mission, s.vehicle, s.seed);
    let lag_steps = (s.imu.latency_us / DT_US) as usize;
    let mut rep = WorldReport::default();
    let mut k: u64 = 0;
    loop {
        if sh.stop.load(Ordering::SeqCst) {
            break;
        }
        let t = k * DT_US;
        let due = sh.t0_us + t;
        let now = monotonic_us();
        if due > now {
            std::thread::sleep(Duration::from_micros(due - now));
        } else {
            rep.max_lag_ms = rep.max_lag_ms.max((now - due) as f64 / 1000.0);
        }
        if k > 0 {
            vehicle.step(DT_US);
        }
        let st = *vehicle.state();
        let lagged = {
            let Ok(mut h) = sh.hist.lock() else { break };
            if h.len() >= HISTORY_STEPS {
                h.pop_front();
            }
            h.push_back(st);
            h.get(h.len().saturating_sub(1 + lag_steps))
                .copied()
                .unwrap_or(st)
        };
        ap.step(t, &lagged);
        ap.receive(t);
        for p in ap.received.drain(..) {
            rep.poses_received += 1;
            rep.poses_accepted_by_ekf += u64::from(p.verdict.accepted);
            let Some(tr) = sh.truth_at(p.t_us) else {
                continue;
            };
            rep.poses.push(PoseAgainstTruth {
                capture_time_us: p.t_us,
                error_ne_m: [
                    p.pos_ned_m[0] - tr.pos_ned_m.x,
                    p.pos_ned_m[1] - tr.pos_ned_m.y,
                ],
                cov21: p.cov21,
                accepted_by_ekf: p.verdict.accepted,
                ekf_var_ne_m2: p.verdict.var_ne_m2,
                ekf_pos_err_m: p.verdict.pos_err_m,
            });
        }
        if vehicle.done() {
            rep.mission_done = true;
            sh.done.store(true, Ordering::SeqCst);
        }
        k += 1;
    }
    rep.sim_s = (k * DT_US) as f64 / 1e6;
    rep.ekf = ap.ingest.clone();
    rep.companion = ap.companion.clone();
    rep
}

/// The world's downward camera as a frame source.
pub struct SimCamera {
    shared: Arc<Shared>,
    renderer: Renderer,
    cam: CameraModel,
    period_us: u64,
    next_rel_us: u64,
    seq: u64,
}

/// Below this height the camera does not image (on the ground, the ground plane is degenerate).
const MIN_HEIGHT_M: f64 = 2.0;

impl FrameSource for SimCamera {
    fn size(&self) -> (u32, u32) {
        (self.cam.width_px as u32, self.cam.height_px as u32)
    }

    fn next_into(&mut self, dst: &mut [MaybeUninit<u8>]) -> HalResult<FrameMeta> {
        loop {
            if self.shared.stop.load(Ordering::SeqCst) || self.shared.done.load(Ordering::SeqCst) {
                return Err(HalError::new(
                    ErrorKind::EndOfStream,
                    "simulated mission finished",
                ));
            }
            let t = self.shared.t0_us + self.next_rel_us;
            let now = monotonic_us();
            if t > now {
                std::thread::sleep(Duration::from_micros(t - now));
            }
            // the world thread may be a step behind the clock
            let mut tries = 0;
            while self.shared.newest_us().is_none_or(|n| n < t) && tries < 200 {
                std::thread::sleep(Duration::from_millis(1));
                tries += 1;
            }
            self.next_rel_us += self.period_us;
            let seq = self.seq;
            self.seq += 1;
            let Some(st) = self.shared.truth_at(t) else {
                return Err(HalError::new(
                    ErrorKind::Timeout,
                    "simulated world is behind",
                ));
            };
            if -st.pos_ned_m.z < MIN_HEIGHT_M {
                continue;
            }
            let (w, h) = self.size();
            // SAFETY: dst holds w·h bytes (checked by mat_over) and outlives `img`; the
            // renderer's warp writes every pixel of the pre-sized 8UC1 destination.
            let mut img = unsafe { mat_over(dst, w, h)? };
            let ptr = opencv::prelude::MatTraitConst::data(&img);
            self.renderer
                .render(&st.pos_ned_m, &st.r_body_to_ned(), &self.cam, &mut img)
                .map_err(|e| HalError::new(ErrorKind::Io, format!("render: {e}")))?;
            if opencv::prelude::MatTraitConst::data(&img) != ptr {
                return Err(HalError::new(
                    ErrorKind::InvalidData,
                    "render did not write in place",
                ));
            }
            return Ok(FrameMeta {
                capture_time_us: t,
                seq,
            });
        }
    }
}
