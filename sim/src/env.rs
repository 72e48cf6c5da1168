//! The batched environment: many independent episodes stepped together,
//! structure-of-arrays, shaped like PettingZoo's parallel API.
//!
//! Layout: agent `j` of env `e` is row `e·N_u + j` of every per-agent array
//! (observations `[n_envs·N_u, OBS_DIM]`, actions `[n_envs·N_u, 2]`); fault `i`
//! of env `e` is row `e·N_f + i`. The reward is the shared team reward of
//! eq. (10): every agent of env `e` receives `rewards[e]`.
//!
//! Envs are split into contiguous shards, one per worker thread; each env
//! owns a ChaCha8 stream (`seed`, stream `e`), so results do not depend on the
//! number of threads.

use crate::physics::{
    assign_inspections, count_collisions, coverage_rate, fly, heading_and_speed, step_reward,
    PowerModel,
};
use crate::scenario::Scenario;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use swarmpilot_runtime::obs::OBS_DIM;
use swarmpilot_runtime::{Ego, GroupLabel, ObsEncoder, Rect, Vec2};

/// Values per agent action: `(σ¹, σ²)`.
pub const ACTION_DIM: usize = 2;

/// Margin kept between random start positions (UAVs and faults) and zones (m).
pub const SPAWN_ZONE_MARGIN_M: f32 = 1.0;

/// What one finished episode achieved (the paper's §V metrics).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EpisodeMetrics {
    /// Inspected faults / faults, (9g).
    pub coverage_rate: f32,
    /// Mean over faults of the time its inspection completed (s); a fault
    /// never inspected counts as the episode length `T·Δt`.
    pub mean_inspection_delay_s: f32,
    /// Propulsion energy spent, summed over UAVs (J), eq. (4).
    pub energy_j: f32,
    /// Pairs of UAVs closer than the collision distance, summed over steps.
    pub collisions: u32,
    /// Blocked attempts to enter a restricted zone.
    pub zone_violations: u32,
    /// Sum of the team reward (10) over the episode.
    pub episode_return: f32,
    /// Steps the episode lasted.
    pub steps: u32,
    /// Faults inspected.
    pub inspected: u32,
}

/// Read-only per-scenario constants of the step.
#[derive(Clone, Debug)]
struct Ctx {
    sc: Scenario,
    zones: Vec<Rect>,
    encoder: ObsEncoder,
    power: PowerModel,
    nu: usize,
    nf: usize,
}

/// The state of a contiguous block of envs, structure-of-arrays.
#[derive(Clone, Debug)]
struct Shard {
    n: usize,
    first_env: usize,
    // Per agent, `n·N_u`.
    ux: Vec<f32>,
    uy: Vec<f32>,
    uvx: Vec<f32>,
    uvy: Vec<f32>,
    energy_used: Vec<f32>,
    workload: Vec<f32>,
    active: Vec<bool>,
    speed: Vec<f32>,
    power: Vec<f32>,
    // Per fault, `n·N_f`.
    fx: Vec<f32>,
    fy: Vec<f32>,
    done_t: Vec<f32>,
    done_by: Vec<u8>,
    done_step: Vec<u32>,
    // Per env.
    t: Vec<u32>,
    n_done: Vec<u32>,
    ret: Vec<f32>,
    collisions: Vec<u32>,
    violations: Vec<u32>,
    running: Vec<bool>,
    episode: Vec<u64>,
    rng: Vec<ChaCha8Rng>,
    // Observation scratch: one env's swarm (N_u) and open faults (N_f).
    scratch_egos: Vec<Ego>,
    scratch_open: Vec<Vec2>,
}

/// Output rows of one shard.
struct Out<'a> {
    obs: &'a mut [f32],
    rewards: &'a mut [f32],
    terminated: &'a mut [bool],
    truncated: &'a mut [bool],
    finished: &'a mut [Option<EpisodeMetrics>],
}

/// What one call of [`VecEnv::step`] returns; slices borrow the env.
#[derive(Debug)]
pub struct Step<'a> {
    /// Observations `[n_envs·N_u, OBS_DIM]`, after auto-reset where an
    /// episode ended.
    pub obs: &'a [f32],
    /// Team reward of eq. (10), one per env.
    pub rewards: &'a [f32],
    /// Per env: the episode ended (all faults inspected or all UAVs out of
    /// energy).
    pub terminated: &'a [bool],
    /// Per env: the episode hit its time limit `T`.
    pub truncated: &'a [bool],
    /// Per env: the metrics of the episode that just ended, if one did.
    pub finished: &'a [Option<EpisodeMetrics>],
}

