//! One interface over the training algorithms, so the CLI, the demo and
//! the experiment runner drive MAPPO-LLM, MAPPO, QMIX and MADDPG the same
//! way: build or resume from a checkpoint, step iterations, checkpoint.

use crate::config::{Algo, TrainConfig};
use crate::error::TrainError;
use crate::maddpg::MaddpgTrainer;
use crate::mappo::MappoTrainer;
use crate::metrics::IterationMetrics;
use crate::qmix::QmixTrainer;
use std::path::Path;
use swarmpilot_sim::grouping::Grouper;

/// A training run of any algorithm.
pub trait Learner {
    /// The run's configuration.
    fn config(&self) -> &TrainConfig;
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
}

impl Learner for MappoTrainer {
    fn config(&self) -> &TrainConfig {
        &self.cfg
    }
    fn step(&mut self) -> Result<IterationMetrics, TrainError> {
        MappoTrainer::step(self)
    }
    fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        MappoTrainer::save_checkpoint(self, path)
    }
    fn episodes(&self) -> u64 {
        MappoTrainer::episodes(self)
    }
    fn iteration(&self) -> u64 {
        MappoTrainer::iteration(self)
    }
    fn set_grouper(&mut self, g: Box<dyn Grouper>) {
        MappoTrainer::set_grouper(self, g)
    }
}

/// A fresh run of the config's algorithm.
pub fn new_learner(cfg: TrainConfig) -> Result<Box<dyn Learner>, TrainError> {
    Ok(match cfg.algo {
        Algo::MappoLlm | Algo::Mappo => Box::new(MappoTrainer::new(cfg)?),
        Algo::Qmix => Box::new(QmixTrainer::new(cfg)?),
        Algo::Maddpg => Box::new(MaddpgTrainer::new(cfg)?),
    })
}

/// Resumes the run of a checkpoint (its algorithm is in its config);
/// `episodes` may extend the budget.
pub fn resume_learner(path: &Path, episodes: Option<u64>) -> Result<Box<dyn Learner>, TrainError> {
    let cfg = crate::checkpoint::read_config(path)?;
    Ok(match cfg.algo {
        Algo::MappoLlm | Algo::Mappo => Box::new(MappoTrainer::resume(path, episodes)?),
        Algo::Qmix => Box::new(QmixTrainer::resume(path, episodes)?),
        Algo::Maddpg => Box::new(MaddpgTrainer::resume(path, episodes)?),
    })
}

/// A SplitMix64 finaliser: the env seed of iteration `i` of run `seed`.
pub fn iteration_seed(seed: u64, i: u64) -> u64 {
    let mut z = seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
