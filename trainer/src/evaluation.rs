//! Evaluating policies: any policy by name (a planner, a run directory, a
//! policy blob), every metric's mean and 95 % CI, the diagnostics, the
//! `--trace` format, and one recorded flight for the renderer;
//! [`run`] is all of `swarmpilot eval` but the printing.

use crate::error::TrainError;
use crate::policy_io::load_learned;
use crate::render::{Flight, FlightMetrics, FlightRecorder};
use crate::stats::MeanCi;
use serde_json::{json, Value};
use std::path::Path;
use swarmpilot_sim::baselines::{
    delay_lower_bound, evaluate, GreedyPolicy, JitteredPolicy, LocalGreedyPolicy, OptimalPolicy,
    Policy, RandomPolicy, SafePolicy, TraceEvent,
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
    let req = EvalRequest::new(policy.name(), episodes as usize, seed);
    let r = evaluate_request(sc, &req, policy)?;
    let mut obj = serde_json::Map::new();
    for (name, m) in &r.metrics {
        obj.insert((*name).into(), json!({"mean": m.mean, "ci95": m.ci95}));
    }
    let (d, h) = diagnostics_json(&r.diagnostics, &r.by_bearing);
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

/// What `swarmpilot eval` evaluates, and how.
#[derive(Clone, Debug)]
pub struct EvalRequest {
    /// The policy, as [`load_policy`] takes it.
    pub policy: String,
    /// Episodes.
    pub episodes: usize,
    /// Seed: episode k is drawn from ChaCha8(seed), stream k.
    pub seed: u64,
    /// The config whose grouper (and LLM settings) a learned policy's
    /// labels come from (default: the heuristic), shaped as the policy
    /// was trained.
    pub grouper: Option<crate::config::TrainConfig>,
    /// Move every action value by a uniform draw from [−eps, eps].
    pub action_jitter: f32,
    /// Fly behind the runtime's safety filter.
    pub safety: bool,
    /// Fly a recurrent policy with its memory reset before every step.
    pub memoryless: bool,
    /// Write the `--trace` JSON lines of every episode here.
    pub trace: Option<std::path::PathBuf>,
}

impl EvalRequest {
    /// `episodes` episodes of `policy` from `seed`, nothing else changed.
    pub fn new(policy: &str, episodes: usize, seed: u64) -> Self {
        EvalRequest {
            policy: policy.to_string(),
            episodes,
            seed,
            grouper: None,
            action_jitter: 0.0,
            safety: false,
            memoryless: false,
            trace: None,
        }
    }
}

/// How often the safety filter acted (`eval --safety`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct FilterReport {
    /// Velocities it decided on.
    pub decisions: u64,
    /// Velocities changed only to stay in the area.
    pub kept_in: u64,
    /// `kept_in / decisions`.
    pub kept_in_share: f64,
    /// Velocities it changed.
    pub changed: u64,
    /// `changed / decisions`.
    pub changed_share: f64,
    /// Velocities with no safe alternative (the least unsafe flown).
    pub best_effort: u64,
    /// `best_effort / decisions`.
    pub best_effort_share: f64,
}

