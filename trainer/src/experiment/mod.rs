//! The paper's evaluation (§V) as a set of runs: planned, run (here or on a
//! cluster) and collected into a report.
//!
//! Every combination of scenario × algorithm × seed, the MAPPO-LLM
//! ablations on one scenario and the swarm-size transfer study become
//! *runs*: a directory with its `config.toml` (every hyperparameter) and
//! `job.toml` (what to evaluate), trained and evaluated by one
//! self-contained call, [`runner::run_one`] (on a cluster the command
//! `swarmpilot experiment --run-one RUN_DIR`), that writes only into its
//! own directory and ends with `result.json` (atomically). A run with a `result.json` is finished
//! and skipped; one with a checkpoint resumes.
//!
//! - [`plan`]: the runs that [`plan::PlanOptions`] describe, written to a
//!   directory with `commands.txt` (one command per line, for GNU parallel)
//!   and `slurm.sbatch` (a job array over those lines).
//! - [`runner`]: one run, or every unfinished run of a directory, here,
//!   side by side on threads.
//! - [`report`]: `report.md` and the figures from whatever runs have
//!   finished.
//!
//! Controlled comparisons of configurations ([`crate::study`]) use the same
//! run directories, runner and job scripts.

pub mod plan;
pub mod report;
pub mod runner;

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

/// A named budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Budget {
    /// The whole pipeline in a few minutes: tiny runs, few evaluation
    /// episodes, one seed unless `--seeds` says otherwise. For tests.
    Smoke,
    /// The budget of the real results (`results/README.md`): `train`'s
    /// own (`TrainConfig::default().episodes`), 5 seeds, 100 evaluation
    /// episodes.
    Default,
}

/// The ablations of MAPPO-LLM, by label suffix.
pub const ABLATIONS: [&str; 4] = [
    "no-llm-groups",
    "no-contrastive",
    "no-group-critic",
    "no-gcn-message",
];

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
