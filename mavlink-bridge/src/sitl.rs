//! SITL-style simulated vehicles: one per UAV of a scenario, in the
//! simulator's physics, that look like an autopilot over MAVLink.
//!
//! [`Sitl`] is the world and every vehicle's autopilot logic, with no I/O:
//! [`Sitl::handle`] takes a received message and queues the replies,
//! [`Sitl::step`] advances the physics by one tick and queues the telemetry
//! that is due, [`Sitl::drain`] hands a vehicle's outgoing messages to its
//! link. [`run`] drives it over UDP in (scaled) real time.
//!
//! ## Physics
//! The horizontal motion, the zones and the energy of every airborne tick
//! are [`swarmpilot_sim::physics::fly`] (eq. 1–4) at the commanded
//! velocity, clamped to `v_max` (return-to-launch follows the shortest
//! path around the zones, [`Navigator`]); inspections are
//! [`swarmpilot_sim::physics::assign_inspections`] (9b)–(9c) over the
//! vehicles at mission altitude; collisions are counted as events (a pair
//! coming closer than the collision distance). The layout (launch points
//! and faults) is the simulator's episode 0 of `--seed`, the one
//! `swarmpilot eval --seed N` draws first. What the 2-D simulator does not
//! have is modelled simply and documented here: vertical motion at
//! [`CLIMB_MPS`] / [`DESCENT_MPS`], paid at the hover power `P(0)` of eq. (3);
//! no propulsion energy on the ground; velocity commands are followed
//! without lag.
//!
//! ## Time
//! Everything runs on simulated time (ticks of [`TICK_S`]), as ArduPilot's
//! SITL does: with `--speedup X` the failsafe timers and telemetry rates
//! are X times faster in wall time, so a ground station must talk X times
//! faster too. `time_boot_ms` is simulated time.
//!
//! ## Frames
//! LOCAL_POSITION_NED `x` is north, `y` east, `z` down, from the vehicle's
//! local origin. Strict (the default), as on a real autopilot, that origin
//! is where the vehicle booted (its EKF origin, its launch point), so every
//! vehicle has its own; GPS_GLOBAL_ORIGIN and HOME_POSITION say where it is
//! on Earth, and GLOBAL_POSITION_INT places the vehicle there through the
//! area's [`Anchor`] (flat earth). Lenient, all vehicles share the area's
//! south-west corner as origin.
//!
//! ## Strict and lenient
//! By default each vehicle behaves as the autopilot it impersonates
//! (`--autopilot px4 | ardupilot`) on the points a companion computer
//! depends on; `--lenient` keeps the permissive vehicle of earlier
//! versions for quick loops. What strict imitates, and where upstream
//! documents it:
//!
//! - **Mode changes.** PX4 reads MAV_CMD_DO_SET_MODE as param2 = main mode
//!   and param3 = sub mode, each cast to a byte (PX4 `Commander.cpp`,
//!   `VEHICLE_CMD_DO_SET_MODE`); a packed `custom_mode` in param2 reads as
//!   main mode 0 and is refused. ArduCopter reads param2 as its flat mode
//!   number (GCS_MAVLINK `handle_command_do_set_mode`).
//! - **PX4 offboard** (PX4 user guide, "Offboard Mode"): OFFBOARD is
//!   accepted, and arming in it, only while setpoints stream at more than
//!   2 Hz (one within [`OFFBOARD_STREAM_S`]); without a setpoint for `COM_OF_LOSS_T`
//!   ([`SitlConfig::offboard_loss_s`], 1 s) the vehicle leaves OFFBOARD for
//!   Hold (AUTO.LOITER). Setpoints count for the stream in any mode.
//! - **ArduCopter guided** (ArduCopter docs, "Guided Mode"; GUID_TIMEOUT):
//!   without a new setpoint for 3 s the vehicle holds.
//! - **Pre-arm checks.** For [`SitlConfig::boot_s`] after boot the GPS has
//!   no fix and the EKF no origin: arming is refused (PX4:
//!   TEMPORARILY_REJECTED, its answer to a denied arming transition;
//!   ArduCopter: FAILED with a "PreArm:" STATUSTEXT), SYS_STATUS reports
//!   the pre-arm check unhealthy, and GPS_GLOBAL_ORIGIN and HOME_POSITION
//!   are not available yet (REQUEST_MESSAGE answers FAILED).
//! - **Takeoff.** PX4: MAV_CMD_NAV_TAKEOFF in any mode once armed; param7
//!   is an AMSL altitude (NaN: MIS_TAKEOFF_ALT, 2.5 m), the vehicle flies
//!   AUTO.TAKEOFF and then holds (AUTO.LOITER). ArduCopter: in GUIDED and
//!   armed only; param7 is the altitude above home.
//! - **Altitude estimate.** Reported altitudes carry a per-vehicle bias
//!   (up to [`SitlConfig::alt_bias_m`]) and noise
//!   ([`SitlConfig::alt_noise_m`], uniform); the vehicle holds its
//!   estimate at the target, so its true altitude is off by the bias.
//! - **RTL.** Both fly a straight line home at the current altitude (in
//!   the 2-D world: no climb to RTL_ALT / RTL_RETURN_ALT), which a
//!   restricted zone in the way blocks; then land and disarm.
//! - **GCS heartbeats** (ArduCopter): only those from SYSID_MYGCS (255 by
//!   default, parameter and `--sysid-mygcs`) count for the GCS failsafe.
//! - **Stream rates.** MAV_CMD_SET_MESSAGE_INTERVAL faster than the
//!   physics tick ([`TICK_S`]) is refused (DENIED), never acknowledged and
//!   then not delivered.
//! - **Landed state**: EXTENDED_SYS_STATE streams it.
//!
//! Not imitated: RC, geofences, missions, the climb of RTL, wind, the
//! attitude loop, EKF resets, PX4's arming in OFFBOARD from a stick input.

pub use crate::geo::Anchor;
use crate::link::{Link, RawFrame, Received};
use crate::modes::{Autopilot, FlightMode};
use mavlink::dialects::common::*;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use swarmpilot_runtime::{Rect, Vec2};
use swarmpilot_sim::baselines::Navigator;
use swarmpilot_sim::physics::{assign_inspections, fly, PowerModel};
use swarmpilot_sim::{Layout, Scenario};

use crate::report::{
    fault_outcome, write_json_atomic, FaultReport, ALTITUDE_TOLERANCE_M, TAKEOFF_DONE_M,
};

/// Physics tick (simulated seconds).
pub const TICK_S: f32 = 0.1;
/// Climb rate of a takeoff (m/s, ArduPilot's default WPNAV_SPEED_UP).
pub const CLIMB_MPS: f32 = 2.5;
/// Descent rate when landing (m/s).
pub const DESCENT_MPS: f32 = 1.5;
/// Armed on the ground without taking off for this long: disarm (s,
/// ArduPilot's DISARM_DELAY).
pub const AUTO_DISARM_S: f32 = 10.0;
/// RTL switches to landing this close to home (m).
pub const HOME_RADIUS_M: f32 = 0.5;
/// A zone STATUSTEXT is repeated at most this often per vehicle (s).
pub const ZONE_TEXT_PERIOD_S: f32 = 2.0;
/// PX4's MIS_TAKEOFF_ALT: the takeoff altitude when param7 is NaN (m).
pub const PX4_DEFAULT_TAKEOFF_M: f32 = 2.5;
/// What PX4 counts as a setpoint stream for OFFBOARD: a setpoint within
/// the last this many seconds (the docs' "more than 2 Hz").
pub const OFFBOARD_STREAM_S: f32 = 0.5;
/// Nominal pack voltage full / empty (V) of the battery telemetry (a 3S
/// LiPo, linear in the remaining energy).
pub const PACK_V: (f32, f32) = (12.6, 10.5);
/// With `--exit-when-done`, the vehicles keep talking this long after the
/// mission is done, so that ground stations see the final state (s).
pub const EXIT_GRACE_S: f32 = 3.0;
/// Our component id (MAV_COMP_ID_AUTOPILOT1).
pub const COMPONENT_ID: u8 = 1;
/// `param2` of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air.
pub const FORCE_DISARM_MAGIC: f32 = 21196.0;

