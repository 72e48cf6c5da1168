//! Retraining a run from its own files, and checking it bit for bit.
//!
//! A run directory's `config.toml` and `scenario.toml` name every key
//! ([`crate::provenance`]), so the run they describe can be trained again
//! without today's defaults leaking in. [`reproduce`] does that into a new
//! directory and compares the result with the original: every checkpoint
//! tensor, the training state, the config, and every metric of every
//! iteration (wall-clock fields aside). With the binary the run recorded
//! (same commit, clean tree) they must be the same bit for bit.

use crate::checkpoint;
use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::metrics::IterationMetrics;
use crate::provenance::{self, scenario_path, Build};
use crate::run_dir::{checkpoint_path, config_path, create_run, read_metrics, run_training};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// What [`reproduce`] found.
#[derive(Clone, Debug, Serialize)]
pub struct ReproduceReport {
    /// The run reproduced.
    pub run: PathBuf,
    /// Where it was retrained.
    pub out: PathBuf,
    /// The commit the run's first session recorded (`None`: no provenance).
    pub recorded_commit: Option<String>,
    /// This binary.
    pub build: Build,
    /// This binary is the recorded one (same commit, neither dirty).
    pub same_binary: bool,
    /// Iterations retrained.
    pub iterations: u64,
    /// Every tensor, the state, the config and every metric agree.
    pub identical: bool,
    /// What differs, when something does.
    pub differences: Vec<String>,
}

/// A metric record without its wall-clock fields.
fn timeless(m: &IterationMetrics) -> IterationMetrics {
    IterationMetrics {
        steps_per_s: 0.0,
        wall_s: 0.0,
        rollout_s: 0.0,
        update_s: 0.0,
        ..m.clone()
    }
}

/// Retrains the run in `run` into `out` (which must not hold a run) from
/// its `config.toml` and `scenario.toml`, and compares the two.
pub fn reproduce(run: &Path, out: &Path) -> Result<ReproduceReport, TrainError> {
    let cpath = config_path(run);
    let text = std::fs::read_to_string(&cpath).map_err(|e| TrainError::Run {
        path: cpath.display().to_string(),
        reason: format!("cannot read: {e}"),
    })?;
    let mut cfg = TrainConfig::from_stored_toml(&text, &cpath.display().to_string())
        .map_err(TrainError::Config)?;
    let spath = scenario_path(run);
    if spath.exists() {
        cfg.scenario = spath.display().to_string();
    }
    let recorded = provenance::read(run)?;
    let recorded_build = recorded
        .as_ref()
        .and_then(|p| p.sessions.first())
        .map(|s| s.build.clone());
    let build = Build::current();
    let same_binary = recorded_build
        .as_ref()
        .is_some_and(|b| b.git_commit == build.git_commit && !b.git_dirty && !build.git_dirty);
    let sc = crate::run_dir::run_scenario(run, &cfg)?;
    let mut t = create_run(out, cfg, sc)?;
    run_training(t.as_mut(), out, |_, _| {})?;
    let mut differences = checkpoint::differences(&checkpoint_path(run), &checkpoint_path(out))?;
    let (ma, mb) = (read_metrics(run)?, read_metrics(out)?);
    if ma.len() != mb.len() {
        differences.push(format!(
            "{} iterations logged, {} retrained",
            ma.len(),
            mb.len()
        ));
    }
    if let Some((a, _)) = ma.iter().zip(&mb).find(|(a, b)| {
        serde_json::to_value(timeless(a)).ok() != serde_json::to_value(timeless(b)).ok()
    }) {
        differences.push(format!("metrics first differ at iteration {}", a.iteration));
    }
    Ok(ReproduceReport {
        run: run.to_path_buf(),
        out: out.to_path_buf(),
        recorded_commit: recorded_build.map(|b| b.git_commit),
        build,
        same_binary,
        iterations: t.iteration(),
        identical: differences.is_empty(),
        differences,
    })
}
