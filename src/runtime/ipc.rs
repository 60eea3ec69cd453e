//! The iceoryx2 side of the runtime: configuration (loaded explicitly: iceoryx2 does not look
//! in configs/), and the services with their QoS.
//!
//! QoS (why):
//! - frames: no history, subscriber buffer 2, safe overflow. A late frame is worth less than
//!   the newest; the estimator takes the newest and counts the ones it skipped.
//! - attitude: buffer 64 (50 Hz × 1.28 s, the bridge's ring), history 16 so an estimator that
//!   (re)starts has the last 320 ms at once.
//! - altitude: buffer 32, history 8.
//! - pose: buffer 16, history 1 (a monitor sees the latest at once).
//! - health: buffer 16, history 3 (one per role), up to 4 publishers.
//! - events: frames (camera → estimator), pose (estimator → bridge); the waits have deadlines.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::os::unix::ffi::OsStrExt;
use std::path::Path;
use vouch_hal::payload::{
    service, AltitudeSample, AttitudeSample, FrameHeader, Health, PoseSample, VelocitySample,
};

pub type Svc = ipc::Service;
pub type FramePublisher = Publisher<Svc, [u8], FrameHeader>;
pub type FrameSubscriber = Subscriber<Svc, [u8], FrameHeader>;

/// How the roles reach each other.
#[derive(Clone, Debug)]
pub struct IpcSettings {
    pub config: iceoryx2::config::Config,
    /// Where the configuration came from, for the log.
    pub source: String,
}

/// An iceoryx2 failure: what was being made or used, and iceoryx2's own description.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 {what}: {detail}")]
pub struct IpcError {
    pub what: String,
    pub detail: String,
}

/// An [`IpcError`] on `what` from iceoryx2's error `e`.
pub fn err(what: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError {
        what: what.to_string(),
        detail: format!("{e:?}"),
    }
}

impl IpcSettings {
    /// Loads `file` (or iceoryx2's defaults), then sets the file prefix if given (tests use a
    /// unique one; two `vouch run`s with different prefixes do not see each other).
    ///
    /// # Errors
    /// Unreadable or invalid file, bad prefix.
    pub fn load(file: Option<&Path>, prefix: Option<&str>) -> Result<Self, IpcError> {
        let (mut config, source) = match file {
            Some(p) => {
                if !p.is_file() {
                    return Err(IpcError {
                        what: format!("config {}", p.display()),
                        detail: "no such file".into(),
                    });
                }
                let fp = FilePath::new(p.as_os_str().as_bytes())
                    .map_err(|e| err(&format!("config path {}", p.display()), e))?;
                (
                    iceoryx2::config::Config::from_file(&fp)
                        .map_err(|e| err(&format!("config {}", p.display()), e))?,
                    p.display().to_string(),
                )
            }
            None => (
                iceoryx2::config::Config::default(),
                "built-in defaults".into(),
            ),
        };
        if let Some(pf) = prefix {
            config.global.prefix =
                FileName::new(pf.as_bytes()).map_err(|e| err(&format!("prefix '{pf}'"), e))?;
        }
        Ok(Self { config, source })
    }

    /// A node of this process (one per role thread: ports stay on the thread that made them).
    ///
    /// # Errors
    /// Shared-memory or permission problems.
    pub fn node(&self, name: &str) -> Result<Node<Svc>, IpcError> {
        let n = NodeName::new(name).map_err(|e| err("node name", e))?;
        NodeBuilder::new()
            .name(&n)
            .config(&self.config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| err("node", e))
    }
}

fn name(s: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(s).map_err(|e| err("service name", e))
}

/// Frames: `[u8]` slices with a [`FrameHeader`].
///
/// # Errors
/// Incompatible existing service (another build's types), shared memory.
pub fn frames(
    node: &Node<Svc>,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], FrameHeader>,
    IpcError,
> {
    node.service_builder(&name(service::FRAMES)?)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .history_size(0)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .max_publishers(1)
        .max_subscribers(4)
        .open_or_create()
        .map_err(|e| err("frames service", e))
}

macro_rules! typed_service {
    ($fn:ident, $ty:ty, $name:expr, $buf:expr, $hist:expr, $pubs:expr) => {
        /// A typed service (see the module's QoS notes).
        ///
        /// # Errors
        /// Incompatible existing service, shared memory.
        pub fn $fn(
            node: &Node<Svc>,
        ) -> Result<
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, $ty, ()>,
            IpcError,
        > {
            node.service_builder(&name($name)?)
                .publish_subscribe::<$ty>()
                .history_size($hist)
                .subscriber_max_buffer_size($buf)
                .enable_safe_overflow(true)
                .max_publishers($pubs)
                .max_subscribers(8)
                .open_or_create()
                .map_err(|e| err($name, e))
        }
    };
}

