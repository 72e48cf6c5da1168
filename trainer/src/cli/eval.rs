//! `swarmpilot eval`: metrics of a policy over many episodes.

use super::CliError;
use crate::learned::LearnedPolicy;
use crate::mappo::load_actor;
use crate::stats::MeanCi;
use clap::{Args, ValueEnum};
use serde_json::{json, Value};
use std::io::Write;
use std::path::{Path, PathBuf};
use swarmpilot_sim::baselines::{
    delay_lower_bound, evaluate, GreedyPolicy, JitteredPolicy, LocalGreedyPolicy, OptimalPolicy,
    Policy, RandomPolicy, TraceEvent,
};
use swarmpilot_sim::diagnostics::{
    self, Diagnostics, EpisodeDiagnostics, HeadingByBearing, BEARING_SECTORS,
};
use swarmpilot_sim::{EpisodeMetrics, Scenario};

/// The scripted policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PolicyName {
    /// Uniform random actions.
    Random,
    /// Full-information greedy: nearest unclaimed fault, around zones.
    Greedy,
    /// Decentralised greedy on each UAV's own observation (what a learned
    /// policy sees): the fair reference for learned policies.
    LocalGreedy,
    /// The plan that minimises the relaxed total delay (≤ 3 UAVs × 8 faults).
    Optimal,
}

/// A policy named on the command line: a scripted one, a run directory
/// (its float checkpoint) or a policy blob.
pub fn load_policy(spec: &str, sc: &Scenario, seed: u64) -> Result<Box<dyn Policy>, CliError> {
    load_policy_grouped(spec, sc, seed, None)
}

/// [`load_policy`], a learned policy that reads groups getting them from
/// `grouper` (shaped as it was trained) instead of the heuristic.
pub fn load_policy_grouped(
    spec: &str,
    sc: &Scenario,
    seed: u64,
    grouper: Option<Box<dyn swarmpilot_sim::grouping::Grouper>>,
) -> Result<Box<dyn Policy>, CliError> {
    if let Ok(p) = PolicyName::from_str(spec, true) {
        return Ok(match p {
            PolicyName::Random => Box::new(RandomPolicy::new(seed)),
            PolicyName::Greedy => Box::new(GreedyPolicy::new()),
            PolicyName::LocalGreedy => Box::new(LocalGreedyPolicy::new()),
            PolicyName::Optimal => {
                Box::new(OptimalPolicy::new(sc).map_err(|e| CliError::Input(e.to_string()))?)
            }
        });
    }
    let path = Path::new(spec);
    if path.is_dir() {
        let ckpt = crate::run_dir::checkpoint_path(path);
        if crate::checkpoint::read_config(&ckpt)?.algo == crate::config::Algo::Qmix {
            let p = crate::qmix::QmixPolicy::load(&ckpt, format!("{spec} (qmix, greedy)"))?;
            return Ok(Box::new(p));
        }
        let (_, actor) = load_actor(&ckpt)?;
        let uses_groups = actor.flags.group_embedding;
        let grouper = match grouper {
            Some(g) if uses_groups => g,
            _ => LearnedPolicy::default_grouper(uses_groups),
        };
        return Ok(Box::new(LearnedPolicy::float(
            format!("{spec} (float)"),
            actor,
            grouper,
        )));
    }
    if path.is_file() {
        let grouper = grouper.unwrap_or_else(|| LearnedPolicy::default_grouper(true));
        let p = LearnedPolicy::blob_file(path, grouper).map_err(CliError::Input)?;
        return Ok(Box::new(p));
    }
    Err(CliError::Input(format!(
        "--policy {spec}: neither random, greedy, local-greedy, optimal, a run directory nor a blob file"
    )))
}

