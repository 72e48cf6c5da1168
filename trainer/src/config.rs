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
    /// GCN message, each switchable (the `[features]` table, the `--no-*`
    /// flags).
    MappoLlm,
    /// Shared-parameter MAPPO: one group, no contrastive loss, the base
    /// critic, no GCN message.
    Mappo,
    /// QMIX (Rashid et al. 2018): shared agent Q-networks on a discretised
    /// action set, a monotonic mixing hypernetwork on the global state,
    /// replay, target networks, double Q, ε-greedy (the `[qmix]` table).
    Qmix,
    /// MADDPG (Lowe et al. 2017): deterministic shared actor (the runtime's
    /// actor, no groups, no message), centralised critic on the state and
    /// every agent's action, replay, soft target updates, Gaussian
    /// exploration noise (the `[maddpg]` table).
    Maddpg,
}

impl Algo {
    /// Every algorithm, in the order reports list them.
    pub const ALL: [Algo; 4] = [Algo::MappoLlm, Algo::Mappo, Algo::Qmix, Algo::Maddpg];

    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Algo::MappoLlm => "mappo-llm",
            Algo::Mappo => "mappo",
            Algo::Qmix => "qmix",
            Algo::Maddpg => "maddpg",
        }
    }

    /// Whether this is an off-policy algorithm with a replay buffer.
    pub fn off_policy(self) -> bool {
        matches!(self, Algo::Qmix | Algo::Maddpg)
    }
}

/// Which grouper labels the swarm at every episode start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum GrouperKind {
    /// Deterministic spatial k-means ([`swarmpilot_sim::grouping::HeuristicGrouper`]).
    Heuristic,
    /// The grouping a perfect grouper could give: UAVs whose faults, as a
    /// full-information planner assigns them, lie together
    /// ([`swarmpilot_sim::grouping::OracleGrouper`]).
    Oracle,
    /// A control: nearby UAVs in different groups
    /// ([`swarmpilot_sim::grouping::AntiGrouper`]).
    Anti,
    /// An OpenAI-compatible LLM endpoint (`[llm]`), with the heuristic as
    /// fallback ([`crate::llm::LlmGrouper`]).
    Llm,
}

/// How the actor's output becomes the paper's action `(σ¹, σ²)`
/// ([`swarmpilot_runtime::actor::ActionHead`]); the env receives the paper's
/// action either way.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ActionHeadKind {
    /// The paper's: `σ¹ = tanh μ₀`, `σ² = (tanh μ₁ + 1)/2`. East lies at
    /// both saturated ends of the squash.
    Squash,
    /// A velocity vector: heading `atan2(μ₁, μ₀)`, speed `tanh |μ|`;
    /// continuous in every direction. The default: MAPPO's delay fell from
    /// 10.37 to 7.26 s on 3×8 and from 8.97 to 6.25 s on 5×12 (5 seeds,
    /// p < 0.001, `results/quality/`).
    #[default]
    Velocity,
}

impl ActionHeadKind {
    /// The runtime's head.
    pub fn head(self) -> swarmpilot_runtime::actor::ActionHead {
        match self {
            ActionHeadKind::Squash => swarmpilot_runtime::actor::ActionHead::Squash,
            ActionHeadKind::Velocity => swarmpilot_runtime::actor::ActionHead::Velocity,
        }
    }
}

/// The actor's body between the latent and the head
/// ([`swarmpilot_runtime::actor::GruF32`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// Feed-forward: the head reads the latent (the paper's actor).
    #[default]
    Mlp,
    /// Recurrent (on-policy MAPPO's rMAPPO): a GRU of
    /// [`swarmpilot_runtime::actor::GRU_HIDDEN`] between the latent and
    /// the head, its state reset at each episode start, trained with
    /// backpropagation through time over chunks of `data_chunk_length`
    /// steps. MAPPO and MAPPO-LLM only.
    Gru,
}

