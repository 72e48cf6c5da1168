//! QMIX (Rashid et al., ICML 2018), the paper's value-decomposition
//! baseline, on the same simulator, budget and metrics as MAPPO-LLM.
//!
//! - Agent network: one Q-network shared by every UAV, `Q(o_j, ·)` over a
//!   discrete action set ([`QmixConfig::action_table`]: hover plus
//!   `headings × speeds`), an MLP with two ReLU layers on the runtime's
//!   observation. Feed-forward rather than pymarl's GRU: the observation
//!   already carries the UAV's own state and its nearest faults and
//!   neighbours, and the other learners here are feed-forward too.
//! - Mixer: `Q_tot = w₂ᵀ·elu(W₁ᵀ·q + b₁) + V(s)` with `W₁ = |hyper_w1(s)|`,
//!   `w₂ = |hyper_w2(s)|` (two-layer hypernetworks: monotonic in every
//!   `q_j`), `b₁` a linear map of `s`, `V(s)` a two-layer MLP.
//! - TD target `y = r + γ·(1 − terminal)·Q̄_tot(s', argmax…)` with target
//!   networks (hard copy every `target_update_interval` steps) and double
//!   Q; loss `mean((Q_tot − y)²)`, Adam, global gradient-norm clip.
//! - ε-greedy behaviour, ε annealed linearly over env steps.
//!
//! Deployment: the greedy policy is `argmax_a Q(o_j, a)`; the runtime's
//! actor has a continuous two-value head, so a QMIX policy is evaluated on
//! the host ([`QmixPolicy`]) and not exported to a blob (that would need a
//! discrete head in the blob format: `|A|` outputs and an argmax).

