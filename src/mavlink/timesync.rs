//! The autopilot's boot clock mapped to the companion clock. Boot times are `u32` milliseconds
//! that wrap after 49.7 days; the mapping unwraps them, so the arithmetic never overflows. A
//! boot time that steps back, consistently, is a reboot.
//!
//! The two crystals run 20–100 ppm apart, so the true offset (companion − autopilot boot time)
//! moves by up to 0.1 ms every second, in either direction, for as long as vouch runs. The
//! mapping never keeps an old measurement for good. Like PX4's `Timesync`, it keeps measuring
//! the offset:
//!
//! - **TIMESYNC** round trips measure the offset at the round trip's midpoint, uncertain by half
//!   the round trip; the newest answer taken is the offset in use. An answer is taken when its
//!   round trip is at most the one in use plus [`RTT_SLACK_US`] plus twice what the clocks can
//!   have drifted since that one arrived ([`MAX_SKEW_PPM`]): an old answer grows less certain.
//!   So one lucky fast round trip is preferred for a few answers, but it does not lock out a
//!   link whose round trips jitter by a few ms. An answer older than [`SYNC_HOLD_US`] (the
//!   answers stopped), or one the message bound no longer agrees with, is dropped, and the
//!   bound is the offset again.
//! - **The message bound.** Transport only delays, so every message's (arrival − boot time) is
//!   at or above the offset. The bound is the smallest of these over the last [`WINDOW_US`] to
//!   2·[`WINDOW_US`] of autopilot time (two buckets), not over all time. An all-time minimum
//!   freezes while an autopilot that runs slow drags the offset up, and it then refuses every
//!   true TIMESYNC answer as implausible. The window follows drift of either sign: it lags an
//!   autopilot running 100 ppm slow by at most 2·[`WINDOW_US`]·100 ppm = 1 ms. It also
//!   follows a boot clock that jumped forward, as when the autopilot rebooted while the link
//!   was down for longer than its old uptime. A minimum that leaks upward would follow drift
//!   too, but it would never catch up with such a jump. The bound is the offset until TIMESYNC
//!   measures one, and it checks every answer, when it arrives and at every message after. An
//!   answer whose offset lies more than half its round trip plus [`BOUND_SLACK_US`] above the
//!   bound, or more than [`MAX_BELOW_BOUND_US`] below it, is from another clock and refused.
//!
//! A reboot (the boot time steps back) starts both over.

/// A TIMESYNC answer slower than this round trip is not used, µs.
pub const MAX_RTT_US: u64 = 100_000;
/// A round trip this much longer than the one in use may still replace it (plus the drift
/// since), µs.
pub const RTT_SLACK_US: u64 = 500;
/// The largest clock skew between autopilot and companion the mapping is sized for, parts per
/// million (crystals are 20–100 ppm apart).
pub const MAX_SKEW_PPM: u64 = 200;
/// A TIMESYNC offset older than this is no longer used (at [`MAX_SKEW_PPM`] it may be off by
/// 6 ms), companion µs.
pub const SYNC_HOLD_US: u64 = 30_000_000;
/// The message bound is the smallest (arrival − boot time) over the last one to two windows of
/// autopilot time, µs.
pub const WINDOW_US: i64 = 5_000_000;
/// A TIMESYNC offset may exceed the message bound by this plus half its round trip (the
/// midpoint's uncertainty), µs. It covers the boot time's 1 ms granularity and how far the
/// windowed bound can lag an autopilot that runs [`MAX_SKEW_PPM`] slow.
pub const BOUND_SLACK_US: i64 = 1_000 + 2 * WINDOW_US * MAX_SKEW_PPM as i64 / 1_000_000;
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

/// The smallest (arrival − boot time) of the messages in two consecutive buckets of autopilot
/// time, each [`WINDOW_US`] long.
#[derive(Clone, Copy, Debug)]
struct Window {
    /// Unwrapped boot time where the current bucket began, µs.
    start_us: i64,
    /// The current bucket's minimum, µs.
    min_us: i64,
    /// The previous bucket's minimum, µs.
    prev_us: Option<i64>,
}

