//! Throughput measurements (`swarmpilot bench`): the simulator, one PPO
//! update, a whole training run and the renderer. Each takes its options
//! and a loaded [`Scenario`] and returns a serialisable report; the CLI
//! parses the flags and prints the report as one JSON line.
//!
//! Speed goals live here, never in timed tests: every figure in
//! `results/performance.md` comes from one of these.

use crate::config::{Algo, TrainConfig};
use crate::error::TrainError;
use crate::model::ops::Kernels;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;
use swarmpilot_sim::baselines::{evaluate, RandomPolicy, TraceEvent};
use swarmpilot_sim::{Scenario, VecEnv};

fn sim_err(e: impl std::fmt::Display) -> TrainError {
    TrainError::Config(e.to_string())
}

fn io_err(e: impl std::fmt::Display) -> TrainError {
    TrainError::Io(e.to_string())
}

/// A count flag in `1..=max` read as a `usize`.
fn count(max: u64) -> clap::builder::RangedU64ValueParser<usize> {
    clap::builder::RangedU64ValueParser::new().range(1..=max)
}

/// Options of the simulator benchmark (`swarmpilot bench env`'s flags).
#[derive(Clone, Debug, clap::Args)]
pub struct EnvBench {
    /// Parallel envs.
    #[arg(long, default_value_t = 1024, value_parser = count(1_000_000))]
    pub envs: usize,
    /// Steps per timed window (after one untimed warm-up step).
    #[arg(long, default_value_t = 100, value_parser = count(1_000_000))]
    pub steps: usize,
    /// Timed windows of `--steps` steps, one after another on the same
    /// envs. The report's rates are the median window's (short windows on a
    /// shared machine scatter by ±15 %); the slowest and fastest are
    /// reported beside it, and every window in `windows_agent_steps_per_s`.
    #[arg(long, default_value_t = 5, value_parser = count(1000))]
    pub repeats: usize,
    /// Worker threads stepping the envs.
    #[arg(long, default_value_t = 1, value_parser = count(256))]
    pub threads: usize,
    /// Seed of the envs and the actions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Encode the observations with fault claims (the trainer's default
    /// since results/quality/approach); `--fault-claims false` times the
    /// paper's layout.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub fault_claims: bool,
}

/// What the simulator benchmark measured: rates are the median window's
/// (short windows on a shared machine scatter), the slowest and fastest
/// beside it, and every window's.
#[derive(Clone, Debug, Serialize)]
pub struct EnvBenchReport {
    /// Always `"env"`.
    pub bench: &'static str,
    /// Scenario name.
    pub scenario: String,
    /// UAVs per env.
    pub n_uavs: usize,
    /// Faults per env.
    pub n_faults: usize,
    /// Parallel envs.
    pub envs: usize,
    /// Steps per window.
    pub steps: usize,
    /// Windows.
    pub repeats: usize,
    /// Worker threads.
    pub threads: usize,
    /// Whether observations carried fault claims.
    pub fault_claims: bool,
    /// Total timed seconds.
    pub seconds: f64,
    /// Episodes that finished (auto-reset) while timed.
    pub episodes_finished: usize,
    /// Env-steps per second (median window).
    pub env_steps_per_s: f64,
    /// Agent-steps per second (median window).
    pub agent_steps_per_s: f64,
    /// Agent-steps per second of the slowest window.
    pub agent_steps_per_s_min: f64,
    /// Agent-steps per second of the fastest window.
    pub agent_steps_per_s_max: f64,
    /// Agent-steps per second of every window, in order.
    pub windows_agent_steps_per_s: Vec<f64>,
}

