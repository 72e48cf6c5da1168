//! The replay buffer of the off-policy baselines (QMIX, MADDPG) and the
//! episode collection that fills it.
//!
//! The buffer holds whole episodes, as pymarl's does: per episode the
//! observations and global states of steps `0..=T` (so the next
//! observation of step `t` is row `t + 1`, stored once), the actions,
//! team rewards and terminal flags of steps `0..T`, and the episode's
//! length. A time-limit cut is not terminal: its last transition
//! bootstraps from the true final observation (the envs run without
//! auto-reset while collecting).

use crate::checkpoint::{ckpt_err, tensor};
use crate::error::TrainError;
use candle_core::{Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;
use swarmpilot_runtime::OBS_DIM;
use swarmpilot_sim::{EpisodeMetrics, VecEnv};

/// A fixed-capacity ring of episodes.
#[derive(Clone, Debug)]
pub struct EpisodeReplay {
    cap: usize,
    t_max: usize,
    nu: usize,
    sd: usize,
    aw: usize,
    obs: Vec<f32>,
    state: Vec<f32>,
    actions: Vec<f32>,
    reward: Vec<f32>,
    terminal: Vec<f32>,
    len: Vec<u32>,
    pos: ReplayPos,
}

/// Where the ring stands (saved with the checkpoint).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ReplayPos {
    /// The slot the next episode goes to.
    pub next: usize,
    /// Slots holding an episode.
    pub filled: usize,
}

/// A minibatch of transitions, as rows ready for the networks.
#[derive(Debug)]
pub struct TransitionBatch {
    /// Transitions `B`.
    pub size: usize,
    /// Observations `[B·N_u, OBS_DIM]`.
    pub obs: Tensor,
    /// Next observations `[B·N_u, OBS_DIM]`.
    pub next_obs: Tensor,
    /// Global states `[B, state_dim]`.
    pub state: Tensor,
    /// Next global states `[B, state_dim]`.
    pub next_state: Tensor,
    /// Stored actions `[B·N_u · width]`, as stored (host side).
    pub actions: Vec<f32>,
    /// Team rewards `[B]`.
    pub reward: Tensor,
    /// `1 − terminal` `[B]`: 0 where the episode ended at this step.
    pub not_terminal: Tensor,
}

impl EpisodeReplay {
    /// A buffer of `capacity` episodes of at most `t_max` steps, `nu`
    /// agents, global states of `sd` values and `action_width` stored
    /// values per agent action.
    pub fn new(capacity: usize, t_max: usize, nu: usize, sd: usize, action_width: usize) -> Self {
        EpisodeReplay {
            cap: capacity,
            t_max,
            nu,
            sd,
            aw: action_width,
            obs: vec![0.0; capacity * (t_max + 1) * nu * OBS_DIM],
            state: vec![0.0; capacity * (t_max + 1) * sd],
            actions: vec![0.0; capacity * t_max * nu * action_width],
            reward: vec![0.0; capacity * t_max],
            terminal: vec![0.0; capacity * t_max],
            len: vec![0; capacity],
            pos: ReplayPos::default(),
        }
    }

    /// Episodes held.
    pub fn episodes(&self) -> usize {
        self.pos.filled
    }

    /// Transitions held.
    pub fn transitions(&self) -> usize {
        self.len.iter().map(|&l| l as usize).sum()
    }

    /// Claims the next slot (overwriting the oldest episode when full) and
    /// returns it, emptied.
    fn claim(&mut self) -> usize {
        let s = self.pos.next;
        self.pos.next = (s + 1) % self.cap;
        self.pos.filled = (self.pos.filled + 1).min(self.cap);
        self.len[s] = 0;
        s
    }

    fn obs_row(&mut self, slot: usize, t: usize) -> &mut [f32] {
        let w = self.nu * OBS_DIM;
        let i = (slot * (self.t_max + 1) + t) * w;
        &mut self.obs[i..i + w]
    }

    fn state_row(&mut self, slot: usize, t: usize) -> &mut [f32] {
        let i = (slot * (self.t_max + 1) + t) * self.sd;
        &mut self.state[i..i + self.sd]
    }

