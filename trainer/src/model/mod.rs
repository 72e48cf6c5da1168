//! The trainer's networks on candle. The actor is the runtime's `f32`
//! reference actor ([`swarmpilot_runtime::actor`]) written in tensors, for
//! a batch of agents at once; weights move between the two losslessly. The
//! group-aware critic is training-only.

pub mod actor;
pub mod attention;
pub mod critic;
pub mod ops;

use candle_core::{Device, Module, Result, Tensor};
use candle_nn::VarBuilder;
use swarmpilot_runtime::GroupLabel;

/// Group labels `[N]` as candle's index tensor (`u32`, the one place the
/// label type widens for candle's gathers).
pub fn label_tensor(labels: &[GroupLabel], device: &Device) -> Result<Tensor> {
    let wide: Vec<u32> = labels.iter().map(|&l| u32::from(l)).collect();
    Tensor::from_vec(wide, labels.len(), device)
}

/// A dense layer `y = x·Wᵀ + b` over the last dimension of a 2-D or 3-D
/// input, with variables `{name}.weight` `[o, i]` and `{name}.bias` `[o]`
/// (PyTorch's layout), computed by [`ops::linear`] (fused with its
/// activation on the CPU).
#[derive(Clone, Debug)]
pub struct Dense {
    weight: Tensor,
    bias: Tensor,
}

impl Dense {
    /// The weight `[o, i]`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `[o]`.
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// `act(x·Wᵀ + b)` with the `k` implementation of [`ops::linear`].
    pub fn forward_with(
        &self,
        x: &Tensor,
        act: ops::Activation,
        k: ops::Kernels,
    ) -> Result<Tensor> {
        let (o, i) = self.weight.dims2()?;
        let dims = x.dims().to_vec();
        let rows = x.elem_count() / i.max(1);
        let y = ops::linear(&x.reshape((rows, i))?, &self.weight, &self.bias, act, k)?;
        let mut out = dims;
        *out.last_mut().expect("an input has a dimension") = o;
        y.reshape(out)
    }
}

impl Dense {
    /// [`Dense::forward_with`] on a 2-D input whose first `data_cols`
    /// columns get no gradient ([`ops::linear_data_prefix`]).
    pub fn forward_data_prefix(
        &self,
        x: &Tensor,
        act: ops::Activation,
        data_cols: usize,
        k: ops::Kernels,
    ) -> Result<Tensor> {
        ops::linear_data_prefix(x, &self.weight, &self.bias, act, data_cols, k)
    }
}

impl Module for Dense {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, ops::Activation::Identity, ops::Kernels::Fused)
    }
}

/// A dense layer `name` created in `vb` (see [`Dense`]).
pub(crate) fn linear(vb: &VarBuilder<'_>, name: &str, i: usize, o: usize) -> Result<Dense> {
    let weight = vb.get((o, i), &format!("{name}.weight"))?;
    let bias = vb.get(o, &format!("{name}.bias"))?;
    Ok(Dense { weight, bias })
}
