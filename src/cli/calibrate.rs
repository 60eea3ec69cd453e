//! `vouch calibrate`: the camera's intrinsics and their uncertainty from photos of a
//! checkerboard (OpenCV `findChessboardCorners`, `cornerSubPix`, `calibrateCameraExtended`),
//! or converted from an existing OpenCV / ROS / Kalibr calibration file; written as the
//! `[camera]` and `[uncertainty]` TOML of a vouch configuration.
//!
//! The σ printed are OpenCV's: the square roots of the diagonal of (JᵀJ)⁻¹ scaled by the
//! residual variance of the fit, so they hold only if the pinhole + distortion model is
//! right, the corner errors are independent with the spread the residuals show, and the board
//! is flat and as specified. They say nothing of a lens refocused or a camera re-mounted
//! since, and a poorly spread set of views (all frontal, all in the centre) makes them small
//! and the calibration still poor; treat them as lower bounds.

use super::CliError;
use crate::calib::{CalibFormat, CameraCalibration, ReadOptions};
use crate::config::UncertaintyConfig;
use clap::Args;
use opencv::core::{Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgcodecs, imgproc};
use serde_json::json;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The fewest views with the board found that a calibration is made from.
pub const MIN_VIEWS: usize = 5;

/// Image files looked at in `--images`.
pub const IMAGE_ENDINGS: [&str; 8] = ["png", "jpg", "jpeg", "bmp", "tif", "tiff", "pgm", "ppm"];

pub const LONG_ABOUT: &str = "\
Camera calibration for vouch's [camera] and [uncertainty] settings.

From photos (--images): the checkerboard's inner corners are found in each image
(findChessboardCorners with adaptive threshold and normalisation, refined by cornerSubPix),
and OpenCV's calibrateCamera fits fx, fy, cx, cy and the distortion k1, k2, p1, p2 (k3 with
--k3) with their standard deviations. Take 15-30 photos with the camera at its working focus
and resolution, the board filling much of the frame in some and tilted 20-45° in others,
covering the corners of the image. Images where the board is not found, or that cannot be
read, are listed with the reason and left out; at least 5 views are needed.

From a file (--from): an OpenCV FileStorage, ROS camera_info or Kalibr camchain YAML is read
(the format told by content), checked, and converted into the same TOML; its σ are not known,
so vouch's default uncertainty of the calibration stays.

The TOML goes to --out or standard output, a summary to standard error, and with --json the
result as JSON to standard output. The σ are OpenCV's Jacobian-based estimates: they assume
the model is right and the corner noise is what the residuals show (docs/calibration.md).";

