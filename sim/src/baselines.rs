//! Policies that are not learned, the evaluation loop they share with the
//! learned ones, and the lower bound on inspection delay.
//!
//! - [`RandomPolicy`]: uniform actions.
//! - [`GreedyPolicy`]: full information; each UAV flies (around zones) to
//!   the nearest fault no other UAV has claimed.
//! - [`LocalGreedyPolicy`]: decentralised; each UAV reads only its own
//!   observation (the runtime's layout), the information a learned policy
//!   has: the fair reference for learned policies.
//! - [`OptimalPolicy`]: for up to [`OPTIMAL_MAX_UAVS`] UAVs ×
//!   [`OPTIMAL_MAX_FAULTS`] faults, the exact minimum of total inspection delay
//!   over all assignments and visiting orders of a relaxed model
//!   ([`delay_lower_bound`]), then flies that plan.

use crate::env::{EnvView, EpisodeMetrics, VecEnv, ACTION_DIM};
use crate::navigation::Navigator;
use crate::scenario::Scenario;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use swarmpilot_runtime::geom::dist;
use swarmpilot_runtime::{GroupLabel, Vec2};

/// A policy for every agent of one env at a time, with full access to the
/// env's state (learned policies only read the observations).
pub trait Policy {
    /// Short name, as on the command line.
    fn name(&self) -> &str;
    /// Called when env `e` starts an episode, before its first action.
    fn begin_episode(&mut self, _e: usize, _view: &EnvView<'_>, _obs: &[f32]) {}
    /// Writes the actions of env `e`'s agents, `[N_u, 2]`, into `out`; `obs`
    /// holds the env's observations `[N_u, OBS_DIM]`.
    fn act(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32], out: &mut [f32]);
    /// How this policy's group labels were obtained so far, as `(source,
    /// episodes)` (`heuristic`, `llm`, `fallback`, …); empty for policies
    /// that read no groups.
    fn grouping_sources(&self) -> Vec<(String, u64)> {
        Vec::new()
    }
    /// The group labels env `e`'s UAVs read in its current episode (one per
    /// UAV); empty for policies that read no groups.
    fn group_labels(&self, _e: usize) -> Vec<GroupLabel> {
        Vec::new()
    }
    /// Whether this policy reads observations with fault claims
    /// ([`VecEnv::set_fault_claims`]): a learned policy says what it was
    /// trained on; [`evaluate`] encodes accordingly. Planners read the
    /// paper's layout (local-greedy's target rule is the claim rule, so it
    /// flies the same either way).
    fn fault_claims(&self) -> bool {
        false
    }
}

/// Uniform random actions: `σ¹ ~ U[−1, 1]`, `σ² ~ U[0, 1]`.
#[derive(Debug)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    /// A random policy drawing from ChaCha8 seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(u64::MAX); // distinct from the env streams
        RandomPolicy { rng }
    }
}

impl Policy for RandomPolicy {
    fn name(&self) -> &str {
        "random"
    }
    fn act(&mut self, _e: usize, _view: &EnvView<'_>, _obs: &[f32], out: &mut [f32]) {
        for a in out.chunks_exact_mut(ACTION_DIM) {
            a[0] = self.rng.gen_range(-1.0..=1.0);
            a[1] = self.rng.gen_range(0.0..=1.0);
        }
    }
}

/// Another policy's actions, each value moved by a uniform draw from
/// `[−eps, eps]` and clamped back into its range: a probe of how sensitive
/// the closed loop is. Two policies whose actions differ by less than a
/// sensible `eps` cannot be told apart by their metrics any better than a
/// policy and its jittered self can. The draws are a pure function of
/// `(seed, env, episode, step)`, so runs repeat bit for bit.
pub struct JitteredPolicy<P> {
    inner: P,
    eps: f32,
    seed: u64,
    name: String,
}

impl<P: Policy> JitteredPolicy<P> {
    /// `inner` with its actions jittered by up to `eps` (negative or NaN
    /// `eps` act as 0).
    pub fn new(inner: P, eps: f32, seed: u64) -> Self {
        let eps = if eps > 0.0 { eps } else { 0.0 };
        let name = format!("{} (action jitter {eps})", inner.name());
        JitteredPolicy {
            inner,
            eps,
            seed,
            name,
        }
    }
}

