//! Bridge role: the MAVLink link to the autopilot. Publishes attitude and range (time mapped to
//! the companion clock) to the estimator, and sends the estimator's poses as ODOMETRY (or
//! VISION_POSITION_ESTIMATE). The link reconnects by itself with backoff.

use super::ipc::{self, IpcError, IpcSettings};
use super::Stop;
use crate::config::PoseOutput;
use crate::eval::metrics::{percentile, sorted_finite};
use crate::mavlink::{Bridge, BridgeStats};
use crate::tracker::sensors::Sample;
use serde::Serialize;
use std::time::Duration;
use vouch_hal::can::RangeSource;
use vouch_hal::clock::Clock;
use vouch_hal::link::{LinkSpec, LinkStats, ReconnectingLink};
use vouch_hal::payload::{
    flags, AltitudeSample, AltitudeSource, AttitudeSample, Health, ROLE_BRIDGE,
};

/// No HEARTBEAT from the autopilot for this long: health flag NO_AUTOPILOT, µs.
pub const NO_HEARTBEAT_US: u64 = 3_000_000;
/// Pause of an idle loop (links are read without blocking): at most this is added to a pose's
/// latency, µs.
pub const IDLE_PAUSE_US: u64 = 500;

/// Capacity of the latency record (the last this many poses).
const LATENCY_KEEP: usize = 1 << 16;

/// What the bridge role did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BridgeReport {
    pub link: String,
    pub stats: BridgeStats,
    pub link_stats: LinkStats,
    pub poses_sent: u64,
    /// Frame capture → pose bytes written to the link, ms.
    pub e2e_latency_ms_p50: f64,
    pub e2e_latency_ms_p99: f64,
    pub e2e_latency_ms_max: f64,
    pub clock_offset_us: Option<i64>,
    /// DroneCAN rangefinder: valid readings published, readings not valid (too close/far),
    /// read errors.
    pub can_range_readings: u64,
    pub can_range_invalid: u64,
    pub can_range_errors: u64,
    /// Samples or health that could not be published to the other roles (counted, none silent).
    pub ipc_send_errors: u64,
    /// The autopilot (system, component) the bridge locked onto.
    pub locked_autopilot: Option<(u8, u8)>,
    /// Sensor samples the bridge had to drop before they were published.
    pub outbox_overflow: u64,
}

/// What the bridge role runs on.
pub struct BridgeSetup {
    /// The opened link to the autopilot and what it was opened from.
    pub link: ReconnectingLink,
    pub spec: LinkSpec,
    /// The message the poses go out as.
    pub output: PoseOutput,
    /// vouch's own rangefinder, if configured (then the autopilot's range is not used).
    pub can_range: Option<Box<dyn RangeSource>>,
    pub health_period_ms: u64,
    /// Who is trusted, the range ceiling, signing.
    pub trust: crate::mavlink::bridge::BridgeConfig,
}

