//! `vouch run` — the companion runtime — and `vouch monitor`.

use super::CliError;
use crate::config::Config;
use crate::eval::metrics::{percentile, sorted_finite, Consistency};
use crate::runtime::{self, bridge, camera, estimator, ipc::IpcSettings, Stop};
use clap::{Args, ValueEnum};
use serde::Serialize;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use vouch_hal::camera::{CameraSpec, FrameSource};
use vouch_hal::clock::MonotonicClock;
use vouch_hal::link::{LinkSpec, ReconnectingLink};
use vouch_hal::{ErrorKind, HalError};
use vouch_sim::world::{World, WorldReport};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Camera, bridge and estimator as threads of this process.
    All,
    /// Frames → iceoryx2.
    Camera,
    /// MAVLink ↔ iceoryx2.
    Bridge,
    /// iceoryx2 frames + attitude + altitude → pose.
    Estimator,
}

/// Run vouch on the vehicle: camera, MAVLink bridge and estimator, connected by iceoryx2.
///
/// Examples:
///   vouch run --config configs/companion/ardupilot-serial.toml
///   vouch run --link udpout:127.0.0.1:14550 --camera images:DIR@4 --focal-px 554
///   vouch run --config configs/companion/sim.toml --duration-s 30 --json
///
/// Link strings are MAVProxy's: udpin:HOST:PORT listens, udpout:HOST:PORT sends, tcpin listens,
/// tcpout (or tcp) connects; a bare udp: is refused because tools disagree on what it means.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Configuration file (camera, front end, uncertainty, [companion] links). Without one: the
    /// simulated world and autopilot (link = camera = "sim").
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Autopilot link, overriding the config: serial:DEV:BAUD, udpin:HOST:PORT,
    /// udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT, tlog:FILE[@fast], sim.
    #[arg(long)]
    pub link: Option<String>,
    /// Camera, overriding the config: v4l2:/dev/video0[@WxH][,exposure=MS][,gain=G],
    /// rtsp://HOST[:PORT]/PATH, gst:PIPELINE, video:FILE[@FPS], images:DIR[@FPS], sim.
    #[arg(long)]
    pub camera: Option<String>,
    /// Focal length in pixels at the frames' size, overriding camera.focal_px (needed by the
    /// estimator when no configuration gives it).
    #[arg(long)]
    pub focal_px: Option<f64>,
    /// Frame width in pixels, overriding camera.width_px (default: the frames' own size; the
    /// principal point is at the centre unless camera.cx_px/cy_px say otherwise).
    #[arg(long)]
    pub width_px: Option<u32>,
    /// Frame height in pixels, overriding camera.height_px.
    #[arg(long)]
    pub height_px: Option<u32>,
    /// Which role this process runs (the others run in their own `vouch run --role …`).
    #[arg(long, value_enum, default_value = "all")]
    pub role: Role,
    /// Stop after this many seconds (default: until Ctrl-C / SIGTERM, or the end of a finite
    /// camera source or simulated mission).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// iceoryx2 file prefix: runs with different prefixes do not see each other.
    #[arg(long)]
    pub ipc_prefix: Option<String>,
    /// Print the summary as JSON on stdout at the end.
    #[arg(long)]
    pub json: bool,
    /// Also write the summary to DIR/summary.json.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub record: super::RecordArgs,
    /// Serve the live view (health, rates, track with 2σ ellipses, last frame) on this address,
    /// e.g. 127.0.0.1:8080 (port 0: any free port; the address is printed). Off by default; no
    /// authentication: 0.0.0.0:PORT opens it to the vehicle's network.
    #[arg(long, value_name = "HOST:PORT")]
    pub http: Option<String>,
}

