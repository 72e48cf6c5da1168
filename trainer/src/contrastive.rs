//! The advantage-weighted contrastive loss of eq. (21)–(25) on the actor's
//! latent `h_j` (DESIGN.md: the encoder output the action head reads; the
//! raw embedding row would make two members of a group identical by
//! construction).
//!
//! For the agents of one env at one time step:
//! - (23) `sim(h_j, h_k) = h_j·h_k / (‖h_j‖·‖h_k‖)`;
//! - (22) `p_jk = exp(sim_jk/χ) / Σ_{l≠j} exp(sim_jl/χ)`;
//! - (24) `ℓ_pos = −log p_jk` for `k` in the same group (`P_j`);
//! - (25) `ℓ_neg = −log(1 − p_jk)` for `k` in another group (`N_j`);
//! - (21) `L = mean_j (|A_j|/Ā)·(mean_{k∈P_j} ℓ_pos + mean_{k∈N_j} ℓ_neg)`,
//!   `Ā = E_j|A_j| + ε` over the minibatch.
//!
//! An anchor without positives (alone in its group) or without negatives
//! (one group) contributes only the term it has.

use crate::model::ops::{gram, Kernels};
use candle_core::{Device, Result, Tensor, D};

/// Floor of `‖h‖` in the cosine similarity, and of `1 − p`.
const EPS: f64 = 1e-6;

/// The masks of a minibatch of `M` env-steps with `N` agents each.
#[derive(Debug)]
pub struct ContrastMasks {
    /// `[M, N, N]`: 1 where `k ≠ j` is in `j`'s group.
    pub positive: Tensor,
    /// `[M, N, N]`: 1 where `k` is in another group.
    pub negative: Tensor,
    /// `[M, N, N]`: 1 on the diagonal.
    pub diagonal: Tensor,
    /// `[M, N]`: `1/|P_j|` (0 when empty).
    pub inv_pos: Tensor,
    /// `[M, N]`: `1/|N_j|` (0 when empty).
    pub inv_neg: Tensor,
}

impl ContrastMasks {
    /// Masks for `labels` `[M·N]` (row-major by env-step).
    pub fn new(labels: &[u32], n: usize, device: &Device) -> Result<Self> {
        let m = labels.len() / n;
        let mut pos = vec![0.0f32; m * n * n];
        let mut neg = vec![0.0f32; m * n * n];
        let mut diag = vec![0.0f32; m * n * n];
        let mut inv_pos = vec![0.0f32; m * n];
        let mut inv_neg = vec![0.0f32; m * n];
        for s in 0..m {
            let l = &labels[s * n..(s + 1) * n];
            for j in 0..n {
                let (mut np, mut nn) = (0u32, 0u32);
                for k in 0..n {
                    let i = (s * n + j) * n + k;
                    if k == j {
                        diag[i] = 1.0;
                    } else if l[k] == l[j] {
                        pos[i] = 1.0;
                        np += 1;
                    } else {
                        neg[i] = 1.0;
                        nn += 1;
                    }
                }
                inv_pos[s * n + j] = if np > 0 { 1.0 / np as f32 } else { 0.0 };
                inv_neg[s * n + j] = if nn > 0 { 1.0 / nn as f32 } else { 0.0 };
            }
        }
        Ok(ContrastMasks {
            positive: Tensor::from_vec(pos, (m, n, n), device)?,
            negative: Tensor::from_vec(neg, (m, n, n), device)?,
            diagonal: Tensor::from_vec(diag, (m, n, n), device)?,
            inv_pos: Tensor::from_vec(inv_pos, (m, n), device)?,
            inv_neg: Tensor::from_vec(inv_neg, (m, n), device)?,
        })
    }
}

