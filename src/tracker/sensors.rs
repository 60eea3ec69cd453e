//! Sensor alignment to the frame: the autopilot's attitude and range samples (companion clock)
//! in ring buffers sized by rate × staleness budget, interpolated at a frame's capture time,
//! and the [`SensorSource`] the per-frame step reads them through.

use crate::core::geometry::{wrap_pi, Attitude};
use crate::core::FrameInput;
use vouch_hal::payload::AltitudeSource;

/// Attitude or range older than this at frame time: no pose is sent, µs.
pub const STALE_US: u64 = 500_000;
/// Attitude ring: 50 Hz × 500 ms staleness budget = 25 samples; 64 keeps 1.28 s.
pub const ATT_CAPACITY: usize = 64;
/// Range ring: 20 Hz × 500 ms = 10 samples; 32 keeps 1.6 s.
pub const RANGE_CAPACITY: usize = 32;
/// The autopilot's velocity older than this at frame time is not used through a gap, µs
/// (GLOBAL_POSITION_INT arrives at 5 Hz: a few samples).
pub const VELOCITY_FRESH_US: u64 = 1_000_000;
/// Velocity ring: 5 Hz × 1 s = 5 samples; 8 keeps 1.6 s.
pub const VELOCITY_CAPACITY: usize = 8;
/// A horizontal velocity above this is not a vehicle's, m/s (refused at the input).
pub const MAX_VELOCITY_M_S: f64 = 100.0;

#[derive(Clone, Copy, Debug)]
struct AttSample {
    t_us: u64,
    att: Attitude,
}

#[derive(Clone, Copy, Debug)]
struct VelocitySample {
    t_us: u64,
    v_ne_m_s: [f64; 2],
}

#[derive(Clone, Copy, Debug)]
struct RangeSample {
    t_us: u64,
    /// Slant range along body z, m.
    range_m: f64,
}

/// A new sensor sample, time on the companion clock.
#[derive(Clone, Copy, Debug)]
pub enum Sample {
    Attitude {
        t_us: u64,
        att: Attitude,
    },
    /// Range along body z, m.
    Range {
        t_us: u64,
        range_m: f64,
        source: AltitudeSource,
    },
    /// The autopilot's horizontal velocity estimate north/east, m/s (GLOBAL_POSITION_INT).
    Velocity {
        t_us: u64,
        v_ne_m_s: [f64; 2],
    },
}

/// Whether a time `t_us` between samples at `before` (none: `t_us` is older than the ring) and
/// `after` is within [`STALE_US`] of one of them: as fresh as a held value may be.
fn within_reach(t_us: u64, before: Option<u64>, after: u64) -> bool {
    after.saturating_sub(t_us) <= STALE_US
        || before.is_some_and(|b| t_us.saturating_sub(b) <= STALE_US)
}

/// Attitude and range ring buffers (no heap), interpolated at frame times.
#[derive(Clone, Debug, Default)]
pub struct SensorRings {
    att: heapless::Deque<AttSample, ATT_CAPACITY>,
    range: heapless::Deque<RangeSample, RANGE_CAPACITY>,
    vel: heapless::Deque<VelocitySample, VELOCITY_CAPACITY>,
}

impl SensorRings {
    /// Adds a sample; `false` (and nothing kept) when it is older than the newest of its kind
    /// (the rings stay time-ordered).
    pub fn push(&mut self, s: Sample) -> bool {
        match s {
            Sample::Attitude { t_us, att } => {
                if self.att.back().is_some_and(|b| b.t_us > t_us) {
                    return false;
                }
                if self.att.is_full() {
                    self.att.pop_front();
                }
                // room was made above
                let _ = self.att.push_back(AttSample { t_us, att });
            }
            Sample::Range { t_us, range_m, .. } => {
                if self.range.back().is_some_and(|b| b.t_us > t_us) {
                    return false;
                }
                if self.range.is_full() {
                    self.range.pop_front();
                }
                // room was made above
                let _ = self.range.push_back(RangeSample { t_us, range_m });
            }
            Sample::Velocity { t_us, v_ne_m_s } => {
                let ok = v_ne_m_s.iter().all(|v| v.is_finite())
                    && v_ne_m_s[0].hypot(v_ne_m_s[1]) <= MAX_VELOCITY_M_S;
                if !ok || self.vel.back().is_some_and(|b| b.t_us > t_us) {
                    return false;
                }
                if self.vel.is_full() {
                    self.vel.pop_front();
                }
                // room was made above
                let _ = self.vel.push_back(VelocitySample { t_us, v_ne_m_s });
            }
        }
        true
    }

