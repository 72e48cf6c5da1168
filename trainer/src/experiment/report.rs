//! Collecting an experiment: `report.md` and the figures from whatever
//! runs have finished, with the planners on the same episodes.

use super::plan::{read_experiment, sanitize};
use super::runner::read_result;
use super::{ablation_effect, Experiment, PlannedRun, ABLATIONS};
use crate::error::{io_at as io, TrainError};
use crate::evaluation::{eval_json, fly};
use crate::fsutil::write_atomic;
use crate::metrics::IterationMetrics;
use crate::plot::{self, Band, Bar, Comparison, Metric, Reference, RunSet, XAxis};
use crate::run_dir::read_metrics;
use crate::stats::{fmt_p, one_sample_p, welch_p, MeanCi};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use swarmpilot_sim::baselines::{GreedyPolicy, LocalGreedyPolicy, OptimalPolicy, RandomPolicy};
use swarmpilot_sim::Scenario;

/// A finished run, read back.
struct Finished {
    run: PlannedRun,
    result: Value,
    metrics: Vec<IterationMetrics>,
}

/// The finished runs of `exp`, their directories under `root`.
fn load_finished(root: &Path, exp: &Experiment) -> Result<Vec<Finished>, TrainError> {
    let mut out = Vec::new();
    for r in &exp.runs {
        let rd = root.join(&r.dir);
        let Some(result) = read_result(&rd)? else {
            continue;
        };
        out.push(Finished {
            run: r.clone(),
            result,
            metrics: read_metrics(&rd)?,
        });
    }
    Ok(out)
}

/// A metric's mean in an evaluation object (`eval.<scenario>.<key>.mean`).
fn eval_mean(v: &Value, key: &str) -> Option<f64> {
    v.get(key)?.get("mean")?.as_f64()
}

/// The scenario `name` as the experiment's runs trained on it: the
/// `scenario.toml` of its first finished run, so that the planners (and
/// the return levels they set) are those of the settings the runs had,
/// whatever today's defaults are. A scenario no run trained on (a
/// transfer target) is the preset with the reward the runs trained with;
/// the preset as it is when no run recorded a scenario.
fn trained_scenario(root: &Path, fin: &[Finished], name: &str) -> Result<Scenario, TrainError> {
    let recorded = |f: &&Finished| root.join(&f.run.dir).join("scenario.toml").is_file();
    let load = |f: &Finished| Scenario::from_file(&root.join(&f.run.dir).join("scenario.toml"));
    if let Some(f) = fin
        .iter()
        .filter(|f| f.run.job.scenario == name)
        .find(recorded)
    {
        return Ok(load(f)?);
    }
    let mut sc = Scenario::load(name)?;
    if let Some(f) = fin.iter().find(recorded) {
        sc.reward = load(f)?.reward;
    }
    Ok(sc)
}

/// The scripted references of a scenario: greedy, local-greedy (the
/// decentralised planner on the runtime's observation), random and
/// (≤ 3 × 8) the optimum, each evaluated on the runs' evaluation episodes,
/// on the scenario as the runs trained on it ([`trained_scenario`]).
fn references(sc: &Scenario, exp: &Experiment) -> Result<Vec<(String, Value)>, TrainError> {
    let mut out = Vec::new();
    let mut g = GreedyPolicy::new();
    out.push((
        "greedy".to_string(),
        eval_json(sc, &mut g, exp.eval_episodes, exp.eval_seed)?,
    ));
    let mut lg = LocalGreedyPolicy::new();
    out.push((
        "local-greedy".to_string(),
        eval_json(sc, &mut lg, exp.eval_episodes, exp.eval_seed)?,
    ));
    let mut r = RandomPolicy::new(exp.eval_seed);
    out.push((
        "random".to_string(),
        eval_json(sc, &mut r, exp.eval_episodes, exp.eval_seed)?,
    ));
    if let Ok(mut o) = OptimalPolicy::new(sc) {
        out.push((
            "optimal".to_string(),
            eval_json(sc, &mut o, exp.eval_episodes, exp.eval_seed)?,
        ));
    }
    Ok(out)
}

/// `mean ± ci` over `n` values (the mean alone for one value).
pub fn fmt_ci(m: &MeanCi, n: usize, prec: usize) -> String {
    if !m.mean.is_finite() || n == 0 {
        return "–".into();
    }
    if n > 1 && m.ci95.is_finite() {
        format!("{:.*} ± {:.*}", prec, m.mean, prec, m.ci95)
    } else {
        format!("{:.*}", prec, m.mean)
    }
}

