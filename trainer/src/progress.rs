//! What the long-running library calls (`experiment`, `study`, packing)
//! report as they go. The library calls a reporter with a [`Progress`]
//! event; the CLI prints it (its `Display` is the line `swarmpilot`
//! prints), a test or another program may collect or ignore it. `demo`
//! reports through its own `DemoEvent` the same way.

use std::fmt;
use std::path::Path;

/// One event of a long-running call.
#[derive(Clone, Copy, Debug)]
pub enum Progress<'a> {
    /// A batch of planned runs starts: `total` planned, `finished`
    /// already, `jobs` at a time.
    Plan {
        /// Runs planned.
        total: usize,
        /// Runs finished before this call.
        finished: usize,
        /// Runs side by side.
        jobs: usize,
    },
    /// The `k`-th run of this call finished, `elapsed_s` after it began.
    RunDone {
        /// Its directory.
        dir: &'a Path,
        /// How many runs this call has finished.
        k: usize,
        /// Seconds since the call began.
        elapsed_s: f64,
    },
    /// A run failed.
    RunFailed {
        /// Its directory.
        dir: &'a Path,
        /// Why (the error or the panic, and where its log is).
        why: &'a str,
    },
    /// A run asked for was already finished.
    Skipped {
        /// Its directory.
        dir: &'a Path,
    },
    /// A run trained, evaluated and wrote its `result.json`.
    Finished {
        /// Its directory.
        dir: &'a Path,
    },
    /// A report was written.
    Wrote {
        /// The report.
        path: &'a Path,
        /// The figures' directory, when there is one.
        figures: Option<&'a Path>,
        /// Finished and planned runs, when it counts them.
        runs: Option<(usize, usize)>,
    },
    /// A hand-written page got its marked sections from the data.
    Filled {
        /// The page.
        path: &'a Path,
    },
    /// Runs were packed into one archive.
    Packed {
        /// Files packed.
        files: usize,
        /// The runs' directory (removed).
        from: &'a Path,
        /// The archive.
        into: &'a Path,
    },
}

impl fmt::Display for Progress<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Progress::Plan {
                total,
                finished,
                jobs,
            } => write!(
                f,
                "swarmpilot: {total} runs, {finished} finished, {} to go, {jobs} at a time",
                total - finished
            ),
            Progress::RunDone { dir, k, elapsed_s } => {
                write!(f, "[{elapsed_s:>6.0} s] {k} done: {}", dir.display())
            }
            Progress::RunFailed { dir, why } => {
                write!(f, "swarmpilot experiment: {} failed: {why}", dir.display())
            }
            Progress::Skipped { dir } => write!(
                f,
                "swarmpilot: {} is finished (result.json); skipped",
                dir.display()
            ),
            Progress::Finished { dir } => write!(f, "swarmpilot: {} done", dir.display()),
            Progress::Wrote {
                path,
                figures,
                runs,
            } => {
                write!(f, "swarmpilot: wrote {}", path.display())?;
                if let Some(fig) = figures {
                    write!(f, " and {}", fig.display())?;
                }
                if let Some((done, all)) = runs {
                    write!(f, " ({done} of {all} runs finished)")?;
                }
                Ok(())
            }
            Progress::Filled { path } => write!(
                f,
                "swarmpilot: filled the marked sections of {}",
                path.display()
            ),
            Progress::Packed { files, from, into } => write!(
                f,
                "swarmpilot: packed {files} files of {} into {}",
                from.display(),
                into.display()
            ),
        }
    }
}

/// Where a long-running call sends its events (shared by the threads
/// that run jobs side by side).
pub type Reporter<'r> = &'r (dyn Fn(Progress<'_>) + Sync);

/// A reporter that drops every event.
pub fn quiet(_: Progress<'_>) {}
