//! The types the bridge's driver ([`super::run`]) and its state machine
//! ([`super::machine`]) share: the configuration, the phases and outcome,
//! the report, and the grouping at mission start. Both import them from
//! here; neither imports the other's items.

use super::fence_link::FenceReport;
use crate::fence::FenceSettings;
use crate::geo::Anchor;
use crate::link::LinkStats;
use crate::modes::Autopilot;
use crate::report::FaultReport;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Duration;
use swarmpilot_runtime::{GroupLabel, Vec2};
use swarmpilot_sim::grouping::{group_for_policy, GroupNumbering, Grouper, Grouping};
use swarmpilot_sim::{Scenario, Swarm, UavSnapshot};

/// The bridge's default MAVLink system id (MAVSDK's default for companion
/// software). ArduCopter's GCS failsafe counts heartbeats only from
/// SYSID_MYGCS (255 by default): set that parameter to this id where the
/// failsafe is to watch the bridge.
pub const BRIDGE_SYSTEM_ID: u8 = 245;
/// Its component id (MAV_COMP_ID_ONBOARD_COMPUTER).
pub const BRIDGE_COMPONENT_ID: u8 = 191;

/// How the bridge runs.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// Vehicle `i` is heard on `127.0.0.1:base_port + i`.
    pub base_port: u16,
    /// Control ticks per wall-clock second (one actor step per flying
    /// vehicle each).
    pub rate_hz: f64,
    /// Setpoints per wall-clock second to each vehicle, from before the
    /// mode switch until landing (between two control ticks the last
    /// decision repeats). PX4 needs more than 2 Hz for OFFBOARD.
    pub stream_hz: f64,
    /// Where the mission area is on Earth: each vehicle's telemetry is
    /// mapped into the mission frame from its own origin through it.
    pub anchor: Anchor,
    /// The bridge's MAVLink system id.
    pub system_id: u8,
    /// A vehicle silent this long is lost.
    pub lost_after: Duration,
    /// Wait this long for the first heartbeats.
    pub connect_timeout: Duration,
    /// Resend an unanswered command after this long.
    pub retry: Duration,
    /// Give up (report and exit) after this long.
    pub max_wall: Duration,
    /// Energy kept for the way home: return when the energy left is below
    /// this factor times the estimated need.
    pub reserve_factor: f32,
    /// MAVLink 2 signing key.
    pub signing_key: Option<[u8; 32]>,
    /// Where the bridge writes its report.
    pub report: Option<PathBuf>,
    /// The mission journal: read at start to go on with an unfinished
    /// mission of the same scenario, seed and blob (a restarted bridge),
    /// written as the mission goes (see `machine::journal`).
    pub state: Option<PathBuf>,
    /// Print phase changes and vehicle STATUSTEXTs.
    pub verbose: bool,
    /// Pass every policy setpoint through the runtime's safety filter
    /// (`swarmpilot_runtime::safety`, the settings of `swarmpilot eval
    /// --safety`): on by default, `--no-safety` for experiments.
    pub safety: bool,
    /// The geofence each vehicle gets before it arms (the area and the
    /// zones, see [`crate::fence`]); `None` (`--no-fence`): none is
    /// uploaded and the autopilots' fence settings are left as they are.
    pub fence: Option<FenceSettings>,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            base_port: 14540,
            rate_hz: 1.0,
            stream_hz: 10.0,
            anchor: Anchor::default(),
            system_id: BRIDGE_SYSTEM_ID,
            lost_after: Duration::from_secs(3),
            connect_timeout: Duration::from_secs(30),
            retry: Duration::from_millis(500),
            max_wall: Duration::from_secs(3600),
            reserve_factor: 1.25,
            signing_key: None,
            report: None,
            state: None,
            verbose: false,
            safety: true,
            fence: Some(FenceSettings::default()),
        }
    }
}

