//! `swarmpilot plot`: learning curves of several runs, one line (mean) and
//! band (± 1 s.d.) per configuration: runs whose `config.toml` agree on
//! everything but the seed and the budget are pooled.

use super::CliError;
use crate::config::TrainConfig;
use crate::plot::{compare_runs, Metric, RunSet};
use crate::run_dir::read_metrics;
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
    let mut sets: Vec<RunSet> = Vec::new();
    let mut keys: Vec<TrainConfig> = Vec::new();
    for dir in &a.dirs {
        let cfg = TrainConfig::load(&dir.join("config.toml")).map_err(CliError::Input)?;
        let metrics = read_metrics(dir)?;
        let key = TrainConfig {
            seed: 0,
            episodes: 1,
            ..cfg.clone()
        };
        match keys.iter().position(|k| *k == key) {
            Some(i) => sets[i].runs.push(metrics),
            None => {
                let mut label = format!("{} {}", cfg.label(), cfg.scenario);
                let same = sets.iter().filter(|s| s.label.starts_with(&label)).count();
                if same > 0 {
                    label.push_str(&format!(" (config {})", same + 1));
                }
                keys.push(key);
                sets.push(RunSet {
                    label,
                    runs: vec![metrics],
                });
            }
        }
    }
    compare_runs(&sets, a.metric, &a.out).map_err(CliError::Runtime)?;
    eprintln!(
        "swarmpilot: wrote {} ({} runs, {} configurations)",
        a.out.display(),
        a.dirs.len(),
        sets.len()
    );
    Ok(())
}
