//! The trainer's networks on candle. The actor is the runtime's `f32`
//! reference actor ([`swarmpilot_runtime::actor`]) written in tensors, for
//! a batch of agents at once; weights move between the two losslessly. The
//! group-aware critic is training-only.

pub mod actor;
pub mod critic;

use candle_core::{DType, Module, Result, Tensor};
use candle_nn::VarBuilder;

/// A dense layer `y = x·Wᵀ + b` over the last dimension of a 2-D or 3-D
/// input, with variables `{name}.weight` `[o, i]` and `{name}.bias` `[o]`
/// (PyTorch's layout).
///
/// The bias is added as `1·bᵀ`, a rank-one matrix product, rather than
/// broadcast: the forward values are the same bits (each element is
/// `1·b_o` = `b_o`), but the bias gradient `Σ_rows ∂y` is then a GEMM in
/// the backward pass instead of candle's strided scalar reduction of a
/// broadcast (12–16 % of a PPO update, measured).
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
}

impl Module for Dense {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (o, i) = self.weight.dims2()?;
        let dims = x.dims().to_vec();
        let rows = x.elem_count() / i.max(1);
        let x2 = x.reshape((rows, i))?;
        let ones = Tensor::ones((rows, 1), DType::F32, x.device())?;
        let y = x2
            .matmul(&self.weight.t()?)?
            .add(&ones.matmul(&self.bias.reshape((1, o))?)?)?;
        let mut out = dims;
        *out.last_mut().expect("an input has a dimension") = o;
        y.reshape(out)
    }
}

/// A dense layer `name` created in `vb` (see [`Dense`]).
pub(crate) fn linear(vb: &VarBuilder<'_>, name: &str, i: usize, o: usize) -> Result<Dense> {
    let weight = vb.get((o, i), &format!("{name}.weight"))?;
    let bias = vb.get(o, &format!("{name}.bias"))?;
    Ok(Dense { weight, bias })
}
