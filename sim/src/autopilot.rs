//! A simulated autopilot (ArduCopter 4.6 by default, or 4.8, or PX4: [`SimFirmware`]) that
//! speaks real MAVLink 2 bytes. Like ArduCopter it sends HEARTBEAT at 1 Hz and streams nothing
//! else until asked with MAV_CMD_SET_MESSAGE_INTERVAL; it answers TIMESYNC and
//! MAV_CMD_REQUEST_MESSAGE (AUTOPILOT_VERSION, GPS_GLOBAL_ORIGIN once it has one); it sends
//! ATTITUDE, DISTANCE_SENSOR (orientation 25 = down, cm, the slant range along body z),
//! GLOBAL_POSITION_INT and SYSTEM_TIME at the requested intervals; it starts without an EKF
//! origin (no GNSS) and takes the first one set by SET_GPS_GLOBAL_ORIGIN or, where the
//! firmware has it, MAV_CMD_DO_SET_GLOBAL_ORIGIN (later ones are refused, as ArduPilot does);
//! it takes ODOMETRY / VISION_POSITION_ESTIMATE through the firmware's ingest rules
//! ([`crate::ekf_ingest`]), recording each beside the truth at its time stamp; and it keeps
//! what a ground station would see from the companion (STATUSTEXT, NAMED_VALUE_FLOAT, the
//! companion's HEARTBEAT status).

use crate::ekf_ingest::{Ingest, IngestParams, Offered, SimFirmware, Verdict};
use crate::sensors::{normals, AltimeterModel, ImuModel};
use crate::vehicle::TruthState;
use mavlink::dialects::ardupilotmega::*;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use vouch_hal::mavio::{MavDecoder, MavEncoder};

const SENSOR_ATT: u64 = 11;
const SENSOR_RANGE: u64 = 12;
const SENSOR_VEL: u64 = 13;
/// The simulated EKF's horizontal velocity error in GLOBAL_POSITION_INT, m/s (1σ per axis): a
/// bias drawn once per flight and a noise per message. A guess at an inertial velocity a few
/// seconds after its last aiding, harsher than a GNSS-aided one; vouch states 1 m/s.
const VEL_BIAS_M_S: f64 = 0.5;
const VEL_NOISE_M_S: f64 = 0.3;
/// Home of the simulated world, for GLOBAL_POSITION_INT (deg).
pub const HOME_LAT_DEG: f64 = 30.2672;
pub const HOME_LON_DEG: f64 = -97.7431;

/// A pose the companion sent, as the autopilot saw it.
#[derive(Clone, Copy, Debug)]
pub struct ReceivedPose {
    /// time_usec of the message (the frame capture time), µs.
    pub t_us: u64,
    pub pos_ned_m: [f64; 3],
    pub cov21: [f32; 21],
    pub verdict: Verdict,
    /// ODOMETRY (true) or VISION_POSITION_ESTIMATE.
    pub odometry: bool,
    /// The true position when the autopilot received it, NED m.
    pub truth_ned_m: [f64; 3],
}

/// What a ground station would have seen from the companion.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct CompanionView {
    /// STATUSTEXTs in order: (severity, text).
    pub statustexts: Vec<(u8, String)>,
    /// NAMED_VALUE_FLOATs received, and the last value of each name.
    pub named_values: u64,
    pub last_values: BTreeMap<String, f32>,
    /// The companion's last HEARTBEAT system_status (MAV_STATE).
    pub system_status: Option<u8>,
    /// The EKF origin the autopilot took (lat °, lon °, alt m), and how many times one was
    /// offered (accepted or not).
    pub origin: Option<[f64; 3]>,
    pub origin_offers: u64,
}

/// The simulated autopilot.
pub struct SimAutopilot<R: Read, W: Write> {
    enc: MavEncoder,
    dec: MavDecoder<R>,
    out: W,
    seed: u64,
    imu: ImuModel,
    alt: AltimeterModel,
    intervals_us: BTreeMap<u32, u64>,
    next_due_us: BTreeMap<u32, u64>,
    next_heartbeat_us: u64,
    boot_offset_us: u64,
    pub ingest: Ingest,
    pub received: Vec<ReceivedPose>,
    /// Companion heartbeats seen (component id, type).
    pub companion_heartbeats: u64,
    pub companion: CompanionView,
    pub sent: u64,
    last_truth: [f64; 3],
}

