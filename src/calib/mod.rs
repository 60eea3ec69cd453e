//! Camera calibration files: OpenCV FileStorage YAML (what `cv::calibrateCamera` users save),
//! ROS `camera_info` YAML and Kalibr camchain YAML, read into one [`CameraCalibration`].
//!
//! The format is told from the content, not the file name. What vouch cannot use is refused
//! with the file and the field named: vouch's camera is a pinhole with OpenCV's
//! radial–tangential distortion (keypoints are undistorted with `cv::undistortPoints`), so
//! fisheye / equidistant models and non-pinhole Kalibr models are errors, not approximations.
//! Every calibration read then goes through [`plausibility`] (field of view, square pixels,
//! principal point, distortion magnitude) for its image size; an implausible one is an error
//! with the numbers.
//!
//! The YAML is read by a Rust parser: OpenCV 4.6's own FileStorage reader hangs on some
//! malformed files (found by `tests/fuzz.rs`).

use std::path::{Path, PathBuf};
use yaml_rust2::{Yaml, YamlLoader};

/// The largest calibration file read, bytes.
pub const MAX_CALIBRATION_BYTES: u64 = 1 << 20;

/// The longest image side a calibration may state, px (as `camera.width_px`).
pub const MAX_SIDE_PX: i64 = 16_384;

/// Where a calibration came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CalibFormat {
    /// OpenCV FileStorage YAML (`camera_matrix`, `distortion_coefficients` / `dist_coeff`).
    OpenCv,
    /// ROS `camera_info` YAML (`camera_calibration`'s `ost.yaml`).
    Ros,
    /// Kalibr camchain YAML (`camchain-*.yaml`).
    Kalibr,
}

impl CalibFormat {
    pub fn as_str(self) -> &'static str {
        match self {
            CalibFormat::OpenCv => "opencv",
            CalibFormat::Ros => "ros",
            CalibFormat::Kalibr => "kalibr",
        }
    }

    /// The format's name for people.
    pub fn describe(self) -> &'static str {
        match self {
            CalibFormat::OpenCv => "OpenCV FileStorage YAML",
            CalibFormat::Ros => "ROS camera_info YAML",
            CalibFormat::Kalibr => "Kalibr camchain YAML",
        }
    }
}

/// A pinhole calibration with OpenCV radial–tangential distortion.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalibration {
    /// Focal lengths, px.
    pub fx: f64,
    pub fy: f64,
    /// Principal point, px from the top-left corner.
    pub cx: f64,
    pub cy: f64,
    /// OpenCV order: k1, k2, p1, p2[, k3[, k4, k5, k6[, s1, s2, s3, s4[, τx, τy]]]]; empty =
    /// none.
    pub distortion: Vec<f64>,
    /// Image width and height, px.
    pub size: (u32, u32),
    pub format: CalibFormat,
    /// Kalibr: the camera of the camchain taken (`cam0`, …).
    pub camera: Option<String>,
}

impl CameraCalibration {
    /// The one focal length of vouch's camera model: the mean of fx and fy ([`plausibility`]
    /// refuses them more than 5 % apart).
    pub fn focal_px(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    /// Row-major camera matrix.
    pub fn k(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }
}

/// Why a calibration file is not used.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    /// The file as a whole: missing, too big, not YAML, not a calibration.
    #[error("calibration {path}: {msg}")]
    File { path: PathBuf, msg: String },
    /// One field of it.
    #[error("calibration {path}: `{field}`: {msg}")]
    Field {
        path: PathBuf,
        field: String,
        msg: String,
    },
    /// Read, but not a plausible camera.
    #[error("calibration {path}: implausible for a {w}×{h} image: {}", problems.join("; "))]
    Implausible {
        path: PathBuf,
        w: u32,
        h: u32,
        problems: Vec<String>,
    },
}

fn file_err(path: &Path, msg: impl Into<String>) -> CalibError {
    CalibError::File {
        path: path.to_path_buf(),
        msg: msg.into(),
    }
}

fn field_err(path: &Path, field: impl Into<String>, msg: impl Into<String>) -> CalibError {
    CalibError::Field {
        path: path.to_path_buf(),
        field: field.into(),
        msg: msg.into(),
    }
}

/// Choices for [`read_with`].
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Kalibr: the camera of the camchain (default `cam0`).
    pub camera: Option<String>,
    /// The image size, for a file that does not state it; a file that does must agree.
    pub size: Option<(u32, u32)>,
}

