//! MAPPO-LLM training (the paper's Algorithm 1), readable as one page:
//!
//! 1. every env starts fresh episodes (seeded by run seed and iteration);
//!    the grouper labels each swarm (and again at every auto-reset);
//! 2. a rollout of `rollout_steps` steps, all agents of all envs in one
//!    actor forward per step ([`Collector`]);
//! 3. the critic values every env-step (and the state after the last);
//!    GAE (34) on the team reward gives advantages and returns;
//! 4. `epochs` passes of `minibatches` minibatches (split by env-step):
//!    actor loss = clipped surrogate (15) − entropy bonus + λ_contrast ·
//!    contrastive loss (21)–(26); critic loss = clipped value loss (35) on
//!    ValueNorm-normalised targets; Adam, gradient-norm clipping, separate
//!    optimisers (MAPPO's practice);
//! 5. the diagnostics (approx-KL, clip fraction, explained variance,
//!    steps/s) go to [`IterationMetrics`].
//!
//! The state of a run between iterations is its networks, optimiser
//! moments, ValueNorm statistics, RNG position and counters: exactly what
//! [`MappoTrainer::save_checkpoint`] writes, so `--resume` continues
//! bit-for-bit.

use crate::checkpoint::{
    ckpt_err, load_vars, read_config, read_for_resume, sorted_vars, var_tensors, write_checkpoint,
    RngState,
};
use crate::config::{ContrastTarget, TrainConfig};
use crate::contrastive::{
    advantage_weighted_contrastive_loss, advantage_weights, ContrastMasks, GroupCosines,
};
use crate::error::TrainError;
use crate::init::orthogonal_init;
use crate::learner::iteration_seed;
use crate::metrics::{episode_means, IterationMetrics};
use crate::model::actor::{CandleActor, EgoGraphRows, GraphBatch, ProjectionHead};
use crate::model::critic::{GroupBatch, GroupCritic};
use crate::optim::{Adam, AdamParams};
use crate::policy_io::{actor_flags, recurrent, stamp_groups, training_grouper};
use crate::ppo::{
    clipped_surrogate_loss, clipped_value_loss, explained_variance, gaussian_entropy,
    gaussian_log_prob, generalized_advantages, ratio_stats, ValueNorm,
};
use crate::rollout::{Collector, Rollout};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;
use swarmpilot_runtime::actor::{ActorF32, ACTION_DIM};
use swarmpilot_runtime::{GroupLabel, OBS_DIM};
use swarmpilot_sim::grouping::Grouper;
use swarmpilot_sim::{Scenario, VecEnv};

/// The run's counters, saved with the checkpoint.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct Counters {
    iteration: u64,
    episodes: u64,
    env_steps: u64,
    actor_steps: u64,
    critic_steps: u64,
    value_norm: [f64; 3],
    rng_seed: String,
    rng_stream: u64,
    rng_word_pos: String,
}

pub use crate::checkpoint::CHECKPOINT_FORMAT;

/// A training run in memory.
pub struct MappoTrainer {
    /// The configuration.
    pub cfg: TrainConfig,
    /// The scenario.
    pub scenario: Scenario,
    env: VecEnv,
    collector: Collector,
    grouper: Box<dyn Grouper>,
    actor_vars: VarMap,
    critic_vars: VarMap,
    actor: CandleActor,
    projection: Option<ProjectionHead>,
    critic: GroupCritic,
    log_std: Var,
    opt_actor: Adam,
    opt_critic: Adam,
    value_norm: ValueNorm,
    rng: ChaCha8Rng,
    counters: Counters,
    started: Instant,
}

impl std::fmt::Debug for MappoTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MappoTrainer")
            .field("cfg", &self.cfg)
            .field("iteration", &self.counters.iteration)
            .finish_non_exhaustive()
    }
}

/// A rollout with its advantages and normalised targets, per env-step.
struct Prepared {
    rollout: Rollout,
    adv: Vec<f32>,
    raw_adv: Vec<f32>,
    returns_n: Vec<f32>,
    values_n: Vec<f32>,
    explained_variance: f64,
}

/// The losses and diagnostics of one minibatch.
struct MinibatchStats {
    policy_loss: f64,
    value_loss: f64,
    contrastive: f64,
    approx_kl: f64,
    clip_fraction: f64,
    grad_norm: f64,
    /// Latent cosines by group (only when asked for).
    cos: GroupCosines,
}

/// Rows of one minibatch, gathered from the rollout.
struct Minibatch {
    obs: Tensor,
    graph: GraphBatch,
    groups: Vec<GroupLabel>,
    groups_t: Tensor,
    actions: Tensor,
    old_log_probs: Tensor,
    adv_agents: Tensor,
    contrast_weight: Tensor,
    states: Tensor,
    returns: Tensor,
    old_values: Tensor,
    /// The recurrent actor's chunks: the GRU state each chunk starts from
    /// `[C·N_u, H]` and the reset mask `[L, C·N_u]` (rows time-major:
    /// [`chunk_rows`]); `None` for the feed-forward actor.
    memory: Option<(Tensor, Tensor)>,
}

/// The rows (`t·E + e`) of the chunks `(e, t0)` of `len` steps, time-major:
/// step 0 of every chunk, then step 1, … (the order the recurrent actor's
/// pass reads, [`CandleActor::forward_recurrent`]).
fn chunk_rows(chunks: &[(usize, usize)], len: usize, envs: usize) -> Vec<usize> {
    (0..len)
        .flat_map(|k| chunks.iter().map(move |&(e, t0)| (t0 + k) * envs + e))
        .collect()
}

