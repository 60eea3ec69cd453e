//! The command line: argument types and the commands.

pub mod bench;
pub mod bench_forward;
pub mod bench_frontend;
pub mod calibrate;
pub mod characterize;
pub mod doctor;
pub mod eval;
pub mod eval_survey;
pub mod model;
pub mod montecarlo;
pub mod pair;
pub mod replay;
pub mod replay_mcap;
pub mod run;
pub mod sensitivity;
pub mod sim;
pub mod tune;

use clap::{Parser, Subcommand};

/// vouch — monocular visual odometry with an honestly stated, recursively propagated position
/// uncertainty, for UAV/UUV companion computers.
#[derive(Parser, Debug)]
#[command(name = "vouch", version, about, long_about = None, allow_negative_numbers = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Displacement (with uncertainty) of the camera between two images of flat ground.
    Pair(pair::PairArgs),
    /// Closed-form uncertainty models (thesis eq 2.4–2.6).
    Model(model::ModelArgs),
    /// Fly a simulated vehicle (software in the loop) and run vouch against it.
    Sim(sim::SimArgs),
    /// Many seeded simulated flights: drift, coverage and NEES per detector and lighting.
    Montecarlo(montecarlo::MonteCarloArgs),
    /// Run on the vehicle: camera, MAVLink bridge and estimator over iceoryx2.
    Run(run::RunArgs),
    /// Print the pose and health a running `vouch run` publishes.
    Monitor(run::MonitorArgs),
    /// Benchmarks: `vouch bench transport` (frames through iceoryx2), `vouch bench frontend`
    /// (the front end on a folder of frames).
    Bench(bench::BenchArgs),
    /// A dataset against its truth: a forward/underwater sequence (essential matrix), or a real
    /// nadir flight (images/ + frames.csv) against GPS.
    Eval(eval::EvalArgs),
    /// Genetic search for the essential-matrix RANSAC threshold τ (thesis section 2.3.3).
    Tune(tune::TuneArgs),
    /// Read a telemetry log (tlog), count its messages and corrupt frames, feed the bridge.
    Replay(replay::ReplayArgs),
    /// Type A keypoint uncertainty per detector (thesis Table 2.4 procedure).
    Characterize(characterize::CharacterizeArgs),
    /// Each uncertainty source's contribution over a flight, and what halving it buys.
    Sensitivity(sensitivity::SensitivityArgs),
    /// Camera intrinsics and their σ from checkerboard photos, or from an OpenCV/ROS/Kalibr file, as vouch TOML.
    #[command(long_about = calibrate::LONG_ABOUT, after_help = calibrate::EXAMPLES)]
    Calibrate(calibrate::CalibrateArgs),
    /// Check the autopilot's setup for vouch's poses (parameters, streams, firmware), live or from a log.
    #[command(long_about = doctor::LONG_ABOUT, after_help = doctor::EXAMPLES)]
    Doctor(doctor::DoctorArgs),
}

/// Error of a command: a message for people and an exit code for scripts.
#[derive(Debug)]
pub struct CliError {
    pub msg: String,
    pub code: i32,
}

impl CliError {
    pub fn usage(msg: impl Into<String>) -> Self {
        Self {
            msg: msg.into(),
            code: 2,
        }
    }
    pub fn failed(msg: impl Into<String>) -> Self {
        Self {
            msg: msg.into(),
            code: 1,
        }
    }
}

/// `--record FILE.mcap` and its options (`vouch run`, `vouch sim`, `vouch replay`).
#[derive(clap::Args, Debug, Clone)]
pub struct RecordArgs {
    /// Record a flight log (MCAP: opens in Foxglove, Rerun or the `mcap` tools): every frame's
    /// sensors, status and estimate, every pose with its covariance, health, the MAVLink vouch
    /// sent, and the frames. `vouch replay --mcap FILE` re-runs the estimator on it.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<std::path::PathBuf>,
    /// Keep the image of every N-th frame (1 = all, 0 = none; the other channels always have
    /// every frame). A replay needs every frame's image to reproduce the poses.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub record_image_every: u32,
    /// Image format in the flight log: png (lossless: a replay reproduces the poses exactly) or
    /// jpeg (2.5× smaller on the SITL delivery flight; a replay is then close, not identical).
    #[arg(long, value_enum, default_value_t = crate::flightlog::ImageFormat::Png)]
    pub record_format: crate::flightlog::ImageFormat,
}

