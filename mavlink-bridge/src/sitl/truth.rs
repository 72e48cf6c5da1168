//! The SITL's ground truth: the report of what really happened.

use super::*;

impl Sitl {
    /// The mission has started, and every vehicle that flew is back on the
    /// ground disarmed (or dead).
    pub fn done(&self) -> bool {
        self.mission_start_t.is_some()
            && self.vehicles.iter().any(|v| v.flew)
            && self.vehicles.iter().all(|v| v.killed || !v.armed)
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
            collision_events: self.collision_log.clone(),
            zone_blocks: self.vehicles.iter().map(|v| v.zone_blocks).sum(),
            fence_breaches: self.vehicles.iter().map(|v| v.fence_breaches_total).sum(),
            faults: o.faults,
            vehicles: self
                .vehicles
                .iter()
                .map(|v| VehicleReport {
                    system_id: v.sys,
                    autopilot: v.autopilot,
                    reboots: v
                        .events
                        .iter()
                        .filter(|e| e.kind == EventKind::Rebooted)
                        .count() as u32,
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
                    fence_items: v.fence_items.len(),
                    fence_enforced: v.fence_enforced(),
                    fence_breaches: v.fence_breaches_total,
                    home: v.home,
                    pos: v.pos,
                    track: v.track.points.clone(),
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
    /// The autopilot it impersonates.
    pub autopilot: Autopilot,
    /// Times it rebooted.
    pub reboots: u32,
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
    /// Vertices of the fence it stores.
    pub fence_items: usize,
    /// Whether its autopilot enforces that fence at the end.
    pub fence_enforced: bool,
    /// Fence breaches over the run.
    pub fence_breaches: u32,
    /// Launch point `[east, north]`.
    pub home: Vec2,
    /// Last position `[east, north]`.
    pub pos: Vec2,
    /// Where it flew: `[t, east, north]` (simulated s, m), one point per
    /// second while it moved (downsampled past 2048 points).
    pub track: Vec<[f32; 3]>,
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
    /// Each collision event.
    pub collision_events: Vec<super::CollisionEvent>,
    /// Blocked zone entries over all vehicles.
    pub zone_blocks: u32,
    /// Fence breaches over all vehicles.
    pub fence_breaches: u32,
    /// Per fault.
    pub faults: Vec<FaultReport>,
    /// Per vehicle.
    pub vehicles: Vec<VehicleReport>,
}