impl<P: Policy> Policy for JitteredPolicy<P> {
    fn name(&self) -> &str {
        &self.name
    }

    fn begin_episode(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32]) {
        self.inner.begin_episode(e, view, obs);
    }

    fn grouping_sources(&self) -> Vec<(String, u64)> {
        self.inner.grouping_sources()
    }

    fn group_labels(&self, e: usize) -> Vec<GroupLabel> {
        self.inner.group_labels(e)
    }

    fn fault_claims(&self) -> bool {
        self.inner.fault_claims()
    }

    fn act(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32], out: &mut [f32]) {
        self.inner.act(e, view, obs, out);
        if self.eps == 0.0 {
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x6a09_e667_f3bc_c908);
        rng.set_stream(((e as u64) << 32) ^ (view.episode << 20) ^ u64::from(view.t));
        for a in out.chunks_exact_mut(ACTION_DIM) {
            a[0] = (a[0] + rng.gen_range(-self.eps..=self.eps)).clamp(-1.0, 1.0);
            a[1] = (a[1] + rng.gen_range(-self.eps..=self.eps)).clamp(0.0, 1.0);
        }
    }
}

/// Another policy behind the runtime's safety filter
/// ([`swarmpilot_runtime::safety::safe_velocity`]), as the bridge flies it:
/// each active UAV's wanted velocity is checked against the other active
/// UAVs (those before it in index order with the velocity the filter gave
/// them this step, the rest with their last velocity), the restricted zones
/// and the area, and replaced by the nearest safe one. `swarmpilot eval
/// --safety` measures its cost in delay and its effect on collisions and
/// zone entries on the same episodes.
pub struct SafePolicy<P> {
    inner: P,
    name: String,
    /// Decisions taken (active UAV-steps).
    pub decisions: u64,
    /// Decisions where the velocity was changed only to stay in the area.
    pub kept_in: u64,
    /// Decisions where the filter changed the velocity (separation, zones).
    pub changed: u64,
    /// Decisions where no candidate was safe.
    pub best_effort: u64,
}

impl<P: Policy> SafePolicy<P> {
    /// `inner` behind the filter.
    pub fn new(inner: P) -> Self {
        let name = format!("{} (safety filter)", inner.name());
        SafePolicy {
            inner,
            name,
            decisions: 0,
            kept_in: 0,
            changed: 0,
            best_effort: 0,
        }
    }
}

/// The safety filter's settings for a scenario, the same in `swarmpilot
/// eval --safety` and in the bridge: twice the collision distance apart,
/// one control step ahead, 0.5 m off the zones.
pub fn safety_config(sc: &Scenario) -> swarmpilot_runtime::safety::SafetyConfig {
    swarmpilot_runtime::safety::SafetyConfig {
        min_separation_m: 2.0 * sc.uav.collision_distance_m,
        horizon_s: sc.world.dt_s,
        area_m: sc.world.size_m,
        zone_margin_m: 0.5,
        v_max_mps: sc.uav.v_max_mps,
    }
}

impl<P: Policy> Policy for SafePolicy<P> {
    fn name(&self) -> &str {
        &self.name
    }