impl<R: Read, W: Write> SimAutopilot<R, W> {
    /// MAVLink 2 signing with `key` both ways (as ArduPilot with `SIGNING` set up): unsigned
    /// frames from the companion are ignored, everything sent is signed.
    pub fn sign_with(&mut self, key: [u8; 32]) {
        let s = std::sync::Arc::new(vouch_hal::mavio::signing(key, 1));
        self.dec.require_signing(std::sync::Arc::clone(&s));
        self.enc.sign_with(s);
    }

    /// Frames from the companion rejected for want of a valid signature.
    pub fn unsigned_rejected(&self) -> u64 {
        self.dec.unsigned_rejected
    }

    pub fn new(rx: R, tx: W, seed: u64, imu: ImuModel, alt: AltimeterModel) -> Self {
        Self {
            enc: MavEncoder::new(1, 1),
            dec: MavDecoder::new(rx),
            out: tx,
            seed,
            imu,
            alt,
            intervals_us: BTreeMap::new(),
            next_due_us: BTreeMap::new(),
            next_heartbeat_us: 0,
            boot_offset_us: 0,
            ingest: Ingest::default(),
            received: Vec::new(),
            companion_heartbeats: 0,
            companion: CompanionView::default(),
            sent: 0,
            last_truth: [f64::NAN; 3],
        }
    }

    /// The firmware and parameters whose ingest rules apply (default: ArduPilot 4.6 with its
    /// default parameters).
    pub fn set_params(&mut self, p: IngestParams) {
        self.ingest = Ingest::new(p);
    }

    pub fn firmware(&self) -> SimFirmware {
        self.ingest.params.firmware
    }

    /// Simulates a reboot at `now_us`: time_boot_ms restarts from 0, all streams stop, the EKF
    /// origin is gone.
    pub fn reboot(&mut self, now_us: u64) {
        self.boot_offset_us = now_us;
        self.intervals_us.clear();
        self.next_due_us.clear();
        self.companion.origin = None;
    }

    /// An EKF origin the autopilot already has (from GNSS or a ground station).
    pub fn preset_origin(&mut self, lat_lon_alt: [f64; 3]) {
        self.companion.origin = Some(lat_lon_alt);
    }