/// What one evaluation measured: `swarmpilot eval --json` serialises it
/// (keys in alphabetical order), the table is printed from it.
#[derive(Clone, Debug)]
pub struct EvalReport {
    /// Scenario name.
    pub scenario: String,
    /// The policy's name.
    pub policy: String,
    /// Episodes.
    pub episodes: usize,
    /// Seed.
    pub seed: u64,
    /// Every metric's mean and 95 % CI, in table order.
    pub metrics: Vec<(&'static str, MeanCi)>,
    /// Every diagnostic's mean and 95 % CI, in table order.
    pub diagnostics: Vec<(&'static str, MeanCi)>,
    /// The heading error by the target's bearing.
    pub by_bearing: HeadingByBearing,
    /// The optimal planner's lower bound on the mean delay (with
    /// `--policy optimal` only).
    pub delay_lower_bound_s: Option<MeanCi>,
    /// The safety filter's counts (with `safety` only).
    pub safety_filter: Option<FilterReport>,
    /// Episodes per grouping source (learned policies with groups).
    pub grouping: Vec<(String, u64)>,
}

impl EvalReport {
    /// The report as `swarmpilot eval --json` prints it.
    pub fn to_json(&self) -> Value {
        let mut obj = serde_json::Map::new();
        obj.insert("scenario".into(), json!(self.scenario));
        obj.insert("policy".into(), json!(self.policy));
        obj.insert("episodes".into(), json!(self.episodes));
        obj.insert("seed".into(), json!(self.seed));
        for (name, m) in &self.metrics {
            obj.insert((*name).into(), json!({"mean": m.mean, "ci95": m.ci95}));
        }
        let (d, h) = diagnostics_json(&self.diagnostics, &self.by_bearing);
        obj.insert("diagnostics".into(), d);
        obj.insert("heading_error_by_bearing".into(), h);
        if let Some(b) = self.delay_lower_bound_s {
            obj.insert(
                "delay_lower_bound_s".into(),
                json!({"mean": b.mean, "ci95": b.ci95}),
            );
        }
        if let Some(f) = &self.safety_filter {
            obj.insert("safety_filter".into(), json!(f));
        }
        if !self.grouping.is_empty() {
            let m: serde_json::Map<String, Value> = self
                .grouping
                .iter()
                .map(|(k, v)| (k.clone(), json!(v)))
                .collect();
            obj.insert("grouping".into(), Value::Object(m));
        }
        Value::Object(obj)
    }
}

/// The report as `swarmpilot eval` prints it without `--json`: one line
/// per metric and diagnostic (mean ± 95 % CI), then the safety filter's
/// counts and the grouping sources when there are any.
impl std::fmt::Display for EvalReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut text = format!(
            "scenario {}  policy {}  episodes {}  seed {}\n",
            self.scenario, self.policy, self.episodes, self.seed
        );
        for (name, m) in &self.metrics {
            text.push_str(&format!("  {name:<26} {:>12.4} ± {:.4}\n", m.mean, m.ci95));
        }
        if let Some(b) = self.delay_lower_bound_s {
            text.push_str(&format!(
                "  {:<26} {:>12.4} ± {:.4}  (lower bound on mean_inspection_delay_s)\n",
                "delay_lower_bound_s", b.mean, b.ci95
            ));
        }
        text.push_str("  diagnostics\n");
        for (name, m) in &self.diagnostics {
            text.push_str(&format!(
                "    {name:<26} {:>10.4} ± {:.4}\n",
                m.mean, m.ci95
            ));
        }
        let sectors: Vec<String> = self
            .by_bearing
            .mean_deg
            .iter()
            .enumerate()
            .map(|(s, d)| format!("{}°: {d:.0}", 45 * s))
            .collect();
        text.push_str(&format!(
            "    heading error by the target's bearing (deg): {}\n",
            sectors.join(", ")
        ));
        if let Some(sf) = &self.safety_filter {
            text.push_str(&format!(
                "  safety filter: changed {} of {} velocities ({:.1} %), no safe one for {}; \
             {} only to stay in the area\n",
                sf.changed,
                sf.decisions,
                100.0 * sf.changed_share,
                sf.best_effort,
                sf.kept_in
            ));
        }
        if !self.grouping.is_empty() {
            let list: Vec<String> = self
                .grouping
                .iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect();
            text.push_str(&format!("  groupings: {}\n", list.join(", ")));
        }
        f.write_str(&text)
    }
}

impl serde::Serialize for EvalReport {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_json().serialize(s)
    }
}

