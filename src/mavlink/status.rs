//! What the ground station is told: one status line (STATUSTEXT) whenever vouch's state
//! changes, at most one per [`STATUSTEXT_MIN_INTERVAL_US`] (the newest state wins, so a
//! flapping state cannot flood the link and the last word is always the current state);
//! NAMED_VALUE_FLOAT `VO_SIG_M` (the stated horizontal 1-σ, m) and `VO_INLIER` (the last pair's
//! inliers, 0 while not tracking) at 1 Hz; and the HEARTBEAT's `system_status`.
//!
//! ArduPilot forwards a companion's STATUSTEXT and NAMED_VALUE_FLOAT to the ground station by
//! MAVLink routing (and logs them as MSG / NVAL); it does not act on a companion's
//! `system_status`, which a ground station shows per component.
//!
//! Allocation-free: texts are built in fixed buffers.

use crate::core::NoEstimate;
use mavlink::dialects::ardupilotmega::*;
use vouch_hal::payload::flags;

/// The shortest interval between two STATUSTEXTs, µs.
pub const STATUSTEXT_MIN_INTERVAL_US: u64 = 2_000_000;
/// The interval of the NAMED_VALUE_FLOATs, µs.
pub const NAMED_VALUE_PERIOD_US: u64 = 1_000_000;
/// No pose for this long: the estimate is not flowing, µs.
pub const POSE_FRESH_US: u64 = 1_000_000;

/// vouch's state as the operator sees it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    /// Running, no pose yet (waiting for frames and sensors).
    Starting,
    /// Frames and sensors arrive but no pair has given an estimate yet.
    NoPoseYet(Option<NoEstimate>),
    /// Poses flow.
    Tracking,
    /// No estimate for the latest pairs, after poses had flowed.
    TrackingLost(Option<NoEstimate>),
    /// No attitude from the autopilot.
    AttitudeStale,
    /// No range (height) from the autopilot or vouch's rangefinder.
    AltitudeStale,
    /// No frame within the camera timeout.
    CameraStalled,
    /// No HEARTBEAT from the autopilot.
    NoAutopilot,
}

impl State {
    /// The state of the flags (the estimator's and the bridge's), the estimator's reason code,
    /// and whether poses flowed recently / ever.
    pub fn of(flags_set: u32, reason: u32, pose_fresh: bool, ever_tracked: bool) -> Self {
        if flags_set & flags::NO_AUTOPILOT != 0 {
            State::NoAutopilot
        } else if flags_set & flags::CAMERA_STALLED != 0 {
            State::CameraStalled
        } else if flags_set & flags::ATTITUDE_STALE != 0 {
            State::AttitudeStale
        } else if flags_set & flags::ALTITUDE_STALE != 0 {
            State::AltitudeStale
        } else if flags_set & flags::TRACKING_LOST != 0 {
            let why = NoEstimate::from_code(reason);
            if ever_tracked {
                State::TrackingLost(why)
            } else {
                State::NoPoseYet(why)
            }
        } else if pose_fresh {
            State::Tracking
        } else if ever_tracked {
            State::TrackingLost(None)
        } else {
            State::Starting
        }
    }

    /// The STATUSTEXT severity.
    pub fn severity(self) -> MavSeverity {
        match self {
            State::Starting | State::Tracking | State::NoPoseYet(_) => {
                MavSeverity::MAV_SEVERITY_INFO
            }
            State::TrackingLost(_) | State::AttitudeStale | State::AltitudeStale => {
                MavSeverity::MAV_SEVERITY_WARNING
            }
            State::CameraStalled | State::NoAutopilot => MavSeverity::MAV_SEVERITY_ERROR,
        }
    }

    /// The HEARTBEAT `system_status`: STANDBY before the first pose, ACTIVE while tracking,
    /// CRITICAL when the estimate stopped (the autopilot is dead reckoning on its own).
    pub fn system_status(self) -> MavState {
        match self {
            State::Starting | State::NoPoseYet(_) => MavState::MAV_STATE_STANDBY,
            State::Tracking => MavState::MAV_STATE_ACTIVE,
            _ => MavState::MAV_STATE_CRITICAL,
        }
    }

    /// The status line (ASCII, at most 50 bytes).
    pub fn text(self) -> heapless::String<50> {
        use core::fmt::Write;
        let mut s = heapless::String::<50>::new();
        // a line longer than the buffer is cut, never an error: all are written short
        let _ = match self {
            State::Starting => s.write_str("vouch: started, waiting for a first pose"),
            State::NoPoseYet(Some(r)) => write!(s, "vouch: no pose yet: {}", r.explain()),
            State::NoPoseYet(None) => s.write_str("vouch: no pose yet"),
            State::Tracking => s.write_str("vouch: tracking"),
            State::TrackingLost(Some(r)) => write!(s, "vouch: tracking lost: {}", r.explain()),
            State::TrackingLost(None) => s.write_str("vouch: tracking lost"),
            State::AttitudeStale => s.write_str("vouch: no attitude from autopilot, no pose"),
            State::AltitudeStale => s.write_str("vouch: no rangefinder data, no pose"),
            State::CameraStalled => s.write_str("vouch: camera stalled, no pose"),
            State::NoAutopilot => s.write_str("vouch: no heartbeat from autopilot"),
        };
        s
    }
}

