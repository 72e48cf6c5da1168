//! The per-iteration record every algorithm writes to `metrics.jsonl`.

use serde::{Deserialize, Serialize};

/// An `f64` that JSON may hold as `null`: serde_json writes NaN (a mean
/// over no episodes, a non-finite gradient norm) as `null`, and reads it
/// back here as NaN.
fn f64_or_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

/// One iteration's record in `metrics.jsonl`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationMetrics {
    /// Iteration (from 1).
    pub iteration: u64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Env steps so far.
    pub env_steps: u64,
    /// Agent steps so far (env steps × N_u).
    pub agent_steps: u64,
    /// Mean return of the episodes finished in this iteration.
    #[serde(deserialize_with = "f64_or_nan")]
    pub reward: f64,
    /// Their mean coverage rate.
    #[serde(deserialize_with = "f64_or_nan")]
    pub coverage: f64,
    /// Their mean inspection delay (s).
    #[serde(deserialize_with = "f64_or_nan")]
    pub delay: f64,
    /// Their mean energy (J).
    #[serde(deserialize_with = "f64_or_nan")]
    pub energy: f64,
    /// Episodes finished in this iteration.
    pub iteration_episodes: u64,
    /// Mean clipped-surrogate loss.
    #[serde(deserialize_with = "f64_or_nan")]
    pub policy_loss: f64,
    /// Mean value loss (normalised targets).
    #[serde(deserialize_with = "f64_or_nan")]
    pub value_loss: f64,
    /// Mean contrastive loss (0 when off).
    #[serde(deserialize_with = "f64_or_nan")]
    pub contrastive_loss: f64,
    /// Entropy of the policy.
    #[serde(deserialize_with = "f64_or_nan")]
    pub entropy: f64,
    /// Mean approximate KL (k3) between behaviour and updated policy.
    #[serde(deserialize_with = "f64_or_nan")]
    pub approx_kl: f64,
    /// Mean fraction of clipped ratios.
    #[serde(deserialize_with = "f64_or_nan")]
    pub clip_fraction: f64,
    /// Explained variance of the critic on this rollout's returns.
    #[serde(deserialize_with = "f64_or_nan")]
    pub explained_variance: f64,
    /// Mean actor gradient norm before clipping.
    #[serde(deserialize_with = "f64_or_nan")]
    pub actor_grad_norm: f64,
    /// Agent steps per second of this iteration (rollout + update).
    #[serde(deserialize_with = "f64_or_nan")]
    pub steps_per_s: f64,
    /// Wall time of the run so far (s; resumed runs count from the resume).
    #[serde(deserialize_with = "f64_or_nan")]
    pub wall_s: f64,
    /// How this iteration's groupings were obtained (counts per source,
    /// distinct errors).
    #[serde(default)]
    pub grouping: crate::rollout::GroupingTally,
    /// Exploration in force: QMIX's ε, MADDPG's noise σ (0 for the PPO
    /// family, whose exploration is the entropy above).
    #[serde(default)]
    pub exploration: f64,
    /// Mean value estimate on the update's minibatches: Q_tot (QMIX),
    /// Q(s, a) (MADDPG), V(s) normalised (PPO family: 0, not recorded).
    #[serde(default)]
    pub q_mean: f64,
    /// Seconds of this iteration spent collecting the rollout (actor
    /// forward, grouping, env steps) and computing values and advantages.
    #[serde(default)]
    pub rollout_s: f64,
    /// Seconds of this iteration spent in the update (minibatch
    /// gathering, forward, backward, optimiser).
    #[serde(default)]
    pub update_s: f64,
    /// Fraction of UAV pairs closing on the same open fault over the
    /// rollout's states ([`swarmpilot_sim::env::EnvView::redundancy`]; NaN
    /// where not recorded).
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub redundancy: f64,
    /// The same over pairs of one group (for MAPPO, one group: equal to
    /// `redundancy`).
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub group_redundancy: f64,
    /// Mean cosine between the contrastive latents (the configured
    /// `contrast_target`; the last hidden layer where the loss is off) of two
    /// UAVs of one group at one step, over the update's minibatches.
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub latent_cos_within: f64,
    /// The same for two UAVs of different groups (NaN with one group).
    #[serde(default = "nan", deserialize_with = "f64_or_nan")]
    pub latent_cos_cross: f64,
}

impl IterationMetrics {
    /// The one-line progress summary `train` and `demo` show: iteration,
    /// steps/s, coverage and reward.
    pub fn progress_line(&self) -> String {
        format!(
            "it {} | {:.0} steps/s | coverage {:.3} | reward {:.1}",
            self.iteration, self.steps_per_s, self.coverage, self.reward
        )
    }
}

fn nan() -> f64 {
    f64::NAN
}

/// Mean return, coverage, delay and energy of the episodes that finished in
/// an iteration (NaN for none), as every algorithm's record reports them.
pub fn episode_means(fin: &[swarmpilot_sim::EpisodeMetrics]) -> [f64; 4] {
    let mean = |f: &dyn Fn(&swarmpilot_sim::EpisodeMetrics) -> f64| {
        if fin.is_empty() {
            f64::NAN
        } else {
            fin.iter().map(f).sum::<f64>() / fin.len() as f64
        }
    };
    [
        mean(&|m| m.episode_return as f64),
        mean(&|m| m.coverage_rate as f64),
        mean(&|m| m.mean_inspection_delay_s as f64),
        mean(&|m| m.energy_j as f64),
    ]
}

/// A record as JSON without its timing fields (which differ between two
/// runs of the same iteration): what the bit-for-bit resume tests compare.
#[cfg(test)]
pub(crate) fn without_timing(m: IterationMetrics) -> String {
    serde_json::to_string(&IterationMetrics {
        steps_per_s: 0.0,
        wall_s: 0.0,
        rollout_s: 0.0,
        update_s: 0.0,
        ..m
    })
    .expect("metrics serialise")
}
