//! Planning an experiment: the runs the options describe, their configs,
//! and the job scripts (GNU parallel, Slurm) that run them.

use super::{Budget, Experiment, Job, PlannedRun, ABLATIONS};
use crate::config::{Algo, TrainConfig};
use crate::error::{io_at as io, TrainError};
use crate::fsutil::write_atomic;
use std::path::Path;
use swarmpilot_sim::Scenario;

/// What an experiment covers: `swarmpilot experiment`'s planning flags.
#[derive(Clone, Debug, PartialEq, clap::Args)]
pub struct PlanOptions {
    /// Scenarios, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "3x8,5x12,8x20")]
    pub scenarios: Vec<String>,
    /// Algorithms, comma-separated.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "mappo-llm,mappo,qmix,maddpg"
    )]
    pub algos: Vec<Algo>,
    /// Seeds per combination (0, 1, …).
    #[arg(long)]
    pub seeds: Option<u64>,
    /// Training episodes per run (default: the budget's).
    #[arg(long)]
    pub episodes: Option<u64>,
    /// Evaluation episodes per policy (default: the budget's).
    #[arg(long)]
    pub eval_episodes: Option<u64>,
    /// The budget preset.
    #[arg(long, value_enum, default_value = "default")]
    pub budget: Budget,
    /// Scenario of the MAPPO-LLM ablations ("none" to skip them).
    #[arg(long, default_value = "5x12")]
    pub ablations_on: String,
    /// Scenario whose policies are evaluated on the larger swarms ("none"
    /// to skip the transfer study).
    #[arg(long, default_value = "5x12")]
    pub transfer_from: String,
    /// Scenarios of the transfer study, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "8x20,16x40")]
    pub transfer_to: Vec<String>,
}

fn none(s: &str) -> bool {
    s.is_empty() || s.eq_ignore_ascii_case("none")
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
        // `train`'s own budget, so the experiment measures what a user
        // gets (the runs published before 2026-12-22 used 8 000).
        Budget::Default => c.checkpoint_every = 25,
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
fn check_scenario(s: &str) -> Result<(), TrainError> {
    Scenario::load(s).map(|_| ()).map_err(TrainError::from)
}

/// The experiment the options describe, with the config of every run.
///
/// Checks the options (a clear error for each bad one) and builds the
/// experiment with its runs in seed-major order.
pub fn build(a: &PlanOptions) -> Result<(Experiment, Vec<TrainConfig>), TrainError> {
    let (seeds, eval_episodes, export_episodes) = match a.budget {
        Budget::Default => (
            a.seeds.unwrap_or(5),
            a.eval_episodes.unwrap_or(100),
            [32, 16],
        ),
        Budget::Smoke => (a.seeds.unwrap_or(1), a.eval_episodes.unwrap_or(4), [2, 2]),
    };
    if seeds == 0 || seeds > 1000 {
        return Err(TrainError::Config(format!(
            "--seeds must be in 1..=1000, got {seeds}"
        )));
    }
    if eval_episodes == 0 {
        return Err(TrainError::Config("--eval-episodes must be ≥ 1".into()));
    }
    if a.scenarios.is_empty() || a.algos.is_empty() {
        return Err(TrainError::Config(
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
pub fn sanitize(s: &str) -> String {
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
pub fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// Writes the plan: experiment.toml, each run's config.toml and job.toml
/// (existing runs are kept as they are), commands.txt and slurm.sbatch.
pub fn write_plan(dir: &Path, exp: &Experiment, configs: &[TrainConfig]) -> Result<(), TrainError> {
    let spec_path = dir.join("experiment.toml");
    let text = toml::to_string(exp).expect("experiment serialises");
    if spec_path.exists() {
        let old = std::fs::read_to_string(&spec_path).map_err(io(&spec_path))?;
        let old: Experiment = toml::from_str(&old)
            .map_err(|e| TrainError::Config(format!("{}: {e}", spec_path.display())))?;
        if old != *exp {
            return Err(TrainError::Config(format!(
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
pub fn write_job_scripts(
    dir: &Path,
    run_dirs: &[String],
    collect_with: &str,
) -> Result<(), TrainError> {
    let abs = std::fs::canonicalize(dir).map_err(io(dir))?;
    let exe = std::env::current_exe()
        .map_err(|e| TrainError::Failed(format!("cannot locate the swarmpilot binary: {e}")))?;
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

/// Reads `DIR/experiment.toml`.
pub fn read_experiment(dir: &Path) -> Result<Experiment, TrainError> {
    let p = dir.join("experiment.toml");
    let text = std::fs::read_to_string(&p)
        .map_err(|e| TrainError::Config(format!("cannot read {}: {e}", p.display())))?;
    toml::from_str(&text).map_err(|e| TrainError::Config(format!("{}: {e}", p.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoting_and_names() {
        assert_eq!(shell_quote("a'b c"), "'a'\\''b c'");
        assert_eq!(sanitize("scenarios/my x.toml"), "my_x");
        assert_eq!(sanitize("5x12"), "5x12");
    }
}
