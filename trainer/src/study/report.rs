//! A study's report: `report.md`, `summary.json` and the figures from the
//! finished runs, with CIs over seeds, Welch's p and the planners on the
//! same episodes.

use super::{Arm, StudySpec};
use crate::error::{io_at as io, TrainError};
use crate::evaluation::{eval_json, load_policy};
use crate::experiment::plan::sanitize;
use crate::experiment::report::{fill_readme, fmt_ci};
use crate::experiment::runner::read_result;
use crate::fsutil::write_atomic;
use crate::metrics::IterationMetrics;
use crate::plot::{self, Band, Comparison, Metric, Reference, RunSet, XAxis};
use crate::run_dir::read_metrics;
use crate::stats::{fmt_p, welch_p, MeanCi};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::Path;
use swarmpilot_sim::Scenario;

/// One metric over the seeds of an arm.
struct Sample {
    values: Vec<f64>,
}

impl Sample {
    fn ci(&self) -> MeanCi {
        MeanCi::of(&self.values)
    }
}

/// The metrics a report shows: (JSON key, column head, decimals).
const METRICS: [(&str, &str, usize); 4] = [
    ("coverage_rate", "coverage", 3),
    ("mean_inspection_delay_s", "delay (s)", 2),
    ("energy_j", "energy (J)", 0),
    ("episode_return", "return", 1),
];

/// The evaluation diagnostics a report shows (key in the evaluation's
/// `diagnostics`, column head, decimals): where the delay goes.
const EVAL_DIAGNOSTICS: [(&str, &str, usize); 7] = [
    ("discovery_s", "until in view (s)", 2),
    ("view_to_inspected_s", "in view → inspected (s)", 2),
    ("full_speed_share", "full speed", 2),
    ("approach_full_speed_share", "full speed, approaching", 2),
    ("approach_hover_share", "hovering, approaching", 3),
    ("heading_error_deg", "heading error (°)", 1),
    ("revisit_share", "repeated visits", 3),
];

/// An arm's results so far.
struct ArmResult {
    seeds_done: usize,
    /// Per metric key, the per-seed means.
    metrics: BTreeMap<&'static str, Sample>,
    /// Per evaluation diagnostic, the per-seed means (runs evaluated before
    /// the diagnostics existed have none).
    diagnostics: BTreeMap<&'static str, Sample>,
    curves: Vec<Vec<IterationMetrics>>,
    train_s: Vec<f64>,
}

impl ArmResult {
    /// Takes one evaluation's means (an `eval_json` object).
    fn push_eval(&mut self, v: &Value) {
        let mean = |m: Option<&Value>| m.and_then(|m| m.get("mean")).and_then(Value::as_f64);
        for (k, s) in self.metrics.iter_mut() {
            s.values.extend(mean(v.get(*k)));
        }
        for (k, s) in self.diagnostics.iter_mut() {
            s.values.extend(
                mean(v.get("diagnostics").and_then(|d| d.get(*k))).filter(|x| x.is_finite()),
            );
        }
    }
}

/// Arm `i`'s results from the run directories under `root/runs/`.
fn read_arm(root: &Path, spec: &StudySpec, i: usize) -> Result<ArmResult, TrainError> {
    let arm = &spec.arm[i];
    let mut r = ArmResult {
        seeds_done: 0,
        metrics: METRICS
            .iter()
            .map(|m| (m.0, Sample { values: Vec::new() }))
            .collect(),
        diagnostics: EVAL_DIAGNOSTICS
            .iter()
            .map(|m| (m.0, Sample { values: Vec::new() }))
            .collect(),
        curves: Vec::new(),
        train_s: Vec::new(),
    };
    if let Some(p) = &arm.policy {
        let sc = arm.scenario().map_err(TrainError::Config)?;
        let mut pol = load_policy(p, &sc, spec.eval_seed)?;
        let v = eval_json(&sc, pol.as_mut(), spec.eval_episodes, spec.eval_seed)?;
        r.push_eval(&v);
        r.seeds_done = 1;
        return Ok(r);
    }
    for seed in 0..arm.seeds(spec) {
        let rd = root.join(format!("runs/{}/seed{seed}", arm.name));
        let Some(v) = read_result(&rd)? else {
            continue;
        };
        let ev = v
            .get("eval")
            .and_then(Value::as_object)
            .and_then(|o| o.values().next())
            .cloned()
            .unwrap_or(Value::Null);
        r.push_eval(&ev);
        if let Some(t) = v["train"]["wall_s_this_process"].as_f64() {
            r.train_s.push(t);
        }
        r.curves.push(read_metrics(&rd)?);
        r.seeds_done += 1;
    }
    Ok(r)
}