pub const EXAMPLES: &str = "\
Examples:
  vouch calibrate --images photos/ --board 9x6 --square-mm 25 --out camera.toml
  vouch calibrate --from ost.yaml > camera.toml
  vouch calibrate --from camchain-imucam.yaml --cam cam1 --json";

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// Folder of checkerboard photos (png, jpg, jpeg, bmp, tif, tiff, pgm, ppm) taken with the
    /// camera at its working focus and resolution.
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present_any = ["from", "sequence"],
        conflicts_with_all = ["from", "sequence"]
    )]
    pub images: Option<PathBuf>,
    /// Inner corners of the checkerboard, COLUMNSxROWS (a board of 10 × 7 squares is 9x6).
    /// Count them: with a wrong count the search takes about a minute per image.
    #[arg(long, value_name = "COLSxROWS", value_parser = parse_board, required_unless_present_any = ["from", "sequence"], conflicts_with = "sequence")]
    pub board: Option<(i32, i32)>,
    /// Side of one square of the board, mm (scales the board's poses; fx, fy, cx, cy and the
    /// distortion do not depend on it).
    #[arg(
        long,
        value_name = "MM",
        default_value_t = 25.0,
        conflicts_with = "sequence"
    )]
    pub square_mm: f64,
    /// Also fit the radial coefficient k3 (default: k3 = 0; wide-angle lenses may need it, with
    /// few views it overfits).
    #[arg(long, conflicts_with = "sequence")]
    pub k3: bool,
    /// Convert this OpenCV FileStorage, ROS camera_info or Kalibr camchain YAML instead of
    /// calibrating from photos.
    #[arg(long, value_name = "FILE")]
    pub from: Option<PathBuf>,
    /// With --from a Kalibr camchain: the camera taken (default cam0).
    #[arg(long, value_name = "camN", requires = "from")]
    pub cam: Option<String>,
    /// With --from a file that does not state its image size: the size, WIDTHxHEIGHT px.
    #[arg(long, value_name = "WxH", value_parser = parse_size, requires = "from")]
    pub size: Option<(u32, u32)>,
    /// Instead of a checkerboard: a recorded sequence of a forward or oblique camera on a vehicle
    /// that moves over a flat floor at a constant height and turns (a crawler; a vehicle
    /// holding its depth and attitude): the focal length from the floor's motion, which is
    /// rigid only with the right one (`vouch eval --focal auto`'s fit, docs/underwater.md). The
    /// frames are DIR/images or DIR, in name order. The principal point is taken at the centre
    /// and no distortion is fitted; a sequence that does not turn, or whose floor motion is not
    /// rigid, is refused with the reason.
    #[arg(long, value_name = "DIR", conflicts_with = "from")]
    pub sequence: Option<PathBuf>,
    /// With --sequence: the field of view to start from, degrees (horizontal).
    #[arg(long, default_value_t = 80.0, requires = "sequence")]
    pub hfov_deg: f64,
    /// With --sequence: the width the frames are processed at, px (0 = full size).
    #[arg(long, default_value_t = 640, requires = "sequence")]
    pub width_px: u32,
    /// Write the TOML here (default: standard output, unless --json).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Print the result as JSON on standard output (the TOML is in it as "toml").
    #[arg(long)]
    pub json: bool,
}

fn parse_pair(s: &str) -> Option<(i64, i64)> {
    let (a, b) = s.split_once(['x', 'X', '×'])?;
    Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
}

fn parse_board(s: &str) -> Result<(i32, i32), String> {
    match parse_pair(s) {
        Some((c, r)) if (2..=100).contains(&c) && (2..=100).contains(&r) => {
            Ok((c as i32, r as i32))
        }
        _ => Err(format!(
            "{s:?}: expected the inner corners as COLSxROWS, each 2 to 100 (e.g. 9x6)"
        )),
    }
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    match parse_pair(s) {
        Some((w, h)) if (1..=16_384).contains(&w) && (1..=16_384).contains(&h) => {
            Ok((w as u32, h as u32))
        }
        _ => Err(format!(
            "{s:?}: expected WIDTHxHEIGHT in px (e.g. 1280x720)"
        )),
    }
}

fn cv_err(what: &str, e: &opencv::Error) -> CliError {
    CliError::failed(format!("{what}: OpenCV: {e}"))
}

/// A parameter and its standard deviation (None: not known).
#[derive(Clone, Copy, Debug)]
struct Param {
    value: f64,
    sigma: Option<f64>,
}

/// What goes into the TOML and the JSON, from photos or from a file.
struct Outcome {
    size: (u32, u32),
    fx: Param,
    fy: Param,
    cx: Param,
    cy: Param,
    /// k1, k2, p1, p2[, k3 …] with σ.
    dist: Vec<Param>,
    /// Where the numbers came from, one line each (TOML comments).
    origin: Vec<String>,
    warnings: Vec<String>,
    /// What the σ are (TOML comments above `[uncertainty]`); empty: OpenCV's Jacobian estimate.
    sigma_note: Vec<String>,
}

impl Outcome {
    fn focal(&self) -> f64 {
        0.5 * (self.fx.value + self.fy.value)
    }

    /// σ of the mean focal length: fx and fy are estimated from the same corners and nearly
    /// fully correlated, so (σ_fx + σ_fy)/2 (the correlation-1 bound) is taken.
    fn sigma_focal(&self) -> Option<f64> {
        Some(0.5 * (self.fx.sigma? + self.fy.sigma?))
    }

    /// The relative standard uncertainty of vouch's one focal length: σ_f and, for the one
    /// focal length standing for fx and fy, their half-difference, in quadrature.
    fn u_focal_rel(&self) -> Option<f64> {
        let half_diff = 0.5 * (self.fx.value - self.fy.value);
        Some(self.sigma_focal()?.hypot(half_diff) / self.focal())
    }

