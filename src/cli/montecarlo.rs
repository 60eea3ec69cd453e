//! `vouch montecarlo`: seeded simulated flights in parallel, per detector and lighting; drift,
//! errors, coverage of the k = 1, 2, 3 bounds (per axis) and NEES with its χ² interval; box plots
//! and uncertainty-growth curves. Resumable: finished flights (one JSON each under
//! `DIR/flights/`) are not flown again.

use super::sim::{settings, SimArgs};
use super::CliError;
use crate::eval::metrics::{mean, mean_chi2_interval_95, median};
use crate::eval::record::{f64_or_nan, not_kept};
use crate::sitl::{run as fly, summarize, Summary};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct MonteCarloArgs {
    #[command(subcommand)]
    pub command: Option<MonteCarloCommand>,
    /// Fly only this share of the flights: `I/N` is the I-th of N shards (0 ≤ I < N; flight k
    /// of the run's list when k mod N = I), into the same resumable layout; combine the shards'
    /// folders with `vouch montecarlo merge`.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<(usize, usize)>,
    /// Flights per (detector, lighting) group.
    #[arg(long, default_value_t = 20)]
    pub flights: u64,
    /// Comma-separated detectors; the first is the baseline drift is compared with.
    #[arg(long, default_value = "mef")]
    pub detectors: String,
    /// Comma-separated lighting presets.
    #[arg(long, default_value = "noon")]
    pub lighting: String,
    /// Mission (delivery, square, or a file).
    #[arg(long, default_value = "delivery")]
    pub mission: String,
    /// Parallel flights (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "out/montecarlo")]
    pub out: PathBuf,
    /// First seed; flight i of every group uses seed + i (the same worlds for every detector).
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Additive noise, SNR dB.
    #[arg(long)]
    pub snr_db: Option<f64>,
    /// Gaussian blur σ, px.
    #[arg(long, default_value_t = 0.0)]
    pub blur_px: f64,
    /// Water between camera and floor, attenuation coefficient 1/m (as `vouch sim`).
    #[arg(long, default_value_t = 0.0)]
    pub turbidity_per_m: f64,
    /// Caustics on the floor, amplitude 0–1 (as `vouch sim`).
    #[arg(long, default_value_t = 0.0)]
    pub caustics: f64,
    /// A crawler's rocking on its tracks, σ of pitch and roll while it moves, deg (as `vouch
    /// sim`).
    #[arg(long, default_value_t = 0.0)]
    pub rock_deg: f64,
    /// A tiled floor of tiles this size, m, instead of the procedural texture (as `vouch sim`;
    /// not with --textures).
    #[arg(long, default_value_t = 0.0)]
    pub floor_tiles_m: f64,
    /// TOML configuration (camera, front end, uncertainty).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Use the configured intrinsics as the true ones.
    #[arg(long)]
    pub exact_calibration: bool,
    /// Sample the sensor models directly instead of over MAVLink bytes.
    #[arg(long)]
    pub direct: bool,
    /// A folder of real photos (jpg, png): each flight draws one of them as its ground (by its
    /// seed); default: a procedural texture per seed.
    #[arg(long)]
    pub textures: Option<PathBuf>,
    /// Ground size of one pixel of the --textures photos, m.
    #[arg(long, default_value_t = 0.05)]
    pub texture_m_per_px: f64,
    /// `fixed`: the --lighting, --snr-db and --blur-px given; `mixed`: each flight draws its own
    /// (a lighting preset, SNR 10–40 dB, blur 0–2 px, auto-exposure steps, 2 % dropped frames, 4
    /// or 2 frames/s) and its group is labelled `mixed`.
    #[arg(long, value_enum, default_value = "fixed")]
    pub conditions: ConditionsMode,
}

