//! # swarmpilot-bridge
//!
//! The MAVLink side of swarmpilot, two programs on the `mavlink` crate:
//!
//! - `swarmpilot-sitl` ([`sitl`]): one simulated vehicle per UAV of a
//!   scenario, flying the simulator's physics (motion, energy, zones,
//!   walls, inspection), that looks like an autopilot to ground stations;
//! - `swarmpilot-bridge` ([`bridge`]): the companion-computer side, which
//!   finds the vehicles, takes them off, and flies each with the runtime's
//!   int8 actor on an observation built from telemetry only.
//!
//! Both are I/O-free state machines ([`sitl::Sitl`], [`bridge::Bridge`])
//! under thin UDP drivers. Shared parts: [`link`] (UDP MAVLink with signing
//! and counters), [`modes`] (ArduPilot and PX4 flight-mode numbers and
//! their MAV_CMD_DO_SET_MODE encodings), [`mission`] (the observation of a
//! vehicle from telemetry), [`geo`] (the mission's geodetic anchor and the
//! frame conversions) and [`report`] (what both reports share: the fault
//! outcome, the tolerances, atomic JSON). The bridge never imports from
//! [`sitl`].
//!
//! It depends on the runtime and the simulator, never on the trainer or
//! candle: the bridge is what runs on a companion computer.
#![warn(missing_docs)]

/// The `mavlink` crate this one is built on (its dialects and framing).
pub use mavlink;

pub mod bridge;
pub mod fence;
pub mod geo;
pub mod link;
pub mod mission;
pub mod modes;
pub mod report;
pub mod sitl;

#[cfg(test)]
mod closed_loop_tests;

pub use mission::{Mission, VehicleState};
