//! Running planned runs: one (train or resume, evaluate, export, write
//! `result.json`), or every unfinished one of a directory, here, side by
//! side on threads of this process.

use super::Job;
use crate::config::{Algo, TrainConfig};
use crate::error::{io_at as io, TrainError};
use crate::evaluation::{eval_json, load_policy};
use crate::export::{export, ExportOptions};
use crate::fsutil::write_atomic;
use crate::progress::{Progress, Reporter};
use crate::provenance::cpu_model;
use crate::run_dir::{checkpoint_path, draw_curves, restart_run, resume_run, run_training};
use serde_json::{json, Value};
use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;
use swarmpilot_sim::Scenario;

/// A run's `result.json` (what [`run_one`] writes last), or `None` while
/// the run is unfinished.
pub fn read_result(run_dir: &Path) -> Result<Option<Value>, TrainError> {
    let rp = run_dir.join("result.json");
    if !rp.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&rp).map_err(io(&rp))?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| TrainError::Config(format!("{}: {e}", rp.display())))
}

/// A run's `job.toml`: what it evaluates once trained.
pub fn read_job(dir: &Path) -> Result<Job, TrainError> {
    let jpath = dir.join("job.toml");
    let jtext = std::fs::read_to_string(&jpath)
        .map_err(|e| TrainError::Config(format!("cannot read {}: {e}", jpath.display())))?;
    toml::from_str(&jtext).map_err(|e| TrainError::Config(format!("{}: {e}", jpath.display())))
}

/// The final policy in `dir` on each of the job's evaluation scenarios,
/// on the job's episodes: `result.json`'s `eval`. The training scenario is
/// read from the run's own `scenario.toml` where it has one (a study names
/// that file by the absolute path it was planned at, which a published or
/// moved run no longer has).
pub fn job_evaluations(
    dir: &Path,
    job: &Job,
) -> Result<serde_json::Map<String, Value>, TrainError> {
    let spec = dir.display().to_string();
    let own = crate::provenance::scenario_path(dir);
    let mut evals = serde_json::Map::new();
    for s in &job.eval_scenarios {
        let sc = if *s == job.scenario && own.is_file() {
            Scenario::load(&own.display().to_string())?
        } else {
            Scenario::load(s)?
        };
        let mut p = load_policy(&spec, &sc, job.eval_seed)?;
        evals.insert(
            s.clone(),
            eval_json(&sc, p.as_mut(), job.eval_episodes, job.eval_seed)?,
        );
    }
    Ok(evals)
}

/// Seed of the rollouts a job's export calibrates and tests its blob on.
pub const EXPORT_SEED: u64 = 1_000_003;

/// How a job exports the run in `dir` to `dir/policy.blob`.
pub fn job_export(dir: &Path, job: &Job) -> ExportOptions {
    ExportOptions {
        dir: dir.to_path_buf(),
        out: Some(dir.join("policy.blob")),
        calibration_episodes: job.export_episodes[0],
        test_episodes: job.export_episodes[1],
        seed: EXPORT_SEED,
        scenario: None,
    }
}

/// `swarmpilot experiment --run-one`: trains (or resumes) the run in `dir`, evaluates it and
/// writes `result.json`.
pub fn run_one(dir: &Path, progress: Reporter<'_>) -> Result<(), TrainError> {
    let result_path = dir.join("result.json");
    if result_path.exists() {
        progress(Progress::Skipped { dir });
        return Ok(());
    }
    let job = read_job(dir)?;
    let t0 = Instant::now();
    let mut t = if checkpoint_path(dir).exists() {
        resume_run(dir, None)?
    } else {
        let cfg = TrainConfig::load(&dir.join("config.toml")).map_err(TrainError::Config)?;
        let sc = Scenario::load(&cfg.scenario)?;
        restart_run(dir, cfg, sc)?
    };
    let (cfg, trained) = (t.config().clone(), t.scenario().clone());
    run_training(t.as_mut(), dir, |_, _| {})?;
    let train_s = t0.elapsed().as_secs_f64();
    let metrics = draw_curves(
        dir,
        &format!("{} {} seed {}", job.label, job.scenario, job.seed),
    )?;
    let evals = job_evaluations(dir, &job)?;
    let (mut int8, mut exported) = (Value::Null, Value::Null);
    if job.export && cfg.algo != Algo::Qmix {
        let blob = dir.join("policy.blob");
        let report = export(&job_export(dir, &job))?;
        exported = serde_json::to_value(report).expect("the report serialises");
        let mut p = load_policy(&blob.display().to_string(), &trained, job.eval_seed)?;
        int8 = eval_json(&trained, p.as_mut(), job.eval_episodes, job.eval_seed)?;
    }
    let last = metrics.last().cloned().unwrap_or_default();
    let result = json!({
        "label": job.label,
        "algo": cfg.algo.name(),
        "scenario": job.scenario,
        "seed": job.seed,
        "config": "config.toml",
        "train": {
            "iterations": last.iteration,
            "episodes": last.episodes,
            "env_steps": last.env_steps,
            "agent_steps": last.agent_steps,
            "wall_s_this_process": train_s,
        },
        "eval_seed": job.eval_seed,
        "eval_episodes": job.eval_episodes,
        "eval": Value::Object(evals),
        "int8": int8,
        "export": exported,
        "host": cpu_model(),
        "provenance": crate::provenance::read(dir)?,
    });
    let text = serde_json::to_string_pretty(&result).expect("result serialises");
    write_atomic(&result_path, text.as_bytes()).map_err(io(&result_path))?;
    progress(Progress::Finished { dir });
    Ok(())
}

