//! `vouch sim`: fly a simulated vehicle and run vouch against it.

use super::CliError;
use crate::config::Config;
use crate::sitl::{self, SimSettings};
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use vouch_sim::conditions::{ImageConditions, Lighting};
use vouch_sim::sensors::{AltimeterModel, ImuModel};
use vouch_sim::TextureSpec;
use vouch_sim::{Mission, VehicleParams};

#[derive(Args, Debug)]
pub struct SimArgs {
    /// `delivery` (50 m, 60 m north at 5 m/s), `square` (40 m loop at 50 m), or a mission file
    /// (.toml, or a QGroundControl .plan).
    #[arg(long, default_value = "delivery")]
    pub mission: String,
    /// Ground texture image (default: a procedural texture seeded by --seed).
    #[arg(long)]
    pub texture: Option<PathBuf>,
    /// Ground size of one texture pixel, m.
    #[arg(long, default_value_t = 0.05)]
    pub texture_m_per_px: f64,
    /// A tiled floor instead of the procedural texture: square tiles of this size, m (a
    /// pool's mosaic: 0.025), grout between them, little else; 0 = none. Not with --texture.
    #[arg(long, default_value_t = 0.0)]
    pub floor_tiles_m: f64,
    /// Detector (overrides the config): orb, sift, akaze, kaze, brisk, fast, harris, mef.
    #[arg(long, value_parser = crate::frontend::DetectorKind::parse)]
    pub detector: Option<crate::frontend::DetectorKind>,
    /// Measurement model (overrides the config).
    #[arg(long, value_enum)]
    pub model: Option<super::GroundModel>,
    /// Lighting preset: noon, sunrise, sunset, morning, pre_sunset.
    #[arg(long, value_parser = Lighting::parse, default_value = "noon")]
    pub lighting: Lighting,
    /// Additive Gaussian noise, SNR in dB (thesis range 5–40); none by default.
    #[arg(long)]
    pub snr_db: Option<f64>,
    /// Gaussian blur σ, px (thesis range 1–4); 0 = none.
    #[arg(long, default_value_t = 0.0)]
    pub blur_px: f64,
    /// Auto-exposure steps: every 2 s the camera's gain jumps to a new level in 0.6–1.5.
    #[arg(long)]
    pub exposure_steps: bool,
    /// Fraction of frames the camera drops (never delivered), 0–0.5.
    #[arg(long, default_value_t = 0.0)]
    pub dropped_fraction: f64,
    /// Water between camera and floor: attenuation coefficient, 1/m (0 = clear air; a clear
    /// pool 0.1–0.3, coastal water 0.5–2): the far floor fades into the backscattered light.
    #[arg(long, default_value_t = 0.0)]
    pub turbidity_per_m: f64,
    /// Caustics on the floor, amplitude 0–1 (0.3: a sunny pool, peaks about 3× the mean light),
    /// moving with the surface waves.
    #[arg(long, default_value_t = 0.0)]
    pub caustics: f64,
    /// A crawler's rocking on its tracks (`vehicle = "crawler"` missions): σ of its pitch and
    /// roll while it drives or turns, deg (0 = level; SUBVO's real crawler rocks by 0.5–1.2°
    /// from frame to frame, docs/underwater.md), correlation time 0.25 s.
    #[arg(long, default_value_t = 0.0)]
    pub rock_deg: f64,
    /// Seed of everything random (texture, gusts, sensor noise, calibration error).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder for trajectory.csv, summary.json, trajectory.png.
    #[arg(long, default_value = "out/sim")]
    pub out: PathBuf,
    /// TOML configuration (camera, front end, uncertainty); default: thesis camera (b),
    /// c = 1109 px, 1920×1080.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Camera frame rate, Hz.
    #[arg(long, default_value_t = 4.0)]
    pub fps: f64,
    /// Wind gusts, standard deviation of the gust acceleration, m/s² (0 = calm).
    #[arg(long, default_value_t = 0.3)]
    pub gust_m_s2: f64,
    /// Use the configured intrinsics as the true ones (by default the simulated camera's focal
    /// length and principal point are drawn from the configured u_c and u_pp).
    #[arg(long)]
    pub exact_calibration: bool,
    /// Attitude (AHRS) rate in direct mode, Hz (over MAVLink the bridge asks for ATTITUDE at 50 Hz).
    #[arg(long, default_value_t = 100.0)]
    pub imu_rate_hz: f64,
    /// Altimeter rate in direct mode, Hz (over MAVLink DISTANCE_SENSOR is asked at 20 Hz).
    #[arg(long, default_value_t = 20.0)]
    pub alt_rate_hz: f64,
    /// Age of the attitude (and, over MAVLink, of everything the autopilot sends) when it is
    /// stamped, ms.
    #[arg(long, default_value_t = 0.0)]
    pub sensor_latency_ms: f64,
    /// Cut the autopilot's MAVLink stream for this long, ms, once every
    /// --link-outage-every-s (a loose connector, a radio fade): nothing it sends in that
    /// window reaches vouch, so frames in and just after it get a held or interpolated
    /// attitude and height. 0: never.
    #[arg(long, default_value_t = 0.0)]
    pub link_outage_ms: f64,
    /// Seconds from the start of one link outage to the next (--link-outage-ms); the first
    /// ends at this time.
    #[arg(long, default_value_t = 5.0)]
    pub link_outage_every_s: f64,
    /// Sample the sensor models directly instead of going through MAVLink bytes (the default
    /// runs the simulated autopilot and vouch's bridge over an in-process byte pipe).
    #[arg(long)]
    pub direct: bool,
    /// The simulated autopilot's firmware, whose rules take the poses: ardupilot-4.6 (posErr
    /// = ∛Σc²), ardupilot-4.8 (√Σc), px4-1.15 (per-axis variances).
    #[arg(long, default_value = "ardupilot-4.6", value_parser = vouch_sim::ekf_ingest::SimFirmware::parse)]
    pub autopilot: vouch_sim::ekf_ingest::SimFirmware,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub record: super::RecordArgs,
    /// Also write every delivered frame as a dataset `vouch eval --dataset DIR` reads (SUBVO
    /// layout: images/ named by capture time, gt1.csv with the true east/north in cm), plus
    /// camera_truth.json, the camera they were rendered with, which eval does not read: the
    /// dataset is evaluated as an uncalibrated one (e.g. its focal length estimated from the
    /// sequence). DIR/images must be empty or absent.
    #[arg(long, value_name = "DIR")]
    pub frames_out: Option<PathBuf>,
}

