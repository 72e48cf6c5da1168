//! `swarmpilot bench`: parses the flags, runs [`crate::bench`] and prints
//! its report as JSON.

use super::CliError;
use crate::bench;
use clap::{Args, Subcommand};
use swarmpilot_sim::Scenario;

/// What to benchmark.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Simulator throughput: `VecEnv::step` with random actions, auto-reset
    /// on, observations for every agent, the full radio and energy models.
    Env(EnvBenchArgs),
    /// One PPO update of the default MAPPO-LLM networks (actor and critic:
    /// forward, backward, Adam) on a minibatch of `--batch` agent samples
    /// from a real rollout; prints microseconds per sample.
    Update(UpdateBenchArgs),
    /// A whole training run in memory (no files): wall time, agent-steps/s
    /// and the rollout/update split, for comparing algorithms' cost side by
    /// side (`--algo mappo` then `--algo mappo-llm`, alternated).
    Train(TrainBenchArgs),
    /// `swarmpilot render` of one episode (flown by the random policy, so
    /// it lasts the whole horizon): the time to draw its PNG and its GIF,
    /// and to read it back from a trace file of `--episodes` episodes.
    Render(RenderBenchArgs),
}

/// Arguments of `swarmpilot bench render`.
#[derive(Debug, Args)]
pub struct RenderBenchArgs {
    /// Built-in scenario name or path to a TOML file.
    #[arg(long, default_value = "16x40")]
    scenario: String,
    /// Episodes in the trace file that is read back.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    episodes: u64,
}

/// Arguments of `swarmpilot bench train`.
#[derive(Debug, Args)]
pub struct TrainBenchArgs {
    /// Built-in scenario name or path to a TOML file.
    #[arg(long, default_value = "5x12")]
    scenario: String,
    /// Algorithm.
    #[arg(long, value_enum, default_value = "mappo-llm")]
    algo: crate::config::Algo,
    /// Training budget in episodes.
    #[arg(long, default_value_t = 1600, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    episodes: u64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start from this config file (the flags above override its keys).
    #[arg(long, value_name = "FILE.toml")]
    config: Option<std::path::PathBuf>,
}

/// Arguments of `swarmpilot bench update`.
#[derive(Debug, Args)]
pub struct UpdateBenchArgs {
    /// Built-in scenario name or path to a TOML file.
    #[arg(long, default_value = "3x8")]
    scenario: String,
    #[command(flatten)]
    options: bench::UpdateBench,
}

/// Arguments of `swarmpilot bench env`.
#[derive(Debug, Args)]
pub struct EnvBenchArgs {
    /// Built-in scenario name or path to a TOML file.
    #[arg(long, default_value = "8x20")]
    scenario: String,
    #[command(flatten)]
    options: bench::EnvBench,
}

/// Runs a `swarmpilot bench` subcommand and prints its report as one JSON
/// line (the measurements are in [`crate::bench`]).
pub fn run(cmd: BenchCommand) -> Result<(), CliError> {
    let line = match cmd {
        BenchCommand::Env(a) => to_json(&bench::env(&Scenario::load(&a.scenario)?, &a.options)?),
        BenchCommand::Update(a) => {
            to_json(&bench::update(&Scenario::load(&a.scenario)?, &a.options)?)
        }
        BenchCommand::Train(a) => {
            let mut cfg = match &a.config {
                Some(p) => crate::config::TrainConfig::load(p).map_err(CliError::Input)?,
                None => crate::config::TrainConfig::default(),
            };
            cfg.scenario = a.scenario;
            cfg.algo = a.algo;
            cfg.episodes = a.episodes;
            cfg.seed = a.seed;
            cfg.validate().map_err(CliError::Input)?;
            let sc = Scenario::load(&cfg.scenario)?;
            to_json(&bench::train(cfg, sc)?)
        }
        BenchCommand::Render(a) => {
            let sc = Scenario::load(&a.scenario)?;
            to_json(&bench::render(&sc, a.episodes as usize)?)
        }
    };
    println!("{line}");
    Ok(())
}

fn to_json(r: &impl serde::Serialize) -> String {
    serde_json::to_string(r).expect("a bench report serialises")
}
