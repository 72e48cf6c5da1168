//! The pieces of the PPO update, one function per equation: generalised
//! advantage estimation (34), the clipped surrogate (15), the clipped value
//! loss (35) on normalised values, the diagonal Gaussian policy in the
//! pre-squash space, and the standard diagnostics (approximate KL, clip
//! fraction, explained variance).
//!
//! Policy distribution: a diagonal Gaussian `N(μ, σ²)` over the pre-squash
//! action `u ∈ ℝ²`, with the actor's `μ` and a learned, state-independent
//! `log σ`; the environment receives `squash(u)` (`tanh`, and `(tanh + 1)/2`
//! for the speed). Rollouts store `u`, so the probability ratio of PPO
//! needs no change-of-variables term: the squash's Jacobian does not depend
//! on the parameters and cancels. The entropy bonus is the Gaussian's.

use candle_core::{Result, Tensor, D};

/// Advantages and returns of a rollout by generalised advantage estimation,
/// eq. (34): `δ_t = r_t + γ·V(s_{t+1})·(1 − d_t) − V(s_t)`,
/// `A_t = δ_t + γλ·(1 − d_t)·A_{t+1}`, `R_t = A_t + V(s_t)`.
///
/// `rewards`, `values` and `dones` are `[T][n]` (time-major, one column per
/// agent or env); `dones[t][i]` says the episode ended with step `t` (no
/// bootstrapping across it); `next_value` is `V(s_T)` per column. Episodes
/// cut by the time limit are treated as ended: with auto-reset the state
/// after the cut is not kept, the usual approximation (CleanRL's).
pub fn generalized_advantages(
    rewards: &[Vec<f32>],
    values: &[Vec<f32>],
    dones: &[Vec<bool>],
    next_value: &[f32],
    gamma: f32,
    lambda: f32,
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let t_len = rewards.len();
    let n = next_value.len();
    let mut adv = vec![vec![0.0f32; n]; t_len];
    let mut last = vec![0.0f32; n];
    for t in (0..t_len).rev() {
        for i in 0..n {
            let not_done = if dones[t][i] { 0.0 } else { 1.0 };
            let v_next = if t + 1 < t_len {
                values[t + 1][i]
            } else {
                next_value[i]
            };
            let delta = rewards[t][i] + gamma * v_next * not_done - values[t][i];
            last[i] = delta + gamma * lambda * not_done * last[i];
            adv[t][i] = last[i];
        }
    }
    let returns = adv
        .iter()
        .zip(values)
        .map(|(a, v)| a.iter().zip(v).map(|(a, v)| a + v).collect())
        .collect();
    (adv, returns)
}

/// Log-density of a diagonal Gaussian, summed over the last dimension:
/// `Σ_k −½((u_k − μ_k)/σ_k)² − log σ_k − ½·log 2π`. `u`, `mean`: `[B, K]`;
/// `log_std`: `[K]`.
pub fn gaussian_log_prob(u: &Tensor, mean: &Tensor, log_std: &Tensor) -> Result<Tensor> {
    let k = mean.dim(D::Minus1)? as f64;
    let z = u.sub(mean)?.broadcast_div(&log_std.exp()?)?;
    let quad = z.sqr()?.sum(D::Minus1)?.affine(-0.5, 0.0)?;
    let norm = log_std
        .sum_all()?
        .affine(-1.0, -0.5 * k * (2.0 * std::f64::consts::PI).ln())?;
    quad.broadcast_add(&norm)
}

/// Entropy of a diagonal Gaussian, `Σ_k log σ_k + ½·K·(1 + log 2π)`.
pub fn gaussian_entropy(log_std: &Tensor) -> Result<Tensor> {
    let k = log_std.dim(0)? as f64;
    log_std
        .sum_all()?
        .affine(1.0, 0.5 * k * (1.0 + (2.0 * std::f64::consts::PI).ln()))
}

/// PPO's clipped surrogate objective as a loss, eq. (15):
/// `−mean(min(ρ·A, clip(ρ, 1 − ε, 1 + ε)·A))` with `ρ = exp(log π − log π_old)`.
pub fn clipped_surrogate_loss(
    log_ratio: &Tensor,
    advantages: &Tensor,
    clip: f64,
) -> Result<Tensor> {
    let ratio = log_ratio.exp()?;
    let unclipped = ratio.mul(advantages)?;
    let clipped = ratio.clamp(1.0 - clip, 1.0 + clip)?.mul(advantages)?;
    unclipped.minimum(&clipped)?.mean_all()?.neg()
}

