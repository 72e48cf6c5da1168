//! The bridge's mission journal (`--state FILE`): what a restarted bridge
//! needs to go on with the mission it took over instead of starting a new
//! one. Written atomically whenever the mission changes (start, an
//! inspection, the order home, a reboot, a phase) and once a second of
//! mission or bridge time otherwise; read back at start.
//!
//! A companion computer that reboots mid-mission comes back with a bridge
//! that knows which faults are done and when, the swarm's groups, each
//! vehicle's mission home, its mission-clock offset and the energy it
//! spent before a reboot. The vehicles' own state (phase, mode, position)
//! is not journalled: it is read from their telemetry, and each vehicle is
//! taken over where it is (see [`super::Phase::Takeover`]).

use super::{Bridge, Want};
use serde::{Deserialize, Serialize};
use std::path::Path;
use swarmpilot_runtime::Vec2;
use swarmpilot_sim::grouping::Grouping;

/// The journal's format version.
pub const JOURNAL_VERSION: u32 = 1;

/// Why a journal could not be used.
#[derive(Debug, thiserror::Error)]
pub enum JournalError {
    /// It could not be read.
    #[error("cannot read the state file {path}: {err}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        err: std::io::Error,
    },
    /// It is not a journal of this version.
    #[error("the state file {path} is not a swarmpilot-bridge journal (version {JOURNAL_VERSION}): {err}")]
    Malformed {
        /// The file.
        path: String,
        /// Why.
        err: String,
    },
    /// It belongs to another mission.
    #[error("the state file {path} is of another mission ({found}; this one: {want}): remove it or pass another --state")]
    OtherMission {
        /// The file.
        path: String,
        /// Its mission.
        found: String,
        /// This bridge's.
        want: String,
    },
}

/// One vehicle in the journal.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct JournalVehicle {
    home: Option<Vec2>,
    home_fixed: bool,
    clock_ms: u32,
    clock_offset_ms: Option<i64>,
    energy_base_j: f32,
    workload: f32,
    took_off: bool,
    reboots: u32,
    takeovers: u32,
    lost_events: u32,
    rejoins: u32,
    retransmissions: u32,
    refusals: u32,
    return_reason: Option<String>,
    /// A recurrent policy's memory of the vehicle (empty for a
    /// feed-forward one, and in journals written before it).
    #[serde(default)]
    memory: Vec<f32>,
}

/// The journal file.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Journal {
    version: u32,
    scenario: String,
    seed: u64,
    blob_crc32: u32,
    /// The mission ended (every vehicle landed or lost): a new bridge
    /// starts a new mission.
    complete: bool,
    mission_started: bool,
    mission_time_s: f32,
    /// The last mission time the inspection rule was applied at (ms).
    eval_ms: i64,
    groups: Option<Vec<Vec<usize>>>,
    grouping_source: Option<String>,
    grouping_error: Option<String>,
    send_home: Option<String>,
    /// Mission time each fault was inspected (`None`: open).
    done_t: Vec<Option<f32>>,
    done_by: Vec<Option<u8>>,
    control_ticks: u64,
    setpoints: u64,
    vehicles: Vec<JournalVehicle>,
}

/// The `&'static str` the bridge uses for a journalled name.
fn known(name: &str) -> &'static str {
    const NAMES: [&str; 8] = [
        "mission_done",
        "low_energy",
        "horizon",
        "heuristic",
        "llm",
        "cache",
        "fallback",
        "single",
    ];
    NAMES
        .iter()
        .find(|&&n| n == name)
        .copied()
        .unwrap_or("resumed")
}