/// A batch of independent factory-inspection episodes.
#[derive(Debug)]
pub struct VecEnv {
    ctx: Ctx,
    shards: Vec<Shard>,
    pool: Option<rayon::ThreadPool>,
    n_envs: usize,
    autoreset: bool,
    obs: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    finished: Vec<Option<EpisodeMetrics>>,
}

/// Errors of environment construction and stepping.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The action slice has the wrong length.
    #[error("expected {expected} action values ({ACTION_DIM} per agent), got {got}")]
    ActionShape {
        /// `n_envs·N_u·2`.
        expected: usize,
        /// What was passed.
        got: usize,
    },
    /// `n_envs` was 0.
    #[error("a VecEnv needs at least one env")]
    NoEnvs,
    /// A hand-built layout does not fit the scenario.
    #[error("invalid layout: {0}")]
    Layout(String),
    /// The worker pool could not be started.
    #[error("cannot start {0} worker threads: {1}")]
    Threads(usize, String),
    /// An env index past the batch.
    #[error("env {index} does not exist: the batch has {n_envs}")]
    EnvIndex {
        /// The index given.
        index: usize,
        /// Envs in the batch.
        n_envs: usize,
    },
}

impl VecEnv {
    /// `n_envs` episodes of `scenario`, stepped on `threads` worker threads
    /// (1: on the caller's thread). Call [`VecEnv::reset`] before stepping.
    pub fn new(scenario: &Scenario, n_envs: usize, threads: usize) -> Result<Self, EnvError> {
        if n_envs == 0 {
            return Err(EnvError::NoEnvs);
        }
        let threads = threads.clamp(1, n_envs);
        let nu = scenario.n_uavs;
        let nf = scenario.n_faults;
        let ctx = Ctx {
            sc: scenario.clone(),
            zones: scenario.zone_rects(),
            encoder: ObsEncoder::new(scenario.obs_scale()),
            power: PowerModel::new(&scenario.energy),
            nu,
            nf,
        };
        let mut shards = Vec::with_capacity(threads);
        let mut first = 0;
        for s in 0..threads {
            let n = n_envs / threads + usize::from(s < n_envs % threads);
            shards.push(Shard::new(first, n, nu, nf));
            first += n;
        }
        let pool = if threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| EnvError::Threads(threads, e.to_string()))?,
            )
        } else {
            None
        };
        Ok(VecEnv {
            ctx,
            shards,
            pool,
            n_envs,
            autoreset: true,
            obs: vec![0.0; n_envs * nu * OBS_DIM],
            rewards: vec![0.0; n_envs],
            terminated: vec![false; n_envs],
            truncated: vec![false; n_envs],
            finished: vec![None; n_envs],
        })
    }

    /// Whether an env that finishes an episode starts the next one at once
    /// (default). With `false`, a finished env is frozen: it is skipped by
    /// `step` (reward 0, no flags) until the next [`VecEnv::reset`].
    pub fn set_autoreset(&mut self, on: bool) {
        self.autoreset = on;
    }

    /// Whether observations carry fault claims
    /// ([`ObsEncoder::with_claims`]; off by default, the paper's layout).
    /// A policy is flown on the encoding it was trained with
    /// ([`crate::baselines::Policy::fault_claims`]). Takes effect from the
    /// next [`VecEnv::reset`]; call it before.
    pub fn set_fault_claims(&mut self, on: bool) {
        self.ctx.encoder = self.ctx.encoder.with_claims(on);
    }

    /// Number of envs.
    pub fn n_envs(&self) -> usize {
        self.n_envs
    }

    /// Agents (UAVs) per env.
    pub fn n_agents(&self) -> usize {
        self.ctx.nu
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.ctx.sc
    }

    /// The restricted zones as rectangles.
    pub fn zones(&self) -> &[Rect] {
        &self.ctx.zones
    }

    /// The observation encoder (the runtime's).
    pub fn encoder(&self) -> &ObsEncoder {
        &self.ctx.encoder
    }

    /// Starts a fresh episode in every env; env `e` draws from ChaCha8
    /// seeded with `seed`, stream `e`. Returns the observations.
    pub fn reset(&mut self, seed: u64) -> &[f32] {
        let ctx = &self.ctx;
        for sh in &mut self.shards {
            for k in 0..sh.n {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                rng.set_stream((sh.first_env + k) as u64);
                sh.rng[k] = rng;
                sh.episode[k] = 0;
                sh.start_episode(ctx, k);
            }
        }
        self.rewards.fill(0.0);
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.finished.fill(None);
        let row = ctx.nu * OBS_DIM;
        for sh in &mut self.shards {
            let obs = &mut self.obs[sh.first_env * row..(sh.first_env + sh.n) * row];
            for k in 0..sh.n {
                sh.write_obs(ctx, k, &mut obs[k * row..(k + 1) * row]);
            }
        }
        &self.obs
    }

    /// Starts env `e`'s next episode from its own stream, as auto-reset
    /// does when an episode ends: after [`VecEnv::reset`]`(seed)`, the
    /// episodes env `e` goes through are the same whether they are started
    /// by auto-reset or by this call. An episode in progress is abandoned
    /// (no metrics). Its observations are updated.
    pub fn reset_env(&mut self, e: usize) -> Result<(), EnvError> {
        if e >= self.n_envs {
            return Err(EnvError::EnvIndex {
                index: e,
                n_envs: self.n_envs,
            });
        }
        let (s, k) = self.locate(e);
        let sh = &mut self.shards[s];
        if sh.running[k] {
            sh.episode[k] += 1;
        }
        sh.start_episode(&self.ctx, k);
        self.rewards[e] = 0.0;
        self.terminated[e] = false;
        self.truncated[e] = false;
        self.finished[e] = None;
        let row = self.ctx.nu * OBS_DIM;
        sh.write_obs(&self.ctx, k, &mut self.obs[e * row..(e + 1) * row]);
        Ok(())
    }

    /// The current observations `[n_envs·N_u, OBS_DIM]`.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Applies one joint action per env (`actions` is `[n_envs·N_u, 2]`,
    /// `(σ¹, σ²)` per agent; out-of-range values are clamped, NaN reads as
    /// 0) and advances every running env by one step `Δt`.
    pub fn step(&mut self, actions: &[f32]) -> Result<Step<'_>, EnvError> {
        let expected = self.n_envs * self.ctx.nu * ACTION_DIM;
        if actions.len() != expected {
            return Err(EnvError::ActionShape {
                expected,
                got: actions.len(),
            });
        }
        let ctx = &self.ctx;
        let autoreset = self.autoreset;
        let row = ctx.nu * OBS_DIM;
        let mut jobs: Vec<(&mut Shard, Out<'_>, &[f32])> = Vec::with_capacity(self.shards.len());
        let (mut obs, mut rew, mut term, mut trunc, mut fin, mut act) = (
            &mut self.obs[..],
            &mut self.rewards[..],
            &mut self.terminated[..],
            &mut self.truncated[..],
            &mut self.finished[..],
            actions,
        );
        for sh in &mut self.shards {
            let n = sh.n;
            let (o, o_rest) = obs.split_at_mut(n * row);
            let (r, r_rest) = rew.split_at_mut(n);
            let (te, te_rest) = term.split_at_mut(n);
            let (tr, tr_rest) = trunc.split_at_mut(n);
            let (f, f_rest) = fin.split_at_mut(n);
            let (a, a_rest) = act.split_at(n * ctx.nu * ACTION_DIM);
            (obs, rew, term, trunc, fin, act) = (o_rest, r_rest, te_rest, tr_rest, f_rest, a_rest);
            jobs.push((
                sh,
                Out {
                    obs: o,
                    rewards: r,
                    terminated: te,
                    truncated: tr,
                    finished: f,
                },
                a,
            ));
        }
        match &self.pool {
            Some(pool) => pool.install(|| {
                jobs.into_par_iter()
                    .for_each(|(sh, mut out, a)| sh.step(ctx, a, &mut out, autoreset))
            }),
            None => {
                for (sh, mut out, a) in jobs {
                    sh.step(ctx, a, &mut out, autoreset);
                }
            }
        }
        Ok(Step {
            obs: &self.obs,
            rewards: &self.rewards,
            terminated: &self.terminated,
            truncated: &self.truncated,
            finished: &self.finished,
        })
    }

    /// Replaces the initial layout of env `e`'s current episode (before its
    /// first step) with given UAV and fault positions, for hand-built
    /// episodes, replays and tests. Positions must lie in the area and
    /// outside every zone.
    pub fn place(&mut self, e: usize, uavs: &[Vec2], faults: &[Vec2]) -> Result<(), EnvError> {
        let (nu, nf) = (self.ctx.nu, self.ctx.nf);
        if e >= self.n_envs || uavs.len() != nu || faults.len() != nf {
            return Err(EnvError::Layout(format!(
                "env {e}: need {nu} UAV and {nf} fault positions, got {} and {}",
                uavs.len(),
                faults.len()
            )));
        }
        let l = self.ctx.sc.world.size_m;
        for p in uavs.iter().chain(faults) {
            let inside = (0.0..=l).contains(&p[0]) && (0.0..=l).contains(&p[1]);
            if !inside || self.ctx.zones.iter().any(|z| z.contains(*p)) {
                return Err(EnvError::Layout(format!(
                    "position {p:?} is outside the area or inside a zone"
                )));
            }
        }
        let (s, k) = self.locate(e);
        let sh = &mut self.shards[s];
        if sh.t[k] != 0 {
            return Err(EnvError::Layout(format!("env {e} has already stepped")));
        }
        for (j, p) in uavs.iter().enumerate() {
            sh.ux[k * nu + j] = p[0];
            sh.uy[k * nu + j] = p[1];
        }
        for (i, p) in faults.iter().enumerate() {
            sh.fx[k * nf + i] = p[0];
            sh.fy[k * nf + i] = p[1];
        }
        let row = nu * OBS_DIM;
        sh.write_obs(&self.ctx, k, &mut self.obs[e * row..(e + 1) * row]);
        Ok(())
    }

    /// Length of one env's global state (see [`VecEnv::global_state`]).
    pub fn state_dim(&self) -> usize {
        6 * self.ctx.nu + 3 * self.ctx.nf + 1
    }

    /// The global state of every env for a centralised critic,
    /// `[n_envs, state_dim]`: per UAV `x`, `y` (`2p/L − 1`), `vx`, `vy`
    /// (`/ v_max`), remaining energy (`2f − 1`), active (±1); per fault `x`,
    /// `y`, inspected (±1); then elapsed time (`2t/T − 1`).
    ///
    /// # Panics
    /// If `out.len() != n_envs · state_dim()` (a caller's bug, like a bad
    /// slice index).
    pub fn global_state(&self, out: &mut [f32]) {
        let d = self.state_dim();
        assert_eq!(
            out.len(),
            self.n_envs * d,
            "global_state: wrong buffer length"
        );
        for sh in &self.shards {
            for k in 0..sh.n {
                let e = sh.first_env + k;
                sh.write_state(&self.ctx, k, &mut out[e * d..(e + 1) * d]);
            }
        }
    }

    /// Whether env `e` is in an episode (always true with auto-reset).
    ///
    /// # Panics
    /// If `e ≥ n_envs`.
    pub fn is_running(&self, e: usize) -> bool {
        let (s, k) = self.locate(e);
        self.shards[s].running[k]
    }

    fn locate(&self, e: usize) -> (usize, usize) {
        let mut e = e;
        for (s, sh) in self.shards.iter().enumerate() {
            if e < sh.n {
                return (s, e);
            }
            e -= sh.n;
        }
        panic!("env index out of range");
    }

    /// A read-only view of env `e`'s full state (for planners, traces and
    /// tests). Panics if `e ≥ n_envs`.
    pub fn view(&self, e: usize) -> EnvView<'_> {
        assert!(
            e < self.n_envs,
            "env {e} out of range (n_envs = {})",
            self.n_envs
        );
        let (s, k) = self.locate(e);
        let sh = &self.shards[s];
        let (nu, nf) = (self.ctx.nu, self.ctx.nf);
        let u = k * nu..(k + 1) * nu;
        let f = k * nf..(k + 1) * nf;
        EnvView {
            scenario: &self.ctx.sc,
            zones: &self.ctx.zones,
            t: sh.t[k],
            episode: sh.episode[k],
            ux: &sh.ux[u.clone()],
            uy: &sh.uy[u.clone()],
            uvx: &sh.uvx[u.clone()],
            uvy: &sh.uvy[u.clone()],
            energy_used: &sh.energy_used[u.clone()],
            workload: &sh.workload[u.clone()],
            active: &sh.active[u.clone()],
            speed: &sh.speed[u.clone()],
            power: &sh.power[u],
            fx: &sh.fx[f.clone()],
            fy: &sh.fy[f.clone()],
            done_t: &sh.done_t[f.clone()],
            done_by: &sh.done_by[f.clone()],
            done_step: &sh.done_step[f],
        }
    }
}

