//! One vehicle as the bridge tracks it: its telemetry, what it was asked
//! for and last sent, and the phase it is in. [`super::Bridge`] owns one
//! per system id and drives it; everything here reads or updates that one
//! vehicle only.

use super::fence;
use super::{AIRBORNE_M, POSITION_INTERVAL_US, REPORT_HISTORY, REPORT_HOLD_MS, STATUS_INTERVAL_US};
use crate::bridge::types::Phase;
use crate::geo::Anchor;
use crate::modes::{Autopilot, FlightMode};
use mavlink::dialects::common::*;
use std::time::Duration;
use swarmpilot_runtime::policy::State;
use swarmpilot_runtime::Vec2;
/// What a vehicle is asked for while preparing, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Want {
    /// LOCAL_POSITION_NED at [`POSITION_INTERVAL_US`] (required).
    Position,
    /// Its EKF origin, GPS_GLOBAL_ORIGIN (required).
    Origin,
    /// BATTERY_STATUS (energy; optional: without it, SYS_STATUS's
    /// percentage or full).
    Battery,
    /// EXTENDED_SYS_STATE (the landed state; optional).
    LandedState,
    /// HOME_POSITION (where it returns to; optional: without it, where the
    /// bridge first saw it).
    Home,
}

impl Want {
    pub(super) const ALL: [Want; 5] = [
        Want::Position,
        Want::Origin,
        Want::Battery,
        Want::LandedState,
        Want::Home,
    ];

    /// What it is, for a report's reason.
    pub(super) fn name(self) -> &'static str {
        match self {
            Want::Position => "its position (LOCAL_POSITION_NED)",
            Want::Origin => "its EKF origin (GPS_GLOBAL_ORIGIN)",
            Want::Battery => "its battery (BATTERY_STATUS)",
            Want::LandedState => "its landed state (EXTENDED_SYS_STATE)",
            Want::Home => "its home (HOME_POSITION)",
        }
    }

    pub(super) fn required(self) -> bool {
        matches!(self, Want::Position | Want::Origin)
    }

    pub(super) fn request(self) -> (MavCmd, [f32; 7]) {
        let interval = |id: f32, us: f32| {
            (
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id, us, 0.0, 0.0, 0.0, 0.0, 0.0],
            )
        };
        match self {
            Want::Position => interval(32.0, POSITION_INTERVAL_US),
            Want::Origin => (
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [49.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
            Want::Battery => interval(147.0, STATUS_INTERVAL_US),
            Want::LandedState => interval(245.0, STATUS_INTERVAL_US),
            Want::Home => (
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            ),
        }
    }
}

/// One position report of a vehicle, in the mission frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Report {
    /// Its clock (`time_boot_ms`).
    pub ms: u32,
    /// Position (m).
    pub pos: Vec2,
    /// Velocity (m/s).
    pub vel: Vec2,
    /// Altitude as it reports it (m).
    pub alt: f32,
}

/// The command a vehicle was last sent, awaiting or answered.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Pending {
    pub(super) cmd: MavCmd,
    pub(super) params: [f32; 7],
    /// MAVLink's `confirmation`: retransmissions of this command.
    pub(super) confirmation: u8,
    /// No COMMAND_ACK yet.
    pub(super) awaiting: bool,
    /// The last answer.
    pub(super) result: Option<MavResult>,
}

