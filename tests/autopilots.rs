//! vouch's bridge against each simulated firmware over real MAVLink bytes: the covariance
//! reaches each EKF as the stated σ, the EKF origin is set once and only when missing, the
//! ground station hears state changes, PX4's EKF2 rules take vouch's ODOMETRY.

mod common;
use common::hovering_vehicle as truth;
use vouch::core::{Attitude, Cov2, NoEstimate};
use vouch::mavlink::bridge::{BridgeConfig, Origin};
use vouch::mavlink::firmware::{CovarianceMode, Family, IngestRule};
use vouch::mavlink::Bridge;
use vouch::tracker::pose::pose_cov21;
use vouch_hal::mavio::{pipe, ByteQueue};
use vouch_hal::payload::{flags, PoseSample};
use vouch_sim::autopilot::SimAutopilot;
use vouch_sim::ekf_ingest::{IngestParams, SimFirmware};
use vouch_sim::sensors::{AltimeterModel, ImuModel};

type Ap = SimAutopilot<ByteQueue, ByteQueue>;
type Br = Bridge<ByteQueue, ByteQueue>;

fn pair(fw: SimFirmware, cfg: BridgeConfig) -> (Ap, Br) {
    let (a, b) = pipe();
    let mut ap = SimAutopilot::new(
        a.rx,
        a.tx,
        1,
        ImuModel::default(),
        AltimeterModel::default(),
    );
    ap.set_params(IngestParams::defaults(fw));
    (ap, Bridge::with_config(b.rx, b.tx, cfg))
}

/// The stated horizontal covariance of the `k`-th pose: σ growing from 0.25 m, correlated.
fn stated(k: u64) -> Cov2 {
    let k = k as f64;
    let mut c = Cov2::from_sigmas(0.25 + 0.01 * k, 0.2 + 0.005 * k);
    c.add_outer(&nalgebra::Vector2::new(0.03, -0.01), 1.0);
    c
}

/// Both sides in lock-step at 200 Hz; a pose every 100 ms from `pose_from_us` on, with the
/// stated covariance [`stated`].
fn fly(ap: &mut Ap, br: &mut Br, to_us: u64, pose_from_us: Option<u64>) {
    let att = Attitude::from_deg(2.9, -4.6, 68.8);
    let mut t = 0;
    while t <= to_us {
        ap.step(t, &truth(t));
        br.receive(t);
        if let Some(from) = pose_from_us.filter(|f| t >= *f && (t - f) % 100_000 == 0) {
            let c = stated((t - from) / 100_000);
            br.send_pose(
                t,
                &PoseSample {
                    capture_time_us: t,
                    published_us: t,
                    position_ned_m: [3.0, -2.0, -42.0],
                    attitude_rad: [att.roll_rad, att.pitch_rad, att.yaw_rad],
                    pose_covariance: pose_cov21(&c, 0.03f64.powi(2), [1e-6, 1e-6, 4e-4]),
                    reset_counter: 0,
                    quality: 60,
                    inliers: 60,
                },
            );
        }
        br.poll_out(t);
        ap.receive(t);
        t += 5_000;
    }
}

#[test]
fn every_firmware_takes_the_stated_sigma_when_the_bridge_knows_it() {
    for fw in [
        SimFirmware::ArduPilot46,
        SimFirmware::ArduPilot48,
        SimFirmware::Px4,
    ] {
        let (mut ap, mut br) = pair(fw, BridgeConfig::default());
        fly(&mut ap, &mut br, 6_000_000, Some(1_000_000));
        let f = br.firmware();
        let want_family = if fw.is_px4() {
            Family::Px4
        } else {
            Family::ArduPilot
        };
        assert_eq!(f.family, want_family, "{fw:?}");
        let v = f.version.expect("AUTOPILOT_VERSION answered");
        assert_eq!(
            (u32::from(v.major) << 24)
                | (u32::from(v.minor) << 16)
                | (u32::from(v.patch) << 8)
                | 255,
            fw.flight_sw_version()
        );
        // the first poses go out before AUTOPILOT_VERSION is back: from 1.5 s on the bridge
        // knows the firmware
        let known: Vec<_> = ap.received.iter().filter(|r| r.t_us >= 1_500_000).collect();
        assert!(known.len() >= 40, "{fw:?}: {} poses", known.len());
        for r in known {
            assert!(r.verdict.accepted, "{fw:?}: {:?}", r.verdict);
            // what the firmware takes from the message is the stated σ: ArduPilot has one σ
            // for north and east, the ellipse's semi-major axis (the stated ellipse is
            // correlated: the larger diagonal σ would not cover its major axis); PX4 reads
            // each axis
            let c = stated((r.t_us - 1_000_000) / 100_000);
            let want = if fw.is_px4() {
                [c.var_n_m2().sqrt(), c.var_e_m2().sqrt()]
            } else {
                [c.major_var_m2().sqrt(); 2]
            };
            for (axis, v) in r.verdict.var_ne_m2.iter().enumerate() {
                let got = v.sqrt();
                assert!(
                    (got - want[axis]).abs() < 1e-4 * want[axis],
                    "{fw:?} at {} µs, axis {axis}: the EKF reads σ {got:.5} m, stated {:.5} m",
                    r.t_us,
                    want[axis]
                );
            }
        }
    }
}