/// The optimal planner's lower bound on the mean delay, from the initial
/// states the episodes of `seed` start from.
fn delay_bound(sc: &Scenario, episodes: usize, seed: u64) -> Result<MeanCi, TrainError> {
    let mut env = swarmpilot_sim::VecEnv::new(sc, episodes, 1)
        .map_err(|e| TrainError::Config(e.to_string()))?;
    env.reset(seed);
    let b: Vec<f64> = (0..episodes)
        .filter_map(|e| delay_lower_bound(&env.view(e)).map(|b| b.mean_delay_s as f64))
        .collect();
    Ok(MeanCi::of(&b))
}

/// Evaluates `req.policy` on `req.episodes` episodes of `sc`: its metrics,
/// the diagnostics, the lower bound (optimal planner), the safety filter's
/// counts and the grouping sources, and the trace file when asked for.
pub fn run(sc: &Scenario, req: &EvalRequest) -> Result<EvalReport, TrainError> {
    let grouper = match &req.grouper {
        None => None,
        Some(cfg) => Some(crate::policy_io::base_grouper(cfg, None)?),
    };
    let mut policy = if req.memoryless {
        load_memoryless(&req.policy, grouper)?
    } else {
        load_policy_grouped(&req.policy, sc, req.seed, grouper)?
    };
    if req.action_jitter > 0.0 {
        policy = Box::new(JitteredPolicy::new(policy, req.action_jitter, req.seed));
    }
    let optimal = PolicyName::parse(&req.policy) == Some(PolicyName::Optimal);
    let delay_lower_bound_s = if optimal {
        Some(delay_bound(sc, req.episodes, req.seed)?)
    } else {
        None
    };
    // The filter wraps the policy (after any jitter: it filters what would
    // be flown).
    let mut report = if req.safety {
        let mut safe = SafePolicy::new(policy);
        let mut r = evaluate_request(sc, req, &mut safe)?;
        let share = |k: u64| k as f64 / safe.decisions.max(1) as f64;
        r.safety_filter = Some(FilterReport {
            decisions: safe.decisions,
            kept_in: safe.kept_in,
            kept_in_share: share(safe.kept_in),
            changed: safe.changed,
            changed_share: share(safe.changed),
            best_effort: safe.best_effort,
            best_effort_share: share(safe.best_effort),
        });
        r
    } else {
        evaluate_request(sc, req, policy.as_mut())?
    };
    report.delay_lower_bound_s = delay_lower_bound_s;
    Ok(report)
}

/// The episodes of `req` flown by `policy`, with their diagnostics and
/// (when asked for) the trace file.
fn evaluate_request(
    sc: &Scenario,
    req: &EvalRequest,
    policy: &mut dyn Policy,
) -> Result<EvalReport, TrainError> {
    let mut trace = req
        .trace
        .as_ref()
        .map(|_| Trace::new(req.episodes, policy.name()));
    let mut diagnostics = Diagnostics::new();
    let mut record = |ev: TraceEvent<'_>| {
        diagnostics.record(&ev);
        if let Some(t) = trace.as_mut() {
            t.record(ev)
        }
    };
    let ev = evaluate(sc, policy, req.episodes, req.seed, Some(&mut record))
        .map_err(|e| TrainError::Config(e.to_string()))?;
    let (per_episode, by_bearing) = diagnostics.finish();
    if let (Some(path), Some(t)) = (&req.trace, trace) {
        let buf = t.finish(&ev.episodes);
        crate::fsutil::write_atomic(path, &buf)
            .map_err(|e| TrainError::Io(format!("cannot write trace {}: {e}", path.display())))?;
    }
    Ok(EvalReport {
        scenario: sc.name.clone(),
        policy: policy.name().to_string(),
        episodes: req.episodes,
        seed: req.seed,
        metrics: summarise(&ev.episodes),
        diagnostics: summarise_diagnostics(&per_episode),
        by_bearing,
        delay_lower_bound_s: None,
        safety_filter: None,
        grouping: policy.grouping_sources(),
    })
}
