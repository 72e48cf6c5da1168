//! `swarmpilot study`: a controlled comparison of training configurations
//! from one spec file; the work is [`crate::study`]'s.

use super::{print, CliError};
use crate::experiment::runner::{failures, run_all};
use crate::study::report::collect;
use crate::study::{select_arms, write_plan, StudySpec};
use clap::Args;
use std::path::PathBuf;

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
    /// Build the report and figures of this directory from finished runs
    /// (its `runs/`, else its published `runs.tar.gz`).
    #[arg(long)]
    collect: Option<PathBuf>,
    /// Publish this directory's runs as one reproducible archive,
    /// `runs.tar.gz` (every run's config, scenario, provenance, metrics
    /// and result; no checkpoints), checked by reading it back, then
    /// remove `runs/`; `--collect` reads the archive.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "plan", "collect"])]
    pack: Option<PathBuf>,
    /// Only the arms whose names are listed (comma-separated), in the
    /// spec's order; the others stay planned.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Runs side by side with `--out` (each on its own thread, one thread
    /// for its networks).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=256))]
    jobs: u64,
}

/// Runs `swarmpilot study`.
pub fn run(a: StudyArgs) -> Result<(), CliError> {
    if let Some(d) = &a.pack {
        return Ok(crate::pack::publish(d, &print)?);
    }
    if let Some(d) = &a.collect {
        return Ok(collect(d, &print)?);
    }
    let spec_path = a
        .spec
        .as_ref()
        .ok_or_else(|| CliError::Input("--out and --plan need --spec SPEC.toml".into()))?;
    let spec = StudySpec::load(spec_path)?;
    // An arm the spec lacks is refused before anything is written.
    select_arms(&spec, Vec::new(), &a.only)?;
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
    let chosen = select_arms(&spec, dirs, &a.only)?;
    let failed = run_all(d, &chosen, a.jobs as usize, &print)?;
    collect(d, &print)?;
    Ok(failures(failed)?)
}