/// Counters of what was told.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct StatusStats {
    pub statustext_sent: u64,
    /// State changes not told because a newer one replaced them within the interval.
    pub statustext_superseded: u64,
    pub named_values_sent: u64,
    /// The last state told.
    pub last_state: Option<State>,
}

/// The ground-station status machine.
#[derive(Clone, Debug, Default)]
pub struct GcsStatus {
    told: Option<State>,
    pending_changes: u64,
    next_text_us: u64,
    next_value_us: u64,
    last_pose_us: Option<u64>,
    ever_tracked: bool,
    sigma_m: f32,
    inliers: u32,
    /// The estimator's latest flags and reason (from its health).
    pub estimator_flags: u32,
    pub estimator_reason: u32,
    pub stats: StatusStats,
}

impl GcsStatus {
    /// A pose was sent at `now_us` with horizontal σ `sigma_m` from a pair of `inliers`.
    pub fn on_pose(&mut self, now_us: u64, sigma_m: f64, inliers: u32) {
        self.last_pose_us = Some(now_us);
        self.ever_tracked = true;
        self.sigma_m = sigma_m as f32;
        self.inliers = inliers;
    }

    /// The current state given the bridge's own flags.
    pub fn state(&self, now_us: u64, bridge_flags: u32) -> State {
        let fresh = self
            .last_pose_us
            .is_some_and(|t| now_us.saturating_sub(t) <= POSE_FRESH_US);
        State::of(
            bridge_flags | self.estimator_flags,
            self.estimator_reason,
            fresh,
            self.ever_tracked,
        )
    }

