//! What the bridge's and the SITL's reports share: the outcome over the
//! mission's faults, the tolerances both count inspections and takeoffs
//! with, and atomic JSON writes. The code that flies and the code that
//! imitates vehicles both depend on this module, never on each other.

use serde::Serialize;
use std::path::Path;
use swarmpilot_runtime::Vec2;

/// A takeoff is complete this close to its target altitude (m).
pub const TAKEOFF_DONE_M: f32 = 0.05;
/// A vehicle this close to mission altitude inspects (m); the bridge
/// counts inspections with the same tolerance.
pub const ALTITUDE_TOLERANCE_M: f32 = 0.5;

/// The mission's outcome over its faults, as both reports state it.
pub struct FaultOutcome {
    /// Faults inspected.
    pub inspected: usize,
    /// Inspected / faults, (9g).
    pub coverage_rate: f32,
    /// Mean over faults of the completion time, a fault never inspected
    /// counting as `horizon_s` (as the simulator counts it).
    pub mean_inspection_delay_s: f32,
    /// `T·Δt` (s).
    pub horizon_s: f32,
    /// Per fault.
    pub faults: Vec<FaultReport>,
}

/// The outcome of faults at `pos` with completion times `done_t` (infinite:
/// not inspected) by `done_by`; used by the SITL's and the bridge's reports.
pub fn fault_outcome(
    pos: &[Vec2],
    done_t: &[f32],
    done_by: &[Option<u8>],
    horizon_s: f32,
) -> FaultOutcome {
    let nf = pos.len();
    let inspected = done_t.iter().filter(|t| t.is_finite()).count();
    FaultOutcome {
        inspected,
        coverage_rate: swarmpilot_sim::physics::coverage_rate(inspected, nf),
        mean_inspection_delay_s: done_t.iter().map(|&t| t.min(horizon_s)).sum::<f32>()
            / nf.max(1) as f32,
        horizon_s,
        faults: (0..nf)
            .map(|f| FaultReport {
                pos: pos[f],
                inspected_by: done_by[f],
                done_s: done_t[f].is_finite().then_some(done_t[f]),
            })
            .collect(),
    }
}

/// One fault in a report.
#[derive(Clone, Debug, Serialize)]
pub struct FaultReport {
    /// `[east, north]` (m).
    pub pos: Vec2,
    /// System id of the vehicle that inspected it.
    pub inspected_by: Option<u8>,
    /// Mission time its inspection completed (s).
    pub done_s: Option<f32>,
}

/// Writes `value` as pretty JSON to `path` atomically (a temporary file in
/// its directory, flushed, then renamed over it by `tempfile`), creating
/// the directory.
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> std::io::Result<()> {
    use std::io::Write;
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    let dir = match path.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(d) => {
            std::fs::create_dir_all(d)?;
            d
        }
        None => Path::new("."),
    };
    let mut f = tempfile::NamedTempFile::new_in(dir)?;
    f.write_all((text + "\n").as_bytes())?;
    f.as_file().sync_all()?;
    f.persist(path).map_err(|e| e.error)?;
    Ok(())
}