/// What the contrastive loss of eq. (21)–(25) acts on: the paper's "latent
/// representations z_j" do not say which layer; each reading is measured in
/// `results/fidelity/` (docs/training.md lists them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ContrastTarget {
    /// The actor's last hidden layer `h` (after ReLU), the layer the action
    /// head reads: the first reading.
    LastHidden,
    /// A projection head `g(h)` (Linear → ReLU → Linear) used only by the
    /// loss, as in SimCLR; it is trained but never exported. The default:
    /// on 5×12 it ties MAPPO (6.09 s both, 8 seeds) where the last hidden
    /// layer loses (6.56 s; `results/fidelity/`).
    #[default]
    Projection,
    /// The group embedding rows `z = E[ℓ]` of eq. (14): the literal
    /// reading. Positives are identical rows, so the loss only pushes the
    /// rows of different groups apart; it moves no trunk weight.
    Embedding,
    /// The actor's first hidden layer (after ReLU).
    FirstHidden,
}

impl ContrastTarget {
    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ContrastTarget::LastHidden => "last-hidden",
            ContrastTarget::Projection => "projection",
            ContrastTarget::Embedding => "embedding",
            ContrastTarget::FirstHidden => "first-hidden",
        }
    }
}

/// Where the attention of eq. (16)–(18) removes the UAV's own term.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SelfAttention {
    /// Before the softmax: the neighbours' weights sum to 1 (the first
    /// reading).
    #[default]
    Before,
    /// After the softmax, as the paper writes: the softmax runs over the
    /// UAV and its neighbours, and the neighbours' weights sum to
    /// `1 − α_jj`.
    After,
}

/// How group labels are numbered (re-exported from the simulator).
pub use swarmpilot_sim::grouping::GroupNumbering;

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

/// What QMIX and MADDPG share: the replay buffer and the update schedule.
///
/// An iteration collects one episode in each of the `envs` envs (from
/// fresh resets, as MAPPO's rollouts), stores them, then takes each
/// algorithm's `updates_per_iteration` gradient steps on minibatches of
/// `batch_size` transitions drawn uniformly from the buffer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OffPolicyConfig {
    /// Episodes the replay buffer holds (the oldest are overwritten).
    /// pymarl keeps 5000; 1000 of our 80-step episodes are 80 000
    /// transitions (≈ 60 MB on 3×8, ≈ 180 MB on 8×20, and the checkpoint
    /// holds the buffer: `--resume` is bit-for-bit).
    pub buffer_episodes: usize,
    /// Transitions per minibatch.
    pub batch_size: usize,
    /// Episodes in the buffer before the first update.
    pub learning_starts: u64,
    /// Factor on the team reward in the TD targets of QMIX and MADDPG
    /// (the Q-values they learn, and the `q_mean` they log, are in these
    /// scaled units; the reward the metrics report is not scaled): the
    /// `reward_scale` of DDPG/SAC practice. The reward's magnitude grows
    /// with w1 (eq. 10); on 3×8 at w1 = 20, 0.15 made MADDPG learn faster
    /// (8 000 episodes: 24.84 against 31.11 s) and no better at 40 000
    /// (25.15 against 26.80 s; `results/quality/maddpg-reward-scale/`).
    /// 1 (no scaling) keeps every run before the field bit for bit.
    pub reward_scale: f64,
}

impl Default for OffPolicyConfig {
    fn default() -> Self {
        OffPolicyConfig {
            buffer_episodes: 1000,
            batch_size: 1024,
            learning_starts: 32,
            reward_scale: 1.0,
        }
    }
}