    /// What to send at `now_us` (at most one STATUSTEXT and two NAMED_VALUE_FLOATs), through
    /// `send`; returns the state for the HEARTBEAT.
    pub fn poll(
        &mut self,
        now_us: u64,
        bridge_flags: u32,
        mut send: impl FnMut(&MavMessage),
    ) -> State {
        let state = self.state(now_us, bridge_flags);
        if self.told != Some(state) {
            if now_us >= self.next_text_us {
                send(&MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity: state.severity(),
                    text: state.text().as_str().into(),
                    id: 0,
                    chunk_seq: 0,
                }));
                self.told = Some(state);
                self.stats.statustext_sent += 1;
                self.stats.statustext_superseded += self.pending_changes;
                self.stats.last_state = Some(state);
                self.pending_changes = 0;
                self.next_text_us = now_us.saturating_add(STATUSTEXT_MIN_INTERVAL_US);
            } else {
                self.pending_changes = 1;
            }
        }
        if self.ever_tracked && now_us >= self.next_value_us {
            self.next_value_us = now_us.saturating_add(NAMED_VALUE_PERIOD_US);
            let boot_ms = (now_us / 1000).min(u64::from(u32::MAX)) as u32;
            let inliers = if state == State::Tracking {
                self.inliers
            } else {
                0
            };
            for (name, value) in [("VO_SIG_M", self.sigma_m), ("VO_INLIER", inliers as f32)] {
                send(&MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                    time_boot_ms: boot_ms,
                    value,
                    name: name.into(),
                }));
                self.stats.named_values_sent += 1;
            }
        }
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texts(g: &mut GcsStatus, t: u64, bridge: u32) -> Vec<String> {
        let mut out = Vec::new();
        g.poll(t, bridge, |m| {
            if let MavMessage::STATUSTEXT(s) = m {
                out.push(s.text.to_str().unwrap_or("").to_string());
            }
        });
        out
    }

    #[test]
    fn reason_codes_round_trip_and_fit_a_statustext() {
        for r in NoEstimate::ALL {
            assert_eq!(NoEstimate::from_code(r.code()), Some(r));
            // the whole line fits (a line too long for the buffer would lose its reason)
            assert!(
                State::TrackingLost(Some(r)).text().ends_with(r.explain()),
                "{r:?}"
            );
            assert!(
                State::NoPoseYet(Some(r)).text().ends_with(r.explain()),
                "{r:?}"
            );
        }
        assert_eq!(NoEstimate::from_code(0), None);
        assert_eq!(NoEstimate::from_code(99), None);
    }

    #[test]
    fn states_and_their_lines() {
        assert_eq!(State::of(0, 0, false, false), State::Starting);
        assert_eq!(State::of(0, 0, true, true), State::Tracking);
        let dark = NoEstimate::Dark.code();
        assert_eq!(
            State::of(flags::TRACKING_LOST, dark, false, true),
            State::TrackingLost(Some(NoEstimate::Dark))
        );
        // before the first pose a failed pair is not a loss
        assert_eq!(
            State::of(flags::TRACKING_LOST, dark, false, false),
            State::NoPoseYet(Some(NoEstimate::Dark))
        );
        assert_eq!(
            State::of(flags::ATTITUDE_STALE, 0, false, false),
            State::AttitudeStale
        );
        assert_eq!(
            State::of(flags::CAMERA_STALLED | flags::TRACKING_LOST, 0, false, true),
            State::CameraStalled
        );
        assert_eq!(
            State::of(flags::NO_AUTOPILOT, 0, true, true),
            State::NoAutopilot
        );
        for s in [
            State::Starting,
            State::NoPoseYet(Some(NoEstimate::InvalidSensorInput)),
            State::Tracking,
            State::TrackingLost(Some(NoEstimate::DegenerateHomography)),
            State::AttitudeStale,
            State::AltitudeStale,
            State::CameraStalled,
            State::NoAutopilot,
        ] {
            let t = s.text();
            assert!(t.starts_with("vouch: ") && t.is_ascii(), "{t}");
        }
        assert_eq!(
            State::TrackingLost(Some(NoEstimate::Dark)).text().as_str(),
            "vouch: tracking lost: image too dark"
        );
        assert_eq!(State::Tracking.system_status(), MavState::MAV_STATE_ACTIVE);
        assert_eq!(
            State::AttitudeStale.system_status(),
            MavState::MAV_STATE_CRITICAL
        );
    }

    #[test]
    fn changes_are_told_once_and_rate_limited() {
        let mut g = GcsStatus::default();
        assert_eq!(
            texts(&mut g, 0, 0),
            ["vouch: started, waiting for a first pose"]
        );
        assert!(
            texts(&mut g, 100_000, 0).is_empty(),
            "same state: nothing new"
        );
        g.on_pose(500_000, 0.3, 40);
        // tracking, but within the interval: held back
        assert!(texts(&mut g, 500_000, 0).is_empty());
        // poses keep coming (a pose older than POSE_FRESH_US would itself be a loss)
        g.on_pose(1_900_000, 0.3, 40);
        assert_eq!(texts(&mut g, 2_000_000, 0), ["vouch: tracking"]);
        // lost and regained within the interval: only the newest state is ever told
        g.estimator_flags = flags::TRACKING_LOST;
        g.estimator_reason = NoEstimate::TooFewInliers.code();
        assert!(texts(&mut g, 2_100_000, 0).is_empty());
        g.estimator_flags = 0;
        g.on_pose(2_200_000, 0.31, 35);
        g.on_pose(4_000_000, 0.31, 35);
        assert!(
            texts(&mut g, 4_100_000, 0).is_empty(),
            "back to what was told"
        );
        g.estimator_flags = flags::TRACKING_LOST;
        assert_eq!(
            texts(&mut g, 4_200_000, 0),
            ["vouch: tracking lost: too few inliers"]
        );
        assert_eq!(g.stats.statustext_sent, 3);
        // a flapping state for a minute: at most one line per interval
        let mut n = 0;
        for k in 0..600u64 {
            let t = 5_000_000 + k * 100_000;
            g.estimator_flags = if k % 2 == 0 { 0 } else { flags::TRACKING_LOST };
            if k % 2 == 0 {
                g.on_pose(t, 0.3, 30);
            }
            n += texts(&mut g, t, 0).len();
        }
        assert!(n <= 31, "{n} lines in 60 s");
    }

    #[test]
    fn named_values_at_one_hertz_once_tracking() {
        let mut g = GcsStatus::default();
        let mut values = Vec::new();
        let collect = |g: &mut GcsStatus, t: u64, values: &mut Vec<(u64, String, f32)>| {
            g.poll(t, 0, |m| {
                if let MavMessage::NAMED_VALUE_FLOAT(v) = m {
                    values.push((t, v.name.to_str().unwrap_or("").to_string(), v.value));
                }
            });
        };
        collect(&mut g, 0, &mut values);
        assert!(values.is_empty(), "nothing to report before the first pose");
        for k in 0..50u64 {
            let t = 1_000_000 + k * 100_000;
            g.on_pose(t, 0.25, 42);
            collect(&mut g, t, &mut values);
        }
        // 5 s at 1 Hz: 5 of each
        assert_eq!(values.iter().filter(|v| v.1 == "VO_SIG_M").count(), 5);
        assert!(values
            .iter()
            .any(|v| v.1 == "VO_INLIER" && (v.2 - 42.0).abs() < 1e-6));
        assert!(values
            .iter()
            .all(|v| v.1 != "VO_SIG_M" || (v.2 - 0.25).abs() < 1e-6));
    }
}
