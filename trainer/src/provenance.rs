//! Where a run came from: `provenance.json` in every run directory,
//! written when a training session starts and checked when it ends.
//!
//! It holds the complete resolved config and scenario (every key, as the
//! run trained on them) and one [`Session`] per process that trained the
//! run: the git commit of the binary and whether its tree was dirty (from
//! the build, `build.rs`), the command line, the CPU model and threads,
//! the start and end times (UTC) and the iterations it covered. At the end
//! of a session the config and scenario on disk are checked against the
//! recorded ones; a run whose files changed under it says so
//! (`consistent: false`, with the reason). A run directory's
//! `config.toml` and `scenario.toml` name every key, so
//! `swarmpilot reproduce RUN` retrains the run bit for bit with the same
//! binary.

use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::fsutil::write_atomic;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::SystemTime;
use swarmpilot_sim::Scenario;

/// The provenance file of a run directory.
pub fn provenance_path(dir: &Path) -> PathBuf {
    dir.join("provenance.json")
}

/// The complete scenario of a run directory (every key).
pub fn scenario_path(dir: &Path) -> PathBuf {
    dir.join("scenario.toml")
}

/// The binary a session ran.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Build {
    /// The git commit its sources were built from (`unknown` outside a
    /// git checkout).
    pub git_commit: String,
    /// The work tree had uncommitted changes when it was built.
    pub git_dirty: bool,
    /// The crate version.
    pub version: String,
}

impl Build {
    /// This binary's.
    pub fn current() -> Self {
        let sha = option_env!("VERGEN_GIT_SHA").unwrap_or("unknown");
        Build {
            git_commit: if sha.starts_with("VERGEN") {
                "unknown".into()
            } else {
                sha.into()
            },
            git_dirty: option_env!("VERGEN_GIT_DIRTY") == Some("true"),
            version: env!("CARGO_PKG_VERSION").into(),
        }
    }
}

/// One process's share of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Session {
    /// The binary.
    pub build: Build,
    /// Its command line.
    pub command_line: Vec<String>,
    /// The CPU model (`/proc/cpuinfo`).
    pub cpu_model: String,
    /// Hardware threads available to it.
    pub threads: usize,
    /// When it started (UTC, RFC 3339).
    pub started_utc: String,
    /// When it ended (`None`: still running, or killed).
    pub ended_utc: Option<String>,
    /// The iteration it started from (0: a fresh run).
    pub from_iteration: u64,
    /// The iteration it reached.
    pub to_iteration: Option<u64>,
}

/// A run's `provenance.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The resolved config, every key.
    pub config: Value,
    /// The resolved scenario, every key.
    pub scenario: Value,
    /// Every session that trained the run, in order.
    pub sessions: Vec<Session>,
    /// The config and scenario files matched the recorded ones at the end
    /// of every session, and every session ran the same commit.
    pub consistent: bool,
    /// Why not, when not.
    pub inconsistency: Option<String>,
}

/// The CPU model of this machine, from `/proc/cpuinfo`.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// Now, as RFC 3339 UTC.
pub fn now_utc() -> String {
    humantime::format_rfc3339_seconds(SystemTime::now()).to_string()
}

fn io(p: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Io(format!("{}: {e}", p.display()))
}

fn values(cfg: &TrainConfig, sc: &Scenario) -> (Value, Value) {
    (
        serde_json::to_value(cfg).expect("the config serialises"),
        serde_json::to_value(sc).expect("the scenario serialises"),
    )
}

impl Provenance {
    /// Whether `cfg` and `sc` are the config and scenario recorded, compared
    /// as typed values (JSON numbers read back may be a last digit off).
    fn records(&self, cfg: &TrainConfig, sc: &Scenario) -> (bool, bool) {
        let c: Option<TrainConfig> = serde_json::from_value(self.config.clone()).ok();
        let s: Option<Scenario> = serde_json::from_value(self.scenario.clone()).ok();
        (c.as_ref() == Some(cfg), s.as_ref() == Some(sc))
    }
}