use crate::checkpoint::{ckpt_err, load_vars, read_checkpoint, sorted_vars, var_tensors, Loaded};
use crate::config::{Algo, QmixConfig, TrainConfig};
use crate::error::TrainError;
use crate::init::orthogonal_init;
use crate::metrics::IterationMetrics;
use crate::model::{linear, Dense};
use crate::optim::{Adam, AdamParams};
use crate::replay::{Behaviour, OffPolicyCore, OffPolicyTrainer, UpdateMeans};
use candle_core::{DType, Device, Module, Result, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;
use swarmpilot_runtime::OBS_DIM;
use swarmpilot_sim::baselines::Policy;
use swarmpilot_sim::{EnvView, Scenario};

/// The shared agent Q-network.
#[derive(Debug)]
pub struct AgentQ {
    l1: Dense,
    l2: Dense,
    out: Dense,
}

impl AgentQ {
    fn new(vb: &VarBuilder<'_>, hidden: usize, n_actions: usize) -> Result<Self> {
        Ok(AgentQ {
            l1: linear(vb, "agent.l1", OBS_DIM, hidden)?,
            l2: linear(vb, "agent.l2", hidden, hidden)?,
            out: linear(vb, "agent.out", hidden, n_actions)?,
        })
    }

    /// Q-values `[R, |A|]` of observations `[R, OBS_DIM]`.
    pub fn forward(&self, obs: &Tensor) -> Result<Tensor> {
        let h = self.l2.forward(&self.l1.forward(obs)?.relu()?)?.relu()?;
        self.out.forward(&h)
    }

    /// The greedy action of each row.
    pub fn greedy(&self, obs: &Tensor) -> Result<Vec<u32>> {
        self.forward(obs)?.argmax(D::Minus1)?.to_vec1()
    }
}

/// The monotonic mixing network with its hypernetworks.
#[derive(Debug)]
struct Mixer {
    nu: usize,
    embed: usize,
    w1_a: Dense,
    w1_b: Dense,
    b1: Dense,
    w2_a: Dense,
    w2_b: Dense,
    v1: Dense,
    v2: Dense,
}

impl Mixer {
    fn new(vb: &VarBuilder<'_>, cfg: &QmixConfig, nu: usize, sd: usize) -> Result<Self> {
        let (e, h) = (cfg.mixing_embed, cfg.hypernet_hidden);
        Ok(Mixer {
            nu,
            embed: e,
            w1_a: linear(vb, "mixer.hyper_w1.l1", sd, h)?,
            w1_b: linear(vb, "mixer.hyper_w1.l2", h, nu * e)?,
            b1: linear(vb, "mixer.hyper_b1", sd, e)?,
            w2_a: linear(vb, "mixer.hyper_w2.l1", sd, h)?,
            w2_b: linear(vb, "mixer.hyper_w2.l2", h, e)?,
            v1: linear(vb, "mixer.v.l1", sd, e)?,
            v2: linear(vb, "mixer.v.out", e, 1)?,
        })
    }

    /// `Q_tot` `[B]` of per-agent values `[B, N_u]` in states `[B, sd]`.
    fn forward(&self, q: &Tensor, s: &Tensor) -> Result<Tensor> {
        let b = q.dim(0)?;
        let (nu, e) = (self.nu, self.embed);
        let w1 = self
            .w1_b
            .forward(&self.w1_a.forward(s)?.relu()?)?
            .abs()?
            .reshape((b, nu, e))?;
        let b1 = self.b1.forward(s)?.reshape((b, 1, e))?;
        let hidden = q
            .reshape((b, 1, nu))?
            .matmul(&w1)?
            .broadcast_add(&b1)?
            .elu(1.0)?;
        let w2 = self
            .w2_b
            .forward(&self.w2_a.forward(s)?.relu()?)?
            .abs()?
            .reshape((b, e, 1))?;
        let v = self
            .v2
            .forward(&self.v1.forward(s)?.relu()?)?
            .reshape((b, 1, 1))?;
        hidden.matmul(&w2)?.broadcast_add(&v)?.reshape(b)
    }
}

/// The online or target networks (variables `qmix.*`).
struct Nets {
    vars: VarMap,
    agent: AgentQ,
    mixer: Mixer,
}

impl Nets {
    fn new(cfg: &QmixConfig, n_actions: usize, nu: usize, sd: usize) -> Result<Self> {
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu).pp("qmix");
        let agent = AgentQ::new(&vb, cfg.agent_hidden, n_actions)?;
        let mixer = Mixer::new(&vb, cfg, nu, sd)?;
        Ok(Nets { vars, agent, mixer })
    }

    fn copy_from(&self, other: &Nets) -> Result<()> {
        for ((_, dst), (_, src)) in sorted_vars(&self.vars).iter().zip(sorted_vars(&other.vars)) {
            dst.set(src.as_tensor())?;
        }
        Ok(())
    }
}

/// One-hot rows `[R, n]` of action indices.
fn one_hot(idx: &[u32], n: usize) -> Result<Tensor> {
    let mut v = vec![0.0f32; idx.len() * n];
    for (r, &a) in idx.iter().enumerate() {
        v[r * n + a as usize] = 1.0;
    }
    Tensor::from_vec(v, (idx.len(), n), &Device::Cpu)
}

/// ε at `env_steps` of a linear anneal.
pub fn epsilon_at(cfg: &QmixConfig, env_steps: u64) -> f64 {
    let f = env_steps as f64 / cfg.epsilon_anneal_steps.max(1) as f64;
    if f >= 1.0 {
        return cfg.epsilon_finish;
    }
    cfg.epsilon_start + (cfg.epsilon_finish - cfg.epsilon_start) * f
}

/// A QMIX training run.
pub struct QmixTrainer {
    /// The config, env, buffer, generator, counters and clock.
    core: OffPolicyCore,
    table: Vec<[f32; 2]>,
    online: Nets,
    target: Nets,
    opt: Adam,
}

impl std::fmt::Debug for QmixTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QmixTrainer")
            .field("iteration", &self.core.state.iteration)
            .finish_non_exhaustive()
    }
}