    fn begin_episode(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32]) {
        self.inner.begin_episode(e, view, obs);
    }

    fn grouping_sources(&self) -> Vec<(String, u64)> {
        self.inner.grouping_sources()
    }

    fn group_labels(&self, e: usize) -> Vec<GroupLabel> {
        self.inner.group_labels(e)
    }

    fn fault_claims(&self) -> bool {
        self.inner.fault_claims()
    }

    fn act(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32], out: &mut [f32]) {
        use swarmpilot_runtime::safety::{safe_velocity, Traffic, Verdict};
        self.inner.act(e, view, obs, out);
        let sc = view.scenario;
        let cfg = safety_config(sc);
        let v_max = sc.uav.v_max_mps;
        let n = sc.n_uavs;
        let mut planned = [[0.0f32; 2]; crate::scenario::MAX_UAVS];
        for (j, p) in planned.iter_mut().enumerate().take(n) {
            let (th, v) = crate::physics::heading_and_speed(out[2 * j], out[2 * j + 1], v_max);
            *p = [v * th.cos(), v * th.sin()];
        }
        let mut others = [Traffic::default(); crate::scenario::MAX_UAVS];
        for j in 0..n {
            if !view.uav_active(j) {
                continue;
            }
            let mut k = 0;
            for m in (0..n).filter(|&m| m != j && view.uav_active(m)) {
                others[k] = Traffic {
                    pos: view.uav_pos(m),
                    vel: if m < j { planned[m] } else { view.uav_vel(m) },
                };
                k += 1;
            }
            let (v, verdict) =
                safe_velocity(&cfg, view.uav_pos(j), planned[j], &others[..k], view.zones);
            self.decisions += 1;
            match verdict {
                Verdict::Kept => continue,
                Verdict::KeptIn => self.kept_in += 1,
                Verdict::Changed | Verdict::BestEffort => self.changed += 1,
            }
            self.best_effort += u64::from(verdict == Verdict::BestEffort);
            planned[j] = v;
            let a = crate::physics::velocity_fraction_action([v[0] / v_max, v[1] / v_max]);
            out[2 * j..2 * j + 2].copy_from_slice(&a);
        }
    }
}

impl Policy for Box<dyn Policy> {
    fn name(&self) -> &str {
        self.as_ref().name()
    }
    fn begin_episode(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32]) {
        self.as_mut().begin_episode(e, view, obs)
    }
    fn act(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32], out: &mut [f32]) {
        self.as_mut().act(e, view, obs, out)
    }
    fn grouping_sources(&self) -> Vec<(String, u64)> {
        self.as_ref().grouping_sources()
    }
    fn group_labels(&self, e: usize) -> Vec<GroupLabel> {
        self.as_ref().group_labels(e)
    }
    fn fault_claims(&self) -> bool {
        self.as_ref().fault_claims()
    }
}

/// The action that flies from `from` towards `waypoint` at up to `v_max`,
/// without overshooting it within one step.
pub fn fly_towards(from: Vec2, waypoint: Vec2, v_max: f32, dt: f32) -> [f32; 2] {
    let dx = waypoint[0] - from[0];
    let dy = waypoint[1] - from[1];
    let d = (dx * dx + dy * dy).sqrt();
    if d < 1e-6 {
        return [0.0, 0.0];
    }
    let mut theta = dy.atan2(dx);
    if theta < 0.0 {
        theta += 2.0 * core::f32::consts::PI;
    }
    let sigma1 = (theta / core::f32::consts::PI - 1.0).clamp(-1.0, 1.0);
    let sigma2 = (d / (v_max * dt)).min(1.0);
    [sigma1, sigma2]
}

/// Greedy full-information planner: at every step, the (UAV, fault) pair
/// with the shortest path around zones is matched, then the next shortest
/// among the rest, and so on (so no two UAVs chase the same fault); each
/// UAV flies towards its fault at `v_max`. Unmatched UAVs hover.
#[derive(Debug, Default)]
pub struct GreedyPolicy {
    nav: Option<Navigator>,
    pairs: Vec<(f32, usize, usize, Vec2)>,
}

impl GreedyPolicy {
    /// A greedy planner.
    pub fn new() -> Self {
        Self::default()
    }
}

impl Policy for GreedyPolicy {
    fn name(&self) -> &str {
        "greedy"
    }

    fn act(&mut self, _e: usize, view: &EnvView<'_>, _obs: &[f32], out: &mut [f32]) {
        let sc = view.scenario;
        let nav = self
            .nav
            .get_or_insert_with(|| Navigator::new(view.zones, sc.world.size_m));
        self.pairs.clear();
        for j in 0..sc.n_uavs {
            if !view.uav_active(j) {
                continue;
            }
            for i in 0..sc.n_faults {
                if !view.fault_done(i) {
                    let (len, wp) = nav.route(view.uav_pos(j), view.fault_pos(i));
                    self.pairs.push((len, j, i, wp));
                }
            }
        }
        self.pairs
            .sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        out.fill(0.0);
        let mut uav_taken = [false; crate::scenario::MAX_UAVS];
        let mut fault_taken = vec![false; sc.n_faults];
        for &(_, j, i, wp) in &self.pairs {
            if uav_taken[j] || fault_taken[i] {
                continue;
            }
            uav_taken[j] = true;
            fault_taken[i] = true;
            let a = fly_towards(view.uav_pos(j), wp, sc.uav.v_max_mps, sc.world.dt_s);
            out[2 * j..2 * j + 2].copy_from_slice(&a);
        }
    }
}

