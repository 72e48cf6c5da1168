//! MADDPG (Lowe et al., NeurIPS 2017), the paper's actor-critic baseline
//! with deterministic policies, on the same simulator, budget and metrics.
//!
//! - Actor: the runtime's actor itself ([`CandleActor`], no group
//!   embedding, no GCN message: MAPPO's actor), shared by every UAV; the
//!   deterministic action is `squash(μ(o_j))`, exactly what the runtime
//!   computes, so a MADDPG policy exports to a blob like MAPPO's.
//! - Critic: centralised, `Q(s, a₁ … a_N)` on the global state and every
//!   agent's action, an MLP with two ReLU layers. The reward is the team's,
//!   so MADDPG's per-agent critics all estimate the same return; with
//!   parameter sharing they are one network.
//! - Critic target `y = r + γ·(1 − terminal)·Q̄(s', squash(μ̄(o'₁)) …)` with
//!   target networks updated softly (`θ̄ ← τ·θ + (1 − τ)·θ̄`) after every
//!   step; loss `mean((Q − y)²)`.
//! - Actor loss, per agent `i`: `−Q(s, a₁ … squash(μ(o_i)) … a_N)` with the
//!   other agents' actions from the replay (the original algorithm), plus
//!   `action_reg · mean(μ²)` on the pre-squash output.
//! - Behaviour: uniform random actions for the first `random_episodes`
//!   episodes, then `squash(μ(o)) + 𝒩(0, σ²)` per component (σ scaled to
//!   each component's half range), clamped into the action ranges.

use crate::checkpoint::{ckpt_err, load_vars, sorted_vars, var_tensors};
use crate::config::{Algo, TrainConfig};
use crate::error::TrainError;
use crate::init::orthogonal_init;
use crate::metrics::IterationMetrics;
use crate::model::actor::{CandleActor, GraphBatch};
use crate::model::{linear, Dense};
use crate::optim::{Adam, AdamParams};
use crate::policy_io::actor_flags;
use crate::replay::{Behaviour, OffPolicyCore, OffPolicyTrainer, UpdateMeans};
use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;
use swarmpilot_runtime::actor::{squash, ActorF32, ACTION_DIM};
use swarmpilot_runtime::OBS_DIM;
use swarmpilot_sim::Scenario;

/// The centralised critic `Q(s, a)`.
#[derive(Debug)]
struct Critic {
    l1: Dense,
    l2: Dense,
    out: Dense,
}

impl Critic {
    fn new(vb: &VarBuilder<'_>, input: usize, hidden: usize) -> Result<Self> {
        Ok(Critic {
            l1: linear(vb, "l1", input, hidden)?,
            l2: linear(vb, "l2", hidden, hidden)?,
            out: linear(vb, "out", hidden, 1)?,
        })
    }

    /// `Q` `[B]` of states `[B, sd]` and joint actions `[B, N_u·2]`.
    fn forward(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[s, a], 1)?;
        let h = self.l2.forward(&self.l1.forward(&x)?.relu()?)?.relu()?;
        self.out.forward(&h)?.squeeze(1)
    }
}

/// The runtime's squash in tensors: `[tanh u₁, (tanh u₂ + 1)/2]`, `[R, 2]`.
pub fn squash_tensor(u: &Tensor) -> Result<Tensor> {
    let dev = u.device();
    let scale = Tensor::new(&[[1.0f32, 0.5]], dev)?;
    let shift = Tensor::new(&[[0.0f32, 0.5]], dev)?;
    u.tanh()?.broadcast_mul(&scale)?.broadcast_add(&shift)
}

/// Actor and critic (online or target).
struct Nets {
    actor_vars: VarMap,
    critic_vars: VarMap,
    actor: CandleActor,
    critic: Critic,
}

