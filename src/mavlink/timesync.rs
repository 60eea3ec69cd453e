//! The autopilot's boot clock mapped to the companion clock (after PX4's
//! `src/lib/timesync/Timesync.hpp`): every message's (arrival − boot time) bounds the offset
//! from above (transport only delays), our own TIMESYNC round trips measure it, and a boot time
//! that steps back is a reboot. Boot times are `u32` milliseconds that wrap after 49.7 days; the
//! mapping unwraps them, so the arithmetic never overflows.

/// A TIMESYNC answer slower than this round trip is not used, µs.
pub const MAX_RTT_US: u64 = 100_000;
/// A round trip within this of the best one so far may replace it, µs.
pub const RTT_SLACK_US: u64 = 500;
/// A TIMESYNC offset may exceed the message-time bound by this (clock granularity), µs.
pub const BOUND_SLACK_US: i64 = 1_000;
/// … and lie below it by at most this (a message delayed longer is implausible), µs.
pub const MAX_BELOW_BOUND_US: i64 = 200_000;
/// A boot time this much earlier than the last one may be a reboot (smaller steps back are
/// reordered messages), ms.
pub const REBOOT_STEP_MS: u32 = 1_000;
/// A reboot is declared once this many messages in a row agree on the new, earlier clock; a
/// lone odd time stamp (a corrupt field) is rejected instead of wiping the sensor history.
pub const REBOOT_CONFIRM: u32 = 3;
/// What mapping one message time did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mapped {
    /// The message time on the companion clock, µs.
    pub t_us: u64,
    /// The autopilot rebooted before this message (its clock stepped back).
    pub rebooted: bool,
}

/// The autopilot clock → companion clock mapping.
#[derive(Clone, Debug, Default)]
pub struct TimeSync {
    /// companion µs − autopilot boot µs, smallest seen (the message-time bound).
    bound_us: Option<i64>,
    /// The newest message's raw boot time and its unwrapped value, ms.
    last: Option<(u32, i64)>,
    /// A step back seen but not yet confirmed: the candidate clock's newest raw boot time and
    /// how many messages agreed with it.
    candidate: Option<(u32, u32)>,
    /// Messages whose time agreed with neither the current clock nor a confirmed reboot.
    pub rejected: u64,
    /// Offset from our TIMESYNC round trips with the round trip it was measured with, µs.
    sync: Option<(i64, u64)>,
    pub reboots: u64,
}

impl TimeSync {
    /// Maps a message's `time_boot_ms` received at companion time `now_us`; `None` when the
    /// time is rejected (a step back not yet confirmed as a reboot).
    ///
    /// The boot time is unwrapped by the signed difference to the newest one (so 2³² ms of
    /// uptime is not a step back). A step back by more than [`REBOOT_STEP_MS`] is a reboot once
    /// [`REBOOT_CONFIRM`] messages in a row move forward from it; until then they are rejected
    /// and counted, and a message that fits the current clock cancels the candidate.
    pub fn on_message(&mut self, now_us: u64, boot_ms: u32) -> Option<Mapped> {
        let step = i64::from(REBOOT_STEP_MS);
        let (unwrapped_ms, rebooted, newest) = match self.last {
            None => (i64::from(boot_ms), false, true),
            Some((raw, unwrapped)) => {
                let delta = i64::from(boot_ms.wrapping_sub(raw) as i32);
                if delta >= -step {
                    self.candidate = None;
                    (unwrapped + delta, false, delta >= 0)
                } else {
                    // a step back: a reboot only if the next messages agree on the new clock
                    let agree = match self.candidate {
                        Some((c, n)) => {
                            let d = i64::from(boot_ms.wrapping_sub(c) as i32);
                            if (0..=step).contains(&d) {
                                n + 1
                            } else {
                                1
                            }
                        }
                        None => 1,
                    };
                    if agree < REBOOT_CONFIRM {
                        self.candidate = Some((boot_ms, agree));
                        self.rejected += 1;
                        return None;
                    }
                    self.candidate = None;
                    (i64::from(boot_ms), true, true)
                }
            }
        };
        if rebooted {
            self.reboots += 1;
            self.bound_us = None;
            self.sync = None;
        }
        if newest {
            self.last = Some((boot_ms, unwrapped_ms));
        }
        let boot_us = unwrapped_ms.saturating_mul(1000);
        let obs = (now_us as i64).saturating_sub(boot_us);
        let bound = self.bound_us.map_or(obs, |b| b.min(obs));
        self.bound_us = Some(bound);
        let off = self.sync.map_or(bound, |(o, _)| o);
        Some(Mapped {
            t_us: boot_us.saturating_add(off).max(0) as u64,
            rebooted,
        })
    }