struct EpsGreedy<'a> {
    agent: &'a AgentQ,
    table: &'a [[f32; 2]],
    epsilon: f64,
}

impl Behaviour for EpsGreedy<'_> {
    fn act(
        &mut self,
        obs: &[f32],
        env_actions: &mut [f32],
        stored: &mut [f32],
        rng: &mut ChaCha8Rng,
    ) -> Result<()> {
        let rows = obs.len() / OBS_DIM;
        let o = Tensor::from_slice(obs, (rows, OBS_DIM), &Device::Cpu)?;
        let greedy = self.agent.greedy(&o)?;
        for (j, &g) in greedy.iter().enumerate() {
            let a = if rng.gen::<f64>() < self.epsilon {
                rng.gen_range(0..self.table.len())
            } else {
                g as usize
            };
            stored[j] = a as f32;
            env_actions[2 * j..2 * j + 2].copy_from_slice(&self.table[a]);
        }
        Ok(())
    }
}

impl QmixTrainer {
    /// One TD step on a minibatch; returns (loss, mean Q_tot, EV, grad norm).
    fn update(&mut self) -> std::result::Result<UpdateMeans, TrainError> {
        let cfg = &self.core.cfg;
        let b = cfg.off_policy.batch_size;
        let nu = self.core.env.n_agents();
        let n_a = self.table.len();
        let mb = self.core.buf.sample(b, &mut self.core.rng)?;
        let taken: Vec<u32> = mb.actions.iter().map(|&a| a as u32).collect();
        let q = self
            .online
            .agent
            .forward(&mb.obs)?
            .mul(&one_hot(&taken, n_a)?)?
            .sum(1)?
            .reshape((b, nu))?;
        let q_tot = self.online.mixer.forward(&q, &mb.state)?;
        // Target: the next action from the online (double Q) or the target
        // network, valued by the target network.
        let q_next_t = self.target.agent.forward(&mb.next_obs)?;
        let next_a: Vec<u32> = if cfg.qmix.double_q {
            self.online.agent.greedy(&mb.next_obs)?
        } else {
            q_next_t.argmax(D::Minus1)?.to_vec1()?
        };
        let q_next = q_next_t
            .mul(&one_hot(&next_a, n_a)?)?
            .sum(1)?
            .reshape((b, nu))?;
        let q_tot_next = self.target.mixer.forward(&q_next, &mb.next_state)?;
        let y = mb
            .reward
            .affine(cfg.off_policy.reward_scale, 0.0)?
            .add(
                &q_tot_next
                    .mul(&mb.not_terminal)?
                    .affine(cfg.gamma as f64, 0.0)?,
            )?
            .detach();
        let loss = q_tot.sub(&y)?.sqr()?.mean_all()?;
        let grads = loss.backward()?;
        let gn = self.opt.step(&grads, cfg.max_grad_norm)?;
        self.core.state.updates += 1;
        if self.core.state.updates % cfg.qmix.target_update_interval == 0 {
            self.target.copy_from(&self.online)?;
        }
        let qv: Vec<f32> = q_tot.to_vec1()?;
        let yv: Vec<f32> = y.to_vec1()?;
        let ev = crate::ppo::explained_variance(&qv, &yv);
        let qm = qv.iter().map(|&x| x as f64).sum::<f64>() / qv.len().max(1) as f64;
        Ok(UpdateMeans {
            policy_loss: 0.0,
            td_loss: loss.to_scalar::<f32>()? as f64,
            q_mean: qm,
            explained_variance: ev,
            grad_norm: gn,
        })
    }
}

