//! Dataset readers: the SUBVO layout (an image folder, a ground-truth CSV, an OpenCV
//! FileStorage calibration) and the calibration check every dataset's camera goes through.

use std::path::{Path, PathBuf};

/// Dataset problems.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("dataset {path}: {msg}")]
    Bad { path: PathBuf, msg: String },
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}

fn bad(path: &Path, msg: impl Into<String>) -> DatasetError {
    DatasetError::Bad {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

/// Camera calibration as read.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    /// Row-major camera matrix.
    pub k: [[f64; 3]; 3],
    pub dist: Vec<f64>,
}

impl Calibration {
    /// Reads `camera_matrix` and `dist_coeff` (or `distortion_coefficients`, the spelling of
    /// OpenCV's calibration sample) from an OpenCV FileStorage YAML file. No model or
    /// plausibility check: [`Calibration::validate`] (or [`crate::calib::read`] for a camera's
    /// calibration file of any format, checked).
    ///
    /// # Errors
    /// Missing file or nodes, wrong shapes.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        let text = crate::calib::read_text(path).map_err(|e| match e {
            crate::calib::CalibError::File { msg, .. } => bad(path, msg),
            other => bad(path, other.to_string()),
        })?;
        let doc = crate::calib::yaml_doc(&text).map_err(|m| {
            if m.starts_with("not a YAML") {
                bad(path, format!("not an OpenCV FileStorage YAML file: {m}"))
            } else {
                bad(path, m)
            }
        })?;
        let k9 = yaml_matrix(path, &doc, "camera_matrix", 9)?;
        if k9.len() != 9 {
            return Err(bad(
                path,
                format!("camera_matrix has {} elements, expected 3×3", k9.len()),
            ));
        }
        let mut k = [[0.0; 3]; 3];
        for (r, row) in k.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = k9[3 * r + c];
            }
        }
        let name =
            if doc["dist_coeff"].is_badvalue() && !doc["distortion_coefficients"].is_badvalue() {
                "distortion_coefficients"
            } else {
                "dist_coeff"
            };
        let dist = yaml_matrix(path, &doc, name, 14)?;
        if !dist.is_empty() && !crate::calib::OPENCV_DIST_COUNTS.contains(&dist.len()) {
            return Err(bad(
                path,
                format!(
                    "{name} has {} coefficients; OpenCV's model takes {:?}",
                    dist.len(),
                    crate::calib::OPENCV_DIST_COUNTS
                ),
            ));
        }
        Ok(Self { k, dist })
    }

    /// Plausibility checks for an image of `w × h` ([`crate::calib::plausibility`]): field of
    /// view, aspect of the focal lengths, principal point inside (and near the middle of) the
    /// image, distortion magnitude. Returns the warnings (with the numbers); empty when the
    /// calibration looks usable.
    pub fn validate(&self, w: u32, h: u32) -> Vec<String> {
        crate::calib::plausibility(&self.k, &self.dist, w, h)
    }
}

/// The largest calibration file read, bytes.
pub use crate::calib::MAX_CALIBRATION_BYTES;

/// The elements of the `opencv-matrix` `name` (row-major) of an OpenCV FileStorage YAML
/// document ([`crate::calib::yaml_doc`]: a Rust YAML parser, as OpenCV 4.6's own hangs on some
/// malformed files: found by `tests/fuzz.rs`), its declared size checked against `max_elems`
/// before anything is taken from it.
fn yaml_matrix(
    path: &Path,
    doc: &yaml_rust2::Yaml,
    name: &str,
    max_elems: usize,
) -> Result<Vec<f64>, DatasetError> {
    crate::calib::matrix_node(&doc[name], name, max_elems)
        .map(|(_, _, v)| v)
        .map_err(|m| bad(path, m))
}

/// Nominal pinhole camera matrix from a horizontal field of view, principal point at the centre.
pub fn nominal_k(w: u32, h: u32, hfov_deg: f64) -> [[f64; 3]; 3] {
    let f = f64::from(w) / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
    [
        [f, 0.0, f64::from(w) / 2.0],
        [0.0, f, f64::from(h) / 2.0],
        [0.0, 0.0, 1.0],
    ]
}

/// A ground-truth coordinate beyond this is not a position, m.
pub const MAX_GT_M: f64 = 1.0e6;

