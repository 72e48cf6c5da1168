//! On-policy rollouts from the batched simulator: every agent of every env
//! goes through the actor in one forward pass per step (Algorithm 1, lines
//! 5–9), actions are sampled from the pre-squash Gaussian, and group labels
//! are queried from a [`Grouper`] whenever an env starts an episode.

use crate::model::actor::{CandleActor, EgoGraphRows, GraphBatch};
use crate::ppo::gaussian_log_prob;
use candle_core::{Device, Result, Tensor};
use rand::Rng;
use rand_distr::StandardNormal;
use swarmpilot_runtime::actor::{ACTION_DIM, GRU_HIDDEN};
use swarmpilot_runtime::{GroupLabel, OBS_DIM};
use swarmpilot_sim::env::Redundancy;
use swarmpilot_sim::grouping::{Grouper, GroupingOutcome};
use swarmpilot_sim::{EpisodeMetrics, VecEnv};

/// `T` steps of `E` envs with `A = E · N_u` agents, time-major
/// (`[T][A]…`, `[T][E]…`).
#[derive(Clone, Debug, Default)]
pub struct Rollout {
    /// Steps.
    pub steps: usize,
    /// Envs.
    pub envs: usize,
    /// Agents per step (all envs).
    pub agents: usize,
    /// Global states `[T][E][state_dim]` (the critic's input).
    pub states: Vec<f32>,
    /// Observations `[T][A][OBS_DIM]`.
    pub obs: Vec<f32>,
    /// Their ego graphs `[T][A]` (empty when the actor has no GCN
    /// message): built once for the rollout's forward passes and reused by
    /// every minibatch of the update.
    pub graphs: EgoGraphRows,
    /// Group labels `[T][A]`.
    pub groups: Vec<GroupLabel>,
    /// The recurrent actor's GRU state each step began from `[T][A][H]`
    /// (`H = GRU_HIDDEN`; zeros at an episode's first step; empty for a
    /// feed-forward actor): where each BPTT chunk starts.
    pub hidden: Vec<f32>,
    /// Pre-squash actions `[T][A][2]` (what the log-probabilities are of).
    pub actions: Vec<f32>,
    /// Log-probabilities of `actions` under the behaviour policy `[T][A]`.
    pub log_probs: Vec<f32>,
    /// Team reward of each env `[T][E]`.
    pub rewards: Vec<f32>,
    /// The env's episode ended with this step `[T][E]` (terminated or cut
    /// by the time limit; the next row is a fresh episode).
    pub dones: Vec<bool>,
    /// Observations after the last step `[A][OBS_DIM]` (for bootstrapping).
    pub last_obs: Vec<f32>,
    /// Group labels after the last step `[A]`.
    pub last_groups: Vec<GroupLabel>,
    /// Global states after the last step `[E][state_dim]`.
    pub last_states: Vec<f32>,
    /// Metrics of the episodes that finished during the rollout.
    pub finished: Vec<EpisodeMetrics>,
    /// How the groupings of this rollout were obtained.
    pub grouping: GroupingTally,
    /// UAV pairs closing on one fault, over the rollout's states.
    pub redundancy: Redundancy,
}

/// Counts of grouping outcomes, and the distinct errors seen (at most
/// [`GroupingTally::MAX_ERRORS`]).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct GroupingTally {
    /// Groupings per source name (`heuristic`, `single`, `llm`,
    /// `llm-retry`, `cache`, `fallback`).
    pub counts: std::collections::BTreeMap<String, u64>,
    /// Distinct error messages (fallback reasons, errors fixed by a retry).
    pub errors: Vec<String>,
}

impl GroupingTally {
    /// Most distinct errors kept per rollout.
    pub const MAX_ERRORS: usize = 5;

    /// Counts one outcome.
    pub fn record(&mut self, o: &GroupingOutcome) {
        *self.counts.entry(o.source.name().to_string()).or_insert(0) += 1;
        if let Some(e) = &o.error {
            if self.errors.len() < Self::MAX_ERRORS && !self.errors.contains(e) {
                self.errors.push(e.clone());
            }
        }
    }

    /// How many came from `source`.
    pub fn count(&self, source: &str) -> u64 {
        self.counts.get(source).copied().unwrap_or(0)
    }
}