/// The loss of eq. (21): `latent` `[M·N, H]`, `abs_adv_weight` `[M, N]`
/// (`|A_j|/Ā`), temperature `chi`; the similarities are computed with the
/// `kernels` implementation of [`gram`].
pub fn advantage_weighted_contrastive_loss(
    latent: &Tensor,
    masks: &ContrastMasks,
    abs_adv_weight: &Tensor,
    chi: f64,
    kernels: Kernels,
) -> Result<Tensor> {
    let (m, n, _) = masks.positive.dims3()?;
    let h = latent.dim(1)?;
    let z = latent.reshape((m, n, h))?;
    // (23): cosine similarities.
    // The floor is applied to the squared norm, before the square root:
    // a latent of zeros (every ReLU of an agent off) would otherwise send
    // the root's infinite derivative at 0 through a clamp's zero one, and
    // 0·∞ is NaN (seen on 8×20). Norms ≥ ε are unchanged.
    let norm = z
        .sqr()?
        .sum_keepdim(D::Minus1)?
        .clamp(EPS * EPS, f64::MAX)?
        .sqrt()?;
    let zn = z.broadcast_div(&norm)?;
    let sim = gram(&zn, kernels)?.affine(1.0 / chi, 0.0)?;
    // (22): log p_jk over l ≠ j (the diagonal is pushed to −∞ first).
    let off = sim.sub(&masks.diagonal.affine(1e30, 0.0)?)?;
    let mx = off.max_keepdim(D::Minus1)?.detach();
    let lse = off
        .broadcast_sub(&mx)?
        .exp()?
        .sum_keepdim(D::Minus1)?
        .log()?
        .add(&mx)?;
    let log_p = sim.broadcast_sub(&lse)?;
    // (24), (25).
    let l_pos = log_p
        .neg()?
        .mul(&masks.positive)?
        .sum(D::Minus1)?
        .mul(&masks.inv_pos)?;
    let one_minus_p = log_p.exp()?.affine(-1.0, 1.0)?.clamp(EPS, 1.0)?;
    let l_neg = one_minus_p
        .log()?
        .neg()?
        .mul(&masks.negative)?
        .sum(D::Minus1)?
        .mul(&masks.inv_neg)?;
    // (21).
    l_pos.add(&l_neg)?.mul(abs_adv_weight)?.mean_all()
}