/// Times `VecEnv::step` with random actions (auto-reset on, every agent's
/// observation, the full radio and energy models).
pub fn env(sc: &Scenario, o: &EnvBench) -> Result<EnvBenchReport, TrainError> {
    let (envs, steps) = (o.envs, o.steps);
    let mut env = VecEnv::new(sc, envs, o.threads).map_err(sim_err)?;
    env.set_fault_claims(o.fault_claims);
    env.reset(o.seed);
    // A few frames of random actions, cycled, so that drawing them is not
    // part of the timing.
    let frames = 8;
    let mut rng = ChaCha8Rng::seed_from_u64(o.seed);
    let n = envs * sc.n_uavs;
    let actions: Vec<Vec<f32>> = (0..frames)
        .map(|_| {
            (0..n)
                .flat_map(|_| [rng.gen_range(-1.0f32..=1.0), rng.gen_range(0.0f32..=1.0)])
                .collect()
        })
        .collect();
    env.step(&actions[0]).map_err(sim_err)?;
    let mut episodes = 0usize;
    let mut windows = Vec::with_capacity(o.repeats);
    let mut s = 0usize;
    for _ in 0..o.repeats {
        let t0 = Instant::now();
        for _ in 0..steps {
            let out = env.step(&actions[s % frames]).map_err(sim_err)?;
            episodes += out.finished.iter().filter(|m| m.is_some()).count();
            s += 1;
        }
        windows.push(t0.elapsed().as_secs_f64());
    }
    let mut sorted = windows.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let env_steps = (envs * steps) as f64;
    let rate = |secs: f64| env_steps * sc.n_uavs as f64 / secs;
    Ok(EnvBenchReport {
        bench: "env",
        scenario: sc.name.clone(),
        n_uavs: sc.n_uavs,
        n_faults: sc.n_faults,
        envs,
        steps,
        repeats: o.repeats,
        threads: o.threads,
        fault_claims: o.fault_claims,
        seconds: windows.iter().sum(),
        episodes_finished: episodes,
        env_steps_per_s: env_steps / median,
        agent_steps_per_s: rate(median),
        agent_steps_per_s_min: rate(sorted[sorted.len() - 1]),
        agent_steps_per_s_max: rate(sorted[0]),
        windows_agent_steps_per_s: windows.iter().map(|&w| rate(w)).collect(),
    })
}

/// Options of the update benchmark (`swarmpilot bench update`'s flags).
#[derive(Clone, Debug, clap::Args)]
pub struct UpdateBench {
    /// Agent samples per update.
    #[arg(long, default_value_t = 4096, value_parser = count(1_000_000))]
    pub batch: usize,
    /// Timed updates (after one warm-up); the median is reported.
    #[arg(long, default_value_t = 10, value_parser = count(10_000))]
    pub reps: usize,
    /// Algorithm (its default networks).
    #[arg(long, value_enum, default_value = "mappo-llm")]
    pub algo: Algo,
    /// The networks' small ops: fused CPU kernels, or candle's plain ops
    /// (`crate::model::ops`), for a side-by-side in one build.
    #[arg(long, value_enum, default_value = "fused")]
    pub kernels: Kernels,
}

/// What the update benchmark measured.
#[derive(Clone, Debug, Serialize)]
pub struct UpdateBenchReport {
    /// Always `"update"`.
    pub bench: &'static str,
    /// Algorithm (`Debug` spelling, as before).
    pub algo: String,
    /// Kernels (`Debug` spelling).
    pub kernels: String,
    /// Scenario name.
    pub scenario: String,
    /// Agent samples per update.
    pub batch: usize,
    /// Timed updates.
    pub reps: usize,
    /// candle's CPU threads.
    pub threads: usize,
    /// Median seconds per update.
    pub seconds_median: f64,
    /// Median microseconds per agent sample.
    pub us_per_sample: f64,
    /// Fastest update's microseconds per agent sample.
    pub best_us_per_sample: f64,
}

/// Times one PPO update of the default networks (actor and critic:
/// forward, backward, Adam) on a minibatch of `batch` agent samples from a
/// real rollout on `sc`.
pub fn update(sc: &Scenario, o: &UpdateBench) -> Result<UpdateBenchReport, TrainError> {
    let steps = sc.world.episode_steps as usize;
    let cfg = TrainConfig {
        scenario: sc.name.clone(),
        algo: o.algo,
        envs: o.batch.div_ceil(sc.n_uavs * steps).max(1),
        kernels: o.kernels,
        ..Default::default()
    };
    let mut t = crate::run_dir::new_learner(cfg, sc.clone())?;
    let mut times = t.time_update(o.batch, o.reps)?;
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let samples = o.batch as f64;
    Ok(UpdateBenchReport {
        bench: "update",
        algo: format!("{:?}", o.algo),
        kernels: format!("{:?}", o.kernels),
        scenario: sc.name.clone(),
        batch: o.batch,
        reps: times.len(),
        threads: candle_core::utils::get_num_threads(),
        seconds_median: median,
        us_per_sample: median * 1e6 / samples,
        best_us_per_sample: times[0] * 1e6 / samples,
    })
}

/// What the training benchmark measured: a whole run in memory.
#[derive(Clone, Debug, Serialize)]
pub struct TrainBenchReport {
    /// Always `"train"`.
    pub bench: &'static str,
    /// Algorithm.
    pub algo: &'static str,
    /// Scenario (as configured).
    pub scenario: String,
    /// Episodes trained.
    pub episodes: u64,
    /// Iterations.
    pub iterations: u64,
    /// Agent-steps collected.
    pub agent_steps: u64,
    /// Seed.
    pub seed: u64,
    /// candle's CPU threads.
    pub threads: usize,
    /// Wall seconds, setup included.
    pub wall_s: f64,
    /// Seconds building the run.
    pub setup_s: f64,
    /// Seconds collecting rollouts.
    pub rollout_s: f64,
    /// Seconds updating.
    pub update_s: f64,
    /// Agent-steps per wall second.
    pub agent_steps_per_s: f64,
    /// The last iteration's mean reward.
    pub final_reward: f64,
}

