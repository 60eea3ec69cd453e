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
    flags, AltitudeSample, AltitudeSource, AttitudeSample, Health, VelocitySample, ROLE_BRIDGE,
    ROLE_ESTIMATOR,
};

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
    /// The delay to give the autopilot (VISO_DELAY_MS, EKF2_EV_DELAY): the median over blocks
    /// of 100 poses of each block's smallest capture → sent latency, ms. ArduPilot maps
    /// time_usec to its clock with the smallest transit of each 100 messages
    /// (JitterCorrection), so a pose is placed at capture + that minimum; the EKF's delay
    /// parameter should then be this minimum, not the median or p99.
    pub viso_delay_ms: f64,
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
    /// A flight log the MAVLink vouch sends is recorded to.
    pub recorder: Option<crate::flightlog::Recorder>,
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
        recorder,
    } = setup;
    let spec = &spec;
    let max_range_m = trust.max_range_m;
    let tx = crate::flightlog::Tee::new(link.clone(), recorder.is_some());
    let mut bridge = Bridge::with_config(link.clone(), tx, trust);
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
    let vel_pub = ipc::velocity(&node)?
        .publisher_builder()
        .create()
        .map_err(|e| ipc::err("velocity publisher", e))?;
    let pose_sub = ipc::pose(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("pose subscriber", e))?;
    // the estimator's health, for the ground-station status
    let health_sub = ipc::health(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::err("health subscriber", e))?;
    let mut health = ipc::HealthPublisher::new(&node, health_period_ms)?;
    let mut st = Health {
        role: ROLE_BRIDGE,
        ..Health::default()
    };
    let mut lat_us: Vec<u32> = Vec::with_capacity(LATENCY_KEEP);
    let mut lat_next = 0usize;
    let has_can = can_range.is_some();
    let (mut can_readings, mut can_invalid, mut can_errors) = (0u64, 0u64, 0u64);
    let mut send_errors = 0u64;
    tracing::info!("bridge: link {spec:?}");
    let started_us = clock.now_us();
    let mut warned = false;
    while !stop.is_set() {
        let now = clock.now_us();
        if !warned && now.saturating_sub(started_us) >= STARTUP_CHECK_US {
            warned = true;
            startup_warnings(&bridge.stats, has_can || can_readings > 0, spec);
        }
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
                Sample::Velocity { t_us, v_ne_m_s } => vel_pub
                    .send_copy(VelocitySample {
                        time_us: t_us,
                        v_north_m_s: v_ne_m_s[0],
                        v_east_m_s: v_ne_m_s[1],
                    })
                    .is_ok(),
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
            bridge.send_pose(clock.now_us(), &p);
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
        while let Ok(Some(h)) = health_sub.receive() {
            let h = *h.payload();
            if h.role == ROLE_ESTIMATOR {
                bridge.set_estimator_health(h.flags, h.reason);
            }
        }
        bridge.poll_out(now);
        if let Some(r) = &recorder {
            r.mavlink_out(now, &bridge.writer_mut().take());
        }
        // health
        let (connected, reconnects) = link.state();
        st.flags = bridge.flags(now);
        if !connected {
            st.flags |= flags::LINK_DOWN;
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
        viso_delay_ms: delay_advice_ms(&lat_us),
        clock_offset_us: bridge.clock_offset_us(),
        can_range_readings: can_readings,
        can_range_invalid: can_invalid,
        can_range_errors: can_errors,
        ipc_send_errors: send_errors + health.send_errors,
        locked_autopilot: bridge.target(),
        outbox_overflow: bridge.outbox_overflow,
    })
}

/// How long after start the bridge checks that the autopilot is heard and streams, µs.
pub const STARTUP_CHECK_US: u64 = 5_000_000;

/// Logs what is missing [`STARTUP_CHECK_US`] after start: no HEARTBEAT, no attitude, no
/// rangefinder (the run summary repeats them at the end).
fn startup_warnings(st: &crate::mavlink::BridgeStats, own_range: bool, spec: &LinkSpec) {
    let s = STARTUP_CHECK_US / 1_000_000;
    if st.heartbeats == 0 {
        tracing::warn!("bridge: no HEARTBEAT on {spec:?} after {s} s: is the autopilot connected, on this port and baud, sending MAVLink 2?");
    } else if st.attitude + st.attitude_quaternion == 0 {
        tracing::warn!("bridge: no ATTITUDE after {s} s: the autopilot did not answer SET_MESSAGE_INTERVAL (check the port's SRn_ rates or its MAVLink forwarding)");
    }
    if st.heartbeats > 0 && st.distance_sensor + st.rangefinder == 0 && !own_range {
        tracing::warn!("bridge: no rangefinder after {s} s: no DISTANCE_SENSOR (orientation 25 = down) or RANGEFINDER from the autopilot; check RNGFND1_TYPE / RNGFND1_ORIENT = 25 (vouch doctor shows the parameters)");
    }
}

/// Messages per block of ArduPilot's JitterCorrection (its `convergence_loops`).
pub const JITTER_BLOCK: usize = 100;

/// The delay an autopilot should assume for poses of these latencies (µs, in arrival order),
/// ms: the median of each [`JITTER_BLOCK`]'s minimum (the smallest of all when fewer); NaN
/// when there is none.
pub fn delay_advice_ms(lat_us: &[u32]) -> f64 {
    if lat_us.len() < JITTER_BLOCK {
        return lat_us
            .iter()
            .min()
            .map_or(f64::NAN, |m| f64::from(*m) / 1000.0);
    }
    let mins = sorted_finite(
        lat_us
            .chunks_exact(JITTER_BLOCK)
            .filter_map(|c| c.iter().min())
            .map(|m| f64::from(*m) / 1000.0),
    );
    percentile(&mins, 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delay_advice_is_the_typical_block_minimum() {
        assert!(delay_advice_ms(&[]).is_nan());
        assert_eq!(delay_advice_ms(&[12_000, 9_000, 30_000]), 9.0);
        // 5 blocks: each has a 8–12 ms floor and spikes to 40 ms; the advice is the median floor
        let mut l = Vec::new();
        for b in 0..5u32 {
            for k in 0..JITTER_BLOCK as u32 {
                l.push(if k == 50 {
                    8_000 + b * 1_000
                } else {
                    15_000 + (k % 7) * 4_000
                });
            }
        }
        assert_eq!(delay_advice_ms(&l), 10.0);
    }
}
