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
//! - The firmware: HEARTBEAT.autopilot gives the family, AUTOPILOT_VERSION (asked for with
//!   MAV_CMD_REQUEST_MESSAGE) the version; the covariance is prepared for that firmware's
//!   ingest rule ([`super::firmware`]) so its EKF uses the stated σ.
//! - The EKF origin (optional `companion.origin`): asked for with REQUEST_MESSAGE
//!   GPS_GLOBAL_ORIGIN; when none arrives, set once with SET_GPS_GLOBAL_ORIGIN and
//!   MAV_CMD_DO_SET_GLOBAL_ORIGIN (COMMAND_INT; firmware without it ignores it).
//! - The ground station ([`super::status`]): STATUSTEXT on state changes, NAMED_VALUE_FLOAT
//!   σ and inliers at 1 Hz, HEARTBEAT system_status from the state.

use super::convert::{from_quaternion, quaternion};
use super::firmware::{
    ekf_covariance, CovarianceMode, Family, Firmware, IngestRule, Version, AUTOPILOT_VERSION_ID,
};
use super::status::{GcsStatus, StatusStats};
use super::timesync::TimeSync;
use crate::config::PoseOutput;
use crate::core::geometry::Attitude;
use crate::tracker::sensors::{Sample, SensorRings, Unavailable, MAX_VELOCITY_M_S};
use mavlink::dialects::ardupilotmega::*;
use mavlink::Message;
use std::io::{Read, Write};
use vouch_hal::mavio::{MavDecoder, MavEncoder, MavHeader};
use vouch_hal::payload::{AltitudeSource, PoseSample};

/// Attitude inside its physical range: finite, |roll| ≤ π, |pitch| ≤ π/2, |yaw| ≤ 2π (ArduPilot
/// and PX4 send yaw in (−π, π]; 2π leaves room for a [0, 2π) convention).
pub fn attitude_ok(a: &Attitude) -> bool {
    use std::f64::consts::{FRAC_PI_2, PI};
    a.roll_rad.is_finite()
        && a.pitch_rad.is_finite()
        && a.yaw_rad.is_finite()
        && a.roll_rad.abs() <= PI + 1e-6
        && a.pitch_rad.abs() <= FRAC_PI_2 + 1e-6
        && a.yaw_rad.abs() <= 2.0 * PI + 1e-6
}

/// MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
pub const COMPONENT_ID: u8 = 197;
/// Interval of our HEARTBEAT, µs (1 Hz).
pub const HEARTBEAT_PERIOD_US: u64 = 1_000_000;
/// Interval of our TIMESYNC requests, µs.
pub const TIMESYNC_PERIOD_US: u64 = 10_000_000;
/// Interval of the stream requests until the streams arrive, µs.
pub const REQUEST_PERIOD_US: u64 = 2_000_000;
/// Interval of the AUTOPILOT_VERSION requests until it arrives, µs.
pub const VERSION_REQUEST_PERIOD_US: u64 = 2_000_000;
/// AUTOPILOT_VERSION requests before giving up (the firmware is then taken by family only).
pub const MAX_VERSION_REQUESTS: u32 = 10;
/// Wait for GPS_GLOBAL_ORIGIN after asking before setting one, µs.
pub const ORIGIN_WAIT_US: u64 = 3_000_000;
/// No HEARTBEAT from the autopilot for this long: "no autopilot", µs.
pub const NO_HEARTBEAT_US: u64 = 3_000_000;
/// MAVLink message id of GPS_GLOBAL_ORIGIN.
const GPS_GLOBAL_ORIGIN_ID: u32 = 49;
/// A downward DISTANCE_SENSOR received within this long, in range or not: RANGEFINDER is
/// ignored, µs.
pub const DISTANCE_SENSOR_FRESH_US: u64 = 1_000_000;
/// The streams asked for: (message id, interval µs): ATTITUDE 50 Hz, DISTANCE_SENSOR 20 Hz,
/// GLOBAL_POSITION_INT 5 Hz.
pub const STREAMS: [(u32, f32); 3] = [(30, 20_000.0), (132, 50_000.0), (33, 200_000.0)];

