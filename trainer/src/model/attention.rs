//! The GCN message's attention half, eq. (16)–(18) after the first GCN
//! layers, as one op: from the first layers' outputs `H = [H_q | H_k]` to
//! the message `m`, in two implementations like the other small ops
//! ([`super::ops`]).
//!
//! Per agent, with `N = NODES` nodes, `H` hidden and `D` output features:
//!
//! - `q₀ = W_q2·(Â[0]·H_q) + b_q2` (the ego node's query, `D`);
//! - `k_n = W_k2·(Â[n]·H_k) + b_k2` for every node (`N × D`);
//! - `s_n = k_n·q₀ / √D`;
//! - `α = softmax(s)` over the nodes the softmax sees (the neighbours, or
//!   with `self_after` every present node), then `α_n = 0` for the ego
//!   node and absent slots;
//! - `m = [α_1·Δx_1, α_1·Δy_1, …, α_K·Δx_K, α_K·Δy_K]`.
//!
//! The graph data (`Â`, which slots are present, the neighbours' offsets)
//! is packed per node into one `[B, N, GRAPH_COLS]` tensor, built once per
//! rollout ([`pack_graph`]). `Â[n, m] = 0` whenever node `m` is absent, so
//! the first layers' outputs at absent nodes never reach the message and
//! need no mask.
//!
//! Fused ([`Kernels::Fused`], CPU): one pass per agent forward, and one
//! backward pass that recomputes the per-agent intermediates (a few hundred
//! floats) instead of keeping them, writing `dH` and the summed `dW₂`.
//! Reference: the same function in candle's ops (narrow, matmul, masked
//! softmax), which is what the fused pass is checked against.

use super::ops::{f32_slice, linear, row_major, Activation, Kernels};
use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor, D};
use swarmpilot_runtime::actor::{EgoGraph, GCN_HIDDEN, GCN_OUT, NODES};

/// Columns of one node's row in the packed graph data: `Â[n, 0..N]`,
/// present (1/0), neighbour (1/0: present and not the ego node), `Δx`,
/// `Δy` (the neighbour's offset; 0 for the ego node and absent slots).
pub const GRAPH_COLS: usize = NODES + 4;

const PRESENT: usize = NODES;
const NEIGHBOUR: usize = NODES + 1;
const OFFSET: usize = NODES + 2;

/// Appends one agent's packed graph rows (`NODES × GRAPH_COLS`) to `out`.
pub fn pack_graph(g: &EgoGraph, out: &mut Vec<f32>) {
    for n in 0..NODES {
        out.extend_from_slice(&g.a_hat[n]);
        let p = g.present[n];
        out.push(if p { 1.0 } else { 0.0 });
        let nb = p && n > 0;
        out.push(if nb { 1.0 } else { 0.0 });
        let (dx, dy) = if nb {
            (g.x[n][1], g.x[n][2])
        } else {
            (0.0, 0.0)
        };
        out.push(dx);
        out.push(dy);
    }
}

/// The message `[B, 2·(N−1)]` from `h` `[B, N, 2H]` (the query layer's
/// outputs, then the key layer's, after ReLU), the second layers packed as
/// `w2` `[2D, H+1]` (rows `0..D`: `[W_q2 | b_q2]`; rows `D..2D`:
/// `[W_k2 | b_k2]`) and the packed `graph` `[B, N, GRAPH_COLS]`.
pub fn ego_attention(
    h: &Tensor,
    w2: &Tensor,
    graph: &Tensor,
    self_after: bool,
    k: Kernels,
) -> Result<Tensor> {
    let shapes = Shapes::of(h.dims(), w2.dims(), graph.dims())?;
    if k == Kernels::Fused && h.device().is_cpu() && (shapes.h, shapes.d) == (GCN_HIDDEN, GCN_OUT) {
        return h.apply_op3(w2, graph, EgoAttention { self_after, shapes });
    }
    reference(h, w2, graph, self_after, shapes)
}