/// `--focal-px/--width-px/--height-px` into the configuration, range-checked.
fn apply_camera_args(cfg: &mut Config, a: &RunArgs) -> Result<(), CliError> {
    if let Some(f) = a.focal_px {
        let r = crate::config::FOCAL_PX_RANGE;
        if !r.contains(&f) {
            return Err(CliError::usage(format!(
                "--focal-px must be between {} and {} px, got {f}",
                r.start(),
                r.end()
            )));
        }
        cfg.camera.focal_px = Some(f);
    }
    for (v, name, dst) in [
        (a.width_px, "--width-px", &mut cfg.camera.width_px),
        (a.height_px, "--height-px", &mut cfg.camera.height_px),
    ] {
        if let Some(v) = v {
            if v == 0 || v > vouch_hal::image::MAX_SIDE_PX {
                return Err(CliError::usage(format!(
                    "{name} must be between 1 and {} px, got {v}",
                    vouch_hal::image::MAX_SIDE_PX
                )));
            }
            *dst = v;
        }
    }
    Ok(())
}

/// The longest `--duration-s` (a year), s.
pub const MAX_DURATION_S: f64 = 3.2e7;

/// The end-of-run summary.
#[derive(Debug, Default, Serialize)]
pub struct RunSummary {
    pub role: Option<Role>,
    pub link: String,
    pub camera: String,
    pub iceoryx2_config: String,
    pub wall_s: f64,
    pub camera_role: Option<camera::CameraReport>,
    pub bridge_role: Option<bridge::BridgeReport>,
    pub estimator_role: Option<estimator::EstimatorReport>,
    pub world: Option<WorldSummary>,
    /// Resident memory of this process: 20 s into the run (after warm-up), at the end, and the
    /// largest seen (sampled once a second), KiB.
    pub rss_after_warmup_kib: Option<u64>,
    pub rss_end_kib: Option<u64>,
    pub rss_max_kib: Option<u64>,
    pub errors: Vec<String>,
    /// What kept the run from producing poses, or what the autopilot did not send.
    pub warnings: Vec<String>,
    /// The live view (`--http`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub live: Option<runtime::live::LiveReport>,
    /// The flight log (`--record`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub record: Option<crate::flightlog::LogSummary>,
}

/// The run's warnings: no autopilot heard, no attitude or range, frames without poses.
fn warnings(s: &RunSummary) -> Vec<String> {
    let mut w = Vec::new();
    if let Some(b) = &s.bridge_role {
        let st = &b.stats;
        if st.heartbeats == 0 {
            w.push(format!(
                "no HEARTBEAT on link {}: is the autopilot connected and sending MAVLink 2?",
                s.link
            ));
        } else if b.locked_autopilot.is_none() {
            w.push(
                "HEARTBEATs heard, none from an autopilot: set companion.autopilot_system_id"
                    .into(),
            );
        }
        if st.attitude + st.attitude_quaternion == 0 {
            w.push("no ATTITUDE from the autopilot: the stream request (SET_MESSAGE_INTERVAL 30) was not answered".into());
        }
        if st.distance_sensor + st.rangefinder == 0 && b.can_range_readings == 0 {
            w.push("no rangefinder: no DISTANCE_SENSOR or RANGEFINDER from the autopilot (RNGFND1_TYPE, orientation 25 = down) and no companion.rangefinder".into());
        }
        if b.locked_autopilot.is_some() && !st.origin.present {
            w.push(if st.origin.sent > 0 {
                "the autopilot did not confirm the EKF origin vouch set (no GPS_GLOBAL_ORIGIN came back)".into()
            } else {
                "the autopilot reported no EKF origin: without GNSS ArduPilot fuses no position until one is set; set companion.origin = [lat, lon, alt_m] (vouch sets it) or set it from the ground station".to_string()
            });
        }
        if b.locked_autopilot.is_some() && st.firmware.version.is_none() {
            w.push(format!(
                "the autopilot did not answer AUTOPILOT_VERSION ({} requests): the covariance is sent for {:?}; set companion.ekf_covariance if that is wrong",
                st.version_requests,
                st.ingest_rule
            ));
        }
        if st.poses_late + st.poses_out_of_time > 0 {
            w.push(format!(
                "{} poses not sent because they were older than {} ms when the bridge had them (the estimator fell behind), {} because their capture time was not after the last or lay ahead of the clock: see the log",
                st.poses_late,
                crate::mavlink::bridge::MAX_POSE_AGE_US / 1000,
                st.poses_out_of_time
            ));
        }
        if st.unsigned_rejected > 0 {
            w.push(format!(
                "{} unsigned or wrongly signed MAVLink frames rejected (companion.signing_key)",
                st.unsigned_rejected
            ));
        }
    }
    if let Some(e) = &s.estimator_role {
        let c = &e.counts;
        if c.frames > 0 && c.poses == 0 {
            w.push(format!(
                "{} frames, no pose: {} with stale attitude, {} with stale altitude, {} without an estimate",
                c.frames, c.stale_attitude, c.stale_altitude, c.no_estimate
            ));
        }
        if c.poses_rejected > 0 {
            w.push(format!(
                "{} poses not sent (not finite or out of bounds)",
                c.poses_rejected
            ));
        }
        if e.frame_errors > 0 {
            w.push(format!(
                "{} frames could not be processed and were skipped (a sample of the wrong size, or an OpenCV failure): see the log",
                e.frame_errors
            ));
        }
    }
    w
}

