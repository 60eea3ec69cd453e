//! Kinematic multirotor: a reference trajectory along the mission legs (trapezoidal speed
//! profile), a PD position controller, tilt from the commanded acceleration (thrust direction),
//! a yaw-rate limit, and optional wind gusts (a seeded Ornstein–Uhlenbeck acceleration the
//! controller has to reject). A mission with `vehicle = "crawler"` drives it level and without
//! gusts. Stepped by hand: no clock, fully deterministic.

use crate::mission::{Mission, VehicleKind};
use crate::rng::SplitMix64;
use nalgebra::{Matrix3, Vector3};

/// Simulation step of the vehicle, µs (200 Hz).
pub const DT_US: u64 = 5_000;

/// Standard gravity, m/s².
pub const G_M_S2: f64 = 9.806_65;

/// How the heading is chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum YawMode {
    /// Turn (in a hover, at the yaw-rate limit) to face along each horizontal leg.
    AlongTrack,
    /// Keep the initial heading (north).
    Fixed,
}

/// Vehicle and controller parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleParams {
    /// Reference acceleration on each leg, m/s².
    pub accel_m_s2: f64,
    /// Largest horizontal commanded acceleration, m/s² (limits tilt to atan(a/g)).
    pub max_accel_m_s2: f64,
    /// Yaw-rate limit, deg/s.
    pub max_yaw_rate_deg_s: f64,
    /// Position and velocity gains of the PD controller, 1/s² and 1/s.
    pub kp: f64,
    pub kd: f64,
    /// Wind gust acceleration, standard deviation (m/s²; 0 = calm) and correlation time (s).
    pub gust_sigma_m_s2: f64,
    pub gust_tau_s: f64,
    pub yaw_mode: YawMode,
    /// A crawler's rocking on its tracks while it drives or turns (seams and grout under the
    /// tracks): standard deviation of its pitch and roll, deg (0 = level, the default), a
    /// seeded Ornstein–Uhlenbeck process with correlation time `rock_tau_s`, settling back to
    /// level while the crawler stands. Multicopters ignore it (their tilt is the thrust's).
    pub rock_sigma_deg: f64,
    pub rock_tau_s: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self {
            accel_m_s2: 1.0,
            max_accel_m_s2: 3.0,
            max_yaw_rate_deg_s: 30.0,
            kp: 1.5,
            kd: 2.5,
            gust_sigma_m_s2: 0.3,
            gust_tau_s: 2.0,
            yaw_mode: YawMode::AlongTrack,
            rock_sigma_deg: 0.0,
            rock_tau_s: 0.25,
        }
    }
}

/// True state of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthState {
    pub t_us: u64,
    /// Position in local NED, m; the ground is z = 0, so the height above it is −z.
    pub pos_ned_m: Vector3<f64>,
    pub vel_ned_m_s: Vector3<f64>,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    /// Visual odometry is meant to run now (the current leg has `vo`).
    pub vo: bool,
}

impl TruthState {
    pub fn r_body_to_ned(&self) -> Matrix3<f64> {
        let (sr, cr) = self.roll_rad.sin_cos();
        let (sp, cp) = self.pitch_rad.sin_cos();
        let (sy, cy) = self.yaw_rad.sin_cos();
        Matrix3::new(
            cy * cp,
            cy * sp * sr - sy * cr,
            cy * sp * cr + sy * sr,
            sy * cp,
            sy * sp * sr + cy * cr,
            sy * sp * cr - cy * sr,
            -sp,
            cp * sr,
            cp * cr,
        )
    }
}

#[derive(Clone, Copy, Debug)]
struct Leg {
    from: Vector3<f64>,
    to: Vector3<f64>,
    speed: f64,
    vo: bool,
    yaw_target: Option<f64>,
}