    fn u_principal_px(&self) -> Option<f64> {
        Some(self.cx.sigma?.max(self.cy.sigma?))
    }

    fn toml(&self) -> String {
        let mut s = String::new();
        for l in &self.origin {
            let _ = writeln!(s, "# {l}");
        }
        for w in &self.warnings {
            let _ = writeln!(s, "# WARNING: {w}");
        }
        let pm = |p: &Param| match p.sigma {
            Some(sg) => format!("{:.3} ± {sg:.3} px (1σ)", p.value),
            None => format!("{:.3} px (σ unknown)", p.value),
        };
        let _ = writeln!(s, "[camera]");
        let _ = writeln!(s, "width_px = {}", self.size.0);
        let _ = writeln!(s, "height_px = {}", self.size.1);
        let _ = writeln!(s, "# fx = {}, fy = {}", pm(&self.fx), pm(&self.fy));
        let _ = writeln!(
            s,
            "# vouch's camera has one focal length: the mean of fx and fy"
        );
        let _ = writeln!(s, "focal_px = {:.3}", self.focal());
        let _ = writeln!(s, "cx_px = {:.3}  # {}", self.cx.value, pm(&self.cx));
        let _ = writeln!(s, "cy_px = {:.3}  # {}", self.cy.value, pm(&self.cy));
        let names = ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"];
        let dist_note: Vec<String> = self
            .dist
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let n = names.get(i).copied().unwrap_or("d");
                match p.sigma {
                    Some(sg) if sg == 0.0 && n == "k3" => format!("{n} fixed at 0"),
                    Some(sg) => format!("{n} {:.6} ± {sg:.6}", p.value),
                    None => format!("{n} {:.6}", p.value),
                }
            })
            .collect();
        if !dist_note.is_empty() {
            let _ = writeln!(s, "# OpenCV order: {}", dist_note.join(", "));
        }
        let dist: Vec<String> = self
            .dist
            .iter()
            .map(|p| format!("{:.8}", p.value))
            .collect();
        let _ = writeln!(s, "distortion = [{}]", dist.join(", "));
        let _ = writeln!(s);
        match (
            self.u_focal_rel(),
            self.u_principal_px(),
            self.sigma_focal(),
        ) {
            (Some(uf), Some(up), Some(sf)) => {
                let _ = writeln!(s, "[uncertainty]");
                if self.sigma_note.is_empty() {
                    let _ = writeln!(
                        s,
                        "# the calibration's own σ (OpenCV's Jacobian estimate: it assumes the model is right and\n\
                         # the corner noise is what the residuals show; a lower bound, see docs/calibration.md)"
                    );
                }
                for l in &self.sigma_note {
                    let _ = writeln!(s, "# {l}");
                }
                let _ = writeln!(
                    s,
                    "# u_focal_rel = hypot(σ_f = {sf:.3} px, (fx − fy)/2 = {:.3} px) / {:.3} px",
                    0.5 * (self.fx.value - self.fy.value),
                    self.focal()
                );
                let _ = writeln!(s, "u_focal_rel = {uf:.3e}");
                let _ = writeln!(s, "# u_principal_px = max(σ_cx, σ_cy)");
                let _ = writeln!(s, "u_principal_px = {up:.3}");
            }
            _ => {
                let d = UncertaintyConfig::default();
                let _ = writeln!(
                    s,
                    "# [uncertainty]: the file states no σ of its parameters, so vouch's defaults stay\n\
                     # (u_focal_rel = {}, u_principal_px = {}); `vouch calibrate --images` measures them",
                    d.u_focal_rel, d.u_principal_px
                );
            }
        }
        s
    }

    fn json(&self) -> serde_json::Value {
        let p = |p: &Param| json!({"value": p.value, "sigma": p.sigma});
        json!({
            "image_size": [self.size.0, self.size.1],
            "fx": p(&self.fx), "fy": p(&self.fy), "cx": p(&self.cx), "cy": p(&self.cy),
            "distortion": self.dist.iter().map(p).collect::<Vec<_>>(),
            "focal_px": self.focal(),
            "sigma_focal_px": self.sigma_focal(),
            "u_focal_rel": self.u_focal_rel(),
            "u_principal_px": self.u_principal_px(),
            "warnings": self.warnings,
            "toml": self.toml(),
        })
    }
}