impl SimArgs {
    /// The command line's defaults for `mission` and `seed`, writing to `out` (for programs and
    /// tests that fly many flights).
    pub fn with_defaults(mission: &str, seed: u64, out: PathBuf) -> Self {
        Self {
            mission: mission.into(),
            texture: None,
            texture_m_per_px: 0.05,
            floor_tiles_m: 0.0,
            detector: None,
            model: None,
            lighting: Lighting::Noon,
            snr_db: None,
            blur_px: 0.0,
            exposure_steps: false,
            dropped_fraction: 0.0,
            turbidity_per_m: 0.0,
            caustics: 0.0,
            rock_deg: 0.0,
            seed,
            out,
            config: None,
            fps: 4.0,
            gust_m_s2: 0.3,
            exact_calibration: false,
            imu_rate_hz: 100.0,
            alt_rate_hz: 20.0,
            sensor_latency_ms: 0.0,
            link_outage_ms: 0.0,
            link_outage_every_s: 5.0,
            direct: false,
            autopilot: vouch_sim::ekf_ingest::SimFirmware::default(),
            json: true,
            record: super::RecordArgs {
                record: None,
                record_image_every: 1,
                record_format: crate::flightlog::ImageFormat::Png,
            },
            frames_out: None,
        }
    }
}