    /// Draws `b` transitions uniformly (episode slots weighted by length)
    /// and builds their tensors.
    pub fn sample(&self, b: usize, rng: &mut impl Rng) -> candle_core::Result<TransitionBatch> {
        let total = self.transitions();
        assert!(total > 0, "sampling an empty replay buffer");
        let (nu, sd, aw) = (self.nu, self.sd, self.aw);
        let w = nu * OBS_DIM;
        let mut obs = Vec::with_capacity(b * w);
        let mut next_obs = Vec::with_capacity(b * w);
        let mut state = Vec::with_capacity(b * sd);
        let mut next_state = Vec::with_capacity(b * sd);
        let mut actions = Vec::with_capacity(b * nu * aw);
        let mut reward = Vec::with_capacity(b);
        let mut not_terminal = Vec::with_capacity(b);
        // Cumulative lengths: a uniform index over transitions picks its
        // episode by binary search.
        let mut cum = Vec::with_capacity(self.pos.filled);
        let mut acc = 0usize;
        for s in 0..self.pos.filled {
            acc += self.len[s] as usize;
            cum.push(acc);
        }
        for _ in 0..b {
            let k = rng.gen_range(0..total);
            let s = cum.partition_point(|&c| c <= k);
            let t = k - if s == 0 { 0 } else { cum[s - 1] };
            let o = (s * (self.t_max + 1) + t) * w;
            obs.extend_from_slice(&self.obs[o..o + w]);
            next_obs.extend_from_slice(&self.obs[o + w..o + 2 * w]);
            let so = (s * (self.t_max + 1) + t) * sd;
            state.extend_from_slice(&self.state[so..so + sd]);
            next_state.extend_from_slice(&self.state[so + sd..so + 2 * sd]);
            let ao = (s * self.t_max + t) * nu * aw;
            actions.extend_from_slice(&self.actions[ao..ao + nu * aw]);
            reward.push(self.reward[s * self.t_max + t]);
            not_terminal.push(1.0 - self.terminal[s * self.t_max + t]);
        }
        let dev = Device::Cpu;
        Ok(TransitionBatch {
            size: b,
            obs: Tensor::from_vec(obs, (b * nu, OBS_DIM), &dev)?,
            next_obs: Tensor::from_vec(next_obs, (b * nu, OBS_DIM), &dev)?,
            state: Tensor::from_vec(state, (b, sd), &dev)?,
            next_state: Tensor::from_vec(next_state, (b, sd), &dev)?,
            actions,
            reward: Tensor::from_vec(reward, b, &dev)?,
            not_terminal: Tensor::from_vec(not_terminal, b, &dev)?,
        })
    }

    /// The buffer's arrays as named tensors (for the checkpoint).
    pub fn tensors(&self) -> candle_core::Result<Vec<(String, Tensor)>> {
        let dev = Device::Cpu;
        let v = |name: &str, data: &[f32]| -> candle_core::Result<(String, Tensor)> {
            Ok((
                format!("replay.{name}"),
                Tensor::from_slice(data, data.len(), &dev)?,
            ))
        };
        let len: Vec<f32> = self.len.iter().map(|&l| l as f32).collect();
        Ok(vec![
            v("obs", &self.obs)?,
            v("state", &self.state)?,
            v("actions", &self.actions)?,
            v("reward", &self.reward)?,
            v("terminal", &self.terminal)?,
            v("len", &len)?,
        ])
    }

    /// Where the ring stands.
    pub fn position(&self) -> ReplayPos {
        self.pos
    }

    /// Restores the arrays written by [`EpisodeReplay::tensors`] into a
    /// buffer of the same shape.
    pub fn load(
        &mut self,
        path: &Path,
        tensors: &HashMap<String, Tensor>,
        pos: ReplayPos,
    ) -> Result<(), TrainError> {
        if pos.next >= self.cap || pos.filled > self.cap {
            return Err(ckpt_err(path, "replay position out of range".into()));
        }
        let get = |name: &str, n: usize| -> Result<Vec<f32>, TrainError> {
            Ok(tensor(path, tensors, &format!("replay.{name}"), n)?.to_vec1::<f32>()?)
        };
        self.obs = get("obs", self.obs.len())?;
        self.state = get("state", self.state.len())?;
        self.actions = get("actions", self.actions.len())?;
        self.reward = get("reward", self.reward.len())?;
        self.terminal = get("terminal", self.terminal.len())?;
        let len = get("len", self.len.len())?;
        for (d, &l) in self.len.iter_mut().zip(&len) {
            if !(0.0..=self.t_max as f32).contains(&l) || l.fract() != 0.0 {
                return Err(ckpt_err(path, format!("replay episode length {l}")));
            }
            *d = l as u32;
        }
        self.pos = pos;
        Ok(())
    }
}