#[test]
fn sent_as_stated_ardupilot_46_reads_another_sigma() {
    let cfg = BridgeConfig {
        covariance: CovarianceMode::AsStated,
        ..BridgeConfig::default()
    };
    let (mut ap, mut br) = pair(SimFirmware::ArduPilot46, cfg);
    fly(&mut ap, &mut br, 6_000_000, Some(1_000_000));
    let last = ap.received.last().expect("poses");
    let sigma = last.verdict.var_ne_m2[0].sqrt();
    let c = vouch::tracker::pose::cov2_of_cov21(&last.cov21);
    let stated = c.major_var_m2().sqrt();
    // ∛Σc² is not a length: at σ ≈ 0.75 m it reports ≈ 0.69 m
    assert!(
        (sigma / stated - 1.0).abs() > 0.05,
        "stated {stated:.3} m, ArduPilot 4.6 reads {sigma:.3} m"
    );
}

#[test]
fn origin_is_set_once_when_missing_and_never_over_an_existing_one() {
    let origin = Origin {
        lat_deg: 30.2672,
        lon_deg: -97.7431,
        alt_m: 200.0,
    };
    for fw in [SimFirmware::ArduPilot46, SimFirmware::ArduPilot48] {
        let cfg = BridgeConfig {
            origin: Some(origin),
            ..BridgeConfig::default()
        };
        let (mut ap, mut br) = pair(fw, cfg);
        fly(&mut ap, &mut br, 30_000_000, None);
        let got = ap.companion.origin.expect("origin set");
        assert!((got[0] - 30.2672).abs() < 1e-7 && (got[1] + 97.7431).abs() < 1e-7);
        assert!((got[2] - 200.0).abs() < 1e-3);
        assert_eq!(br.stats.origin.sent, 1, "{fw:?}: sent once in 30 s");
        assert!(br.stats.origin.present, "the autopilot confirmed it");
        // 4.8 has the command too: message and command both offered, the second refused;
        // 4.6 does not know the command
        let (offers, result) = if fw == SimFirmware::ArduPilot48 {
            (2, Some(4)) // MAV_RESULT_FAILED: already set by the message
        } else {
            (1, Some(3)) // MAV_RESULT_UNSUPPORTED
        };
        assert_eq!(ap.companion.origin_offers, offers, "{fw:?}");
        assert_eq!(br.stats.origin.command_result, result, "{fw:?}");
    }
    // an autopilot that already has an origin: asked, answered, nothing set
    let cfg = BridgeConfig {
        origin: Some(origin),
        ..BridgeConfig::default()
    };
    let (mut ap, mut br) = pair(SimFirmware::ArduPilot46, cfg);
    fly_with_preset_origin(&mut ap, &mut br);
    assert_eq!(br.stats.origin.sent, 0);
    assert!(br.stats.origin.present);
    assert_eq!(ap.companion.origin.map(|o| o[0]), Some(47.0));
}

/// The autopilot has an origin of its own (GNSS before the flight, the ground station) before
/// vouch speaks.
fn fly_with_preset_origin(ap: &mut Ap, br: &mut Br) {
    ap.preset_origin([47.0, 8.0, 400.0]);
    fly(ap, br, 10_000_000, None);
}

#[test]
fn the_ground_station_hears_tracking_lost_and_the_heartbeat_turns_critical() {
    let (mut ap, mut br) = pair(SimFirmware::ArduPilot46, BridgeConfig::default());
    fly(&mut ap, &mut br, 4_000_000, Some(1_000_000));
    assert_eq!(ap.companion.system_status, Some(4), "ACTIVE while tracking");
    let texts: Vec<&str> = ap
        .companion
        .statustexts
        .iter()
        .map(|(_, t)| t.as_str())
        .collect();
    assert_eq!(texts.last().copied(), Some("vouch: tracking"), "{texts:?}");
    // the estimator reports a dark frame and stops producing poses
    br.set_estimator_health(flags::TRACKING_LOST, NoEstimate::Dark.code());
    let mut t = 4_005_000;
    while t <= 8_000_000 {
        ap.step(t, &truth(t));
        br.receive(t);
        br.poll_out(t);
        ap.receive(t);
        t += 5_000;
    }
    let (sev, text) = ap.companion.statustexts.last().expect("told").clone();
    assert_eq!(text, "vouch: tracking lost: image too dark");
    assert_eq!(sev, 4, "MAV_SEVERITY_WARNING");
    assert_eq!(ap.companion.system_status, Some(5), "CRITICAL");
    assert_eq!(ap.companion.last_values.get("VO_INLIER"), Some(&0.0));
    // told once, not once per heartbeat
    let lost = ap
        .companion
        .statustexts
        .iter()
        .filter(|(_, t)| t.contains("tracking lost"))
        .count();
    assert_eq!(lost, 1);
}

#[test]
fn px4_ekf2_takes_vouchs_odometry() {
    let (mut ap, mut br) = pair(SimFirmware::Px4, BridgeConfig::default());
    fly(&mut ap, &mut br, 5_000_000, Some(500_000));
    assert_eq!(br.stats.ingest_rule, Some(IngestRule::PerAxis));
    let e = &ap.ingest;
    assert!(e.offered >= 40);
    assert_eq!(e.accepted, e.offered, "{e:?}");
    assert_eq!(e.rejected_wrong_frame + e.rejected_low_quality, 0);
    // PX4 is told the covariance as stated: north and east separately
    let r = ap.received.last().expect("poses");
    assert!((r.verdict.var_ne_m2[0] - f64::from(r.cov21[0])).abs() < 1e-9);
    assert!((r.verdict.var_ne_m2[1] - f64::from(r.cov21[6])).abs() < 1e-9);
    assert!(r.verdict.var_ne_m2[0] > r.verdict.var_ne_m2[1]);
}