/// The initial positions of an episode: UAVs (kept apart by more than
/// the collision distance) and faults, uniform over the area outside the
/// zones' spawn margin.
#[derive(Clone, Debug, PartialEq)]
pub struct Layout {
    /// UAV positions, by id.
    pub uavs: Vec<Vec2>,
    /// Fault positions, by id.
    pub faults: Vec<Vec2>,
}

impl Layout {
    /// The layout of the first episode of env 0 after
    /// [`VecEnv::reset`]`(seed)`, drawn without building an env: what the
    /// bridge and the SITL fly for a mission of `seed`.
    pub fn of_seed(sc: &Scenario, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(0);
        Layout::draw(sc, &sc.zone_rects(), &mut rng)
    }

    fn draw(sc: &Scenario, zones: &[Rect], rng: &mut ChaCha8Rng) -> Self {
        let mut uavs: Vec<Vec2> = Vec::with_capacity(sc.n_uavs);
        let sep = sc.uav.collision_distance_m + 1.0;
        for _ in 0..sc.n_uavs {
            let p = sample_free_point(rng, sc.world.size_m, zones, &uavs, sep);
            uavs.push(p);
        }
        let faults = (0..sc.n_faults)
            .map(|_| sample_free_point(rng, sc.world.size_m, zones, &[], 0.0))
            .collect();
        Layout { uavs, faults }
    }
}