/// The dimensions of one call, checked once.
#[derive(Clone, Copy, Debug)]
struct Shapes {
    b: usize,
    n: usize,
    h: usize,
    d: usize,
}

impl Shapes {
    fn of(h: &[usize], w2: &[usize], graph: &[usize]) -> Result<Self> {
        let bad = || {
            candle_core::Error::Msg(format!(
                "ego-attention: h {h:?}, w2 {w2:?}, graph {graph:?} (want [B, {NODES}, 2H], [2D, H+1], [B, {NODES}, {GRAPH_COLS}])"
            ))
        };
        let (&[b, n, h2], &[d2, h1], &[bg, ng, c]) = (h, w2, graph) else {
            return Err(bad());
        };
        if n != NODES || h2 % 2 != 0 || d2 % 2 != 0 || h1 != h2 / 2 + 1 {
            return Err(bad());
        }
        if bg != b || ng != n || c != GRAPH_COLS {
            return Err(bad());
        }
        Ok(Shapes {
            b,
            n,
            h: h2 / 2,
            d: d2 / 2,
        })
    }
}

/// candle's ops: the reference implementation.
fn reference(
    h: &Tensor,
    w2: &Tensor,
    graph: &Tensor,
    self_after: bool,
    s: Shapes,
) -> Result<Tensor> {
    let Shapes { b, n, h: hd, d } = s;
    let r = Kernels::Reference;
    let hq = h.narrow(2, 0, hd)?.contiguous()?;
    let hk = h.narrow(2, hd, hd)?.contiguous()?;
    let a_hat = graph.narrow(2, 0, n)?.contiguous()?; // [B, N, N]
    let col = |c: usize| -> Result<Tensor> { graph.narrow(2, c, 1)?.squeeze(2) };
    let (present, neighbours) = (col(PRESENT)?, col(NEIGHBOUR)?);
    let offsets = graph.narrow(1, 1, n - 1)?.narrow(2, OFFSET, 2)?; // [B, K, 2]
    let part = |row: usize, c: usize, w: usize| w2.narrow(0, row, d)?.narrow(1, c, w);
    let (wq, bq) = (part(0, 0, hd)?, part(0, hd, 1)?.squeeze(1)?);
    let (wk, bk) = (part(d, 0, hd)?, part(d, hd, 1)?.squeeze(1)?);
    // q₀ = W_q2·(Â[0]·H_q) + b_q2, [B, D].
    let a0 = a_hat.narrow(1, 0, 1)?.contiguous()?; // [B, 1, N]
    let q0 = linear(
        &a0.matmul(&hq)?.squeeze(1)?,
        &wq,
        &bq,
        Activation::Identity,
        r,
    )?;
    // k_n = W_k2·(Â[n]·H_k) + b_k2, [B, N, D].
    let ak = a_hat.matmul(&hk)?.reshape((b * n, hd))?;
    let keys = linear(&ak, &wk, &bk, Activation::Identity, r)?.reshape((b, n, d))?;
    let scores = keys
        .matmul(&q0.unsqueeze(2)?)?
        .squeeze(2)?
        .affine(1.0 / (d as f64).sqrt(), 0.0)?;
    let seen = if self_after {
        present
    } else {
        neighbours.clone()
    };
    let neg = Tensor::full(-1e30f32, scores.shape(), scores.device())?;
    let masked = seen.gt(0.5)?.where_cond(&scores, &neg)?;
    let alpha = candle_nn::ops::softmax(&masked, D::Minus1)?.mul(&neighbours)?;
    let alpha_nb = alpha.narrow(1, 1, n - 1)?.unsqueeze(2)?; // [B, K, 1]
    offsets.broadcast_mul(&alpha_nb)?.reshape((b, 2 * (n - 1)))
}

/// The fused op of [`ego_attention`] (the runtime's widths:
/// `H = GCN_HIDDEN`, `D = GCN_OUT`).
struct EgoAttention {
    self_after: bool,
    shapes: Shapes,
}

type Hv = [f32; GCN_HIDDEN];
type Dv = [f32; GCN_OUT];

