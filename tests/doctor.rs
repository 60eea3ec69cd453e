//! `vouch doctor` on the real ArduSub log, on a copy of it with a downward rangefinder added, live
//! against an ArduPilot and a PX4 peer on UDP loopback, on bad input; and the shipped parameter
//! files against the doctor's table of wanted values.

mod common;

use mavlink::dialects::ardupilotmega::*;
use std::net::{SocketAddr, UdpSocket};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use vouch::doctor::wanted::{self, parse_param_file};
use vouch::doctor::{check, Observations, Severity, Vehicle, VouchSide};
use vouch::mavlink::firmware::{Family, Version};
use vouch_hal::mavio::{read_tlog, ByteQueue, MavDecoder, MavEncoder, MavHeader};

fn doctor(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vouch"))
        .arg("doctor")
        .args(args)
        .output()
        .expect("run vouch doctor")
}

fn json_of(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "not JSON ({e}): {}\nstderr: {}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    })
}

/// The problem about `name` (a parameter or a stream).
fn problem<'a>(j: &'a serde_json::Value, name: &str) -> Option<&'a serde_json::Value> {
    j["problems"]
        .as_array()
        .expect("problems")
        .iter()
        .find(|p| p["parameter"] == name || p["stream"] == name)
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("vouch-doctor-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("tmp dir");
    d.join(name)
}

#[test]
fn real_ardusub_log_names_its_problems() {
    let tlog = common::shared_data("tlogs/ardusub_small.tlog");
    let path = tlog.to_str().expect("path");
    let o = doctor(&["--tlog", path, "--json"]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let j = json_of(&o);
    assert_eq!(j["firmware"], "ArduPilot");
    assert_eq!(j["firmware_name"], "ArduSub");
    // flight_sw_version 67174784 = 0x04010180
    assert_eq!(j["version"], "4.1.1-beta");
    assert_eq!(j["version_source"], "AUTOPILOT_VERSION");
    assert_eq!(j["vehicle"], "submarine");
    assert_eq!(j["autopilot"]["system"], 1);
    assert_eq!(j["autopilot"]["component"], 1);
    assert_eq!(j["parameters_seen"], 887);
    assert_eq!(j["parameters_expected"], 887);
    let viso = problem(&j, "VISO_TYPE").expect("VISO_TYPE");
    assert_eq!(
        (viso["found"].as_f64(), viso["wanted"].as_str()),
        (Some(0.0), Some("1"))
    );
    assert_eq!(viso["severity"], "error");
    let posxy = problem(&j, "EK3_SRC1_POSXY").expect("EK3_SRC1_POSXY");
    assert_eq!(
        (posxy["found"].as_f64(), posxy["wanted"].as_str()),
        (Some(3.0), Some("6"))
    );
    assert_eq!(posxy["severity"], "error");
    // RNGFND1_TYPE 23 (Ping) facing down is configured, yet no DISTANCE_SENSOR arrives
    let ds = problem(&j, "DISTANCE_SENSOR").expect("DISTANCE_SENSOR");
    assert_eq!(ds["found"], "missing");
    assert_eq!(ds["severity"], "error");
    let why = ds["why"].as_str().expect("why");
    assert!(why.contains("RNGFND1_TYPE 23"), "{why}");
    // GPS_TYPE 14: a companion (1/220) feeds GPS_INPUT
    let gps = problem(&j, "GPS_TYPE").expect("GPS_TYPE");
    assert_eq!(gps["severity"], "warning");
    assert!(gps["why"].as_str().expect("why").contains("1/220"), "{gps}");
    // every number is a number: no NaN made it into the JSON
    for s in j["streams"].as_array().expect("streams") {
        assert!(s["rate_hz"].as_f64().is_some_and(f64::is_finite), "{s}");
    }
    let att = j["streams"]
        .as_array()
        .expect("streams")
        .iter()
        .find(|s| s["name"] == "ATTITUDE")
        .expect("ATTITUDE");
    let r = att["rate_hz"].as_f64().expect("rate");
    assert!((18.0..22.0).contains(&r), "ATTITUDE {r} Hz");
    // the text names them too
    let t = doctor(&["--tlog", path]);
    assert_eq!(t.status.code(), Some(1));
    let text = String::from_utf8_lossy(&t.stdout);
    assert!(
        text.contains("ArduPilot (ArduSub) 4.1.1-beta, submarine"),
        "{text}"
    );
    for line in [
        "error    VISO_TYPE = 0, wanted 1:",
        "error    EK3_SRC1_POSXY = 3, wanted 6:",
        "error    DISTANCE_SENSOR = missing",
    ] {
        assert!(text.contains(line), "'{line}' not in\n{text}");
    }
}

/// The real log with DISTANCE_SENSOR (down, from the autopilot, MAVLink 2) every 100 ms and a
/// PARAM_VALUE VISO_TYPE = 1 at its end.
fn log_with_rangefinder() -> std::path::PathBuf {
    let bytes = std::fs::read(common::shared_data("tlogs/ardusub_small.tlog")).expect("tlog");
    let (records, _) = read_tlog(&bytes);
    assert!(records.len() > 30_000);
    let mut enc = MavEncoder::new(1, 1);
    let mut out = Vec::new();
    let t0 = records[0].t_us;
    let mut next = t0;
    let mut boot_ms = 0u32;
    let mut added = 0;
    for r in &records {
        while next <= r.t_us {
            out.extend(next.to_be_bytes());
            enc.encode(
                &MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                    time_boot_ms: boot_ms,
                    min_distance: 20,
                    max_distance: 5000,
                    current_distance: 250 + (added % 50) as u16,
                    mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_ULTRASOUND,
                    orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                    ..Default::default()
                }),
                &mut out,
            )
            .expect("encode");
            added += 1;
            next += 100_000;
            boot_ms += 100;
        }
        out.extend(r.t_us.to_be_bytes());
        mavlink::write_v2_msg(&mut out, r.header, &r.message).expect("re-encode");
    }
    let last = records.last().expect("records").t_us + 1000;
    out.extend(last.to_be_bytes());
    enc.encode(
        &MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_id: "VISO_TYPE".into(),
            param_value: 1.0,
            param_count: 887,
            param_index: u16::MAX,
            param_type: MavParamType::MAV_PARAM_TYPE_INT8,
        }),
        &mut out,
    )
    .expect("encode");
    let p = tmp("with-rangefinder.tlog");
    std::fs::write(&p, out).expect("write");
    p
}

