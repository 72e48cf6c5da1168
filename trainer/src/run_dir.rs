//! A run directory: what a training run leaves on disk, and the loop that
//! writes it.
//!
//! - `config.toml`: every hyperparameter ([`TrainConfig::to_toml`]);
//! - `metrics.jsonl`: one [`IterationMetrics`] line per iteration, each
//!   iteration once (a resumed run drops the lines past its checkpoint,
//!   which it will replay bit for bit);
//! - `checkpoint.safetensors`: written atomically every `checkpoint_every`
//!   iterations and at the end;
//! - `scenario.toml`: the resolved scenario, every key;
//! - `provenance.json`: the binary, command line, machine and times of
//!   every session that trained it ([`crate::provenance`]).
//!
//! `swarmpilot train`, `demo`, `experiment` and `study` all go through
//! [`create_run`] or [`resume_run`], then [`run_training`].
//!
//! The scenario travels as a value: the command that creates a run loads
//! it once (the CLI, the experiment and study runners) and passes it in; a
//! run on disk is read back through [`run_scenario`], the one place a
//! run's `scenario.toml` is read.

use crate::config::Algo;
use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::fsutil::write_atomic;
use crate::learner::Learner;
use crate::maddpg::MaddpgTrainer;
use crate::mappo::MappoTrainer;
use crate::metrics::IterationMetrics;
use crate::qmix::QmixTrainer;
use crate::replay::OffPolicyTrainer;
use std::io::Write;
use std::path::Path;
use swarmpilot_sim::Scenario;

#[cfg(test)]
pub(crate) use crate::run_files::named_scenario;
pub use crate::run_files::{checkpoint_path, config_path, metrics_path, run_scenario};

/// A fresh run of the config's algorithm on `sc`.
pub fn new_learner(cfg: TrainConfig, sc: Scenario) -> Result<Box<dyn Learner>, TrainError> {
    Ok(match cfg.algo {
        Algo::MappoLlm | Algo::Mappo => Box::new(MappoTrainer::new(cfg, sc)?),
        Algo::Qmix => Box::new(QmixTrainer::new(cfg, sc)?),
        Algo::Maddpg => Box::new(MaddpgTrainer::new(cfg, sc)?),
    })
}

/// Resumes the run of a checkpoint on `sc` (its algorithm is in its
/// config); `episodes` may extend the budget.
pub fn resume_learner(
    path: &Path,
    sc: Scenario,
    episodes: Option<u64>,
) -> Result<Box<dyn Learner>, TrainError> {
    let cfg = crate::checkpoint::read_config(path)?;
    Ok(match cfg.algo {
        Algo::MappoLlm | Algo::Mappo => Box::new(MappoTrainer::resume(path, sc, episodes)?),
        Algo::Qmix => Box::new(QmixTrainer::resume_from(path, sc, episodes)?),
        Algo::Maddpg => Box::new(MaddpgTrainer::resume_from(path, sc, episodes)?),
    })
}

fn io(p: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Io(format!("{}: {e}", p.display()))
}

/// Reads a run's `metrics.jsonl` (lines that do not parse are an error).
pub fn read_metrics(dir: &Path) -> Result<Vec<IterationMetrics>, TrainError> {
    let p = metrics_path(dir);
    let text = std::fs::read_to_string(&p).map_err(|e| TrainError::Run {
        path: p.display().to_string(),
        reason: format!("cannot read: {e}"),
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| TrainError::Run {
                path: format!("{}:{}", p.display(), i + 1),
                reason: e.to_string(),
            })
        })
        .collect()
}

/// Draws `DIR/curves.png` from the run's `metrics.jsonl` under `title`,
/// and returns the metrics it drew.
pub fn draw_curves(dir: &Path, title: &str) -> Result<Vec<IterationMetrics>, TrainError> {
    let metrics = read_metrics(dir)?;
    crate::plot::training_curves(&metrics, title, &dir.join("curves.png"))
        .map_err(TrainError::Failed)?;
    Ok(metrics)
}