/// One env's state, borrowed from a [`VecEnv`].
#[derive(Clone, Copy, Debug)]
pub struct EnvView<'a> {
    /// The scenario.
    pub scenario: &'a Scenario,
    /// Restricted zones.
    pub zones: &'a [Rect],
    /// Steps taken in this episode.
    pub t: u32,
    /// Episodes this env has finished since the last reset.
    pub episode: u64,
    ux: &'a [f32],
    uy: &'a [f32],
    uvx: &'a [f32],
    uvy: &'a [f32],
    energy_used: &'a [f32],
    workload: &'a [f32],
    active: &'a [bool],
    speed: &'a [f32],
    power: &'a [f32],
    fx: &'a [f32],
    fy: &'a [f32],
    done_t: &'a [f32],
    done_by: &'a [u8],
    done_step: &'a [u32],
}

impl EnvView<'_> {
    /// Position of UAV `j` (m).
    pub fn uav_pos(&self, j: usize) -> Vec2 {
        [self.ux[j], self.uy[j]]
    }
    /// Velocity of UAV `j` over the last step (m/s).
    pub fn uav_vel(&self, j: usize) -> Vec2 {
        [self.uvx[j], self.uvy[j]]
    }
    /// Speed of UAV `j` over the last step (m/s).
    pub fn uav_speed(&self, j: usize) -> f32 {
        self.speed[j]
    }
    /// Propulsion power of UAV `j` over the last step (W).
    pub fn uav_power_w(&self, j: usize) -> f32 {
        self.power[j]
    }
    /// Energy UAV `j` has spent this episode (J).
    pub fn uav_energy_used_j(&self, j: usize) -> f32 {
        self.energy_used[j]
    }
    /// Remaining energy of UAV `j` as a fraction of `E_max` (what it
    /// observes).
    pub fn uav_energy_frac(&self, j: usize) -> f32 {
        remaining_energy_frac(self.energy_used[j], self.scenario.uav.e_max_j)
    }
    /// Accumulated inspection time of UAV `j` (s), bounded by (9c).
    pub fn uav_workload_s(&self, j: usize) -> f32 {
        self.workload[j]
    }
    /// Whether UAV `j` still has energy.
    pub fn uav_active(&self, j: usize) -> bool {
        self.active[j]
    }
    /// Position of fault `i` (m).
    pub fn fault_pos(&self, i: usize) -> Vec2 {
        [self.fx[i], self.fy[i]]
    }
    /// Whether fault `i` has been inspected.
    pub fn fault_done(&self, i: usize) -> bool {
        self.done_t[i].is_finite()
    }
    /// Time at which fault `i`'s inspection completed (s), if it did.
    pub fn fault_done_time_s(&self, i: usize) -> Option<f32> {
        self.fault_done(i).then_some(self.done_t[i])
    }
    /// The UAV that inspected fault `i` and the step (1-based) it did so in.
    pub fn fault_inspection(&self, i: usize) -> Option<(usize, u32)> {
        self.fault_done(i)
            .then(|| (self.done_by[i] as usize, self.done_step[i]))
    }

    /// The open fault UAV `j` closes on: its nearest open fault within the
    /// observation radius, if it still has energy and its last velocity
    /// points towards that fault (positive dot product).
    pub fn closing_on(&self, j: usize) -> Option<usize> {
        if !self.active[j] {
            return None;
        }
        let r = self.scenario.observation_radius_m();
        let (x, y) = (self.ux[j], self.uy[j]);
        let nearest = (0..self.fx.len())
            .filter(|&i| !self.fault_done(i))
            .map(|i| (i, (self.fx[i] - x).hypot(self.fy[i] - y)))
            .filter(|&(_, d)| d <= r)
            .min_by(|a, b| a.1.total_cmp(&b.1))?
            .0;
        let toward = (self.fx[nearest] - x) * self.uvx[j] + (self.fy[nearest] - y) * self.uvy[j];
        (toward > 0.0).then_some(nearest)
    }

    /// Redundant pursuit in this state: over every pair of UAVs, whether
    /// both close on the same open fault ([`EnvView::closing_on`]), counted
    /// over all pairs and over pairs with the same label in `labels` (one
    /// per UAV). A diagnostic of coordination: two UAVs closing on one
    /// fault spend one trip for nothing.
    pub fn redundancy(&self, labels: &[GroupLabel]) -> Redundancy {
        let n = self.ux.len();
        let target: Vec<Option<usize>> = (0..n).map(|j| self.closing_on(j)).collect();
        let mut r = Redundancy::default();
        for a in 0..n {
            for b in a + 1..n {
                let same = labels.get(a) == labels.get(b);
                let dup = target[a].is_some() && target[a] == target[b];
                r.pairs += 1;
                r.redundant += u64::from(dup);
                if same {
                    r.group_pairs += 1;
                    r.group_redundant += u64::from(dup);
                }
            }
        }
        r
    }
}