/// The value loss of eq. (35) with MAPPO's value clipping, on normalised
/// values: `mean(max((V − R)², (V_old + clip(V − V_old, −ε, ε) − R)²))`.
pub fn clipped_value_loss(
    values: &Tensor,
    old_values: &Tensor,
    returns: &Tensor,
    clip: f64,
) -> Result<Tensor> {
    let unclipped = values.sub(returns)?.sqr()?;
    let v_clip = old_values.add(&values.sub(old_values)?.clamp(-clip, clip)?)?;
    let clipped = v_clip.sub(returns)?.sqr()?;
    unclipped.maximum(&clipped)?.mean_all()
}

/// The diagnostics of one minibatch.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// Approximate KL divergence `mean((ρ − 1) − log ρ)` (Schulman's k3).
    pub approx_kl: f64,
    /// Fraction of samples with `|ρ − 1| > ε`.
    pub clip_fraction: f64,
}

/// Approximate KL and clip fraction from the log-ratios of a minibatch.
pub fn ratio_stats(log_ratio: &[f32], clip: f64) -> UpdateStats {
    if log_ratio.is_empty() {
        return UpdateStats::default();
    }
    let n = log_ratio.len() as f64;
    let (mut kl, mut clipped) = (0.0f64, 0.0f64);
    for &lr in log_ratio {
        let lr = lr as f64;
        let r = lr.exp();
        kl += (r - 1.0) - lr;
        if (r - 1.0).abs() > clip {
            clipped += 1.0;
        }
    }
    UpdateStats {
        approx_kl: kl / n,
        clip_fraction: clipped / n,
    }
}

/// Explained variance `1 − Var(R − V)/Var(R)`: 1 for a perfect critic, 0
/// for one that predicts the mean, NaN when the returns do not vary.
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let var = |x: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = x.collect();
        let m = v.iter().sum::<f64>() / v.len().max(1) as f64;
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len().max(1) as f64
    };
    let vr = var(&mut returns.iter().map(|&r| r as f64));
    if vr == 0.0 {
        return f64::NAN;
    }
    let vd = var(&mut returns.iter().zip(values).map(|(&r, &v)| (r - v) as f64));
    1.0 - vd / vr
}

/// Running normalisation of value targets (MAPPO's ValueNorm): debiased
/// exponential moving averages of the mean and the mean square.
#[derive(Clone, Debug, PartialEq)]
pub struct ValueNorm {
    /// Weight of the past in the moving averages (on-policy: 0.99999).
    pub beta: f64,
    /// Floor of the variance.
    pub epsilon: f64,
    mean: f64,
    mean_sq: f64,
    debias: f64,
}

impl ValueNorm {
    /// A fresh normaliser (identity until the first update).
    pub fn new(beta: f64, epsilon: f64) -> Self {
        ValueNorm {
            beta,
            epsilon,
            mean: 0.0,
            mean_sq: 0.0,
            debias: 0.0,
        }
    }

    /// Folds a batch of targets into the statistics.
    pub fn update(&mut self, x: &[f32]) {
        if x.is_empty() {
            return;
        }
        let n = x.len() as f64;
        let m = x.iter().map(|&v| v as f64).sum::<f64>() / n;
        let sq = x.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>() / n;
        self.mean = self.beta * self.mean + (1.0 - self.beta) * m;
        self.mean_sq = self.beta * self.mean_sq + (1.0 - self.beta) * sq;
        self.debias = self.beta * self.debias + (1.0 - self.beta);
    }

    /// Debiased mean and variance.
    pub fn mean_var(&self) -> (f64, f64) {
        if self.debias == 0.0 {
            return (0.0, 1.0);
        }
        let d = self.debias.max(self.epsilon);
        let mean = self.mean / d;
        let var = (self.mean_sq / d - mean * mean).max(self.epsilon);
        (mean, var)
    }

    /// `(x − mean)/std`.
    pub fn normalize(&self, x: f32) -> f32 {
        let (m, v) = self.mean_var();
        ((x as f64 - m) / v.sqrt()) as f32
    }

    /// `x·std + mean`.
    pub fn denormalize(&self, x: f32) -> f32 {
        let (m, v) = self.mean_var();
        (x as f64 * v.sqrt() + m) as f32
    }

    /// The raw statistics `(mean, mean_sq, debias)`, for checkpoints.
    pub fn state(&self) -> [f64; 3] {
        [self.mean, self.mean_sq, self.debias]
    }