/// Reference on a straight leg with a trapezoidal speed profile: (position, velocity,
/// acceleration) at time `t` since the leg began, and the leg's duration.
fn trapezoid(leg: &Leg, accel: f64, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, f64) {
    let d = leg.to - leg.from;
    let len = d.norm();
    if len < 1e-9 {
        return (leg.to, Vector3::zeros(), Vector3::zeros(), 0.0);
    }
    let u = d / len;
    let v = leg.speed.min((accel * len).sqrt());
    let ta = v / accel;
    let da = 0.5 * accel * ta * ta;
    let tc = (len - 2.0 * da) / v;
    let total = 2.0 * ta + tc;
    let (s, sv, sa) = if t < ta {
        (0.5 * accel * t * t, accel * t, accel)
    } else if t < ta + tc {
        (da + v * (t - ta), v, 0.0)
    } else if t < total {
        let r = total - t;
        (len - 0.5 * accel * r * r, accel * r, -accel)
    } else {
        (len, 0.0, 0.0)
    };
    (leg.from + u * s, u * sv, u * sa, total)
}

/// The simulated vehicle flying a mission.
pub struct Vehicle {
    p: VehicleParams,
    legs: Vec<Leg>,
    leg: usize,
    leg_t: f64,
    turning: bool,
    state: TruthState,
    gust: Vector3<f64>,
    /// A crawler's rocking (pitch, roll), rad.
    rock: (f64, f64),
    rng: SplitMix64,
    done: bool,
    /// A crawler: level, no gusts.
    crawler: bool,
}

impl Vehicle {
    pub fn new(mission: &Mission, p: VehicleParams, seed: u64) -> Self {
        let mut legs = Vec::with_capacity(mission.waypoints.len());
        let mut from = Vector3::<f64>::zeros();
        for w in &mission.waypoints {
            let to = Vector3::new(w.n_m, w.e_m, -w.alt_m);
            let (dn, de) = (to.x - from.x, to.y - from.y);
            let yaw_target =
                (p.yaw_mode == YawMode::AlongTrack && dn.hypot(de) > 1.0).then(|| de.atan2(dn));
            legs.push(Leg {
                from,
                to,
                speed: w.speed_m_s,
                vo: w.vo,
                yaw_target,
            });
            from = to;
        }
        Self {
            p,
            legs,
            leg: 0,
            leg_t: 0.0,
            turning: true,
            state: TruthState {
                t_us: 0,
                pos_ned_m: Vector3::zeros(),
                vel_ned_m_s: Vector3::zeros(),
                roll_rad: 0.0,
                pitch_rad: 0.0,
                yaw_rad: 0.0,
                vo: false,
            },
            gust: Vector3::zeros(),
            rock: (0.0, 0.0),
            rng: SplitMix64::new(seed ^ 0x005E_ED0F_0A17),
            done: mission.waypoints.is_empty(),
            crawler: mission.vehicle == VehicleKind::Crawler,
        }
    }

    pub fn state(&self) -> &TruthState {
        &self.state
    }
    /// The mission is flown (last leg finished and settled).
    pub fn done(&self) -> bool {
        self.done
    }

