//! `vouch sensitivity`: over one simulated flight, each uncertainty source's contribution to the
//! position variance (c_k²·u_k² of eq 2.16, each source alone, summed over the steps), ranked,
//! as a table and a stacked plot; and a what-if: each source halved → % change of the final
//! expanded uncertainty (the flight flown again with that source halved, world and stated σ
//! alike).

use super::sim::{settings, SimArgs};
use super::CliError;
use crate::config::Config;
use crate::sitl::run as fly;
use clap::Args;
use rayon::prelude::*;
use serde_json::json;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct SensitivityArgs {
    #[arg(long, default_value = "delivery")]
    pub mission: String,
    /// Detector (overrides the config): orb, sift, akaze, kaze, brisk, fast, harris, mef.
    #[arg(long, value_parser = crate::frontend::DetectorKind::parse)]
    pub detector: Option<crate::frontend::DetectorKind>,
    /// Measurement model (overrides the config).
    #[arg(long, value_enum)]
    pub model: Option<super::GroundModel>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, default_value = "out/sensitivity")]
    pub out: PathBuf,
    /// Use the configured intrinsics as the true ones.
    #[arg(long)]
    pub exact_calibration: bool,
}

fn sim_args(a: &SensitivityArgs, config: Option<PathBuf>) -> SimArgs {
    SimArgs {
        detector: a.detector,
        model: a.model,
        config,
        exact_calibration: a.exact_calibration,
        ..SimArgs::with_defaults(&a.mission, a.seed, a.out.clone())
    }
}