/// Counts of UAV pairs closing on the same fault ([`EnvView::redundancy`]),
/// summed over states.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Redundancy {
    /// UAV pairs seen.
    pub pairs: u64,
    /// Of them, closing on the same fault.
    pub redundant: u64,
    /// Pairs in the same group.
    pub group_pairs: u64,
    /// Of them, closing on the same fault.
    pub group_redundant: u64,
}

impl Redundancy {
    /// Adds another count.
    pub fn add(&mut self, o: Redundancy) {
        self.pairs += o.pairs;
        self.redundant += o.redundant;
        self.group_pairs += o.group_pairs;
        self.group_redundant += o.group_redundant;
    }

    /// Fraction of all pairs closing on one fault (NaN if none).
    pub fn rate(&self) -> f64 {
        self.redundant as f64 / self.pairs as f64
    }

    /// Fraction of same-group pairs closing on one fault (NaN if none).
    pub fn group_rate(&self) -> f64 {
        self.group_redundant as f64 / self.group_pairs as f64
    }
}

impl Shard {
    fn new(first_env: usize, n: usize, nu: usize, nf: usize) -> Self {
        let a = n * nu;
        let f = n * nf;
        Shard {
            n,
            first_env,
            ux: vec![0.0; a],
            uy: vec![0.0; a],
            uvx: vec![0.0; a],
            uvy: vec![0.0; a],
            energy_used: vec![0.0; a],
            workload: vec![0.0; a],
            active: vec![true; a],
            speed: vec![0.0; a],
            power: vec![0.0; a],
            fx: vec![0.0; f],
            fy: vec![0.0; f],
            done_t: vec![f32::INFINITY; f],
            done_by: vec![0; f],
            done_step: vec![0; f],
            t: vec![0; n],
            n_done: vec![0; n],
            ret: vec![0.0; n],
            collisions: vec![0; n],
            violations: vec![0; n],
            running: vec![true; n],
            episode: vec![0; n],
            rng: (0..n).map(|_| ChaCha8Rng::seed_from_u64(0)).collect(),
            scratch_egos: vec![Ego::default(); nu],
            scratch_open: vec![[0.0; 2]; nf],
        }
    }