#[test]
fn a_log_with_a_downward_rangefinder_does_not_report_it_missing() {
    let p = log_with_rangefinder();
    let o = doctor(&["--tlog", p.to_str().expect("path"), "--json"]);
    let j = json_of(&o);
    assert!(problem(&j, "DISTANCE_SENSOR").is_none(), "{j:#}");
    assert!(problem(&j, "RNGFND1_TYPE").is_none(), "{j:#}");
    // VISO_TYPE 1 now; EK3_SRC1_POSXY is still 3
    assert!(problem(&j, "VISO_TYPE").is_none(), "{j:#}");
    assert_eq!(
        problem(&j, "EK3_SRC1_POSXY").expect("posxy")["severity"],
        "error"
    );
    assert_eq!(o.status.code(), Some(1));
    let ds = j["streams"]
        .as_array()
        .expect("streams")
        .iter()
        .find(|s| s["name"] == "DISTANCE_SENSOR")
        .expect("DISTANCE_SENSOR stream");
    let r = ds["rate_hz"].as_f64().expect("rate");
    assert!((9.0..11.0).contains(&r), "DISTANCE_SENSOR {r} Hz");
}

/// What a test peer heard from the doctor.
#[derive(Default, Debug)]
struct Heard {
    /// "HEARTBEAT 1/197", "PARAM_REQUEST_LIST", "MAV_CMD_REQUEST_MESSAGE 148", …
    said: Vec<String>,
}

