//! ArduPilot 4.7's rules for taking an external-navigation pose (ODOMETRY /
//! VISION_POSITION_ESTIMATE) into EKF3, applied to a stream of estimates so a run can say what
//! the autopilot would have accepted and why not. The EKF's innovation gate depends on its own
//! state and is not modelled here.

/// MAV_FRAME_LOCAL_FRD.
pub const MAV_FRAME_LOCAL_FRD: u8 = 20;
/// MAV_FRAME_BODY_FRD.
pub const MAV_FRAME_BODY_FRD: u8 = 12;
/// EKF3 drops external-navigation samples closer than this (it takes at most 50 Hz), µs.
pub const MIN_INTERVAL_US: u64 = 20_000;
/// Without a sample for this long the external source is unhealthy, µs.
pub const HEALTH_TIMEOUT_US: u64 = 300_000;

/// Why a sample was not taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejection {
    /// frame_id must be LOCAL_FRD (20) and child_frame_id BODY_FRD (12).
    WrongFrame,
    /// Position covariance missing, negative or not finite.
    BadCovariance,
    /// Faster than 50 Hz.
    TooFrequent,
    /// Time stamp not after the previous one.
    TimeNotIncreasing,
}

/// Verdict on one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Verdict {
    pub accepted: bool,
    pub rejection: Option<Rejection>,
    /// posErr = √(c[0] + c[6] + c[11]), m (what EKF3 uses as the position noise).
    pub pos_err_m: f64,
    /// The gap before this sample exceeded the health timeout.
    pub after_timeout: bool,
    /// reset_counter changed: EKF3 treats the jump as a position reset.
    pub reset: bool,
}

/// Stateful checker.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Ingest {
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
    /// reset_counter changes seen on accepted samples.
    pub resets: u64,
}

impl Ingest {
    /// Offers one sample: time, frame ids, the 21-float upper-triangle pose covariance, reset counter.
    pub fn offer(
        &mut self,
        t_us: u64,
        frame_id: u8,
        child_frame_id: u8,
        cov21: &[f32; 21],
        reset_counter: u8,
    ) -> Verdict {
        self.offered += 1;
        let pos_var = f64::from(cov21[0]) + f64::from(cov21[6]) + f64::from(cov21[11]);
        let pos_err_m = if pos_var.is_finite() && pos_var >= 0.0 {
            pos_var.sqrt()
        } else {
            f64::NAN
        };
        let after_timeout = self
            .last_accepted_us
            .is_some_and(|l| t_us.saturating_sub(l) > HEALTH_TIMEOUT_US);
        if after_timeout {
            self.timeouts += 1;
        }
        let reset = self.last_reset.is_some_and(|r| r != reset_counter);
        let rejection = if frame_id != MAV_FRAME_LOCAL_FRD || child_frame_id != MAV_FRAME_BODY_FRD {
            Some(Rejection::WrongFrame)
        } else if !pos_err_m.is_finite() || [cov21[0], cov21[6], cov21[11]].iter().any(|v| *v < 0.0)
        {
            Some(Rejection::BadCovariance)
        } else if self.last_t_us.is_some_and(|l| t_us <= l) {
            Some(Rejection::TimeNotIncreasing)
        } else if self
            .last_accepted_us
            .is_some_and(|l| t_us - l < MIN_INTERVAL_US)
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
            None => {}
        }
        if accepted && reset {
            self.resets += 1;
        }
        if accepted {
            self.accepted += 1;
            self.last_accepted_us = Some(t_us);
            self.last_reset = Some(reset_counter);
        }
        Verdict {
            accepted,
            rejection,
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

    #[test]
    fn rules() {
        let mut c = [0.0f32; 21];
        c[0] = 0.04;
        c[6] = 0.05;
        c[11] = 0.0;
        let mut i = Ingest::default();
        let v = i.offer(1_000_000, 20, 12, &c, 0);
        assert!(v.accepted && (v.pos_err_m - 0.3).abs() < 1e-6);
        assert_eq!(
            i.offer(1_010_000, 20, 12, &c, 0).rejection,
            Some(Rejection::TooFrequent)
        );
        assert_eq!(
            i.offer(1_030_000, 1, 12, &c, 0).rejection,
            Some(Rejection::WrongFrame)
        );
        assert_eq!(
            i.offer(1_030_000, 20, 12, &c, 0).rejection,
            Some(Rejection::TimeNotIncreasing)
        );
        let v = i.offer(1_500_000, 20, 12, &c, 1);
        assert!(v.accepted && v.after_timeout && v.reset);
        c[6] = f32::NAN;
        assert_eq!(
            i.offer(2_000_000, 20, 12, &c, 1).rejection,
            Some(Rejection::BadCovariance)
        );
        assert!((i.accepted_fraction() - 2.0 / 6.0).abs() < 1e-12);
    }
}
