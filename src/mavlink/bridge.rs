//! The MAVLink bridge: what vouch says to and hears from the autopilot (DESIGN.md, "MAVLink
//! contract"). Byte-stream agnostic: anything `Read` / `Write` (serial, UDP, TCP, an in-process
//! pipe in SITL).
//!
//! - Out: HEARTBEAT at 1 Hz as MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID from component
//!   197 (visual-inertial odometry); MAV_CMD_SET_MESSAGE_INTERVAL for ATTITUDE (30),
//!   DISTANCE_SENSOR (132) and GLOBAL_POSITION_INT (33), repeated until they arrive (ArduCopter
//!   streams nothing by default); ODOMETRY with frame_id LOCAL_FRD (20), child BODY_FRD (12),
//!   the pose covariance upper triangle, reset_counter and quality; time_usec = capture time.
//! - In: ATTITUDE and DISTANCE_SENSOR (orientation 25 = down, cm) into the sensor rings;
//!   autopilot time (time_boot_ms) mapped to the companion clock by [`TimeSync`],
//!   re-synchronised when the autopilot reboots.

use super::convert::{from_quaternion, quaternion};
use super::timesync::TimeSync;
use crate::config::PoseOutput;
use crate::core::geometry::Attitude;
use crate::tracker::sensors::{Sample, SensorRings, Unavailable};
use mavlink::dialects::ardupilotmega::*;
use mavlink::Message;
use std::io::{Read, Write};
use vouch_hal::mavio::{MavDecoder, MavEncoder, MavHeader};
use vouch_hal::payload::{AltitudeSource, PoseSample};

/// MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
pub const COMPONENT_ID: u8 = 197;
/// Interval of our HEARTBEAT, µs (1 Hz).
pub const HEARTBEAT_PERIOD_US: u64 = 1_000_000;
/// Interval of our TIMESYNC requests, µs.
pub const TIMESYNC_PERIOD_US: u64 = 10_000_000;
/// Interval of the stream requests until the streams arrive, µs.
pub const REQUEST_PERIOD_US: u64 = 2_000_000;
/// DISTANCE_SENSOR received within this long: RANGEFINDER is ignored, µs.
pub const DISTANCE_SENSOR_FRESH_US: u64 = 1_000_000;
/// The streams asked for: (message id, interval µs): ATTITUDE 50 Hz, DISTANCE_SENSOR 20 Hz,
/// GLOBAL_POSITION_INT 5 Hz.
pub const STREAMS: [(u32, f32); 3] = [(30, 20_000.0), (132, 50_000.0), (33, 200_000.0)];

/// Counters for health and replay summaries.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct BridgeStats {
    pub heartbeats: u64,
    pub attitude: u64,
    pub distance_sensor: u64,
    pub distance_sensor_not_down: u64,
    pub global_position_int: u64,
    pub system_time: u64,
    pub timesync: u64,
    pub command_ack: u64,
    pub attitude_quaternion: u64,
    pub rangefinder: u64,
    pub timesync_rtt_us: u64,
    pub other: u64,
    pub autopilot_reboots: u64,
    pub odometry_sent: u64,
    pub bad_frames: u64,
    /// ATTITUDE_QUATERNION with a quaternion that is not finite or not of unit length.
    pub attitude_invalid: u64,
    /// Messages that could not be encoded or written to the link (each counted, none silent).
    pub send_errors: u64,
}

/// The bridge over one byte link.
pub struct Bridge<R: Read, W: Write> {
    enc: MavEncoder,
    dec: MavDecoder<R>,
    out: W,
    target: Option<(u8, u8)>,
    next_request_us: u64,
    next_heartbeat_us: u64,
    rings: SensorRings,
    outbox: heapless::Deque<Sample, 64>,
    /// Samples dropped because nobody drained the outbox in time.
    pub outbox_overflow: u64,
    clock: TimeSync,
    next_timesync_us: u64,
    last_distance_sensor_us: Option<u64>,
    /// What pose message is sent.
    pub output: PoseOutput,
    pub stats: BridgeStats,
}

impl<R: Read, W: Write> Bridge<R, W> {
    pub fn new(rx: R, tx: W) -> Self {
        Self {
            enc: MavEncoder::new(1, COMPONENT_ID),
            dec: MavDecoder::new(rx),
            out: tx,
            target: None,
            next_request_us: 0,
            next_heartbeat_us: 0,
            rings: SensorRings::default(),
            outbox: heapless::Deque::new(),
            outbox_overflow: 0,
            clock: TimeSync::default(),
            next_timesync_us: 0,
            last_distance_sensor_us: None,
            output: PoseOutput::Odometry,
            stats: BridgeStats::default(),
        }
    }