/// # Errors
/// Bad arguments, a missing folder or file, too few boards found, an OpenCV failure.
pub fn run(a: &CalibrateArgs) -> Result<(), CliError> {
    let (res, mut extra) = match (&a.from, &a.images, &a.sequence) {
        (Some(f), _, _) => (from_file(a, f)?, json!({})),
        (None, _, Some(dir)) => from_sequence(a, dir)?,
        (None, Some(dir), None) => from_images(a, dir)?,
        (None, None, None) => {
            return Err(CliError::usage(
                "give --images DIR, --from FILE or --sequence DIR",
            ))
        }
    };
    let toml = res.toml();
    if let Some(out) = &a.out {
        std::fs::write(out, &toml)
            .map_err(|e| CliError::failed(format!("--out {}: {e}", out.display())))?;
        eprintln!("calibrate: wrote {}", out.display());
    }
    if a.json {
        let mut v = res.json();
        if let (Some(o), Some(e)) = (v.as_object_mut(), extra.as_object_mut()) {
            o.append(e);
        }
        println!("{v}");
    } else if a.out.is_none() {
        print!("{toml}");
    }
    Ok(())
}

/// `--sequence`: the focal length from a sequence's floor motion.
fn from_sequence(a: &CalibrateArgs, dir: &Path) -> Result<(Outcome, serde_json::Value), CliError> {
    use crate::eval::sequence as seq;
    let fail =
        |e: &dyn std::fmt::Display| CliError::failed(format!("--sequence {}: {e}", dir.display()));
    let ds = crate::eval::dataset::Dataset::frames(dir).map_err(|e| fail(&e))?;
    let n = ds.images.len();
    let p = seq::prepare_dataset(ds, a.width_px, a.hfov_deg).map_err(|e| fail(&e))?;
    let s = seq::SequenceSettings {
        detector: crate::frontend::DetectorKind::Mef,
        ransac_threshold_px: 1.0,
        robust: crate::frontend::solvers::RobustKind::Usac,
        motion: crate::config::MotionModel::Floor,
        scale: seq::EvalScale::Truth,
        camera_tilt_deg: None,
        u_focal_rel: 0.15,
        step_noise: crate::config::StepNoise::Residuals,
        preprocess: false,
        unobserved_speed_m_s: 0.0,
    };
    let mut cfg = seq::sequence_config(&p, &s, None);
    // a user's frames carry no SUBVO time stamp to mask
    cfg.essential.mask_rect = None;
    eprintln!(
        "calibrate: {n} frames of {} at {}×{} (MEF corners tracked by KLT), starting from a {}° field of view…",
        dir.display(),
        p.intrinsics.width_px,
        p.intrinsics.height_px,
        a.hfov_deg
    );
    let sc = seq::self_calibrate(&p, &cfg, None, s.u_focal_rel).map_err(|e| fail(&e))?;
    let fit = match (sc.fit, sc.refused) {
        (Some(f), None) => f,
        (f, why) => {
            let est = f.map_or(String::new(), |f| {
                format!(
                    " (the fit says {:.0} px at {} px wide)",
                    f.focal_px, p.intrinsics.width_px
                )
            });
            return Err(fail(&format!(
                "the focal length is not found from this sequence{est}: {}",
                why.unwrap_or_default()
            )));
        }
    };
    let scale = p.scale_px;
    let (w, h) = (
        (f64::from(p.intrinsics.width_px) / scale).round() as u32,
        (f64::from(p.intrinsics.height_px) / scale).round() as u32,
    );
    let f = fit.focal_px / scale;
    let u_pp = seq::NOMINAL_PRINCIPAL_U_REL * f64::from(w);
    let focal = Param {
        value: f,
        sigma: Some(f * fit.u_rel),
    };
    let centre = |v: u32| Param {
        value: f64::from(v) / 2.0,
        sigma: Some(u_pp),
    };
    eprintln!(
        "calibrate: focal length {f:.1} px ± {:.1} px (1σ; HFOV {:.1}°) from {} pairs turning {:.0}° in all; floor motion {:.2} px RMS against {:.2} px for each pair's own homography",
        f * fit.u_rel,
        crate::core::Intrinsics::hfov_deg_of(f, w),
        fit.pairs,
        fit.turned_deg,
        fit.rms_px,
        fit.homography_rms_px
    );
    let res = Outcome {
        size: (w, h),
        fx: focal,
        fy: focal,
        cx: centre(w),
        cy: centre(h),
        dist: Vec::new(),
        origin: vec![
            format!(
                "vouch camera calibration by `vouch calibrate --sequence {}`: the focal length that makes the floor's motion rigid",
                dir.display()
            ),
            format!(
                "{} of {n} frames' pairs, turning {:.0}° in all, processed at {} px wide; the principal point is the image centre (not estimated), no distortion fitted",
                fit.pairs, fit.turned_deg, p.intrinsics.width_px
            ),
        ],
        warnings: Vec::new(),
        sigma_note: vec![
            format!(
                "u_focal_rel: the fit's (the larger of the residuals' {:.2} % and a block jackknife's {:.2} %, with the principal point's {:.2} % in quadrature)",
                100.0 * fit.u_rel_residuals,
                100.0 * fit.u_rel_jackknife,
                100.0 * fit.u_rel_principal
            ),
            format!(
                "u_principal_px: assumed, {} % of the width (a lens centred on its sensor to about that)",
                100.0 * seq::NOMINAL_PRINCIPAL_U_REL
            ),
        ],
    };
    // the fit at the processing size (the TOML has it at full size)
    let mut fitted = seq::fit_json(&fit, p.intrinsics.width_px, true);
    fitted["frames"] = json!(n);
    let extra = json!({ "sequence": fitted });
    Ok((res, extra))
}

