//! The group-aware centralised critic of eq. (28)–(33). Training only; it
//! is never exported.
//!
//! One value per env and time step (the team reward is shared, MAPPO's
//! centralised value):
//!
//! - `φ(o_j)`: agent encoder, an MLP with two hidden layers;
//! - (28) `g_k = (1/|G_k|)·Σ_{j∈G_k} φ(o_j)`, pooled with `index_add` over
//!   `(step, label)` segments (candle's `scatter_add` has a wrong backward);
//! - (29) `g̃_k = g_k + W·g_k`;
//! - (30) `β_kh = softmax_h(g̃_k·g̃_h / √d)` over the groups present;
//! - (31) `h_k = Σ_h β_kh·g̃_h`;
//! - (32) `h_grp = (1/K)·Σ_k h_k`;
//! - (33) `V(s) = V_base(s) + σ(w·s + b)·f_grp(h_grp)`, `V_base` and
//!   `f_grp` MLPs with two hidden layers, the gate a learned sigmoid of the
//!   global state.
//!
//! The group tokens are computed once per time step of an env (a row of
//! the batch), not once per agent. With the group branch off
//! (`--no-group-critic`, MAPPO) the critic is `V_base` alone.

use super::ops::{
    self,
    Activation::{Identity, Relu},
    Kernels,
};
use super::{linear, Dense};
use candle_core::{DType, Device, Result, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use swarmpilot_runtime::actor::G_MAX;
use swarmpilot_runtime::{GroupLabel, OBS_DIM};

/// Width of every hidden layer of the critic (on-policy's default).
pub const CRITIC_HIDDEN: usize = 64;

/// An MLP with two ReLU hidden layers.
#[derive(Debug)]
struct Mlp2 {
    l1: Dense,
    l2: Dense,
    out: Option<Dense>,
}

impl Mlp2 {
    fn forward(&self, x: &Tensor, k: Kernels) -> Result<Tensor> {
        let h = self.l1.forward_with(x, Relu, k)?;
        let h = self.l2.forward_with(&h, Relu, k)?;
        match &self.out {
            Some(o) => o.forward_with(&h, Identity, k),
            None => Ok(h),
        }
    }
}

fn mlp2(vb: &VarBuilder<'_>, name: &str, i: usize, out: Option<usize>) -> Result<Mlp2> {
    let h = CRITIC_HIDDEN;
    Ok(Mlp2 {
        l1: linear(vb, &format!("{name}.l1"), i, h)?,
        l2: linear(vb, &format!("{name}.l2"), h, h)?,
        out: match out {
            Some(o) => Some(linear(vb, &format!("{name}.out"), h, o)?),
            None => None,
        },
    })
}

/// The group inputs of a batch of `M` env-steps with `N_u` agents each.
#[derive(Debug)]
pub struct GroupBatch {
    /// Segment of each agent row, `step·G_MAX + label`, `[M·N_u]` (u32).
    pub segment: Tensor,
    /// `1/|G_k|` for present groups, 0 for absent ones, `[M, G_MAX, 1]`.
    pub inv_count: Tensor,
    /// 1 for present groups, 0 for absent ones, `[M, G_MAX]`.
    pub present: Tensor,
    /// The weights of eq. (32)'s average: `1/K` (K groups present) for
    /// present groups, 0 for absent ones, `[M, 1, G_MAX]`.
    pub group_weight: Tensor,
}

impl GroupBatch {
    /// Builds the segments of `labels` (`[M·N_u]`, row-major by step;
    /// labels are clamped to `G_MAX − 1`, as in the actor).
    pub fn new(labels: &[GroupLabel], n_agents: usize, device: &Device) -> Result<Self> {
        let m = labels.len() / n_agents;
        let mut segment = Vec::with_capacity(labels.len());
        let mut count = vec![0u32; m * G_MAX];
        for (i, &l) in labels.iter().enumerate() {
            let s = (i / n_agents) * G_MAX + usize::from(l).min(G_MAX - 1);
            segment.push(s as u32);
            count[s] += 1;
        }
        let inv_count: Vec<f32> = count
            .iter()
            .map(|&c| if c > 0 { 1.0 / c as f32 } else { 0.0 })
            .collect();
        let present: Vec<f32> = count
            .iter()
            .map(|&c| if c > 0 { 1.0 } else { 0.0 })
            .collect();
        let group_weight: Vec<f32> = present
            .chunks_exact(G_MAX)
            .flat_map(|p| {
                let inv_k = 1.0 / p.iter().sum::<f32>().max(1.0);
                p.iter().map(move |&x| x * inv_k)
            })
            .collect();
        Ok(GroupBatch {
            segment: Tensor::from_vec(segment, labels.len(), device)?,
            inv_count: Tensor::from_vec(inv_count, (m, G_MAX, 1), device)?,
            present: Tensor::from_vec(present, (m, G_MAX), device)?,
            group_weight: Tensor::from_vec(group_weight, (m, 1, G_MAX), device)?,
        })
    }
}

/// The critic's parameters (variables named `critic.*`).
#[derive(Debug)]
pub struct GroupCritic {
    /// Whether the group branch of eq. (28)–(33) is used; `false` is the
    /// plain MAPPO critic `V_base(s)`.
    pub group_branch: bool,
    /// The implementation of the small ops ([`Kernels::Fused`] unless set).
    pub kernels: Kernels,
    base: Mlp2,
    phi: Mlp2,
    refine: Dense,
    f_grp: Mlp2,
    gate: Dense,
}

impl GroupCritic {
    /// Creates the variables in `vm`, all zeros (see [`crate::init`]).
    pub fn new(vm: &VarMap, state_dim: usize, group_branch: bool, device: &Device) -> Result<Self> {
        let vb = VarBuilder::from_varmap(vm, DType::F32, device).pp("critic");
        let d = CRITIC_HIDDEN;
        Ok(GroupCritic {
            group_branch,
            kernels: Kernels::default(),
            base: mlp2(&vb, "base", state_dim, Some(1))?,
            phi: mlp2(&vb, "phi", OBS_DIM, None)?,
            refine: linear(&vb, "refine", d, d)?,
            f_grp: mlp2(&vb, "f_grp", d, Some(1))?,
            gate: linear(&vb, "gate", state_dim, 1)?,
        })
    }

    /// The group context `h_grp` of eq. (28)–(32), `[M, d]`, from the
    /// agents' observations `[M·N_u, OBS_DIM]`.
    pub fn group_context(&self, obs: &Tensor, groups: &GroupBatch) -> Result<Tensor> {
        let (m, g) = (groups.present.dim(0)?, G_MAX);
        let d = CRITIC_HIDDEN;
        // (28): φ per agent, summed into its (step, label) segment, ÷ |G_k|.
        let kn = self.kernels;
        let phi = self.phi.forward(obs, kn)?;
        let zeros = Tensor::zeros((m * g, d), DType::F32, obs.device())?;
        let sums = zeros.index_add(&groups.segment, &phi, 0)?;
        let g_k = sums.reshape((m, g, d))?.broadcast_mul(&groups.inv_count)?;
        // (29): residual refinement.
        let g_t = g_k.add(&self.refine.forward_with(&g_k, Identity, kn)?)?;
        // (30): attention over the groups present in the row.
        let scores = ops::gram(&g_t, kn)?.affine(1.0 / (d as f64).sqrt(), 0.0)?; // [M, G, G]
        let mask = groups
            .present
            .unsqueeze(1)?
            .broadcast_as((m, g, g))?
            .gt(0.5)?;
        let neg = Tensor::full(-1e30f32, (m, g, g), obs.device())?;
        let beta = candle_nn::ops::softmax(&mask.where_cond(&scores, &neg)?, D::Minus1)?;
        // (31) and (32): h_grp = Σ_k w_k·Σ_h β_kh·g̃_h with w_k = 1/K for
        // the groups present and 0 for the others, computed as (wᵀ·β)·g̃
        // (the same sum, without the [M, G, d] tensor of every h_k).
        let w_beta = ops::bmm(&groups.group_weight, &beta, kn)?; // [M, 1, G]
        ops::bmm(&w_beta, &g_t, kn)?.squeeze(1)
    }

    /// `V(s)` of eq. (33), `[M]`, for global states `[M, state_dim]` and
    /// the observations and groups of their agents.
    pub fn forward(&self, state: &Tensor, obs: &Tensor, groups: &GroupBatch) -> Result<Tensor> {
        let base = self.base.forward(state, self.kernels)?.squeeze(1)?;
        if !self.group_branch {
            return Ok(base);
        }
        let h = self.group_context(obs, groups)?;
        let f = self.f_grp.forward(&h, self.kernels)?.squeeze(1)?;
        let gate = candle_nn::ops::sigmoid(
            &self
                .gate
                .forward_with(state, Identity, self.kernels)?
                .squeeze(1)?,
        )?;
        base.add(&gate.mul(&f)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::init::orthogonal_init;
    use candle_core::Module;
    use rand::SeedableRng;

    fn setup(group_branch: bool) -> (VarMap, GroupCritic) {
        let vm = VarMap::new();
        let c = GroupCritic::new(&vm, 10, group_branch, &Device::Cpu).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        orthogonal_init(&vm, &mut rng).unwrap();
        (vm, c)
    }

    fn inputs(m: usize, nu: usize, seed: u64) -> (Tensor, Tensor) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let dev = Device::Cpu;
        let s: Vec<f32> = (0..m * 10)
            .map(|_| rand::Rng::gen_range(&mut rng, -1.0..1.0))
            .collect();
        let o: Vec<f32> = (0..m * nu * OBS_DIM)
            .map(|_| rand::Rng::gen_range(&mut rng, -1.0..1.0))
            .collect();
        (
            Tensor::from_vec(s, (m, 10), &dev).unwrap(),
            Tensor::from_vec(o, (m * nu, OBS_DIM), &dev).unwrap(),
        )
    }

    #[test]
    fn group_context_matches_the_equations_by_hand() {
        // Direct evaluation of eq. (28)–(32) for one row with loops, against
        // the batched tensors.
        let (_vm, c) = setup(true);
        let nu = 5;
        let (_, obs) = inputs(1, nu, 1);
        let labels = [2u8, 0, 2, 2, 0];
        let gb = GroupBatch::new(&labels, nu, &Device::Cpu).unwrap();
        let got: Vec<f32> = c
            .group_context(&obs, &gb)
            .unwrap()
            .squeeze(0)
            .unwrap()
            .to_vec1()
            .unwrap();
        let phi: Vec<Vec<f32>> = c.phi.forward(&obs, c.kernels).unwrap().to_vec2().unwrap();
        let d = CRITIC_HIDDEN;
        let mut g_t = Vec::new();
        for k in [0u8, 2] {
            let members: Vec<usize> = (0..nu).filter(|&j| labels[j] == k).collect();
            let mut g = vec![0.0f32; d];
            for &j in &members {
                for i in 0..d {
                    g[i] += phi[j][i] / members.len() as f32;
                }
            }
            let gt = Tensor::from_vec(g.clone(), (1, d), &Device::Cpu).unwrap();
            let wg: Vec<f32> = c
                .refine
                .forward(&gt)
                .unwrap()
                .squeeze(0)
                .unwrap()
                .to_vec1()
                .unwrap();
            g_t.push(g.iter().zip(&wg).map(|(a, b)| a + b).collect::<Vec<f32>>());
        }
        let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
        let mut h_grp = vec![0.0f32; d];
        for k in 0..2 {
            let s: Vec<f32> = (0..2)
                .map(|h| dot(&g_t[k], &g_t[h]) / (d as f32).sqrt())
                .collect();
            let mx = s.iter().cloned().fold(f32::MIN, f32::max);
            let e: Vec<f32> = s.iter().map(|x| (x - mx).exp()).collect();
            let z: f32 = e.iter().sum();
            for h in 0..2 {
                for i in 0..d {
                    h_grp[i] += e[h] / z * g_t[h][i] / 2.0;
                }
            }
        }
        for (a, b) in got.iter().zip(&h_grp) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
    }

    #[test]
    fn value_is_invariant_to_agent_order_and_label_names() {
        let (_vm, c) = setup(true);
        let nu = 4;
        let (s, obs) = inputs(1, nu, 2);
        let dev = Device::Cpu;
        let v = |obs: &Tensor, labels: &[GroupLabel]| -> f32 {
            let gb = GroupBatch::new(labels, nu, &dev).unwrap();
            c.forward(&s, obs, &gb).unwrap().to_vec1::<f32>().unwrap()[0]
        };
        let base = v(&obs, &[0, 1, 0, 3]);
        // Relabel the groups (1 → 2, 3 → 0, 0 → 1): same partition.
        assert!((base - v(&obs, &[1, 2, 1, 0])).abs() < 1e-5);
        // Permute the agents along with their labels.
        let perm = [3usize, 1, 0, 2];
        let rows: Vec<Tensor> = perm.iter().map(|&j| obs.get(j).unwrap()).collect();
        let permuted = Tensor::stack(&rows, 0).unwrap();
        let labels = [0u8, 1, 0, 3];
        let pl: Vec<GroupLabel> = perm.iter().map(|&j| labels[j]).collect();
        assert!((base - v(&permuted, &pl)).abs() < 1e-5);
        // A different partition changes the value.
        assert!((base - v(&obs, &[0, 0, 0, 0])).abs() > 1e-6);
    }

    #[test]
    fn every_critic_parameter_gets_a_gradient() {
        let (vm, c) = setup(true);
        let nu = 3;
        let (s, obs) = inputs(8, nu, 4);
        let labels: Vec<GroupLabel> = (0..8 * nu as u8).map(|i| (i * 7 / 3) % 3).collect();
        let gb = GroupBatch::new(&labels, nu, &Device::Cpu).unwrap();
        let loss = c
            .forward(&s, &obs, &gb)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        let data = vm.data().lock().unwrap();
        assert_eq!(data.len(), 6 + 4 + 2 + 6 + 2, "base, φ, W, f_grp, gate");
        for (name, var) in data.iter() {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{name}: no gradient"));
            let n: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
            assert!(n > 0.0, "{name}: zero gradient");
        }
    }

    #[test]
    fn without_the_group_branch_it_is_the_base_critic() {
        let (_vm, c) = setup(false);
        let (s, obs) = inputs(3, 2, 5);
        let gb = GroupBatch::new(&[0, 1, 0, 0, 1, 1], 2, &Device::Cpu).unwrap();
        let v: Vec<f32> = c.forward(&s, &obs, &gb).unwrap().to_vec1().unwrap();
        let b: Vec<f32> = c
            .base
            .forward(&s, c.kernels)
            .unwrap()
            .squeeze(1)
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(v, b);
    }
}
