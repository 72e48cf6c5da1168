//! # swarmpilot-trainer
//!
//! The host side of swarmpilot and its `swarmpilot` command-line tool:
//! MAPPO-LLM and MAPPO ([`mappo`]), the shared interface and run seeds ([`learner`]), errors ([`error`]) and the per-iteration record ([`metrics`]), the QMIX and MADDPG baselines
//! ([`qmix`], [`maddpg`], with [`replay`]), the candle networks
//! ([`model`]: the runtime's actor, batched and differentiable, and the
//! group-aware critic), the contrastive loss ([`contrastive`]), rollouts
//! ([`rollout`]), checkpoints with bit-for-bit resume ([`checkpoint`]),
//! run directories and the training loop that writes them ([`run_dir`]),
//! loading a learned policy and grouping its swarm ([`policy_io`]),
//! export to policy blobs ([`export`]), evaluation ([`evaluation`]), plots
//! ([`plot`]), the paper's experiment ([`experiment`]) and controlled
//! studies ([`study`]) reporting through [`progress`], throughput
//! measurements ([`bench`]); [`cli`] parses the command line and prints. See
//! `docs/training.md`.
#![warn(missing_docs)]

pub mod bench;
pub mod checkpoint;
pub mod cli;
pub mod config;
pub mod contrastive;
pub mod demo;
pub mod error;
pub mod evaluation;
pub mod experiment;
pub mod export;
pub mod fsutil;
pub mod init;
pub mod inspect;
pub mod learned;
pub mod learner;
/// LLM-guided grouping (the `swarmpilot-llm` crate, shared with the bridge).
pub use swarmpilot_llm as llm;
pub mod maddpg;
pub mod mappo;
pub mod metrics;
pub mod model;
pub mod optim;
pub mod pack;
pub mod plot;
pub mod policy_io;
pub mod ppo;
pub mod progress;
pub mod provenance;
pub mod qmix;
/// Pictures of flights (the `swarmpilot-render` crate, shared with the
/// Python package).
pub use swarmpilot_render as render;
pub mod replay;
pub mod reproduce;
pub mod rollout;
pub mod run_dir;
pub mod run_files;
pub mod stats;
pub mod study;
