//! `swarmpilot train`: a MAPPO-LLM, MAPPO, QMIX or MADDPG run into a
//! directory.
//!
//! `DIR/config.toml` (every hyperparameter), `DIR/metrics.jsonl` (one line
//! per iteration), `DIR/checkpoint.safetensors` (atomic, every
//! `checkpoint_every` iterations and at the end), `DIR/curves.png`.

use super::CliError;
use crate::config::{Algo, GrouperKind, TrainConfig};
use crate::error::TrainError;
use crate::run_dir::{checkpoint_path, create_run, draw_curves, resume_run, run_training};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `swarmpilot train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Built-in scenario name or scenario TOML file (its `uav.fault_map_known`
    /// is the observation reading: faults at any distance) [config: scenario].
    #[arg(long)]
    scenario: Option<String>,
    /// Algorithm [config: algo].
    #[arg(long, value_enum)]
    algo: Option<Algo>,
    /// Training budget in episodes [config: episodes].
    #[arg(long)]
    episodes: Option<u64>,
    /// Seed [config: seed].
    #[arg(long)]
    seed: Option<u64>,
    /// Parallel envs [config: envs].
    #[arg(long)]
    envs: Option<usize>,
    /// The networks' small ops: fused CPU kernels, or candle's plain ops
    /// to check them against [config: kernels].
    #[arg(long, value_enum)]
    kernels: Option<crate::model::ops::Kernels>,
    /// How the actor's output maps to the paper's action: `velocity` (μ
    /// read as a velocity vector; the default) or `squash` (the paper's
    /// θ = (tanh μ₀ + 1)·π) [config: action_head].
    #[arg(long, value_enum)]
    action_head: Option<crate::config::ActionHeadKind>,
    /// The actor's body: `mlp` (feed-forward) or `gru` (recurrent, trained
    /// with BPTT over chunks of `--data-chunk-length` steps) [config:
    /// policy].
    #[arg(long, value_enum)]
    policy: Option<crate::config::PolicyKind>,
    /// Steps per BPTT chunk of the recurrent actor [config:
    /// data_chunk_length].
    #[arg(long)]
    data_chunk_length: Option<usize>,
    /// What the contrastive loss acts on: the last hidden layer, a
    /// projection head (SimCLR), the embedding rows (the literal reading)
    /// or the first hidden layer [config: contrast_target].
    #[arg(long, value_enum)]
    contrast_target: Option<crate::config::ContrastTarget>,
    /// Contrastive loss coefficient λ [config: contrast_coef].
    #[arg(long, value_name = "LAMBDA")]
    contrast_coef: Option<f64>,
    /// Contrastive temperature χ [config: contrast_temperature].
    #[arg(long, value_name = "CHI")]
    contrast_temperature: Option<f64>,
    /// Where the attention removes the UAV's own term: before the softmax
    /// or after it (the paper's text) [config: self_attention].
    #[arg(long, value_enum)]
    self_attention: Option<crate::config::SelfAttention>,
    #[command(flatten)]
    grouper: super::group::GrouperArgs,
    #[command(flatten)]
    shape: super::group::GroupShapeArgs,
    /// Run directory.
    #[arg(long)]
    out: PathBuf,
    /// Start from this config file; flags override its keys.
    #[arg(long, value_name = "FILE.toml")]
    config: Option<PathBuf>,
    /// Continue the run in `--out` from its checkpoint (its config is kept;
    /// `--episodes` may extend the budget).
    #[arg(long)]
    resume: bool,
    /// Ablation: one group for every UAV, no group embedding.
    #[arg(long)]
    no_llm_groups: bool,
    /// Ablation: no contrastive loss.
    #[arg(long)]
    no_contrastive: bool,
    /// Ablation: the base critic only.
    #[arg(long)]
    no_group_critic: bool,
    /// Ablation: no GCN attention message.
    #[arg(long)]
    no_gcn_message: bool,
    /// No progress bar (one line per checkpoint instead).
    #[arg(long)]
    quiet: bool,
}

impl From<TrainError> for CliError {
    fn from(e: TrainError) -> Self {
        match e {
            TrainError::Config(m) => CliError::Input(m),
            e @ (TrainError::Checkpoint { .. } | TrainError::Run { .. }) => {
                CliError::Input(e.to_string())
            }
            e => CliError::Runtime(e.to_string()),
        }
    }
}

fn build_config(a: &TrainArgs) -> Result<TrainConfig, CliError> {
    let mut c = match &a.config {
        Some(p) => TrainConfig::load(p).map_err(CliError::Input)?,
        None => TrainConfig::default(),
    };
    set_given!(c;
        a.scenario => scenario, a.algo => algo, a.episodes => episodes, a.seed => seed,
        a.envs => envs, a.kernels => kernels, a.action_head => action_head,
        a.policy => policy, a.data_chunk_length => data_chunk_length,
        a.contrast_target => contrast_target, a.contrast_coef => contrast_coef,
        a.contrast_temperature => contrast_temperature, a.self_attention => self_attention,
    );
    a.grouper.apply(&mut c);
    a.shape.apply(&mut c);
    c.features.llm_groups &= !a.no_llm_groups;
    c.features.contrastive &= !a.no_contrastive;
    c.features.group_critic &= !a.no_group_critic;
    c.features.gcn_message &= !a.no_gcn_message;
    c.validate().map_err(CliError::Input)?;
    Ok(c)
}

/// Runs `swarmpilot train`.
pub fn run(a: TrainArgs) -> Result<(), CliError> {
    let dir = a.out.clone();
    let ckpt = checkpoint_path(&dir);
    let mut t = if a.resume {
        if !ckpt.exists() {
            return Err(CliError::Input(format!(
                "--resume: {} does not exist",
                ckpt.display()
            )));
        }
        resume_run(&dir, a.episodes)?
    } else {
        let cfg = build_config(&a)?;
        let sc = swarmpilot_sim::Scenario::load(&cfg.scenario)?;
        create_run(&dir, cfg, sc)?
    };
    let cfg = t.config().clone();
    let budget = cfg.episodes;
    let bar = super::episode_bar(cfg.episodes, a.quiet, "");
    bar.set_position(t.episodes().min(cfg.episodes));
    let quiet = a.quiet;
    run_training(t.as_mut(), &dir, |t, m| {
        let mut msg = m.progress_line();
        if t.config().grouper == GrouperKind::Llm {
            let g = &m.grouping;
            msg.push_str(&format!(
                " | groups: llm {} retry {} cache {} fallback {}",
                g.count("llm"),
                g.count("llm-retry"),
                g.count("cache"),
                g.count("fallback")
            ));
        }
        bar.set_position(m.episodes.min(t.config().episodes));
        bar.set_message(msg.clone());
        if quiet && m.iteration % t.config().checkpoint_every == 0 {
            eprintln!("it {} (budget {budget} episodes) {msg}", m.iteration);
        }
    })?;
    bar.finish();
    let all = draw_curves(&dir, &cfg.label())?;
    eprintln!(
        "swarmpilot: {} iterations, {} episodes; wrote {}, {}, {}",
        t.iteration(),
        all.last().map(|m| m.episodes).unwrap_or(0),
        dir.join("metrics.jsonl").display(),
        ckpt.display(),
        dir.join("curves.png").display()
    );
    Ok(())
}