    /// Draws a fresh episode for local env `k` from its own stream.
    fn start_episode(&mut self, ctx: &Ctx, k: usize) {
        let (nu, nf) = (ctx.nu, ctx.nf);
        let sc = &ctx.sc;
        let layout = Layout::draw(sc, &ctx.zones, &mut self.rng[k]);
        for (j, p) in layout.uavs.into_iter().enumerate() {
            let i = k * nu + j;
            self.ux[i] = p[0];
            self.uy[i] = p[1];
            self.uvx[i] = 0.0;
            self.uvy[i] = 0.0;
            self.energy_used[i] = 0.0;
            self.workload[i] = 0.0;
            self.active[i] = true;
            self.speed[i] = 0.0;
            self.power[i] = 0.0;
        }
        for (i, p) in layout.faults.into_iter().enumerate() {
            let f = k * nf + i;
            self.fx[f] = p[0];
            self.fy[f] = p[1];
            self.done_t[f] = f32::INFINITY;
            self.done_by[f] = 0;
            self.done_step[f] = 0;
        }
        self.t[k] = 0;
        self.n_done[k] = 0;
        self.ret[k] = 0.0;
        self.collisions[k] = 0;
        self.violations[k] = 0;
        self.running[k] = true;
    }

    fn step(&mut self, ctx: &Ctx, actions: &[f32], out: &mut Out<'_>, autoreset: bool) {
        let (nu, nf) = (ctx.nu, ctx.nf);
        let sc = &ctx.sc;
        let dt = sc.world.dt_s;
        let l = sc.world.size_m;
        let vmax = sc.uav.v_max_mps;
        let emax = sc.uav.e_max_j;
        let row = nu * OBS_DIM;
        for k in 0..self.n {
            out.finished[k] = None;
            out.terminated[k] = false;
            out.truncated[k] = false;
            if !self.running[k] {
                out.rewards[k] = 0.0;
                continue;
            }
            let base = k * nu;
            let mut penalties = 0u32;
            let ux = &mut self.ux[base..base + nu];
            let uy = &mut self.uy[base..base + nu];
            let uvx = &mut self.uvx[base..base + nu];
            let uvy = &mut self.uvy[base..base + nu];
            let used = &mut self.energy_used[base..base + nu];
            let active = &mut self.active[base..base + nu];
            let speed_out = &mut self.speed[base..base + nu];
            let power_out = &mut self.power[base..base + nu];
            let act = &actions[2 * base..2 * (base + nu)];
            // Motion (1)–(2), zones, energy (3)–(4).
            for j in 0..nu {
                if !active[j] {
                    uvx[j] = 0.0;
                    uvy[j] = 0.0;
                    speed_out[j] = 0.0;
                    power_out[j] = 0.0;
                    continue;
                }
                let (theta, v) = heading_and_speed(act[2 * j], act[2 * j + 1], vmax);
                let f = fly(
                    [ux[j], uy[j]],
                    theta,
                    v,
                    dt,
                    l,
                    &ctx.zones,
                    &ctx.power,
                    emax - used[j],
                );
                if f.blocked {
                    penalties += 1;
                    self.violations[k] += 1;
                }
                if f.exhausted {
                    used[j] = emax;
                    active[j] = false;
                } else {
                    used[j] += f.energy_j;
                }
                ux[j] = f.to[0];
                uy[j] = f.to[1];
                uvx[j] = f.vel[0];
                uvy[j] = f.vel[1];
                speed_out[j] = f.speed;
                power_out[j] = f.power_w;
            }
            let (ux, uy, active) = (&*ux, &*uy, &*active);
            // Collisions between UAVs still flying.
            let coll = count_collisions(ux, uy, active, sc.uav.collision_distance_m);
            penalties += coll;
            self.collisions[k] += coll;
            // Inspection (9b), (9c).
            let t_end = (self.t[k] + 1) as f32 * dt;
            let fbase = k * nf;
            let step_no = self.t[k] + 1;
            let (done_by, done_step) = (&mut self.done_by, &mut self.done_step);
            let newly = assign_inspections(
                sc,
                ux,
                uy,
                active,
                &mut self.workload[base..base + nu],
                &self.fx[fbase..fbase + nf],
                &self.fy[fbase..fbase + nf],
                &mut self.done_t[fbase..fbase + nf],
                t_end,
                |f, j| {
                    done_by[fbase + f] = j as u8;
                    done_step[fbase + f] = step_no;
                },
            );
            self.n_done[k] += newly as u32;
            self.t[k] += 1;
            let uninspected = nf - self.n_done[k] as usize;
            let r = step_reward(&sc.reward, uninspected, nf, dt, newly, penalties);
            self.ret[k] += r;
            out.rewards[k] = r;
            let any_active = active.iter().any(|&a| a);
            let terminated = uninspected == 0 || !any_active;
            let truncated = !terminated && self.t[k] >= sc.world.episode_steps;
            out.terminated[k] = terminated;
            out.truncated[k] = truncated;
            if terminated || truncated {
                out.finished[k] = Some(self.metrics(ctx, k));
                self.episode[k] += 1;
                if autoreset {
                    self.start_episode(ctx, k);
                } else {
                    self.running[k] = false;
                }
            }
            self.write_obs(ctx, k, &mut out.obs[k * row..(k + 1) * row]);
        }
    }

