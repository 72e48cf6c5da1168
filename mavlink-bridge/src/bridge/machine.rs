//! The bridge as an I/O-free state machine, in the style of
//! [`crate::sitl::Sitl`]: [`Bridge::handle`] takes each message a vehicle
//! sent, [`Bridge::tick`] advances every vehicle's phase and returns the
//! messages to send: commands, the setpoint stream, and at each control
//! tick the actor's decisions. Time is passed in (a [`Duration`] since the
//! bridge started), so tests drive it without sockets or clocks;
//! [`super::run`] is the thin UDP driver.
//!
//! Per vehicle, as the two autopilots need it:
//!
//! - **Preparing**: the streams it flies on are asked for
//!   (MAV_CMD_SET_MESSAGE_INTERVAL: LOCAL_POSITION_NED, BATTERY_STATUS,
//!   EXTENDED_SYS_STATE) and its EKF origin (MAV_CMD_REQUEST_MESSAGE
//!   GPS_GLOBAL_ORIGIN), each retried until it arrives; it may arm once
//!   the origin and a position are known and SYS_STATUS (where it reports
//!   the bit) says the pre-arm checks pass.
//! - **ArduCopter**: GUIDED → arm → NAV_TAKEOFF (param7 above home) →
//!   ready. **PX4**: arm → NAV_TAKEOFF (param7 AMSL: its origin's altitude
//!   plus the mission's; param5/6 NaN, its own position) → OFFBOARD → ready.
//! - When every vehicle still heard is ready, the swarm is grouped once and
//!   flown by the actor; each vehicle is sent home when the faults are all
//!   inspected, the horizon passes, or its energy nears what it needs to
//!   get home. It flies home on the zone-avoiding route itself (not the
//!   autopilot's straight-line RTL), then LANDs; it has landed when it
//!   disarms.
//!
//! **Setpoints** stream at `stream_hz` from the start (PX4: OFFBOARD needs
//! them before the switch; ArduCopter: paused during its guided takeoff,
//! which a velocity target would end) until landing: zero velocity before
//! the mission, the last decision between two control ticks, the route
//! home when returning.
//!
//! **Commands** are retried until answered: with MAVLink's `confirmation`
//! counting retransmissions when no COMMAND_ACK came, with doubling
//! back-off after TEMPORARILY_REJECTED, DENIED or FAILED, and a longer
//! wait after IN_PROGRESS or ACCEPTED (the phase advances on telemetry).
//!
//! **Frames.** Each vehicle reports LOCAL_POSITION_NED from its own EKF
//! origin; GPS_GLOBAL_ORIGIN places that origin in the mission frame
//! through the mission's [`Anchor`]. Velocity setpoints are rotated back
//! into each vehicle's NED frame.

mod journal;
mod vehicle;
pub use journal::{JournalError, JOURNAL_VERSION};
use vehicle::{Pending, Want};
pub use vehicle::{Report, Vehicle};

use super::fence_link as fence;
use super::types::{
    mission_grouping, BridgeConfig, BridgeReport, BridgeVehicle, Outcome, Phase, SafetyReport,
};
use crate::link::LinkStats;
use crate::mission::{Mission, VehicleState};
use crate::modes::{Autopilot, FlightMode};
use crate::report::{fault_outcome, ALTITUDE_TOLERANCE_M};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use std::time::{Duration, Instant};
use swarmpilot_runtime::policy::{Policy, Scratch};
use swarmpilot_runtime::{Rect, Vec2, OBS_DIM};
use swarmpilot_sim::grouping::{Grouper, Grouping};
use swarmpilot_sim::navigation::Navigator;
use swarmpilot_sim::physics::{assign_inspections, heading_and_speed, PowerModel};
use swarmpilot_sim::{Layout, Scenario, UavSnapshot};

/// Velocity-only SET_POSITION_TARGET_LOCAL_NED (position, acceleration and
/// yaw ignored).
pub const VELOCITY_TYPE_MASK: u16 = 0x0DC7;
/// Descent rate the landing reserve assumes (m/s; slower than the SITL's,
/// so the reserve errs on the safe side).
pub const RESERVE_DESCENT_MPS: f32 = 1.0;
/// Position stream the bridge asks each vehicle for (µs of vehicle time).
pub const POSITION_INTERVAL_US: f32 = 100_000.0;
/// Battery and landed-state streams it asks for (µs).
pub const STATUS_INTERVAL_US: f32 = 1_000_000.0;
/// A vehicle counts as airborne above this altitude (m) after a takeoff.
pub const AIRBORNE_M: f32 = 0.3;
/// A vehicle whose reported altitude is this close to the mission's has
/// finished its takeoff (m): wider than a real EKF's altitude noise.
pub const AT_ALTITUDE_M: f32 = 0.3;
/// A takeoff that has climbed this long (s of the vehicle's clock) ends
/// within [`CLIMB_TIMEOUT_TOLERANCE`] of the mission altitude too: an
/// estimate that settles a little off the target does not hold the swarm.
pub const CLIMB_TIMEOUT_S: f32 = 20.0;
/// The fraction of the mission altitude a timed-out climb may be off.
pub const CLIMB_TIMEOUT_TOLERANCE: f32 = 0.1;
/// A returning vehicle this close to home lands (m).
pub const HOME_RADIUS_M: f32 = 1.0;
/// The component whose heartbeat states a vehicle's mode and arming
/// (MAV_COMP_ID_AUTOPILOT1); other components (cameras, gimbals) of the
/// same system do not.
pub const AUTOPILOT_COMPONENT: u8 = 1;
/// Longest back-off after a refusal, in multiples of the retry interval.
pub const MAX_BACKOFF_RETRIES: u32 = 16;
/// A vehicle whose clock (`time_boot_ms`) runs back by more than this has
/// rebooted (ms of its clock); smaller steps back are reordered packets,
/// which are dropped.
pub const REBOOT_CLOCK_JUMP_MS: u32 = 2_000;
/// The bridge applies the inspection rule at each report time once every
/// vehicle has reported past it, at most this long behind the newest
/// report (ms of vehicle time): a lost or late datagram then leaves no
/// vehicle behind the others. Between two of its reports a vehicle is
/// placed by linear interpolation; past its last one by its velocity, for
/// at most [`REPORT_HOLD_MS`].
pub const INSPECTION_LAG_MS: i64 = 500;
/// See [`INSPECTION_LAG_MS`]: how far past its last report a vehicle is
/// still placed (ms).
pub const REPORT_HOLD_MS: i64 = 500;
/// Reports kept per vehicle for [`INSPECTION_LAG_MS`].
pub const REPORT_HISTORY: usize = 32;
/// A vehicle on the ground (rebooted, or landed by its own failsafe while
/// the mission runs) is launched again only with at least this fraction
/// of its energy left.
pub const RELAUNCH_MIN_ENERGY: f32 = 0.25;
/// Climb rate the bridge asks of a vehicle it takes over below the
/// mission altitude, per metre of altitude error (1/s), and its bound
/// (m/s).
pub const TAKEOVER_CLIMB_GAIN: f32 = 1.0;
/// See [`TAKEOVER_CLIMB_GAIN`].
pub const TAKEOVER_CLIMB_MAX_MPS: f32 = 1.5;

