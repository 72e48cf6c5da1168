//! The `swarmpilot` command line: argument parsing and dispatch.
//!
//! Exit codes: 0 success; 2 bad input (flags, scenario files, policies that
//! do not fit the scenario) with a one-line message naming what is wrong;
//! 1 any other failure (for example an I/O error writing an output file).

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Writes each flag that was given (`Some`) into its config key:
/// `set_given!(config; flags.seed => seed, flags.llm_model => llm.model)`.
macro_rules! set_given {
    ($c:expr; $($flag:expr => $($key:ident).+),* $(,)?) => {
        $(if let Some(v) = &$flag {
            $c.$($key).+ = ToOwned::to_owned(v).into();
        })*
    };
}

mod bench;
mod demo;
pub mod eval;
pub mod experiment;
pub mod export;
pub mod group;
mod inspect;
mod plot;
pub mod render;
pub mod reproduce;
pub mod study;
pub mod train;

/// A failure of a subcommand, mapped onto the exit code.
#[derive(Debug)]
pub enum CliError {
    /// The user's input is wrong (exit code 2).
    Input(String),
    /// Something else failed (exit code 1).
    Runtime(String),
}

impl CliError {
    fn exit_code(&self) -> ExitCode {
        match self {
            CliError::Input(_) => ExitCode::from(2),
            CliError::Runtime(_) => ExitCode::from(1),
        }
    }
}

impl std::fmt::Display for CliError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CliError::Input(m) | CliError::Runtime(m) => f.write_str(m),
        }
    }
}

impl From<swarmpilot_sim::ScenarioError> for CliError {
    fn from(e: swarmpilot_sim::ScenarioError) -> Self {
        CliError::Input(e.to_string())
    }
}

/// swarmpilot: learn and fly cooperative UAV inspection swarms (MAPPO-LLM).
#[derive(Debug, Parser)]
#[command(name = "swarmpilot", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Train MAPPO-LLM on 3×8, export, evaluate float, int8, greedy and
    /// random side by side, and write runs/demo/report.md.
    Demo(demo::DemoArgs),
    /// Train MAPPO-LLM, MAPPO, QMIX or MADDPG into a run directory.
    Train(train::TrainArgs),
    /// Quantise a run's actor to an int8 policy blob (calibrated on
    /// rollouts) and print the float-vs-int8 action error.
    Export(export::ExportArgs),
    /// Plot learning curves of runs (mean and band per configuration).
    Plot(plot::PlotArgs),
    /// The paper's evaluation: every scenario × algorithm × seed, the
    /// ablations and the transfer study, trained, evaluated and reported
    /// (here, or planned for a cluster: --plan, --collect).
    Experiment(experiment::ExperimentArgs),
    /// A controlled comparison of training configurations from one spec
    /// file (studies/*.toml): planned, run (resumable) and collected into a
    /// report with CIs, Welch's p and learning curves.
    Study(study::StudyArgs),
    /// Group one initial state (heuristic or LLM); show the prompt sent.
    Group(group::GroupArgs),
    /// Run episodes under a policy and print each metric's mean and 95 % CI.
    Eval(eval::EvalArgs),
    /// Draw one episode over the factory (PNG, or an animated GIF): from
    /// an `eval --trace` file, or flown here by a policy; two side by side
    /// with --compare.
    Render(render::RenderArgs),
    /// Print what a policy blob holds: header, layer sizes, parameters,
    /// MACs per inference, checksum.
    Inspect(inspect::InspectArgs),
    /// Retrain a run from its own config.toml and scenario.toml and check
    /// it bit for bit (checkpoint tensors, state, metrics).
    Reproduce(reproduce::ReproduceArgs),
    /// Benchmarks that print figures as JSON.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

/// Entry point of the binary: parses `std::env::args` and runs.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train(a) => train::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Experiment(a) => experiment::run(a),
        Command::Study(a) => study::run(a),
        Command::Export(a) => export::run(a),
        Command::Group(a) => group::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Bench(b) => bench::run(b),
        Command::Inspect(a) => inspect::run(a),
        Command::Render(a) => render::run(a),
        Command::Reproduce(a) => reproduce::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swarmpilot: error: {e}");
            e.exit_code()
        }
    }
}

/// A progress bar over `len` episodes (hidden when `quiet`), its line
/// starting with `prefix`.
pub(crate) fn episode_bar(len: u64, quiet: bool, prefix: &str) -> indicatif::ProgressBar {
    let bar = if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(len)
    };
    let template =
        format!("{prefix}{{elapsed_precise}} [{{bar:30}}] episodes {{pos}}/{{len}} {{msg}}");
    bar.set_style(
        indicatif::ProgressStyle::with_template(&template)
            .expect("progress template")
            .progress_chars("=> "),
    );
    bar
}

/// Prints a library call's progress, one line each on stderr.
pub(crate) fn print(ev: crate::progress::Progress<'_>) {
    eprintln!("{ev}");
}