/// What the simulated autopilot received, against the truth at each pose's capture time.
#[derive(Debug, Default, Serialize)]
pub struct WorldSummary {
    #[serde(flatten)]
    pub world: WorldReport,
    /// Horizontal error of the received poses, m.
    pub rmse_m: f64,
    pub max_error_m: f64,
    pub final_error_m: f64,
    /// Per-axis coverage at k = 2 and mean NEES of the north/east variances the autopilot's
    /// firmware took from the messages (its own formula, before its noise floor): whether the
    /// σ its EKF uses is honest.
    pub coverage_k2: f64,
    pub nees_mean: f64,
    /// The σ the EKF used (after VISO_POS_M_NSE / EKF2_EVP_NOISE), median over the poses, m.
    pub ekf_sigma_m_p50: f64,
}

impl WorldSummary {
    /// The figures of merit of the poses `w` received.
    pub fn of(w: WorldReport) -> Self {
        let mut cons = Consistency::default();
        let errs: Vec<f64> = w
            .poses
            .iter()
            .map(|p| {
                let [dn, de] = p.error_ne_m;
                let [vn, ve] = p.ekf_var_ne_m2;
                cons.add_var(dn, de, vn, 0.0, ve);
                dn.hypot(de)
            })
            .collect();
        let ekf_sigma = sorted_finite(w.poses.iter().map(|p| p.ekf_pos_err_m));
        let n = errs.len();
        Self {
            rmse_m: if n > 0 {
                (errs.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt()
            } else {
                f64::NAN
            },
            max_error_m: errs.iter().copied().fold(0.0, f64::max),
            final_error_m: errs.last().copied().unwrap_or(f64::NAN),
            coverage_k2: cons.coverage(2),
            nees_mean: cons.nees_mean(),
            ekf_sigma_m_p50: percentile(&ekf_sigma, 0.5),
            world: w,
        }
    }
}

/// VmRSS of this process, KiB.
pub fn rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let l = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    l.split_whitespace().nth(1)?.parse().ok()
}

/// Loads the config of a run (defaults for the simulated camera when needed) and the
/// iceoryx2 settings.
///
/// # Errors
/// Bad config or iceoryx2 file.
pub fn load(
    config: Option<&Path>,
    prefix: Option<&str>,
) -> Result<(Config, IpcSettings), CliError> {
    let cfg = match config {
        Some(p) => Config::load(p).map_err(|e| CliError::usage(e.to_string()))?,
        None => Config::default(),
    };
    let ice = if cfg.companion.iceoryx2_config.is_empty() {
        // without a config file: the repository's, when run from its root
        let local = Path::new("configs/iceoryx2.toml");
        (config.is_none() && local.is_file()).then(|| local.to_path_buf())
    } else {
        let base = config.and_then(Path::parent).unwrap_or(Path::new("."));
        Some(base.join(&cfg.companion.iceoryx2_config))
    };
    let ipc =
        IpcSettings::load(ice.as_deref(), prefix).map_err(|e| CliError::usage(e.to_string()))?;
    Ok((cfg, ipc))
}

