//! The crab angle of a fixed-wing survey from its photo log's own speeds.
//!
//! A fixed-wing holds its course over the ground in a crosswind by pointing into the wind: its
//! heading (where a body-fixed camera looks) differs from the course by the crab angle. senseFly
//! and similar logs write the course (GPSTrack) as the "heading", so the camera's yaw is off by
//! the crab, the same for every photo of a flight line, and up to tens of degrees on a line
//! across the wind. The wind triangle gives it: air velocity = ground velocity − wind, with the
//! air velocity's length the airspeed. Where the log has each photo's ground speed (and, better,
//! airspeed) beside its course, one wind for the flight is fitted by least squares (Gauss–Newton):
//!
//! * with airspeeds: |v_g,i − w| = A_i, two unknowns (the wind's north and east);
//! * without: |v_g,i − w| = A for one airspeed the autopilot holds, three unknowns (a circle fit
//!   of the ground velocities).
//!
//! Each photo's heading is then the direction of v_g,i − w, and its crab's variance is the fit's
//! (its covariance s²(JᵀJ)⁻¹ carried to the angle) plus the sample's own: gusts and the speeds'
//! noise, whose size is the fit's residual s, across an air velocity of length A_i turn it by
//! s / A_i rad. The logged heading's own scatter from photo to photo over straight flight (a
//! Type A estimate from consecutive differences) is stated per photo beside it. Nothing here is
//! fitted to VO or to a pair's GPS step: the wind is what the autopilot itself estimates in
//! flight, from the same speeds.
//!
//! The speeds come from `frames_extra.csv` beside `frames.csv` (columns `file`,
//! `ground_speed_mps`, optional `air_speed_mps`; other columns are the source's own and are not
//! read), else from each photo's own (`frames.csv`'s optional `ground_speed_mps` and
//! `air_speed_mps` columns, or a folder of photos' EXIF GPSSpeed: no airspeeds, so the circle
//! fit). A vehicle that holds its ground speed whatever the wind (a multicopter) shows no wind
//! in its speeds, and gets no crab.

use super::survey::SurveyFrame;
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
use serde::Serialize;
use std::path::Path;

/// Fewest photos with speeds that a wind is fitted from.
pub const MIN_SAMPLES: usize = 10;

/// A ground speed below this (m/s) has no course worth the name (on the ground, a hover).
const MIN_GROUND_MPS: f64 = 1.0;

/// Speeds above this (m/s) are not a survey aircraft's: `frames_extra.csv`'s sample is skipped,
/// a `frames.csv` row refused, an EXIF speed left unknown.
pub const MAX_SPEED_MPS: f64 = 100.0;

/// An airspeed below this (m/s) is a pitot dropout, not flight: that photo's airspeed is taken
/// as not logged.
const MIN_AIR_MPS: f64 = 3.0;

/// The courses' spread the wind needs, before any fit: the smaller eigenvalue of the mean
/// outer product of the courses' unit vectors (0 for one axis flown back and forth, 0.5 for
/// courses all round). Along one axis the speeds give the crosswind's size but not its side
/// (two mirrored winds fit alike), so a few photos across it must break the tie.
const MIN_COURSE_SPREAD: f64 = 0.05;

/// Two winds whose fits differ by less than this in χ² (the residuals' sum of squares over s²)
/// are not told apart: 3σ.
const MIN_MIRROR_CHI2: f64 = 9.0;

/// The logged heading's scatter is never stated below a log's 1° resolution: 1°/√12.
const MIN_JITTER_DEG: f64 = 0.29;

/// The fitted wind is refused when its own standard uncertainty (per axis, the larger) is at
/// least this fraction of the airspeed: the courses flown do not determine it.
const MAX_WIND_U_OF_AIRSPEED: f64 = 0.25;

/// Each photo's speeds (`None` where `frames_extra.csv` has none for it) and how many rows
/// were skipped for impossible speeds.
pub type PhotoSpeeds = (Vec<Option<Speeds>>, usize);

/// Per photo: its ground speed and, if logged, its airspeed (m/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Speeds {
    pub ground_mps: f64,
    pub air_mps: Option<f64>,
}

/// One wind for the flight.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WindFit {
    /// The wind's velocity (where the air moves to), north and east, m/s.
    pub wind_n_mps: f64,
    pub wind_e_mps: f64,
    /// Its covariance, (m/s)², [nn, ne, ee].
    pub wind_cov: [f64; 3],
    /// The airspeed, m/s: fitted (one for the flight) when the log has none, else `None`.
    pub airspeed_mps: Option<f64>,
    /// "logged airspeeds" or "one fitted airspeed".
    pub airspeeds: &'static str,
    /// RMS of the speed residuals |v_g − w| − A, m/s (s, with the fit's degrees of freedom).
    pub residual_mps: f64,
    pub samples: usize,
    /// Samples beyond 3 s of the first fit, dropped once.
    pub rejected: usize,
}

impl WindFit {
    /// The wind's speed, m/s, and the direction it blows from, degrees (0 = north, 90 = east).
    pub fn speed_from(&self) -> (f64, f64) {
        let s = self.wind_n_mps.hypot(self.wind_e_mps);
        let from = (-self.wind_e_mps).atan2(-self.wind_n_mps).to_degrees();
        (s, from.rem_euclid(360.0))
    }

