//! # swarmpilot-runtime
//!
//! The part of swarmpilot that flies: `#![no_std]`, no allocator, fixed
//! capacities. Everything a UAV computes on board lives here, once, and the
//! simulator, the trainer and the MAVLink bridge call it:
//!
//! - [`geom`]: the small 2-D geometry shared by everyone (points, restricted
//!   zone rectangles, segment tests);
//! - [`obs`]: the fixed-size observation layout of eq. (11) and its encoder;
//! - [`actor`]: the actor of eq. (16)–(20) in `f32`, the reference;
//! - [`policy`]: the same actor in int8, loaded zero-copy from a validated
//!   policy blob (format: `runtime/BLOB.md`);
//! - [`kernel`]: the int8 dot product (SMLAD on Armv7E-M);
//! - [`safety`]: the separation and keep-out filter between the policy and
//!   the setpoint;
//! - `quant` (feature `alloc`): post-training quantisation and the blob
//!   writer;
//! - `capi` (feature `capi`): a C ABI for PX4 modules and C/C++ code.
//!
//! Every capacity is a documented compile-time constant, so a policy trained
//! on a 5-UAV swarm runs unchanged on a 20-UAV one.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod actor;
#[cfg(feature = "capi")]
pub mod capi;
pub mod geom;
pub mod kernel;
pub mod obs;
pub mod policy;
#[cfg(feature = "alloc")]
pub mod quant;
pub mod safety;

pub use actor::{ActorF32, ActorFlags, GroupLabel};
pub use geom::{Rect, Vec2};
pub use obs::{Ego, Neighbour, ObsEncoder, ObsError, ObsScale, OBS_DIM};
pub use policy::{BlobError, Policy, Scratch};