    /// An attitude sample stamped `t_us` is among the newest (ATTITUDE and
    /// ATTITUDE_QUATERNION of one instant carry the same time).
    pub fn has_attitude_at(&self, t_us: u64) -> bool {
        self.att.iter().rev().take(4).any(|s| s.t_us == t_us)
    }

    pub fn clear(&mut self) {
        self.att.clear();
        self.range.clear();
        self.vel.clear();
    }

    /// The autopilot's velocity north/east nearest to `t_us` (m/s), if one is within
    /// [`VELOCITY_FRESH_US`] of it.
    pub fn velocity_at(&self, t_us: u64) -> Option<[f64; 2]> {
        self.vel
            .iter()
            .map(|s| (s.t_us.abs_diff(t_us), s.v_ne_m_s))
            .filter(|(d, _)| *d <= VELOCITY_FRESH_US)
            .min_by_key(|(d, _)| *d)
            .map(|(_, v)| v)
    }

    /// True while both attitude and range arrive (newest younger than [`STALE_US`]).
    pub fn streaming(&self, now_us: u64) -> bool {
        self.att
            .back()
            .is_some_and(|s| now_us.saturating_sub(s.t_us) < STALE_US)
            && self
                .range
                .back()
                .is_some_and(|s| now_us.saturating_sub(s.t_us) < STALE_US)
    }

    /// Autopilot attitude at companion time `t_us`: interpolated between samples, held (up to
    /// [`STALE_US`]) after the newest; refused where no sample is within [`STALE_US`] of it (a
    /// frame older than the ring, a camera clock off the autopilot's, a dropout it falls in).
    ///
    /// # Errors
    /// No data, or stale.
    pub fn attitude_at(&self, t_us: u64) -> Result<Attitude, Unavailable> {
        let newest = self.att.back().ok_or(Unavailable::NoData)?;
        if t_us >= newest.t_us {
            return if t_us - newest.t_us <= STALE_US {
                Ok(newest.att)
            } else {
                Err(Unavailable::Stale)
            };
        }
        let mut prev: Option<&AttSample> = None;
        for s in self.att.iter() {
            if s.t_us >= t_us {
                if !within_reach(t_us, prev.map(|p| p.t_us), s.t_us) {
                    return Err(Unavailable::Stale);
                }
                return Ok(match prev {
                    Some(p) if s.t_us > p.t_us => {
                        let f = (t_us - p.t_us) as f64 / (s.t_us - p.t_us) as f64;
                        Attitude {
                            roll_rad: p.att.roll_rad + f * (s.att.roll_rad - p.att.roll_rad),
                            pitch_rad: p.att.pitch_rad + f * (s.att.pitch_rad - p.att.pitch_rad),
                            yaw_rad: wrap_pi(
                                p.att.yaw_rad + f * wrap_pi(s.att.yaw_rad - p.att.yaw_rad),
                            ),
                        }
                    }
                    _ => s.att,
                });
            }
            prev = Some(s);
        }
        Err(Unavailable::NoData)
    }