/// Reads a calibration file of any of the three formats ([`read_with`] with no options).
///
/// # Errors
/// As [`read_with`].
pub fn read(path: &Path) -> Result<CameraCalibration, CalibError> {
    read_with(path, &ReadOptions::default())
}

/// Reads a calibration file (at most [`MAX_CALIBRATION_BYTES`]), tells its format from its
/// content, and checks it.
///
/// # Errors
/// A missing, oversized or non-YAML file; a format vouch does not know; a model vouch cannot
/// use (fisheye, non-pinhole); a wrong matrix size or a non-finite number (the field is
/// named); no image size in the file nor in `opts`, or one that disagrees with `opts`; an
/// implausible camera ([`plausibility`]).
pub fn read_with(path: &Path, opts: &ReadOptions) -> Result<CameraCalibration, CalibError> {
    let text = read_text(path)?;
    parse(&text, path, opts)
}

/// A calibration file's text, at most [`MAX_CALIBRATION_BYTES`] (invalid UTF-8 replaced).
///
/// # Errors
/// Missing, unreadable or too big.
pub(crate) fn read_text(path: &Path) -> Result<String, CalibError> {
    if !path.exists() {
        return Err(file_err(path, "no such file"));
    }
    let len = std::fs::metadata(path)
        .map_err(|e| file_err(path, e.to_string()))?
        .len();
    if len > MAX_CALIBRATION_BYTES {
        return Err(file_err(
            path,
            format!("{len} bytes: a calibration file is at most {MAX_CALIBRATION_BYTES}"),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| file_err(path, e.to_string()))?;
    Ok(String::from_utf8_lossy(&bytes).into_owned())
}

/// Parses a calibration file's text; `path` names it in errors.
///
/// # Errors
/// As [`read_with`], but for reading the file.
pub fn parse(text: &str, path: &Path, opts: &ReadOptions) -> Result<CameraCalibration, CalibError> {
    let doc = yaml_doc(text).map_err(|m| file_err(path, m))?;
    if doc.as_hash().is_none() {
        return Err(file_err(
            path,
            "not a calibration file (a YAML map of fields was expected)",
        ));
    }
    let raw = if let Some(cams) = kalibr_cameras(&doc) {
        kalibr(path, &doc, &cams, opts.camera.as_deref())?
    } else if doc["camera_matrix"].as_hash().is_some() {
        if opts.camera.is_some() {
            return Err(file_err(
                path,
                "a camera of a camchain was chosen but this is not a Kalibr camchain file",
            ));
        }
        if is_filestorage(text, &doc) {
            opencv(path, &doc)?
        } else {
            ros(path, &doc)?
        }
    } else {
        return Err(file_err(
            path,
            "neither an OpenCV FileStorage or ROS camera_info file (no camera_matrix) nor a \
             Kalibr camchain (no cam0, cam1, …)",
        ));
    };
    finish(path, raw, opts)
}

/// What a reader found, before the size and plausibility checks.
struct Raw {
    k: [[f64; 3]; 3],
    dist: Vec<f64>,
    size: Option<(u32, u32)>,
    format: CalibFormat,
    camera: Option<String>,
    /// The field the size came from, for errors.
    size_field: &'static str,
}

fn finish(path: &Path, raw: Raw, opts: &ReadOptions) -> Result<CameraCalibration, CalibError> {
    let size = match (raw.size, opts.size) {
        (Some(f), Some(o)) if f != o => {
            return Err(field_err(
                path,
                raw.size_field,
                format!(
                    "the file is for {}×{} images but the camera is {}×{}",
                    f.0, f.1, o.0, o.1
                ),
            ))
        }
        (Some(s), _) | (None, Some(s)) => s,
        (None, None) => {
            return Err(field_err(
                path,
                raw.size_field,
                "no image size: vouch needs it to check the calibration (give the camera's \
                 width and height: camera.width_px / height_px, or --size)",
            ))
        }
    };
    let (fx, fy) = (raw.k[0][0], raw.k[1][1]);
    if !(fx > 0.0 && fy > 0.0) {
        return Err(field_err(
            path,
            "camera_matrix",
            format!("focal lengths fx = {fx}, fy = {fy}: must be positive"),
        ));
    }
    let problems = plausibility(&raw.k, &raw.dist, size.0, size.1);
    if !problems.is_empty() {
        return Err(CalibError::Implausible {
            path: path.to_path_buf(),
            w: size.0,
            h: size.1,
            problems,
        });
    }
    Ok(CameraCalibration {
        fx,
        fy,
        cx: raw.k[0][2],
        cy: raw.k[1][2],
        distortion: raw.dist,
        size,
        format: raw.format,
        camera: raw.camera,
    })
}

/// Plausibility checks of a camera matrix `k` (row-major) and OpenCV distortion `dist` for an
/// image of `w × h`: field of view, aspect of the focal lengths, principal point inside (and
/// near the middle of) the image, distortion magnitude. Returns the problems (with the
/// numbers); empty when the calibration looks usable.
pub fn plausibility(k: &[[f64; 3]; 3], dist: &[f64], w: u32, h: u32) -> Vec<String> {
    let (fx, fy, cx, cy) = (k[0][0], k[1][1], k[0][2], k[1][2]);
    let (wf, hf) = (f64::from(w), f64::from(h));
    let mut out = Vec::new();
    let hfov = crate::core::Intrinsics::hfov_deg_of(fx, w);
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
    if dist.iter().take(2).any(|d| d.abs() > 2.0) {
        out.push(format!(
            "radial distortion k1 = {:.3}, k2 = {:.3}: far beyond a real lens",
            dist.first().copied().unwrap_or(0.0),
            dist.get(1).copied().unwrap_or(0.0)
        ));
    }
    out
}

/// The first YAML document of `text` (an OpenCV `%YAML:1.0` directive, which YAML itself
/// spells `%YAML 1.0`, is dropped first). An XML FileStorage file is refused.
///
/// # Errors
/// The reason, for the caller to put its path to.
pub(crate) fn yaml_doc(text: &str) -> Result<Yaml, String> {
    if text.trim_start().starts_with('<') {
        return Err(
            "an XML FileStorage file: vouch reads the YAML form (cv::FileStorage writes either; save as .yaml)"
                .into(),
        );
    }
    let body: String = text
        .lines()
        .filter(|l| !l.trim_start().starts_with("%YAML"))
        .collect::<Vec<_>>()
        .join("\n");
    // an alias is expanded by copying its node: nested ones grow a 1 KB file without bound (a
    // "billion laughs"); no calibration file has one, so they are refused before loading
    let mut events = yaml_rust2::parser::Parser::new_from_str(&body);
    loop {
        match events.next_token() {
            Ok((yaml_rust2::Event::Alias(_), m)) => {
                return Err(format!(
                    "line {}: a YAML alias: calibration files have none, and vouch does not expand them",
                    m.line()
                ))
            }
            Ok((yaml_rust2::Event::StreamEnd, _)) => break,
            Ok(_) => {}
            Err(e) => return Err(format!("not a YAML file: {e}")),
        }
    }
    let docs = YamlLoader::load_from_str(&body).map_err(|e| format!("not a YAML file: {e}"))?;
    docs.into_iter()
        .next()
        .ok_or_else(|| "an empty YAML file".to_string())
}

/// A YAML number (integer or real; `.inf`, `.nan` read as such), finite or not.
fn number(v: &Yaml) -> Option<f64> {
    match v {
        Yaml::Integer(k) => Some(*k as f64),
        Yaml::Real(s) => {
            let t = s.trim();
            match t.to_ascii_lowercase().as_str() {
                ".inf" | "+.inf" => Some(f64::INFINITY),
                "-.inf" => Some(f64::NEG_INFINITY),
                ".nan" => Some(f64::NAN),
                _ => t.parse::<f64>().ok(),
            }
        }
        _ => None,
    }
}

/// The finite numbers of a YAML list; `field` names it in the message.
pub(crate) fn finite_list(data: &[Yaml], field: &str) -> Result<Vec<f64>, String> {
    data.iter()
        .enumerate()
        .map(|(i, v)| match number(v) {
            Some(x) if x.is_finite() => Ok(x),
            Some(x) => Err(format!("{field}[{i}] is {x}: not a finite number")),
            None => Err(format!("{field}[{i}] is not a number")),
        })
        .collect()
}

/// A matrix `{rows, cols, data}` (OpenCV's `opencv-matrix`, which adds `dt`, or ROS's):
/// rows, cols and the row-major elements, the declared size checked against `max_elems`
/// before anything is taken from it. `name` names the node in the messages.
///
/// # Errors
/// The message (naming `name` and what is wrong).
pub(crate) fn matrix_node(
    node: &Yaml,
    name: &str,
    max_elems: usize,
) -> Result<(i64, i64, Vec<f64>), String> {
    if node.is_badvalue() {
        return Err(format!(
            "no {name} (an opencv-matrix with rows, cols, dt, data)"
        ));
    }
    let int = |k: &str| -> Result<i64, String> {
        node[k]
            .as_i64()
            .ok_or_else(|| format!("{name}.{k} is not an integer"))
    };
    let (rows, cols) = (int("rows")?, int("cols")?);
    let n = usize::try_from(rows.saturating_mul(cols)).unwrap_or(0);
    if rows < 1 || cols < 1 || n > max_elems {
        return Err(format!(
            "{name} is {rows}×{cols}: at most {max_elems} elements are expected"
        ));
    }
    let data = node["data"]
        .as_vec()
        .filter(|d| d.len() == n)
        .ok_or_else(|| format!("{name}.data does not hold {rows}×{cols} = {n} numbers"))?;
    Ok((rows, cols, finite_list(data, &format!("{name}.data"))?))
}

/// An OpenCV FileStorage file (as opposed to a ROS one): the `%YAML:1.0` directive OpenCV
/// writes, or the `dt` (element type) of its matrices.
fn is_filestorage(text: &str, doc: &Yaml) -> bool {
    text.trim_start().starts_with("%YAML:") || !doc["camera_matrix"]["dt"].is_badvalue()
}

/// A 3×3 camera matrix from `{rows, cols, data}` with no skew and a bottom row of 0 0 1.
fn camera_matrix(path: &Path, node: &Yaml, field: &str) -> Result<[[f64; 3]; 3], CalibError> {
    let (rows, cols, v) = matrix_node(node, field, 9).map_err(|m| field_err(path, field, m))?;
    if (rows, cols) != (3, 3) {
        return Err(field_err(
            path,
            field,
            format!("{rows}×{cols}: a camera matrix is 3×3"),
        ));
    }
    let k = [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]];
    pinhole_k(path, field, k)
}

fn pinhole_k(path: &Path, field: &str, k: [[f64; 3]; 3]) -> Result<[[f64; 3]; 3], CalibError> {
    let scale = k[0][0].abs().max(1.0);
    if k[0][1].abs() > 1e-6 * scale {
        return Err(field_err(
            path,
            field,
            format!(
                "skew {} (element [0][1]): vouch's camera model has none",
                k[0][1]
            ),
        ));
    }
    if k[1][0] != 0.0 || k[2][0] != 0.0 || k[2][1] != 0.0 || (k[2][2] - 1.0).abs() > 1e-9 {
        return Err(field_err(
            path,
            field,
            format!(
                "not a camera matrix [fx 0 cx; 0 fy cy; 0 0 1]: row 1 starts {}, row 2 is [{} {} {}]",
                k[1][0], k[2][0], k[2][1], k[2][2]
            ),
        ));
    }
    Ok(k)
}

/// The counts of coefficients OpenCV's distortion model takes.
pub(crate) const OPENCV_DIST_COUNTS: [usize; 5] = [4, 5, 8, 12, 14];

fn image_size(
    path: &Path,
    doc: &Yaml,
    wkey: &'static str,
    hkey: &'static str,
) -> Result<Option<(u32, u32)>, CalibError> {
    let (w, h) = (&doc[wkey], &doc[hkey]);
    if w.is_badvalue() && h.is_badvalue() {
        return Ok(None);
    }
    let side = |node: &Yaml, key: &'static str| -> Result<u32, CalibError> {
        node.as_i64()
            .filter(|v| (1..=MAX_SIDE_PX).contains(v))
            .and_then(|v| u32::try_from(v).ok())
            .ok_or_else(|| {
                field_err(
                    path,
                    key,
                    format!("must be a whole number of pixels from 1 to {MAX_SIDE_PX}"),
                )
            })
    };
    Ok(Some((side(w, wkey)?, side(h, hkey)?)))
}