#[derive(clap::Subcommand, Debug)]
pub enum MonteCarloCommand {
    /// Combine the folders of the shards of one run (`--shard I/N`) into one summary, identical
    /// to the single-machine run's.
    Merge {
        /// The shards' output folders (each holds `run.json` and `flights/`).
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output folder (summary.json, plots, and every flight's JSON).
        #[arg(long, default_value = "out/montecarlo")]
        out: PathBuf,
    },
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard takes I/N (e.g. 0/4), got {s:?}"))?;
    let (i, n): (usize, usize) = (
        i.trim()
            .parse()
            .map_err(|_| format!("--shard {s:?}: I is not a number"))?,
        n.trim()
            .parse()
            .map_err(|_| format!("--shard {s:?}: N is not a number"))?,
    );
    if n == 0 || i >= n {
        return Err(format!("--shard {s:?}: need 0 ≤ I < N"));
    }
    Ok((i, n))
}

/// What defines a run: every shard of it, and the merge, must agree on this (`DIR/run.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    pub flights: u64,
    pub detectors: Vec<String>,
    pub lighting: Vec<String>,
    pub mission: String,
    pub seed: u64,
    pub snr_db: Option<f64>,
    pub blur_px: f64,
    #[serde(default)]
    pub turbidity_per_m: f64,
    #[serde(default)]
    pub caustics: f64,
    #[serde(default)]
    pub rock_deg: f64,
    #[serde(default)]
    pub floor_tiles_m: f64,
    pub config: Option<String>,
    pub exact_calibration: bool,
    pub direct: bool,
    pub textures: Option<String>,
    pub texture_m_per_px: f64,
    pub conditions: String,
}

impl RunSpec {
    /// Every flight of the run, in the order shards are cut from.
    fn jobs(&self) -> Vec<(String, String, u64)> {
        let mut jobs = Vec::new();
        for d in &self.detectors {
            for l in &self.lighting {
                for i in 0..self.flights {
                    jobs.push((d.clone(), l.clone(), self.seed + i));
                }
            }
        }
        jobs
    }

    /// Writes `dir/run.json`, or checks that the one there is this run's.
    fn claim(&self, dir: &Path) -> Result<(), CliError> {
        let p = dir.join("run.json");
        if let Ok(text) = std::fs::read_to_string(&p) {
            let there: RunSpec = serde_json::from_str(&text).map_err(|e| {
                CliError::failed(format!(
                    "{}: {e} (delete it to start this run)",
                    p.display()
                ))
            })?;
            if &there != self {
                return Err(CliError::usage(format!(
                    "{} holds a run with other settings ({}); use another --out",
                    dir.display(),
                    p.display()
                )));
            }
            return Ok(());
        }
        let text =
            serde_json::to_string_pretty(self).map_err(|e| CliError::failed(e.to_string()))?;
        std::fs::write(&p, text).map_err(|e| CliError::failed(format!("{}: {e}", p.display())))
    }
}

/// How the image conditions of a Monte Carlo flight are chosen.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ConditionsMode {
    Fixed,
    Mixed,
}

/// The photos of a --textures folder, sorted by name.
fn texture_files(dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let v = vouch_hal::image::files_ending(dir, &["jpg", "jpeg", "png"])
        .map_err(|e| CliError::usage(format!("--textures {}: {e}", dir.display())))?;
    if v.is_empty() {
        return Err(CliError::usage(format!(
            "--textures {}: no jpg or png photos there",
            dir.display()
        )));
    }
    Ok(v)
}

/// What a flight of seed `seed` draws with `--conditions mixed`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MixedDraw {
    pub lighting: vouch_sim::Lighting,
    pub snr_db: f64,
    pub blur_px: f64,
    pub fps: f64,
}

/// Frames a mixed flight's camera drops.
pub const MIXED_DROPPED_FRACTION: f64 = 0.02;

pub fn mixed_draw(seed: u64) -> MixedDraw {
    let mut r = vouch_sim::rng::SplitMix64::new(seed ^ 0x3C0D_171C_0D5E_ED00);
    let all = vouch_sim::conditions::ALL_LIGHTING;
    let lighting = all[(r.next_u64() % all.len() as u64) as usize];
    MixedDraw {
        lighting,
        snr_db: r.range(10.0, 40.0),
        blur_px: r.range(0.0, 2.0),
        fps: if r.uniform() < 0.5 { 4.0 } else { 2.0 },
    }
}

