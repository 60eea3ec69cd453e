//! `vouch eval --dataset DIR` on a real nadir flight (`images/` + `frames.csv`): every
//! consecutive pair through the ground tracker, against GPS.

use super::eval::EvalArgs;
use super::CliError;
use crate::config::Config;
use crate::eval::platform::{Platform, SourceKind, MOUNT_YAW};
use crate::eval::plot::{pairs_png, PairStep};
use crate::eval::record::to_csv;
use crate::eval::survey::CameraMount;
use crate::eval::survey::{read_dataset, run_pairs, summarize, PairRecord, SurveySummary};
use crate::eval::wind::{apply_crab, CrabReport};
use std::io::Write;

fn failed(e: impl std::fmt::Display) -> CliError {
    CliError::failed(e.to_string())
}

/// # Errors
/// Bad arguments, configuration or dataset; unreadable images.
pub fn run(a: &EvalArgs) -> Result<(), CliError> {
    if !(a.truth_sigma_m >= 0.0 && a.truth_sigma_m.is_finite()) {
        return Err(CliError::usage(format!(
            "--truth-sigma-m must be ≥ 0 m, got {}",
            a.truth_sigma_m
        )));
    }
    let mut cfg = match &a.config {
        Some(p) => Config::load(p).map_err(|e| CliError::usage(e.to_string()))?,
        None => Config::default(),
    };
    if cfg.model == crate::config::ModelChoice::Essential {
        return Err(CliError::usage(
            "a nadir flight (frames.csv) goes through the ground models: model = \"nadir\" or \"attitude\", not \"essential\"",
        ));
    }
    super::apply_overrides(&mut cfg, a.detector, None);
    if let Some(g) = a.ground_alt_m {
        if !g.is_finite() || g.abs() > 20_000.0 {
            return Err(CliError::usage(format!(
                "--ground-alt-m must be a finite altitude within ±20 km, got {g}"
            )));
        }
    }
    let set =
        read_dataset(&a.dataset, a.ground_alt_m).map_err(|e| CliError::usage(e.to_string()))?;
    let mut frames = set.frames;
    std::fs::create_dir_all(&a.out).map_err(|e| failed(format!("{}: {e}", a.out.display())))?;
    let mount = a.camera_mount.resolve(&frames);
    let default_platform = if a.config.is_some() {
        Platform::Config
    } else {
        Platform::Auto
    };
    let platform = a.platform.unwrap_or(default_platform).resolve(mount);
    let mut sources = platform.apply(&mut cfg.uncertainty, &frames);
    let crab = (platform == Platform::FixedWingLog && mount == CameraMount::Body && !a.no_crab)
        .then(|| crab(&a.dataset, &mut frames, &mut cfg, &mut sources));
    let detector = cfg.frontend.detector.as_str();
    if !a.json {
        eprintln!(
            "eval: {} frames from {} ({}), {} detector, {} model, camera {:?}",
            frames.len(),
            set.images.display(),
            set.source,
            detector,
            cfg.model.as_str(),
            mount
        );
        eprintln!("  stated sources ({}):", platform.as_str());
        for x in &sources {
            eprintln!("    {:?} {} {}: {}", x.source, x.value, x.unit, x.why);
        }
        if let Some(c) = &crab {
            eprintln!("  crab: {}", describe(c));
        }
    }
    let json = a.json;
    let pairs = run_pairs(&set.images, &frames, &cfg, mount, |done, total| {
        if !json && (done % 10 == 0 || done == total) {
            eprint!("\r  {done}/{total} pairs");
            let _ = std::io::stderr().flush();
            if done == total {
                eprintln!();
            }
        }
    })
    .map_err(|e| match e {
        crate::eval::survey::SurveyError::Setup(m) => CliError::usage(m),
        e => failed(e),
    })?;
    let s = summarize(&pairs, a.truth_sigma_m);
    let csv = to_csv(pairs.iter()).map_err(failed)?;
    std::fs::write(a.out.join("pairs.csv"), csv).map_err(failed)?;
    let title = format!(
        "{}: {} of {} overlapping pairs estimated ({} detector)",
        a.dataset.display(),
        s.estimated_overlapping,
        s.pairs_overlapping,
        detector
    );
    pairs_png(&a.out.join("pairs.png"), &steps(&pairs), 2.0, &title).map_err(failed)?;
    let j = serde_json::json!({
        "dataset": a.dataset.display().to_string(),
        "detector": detector,
        "model": cfg.model.as_str(),
        "camera_mount": mount,
        "platform": platform,
        "stated_sources": sources,
        "crab": crab,
        "summary": s,
        "note": "per pair: VO's displacement against GPS's in local north/east; coverage and NEES with GPS's σ (truth_sigma_m per axis) added to the stated covariance; overlapping = GPS predicts an image shift ≤ 0.8 of the frame",
    });
    let text = serde_json::to_string_pretty(&j).map_err(failed)?;
    std::fs::write(a.out.join("summary.json"), &text).map_err(failed)?;
    if a.json {
        println!("{}", serde_json::to_string(&j).map_err(failed)?);
    } else {
        print_summary(&s, a);
    }
    Ok(())
}

