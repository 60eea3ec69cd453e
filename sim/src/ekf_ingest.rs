//! How an autopilot takes an external-navigation pose (ODOMETRY / VISION_POSITION_ESTIMATE)
//! into its EKF, per firmware, applied to a stream of estimates so a run can say what the
//! autopilot would have accepted, why not, and which σ its EKF would use. Written from the
//! firmware sources (docs/autopilots.md lists the files and pull requests), independently of
//! vouch's own bridge: the simulator is the autopilot's side.
//!
//! - ArduPilot (GCS_MAVLINK::handle_odometry → AP_VisualOdom_MAV → EKF3): ODOMETRY only with
//!   frame_id LOCAL_FRD (20) and child_frame_id BODY_FRD (12); one scalar posErr from the
//!   covariance — 4.1 – 4.7: ∛(c0² + c6² + c11²), 4.8+: √(c0 + c6 + c11) — clamped to
//!   [VISO_POS_M_NSE, 100 m] and used as the σ of every position axis; quality (ODOMETRY only,
//!   4.5+; VISION_POSITION_ESTIMATE counts as 0) below VISO_QUAL_MIN is dropped; EKF3 takes at
//!   most one sample per 20 ms; a reset_counter change snaps the EKF to the new position.
//! - PX4 (mavlink_receiver → EKF2): frame_id LOCAL_NED, LOCAL_ENU, LOCAL_FRD or LOCAL_FLU
//!   (anything else: no position); the per-axis variances c0, c6 (c11) when estimator_type is
//!   not NAIVE (else EKF2_EVP_NOISE²), each floored at EKF2_EVP_NOISE²; quality below
//!   EKF2_EV_QMIN (when > 0) is not fused; samples closer than the EKF's observation spacing
//!   are dropped ("EV data too fast"); a reset_counter change resets the position.
//!
//! The EKF's innovation gate depends on its own state and is not modelled here.

/// MAV_FRAME_LOCAL_NED.
pub const MAV_FRAME_LOCAL_NED: u8 = 1;
/// MAV_FRAME_LOCAL_ENU.
pub const MAV_FRAME_LOCAL_ENU: u8 = 4;
/// MAV_FRAME_LOCAL_FRD.
pub const MAV_FRAME_LOCAL_FRD: u8 = 20;
/// MAV_FRAME_LOCAL_FLU.
pub const MAV_FRAME_LOCAL_FLU: u8 = 21;
/// MAV_FRAME_BODY_FRD.
pub const MAV_FRAME_BODY_FRD: u8 = 12;
/// MAV_ESTIMATOR_TYPE_NAIVE.
pub const MAV_ESTIMATOR_TYPE_NAIVE: u8 = 1;
/// MAV_ESTIMATOR_TYPE_VIO.
pub const MAV_ESTIMATOR_TYPE_VIO: u8 = 3;
/// EKF3 drops external-navigation samples closer than this (it takes at most 50 Hz), µs.
pub const MIN_INTERVAL_US: u64 = 20_000;
/// EKF2's observation spacing: its buffer takes one sample per filter update (100 Hz by
/// default), µs. (Set at start-up from the update rate; modelled at the default.)
pub const PX4_MIN_INTERVAL_US: u64 = 10_000;
/// Without a sample for this long the external source is unhealthy (ArduPilot's
/// AP_VISUALODOM_TIMEOUT_MS; EKF2 needs samples within EV_MAX_INTERVAL = 200 ms to start), µs.
pub const HEALTH_TIMEOUT_US: u64 = 300_000;

/// The firmware whose rules are applied.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum SimFirmware {
    /// ArduPilot 4.6 (∛Σc² posErr; what most vehicles fly in 2026).
    #[default]
    #[serde(rename = "ardupilot-4.6")]
    ArduPilot46,
    /// ArduPilot 4.8 (√Σc posErr, PR #32084).
    #[serde(rename = "ardupilot-4.8")]
    ArduPilot48,
    /// PX4 1.15 (EKF2_EV_CTRL era: per-axis variances).
    #[serde(rename = "px4-1.15")]
    Px4,
}

