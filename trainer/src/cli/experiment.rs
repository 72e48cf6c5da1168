//! `swarmpilot experiment`: the paper's evaluation (§V) in one command;
//! the work is [`crate::experiment`]'s.
//!
//! Every combination of scenario × algorithm × seed, the MAPPO-LLM
//! ablations on one scenario and the swarm-size transfer study become
//! *runs*: a directory with its `config.toml` (every hyperparameter) and
//! `job.toml` (what to evaluate), trained and evaluated by one
//! self-contained call (for a cluster, the command `swarmpilot experiment
//! --run-one RUN_DIR`) that writes only into its own directory and ends with `result.json`
//! (atomically). A run with a `result.json` is finished and skipped; one
//! with a checkpoint resumes.
//!
//! - `--out DIR` plans the runs, executes them here (`--jobs` runs
//!   side by side on threads of this process), then collects.
//! - `--plan DIR` only plans: `DIR/commands.txt` (one command per line, for
//!   GNU parallel), `DIR/slurm.sbatch` (a job array over those lines).
//! - `--collect DIR` builds `DIR/report.md` and the figures from whatever
//!   runs have finished.

use super::{print, CliError};
use crate::experiment::plan::{build, write_plan, PlanOptions};
use crate::experiment::report::collect;
use crate::experiment::runner::{failures, run_all, run_one};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `swarmpilot experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    #[command(flatten)]
    plan_options: PlanOptions,
    /// Plan, run here and collect into this directory.
    #[arg(long, conflicts_with_all = ["plan", "collect", "run_one"])]
    out: Option<PathBuf>,
    /// Only plan into this directory (commands.txt, slurm.sbatch).
    #[arg(long, conflicts_with_all = ["collect", "run_one"])]
    plan: Option<PathBuf>,
    /// Build the report and figures of this directory from finished runs
    /// (its `runs/`, else its published `runs.tar.gz`).
    #[arg(long, conflicts_with = "run_one")]
    collect: Option<PathBuf>,
    /// Publish this directory's runs as one reproducible archive,
    /// `runs.tar.gz` (every run's config, scenario, provenance, metrics
    /// and result; no checkpoints), checked by reading it back, then
    /// remove `runs/`; `--collect` reads the archive.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "plan", "collect", "run_one"])]
    pack: Option<PathBuf>,
    /// Train and evaluate one planned run (the command of commands.txt).
    #[arg(long, value_name = "RUN_DIR")]
    run_one: Option<PathBuf>,
    /// Runs side by side with `--out` (each on its own thread, one thread
    /// for its networks).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    jobs: u64,
}

/// Runs `swarmpilot experiment`.
pub fn run(a: ExperimentArgs) -> Result<(), CliError> {
    if let Some(rd) = &a.run_one {
        return Ok(run_one(rd, &print)?);
    }
    if let Some(d) = &a.pack {
        return Ok(crate::pack::publish(d, &print)?);
    }
    if let Some(d) = &a.collect {
        return Ok(collect(d, &print)?);
    }
    let (exp, configs) = build(&a.plan_options)?;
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
    let failed = run_all(d, &dirs, a.jobs as usize, &print)?;
    collect(d, &print)?;
    Ok(failures(failed)?)
}
