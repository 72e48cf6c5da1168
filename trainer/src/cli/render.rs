//! `swarmpilot render`: a picture of one episode, from a trace or flown
//! here by any policy `eval` takes.

use super::CliError;
use crate::evaluation::fly;
use crate::render::{render, Flight, RenderError};
use clap::Args;
use std::path::PathBuf;
use swarmpilot_sim::Scenario;

/// Arguments of `swarmpilot render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// Draw from this `eval --trace` file (give it twice to draw two side by
    /// side).
    #[arg(long, value_name = "FILE.jsonl", conflicts_with_all = ["policy", "compare"])]
    trace: Vec<PathBuf>,
    /// Draw a MAVLink flight from a `swarmpilot-sitl --report` or
    /// `swarmpilot-bridge --report` file (give it twice: the SITL's truth
    /// beside the bridge's view).
    #[arg(long, value_name = "FILE.json", conflicts_with_all = ["policy", "compare", "trace"])]
    report: Vec<PathBuf>,
    /// Fly this policy (random, greedy, local-greedy, optimal, a run
    /// directory or a policy blob) on `--scenario`, episode `--episode` of
    /// `--seed`.
    #[arg(long, conflicts_with = "compare")]
    policy: Option<String>,
    /// Fly two policies on the same episode and draw them side by side
    /// (for example a run directory and its blob, or a learned policy and
    /// local-greedy).
    #[arg(long, num_args = 2, value_names = ["A", "B"])]
    compare: Vec<String>,
    /// Scenario (a built-in name or a TOML file). With `--trace` it is
    /// checked against the trace's.
    #[arg(long)]
    scenario: Option<String>,
    /// Seed of the episodes (as for `eval`).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which episode: episode k is drawn from ChaCha8(seed), stream k.
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u64).range(0..=100_000))]
    episode: u64,
    /// Output image: `.png` (the whole flight) or `.gif` (animated, one
    /// frame per step).
    #[arg(long, value_name = "FILE.png|FILE.gif")]
    out: PathBuf,
    /// Write an animated GIF (as an `--out` ending in `.gif` does; the
    /// extension is then set to `.gif`).
    #[arg(long)]
    gif: bool,
    /// Milliseconds per frame of a GIF.
    #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u32).range(10..=10_000))]
    frame_ms: u32,
}

fn input(e: RenderError) -> CliError {
    match e {
        RenderError::Trace(m) => CliError::Input(m),
        RenderError::Draw(m) => CliError::Runtime(format!("render: {m}")),
    }
}

/// Runs `swarmpilot render`.
pub fn run(a: RenderArgs) -> Result<(), CliError> {
    let episode = a.episode as usize;
    if a.report.len() > 2 || a.trace.len() > 2 {
        return Err(CliError::Input(
            "render: at most two --report or --trace files".into(),
        ));
    }
    let flights: Vec<Flight> = if !a.report.is_empty() {
        let mut fs = Vec::new();
        for r in &a.report {
            let name = match &a.scenario {
                Some(s) => s.clone(),
                None => crate::render::report_scenario(r).map_err(input)?,
            };
            let sc = Scenario::load(&name)?;
            fs.push(Flight::from_report(r, &sc).map_err(input)?);
        }
        fs
    } else if !a.trace.is_empty() {
        let mut fs = Vec::new();
        for t in &a.trace {
            let f = Flight::from_trace(t, episode).map_err(input)?;
            if let Some(s) = &a.scenario {
                let want = Scenario::load(s)?.name;
                if f.scenario != want {
                    return Err(CliError::Input(format!(
                        "render: {} is a trace of scenario {}, not {want}",
                        t.display(),
                        f.scenario
                    )));
                }
            }
            fs.push(f);
        }
        fs
    } else {
        let specs: Vec<String> = match (&a.policy, a.compare.is_empty()) {
            (Some(p), true) => vec![p.clone()],
            (None, false) => a.compare.clone(),
            _ => {
                return Err(CliError::Input(
                    "render: give --trace FILE, --policy P or --compare A B".into(),
                ))
            }
        };
        let s = a.scenario.as_deref().ok_or_else(|| {
            CliError::Input("render: --policy and --compare need --scenario".into())
        })?;
        let sc = Scenario::load(s)?;
        specs
            .iter()
            .map(|p| fly(p, &sc, a.seed, episode))
            .collect::<Result<_, _>>()?
    };
    let mut out = a.out.clone();
    if a.gif {
        out.set_extension("gif");
    }
    if let Some(d) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d)
            .map_err(|e| CliError::Runtime(format!("render: {}: {e}", d.display())))?;
    }
    render(&flights, &out, a.frame_ms).map_err(input)?;
    for f in &flights {
        let m = f
            .metrics
            .map(|m| format!(", coverage {:.3}, delay {:.2} s", m.coverage, m.delay_s))
            .unwrap_or_default();
        println!(
            "{}: {} on {} episode {} ({} steps{m})",
            out.display(),
            f.policy,
            f.scenario,
            f.episode,
            f.steps()
        );
    }
    Ok(())
}
