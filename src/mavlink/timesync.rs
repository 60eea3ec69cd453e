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
/// A boot time this much earlier than the last one is a reboot (smaller steps back are
/// reordered messages), ms.
pub const REBOOT_STEP_MS: u32 = 1_000;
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
    /// Offset from our TIMESYNC round trips with the round trip it was measured with, µs.
    sync: Option<(i64, u64)>,
    pub reboots: u64,
}

impl TimeSync {
    /// Maps a message's `time_boot_ms` received at companion time `now_us`.
    ///
    /// The boot time is unwrapped by the signed difference to the newest one (so 2³² ms of
    /// uptime is not a step back). A reboot is a boot time that steps back by more than
    /// [`REBOOT_STEP_MS`].
    pub fn on_message(&mut self, now_us: u64, boot_ms: u32) -> Mapped {
        let step = REBOOT_STEP_MS as i64;
        let (unwrapped_ms, rebooted, newest) = match self.last {
            None => (i64::from(boot_ms), false, true),
            Some((raw, unwrapped)) => {
                let delta = i64::from(boot_ms.wrapping_sub(raw) as i32);
                if delta < -step {
                    (i64::from(boot_ms), true, true)
                } else {
                    (unwrapped + delta, false, delta >= 0)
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
        Mapped {
            t_us: boot_us.saturating_add(off).max(0) as u64,
            rebooted,
        }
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
        let a = ts.on_message(now0, start_ms);
        assert!(!a.rebooted);
        // 600 ms later the boot time has wrapped to 99 ms
        let b = ts.on_message(now0 + 600_000, start_ms.wrapping_add(600));
        assert!(!b.rebooted, "a wrap is not a reboot");
        assert_eq!(b.t_us - a.t_us, 600_000);
        assert_eq!(ts.reboots, 0);
        // 5 s later, a reboot: back to half a second of uptime
        ts.on_message(now0 + 5_500_000, 5_000);
        let r = ts.on_message(now0 + 5_600_000, 500);
        assert!(r.rebooted);
        assert_eq!(ts.reboots, 1);
        // a message 10 ms older than the newest is not a reboot
        let d = ts.on_message(now0 + 5_610_000, 510);
        let e = ts.on_message(now0 + 5_611_000, 500);
        assert!(!d.rebooted && !e.rebooted);
        assert_eq!(d.t_us - e.t_us, 10_000);
    }

    /// The smallest (arrival − boot) is the offset until a TIMESYNC round trip measures it; an
    /// answer that contradicts the bound (another clock) is not taken.
    #[test]
    fn timesync_refines_the_message_bound() {
        let mut ts = TimeSync::default();
        ts.on_message(5_000_000, 1_000); // offset bound 4 000 000 µs
        ts.on_message(5_103_000, 1_100); // delayed 3 ms: bound stays
        assert_eq!(ts.offset_us(), Some(4_000_000));
        // sent at 5.200 s, answered with boot 1.1995 s, back at 5.201 s: offset 4 000 000 − 0
        assert!(ts.on_answer(5_201_000, 5_200_000_000, 1_200_500_000));
        assert_eq!(ts.offset_us(), Some(4_000_000));
        assert_eq!(ts.rtt_us(), Some(1_000));
        // a clock 5 s away
        assert!(!ts.on_answer(5_301_000, 5_300_000_000, 6_300_500_000));
    }
}