/// [`fmt_ci`] of an [`over_seeds`] result.
fn fmt_seeds(x: (MeanCi, usize), prec: usize) -> String {
    fmt_ci(&x.0, x.1, prec)
}

/// Each seed's mean of one evaluation metric (the float policy's on
/// `scenario`, or its int8 blob's on its own scenario).
fn seed_values(runs: &[&Finished], scenario: &str, key: &str, int8: bool) -> Vec<f64> {
    runs.iter()
        .filter_map(|f| {
            let v = if int8 {
                f.result.get("int8")
            } else {
                f.result.get("eval")?.get(scenario)
            };
            eval_mean(v?, key)
        })
        .collect()
}

/// Mean ± 95 % CI over seeds of one evaluation metric.
fn over_seeds(runs: &[&Finished], scenario: &str, key: &str, int8: bool) -> (MeanCi, usize) {
    let xs = seed_values(runs, scenario, key, int8);
    (MeanCi::of(&xs), xs.len())
}

/// The moving mean (window 5 iterations) of the return, and the env steps
/// at the first iteration where it reaches `level`.
pub fn samples_to_reach(metrics: &[IterationMetrics], level: f64) -> Option<u64> {
    const W: usize = 5;
    let pts: Vec<(u64, f64)> = metrics
        .iter()
        .filter(|m| m.reward.is_finite())
        .map(|m| (m.env_steps, m.reward))
        .collect();
    for i in 0..pts.len() {
        let lo = i.saturating_sub(W - 1);
        let w = &pts[lo..=i];
        let mean = w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64;
        if mean >= level {
            return Some(pts[i].0);
        }
    }
    None
}

const METRICS: [(&str, &str, usize); 4] = [
    ("coverage_rate", "coverage", 3),
    ("mean_inspection_delay_s", "delay (s)", 2),
    ("energy_j", "energy (J)", 0),
    ("episode_return", "return", 1),
];

/// What every section of the report reads: the plan, the finished runs,
/// the planners' evaluations and where the figures go.
struct Collected<'a> {
    exp: &'a Experiment,
    fin: &'a [Finished],
    /// The runs' root (`runs/` here, or the unpacked archive).
    root: &'a Path,
    fig: PathBuf,
    /// Whether the run directories are there to link to (not packed).
    linked: bool,
    /// The planners on every scenario the report names.
    refs: BTreeMap<String, Vec<(String, Value)>>,
}

impl Collected<'_> {
    /// The finished runs of `label` on `sc`.
    fn of(&self, sc: &str, label: &str) -> Vec<&Finished> {
        self.fin
            .iter()
            .filter(|f| f.run.job.scenario == sc && f.run.job.label == label)
            .collect()
    }

    /// A planner's mean of `key` on `sc`.
    fn ref_mean(&self, sc: &str, name: &str, key: &str) -> Option<f64> {
        self.refs
            .get(sc)?
            .iter()
            .find(|(n, _)| n == name)
            .and_then(|(_, v)| eval_mean(v, key))
    }
}

/// `swarmpilot experiment --collect`: report.md and the figures from the finished runs.
pub fn collect(dir: &Path, progress: crate::progress::Reporter<'_>) -> Result<(), TrainError> {
    let exp = read_experiment(dir)?;
    // The runs: `runs/` here, or the published archive.
    let runs = crate::pack::open(dir)?;
    let fin = load_finished(runs.root(), &exp)?;
    let fig = dir.join("figures");
    std::fs::create_dir_all(&fig).map_err(io(&fig))?;
    // Reference policies per scenario.
    let mut refs = BTreeMap::new();
    let mut all_sc: Vec<String> = exp.scenarios.clone();
    for s in exp.transfer_to.iter().chain([&exp.ablations_on]) {
        if !s.is_empty() && !all_sc.contains(s) {
            all_sc.push(s.clone());
        }
    }
    for s in &all_sc {
        let sc = trained_scenario(runs.root(), &fin, s)?;
        refs.insert(s.clone(), references(&sc, &exp)?);
    }
    let c = Collected {
        exp: &exp,
        fin: &fin,
        root: runs.root(),
        fig,
        linked: dir.join("runs").is_dir(),
        refs,
    };
    curve_figures(&c)?;
    let episodes_md = episode_figures(&c)?;
    let sections: Vec<(&str, String)> = vec![
        ("header", header(&c)),
        ("figures", figures_section(&c, &episodes_md)),
        ("table-ii", table_ii(&c)),
        ("final-policies", final_policies(&c)),
        ("ablations", ablations(&c)?),
        ("int8", int8_section(&c)),
        ("transfer", transfer_section(&c)),
        ("tests", tests_section(&c)),
        ("runs", runs_section(&c)),
    ];
    let md: String = sections.iter().map(|(_, text)| text.as_str()).collect();
    let rp = dir.join("report.md");
    write_atomic(&rp, md.as_bytes()).map_err(io(&rp))?;
    let filled = fill_readme(dir, &sections)?;
    progress(crate::progress::Progress::Wrote {
        path: &rp,
        figures: Some(&c.fig),
        runs: Some((fin.len(), exp.runs.len())),
    });
    if let Some(path) = filled {
        progress(crate::progress::Progress::Filled { path: &path });
    }
    Ok(())
}

