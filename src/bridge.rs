//! The MAVLink bridge: what vouch says to and hears from the autopilot (DESIGN.md, "MAVLink
//! contract"). Byte-stream agnostic: anything `Read` / `Write` (serial, UDP, TCP, an in-process
//! pipe in SITL).
//!
//! - Out: HEARTBEAT at 1 Hz as MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID from component
//!   197 (visual-inertial odometry); MAV_CMD_SET_MESSAGE_INTERVAL for ATTITUDE (30),
//!   DISTANCE_SENSOR (132) and GLOBAL_POSITION_INT (33), repeated until they arrive (ArduCopter
//!   streams nothing by default); ODOMETRY with frame_id LOCAL_FRD (20), child BODY_FRD (12),
//!   the pose covariance upper triangle, reset_counter and quality; time_usec = capture time.
//! - In: ATTITUDE and DISTANCE_SENSOR (orientation 25 = down, cm) into ring buffers sized by
//!   rate × staleness budget; autopilot time (time_boot_ms) mapped to the companion clock by the
//!   smallest observed offset, re-synchronised when the autopilot reboots.

use crate::core::geometry::Attitude;
use crate::core::nadir::wrap_pi;
use crate::core::Cov2;
use mavlink::dialects::ardupilotmega::*;
use std::io::{Read, Write};
use vouch_hal::mavio::{MavDecoder, MavEncoder, MavHeader};

/// MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
pub const COMPONENT_ID: u8 = 197;
/// Attitude or range older than this at frame time: no pose is sent, µs.
pub const STALE_US: u64 = 500_000;
/// Attitude ring: 50 Hz × 500 ms staleness budget = 25 samples; 64 keeps 1.28 s.
pub const ATT_CAPACITY: usize = 64;
/// Range ring: 20 Hz × 500 ms = 10 samples; 32 keeps 1.6 s.
pub const RANGE_CAPACITY: usize = 32;

/// The 21-float upper triangle (row-major) of the 6×6 pose covariance (x, y, z, roll, pitch, yaw)
/// from the horizontal 2×2, the vertical variance and the angle variances: the one conversion to
/// MAVLink's layout. ArduPilot 4.7 reads posErr = √(c[0] + c[6] + c[11]).
pub fn pose_cov21(h: &Cov2, var_d_m2: f64, var_ang_rad2: [f64; 3]) -> [f32; 21] {
    let mut m = [[0.0f64; 6]; 6];
    m[0][0] = h.var_n_m2();
    m[1][1] = h.var_e_m2();
    m[0][1] = h.cov_ne_m2();
    m[1][0] = h.cov_ne_m2();
    m[2][2] = var_d_m2;
    for (i, v) in var_ang_rad2.iter().enumerate() {
        m[3 + i][3 + i] = *v;
    }
    let mut out = [0.0f32; 21];
    let mut k = 0;
    for (r, row) in m.iter().enumerate() {
        for v in row.iter().skip(r) {
            out[k] = *v as f32;
            k += 1;
        }
    }
    out
}

/// Quaternion (w, x, y, z) of a ZYX attitude.
pub fn quaternion(a: &Attitude) -> [f32; 4] {
    let (sr, cr) = (a.roll_rad / 2.0).sin_cos();
    let (sp, cp) = (a.pitch_rad / 2.0).sin_cos();
    let (sy, cy) = (a.yaw_rad / 2.0).sin_cos();
    [
        (cr * cp * cy + sr * sp * sy) as f32,
        (sr * cp * cy - cr * sp * sy) as f32,
        (cr * sp * cy + sr * cp * sy) as f32,
        (cr * cp * sy - sr * sp * cy) as f32,
    ]
}

/// ZYX attitude of a quaternion (w, x, y, z).
pub fn from_quaternion(q: [f32; 4]) -> Attitude {
    let [w, x, y, z] = q.map(f64::from);
    let n = (w * w + x * x + y * y + z * z).sqrt().max(1e-12);
    let (w, x, y, z) = (w / n, x / n, y / n, z / n);
    Attitude {
        roll_rad: (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y)),
        pitch_rad: (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin(),
        yaw_rad: (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z)),
    }
}