/// What is kept of one flight.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FlightRecord {
    pub detector: String,
    pub lighting: String,
    pub seed: u64,
    /// The flight's figures of merit (as `vouch sim` reports them).
    #[serde(flatten)]
    pub summary: Summary,
    /// Final error as a percentage of the distance flown.
    #[serde(deserialize_with = "f64_or_nan")]
    pub drift_pct: f64,
    /// The same with the start's own error taken out (the first epoch's error subtracted):
    /// VO's drift alone. Not a number in a flight flown before it was kept.
    #[serde(default = "not_kept", deserialize_with = "f64_or_nan")]
    pub drift_from_start_pct: f64,
    /// The track's absolute trajectory error with the start's own error taken out (RMS over
    /// the epochs, [`TrackSummary::rmse_from_start_m`](crate::eval::record::TrackSummary)) as a
    /// percentage of the distance flown. Not a number in a flight flown before it was kept.
    #[serde(default = "not_kept", deserialize_with = "f64_or_nan")]
    pub ate_from_start_pct: f64,
    /// NEES of the last epoch (one independent χ²(2) sample per flight if honest).
    #[serde(deserialize_with = "f64_or_nan")]
    pub nees_final: f64,
    /// (distance flown, expanded horizontal uncertainty k·√(σn² + σe²)) every few epochs.
    pub growth: Vec<(f64, f64)>,
    /// The photo the flight flew over (with --textures).
    #[serde(default)]
    pub texture: Option<String>,
    /// What it drew (with --conditions mixed).
    #[serde(default)]
    pub mixed: Option<MixedDraw>,
}

fn flight_path(out: &Path, d: &str, l: &str, seed: u64) -> PathBuf {
    out.join("flights").join(format!("{d}_{l}_{seed}.json"))
}

/// The `vouch sim` arguments of one flight: the photo it draws from `textures` (the
/// --textures folder's, listed once) and, with --conditions mixed, its draws.
fn flight_args(
    a: &MonteCarloArgs,
    textures: &[PathBuf],
    det: &str,
    light: &str,
    seed: u64,
) -> Result<(SimArgs, Option<MixedDraw>), CliError> {
    let texture = (!textures.is_empty()).then(|| {
        let mut r = vouch_sim::rng::SplitMix64::new(seed ^ 0x7E87_0E5E);
        textures[(r.next_u64() % textures.len() as u64) as usize].clone()
    });
    let mut sa = SimArgs {
        detector: Some(
            crate::frontend::DetectorKind::parse(det).map_err(|e| CliError::usage(e.0))?,
        ),
        snr_db: a.snr_db,
        blur_px: a.blur_px,
        turbidity_per_m: a.turbidity_per_m,
        caustics: a.caustics,
        rock_deg: a.rock_deg,
        floor_tiles_m: a.floor_tiles_m,
        config: a.config.clone(),
        exact_calibration: a.exact_calibration,
        direct: a.direct,
        texture: texture.clone(),
        texture_m_per_px: a.texture_m_per_px,
        ..SimArgs::with_defaults(&a.mission, seed, a.out.clone())
    };
    let mixed = (a.conditions == ConditionsMode::Mixed).then(|| mixed_draw(seed));
    match mixed {
        Some(m) => {
            sa.lighting = m.lighting;
            sa.snr_db = Some(m.snr_db);
            sa.blur_px = m.blur_px;
            sa.fps = m.fps;
            sa.exposure_steps = true;
            sa.dropped_fraction = MIXED_DROPPED_FRACTION;
        }
        None => sa.lighting = vouch_sim::Lighting::parse(light).map_err(CliError::usage)?,
    }
    Ok((sa, mixed))
}

