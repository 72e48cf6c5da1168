//! `swarmpilot demo`: the README's main command; the work is
//! [`crate::demo`]'s, this adds the progress bar and prints the report.

use super::CliError;
use crate::demo::{run_demo, DemoEvent, DemoOptions, DEMO_EPISODES};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Arguments of `swarmpilot demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Run directory.
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Training budget in episodes.
    #[arg(long, default_value_t = DEMO_EPISODES)]
    episodes: u64,
    /// Seed of the training run.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Evaluation episodes per policy (seed 0, the same for all).
    #[arg(long, default_value_t = 200, value_parser = clap::value_parser!(u64).range(1..=100_000))]
    eval_episodes: u64,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Runs `swarmpilot demo`.
pub fn run(a: DemoArgs) -> Result<(), CliError> {
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(a.episodes)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "train {elapsed_precise} [{bar:30}] episodes {pos}/{len} {msg}",
        )
        .expect("progress template")
        .progress_chars("=> "),
    );
    let mut total = a.episodes;
    let report = run_demo(
        &DemoOptions {
            out: a.out.clone(),
            episodes: a.episodes,
            seed: a.seed,
            eval_episodes: a.eval_episodes,
        },
        |ev| match ev {
            DemoEvent::Start {
                done,
                total: t,
                continued,
            } => {
                if continued {
                    bar.suspend(|| {
                        eprintln!("swarmpilot demo: continuing the run in {}", a.out.display())
                    });
                }
                total = t;
                bar.set_length(t);
                bar.set_position(done);
            }
            DemoEvent::Iteration(m) => {
                bar.set_position(m.episodes.min(total));
                bar.set_message(format!(
                    "it {} | {:.0} steps/s | coverage {:.3} | reward {:.1}",
                    m.iteration, m.steps_per_s, m.coverage, m.reward
                ));
            }
            DemoEvent::Trained => bar.finish_and_clear(),
        },
    )?;
    println!("{}", report.markdown);
    eprintln!("swarmpilot demo: wrote {}", report.path.display());
    Ok(())
}