/// The what-if knobs: (name, halve it in a config).
type Knob = (&'static str, fn(&mut Config));

const KNOBS: [Knob; 8] = [
    ("u_roll_deg", |c| c.uncertainty.u_roll_deg /= 2.0),
    ("u_pitch_deg", |c| c.uncertainty.u_pitch_deg /= 2.0),
    ("u_yaw_deg", |c| c.uncertainty.u_yaw_deg /= 2.0),
    ("u_depth_m", |c| c.uncertainty.u_depth_m /= 2.0),
    ("u_focal_rel", |c| c.uncertainty.u_focal_rel /= 2.0),
    ("u_principal_px", |c| c.uncertainty.u_principal_px /= 2.0),
    ("u_x0_m, u_y0_m", |c| {
        c.uncertainty.u_x0_m /= 2.0;
        c.uncertainty.u_y0_m /= 2.0
    }),
    ("pixel (u_eps, u_eta)", |c| c.uncertainty.pixel_scale /= 2.0),
];

/// # Errors
/// Bad arguments or a flight that cannot be flown or written.
pub fn run(a: &SensitivityArgs) -> Result<(), CliError> {
    std::fs::create_dir_all(&a.out)
        .map_err(|e| CliError::failed(format!("{}: {e}", a.out.display())))?;
    let base_s = settings(&sim_args(a, a.config.clone()))?;
    let k = base_s.config.uncertainty.coverage_k;
    eprintln!(
        "sensitivity: flying the base flight and {} what-if flights",
        KNOBS.len()
    );
    let base = fly(&base_s, &mut |_, _| {}).map_err(|e| CliError::failed(e.to_string()))?;
    let final_u = |o: &crate::sitl::SimOutput| {
        o.epochs
            .last()
            .map_or(f64::NAN, |e| k * e.sigma_n_m.hypot(e.sigma_e_m))
    };
    let u0 = final_u(&base);
    // ranked contributions
    let total: f64 = base.contributions.iter().map(|(_, c)| c[0] + c[1]).sum();
    let mut ranked: Vec<(&str, f64, f64, f64)> = base
        .contributions
        .iter()
        .map(|(n, c)| (*n, c[0], c[1], 100.0 * (c[0] + c[1]) / total.max(1e-300)))
        .collect();
    ranked.sort_by(|x, y| y.3.total_cmp(&x.3));
    println!(
        "source contributions over the flight (each alone, eq 2.16 view; sum {total:.4e} m²):"
    );
    println!(
        "{:>14} {:>12} {:>12} {:>8}",
        "source", "var_n_m2", "var_e_m2", "share_%"
    );
    for (n, vn, ve, sh) in &ranked {
        println!("{n:>14} {vn:>12.4e} {ve:>12.4e} {sh:>8.2}");
    }
    // what-if
    let cfg0 = base_s.config.clone();
    let results: Vec<(String, f64)> = KNOBS
        .par_iter()
        .map(|(name, halve)| {
            let mut s = base_s.clone();
            let mut c = cfg0.clone();
            halve(&mut c);
            s.config = c;
            let o = fly(&s, &mut |_, _| {}).map_err(|e| e.to_string());
            (name.to_string(), o.map(|o| final_u(&o)).unwrap_or(f64::NAN))
        })
        .collect();
    println!("\nwhat-if, each source halved: final expanded uncertainty U (k = {k}) {u0:.3} m →");
    println!("{:>22} {:>9} {:>9}", "source halved", "U_m", "change_%");
    let mut whatif = Vec::new();
    for (n, u) in &results {
        let ch = 100.0 * (u - u0) / u0;
        println!("{n:>22} {u:>9.3} {ch:>+9.1}");
        whatif.push(json!({"source": n, "final_U_m": u, "change_pct": ch}));
    }
    let t0 = base.epochs.first().map_or(0, |e| e.t_us);
    let t: Vec<f64> = base
        .epochs
        .iter()
        .map(|e| (e.t_us - t0) as f64 * 1e-6)
        .collect();
    // the plot groups each source's two frames (and ε/η) into one physical source
    let group = |n: &str| -> &'static str {
        match n.trim_end_matches("_cur").trim_end_matches("_prev") {
            "roll" => "roll",
            "pitch" => "pitch",
            "yaw" => "yaw",
            "depth" | "altitude" => "depth / altitude",
            "focal" => "focal length",
            "eps_o" | "eta_o" => "principal point",
            "eps" | "eta" | "disparity" => "keypoint pixels",
            _ => "other",
        }
    };
    let mut names: Vec<&str> = Vec::new();
    for (n, _) in &base.contributions {
        let g = group(n);
        if !names.contains(&g) {
            names.push(g);
        }
    }
    let layers: Vec<Vec<f64>> = names
        .iter()
        .map(|g| {
            base.contributions_by_epoch
                .iter()
                .map(|row| {
                    row.iter()
                        .zip(&base.contributions)
                        .filter(|(_, (n, _))| group(n) == *g)
                        .map(|(v, _)| *v)
                        .sum::<f64>()
                })
                .collect()
        })
        .collect();
    let halved: Vec<(String, f64)> = results
        .iter()
        .map(|(n, u)| (n.clone(), 100.0 * (u - u0) / u0))
        .collect();
    crate::eval::plot::sensitivity_png(
        &a.out.join("sensitivity.png"),
        &t,
        &names,
        &layers,
        &halved,
        &format!(
            "vouch sensitivity: {} | final U (k = {k}) {u0:.3} m",
            base_s.mission.name
        ),
    )
    .map_err(|e| CliError::failed(e.to_string()))?;
    let j = json!({
        "final_U_m": u0, "coverage_factor_k": k,
        "contributions": ranked.iter().map(|(n, vn, ve, sh)| json!({"source": n, "var_n_m2": vn, "var_e_m2": ve, "share_pct": sh})).collect::<Vec<_>>(),
        "what_if_halved": whatif,
        "note": "contributions are each source alone per step, summed (the thesis's eq 2.16 recursion); the stated covariance combines them with epoch correlation (frame errors telescope, calibration adds linearly), so the shares rank sources but do not add up to it",
    });
    let p = a.out.join("sensitivity.json");
    std::fs::write(&p, serde_json::to_string_pretty(&j).unwrap_or_default())
        .map_err(|e| CliError::failed(format!("{}: {e}", p.display())))?;
    eprintln!(
        "wrote {}, {}",
        p.display(),
        a.out.join("sensitivity.png").display()
    );
    Ok(())
}