impl MappoTrainer {
    /// A fresh run of `cfg` on `scenario` (initialised networks, iteration
    /// 0). The scenario is the value `cfg.scenario` names, loaded by the
    /// caller (see [`crate::run_dir`]).
    pub fn new(cfg: TrainConfig, scenario: Scenario) -> Result<Self, TrainError> {
        cfg.validate().map_err(TrainError::Config)?;
        let mut env = VecEnv::new(&scenario, cfg.envs, cfg.env_threads)
            .map_err(|e| TrainError::Config(e.to_string()))?;
        env.set_fault_claims(cfg.fault_claims);
        let t = scenario.world.episode_steps as usize;
        let rollout_len = if cfg.rollout_steps == 0 {
            t
        } else {
            cfg.rollout_steps
        };
        if recurrent(&cfg) && rollout_len % cfg.data_chunk_length != 0 {
            return Err(TrainError::Config(format!(
                "config: data_chunk_length {} must divide the rollout length {rollout_len} \
                 (rollout_steps, or the episode length of {})",
                cfg.data_chunk_length, scenario.name
            )));
        }
        if cfg.rollout_steps != 0 && cfg.rollout_steps < t {
            // Rollouts start fresh episodes: a shorter one would never
            // finish an episode, and the budget would never be spent.
            return Err(TrainError::Config(format!(
                "config: rollout_steps must be 0 or at least the episode length {t} of {}, got {}",
                scenario.name, cfg.rollout_steps
            )));
        }
        let dev = Device::Cpu;
        let features = cfg.effective_features();
        let actor_vars = VarMap::new();
        let mut actor =
            CandleActor::with_memory(&actor_vars, actor_flags(&cfg), recurrent(&cfg), &dev)?;
        actor.kernels = cfg.kernels;
        actor_vars.get(
            ACTION_DIM,
            "actor.log_std",
            candle_nn::Init::Const(0.0),
            DType::F32,
            &dev,
        )?;
        let log_std = actor_vars.data().lock().expect("var map lock")["actor.log_std"].clone();
        let projection = (features.contrastive
            && cfg.contrast_target == ContrastTarget::Projection)
            .then(|| ProjectionHead::new(&actor_vars, &dev))
            .transpose()?;
        let critic_vars = VarMap::new();
        let mut critic =
            GroupCritic::new(&critic_vars, env.state_dim(), features.group_critic, &dev)?;
        critic.kernels = cfg.kernels;
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        orthogonal_init(&actor_vars, &mut rng)?;
        orthogonal_init(&critic_vars, &mut rng)?;
        log_std.set(&Tensor::full(cfg.log_std_init, ACTION_DIM, &dev)?)?;
        let opt_actor = Adam::new(
            sorted_vars(&actor_vars),
            AdamParams {
                lr: cfg.actor_lr,
                beta1: 0.9,
                beta2: 0.999,
                eps: cfg.adam_eps,
            },
        )?;
        let opt_critic = Adam::new(
            sorted_vars(&critic_vars),
            AdamParams {
                lr: cfg.critic_lr,
                beta1: 0.9,
                beta2: 0.999,
                eps: cfg.adam_eps,
            },
        )?;
        let collector = Collector::new(&env);
        Ok(MappoTrainer {
            grouper: training_grouper(&cfg, scenario.n_uavs, None)?,
            scenario,
            env,
            collector,
            actor_vars,
            critic_vars,
            actor,
            projection,
            critic,
            log_std,
            opt_actor,
            opt_critic,
            value_norm: ValueNorm::new(0.99999, 1e-5),
            rng,
            counters: Counters::default(),
            started: Instant::now(),
            cfg,
        })
    }

    /// Replaces the grouper (for example an LLM grouper with a cache file in
    /// the run directory).
    pub fn set_grouper(&mut self, g: Box<dyn Grouper>) {
        self.grouper = g;
    }

    /// Steps of one rollout.
    pub fn rollout_steps(&self) -> usize {
        if self.cfg.rollout_steps == 0 {
            self.scenario.world.episode_steps as usize
        } else {
            self.cfg.rollout_steps
        }
    }

    /// Episodes finished so far.
    pub fn episodes(&self) -> u64 {
        self.counters.episodes
    }

    /// Iterations done.
    pub fn iteration(&self) -> u64 {
        self.counters.iteration
    }

    /// Whether the budget is spent (`episodes` episodes have finished).
    pub fn done(&self) -> bool {
        self.counters.episodes >= self.cfg.episodes
    }

    /// The actor as the runtime's f32 reference actor (with the trained
    /// number of groups and the label numbering).
    pub fn runtime_actor(&self) -> Result<ActorF32, TrainError> {
        let mut a = self.actor.to_runtime()?;
        stamp_groups(&mut a, &self.cfg, self.scenario.n_uavs);
        Ok(a)
    }

    fn critic_values(
        &self,
        states: &[f32],
        obs: &[f32],
        groups: &[GroupLabel],
    ) -> Result<Vec<f32>, TrainError> {
        let dev = Device::Cpu;
        let sd = self.env.state_dim();
        let m = states.len() / sd;
        let s = Tensor::from_vec(states.to_vec(), (m, sd), &dev)?;
        let o = Tensor::from_vec(obs.to_vec(), (obs.len() / OBS_DIM, OBS_DIM), &dev)?;
        let gb = GroupBatch::new(groups, self.env.n_agents(), &dev)?;
        Ok(self.critic.forward(&s, &o, &gb)?.to_vec1()?)
    }