/// The bridge's safety filter checks a setpoint over this many control
/// intervals (the simulator's `eval --safety` over one): a decision flies
/// until the next one arrives, which a lossy link delays.
pub const SAFETY_HORIZON_INTERVALS: f32 = 2.0;

/// What [`Bridge::handle`] made of a message (for the link's counters).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Handled {
    /// From the vehicle, and read.
    Used,
    /// From the vehicle, and not something the bridge acts on.
    Unhandled,
    /// From another system id.
    Foreign,
}

/// Where the mission stands, for the driver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// Still flying (or waiting for vehicles).
    Running,
    /// Every vehicle has landed or is lost.
    Complete,
    /// No vehicle was heard within the connect timeout.
    NoVehicles,
    /// Before the mission, every vehicle heard fell silent for the connect
    /// timeout, none having taken off.
    NothingFlew,
    /// `max_wall` has passed.
    TimedOut,
}

/// The bridge's whole state. See the module documentation.
pub struct Bridge<'p> {
    policy: &'p Policy<'p>,
    sc: Scenario,
    seed: u64,
    cfg: BridgeConfig,
    mission: Mission,
    faults: Vec<Vec2>,
    fx: Vec<f32>,
    fy: Vec<f32>,
    done_t: Vec<f32>,
    done_by: Vec<Option<u8>>,
    power: PowerModel,
    nav: Navigator,
    vehicles: Vec<Vehicle>,
    groups: Option<Grouping>,
    grouping_source: Option<&'static str>,
    grouping_error: Option<String>,
    mission_started: bool,
    mission_time_s: f32,
    /// The last mission time the inspection rule was applied at (ms).
    eval_ms: i64,
    journal_due: bool,
    next_journal: Duration,
    journal_mission_s: f32,
    send_home: Option<&'static str>,
    new_pos: bool,
    next_tick: Duration,
    next_stream: Duration,
    control_ticks: u64,
    safety: SafetyReport,
    setpoints: u64,
    actor_steps: u64,
    actor_ns: u128,
    scratch: Scratch,
    obs: [f32; OBS_DIM],
    log: Vec<String>,
}

impl<'p> Bridge<'p> {
    /// A bridge for the vehicles of `sc` flying the mission of layout
    /// `seed` (its fault map) with `policy`. Vehicle `i` has system id
    /// `i + 1`.
    pub fn new(policy: &'p Policy<'p>, sc: &Scenario, seed: u64, cfg: &BridgeConfig) -> Self {
        let faults = Layout::of_seed(sc, seed).faults;
        let fence_items = cfg.fence.map_or_else(Vec::new, |f| {
            crate::fence::to_items(&crate::fence::of_scenario(sc, f.margin_m), &cfg.anchor)
        });
        Bridge {
            policy,
            mission: Mission::new(sc.obs_scale(), faults.clone(), sc.zone_rects())
                .for_flags(policy.info().flags),
            fx: faults.iter().map(|f| f[0]).collect(),
            fy: faults.iter().map(|f| f[1]).collect(),
            done_t: vec![f32::INFINITY; faults.len()],
            done_by: vec![None; faults.len()],
            faults,
            power: PowerModel::new(&sc.energy),
            nav: Navigator::new(&sc.zone_rects(), sc.world.size_m),
            vehicles: (0..sc.n_uavs)
                .map(|i| {
                    Vehicle::new(
                        (i + 1) as u8,
                        fence::FenceLink::new(fence_items.clone(), cfg.fence, cfg.retry),
                    )
                })
                .collect(),
            sc: sc.clone(),
            seed,
            cfg: cfg.clone(),
            groups: None,
            grouping_source: None,
            grouping_error: None,
            mission_started: false,
            mission_time_s: 0.0,
            eval_ms: i64::MIN,
            journal_due: false,
            next_journal: Duration::ZERO,
            journal_mission_s: 0.0,
            send_home: None,
            new_pos: false,
            next_tick: Duration::ZERO,
            next_stream: Duration::ZERO,
            control_ticks: 0,
            safety: SafetyReport {
                enabled: cfg.safety,
                ..Default::default()
            },
            setpoints: 0,
            actor_steps: 0,
            actor_ns: 0,
            scratch: Scratch::new(),
            obs: [0.0; OBS_DIM],
            log: Vec::new(),
        }
    }

    /// The vehicles, by index (system id − 1).
    pub fn vehicles(&self) -> &[Vehicle] {
        &self.vehicles
    }

    /// The mission's fault positions.
    pub fn faults(&self) -> &[Vec2] {
        &self.faults
    }

    /// The groups the swarm flies with, once the mission has started.
    pub fn groups(&self) -> Option<&Grouping> {
        self.groups.as_ref()
    }

    /// Mission time flown (s, vehicle clock).
    pub fn mission_time_s(&self) -> f32 {
        self.mission_time_s
    }

    /// When the bridge next has something to send (bridge time): the
    /// driver may sleep until then.
    pub fn next_wake(&self) -> Duration {
        self.next_tick.min(self.next_stream)
    }

    /// Takes the log lines written since the last call (phase changes,
    /// refused commands, inspections, vehicles' STATUSTEXTs, lost and
    /// found).
    pub fn take_log(&mut self) -> Vec<String> {
        std::mem::take(&mut self.log)
    }