fn from_file(a: &CalibrateArgs, path: &Path) -> Result<Outcome, CliError> {
    let c: CameraCalibration = crate::calib::read_with(
        path,
        &ReadOptions {
            camera: a.cam.clone(),
            size: a.size,
        },
    )
    .map_err(|e| CliError::failed(e.to_string()))?;
    let un = |value| Param { value, sigma: None };
    let what = match (c.format, &c.camera) {
        (CalibFormat::Kalibr, Some(cam)) => format!("{} ({cam})", c.format.describe()),
        _ => c.format.describe().to_string(),
    };
    eprintln!(
        "calibrate: {} read as {what}: fx {:.3}, fy {:.3}, cx {:.3}, cy {:.3} px, {}×{}",
        path.display(),
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        c.size.0,
        c.size.1
    );
    Ok(Outcome {
        size: c.size,
        fx: un(c.fx),
        fy: un(c.fy),
        cx: un(c.cx),
        cy: un(c.cy),
        dist: c.distortion.iter().map(|d| un(*d)).collect(),
        origin: vec![
            format!(
                "vouch camera calibration converted by `vouch calibrate --from` from {} ({what})",
                path.display()
            ),
            "(or, instead of these keys: [camera] calibration = \"<that file>\")".into(),
        ],
        warnings: Vec::new(),
        sigma_note: Vec::new(),
    })
}

/// Half the side of cornerSubPix's search window: below the smallest spacing of neighbouring
/// corners in the image, so that the window holds only the two edges through its corner.
fn subpix_half_window(corners: &Vector<Point2f>, board: (i32, i32)) -> i32 {
    let (cols, rows) = (board.0 as usize, board.1 as usize);
    let pts: Vec<Point2f> = corners.to_vec();
    let mut dmin = f32::INFINITY;
    for r in 0..rows {
        for c in 0..cols {
            let i = r * cols + c;
            let (Some(p), right, down) = (
                pts.get(i),
                (c + 1 < cols).then(|| pts.get(i + 1)).flatten(),
                (r + 1 < rows).then(|| pts.get(i + cols)).flatten(),
            ) else {
                continue;
            };
            for q in [right, down].into_iter().flatten() {
                dmin = dmin.min(((p.x - q.x).powi(2) + (p.y - q.y).powi(2)).sqrt());
            }
        }
    }
    if dmin.is_finite() {
        ((0.4 * dmin).round() as i32).clamp(2, 11)
    } else {
        5
    }
}

