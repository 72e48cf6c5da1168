//! One interface over the training algorithms, so the CLI, the demo and
//! the experiment runner drive MAPPO-LLM, MAPPO, QMIX and MADDPG the same
//! way: step iterations, checkpoint; and the run seeds. Each algorithm
//! implements it in its own module (QMIX and MADDPG through
//! [`crate::replay::OffPolicyTrainer`]); [`crate::run_dir::new_learner`]
//! and [`crate::run_dir::resume_learner`] pick one by the config.

use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::metrics::IterationMetrics;
use std::path::Path;
use swarmpilot_sim::grouping::Grouper;
use swarmpilot_sim::Scenario;

/// A training run of any algorithm.
pub trait Learner {
    /// The run's configuration.
    fn config(&self) -> &TrainConfig;
    /// The scenario it trains on (the value `config().scenario` named when
    /// the run was created).
    fn scenario(&self) -> &Scenario;
    /// Runs one iteration (collection + update) and returns its record.
    fn step(&mut self) -> Result<IterationMetrics, TrainError>;
    /// Writes the checkpoint atomically (`--resume` continues bit for bit).
    fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError>;
    /// Episodes finished so far.
    fn episodes(&self) -> u64;
    /// Iterations done.
    fn iteration(&self) -> u64;
    /// Whether the budget is spent.
    fn done(&self) -> bool {
        self.episodes() >= self.config().episodes
    }
    /// Replaces the grouper (only MAPPO-LLM uses one; others ignore it).
    fn set_grouper(&mut self, _g: Box<dyn Grouper>) {}
    /// Times the policy update on minibatches of `agent_samples` agent
    /// rows: the wall time of each of `reps` updates after one warm-up
    /// (`swarmpilot bench update`). Only the PPO trainers have one
    /// minibatch update to time; the others say so.
    fn time_update(&mut self, _agent_samples: usize, _reps: usize) -> Result<Vec<f64>, TrainError> {
        Err(TrainError::Config(format!(
            "timing one update is defined for the PPO trainers (mappo, mappo-llm), not {}",
            self.config().algo.name()
        )))
    }
}

/// A SplitMix64 finaliser: the env seed of iteration `i` of run `seed`.
pub fn iteration_seed(seed: u64, i: u64) -> u64 {
    let mut z = seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