/// The second layers, unpacked from `w2` once per call: rows for the
/// backward pass, columns for the forward pass (so that both are
/// axpy-shaped loops over a 16-float vector, which vectorise).
struct Weights {
    wq: [Hv; GCN_OUT],
    wk: [Hv; GCN_OUT],
    wq_t: [Dv; GCN_HIDDEN],
    wk_t: [Dv; GCN_HIDDEN],
    bq: Dv,
    bk: Dv,
}

impl Weights {
    fn unpack(w2: &[f32]) -> Self {
        let hw = GCN_HIDDEN + 1;
        let mut w = Weights {
            wq: [[0.0; GCN_HIDDEN]; GCN_OUT],
            wk: [[0.0; GCN_HIDDEN]; GCN_OUT],
            wq_t: [[0.0; GCN_OUT]; GCN_HIDDEN],
            wk_t: [[0.0; GCN_OUT]; GCN_HIDDEN],
            bq: [0.0; GCN_OUT],
            bk: [0.0; GCN_OUT],
        };
        for o in 0..GCN_OUT {
            let (q, k) = (
                &w2[o * hw..(o + 1) * hw],
                &w2[(GCN_OUT + o) * hw..(GCN_OUT + o + 1) * hw],
            );
            w.wq[o].copy_from_slice(&q[..GCN_HIDDEN]);
            w.wk[o].copy_from_slice(&k[..GCN_HIDDEN]);
            w.bq[o] = q[GCN_HIDDEN];
            w.bk[o] = k[GCN_HIDDEN];
            for j in 0..GCN_HIDDEN {
                w.wq_t[j][o] = q[j];
                w.wk_t[j][o] = k[j];
            }
        }
        w
    }
}

/// `y += a·x` over a fixed-width vector.
#[inline(always)]
fn axpy<const L: usize>(y: &mut [f32; L], a: f32, x: &[f32; L]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}

/// `W·x + b` with `W` given by its columns `w_t`.
#[inline(always)]
fn affine(w_t: &[Dv; GCN_HIDDEN], b: &Dv, x: &Hv) -> Dv {
    let mut out = *b;
    for (col, &xj) in w_t.iter().zip(x) {
        axpy(&mut out, xj, col);
    }
    out
}

/// One agent's forward intermediates.
struct Agent {
    /// `Â[0]·H_q`.
    aq: Hv,
    /// `q₀`.
    q0: Dv,
    /// `Â[n]·H_k` per node.
    ak: [Hv; NODES],
    /// `k_n` per node.
    keys: [Dv; NODES],
    /// The softmax's weights (0 outside what it sees).
    p: [f32; NODES],
}

/// One agent's first-layer rows `[N][2H]` as query and key halves.
#[inline(always)]
fn halves(h: &[f32], m: usize) -> (&Hv, &Hv) {
    let row = &h[m * 2 * GCN_HIDDEN..(m + 1) * 2 * GCN_HIDDEN];
    let q = row[..GCN_HIDDEN].try_into().expect("H floats");
    let k = row[GCN_HIDDEN..].try_into().expect("H floats");
    (q, k)
}

impl EgoAttention {
    /// The column of the packed graph that says what the softmax sees.
    fn seen_col(&self) -> usize {
        if self.self_after {
            PRESENT
        } else {
            NEIGHBOUR
        }
    }