/// The decentralised planner: each UAV acts on its own observation only
/// (the runtime's layout: its position and velocity, its observed
/// neighbours, open faults and zones), as a learned policy does.
///
/// - **Target:** the nearest observed open fault that no observed
///   neighbour is closer to (so two UAVs that see each other split the
///   faults they both see); the UAV flies straight at it.
/// - **Search:** with no such fault, it sweeps the area: it flies to the
///   nearest centre of a grid of cells (side `r·√2` for the observation
///   radius `r`, so a UAV at a cell's centre observes the whole cell) that
///   it has not yet come within `r/2` of; the grid is remembered per UAV,
///   from its own positions only. When every cell is visited the memory is
///   cleared.
/// - **Zones:** if the step would end inside the nearest observed zone's
///   half-plane (closer than `v_max·Δt + 1 m` and heading into it), the
///   heading is turned along the zone's edge, to the side of the target.
///
/// [`LocalGreedyPolicy::memoryless`] is the same planner without the
/// visited cells (it forgets them each step, so with no target it flies to
/// the nearest cell centre it is not at), so the value of memory is
/// measured on the planner as on the learned actor.
#[derive(Debug)]
pub struct LocalGreedyPolicy {
    /// Per env, per UAV: which search cells it has visited.
    visited: Vec<Vec<Vec<bool>>>,
    /// Whether the visited cells are kept from step to step.
    memory: bool,
}

impl Default for LocalGreedyPolicy {
    fn default() -> Self {
        Self::new()
    }
}

impl LocalGreedyPolicy {
    /// A decentralised greedy planner.
    pub fn new() -> Self {
        LocalGreedyPolicy {
            visited: Vec::new(),
            memory: true,
        }
    }

    /// The planner without search memory: each step it forgets the cells it
    /// visited, so with no target it flies to the nearest cell centre it is
    /// not already at.
    pub fn memoryless() -> Self {
        LocalGreedyPolicy {
            visited: Vec::new(),
            memory: false,
        }
    }