/// The telemetry streams and their default intervals (µs of simulated
/// time); MAV_CMD_SET_MESSAGE_INTERVAL changes them per vehicle.
pub const STREAMS: [(u32, i64); 7] = [
    (0, 1_000_000),   // HEARTBEAT
    (1, 1_000_000),   // SYS_STATUS
    (147, 1_000_000), // BATTERY_STATUS
    (32, 100_000),    // LOCAL_POSITION_NED
    (33, 200_000),    // GLOBAL_POSITION_INT
    (30, 100_000),    // ATTITUDE
    (245, 1_000_000), // EXTENDED_SYS_STATE
];

/// The parameters an ArduCopter vehicle answers: its system id
/// (read-only), the two failsafe timeouts (s) and its ground station's
/// system id, which PARAM_SET changes per vehicle.
pub const PARAMS: [(&str, MavParamType); 4] = [
    ("SYSID_THISMAV", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("GUID_TIMEOUT", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("FS_GCS_TIMEOUT", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("SYSID_MYGCS", MavParamType::MAV_PARAM_TYPE_REAL32),
];

/// The parameters a PX4 vehicle answers: MIS_TAKEOFF_ALT (the takeoff
/// altitude when NAV_TAKEOFF's param7 is NaN; MAVSDK's
/// `set_takeoff_altitude` sets it) and COM_OF_LOSS_T (s).
pub const PX4_PARAMS: [(&str, MavParamType); 2] = [
    ("MIS_TAKEOFF_ALT", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("COM_OF_LOSS_T", MavParamType::MAV_PARAM_TYPE_REAL32),
];

/// A uniform number in `[-1, 1]` from a splitmix64 state.
fn uniform(state: &mut u64) -> f32 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
}

/// The parameter table of `autopilot`.
pub fn params_of(autopilot: Autopilot) -> &'static [(&'static str, MavParamType)] {
    match autopilot {
        Autopilot::Ardupilot => &PARAMS,
        Autopilot::Px4 => &PX4_PARAMS,
    }
}

/// Index in `table` of a 16-byte, NUL-padded parameter id.
fn param_index(table: &[(&str, MavParamType)], id: &[u8]) -> Option<usize> {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    let name = std::str::from_utf8(&id[..end]).ok()?;
    table.iter().position(|(n, _)| *n == name)
}

/// A scheduled fault injection, for tests and demonstrations. Times are
/// mission time (from the first honoured setpoint), so that "mid-mission"
/// does not depend on how long the ground side took to take off.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Injection {
    /// Vehicle `sys` dies at time `at_s` (crash: it stops flying and
    /// talking for good).
    Kill {
        /// System id.
        sys: u8,
        /// Simulated time (s).
        at_s: f32,
    },
    /// Vehicle `sys` loses its link from `from_s` to `to_s` but keeps
    /// flying (its failsafes act).
    Outage {
        /// System id.
        sys: u8,
        /// Start (s).
        from_s: f32,
        /// End (s).
        to_s: f32,
    },
}

/// Settings of the simulated vehicles.
#[derive(Clone, Debug)]
pub struct SitlConfig {
    /// Which autopilot to impersonate (mode numbers, autopilot id).
    pub autopilot: Autopilot,
    /// Behave as that autopilot does (see the module documentation);
    /// `false`: the permissive vehicle of `--lenient`.
    pub strict: bool,
    /// Strict: seconds after boot before GPS, EKF origin and home are
    /// ready and arming is allowed.
    pub boot_s: f32,
    /// Strict: the largest per-vehicle bias of the reported altitude (m).
    pub alt_bias_m: f32,
    /// Strict: amplitude of the reported altitude's noise (m, uniform).
    pub alt_noise_m: f32,
    /// Strict PX4: OFFBOARD without a setpoint this long falls back to
    /// Hold (s, COM_OF_LOSS_T).
    pub offboard_loss_s: f32,
    /// Strict ArduCopter: the system id whose heartbeats count for the GCS
    /// failsafe (SYSID_MYGCS).
    pub sysid_mygcs: u8,
    /// Guided without a new setpoint for this long: hold position (s).
    pub setpoint_timeout_s: f32,
    /// No ground-station heartbeat for this long while flying: return to
    /// launch (s). Armed only once a heartbeat was heard.
    pub gcs_timeout_s: f32,
    /// Where the area is on Earth.
    pub anchor: Anchor,
    /// Fault injections.
    pub injections: Vec<Injection>,
}

impl Default for SitlConfig {
    /// Strict ArduCopter vehicles.
    fn default() -> Self {
        SitlConfig {
            autopilot: Autopilot::Ardupilot,
            strict: true,
            boot_s: 3.0,
            alt_bias_m: 0.1,
            alt_noise_m: 0.02,
            offboard_loss_s: 1.0,
            sysid_mygcs: 255,
            setpoint_timeout_s: 3.0,
            gcs_timeout_s: 5.0,
            anchor: Anchor::default(),
            injections: Vec::new(),
        }
    }
}

impl SitlConfig {
    /// The permissive vehicles of `--lenient`: ready at boot, one shared
    /// origin, exact altitude, packed PX4 modes, any stream rate (clamped),
    /// RTL around the zones.
    pub fn lenient(autopilot: Autopilot) -> Self {
        SitlConfig {
            autopilot,
            strict: false,
            boot_s: 0.0,
            alt_bias_m: 0.0,
            alt_noise_m: 0.0,
            ..SitlConfig::default()
        }
    }
}

/// A failsafe or injection that fired.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Event {
    /// Simulated time (s).
    pub t_s: f32,
    /// What happened.
    pub kind: EventKind,
}

/// Kinds of [`Event`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum EventKind {
    /// No setpoint for the timeout in guided: holding position.
    SetpointTimeout,
    /// No ground-station heartbeat for the timeout: returning to launch.
    GcsLost,
    /// The battery is empty: landing where it is.
    BatteryExhausted,
    /// Killed by an injection.
    Killed,
    /// PX4: no setpoint for COM_OF_LOSS_T in OFFBOARD: holding.
    OffboardLost,
    /// Disarmed on the ground after [`AUTO_DISARM_S`] without a takeoff.
    AutoDisarm,
}

/// What a velocity or position target asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Target {
    /// Horizontal velocity `[east, north]` and climb rate (m/s, up).
    Velocity { v: Vec2, climb: Option<f32> },
    /// Horizontal position `[east, north]` and altitude (m).
    Position { p: Vec2, alt: Option<f32> },
}

/// One simulated vehicle.
#[derive(Clone, Debug)]
pub struct Vehicle {
    /// MAVLink system id (UAV index + 1).
    pub sys: u8,
    /// `[east, north]` position (m from the area's origin).
    pub pos: Vec2,
    /// Altitude above the ground (m).
    pub alt: f32,
    /// `[east, north]` velocity over the last tick (m/s).
    pub vel: Vec2,
    /// Vertical velocity over the last tick (m/s, up).
    pub climb: f32,
    /// Launch point.
    pub home: Vec2,
    /// Current mode.
    pub mode: FlightMode,
    /// Motors armed.
    pub armed: bool,
    /// Was ever airborne.
    pub flew: bool,
    /// Propulsion energy spent (J).
    pub energy_used_j: f32,
    /// Upload time taken on so far, (9c) (s).
    pub workload_s: f32,
    /// Horizontal distance flown (m).
    pub distance_m: f32,
    /// Blocked zone entries.
    pub zone_blocks: u32,
    /// Failsafes and injections, in order.
    pub events: Vec<Event>,
    /// Dead (injection).
    pub killed: bool,
    /// Guided without a setpoint this long: hold (s; parameter GUID_TIMEOUT).
    pub setpoint_timeout_s: f32,
    /// No GCS heartbeat this long: RTL (s; parameter FS_GCS_TIMEOUT).
    pub gcs_timeout_s: f32,
    /// ArduCopter's SYSID_MYGCS.
    pub sysid_mygcs: u8,
    /// PX4's MIS_TAKEOFF_ALT (m).
    pub takeoff_alt_m: f32,
    /// PX4's COM_OF_LOSS_T (s).
    pub offboard_loss_s: f32,
    /// Its local origin in the mission frame (strict: where it booted).
    pub origin: Vec2,
    /// Bias of its reported altitude (m).
    pub alt_bias: f32,
    noise: u64,
    /// Arrival time of its last setpoint (any mode).
    last_setpoint_t: f32,
    takeoff_to: Option<f32>,
    hold_alt: f32,
    target: Option<Target>,
    last_target_t: f32,
    target_timed_out: bool,
    gcs_heard_t: Option<f32>,
    gcs_lost: bool,
    exhausted: bool,
    ground_since_t: f32,
    last_zone_text_t: f32,
    intervals_us: [i64; STREAMS.len()],
    next_due_t: [f32; STREAMS.len()],
    outbox: Vec<Out>,
}

