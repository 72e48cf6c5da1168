//! What the bridge and the simulator agree on: turning what the vehicles
//! report plus the mission's device map into each vehicle's observation,
//! with the runtime's own encoder.

use swarmpilot_runtime::{Ego, Neighbour, ObsEncoder, ObsScale, Rect, Vec2, OBS_DIM};

/// One vehicle as its telemetry reports it, in the mission's local frame.
///
/// MAVLink's LOCAL_POSITION_NED gives north, east, down; the mission frame
/// of swarmpilot is `x` east, `y` north (metres from the area's south-west
/// corner), so `pos = [east, north]` after subtracting the area origin.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct VehicleState {
    /// `[east, north]` position in the mission frame (m).
    pub pos: Vec2,
    /// `[east, north]` velocity (m/s).
    pub vel: Vec2,
    /// Remaining battery energy as a fraction of full, `[0, 1]`.
    pub energy_frac: f32,
    /// Whether the vehicle is flying (armed, in the air, not failsafed).
    pub flying: bool,
}

impl VehicleState {
    /// A state from a LOCAL_POSITION_NED report (`x` north, `y` east, in
    /// metres from the EKF origin) and the mission-frame position of that
    /// origin.
    pub fn from_local_ned(
        north: f32,
        east: f32,
        vn: f32,
        ve: f32,
        origin: Vec2,
        energy_frac: f32,
        flying: bool,
    ) -> Self {
        VehicleState {
            pos: [origin[0] + east, origin[1] + north],
            vel: [ve, vn],
            energy_frac,
            flying,
        }
    }
}

/// What a vehicle knows of its mission: the scales of the observation, the
/// device map (fault positions) and the restricted zones.
#[derive(Clone, Debug)]
pub struct Mission {
    encoder: ObsEncoder,
    faults: Vec<Vec2>,
    zones: Vec<Rect>,
}

impl Mission {
    /// A mission over `faults` and `zones`, observed with `scale` in the
    /// paper's layout.
    pub fn new(scale: ObsScale, faults: Vec<Vec2>, zones: Vec<Rect>) -> Self {
        Mission {
            encoder: ObsEncoder::new(scale),
            faults,
            zones,
        }
    }

    /// The same mission observed as a policy with `flags` reads it (fault
    /// claims or not, [`ObsEncoder::for_flags`]).
    pub fn for_flags(mut self, flags: swarmpilot_runtime::actor::ActorFlags) -> Self {
        self.encoder = ObsEncoder::for_flags(self.encoder.scale(), flags);
        self
    }

    /// The fault positions.
    pub fn faults(&self) -> &[Vec2] {
        &self.faults
    }

    /// Vehicle `me`'s observation: its own state, the other flying vehicles
    /// (the encoder keeps those within communication range), the faults not
    /// yet `inspected`, and the zones. `None` if `me` is out of range or
    /// `inspected` does not match the fault count.
    pub fn observe(
        &self,
        me: usize,
        vehicles: &[VehicleState],
        inspected: &[bool],
        out: &mut [f32; OBS_DIM],
    ) -> Option<()> {
        let v = vehicles.get(me)?;
        if inspected.len() != self.faults.len() {
            return None;
        }
        let neighbours: Vec<Neighbour> = vehicles
            .iter()
            .enumerate()
            .filter(|&(i, o)| i != me && o.flying)
            .map(|(_, o)| Neighbour {
                pos: o.pos,
                vel: o.vel,
            })
            .collect();
        let open: Vec<Vec2> = self
            .faults
            .iter()
            .zip(inspected)
            .filter(|(_, &done)| !done)
            .map(|(f, _)| *f)
            .collect();
        let ego = Ego {
            pos: v.pos,
            vel: v.vel,
            energy_frac: v.energy_frac,
        };
        self.encoder
            .encode(&ego, &neighbours, &open, &self.zones, out);
        Some(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ned_maps_to_east_north() {
        let v = VehicleState::from_local_ned(3.0, 4.0, 1.0, 2.0, [10.0, 20.0], 0.5, true);
        assert_eq!(v.pos, [14.0, 23.0]);
        assert_eq!(v.vel, [2.0, 1.0]);
    }

    #[test]
    fn observe_checks_its_inputs() {
        let scale = ObsScale {
            area_m: 100.0,
            v_max_mps: 10.0,
            obs_radius_m: 30.0,
            comm_range_m: 50.0,
        };
        let m = Mission::new(scale, vec![[10.0, 10.0]], vec![]);
        let mut out = [0.0; OBS_DIM];
        assert!(m.observe(0, &[], &[false], &mut out).is_none());
        let v = [VehicleState::default()];
        assert!(m.observe(0, &v, &[], &mut out).is_none());
        assert!(m.observe(0, &v, &[false], &mut out).is_some());
        assert_eq!(out[swarmpilot_runtime::obs::FAULTS_AT], 1.0);
    }
}