    /// The forward pass of one agent (`h`: its `N × 2H` rows, `g`: its
    /// `N × GRAPH_COLS` rows).
    #[inline(always)]
    fn agent(&self, w: &Weights, h: &[f32], g: &[f32]) -> Agent {
        let a = |r: usize, c: usize| g[r * GRAPH_COLS + c];
        let mut aq = [0.0f32; GCN_HIDDEN];
        let mut ak = [[0.0f32; GCN_HIDDEN]; NODES];
        for m in 0..NODES {
            let (hq, hk) = halves(h, m);
            axpy(&mut aq, a(0, m), hq);
            for (r, akr) in ak.iter_mut().enumerate() {
                axpy(akr, a(r, m), hk);
            }
        }
        let q0 = affine(&w.wq_t, &w.bq, &aq);
        let mut keys = [[0.0f32; GCN_OUT]; NODES];
        for (k, x) in keys.iter_mut().zip(&ak) {
            *k = affine(&w.wk_t, &w.bk, x);
        }
        let scale = 1.0 / (GCN_OUT as f32).sqrt();
        let seen = self.seen_col();
        let mut p = [0.0f32; NODES];
        let mut max = f32::NEG_INFINITY;
        for r in 0..NODES {
            if a(r, seen) > 0.5 {
                let s: f32 = keys[r].iter().zip(&q0).map(|(k, q)| k * q).sum::<f32>() * scale;
                p[r] = s;
                max = max.max(s);
            }
        }
        let mut z = 0.0f32;
        for (r, pr) in p.iter_mut().enumerate() {
            if a(r, seen) > 0.5 {
                *pr = (*pr - max).exp();
                z += *pr;
            }
        }
        if z > 0.0 {
            p.iter_mut().for_each(|v| *v /= z);
        }
        Agent {
            aq,
            q0,
            ak,
            keys,
            p,
        }
    }

    /// The messages of all agents into `out` (`[B][2K]`).
    #[inline(always)]
    fn forward_all(&self, h: &[f32], w2: &[f32], g: &[f32], out: &mut [f32]) {
        let w = Weights::unpack(w2);
        let (hs, gs, k) = (NODES * 2 * GCN_HIDDEN, NODES * GRAPH_COLS, NODES - 1);
        for (i, o) in out.chunks_exact_mut(2 * k).enumerate() {
            let gi = &g[i * gs..(i + 1) * gs];
            let ag = self.agent(&w, &h[i * hs..(i + 1) * hs], gi);
            for nb in 0..k {
                let c = (nb + 1) * GRAPH_COLS;
                let alpha = ag.p[nb + 1] * gi[c + NEIGHBOUR];
                o[2 * nb] = alpha * gi[c + OFFSET];
                o[2 * nb + 1] = alpha * gi[c + OFFSET + 1];
            }
        }
    }

