//! `swarmpilot study`: a controlled comparison of training configurations,
//! described by one spec file, planned, run and collected the way
//! `swarmpilot experiment` does.
//!
//! A spec (`studies/*.toml`) lists *arms*: a name, a scenario, the
//! [`TrainConfig`] keys it sets (`[arm.config]`) and the scenario fields it
//! overrides (`[arm.scenario_overrides]`, merged into the scenario's TOML).
//! Every arm is trained with `seeds` seeds (0, 1, …) and every final policy
//! is evaluated on the same `eval_episodes` episodes of `eval_seed`. An arm
//! with `policy = "local-greedy"` (or another planner) is not trained: it
//! is evaluated once on those episodes.
//!
//! - `--out DIR` plans (`DIR/study.toml`, one run directory per arm and
//!   seed with its `config.toml`, `scenario.toml` and `job.toml`), runs
//!   here (`--jobs` processes side by side, resumable: finished runs are
//!   skipped, interrupted ones resume from their checkpoint), and collects.
//! - `--plan DIR` only plans (with `commands.txt` and `slurm.sbatch`).
//! - `--collect DIR` writes `DIR/report.md`, `DIR/summary.json` and the
//!   learning-curve figures from whatever runs have finished.
//!
//! The run directories are `experiment` runs: `swarmpilot experiment
//! --run-one RUN_DIR` trains and evaluates each.

use super::eval::load_policy;
use super::experiment::{eval_json, failures, fmt_ci, run_all, sanitize, write_job_scripts, Job};
use super::CliError;
use crate::config::TrainConfig;
use crate::fsutil::write_atomic;
use crate::metrics::IterationMetrics;
use crate::plot::{self, Band, Comparison, Metric, Reference, RunSet, XAxis};
use crate::run_dir::read_metrics;
use crate::stats::{welch_p, MeanCi};
use clap::Args;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use swarmpilot_sim::Scenario;

/// Arguments of `swarmpilot study`.
#[derive(Debug, Args)]
pub struct StudyArgs {
    /// The study's spec file (for `--out` and `--plan`).
    #[arg(long, value_name = "SPEC.toml")]
    spec: Option<PathBuf>,
    /// Plan, run here and collect into this directory.
    #[arg(long, conflicts_with_all = ["plan", "collect"])]
    out: Option<PathBuf>,
    /// Only plan into this directory (commands.txt, slurm.sbatch).
    #[arg(long, conflicts_with = "collect")]
    plan: Option<PathBuf>,
    /// Build the report and figures of this directory from finished runs.
    #[arg(long)]
    collect: Option<PathBuf>,
    /// Only the arms whose names are listed (comma-separated), in the
    /// spec's order; the others stay planned.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Runs side by side with `--out` (each one process, one thread).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    jobs: u64,
}

fn default_eval_seed() -> u64 {
    1_000_000
}

/// A study spec.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudySpec {
    /// Title of the report.
    pub title: String,
    /// What the study asks (a paragraph for the report).
    #[serde(default)]
    pub question: String,
    /// Seeds per arm (0, 1, …), unless the arm says otherwise.
    pub seeds: u64,
    /// Training episodes per run, unless the arm says otherwise.
    pub episodes: u64,
    /// Evaluation episodes per final policy.
    pub eval_episodes: u64,
    /// Seed of the evaluation episodes (the same for every run).
    #[serde(default = "default_eval_seed")]
    pub eval_seed: u64,
    /// Planners evaluated on every scenario of the study, on the same
    /// episodes (`greedy`, `local-greedy`, `optimal`, `random`).
    #[serde(default)]
    pub references: Vec<String>,
    /// The arms, in report order.
    pub arm: Vec<Arm>,
}

