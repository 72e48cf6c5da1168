//! The companion-computer side: fly MAVLink vehicles with the runtime.
//!
//! One loop, in the style of rust-mavlink's examples: poll every vehicle's
//! link, update what telemetry says, advance each vehicle's phase
//! (guided → armed → takeoff → at altitude → flying → returning → landed),
//! and at every control tick run the runtime's int8 actor per flying
//! vehicle on an observation built from telemetry only, streaming velocity
//! setpoints (type_mask 0x0DC7).
//!
//! Its view of the mission is its own: a fault counts as inspected when
//! the telemetry puts a vehicle at mission altitude within sensing range,
//! by the simulator's rule [`assign_inspections`] (9b)–(9c) on the reported
//! positions; mission time comes from the vehicles' `time_boot_ms`, so it
//! does not depend on how fast the vehicles' clock runs. Energy comes from
//! BATTERY_STATUS.
//!
//! A vehicle silent for `lost_after` is marked lost: its neighbours stop
//! seeing it and the rest fly on. When it is heard again it rejoins (back
//! to guided if it was flying).

use crate::link::{Link, LinkStats, Received};
use crate::mission::{Mission, VehicleState};
use crate::modes::{Autopilot, FlightMode};
use crate::sitl::{fault_outcome, write_json_atomic, FaultReport, ALTITUDE_TOLERANCE_M};
use mavlink::dialects::common::*;
use serde::Serialize;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use swarmpilot_runtime::policy::{Policy, Scratch};
use swarmpilot_runtime::{Vec2, OBS_DIM};
use swarmpilot_sim::baselines::Navigator;
use swarmpilot_sim::grouping::{GroupNumbering, Grouper, Grouping};
use swarmpilot_sim::physics::{assign_inspections, heading_and_speed, PowerModel};
use swarmpilot_sim::{Scenario, VecEnv};

/// The bridge's MAVLink system id (MAVSDK's default for companion software).
pub const BRIDGE_SYSTEM_ID: u8 = 245;
/// Its component id (MAV_COMP_ID_ONBOARD_COMPUTER).
pub const BRIDGE_COMPONENT_ID: u8 = 191;
/// Velocity-only SET_POSITION_TARGET_LOCAL_NED (position, acceleration and
/// yaw ignored).
pub const VELOCITY_TYPE_MASK: u16 = 0x0DC7;
/// Descent rate the landing reserve assumes (m/s; slower than the SITL's,
/// so the reserve errs on the safe side).
pub const RESERVE_DESCENT_MPS: f32 = 1.0;
/// Position stream the bridge asks each vehicle for (µs of vehicle time).
pub const POSITION_INTERVAL_US: f32 = 100_000.0;

/// How the bridge runs.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// Vehicle `i` is heard on `127.0.0.1:base_port + i`.
    pub base_port: u16,
    /// Control ticks per wall-clock second (one actor step per flying
    /// vehicle each).
    pub rate_hz: f64,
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
    /// Ground truth report path.
    pub report: Option<PathBuf>,
    /// Print phase changes and vehicle STATUSTEXTs.
    pub verbose: bool,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        BridgeConfig {
            base_port: 14540,
            rate_hz: 1.0,
            lost_after: Duration::from_secs(3),
            connect_timeout: Duration::from_secs(30),
            retry: Duration::from_millis(500),
            max_wall: Duration::from_secs(3600),
            reserve_factor: 1.25,
            signing_key: None,
            report: None,
            verbose: false,
        }
    }
}

/// Where a vehicle is in the mission.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// No heartbeat yet.
    Waiting,
    /// Asking for guided mode.
    SetGuided,
    /// Arming.
    Arm,
    /// Asking for the takeoff.
    Takeoff,
    /// Climbing to mission altitude.
    Climbing,
    /// At altitude, waiting for the others.
    Ready,
    /// Flown by the actor.
    Flying,
    /// Returning to launch and landing.
    Returning,
    /// Landed and disarmed.
    Landed,
}