/// Builds the settings from the arguments.
///
/// # Errors
/// Bad arguments or config.
pub fn settings(a: &SimArgs) -> Result<SimSettings, CliError> {
    let mut cfg = match &a.config {
        Some(p) => Config::load(p).map_err(|e| CliError::usage(e.to_string()))?,
        None => Config::default(),
    };
    if cfg.focal_px().is_none() {
        cfg.camera.focal_px = Some(1109.0);
    }
    if cfg.camera.width_px == 0 || cfg.camera.height_px == 0 {
        cfg.camera.width_px = 1920;
        cfg.camera.height_px = 1080;
    }
    super::apply_overrides(&mut cfg, a.detector, a.model);
    let mission = Mission::from_arg(&a.mission).map_err(|e| CliError::usage(e.to_string()))?;
    if a.rock_deg > 0.0 && mission.vehicle != vouch_sim::VehicleKind::Crawler {
        return Err(CliError::usage(format!(
            "--rock-deg is a crawler's rocking on its tracks: mission {} is flown by a multicopter (vehicle = \"crawler\" in the mission file)",
            mission.name
        )));
    }
    let lighting = a.lighting;
    for (flag, v, lo, hi, unit) in [
        ("--texture-m-per-px", a.texture_m_per_px, 1e-4, 100.0, " m"),
        ("--fps", a.fps, 0.01, crate::sitl::MAX_FPS, " Hz"),
        ("--imu-rate-hz", a.imu_rate_hz, 0.1, 10_000.0, " Hz"),
        ("--alt-rate-hz", a.alt_rate_hz, 0.1, 10_000.0, " Hz"),
        (
            "--sensor-latency-ms",
            a.sensor_latency_ms,
            0.0,
            10_000.0,
            " ms",
        ),
        ("--link-outage-ms", a.link_outage_ms, 0.0, 10_000.0, " ms"),
        (
            "--link-outage-every-s",
            a.link_outage_every_s,
            0.1,
            3600.0,
            " s",
        ),
        ("--blur-px", a.blur_px, 0.0, 50.0, " px"),
        ("--dropped-fraction", a.dropped_fraction, 0.0, 0.5, ""),
        ("--turbidity-per-m", a.turbidity_per_m, 0.0, 20.0, " per m"),
        ("--caustics", a.caustics, 0.0, 1.0, ""),
        ("--rock-deg", a.rock_deg, 0.0, 10.0, "°"),
        ("--gust-m-s2", a.gust_m_s2, 0.0, 50.0, " m/s²"),
        ("--snr-db", a.snr_db.unwrap_or(20.0), -20.0, 120.0, " dB"),
    ] {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(CliError::usage(format!(
                "{flag} must be between {lo} and {hi}{unit}, got {v}"
            )));
        }
    }
    if a.link_outage_ms > 0.0 {
        if a.direct {
            return Err(CliError::usage(
                "--link-outage-ms cuts the MAVLink stream: --direct has none".to_string(),
            ));
        }
        if a.link_outage_ms >= a.link_outage_every_s * 1000.0 {
            return Err(CliError::usage(format!(
                "--link-outage-ms ({} ms) must be shorter than --link-outage-every-s ({} s)",
                a.link_outage_ms, a.link_outage_every_s
            )));
        }
    }
    if !(a.floor_tiles_m == 0.0 || (0.005..=1.0).contains(&a.floor_tiles_m)) {
        return Err(CliError::usage(format!(
            "--floor-tiles-m must be 0 (none) or between 0.005 and 1 m, got {}",
            a.floor_tiles_m
        )));
    }
    let texture = match &a.texture {
        Some(_) if a.floor_tiles_m > 0.0 => {
            return Err(CliError::usage(
                "--floor-tiles-m and --texture both choose the ground: give one".to_string(),
            ))
        }
        Some(p) => TextureSpec::File {
            path: p.clone(),
            m_per_px: a.texture_m_per_px,
        },
        None if a.floor_tiles_m > 0.0 => TextureSpec::Tiles {
            seed: a.seed,
            size_px: 4096,
            m_per_px: a.texture_m_per_px,
            tile_m: a.floor_tiles_m,
        },
        None => TextureSpec::Procedural {
            seed: a.seed,
            size_px: 4096,
            m_per_px: a.texture_m_per_px,
        },
    };
    let u = cfg.uncertainty_model();
    Ok(SimSettings {
        mission,
        texture,
        conditions: ImageConditions {
            lighting,
            snr_db: a.snr_db,
            blur_px: a.blur_px,
            exposure_steps: a.exposure_steps,
            dropped_fraction: a.dropped_fraction,
            exposure_gain: 1.0,
            turbidity_per_m: a.turbidity_per_m,
            caustics: a.caustics,
        },
        seed: a.seed,
        fps: a.fps,
        vehicle: VehicleParams {
            gust_sigma_m_s2: a.gust_m_s2.max(0.0),
            rock_sigma_deg: a.rock_deg,
            ..VehicleParams::default()
        },
        // the simulated sensors carry the noise the model states
        imu: ImuModel {
            u_roll_deg: u.sigmas.u_roll_rad.to_degrees(),
            u_pitch_deg: u.sigmas.u_pitch_rad.to_degrees(),
            u_yaw_deg: u.sigmas.u_yaw_rad.to_degrees(),
            rate_hz: a.imu_rate_hz,
            latency_us: (a.sensor_latency_ms.max(0.0) * 1000.0) as u64,
        },
        altimeter: AltimeterModel {
            u_m: u.sigmas.u_depth_m,
            rate_hz: a.alt_rate_hz,
            latency_us: (a.sensor_latency_ms.max(0.0) * 1000.0) as u64,
        },
        draw_calibration_error: !a.exact_calibration,
        config: cfg,
        link: if a.direct {
            sitl::SensorPath::Direct
        } else {
            sitl::SensorPath::Mavlink
        },
        autopilot: vouch_sim::ekf_ingest::IngestParams::defaults(a.autopilot),
        frames_out: a.frames_out.clone(),
        link_outage: (a.link_outage_ms > 0.0).then_some(sitl::LinkOutage {
            every_us: (a.link_outage_every_s * 1e6) as u64,
            len_us: (a.link_outage_ms * 1000.0) as u64,
        }),
    })
}