    /// The autopilot (system, component) once its heartbeat was heard.
    pub fn target(&self) -> Option<(u8, u8)> {
        self.target
    }

    /// Encodes and writes `m`; a failure is counted (the link layer reconnects by itself).
    fn send(&mut self, m: &MavMessage) -> bool {
        match self.enc.encode(m, &mut self.out) {
            Ok(()) => true,
            Err(e) => {
                self.stats.send_errors += 1;
                if self.stats.send_errors == 1 {
                    tracing::warn!("bridge: cannot send {}: {e}", m.message_name());
                }
                false
            }
        }
    }

    fn add(&mut self, x: Sample) {
        self.rings.push(x);
        if self.outbox.is_full() {
            self.outbox.pop_front();
            self.outbox_overflow += 1;
        }
        // room was made above
        let _ = self.outbox.push_back(x);
    }

    /// companion µs − autopilot boot µs in use: the TIMESYNC estimate when there is one.
    pub fn clock_offset_us(&self) -> Option<i64> {
        self.clock.offset_us()
    }

    /// The sensor rings (attitude and range on the companion clock).
    pub fn rings(&self) -> &SensorRings {
        &self.rings
    }

    fn boot_to_companion(&mut self, now_us: u64, boot_ms: u32) -> u64 {
        let m = self.clock.on_message(now_us, boot_ms);
        if m.rebooted {
            // time went back: the autopilot rebooted
            self.stats.autopilot_reboots += 1;
            self.rings.clear();
            self.next_timesync_us = now_us;
            self.next_request_us = now_us;
        }
        m.t_us
    }

    /// Reads and handles everything that has arrived, at companion time `now_us`.
    pub fn receive(&mut self, now_us: u64) {
        while let Some((h, m)) = self.dec.poll() {
            self.handle(now_us, &h, m);
        }
        self.stats.bad_frames = self.dec.bad_frames;
    }

