//! Flight modes and how the two common autopilots number them in
//! HEARTBEAT's `custom_mode` and in MAV_CMD_DO_SET_MODE.
//!
//! - ArduPilot (ArduCopter): `custom_mode` is the mode number: STABILIZE 0,
//!   GUIDED 4, LOITER 5, RTL 6, LAND 9, BRAKE 17 (held as LOITER). Takeoff happens in GUIDED.
//! - PX4: `custom_mode = main << 16 | sub << 24` with main modes POSCTL 3,
//!   AUTO 4, OFFBOARD 6 and AUTO sub-modes TAKEOFF 2, LOITER 3, RTL 5,
//!   LAND 6.

use mavlink::dialects::common::MavAutopilot;
use serde::Serialize;

/// What the vehicle is doing, independent of the autopilot's numbering.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightMode {
    /// Pilot mode (STABILIZE / POSCTL): on the ground after boot; in the
    /// air it holds position (there is no pilot in the simulation).
    Manual,
    /// Follows SET_POSITION_TARGET_LOCAL_NED (GUIDED / OFFBOARD).
    Guided,
    /// Holds position (LOITER / AUTO.LOITER).
    Hold,
    /// Flies home at its altitude, then lands (RTL / AUTO.RTL).
    ReturnToLaunch,
    /// Descends where it is and disarms on touchdown (LAND / AUTO.LAND).
    Land,
}

/// Which autopilot the simulated vehicles impersonate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Autopilot {
    /// ArduCopter numbering, `MAV_AUTOPILOT_ARDUPILOTMEGA`.
    #[default]
    Ardupilot,
    /// PX4 numbering, `MAV_AUTOPILOT_PX4`.
    Px4,
}

const PX4_POSCTL: u32 = 3;
const PX4_AUTO: u32 = 4;
const PX4_OFFBOARD: u32 = 6;
const PX4_AUTO_TAKEOFF: u32 = 2;
const PX4_AUTO_LOITER: u32 = 3;
const PX4_AUTO_RTL: u32 = 5;
const PX4_AUTO_LAND: u32 = 6;

const fn px4(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

impl Autopilot {
    /// The HEARTBEAT `autopilot` field.
    pub fn mav_autopilot(self) -> MavAutopilot {
        match self {
            Autopilot::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
        }
    }

    /// `custom_mode` of `mode`; `taking_off` selects PX4's AUTO.TAKEOFF
    /// (ArduPilot takes off in GUIDED).
    pub fn custom_mode(self, mode: FlightMode, taking_off: bool) -> u32 {
        match self {
            Autopilot::Ardupilot => match mode {
                FlightMode::Manual => 0,
                FlightMode::Guided => 4,
                FlightMode::Hold => 5,
                FlightMode::ReturnToLaunch => 6,
                FlightMode::Land => 9,
            },
            Autopilot::Px4 => match mode {
                _ if taking_off => px4(PX4_AUTO, PX4_AUTO_TAKEOFF),
                FlightMode::Manual => px4(PX4_POSCTL, 0),
                FlightMode::Guided => px4(PX4_OFFBOARD, 0),
                FlightMode::Hold => px4(PX4_AUTO, PX4_AUTO_LOITER),
                FlightMode::ReturnToLaunch => px4(PX4_AUTO, PX4_AUTO_RTL),
                FlightMode::Land => px4(PX4_AUTO, PX4_AUTO_LAND),
            },
        }
    }

    /// MAV_CMD_DO_SET_MODE's param1–param3 for `mode`: the base mode with
    /// CUSTOM_MODE_ENABLED, then ArduPilot's flat mode number in param2,
    /// or PX4's main mode in param2 and sub mode in param3 (PX4's
    /// commander casts each to a byte; a packed `custom_mode` in param2
    /// would read as main mode 0).
    pub fn set_mode_params(self, mode: FlightMode) -> [f32; 3] {
        let custom = self.custom_mode(mode, false);
        match self {
            Autopilot::Ardupilot => [1.0, custom as f32, 0.0],
            Autopilot::Px4 => [
                1.0,
                ((custom >> 16) & 0xff) as f32,
                ((custom >> 24) & 0xff) as f32,
            ],
        }
    }

    /// The mode a `custom_mode` asks for; `None` for modes the simulated
    /// vehicle does not have.
    pub fn mode_of(self, custom_mode: u32) -> Option<FlightMode> {
        match self {
            Autopilot::Ardupilot => match custom_mode {
                0 => Some(FlightMode::Manual),
                4 => Some(FlightMode::Guided),
                // LOITER, and BRAKE (17), which MAVSDK's Offboard.stop asks
                // an ArduCopter for: both hold position (reported as LOITER).
                5 | 17 => Some(FlightMode::Hold),
                6 => Some(FlightMode::ReturnToLaunch),
                9 => Some(FlightMode::Land),
                _ => None,
            },
            Autopilot::Px4 => {
                let main = (custom_mode >> 16) & 0xff;
                let sub = (custom_mode >> 24) & 0xff;
                match (main, sub) {
                    (PX4_POSCTL, _) => Some(FlightMode::Manual),
                    (PX4_OFFBOARD, _) => Some(FlightMode::Guided),
                    (PX4_AUTO, PX4_AUTO_LOITER) => Some(FlightMode::Hold),
                    (PX4_AUTO, PX4_AUTO_RTL) => Some(FlightMode::ReturnToLaunch),
                    (PX4_AUTO, PX4_AUTO_LAND) => Some(FlightMode::Land),
                    _ => None,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_round_trip() {
        for ap in [Autopilot::Ardupilot, Autopilot::Px4] {
            for m in [
                FlightMode::Manual,
                FlightMode::Guided,
                FlightMode::Hold,
                FlightMode::ReturnToLaunch,
                FlightMode::Land,
            ] {
                assert_eq!(
                    ap.mode_of(ap.custom_mode(m, false)),
                    Some(m),
                    "{ap:?} {m:?}"
                );
            }
        }
        assert_eq!(
            Autopilot::Ardupilot.custom_mode(FlightMode::Guided, false),
            4
        );
        assert_eq!(
            Autopilot::Px4.custom_mode(FlightMode::Guided, false),
            6 << 16
        );
        assert_eq!(Autopilot::Ardupilot.mode_of(99), None);
        assert_eq!(
            Autopilot::Ardupilot.mode_of(17),
            Some(FlightMode::Hold),
            "BRAKE"
        );
        assert_eq!(
            Autopilot::Px4.set_mode_params(FlightMode::Guided),
            [1.0, 6.0, 0.0],
            "PX4 OFFBOARD: main mode 6 in param2"
        );
        assert_eq!(
            Autopilot::Px4.set_mode_params(FlightMode::Land),
            [1.0, 4.0, 6.0],
            "AUTO.LAND: main 4, sub 6"
        );
        assert_eq!(
            Autopilot::Ardupilot.set_mode_params(FlightMode::Guided),
            [1.0, 4.0, 0.0]
        );
    }
}
