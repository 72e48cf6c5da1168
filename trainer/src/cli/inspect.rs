//! `swarmpilot inspect FILE.blob`: what a policy blob holds
//! ([`crate::inspect::BlobSummary`]), as text or JSON.

use super::CliError;
use crate::inspect::BlobSummary;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `swarmpilot inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The policy blob.
    file: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Runs `swarmpilot inspect`.
pub fn run(a: InspectArgs) -> Result<(), CliError> {
    let s = BlobSummary::read(&a.file)?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string(&s).expect("a summary serialises")
        );
    } else {
        println!("{s}");
    }
    Ok(())
}