/// One configuration of a study.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    /// Unique name (a directory name: letters, digits, `-`, `_`).
    pub name: String,
    /// Built-in scenario name or scenario file.
    pub scenario: String,
    /// What the arm changes, in words (the report's second column).
    #[serde(default)]
    pub note: String,
    /// The arm that the report tests this one against (Welch's p); none:
    /// no test.
    #[serde(default)]
    pub compare_to: Option<String>,
    /// A planner to evaluate instead of training (`local-greedy`, …).
    #[serde(default)]
    pub policy: Option<String>,
    /// Seeds (default: the study's).
    #[serde(default)]
    pub seeds: Option<u64>,
    /// Training episodes (default: the study's).
    #[serde(default)]
    pub episodes: Option<u64>,
    /// [`TrainConfig`] keys (a TOML table, as in a config file).
    #[serde(default)]
    pub config: toml::Table,
    /// Scenario fields, merged into the scenario's TOML (tables merge
    /// key by key).
    #[serde(default)]
    pub scenario_overrides: toml::Table,
}

/// Merges `over` into `base`, tables key by key, other values replaced.
fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

impl StudySpec {
    /// Reads and checks a spec file.
    pub fn load(path: &Path) -> Result<Self, CliError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| CliError::Input(format!("cannot read {}: {e}", path.display())))?;
        let s: StudySpec = toml::from_str(&text)
            .map_err(|e| CliError::Input(format!("{}: {e}", path.display())))?;
        s.check()
            .map_err(|e| CliError::Input(format!("{}: {e}", path.display())))?;
        Ok(s)
    }

    fn check(&self) -> Result<(), String> {
        if self.arm.is_empty() {
            return Err("a study needs at least one [[arm]]".into());
        }
        if self.eval_episodes == 0 || self.seeds == 0 || self.episodes == 0 {
            return Err("seeds, episodes and eval_episodes must be ≥ 1".into());
        }
        let mut names = std::collections::BTreeSet::new();
        for a in &self.arm {
            if sanitize(&a.name) != a.name || a.name.is_empty() {
                return Err(format!(
                    "arm name `{}`: use letters, digits, `-` and `_` only",
                    a.name
                ));
            }
            if !names.insert(a.name.clone()) {
                return Err(format!("arm `{}` is named twice", a.name));
            }
        }
        for a in &self.arm {
            if let Some(c) = &a.compare_to {
                if !names.contains(c) {
                    return Err(format!("arm `{}`: compare_to names no arm (`{c}`)", a.name));
                }
            }
            a.scenario().map_err(|e| format!("arm `{}`: {e}", a.name))?;
            if a.policy.is_none() {
                a.train_config(self, 0, "scenario.toml")
                    .map_err(|e| format!("arm `{}`: {e}", a.name))?;
            }
        }
        Ok(())
    }

    /// The run directories of every trained arm, seed-major (an early
    /// collect covers every arm with fewer seeds).
    fn runs(&self) -> Vec<(usize, u64, String)> {
        let most = self.arm.iter().map(|a| a.seeds(self)).max().unwrap_or(0);
        let mut out = Vec::new();
        for seed in 0..most {
            for (i, a) in self.arm.iter().enumerate() {
                if a.policy.is_none() && seed < a.seeds(self) {
                    out.push((i, seed, format!("runs/{}/seed{seed}", a.name)));
                }
            }
        }
        out
    }
}

impl Arm {
    fn seeds(&self, s: &StudySpec) -> u64 {
        self.seeds.unwrap_or(s.seeds)
    }

    /// The arm's scenario, overrides merged.
    fn scenario(&self) -> Result<Scenario, String> {
        let base = Scenario::load(&self.scenario).map_err(|e| e.to_string())?;
        if self.scenario_overrides.is_empty() {
            return Ok(base);
        }
        let mut t = toml::Table::try_from(&base).map_err(|e| e.to_string())?;
        merge(&mut t, &self.scenario_overrides);
        let text = toml::to_string(&t).map_err(|e| e.to_string())?;
        Scenario::from_toml(
            &text,
            &format!("{} with the overrides of its arm", self.scenario),
        )
        .map_err(|e| e.to_string())
    }