    /// The action of one UAV from its observation alone; `visited` is its
    /// search memory (`cells × cells`, row-major).
    pub fn act_one(
        scale: &swarmpilot_runtime::ObsScale,
        dt: f32,
        obs: &[f32; swarmpilot_runtime::OBS_DIM],
        visited: &mut Vec<bool>,
    ) -> [f32; 2] {
        use swarmpilot_runtime::obs::{
            FAULTS_AT, FAULT_SLOT, K_FAULTS, K_NEIGHBOURS, NEIGHBOURS_AT, NEIGHBOUR_SLOT, ZONES_AT,
        };
        let l = scale.area_m;
        let r = scale.obs_radius_m;
        let pos = [(obs[0] + 1.0) * 0.5 * l, (obs[1] + 1.0) * 0.5 * l];
        let neighbours: Vec<Vec2> = (0..K_NEIGHBOURS)
            .filter_map(|k| {
                let s = NEIGHBOURS_AT + k * NEIGHBOUR_SLOT;
                (obs[s] > 0.5).then(|| {
                    [
                        obs[s + 1] * scale.comm_range_m,
                        obs[s + 2] * scale.comm_range_m,
                    ]
                })
            })
            .collect();
        // Fault slots are sorted nearest first: the first one no neighbour
        // is closer to.
        let target = (0..K_FAULTS)
            .filter_map(|k| {
                let s = FAULTS_AT + k * FAULT_SLOT;
                (obs[s] > 0.5).then(|| [obs[s + 1] * r, obs[s + 2] * r])
            })
            .find(|f| {
                let mine = f[0] * f[0] + f[1] * f[1];
                neighbours.iter().all(|n| {
                    let (dx, dy) = (f[0] - n[0], f[1] - n[1]);
                    dx * dx + dy * dy >= mine
                })
            })
            .map(|f| [pos[0] + f[0], pos[1] + f[1]]);
        let cell = (r * core::f32::consts::SQRT_2).max(1.0);
        let cells = ((l / cell).ceil() as usize).clamp(1, 64);
        if visited.len() != cells * cells {
            *visited = vec![false; cells * cells];
        }
        let side = l / cells as f32;
        let centre = |c: usize| {
            [
                (c % cells) as f32 * side + 0.5 * side,
                (c / cells) as f32 * side + 0.5 * side,
            ]
        };
        for (c, v) in visited.iter_mut().enumerate() {
            if dist(pos, centre(c)) <= 0.5 * r {
                *v = true;
            }
        }
        if visited.iter().all(|&v| v) {
            visited.fill(false);
        }
        let goal = target.unwrap_or_else(|| {
            (0..cells * cells)
                .filter(|&c| !visited[c])
                .map(|c| (dist(pos, centre(c)), c))
                .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
                .map(|(_, c)| centre(c))
                .unwrap_or(pos)
        });
        let v_max = scale.v_max_mps;
        let mut a = fly_towards(pos, goal, v_max, dt);
        // The nearest observed zone: its nearest point's offset.
        if obs[ZONES_AT] > 0.5 && a[1] > 0.0 {
            let z = [obs[ZONES_AT + 1] * r, obs[ZONES_AT + 2] * r];
            let dz = (z[0] * z[0] + z[1] * z[1]).sqrt();
            let theta = (a[0] + 1.0) * core::f32::consts::PI;
            let (hx, hy) = (theta.cos(), theta.sin());
            if dz < v_max * dt + 1.0 && dz > 1e-6 && hx * z[0] + hy * z[1] > 0.0 {
                // Slide along the edge (perpendicular to the offset), on the
                // side of the goal.
                let (nx, ny) = (z[0] / dz, z[1] / dz);
                let (mut tx, mut ty) = (-ny, nx);
                let (gx, gy) = (goal[0] - pos[0], goal[1] - pos[1]);
                if tx * gx + ty * gy < 0.0 {
                    tx = -tx;
                    ty = -ty;
                }
                a = fly_towards(
                    pos,
                    [pos[0] + tx * v_max * dt, pos[1] + ty * v_max * dt],
                    v_max,
                    dt,
                );
            }
        }
        a
    }
}

impl Policy for LocalGreedyPolicy {
    fn name(&self) -> &str {
        if self.memory {
            "local-greedy"
        } else {
            "local-greedy-memoryless"
        }
    }

    fn begin_episode(&mut self, e: usize, view: &EnvView<'_>, _obs: &[f32]) {
        if self.visited.len() <= e {
            self.visited.resize(e + 1, Vec::new());
        }
        self.visited[e] = vec![Vec::new(); view.scenario.n_uavs];
    }

    fn act(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32], out: &mut [f32]) {
        let sc = view.scenario;
        let scale = sc.obs_scale();
        if self.visited.len() <= e {
            self.visited.resize(e + 1, Vec::new());
        }
        let mem = &mut self.visited[e];
        mem.resize(sc.n_uavs, Vec::new());
        for (j, o) in obs
            .chunks_exact(swarmpilot_runtime::OBS_DIM)
            .enumerate()
            .take(sc.n_uavs)
        {
            let o: &[f32; swarmpilot_runtime::OBS_DIM] = o.try_into().expect("OBS_DIM chunk");
            if !self.memory {
                mem[j].fill(false);
            }
            let a = Self::act_one(&scale, sc.world.dt_s, o, &mut mem[j]);
            out[2 * j..2 * j + 2].copy_from_slice(&a);
        }
    }
}

/// Largest swarm [`delay_lower_bound`] accepts.
pub const OPTIMAL_MAX_UAVS: usize = 3;
/// Largest fault count [`delay_lower_bound`] accepts.
pub const OPTIMAL_MAX_FAULTS: usize = 8;

/// The optimum of the relaxed problem: the lower bound and the plan that
/// attains it.
#[derive(Clone, Debug, PartialEq)]
pub struct DelayBound {
    /// Lower bound on the mean inspection delay any policy can reach in this
    /// episode (s).
    pub mean_delay_s: f32,
    /// Per UAV, the faults in the order the optimum visits them.
    pub routes: Vec<Vec<usize>>,
}