    /// The backward pass of all agents: `dh` (`[B][N][2H]`, zeroed) and
    /// `dw2` (`[2D][H+1]`, zeroed) from the graph rows followed by each
    /// agent's output gradient (`gg`, `[B][N·GRAPH_COLS + 2K]`).
    #[inline(always)]
    fn backward_all(&self, h: &[f32], w2: &[f32], gg: &[f32], dh: &mut [f32], dw2: &mut [f32]) {
        let w = Weights::unpack(w2);
        let (hs, gs, k) = (NODES * 2 * GCN_HIDDEN, NODES * GRAPH_COLS, NODES - 1);
        let row = gs + 2 * k;
        let scale = 1.0 / (GCN_OUT as f32).sqrt();
        let mut dwq = [[0.0f32; GCN_HIDDEN]; GCN_OUT];
        let mut dwk = [[0.0f32; GCN_HIDDEN]; GCN_OUT];
        let (mut dbq, mut dbk) = ([0.0f32; GCN_OUT], [0.0f32; GCN_OUT]);
        for (i, dhi) in dh.chunks_exact_mut(hs).enumerate() {
            let all = &gg[i * row..(i + 1) * row];
            let (g, dm) = (&all[..gs], &all[gs..]);
            let ag = self.agent(&w, &h[i * hs..(i + 1) * hs], g);
            // dα_r (neighbours only: α is zeroed elsewhere), then through
            // the softmax: ds_r = p_r·(dα_r − Σ_j p_j·dα_j).
            let mut dalpha = [0.0f32; NODES];
            for r in 1..NODES {
                let c = r * GRAPH_COLS;
                dalpha[r] = g[c + NEIGHBOUR]
                    * (dm[2 * (r - 1)] * g[c + OFFSET] + dm[2 * (r - 1) + 1] * g[c + OFFSET + 1]);
            }
            let mean: f32 = ag.p.iter().zip(&dalpha).map(|(p, da)| p * da).sum();
            let mut dq0 = [0.0f32; GCN_OUT];
            let mut daq = [0.0f32; GCN_HIDDEN];
            let mut dak = [[0.0f32; GCN_HIDDEN]; NODES];
            let mut any = false;
            for r in 0..NODES {
                let ds = ag.p[r] * (dalpha[r] - mean) * scale;
                if ds == 0.0 {
                    continue;
                }
                any = true;
                axpy(&mut dq0, ds, &ag.keys[r]);
                // dk_r = ds·q₀; the key layer: dW_k += dk ⊗ ak, db_k += dk,
                // dak = W_kᵀ·dk.
                for o in 0..GCN_OUT {
                    let dko = ds * ag.q0[o];
                    axpy(&mut dwk[o], dko, &ag.ak[r]);
                    dbk[o] += dko;
                    axpy(&mut dak[r], dko, &w.wk[o]);
                }
            }
            if !any {
                continue;
            }
            for o in 0..GCN_OUT {
                axpy(&mut dwq[o], dq0[o], &ag.aq);
                dbq[o] += dq0[o];
                axpy(&mut daq, dq0[o], &w.wq[o]);
            }
            // Aggregations: dH_q[m] = Â[0, m]·daq, dH_k[m] = Σ_r Â[r, m]·dak_r.
            for m in 0..NODES {
                let out = &mut dhi[m * 2 * GCN_HIDDEN..(m + 1) * 2 * GCN_HIDDEN];
                let (oq, ok) = out.split_at_mut(GCN_HIDDEN);
                let oq: &mut Hv = oq.try_into().expect("H floats");
                let ok: &mut Hv = ok.try_into().expect("H floats");
                axpy(oq, g[m], &daq);
                for (r, dakr) in dak.iter().enumerate() {
                    axpy(ok, g[r * GRAPH_COLS + m], dakr);
                }
            }
        }
        let hw = GCN_HIDDEN + 1;
        for o in 0..GCN_OUT {
            dw2[o * hw..o * hw + GCN_HIDDEN].copy_from_slice(&dwq[o]);
            dw2[o * hw + GCN_HIDDEN] = dbq[o];
            let r = (GCN_OUT + o) * hw;
            dw2[r..r + GCN_HIDDEN].copy_from_slice(&dwk[o]);
            dw2[r + GCN_HIDDEN] = dbk[o];
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn forward_avx2(&self, h: &[f32], w2: &[f32], g: &[f32], out: &mut [f32]) {
        self.forward_all(h, w2, g, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn backward_avx2(
        &self,
        h: &[f32],
        w2: &[f32],
        gg: &[f32],
        dh: &mut [f32],
        dw2: &mut [f32],
    ) {
        self.backward_all(h, w2, gg, dh, dw2)
    }
}

/// Whether the CPU runs the AVX2 + FMA versions (never off x86-64).
fn avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// The three operands of a fused op in row-major order.
fn operands<'a>(
    name: &'static str,
    ops: [(&'a CpuStorage, &Layout); 3],
) -> Result<[std::borrow::Cow<'a, [f32]>; 3]> {
    let [a, b, c] = ops;
    Ok([
        row_major(f32_slice(a.0, name)?, a.1),
        row_major(f32_slice(b.0, name)?, b.1),
        row_major(f32_slice(c.0, name)?, c.1),
    ])
}

impl CustomOp3 for EgoAttention {
    fn name(&self) -> &'static str {
        "fused-ego-attention"
    }

    fn cpu_fwd(
        &self,
        sh: &CpuStorage,
        lh: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sg: &CpuStorage,
        lg: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let b = self.shapes.b;
        let [h, w2, g] = operands(self.name(), [(sh, lh), (sw, lw), (sg, lg)])?;
        let k = NODES - 1;
        let mut out = vec![0.0f32; b * 2 * k];
        if avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                self.forward_avx2(&h, &w2, &g, &mut out)
            };
        } else {
            self.forward_all(&h, &w2, &g, &mut out);
        }
        Ok((CpuStorage::F32(out), Shape::from((b, 2 * k))))
    }

    fn bwd(
        &self,
        h: &Tensor,
        w2: &Tensor,
        graph: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Shapes { b, n, h: hd, d } = self.shapes;
        // The graph and the incoming gradient travel as one operand.
        let gg = Tensor::cat(&[graph.reshape((b, n * GRAPH_COLS))?, grad.clone()], 1)?;
        let both = h.apply_op3_no_bwd(
            w2,
            &gg,
            &EgoAttentionGrad {
                fwd: EgoAttention {
                    self_after: self.self_after,
                    shapes: self.shapes,
                },
            },
        )?;
        let nh = b * n * 2 * hd;
        let dh = both.narrow(0, 0, nh)?.reshape((b, n, 2 * hd))?;
        let dw2 = both
            .narrow(0, nh, 2 * d * (hd + 1))?
            .reshape((2 * d, hd + 1))?;
        Ok((
            h.track_op().then_some(dh),
            w2.track_op().then_some(dw2),
            None,
        ))
    }
}

/// The backward pass of [`EgoAttention`]: from `h`, `w2` and the graph
/// rows followed by the output's gradient, `[dH (B·N·2H) | dW₂ (2D·(H+1))]`.
struct EgoAttentionGrad {
    fwd: EgoAttention,
}

impl CustomOp3 for EgoAttentionGrad {
    fn name(&self) -> &'static str {
        "fused-ego-attention-grad"
    }

    fn cpu_fwd(
        &self,
        sh: &CpuStorage,
        lh: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sg: &CpuStorage,
        lg: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let b = self.fwd.shapes.b;
        let [h, w2, gg] = operands(self.name(), [(sh, lh), (sw, lw), (sg, lg)])?;
        let nh = b * NODES * 2 * GCN_HIDDEN;
        let mut out = vec![0.0f32; nh + 2 * GCN_OUT * (GCN_HIDDEN + 1)];
        let (dh, dw2) = out.split_at_mut(nh);
        if avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                self.fwd.backward_avx2(&h, &w2, &gg, dh, dw2)
            };
        } else {
            self.fwd.backward_all(&h, &w2, &gg, dh, dw2);
        }
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ops::tests::{check, rand_tensor};
    use candle_core::Device;
    use swarmpilot_runtime::actor::ego_graph;
    use swarmpilot_runtime::quant::synthetic_observations;