/// The marker lines around a section of the report copied into a
/// hand-written page: `<!-- collect:NAME -->` and `<!-- /collect:NAME -->`.
fn markers(name: &str) -> (String, String) {
    (
        format!("<!-- collect:{name} -->"),
        format!("<!-- /collect:{name} -->"),
    )
}

/// `text` with what lies between the markers of section `name` replaced
/// by `content`; `text` unchanged when it has no such markers, an error
/// when it has one without the other or in the wrong order.
pub fn fill_marked(text: &str, name: &str, content: &str) -> Result<String, String> {
    let (begin, end) = markers(name);
    match (text.find(&begin), text.find(&end)) {
        (None, None) => Ok(text.to_string()),
        (Some(b), Some(e)) if b < e => {
            let head = &text[..b + begin.len()];
            Ok(format!("{head}\n\n{}\n\n{}", content.trim(), &text[e..]))
        }
        _ => Err(format!(
            "the markers {begin} and {end} must both be there, in that order"
        )),
    }
}

/// Copies the report's sections into the directory's hand-written
/// `README.md` between their markers ([`fill_marked`]), so the page's
/// tables are the data's; a README without markers is left alone.
/// Returns the page when it changed.
pub(crate) fn fill_readme<S: AsRef<str>>(
    dir: &Path,
    sections: &[(S, String)],
) -> Result<Option<PathBuf>, TrainError> {
    let path = dir.join("README.md");
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let mut out = text.clone();
    for (name, content) in sections {
        out = fill_marked(&out, name.as_ref(), content)
            .map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))?;
    }
    if out == text {
        return Ok(None);
    }
    write_atomic(&path, out.as_bytes()).map_err(io(&path))?;
    Ok(Some(path))
}

/// The title and what the report is written from.
fn header(c: &Collected<'_>) -> String {
    let exp = c.exp;
    let mut md = String::new();
    md.push_str("# swarmpilot experiment report\n\n");
    md.push_str(&format!(
        "Written by `swarmpilot experiment --collect` from the runs finished so far: **{} of {}**. \
         Budget `{:?}`, {} seed(s) per configuration, {} evaluation episodes per policy \
         (evaluation seed {}, the same episodes for every policy). Means are over seeds \
         (each seed's mean over its evaluation episodes), ± the 95 % confidence interval \
         (Student's t) over seeds; a value without ± comes from one seed.\n\n",
        c.fin.len(),
        exp.runs.len(),
        exp.budget,
        exp.seeds,
        exp.eval_episodes,
        exp.eval_seed,
    ));
    md
}

/// The learning curves per scenario and the energy bars.
fn curve_figures(c: &Collected<'_>) -> Result<(), TrainError> {
    let exp = c.exp;
    let mut energy_groups = Vec::new();
    for sc in &exp.scenarios {
        let sets: Vec<RunSet> = exp
            .algos
            .iter()
            .map(|label| RunSet {
                label: label.clone(),
                runs: c.of(sc, label).iter().map(|f| f.metrics.clone()).collect(),
            })
            .filter(|s| !s.runs.is_empty())
            .collect();
        for (metric, key, name) in [
            (Metric::Reward, "episode_return", "reward"),
            (Metric::Delay, "mean_inspection_delay_s", "delay"),
            (Metric::Coverage, "coverage_rate", "coverage"),
        ] {
            let mut references = Vec::new();
            for r in ["greedy", "local-greedy", "optimal"] {
                if let Some(v) = c.ref_mean(sc, r, key) {
                    references.push(Reference {
                        label: format!("{r} planner"),
                        value: v,
                    });
                }
            }
            let style = Comparison {
                title: format!(
                    "{sc}: {} (training episodes; mean, 95 % band over seeds)",
                    metric.caption()
                ),
                x_axis: XAxis::EnvSteps,
                band: Band::Ci95,
                references,
            };
            plot::compare_with(
                &sets,
                metric,
                &style,
                &c.fig.join(format!("{name}_{}.png", sanitize(sc))),
            )
            .map_err(TrainError::Failed)?;
        }
        let mut bars: Vec<Bar> = exp
            .algos
            .iter()
            .map(|label| {
                let (m, _) = over_seeds(&c.of(sc, label), sc, "energy_j", false);
                Bar {
                    label: label.clone(),
                    mean: m.mean,
                    ci95: if m.ci95.is_finite() { m.ci95 } else { 0.0 },
                }
            })
            .collect();
        if let Some(v) = c.ref_mean(sc, "greedy", "energy_j") {
            bars.push(Bar {
                label: "greedy planner".into(),
                mean: v,
                ci95: 0.0,
            });
        }
        energy_groups.push((sc.clone(), bars));
    }
    plot::grouped_bars(
        &energy_groups,
        "energy per episode (J)",
        "Energy of the final policies (evaluation; mean, 95 % CI over seeds)",
        &c.fig.join("energy.png"),
    )
    .map_err(TrainError::Failed)
}