/// OpenCV FileStorage: `camera_matrix`, `distortion_coefficients` (or `dist_coeff`), and
/// optionally `image_width`, `image_height`.
fn opencv(path: &Path, doc: &Yaml) -> Result<Raw, CalibError> {
    let k = camera_matrix(path, &doc["camera_matrix"], "camera_matrix")?;
    if doc["fisheye_model"].as_i64().unwrap_or(0) != 0
        || doc["fisheye_model"].as_bool().unwrap_or(false)
    {
        return Err(field_err(
            path,
            "fisheye_model",
            "a cv::fisheye calibration: vouch undistorts with OpenCV's radial–tangential model only",
        ));
    }
    let field = ["distortion_coefficients", "dist_coeff"]
        .into_iter()
        .find(|f| !doc[*f].is_badvalue())
        .ok_or_else(|| {
            field_err(
                path,
                "distortion_coefficients",
                "missing (nor dist_coeff): an OpenCV calibration has its distortion coefficients",
            )
        })?;
    let (rows, cols, dist) =
        matrix_node(&doc[field], field, 14).map_err(|m| field_err(path, field, m))?;
    if (rows != 1 && cols != 1) || !OPENCV_DIST_COUNTS.contains(&dist.len()) {
        return Err(field_err(
            path,
            field,
            format!("{rows}×{cols}: OpenCV's model takes a row or column of 4, 5, 8, 12 or 14"),
        ));
    }
    Ok(Raw {
        k,
        dist,
        size: image_size(path, doc, "image_width", "image_height")?,
        format: CalibFormat::OpenCv,
        camera: None,
        size_field: "image_width",
    })
}