fn fly_one(
    a: &MonteCarloArgs,
    textures: &[PathBuf],
    det: &str,
    light: &str,
    seed: u64,
) -> Result<FlightRecord, CliError> {
    let (sa, mixed) = flight_args(a, textures, det, light, seed)?;
    let texture = sa.texture.clone();
    let s = settings(&sa)?;
    let k = s.config.uncertainty.coverage_k;
    let out = fly(&s, &mut |_, _| {}).map_err(|e| CliError::failed(e.to_string()))?;
    let sum = summarize(&out);
    let mut growth = Vec::new();
    let mut dist = 0.0;
    for (i, e) in out.epochs.iter().enumerate() {
        if i > 0 {
            let p = &out.epochs[i - 1];
            dist +=
                (e.truth_ned_m[0] - p.truth_ned_m[0]).hypot(e.truth_ned_m[1] - p.truth_ned_m[1]);
        }
        if i % 4 == 0 || i + 1 == out.epochs.len() {
            growth.push((dist, k * e.sigma_n_m.hypot(e.sigma_e_m)));
        }
    }
    let nees_final = out.epochs.last().and_then(|e| e.nees()).unwrap_or(f64::NAN);
    let pct_of_path = |m: f64| 100.0 * m / sum.track.distance_m.max(1e-9);
    Ok(FlightRecord {
        detector: det.into(),
        lighting: light.into(),
        seed,
        drift_pct: pct_of_path(sum.track.final_error_m),
        drift_from_start_pct: pct_of_path(sum.track.final_error_from_start_m),
        ate_from_start_pct: pct_of_path(sum.track.rmse_from_start_m),
        nees_final,
        growth,
        summary: sum,
        texture: texture.map(|t| {
            t.file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default()
        }),
        mixed,
    })
}

/// Statistics of one group of flights.
pub fn group_stats(recs: &[&FlightRecord]) -> serde_json::Value {
    let nees_final = mean(recs.iter().map(|r| r.nees_final));
    // mean of n independent χ²(2) values is χ²(2n)/n
    let [lo, hi] = mean_chi2_interval_95(recs.len(), 2.0);
    let failed: usize = recs.iter().map(|r| r.summary.failed_pairs).sum();
    let pairs: usize = recs
        .iter()
        .map(|r| r.summary.track.frames.saturating_sub(1))
        .sum();
    let mut st = json!({
        "flights": recs.len(),
        "failed_pairs": failed,
        "failed_pairs_fraction": failed as f64 / pairs.max(1) as f64,
        "gaps_bridged": recs.iter().map(|r| r.summary.gaps.bridged).sum::<u64>(),
        "drift_pct_median": median(recs.iter().map(|r| r.drift_pct)),
        "drift_pct_mean": mean(recs.iter().map(|r| r.drift_pct)),
        "final_error_m_mean": mean(recs.iter().map(|r| r.summary.track.final_error_m)),
        "max_error_m_mean": mean(recs.iter().map(|r| r.summary.track.max_error_m)),
        "rmse_m_mean": mean(recs.iter().map(|r| r.summary.track.rmse_m)),
        "coverage_k1": mean(recs.iter().map(|r| r.summary.track.coverage_k1)),
        "coverage_k2": mean(recs.iter().map(|r| r.summary.track.coverage_k2)),
        "coverage_k3": mean(recs.iter().map(|r| r.summary.track.coverage_k3)),
        "nees_mean": mean(recs.iter().map(|r| r.summary.track.nees_mean)),
        "nees_final_mean": nees_final,
        "nees_final_interval_95": [lo, hi],
        "nees_final_inside_interval": nees_final >= lo && nees_final <= hi,
        "accepted_by_ekf": mean(recs.iter().map(|r| r.summary.accepted_by_ekf)),
    });
    // flights resumed from a layout written before it was kept have none: no key (not a null,
    // nor a median of only some of the group's flights)
    if recs.iter().all(|r| r.drift_from_start_pct.is_finite()) {
        st["drift_from_start_pct_median"] =
            json!(median(recs.iter().map(|r| r.drift_from_start_pct)));
    }
    if recs.iter().all(|r| r.ate_from_start_pct.is_finite()) {
        st["ate_from_start_pct_median"] = json!(median(recs.iter().map(|r| r.ate_from_start_pct)));
    }
    // with VO's own heading: its error over the turns (absent when no flight turned)
    let per90: Vec<f64> = recs
        .iter()
        .flat_map(|r| r.summary.turns.iter().map(|t| t.error_per_90_deg))
        .collect();
    if let (false, Some(o)) = (per90.is_empty(), st.as_object_mut()) {
        o.insert("turns".into(), json!(per90.len()));
        o.insert(
            "turn_error_per_90_deg_median".into(),
            json!(median(per90.iter().copied())),
        );
        o.insert(
            "turn_error_per_90_deg_max".into(),
            json!(per90.iter().copied().fold(0.0, f64::max)),
        );
        o.insert(
            "turns_within_1_deg_per_90".into(),
            json!(per90.iter().filter(|e| **e <= 1.0).count() as f64 / per90.len() as f64),
        );
    }
    st
}

