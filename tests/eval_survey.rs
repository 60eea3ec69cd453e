//! `vouch eval --dataset DIR` on a real nadir flight (`images/` + `frames.csv`): every
//! consecutive pair of `../shared/data/real/seneca_swinglet` through the ground tracker against
//! GPS; the summary's counts add up, its figures are what pairs.csv says, bad sets are refused.

use std::path::{Path, PathBuf};
use std::process::Command;

fn set() -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real/seneca_swinglet");
    assert!(
        p.join("frames.csv").is_file(),
        "{} is missing: the real-flight tests need ../shared/data",
        p.display()
    );
    p
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vouch-eval-survey-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("tmp");
    d
}

fn eval(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vouch"))
        .arg("eval")
        .args(args)
        .output()
        .expect("vouch eval")
}

/// A copy of the set's rows `rows` (images linked, not copied), `edit` applied to each row.
fn subset(
    name: &str,
    rows: std::ops::Range<usize>,
    edit: impl Fn(usize, &str) -> String,
) -> PathBuf {
    let d = tmp(name);
    let src = set();
    std::os::unix::fs::symlink(src.join("images"), d.join("images")).expect("link");
    let text = std::fs::read_to_string(src.join("frames.csv")).expect("frames.csv");
    let mut lines = text.lines();
    let mut out = vec![lines.next().expect("header").to_string()];
    out.extend(
        lines
            .skip(rows.start)
            .take(rows.len())
            .enumerate()
            .map(|(i, l)| edit(i, l)),
    );
    std::fs::write(d.join("frames.csv"), out.join("\n") + "\n").expect("write");
    d
}