    fn metrics(&self, ctx: &Ctx, k: usize) -> EpisodeMetrics {
        let (nu, nf) = (ctx.nu, ctx.nf);
        let horizon = ctx.sc.episode_s();
        let delays: f32 = self.done_t[k * nf..(k + 1) * nf]
            .iter()
            .map(|&t| t.min(horizon))
            .sum();
        EpisodeMetrics {
            coverage_rate: coverage_rate(self.n_done[k] as usize, nf),
            mean_inspection_delay_s: delays / nf as f32,
            energy_j: self.energy_used[k * nu..(k + 1) * nu].iter().sum(),
            collisions: self.collisions[k],
            zone_violations: self.violations[k],
            episode_return: self.ret[k],
            steps: self.t[k],
            inspected: self.n_done[k],
        }
    }

    fn write_obs(&mut self, ctx: &Ctx, k: usize, out: &mut [f32]) {
        let (nu, nf) = (ctx.nu, ctx.nf);
        let emax = ctx.sc.uav.e_max_j;
        // The swarm and the uninspected faults, gathered into the shard's
        // scratch buffers (sized once) for the runtime's swarm encoder.
        let egos = &mut self.scratch_egos;
        for (j, ego) in egos.iter_mut().enumerate() {
            let i = k * nu + j;
            *ego = Ego {
                pos: [self.ux[i], self.uy[i]],
                vel: [self.uvx[i], self.uvy[i]],
                energy_frac: remaining_energy_frac(self.energy_used[i], emax),
            };
        }
        let open = &mut self.scratch_open;
        let mut n_open = 0;
        let fx = &self.fx[k * nf..(k + 1) * nf];
        let fy = &self.fy[k * nf..(k + 1) * nf];
        for (i, t) in self.done_t[k * nf..(k + 1) * nf].iter().enumerate() {
            open[n_open] = [fx[i], fy[i]];
            n_open += usize::from(!t.is_finite());
        }
        let flying = &self.active[k * nu..(k + 1) * nu];
        ctx.encoder
            .encode_swarm(egos, flying, &open[..n_open], &ctx.zones, out)
            .expect("observation buffer sized N_u · OBS_DIM");
    }

