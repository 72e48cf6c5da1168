//! Every hyperparameter of a training run, in one documented struct (as
//! CleanRL's `Args`). A run writes it to `DIR/config.toml`; `--config`
//! reads one back (missing keys take the defaults below, unknown keys are
//! an error).
//!
//! Defaults: on-policy MAPPO's (ValueNorm, orthogonal init, two hidden
//! layers of 64, clip 0.2, γ 0.99, λ 0.95) with the paper's Table I where
//! it speaks (η = 3e-4, λ_contrast = 0.2).

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The algorithm: MAPPO-LLM, or plain MAPPO (every MAPPO-LLM component off).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Grouping, group embedding, contrastive loss, group-aware critic and
    /// GCN message, each switchable by [`Features`].
    MappoLlm,
    /// Shared-parameter MAPPO: one group, no contrastive loss, the base
    /// critic, no GCN message.
    Mappo,
}

/// Which grouper labels the swarm at every episode start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum GrouperKind {
    /// Deterministic spatial k-means ([`swarmpilot_sim::grouping::HeuristicGrouper`]).
    Heuristic,
    /// An OpenAI-compatible LLM endpoint (`[llm]`), with the heuristic as
    /// fallback ([`crate::llm::LlmGrouper`]).
    Llm,
}

/// The MAPPO-LLM components (the ablations switch them off one at a time).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Features {
    /// Semantic groups from the grouper, fed to the actor's embedding and
    /// the critic's pooling (off: one group, no embedding).
    pub llm_groups: bool,
    /// The advantage-weighted contrastive loss, eq. (21)–(25).
    pub contrastive: bool,
    /// The group-attention branch of the critic, eq. (28)–(33).
    pub group_critic: bool,
    /// The GCN attention message of eq. (16)–(18).
    pub gcn_message: bool,
}

impl Default for Features {
    fn default() -> Self {
        Features {
            llm_groups: true,
            contrastive: true,
            group_critic: true,
            gcn_message: true,
        }
    }
}

impl Features {
    /// Every component off (plain MAPPO).
    pub const NONE: Features = Features {
        llm_groups: false,
        contrastive: false,
        group_critic: false,
        gcn_message: false,
    };
}

/// A training run's configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Built-in scenario name or path to a scenario TOML file.
    pub scenario: String,
    /// The algorithm (`mappo` forces every feature off).
    pub algo: Algo,
    /// Seed of everything: network init, env resets, action noise,
    /// minibatch order.
    pub seed: u64,
    /// Training budget: iterations run until this many episodes have
    /// finished (Algorithm 1's outer loop).
    pub episodes: u64,
    /// Parallel envs per rollout.
    pub envs: usize,
    /// Steps per rollout; 0 means the scenario's episode length `T` (every
    /// rollout starts from fresh episodes, MAPPO's `episode_length`).
    pub rollout_steps: usize,
    /// Threads stepping the envs (the networks run on one thread: on a
    /// small CPU one candle thread beats two).
    pub env_threads: usize,
    /// Actor learning rate η (Table I).
    pub actor_lr: f64,
    /// Critic learning rate.
    pub critic_lr: f64,
    /// Adam's ε (on-policy: 1e-5).
    pub adam_eps: f64,
    /// Discount γ.
    pub gamma: f32,
    /// GAE λ, eq. (34).
    pub gae_lambda: f32,
    /// PPO clip ε, eq. (15).
    pub clip: f64,
    /// Value clip, eq. (35) with MAPPO's clipping.
    pub value_clip: f64,
    /// Passes over each rollout. With `minibatches` this is 40 gradient
    /// steps per rollout: on 3×8 (seed 0, 3200 episodes) 5 × 8 learnt as
    /// fast per episode as 10 × 4 and faster than 5 × 2, 10 × 2 or
    /// on-policy's MPE setting 15 × 1, at half or less of their cost.
    pub epochs: usize,
    /// Minibatches per pass (split by env-step: all agents of a step stay
    /// together, as the contrastive loss and the critic's pooling need).
    pub minibatches: usize,
    /// Entropy bonus coefficient.
    pub entropy_coef: f64,
    /// Contrastive loss coefficient λ_contrast, eq. (26) (Table I: 0.2).
    pub contrast_coef: f64,
    /// Contrastive temperature χ, eq. (22).
    pub contrast_temperature: f64,
    /// Global gradient-norm clip (on-policy: 10).
    pub max_grad_norm: f64,
    /// Initial log σ of the pre-squash Gaussian.
    pub log_std_init: f32,
    /// Normalise value targets with running statistics (MAPPO's ValueNorm).
    pub value_norm: bool,
    /// Normalise advantages per rollout.
    pub advantage_norm: bool,
    /// Write the checkpoint every this many iterations (and at the end).
    pub checkpoint_every: u64,
    /// Grouper used at episode starts.
    pub grouper: GrouperKind,
    /// The MAPPO-LLM components.
    pub features: Features,
    /// The LLM endpoint (used with `grouper = "llm"`).
    pub llm: crate::llm::LlmConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            scenario: "3x8".into(),
            algo: Algo::MappoLlm,
            seed: 0,
            episodes: 2000,
            envs: 32,
            rollout_steps: 0,
            env_threads: 1,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            adam_eps: 1e-5,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            value_clip: 0.2,
            epochs: 5,
            minibatches: 8,
            entropy_coef: 0.01,
            contrast_coef: 0.2,
            contrast_temperature: 0.5,
            max_grad_norm: 10.0,
            log_std_init: -0.5,
            value_norm: true,
            advantage_norm: true,
            checkpoint_every: 10,
            grouper: GrouperKind::Heuristic,
            features: Features::default(),
            llm: crate::llm::LlmConfig::default(),
        }
    }
}