/// The runs of `dirs` pooled by configuration, for
/// [`crate::plot::compare_runs`]: runs whose `config.toml` agree on
/// everything but the seed and the budget form one set, labelled by the
/// config (numbered when two configurations share a label).
pub fn pool_runs(dirs: &[std::path::PathBuf]) -> Result<Vec<crate::plot::RunSet>, TrainError> {
    let mut sets: Vec<crate::plot::RunSet> = Vec::new();
    let mut keys: Vec<TrainConfig> = Vec::new();
    for dir in dirs {
        let cfg = TrainConfig::load(&config_path(dir)).map_err(TrainError::Config)?;
        let metrics = read_metrics(dir)?;
        let key = TrainConfig {
            seed: 0,
            episodes: 1,
            ..cfg.clone()
        };
        match keys.iter().position(|k| *k == key) {
            Some(i) => sets[i].runs.push(metrics),
            None => {
                let mut label = format!("{} {}", cfg.label(), cfg.scenario);
                let same = sets.iter().filter(|s| s.label.starts_with(&label)).count();
                if same > 0 {
                    label.push_str(&format!(" (config {})", same + 1));
                }
                keys.push(key);
                sets.push(crate::plot::RunSet {
                    label,
                    runs: vec![metrics],
                });
            }
        }
    }
    Ok(sets)
}

/// A finished iteration's JSON line (NaN, for no finished episode, as null).
fn metrics_line(m: &IterationMetrics) -> String {
    serde_json::to_string(m).expect("metrics serialise")
}

/// Starts a new run of `cfg` on `sc` in `dir` (created if missing; its
/// `config.toml` and `scenario.toml` written). A directory that already
/// holds a run (a checkpoint or a metrics log) is refused: resume it
/// instead.
pub fn create_run(
    dir: &Path,
    cfg: TrainConfig,
    sc: Scenario,
) -> Result<Box<dyn Learner>, TrainError> {
    if checkpoint_path(dir).exists() || metrics_path(dir).exists() {
        return Err(TrainError::Config(format!(
            "{} already holds a run: pass --resume to continue it, or another --out",
            dir.display()
        )));
    }
    let mut t = new_learner(cfg, sc)?;
    attach_llm_cache(t.as_mut(), dir)?;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let cpath = config_path(dir);
    write_atomic(&cpath, t.config().to_toml().as_bytes()).map_err(io(&cpath))?;
    crate::provenance::begin(dir, t.config(), t.scenario(), 0)?;
    Ok(t)
}

/// The LLM grouper of a run keeps its cache in the run directory
/// (`grouping_cache.json`), whichever command created or resumed the run
/// (`train`, `experiment`, `study`, `demo`, `reproduce`); other groupers
/// keep nothing.
fn attach_llm_cache(t: &mut dyn Learner, dir: &Path) -> Result<(), TrainError> {
    let cfg = t.config();
    if cfg.grouper != crate::config::GrouperKind::Llm || !cfg.effective_features().llm_groups {
        return Ok(());
    }
    let n = t.scenario().n_uavs;
    let g = crate::policy_io::training_grouper(cfg, n, Some(&dir.join(GROUPING_CACHE)))?;
    t.set_grouper(g);
    Ok(())
}

/// The LLM grouper's cache file in a run directory.
pub const GROUPING_CACHE: &str = "grouping_cache.json";

/// Starts `cfg` afresh in `dir` whatever it holds short of a checkpoint:
/// a metrics log without one belongs to no resumable run and is removed
/// (what an interrupted first iteration leaves); `config.toml` is written.
/// For planned runs (`experiment`, `study`, `demo`), which resume when a
/// checkpoint exists and restart otherwise.
pub fn restart_run(
    dir: &Path,
    cfg: TrainConfig,
    sc: Scenario,
) -> Result<Box<dyn Learner>, TrainError> {
    let mpath = metrics_path(dir);
    if mpath.exists() {
        std::fs::remove_file(&mpath).map_err(io(&mpath))?;
    }
    create_run(dir, cfg, sc)
}

/// Continues the run in `dir` from its checkpoint (`episodes` may extend
/// the budget), on the scenario it started with ([`run_scenario`]).
/// Metrics lines written after the checkpoint will be replayed bit for
/// bit, so they are dropped: the log keeps each iteration once.
pub fn resume_run(dir: &Path, episodes: Option<u64>) -> Result<Box<dyn Learner>, TrainError> {
    let ckpt = checkpoint_path(dir);
    let sc = run_scenario(dir, &crate::checkpoint::read_config(&ckpt)?)?;
    let mut t = resume_learner(&ckpt, sc, episodes)?;
    attach_llm_cache(t.as_mut(), dir)?;
    let mpath = metrics_path(dir);
    let kept: Vec<String> = if mpath.exists() {
        read_metrics(dir)?
            .into_iter()
            .filter(|m| m.iteration <= t.iteration())
            .map(|m| metrics_line(&m) + "\n")
            .collect()
    } else {
        Vec::new()
    };
    write_atomic(&mpath, kept.concat().as_bytes()).map_err(io(&mpath))?;
    let cpath = config_path(dir);
    write_atomic(&cpath, t.config().to_toml().as_bytes()).map_err(io(&cpath))?;
    crate::provenance::begin(dir, t.config(), t.scenario(), t.iteration())?;
    Ok(t)
}

