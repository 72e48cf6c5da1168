//! `swarmpilot export`: a run's actor quantised to an int8 policy blob
//! ([`crate::export`]); prints what was written and the float-vs-int8
//! action error.

use super::CliError;
use crate::export::{export, ExportOptions};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `swarmpilot export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Run directory (reads DIR/checkpoint.safetensors).
    pub dir: PathBuf,
    /// Blob to write (default DIR/policy.blob).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Episodes of float-policy rollouts to calibrate on.
    #[arg(long, default_value_t = 32, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub calibration_episodes: u64,
    /// Held-out episodes on which the action error is measured.
    #[arg(long, default_value_t = 16, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub test_episodes: u64,
    /// Seed of the calibration episodes (the test episodes use seed + 1).
    #[arg(long, default_value_t = 1_000_003)]
    pub seed: u64,
    /// Scenario to roll out on (default: the run's).
    #[arg(long)]
    pub scenario: Option<String>,
}

/// Runs `swarmpilot export`.
pub fn run(a: ExportArgs) -> Result<(), CliError> {
    let report = export(&ExportOptions {
        dir: a.dir,
        out: a.out,
        calibration_episodes: a.calibration_episodes,
        test_episodes: a.test_episodes,
        seed: a.seed,
        scenario: a
            .scenario
            .as_deref()
            .map(swarmpilot_sim::Scenario::load)
            .transpose()?,
    })?;
    println!(
        "{}",
        serde_json::to_string(&report).expect("the report serialises")
    );
    Ok(())
}