/// The header and separator rows of a Markdown table: `first` columns,
/// then one per name.
fn table_head(first: &[&str], names: impl Iterator<Item = String>) -> String {
    let names: Vec<String> = names.collect();
    let mut md = String::from("|");
    for c in first
        .iter()
        .map(|c| c.to_string())
        .chain(names.iter().cloned())
    {
        md.push_str(&format!(" {c} |"));
    }
    md.push_str("\n|");
    for _ in 0..first.len() + names.len() {
        md.push_str("---|");
    }
    md.push('\n');
    md
}

/// The mechanism's diagnostics of the trained arms in `sets` that logged
/// them: a table of their values at the end of training (per run, the mean
/// of its last [`DIAGNOSTIC_TAIL`] iterations; then mean ± 95 % CI over
/// runs) and one figure per diagnostic over training. Empty if no arm
/// logged them (runs trained before they existed).
fn diagnostics(sc: &str, sets: &[RunSet], dir: &Path) -> Result<String, TrainError> {
    const DIAGNOSTICS: [(Metric, &str, &str); 4] = [
        (
            Metric::Redundancy,
            "redundancy",
            "pairs closing on one fault",
        ),
        (
            Metric::GroupRedundancy,
            "group-redundancy",
            "same-group pairs closing on one fault",
        ),
        (Metric::CosWithin, "cos-within", "latent cosine, same group"),
        (Metric::CosCross, "cos-cross", "latent cosine, other groups"),
    ];
    let tail = |run: &[IterationMetrics], m: Metric| {
        let v: Vec<f64> = run
            .iter()
            .rev()
            .take(DIAGNOSTIC_TAIL)
            .map(|r| m.of(r))
            .filter(|x| x.is_finite())
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    let logged: Vec<&RunSet> = sets
        .iter()
        .filter(|s| s.runs.iter().any(|r| tail(r, Metric::Redundancy).is_some()))
        .collect();
    if logged.is_empty() {
        return Ok(String::new());
    }
    let mut md = format!(
        "### The mechanism's diagnostics\n\nAt the end of training (per run the mean of its last \
         {DIAGNOSTIC_TAIL} iterations; mean ± 95 % CI over runs; – where not defined: one group has \
         no cross-group pairs). Pairs closing on one fault: two UAVs whose nearest open fault in \
         view is the same and whose velocity points at it, over the rollouts' states. Latent: the \
         configured contrastive target (MAPPO: its last hidden layer), on the first epoch's \
         minibatches.\n\n"
    );
    md.push_str(&table_head(
        &["arm", "runs"],
        DIAGNOSTICS.iter().map(|d| d.2.to_string()),
    ));
    for set in &logged {
        let runs: Vec<&Vec<IterationMetrics>> = set
            .runs
            .iter()
            .filter(|r| tail(r, Metric::Redundancy).is_some())
            .collect();
        md.push_str(&format!("| {} | {} |", set.label, runs.len()));
        for d in DIAGNOSTICS {
            let v: Vec<f64> = runs.iter().filter_map(|r| tail(r, d.0)).collect();
            md.push_str(&format!(" {} |", fmt_ci(&MeanCi::of(&v), v.len(), 3)));
        }
        md.push('\n');
    }
    md.push('\n');
    let owned: Vec<RunSet> = logged.into_iter().cloned().collect();
    for (metric, stem, _) in DIAGNOSTICS {
        let fig = format!("curves-{}-{stem}.png", sanitize(sc));
        let style = Comparison {
            title: format!("{sc} — {}", metric.caption()),
            x_axis: XAxis::Episodes,
            band: Band::Ci95,
            references: Vec::new(),
        };
        plot::compare_with(&owned, metric, &style, &dir.join(&fig)).map_err(TrainError::Failed)?;
        md.push_str(&format!("![{sc} {stem}]({fig})\n\n"));
    }
    Ok(md)
}

/// The evaluation diagnostics of one scenario's arms (those whose runs
/// recorded them) and references: where each policy's delay goes.
fn delay_breakdown(
    spec: &StudySpec,
    results: &[ArmResult],
    sc_name: &str,
    refs: &[(String, Value)],
) -> String {
    let arms: Vec<(&Arm, &ArmResult)> = spec
        .arm
        .iter()
        .zip(results)
        .filter(|(a, r)| a.scenario == sc_name && !r.diagnostics["discovery_s"].values.is_empty())
        .collect();
    if arms.is_empty() {
        return String::new();
    }
    let mut md = String::from(
        "### Where the delay goes\n\nFrom the same evaluation episodes (`swarmpilot eval --json`'s \
         `diagnostics`): a fault's delay is the time until it is first in view of a UAV plus the \
         time from then until it is inspected. Approaching: the UAV's nearest open fault is in \
         view but beyond the sensing range. Full speed: at least 95 % of v_max; hovering: below \
         5 %; heading error: the angle between an approaching UAV's move and the bearing to that \
         fault; repeated visits: entries into a cell (the sensing range's side) the team had \
         visited before. Cells: mean over seeds ± 95 % CI.\n\n",
    );
    md.push_str(&table_head(
        &["arm", "seeds"],
        EVAL_DIAGNOSTICS.iter().map(|d| d.1.to_string()),
    ));
    for (a, r) in arms {
        md.push_str(&format!(
            "| {} | {} |",
            a.name,
            r.diagnostics["discovery_s"].values.len()
        ));
        for (k, _, prec) in EVAL_DIAGNOSTICS {
            let s = &r.diagnostics[k];
            md.push_str(&format!(" {} |", fmt_ci(&s.ci(), s.values.len(), prec)));
        }
        md.push('\n');
    }
    for (name, v) in refs {
        md.push_str(&format!("| *{name}* | – |"));
        for (k, _, prec) in EVAL_DIAGNOSTICS {
            let x = v["diagnostics"][k]["mean"].as_f64().unwrap_or(f64::NAN);
            md.push_str(&format!(" {x:.prec$} |"));
        }
        md.push('\n');
    }
    md.push('\n');
    md
}

/// The scenario `name` as the study's runs trained on it: the
/// `scenario.toml` of the first run of an arm without overrides (the
/// planner references are evaluated on it, so a study rebuilds its report
/// under the settings it ran with, whatever today's defaults). When every
/// arm on it overrides something, the preset with the reward of the first
/// run that recorded one (the planners' return is then under that arm's
/// weights, which the spec names, not under today's); the preset as it is
/// when no run recorded a scenario.
fn trained_scenario(root: &Path, spec: &StudySpec, name: &str) -> Result<Scenario, TrainError> {
    let recorded = |arm: &crate::study::Arm| {
        (0..arm.seeds(spec))
            .map(|seed| root.join(format!("runs/{}/seed{seed}/scenario.toml", arm.name)))
            .find(|p| p.is_file())
    };
    let on_it = || {
        spec.arm
            .iter()
            .filter(|a| a.scenario == name && a.policy.is_none())
    };
    if let Some(p) = on_it()
        .filter(|a| a.scenario_overrides.is_empty())
        .find_map(recorded)
    {
        return Ok(Scenario::from_file(&p)?);
    }
    let mut sc = Scenario::load(name)?;
    if let Some(p) = on_it().find_map(recorded) {
        sc.reward = Scenario::from_file(&p)?.reward;
    }
    Ok(sc)
}

/// One scenario's part of the report: the arms' table with the planners,
/// where the delay goes, the learning curves and the diagnostics; with the
/// sections a README may quote, and each arm's and planner's summary.
fn scenario_section(
    dir: &Path,
    root: &Path,
    spec: &StudySpec,
    results: &[ArmResult],
    sc_name: &str,
    summary: &mut serde_json::Map<String, Value>,
) -> Result<(String, Vec<(String, String)>), TrainError> {
    let mut md = String::new();
    let mut sections = Vec::new();
    let sc = trained_scenario(root, spec, sc_name)?;
    md.push_str(&format!("## {}\n\n", sc.name));
    let table_at = md.len();
    md.push_str(&table_head(
        &["arm", "what it changes", "seeds"],
        METRICS
            .iter()
            .map(|m| m.1.to_string())
            .chain(["p (delay)".to_string()]),
    ));
    for (i, a) in spec
        .arm
        .iter()
        .enumerate()
        .filter(|(_, a)| a.scenario == sc_name)
    {
        let r = &results[i];
        md.push_str(&format!("| {} | {} | {} |", a.name, a.note, r.seeds_done));
        let mut row = serde_json::Map::new();
        for m in METRICS {
            let s = &r.metrics[m.0];
            md.push_str(&format!(" {} |", fmt_ci(&s.ci(), s.values.len(), m.2)));
            row.insert(
                m.0.into(),
                json!({"mean": s.ci().mean, "ci95": s.ci().ci95, "per_seed": s.values}),
            );
        }
        let p = a
            .compare_to
            .as_ref()
            .and_then(|c| spec.arm.iter().position(|x| &x.name == c))
            .map(|j| {
                welch_p(
                    &r.metrics["mean_inspection_delay_s"].values,
                    &results[j].metrics["mean_inspection_delay_s"].values,
                )
            });
        match (&a.compare_to, p) {
            (Some(c), Some(p)) => md.push_str(&format!(" {} vs {c} |\n", fmt_p(p))),
            _ => md.push_str(" |\n"),
        }
        row.insert("seeds".into(), json!(r.seeds_done));
        row.insert("p_delay".into(), json!(p.filter(|p| p.is_finite())));
        row.insert("train_s".into(), json!(r.train_s));
        summary.insert(a.name.clone(), Value::Object(row));
    }
    let mut refs = Vec::new();
    let mut ref_evals = Vec::new();
    for name in &spec.references {
        let Ok(mut pol) = load_policy(name, &sc, spec.eval_seed) else {
            continue;
        };
        let v = eval_json(&sc, pol.as_mut(), spec.eval_episodes, spec.eval_seed)?;
        md.push_str(&format!("| *{name}* | planner | – |"));
        for m in METRICS {
            let x = v[m.0]["mean"].as_f64().unwrap_or(f64::NAN);
            md.push_str(&format!(" {x:.*} |", m.2));
        }
        md.push_str(" |\n");
        refs.push(Reference {
            label: name.clone(),
            value: v["mean_inspection_delay_s"]["mean"]
                .as_f64()
                .unwrap_or(f64::NAN),
        });
        ref_evals.push((name.clone(), v.clone()));
        summary.insert(format!("{}/{name}", sc.name), v);
    }
    md.push('\n');
    let tag = sanitize(&sc.name);
    sections.push((format!("arms-{tag}"), md[table_at..].to_string()));
    let breakdown = delay_breakdown(spec, results, sc_name, &ref_evals);
    md.push_str(&breakdown);
    sections.push((format!("delay-{tag}"), breakdown));
    let sets: Vec<RunSet> = spec
        .arm
        .iter()
        .zip(results)
        .filter(|(a, r)| a.scenario == sc_name && !r.curves.is_empty())
        .map(|(a, r)| RunSet {
            label: a.name.clone(),
            runs: r.curves.clone(),
        })
        .collect();
    if !sets.is_empty() {
        for (metric, stem) in [(Metric::Delay, "delay"), (Metric::Reward, "return")] {
            let fig = format!("curves-{}-{stem}.png", sanitize(&sc.name));
            let style = Comparison {
                title: format!("{} — {}", sc.name, metric.caption()),
                x_axis: XAxis::Episodes,
                band: Band::Ci95,
                references: if metric == Metric::Delay {
                    refs.clone()
                } else {
                    Vec::new()
                },
            };
            plot::compare_with(&sets, metric, &style, &dir.join(&fig))
                .map_err(TrainError::Failed)?;
            md.push_str(&format!("![{} {stem}]({fig})\n\n", sc.name));
        }
        let diag = diagnostics(&sc.name, &sets, dir)?;
        md.push_str(&diag);
        sections.push((format!("diagnostics-{tag}"), diag));
    }
    Ok((md, sections))
}

/// Iterations at the end of a run its diagnostics are averaged over.
pub const DIAGNOSTIC_TAIL: usize = 10;

/// Writes `report.md`, `summary.json` and one learning-curve figure per
/// scenario (and the diagnostics' table and figures) from the finished
/// runs, and copies the report's tables into the folder's hand-written
/// `README.md` wherever it marks them: `<!-- collect:arms-SC -->` (the arms
/// and planners on scenario `SC`, e.g. `arms-5x12`), `delay-SC` (where the
/// delay goes) and `diagnostics-SC` (the mechanism's diagnostics), each
/// closed by its `<!-- /collect:… -->`.
pub fn collect(dir: &Path, progress: crate::progress::Reporter<'_>) -> Result<(), TrainError> {
    let spec = StudySpec::load(&dir.join("study.toml"))?;
    // The runs: `runs/` here, or the published archive.
    let runs = crate::pack::open(dir)?;
    let results: Vec<ArmResult> = (0..spec.arm.len())
        .map(|i| read_arm(runs.root(), &spec, i))
        .collect::<Result<_, _>>()?;
    let mut scenarios: Vec<String> = Vec::new();
    for a in &spec.arm {
        if !scenarios.contains(&a.scenario) {
            scenarios.push(a.scenario.clone());
        }
    }
    let mut md = format!("# {}\n\n", spec.title);
    if !spec.question.is_empty() {
        md.push_str(&format!("{}\n\n", spec.question.trim()));
    }
    md.push_str(&format!(
        "Written by `swarmpilot study --collect` from the runs in this directory ({} of {} \
         trained runs finished). Each trained arm: {} seeds unless noted, {} training episodes \
         unless noted; every final policy (float) on the same {} evaluation episodes (seed {}). \
         Cells: mean over seeds ± 95 % CI (Student's t); p: Welch's test of the delay against \
         the arm named. References: the planners on the same episodes.\n\n",
        results
            .iter()
            .zip(&spec.arm)
            .filter(|(_, a)| a.policy.is_none())
            .map(|(r, _)| r.seeds_done)
            .sum::<usize>(),
        spec.runs().len(),
        spec.seeds,
        spec.episodes,
        spec.eval_episodes,
        spec.eval_seed
    ));
    let mut summary = serde_json::Map::new();
    // The sections a hand-written README may hold between markers.
    let mut sections: Vec<(String, String)> = Vec::new();
    for sc_name in &scenarios {
        let (text, quoted) =
            scenario_section(dir, runs.root(), &spec, &results, sc_name, &mut summary)?;
        md.push_str(&text);
        sections.extend(quoted);
    }
    md.push_str(
        "Each run's directory holds its `config.toml` (every hyperparameter), `scenario.toml`, \
         `metrics.jsonl` (one line per iteration) and `result.json` (the evaluation).\n",
    );
    let rp = dir.join("report.md");
    write_atomic(&rp, md.as_bytes()).map_err(io(&rp))?;
    let sp = dir.join("summary.json");
    let text = serde_json::to_string_pretty(&Value::Object(summary)).expect("summary");
    write_atomic(&sp, text.as_bytes()).map_err(io(&sp))?;
    progress(crate::progress::Progress::Wrote {
        path: &rp,
        figures: None,
        runs: None,
    });
    if let Some(path) = fill_readme(dir, &sections)? {
        progress(crate::progress::Progress::Filled { path: &path });
    }
    Ok(())
}
