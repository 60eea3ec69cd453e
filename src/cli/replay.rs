//! `vouch replay`: reads a telemetry log (tlog: 8-byte big-endian µs time stamp + one MAVLink frame
//! per record), counts what it holds and what was corrupt, and feeds the messages through vouch's
//! bridge as if they had arrived live.

use super::CliError;
use crate::eval::metrics::Consistency;
use crate::mavlink::Bridge;
use crate::tracker::sensors::WithHeight;
use crate::tracker::{FrameStatus, FrameStep};
use clap::Args;
use mavlink::Message;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;
use vouch_hal::mavio::{ByteQueue, MavEncoder, TlogReader};

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["tlog", "mcap"])))]
pub struct ReplayArgs {
    /// The tlog file.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    /// A flight log vouch recorded (`--record FILE.mcap`): re-run the estimator on its frames
    /// and sensors with its configuration (or `--config`'s) and compare the poses.
    #[arg(long, conflicts_with_all = ["render", "frames", "texture"])]
    pub mcap: Option<PathBuf>,
    /// With `--mcap`: exit 1 unless the replay reproduces every recorded pose (within 1 mm).
    #[arg(long, requires = "mcap")]
    pub check: bool,
    #[command(flatten)]
    pub record: super::RecordArgs,
    /// Do not pace the replay at the log's own rate (the summary is the same either way).
    #[arg(long)]
    pub as_fast_as_possible: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Render the frames of a downward camera along the logged track (LOCAL_POSITION_NED) and
    /// attitude over a flat textured floor, and run VO on them: the estimate against the log's
    /// own track.
    #[arg(long, conflicts_with = "frames")]
    pub render: bool,
    /// Frames of the log's camera (a folder of images, in name order, `--fps` apart from the
    /// log's start): VO on them, against the logged track.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Frame rate of rendered or given frames, Hz.
    #[arg(long, default_value_t = 5.0)]
    pub fps: f64,
    /// Camera height above the floor, m. The log has no rangefinder: this is both the rendered
    /// height and the one the estimator is told (so the scale is not tested by the replay).
    #[arg(long, default_value_t = 3.0)]
    pub height_m: f64,
    /// Configuration (camera, front end, uncertainty); default: 640×480 (or the frames' size),
    /// 60° field of view.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Floor texture image (default: procedural).
    #[arg(long)]
    pub texture: Option<PathBuf>,
    #[arg(long, default_value_t = 0.005)]
    pub texture_m_per_px: f64,
    /// Paced replay: a pause in the log longer than this is shortened to it, s (a log of two
    /// sessions does not sleep for the hours between them; the gaps are reported).
    #[arg(long, default_value_t = 2.0)]
    pub max_gap_s: f64,
}

/// Longest interpolation between two logged track samples, µs (a longer gap is no track).
const MAX_TRACK_GAP_US: u64 = 2_000_000;
/// A frame clock further behind the log than this jumps forward (a gap in the log), µs.
const MAX_FRAME_LAG_US: u64 = 5_000_000;

fn tlog_reader(
    path: &std::path::Path,
) -> Result<TlogReader<std::io::BufReader<std::fs::File>>, CliError> {
    let f = std::fs::File::open(path)
        .map_err(|e| CliError::failed(format!("tlog {}: {e}", path.display())))?;
    Ok(TlogReader::new(std::io::BufReader::new(f)))
}

/// A logged LOCAL_POSITION_NED sample on the log's clock.
#[derive(Clone, Copy)]
struct TrackSample {
    t_us: u64,
    ned: [f64; 3],
}

fn track_at(track: &[TrackSample], t: u64) -> Option<[f64; 3]> {
    let i = track.partition_point(|s| s.t_us <= t);
    if i == 0 || i >= track.len() {
        return None;
    }
    let (a, b) = (track[i - 1], track[i]);
    if b.t_us - a.t_us > MAX_TRACK_GAP_US {
        return None;
    }
    let f = (t - a.t_us) as f64 / (b.t_us - a.t_us).max(1) as f64;
    Some([0, 1, 2].map(|k| a.ned[k] + f * (b.ned[k] - a.ned[k])))
}

/// VO over the replayed log.
struct ReplayVo {
    step: FrameStep,
    renderer: Option<(vouch_sim::Renderer, vouch_sim::CameraModel)>,
    files: Vec<PathBuf>,
    /// A wide (16-bit) frame's gain, held along the folder.
    gain: vouch_hal::image::WideGain,
    period_us: u64,
    next_us: u64,
    seq: u64,
    start_ne: Option<[f64; 2]>,
    img: opencv::core::Mat,
    height_m: f64,
    errs: Vec<f64>,
    consistency: Consistency,
    /// Rendered frames skipped for want of a logged attitude to render them with.
    stale_render: u64,
    /// `--record`: the flight log.
    log: Option<crate::flightlog::FlightLog>,
}

