//! The README's main command (`swarmpilot demo`). Trains MAPPO-LLM on 3×8
//! with the default configuration (a few minutes on two cores, no LLM
//! endpoint, no GPU), exports the int8 blob, evaluates float, int8, greedy
//! and random side by side on the same episodes, and writes
//! `runs/demo/report.md` with the table and the curves.
//!
//! An existing run directory is continued, never overwritten: a demo cut
//! short resumes from its checkpoint.

use crate::config::TrainConfig;
use crate::error::{io_at, TrainError};
use crate::evaluation::{fly, load_policy, summarise};
use crate::export::{export, ExportOptions};
use crate::fsutil::write_atomic;
use crate::metrics::IterationMetrics;
use crate::provenance::cpu_model;
use crate::run_dir::{checkpoint_path, restart_run, resume_run, run_training};
use crate::stats::MeanCi;
use std::path::PathBuf;
use std::time::Instant;
use swarmpilot_sim::baselines::evaluate;
use swarmpilot_sim::Scenario;

/// The demo's default budget (episodes of 3×8): the trainer's default
/// budget, so the demo shows what `swarmpilot train` gives.
pub const DEMO_EPISODES: u64 = 40_000;

/// First record at which the coverage of the episodes finished in an
/// iteration reached `level`: (episodes so far, wall seconds).
pub fn episodes_to(metrics: &[IterationMetrics], level: f64) -> Option<(u64, f64)> {
    metrics
        .iter()
        .find(|m| m.coverage >= level)
        .map(|m| (m.episodes, m.wall_s))
}

/// What the demo does: `swarmpilot demo`'s flags.
#[derive(Clone, Debug, PartialEq, clap::Args)]
pub struct DemoOptions {
    /// Run directory (continued if it holds a checkpoint).
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    /// Training budget in episodes.
    #[arg(long, default_value_t = DEMO_EPISODES)]
    pub episodes: u64,
    /// Seed of the training run.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluation episodes per policy (seed 0, the same for all).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    pub eval_episodes: u64,
}

/// What the demo reports while it trains (for a progress bar).
#[derive(Clone, Copy, Debug)]
pub enum DemoEvent<'a> {
    /// Training starts: `done` of `total` episodes are behind it already
    /// (`continued`: from the directory's checkpoint).
    Start {
        /// Episodes trained so far.
        done: u64,
        /// The budget.
        total: u64,
        /// The run was continued from its checkpoint.
        continued: bool,
    },
    /// One training iteration finished.
    Iteration(&'a IterationMetrics),
    /// Training finished; exporting and evaluating.
    Trained,
}

/// The demo's outcome.
#[derive(Clone, Debug)]
pub struct DemoReport {
    /// `report.md`'s path.
    pub path: PathBuf,
    /// Its text.
    pub markdown: String,
}

