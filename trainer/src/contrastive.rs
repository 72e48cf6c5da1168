//! The advantage-weighted contrastive loss of eq. (21)–(25) on the actor's
//! latent `h_j`, one reading of the paper's "latent representations z_j"
//! (the readings are [`crate::config::ContrastTarget`], measured in
//! `results/fidelity/`; the raw embedding row alone would make two members
//! of a group identical by construction).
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
use candle_core::{CpuStorage, CustomOp2, DType, Device, Layout, Result, Shape, Tensor, D};
use swarmpilot_runtime::GroupLabel;

/// Floor of `‖h‖` in the cosine similarity, and of `1 − p`.
const EPS: f64 = 1e-6;

/// The masks of a minibatch of `M` env-steps with `N` agents each.
#[derive(Debug)]
pub struct ContrastMasks {
    /// The labels `[M·N]` they were built from.
    pub labels: Vec<GroupLabel>,
    /// Agents per env-step.
    pub n: usize,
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
    pub fn new(labels: &[GroupLabel], n: usize, device: &Device) -> Result<Self> {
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
            labels: labels.to_vec(),
            n,
            positive: Tensor::from_vec(pos, (m, n, n), device)?,
            negative: Tensor::from_vec(neg, (m, n, n), device)?,
            diagonal: Tensor::from_vec(diag, (m, n, n), device)?,
            inv_pos: Tensor::from_vec(inv_pos, (m, n), device)?,
            inv_neg: Tensor::from_vec(inv_neg, (m, n), device)?,
        })
    }
}

/// Sums of pairwise cosines between the latents of agents of one env-step,
/// split by whether the two share a group label: the diagnostic of what the
/// contrastive loss (21) pulls together and pushes apart.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GroupCosines {
    /// Sum of cosines of same-group pairs.
    pub within: f64,
    /// Same-group pairs.
    pub within_n: u64,
    /// Sum of cosines of cross-group pairs.
    pub cross: f64,
    /// Cross-group pairs.
    pub cross_n: u64,
}

impl GroupCosines {
    /// The cosines of `latent` `[M·N, H]` (row-major, `N = n` agents per
    /// env-step) under `labels` `[M·N]`, each unordered pair once; `‖h‖` is
    /// floored as in the loss.
    pub fn of(latent: &[f32], h: usize, labels: &[GroupLabel], n: usize) -> Self {
        let mut c = GroupCosines::default();
        if h == 0 || n == 0 {
            return c;
        }
        let rows = latent.len() / h;
        let norms: Vec<f64> = latent
            .chunks_exact(h)
            .map(|r| {
                r.iter()
                    .map(|&x| f64::from(x) * f64::from(x))
                    .sum::<f64>()
                    .sqrt()
                    .max(EPS)
            })
            .collect();
        for s in 0..rows / n {
            for a in s * n..(s + 1) * n {
                for b in a + 1..(s + 1) * n {
                    let ra = &latent[a * h..(a + 1) * h];
                    let rb = &latent[b * h..(b + 1) * h];
                    let dot: f64 = ra
                        .iter()
                        .zip(rb)
                        .map(|(&x, &y)| f64::from(x) * f64::from(y))
                        .sum();
                    let cos = dot / (norms[a] * norms[b]);
                    if labels[a] == labels[b] {
                        c.within += cos;
                        c.within_n += 1;
                    } else {
                        c.cross += cos;
                        c.cross_n += 1;
                    }
                }
            }
        }
        c
    }

    /// Adds another count.
    pub fn add(&mut self, o: GroupCosines) {
        self.within += o.within;
        self.within_n += o.within_n;
        self.cross += o.cross;
        self.cross_n += o.cross_n;
    }

    /// Mean same-group cosine (NaN with no pair).
    pub fn mean_within(&self) -> f64 {
        self.within / self.within_n as f64
    }

