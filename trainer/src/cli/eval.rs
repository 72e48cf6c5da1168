//! `swarmpilot eval`: metrics of a policy over many episodes.

use super::CliError;
use crate::evaluation::{
    diagnostics_json, load_policy_grouped, summarise, summarise_diagnostics, PolicyName, Trace,
};
use crate::stats::MeanCi;
use clap::Args;
use serde_json::{json, Value};
use std::io::Write;
use std::path::PathBuf;
use swarmpilot_sim::baselines::{
    delay_lower_bound, evaluate, JitteredPolicy, Policy, SafePolicy, TraceEvent,
};
use swarmpilot_sim::diagnostics::Diagnostics;
use swarmpilot_sim::Scenario;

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
    /// shaped as the policy was trained (its number of groups and
    /// numbering), and their sources counted.
    #[command(flatten)]
    grouper: super::group::GrouperArgs,
    /// Fly the policy behind the runtime's safety filter (the bridge's):
    /// each UAV's velocity is changed to the nearest one that keeps it 2×
    /// the collision distance from the others over the next step, out of
    /// the zones and in the area. The report says how often it acted.
    #[arg(long)]
    safety: bool,
    /// Fly a recurrent policy with its memory reset before every step
    /// (the same network, remembering nothing): beside a normal run on the
    /// same episodes, what its memory is worth. An error for a policy
    /// without memory.
    #[arg(long)]
    memoryless: bool,
}

fn parse_jitter(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        Ok(_) => Err("must be between 0 and 1".into()),
        Err(e) => Err(e.to_string()),
    }
}

/// Runs `swarmpilot eval`.
pub fn run(a: EvalArgs) -> Result<(), CliError> {
    let sc = Scenario::load(&a.scenario)?;
    let episodes = a.episodes as usize;
    let grouper = match a.grouper.grouper {
        None => None,
        Some(_) => {
            let mut cfg = crate::config::TrainConfig::default();
            a.grouper.apply(&mut cfg);
            cfg.validate().map_err(CliError::Input)?;
            Some(crate::policy_io::base_grouper(&cfg, None)?)
        }
    };
    let mut policy = if a.memoryless {
        crate::evaluation::load_memoryless(&a.policy, grouper)?
    } else {
        load_policy_grouped(&a.policy, &sc, a.seed, grouper)?
    };
    if a.action_jitter > 0.0 {
        policy = Box::new(JitteredPolicy::new(policy, a.action_jitter, a.seed));
    }
    let optimal = PolicyName::parse(&a.policy) == Some(PolicyName::Optimal);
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
    // The filter wraps the policy (after any jitter: it filters what would
    // be flown).
    let (mut plain, mut safe) = if a.safety {
        (None, Some(SafePolicy::new(policy)))
    } else {
        (Some(policy), None)
    };
    let policy: &mut dyn Policy = match (&mut plain, &mut safe) {
        (Some(p), _) => p.as_mut(),
        (None, Some(s)) => s,
        (None, None) => unreachable!("one of the two is set"),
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
    let ev = evaluate(&sc, policy, episodes, a.seed, Some(&mut record))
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
    let filter = safe.as_ref().map(|s| {
        let share = |k: u64| k as f64 / s.decisions.max(1) as f64;
        json!({
            "decisions": s.decisions,
            "kept_in": s.kept_in,
            "kept_in_share": share(s.kept_in),
            "changed": s.changed,
            "changed_share": share(s.changed),
            "best_effort": s.best_effort,
            "best_effort_share": share(s.best_effort),
        })
    });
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
        if let Some(f) = &filter {
            obj.insert("safety_filter".into(), f.clone());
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
        if let Some(f) = &filter {
            text.push_str(&format!(
                "  safety filter: changed {} of {} velocities ({:.1} %), no safe one for {}; \
                 {} only to stay in the area\n",
                f["changed"],
                f["decisions"],
                100.0 * f["changed_share"].as_f64().unwrap_or(0.0),
                f["best_effort"],
                f["kept_in"]
            ));
        }
        if !sources.is_empty() {
            let list: Vec<String> = sources.iter().map(|(k, v)| format!("{k} {v}")).collect();
            text.push_str(&format!("  groupings: {}\n", list.join(", ")));
        }
        out.write_all(text.as_bytes())
            .map_err(|e| CliError::Runtime(e.to_string()))?;
    }
    Ok(())
}
