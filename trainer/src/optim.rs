//! Adam (Kingma & Ba) over a set of named variables, with global
//! gradient-norm clipping.
//!
//! candle-nn has an `AdamW`, but its moment estimates are private: a run
//! could not be checkpointed and resumed bit-for-bit. This one keeps its
//! state as named tensors ([`Adam::state`], [`Adam::load_state`]).

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use std::collections::HashMap;

/// Adam's hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    /// Learning rate η.
    pub lr: f64,
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// Denominator floor ε (on-policy MAPPO uses 1e-5).
    pub eps: f64,
}

/// One variable and its moment estimates.
#[derive(Debug)]
struct Slot {
    name: String,
    var: Var,
    m: Tensor,
    v: Tensor,
}

/// The optimiser.
#[derive(Debug)]
pub struct Adam {
    /// Hyperparameters (the learning rate may be changed between steps).
    pub params: AdamParams,
    slots: Vec<Slot>,
    step: u64,
}

impl Adam {
    /// An optimiser for `vars` (name, variable), in the order given.
    pub fn new(vars: Vec<(String, Var)>, params: AdamParams) -> Result<Self> {
        let slots = vars
            .into_iter()
            .map(|(name, var)| {
                let z = var.as_tensor().zeros_like()?;
                Ok(Slot {
                    name,
                    m: z.clone(),
                    v: z,
                    var,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Adam {
            params,
            slots,
            step: 0,
        })
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The global L2 norm of the gradients of this optimiser's variables.
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut sq = 0.0f64;
        for s in &self.slots {
            if let Some(g) = grads.get(s.var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        Ok(sq.sqrt())
    }

    /// One Adam step; gradients are scaled so that their global norm is at
    /// most `max_norm` (PyTorch's `clip_grad_norm_`). Returns the norm
    /// before clipping. Variables without a gradient are left as they are.
    /// A step whose gradients are not finite is skipped (nothing changes,
    /// the step count included; the returned norm says so), as mixed-
    /// precision trainers skip overflowing steps: one bad minibatch must not
    /// turn every weight into NaN.
    pub fn step(&mut self, grads: &GradStore, max_norm: f64) -> Result<f64> {
        let norm = self.grad_norm(grads)?;
        if !norm.is_finite() {
            return Ok(norm);
        }
        let scale = if norm > max_norm {
            max_norm / (norm + 1e-6)
        } else {
            1.0
        };
        self.step += 1;
        let p = self.params;
        let t = self.step as i32;
        let bc1 = 1.0 - p.beta1.powi(t);
        let bc2 = 1.0 - p.beta2.powi(t);
        for s in &mut self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else {
                continue;
            };
            // Detached: a gradient candle computed from tracked tensors
            // carries their op graph, and the moments built from it would
            // keep every earlier step's graph alive (+40 MB per update at
            // batch 4096, measured).
            let g = g.detach().affine(scale, 0.0)?;
            s.m =
                s.m.affine(p.beta1, 0.0)?
                    .add(&g.affine(1.0 - p.beta1, 0.0)?)?;
            s.v =
                s.v.affine(p.beta2, 0.0)?
                    .add(&g.sqr()?.affine(1.0 - p.beta2, 0.0)?)?;
            let m_hat = s.m.affine(1.0 / bc1, 0.0)?;
            let denom = s.v.affine(1.0 / bc2, 0.0)?.sqrt()?.affine(1.0, p.eps)?;
            let upd = m_hat.div(&denom)?.affine(p.lr, 0.0)?;
            s.var.set(&s.var.as_tensor().sub(&upd)?)?;
        }
        Ok(norm)
    }

    /// The moment estimates as named tensors (`{prefix}.m.{var}` and
    /// `{prefix}.v.{var}`).
    pub fn state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.slots.len());
        for s in &self.slots {
            out.push((format!("{prefix}.m.{}", s.name), s.m.clone()));
            out.push((format!("{prefix}.v.{}", s.name), s.v.clone()));
        }
        out
    }

    /// Restores [`Adam::state`] and the step count.
    pub fn load_state(
        &mut self,
        prefix: &str,
        tensors: &HashMap<String, Tensor>,
        step: u64,
    ) -> std::result::Result<(), String> {
        for s in &mut self.slots {
            for (which, slot) in [("m", &mut s.m), ("v", &mut s.v)] {
                let key = format!("{prefix}.{which}.{}", s.name);
                let t = tensors
                    .get(&key)
                    .ok_or_else(|| format!("checkpoint lacks {key}"))?;
                if t.shape() != slot.shape() {
                    return Err(format!(
                        "{key}: shape {:?}, expected {:?}",
                        t.shape(),
                        slot.shape()
                    ));
                }
                *slot = t.clone();
            }
        }
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn a_non_finite_gradient_is_skipped() {
        let dev = Device::Cpu;
        let v = Var::new(&[1.0f32, 2.0], &dev).unwrap();
        let mut opt = Adam::new(
            vec![("v".into(), v.clone())],
            AdamParams {
                lr: 0.1,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
            },
        )
        .unwrap();
        // d/dv of sqrt(v − 1) at v₀ = 1 is +∞.
        let loss = v
            .as_tensor()
            .affine(1.0, -1.0)
            .unwrap()
            .sqrt()
            .unwrap()
            .sum_all()
            .unwrap();
        let g = loss.backward().unwrap();
        let norm = opt.step(&g, 10.0).unwrap();
        assert!(!norm.is_finite());
        assert_eq!(opt.steps(), 0);
        assert_eq!(v.as_tensor().to_vec1::<f32>().unwrap(), vec![1.0, 2.0]);
    }

    #[test]
    fn first_step_moves_by_lr_and_clipping_bounds_the_norm() {
        let dev = Device::Cpu;
        let x = Var::new(&[1.0f32, -2.0], &dev).unwrap();
        let mut opt = Adam::new(
            vec![("x".into(), x.clone())],
            AdamParams {
                lr: 0.1,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
            },
        )
        .unwrap();
        // loss = Σ 50·x²: gradient (100, −200), norm ≈ 223.6.
        let loss = x
            .as_tensor()
            .sqr()
            .unwrap()
            .affine(50.0, 0.0)
            .unwrap()
            .sum_all()
            .unwrap();
        let g = loss.backward().unwrap();
        let n = opt.step(&g, 1.0).unwrap();
        assert!((n - 223.606).abs() < 1e-2, "{n}");
        // Adam's first step is lr·sign(g) whatever the scale.
        let v: Vec<f32> = x.as_tensor().to_vec1().unwrap();
        assert!(
            (v[0] - 0.9).abs() < 1e-5 && (v[1] + 1.9).abs() < 1e-5,
            "{v:?}"
        );
        // The moments hold numbers, not the graph the gradient came from
        // (which would keep every update's activations alive).
        assert!(
            g.get(x.as_tensor()).unwrap().track_op(),
            "candle's gradient is tracked"
        );
        for (name, t) in opt.state("o") {
            assert!(!t.track_op(), "{name} carries an op graph");
        }
        // State round trip.
        let st: HashMap<String, Tensor> = opt.state("o").into_iter().collect();
        let mut other = Adam::new(vec![("x".into(), x.clone())], opt.params).unwrap();
        other.load_state("o", &st, opt.steps()).unwrap();
        assert_eq!(other.steps(), 1);
        assert!(other.load_state("p", &st, 1).is_err());
    }
}
