//! `swarmpilot plot`: learning curves of several runs, one line (mean) and
//! band (± 1 s.d.) per configuration: runs whose `config.toml` agree on
//! everything but the seed and the budget are pooled.

use super::CliError;
use crate::plot::{compare_runs, Metric};
use crate::run_dir::pool_runs;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `swarmpilot plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Run directories.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Metric to plot.
    #[arg(long, value_enum, default_value = "coverage")]
    metric: Metric,
    /// PNG file to write.
    #[arg(long)]
    out: PathBuf,
}

/// Runs `swarmpilot plot`.
pub fn run(a: PlotArgs) -> Result<(), CliError> {
    let sets = pool_runs(&a.dirs)?;
    compare_runs(&sets, a.metric, &a.out).map_err(CliError::Runtime)?;
    eprintln!(
        "swarmpilot: wrote {} ({} runs, {} configurations)",
        a.out.display(),
        a.dirs.len(),
        sets.len()
    );
    Ok(())
}