    /// Vertical height above the ground at `t_us`: the downward range (interpolated or held)
    /// times cos(roll)·cos(pitch) of the attitude then.
    ///
    /// # Errors
    /// No data, or stale.
    pub fn height_at(&self, t_us: u64) -> Result<f64, Unavailable> {
        let newest = self.range.back().ok_or(Unavailable::NoData)?;
        let slant = if t_us >= newest.t_us {
            if t_us - newest.t_us > STALE_US {
                return Err(Unavailable::Stale);
            }
            newest.range_m
        } else {
            let mut prev: Option<&RangeSample> = None;
            let mut v = None;
            for s in self.range.iter() {
                if s.t_us >= t_us {
                    if !within_reach(t_us, prev.map(|p| p.t_us), s.t_us) {
                        return Err(Unavailable::Stale);
                    }
                    v = Some(match prev {
                        Some(p) if s.t_us > p.t_us => {
                            let f = (t_us - p.t_us) as f64 / (s.t_us - p.t_us) as f64;
                            p.range_m + f * (s.range_m - p.range_m)
                        }
                        _ => s.range_m,
                    });
                    break;
                }
                prev = Some(s);
            }
            v.ok_or(Unavailable::NoData)?
        };
        let a = self.attitude_at(t_us)?;
        Ok(slant * a.roll_rad.cos() * a.pitch_rad.cos())
    }
}

impl SensorRings {
    /// The variance [`Self::attitude_at`] and [`Self::height_at`] leave unstated at `t_us`
    /// because they hold or interpolate a value rather than measure it: yaw, pitch, roll (rad²)
    /// and height (m²), the frame sources' order, each from how the value changed over the last
    /// second ([`unstated_var`]). After the newest (or before the oldest) sample by an age τ:
    /// the mean square of the changes over τ — (r·τ)² in a steady turn or climb at rate r.
    /// Between two samples: how far a cubic keeping the rates on either side departs from the
    /// straight line (nothing in a steady turn; a dropout as a turn began states it). With a
    /// single sample nothing is known: 0.
    pub fn held_var_at(&self, t_us: u64) -> [f64; 4] {
        let [yaw, pitch, roll] = unstated_var(
            &self.att,
            t_us,
            |s| s.t_us,
            |a, b| {
                let d = |x: f64, y: f64| wrap_pi(y - x);
                [
                    d(a.att.yaw_rad, b.att.yaw_rad),
                    d(a.att.pitch_rad, b.att.pitch_rad),
                    d(a.att.roll_rad, b.att.roll_rad),
                ]
            },
        );
        let [range] = unstated_var(
            &self.range,
            t_us,
            |s| s.t_us,
            |a, b| [b.range_m - a.range_m],
        );
        [yaw, pitch, roll, range]
    }
}

/// The shortest span a rate is taken over, µs: long enough that the samples' own noise (0.03°
/// on an attitude 20 ms apart would read as 1.5°/s) does not pass for a change of rate.
const RATE_SPAN_US: u64 = 100_000;

/// How much of a ring's recent history the variance of a held or interpolated value is taken
/// from, µs: the vehicle's motion over the last second says what it may do in the next
/// fraction of one.
pub const HELD_HISTORY_US: u64 = 1_000_000;