impl Nets {
    fn new(cfg: &TrainConfig, nu: usize, sd: usize) -> Result<Self> {
        let dev = Device::Cpu;
        let actor_vars = VarMap::new();
        // `actor_flags` gives MADDPG the squash head it differentiates
        // through (`squash_tensor`).
        let actor = CandleActor::new(&actor_vars, actor_flags(cfg), &dev)?;
        let critic_vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&critic_vars, DType::F32, &dev).pp("critic");
        let critic = Critic::new(&vb, sd + nu * ACTION_DIM, cfg.maddpg.critic_hidden)?;
        Ok(Nets {
            actor_vars,
            critic_vars,
            actor,
            critic,
        })
    }

    fn vars(&self) -> Vec<(String, candle_core::Var)> {
        let mut v = sorted_vars(&self.actor_vars);
        v.extend(sorted_vars(&self.critic_vars));
        v
    }

    /// `θ ← τ·θ_src + (1 − τ)·θ` for every variable.
    fn soft_update(&self, src: &Nets, tau: f64) -> Result<()> {
        for ((_, dst), (_, s)) in self.vars().iter().zip(src.vars()) {
            let t = s
                .as_tensor()
                .affine(tau, 0.0)?
                .add(&dst.as_tensor().affine(1.0 - tau, 0.0)?)?;
            dst.set(&t)?;
        }
        Ok(())
    }

    /// Pre-squash actions `[R, 2]` of observations `[R·OBS_DIM]`.
    fn act_raw(&self, obs: &Tensor, obs_host: Option<&[f32]>) -> Result<Tensor> {
        let rows = obs.dim(0)?;
        let dev = Device::Cpu;
        let graph = match obs_host {
            Some(o) => GraphBatch::for_flags(o, self.actor.flags, &dev)?,
            None => GraphBatch::for_flags(
                &obs.flatten_all()?.to_vec1::<f32>()?,
                self.actor.flags,
                &dev,
            )?,
        };
        let groups = Tensor::zeros(rows, DType::U32, &dev)?;
        Ok(self.actor.forward(obs, &graph, &groups)?.mean)
    }
}

struct Noisy<'a> {
    nets: &'a Nets,
    std: [f32; 2],
    /// Uniform random actions instead (the warm-up episodes).
    uniform: bool,
}

impl Behaviour for Noisy<'_> {
    fn act(
        &mut self,
        obs: &[f32],
        env_actions: &mut [f32],
        stored: &mut [f32],
        rng: &mut ChaCha8Rng,
    ) -> Result<()> {
        let rows = obs.len() / OBS_DIM;
        if self.uniform {
            for j in 0..rows {
                let a = [rng.gen_range(-1.0f32..=1.0), rng.gen_range(0.0f32..=1.0)];
                env_actions[2 * j..2 * j + 2].copy_from_slice(&a);
                stored[2 * j..2 * j + 2].copy_from_slice(&a);
            }
            return Ok(());
        }
        let o = Tensor::from_slice(obs, (rows, OBS_DIM), &Device::Cpu)?;
        let u: Vec<f32> = self.nets.act_raw(&o, Some(obs))?.flatten_all()?.to_vec1()?;
        for (j, pair) in u.chunks_exact(ACTION_DIM).enumerate() {
            let a = squash(&[pair[0], pair[1]]);
            let n0: f32 = rng.sample(StandardNormal);
            let n1: f32 = rng.sample(StandardNormal);
            let a0 = (a[0] + self.std[0] * n0).clamp(-1.0, 1.0);
            let a1 = (a[1] + self.std[1] * n1).clamp(0.0, 1.0);
            env_actions[2 * j..2 * j + 2].copy_from_slice(&[a0, a1]);
            stored[2 * j..2 * j + 2].copy_from_slice(&[a0, a1]);
        }
        Ok(())
    }
}

/// A MADDPG training run.
pub struct MaddpgTrainer {
    /// The config, env, buffer, generator, counters and clock.
    core: OffPolicyCore,
    online: Nets,
    target: Nets,
    opt_actor: Adam,
    opt_critic: Adam,
    /// `[1, N_u, N_u, 1]`: 1 where the row's agent is the slot's agent.
    eye: Tensor,
}

impl std::fmt::Debug for MaddpgTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MaddpgTrainer")
            .field("iteration", &self.core.state.iteration)
            .finish_non_exhaustive()
    }
}

fn adam(vars: Vec<(String, candle_core::Var)>, lr: f64, eps: f64) -> Result<Adam> {
    Adam::new(
        vars,
        AdamParams {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
        },
    )
}

impl MaddpgTrainer {
    /// The actor as the runtime's reference actor.
    pub fn runtime_actor(&self) -> std::result::Result<ActorF32, TrainError> {
        let mut a = self.online.actor.to_runtime()?;
        // No groups: one trained label, whatever the swarm.
        crate::policy_io::stamp_groups(&mut a, &self.core.cfg, 1);
        Ok(a)
    }

    fn noise_std(&self) -> [f32; 2] {
        let s = self.core.cfg.maddpg.noise_std;
        [s, 0.5 * s]
    }