/// Arguments of `swarmpilot eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Built-in scenario name (3x8, 5x12, 8x20, 16x40) or path to a TOML file.
    #[arg(long)]
    scenario: String,
    /// Policy to evaluate: random, greedy, local-greedy, optimal, a run
    /// directory (its float checkpoint) or a policy blob file.
    #[arg(long)]
    policy: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    episodes: u64,
    /// Seed: episode k is drawn from ChaCha8(seed), stream k.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    json: bool,
    /// Write a JSON-lines trace of every episode to this file.
    #[arg(long, value_name = "FILE.jsonl")]
    trace: Option<PathBuf>,
    /// Move every action value by a uniform draw from [−EPS, EPS] (clamped
    /// to its range; the draws repeat with `--seed`): the noise floor of
    /// comparing two policies, e.g. a float checkpoint and its int8 blob.
    #[arg(long, value_name = "EPS", default_value_t = 0.0, value_parser = parse_jitter)]
    action_jitter: f32,
    /// Where a learned policy's group labels come from at each episode
    /// start (default: the heuristic): `--grouper heuristic|oracle|anti|llm`
    /// and the LLM flags, as for `swarmpilot group`; the groupings are
    /// shaped as the policy was trained, and their sources counted.
    #[command(flatten)]
    grouper: super::group::GrouperArgs,
}

fn parse_jitter(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(_) => Err("must be between 0 and 1".into()),
        Err(e) => Err(e.to_string()),
    }
}