/// An autopilot on UDP loopback: HEARTBEAT 1 Hz, ATTITUDE 50 Hz, DISTANCE_SENSOR (down) 10 Hz to
/// whoever spoke to it; answers PARAM_REQUEST_LIST / _READ from `params`, MAV_CMD_REQUEST_MESSAGE
/// 148 with AUTOPILOT_VERSION `version`, and acknowledges other commands.
struct Peer {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    heard: Arc<Mutex<Heard>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Peer {
    fn spawn(
        autopilot: MavAutopilot,
        mavtype: MavType,
        version: u32,
        params: Vec<(&'static str, f32)>,
    ) -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("bind");
        sock.set_read_timeout(Some(Duration::from_millis(2)))
            .expect("timeout");
        let addr = sock.local_addr().expect("addr");
        let stop = Arc::new(AtomicBool::new(false));
        let heard = Arc::new(Mutex::new(Heard::default()));
        let (s2, h2) = (stop.clone(), heard.clone());
        let thread = std::thread::spawn(move || {
            let mut enc = MavEncoder::new(1, 1);
            let inbox = ByteQueue::default();
            let mut feed = inbox.clone();
            let mut dec = MavDecoder::new(inbox);
            let mut client: Option<SocketAddr> = None;
            let start = Instant::now();
            let (mut next_hb, mut next_att, mut next_ds) = (0u64, 0u64, 0u64);
            let mut buf = vec![0u8; 65_536];
            let send = |enc: &mut MavEncoder, to: SocketAddr, m: &MavMessage| {
                let mut b = Vec::new();
                enc.encode(m, &mut b).expect("encode");
                let _ = sock.send_to(&b, to);
            };
            while !s2.load(Ordering::SeqCst) {
                if let Ok((n, from)) = sock.recv_from(&mut buf) {
                    client = Some(from);
                    std::io::Write::write_all(&mut feed, &buf[..n]).expect("queue");
                }
                let Some(to) = client else { continue };
                while let Some((h, m)) = dec.poll() {
                    let said = |s: String| h2.lock().expect("lock").said.push(s);
                    match m {
                        MavMessage::HEARTBEAT(_) => {
                            said(format!("HEARTBEAT {}/{}", h.system_id, h.component_id))
                        }
                        MavMessage::PARAM_REQUEST_LIST(_) => {
                            said("PARAM_REQUEST_LIST".into());
                            for i in 0..params.len() {
                                send(&mut enc, to, &param_value(&params, i));
                            }
                        }
                        MavMessage::PARAM_REQUEST_READ(r) => {
                            said(format!("PARAM_REQUEST_READ {}", r.param_index));
                            if let Ok(i) = usize::try_from(r.param_index) {
                                if i < params.len() {
                                    send(&mut enc, to, &param_value(&params, i));
                                }
                            }
                        }
                        MavMessage::COMMAND_LONG(c) => {
                            said(format!("{:?} {}", c.command, c.param1));
                            if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE && c.param1 == 148.0 {
                                send(
                                    &mut enc,
                                    to,
                                    &MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                                        flight_sw_version: version,
                                        ..Default::default()
                                    }),
                                );
                            }
                            send(
                                &mut enc,
                                to,
                                &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                                    command: c.command,
                                    result: MavResult::MAV_RESULT_ACCEPTED,
                                    ..Default::default()
                                }),
                            );
                        }
                        _ => {}
                    }
                }
                let t = start.elapsed().as_micros() as u64;
                let boot_ms = (t / 1000) as u32;
                if t >= next_hb {
                    next_hb += 1_000_000;
                    send(
                        &mut enc,
                        to,
                        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                            autopilot,
                            mavtype,
                            system_status: MavState::MAV_STATE_STANDBY,
                            mavlink_version: 3,
                            ..Default::default()
                        }),
                    );
                }
                if t >= next_att {
                    next_att += 20_000;
                    send(
                        &mut enc,
                        to,
                        &MavMessage::ATTITUDE(ATTITUDE_DATA {
                            time_boot_ms: boot_ms,
                            roll: 0.01,
                            ..Default::default()
                        }),
                    );
                }
                if t >= next_ds {
                    next_ds += 100_000;
                    send(
                        &mut enc,
                        to,
                        &MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                            time_boot_ms: boot_ms,
                            min_distance: 20,
                            max_distance: 4000,
                            current_distance: 310,
                            orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                            ..Default::default()
                        }),
                    );
                }
            }
        });
        Self {
            addr,
            stop,
            heard,
            thread: Some(thread),
        }
    }

    fn finish(mut self) -> Heard {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().expect("peer thread");
        }
        std::mem::take(&mut *self.heard.lock().expect("lock"))
    }
}