/// Reads a run's provenance (`None` for a run that has none: older runs).
pub fn read(dir: &Path) -> Result<Option<Provenance>, TrainError> {
    let p = provenance_path(dir);
    if !p.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&p).map_err(io(&p))?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| TrainError::Run {
            path: p.display().to_string(),
            reason: e.to_string(),
        })
}

fn write(dir: &Path, p: &Provenance) -> Result<(), TrainError> {
    let path = provenance_path(dir);
    let text = serde_json::to_string_pretty(p).expect("provenance serialises") + "\n";
    write_atomic(&path, text.as_bytes()).map_err(io(&path))
}

/// A session starts training the run in `dir` on `cfg` and `sc` from
/// `from_iteration`: writes `scenario.toml` (the scenario, every key) and
/// records the session in `provenance.json` (created for a fresh run). A
/// resumed run whose recorded config or scenario differs from this one's
/// is marked inconsistent.
pub fn begin(
    dir: &Path,
    cfg: &TrainConfig,
    sc: &Scenario,
    from_iteration: u64,
) -> Result<(), TrainError> {
    let spath = scenario_path(dir);
    write_atomic(&spath, sc.to_toml().as_bytes()).map_err(io(&spath))?;
    let (config, scenario) = values(cfg, sc);
    let build = Build::current();
    let mut p = match read(dir)? {
        Some(p) if from_iteration > 0 => p,
        _ => Provenance {
            config: config.clone(),
            scenario: scenario.clone(),
            sessions: Vec::new(),
            consistent: true,
            inconsistency: None,
        },
    };
    let mut why = Vec::new();
    let (same_config, same_scenario) = p.records(cfg, sc);
    if !same_config {
        why.push("the config differs from the one the run started with");
    }
    if !same_scenario {
        why.push("the scenario differs from the one the run started with");
    }
    if p.sessions
        .iter()
        .any(|s| s.build.git_commit != build.git_commit)
    {
        why.push("sessions ran different commits");
    }
    if !why.is_empty() {
        p.consistent = false;
        p.inconsistency = Some(why.join("; "));
    }
    p.sessions.push(Session {
        build,
        command_line: std::env::args().collect(),
        cpu_model: cpu_model(),
        threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        started_utc: now_utc(),
        ended_utc: None,
        from_iteration,
        to_iteration: None,
    });
    write(dir, &p)
}

/// The session that trained the run in `dir` ends at `iteration`: its end
/// time is recorded, and the run's config file (`config_file`) and
/// `scenario.toml` are checked against what the run recorded at its start.
pub fn end(dir: &Path, config_file: &Path, iteration: u64) -> Result<(), TrainError> {
    let Some(mut p) = read(dir)? else {
        return Ok(());
    };
    let cfg = TrainConfig::load(config_file).map_err(TrainError::Config);
    let sc = Scenario::load(&scenario_path(dir).display().to_string());
    let mut why = Vec::new();
    match (&cfg, &sc) {
        (Ok(c), Ok(s)) => {
            let (same_config, same_scenario) = p.records(c, s);
            if !same_config {
                why.push("config.toml changed during the session".to_string());
            }
            if !same_scenario {
                why.push("scenario.toml changed during the session".to_string());
            }
        }
        (Err(e), _) => why.push(format!("config.toml unreadable at the end: {e}")),
        (_, Err(e)) => why.push(format!("scenario.toml unreadable at the end: {e}")),
    }
    if !why.is_empty() {
        p.consistent = false;
        let mut all: Vec<String> = p.inconsistency.take().into_iter().collect();
        all.extend(why);
        p.inconsistency = Some(all.join("; "));
    }
    if let Some(s) = p.sessions.last_mut() {
        s.ended_utc = Some(now_utc());
        s.to_iteration = Some(iteration);
    }
    write(dir, &p)
}