/// The variance per component that a ring's value at `t_us` leaves unstated
/// ([`SensorRings::held_var_at`]), from how the value changed over the ring's recent history
/// (its last [`HELD_HISTORY_US`] next to the time asked for).
///
/// Outside the ring's span the end value is held for an age τ: the mean square of the
/// history's changes over τ (over [`RATE_SPAN_US`] scaled to τ, if τ is shorter) — a steady
/// rate r gives (r·τ)², a single step of the value in the history counts in the share of the
/// windows that hold it, steady values give nothing. With less history than that, the change
/// over the whole history scaled to τ.
///
/// Inside it, at a fraction s of the way from sample A to sample B, Δ apart, the value is
/// interpolated on the chord (rate c), right if the rate did not change between them. A
/// cubic through A and B with the rates r₀ before A and r₁ after B (each over
/// [`RATE_SPAN_US`]) departs from it by Δ·[(r₀ − c)·s(1 − s)² − (r₁ − c)·s²(1 − s)], whose
/// square is stated: nothing where the rate is steady, about Δ·|r₁ − r₀|/8 at the middle of a
/// dropout in which the rate changed.
fn unstated_var<S, const C: usize, const K: usize>(
    ring: &heapless::Deque<S, C>,
    t_us: u64,
    time: impl Fn(&S) -> u64,
    change: impl Fn(&S, &S) -> [f64; K],
) -> [f64; K] {
    let mut v = [0.0; K];
    let (Some(first), Some(last)) = (ring.front(), ring.back()) else {
        return v;
    };
    if t_us > time(last) || t_us < time(first) {
        let (age_us, from, to) = if t_us > time(last) {
            let end = time(last);
            (t_us - end, end.saturating_sub(HELD_HISTORY_US), end)
        } else {
            let start = time(first);
            (start - t_us, start, start + HELD_HISTORY_US)
        };
        // the history's changes over the age, or over RATE_SPAN_US scaled to it if the age is
        // shorter: between pairs of samples whose time apart is within a quarter of that lag
        // or 25 ms of it, each scaled to the age
        let lag_us = age_us.max(RATE_SPAN_US);
        let tol = (lag_us / 4).max(25_000);
        let inside = |s: &&S| time(s) >= from && time(s) <= to;
        let mut n = 0usize;
        for (i, a) in ring.iter().enumerate().filter(|(_, a)| inside(a)) {
            let Some(b) = ring
                .iter()
                .skip(i + 1)
                .filter(&inside)
                .find(|b| time(b) >= time(a) + lag_us)
                .filter(|b| time(b) - time(a) <= lag_us + tol)
            else {
                continue; // none that lag after it (a gap, or the history's end)
            };
            n += 1;
            let d = scaled(change(a, b), age_us as f64 / (time(b) - time(a)) as f64);
            for (x, d) in v.iter_mut().zip(d) {
                *x += d * d;
            }
        }
        if n > 0 {
            for x in &mut v {
                *x /= n as f64;
            }
            return v;
        }
        // less history than the age: its whole change, scaled to the age
        if let (Some(a), Some(b)) = (ring.iter().find(&inside), ring.iter().rev().find(&inside)) {
            let span_us = time(b) - time(a);
            if span_us > 0 {
                let d = scaled(change(a, b), age_us as f64 / span_us as f64);
                for (x, d) in v.iter_mut().zip(d) {
                    *x = d * d;
                }
            }
        }
        return v;
    }
    // inside: the samples either side of t
    let Some(b) = ring.iter().find(|s| time(s) >= t_us) else {
        return v;
    };
    if time(b) == t_us {
        return v; // at a sample
    }
    let Some(a) = ring.iter().rev().find(|s| time(s) < time(b)) else {
        return v;
    };
    let gap_us = time(b) - time(a);
    let f = (t_us - time(a)) as f64 / gap_us as f64;
    // the rate from p to q per second, per component (0 where it is not finite)
    let rate = |p: &S, q: &S| {
        let dt_s = time(q).saturating_sub(time(p)) as f64 * 1e-6;
        if dt_s > 0.0 {
            scaled(change(p, q), 1.0 / dt_s)
        } else {
            [0.0; K]
        }
    };
    let c = rate(a, b);
    // the rates over RATE_SPAN_US before A and after B (the longest there is, if shorter)
    let r0 = ring
        .iter()
        .rev()
        .find(|p| time(p) + RATE_SPAN_US <= time(a))
        .or_else(|| ring.iter().find(|p| time(p) < time(a)))
        .map_or(c, |p| rate(p, a));
    let r1 = ring
        .iter()
        .find(|q| time(q) >= time(b) + RATE_SPAN_US)
        .or_else(|| ring.iter().rev().find(|q| time(q) > time(b)))
        .map_or(c, |q| rate(b, q));
    let gap_s = gap_us as f64 * 1e-6;
    for k in 0..K {
        let dev =
            gap_s * ((r0[k] - c[k]) * f * (1.0 - f).powi(2) - (r1[k] - c[k]) * f * f * (1.0 - f));
        v[k] = if dev.is_finite() { dev * dev } else { 0.0 };
    }
    v
}

/// A change `d` times `f`, per component; 0 where the change is not finite.
fn scaled<const K: usize>(mut d: [f64; K], f: f64) -> [f64; K] {
    for x in &mut d {
        *x = if x.is_finite() { *x * f } else { 0.0 };
    }
    d
}

