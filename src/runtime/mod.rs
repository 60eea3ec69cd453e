//! The companion runtime (`vouch run`): three roles — camera, bridge, estimator — talking only
//! through iceoryx2 services ([`ipc`]), each a thread of one process by default or its own
//! process (`vouch run --role …`), each driven by a `hal::Clock`. The roles are adapters: the
//! estimator's work is [`crate::tracker::FrameStep`], the bridge's [`crate::mavlink::Bridge`].
//! The real-time simulated world behind `camera = "sim"` / `link = "sim"` is
//! `vouch_sim::world`.

pub mod bridge;
pub mod camera;
pub mod estimator;
pub mod ipc;
pub mod live;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Stop flag shared by the roles of one run (set by Ctrl-C, `--duration-s`, or a role that
/// ended).
#[derive(Clone, Debug, Default)]
pub struct Stop(Arc<AtomicBool>);

impl Stop {
    pub fn stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst) || signal_received()
    }
}

static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    SIGNALLED.store(true, Ordering::SeqCst);
}

/// Installs SIGINT/SIGTERM handlers that ask every role to stop (a systemd stop or Ctrl-C ends
/// the run cleanly, with its summary).
pub fn install_signal_handlers() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

pub fn signal_received() -> bool {
    SIGNALLED.load(Ordering::SeqCst)
}