/// One evaluation episode per scenario: the best finished run (lowest
/// mean delay on its own scenario) beside local-greedy; the list of them.
fn episode_figures(c: &Collected<'_>) -> Result<String, TrainError> {
    let mut episodes_md = String::new();
    for sc in &c.exp.scenarios {
        let best = c
            .fin
            .iter()
            .filter(|f| f.run.job.scenario == *sc && f.run.job.label != "qmix")
            .filter_map(|f| {
                let d = eval_mean(f.result.get("eval")?.get(sc)?, "mean_inspection_delay_s")?;
                Some((d, f))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let Some((delay, f)) = best else { continue };
        let scenario = Scenario::load(sc)?;
        let run_dir = c.root.join(&f.run.dir);
        // A published run keeps its int8 blob, not its checkpoint: the
        // figure flies what the folder holds, and says which.
        let (spec, flown) = if crate::run_dir::checkpoint_path(&run_dir).is_file() {
            (run_dir.clone(), "float policy")
        } else if run_dir.join("policy.blob").is_file() {
            (run_dir.join("policy.blob"), "int8 blob")
        } else {
            continue;
        };
        let mut learned = fly(&spec.display().to_string(), &scenario, c.exp.eval_seed, 0)?;
        // Named by the run, not by where it was read (an unpacked archive
        // lives in a temporary directory): the figure rebuilds byte for byte.
        learned.policy = format!("{} ({flown})", f.run.dir);
        let flights = vec![learned, fly("local-greedy", &scenario, c.exp.eval_seed, 0)?];
        let name = format!("episode_{}.png", sanitize(sc));
        crate::render::render(&flights, &c.fig.join(&name), 120)
            .map_err(|e| TrainError::Failed(format!("render: {e}")))?;
        let run = if c.linked {
            format!("[{d}]({d})", d = f.run.dir)
        } else {
            format!("`{}`", f.run.dir)
        };
        episodes_md.push_str(&format!(
            "- {sc}: {run} (best run, mean delay {delay:.2} s; its {flown}) beside \
             local-greedy, evaluation episode 0: ![{sc}](figures/{name})\n"
        ));
    }
    Ok(episodes_md)
}

/// The figures' section: the episodes and the curves' links.
fn figures_section(c: &Collected<'_>, episodes_md: &str) -> String {
    let mut md = String::new();
    md.push_str("## Figures\n\n");
    if !episodes_md.is_empty() {
        md.push_str("One episode per scenario:\n\n");
        md.push_str(episodes_md);
        md.push('\n');
    }
    for sc in &c.exp.scenarios {
        let s = sanitize(sc);
        md.push_str(&format!(
            "- {sc}: [reward](figures/reward_{s}.png), [inspection delay](figures/delay_{s}.png), \
             [coverage](figures/coverage_{s}.png)\n"
        ));
    }
    md.push_str("- [energy per scenario](figures/energy.png)\n\n");
    md.push_str("Curves are the training episodes' values against env steps (samples); the dashed \
                 lines are the greedy planner and, on 3×8, the optimal planner on the evaluation episodes.\n\n");
    md
}

/// Table II: env steps until the training return reaches each level.
fn table_ii(c: &Collected<'_>) -> String {
    let mut md = String::new();
    md.push_str("## Samples to reach a reward level (Table II)\n\n");
    md.push_str("Levels between the random policy's return R_rand and the greedy planner's R_greedy on \
                 the evaluation episodes: L(p) = R_rand + p·(R_greedy − R_rand). A run reaches a level \
                 when the moving mean of its training return over 5 iterations does; the entry is the \
                 env steps (samples) by then, mean ± 95 % CI over the seeds that reached it, and how \
                 many did.\n\n");
    let ps = [0.5, 0.75, 0.9, 1.0];
    for sc in &c.exp.scenarios {
        let (Some(rr), Some(rg)) = (
            c.ref_mean(sc, "random", "episode_return"),
            c.ref_mean(sc, "greedy", "episode_return"),
        ) else {
            continue;
        };
        md.push_str(&format!(
            "### {sc} (R_rand = {rr:.1}, R_greedy = {rg:.1})\n\n| algorithm |"
        ));
        for p in ps {
            md.push_str(&format!(" L({p}) = {:.1} |", rr + p * (rg - rr)));
        }
        md.push_str("\n|---|");
        for _ in ps {
            md.push_str("---|");
        }
        md.push('\n');
        for label in &c.exp.algos {
            let runs = c.of(sc, label);
            if runs.is_empty() {
                continue;
            }
            md.push_str(&format!("| {label} |"));
            for p in ps {
                let level = rr + p * (rg - rr);
                let xs: Vec<f64> = runs
                    .iter()
                    .filter_map(|f| samples_to_reach(&f.metrics, level))
                    .map(|s| s as f64)
                    .collect();
                if xs.is_empty() {
                    md.push_str(&format!(" not reached (0/{}) |", runs.len()));
                } else {
                    md.push_str(&format!(
                        " {} ({}/{}) |",
                        fmt_ci(&MeanCi::of(&xs), xs.len(), 0),
                        xs.len(),
                        runs.len()
                    ));
                }
            }
            md.push('\n');
        }
        md.push('\n');
    }
    md
}

/// One table of final-policy metrics on `sc`: the rows, then the planners.
fn metrics_table(c: &Collected<'_>, md: &mut String, sc: &str, rows: &[(String, Vec<&Finished>)]) {
    md.push_str("| policy | runs |");
    for (_, name, _) in METRICS {
        md.push_str(&format!(" {name} |"));
    }
    md.push_str("\n|---|---|");
    for _ in METRICS {
        md.push_str("---|");
    }
    md.push('\n');
    for (label, runs) in rows {
        if runs.is_empty() {
            continue;
        }
        md.push_str(&format!("| {label} | {} |", runs.len()));
        for (key, _, prec) in METRICS {
            md.push_str(&format!(
                " {} |",
                fmt_seeds(over_seeds(runs, sc, key, false), prec)
            ));
        }
        md.push('\n');
    }
    for r in ["greedy", "local-greedy", "optimal", "random"] {
        if c.ref_mean(sc, r, "coverage_rate").is_none() {
            continue;
        }
        let name = if r == "random" {
            "random policy".to_string()
        } else {
            format!("{r} planner")
        };
        md.push_str(&format!("| {name} | – |"));
        for (key, _, prec) in METRICS {
            let v = c.ref_mean(sc, r, key).unwrap_or(f64::NAN);
            md.push_str(&format!(" {v:.prec$} |"));
        }
        md.push('\n');
    }
    md.push('\n');
}

/// The final policies of every algorithm, per scenario.
fn final_policies(c: &Collected<'_>) -> String {
    let mut md = String::new();
    md.push_str("## Final policies (evaluation)\n\n");
    for sc in &c.exp.scenarios {
        md.push_str(&format!("### {sc}\n\n"));
        let rows: Vec<(String, Vec<&Finished>)> = c
            .exp
            .algos
            .iter()
            .map(|l| (l.clone(), c.of(sc, l)))
            .collect();
        metrics_table(c, &mut md, sc, &rows);
    }
    md
}

/// MAPPO-LLM with each component switched off, beside all and none.
fn ablations(c: &Collected<'_>) -> Result<String, TrainError> {
    let mut md = String::new();
    if c.exp.ablations_on.is_empty() {
        return Ok(md);
    }
    let sc = c.exp.ablations_on.clone();
    md.push_str(&format!("## Ablations of MAPPO-LLM on {sc}\n\n"));
    let mut rows = vec![(
        "mappo-llm (all components)".to_string(),
        c.of(&sc, "mappo-llm"),
    )];
    for x in ABLATIONS {
        rows.push((
            format!("mappo-llm --{x} ({})", ablation_effect(x)),
            c.of(&sc, &format!("mappo-llm--{x}")),
        ));
    }
    rows.push((
        "mappo (groups, embedding, contrastive loss, group critic and message all off)".to_string(),
        c.of(&sc, "mappo"),
    ));
    metrics_table(c, &mut md, &sc, &rows);
    let sets: Vec<RunSet> = rows
        .iter()
        .map(|(l, r)| RunSet {
            label: l.clone(),
            runs: r.iter().map(|f| f.metrics.clone()).collect(),
        })
        .filter(|s| !s.runs.is_empty())
        .collect();
    let style = Comparison {
        title: format!("{sc}: ablations, coverage (mean, 95 % band over seeds)"),
        x_axis: XAxis::EnvSteps,
        band: Band::Ci95,
        references: Vec::new(),
    };
    let p = c.fig.join(format!("ablations_{}.png", sanitize(&sc)));
    plot::compare_with(&sets, Metric::Coverage, &style, &p).map_err(TrainError::Failed)?;
    md.push_str(&format!(
        "Curves: [ablations](figures/ablations_{}.png)\n\n",
        sanitize(&sc)
    ));
    Ok(md)
}

/// The int8 blob against its float policy on the same episodes.
fn int8_section(c: &Collected<'_>) -> String {
    let mut md = String::new();
    md.push_str("## int8 blob vs float policy\n\n");
    md.push_str("The float checkpoint and its exported int8 blob (through the runtime) on the same \
                 evaluation episodes; the gap is (int8 − float) / float of the seed means.\n\n\
                 | scenario | policy | runs | coverage float | coverage int8 | delay float (s) | delay int8 (s) | delay gap |\n\
                 |---|---|---|---|---|---|---|---|\n");
    for sc in &c.exp.scenarios {
        for label in &c.exp.algos {
            let runs: Vec<&Finished> = c
                .of(sc, label)
                .into_iter()
                .filter(|f| f.result.get("int8").is_some_and(|v| !v.is_null()))
                .collect();
            if runs.is_empty() {
                continue;
            }
            let cf = over_seeds(&runs, sc, "coverage_rate", false);
            let ci = over_seeds(&runs, sc, "coverage_rate", true);
            let df = over_seeds(&runs, sc, "mean_inspection_delay_s", false);
            let di = over_seeds(&runs, sc, "mean_inspection_delay_s", true);
            md.push_str(&format!(
                "| {sc} | {label} | {} | {} | {} | {} | {} | {:+.2} % |\n",
                runs.len(),
                fmt_seeds(cf, 3),
                fmt_seeds(ci, 3),
                fmt_seeds(df, 2),
                fmt_seeds(di, 2),
                100.0 * (di.0.mean - df.0.mean) / df.0.mean
            ));
        }
    }
    md.push_str(
        "\nQMIX has no blob: its greedy policy is an argmax over discrete Q-values, and the \
                 runtime's actor head is continuous.\n\n",
    );
    md
}

/// Policies trained on the source scenario flown on larger ones.
fn transfer_section(c: &Collected<'_>) -> String {
    let exp = c.exp;
    let mut md = String::new();
    if exp.transfer_from.is_empty() || exp.transfer_to.is_empty() {
        return md;
    }
    let src = &exp.transfer_from;
    md.push_str(&format!("## Swarm-size transfer (trained on {src})\n\n"));
    md.push_str("The observation has fixed capacities, so a policy trained on one swarm size runs \
                 on any other unchanged. Policies trained on the source scenario, evaluated on \
                 larger ones, beside policies trained there (where the experiment has them) and \
                 the greedy planner.\n\n| target | policy | runs | coverage | delay (s) | energy (J) |\n|---|---|---|---|---|---|\n");
    let row = |tgt: &str, what: String, runs: &[&Finished]| {
        format!(
            "| {tgt} | {what} | {} | {} | {} | {} |\n",
            runs.len(),
            fmt_seeds(over_seeds(runs, tgt, "coverage_rate", false), 3),
            fmt_seeds(over_seeds(runs, tgt, "mean_inspection_delay_s", false), 2),
            fmt_seeds(over_seeds(runs, tgt, "energy_j", false), 0),
        )
    };
    for tgt in &exp.transfer_to {
        for label in &exp.algos {
            let runs = c.of(src, label);
            if !runs.is_empty() {
                md.push_str(&row(tgt, format!("{label} trained on {src}"), &runs));
            }
            let native = c.of(tgt, label);
            if !native.is_empty() {
                md.push_str(&row(tgt, format!("{label} trained on {tgt}"), &native));
            }
        }
        md.push_str(&format!(
            "| {tgt} | greedy planner | – | {:.3} | {:.2} | {:.0} |\n",
            c.ref_mean(tgt, "greedy", "coverage_rate")
                .unwrap_or(f64::NAN),
            c.ref_mean(tgt, "greedy", "mean_inspection_delay_s")
                .unwrap_or(f64::NAN),
            c.ref_mean(tgt, "greedy", "energy_j").unwrap_or(f64::NAN),
        ));
    }
    md.push('\n');
    md
}

/// The metrics the tests section compares methods on, with their names.
const TESTED: [(&str, &str); 6] = [
    ("mean_inspection_delay_s", "delay"),
    ("coverage_rate", "coverage"),
    ("episode_return", "return"),
    ("collisions", "collisions"),
    ("zone_violations", "zone entries"),
    ("energy_j", "energy"),
];

/// The significance tests the hand-written pages quote: each method
/// against the planners, every pair of methods on every final-policy
/// metric, each ablation against all components, and each transferred
/// policy against those trained on the target.
fn tests_section(c: &Collected<'_>) -> String {
    let exp = c.exp;
    let delay = "mean_inspection_delay_s";
    let mut md = String::new();
    md.push_str(
        "## Tests behind the text\n\n\
         Every p-value is on the per-seed means (each seed's mean over the evaluation \
         episodes): Welch's t-test between two sets of runs, or a one-sample t-test of a \
         method's seed means against a planner's value (a planner flies the evaluation \
         episodes once, so it has one value). \"–\": undefined (fewer than two seeds, or no \
         spread in either sample).\n\n",
    );
    for sc in &exp.scenarios {
        let methods: Vec<(&String, Vec<&Finished>)> = exp
            .algos
            .iter()
            .map(|l| (l, c.of(sc, l)))
            .filter(|(_, r)| !r.is_empty())
            .collect();
        if methods.is_empty() {
            continue;
        }
        let (Some(lg), Some(g)) = (
            c.ref_mean(sc, "local-greedy", delay),
            c.ref_mean(sc, "greedy", delay),
        ) else {
            continue;
        };
        md.push_str(&format!(
            "### {sc}\n\n\
             | policy | runs | delay (s) | 95 % interval (s) | × greedy ({g:.2} s) | p vs local-greedy ({lg:.2} s) |\n\
             |---|---|---|---|---|---|\n"
        ));
        for (label, runs) in &methods {
            let xs = seed_values(runs, sc, delay, false);
            let m = MeanCi::of(&xs);
            md.push_str(&format!(
                "| {label} | {} | {:.2} | {:.2}–{:.2} | {:.2} | {} |\n",
                xs.len(),
                m.mean,
                m.mean - m.ci95,
                m.mean + m.ci95,
                m.mean / g,
                fmt_p(one_sample_p(&xs, lg)),
            ));
        }
        if methods.len() > 1 {
            md.push('\n');
            md.push_str(&comparison_head("comparison"));
            for (i, (a, ra)) in methods.iter().enumerate() {
                for (b, rb) in &methods[i + 1..] {
                    md.push_str(&comparison_row(&format!("{a} − {b}"), sc, ra, rb));
                }
            }
        }
        md.push('\n');
    }
    let sc = &exp.ablations_on;
    let all = c.of(sc, "mappo-llm");
    if !sc.is_empty() && !all.is_empty() {
        md.push_str(&format!(
            "### Ablations on {sc}, each against all components\n\n"
        ));
        md.push_str(&comparison_head("ablation"));
        let mut rows: Vec<(String, Vec<&Finished>)> = ABLATIONS
            .iter()
            .map(|x| (format!("--{x}"), c.of(sc, &format!("mappo-llm--{x}"))))
            .collect();
        rows.push(("mappo (all off)".into(), c.of(sc, "mappo")));
        for (name, runs) in rows.iter().filter(|(_, r)| !r.is_empty()) {
            md.push_str(&comparison_row(name, sc, runs, &all));
        }
        md.push('\n');
    }
    let src = &exp.transfer_from;
    if !src.is_empty() && !exp.transfer_to.is_empty() {
        md.push_str(&format!(
            "### Transfer from {src}\n\n\
             | target | policy | delay trained on {src} (s) | delay trained on the target (s) | p | p vs local-greedy |\n\
             |---|---|---|---|---|---|\n"
        ));
        for tgt in &exp.transfer_to {
            let lg = c.ref_mean(tgt, "local-greedy", delay).unwrap_or(f64::NAN);
            for label in &exp.algos {
                let moved = seed_values(&c.of(src, label), tgt, delay, false);
                if moved.is_empty() {
                    continue;
                }
                let native = seed_values(&c.of(tgt, label), tgt, delay, false);
                let (nat, p) = if native.is_empty() {
                    ("–".to_string(), "–".to_string())
                } else {
                    (
                        format!("{:.2}", MeanCi::of(&native).mean),
                        fmt_p(welch_p(&moved, &native)),
                    )
                };
                md.push_str(&format!(
                    "| {tgt} | {label} | {:.2} | {nat} | {p} | {} |\n",
                    MeanCi::of(&moved).mean,
                    fmt_p(one_sample_p(&moved, lg)),
                ));
            }
        }
        md.push('\n');
    }
    md
}

/// The header of a comparison table whose rows are [`comparison_row`]s.
fn comparison_head(first: &str) -> String {
    let mut md = format!("| {first} | Δ delay (s) |");
    for (_, name) in TESTED {
        md.push_str(&format!(" p {name} |"));
    }
    md.push_str("\n|---|---|");
    for _ in TESTED {
        md.push_str("---|");
    }
    md.push('\n');
    md
}

/// One row of a comparison table: `a`'s mean delay minus `b`'s, and
/// Welch's p on each of [`TESTED`].
fn comparison_row(name: &str, sc: &str, a: &[&Finished], b: &[&Finished]) -> String {
    let da = MeanCi::of(&seed_values(a, sc, "mean_inspection_delay_s", false)).mean;
    let db = MeanCi::of(&seed_values(b, sc, "mean_inspection_delay_s", false)).mean;
    let mut row = format!("| {name} | {:+.2} |", da - db);
    for (key, _) in TESTED {
        let p = welch_p(
            &seed_values(a, sc, key, false),
            &seed_values(b, sc, key, false),
        );
        row.push_str(&format!(" {} |", fmt_p(p)));
    }
    row.push('\n');
    row
}

/// Every run behind the numbers, and the runs not finished yet.
fn runs_section(c: &Collected<'_>) -> String {
    let mut md = String::new();
    md.push_str("## Runs\n\nEvery number above comes from these directories (here, or packed in \
                 `runs.tar.gz` without their checkpoints, curves and logs; each holds its \
                 `config.toml` with every hyperparameter and the seed, `scenario.toml`, \
                 `metrics.jsonl`, `result.json`, `provenance.json`, `curves.png`, the \
                 checkpoint and, where exported, `policy.blob`).\n\n\
                 | run | study | seed | episodes | env steps | training wall (s) |\n|---|---|---|---|---|---|\n");
    for f in c.fin {
        let t = &f.result["train"];
        // A published folder keeps its runs packed: nothing to link to.
        let d = if c.linked {
            format!("[{d}]({d})", d = f.run.dir)
        } else {
            format!("`{}`", f.run.dir)
        };
        md.push_str(&format!(
            "| {d} | {} | {} | {} | {} | {:.0} |\n",
            f.run.study,
            f.run.job.seed,
            t["episodes"],
            t["env_steps"],
            t["wall_s_this_process"].as_f64().unwrap_or(f64::NAN),
        ));
    }
    let missing: Vec<&PlannedRun> = c
        .exp
        .runs
        .iter()
        .filter(|r| !c.fin.iter().any(|f| f.run.dir == r.dir))
        .collect();
    if !missing.is_empty() {
        md.push_str(&format!("\nNot finished yet ({}): ", missing.len()));
        let names: Vec<String> = missing.iter().map(|r| format!("`{}`", r.dir)).collect();
        md.push_str(&names.join(", "));
        md.push_str(".\n");
    }
    md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(env_steps: u64, reward: f64) -> IterationMetrics {
        IterationMetrics {
            env_steps,
            reward,
            ..Default::default()
        }
    }

    #[test]
    fn marked_sections_are_replaced_and_bad_markers_refused() {
        let page = "# Title\n\n<!-- collect:t -->\nold table\n<!-- /collect:t -->\n\nprose\n";
        let got = fill_marked(page, "t", "| a |\n|---|\n| 1 |\n").unwrap();
        assert_eq!(
            got,
            "# Title\n\n<!-- collect:t -->\n\n| a |\n|---|\n| 1 |\n\n<!-- /collect:t -->\n\nprose\n"
        );
        // Filling again gives the same page.
        assert_eq!(fill_marked(&got, "t", "| a |\n|---|\n| 1 |").unwrap(), got);
        assert_eq!(fill_marked(page, "other", "x").unwrap(), page);
        assert!(fill_marked("<!-- collect:t -->", "t", "x").is_err());
        assert!(fill_marked("<!-- /collect:t --> <!-- collect:t -->", "t", "x").is_err());
    }

    #[test]
    fn samples_to_reach_uses_the_moving_mean() {
        let m: Vec<IterationMetrics> = (1..=10).map(|i| rec(i * 100, i as f64)).collect();
        // Moving mean over 5 at i: (i-4..=i) → i − 2 from i = 5 on.
        assert_eq!(samples_to_reach(&m, 1.0), Some(100));
        assert_eq!(samples_to_reach(&m, 6.0), Some(800));
        assert_eq!(samples_to_reach(&m, 9.0), None);
    }
}