impl TrainConfig {
    /// The features in force (`mappo` switches all off).
    pub fn effective_features(&self) -> Features {
        match self.algo {
            Algo::MappoLlm => self.features,
            Algo::Mappo => Features::NONE,
        }
    }

    /// A short label naming the algorithm and its ablations, for plots.
    pub fn label(&self) -> String {
        let f = self.effective_features();
        if self.algo == Algo::Mappo {
            return "mappo".into();
        }
        let mut s = String::from("mappo-llm");
        for (on, name) in [
            (f.llm_groups, "no-llm-groups"),
            (f.contrastive, "no-contrastive"),
            (f.group_critic, "no-group-critic"),
            (f.gcn_message, "no-gcn-message"),
        ] {
            if !on {
                s.push_str(" --");
                s.push_str(name);
            }
        }
        s
    }

    /// Checks ranges; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |v: f64, name: &str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("config: {name} must be a positive number, got {v}"))
            }
        };
        let nonneg = |v: f64, name: &str| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("config: {name} must be ≥ 0, got {v}"))
            }
        };
        let unit = |v: f32, name: &str| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("config: {name} must be in [0, 1], got {v}"))
            }
        };
        pos(self.actor_lr, "actor_lr")?;
        pos(self.critic_lr, "critic_lr")?;
        pos(self.adam_eps, "adam_eps")?;
        pos(self.clip, "clip")?;
        pos(self.value_clip, "value_clip")?;
        pos(self.max_grad_norm, "max_grad_norm")?;
        pos(self.contrast_temperature, "contrast_temperature")?;
        nonneg(self.entropy_coef, "entropy_coef")?;
        nonneg(self.contrast_coef, "contrast_coef")?;
        unit(self.gamma, "gamma")?;
        unit(self.gae_lambda, "gae_lambda")?;
        if !self.log_std_init.is_finite() || self.log_std_init.abs() > 5.0 {
            return Err(format!(
                "config: log_std_init must be in [-5, 5], got {}",
                self.log_std_init
            ));
        }
        for (v, name, max) in [
            (self.envs, "envs", 65_536usize),
            (self.epochs, "epochs", 1000),
            (self.minibatches, "minibatches", 65_536),
            (self.env_threads, "env_threads", 256),
        ] {
            if v == 0 || v > max {
                return Err(format!("config: {name} must be in 1..={max}, got {v}"));
            }
        }
        if self.rollout_steps > 100_000 {
            return Err(format!(
                "config: rollout_steps must be ≤ 100000, got {}",
                self.rollout_steps
            ));
        }
        if self.episodes == 0 {
            return Err("config: episodes must be ≥ 1".into());
        }
        if self.checkpoint_every == 0 {
            return Err("config: checkpoint_every must be ≥ 1".into());
        }
        self.llm.validate().map_err(|e| format!("config: {e}"))?;
        Ok(())
    }

    /// Parses a config file's text.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, String> {
        let c: TrainConfig = toml::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
        c.validate().map_err(|e| format!("{origin}: {e}"))?;
        Ok(c)
    }

    /// Reads and parses a config file.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// The config as TOML, with a header comment.
    pub fn to_toml(&self) -> String {
        let body = toml::to_string(self).expect("the config serialises");
        format!(
            "# swarmpilot training configuration: every hyperparameter of the run.\n\
             # The fields are documented in trainer/src/config.rs (TrainConfig).\n\n{body}"
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_defaults_and_errors() {
        let c = TrainConfig::default();
        assert_eq!(TrainConfig::from_toml(&c.to_toml(), "x").unwrap(), c);
        let partial =
            TrainConfig::from_toml("seed = 7\n[features]\ncontrastive = false\n", "f").unwrap();
        assert_eq!(partial.seed, 7);
        assert!(!partial.features.contrastive && partial.features.gcn_message);
        let e = TrainConfig::from_toml("sed = 7\n", "f.toml").unwrap_err();
        assert!(e.contains("f.toml") && e.contains("sed"), "{e}");
        let e = TrainConfig::from_toml("gamma = 1.5\n", "f").unwrap_err();
        assert!(e.contains("gamma"), "{e}");
        let e = TrainConfig::from_toml("envs = 0\n", "f").unwrap_err();
        assert!(e.contains("envs"), "{e}");
        let mappo = TrainConfig {
            algo: Algo::Mappo,
            ..c
        };
        assert_eq!(mappo.effective_features(), Features::NONE);
        assert_eq!(mappo.label(), "mappo");
    }
}