/// # Errors
/// Missing or unreadable file.
pub fn run(a: &ReplayArgs) -> Result<(), CliError> {
    if !(a.max_gap_s.is_finite() && (0.0..=3600.0).contains(&a.max_gap_s)) {
        return Err(CliError::usage(format!(
            "--max-gap-s must be between 0 and 3600 s, got {}",
            a.max_gap_s
        )));
    }
    if a.record.record.is_some() && a.mcap.is_none() && !a.render && a.frames.is_none() {
        return Err(CliError::usage(
            "--record with --tlog needs --render or --frames: a flight log records the frames VO ran on",
        ));
    }
    if let Some(m) = &a.mcap {
        return super::replay_mcap::run(m, a.config.as_deref(), a.check, a.json, &a.record);
    }
    let Some(tlog) = a.tlog.as_deref() else {
        return Err(CliError::usage("give --tlog FILE or --mcap FILE"));
    };
    let bytes = std::fs::metadata(tlog)
        .map_err(|e| CliError::failed(format!("tlog {}: {e}", tlog.display())))?
        .len();
    let mut vo = if a.render || a.frames.is_some() {
        // a first pass over the log for the track the frames are taken along
        let mut track = Vec::new();
        let mut t0 = None;
        for r in tlog_reader(tlog)? {
            t0.get_or_insert(r.t_us);
            if let mavlink::dialects::ardupilotmega::MavMessage::LOCAL_POSITION_NED(p) = &r.message
            {
                track.push(TrackSample {
                    t_us: r.t_us,
                    ned: [f64::from(p.x), f64::from(p.y), f64::from(p.z)],
                });
            }
        }
        Some((
            replay_vo(a, &track, t0.unwrap_or(0))?,
            track,
            t0.unwrap_or(0),
        ))
    } else {
        None
    };
    let mut counts: BTreeMap<&'static str, u64> = BTreeMap::new();
    // feed everything through the bridge on the log's own clock, streaming the log
    let (rx, tx) = (ByteQueue::default(), ByteQueue::default());
    let mut feed = rx.clone();
    let mut bridge = Bridge::new(rx, tx);
    let started = std::time::Instant::now();
    let mut attitude_ok = 0u64;
    // from the autopilot's first HEARTBEAT on (before it, nothing is trusted)
    let (mut locked_records, mut locked_attitude_ok) = (0u64, 0u64);
    let mut reencode_errors = 0u64;
    let max_gap_us = (a.max_gap_s * 1e6) as u64;
    let (mut t0, mut last_t, mut skipped_us) = (None, 0u64, 0u64);
    let mut reader = tlog_reader(tlog)?;
    for r in reader.by_ref() {
        *counts.entry(r.message.message_name()).or_default() += 1;
        let t0 = *t0.get_or_insert(r.t_us);
        let t = r.t_us.saturating_sub(t0);
        if !a.as_fast_as_possible {
            // a long pause in the log is shortened to --max-gap-s
            skipped_us += t.saturating_sub(last_t).saturating_sub(max_gap_us);
            let due = std::time::Duration::from_micros(t.saturating_sub(skipped_us));
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        last_t = last_t.max(t);
        let mut enc = MavEncoder::new(r.header.system_id as u8, r.header.component_id);
        if let Err(e) = enc.encode(&r.message, &mut feed) {
            reencode_errors += 1;
            tracing::warn!(
                "replay: message {} not re-encoded: {e}",
                r.message.message_name()
            );
        }
        bridge.receive(t);
        let has_attitude = bridge.attitude_at(t).is_ok();
        attitude_ok += u64::from(has_attitude);
        if bridge.target().is_some() {
            locked_records += 1;
            locked_attitude_ok += u64::from(has_attitude);
        }
        if let Some((v, track, log_t0)) = vo.as_mut() {
            // across a gap in the log the frame clock jumps forward (no frames there)
            if v.next_us + MAX_FRAME_LAG_US < t {
                let behind = t - MAX_FRAME_LAG_US - v.next_us;
                let n = behind / v.period_us;
                v.next_us += n * v.period_us;
                v.seq += n;
            }
            // a frame is processed once the log is 200 ms past it (attitude on both sides)
            while v.next_us + 200_000 <= t {
                v.frame(&bridge, track, *log_t0)?;
            }
        }
    }
    let st = reader.stats.clone();
    if st.records == 0 {
        return Err(CliError::failed(format!(
            "{}: no MAVLink records in {bytes} bytes ({} bad frames, {} bytes skipped): is it a tlog?",
            tlog.display(),
            st.bad_frames,
            st.skipped_bytes
        )));
    }
    let records = st.records;
    let vo_json = match vo {
        Some((mut v, _, _)) => {
            let record = super::finish_record(v.log.take())?;
            let mut j = v.summary();
            if let (Some(m), Some(r)) = (j.as_object_mut(), record) {
                m.insert("record".into(), serde_json::to_value(r).unwrap_or_default());
            }
            Some(j)
        }
        None => None,
    };
    let duration_s = last_t as f64 * 1e-6;
    let j = json!({
        "tlog": tlog.display().to_string(),
        "bytes": bytes,
        "messages": st.records,
        "bad_frames": st.bad_frames,
        "skipped_bytes": st.skipped_bytes,
        "bad_timestamps": st.bad_timestamps,
        "gaps": st.gaps,
        "longest_gap_s": st.longest_gap_us as f64 * 1e-6,
        "time_steps_back": st.steps_back,
        "largest_step_back_s": st.largest_step_back_us as f64 * 1e-6,
        "paced_time_skipped_s": skipped_us as f64 * 1e-6,
        "duration_s": duration_s,
        "counts": counts,
        "bridge": bridge.stats,
        "attitude_available_fraction": attitude_ok as f64 / records as f64,
        "autopilot": bridge.target().map(|(s, c)| json!({"system_id": s, "component_id": c})),
        "attitude_available_fraction_after_lock": if locked_records > 0 { locked_attitude_ok as f64 / locked_records as f64 } else { f64::NAN },
        "reencode_errors": reencode_errors,
        "vo": vo_json,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&j).unwrap_or_default());
    } else {
        println!(
            "{}: {} messages over {duration_s:.1} s, {} bad frames, {} bytes skipped",
            tlog.display(),
            st.records,
            st.bad_frames,
            st.skipped_bytes
        );
        for (k, v) in &counts {
            println!("{v:>8} {k}");
        }
    }
    if st.steps_back > 0 {
        eprintln!(
            "note: the log's clock stepped back {} times (largest {:.1} s): the records after each step were moved on in time to continue from the one before",
            st.steps_back,
            st.largest_step_back_us as f64 * 1e-6
        );
    }
    Ok(())
}