impl SimFirmware {
    /// Every firmware with its name (as the command line and configuration write it).
    pub const ALL: [(SimFirmware, &'static str); 3] = [
        (SimFirmware::ArduPilot46, "ardupilot-4.6"),
        (SimFirmware::ArduPilot48, "ardupilot-4.8"),
        (SimFirmware::Px4, "px4-1.15"),
    ];

    /// The firmware of a name in [`Self::ALL`].
    ///
    /// # Errors
    /// An unknown name, with the known ones.
    pub fn parse(s: &str) -> Result<Self, String> {
        Self::ALL
            .iter()
            .find(|(_, n)| *n == s)
            .map(|(f, _)| *f)
            .ok_or_else(|| {
                let names: Vec<&str> = Self::ALL.iter().map(|(_, n)| *n).collect();
                format!("unknown autopilot '{s}': one of {}", names.join(", "))
            })
    }

    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(f, _)| *f == self)
            .map_or("?", |(_, n)| *n)
    }

    /// HEARTBEAT.autopilot.
    pub fn mav_autopilot(self) -> u8 {
        match self {
            SimFirmware::Px4 => 12,
            _ => 3,
        }
    }

    /// AUTOPILOT_VERSION.flight_sw_version (major << 24 | minor << 16 | patch << 8 | type,
    /// official = 255).
    pub fn flight_sw_version(self) -> u32 {
        let (major, minor, patch) = match self {
            SimFirmware::ArduPilot46 => (4, 6, 3),
            SimFirmware::ArduPilot48 => (4, 8, 0),
            SimFirmware::Px4 => (1, 15, 4),
        };
        (major << 24) | (minor << 16) | (patch << 8) | 255
    }

    /// Whether it knows MAV_CMD_DO_SET_GLOBAL_ORIGIN (ArduPilot from 4.7, PR #29699; PX4
    /// answers it as unsupported here, as it handles SET_GPS_GLOBAL_ORIGIN).
    pub fn has_set_global_origin_command(self) -> bool {
        self == SimFirmware::ArduPilot48
    }

    pub fn is_px4(self) -> bool {
        self == SimFirmware::Px4
    }
}

/// The autopilot's parameters that decide what is taken.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct IngestParams {
    pub firmware: SimFirmware,
    /// VISO_POS_M_NSE (ArduPilot, default 0.2 m) or EKF2_EVP_NOISE (PX4, default 0.1 m): the
    /// smallest position σ the EKF uses, m.
    pub pos_noise_floor_m: f64,
    /// VISO_QUAL_MIN (ArduPilot, default 0; −1 takes everything) or EKF2_EV_QMIN (PX4,
    /// default 0 = no check).
    pub quality_min: i32,
}

impl IngestParams {
    /// The firmware's defaults.
    pub fn defaults(firmware: SimFirmware) -> Self {
        Self {
            firmware,
            pos_noise_floor_m: if firmware.is_px4() { 0.1 } else { 0.2 },
            quality_min: 0,
        }
    }
}

impl Default for IngestParams {
    fn default() -> Self {
        Self::defaults(SimFirmware::default())
    }
}

/// One sample as the message carried it.
#[derive(Clone, Copy, Debug)]
pub struct Offered<'a> {
    pub t_us: u64,
    pub frame_id: u8,
    pub child_frame_id: u8,
    pub cov21: &'a [f32; 21],
    pub reset_counter: u8,
    /// ODOMETRY.quality; `None` for VISION_POSITION_ESTIMATE (no field: ArduPilot takes 0).
    pub quality: Option<i8>,
    pub estimator_type: u8,
}

/// Why a sample was not taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejection {
    /// A frame the firmware does not take (ArduPilot: frame_id LOCAL_FRD (20) and child
    /// BODY_FRD (12) only; PX4: a local NED/ENU/FRD/FLU frame).
    WrongFrame,
    /// Position covariance missing, negative or not finite.
    BadCovariance,
    /// Faster than the EKF takes samples.
    TooFrequent,
    /// Time stamp not after the previous one.
    TimeNotIncreasing,
    /// Quality below VISO_QUAL_MIN / EKF2_EV_QMIN.
    LowQuality,
}