typed_service!(attitude, AttitudeSample, service::ATTITUDE, 64, 16, 1);
typed_service!(altitude, AltitudeSample, service::ALTITUDE, 32, 8, 1);
typed_service!(velocity, VelocitySample, service::VELOCITY, 16, 4, 1);
typed_service!(pose, PoseSample, service::POSE, 16, 1, 1);
typed_service!(health, Health, service::HEALTH, 16, 3, 4);

/// An event service.
///
/// # Errors
/// Shared memory.
pub fn event(
    node: &Node<Svc>,
    service_name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, IpcError> {
    node.service_builder(&name(service_name)?)
        .event()
        .max_notifiers(2)
        .max_listeners(4)
        .open_or_create()
        .map_err(|e| err(service_name, e))
}

/// Notifier on an event service.
///
/// # Errors
/// Shared memory.
pub fn notifier(node: &Node<Svc>, service_name: &str) -> Result<Notifier<Svc>, IpcError> {
    event(node, service_name)?
        .notifier_builder()
        .create()
        .map_err(|e| err(service_name, e))
}

/// Listener on an event service.
///
/// # Errors
/// Shared memory.
pub fn listener(node: &Node<Svc>, service_name: &str) -> Result<Listener<Svc>, IpcError> {
    event(node, service_name)?
        .listener_builder()
        .create()
        .map_err(|e| err(service_name, e))
}

/// Publishes a role's health every period and whenever its flags change.
pub struct HealthPublisher {
    publisher: Publisher<Svc, Health, ()>,
    period_us: u64,
    next_us: u64,
    last_flags: u32,
    /// Health samples that could not be published.
    pub send_errors: u64,
}

impl HealthPublisher {
    /// # Errors
    /// Shared memory.
    pub fn new(node: &Node<Svc>, period_ms: u64) -> Result<Self, IpcError> {
        Ok(Self {
            publisher: health(node)?
                .publisher_builder()
                .create()
                .map_err(|e| err("health publisher", e))?,
            period_us: period_ms.max(10) * 1000,
            next_us: 0,
            last_flags: u32::MAX,
            send_errors: 0,
        })
    }

    /// Publishes when due or when the flags changed; returns the sample when it was due.
    pub fn tick(&mut self, now_us: u64, h: &Health) -> Option<Health> {
        if now_us >= self.next_us || h.flags != self.last_flags {
            self.next_us = now_us.saturating_add(self.period_us);
            self.last_flags = h.flags;
            let mut s = *h;
            s.time_us = now_us;
            if let Err(e) = self.publisher.send_copy(s) {
                self.send_errors += 1;
                if self.send_errors == 1 {
                    tracing::warn!("health: cannot publish: {e:?}");
                }
            }
            return Some(s);
        }
        None
    }
}

/// Removes what dead vouch processes left in shared memory (a killed role), so a restarted
/// role can take its place.
/// A live vouch process on this iceoryx2 prefix: its node name and process id.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LiveNode {
    pub name: String,
    pub pid: Option<i64>,
}

impl IpcSettings {
    /// The iceoryx2 file prefix these settings use (runs with different prefixes do not see
    /// each other).
    pub fn prefix(&self) -> String {
        self.config.global.prefix.to_string()
    }
}

/// The live nodes of other processes on these settings' prefix whose name starts with
/// "vouch-" (this process's own nodes are left out).
pub fn live_vouch_nodes(settings: &IpcSettings) -> Vec<LiveNode> {
    use iceoryx2::node::NodeView;
    let me = i64::from(std::process::id());
    let mut out = Vec::new();
    // a listing that fails reads as "nothing found": the caller's own service creation then
    // reports iceoryx2's error
    let _ = Node::<Svc>::list(&settings.config, |state| {
        if let NodeState::Alive(view) = state {
            let pid = view.id().pid::<Svc>().ok().map(|p| i64::from(p.value()));
            let name = view
                .details()
                .as_ref()
                .map(|d| d.name().to_string())
                .unwrap_or_default();
            if name.starts_with("vouch-") && pid != Some(me) {
                out.push(LiveNode { name, pid });
            }
        }
        CallbackProgression::Continue
    });
    out
}

pub fn cleanup_dead_nodes(settings: &IpcSettings) -> usize {
    let mut n = 0;
    let _ = Node::<Svc>::list(&settings.config, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                n += 1;
            }
        }
        CallbackProgression::Continue
    });
    n
}