    /// The crab angle (heading − course, rad) of a photo flying `course_rad` at `ground_mps`
    /// (with `air_mps` if logged), its variance (rad²: the fit's, and the sample's own — the
    /// larger of the fit's residual s and this sample's, across an air velocity of length A),
    /// and ∂ψ/∂course, the heading's sensitivity to an error of the logged course
    /// (g·cos(crab)/|v_g − w|: not 1, the wind is fixed while the course turns).
    pub fn crab(&self, course_rad: f64, ground_mps: f64, air_mps: Option<f64>) -> Crab {
        let (s, c) = course_rad.sin_cos();
        let a = Vector2::new(
            ground_mps * c - self.wind_n_mps,
            ground_mps * s - self.wind_e_mps,
        );
        let heading = a.y.atan2(a.x);
        let crab = wrap(heading - course_rad);
        let n2 = a.norm_squared().max(1e-9);
        // ψ = atan2(a_e, a_n), a = v_g − w: ∂ψ/∂w = −(−a_e, a_n)/|a|²
        let g = Vector2::new(a.y / n2, -a.x / n2);
        let cov = Matrix2::new(
            self.wind_cov[0],
            self.wind_cov[1],
            self.wind_cov[1],
            self.wind_cov[2],
        );
        let airspeed = air_mps.or(self.airspeed_mps).unwrap_or(n2.sqrt()).max(1.0);
        let own = self.residual_mps.max((n2.sqrt() - airspeed).abs());
        let var = (g.transpose() * cov * g)[(0, 0)] + (own / airspeed).powi(2);
        Crab {
            crab_rad: crab,
            var_rad2: var,
            d_heading_d_course: ground_mps * crab.cos() / n2.sqrt(),
        }
    }
}

/// One photo's crab ([`WindFit::crab`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Crab {
    pub crab_rad: f64,
    pub var_rad2: f64,
    pub d_heading_d_course: f64,
}

