//! Controlled comparisons of training configurations, described by one
//! spec file, planned, run and collected the way [`crate::experiment`]
//! does (`swarmpilot study`).
//!
//! A spec (`studies/*.toml`) lists *arms*: a name, a scenario, the
//! [`TrainConfig`] keys it sets (`[arm.config]`) and the scenario fields it
//! overrides (`[arm.scenario_overrides]`, merged into the scenario's TOML).
//! Every arm is trained with `seeds` seeds (0, 1, …) and every final policy
//! is evaluated on the same `eval_episodes` episodes of `eval_seed`. An arm
//! with `policy = "local-greedy"` (or another planner) is not trained: it
//! is evaluated once on those episodes.
//!
//! - [`write_plan`] (`--out DIR` or `--plan DIR`) plans (`DIR/study.toml`, one run directory per arm and
//!   seed with its `config.toml`, `scenario.toml` and `job.toml`), runs
//!   here (`--jobs` runs side by side, resumable: finished runs are
//!   skipped, interrupted ones resume from their checkpoint), and collects.
//!   with `commands.txt` and `slurm.sbatch`; `--out` then runs the runs
//!   ([`crate::experiment::runner::run_all`]).
//! - [`report::collect`] (`--collect DIR`) writes `DIR/report.md`, `DIR/summary.json` and the
//!   learning-curve figures from whatever runs have finished.
//!
//! The run directories are `experiment` runs:
//! [`crate::experiment::runner::run_one`] (on a cluster, `swarmpilot
//! experiment --run-one RUN_DIR`) trains and evaluates each.

pub mod report;

use crate::config::TrainConfig;
use crate::error::{io_at as io, TrainError};
use crate::experiment::plan::{sanitize, write_job_scripts};
use crate::experiment::Job;
use crate::fsutil::write_atomic;
use serde::{Deserialize, Serialize};
use std::path::Path;
use swarmpilot_sim::scenario::merge_toml;
use swarmpilot_sim::Scenario;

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

impl StudySpec {
    /// Reads and checks a spec file.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| TrainError::Config(format!("cannot read {}: {e}", path.display())))?;
        let s: StudySpec = toml::from_str(&text)
            .map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))?;
        s.check()
            .map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))?;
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
    pub fn runs(&self) -> Vec<(usize, u64, String)> {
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
    /// Seeds of this arm (its own, else the study's).
    pub fn seeds(&self, s: &StudySpec) -> u64 {
        self.seeds.unwrap_or(s.seeds)
    }

    /// The arm's scenario, overrides merged.
    pub fn scenario(&self) -> Result<Scenario, String> {
        let base = Scenario::load(&self.scenario).map_err(|e| e.to_string())?;
        base.with_overrides(
            &self.scenario_overrides,
            &format!("{} with the overrides of its arm", self.scenario),
        )
        .map_err(|e| e.to_string())
    }

    /// The training config of seed `seed`, its scenario at `scenario_path`.
    pub fn train_config(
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
        merge_toml(&mut t, &self.config);
        t.insert("seed".into(), toml::Value::Integer(seed as i64));
        t.insert("scenario".into(), toml::Value::String(scenario_path.into()));
        let text = toml::to_string(&t).map_err(|e| e.to_string())?;
        TrainConfig::from_toml(&text, "[arm.config]")
    }
}

/// The planned run directories (`runs/ARM/seedK`) of the arms named in
/// `only`, in plan order; all of them when `only` is empty. A name the
/// spec has no arm for is an error.
pub fn select_arms(
    spec: &StudySpec,
    dirs: Vec<String>,
    only: &[String],
) -> Result<Vec<String>, TrainError> {
    if let Some(o) = only
        .iter()
        .find(|o| !spec.arm.iter().any(|x| &x.name == *o))
    {
        return Err(TrainError::Config(format!(
            "--only {o}: the spec has no such arm"
        )));
    }
    if only.is_empty() {
        return Ok(dirs);
    }
    let chosen = |r: &String| only.iter().any(|o| r.starts_with(&format!("runs/{o}/")));
    Ok(dirs.into_iter().filter(chosen).collect())
}

/// Plans the study into `dir`: `study.toml`, and per run its
/// `scenario.toml`, `config.toml` (existing ones are kept) and `job.toml`.
pub fn write_plan(dir: &Path, spec: &StudySpec) -> Result<Vec<String>, TrainError> {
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
            return Err(TrainError::Config(format!(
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
            let sc = arm.scenario().map_err(TrainError::Config)?;
            let sc_text = toml::to_string(&sc).expect("a scenario serialises");
            write_atomic(&sc_path, sc_text.as_bytes()).map_err(io(&sc_path))?;
        }
        let sc_str = sc_path.display().to_string();
        let cpath = rd.join("config.toml");
        if !cpath.exists() {
            let cfg = arm
                .train_config(spec, seed, &sc_str)
                .map_err(TrainError::Config)?;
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
