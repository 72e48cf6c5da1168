//! # swarmpilot-trainer
//!
//! The host side of swarmpilot and its `swarmpilot` command-line tool.
//! Today: evaluation of the scripted baselines and the environment
//! benchmark; the MAPPO-LLM trainer lands here next (see README).
#![warn(missing_docs)]

pub mod cli;
pub mod fsutil;