    fn gather(
        &self,
        r: &Rollout,
        rows: &[usize],
        adv: &[f32],
        raw_adv: &[f32],
        returns_n: &[f32],
        values_n: &[f32],
    ) -> Result<Minibatch, TrainError> {
        let dev = Device::Cpu;
        let nu = self.env.n_agents();
        let sd = self.env.state_dim();
        let (mut obs, mut groups, mut actions, mut lp, mut adv_a, mut w_raw) = (
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
            Vec::new(),
        );
        let (mut states, mut ret, mut oldv) = (Vec::new(), Vec::new(), Vec::new());
        let with_graphs = r.graphs.agents() > 0;
        let mut graphs = EgoGraphRows::default();
        for &row in rows {
            // row = t·E + e; its agents are rows row·N_u .. (row+1)·N_u.
            let a0 = row * nu;
            if with_graphs {
                graphs.extend_from(&r.graphs, a0..a0 + nu);
            }
            obs.extend_from_slice(&r.obs[a0 * OBS_DIM..(a0 + nu) * OBS_DIM]);
            groups.extend_from_slice(&r.groups[a0..a0 + nu]);
            actions.extend_from_slice(&r.actions[a0 * ACTION_DIM..(a0 + nu) * ACTION_DIM]);
            lp.extend_from_slice(&r.log_probs[a0..a0 + nu]);
            for _ in 0..nu {
                adv_a.push(adv[row]);
                w_raw.push(raw_adv[row]);
            }
            states.extend_from_slice(&r.states[row * sd..(row + 1) * sd]);
            ret.push(returns_n[row]);
            oldv.push(values_n[row]);
        }
        let n = rows.len();
        let graph = if with_graphs {
            graphs.to_batch(&dev)?
        } else {
            GraphBatch::none(n * nu)
        };
        let w = advantage_weights(&w_raw, 1e-8);
        Ok(Minibatch {
            obs: Tensor::from_vec(obs, (n * nu, OBS_DIM), &dev)?,
            graph,
            groups_t: crate::model::label_tensor(&groups, &dev)?,
            groups,
            actions: Tensor::from_vec(actions, (n * nu, ACTION_DIM), &dev)?,
            old_log_probs: Tensor::from_vec(lp, n * nu, &dev)?,
            adv_agents: Tensor::from_vec(adv_a, n * nu, &dev)?,
            contrast_weight: Tensor::from_vec(w, (n, nu), &dev)?,
            states: Tensor::from_vec(states, (n, sd), &dev)?,
            returns: Tensor::from_vec(ret, n, &dev)?,
            old_values: Tensor::from_vec(oldv, n, &dev)?,
            memory: None,
        })
    }

    /// [`MappoTrainer::gather`] for the recurrent actor: the chunks `(e,
    /// t0)` of `data_chunk_length` steps, rows time-major, with each
    /// chunk's initial GRU state (stored by the rollout) and reset mask (0
    /// at a step whose previous step ended the episode).
    fn gather_chunks(
        &self,
        p: &Prepared,
        chunks: &[(usize, usize)],
    ) -> Result<Minibatch, TrainError> {
        let r = &p.rollout;
        let (len, e_n, nu) = (self.cfg.data_chunk_length, r.envs, self.env.n_agents());
        let rows = chunk_rows(chunks, len, e_n);
        let mut mb = self.gather(r, &rows, &p.adv, &p.raw_adv, &p.returns_n, &p.values_n)?;
        let h = swarmpilot_runtime::actor::GRU_HIDDEN;
        let mut h0 = Vec::with_capacity(chunks.len() * nu * h);
        for &(e, t0) in chunks {
            let a0 = (t0 * e_n + e) * nu;
            h0.extend_from_slice(&r.hidden[a0 * h..(a0 + nu) * h]);
        }
        let mut keep = Vec::with_capacity(len * chunks.len() * nu);
        for k in 0..len {
            for &(e, t0) in chunks {
                let reset = k > 0 && r.dones[(t0 + k - 1) * e_n + e];
                keep.extend(std::iter::repeat_n(if reset { 0.0f32 } else { 1.0 }, nu));
            }
        }
        let dev = Device::Cpu;
        let c = chunks.len() * nu;
        mb.memory = Some((
            Tensor::from_vec(h0, (c, h), &dev)?,
            Tensor::from_vec(keep, (len, c), &dev)?,
        ));
        Ok(mb)
    }

    /// The chunks `(e, t0)` of a rollout of `steps` steps of `envs` envs.
    fn chunks(&self, steps: usize, envs: usize) -> Vec<(usize, usize)> {
        let len = self.cfg.data_chunk_length;
        (0..steps / len)
            .flat_map(|c| (0..envs).map(move |e| (e, c * len)))
            .collect()
    }

