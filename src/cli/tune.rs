//! `vouch tune`: the thesis's genetic algorithm for the essential-matrix RANSAC threshold τ
//! (section 2.3.3): tournament selection of 3, blend crossover (BLX-α, α = 0.5), Gaussian
//! mutation (σ = 0.1 px, probability 0.2), 10 generations of 20, objective the eq 2.18 RMSE —
//! seeded, and scored on frames the search did not see (`--train-fraction`).

use super::CliError;
use crate::config::{MotionModel, StepNoise};
use crate::eval::align::se2_score;
use crate::eval::sequence::{
    floor_pairs, match_sequence, prepare, sequence_config, solve_matches, EvalScale,
    SequenceSettings,
};
use crate::frontend::solvers::RobustKind;
use crate::frontend::DetectorKind;
use clap::Args;
use nalgebra::Vector2;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;
use vouch_sim::rng::SplitMix64;

#[derive(Args, Debug)]
pub struct TuneArgs {
    /// Dataset folder (SUBVO layout: images/, gt*.csv).
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, value_parser = DetectorKind::parse, default_value = "akaze")]
    pub detector: DetectorKind,
    /// Fraction of the frame pairs the search sees (the first ones); the rest score the result.
    #[arg(long, default_value_t = 0.5)]
    pub train_fraction: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, default_value_t = 10)]
    pub generations: usize,
    #[arg(long, default_value_t = 20)]
    pub population: usize,
    /// Search range of τ, px.
    #[arg(long, default_value_t = 0.1)]
    pub tau_min: f64,
    #[arg(long, default_value_t = 5.0)]
    pub tau_max: f64,
    /// usac or ransac (see `vouch eval --help`).
    #[arg(long, value_enum, default_value = "usac")]
    pub estimator: RobustKind,
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    #[arg(long, default_value_t = 640)]
    pub width_px: u32,
    #[arg(long, default_value_t = 80.0)]
    pub hfov_deg: f64,
    #[arg(long, default_value = "out/tune")]
    pub out: PathBuf,
    #[arg(long)]
    pub json: bool,
}

/// GA settings of the thesis.
const TOURNAMENT: usize = 3;
const BLEND_ALPHA: f64 = 0.5;
const MUTATION_SIGMA_PX: f64 = 0.1;
const MUTATION_P: f64 = 0.2;