    fn ack(&mut self, h: &vouch_hal::mavio::MavHeader, command: MavCmd, result: MavResult) {
        self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result,
            target_system: h.system_id as u8,
            target_component: h.component_id,
            ..Default::default()
        }));
    }

    fn send_origin(&mut self) {
        if let Some([lat, lon, alt]) = self.companion.origin {
            #[allow(deprecated)] // GPS_GLOBAL_ORIGIN is what ArduPilot and PX4 send
            self.send(&MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                latitude: (lat * 1e7).round() as i32,
                longitude: (lon * 1e7).round() as i32,
                altitude: (alt * 1000.0).round() as i32,
                time_usec: 0,
            }));
        }
    }

    /// The first origin offered is taken (ArduPilot's set_ekf_origin refuses one once set);
    /// returns whether it was.
    fn offer_origin(&mut self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> bool {
        self.companion.origin_offers += 1;
        let valid = lat_deg.abs() <= 90.0
            && lon_deg.abs() <= 180.0
            && !(lat_deg == 0.0 && lon_deg == 0.0)
            && alt_m.is_finite();
        if self.companion.origin.is_some() || !valid {
            return false;
        }
        self.companion.origin = Some([lat_deg, lon_deg, alt_m]);
        self.send_origin();
        true
    }

    /// The requested interval of a message, µs.
    pub fn interval_us(&self, msg_id: u32) -> Option<u64> {
        self.intervals_us.get(&msg_id).copied()
    }

    fn boot_ms(&self, t_us: u64) -> u32 {
        (t_us.saturating_sub(self.boot_offset_us) / 1000) as u32
    }

    fn send(&mut self, m: &MavMessage) {
        if self.enc.encode(m, &mut self.out).is_ok() {
            self.sent += 1;
        }
    }

    /// Handles everything received so far, at companion time `now_us`.
    pub fn receive(&mut self, now_us: u64) {
        while let Some((h, m)) = self.dec.poll() {
            match m {
                MavMessage::HEARTBEAT(hb) => {
                    self.companion_heartbeats += 1;
                    self.companion.system_status = Some(hb.system_status as u8);
                }
                MavMessage::STATUSTEXT(t) => self.companion.statustexts.push((
                    t.severity as u8,
                    t.text.to_str().unwrap_or("(not UTF-8)").to_string(),
                )),
                MavMessage::NAMED_VALUE_FLOAT(v) => {
                    self.companion.named_values += 1;
                    let name = v.name.to_str().unwrap_or("?").to_string();
                    self.companion.last_values.insert(name, v.value);
                }
                MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                    match c.param1 as u32 {
                        148 => {
                            self.ack(&h, c.command, MavResult::MAV_RESULT_ACCEPTED);
                            let fw = self.firmware();
                            self.send(&MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                                flight_sw_version: fw.flight_sw_version(),
                                ..Default::default()
                            }));
                        }
                        49 => {
                            // without an origin there is nothing to send
                            self.ack(&h, c.command, MavResult::MAV_RESULT_ACCEPTED);
                            self.send_origin();
                        }
                        _ => self.ack(&h, c.command, MavResult::MAV_RESULT_FAILED),
                    }
                }
                #[allow(deprecated)]
                MavMessage::SET_GPS_GLOBAL_ORIGIN(o) => {
                    // no ACK: the message has none
                    self.offer_origin(
                        f64::from(o.latitude) / 1e7,
                        f64::from(o.longitude) / 1e7,
                        f64::from(o.altitude) / 1000.0,
                    );
                }
                MavMessage::COMMAND_INT(c) if c.command == MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN => {
                    let result = if !self.firmware().has_set_global_origin_command() {
                        MavResult::MAV_RESULT_UNSUPPORTED
                    } else if self.offer_origin(
                        f64::from(c.x) / 1e7,
                        f64::from(c.y) / 1e7,
                        f64::from(c.z),
                    ) {
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_FAILED
                    };
                    self.ack(&h, c.command, result);
                }
                MavMessage::COMMAND_LONG(c)
                    if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL =>
                {
                    let id = c.param1 as u32;
                    let result = if c.param2 < 0.0 {
                        self.intervals_us.remove(&id);
                        MavResult::MAV_RESULT_ACCEPTED
                    } else if c.param2 == 0.0 {
                        self.intervals_us.insert(id, 250_000);
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        self.intervals_us.insert(id, (c.param2 as u64).max(1_000));
                        MavResult::MAV_RESULT_ACCEPTED
                    };
                    self.next_due_us.insert(id, now_us);
                    self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: c.command,
                        result,
                        target_system: h.system_id as u8,
                        target_component: h.component_id,
                        ..Default::default()
                    }));
                }
                MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                    // ArduPilot answers with its own clock: µs since boot × 1000
                    let now_ns =
                        (now_us.saturating_sub(self.boot_offset_us) as i64).saturating_mul(1000);
                    self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: now_ns,
                        ts1: t.ts1,
                        target_system: h.system_id as u8,
                        target_component: h.component_id,
                    }));
                }
                MavMessage::ODOMETRY(o) => {
                    let pos = [f64::from(o.x), f64::from(o.y), f64::from(o.z)];
                    let (frame, child) = (o.frame_id as u8, o.child_frame_id as u8);
                    let offered = Offered {
                        t_us: o.time_usec,
                        frame_id: frame,
                        child_frame_id: child,
                        cov21: &o.pose_covariance,
                        reset_counter: o.reset_counter,
                        quality: Some(o.quality),
                        estimator_type: o.estimator_type as u8,
                    };
                    let verdict = self.ingest.offer(&offered);
                    self.record(o.time_usec, pos, o.pose_covariance, verdict, true);
                }
                MavMessage::VISION_POSITION_ESTIMATE(o) => {
                    // no frame ids: ArduPilot and PX4 take it as local NED; no quality (0)
                    let pos = [f64::from(o.x), f64::from(o.y), f64::from(o.z)];
                    let frame = if self.firmware().is_px4() {
                        crate::ekf_ingest::MAV_FRAME_LOCAL_NED
                    } else {
                        crate::ekf_ingest::MAV_FRAME_LOCAL_FRD
                    };
                    let offered = Offered {
                        t_us: o.usec,
                        frame_id: frame,
                        child_frame_id: crate::ekf_ingest::MAV_FRAME_BODY_FRD,
                        cov21: &o.covariance,
                        reset_counter: o.reset_counter,
                        quality: None,
                        estimator_type: crate::ekf_ingest::MAV_ESTIMATOR_TYPE_VIO,
                    };
                    let verdict = self.ingest.offer(&offered);
                    self.record(o.usec, pos, o.covariance, verdict, false);
                }
                _ => {}
            }
        }
    }

    /// One received pose and its verdict, recorded beside the truth.
    fn record(
        &mut self,
        t_us: u64,
        pos_ned_m: [f64; 3],
        cov21: [f32; 21],
        verdict: Verdict,
        odometry: bool,
    ) {
        self.received.push(ReceivedPose {
            t_us,
            pos_ned_m,
            cov21,
            verdict,
            odometry,
            truth_ned_m: self.last_truth,
        });
    }

    /// Sends what is due at `now_us` given the truth then.
    pub fn step(&mut self, now_us: u64, truth: &TruthState) {
        self.last_truth = [truth.pos_ned_m.x, truth.pos_ned_m.y, truth.pos_ned_m.z];
        if now_us >= self.next_heartbeat_us {
            self.next_heartbeat_us = now_us + 1_000_000;
            let autopilot = if self.firmware().is_px4() {
                MavAutopilot::MAV_AUTOPILOT_PX4
            } else {
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
            };
            self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot,
                base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        let due: Vec<u32> = self
            .intervals_us
            .iter()
            .filter(|(id, _)| self.next_due_us.get(id).is_none_or(|t| now_us >= *t))
            .map(|(id, _)| *id)
            .collect();
        for id in due {
            let iv = self.intervals_us.get(&id).copied().unwrap_or(1_000_000);
            self.next_due_us.insert(id, now_us + iv);
            let k = now_us / iv.max(1);
            let boot = self.boot_ms(now_us);
            let msg = match id {
                30 => {
                    let n = normals::<3>(self.seed, SENSOR_ATT, now_us);
                    Some(MavMessage::ATTITUDE(ATTITUDE_DATA {
                        time_boot_ms: boot,
                        roll: (truth.roll_rad + self.imu.u_roll_deg.to_radians() * n[0]) as f32,
                        pitch: (truth.pitch_rad + self.imu.u_pitch_deg.to_radians() * n[1]) as f32,
                        yaw: wrap_pi(truth.yaw_rad + self.imu.u_yaw_deg.to_radians() * n[2]) as f32,
                        ..Default::default()
                    }))
                }
                132 => {
                    let h = -truth.pos_ned_m.z
                        + self.alt.u_m * normals::<1>(self.seed, SENSOR_RANGE, k)[0];
                    let slant_m = h / (truth.roll_rad.cos() * truth.pitch_rad.cos());
                    let cm = (slant_m * 100.0).round().clamp(0.0, f64::from(u16::MAX));
                    Some(MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                        time_boot_ms: boot,
                        min_distance: 20,
                        max_distance: 13_000,
                        current_distance: cm as u16,
                        mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
                        id: 0,
                        orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                        covariance: (self.alt.u_m * 100.0).round().clamp(0.0, 254.0) as u8,
                        ..Default::default()
                    }))
                }
                33 => {
                    let bias = normals::<2>(self.seed, SENSOR_VEL, 0);
                    let noise = normals::<2>(self.seed, SENSOR_VEL, k.wrapping_add(1));
                    let vel_err = [
                        VEL_BIAS_M_S * bias[0] + VEL_NOISE_M_S * noise[0],
                        VEL_BIAS_M_S * bias[1] + VEL_NOISE_M_S * noise[1],
                    ];
                    let lat = HOME_LAT_DEG + (truth.pos_ned_m.x / 6_371_000.0).to_degrees();
                    let lon = HOME_LON_DEG
                        + (truth.pos_ned_m.y / (6_371_000.0 * HOME_LAT_DEG.to_radians().cos()))
                            .to_degrees();
                    Some(MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                        time_boot_ms: boot,
                        lat: (lat * 1e7) as i32,
                        lon: (lon * 1e7) as i32,
                        alt: ((200.0 - truth.pos_ned_m.z) * 1000.0) as i32,
                        relative_alt: (-truth.pos_ned_m.z * 1000.0) as i32,
                        vx: ((truth.vel_ned_m_s.x + vel_err[0]) * 100.0) as i16,
                        vy: ((truth.vel_ned_m_s.y + vel_err[1]) * 100.0) as i16,
                        vz: (truth.vel_ned_m_s.z * 100.0) as i16,
                        hdg: (truth.yaw_rad.to_degrees().rem_euclid(360.0) * 100.0) as u16,
                    }))
                }
                2 => Some(MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                    time_unix_usec: 1_765_000_000_000_000 + now_us,
                    time_boot_ms: boot,
                })),
                _ => None,
            };
            if let Some(m) = msg {
                self.send(&m);
            }
        }
    }
}

fn wrap_pi(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}