/// Ground-truth CSV layout.
#[derive(Clone, Debug, PartialEq)]
pub struct GtFormat {
    /// Column of the lateral coordinate and of the forward coordinate (0-based).
    pub x_col: usize,
    pub z_col: usize,
    /// Metres per unit of the file (SUBVO: cm → 0.01), unless the header names its unit
    /// (`X Position (cm)`: cm, mm or m).
    pub m_per_unit: f64,
    pub header_lines: usize,
}

impl Default for GtFormat {
    fn default() -> Self {
        Self {
            x_col: 0,
            z_col: 1,
            m_per_unit: 0.01,
            header_lines: 1,
        }
    }
}

/// The ground-truth rows of a CSV `text` (`path` names it in errors): (x, z) per row in metres,
/// finite and within ±[`MAX_GT_M`].
///
/// # Errors
/// A row whose columns are missing, not numbers, not finite or absurd.
pub fn parse_gt(text: &str, fmt: &GtFormat, path: &Path) -> Result<Vec<[f64; 2]>, DatasetError> {
    let gt_path = path;
    let m_per_unit = header_unit(text, fmt, path)?.unwrap_or(fmt.m_per_unit);
    let mut gt_m = Vec::new();
    for (ln, line) in text.lines().enumerate().skip(fmt.header_lines) {
        if line.trim().is_empty() {
            continue;
        }
        let cols: Vec<&str> = line.split(',').collect();
        let get = |c: usize| -> Result<f64, DatasetError> {
            cols.get(c)
                .and_then(|v| v.trim().parse::<f64>().ok())
                .ok_or_else(|| {
                    bad(
                        gt_path,
                        format!("line {}: column {c} is not a number: {line:?}", ln + 1),
                    )
                })
        };
        let g = [get(fmt.x_col)? * m_per_unit, get(fmt.z_col)? * m_per_unit];
        if !g.iter().all(|v| v.is_finite() && v.abs() <= MAX_GT_M) {
            return Err(bad(
                gt_path,
                format!(
                    "line {}: position {g:?} m is not finite or beyond ±{MAX_GT_M} m",
                    ln + 1
                ),
            ));
        }
        gt_m.push(g);
    }
    Ok(gt_m)
}

/// The unit the header lines of a ground-truth CSV name for its columns, m per unit (`None`
/// when they name none).
///
/// # Errors
/// A unit in parentheses that is not cm, mm or m, or columns in different units.
fn header_unit(text: &str, fmt: &GtFormat, path: &Path) -> Result<Option<f64>, DatasetError> {
    let mut unit: Option<(&str, f64)> = None;
    for line in text.lines().take(fmt.header_lines) {
        for (i, _) in line.match_indices('(') {
            let Some(len) = line[i + 1..].find(')') else {
                continue;
            };
            let name = line[i + 1..i + 1 + len].trim();
            let m = match name.to_ascii_lowercase().as_str() {
                "cm" => 0.01,
                "mm" => 0.001,
                "m" => 1.0,
                _ => {
                    return Err(bad(
                        path,
                        format!("header {line:?}: unit ({name}) not known (cm, mm or m)"),
                    ))
                }
            };
            match unit {
                Some((u, v)) if v != m => {
                    return Err(bad(
                        path,
                        format!(
                            "header {line:?}: columns in ({u}) and ({name}): one unit expected"
                        ),
                    ))
                }
                _ => unit = Some((name, m)),
            }
        }
    }
    Ok(unit.map(|(_, m)| m))
}

/// A dataset: sorted frames and the ground truth per frame (x lateral, z forward, m).
#[derive(Clone, Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub images: Vec<PathBuf>,
    /// Capture times from the file names (SUBVO's `frame_HH_MM_SS.mmm.jpg`), µs from the first;
    /// `None` when the names carry none.
    pub times_us: Option<Vec<u64>>,
    /// Where the frames' times come from, and why when the names' are not used.
    pub times_note: String,
    pub gt_m: Vec<[f64; 2]>,
    pub calibration: Option<Calibration>,
}