/// QMIX's hyperparameters (pymarl's defaults where they apply).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QmixConfig {
    /// Adam learning rate (pymarl: 5e-4).
    pub lr: f64,
    /// ε at the start of training.
    pub epsilon_start: f64,
    /// ε after the anneal.
    pub epsilon_finish: f64,
    /// Env steps over which ε falls linearly (pymarl: 50 000).
    pub epsilon_anneal_steps: u64,
    /// Gradient steps per iteration. With 32 envs × 80 steps per
    /// iteration, 8 replays each transition ≈ 3.2 times, close to
    /// pymarl's QMIX (batches of 32 episodes, one update per 8 new
    /// episodes: ≈ 4). 32 learnt worse on 3×8 (seed 1, 1600 episodes:
    /// coverage 0.27 against 0.65).
    pub updates_per_iteration: usize,
    /// Gradient steps between hard copies into the target networks.
    /// pymarl copies every 200 episodes at one update per 8 new episodes,
    /// every 25 updates; at 200 updates (every 800 of our episodes) 3×8
    /// learnt markedly slower on seeds 1 and 3 (1600 episodes).
    pub target_update_interval: u64,
    /// Double Q: the online network picks the next action, the target
    /// network values it.
    pub double_q: bool,
    /// Hidden width of the agent Q-network (two ReLU layers).
    pub agent_hidden: usize,
    /// Width of the mixing network's hidden layer (pymarl: 32).
    pub mixing_embed: usize,
    /// Hidden width of the hypernetworks (pymarl's two-layer: 64).
    pub hypernet_hidden: usize,
    /// Headings of the discrete action set, evenly spaced from east
    /// (θ = 2πk/headings, σ¹ = θ/π − 1).
    pub headings: usize,
    /// Speeds of the discrete action set as fractions of v_max (σ²); each
    /// is combined with every heading, and hover (σ² = 0) is added.
    pub speeds: Vec<f32>,
}

impl Default for QmixConfig {
    fn default() -> Self {
        QmixConfig {
            lr: 5e-4,
            epsilon_start: 1.0,
            epsilon_finish: 0.05,
            epsilon_anneal_steps: 50_000,
            updates_per_iteration: 8,
            target_update_interval: 25,
            double_q: true,
            agent_hidden: 64,
            mixing_embed: 32,
            hypernet_hidden: 64,
            headings: 8,
            speeds: vec![0.5, 1.0],
        }
    }
}

impl QmixConfig {
    /// The discrete action set: `(σ¹, σ²)` per action, hover first.
    pub fn action_table(&self) -> Vec<[f32; 2]> {
        let mut t = vec![[0.0, 0.0]];
        for &v in &self.speeds {
            for k in 0..self.headings {
                let theta_over_pi = 2.0 * k as f32 / self.headings as f32;
                t.push([theta_over_pi - 1.0, v]);
            }
        }
        t
    }
}

/// MADDPG's hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaddpgConfig {
    /// Actor learning rate.
    pub actor_lr: f64,
    /// Critic learning rate.
    pub critic_lr: f64,
    /// Soft target update rate τ: θ' ← τ·θ + (1 − τ)·θ' after every step.
    pub tau: f64,
    /// Standard deviation of the Gaussian exploration noise, as a fraction
    /// of each action component's half range (σ¹: 1, σ²: 0.5).
    pub noise_std: f32,
    /// Gradient steps per iteration (each a critic and an actor step). 32
    /// (each transition replayed ≈ 13 times) against 8: coverage 0.77
    /// against 0.52 on 3×8 (seed 1, 1600 episodes); DDPG practice is far
    /// more (one batch of 256 per env step).
    pub updates_per_iteration: usize,
    /// Episodes at the start acted uniformly at random (the `start_steps`
    /// of DDPG/TD3 practice): the initial actor sends every UAV the same
    /// way, and small noise around it explores little.
    pub random_episodes: u64,
    /// Weight of the penalty on the actor's pre-squash output (MADDPG's
    /// 1e-3 regulariser; keeps tanh out of saturation).
    pub action_reg: f64,
    /// Hidden width of the centralised critic (two ReLU layers).
    pub critic_hidden: usize,
    /// Global gradient-norm clip of both networks (MADDPG: 0.5).
    pub max_grad_norm: f64,
}