/// # Errors
/// Unreadable dataset, bad arguments.
pub fn run(a: &TuneArgs) -> Result<(), CliError> {
    if !(a.train_fraction > 0.0 && a.train_fraction < 1.0) {
        return Err(CliError::usage("--train-fraction must be in (0, 1)"));
    }
    if !(a.tau_min > 0.0 && a.tau_max > a.tau_min) {
        return Err(CliError::usage("need 0 < --tau-min < --tau-max"));
    }
    if a.population < 2 || a.generations == 0 {
        return Err(CliError::usage("--population ≥ 2, --generations ≥ 1"));
    }
    let det = a.detector;
    let p = prepare(&a.dataset, a.stride, a.width_px, a.hfov_deg)
        .map_err(|e| CliError::failed(e.to_string()))?;
    eprintln!(
        "tune: matching {} frames with {} once…",
        p.ds.images.len(),
        det.as_str()
    );
    let settings = |tau: f64| SequenceSettings {
        detector: det,
        ransac_threshold_px: tau,
        robust: a.estimator,
        motion: MotionModel::Essential,
        scale: EvalScale::Truth,
        camera_tilt_deg: None,
        u_focal_rel: 0.0,
        step_noise: StepNoise::Residuals,
        preprocess: true,
        unobserved_speed_m_s: 0.0,
    };
    // the camera's tilt (the tracker takes the vehicle as level on its mount)
    let level = sequence_config(&p, &settings(1.0), None);
    let m = match_sequence(&p, &level).map_err(|e| CliError::failed(e.to_string()))?;
    let (normal, _, _) = floor_pairs(&p, &m)
        .map_err(|e| CliError::failed(e.to_string()))?
        .normal
        .ok_or_else(|| CliError::failed("no pair's homography gives a floor normal"))?;
    let n = m.len().saturating_sub(1);
    let n_train = ((n as f64) * a.train_fraction).round() as usize;
    if n_train < 5 || n - n_train < 5 {
        return Err(CliError::usage(format!(
            "{n} pairs: too few to split at {} (need ≥ 5 on each side)",
            a.train_fraction
        )));
    }
    let gt: Vec<Vector2<f64>> = p.truth();
    // pairs `range` (pair i joins frames i and i + 1)
    let score = |tau: f64, range: std::ops::Range<usize>| -> Result<f64, CliError> {
        // OpenCV's RANSAC draws from its global RNG: the same τ scores the same
        opencv::core::set_rng_seed(a.seed as i32).map_err(|e| CliError::failed(e.to_string()))?;
        let frames = range.start..=range.end;
        let cfg = sequence_config(&p, &settings(tau), Some(normal));
        let est =
            solve_matches(&p, &cfg, &m, frames).map_err(|e| CliError::failed(e.to_string()))?;
        Ok(se2_score(&est, &gt[range.start..=range.end]).stats.rmse_m)
    };
    let cache = std::cell::RefCell::new(BTreeMap::<i64, f64>::new());
    let fitness = |tau: f64| -> Result<f64, CliError> {
        let key = (tau * 1000.0).round() as i64;
        if let Some(v) = cache.borrow().get(&key) {
            return Ok(*v);
        }
        let v = score(tau, 0..n_train)?;
        cache.borrow_mut().insert(key, v);
        Ok(v)
    };
    let mut rng = SplitMix64::new(a.seed);
    let span = a.tau_max - a.tau_min;
    let clamp = |t: f64| t.clamp(a.tau_min, a.tau_max);
    let mut pop: Vec<f64> = (0..a.population)
        .map(|_| a.tau_min + span * rng.uniform())
        .collect();
    let mut fit: Vec<f64> = pop.iter().map(|t| fitness(*t)).collect::<Result<_, _>>()?;
    let mut history = Vec::new();
    for g in 0..a.generations {
        let best_i = (0..pop.len())
            .min_by(|&i, &j| fit[i].total_cmp(&fit[j]))
            .unwrap_or(0);
        eprintln!(
            "tune: generation {}/{}: best τ = {:.3} px, train RMSE {:.3} m ({} distinct τ evaluated)",
            g + 1,
            a.generations,
            pop[best_i],
            fit[best_i],
            cache.borrow().len()
        );
        history.push(json!({"generation": g + 1, "best_tau_px": pop[best_i], "best_train_rmse_m": fit[best_i]}));
        if g + 1 == a.generations {
            break;
        }
        let pick = |rng: &mut SplitMix64| {
            let mut best = (rng.next_u64() % pop.len() as u64) as usize;
            for _ in 1..TOURNAMENT {
                let c = (rng.next_u64() % pop.len() as u64) as usize;
                if fit[c] < fit[best] {
                    best = c;
                }
            }
            pop[best]
        };
        // elitism: the best survives unchanged
        let mut next = vec![pop[best_i]];
        while next.len() < a.population {
            let (p1, p2) = (pick(&mut rng), pick(&mut rng));
            let (lo, hi) = (p1.min(p2), p1.max(p2));
            let d = hi - lo;
            let mut c = lo - BLEND_ALPHA * d + (d * (1.0 + 2.0 * BLEND_ALPHA)) * rng.uniform();
            if rng.uniform() < MUTATION_P {
                c += MUTATION_SIGMA_PX * rng.normal();
            }
            next.push(clamp(c));
        }
        pop = next;
        fit = pop.iter().map(|t| fitness(*t)).collect::<Result<_, _>>()?;
    }
    let best_i = (0..pop.len())
        .min_by(|&i, &j| fit[i].total_cmp(&fit[j]))
        .unwrap_or(0);
    let (tau, train) = (pop[best_i], fit[best_i]);
    let test = score(tau, n_train..n)?;
    let test_default = score(1.0, n_train..n)?;
    let j = json!({
        "dataset": a.dataset.display().to_string(), "detector": det.as_str(), "seed": a.seed,
        "pairs": n, "train_pairs": n_train, "test_pairs": n - n_train,
        "best_tau_px": tau, "train_rmse_m": train, "test_rmse_m": test,
        "test_rmse_m_at_tau_1px": test_default,
        "evaluations": cache.borrow().len(),
        "ga": {"tournament": TOURNAMENT, "blend_alpha": BLEND_ALPHA, "mutation_sigma_px": MUTATION_SIGMA_PX,
               "mutation_p": MUTATION_P, "generations": a.generations, "population": a.population, "elitism": 1},
        "protocol": "RMSE (eq 2.18) after SE(2) alignment of each segment onto its ground truth; step scale = ground-truth step length (evaluation only)",
        "history": history,
    });
    std::fs::create_dir_all(&a.out)
        .map_err(|e| CliError::failed(format!("{}: {e}", a.out.display())))?;
    let text = serde_json::to_string_pretty(&j).unwrap_or_default();
    std::fs::write(a.out.join("tune.json"), &text).map_err(|e| CliError::failed(e.to_string()))?;
    if a.json {
        println!("{text}");
    } else {
        println!(
            "τ = {tau:.3} px: train RMSE {train:.3} m ({n_train} pairs), test RMSE {test:.3} m ({} pairs unseen by the search); τ = 1 px on the same test pairs: {test_default:.3} m",
            n - n_train
        );
    }
    Ok(())
}
