//! `swarmpilot reproduce RUN --out DIR`: retrain a run from its own
//! `config.toml` and `scenario.toml` and check it bit for bit
//! ([`crate::reproduce`]). Prints the report as JSON; exit 1
//! when something differs.

use super::CliError;
use crate::error::TrainError;
use std::path::PathBuf;

/// Arguments of `swarmpilot reproduce`.
#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// The run directory to reproduce.
    pub run: PathBuf,
    /// Where to retrain it (a directory that holds no run).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `swarmpilot reproduce`.
pub fn run(a: ReproduceArgs) -> Result<(), CliError> {
    let r = crate::reproduce::reproduce(&a.run, &a.out).map_err(|e| match e {
        TrainError::Config(_) | TrainError::Run { .. } => CliError::Input(e.to_string()),
        e => CliError::Runtime(e.to_string()),
    })?;
    println!(
        "{}",
        serde_json::to_string_pretty(&r).expect("the report serialises")
    );
    if !r.same_binary {
        eprintln!(
            "swarmpilot: note: the run was trained by commit {} and this binary is {}{}: bit for bit holds only for the same clean binary",
            r.recorded_commit.as_deref().unwrap_or("(unrecorded)"),
            r.build.git_commit,
            if r.build.git_dirty { " (dirty)" } else { "" }
        );
    }
    if r.identical {
        eprintln!(
            "swarmpilot: {} reproduced bit for bit in {} ({} iterations)",
            a.run.display(),
            a.out.display(),
            r.iterations
        );
        Ok(())
    } else {
        Err(CliError::Runtime(format!(
            "{} did not reproduce: {}",
            a.run.display(),
            r.differences.join("; ")
        )))
    }
}