impl Default for MaddpgConfig {
    fn default() -> Self {
        MaddpgConfig {
            actor_lr: 5e-4,
            critic_lr: 1e-3,
            tau: 0.01,
            noise_std: 0.1,
            updates_per_iteration: 32,
            random_episodes: 64,
            action_reg: 1e-3,
            critic_hidden: 64,
            max_grad_norm: 0.5,
        }
    }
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
    /// finished (Algorithm 1's outer loop). 40 000 (since
    /// `results/quality/budget/`: at 40 000 episodes MAPPO's and
    /// MAPPO-LLM's delays were lower than at 20 000 on every scenario, and
    /// every 95 % interval lay below local-greedy's mean; on this project's
    /// 2-core machine, two runs at a time, a MAPPO run then trains in
    /// 30–70 s, MAPPO-LLM in 2.3–3.8 min). 20 000 before, since
    /// `results/quality/approach/`; 8 000 in the first studies.
    pub episodes: u64,
    /// Parallel envs per rollout.
    pub envs: usize,
    /// Steps per rollout; 0 means the scenario's episode length `T` (every
    /// rollout starts from fresh episodes, MAPPO's `episode_length`).
    pub rollout_steps: usize,
    /// Threads stepping the envs (the networks run on one thread: on a
    /// small CPU one candle thread beats two).
    pub env_threads: usize,
    /// Implementation of the small ops of MAPPO-LLM's and MAPPO's actor and
    /// critic: `fused` CPU kernels (the default), or candle's plain ops
    /// (`reference`), to check them against (`crate::model::ops`). The two
    /// agree to float rounding. QMIX's and MADDPG's networks always use the
    /// fused dense layer.
    pub kernels: crate::model::ops::Kernels,
    /// Actor learning rate η: 7e-4 (default since results/peer: the peer
    /// MAPPO's step size reaches the return levels 29–44 % sooner for MAPPO
    /// and MAPPO-LLM on every scenario, final policies as good) or Table
    /// I's 3e-4.
    pub actor_lr: f64,
    /// Critic learning rate (7e-4, as the actor's).
    pub critic_lr: f64,
    /// Adam's ε (on-policy: 1e-5).
    pub adam_eps: f64,
    /// Discount γ: 0.97 (default since results/quality: with the entropy
    /// and σ below it cut MAPPO's 3×8 delay below local-greedy's) or
    /// Table I's 0.99.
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
    /// Entropy bonus coefficient: 0.03 (default since results/quality;
    /// the first runs used 0.01).
    pub entropy_coef: f64,
    /// Contrastive loss coefficient λ_contrast, eq. (26) (Table I: 0.2).
    pub contrast_coef: f64,
    /// Contrastive temperature χ, eq. (22).
    pub contrast_temperature: f64,
    /// What the contrastive loss acts on: `projection` (default since
    /// results/fidelity: it ties MAPPO on 5×12 where `last-hidden`, the
    /// first reading, loses), `last-hidden`, `embedding` or `first-hidden`.
    pub contrast_target: ContrastTarget,
    /// Where the attention removes the UAV's own term: `before` the
    /// softmax (default) or `after` it (the paper's text).
    pub self_attention: SelfAttention,
    /// How group labels are numbered: `spatial` (default since
    /// results/fidelity: by the angle of the group's centroid around the
    /// area's centre, so a label means the same part of the area in every
    /// episode) or `first-appearance` (label 0 is the group of UAV 0). Every grouper's partition, LLM
    /// replies included, is renumbered this way.
    pub group_numbering: GroupNumbering,
    /// Groups per swarm, `1..=4`; 0 (default) is the heuristic's rule
    /// `min(4, ⌈N_u/2⌉)` on the training scenario. The policy records it
    /// ([`TrainConfig::trained_groups`]) and is never flown with more.
    pub groups: usize,
    /// Global gradient-norm clip (on-policy: 10).
    pub max_grad_norm: f64,
    /// Initial log σ of the actor's Gaussian (state-independent, learnt):
    /// 0.5 (default since results/quality: more exploration early finds
    /// faster flight; −1 was worse, −0.5 was the first default).
    pub log_std_init: f32,
    /// Fault claims in the observation
    /// ([`swarmpilot_runtime::ObsEncoder::with_claims`]): the fault slots a
    /// neighbour in view is closer to come last, with mask −1. On by
    /// default since `results/quality/approach/` (local-greedy's split rule,
    /// which the actor did not learn from the neighbour offsets alone);
    /// `false` is the paper's observation. Recorded in the policy's flags,
    /// so every consumer encodes as the policy was trained.
    pub fault_claims: bool,
    /// Decay both learning rates linearly to 0 over the episode budget
    /// (CleanRL's `anneal_lr`; the rate of an iteration is
    /// `η·(1 − episodes done / episodes)`). Off by default (on-policy
    /// MAPPO's `use_linear_lr_decay`); `results/quality/approach/` measures
    /// it.
    pub anneal_lr: bool,
    /// Decay the entropy coefficient linearly to 0 over the episode budget,
    /// so the last updates train the policy that is flown (its mean) rather
    /// than a wide distribution. Off by default; measured with `anneal_lr`.
    pub anneal_entropy: bool,
    /// How the actor's output maps to the action (MAPPO and MAPPO-LLM;
    /// MADDPG always uses the squash): `velocity` (the default, measured
    /// in `results/quality/`) or `squash` (the paper's).
    pub action_head: ActionHeadKind,
    /// The actor's body: `mlp` (feed-forward, the default) or `gru`
    /// (recurrent; MAPPO and MAPPO-LLM). The critic stays feed-forward: it
    /// reads the global state, which holds every UAV's position and energy
    /// and every fault's status, so it has nothing to remember.
    pub policy: PolicyKind,
    /// Steps per chunk of the recurrent actor's backpropagation through
    /// time (on-policy MAPPO's `data_chunk_length`, 10): the rollout of
    /// each env is cut into chunks of this many steps, each starting from
    /// the GRU state the rollout stored there, and minibatches are made of
    /// whole chunks. Must divide the rollout length.
    pub data_chunk_length: usize,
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
    /// Replay and update schedule of QMIX and MADDPG.
    pub off_policy: OffPolicyConfig,
    /// QMIX's own hyperparameters.
    pub qmix: QmixConfig,
    /// MADDPG's own hyperparameters.
    pub maddpg: MaddpgConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            scenario: "3x8".into(),
            algo: Algo::MappoLlm,
            seed: 0,
            episodes: 40_000,
            envs: 32,
            rollout_steps: 0,
            env_threads: 1,
            kernels: crate::model::ops::Kernels::Fused,
            actor_lr: 7e-4,
            critic_lr: 7e-4,
            adam_eps: 1e-5,
            gamma: 0.97,
            gae_lambda: 0.95,
            clip: 0.2,
            value_clip: 0.2,
            epochs: 5,
            minibatches: 8,
            entropy_coef: 0.03,
            contrast_coef: 0.2,
            contrast_temperature: 0.5,
            contrast_target: ContrastTarget::Projection,
            self_attention: SelfAttention::Before,
            group_numbering: GroupNumbering::Spatial,
            groups: 0,
            max_grad_norm: 10.0,
            log_std_init: 0.5,
            fault_claims: true,
            anneal_lr: false,
            anneal_entropy: false,
            action_head: ActionHeadKind::Velocity,
            policy: PolicyKind::Mlp,
            data_chunk_length: 10,
            value_norm: true,
            advantage_norm: true,
            checkpoint_every: 10,
            grouper: GrouperKind::Heuristic,
            features: Features::default(),
            llm: crate::llm::LlmConfig::default(),
            off_policy: OffPolicyConfig::default(),
            qmix: QmixConfig::default(),
            maddpg: MaddpgConfig::default(),
        }
    }
}