#[derive(Clone, Copy, Debug)]
struct AttSample {
    t_us: u64,
    att: Attitude,
}

#[derive(Clone, Copy, Debug)]
struct RangeSample {
    t_us: u64,
    /// Slant range along body z, m.
    range_m: f64,
}

/// A new sensor sample, time on the companion clock.
#[derive(Clone, Copy, Debug)]
pub enum Sample {
    Attitude {
        t_us: u64,
        att: Attitude,
    },
    /// Range along body z, m.
    Range {
        t_us: u64,
        range_m: f64,
    },
}

/// Attitude and range ring buffers (no heap), interpolated at frame times.
#[derive(Clone, Debug, Default)]
pub struct SensorRings {
    att: heapless::Deque<AttSample, ATT_CAPACITY>,
    range: heapless::Deque<RangeSample, RANGE_CAPACITY>,
}

impl SensorRings {
    pub fn push(&mut self, s: Sample) {
        match s {
            Sample::Attitude { t_us, att } => {
                if self.att.back().is_some_and(|b| b.t_us > t_us) {
                    return; // out of order: keep the ring sorted
                }
                if self.att.is_full() {
                    let _ = self.att.pop_front();
                }
                let _ = self.att.push_back(AttSample { t_us, att });
            }
            Sample::Range { t_us, range_m } => {
                if self.range.back().is_some_and(|b| b.t_us > t_us) {
                    return;
                }
                if self.range.is_full() {
                    let _ = self.range.pop_front();
                }
                let _ = self.range.push_back(RangeSample { t_us, range_m });
            }
        }
    }

    fn has_attitude_at(&self, t_us: u64) -> bool {
        self.att.iter().rev().take(4).any(|s| s.t_us == t_us)
    }

    pub fn clear(&mut self) {
        self.att.clear();
        self.range.clear();
    }

    /// True while both attitude and range arrive (newest younger than [`STALE_US`]).
    pub fn streaming(&self, now_us: u64) -> bool {
        self.att
            .back()
            .is_some_and(|s| now_us.saturating_sub(s.t_us) < STALE_US)
            && self
                .range
                .back()
                .is_some_and(|s| now_us.saturating_sub(s.t_us) < STALE_US)
    }

    /// Autopilot attitude at companion time `t_us`: interpolated between samples, held (up to
    /// [`STALE_US`]) after the newest.
    ///
    /// # Errors
    /// No data, or stale.
    pub fn attitude_at(&self, t_us: u64) -> Result<Attitude, Unavailable> {
        let newest = self.att.back().ok_or(Unavailable::NoData)?;
        if t_us >= newest.t_us {
            return if t_us - newest.t_us <= STALE_US {
                Ok(newest.att)
            } else {
                Err(Unavailable::Stale)
            };
        }
        let mut prev: Option<&AttSample> = None;
        for s in self.att.iter() {
            if s.t_us >= t_us {
                return Ok(match prev {
                    Some(p) if s.t_us > p.t_us => {
                        let f = (t_us - p.t_us) as f64 / (s.t_us - p.t_us) as f64;
                        Attitude {
                            roll_rad: p.att.roll_rad + f * (s.att.roll_rad - p.att.roll_rad),
                            pitch_rad: p.att.pitch_rad + f * (s.att.pitch_rad - p.att.pitch_rad),
                            yaw_rad: wrap_pi(
                                p.att.yaw_rad + f * wrap_pi(s.att.yaw_rad - p.att.yaw_rad),
                            ),
                        }
                    }
                    _ => s.att,
                });
            }
            prev = Some(s);
        }
        Err(Unavailable::NoData)
    }

    /// Vertical height above the ground at `t_us`: the downward range (interpolated or held)
    /// times cos(roll)·cos(pitch) of the attitude then.
    ///
    /// # Errors
    /// No data, or stale.
    pub fn height_at(&self, t_us: u64) -> Result<f64, Unavailable> {
        let newest = self.range.back().ok_or(Unavailable::NoData)?;
        let slant = if t_us >= newest.t_us {
            if t_us - newest.t_us > STALE_US {
                return Err(Unavailable::Stale);
            }
            newest.range_m
        } else {
            let mut prev: Option<&RangeSample> = None;
            let mut v = None;
            for s in self.range.iter() {
                if s.t_us >= t_us {
                    v = Some(match prev {
                        Some(p) if s.t_us > p.t_us => {
                            let f = (t_us - p.t_us) as f64 / (s.t_us - p.t_us) as f64;
                            p.range_m + f * (s.range_m - p.range_m)
                        }
                        _ => s.range_m,
                    });
                    break;
                }
                prev = Some(s);
            }
            v.ok_or(Unavailable::NoData)?
        };
        let a = self.attitude_at(t_us)?;
        Ok(slant * a.roll_rad.cos() * a.pitch_rad.cos())
    }
}