    /// Advances the simulation by `dt_us`.
    pub fn step(&mut self, dt_us: u64) {
        let dt = dt_us as f64 * 1e-6;
        let Some(leg) = self.legs.get(self.leg).copied() else {
            self.done = true;
            self.state.t_us += dt_us;
            return;
        };
        // yaw turn in a hover before the leg starts
        let mut yaw = self.state.yaw_rad;
        let (p_ref, v_ref, a_ref) = if self.turning {
            let target = leg.yaw_target.unwrap_or(yaw);
            let err = wrap(target - yaw);
            let max = self.p.max_yaw_rate_deg_s.to_radians() * dt;
            yaw = wrap(yaw + err.clamp(-max, max));
            if (wrap(target - yaw)).abs() < 1e-6 {
                self.turning = false;
                self.leg_t = 0.0;
            }
            (leg.from, Vector3::zeros(), Vector3::zeros())
        } else {
            self.leg_t += dt;
            let (p, v, a, total) = trapezoid(&leg, self.p.accel_m_s2, self.leg_t);
            if self.leg_t >= total + 1.0 {
                // settle one second at each waypoint, then the next leg
                self.leg += 1;
                self.turning = true;
                if self.leg >= self.legs.len() {
                    self.done = true;
                }
            }
            (p, v, a)
        };
        // gusts: Ornstein–Uhlenbeck, horizontal
        if self.p.gust_sigma_m_s2 > 0.0 && !self.crawler {
            let (phi, q) = ou_step(dt, self.p.gust_tau_s, self.p.gust_sigma_m_s2);
            self.gust.x = phi * self.gust.x + q * self.rng.normal();
            self.gust.y = phi * self.gust.y + q * self.rng.normal();
        }
        // a crawler rocks while it moves (driving or turning), and settles while it stands
        if self.crawler && self.p.rock_sigma_deg > 0.0 {
            let moving = v_ref.norm() > 1e-3 || (yaw - self.state.yaw_rad).abs() > 1e-9;
            let (phi, q) = ou_step(dt, self.p.rock_tau_s, self.p.rock_sigma_deg.to_radians());
            let q = if moving { q } else { 0.0 };
            self.rock.0 = phi * self.rock.0 + q * self.rng.normal();
            self.rock.1 = phi * self.rock.1 + q * self.rng.normal();
        }
        let s = &mut self.state;
        let mut a_cmd =
            a_ref + (p_ref - s.pos_ned_m) * self.p.kp + (v_ref - s.vel_ned_m_s) * self.p.kd;
        let h = (a_cmd.x * a_cmd.x + a_cmd.y * a_cmd.y).sqrt();
        if h > self.p.max_accel_m_s2 {
            let f = self.p.max_accel_m_s2 / h;
            a_cmd.x *= f;
            a_cmd.y *= f;
        }
        let a = a_cmd + self.gust;
        s.vel_ned_m_s += a * dt;
        s.pos_ned_m += s.vel_ned_m_s * dt;
        if s.pos_ned_m.z > 0.0 {
            s.pos_ned_m.z = 0.0;
            s.vel_ned_m_s.z = s.vel_ned_m_s.z.min(0.0);
        }
        // thrust along −z_body: z_body ∝ g − a_cmd (a crawler stays level on its floor)
        let zb = if self.crawler {
            Vector3::z()
        } else {
            Vector3::new(-a_cmd.x, -a_cmd.y, G_M_S2 - a_cmd.z).normalize()
        };
        let xc = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
        let yb = zb.cross(&xc).normalize();
        let xb = yb.cross(&zb);
        s.pitch_rad = (-xb.z).asin();
        s.roll_rad = yb.z.atan2(zb.z);
        if self.crawler {
            s.pitch_rad += self.rock.0;
            s.roll_rad += self.rock.1;
        }
        s.yaw_rad = yaw;
        s.vo = leg.vo && !self.done;
        s.t_us += dt_us;
    }
}

/// One step `dt` of a stationary Ornstein–Uhlenbeck process of standard deviation `sigma` and
/// correlation time `tau_s`: x ← φ·x + q·n with n ~ N(0, 1).
fn ou_step(dt: f64, tau_s: f64, sigma: f64) -> (f64, f64) {
    let phi = (-dt / tau_s.max(1e-3)).exp();
    (phi, sigma * (1.0 - phi * phi).sqrt())
}

