//! What can stop a training run (of every algorithm), an evaluation, an
//! experiment or a study.

use std::path::Path;

/// What can stop a run.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The configuration or scenario is wrong.
    #[error("{0}")]
    Config(String),
    /// A checkpoint could not be read or does not fit the run.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A file of a run directory is missing or malformed.
    #[error("{path}: {reason}")]
    Run {
        /// The file (and line, where one is at fault).
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
    /// An I/O error.
    #[error("{0}")]
    Io(String),
    /// Anything else failed: a figure could not be drawn, a planned run's
    /// process failed, the binary could not be located.
    #[error("{0}")]
    Failed(String),
}

impl From<swarmpilot_sim::ScenarioError> for TrainError {
    fn from(e: swarmpilot_sim::ScenarioError) -> Self {
        TrainError::Config(e.to_string())
    }
}

/// Maps an I/O error on `path` to [`TrainError::Io`], naming the file.
pub fn io_at(path: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Io(format!("{}: {e}", path.display()))
}