/// Samples the rollout's actions and keeps the group labels of every env.
#[derive(Debug)]
pub struct Collector {
    groups: Vec<GroupLabel>,
    started: bool,
    tally: GroupingTally,
}

impl Collector {
    /// Forgets the group labels: the next collection queries the grouper
    /// for every env (call after [`VecEnv::reset`]).
    pub fn restart(&mut self) {
        self.started = false;
    }

    /// The current group labels `[A]`.
    pub fn groups(&self) -> &[GroupLabel] {
        &self.groups
    }

    /// A collector for `env` (labels are assigned at the first collection).
    pub fn new(env: &VecEnv) -> Self {
        Collector {
            groups: vec![0; env.n_envs() * env.n_agents()],
            started: false,
            tally: GroupingTally::default(),
        }
    }

    fn regroup(&mut self, env: &VecEnv, e: usize, grouper: &mut dyn Grouper) {
        let nu = env.n_agents();
        let g = grouper.group(&env.view(e).swarm());
        self.tally.record(&grouper.last_outcome());
        for j in 0..nu {
            self.groups[e * nu + j] = g.label(j);
        }
    }

    /// Runs `steps` steps of every env under `actor` with exploration noise
    /// `exp(log_std)`, drawing the noise from `rng`. The env must have been
    /// reset; it is left where the rollout ends (the next rollout goes on
    /// from there). A recurrent actor starts from the zero state (the
    /// rollout starts fresh episodes) and is reset wherever an episode
    /// ends.
    pub fn collect(
        &mut self,
        env: &mut VecEnv,
        actor: &CandleActor,
        log_std: &Tensor,
        grouper: &mut dyn Grouper,
        steps: usize,
        rng: &mut impl Rng,
    ) -> Result<Rollout> {
        let dev = Device::Cpu;
        let (n_envs, nu) = (env.n_envs(), env.n_agents());
        let agents = n_envs * nu;
        self.tally = GroupingTally::default();
        if !self.started {
            for e in 0..n_envs {
                self.regroup(env, e, grouper);
            }
            self.started = true;
        }
        let std: Vec<f32> = log_std.exp()?.to_vec1()?;
        let sd = env.state_dim();
        let mut r = Rollout {
            steps,
            envs: n_envs,
            agents,
            ..Default::default()
        };
        let mut state = vec![0.0f32; n_envs * sd];
        let mut env_actions = vec![0.0f32; agents * ACTION_DIM];
        let recurrent = actor.recurrent();
        let mut hidden = vec![0.0f32; if recurrent { agents * GRU_HIDDEN } else { 0 }];
        let keep = Tensor::ones((1, agents), candle_core::DType::F32, &dev)?;
        for t in 0..steps {
            let obs = env.observations().to_vec();
            let graph = if actor.flags.gcn_message {
                let rows = EgoGraphRows::from_obs(&obs);
                let g = rows.to_batch(&dev)?;
                r.graphs.append(&rows);
                g
            } else {
                GraphBatch::none(agents)
            };
            let obs_t = Tensor::from_vec(obs.clone(), (agents, OBS_DIM), &dev)?;
            let groups_t = crate::model::label_tensor(&self.groups, &dev)?;
            let mean = if recurrent {
                let h = Tensor::from_slice(&hidden, (agents, GRU_HIDDEN), &dev)?;
                let (out, next) = actor.forward_recurrent(&obs_t, &graph, &groups_t, &h, &keep)?;
                r.hidden.extend_from_slice(&hidden);
                hidden = next.flatten_all()?.to_vec1()?;
                out.mean
            } else {
                actor.forward(&obs_t, &graph, &groups_t)?.mean
            };
            let mu: Vec<f32> = mean.flatten_all()?.to_vec1()?;
            let u: Vec<f32> = mu
                .iter()
                .enumerate()
                .map(|(i, m)| {
                    let eps: f32 = rng.sample(StandardNormal);
                    m + std[i % ACTION_DIM] * eps
                })
                .collect();
            let u_t = Tensor::from_vec(u.clone(), (agents, ACTION_DIM), &dev)?;
            let lp: Vec<f32> = gaussian_log_prob(&u_t, &mean, log_std)?.to_vec1()?;
            for (a, pair) in env_actions
                .chunks_exact_mut(ACTION_DIM)
                .zip(u.chunks_exact(ACTION_DIM))
            {
                a.copy_from_slice(&actor.flags.head.action(&[pair[0], pair[1]]));
            }
            env.global_state(&mut state);
            for e in 0..n_envs {
                let labels = &self.groups[e * nu..(e + 1) * nu];
                r.redundancy.add(env.view(e).redundancy(labels));
            }
            r.states.extend_from_slice(&state);
            r.obs.extend_from_slice(&obs);
            r.groups.extend_from_slice(&self.groups);
            r.actions.extend_from_slice(&u);
            r.log_probs.extend_from_slice(&lp);
            let step = env
                .step(&env_actions)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
            let mut reset = Vec::new();
            for e in 0..n_envs {
                r.rewards.push(step.rewards[e]);
                r.dones.push(step.terminated[e] || step.truncated[e]);
                if let Some(m) = step.finished[e] {
                    r.finished.push(m);
                    reset.push(e);
                }
                if recurrent && (step.terminated[e] || step.truncated[e]) {
                    hidden[e * nu * GRU_HIDDEN..(e + 1) * nu * GRU_HIDDEN].fill(0.0);
                }
            }
            // Algorithm 1: groups are queried when an episode starts. An
            // episode that starts after the rollout's last step is not part
            // of it (the next rollout resets the envs): no query, which
            // spares an LLM request per env and rollout. Its labels only
            // feed the bootstrap value of a finished episode, which is
            // multiplied by zero.
            if t + 1 == steps {
                continue;
            }
            for e in reset {
                self.regroup(env, e, grouper);
            }
        }
        r.last_obs = env.observations().to_vec();
        r.last_groups = self.groups.clone();
        env.global_state(&mut state);
        r.last_states = state;
        r.grouping = std::mem::take(&mut self.tally);
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::actor::CandleActor;
    use candle_nn::VarMap;
    use rand::SeedableRng;
    use swarmpilot_runtime::actor::ActorFlags;
    use swarmpilot_runtime::quant::random_actor;
    use swarmpilot_sim::grouping::HeuristicGrouper;
    use swarmpilot_sim::Scenario;

    #[test]
    fn rollout_shapes_log_probs_and_determinism() {
        let sc = Scenario::load("3x8").unwrap();
        let run = |seed: u64| {
            let dev = Device::Cpu;
            let mut vm = VarMap::new();
            let actor = CandleActor::new(&vm, ActorFlags::ALL, &dev).unwrap();
            CandleActor::load(&mut vm, &random_actor(1)).unwrap();
            let log_std = Tensor::new(&[-0.5f32, -0.5], &dev).unwrap();
            let mut env = VecEnv::new(&sc, 4, 1).unwrap();
            env.reset(seed);
            let mut c = Collector::new(&env);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            c.collect(
                &mut env,
                &actor,
                &log_std,
                &mut HeuristicGrouper,
                100,
                &mut rng,
            )
            .unwrap()
        };
        let r = run(3);
        let a = 4 * 3;
        assert_eq!((r.steps, r.agents), (100, a));
        assert_eq!(r.obs.len(), 100 * a * OBS_DIM);
        assert_eq!(r.actions.len(), 100 * a * 2);
        assert_eq!(r.log_probs.len(), 100 * a);
        assert_eq!(r.rewards.len(), 100 * 4);
        assert_eq!(r.states.len(), 100 * 4 * (6 * 3 + 3 * 8 + 1));
        assert_eq!(r.last_obs.len(), a * OBS_DIM);
        // 100 steps of 80-step episodes: every env finished at least one.
        assert!(r.finished.len() >= 4, "{}", r.finished.len());
        assert!(r.dones.iter().any(|&d| d));
        assert!(r.log_probs.iter().all(|l| l.is_finite()));
        assert!(r
            .groups
            .iter()
            .all(|&g| (g as usize) < swarmpilot_runtime::actor::G_MAX));
        let again = run(3);
        assert_eq!(r.actions, again.actions, "same seeds, same rollout");
        assert_ne!(r.actions, run(4).actions);
    }
}
