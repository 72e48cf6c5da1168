//! `swarmpilot demo`: the README's main command; the work is
//! [`crate::demo`]'s, this adds the progress bar and prints the report.

use super::CliError;
use crate::demo::{run_demo, DemoEvent, DemoOptions};
use clap::Args;

/// Arguments of `swarmpilot demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    #[command(flatten)]
    options: DemoOptions,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Runs `swarmpilot demo`.
pub fn run(a: DemoArgs) -> Result<(), CliError> {
    let bar = super::episode_bar(a.options.episodes, a.quiet, "train ");
    let mut total = a.options.episodes;
    let report = run_demo(&a.options, |ev| match ev {
        DemoEvent::Start {
            done,
            total: t,
            continued,
        } => {
            if continued {
                bar.suspend(|| {
                    eprintln!(
                        "swarmpilot demo: continuing the run in {}",
                        a.options.out.display()
                    )
                });
            }
            total = t;
            bar.set_length(t);
            bar.set_position(done);
        }
        DemoEvent::Iteration(m) => {
            bar.set_position(m.episodes.min(total));
            bar.set_message(m.progress_line());
        }
        DemoEvent::Trained => bar.finish_and_clear(),
    })?;
    println!("{}", report.markdown);
    eprintln!("swarmpilot demo: wrote {}", report.path.display());
    Ok(())
}