fn sim_settings(cfg: &Config) -> Result<crate::sitl::SimSettings, CliError> {
    let c = &cfg.companion.sim;
    let mut a = super::sim::SimArgs::with_defaults(&c.mission, c.seed, PathBuf::new());
    a.fps = c.fps;
    a.texture = (!c.texture.is_empty()).then(|| PathBuf::from(&c.texture));
    a.texture_m_per_px = c.texture_m_per_px;
    a.autopilot = c.autopilot;
    let mut s = super::sim::settings(&a)?;
    s.config = cfg.clone();
    Ok(s)
}

/// # Errors
/// Bad arguments/config, a device or port that cannot be opened, a role that failed.
pub fn run(a: &RunArgs) -> Result<(), CliError> {
    let started = Instant::now();
    let (mut cfg, ipc) = load(a.config.as_deref(), a.ipc_prefix.as_deref())?;
    if let Some(l) = &a.link {
        cfg.companion.link = l.clone();
    }
    if let Some(c) = &a.camera {
        cfg.companion.camera = c.clone();
    }
    apply_camera_args(&mut cfg, a)?;
    let link_is_sim = cfg.companion.link == "sim";
    let cam_spec =
        CameraSpec::parse(&cfg.companion.camera).map_err(|e| CliError::usage(e.to_string()))?;
    let cam_is_sim = cam_spec == CameraSpec::Sim;
    let link_spec = if link_is_sim {
        None
    } else {
        Some(LinkSpec::parse(&cfg.companion.link).map_err(|e| CliError::usage(e.to_string()))?)
    };
    let runs_camera = matches!(a.role, Role::All | Role::Camera);
    let runs_bridge = matches!(a.role, Role::All | Role::Bridge);
    let needs_world = (runs_camera && cam_is_sim) || (runs_bridge && link_is_sim);
    if needs_world && a.role != Role::All {
        return Err(CliError::usage(format!(
            "--role {:?}: the simulated world (link or camera \"sim\") lives in one process; give --link/--camera of real devices, or use --role all",
            a.role
        ).to_lowercase()));
    }
    if cam_is_sim {
        if cfg.camera.width_px == 0 || cfg.camera.height_px == 0 {
            cfg.camera.width_px = 640;
            cfg.camera.height_px = 480;
        }
        if cfg.focal_px().is_none() {
            cfg.camera.focal_px = Some(554.0); // 60° horizontal field of view at 640 px
        }
    }
    if a.role != Role::Camera && a.role != Role::Bridge && cfg.focal_px().is_none() {
        return Err(CliError::usage(format!(
            "{}: the estimator needs the focal length: give --focal-px, or camera.focal_px (or focal_mm and pixel_um) in a --config file",
            a.config
                .as_ref()
                .map_or("no configuration file".into(), |p| p.display().to_string())
        )));
    }
    // another run on this prefix would collide on its services (one publisher each)
    let ours = |n: &str| match a.role {
        Role::All => matches!(n, "vouch-camera" | "vouch-bridge" | "vouch-estimator"),
        Role::Camera => n == "vouch-camera",
        Role::Bridge => n == "vouch-bridge",
        Role::Estimator => n == "vouch-estimator",
    };
    if let Some(other) = runtime::ipc::live_vouch_nodes(&ipc)
        .into_iter()
        .find(|n| ours(&n.name))
    {
        return Err(CliError::usage(format!(
            "another vouch run ({}{}) uses ipc prefix '{}': stop it, or give this run its own --ipc-prefix NAME (and its vouch monitor the same)",
            other.name,
            other.pid.map_or(String::new(), |p| format!(", pid {p}")),
            ipc.prefix()
        )));
    }
    runtime::install_signal_handlers();
    let cleaned = runtime::ipc::cleanup_dead_nodes(&ipc);
    if cleaned > 0 {
        tracing::info!("removed the shared memory of {cleaned} dead vouch process(es)");
    }
    let world = if needs_world {
        let ws = crate::sitl::world_settings(&sim_settings(&cfg)?)
            .map_err(|e| CliError::usage(e.to_string()))?;
        Some(World::start(&ws).map_err(|e| CliError::failed(e.to_string()))?)
    } else {
        None
    };
    let link_spec = match (&world, link_spec) {
        (Some(w), None) => Some(LinkSpec::UdpOut(w.autopilot_addr)),
        (_, l) => l,
    };
    let mut sim_cam = match (&world, cam_is_sim && runs_camera) {
        (Some(w), true) => Some(w.camera().map_err(|e| CliError::failed(e.to_string()))?),
        _ => None,
    };
    let stop = Stop::default();
    let period = cfg.companion.health_period_ms;
    let mut summary = RunSummary {
        role: Some(a.role),
        link: cfg.companion.link.clone(),
        camera: cfg.companion.camera.clone(),
        iceoryx2_config: ipc.source.clone(),
        ..RunSummary::default()
    };
    let mut open_cam = move || -> Result<Box<dyn FrameSource>, HalError> {
        match sim_cam.take() {
            Some(c) => Ok(Box::new(c) as Box<dyn FrameSource>),
            None if cam_is_sim => Err(HalError::new(
                ErrorKind::Unsupported,
                "simulated camera cannot reopen",
            )),
            None => vouch_hal::camera::open(&cam_spec),
        }
    };
    // devices and ports first: a missing camera or busy port is one clear error, before anything
    // else starts
    let where_ = a
        .config
        .as_ref()
        .map_or("command line / defaults".into(), |p| {
            p.display().to_string()
        });
    let cam_src = if runs_camera {
        Some(open_cam().map_err(|e| {
            CliError::failed(format!("camera '{}' ({where_}): {e}", cfg.companion.camera))
        })?)
    } else {
        None
    };
    let link = match (&link_spec, runs_bridge) {
        (Some(spec), true) => Some((
            ReconnectingLink::open(spec.clone()).map_err(|e| {
                CliError::failed(format!("link '{}' ({where_}): {e}", cfg.companion.link))
            })?,
            spec.clone(),
        )),
        _ => None,
    };
    let can_range: Option<Box<dyn vouch_hal::can::RangeSource>> =
        match cfg.companion.rangefinder.as_str() {
            "" => None,
            r if runs_bridge => {
                let Some(iface) = r.strip_prefix("can:") else {
                    return Err(CliError::usage(format!(
                        "companion.rangefinder = '{r}' ({where_}): expected \"\" or \"can:IFACE\""
                    )));
                };
                Some(Box::new(
                    vouch_hal::can::SocketCanRange::open(iface).map_err(|e| {
                        CliError::failed(format!("rangefinder '{r}' ({where_}): {e}"))
                    })?,
                ))
            }
            _ => None,
        };
    let c = &cfg.companion;
    let trust =
        crate::mavlink::bridge::BridgeConfig {
            autopilot: match (c.autopilot_system_id, c.autopilot_component_id) {
                (Some(s), comp) => Some((s, comp.unwrap_or(1))),
                (None, Some(_)) => {
                    return Err(CliError::usage(format!(
                "companion.autopilot_component_id ({where_}) needs companion.autopilot_system_id"
            )))
                }
                (None, None) => None,
            },
            rangefinder_component: c.rangefinder_component_id,
            max_range_m: c.max_range_m,
            signing_key: match &c.signing_key {
                Some(k) => Some(crate::config::signing_key(k).map_err(|m| {
                    CliError::usage(format!("companion.signing_key ({where_}): {m}"))
                })?),
                None => None,
            },
            covariance: c.ekf_covariance,
            origin: c.origin(),
        };
    let deadline = match a.duration_s {
        None => None,
        Some(s) => Some(
            started
                + Duration::try_from_secs_f64(s)
                    .ok()
                    .filter(|_| s <= MAX_DURATION_S)
                    .ok_or_else(|| {
                        CliError::usage(format!(
                            "--duration-s must be between 0 and {MAX_DURATION_S} s, got {s}"
                        ))
                    })?,
        ),
    };
    let log = a.record.open(&cfg, false)?;
    let http = match &a.http {
        Some(addr) => {
            let l = runtime::live::bind(addr)
                .map_err(|e| CliError::usage(format!("--http {addr}: {e}")))?;
            let local = l
                .local_addr()
                .map_err(|e| CliError::failed(e.to_string()))?;
            if !local.ip().is_loopback() {
                tracing::warn!(
                    "live view on {local}: reachable from the network, without authentication"
                );
            }
            eprintln!("live view: http://{local}/");
            Some(l)
        }
        None => None,
    };
    let live_info = json!({ "link": cfg.companion.link, "camera": cfg.companion.camera });
    std::thread::scope(|sc| {
        let live = http.map(|l| {
            let (ipc, stop, info) = (ipc.clone(), stop.clone(), live_info.clone());
            sc.spawn(move || runtime::live::run(&ipc, l, info, &stop))
        });
        let est = matches!(a.role, Role::All | Role::Estimator).then(|| {
            let (ipc, cfg, stop) = (ipc.clone(), cfg.clone(), stop.clone());
            let rec = log.as_ref().and_then(|l| l.recorder());
            sc.spawn(move || estimator::run(&ipc, &cfg, &stop, &MonotonicClock, rec))
        });
        let br = link.map(|(link, spec)| {
            let (ipc, stop, out) = (ipc.clone(), stop.clone(), cfg.companion.output);
            let setup = bridge::BridgeSetup {
                link,
                spec,
                output: out,
                can_range,
                health_period_ms: period,
                trust: trust.clone(),
                recorder: log.as_ref().and_then(|l| l.recorder()),
            };
            sc.spawn(move || bridge::run(&ipc, setup, &stop, &MonotonicClock))
        });
        let cam = cam_src.map(|src| {
            let (ipc, stop) = (ipc.clone(), stop.clone());
            sc.spawn(move || camera::run(&ipc, period, &stop, src, open_cam, &MonotonicClock))
        });
        let mut ended_at: Option<Instant> = None;
        let mut next_rss = started;
        loop {
            std::thread::sleep(Duration::from_millis(50));
            let now = Instant::now();
            if now >= next_rss {
                next_rss = now + Duration::from_secs(1);
                let r = rss_kib();
                summary.rss_max_kib = summary.rss_max_kib.max(r);
                if summary.rss_after_warmup_kib.is_none()
                    && now - started >= Duration::from_secs(20)
                {
                    summary.rss_after_warmup_kib = r;
                }
            }
            let finished = [
                est.as_ref().is_some_and(|h| h.is_finished()),
                br.as_ref().is_some_and(|h| h.is_finished()),
                cam.as_ref().is_some_and(|h| h.is_finished()),
            ];
            if finished.iter().any(|f| *f) && ended_at.is_none() {
                // a role ended (finite camera source, failure): let the others drain for 1 s
                ended_at = Some(now);
            }
            if stop.is_set()
                || deadline.is_some_and(|d| now >= d)
                || ended_at.is_some_and(|t| now - t > Duration::from_secs(1))
                || world.as_ref().is_some_and(|w| w.is_done())
            {
                break;
            }
        }
        stop.stop();
        let mut errs = Vec::new();
        summary.camera_role = take(&mut errs, "camera", cam.map(|h| h.join()));
        summary.bridge_role = take(&mut errs, "bridge", br.map(|h| h.join()));
        summary.estimator_role = take(&mut errs, "estimator", est.map(|h| h.join()));
        summary.live = take(&mut errs, "live view", live.map(|h| h.join()));
        summary.errors = errs;
        summary.warnings = warnings(&summary);
    });
    summary.record = super::finish_record(log)?;
    summary.rss_end_kib = rss_kib();
    summary.world = world.map(|w| WorldSummary::of(w.finish()));
    summary.wall_s = started.elapsed().as_secs_f64();
    let json =
        serde_json::to_string_pretty(&summary).map_err(|e| CliError::failed(e.to_string()))?;
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir)
            .and_then(|_| std::fs::write(dir.join("summary.json"), &json))
            .map_err(|e| CliError::failed(format!("{}: {e}", dir.display())))?;
    }
    if a.json {
        println!("{json}");
    } else {
        print_summary(&summary);
    }
    if summary.errors.is_empty() {
        Ok(())
    } else {
        Err(CliError::failed(summary.errors.join("; ")))
    }
}