/// # Errors
/// Bad arguments; a flight that cannot be flown; output that cannot be written.
pub fn run(a: &MonteCarloArgs) -> Result<(), CliError> {
    if let Some(MonteCarloCommand::Merge { dirs, out }) = &a.command {
        return merge(dirs, out);
    }
    let dets: Vec<String> = a
        .detectors
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    let lights: Vec<String> = if a.conditions == ConditionsMode::Mixed {
        // each flight draws its own lighting: one group
        vec!["mixed".into()]
    } else {
        a.lighting
            .split(',')
            .map(|s| s.trim().to_string())
            .filter(|s| !s.is_empty())
            .collect()
    };
    if a.textures.is_some() && a.floor_tiles_m > 0.0 {
        return Err(CliError::usage(
            "--floor-tiles-m and --textures both choose the ground: give one",
        ));
    }
    let textures = match &a.textures {
        Some(d) => texture_files(d)?,
        None => Vec::new(),
    };
    if dets.is_empty() || lights.is_empty() || a.flights == 0 {
        return Err(CliError::usage(
            "need at least one detector, one lighting preset and one flight",
        ));
    }
    for d in &dets {
        crate::frontend::DetectorKind::parse(d).map_err(|e| CliError::usage(e.0))?;
    }
    for l in lights.iter().filter(|l| l.as_str() != "mixed") {
        vouch_sim::Lighting::parse(l).map_err(CliError::usage)?;
    }
    // the flights' other settings checked once, before any is flown, as `vouch sim` checks them
    settings(&flight_args(a, &textures, &dets[0], &lights[0], a.seed)?.0)?;
    std::fs::create_dir_all(a.out.join("flights"))
        .map_err(|e| CliError::failed(format!("{}: {e}", a.out.display())))?;
    let spec = RunSpec {
        flights: a.flights,
        detectors: dets.clone(),
        lighting: lights.clone(),
        mission: a.mission.clone(),
        seed: a.seed,
        snr_db: a.snr_db,
        blur_px: a.blur_px,
        turbidity_per_m: a.turbidity_per_m,
        caustics: a.caustics,
        rock_deg: a.rock_deg,
        floor_tiles_m: a.floor_tiles_m,
        config: a.config.as_ref().map(|p| p.display().to_string()),
        exact_calibration: a.exact_calibration,
        direct: a.direct,
        textures: a.textures.as_ref().map(|p| p.display().to_string()),
        texture_m_per_px: a.texture_m_per_px,
        conditions: match a.conditions {
            ConditionsMode::Fixed => "fixed".into(),
            ConditionsMode::Mixed => "mixed".into(),
        },
    };
    spec.claim(&a.out)?;
    let mut jobs = spec.jobs();
    if let Some((i, n)) = a.shard {
        jobs = jobs
            .into_iter()
            .enumerate()
            .filter(|(k, _)| k % n == i)
            .map(|(_, j)| j)
            .collect();
    }
    let todo: Vec<_> = jobs
        .iter()
        .filter(|(d, l, s)| !flight_path(&a.out, d, l, *s).exists())
        .cloned()
        .collect();
    let share = a
        .shard
        .map_or(String::new(), |(i, n)| format!(", shard {i}/{n}"));
    eprintln!(
        "montecarlo: {} flights ({} already done, {} to fly) of {}{share}",
        jobs.len(),
        jobs.len() - todo.len(),
        todo.len(),
        a.mission
    );
    let threads = a
        .jobs
        .unwrap_or_else(|| {
            std::thread::available_parallelism()
                .map(|n| n.get())
                .unwrap_or(1)
        })
        .max(1);
    // one OpenCV thread per flight: the flights are the parallelism
    opencv::core::set_num_threads(1).map_err(|e| CliError::failed(e.to_string()))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| CliError::failed(e.to_string()))?;
    let bar = ProgressBar::new(todo.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} flights, {elapsed} elapsed, ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = std::time::Instant::now();
    let errors: Vec<String> = pool.install(|| {
        todo.par_iter()
            .filter_map(|(d, l, s)| {
                let r = fly_one(a, &textures, d, l, *s).and_then(|rec| {
                    let text =
                        serde_json::to_string(&rec).map_err(|e| CliError::failed(e.to_string()))?;
                    let p = flight_path(&a.out, d, l, *s);
                    std::fs::write(&p, text)
                        .map_err(|e| CliError::failed(format!("{}: {e}", p.display())))
                });
                bar.inc(1);
                r.err().map(|e| format!("{d}/{l}/seed {s}: {}", e.msg))
            })
            .collect()
    });
    bar.finish_and_clear();
    let wall_s = started.elapsed().as_secs_f64();
    if !errors.is_empty() {
        return Err(CliError::failed(format!(
            "{} flights failed: {}",
            errors.len(),
            errors.join("; ")
        )));
    }
    if let Some((i, n)) = a.shard {
        eprintln!(
            "montecarlo: shard {i}/{n}: {} flights in {wall_s:.0} s with {threads} jobs into {}; combine the shards with `vouch montecarlo merge DIR… --out OUT`",
            todo.len(),
            a.out.display()
        );
        return Ok(());
    }
    let recs = gather(&spec, std::slice::from_ref(&a.out))?;
    let sp = write_summary(&spec, &recs, &a.out)?;
    let timing = json!({
        "flown_this_run": todo.len(),
        "wall_s_this_run": wall_s,
        "jobs": threads,
        "ms_per_frame_median": median(recs.iter().map(|r| r.summary.track.ms_per_frame_median)),
    });
    let tp = a.out.join("timing.json");
    std::fs::write(
        &tp,
        serde_json::to_string_pretty(&timing).unwrap_or_default(),
    )
    .map_err(|e| CliError::failed(format!("{}: {e}", tp.display())))?;
    eprintln!(
        "montecarlo: {} flights in {:.0} s with {} jobs; wrote {}, drift_boxplot.png, uncertainty_growth.png",
        todo.len(),
        wall_s,
        threads,
        sp.display()
    );
    Ok(())
}