/// Why no sensor value is available at a frame time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unavailable {
    /// Nothing received yet.
    NoData,
    /// Newest sample older than [`STALE_US`].
    Stale,
}

/// Where the per-frame step gets the attitude and height at a frame's capture time.
pub trait SensorSource {
    /// The vehicle's attitude at companion time `t_us`.
    ///
    /// # Errors
    /// No data, or stale.
    fn attitude_at(&self, t_us: u64) -> Result<Attitude, Unavailable>;
    /// The vertical height above the ground (or floor) at `t_us`, m.
    ///
    /// # Errors
    /// No data, or stale.
    fn height_at(&self, t_us: u64) -> Result<f64, Unavailable>;
    /// The autopilot's own horizontal velocity estimate north/east at `t_us`, m/s, where the
    /// source has one (used only to predict the position through a tracking gap).
    fn velocity_at(&self, _t_us: u64) -> Option<[f64; 2]> {
        None
    }
    /// The variance of the attitude and height at `t_us` that holding or interpolating a value
    /// leaves unstated
    /// (yaw, pitch, roll rad², height m²; [`SensorRings::held_var_at`]); 0 where the source
    /// measures at the frame.
    fn held_var_at(&self, _t_us: u64) -> [f64; 4] {
        [0.0; 4]
    }
}

impl SensorSource for SensorRings {
    fn attitude_at(&self, t_us: u64) -> Result<Attitude, Unavailable> {
        SensorRings::attitude_at(self, t_us)
    }
    fn height_at(&self, t_us: u64) -> Result<f64, Unavailable> {
        SensorRings::height_at(self, t_us)
    }
    fn velocity_at(&self, t_us: u64) -> Option<[f64; 2]> {
        SensorRings::velocity_at(self, t_us)
    }
    fn held_var_at(&self, t_us: u64) -> [f64; 4] {
        SensorRings::held_var_at(self, t_us)
    }
}

/// Sensor values known for the frame itself (a dataset's per-frame record, a sensor model
/// sampled at the frame time).
#[derive(Clone, Copy, Debug)]
pub struct Given(pub Result<FrameInput, Unavailable>);

impl SensorSource for Given {
    fn attitude_at(&self, _t_us: u64) -> Result<Attitude, Unavailable> {
        self.0.map(|f| f.attitude)
    }
    fn height_at(&self, _t_us: u64) -> Result<f64, Unavailable> {
        self.0.map(|f| f.depth_m)
    }
}

/// Another source's attitude with a fixed height (a log without a rangefinder, replayed over a
/// floor at a known height).
pub struct WithHeight<'a, S: SensorSource + ?Sized> {
    pub source: &'a S,
    pub height_m: f64,
}

