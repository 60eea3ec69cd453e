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

/// Two real pairs whose low-contrast fields the coarse match at 640 px does not find (bare soil
/// and crop rows, 39–42 % of the frame apart, turned): with the coarse match tried again at
/// twice the size they are estimated, near GPS (whose scale this set matches to ~15 %).
#[test]
fn the_finer_coarse_match_finds_what_the_small_one_loses() {
    for (first, name) in [(104, "p104"), (40, "p40")] {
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
