//! Real nadir flights: a folder with `images/` and `frames.csv` (one row per photo: GPS, height
//! above take-off, an optional rangefinder range, gimbal and flight angles, focal length in px;
//! the format of `../shared/data/README.md`). Every consecutive pair goes through the ground
//! tracker's front end and model (the ones `vouch pair` and `vouch run` use), and its
//! displacement is compared with GPS's in local north/east.

use crate::config::Config;
use crate::core::{Attitude, Estimator, FrameInput};
use crate::eval::metrics::{percentile, sorted_finite, Consistency};
use crate::frontend::FrontEnd;
use crate::tracker::ground::pair_step;
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Survey-set problems.
#[derive(Debug, thiserror::Error)]
pub enum SurveyError {
    #[error("survey {path}: {msg}")]
    Bad { path: PathBuf, msg: String },
    #[error("survey: {0}")]
    Setup(String),
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

pub(crate) fn bad(path: &Path, msg: impl Into<String>) -> SurveyError {
    SurveyError::Bad {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

/// WGS84 equatorial radius, m: local north/east from latitude/longitude differences (a
/// survey's few km make the flat-Earth error a few mm per km).
pub const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// The columns `frames.csv` may have (the fields of [`SurveyFrame`]); any other name in its
/// header is refused (a misspelt optional column would otherwise read as not recorded).
pub const FRAMES_COLUMNS: [&str; 15] = [
    "file",
    "lat_deg",
    "lon_deg",
    "rel_alt_m",
    "gimbal_pitch_deg",
    "gimbal_yaw_deg",
    "flight_yaw_deg",
    "flight_roll_deg",
    "flight_pitch_deg",
    "focal_px",
    "width_px",
    "height_px",
    "range_m",
    "ground_speed_mps",
    "air_speed_mps",
];

/// One row of `frames.csv`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurveyFrame {
    pub file: String,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Height above the take-off point, m.
    pub rel_alt_m: f64,
    pub gimbal_pitch_deg: Option<f64>,
    pub gimbal_yaw_deg: Option<f64>,
    pub flight_yaw_deg: Option<f64>,
    pub flight_roll_deg: Option<f64>,
    pub flight_pitch_deg: Option<f64>,
    pub focal_px: f64,
    pub width_px: u32,
    pub height_px: u32,
    /// A rangefinder's distance to the surface below, m: the height when present.
    #[serde(default)]
    pub range_m: Option<f64>,
    /// The crab angle added to the logged heading of a body-fixed camera, degrees: 0 unless the
    /// log's heading is the course over the ground and its speeds give the wind
    /// ([`super::wind::apply_crab`]). Not a column.
    #[serde(skip)]
    pub crab_deg: f64,
    /// The crab's variance, rad², added to the heading's stated variance at this photo.
    #[serde(skip)]
    pub crab_var_rad2: f64,
    /// The photo's own ground speed and airspeed, m/s (optional columns, or EXIF GPSSpeed of a
    /// folder of photos): the wind's speeds where there is no `frames_extra.csv`
    /// ([`super::wind::apply_crab`]).
    #[serde(default)]
    pub ground_speed_mps: Option<f64>,
    #[serde(default)]
    pub air_speed_mps: Option<f64>,
}

impl SurveyFrame {
    /// The height above the surface: the rangefinder's when given, else above take-off.
    pub fn height_m(&self) -> f64 {
        self.range_m.filter(|r| *r > 0.0).unwrap_or(self.rel_alt_m)
    }

    /// (north, east) of this frame from (`lat0`, `lon0`), m.
    pub fn local_ne_m(&self, lat0_deg: f64, lon0_deg: f64) -> Vector2<f64> {
        let n = (self.lat_deg - lat0_deg).to_radians() * EARTH_RADIUS_M;
        let e =
            (self.lon_deg - lon0_deg).to_radians() * EARTH_RADIUS_M * lat0_deg.to_radians().cos();
        Vector2::new(n, e)
    }

    /// The camera's attitude for the ground models (camera mounted looking down).
    pub fn attitude(&self, mount: CameraMount) -> Attitude {
        match mount {
            CameraMount::Body | CameraMount::Auto => Attitude::from_deg(
                self.flight_roll_deg.unwrap_or(0.0),
                self.flight_pitch_deg.unwrap_or(0.0),
                self.flight_yaw_deg.or(self.gimbal_yaw_deg).unwrap_or(0.0) + self.crab_deg,
            ),
            // a stabilised gimbal: level but for its pitch (−90 = straight down; −80 looks 10°
            // forward, as the downward camera of a body pitched 10° nose up would: the optical
            // axis, body +z, is (sin θ, 0, cos θ) in NED at yaw 0)
            CameraMount::Gimbal => Attitude::from_deg(
                0.0,
                self.gimbal_pitch_deg.unwrap_or(-90.0) + 90.0,
                self.gimbal_yaw_deg.or(self.flight_yaw_deg).unwrap_or(0.0),
            ),
        }
    }

    pub(crate) fn check(&self, path: &Path, row: usize) -> Result<(), SurveyError> {
        let finite = [self.lat_deg, self.lon_deg, self.rel_alt_m, self.focal_px]
            .iter()
            .all(|v| v.is_finite());
        let angles = [
            self.gimbal_pitch_deg,
            self.gimbal_yaw_deg,
            self.flight_yaw_deg,
            self.flight_roll_deg,
            self.flight_pitch_deg,
        ]
        .iter()
        .flatten()
        .all(|v| v.is_finite() && v.abs() <= 360.0);
        let what = if !finite || !angles {
            Some("a number that is not finite, or an angle beyond ±360°")
        } else if self.lat_deg.abs() > 90.0 || self.lon_deg.abs() > 180.0 {
            Some("a latitude beyond ±90° or a longitude beyond ±180°")
        } else if !(self.height_m() > 0.0 && self.height_m() <= crate::core::model::MAX_DEPTH_M) {
            Some("a height that is not positive or beyond the models' limit")
        } else if !crate::config::FOCAL_PX_RANGE.contains(&self.focal_px)
            || self.width_px == 0
            || self.height_px == 0
        {
            Some("a focal length outside 1…1e6 px or a zero image size")
        } else if self.range_m.is_some_and(|r| !r.is_finite() || r < 0.0) {
            Some("a range that is negative or not finite")
        } else if [self.ground_speed_mps, self.air_speed_mps]
            .iter()
            .flatten()
            .any(|v| !(0.0..=super::wind::MAX_SPEED_MPS).contains(v))
        {
            Some("a ground speed or airspeed outside 0…100 m/s")
        } else {
            None
        };
        match what {
            Some(w) => Err(bad(path, format!("row {row} ({}): {w}", self.file))),
            None => Ok(()),
        }
    }
}

/// How the camera's attitude follows from a row's angles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum CameraMount {
    /// Body-fixed when the gimbal's yaw is the flight's in every row (no gimbal: the source
    /// copied one into the other), else a gimbal.
    Auto,
    /// Fixed to the airframe: the flight's roll, pitch and yaw.
    Body,
    /// A stabilised gimbal: level, its own pitch and yaw.
    Gimbal,
}

impl CameraMount {
    /// `Auto` decided for `frames`.
    pub fn resolve(self, frames: &[SurveyFrame]) -> Self {
        if self != CameraMount::Auto {
            return self;
        }
        let fixed = frames
            .iter()
            .all(|f| match (f.gimbal_yaw_deg, f.flight_yaw_deg) {
                (Some(g), Some(y)) => (g - y).abs() < 1e-6,
                _ => true,
            });
        if fixed {
            CameraMount::Body
        } else {
            CameraMount::Gimbal
        }
    }
}

/// Reads `dir/frames.csv` (and checks that each image exists).
///
/// # Errors
/// A missing or malformed file, a header with a column that is not one of [`FRAMES_COLUMNS`]
/// (or one twice), a row with impossible values or without a heading (neither
/// `gimbal_yaw_deg` nor `flight_yaw_deg`), a missing image, fewer than two rows.
pub fn read_frames(dir: &Path) -> Result<Vec<SurveyFrame>, SurveyError> {
    let path = dir.join("frames.csv");
    let text = std::fs::read_to_string(&path).map_err(|e| bad(&path, e.to_string()))?;
    let mut rd = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header = rd
        .headers()
        .map_err(|e| bad(&path, format!("header: {e}")))?
        .clone();
    for (i, h) in header.iter().enumerate() {
        let what = if !FRAMES_COLUMNS.contains(&h) {
            "is not a column vouch reads"
        } else if header.iter().take(i).any(|g| g == h) {
            "appears twice"
        } else {
            continue;
        };
        return Err(bad(
            &path,
            format!(
                "header column {} ({h:?}) {what}; the columns are {} (range_m, the speeds and the angles may be left out or empty, but each row needs gimbal_yaw_deg or flight_yaw_deg)",
                i + 1,
                FRAMES_COLUMNS.join(", ")
            ),
        ));
    }
    let mut out = Vec::new();
    for (i, r) in rd.deserialize::<SurveyFrame>().enumerate() {
        let f = r.map_err(|e| bad(&path, e.to_string()))?;
        f.check(&path, i + 2)?;
        if f.gimbal_yaw_deg.is_none() && f.flight_yaw_deg.is_none() {
            return Err(bad(
                &path,
                format!(
                    "row {} ({}): no heading (gimbal_yaw_deg and flight_yaw_deg are both empty or absent): the direction of a step is unknown",
                    i + 2,
                    f.file
                ),
            ));
        }
        if !dir.join("images").join(&f.file).is_file() {
            return Err(bad(
                &path,
                format!("row {}: images/{} does not exist", i + 2, f.file),
            ));
        }
        out.push(f);
    }
    if out.len() < 2 {
        return Err(bad(&path, format!("{} rows: a pair needs two", out.len())));
    }
    Ok(out)
}

/// A real flight: where its images are, and one row per image.
#[derive(Clone, Debug)]
pub struct SurveySet {
    pub images: PathBuf,
    pub frames: Vec<SurveyFrame>,
    /// "frames.csv" or "photo metadata (EXIF/XMP)".
    pub source: &'static str,
}

/// `dir` as a real flight: `dir/frames.csv` with `dir/images/` when there is one, else the
/// JPEG or TIFF photos in `dir` (or in `dir/images/`) read through their EXIF/XMP
/// ([`super::photos::read_photo_folder`]; `ground_alt_m` where they carry no relative
/// altitude).
///
/// # Errors
/// As [`read_frames`] or [`super::photos::read_photo_folder`].
pub fn read_dataset(dir: &Path, ground_alt_m: Option<f64>) -> Result<SurveySet, SurveyError> {
    if dir.join("frames.csv").is_file() {
        return Ok(SurveySet {
            images: dir.join("images"),
            frames: read_frames(dir)?,
            source: "frames.csv",
        });
    }
    let sub = dir.join("images");
    let images = if sub.is_dir() && !super::photos::list_photos(&sub)?.is_empty() {
        sub
    } else {
        dir.to_path_buf()
    };
    let frames = super::photos::read_photo_folder(&images, ground_alt_m)?;
    for (i, f) in frames.iter().enumerate() {
        f.check(&images.join(&f.file), i + 1)?;
    }
    Ok(SurveySet {
        images,
        frames,
        source: "photo metadata (EXIF/XMP)",
    })
}

/// One consecutive pair.
#[derive(Clone, Debug, Serialize)]
pub struct PairRecord {
    pub a: String,
    pub b: String,
    /// GPS displacement, m.
    pub gps_dn_m: f64,
    pub gps_de_m: f64,
    /// The image shift GPS predicts, as a fraction of the frame (1 = no overlap left).
    pub predicted_shift: f64,
    /// The frames overlap by GPS: the predicted shift is at most [`OVERLAP_SHIFT`] (the logged
    /// heading is not used for this: on a body-fixed camera it can be off by tens of degrees).
    pub overlaps: bool,
    pub dn_m: Option<f64>,
    pub de_m: Option<f64>,
    pub var_n_m2: Option<f64>,
    pub var_e_m2: Option<f64>,
    pub cov_ne_m2: Option<f64>,
    /// `None` when estimated, else the reason.
    pub failure: Option<String>,
    /// How the correspondences were found: klt, klt_coarse (KLT from a coarse match after the
    /// attitude prior failed), coarse (the coarse match's own), descriptor, descriptor_klt (the
    /// descriptor match failed and KLT from the prior tracked its keypoints).
    pub path: &'static str,
    /// The earlier photo's grey levels were matched to the later one's before KLT (an
    /// exposure change between them, `frontend.klt_gain`).
    pub grey_matched: bool,
    pub inliers: usize,
    pub matches: usize,
    pub ms: f64,
}

impl PairRecord {
    fn error(&self) -> Option<Vector2<f64>> {
        Some(Vector2::new(
            self.dn_m? - self.gps_dn_m,
            self.de_m? - self.gps_de_m,
        ))
    }
    fn gps_length_m(&self) -> f64 {
        self.gps_dn_m.hypot(self.gps_de_m)
    }
}

/// A pair whose GPS-predicted image shift is at most this fraction of the frame (per axis, the
/// larger) counts as overlapping.
pub const OVERLAP_SHIFT: f64 = 0.8;

/// Every consecutive pair of `frames` through the ground tracker configured by `cfg`; calls
/// `progress(done, total)` after each pair.
///
/// # Errors
/// An image that cannot be read, frames of another size than the first's, an invalid
/// configuration, OpenCV failures.
pub fn run_pairs(
    images: &Path,
    frames: &[SurveyFrame],
    cfg: &Config,
    mount: CameraMount,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<PairRecord>, SurveyError> {
    let first = &frames[0];
    if let Some(f) = frames.iter().find(|f| {
        (f.focal_px - first.focal_px).abs() > 1e-6 * first.focal_px
            || f.width_px != first.width_px
            || f.height_px != first.height_px
    }) {
        return Err(SurveyError::Setup(format!(
            "{} has focal {} px at {}×{}, {} has {} px at {}×{}: one camera setting per set",
            first.file,
            first.focal_px,
            first.width_px,
            first.height_px,
            f.file,
            f.focal_px,
            f.width_px,
            f.height_px
        )));
    }
    let mut cfg = cfg.clone();
    cfg.camera.focal_px = Some(first.focal_px);
    cfg.camera.focal_mm = None;
    cfg.camera.pixel_um = None;
    let est_cfg = cfg
        .estimator(first.width_px, first.height_px)
        .map_err(|e| SurveyError::Setup(e.to_string()))?;
    // every consecutive pair is scored against its own GPS step: no keyframe held over a gap
    let mut fe_cfg = cfg.frontend.clone();
    fe_cfg.gap_frames = 0;
    let mut fe = FrontEnd::new(fe_cfg, cfg.undistort(&est_cfg.intrinsics))
        .map_err(|e| SurveyError::Setup(e.to_string()))?;
    let est = Estimator::new(est_cfg);
    let mount = mount.resolve(frames);
    let (lat0, lon0) = (first.lat_deg, first.lon_deg);
    let input = |f: &SurveyFrame| FrameInput {
        attitude: f.attitude(mount),
        depth_m: f.height_m(),
        // the heading's crab, where it was added, is a per-photo u of its own
        held_var: [f.crab_var_rad2, 0.0, 0.0, 0.0],
    };
    // a wide (16-bit radiometric) photo's gain is held along the flight, as KLT needs
    let gain = std::cell::RefCell::new(vouch_hal::image::WideGain::default());
    let read = |f: &SurveyFrame| {
        let p = images.join(&f.file);
        let img = vouch_hal::image::read_with(
            &p,
            opencv::imgcodecs::IMREAD_COLOR,
            &mut gain.borrow_mut(),
        )
        .map_err(|e| bad(&p, e.to_string()))?;
        use opencv::prelude::MatTraitConst;
        if img.cols() as u32 != f.width_px || img.rows() as u32 != f.height_px {
            return Err(bad(
                &p,
                format!(
                    "{}×{} px, its metadata says {}×{}",
                    img.cols(),
                    img.rows(),
                    f.width_px,
                    f.height_px
                ),
            ));
        }
        Ok(img)
    };
    fe.push_frame(&read(first)?)
        .map_err(|e| SurveyError::Setup(e.to_string()))?;
    let mut out = Vec::with_capacity(frames.len() - 1);
    let total = frames.len() - 1;
    for (i, w) in frames.windows(2).enumerate() {
        let (fa, fb) = (&w[0], &w[1]);
        let (ia, ib) = (input(fa), input(fb));
        let gps = fb.local_ne_m(lat0, lon0) - fa.local_ne_m(lat0, lon0);
        // the shift GPS predicts in the earlier image (image up = the logged heading, without
        // a crab: which pairs overlap does not depend on the wind's fit)
        let (s, c) = (ia.attitude.yaw_rad - fa.crab_deg.to_radians()).sin_cos();
        let along = c * gps.x + s * gps.y;
        let across = -s * gps.x + c * gps.y;
        let px_per_m = first.focal_px / fa.height_m();
        let shift = (across.abs() * px_per_m / f64::from(first.width_px))
            .max(along.abs() * px_per_m / f64::from(first.height_px));
        let img = read(fb)?;
        let t0 = Instant::now();
        let matched_before = fe.gain_matches();
        let result = pair_step(&mut fe, &est, &img, &ia, &ib)
            .map_err(|e| SurveyError::Setup(e.to_string()))?
            .map(|s| (s.displacement_ne_m, s.terms.displacement_cov()));
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let obs = fe.observation();
        let (d, cov, failure) = match result {
            Ok((d, cov)) => (Some(d), Some(cov), None),
            Err(r) => (None, None, Some(r.as_str().to_string())),
        };
        out.push(PairRecord {
            a: fa.file.clone(),
            b: fb.file.clone(),
            gps_dn_m: gps.x,
            gps_de_m: gps.y,
            predicted_shift: shift,
            overlaps: shift <= OVERLAP_SHIFT,
            dn_m: d.map(|d| d.x),
            de_m: d.map(|d| d.y),
            var_n_m2: cov.map(|c| c.var_n_m2()),
            var_e_m2: cov.map(|c| c.var_e_m2()),
            cov_ne_m2: cov.map(|c| c.cov_ne_m2()),
            failure,
            path: fe.last_path().as_str(),
            grey_matched: fe.gain_matches() > matched_before,
            inliers: obs.inliers(),
            matches: obs.matches,
            ms,
        });
        progress(i + 1, total);
    }
    let g = gain.borrow();
    if g.wide_frames() > 0 {
        eprintln!(
            "{} of {} images wider than 8 bits (16-bit or float samples): mapped to 8 bits by a gain held along the flight, {} window(s) fitted",
            g.wide_frames(),
            frames.len(),
            g.fits()
        );
    }
    Ok(out)
}

/// The figures of merit of a survey run.
#[derive(Clone, Debug, Serialize)]
pub struct SurveySummary {
    pub pairs: usize,
    /// Pairs that overlap by GPS (the ones VO can be asked to estimate).
    pub pairs_overlapping: usize,
    pub estimated: usize,
    pub estimated_overlapping: usize,
    /// Estimated / overlapping.
    pub estimated_fraction_of_overlapping: f64,
    /// Failures by reason (all pairs).
    pub failures: BTreeMap<String, usize>,
    /// Estimated pairs by the path that found their correspondences.
    pub paths: BTreeMap<String, usize>,
    /// Estimated pairs whose earlier photo's grey levels were matched to the later one's
    /// before KLT.
    pub grey_matched: usize,
    /// |VO − GPS| / |GPS| over the estimated overlapping pairs, %.
    pub median_rel_error_pct: Option<f64>,
    pub p90_rel_error_pct: Option<f64>,
    /// Median |VO| / |GPS|: the scale of the height and focal length against GPS.
    pub median_length_ratio: Option<f64>,
    /// Median ||VO| − |GPS|| / |GPS|, %: the error of the step's length alone (no heading in it).
    pub median_length_error_pct: Option<f64>,
    /// Median |angle between VO's and GPS's step|, degrees: the heading's share of the error.
    pub median_direction_error_deg: Option<f64>,
    /// Per-axis coverage of VO − GPS by the stated covariance plus GPS's own, k = 1, 2, 3.
    pub coverage_k1: Option<f64>,
    pub coverage_k2: Option<f64>,
    pub coverage_k3: Option<f64>,
    pub nees_mean: Option<f64>,
    /// GPS's σ per axis added to the stated covariance, m.
    pub truth_sigma_m: f64,
    pub ms_per_pair_median: Option<f64>,
}

/// Summarises `pairs`, adding `truth_sigma_m`² per axis to each stated covariance.
pub fn summarize(pairs: &[PairRecord], truth_sigma_m: f64) -> SurveySummary {
    let mut failures = BTreeMap::new();
    for p in pairs {
        if let Some(f) = &p.failure {
            *failures.entry(f.clone()).or_insert(0) += 1;
        }
    }
    let mut paths = BTreeMap::new();
    for p in pairs.iter().filter(|p| p.failure.is_none()) {
        *paths.entry(p.path.to_string()).or_insert(0) += 1;
    }
    let overlapping: Vec<&PairRecord> = pairs.iter().filter(|p| p.overlaps).collect();
    let good: Vec<&PairRecord> = overlapping
        .iter()
        .copied()
        .filter(|p| p.failure.is_none() && p.gps_length_m() > 0.0)
        .collect();
    let rel = sorted_finite(
        good.iter()
            .filter_map(|p| Some(p.error()?.norm() / p.gps_length_m() * 100.0)),
    );
    let ratio = sorted_finite(
        good.iter()
            .filter_map(|p| Some(p.dn_m?.hypot(p.de_m?) / p.gps_length_m())),
    );
    let len_err = sorted_finite(good.iter().filter_map(|p| {
        let g = p.gps_length_m();
        Some((p.dn_m?.hypot(p.de_m?) - g).abs() / g * 100.0)
    }));
    let dir_err = sorted_finite(good.iter().filter_map(|p| {
        let (v, g) = (
            Vector2::new(p.dn_m?, p.de_m?),
            Vector2::new(p.gps_dn_m, p.gps_de_m),
        );
        let a = (g.x * v.y - g.y * v.x).atan2(g.dot(&v));
        Some(a.to_degrees().abs())
    }));
    let mut cons = Consistency::default();
    let tv = truth_sigma_m * truth_sigma_m;
    for p in &good {
        if let (Some(err), Some(vn), Some(ve), Some(c)) =
            (p.error(), p.var_n_m2, p.var_e_m2, p.cov_ne_m2)
        {
            cons.add_matrix(&err, &Matrix2::new(vn + tv, c, c, ve + tv));
        }
    }
    let ms = sorted_finite(pairs.iter().map(|p| p.ms));
    let some = |v: &[f64], q: f64| (!v.is_empty()).then(|| percentile(v, q));
    let has = cons.nees_count() > 0;
    SurveySummary {
        pairs: pairs.len(),
        pairs_overlapping: overlapping.len(),
        estimated: pairs.iter().filter(|p| p.failure.is_none()).count(),
        estimated_overlapping: good.len(),
        estimated_fraction_of_overlapping: if overlapping.is_empty() {
            0.0
        } else {
            good.len() as f64 / overlapping.len() as f64
        },
        failures,
        paths,
        grey_matched: pairs
            .iter()
            .filter(|p| p.grey_matched && p.failure.is_none())
            .count(),
        median_rel_error_pct: some(&rel, 0.5),
        p90_rel_error_pct: some(&rel, 0.9),
        median_length_ratio: some(&ratio, 0.5),
        median_length_error_pct: some(&len_err, 0.5),
        median_direction_error_deg: some(&dir_err, 0.5),
        coverage_k1: has.then(|| cons.coverage(1)),
        coverage_k2: has.then(|| cons.coverage(2)),
        coverage_k3: has.then(|| cons.coverage(3)),
        nees_mean: has.then(|| cons.nees_mean()),
        truth_sigma_m,
        ms_per_pair_median: some(&ms, 0.5),
    }
}

/// The default σ of GPS's displacement between consecutive photos per axis, m: the middle of
/// the 0.3–1 m consumer GNSS gives between photos a few seconds apart (`../shared/data/README.md`);
/// an RTK set wants `--truth-sigma-m 0.02`.
pub const DEFAULT_TRUTH_SIGMA_M: f64 = 0.5;

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(lat: f64, lon: f64) -> SurveyFrame {
        SurveyFrame {
            file: "a.jpg".into(),
            lat_deg: lat,
            lon_deg: lon,
            rel_alt_m: 70.0,
            gimbal_pitch_deg: Some(-90.0),
            gimbal_yaw_deg: Some(30.0),
            flight_yaw_deg: Some(30.0),
            flight_roll_deg: Some(-2.0),
            flight_pitch_deg: Some(1.0),
            focal_px: 1387.6,
            width_px: 2000,
            height_px: 1500,
            range_m: None,
            crab_deg: 0.0,
            crab_var_rad2: 0.0,
            ground_speed_mps: None,
            air_speed_mps: None,
        }
    }

    #[test]
    fn local_north_east_and_heights() {
        let a = frame(41.0, -83.0);
        let b = frame(41.0 + 1e-4, -83.0 + 1e-4);
        let d = b.local_ne_m(a.lat_deg, a.lon_deg);
        assert!((d.x - 11.132).abs() < 1e-3, "{d}");
        assert!(
            (d.y - 11.132 * 41f64.to_radians().cos()).abs() < 1e-3,
            "{d}"
        );
        let mut r = frame(41.0, -83.0);
        assert_eq!(r.height_m(), 70.0);
        r.range_m = Some(65.5);
        assert_eq!(r.height_m(), 65.5, "the rangefinder wins");
    }

    #[test]
    fn mounts_and_their_attitudes() {
        let body = vec![frame(41.0, -83.0), frame(41.0, -83.0)];
        assert_eq!(CameraMount::Auto.resolve(&body), CameraMount::Body);
        let mut g = body.clone();
        g[1].gimbal_yaw_deg = Some(31.0);
        assert_eq!(CameraMount::Auto.resolve(&g), CameraMount::Gimbal);
        let a = body[0].attitude(CameraMount::Body);
        assert!((a.roll_rad.to_degrees() + 2.0).abs() < 1e-9);
        let mut f = body[0].clone();
        f.gimbal_pitch_deg = Some(-80.0);
        let a = f.attitude(CameraMount::Gimbal);
        assert_eq!(a.roll_rad, 0.0);
        assert!((a.pitch_rad.to_degrees() - 10.0).abs() < 1e-9);
    }

    #[test]
    fn an_oblique_gimbal_looks_the_way_its_pitch_says() {
        use crate::core::Mount;
        use nalgebra::Vector3;
        // the optical axis (camera +z) in NED for a gimbal pitch, at the frame's yaw
        let axis = |pitch: f64, yaw: f64| {
            let mut f = frame(41.0, -83.0);
            f.gimbal_pitch_deg = Some(pitch);
            f.gimbal_yaw_deg = Some(yaw);
            Mount::downward().r_cam_to_ned(&f.attitude(CameraMount::Gimbal)) * Vector3::z()
        };
        let (s, c) = 10f64.to_radians().sin_cos();
        // −80: 10° from nadir towards the front (north at yaw 0, east at yaw 90)
        let a = axis(-80.0, 0.0);
        assert!(a.x > 0.0, "{a}");
        assert!((a - Vector3::new(s, 0.0, c)).norm() < 1e-12, "{a}");
        let a = axis(-80.0, 90.0);
        assert!((a - Vector3::new(0.0, s, c)).norm() < 1e-12, "{a}");
        // −90 straight down, −100 (past nadir) 10° towards the back
        assert!((axis(-90.0, 0.0) - Vector3::z()).norm() < 1e-12);
        assert!((axis(-100.0, 0.0) - Vector3::new(-s, 0.0, c)).norm() < 1e-12);
    }

    #[test]
    fn the_accepted_columns_are_the_fields_of_a_row() {
        let csv = format!(
            "{}\na.jpg,41,-83,70,-90,30,30,-2,1,1387.6,2000,1500,65.5,8.5,9.1\n",
            FRAMES_COLUMNS.join(",")
        );
        let rows: Result<Vec<SurveyFrame>, _> = csv::Reader::from_reader(csv.as_bytes())
            .deserialize()
            .collect();
        let mut want = frame(41.0, -83.0);
        want.range_m = Some(65.5);
        want.ground_speed_mps = Some(8.5);
        want.air_speed_mps = Some(9.1);
        assert_eq!(rows.ok(), Some(vec![want]));
    }

    #[test]
    fn impossible_rows_are_refused() {
        let p = Path::new("frames.csv");
        let mut f = frame(41.0, -83.0);
        assert!(f.check(p, 2).is_ok());
        f.rel_alt_m = -3.0;
        assert!(f.check(p, 2).is_err());
        let mut f = frame(41.0, -83.0);
        f.lat_deg = f64::NAN;
        assert!(f.check(p, 2).is_err());
        let mut f = frame(95.0, -83.0);
        f.lon_deg = 0.0;
        assert!(f.check(p, 2).is_err());
        for v in [-1.0, f64::NAN, 200.0] {
            let mut f = frame(41.0, -83.0);
            f.ground_speed_mps = Some(v);
            assert!(f.check(p, 2).is_err(), "ground speed {v}");
            let mut f = frame(41.0, -83.0);
            f.air_speed_mps = Some(v);
            assert!(f.check(p, 2).is_err(), "airspeed {v}");
        }
    }

    #[test]
    fn summary_counts_overlap_failures_and_consistency() {
        let rec = |dn: Option<f64>, overlaps: bool, failure: Option<&str>| PairRecord {
            a: "a".into(),
            b: "b".into(),
            gps_dn_m: 10.0,
            gps_de_m: 0.0,
            predicted_shift: 0.3,
            overlaps,
            dn_m: dn,
            de_m: dn.map(|_| 0.0),
            var_n_m2: dn.map(|_| 0.01),
            var_e_m2: dn.map(|_| 0.01),
            cov_ne_m2: dn.map(|_| 0.0),
            failure: failure.map(String::from),
            path: "klt",
            grey_matched: false,
            inliers: 50,
            matches: 80,
            ms: 10.0,
        };
        let pairs = vec![
            rec(Some(10.5), true, None),
            rec(Some(11.0), true, None),
            rec(None, true, Some("too_few_matches")),
            rec(None, false, Some("too_few_matches")),
        ];
        let s = summarize(&pairs, 0.5);
        assert_eq!(
            (s.pairs, s.pairs_overlapping, s.estimated_overlapping),
            (4, 3, 2)
        );
        assert_eq!(s.failures.get("too_few_matches"), Some(&2));
        assert!((s.estimated_fraction_of_overlapping - 2.0 / 3.0).abs() < 1e-12);
        // errors 0.5 and 1.0 m north, σ² 0.01 + 0.25 per axis
        let nees = ((0.25 / 0.26) + (1.0 / 0.26)) / 2.0;
        assert!((s.nees_mean.unwrap_or(0.0) - nees).abs() < 1e-9);
        assert!(s
            .median_rel_error_pct
            .is_some_and(|m| (5.0..=10.0).contains(&m)));
        // both steps point north: no direction error; lengths 5 % and 10 % long
        assert!(s.median_direction_error_deg.is_some_and(|d| d.abs() < 1e-9));
        assert!(s
            .median_length_error_pct
            .is_some_and(|m| (5.0..=10.0).contains(&m)));
    }
}
