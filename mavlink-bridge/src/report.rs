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

/// A vehicle's track for the reports, downsampled: a point `[t, east,
/// north]` (s, m) at most every `period_s`; past [`Track::MAX_POINTS`]
/// every other point is dropped and the period doubles, so a long flight
/// costs bounded memory. `swarmpilot render --report` draws it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Track {
    /// The points, oldest first.
    pub points: Vec<[f32; 3]>,
    /// The current sampling period (s).
    pub period_s: f32,
}

impl Default for Track {
    fn default() -> Self {
        Track {
            points: Vec::new(),
            period_s: Track::PERIOD_S,
        }
    }
}

impl Track {
    /// The first sampling period (s): one point per second.
    pub const PERIOD_S: f32 = 1.0;
    /// Points kept at most.
    pub const MAX_POINTS: usize = 2048;

    /// Records the position `pos` at time `t` if a period has passed since
    /// the last point (the first point always).
    pub fn record(&mut self, t: f32, pos: Vec2) {
        if let Some(last) = self.points.last() {
            if t - last[0] < self.period_s {
                return;
            }
        }
        self.points.push([t, pos[0], pos[1]]);
        if self.points.len() > Self::MAX_POINTS {
            let mut k = 0;
            self.points.retain(|_| {
                k += 1;
                k % 2 == 1
            });
            self.period_s *= 2.0;
        }
    }
}

/// Writes `value` as pretty JSON to `path` atomically
/// (`atomicwrites`: a temporary file beside it, synced and renamed over
/// it), creating the directory.
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> std::io::Result<()> {
    use std::io::Write;
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d)?;
    }
    atomicwrites::AtomicFile::new(path, atomicwrites::AllowOverwrite)
        .write(|f| f.write_all((text + "\n").as_bytes()))
        .map_err(std::io::Error::other)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_track_samples_by_period_and_stays_bounded() {
        let mut t = Track::default();
        for k in 0..40 {
            t.record(k as f32 * 0.25, [k as f32, 0.0]);
        }
        // 10 s at 4 ticks per second: one point per second.
        assert_eq!(t.points.len(), 10);
        assert_eq!(t.points[1], [1.0, 4.0, 0.0]);
        for k in 0..100_000 {
            t.record(10.0 + k as f32, [0.0, 0.0]);
        }
        assert!(t.points.len() <= Track::MAX_POINTS);
        assert!(t.period_s > Track::PERIOD_S);
        assert!(t.points.windows(2).all(|w| w[1][0] > w[0][0]));
    }
}