/// Trains MAPPO-LLM on 3×8 (or continues), exports the int8 blob,
/// evaluates float, int8 and the planners on the same episodes, draws one
/// episode and writes `report.md` into the run directory.
pub fn run_demo(
    a: &DemoOptions,
    mut progress: impl FnMut(DemoEvent<'_>),
) -> Result<DemoReport, TrainError> {
    let t_start = Instant::now();
    let dir = a.out.clone();
    let ckpt = checkpoint_path(&dir);
    let continued = ckpt.exists();
    let mut t = if continued {
        resume_run(&dir, Some(a.episodes))?
    } else {
        let cfg = TrainConfig {
            seed: a.seed,
            episodes: a.episodes,
            ..TrainConfig::default()
        };
        let sc = Scenario::load(&cfg.scenario)?;
        restart_run(&dir, cfg, sc)?
    };
    let (cfg, sc) = (t.config().clone(), t.scenario().clone());
    // Train.
    progress(DemoEvent::Start {
        done: t.episodes().min(cfg.episodes),
        total: cfg.episodes,
        continued,
    });
    run_training(t.as_mut(), &dir, |_, m| progress(DemoEvent::Iteration(m)))?;
    progress(DemoEvent::Trained);
    let metrics = crate::run_dir::draw_curves(&dir, &cfg.label())?;
    let train_s = metrics.last().map(|m| m.wall_s).unwrap_or(0.0);
    // Export.
    let blob = dir.join("policy.blob");
    let ex = export(&ExportOptions {
        dir: dir.clone(),
        out: Some(blob.clone()),
        calibration_episodes: 32,
        test_episodes: 16,
        seed: 1_000_003,
        scenario: None,
    })?;
    // Evaluate side by side.
    let n = a.eval_episodes as usize;
    let specs = [
        ("MAPPO-LLM, float", dir.display().to_string()),
        ("MAPPO-LLM, int8 blob", blob.display().to_string()),
        ("greedy (full information)", "greedy".to_string()),
        ("local-greedy (own observation)", "local-greedy".to_string()),
        ("random", "random".to_string()),
    ];
    let mut rows: Vec<(&str, Vec<(&'static str, MeanCi)>)> = Vec::new();
    for (name, spec) in &specs {
        let mut p = load_policy(spec, &sc, 0)?;
        let ev =
            evaluate(&sc, p.as_mut(), n, 0, None).map_err(|e| TrainError::Config(e.to_string()))?;
        rows.push((name, summarise(&ev.episodes)));
    }
    // Report.
    let get = |r: &[(&str, MeanCi)], k: &str| r.iter().find(|(n, _)| *n == k).map(|(_, m)| *m);
    let mut md = String::new();
    md.push_str("# swarmpilot demo: MAPPO-LLM on the 3×8 factory\n\n");
    md.push_str(&format!(
        "Trained with `swarmpilot demo` (seed {}, {} episodes, {} iterations, {:.0} s of training) \
         on this machine: {} ({} logical CPUs), one network thread. Every figure below comes from \
         this run.\n\n",
        cfg.seed,
        metrics.last().map(|m| m.episodes).unwrap_or(0),
        t.iteration(),
        train_s,
        cpu_model(),
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
    ));
    md.push_str(&format!(
        "## Evaluation: {n} episodes per policy, seed 0 (the same episodes for all)\n\n\
         Mean ± 95 % CI. The learned policies act on the mean of the policy (as deployed).\n\n\
         | policy | coverage | inspection delay (s) | energy (J) | collisions | zone entries | return |\n\
         |---|---|---|---|---|---|---|\n"
    ));
    for (name, r) in &rows {
        let f = |k: &str, p: usize| {
            get(r, k)
                .map(|m| format!("{:.p$} ± {:.p$}", m.mean, m.ci95))
                .unwrap_or_default()
        };
        md.push_str(&format!(
            "| {name} | {} | {} | {} | {} | {} | {} |\n",
            f("coverage_rate", 3),
            f("mean_inspection_delay_s", 2),
            f("energy_j", 0),
            f("collisions", 2),
            f("zone_violations", 2),
            f("episode_return", 1),
        ));
    }
    let cov = |i: usize| {
        get(&rows[i].1, "coverage_rate")
            .map(|m| m.mean)
            .unwrap_or(f64::NAN)
    };
    let del = |i: usize| {
        get(&rows[i].1, "mean_inspection_delay_s")
            .map(|m| m.mean)
            .unwrap_or(f64::NAN)
    };
    md.push_str(&format!(
        "\nint8 vs float: coverage {:+.2} percentage points, delay {:+.2} % \
         (action error on held-out rollouts: max {:.4}, mean {:.5}; blob {} bytes, {} MACs per UAV \
         per step).\n\n",
        100.0 * (cov(1) - cov(0)),
        100.0 * (del(1) - del(0)) / del(0),
        ex.action_abs_error_max,
        ex.action_abs_error_mean,
        ex.bytes,
        ex.macs,
    ));
    // One episode of the evaluation, flown by the learned policy and by the
    // greedy planner, drawn side by side.
    let flights = vec![fly(&specs[0].1, &sc, 0, 0)?, fly("greedy", &sc, 0, 0)?];
    let picture = dir.join("episode.png");
    crate::render::render(&flights, &picture, 120)
        .map_err(|e| TrainError::Failed(format!("render: {e}")))?;
    md.push_str(&format!(
        "## One episode\n\nEpisode 0 of the evaluation, the learned policy (left) and the greedy \
         planner (right); `swarmpilot render --compare {} greedy --scenario {} --out episode.gif` \
         animates it.\n\n![episode 0](episode.png)\n\n",
        specs[0].1, cfg.scenario
    ));
    md.push_str("## Learning\n\n![training curves](curves.png)\n\n");
    match episodes_to(&metrics, 0.9) {
        Some((e, s)) => md.push_str(&format!(
            "Training episodes reached 90 % coverage (an iteration's mean, with exploration noise) \
             after {e} episodes ({s:.0} s).\n\n"
        )),
        None => md.push_str("Training episodes did not reach 90 % coverage within the budget.\n\n"),
    }
    md.push_str(&format!(
        "Files: `config.toml` (every hyperparameter), `metrics.jsonl` (one line per iteration), \
         `checkpoint.safetensors`, `policy.blob` (inspect it with `swarmpilot inspect {}`).\n\n\
         Total demo time {:.0} s.\n",
        blob.display(),
        t_start.elapsed().as_secs_f64()
    ));
    let path = dir.join("report.md");
    write_atomic(&path, md.as_bytes()).map_err(io_at(&path))?;
    Ok(DemoReport { path, markdown: md })
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_demo_trains_the_default_budget() {
        assert_eq!(
            super::DEMO_EPISODES,
            crate::config::TrainConfig::default().episodes
        );
    }
}