/// Exact minimum of the total inspection delay over all assignments of
/// faults to UAVs and all visiting orders, in a relaxation of the simulator
/// that makes it a lower bound on what any policy achieves from this initial
/// state:
///
/// - UAVs fly straight at `v_max`, through zones (the documented
///   approximation for zones) and ignoring energy and the workload cap;
/// - a fault counts as reached once the UAV is within the sensing range: the
///   first leg is `max(0, |p₀ − f| − r_s)`, later legs `max(0, |f − g| − 2·r_s)`;
/// - inspections complete at step ends (`t ≥ Δt`, multiples of `Δt`), plus
///   the upload time at the best possible rate (LoS, straight above), queued
///   when one UAV finishes several faults in one step;
/// - a fault not reached before `T·Δt` counts `T·Δt`, as in the metric.
///
/// Visiting orders are enumerated per UAV and subset (branch and bound over
/// at most 8! orders), then faults are split among UAVs by dynamic
/// programming over fault subsets. `None` when the instance exceeds
/// [`OPTIMAL_MAX_UAVS`] × [`OPTIMAL_MAX_FAULTS`].
pub fn delay_lower_bound(view: &EnvView<'_>) -> Option<DelayBound> {
    let sc = view.scenario;
    let (nu, nf) = (sc.n_uavs, sc.n_faults);
    if nu > OPTIMAL_MAX_UAVS || nf > OPTIMAL_MAX_FAULTS {
        return None;
    }
    let horizon = sc.episode_s();
    let dt = sc.world.dt_s;
    let vmax = sc.uav.v_max_mps;
    let rs = sc.uav.sensing_range_m;
    let best_rate =
        crate::physics::link_rate_bps([0.0, 0.0], [0.0, 0.0], sc.world.altitude_m, &[], &sc.radio);
    let tau = crate::physics::inspection_time_s(sc.inspection.data_bits, best_rate);
    let faults: Vec<Vec2> = (0..nf).map(|i| view.fault_pos(i)).collect();
    let full = (1usize << nf) - 1;
    // Faults already inspected keep their completion time.
    let mut fixed = 0.0f32;
    let mut open = 0usize;
    for i in 0..nf {
        match view.fault_done_time_s(i) {
            Some(t) => fixed += t.min(horizon),
            None => open |= 1 << i,
        }
    }
    let step_ceil = |t: f32| ((t / dt - 1e-4).ceil().max(1.0)) * dt;
    // best[u][S]: minimal Σ completion of visiting exactly S with UAV u,
    // every completion before the horizon; route[u][S] its order.
    let mut best = vec![vec![f32::INFINITY; full + 1]; nu];
    let mut route: Vec<Vec<Vec<u8>>> = vec![vec![Vec::new(); full + 1]; nu];
    for u in 0..nu {
        best[u][0] = 0.0;
        if !view.uav_active(u) {
            continue;
        }
        let p0 = view.uav_pos(u);
        let t0 = view.t as f32 * dt;
        let mut stack: Vec<u8> = Vec::with_capacity(nf);
        let ctx = Dfs {
            faults: &faults,
            open,
            p0,
            rs,
            vmax,
            tau,
            horizon,
            step_ceil: &step_ceil,
        };
        dfs(
            0,
            None,
            t0,
            0.0,
            0.0,
            &ctx,
            &mut best[u],
            &mut route[u],
            &mut stack,
        );
    }
    let (served, routes) = split_among_uavs(&best, &route, open, full, horizon);
    Some(DelayBound {
        mean_delay_s: (fixed + served) / nf as f32,
        routes,
    })
}

/// The state of [`delay_lower_bound`]'s route search for one UAV.
struct Dfs<'a> {
    faults: &'a [Vec2],
    open: usize,
    p0: Vec2,
    rs: f32,
    vmax: f32,
    tau: f32,
    horizon: f32,
    step_ceil: &'a dyn Fn(f32) -> f32,
}