/// A metric's JSON key and how to read it off an episode.
type MetricColumn = (&'static str, fn(&EpisodeMetrics) -> f64);

fn metric_columns() -> [MetricColumn; 6] {
    [
        ("coverage_rate", |m| m.coverage_rate as f64),
        ("mean_inspection_delay_s", |m| {
            m.mean_inspection_delay_s as f64
        }),
        ("energy_j", |m| m.energy_j as f64),
        ("collisions", |m| m.collisions as f64),
        ("zone_violations", |m| m.zone_violations as f64),
        ("episode_return", |m| m.episode_return as f64),
    ]
}

/// Mean and 95 % CI of every metric over the episodes of an evaluation.
pub fn summarise(episodes: &[EpisodeMetrics]) -> Vec<(&'static str, MeanCi)> {
    metric_columns()
        .iter()
        .map(|(name, f)| {
            let xs: Vec<f64> = episodes.iter().map(f).collect();
            (*name, MeanCi::of(&xs))
        })
        .collect()
}

/// Mean and 95 % CI of every diagnostic over the episodes where it is
/// defined (a share with nothing to count is left out, not taken as 0).
pub fn summarise_diagnostics(per: &[EpisodeDiagnostics]) -> Vec<(&'static str, MeanCi)> {
    diagnostics::COLUMNS
        .iter()
        .map(|(name, f)| {
            let xs: Vec<f64> = per
                .iter()
                .map(|d| f(d) as f64)
                .filter(|x| x.is_finite())
                .collect();
            (*name, MeanCi::of(&xs))
        })
        .collect()
}

/// The diagnostics as JSON: `{name: {mean, ci95}}` and the heading error
/// by the target's bearing (`sector_deg`, `mean_deg`, `steps`).
pub(crate) fn diagnostics_json(
    diag: &[(&'static str, MeanCi)],
    by_bearing: &HeadingByBearing,
) -> (Value, Value) {
    let d: serde_json::Map<String, Value> = diag
        .iter()
        .map(|(k, m)| ((*k).to_string(), json!({"mean": m.mean, "ci95": m.ci95})))
        .collect();
    let h = json!({
        "sector_deg": (0..BEARING_SECTORS).map(|s| 45 * s).collect::<Vec<_>>(),
        "mean_deg": by_bearing.mean_deg.iter().map(|&x| finite_or_null(x)).collect::<Vec<_>>(),
        "steps": by_bearing.steps,
    });
    (Value::Object(d), h)
}

fn finite_or_null(x: f32) -> Value {
    if x.is_finite() {
        json!(x)
    } else {
        Value::Null
    }
}

/// Per-episode trace lines, grouped by episode: the `--trace` format
/// (`render` reads it).
pub(crate) struct Trace {
    per_episode: Vec<Vec<String>>,
    policy: String,
}

impl Trace {
    /// An empty trace of `episodes` episodes of `policy`.
    pub(crate) fn new(episodes: usize, policy: &str) -> Self {
        Trace {
            per_episode: vec![Vec::new(); episodes],
            policy: policy.to_string(),
        }
    }

    /// The file's bytes: every episode's lines, each episode closed by its
    /// metrics.
    pub(crate) fn finish(mut self, metrics: &[EpisodeMetrics]) -> Vec<u8> {
        for (episode, (lines, m)) in self.per_episode.iter_mut().zip(metrics).enumerate() {
            lines.push(
                json!({
                    "episode": episode,
                    "metrics": {
                        "coverage": m.coverage_rate, "delay_s": m.mean_inspection_delay_s,
                        "energy_j": m.energy_j, "return": m.episode_return,
                        "collisions": m.collisions, "zone_violations": m.zone_violations,
                    },
                })
                .to_string(),
            );
        }
        let mut buf = Vec::new();
        for line in self.per_episode.iter().flatten() {
            buf.extend_from_slice(line.as_bytes());
            buf.push(b'\n');
        }
        buf
    }

    /// Records one event.
    pub(crate) fn record(&mut self, ev: TraceEvent<'_>) {
        match ev {
            TraceEvent::Start {
                episode,
                view,
                groups,
            } => {
                let sc = view.scenario;
                let faults: Vec<[f32; 2]> = (0..sc.n_faults).map(|i| view.fault_pos(i)).collect();
                let uavs: Vec<[f32; 2]> = (0..sc.n_uavs).map(|j| view.uav_pos(j)).collect();
                let zones: Vec<[f32; 4]> =
                    sc.zones.iter().map(|z| [z.x0, z.y0, z.x1, z.y1]).collect();
                let walls: Vec<Value> = sc
                    .walls
                    .iter()
                    .map(|w| json!({"x0": w.x0, "y0": w.y0, "x1": w.x1, "y1": w.y1, "height_m": w.height_m}))
                    .collect();
                let line = json!({
                    "episode": episode, "scenario": sc.name, "area_m": sc.world.size_m,
                    "faults": faults, "zones": zones, "walls": walls, "uavs": uavs,
                    "groups": groups, "dt_s": sc.world.dt_s,
                    "collision_m": sc.uav.collision_distance_m, "policy": self.policy,
                });
                self.per_episode[episode].push(line.to_string());
            }
            TraceEvent::Step { episode, view } => {
                let sc = view.scenario;
                for j in 0..sc.n_uavs {
                    let inspected: Vec<usize> = (0..sc.n_faults)
                        .filter(|&i| view.fault_inspection(i) == Some((j, view.t)))
                        .collect();
                    let p = view.uav_pos(j);
                    let line = json!({
                        "episode": episode, "t": view.t, "uav": j, "x": p[0], "y": p[1],
                        "speed": view.uav_speed(j), "power_w": view.uav_power_w(j),
                        "energy_j": view.uav_energy_used_j(j), "inspected": inspected,
                    });
                    self.per_episode[episode].push(line.to_string());
                }
            }
        }
    }
}

/// Runs `swarmpilot eval`.
pub fn run(a: EvalArgs) -> Result<(), CliError> {
    let sc = Scenario::load(&a.scenario)?;
    let episodes = a.episodes as usize;
    if a.grouper.groups.is_some() || a.grouper.group_numbering.is_some() {
        return Err(CliError::Input(
            "eval: --groups and --group-numbering are the policy's own (from its training); \
             they cannot be set here"
                .into(),
        ));
    }
    let grouper = match a.grouper.grouper {
        None => None,
        Some(_) => {
            let mut cfg = crate::config::TrainConfig::default();
            a.grouper.apply(&mut cfg);
            cfg.validate().map_err(CliError::Input)?;
            Some(crate::mappo::base_grouper(&cfg, None)?)
        }
    };
    let mut policy = load_policy_grouped(&a.policy, &sc, a.seed, grouper)?;
    if a.action_jitter > 0.0 {
        policy = Box::new(JitteredPolicy::new(policy, a.action_jitter, a.seed));
    }
    let optimal = PolicyName::from_str(&a.policy, true) == Ok(PolicyName::Optimal);
    // The lower bound is reported with the optimal planner, from the same
    // initial states the episodes start from.
    let bound = if optimal {
        let mut env = swarmpilot_sim::VecEnv::new(&sc, episodes, 1)
            .map_err(|e| CliError::Input(e.to_string()))?;
        env.reset(a.seed);
        let b: Vec<f64> = (0..episodes)
            .filter_map(|e| delay_lower_bound(&env.view(e)).map(|b| b.mean_delay_s as f64))
            .collect();
        Some(MeanCi::of(&b))
    } else {
        None
    };
    let mut trace = a
        .trace
        .as_ref()
        .map(|_| Trace::new(episodes, policy.name()));
    let mut diagnostics = Diagnostics::new();
    let mut record = |ev: TraceEvent<'_>| {
        diagnostics.record(&ev);
        if let Some(t) = trace.as_mut() {
            t.record(ev)
        }
    };
    let ev = evaluate(&sc, policy.as_mut(), episodes, a.seed, Some(&mut record))
        .map_err(|e| CliError::Input(e.to_string()))?;
    let (per_episode, by_bearing) = diagnostics.finish();
    let diag = summarise_diagnostics(&per_episode);
    if let (Some(path), Some(t)) = (&a.trace, trace) {
        let buf = t.finish(&ev.episodes);
        crate::fsutil::write_atomic(path, &buf).map_err(|e| {
            CliError::Runtime(format!("cannot write trace {}: {e}", path.display()))
        })?;
    }
    let stats = summarise(&ev.episodes);
    let policy_name = policy.name().to_string();
    let sources = policy.grouping_sources();
    let out = std::io::stdout();
    let mut out = out.lock();
    if a.json {
        let mut obj = serde_json::Map::new();
        obj.insert("scenario".into(), json!(sc.name));
        obj.insert("policy".into(), json!(policy_name));
        obj.insert("episodes".into(), json!(episodes));
        obj.insert("seed".into(), json!(a.seed));
        for (name, m) in &stats {
            obj.insert((*name).into(), json!({"mean": m.mean, "ci95": m.ci95}));
        }
        let (d, h) = diagnostics_json(&diag, &by_bearing);
        obj.insert("diagnostics".into(), d);
        obj.insert("heading_error_by_bearing".into(), h);
        if let Some(b) = bound {
            obj.insert(
                "delay_lower_bound_s".into(),
                json!({"mean": b.mean, "ci95": b.ci95}),
            );
        }
        if !sources.is_empty() {
            let m: serde_json::Map<String, Value> =
                sources.iter().map(|(k, v)| (k.clone(), json!(v))).collect();
            obj.insert("grouping".into(), Value::Object(m));
        }
        writeln!(out, "{}", Value::Object(obj)).map_err(|e| CliError::Runtime(e.to_string()))?;
    } else {
        let mut text = format!(
            "scenario {}  policy {}  episodes {}  seed {}\n",
            sc.name, policy_name, episodes, a.seed
        );
        for (name, m) in &stats {
            text.push_str(&format!("  {name:<26} {:>12.4} ± {:.4}\n", m.mean, m.ci95));
        }
        if let Some(b) = bound {
            text.push_str(&format!(
                "  {:<26} {:>12.4} ± {:.4}  (lower bound on mean_inspection_delay_s)\n",
                "delay_lower_bound_s", b.mean, b.ci95
            ));
        }
        text.push_str("  diagnostics\n");
        for (name, m) in &diag {
            text.push_str(&format!(
                "    {name:<26} {:>10.4} ± {:.4}\n",
                m.mean, m.ci95
            ));
        }
        let sectors: Vec<String> = by_bearing
            .mean_deg
            .iter()
            .enumerate()
            .map(|(s, d)| format!("{}°: {d:.0}", 45 * s))
            .collect();
        text.push_str(&format!(
            "    heading error by the target's bearing (deg): {}\n",
            sectors.join(", ")
        ));
        if !sources.is_empty() {
            let list: Vec<String> = sources.iter().map(|(k, v)| format!("{k} {v}")).collect();
            text.push_str(&format!("  groupings: {}\n", list.join(", ")));
        }
        out.write_all(text.as_bytes())
            .map_err(|e| CliError::Runtime(e.to_string()))?;
    }
    Ok(())
}