/// Runs a training loop to the end of its budget, appending to
/// `metrics.jsonl` and checkpointing; `on_iter` sees every record.
pub fn run_training(
    t: &mut dyn Learner,
    dir: &Path,
    mut on_iter: impl FnMut(&dyn Learner, &IterationMetrics),
) -> Result<Vec<IterationMetrics>, TrainError> {
    let mpath = metrics_path(dir);
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&mpath)
        .map_err(io(&mpath))?;
    let ckpt = checkpoint_path(dir);
    let mut out = Vec::new();
    while !t.done() {
        let m = t.step()?;
        writeln!(log, "{}", metrics_line(&m)).map_err(io(&mpath))?;
        log.flush().map_err(io(&mpath))?;
        if t.iteration() % t.config().checkpoint_every == 0 || t.done() {
            t.save_checkpoint(&ckpt)?;
        }
        on_iter(&*t, &m);
        out.push(m);
    }
    crate::provenance::end(dir, &config_path(dir), t.iteration())?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::GrouperKind;
    use swarmpilot_sim::baselines::Policy;
    use swarmpilot_sim::grouping::Grouper;
    use swarmpilot_sim::VecEnv;

    /// Every command that creates a run gets the LLM cache in the run
    /// directory: a cache file that does not parse is refused by
    /// `create_run` itself (the path `experiment`, `study` and `demo`
    /// take), not only by `swarmpilot train`.
    #[test]
    fn runs_created_here_keep_the_llm_cache_in_their_directory() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(GROUPING_CACHE), "not json").unwrap();
        let cfg = TrainConfig {
            grouper: GrouperKind::Llm,
            envs: 2,
            episodes: 2,
            ..TrainConfig::default()
        };
        let sc = named_scenario(&cfg);
        let err = create_run(dir.path(), cfg.clone(), sc.clone())
            .err()
            .expect("a bad cache is refused");
        assert!(err.to_string().contains("not a grouping cache"), "{err}");
        assert!(!config_path(dir.path()).exists(), "refused before writing");
        // The heuristic grouper keeps no cache: the same file is not read.
        let other = tempfile::tempdir().unwrap();
        std::fs::write(other.path().join(GROUPING_CACHE), "not json").unwrap();
        let heuristic = TrainConfig {
            grouper: GrouperKind::Heuristic,
            ..cfg
        };
        assert!(create_run(other.path(), heuristic, sc).is_ok());
    }

    /// A policy flies with no more labels than it trained on, float or int8
    /// (the grouper shaped by `LearnedPolicy`, the one rule).
    #[test]
    fn a_5x12_policy_flown_on_8x20_reads_only_trained_rows() {
        let cfg = TrainConfig {
            scenario: "5x12".into(),
            envs: 2,
            episodes: 2,
            epochs: 1,
            minibatches: 1,
            ..TrainConfig::default()
        };
        let sc = named_scenario(&cfg);
        let mut t = new_learner(cfg, sc).unwrap();
        t.step().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let ckpt = dir.path().join("checkpoint.safetensors");
        t.save_checkpoint(&ckpt).unwrap();
        let (_, actor) = crate::policy_io::load_actor(&ckpt).unwrap();
        assert_eq!(actor.groups, 3, "5×12 trains ⌈5/2⌉ = 3 labels");
        let calib = swarmpilot_runtime::quant::synthetic_observations(2, 64);
        let blob = swarmpilot_runtime::quant::quantize_to_blob(&actor, &calib).unwrap();
        let sc = Scenario::load("8x20").unwrap();
        let mut env = VecEnv::new(&sc, 16, 1).unwrap();
        env.reset(9);
        // The heuristic alone would use all four rows on 8×20.
        let mut wide = swarmpilot_sim::grouping::HeuristicGrouper;
        assert!((0..16).any(|e| wide.group(&env.view(e).swarm()).n_groups() == 4));
        let mut policies = [
            crate::learned::LearnedPolicy::float(
                "f".into(),
                actor,
                crate::policy_io::default_grouper(true),
            ),
            crate::learned::LearnedPolicy::blob(
                "b".into(),
                blob,
                crate::policy_io::default_grouper(true),
            )
            .unwrap(),
        ];
        for p in &mut policies {
            for e in 0..16 {
                p.begin_episode(e, &env.view(e), &[]);
                let l = p.labels(e);
                assert_eq!(l.len(), 8);
                assert!(
                    l.iter().all(|&g| g < 3),
                    "{}: env {e} reads {l:?}",
                    p.name()
                );
            }
        }
    }
}