#[test]
fn a_real_flight_against_gps() {
    let out = tmp("sift");
    // 30 frames: the first flight lines and a turn
    let d = subset("sift30", 0..30, |_, l| l.to_string());
    let o = eval(&[
        "--dataset",
        d.to_str().expect("path"),
        "--detector",
        "sift",
        "--json",
        "--out",
        out.to_str().expect("path"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let s = &j["summary"];
    assert_eq!(s["pairs"], 29);
    // a body-fixed camera's photo log states a fixed-wing log's sources, each with its reason
    assert_eq!(j["platform"], "fixed-wing-log", "{j}");
    let sources = j["stated_sources"].as_array().expect("stated_sources");
    assert_eq!(sources.len(), 5, "{j}");
    let yaw = sources.iter().find(|x| x["source"] == "yaw").expect("yaw");
    assert_eq!(yaw["value"], 15.0);
    assert!(sources
        .iter()
        .all(|x| x["why"].as_str().is_some_and(|w| w.len() > 20)));
    let failures: u64 = s["failures"]
        .as_object()
        .expect("failures")
        .values()
        .map(|v| v.as_u64().unwrap_or(0))
        .sum();
    assert_eq!(
        s["estimated"].as_u64().unwrap_or(0) + failures,
        29,
        "every pair is estimated or has a reason: {s}"
    );
    assert!(s["pairs_overlapping"].as_u64().unwrap_or(0) >= 15, "{s}");
    assert!(s["estimated_overlapping"].as_u64().unwrap_or(0) >= 1, "{s}");
    for k in [
        "coverage_k2",
        "nees_mean",
        "median_rel_error_pct",
        "ms_per_pair_median",
    ] {
        assert!(s[k].as_f64().is_some_and(f64::is_finite), "{k}: {s}");
    }
    // the summary is what pairs.csv says
    let csv = std::fs::read_to_string(out.join("pairs.csv")).expect("pairs.csv");
    let mut rd = csv::Reader::from_reader(csv.as_bytes());
    let hdr = rd.headers().expect("header").clone();
    let col = |n: &str| hdr.iter().position(|h| h == n).expect(n);
    let (ov, fail) = (col("overlaps"), col("failure"));
    let rows: Vec<csv::StringRecord> = rd.records().map(|r| r.expect("row")).collect();
    assert_eq!(rows.len(), 29);
    let est_ov = rows
        .iter()
        .filter(|r| &r[ov] == "true" && r[fail].is_empty())
        .count();
    assert_eq!(s["estimated_overlapping"].as_u64(), Some(est_ov as u64));
    // the GPS step of the second pair, by hand: 41.0347606,-83.3054654 → 41.0348986,-83.3052120
    let r0 = &rows[1];
    let dn: f64 = r0[col("gps_dn_m")].parse().expect("dn");
    let de: f64 = r0[col("gps_de_m")].parse().expect("de");
    assert!(
        (dn - 15.36).abs() < 0.05 && (de - 21.28).abs() < 0.05,
        "{dn} {de}"
    );
    assert!(out.join("pairs.png").is_file() && out.join("summary.json").is_file());
}

/// The set's cross-wind line and the up-wind line before it (photos 55–79): a fixed-wing crabs
/// into the wind, and this log's heading is the course over the ground (GPSTrack), so the
/// body-fixed camera looks up to ~30° away from it. With `frames_extra.csv`'s ground speeds and
/// airspeeds the wind is fitted and each photo's heading gets its crab: the steps' direction
/// against GPS comes nearer. With `--no-crab` (as without the file) the heading stays as logged,
/// with the 15° that covers an unknown crab.
#[test]
fn the_wind_s_crab_turns_the_steps_toward_gps() {
    let d = subset("crab", 55..80, |_, l| l.to_string());
    std::fs::copy(set().join("frames_extra.csv"), d.join("frames_extra.csv")).expect("extra");
    let run = |d: &Path, extra: &[&str]| -> serde_json::Value {
        let mut args = vec!["--dataset", d.to_str().expect("path"), "--json", "--out"];
        let out = d.join(format!("out{}", extra.len()));
        args.push(out.to_str().expect("path"));
        args.extend_from_slice(extra);
        let o = eval(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).expect("json")
    };
    let yaw = |j: &serde_json::Value| {
        j["stated_sources"]
            .as_array()
            .and_then(|v| v.iter().find(|x| x["source"] == "yaw"))
            .and_then(|x| x["value"].as_f64())
    };
    let (with, without) = (run(&d, &[]), run(&d, &["--no-crab"]));
    let c = &with["crab"];
    assert_eq!(c["used"], true, "{c}");
    assert_eq!(c["wind"]["samples"], 25, "{c}");
    for k in ["crab_u_median_deg", "heading_jitter_deg", "crab_min_deg"] {
        assert!(c[k].as_f64().is_some_and(f64::is_finite), "{k}: {c}");
    }
    // the cross-wind line's crab is tens of degrees
    assert!(c["crab_min_deg"].as_f64().unwrap_or(0.0) < -20.0, "{c}");
    assert_eq!(yaw(&with), Some(3.0));
    assert!(without["crab"].is_null(), "{}", without["crab"]);
    assert_eq!(yaw(&without), Some(15.0));
    let dir = |j: &serde_json::Value| {
        j["summary"]["median_direction_error_deg"]
            .as_f64()
            .expect("direction error")
    };
    assert!(
        dir(&with) < 0.75 * dir(&without),
        "median direction error with the crab {}°, without {}°",
        dir(&with),
        dir(&without)
    );
    // the same speeds as frames.csv's own columns (no frames_extra.csv): the same crab
    let extra = std::fs::read_to_string(set().join("frames_extra.csv")).expect("extra");
    let mut rd = csv::Reader::from_reader(extra.as_bytes());
    let hdr = rd.headers().expect("header").clone();
    let col = |n: &str| hdr.iter().position(|h| h == n).expect(n);
    let (file, g, a) = (col("file"), col("ground_speed_mps"), col("air_speed_mps"));
    let speeds: std::collections::HashMap<String, (String, String)> = rd
        .records()
        .map(|r| r.expect("row"))
        .map(|r| (r[file].to_string(), (r[g].to_string(), r[a].to_string())))
        .collect();
    let own = subset("crab-own", 55..80, |_, l| {
        let f = l.split(',').next().unwrap_or_default();
        let (g, a) = &speeds[f];
        format!("{l},{g},{a}")
    });
    let frames = std::fs::read_to_string(own.join("frames.csv")).expect("frames");
    let (head, rows) = frames.split_once('\n').expect("rows");
    std::fs::write(
        own.join("frames.csv"),
        format!("{head},ground_speed_mps,air_speed_mps\n{rows}"),
    )
    .expect("write");
    let j = run(&own, &[]);
    assert_eq!(j["crab"]["used"], true, "{}", j["crab"]);
    assert!(
        j["crab"]["speeds_from"]
            .as_str()
            .is_some_and(|s| s.contains("own speeds")),
        "{}",
        j["crab"]
    );
    assert_eq!(dir(&j), dir(&with));
    // a frames_extra.csv vouch cannot read is the source's extra: reported, not fatal
    let d = subset("crab-bad", 0..3, |_, l| l.to_string());
    std::fs::write(d.join("frames_extra.csv"), "name,ground_speed_mps\nx,\"7\n").expect("extra");
    let j = run(&d, &[]);
    assert_eq!(j["crab"]["used"], false, "{}", j["crab"]);
    assert!(
        j["crab"]["why"]
            .as_str()
            .is_some_and(|w| w.contains("frames_extra.csv not read")),
        "{}",
        j["crab"]
    );
    assert_eq!(yaw(&j), Some(15.0));
}

/// `vouch eval --json` on `d` with `toml` as its configuration: the summary.
fn summary_with(d: &Path, name: &str, toml: &str) -> serde_json::Value {
    let cfg = d.join(format!("{name}.toml"));
    std::fs::write(&cfg, toml).expect("cfg");
    let o = eval(&[
        "--dataset",
        d.to_str().expect("path"),
        "--config",
        cfg.to_str().expect("path"),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    j["summary"].clone()
}

/// Two real pairs the coarse match at 640 px does not find (fields 38–44 % of the frame
/// apart): with the coarse match tried again at
/// twice the size they are estimated, near GPS (whose scale this set matches to ~15 %). (Pair
/// 104 was one of them until the coarse images' contrast was stretched: 640 px finds it now.)
#[test]
fn the_finer_coarse_match_finds_what_the_small_one_loses() {
    for (first, name) in [(83, "p83"), (40, "p40")] {
        let d = subset(name, first..first + 2, |_, l| l.to_string());
        let off = summary_with(
            &d,
            "fine-off",
            "[frontend]\ncoarse_fine = false\ncoarse_sift = false\n",
        );
        assert_eq!(
            off["estimated"], 0,
            "pair {first} without the finer match: {off}"
        );
        let on = summary_with(&d, "fine-on", "[frontend]\ncoarse_sift = false\n");
        assert_eq!(on["estimated"], 1, "pair {first} with it: {on}");
        let e = on["median_rel_error_pct"].as_f64().expect("error");
        assert!(e < 25.0, "pair {first}: {e} % from GPS");
    }
}

/// Two real pairs no ORB rung finds (a field 56 % of the frame apart; a tree line and crops 71 %
/// apart): SIFT's last rung does, near GPS.
#[test]
fn the_sift_rung_finds_what_every_orb_rung_loses() {
    for (first, name) in [(16, "p16"), (129, "p129")] {
        let d = subset(name, first..first + 2, |_, l| l.to_string());
        let off = summary_with(&d, "sift-off", "[frontend]\ncoarse_sift = false\n");
        assert_eq!(off["estimated"], 0, "pair {first} without SIFT: {off}");
        let on = summary_with(&d, "sift-on", "[frontend]\ncoarse_sift = true\n");
        assert_eq!(on["estimated"], 1, "pair {first} with it: {on}");
        assert_eq!(on["paths"]["coarse"], 1, "{on}");
        let e = on["median_rel_error_pct"].as_f64().expect("error");
        assert!(e < 25.0, "pair {first}: {e} % from GPS");
    }
}

#[test]
fn bad_sets_are_refused_with_the_row() {
    let d = subset("nan", 0..3, |i, l| {
        if i == 1 {
            l.replacen("67.875", "nan", 1)
        } else {
            l.to_string()
        }
    });
    let o = eval(&["--dataset", d.to_str().expect("path")]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("row 3") && err.contains("0001_IMG_0447.jpg"),
        "{err}"
    );
    let d = subset("missing", 0..3, |i, l| {
        if i == 2 {
            l.replacen("0002_IMG_0448.jpg", "nope.jpg", 1)
        } else {
            l.to_string()
        }
    });
    let o = eval(&["--dataset", d.to_str().expect("path")]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("images/nope.jpg does not exist"));
    let d = subset("one", 0..1, |_, l| l.to_string());
    let o = eval(&["--dataset", d.to_str().expect("path")]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("a pair needs two"));
    let o = eval(&[
        "--dataset",
        set().to_str().expect("path"),
        "--truth-sigma-m",
        "-1",
    ]);
    assert_eq!(o.status.code(), Some(2));
}

/// One pair's estimate: (north, east), their variances, the path and the inliers.
struct Step {
    ne: (f64, f64),
    var: (f64, f64),
    path: String,
    inliers: usize,
}

/// `vouch eval --out` on `d`: its pairs.csv's header and rows.
fn eval_pairs(d: &Path, out: &Path) -> (csv::StringRecord, Vec<csv::StringRecord>) {
    let o = eval(&[
        "--dataset",
        d.to_str().expect("path"),
        "--json",
        "--out",
        out.to_str().expect("path"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(out.join("pairs.csv")).expect("pairs.csv");
    let mut rd = csv::Reader::from_reader(csv.as_bytes());
    let hdr = rd.headers().expect("header").clone();
    let rows = rd.records().map(|r| r.expect("row")).collect();
    (hdr, rows)
}

/// The one pair of `d` through `vouch eval --out`, from its pairs.csv.
fn one_step(d: &Path, out: &Path) -> Step {
    let (hdr, rows) = eval_pairs(d, out);
    let col = |n: &str| hdr.iter().position(|h| h == n).expect(n);
    let r = rows.first().expect("a row");
    let f = |n: &str| r[col(n)].parse::<f64>().unwrap_or(f64::NAN);
    assert!(r[col("failure")].is_empty(), "no estimate: {:?}", r);
    Step {
        ne: (f("dn_m"), f("de_m")),
        var: (f("var_n_m2"), f("var_e_m2")),
        path: r[col("path")].to_string(),
        inliers: r[col("inliers")].parse().unwrap_or(0),
    }
}

/// Rows `first` and `first + 1` of the set with the later photo turned half a turn about the
/// optical axis (its logged heading + 180°, roll and pitch negated: the same camera pose,
/// turned), written as PNG.
fn turned_pair(name: &str, first: usize) -> PathBuf {
    use opencv::core::{rotate, Mat, Vector, ROTATE_180};
    use opencv::imgcodecs::{imread, imwrite, IMREAD_COLOR};
    let d = tmp(name);
    std::fs::create_dir_all(d.join("images")).expect("images");
    let src = set();
    let text = std::fs::read_to_string(src.join("frames.csv")).expect("frames.csv");
    let lines: Vec<&str> = text.lines().collect();
    let (a, b) = (lines[first + 1], lines[first + 2]);
    let a_file = a.split(',').next().expect("file");
    std::os::unix::fs::symlink(
        src.join("images").join(a_file),
        d.join("images").join(a_file),
    )
    .expect("link");
    let mut f: Vec<String> = b.split(',').map(str::to_string).collect();
    let img = imread(
        src.join("images").join(&f[0]).to_str().expect("path"),
        IMREAD_COLOR,
    )
    .expect("read");
    let mut turned = Mat::default();
    rotate(&img, &mut turned, ROTATE_180).expect("rotate");
    let turned_file = format!("{}_turned.png", f[0].trim_end_matches(".jpg"));
    imwrite(
        d.join("images").join(&turned_file).to_str().expect("path"),
        &turned,
        &Vector::new(),
    )
    .expect("write");
    let num = |s: &str| s.parse::<f64>().expect("number");
    let yaw = (num(&f[6]) + 180.0) % 360.0;
    f[0] = turned_file;
    f[5] = format!("{yaw:.3}");
    f[6] = format!("{yaw:.3}");
    f[7] = format!("{:.3}", -num(&f[7]));
    f[8] = format!("{:.3}", -num(&f[8]));
    std::fs::write(
        d.join("frames.csv"),
        format!("{}\n{a}\n{}\n", lines[0], f.join(",")),
    )
    .expect("frames.csv");
    d
}

/// Real pairs with the later photo turned half a turn: KLT's square window cannot follow it,
/// the rotation-invariant coarse match does, and the step in north/east is the unturned pair's
/// within what the two state. The five pairs (the set's best-textured `klt_coarse` ones and
/// pair 1) differ by 1.4–14 % of the step (0.5–4.8 m): the turned pair is measured on the
/// coarse match's ORB correspondences, the plain one on KLT tracks spread over the frame, and
/// the photo log's attitude (σ 2° here) puts different parts of the frame a few metres apart.
#[test]
fn a_half_turn_between_real_photos() {
    let mut rel = Vec::new();
    for first in [154, 103, 70, 93, 1] {
        let plain = subset(&format!("turn-plain-{first}"), first..first + 2, |_, l| {
            l.to_string()
        });
        let a = one_step(&plain, &tmp(&format!("turn-plain-out-{first}")));
        let b = one_step(
            &turned_pair(&format!("turn-{first}"), first),
            &tmp(&format!("turn-out-{first}")),
        );
        assert_eq!(a.path, "klt_coarse", "pair {first} unturned");
        assert_eq!(b.path, "coarse", "pair {first} turned");
        assert!(b.inliers >= 12, "pair {first}: {} inliers", b.inliers);
        let (dn, de) = (b.ne.0 - a.ne.0, b.ne.1 - a.ne.1);
        assert!(
            dn.abs() <= 3.0 * (a.var.0 + b.var.0).sqrt()
                && de.abs() <= 3.0 * (a.var.1 + b.var.1).sqrt(),
            "pair {first}: turned {:?} vs {:?}, σ² {:?} / {:?}",
            b.ne,
            a.ne,
            b.var,
            a.var
        );
        rel.push(dn.hypot(de) / a.ne.0.hypot(a.ne.1));
    }
    rel.sort_by(f64::total_cmp);
    assert!(
        rel[2] < 0.10,
        "median difference {} of the step: {rel:?}",
        rel[2]
    );
}

/// `frames.csv` of `dir` written from the set's first three rows with its columns `keep`
/// (in that order; "" keeps the cell empty) under the names `names`.
fn frames_with(name: &str, names: &[&str], keep: &[&str]) -> PathBuf {
    let d = tmp(name);
    let src = set();
    std::os::unix::fs::symlink(src.join("images"), d.join("images")).expect("link");
    let text = std::fs::read_to_string(src.join("frames.csv")).expect("frames.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let mut out = vec![names.join(",")];
    for l in lines.take(3) {
        let cells: Vec<&str> = l.split(',').collect();
        let row: Vec<&str> = keep
            .iter()
            .map(|k| match header.iter().position(|h| h == k) {
                Some(i) => cells[i],
                None => "",
            })
            .collect();
        out.push(row.join(","));
    }
    std::fs::write(d.join("frames.csv"), out.join("\n") + "\n").expect("write");
    d
}

#[test]
fn a_row_without_a_heading_and_unknown_columns_are_refused() {
    use vouch::eval::survey::read_frames;
    // the real set's header is read as it is
    assert_eq!(read_frames(&set()).expect("seneca").len(), 167);
    let all = [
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
    ];
    let yawless: Vec<&str> = all
        .iter()
        .map(|c| if c.ends_with("yaw_deg") { "" } else { *c })
        .collect();
    // both yaw cells empty
    let d = frames_with("noyaw", &all, &yawless);
    let e = read_frames(&d).expect_err("no yaw").to_string();
    assert!(
        e.contains("row 2")
            && e.contains("0000_IMG_0446.jpg")
            && e.contains("gimbal_yaw_deg")
            && e.contains("flight_yaw_deg")
            && e.contains("no heading"),
        "{e}"
    );
    // both yaw columns left out
    let cols: Vec<&str> = all
        .iter()
        .copied()
        .filter(|c| !c.ends_with("yaw_deg"))
        .collect();
    let d = frames_with("nocols", &cols, &cols);
    let e = read_frames(&d).expect_err("no yaw columns").to_string();
    assert!(e.contains("row 2") && e.contains("no heading"), "{e}");
    // one of them is enough; the angles and range_m may be left out
    let cols = [
        "file",
        "lat_deg",
        "lon_deg",
        "rel_alt_m",
        "flight_yaw_deg",
        "focal_px",
        "width_px",
        "height_px",
    ];
    let f = read_frames(&frames_with("flightyaw", &cols, &cols)).expect("flight yaw alone");
    assert_eq!(f[1].flight_yaw_deg, Some(30.439));
    assert_eq!((f[1].gimbal_yaw_deg, f[1].flight_roll_deg), (None, None));
    // a misspelt column is refused, naming it and the accepted ones
    let mut names = all.to_vec();
    names.push("range");
    let mut keep = all.to_vec();
    keep.push("");
    let e = read_frames(&frames_with("misspelt", &names, &keep))
        .expect_err("range for range_m")
        .to_string();
    assert!(
        e.contains("\"range\"") && e.contains("column 13") && e.contains("height_px, range_m"),
        "{e}"
    );
    let mut names = all.to_vec();
    names[6] = "flight_yaw";
    let e = read_frames(&frames_with("misspelt2", &names, &all))
        .expect_err("flight_yaw for flight_yaw_deg")
        .to_string();
    assert!(
        e.contains("\"flight_yaw\"") && e.contains("flight_yaw_deg"),
        "{e}"
    );
    // a column twice
    let mut names = all.to_vec();
    names[5] = "flight_yaw_deg";
    let e = read_frames(&frames_with("twice", &names, &all))
        .expect_err("twice")
        .to_string();
    assert!(e.contains("appears twice"), "{e}");
}

/// Rows `rows` of the set as grey photos: each photo's 8-bit grey image through `map`, written
/// with the file ending `ext` (OpenCV's encoder for it: 16-bit TIFF and PNG keep 16 bits).
fn rewritten(
    name: &str,
    rows: std::ops::Range<usize>,
    ext: &str,
    map: impl Fn(&opencv::core::Mat) -> opencv::core::Mat,
) -> PathBuf {
    use opencv::core::Vector;
    use opencv::imgcodecs::{imread, imwrite, IMREAD_GRAYSCALE};
    let d = tmp(name);
    std::fs::create_dir_all(d.join("images")).expect("images");
    let src = set();
    let text = std::fs::read_to_string(src.join("frames.csv")).expect("frames.csv");
    let mut lines = text.lines();
    let mut out = vec![lines.next().expect("header").to_string()];
    for l in lines.skip(rows.start).take(rows.len()) {
        let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
        let gray = imread(
            src.join("images").join(&f[0]).to_str().expect("path"),
            IMREAD_GRAYSCALE,
        )
        .expect("read");
        f[0] = format!("{}.{ext}", f[0].trim_end_matches(".jpg"));
        let p = d.join("images").join(&f[0]);
        imwrite(p.to_str().expect("path"), &map(&gray), &Vector::new()).expect("write");
        out.push(f.join(","));
    }
    std::fs::write(d.join("frames.csv"), out.join("\n") + "\n").expect("frames.csv");
    d
}

/// The estimated steps of `d` (pairs.csv): (north, east, σ²n, σ²e) per pair, None where it failed.
fn steps(d: &Path, out: &Path) -> Vec<Option<(f64, f64, f64, f64)>> {
    let (hdr, rows) = eval_pairs(d, out);
    let col = |n: &str| hdr.iter().position(|h| h == n).expect(n);
    rows.iter()
        .map(|r| {
            let f = |n: &str| r[col(n)].parse::<f64>().ok();
            Some((f("dn_m")?, f("de_m")?, f("var_n_m2")?, f("var_e_m2")?))
        })
        .collect()
}

/// Seneca's rows 0–4 as 8-bit grey PNGs and through `map` as `ext` files: every pair of the
/// originals but `missing` at most is estimated from the mapped ones too, each within 3σ of the
/// two stated covariances.
fn measured_as_the_originals(
    name: &str,
    ext: &str,
    missing: usize,
    map: impl Fn(&opencv::core::Mat) -> opencv::core::Mat,
) {
    let rows = 0..5;
    let originals = rewritten(&format!("{name}-8"), rows.clone(), "png", |g| g.clone());
    let mapped = rewritten(name, rows, ext, map);
    let a = steps(&originals, &tmp(&format!("{name}-8-out")));
    let b = steps(&mapped, &tmp(&format!("{name}-out")));
    assert_eq!(a.len(), 4);
    let n = a.iter().flatten().count();
    assert!(n >= 3, "the 8-bit originals: {a:?}");
    let both: Vec<_> = a
        .iter()
        .zip(&b)
        .filter_map(|(x, y)| Some(((*x)?, (*y)?)))
        .collect();
    assert!(both.len() + missing >= n, "{name}: {b:?} against {a:?}");
    for (x, y) in both {
        let (dn, de) = (y.0 - x.0, y.1 - x.1);
        assert!(
            dn.abs() <= 3.0 * (x.2 + y.2).sqrt() && de.abs() <= 3.0 * (x.3 + y.3).sqrt(),
            "{name}: {y:?} against the 8-bit original's {x:?}"
        );
    }
}

/// A radiometric thermal camera's 16-bit frames (here real photos' grey levels as counts, 4 per
/// level above 30 000: a 1 000-count scene, 10 K at 0.01 K per count) are measured as their
/// 8-bit originals: every pair, near the same step. Read with OpenCV's default conversion (the
/// top byte of each sample), the scene was 4 grey levels and every frame featureless.
#[test]
fn sixteen_bit_thermal_frames_are_measured_as_their_eight_bit_originals() {
    use opencv::prelude::*;
    measured_as_the_originals("gray16", "tif", 0, |g| {
        let mut w = opencv::core::Mat::default();
        g.convert_to(&mut w, opencv::core::CV_16U, 4.0, 30_000.0)
            .expect("16 bit");
        w
    });
}

/// Real photos at a tenth of their contrast (a hazy or thermal scene a few grey levels deep:
/// grey level 120 + (g − mean) / 10) are measured as at their own, one pair lost at most: the
/// coarse match's detector sees the contrast stretched to the range. With the raw grey levels
/// ORB's fixed corner threshold found too few corners there (no pair of these; 1 of 10 pairs of
/// the noisier set in docs/real-imagery.md, against 9 of 10 now).
#[test]
fn low_contrast_photos_are_measured_as_their_originals() {
    use opencv::prelude::*;
    measured_as_the_originals("contrast-low", "png", 1, |g| {
        let m = opencv::core::mean(g, &opencv::core::no_array()).expect("mean")[0];
        let mut w = opencv::core::Mat::default();
        g.convert_to(&mut w, opencv::core::CV_8U, 0.1, 120.0 - 0.1 * m)
            .expect("low contrast");
        w
    });
}
