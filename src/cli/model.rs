//! `vouch model recursive`: the closed form of eq 2.5/2.6 (thesis Figure 2.7).

use super::CliError;
use crate::core::recursive::{metres_per_px, recursion};
use clap::{Args, Subcommand};

#[derive(Args, Debug)]
pub struct ModelArgs {
    #[command(subcommand)]
    pub which: ModelCommand,
}

#[derive(Subcommand, Debug)]
pub enum ModelCommand {
    /// u_x(i) = √(i·u²_Δp·(μ/f)²·h² + u²_x(0)) for i = 0…steps, and U = k·u.
    Recursive(RecursiveArgs),
}

#[derive(Args, Debug)]
pub struct RecursiveArgs {
    /// Focal length f, mm.
    #[arg(long)]
    pub focal_mm: f64,
    /// Pixel pitch μ, µm.
    #[arg(long)]
    pub pixel_um: f64,
    /// Flight altitude h, m.
    #[arg(long)]
    pub altitude_m: f64,
    /// Initial position uncertainty u_x(0), m.
    #[arg(long, default_value_t = 0.1)]
    pub u0_m: f64,
    /// Disparity uncertainty u_Δp per estimate, px.
    #[arg(long)]
    pub u_dp_px: f64,
    /// Number of position estimates.
    #[arg(long, default_value_t = 20)]
    pub steps: u32,
    /// Coverage factor k.
    #[arg(long, default_value_t = 2.0)]
    pub k: f64,
    /// Print a JSON array of {step, u_m, U_m}.
    #[arg(long)]
    pub json: bool,
}

/// # Errors
/// Non-positive or non-finite arguments.
pub fn run(a: &ModelArgs) -> Result<(), CliError> {
    match &a.which {
        ModelCommand::Recursive(r) => {
            for (name, v) in [
                ("--focal-mm", r.focal_mm),
                ("--pixel-um", r.pixel_um),
                ("--altitude-m", r.altitude_m),
                ("--k", r.k),
            ] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(CliError::usage(format!(
                        "{name} must be a positive number, got {v}"
                    )));
                }
            }
            if !(r.u0_m >= 0.0 && r.u_dp_px >= 0.0) {
                return Err(CliError::usage("--u0-m and --u-dp-px must be ≥ 0"));
            }
            let m = metres_per_px(r.focal_mm, r.pixel_um, r.altitude_m);
            let pts = recursion(r.steps, r.u_dp_px, m, r.u0_m, r.k);
            if r.json {
                let s = serde_json::to_string_pretty(&pts)
                    .map_err(|e| CliError::failed(e.to_string()))?;
                println!("{s}");
            } else {
                println!(
                    "# eq 2.6: {m:.5} m per px of disparity at {} m; k = {}",
                    r.altitude_m, r.k
                );
                println!("{:>5} {:>10} {:>10}", "step", "u_m", "U_m");
                for p in pts {
                    println!("{:>5} {:>10.4} {:>10.4}", p.step, p.u_m, p.big_u_m);
                }
            }
            Ok(())
        }
    }
}
