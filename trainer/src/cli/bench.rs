//! `swarmpilot bench`: throughput figures, printed as JSON.

use super::CliError;
use clap::{Args, Subcommand};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use std::time::Instant;
use swarmpilot_sim::{Scenario, VecEnv};

/// What to benchmark.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Simulator throughput: `VecEnv::step` with random actions, auto-reset
    /// on, observations for every agent, the full radio and energy models.
    Env(EnvBenchArgs),
    /// One PPO update of the default MAPPO-LLM networks (actor and critic:
    /// forward, backward, Adam) on a minibatch of `--batch` agent samples
    /// from a real rollout; prints microseconds per sample.
    Update(UpdateBenchArgs),
    /// A whole training run in memory (no files): wall time, agent-steps/s
    /// and the rollout/update split, for comparing algorithms' cost side by
    /// side (`--algo mappo` then `--algo mappo-llm`, alternated).
    Train(TrainBenchArgs),
    /// `swarmpilot render` of one episode (flown by the random policy, so
    /// it lasts the whole horizon): the time to draw its PNG and its GIF,
    /// and to read it back from a trace file of `--episodes` episodes.
    Render(RenderBenchArgs),
}

/// Arguments of `swarmpilot bench render`.
#[derive(Debug, Args)]
pub struct RenderBenchArgs {
    /// Built-in scenario name or path to a TOML file.
    #[arg(long, default_value = "16x40")]
    scenario: String,
    /// Episodes in the trace file that is read back.
    #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    episodes: u64,
}

/// Arguments of `swarmpilot bench train`.
#[derive(Debug, Args)]
pub struct TrainBenchArgs {
    /// Built-in scenario name or path to a TOML file.
    #[arg(long, default_value = "5x12")]
    scenario: String,
    /// Algorithm.
    #[arg(long, value_enum, default_value = "mappo-llm")]
    algo: crate::config::Algo,
    /// Training budget in episodes.
    #[arg(long, default_value_t = 1600, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    episodes: u64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Start from this config file (the flags above override its keys).
    #[arg(long, value_name = "FILE.toml")]
    config: Option<std::path::PathBuf>,
}

/// Arguments of `swarmpilot bench update`.
#[derive(Debug, Args)]
pub struct UpdateBenchArgs {
    /// Agent samples per update.
    #[arg(long, default_value_t = 4096, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    batch: u64,
    /// Built-in scenario name or path to a TOML file.
    #[arg(long, default_value = "3x8")]
    scenario: String,
    /// Timed updates (after one warm-up); the median is reported.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=10_000))]
    reps: u64,
    /// Algorithm (its default networks).
    #[arg(long, value_enum, default_value = "mappo-llm")]
    algo: crate::config::Algo,
    /// The networks' small ops: fused CPU kernels, or candle's plain ops
    /// (`crate::model::ops`), for a side-by-side in one build.
    #[arg(long, value_enum, default_value = "fused")]
    kernels: crate::model::ops::Kernels,
}

/// Arguments of `swarmpilot bench env`.
#[derive(Debug, Args)]
pub struct EnvBenchArgs {
    /// Built-in scenario name or path to a TOML file.
    #[arg(long, default_value = "8x20")]
    scenario: String,
    /// Parallel envs.
    #[arg(long, default_value_t = 1024, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    envs: u64,
    /// Steps per timed window (after one untimed warm-up step).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    steps: u64,
    /// Timed windows of `--steps` steps, one after another on the same
    /// envs. The report's rates are the median window's (short windows on a
    /// shared machine scatter by ±15 %); the slowest and fastest are
    /// reported beside it, and every window in `windows_agent_steps_per_s`.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=1000))]
    repeats: u64,
    /// Worker threads stepping the envs.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    threads: u64,
    /// Seed of the envs and the actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Encode the observations with fault claims (the trainer's default
    /// since results/quality/approach); `--fault-claims false` times the
    /// paper's layout.
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    fault_claims: bool,
}

/// Runs a `swarmpilot bench` subcommand.
pub fn run(cmd: BenchCommand) -> Result<(), CliError> {
    match cmd {
        BenchCommand::Env(a) => bench_env(a),
        BenchCommand::Update(a) => bench_update(a),
        BenchCommand::Train(a) => bench_train(a),
        BenchCommand::Render(a) => bench_render(a),
    }
}

fn bench_render(a: RenderBenchArgs) -> Result<(), CliError> {
    use swarmpilot_sim::baselines::{evaluate, RandomPolicy, TraceEvent};
    let sc = Scenario::load(&a.scenario)?;
    let dir = tempfile::tempdir().map_err(|e| CliError::Runtime(e.to_string()))?;
    let flight = crate::evaluation::fly("random", &sc, 0, 0)?;
    let t0 = Instant::now();
    let png = dir.path().join("episode.png");
    crate::render::render(std::slice::from_ref(&flight), &png, 100)
        .map_err(|e| CliError::Runtime(e.to_string()))?;
    let png_s = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let gif = dir.path().join("episode.gif");
    crate::render::render(std::slice::from_ref(&flight), &gif, 100)
        .map_err(|e| CliError::Runtime(e.to_string()))?;
    let gif_s = t0.elapsed().as_secs_f64();
    // A trace of many episodes (eval's `--trace` format), read back for the
    // last one (the reader keeps only that episode).
    let n = a.episodes as usize;
    let mut policy = RandomPolicy::new(0);
    let mut tr = crate::evaluation::Trace::new(n, "random");
    let mut hook = |ev: TraceEvent<'_>| tr.record(ev);
    let ev = evaluate(&sc, &mut policy, n, 0, Some(&mut hook))
        .map_err(|e| CliError::Input(e.to_string()))?;
    let text = tr.finish(&ev.episodes);
    let trace = dir.path().join("trace.jsonl");
    std::fs::write(&trace, &text).map_err(|e| CliError::Runtime(e.to_string()))?;
    let t0 = Instant::now();
    let back = crate::render::Flight::from_trace(&trace, n - 1)
        .map_err(|e| CliError::Runtime(e.to_string()))?;
    let read_s = t0.elapsed().as_secs_f64();
    println!(
        "{}",
        json!({
            "bench": "render", "scenario": sc.name, "uavs": sc.n_uavs, "steps": flight.steps(),
            "png_s": png_s, "gif_s": gif_s, "gif_frames": flight.steps() + 1,
            "trace_episodes": n, "trace_bytes": text.len(), "trace_read_s": read_s,
            "trace_steps_read": back.steps(),
        })
    );
    Ok(())
}