    fn handle(&mut self, now_us: u64, h: &MavHeader, m: MavMessage) {
        match m {
            MavMessage::HEARTBEAT(hb) => {
                self.stats.heartbeats += 1;
                if hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID && self.target.is_none() {
                    self.target = Some((h.system_id as u8, h.component_id));
                    self.enc.system_id = h.system_id as u8;
                }
            }
            MavMessage::ATTITUDE(a) => {
                self.stats.attitude += 1;
                let t_us = self.boot_to_companion(now_us, a.time_boot_ms);
                let att = Attitude {
                    roll_rad: f64::from(a.roll),
                    pitch_rad: f64::from(a.pitch),
                    yaw_rad: f64::from(a.yaw),
                };
                self.add(Sample::Attitude { t_us, att });
            }
            MavMessage::DISTANCE_SENSOR(d) => {
                self.stats.distance_sensor += 1;
                if d.orientation != MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270 {
                    self.stats.distance_sensor_not_down += 1;
                    return;
                }
                let t_us = self.boot_to_companion(now_us, d.time_boot_ms);
                if d.current_distance < d.min_distance || d.current_distance > d.max_distance {
                    return;
                }
                self.last_distance_sensor_us = Some(now_us);
                self.add(Sample::Range {
                    t_us,
                    range_m: f64::from(d.current_distance) / 100.0,
                    source: AltitudeSource::DistanceSensor,
                });
            }
            MavMessage::ATTITUDE_QUATERNION(q) => {
                self.stats.attitude_quaternion += 1;
                let t_us = self.boot_to_companion(now_us, q.time_boot_ms);
                let Some(att) = from_quaternion([q.q1, q.q2, q.q3, q.q4]) else {
                    self.stats.attitude_invalid += 1;
                    return;
                };
                // ATTITUDE and ATTITUDE_QUATERNION of one instant carry the same time: keep one
                if !self.rings.has_attitude_at(t_us) {
                    self.add(Sample::Attitude { t_us, att });
                }
            }
            MavMessage::RANGEFINDER(r) => {
                self.stats.rangefinder += 1;
                // RANGEFINDER (173) has no time stamp and no orientation: the first rangefinder,
                // taken as downward, stamped on arrival; ignored while DISTANCE_SENSOR arrives.
                let ds_recent = self
                    .last_distance_sensor_us
                    .is_some_and(|t| now_us.saturating_sub(t) < DISTANCE_SENSOR_FRESH_US);
                if !ds_recent && r.distance.is_finite() && r.distance > 0.0 {
                    self.add(Sample::Range {
                        t_us: now_us,
                        range_m: f64::from(r.distance),
                        source: AltitudeSource::Rangefinder,
                    });
                }
            }
            MavMessage::GLOBAL_POSITION_INT(_) => self.stats.global_position_int += 1,
            MavMessage::SYSTEM_TIME(_) => self.stats.system_time += 1,
            MavMessage::TIMESYNC(t) => {
                self.stats.timesync += 1;
                let now_ns = (now_us as i64).saturating_mul(1000);
                if t.tc1 == 0 {
                    // a request: answer with our time
                    self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                        tc1: now_ns,
                        ts1: t.ts1,
                        target_system: h.system_id as u8,
                        target_component: h.component_id,
                    }));
                } else if self.target == Some((h.system_id as u8, h.component_id)) {
                    // the autopilot's answer to ours (not a ground station's on a shared link)
                    if self.clock.on_answer(now_us, t.ts1, t.tc1) {
                        self.stats.timesync_rtt_us = self.clock.rtt_us().unwrap_or(0);
                    }
                }
            }
            MavMessage::COMMAND_ACK(_) => self.stats.command_ack += 1,
            _ => self.stats.other += 1,
        }
    }

    /// Sends what is due: heartbeat, and stream requests until the streams arrive.
    pub fn poll_out(&mut self, now_us: u64) {
        if self.target.is_some() && now_us >= self.next_timesync_us {
            self.next_timesync_us = now_us.saturating_add(TIMESYNC_PERIOD_US);
            self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: (now_us as i64).saturating_mul(1000).max(1),
                ..Default::default()
            }));
        }
        if now_us >= self.next_heartbeat_us {
            self.next_heartbeat_us = now_us.saturating_add(HEARTBEAT_PERIOD_US);
            self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        let streaming = self.rings.streaming(now_us);
        if let Some((sys, comp)) = self.target {
            if !streaming && now_us >= self.next_request_us {
                self.next_request_us = now_us.saturating_add(REQUEST_PERIOD_US);
                for (id, interval_us) in STREAMS {
                    self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                        param1: id as f32,
                        param2: interval_us,
                        command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                        target_system: sys,
                        target_component: comp,
                        ..Default::default()
                    }));
                }
            }
        }
    }

    /// Autopilot attitude at companion time `t_us` (see [`SensorRings::attitude_at`]).
    ///
    /// # Errors
    /// No data, or stale.
    pub fn attitude_at(&self, t_us: u64) -> Result<Attitude, Unavailable> {
        self.rings.attitude_at(t_us)
    }

    /// Vertical height at `t_us` (see [`SensorRings::height_at`]).
    ///
    /// # Errors
    /// No data, or stale.
    pub fn height_at(&self, t_us: u64) -> Result<f64, Unavailable> {
        self.rings.height_at(t_us)
    }

    /// Hands over the samples received since the last call (for publishing to other roles).
    pub fn drain_samples(&mut self, mut f: impl FnMut(Sample)) {
        while let Some(x) = self.outbox.pop_front() {
            f(x);
        }
    }

    /// Sends one pose as [`Self::output`] says: ODOMETRY (pose in LOCAL_FRD = the estimator's
    /// north/east/down frame here, child BODY_FRD), with the autopilot's own attitude echoed
    /// and velocity marked unknown; time_usec = the frame's capture time.
    pub fn send_pose(&mut self, p: &PoseSample) {
        let att = Attitude {
            roll_rad: p.attitude_rad[0],
            pitch_rad: p.attitude_rad[1],
            yaw_rad: p.attitude_rad[2],
        };
        let [x, y, z] = p.position_ned_m.map(|v| v as f32);
        let reset_counter = p.reset_counter as u8;
        let sent = if self.output == PoseOutput::VisionPositionEstimate {
            self.send(&MavMessage::VISION_POSITION_ESTIMATE(
                VISION_POSITION_ESTIMATE_DATA {
                    usec: p.capture_time_us,
                    x,
                    y,
                    z,
                    roll: att.roll_rad as f32,
                    pitch: att.pitch_rad as f32,
                    yaw: att.yaw_rad as f32,
                    covariance: p.pose_covariance,
                    reset_counter,
                },
            ))
        } else {
            let mut vel_cov = [0.0f32; 21];
            vel_cov[0] = f32::NAN;
            self.send(&MavMessage::ODOMETRY(ODOMETRY_DATA {
                time_usec: p.capture_time_us,
                x,
                y,
                z,
                q: quaternion(&att),
                vx: f32::NAN,
                vy: f32::NAN,
                vz: f32::NAN,
                rollspeed: f32::NAN,
                pitchspeed: f32::NAN,
                yawspeed: f32::NAN,
                pose_covariance: p.pose_covariance,
                velocity_covariance: vel_cov,
                frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
                child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                reset_counter,
                estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
                quality: p.quality.min(100) as i8,
            }))
        };
        if sent {
            self.stats.odometry_sent += 1;
        }
    }
}
