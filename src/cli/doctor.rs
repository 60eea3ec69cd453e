//! `vouch doctor`: checks an autopilot's setup for taking vouch's poses, live on its link or
//! from a telemetry log, and prints each problem with its fix for the firmware found.

use super::CliError;
use crate::config::Config;
use crate::doctor::checks::version_text;
use crate::doctor::live::LiveSession;
use crate::doctor::{check, Latency, Observations, Problem, Severity, VouchSide};
use crate::mavlink::COMPONENT_ID;
use clap::Args;
use serde_json::json;
use std::path::{Path, PathBuf};
use vouch_hal::clock::monotonic_us;
use vouch_hal::link::{LinkSpec, ReconnectingLink};
use vouch_hal::mavio::{MavDecoder, MavEncoder, TlogReader};

pub const LONG_ABOUT: &str = "\
Check the autopilot's setup for vouch's poses (parameters, streams, firmware), live or from a log.

It finds the autopilot (its first HEARTBEAT as an autopilot), its firmware and version
(AUTOPILOT_VERSION, else its version banner), its parameters and the rate of each stream, and
checks them against what vouch needs, with the fix for that firmware:

  ArduPilot: VISO_TYPE 1 (MAVLink), EK3_SRC1_POSXY 6 (ExternalNav), EK3_SRC1_VELXY/VELZ 0 (vouch
  sends no velocity), EK3_SRC1_POSZ 1 (barometer / depth), EK3_SRC1_YAW 1 (compass: vouch echoes
  the autopilot's attitude), AHRS_EKF_TYPE 3, EK3_ENABLE 1, GPS_TYPE / GPS1_TYPE 0 for
  GNSS-denied use, VISO_POS_M_NSE (a floor on vouch's σ), VISO_DELAY_MS (vouch's latency),
  VISO_QUAL_MIN, VISO_POS_X/Y/Z, a downward rangefinder and its DISTANCE_SENSOR stream, the
  ATTITUDE rate, the EKF origin, how this release reads ODOMETRY's covariance.
  PX4: EKF2_EV_CTRL (or EKF2_AID_MASK before 1.14), EKF2_EV_DELAY, EKF2_EV_NOISE_MD,
  EKF2_EVP_NOISE, EKF2_EV_QMIN, EKF2_HGT_REF, EKF2_GPS_CTRL, the streams and the origin.

Live, it sends what vouch's bridge sends (HEARTBEAT from component 197, SET_MESSAGE_INTERVAL for
ATTITUDE, DISTANCE_SENSOR and GLOBAL_POSITION_INT) and asks for AUTOPILOT_VERSION, the parameter
list and GPS_GLOBAL_ORIGIN; it listens for --duration-s, or less once every parameter arrived
and 5 s of streams were heard. Progress goes to stderr.

The parameter files in configs/params/ hold the values it wants.

Exit status: 0 no problem of severity error; 1 at least one error (the poses would not be
used, or no autopilot HEARTBEAT was heard); 2 the check could not be made (bad arguments, a
file or device that cannot be opened, a file with no MAVLink messages in it).";

pub const EXAMPLES: &str = "\
Examples:
  vouch doctor --tlog ../shared/data/tlogs/ardusub_small.tlog
  vouch doctor --link udpin:0.0.0.0:14550 --duration-s 15
  vouch doctor --link serial:/dev/ttyAMA0:921600 --config configs/companion/ardupilot-serial.toml --json";