impl Bridge<'_> {
    fn mission_id(&self) -> String {
        format!(
            "scenario {}, seed {}, blob crc {:08x}",
            self.sc.name,
            self.seed,
            self.policy.info().crc32
        )
    }

    fn journal(&self, complete: bool) -> Journal {
        Journal {
            version: JOURNAL_VERSION,
            scenario: self.sc.name.clone(),
            seed: self.seed,
            blob_crc32: self.policy.info().crc32,
            complete,
            mission_started: self.mission_started,
            mission_time_s: self.mission_time_s,
            eval_ms: self.eval_ms,
            groups: self.groups.as_ref().map(Grouping::groups),
            grouping_source: self.grouping_source.map(str::to_string),
            grouping_error: self.grouping_error.clone(),
            send_home: self.send_home.map(str::to_string),
            done_t: self
                .done_t
                .iter()
                .map(|t| t.is_finite().then_some(*t))
                .collect(),
            done_by: self.done_by.clone(),
            control_ticks: self.control_ticks,
            setpoints: self.setpoints,
            vehicles: self
                .vehicles
                .iter()
                .map(|v| JournalVehicle {
                    home: v.home,
                    home_fixed: v.home_fixed,
                    clock_ms: v.time_ms,
                    clock_offset_ms: v.clock_offset_ms,
                    energy_base_j: v.energy_base_j,
                    workload: v.workload,
                    took_off: v.took_off,
                    reboots: v.reboots,
                    takeovers: v.takeovers,
                    lost_events: v.lost_events,
                    rejoins: v.rejoins,
                    retransmissions: v.retransmissions,
                    refusals: v.refusals,
                    return_reason: v.return_reason.map(str::to_string),
                    memory: if self.policy.recurrent() {
                        v.memory.values().to_vec()
                    } else {
                        Vec::new()
                    },
                })
                .collect(),
        }
    }

    /// Writes the journal to `path` atomically (`complete`: the mission
    /// has ended).
    pub fn save_state(&self, path: &Path, complete: bool) -> std::io::Result<()> {
        crate::report::write_json_atomic(path, &self.journal(complete))
    }

    /// Goes on with the mission journalled in `path`, if there is one and
    /// it has not ended: `Ok(true)` if resumed, `Ok(false)` if there is
    /// nothing to resume (no file, or a finished mission). A file of
    /// another mission (scenario, seed or blob) or a malformed one is an
    /// error: nothing is overwritten.
    pub fn resume_state(&mut self, path: &Path) -> Result<bool, JournalError> {
        let shown = path.display().to_string();
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
            Err(err) => return Err(JournalError::Read { path: shown, err }),
        };
        let malformed = |err: String| JournalError::Malformed {
            path: shown.clone(),
            err,
        };
        let j: Journal = serde_json::from_str(&text).map_err(|e| malformed(e.to_string()))?;
        if j.version != JOURNAL_VERSION {
            return Err(malformed(format!("version {}", j.version)));
        }
        let found = format!(
            "scenario {}, seed {}, blob crc {:08x}",
            j.scenario, j.seed, j.blob_crc32
        );
        if found != self.mission_id() {
            return Err(JournalError::OtherMission {
                path: shown,
                found,
                want: self.mission_id(),
            });
        }
        if j.complete {
            return Ok(false);
        }
        let (n, nf) = (self.vehicles.len(), self.faults.len());
        if j.vehicles.len() != n || j.done_t.len() != nf || j.done_by.len() != nf {
            return Err(malformed(format!(
                "{} vehicles and {} faults, the scenario has {n} and {nf}",
                j.vehicles.len(),
                j.done_t.len()
            )));
        }
        let groups = match &j.groups {
            Some(g) => Some(Grouping::from_groups(g, n).map_err(|e| malformed(e.to_string()))?),
            None => None,
        };
        let state_len = self.policy.info().state_len;
        for v in &j.vehicles {
            let ok = v.memory.is_empty() || v.memory.len() == state_len;
            if !ok || v.memory.iter().any(|x| !x.is_finite()) {
                return Err(malformed(format!(
                    "a vehicle's policy memory holds {} values (finite: {}), the policy carries {state_len}",
                    v.memory.len(),
                    v.memory.iter().all(|x| x.is_finite())
                )));
            }
        }
        self.mission_started = j.mission_started;
        self.mission_time_s = j.mission_time_s;
        self.eval_ms = j.eval_ms;
        self.groups = groups;
        self.grouping_source = j.grouping_source.as_deref().map(known);
        self.grouping_error = j.grouping_error;
        self.send_home = j.send_home.as_deref().map(known);
        self.done_t = j
            .done_t
            .iter()
            .map(|t| t.unwrap_or(f32::INFINITY))
            .collect();
        self.done_by = j.done_by;
        self.control_ticks = j.control_ticks;
        self.setpoints = j.setpoints;
        for (v, s) in self.vehicles.iter_mut().zip(j.vehicles) {
            v.home = s.home;
            v.home_fixed = s.home_fixed || s.home.is_some();
            // The clock it last reported: a smaller one is a reboot while
            // no bridge was listening.
            v.time_ms = s.clock_ms;
            v.clock_offset_ms = s.clock_offset_ms;
            v.energy_base_j = s.energy_base_j;
            v.workload = s.workload;
            v.took_off = s.took_off;
            v.reboots = s.reboots;
            v.takeovers = s.takeovers;
            v.lost_events = s.lost_events;
            v.rejoins = s.rejoins;
            v.retransmissions = s.retransmissions;
            v.refusals = s.refusals;
            v.return_reason = s.return_reason.as_deref().map(known);
            // The policy's memory goes on where it was (a journal of a
            // feed-forward policy, or one written before it, has none).
            v.memory.reset();
            if !s.memory.is_empty() {
                v.memory.values_mut().copy_from_slice(&s.memory);
            }
            // Home is known: not asked for again.
            if v.home_fixed {
                v.wants[Want::Home as usize] = true;
            }
        }
        self.log.push(format!(
            "resumed the mission of {} at mission time {:.1} s: {} of {} faults inspected",
            self.mission_id(),
            self.mission_time_s,
            self.done_t.iter().filter(|t| t.is_finite()).count(),
            nf
        ));
        Ok(true)
    }

    /// Whether the journal is due (bridge time `now`): something of the
    /// mission changed, or a second of mission time or of bridge time
    /// passed since the last write (a SITL at a speedup runs mission time
    /// faster than the bridge's clock).
    pub fn state_due(&mut self, now: std::time::Duration) -> bool {
        let due = self.journal_due
            || now >= self.next_journal
            || self.mission_time_s >= self.journal_mission_s + 1.0;
        if due {
            self.journal_due = false;
            self.next_journal = now + std::time::Duration::from_secs(1);
            self.journal_mission_s = self.mission_time_s;
        }
        due
    }
}