/// Counters for health and replay summaries.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct BridgeStats {
    /// Messages received, by type (trusted or not; `ignored` counts those not used).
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
    /// TIMESYNC answers that were not to vouch's last request (the autopilot answering a
    /// ground station on a shared link, a late duplicate): not used for the clock.
    pub timesync_not_ours: u64,
    pub other: u64,
    pub autopilot_reboots: u64,
    pub odometry_sent: u64,
    /// Frame starts whose checksum, signature framing or payload did not decode.
    pub bad_frames: u64,
    /// Bytes between frames (noise on the link, the rest of a corrupt frame).
    pub skipped_bytes: u64,
    /// ATTITUDE_QUATERNION with a quaternion that is not finite or not of unit length.
    pub attitude_invalid: u64,
    /// Messages that could not be encoded or written to the link (each counted, none silent).
    pub send_errors: u64,
    /// Sensor messages from a system or component that is not the autopilot the bridge locked
    /// onto (or before it locked): counted per sender, never used.
    pub ignored: u64,
    pub ignored_by_sender: heapless::Vec<SenderCount, MAX_SENDERS>,
    /// Senders beyond [`MAX_SENDERS`] (their messages are in `ignored`).
    pub ignored_senders_overflow: u64,
    /// Autopilot heartbeats from another system than the one locked onto (another vehicle on
    /// the network, forwarded by ours): never used; the first is warned about.
    pub other_autopilot_heartbeats: u64,
    /// Attitude outside its physical range or not finite.
    pub attitude_rejected: u64,
    /// Ranges outside the sensor's own limits, at or below zero, or above the configured
    /// ceiling.
    pub range_rejected: u64,
    /// Downward DISTANCE_SENSOR readings whose signal_quality says "invalid signal" (1): not
    /// used (0 is "unknown", as most rangefinders send it).
    pub range_invalid_signal: u64,
    /// Downward DISTANCE_SENSOR readings of another sensor id than the one in use: not used.
    /// One downward sensor is the height (the lowest id heard; another takes over after
    /// [`DISTANCE_SENSOR_FRESH_US`] of silence): two interleaved, each mounted at its own
    /// height, would make the range jump between them.
    pub distance_sensor_other_id: u64,
    /// RANGEFINDER readings not used because a downward DISTANCE_SENSOR, in range or not,
    /// arrived within [`DISTANCE_SENSOR_FRESH_US`]. RANGEFINDER states no limits, and ArduPilot
    /// sends it unchecked: a reading DISTANCE_SENSOR marks out of range would pass.
    pub rangefinder_ignored: u64,
    /// GLOBAL_POSITION_INT velocities above a vehicle's (`MAX_VELOCITY_M_S`).
    pub velocity_rejected: u64,
    /// Messages whose time stamp did not fit the sender's clock (a lone step back).
    pub time_rejected: u64,
    /// Samples older than the newest of their kind (dropped: the rings are time-ordered).
    pub out_of_order: u64,
    /// Frames rejected because signing is on and they were unsigned or wrongly signed.
    pub unsigned_rejected: u64,
    /// Poses not sent because their position or covariance was not finite, not positive or out
    /// of bounds.
    pub poses_rejected: u64,
    /// Poses not sent because their frame was captured more than [`MAX_POSE_AGE_US`] before
    /// the bridge had them (a stalled estimator, a backlog of poses): the autopilot's filter
    /// would take them as if measured at a fusion time they are not from.
    pub poses_late: u64,
    /// Poses not sent because their capture time was not after the last sent one's (a repeat,
    /// or a step back), or lay ahead of the companion's clock by more than
    /// [`MAX_POSE_AHEAD_US`] (a camera stamping on another clock).
    pub poses_out_of_time: u64,
    /// The autopilot's firmware (family from its HEARTBEAT, version from AUTOPILOT_VERSION).
    pub firmware: Firmware,
    /// The rule the last pose's covariance was prepared for.
    pub ingest_rule: Option<IngestRule>,
    pub version_requests: u32,
    /// The EKF origin: seen from the autopilot, set by vouch, the command's answer.
    pub origin: OriginStats,
    /// What the ground station was told.
    pub status: StatusStats,
}

/// The EKF origin as the bridge saw and set it.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct OriginStats {
    /// GPS_GLOBAL_ORIGIN received from the autopilot: its EKF has an origin.
    pub present: bool,
    /// The origin vouch set (SET_GPS_GLOBAL_ORIGIN + MAV_CMD_DO_SET_GLOBAL_ORIGIN), times.
    pub sent: u64,
    /// The autopilot's answer to MAV_CMD_DO_SET_GLOBAL_ORIGIN (MAV_RESULT), if any.
    pub command_result: Option<u8>,
}

pub use crate::config::Origin;

/// Messages counted for one (system, component).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct SenderCount {
    pub system_id: u8,
    pub component_id: u8,
    pub messages: u64,
}

/// Distinct ignored senders counted one by one.
pub const MAX_SENDERS: usize = 16;

/// Who the bridge trusts and what it accepts.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// The autopilot's (system, component); `None`: the first HEARTBEAT with an autopilot type
    /// (not a ground station, not a companion) locks it.
    pub autopilot: Option<(u8, u8)>,
    /// Another component of the autopilot's system whose DISTANCE_SENSOR is also taken (a
    /// rangefinder, DVL or sonar with its own MAVLink component), with its own clock.
    pub rangefinder_component: Option<u8>,
    /// Ranges above this are rejected, m (a ceiling below any real sensor's maximum).
    pub max_range_m: f64,
    /// MAVLink 2 signing key: unsigned input rejected and counted, output signed.
    pub signing_key: Option<[u8; 32]>,
    /// How the pose covariance is sent (for the firmware found, or as stated).
    pub covariance: CovarianceMode,
    /// The EKF origin to set when the autopilot has none.
    pub origin: Option<Origin>,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            autopilot: None,
            rangefinder_component: None,
            max_range_m: DEFAULT_MAX_RANGE_M,
            signing_key: None,
            covariance: CovarianceMode::Auto,
            origin: None,
        }
    }
}