#[derive(Args, Debug)]
#[command(long_about = LONG_ABOUT, after_help = EXAMPLES)]
pub struct DoctorArgs {
    /// The autopilot's link: serial:DEV:BAUD, udpin:HOST:PORT, udpout:HOST:PORT,
    /// tcpout:HOST:PORT.
    #[arg(long, conflicts_with = "tlog", required_unless_present = "tlog")]
    pub link: Option<String>,
    /// A telemetry log (tlog: 8-byte time stamp + MAVLink frame per record) to check instead.
    #[arg(long)]
    pub tlog: Option<PathBuf>,
    /// How long to listen on a live link, s (less once everything arrived).
    #[arg(long, default_value_t = 10.0)]
    pub duration_s: f64,
    /// vouch's configuration (companion.output, .link, .signing_key, .origin,
    /// .ekf_covariance, .rangefinder…); default: the built-in defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// vouch's capture → send latency, ms (for VISO_DELAY_MS / EKF2_EV_DELAY).
    #[arg(long)]
    pub latency_ms: Option<f64>,
    /// A `vouch run --out DIR` summary.json to take vouch's latency from.
    #[arg(long, conflicts_with = "latency_ms")]
    pub summary: Option<PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// What was read: the observations and how they were obtained.
struct Heard {
    obs: Observations,
    source: String,
    live: bool,
    bad_frames: u64,
    /// The last link error, if no autopilot was heard.
    link_error: Option<String>,
}

/// # Errors
/// Usage (exit 2): bad arguments, unreadable files, a file with no MAVLink; exit 1 when a
/// problem of severity error was found.
pub fn run(a: &DoctorArgs) -> Result<(), CliError> {
    if !(a.duration_s.is_finite() && (0.5..=3600.0).contains(&a.duration_s)) {
        return Err(CliError::usage(format!(
            "--duration-s must be between 0.5 and 3600 s, got {}",
            a.duration_s
        )));
    }
    let mut vs = vouch_side(a)?;
    let ids = autopilot_ids(a)?;
    let heard = match (&a.tlog, &a.link) {
        (Some(p), _) => from_tlog(p, ids)?,
        (None, Some(l)) => live(l, a.duration_s, ids)?,
        (None, None) => return Err(CliError::usage("give --link LINK or --tlog FILE")),
    };
    vs.source = heard.source.clone();
    vs.live = heard.live;
    let mut problems = check(&heard.obs, &vs);
    if let (Some(e), true) = (&heard.link_error, heard.obs.autopilot().is_none()) {
        if let Some(p) = problems.first_mut() {
            p.why = format!("{} (link: {e})", p.why);
        }
    }
    if a.json {
        let j = report_json(&heard, &vs, &problems);
        println!("{}", serde_json::to_string_pretty(&j).unwrap_or_default());
    } else {
        print_text(&heard, &vs, &problems);
    }
    if problems.iter().any(|p| p.severity == Severity::Error) {
        Err(CliError {
            msg: String::new(),
            code: 1,
        })
    } else {
        Ok(())
    }
}

/// The autopilot's ids from the configuration, if set there.
fn autopilot_ids(a: &DoctorArgs) -> Result<Option<(u8, u8)>, CliError> {
    let Some(p) = &a.config else { return Ok(None) };
    let cfg = load_config(p)?;
    Ok(cfg
        .companion
        .autopilot_system_id
        .map(|s| (s, cfg.companion.autopilot_component_id.unwrap_or(1))))
}

/// The configuration at `p`.
fn load_config(p: &Path) -> Result<Config, CliError> {
    Config::load(p).map_err(|e| CliError::usage(e.to_string()))
}

/// vouch's side: configuration, latency, the link's baud.
fn vouch_side(a: &DoctorArgs) -> Result<VouchSide, CliError> {
    let cfg = match &a.config {
        Some(p) => load_config(p)?,
        None => Config::default(),
    };
    let c = &cfg.companion;
    // the baud of vouch's link: the one checked live, else the configured one
    let link = a
        .link
        .clone()
        .or_else(|| a.config.as_ref().map(|_| c.link.clone()));
    let serial_baud = link
        .and_then(|l| LinkSpec::parse(&l).ok())
        .and_then(|s| match s {
            LinkSpec::Serial { baud, .. } => Some(baud),
            _ => None,
        });
    Ok(VouchSide {
        source: String::new(),
        live: false,
        output: c.output,
        covariance: c.ekf_covariance,
        origin: c.origin,
        latency: latency(a)?,
        serial_baud,
        signed: c.signing_key.is_some(),
        rangefinder_component: c.rangefinder_component_id,
        own_rangefinder: c.rangefinder.clone(),
    })
}

/// vouch's latency: `--latency-ms`, a run summary's, or the default.
fn latency(a: &DoctorArgs) -> Result<Latency, CliError> {
    if let Some(ms) = a.latency_ms {
        if !(ms.is_finite() && (0.0..=250.0).contains(&ms)) {
            return Err(CliError::usage(format!(
                "--latency-ms must be between 0 and 250 ms, got {ms}"
            )));
        }
        return Ok(Latency {
            ms,
            source: "--latency-ms".into(),
        });
    }
    let Some(p) = &a.summary else {
        return Ok(Latency::default());
    };
    let text = std::fs::read_to_string(p)
        .map_err(|e| CliError::usage(format!("summary {}: {e}", p.display())))?;
    let j: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| CliError::usage(format!("summary {}: not JSON: {e}", p.display())))?;
    let b = &j["bridge_role"];
    let ok = |v: &serde_json::Value| v.as_f64().filter(|x| x.is_finite() && *x >= 0.0);
    if let Some(ms) = ok(&b["viso_delay_ms"]) {
        return Ok(Latency {
            ms,
            source: format!("{}: bridge_role.viso_delay_ms", p.display()),
        });
    }
    if let Some(ms) = ok(&b["e2e_latency_ms_p50"]).filter(|x| *x > 0.0) {
        return Ok(Latency {
            ms,
            source: format!(
                "{}: bridge_role.e2e_latency_ms_p50, the median (the summary has no \
                 viso_delay_ms; the minimum VISO_DELAY_MS wants is lower)",
                p.display()
            ),
        });
    }
    let d = Latency::default();
    Ok(Latency {
        source: format!("{} has no bridge_role latency: {}", p.display(), d.source),
        ..d
    })
}