/// A message to send: typed, or a raw payload of the common dialect.
// The raw variant is rare; boxing the typed one would allocate per message.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Out {
    /// A typed message.
    Msg(MavMessage),
    /// Message id and wire payload (for ACKs of command ids outside the
    /// dialect).
    Raw(u32, Vec<u8>),
}

impl Vehicle {
    fn new(sys: u8, pos: Vec2, seed: u64, cfg: &SitlConfig) -> Self {
        // A deterministic bias per vehicle and seed, in [-1, 1]·alt_bias_m.
        let mut noise = seed ^ (u64::from(sys) << 32) ^ 0x9e37_79b9_7f4a_7c15;
        let alt_bias = uniform(&mut noise) * cfg.alt_bias_m;
        Vehicle {
            setpoint_timeout_s: cfg.setpoint_timeout_s,
            gcs_timeout_s: cfg.gcs_timeout_s,
            sysid_mygcs: cfg.sysid_mygcs,
            takeoff_alt_m: PX4_DEFAULT_TAKEOFF_M,
            offboard_loss_s: cfg.offboard_loss_s,
            origin: if cfg.strict { pos } else { [0.0; 2] },
            alt_bias,
            noise,
            last_setpoint_t: f32::NEG_INFINITY,
            sys,
            pos,
            alt: 0.0,
            vel: [0.0; 2],
            climb: 0.0,
            home: pos,
            mode: FlightMode::Manual,
            armed: false,
            flew: false,
            energy_used_j: 0.0,
            workload_s: 0.0,
            distance_m: 0.0,
            zone_blocks: 0,
            events: Vec::new(),
            killed: false,
            takeoff_to: None,
            hold_alt: 0.0,
            target: None,
            last_target_t: 0.0,
            target_timed_out: false,
            gcs_heard_t: None,
            gcs_lost: false,
            exhausted: false,
            ground_since_t: 0.0,
            last_zone_text_t: f32::NEG_INFINITY,
            intervals_us: STREAMS.map(|(_, us)| us),
            next_due_t: [0.0; STREAMS.len()],
            outbox: Vec::new(),
        }
    }

    /// In the air (not on the ground, not dead).
    pub fn airborne(&self) -> bool {
        self.alt > 0.0 && !self.killed
    }

    /// Whether setpoints stream as PX4's OFFBOARD needs at time `t`.
    pub fn streaming(&self, t: f32) -> bool {
        t - self.last_setpoint_t <= OFFBOARD_STREAM_S + 1e-4
    }

    /// Its altitude as its estimator reports it at `time_boot_ms`: truth
    /// plus bias plus noise of `amplitude` (on the ground: 0, as after a
    /// baro calibration at boot).
    fn alt_estimate(&self, time_boot_ms: u32, amplitude: f32) -> f32 {
        if self.alt <= 0.0 {
            return 0.0;
        }
        let mut state = self.noise ^ u64::from(time_boot_ms).wrapping_mul(0x2545_f491_4f6c_dd1d);
        (self.alt + self.alt_bias + uniform(&mut state) * amplitude).max(0.0)
    }

    fn text(&mut self, severity: MavSeverity, text: &str) {
        self.outbox
            .push(Out::Msg(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: text.into(),
            })));
    }

    fn event(&mut self, t: f32, kind: EventKind) {
        self.events.push(Event { t_s: t, kind });
    }

    fn ack(&mut self, command: MavCmd, result: MavResult) {
        self.outbox
            .push(Out::Msg(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command,
                result,
            })));
    }
}

/// How [`Sitl::handle`] dealt with a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Handled {
    /// Acted on (or answered).
    Acted,
    /// Addressed to another system or component: ignored.
    Foreign,
    /// Not a message the vehicle acts on: ignored.
    Unhandled,
}

/// The world of simulated vehicles.
#[derive(Debug)]
pub struct Sitl {
    sc: Scenario,
    seed: u64,
    zones: Vec<Rect>,
    nav: Navigator,
    power: PowerModel,
    cfg: SitlConfig,
    /// The vehicles, index `i` is system `i + 1`.
    pub vehicles: Vec<Vehicle>,
    fx: Vec<f32>,
    fy: Vec<f32>,
    done_t: Vec<f32>,
    done_by: Vec<Option<u8>>,
    t: f32,
    mission_start_t: Option<f32>,
    contact: Vec<bool>,
    collisions: u32,
    /// Scratch of the inspection rule, per vehicle.
    scratch: (Vec<f32>, Vec<f32>, Vec<bool>, Vec<f32>),
}

impl Sitl {
    /// The vehicles of `sc` at the launch points of the simulator's episode
    /// 0 for `seed` (the first episode `swarmpilot eval --seed` draws), on
    /// the ground and disarmed.
    pub fn new(sc: &Scenario, seed: u64, cfg: SitlConfig) -> Self {
        let layout = Layout::of_seed(sc, seed);
        let vehicles = (0..sc.n_uavs)
            .map(|j| Vehicle::new((j + 1) as u8, layout.uavs[j], seed, &cfg))
            .collect();
        let faults = layout.faults;
        let n = sc.n_uavs;
        Sitl {
            sc: sc.clone(),
            seed,
            zones: sc.zone_rects(),
            nav: Navigator::new(&sc.zone_rects(), sc.world.size_m),
            power: PowerModel::new(&sc.energy),
            cfg,
            vehicles,
            fx: faults.iter().map(|f| f[0]).collect(),
            fy: faults.iter().map(|f| f[1]).collect(),
            done_t: vec![f32::INFINITY; sc.n_faults],
            done_by: vec![None; sc.n_faults],
            t: 0.0,
            mission_start_t: None,
            contact: vec![false; n * n],
            collisions: 0,
            scratch: (vec![0.0; n], vec![0.0; n], vec![false; n], vec![0.0; n]),
        }
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.sc
    }

    /// Simulated time (s).
    pub fn time_s(&self) -> f32 {
        self.t
    }

    /// Fault positions.
    pub fn faults(&self) -> Vec<Vec2> {
        self.fx
            .iter()
            .zip(&self.fy)
            .map(|(&x, &y)| [x, y])
            .collect()
    }

    fn time_boot_ms(&self) -> u32 {
        (self.t as f64 * 1000.0).round() as u32
    }

    /// Whether vehicle `i` is on the air (not killed, not in a link outage).
    pub fn link_up(&self, i: usize) -> bool {
        let v = &self.vehicles[i];
        !v.killed
            && !self.cfg.injections.iter().any(|inj| match *inj {
                Injection::Outage { sys, from_s, to_s } => {
                    let m = self.mission_time_s();
                    sys == v.sys && m.is_some_and(|m| m >= from_s && m < to_s)
                }
                Injection::Kill { .. } => false,
            })
    }

    /// Mission time (s since the first honoured setpoint), once started.
    pub fn mission_time_s(&self) -> Option<f32> {
        self.mission_start_t.map(|s| self.t - s)
    }

    /// Takes the messages vehicle `i` has to send.
    pub fn drain(&mut self, i: usize) -> Vec<Out> {
        std::mem::take(&mut self.vehicles[i].outbox)
    }