    /// Steps 1–3: fresh episodes, one rollout, values, GAE, targets.
    fn prepare(&mut self) -> Result<Prepared, TrainError> {
        let cfg = self.cfg.clone();
        let e_n = self.env.n_envs();
        let t_len = self.rollout_steps();
        self.env
            .reset(iteration_seed(cfg.seed, self.counters.iteration));
        self.collector.restart();
        let r = self.collector.collect(
            &mut self.env,
            &self.actor,
            self.log_std.as_tensor(),
            self.grouper.as_mut(),
            t_len,
            &mut self.rng,
        )?;
        // Values (denormalised), GAE (34) per env column.
        let v_all = self.critic_values(&r.states, &r.obs, &r.groups)?;
        let v_last = self.critic_values(&r.last_states, &r.last_obs, &r.last_groups)?;
        let denorm = |vn: &ValueNorm, v: f32| if cfg.value_norm { vn.denormalize(v) } else { v };
        let values: Vec<Vec<f32>> = v_all
            .chunks_exact(e_n)
            .map(|c| c.iter().map(|&v| denorm(&self.value_norm, v)).collect())
            .collect();
        let next: Vec<f32> = v_last
            .iter()
            .map(|&v| denorm(&self.value_norm, v))
            .collect();
        let rewards: Vec<Vec<f32>> = r.rewards.chunks_exact(e_n).map(|c| c.to_vec()).collect();
        let dones: Vec<Vec<bool>> = r.dones.chunks_exact(e_n).map(|c| c.to_vec()).collect();
        let (adv2, ret2) =
            generalized_advantages(&rewards, &values, &dones, &next, cfg.gamma, cfg.gae_lambda);
        let raw_adv: Vec<f32> = adv2.concat();
        let returns: Vec<f32> = ret2.concat();
        let values_flat: Vec<f32> = values.concat();
        let ev = explained_variance(&values_flat, &returns);
        if cfg.value_norm {
            self.value_norm.update(&returns);
        }
        let norm = |v: f32| {
            if cfg.value_norm {
                self.value_norm.normalize(v)
            } else {
                v
            }
        };
        let returns_n: Vec<f32> = returns.iter().map(|&v| norm(v)).collect();
        let values_n: Vec<f32> = values_flat.iter().map(|&v| norm(v)).collect();
        let adv: Vec<f32> = if cfg.advantage_norm {
            let n = raw_adv.len() as f64;
            let m = raw_adv.iter().map(|&a| a as f64).sum::<f64>() / n;
            let var = raw_adv.iter().map(|&a| (a as f64 - m).powi(2)).sum::<f64>() / n;
            let sd = var.sqrt() + 1e-8;
            raw_adv
                .iter()
                .map(|&a| ((a as f64 - m) / sd) as f32)
                .collect()
        } else {
            raw_adv.clone()
        };
        Ok(Prepared {
            rollout: r,
            adv,
            raw_adv,
            returns_n,
            values_n,
            explained_variance: ev,
        })
    }

    /// One gradient step of the actor and one of the critic on a minibatch;
    /// with `diagnose`, also the latent cosines by group (before the step).
    fn update_minibatch(
        &mut self,
        mb: &Minibatch,
        diagnose: bool,
    ) -> Result<MinibatchStats, TrainError> {
        let cfg = &self.cfg;
        let features = cfg.effective_features();
        let nu = self.env.n_agents();
        // Actor: (15) − entropy + λ·(21).
        let out = match &mb.memory {
            Some((h0, keep)) => {
                self.actor
                    .forward_recurrent(&mb.obs, &mb.graph, &mb.groups_t, h0, keep)?
                    .0
            }
            None => self.actor.forward(&mb.obs, &mb.graph, &mb.groups_t)?,
        };
        let logp = gaussian_log_prob(&mb.actions, &out.mean, self.log_std.as_tensor())?;
        let log_ratio = logp.sub(&mb.old_log_probs)?;
        let pg = clipped_surrogate_loss(&log_ratio, &mb.adv_agents, cfg.clip)?;
        let ent = gaussian_entropy(self.log_std.as_tensor())?;
        let entropy_coef = if cfg.anneal_entropy {
            cfg.entropy_coef * self.budget_left()
        } else {
            cfg.entropy_coef
        };
        let mut loss = pg.sub(&ent.affine(entropy_coef, 0.0)?)?;
        let mut contrastive = 0.0;
        let contrast_on = features.contrastive && cfg.contrast_coef > 0.0;
        let target = match cfg.contrast_target {
            _ if !contrast_on => out.latent.clone(),
            ContrastTarget::LastHidden => out.latent.clone(),
            ContrastTarget::FirstHidden => out.first_hidden.clone(),
            ContrastTarget::Embedding => out.embedding.clone(),
            ContrastTarget::Projection => self
                .projection
                .as_ref()
                .expect("built with the projection target")
                .forward(&out.latent, cfg.kernels)?,
        };
        let cos = if diagnose {
            let h = target.dim(1)?;
            let flat: Vec<f32> = target.flatten_all()?.to_vec1()?;
            GroupCosines::of(&flat, h, &mb.groups, nu)
        } else {
            GroupCosines::default()
        };
        if contrast_on {
            let masks = ContrastMasks::new(&mb.groups, nu, &Device::Cpu)?;
            let c = advantage_weighted_contrastive_loss(
                &target,
                &masks,
                &mb.contrast_weight,
                cfg.contrast_temperature,
                cfg.kernels,
            )?;
            contrastive = c.to_scalar::<f32>()? as f64;
            loss = loss.add(&c.affine(cfg.contrast_coef, 0.0)?)?;
        }
        let grads = loss.backward()?;
        let grad_norm = self.opt_actor.step(&grads, cfg.max_grad_norm)?;
        // Critic: (35).
        let gb = GroupBatch::new(&mb.groups, nu, &Device::Cpu)?;
        let v = self.critic.forward(&mb.states, &mb.obs, &gb)?;
        let vloss = clipped_value_loss(&v, &mb.old_values, &mb.returns, cfg.value_clip)?;
        let grads = vloss.backward()?;
        self.opt_critic.step(&grads, cfg.max_grad_norm)?;
        let s = ratio_stats(&log_ratio.to_vec1::<f32>()?, cfg.clip);
        Ok(MinibatchStats {
            policy_loss: pg.to_scalar::<f32>()? as f64,
            value_loss: vloss.to_scalar::<f32>()? as f64,
            contrastive,
            approx_kl: s.approx_kl,
            clip_fraction: s.clip_fraction,
            grad_norm,
            cos,
        })
    }