    /// Restores the raw statistics of [`ValueNorm::state`].
    pub fn set_state(&mut self, s: [f64; 3]) {
        [self.mean, self.mean_sq, self.debias] = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn gae_by_hand() {
        // One column, T = 3, γ = 0.9, λ = 0.5, episode ends after step 1.
        // δ2 = 1 + 0.9·4 − 3 = 1.6; A2 = 1.6.
        // δ1 = 2 + 0 − 2 = 0 (done); A1 = 0.
        // δ0 = 0 + 0.9·2 − 1 = 0.8; A0 = 0.8 + 0.45·0 = 0.8.
        let (a, r) = generalized_advantages(
            &[vec![0.0], vec![2.0], vec![1.0]],
            &[vec![1.0], vec![2.0], vec![3.0]],
            &[vec![false], vec![true], vec![false]],
            &[4.0],
            0.9,
            0.5,
        );
        let a: Vec<f32> = a.iter().map(|v| v[0]).collect();
        for (x, y) in a.iter().zip([0.8, 0.0, 1.6]) {
            assert!((x - y).abs() < 1e-6, "{a:?}");
        }
        assert!((r[2][0] - 4.6).abs() < 1e-6);
        // λ = 1, no dones: A_t is the discounted return minus V.
        let (a, _) = generalized_advantages(
            &[vec![1.0], vec![1.0]],
            &[vec![0.0], vec![0.0]],
            &[vec![false], vec![false]],
            &[0.0],
            0.5,
            1.0,
        );
        assert!((a[0][0] - 1.5).abs() < 1e-6);
    }

    #[test]
    fn gaussian_log_prob_and_entropy_by_hand() {
        let dev = Device::Cpu;
        let u = Tensor::new(&[[1.0f32, 0.0]], &dev).unwrap();
        let mu = Tensor::new(&[[0.0f32, 0.0]], &dev).unwrap();
        let ls = Tensor::new(&[0.0f32, (2.0f32).ln()], &dev).unwrap();
        // −½·1 − 0 − ½log2π  +  −0 − log 2 − ½log2π.
        let want = -0.5 - 2.0f32.ln() - (2.0 * std::f32::consts::PI).ln();
        let lp: Vec<f32> = gaussian_log_prob(&u, &mu, &ls).unwrap().to_vec1().unwrap();
        assert!((lp[0] - want).abs() < 1e-5, "{lp:?} vs {want}");
        let h: f32 = gaussian_entropy(&ls).unwrap().to_scalar().unwrap();
        let want_h = 2.0f32.ln() + (1.0 + (2.0 * std::f32::consts::PI).ln());
        assert!((h - want_h).abs() < 1e-5);
    }

    #[test]
    fn surrogate_and_value_losses_by_hand() {
        let dev = Device::Cpu;
        // ρ = e^0.5 ≈ 1.65 with A = 1: clipped at 1.2 → loss −1.2;
        // ρ = e^−0.5 ≈ 0.61 with A = −1: min(−0.61, −0.8) = −0.8 → +0.8.
        let lr = Tensor::new(&[0.5f32, -0.5], &dev).unwrap();
        let adv = Tensor::new(&[1.0f32, -1.0], &dev).unwrap();
        let l: f32 = clipped_surrogate_loss(&lr, &adv, 0.2)
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!((l - (-(1.2 - 0.8) / 2.0)).abs() < 1e-5, "{l}");
        // V = 2, V_old = 0, R = 2: unclipped 0, clipped (0.2 − 2)² = 3.24.
        let v = Tensor::new(&[2.0f32], &dev).unwrap();
        let vo = Tensor::new(&[0.0f32], &dev).unwrap();
        let r = Tensor::new(&[2.0f32], &dev).unwrap();
        let vl: f32 = clipped_value_loss(&v, &vo, &r, 0.2)
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!((vl - 3.24).abs() < 1e-5, "{vl}");
    }

    #[test]
    fn diagnostics() {
        let s = ratio_stats(&[0.0, 0.0, 1.0, -1.0], 0.2);
        assert!((s.clip_fraction - 0.5).abs() < 1e-12);
        let kl = ((1f64.exp() - 1.0 - 1.0) + ((-1f64).exp() - 1.0 + 1.0)) / 4.0;
        assert!((s.approx_kl - kl).abs() < 1e-9);
        assert!((explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-12);
        assert!(explained_variance(&[2.0, 2.0, 2.0], &[1.0, 2.0, 3.0]).abs() < 1e-12);
        assert!(explained_variance(&[0.0; 3], &[5.0; 3]).is_nan());
    }

    #[test]
    fn value_norm_tracks_and_inverts() {
        let mut n = ValueNorm::new(0.9, 1e-5);
        assert_eq!(n.normalize(3.0), 3.0, "identity before any update");
        for _ in 0..200 {
            n.update(&[8.0, 12.0]);
        }
        let (m, v) = n.mean_var();
        assert!((m - 10.0).abs() < 1e-6 && (v - 4.0).abs() < 1e-4, "{m} {v}");
        assert!((n.normalize(12.0) - 1.0).abs() < 1e-4);
        assert!((n.denormalize(n.normalize(7.3)) - 7.3).abs() < 1e-5);
        let mut copy = ValueNorm::new(0.9, 1e-5);
        copy.set_state(n.state());
        assert_eq!(copy, n);
    }
}