type Joined<T, E> = Option<std::thread::Result<Result<T, E>>>;

/// A role's report, or its error (or panic) recorded for the summary.
fn take<T, E: std::fmt::Display>(errs: &mut Vec<String>, name: &str, r: Joined<T, E>) -> Option<T> {
    match r {
        Some(Ok(Ok(v))) => Some(v),
        Some(Ok(Err(e))) => {
            errs.push(format!("{name}: {e}"));
            None
        }
        Some(Err(_)) => {
            errs.push(format!("{name}: thread panicked"));
            None
        }
        None => None,
    }
}

fn print_summary(s: &RunSummary) {
    eprintln!(
        "vouch run: {:.1} s, link {}, camera {}",
        s.wall_s, s.link, s.camera
    );
    for w in &s.warnings {
        eprintln!("  warning: {w}");
    }
    if let Some(c) = &s.camera_role {
        eprintln!(
            "  camera: {} frames ({}×{}), {} bad, {} timeouts",
            c.frames, c.width_px, c.height_px, c.bad_frames, c.timeouts
        );
    }
    if let Some(e) = &s.estimator_role {
        eprintln!(
            "  estimator: {} frames, {} poses, {} no-estimate, {} stale attitude, {} stale altitude, step p50 {:.1} ms p99 {:.1} ms",
            e.counts.frames, e.counts.poses, e.counts.no_estimate, e.counts.stale_attitude, e.counts.stale_altitude, e.step_ms_p50, e.step_ms_p99
        );
        if let Some(f) = &e.forward {
            eprintln!(
                "  forward pipeline: {} steps, {} pairs without a floor step, {} without an essential matrix",
                f.steps, f.no_floor, f.no_essential
            );
        }
    }
    if let Some(b) = &s.bridge_role {
        eprintln!(
            "  bridge: {} poses sent, capture→MAVLink p50 {:.1} ms p99 {:.1} ms, {} bad MAVLink frames, {} reconnects",
            b.poses_sent, b.e2e_latency_ms_p50, b.e2e_latency_ms_p99, b.stats.bad_frames, b.link_stats.reconnects
        );
    }
    if let Some(w) = &s.world {
        eprintln!(
            "  simulated autopilot ({}): {} poses, {} accepted by its EKF rules, RMSE {:.2} m, final {:.2} m; as its EKF reads the covariance: k2 coverage {:.3}, NEES {:.2}, σ p50 {:.2} m",
            w.world.ekf.params.firmware.name(), w.world.poses_received, w.world.poses_accepted_by_ekf, w.rmse_m, w.final_error_m, w.coverage_k2, w.nees_mean, w.ekf_sigma_m_p50
        );
        let c = &w.world.companion;
        eprintln!(
            "  ground station saw: {} STATUSTEXT (last: {}), {} NAMED_VALUE_FLOAT, EKF origin {}",
            c.statustexts.len(),
            c.statustexts.last().map_or("none", |(_, t)| t.as_str()),
            c.named_values,
            c.origin.map_or("not set".into(), |o| format!(
                "{:.6}, {:.6}, {:.1} m",
                o[0], o[1], o[2]
            ))
        );
    }
}