impl Window {
    fn new(boot_us: i64, obs_us: i64) -> Self {
        Self {
            start_us: boot_us,
            min_us: obs_us,
            prev_us: None,
        }
    }

    /// Adds one message; a boot time two windows past the bucket's start (a gap, or a clock
    /// that jumped forward) starts over.
    fn add(&mut self, boot_us: i64, obs_us: i64) {
        let age = boot_us.saturating_sub(self.start_us);
        if age >= 2 * WINDOW_US {
            *self = Self::new(boot_us, obs_us);
        } else if age >= WINDOW_US {
            *self = Self {
                start_us: boot_us,
                min_us: obs_us,
                prev_us: Some(self.min_us),
            };
        } else {
            self.min_us = self.min_us.min(obs_us);
        }
    }

    fn bound_us(&self) -> i64 {
        self.prev_us.map_or(self.min_us, |p| p.min(self.min_us))
    }
}

/// The offset one TIMESYNC round trip measured.
#[derive(Clone, Copy, Debug)]
struct Sync {
    /// companion µs − autopilot boot µs.
    off_us: i64,
    /// The round trip it was measured with, µs.
    rtt_us: u64,
    /// Companion time the answer arrived, µs.
    at_us: u64,
}

/// What the clocks can have drifted apart in `dt_us` at [`MAX_SKEW_PPM`], µs.
fn max_drift_us(dt_us: u64) -> u64 {
    dt_us.saturating_mul(MAX_SKEW_PPM) / 1_000_000
}