    /// Acts on a message vehicle `i` received from a ground station.
    pub fn handle(&mut self, i: usize, rx: &Received) -> Handled {
        let t = self.t;
        let sys = self.vehicles[i].sys;
        if rx.header.system_id == u32::from(sys) {
            return Handled::Foreign; // our own id from elsewhere: not a GCS
        }
        let for_us = |ts: u8, tc: u8| (ts == 0 || ts == sys) && (tc == 0 || tc == COMPONENT_ID);
        match &rx.msg {
            MavMessage::HEARTBEAT(_) => {
                let strict_ap = self.cfg.strict && self.cfg.autopilot == Autopilot::Ardupilot;
                let v = &mut self.vehicles[i];
                if strict_ap && rx.header.system_id != u32::from(v.sysid_mygcs) {
                    // ArduCopter: only SYSID_MYGCS is its ground station.
                    return Handled::Acted;
                }
                v.gcs_heard_t = Some(t);
                if v.gcs_lost {
                    v.gcs_lost = false;
                    v.text(MavSeverity::MAV_SEVERITY_INFO, "GCS link regained");
                }
                Handled::Acted
            }
            MavMessage::COMMAND_LONG(c) => {
                if !for_us(c.target_system, c.target_component) {
                    return Handled::Foreign;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let r = self.command(i, c.command, p);
                self.vehicles[i].ack(c.command, r);
                Handled::Acted
            }
            MavMessage::COMMAND_INT(c) => {
                if !for_us(c.target_system, c.target_component) {
                    return Handled::Foreign;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                let r = self.command(i, c.command, p);
                self.vehicles[i].ack(c.command, r);
                Handled::Acted
            }
            // Deprecated since 2015 but still sent by ground stations
            // (pymavlink's set_mode on older firmware).
            #[allow(deprecated)]
            MavMessage::SET_MODE(m) => {
                if m.target_system != sys {
                    return Handled::Foreign;
                }
                let r = self.set_mode_custom(i, m.custom_mode);
                self.vehicles[i].ack(MavCmd::MAV_CMD_DO_SET_MODE, r);
                Handled::Acted
            }
            MavMessage::PARAM_REQUEST_LIST(r) => {
                if !for_us(r.target_system, r.target_component) {
                    return Handled::Foreign;
                }
                for k in 0..params_of(self.cfg.autopilot).len() {
                    let m = self.param_value(i, k);
                    self.vehicles[i].outbox.push(Out::Msg(m));
                }
                Handled::Acted
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                if !for_us(r.target_system, r.target_component) {
                    return Handled::Foreign;
                }
                let k = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                        .filter(|&k| k < params_of(self.cfg.autopilot).len())
                } else {
                    param_index(params_of(self.cfg.autopilot), &r.param_id[..])
                };
                match k {
                    Some(k) => {
                        let m = self.param_value(i, k);
                        self.vehicles[i].outbox.push(Out::Msg(m));
                        Handled::Acted
                    }
                    None => Handled::Unhandled,
                }
            }
            MavMessage::PARAM_SET(p) => {
                if !for_us(p.target_system, p.target_component) {
                    return Handled::Foreign;
                }
                let table = params_of(self.cfg.autopilot);
                let Some(k) = param_index(table, &p.param_id[..]) else {
                    return Handled::Unhandled;
                };
                let v = &mut self.vehicles[i];
                let x = p.param_value;
                // Read-only or out of range: unchanged, and the reply says so.
                if x.is_finite() && x > 0.0 && x <= 3600.0 {
                    match table[k].0 {
                        "MIS_TAKEOFF_ALT" => v.takeoff_alt_m = x,
                        "COM_OF_LOSS_T" => v.offboard_loss_s = x,
                        "GUID_TIMEOUT" => v.setpoint_timeout_s = x,
                        "FS_GCS_TIMEOUT" => v.gcs_timeout_s = x,
                        "SYSID_MYGCS" if x.fract() == 0.0 && x <= 255.0 => v.sysid_mygcs = x as u8,
                        _ => {}
                    }
                }
                let m = self.param_value(i, k);
                self.vehicles[i].outbox.push(Out::Msg(m));
                Handled::Acted
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => {
                if !for_us(s.target_system, s.target_component) {
                    return Handled::Foreign;
                }
                self.position_target(i, s);
                Handled::Acted
            }
            _ => Handled::Unhandled,
        }
    }

    /// Answers frames that passed the checks but did not decode: a command
    /// whose id is outside the dialect gets UNSUPPORTED, as an autopilot
    /// answers any command it does not know.
    pub fn handle_raw(&mut self, i: usize, f: &RawFrame) -> Handled {
        let sys = self.vehicles[i].sys;
        let (cmd_at, ts_at, tc_at) = match f.id {
            76 => (28, 30, 31), // COMMAND_LONG: 7 floats, command, targets
            75 => (28, 30, 31), // COMMAND_INT: 4 floats, x, y, z, command, targets
            _ => return Handled::Unhandled,
        };
        let byte = |k: usize| f.payload.get(k).copied().unwrap_or(0);
        let (ts, tc) = (byte(ts_at), byte(tc_at));
        if !((ts == 0 || ts == sys) && (tc == 0 || tc == COMPONENT_ID)) {
            return Handled::Foreign;
        }
        let cmd = [byte(cmd_at), byte(cmd_at + 1)];
        let unsupported = MavResult::MAV_RESULT_UNSUPPORTED as u8;
        self.vehicles[i]
            .outbox
            .push(Out::Raw(77, vec![cmd[0], cmd[1], unsupported]));
        Handled::Acted
    }

    /// Strict and still booting: GPS, EKF origin and home not ready.
    fn booting(&self) -> bool {
        self.cfg.strict && self.t < self.cfg.boot_s
    }

    fn command(&mut self, i: usize, cmd: MavCmd, p: [f32; 7]) -> MavResult {
        use MavResult::*;
        let t = self.t;
        let h = self.sc.world.altitude_m;
        let px4 = self.cfg.autopilot == Autopilot::Px4;
        let strict = self.cfg.strict;
        let booting = self.booting();
        match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let v = &mut self.vehicles[i];
                if p[0] >= 0.5 {
                    let offboard_unfed =
                        strict && px4 && v.mode == FlightMode::Guided && !v.streaming(t);
                    if v.armed {
                        MAV_RESULT_ACCEPTED
                    } else if v.exhausted || v.airborne() {
                        MAV_RESULT_DENIED
                    } else if booting || offboard_unfed {
                        if px4 {
                            let why = if booting {
                                "Preflight Fail: GPS fix and EKF origin not ready"
                            } else {
                                "Arming denied: no offboard setpoint stream"
                            };
                            v.text(MavSeverity::MAV_SEVERITY_CRITICAL, why);
                            MAV_RESULT_TEMPORARILY_REJECTED
                        } else {
                            v.text(MavSeverity::MAV_SEVERITY_CRITICAL, "PreArm: Need 3D Fix");
                            MAV_RESULT_FAILED
                        }
                    } else {
                        v.armed = true;
                        v.ground_since_t = t;
                        MAV_RESULT_ACCEPTED
                    }
                } else if !v.airborne() {
                    v.armed = false;
                    MAV_RESULT_ACCEPTED
                } else if p[1] == FORCE_DISARM_MAGIC {
                    // Motors off in the air: it falls.
                    v.armed = false;
                    v.alt = 0.0;
                    v.takeoff_to = None;
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                let ground_amsl = self.cfg.anchor.alt_m as f32;
                let v = &mut self.vehicles[i];
                // The altitude the estimate is to reach, above home.
                let to = if strict && px4 {
                    // PX4: param7 is AMSL; NaN is MIS_TAKEOFF_ALT.
                    if p[6].is_finite() {
                        p[6] - ground_amsl
                    } else {
                        v.takeoff_alt_m
                    }
                } else if p[6].is_finite() && p[6] > 0.0 {
                    p[6]
                } else {
                    h
                };
                // PX4 takes off from any mode (it switches to AUTO.TAKEOFF);
                // ArduCopter only in GUIDED.
                let mode_ok = (strict && px4) || v.mode == FlightMode::Guided;
                if !v.armed || v.airborne() || !mode_ok || v.exhausted || to <= 0.0 {
                    MAV_RESULT_DENIED
                } else {
                    if strict && px4 {
                        v.mode = FlightMode::Hold; // AUTO.TAKEOFF, then AUTO.LOITER
                    }
                    // The vehicle holds its estimate at `to`: the truth is
                    // off by the bias.
                    let truth = to - v.alt_bias;
                    v.takeoff_to = Some(truth);
                    v.hold_alt = truth;
                    v.target = None;
                    MAV_RESULT_ACCEPTED
                }
            }
            MavCmd::MAV_CMD_NAV_LAND => self.set_mode(i, FlightMode::Land),
            MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH => self.set_mode(i, FlightMode::ReturnToLaunch),
            MavCmd::MAV_CMD_DO_SET_MODE => {
                // param1: base mode; its CUSTOM_MODE_ENABLED bit says param2
                // (and for PX4 param3) is the autopilot's custom mode.
                if (p[0] as u32) & 1 == 0 {
                    return MAV_RESULT_DENIED;
                }
                if strict && px4 {
                    // PX4 casts param2 (main mode) and param3 (sub mode) to
                    // bytes: a packed custom_mode reads as main mode 0.
                    let main = (p[1].max(0.0) as u32) as u8;
                    let sub = (p[2].max(0.0) as u32) as u8;
                    let custom = (u32::from(main) << 16) | (u32::from(sub) << 24);
                    if (main, sub) == (4, 2) {
                        // AUTO.TAKEOFF (what MAVSDK's takeoff asks PX4 for):
                        // a takeoff to MIS_TAKEOFF_ALT.
                        let nan = f32::NAN;
                        return self.command(
                            i,
                            MavCmd::MAV_CMD_NAV_TAKEOFF,
                            [0.0, 0.0, 0.0, nan, nan, nan, nan],
                        );
                    }
                    let Some(m) = self.cfg.autopilot.mode_of(custom) else {
                        let text = format!("unknown mode: main {main}, sub {sub}");
                        self.vehicles[i].text(MavSeverity::MAV_SEVERITY_WARNING, &text);
                        return MAV_RESULT_DENIED;
                    };
                    if m == FlightMode::Guided && !self.vehicles[i].streaming(t) {
                        self.vehicles[i].text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "Switching to Offboard is currently not available: no setpoint stream",
                        );
                        return MAV_RESULT_TEMPORARILY_REJECTED;
                    }
                    return self.set_mode(i, m);
                }
                if strict && booting && p[1] as u32 == 4 {
                    // ArduCopter: GUIDED needs a position estimate.
                    self.vehicles[i].text(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "Flight mode change failed",
                    );
                    return MAV_RESULT_FAILED;
                }
                self.set_mode_custom(i, p[1].max(0.0) as u32)
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                let Some(k) = STREAMS.iter().position(|&(s, _)| s == id) else {
                    return MAV_RESULT_DENIED;
                };
                let us = p[1];
                if strict && us > 0.0 && us < TICK_S * 1e6 - 1.0 {
                    // Faster than the physics tick: not a rate it can give.
                    return MAV_RESULT_DENIED;
                }
                let v = &mut self.vehicles[i];
                v.intervals_us[k] = if us == 0.0 {
                    STREAMS[k].1
                } else if us < 0.0 {
                    -1
                } else {
                    // At most one message per tick.
                    (us as i64).max((TICK_S * 1e6) as i64)
                };
                v.next_due_t[k] = t;
                MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0] as u32;
                if id == 148 {
                    let msg = self.autopilot_version(i);
                    self.vehicles[i].outbox.push(Out::Msg(msg));
                    MAV_RESULT_ACCEPTED
                } else if matches!(id, 49 | 242) && booting {
                    MAV_RESULT_FAILED // no EKF origin, no home yet
                } else if let Some(msg) = self.stream_message(i, id) {
                    self.vehicles[i].outbox.push(Out::Msg(msg));
                    MAV_RESULT_ACCEPTED
                } else {
                    MAV_RESULT_DENIED
                }
            }
            // Superseded by REQUEST_MESSAGE, still what many GCSs send.
            #[allow(deprecated)]
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                let msg = self.autopilot_version(i);
                self.vehicles[i].outbox.push(Out::Msg(msg));
                MAV_RESULT_ACCEPTED
            }
            _ => MAV_RESULT_UNSUPPORTED,
        }
    }

    /// PARAM_VALUE of parameter `k` of vehicle `i`.
    fn param_value(&self, i: usize, k: usize) -> MavMessage {
        let v = &self.vehicles[i];
        let table = params_of(self.cfg.autopilot);
        let (name, ty) = table[k];
        let value = match name {
            "MIS_TAKEOFF_ALT" => v.takeoff_alt_m,
            "COM_OF_LOSS_T" => v.offboard_loss_s,
            "SYSID_THISMAV" => f32::from(v.sys),
            "GUID_TIMEOUT" => v.setpoint_timeout_s,
            "SYSID_MYGCS" => f32::from(v.sysid_mygcs),
            _ => v.gcs_timeout_s,
        };
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value,
            param_count: table.len() as u16,
            param_index: k as u16,
            param_id: name.into(),
            param_type: ty,
        })
    }

    fn set_mode_custom(&mut self, i: usize, custom: u32) -> MavResult {
        match self.cfg.autopilot.mode_of(custom) {
            Some(m) => self.set_mode(i, m),
            None => MavResult::MAV_RESULT_DENIED,
        }
    }

    fn set_mode(&mut self, i: usize, m: FlightMode) -> MavResult {
        let v = &mut self.vehicles[i];
        if v.exhausted && v.airborne() && m != FlightMode::Land {
            return MavResult::MAV_RESULT_DENIED;
        }
        if v.mode != m {
            v.mode = m;
            v.target = None;
            v.target_timed_out = false;
            if m != FlightMode::Guided {
                v.takeoff_to = None;
            }
            v.hold_alt = v.alt;
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn position_target(&mut self, i: usize, s: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let t = self.t;
        let v = &mut self.vehicles[i];
        // Every setpoint counts for PX4's offboard stream, in any mode.
        v.last_setpoint_t = t;
        if s.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED {
            v.text(
                MavSeverity::MAV_SEVERITY_WARNING,
                "setpoint ignored: only MAV_FRAME_LOCAL_NED",
            );
            return;
        }
        if v.mode != FlightMode::Guided || !v.airborne() || v.takeoff_to.is_some() {
            return; // as ArduPilot: targets count in guided flight only
        }
        let m = s.type_mask.bits();
        let ignore = |bit: u16| m & bit != 0;
        let target = if !ignore(1) && !ignore(2) && s.x.is_finite() && s.y.is_finite() {
            let alt = (!ignore(4) && s.z.is_finite()).then_some(-s.z - v.alt_bias);
            let p = [v.origin[0] + s.y, v.origin[1] + s.x];
            Some(Target::Position { p, alt })
        } else if !ignore(8) && !ignore(16) && s.vx.is_finite() && s.vy.is_finite() {
            let climb = (!ignore(32) && s.vz.is_finite()).then_some(-s.vz);
            Some(Target::Velocity {
                v: [s.vy, s.vx],
                climb,
            })
        } else {
            None
        };
        if let Some(tg) = target {
            v.target = Some(tg);
            v.last_target_t = t;
            v.target_timed_out = false;
            // Mission time 0: the vehicle time the commander stamped on its
            // first setpoint that moves a vehicle (the bridge stamps the
            // telemetry time it acted on), or the time it arrived if the
            // stamp is 0 or in the future. Zero-velocity setpoints, which a
            // companion streams to hold before its mission (PX4's OFFBOARD
            // needs them), do not start it.
            let moves = match tg {
                Target::Velocity { v, climb } => v != [0.0; 2] || climb.is_some_and(|c| c != 0.0),
                Target::Position { .. } => true,
            };
            let stamp = s.time_boot_ms as f32 / 1000.0;
            let start = if s.time_boot_ms > 0 && stamp <= t {
                stamp
            } else {
                t
            };
            if moves {
                self.mission_start_t.get_or_insert(start);
            }
        }
    }

    /// Advances the world by one tick of [`TICK_S`] and queues the telemetry
    /// that is due.
    pub fn step(&mut self) {
        let dt = TICK_S;
        let t0 = self.t;
        self.t = t0 + dt;
        let t = self.t;
        // Injections, on mission time.
        let mission = self.mission_time_s();
        for inj in &self.cfg.injections {
            if let Injection::Kill { sys, at_s } = *inj {
                if let Some(v) = self.vehicles.iter_mut().find(|v| v.sys == sys) {
                    if !v.killed && mission.is_some_and(|m| m >= at_s) {
                        v.killed = true;
                        v.armed = false;
                        v.alt = 0.0;
                        v.vel = [0.0; 2];
                        v.event(t, EventKind::Killed);
                    }
                }
            }
        }
        let vmax = self.sc.uav.v_max_mps;
        let emax = self.sc.uav.e_max_j;
        let size = self.sc.world.size_m;
        let strict = self.cfg.strict;
        let strict_px4 = strict && self.cfg.autopilot == Autopilot::Px4;
        for v in &mut self.vehicles {
            if v.killed {
                continue;
            }
            if !v.airborne() {
                v.vel = [0.0; 2];
                v.climb = 0.0;
                if v.armed && v.takeoff_to.is_none() && t - v.ground_since_t >= AUTO_DISARM_S {
                    v.armed = false;
                    v.event(t, EventKind::AutoDisarm);
                    v.text(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "auto-disarmed on the ground",
                    );
                }
                if v.takeoff_to.is_none() || !v.armed {
                    continue;
                }
            }
            // Failsafes.
            if let Some(heard) = v.gcs_heard_t {
                let flying_mode = !matches!(v.mode, FlightMode::ReturnToLaunch | FlightMode::Land);
                if v.airborne() && !v.gcs_lost && t - heard > v.gcs_timeout_s && flying_mode {
                    v.gcs_lost = true;
                    v.mode = FlightMode::ReturnToLaunch;
                    v.takeoff_to = None;
                    v.target = None;
                    v.hold_alt = v.alt;
                    v.event(t, EventKind::GcsLost);
                    v.text(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "failsafe: GCS heartbeat lost, returning to launch",
                    );
                }
            }
            let last_setpoint = v.last_setpoint_t;
            if strict_px4
                && v.mode == FlightMode::Guided
                && v.airborne()
                && t - last_setpoint > v.offboard_loss_s
            {
                v.mode = FlightMode::Hold;
                v.target = None;
                v.hold_alt = v.alt;
                v.event(t, EventKind::OffboardLost);
                v.text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Failsafe: offboard control lost, holding",
                );
            }
            if v.mode == FlightMode::Guided
                && v.target.is_some()
                && !v.target_timed_out
                && t - v.last_target_t > v.setpoint_timeout_s
            {
                v.target_timed_out = true;
                v.target = None;
                v.hold_alt = v.alt;
                v.event(t, EventKind::SetpointTimeout);
                v.text(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "failsafe: no setpoint, holding position",
                );
            }
            // What the mode asks for: horizontal velocity, vertical rate.
            let mut hv: Vec2 = [0.0; 2];
            let mut climb: f32;
            let toward_alt =
                |alt: f32, goal: f32| ((goal - alt) / dt).clamp(-DESCENT_MPS, CLIMB_MPS);
            match v.mode {
                FlightMode::Guided => {
                    if let Some(to) = v.takeoff_to {
                        climb = toward_alt(v.alt, to);
                    } else {
                        match v.target {
                            Some(Target::Velocity { v: vel, climb: c }) => {
                                hv = vel;
                                match c {
                                    Some(c) => {
                                        climb = c.clamp(-DESCENT_MPS, CLIMB_MPS);
                                        v.hold_alt = v.alt + climb * dt;
                                    }
                                    None => climb = toward_alt(v.alt, v.hold_alt),
                                }
                            }
                            Some(Target::Position { p, alt }) => {
                                let d = [p[0] - v.pos[0], p[1] - v.pos[1]];
                                let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
                                if dist > 1e-3 {
                                    let s = (dist / dt).min(vmax) / dist;
                                    hv = [d[0] * s, d[1] * s];
                                }
                                if let Some(a) = alt {
                                    v.hold_alt = a.max(0.5);
                                }
                                climb = toward_alt(v.alt, v.hold_alt);
                            }
                            None => climb = toward_alt(v.alt, v.hold_alt),
                        }
                    }
                }
                FlightMode::Manual | FlightMode::Hold => climb = toward_alt(v.alt, v.hold_alt),
                FlightMode::ReturnToLaunch => {
                    let d = [v.home[0] - v.pos[0], v.home[1] - v.pos[1]];
                    let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
                    if dist <= HOME_RADIUS_M {
                        v.mode = FlightMode::Land;
                        climb = -DESCENT_MPS;
                    } else {
                        // Strict: straight home, as both autopilots fly it
                        // (a zone in the way blocks it); lenient: on the
                        // shortest path around the zones.
                        let wp = if strict {
                            v.home
                        } else {
                            self.nav.route(v.pos, v.home).1
                        };
                        let d = [wp[0] - v.pos[0], wp[1] - v.pos[1]];
                        let dist = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-6);
                        let s = (dist / dt).min(vmax) / dist;
                        hv = [d[0] * s, d[1] * s];
                        climb = toward_alt(v.alt, v.hold_alt);
                    }
                }
                FlightMode::Land => climb = -DESCENT_MPS,
            }
            if v.exhausted {
                hv = [0.0; 2];
                climb = -DESCENT_MPS;
            }
            // Horizontal motion and energy: the simulator's flight step.
            let speed = (hv[0] * hv[0] + hv[1] * hv[1]).sqrt().min(vmax);
            let theta = libm::atan2f(hv[1], hv[0]);
            if !v.exhausted {
                let f = fly(
                    v.pos,
                    theta,
                    speed,
                    dt,
                    size,
                    &self.zones,
                    &self.power,
                    emax - v.energy_used_j,
                );
                if f.blocked {
                    v.zone_blocks += 1;
                    if t - v.last_zone_text_t >= ZONE_TEXT_PERIOD_S {
                        v.last_zone_text_t = t;
                        v.text(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "restricted zone ahead: entry blocked",
                        );
                    }
                }
                v.distance_m += f.speed * dt;
                v.pos = f.to;
                v.vel = f.vel;
                if f.exhausted {
                    v.energy_used_j = emax;
                    v.exhausted = true;
                    v.mode = FlightMode::Land;
                    v.takeoff_to = None;
                    v.target = None;
                    v.event(t, EventKind::BatteryExhausted);
                    v.text(
                        MavSeverity::MAV_SEVERITY_EMERGENCY,
                        "failsafe: battery exhausted, landing",
                    );
                } else {
                    v.energy_used_j += f.energy_j;
                }
            } else {
                v.vel = [0.0; 2];
            }
            // Vertical motion.
            v.alt = (v.alt + climb * dt).max(0.0);
            v.climb = climb;
            if let Some(to) = v.takeoff_to {
                if (to - v.alt).abs() < TAKEOFF_DONE_M {
                    v.takeoff_to = None; // guided setpoints count from now on
                    v.hold_alt = to;
                }
            }
            if v.alt > 0.0 {
                v.flew = true;
            } else if v.flew {
                // Touchdown: landing modes disarm, as autopilots do.
                v.alt = 0.0;
                v.climb = 0.0;
                v.vel = [0.0; 2];
                v.takeoff_to = None;
                if matches!(v.mode, FlightMode::Land | FlightMode::ReturnToLaunch) || v.exhausted {
                    v.armed = false;
                    v.text(MavSeverity::MAV_SEVERITY_INFO, "landed, disarmed");
                }
                v.ground_since_t = t;
            }
        }
        self.inspect();
        self.count_collision_events();
        self.queue_streams();
    }

    fn inspect(&mut self) {
        let h = self.sc.world.altitude_m;
        let (ux, uy, active, workload) = &mut self.scratch;
        for (j, v) in self.vehicles.iter().enumerate() {
            ux[j] = v.pos[0];
            uy[j] = v.pos[1];
            active[j] = v.airborne() && !v.exhausted && (v.alt - h).abs() <= ALTITUDE_TOLERANCE_M;
            workload[j] = v.workload_s;
        }
        let t_end = self.mission_start_t.map_or(0.0, |s| (self.t - s).max(0.0));
        let mut done = Vec::new();
        assign_inspections(
            &self.sc,
            ux,
            uy,
            active,
            workload,
            &self.fx,
            &self.fy,
            &mut self.done_t,
            t_end,
            |f, j| done.push((f, j)),
        );
        for (j, v) in self.vehicles.iter_mut().enumerate() {
            v.workload_s = workload[j];
        }
        for (f, j) in done {
            self.done_by[f] = Some(self.vehicles[j].sys);
            let text = format!("fault {f} inspected");
            self.vehicles[j].text(MavSeverity::MAV_SEVERITY_INFO, &text);
        }
    }

    fn count_collision_events(&mut self) {
        let n = self.vehicles.len();
        let d2 = self.sc.uav.collision_distance_m * self.sc.uav.collision_distance_m;
        for a in 0..n {
            for b in a + 1..n {
                let (va, vb) = (&self.vehicles[a], &self.vehicles[b]);
                let near = va.airborne() && vb.airborne() && {
                    let dx = va.pos[0] - vb.pos[0];
                    let dy = va.pos[1] - vb.pos[1];
                    let dz = va.alt - vb.alt;
                    dx * dx + dy * dy + dz * dz < d2
                };
                let k = a * n + b;
                if near && !self.contact[k] {
                    self.collisions += 1;
                }
                self.contact[k] = near;
            }
        }
    }

    fn queue_streams(&mut self) {
        let t = self.t;
        for i in 0..self.vehicles.len() {
            if self.vehicles[i].killed {
                continue;
            }
            for (k, &(id, _)) in STREAMS.iter().enumerate() {
                let iv = self.vehicles[i].intervals_us[k];
                if iv <= 0 || t + 1e-4 < self.vehicles[i].next_due_t[k] {
                    continue;
                }
                let period = iv as f32 * 1e-6;
                let next = self.vehicles[i].next_due_t[k] + period;
                self.vehicles[i].next_due_t[k] = if next < t { t + period } else { next };
                if let Some(m) = self.stream_message(i, id) {
                    self.vehicles[i].outbox.push(Out::Msg(m));
                }
            }
        }
    }

    fn energy_frac(&self, v: &Vehicle) -> f32 {
        (1.0 - v.energy_used_j / self.sc.uav.e_max_j).clamp(0.0, 1.0)
    }

    fn pack(&self, v: &Vehicle) -> (f32, f32) {
        let f = self.energy_frac(v);
        let volts = PACK_V.1 + (PACK_V.0 - PACK_V.1) * f;
        let power = if v.airborne() {
            self.power
                .power((v.vel[0] * v.vel[0] + v.vel[1] * v.vel[1]).sqrt())
        } else {
            0.0
        };
        (volts, power / volts)
    }

    /// The current value of stream message `id` for vehicle `i`.
    fn stream_message(&self, i: usize, id: u32) -> Option<MavMessage> {
        let v = &self.vehicles[i];
        let ms = self.time_boot_ms();
        let pct = (self.energy_frac(v) * 100.0).round() as i8;
        Some(match id {
            0 => self.heartbeat(v),
            1 => {
                let (volts, amps) = self.pack(v);
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
                    | MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
                let health = if self.booting() {
                    MavSysStatusSensor::empty()
                } else {
                    sensors
                };
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: health,
                    voltage_battery: (volts * 1000.0) as u16,
                    current_battery: (amps * 100.0) as i16,
                    battery_remaining: pct,
                    ..Default::default()
                })
            }
            147 => {
                let (volts, amps) = self.pack(v);
                let mut voltages = [u16::MAX; 10];
                voltages[0] = (volts * 1000.0) as u16;
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: (v.energy_used_j / PACK_V.0 / 3.6) as i32,
                    energy_consumed: (v.energy_used_j / 100.0).round() as i32,
                    temperature: i16::MAX,
                    voltages,
                    current_battery: (amps * 100.0) as i16,
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: pct,
                })
            }
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: ms,
                x: v.pos[1] - v.origin[1],
                y: v.pos[0] - v.origin[0],
                z: -v.alt_estimate(ms, self.cfg.alt_noise_m),
                vx: v.vel[1],
                vy: v.vel[0],
                vz: -v.climb,
            }),
            33 => {
                let a = &self.cfg.anchor;
                let (lat, lon) = a.geodetic_of_mission(v.pos);
                let alt = v.alt_estimate(ms, self.cfg.alt_noise_m);
                let hdg = if v.vel == [0.0; 2] {
                    u16::MAX
                } else {
                    let deg = libm::atan2f(v.vel[0], v.vel[1])
                        .to_degrees()
                        .rem_euclid(360.0);
                    ((deg * 100.0).round() as u16) % 36000
                };
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: ms,
                    lat: (lat * 1e7).round() as i32,
                    lon: (lon * 1e7).round() as i32,
                    alt: ((a.alt_m + f64::from(alt)) * 1000.0).round() as i32,
                    relative_alt: (alt * 1000.0).round() as i32,
                    vx: (v.vel[1] * 100.0) as i16,
                    vy: (v.vel[0] * 100.0) as i16,
                    vz: (-v.climb * 100.0) as i16,
                    hdg,
                })
            }
            49 => {
                let a = &self.cfg.anchor;
                let (lat, lon) = a.geodetic_of_mission(v.origin);
                MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
                    latitude: (lat * 1e7).round() as i32,
                    longitude: (lon * 1e7).round() as i32,
                    altitude: (a.alt_m * 1000.0).round() as i32,
                })
            }
            242 => {
                let a = &self.cfg.anchor;
                let (lat, lon) = a.geodetic_of_mission(v.home);
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: (lat * 1e7).round() as i32,
                    longitude: (lon * 1e7).round() as i32,
                    altitude: (a.alt_m * 1000.0).round() as i32,
                    x: v.home[1] - v.origin[1],
                    y: v.home[0] - v.origin[0],
                    z: 0.0,
                    q: [1.0, 0.0, 0.0, 0.0],
                    ..Default::default()
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state: if !v.airborne() {
                    MavLandedState::MAV_LANDED_STATE_ON_GROUND
                } else if v.takeoff_to.is_some() {
                    MavLandedState::MAV_LANDED_STATE_TAKEOFF
                } else if v.mode == FlightMode::Land || v.exhausted {
                    MavLandedState::MAV_LANDED_STATE_LANDING
                } else {
                    MavLandedState::MAV_LANDED_STATE_IN_AIR
                },
            }),
            30 => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: ms,
                yaw: if v.vel == [0.0; 2] {
                    0.0
                } else {
                    libm::atan2f(v.vel[0], v.vel[1])
                },
                ..Default::default()
            }),
            _ => return None,
        })
    }

    fn heartbeat(&self, v: &Vehicle) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if v.mode == FlightMode::Guided {
            base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        if v.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let system_status = if v.exhausted || v.gcs_lost {
            MavState::MAV_STATE_CRITICAL
        } else if v.armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self
                .cfg
                .autopilot
                .custom_mode(v.mode, v.takeoff_to.is_some()),
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: self.cfg.autopilot.mav_autopilot(),
            base_mode: base,
            system_status,
            mavlink_version: 3,
        })
    }

    fn autopilot_version(&self, i: usize) -> MavMessage {
        let version = |s: &str| s.parse::<u32>().unwrap_or(0);
        let (maj, min, pat) = (
            version(env!("CARGO_PKG_VERSION_MAJOR")),
            version(env!("CARGO_PKG_VERSION_MINOR")),
            version(env!("CARGO_PKG_VERSION_PATCH")),
        );
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
            uid: u64::from(self.vehicles[i].sys),
            // major.minor.patch, type 255 = official release.
            flight_sw_version: (maj << 24) | (min << 16) | (pat << 8) | 255,
            ..Default::default()
        })
    }

    /// Every vehicle that flew is back on the ground disarmed (or dead), and
    /// at least one flew.
    pub fn done(&self) -> bool {
        self.vehicles.iter().any(|v| v.flew) && self.vehicles.iter().all(|v| v.killed || !v.armed)
    }

    /// The ground truth so far.
    pub fn report(&self) -> SitlReport {
        let faults = self.faults();
        let o = fault_outcome(&faults, &self.done_t, &self.done_by, self.sc.episode_s());
        SitlReport {
            scenario: self.sc.name.clone(),
            seed: self.seed,
            sim_time_s: self.t,
            mission_start_s: self.mission_start_t,
            complete: self.done(),
            n_faults: faults.len(),
            inspected: o.inspected,
            coverage_rate: o.coverage_rate,
            mean_inspection_delay_s: o.mean_inspection_delay_s,
            horizon_s: o.horizon_s,
            energy_j: self.vehicles.iter().map(|v| v.energy_used_j).sum(),
            collisions: self.collisions,
            faults: o.faults,
            vehicles: self
                .vehicles
                .iter()
                .map(|v| VehicleReport {
                    system_id: v.sys,
                    state: if v.killed {
                        "killed"
                    } else if v.airborne() {
                        "flying"
                    } else if v.flew {
                        "landed"
                    } else {
                        "on_ground"
                    },
                    armed: v.armed,
                    mode: v.mode,
                    energy_j: v.energy_used_j,
                    energy_left_frac: self.energy_frac(v),
                    distance_m: v.distance_m,
                    workload_s: v.workload_s,
                    zone_blocks: v.zone_blocks,
                    home: v.home,
                    pos: v.pos,
                    events: v.events.clone(),
                    link: None,
                    gcs_link: None,
                })
                .collect(),
        }
    }
}

