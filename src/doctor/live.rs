//! What the doctor says on a live link, decided from what it has heard (no I/O here: the
//! command writes what [`LiveSession::due`] returns).
//!
//! - HEARTBEAT at 1 Hz as vouch's bridge sends it (MAV_TYPE_ONBOARD_CONTROLLER,
//!   MAV_AUTOPILOT_INVALID, component 197; system = the autopilot's once known, else 1), so
//!   the autopilot routes to the doctor as it would to vouch.
//! - Once the autopilot's HEARTBEAT was heard: MAV_CMD_REQUEST_MESSAGE 148 (AUTOPILOT_VERSION),
//!   PARAM_REQUEST_LIST, MAV_CMD_REQUEST_MESSAGE 49 (GPS_GLOBAL_ORIGIN), and the streams vouch
//!   asks for (MAV_CMD_SET_MESSAGE_INTERVAL, [`crate::mavlink::bridge::STREAMS`]), so the rates
//!   measured are those vouch would get. Each is repeated a few times until its answer arrives;
//!   parameters lost on the way are asked for again by index (PARAM_REQUEST_READ).
//! - Enough has been heard once the whole parameter list arrived and the autopilot's streams
//!   were heard for [`MIN_STREAM_S`].

use super::observe::Observations;
use crate::mavlink::bridge::{HEARTBEAT_PERIOD_US, STREAMS};
use crate::mavlink::firmware::AUTOPILOT_VERSION_ID;
use mavlink::dialects::ardupilotmega::*;

/// GPS_GLOBAL_ORIGIN's message id.
pub const GPS_GLOBAL_ORIGIN_ID: u32 = 49;
/// Seconds of the autopilot's streams heard before the rates are worth stating.
pub const MIN_STREAM_S: f64 = 5.0;
/// Between repeats of an unanswered request, µs.
pub const RETRY_US: u64 = 2_000_000;
/// Repeats of an unanswered request.
pub const MAX_TRIES: u32 = 3;
/// No PARAM_VALUE for this long while some are missing: ask for the missing ones, µs.
pub const PARAM_STALL_US: u64 = 1_500_000;
/// Missing parameters asked for by index per round.
pub const PARAM_READS_PER_ROUND: usize = 20;
/// Rounds of PARAM_REQUEST_READ.
pub const MAX_PARAM_ROUNDS: u32 = 10;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Ask {
    Version,
    Origin,
    Stream { id: u32, interval_us: f32 },
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    ask: Ask,
    next_us: u64,
    tries: u32,
}

/// The doctor's side of a live link.
#[derive(Clone, Debug, Default)]
pub struct LiveSession {
    next_heartbeat_us: u64,
    /// Requests made once the autopilot is known.
    pending: Vec<Pending>,
    started: bool,
    param_list_at: Option<u64>,
    param_list_tries: u32,
    param_rounds: u32,
    next_param_round_us: u64,
}

impl LiveSession {
    pub fn new() -> Self {
        Self::default()
    }

    /// The system id to send as: the autopilot's once known, else 1.
    pub fn system_id(obs: &Observations) -> u8 {
        obs.autopilot().map_or(1, |a| a.system)
    }

