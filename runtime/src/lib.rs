//! # swarmpilot-runtime
//!
//! The part of swarmpilot that flies: `#![no_std]`, no allocator, fixed
//! capacities. Everything a UAV computes on board lives here, once, and the
//! simulator, the trainer and the MAVLink bridge call it:
//!
//! - [`geom`]: the small 2-D geometry shared by everyone (points, restricted
//!   zone rectangles, segment tests);
//! - [`obs`]: the fixed-size observation layout of eq. (11) and its encoder.
//!
//! Every capacity is a documented compile-time constant, so a policy trained
//! on a 5-UAV swarm runs unchanged on a 20-UAV one.
#![cfg_attr(not(test), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod geom;
pub mod obs;

pub use geom::{Rect, Vec2};
pub use obs::{Ego, Neighbour, ObsEncoder, ObsError, ObsScale, OBS_DIM};
