//! # swarmpilot-trainer
//!
//! The host side of swarmpilot and its `swarmpilot` command-line tool.
//! Today: evaluation of the scripted baselines, blob inspection, the
//! environment benchmark and the candle actor (the runtime's reference
//! actor, batched and differentiable); the MAPPO-LLM training loop lands
//! here next (see README).
#![warn(missing_docs)]

pub mod cli;
pub mod config;
pub mod contrastive;
pub mod fsutil;
pub mod init;
pub mod learned;
pub mod llm;
pub mod model;
pub mod optim;
pub mod plot;
pub mod ppo;
pub mod rollout;
pub mod train;