/// ROS camera_info: `image_width`, `image_height`, `camera_matrix`, `distortion_model`,
/// `distortion_coefficients`.
fn ros(path: &Path, doc: &Yaml) -> Result<Raw, CalibError> {
    let k = camera_matrix(path, &doc["camera_matrix"], "camera_matrix")?;
    let model = doc["distortion_model"].as_str().ok_or_else(|| {
        field_err(
            path,
            "distortion_model",
            "missing: plumb_bob or rational_polynomial expected",
        )
    })?;
    let counts: &[usize] = match model {
        "plumb_bob" => &[0, 4, 5],
        "rational_polynomial" => &[0, 4, 5, 8],
        "equidistant" | "fisheye" => {
            return Err(field_err(
                path,
                "distortion_model",
                format!("{model} (fisheye): vouch undistorts with OpenCV's radial–tangential model (plumb_bob / rational_polynomial) only"),
            ))
        }
        other => {
            return Err(field_err(
                path,
                "distortion_model",
                format!("{other}: vouch takes plumb_bob or rational_polynomial"),
            ))
        }
    };
    let node = &doc["distortion_coefficients"];
    let dist = if node.is_badvalue() {
        return Err(field_err(
            path,
            "distortion_coefficients",
            "missing ({rows, cols, data}; an empty data list for none)",
        ));
    } else if let Some(list) = node.as_vec() {
        finite_list(list, "distortion_coefficients")
            .map_err(|m| field_err(path, "distortion_coefficients", m))?
    } else if node["data"].as_vec().is_some_and(|d| d.is_empty()) {
        Vec::new()
    } else {
        matrix_node(node, "distortion_coefficients", 14)
            .map_err(|m| field_err(path, "distortion_coefficients", m))?
            .2
    };
    if !counts.contains(&dist.len()) {
        return Err(field_err(
            path,
            "distortion_coefficients",
            format!(
                "{} coefficients for {model}: expected {counts:?}",
                dist.len()
            ),
        ));
    }
    Ok(Raw {
        k,
        dist,
        size: image_size(path, doc, "image_width", "image_height")?,
        format: CalibFormat::Ros,
        camera: None,
        size_field: "image_width",
    })
}