    /// Mean cross-group cosine (NaN with no pair).
    pub fn mean_cross(&self) -> f64 {
        self.cross / self.cross_n as f64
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
    if kernels == Kernels::Fused && latent.device().is_cpu() && latent.dtype() == DType::F32 {
        return latent.apply_op2(
            abs_adv_weight,
            FusedContrastive {
                labels: masks.labels.clone(),
                n: masks.n,
                chi: chi as f32,
            },
        );
    }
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

/// Eq. (21)–(25) as one op over `latent` `[M·N, H]` and the anchor weights
/// `[M, N]`, with the backward pass written out (candle's composition of
/// the same loss is some thirty small ops and their gradients per
/// minibatch). Derivative of an anchor's loss by its similarities `s_jk`
/// (`k ≠ j`): `−[k∈P]/|P| + [P≠∅]·p_jk` from (24), and
/// `([k∈N]·r_jk − p_jk·Σ_{k'∈N} r_jk')/|N|` from (25) with
/// `r = p/(1 − p)` (0 where `1 − p` is at its floor); then through
/// `s_jk = u_j·u_k/χ` and `u = z/max(‖z‖, ε)`.
#[derive(Clone, Debug)]
struct FusedContrastive {
    labels: Vec<GroupLabel>,
    n: usize,
    chi: f32,
}

/// What the forward pass of one env-step keeps for the backward pass.
struct StepTerms {
    /// Unit latents `u_j`, `[N][H]`.
    u: Vec<f32>,
    /// `p_jk`, `[N][N]` (0 on the diagonal).
    p: Vec<f32>,
}

impl FusedContrastive {
    /// The loss terms of env-step `s` (its rows of `z`): the summed
    /// weighted anchor losses, and the unit latents and `p`.
    fn step(&self, z: &[f32], h: usize, w: &[f32], s: usize) -> (f64, StepTerms) {
        let n = self.n;
        let l = &self.labels[s * n..(s + 1) * n];
        let mut u = vec![0.0f32; n * h];
        for j in 0..n {
            let zj = &z[(s * n + j) * h..(s * n + j + 1) * h];
            let sq: f32 = zj.iter().map(|v| v * v).sum();
            let norm = sq.max((EPS * EPS) as f32).sqrt();
            for (o, v) in u[j * h..(j + 1) * h].iter_mut().zip(zj) {
                *o = v / norm;
            }
        }
        let inv_chi = 1.0 / self.chi;
        let mut p = vec![0.0f32; n * n];
        let mut total = 0.0f64;
        for j in 0..n {
            let uj = &u[j * h..(j + 1) * h];
            let mut sim = vec![f32::NEG_INFINITY; n];
            let mut mx = f32::NEG_INFINITY;
            for k in (0..n).filter(|&k| k != j) {
                let uk = &u[k * h..(k + 1) * h];
                sim[k] = uj.iter().zip(uk).map(|(a, b)| a * b).sum::<f32>() * inv_chi;
                mx = mx.max(sim[k]);
            }
            if !mx.is_finite() {
                continue;
            }
            let sum: f32 = (0..n)
                .filter(|&k| k != j)
                .map(|k| (sim[k] - mx).exp())
                .sum();
            let lse = sum.ln() + mx;
            let (mut pos, mut neg, mut np, mut nn) = (0.0f64, 0.0f64, 0u32, 0u32);
            for k in (0..n).filter(|&k| k != j) {
                let log_p = sim[k] - lse;
                p[j * n + k] = log_p.exp();
                if l[k] == l[j] {
                    pos -= log_p as f64;
                    np += 1;
                } else {
                    let omp = (1.0 - p[j * n + k]).clamp(EPS as f32, 1.0);
                    neg -= (omp.ln()) as f64;
                    nn += 1;
                }
            }
            let mut lj = 0.0;
            if np > 0 {
                lj += pos / np as f64;
            }
            if nn > 0 {
                lj += neg / nn as f64;
            }
            total += w[s * n + j] as f64 * lj;
        }
        (total, StepTerms { u, p })
    }
}

impl CustomOp2 for FusedContrastive {
    fn name(&self) -> &'static str {
        "fused-contrastive-loss"
    }

    fn cpu_fwd(
        &self,
        zs: &CpuStorage,
        zl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (rows, h) = zl.shape().dims2()?;
        let (z, w) = (contiguous(zs, zl)?, contiguous(ws, wl)?);
        let m = rows / self.n.max(1);
        if m * self.n != rows || w.len() != rows || self.labels.len() != rows {
            candle_core::bail!(
                "fused contrastive loss: {rows} rows, {} weights, {} labels, {} agents",
                w.len(),
                self.labels.len(),
                self.n
            );
        }
        let total: f64 = (0..m).map(|s| self.step(z, h, w, s).0).sum();
        let loss = (total / rows.max(1) as f64) as f32;
        Ok((CpuStorage::F32(vec![loss]), Shape::from(())))
    }

    fn bwd(
        &self,
        z: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (rows, h) = z.dims2()?;
        let zv: Vec<f32> = z.flatten_all()?.to_vec1()?;
        let wv: Vec<f32> = w.flatten_all()?.to_vec1()?;
        let g: f32 = grad.to_dtype(DType::F32)?.to_scalar()?;
        let n = self.n;
        let m = rows / n.max(1);
        let scale = g / rows.max(1) as f32;
        let inv_chi = 1.0 / self.chi;
        let mut dz = vec![0.0f32; rows * h];
        for s in 0..m {
            let (_, t) = self.step(&zv, h, &wv, s);
            let l = &self.labels[s * n..(s + 1) * n];
            // dL/ds_jk.
            let mut ds = vec![0.0f32; n * n];
            for j in 0..n {
                let c = wv[s * n + j] * scale;
                let np = (0..n).filter(|&k| k != j && l[k] == l[j]).count();
                let nn = (0..n).filter(|&k| l[k] != l[j]).count();
                let r = |k: usize| {
                    let pk = t.p[j * n + k];
                    let omp = 1.0 - pk;
                    if omp > EPS as f32 && omp <= 1.0 {
                        pk / omp
                    } else {
                        0.0
                    }
                };
                let sum_r: f32 = (0..n).filter(|&k| l[k] != l[j]).map(r).sum();
                for k in (0..n).filter(|&k| k != j) {
                    let pk = t.p[j * n + k];
                    let mut d = 0.0f32;
                    if np > 0 {
                        d += pk - if l[k] == l[j] { 1.0 / np as f32 } else { 0.0 };
                    }
                    if nn > 0 {
                        let own = if l[k] != l[j] { r(k) } else { 0.0 };
                        d += (own - pk * sum_r) / nn as f32;
                    }
                    ds[j * n + k] = c * d;
                }
            }
            // dL/du_j = (1/χ)·Σ_k (ds_jk + ds_kj)·u_k, then through the
            // normalisation.
            for j in 0..n {
                let mut du = vec![0.0f32; h];
                for k in (0..n).filter(|&k| k != j) {
                    let a = (ds[j * n + k] + ds[k * n + j]) * inv_chi;
                    for (d, uk) in du.iter_mut().zip(&t.u[k * h..(k + 1) * h]) {
                        *d += a * uk;
                    }
                }
                let row = s * n + j;
                let zj = &zv[row * h..(row + 1) * h];
                let sq: f32 = zj.iter().map(|v| v * v).sum();
                let out = &mut dz[row * h..(row + 1) * h];
                if sq > (EPS * EPS) as f32 {
                    let norm = sq.sqrt();
                    let uj = &t.u[j * h..(j + 1) * h];
                    let dot: f32 = uj.iter().zip(&du).map(|(a, b)| a * b).sum();
                    for ((o, d), u) in out.iter_mut().zip(&du).zip(uj) {
                        *o = (d - u * dot) / norm;
                    }
                } else {
                    for (o, d) in out.iter_mut().zip(&du) {
                        *o = d / EPS as f32;
                    }
                }
            }
        }
        let dz = Tensor::from_vec(dz, (rows, h), z.device())?;
        Ok((Some(dz), None))
    }
}

/// The `f32` elements of a contiguous tensor's storage.
fn contiguous<'a>(s: &'a CpuStorage, l: &Layout) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("fused contrastive loss: f32 tensors only");
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("fused contrastive loss: contiguous inputs only"),
    }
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
    fn group_cosines_split_pairs_by_label() {
        // One env-step of three agents in 2-D: 0 and 1 parallel (cos 1),
        // 2 orthogonal to both (cos 0); a second step all antiparallel
        // pairs (cos −1) across groups.
        let latent = [1.0, 0.0, 2.0, 0.0, 0.0, 3.0, 1.0, 0.0, -1.0, 0.0, 1.0, 0.0];
        let labels = [0, 0, 1, 0, 1, 2];
        let c = GroupCosines::of(&latent, 2, &labels, 3);
        assert_eq!((c.within_n, c.cross_n), (1, 5));
        assert!((c.mean_within() - 1.0).abs() < 1e-12);
        // Cross: (0,2) 0, (1,2) 0, (3,4) −1, (3,5) 1, (4,5) −1.
        assert!((c.cross - (-1.0)).abs() < 1e-12, "{}", c.cross);
        assert!(GroupCosines::of(&latent, 2, &[0; 6], 3)
            .mean_cross()
            .is_nan());
    }

    #[test]
    fn contrastive_loss_by_hand() {
        let dev = Device::Cpu;
        // One step, three agents: 0 and 1 grouped, 2 alone.
        let h = [[1.0f32, 0.0], [0.6, 0.8], [0.0, 1.0]];
        let labels = [0u8, 0, 1];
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
        let labels = [0u8, 0, 1, 1];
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
        let masks = ContrastMasks::new(&[0u8, 0, 1], 3, &dev).unwrap();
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
        for labels in [[0u8, 1], [0, 0]] {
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

    #[test]
    fn the_fused_loss_is_the_reference_loss_value_and_gradient() {
        use rand::{Rng, SeedableRng};
        let dev = Device::Cpu;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        for (m, n, h, labels) in [
            (
                3usize,
                4usize,
                6usize,
                vec![0u8, 0, 1, 1, 0, 1, 2, 2, 0, 0, 0, 0],
            ),
            (2, 5, 3, vec![0, 1, 0, 2, 1, 3, 3, 3, 3, 0]),
        ] {
            let mut z: Vec<f32> = (0..m * n * h).map(|_| rng.gen_range(-1.0..1.0)).collect();
            // One latent of zeros (the norm's floor).
            z[h..2 * h].fill(0.0);
            let w: Vec<f32> = (0..m * n).map(|_| rng.gen_range(0.0..2.0)).collect();
            let masks = ContrastMasks::new(&labels, n, &dev).unwrap();
            let wt = Tensor::from_vec(w, (m, n), &dev).unwrap();
            let var = candle_core::Var::from_tensor(
                &Tensor::from_vec(z.clone(), (m * n, h), &dev).unwrap(),
            )
            .unwrap();
            let loss = |t: &Tensor, k: Kernels| {
                advantage_weighted_contrastive_loss(t, &masks, &wt, 0.5, k).unwrap()
            };
            let lf = loss(var.as_tensor(), Kernels::Fused);
            let lr = loss(var.as_tensor(), Kernels::Reference);
            let (a, b): (f32, f32) = (lf.to_scalar().unwrap(), lr.to_scalar().unwrap());
            assert!((a - b).abs() < 1e-5 * (1.0 + b.abs()), "value {a} vs {b}");
            let grad = |l: Tensor| -> Vec<f32> {
                let g = l.backward().unwrap();
                g.get(var.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap()
            };
            let (gf, gr) = (grad(lf), grad(lr));
            for (i, (x, y)) in gf.iter().zip(&gr).enumerate() {
                assert!(
                    (x - y).abs() < 1e-4 * (1.0 + y.abs()),
                    "grad {i}: fused {x}, reference {y}"
                );
            }
            // Central differences on the fused loss, away from the floor.
            for i in (2 * h..m * n * h).step_by(3) {
                let at = |d: f32| -> f32 {
                    let mut x = z.clone();
                    x[i] += d;
                    loss(
                        &Tensor::from_vec(x, (m * n, h), &dev).unwrap(),
                        Kernels::Fused,
                    )
                    .to_scalar()
                    .unwrap()
                };
                let e = 1e-2;
                let fd = (at(e) - at(-e)) / (2.0 * e);
                assert!(
                    (fd - gf[i]).abs() < 2e-3 + 2e-2 * fd.abs(),
                    "coordinate {i}: fd {fd}, backward {}",
                    gf[i]
                );
            }
        }
    }
}
