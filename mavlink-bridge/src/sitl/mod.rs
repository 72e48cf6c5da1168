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
//! - **Boot and reboot.** Each vehicle has its own clock (`time_boot_ms`
//!   from its own boot). With [`SitlConfig::uptime_s`] the vehicles have
//!   been up that long when the SITL starts (boot timers elapsed, default
//!   streams flowing), as when a companion computer starts after the
//!   autopilots. An [`Injection::Reboot`] puts a vehicle down where it is,
//!   disarmed and silent for [`REBOOT_S`]; it then boots again: clock from
//!   zero, boot timer running, EKF origin and home where it stands,
//!   streams at their defaults, BATTERY_STATUS's consumption counted anew.
//! - **Mixed fleets.** [`SitlConfig::fleet`] gives each vehicle its own
//!   autopilot (its heartbeat, mode numbers, parameters and semantics).
//!
//! - **Geofence** (`MAV_MISSION_TYPE_FENCE`, [`crate::fence`]). Both
//!   take a fence through the mission protocol: MISSION_COUNT, then the
//!   vehicle asks for each item with MISSION_REQUEST_INT (again after
//!   [`UPLOAD_ASK_AGAIN_S`] without an answer; after [`UPLOAD_MAX_ASKS`]
//!   it gives up with MISSION_ACK OPERATION_CANCELLED), validates the
//!   polygon vertices (command, frame, `param1` vertex counts: INVALID_*
//!   / UNSUPPORTED_FRAME otherwise; more than
//!   [`crate::fence::MAX_FENCE_ITEMS`]: NO_SPACE) and ends with
//!   MISSION_ACK ACCEPTED; MISSION_REQUEST_LIST / MISSION_REQUEST_INT read
//!   it back, MISSION_CLEAR_ALL clears it. The fence is kept across a
//!   reboot, as both keep it in storage. It is enforced, as each autopilot
//!   enables it: ArduCopter with `FENCE_ENABLE` 1 and the polygon bit (4)
//!   of `FENCE_TYPE` (defaults 0 and 7), PX4 whenever `GF_ACTION` is not 0
//!   (default 2, Hold). In guided flight, a move that would cross the
//!   fence is a breach (PX4's predictive check; ArduCopter notices it just
//!   across, here one tick earlier, so the zone is never entered):
//!   STATUSTEXT ("Fence Breached" / "Geofence violation: …"), ArduCopter's
//!   FENCE_STATUS at once (and at 1 Hz while enabled), and the action:
//!   hold (PX4 AUTO.LOITER; ArduCopter Brake, mode 17) or RTL, the move not
//!   made; report only, the move made. Both refuse to arm outside it.
//!   Not imitated: altitude and circle fences, inclusion groups, FENCE_MARGIN,
//!   the breach's own re-arming rules after a mode change (a breach is
//!   checked again in every guided step).
//!
//! Not imitated: RC, missions (MISSION_COUNT for a mission or rally list is
//! answered UNSUPPORTED), the climb of RTL, wind, the attitude loop, EKF
//! resets, PX4's arming in OFFBOARD from a stick input.

use crate::fence::{breaches, FenceAction, FenceItem, Polygon};
pub use crate::geo::Anchor;
use crate::link::{Link, RawFrame, Received};
use crate::modes::{Autopilot, FlightMode};
use mavlink::dialects::common::*;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use swarmpilot_runtime::{Rect, Vec2};
use swarmpilot_sim::navigation::Navigator;
use swarmpilot_sim::physics::{assign_inspections, PowerModel};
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
/// How long a rebooting vehicle is silent before it boots again (s).
pub const REBOOT_S: f32 = 2.0;
/// Our component id (MAV_COMP_ID_AUTOPILOT1).
pub const COMPONENT_ID: u8 = 1;
/// `param2` of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air.
pub const FORCE_DISARM_MAGIC: f32 = 21196.0;