/// Trains `cfg` on `sc` in memory (no files) to its budget and times it.
pub fn train(cfg: TrainConfig, sc: Scenario) -> Result<TrainBenchReport, TrainError> {
    cfg.validate().map_err(TrainError::Config)?;
    let (algo, scenario, seed) = (cfg.algo.name(), cfg.scenario.clone(), cfg.seed);
    let t0 = Instant::now();
    let mut t = crate::run_dir::new_learner(cfg, sc)?;
    let setup_s = t0.elapsed().as_secs_f64();
    let (mut rollout_s, mut update_s, mut last) = (0.0, 0.0, None);
    while !t.done() {
        let m = t.step()?;
        rollout_s += m.rollout_s;
        update_s += m.update_s;
        last = Some(m);
    }
    let wall = t0.elapsed().as_secs_f64();
    let m = last.unwrap_or_default();
    Ok(TrainBenchReport {
        bench: "train",
        algo,
        scenario,
        episodes: m.episodes,
        iterations: m.iteration,
        agent_steps: m.agent_steps,
        seed,
        threads: candle_core::utils::get_num_threads(),
        wall_s: wall,
        setup_s,
        rollout_s,
        update_s,
        agent_steps_per_s: m.agent_steps as f64 / wall,
        final_reward: m.reward,
    })
}

/// What the render benchmark measured.
#[derive(Clone, Debug, Serialize)]
pub struct RenderBenchReport {
    /// Always `"render"`.
    pub bench: &'static str,
    /// Scenario name.
    pub scenario: String,
    /// UAVs.
    pub uavs: usize,
    /// Steps of the episode drawn.
    pub steps: usize,
    /// Seconds to draw its PNG.
    pub png_s: f64,
    /// Seconds to draw its GIF.
    pub gif_s: f64,
    /// Frames of the GIF.
    pub gif_frames: usize,
    /// Episodes in the trace file read back.
    pub trace_episodes: usize,
    /// Size of that trace file.
    pub trace_bytes: usize,
    /// Seconds to read its last episode back.
    pub trace_read_s: f64,
    /// Steps of the episode read back.
    pub trace_steps_read: usize,
}

/// Times `swarmpilot render` of one episode flown by the random policy (so
/// it lasts the whole horizon): its PNG, its GIF, and reading it back from
/// a trace file of `trace_episodes` episodes.
pub fn render(sc: &Scenario, trace_episodes: usize) -> Result<RenderBenchReport, TrainError> {
    let dir = tempfile::tempdir().map_err(io_err)?;
    let flight = crate::evaluation::fly("random", sc, 0, 0)?;
    let t0 = Instant::now();
    let png = dir.path().join("episode.png");
    crate::render::render(std::slice::from_ref(&flight), &png, 100).map_err(io_err)?;
    let png_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let gif = dir.path().join("episode.gif");
    crate::render::render(std::slice::from_ref(&flight), &gif, 100).map_err(io_err)?;
    let gif_s = t0.elapsed().as_secs_f64();
    // A trace of many episodes (eval's `--trace` format), read back for the
    // last one (the reader keeps only that episode).
    let n = trace_episodes.max(1);
    let mut policy = RandomPolicy::new(0);
    let mut tr = crate::evaluation::Trace::new(n, "random");
    let mut hook = |ev: TraceEvent<'_>| tr.record(ev);
    let ev = evaluate(sc, &mut policy, n, 0, Some(&mut hook)).map_err(sim_err)?;
    let text = tr.finish(&ev.episodes);
    let trace = dir.path().join("trace.jsonl");
    std::fs::write(&trace, &text).map_err(io_err)?;
    let t0 = Instant::now();
    let back = crate::render::Flight::from_trace(&trace, n - 1).map_err(io_err)?;
    let trace_read_s = t0.elapsed().as_secs_f64();
    Ok(RenderBenchReport {
        bench: "render",
        scenario: sc.name.clone(),
        uavs: sc.n_uavs,
        steps: flight.steps(),
        png_s,
        gif_s,
        gif_frames: flight.steps() + 1,
        trace_episodes: n,
        trace_bytes: text.len(),
        trace_read_s,
        trace_steps_read: back.steps(),
    })
}
