//! `swarmpilot experiment`: the paper's evaluation (§V) in one command.
//!
//! Every combination of scenario × algorithm × seed, the MAPPO-LLM
//! ablations on one scenario and the swarm-size transfer study become
//! *runs*: a directory with its `config.toml` (every hyperparameter) and
//! `job.toml` (what to evaluate), trained and evaluated by one
//! self-contained command, `swarmpilot experiment --run-one RUN_DIR`, that
//! writes only into its own directory and ends with `result.json`
//! (atomically). A run with a `result.json` is finished and skipped; one
//! with a checkpoint resumes.
//!
//! - `--out DIR` plans the runs, executes them here (`--jobs` processes
//!   side by side), then collects.
//! - `--plan DIR` only plans: `DIR/commands.txt` (one command per line, for
//!   GNU parallel), `DIR/slurm.sbatch` (a job array over those lines).
//! - `--collect DIR` builds `DIR/report.md` and the figures from whatever
//!   runs have finished.

use super::eval::{diagnostics_json, load_policy, summarise, summarise_diagnostics};
use super::CliError;
use crate::config::{Algo, TrainConfig};
use crate::export::{export, ExportOptions};
use crate::fsutil::write_atomic;
use crate::metrics::IterationMetrics;
use crate::plot::{self, Band, Bar, Comparison, Metric, Reference, RunSet, XAxis};
use crate::run_dir::{checkpoint_path, read_metrics, restart_run, resume_run, run_training};
use crate::stats::MeanCi;
use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use swarmpilot_sim::baselines::{
    evaluate, GreedyPolicy, LocalGreedyPolicy, OptimalPolicy, Policy, RandomPolicy, TraceEvent,
};
use swarmpilot_sim::diagnostics::Diagnostics;
use swarmpilot_sim::Scenario;

/// A named budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Budget {
    /// The whole pipeline in a few minutes: tiny runs, few evaluation
    /// episodes, one seed unless `--seeds` says otherwise. For tests.
    Smoke,
    /// The budget of the real results (`results/README.md`).
    Default,
}

/// The ablations of MAPPO-LLM, by label suffix.
pub const ABLATIONS: [&str; 4] = [
    "no-llm-groups",
    "no-contrastive",
    "no-group-critic",
    "no-gcn-message",
];

/// Arguments of `swarmpilot experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Scenarios, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "3x8,5x12,8x20")]
    scenarios: Vec<String>,
    /// Algorithms, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "mappo-llm,mappo,qmix,maddpg"
    )]
    algos: Vec<Algo>,
    /// Seeds per combination (0, 1, …).
    #[arg(long)]
    seeds: Option<u64>,
    /// Training episodes per run (default: the budget's).
    #[arg(long)]
    episodes: Option<u64>,
    /// Evaluation episodes per policy (default: the budget's).
    #[arg(long)]
    eval_episodes: Option<u64>,
    /// The budget preset.
    #[arg(long, value_enum, default_value = "default")]
    budget: Budget,
    /// Scenario of the MAPPO-LLM ablations ("none" to skip them).
    #[arg(long, default_value = "5x12")]
    ablations_on: String,
    /// Scenario whose policies are evaluated on the larger swarms ("none"
    /// to skip the transfer study).
    #[arg(long, default_value = "5x12")]
    transfer_from: String,
    /// Scenarios of the transfer study, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "8x20,16x40")]
    transfer_to: Vec<String>,
    /// Plan, run here and collect into this directory.
    #[arg(long, conflicts_with_all = ["plan", "collect", "run_one"])]
    out: Option<PathBuf>,
    /// Only plan into this directory (commands.txt, slurm.sbatch).
    #[arg(long, conflicts_with_all = ["collect", "run_one"])]
    plan: Option<PathBuf>,
    /// Build the report and figures of this directory from finished runs.
    #[arg(long, conflicts_with = "run_one")]
    collect: Option<PathBuf>,
    /// Train and evaluate one planned run (the command of commands.txt).
    #[arg(long, value_name = "RUN_DIR")]
    run_one: Option<PathBuf>,
    /// Runs side by side with `--out` (each one process, one thread).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    jobs: u64,
}

/// What a run evaluates once trained (`RUN_DIR/job.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    /// Label of the configuration (algorithm and ablation).
    pub label: String,
    /// Training scenario.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// Scenarios the final policy is evaluated on (the training scenario
    /// first).
    pub eval_scenarios: Vec<String>,
    /// Evaluation episodes per scenario.
    pub eval_episodes: u64,
    /// Seed of the evaluation episodes (the same for every run).
    pub eval_seed: u64,
    /// Export the int8 blob and evaluate it on the training scenario.
    pub export: bool,
    /// Calibration and test episodes of the export.
    pub export_episodes: [u64; 2],
}

/// One planned run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannedRun {
    /// Directory, relative to the experiment's.
    pub dir: String,
    /// The study it belongs to: `main`, `ablation`.
    pub study: String,
    /// The job.
    pub job: Job,
}

/// The experiment (`DIR/experiment.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// Budget preset.
    pub budget: Budget,
    /// Scenarios of the main study.
    pub scenarios: Vec<String>,
    /// Algorithm labels of the main study.
    pub algos: Vec<String>,
    /// Seeds per configuration.
    pub seeds: u64,
    /// Scenario of the ablations (empty: none).
    pub ablations_on: String,
    /// Source scenario of the transfer study (empty: none).
    pub transfer_from: String,
    /// Target scenarios of the transfer study.
    pub transfer_to: Vec<String>,
    /// Evaluation episodes per policy.
    pub eval_episodes: u64,
    /// Seed of the evaluation episodes.
    pub eval_seed: u64,
    /// Every run.
    pub runs: Vec<PlannedRun>,
}