/// One vehicle as the bridge tracks it: its telemetry and its phase.
#[derive(Clone, Debug)]
pub struct Vehicle {
    /// Its MAVLink system id.
    pub sys: u8,
    /// Where it flew in the mission frame (for the report).
    pub track: crate::report::Track,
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
    /// Its autopilot, from its autopilot's own heartbeat (`None` until
    /// then: no mode or arming command goes out before it is known).
    pub autopilot: Option<Autopilot>,
    /// Times it rebooted (its clock ran back).
    pub reboots: u32,
    /// Times the bridge took it over in the air (a bridge restarted, or a
    /// vehicle found flying).
    pub takeovers: u32,
    /// It has been in the air under this bridge (or a bridge whose state it
    /// resumed).
    pub took_off: bool,
    /// The last command it refused, and how.
    pub last_refusal: Option<String>,
    /// The last STATUSTEXT it sent.
    pub last_statustext: Option<String>,
    /// Energy it spent before its last reboot (J): BATTERY_STATUS counts
    /// from boot.
    pub energy_base_j: f32,
    /// Its clock plus this is mission time (ms); set at the mission start,
    /// or when it joins the mission later (late, rebooted).
    pub clock_offset_ms: Option<i64>,
    /// Its last position reports, oldest first (at most
    /// [`REPORT_HISTORY`]).
    pub hist: std::collections::VecDeque<Report>,
    /// Motors armed, from its heartbeat.
    pub armed: bool,
    /// Its custom mode, from its heartbeat.
    pub custom_mode: u32,
    /// Its local origin in the mission frame, from GPS_GLOBAL_ORIGIN.
    pub origin: Option<Vec2>,
    /// Its origin's altitude AMSL (m).
    pub origin_amsl_m: Option<f32>,
    /// A position in the mission frame is known (origin and a
    /// LOCAL_POSITION_NED).
    pub have_pos: bool,
    /// `[east, north]`-like mission-frame position `[x, y]` (m).
    pub pos: Vec2,
    /// Mission-frame velocity (m/s).
    pub vel: Vec2,
    /// Altitude above its origin, as it reports it (m).
    pub alt: f32,
    /// Its clock (`time_boot_ms` of the last position).
    pub time_ms: u32,
    /// Energy spent, from BATTERY_STATUS (J).
    pub energy_used_j: Option<f32>,
    /// Battery left (%).
    pub battery_pct: Option<i8>,
    /// Pre-arm checks, where SYS_STATUS reports them.
    pub prearm_ok: Option<bool>,
    /// Its landed state, from EXTENDED_SYS_STATE.
    pub landed_state: Option<MavLandedState>,
    /// Where it returns to: its autopilot's HOME_POSITION (the first one
    /// heard; a reboot's new home does not replace it), else its first
    /// position.
    pub home: Option<Vec2>,
    /// `home` came from HOME_POSITION or a resumed state file.
    pub home_fixed: bool,
    /// Why it was sent home.
    pub return_reason: Option<&'static str>,
    /// Commands retransmitted for want of an ACK.
    pub retransmissions: u32,
    /// Commands answered with anything but ACCEPTED or IN_PROGRESS.
    pub refusals: u32,
    /// Since when setpoints stream to it without a pause (its clock,
    /// `time_boot_ms`).
    pub streaming_since_ms: Option<u32>,
    pub(super) workload: f32,
    pub(super) pending: Option<Pending>,
    pub(super) next_send: Duration,
    pub(super) backoff_retries: u32,
    pub(super) wants: [bool; Want::ALL.len()],
    /// The velocity setpoint it streams (mission frame, m/s).
    pub(super) setpoint: Vec2,
    /// Its clock when it entered its phase.
    pub(super) phase_since_ms: u32,
    pub(super) local: Option<LOCAL_POSITION_NED_DATA>,
    /// Its geofence transaction and breaches.
    pub fence: fence::FenceLink,
    /// Fence breaches already acted on.
    pub(super) breaches_handled: u32,
    /// Fence traffic to send at the next tick (items asked for).
    pub(super) fence_out: Vec<MavMessage>,
    /// A recurrent policy's memory of this vehicle (the GRU state): reset
    /// at the mission start, carried from tick to tick, kept through a
    /// rejoin, a reboot and a bridge restart (in the state file); a
    /// feed-forward policy never touches it.
    pub memory: State,
}