/// Why no sensor value is available at a frame time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unavailable {
    /// Nothing received yet.
    NoData,
    /// Newest sample older than [`STALE_US`].
    Stale,
}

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
    /// companion µs − autopilot boot µs (smallest seen).
    offset_us: Option<i64>,
    last_boot_ms: Option<u32>,
    /// Offset from our own TIMESYNC round trips (companion µs − autopilot boot µs), with the
    /// round-trip time it was measured with; preferred over the message-time bound.
    timesync: Option<(i64, u64)>,
    next_timesync_us: u64,
    last_distance_sensor_us: Option<u64>,
    /// What pose message is sent.
    pub output: PoseOutput,
    pub stats: BridgeStats,
}

/// The message the pose goes out as.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseOutput {
    /// ODOMETRY (331), frames LOCAL_FRD/BODY_FRD, covariance, reset_counter, quality.
    #[default]
    Odometry,
    /// VISION_POSITION_ESTIMATE (102) with covariance and reset_counter.
    VisionPositionEstimate,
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
            offset_us: None,
            last_boot_ms: None,
            timesync: None,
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

    fn send(&mut self, m: &MavMessage) {
        let _ = self.enc.encode(m, &mut self.out);
    }

    fn add(&mut self, x: Sample) {
        self.rings.push(x);
        if self.outbox.is_full() {
            let _ = self.outbox.pop_front();
        }
        let _ = self.outbox.push_back(x);
    }

    /// companion µs − autopilot boot µs in use: the TIMESYNC estimate when there is one.
    pub fn clock_offset_us(&self) -> Option<i64> {
        self.timesync.map(|(o, _)| o).or(self.offset_us)
    }

    fn boot_to_companion(&mut self, now_us: u64, boot_ms: u32) -> u64 {
        if self.last_boot_ms.is_some_and(|l| boot_ms + 1000 < l) {
            // time went back: the autopilot rebooted
            self.stats.autopilot_reboots += 1;
            self.offset_us = None;
            self.rings.clear();
            self.timesync = None;
            self.next_timesync_us = now_us;
            self.next_request_us = now_us;
        }
        self.last_boot_ms = Some(boot_ms);
        let obs = now_us as i64 - i64::from(boot_ms) * 1000;
        let off = self.offset_us.map_or(obs, |o| o.min(obs));
        self.offset_us = Some(off);
        let off = self.timesync.map_or(off, |(o, _)| o);
        (i64::from(boot_ms) * 1000 + off).max(0) as u64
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
                });
            }
            MavMessage::ATTITUDE_QUATERNION(q) => {
                self.stats.attitude_quaternion += 1;
                let t_us = self.boot_to_companion(now_us, q.time_boot_ms);
                let att = from_quaternion([q.q1, q.q2, q.q3, q.q4]);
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
                    .is_some_and(|t| now_us.saturating_sub(t) < 1_000_000);
                if !ds_recent && r.distance.is_finite() && r.distance > 0.0 {
                    self.add(Sample::Range {
                        t_us: now_us,
                        range_m: f64::from(r.distance),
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
                } else if t.ts1 > 0
                    && t.ts1 <= now_ns
                    && self.target == Some((h.system_id as u8, h.component_id))
                {
                    // the autopilot's answer to ours (not a ground station's on a shared link):
                    // offset at the midpoint of the round trip
                    let rtt_us = ((now_ns - t.ts1) / 1000) as u64;
                    let mid_us = (t.ts1 / 1000 + now_us as i64) / 2;
                    let off = mid_us - t.tc1 / 1000;
                    // every message's (arrival − boot time) bounds the offset from above: an
                    // answer that contradicts it is from another clock
                    let plausible = self
                        .offset_us
                        .is_none_or(|bound| off <= bound + 1_000 && off >= bound - 200_000);
                    if rtt_us < 100_000
                        && plausible
                        && self.timesync.is_none_or(|(_, r)| rtt_us <= r + 500)
                    {
                        self.timesync = Some((off, rtt_us));
                        self.stats.timesync_rtt_us = rtt_us;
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
            self.next_timesync_us = now_us + 10_000_000;
            self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: (now_us as i64).saturating_mul(1000).max(1),
                ..Default::default()
            }));
        }
        if now_us >= self.next_heartbeat_us {
            self.next_heartbeat_us = now_us + 1_000_000;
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
                self.next_request_us = now_us + 2_000_000;
                for (id, interval_us) in [(30u32, 20_000f32), (132, 50_000.0), (33, 200_000.0)] {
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

    /// Sends one pose as [`Self::output`] says: ODOMETRY (pose in LOCAL_FRD = the estimator's north/east/down frame here,
    /// child BODY_FRD), with the autopilot's own attitude echoed and velocity marked unknown.
    #[allow(clippy::too_many_arguments)]
    pub fn send_odometry(
        &mut self,
        t_us: u64,
        pos_ned_m: [f64; 3],
        cov21: &[f32; 21],
        att: &Attitude,
        reset_counter: u8,
        quality: i8,
    ) {
        if self.output == PoseOutput::VisionPositionEstimate {
            self.send(&MavMessage::VISION_POSITION_ESTIMATE(
                VISION_POSITION_ESTIMATE_DATA {
                    usec: t_us,
                    x: pos_ned_m[0] as f32,
                    y: pos_ned_m[1] as f32,
                    z: pos_ned_m[2] as f32,
                    roll: att.roll_rad as f32,
                    pitch: att.pitch_rad as f32,
                    yaw: att.yaw_rad as f32,
                    covariance: *cov21,
                    reset_counter,
                },
            ));
            self.stats.odometry_sent += 1;
            return;
        }
        let mut vel_cov = [0.0f32; 21];
        vel_cov[0] = f32::NAN;
        self.send(&MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: t_us,
            x: pos_ned_m[0] as f32,
            y: pos_ned_m[1] as f32,
            z: pos_ned_m[2] as f32,
            q: quaternion(att),
            vx: f32::NAN,
            vy: f32::NAN,
            vz: f32::NAN,
            rollspeed: f32::NAN,
            pitchspeed: f32::NAN,
            yawspeed: f32::NAN,
            pose_covariance: *cov21,
            velocity_covariance: vel_cov,
            frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            reset_counter,
            estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
            quality,
        }));
        self.stats.odometry_sent += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn covariance_layout_matches_ardupilot_pos_err() {
        let mut h = Cov2::from_sigmas(0.3, 0.4);
        h.add_outer(&nalgebra::Vector2::new(0.1, 0.1), 1.0);
        let c = pose_cov21(&h, 0.0009, [1e-6, 2e-6, 3e-6]);
        let pos_err = (f64::from(c[0]) + f64::from(c[6]) + f64::from(c[11])).sqrt();
        let want = (h.var_n_m2() + h.var_e_m2() + 0.0009).sqrt();
        assert!((pos_err - want).abs() < 1e-6);
        assert!((f64::from(c[1]) - h.cov_ne_m2()).abs() < 1e-7);
        assert!((f64::from(c[15]) - 1e-6).abs() < 1e-12 && (f64::from(c[18]) - 2e-6).abs() < 1e-12);
        assert!((f64::from(c[20]) - 3e-6).abs() < 1e-12);
        // angErr as ArduPilot reads it
        let ang = (f64::from(c[15]) + f64::from(c[18]) + f64::from(c[20])).sqrt();
        assert!((ang - 6e-6f64.sqrt()).abs() < 1e-6);
    }

    #[test]
    fn quaternion_of_yaw() {
        let q = quaternion(&Attitude::from_deg(0.0, 0.0, 90.0));
        assert!((q[0] - 0.70710677).abs() < 1e-6 && (q[3] - 0.70710677).abs() < 1e-6);
    }
}