    /// The training config of seed `seed`, its scenario at `scenario_path`.
    fn train_config(
        &self,
        s: &StudySpec,
        seed: u64,
        scenario_path: &str,
    ) -> Result<TrainConfig, String> {
        let mut t = toml::Table::try_from(TrainConfig {
            episodes: self.episodes.unwrap_or(s.episodes),
            checkpoint_every: 25,
            ..TrainConfig::default()
        })
        .map_err(|e| e.to_string())?;
        merge(&mut t, &self.config);
        t.insert("seed".into(), toml::Value::Integer(seed as i64));
        t.insert("scenario".into(), toml::Value::String(scenario_path.into()));
        let text = toml::to_string(&t).map_err(|e| e.to_string())?;
        TrainConfig::from_toml(&text, "[arm.config]")
    }
}

fn io(p: &Path) -> impl Fn(std::io::Error) -> CliError + '_ {
    move |e| CliError::Runtime(format!("{}: {e}", p.display()))
}

/// Plans the study into `dir`: `study.toml`, and per run its
/// `scenario.toml`, `config.toml` (existing ones are kept) and `job.toml`.
fn write_plan(dir: &Path, spec: &StudySpec) -> Result<Vec<String>, CliError> {
    let spec_path = dir.join("study.toml");
    if spec_path.exists() {
        // A study may grow (new arms, more seeds); what its finished runs
        // were trained with may not change.
        let old = StudySpec::load(&spec_path)?;
        let changed = |o: &Arm| {
            spec.arm.iter().find(|a| a.name == o.name).is_none_or(|a| {
                Arm {
                    seeds: None,
                    ..a.clone()
                } != Arm {
                    seeds: None,
                    ..o.clone()
                }
            })
        };
        let same_runs = old.episodes == spec.episodes
            && old.eval_episodes == spec.eval_episodes
            && old.eval_seed == spec.eval_seed
            && !old.arm.iter().any(changed);
        if !same_runs {
            return Err(CliError::Input(format!(
                "{} holds another study ({}): a spec may add arms and seeds, but not change \
                 what existing arms train or how they are evaluated; use another directory",
                dir.display(),
                spec_path.display()
            )));
        }
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let text = toml::to_string(spec).expect("the spec serialises");
    write_atomic(
        &spec_path,
        format!("# swarmpilot study plan (written by `swarmpilot study`).\n\n{text}").as_bytes(),
    )
    .map_err(io(&spec_path))?;
    let mut dirs = Vec::new();
    for (i, seed, rel) in spec.runs() {
        let arm = &spec.arm[i];
        let rd = dir.join(&rel);
        std::fs::create_dir_all(&rd).map_err(io(&rd))?;
        let abs = std::fs::canonicalize(&rd).map_err(io(&rd))?;
        let sc_path = abs.join("scenario.toml");
        // Written once, like the config: a planned or finished run keeps
        // the scenario it was planned with when defaults change later.
        if !sc_path.exists() {
            let sc = arm.scenario().map_err(CliError::Input)?;
            let sc_text = toml::to_string(&sc).expect("a scenario serialises");
            write_atomic(&sc_path, sc_text.as_bytes()).map_err(io(&sc_path))?;
        }
        let sc_str = sc_path.display().to_string();
        let cpath = rd.join("config.toml");
        if !cpath.exists() {
            let cfg = arm
                .train_config(spec, seed, &sc_str)
                .map_err(CliError::Input)?;
            write_atomic(&cpath, cfg.to_toml().as_bytes()).map_err(io(&cpath))?;
        }
        let job = Job {
            label: arm.name.clone(),
            scenario: sc_str.clone(),
            seed,
            eval_scenarios: vec![sc_str],
            eval_episodes: spec.eval_episodes,
            eval_seed: spec.eval_seed,
            export: false,
            export_episodes: [0, 0],
        };
        let jpath = rd.join("job.toml");
        write_atomic(&jpath, toml::to_string(&job).expect("job").as_bytes()).map_err(io(&jpath))?;
        dirs.push(rel);
    }
    write_job_scripts(dir, &dirs, "study")?;
    Ok(dirs)
}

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

fn read_arm(dir: &Path, spec: &StudySpec, i: usize) -> Result<ArmResult, CliError> {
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
        let sc = arm.scenario().map_err(CliError::Input)?;
        let mut pol = load_policy(p, &sc, spec.eval_seed)?;
        let v = eval_json(&sc, pol.as_mut(), spec.eval_episodes, spec.eval_seed)?;
        r.push_eval(&v);
        r.seeds_done = 1;
        return Ok(r);
    }
    for seed in 0..arm.seeds(spec) {
        let rd = dir.join(format!("runs/{}/seed{seed}", arm.name));
        let rp = rd.join("result.json");
        if !rp.exists() {
            continue;
        }
        let text = std::fs::read_to_string(&rp).map_err(io(&rp))?;
        let v: Value = serde_json::from_str(&text)
            .map_err(|e| CliError::Input(format!("{}: {e}", rp.display())))?;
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

/// `p` for the report: three decimals, `< 0.001` below.
fn fmt_p(p: f64) -> String {
    if !p.is_finite() {
        "–".into()
    } else if p < 0.001 {
        "< 0.001".into()
    } else {
        format!("{p:.3}")
    }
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
fn diagnostics(sc: &str, sets: &[RunSet], dir: &Path) -> Result<String, CliError> {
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
        plot::compare_with(&owned, metric, &style, &dir.join(&fig)).map_err(CliError::Runtime)?;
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

/// Iterations at the end of a run its diagnostics are averaged over.
pub const DIAGNOSTIC_TAIL: usize = 10;

/// Writes `report.md`, `summary.json` and one learning-curve figure per
/// scenario (and the diagnostics' table and figures) from the finished runs.
pub fn collect(dir: &Path) -> Result<(), CliError> {
    let spec = StudySpec::load(&dir.join("study.toml"))?;
    let results: Vec<ArmResult> = (0..spec.arm.len())
        .map(|i| read_arm(dir, &spec, i))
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
    for sc_name in &scenarios {
        let sc = Scenario::load(sc_name)?;
        md.push_str(&format!("## {}\n\n", sc.name));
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
            .filter(|(_, a)| &a.scenario == sc_name)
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
        md.push_str(&delay_breakdown(&spec, &results, sc_name, &ref_evals));
        let sets: Vec<RunSet> = spec
            .arm
            .iter()
            .zip(&results)
            .filter(|(a, r)| &a.scenario == sc_name && !r.curves.is_empty())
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
                    .map_err(CliError::Runtime)?;
                md.push_str(&format!("![{} {stem}]({fig})\n\n", sc.name));
            }
            md.push_str(&diagnostics(&sc.name, &sets, dir)?);
        }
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
    eprintln!("swarmpilot: wrote {}", rp.display());
    Ok(())
}

/// Runs `swarmpilot study`.
pub fn run(a: StudyArgs) -> Result<(), CliError> {
    if let Some(d) = &a.collect {
        return collect(d);
    }
    let spec_path = a
        .spec
        .as_ref()
        .ok_or_else(|| CliError::Input("--out and --plan need --spec SPEC.toml".into()))?;
    let spec = StudySpec::load(spec_path)?;
    for o in &a.only {
        if !spec.arm.iter().any(|x| &x.name == o) {
            return Err(CliError::Input(format!(
                "--only {o}: the spec has no such arm"
            )));
        }
    }
    let Some(d) = a.out.as_ref().or(a.plan.as_ref()) else {
        return Err(CliError::Input(
            "say where: --out DIR (plan, run here, collect), --plan DIR or --collect DIR".into(),
        ));
    };
    let dirs = write_plan(d, &spec)?;
    if a.plan.is_some() {
        eprintln!(
            "swarmpilot: planned {} runs in {}: commands.txt, slurm.sbatch; then `swarmpilot study --collect {}`",
            dirs.len(),
            d.display(),
            d.display()
        );
        return Ok(());
    }
    let chosen: Vec<String> = if a.only.is_empty() {
        dirs
    } else {
        dirs.into_iter()
            .filter(|r| a.only.iter().any(|o| r.starts_with(&format!("runs/{o}/"))))
            .collect()
    };
    let failed = run_all(d, &chosen, a.jobs as usize)?;
    collect(d)?;
    failures(failed)
}