    fn write_state(&self, ctx: &Ctx, k: usize, out: &mut [f32]) {
        let (nu, nf) = (ctx.nu, ctx.nf);
        let sc = &ctx.sc;
        let inv_l = 1.0 / sc.world.size_m;
        let inv_v = 1.0 / sc.uav.v_max_mps;
        let mut w = 0;
        for j in 0..nu {
            let i = k * nu + j;
            let vals = [
                2.0 * self.ux[i] * inv_l - 1.0,
                2.0 * self.uy[i] * inv_l - 1.0,
                self.uvx[i] * inv_v,
                self.uvy[i] * inv_v,
                2.0 * remaining_energy_frac(self.energy_used[i], sc.uav.e_max_j) - 1.0,
                if self.active[i] { 1.0 } else { -1.0 },
            ];
            out[w..w + 6].copy_from_slice(&vals);
            w += 6;
        }
        for f in k * nf..(k + 1) * nf {
            out[w] = 2.0 * self.fx[f] * inv_l - 1.0;
            out[w + 1] = 2.0 * self.fy[f] * inv_l - 1.0;
            out[w + 2] = if self.done_t[f].is_finite() {
                1.0
            } else {
                -1.0
            };
            w += 3;
        }
        out[w] = 2.0 * self.t[k] as f32 / sc.world.episode_steps as f32 - 1.0;
    }
}

/// Remaining energy as a fraction of `E_max`, as UAVs observe it.
#[inline]
pub fn remaining_energy_frac(used_j: f32, e_max_j: f32) -> f32 {
    1.0 - used_j / e_max_j
}

/// A uniformly random point of the area outside every zone (inflated by
/// [`SPAWN_ZONE_MARGIN_M`]) and at least `sep` from each of `others`.
/// Rejection sampling, bounded: if the bound is hit the separation is
/// dropped, and as a last resort the first free point of a 1 m grid is used.
fn sample_free_point(
    rng: &mut ChaCha8Rng,
    size: f32,
    zones: &[Rect],
    others: &[Vec2],
    sep: f32,
) -> Vec2 {
    let free = |p: Vec2| {
        zones
            .iter()
            .all(|z| !z.inflate(SPAWN_ZONE_MARGIN_M).contains(p))
    };
    let sep2 = sep * sep;
    let far = |p: Vec2| {
        others.iter().all(|o| {
            let dx = p[0] - o[0];
            let dy = p[1] - o[1];
            dx * dx + dy * dy >= sep2
        })
    };
    let mut fallback = None;
    for _ in 0..10_000 {
        let p = [rng.gen_range(0.0..=size), rng.gen_range(0.0..=size)];
        if free(p) {
            if far(p) {
                return p;
            }
            fallback.get_or_insert(p);
        }
    }
    if let Some(p) = fallback {
        return p;
    }
    let n = size.max(1.0) as u32;
    for gx in 0..=n {
        for gy in 0..=n {
            let p = [gx as f32, gy as f32];
            if free(p) {
                return p;
            }
        }
    }
    [0.0, 0.0]
}