#[derive(Debug)]
struct Track {
    sys: u8,
    link: Link,
    heard: Option<Instant>,
    lost: bool,
    lost_events: u32,
    rejoins: u32,
    phase: Phase,
    last_cmd: Option<Instant>,
    // Telemetry.
    autopilot: Autopilot,
    armed: bool,
    custom_mode: u32,
    have_pos: bool,
    pos: Vec2,
    vel: Vec2,
    alt: f32,
    time_ms: u32,
    energy_used_j: Option<f32>,
    battery_pct: Option<i8>,
    workload: f32,
    home: Option<Vec2>,
    return_reason: Option<&'static str>,
}

impl Track {
    fn mode(&self) -> Option<FlightMode> {
        self.autopilot.mode_of(self.custom_mode)
    }

    fn due(&self, now: Instant, retry: Duration) -> bool {
        self.last_cmd.is_none_or(|t| now.duration_since(t) >= retry)
    }

    fn command(&mut self, now: Instant, cmd: MavCmd, p: [f32; 7]) {
        self.last_cmd = Some(now);
        self.link.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command: cmd,
            target_system: self.sys,
            target_component: 1,
            confirmation: 0,
        }));
    }

    fn set_mode(&mut self, now: Instant, m: FlightMode) {
        let custom = self.autopilot.custom_mode(m, false);
        self.command(
            now,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [1.0, custom as f32, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
    }

    fn energy_frac(&self, e_max: f32) -> f32 {
        match (self.energy_used_j, self.battery_pct) {
            (Some(u), _) => (1.0 - u / e_max).clamp(0.0, 1.0),
            (None, Some(p)) => (f32::from(p) / 100.0).clamp(0.0, 1.0),
            _ => 1.0,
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
    /// Energy spent as BATTERY_STATUS reported it (J).
    pub energy_j: Option<f32>,
    /// Battery left as last reported (%).
    pub battery_pct: Option<i8>,
    /// Why it was sent home (`mission_done`, `low_energy`, `horizon`).
    pub return_reason: Option<&'static str>,
    /// Group label the actor used.
    pub group: usize,
    /// What its link saw.
    pub link: LinkStats,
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
    /// Every vehicle landed or was lost.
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
    /// Per fault.
    pub faults: Vec<FaultReport>,
    /// Per vehicle.
    pub vehicles: Vec<BridgeVehicle>,
}

/// Errors that stop the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// A socket could not be opened.
    #[error("cannot listen on 127.0.0.1:{port}: {err}")]
    Bind {
        /// The port.
        port: u16,
        /// Why.
        err: std::io::Error,
    },
    /// No vehicle sent a heartbeat in time.
    #[error("no vehicle sent a heartbeat on 127.0.0.1:{0}..{1} within the connect timeout")]
    NoVehicles(u16, u32),
    /// The report could not be written.
    #[error("cannot write the report: {0}")]
    Report(std::io::Error),
}

/// The groups of the swarm at mission start: `grouper` (the heuristic one,
/// or with feature `llm` the LLM one) sees the mission's faults and the
/// vehicles where telemetry puts them, and groups them as the policy was
/// trained: into at most `max_groups` groups (the blob's trained number),
/// numbered by the blob's `numbering` code. `None` if a position lies
/// outside the area or inside a zone.
pub fn mission_grouping(
    grouper: &mut dyn Grouper,
    sc: &Scenario,
    faults: &[Vec2],
    positions: &[Vec2],
    max_groups: usize,
    numbering: u8,
) -> Option<Grouping> {
    let mut env = VecEnv::new(sc, 1, 1).ok()?;
    env.reset(0);
    env.place(0, positions, faults).ok()?;
    let centre = [0.5 * sc.world.size_m; 2];
    let numbering = GroupNumbering::from_code(numbering).unwrap_or_default();
    Some(
        grouper
            .group_into(&env.view(0), max_groups)
            .numbered(numbering, positions, centre),
    )
}

/// Flies the vehicles of `sc` (layout of `seed`) with `policy`, grouped by
/// `grouper` at mission start, until every vehicle has landed or is lost,
/// `stop` is set, or `max_wall` passes.
pub fn run(
    policy: &Policy<'_>,
    grouper: &mut dyn Grouper,
    sc: &Scenario,
    seed: u64,
    cfg: &BridgeConfig,
    stop: &AtomicBool,
) -> Result<BridgeReport, BridgeError> {
    // The mission: the device map of the layout, the zones.
    let mut env = VecEnv::new(sc, 1, 1).expect("one env is a valid VecEnv");
    env.reset(seed);
    let view = env.view(0);
    let faults: Vec<Vec2> = (0..sc.n_faults).map(|i| view.fault_pos(i)).collect();
    let mission = Mission::new(sc.obs_scale(), faults.clone(), sc.zone_rects());
    let fx: Vec<f32> = faults.iter().map(|f| f[0]).collect();
    let fy: Vec<f32> = faults.iter().map(|f| f[1]).collect();
    let mut done_t = vec![f32::INFINITY; sc.n_faults];
    let mut done_by: Vec<Option<u8>> = vec![None; sc.n_faults];
    let uses_groups = policy.info().flags.group_embedding;
    let power = PowerModel::new(&sc.energy);
    let nav = Navigator::new(&sc.zone_rects(), sc.world.size_m);
    let (h, vmax, emax) = (sc.world.altitude_m, sc.uav.v_max_mps, sc.uav.e_max_j);
    let horizon = sc.episode_s();

    let mut tracks = Vec::with_capacity(sc.n_uavs);
    for i in 0..sc.n_uavs {
        let port = cfg.base_port + i as u16;
        let bind: SocketAddr = ([127, 0, 0, 1], port).into();
        let mut link = Link::udpin(bind, BRIDGE_SYSTEM_ID, BRIDGE_COMPONENT_ID)
            .map_err(|err| BridgeError::Bind { port, err })?;
        if let Some(k) = cfg.signing_key {
            link = link.with_signing(k, i as u8);
        }
        tracks.push(Track {
            sys: (i + 1) as u8,
            link,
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
        });
    }
    let say = |msg: String| {
        if cfg.verbose {
            eprintln!("swarmpilot-bridge: {msg}");
        }
    };

    let started = Instant::now();
    let tick = Duration::from_secs_f64(1.0 / cfg.rate_hz.max(1e-3));
    let mut next_tick = started;
    let mut groups: Option<Grouping> = None;
    let mut grouping_source: Option<&'static str> = None;
    let mut grouping_error: Option<String> = None;
    let mut t0_ms: Option<u32> = None;
    let mut mission_time_s = 0.0f32;
    let mut send_home: Option<&'static str> = None;
    let mut control_ticks = 0u64;
    let mut setpoints = 0u64;
    let mut actor_ns = 0u128;
    let mut scratch = Scratch::new();
    let mut rx: Vec<Received> = Vec::new();
    let mut obs = [0.0f32; OBS_DIM];

    let complete = loop {
        let now = Instant::now();
        // 1. Telemetry.
        let mut new_pos = false;
        for tr in &mut tracks {
            rx.clear();
            tr.link.poll(&mut rx);
            let _ = tr.link.take_undecodable();
            for m in &rx {
                if m.header.system_id != u32::from(tr.sys) {
                    tr.link.count_foreign();
                    continue;
                }
                tr.heard = Some(now);
                match &m.msg {
                    MavMessage::HEARTBEAT(hb) if hb.mavtype != MavType::MAV_TYPE_GCS => {
                        tr.armed = hb
                            .base_mode
                            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                        tr.custom_mode = hb.custom_mode;
                        tr.autopilot = match hb.autopilot {
                            MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
                            _ => Autopilot::Ardupilot,
                        };
                    }
                    MavMessage::LOCAL_POSITION_NED(p) => {
                        tr.pos = [p.y, p.x];
                        tr.vel = [p.vy, p.vx];
                        tr.alt = -p.z;
                        tr.time_ms = p.time_boot_ms;
                        tr.have_pos = true;
                        tr.home.get_or_insert(tr.pos);
                        new_pos = true;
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
                        say(format!("vehicle {}: {text}", tr.sys));
                    }
                    MavMessage::COMMAND_ACK(_) | MavMessage::GLOBAL_POSITION_INT(_) => {}
                    MavMessage::ATTITUDE(_) | MavMessage::HEARTBEAT(_) => {}
                    _ => tr.link.count_unhandled(),
                }
            }
            // Lost and found.
            let silent = tr
                .heard
                .is_none_or(|t| now.duration_since(t) > cfg.lost_after);
            if tr.heard.is_some() && silent && !tr.lost && tr.phase != Phase::Landed {
                tr.lost = true;
                tr.lost_events += 1;
                say(format!("vehicle {} lost", tr.sys));
            } else if tr.lost && !silent {
                tr.lost = false;
                tr.rejoins += 1;
                tr.last_cmd = None;
                say(format!("vehicle {} rejoined", tr.sys));
            }
        }

        // 2. The bridge's view of the inspections, from the positions.
        if new_pos {
            let t_now_ms = tracks
                .iter()
                .filter(|t| t.have_pos)
                .map(|t| t.time_ms)
                .max();
            let t_end = match (t0_ms, t_now_ms) {
                (Some(t0), Some(t)) => t.saturating_sub(t0) as f32 / 1000.0,
                _ => 0.0,
            };
            let ux: Vec<f32> = tracks.iter().map(|t| t.pos[0]).collect();
            let uy: Vec<f32> = tracks.iter().map(|t| t.pos[1]).collect();
            let active: Vec<bool> = tracks
                .iter()
                .map(|t| {
                    t.have_pos
                        && !t.lost
                        && (t.alt - h).abs() <= ALTITUDE_TOLERANCE_M
                        && t.energy_frac(emax) > 0.0
                })
                .collect();
            let mut workload: Vec<f32> = tracks.iter().map(|t| t.workload).collect();
            let mut newly = Vec::new();
            assign_inspections(
                sc,
                &ux,
                &uy,
                &active,
                &mut workload,
                &fx,
                &fy,
                &mut done_t,
                t_end,
                |f, j| newly.push((f, j)),
            );
            for (tr, w) in tracks.iter_mut().zip(workload) {
                tr.workload = w;
            }
            for (f, j) in newly {
                done_by[f] = Some(tracks[j].sys);
                say(format!("fault {f} inspected by vehicle {}", tracks[j].sys));
            }
            if let (Some(t0), Some(t)) = (t0_ms, t_now_ms) {
                mission_time_s = t.saturating_sub(t0) as f32 / 1000.0;
            }
        }

        // 3. Phases.
        for tr in &mut tracks {
            if tr.lost || tr.heard.is_none() {
                continue;
            }
            let before = tr.phase;
            let due = tr.due(now, cfg.retry);
            match tr.phase {
                Phase::Waiting => {
                    tr.command(
                        now,
                        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                        [32.0, POSITION_INTERVAL_US, 0.0, 0.0, 0.0, 0.0, 0.0],
                    );
                    tr.phase = Phase::SetGuided;
                    tr.last_cmd = None;
                }
                Phase::SetGuided => {
                    if tr.mode() == Some(FlightMode::Guided) {
                        tr.phase = Phase::Arm;
                        tr.last_cmd = None;
                    } else if due {
                        tr.set_mode(now, FlightMode::Guided);
                    }
                }
                Phase::Arm => {
                    if tr.armed {
                        tr.phase = Phase::Takeoff;
                        tr.last_cmd = None;
                    } else if due {
                        tr.command(
                            now,
                            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                        );
                    }
                }
                Phase::Takeoff => {
                    if tr.alt > 0.3 {
                        tr.phase = Phase::Climbing;
                    } else if !tr.armed {
                        tr.phase = Phase::Arm; // auto-disarmed: arm again
                    } else if due {
                        tr.command(
                            now,
                            MavCmd::MAV_CMD_NAV_TAKEOFF,
                            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, h],
                        );
                    }
                }
                Phase::Climbing => {
                    if (tr.alt - h).abs() <= crate::sitl::TAKEOFF_DONE_M {
                        tr.phase = if groups.is_some() {
                            Phase::Flying
                        } else {
                            Phase::Ready
                        };
                    }
                }
                Phase::Ready => {}
                Phase::Flying => {
                    if !tr.armed && tr.alt <= 0.05 {
                        tr.phase = Phase::Landed; // its own failsafe landed it
                    } else if let Some(reason) = send_home {
                        tr.return_reason = Some(reason);
                        tr.phase = Phase::Returning;
                        tr.last_cmd = None;
                    } else {
                        // Energy for the way home and the descent, with margin.
                        let (d, _) = nav.route(tr.pos, tr.home.unwrap_or(tr.pos));
                        let need = d / vmax * power.power(vmax)
                            + tr.alt / RESERVE_DESCENT_MPS * power.power(0.0);
                        let left = tr.energy_frac(emax) * emax;
                        if left <= cfg.reserve_factor * need {
                            tr.return_reason = Some("low_energy");
                            tr.phase = Phase::Returning;
                            tr.last_cmd = None;
                        } else if tr.mode() != Some(FlightMode::Guided) && due {
                            // Rejoined after a failsafe: take it back.
                            tr.set_mode(now, FlightMode::Guided);
                        }
                    }
                }
                Phase::Returning => {
                    if !tr.armed && tr.alt <= 0.05 {
                        tr.phase = Phase::Landed;
                    } else if !matches!(
                        tr.mode(),
                        Some(FlightMode::ReturnToLaunch | FlightMode::Land)
                    ) && due
                    {
                        tr.command(now, MavCmd::MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0; 7]);
                    }
                }
                Phase::Landed => {}
            }
            if tr.phase != before {
                say(format!(
                    "vehicle {}: {:?} -> {:?}",
                    tr.sys, before, tr.phase
                ));
            }
        }

        // 4. Mission start: every vehicle still heard is at altitude.
        let live: Vec<&Track> = tracks
            .iter()
            .filter(|t| !t.lost && t.heard.is_some())
            .collect();
        if groups.is_none() && !live.is_empty() && live.iter().all(|t| t.phase == Phase::Ready) {
            let positions: Vec<Vec2> = tracks.iter().map(|t| t.pos).collect();
            let g = if uses_groups {
                let g = mission_grouping(
                    grouper,
                    sc,
                    &faults,
                    &positions,
                    policy.groups(),
                    policy.numbering(),
                );
                let outcome = grouper.last_outcome();
                grouping_source = Some(outcome.source.name());
                grouping_error = outcome.error;
                g.unwrap_or_else(|| Grouping::single(tracks.len()))
            } else {
                grouping_source = Some("single");
                Grouping::single(tracks.len())
            };
            say(format!("mission start, groups {:?}", g.labels()));
            groups = Some(g);
            for tr in &mut tracks {
                if tr.phase == Phase::Ready {
                    tr.phase = Phase::Flying;
                }
            }
        }
        if groups.is_some() && send_home.is_none() {
            if done_t.iter().all(|t| t.is_finite()) {
                send_home = Some("mission_done");
            } else if mission_time_s >= horizon {
                send_home = Some("horizon");
            }
        }

        // 5. Control tick.
        if now >= next_tick {
            next_tick += tick;
            if next_tick < now {
                next_tick = now + tick;
            }
            control_ticks += 1;
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            });
            for tr in &mut tracks {
                if tr.link.peer().is_some() {
                    tr.link.send(&hb);
                }
            }
            if let Some(g) = &groups {
                let states: Vec<VehicleState> = tracks
                    .iter()
                    .map(|t| VehicleState {
                        pos: t.pos,
                        vel: t.vel,
                        energy_frac: t.energy_frac(emax),
                        flying: !t.lost && t.phase == Phase::Flying,
                    })
                    .collect();
                let inspected: Vec<bool> = done_t.iter().map(|t| t.is_finite()).collect();
                // The vehicle clock this tick acts on; mission time 0 is the
                // first tick's. Every setpoint carries it.
                let tick_ms = tracks
                    .iter()
                    .filter(|t| t.have_pos)
                    .map(|t| t.time_ms)
                    .max()
                    .unwrap_or(0);
                t0_ms.get_or_insert(tick_ms);
                for (i, tr) in tracks.iter_mut().enumerate() {
                    if tr.lost || tr.phase != Phase::Flying || tr.mode() != Some(FlightMode::Guided)
                    {
                        continue;
                    }
                    if mission.observe(i, &states, &inspected, &mut obs).is_none() {
                        continue;
                    }
                    let t_act = Instant::now();
                    let a = policy.act(&obs, g.label(i), &mut scratch);
                    actor_ns += t_act.elapsed().as_nanos();
                    let (theta, v) = heading_and_speed(a[0], a[1], vmax);
                    let (sin, cos) = (theta.sin(), theta.cos());
                    tr.link.send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
                        SET_POSITION_TARGET_LOCAL_NED_DATA {
                            time_boot_ms: tr.time_ms,
                            vx: v * sin,
                            vy: v * cos,
                            vz: 0.0,
                            type_mask: PositionTargetTypemask::from_bits_truncate(
                                VELOCITY_TYPE_MASK,
                            ),
                            target_system: tr.sys,
                            target_component: 1,
                            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                            ..Default::default()
                        },
                    ));
                    setpoints += 1;
                }
            }
        }

        // 6. The end.
        let heard_any = tracks.iter().any(|t| t.heard.is_some());
        if !heard_any && now.duration_since(started) > cfg.connect_timeout {
            return Err(BridgeError::NoVehicles(
                cfg.base_port,
                u32::from(cfg.base_port) + sc.n_uavs as u32 - 1,
            ));
        }
        let all_settled = heard_any
            && groups.is_some()
            && tracks
                .iter()
                .all(|t| t.phase == Phase::Landed || t.lost || t.heard.is_none());
        if all_settled {
            break true;
        }
        if stop.load(Ordering::SeqCst) || now.duration_since(started) > cfg.max_wall {
            break false;
        }
        let wait = next_tick
            .saturating_duration_since(Instant::now())
            .min(Duration::from_millis(1));
        std::thread::sleep(wait);
    };

    let o = fault_outcome(&faults, &done_t, &done_by, horizon);
    let report = BridgeReport {
        scenario: sc.name.clone(),
        seed,
        blob_crc32: policy.info().crc32,
        complete,
        mission_time_s,
        n_faults: faults.len(),
        inspected: o.inspected,
        coverage_rate: o.coverage_rate,
        mean_inspection_delay_s: o.mean_inspection_delay_s,
        horizon_s: o.horizon_s,
        energy_j: tracks.iter().filter_map(|t| t.energy_used_j).sum(),
        grouping_source,
        grouping_error,
        control_ticks,
        setpoints,
        actor_us: if setpoints > 0 {
            actor_ns as f64 / setpoints as f64 / 1000.0
        } else {
            0.0
        },
        faults: o.faults,
        vehicles: tracks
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
                group: groups.as_ref().map_or(0, |g| g.label(i)),
                link: t.link.stats(),
            })
            .collect(),
    };
    if let Some(p) = &cfg.report {
        write_json_atomic(p, &report).map_err(BridgeError::Report)?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmpilot_sim::grouping::HeuristicGrouper;

    #[test]
    fn mission_grouping_sees_the_telemetry_positions() {
        let sc = Scenario::load("5x12").unwrap();
        let mut env = VecEnv::new(&sc, 1, 1).unwrap();
        env.reset(3);
        let v = env.view(0);
        let uavs: Vec<Vec2> = (0..sc.n_uavs).map(|j| v.uav_pos(j)).collect();
        let faults: Vec<Vec2> = (0..sc.n_faults).map(|i| v.fault_pos(i)).collect();
        let g = mission_grouping(&mut HeuristicGrouper, &sc, &faults, &uavs, 3, 0).unwrap();
        assert_eq!(g, HeuristicGrouper::group_points(&uavs, &faults));
        // A policy trained on two groups is flown with at most two, and
        // spatial numbering is applied.
        let two = mission_grouping(&mut HeuristicGrouper, &sc, &faults, &uavs, 2, 1).unwrap();
        assert!(two.n_groups() <= 2);
        let want = HeuristicGrouper::group_points_into(&uavs, &faults, 2).numbered(
            GroupNumbering::Spatial,
            &uavs,
            [50.0, 50.0],
        );
        assert_eq!(two, want);
        // A position in a zone is refused, not grouped.
        let mut bad = uavs.clone();
        bad[0] = sc.zone_rects()[0].nearest_point([0.0, 0.0]);
        bad[0] = [bad[0][0] + 1.0, bad[0][1] + 1.0];
        assert!(mission_grouping(&mut HeuristicGrouper, &sc, &faults, &bad, 4, 0).is_none());
    }

    /// The LLM grouper at mission start, against an OpenAI-compatible
    /// server on 127.0.0.1 that answers one fixed partition.
    #[cfg(feature = "llm")]
    #[test]
    fn llm_grouping_at_mission_start() {
        use std::io::{Read, Write};
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let server = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            let mut req = Vec::new();
            let mut buf = [0u8; 4096];
            // Headers, then the body of Content-Length bytes.
            loop {
                let n = s.read(&mut buf).unwrap();
                req.extend_from_slice(&buf[..n]);
                let text = String::from_utf8_lossy(&req);
                if let Some(h) = text.find("\r\n\r\n") {
                    let len = text[..h]
                        .lines()
                        .find_map(|l| {
                            l.to_ascii_lowercase()
                                .strip_prefix("content-length:")
                                .map(|v| v.trim().parse::<usize>().unwrap())
                        })
                        .unwrap_or(0);
                    if req.len() >= h + 4 + len || n == 0 {
                        break;
                    }
                }
            }
            let content = r#"{\"groups\": [[0, 2], [1]]}"#;
            let body = format!(
                r#"{{"choices":[{{"message":{{"role":"assistant","content":"{content}"}}}}]}}"#
            );
            write!(
                s,
                "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            )
            .unwrap();
        });
        let cfg = swarmpilot_llm::LlmConfig {
            base_url: format!("http://{addr}/v1"),
            api_key_env: String::new(),
            timeout_s: 5.0,
            ..Default::default()
        };
        let mut g = swarmpilot_llm::LlmGrouper::new(cfg).unwrap();
        let sc = Scenario::load("3x8").unwrap();
        let mut env = VecEnv::new(&sc, 1, 1).unwrap();
        env.reset(0);
        let v = env.view(0);
        let uavs: Vec<Vec2> = (0..3).map(|j| v.uav_pos(j)).collect();
        let faults: Vec<Vec2> = (0..8).map(|i| v.fault_pos(i)).collect();
        let grouping = mission_grouping(&mut g, &sc, &faults, &uavs, 4, 0).unwrap();
        server.join().unwrap();
        assert_eq!(grouping.groups(), vec![vec![0, 2], vec![1]]);
        assert_eq!(g.last_outcome().source.name(), "llm");
    }
}