/// One vehicle in the SITL report.
#[derive(Clone, Debug, Serialize)]
pub struct VehicleReport {
    /// System id.
    pub system_id: u8,
    /// `on_ground` (never flew), `flying`, `landed` or `killed`.
    pub state: &'static str,
    /// Motors armed.
    pub armed: bool,
    /// Current mode.
    pub mode: FlightMode,
    /// Propulsion energy spent (J), eq. (4) plus hover during climbs and
    /// descents.
    pub energy_j: f32,
    /// Battery left, `[0, 1]`.
    pub energy_left_frac: f32,
    /// Horizontal distance flown (m).
    pub distance_m: f32,
    /// Upload time taken on, (9c) (s).
    pub workload_s: f32,
    /// Blocked zone entries.
    pub zone_blocks: u32,
    /// Launch point `[east, north]`.
    pub home: Vec2,
    /// Last position `[east, north]`.
    pub pos: Vec2,
    /// Failsafes and injections.
    pub events: Vec<Event>,
    /// What its offboard link (base port + i) saw.
    pub link: Option<crate::link::LinkStats>,
    /// What its ground-station link (`--gcs-port`) saw.
    pub gcs_link: Option<crate::link::LinkStats>,
}

/// The SITL's ground truth, written by `--report`.
#[derive(Clone, Debug, Serialize)]
pub struct SitlReport {
    /// Scenario name.
    pub scenario: String,
    /// Layout seed.
    pub seed: u64,
    /// Simulated time (s).
    pub sim_time_s: f32,
    /// Mission time 0 (simulated s): the `time_boot_ms` stamped on the first
    /// honoured setpoint that moves a vehicle, or its arrival time when
    /// unstamped.
    pub mission_start_s: Option<f32>,
    /// Every vehicle that flew has landed or disarmed.
    pub complete: bool,
    /// Faults.
    pub n_faults: usize,
    /// Faults inspected.
    pub inspected: usize,
    /// Inspected / faults, (9g).
    pub coverage_rate: f32,
    /// Mean over faults of the mission time its inspection completed; a
    /// fault never inspected counts as the horizon `T·Δt` (as in the sim).
    pub mean_inspection_delay_s: f32,
    /// `T·Δt` (s).
    pub horizon_s: f32,
    /// Energy of all vehicles (J).
    pub energy_j: f32,
    /// Collision events (pairs coming closer than the collision distance).
    pub collisions: u32,
    /// Per fault.
    pub faults: Vec<FaultReport>,
    /// Per vehicle.
    pub vehicles: Vec<VehicleReport>,
}

