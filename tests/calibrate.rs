//! `vouch calibrate` on checkerboard photos rendered with a known camera: the focal length must
//! come back within its stated σ (coverage factor 2), with a σ small enough to mean something;
//! the TOML it writes must load as a vouch configuration; and the error paths are clear.
//!
//! The photos are rendered exactly rather than with `warp_perspective`: every pixel is the mean
//! of 4 × 4 samples, each traced back through the lens (k1 barrel distortion, inverted by fixed
//! point iteration) and the homography K [r1 r2 t] onto the board plane. That is a box-filtered
//! image with OpenCV's pixel-centre convention (pixel (i, j) centred on (i, j)), so neither
//! interpolation blur nor a half-pixel offset sits in the corners; the only error put in is the
//! seeded Gaussian noise.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use vouch_sim::rng::SplitMix64;

const W: usize = 1280;
const H: usize = 720;
const F: f64 = 1000.0;
const CX: f64 = 640.0;
const CY: f64 = 360.0;
/// Mild barrel distortion of the rendering lens.
const K1: f64 = -0.05;
/// Inner corners, columns × rows, and the side of a square, mm.
const COLS: i32 = 9;
const ROWS: i32 = 6;
const SQ_MM: f64 = 25.0;
const VIEWS: usize = 15;
/// Sensor noise σ, grey levels (black 40, white 210).
const NOISE: f64 = 2.0;

fn vouch() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vouch"))
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vouch-calibrate-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

/// The board's grey at board-plane point (x, y) mm: squares from (−1, −1) to (COLS, ROWS)
/// squares (so the inner corners are at 0…COLS−1, 0…ROWS−1), a white margin of one square,
/// a mid-grey wall around.
fn board_grey(x: f64, y: f64) -> f64 {
    let (i, j) = ((x / SQ_MM).floor() as i64, (y / SQ_MM).floor() as i64);
    let inside = |a: i64, lo: i64, hi: i64| (lo..=hi).contains(&a);
    if inside(i, -1, i64::from(COLS) - 1) && inside(j, -1, i64::from(ROWS) - 1) {
        if (i + j).rem_euclid(2) == 0 {
            40.0
        } else {
            210.0
        }
    } else if inside(i, -2, i64::from(COLS)) && inside(j, -2, i64::from(ROWS)) {
        210.0
    } else {
        120.0
    }
}

/// Normalised undistorted coordinates of the distorted ones (k1 only).
fn undistort(xd: f64, yd: f64) -> (f64, f64) {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..12 {
        let s = 1.0 + K1 * (x * x + y * y);
        x = xd / s;
        y = yd / s;
    }
    (x, y)
}

fn project(r: &Rotation3<f64>, t: &Vector3<f64>, x: f64, y: f64) -> Option<(f64, f64)> {
    let p = r * Vector3::new(x, y, 0.0) + t;
    if p.z <= 1.0 {
        return None;
    }
    let (xn, yn) = (p.x / p.z, p.y / p.z);
    let s = 1.0 + K1 * (xn * xn + yn * yn);
    Some((F * xn * s + CX, F * yn * s + CY))
}

/// Renders the board seen from pose (r, t) (board frame to camera frame), noise seeded.
fn render(r: &Rotation3<f64>, t: &Vector3<f64>, seed: u64) -> Vec<u8> {
    let rm = r.matrix();
    let m = Matrix3::from_columns(&[rm.column(0).into_owned(), rm.column(1).into_owned(), *t]);
    let inv = m.try_inverse().expect("pose sees the board's plane");
    const N: usize = 4;
    let mut img = vec![0u8; W * H];
    img.par_chunks_mut(W).enumerate().for_each(|(row, line)| {
        let mut rng = SplitMix64::new(seed.wrapping_mul(1_000_003).wrapping_add(row as u64));
        for (col, px) in line.iter_mut().enumerate() {
            let mut sum = 0.0;
            for a in 0..N {
                for b in 0..N {
                    let u = col as f64 - 0.5 + (b as f64 + 0.5) / N as f64;
                    let v = row as f64 - 0.5 + (a as f64 + 0.5) / N as f64;
                    let (x, y) = undistort((u - CX) / F, (v - CY) / F);
                    let g = inv * Vector3::new(x, y, 1.0);
                    sum += if g.z > 0.0 {
                        board_grey(g.x / g.z, g.y / g.z)
                    } else {
                        120.0
                    };
                }
            }
            let v = sum / (N * N) as f64 + NOISE * rng.normal();
            *px = v.round().clamp(0.0, 255.0) as u8;
        }
    });
    img
}