/// The autopilot clock → companion clock mapping.
#[derive(Clone, Debug, Default)]
pub struct TimeSync {
    /// The message bound (companion µs − autopilot boot µs) over the recent windows.
    window: Option<Window>,
    /// The newest message's raw boot time and its unwrapped value, ms.
    last: Option<(u32, i64)>,
    /// A step back seen but not yet confirmed: the candidate clock's newest raw boot time and
    /// how many messages agreed with it.
    candidate: Option<(u32, u32)>,
    /// Messages whose time agreed with neither the current clock nor a confirmed reboot.
    pub rejected: u64,
    /// The offset from our newest TIMESYNC round trip in use.
    sync: Option<Sync>,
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
            self.window = None;
            self.sync = None;
        }
        if newest {
            self.last = Some((boot_ms, unwrapped_ms));
        }
        let boot_us = unwrapped_ms.saturating_mul(1000);
        let obs = (now_us as i64).saturating_sub(boot_us);
        match &mut self.window {
            Some(w) => w.add(boot_us, obs),
            None => self.window = Some(Window::new(boot_us, obs)),
        }
        // an old answer, or one the bound now contradicts (the clock jumped), is dropped
        if self.sync.is_some_and(|s| {
            now_us.saturating_sub(s.at_us) > SYNC_HOLD_US || !self.plausible(s.off_us, s.rtt_us)
        }) {
            self.sync = None;
        }
        let off = self.offset_us().unwrap_or(obs);
        Some(Mapped {
            t_us: boot_us.saturating_add(off).max(0) as u64,
            rebooted,
        })
    }

    /// Our TIMESYNC request sent at companion `ts1_ns`, answered with the autopilot's `tc1_ns`
    /// (its 64-bit boot clock, ns), received at `now_us`: the offset at the round trip's
    /// midpoint, used when the round trip is short, the offset agrees with the message bound
    /// and the offset in use is not more certain. Returns whether it was taken.
    pub fn on_answer(&mut self, now_us: u64, ts1_ns: i64, tc1_ns: i64) -> bool {
        let now_ns = (now_us as i64).saturating_mul(1000);
        if ts1_ns <= 0 || ts1_ns > now_ns {
            return false;
        }
        let rtt_us = ((now_ns - ts1_ns) / 1000) as u64;
        let mid_us = (ts1_ns / 1000).saturating_add(now_us as i64) / 2;
        let off = mid_us.saturating_sub(tc1_ns / 1000);
        let plausible = self.plausible(off, rtt_us);
        let better = self.sync.is_none_or(|s| {
            let drift = max_drift_us(now_us.saturating_sub(s.at_us));
            rtt_us <= s.rtt_us + RTT_SLACK_US + 2 * drift
        });
        if rtt_us < MAX_RTT_US && plausible && better {
            self.sync = Some(Sync {
                off_us: off,
                rtt_us,
                at_us: now_us,
            });
            true
        } else {
            false
        }
    }

    /// A TIMESYNC offset measured with round trip `rtt_us` agrees with the message bound (or
    /// there is none yet).
    fn plausible(&self, off_us: i64, rtt_us: u64) -> bool {
        let above = BOUND_SLACK_US.saturating_add((rtt_us / 2) as i64);
        self.window.is_none_or(|w| {
            let bound = w.bound_us();
            off_us <= bound.saturating_add(above)
                && off_us >= bound.saturating_sub(MAX_BELOW_BOUND_US)
        })
    }

    /// companion µs − autopilot boot µs in use: the TIMESYNC offset when there is a recent one,
    /// else the message bound.
    pub fn offset_us(&self) -> Option<i64> {
        self.sync
            .map(|s| s.off_us)
            .or(self.window.map(|w| w.bound_us()))
    }

    /// The round trip of the TIMESYNC offset in use, µs.
    pub fn rtt_us(&self) -> Option<u64> {
        self.sync.map(|s| s.rtt_us)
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

    /// A deterministic pseudo-random sequence in `0..n` (a linear congruential generator).
    fn jitter(state: &mut u64, n: u64) -> u64 {
        *state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (*state >> 33) % n
    }

    /// A link to an autopilot whose clock runs at `rate` × the companion's: ATTITUDE at 50 Hz
    /// delayed by `delay(k)` µs, a TIMESYNC every 10 s whose request and answer take
    /// `legs(n)` µs. Returns the worst |mapped time − true send time| after the first minute,
    /// µs, and the mapping.
    fn drift(
        rate: f64,
        seconds: u64,
        mut delay: impl FnMut(u64) -> u64,
        mut legs: impl FnMut(u64) -> (u64, u64),
    ) -> (i64, TimeSync) {
        let mut ts = TimeSync::default();
        let mut worst = 0i64;
        for k in 0..seconds * 50 {
            let sent = 1_000_000 + k * 20_000;
            let boot_ms = (sent as f64 * rate / 1000.0) as u32;
            let arrival = sent + delay(k);
            let m = ts.on_message(arrival, boot_ms).expect("mapped");
            assert!(!m.rebooted);
            if k % 500 == 0 {
                let (up, down) = legs(k / 500);
                let tc1 = ((arrival + up) as f64 * rate * 1000.0) as i64;
                ts.on_answer(arrival + up + down, arrival as i64 * 1000, tc1);
            }
            if k > 50 * 60 {
                worst = worst.max((m.t_us as i64 - sent as i64).abs());
            }
        }
        (worst, ts)
    }

    /// The worst stamp error a mapping may show: the boot time's 1 ms granularity, half the
    /// most lopsided round trip (`lopsided_us`: request leg − answer leg, or the reverse), and
    /// what `ppm` of skew drifts over an answer's hold (µs).
    fn budget(lopsided_us: u64, ppm: f64, hold_us: u64) -> i64 {
        (1_000 + lopsided_us / 2) as i64 + (hold_us as f64 * ppm.abs() * 1e-6) as i64
    }

    /// An autopilot clock 50 ppm slow drags the offset up by 50 µs every second: after an
    /// hour the stamps still match the send times, within the boot time's 1 ms granularity.
    /// Before: the bound froze at its first value and refused every TIMESYNC after a minute,
    /// 177 ms off after the hour.
    #[test]
    fn follows_an_autopilot_clock_50_ppm_slow_for_an_hour() {
        let (worst, ts) = drift(1.0 - 50e-6, 3_600, |_| 2_000, |_| (2_000, 2_000));
        assert!(
            worst < budget(0, 50.0, 10_000_000),
            "stamps off by {worst} µs"
        );
        assert_eq!(ts.rtt_us(), Some(4_000));
    }

    /// An autopilot clock 50 ppm fast, one lucky 1 ms round trip at the start and then 2–8 ms
    /// round trips, lopsided, with 1–6 ms of transport delay on every message: for an hour the
    /// stamps stay within what the round trips' lopsidedness allows. Before: every answer after
    /// the first was refused for its round trip, and the first offset was used for good.
    #[test]
    fn follows_an_autopilot_clock_50_ppm_fast_through_round_trip_jitter() {
        let (mut a, mut b) = (1u64, 2u64);
        let (worst, ts) = drift(
            1.0 + 50e-6,
            3_600,
            |_| 1_000 + jitter(&mut a, 5_000),
            |n| {
                if n == 0 {
                    (500, 500)
                } else {
                    (1_000 + jitter(&mut b, 5_000), 1_000 + jitter(&mut b, 2_000))
                }
            },
        );
        // request legs 1–6 ms, answer legs 1–3 ms: 5 ms lopsided at most
        let most = budget(5_000, 50.0, SYNC_HOLD_US);
        assert!(worst < most, "stamps off by {worst} µs (at most {most})");
        assert!(ts.rtt_us().is_some_and(|r| r > 1_000), "{:?}", ts.rtt_us());
    }

    /// 20 and 100 ppm, slow and fast, for three hours, through jittered transport and round
    /// trips: the stamps stay within what the granularity, the round trips and the drift over
    /// an answer's hold allow, and an answer from a clock 5 s away is still refused at the end.
    #[test]
    fn follows_20_to_100_ppm_either_way_for_three_hours() {
        for ppm in [-100.0, -20.0, 20.0, 100.0] {
            let (mut a, mut b) = (7u64, 11u64);
            let (worst, mut ts) = drift(
                1.0 + ppm * 1e-6,
                3 * 3_600,
                |_| 500 + jitter(&mut a, 4_000),
                |_| (500 + jitter(&mut b, 3_000), 500 + jitter(&mut b, 3_000)),
            );
            let most = budget(3_000, ppm, SYNC_HOLD_US);
            assert!(
                worst < most,
                "{ppm} ppm: stamps off by {worst} µs (at most {most})"
            );
            let now = 1_000_000 + 3 * 3_600 * 1_000_000u64;
            let off = ts.offset_us().expect("offset");
            let other = (now as i64 - 1_000 - off) * 1000 - 5_000_000_000;
            assert!(
                !ts.on_answer(now, (now as i64 - 2_000) * 1000, other),
                "{ppm} ppm: a clock 5 s away"
            );
        }
    }

    /// The autopilot rebooted while the link was down for longer than its old uptime: its boot
    /// time moved forward, not back, and the offset jumped by 40 s. The old TIMESYNC offset is
    /// dropped, the message bound is used, and the next answer is taken. Before: the all-time
    /// minimum kept the old offset and refused every answer from the new clock.
    #[test]
    fn follows_a_boot_clock_that_jumped_forward() {
        let mut ts = TimeSync::default();
        // up for 20 s, booted at companion 1 s, 2 ms transport delay
        for k in 0..1_000u64 {
            let sent = 1_000_000 + 20_000 * k;
            ts.on_message(sent + 2_000, ((sent - 1_000_000) / 1000) as u32);
        }
        assert!(ts.on_answer(21_004_000, 21_000_000_000, 20_002_000_000));
        assert_eq!(ts.offset_us(), Some(1_000_000));
        // the link is down from 21 s to 81 s; the autopilot rebooted at companion 41 s, so its
        // boot time is 40 s when the link is back (it was 20 s)
        let mut worst = 0i64;
        for k in 0..1_000u64 {
            let sent = 81_000_000 + 20_000 * k;
            let boot_ms = ((sent - 41_000_000) / 1000) as u32;
            let m = ts.on_message(sent + 2_000, boot_ms).expect("mapped");
            assert!(!m.rebooted);
            worst = worst.max((m.t_us as i64 - sent as i64).abs());
            if k == 500 {
                let (ts1, tc1) = (sent as i64 + 2_000, sent as i64 - 41_000_000 + 4_000);
                assert!(
                    ts.on_answer(sent + 6_000, ts1 * 1000, tc1 * 1000),
                    "new clock"
                );
                assert_eq!(ts.offset_us(), Some(41_000_000));
            }
        }
        assert!(worst <= 2_000, "stamps off by {worst} µs");
        assert_eq!(ts.reboots, 0);
    }
}