fn replay_vo(a: &ReplayArgs, track: &[TrackSample], t0: u64) -> Result<ReplayVo, CliError> {
    if track.len() < 2 {
        return Err(CliError::failed(
            "the log has no LOCAL_POSITION_NED track to replay frames along",
        ));
    }
    if !(a.fps.is_finite() && a.fps > 0.0 && a.fps <= 1000.0) {
        return Err(CliError::usage(format!(
            "--fps must be in (0, 1000] Hz, got {}",
            a.fps
        )));
    }
    if !(a.height_m.is_finite() && a.height_m > 0.0 && a.height_m <= 1.0e4) {
        return Err(CliError::usage(format!(
            "--height-m must be in (0, 10000] m, got {}",
            a.height_m
        )));
    }
    if !(a.texture_m_per_px.is_finite() && (1e-4..=100.0).contains(&a.texture_m_per_px)) {
        return Err(CliError::usage(format!(
            "--texture-m-per-px must be between 0.0001 and 100 m, got {}",
            a.texture_m_per_px
        )));
    }
    let mut cfg = match &a.config {
        Some(p) => crate::config::Config::load(p).map_err(|e| CliError::usage(e.to_string()))?,
        None => crate::config::Config::default(),
    };
    let files = match &a.frames {
        Some(d) => vouch_hal::camera::list_images(d).map_err(|e| CliError::usage(e.to_string()))?,
        None => Vec::new(),
    };
    if cfg.camera.width_px == 0 || cfg.camera.height_px == 0 {
        (cfg.camera.width_px, cfg.camera.height_px) = match files.first() {
            Some(f) => {
                use opencv::prelude::MatTraitConst;
                let m = super::pair::read_image(f)?;
                (m.cols() as u32, m.rows() as u32)
            }
            None => (640, 480),
        };
    }
    if cfg.focal_px().is_none() {
        // a 60° horizontal field of view
        cfg.camera.focal_px = Some(f64::from(cfg.camera.width_px) / 2.0 / 30f64.to_radians().tan());
    }
    let (w, h) = (cfg.camera.width_px, cfg.camera.height_px);
    let ec = cfg
        .estimator(w, h)
        .map_err(|e| CliError::usage(e.to_string()))?;
    let renderer = if a.render {
        let tex = match &a.texture {
            Some(p) => vouch_sim::GroundTexture::from_file(p, a.texture_m_per_px),
            None => vouch_sim::GroundTexture::procedural(1, 4096, a.texture_m_per_px),
        }
        .map_err(|e| CliError::failed(e.to_string()))?;
        let cam = vouch_sim::CameraModel {
            focal_px: ec.intrinsics.focal_px,
            cx_px: ec.intrinsics.cx_px,
            cy_px: ec.intrinsics.cy_px,
            width_px: w as i32,
            height_px: h as i32,
            r_cam_to_body: ec.mount.r_cam_to_body,
        };
        Some((
            vouch_sim::Renderer::new(&tex).map_err(|e| CliError::failed(e.to_string()))?,
            cam,
        ))
    } else {
        None
    };
    let period_us = (1e6 / a.fps).round() as u64;
    let log = a.record.open(&cfg, true)?;
    Ok(ReplayVo {
        log,
        step: FrameStep::new(&cfg),
        renderer,
        files,
        gain: vouch_hal::image::WideGain::default(),
        period_us,
        // the first frame once the track has begun
        next_us: track[0].t_us.saturating_sub(t0) + period_us,
        seq: 0,
        start_ne: None,
        img: opencv::core::Mat::default(),
        height_m: a.height_m,
        errs: Vec::new(),
        consistency: Consistency::default(),
        stale_render: 0,
    })
}