impl TrainConfig {
    /// The features in force (`mappo` and the off-policy baselines switch
    /// all off).
    pub fn effective_features(&self) -> Features {
        match self.algo {
            Algo::MappoLlm => self.features,
            Algo::Mappo | Algo::Qmix | Algo::Maddpg => Features::NONE,
        }
    }

    /// The number of group labels a run trains (and its policy reads) on
    /// a swarm of `n_uavs`: `groups`, or the heuristic's rule when 0; one
    /// without groups.
    pub fn trained_groups(&self, n_uavs: usize) -> usize {
        if !self.effective_features().llm_groups {
            1
        } else if self.groups == 0 {
            swarmpilot_sim::grouping::HeuristicGrouper::default_groups(n_uavs)
        } else {
            self.groups
        }
    }

    /// A short label naming the algorithm and its ablations, for plots.
    pub fn label(&self) -> String {
        let f = self.effective_features();
        if self.algo != Algo::MappoLlm {
            return self.algo.name().into();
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
        if self.data_chunk_length == 0 || self.data_chunk_length > 100_000 {
            return Err(format!(
                "config: data_chunk_length must be in 1..=100000, got {}",
                self.data_chunk_length
            ));
        }
        if self.policy == PolicyKind::Gru && !matches!(self.algo, Algo::Mappo | Algo::MappoLlm) {
            return Err(format!(
                "config: policy = \"gru\" is for MAPPO and MAPPO-LLM, not {:?}",
                self.algo
            ));
        }
        if self.groups > swarmpilot_runtime::actor::G_MAX {
            return Err(format!(
                "config: groups must be 0 (the heuristic's rule) or 1..={}, got {}",
                swarmpilot_runtime::actor::G_MAX,
                self.groups
            ));
        }
        if self.checkpoint_every == 0 {
            return Err("config: checkpoint_every must be ≥ 1".into());
        }
        self.llm.validate().map_err(|e| format!("config: {e}"))?;
        let o = &self.off_policy;
        for (v, name, max) in [
            (
                o.buffer_episodes,
                "off_policy.buffer_episodes",
                1_000_000usize,
            ),
            (o.batch_size, "off_policy.batch_size", 1 << 20),
            (
                self.qmix.updates_per_iteration,
                "qmix.updates_per_iteration",
                100_000,
            ),
            (
                self.maddpg.updates_per_iteration,
                "maddpg.updates_per_iteration",
                100_000,
            ),
            (self.qmix.agent_hidden, "qmix.agent_hidden", 4096),
            (self.qmix.mixing_embed, "qmix.mixing_embed", 4096),
            (self.qmix.hypernet_hidden, "qmix.hypernet_hidden", 4096),
            (self.qmix.headings, "qmix.headings", 360),
            (self.maddpg.critic_hidden, "maddpg.critic_hidden", 4096),
        ] {
            if v == 0 || v > max {
                return Err(format!("config: {name} must be in 1..={max}, got {v}"));
            }
        }
        if !(o.reward_scale.is_finite() && o.reward_scale > 0.0 && o.reward_scale <= 1000.0) {
            return Err(format!(
                "config: off_policy.reward_scale must be in (0, 1000], got {}",
                o.reward_scale
            ));
        }
        let q = &self.qmix;
        pos(q.lr, "qmix.lr")?;
        for (v, name) in [
            (q.epsilon_start, "qmix.epsilon_start"),
            (q.epsilon_finish, "qmix.epsilon_finish"),
        ] {
            unit(v as f32, name)?;
        }
        if q.target_update_interval == 0 {
            return Err("config: qmix.target_update_interval must be ≥ 1".into());
        }
        if q.speeds.is_empty() || q.speeds.len() > 16 {
            return Err("config: qmix.speeds must list 1 to 16 speeds".into());
        }
        for &v in &q.speeds {
            if !(v > 0.0 && v <= 1.0) {
                return Err(format!(
                    "config: qmix.speeds are fractions of v_max in (0, 1], got {v}"
                ));
            }
        }
        let m = &self.maddpg;
        pos(m.actor_lr, "maddpg.actor_lr")?;
        pos(m.critic_lr, "maddpg.critic_lr")?;
        pos(m.max_grad_norm, "maddpg.max_grad_norm")?;
        nonneg(m.action_reg, "maddpg.action_reg")?;
        if !(m.tau > 0.0 && m.tau <= 1.0) {
            return Err(format!(
                "config: maddpg.tau must be in (0, 1], got {}",
                m.tau
            ));
        }
        if !(m.noise_std.is_finite() && m.noise_std >= 0.0 && m.noise_std <= 10.0) {
            return Err(format!(
                "config: maddpg.noise_std must be in [0, 10], got {}",
                m.noise_std
            ));
        }
        Ok(())
    }

    /// Parses a config file's text.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, String> {
        let c: TrainConfig = toml::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
        c.validate().map_err(|e| format!("{origin}: {e}"))?;
        Ok(c)
    }