/// Every visiting order of the open faults from `at` (the UAV's start when
/// `None`) at time `t`, recording per subset the least total completion
/// time and its order (branch and bound: orders past the horizon stop).
#[allow(clippy::too_many_arguments)]
fn dfs(
    mask: usize,
    at: Option<usize>,
    t: f32,
    queue: f32,
    cost: f32,
    ctx: &Dfs<'_>,
    best: &mut [f32],
    route: &mut [Vec<u8>],
    stack: &mut Vec<u8>,
) {
    for f in 0..ctx.faults.len() {
        if mask & (1 << f) != 0 || ctx.open & (1 << f) == 0 {
            continue;
        }
        let (from, slack) = match at {
            None => (ctx.p0, ctx.rs),
            Some(l) => (ctx.faults[l], 2.0 * ctx.rs),
        };
        let leg = (dist(from, ctx.faults[f]) - slack).max(0.0) / ctx.vmax;
        let t_new = (ctx.step_ceil)(t + leg);
        let q = if at.is_some() && t_new <= t {
            queue + ctx.tau
        } else {
            ctx.tau
        };
        let c = t_new + q;
        if c >= ctx.horizon {
            continue;
        }
        let m = mask | (1 << f);
        let total = cost + c;
        stack.push(f as u8);
        if total < best[m] {
            best[m] = total;
            route[m] = stack.clone();
        }
        dfs(m, Some(f), t_new, q, total, ctx, best, route, stack);
        stack.pop();
    }
}

/// Splits the open faults among the UAVs by dynamic programming over
/// fault subsets: `best[u][S]` is UAV `u`'s least total completion of
/// exactly `S` (`route[u][S]` its order), and a fault no UAV serves counts
/// the horizon; `full` is the set of every fault. Returns the least total
/// over the open faults and each UAV's route.
fn split_among_uavs(
    best: &[Vec<f32>],
    route: &[Vec<Vec<u8>>],
    open: usize,
    full: usize,
    horizon: f32,
) -> (f32, Vec<Vec<usize>>) {
    let nu = best.len();
    // h[S]: the best way to serve the open faults in S with UAVs 0..u; the
    // rest of S counts the horizon.
    let mut h: Vec<f32> = (0..=full)
        .map(|s| (s as u32).count_ones() as f32 * horizon)
        .collect();
    let mut choice = vec![vec![0usize; full + 1]; nu];
    for u in 0..nu {
        let mut next = h.clone();
        for s in 0..=full {
            if s & !open != 0 {
                continue;
            }
            // Enumerate the subsets a of s.
            let mut a = s;
            loop {
                let v = best[u][a] + h[s & !a];
                if v < next[s] {
                    next[s] = v;
                    choice[u][s] = a;
                }
                if a == 0 {
                    break;
                }
                a = (a - 1) & s;
            }
        }
        h = next;
    }
    let mut routes = vec![Vec::new(); nu];
    let mut s = open;
    for u in (0..nu).rev() {
        let a = choice[u][s];
        routes[u] = route[u][a].iter().map(|&f| f as usize).collect();
        s &= !a;
    }
    (h[open], routes)
}

/// Flies the plan of [`delay_lower_bound`] computed at the start of each
/// episode: each UAV visits its faults in the planned order, around zones,
/// skipping those already inspected, then hovers.
#[derive(Debug, Default)]
pub struct OptimalPolicy {
    nav: Option<Navigator>,
    plans: std::collections::HashMap<usize, DelayBound>,
}

/// Why a policy cannot run on a scenario.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PolicyError(pub String);

impl OptimalPolicy {
    /// An optimal planner; errors if the scenario is too large for it.
    pub fn new(sc: &Scenario) -> Result<Self, PolicyError> {
        if sc.n_uavs > OPTIMAL_MAX_UAVS || sc.n_faults > OPTIMAL_MAX_FAULTS {
            return Err(PolicyError(format!(
                "policy `optimal` supports at most {OPTIMAL_MAX_UAVS} UAVs × {OPTIMAL_MAX_FAULTS} faults; scenario `{}` has {} × {}",
                sc.name, sc.n_uavs, sc.n_faults
            )));
        }
        Ok(Self::default())
    }

    /// The plan (and lower bound) of env `e`'s current episode.
    pub fn plan(&self, e: usize) -> Option<&DelayBound> {
        self.plans.get(&e)
    }
}

