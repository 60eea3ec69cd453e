//! The command line: argument types and the commands.

pub mod model;
pub mod pair;
pub mod sim;

use clap::{Parser, Subcommand};

/// vouch — monocular visual odometry with an honestly stated, recursively propagated position
/// uncertainty, for UAV/UUV companion computers.
#[derive(Parser, Debug)]
#[command(name = "vouch", version, about, long_about = None)]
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

/// Runs a parsed command line.
///
/// # Errors
/// A message and exit code.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Pair(a) => pair::run(&a),
        Command::Model(a) => model::run(&a),
        Command::Sim(a) => sim::run(&a),
    }
}