/// The safety filter's counts over a mission.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SafetyReport {
    /// Whether the filter was on.
    pub enabled: bool,
    /// Policy setpoints it checked.
    pub decisions: u64,
    /// Setpoints changed only to stay in the area.
    pub kept_in: u64,
    /// Setpoints it changed to the nearest safe one (separation, zones).
    pub changed: u64,
    /// Setpoints with no safe candidate (flown best-effort).
    pub best_effort: u64,
    /// Setpoints of the way home (the navigator's route, streamed) changed
    /// to keep a returning vehicle apart from the others.
    pub returns_changed: u64,
}

/// Where a vehicle is in the mission.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// No heartbeat yet.
    Waiting,
    /// Asking for the telemetry streams and the vehicle's origin, waiting
    /// for its pre-arm checks.
    Preparing,
    /// Asking for guided mode (PX4: OFFBOARD, after the takeoff).
    SetGuided,
    /// Arming.
    Arm,
    /// Asking for the takeoff.
    Takeoff,
    /// Climbing to mission altitude.
    Climbing,
    /// Found in the air (a restarted bridge, a vehicle up before it): taken
    /// into guided mode (PX4: OFFBOARD, once setpoints stream) and brought
    /// to the mission altitude where it is.
    Takeover,
    /// At altitude, waiting for the others.
    Ready,
    /// Flown by the actor.
    Flying,
    /// Flying home on the zone-avoiding route.
    Returning,
    /// Landing (MAV_CMD_NAV_LAND at home).
    Landing,
    /// Landed and disarmed.
    Landed,
}

/// How a bridge run ended. The exit status of `swarmpilot-bridge` is
/// [`Outcome::exit_code`]; 2 is bad input (arguments, blob, scenario,
/// state file).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The mission ran and every vehicle landed or was lost: exit 0.
    Completed,
    /// Stopped by a signal (SIGINT, SIGTERM) first: exit 1.
    Stopped,
    /// No vehicle ever took off: every vehicle was refused, lost or silent
    /// before the mission (the report says why, per vehicle): exit 3.
    NothingFlew,
    /// `--max-time` ran out with the mission unfinished: exit 4.
    TimedOut,
    /// No vehicle was heard within the connect timeout: exit 5.
    NoVehicles,
}

impl Outcome {
    /// The process exit status of a run that ended so.
    pub fn exit_code(self) -> u8 {
        match self {
            Outcome::Completed => 0,
            Outcome::Stopped => 1,
            Outcome::NothingFlew => 3,
            Outcome::TimedOut => 4,
            Outcome::NoVehicles => 5,
        }
    }
}

/// One vehicle in the bridge's report.
#[derive(Clone, Debug, Serialize)]
pub struct BridgeVehicle {
    /// System id.
    pub system_id: u8,
    /// Final phase.
    pub phase: Phase,
    /// Lost at the end of the run.
    pub lost: bool,
    /// Times it went silent.
    pub lost_events: u32,
    /// Times it came back.
    pub rejoins: u32,
    /// Times it rebooted (its clock ran back).
    pub reboots: u32,
    /// Times it was taken over in the air.
    pub takeovers: u32,
    /// It was in the air during the mission.
    pub took_off: bool,
    /// Why it did not end the run landed, in one line (never heard, no
    /// autopilot heartbeat, lost, never took off, still flying), with its
    /// last refusal and STATUSTEXT; `None` when it landed.
    pub reason: Option<String>,
    /// The last command it refused, and its answer.
    pub last_refusal: Option<String>,
    /// The last STATUSTEXT it sent.
    pub last_statustext: Option<String>,
    /// Energy spent as BATTERY_STATUS reported it, across reboots (J).
    pub energy_j: Option<f32>,
    /// Battery left as last reported (%).
    pub battery_pct: Option<i8>,
    /// Why it was sent home (`mission_done`, `low_energy`, `horizon`).
    pub return_reason: Option<&'static str>,
    /// Group label the actor used.
    pub group: GroupLabel,
    /// Its autopilot, from its autopilot's heartbeat (`None`: never heard).
    pub autopilot: Option<Autopilot>,
    /// Its local origin in the mission frame (from GPS_GLOBAL_ORIGIN).
    pub origin: Option<Vec2>,
    /// Commands retransmitted for want of an ACK.
    pub retransmissions: u32,
    /// Commands answered TEMPORARILY_REJECTED, DENIED or FAILED.
    pub refusals: u32,
    /// What its link saw.
    pub link: LinkStats,
    /// Its geofence: uploaded, read back and enforced, or why not; the
    /// breaches it reported.
    pub fence: FenceReport,
    /// Where it flew, as the bridge saw it in the mission frame: `[t,
    /// east, north]` (vehicle clock s, m), one point per second
    /// (downsampled past 2048 points).
    pub track: Vec<[f32; 3]>,
}