    /// The messages due at `now_us`.
    pub fn due(&mut self, now_us: u64, obs: &Observations) -> Vec<MavMessage> {
        let mut out = Vec::new();
        if now_us >= self.next_heartbeat_us {
            self.next_heartbeat_us = now_us.saturating_add(HEARTBEAT_PERIOD_US);
            out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        let Some(ap) = obs.autopilot() else {
            return out;
        };
        let (sys, comp) = (ap.system, ap.component);
        if !self.started {
            self.started = true;
            self.pending.push(Pending {
                ask: Ask::Version,
                next_us: now_us,
                tries: 0,
            });
            self.pending.push(Pending {
                ask: Ask::Origin,
                next_us: now_us,
                tries: 0,
            });
            for (id, interval_us) in STREAMS {
                self.pending.push(Pending {
                    ask: Ask::Stream { id, interval_us },
                    next_us: now_us,
                    tries: 0,
                });
            }
        }
        let sender = obs.autopilot_sender();
        let answered = |ask: Ask| -> bool {
            let Some(s) = sender else { return false };
            match ask {
                Ask::Version => s.flight_sw_version.is_some(),
                Ask::Origin => s.origin.is_some(),
                Ask::Stream { id, .. } => {
                    let name = match id {
                        30 => "ATTITUDE",
                        132 => "DISTANCE_SENSOR",
                        33 => "GLOBAL_POSITION_INT",
                        _ => return true,
                    };
                    s.streams.get(name).is_some_and(|st| st.count >= 2)
                }
            }
        };
        for p in &mut self.pending {
            if p.tries >= MAX_TRIES || now_us < p.next_us || answered(p.ask) {
                continue;
            }
            p.tries += 1;
            p.next_us = now_us.saturating_add(RETRY_US);
            let (command, param1, param2) = match p.ask {
                Ask::Version => (
                    MavCmd::MAV_CMD_REQUEST_MESSAGE,
                    AUTOPILOT_VERSION_ID as f32,
                    0.0,
                ),
                Ask::Origin => (
                    MavCmd::MAV_CMD_REQUEST_MESSAGE,
                    GPS_GLOBAL_ORIGIN_ID as f32,
                    0.0,
                ),
                Ask::Stream { id, interval_us } => {
                    (MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, id as f32, interval_us)
                }
            };
            out.push(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                command,
                param1,
                param2,
                target_system: sys,
                target_component: comp,
                ..Default::default()
            }));
        }
        self.params(now_us, obs, sys, comp, &mut out);
        out
    }

    /// PARAM_REQUEST_LIST, repeated while nothing comes; the missing ones by index after.
    fn params(
        &mut self,
        now_us: u64,
        obs: &Observations,
        sys: u8,
        comp: u8,
        out: &mut Vec<MavMessage>,
    ) {
        let s = obs.autopilot_sender();
        if s.is_some_and(|s| s.params_complete()) {
            return;
        }
        let heard_any = s.is_some_and(|s| !s.params.is_empty());
        let since_list = self.param_list_at.map(|t| now_us.saturating_sub(t));
        if !heard_any {
            let due = since_list.is_none_or(|d| d >= RETRY_US);
            if due && self.param_list_tries < MAX_TRIES {
                self.param_list_tries += 1;
                self.param_list_at = Some(now_us);
                out.push(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                    target_system: sys,
                    target_component: comp,
                }));
            }
            return;
        }
        let Some(s) = s else { return };
        let (Some(count), Some(last)) = (s.param_count, s.last_param_us) else {
            return;
        };
        let stalled = now_us.saturating_sub(last) >= PARAM_STALL_US;
        if !stalled || now_us < self.next_param_round_us || self.param_rounds >= MAX_PARAM_ROUNDS {
            return;
        }
        self.param_rounds += 1;
        self.next_param_round_us = now_us.saturating_add(PARAM_STALL_US);
        let missing = (0..count)
            .filter(|i| !s.param_indices.contains(i))
            .take(PARAM_READS_PER_ROUND);
        for i in missing {
            out.push(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: i as i16,
                target_system: sys,
                target_component: comp,
                param_id: [0u8; 16].into(),
            }));
        }
    }

    /// Enough has been heard: the whole parameter list, and [`MIN_STREAM_S`] of streams.
    pub fn done(obs: &Observations) -> bool {
        obs.autopilot_sender().is_some_and(|s| s.params_complete())
            && obs.autopilot_heard_s() >= MIN_STREAM_S
    }

    /// One line of progress: "heard ArduPilot sys 1 comp 1; parameters 412/887".
    pub fn progress(obs: &Observations) -> String {
        let Some(ap) = obs.autopilot() else {
            return format!(
                "waiting for an autopilot's HEARTBEAT ({} messages)",
                obs.messages
            );
        };
        let s = obs.autopilot_sender();
        let have = s.map_or(0, |s| s.param_indices.len().max(s.params.len()));
        let count = s
            .and_then(|s| s.param_count)
            .map_or("?".to_string(), |n| n.to_string());
        format!(
            "heard {} sys {} comp {}; parameters {have}/{count}",
            ap.family.name(),
            ap.system,
            ap.component
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vouch_hal::mavio::MavHeader;

    fn h() -> MavHeader {
        MavHeader {
            system_id: 3,
            component_id: 1,
            sequence: 0,
        }
    }

    fn names(m: &[MavMessage]) -> Vec<String> {
        m.iter()
            .map(|m| match m {
                MavMessage::COMMAND_LONG(c) => format!("{:?} {}", c.command, c.param1),
                MavMessage::PARAM_REQUEST_READ(r) => format!("READ {}", r.param_index),
                other => mavlink::Message::message_name(other).to_string(),
            })
            .collect()
    }

    #[test]
    fn heartbeat_first_then_requests_then_retries_until_answered() {
        let mut s = LiveSession::new();
        let mut o = Observations::default();
        assert_eq!(names(&s.due(0, &o)), vec!["HEARTBEAT"]);
        assert!(s.due(500_000, &o).is_empty());
        assert_eq!(LiveSession::system_id(&o), 1);
        o.add(
            600_000,
            &h(),
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                ..Default::default()
            }),
        );
        assert_eq!(LiveSession::system_id(&o), 3);
        let first = names(&s.due(700_000, &o));
        for want in [
            "MAV_CMD_REQUEST_MESSAGE 148",
            "MAV_CMD_REQUEST_MESSAGE 49",
            "MAV_CMD_SET_MESSAGE_INTERVAL 30",
            "MAV_CMD_SET_MESSAGE_INTERVAL 132",
            "PARAM_REQUEST_LIST",
        ] {
            assert!(first.iter().any(|n| n == want), "{want} not in {first:?}");
        }
        // the version arrives; the rest is asked again 2 s later
        o.add(
            800_000,
            &h(),
            &MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                flight_sw_version: 0x0406_02FF,
                ..Default::default()
            }),
        );
        let again = names(&s.due(2_800_000, &o));
        assert!(
            !again.iter().any(|n| n == "MAV_CMD_REQUEST_MESSAGE 148"),
            "{again:?}"
        );
        assert!(
            again.iter().any(|n| n == "MAV_CMD_REQUEST_MESSAGE 49"),
            "{again:?}"
        );
        assert!(again.iter().any(|n| n == "PARAM_REQUEST_LIST"), "{again:?}");
        // at most MAX_TRIES of each
        for k in 0..10u64 {
            s.due(5_000_000 + k * RETRY_US, &o);
        }
        assert!(!names(&s.due(40_000_000, &o))
            .iter()
            .any(|n| n.starts_with("MAV_CMD")));
    }

    #[test]
    fn missing_parameters_are_read_by_index_and_done_needs_five_seconds() {
        let mut s = LiveSession::new();
        let mut o = Observations::default();
        o.add(
            0,
            &h(),
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                ..Default::default()
            }),
        );
        s.due(0, &o);
        // 4 of 6 arrive (1 and 4 lost)
        for i in [0u16, 2, 3, 5] {
            o.add(
                100_000,
                &h(),
                &MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                    param_id: format!("P{i}").as_str().into(),
                    param_count: 6,
                    param_index: i,
                    ..Default::default()
                }),
            );
        }
        assert!(LiveSession::progress(&o).ends_with("parameters 4/6"));
        let reads: Vec<String> = names(&s.due(1_700_000, &o))
            .into_iter()
            .filter(|n| n.starts_with("READ"))
            .collect();
        assert_eq!(reads, vec!["READ 1", "READ 4"]);
        for i in [1u16, 4] {
            o.add(
                1_800_000,
                &h(),
                &MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                    param_id: format!("P{i}").as_str().into(),
                    param_count: 6,
                    param_index: i,
                    ..Default::default()
                }),
            );
        }
        assert!(!LiveSession::done(&o), "only 1.8 s of streams");
        o.add(
            5_100_000,
            &h(),
            &MavMessage::ATTITUDE(ATTITUDE_DATA::default()),
        );
        assert!(LiveSession::done(&o));
        assert!(!names(&s.due(9_000_000, &o))
            .iter()
            .any(|n| n.starts_with("READ")));
    }
}