    /// Times the PPO update: one actor and one critic step (forward,
    /// backward, Adam) on minibatches of `agent_samples` agent rows from a
    /// rollout of this run's config; returns the wall time of each of
    /// `reps` updates (after one warm-up).
    pub fn time_update(
        &mut self,
        agent_samples: usize,
        reps: usize,
    ) -> Result<Vec<f64>, TrainError> {
        let p = self.prepare()?;
        let nu = self.env.n_agents();
        let rows_total = p.rollout.steps * p.rollout.envs;
        let rows = agent_samples.div_ceil(nu).clamp(1, rows_total);
        let idx: Vec<usize> = (0..rows).collect();
        let all_chunks = self.chunks(p.rollout.steps, p.rollout.envs);
        let n_chunks = rows
            .div_ceil(self.cfg.data_chunk_length)
            .clamp(1, all_chunks.len());
        let mut times = Vec::with_capacity(reps);
        for i in 0..=reps {
            let t0 = Instant::now();
            let mb = if self.actor.recurrent() {
                self.gather_chunks(&p, &all_chunks[..n_chunks])?
            } else {
                self.gather(
                    &p.rollout,
                    &idx,
                    &p.adv,
                    &p.raw_adv,
                    &p.returns_n,
                    &p.values_n,
                )?
            };
            self.update_minibatch(&mb, false)?;
            if i > 0 {
                times.push(t0.elapsed().as_secs_f64());
            }
        }
        Ok(times)
    }

    /// The share of the episode budget not yet spent, in `[0, 1]`: the
    /// factor of the linear schedules (`anneal_lr`, `anneal_entropy`).
    fn budget_left(&self) -> f64 {
        let total = self.cfg.episodes.max(1) as f64;
        (1.0 - self.counters.episodes as f64 / total).clamp(0.0, 1.0)
    }

    /// Runs one iteration (rollout + update) and returns its record.
    pub fn step(&mut self) -> Result<IterationMetrics, TrainError> {
        let t0 = Instant::now();
        let cfg = self.cfg.clone();
        if cfg.anneal_lr {
            let f = self.budget_left();
            self.opt_actor.params.lr = cfg.actor_lr * f;
            self.opt_critic.params.lr = cfg.critic_lr * f;
        }
        let nu = self.env.n_agents();
        let e_n = self.env.n_envs();
        let t_len = self.rollout_steps();
        let p = self.prepare()?;
        let rollout_s = t0.elapsed().as_secs_f64();
        let r = &p.rollout;
        // 4: the update.
        let rows_total = t_len * e_n;
        let mut order: Vec<usize> = (0..rows_total).collect();
        let mb_size = rows_total.div_ceil(cfg.minibatches);
        // The recurrent actor's minibatches are whole chunks (on-policy
        // MAPPO's recurrent generator): `minibatches` sets of chunks.
        let mut chunks = self.chunks(t_len, e_n);
        let chunks_per_mb = chunks.len().div_ceil(cfg.minibatches).max(1);
        let (mut pl, mut vl, mut cl, mut kl, mut cf, mut gn, mut k) =
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0usize);
        let mut cos = GroupCosines::default();
        let batches = if self.actor.recurrent() {
            chunks.len().div_ceil(chunks_per_mb)
        } else {
            rows_total.div_ceil(mb_size)
        };
        for epoch in 0..cfg.epochs {
            if self.actor.recurrent() {
                chunks.shuffle(&mut self.rng);
            } else {
                order.shuffle(&mut self.rng);
            }
            for b in 0..batches {
                let mb = if self.actor.recurrent() {
                    let set =
                        &chunks[b * chunks_per_mb..((b + 1) * chunks_per_mb).min(chunks.len())];
                    self.gather_chunks(&p, set)?
                } else {
                    let rows = &order[b * mb_size..((b + 1) * mb_size).min(rows_total)];
                    self.gather(r, rows, &p.adv, &p.raw_adv, &p.returns_n, &p.values_n)?
                };
                // The diagnostics on the first epoch: the rollout's policy.
                let s = self.update_minibatch(&mb, epoch == 0)?;
                cos.add(s.cos);
                pl += s.policy_loss;
                vl += s.value_loss;
                cl += s.contrastive;
                kl += s.approx_kl;
                cf += s.clip_fraction;
                gn += s.grad_norm;
                k += 1;
            }
        }
        let kf = k.max(1) as f64;
        // 5: counters and the record.
        let c = &mut self.counters;
        c.iteration += 1;
        c.episodes += r.finished.len() as u64;
        c.env_steps += (t_len * e_n) as u64;
        c.actor_steps = self.opt_actor.steps();
        c.critic_steps = self.opt_critic.steps();
        let fin = &r.finished;
        let [reward, coverage, delay, energy] = episode_means(fin);
        let secs = t0.elapsed().as_secs_f64();
        Ok(IterationMetrics {
            iteration: c.iteration,
            episodes: c.episodes,
            env_steps: c.env_steps,
            agent_steps: c.env_steps * nu as u64,
            reward,
            coverage,
            delay,
            energy,
            iteration_episodes: fin.len() as u64,
            policy_loss: pl / kf,
            value_loss: vl / kf,
            contrastive_loss: cl / kf,
            entropy: gaussian_entropy(self.log_std.as_tensor())?.to_scalar::<f32>()? as f64,
            approx_kl: kl / kf,
            clip_fraction: cf / kf,
            explained_variance: p.explained_variance,
            actor_grad_norm: gn / kf,
            steps_per_s: (t_len * e_n * nu) as f64 / secs,
            wall_s: self.started.elapsed().as_secs_f64(),
            grouping: r.grouping.clone(),
            exploration: 0.0,
            q_mean: 0.0,
            rollout_s,
            redundancy: r.redundancy.rate(),
            group_redundancy: r.redundancy.group_rate(),
            latent_cos_within: cos.mean_within(),
            latent_cos_cross: cos.mean_cross(),
            update_s: secs - rollout_s,
        })
    }

    /// Writes the checkpoint (atomically): every variable, the optimiser
    /// moments, and in the metadata the counters, ValueNorm statistics, RNG
    /// position and the config.
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        let mut tensors = var_tensors(&self.actor_vars, "");
        tensors.extend(var_tensors(&self.critic_vars, ""));
        tensors.extend(self.opt_actor.state("opt_actor"));
        tensors.extend(self.opt_critic.state("opt_critic"));
        let mut c = self.counters.clone();
        c.value_norm = self.value_norm.state();
        let r = RngState::of(&self.rng);
        (c.rng_seed, c.rng_stream, c.rng_word_pos) = (r.seed, r.stream, r.word_pos);
        let state = serde_json::to_string(&c).expect("counters serialise");
        write_checkpoint(path, &tensors, state, &self.cfg)
    }

    /// Reads a checkpoint's config (without building a run).
    pub fn checkpoint_config(path: &Path) -> Result<TrainConfig, TrainError> {
        read_config(path)
    }

    /// Restores a run on `scenario` from a checkpoint written by
    /// [`MappoTrainer::save_checkpoint`]. The checkpoint's config is used
    /// except for `episodes` (so a resumed run may be extended).
    pub fn resume(
        path: &Path,
        scenario: Scenario,
        episodes: Option<u64>,
    ) -> Result<Self, TrainError> {
        let (cfg, c, tensors) = read_for_resume::<Counters>(path, episodes)?;
        let mut t = MappoTrainer::new(cfg, scenario)?;
        load_vars(path, &t.actor_vars, &tensors, "")?;
        load_vars(path, &t.critic_vars, &tensors, "")?;
        t.opt_actor
            .load_state("opt_actor", &tensors, c.actor_steps)
            .map_err(|r| ckpt_err(path, r))?;
        t.opt_critic
            .load_state("opt_critic", &tensors, c.critic_steps)
            .map_err(|r| ckpt_err(path, r))?;
        t.value_norm.set_state(c.value_norm);
        t.rng = RngState {
            seed: c.rng_seed.clone(),
            stream: c.rng_stream,
            word_pos: c.rng_word_pos.clone(),
        }
        .restore(path)?;
        t.counters = c;
        Ok(t)
    }
}