/// Runs the bridge role until `stop`.
///
/// # Errors
/// iceoryx2 failed.
pub fn run(
    ipc_settings: &IpcSettings,
    setup: BridgeSetup,
    stop: &Stop,
    clock: &dyn Clock,
) -> Result<BridgeReport, IpcError> {
    let BridgeSetup {
        link,
        spec,
        output,
        mut can_range,
        health_period_ms,
        trust,
    } = setup;
    let spec = &spec;
    let max_range_m = trust.max_range_m;
    let mut bridge = Bridge::with_config(link.clone(), link.clone(), trust);
    bridge.output = output;
    let node = ipc_settings.node("vouch-bridge")?;
    let att_pub = ipc::attitude(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| ipc::err("attitude publisher", e))?;
    let alt_pub = ipc::altitude(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| ipc::err("altitude publisher", e))?;
    let pose_sub = ipc::pose(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("pose subscriber", e))?;
    let mut health = ipc::HealthPublisher::new(&node, health_period_ms)?;
    let mut st = Health {
        role: ROLE_BRIDGE,
        ..Health::default()
    };
    let mut lat_us: Vec<u32> = Vec::with_capacity(LATENCY_KEEP);
    let mut lat_next = 0usize;
    let mut last_hb = (0u64, 0u64); // (count, time it changed)
    let has_can = can_range.is_some();
    let (mut can_readings, mut can_invalid, mut can_errors) = (0u64, 0u64, 0u64);
    let mut send_errors = 0u64;
    tracing::info!("bridge: link {spec:?}");
    while !stop.is_set() {
        let now = clock.now_us();
        bridge.receive(now);
        bridge.drain_samples(|s| {
            let sent = match s {
                Sample::Attitude { t_us, att } => att_pub
                    .send_copy(AttitudeSample {
                        time_us: t_us,
                        roll_rad: att.roll_rad,
                        pitch_rad: att.pitch_rad,
                        yaw_rad: att.yaw_rad,
                    })
                    .is_ok(),
                // with a rangefinder of our own, the autopilot's range is not used (one source)
                Sample::Range {
                    t_us,
                    range_m,
                    source,
                } if !has_can => alt_pub
                    .send_copy(AltitudeSample {
                        time_us: t_us,
                        range_m,
                        source: source.code(),
                        _pad: 0,
                    })
                    .is_ok(),
                Sample::Range { .. } => true,
            };
            if !sent {
                send_errors += 1;
            }
        });
        if let Some(r) = can_range.as_mut() {
            loop {
                match r.poll() {
                    Ok(Some(m)) if m.is_valid() && f64::from(m.range_m) <= max_range_m => {
                        can_readings += 1;
                        let sample = AltitudeSample {
                            time_us: m.received_us,
                            range_m: f64::from(m.range_m),
                            source: AltitudeSource::DroneCan.code(),
                            _pad: 0,
                        };
                        if alt_pub.send_copy(sample).is_err() {
                            send_errors += 1;
                        }
                    }
                    Ok(Some(_)) => can_invalid += 1,
                    Ok(None) => break,
                    Err(e) => {
                        can_errors += 1;
                        if can_errors == 1 {
                            tracing::warn!("bridge: rangefinder: {e}");
                        }
                        break;
                    }
                }
            }
        }
        let mut idle = true;
        while let Ok(Some(p)) = pose_sub.receive() {
            idle = false;
            let p = *p.payload();
            bridge.send_pose(&p);
            st.poses += 1;
            tracing::debug!(
                "pose: capture {} published +{} µs sent +{} µs",
                p.capture_time_us,
                p.published_us.saturating_sub(p.capture_time_us),
                clock.now_us().saturating_sub(p.capture_time_us)
            );
            let l = clock
                .now_us()
                .saturating_sub(p.capture_time_us)
                .min(u64::from(u32::MAX)) as u32;
            if lat_us.len() < LATENCY_KEEP {
                lat_us.push(l);
            } else {
                lat_us[lat_next] = l;
                lat_next = (lat_next + 1) % LATENCY_KEEP;
            }
        }
        bridge.poll_out(now);
        // health
        if bridge.stats.heartbeats != last_hb.0 {
            last_hb = (bridge.stats.heartbeats, now);
        }
        let (connected, reconnects) = link.state();
        st.flags = 0;
        if !connected {
            st.flags |= flags::LINK_DOWN;
        }
        if now.saturating_sub(last_hb.1) > NO_HEARTBEAT_US {
            st.flags |= flags::NO_AUTOPILOT;
        }
        if bridge.attitude_at(now).is_err() {
            st.flags |= flags::ATTITUDE_STALE;
        }
        if bridge.height_at(now).is_err() {
            st.flags |= flags::ALTITUDE_STALE;
        }
        st.link_reconnects = reconnects;
        st.bad_input = bridge.stats.bad_frames;
        health.tick(now, &st);
        if idle {
            // links read without blocking: pace the loop (≤ 0.5 ms added to a pose's latency)
            std::thread::sleep(Duration::from_micros(IDLE_PAUSE_US));
        }
    }
    let l = sorted_finite(lat_us.iter().map(|v| f64::from(*v) / 1000.0));
    Ok(BridgeReport {
        link: format!("{spec:?}"),
        poses_sent: st.poses,
        stats: bridge.stats.clone(),
        link_stats: link.stats(),
        e2e_latency_ms_p50: percentile(&l, 0.5),
        e2e_latency_ms_p99: percentile(&l, 0.99),
        e2e_latency_ms_max: l.last().copied().unwrap_or(f64::NAN),
        clock_offset_us: bridge.clock_offset_us(),
        can_range_readings: can_readings,
        can_range_invalid: can_invalid,
        can_range_errors: can_errors,
        ipc_send_errors: send_errors + health.send_errors,
        locked_autopilot: bridge.target(),
        outbox_overflow: bridge.outbox_overflow,
    })
}