impl Vehicle {
    pub(super) fn new(sys: u8, fence: fence::FenceLink) -> Self {
        Vehicle {
            memory: State::new(),
            fence,
            breaches_handled: 0,
            fence_out: Vec::new(),
            sys,
            heard: None,
            lost: false,
            lost_events: 0,
            rejoins: 0,
            phase: Phase::Waiting,
            autopilot: None,
            reboots: 0,
            takeovers: 0,
            took_off: false,
            last_refusal: None,
            last_statustext: None,
            energy_base_j: 0.0,
            clock_offset_ms: None,
            hist: std::collections::VecDeque::new(),
            armed: false,
            custom_mode: 0,
            origin: None,
            origin_amsl_m: None,
            have_pos: false,
            track: crate::report::Track::default(),
            pos: [0.0; 2],
            vel: [0.0; 2],
            alt: 0.0,
            time_ms: 0,
            energy_used_j: None,
            battery_pct: None,
            prearm_ok: None,
            landed_state: None,
            home: None,
            home_fixed: false,
            return_reason: None,
            retransmissions: 0,
            refusals: 0,
            workload: 0.0,
            pending: None,
            next_send: Duration::ZERO,
            backoff_retries: 0,
            wants: [false; Want::ALL.len()],
            streaming_since_ms: None,
            setpoint: [0.0; 2],
            phase_since_ms: 0,
            local: None,
        }
    }

    /// Its flight mode, as its heartbeat states it.
    pub fn mode(&self) -> Option<FlightMode> {
        self.autopilot?.mode_of(self.custom_mode)
    }

    /// A PX4 vehicle (by its heartbeat).
    pub fn px4(&self) -> bool {
        self.autopilot == Some(Autopilot::Px4)
    }

    /// Energy spent since the mission's first boot (J), where
    /// BATTERY_STATUS reports it.
    pub fn energy_spent_j(&self) -> Option<f32> {
        self.energy_used_j.map(|u| u + self.energy_base_j)
    }

    /// Remaining energy as a fraction of `e_max`: BATTERY_STATUS's energy
    /// (plus what it spent before a reboot), else its percentage, else
    /// full.
    pub fn energy_frac(&self, e_max: f32) -> f32 {
        match (self.energy_spent_j(), self.battery_pct) {
            (Some(u), _) => (1.0 - u / e_max).clamp(0.0, 1.0),
            (None, Some(p)) => (f32::from(p) / 100.0).clamp(0.0, 1.0),
            _ => 1.0,
        }
    }

    /// May it arm: origin and position known, every required stream
    /// arrived, and pre-arm checks passing where reported.
    pub fn ready_to_arm(&self) -> bool {
        self.fence.ready()
            && self.have_pos
            && Want::ALL
                .iter()
                .zip(&self.wants)
                .all(|(w, &got)| got || !w.required())
            && self.prearm_ok != Some(false)
    }

    /// Whether a vehicle that has flown is down: disarmed, and not in the
    /// air by its landed state.
    pub(super) fn down(&self) -> bool {
        !self.armed && self.landed_state != Some(MavLandedState::MAV_LANDED_STATE_IN_AIR)
    }

    /// In the air by its telemetry: armed and above [`AIRBORNE_M`], or its
    /// landed state says so.
    pub(super) fn in_air(&self) -> bool {
        use MavLandedState::*;
        self.armed
            && (self.alt > AIRBORNE_M
                || matches!(
                    self.landed_state,
                    Some(MAV_LANDED_STATE_IN_AIR | MAV_LANDED_STATE_TAKEOFF)
                ))
    }