fn io(p: &Path) -> impl Fn(std::io::Error) -> CliError + '_ {
    move |e| CliError::Runtime(format!("{}: {e}", p.display()))
}

fn none(s: &str) -> bool {
    s.is_empty() || s.eq_ignore_ascii_case("none")
}

/// What an ablation switches off, exactly, in words (the report's rows).
pub fn ablation_effect(x: &str) -> &'static str {
    match x {
        "no-llm-groups" => {
            "one group for every UAV and no embedding; the contrastive loss stays on, but \
             with every other UAV a positive and none a negative it only evens out the \
             similarities (nearly inert): in effect no contrastive loss either"
        }
        "no-contrastive" => "no contrastive loss; groups, embedding, group critic, message on",
        "no-group-critic" => "the base critic only; groups, embedding, contrastive loss on",
        "no-gcn-message" => "no GCN attention message (zeros); everything else on",
        _ => "",
    }
}

/// The training config of one run under a budget.
fn run_config(
    budget: Budget,
    scenario: &str,
    algo: Algo,
    ablation: Option<&str>,
    seed: u64,
    episodes: Option<u64>,
) -> TrainConfig {
    let mut c = TrainConfig {
        scenario: scenario.to_string(),
        algo,
        seed,
        ..TrainConfig::default()
    };
    match budget {
        Budget::Default => {
            c.episodes = 8000;
            c.checkpoint_every = 25;
        }
        Budget::Smoke => {
            c.episodes = 8;
            c.envs = 4;
            c.epochs = 2;
            c.minibatches = 2;
            c.checkpoint_every = 1;
            c.off_policy.batch_size = 128;
            c.qmix.updates_per_iteration = 2;
            c.maddpg.updates_per_iteration = 2;
            c.off_policy.buffer_episodes = 16;
            c.off_policy.learning_starts = 4;
        }
    }
    if let Some(e) = episodes {
        c.episodes = e;
    }
    match ablation {
        Some("no-llm-groups") => c.features.llm_groups = false,
        Some("no-contrastive") => c.features.contrastive = false,
        Some("no-group-critic") => c.features.group_critic = false,
        Some("no-gcn-message") => c.features.gcn_message = false,
        _ => {}
    }
    c
}

/// Checks that a scenario name or file loads.
fn check_scenario(s: &str) -> Result<(), CliError> {
    Scenario::load(s).map(|_| ()).map_err(CliError::from)
}

/// The experiment the flags describe, with the config of every run.
fn build(a: &ExperimentArgs) -> Result<(Experiment, Vec<TrainConfig>), CliError> {
    let (seeds, eval_episodes, export_episodes) = match a.budget {
        Budget::Default => (
            a.seeds.unwrap_or(5),
            a.eval_episodes.unwrap_or(100),
            [32, 16],
        ),
        Budget::Smoke => (a.seeds.unwrap_or(1), a.eval_episodes.unwrap_or(4), [2, 2]),
    };
    if seeds == 0 || seeds > 1000 {
        return Err(CliError::Input(format!(
            "--seeds must be in 1..=1000, got {seeds}"
        )));
    }
    if eval_episodes == 0 {
        return Err(CliError::Input("--eval-episodes must be ≥ 1".into()));
    }
    if a.scenarios.is_empty() || a.algos.is_empty() {
        return Err(CliError::Input(
            "--scenarios and --algos must not be empty".into(),
        ));
    }
    for s in &a.scenarios {
        check_scenario(s)?;
    }
    let ablations_on = if none(&a.ablations_on) {
        String::new()
    } else {
        a.ablations_on.clone()
    };
    let transfer_from = if none(&a.transfer_from) {
        String::new()
    } else {
        a.transfer_from.clone()
    };
    let transfer_to: Vec<String> = if transfer_from.is_empty() {
        Vec::new()
    } else {
        a.transfer_to.iter().filter(|s| !none(s)).cloned().collect()
    };
    for s in [&ablations_on, &transfer_from]
        .into_iter()
        .chain(&transfer_to)
    {
        if !s.is_empty() {
            check_scenario(s)?;
        }
    }
    let mut runs = Vec::new();
    let mut configs = Vec::new();
    let mut add = |study: &str, sc: &str, algo: Algo, ablation: Option<&str>, seed: u64| {
        let cfg = run_config(a.budget, sc, algo, ablation, seed, a.episodes);
        let label = match ablation {
            Some(x) => format!("mappo-llm--{x}"),
            None => algo.name().to_string(),
        };
        let mut eval_scenarios = vec![sc.to_string()];
        if study == "main" && sc == transfer_from {
            eval_scenarios.extend(transfer_to.iter().filter(|t| *t != sc).cloned());
        }
        let dir = format!("runs/{}/{label}/seed{seed}", sanitize(sc));
        runs.push(PlannedRun {
            dir,
            study: study.to_string(),
            job: Job {
                label,
                scenario: sc.to_string(),
                seed,
                eval_scenarios,
                eval_episodes,
                eval_seed: 1_000_000,
                export: algo != Algo::Qmix,
                export_episodes,
            },
        });
        configs.push(cfg);
    };
    // Seed-major: the runs of seed 0 of every study come first, so an
    // experiment cut short (or collected early) covers everything with
    // fewer seeds rather than some scenarios with all of them.
    for seed in 0..seeds {
        for sc in &a.scenarios {
            for &algo in &a.algos {
                add("main", sc, algo, None, seed);
            }
        }
        if !ablations_on.is_empty() {
            for x in ABLATIONS {
                add("ablation", &ablations_on, Algo::MappoLlm, Some(x), seed);
            }
        }
    }
    let exp = Experiment {
        budget: a.budget,
        scenarios: a.scenarios.clone(),
        algos: a.algos.iter().map(|x| x.name().to_string()).collect(),
        seeds,
        ablations_on,
        transfer_from,
        transfer_to,
        eval_episodes,
        eval_seed: 1_000_000,
        runs,
    };
    Ok((exp, configs))
}