/// What the search of the photos found.
struct Found {
    /// The files with the board, and its corners in each.
    names: Vec<String>,
    views: Vector<Vector<Point2f>>,
    /// The files left out, and why.
    rejected: Vec<(String, String)>,
    /// The size of the first readable image.
    size: Option<(i32, i32)>,
}

fn find_boards(board: (i32, i32), files: &[PathBuf]) -> Result<Found, CliError> {
    let mut names = Vec::new();
    let mut views = Vector::<Vector<Point2f>>::new();
    let mut rejected = Vec::new();
    let mut size: Option<(i32, i32)> = None;
    let pattern = Size::new(board.0, board.1);
    let crit = TermCriteria::new(
        opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS,
        50,
        1e-3,
    )
    .map_err(|e| cv_err("cornerSubPix criteria", &e))?;
    for (i, f) in files.iter().enumerate() {
        let name = f
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| f.display().to_string());
        let progress = format!("calibrate: [{}/{}] {name}", i + 1, files.len());
        let gray = match vouch_hal::image::read(f, imgcodecs::IMREAD_GRAYSCALE) {
            Ok(m) => m,
            Err(e) => {
                eprintln!("{progress}: unreadable ({e})");
                rejected.push((name, format!("unreadable: {e}")));
                continue;
            }
        };
        let this = (gray.cols(), gray.rows());
        match size {
            Some(s) if s != this => {
                let why = format!(
                    "{}×{} px, not the {}×{} of the first image",
                    this.0, this.1, s.0, s.1
                );
                eprintln!("{progress}: {why}");
                rejected.push((name, why));
                continue;
            }
            _ => size = Some(this),
        }
        let mut corners = Vector::<Point2f>::new();
        let found = find_board(&gray, pattern, &mut corners)
            .map_err(|e| cv_err(&format!("findChessboardCorners on {name}"), &e))?;
        if !found || corners.len() != (board.0 * board.1) as usize {
            let why = format!(
                "the {}x{} inner corners of the board were not found",
                board.0, board.1
            );
            eprintln!("{progress}: {why}");
            rejected.push((name, why));
            continue;
        }
        let half = subpix_half_window(&corners, board);
        imgproc::corner_sub_pix(
            &gray,
            &mut corners,
            Size::new(half, half),
            Size::new(-1, -1),
            crit,
        )
        .map_err(|e| cv_err(&format!("cornerSubPix on {name}"), &e))?;
        eprintln!(
            "{progress}: board found (subpixel window {0}×{0} px)",
            2 * half + 1
        );
        names.push(name);
        views.push(corners);
    }
    Ok(Found {
        names,
        views,
        rejected,
        size,
    })
}

/// Widest image the board is searched in, px: larger photos are searched scaled down (OpenCV
/// 4.6's search over a full 1280×720 photo takes about a minute when the board is not there,
/// e.g. a wrong `--board`), and the corners found are refined at full resolution.
pub const SEARCH_WIDTH_PX: i32 = 960;

/// The board's inner corners in `gray` (full-resolution pixel coordinates, before the sub-pixel
/// refinement).
fn find_board(gray: &Mat, pattern: Size, corners: &mut Vector<Point2f>) -> opencv::Result<bool> {
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE;
    if gray.cols() <= SEARCH_WIDTH_PX {
        return calib3d::find_chessboard_corners(gray, pattern, corners, flags);
    }
    let s = f64::from(SEARCH_WIDTH_PX) / f64::from(gray.cols());
    let mut small = Mat::default();
    imgproc::resize(gray, &mut small, Size::new(0, 0), s, s, imgproc::INTER_AREA)?;
    let found = calib3d::find_chessboard_corners(&small, pattern, corners, flags)?;
    // back to full resolution (pixel centres: x_full + 0.5 = (x_small + 0.5) / s)
    let back: Vector<Point2f> = corners
        .iter()
        .map(|p| {
            Point2f::new(
                ((f64::from(p.x) + 0.5) / s - 0.5) as f32,
                ((f64::from(p.y) + 0.5) / s - 0.5) as f32,
            )
        })
        .collect();
    *corners = back;
    Ok(found)
}