/// The `camN` keys of a Kalibr camchain whose values are maps, if it is one.
fn kalibr_cameras(doc: &Yaml) -> Option<Vec<String>> {
    let cams: Vec<String> = doc
        .as_hash()?
        .iter()
        .filter_map(|(k, v)| {
            let k = k.as_str()?;
            let n = k.strip_prefix("cam")?;
            (!n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) && v.as_hash().is_some())
                .then(|| k.to_string())
        })
        .collect();
    (!cams.is_empty()).then_some(cams)
}

/// Kalibr camchain: `camN.camera_model`, `intrinsics` [fu, fv, pu, pv], `distortion_model`,
/// `distortion_coeffs`, `resolution` [w, h].
fn kalibr(
    path: &Path,
    doc: &Yaml,
    cams: &[String],
    choice: Option<&str>,
) -> Result<Raw, CalibError> {
    let name = choice.unwrap_or("cam0");
    if !cams.iter().any(|c| c == name) {
        return Err(file_err(
            path,
            format!(
                "no camera {name} in the camchain (it has {})",
                cams.join(", ")
            ),
        ));
    }
    let cam = &doc[name];
    let f = |k: &str| format!("{name}.{k}");
    let model = cam["camera_model"].as_str().unwrap_or("");
    if model != "pinhole" {
        return Err(field_err(
            path,
            f("camera_model"),
            format!("{model:?}: vouch's camera model is pinhole"),
        ));
    }
    let intr = cam["intrinsics"]
        .as_vec()
        .filter(|v| v.len() == 4)
        .ok_or_else(|| field_err(path, f("intrinsics"), "expected [fu, fv, pu, pv]"))?;
    let i = finite_list(intr, &f("intrinsics")).map_err(|m| field_err(path, f("intrinsics"), m))?;
    let dmodel = cam["distortion_model"].as_str().unwrap_or("");
    let count = match dmodel {
        "radtan" => 4,
        "none" => 0,
        "equidistant" | "fov" => {
            return Err(field_err(
                path,
                f("distortion_model"),
                format!("{dmodel}: vouch undistorts with OpenCV's radial–tangential model (Kalibr's radtan) only"),
            ))
        }
        other => {
            return Err(field_err(
                path,
                f("distortion_model"),
                format!("{other:?}: vouch takes radtan (or none)"),
            ))
        }
    };
    let dist = match &cam["distortion_coeffs"] {
        Yaml::BadValue if count == 0 => Vec::new(),
        node => {
            let list = node.as_vec().ok_or_else(|| {
                field_err(path, f("distortion_coeffs"), "missing: a list of numbers")
            })?;
            finite_list(list, &f("distortion_coeffs"))
                .map_err(|m| field_err(path, f("distortion_coeffs"), m))?
        }
    };
    if dist.len() != count {
        return Err(field_err(
            path,
            f("distortion_coeffs"),
            format!(
                "{} coefficients for {dmodel}: expected {count} (k1, k2, p1, p2)",
                dist.len()
            ),
        ));
    }
    let res = cam["resolution"]
        .as_vec()
        .filter(|v| v.len() == 2)
        .ok_or_else(|| field_err(path, f("resolution"), "expected [width, height]"))?;
    let side = |v: &Yaml| {
        v.as_i64()
            .filter(|s| (1..=MAX_SIDE_PX).contains(s))
            .and_then(|s| u32::try_from(s).ok())
            .ok_or_else(|| {
                field_err(
                    path,
                    f("resolution"),
                    format!("sides must be whole numbers of pixels from 1 to {MAX_SIDE_PX}"),
                )
            })
    };
    let size = (side(&res[0])?, side(&res[1])?);
    Ok(Raw {
        k: [[i[0], 0.0, i[2]], [0.0, i[1], i[3]], [0.0, 0.0, 1.0]],
        dist,
        size: Some(size),
        format: CalibFormat::Kalibr,
        camera: Some(name.to_string()),
        size_field: "resolution",
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(text: &str) -> Result<CameraCalibration, CalibError> {
        parse(text, Path::new("cal.yaml"), &ReadOptions::default())
    }

    fn err(text: &str) -> String {
        p(text).expect_err("refused").to_string()
    }

    /// Nested aliases (each level ten of the one below: 10⁹ scalars from a 700-byte file) are
    /// refused before anything is expanded, with the line of the first.
    #[test]
    fn yaml_aliases_are_refused_before_they_expand() {
        let mut text = String::from("a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n");
        for n in 1..=8 {
            let m = n - 1;
            let row = vec![format!("*a{m}"); 10].join(", ");
            text.push_str(&format!("a{n}: &a{n} [{row}]\n"));
        }
        text.push_str(&OPENCV.replace("%YAML:1.0\n---\n", ""));
        // (without the refusal, loading it fills the memory)
        let e = err(&text);
        assert!(e.contains("line 2") && e.contains("alias"), "{e}");
        // the same file without the aliases is read
        assert!(p(OPENCV).is_ok());
    }

    const OPENCV: &str = "%YAML:1.0
---
image_width: 1280
image_height: 720
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1.0012e+03, 0., 6.405e+02, 0., 9.998e+02, 3.592e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -0.12, 0.031, 1.0e-4, -2.0e-4, 0. ]
avg_reprojection_error: 0.21
";

    const ROS: &str = "image_width: 752
image_height: 480
camera_name: down
camera_matrix:
  rows: 3
  cols: 3
  data: [461.6, 0, 362.7, 0, 460.2, 246.0, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.277, 0.067, 0.0009, 0.0001, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
";

    const KALIBR: &str = "cam0:
  camera_model: pinhole
  intrinsics: [458.654, 457.296, 367.215, 248.375]
  distortion_model: radtan
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.11]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  camera_model: pinhole
  intrinsics: [457.587, 456.134, 379.999, 255.238]
  distortion_model: radtan
  distortion_coeffs: [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05]
  resolution: [752, 480]
";

    #[test]
    fn opencv_filestorage() {
        let c = p(OPENCV).expect("reads");
        assert_eq!(c.format, CalibFormat::OpenCv);
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (1001.2, 999.8, 640.5, 359.2));
        assert_eq!(c.distortion, vec![-0.12, 0.031, 1.0e-4, -2.0e-4, 0.0]);
        assert_eq!(c.size, (1280, 720));
        assert!((c.focal_px() - 1000.5).abs() < 1e-9);
        // `dist_coeff` (the SUBVO spelling) and a column vector of 4
        let alt = OPENCV
            .replace("distortion_coefficients", "dist_coeff")
            .replace("rows: 1\n   cols: 5", "rows: 4\n   cols: 1")
            .replace("-2.0e-4, 0. ]", "-2.0e-4 ]");
        let c = p(&alt).expect("reads dist_coeff");
        assert_eq!(c.distortion.len(), 4);
        // no size in the file: taken from the options, which must agree with one that has it
        let nosize = OPENCV.replace("image_width: 1280\nimage_height: 720\n", "");
        let e = err(&nosize);
        assert!(e.contains("no image size"), "{e}");
        let o = ReadOptions {
            size: Some((1280, 720)),
            ..ReadOptions::default()
        };
        assert!(parse(&nosize, Path::new("c.yaml"), &o).is_ok());
        let o = ReadOptions {
            size: Some((640, 480)),
            ..ReadOptions::default()
        };
        let e = parse(OPENCV, Path::new("c.yaml"), &o)
            .expect_err("size differs")
            .to_string();
        assert!(e.contains("1280×720") && e.contains("640×480"), "{e}");
    }

    #[test]
    fn ros_camera_info() {
        let c = p(ROS).expect("reads");
        assert_eq!(c.format, CalibFormat::Ros);
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (461.6, 460.2, 362.7, 246.0));
        assert_eq!(c.distortion.len(), 5);
        assert_eq!(c.size, (752, 480));
        let rational = ROS.replace("plumb_bob", "rational_polynomial").replace(
            "cols: 5\n  data: [-0.277, 0.067, 0.0009, 0.0001, 0]",
            "cols: 8\n  data: [-0.277, 0.067, 0.0009, 0.0001, 0, 0.01, 0, 0]",
        );
        assert_eq!(p(&rational).expect("rational").distortion.len(), 8);
        // an empty D: no distortion (a rectified stream)
        let none = ROS.replace(
            "cols: 5\n  data: [-0.277, 0.067, 0.0009, 0.0001, 0]",
            "cols: 0\n  data: []",
        );
        assert!(p(&none).expect("no distortion").distortion.is_empty());
    }

    #[test]
    fn kalibr_camchain() {
        let c = p(KALIBR).expect("reads");
        assert_eq!(c.format, CalibFormat::Kalibr);
        assert_eq!(c.camera.as_deref(), Some("cam0"));
        assert_eq!(
            (c.fx, c.fy, c.cx, c.cy),
            (458.654, 457.296, 367.215, 248.375)
        );
        assert_eq!(c.distortion[0], -0.28340811);
        assert_eq!(c.size, (752, 480));
        let o = ReadOptions {
            camera: Some("cam1".into()),
            ..ReadOptions::default()
        };
        let c1 = parse(KALIBR, Path::new("chain.yaml"), &o).expect("cam1");
        assert_eq!(c1.fx, 457.587);
        let o = ReadOptions {
            camera: Some("cam2".into()),
            ..ReadOptions::default()
        };
        let e = parse(KALIBR, Path::new("chain.yaml"), &o)
            .expect_err("no cam2")
            .to_string();
        assert!(e.contains("cam2") && e.contains("cam0, cam1"), "{e}");
    }

    #[test]
    fn fisheye_and_other_models_are_refused() {
        let e = err(&ROS.replace("plumb_bob", "equidistant"));
        assert!(
            e.contains("cal.yaml") && e.contains("`distortion_model`") && e.contains("fisheye"),
            "{e}"
        );
        let e = err(&KALIBR.replacen("radtan", "equidistant", 1));
        assert!(e.contains("`cam0.distortion_model`"), "{e}");
        let e = err(&KALIBR.replacen("camera_model: pinhole", "camera_model: omni", 1));
        assert!(
            e.contains("`cam0.camera_model`") && e.contains("pinhole"),
            "{e}"
        );
        let e = err(&OPENCV.replace("avg_reprojection_error", "fisheye_model: 1\nx"));
        assert!(e.contains("`fisheye_model`"), "{e}");
        let e = err(&ROS.replace("plumb_bob", "unified"));
        assert!(
            e.contains("`distortion_model`") && e.contains("unified"),
            "{e}"
        );
    }

    #[test]
    fn wrong_sizes_are_refused() {
        let e = err(&OPENCV.replace("rows: 3\n   cols: 3", "rows: 1\n   cols: 9"));
        assert!(e.contains("`camera_matrix`") && e.contains("1×9"), "{e}");
        let e = err(&ROS.replace("cols: 5\n", "cols: 6\n"));
        assert!(e.contains("`distortion_coefficients`"), "{e}");
        let e = err(&OPENCV
            .replace("rows: 1\n   cols: 5", "rows: 1\n   cols: 6")
            .replace("-2.0e-4, 0. ]", "-2.0e-4, 0., 0. ]"));
        assert!(
            e.contains("`distortion_coefficients`") && e.contains("1×6"),
            "{e}"
        );
        let e = err(&KALIBR.replacen(
            "[458.654, 457.296, 367.215, 248.375]",
            "[458.654, 457.296, 367.215]",
            1,
        ));
        assert!(e.contains("`cam0.intrinsics`"), "{e}");
        let e = err(&KALIBR.replacen(
            "[-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]",
            "[-0.28340811, 0.07395907]",
            1,
        ));
        assert!(e.contains("`cam0.distortion_coeffs`"), "{e}");
        let e = err(&ROS.replace("image_width: 752", "image_width: -5"));
        assert!(e.contains("`image_width`"), "{e}");
        // a skewed or projective matrix is not vouch's camera
        let e = err(&ROS.replace("[461.6, 0, 362.7", "[461.6, 3.0, 362.7"));
        assert!(e.contains("skew"), "{e}");
    }

    #[test]
    fn non_finite_numbers_are_refused() {
        let e = err(&ROS.replace("461.6, 0, 362.7", ".nan, 0, 362.7"));
        assert!(
            e.contains("`camera_matrix`") && e.contains("data[0]"),
            "{e}"
        );
        let e = err(&KALIBR.replacen("-0.28340811", ".inf", 1));
        assert!(
            e.contains("`cam0.distortion_coeffs`") && e.contains("inf"),
            "{e}"
        );
        let e = err(&OPENCV.replace("1.0e-4", "abc"));
        assert!(
            e.contains("distortion_coefficients.data[2] is not a number"),
            "{e}"
        );
    }

    #[test]
    fn implausible_calibrations_are_refused_with_the_numbers() {
        // fx 3× fy and the principal point off the image
        let e = err(&ROS.replace(
            "[461.6, 0, 362.7, 0, 460.2, 246.0",
            "[1400, 0, 900, 0, 460.2, 246.0",
        ));
        assert!(e.contains("implausible for a 752×480 image"), "{e}");
        assert!(
            e.contains("fx/fy") && e.contains("principal point (900.0"),
            "{e}"
        );
        let e = err(&KALIBR.replacen("-0.28340811", "-5.5", 1));
        assert!(e.contains("k1 = -5.500"), "{e}");
    }

    #[test]
    fn files_and_formats() {
        let dir = std::env::temp_dir().join(format!("vouch-calib-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let e = read(&dir.join("none.yaml"))
            .expect_err("missing")
            .to_string();
        assert!(e.contains("none.yaml") && e.contains("no such file"), "{e}");
        let big = dir.join("big.yaml");
        std::fs::write(&big, vec![b'#'; (MAX_CALIBRATION_BYTES + 1) as usize]).expect("write");
        let e = read(&big).expect_err("too big").to_string();
        assert!(
            e.contains("big.yaml") && e.contains("at most 1048576"),
            "{e}"
        );
        let ok = dir.join("kalibr.yaml");
        std::fs::write(&ok, KALIBR).expect("write");
        assert_eq!(read(&ok).expect("reads").format, CalibFormat::Kalibr);
        let e = err("<?xml version=\"1.0\"?><opencv_storage></opencv_storage>");
        assert!(e.contains("XML"), "{e}");
        let e = err("foo: [1, 2\n");
        assert!(e.contains("not a YAML file"), "{e}");
        let e = err("- 1\n- 2\n");
        assert!(e.contains("map"), "{e}");
        let e = err("image_width: 640\n");
        assert!(e.contains("no camera_matrix") && e.contains("cam0"), "{e}");
        let e = err(&ROS.replace("distortion_model: plumb_bob\n", ""));
        assert!(
            e.contains("`distortion_model`") && e.contains("missing"),
            "{e}"
        );
        let o = ReadOptions {
            camera: Some("cam1".into()),
            ..ReadOptions::default()
        };
        assert!(parse(ROS, Path::new("r.yaml"), &o).is_err());
    }
}