/// A scenario name or path as a directory name.
pub(crate) fn sanitize(s: &str) -> String {
    let base = Path::new(s)
        .file_stem()
        .map(|x| x.to_string_lossy().to_string())
        .unwrap_or_else(|| s.to_string());
    base.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Single-quotes a word for a POSIX shell.
pub(crate) fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Writes the plan: experiment.toml, each run's config.toml and job.toml
/// (existing runs are kept as they are), commands.txt and slurm.sbatch.
fn write_plan(dir: &Path, exp: &Experiment, configs: &[TrainConfig]) -> Result<(), CliError> {
    let spec_path = dir.join("experiment.toml");
    let text = toml::to_string(exp).expect("experiment serialises");
    if spec_path.exists() {
        let old = std::fs::read_to_string(&spec_path).map_err(io(&spec_path))?;
        let old: Experiment = toml::from_str(&old)
            .map_err(|e| CliError::Input(format!("{}: {e}", spec_path.display())))?;
        if old != *exp {
            return Err(CliError::Input(format!(
                "{} holds another experiment ({}): use another directory, or the same flags",
                dir.display(),
                spec_path.display()
            )));
        }
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    write_atomic(
        &spec_path,
        format!("# swarmpilot experiment plan (written by `swarmpilot experiment`).\n\n{text}")
            .as_bytes(),
    )
    .map_err(io(&spec_path))?;
    let mut run_dirs = Vec::new();
    for (run, cfg) in exp.runs.iter().zip(configs) {
        let rd = dir.join(&run.dir);
        std::fs::create_dir_all(&rd).map_err(io(&rd))?;
        let cpath = rd.join("config.toml");
        if !cpath.exists() {
            write_atomic(&cpath, cfg.to_toml().as_bytes()).map_err(io(&cpath))?;
        }
        let jpath = rd.join("job.toml");
        let job = toml::to_string(&run.job).expect("job serialises");
        write_atomic(&jpath, job.as_bytes()).map_err(io(&jpath))?;
        run_dirs.push(run.dir.clone());
    }
    write_job_scripts(dir, &run_dirs, "experiment")
}

/// Writes `DIR/commands.txt` (one `swarmpilot experiment --run-one RUN`
/// per run directory, relative to `dir`) and `DIR/slurm.sbatch` (a job
/// array over those lines; `collect_with` names the command that collects
/// them: `experiment` or `study`).
pub(crate) fn write_job_scripts(
    dir: &Path,
    run_dirs: &[String],
    collect_with: &str,
) -> Result<(), CliError> {
    let abs = std::fs::canonicalize(dir).map_err(io(dir))?;
    let exe = std::env::current_exe()
        .map_err(|e| CliError::Runtime(format!("cannot locate the swarmpilot binary: {e}")))?;
    let mut commands = String::new();
    for rd in run_dirs {
        commands.push_str(&format!(
            "{} experiment --run-one {}\n",
            shell_quote(&exe.display().to_string()),
            shell_quote(&abs.join(rd).display().to_string())
        ));
    }
    let cmd_path = dir.join("commands.txt");
    write_atomic(&cmd_path, commands.as_bytes()).map_err(io(&cmd_path))?;
    let n = run_dirs.len();
    let slurm = format!(
        "#!/bin/bash\n\
         # One Slurm array task per line of commands.txt; each run writes only its\n\
         # own directory. Submit: sbatch {sb}\n\
         # Then, when they are done (or at any time, for the finished ones):\n\
         #   {exe} {collect_with} --collect {d}\n\
         #SBATCH --job-name=swarmpilot\n\
         #SBATCH --array=1-{n}\n\
         #SBATCH --cpus-per-task=1\n\
         #SBATCH --output={logs}/%A_%a.out\n\
         set -euo pipefail\n\
         export RAYON_NUM_THREADS=1\n\
         line=$(sed -n \"${{SLURM_ARRAY_TASK_ID}}p\" {cmds})\n\
         eval \"$line\"\n",
        sb = shell_quote(&abs.join("slurm.sbatch").display().to_string()),
        exe = shell_quote(&exe.display().to_string()),
        d = shell_quote(&abs.display().to_string()),
        logs = abs.join("slurm-logs").display(),
        cmds = shell_quote(&abs.join("commands.txt").display().to_string()),
    );
    std::fs::create_dir_all(abs.join("slurm-logs")).map_err(io(dir))?;
    let sb = dir.join("slurm.sbatch");
    write_atomic(&sb, slurm.as_bytes()).map_err(io(&sb))?;
    Ok(())
}

fn read_experiment(dir: &Path) -> Result<Experiment, CliError> {
    let p = dir.join("experiment.toml");
    let text = std::fs::read_to_string(&p)
        .map_err(|e| CliError::Input(format!("cannot read {}: {e}", p.display())))?;
    toml::from_str(&text).map_err(|e| CliError::Input(format!("{}: {e}", p.display())))
}

/// Metric means of one evaluation, by JSON key, and its diagnostics
/// (`diagnostics`, `heading_error_by_bearing`: as `swarmpilot eval --json`).
pub(crate) fn eval_json(
    sc: &Scenario,
    policy: &mut dyn Policy,
    episodes: u64,
    seed: u64,
) -> Result<Value, CliError> {
    let mut diagnostics = Diagnostics::new();
    let mut hook = |ev: TraceEvent<'_>| diagnostics.record(&ev);
    let ev = evaluate(sc, policy, episodes as usize, seed, Some(&mut hook))
        .map_err(|e| CliError::Input(e.to_string()))?;
    let mut obj = serde_json::Map::new();
    for (name, m) in summarise(&ev.episodes) {
        obj.insert(name.into(), json!({"mean": m.mean, "ci95": m.ci95}));
    }
    let (per, by_bearing) = diagnostics.finish();
    let (d, h) = diagnostics_json(&summarise_diagnostics(&per), &by_bearing);
    obj.insert("diagnostics".into(), d);
    obj.insert("heading_error_by_bearing".into(), h);
    Ok(Value::Object(obj))
}

/// `--run-one`: trains (or resumes) the run in `dir`, evaluates it and
/// writes `result.json`.
pub fn run_one(dir: &Path) -> Result<(), CliError> {
    let result_path = dir.join("result.json");
    if result_path.exists() {
        eprintln!(
            "swarmpilot: {} is finished (result.json); skipped",
            dir.display()
        );
        return Ok(());
    }
    let jpath = dir.join("job.toml");
    let jtext = std::fs::read_to_string(&jpath)
        .map_err(|e| CliError::Input(format!("cannot read {}: {e}", jpath.display())))?;
    let job: Job =
        toml::from_str(&jtext).map_err(|e| CliError::Input(format!("{}: {e}", jpath.display())))?;
    let t0 = Instant::now();
    let mut t = if checkpoint_path(dir).exists() {
        resume_run(dir, None)?
    } else {
        let cfg = TrainConfig::load(&dir.join("config.toml")).map_err(CliError::Input)?;
        restart_run(dir, cfg)?
    };
    let cfg = t.config().clone();
    run_training(t.as_mut(), dir, |_, _| {})?;
    let train_s = t0.elapsed().as_secs_f64();
    let metrics = read_metrics(dir)?;
    plot::training_curves(
        &metrics,
        &format!("{} {} seed {}", job.label, job.scenario, job.seed),
        &dir.join("curves.png"),
    )
    .map_err(CliError::Runtime)?;
    let spec = dir.display().to_string();
    let mut evals = serde_json::Map::new();
    for s in &job.eval_scenarios {
        let sc = Scenario::load(s)?;
        let mut p = load_policy(&spec, &sc, job.eval_seed)?;
        evals.insert(
            s.clone(),
            eval_json(&sc, p.as_mut(), job.eval_episodes, job.eval_seed)?,
        );
    }
    let (mut int8, mut exported) = (Value::Null, Value::Null);
    if job.export && cfg.algo != Algo::Qmix {
        let blob = dir.join("policy.blob");
        let report = export(&ExportOptions {
            dir: dir.to_path_buf(),
            out: Some(blob.clone()),
            calibration_episodes: job.export_episodes[0],
            test_episodes: job.export_episodes[1],
            seed: 1_000_003,
            scenario: None,
        })?;
        exported = serde_json::to_value(report).expect("the report serialises");
        let sc = Scenario::load(&job.scenario)?;
        let mut p = load_policy(&blob.display().to_string(), &sc, job.eval_seed)?;
        int8 = eval_json(&sc, p.as_mut(), job.eval_episodes, job.eval_seed)?;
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
        "host": super::demo::cpu_model(),
    });
    let text = serde_json::to_string_pretty(&result).expect("result serialises");
    write_atomic(&result_path, text.as_bytes()).map_err(io(&result_path))?;
    eprintln!("swarmpilot: {} done", dir.display());
    Ok(())
}

/// Runs every run directory here (`dir/RUN` for each of `run_dirs`) that
/// has no `result.json` yet, `jobs` processes at a time; returns the
/// failures.
pub(crate) fn run_all(
    dir: &Path,
    run_dirs: &[String],
    jobs: usize,
) -> Result<Vec<String>, CliError> {
    let exe = std::env::current_exe()
        .map_err(|e| CliError::Runtime(format!("cannot locate the swarmpilot binary: {e}")))?;
    let todo: Vec<PathBuf> = run_dirs
        .iter()
        .map(|r| dir.join(r))
        .filter(|d| !d.join("result.json").exists())
        .collect();
    let total = run_dirs.len();
    eprintln!(
        "swarmpilot: {} runs, {} finished, {} to go, {jobs} at a time",
        total,
        total - todo.len(),
        todo.len()
    );
    let queue = std::sync::Mutex::new(todo.into_iter());
    let failed = std::sync::Mutex::new(Vec::new());
    let done = std::sync::atomic::AtomicUsize::new(0);
    let t0 = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..jobs {
            s.spawn(|| loop {
                let next = queue.lock().expect("queue lock").next();
                let Some(rd) = next else { break };
                let log = std::fs::File::create(rd.join("log.txt"));
                let status = log.and_then(|f| {
                    let f2 = f.try_clone()?;
                    std::process::Command::new(&exe)
                        .arg("experiment")
                        .arg("--run-one")
                        .arg(&rd)
                        .stdout(f)
                        .stderr(f2)
                        .status()
                });
                let k = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
                match status {
                    Ok(st) if st.success() => eprintln!(
                        "[{:>6.0} s] {k} done: {}",
                        t0.elapsed().as_secs_f64(),
                        rd.display()
                    ),
                    other => {
                        let why = match other {
                            Ok(st) => format!("exit {st} (see {})", rd.join("log.txt").display()),
                            Err(e) => e.to_string(),
                        };
                        eprintln!("swarmpilot experiment: {} failed: {why}", rd.display());
                        failed
                            .lock()
                            .expect("failed lock")
                            .push(format!("{}: {why}", rd.display()));
                    }
                }
            });
        }
    });
    Ok(failed.into_inner().expect("failed lock"))
}

