//! A simulated ArduCopter that speaks real MAVLink 2 bytes. Like ArduCopter it sends HEARTBEAT
//! at 1 Hz and streams nothing else until asked with MAV_CMD_SET_MESSAGE_INTERVAL; it answers
//! TIMESYNC; it sends ATTITUDE, DISTANCE_SENSOR (orientation 25 = down, cm, the slant range along
//! body z), GLOBAL_POSITION_INT and SYSTEM_TIME at the requested intervals; and it takes
//! ODOMETRY / VISION_POSITION_ESTIMATE through ArduPilot 4.7's EKF3 ingest rules, recording each
//! beside the truth at its time stamp.

use crate::ekf_ingest::{Ingest, Verdict};
use crate::sensors::{normals, AltimeterModel, ImuModel};
use crate::vehicle::TruthState;
use mavlink::dialects::ardupilotmega::*;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use vouch_hal::mavio::{MavDecoder, MavEncoder};

const SENSOR_ATT: u64 = 11;
const SENSOR_RANGE: u64 = 12;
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
    pub sent: u64,
    last_truth: [f64; 3],
}

impl<R: Read, W: Write> SimAutopilot<R, W> {
    /// MAVLink 2 signing with `key` both ways (as ArduPilot with `SIGNING` set up): unsigned
    /// frames from the companion are ignored, everything sent is signed.
    pub fn sign_with(&mut self, key: [u8; 32]) {
        self.dec.require_signing(vouch_hal::mavio::signing(key, 1));
        self.enc
            .sign_with(std::sync::Arc::new(vouch_hal::mavio::signing(key, 1)));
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
            sent: 0,
            last_truth: [f64::NAN; 3],
        }
    }

    /// Simulates a reboot at `now_us`: time_boot_ms restarts from 0 and all streams stop.
    pub fn reboot(&mut self, now_us: u64) {
        self.boot_offset_us = now_us;
        self.intervals_us.clear();
        self.next_due_us.clear();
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
                MavMessage::HEARTBEAT(_) => self.companion_heartbeats += 1,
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
                    self.ingest_pose(
                        o.time_usec,
                        frame,
                        child,
                        pos,
                        o.pose_covariance,
                        o.reset_counter,
                        true,
                    );
                }
                MavMessage::VISION_POSITION_ESTIMATE(o) => {
                    // VISION_POSITION_ESTIMATE has no frame ids: ArduPilot takes it as local NED
                    let pos = [f64::from(o.x), f64::from(o.y), f64::from(o.z)];
                    self.ingest_pose(o.usec, 20, 12, pos, o.covariance, o.reset_counter, false);
                }
                _ => {}
            }
        }
    }

    /// One received pose through the EKF3 ingest rules, recorded beside the truth.
    #[allow(clippy::too_many_arguments)]
    fn ingest_pose(
        &mut self,
        t_us: u64,
        frame: u8,
        child: u8,
        pos_ned_m: [f64; 3],
        cov21: [f32; 21],
        reset: u8,
        odometry: bool,
    ) {
        let verdict = self.ingest.offer(t_us, frame, child, &cov21, reset);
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
            self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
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
                        vx: (truth.vel_ned_m_s.x * 100.0) as i16,
                        vy: (truth.vel_ned_m_s.y * 100.0) as i16,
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