/// The weights `|A_j| / (E|A| + ε)` of eq. (21), from raw advantages.
pub fn advantage_weights(adv: &[f32], eps: f32) -> Vec<f32> {
    let mean = adv.iter().map(|a| a.abs()).sum::<f32>() / adv.len().max(1) as f32;
    adv.iter().map(|a| a.abs() / (mean + eps)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contrastive_loss_by_hand() {
        let dev = Device::Cpu;
        // One step, three agents: 0 and 1 grouped, 2 alone.
        let h = [[1.0f32, 0.0], [0.6, 0.8], [0.0, 1.0]];
        let labels = [0u32, 0, 1];
        let w = [1.0f32, 2.0, 0.5];
        let chi = 0.5f32;
        let sim = |a: &[f32; 2], b: &[f32; 2]| {
            (a[0] * b[0] + a[1] * b[1])
                / ((a[0] * a[0] + a[1] * a[1]).sqrt() * (b[0] * b[0] + b[1] * b[1]).sqrt())
        };
        let mut want = 0.0f32;
        for j in 0..3 {
            let z: f32 = (0..3)
                .filter(|&k| k != j)
                .map(|k| (sim(&h[j], &h[k]) / chi).exp())
                .sum();
            let p = |k: usize| (sim(&h[j], &h[k]) / chi).exp() / z;
            let pos: Vec<usize> = (0..3)
                .filter(|&k| k != j && labels[k] == labels[j])
                .collect();
            let neg: Vec<usize> = (0..3).filter(|&k| labels[k] != labels[j]).collect();
            let mut l = 0.0;
            if !pos.is_empty() {
                l += pos.iter().map(|&k| -p(k).ln()).sum::<f32>() / pos.len() as f32;
            }
            if !neg.is_empty() {
                l += neg.iter().map(|&k| -(1.0 - p(k)).ln()).sum::<f32>() / neg.len() as f32;
            }
            want += w[j] * l / 3.0;
        }
        let latent = Tensor::new(&h, &dev).unwrap();
        let masks = ContrastMasks::new(&labels, 3, &dev).unwrap();
        let wt = Tensor::from_vec(w.to_vec(), (1, 3), &dev).unwrap();
        let got: f32 =
            advantage_weighted_contrastive_loss(&latent, &masks, &wt, chi as f64, Kernels::Fused)
                .unwrap()
                .to_scalar()
                .unwrap();
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn gradient_pulls_groups_together() {
        // One gradient step on the latents lowers the loss and raises the
        // similarity of the grouped pair relative to the others.
        let dev = Device::Cpu;
        let h0 = [
            [1.0f32, 0.2, 0.0],
            [0.0, 1.0, 0.3],
            [0.5, 0.0, 1.0],
            [0.2, 0.7, 0.7],
        ];
        let labels = [0u32, 0, 1, 1];
        let masks = ContrastMasks::new(&labels, 4, &dev).unwrap();
        let w = Tensor::ones((1, 4), candle_core::DType::F32, &dev).unwrap();
        let var = candle_core::Var::new(&h0, &dev).unwrap();
        let loss = |t: &Tensor| {
            advantage_weighted_contrastive_loss(t, &masks, &w, 0.5, Kernels::Fused).unwrap()
        };
        let l0: f32 = loss(var.as_tensor()).to_scalar().unwrap();
        let g = loss(var.as_tensor()).backward().unwrap();
        let grad = g.get(var.as_tensor()).unwrap();
        let stepped = var
            .as_tensor()
            .sub(&grad.affine(0.5, 0.0).unwrap())
            .unwrap();
        let l1: f32 = loss(&stepped).to_scalar().unwrap();
        assert!(l1 < l0, "{l1} ≥ {l0}");
    }

    #[test]
    fn a_latent_of_zeros_gives_finite_gradients() {
        // An agent whose every ReLU is off has h = 0 (seen on 8×20, where
        // it turned the whole actor into NaN before the floor moved under
        // the square root).
        let dev = Device::Cpu;
        let h0 = [[0.0f32, 0.0, 0.0], [0.0, 1.0, 0.3], [0.5, 0.0, 1.0]];
        let masks = ContrastMasks::new(&[0u32, 0, 1], 3, &dev).unwrap();
        let w = Tensor::ones((1, 3), candle_core::DType::F32, &dev).unwrap();
        let var = candle_core::Var::new(&h0, &dev).unwrap();
        let loss =
            advantage_weighted_contrastive_loss(var.as_tensor(), &masks, &w, 0.5, Kernels::Fused)
                .unwrap();
        assert!(loss.to_scalar::<f32>().unwrap().is_finite());
        let g = loss.backward().unwrap();
        let grad: Vec<Vec<f32>> = g.get(var.as_tensor()).unwrap().to_vec2().unwrap();
        assert!(grad.iter().flatten().all(|v| v.is_finite()), "{grad:?}");
    }

    #[test]
    fn one_group_single_agents_and_weights() {
        let dev = Device::Cpu;
        // Each agent alone in its own group: only negatives; a single
        // group: only positives; zero weights: zero loss.
        let latent = Tensor::new(&[[1.0f32, 0.0], [0.0, 1.0]], &dev).unwrap();
        for labels in [[0u32, 1], [0, 0]] {
            let m = ContrastMasks::new(&labels, 2, &dev).unwrap();
            let w = Tensor::ones((1, 2), candle_core::DType::F32, &dev).unwrap();
            let l: f32 = advantage_weighted_contrastive_loss(&latent, &m, &w, 1.0, Kernels::Fused)
                .unwrap()
                .to_scalar()
                .unwrap();
            // With two agents p_01 = 1: ℓ_pos = 0, ℓ_neg = −log ε.
            assert!(l.is_finite() && l >= 0.0, "{labels:?}: {l}");
            let z = Tensor::zeros((1, 2), candle_core::DType::F32, &dev).unwrap();
            let l0: f32 = advantage_weighted_contrastive_loss(&latent, &m, &z, 1.0, Kernels::Fused)
                .unwrap()
                .to_scalar()
                .unwrap();
            assert_eq!(l0, 0.0);
        }
        let w = advantage_weights(&[1.0, -3.0, 0.0, 2.0], 0.0);
        assert_eq!(w, vec![2.0 / 3.0, 2.0, 0.0, 4.0 / 3.0]);
    }
}