/// # Errors
/// Bad arguments, or the flight could not be simulated or written.
pub fn run(a: &SimArgs) -> Result<(), CliError> {
    let s = settings(a)?;
    let top = s
        .mission
        .waypoints
        .iter()
        .map(|w| w.speed_m_s)
        .fold(0.0, f64::max);
    if top > s.config.uncertainty.max_speed_m_s {
        // the gap σ of a vehicle that has not been tracked yet, and the forward pipeline's
        // refusal of implausible steps, both take that as the fastest the vehicle goes
        eprintln!(
            "sim: warning: the mission flies at up to {top} m/s, faster than \
             uncertainty.max_speed_m_s = {} m/s: raise it in the configuration",
            s.config.uncertainty.max_speed_m_s
        );
    }
    std::fs::create_dir_all(&a.out)
        .map_err(|e| CliError::failed(format!("cannot create {}: {e}", a.out.display())))?;
    let mut last_pct = usize::MAX;
    let mut progress = |done: usize, total: usize| {
        let pct = (done * 100).checked_div(total).unwrap_or(100);
        if pct / 10 != last_pct / 10 && !a.json {
            eprintln!("sim: {} frame {done}/{total} ({pct}%)", s.mission.name);
            last_pct = pct;
        }
    };
    let log = a.record.open(&s.config, true)?;
    let out = sitl::run_recorded(&s, &mut progress, log.as_ref().and_then(|l| l.handle()));
    let record = super::finish_record(log)?;
    let out = out.map_err(|e| CliError::failed(e.to_string()))?;
    let complete = out.mission_complete;
    let sum = sitl::summarize(&out);
    let k = s.config.uncertainty.coverage_k;
    let csv = a.out.join("trajectory.csv");
    crate::eval::record::write_trajectory_csv(&csv, &out.epochs)
        .map_err(|e| CliError::failed(e.to_string()))?;
    let title = format!(
        "vouch sim: {} | {} model | {} | seed {} | {}",
        s.mission.name,
        s.config.model.as_str(),
        s.config.frontend.detector.as_str(),
        s.seed,
        s.conditions.lighting.as_str()
    );
    let png = a.out.join("trajectory.png");
    crate::eval::plot::trajectory_png(
        &png,
        &out.epochs,
        k,
        &title,
        "time since VO start [s]",
        crate::eval::plot::TrackAxes::NORTH_EAST,
    )
    .map_err(|e| CliError::failed(format!("{}: {e}", png.display())))?;
    let t = &sum.track;
    let mut j = serde_json::to_value(&sum).map_err(|e| CliError::failed(e.to_string()))?;
    if let Some(m) = j.as_object_mut() {
        m.insert(
            "run".into(),
            json!({
                "mission": s.mission.name, "model": s.config.model.as_str(),
                "detector": s.config.frontend.detector.as_str(), "seed": s.seed,
                "lighting": s.conditions.lighting.as_str(), "snr_db": s.conditions.snr_db, "blur_px": s.conditions.blur_px, "exposure_steps": s.conditions.exposure_steps, "dropped_fraction": s.conditions.dropped_fraction,
                "turbidity_per_m": s.conditions.turbidity_per_m, "caustics": s.conditions.caustics, "floor_tiles_m": a.floor_tiles_m, "rock_deg": a.rock_deg,
                "fps": s.fps, "coverage_factor_k": k,
                "configured_focal_px": out.configured_focal_px, "true_focal_px": out.true_camera.focal_px,
                "true_principal_px": [out.true_camera.cx_px, out.true_camera.cy_px],
                "epochs": s.config.uncertainty.epochs,
                "link": s.link,
                "sensor_latency_ms": a.sensor_latency_ms,
                "link_outage_ms": a.link_outage_ms,
                "link_outage_every_s": a.link_outage_every_s,
            }),
        );
        m.insert(
            "ekf_ingest".into(),
            serde_json::to_value(&out.ekf).unwrap_or_default(),
        );
        m.insert(
            "mavlink".into(),
            serde_json::to_value(&out.bridge).unwrap_or_default(),
        );
        if let Some(r) = &record {
            m.insert("record".into(), serde_json::to_value(r).unwrap_or_default());
        }
        m.insert(
            "note".into(),
            json!({
                "accepted_by_ekf": "ArduPilot 4.7 EKF3 ingest rules (frame ids 20/12, covariance, <= 50 Hz, time order); the innovation gate is not modelled",
            }),
        );
    }
    let text = serde_json::to_string_pretty(&j).map_err(|e| CliError::failed(e.to_string()))?;
    let sj = a.out.join("summary.json");
    std::fs::write(&sj, &text).map_err(|e| CliError::failed(format!("{}: {e}", sj.display())))?;
    if a.json {
        println!("{text}");
    } else {
        println!(
            "{}: {} frames over {:.1} m; RMSE {:.3} m, max {:.3} m, final {:.3} m, length error {:+.2} %",
            s.mission.name, t.frames, t.distance_m, t.rmse_m, t.max_error_m, t.final_error_m, t.length_error_pct
        );
        println!(
            "stated uncertainty: final σ {:.3} / {:.3} m; coverage k1 {:.3} k2 {:.3} k3 {:.3} (honest 0.683/0.954/0.997); NEES {:.2} (honest 2)",
            t.final_sigma_n_m, t.final_sigma_e_m, t.coverage_k1, t.coverage_k2, t.coverage_k3, t.nees_mean
        );
        println!(
            "{:.1} ms per frame median, {:.1} p99; EKF3 ingest accepted {:.0} %; failed pairs {}",
            t.ms_per_frame_median,
            t.ms_per_frame_p99,
            100.0 * sum.accepted_by_ekf,
            sum.failed_pairs
        );
        let p = &sum.prior_phase;
        if p.corrected + p.refused > 0 {
            println!(
                "motion prior corrected by phase correlation on {} frames (refused on {}: the prior kept)",
                p.corrected, p.refused
            );
        }
        if !sum.paths.is_empty() {
            let list: Vec<String> = sum.paths.iter().map(|(p, n)| format!("{n} {p}")).collect();
            let gain = if sum.gain_matched > 0 {
                format!(
                    "; the earlier frame's grey levels matched to the later one's before {} KLT passes (exposure changes)",
                    sum.gain_matched
                )
            } else {
                String::new()
            };
            println!("pairs by path: {}{gain}", list.join(", "));
        }
        let g = &sum.gaps;
        if sum.failed_pairs > 0 {
            println!(
                "gaps: {} bridged ({} frames, longest {:.2} s); frames without an estimate predicted from the autopilot's velocity {}, from VO's last velocity {}, held {}",
                g.bridged, g.frames_bridged, g.longest_bridge_s, g.predicted_link_velocity, g.predicted_last_velocity, g.held
            );
        }
        if !sum.turns.is_empty() {
            let list: Vec<String> = sum
                .turns
                .iter()
                .map(|t| format!("{:+.1}° as {:+.1}°", t.true_deg, t.vo_deg))
                .collect();
            let worst = sum
                .turns
                .iter()
                .map(|t| t.error_per_90_deg)
                .fold(0.0, f64::max);
            println!(
                "turns (VO's own heading): {}; worst error {worst:.2}° per 90°",
                list.join(", ")
            );
        }
        println!(
            "wrote {}, {}, {}",
            csv.display(),
            sj.display(),
            png.display()
        );
    }
    if !complete {
        return Err(CliError::failed(format!(
            "the mission was not finished: cut at {} s of simulated time (the results are of the part flown)",
            crate::sitl::MAX_MISSION_US / 1_000_000
        )));
    }
    Ok(())
}