/// A logged airspeed as the fit takes it: one below [`MIN_AIR_MPS`] is a dropout, not logged
/// (the second value says it was dropped).
fn flying(air_mps: Option<f64>) -> (Option<f64>, bool) {
    match air_mps {
        Some(a) if a < MIN_AIR_MPS => (None, true),
        a => (a, false),
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

/// Reads `dir/frames_extra.csv`'s speeds for `frames` (by file name). `Ok(None)` when there is
/// no such file or it has no `ground_speed_mps` column; a row whose ground speed is empty, not
/// finite or beyond [`MAX_SPEED_MPS`] gives that photo no sample, and an airspeed below
/// [`MIN_AIR_MPS`] is taken as not logged (each counted in the second value).
///
/// # Errors
/// A file that cannot be read or parsed, without a `file` column, or with a photo twice.
pub fn read_speeds(dir: &Path, frames: &[SurveyFrame]) -> Result<Option<PhotoSpeeds>, String> {
    let path = dir.join("frames_extra.csv");
    if !path.is_file() {
        return Ok(None);
    }
    let what = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
    let mut rd = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(&path)
        .map_err(|e| what(&e))?;
    let header = rd.headers().map_err(|e| what(&e))?.clone();
    let col = |name: &str| header.iter().position(|h| h == name);
    let file = col("file").ok_or_else(|| what(&"no \"file\" column"))?;
    let Some(ground) = col("ground_speed_mps") else {
        return Ok(None);
    };
    let air = col("air_speed_mps");
    let mut by_file: std::collections::HashMap<String, (f64, Option<f64>)> =
        std::collections::HashMap::new();
    let mut skipped = 0;
    for (i, r) in rd.records().enumerate() {
        let r = r.map_err(|e| what(&format!("row {}: {e}", i + 2)))?;
        let num = |c: usize| -> Option<Option<f64>> {
            match r.get(c).map(str::trim) {
                None | Some("") => Some(None),
                Some(t) => t
                    .parse::<f64>()
                    .ok()
                    .filter(|v| (0.0..=MAX_SPEED_MPS).contains(v))
                    .map(Some),
            }
        };
        let g = num(ground);
        // a pitot dropout (0, or near it) is an airspeed not logged, counted
        let a = air.map_or(Some(None), num).map(|a| {
            let (a, dropped) = flying(a);
            skipped += usize::from(dropped);
            a
        });
        let name = r.get(file).unwrap_or_default().to_string();
        match (g, a) {
            (Some(Some(g)), Some(a)) => {
                if by_file.insert(name.clone(), (g, a)).is_some() {
                    return Err(what(&format!("row {}: {name} appears twice", i + 2)));
                }
            }
            _ => skipped += 1,
        }
    }
    let out = frames
        .iter()
        .map(|f| {
            by_file.get(&f.file).map(|&(g, a)| Speeds {
                ground_mps: g,
                air_mps: a,
            })
        })
        .collect();
    Ok(Some((out, skipped)))
}

/// Fits one wind to photos flying `course_rad` at `speeds` (those with a ground speed of at
/// least 1 m/s). Where at least [`MIN_SAMPLES`] of them have an airspeed, those fit
/// |v_g − w| = A_i; else one airspeed is fitted for all. One pass drops samples beyond 3 s and
/// refits.
///
/// # Errors
/// Fewer than [`MIN_SAMPLES`] samples, a fit that does not converge, or a wind whose own u is
/// at least a quarter of the airspeed (the courses flown do not determine it).
pub fn fit(course_rad: &[f64], speeds: &[Speeds]) -> Result<WindFit, String> {
    let samples: Vec<(f64, Speeds)> = course_rad
        .iter()
        .zip(speeds)
        .filter(|(c, s)| c.is_finite() && s.ground_mps >= MIN_GROUND_MPS)
        .map(|(c, s)| (*c, *s))
        .collect();
    // the courses' spread first, whatever the speeds say
    let (sxx, sxy, syy) = samples.iter().fold((0.0, 0.0, 0.0), |(a, b, c), (t, _)| {
        let (s, co) = t.sin_cos();
        (a + co * co, b + co * s, c + s * s)
    });
    let n = samples.len().max(1) as f64;
    let spread = Matrix2::new(sxx / n, sxy / n, sxy / n, syy / n).symmetric_eigen();
    let lo = spread.eigenvalues.min();
    if samples.len() >= MIN_SAMPLES && (lo.is_nan() || lo < MIN_COURSE_SPREAD) {
        return Err(format!(
            "the courses flown lie along one axis (their spread {lo:.3} across it, below {MIN_COURSE_SPREAD}): the speeds give the crosswind's size, not its side"
        ));
    }
    // the photos with a logged airspeed fit |v_g − w| = A_i where there are enough of them
    let with_air_n = samples.iter().filter(|(_, s)| s.air_mps.is_some()).count();
    let with_air = with_air_n >= MIN_SAMPLES;
    let samples: Vec<(f64, Speeds)> = if with_air {
        samples
            .into_iter()
            .filter(|(_, s)| s.air_mps.is_some())
            .collect()
    } else {
        samples
    };
    let first = solve(&samples, with_air, None)?;
    let keep: Vec<(f64, Speeds)> = samples
        .iter()
        .zip(&first.residuals)
        .filter(|(_, r)| r.abs() <= 3.0 * first.s)
        .map(|(x, _)| *x)
        .collect();
    let rejected = samples.len() - keep.len();
    let sol = if rejected > 0 {
        solve(&keep, with_air, None)?
    } else {
        first
    };
    // the mirrored wind (reflected across the courses' main axis) as a second start: if it
    // fits as well, the speeds do not tell the two apart
    let axis = {
        let k = usize::from(spread.eigenvalues[0] < spread.eigenvalues[1]);
        Vector2::new(spread.eigenvectors[(0, k)], spread.eigenvectors[(1, k)])
    };
    let mirror = 2.0 * sol.w.dot(&axis) * axis - sol.w;
    if let Ok(other) = solve(&keep, with_air, Some(mirror)) {
        let s2 = sol.s * sol.s;
        let gap = (other.sse - sol.sse) / s2.max(1e-12);
        let apart = (other.w - sol.w).norm() > 3.0 * sol.cov[0].max(sol.cov[2]).sqrt();
        if apart && gap < MIN_MIRROR_CHI2 {
            return Err(format!(
                "two mirrored winds fit the speeds alike ({:.1} and {:.1} m/s across the courses' axis, χ² apart by {gap:.1}): the courses flown do not tell the crosswind's side",
                sol.w.dot(&Vector2::new(-axis.y, axis.x)),
                other.w.dot(&Vector2::new(-axis.y, axis.x))
            ));
        }
    }

    let airspeed = sol.airspeed.unwrap_or_else(|| {
        keep.iter().filter_map(|(_, s)| s.air_mps).sum::<f64>() / keep.len() as f64
    });
    let u = sol.cov[0].max(sol.cov[2]).sqrt();
    if u.is_nan() || u >= MAX_WIND_U_OF_AIRSPEED * airspeed {
        return Err(format!(
            "the courses flown do not determine the wind: its u {u:.2} m/s is at least a quarter of the airspeed {airspeed:.1} m/s"
        ));
    }
    let speed = sol.w.norm();
    if speed.is_nan() || speed >= airspeed {
        return Err(format!(
            "the fitted wind {speed:.1} m/s is not below the airspeed {airspeed:.1} m/s: the aircraft could not have flown its upwind lines"
        ));
    }
    Ok(WindFit {
        wind_n_mps: sol.w.x,
        wind_e_mps: sol.w.y,
        wind_cov: sol.cov,
        airspeed_mps: sol.airspeed,
        airspeeds: if with_air {
            "logged airspeeds"
        } else {
            "one fitted airspeed"
        },
        residual_mps: sol.s,
        samples: keep.len(),
        rejected,
    })
}

struct Solution {
    w: Vector2<f64>,
    airspeed: Option<f64>,
    cov: [f64; 3],
    s: f64,
    /// The residuals' sum of squares.
    sse: f64,
    residuals: Vec<f64>,
}

/// Gauss–Newton from `start` (else calm air).
fn solve(
    samples: &[(f64, Speeds)],
    with_air: bool,
    start: Option<Vector2<f64>>,
) -> Result<Solution, String> {
    let p = if with_air { 2 } else { 3 };
    let n = samples.len();
    if n < MIN_SAMPLES.max(p + 2) {
        return Err(format!(
            "{n} photos with a ground speed of at least {MIN_GROUND_MPS} m/s: a wind needs {MIN_SAMPLES}"
        ));
    }
    let vg: Vec<Vector2<f64>> = samples
        .iter()
        .map(|(c, s)| Vector2::new(s.ground_mps * c.cos(), s.ground_mps * c.sin()))
        .collect();
    let mean_g = samples.iter().map(|(_, s)| s.ground_mps).sum::<f64>() / n as f64;
    // x = (w_n, w_e[, A]): start in calm air unless told
    let w0 = start.unwrap_or_else(Vector2::zeros);
    let mut x = DVector::from_vec(if with_air {
        vec![w0.x, w0.y]
    } else {
        vec![w0.x, w0.y, mean_g]
    });
    let eval = |x: &DVector<f64>| -> (DVector<f64>, DMatrix<f64>) {
        let w = Vector2::new(x[0], x[1]);
        let mut r = DVector::zeros(n);
        let mut j = DMatrix::zeros(n, p);
        for (i, ((_, s), v)) in samples.iter().zip(&vg).enumerate() {
            let d = v - w;
            let len = d.norm().max(1e-9);
            let a = if with_air {
                s.air_mps.unwrap_or(0.0)
            } else {
                x[2]
            };
            r[i] = len - a;
            j[(i, 0)] = -d.x / len;
            j[(i, 1)] = -d.y / len;
            if !with_air {
                j[(i, 2)] = -1.0;
            }
        }
        (r, j)
    };
    let mut converged = false;
    for _ in 0..100 {
        let (r, j) = eval(&x);
        let jtj = j.transpose() * &j;
        let step = jtj
            .clone()
            .lu()
            .solve(&(-(j.transpose() * r)))
            .ok_or("the speeds' normal equations are singular: the courses flown do not determine the wind")?;
        x += &step;
        if !x.iter().all(|v| v.is_finite()) {
            break;
        }
        if step.norm() < 1e-9 {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err("the wind fit did not converge".into());
    }
    let (r, j) = eval(&x);
    let s2 = r.norm_squared() / (n - p) as f64;
    let jtj = j.transpose() * j;
    // the geometry alone, whatever the residuals: courses that give the fit fewer independent
    // directions than unknowns (one line flown back and forth without airspeeds) leave the wind
    // undetermined even where the speeds fit exactly
    let eig = jtj.clone().symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    if lo.is_nan() || lo <= 1e-6 * hi {
        return Err(
            "the courses flown do not determine the wind: too few independent directions".into(),
        );
    }
    let inv = jtj
        .try_inverse()
        .ok_or("the speeds' normal equations are singular")?;
    let cov = [s2 * inv[(0, 0)], s2 * inv[(0, 1)], s2 * inv[(1, 1)]];
    if !(with_air || x[2] > MIN_GROUND_MPS) || !cov.iter().all(|v| v.is_finite()) {
        return Err("the wind fit gave no airspeed or covariance".into());
    }
    Ok(Solution {
        w: Vector2::new(x[0], x[1]),
        airspeed: (!with_air).then(|| x[2]),
        cov,
        s: s2.sqrt(),
        sse: r.norm_squared(),
        residuals: r.iter().copied().collect(),
    })
}

/// What the wind did to the photos' headings.
#[derive(Clone, Debug, Default, Serialize)]
pub struct CrabReport {
    /// The crab was added to each photo's heading.
    pub used: bool,
    /// Why it was or was not.
    pub why: String,
    /// Where the speeds came from: "frames_extra.csv" or each photo's own.
    pub speeds_from: &'static str,
    pub wind: Option<WindFit>,
    /// The spread (MAD as σ, about its own median) of logged heading − GPS course and of
    /// logged − (GPS course + crab) over straight flight, degrees: which one the log wrote.
    pub logged_vs_course_deg: Option<f64>,
    pub logged_vs_heading_deg: Option<f64>,
    /// The crab's range over the photos and its standard uncertainty's median, degrees.
    pub crab_min_deg: Option<f64>,
    pub crab_max_deg: Option<f64>,
    pub crab_u_median_deg: Option<f64>,
    /// The logged heading's own scatter from photo to photo over straight flight, degrees
    /// (stated per photo beside the crab's u), and the photo pairs it was measured on.
    pub heading_jitter_deg: Option<f64>,
    pub jitter_pairs: usize,
}

impl CrabReport {
    fn not_used(why: impl Into<String>) -> Self {
        CrabReport {
            why: why.into(),
            ..CrabReport::default()
        }
    }
}

/// Consecutive GPS steps that turn by less than this are straight flight: a survey line's
/// weaving stays within it (the photos' courses scatter by ~10° on a small fixed-wing in
/// light turbulence), a turn between lines (~180°) does not. A tighter bound would keep only
/// the calmest stretches and understate the heading's scatter.
const STRAIGHT_DEG: f64 = 30.0;

/// Each photo's course over the ground from its GPS neighbours (the central difference), where
/// the two steps around it turn by less than [`STRAIGHT_DEG`]; `None` elsewhere.
fn gps_courses(frames: &[SurveyFrame]) -> Vec<Option<f64>> {
    let Some(first) = frames.first() else {
        return Vec::new();
    };
    let (lat0, lon0) = (first.lat_deg, first.lon_deg);
    let p: Vec<Vector2<f64>> = frames.iter().map(|f| f.local_ne_m(lat0, lon0)).collect();
    let dir = |a: Vector2<f64>, b: Vector2<f64>| {
        let d = b - a;
        (d.norm() > 1.0).then(|| d.y.atan2(d.x))
    };
    (0..frames.len())
        .map(|i| {
            if i == 0 || i + 1 == frames.len() {
                return None;
            }
            let (a, b) = (dir(p[i - 1], p[i])?, dir(p[i], p[i + 1])?);
            (wrap(b - a).abs() < STRAIGHT_DEG.to_radians()).then(|| dir(p[i - 1], p[i + 1]))?
        })
        .collect()
}

/// Fewest consecutive straight-flight photo pairs the heading's jitter is measured from.
pub const MIN_JITTER_PAIRS: usize = 10;

/// The log's own heading scatter from photo to photo over straight flight (rad), and the pairs
/// it is measured on: a Type A estimate from consecutive differences, σ = median |Δψ| / 0.6745
/// / √2 (the median, so that a line's start or end among them does not count as noise). Where
/// the GPS track is straight the course is constant, so what the logged heading does there is
/// its own noise (GPS course noise, the log's timing against the exposure, the aircraft's
/// weaving), which the crab of a mean wind does not hold.
fn heading_jitter(frames: &[SurveyFrame], straight: &[Option<f64>]) -> Option<(f64, usize)> {
    let d: Vec<f64> = frames
        .windows(2)
        .zip(straight.windows(2))
        .filter(|(_, g)| g[0].is_some() && g[1].is_some())
        .filter_map(|(f, _)| {
            Some(wrap((f[1].flight_yaw_deg? - f[0].flight_yaw_deg?).to_radians()).abs())
        })
        .collect();
    let n = d.len();
    (n >= MIN_JITTER_PAIRS).then(|| {
        median(d).map(|m| {
            let sigma = m / 0.6745 / 2f64.sqrt();
            (sigma.max(MIN_JITTER_DEG.to_radians()), n)
        })
    })?
}

/// The spread of angles `d` (rad) about their own median, degrees: the MAD scaled to σ for
/// normal noise (a constant offset does not count).
fn spread_deg(d: &[f64]) -> Option<f64> {
    let m = median(d.to_vec())?;
    median(d.iter().map(|x| wrap(x - m).abs()).collect()).map(|v| (v / 0.6745).to_degrees())
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[v.len() / 2])
}

/// Fits the wind to the photo log's speeds in `dir` and, where the log's heading is the course
/// over the ground, sets each photo's crab (`crab_deg`, `crab_var_rad2`) in `frames`. The log
/// wrote the course, not the heading, when its heading is nearer to the GPS track's course than
/// to that course plus the fitted crab (over straight flight); a compass heading already holds
/// the crab and is left alone.
///
/// # Errors
/// An unreadable or malformed `frames_extra.csv`.
pub fn apply_crab(dir: &Path, frames: &mut [SurveyFrame]) -> Result<CrabReport, String> {
    let (speeds, skipped, from) = match read_speeds(dir, frames)? {
        Some((s, k)) => (s, k, "frames_extra.csv"),
        None if frames.iter().any(|f| f.ground_speed_mps.is_some()) => (
            frames
                .iter()
                .map(|f| {
                    f.ground_speed_mps.map(|g| Speeds {
                        ground_mps: g,
                        air_mps: flying(f.air_speed_mps).0,
                    })
                })
                .collect(),
            frames
                .iter()
                .filter(|f| flying(f.air_speed_mps).1)
                .count(),
            "each photo's own speeds (frames.csv's columns, or EXIF GPSSpeed)",
        ),
        None => {
            return Ok(CrabReport::not_used(
                "no speeds (no frames_extra.csv with a ground_speed_mps column, no ground_speed_mps column in frames.csv, no EXIF GPSSpeed): the crab angle is not known, the heading's u covers it",
            ))
        }
    };
    let logged: Vec<Option<f64>> = frames
        .iter()
        .map(|f| f.flight_yaw_deg.map(f64::to_radians))
        .collect();
    let (courses, sp): (Vec<f64>, Vec<Speeds>) = logged
        .iter()
        .zip(&speeds)
        .filter_map(|(c, s)| Some(((*c)?, (*s)?)))
        .unzip();
    let matched = speeds.iter().filter(|s| s.is_some()).count();
    let wind = match fit(&courses, &sp) {
        Ok(w) => w,
        Err(e) => {
            return Ok(CrabReport {
                speeds_from: from,
                ..CrabReport::not_used(format!(
                    "no wind: {e} ({matched} of {} photos have a speed from {from}; {skipped} rows skipped)",
                    frames.len()
                ))
            })
        }
    };
    let crabs: Vec<Option<Crab>> = logged
        .iter()
        .zip(&speeds)
        .map(|(c, s)| {
            let (c, s) = ((*c)?, (*s)?);
            (s.ground_mps >= MIN_GROUND_MPS).then(|| wind.crab(c, s.ground_mps, s.air_mps))
        })
        .collect();
    let gps = gps_courses(frames);
    let (mut as_course, mut as_heading) = (Vec::new(), Vec::new());
    for ((g, l), c) in gps.iter().zip(&logged).zip(&crabs) {
        if let (Some(g), Some(l), Some(c)) = (g, l, c) {
            as_course.push(wrap(l - g));
            as_heading.push(wrap(l - g - c.crab_rad));
        }
    }
    let compared = as_course.len();
    let (vc, vh) = (spread_deg(&as_course), spread_deg(&as_heading));
    let jitter = heading_jitter(frames, &gps);
    let deg: Vec<f64> = crabs
        .iter()
        .flatten()
        .map(|c| c.crab_rad.to_degrees())
        .collect();
    let mut report = CrabReport {
        used: false,
        why: String::new(),
        speeds_from: from,
        wind: Some(wind.clone()),
        logged_vs_course_deg: vc,
        logged_vs_heading_deg: vh,
        crab_min_deg: deg.iter().copied().reduce(f64::min),
        crab_max_deg: deg.iter().copied().reduce(f64::max),
        crab_u_median_deg: median(
            crabs
                .iter()
                .flatten()
                .map(|c| c.var_rad2.sqrt().to_degrees())
                .collect(),
        ),
        heading_jitter_deg: jitter.map(|j| j.0.to_degrees()),
        jitter_pairs: jitter.map_or(0, |j| j.1),
    };
    let skipped = if skipped > 0 {
        format!(" ({skipped} rows with impossible speeds skipped)")
    } else {
        String::new()
    };
    // which the log wrote, each compared after its constant offset (a mounting yaw, the
    // declination) is removed, and only when the two spreads differ by more than their own
    // noise: the log-ratio of two MADs of n samples has a standard error ≤ 1.65/√n
    let margin = (2.0 * 1.65 / (compared.max(1) as f64).sqrt()).exp();
    match (vc, vh) {
        (Some(c), Some(h)) if c * margin < h => {
            let Some((jitter, _)) = jitter else {
                report.why = format!(
                    "fewer than {MIN_JITTER_PAIRS} consecutive photos on straight flight: the logged heading's own scatter is not known, so no photo's heading is changed"
                );
                return Ok(report);
            };
            if let Some(i) = crabs.iter().position(Option::is_none) {
                report.why = format!(
                    "{} has no ground speed of at least {MIN_GROUND_MPS} m/s from {from} (or no heading; {matched} of {} photos have a speed): its crab is unknown, so no photo's heading is changed",
                    frames[i].file,
                    frames.len()
                );
                return Ok(report);
            }
            for (f, c) in frames.iter_mut().zip(&crabs) {
                if let Some(c) = c {
                    f.crab_deg = c.crab_rad.to_degrees();
                    f.crab_var_rad2 = c.var_rad2 + (c.d_heading_d_course * jitter).powi(2);
                }
            }
            report.used = true;
            report.why = format!(
                "the log's heading is the course over the ground (its spread about the GPS track's course {c:.1}°, about the heading the wind gives {h:.1}°, {compared} photos on straight flight): each photo's heading is its course plus the crab from the wind, its u the crab's and the log's own heading scatter of {:.1}° per photo{skipped}",
                jitter.to_degrees()
            );
        }
        (Some(c), Some(h)) if h * margin < c => {
            report.why = format!(
                "the log's heading is a heading, not the course (its spread about the heading the wind gives {h:.1}°, about the GPS track's course {c:.1}°, {compared} photos on straight flight): it holds the crab already{skipped}"
            );
        }
        (Some(c), Some(h)) => {
            report.why = format!(
                "whether the log's heading is the course or the heading is not told (its spread about the GPS track's course {c:.1}°, about the heading the wind gives {h:.1}°, {compared} photos on straight flight: closer than ×{margin:.2}): left as logged{skipped}"
            );
        }
        _ => {
            report.why = format!(
                "no straight flight to tell whether the log's heading is the course or the heading: left as logged{skipped}"
            );
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(wind: Vector2<f64>, air: f64, courses_deg: &[f64]) -> (Vec<f64>, Vec<Speeds>) {
        // a ground velocity along each course with |v_g − w| = air: v_g = g·u, |g·u − w| = A
        let mut c = Vec::new();
        let mut s = Vec::new();
        for d in courses_deg {
            let u = Vector2::new(d.to_radians().cos(), d.to_radians().sin());
            let b = u.dot(&wind);
            let g = b + (air * air - (wind.norm_squared() - b * b)).sqrt();
            c.push(d.to_radians());
            s.push(Speeds {
                ground_mps: g,
                air_mps: Some(air),
            });
        }
        (c, s)
    }

    fn without_airspeeds(s: &[Speeds]) -> Vec<Speeds> {
        s.iter()
            .map(|x| Speeds {
                air_mps: None,
                ..*x
            })
            .collect()
    }

    /// The crab of a ground velocity `g` along `course` in `wind`, by the triangle itself.
    fn true_crab(wind: Vector2<f64>, course: f64, g: f64) -> f64 {
        let head = Vector2::new(g * course.cos(), g * course.sin()) - wind;
        wrap(head.y.atan2(head.x) - course)
    }

    #[test]
    fn a_wind_is_recovered_from_courses_and_speeds_with_and_without_airspeeds() {
        let wind = Vector2::new(-2.5, -1.9);
        let courses: Vec<f64> = (0..36).map(|i| f64::from(i) * 10.0).collect();
        let (c, s) = samples(wind, 9.0, &courses);
        let f = fit(&c, &s).expect("fit");
        assert!((f.wind_n_mps - wind.x).abs() < 1e-6 && (f.wind_e_mps - wind.y).abs() < 1e-6);
        let no_air = without_airspeeds(&s);
        let f = fit(&c, &no_air).expect("circle fit");
        assert!((f.wind_n_mps - wind.x).abs() < 1e-6 && (f.wind_e_mps - wind.y).abs() < 1e-6);
        assert!((f.airspeed_mps.expect("airspeed") - 9.0).abs() < 1e-6);
        // the crab across the wind: a course of 90° with the wind from the north-east
        let (g, a) = (s[9].ground_mps, s[9].air_mps);
        let crab = f.crab(c[9], g, a).crab_rad;
        assert!((crab - true_crab(wind, c[9], g)).abs() < 1e-6);
        assert!(crab.to_degrees().abs() > 5.0);
    }

    #[test]
    fn one_line_back_and_forth_does_not_determine_the_wind_without_airspeeds() {
        let wind = Vector2::new(-2.0, 1.0);
        let courses: Vec<f64> = (0..20)
            .map(|i| if i % 2 == 0 { 60.0 } else { 240.0 })
            .collect();
        let (c, s) = samples(wind, 9.0, &courses);
        let no_air = without_airspeeds(&s);
        assert!(fit(&c, &no_air).is_err());
    }

    /// Three straight lines of photos 30 m apart (courses 60°, 240°, 150°) flown at 9 m/s
    /// through the air in `wind`, their log's heading the course (`logged_course`) or the
    /// heading; the speeds in `dir/frames_extra.csv`.
    fn flight(dir: &Path, wind: Vector2<f64>, logged_course: bool) -> Vec<SurveyFrame> {
        flight_logged(dir, wind, logged_course, 0.0, 0.0)
    }

    /// A pseudo-random number of variance 1 for photo `i` (uniform, deterministic).
    fn noise(i: usize) -> f64 {
        ((i * 7919 + 13) % 101) as f64 / 101.0 * 12f64.sqrt() - 12f64.sqrt() / 2.0
    }

    /// As [`flight`], the log's heading off by `bias_deg` and by `jitter_deg` of noise per photo.
    fn flight_logged(
        dir: &Path,
        wind: Vector2<f64>,
        logged_course: bool,
        bias_deg: f64,
        jitter_deg: f64,
    ) -> Vec<SurveyFrame> {
        let (mut frames, mut extra) = (
            Vec::new(),
            vec!["file,time,ground_speed_mps,air_speed_mps".to_string()],
        );
        let mut at = Vector2::new(0.0, 0.0);
        for (l, course) in [60.0f64, 240.0, 150.0].iter().enumerate() {
            let (c, s) = samples(wind, 9.0, &[*course]);
            let (g, a) = (s[0].ground_mps, s[0].air_mps.unwrap_or(0.0));
            let base = if logged_course {
                *course
            } else {
                course + true_crab(wind, c[0], g).to_degrees()
            };
            for i in 0..12 {
                let yaw = base + bias_deg + jitter_deg * noise(12 * l + i);
                let file = format!("{l}_{i}.jpg");
                let r = crate::eval::survey::EARTH_RADIUS_M;
                let lat = 41.0 + (at.x / r).to_degrees();
                let lon = -83.0 + (at.y / (r * 41.0f64.to_radians().cos())).to_degrees();
                frames.push(SurveyFrame {
                    file: file.clone(),
                    lat_deg: lat,
                    lon_deg: lon,
                    rel_alt_m: 70.0,
                    gimbal_pitch_deg: Some(-90.0),
                    gimbal_yaw_deg: Some(yaw),
                    flight_yaw_deg: Some(yaw),
                    flight_roll_deg: Some(0.0),
                    flight_pitch_deg: Some(0.0),
                    focal_px: 1400.0,
                    width_px: 2000,
                    height_px: 1500,
                    range_m: None,
                    crab_deg: 0.0,
                    crab_var_rad2: 0.0,
                    ground_speed_mps: Some(g),
                    air_speed_mps: None,
                });
                extra.push(format!("{file},2013:06:04 13:37:{i:02},{g},{a}"));
                at += 30.0 * Vector2::new(c[0].cos(), c[0].sin());
            }
            // the turn to the next line: 200 m sideways
            at += Vector2::new(0.0, 200.0);
        }
        std::fs::create_dir_all(dir).expect("dir");
        std::fs::write(dir.join("frames_extra.csv"), extra.join("\n") + "\n").expect("extra");
        frames
    }

    #[test]
    fn the_crab_is_added_where_the_log_wrote_the_course_and_not_where_it_wrote_the_heading() {
        let dir = std::env::temp_dir().join(format!("vouch-wind-{}", std::process::id()));
        let wind = Vector2::new(-2.5, -1.9);
        let mut frames = flight(&dir, wind, true);
        let r = apply_crab(&dir, &mut frames).expect("crab");
        assert!(r.used, "{r:?}");
        let w = r.wind.as_ref().expect("wind");
        assert!((w.wind_n_mps - wind.x).abs() < 1e-6 && (w.wind_e_mps - wind.y).abs() < 1e-6);
        // each photo's heading is now where the aircraft pointed; the straight lines' logged
        // headings do not scatter, so the crab's u is the fit's alone (exact speeds: ~0)
        for f in &frames {
            let (c, s) = samples(wind, 9.0, &[f.flight_yaw_deg.unwrap_or(0.0)]);
            let want = true_crab(wind, c[0], s[0].ground_mps).to_degrees();
            assert!((f.crab_deg - want).abs() < 1e-6, "{} {want}", f.crab_deg);
            // what is left is the floor of the heading's scatter, 1°/√12, through ∂ψ/∂course
            let floor = (2.0 * MIN_JITTER_DEG.to_radians()).powi(2);
            assert!(
                f.crab_var_rad2 > 0.0 && f.crab_var_rad2 < floor,
                "{}",
                f.crab_var_rad2
            );
        }
        // the cross-wind line's crab is large: asin(crosswind / airspeed)
        assert!(frames[30].crab_deg.abs() > 10.0, "{}", frames[30].crab_deg);
        // a log that wrote the heading already holds the crab: left alone
        let mut frames = flight(&dir, wind, false);
        let r = apply_crab(&dir, &mut frames).expect("crab");
        assert!(!r.used && r.why.contains("not the course"), "{r:?}");
        assert!(frames
            .iter()
            .all(|f| f.crab_deg == 0.0 && f.crab_var_rad2 == 0.0));
        // without frames_extra.csv the photos' own ground speeds give the wind (no airspeeds:
        // the circle fit), and the same crab
        std::fs::remove_file(dir.join("frames_extra.csv")).expect("rm");
        let mut frames = flight(&dir, wind, true);
        std::fs::remove_file(dir.join("frames_extra.csv")).expect("rm");
        let r = apply_crab(&dir, &mut frames).expect("photo speeds");
        assert!(r.used && r.speeds_from.contains("own speeds"), "{r:?}");
        let w = r.wind.as_ref().expect("wind");
        assert!((w.wind_n_mps - wind.x).abs() < 1e-6 && (w.wind_e_mps - wind.y).abs() < 1e-6);
        assert!((w.airspeed_mps.unwrap_or(0.0) - 9.0).abs() < 1e-6, "{w:?}");
        assert!(
            (frames[30].crab_deg
                - true_crab(
                    wind,
                    150f64.to_radians(),
                    frames[30].ground_speed_mps.unwrap_or(0.0)
                )
                .to_degrees())
            .abs()
                < 1e-6
        );
        // no speeds, no crab
        for f in &mut frames {
            f.ground_speed_mps = None;
            f.crab_deg = 0.0;
        }
        let r = apply_crab(&dir, &mut frames).expect("no speeds");
        assert!(!r.used && r.wind.is_none(), "{r:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_compass_heading_with_an_offset_is_not_taken_for_the_course() {
        // a compass heading 4° off (declination, mounting): its offset from the heading the
        // wind gives is constant, from the course it changes with every line's crab
        let dir = std::env::temp_dir().join(format!("vouch-wind-bias-{}", std::process::id()));
        let mut frames = flight_logged(&dir, Vector2::new(-2.5, -1.9), false, 4.0, 0.0);
        let r = apply_crab(&dir, &mut frames).expect("crab");
        assert!(!r.used && r.why.contains("not the course"), "{r:?}");
        assert!(frames.iter().all(|f| f.crab_deg == 0.0));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_logged_heading_s_own_scatter_is_measured_and_stated() {
        let dir = std::env::temp_dir().join(format!("vouch-wind-jitter-{}", std::process::id()));
        let wind = Vector2::new(-2.5, -1.9);
        let mut frames = flight_logged(&dir, wind, true, 0.0, 3.0);
        let r = apply_crab(&dir, &mut frames).expect("crab");
        assert!(r.used, "{r:?}");
        let j = r.heading_jitter_deg.expect("jitter");
        assert!((2.0..4.5).contains(&j), "scatter {j}° for 3° drawn");
        // each photo states it, through ∂ψ/∂course (0.3–1.8 here), beside the fit's
        let w = r.wind.as_ref().expect("wind");
        for f in &frames {
            let c = w.crab(
                f.flight_yaw_deg.unwrap_or(0.0).to_radians(),
                f.ground_speed_mps.unwrap_or(0.0),
                Some(9.0),
            );
            let want = c.var_rad2 + (c.d_heading_d_course * j.to_radians()).powi(2);
            assert!(
                (f.crab_var_rad2 - want).abs() < 1e-12,
                "{} {want}",
                f.crab_var_rad2
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn one_axis_flown_back_and_forth_leaves_the_crosswind_s_side_open_even_with_airspeeds() {
        // a corridor: 60° and 240° with a few degrees of weaving and noisy speeds; the two
        // mirrored winds fit alike, so none is taken
        let wind = Vector2::new(-2.0, 3.0);
        let courses: Vec<f64> = (0..30)
            .map(|i| if i % 2 == 0 { 60.0 } else { 240.0 } + 2.0 * noise(i))
            .collect();
        let (c, mut s) = samples(wind, 9.0, &courses);
        for (i, x) in s.iter_mut().enumerate() {
            x.ground_mps += 0.3 * noise(i + 50);
        }
        let e = fit(&c, &s).expect_err("one axis");
        assert!(e.contains("one axis"), "{e}");
        assert!(fit(&c, &without_airspeeds(&s)).is_err());
    }

    #[test]
    fn frames_extra_csv_s_rows_are_checked() {
        let dir = std::env::temp_dir().join(format!("vouch-wind-rows-{}", std::process::id()));
        let mut frames = flight(&dir, Vector2::new(-2.5, -1.9), true);
        // a photo twice: refused, naming it
        let text = std::fs::read_to_string(dir.join("frames_extra.csv")).expect("extra");
        let twice = format!("{text}0_3.jpg,t,7.0,9.0\n");
        std::fs::write(dir.join("frames_extra.csv"), twice).expect("write");
        let e = read_speeds(&dir, &frames).expect_err("twice");
        assert!(e.contains("0_3.jpg appears twice"), "{e}");
        // a pitot dropout (0 m/s), an empty and an impossible ground speed: counted, not used
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        lines[1] = "0_0.jpg,t,7.0,0".into();
        lines[2] = "0_1.jpg,t,,9.0".into();
        lines[3] = "0_2.jpg,t,inf,9.0".into();
        std::fs::write(dir.join("frames_extra.csv"), lines.join("\n") + "\n").expect("write");
        let (sp, skipped) = read_speeds(&dir, &frames).expect("read").expect("speeds");
        assert_eq!(skipped, 3);
        assert_eq!(sp[0].map(|x| x.air_mps), Some(None));
        assert!(sp[1].is_none() && sp[2].is_none());
        // those photos still fit (their ground speed where it is one): the crab is applied
        // to every photo that has a speed, and none without, so none is changed
        let r = apply_crab(&dir, &mut frames).expect("crab");
        assert!(!r.used && r.why.contains("0_1.jpg"), "{r:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn too_few_photos_give_no_wind() {
        let (c, s) = samples(Vector2::new(1.0, 1.0), 9.0, &[0.0, 90.0, 180.0, 270.0]);
        assert!(fit(&c, &s).is_err());
    }
}