impl RecordArgs {
    /// Opens the flight log, if `--record` was given. `blocking`: offline runs wait for the
    /// writer; live runs drop (and count) what it cannot keep up with.
    ///
    /// # Errors
    /// The file cannot be created, or the configuration not written.
    pub fn open(
        &self,
        cfg: &crate::config::Config,
        blocking: bool,
    ) -> Result<Option<crate::flightlog::FlightLog>, CliError> {
        let Some(path) = &self.record else {
            return Ok(None);
        };
        let toml = toml::to_string(cfg)
            .map_err(|e| CliError::failed(format!("cannot write the configuration: {e}")))?;
        let opts = crate::flightlog::RecordOptions {
            image_every: self.record_image_every,
            image_format: self.record_format,
            blocking,
        };
        crate::flightlog::FlightLog::create(path, opts, &toml)
            .map(Some)
            .map_err(|e| CliError::failed(e.to_string()))
    }
}

/// Closes a flight log and prints what it holds (stderr), or says why it failed.
///
/// # Errors
/// The writer failed.
pub fn finish_record(
    log: Option<crate::flightlog::FlightLog>,
) -> Result<Option<crate::flightlog::LogSummary>, CliError> {
    let Some(log) = log else { return Ok(None) };
    let sum = log.finish().map_err(|e| CliError::failed(e.to_string()))?;
    let n: u64 = sum.messages.values().sum();
    eprintln!(
        "record: {} ({} messages, {:.1} MB{})",
        sum.path.display(),
        n,
        sum.bytes as f64 / 1e6,
        match (sum.dropped, sum.images_shed) {
            (0, 0) => String::new(),
            (d, i) => format!(
                ", {i} images shed and {d} messages dropped: the writer did not keep up (try --record-format jpeg or --record-image-every N)"
            ),
        }
    );
    Ok(Some(sum))
}

/// A ground model chosen on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum GroundModel {
    /// Eq 2.1–2.6: mean disparity scaled by altitude; assumes a nadir camera.
    Nadir,
    /// Eq 2.10–2.16: per-keypoint rays with attitude, intersected with the ground.
    Attitude,
}

/// Applies the command-line overrides shared by the commands to a configuration: the detector
/// of the configured pipeline, and the ground model.
pub fn apply_overrides(
    cfg: &mut crate::config::Config,
    detector: Option<crate::frontend::DetectorKind>,
    model: Option<GroundModel>,
) {
    if let Some(d) = detector {
        if cfg.model == crate::config::ModelChoice::Essential {
            cfg.essential.detector = d;
        } else {
            cfg.frontend.detector = d;
        }
    }
    if let Some(m) = model {
        cfg.model = match m {
            GroundModel::Nadir => crate::config::ModelChoice::Nadir,
            GroundModel::Attitude => crate::config::ModelChoice::Attitude,
        };
    }
}

/// Runs a parsed command line.
///
/// # Errors
/// A message and exit code.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Pair(a) => pair::run(&a),
        Command::Model(a) => model::run(&a),
        Command::Sim(a) => sim::run(&a),
        Command::Montecarlo(a) => montecarlo::run(&a),
        Command::Sensitivity(a) => sensitivity::run(&a),
        Command::Characterize(a) => characterize::run(&a),
        Command::Eval(a) => eval::run(&a),
        Command::Tune(a) => tune::run(&a),
        Command::Run(a) => run::run(&a),
        Command::Monitor(a) => run::monitor(&a),
        Command::Bench(a) => bench::run(&a),
        Command::Replay(a) => replay::run(&a),
        Command::Doctor(a) => doctor::run(&a),
        Command::Calibrate(a) => calibrate::run(&a),
    }
}