/// Every flight of `spec`, read from the first of `dirs` that has it.
fn gather(spec: &RunSpec, dirs: &[PathBuf]) -> Result<Vec<FlightRecord>, CliError> {
    let mut recs: Vec<FlightRecord> = Vec::new();
    for (d, l, s) in &spec.jobs() {
        let Some(p) = dirs
            .iter()
            .map(|dir| flight_path(dir, d, l, *s))
            .find(|p| p.exists())
        else {
            return Err(CliError::failed(format!(
                "flight {d}/{l}/seed {s} is in none of {}: a shard has not finished",
                dirs.iter()
                    .map(|d| d.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        };
        let text = std::fs::read_to_string(&p)
            .map_err(|e| CliError::failed(format!("{}: {e}", p.display())))?;
        let r: FlightRecord = serde_json::from_str(&text).map_err(|e| {
            CliError::failed(format!("{}: {e} (delete it to fly again)", p.display()))
        })?;
        recs.push(r);
    }
    Ok(recs)
}

/// `vouch montecarlo merge`: the shards' flights into `out`, and the run's summary.
fn merge(dirs: &[PathBuf], out: &Path) -> Result<(), CliError> {
    let mut spec: Option<RunSpec> = None;
    for d in dirs {
        let p = d.join("run.json");
        let text = std::fs::read_to_string(&p).map_err(|e| {
            CliError::usage(format!(
                "{}: {e} (not a vouch montecarlo folder?)",
                p.display()
            ))
        })?;
        let here: RunSpec = serde_json::from_str(&text)
            .map_err(|e| CliError::failed(format!("{}: {e}", p.display())))?;
        match &spec {
            Some(s) if s != &here => {
                return Err(CliError::usage(format!(
                    "{} is another run than {} (their run.json differ)",
                    d.display(),
                    dirs[0].display()
                )))
            }
            Some(_) => {}
            None => spec = Some(here),
        }
    }
    let Some(spec) = spec else {
        return Err(CliError::usage("merge needs at least one folder"));
    };
    let recs = gather(&spec, dirs)?;
    std::fs::create_dir_all(out.join("flights"))
        .map_err(|e| CliError::failed(format!("{}: {e}", out.display())))?;
    spec.claim(out)?;
    for (d, l, s) in &spec.jobs() {
        let to = flight_path(out, d, l, *s);
        if to.exists() {
            continue;
        }
        if let Some(from) = dirs
            .iter()
            .map(|dir| flight_path(dir, d, l, *s))
            .find(|p| p.exists())
        {
            std::fs::copy(&from, &to)
                .map_err(|e| CliError::failed(format!("{}: {e}", to.display())))?;
        }
    }
    let sp = write_summary(&spec, &recs, out)?;
    eprintln!(
        "montecarlo merge: {} flights from {} folders; wrote {}",
        recs.len(),
        dirs.len(),
        sp.display()
    );
    Ok(())
}

/// The run's summary (the table on stdout, summary.json, the plots) from its flights; returns
/// the summary's path. Nothing in it depends on how or where the flights were flown.
fn write_summary(spec: &RunSpec, recs: &[FlightRecord], out: &Path) -> Result<PathBuf, CliError> {
    let (dets, lights) = (&spec.detectors, &spec.lighting);
    let mut groups = serde_json::Map::new();
    let mut boxes = Vec::new();
    let mut curves = Vec::new();
    let base_drift: Vec<f64> = lights
        .iter()
        .map(|l| {
            median(
                recs.iter()
                    .filter(|r| r.detector == dets[0] && &r.lighting == l)
                    .map(|r| r.drift_pct),
            )
        })
        .collect();
    println!(
        "{:8} {:11} {:>7} {:>10} {:>9} {:>9} {:>7} {:>7} {:>7} {:>7} {:>16} {:>9} {:>8}",
        "detector",
        "lighting",
        "flights",
        "drift_%med",
        "final_m",
        "max_m",
        "cov_k1",
        "cov_k2",
        "cov_k3",
        "NEES",
        "NEES_final[95%]",
        "vs_base_%",
        "failed_%"
    );
    for d in dets {
        for (li, l) in lights.iter().enumerate() {
            let g: Vec<&FlightRecord> = recs
                .iter()
                .filter(|r| &r.detector == d && &r.lighting == l)
                .collect();
            let mut st = group_stats(&g);
            let drift = st["drift_pct_median"].as_f64().unwrap_or(f64::NAN);
            let vs = 100.0 * (1.0 - drift / base_drift[li]);
            if let Some(o) = st.as_object_mut() {
                o.insert("drift_reduction_vs_baseline_pct".into(), json!(vs));
            }
            let iv = &st["nees_final_interval_95"];
            println!(
                "{:8} {:11} {:>7} {:>10.3} {:>9.3} {:>9.3} {:>7.3} {:>7.3} {:>7.3} {:>7.2} {:>5.2} [{:.2},{:.2}] {:>9.1} {:>8.1}",
                d,
                l,
                g.len(),
                drift,
                st["final_error_m_mean"].as_f64().unwrap_or(f64::NAN),
                st["max_error_m_mean"].as_f64().unwrap_or(f64::NAN),
                st["coverage_k1"].as_f64().unwrap_or(f64::NAN),
                st["coverage_k2"].as_f64().unwrap_or(f64::NAN),
                st["coverage_k3"].as_f64().unwrap_or(f64::NAN),
                st["nees_mean"].as_f64().unwrap_or(f64::NAN),
                st["nees_final_mean"].as_f64().unwrap_or(f64::NAN),
                iv[0].as_f64().unwrap_or(f64::NAN),
                iv[1].as_f64().unwrap_or(f64::NAN),
                vs,
                100.0 * st["failed_pairs_fraction"].as_f64().unwrap_or(f64::NAN)
            );
            boxes.push((
                format!("{d}/{l}"),
                g.iter().map(|r| r.drift_pct).collect::<Vec<_>>(),
            ));
            // median growth curve over the group's flights, epoch by epoch
            let len = g.iter().map(|r| r.growth.len()).min().unwrap_or(0);
            let curve: Vec<(f64, f64)> = (0..len)
                .map(|i| {
                    (
                        median(g.iter().map(|r| r.growth[i].0)),
                        median(g.iter().map(|r| r.growth[i].1)),
                    )
                })
                .collect();
            curves.push((format!("{d}/{l}"), curve));
            groups.insert(format!("{d}/{l}"), st);
        }
    }
    let first = format!("{}/{}", dets[0], lights[0]);
    let head = groups.get(&first).cloned().unwrap_or(json!({}));
    let all: Vec<&FlightRecord> = recs.iter().collect();
    let summary = json!({
        "configuration": first,
        "coverage_k2": head["coverage_k2"],
        "nees_mean": head["nees_mean"],
        "coverage_k1": head["coverage_k1"],
        "coverage_k3": head["coverage_k3"],
        "nees_final_mean": head["nees_final_mean"],
        "nees_final_interval_95": head["nees_final_interval_95"],
        "failed_pairs_fraction": head["failed_pairs_fraction"],
        "textures": spec.textures,
        "conditions": spec.conditions,
        "baseline_detector": dets[0],
        "mission": spec.mission,
        "flights_total": recs.len(),
        "all_flights": group_stats(&all),
        "groups": groups,
        "definitions": {
            "coverage_kN": "fraction of (epoch, axis) samples, north and east, with |error| <= N*sigma_axis; honest Gaussian: 0.683/0.954/0.997",
            "nees_mean": "mean over flights of the per-flight mean of e^T Sigma^-1 e (2-D); honest: 2",
            "nees_final_interval_95": "95 % interval of the mean of per-flight final-epoch NEES, chi2(2n)/n",
            "drift_pct": "final horizontal error / distance flown * 100",
            "drift_from_start_pct": "as drift_pct with the first epoch's error subtracted from the final one (vector difference): the track's own drift, without the start's drawn error (u_x0, u_y0)",
            "ate_from_start_pct": "absolute trajectory error of the track's own displacement: RMS over the epochs of |error - first epoch's error| / distance flown * 100 (the per-flight figure; the groups give its median)",
            "failed_pairs_fraction": "frame pairs without an estimate (or with a stale sensor) / pairs, over the group's flights",
            "turn_error_per_90_deg": "with VO's own heading (essential.rotation = vo): |VO's heading change - the true one| over a turn, scaled to 90 deg; in the groups when a flight turned",
        },
    });
    let sp = out.join("summary.json");
    std::fs::write(
        &sp,
        serde_json::to_string_pretty(&summary).unwrap_or_default(),
    )
    .map_err(|e| CliError::failed(format!("{}: {e}", sp.display())))?;
    crate::eval::plot::box_plot_png(
        &out.join("drift_boxplot.png"),
        &boxes,
        "drift: final error / distance [%]",
        "drift [%]",
    )
    .map_err(|e| CliError::failed(e.to_string()))?;
    crate::eval::plot::curves_png(
        &out.join("uncertainty_growth.png"),
        &curves,
        "expanded horizontal uncertainty k*sqrt(sn^2+se^2), median over flights",
        "distance flown [m]",
        "U = k sigma [m]",
    )
    .map_err(|e| CliError::failed(e.to_string()))?;
    Ok(sp)
}