    /// Packed graphs of synthetic observations (every neighbour count).
    fn graphs(b: usize, seed: u64) -> Tensor {
        let mut g = Vec::new();
        for (o, _) in synthetic_observations(seed, b) {
            pack_graph(&ego_graph(&o), &mut g);
        }
        Tensor::from_vec(g, (b, NODES, GRAPH_COLS), &Device::Cpu).unwrap()
    }

    #[test]
    fn fused_attention_matches_the_reference_and_finite_differences() {
        for self_after in [false, true] {
            let g = graphs(12, 3);
            let h = rand_tensor(&[12, NODES, 2 * GCN_HIDDEN], 1, false)
                .relu()
                .unwrap();
            let w2 = rand_tensor(&[2 * GCN_OUT, GCN_HIDDEN + 1], 2, false);
            check(
                &[h, w2],
                |t, k| ego_attention(&t[0], &t[1], &g, self_after, k).unwrap(),
                2e-3,
            );
        }
    }

    #[test]
    fn bad_shapes_are_errors() {
        let g = graphs(4, 1);
        let h = rand_tensor(&[4, NODES, 6], 1, false);
        let w2 = rand_tensor(&[8, 4], 2, false);
        for k in [Kernels::Fused, Kernels::Reference] {
            assert!(ego_attention(&h, &rand_tensor(&[8, 3], 2, false), &g, false, k).is_err());
            assert!(ego_attention(&h, &w2, &graphs(3, 1), false, k).is_err());
            let odd = rand_tensor(&[4, NODES, 5], 1, false);
            assert!(ego_attention(&odd, &w2, &g, false, k).is_err());
        }
    }
}