impl<S: SensorSource + ?Sized> SensorSource for WithHeight<'_, S> {
    fn attitude_at(&self, t_us: u64) -> Result<Attitude, Unavailable> {
        self.source.attitude_at(t_us)
    }
    fn height_at(&self, _t_us: u64) -> Result<f64, Unavailable> {
        Ok(self.height_m)
    }
    fn velocity_at(&self, t_us: u64) -> Option<[f64; 2]> {
        self.source.velocity_at(t_us)
    }
    fn held_var_at(&self, t_us: u64) -> [f64; 4] {
        // the attitude's; the height is given, not held
        let [y, p, r, _] = self.source.held_var_at(t_us);
        [y, p, r, 0.0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame older than the rings, or in a dropout between two samples, has no measured
    /// attitude or range: refused as stale (it was given the oldest sample, or an interpolation
    /// across the dropout, as if exact), while a time within the staleness budget of a sample
    /// still reads it.
    #[test]
    fn a_time_no_sample_is_near_is_stale() {
        let mut r = SensorRings::default();
        let att = |deg: f64| Attitude::from_deg(0.0, 0.0, deg);
        // 1.26 s of attitude and range from 10 s, then a 3 s dropout, then more
        for i in 0..64u64 {
            let t_us = 10_000_000 + i * 20_000;
            assert!(r.push(Sample::Attitude {
                t_us,
                att: att(1.0)
            }));
            if i % 2 == 0 {
                assert!(r.push(Sample::Range {
                    t_us,
                    range_m: 20.0,
                    source: AltitudeSource::Rangefinder,
                }));
            }
        }
        assert_eq!(r.attitude_at(5_000_000), Err(Unavailable::Stale));
        assert_eq!(r.height_at(5_000_000), Err(Unavailable::Stale));
        assert!(
            r.attitude_at(9_600_000).is_ok(),
            "within 0.5 s before the oldest"
        );
        assert!(r.height_at(9_600_000).is_ok());
        assert!(r.attitude_at(10_500_000).is_ok());
        let last = 10_000_000 + 63 * 20_000;
        for t_us in [last + 3_000_000, last + 3_020_000] {
            assert!(r.push(Sample::Attitude {
                t_us,
                att: att(40.0)
            }));
            assert!(r.push(Sample::Range {
                t_us,
                range_m: 30.0,
                source: AltitudeSource::Rangefinder,
            }));
        }
        // 1.5 s from either side of the dropout: no interpolation across it
        assert_eq!(r.attitude_at(last + 1_500_000), Err(Unavailable::Stale));
        assert_eq!(r.height_at(last + 1_500_000), Err(Unavailable::Stale));
        // 0.4 s from its start, 0.3 s before its end: read
        assert!(r.attitude_at(last + 400_000).is_ok());
        assert!(r.attitude_at(last + 2_700_000).is_ok());
    }

    /// A value held past the newest sample states the motion it misses: the mean square of its
    /// changes over the age in the last second, (rate · age)² in a steady turn or climb; an
    /// interpolated one in a steady stream states next to nothing.
    #[test]
    fn a_held_value_states_what_the_vehicle_did_meanwhile() {
        let mut r = SensorRings::default();
        assert_eq!(r.held_var_at(1_000_000), [0.0; 4], "nothing to hold");
        assert!(r.push(Sample::Attitude {
            t_us: 1_000_000,
            att: Attitude::from_deg(0.0, 0.0, 10.0),
        }));
        assert_eq!(r.held_var_at(1_300_000), [0.0; 4], "one sample: no rate");
        // less history than the age: its whole change scaled to the age (30°/s over 40 ms,
        // held 300 ms: 9°)
        for k in 1..=2u64 {
            assert!(r.push(Sample::Attitude {
                t_us: 1_000_000 + k * 20_000,
                att: Attitude::from_deg(0.0, 0.0, 10.0 + 0.6 * k as f64),
            }));
        }
        let yaw_deg = r.held_var_at(1_340_000)[0].sqrt().to_degrees();
        assert!((yaw_deg - 9.0).abs() < 1e-6, "yaw σ {yaw_deg}°");
        // 1 s of attitude at 50 Hz turning at 30°/s, the roll flickering by ±0.03° (noise),
        // and range at 20 Hz climbing at 2 m/s
        let mut r = SensorRings::default();
        for i in 0..50u64 {
            let t_us = 1_000_000 + i * 20_000;
            let flicker = if i % 2 == 0 { 0.03 } else { -0.03 };
            assert!(r.push(Sample::Attitude {
                t_us,
                att: Attitude::from_deg(flicker, 2.0, 10.0 + 0.6 * i as f64),
            }));
            if i % 5 == 0 {
                assert!(r.push(Sample::Range {
                    t_us: t_us + 1,
                    range_m: 20.0 + 2.0 * (t_us as f64 * 1e-6 - 1.0),
                    source: AltitudeSource::Rangefinder,
                }));
            }
        }
        // between samples of a steady turn and climb: interpolated, nothing added but the
        // roll's flicker, a hundredth of a degree
        let [yaw, pitch, roll, depth] = r.held_var_at(1_500_010);
        assert!(
            yaw < 1e-14 && pitch < 1e-14 && depth < 1e-12,
            "{yaw} {pitch} {depth}"
        );
        assert!(
            roll.sqrt().to_degrees() < 0.02,
            "roll σ {}°",
            roll.sqrt().to_degrees()
        );
        // 300 ms after the newest attitude (1.98 s): 9° of turn; range newest at 1.900001 s
        let t = 1_980_000 + 300_000;
        let [yaw, pitch, roll, depth] = r.held_var_at(t);
        let yaw_deg = yaw.sqrt().to_degrees();
        assert!((yaw_deg - 9.0).abs() < 0.05, "yaw σ {yaw_deg}°");
        assert!(pitch < 1e-12, "pitch is steady: {pitch}");
        // the flicker over the 300 ms lag is at most 0.06°, far below the 1.8° the last two
        // samples' rate would give
        assert!(
            roll.sqrt().to_degrees() < 0.2,
            "roll σ {}°",
            roll.sqrt().to_degrees()
        );
        let age_s = (t - 1_900_001) as f64 * 1e-6;
        assert!(
            (depth.sqrt() - 2.0 * age_s).abs() < 1e-6,
            "height σ {}",
            depth.sqrt()
        );
        // before the oldest sample, held backwards likewise
        let [yaw, ..] = r.held_var_at(1_000_000 - 100_000);
        assert!((yaw.sqrt().to_degrees() - 3.0).abs() < 0.05);
    }

    /// A value interpolated across a dropout in which the vehicle began to turn states how
    /// far the turn may have left the straight line: level until 1.0 s, no sample until
    /// 1.6 s, then turning at 30°/s from 9°. The chord (15°/s) is 4.5° off at 1.3 s if the
    /// turn began there; a cubic keeping the rates either side (0 and 30°/s) is 2.25° off the
    /// chord, stated as σ, less towards the samples and nothing at them.
    #[test]
    fn a_value_interpolated_across_a_dropout_states_the_turn_it_may_have_missed() {
        let mut r = SensorRings::default();
        let mut push = |t_us: u64, yaw_deg: f64| {
            assert!(r.push(Sample::Attitude {
                t_us,
                att: Attitude::from_deg(0.0, 0.0, yaw_deg),
            }));
        };
        for i in 0..=25u64 {
            push(500_000 + i * 20_000, 0.0);
        }
        for i in 0..=20u64 {
            push(1_600_000 + i * 20_000, 9.0 + 30.0 * (i as f64 * 0.02));
        }
        let yaw_sigma_deg = |t_us: u64| r.held_var_at(t_us)[0].sqrt().to_degrees();
        let mid = yaw_sigma_deg(1_300_000);
        assert!((mid - 2.25).abs() < 0.01, "σ {mid}° in the middle");
        assert!(yaw_sigma_deg(1_000_000) < 1e-9 && yaw_sigma_deg(1_600_000) < 1e-9);
        assert!(yaw_sigma_deg(1_030_000) < 0.5 * mid && yaw_sigma_deg(1_570_000) < 0.5 * mid);
        // the steady parts on either side: nothing
        assert!(yaw_sigma_deg(800_010) < 1e-9 && yaw_sigma_deg(1_800_010) < 1e-9);
    }

    #[test]
    fn velocity_is_the_nearest_fresh_sample_and_absurd_ones_are_refused() {
        let mut r = SensorRings::default();
        assert_eq!(r.velocity_at(0), None);
        assert!(r.push(Sample::Velocity {
            t_us: 1_000_000,
            v_ne_m_s: [5.0, -1.0],
        }));
        assert!(r.push(Sample::Velocity {
            t_us: 1_200_000,
            v_ne_m_s: [5.5, -1.0],
        }));
        assert_eq!(r.velocity_at(1_050_000), Some([5.0, -1.0]));
        assert_eq!(r.velocity_at(1_190_000), Some([5.5, -1.0]));
        assert_eq!(r.velocity_at(2_200_000), Some([5.5, -1.0]));
        assert_eq!(r.velocity_at(2_300_000), None, "stale");
        for bad in [[f64::NAN, 0.0], [0.0, f64::INFINITY], [90.0, 90.0]] {
            assert!(!r.push(Sample::Velocity {
                t_us: 1_300_000,
                v_ne_m_s: bad,
            }));
        }
        assert_eq!(r.velocity_at(1_300_000), Some([5.5, -1.0]));
    }
}