impl Dataset {
    /// Reads `DIR/images/*` (sorted by name), `DIR/gt*.csv` and `DIR/camera_calibration.yaml`.
    ///
    /// # Errors
    /// Missing folder or files, unparsable rows, a frame/ground-truth count mismatch.
    pub fn load(dir: &Path, fmt: &GtFormat) -> Result<Self, DatasetError> {
        let img_dir = dir.join("images");
        let images = list_images(&img_dir)?;
        let mut candidates: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| bad(dir, e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("gt") && n.ends_with(".csv"))
            })
            .collect();
        candidates.sort();
        // which of several the folder listing gives first is the file system's choice: refused
        let gt_path = match candidates.as_slice() {
            [one] => one.clone(),
            [] => return Err(bad(dir, "no gt*.csv ground truth")),
            many => {
                let names: Vec<String> = many
                    .iter()
                    .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .collect();
                return Err(bad(
                    dir,
                    format!(
                        "{} ground truths ({}): keep the one to evaluate against",
                        many.len(),
                        names.join(", ")
                    ),
                ));
            }
        };
        let text = std::fs::read_to_string(&gt_path).map_err(|e| bad(&gt_path, e.to_string()))?;
        let gt_m = parse_gt(&text, fmt, &gt_path)?;
        if gt_m.len() != images.len() {
            return Err(bad(
                &gt_path,
                format!(
                    "{} ground-truth rows for {} images",
                    gt_m.len(),
                    images.len()
                ),
            ));
        }
        let cal = dir.join("camera_calibration.yaml");
        let calibration = if cal.exists() {
            Some(Calibration::load(&cal)?)
        } else {
            None
        };
        let (times_us, times_note) = times_of(&images);
        Ok(Self {
            root: dir.to_path_buf(),
            images,
            times_us,
            times_note,
            gt_m,
            calibration,
        })
    }

    /// A folder of frames without ground truth or calibration (`dir/images`, or `dir` itself
    /// when it has no `images/`), in name order: for what needs only the frames (the focal
    /// length from the sequence); `gt_m` is zero.
    ///
    /// # Errors
    /// A missing folder, fewer than 2 images.
    pub fn frames(dir: &Path) -> Result<Self, DatasetError> {
        let img_dir = if dir.join("images").is_dir() {
            dir.join("images")
        } else {
            dir.to_path_buf()
        };
        let images = list_images(&img_dir)?;
        let (times_us, times_note) = times_of(&images);
        Ok(Self {
            root: dir.to_path_buf(),
            times_us,
            times_note,
            gt_m: vec![[0.0; 2]; images.len()],
            images,
            calibration: None,
        })
    }
}

/// The images of a folder (jpg, jpeg, png, bmp), sorted by name; at least 2.
fn list_images(img_dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let rd = std::fs::read_dir(img_dir).map_err(|e| bad(img_dir, e.to_string()))?;
    let mut images: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                matches!(
                    e.to_ascii_lowercase().as_str(),
                    "jpg" | "jpeg" | "png" | "bmp"
                )
            })
        })
        .collect();
    images.sort();
    if images.len() < 2 {
        return Err(bad(
            img_dir,
            format!("{} images; need at least 2", images.len()),
        ));
    }
    Ok(images)
}

/// Capture times from SUBVO-style names, µs from the first; `None` unless every name has one
/// and they increase.
/// With where they come from: the names, or why not (then the frames are taken 1 s apart).
fn times_of(images: &[PathBuf]) -> (Option<Vec<u64>>, String) {
    let name = |p: &PathBuf| {
        p.file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
    };
    let mut t = Vec::with_capacity(images.len());
    for p in images {
        match p
            .file_stem()
            .and_then(|n| n.to_str())
            .and_then(subvo_time_us)
        {
            Some(v) => t.push(v),
            None => {
                return (
                    None,
                    format!("1 s apart: {} carries no time in its name", name(p)),
                )
            }
        }
    }
    if let Some(i) = t.windows(2).position(|w| w[1] <= w[0]) {
        let at = images.get(i + 1).map(name).unwrap_or_default();
        return (
            None,
            format!("1 s apart: the names' times do not increase at {at}"),
        );
    }
    let t0 = t.first().copied().unwrap_or(0);
    (
        Some(t.iter().map(|v| v - t0).collect()),
        "from the file names".into(),
    )
}

impl Dataset {
    /// SUBVO burns a timestamp into the top-left corner of every frame: no features there
    /// (fractions of the image, [x0, y0, x1, y1]).
    pub const SUBVO_OVERLAY: [f64; 4] = [0.0, 0.0, 0.45, 0.12];

    /// Keeps every `stride`-th frame and its ground truth.
    pub fn stride(&mut self, stride: usize) {
        let s = stride.max(1);
        self.images = self.images.iter().step_by(s).cloned().collect();
        self.gt_m = self.gt_m.iter().step_by(s).copied().collect();
        if let Some(t) = &mut self.times_us {
            *t = t.iter().step_by(s).copied().collect();
        }
    }
}

