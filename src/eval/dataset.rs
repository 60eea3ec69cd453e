//! Dataset readers: the SUBVO layout (an image folder, a ground-truth CSV, an OpenCV
//! FileStorage calibration) and the calibration check every dataset's camera goes through.

use opencv::core::{self as cvcore};
use opencv::prelude::*;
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
    /// Reads `camera_matrix` and `dist_coeff` from an OpenCV FileStorage YAML/XML file.
    ///
    /// # Errors
    /// Missing file or nodes, wrong shapes.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        if !path.exists() {
            return Err(bad(path, "no such file"));
        }
        let fs =
            cvcore::FileStorage::new(path.as_os_str(), cvcore::FileStorage_Mode::READ as i32, "")?;
        let km = fs.get("camera_matrix")?.mat()?;
        if km.rows() != 3 || km.cols() != 3 {
            return Err(bad(
                path,
                format!("camera_matrix is {}×{}, expected 3×3", km.rows(), km.cols()),
            ));
        }
        let mut k = [[0.0; 3]; 3];
        for (r, row) in k.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = *km.at_2d::<f64>(r as i32, c as i32)?;
            }
        }
        let dm = fs.get("dist_coeff")?.mat()?;
        let mut dist = Vec::new();
        for i in 0..dm.total() as i32 {
            dist.push(*dm.at::<f64>(i)?);
        }
        Ok(Self { k, dist })
    }

    /// Plausibility checks for an image of `w × h`: field of view, aspect of the focal lengths,
    /// principal point inside (and near the middle of) the image, distortion magnitude. Returns the
    /// warnings (with the numbers); empty when the calibration looks usable.
    pub fn validate(&self, w: u32, h: u32) -> Vec<String> {
        let (fx, fy, cx, cy) = (self.k[0][0], self.k[1][1], self.k[0][2], self.k[1][2]);
        let (wf, hf) = (f64::from(w), f64::from(h));
        let mut out = Vec::new();
        let hfov = 2.0 * (wf / (2.0 * fx)).atan().to_degrees();
        if !(15.0..=170.0).contains(&hfov) {
            out.push(format!("horizontal field of view {hfov:.1}° (fx = {fx:.1} px for {w} px wide) is implausible for a VO camera"));
        }
        if fy <= 0.0 || (fx / fy - 1.0).abs() > 0.05 {
            out.push(format!(
                "fx/fy = {:.3} (fx {fx:.1}, fy {fy:.1}): pixels far from square",
                fx / fy
            ));
        }
        if !(0.0..wf).contains(&cx) || !(0.0..hf).contains(&cy) {
            out.push(format!(
                "principal point ({cx:.1}, {cy:.1}) outside the {w}×{h} image"
            ));
        } else if (cx - wf / 2.0).abs() > 0.2 * wf || (cy - hf / 2.0).abs() > 0.2 * hf {
            out.push(format!(
                "principal point ({cx:.1}, {cy:.1}) far from the centre ({:.0}, {:.0})",
                wf / 2.0,
                hf / 2.0
            ));
        }
        if self.dist.iter().take(2).any(|d| d.abs() > 2.0) {
            out.push(format!(
                "radial distortion k1 = {:.3}, k2 = {:.3}: far beyond a real lens",
                self.dist.first().copied().unwrap_or(0.0),
                self.dist.get(1).copied().unwrap_or(0.0)
            ));
        }
        out
    }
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

/// Ground-truth CSV layout.
#[derive(Clone, Debug, PartialEq)]
pub struct GtFormat {
    /// Column of the lateral coordinate and of the forward coordinate (0-based).
    pub x_col: usize,
    pub z_col: usize,
    /// Metres per unit of the file (SUBVO: cm → 0.01).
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

/// A dataset: sorted frames and the ground truth per frame (x lateral, z forward, m).
#[derive(Clone, Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub images: Vec<PathBuf>,
    /// Capture times from the file names (SUBVO's `frame_HH_MM_SS.mmm.jpg`), µs from the first;
    /// `None` when the names carry none.
    pub times_us: Option<Vec<u64>>,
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
        let rd = std::fs::read_dir(&img_dir).map_err(|e| bad(&img_dir, e.to_string()))?;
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
                &img_dir,
                format!("{} images; need at least 2", images.len()),
            ));
        }
        let gt_path = std::fs::read_dir(dir)
            .map_err(|e| bad(dir, e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("gt") && n.ends_with(".csv"))
            })
            .ok_or_else(|| bad(dir, "no gt*.csv ground truth"))?;
        let text = std::fs::read_to_string(&gt_path).map_err(|e| bad(&gt_path, e.to_string()))?;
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
                            &gt_path,
                            format!("line {}: column {c} is not a number: {line:?}", ln + 1),
                        )
                    })
            };
            gt_m.push([
                get(fmt.x_col)? * fmt.m_per_unit,
                get(fmt.z_col)? * fmt.m_per_unit,
            ]);
        }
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
        let times_us = images
            .iter()
            .map(|p| {
                p.file_stem()
                    .and_then(|n| n.to_str())
                    .and_then(subvo_time_us)
            })
            .collect::<Option<Vec<u64>>>()
            .filter(|t| t.windows(2).all(|w| w[1] > w[0]))
            .map(|t| t.iter().map(|v| v - t[0]).collect());
        Ok(Self {
            root: dir.to_path_buf(),
            images,
            times_us,
            gt_m,
            calibration,
        })
    }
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