fn wrap(a: f64) -> f64 {
    let mut x = a % std::f64::consts::TAU;
    if x > std::f64::consts::PI {
        x -= std::f64::consts::TAU;
    } else if x <= -std::f64::consts::PI {
        x += std::f64::consts::TAU;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_crawler_stays_level_through_its_turns() {
        let mut m = Mission::square();
        m.vehicle = VehicleKind::Crawler;
        // gusts configured: a crawler ignores them
        let mut v = Vehicle::new(&m, VehicleParams::default(), 1);
        let (mut max_tilt, mut yaws) = (0.0f64, Vec::new());
        while !v.done() && v.state().t_us < 400_000_000 {
            v.step(5_000);
            let s = v.state();
            max_tilt = max_tilt.max(s.roll_rad.abs()).max(s.pitch_rad.abs());
            yaws.push(s.yaw_rad);
        }
        assert!(v.done());
        assert_eq!(max_tilt, 0.0);
        // it still turns: east, then south, then west
        let turned = yaws
            .iter()
            .any(|y| (y - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        assert!(turned);
        // and a multicopter on the same mission does tilt
        let mut v = Vehicle::new(&Mission::square(), VehicleParams::default(), 1);
        let mut tilt = 0.0f64;
        while !v.done() && v.state().t_us < 400_000_000 {
            v.step(5_000);
            tilt = tilt.max(v.state().pitch_rad.abs());
        }
        assert!(tilt > 1f64.to_radians(), "{}", tilt.to_degrees());
    }

    #[test]
    fn a_rocking_crawler_rocks_while_it_moves_and_settles_when_it_stands() {
        let mut m = Mission::square();
        m.vehicle = VehicleKind::Crawler;
        let p = VehicleParams {
            rock_sigma_deg: 0.6,
            ..VehicleParams::default()
        };
        let mut v = Vehicle::new(&m, p, 3);
        let (mut sq, mut n, mut standing_max) = (0.0, 0usize, 0.0f64);
        let mut last_yaw = v.state().yaw_rad;
        while !v.done() && v.state().t_us < 400_000_000 {
            v.step(5_000);
            let s = *v.state();
            let moving = s.vel_ned_m_s.norm() > 0.05 || (s.yaw_rad - last_yaw).abs() > 1e-9;
            last_yaw = s.yaw_rad;
            if moving {
                sq += s.pitch_rad.powi(2) + s.roll_rad.powi(2);
                n += 2;
            }
            // the last second of the mission: standing at the end, settled (τ 0.25 s)
            standing_max = s.pitch_rad.abs().max(s.roll_rad.abs());
        }
        assert!(v.done());
        let rms = (sq / n as f64).sqrt().to_degrees();
        println!("rocking while moving: {rms:.3}° rms");
        // the stated σ, within what a few hundred correlation times give
        assert!((0.45..0.75).contains(&rms), "rock {rms}°");
        assert!(
            standing_max.to_degrees() < 0.05,
            "{}",
            standing_max.to_degrees()
        );
        // the default does not rock (the test above), and the same seed rocks the same
        let mut w = Vehicle::new(&m, p, 3);
        let mut v = Vehicle::new(&m, p, 3);
        for _ in 0..10_000 {
            v.step(5_000);
            w.step(5_000);
        }
        assert_eq!(v.state(), w.state());
    }

    #[test]
    fn flies_delivery_and_tilts_into_acceleration() {
        let mut v = Vehicle::new(
            &Mission::delivery(),
            VehicleParams {
                gust_sigma_m_s2: 0.0,
                ..Default::default()
            },
            1,
        );
        let mut max_pitch = 0.0f64;
        let mut vo_dist = 0.0;
        let mut last = v.state().pos_ned_m;
        while !v.done() && v.state().t_us < 200_000_000 {
            v.step(5_000);
            let s = v.state();
            max_pitch = max_pitch.max(-s.pitch_rad);
            if s.vo {
                vo_dist += (s.pos_ned_m - last).norm();
            }
            last = s.pos_ned_m;
        }
        assert!(v.done());
        let s = v.state();
        assert!(
            (s.pos_ned_m.x - 60.0).abs() < 0.2 && s.pos_ned_m.z.abs() < 0.2,
            "{:?}",
            s.pos_ned_m
        );
        // nose down while accelerating north: pitch about −atan(1/g) ≈ −5.8°
        assert!(
            max_pitch > 4.0f64.to_radians() && max_pitch < 12.0f64.to_radians(),
            "{}",
            max_pitch.to_degrees()
        );
        assert!((vo_dist - 60.0).abs() < 1.0, "VO distance {vo_dist}");
    }
}
