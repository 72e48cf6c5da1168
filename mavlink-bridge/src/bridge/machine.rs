//! The bridge as an I/O-free state machine, in the style of
//! [`crate::sitl::Sitl`]: [`Bridge::handle`] takes each message a vehicle
//! sent, [`Bridge::tick`] advances every vehicle's phase and, at each
//! control tick, runs the actor and returns the messages to send. Time is
//! passed in (a [`Duration`] since the bridge started), so tests drive it
//! without sockets or clocks; [`super::run`] is the thin UDP driver.
//!
//! Per vehicle the phases go guided → armed → takeoff → climbing → ready;
//! when every vehicle still heard is ready the swarm is grouped once and
//! flown by the actor, until the faults are all inspected, the horizon
//! passes, or a vehicle's energy nears what it needs to get home; then it
//! returns and lands.

use super::{mission_grouping, BridgeConfig, BridgeReport, BridgeVehicle, Phase};
use crate::link::LinkStats;
use crate::mission::{Mission, VehicleState};
use crate::modes::{Autopilot, FlightMode};
use crate::report::{fault_outcome, ALTITUDE_TOLERANCE_M, TAKEOFF_DONE_M};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use std::time::{Duration, Instant};
use swarmpilot_runtime::policy::{Policy, Scratch};
use swarmpilot_runtime::{Vec2, OBS_DIM};
use swarmpilot_sim::baselines::Navigator;
use swarmpilot_sim::grouping::{Grouper, Grouping};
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
/// A vehicle counts as airborne above this altitude (m) after a takeoff.
pub const AIRBORNE_M: f32 = 0.3;
/// A disarmed vehicle at or below this altitude (m) has landed.
pub const LANDED_M: f32 = 0.05;
/// The component whose heartbeat states a vehicle's mode and arming
/// (MAV_COMP_ID_AUTOPILOT1); other components (cameras, gimbals) of the
/// same system do not.
pub const AUTOPILOT_COMPONENT: u8 = 1;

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
    /// `max_wall` has passed.
    TimedOut,
}

/// One vehicle as the bridge tracks it: its telemetry and its phase.
#[derive(Clone, Debug)]
pub struct Vehicle {
    /// Its MAVLink system id.
    pub sys: u8,
    /// When it was last heard (bridge time).
    pub heard: Option<Duration>,
    /// Silent for longer than `lost_after`.
    pub lost: bool,
    /// Times it went silent.
    pub lost_events: u32,
    /// Times it came back.
    pub rejoins: u32,
    /// Its phase.
    pub phase: Phase,
    last_cmd: Option<Duration>,
    /// Its autopilot, from its heartbeat.
    pub autopilot: Autopilot,
    /// Motors armed, from its heartbeat.
    pub armed: bool,
    /// Its custom mode, from its heartbeat.
    pub custom_mode: u32,
    /// A LOCAL_POSITION_NED has arrived.
    pub have_pos: bool,
    /// `[east, north]` (m).
    pub pos: Vec2,
    /// `[east, north]` (m/s).
    pub vel: Vec2,
    /// Altitude above its origin (m).
    pub alt: f32,
    /// Its clock (`time_boot_ms` of the last position).
    pub time_ms: u32,
    /// Energy spent, from BATTERY_STATUS (J).
    pub energy_used_j: Option<f32>,
    /// Battery left (%).
    pub battery_pct: Option<i8>,
    workload: f32,
    /// Its first reported position: where it returns to.
    pub home: Option<Vec2>,
    /// Why it was sent home.
    pub return_reason: Option<&'static str>,
}

impl Vehicle {
    fn new(sys: u8) -> Self {
        Vehicle {
            sys,
            heard: None,
            lost: false,
            lost_events: 0,
            rejoins: 0,
            phase: Phase::Waiting,
            last_cmd: None,
            autopilot: Autopilot::Ardupilot,
            armed: false,
            custom_mode: 0,
            have_pos: false,
            pos: [0.0; 2],
            vel: [0.0; 2],
            alt: 0.0,
            time_ms: 0,
            energy_used_j: None,
            battery_pct: None,
            workload: 0.0,
            home: None,
            return_reason: None,
        }
    }