impl ReplayVo {
    /// Renders or reads the frame due at `self.next_us` (log time since its start) and steps VO.
    fn frame(
        &mut self,
        bridge: &Bridge<ByteQueue, ByteQueue>,
        track: &[TrackSample],
        t0: u64,
    ) -> Result<(), CliError> {
        let t = self.next_us;
        self.next_us += self.period_us;
        let seq = self.seq;
        self.seq += 1;
        let Some(p) = track_at(track, t + t0) else {
            return Ok(());
        };
        // the vertical distance to the floor: the configured height (the log has no range)
        let sensors = WithHeight {
            source: bridge.rings(),
            height_m: self.height_m,
        };
        if let Some((r, cam)) = &self.renderer {
            // the floor is 'height' below the camera: the rendered scene is the logged track at
            // that height above a plane; the attitude the autopilot logged (none: no frame)
            let Ok(att) = bridge.attitude_at(t) else {
                self.step.interrupt();
                if let Some(r) = self.log.as_ref().and_then(|l| l.handle()) {
                    r.event(t, crate::flightlog::Event::Interrupt);
                }
                self.stale_render += 1;
                return Ok(());
            };
            let pos = nalgebra::Vector3::new(p[0], p[1], -self.height_m);
            r.render(&pos, &att.r_body_to_ned(), cam, &mut self.img)
                .map_err(|e| CliError::failed(e.to_string()))?;
        } else {
            let Some(f) = self.files.get(seq as usize) else {
                return Ok(());
            };
            self.img = super::pair::read_image_with(f, &mut self.gain)?;
        }
        let start = *self.start_ne.get_or_insert([p[0], p[1]]);
        let rep = self
            .step
            .on_frame(t, seq, t, &self.img, &sensors)
            .map_err(|e| CliError::failed(e.to_string()))?;
        if let Some(r) = self.log.as_ref().and_then(|l| l.handle()) {
            r.frame(t, seq, t, &self.img, &sensors, &rep);
        }
        if rep.status != FrameStatus::Updated {
            return Ok(());
        }
        let (dn, de) = (
            rep.pos_ne_m.x - (p[0] - start[0]),
            rep.pos_ne_m.y - (p[1] - start[1]),
        );
        self.errs.push(dn.hypot(de));
        self.consistency.add(
            dn,
            de,
            rep.cov.sigma_n_m(),
            rep.cov.sigma_e_m(),
            rep.cov.cov_ne_m2(),
        );
        Ok(())
    }

    fn summary(&self) -> serde_json::Value {
        let n = self.errs.len();
        let rmse = (self.errs.iter().map(|e| e * e).sum::<f64>() / n.max(1) as f64).sqrt();
        json!({
            "frames": self.seq,
            "poses": n,
            "no_estimate": self.step.counts().no_estimate,
            "stale_attitude": self.step.counts().stale_attitude + self.stale_render,
            "rmse_m": if n > 0 { rmse } else { f64::NAN },
            "final_error_m": self.errs.last().copied().unwrap_or(f64::NAN),
            "coverage_k2": self.consistency.coverage(2),
            "nees_mean": self.consistency.nees_mean(),
            "truth": "the log's LOCAL_POSITION_NED (the autopilot's own estimate), relative to its value at the first frame",
        })
    }
}