/// Stack of each thread that runs jobs: a training's deepest call chain
/// (candle's backward pass over the attention graph) wants more than a
/// spawned thread's 2 MiB default.
pub const JOB_STACK_BYTES: usize = 64 << 20;

/// Runs every run directory here (`dir/RUN` for each of `run_dirs`) that
/// has no `result.json` yet, `jobs` at a time, each on its own thread in
/// this process ([`run_one`], its events written to the run's `log.txt`);
/// returns the failures. A run that fails or panics is reported and the
/// others go on. (A cluster runs the same [`run_one`] through
/// `commands.txt`, one process per run.)
pub fn run_all(
    dir: &Path,
    run_dirs: &[String],
    jobs: usize,
    progress: Reporter<'_>,
) -> Result<Vec<String>, TrainError> {
    let todo: Vec<PathBuf> = run_dirs
        .iter()
        .map(|r| dir.join(r))
        .filter(|d| !d.join("result.json").exists())
        .collect();
    let total = run_dirs.len();
    progress(Progress::Plan {
        total,
        finished: total - todo.len(),
        jobs,
    });
    let queue = Mutex::new(todo.into_iter());
    let failed = Mutex::new(Vec::new());
    let done = AtomicUsize::new(0);
    let t0 = Instant::now();
    std::thread::scope(|s| -> Result<(), TrainError> {
        for k in 0..jobs.max(1) {
            std::thread::Builder::new()
                .name(format!("job{k}"))
                .stack_size(JOB_STACK_BYTES)
                .spawn_scoped(s, || loop {
                    let next = queue.lock().expect("queue lock").next();
                    let Some(rd) = next else { break };
                    let outcome = run_logged(&rd);
                    let k = done.fetch_add(1, Ordering::SeqCst) + 1;
                    match outcome {
                        Ok(()) => progress(Progress::RunDone {
                            dir: &rd,
                            k,
                            elapsed_s: t0.elapsed().as_secs_f64(),
                        }),
                        Err(why) => {
                            progress(Progress::RunFailed {
                                dir: &rd,
                                why: &why,
                            });
                            failed
                                .lock()
                                .expect("failed lock")
                                .push(format!("{}: {why}", rd.display()));
                        }
                    }
                })
                .map_err(|e| TrainError::Failed(format!("cannot start a job thread: {e}")))?;
        }
        Ok(())
    })?;
    Ok(failed.into_inner().expect("failed lock"))
}

/// [`run_one`] with its events written to `rd/log.txt`, an error or a
/// panic turned into the reason it failed.
fn run_logged(rd: &Path) -> Result<(), String> {
    let log_path = rd.join("log.txt");
    let log = std::fs::File::create(&log_path)
        .map_err(|e| format!("cannot write {}: {e}", log_path.display()))?;
    let log = Mutex::new(log);
    let say = |line: &dyn std::fmt::Display| {
        // The log is a convenience: a full disk shows up in the run's own writes.
        let _ = writeln!(log.lock().expect("log lock"), "{line}");
    };
    let report = |p: Progress<'_>| say(&p);
    let see = format!("see {}", log_path.display());
    match catch_unwind(AssertUnwindSafe(|| run_one(rd, &report))) {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => {
            say(&format_args!("swarmpilot: error: {e}"));
            Err(format!("{e} ({see})"))
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic".into());
            say(&format_args!("swarmpilot: panicked: {what}"));
            Err(format!("panicked: {what} ({see})"))
        }
    }
}

/// `Ok` when no run failed, else one error listing the failures.
pub fn failures(failed: Vec<String>) -> Result<(), TrainError> {
    if failed.is_empty() {
        Ok(())
    } else {
        Err(TrainError::Failed(format!(
            "{} run(s) failed: {}",
            failed.len(),
            failed.join("; ")
        )))
    }
}