    /// Parses a config a checkpoint stored: a reading the writing version
    /// did not have yet is the one that version used
    /// ([`TrainConfig::LEGACY_READINGS`]), not today's default, so an old
    /// run resumes and evaluates as it was trained.
    pub fn from_stored_toml(text: &str, origin: &str) -> Result<Self, String> {
        let mut t: toml::Table = toml::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
        for (key, legacy) in Self::LEGACY_READINGS {
            t.entry(key)
                .or_insert_with(|| toml::Value::String(legacy.to_string()));
        }
        for (key, legacy) in Self::LEGACY_SWITCHES {
            t.entry(key).or_insert(toml::Value::Boolean(legacy));
        }
        let c: TrainConfig = t
            .try_into()
            .map_err(|e: toml::de::Error| format!("{origin}: {e}"))?;
        c.validate().map_err(|e| format!("{origin}: {e}"))?;
        Ok(c)
    }

    /// The readings before each became a switch (session of the velocity
    /// head and of the fidelity study): what a stored config without the
    /// field was trained with.
    pub const LEGACY_READINGS: [(&'static str, &'static str); 5] = [
        ("action_head", "squash"),
        ("policy", "mlp"),
        ("contrast_target", "last-hidden"),
        ("group_numbering", "first-appearance"),
        ("self_attention", "before"),
    ];