/// A finished run, read back.
struct Finished {
    run: PlannedRun,
    result: Value,
    metrics: Vec<IterationMetrics>,
}

fn load_finished(dir: &Path, exp: &Experiment) -> Result<Vec<Finished>, CliError> {
    let mut out = Vec::new();
    for r in &exp.runs {
        let rd = dir.join(&r.dir);
        let rp = rd.join("result.json");
        if !rp.exists() {
            continue;
        }
        let text = std::fs::read_to_string(&rp).map_err(io(&rp))?;
        let result: Value = serde_json::from_str(&text)
            .map_err(|e| CliError::Input(format!("{}: {e}", rp.display())))?;
        out.push(Finished {
            run: r.clone(),
            result,
            metrics: read_metrics(&rd)?,
        });
    }
    Ok(out)
}

/// A metric's mean in an evaluation object (`eval.<scenario>.<key>.mean`).
fn eval_mean(v: &Value, key: &str) -> Option<f64> {
    v.get(key)?.get("mean")?.as_f64()
}

/// The scripted references of a scenario: greedy, local-greedy (the
/// decentralised planner on the runtime's observation), random and
/// (≤ 3 × 8) the optimum, each evaluated on the runs' evaluation episodes.
fn references(sc_name: &str, exp: &Experiment) -> Result<Vec<(String, Value)>, CliError> {
    let sc = Scenario::load(sc_name)?;
    let mut out = Vec::new();
    let mut g = GreedyPolicy::new();
    out.push((
        "greedy".to_string(),
        eval_json(&sc, &mut g, exp.eval_episodes, exp.eval_seed)?,
    ));
    let mut lg = LocalGreedyPolicy::new();
    out.push((
        "local-greedy".to_string(),
        eval_json(&sc, &mut lg, exp.eval_episodes, exp.eval_seed)?,
    ));
    let mut r = RandomPolicy::new(exp.eval_seed);
    out.push((
        "random".to_string(),
        eval_json(&sc, &mut r, exp.eval_episodes, exp.eval_seed)?,
    ));
    if let Ok(mut o) = OptimalPolicy::new(&sc) {
        out.push((
            "optimal".to_string(),
            eval_json(&sc, &mut o, exp.eval_episodes, exp.eval_seed)?,
        ));
    }
    Ok(out)
}

