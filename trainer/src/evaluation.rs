//! Evaluating policies: any policy by name (a planner, a run directory, a
//! policy blob), every metric's mean and 95 % CI, the diagnostics, the
//! `--trace` format, and one recorded flight for the renderer.

use crate::error::TrainError;
use crate::policy_io::load_learned;
use crate::render::{Flight, FlightMetrics, FlightRecorder};
use crate::stats::MeanCi;
use serde_json::{json, Value};
use std::path::Path;
use swarmpilot_sim::baselines::{
    evaluate, GreedyPolicy, LocalGreedyPolicy, OptimalPolicy, Policy, RandomPolicy, TraceEvent,
};
use swarmpilot_sim::diagnostics::{
    self, Diagnostics, EpisodeDiagnostics, HeadingByBearing, BEARING_SECTORS,
};
use swarmpilot_sim::{EpisodeMetrics, Scenario};

/// The scripted policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyName {
    /// Uniform random actions.
    Random,
    /// Full-information greedy: nearest unclaimed fault, around zones.
    Greedy,
    /// Decentralised greedy on each UAV's own observation (what a learned
    /// policy sees): the fair reference for learned policies.
    LocalGreedy,
    /// Local-greedy without its search memory (the visited cells): what
    /// memory is worth to the planner.
    LocalGreedyMemoryless,
    /// The plan that minimises the relaxed total delay (≤ 3 UAVs × 8 faults).
    Optimal,
}

impl PolicyName {
    /// Every planner, with its name.
    pub const ALL: [(&'static str, PolicyName); 5] = [
        ("random", PolicyName::Random),
        ("greedy", PolicyName::Greedy),
        ("local-greedy", PolicyName::LocalGreedy),
        ("local-greedy-memoryless", PolicyName::LocalGreedyMemoryless),
        ("optimal", PolicyName::Optimal),
    ];

    /// The planner of this name (ASCII case ignored), if any.
    pub fn parse(name: &str) -> Option<PolicyName> {
        Self::ALL
            .iter()
            .find(|(n, _)| n.eq_ignore_ascii_case(name))
            .map(|&(_, p)| p)
    }
}

/// A policy named on the command line: a scripted one, a run directory
/// (its float checkpoint) or a policy blob.
pub fn load_policy(spec: &str, sc: &Scenario, seed: u64) -> Result<Box<dyn Policy>, TrainError> {
    load_policy_grouped(spec, sc, seed, None)
}

/// [`load_policy`], a learned policy that reads groups getting them from
/// `grouper` (shaped as it was trained) instead of the heuristic.
pub fn load_policy_grouped(
    spec: &str,
    sc: &Scenario,
    seed: u64,
    grouper: Option<Box<dyn swarmpilot_sim::grouping::Grouper>>,
) -> Result<Box<dyn Policy>, TrainError> {
    if let Some(p) = PolicyName::parse(spec) {
        return Ok(match p {
            PolicyName::Random => Box::new(RandomPolicy::new(seed)),
            PolicyName::Greedy => Box::new(GreedyPolicy::new()),
            PolicyName::LocalGreedy => Box::new(LocalGreedyPolicy::new()),
            PolicyName::LocalGreedyMemoryless => Box::new(LocalGreedyPolicy::memoryless()),
            PolicyName::Optimal => {
                Box::new(OptimalPolicy::new(sc).map_err(|e| TrainError::Config(e.to_string()))?)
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
    }
    match load_learned(spec, grouper)? {
        Some(p) => Ok(Box::new(p)),
        None => Err(TrainError::Config(format!(
            "--policy {spec}: neither random, greedy, local-greedy, local-greedy-memoryless, optimal, a run directory nor a blob file"
        ))),
    }
}

/// A recurrent learned policy (a run directory or a blob) flown with its
/// memory reset before every step ([`LearnedPolicy::memoryless`]); an
/// error for any other policy.
pub fn load_memoryless(
    spec: &str,
    grouper: Option<Box<dyn swarmpilot_sim::grouping::Grouper>>,
) -> Result<Box<dyn Policy>, TrainError> {
    let Some(p) = load_learned(spec, grouper)? else {
        return Err(TrainError::Config(format!(
            "--memoryless needs a recurrent policy (a run directory or a blob), not {spec}"
        )));
    };
    if !p.recurrent() {
        return Err(TrainError::Config(format!(
            "--memoryless: {spec} is a feed-forward policy, it has no memory to reset"
        )));
    }
    Ok(Box::new(p.memoryless()))
}

/// A metric's JSON key and how to read it off an episode.
pub type MetricColumn = (&'static str, fn(&EpisodeMetrics) -> f64);

/// The metrics evaluations report, by JSON key, in table order.
pub fn metric_columns() -> [MetricColumn; 6] {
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
pub fn diagnostics_json(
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
pub struct Trace {
    per_episode: Vec<Vec<String>>,
    policy: String,
}

impl Trace {
    /// An empty trace of `episodes` episodes of `policy`.
    pub fn new(episodes: usize, policy: &str) -> Self {
        Trace {
            per_episode: vec![Vec::new(); episodes],
            policy: policy.to_string(),
        }
    }

    /// The file's bytes: every episode's lines, each episode closed by its
    /// metrics.
    pub fn finish(mut self, metrics: &[EpisodeMetrics]) -> Vec<u8> {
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
    pub fn record(&mut self, ev: TraceEvent<'_>) {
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

/// Metric means of one evaluation, by JSON key, and its diagnostics
/// (`diagnostics`, `heading_error_by_bearing`: as `swarmpilot eval --json`).
pub fn eval_json(
    sc: &Scenario,
    policy: &mut dyn Policy,
    episodes: u64,
    seed: u64,
) -> Result<Value, TrainError> {
    let mut diagnostics = Diagnostics::new();
    let mut hook = |ev: TraceEvent<'_>| diagnostics.record(&ev);
    let ev = evaluate(sc, policy, episodes as usize, seed, Some(&mut hook))
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let mut obj = serde_json::Map::new();
    for (name, m) in summarise(&ev.episodes) {
        obj.insert(name.into(), json!({"mean": m.mean, "ci95": m.ci95}));
    }
    let (per, by_bearing) = diagnostics.finish();
    let (d, h) = diagnostics_json(&summarise_diagnostics(&per), &by_bearing);
    obj.insert("diagnostics".into(), d);
    obj.insert("heading_error_by_bearing".into(), h);
    Ok(Value::Object(obj))
}

/// Flies `spec` (as [`load_policy`] takes it) on episode `episode` of
/// `seed` and records it for the renderer, with its metrics.
pub fn fly(spec: &str, sc: &Scenario, seed: u64, episode: usize) -> Result<Flight, TrainError> {
    let mut policy = load_policy_grouped(spec, sc, seed, None)?;
    let name = policy.name().to_string();
    let mut rec = FlightRecorder {
        episode,
        flight: None,
    };
    let mut hook = |ev: TraceEvent<'_>| rec.record(ev, &name);
    let ev = evaluate(sc, policy.as_mut(), episode + 1, seed, Some(&mut hook))
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let mut f = rec
        .flight
        .ok_or_else(|| TrainError::Failed("render: the episode was not recorded".into()))?;
    let m = &ev.episodes[episode];
    f.metrics = Some(FlightMetrics {
        coverage: m.coverage_rate,
        delay_s: m.mean_inspection_delay_s,
        energy_j: m.energy_j,
    });
    Ok(f)
}