    /// The switches a stored config without the field was trained with
    /// (as [`TrainConfig::LEGACY_READINGS`]).
    pub const LEGACY_SWITCHES: [(&'static str, bool); 3] = [
        ("fault_claims", false),
        ("anneal_lr", false),
        ("anneal_entropy", false),
    ];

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
    #[test]
    fn a_stored_config_without_a_reading_means_the_reading_it_was_trained_with() {
        // A checkpoint written before the readings were switches: none of
        // the four keys.
        let mut t: toml::Table = toml::from_str(&TrainConfig::default().to_toml()).unwrap();
        for (k, _) in TrainConfig::LEGACY_READINGS {
            t.remove(k);
        }
        for (k, _) in TrainConfig::LEGACY_SWITCHES {
            t.remove(k);
        }
        let old = toml::to_string(&t).unwrap();
        let stored = TrainConfig::from_stored_toml(&old, "old").unwrap();
        assert!(!stored.fault_claims && !stored.anneal_lr && !stored.anneal_entropy);
        assert_eq!(stored.action_head, ActionHeadKind::Squash);
        assert_eq!(stored.contrast_target, ContrastTarget::LastHidden);
        assert_eq!(stored.group_numbering, GroupNumbering::FirstAppearance);
        assert_eq!(stored.self_attention, SelfAttention::Before);
        // A fresh config file without them gets today's defaults; a stored
        // one that has them keeps them.
        let fresh = TrainConfig::from_toml(&old, "new").unwrap();
        assert_eq!(fresh.contrast_target, ContrastTarget::Projection);
        assert_eq!(fresh.group_numbering, GroupNumbering::Spatial);
        assert_eq!(fresh.action_head, ActionHeadKind::Velocity);
        assert!(fresh.fault_claims);
        let today = TrainConfig::default();
        assert_eq!(
            TrainConfig::from_stored_toml(&today.to_toml(), "now").unwrap(),
            today
        );
    }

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
        for bad in ["0.0", "-1.0", "nan", "inf", "1e6"] {
            let e = TrainConfig::from_toml(&format!("[off_policy]\nreward_scale = {bad}\n"), "f")
                .unwrap_err();
            assert!(e.contains("off_policy.reward_scale"), "{bad}: {e}");
        }
        // A config written before the field (every stored run's) means no
        // scaling, the behaviour it was trained with.
        let mut t: toml::Table = toml::from_str(&c.to_toml()).unwrap();
        t["off_policy"]
            .as_table_mut()
            .unwrap()
            .remove("reward_scale");
        let old = TrainConfig::from_stored_toml(&toml::to_string(&t).unwrap(), "old").unwrap();
        assert_eq!(old.off_policy.reward_scale, 1.0);
        let mappo = TrainConfig {
            algo: Algo::Mappo,
            ..c
        };
        assert_eq!(mappo.effective_features(), Features::NONE);
        assert_eq!(mappo.label(), "mappo");
    }
}