    /// One critic and one actor step on a minibatch.
    fn update(&mut self) -> std::result::Result<UpdateMeans, TrainError> {
        let cfg = self.core.cfg.clone();
        let m = &cfg.maddpg;
        let b = cfg.off_policy.batch_size;
        let nu = self.core.env.n_agents();
        let sd = self.core.env.state_dim();
        let dev = Device::Cpu;
        let mb = self.core.buf.sample(b, &mut self.core.rng)?;
        let a_buf = Tensor::from_slice(&mb.actions, (b, nu * ACTION_DIM), &dev)?;
        // Critic: (Q − y)².
        let a_next = squash_tensor(&self.target.act_raw(&mb.next_obs, None)?)?
            .reshape((b, nu * ACTION_DIM))?;
        let q_next = self.target.critic.forward(&mb.next_state, &a_next)?;
        let y = mb
            .reward
            .affine(cfg.off_policy.reward_scale, 0.0)?
            .add(
                &q_next
                    .mul(&mb.not_terminal)?
                    .affine(cfg.gamma as f64, 0.0)?,
            )?
            .detach();
        let q = self.online.critic.forward(&mb.state, &a_buf)?;
        let closs = q.sub(&y)?.sqr()?.mean_all()?;
        let grads = closs.backward()?;
        self.opt_critic.step(&grads, m.max_grad_norm)?;
        // Actor: every agent's own action from μ, the others' from replay.
        let u = self.online.act_raw(&mb.obs, None)?; // [B·N_u, 2]
        let mu = squash_tensor(&u)?.reshape((b, 1, nu, ACTION_DIM))?;
        let a_rep = a_buf.reshape((b, 1, nu, ACTION_DIM))?;
        let shape = (b, nu, nu, ACTION_DIM);
        let a_exp = a_rep.broadcast_as(shape)?;
        let joint = a_exp
            .add(
                &mu.broadcast_as(shape)?
                    .sub(&a_exp)?
                    .broadcast_mul(&self.eye)?,
            )?
            .reshape((b * nu, nu * ACTION_DIM))?;
        let s_rep = mb
            .state
            .reshape((b, 1, sd))?
            .broadcast_as((b, nu, sd))?
            .reshape((b * nu, sd))?;
        let q_pi = self.online.critic.forward(&s_rep, &joint)?;
        let aloss = q_pi
            .mean_all()?
            .neg()?
            .add(&u.sqr()?.mean_all()?.affine(m.action_reg, 0.0)?)?;
        let grads = aloss.backward()?;
        let gn = self.opt_actor.step(&grads, m.max_grad_norm)?;
        self.target.soft_update(&self.online, m.tau)?;
        self.core.state.updates += 1;
        let qv: Vec<f32> = q.to_vec1()?;
        let yv: Vec<f32> = y.to_vec1()?;
        Ok(UpdateMeans {
            policy_loss: aloss.to_scalar::<f32>()? as f64,
            td_loss: closs.to_scalar::<f32>()? as f64,
            q_mean: qv.iter().map(|&x| x as f64).sum::<f64>() / qv.len().max(1) as f64,
            explained_variance: crate::ppo::explained_variance(&qv, &yv),
            grad_norm: gn,
        })
    }
}