pub use crate::config::DEFAULT_MAX_RANGE_M;
/// The shortest range a rangefinder reports as valid, m (0 cm is "no reading").
pub const MIN_RANGE_M: f64 = 0.01;
/// The oldest pose the bridge sends, µs after its frame's capture. ArduPilot fuses a pose at
/// its capture time less VISO_DELAY_MS (at most 250 ms) on a horizon that far behind, and its
/// EKF buffers drop a sample more than 100 ms older than that horizon
/// (`ekf_ring_buffer::recall`); PX4's EKF2_EV_DELAY reaches 300 ms. An older pose is either
/// dropped by the filter or fused at the wrong time.
pub const MAX_POSE_AGE_US: u64 = 500_000;
/// How far ahead of the companion's clock a capture time may lie, µs (camera and bridge read
/// one monotonic clock; a few ms of stamping skew is normal, more is another clock).
pub const MAX_POSE_AHEAD_US: u64 = 50_000;
/// Per-component boot clocks kept (the autopilot's and a rangefinder component's).
const MAX_CLOCKS: usize = 4;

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
    cfg: BridgeConfig,
    /// One boot clock per (system, component).
    clocks: heapless::Vec<((u8, u8), TimeSync), MAX_CLOCKS>,
    next_timesync_us: u64,
    /// ts1 of vouch's last TIMESYNC request not yet answered, ns.
    timesync_asked_ns: Option<i64>,
    last_distance_sensor_us: Option<u64>,
    /// The downward DISTANCE_SENSOR id in use, and when it last reported.
    range_id: Option<(u8, u64)>,
    /// Companion time of the autopilot's last HEARTBEAT, and of the bridge's first poll.
    last_heartbeat_us: Option<u64>,
    started_us: Option<u64>,
    next_version_request_us: u64,
    /// The autopilot rebooted since its version arrived (it may have been flashed): asked again,
    /// the old version used until the new one arrives.
    version_recheck: bool,
    origin_asked_us: Option<u64>,
    /// The autopilot boot (its reboot count) the origin was set for.
    origin_sent_boot: Option<u64>,
    status: GcsStatus,
    /// Capture time of the last pose sent.
    last_pose_us: Option<u64>,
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
            cfg: BridgeConfig::default(),
            clocks: heapless::Vec::new(),
            next_timesync_us: 0,
            timesync_asked_ns: None,
            last_distance_sensor_us: None,
            range_id: None,
            last_heartbeat_us: None,
            started_us: None,
            next_version_request_us: 0,
            version_recheck: false,
            origin_asked_us: None,
            origin_sent_boot: None,
            status: GcsStatus::default(),
            last_pose_us: None,
            output: PoseOutput::Odometry,
            stats: BridgeStats::default(),
        }
    }

    /// The estimator's latest health flags and reason code (from its health samples), for the
    /// ground-station status.
    pub fn set_estimator_health(&mut self, flags: u32, reason: u32) {
        self.status.estimator_flags = flags;
        self.status.estimator_reason = reason;
    }

    /// The firmware found so far.
    pub fn firmware(&self) -> Firmware {
        self.stats.firmware
    }

    /// The bridge's own health flags at `now_us`: no HEARTBEAT from the autopilot for
    /// [`NO_HEARTBEAT_US`] (or none since the bridge started that long ago).
    pub fn flags(&self, now_us: u64) -> u32 {
        let since = self.last_heartbeat_us.or(self.started_us).unwrap_or(now_us);
        if now_us.saturating_sub(since) > NO_HEARTBEAT_US {
            vouch_hal::payload::flags::NO_AUTOPILOT
        } else {
            0
        }
    }

    /// The bridge with `cfg`: a configured autopilot is locked at once, a signing key
    /// applies to both directions.
    pub fn with_config(rx: R, tx: W, cfg: BridgeConfig) -> Self {
        let mut b = Self::new(rx, tx);
        if let Some((sys, comp)) = cfg.autopilot {
            b.target = Some((sys, comp));
            b.enc.system_id = sys;
        }
        if let Some(key) = cfg.signing_key {
            // one signing state both ways: what is sent is stamped at least as late as the
            // newest frame received
            let s = std::sync::Arc::new(vouch_hal::mavio::signing(key, 0));
            b.dec.require_signing(std::sync::Arc::clone(&s));
            b.enc.sign_with(s);
        }
        b.cfg = cfg;
        b
    }

    /// The autopilot (system, component) the bridge locked onto.
    pub fn target(&self) -> Option<(u8, u8)> {
        self.target
    }

    /// A message from `h` is trusted: from the autopilot, or (`rangefinder`) from the
    /// configured rangefinder component of its system. Anything else is counted per sender.
    fn trusted(&mut self, h: &MavHeader, rangefinder: bool) -> bool {
        let from = (h.system_id as u8, h.component_id);
        let ok = h.system_id <= u32::from(u8::MAX)
            && self.target.is_some_and(|t| {
                t == from
                    || (rangefinder
                        && t.0 == from.0
                        && self.cfg.rangefinder_component == Some(from.1))
            });
        if !ok {
            self.stats.ignored += 1;
            match self
                .stats
                .ignored_by_sender
                .iter_mut()
                .find(|c| (c.system_id, c.component_id) == from)
            {
                Some(c) => c.messages += 1,
                None => {
                    let c = SenderCount {
                        system_id: from.0,
                        component_id: from.1,
                        messages: 1,
                    };
                    if self.stats.ignored_by_sender.push(c).is_err() {
                        self.stats.ignored_senders_overflow += 1;
                    }
                }
            }
        }
        ok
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
        if !self.rings.push(x) {
            self.stats.out_of_order += 1;
            return;
        }
        if self.outbox.is_full() {
            self.outbox.pop_front();
            self.outbox_overflow += 1;
        }
        // room was made above
        let _ = self.outbox.push_back(x);
    }

    /// companion µs − autopilot boot µs in use: the TIMESYNC estimate when there is one.
    pub fn clock_offset_us(&self) -> Option<i64> {
        self.target
            .and_then(|t| self.clock_of(t))
            .and_then(TimeSync::offset_us)
    }

    fn clock_of(&self, who: (u8, u8)) -> Option<&TimeSync> {
        self.clocks.iter().find(|(k, _)| *k == who).map(|(_, c)| c)
    }

    /// The boot clock of `who`, made at its first message.
    fn clock_mut(&mut self, who: (u8, u8)) -> Option<&mut TimeSync> {
        if !self.clocks.iter().any(|(k, _)| *k == who) {
            // room was checked: two clocks (autopilot, rangefinder) are all that is trusted
            let _ = self.clocks.push((who, TimeSync::default()));
        }
        self.clocks
            .iter_mut()
            .find(|(k, _)| *k == who)
            .map(|(_, c)| c)
    }

    /// The link's writing half (a flight log's [`crate::flightlog::Tee`] reads what was sent).
    pub fn writer_mut(&mut self) -> &mut W {
        &mut self.out
    }

    /// The sensor rings (attitude and range on the companion clock).
    pub fn rings(&self) -> &SensorRings {
        &self.rings
    }

    /// The companion time of a trusted sender's `boot_ms`, or `None` (counted) when it does
    /// not fit that sender's clock.
    fn boot_to_companion(&mut self, now_us: u64, h: &MavHeader, boot_ms: u32) -> Option<u64> {
        let who = (h.system_id as u8, h.component_id);
        let is_autopilot = self.target == Some(who);
        let m = self.clock_mut(who)?.on_message(now_us, boot_ms);
        let Some(m) = m else {
            self.stats.time_rejected += 1;
            return None;
        };
        if m.rebooted && is_autopilot {
            // the autopilot's clock went back, consistently: it rebooted
            self.stats.autopilot_reboots += 1;
            self.rings.clear();
            self.next_timesync_us = now_us;
            self.next_request_us = now_us;
            // a rebooted EKF has lost the origin it had
            self.origin_asked_us = None;
            self.stats.origin.present = false;
            // and a reboot is how new firmware starts (BlueOS flashes the autopilot while the
            // companion runs): its version is asked again
            self.version_recheck = self.stats.firmware.version.is_some();
            self.stats.version_requests = 0;
            self.next_version_request_us = now_us;
        }
        Some(m.t_us)
    }

    /// Reads and handles everything that has arrived, at companion time `now_us`.
    pub fn receive(&mut self, now_us: u64) {
        while let Some((h, m)) = self.dec.poll() {
            self.handle(now_us, &h, m);
        }
        self.stats.bad_frames = self.dec.bad_frames;
        self.stats.skipped_bytes = self.dec.skipped_bytes;
        self.stats.unsigned_rejected = self.dec.unsigned_rejected;
    }

    /// Whether downward sensor `id`, heard at `now_us`, is the one in use: the lowest id
    /// heard, or any when the one in use has been silent for [`DISTANCE_SENSOR_FRESH_US`].
    fn range_sensor_in_use(&mut self, now_us: u64, id: u8) -> bool {
        let take = match self.range_id {
            None => true,
            Some((cur, _)) if cur == id => true,
            Some((cur, last)) => id < cur || now_us.saturating_sub(last) > DISTANCE_SENSOR_FRESH_US,
        };
        if take {
            if let Some((cur, _)) = self.range_id.filter(|(cur, _)| *cur != id) {
                tracing::info!("bridge: downward rangefinder {id} is the height now (was {cur})");
            }
            self.range_id = Some((id, now_us));
        }
        take
    }

    /// A range measurement is physically possible: inside the sensor's own limits (when it
    /// states them), above [`MIN_RANGE_M`], at or below the configured ceiling.
    fn range_ok(&mut self, range_m: f64, sensor_min_m: f64, sensor_max_m: f64) -> bool {
        let ok = range_m.is_finite()
            && range_m >= MIN_RANGE_M.max(sensor_min_m)
            && range_m <= sensor_max_m
            && range_m <= self.cfg.max_range_m;
        if !ok {
            self.stats.range_rejected += 1;
        }
        ok
    }

    fn handle(&mut self, now_us: u64, h: &MavHeader, m: MavMessage) {
        let sensor = matches!(
            m,
            MavMessage::ATTITUDE(_)
                | MavMessage::ATTITUDE_QUATERNION(_)
                | MavMessage::RANGEFINDER(_)
                | MavMessage::GLOBAL_POSITION_INT(_)
                | MavMessage::SYSTEM_TIME(_)
                | MavMessage::COMMAND_ACK(_)
                | MavMessage::AUTOPILOT_VERSION(_)
                | MavMessage::GPS_GLOBAL_ORIGIN(_)
        );
        // every message is counted by type as it arrives, trusted or not
        let st = &mut self.stats;
        match &m {
            MavMessage::HEARTBEAT(_) => st.heartbeats += 1,
            MavMessage::ATTITUDE(_) => st.attitude += 1,
            MavMessage::ATTITUDE_QUATERNION(_) => st.attitude_quaternion += 1,
            MavMessage::DISTANCE_SENSOR(_) => st.distance_sensor += 1,
            MavMessage::RANGEFINDER(_) => st.rangefinder += 1,
            MavMessage::GLOBAL_POSITION_INT(_) => st.global_position_int += 1,
            MavMessage::SYSTEM_TIME(_) => st.system_time += 1,
            MavMessage::TIMESYNC(_) => st.timesync += 1,
            MavMessage::COMMAND_ACK(_) => st.command_ack += 1,
            _ => st.other += 1,
        }
        if sensor && !self.trusted(h, false) {
            return;
        }
        if matches!(m, MavMessage::DISTANCE_SENSOR(_)) && !self.trusted(h, true) {
            return;
        }
        match m {
            MavMessage::HEARTBEAT(hb) => {
                let is_autopilot = hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
                    && flies(hb.mavtype)
                    && h.system_id <= u32::from(u8::MAX);
                let from = (h.system_id as u8, h.component_id);
                if is_autopilot && self.target.is_some_and(|(sys, _)| sys != from.0) {
                    self.stats.other_autopilot_heartbeats += 1;
                    if self.stats.other_autopilot_heartbeats == 1 {
                        tracing::warn!(
                            "bridge: a second autopilot, system {}, heard beside system {}: ignored (set companion.autopilot_system_id to choose)",
                            from.0,
                            self.target.map_or(0, |(sys, _)| sys)
                        );
                    }
                }
                if is_autopilot && self.target.is_none() {
                    self.target = Some(from);
                    self.enc.system_id = h.system_id as u8;
                    tracing::info!(
                        "bridge: locked onto the autopilot, system {} component {}",
                        h.system_id,
                        h.component_id
                    );
                }
                if is_autopilot && self.target == Some(from) {
                    self.last_heartbeat_us = Some(now_us);
                    let family = Family::of_heartbeat(hb.autopilot as u8);
                    if self.stats.firmware.family != family {
                        self.stats.firmware.family = family;
                        self.next_version_request_us = now_us;
                    }
                }
            }
            MavMessage::AUTOPILOT_VERSION(v) => {
                let version = Version::from_flight_sw(v.flight_sw_version);
                if version.is_some() {
                    self.version_recheck = false;
                }
                if version.is_some() && self.stats.firmware.version != version {
                    self.stats.firmware.version = version;
                    let fw = self.stats.firmware;
                    tracing::info!(
                        "bridge: autopilot firmware {fw}: covariance sent for {:?}",
                        self.cfg.covariance.rule(&fw)
                    );
                }
            }
            MavMessage::GPS_GLOBAL_ORIGIN(_) => {
                if !self.stats.origin.present {
                    tracing::info!("bridge: the autopilot's EKF has an origin");
                }
                self.stats.origin.present = true;
            }
            MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN => {
                self.stats.origin.command_result = Some(a.result as u8);
            }
            MavMessage::ATTITUDE(a) => {
                let att = Attitude {
                    roll_rad: f64::from(a.roll),
                    pitch_rad: f64::from(a.pitch),
                    yaw_rad: f64::from(a.yaw),
                };
                if !attitude_ok(&att) {
                    self.stats.attitude_rejected += 1;
                    return;
                }
                let Some(t_us) = self.boot_to_companion(now_us, h, a.time_boot_ms) else {
                    return;
                };
                self.add(Sample::Attitude { t_us, att });
            }
            MavMessage::DISTANCE_SENSOR(d) => {
                if d.orientation != MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270 {
                    self.stats.distance_sensor_not_down += 1;
                    return;
                }
                // the downward sensor reports, whether or not this reading is taken
                self.last_distance_sensor_us = Some(now_us);
                if !self.range_sensor_in_use(now_us, d.id) {
                    self.stats.distance_sensor_other_id += 1;
                    return;
                }
                if d.signal_quality == 1 {
                    self.stats.range_invalid_signal += 1;
                    return;
                }
                let range_m = f64::from(d.current_distance) / 100.0;
                let (lo, hi) = (
                    f64::from(d.min_distance) / 100.0,
                    f64::from(d.max_distance) / 100.0,
                );
                if !self.range_ok(range_m, lo, hi) {
                    return;
                }
                let Some(t_us) = self.boot_to_companion(now_us, h, d.time_boot_ms) else {
                    return;
                };
                self.add(Sample::Range {
                    t_us,
                    range_m,
                    source: AltitudeSource::DistanceSensor,
                });
            }
            MavMessage::ATTITUDE_QUATERNION(q) => {
                let Some(att) = from_quaternion([q.q1, q.q2, q.q3, q.q4]) else {
                    self.stats.attitude_invalid += 1;
                    return;
                };
                let Some(t_us) = self.boot_to_companion(now_us, h, q.time_boot_ms) else {
                    return;
                };
                // ATTITUDE and ATTITUDE_QUATERNION of one instant carry the same time: keep one
                if !self.rings.has_attitude_at(t_us) {
                    self.add(Sample::Attitude { t_us, att });
                }
            }
            MavMessage::RANGEFINDER(r) => {
                // RANGEFINDER (173) has no time stamp, no orientation and no limits: the first
                // rangefinder, taken as downward, stamped on arrival. Ignored while a downward
                // DISTANCE_SENSOR arrives, in range or not: the same sensor's reading that
                // DISTANCE_SENSOR marks out of range comes here unchecked.
                let ds_recent = self
                    .last_distance_sensor_us
                    .is_some_and(|t| now_us.saturating_sub(t) < DISTANCE_SENSOR_FRESH_US);
                if ds_recent {
                    self.stats.rangefinder_ignored += 1;
                    if self.stats.rangefinder_ignored == 1 {
                        tracing::info!(
                            "bridge: RANGEFINDER ignored while a downward DISTANCE_SENSOR \
                             arrives (in range or not)"
                        );
                    }
                    return;
                }
                if self.range_ok(f64::from(r.distance), 0.0, f64::INFINITY) {
                    self.add(Sample::Range {
                        t_us: now_us,
                        range_m: f64::from(r.distance),
                        source: AltitudeSource::Rangefinder,
                    });
                }
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                // the autopilot's velocity estimate (cm/s, NED): predicts the position
                // through a tracking gap
                let v = [f64::from(g.vx) / 100.0, f64::from(g.vy) / 100.0];
                if v[0].hypot(v[1]) > MAX_VELOCITY_M_S {
                    self.stats.velocity_rejected += 1;
                    return;
                }
                let Some(t_us) = self.boot_to_companion(now_us, h, g.time_boot_ms) else {
                    return;
                };
                self.add(Sample::Velocity { t_us, v_ne_m_s: v });
            }
            MavMessage::SYSTEM_TIME(_) => {}
            MavMessage::TIMESYNC(t) => {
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
                    // the autopilot's answer to ours: not to a ground station's request on a
                    // shared link (its ts1 is the station's clock), not a repeat
                    if self.timesync_asked_ns != Some(t.ts1) {
                        self.stats.timesync_not_ours += 1;
                        return;
                    }
                    self.timesync_asked_ns = None;
                    let who = (h.system_id as u8, h.component_id);
                    let rtt = self
                        .clock_mut(who)
                        .and_then(|c| c.on_answer(now_us, t.ts1, t.tc1).then(|| c.rtt_us()))
                        .flatten();
                    if let Some(r) = rtt {
                        self.stats.timesync_rtt_us = r;
                    }
                }
            }
            _ => {}
        }
    }

    /// Asks the autopilot for message `id` (MAV_CMD_REQUEST_MESSAGE).
    fn request_message(&mut self, id: u32) {
        let Some((sys, comp)) = self.target else {
            return;
        };
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: id as f32,
            command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
            target_system: sys,
            target_component: comp,
            ..Default::default()
        }));
    }

    /// The origin, when configured and the autopilot has shown none since it was asked:
    /// SET_GPS_GLOBAL_ORIGIN (every firmware) and MAV_CMD_DO_SET_GLOBAL_ORIGIN as COMMAND_INT
    /// (ArduPilot 4.7+, the message's successor; an older firmware answers UNSUPPORTED). Sent
    /// once per autopilot boot: ArduPilot ignores a second origin anyway.
    // SET_GPS_GLOBAL_ORIGIN is deprecated for its command, but ArduPilot ≤ 4.6 and PX4 know
    // only the message
    #[allow(deprecated)]
    fn set_origin_if_missing(&mut self, now_us: u64) {
        if self.target.is_none() || self.stats.origin.present {
            return;
        }
        // asked once per boot whether or not one is configured: the run says when it is missing
        let Some(asked) = self.origin_asked_us else {
            self.origin_asked_us = Some(now_us);
            self.request_message(GPS_GLOBAL_ORIGIN_ID);
            return;
        };
        let (Some(o), Some((sys, comp))) = (self.cfg.origin, self.target) else {
            return;
        };
        let sent_this_boot = self.origin_sent_boot == Some(self.stats.autopilot_reboots);
        if sent_this_boot || now_us.saturating_sub(asked) < ORIGIN_WAIT_US {
            return;
        }
        let (lat, lon) = (
            (o.lat_deg * 1e7).round() as i32,
            (o.lon_deg * 1e7).round() as i32,
        );
        self.send(&MavMessage::SET_GPS_GLOBAL_ORIGIN(
            SET_GPS_GLOBAL_ORIGIN_DATA {
                latitude: lat,
                longitude: lon,
                altitude: (o.alt_m * 1000.0).round() as i32,
                target_system: sys,
                time_usec: now_us,
            },
        ));
        self.send(&MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            x: lat,
            y: lon,
            z: o.alt_m as f32,
            command: MavCmd::MAV_CMD_DO_SET_GLOBAL_ORIGIN,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            target_system: sys,
            target_component: comp,
            ..Default::default()
        }));
        self.stats.origin.sent += 1;
        self.origin_sent_boot = Some(self.stats.autopilot_reboots);
        tracing::info!(
            "bridge: no EKF origin after {} s: set to {:.7}, {:.7}, {:.1} m",
            ORIGIN_WAIT_US / 1_000_000,
            o.lat_deg,
            o.lon_deg,
            o.alt_m
        );
    }

    /// Sends what is due: heartbeat, stream and version requests, the origin, the status.
    pub fn poll_out(&mut self, now_us: u64) {
        self.started_us.get_or_insert(now_us);
        if self.target.is_some()
            && (self.stats.firmware.version.is_none() || self.version_recheck)
            && self.stats.version_requests < MAX_VERSION_REQUESTS
            && now_us >= self.next_version_request_us
        {
            self.next_version_request_us = now_us.saturating_add(VERSION_REQUEST_PERIOD_US);
            self.stats.version_requests += 1;
            self.request_message(AUTOPILOT_VERSION_ID);
        }
        self.set_origin_if_missing(now_us);
        let bridge_flags = self.flags(now_us);
        let mut status = std::mem::take(&mut self.status);
        let state = status.poll(now_us, bridge_flags, |m| {
            self.send(m);
        });
        self.stats.status = status.stats.clone();
        self.status = status;
        if self.target.is_some() && now_us >= self.next_timesync_us {
            self.next_timesync_us = now_us.saturating_add(TIMESYNC_PERIOD_US);
            let ts1 = (now_us as i64).saturating_mul(1000).max(1);
            let (target_system, target_component) = self.target.unwrap_or_default();
            self.timesync_asked_ns = Some(ts1);
            self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1,
                target_system,
                target_component,
            }));
        }
        if now_us >= self.next_heartbeat_us {
            self.next_heartbeat_us = now_us.saturating_add(HEARTBEAT_PERIOD_US);
            self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: state.system_status(),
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
    /// and velocity marked unknown; time_usec = the frame's capture time. `now_us` is the
    /// companion's time: a pose older than [`MAX_POSE_AGE_US`], not after the last one sent,
    /// or ahead of the clock is not sent (counted; the first of each kind logged).
    pub fn send_pose(&mut self, now_us: u64, p: &PoseSample) {
        if let Err(why) = crate::tracker::pose::check(p) {
            self.stats.poses_rejected += 1;
            if self.stats.poses_rejected == 1 {
                tracing::warn!("bridge: pose not sent: {why}");
            }
            return;
        }
        let t = p.capture_time_us;
        if now_us.saturating_sub(t) > MAX_POSE_AGE_US {
            self.stats.poses_late += 1;
            if self.stats.poses_late == 1 {
                tracing::warn!(
                    "bridge: pose not sent: its frame was captured {} ms ago (at most {} ms); the estimator is behind",
                    (now_us - t) / 1000,
                    MAX_POSE_AGE_US / 1000
                );
            }
            return;
        }
        let ahead = t.saturating_sub(now_us) > MAX_POSE_AHEAD_US;
        if ahead || self.last_pose_us.is_some_and(|last| t <= last) {
            self.stats.poses_out_of_time += 1;
            if self.stats.poses_out_of_time == 1 {
                if ahead {
                    tracing::warn!("bridge: pose not sent: captured {} ms ahead of the companion's clock (does the camera stamp on CLOCK_MONOTONIC?)", (t - now_us) / 1000);
                } else {
                    tracing::warn!("bridge: pose not sent: its capture time {t} µs is not after the last sent pose's");
                }
            }
            return;
        }
        self.last_pose_us = Some(t);
        let att = Attitude {
            roll_rad: p.attitude_rad[0],
            pitch_rad: p.attitude_rad[1],
            yaw_rad: p.attitude_rad[2],
        };
        let [x, y, z] = p.position_ned_m.map(|v| v as f32);
        let reset_counter = p.reset_counter as u8;
        let rule = self.cfg.covariance.rule(&self.stats.firmware);
        self.stats.ingest_rule = Some(rule);
        let covariance = ekf_covariance(&p.pose_covariance, rule);
        let (sigma_m, _) = IngestRule::PerAxis.noise(&p.pose_covariance);
        self.status
            .on_pose(p.capture_time_us, sigma_m, p.inliers.max(p.quality));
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
                    covariance,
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
                pose_covariance: covariance,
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

/// Whether a HEARTBEAT's type is a vehicle an autopilot flies: not a ground station, a
/// companion, or a component or peripheral that also reports an autopilot (ArduPilot forwards
/// every heartbeat it hears: an antenna tracker's, a gimbal's, a camera's would otherwise be
/// locked onto when it arrives first).
fn flies(t: MavType) -> bool {
    !matches!(
        t,
        MavType::MAV_TYPE_ANTENNA_TRACKER
            | MavType::MAV_TYPE_GCS
            | MavType::MAV_TYPE_ONBOARD_CONTROLLER
            | MavType::MAV_TYPE_GIMBAL
            | MavType::MAV_TYPE_ADSB
            | MavType::MAV_TYPE_CAMERA
            | MavType::MAV_TYPE_CHARGING_STATION
            | MavType::MAV_TYPE_FLARM
            | MavType::MAV_TYPE_SERVO
            | MavType::MAV_TYPE_ODID
            | MavType::MAV_TYPE_BATTERY
            | MavType::MAV_TYPE_PARACHUTE
            | MavType::MAV_TYPE_LOG
            | MavType::MAV_TYPE_OSD
            | MavType::MAV_TYPE_IMU
            | MavType::MAV_TYPE_GPS
            | MavType::MAV_TYPE_WINCH
            | MavType::MAV_TYPE_ILLUMINATOR
            | MavType::MAV_TYPE_GRIPPER
            | MavType::MAV_TYPE_RADIO
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use vouch_hal::mavio::ByteQueue;

    /// A bridge fed by hand from the autopilot (1, 1).
    struct Feed {
        q: ByteQueue,
        bridge: Bridge<ByteQueue, ByteQueue>,
    }

    impl Feed {
        fn new() -> Self {
            let q = ByteQueue::default();
            let mut f = Self {
                bridge: Bridge::new(q.clone(), ByteQueue::default()),
                q,
            };
            f.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                ..Default::default()
            }));
            f
        }
        fn send(&mut self, m: &MavMessage) {
            MavEncoder::new(1, 1)
                .encode(m, &mut self.q)
                .expect("encode");
        }
        /// One step: ATTITUDE at boot time `ms`, a downward DISTANCE_SENSOR of `cm` (limits
        /// 20 cm to 40 m) when given, and RANGEFINDER at 45 m, received at companion 1 s + `ms`.
        fn step(&mut self, ms: u32, cm: Option<u16>) {
            self.send(&MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: ms,
                ..Default::default()
            }));
            if let Some(cm) = cm {
                self.send(&MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                    time_boot_ms: ms,
                    min_distance: 20,
                    max_distance: 4000,
                    current_distance: cm,
                    orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                    ..Default::default()
                }));
            }
            self.send(&MavMessage::RANGEFINDER(RANGEFINDER_DATA {
                distance: 45.0,
                voltage: 0.0,
            }));
            self.bridge.receive(u64::from(ms) * 1000 + 1_000_000);
        }
    }

    /// A downward lidar at 45 m, above its 40 m maximum: DISTANCE_SENSOR is refused, and the
    /// RANGEFINDER the autopilot sends unchecked (45 m, no limits of its own) is not taken as
    /// the height in its place. Once no DISTANCE_SENSOR arrives for a second, RANGEFINDER is
    /// the height again (a firmware that sends only RANGEFINDER). Before: RANGEFINDER was the
    /// height one second after the last *accepted* DISTANCE_SENSOR, here from the start.
    #[test]
    fn an_out_of_range_distance_sensor_keeps_rangefinder_out_of_the_height() {
        let mut f = Feed::new();
        for k in 0..60u32 {
            f.step(k * 50, Some(4500));
        }
        let st = &f.bridge.stats;
        assert!(f.bridge.height_at(3_950_000).is_err(), "{st:?}");
        assert_eq!(
            (st.range_rejected, st.rangefinder_ignored),
            (60, 60),
            "{st:?}"
        );
        // below the minimum on the ground: the same
        for k in 60..80u32 {
            f.step(k * 50, Some(5));
        }
        assert!(f.bridge.height_at(4_950_000).is_err());
        // DISTANCE_SENSOR stops: after a second RANGEFINDER is taken
        for k in 80..120u32 {
            f.step(k * 50, None);
        }
        let h = f.bridge.height_at(6_950_000).expect("RANGEFINDER height");
        assert!((h - 45.0).abs() < 1e-6, "{h}");
        assert_eq!(f.bridge.stats.rangefinder_ignored, 80 + 19);
    }

    /// On a shared link the autopilot also answers a ground station's TIMESYNC: ts1 is then
    /// the station's clock, and (here 5 ms round trip, 100 ms from the message bound) the old
    /// bridge took it as its own, 100 ms off. Only the answer to vouch's last request is used,
    /// once.
    #[test]
    fn only_the_answer_to_our_own_timesync_sets_the_clock() {
        let mut f = Feed::new();
        f.step(0, Some(1000));
        f.bridge.poll_out(1_000_000);
        assert_eq!(f.bridge.timesync_asked_ns, Some(1_000_000_000));
        let bound = f.bridge.clock_offset_us().expect("the message bound");
        assert!((bound - 1_000_000).abs() <= 1_000, "{bound}");
        let answer = |ts1: i64, tc1: i64| {
            MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1,
                ts1,
                target_system: 255,
                target_component: 190,
            })
        };
        // the station's request went out at its 1.005 s, answered at the autopilot's 107.5 ms
        f.send(&answer(1_005_000_000, 107_500_000));
        f.bridge.receive(1_010_000);
        assert_eq!(f.bridge.clock_offset_us(), Some(bound));
        assert_eq!(f.bridge.stats.timesync_not_ours, 1);
        // ours (sent at 1.000 s, answered at the autopilot's 6 ms, back at 1.012 s)
        f.send(&answer(1_000_000_000, 6_000_000));
        f.bridge.receive(1_012_000);
        assert_eq!(f.bridge.clock_offset_us(), Some(1_000_000));
        assert_eq!(f.bridge.stats.timesync_rtt_us, 12_000);
        // the same answer again: not a second round trip
        f.send(&answer(1_000_000_000, 6_000_000));
        f.bridge.receive(1_020_000);
        assert_eq!(f.bridge.stats.timesync_not_ours, 2);
    }

    /// Two downward rangefinders (ids 0 and 1, mounted 0.3 m apart in height) and one that
    /// flags an invalid signal: one sensor is the height, the other's readings and the
    /// invalid ones are counted, not used; when sensor 0 falls silent, 1 takes over after 1 s.
    #[test]
    fn one_downward_rangefinder_is_the_height_and_an_invalid_signal_is_not() {
        let mut f = Feed::new();
        let ds = |ms: u32, id: u8, cm: u16, signal_quality: u8| {
            MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                time_boot_ms: ms,
                min_distance: 20,
                max_distance: 4000,
                current_distance: cm,
                id,
                orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                signal_quality,
                ..Default::default()
            })
        };
        for k in 0..20u32 {
            let ms = k * 50;
            f.send(&ds(ms, 1, 1030, 0));
            f.send(&ds(ms, 0, 1000, 90));
            f.step(ms, None);
        }
        let h = f.bridge.height_at(1_900_000).expect("height");
        assert!((h - 10.0).abs() < 1e-9, "the lowest id's range: {h}");
        // sensor 1's first reading came before sensor 0 was heard: it was taken, then 0 won
        assert_eq!(f.bridge.stats.distance_sensor_other_id, 19);
        // sensor 0 flags its signal invalid (a reflection it cannot trust): not the height
        for k in 20..24u32 {
            f.send(&ds(k * 50, 0, 3900, 1));
            f.step(k * 50, None);
        }
        assert_eq!(f.bridge.stats.range_invalid_signal, 4);
        assert!((f.bridge.height_at(2_000_000).expect("height") - 10.0).abs() < 1e-9);
        // sensor 0 falls silent: sensor 1 is the height after a second, not before
        for k in 24..60u32 {
            f.send(&ds(k * 50, 1, 1030, 0));
            f.step(k * 50, None);
        }
        let st = &f.bridge.stats;
        assert_eq!(st.distance_sensor_other_id, 19 + 20, "{st:?}");
        let h = f.bridge.height_at(3_950_000).expect("sensor 1");
        assert!((h - 10.3).abs() < 1e-9, "{h}");
    }
}