/// `mean ± ci` over `n` values (the mean alone for one value).
pub(crate) fn fmt_ci(m: &MeanCi, n: usize, prec: usize) -> String {
    if !m.mean.is_finite() || n == 0 {
        return "–".into();
    }
    if n > 1 && m.ci95.is_finite() {
        format!("{:.*} ± {:.*}", prec, m.mean, prec, m.ci95)
    } else {
        format!("{:.*}", prec, m.mean)
    }
}

/// [`fmt_ci`] of an [`over_seeds`] result.
fn fmt_seeds(x: (MeanCi, usize), prec: usize) -> String {
    fmt_ci(&x.0, x.1, prec)
}

/// Mean ± 95 % CI over seeds of one evaluation metric.
fn over_seeds(runs: &[&Finished], scenario: &str, key: &str, int8: bool) -> (MeanCi, usize) {
    let xs: Vec<f64> = runs
        .iter()
        .filter_map(|f| {
            let v = if int8 {
                f.result.get("int8")
            } else {
                f.result.get("eval")?.get(scenario)
            };
            eval_mean(v?, key)
        })
        .collect();
    (MeanCi::of(&xs), xs.len())
}

/// The moving mean (window 5 iterations) of the return, and the env steps
/// at the first iteration where it reaches `level`.
pub fn samples_to_reach(metrics: &[IterationMetrics], level: f64) -> Option<u64> {
    const W: usize = 5;
    let pts: Vec<(u64, f64)> = metrics
        .iter()
        .filter(|m| m.reward.is_finite())
        .map(|m| (m.env_steps, m.reward))
        .collect();
    for i in 0..pts.len() {
        let lo = i.saturating_sub(W - 1);
        let w = &pts[lo..=i];
        let mean = w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64;
        if mean >= level {
            return Some(pts[i].0);
        }
    }
    None
}

const METRICS: [(&str, &str, usize); 4] = [
    ("coverage_rate", "coverage", 3),
    ("mean_inspection_delay_s", "delay (s)", 2),
    ("energy_j", "energy (J)", 0),
    ("episode_return", "return", 1),
];