impl OffPolicyTrainer for MaddpgTrainer {
    fn new(cfg: TrainConfig, sc: Scenario) -> std::result::Result<Self, TrainError> {
        let mut core = OffPolicyCore::new(cfg, sc, Algo::Maddpg, ACTION_DIM)?;
        let (nu, sd) = (core.env.n_agents(), core.env.state_dim());
        let online = Nets::new(&core.cfg, nu, sd)?;
        let target = Nets::new(&core.cfg, nu, sd)?;
        orthogonal_init(&online.actor_vars, &mut core.rng)?;
        orthogonal_init(&online.critic_vars, &mut core.rng)?;
        target.soft_update(&online, 1.0)?;
        let opt_actor = adam(
            sorted_vars(&online.actor_vars),
            core.cfg.maddpg.actor_lr,
            core.cfg.adam_eps,
        )?;
        let opt_critic = adam(
            sorted_vars(&online.critic_vars),
            core.cfg.maddpg.critic_lr,
            core.cfg.adam_eps,
        )?;
        let mut eye = vec![0.0f32; nu * nu];
        for i in 0..nu {
            eye[i * nu + i] = 1.0;
        }
        let eye = Tensor::from_vec(eye, (1, nu, nu, 1), &Device::Cpu)?;
        Ok(MaddpgTrainer {
            core,
            online,
            target,
            opt_actor,
            opt_critic,
            eye,
        })
    }
    fn core(&self) -> &OffPolicyCore {
        &self.core
    }
    fn core_mut(&mut self) -> &mut OffPolicyCore {
        &mut self.core
    }
    fn train_step(&mut self) -> std::result::Result<IterationMetrics, TrainError> {
        let t0 = Instant::now();
        let std = self.noise_std();
        let m = &self.core.cfg.maddpg;
        let (updates, random_episodes, noise) =
            (m.updates_per_iteration, m.random_episodes, m.noise_std);
        let mut behaviour = Noisy {
            nets: &self.online,
            std,
            uniform: self.core.state.episodes < random_episodes,
        };
        let (c, n) = self.core.collect(updates, &mut behaviour)?;
        let u = UpdateMeans::of_updates(n, || self.update())?;
        Ok(self.core.record(&c, u, noise as f64, t0))
    }
    /// Online (`actor.*`, `critic.*`, the names the exporter reads) and
    /// target (`target.*`) networks, Adam moments.
    fn network_tensors(&self) -> Vec<(String, Tensor)> {
        let mut t = var_tensors(&self.online.actor_vars, "");
        t.extend(var_tensors(&self.online.critic_vars, ""));
        t.extend(var_tensors(&self.target.actor_vars, "target."));
        t.extend(var_tensors(&self.target.critic_vars, "target."));
        t.extend(self.opt_actor.state("opt_actor"));
        t.extend(self.opt_critic.state("opt_critic"));
        t
    }
    fn load_networks(
        &mut self,
        path: &Path,
        tensors: &HashMap<String, Tensor>,
        updates: u64,
    ) -> std::result::Result<(), TrainError> {
        load_vars(path, &self.online.actor_vars, tensors, "")?;
        load_vars(path, &self.online.critic_vars, tensors, "")?;
        load_vars(path, &self.target.actor_vars, tensors, "target.")?;
        load_vars(path, &self.target.critic_vars, tensors, "target.")?;
        self.opt_actor
            .load_state("opt_actor", tensors, updates)
            .map_err(|r| ckpt_err(path, r))?;
        self.opt_critic
            .load_state("opt_critic", tensors, updates)
            .map_err(|r| ckpt_err(path, r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::Learner;

    fn tiny() -> TrainConfig {
        let mut c = TrainConfig {
            algo: Algo::Maddpg,
            envs: 4,
            episodes: 8,
            ..TrainConfig::default()
        };
        c.off_policy.batch_size = 64;
        c.maddpg.updates_per_iteration = 3;
        c.off_policy.learning_starts = 4;
        c.off_policy.buffer_episodes = 6;
        c
    }

    #[test]
    fn squash_tensor_is_the_runtimes_squash() {
        let u = [[0.3f32, -1.2], [2.0, 0.7], [-4.0, 3.0]];
        let t = Tensor::new(&u, &Device::Cpu).unwrap();
        let got: Vec<Vec<f32>> = squash_tensor(&t).unwrap().to_vec2().unwrap();
        for (row, g) in u.iter().zip(&got) {
            let want = squash(row);
            assert!((want[0] - g[0]).abs() < 1e-6 && (want[1] - g[1]).abs() < 1e-6);
        }
    }

    #[test]
    fn trains_resumes_bit_for_bit_and_the_actor_is_the_runtimes() {
        let dir = std::env::temp_dir().join(format!("swp-maddpg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("checkpoint.safetensors");
        let mut a = MaddpgTrainer::new(tiny(), crate::run_files::named_scenario(&tiny())).unwrap();
        let before = a.runtime_actor().unwrap();
        let m1 = a.step().unwrap();
        assert_eq!((m1.iteration, m1.episodes), (1, 4));
        assert!(m1.value_loss.is_finite() && m1.policy_loss.is_finite());
        assert_ne!(a.runtime_actor().unwrap(), before, "the actor moved");
        a.save_checkpoint(&p).unwrap();
        let m2 = a.step().unwrap();
        let mut b = MaddpgTrainer::resume_from(&p, crate::run_files::named_scenario(&tiny()), None)
            .unwrap();
        let m2b = b.step().unwrap();
        // Compared as JSON (NaN, for no finished episode, is null there).
        let strip = crate::metrics::without_timing;
        assert_eq!(strip(m2), strip(m2b));
        // The exporter's loader reads the online actor out of the
        // checkpoint: the same weights the trainer had.
        a.save_checkpoint(&p).unwrap();
        let (cfg, actor) = crate::policy_io::load_actor(&p).unwrap();
        assert_eq!(cfg.algo, Algo::Maddpg);
        assert_eq!(actor, a.runtime_actor().unwrap());
        assert!(!actor.flags.gcn_message && !actor.flags.group_embedding);
        std::fs::remove_dir_all(&dir).ok();
    }
}
