//! The simulated vehicle: its settings, state and failsafe events.

use super::*;

/// A fence upload in progress on a vehicle: the count announced, the items
/// received, the one asked for and when.
#[derive(Clone, Debug)]
pub(super) struct Upload {
    pub(super) items: Vec<FenceItem>,
    pub(super) count: u16,
    pub(super) asked_t: f32,
    pub(super) asks: u32,
}

/// A uniform number in `[-1, 1]` from a splitmix64 state.
pub(super) fn uniform(state: &mut u64) -> f32 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    ((z >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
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
    /// Vehicle `sys` reboots at time `at_s`: it is put down where it is,
    /// disarmed, silent for [`REBOOT_S`], then boots again with a new boot
    /// time, a new EKF origin and home where it stands, its streams at
    /// their defaults and its pre-arm checks failing for `boot_s`.
    Reboot {
        /// System id.
        sys: u8,
        /// Mission time (s).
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
    /// A mixed fleet: vehicle `j` (system `j + 1`) impersonates
    /// `fleet[j % fleet.len()]`; empty, every vehicle is `autopilot`.
    pub fleet: Vec<Autopilot>,
    /// The vehicles have been up this long when the SITL starts (s): with
    /// `uptime_s >= boot_s` their boot timers have elapsed and their
    /// streams flow at the defaults, as when a companion computer's bridge
    /// starts long after the autopilots.
    pub uptime_s: f32,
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
            fleet: Vec::new(),
            uptime_s: 0.0,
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
    /// The autopilot vehicle `j` (system `j + 1`) impersonates.
    pub fn autopilot_of(&self, j: usize) -> Autopilot {
        if self.fleet.is_empty() {
            self.autopilot
        } else {
            self.fleet[j % self.fleet.len()]
        }
    }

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
    /// Rebooted by an injection (back on the ground, disarmed).
    Rebooted,
    /// The fence was breached (see the module documentation, "Geofence").
    FenceBreach,
}

/// What a velocity or position target asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum Target {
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
    /// The autopilot it impersonates.
    pub autopilot: Autopilot,
    /// Simulated time of its (last) boot (s; negative: booted before the
    /// SITL started). Its `time_boot_ms` counts from here.
    pub boot_t: f32,
    /// Propulsion energy spent before its last boot (J): BATTERY_STATUS
    /// counts consumption since boot, as autopilots do.
    pub energy_at_boot_j: f32,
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
    /// Where it flew (simulated time, downsampled).
    pub track: crate::report::Track,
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
    pub(super) noise: u64,
    /// Arrival time of its last setpoint (any mode).
    pub(super) last_setpoint_t: f32,
    pub(super) takeoff_to: Option<f32>,
    pub(super) hold_alt: f32,
    pub(super) target: Option<Target>,
    pub(super) last_target_t: f32,
    pub(super) target_timed_out: bool,
    pub(super) gcs_heard_t: Option<f32>,
    pub(super) gcs_lost: bool,
    pub(super) exhausted: bool,
    pub(super) ground_since_t: f32,
    pub(super) last_zone_text_t: f32,
    /// The fence it stores (kept across reboots, as autopilots keep it in
    /// their parameter storage).
    pub fence_items: Vec<FenceItem>,
    /// `fence_items` as polygons in the mission frame.
    pub(super) fence: Vec<Polygon>,
    /// A fence upload in progress.
    pub(super) upload: Option<Upload>,
    /// ArduCopter FENCE_ENABLE.
    pub fence_enable: bool,
    /// ArduCopter FENCE_TYPE (bit 4: polygons).
    pub fence_type: u8,
    /// ArduCopter FENCE_ACTION.
    pub fence_action: f32,
    /// PX4 GF_ACTION.
    pub gf_action: i32,
    /// Fence breaches since boot (FENCE_STATUS's count).
    pub fence_breaches: u32,
    /// Fence breaches over the whole run (the truth).
    pub fence_breaches_total: u32,
    /// The last step's move breached the fence.
    pub(super) in_breach: bool,
    /// Held by a fence breach: ArduCopter reports Brake (mode 17).
    pub(super) braking: bool,
    /// When FENCE_STATUS is next due (ArduCopter, fence enabled).
    pub(super) next_fence_status_t: f32,
    pub(super) intervals_us: [i64; STREAMS.len()],
    pub(super) next_due_t: [f32; STREAMS.len()],
    pub(super) outbox: Vec<Out>,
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
    pub(super) fn new(sys: u8, pos: Vec2, seed: u64, cfg: &SitlConfig) -> Self {
        let autopilot = cfg.autopilot_of(usize::from(sys) - 1);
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
            autopilot,
            boot_t: -cfg.uptime_s,
            energy_at_boot_j: 0.0,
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
            track: crate::report::Track::default(),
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
            fence_items: Vec::new(),
            fence: Vec::new(),
            upload: None,
            fence_enable: false,
            fence_type: 7,
            fence_action: 1.0,
            gf_action: 2,
            fence_breaches: 0,
            fence_breaches_total: 0,
            in_breach: false,
            braking: false,
            next_fence_status_t: 0.0,
            intervals_us: STREAMS.map(|(_, us)| us),
            next_due_t: [0.0; STREAMS.len()],
            outbox: Vec::new(),
        }
    }

    /// In the air (not on the ground, not dead).
    pub fn airborne(&self) -> bool {
        self.alt > 0.0 && !self.killed
    }

    /// Rebooting at time `t`: silent and inert until its new boot time.
    pub fn rebooting(&self, t: f32) -> bool {
        t < self.boot_t
    }

    /// Its clock at simulated time `t` (ms since its boot).
    pub fn time_boot_ms(&self, t: f32) -> u32 {
        (f64::from(t - self.boot_t).max(0.0) * 1000.0).round() as u32
    }

    /// The reboot of an injection at time `t`: down where it is (a forced
    /// landing), disarmed, in its boot mode, silent for [`REBOOT_S`]; then
    /// a new boot: its clock from zero, EKF origin and home where it
    /// stands, streams at their defaults, no ground station heard yet.
    /// Parameters (failsafe timeouts, SYSID_MYGCS) persist, as they do in
    /// an autopilot's storage.
    pub(super) fn reboot(&mut self, t: f32, strict: bool) {
        self.alt = 0.0;
        self.vel = [0.0; 2];
        self.climb = 0.0;
        self.armed = false;
        self.mode = FlightMode::Manual;
        self.takeoff_to = None;
        self.hold_alt = 0.0;
        self.target = None;
        self.target_timed_out = false;
        self.gcs_heard_t = None;
        self.gcs_lost = false;
        self.last_setpoint_t = f32::NEG_INFINITY;
        self.ground_since_t = t + REBOOT_S;
        self.boot_t = t + REBOOT_S;
        self.energy_at_boot_j = self.energy_used_j;
        if strict {
            self.origin = self.pos;
        }
        self.home = self.pos;
        self.intervals_us = STREAMS.map(|(_, us)| us);
        self.next_due_t = [self.boot_t; STREAMS.len()];
        self.outbox.clear();
        // The fence and its parameters stay (stored); an upload in flight
        // and the breach count since boot do not.
        self.upload = None;
        self.fence_breaches = 0;
        self.in_breach = false;
        self.braking = false;
        self.event(t, EventKind::Rebooted);
    }

    /// Whether setpoints stream as PX4's OFFBOARD needs at time `t`.
    pub fn streaming(&self, t: f32) -> bool {
        t - self.last_setpoint_t <= OFFBOARD_STREAM_S + 1e-4
    }

    /// Its altitude as its estimator reports it at `time_boot_ms`: truth
    /// plus bias plus noise of `amplitude` (on the ground: 0, as after a
    /// baro calibration at boot).
    pub(super) fn alt_estimate(&self, time_boot_ms: u32, amplitude: f32) -> f32 {
        if self.alt <= 0.0 {
            return 0.0;
        }
        let mut state = self.noise ^ u64::from(time_boot_ms).wrapping_mul(0x2545_f491_4f6c_dd1d);
        (self.alt + self.alt_bias + uniform(&mut state) * amplitude).max(0.0)
    }

    pub(super) fn text(&mut self, severity: MavSeverity, text: &str) {
        self.outbox
            .push(Out::Msg(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: text.into(),
                ..Default::default()
            })));
    }

    /// A failsafe fires: the current target is dropped, the vehicle holds
    /// its altitude, the event is recorded and announced.
    pub(super) fn failsafe(&mut self, t: f32, kind: EventKind, severity: MavSeverity, text: &str) {
        self.target = None;
        self.hold_alt = self.alt;
        self.event(t, kind);
        self.text(severity, text);
    }

    /// Whether its autopilot enforces its fence now: a fence stored and,
    /// ArduCopter, FENCE_ENABLE with the polygon bit of FENCE_TYPE; PX4, a
    /// GF_ACTION other than none.
    pub fn fence_enforced(&self) -> bool {
        !self.fence.is_empty()
            && match self.autopilot {
                Autopilot::Ardupilot => self.fence_enable && self.fence_type & 4 != 0,
                Autopilot::Px4 => self.gf_action != 0,
            }
    }

    /// The action its fence parameters ask for (`None`: one not imitated,
    /// which is then flown as Hold).
    pub fn fence_action(&self) -> Option<FenceAction> {
        match self.autopilot {
            Autopilot::Ardupilot => FenceAction::of_ardupilot(self.fence_action),
            Autopilot::Px4 => FenceAction::of_px4(self.gf_action),
        }
    }

    pub(super) fn event(&mut self, t: f32, kind: EventKind) {
        self.events.push(Event { t_s: t, kind });
    }

    pub(super) fn ack(&mut self, command: MavCmd, result: MavResult) {
        self.outbox
            .push(Out::Msg(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command,
                result,
                ..Default::default()
            })));
    }
}