/// How [`run`] is driven.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Simulated seconds per wall second.
    pub speedup: f64,
    /// Vehicle `i` sends to `127.0.0.1:base_port + i`.
    pub base_port: u16,
    /// Every vehicle also talks to a ground station on `127.0.0.1:gcs_port`
    /// (QGroundControl and MAVProxy listen on 14550).
    pub gcs_port: Option<u16>,
    /// Ground truth written here when the mission is done and on exit.
    pub report: Option<PathBuf>,
    /// Return once the mission is done (after writing the report).
    pub exit_when_done: bool,
    /// MAVLink 2 signing key.
    pub signing_key: Option<[u8; 32]>,
    /// Stop after this much simulated time (s), `None`: run until stopped.
    pub max_sim_s: Option<f32>,
}

/// Runs the vehicles over UDP until `stop` is set, or the mission is done
/// with `exit_when_done`, or `max_sim_s` passes. Returns the final report.
pub fn run(mut sitl: Sitl, opts: &RunOptions, stop: &AtomicBool) -> std::io::Result<SitlReport> {
    // Per vehicle: the offboard link (base port + i) and, with a GCS port,
    // a second link there (all vehicles share it, as in PX4's SITL).
    let mut links: Vec<Vec<Link>> = Vec::with_capacity(sitl.vehicles.len());
    for (i, v) in sitl.vehicles.iter().enumerate() {
        let port = opts
            .base_port
            .checked_add(i as u16)
            .ok_or_else(|| std::io::Error::other("base port + vehicle index exceeds 65535"))?;
        let mut ports = vec![port];
        ports.extend(opts.gcs_port);
        let mut mine = Vec::new();
        for p in ports {
            let mut link = Link::udpout(([127, 0, 0, 1], p).into(), v.sys, COMPONENT_ID)?;
            if let Some(k) = opts.signing_key {
                link = link.with_signing(k, v.sys);
            }
            mine.push(link);
        }
        links.push(mine);
    }
    let tick_wall = Duration::from_secs_f64(f64::from(TICK_S) / opts.speedup.max(1e-3));
    let start = Instant::now();
    let mut ticks: u64 = 0;
    let mut was_done = false;
    let mut exit_at: Option<f32> = None;
    let mut rx = Vec::new();
    let finish = |sitl: &Sitl, links: &[Vec<Link>]| -> std::io::Result<SitlReport> {
        let mut r = sitl.report();
        for (vr, l) in r.vehicles.iter_mut().zip(links) {
            vr.link = l.first().map(Link::stats);
            vr.gcs_link = l.get(1).map(Link::stats);
        }
        if let Some(p) = &opts.report {
            write_json_atomic(p, &r)?;
        }
        Ok(r)
    };
    loop {
        for (i, mine) in links.iter_mut().enumerate() {
            for link in mine.iter_mut() {
                rx.clear();
                link.poll(&mut rx);
                let raw = link.take_undecodable();
                if !sitl.link_up(i) {
                    continue; // the radio is down: what arrived is lost
                }
                for m in &rx {
                    match sitl.handle(i, m) {
                        Handled::Acted => {}
                        Handled::Foreign => link.count_foreign(),
                        Handled::Unhandled => link.count_unhandled(),
                    }
                }
                for f in &raw {
                    if sitl.handle_raw(i, f) == Handled::Foreign {
                        link.count_foreign();
                    }
                }
                // Answer in the version the ground station speaks (MAVLink 1
                // stations cannot parse MAVLink 2 frames).
                if let Some(last) = rx.last() {
                    link.set_version(last.version);
                }
            }
        }
        sitl.step();
        for (i, mine) in links.iter_mut().enumerate() {
            let out = sitl.drain(i);
            if !sitl.link_up(i) {
                continue;
            }
            for link in mine.iter_mut() {
                for o in &out {
                    match o {
                        Out::Msg(m) => {
                            link.send(m);
                        }
                        Out::Raw(id, p) => {
                            link.send_payload(*id, p);
                        }
                    }
                }
            }
        }
        let done = sitl.done();
        if done && !was_done {
            finish(&sitl, &links)?;
            if opts.exit_when_done {
                exit_at.get_or_insert(sitl.time_s() + EXIT_GRACE_S);
            }
        }
        was_done = done;
        if exit_at.is_some_and(|t| sitl.time_s() >= t) {
            return finish(&sitl, &links);
        }
        if stop.load(Ordering::SeqCst) || opts.max_sim_s.is_some_and(|m| sitl.time_s() >= m) {
            return finish(&sitl, &links);
        }
        ticks += 1;
        let due = start + tick_wall.mul_f64(ticks as f64);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}

#[cfg(test)]
mod tests;