fn from_images(a: &CalibrateArgs, dir: &Path) -> Result<(Outcome, serde_json::Value), CliError> {
    let board = a
        .board
        .ok_or_else(|| CliError::usage("--images needs --board COLSxROWS (the inner corners)"))?;
    if !(a.square_mm.is_finite() && a.square_mm > 0.0 && a.square_mm <= 10_000.0) {
        return Err(CliError::usage(format!(
            "--square-mm {}: the side of a square must be a positive number of mm (at most 10 000)",
            a.square_mm
        )));
    }
    if !dir.is_dir() {
        return Err(CliError::usage(format!(
            "--images {}: no such folder",
            dir.display()
        )));
    }
    let files = vouch_hal::image::files_ending(dir, &IMAGE_ENDINGS)
        .map_err(|e| CliError::failed(format!("--images {}: {e}", dir.display())))?;
    if files.is_empty() {
        return Err(CliError::failed(format!(
            "--images {}: no images ({}) in the folder",
            dir.display(),
            IMAGE_ENDINGS.join(", ")
        )));
    }
    let Found {
        names,
        views,
        rejected,
        size,
    } = find_boards(board, &files)?;
    if views.len() < MIN_VIEWS {
        let mut why: Vec<String> = rejected
            .iter()
            .take(10)
            .map(|(f, w)| format!("{f}: {w}"))
            .collect();
        if rejected.len() > 10 {
            why.push(format!("… and {} more", rejected.len() - 10));
        }
        return Err(CliError::failed(format!(
            "the {}x{} board was found in {} of {} images in {}: at least {MIN_VIEWS} views are needed{}{}",
            board.0,
            board.1,
            views.len(),
            files.len(),
            dir.display(),
            if why.is_empty() { "" } else { " (" },
            if why.is_empty() { String::new() } else { why.join("; ") + ")" },
        )));
    }
    let (w, h) = size.unwrap_or((0, 0));
    // the board's corners in its own plane, row by row as findChessboardCorners orders them
    let s = a.square_mm as f32;
    let plane: Vector<Point3f> = (0..board.1)
        .flat_map(|r| (0..board.0).map(move |c| Point3f::new(c as f32 * s, r as f32 * s, 0.0)))
        .collect();
    let objects: Vector<Vector<Point3f>> = (0..views.len()).map(|_| plane.clone()).collect();
    let mut k = Mat::default();
    let mut d = Mat::default();
    let (mut rvecs, mut tvecs) = (Vector::<Mat>::new(), Vector::<Mat>::new());
    let (mut sd_intr, mut sd_extr, mut per_view) = (Mat::default(), Mat::default(), Mat::default());
    let flags = if a.k3 { 0 } else { calib3d::CALIB_FIX_K3 };
    let crit = TermCriteria::new(
        opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS,
        100,
        f64::EPSILON,
    )
    .map_err(|e| cv_err("calibrateCamera criteria", &e))?;
    let rms = calib3d::calibrate_camera_extended(
        &objects,
        &views,
        Size::new(w, h),
        &mut k,
        &mut d,
        &mut rvecs,
        &mut tvecs,
        &mut sd_intr,
        &mut sd_extr,
        &mut per_view,
        flags,
        crit,
    )
    .map_err(|e| cv_err("calibrateCamera", &e))?;
    let at = |m: &Mat, i: i32, what: &str| -> Result<f64, CliError> {
        m.at::<f64>(i)
            .copied()
            .map_err(|e| cv_err(&format!("calibrateCamera's {what}[{i}]"), &e))
    };
    let kk = |r: i32, c: i32| -> Result<f64, CliError> {
        k.at_2d::<f64>(r, c)
            .copied()
            .map_err(|e| cv_err("calibrateCamera's camera matrix", &e))
    };
    // stdDeviationsIntrinsics: fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6, s1–s4, τx, τy
    let sd = |i: i32| at(&sd_intr, i, "stdDeviationsIntrinsics");
    let par = |v: f64, i: i32| -> Result<Param, CliError> {
        Ok(Param {
            value: v,
            sigma: Some(sd(i)?),
        })
    };
    let n_dist = 5.min(d.total() as i32);
    let mut dist = Vec::new();
    for i in 0..n_dist {
        dist.push(par(at(&d, i, "distortion")?, 4 + i)?);
    }
    let mut views_rms: Vec<(String, f64)> = Vec::new();
    for (i, n) in names.iter().enumerate() {
        views_rms.push((n.clone(), at(&per_view, i as i32, "perViewErrors")?));
    }
    let res = Outcome {
        size: (w as u32, h as u32),
        fx: par(kk(0, 0)?, 0)?,
        fy: par(kk(1, 1)?, 1)?,
        cx: par(kk(0, 2)?, 2)?,
        cy: par(kk(1, 2)?, 3)?,
        dist,
        origin: vec![
            format!(
                "vouch camera calibration by `vouch calibrate --images {} --board {}x{} --square-mm {}{}`",
                dir.display(),
                board.0,
                board.1,
                a.square_mm,
                if a.k3 { " --k3" } else { "" }
            ),
            format!(
                "{} of {} images used ({} corners), RMS reprojection error {rms:.4} px; OpenCV calibrateCamera{}",
                names.len(),
                files.len(),
                names.len() * (board.0 * board.1) as usize,
                if a.k3 { "" } else { ", k3 fixed at 0" }
            ),
        ],
        warnings: Vec::new(),
        sigma_note: Vec::new(),
    };
    let warnings = crate::calib::plausibility(
        &[
            [res.fx.value, 0.0, res.cx.value],
            [0.0, res.fy.value, res.cy.value],
            [0.0, 0.0, 1.0],
        ],
        &res.dist.iter().map(|p| p.value).collect::<Vec<_>>(),
        res.size.0,
        res.size.1,
    );
    let res = Outcome { warnings, ..res };
    let mut worst = views_rms.clone();
    worst.sort_by(|x, y| y.1.total_cmp(&x.1));
    worst.truncate(3);
    // the summary, on standard error
    eprintln!(
        "calibrate: {} of {} images used, {} rejected",
        names.len(),
        files.len(),
        rejected.len()
    );
    for (f, why) in &rejected {
        eprintln!("  rejected {f}: {why}");
    }
    eprintln!(
        "calibrate: RMS reprojection error {rms:.4} px over {} corners",
        names.len() * (board.0 * board.1) as usize
    );
    let names_p = ["fx", "fy", "cx", "cy"];
    for (n, p) in names_p.iter().zip([&res.fx, &res.fy, &res.cx, &res.cy]) {
        eprintln!(
            "  {n} = {:.3} ± {:.3} px",
            p.value,
            p.sigma.unwrap_or(f64::NAN)
        );
    }
    let dnames = ["k1", "k2", "p1", "p2", "k3"];
    for (n, p) in dnames.iter().zip(&res.dist) {
        if *n == "k3" && !a.k3 {
            eprintln!("  k3 = 0 (fixed; --k3 fits it)");
        } else {
            eprintln!(
                "  {n} = {:.6} ± {:.6}",
                p.value,
                p.sigma.unwrap_or(f64::NAN)
            );
        }
    }
    eprintln!(
        "calibrate: worst views (RMS px): {}",
        worst
            .iter()
            .map(|(f, e)| format!("{f} {e:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for w in &res.warnings {
        eprintln!("calibrate: WARNING: {w}");
    }
    eprintln!(
        "calibrate: ± are OpenCV's 1σ from the fit's Jacobian: they assume the model is right and the \
         corner noise is what the residuals show, so they are lower bounds (docs/calibration.md)"
    );
    let extra = json!({
        "images": files.len(),
        "used": names,
        "rejected": rejected.iter().map(|(f, w)| json!({"file": f, "reason": w})).collect::<Vec<_>>(),
        "board": [board.0, board.1],
        "square_mm": a.square_mm,
        "k3_fitted": a.k3,
        "rms_px": rms,
        "per_view_rms_px": views_rms.iter().map(|(f, e)| json!({"file": f, "rms_px": e})).collect::<Vec<_>>(),
        "worst_views": worst.iter().map(|(f, e)| json!({"file": f, "rms_px": e})).collect::<Vec<_>>(),
        "sigma_note": "OpenCV's Jacobian-based standard deviations: they assume the model is right and the corner noise is what the residuals show (lower bounds)",
    });
    Ok((res, extra))
}
