//! `swarmpilot eval`: metrics of a policy over many episodes.

use super::CliError;
use crate::evaluation::EvalRequest;
use clap::Args;
use std::io::Write;
use std::path::PathBuf;
use swarmpilot_sim::Scenario;

/// Arguments of `swarmpilot eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Built-in scenario name (3x8, 5x12, 8x20, 16x40) or path to a TOML file.
    #[arg(long)]
    scenario: String,
    /// Policy to evaluate: random, greedy, local-greedy, optimal, a run
    /// directory (its float checkpoint) or a policy blob file.
    #[arg(long)]
    policy: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    episodes: u64,
    /// Seed: episode k is drawn from ChaCha8(seed), stream k.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Write a JSON-lines trace of every episode to this file.
    #[arg(long, value_name = "FILE.jsonl")]
    trace: Option<PathBuf>,
    /// Move every action value by a uniform draw from [−EPS, EPS] (clamped
    /// to its range; the draws repeat with `--seed`): the noise floor of
    /// comparing two policies, e.g. a float checkpoint and its int8 blob.
    #[arg(long, value_name = "EPS", default_value_t = 0.0, value_parser = parse_jitter)]
    action_jitter: f32,
    /// Where a learned policy's group labels come from at each episode
    /// start (default: the heuristic): `--grouper heuristic|oracle|anti|llm`
    /// and the LLM flags, as for `swarmpilot group`; the groupings are
    /// shaped as the policy was trained (its number of groups and
    /// numbering), and their sources counted.
    #[command(flatten)]
    grouper: super::group::GrouperArgs,
    /// Fly the policy behind the runtime's safety filter (the bridge's):
    /// each UAV's velocity is changed to the nearest one that keeps it 2×
    /// the collision distance from the others over the next step, out of
    /// the zones and in the area. The report says how often it acted.
    #[arg(long)]
    safety: bool,
    /// Fly a recurrent policy with its memory reset before every step
    /// (the same network, remembering nothing): beside a normal run on the
    /// same episodes, what its memory is worth. An error for a policy
    /// without memory.
    #[arg(long)]
    memoryless: bool,
}

fn parse_jitter(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(_) => Err("must be between 0 and 1".into()),
        Err(e) => Err(e.to_string()),
    }
}

/// Runs `swarmpilot eval`: [`crate::evaluation::run`], printed as JSON or
/// as a table.
pub fn run(a: EvalArgs) -> Result<(), CliError> {
    let sc = Scenario::load(&a.scenario)?;
    let grouper = match a.grouper.grouper {
        None => None,
        Some(_) => {
            let mut cfg = crate::config::TrainConfig::default();
            a.grouper.apply(&mut cfg);
            cfg.validate().map_err(CliError::Input)?;
            Some(cfg)
        }
    };
    let req = EvalRequest {
        grouper,
        action_jitter: a.action_jitter,
        safety: a.safety,
        memoryless: a.memoryless,
        trace: a.trace.clone(),
        ..EvalRequest::new(&a.policy, a.episodes as usize, a.seed)
    };
    let r = crate::evaluation::run(&sc, &req)?;
    let text = if a.json {
        format!("{}\n", r.to_json())
    } else {
        r.to_string()
    };
    let out = std::io::stdout();
    let mut out = out.lock();
    out.write_all(text.as_bytes())
        .map_err(|e| CliError::Runtime(e.to_string()))
}