/// Print the pose and health that a running `vouch run` publishes (any process may subscribe).
///
/// pose lines: t = the frame's capture time on the companion's monotonic clock (s since it
/// booted); n, e, d = position from where the run started, north/east/down, m; σn, σe = the
/// stated 1-σ uncertainty, m; q = the quality sent in ODOMETRY (the pair's inlier count,
/// capped at 100); reset = the reset counter (it steps when the estimate restarts).
/// health lines: one per role (camera, bridge, estimator) per second and on every change.
#[derive(Args, Debug, Clone)]
pub struct MonitorArgs {
    /// The configuration the run uses (for its iceoryx2 settings).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// iceoryx2 file prefix of the run.
    #[arg(long)]
    pub ipc_prefix: Option<String>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// One JSON object per line instead of text.
    #[arg(long)]
    pub json: bool,
}

/// What the monitor's text lines mean (printed once on stderr).
pub const MONITOR_LEGEND: &str = "pose: t = capture time (companion monotonic clock, s); n/e/d = position from the start, north/east/down, m; σn/σe = stated 1-σ, m; q = ODOMETRY quality (inliers, ≤ 100); reset = reset counter\nhealth: per role, once a second and on every change";

/// # Errors
/// Bad config, iceoryx2 failures.
pub fn monitor(a: &MonitorArgs) -> Result<(), CliError> {
    use vouch_hal::payload::{flags, role_name};
    let (_, ipc) = load(a.config.as_deref(), a.ipc_prefix.as_deref())?;
    runtime::install_signal_handlers();
    let ipc_failed = |e: runtime::ipc::IpcError| CliError::failed(e.to_string());
    let node = ipc.node("vouch-monitor").map_err(ipc_failed)?;
    let pose = runtime::ipc::pose(&node)
        .and_then(|s| {
            s.subscriber_builder()
                .create()
                .map_err(|e| runtime::ipc::err("pose subscriber", e))
        })
        .map_err(ipc_failed)?;
    let health = runtime::ipc::health(&node)
        .and_then(|s| {
            s.subscriber_builder()
                .create()
                .map_err(|e| runtime::ipc::err("health subscriber", e))
        })
        .map_err(ipc_failed)?;
    let started = Instant::now();
    let stop = Stop::default();
    if !a.json {
        eprintln!("{MONITOR_LEGEND}");
    }
    let nothing_runs = || {
        runtime::ipc::live_vouch_nodes(&ipc)
            .iter()
            .all(|n| n.name == "vouch-monitor")
    };
    let mut next_check = started;
    let mut heard = false;
    while !stop.is_set()
        && a.duration_s
            .is_none_or(|d| started.elapsed().as_secs_f64() < d)
    {
        if !heard && Instant::now() >= next_check {
            next_check = Instant::now() + Duration::from_secs(5);
            if nothing_runs() {
                eprintln!(
                    "monitor: no vouch run on ipc prefix '{}' (start one with `vouch run`, or give the --ipc-prefix / --config of the one running); waiting",
                    ipc.prefix()
                );
            }
        }
        while let Ok(Some(p)) = pose.receive() {
            heard = true;
            let p = *p.payload();
            let c = crate::tracker::pose::cov2_of_cov21(&p.pose_covariance);
            let (sn, se) = (c.sigma_n_m(), c.sigma_e_m());
            if a.json {
                println!(
                    "{{\"type\":\"pose\",\"capture_time_us\":{},\"n_m\":{:.3},\"e_m\":{:.3},\"d_m\":{:.3},\"sigma_n_m\":{sn:.3},\"sigma_e_m\":{se:.3},\"reset_counter\":{},\"quality\":{}}}",
                    p.capture_time_us, p.position_ned_m[0], p.position_ned_m[1], p.position_ned_m[2], p.reset_counter, p.quality
                );
            } else {
                println!(
                    "pose  t={:.3} s  n={:8.2} e={:8.2} d={:7.2} m  σn={:.2} σe={:.2} m  q={} reset={}",
                    p.capture_time_us as f64 / 1e6, p.position_ned_m[0], p.position_ned_m[1], p.position_ned_m[2], sn, se, p.quality, p.reset_counter
                );
            }
        }
        while let Ok(Some(h)) = health.receive() {
            heard = true;
            let h = *h.payload();
            if a.json {
                println!(
                    "{{\"type\":\"health\",\"role\":\"{}\",\"flags\":{},\"status\":\"{}\",\"frames\":{},\"poses\":{},\"no_estimate\":{},\"stale_attitude\":{},\"stale_altitude\":{},\"camera_timeouts\":{},\"link_reconnects\":{}}}",
                    role_name(h.role), h.flags, flags::describe(h.flags), h.frames, h.poses, h.no_estimate, h.stale_attitude, h.stale_altitude, h.camera_timeouts, h.link_reconnects
                );
            } else {
                println!(
                    "health {:9} {}  frames={} poses={} no_estimate={} stale att/alt={}/{} camera timeouts={} reconnects={}",
                    role_name(h.role), flags::describe(h.flags), h.frames, h.poses, h.no_estimate, h.stale_attitude, h.stale_altitude, h.camera_timeouts, h.link_reconnects
                );
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}