    /// Reads one message that arrived on vehicle `i`'s link from
    /// `header`'s system and component, at bridge time `now`.
    pub fn handle(
        &mut self,
        i: usize,
        header: &MavHeader,
        msg: &MavMessage,
        now: Duration,
    ) -> Handled {
        let anchor = self.cfg.anchor;
        let retry = self.cfg.retry;
        let Some(tr) = self.vehicles.get_mut(i) else {
            return Handled::Foreign;
        };
        if header.system_id != u32::from(tr.sys) {
            return Handled::Foreign;
        }
        tr.heard = Some(now);
        if tr
            .fence
            .handle(msg, now, tr.sys, tr.autopilot, &mut tr.fence_out)
        {
            return Handled::Used;
        }
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                // Only the autopilot's own heartbeat states the vehicle's
                // mode and arming; a camera or gimbal of the same system
                // (or a GCS relayed on its link) does not.
                let autopilot = header.component_id == AUTOPILOT_COMPONENT
                    && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
                    && hb.mavtype != MavType::MAV_TYPE_GCS;
                if autopilot {
                    tr.armed = hb
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    tr.custom_mode = hb.custom_mode;
                    tr.autopilot = Some(match hb.autopilot {
                        MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
                        _ => Autopilot::Ardupilot,
                    });
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                let last = tr.time_ms;
                if p.time_boot_ms.saturating_add(REBOOT_CLOCK_JUMP_MS) < last {
                    tr.rebooted(now);
                    self.journal_due = true;
                    let (sys, ms) = (tr.sys, p.time_boot_ms);
                    self.log.push(format!(
                        "vehicle {sys} rebooted: clock {last} ms -> {ms} ms"
                    ));
                } else if p.time_boot_ms < last {
                    return Handled::Used; // reordered: older than what we have
                }
                tr.time_ms = p.time_boot_ms;
                tr.local = Some(p.clone());
                tr.wants[0] = true;
                tr.locate(&anchor);
                self.new_pos = true;
            }
            MavMessage::HOME_POSITION(h) => {
                if !tr.home_fixed {
                    let lat = f64::from(h.latitude) * 1e-7;
                    let lon = f64::from(h.longitude) * 1e-7;
                    tr.home = Some(anchor.mission_of_geodetic(lat, lon));
                    tr.home_fixed = true;
                }
                tr.wants[Want::Home as usize] = true;
            }
            MavMessage::GPS_GLOBAL_ORIGIN(o) => {
                let lat = f64::from(o.latitude) * 1e-7;
                let lon = f64::from(o.longitude) * 1e-7;
                tr.origin = Some(anchor.mission_of_geodetic(lat, lon));
                tr.origin_amsl_m = Some(o.altitude as f32 / 1000.0);
                tr.wants[1] = true;
                tr.locate(&anchor);
            }
            MavMessage::BATTERY_STATUS(b) => {
                if b.energy_consumed >= 0 {
                    tr.energy_used_j = Some(b.energy_consumed as f32 * 100.0);
                }
                tr.battery_pct = (b.battery_remaining >= 0).then_some(b.battery_remaining);
                tr.wants[2] = true;
            }
            MavMessage::EXTENDED_SYS_STATE(x) => {
                tr.landed_state = Some(x.landed_state);
                tr.wants[3] = true;
            }
            MavMessage::SYS_STATUS(s) => {
                if s.battery_remaining >= 0 && tr.energy_used_j.is_none() {
                    tr.battery_pct = Some(s.battery_remaining);
                }
                let bit = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
                if s.onboard_control_sensors_present.contains(bit) {
                    tr.prearm_ok = Some(s.onboard_control_sensors_health.contains(bit));
                }
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t.text.to_str().unwrap_or("?").trim_end_matches('\0');
                let line = format!("vehicle {}: {text}", tr.sys);
                tr.last_statustext = Some(text.to_string());
                self.log.push(line);
            }
            MavMessage::COMMAND_ACK(a) => {
                let Some(p) = tr.pending.as_mut().filter(|p| p.cmd == a.command) else {
                    return Handled::Used; // an answer to an older command
                };
                p.awaiting = false;
                p.result = Some(a.result);
                use MavResult::*;
                match a.result {
                    MAV_RESULT_ACCEPTED => {
                        tr.backoff_retries = 0;
                        tr.next_send = now + retry * 4;
                    }
                    MAV_RESULT_IN_PROGRESS => tr.next_send = now + retry * 10,
                    r => {
                        tr.refusals += 1;
                        tr.backoff_retries = (tr.backoff_retries * 2).clamp(1, MAX_BACKOFF_RETRIES);
                        tr.next_send = now + retry * tr.backoff_retries;
                        let what = format!("{:?} answered {r:?}", a.command);
                        let line = format!("vehicle {}: {what}", tr.sys);
                        tr.last_refusal = Some(what);
                        // An optional stream the vehicle does not give is
                        // not asked for again.
                        if matches!(r, MAV_RESULT_UNSUPPORTED | MAV_RESULT_DENIED) {
                            for (k, w) in Want::ALL.iter().enumerate() {
                                if !w.required() && w.request() == (p.cmd, p.params) {
                                    tr.wants[k] = true;
                                }
                            }
                        }
                        self.log.push(line);
                    }
                }
            }
            MavMessage::GLOBAL_POSITION_INT(_) | MavMessage::ATTITUDE(_) => {}
            _ => return Handled::Unhandled,
        }
        Handled::Used
    }

    /// Advances the bridge to bridge time `now`: lost and found, the
    /// inspections telemetry shows, every vehicle's phase and the command
    /// it needs, the mission start (grouping the swarm with `grouper`), at
    /// a control tick the bridge's heartbeat and one actor step per flying
    /// vehicle, and the setpoint stream. Messages to send are appended to
    /// `out` as `(vehicle index, message)`.
    pub fn tick(
        &mut self,
        now: Duration,
        grouper: &mut dyn Grouper,
        out: &mut Vec<(usize, MavMessage)>,
    ) {
        self.lost_and_found(now);
        if std::mem::take(&mut self.new_pos) {
            self.count_inspections();
        }
        for i in 0..self.vehicles.len() {
            self.advance(i, now, out);
        }
        self.start_mission(grouper, now);
        if self.groups.is_some() && self.send_home.is_none() {
            if self.done_t.iter().all(|t| t.is_finite()) {
                self.send_home = Some("mission_done");
            } else if self.mission_time_s >= self.sc.episode_s() {
                self.send_home = Some("horizon");
            }
            self.journal_due |= self.send_home.is_some();
        }
        if now >= self.next_tick {
            let tick = Duration::from_secs_f64(1.0 / self.cfg.rate_hz.max(1e-3));
            self.next_tick += tick;
            if self.next_tick < now {
                self.next_tick = now + tick;
            }
            self.control(out);
        }
        if now >= self.next_stream {
            let period = Duration::from_secs_f64(1.0 / self.cfg.stream_hz.max(1e-3));
            self.next_stream += period;
            if self.next_stream < now {
                self.next_stream = now + period;
            }
            self.stream(out);
        }
    }

    /// Where the mission stands at bridge time `now`.
    pub fn status(&self, now: Duration) -> Status {
        let heard_any = self.vehicles.iter().any(|t| t.heard.is_some());
        if !heard_any && now > self.cfg.connect_timeout {
            return Status::NoVehicles;
        }
        // Before the mission, every vehicle heard fell silent and stayed so
        // for the connect timeout: nothing will fly.
        let gone = |t: &Vehicle| {
            t.heard
                .is_none_or(|h| t.lost && now.saturating_sub(h) > self.cfg.connect_timeout)
        };
        if heard_any
            && self.groups.is_none()
            && !self.vehicles.iter().any(|t| t.took_off)
            && self.vehicles.iter().all(gone)
        {
            return Status::NothingFlew;
        }
        let settled = self
            .vehicles
            .iter()
            .all(|t| t.phase == Phase::Landed || t.lost || t.heard.is_none());
        if heard_any && self.groups.is_some() && settled {
            Status::Complete
        } else if now > self.cfg.max_wall {
            Status::TimedOut
        } else {
            Status::Running
        }
    }

    /// How the run ended, from its last `status` (`stopped`: by a signal
    /// while running): a run in which no vehicle took off is
    /// [`Outcome::NothingFlew`] however it ended, unless no vehicle was
    /// heard at all.
    pub fn outcome(&self, status: Status, stopped: bool) -> Outcome {
        let flew = self.vehicles.iter().any(|t| t.took_off);
        match status {
            Status::NoVehicles => Outcome::NoVehicles,
            _ if !flew && !stopped => Outcome::NothingFlew,
            Status::Complete => Outcome::Completed,
            Status::NothingFlew => Outcome::NothingFlew,
            Status::Running => Outcome::Stopped,
            Status::TimedOut => Outcome::TimedOut,
        }
    }

    /// Why vehicle `i` did not end the mission landed, in one line (`None`
    /// when it did).
    fn reason(&self, i: usize) -> Option<String> {
        let t = &self.vehicles[i];
        let tail = || {
            let mut s = String::new();
            if let Some(r) = &t.last_refusal {
                s += &format!("; last refusal: {r}");
            }
            if let Some(x) = &t.last_statustext {
                s += &format!("; last STATUSTEXT: {x:?}");
            }
            s
        };
        if t.heard.is_none() {
            let port = u32::from(self.cfg.base_port) + i as u32;
            return Some(format!("never heard on 127.0.0.1:{port}"));
        }
        if t.autopilot.is_none() {
            return Some(format!(
                "no heartbeat from its autopilot (component {AUTOPILOT_COMPONENT}): its kind, and so its modes, unknown{}",
                tail()
            ));
        }
        if t.lost {
            return Some(format!("lost in phase {:?}{}", t.phase, tail()));
        }
        if !t.took_off {
            let mut waiting: Vec<&str> = Want::ALL
                .iter()
                .zip(&t.wants)
                .filter(|(w, &got)| w.required() && !got)
                .map(|(w, _)| w.name())
                .collect();
            if t.prearm_ok == Some(false) {
                waiting.push("its pre-arm checks (SYS_STATUS)");
            }
            let fence_why;
            if !t.fence.ready() {
                fence_why = match &t.fence.report().error {
                    Some(e) if t.fence.failed() => format!("its geofence, which failed: {e}"),
                    Some(e) => format!("its geofence (last: {e})"),
                    None => "its geofence (upload, read-back, parameters)".to_string(),
                };
                waiting.push(&fence_why);
            }
            let waiting = if t.phase == Phase::Preparing && !waiting.is_empty() {
                format!(", waiting for {}", waiting.join(" and "))
            } else {
                String::new()
            };
            return Some(format!(
                "never took off (phase {:?}{waiting}){}",
                t.phase,
                tail()
            ));
        }
        if t.phase != Phase::Landed {
            return Some(format!("still {:?} when the run ended{}", t.phase, tail()));
        }
        None
    }

    /// The bridge's report of a run that ended as `outcome`; `links[i]` is
    /// what vehicle `i`'s link saw.
    pub fn report(&self, outcome: Outcome, links: &[LinkStats]) -> BridgeReport {
        let complete = outcome == Outcome::Completed;
        let o = fault_outcome(
            &self.faults,
            &self.done_t,
            &self.done_by,
            self.sc.episode_s(),
        );
        BridgeReport {
            scenario: self.sc.name.clone(),
            seed: self.seed,
            blob_crc32: self.policy.info().crc32,
            outcome,
            exit_code: outcome.exit_code(),
            complete,
            mission_time_s: self.mission_time_s,
            n_faults: self.faults.len(),
            inspected: o.inspected,
            coverage_rate: o.coverage_rate,
            mean_inspection_delay_s: o.mean_inspection_delay_s,
            horizon_s: o.horizon_s,
            energy_j: self
                .vehicles
                .iter()
                .filter_map(Vehicle::energy_spent_j)
                .sum(),
            grouping_source: self.grouping_source,
            grouping_error: self.grouping_error.clone(),
            control_ticks: self.control_ticks,
            safety: self.safety,
            fence: self.cfg.fence,
            fence_breaches: self
                .vehicles
                .iter()
                .map(|t| t.fence.report().breaches)
                .sum(),
            setpoints: self.setpoints,
            actor_us: if self.actor_steps > 0 {
                self.actor_ns as f64 / self.actor_steps as f64 / 1000.0
            } else {
                0.0
            },
            faults: o.faults,
            vehicles: self
                .vehicles
                .iter()
                .enumerate()
                .map(|(i, t)| BridgeVehicle {
                    system_id: t.sys,
                    phase: t.phase,
                    lost: t.lost || t.heard.is_none(),
                    lost_events: t.lost_events,
                    rejoins: t.rejoins,
                    reboots: t.reboots,
                    takeovers: t.takeovers,
                    took_off: t.took_off,
                    reason: self.reason(i),
                    last_refusal: t.last_refusal.clone(),
                    last_statustext: t.last_statustext.clone(),
                    energy_j: t.energy_spent_j(),
                    battery_pct: t.battery_pct,
                    return_reason: t.return_reason,
                    group: self.groups.as_ref().map_or(0, |g| g.label(i)),
                    autopilot: t.autopilot,
                    origin: t.origin,
                    retransmissions: t.retransmissions,
                    refusals: t.refusals,
                    link: links.get(i).copied().unwrap_or_default(),
                    fence: t.fence.report().clone(),
                    track: t.track.points.clone(),
                })
                .collect(),
        }
    }

    fn lost_and_found(&mut self, now: Duration) {
        for tr in &mut self.vehicles {
            let silent = tr
                .heard
                .is_none_or(|t| now.saturating_sub(t) > self.cfg.lost_after);
            if tr.heard.is_some() && silent && !tr.lost && tr.phase != Phase::Landed {
                tr.lost = true;
                tr.lost_events += 1;
                self.log.push(format!("vehicle {} lost", tr.sys));
            } else if tr.lost && !silent {
                tr.lost = false;
                tr.rejoins += 1;
                tr.next_send = now;
                self.log.push(format!("vehicle {} rejoined", tr.sys));
            }
        }
    }

    /// The bridge's view of the inspections, from the reported positions
    /// by the simulator's rule (9b)–(9c); mission time from the vehicles'
    /// clocks.
    fn count_inspections(&mut self) {
        self.advance_clock();
        if !self.mission_started {
            // Before the mission: where they are, at mission time 0.
            let now: Vec<Option<Report>> = self
                .vehicles
                .iter()
                .map(|t| t.hist.back().copied())
                .collect();
            self.inspect_at(&now, 0.0);
            return;
        }
        // The times every vehicle has reported past (or fallen silent at):
        // each report time once, in order, up to the lag behind the
        // newest.
        let horizon = (f64::from(self.mission_time_s) * 1000.0).round() as i64 - INSPECTION_LAG_MS;
        let mut times: Vec<i64> = self
            .vehicles
            .iter()
            .filter_map(|t| t.clock_offset_ms.map(|off| (t, off)))
            .flat_map(|(t, off)| t.hist.iter().map(move |r| i64::from(r.ms) + off))
            .filter(|&m| m > self.eval_ms && m <= horizon)
            .collect();
        times.sort_unstable();
        times.dedup();
        for m in times {
            let at: Vec<Option<Report>> = self.vehicles.iter().map(|t| t.report_at(m)).collect();
            self.inspect_at(&at, m as f32 / 1000.0);
            self.eval_ms = m;
        }
    }

    /// The inspection rule (9b)–(9c) at mission time `t_s`, with vehicle
    /// `j` at `at[j]` (`None`: not placed then).
    fn inspect_at(&mut self, at: &[Option<Report>], t_s: f32) {
        let h = self.sc.world.altitude_m;
        let emax = self.sc.uav.e_max_j;
        let ux: Vec<f32> = at.iter().map(|r| r.map_or(0.0, |r| r.pos[0])).collect();
        let uy: Vec<f32> = at.iter().map(|r| r.map_or(0.0, |r| r.pos[1])).collect();
        let active: Vec<bool> = self
            .vehicles
            .iter()
            .zip(at)
            .map(|(t, r)| {
                r.is_some_and(|r| (r.alt - h).abs() <= ALTITUDE_TOLERANCE_M)
                    && !t.lost
                    && t.energy_frac(emax) > 0.0
            })
            .collect();
        let mut workload: Vec<f32> = self.vehicles.iter().map(|t| t.workload).collect();
        let mut newly = Vec::new();
        assign_inspections(
            &self.sc,
            &ux,
            &uy,
            &active,
            &mut workload,
            &self.fx,
            &self.fy,
            &mut self.done_t,
            t_s,
            |f, j| newly.push((f, j)),
        );
        for (tr, w) in self.vehicles.iter_mut().zip(workload) {
            tr.workload = w;
        }
        for (f, j) in newly {
            let sys = self.vehicles[j].sys;
            self.done_by[f] = Some(sys);
            self.log
                .push(format!("fault {f} inspected by vehicle {sys}"));
            self.journal_due = true;
        }
    }

    /// Mission time from the vehicles' clocks: each vehicle's clock plus its
    /// offset, the newest of the vehicles heard, never running back. A
    /// vehicle without an offset once the mission runs (joined late,
    /// rebooted) is aligned to the mission time it joins at. Each vehicle
    /// has its own clock (a real fleet boots at different times): no clock
    /// is compared with another's.
    fn advance_clock(&mut self) {
        if !self.mission_started {
            return;
        }
        let now_ms = (f64::from(self.mission_time_s) * 1000.0).round() as i64;
        let mut newest = now_ms;
        for tr in &mut self.vehicles {
            if !tr.have_pos || tr.lost {
                continue;
            }
            let off = *tr
                .clock_offset_ms
                .get_or_insert(now_ms - i64::from(tr.time_ms));
            newest = newest.max(i64::from(tr.time_ms) + off);
        }
        self.mission_time_s = newest as f32 / 1000.0;
    }

    /// Sends `cmd` to vehicle `i` (a retransmission, with `confirmation`
    /// counting up, if it is the command still awaiting its ACK).
    fn command(
        &mut self,
        i: usize,
        now: Duration,
        cmd: MavCmd,
        p: [f32; 7],
        out: &mut Vec<(usize, MavMessage)>,
    ) {
        let retry = self.cfg.retry;
        let tr = &mut self.vehicles[i];
        let confirmation = match tr.pending {
            Some(q) if q.cmd == cmd && q.params == p && q.awaiting => {
                tr.retransmissions += 1;
                q.confirmation.saturating_add(1)
            }
            _ => 0,
        };
        tr.pending = Some(Pending {
            cmd,
            params: p,
            confirmation,
            awaiting: true,
            result: None,
        });
        tr.next_send = now + retry;
        out.push((
            i,
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command: cmd,
                target_system: tr.sys,
                target_component: AUTOPILOT_COMPONENT,
                confirmation,
            }),
        ));
    }

    fn set_mode(
        &mut self,
        i: usize,
        now: Duration,
        m: FlightMode,
        out: &mut Vec<(usize, MavMessage)>,
    ) {
        // `advance` moves a vehicle past Waiting only once its autopilot is
        // known.
        let Some(ap) = self.vehicles[i].autopilot else {
            return;
        };
        let [p1, p2, p3] = ap.set_mode_params(m);
        self.command(
            i,
            now,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [p1, p2, p3, 0.0, 0.0, 0.0, 0.0],
            out,
        );
    }

    /// One vehicle's phase transition, and the command it needs.
    fn advance(&mut self, i: usize, now: Duration, out: &mut Vec<(usize, MavMessage)>) {
        let tr = &mut self.vehicles[i];
        if tr.lost || tr.heard.is_none() {
            return;
        }
        if tr.in_air() && !matches!(tr.phase, Phase::Waiting | Phase::Preparing) {
            tr.took_off = true;
        }
        if let Some(ap) = tr.autopilot {
            if !matches!(tr.phase, Phase::Waiting | Phase::Landed) {
                tr.fence.poll(now, tr.sys, ap, &mut tr.fence_out);
            }
        }
        out.extend(tr.fence_out.drain(..).map(|m| (i, m)));
        self.handle_breaches(i, now);
        let tr = &self.vehicles[i];
        let before = tr.phase;
        let due = tr.due(now);
        let px4 = tr.px4();
        let h = self.sc.world.altitude_m;
        match before {
            // No command before its autopilot's heartbeat says which
            // autopilot it is (and so its mode numbering).
            Phase::Waiting if tr.autopilot.is_some() => {
                self.vehicles[i].enter(Phase::Preparing, now)
            }
            Phase::Waiting => {}
            Phase::Preparing => self.advance_preparing(i, now, out),
            Phase::SetGuided => {
                // PX4 accepts OFFBOARD only once setpoints stream: give the
                // stream a second of the vehicle's time first.
                let streamed = tr
                    .streaming_since_ms
                    .is_some_and(|t| tr.time_ms.saturating_sub(t) >= 1000);
                if tr.mode() == Some(FlightMode::Guided) {
                    // ArduCopter arms next; PX4 has taken off already.
                    let next = if px4 { Phase::Ready } else { Phase::Arm };
                    self.vehicles[i].enter(next, now);
                } else if due && (streamed || !px4) {
                    self.set_mode(i, now, FlightMode::Guided, out);
                }
            }
            // Landing or returning by its own failsafe, or found in the air
            // while the bridge meant to launch it: not the bridge's climb.
            Phase::Arm | Phase::Takeoff | Phase::Climbing
                if tr.in_air()
                    && (before == Phase::Arm
                        || matches!(
                            tr.mode(),
                            Some(FlightMode::Land | FlightMode::ReturnToLaunch)
                        )) =>
            {
                let tr = &mut self.vehicles[i];
                tr.takeovers += 1;
                tr.enter(Phase::Takeover, now);
            }
            Phase::Arm => {
                if tr.armed {
                    self.vehicles[i].enter(Phase::Takeoff, now);
                } else if due {
                    self.command(
                        i,
                        now,
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                        out,
                    );
                }
            }
            Phase::Takeoff => {
                if tr.alt > AIRBORNE_M {
                    self.vehicles[i].enter(Phase::Climbing, now);
                } else if !tr.armed {
                    self.vehicles[i].enter(Phase::Arm, now); // auto-disarmed: arm again
                } else if due {
                    // PX4: param7 AMSL, NaN latitude/longitude (here);
                    // ArduCopter: param7 above home.
                    let p = if px4 {
                        let amsl = tr.origin_amsl_m.unwrap_or(0.0) + h;
                        [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, amsl]
                    } else {
                        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, h]
                    };
                    self.command(i, now, MavCmd::MAV_CMD_NAV_TAKEOFF, p, out);
                }
            }
            Phase::Climbing => self.advance_climbing(i, now),
            Phase::Ready => {
                if self.groups.is_some() {
                    self.vehicles[i].enter(Phase::Flying, now);
                }
            }
            Phase::Takeover => self.advance_takeover(i, now, out),
            Phase::Landed => {}
            Phase::Flying => self.advance_flying(i, now, out),
            Phase::Returning => {
                let home = tr.home.unwrap_or(tr.pos);
                let d = (home[0] - tr.pos[0]).hypot(home[1] - tr.pos[1]);
                if tr.down() {
                    self.vehicles[i].enter(Phase::Landed, now);
                } else if d <= HOME_RADIUS_M {
                    self.vehicles[i].enter(Phase::Landing, now);
                } else if tr.mode() != Some(FlightMode::Guided) && due {
                    self.set_mode(i, now, FlightMode::Guided, out);
                }
            }
            Phase::Landing => {
                if tr.down() {
                    self.vehicles[i].enter(Phase::Landed, now);
                } else if tr.mode() != Some(FlightMode::Land) && due {
                    self.command(i, now, MavCmd::MAV_CMD_NAV_LAND, [0.0; 7], out);
                }
            }
        }
        let tr = &self.vehicles[i];
        if tr.phase != before {
            let line = format!("vehicle {}: {:?} -> {:?}", tr.sys, before, tr.phase);
            self.log.push(line);
            self.journal_due = true;
        }
    }

    /// A fence breach the autopilot reported since the last tick: the
    /// autopilot stopped the vehicle (or sends it home) at the fence, so
    /// the bridge does not fly the policy into it again; a breach on the
    /// way home lands it where it is.
    fn handle_breaches(&mut self, i: usize, now: Duration) {
        let tr = &mut self.vehicles[i];
        let breaches = tr.fence.report().breaches;
        if breaches > tr.breaches_handled {
            // The autopilot stopped it (or sends it home) at the fence:
            // the bridge does not fly the policy into it again. A breach
            // on the way home lands it where it is.
            tr.breaches_handled = breaches;
            let sys = tr.sys;
            self.log
                .push(format!("vehicle {sys}: fence breach ({breaches} so far)"));
            self.journal_due = true;
            let tr = &mut self.vehicles[i];
            match tr.phase {
                Phase::Flying => {
                    tr.return_reason = Some("fence_breach");
                    tr.enter(Phase::Returning, now);
                }
                Phase::Returning => tr.enter(Phase::Landing, now),
                _ => {}
            }
        }
    }

    /// Preparing: taken over if found flying; launched from the ground
    /// unless the mission is over or too little energy is left; otherwise
    /// the next stream or message it still lacks is requested.
    fn advance_preparing(&mut self, i: usize, now: Duration, out: &mut Vec<(usize, MavMessage)>) {
        let tr = &self.vehicles[i];
        let due = tr.due(now);
        let px4 = tr.px4();
        let emax = self.sc.uav.e_max_j;
        let streams = Want::ALL
            .iter()
            .zip(&tr.wants)
            .all(|(w, &got)| got || !w.required());
        if tr.have_pos && streams && tr.in_air() {
            // Found flying (a restarted bridge, or a vehicle that
            // came up in the air): taken over where it is.
            let tr = &mut self.vehicles[i];
            tr.takeovers += 1;
            tr.took_off = true;
            if let Some(reason) = self.send_home {
                tr.return_reason.get_or_insert(reason);
                tr.enter(Phase::Returning, now);
            } else {
                tr.enter(Phase::Takeover, now);
            }
        } else if tr.ready_to_arm() {
            // On the ground: launched, unless the mission is over
            // or (after a flight) too little energy is left.
            let low = tr.took_off && tr.energy_frac(emax) < RELAUNCH_MIN_ENERGY;
            let stay = match self.send_home {
                Some(reason) => Some(reason),
                None if low => Some("low_energy"),
                None => None,
            };
            let tr = &mut self.vehicles[i];
            if let Some(reason) = stay {
                tr.return_reason.get_or_insert(reason);
                tr.enter(Phase::Landed, now);
            } else {
                let next = if px4 { Phase::Arm } else { Phase::SetGuided };
                tr.enter(next, now);
            }
        } else if due {
            // The first stream or message not yet arrived; the
            // optional ones once the required ones have.
            let want = Want::ALL.iter().zip(&tr.wants).find(|(_, &got)| !got);
            if let Some((w, _)) = want {
                let (cmd, p) = w.request();
                self.command(i, now, cmd, p, out);
            }
        }
    }

    /// Climbing to the mission altitude after takeoff (or timed out close
    /// to it); back to Arm if it disarmed on the ground.
    fn advance_climbing(&mut self, i: usize, now: Duration) {
        let tr = &self.vehicles[i];
        let px4 = tr.px4();
        let h = self.sc.world.altitude_m;
        let climbing_s = tr.time_ms.saturating_sub(tr.phase_since_ms) as f32 / 1000.0;
        let off = (tr.alt - h).abs();
        let timed_out = climbing_s >= CLIMB_TIMEOUT_S && off <= CLIMB_TIMEOUT_TOLERANCE * h;
        if off <= AT_ALTITUDE_M || timed_out {
            let next = if px4 {
                Phase::SetGuided
            } else if self.groups.is_some() {
                Phase::Flying
            } else {
                Phase::Ready
            };
            self.vehicles[i].enter(next, now);
        } else if !tr.armed && tr.down() {
            self.vehicles[i].enter(Phase::Arm, now);
        }
    }

    /// Taking over a vehicle found in the air: GUIDED at altitude, then
    /// flown; back to Preparing if it came down.
    fn advance_takeover(&mut self, i: usize, now: Duration, out: &mut Vec<(usize, MavMessage)>) {
        let tr = &self.vehicles[i];
        let due = tr.due(now);
        let px4 = tr.px4();
        let h = self.sc.world.altitude_m;
        let climbing_s = tr.time_ms.saturating_sub(tr.phase_since_ms) as f32 / 1000.0;
        let off = (tr.alt - h).abs();
        let at_alt = off <= AT_ALTITUDE_M
            || (climbing_s >= CLIMB_TIMEOUT_S && off <= CLIMB_TIMEOUT_TOLERANCE * h);
        let streamed = tr
            .streaming_since_ms
            .is_some_and(|t| tr.time_ms.saturating_sub(t) >= 1000);
        if !tr.in_air() {
            // It came down meanwhile: a vehicle on the ground.
            self.vehicles[i].enter(Phase::Preparing, now);
        } else if tr.mode() == Some(FlightMode::Guided) {
            if at_alt {
                let next = if self.groups.is_some() {
                    Phase::Flying
                } else {
                    Phase::Ready
                };
                self.vehicles[i].enter(next, now);
            }
        } else if due && (streamed || !px4) {
            self.set_mode(i, now, FlightMode::Guided, out);
        }
    }

    /// Flying the policy: back to Preparing if its own failsafe landed it,
    /// home when the mission ends or the energy for the way home (with
    /// the reserve factor) runs short, GUIDED again after a failsafe.
    fn advance_flying(&mut self, i: usize, now: Duration, out: &mut Vec<(usize, MavMessage)>) {
        let tr = &self.vehicles[i];
        let due = tr.due(now);
        let (vmax, emax) = (self.sc.uav.v_max_mps, self.sc.uav.e_max_j);
        if tr.down() {
            // Its own failsafe landed it: on the ground again, and
            // launched again by the rule of Preparing.
            let tr = &mut self.vehicles[i];
            tr.last_statustext
                .get_or_insert_with(|| "landed during the mission".into());
            tr.enter(Phase::Preparing, now);
        } else if let Some(reason) = self.send_home {
            let tr = &mut self.vehicles[i];
            tr.return_reason = Some(reason);
            tr.enter(Phase::Returning, now);
        } else {
            // Energy for the way home and the descent, with margin.
            let (d, _) = self.nav.route(tr.pos, tr.home.unwrap_or(tr.pos));
            let need = d / vmax * self.power.power(vmax)
                + tr.alt / RESERVE_DESCENT_MPS * self.power.power(0.0);
            let left = tr.energy_frac(emax) * emax;
            if left <= self.cfg.reserve_factor * need {
                let tr = &mut self.vehicles[i];
                tr.return_reason = Some("low_energy");
                tr.enter(Phase::Returning, now);
            } else if tr.mode() != Some(FlightMode::Guided) && due {
                // Rejoined after a failsafe: take it back.
                self.set_mode(i, now, FlightMode::Guided, out);
            }
        }
    }

    /// Mission start: once every vehicle still heard is at altitude, the
    /// swarm is grouped (as the blob was trained) and flown.
    fn start_mission(&mut self, grouper: &mut dyn Grouper, now: Duration) {
        let mut live = self
            .vehicles
            .iter()
            .filter(|t| !t.lost && t.heard.is_some())
            .peekable();
        if self.groups.is_some() || live.peek().is_none() || !live.all(|t| t.phase == Phase::Ready)
        {
            return;
        }
        let n = self.vehicles.len();
        let g = if self.policy.info().flags.group_embedding {
            let emax = self.sc.uav.e_max_j;
            let uavs: Vec<UavSnapshot> = self
                .vehicles
                .iter()
                .map(|t| UavSnapshot {
                    pos: t.pos,
                    vel: t.vel,
                    energy_frac: t.energy_frac(emax),
                    active: !t.lost && t.heard.is_some(),
                })
                .collect();
            let open: Vec<Vec2> = (0..self.faults.len())
                .filter(|&f| !self.done_t[f].is_finite())
                .map(|f| self.faults[f])
                .collect();
            let g = mission_grouping(
                grouper,
                &self.sc,
                &open,
                &uavs,
                self.policy.groups(),
                self.policy.numbering(),
            );
            let outcome = grouper.last_outcome();
            self.grouping_source = Some(outcome.source.name());
            self.grouping_error = outcome.error;
            g.unwrap_or_else(|| Grouping::single(n))
        } else {
            self.grouping_source = Some("single");
            Grouping::single(n)
        };
        self.log
            .push(format!("mission start, groups {:?}", g.labels()));
        self.groups = Some(g);
        for tr in &mut self.vehicles {
            if tr.phase == Phase::Ready {
                tr.enter(Phase::Flying, now);
            }
        }
        // The first decisions go out with this tick.
        self.next_tick = now;
    }

    /// A control tick: the bridge's heartbeat to every vehicle, and one
    /// actor step per flying vehicle in guided mode (the velocity the
    /// stream then sends).
    fn control(&mut self, out: &mut Vec<(usize, MavMessage)>) {
        self.control_ticks += 1;
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        });
        for i in 0..self.vehicles.len() {
            out.push((i, hb.clone()));
        }
        let Some(g) = &self.groups else {
            return;
        };
        let (emax, vmax) = (self.sc.uav.e_max_j, self.sc.uav.v_max_mps);
        let states: Vec<VehicleState> = self
            .vehicles
            .iter()
            .map(|t| VehicleState {
                pos: t.pos,
                vel: t.vel,
                energy_frac: t.energy_frac(emax),
                flying: !t.lost && t.phase == Phase::Flying,
            })
            .collect();
        let inspected: Vec<bool> = self.done_t.iter().map(|t| t.is_finite()).collect();
        let mut decided = vec![false; self.vehicles.len()];
        // Mission time 0 is the first tick's: each vehicle's clock as it
        // last reported.
        if !self.mission_started {
            self.mission_started = true;
            for tr in &mut self.vehicles {
                if tr.have_pos {
                    tr.clock_offset_ms = Some(-i64::from(tr.time_ms));
                }
                // A recurrent policy starts the mission remembering nothing.
                tr.memory.reset();
            }
            self.journal_due = true;
        }
        for (i, tr) in self.vehicles.iter_mut().enumerate() {
            if tr.lost || tr.phase != Phase::Flying {
                continue;
            }
            if self
                .mission
                .observe(i, &states, &inspected, &mut self.obs)
                .is_none()
            {
                continue;
            }
            let t_act = Instant::now();
            let a = self
                .policy
                .step(&self.obs, g.label(i), &mut self.scratch, &mut tr.memory);
            self.actor_ns += t_act.elapsed().as_nanos();
            self.actor_steps += 1;
            let (theta, v) = heading_and_speed(a[0], a[1], vmax);
            tr.setpoint = [v * theta.cos(), v * theta.sin()];
            decided[i] = true;
        }
        if self.cfg.safety {
            self.filter_setpoints(&decided);
        }
        // The decisions go out now, not at the next stream slot.
        self.next_stream = Duration::ZERO;
    }

    /// The safety filter on this tick's policy setpoints (`decided`), in
    /// vehicle order: each against every other vehicle in the air (those
    /// filtered before it with their new setpoint, the rest with their last
    /// reported velocity), the zones and the area, as `swarmpilot eval
    /// --safety` flies it.
    fn filter_setpoints(&mut self, decided: &[bool]) {
        use swarmpilot_runtime::safety::{safe_velocity, Traffic, Verdict};
        let (cfg, zones, at) = self.safety_view();
        let mut others = Vec::with_capacity(self.vehicles.len());
        for i in 0..self.vehicles.len() {
            if !decided[i] {
                continue;
            }
            others.clear();
            for (k, o) in self.vehicles.iter().enumerate() {
                if k == i || o.lost || !o.have_pos || !o.in_air() {
                    continue;
                }
                let vel = if k < i && decided[k] {
                    o.setpoint
                } else {
                    o.vel
                };
                others.push(Traffic { pos: at[k], vel });
            }
            let tr = &self.vehicles[i];
            let (v, verdict) = safe_velocity(&cfg, at[i], tr.setpoint, &others, &zones);
            self.safety.decisions += 1;
            match verdict {
                Verdict::Kept => continue,
                Verdict::KeptIn => self.safety.kept_in += 1,
                Verdict::Changed => self.safety.changed += 1,
                Verdict::BestEffort => {
                    self.safety.changed += 1;
                    self.safety.best_effort += 1;
                }
            }
            self.vehicles[i].setpoint = v;
        }
    }

    /// The setpoint stream: each vehicle's current velocity in its own NED
    /// frame. Zero before the mission, the actor's decision while flying
    /// (in guided mode), the zone-avoiding route home when returning;
    /// nothing while an ArduCopter takes off or once landing.
    fn stream(&mut self, out: &mut Vec<(usize, MavMessage)>) {
        let vmax = self.sc.uav.v_max_mps;
        let h = self.sc.world.altitude_m;
        let anchor = self.cfg.anchor;
        // What each vehicle is sent (`None`: nothing, paused).
        let mut sent: Vec<Option<(Vec2, f32)>> = Vec::with_capacity(self.vehicles.len());
        for tr in &mut self.vehicles {
            let px4 = tr.px4();
            let paused = tr.lost
                || tr.heard.is_none()
                || matches!(tr.phase, Phase::Waiting | Phase::Landing | Phase::Landed)
                || (!px4 && matches!(tr.phase, Phase::Takeoff | Phase::Climbing));
            if paused {
                tr.streaming_since_ms = None;
                sent.push(None);
                continue;
            }
            tr.streaming_since_ms.get_or_insert(tr.time_ms);
            // Taken over in the air: hold where it is, climbing or
            // descending to the mission altitude (NED: down positive).
            let vz = if tr.phase == Phase::Takeover {
                -((h - tr.alt) * TAKEOVER_CLIMB_GAIN)
                    .clamp(-TAKEOVER_CLIMB_MAX_MPS, TAKEOVER_CLIMB_MAX_MPS)
            } else {
                0.0
            };
            let v: Vec2 = match tr.phase {
                Phase::Flying if tr.mode() == Some(FlightMode::Guided) => tr.setpoint,
                Phase::Returning => {
                    let home = tr.home.unwrap_or(tr.pos);
                    let (_, wp) = self.nav.route(tr.pos, home);
                    let d = [wp[0] - tr.pos[0], wp[1] - tr.pos[1]];
                    let dist = d[0].hypot(d[1]);
                    if dist > 1e-3 {
                        // At most v_max, and slow enough to stop at home
                        // within a second.
                        let s = dist.min(vmax) / dist;
                        [d[0] * s, d[1] * s]
                    } else {
                        [0.0; 2]
                    }
                }
                _ => [0.0; 2],
            };
            sent.push(Some((v, vz)));
        }
        if self.cfg.safety {
            self.filter_returns(&mut sent);
        }
        for (i, (tr, s)) in self.vehicles.iter().zip(&sent).enumerate() {
            let Some((v, vz)) = *s else { continue };
            let en = anchor.mission_to_enu(v);
            out.push((
                i,
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms: tr.time_ms,
                    vx: en[1] as f32,
                    vy: en[0] as f32,
                    vz,
                    type_mask: PositionTargetTypemask::from_bits_truncate(VELOCITY_TYPE_MASK),
                    target_system: tr.sys,
                    target_component: AUTOPILOT_COMPONENT,
                    coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                    ..Default::default()
                }),
            ));
            self.setpoints += 1;
        }
    }

    /// What the safety filter works from: the simulator's settings looking
    /// [`SAFETY_HORIZON_INTERVALS`] control intervals ahead (over a radio
    /// the next decision may arrive late, or be lost, and the vehicle flies
    /// this one until it does), the zones, and where each vehicle is now
    /// by its reports (a lost or late report leaves the last one behind
    /// the vehicle, which has flown on at its velocity, for at most
    /// [`REPORT_HOLD_MS`]).
    fn safety_view(
        &self,
    ) -> (
        swarmpilot_runtime::safety::SafetyConfig,
        Vec<Rect>,
        Vec<Vec2>,
    ) {
        let base = swarmpilot_sim::baselines::safety_config(&self.sc);
        let cfg = swarmpilot_runtime::safety::SafetyConfig {
            horizon_s: SAFETY_HORIZON_INTERVALS * base.horizon_s,
            ..base
        };
        let now_ms = (f64::from(self.mission_time_s) * 1000.0).round() as i64;
        let at = self
            .vehicles
            .iter()
            .map(|t| t.report_at(now_ms).map_or(t.pos, |r| r.pos))
            .collect();
        (cfg, self.sc.zone_rects(), at)
    }

    /// The way home passes the separation filter too: each returning
    /// vehicle's route velocity, against every other vehicle in the air
    /// with what it is being sent (or its reported velocity).
    fn filter_returns(&mut self, sent: &mut [Option<(Vec2, f32)>]) {
        use swarmpilot_runtime::safety::{safe_velocity, Traffic, Verdict};
        if !self.vehicles.iter().any(|t| t.phase == Phase::Returning) {
            return;
        }
        let (cfg, zones, at) = self.safety_view();
        let mut others = Vec::with_capacity(self.vehicles.len());
        for i in 0..self.vehicles.len() {
            let Some((v, vz)) = sent[i] else { continue };
            if self.vehicles[i].phase != Phase::Returning {
                continue;
            }
            others.clear();
            for (k, o) in self.vehicles.iter().enumerate() {
                if k == i || o.lost || !o.have_pos || !o.in_air() {
                    continue;
                }
                let vel = sent[k].map_or(o.vel, |(w, _)| w);
                others.push(Traffic { pos: at[k], vel });
            }
            let (w, verdict) = safe_velocity(&cfg, at[i], v, &others, &zones);
            if matches!(verdict, Verdict::Changed | Verdict::BestEffort) {
                self.safety.returns_changed += 1;
                sent[i] = Some((w, vz));
            }
        }
    }
}

#[cfg(test)]
mod tests;