/// Verdict on one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Verdict {
    pub accepted: bool,
    pub rejection: Option<Rejection>,
    /// The north and east variances the firmware derives from the message, before its floor
    /// (ArduPilot: posErr² on both), m².
    pub var_ne_m2: [f64; 2],
    /// The σ the EKF uses for the larger horizontal axis, after the floor, m (ArduPilot's
    /// posErr after clamping).
    pub pos_err_m: f64,
    /// The gap before this sample exceeded the health timeout.
    pub after_timeout: bool,
    /// reset_counter changed: the EKF treats the jump as a position reset.
    pub reset: bool,
}

/// Stateful checker.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Ingest {
    pub params: IngestParams,
    last_accepted_us: Option<u64>,
    last_t_us: Option<u64>,
    last_reset: Option<u8>,
    pub offered: u64,
    pub accepted: u64,
    pub timeouts: u64,
    /// Rejections by reason.
    pub rejected_wrong_frame: u64,
    pub rejected_bad_covariance: u64,
    pub rejected_too_frequent: u64,
    pub rejected_time_not_increasing: u64,
    pub rejected_low_quality: u64,
    /// reset_counter changes seen on accepted samples.
    pub resets: u64,
}

impl Ingest {
    pub fn new(params: IngestParams) -> Self {
        Self {
            params,
            ..Self::default()
        }
    }

    /// The north and east variances the firmware takes from `c` (before its floor), m².
    fn variances(&self, c: &[f32; 21], estimator_type: u8) -> [f64; 2] {
        let v = |i: usize| f64::from(c[i]);
        match self.params.firmware {
            SimFirmware::ArduPilot46 => {
                let e = (v(0).powi(2) + v(6).powi(2) + v(11).powi(2)).cbrt();
                [e * e; 2]
            }
            SimFirmware::ArduPilot48 => {
                let e2 = v(0) + v(6) + v(11);
                [e2; 2]
            }
            SimFirmware::Px4 if estimator_type == MAV_ESTIMATOR_TYPE_NAIVE => {
                // a NAIVE estimate's covariance is not used: the parameter stands in
                [self.params.pos_noise_floor_m.powi(2); 2]
            }
            SimFirmware::Px4 => [v(0), v(6)],
        }
    }

    fn frame_ok(&self, o: &Offered) -> bool {
        if self.params.firmware.is_px4() {
            matches!(
                o.frame_id,
                MAV_FRAME_LOCAL_NED
                    | MAV_FRAME_LOCAL_ENU
                    | MAV_FRAME_LOCAL_FRD
                    | MAV_FRAME_LOCAL_FLU
            )
        } else {
            o.frame_id == MAV_FRAME_LOCAL_FRD && o.child_frame_id == MAV_FRAME_BODY_FRD
        }
    }