fn bench_train(a: TrainBenchArgs) -> Result<(), CliError> {
    let mut cfg = match &a.config {
        Some(p) => crate::config::TrainConfig::load(p).map_err(CliError::Input)?,
        None => crate::config::TrainConfig::default(),
    };
    cfg.scenario = a.scenario.clone();
    cfg.algo = a.algo;
    cfg.episodes = a.episodes;
    cfg.seed = a.seed;
    cfg.validate().map_err(CliError::Input)?;
    let t0 = Instant::now();
    let mut t = crate::run_dir::new_learner(cfg)?;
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
    let report = json!({
        "bench": "train",
        "algo": a.algo.name(),
        "scenario": a.scenario,
        "episodes": m.episodes,
        "iterations": m.iteration,
        "agent_steps": m.agent_steps,
        "seed": a.seed,
        "threads": candle_core::utils::get_num_threads(),
        "wall_s": wall,
        "setup_s": setup_s,
        "rollout_s": rollout_s,
        "update_s": update_s,
        "agent_steps_per_s": m.agent_steps as f64 / wall,
        "final_reward": m.reward,
    });
    println!("{report}");
    Ok(())
}

fn bench_update(a: UpdateBenchArgs) -> Result<(), CliError> {
    let sc = Scenario::load(&a.scenario)?;
    let batch = a.batch as usize;
    let steps = sc.world.episode_steps as usize;
    let envs = batch.div_ceil(sc.n_uavs * steps).max(1);
    let cfg = crate::config::TrainConfig {
        scenario: a.scenario.clone(),
        algo: a.algo,
        envs,
        kernels: a.kernels,
        ..Default::default()
    };
    let mut t = crate::mappo::MappoTrainer::new(cfg)?;
    let mut times = t.time_update(batch, a.reps as usize)?;
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let samples = batch as f64;
    let report = json!({
        "bench": "update",
        "algo": format!("{:?}", a.algo),
        "kernels": format!("{:?}", a.kernels),
        "scenario": sc.name,
        "batch": batch,
        "reps": times.len(),
        "threads": candle_core::utils::get_num_threads(),
        "seconds_median": median,
        "us_per_sample": median * 1e6 / samples,
        "best_us_per_sample": times[0] * 1e6 / samples,
    });
    println!("{report}");
    Ok(())
}

fn bench_env(a: EnvBenchArgs) -> Result<(), CliError> {
    let sc = Scenario::load(&a.scenario)?;
    let (envs, steps, threads) = (a.envs as usize, a.steps as usize, a.threads as usize);
    let mut env = VecEnv::new(&sc, envs, threads).map_err(|e| CliError::Input(e.to_string()))?;
    env.set_fault_claims(a.fault_claims);
    env.reset(a.seed);
    // A few frames of random actions, cycled, so that drawing them is not
    // part of the timing.
    let frames = 8;
    let mut rng = ChaCha8Rng::seed_from_u64(a.seed);
    let n = envs * sc.n_uavs;
    let actions: Vec<Vec<f32>> = (0..frames)
        .map(|_| {
            (0..n)
                .flat_map(|_| [rng.gen_range(-1.0f32..=1.0), rng.gen_range(0.0f32..=1.0)])
                .collect()
        })
        .collect();
    let step_err = |e: swarmpilot_sim::env::EnvError| CliError::Runtime(e.to_string());
    env.step(&actions[0]).map_err(step_err)?;
    let mut episodes = 0usize;
    let mut windows = Vec::with_capacity(a.repeats as usize);
    let mut s = 0usize;
    for _ in 0..a.repeats {
        let t0 = Instant::now();
        for _ in 0..steps {
            let out = env.step(&actions[s % frames]).map_err(step_err)?;
            episodes += out.finished.iter().filter(|m| m.is_some()).count();
            s += 1;
        }
        windows.push(t0.elapsed().as_secs_f64());
    }
    let total: f64 = windows.iter().sum();
    let mut sorted = windows.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let env_steps = (envs * steps) as f64;
    let agents = sc.n_uavs as f64;
    let rate = |secs: f64| env_steps * agents / secs;
    let report = json!({
        "bench": "env",
        "scenario": sc.name,
        "n_uavs": sc.n_uavs,
        "n_faults": sc.n_faults,
        "envs": envs,
        "steps": steps,
        "repeats": a.repeats,
        "threads": threads,
        "fault_claims": a.fault_claims,
        "seconds": total,
        "episodes_finished": episodes,
        "env_steps_per_s": env_steps / median,
        "agent_steps_per_s": rate(median),
        "agent_steps_per_s_min": rate(sorted[sorted.len() - 1]),
        "agent_steps_per_s_max": rate(sorted[0]),
        "windows_agent_steps_per_s": windows.iter().map(|&w| rate(w)).collect::<Vec<_>>(),
    });
    println!("{report}");
    Ok(())
}
