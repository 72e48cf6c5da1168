//! # swarmpilot-trainer
//!
//! The host side of swarmpilot and its `swarmpilot` command-line tool.
//! Today: evaluation of the scripted baselines, blob inspection, the
//! environment benchmark and the candle actor (the runtime's reference
//! actor, batched and differentiable); the MAPPO-LLM training loop lands
//! here next (see README).
#![warn(missing_docs)]

pub mod checkpoint;
pub mod cli;
pub mod config;
pub mod contrastive;
/// Atomic file writes (the simulator crate's, shared with the bridge).
pub use swarmpilot_sim::fsutil;
pub mod init;
pub mod learned;
pub mod learner;
/// LLM-guided grouping (the `swarmpilot-llm` crate, shared with the bridge).
pub use swarmpilot_llm as llm;
pub mod maddpg;
pub mod model;
pub mod optim;
pub mod plot;
pub mod ppo;
pub mod qmix;
pub mod replay;
pub mod rollout;
pub mod train;