/// The wind's crab on `frames` (a body-fixed camera on a fixed-wing log): each photo's heading
/// becomes its course plus the crab where the log's speeds allow, and the heading's source the
/// camera's mounting yaw. A `frames_extra.csv` that cannot be read is reported, not fatal: it
/// is the source's extra, and without it the heading keeps its u for an unknown crab.
fn crab(
    dir: &std::path::Path,
    frames: &mut [crate::eval::survey::SurveyFrame],
    cfg: &mut Config,
    sources: &mut [crate::eval::platform::Source],
) -> CrabReport {
    let r = apply_crab(dir, frames).unwrap_or_else(|e| CrabReport {
        why: format!(
            "frames_extra.csv not read ({e}): the crab is not known, the heading's u covers it"
        ),
        ..CrabReport::default()
    });
    if r.used {
        for x in sources.iter_mut().filter(|x| x.source == SourceKind::Yaw) {
            *x = MOUNT_YAW;
        }
        cfg.uncertainty.u_yaw_deg = MOUNT_YAW.value;
    }
    r
}

fn describe(c: &CrabReport) -> String {
    let Some(w) = &c.wind else {
        return c.why.clone();
    };
    let (speed, from) = w.speed_from();
    let f = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{x:.1}"));
    format!(
        "{}; wind {speed:.1} m/s from {from:.0}° (speeds from {}, {}, {} photos, {} dropped, residual {:.2} m/s); crab {}..{}°, its u median {}°",
        c.why,
        c.speeds_from,
        w.airspeeds,
        w.samples,
        w.rejected,
        w.residual_mps,
        f(c.crab_min_deg),
        f(c.crab_max_deg),
        f(c.crab_u_median_deg)
    )
}

fn print_summary(s: &SurveySummary, a: &EvalArgs) {
    let f = |v: Option<f64>, d: usize| v.map_or("—".to_string(), |x| format!("{x:.d$}"));
    println!(
        "pairs {}: {} overlap by GPS, {} of those estimated ({:.1} %); {} estimated in all",
        s.pairs,
        s.pairs_overlapping,
        s.estimated_overlapping,
        100.0 * s.estimated_fraction_of_overlapping,
        s.estimated
    );
    if !s.failures.is_empty() {
        let list: Vec<String> = s.failures.iter().map(|(k, v)| format!("{k} {v}")).collect();
        println!("failures: {}", list.join(", "));
    }
    if !s.paths.is_empty() {
        let list: Vec<String> = s.paths.iter().map(|(k, v)| format!("{v} {k}")).collect();
        let grey = if s.grey_matched > 0 {
            format!(
                "; {} of them with the earlier photo's grey levels matched to the later one's before KLT (exposure changes)",
                s.grey_matched
            )
        } else {
            String::new()
        };
        println!("estimated pairs by path: {}{grey}", list.join(", "));
    }
    println!(
        "error against GPS: median {} %, p90 {} %; of the length alone {} % (|VO|/|GPS| median {}), of the direction {}°",
        f(s.median_rel_error_pct, 1),
        f(s.p90_rel_error_pct, 1),
        f(s.median_length_error_pct, 1),
        f(s.median_length_ratio, 3),
        f(s.median_direction_error_deg, 1)
    );
    println!(
        "stated covariance + GPS σ {} m: coverage k1/k2/k3 {}/{}/{}, NEES {}",
        s.truth_sigma_m,
        f(s.coverage_k1, 3),
        f(s.coverage_k2, 3),
        f(s.coverage_k3, 3),
        f(s.nees_mean, 2)
    );
    println!(
        "{} ms per pair (median); {}: pairs.csv, pairs.png, summary.json",
        f(s.ms_per_pair_median, 1),
        a.out.display()
    );
}

/// The pairs along the GPS track for the figure.
fn steps(pairs: &[PairRecord]) -> Vec<PairStep> {
    let mut at = [0.0f64; 2];
    let mut out = Vec::with_capacity(pairs.len());
    for p in pairs {
        let vo = match (p.dn_m, p.de_m, p.var_n_m2, p.cov_ne_m2, p.var_e_m2) {
            (Some(dn), Some(de), Some(vn), Some(c), Some(ve)) => Some(([dn, de], [vn, c, ve])),
            _ => None,
        };
        out.push(PairStep {
            from_ne_m: at,
            gps_ne_m: [p.gps_dn_m, p.gps_de_m],
            vo,
            overlaps: p.overlaps,
        });
        at = [at[0] + p.gps_dn_m, at[1] + p.gps_de_m];
    }
    out
}