    /// Our TIMESYNC request sent at companion `ts1_ns`, answered with the autopilot's `tc1_ns`
    /// (its 64-bit boot clock, ns), received at `now_us`: the offset at the round trip's
    /// midpoint, used when the round trip is short and the offset agrees with the message-time
    /// bound. Returns whether it was taken.
    pub fn on_answer(&mut self, now_us: u64, ts1_ns: i64, tc1_ns: i64) -> bool {
        let now_ns = (now_us as i64).saturating_mul(1000);
        if ts1_ns <= 0 || ts1_ns > now_ns {
            return false;
        }
        let rtt_us = ((now_ns - ts1_ns) / 1000) as u64;
        let mid_us = (ts1_ns / 1000 + now_us as i64) / 2;
        let off = mid_us - tc1_ns / 1000;
        let plausible = self
            .bound_us
            .is_none_or(|bound| off <= bound + BOUND_SLACK_US && off >= bound - MAX_BELOW_BOUND_US);
        let better = self.sync.is_none_or(|(_, r)| rtt_us <= r + RTT_SLACK_US);
        if rtt_us < MAX_RTT_US && plausible && better {
            self.sync = Some((off, rtt_us));
            true
        } else {
            false
        }
    }

    /// companion µs − autopilot boot µs in use: the TIMESYNC estimate when there is one.
    pub fn offset_us(&self) -> Option<i64> {
        self.sync.map(|(o, _)| o).or(self.bound_us)
    }

    /// The round trip of the TIMESYNC estimate in use, µs.
    pub fn rtt_us(&self) -> Option<u64> {
        self.sync.map(|(_, r)| r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 49.7 days of uptime: the boot time wraps from 2³² − 1 ms to 0 without a reboot, the
    /// mapped times stay continuous, and a real step back still counts as one.
    #[test]
    fn boot_time_wraps_after_49_7_days_without_a_reboot() {
        let mut ts = TimeSync::default();
        let start_ms = u32::MAX - 500;
        let now0 = 10_000_000u64;
        let a = ts.on_message(now0, start_ms).expect("first");
        assert!(!a.rebooted);
        // 600 ms later the boot time has wrapped to 99 ms
        let b = ts
            .on_message(now0 + 600_000, start_ms.wrapping_add(600))
            .expect("wrapped");
        assert!(!b.rebooted, "a wrap is not a reboot");
        assert_eq!(b.t_us - a.t_us, 600_000);
        assert_eq!(ts.reboots, 0);
        // a lone corrupt stamp far back is rejected, not a reboot
        ts.on_message(now0 + 5_500_000, 5_000).expect("5 s");
        assert!(ts.on_message(now0 + 5_520_000, 17).is_none());
        assert!(
            !ts.on_message(now0 + 5_540_000, 5_040)
                .expect("back on the clock")
                .rebooted
        );
        assert_eq!((ts.reboots, ts.rejected), (0, 1));
        // a real reboot: three messages in a row agree on the new clock
        assert!(ts.on_message(now0 + 5_600_000, 500).is_none());
        assert!(ts.on_message(now0 + 5_620_000, 520).is_none());
        let r = ts.on_message(now0 + 5_640_000, 540).expect("confirmed");
        assert!(r.rebooted);
        assert_eq!(ts.reboots, 1);
        // a message 10 ms older than the newest is not a reboot
        let d = ts.on_message(now0 + 5_650_000, 550).expect("d");
        let e = ts.on_message(now0 + 5_651_000, 540).expect("e");
        assert!(!d.rebooted && !e.rebooted);
        assert_eq!(d.t_us - e.t_us, 10_000);
        // time running backwards message after message never confirms a reboot
        let mut t = 10_000u32;
        for k in 0..50u64 {
            ts.on_message(now0 + 6_000_000 + k * 20_000, t);
            t -= 100;
        }
        assert_eq!(ts.reboots, 1);
    }

    /// The smallest (arrival − boot) is the offset until a TIMESYNC round trip measures it; an
    /// answer that contradicts the bound (another clock) is not taken.
    #[test]
    fn timesync_refines_the_message_bound() {
        let mut ts = TimeSync::default();
        ts.on_message(5_000_000, 1_000).expect("first"); // offset bound 4 000 000 µs
        ts.on_message(5_103_000, 1_100).expect("second"); // delayed 3 ms: bound stays
        assert_eq!(ts.offset_us(), Some(4_000_000));
        // sent at 5.200 s, answered with boot 1.1995 s, back at 5.201 s: offset 4 000 000 − 0
        assert!(ts.on_answer(5_201_000, 5_200_000_000, 1_200_500_000));
        assert_eq!(ts.offset_us(), Some(4_000_000));
        assert_eq!(ts.rtt_us(), Some(1_000));
        // a clock 5 s away
        assert!(!ts.on_answer(5_301_000, 5_300_000_000, 6_300_500_000));
    }
}