    /// Offers one sample.
    pub fn offer(&mut self, o: &Offered) -> Verdict {
        self.offered += 1;
        let c = o.cov21;
        let var_ne_m2 = self.variances(c, o.estimator_type);
        let floor2 = self.params.pos_noise_floor_m.powi(2);
        let pos_err_m = if var_ne_m2.iter().all(|v| v.is_finite() && *v >= 0.0) {
            var_ne_m2[0]
                .max(var_ne_m2[1])
                .max(floor2)
                .min(100.0f64.powi(2))
                .sqrt()
        } else {
            f64::NAN
        };
        let t_us = o.t_us;
        let after_timeout = self
            .last_accepted_us
            .is_some_and(|l| t_us.saturating_sub(l) > HEALTH_TIMEOUT_US);
        if after_timeout {
            self.timeouts += 1;
        }
        let reset = self.last_reset.is_some_and(|r| r != o.reset_counter);
        let min_interval = if self.params.firmware.is_px4() {
            PX4_MIN_INTERVAL_US
        } else {
            MIN_INTERVAL_US
        };
        // ArduPilot: quality only from ODOMETRY (VISION_POSITION_ESTIMATE counts as 0);
        // PX4: a minimum of 0 or less disables the check
        let quality = i32::from(o.quality.unwrap_or(0));
        let quality_ok = if self.params.firmware.is_px4() {
            self.params.quality_min <= 0 || quality >= self.params.quality_min
        } else {
            quality >= self.params.quality_min
        };
        let rejection = if !self.frame_ok(o) {
            Some(Rejection::WrongFrame)
        } else if !pos_err_m.is_finite() || [c[0], c[6], c[11]].iter().any(|v| *v < 0.0) {
            Some(Rejection::BadCovariance)
        } else if self.last_t_us.is_some_and(|l| t_us <= l) {
            Some(Rejection::TimeNotIncreasing)
        } else if !quality_ok {
            Some(Rejection::LowQuality)
        } else if self
            .last_accepted_us
            .is_some_and(|l| t_us - l < min_interval)
        {
            Some(Rejection::TooFrequent)
        } else {
            None
        };
        self.last_t_us = Some(self.last_t_us.map_or(t_us, |l| l.max(t_us)));
        let accepted = rejection.is_none();
        match rejection {
            Some(Rejection::WrongFrame) => self.rejected_wrong_frame += 1,
            Some(Rejection::BadCovariance) => self.rejected_bad_covariance += 1,
            Some(Rejection::TooFrequent) => self.rejected_too_frequent += 1,
            Some(Rejection::TimeNotIncreasing) => self.rejected_time_not_increasing += 1,
            Some(Rejection::LowQuality) => self.rejected_low_quality += 1,
            None => {}
        }
        if accepted && reset {
            self.resets += 1;
        }
        if accepted {
            self.accepted += 1;
            self.last_accepted_us = Some(t_us);
            self.last_reset = Some(o.reset_counter);
        }
        Verdict {
            accepted,
            rejection,
            var_ne_m2,
            pos_err_m,
            after_timeout,
            reset,
        }
    }

