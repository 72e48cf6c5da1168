//! Retraining a run from its own files, and checking it bit for bit.
//!
//! A run directory's `config.toml` and `scenario.toml` name every key
//! ([`crate::provenance`]), so the run they describe can be trained again
//! without today's defaults leaking in. [`reproduce`] does that into a new
//! directory and compares the result with whatever the original kept:
//! every checkpoint tensor, the training state and the config (where the
//! checkpoint is there), every metric of every iteration (wall-clock
//! fields aside), and for a planned run (a published one keeps no
//! checkpoint) its `result.json` evaluation on every scenario it lists and
//! its int8 blob, byte for byte. With the binary the run recorded (same
//! commit, clean tree) they must be the same bit for bit.

use crate::checkpoint;
use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::experiment::runner::{job_evaluations, job_export, read_job, read_result};
use crate::export::export;
use crate::metrics::IterationMetrics;
use crate::provenance::{self, scenario_path, Build};
use crate::run_dir::{checkpoint_path, config_path, create_run, read_metrics, run_training};
use serde::Serialize;
use serde_json::Value;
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
    /// What was compared: `checkpoint`, `metrics`, `eval SC`, `int8 blob`.
    pub compared: Vec<String>,
    /// Everything compared agrees.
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
    let (mut compared, mut differences) = (Vec::new(), Vec::new());
    if checkpoint_path(run).is_file() {
        differences = checkpoint::differences(&checkpoint_path(run), &checkpoint_path(out))?;
        compared.push("checkpoint".to_string());
    }
    let (ma, mb) = (read_metrics(run)?, read_metrics(out)?);
    compared.push(format!("metrics ({} iterations)", ma.len()));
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
    if run.join("job.toml").is_file() {
        planned_outputs(run, out, &mut compared, &mut differences)?;
    }
    Ok(ReproduceReport {
        run: run.to_path_buf(),
        out: out.to_path_buf(),
        recorded_commit: recorded_build.map(|b| b.git_commit),
        build,
        same_binary,
        iterations: t.iteration(),
        compared,
        identical: differences.is_empty(),
        differences,
    })
}

/// A planned run's outputs redone in `out` and compared with `run`'s: the
/// evaluation on every scenario of its `job.toml` against its
/// `result.json`, and its int8 blob when it kept one.
fn planned_outputs(
    run: &Path,
    out: &Path,
    compared: &mut Vec<String>,
    differences: &mut Vec<String>,
) -> Result<(), TrainError> {
    let job = read_job(run)?;
    std::fs::copy(run.join("job.toml"), out.join("job.toml"))
        .map_err(|e| TrainError::Io(format!("{}: {e}", out.join("job.toml").display())))?;
    if let Some(result) = read_result(run)? {
        for (sc, got) in job_evaluations(out, &job)? {
            compared.push(format!("eval {sc}"));
            // Compared as `result.json` holds it: written out and read back
            // (serde_json's float parsing is not an exact inverse of its
            // printing, so a fresh value is put through the same text).
            let got: Value = serde_json::from_str(&got.to_string()).expect("JSON reads back");
            if result["eval"].get(&sc) != Some(&got) {
                differences.push(format!("the evaluation on {sc} differs from result.json"));
            }
        }
    }
    let blob = run.join("policy.blob");
    if blob.is_file() {
        export(&job_export(out, &job))?;
        compared.push("int8 blob".to_string());
        let same = std::fs::read(&blob).ok() == std::fs::read(out.join("policy.blob")).ok();
        if !same {
            differences.push("the int8 blob differs".to_string());
        }
    }
    Ok(())
}
