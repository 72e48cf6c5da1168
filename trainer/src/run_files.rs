//! Where a run directory keeps each of its files, and the scenario it
//! trained on: the layout that everything reading a run (loading a
//! policy, export, reproduce, the collectors) shares, below the trainers
//! ([`crate::run_dir`] creates and runs them and re-exports these).

use crate::config::TrainConfig;
use crate::error::TrainError;
use std::path::{Path, PathBuf};
use swarmpilot_sim::Scenario;

/// The checkpoint of a run directory.
pub fn checkpoint_path(dir: &Path) -> PathBuf {
    dir.join("checkpoint.safetensors")
}

/// The per-iteration log of a run directory.
pub fn metrics_path(dir: &Path) -> PathBuf {
    dir.join("metrics.jsonl")
}

/// The configuration of a run directory.
pub fn config_path(dir: &Path) -> PathBuf {
    dir.join("config.toml")
}

/// The scenario a run on disk trained on: its `scenario.toml` (every key,
/// written when the run started), or for a run older than that file the
/// scenario its config names.
pub fn run_scenario(dir: &Path, cfg: &TrainConfig) -> Result<Scenario, TrainError> {
    let p = crate::provenance::scenario_path(dir);
    let spec = if p.is_file() {
        p.display().to_string()
    } else {
        cfg.scenario.clone()
    };
    Scenario::load(&spec).map_err(|e| TrainError::Run {
        path: dir.display().to_string(),
        reason: format!("its scenario: {e}"),
    })
}

/// The scenario `cfg` names, loaded (for tests, which build trainers
/// without a CLI in front).
#[cfg(test)]
pub(crate) fn named_scenario(cfg: &TrainConfig) -> Scenario {
    Scenario::load(&cfg.scenario).expect("the test config names a scenario")
}