fn write_png(path: &Path, img: &[u8]) {
    use opencv::prelude::*;
    let mut m = opencv::core::Mat::new_rows_cols_with_default(
        H as i32,
        W as i32,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(0.0),
    )
    .expect("mat");
    m.data_bytes_mut().expect("bytes").copy_from_slice(img);
    opencv::imgcodecs::imwrite_def(path.to_str().expect("utf8"), &m).expect("png");
}

/// Seeded poses: tilt 10–40° about a random axis in the board plane, roll ±25°, 450–850 mm
/// away, the board's centre anywhere in the middle 40 % of the frame; only poses that show the
/// whole board with its margin are kept.
fn poses() -> Vec<(Rotation3<f64>, Vector3<f64>)> {
    let mut rng = SplitMix64::new(2024);
    let centre = Vector3::new(
        f64::from(COLS - 1) * SQ_MM / 2.0,
        f64::from(ROWS - 1) * SQ_MM / 2.0,
        0.0,
    );
    let mut out = Vec::new();
    while out.len() < VIEWS {
        let tilt = rng.range(10.0, 40.0).to_radians();
        let phi = rng.range(0.0, std::f64::consts::TAU);
        let roll = rng.range(-25.0, 25.0).to_radians();
        let axis = Unit::new_normalize(Vector3::new(phi.cos(), phi.sin(), 0.0));
        let r =
            Rotation3::from_axis_angle(&axis, tilt) * Rotation3::from_euler_angles(0.0, 0.0, roll);
        let z = rng.range(450.0, 850.0);
        let u = rng.range(0.3, 0.7) * W as f64;
        let v = rng.range(0.3, 0.7) * H as f64;
        let target = Vector3::new((u - CX) * z / F, (v - CY) * z / F, z);
        let t = target - r * centre;
        let (x0, y0) = (-2.0 * SQ_MM, -2.0 * SQ_MM);
        let (x1, y1) = (f64::from(COLS + 1) * SQ_MM, f64::from(ROWS + 1) * SQ_MM);
        let ok = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
            .iter()
            .all(|&(x, y)| {
                project(&r, &t, x, y).is_some_and(|(pu, pv)| {
                    (8.0..W as f64 - 8.0).contains(&pu) && (8.0..H as f64 - 8.0).contains(&pv)
                })
            });
        if ok {
            out.push((r, t));
        }
    }
    out
}

/// The rendered photos, once for all the tests of this file.
fn photos() -> &'static Vec<Vec<u8>> {
    static P: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    P.get_or_init(|| {
        poses()
            .iter()
            .enumerate()
            .map(|(i, (r, t))| render(r, t, 7 + i as u64))
            .collect()
    })
}

