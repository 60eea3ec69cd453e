//! Clocks. The companion clock is CLOCK_MONOTONIC in µs: one time base for every process of a
//! `vouch run` (roles in separate processes agree on it) and the base V4L2 stamps frames in.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// A monotonic µs clock.
pub trait Clock: Send + Sync {
    fn now_us(&self) -> u64;
}

/// CLOCK_MONOTONIC, µs.
#[derive(Clone, Copy, Debug, Default)]
pub struct MonotonicClock;

/// CLOCK_MONOTONIC now, ns.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given; CLOCK_MONOTONIC always exists on
    // Linux, so the call cannot fail with a valid pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// CLOCK_MONOTONIC now, µs.
pub fn monotonic_us() -> u64 {
    monotonic_ns() / 1000
}

impl Clock for MonotonicClock {
    fn now_us(&self) -> u64 {
        monotonic_us()
    }
}

/// A clock set by hand (lock-step tests, simulation).
#[derive(Clone, Debug, Default)]
pub struct ManualClock(Arc<AtomicU64>);

impl ManualClock {
    pub fn set_us(&self, t: u64) {
        self.0.store(t, Ordering::SeqCst);
    }
    pub fn advance_us(&self, dt: u64) {
        self.0.fetch_add(dt, Ordering::SeqCst);
    }
}

impl Clock for ManualClock {
    fn now_us(&self) -> u64 {
        self.0.load(Ordering::SeqCst)
    }
}