    /// Fraction of offered samples accepted (NaN when none was offered).
    pub fn accepted_fraction(&self) -> f64 {
        if self.offered == 0 {
            f64::NAN
        } else {
            self.accepted as f64 / self.offered as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn odo(t_us: u64, frame: u8, cov21: &[f32; 21], reset: u8, quality: i8) -> Offered<'_> {
        Offered {
            t_us,
            frame_id: frame,
            child_frame_id: MAV_FRAME_BODY_FRD,
            cov21,
            reset_counter: reset,
            quality: Some(quality),
            estimator_type: MAV_ESTIMATOR_TYPE_VIO,
        }
    }

    fn cov(vn: f32, ve: f32, vd: f32) -> [f32; 21] {
        let mut c = [0.0f32; 21];
        c[0] = vn;
        c[6] = ve;
        c[11] = vd;
        c
    }

    #[test]
    fn ardupilot_rules() {
        let c = cov(0.04, 0.05, 0.0);
        let mut i = Ingest::new(IngestParams::defaults(SimFirmware::ArduPilot48));
        let v = i.offer(&odo(1_000_000, 20, &c, 0, 50));
        assert!(v.accepted && (v.pos_err_m - 0.3).abs() < 1e-6);
        assert_eq!(
            i.offer(&odo(1_010_000, 20, &c, 0, 50)).rejection,
            Some(Rejection::TooFrequent)
        );
        assert_eq!(
            i.offer(&odo(1_030_000, 1, &c, 0, 50)).rejection,
            Some(Rejection::WrongFrame)
        );
        assert_eq!(
            i.offer(&odo(1_030_000, 20, &c, 0, 50)).rejection,
            Some(Rejection::TimeNotIncreasing)
        );
        let v = i.offer(&odo(1_500_000, 20, &c, 1, 50));
        assert!(v.accepted && v.after_timeout && v.reset);
        let mut bad = c;
        bad[6] = f32::NAN;
        assert_eq!(
            i.offer(&odo(2_000_000, 20, &bad, 1, 50)).rejection,
            Some(Rejection::BadCovariance)
        );
        assert!((i.accepted_fraction() - 2.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn ardupilot_releases_read_the_covariance_differently() {
        // σ 0.3 m per axis horizontally, 0.1 m vertically
        let c = cov(0.09, 0.09, 0.01);
        let mut old = Ingest::new(IngestParams::defaults(SimFirmware::ArduPilot46));
        let mut new = Ingest::new(IngestParams::defaults(SimFirmware::ArduPilot48));
        let (a, b) = (
            old.offer(&odo(1_000_000, 20, &c, 0, 50)),
            new.offer(&odo(1_000_000, 20, &c, 0, 50)),
        );
        // ∛(0.0081·2 + 0.0001) = 0.254 m; √0.19 = 0.436 m
        assert!((a.pos_err_m - 0.2535).abs() < 1e-3, "{}", a.pos_err_m);
        assert!((b.pos_err_m - 0.4359).abs() < 1e-3, "{}", b.pos_err_m);
        // a small σ is floored at VISO_POS_M_NSE
        let small = cov(0.0004, 0.0004, 0.0);
        let v = old.offer(&odo(2_000_000, 20, &small, 0, 50));
        assert!((v.pos_err_m - 0.2).abs() < 1e-9);
        assert!(v.var_ne_m2[0] < 0.01);
    }

    #[test]
    fn quality_rules() {
        let c = cov(0.04, 0.04, 0.0);
        let mut ap = Ingest::new(IngestParams {
            quality_min: 10,
            ..IngestParams::defaults(SimFirmware::ArduPilot46)
        });
        assert_eq!(
            ap.offer(&odo(1_000_000, 20, &c, 0, 5)).rejection,
            Some(Rejection::LowQuality)
        );
        assert!(ap.offer(&odo(1_100_000, 20, &c, 0, 10)).accepted);
        // VISION_POSITION_ESTIMATE has no quality: ArduPilot takes 0, below any minimum ≥ 1
        let vpe = Offered {
            quality: None,
            ..odo(1_200_000, 20, &c, 0, 0)
        };
        assert_eq!(ap.offer(&vpe).rejection, Some(Rejection::LowQuality));
        // PX4: EKF2_EV_QMIN 0 disables the check
        let mut px4 = Ingest::new(IngestParams::defaults(SimFirmware::Px4));
        assert!(px4.offer(&odo(1_000_000, 20, &c, 0, 0)).accepted);
    }

    #[test]
    fn px4_rules() {
        let c = cov(0.09, 0.04, 0.01);
        let mut i = Ingest::new(IngestParams::defaults(SimFirmware::Px4));
        let v = i.offer(&odo(1_000_000, MAV_FRAME_LOCAL_FRD, &c, 0, 50));
        assert!(v.accepted);
        assert_eq!(v.var_ne_m2, [f64::from(0.09f32), f64::from(0.04f32)]);
        assert!((v.pos_err_m - 0.3).abs() < 1e-6);
        // NED and FLU frames are taken, BODY frames are not
        assert!(
            i.offer(&odo(1_020_000, MAV_FRAME_LOCAL_NED, &c, 0, 50))
                .accepted
        );
        assert!(
            i.offer(&odo(1_040_000, MAV_FRAME_LOCAL_FLU, &c, 0, 50))
                .accepted
        );
        // 100 Hz is the most it takes
        assert_eq!(
            i.offer(&odo(1_045_000, MAV_FRAME_LOCAL_FRD, &c, 0, 50))
                .rejection,
            Some(Rejection::TooFrequent)
        );
        assert_eq!(
            i.offer(&odo(1_060_000, MAV_FRAME_BODY_FRD, &c, 0, 50))
                .rejection,
            Some(Rejection::WrongFrame)
        );
        assert_eq!(
            i.offer(&odo(1_055_000, MAV_FRAME_LOCAL_FRD, &c, 0, 50))
                .rejection,
            Some(Rejection::TimeNotIncreasing)
        );
        // a NAIVE estimate's covariance is replaced by EKF2_EVP_NOISE
        let naive = Offered {
            estimator_type: MAV_ESTIMATOR_TYPE_NAIVE,
            ..odo(1_200_000, MAV_FRAME_LOCAL_FRD, &c, 0, 50)
        };
        let v = i.offer(&naive);
        assert!(v.accepted && (v.pos_err_m - 0.1).abs() < 1e-9);
        // the reset counter
        let v = i.offer(&odo(1_300_000, MAV_FRAME_LOCAL_FRD, &c, 1, 50));
        assert!(v.accepted && v.reset);
    }
}
