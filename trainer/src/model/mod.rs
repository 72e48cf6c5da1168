//! The trainer's networks on candle. The actor is the runtime's `f32`
//! reference actor ([`swarmpilot_runtime::actor`]) written in tensors, for
//! a batch of agents at once; weights move between the two losslessly. The
//! group-aware critic is training-only.

pub mod actor;
pub mod critic;

use candle_core::Result;
use candle_nn::{Linear, VarBuilder};

/// A dense layer `name` with variables `{name}.weight` `[o, i]` and
/// `{name}.bias` `[o]` (PyTorch's layout), created in `vb`.
pub(crate) fn linear(vb: &VarBuilder<'_>, name: &str, i: usize, o: usize) -> Result<Linear> {
    let w = vb.get((o, i), &format!("{name}.weight"))?;
    let b = vb.get(o, &format!("{name}.bias"))?;
    Ok(Linear::new(w, Some(b)))
}