fn param_value(params: &[(&'static str, f32)], i: usize) -> MavMessage {
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_id: params[i].0.into(),
        param_value: params[i].1,
        param_count: params.len() as u16,
        param_index: i as u16,
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

#[test]
fn live_ardupilot_peer() {
    // right: VISO_TYPE, AHRS_EKF_TYPE, EK3_ENABLE, VELXY, POSZ, VELZ, GPS1_TYPE, POS_M_NSE;
    // deliberately wrong: EK3_SRC1_POSXY 3, EK3_SRC1_YAW 6, VISO_QUAL_MIN 50, VISO_DELAY_MS 100
    let params = vec![
        ("AHRS_EKF_TYPE", 3.0),
        ("EK3_ENABLE", 1.0),
        ("VISO_TYPE", 1.0),
        ("VISO_POS_X", 0.1),
        ("VISO_POS_Y", 0.0),
        ("VISO_POS_Z", 0.05),
        ("VISO_DELAY_MS", 100.0),
        ("VISO_POS_M_NSE", 0.1),
        ("VISO_QUAL_MIN", 50.0),
        ("EK3_SRC1_POSXY", 3.0),
        ("EK3_SRC1_VELXY", 0.0),
        ("EK3_SRC1_POSZ", 1.0),
        ("EK3_SRC1_VELZ", 0.0),
        ("EK3_SRC1_YAW", 6.0),
        ("GPS1_TYPE", 0.0),
        ("RNGFND1_TYPE", 10.0),
        ("RNGFND1_ORIENT", 25.0),
    ];
    let n = params.len();
    let peer = Peer::spawn(
        MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        MavType::MAV_TYPE_QUADROTOR,
        0x0406_02FF,
        params,
    );
    let link = format!("udpout:{}", peer.addr);
    let o = doctor(&["--link", &link, "--duration-s", "8", "--json"]);
    let heard = peer.finish();
    let stderr = String::from_utf8_lossy(&o.stderr);
    let j = json_of(&o);
    assert_eq!(j["firmware"], "ArduPilot", "{j:#}\n{stderr}");
    assert_eq!(j["firmware_name"], "ArduCopter");
    assert_eq!(j["version"], "4.6.2");
    assert_eq!(j["vehicle"], "copter");
    assert_eq!(j["live"], true);
    assert_eq!(j["parameters_seen"], n, "{stderr}");
    assert!(
        stderr.contains("heard ArduPilot sys 1 comp 1; parameters"),
        "{stderr}"
    );
    for (name, severity) in [
        ("EK3_SRC1_POSXY", "error"),
        ("EK3_SRC1_YAW", "error"),
        ("VISO_QUAL_MIN", "warning"),
        ("VISO_DELAY_MS", "warning"),
    ] {
        let p = problem(&j, name).unwrap_or_else(|| panic!("no {name} problem: {j:#}"));
        assert_eq!(p["severity"], severity, "{p}");
    }
    assert_eq!(problem(&j, "VISO_DELAY_MS").expect("delay")["found"], 100.0);
    for fine in [
        "VISO_TYPE",
        "AHRS_EKF_TYPE",
        "EK3_ENABLE",
        "EK3_SRC1_VELXY",
        "EK3_SRC1_POSZ",
        "EK3_SRC1_VELZ",
        "GPS1_TYPE",
        "VISO_POS_M_NSE",
        "DISTANCE_SENSOR",
        "RNGFND1_TYPE",
        "ATTITUDE",
    ] {
        assert!(problem(&j, fine).is_none(), "{fine}: {j:#}");
    }
    // the lever arm is shown as found
    assert_eq!(
        problem(&j, "VISO_POS_X/Y/Z").expect("arm")["found"],
        "0.1, 0, 0.05"
    );
    // no origin: the doctor asked for one
    let origin = problem(&j, "GPS_GLOBAL_ORIGIN").expect("origin");
    assert!(
        origin["why"]
            .as_str()
            .expect("why")
            .contains("REQUEST_MESSAGE 49"),
        "{origin}"
    );
    let att = j["streams"]
        .as_array()
        .expect("streams")
        .iter()
        .find(|s| s["name"] == "ATTITUDE")
        .expect("ATTITUDE");
    let r = att["rate_hz"].as_f64().expect("rate");
    assert!((25.0..75.0).contains(&r), "ATTITUDE at {r} Hz");
    assert_eq!(o.status.code(), Some(1));
    // what the doctor said: vouch's heartbeat (system = the autopilot's), then its requests;
    // a stream is asked for while it does not arrive (this peer streams ATTITUDE unasked, so
    // whether ATTITUDE was asked for depends on which came first; GLOBAL_POSITION_INT it never
    // sends)
    for said in [
        "HEARTBEAT 1/197",
        "PARAM_REQUEST_LIST",
        "MAV_CMD_REQUEST_MESSAGE 148",
        "MAV_CMD_REQUEST_MESSAGE 49",
        "MAV_CMD_SET_MESSAGE_INTERVAL 33",
    ] {
        assert!(
            heard.said.iter().any(|s| s == said),
            "{said} not in {:?}",
            heard.said
        );
    }
}

#[test]
fn live_px4_peer_without_vision_fusion() {
    let peer = Peer::spawn(
        MavAutopilot::MAV_AUTOPILOT_PX4,
        MavType::MAV_TYPE_QUADROTOR,
        0x010F_00FF,
        vec![
            ("EKF2_EV_CTRL", 0.0),
            ("EKF2_EV_DELAY", 0.0),
            ("EKF2_EV_NOISE_MD", 0.0),
            ("EKF2_EVP_NOISE", 0.1),
            ("EKF2_EV_QMIN", 0.0),
            ("EKF2_HGT_REF", 0.0),
            ("EKF2_GPS_CTRL", 7.0),
        ],
    );
    let link = format!("udpout:{}", peer.addr);
    let o = doctor(&["--link", &link, "--duration-s", "8", "--json"]);
    peer.finish();
    let j = json_of(&o);
    assert_eq!(j["firmware"], "PX4", "{j:#}");
    assert_eq!(j["version"], "1.15.0");
    assert_eq!(j["parameters_seen"], 7);
    let ev = problem(&j, "EKF2_EV_CTRL").expect("EKF2_EV_CTRL");
    assert_eq!(ev["severity"], "error");
    assert_eq!(ev["found"], 0.0);
    assert_eq!(ev["wanted"], "1");
    assert_eq!(
        problem(&j, "EKF2_GPS_CTRL").expect("gps")["severity"],
        "warning"
    );
    assert!(problem(&j, "EKF2_EV_NOISE_MD").is_none());
    assert!(problem(&j, "DISTANCE_SENSOR").is_none());
    assert_eq!(o.status.code(), Some(1));
}

#[test]
fn no_autopilot_on_the_link_is_an_error() {
    // a UDP port nobody answers on
    let quiet = UdpSocket::bind("127.0.0.1:0").expect("bind");
    let link = format!("udpout:{}", quiet.local_addr().expect("addr"));
    let o = doctor(&["--link", &link, "--duration-s", "1.5", "--json"]);
    assert_eq!(o.status.code(), Some(1));
    let j = json_of(&o);
    assert_eq!(j["firmware"], "unknown");
    assert!(j["autopilot"].is_null());
    let hb = problem(&j, "HEARTBEAT").expect("heartbeat");
    let why = hb["why"].as_str().expect("why");
    assert!(
        why.contains(&format!("no HEARTBEAT from an autopilot on {link}")),
        "{why}"
    );
}

#[test]
fn bad_input_is_named_and_never_panics() {
    let o = doctor(&["--tlog", "/nonexistent/x.tlog"]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("/nonexistent/x.tlog"), "{e}");
    // random bytes: no frame decodes
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let junk: Vec<u8> = (0..65_536)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 24) as u8
        })
        .collect();
    assert!(
        read_tlog(&junk).0.is_empty(),
        "the junk decodes by chance: pick another seed"
    );
    let p = tmp("junk.tlog");
    std::fs::write(&p, &junk).expect("write");
    let o = doctor(&["--tlog", p.to_str().expect("path")]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("no MAVLink messages"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    // arguments
    assert_eq!(doctor(&[]).status.code(), Some(2));
    assert_eq!(
        doctor(&["--link", "udpin:0.0.0.0:1", "--tlog", "x"])
            .status
            .code(),
        Some(2)
    );
    assert_eq!(doctor(&["--link", "bogus:1"]).status.code(), Some(2));
    let tlog = common::shared_data("tlogs/ardusub_small.tlog");
    let path = tlog.to_str().expect("path");
    for bad in [
        ["--latency-ms", "-3"],
        ["--latency-ms", "NaN"],
        ["--duration-s", "0"],
    ] {
        let o = doctor(&["--tlog", path, bad[0], bad[1]]);
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
    }
    let o = doctor(&["--tlog", path, "--summary", "/nonexistent/summary.json"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/summary.json"));
}

#[test]
fn latency_from_a_run_summary_sets_the_wanted_delay() {
    // a vouch run summary: the median is used when viso_delay_ms is absent
    let s = tmp("summary.json");
    std::fs::write(&s, r#"{"bridge_role": {"e2e_latency_ms_p50": 31.6}}"#).expect("write");
    let p = log_with_rangefinder();
    let o = doctor(&[
        "--tlog",
        p.to_str().expect("path"),
        "--summary",
        s.to_str().expect("path"),
        "--json",
    ]);
    let j = json_of(&o);
    assert_eq!(j["latency_ms"], 31.6);
    assert!(j["latency_source"]
        .as_str()
        .expect("src")
        .contains("e2e_latency_ms_p50"));
    std::fs::write(
        &s,
        r#"{"bridge_role": {"viso_delay_ms": 7.0, "e2e_latency_ms_p50": 9.0}}"#,
    )
    .expect("write");
    let o = doctor(&[
        "--tlog",
        p.to_str().expect("path"),
        "--summary",
        s.to_str().expect("p"),
        "--json",
    ]);
    assert_eq!(json_of(&o)["latency_ms"], 7.0);
}

#[test]
fn help_explains_the_checks_the_exit_codes_and_shows_examples() {
    let o = Command::new(env!("CARGO_BIN_EXE_vouch"))
        .args(["doctor", "--help"])
        .output()
        .expect("help");
    assert!(o.status.success());
    let h = String::from_utf8_lossy(&o.stdout);
    for s in [
        "vouch doctor --tlog ../shared/data/tlogs/ardusub_small.tlog",
        "vouch doctor --link udpin:0.0.0.0:14550 --duration-s 15",
        "vouch doctor --link serial:/dev/ttyAMA0:921600 --config configs/companion/ardupilot-serial.toml --json",
        "Exit status",
        "VISO_TYPE",
        "EKF2_EV_CTRL",
    ] {
        assert!(h.contains(s), "'{s}' not in --help:\n{h}");
    }
}

/// The files in configs/params/, each with the vehicle and release it is written for.
fn parameter_files() -> Vec<(&'static str, Family, Vehicle, Version)> {
    let v = |major, minor| Version {
        major,
        minor,
        patch: 0,
        kind: 255,
    };
    vec![
        (
            "configs/params/ardupilot-copter-vouch.parm",
            Family::ArduPilot,
            Vehicle::Copter,
            v(4, 6),
        ),
        (
            "configs/params/ardusub-vouch.parm",
            Family::ArduPilot,
            Vehicle::Submarine,
            v(4, 5),
        ),
        (
            "configs/params/px4-vouch.params",
            Family::Px4,
            Vehicle::Copter,
            v(1, 15),
        ),
    ]
}

#[test]
fn parameter_files_agree_with_the_wanted_table() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (file, family, vehicle, version) in parameter_files() {
        let text = std::fs::read_to_string(root.join(file)).expect("parameter file");
        let lines = parse_param_file(&text).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!(!lines.is_empty(), "{file}");
        for (name, value) in &lines {
            let e = wanted::lookup(family, vehicle, Some(version), name)
                .unwrap_or_else(|| panic!("{file}: {name} is not in the doctor's table"));
            assert_eq!(*value, e.value, "{file}: {name}");
            assert!(e.accepts(*value), "{file}: {name}");
            assert_eq!(
                lines.iter().filter(|(n, _)| n == name).count(),
                1,
                "{file}: {name} twice"
            );
        }
        for e in wanted::table(family) {
            if e.in_files && e.applies(vehicle, Some(version)) {
                assert!(
                    lines.iter().any(|(n, _)| n == e.name),
                    "{file} lacks {} (in the doctor's table)",
                    e.name
                );
            }
        }
    }
}

/// A vehicle set up exactly as a parameter file says gets no parameter warning or error from
/// the doctor: the files and the checks agree in both directions.
#[test]
fn a_vehicle_set_from_a_parameter_file_passes_the_checks() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for (file, family, vehicle, version) in parameter_files() {
        let text = std::fs::read_to_string(root.join(file)).expect("parameter file");
        let lines = parse_param_file(&text).expect("parse");
        let (ap, t) = match (family, vehicle) {
            (Family::Px4, _) => (MavAutopilot::MAV_AUTOPILOT_PX4, MavType::MAV_TYPE_QUADROTOR),
            (_, Vehicle::Submarine) => (
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                MavType::MAV_TYPE_SUBMARINE,
            ),
            _ => (
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                MavType::MAV_TYPE_QUADROTOR,
            ),
        };
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let mut o = Observations::default();
        o.add(
            0,
            &h,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                autopilot: ap,
                mavtype: t,
                ..Default::default()
            }),
        );
        let sw = u32::from_be_bytes([version.major, version.minor, version.patch, version.kind]);
        o.add(
            0,
            &h,
            &MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                flight_sw_version: sw,
                ..Default::default()
            }),
        );
        for (i, (n, v)) in lines.iter().enumerate() {
            o.add(
                0,
                &h,
                &MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                    param_id: n.as_str().into(),
                    param_value: *v,
                    param_count: lines.len() as u16,
                    param_index: i as u16,
                    ..Default::default()
                }),
            );
        }
        // autopilots run TIMESYNC (PX4 maps ODOMETRY's stamp with it)
        o.add(0, &h, &MavMessage::TIMESYNC(TIMESYNC_DATA::default()));
        for k in 0..300u64 {
            o.add(
                k * 20_000,
                &h,
                &MavMessage::ATTITUDE(ATTITUDE_DATA::default()),
            );
            if k % 5 == 0 {
                o.add(
                    k * 20_000,
                    &h,
                    &MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                        current_distance: 300,
                        orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                        ..Default::default()
                    }),
                );
            }
        }
        let problems = check(&o, &VouchSide::default());
        for p in &problems {
            let about_a_line = lines.iter().any(|(n, _)| n == p.subject.name());
            assert!(
                !about_a_line || p.severity == Severity::Info,
                "{file}: the doctor complains about its own file: {p}"
            );
        }
        assert!(
            !problems.iter().any(|p| p.severity == Severity::Error),
            "{file}: {problems:#?}"
        );
    }
}