    /// Where it was at mission time `m` (ms) by its reports: interpolated
    /// between the two around `m`, moved on by its velocity for at most
    /// [`REPORT_HOLD_MS`] past its last; `None` before its first, or
    /// without a mission clock.
    pub(super) fn report_at(&self, m: i64) -> Option<Report> {
        let off = self.clock_offset_ms?;
        let at = |r: &Report| i64::from(r.ms) + off;
        let k = self.hist.iter().position(|r| at(r) >= m);
        match k {
            Some(0) => (at(&self.hist[0]) == m).then(|| self.hist[0]),
            Some(k) => {
                let (a, b) = (self.hist[k - 1], self.hist[k]);
                let w = (m - at(&a)) as f32 / (at(&b) - at(&a)).max(1) as f32;
                let lerp = |x: f32, y: f32| x + (y - x) * w;
                Some(Report {
                    ms: (m - off).max(0) as u32,
                    pos: [lerp(a.pos[0], b.pos[0]), lerp(a.pos[1], b.pos[1])],
                    vel: b.vel,
                    alt: lerp(a.alt, b.alt),
                })
            }
            None => {
                let a = *self.hist.back()?;
                let dt_ms = m - at(&a);
                (dt_ms <= REPORT_HOLD_MS).then(|| {
                    let dt = dt_ms as f32 / 1000.0;
                    Report {
                        ms: (m - off).max(0) as u32,
                        pos: [a.pos[0] + a.vel[0] * dt, a.pos[1] + a.vel[1] * dt],
                        ..a
                    }
                })
            }
        }
    }

    /// Its clock ran back: it rebooted. Everything it knew of the link is
    /// gone (streams, origin, home as the autopilot set it anew); the
    /// bridge keeps its mission home, the energy it spent, and re-aligns
    /// its mission clock when it reports again.
    pub(super) fn rebooted(&mut self, now: Duration) {
        self.reboots += 1;
        self.energy_base_j += self.energy_used_j.take().unwrap_or(0.0);
        self.origin = None;
        self.origin_amsl_m = None;
        self.have_pos = false;
        self.local = None;
        self.wants = [false; Want::ALL.len()];
        self.prearm_ok = None;
        self.landed_state = None;
        self.armed = false;
        self.streaming_since_ms = None;
        self.clock_offset_ms = None;
        self.hist.clear();
        self.setpoint = [0.0; 2];
        self.fence.rebooted(now);
        self.breaches_handled = 0;
        self.last_statustext = Some("rebooted (its clock ran back)".into());
        if self.phase != Phase::Waiting {
            self.enter(Phase::Preparing, now);
        }
    }

    pub(super) fn due(&self, now: Duration) -> bool {
        now >= self.next_send
    }

    /// A new phase: its first command goes out at once.
    pub(super) fn enter(&mut self, phase: Phase, now: Duration) {
        self.phase = phase;
        self.phase_since_ms = self.time_ms;
        self.pending = None;
        self.next_send = now;
        self.backoff_retries = 0;
    }

    /// Maps the last LOCAL_POSITION_NED into the mission frame (once the
    /// origin is known).
    pub(super) fn locate(&mut self, anchor: &Anchor) {
        let (Some(p), Some(origin)) = (self.local.as_ref(), self.origin) else {
            return;
        };
        let d = anchor.enu_to_mission([f64::from(p.y), f64::from(p.x)]);
        self.pos = [origin[0] + d[0], origin[1] + d[1]];
        self.vel = anchor.enu_to_mission([f64::from(p.vy), f64::from(p.vx)]);
        self.alt = -p.z;
        self.time_ms = p.time_boot_ms;
        self.have_pos = true;
        self.track.record(p.time_boot_ms as f32 / 1000.0, self.pos);
        if self.hist.back().is_none_or(|r| r.ms < p.time_boot_ms) {
            if self.hist.len() == REPORT_HISTORY {
                self.hist.pop_front();
            }
            self.hist.push_back(Report {
                ms: p.time_boot_ms,
                pos: self.pos,
                vel: self.vel,
                alt: self.alt,
            });
        }
        // Where it was first seen, until its HOME_POSITION arrives.
        self.home.get_or_insert(self.pos);
    }
}