fn run(args: &[&str]) -> Output {
    vouch()
        .arg("calibrate")
        .args(args)
        .output()
        .expect("run vouch")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn recovers_a_known_camera_within_its_sigma() {
    let dir = tmpdir("known");
    let imgs = dir.join("photos");
    std::fs::create_dir_all(&imgs).expect("dir");
    for (i, p) in photos().iter().enumerate() {
        write_png(&imgs.join(format!("view{i:02}.png")), p);
    }
    let toml = dir.join("camera.toml");
    let out = run(&[
        "--images",
        imgs.to_str().expect("utf8"),
        "--board",
        "9x6",
        "--square-mm",
        "25",
        "--json",
        "--out",
        toml.to_str().expect("utf8"),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("json");
    assert_eq!(v["used"].as_array().map(Vec::len), Some(VIEWS), "{v}");
    let get = |k: &str| {
        (
            v[k]["value"].as_f64().expect("value"),
            v[k]["sigma"].as_f64().expect("sigma"),
        )
    };
    let ((fx, sfx), (fy, sfy), (cx, scx), (cy, scy)) = (get("fx"), get("fy"), get("cx"), get("cy"));
    let f = v["focal_px"].as_f64().expect("focal");
    let sf = v["sigma_focal_px"].as_f64().expect("σ_f");
    let rms = v["rms_px"].as_f64().expect("rms");
    let k1 = v["distortion"][0]["value"].as_f64().expect("k1");
    let sk1 = v["distortion"][0]["sigma"].as_f64().expect("σ k1");
    eprintln!(
        "true f {F}: fx {fx:.3} ± {sfx:.3} ({:+.2} σ), fy {fy:.3} ± {sfy:.3} ({:+.2} σ), mean {f:.3} ± {sf:.3} ({:+.2} σ); \
         cx {cx:.3} ± {scx:.3} ({:+.2} σ), cy {cy:.3} ± {scy:.3} ({:+.2} σ); k1 {k1:.5} ± {sk1:.5} (true {K1}); RMS {rms:.4} px",
        (fx - F) / sfx,
        (fy - F) / sfy,
        (f - F) / sf,
        (cx - CX) / scx,
        (cy - CY) / scy,
    );
    // Measured with these seeds (15 views, noise σ 2 grey levels, RMS 0.054 px):
    // fx 1000.662 ± 0.652 px (+1.01 σ), fy 1000.764 ± 0.643 px (+1.19 σ), their mean
    // 1000.713 ± 0.648 px (+1.10 σ); cx +0.15 σ, cy +0.49 σ. Over 6 other pose/noise seeds the
    // mean focal length fell between −1.47 σ and +0.44 σ (RMS of all 7: 0.88 σ): OpenCV's σ
    // fits the spread here, where the corner noise is white and the model exact.
    for (name, est, sigma) in [("fx", fx, sfx), ("fy", fy, sfy), ("mean f", f, sf)] {
        assert!(
            sigma > 0.0 && sigma < 0.01 * F,
            "{name}: σ {sigma} px is not a useful measurement"
        );
        assert!(
            (est - F).abs() <= 2.0 * sigma,
            "{name} = {est:.3} ± {sigma:.3} px: {:.2} σ from the true {F}",
            (est - F) / sigma
        );
    }
    assert!(rms > 0.0 && rms < 0.5, "RMS reprojection error {rms} px");
    let worst = v["worst_views"].as_array().expect("worst");
    assert_eq!(worst.len(), 3);

    // the TOML loads as vouch's configuration and carries the numbers
    let text = std::fs::read_to_string(&toml).expect("toml written");
    assert!(
        text.contains("mean of fx and fy") && text.contains("max(σ_cx, σ_cy)"),
        "{text}"
    );
    let cfg = vouch::config::Config::load(&toml).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert!((cfg.focal_px().expect("focal") - f).abs() < 1e-3);
    assert_eq!(
        (cfg.camera.width_px, cfg.camera.height_px),
        (W as u32, H as u32)
    );
    assert!((cfg.camera.cx_px.expect("cx") - cx).abs() < 1e-3);
    assert_eq!(cfg.camera.distortion.len(), 5);
    assert!((cfg.camera.distortion[0] - k1).abs() < 1e-7);
    let u = &cfg.uncertainty;
    let u_rel = v["u_focal_rel"].as_f64().expect("u_focal_rel");
    assert!(
        (u.u_focal_rel - u_rel).abs() <= 1e-3 * u_rel,
        "{} vs {u_rel}",
        u.u_focal_rel
    );
    assert!(
        u.u_focal_rel >= sf / f * 0.999,
        "u_focal_rel covers σ_f / f"
    );
    assert!((u.u_principal_px - scx.max(scy)).abs() < 1e-3);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn fewer_than_five_boards_is_an_error_naming_the_count() {
    let dir = tmpdir("few");
    for (i, p) in photos().iter().take(3).enumerate() {
        write_png(&dir.join(format!("view{i}.png")), p);
    }
    let blank = vec![128u8; W * H];
    write_png(&dir.join("blank1.png"), &blank);
    write_png(&dir.join("blank2.png"), &blank);
    std::fs::write(dir.join("broken.png"), b"not a png at all").expect("write");
    let out = run(&["--images", dir.to_str().expect("utf8"), "--board", "9x6"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let e = stderr(&out);
    assert!(
        e.contains("found in 3 of 6 images") && e.contains("at least 5"),
        "{e}"
    );
    assert!(e.contains("broken.png: unreadable"), "{e}");
    assert!(e.contains("blank1.png: the 9x6 inner corners"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn empty_or_missing_folder_is_an_error() {
    let dir = tmpdir("empty");
    std::fs::write(dir.join("notes.txt"), "no images here").expect("write");
    let out = run(&["--images", dir.to_str().expect("utf8"), "--board", "9x6"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("no images"), "{}", stderr(&out));
    let out = run(&[
        "--images",
        dir.join("nope").to_str().expect("utf8"),
        "--board",
        "9x6",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("no such folder"), "{}", stderr(&out));
    let out = run(&["--images", dir.to_str().expect("utf8"), "--board", "1x6"]);
    assert_eq!(out.status.code(), Some(2), "clap refuses a 1-corner row");
    let out = run(&[]);
    assert_eq!(out.status.code(), Some(2), "--images or --from is required");
    let out = run(&["--images", dir.to_str().expect("utf8")]);
    assert_eq!(out.status.code(), Some(2), "--images needs --board");
    assert!(stderr(&out).contains("--board"), "{}", stderr(&out));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn from_file_converts_and_refuses_fisheye() {
    let dir = tmpdir("from");
    let ros = "image_width: 752\nimage_height: 480\ncamera_name: down\ncamera_matrix:\n  rows: 3\n  cols: 3\n  \
               data: [461.6, 0, 362.7, 0, 460.2, 246.0, 0, 0, 1]\ndistortion_model: plumb_bob\n\
               distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.277, 0.067, 0.0009, 0.0001, 0]\n";
    std::fs::write(dir.join("ost.yaml"), ros).expect("write");
    let out = run(&["--from", dir.join("ost.yaml").to_str().expect("utf8")]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8(out.stdout).expect("utf8");
    assert!(
        text.contains("ROS camera_info") && text.contains("defaults stay"),
        "{text}"
    );
    let toml = dir.join("camera.toml");
    std::fs::write(&toml, &text).expect("write");
    let cfg = vouch::config::Config::load(&toml).unwrap_or_else(|e| panic!("{e}\n{text}"));
    assert!((cfg.focal_px().expect("focal") - 460.9).abs() < 1e-9);
    assert_eq!(
        cfg.camera.distortion,
        vec![-0.277, 0.067, 0.0009, 0.0001, 0.0]
    );
    assert_eq!(
        cfg.uncertainty,
        vouch::config::UncertaintyConfig::default(),
        "σ unknown: the defaults stay"
    );
    std::fs::write(
        dir.join("fish.yaml"),
        ros.replace("plumb_bob", "equidistant"),
    )
    .expect("write");
    let out = run(&["--from", dir.join("fish.yaml").to_str().expect("utf8")]);
    assert_eq!(out.status.code(), Some(1));
    let e = stderr(&out);
    assert!(
        e.contains("fish.yaml") && e.contains("`distortion_model`") && e.contains("fisheye"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