impl Policy for OptimalPolicy {
    fn name(&self) -> &str {
        "optimal"
    }

    fn begin_episode(&mut self, e: usize, view: &EnvView<'_>, _obs: &[f32]) {
        if let Some(b) = delay_lower_bound(view) {
            self.plans.insert(e, b);
        }
    }

    fn act(&mut self, e: usize, view: &EnvView<'_>, _obs: &[f32], out: &mut [f32]) {
        let sc = view.scenario;
        let nav = self
            .nav
            .get_or_insert_with(|| Navigator::new(view.zones, sc.world.size_m));
        out.fill(0.0);
        let Some(plan) = self.plans.get(&e) else {
            return;
        };
        for (j, r) in plan.routes.iter().enumerate() {
            if let Some(&f) = r.iter().find(|&&f| !view.fault_done(f)) {
                let (_, wp) = nav.route(view.uav_pos(j), view.fault_pos(f));
                let a = fly_towards(view.uav_pos(j), wp, sc.uav.v_max_mps, sc.world.dt_s);
                out[2 * j..2 * j + 2].copy_from_slice(&a);
            }
        }
    }
}

/// One record of an evaluation trace.
#[derive(Debug)]
pub enum TraceEvent<'a> {
    /// Env `e` started its episode (before the first step).
    Start {
        /// Episode index.
        episode: usize,
        /// Its state.
        view: EnvView<'a>,
        /// The policy's group labels for the episode
        /// ([`Policy::group_labels`]; empty without groups).
        groups: Vec<GroupLabel>,
    },
    /// Env `e` completed step `view.t`.
    Step {
        /// Episode index.
        episode: usize,
        /// Its state after the step.
        view: EnvView<'a>,
    },
}

/// The result of [`evaluate`]: one metrics record per episode, in episode
/// order.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// Per-episode metrics.
    pub episodes: Vec<EpisodeMetrics>,
}

/// Runs `episodes` episodes of `scenario` under `policy`; episode `k` is the
/// env drawn from `seed`, stream `k` (so it does not depend on how many
/// episodes run). `trace` sees every episode's start and every step.
pub fn evaluate(
    scenario: &Scenario,
    policy: &mut dyn Policy,
    episodes: usize,
    seed: u64,
    mut trace: Option<&mut dyn FnMut(TraceEvent<'_>)>,
) -> Result<Evaluation, crate::env::EnvError> {
    let mut env = VecEnv::new(scenario, episodes, 1)?;
    env.set_autoreset(false);
    env.set_fault_claims(policy.fault_claims());
    env.reset(seed);
    let nu = scenario.n_uavs;
    let row = nu * swarmpilot_runtime::OBS_DIM;
    for e in 0..episodes {
        let view = env.view(e);
        policy.begin_episode(e, &view, &env.observations()[e * row..(e + 1) * row]);
        if let Some(t) = trace.as_mut() {
            t(TraceEvent::Start {
                episode: e,
                view,
                groups: policy.group_labels(e),
            });
        }
    }
    let mut actions = vec![0.0f32; episodes * nu * ACTION_DIM];
    let mut results: Vec<Option<EpisodeMetrics>> = vec![None; episodes];
    let mut left = episodes;
    while left > 0 {
        for e in 0..episodes {
            if results[e].is_none() {
                let view = env.view(e);
                let obs = &env.observations()[e * row..(e + 1) * row];
                policy.act(e, &view, obs, &mut actions[e * nu * 2..(e + 1) * nu * 2]);
            }
        }
        let step = env.step(&actions)?;
        let finished: Vec<(usize, EpisodeMetrics)> = step
            .finished
            .iter()
            .enumerate()
            .filter_map(|(e, m)| m.map(|m| (e, m)))
            .collect();
        if let Some(t) = trace.as_mut() {
            for (e, r) in results.iter().enumerate() {
                if r.is_none() {
                    t(TraceEvent::Step {
                        episode: e,
                        view: env.view(e),
                    });
                }
            }
        }
        for (e, m) in finished {
            results[e] = Some(m);
            left -= 1;
        }
    }
    Ok(Evaluation {
        episodes: results.into_iter().map(|m| m.unwrap_or_default()).collect(),
    })
}
