//! The trainer's networks on candle. The actor is the runtime's `f32`
//! reference actor ([`swarmpilot_runtime::actor`]) written in tensors, for
//! a batch of agents at once; weights move between the two losslessly. The
//! group-aware critic is training-only.

pub mod actor;
pub mod critic;