fn from_tlog(p: &Path, ids: Option<(u8, u8)>) -> Result<Heard, CliError> {
    let f = std::fs::File::open(p)
        .map_err(|e| CliError::usage(format!("tlog {}: {e}", p.display())))?;
    let bytes = f.metadata().map(|m| m.len()).unwrap_or(0);
    let mut reader = TlogReader::new(std::io::BufReader::new(f));
    let mut obs = Observations::with_autopilot(ids);
    for r in reader.by_ref() {
        obs.add(r.t_us, &r.header, &r.message);
    }
    let st = reader.stats;
    if st.records == 0 {
        return Err(CliError::usage(format!(
            "{}: no MAVLink messages in {bytes} bytes ({} bad frames, {} bytes skipped): is it a \
             tlog?",
            p.display(),
            st.bad_frames,
            st.skipped_bytes
        )));
    }
    Ok(Heard {
        obs,
        source: p.display().to_string(),
        live: false,
        bad_frames: st.bad_frames,
        link_error: None,
    })
}

/// Listens on `link` for up to `duration_s`, saying what vouch's bridge says.
fn live(link: &str, duration_s: f64, ids: Option<(u8, u8)>) -> Result<Heard, CliError> {
    let spec = LinkSpec::parse(link).map_err(|e| CliError::usage(e.to_string()))?;
    let l =
        ReconnectingLink::open(spec).map_err(|e| CliError::usage(format!("link {link}: {e}")))?;
    let mut dec = MavDecoder::new(l.clone());
    let mut tx = l.clone();
    let mut enc = MavEncoder::new(1, COMPONENT_ID);
    let mut session = LiveSession::new();
    let mut obs = Observations::with_autopilot(ids);
    let start = monotonic_us();
    let end = start.saturating_add((duration_s * 1e6) as u64);
    let mut next_progress = start + 1_000_000;
    let mut send_errors = 0u64;
    loop {
        while let Some((h, m)) = dec.poll() {
            obs.add(monotonic_us(), &h, &m);
        }
        let now = monotonic_us();
        enc.system_id = LiveSession::system_id(&obs);
        for m in session.due(now, &obs) {
            if enc.encode(&m, &mut tx).is_err() {
                send_errors += 1;
            }
        }
        if now >= next_progress {
            next_progress = now + 1_000_000;
            eprintln!("vouch doctor: {}", LiveSession::progress(&obs));
        }
        if LiveSession::done(&obs) || now >= end {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    eprintln!("vouch doctor: {}", LiveSession::progress(&obs));
    let mut link_error = dec.last_io_error.clone().or(l.stats().last_error);
    if send_errors > 0 && link_error.is_none() {
        link_error = Some(format!("{send_errors} messages could not be sent"));
    }
    Ok(Heard {
        obs,
        source: link.to_string(),
        live: true,
        bad_frames: dec.bad_frames,
        link_error,
    })
}

/// "ArduPilot (ArduSub) 4.1.1-beta, submarine"
fn firmware_line(h: &Heard) -> String {
    let Some(ap) = h.obs.autopilot() else {
        return "no autopilot".into();
    };
    let name = match (ap.family, ap.vehicle.ardupilot_firmware()) {
        (crate::mavlink::firmware::Family::ArduPilot, Some(n)) => format!("ArduPilot ({n})"),
        (f, _) => f.name().to_string(),
    };
    let v = version_text(&h.obs).unwrap_or_else(|| "version not reported".into());
    format!(
        "{name} {v}, {}, system {} component {}",
        ap.vehicle.name(),
        ap.system,
        ap.component
    )
}

fn print_text(h: &Heard, vs: &VouchSide, problems: &[Problem]) {
    let o = &h.obs;
    println!(
        "{} — {}: {:.1} s, {} messages, {} bad frames",
        firmware_line(h),
        h.source,
        o.duration_s(),
        o.messages,
        h.bad_frames
    );
    let others: Vec<String> = o
        .others()
        .iter()
        .map(|((s, c), _, t)| format!("{s}/{c} {}", crate::doctor::mav_type_name(*t)))
        .collect();
    if !others.is_empty() {
        println!("also heard: {}", others.join(", "));
    }
    if let Some(s) = o.autopilot_sender() {
        println!("streams from the autopilot (count, rate):");
        for (name, st) in &s.streams {
            println!("  {name:<28} {:>7} {:>7.1} Hz", st.count, st.rate_hz());
        }
        let count = s.param_count.map_or(String::new(), |n| format!(" of {n}"));
        println!("parameters: {}{count}", s.params.len());
    }
    println!(
        "vouch's latency: {:.1} ms ({})",
        vs.latency.ms, vs.latency.source
    );
    let n = |s: Severity| problems.iter().filter(|p| p.severity == s).count();
    println!(
        "\nproblems: {} errors, {} warnings, {} info",
        n(Severity::Error),
        n(Severity::Warning),
        n(Severity::Info)
    );
    for p in problems {
        println!("{p}");
    }
}

fn report_json(h: &Heard, vs: &VouchSide, problems: &[Problem]) -> serde_json::Value {
    let o = &h.obs;
    let ap = o.autopilot();
    let s = o.autopilot_sender();
    let streams: Vec<serde_json::Value> = s
        .map(|s| {
            s.streams
                .iter()
                .map(|(name, st)| {
                    json!({
                        "name": name,
                        "count": st.count,
                        "rate_hz": (st.rate_hz() * 100.0).round() / 100.0,
                    })
                })
                .collect()
        })
        .unwrap_or_default();
    let others: Vec<serde_json::Value> = o
        .others()
        .iter()
        .map(|((sys, comp), _, t)| {
            json!({"system": sys, "component": comp, "type": crate::doctor::mav_type_name(*t)})
        })
        .collect();
    let n = |sev: Severity| problems.iter().filter(|p| p.severity == sev).count();
    json!({
        "firmware": ap.map_or("unknown", |a| a.family.name()),
        "firmware_name": ap.and_then(|a| match a.family {
            crate::mavlink::firmware::Family::ArduPilot => a.vehicle.ardupilot_firmware(),
            _ => None,
        }),
        "version": o.version().map(|(v, _)| v.to_string()),
        "version_source": o.version().map(|(_, src)| match src {
            crate::doctor::observe::VersionSource::AutopilotVersion => "AUTOPILOT_VERSION",
            crate::doctor::observe::VersionSource::Statustext => "STATUSTEXT",
        }),
        "vehicle": ap.map(|a| a.vehicle.name()),
        "autopilot": ap.map(|a| json!({"system": a.system, "component": a.component})),
        "source": h.source,
        "live": h.live,
        "duration_s": (o.duration_s() * 10.0).round() / 10.0,
        "messages": o.messages,
        "bad_frames": h.bad_frames,
        "others": others,
        "streams": streams,
        "parameters_seen": s.map_or(0, |s| s.params.len()),
        "parameters_expected": s.and_then(|s| s.param_count),
        "latency_ms": vs.latency.ms,
        "latency_source": vs.latency.source,
        "errors": n(Severity::Error),
        "warnings": n(Severity::Warning),
        "problems": problems,
    })
}