/// The time of a SUBVO file name `frame_HH_MM_SS.mmm` (without extension), µs.
pub fn subvo_time_us(stem: &str) -> Option<u64> {
    let rest = stem.strip_prefix("frame_")?;
    let mut it = rest.split('_');
    let (h, m, s) = (it.next()?, it.next()?, it.next()?);
    if it.next().is_some() {
        return None;
    }
    let (h, m): (u64, u64) = (h.parse().ok()?, m.parse().ok()?);
    let s: f64 = s.parse().ok()?;
    (m < 60 && (0.0..60.0).contains(&s))
        .then(|| (h * 3600 + m * 60) * 1_000_000 + (s * 1e6).round() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subvo_file_names_carry_the_time() {
        assert_eq!(subvo_time_us("frame_00_03_20.000"), Some(200_000_000));
        assert_eq!(subvo_time_us("frame_01_00_00.500"), Some(3_600_500_000));
        assert_eq!(subvo_time_us("frame_00_61_00.000"), None);
        assert_eq!(subvo_time_us("IMG_0446"), None);
    }

    #[test]
    fn the_ground_truths_header_names_its_unit() {
        let f = GtFormat::default();
        let at = Path::new("gt1.csv");
        let row = |h: &str| parse_gt(&format!("{h}\n100.0,-250.0\n"), &f, at);
        let m = |h: &str| row(h).expect("read")[0];
        assert_eq!(m("X Position (cm),Z Position (cm)"), [1.0, -2.5]);
        assert_eq!(m("X Position (m),Z Position (m)"), [100.0, -250.0]);
        assert_eq!(m("x (mm),z (mm)"), [0.1, -0.25]);
        // no unit named: the format's (SUBVO's cm)
        assert_eq!(m("x,z"), [1.0, -2.5]);
        let e = row("x (ft),z (ft)").expect_err("unknown unit").to_string();
        assert!(e.contains("(ft)"), "{e}");
        let e = row("x (m),z (cm)").expect_err("mixed").to_string();
        assert!(e.contains("one unit"), "{e}");
    }

    #[test]
    fn frame_times_say_where_they_come_from() {
        let names = |n: &[&str]| n.iter().map(PathBuf::from).collect::<Vec<_>>();
        let (t, why) = times_of(&names(&[
            "frame_00_00_21.000.jpg",
            "frame_00_00_21.250.jpg",
        ]));
        assert_eq!(t, Some(vec![0, 250_000]));
        assert_eq!(why, "from the file names");
        let (t, why) = times_of(&names(&[
            "frame_00_00_21.000.jpg",
            "frame_00_00_21.000.jpg",
        ]));
        assert_eq!(t, None);
        assert!(why.contains("do not increase"), "{why}");
        let (t, why) = times_of(&names(&["a.jpg", "b.jpg"]));
        assert_eq!(t, None);
        assert!(why.contains("a.jpg carries no time"), "{why}");
    }

    #[test]
    fn more_than_one_ground_truth_is_refused() {
        let d = std::env::temp_dir().join(format!("vouch-two-gt-{}", std::process::id()));
        std::fs::create_dir_all(d.join("images")).expect("dir");
        for n in ["a.jpg", "b.jpg"] {
            std::fs::write(d.join("images").join(n), b"").expect("image");
        }
        let gt = "x (cm),z (cm)\n0,0\n1,1\n";
        std::fs::write(d.join("gt.csv"), gt).expect("gt");
        assert!(Dataset::load(&d, &GtFormat::default()).is_ok());
        std::fs::write(d.join("gt_old.csv"), gt).expect("gt");
        let e = Dataset::load(&d, &GtFormat::default())
            .expect_err("two ground truths")
            .to_string();
        assert!(e.contains("gt.csv, gt_old.csv"), "{e}");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn subvo_calibration_is_flagged() {
        let c = Calibration {
            k: [[12572.3, 0.0, 651.8], [0.0, 9841.8, 107.4], [0.0, 0.0, 1.0]],
            dist: vec![-5.07, -255.9, 0.72, -0.06, -4.58],
        };
        let w = c.validate(1280, 720);
        assert!(w.iter().any(|m| m.contains("field of view")), "{w:?}");
        assert!(w.iter().any(|m| m.contains("fx/fy")), "{w:?}");
        assert!(w.iter().any(|m| m.contains("principal point")), "{w:?}");
        assert!(w.iter().any(|m| m.contains("distortion")), "{w:?}");
        let ok = Calibration {
            k: nominal_k(1280, 720, 80.0),
            dist: vec![0.0; 5],
        };
        assert!(ok.validate(1280, 720).is_empty());
    }
}