impl OffPolicyTrainer for QmixTrainer {
    fn new(cfg: TrainConfig, sc: Scenario) -> std::result::Result<Self, TrainError> {
        let mut core = OffPolicyCore::new(cfg, sc, Algo::Qmix, 1)?;
        let (nu, sd) = (core.env.n_agents(), core.env.state_dim());
        let table = core.cfg.qmix.action_table();
        let online = Nets::new(&core.cfg.qmix, table.len(), nu, sd)?;
        let target = Nets::new(&core.cfg.qmix, table.len(), nu, sd)?;
        orthogonal_init(&online.vars, &mut core.rng)?;
        target.copy_from(&online)?;
        let opt = Adam::new(
            sorted_vars(&online.vars),
            AdamParams {
                lr: core.cfg.qmix.lr,
                beta1: 0.9,
                beta2: 0.999,
                eps: core.cfg.adam_eps,
            },
        )?;
        Ok(QmixTrainer {
            core,
            table,
            online,
            target,
            opt,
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
        let eps = epsilon_at(&self.core.cfg.qmix, self.core.state.env_steps);
        let updates = self.core.cfg.qmix.updates_per_iteration;
        let mut behaviour = EpsGreedy {
            agent: &self.online.agent,
            table: &self.table,
            epsilon: eps,
        };
        let (c, n) = self.core.collect(updates, &mut behaviour)?;
        let u = UpdateMeans::of_updates(n, || self.update())?;
        Ok(self.core.record(&c, u, eps, t0))
    }
    /// Online and target networks, Adam moments.
    fn network_tensors(&self) -> Vec<(String, Tensor)> {
        let mut t = var_tensors(&self.online.vars, "");
        t.extend(var_tensors(&self.target.vars, "target."));
        t.extend(self.opt.state("opt"));
        t
    }
    fn load_networks(
        &mut self,
        path: &Path,
        tensors: &HashMap<String, Tensor>,
        updates: u64,
    ) -> std::result::Result<(), TrainError> {
        load_vars(path, &self.online.vars, tensors, "")?;
        load_vars(path, &self.target.vars, tensors, "target.")?;
        self.opt
            .load_state("opt", tensors, updates)
            .map_err(|r| ckpt_err(path, r))
    }
}

/// The greedy policy of a QMIX checkpoint, for evaluation on the host.
pub struct QmixPolicy {
    name: String,
    agent: AgentQ,
    table: Vec<[f32; 2]>,
    _vars: VarMap,
    fault_claims: bool,
}

impl std::fmt::Debug for QmixPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("QmixPolicy")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl QmixPolicy {
    /// Loads the online agent network of a QMIX checkpoint.
    pub fn load(path: &Path, name: String) -> std::result::Result<Self, TrainError> {
        let Loaded { cfg, tensors, .. } = read_checkpoint(path)?;
        if cfg.algo != Algo::Qmix {
            return Err(ckpt_err(
                path,
                format!("not a QMIX run (algo {})", cfg.algo.name()),
            ));
        }
        let table = cfg.qmix.action_table();
        let vars = VarMap::new();
        let vb = VarBuilder::from_varmap(&vars, DType::F32, &Device::Cpu).pp("qmix");
        let agent = AgentQ::new(&vb, cfg.qmix.agent_hidden, table.len())?;
        load_vars(path, &vars, &tensors, "")?;
        Ok(QmixPolicy {
            name,
            agent,
            table,
            _vars: vars,
            fault_claims: cfg.fault_claims,
        })
    }
}

impl Policy for QmixPolicy {
    fn name(&self) -> &str {
        &self.name
    }

    fn fault_claims(&self) -> bool {
        self.fault_claims
    }

    fn act(&mut self, _e: usize, _view: &EnvView<'_>, obs: &[f32], out: &mut [f32]) {
        let rows = obs.len() / OBS_DIM;
        // The network was checked when loaded: a forward on a well-formed
        // batch cannot fail; if it did, the UAVs hover.
        let greedy = Tensor::from_slice(obs, (rows, OBS_DIM), &Device::Cpu)
            .and_then(|o| self.agent.greedy(&o))
            .unwrap_or_else(|_| vec![0; rows]);
        for (j, &a) in greedy.iter().enumerate() {
            out[2 * j..2 * j + 2].copy_from_slice(&self.table[a as usize]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::Learner;
    use rand::SeedableRng;
    use swarmpilot_sim::Scenario;

    fn tiny() -> TrainConfig {
        let mut c = TrainConfig {
            algo: Algo::Qmix,
            envs: 4,
            episodes: 8,
            ..TrainConfig::default()
        };
        c.off_policy.batch_size = 64;
        c.qmix.updates_per_iteration = 3;
        c.off_policy.learning_starts = 4;
        c.off_policy.buffer_episodes = 6;
        c.qmix.target_update_interval = 2;
        c
    }

    #[test]
    fn action_table_and_epsilon() {
        let q = QmixConfig::default();
        let t = q.action_table();
        assert_eq!(t.len(), 17);
        assert_eq!(t[0], [0.0, 0.0], "hover first");
        assert_eq!(t[1], [-1.0, 0.5], "east at half speed");
        assert_eq!(t[16], [0.75, 1.0]);
        assert_eq!(epsilon_at(&q, 0), 1.0);
        assert!((epsilon_at(&q, 25_000) - 0.525).abs() < 1e-12);
        assert_eq!(epsilon_at(&q, 10_000_000), 0.05);
    }

    #[test]
    fn the_mixer_is_monotonic_in_every_agent_value() {
        let cfg = QmixConfig::default();
        let nets = Nets::new(&cfg, 17, 3, 7).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        orthogonal_init(&nets.vars, &mut rng).unwrap();
        let dev = Device::Cpu;
        let s: Vec<f32> = (0..7).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let s = Tensor::from_vec(s, (1, 7), &dev).unwrap();
        let base = [0.3f32, -0.2, 0.5];
        let q0 = nets
            .mixer
            .forward(&Tensor::from_slice(&base, (1, 3), &dev).unwrap(), &s)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()[0];
        for j in 0..3 {
            let mut up = base;
            up[j] += 0.5;
            let q1 = nets
                .mixer
                .forward(&Tensor::from_slice(&up, (1, 3), &dev).unwrap(), &s)
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()[0];
            assert!(q1 >= q0, "agent {j}: {q1} < {q0}");
        }
    }

    #[test]
    fn trains_checkpoints_and_resumes_bit_for_bit() {
        let dir = std::env::temp_dir().join(format!("swp-qmix-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.safetensors");
        let mut a = QmixTrainer::new(tiny(), crate::run_files::named_scenario(&tiny())).unwrap();
        let m1 = a.step().unwrap();
        assert_eq!((m1.iteration, m1.episodes), (1, 4));
        assert_eq!(m1.env_steps as usize, a.core.buf.transitions());
        assert_eq!(m1.exploration, 1.0);
        assert!(m1.value_loss > 0.0 && m1.value_loss.is_finite());
        assert_eq!(a.core.state.updates, 3);
        a.save_checkpoint(&p).unwrap();
        let m2 = a.step().unwrap();
        let mut b =
            QmixTrainer::resume_from(&p, crate::run_files::named_scenario(&tiny()), None).unwrap();
        let m2b = b.step().unwrap();
        // Compared as JSON (NaN, for no finished episode, is null there).
        let strip = crate::metrics::without_timing;
        assert_eq!(strip(m2), strip(m2b));
        assert!(b.step().is_ok(), "the ring wraps (6 slots, 12 episodes)");
        // The greedy policy loads from the checkpoint and acts in range.
        let mut pol = QmixPolicy::load(&p, "q".into()).unwrap();
        let sc = Scenario::load("3x8").unwrap();
        let ev = swarmpilot_sim::baselines::evaluate(&sc, &mut pol, 2, 0, None).unwrap();
        assert_eq!(ev.episodes.len(), 2);
        std::fs::remove_dir_all(&dir).ok();
    }
}
