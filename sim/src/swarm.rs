//! A plain snapshot of a swarm and its world: what a grouper, the LLM
//! prompt and its cache key read, and what both the simulator
//! ([`EnvView::swarm`]) and the MAVLink bridge (from telemetry) produce
//! without depending on each other's internals.
//!
//! Coordinates are the mission frame: metres from the area's south-west
//! corner, `x` east, `y` north.

use crate::env::EnvView;
use crate::scenario::{Wall, Zone};
use crate::Scenario;
use swarmpilot_runtime::Vec2;

/// One UAV in a [`Swarm`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UavSnapshot {
    /// Position (m).
    pub pos: Vec2,
    /// Velocity (m/s).
    pub vel: Vec2,
    /// Remaining energy as a fraction of full, `[0, 1]`.
    pub energy_frac: f32,
    /// Whether it can still fly (has energy, is not lost).
    pub active: bool,
}

/// The swarm at one moment: its UAVs, the faults still open, and the
/// world they fly in.
#[derive(Clone, Debug, PartialEq)]
pub struct Swarm {
    /// The scenario's name (part of the LLM cache key).
    pub name: String,
    /// Side of the square area (m).
    pub area_m: f32,
    /// The UAVs, by id.
    pub uavs: Vec<UavSnapshot>,
    /// Positions of the faults not yet inspected.
    pub open_faults: Vec<Vec2>,
    /// Restricted zones.
    pub zones: Vec<Zone>,
    /// Walls.
    pub walls: Vec<Wall>,
}

impl Swarm {
    /// A snapshot of `uavs` and `open_faults` in the world of `sc` (its
    /// name, area, zones and walls).
    pub fn new(sc: &Scenario, uavs: Vec<UavSnapshot>, open_faults: Vec<Vec2>) -> Self {
        Swarm {
            name: sc.name.clone(),
            area_m: sc.world.size_m,
            uavs,
            open_faults,
            zones: sc.zones.clone(),
            walls: sc.walls.clone(),
        }
    }

    /// Number of UAVs.
    pub fn n_uavs(&self) -> usize {
        self.uavs.len()
    }

    /// The UAVs' positions.
    pub fn positions(&self) -> Vec<Vec2> {
        self.uavs.iter().map(|u| u.pos).collect()
    }

    /// The centre of the area.
    pub fn centre(&self) -> Vec2 {
        [0.5 * self.area_m; 2]
    }

    /// The first position that lies outside the area or inside a zone,
    /// if any: a snapshot built from telemetry is checked with this before
    /// it is grouped.
    pub fn misplaced(&self) -> Option<Vec2> {
        let l = self.area_m;
        self.uavs
            .iter()
            .map(|u| u.pos)
            .chain(self.open_faults.iter().copied())
            .find(|p| {
                let inside = (0.0..=l).contains(&p[0]) && (0.0..=l).contains(&p[1]);
                !inside || self.zones.iter().any(|z| z.rect().contains(*p))
            })
    }
}

impl EnvView<'_> {
    /// This env's swarm as a plain [`Swarm`].
    pub fn swarm(&self) -> Swarm {
        let sc = self.scenario;
        let uavs = (0..sc.n_uavs)
            .map(|j| UavSnapshot {
                pos: self.uav_pos(j),
                vel: self.uav_vel(j),
                energy_frac: self.uav_energy_frac(j),
                active: self.uav_active(j),
            })
            .collect();
        let open = (0..sc.n_faults)
            .filter(|&i| !self.fault_done(i))
            .map(|i| self.fault_pos(i))
            .collect();
        Swarm::new(sc, uavs, open)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::VecEnv;

    #[test]
    fn a_view_and_its_snapshot_agree() {
        let sc = Scenario::load("5x12").unwrap();
        let mut env = VecEnv::new(&sc, 2, 1).unwrap();
        env.reset(4);
        let v = env.view(1);
        let s = v.swarm();
        assert_eq!(s.n_uavs(), 5);
        assert_eq!(s.open_faults.len(), 12);
        for (j, u) in s.uavs.iter().enumerate() {
            assert_eq!(u.pos, v.uav_pos(j));
            assert_eq!(u.energy_frac, v.uav_energy_frac(j));
            assert!(u.active);
        }
        assert_eq!((s.name.as_str(), s.area_m), (sc.name.as_str(), 100.0));
        assert_eq!(s.zones, sc.zones);
        assert_eq!(s.misplaced(), None);
        let mut bad = s.clone();
        let z = sc.zones[0];
        bad.uavs[2].pos = [0.5 * (z.x0 + z.x1), 0.5 * (z.y0 + z.y1)];
        assert_eq!(bad.misplaced(), Some(bad.uavs[2].pos));
        bad.uavs[2].pos = [101.0, 3.0];
        assert_eq!(bad.misplaced(), Some([101.0, 3.0]));
    }

    #[test]
    fn the_layout_of_a_seed_is_env_zeros_first_episode() {
        let sc = Scenario::load("5x12").unwrap();
        let mut env = VecEnv::new(&sc, 3, 2).unwrap();
        for seed in [0, 7, 1234] {
            env.reset(seed);
            let v = env.view(0);
            let l = crate::Layout::of_seed(&sc, seed);
            let uavs: Vec<Vec2> = (0..sc.n_uavs).map(|j| v.uav_pos(j)).collect();
            let faults: Vec<Vec2> = (0..sc.n_faults).map(|i| v.fault_pos(i)).collect();
            assert_eq!((l.uavs, l.faults), (uavs, faults));
        }
    }
}