/// One collision event of the truth: when, which pair, in which modes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CollisionEvent {
    /// Simulated time (s).
    pub t_s: f32,
    /// The two system ids.
    pub systems: [u8; 2],
    /// Their flight modes then.
    pub modes: [FlightMode; 2],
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
    collision_log: Vec<CollisionEvent>,
    /// Which of `cfg.injections` have fired (the reboots: once each).
    fired: Vec<bool>,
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
        let n_injections = cfg.injections.len();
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
            collision_log: Vec::new(),
            fired: vec![false; n_injections],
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

    /// Vehicle `i`'s clock (`time_boot_ms`).
    fn time_boot_ms(&self, i: usize) -> u32 {
        self.vehicles[i].time_boot_ms(self.t)
    }

    /// Whether vehicle `i` is on the air (not killed, not rebooting, not in
    /// a link outage).
    pub fn link_up(&self, i: usize) -> bool {
        let v = &self.vehicles[i];
        !v.killed
            && !v.rebooting(self.t)
            && !self.cfg.injections.iter().any(|inj| match *inj {
                Injection::Outage { sys, from_s, to_s } => {
                    let m = self.mission_time_s();
                    sys == v.sys && m.is_some_and(|m| m >= from_s && m < to_s)
                }
                Injection::Kill { .. } | Injection::Reboot { .. } => false,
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

    /// Advances the world by one tick of [`TICK_S`] and queues the telemetry
    /// that is due.
    pub fn step(&mut self) {
        let dt = TICK_S;
        let t0 = self.t;
        self.t = t0 + dt;
        let t = self.t;
        // Injections, on mission time.
        self.inject(t);
        let w = World {
            nav: &self.nav,
            zones: &self.zones,
            power: &self.power,
            vmax: self.sc.uav.v_max_mps,
            emax: self.sc.uav.e_max_j,
            size: self.sc.world.size_m,
            strict: self.cfg.strict,
        };
        for v in &mut self.vehicles {
            if v.killed || v.rebooting(t) {
                continue;
            }
            step_vehicle(v, &w, t, dt);
        }
        self.upload_timeouts();
        self.inspect();
        self.count_collision_events();
        self.queue_streams();
    }

    /// The kills and reboots due at time `t` (on mission time).
    fn inject(&mut self, t: f32) {
        let Some(mission) = self.mission_time_s() else {
            return;
        };
        let strict = self.cfg.strict;
        for (k, inj) in self.cfg.injections.iter().enumerate() {
            let (sys, at_s) = match *inj {
                Injection::Kill { sys, at_s } | Injection::Reboot { sys, at_s } => (sys, at_s),
                Injection::Outage { .. } => continue,
            };
            if self.fired[k] || mission < at_s {
                continue;
            }
            let Some(v) = self.vehicles.iter_mut().find(|v| v.sys == sys) else {
                continue;
            };
            self.fired[k] = true;
            if v.killed {
                continue;
            }
            if let Injection::Kill { .. } = inj {
                v.killed = true;
                v.armed = false;
                v.alt = 0.0;
                v.vel = [0.0; 2];
                v.event(t, EventKind::Killed);
            } else {
                v.reboot(t, strict);
            }
        }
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
                    let (ma, mb) = (va.mode, vb.mode);
                    let (sa, sb) = (va.sys, vb.sys);
                    self.collision_log.push(CollisionEvent {
                        t_s: self.t,
                        systems: [sa, sb],
                        modes: [ma, mb],
                    });
                }
                self.contact[k] = near;
            }
        }
    }
}

mod dynamics;
mod geofence;
mod protocol;
mod run;
mod telemetry;
mod truth;
mod vehicle;

use dynamics::{step_vehicle, World};
pub use geofence::{FENCE_STATUS_PERIOD_S, UPLOAD_ASK_AGAIN_S, UPLOAD_MAX_ASKS};
pub use protocol::{params_of, Handled, PARAMS, PX4_PARAMS};
pub use run::{run, RunOptions};
pub use telemetry::STREAMS;
pub use truth::{SitlReport, VehicleReport};
use vehicle::Target;
pub use vehicle::{Event, EventKind, Injection, Out, SitlConfig, Vehicle};

#[cfg(test)]
mod tests;