    /// Its flight mode, as its heartbeat states it.
    pub fn mode(&self) -> Option<FlightMode> {
        self.autopilot.mode_of(self.custom_mode)
    }

    /// Remaining energy as a fraction of `e_max`: BATTERY_STATUS's energy,
    /// else its percentage, else full.
    pub fn energy_frac(&self, e_max: f32) -> f32 {
        match (self.energy_used_j, self.battery_pct) {
            (Some(u), _) => (1.0 - u / e_max).clamp(0.0, 1.0),
            (None, Some(p)) => (f32::from(p) / 100.0).clamp(0.0, 1.0),
            _ => 1.0,
        }
    }

    fn due(&self, now: Duration, retry: Duration) -> bool {
        self.last_cmd.is_none_or(|t| now.saturating_sub(t) >= retry)
    }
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
    t0_ms: Option<u32>,
    mission_time_s: f32,
    send_home: Option<&'static str>,
    new_pos: bool,
    next_tick: Duration,
    control_ticks: u64,
    setpoints: u64,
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
        Bridge {
            policy,
            mission: Mission::new(sc.obs_scale(), faults.clone(), sc.zone_rects()),
            fx: faults.iter().map(|f| f[0]).collect(),
            fy: faults.iter().map(|f| f[1]).collect(),
            done_t: vec![f32::INFINITY; faults.len()],
            done_by: vec![None; faults.len()],
            faults,
            power: PowerModel::new(&sc.energy),
            nav: Navigator::new(&sc.zone_rects(), sc.world.size_m),
            vehicles: (0..sc.n_uavs)
                .map(|i| Vehicle::new((i + 1) as u8))
                .collect(),
            sc: sc.clone(),
            seed,
            cfg: cfg.clone(),
            groups: None,
            grouping_source: None,
            grouping_error: None,
            t0_ms: None,
            mission_time_s: 0.0,
            send_home: None,
            new_pos: false,
            next_tick: Duration::ZERO,
            control_ticks: 0,
            setpoints: 0,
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

    /// When the next control tick is due (bridge time): the driver may
    /// sleep until then.
    pub fn next_tick(&self) -> Duration {
        self.next_tick
    }

    /// Takes the log lines written since the last call (phase changes,
    /// inspections, vehicles' STATUSTEXTs, lost and found).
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
        let Some(tr) = self.vehicles.get_mut(i) else {
            return Handled::Foreign;
        };
        if header.system_id != u32::from(tr.sys) {
            return Handled::Foreign;
        }
        tr.heard = Some(now);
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
                    tr.autopilot = match hb.autopilot {
                        MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
                        _ => Autopilot::Ardupilot,
                    };
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                tr.pos = [p.y, p.x];
                tr.vel = [p.vy, p.vx];
                tr.alt = -p.z;
                tr.time_ms = p.time_boot_ms;
                tr.have_pos = true;
                tr.home.get_or_insert(tr.pos);
                self.new_pos = true;
            }
            MavMessage::BATTERY_STATUS(b) => {
                if b.energy_consumed >= 0 {
                    tr.energy_used_j = Some(b.energy_consumed as f32 * 100.0);
                }
                tr.battery_pct = (b.battery_remaining >= 0).then_some(b.battery_remaining);
            }
            MavMessage::SYS_STATUS(s) => {
                if s.battery_remaining >= 0 {
                    tr.battery_pct = Some(s.battery_remaining);
                }
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t.text.to_str().unwrap_or("?").trim_end_matches('\0');
                let line = format!("vehicle {}: {text}", tr.sys);
                self.log.push(line);
            }
            MavMessage::COMMAND_ACK(_)
            | MavMessage::GLOBAL_POSITION_INT(_)
            | MavMessage::ATTITUDE(_) => {}
            _ => return Handled::Unhandled,
        }
        Handled::Used
    }

    /// Advances the bridge to bridge time `now`: lost and found, the
    /// inspections telemetry shows, every vehicle's phase, the mission
    /// start (grouping the swarm with `grouper`), and, when a control tick
    /// is due, the heartbeat and one actor step per flying vehicle.
    /// Messages to send are appended to `out` as `(vehicle index, message)`.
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
        self.start_mission(grouper);
        if self.groups.is_some() && self.send_home.is_none() {
            if self.done_t.iter().all(|t| t.is_finite()) {
                self.send_home = Some("mission_done");
            } else if self.mission_time_s >= self.sc.episode_s() {
                self.send_home = Some("horizon");
            }
        }
        if now >= self.next_tick {
            let tick = Duration::from_secs_f64(1.0 / self.cfg.rate_hz.max(1e-3));
            self.next_tick += tick;
            if self.next_tick < now {
                self.next_tick = now + tick;
            }
            self.control(out);
        }
    }

    /// Where the mission stands at bridge time `now`.
    pub fn status(&self, now: Duration) -> Status {
        let heard_any = self.vehicles.iter().any(|t| t.heard.is_some());
        if !heard_any && now > self.cfg.connect_timeout {
            return Status::NoVehicles;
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

    /// The bridge's report; `links[i]` is what vehicle `i`'s link saw.
    pub fn report(&self, complete: bool, links: &[LinkStats]) -> BridgeReport {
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
            complete,
            mission_time_s: self.mission_time_s,
            n_faults: self.faults.len(),
            inspected: o.inspected,
            coverage_rate: o.coverage_rate,
            mean_inspection_delay_s: o.mean_inspection_delay_s,
            horizon_s: o.horizon_s,
            energy_j: self.vehicles.iter().filter_map(|t| t.energy_used_j).sum(),
            grouping_source: self.grouping_source,
            grouping_error: self.grouping_error.clone(),
            control_ticks: self.control_ticks,
            setpoints: self.setpoints,
            actor_us: if self.setpoints > 0 {
                self.actor_ns as f64 / self.setpoints as f64 / 1000.0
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
                    energy_j: t.energy_used_j,
                    battery_pct: t.battery_pct,
                    return_reason: t.return_reason,
                    group: self.groups.as_ref().map_or(0, |g| g.label(i)),
                    link: links.get(i).copied().unwrap_or_default(),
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
                tr.last_cmd = None;
                self.log.push(format!("vehicle {} rejoined", tr.sys));
            }
        }
    }

    /// The bridge's view of the inspections, from the reported positions
    /// by the simulator's rule (9b)–(9c); mission time from the vehicles'
    /// clocks.
    fn count_inspections(&mut self) {
        let h = self.sc.world.altitude_m;
        let emax = self.sc.uav.e_max_j;
        let t_now_ms = self
            .vehicles
            .iter()
            .filter(|t| t.have_pos)
            .map(|t| t.time_ms)
            .max();
        let t_end = match (self.t0_ms, t_now_ms) {
            (Some(t0), Some(t)) => t.saturating_sub(t0) as f32 / 1000.0,
            _ => 0.0,
        };
        let ux: Vec<f32> = self.vehicles.iter().map(|t| t.pos[0]).collect();
        let uy: Vec<f32> = self.vehicles.iter().map(|t| t.pos[1]).collect();
        let active: Vec<bool> = self
            .vehicles
            .iter()
            .map(|t| {
                t.have_pos
                    && !t.lost
                    && (t.alt - h).abs() <= ALTITUDE_TOLERANCE_M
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
            t_end,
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
        }
        if let (Some(t0), Some(t)) = (self.t0_ms, t_now_ms) {
            self.mission_time_s = t.saturating_sub(t0) as f32 / 1000.0;
        }
    }

    fn command(
        &mut self,
        i: usize,
        now: Duration,
        cmd: MavCmd,
        p: [f32; 7],
        out: &mut Vec<(usize, MavMessage)>,
    ) {
        let tr = &mut self.vehicles[i];
        tr.last_cmd = Some(now);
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
                confirmation: 0,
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
        let custom = self.vehicles[i].autopilot.custom_mode(m, false);
        self.command(
            i,
            now,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, custom as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
            out,
        );
    }

    /// One vehicle's phase transition, and the command it needs.
    fn advance(&mut self, i: usize, now: Duration, out: &mut Vec<(usize, MavMessage)>) {
        let tr = &self.vehicles[i];
        if tr.lost || tr.heard.is_none() {
            return;
        }
        let before = tr.phase;
        let due = tr.due(now, self.cfg.retry);
        let h = self.sc.world.altitude_m;
        let (vmax, emax) = (self.sc.uav.v_max_mps, self.sc.uav.e_max_j);
        match before {
            Phase::Waiting => {
                self.command(
                    i,
                    now,
                    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    [32.0, POSITION_INTERVAL_US, 0.0, 0.0, 0.0, 0.0, 0.0],
                    out,
                );
                let tr = &mut self.vehicles[i];
                tr.phase = Phase::SetGuided;
                tr.last_cmd = None;
            }
            Phase::SetGuided => {
                if tr.mode() == Some(FlightMode::Guided) {
                    let tr = &mut self.vehicles[i];
                    tr.phase = Phase::Arm;
                    tr.last_cmd = None;
                } else if due {
                    self.set_mode(i, now, FlightMode::Guided, out);
                }
            }
            Phase::Arm => {
                if tr.armed {
                    let tr = &mut self.vehicles[i];
                    tr.phase = Phase::Takeoff;
                    tr.last_cmd = None;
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
                    self.vehicles[i].phase = Phase::Climbing;
                } else if !tr.armed {
                    self.vehicles[i].phase = Phase::Arm; // auto-disarmed: arm again
                } else if due {
                    self.command(
                        i,
                        now,
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, h],
                        out,
                    );
                }
            }
            Phase::Climbing => {
                if (tr.alt - h).abs() <= TAKEOFF_DONE_M {
                    self.vehicles[i].phase = if self.groups.is_some() {
                        Phase::Flying
                    } else {
                        Phase::Ready
                    };
                }
            }
            Phase::Ready | Phase::Landed => {}
            Phase::Flying => {
                if !tr.armed && tr.alt <= LANDED_M {
                    self.vehicles[i].phase = Phase::Landed; // its own failsafe landed it
                } else if let Some(reason) = self.send_home {
                    let tr = &mut self.vehicles[i];
                    tr.return_reason = Some(reason);
                    tr.phase = Phase::Returning;
                    tr.last_cmd = None;
                } else {
                    // Energy for the way home and the descent, with margin.
                    let (d, _) = self.nav.route(tr.pos, tr.home.unwrap_or(tr.pos));
                    let need = d / vmax * self.power.power(vmax)
                        + tr.alt / RESERVE_DESCENT_MPS * self.power.power(0.0);
                    let left = tr.energy_frac(emax) * emax;
                    if left <= self.cfg.reserve_factor * need {
                        let tr = &mut self.vehicles[i];
                        tr.return_reason = Some("low_energy");
                        tr.phase = Phase::Returning;
                        tr.last_cmd = None;
                    } else if tr.mode() != Some(FlightMode::Guided) && due {
                        // Rejoined after a failsafe: take it back.
                        self.set_mode(i, now, FlightMode::Guided, out);
                    }
                }
            }
            Phase::Returning => {
                if !tr.armed && tr.alt <= LANDED_M {
                    self.vehicles[i].phase = Phase::Landed;
                } else if !matches!(
                    tr.mode(),
                    Some(FlightMode::ReturnToLaunch | FlightMode::Land)
                ) && due
                {
                    self.command(i, now, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7], out);
                }
            }
        }
        let tr = &self.vehicles[i];
        if tr.phase != before {
            let line = format!("vehicle {}: {:?} -> {:?}", tr.sys, before, tr.phase);
            self.log.push(line);
        }
    }

    /// Mission start: once every vehicle still heard is at altitude, the
    /// swarm is grouped (as the blob was trained) and flown.
    fn start_mission(&mut self, grouper: &mut dyn Grouper) {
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
                tr.phase = Phase::Flying;
            }
        }
    }

    /// A control tick: the bridge's heartbeat to every vehicle, and one
    /// actor step (a velocity setpoint) per flying vehicle in guided mode.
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
        // The vehicle clock this tick acts on; mission time 0 is the first
        // tick's.
        let tick_ms = self
            .vehicles
            .iter()
            .filter(|t| t.have_pos)
            .map(|t| t.time_ms)
            .max()
            .unwrap_or(0);
        self.t0_ms.get_or_insert(tick_ms);
        for (i, tr) in self.vehicles.iter().enumerate() {
            if tr.lost || tr.phase != Phase::Flying || tr.mode() != Some(FlightMode::Guided) {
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
            let a = self.policy.act(&self.obs, g.label(i), &mut self.scratch);
            self.actor_ns += t_act.elapsed().as_nanos();
            let (theta, v) = heading_and_speed(a[0], a[1], vmax);
            let (sin, cos) = (theta.sin(), theta.cos());
            out.push((
                i,
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    time_boot_ms: tr.time_ms,
                    vx: v * sin,
                    vy: v * cos,
                    vz: 0.0,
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmpilot_runtime::quant::{quantize_to_blob, random_actor};
    use swarmpilot_sim::grouping::HeuristicGrouper;
    use swarmpilot_sim::VecEnv;

    fn blob(sc: &Scenario) -> Vec<u8> {
        let mut env = VecEnv::new(sc, 2, 1).unwrap();
        let obs = env.reset(1).to_vec();
        let calib: Vec<([f32; OBS_DIM], usize)> = obs
            .chunks_exact(OBS_DIM)
            .map(|o| (o.try_into().unwrap(), 0))
            .collect();
        quantize_to_blob(&random_actor(3), &calib).unwrap()
    }

    fn from(sys: u8, comp: u8) -> MavHeader {
        MavHeader {
            system_id: u32::from(sys),
            component_id: comp,
            sequence: 0,
        }
    }

    fn heartbeat(custom_mode: u32, armed: bool) -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            } else {
                MavModeFlag::empty()
            },
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn position(p: Vec2, alt: f32, ms: u32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: ms,
            x: p[1],
            y: p[0],
            z: -alt,
            ..Default::default()
        })
    }

    fn commands(out: &[(usize, MavMessage)], i: usize) -> Vec<(MavCmd, [f32; 7])> {
        out.iter()
            .filter(|(j, _)| *j == i)
            .filter_map(|(_, m)| match m {
                MavMessage::COMMAND_LONG(c) => Some((
                    c.command,
                    [
                        c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                    ],
                )),
                _ => None,
            })
            .collect()
    }

    fn setpoints(out: &[(usize, MavMessage)]) -> Vec<usize> {
        out.iter()
            .filter(|(_, m)| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
            .map(|(i, _)| *i)
            .collect()
    }

    /// A scripted swarm: each vehicle answers the bridge's last command the
    /// way an ArduCopter in GUIDED does, instantly.
    struct Script {
        mode: Vec<u32>,
        armed: Vec<bool>,
        alt: Vec<f32>,
        pos: Vec<Vec2>,
    }

    impl Script {
        fn new(sc: &Scenario) -> Self {
            let n = sc.n_uavs;
            Script {
                mode: vec![0; n],
                armed: vec![false; n],
                alt: vec![0.0; n],
                pos: Layout::of_seed(sc, 0).uavs,
            }
        }

        fn obey(&mut self, out: &[(usize, MavMessage)], h: f32) {
            for (i, m) in out {
                if let MavMessage::COMMAND_LONG(c) = m {
                    match c.command {
                        MavCmd::MAV_CMD_DO_SET_MODE => self.mode[*i] = c.param2 as u32,
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.armed[*i] = c.param1 == 1.0,
                        MavCmd::MAV_CMD_NAV_TAKEOFF => self.alt[*i] = h,
                        _ => {}
                    }
                }
            }
        }

        fn report(&self, b: &mut Bridge<'_>, now: Duration) {
            for i in 0..self.mode.len() {
                let sys = (i + 1) as u8;
                let ms = now.as_millis() as u32;
                b.handle(
                    i,
                    &from(sys, 1),
                    &heartbeat(self.mode[i], self.armed[i]),
                    now,
                );
                b.handle(
                    i,
                    &from(sys, 1),
                    &position(self.pos[i], self.alt[i], ms),
                    now,
                );
            }
        }
    }

    /// Runs the scripted swarm against the bridge every 50 ms until `until`
    /// holds or `limit` passes; returns the bridge time reached.
    fn drive(
        b: &mut Bridge<'_>,
        s: &mut Script,
        from_t: Duration,
        limit: Duration,
        until: impl Fn(&Bridge<'_>) -> bool,
    ) -> Duration {
        let h = b.sc.world.altitude_m;
        let mut now = from_t;
        let mut out = Vec::new();
        while now < limit && !until(b) {
            s.report(b, now);
            out.clear();
            b.tick(now, &mut HeuristicGrouper, &mut out);
            s.obey(&out, h);
            now += Duration::from_millis(50);
        }
        now
    }

    #[test]
    fn takes_every_vehicle_from_the_ground_to_the_mission() {
        let sc = Scenario::load("3x8").unwrap();
        let bytes = blob(&sc);
        let policy = Policy::from_bytes(&bytes).unwrap();
        let cfg = BridgeConfig::default();
        let mut b = Bridge::new(&policy, &sc, 0, &cfg);
        assert_eq!(b.faults(), Layout::of_seed(&sc, 0).faults.as_slice());
        let mut out = Vec::new();
        // Nothing heard: nothing but heartbeats to send.
        b.tick(Duration::ZERO, &mut HeuristicGrouper, &mut out);
        assert!(out
            .iter()
            .all(|(_, m)| matches!(m, MavMessage::HEARTBEAT(_))));
        assert_eq!(b.status(Duration::from_secs(1)), Status::Running);
        // Vehicle 1 heard: the position stream is asked for, then GUIDED.
        let t = Duration::from_millis(100);
        b.handle(0, &from(1, 1), &heartbeat(0, false), t);
        out.clear();
        b.tick(t, &mut HeuristicGrouper, &mut out);
        assert_eq!(
            commands(&out, 0),
            [(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [32.0, POSITION_INTERVAL_US, 0.0, 0.0, 0.0, 0.0, 0.0]
            )]
        );
        out.clear();
        b.tick(t, &mut HeuristicGrouper, &mut out);
        assert_eq!(commands(&out, 0)[0].0, MavCmd::MAV_CMD_DO_SET_MODE);
        assert_eq!(commands(&out, 0)[0].1[1], 4.0, "GUIDED's custom mode");
        // Unanswered: resent only once `retry` has passed.
        out.clear();
        b.tick(t + cfg.retry / 2, &mut HeuristicGrouper, &mut out);
        assert!(commands(&out, 0).is_empty());
        b.tick(t + cfg.retry, &mut HeuristicGrouper, &mut out);
        assert_eq!(commands(&out, 0).len(), 1);
        assert_eq!(b.vehicles()[0].phase, Phase::SetGuided);

        // The whole swarm, answering as a scripted ArduCopter.
        let mut s = Script::new(&sc);
        let now = drive(&mut b, &mut s, t, Duration::from_secs(30), |b| {
            b.groups().is_some()
        });
        let g = b
            .groups()
            .expect("the mission starts once all are at altitude");
        assert_eq!(
            g,
            &HeuristicGrouper::group_points_into(&s.pos, b.faults(), policy.groups())
        );
        assert!(b
            .vehicles()
            .iter()
            .all(|v| v.phase == Phase::Flying && v.armed));
        assert_eq!(s.alt, vec![sc.world.altitude_m; 3]);
        // The next control tick sends every vehicle a velocity setpoint.
        out.clear();
        b.tick(b.next_tick(), &mut HeuristicGrouper, &mut out);
        assert!(b.next_tick() > now);
        assert_eq!(setpoints(&out), [0, 1, 2]);
        assert_eq!(b.report(false, &[]).setpoints, 3);
        let log = b.take_log();
        assert!(
            log.iter().any(|l| l.starts_with("mission start")),
            "{log:?}"
        );
        assert!(b.take_log().is_empty());
    }

    #[test]
    fn only_the_autopilots_heartbeat_states_mode_and_arming() {
        let sc = Scenario::load("3x8").unwrap();
        let bytes = blob(&sc);
        let policy = Policy::from_bytes(&bytes).unwrap();
        let mut b = Bridge::new(&policy, &sc, 0, &BridgeConfig::default());
        let t = Duration::from_millis(10);
        assert_eq!(
            b.handle(0, &from(1, 1), &heartbeat(4, true), t),
            Handled::Used
        );
        assert!(b.vehicles()[0].armed);
        // A camera (component 100) of the same system, disarmed, mode 0.
        b.handle(0, &from(1, 100), &heartbeat(0, false), t);
        let mut gimbal = heartbeat(0, false);
        if let MavMessage::HEARTBEAT(h) = &mut gimbal {
            h.autopilot = MavAutopilot::MAV_AUTOPILOT_INVALID;
        }
        b.handle(0, &from(1, 1), &gimbal, t);
        let v = &b.vehicles()[0];
        assert!(v.armed && v.mode() == Some(FlightMode::Guided), "{v:?}");
        // Another system on the link is foreign; a message the bridge does
        // not read is unhandled; both still say nothing of the state.
        assert_eq!(
            b.handle(0, &from(7, 1), &heartbeat(0, false), t),
            Handled::Foreign
        );
        let other = MavMessage::VFR_HUD(Default::default());
        assert_eq!(b.handle(0, &from(1, 1), &other, t), Handled::Unhandled);
        assert!(b.vehicles()[0].armed);
    }

    #[test]
    fn lost_vehicles_rejoin_and_silence_ends_the_wait() {
        let sc = Scenario::load("3x8").unwrap();
        let bytes = blob(&sc);
        let policy = Policy::from_bytes(&bytes).unwrap();
        let cfg = BridgeConfig::default();
        let mut b = Bridge::new(&policy, &sc, 0, &cfg);
        let mut out = Vec::new();
        assert_eq!(
            b.status(cfg.connect_timeout + Duration::from_millis(1)),
            Status::NoVehicles
        );
        let t0 = Duration::from_secs(1);
        b.handle(1, &from(2, 1), &heartbeat(0, false), t0);
        b.tick(t0, &mut HeuristicGrouper, &mut out);
        assert!(!b.vehicles()[1].lost);
        let silent = t0 + cfg.lost_after + Duration::from_millis(1);
        b.tick(silent, &mut HeuristicGrouper, &mut out);
        assert!(b.vehicles()[1].lost);
        assert_eq!(b.vehicles()[1].lost_events, 1);
        b.handle(1, &from(2, 1), &heartbeat(0, false), silent);
        b.tick(silent, &mut HeuristicGrouper, &mut out);
        let v = &b.vehicles()[1];
        assert!(!v.lost && v.rejoins == 1);
        assert!(b.take_log().iter().any(|l| l == "vehicle 2 rejoined"));
        assert_eq!(b.status(silent), Status::Running);
        assert_eq!(
            b.status(cfg.max_wall + Duration::from_secs(1)),
            Status::TimedOut
        );
    }

    #[test]
    fn low_energy_sends_a_vehicle_home() {
        let sc = Scenario::load("3x8").unwrap();
        let bytes = blob(&sc);
        let policy = Policy::from_bytes(&bytes).unwrap();
        let mut b = Bridge::new(&policy, &sc, 0, &BridgeConfig::default());
        let mut s = Script::new(&sc);
        let now = drive(
            &mut b,
            &mut s,
            Duration::ZERO,
            Duration::from_secs(30),
            |b| b.groups().is_some(),
        );
        // Vehicle 3 reports its battery all but spent (hectojoules).
        let spent = MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
            energy_consumed: (sc.uav.e_max_j / 100.0) as i32,
            battery_remaining: 1,
            ..Default::default()
        });
        b.handle(2, &from(3, 1), &spent, now);
        let mut out = Vec::new();
        b.tick(now, &mut HeuristicGrouper, &mut out);
        let v = &b.vehicles()[2];
        assert_eq!(
            (v.phase, v.return_reason),
            (Phase::Returning, Some("low_energy"))
        );
        out.clear();
        b.tick(now, &mut HeuristicGrouper, &mut out);
        assert_eq!(commands(&out, 2)[0].0, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH);
        assert_eq!(b.vehicles()[0].phase, Phase::Flying, "the others fly on");
        // Landed and disarmed: settled.
        b.handle(2, &from(3, 1), &heartbeat(6, false), now);
        b.handle(2, &from(3, 1), &position(s.pos[2], 0.0, 1), now);
        b.tick(now, &mut HeuristicGrouper, &mut out);
        assert_eq!(b.vehicles()[2].phase, Phase::Landed);
        assert_eq!(
            b.report(false, &[]).vehicles[2].return_reason,
            Some("low_energy")
        );
    }
}