/// What one collection gave.
#[derive(Debug, Default)]
pub struct Collected {
    /// Env steps taken (running envs only).
    pub env_steps: u64,
    /// Metrics of the episodes that finished.
    pub finished: Vec<EpisodeMetrics>,
    /// Seconds the collection took.
    pub rollout_s: f64,
}

/// The behaviour policy of a collection: given the observations
/// `[A·OBS_DIM]` of all agents of all envs, fill the env actions `[A·2]`
/// and the values to store `[A·width]`, drawing exploration from `rng`
/// (the run's generator).
pub trait Behaviour {
    /// Acts for every agent.
    fn act(
        &mut self,
        obs: &[f32],
        env_actions: &mut [f32],
        stored: &mut [f32],
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> candle_core::Result<()>;
}

/// Runs one episode in every env from `env.reset(seed)` (no auto-reset:
/// an env that finishes early waits) and stores each env's episode in the
/// buffer.
pub fn collect_episodes(
    env: &mut VecEnv,
    seed: u64,
    buf: &mut EpisodeReplay,
    behaviour: &mut dyn Behaviour,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> candle_core::Result<Collected> {
    let (e_n, nu) = (env.n_envs(), env.n_agents());
    let (sd, aw, t_max) = (buf.sd, buf.aw, buf.t_max);
    assert_eq!((nu, sd), (buf.nu, env.state_dim()), "buffer fits the env");
    env.set_autoreset(false);
    env.reset(seed);
    let slots: Vec<usize> = (0..e_n).map(|_| buf.claim()).collect();
    let mut running = vec![true; e_n];
    let t0 = std::time::Instant::now();
    let mut out = Collected::default();
    let mut state = vec![0.0f32; e_n * sd];
    let mut env_actions = vec![0.0f32; e_n * nu * 2];
    let mut stored = vec![0.0f32; e_n * nu * aw];
    let w = nu * OBS_DIM;
    let record_obs = |buf: &mut EpisodeReplay, env: &VecEnv, state: &mut [f32], t: usize| {
        env.global_state(state);
        for (e, &slot) in slots.iter().enumerate() {
            buf.obs_row(slot, t)
                .copy_from_slice(&env.observations()[e * w..(e + 1) * w]);
            buf.state_row(slot, t)
                .copy_from_slice(&state[e * sd..(e + 1) * sd]);
        }
    };
    record_obs(buf, env, &mut state, 0);
    for t in 0..t_max {
        if !running.iter().any(|&r| r) {
            break;
        }
        behaviour.act(env.observations(), &mut env_actions, &mut stored, rng)?;
        let step = env
            .step(&env_actions)
            .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
        let mut ended = Vec::new();
        for e in 0..e_n {
            if !running[e] {
                continue;
            }
            let slot = slots[e];
            let a0 = (slot * t_max + t) * nu * aw;
            buf.actions[a0..a0 + nu * aw].copy_from_slice(&stored[e * nu * aw..(e + 1) * nu * aw]);
            buf.reward[slot * t_max + t] = step.rewards[e];
            buf.terminal[slot * t_max + t] = if step.terminated[e] { 1.0 } else { 0.0 };
            buf.len[slot] = (t + 1) as u32;
            out.env_steps += 1;
            if let Some(m) = step.finished[e] {
                out.finished.push(m);
                ended.push(e);
            }
        }
        // Row t + 1: the observation after the step (a frozen env keeps
        // its final one, which its last transition bootstraps from).
        record_obs(buf, env, &mut state, t + 1);
        for e in ended {
            running[e] = false;
        }
    }
    env.set_autoreset(true);
    out.rollout_s = t0.elapsed().as_secs_f64();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use swarmpilot_sim::Scenario;

    struct Hover;
    impl Behaviour for Hover {
        fn act(
            &mut self,
            _o: &[f32],
            a: &mut [f32],
            s: &mut [f32],
            _rng: &mut rand_chacha::ChaCha8Rng,
        ) -> candle_core::Result<()> {
            a.fill(0.0);
            for (k, v) in s.iter_mut().enumerate() {
                *v = k as f32;
            }
            Ok(())
        }
    }

    #[test]
    fn episodes_are_stored_whole_and_sampled_consistently() {
        let sc = Scenario::load("3x8").unwrap();
        let mut env = VecEnv::new(&sc, 2, 1).unwrap();
        let t = sc.world.episode_steps as usize;
        let mut buf = EpisodeReplay::new(3, t, 3, env.state_dim(), 1);
        let c = collect_episodes(
            &mut env,
            5,
            &mut buf,
            &mut Hover,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(0),
        )
        .unwrap();
        // Hovering spends E_max (10 kJ at ≈ 168 W) in 60 s, before the
        // 80-step limit: every UAV is out, the episode is terminal there.
        assert_eq!(c.env_steps, 2 * 60);
        assert_eq!(c.finished.len(), 2);
        assert_eq!((buf.episodes(), buf.transitions()), (2, 2 * 60));
        for slot in 0..2 {
            let term = &buf.terminal[slot * t..(slot + 1) * t];
            assert_eq!(term.iter().position(|&x| x == 1.0), Some(59));
            assert_eq!(term.iter().filter(|&&x| x == 1.0).count(), 1);
        }
        // Row t+1 of the buffer is the next observation of row t.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let b = buf.sample(64, &mut rng).unwrap();
        assert_eq!(b.obs.dims(), &[64 * 3, OBS_DIM]);
        assert_eq!(b.actions.len(), 64 * 3);
        assert_eq!(&b.actions[..3], &[0.0, 1.0, 2.0]);
        // The ring overwrites the oldest episode.
        collect_episodes(
            &mut env,
            6,
            &mut buf,
            &mut Hover,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(0),
        )
        .unwrap();
        assert_eq!(buf.episodes(), 3);
        assert_eq!(buf.position().next, 1);
        // Saved and restored, it samples the same batch.
        let map: HashMap<String, Tensor> = buf.tensors().unwrap().into_iter().collect();
        let mut other = EpisodeReplay::new(3, t, 3, env.state_dim(), 1);
        other.load(Path::new("x"), &map, buf.position()).unwrap();
        let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let (x, y) = (
            buf.sample(8, &mut r1).unwrap(),
            other.sample(8, &mut r2).unwrap(),
        );
        assert_eq!(
            x.next_obs.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            y.next_obs.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
        let e = other
            .load(Path::new("x"), &HashMap::new(), buf.position())
            .unwrap_err();
        assert!(e.to_string().contains("replay.obs"), "{e}");
    }
}

/// The counters of an off-policy run between iterations (saved with the
/// checkpoint, beside the networks, optimiser moments and the buffer).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OffPolicyState {
    /// Iterations done.
    pub iteration: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Env steps taken.
    pub env_steps: u64,
    /// Gradient steps taken.
    pub updates: u64,
    /// Position of the run's generator (exploration, minibatches).
    pub rng: crate::checkpoint::RngState,
    /// Position of the replay ring.
    pub replay: ReplayPos,
}

/// What every off-policy run holds besides its networks: the config, the
/// env, the replay buffer, the generator, the counters and the clock.
pub(crate) struct OffPolicyCore {
    /// The configuration.
    pub cfg: crate::config::TrainConfig,
    /// The scenario the envs run.
    pub scenario: swarmpilot_sim::Scenario,
    /// The envs episodes are collected in.
    pub env: VecEnv,
    /// The replay buffer.
    pub buf: EpisodeReplay,
    /// Exploration and minibatch sampling.
    pub rng: rand_chacha::ChaCha8Rng,
    /// The counters (checkpointed).
    pub state: OffPolicyState,
    /// When this process started the run.
    pub started: std::time::Instant,
}

impl OffPolicyCore {
    /// Checks `cfg` (its algorithm must be `algo`), builds its envs on
    /// `sc` and an empty buffer of `action_width` stored values per agent,
    /// and seeds the generator with the run's seed.
    pub fn new(
        cfg: crate::config::TrainConfig,
        sc: swarmpilot_sim::Scenario,
        algo: crate::config::Algo,
        action_width: usize,
    ) -> Result<Self, TrainError> {
        use rand::SeedableRng;
        cfg.validate().map_err(TrainError::Config)?;
        if cfg.algo != algo {
            return Err(TrainError::Config(format!(
                "this trainer needs algo = \"{}\", the config says \"{}\"",
                algo.name(),
                cfg.algo.name()
            )));
        }
        let mut env = VecEnv::new(&sc, cfg.envs, cfg.env_threads)
            .map_err(|e| TrainError::Config(e.to_string()))?;
        env.set_fault_claims(cfg.fault_claims);
        let buf = EpisodeReplay::new(
            cfg.off_policy.buffer_episodes,
            sc.world.episode_steps as usize,
            env.n_agents(),
            env.state_dim(),
            action_width,
        );
        let rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
        Ok(OffPolicyCore {
            cfg,
            scenario: sc,
            env,
            buf,
            rng,
            state: OffPolicyState::default(),
            started: std::time::Instant::now(),
        })
    }

    /// Collects one iteration's episodes (the env seed of this iteration)
    /// under `behaviour`, exploring with the run's generator, and counts
    /// them. Returns them with the number of updates
    /// due: `updates_per_iteration`, none before `learning_starts` episodes
    /// are stored.
    pub fn collect(
        &mut self,
        updates_per_iteration: usize,
        behaviour: &mut dyn Behaviour,
    ) -> Result<(Collected, usize), TrainError> {
        let seed = crate::learner::iteration_seed(self.cfg.seed, self.state.iteration);
        let c = collect_episodes(&mut self.env, seed, &mut self.buf, behaviour, &mut self.rng)?;
        self.state.count(&c);
        let due = self.buf.episodes() as u64 >= self.cfg.off_policy.learning_starts;
        Ok((c, if due { updates_per_iteration } else { 0 }))
    }

    /// The iteration's record: `c` collected, `u` the updates' means,
    /// `exploration` the behaviour's ε or noise, begun at `t0`.
    pub fn record(
        &self,
        c: &Collected,
        u: UpdateMeans,
        exploration: f64,
        t0: std::time::Instant,
    ) -> crate::metrics::IterationMetrics {
        iteration_record(
            &self.state,
            self.env.n_agents(),
            c,
            u,
            exploration,
            t0.elapsed().as_secs_f64(),
            self.started.elapsed().as_secs_f64(),
        )
    }
}

/// An off-policy algorithm (QMIX, MADDPG): its networks on an
/// [`OffPolicyCore`]. Checkpoints, resume and the whole
/// [`crate::learner::Learner`] interface follow from these methods.
pub(crate) trait OffPolicyTrainer: Sized {
    /// A fresh run.
    fn new(
        cfg: crate::config::TrainConfig,
        sc: swarmpilot_sim::Scenario,
    ) -> Result<Self, TrainError>;
    /// The config, env, buffer, generator and counters.
    fn core(&self) -> &OffPolicyCore;
    /// The same, to restore into.
    fn core_mut(&mut self) -> &mut OffPolicyCore;
    /// One iteration (collection + updates).
    fn train_step(&mut self) -> Result<crate::metrics::IterationMetrics, TrainError>;
    /// The checkpoint's tensors: networks and optimiser moments (the
    /// buffer's are added by [`OffPolicyTrainer::write_to`]).
    fn network_tensors(&self) -> Vec<(String, Tensor)>;
    /// Loads what [`OffPolicyTrainer::network_tensors`] wrote (`updates`:
    /// the optimiser steps taken).
    fn load_networks(
        &mut self,
        path: &Path,
        tensors: &HashMap<String, Tensor>,
        updates: u64,
    ) -> Result<(), TrainError>;

    /// Writes the checkpoint: [`OffPolicyTrainer::network_tensors`], the
    /// replay buffer, the counters and the generator's position.
    fn write_to(&self, path: &Path) -> Result<(), TrainError> {
        let core = self.core();
        let mut t = self.network_tensors();
        t.extend(core.buf.tensors()?);
        let mut s = core.state.clone();
        s.rng = crate::checkpoint::RngState::of(&core.rng);
        s.replay = core.buf.position();
        let json = serde_json::to_string(&s).expect("state serialises");
        crate::checkpoint::write_checkpoint(path, &t, json, &core.cfg)
    }

    /// Restores a run on `sc` from its checkpoint (`episodes` may extend
    /// it): the networks, the buffer, the generator and the counters, so it
    /// goes on bit for bit.
    fn resume_from(
        path: &Path,
        sc: swarmpilot_sim::Scenario,
        episodes: Option<u64>,
    ) -> Result<Self, TrainError> {
        let (cfg, s, tensors) =
            crate::checkpoint::read_for_resume::<OffPolicyState>(path, episodes)?;
        let mut t = Self::new(cfg, sc)?;
        t.load_networks(path, &tensors, s.updates)?;
        let core = t.core_mut();
        core.buf.load(path, &tensors, s.replay)?;
        core.rng = s.rng.restore(path)?;
        core.state = s;
        Ok(t)
    }
}

impl<T: OffPolicyTrainer> crate::learner::Learner for T {
    fn config(&self) -> &crate::config::TrainConfig {
        &self.core().cfg
    }
    fn scenario(&self) -> &swarmpilot_sim::Scenario {
        &self.core().scenario
    }
    fn step(&mut self) -> Result<crate::metrics::IterationMetrics, TrainError> {
        self.train_step()
    }
    fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        self.write_to(path)
    }
    fn episodes(&self) -> u64 {
        self.core().state.episodes
    }
    fn iteration(&self) -> u64 {
        self.core().state.iteration
    }
}

/// Means over the updates of one iteration.
#[derive(Clone, Copy, Debug, Default)]
pub struct UpdateMeans {
    /// Actor loss (MADDPG; 0 for QMIX).
    pub policy_loss: f64,
    /// TD loss.
    pub td_loss: f64,
    /// Mean value estimate.
    pub q_mean: f64,
    /// Explained variance of the targets by the estimates.
    pub explained_variance: f64,
    /// Gradient norm before clipping (the network that acts).
    pub grad_norm: f64,
}

impl OffPolicyState {
    /// Counts a collection: one more iteration, its episodes and env steps.
    pub fn count(&mut self, c: &Collected) {
        self.iteration += 1;
        self.episodes += c.finished.len() as u64;
        self.env_steps += c.env_steps;
    }
}

impl UpdateMeans {
    /// Runs `update` `n` times (no times before the buffer holds
    /// `learning_starts` episodes: pass 0) and averages its figures: the
    /// update phase of every off-policy iteration.
    pub fn of_updates(
        n: usize,
        mut update: impl FnMut() -> Result<UpdateMeans, TrainError>,
    ) -> Result<UpdateMeans, TrainError> {
        let mut u = UpdateMeans::default();
        for _ in 0..n {
            let s = update()?;
            u.policy_loss += s.policy_loss;
            u.td_loss += s.td_loss;
            u.q_mean += s.q_mean;
            u.explained_variance += s.explained_variance;
            u.grad_norm += s.grad_norm;
        }
        let k = n.max(1) as f64;
        for v in [
            &mut u.policy_loss,
            &mut u.td_loss,
            &mut u.q_mean,
            &mut u.explained_variance,
            &mut u.grad_norm,
        ] {
            *v /= k;
        }
        Ok(u)
    }
}

/// The iteration's record in the trainer's `metrics.jsonl` schema.
pub fn iteration_record(
    s: &OffPolicyState,
    nu: usize,
    c: &Collected,
    u: UpdateMeans,
    exploration: f64,
    secs: f64,
    wall_s: f64,
) -> crate::metrics::IterationMetrics {
    let fin = &c.finished;
    let [reward, coverage, delay, energy] = crate::metrics::episode_means(fin);
    crate::metrics::IterationMetrics {
        iteration: s.iteration,
        episodes: s.episodes,
        env_steps: s.env_steps,
        agent_steps: s.env_steps * nu as u64,
        reward,
        coverage,
        delay,
        energy,
        iteration_episodes: fin.len() as u64,
        policy_loss: u.policy_loss,
        value_loss: u.td_loss,
        explained_variance: u.explained_variance,
        actor_grad_norm: u.grad_norm,
        steps_per_s: (c.env_steps * nu as u64) as f64 / secs.max(1e-9),
        wall_s,
        exploration,
        q_mean: u.q_mean,
        rollout_s: c.rollout_s,
        update_s: secs - c.rollout_s,
        redundancy: f64::NAN,
        group_redundancy: f64::NAN,
        latent_cos_within: f64::NAN,
        latent_cos_cross: f64::NAN,
        ..Default::default()
    }
}