impl crate::learner::Learner for MappoTrainer {
    fn config(&self) -> &TrainConfig {
        &self.cfg
    }
    fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    fn step(&mut self) -> Result<IterationMetrics, TrainError> {
        MappoTrainer::step(self)
    }
    fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        MappoTrainer::save_checkpoint(self, path)
    }
    fn episodes(&self) -> u64 {
        MappoTrainer::episodes(self)
    }
    fn iteration(&self) -> u64 {
        MappoTrainer::iteration(self)
    }
    fn set_grouper(&mut self, g: Box<dyn swarmpilot_sim::grouping::Grouper>) {
        MappoTrainer::set_grouper(self, g)
    }
    fn time_update(&mut self, agent_samples: usize, reps: usize) -> Result<Vec<f64>, TrainError> {
        MappoTrainer::time_update(self, agent_samples, reps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{GrouperKind, SelfAttention};

    /// A fresh trainer of `cfg` on the scenario it names.
    fn new(cfg: TrainConfig) -> Result<MappoTrainer, TrainError> {
        let sc = crate::run_files::named_scenario(&cfg);
        MappoTrainer::new(cfg, sc)
    }

    /// The run of checkpoint `p` resumed on the scenario its config names.
    fn resume(p: &Path, episodes: Option<u64>) -> Result<MappoTrainer, TrainError> {
        let sc = crate::run_files::named_scenario(&read_config(p)?);
        MappoTrainer::resume(p, sc, episodes)
    }

    /// One rollout of `t`, gathered whole as one minibatch.
    fn whole_rollout(t: &mut MappoTrainer) -> Minibatch {
        let p = t.prepare().unwrap();
        let rows: Vec<usize> = (0..p.rollout.steps * p.rollout.envs).collect();
        t.gather(
            &p.rollout,
            &rows,
            &p.adv,
            &p.raw_adv,
            &p.returns_n,
            &p.values_n,
        )
        .unwrap()
    }

    fn tiny() -> TrainConfig {
        TrainConfig {
            envs: 4,
            episodes: 12,
            epochs: 2,
            minibatches: 2,
            ..TrainConfig::default()
        }
    }

    #[test]
    fn fault_claims_reach_the_env_and_the_policy_flags() {
        for claims in [false, true] {
            let t = new(TrainConfig {
                fault_claims: claims,
                ..tiny()
            })
            .unwrap();
            assert_eq!(t.env.encoder().claims(), claims);
            assert_eq!(t.runtime_actor().unwrap().flags.fault_claims, claims);
        }
    }

    #[test]
    fn the_schedules_decay_to_zero_over_the_budget() {
        let mut t = new(TrainConfig {
            anneal_lr: true,
            anneal_entropy: true,
            ..tiny()
        })
        .unwrap();
        assert_eq!(t.budget_left(), 1.0);
        t.step().unwrap();
        // The first iteration ran at the full rate…
        assert_eq!(t.opt_actor.params.lr, t.cfg.actor_lr);
        let left = t.budget_left();
        assert!(left < 1.0 && left > 0.0, "{left}");
        t.step().unwrap();
        // …the second at the share of the budget left before it.
        assert!((t.opt_actor.params.lr - t.cfg.actor_lr * left).abs() < 1e-12);
        assert!((t.opt_critic.params.lr - t.cfg.critic_lr * left).abs() < 1e-12);
        while !t.done() {
            t.step().unwrap();
        }
        assert_eq!(t.budget_left(), 0.0);
    }

    #[test]
    fn fused_kernels_update_like_the_reference_ops() {
        // The same networks, the same minibatch, three successive updates
        // (forward, backward, Adam) with the fused kernels and with
        // candle's plain ops: the losses, diagnostics and every parameter
        // after them agree to float rounding.
        use crate::model::ops::Kernels;
        let mut fused = new(tiny()).unwrap();
        let mut reference = new(TrainConfig {
            kernels: Kernels::Reference,
            ..tiny()
        })
        .unwrap();
        assert_eq!(fused.actor.kernels, Kernels::Fused);
        assert_eq!(reference.critic.kernels, Kernels::Reference);
        let mb = whole_rollout(&mut fused);
        let close = |a: f64, b: f64, what: &str| {
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                "{what}: fused {a}, reference {b}"
            );
        };
        for update in 0..3 {
            let f = fused.update_minibatch(&mb, false).unwrap();
            let r = reference.update_minibatch(&mb, false).unwrap();
            let at = |s: &str| format!("update {update}: {s}");
            close(f.policy_loss, r.policy_loss, &at("policy loss"));
            close(f.value_loss, r.value_loss, &at("value loss"));
            close(f.contrastive, r.contrastive, &at("contrastive loss"));
            assert!(f.contrastive > 0.0, "the contrastive loss is on");
            close(f.approx_kl, r.approx_kl, &at("approx KL"));
            close(f.grad_norm, r.grad_norm, &at("actor gradient norm"));
        }
        for (vf, vr) in [
            (&fused.actor_vars, &reference.actor_vars),
            (&fused.critic_vars, &reference.critic_vars),
        ] {
            let (df, dr) = (vf.data().lock().unwrap(), vr.data().lock().unwrap());
            assert_eq!(df.len(), dr.len());
            for (name, v) in df.iter() {
                let a: Vec<f32> = v.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
                let b: Vec<f32> = dr[name]
                    .as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                let d = a
                    .iter()
                    .zip(&b)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f32::max);
                assert!(
                    d < 1e-5,
                    "{name}: parameters differ by {d} after three updates"
                );
            }
        }
    }

    #[test]
    fn metrics_lines_read_null_as_nan() {
        let m = IterationMetrics {
            iteration: 3,
            reward: f64::NAN,
            actor_grad_norm: f64::NAN,
            coverage: 0.5,
            ..Default::default()
        };
        let line = serde_json::to_string(&m).unwrap();
        assert!(line.contains("\"reward\":null"), "{line}");
        let back: IterationMetrics = serde_json::from_str(&line).unwrap();
        assert!(back.reward.is_nan() && back.actor_grad_norm.is_nan());
        assert_eq!((back.iteration, back.coverage), (3, 0.5));
    }

    #[test]
    fn an_iteration_updates_everything_and_reports_finite_diagnostics() {
        let mut t = new(tiny()).unwrap();
        let before = t.runtime_actor().unwrap();
        let m = t.step().unwrap();
        assert_eq!(m.iteration, 1);
        assert_eq!(m.env_steps, 320);
        assert_eq!(m.agent_steps, 960);
        assert_eq!(m.iteration_episodes, 4, "every env finishes its episode");
        for (v, name) in [
            (m.policy_loss, "policy"),
            (m.value_loss, "value"),
            (m.contrastive_loss, "contrastive"),
            (m.entropy, "entropy"),
            (m.approx_kl, "kl"),
            (m.explained_variance, "ev"),
        ] {
            assert!(v.is_finite(), "{name} = {v}");
        }
        assert!(m.contrastive_loss > 0.0);
        assert_ne!(t.runtime_actor().unwrap(), before, "the actor moved");
        assert_eq!(t.opt_actor.steps(), 4);
    }

    #[test]
    fn checkpoint_resume_is_bit_for_bit() {
        let dir = std::env::temp_dir().join(format!("swp-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.safetensors");
        let mut a = new(tiny()).unwrap();
        a.step().unwrap();
        a.save_checkpoint(&p).unwrap();
        let ma = a.step().unwrap();
        let mut b = resume(&p, None).unwrap();
        assert_eq!(b.iteration(), 1);
        let mb = b.step().unwrap();
        // Compared as JSON (NaN, for no finished episode, is null there).
        let strip = crate::metrics::without_timing;
        assert_eq!(strip(ma), strip(mb));
        assert_eq!(a.runtime_actor().unwrap(), b.runtime_actor().unwrap());
        // A corrupt file is an error naming the file, not a panic.
        std::fs::write(&p, b"not a checkpoint").unwrap();
        let e = resume(&p, None).unwrap_err().to_string();
        assert!(e.contains("c.safetensors"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_recurrent_actor_trains_resumes_bit_for_bit_and_checks_its_chunks() {
        use crate::config::PolicyKind;
        let cfg = TrainConfig {
            policy: PolicyKind::Gru,
            ..tiny()
        };
        let dir = std::env::temp_dir().join(format!("swp-gru-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.safetensors");
        let mut a = new(cfg.clone()).unwrap();
        let m = a.step().unwrap();
        assert!(m.policy_loss.is_finite() && m.approx_kl.is_finite() && m.actor_grad_norm > 0.0);
        let before = a.runtime_actor().unwrap();
        assert!(before.recurrent());
        a.save_checkpoint(&p).unwrap();
        let ma = a.step().unwrap();
        // The GRU learns: its weights moved in the second update.
        let after = a.runtime_actor().unwrap();
        assert_ne!(before.gru, after.gru);
        let mut b = resume(&p, None).unwrap();
        let mb = b.step().unwrap();
        let strip = crate::metrics::without_timing;
        assert_eq!(strip(ma), strip(mb));
        assert_eq!(after, b.runtime_actor().unwrap());
        // The checkpoint loads as a recurrent runtime actor.
        let (_, loaded) = crate::policy_io::load_actor(&p).unwrap();
        assert!(loaded.recurrent());
        // A chunk length that does not divide the rollout is refused.
        let e = new(TrainConfig {
            data_chunk_length: 7,
            ..cfg.clone()
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("data_chunk_length 7 must divide"), "{e}");
        // And the recurrent actor is MAPPO's and MAPPO-LLM's only.
        let q = TrainConfig {
            algo: crate::config::Algo::Qmix,
            ..cfg
        };
        assert!(q.validate().unwrap_err().contains("policy = \"gru\""));
        std::fs::remove_dir_all(&dir).ok();
    }

    /// One iteration of `cfg`, from the same seed: the actor it leaves.
    fn after_one_step(cfg: TrainConfig) -> ActorF32 {
        let mut t = new(cfg).unwrap();
        t.step().unwrap();
        t.runtime_actor().unwrap()
    }

    #[test]
    fn every_reading_changes_the_update() {
        use crate::config::{ActionHeadKind, GroupNumbering};
        let base = after_one_step(tiny());
        let readings: Vec<(&str, TrainConfig)> = vec![
            (
                "contrast_target = first-hidden",
                TrainConfig {
                    contrast_target: ContrastTarget::FirstHidden,
                    ..tiny()
                },
            ),
            (
                "contrast_target = embedding",
                TrainConfig {
                    contrast_target: ContrastTarget::Embedding,
                    ..tiny()
                },
            ),
            (
                "contrast_target = last-hidden",
                TrainConfig {
                    contrast_target: ContrastTarget::LastHidden,
                    ..tiny()
                },
            ),
            (
                "self_attention = after",
                TrainConfig {
                    self_attention: SelfAttention::After,
                    ..tiny()
                },
            ),
            (
                "group_numbering = first-appearance",
                TrainConfig {
                    group_numbering: GroupNumbering::FirstAppearance,
                    ..tiny()
                },
            ),
            (
                "groups = 1",
                TrainConfig {
                    groups: 1,
                    ..tiny()
                },
            ),
            (
                "action_head = squash",
                TrainConfig {
                    action_head: ActionHeadKind::Squash,
                    ..tiny()
                },
            ),
            (
                "grouper = oracle",
                TrainConfig {
                    grouper: GrouperKind::Oracle,
                    groups: 3,
                    ..tiny()
                },
            ),
            (
                "grouper = anti",
                TrainConfig {
                    grouper: GrouperKind::Anti,
                    ..tiny()
                },
            ),
        ];
        for (name, cfg) in readings {
            let a = after_one_step(cfg);
            assert_ne!(a.l2, base.l2, "{name}: the trunk's update is the same");
        }
        // The stamp the blob carries.
        let one = after_one_step(TrainConfig {
            groups: 1,
            group_numbering: GroupNumbering::FirstAppearance,
            ..tiny()
        });
        assert_eq!(
            (base.groups, base.numbering),
            (2, 1),
            "3×8: ⌈3/2⌉ groups, spatial labels"
        );
        assert_eq!((one.groups, one.numbering), (1, 0));
    }

    #[test]
    fn the_embedding_target_moves_only_the_embedding_and_the_projection_stays_out_of_the_blob() {
        let dev = Device::Cpu;
        let mut t = new(tiny()).unwrap();
        let mb = whole_rollout(&mut t);
        let out = t.actor.forward(&mb.obs, &mb.graph, &mb.groups_t).unwrap();
        let masks = ContrastMasks::new(&mb.groups, t.env.n_agents(), &dev).unwrap();
        let c = advantage_weighted_contrastive_loss(
            &out.embedding,
            &masks,
            &mb.contrast_weight,
            0.5,
            t.cfg.kernels,
        )
        .unwrap();
        let grads = c.backward().unwrap();
        for (name, var) in sorted_vars(&t.actor_vars) {
            let norm = grads
                .get(var.as_tensor())
                .map(|g| {
                    g.sqr()
                        .unwrap()
                        .sum_all()
                        .unwrap()
                        .to_scalar::<f32>()
                        .unwrap()
                })
                .unwrap_or(0.0);
            if name == "actor.embedding" {
                assert!(norm > 0.0, "the embedding rows get a gradient");
            } else {
                assert_eq!(norm, 0.0, "{name} moved under the embedding target");
            }
        }
        // The projection head: trained, checkpointed, never exported.
        let cfg = TrainConfig {
            contrast_target: ContrastTarget::Projection,
            ..tiny()
        };
        let mut t = new(cfg).unwrap();
        let proj = |t: &MappoTrainer| -> Vec<f32> {
            let d = t.actor_vars.data().lock().unwrap();
            d["contrast_proj.l2.weight"]
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let before = proj(&t);
        t.step().unwrap();
        assert_ne!(proj(&t), before, "the projection head is trained");
        let calib = swarmpilot_runtime::quant::synthetic_observations(1, 64);
        let with = swarmpilot_runtime::quant::quantize_to_blob(&t.runtime_actor().unwrap(), &calib)
            .unwrap();
        let plain = new(tiny()).unwrap().runtime_actor().unwrap();
        let without = swarmpilot_runtime::quant::quantize_to_blob(&plain, &calib).unwrap();
        // The blob's integers are varints, so its length depends on the
        // values; what it holds is the runtime's fixed actor, nothing more.
        let (with, without) = (
            swarmpilot_runtime::Policy::from_bytes(&with)
                .unwrap()
                .info(),
            swarmpilot_runtime::Policy::from_bytes(&without)
                .unwrap()
                .info(),
        );
        assert_eq!(
            (with.parameters, with.flags, with.groups),
            (without.parameters, without.flags, without.groups),
            "no projection weights in the blob"
        );
        assert_eq!(with.parameters, swarmpilot_runtime::policy::PARAMETERS);
    }
}