/// `--collect`: report.md and the figures from the finished runs.
pub fn collect(dir: &Path) -> Result<(), CliError> {
    let exp = read_experiment(dir)?;
    let fin = load_finished(dir, &exp)?;
    let fig = dir.join("figures");
    std::fs::create_dir_all(&fig).map_err(io(&fig))?;
    let mut md = String::new();
    md.push_str("# swarmpilot experiment report\n\n");
    md.push_str(&format!(
        "Written by `swarmpilot experiment --collect {}` from the runs finished so far: **{} of {}**. \
         Budget `{:?}`, {} seed(s) per configuration, {} evaluation episodes per policy \
         (evaluation seed {}, the same episodes for every policy). Means are over seeds \
         (each seed's mean over its evaluation episodes), ± the 95 % confidence interval \
         (Student's t) over seeds; a value without ± comes from one seed.\n\n",
        dir.display(),
        fin.len(),
        exp.runs.len(),
        exp.budget,
        exp.seeds,
        exp.eval_episodes,
        exp.eval_seed,
    ));
    let of = |sc: &str, label: &str| -> Vec<&Finished> {
        fin.iter()
            .filter(|f| f.run.job.scenario == sc && f.run.job.label == label)
            .collect()
    };
    // Reference policies per scenario.
    let mut refs: BTreeMap<String, Vec<(String, Value)>> = BTreeMap::new();
    let mut all_sc: Vec<String> = exp.scenarios.clone();
    for s in exp.transfer_to.iter().chain([&exp.ablations_on]) {
        if !s.is_empty() && !all_sc.contains(s) {
            all_sc.push(s.clone());
        }
    }
    for s in &all_sc {
        refs.insert(s.clone(), references(s, &exp)?);
    }
    let ref_mean = |sc: &str, name: &str, key: &str| -> Option<f64> {
        refs.get(sc)?
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, v)| eval_mean(v, key))
    };
    // Figures: curves per scenario, energy bars.
    let mut energy_groups = Vec::new();
    for sc in &exp.scenarios {
        let sets: Vec<RunSet> = exp
            .algos
            .iter()
            .map(|label| RunSet {
                label: label.clone(),
                runs: of(sc, label).iter().map(|f| f.metrics.clone()).collect(),
            })
            .filter(|s| !s.runs.is_empty())
            .collect();
        for (metric, key, name) in [
            (Metric::Reward, "episode_return", "reward"),
            (Metric::Delay, "mean_inspection_delay_s", "delay"),
            (Metric::Coverage, "coverage_rate", "coverage"),
        ] {
            let mut references = Vec::new();
            for r in ["greedy", "local-greedy", "optimal"] {
                if let Some(v) = ref_mean(sc, r, key) {
                    references.push(Reference {
                        label: format!("{r} planner"),
                        value: v,
                    });
                }
            }
            let style = Comparison {
                title: format!(
                    "{sc}: {} (training episodes; mean, 95 % band over seeds)",
                    metric.caption()
                ),
                x_axis: XAxis::EnvSteps,
                band: Band::Ci95,
                references,
            };
            plot::compare_with(
                &sets,
                metric,
                &style,
                &fig.join(format!("{name}_{}.png", sanitize(sc))),
            )
            .map_err(CliError::Runtime)?;
        }
        let mut bars: Vec<Bar> = exp
            .algos
            .iter()
            .map(|label| {
                let (m, _) = over_seeds(&of(sc, label), sc, "energy_j", false);
                Bar {
                    label: label.clone(),
                    mean: m.mean,
                    ci95: if m.ci95.is_finite() { m.ci95 } else { 0.0 },
                }
            })
            .collect();
        if let Some(v) = ref_mean(sc, "greedy", "energy_j") {
            bars.push(Bar {
                label: "greedy planner".into(),
                mean: v,
                ci95: 0.0,
            });
        }
        energy_groups.push((sc.clone(), bars));
    }
    plot::grouped_bars(
        &energy_groups,
        "energy per episode (J)",
        "Energy of the final policies (evaluation; mean, 95 % CI over seeds)",
        &fig.join("energy.png"),
    )
    .map_err(CliError::Runtime)?;
    // One evaluation episode per scenario: the best finished run (lowest
    // mean delay on its own scenario) beside local-greedy.
    let mut episodes_md = String::new();
    for sc in &exp.scenarios {
        let best = fin
            .iter()
            .filter(|f| f.run.job.scenario == *sc && f.run.job.label != "qmix")
            .filter_map(|f| {
                let d = eval_mean(f.result.get("eval")?.get(sc)?, "mean_inspection_delay_s")?;
                Some((d, f))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let Some((delay, f)) = best else { continue };
        let scenario = Scenario::load(sc)?;
        let run_dir = dir.join(&f.run.dir);
        let flights = vec![
            super::render::fly(&run_dir.display().to_string(), &scenario, exp.eval_seed, 0)?,
            super::render::fly("local-greedy", &scenario, exp.eval_seed, 0)?,
        ];
        let name = format!("episode_{}.png", sanitize(sc));
        crate::render::render(&flights, &fig.join(&name), 120)
            .map_err(|e| CliError::Runtime(format!("render: {e}")))?;
        episodes_md.push_str(&format!(
            "- {sc}: [{}]({}) (best run, mean delay {delay:.2} s) beside local-greedy, \
             evaluation episode 0: ![{sc}](figures/{name})\n",
            f.run.dir, f.run.dir
        ));
    }
    md.push_str("## Figures\n\n");
    if !episodes_md.is_empty() {
        md.push_str("One episode per scenario:\n\n");
        md.push_str(&episodes_md);
        md.push('\n');
    }
    for sc in &exp.scenarios {
        let s = sanitize(sc);
        md.push_str(&format!(
            "- {sc}: [reward](figures/reward_{s}.png), [inspection delay](figures/delay_{s}.png), \
             [coverage](figures/coverage_{s}.png)\n"
        ));
    }
    md.push_str("- [energy per scenario](figures/energy.png)\n\n");
    md.push_str("Curves are the training episodes' values against env steps (samples); the dashed \
                 lines are the greedy planner and, on 3×8, the optimal planner on the evaluation episodes.\n\n");
    // Table II.
    md.push_str("## Samples to reach a reward level (Table II)\n\n");
    md.push_str("Levels between the random policy's return R_rand and the greedy planner's R_greedy on \
                 the evaluation episodes: L(p) = R_rand + p·(R_greedy − R_rand). A run reaches a level \
                 when the moving mean of its training return over 5 iterations does; the entry is the \
                 env steps (samples) by then, mean ± 95 % CI over the seeds that reached it, and how \
                 many did.\n\n");
    let ps = [0.5, 0.75, 0.9, 1.0];
    for sc in &exp.scenarios {
        let (Some(rr), Some(rg)) = (
            ref_mean(sc, "random", "episode_return"),
            ref_mean(sc, "greedy", "episode_return"),
        ) else {
            continue;
        };
        md.push_str(&format!(
            "### {sc} (R_rand = {rr:.1}, R_greedy = {rg:.1})\n\n| algorithm |"
        ));
        for p in ps {
            md.push_str(&format!(" L({p}) = {:.1} |", rr + p * (rg - rr)));
        }
        md.push_str("\n|---|");
        for _ in ps {
            md.push_str("---|");
        }
        md.push('\n');
        for label in &exp.algos {
            let runs = of(sc, label);
            if runs.is_empty() {
                continue;
            }
            md.push_str(&format!("| {label} |"));
            for p in ps {
                let level = rr + p * (rg - rr);
                let xs: Vec<f64> = runs
                    .iter()
                    .filter_map(|f| samples_to_reach(&f.metrics, level))
                    .map(|s| s as f64)
                    .collect();
                if xs.is_empty() {
                    md.push_str(&format!(" not reached (0/{}) |", runs.len()));
                } else {
                    md.push_str(&format!(
                        " {} ({}/{}) |",
                        fmt_ci(&MeanCi::of(&xs), xs.len(), 0),
                        xs.len(),
                        runs.len()
                    ));
                }
            }
            md.push('\n');
        }
        md.push('\n');
    }
    // Final metrics.
    md.push_str("## Final policies (evaluation)\n\n");
    let table = |md: &mut String, sc: &str, rows: &[(String, Vec<&Finished>)]| {
        md.push_str("| policy | runs |");
        for (_, name, _) in METRICS {
            md.push_str(&format!(" {name} |"));
        }
        md.push_str("\n|---|---|");
        for _ in METRICS {
            md.push_str("---|");
        }
        md.push('\n');
        for (label, runs) in rows {
            if runs.is_empty() {
                continue;
            }
            md.push_str(&format!("| {label} | {} |", runs.len()));
            for (key, _, prec) in METRICS {
                md.push_str(&format!(
                    " {} |",
                    fmt_seeds(over_seeds(runs, sc, key, false), prec)
                ));
            }
            md.push('\n');
        }
        for r in ["greedy", "local-greedy", "optimal", "random"] {
            if ref_mean(sc, r, "coverage_rate").is_none() {
                continue;
            }
            let name = if r == "random" {
                "random policy".to_string()
            } else {
                format!("{r} planner")
            };
            md.push_str(&format!("| {name} | – |"));
            for (key, _, prec) in METRICS {
                let v = ref_mean(sc, r, key).unwrap_or(f64::NAN);
                md.push_str(&format!(" {v:.prec$} |"));
            }
            md.push('\n');
        }
        md.push('\n');
    };
    for sc in &exp.scenarios {
        md.push_str(&format!("### {sc}\n\n"));
        let rows: Vec<(String, Vec<&Finished>)> =
            exp.algos.iter().map(|l| (l.clone(), of(sc, l))).collect();
        table(&mut md, sc, &rows);
    }
    // Ablations.
    if !exp.ablations_on.is_empty() {
        let sc = exp.ablations_on.clone();
        md.push_str(&format!("## Ablations of MAPPO-LLM on {sc}\n\n"));
        let mut rows = vec![(
            "mappo-llm (all components)".to_string(),
            of(&sc, "mappo-llm"),
        )];
        for x in ABLATIONS {
            rows.push((
                format!("mappo-llm --{x} ({})", ablation_effect(x)),
                of(&sc, &format!("mappo-llm--{x}")),
            ));
        }
        rows.push((
            "mappo (groups, embedding, contrastive loss, group critic and message all off)"
                .to_string(),
            of(&sc, "mappo"),
        ));
        table(&mut md, &sc, &rows);
        let sets: Vec<RunSet> = rows
            .iter()
            .map(|(l, r)| RunSet {
                label: l.clone(),
                runs: r.iter().map(|f| f.metrics.clone()).collect(),
            })
            .filter(|s| !s.runs.is_empty())
            .collect();
        let style = Comparison {
            title: format!("{sc}: ablations, coverage (mean, 95 % band over seeds)"),
            x_axis: XAxis::EnvSteps,
            band: Band::Ci95,
            references: Vec::new(),
        };
        let p = fig.join(format!("ablations_{}.png", sanitize(&sc)));
        plot::compare_with(&sets, Metric::Coverage, &style, &p).map_err(CliError::Runtime)?;
        md.push_str(&format!(
            "Curves: [ablations](figures/ablations_{}.png)\n\n",
            sanitize(&sc)
        ));
    }
    // int8 vs float.
    md.push_str("## int8 blob vs float policy\n\n");
    md.push_str("The float checkpoint and its exported int8 blob (through the runtime) on the same \
                 evaluation episodes; the gap is (int8 − float) / float of the seed means.\n\n\
                 | scenario | policy | runs | coverage float | coverage int8 | delay float (s) | delay int8 (s) | delay gap |\n\
                 |---|---|---|---|---|---|---|---|\n");
    for sc in &exp.scenarios {
        for label in &exp.algos {
            let runs: Vec<&Finished> = of(sc, label)
                .into_iter()
                .filter(|f| f.result.get("int8").is_some_and(|v| !v.is_null()))
                .collect();
            if runs.is_empty() {
                continue;
            }
            let cf = over_seeds(&runs, sc, "coverage_rate", false);
            let ci = over_seeds(&runs, sc, "coverage_rate", true);
            let df = over_seeds(&runs, sc, "mean_inspection_delay_s", false);
            let di = over_seeds(&runs, sc, "mean_inspection_delay_s", true);
            md.push_str(&format!(
                "| {sc} | {label} | {} | {} | {} | {} | {} | {:+.2} % |\n",
                runs.len(),
                fmt_seeds(cf, 3),
                fmt_seeds(ci, 3),
                fmt_seeds(df, 2),
                fmt_seeds(di, 2),
                100.0 * (di.0.mean - df.0.mean) / df.0.mean
            ));
        }
    }
    md.push_str(
        "\nQMIX has no blob: its greedy policy is an argmax over discrete Q-values, and the \
                 runtime's actor head is continuous.\n\n",
    );
    // Transfer.
    if !exp.transfer_from.is_empty() && !exp.transfer_to.is_empty() {
        let src = &exp.transfer_from;
        md.push_str(&format!("## Swarm-size transfer (trained on {src})\n\n"));
        md.push_str("The observation has fixed capacities, so a policy trained on one swarm size runs \
                     on any other unchanged. Policies trained on the source scenario, evaluated on \
                     larger ones, beside policies trained there (where the experiment has them) and \
                     the greedy planner.\n\n| target | policy | runs | coverage | delay (s) | energy (J) |\n|---|---|---|---|---|---|\n");
        for tgt in &exp.transfer_to {
            for label in &exp.algos {
                let runs = of(src, label);
                if !runs.is_empty() {
                    md.push_str(&format!(
                        "| {tgt} | {label} trained on {src} | {} | {} | {} | {} |\n",
                        runs.len(),
                        fmt_seeds(over_seeds(&runs, tgt, "coverage_rate", false), 3),
                        fmt_seeds(over_seeds(&runs, tgt, "mean_inspection_delay_s", false), 2),
                        fmt_seeds(over_seeds(&runs, tgt, "energy_j", false), 0),
                    ));
                }
                let native = of(tgt, label);
                if !native.is_empty() {
                    md.push_str(&format!(
                        "| {tgt} | {label} trained on {tgt} | {} | {} | {} | {} |\n",
                        native.len(),
                        fmt_seeds(over_seeds(&native, tgt, "coverage_rate", false), 3),
                        fmt_seeds(
                            over_seeds(&native, tgt, "mean_inspection_delay_s", false),
                            2
                        ),
                        fmt_seeds(over_seeds(&native, tgt, "energy_j", false), 0),
                    ));
                }
            }
            md.push_str(&format!(
                "| {tgt} | greedy planner | – | {:.3} | {:.2} | {:.0} |\n",
                ref_mean(tgt, "greedy", "coverage_rate").unwrap_or(f64::NAN),
                ref_mean(tgt, "greedy", "mean_inspection_delay_s").unwrap_or(f64::NAN),
                ref_mean(tgt, "greedy", "energy_j").unwrap_or(f64::NAN),
            ));
        }
        md.push('\n');
    }
    // Traceability.
    md.push_str("## Runs\n\nEvery number above comes from these directories (each holds its \
                 `config.toml` with every hyperparameter and the seed, `metrics.jsonl`, \
                 `result.json`, `curves.png`, the checkpoint and, where exported, `policy.blob`).\n\n\
                 | run | study | seed | episodes | env steps | training wall (s) |\n|---|---|---|---|---|---|\n");
    for f in &fin {
        let t = &f.result["train"];
        md.push_str(&format!(
            "| [{d}]({d}) | {} | {} | {} | {} | {:.0} |\n",
            f.run.study,
            f.run.job.seed,
            t["episodes"],
            t["env_steps"],
            t["wall_s_this_process"].as_f64().unwrap_or(f64::NAN),
            d = f.run.dir,
        ));
    }
    let missing: Vec<&PlannedRun> = exp
        .runs
        .iter()
        .filter(|r| !fin.iter().any(|f| f.run.dir == r.dir))
        .collect();
    if !missing.is_empty() {
        md.push_str(&format!("\nNot finished yet ({}): ", missing.len()));
        let names: Vec<String> = missing.iter().map(|r| format!("`{}`", r.dir)).collect();
        md.push_str(&names.join(", "));
        md.push_str(".\n");
    }
    let rp = dir.join("report.md");
    write_atomic(&rp, md.as_bytes()).map_err(io(&rp))?;
    eprintln!(
        "swarmpilot: wrote {} and {} ({} of {} runs finished)",
        rp.display(),
        fig.display(),
        fin.len(),
        exp.runs.len()
    );
    Ok(())
}

/// Runs `swarmpilot experiment`.
pub fn run(a: ExperimentArgs) -> Result<(), CliError> {
    if let Some(rd) = &a.run_one {
        return run_one(rd);
    }
    if let Some(d) = &a.collect {
        return collect(d);
    }
    let (exp, configs) = build(&a)?;
    if let Some(d) = &a.plan {
        write_plan(d, &exp, &configs)?;
        eprintln!(
            "swarmpilot: planned {} runs in {}: commands.txt (one per line, e.g. for GNU parallel), \
             slurm.sbatch (a job array); then `swarmpilot experiment --collect {}`",
            exp.runs.len(),
            d.display(),
            d.display()
        );
        return Ok(());
    }
    let Some(d) = &a.out else {
        return Err(CliError::Input(
            "say where: --out DIR (plan, run here, collect), --plan DIR, --collect DIR or --run-one RUN_DIR"
                .into(),
        ));
    };
    write_plan(d, &exp, &configs)?;
    let dirs: Vec<String> = exp.runs.iter().map(|r| r.dir.clone()).collect();
    let failed = run_all(d, &dirs, a.jobs as usize)?;
    collect(d)?;
    failures(failed)
}

/// `Ok` when no run failed, else one error listing the failures.
pub(crate) fn failures(failed: Vec<String>) -> Result<(), CliError> {
    if failed.is_empty() {
        Ok(())
    } else {
        Err(CliError::Runtime(format!(
            "{} run(s) failed: {}",
            failed.len(),
            failed.join("; ")
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(env_steps: u64, reward: f64) -> IterationMetrics {
        IterationMetrics {
            env_steps,
            reward,
            ..Default::default()
        }
    }

    #[test]
    fn samples_to_reach_uses_the_moving_mean() {
        let m: Vec<IterationMetrics> = (1..=10).map(|i| rec(i * 100, i as f64)).collect();
        // Moving mean over 5 at i: (i-4..=i) → i − 2 from i = 5 on.
        assert_eq!(samples_to_reach(&m, 1.0), Some(100));
        assert_eq!(samples_to_reach(&m, 6.0), Some(800));
        assert_eq!(samples_to_reach(&m, 9.0), None);
    }

    #[test]
    fn quoting_and_names() {
        assert_eq!(shell_quote("a'b c"), "'a'\\''b c'");
        assert_eq!(sanitize("scenarios/my x.toml"), "my_x");
        assert_eq!(sanitize("5x12"), "5x12");
    }
}