/// The bridge's own view of the mission, written by `--report`.
#[derive(Clone, Debug, Serialize)]
pub struct BridgeReport {
    /// Scenario name.
    pub scenario: String,
    /// Layout seed.
    pub seed: u64,
    /// The blob's CRC-32.
    pub blob_crc32: u32,
    /// How the run ended.
    pub outcome: Outcome,
    /// The exit status it gives (`outcome`'s).
    pub exit_code: u8,
    /// The mission ran and every vehicle landed or was lost
    /// (`outcome` is `completed`).
    pub complete: bool,
    /// Mission time flown (s, vehicle clock).
    pub mission_time_s: f32,
    /// Faults.
    pub n_faults: usize,
    /// Faults the bridge saw inspected.
    pub inspected: usize,
    /// Inspected / faults.
    pub coverage_rate: f32,
    /// Mean over faults of the mission time of completion; never inspected
    /// counts as the horizon.
    pub mean_inspection_delay_s: f32,
    /// `T·Δt` (s).
    pub horizon_s: f32,
    /// Energy of all vehicles as reported (J).
    pub energy_j: f32,
    /// Where the groups came from (`heuristic`, `llm`, `cache`,
    /// `fallback`, `single`).
    pub grouping_source: Option<&'static str>,
    /// What went wrong on the way to them, if anything.
    pub grouping_error: Option<String>,
    /// Control ticks run.
    pub control_ticks: u64,
    /// Setpoints sent.
    pub setpoints: u64,
    /// Mean actor time per vehicle step (µs).
    pub actor_us: f64,
    /// What the safety filter did.
    pub safety: SafetyReport,
    /// The fence the vehicles were given (`None`: `--no-fence`).
    pub fence: Option<FenceSettings>,
    /// Fence breaches over all vehicles, as they reported them.
    pub fence_breaches: u32,
    /// Per fault.
    pub faults: Vec<FaultReport>,
    /// Per vehicle.
    pub vehicles: Vec<BridgeVehicle>,
}

/// The groups of the swarm at mission start: `grouper` (the heuristic one,
/// or with feature `llm` the LLM one) sees the mission's open faults and
/// the vehicles as telemetry reports them, and groups them as the policy
/// was trained: into at most `max_groups` groups (the blob's trained
/// number), numbered by the blob's `numbering` code, through the one
/// grouping rule ([`group_for_policy`]). `None` if a position
/// lies outside the area or inside a zone.
pub fn mission_grouping(
    grouper: &mut dyn Grouper,
    sc: &Scenario,
    open_faults: &[Vec2],
    uavs: &[UavSnapshot],
    max_groups: usize,
    numbering: u8,
) -> Option<Grouping> {
    let swarm = Swarm::new(sc, uavs.to_vec(), open_faults.to_vec());
    if swarm.misplaced().is_some() {
        return None;
    }
    let numbering = GroupNumbering::from_code(numbering).unwrap_or_default();
    Some(group_for_policy(grouper, &swarm, max_groups, numbering))
}
