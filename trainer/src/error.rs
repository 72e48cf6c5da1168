//! What can stop a training run, for every algorithm.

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
}
