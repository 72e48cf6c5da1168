//! The networks' hot small operations, each in two implementations: candle's
//! built-in ops ([`Kernels::Reference`]) and fused CPU kernels written as
//! candle custom ops with their own backward ([`Kernels::Fused`], the
//! default). The two compute the same functions; the fused ones exist
//! because candle's CPU versions of these shapes spend their time in
//! allocation, dispatch and strided loops, not arithmetic (measured on the
//! PPO update at batch 4096, this project's 2-core Xeon, one thread):
//!
//! - [`linear`]: a dense layer, bias and activation as one op over
//!   candle's own `gemm` crate. Written with candle's ops it is two
//!   matmuls (the bias as `1·bᵀ`), an addition and a ReLU, each with a
//!   fresh buffer, and ReLU's backward is `ge` + `to_dtype` + `mul` over a
//!   `zeros_like`: ≈1 ms per 4096×64 activation, 25× its forward.
//! - [`relu`]: the same ReLU on its own, backward in one pass.
//! - [`bmm`]: a batched product of tiny matrices (the GCN's 5×5 by 5×16
//!   per agent). candle calls `gemm` once per matrix, 0.3–1.1 ms for 4096
//!   of them; this is one loop over the batch that reads transposed
//!   operands through their strides (no copy) and skips the gradient of an
//!   operand that is graph data.
//! - [`gram`]: `g·gᵀ` per batch entry (the critic's group attention
//!   scores, the contrastive loss's similarities): each dot product once,
//!   and the backward pass `(dS + dSᵀ)·G`.
//!
//! On devices other than the CPU (CUDA) the fused kernels do not exist and
//! the reference ops run whatever [`Kernels`] says. Every fused op has a
//! finite-difference gradient check and a check against its reference
//! (below); `mappo::tests::fused_kernels_update_like_the_reference_ops`
//! compares whole PPO updates (losses, diagnostics, every parameter).

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor,
};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;

/// Which implementation of the ops in this module the networks use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Kernels {
    /// Fused CPU kernels with their own backward (candle's ops on other
    /// devices).
    #[default]
    Fused,
    /// candle's built-in ops only: the plain version, to check the fused
    /// one against.
    Reference,
}

impl Kernels {
    fn fused_on(self, t: &Tensor) -> bool {
        self == Kernels::Fused && t.device().is_cpu()
    }
}

/// Products with at most this many multiply-adds per matrix (`m·k·n`) go
/// to [`bmm`]'s loop; larger ones to candle's `gemm`.
pub const BMM_SMALL_MACS: usize = 4096;

/// `max(x, 0)` element-wise; the gradient passes where `x ≥ 0` (candle's
/// convention, so both implementations agree at 0).
pub fn relu(x: &Tensor, k: Kernels) -> Result<Tensor> {
    if !k.fused_on(x) {
        return x.relu();
    }
    x.apply_op1(Relu)
}

/// The batched matrix product `a·b` of `[B, m, k]` and `[B, k, n]` tensors
/// (any strides: pass `x.transpose(1, 2)` for `xᵀ`), `[B, m, n]`.
pub fn bmm(a: &Tensor, b: &Tensor, k: Kernels) -> Result<Tensor> {
    let (ba, m, ka) = a.dims3()?;
    let (bb, kb, n) = b.dims3()?;
    if !k.fused_on(a) || ba != bb || ka != kb || m * ka * n > BMM_SMALL_MACS {
        // candle's matmul wants contiguous inner dimensions or a plain
        // transpose; it reports shape errors itself.
        return a.matmul(b);
    }
    a.apply_op2(b, Bmm)
}

/// The activation fused into [`linear`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// None: `y = x·Wᵀ + b`.
    Identity,
    /// `y = max(x·Wᵀ + b, 0)`.
    Relu,
}

/// A dense layer `act(x·Wᵀ + b)` of `x` `[rows, i]`, `w` `[o, i]`, `b`
/// `[o]`: `[rows, o]`.
///
/// Fused: one GEMM, then the bias and the activation in one pass; the backward pass masks the gradient once and runs
/// two GEMMs and a column sum. Reference: candle's `matmul`, the bias as a
/// rank-one product `1·bᵀ` (its gradient a GEMM rather than candle's
/// strided reduction of a broadcast), `relu`.
///
/// At a pre-activation of exactly 0 the fused ReLU passes no gradient
/// (it only keeps its output, and `y = 0` there either way) where candle's
/// passes all of it; both are subgradients, and the two agree everywhere
/// else.
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor, act: Activation, k: Kernels) -> Result<Tensor> {
    linear_data_prefix(x, w, b, act, 0, k)
}

/// [`linear`] for an input whose first `data_cols` columns are data (no
/// gradient flows into them, like the observation part of the actor's
/// `[o | m | z]`): the fused backward pass computes `dx` only for the
/// columns after them (the columns before are zeros), a product with
/// `i − data_cols` columns instead of `i`. Reference: [`linear`].
pub fn linear_data_prefix(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    act: Activation,
    data_cols: usize,
    k: Kernels,
) -> Result<Tensor> {
    if !k.fused_on(x) || x.dtype() != DType::F32 {
        let (rows, o) = (x.dim(0)?, w.dim(0)?);
        let ones = Tensor::ones((rows, 1), x.dtype(), x.device())?;
        let y = x.matmul(&w.t()?)?.add(&ones.matmul(&b.reshape((1, o))?)?)?;
        return match act {
            Activation::Identity => Ok(y),
            Activation::Relu => y.relu(),
        };
    }
    x.apply_op3(w, b, Linear { act, data_cols })
}

/// `C = A·B` `[m, n]`, row-major, for operands with their own strides
/// `(offset, row stride, column stride)`.
fn gemm_f32(
    (m, n, k): (usize, usize, usize),
    a: &[f32],
    (a_off, a_rs, a_cs): (usize, usize, usize),
    b: &[f32],
    (b_off, b_rs, b_cs): (usize, usize, usize),
) -> Result<Vec<f32>> {
    if m * n == 0 || k == 0 {
        return Ok(vec![0.0; m * n]);
    }
    let last =
        |off: usize, rs: usize, cs: usize, r: usize, c: usize| off + (r - 1) * rs + (c - 1) * cs;
    if last(a_off, a_rs, a_cs, m, k) >= a.len() || last(b_off, b_rs, b_cs, k, n) >= b.len() {
        return Err(candle_core::Error::Msg(
            "fused-linear: operand out of bounds".into(),
        ));
    }
    let mut c: Vec<f32> = Vec::with_capacity(m * n);
    // SAFETY: every element gemm reads (a: off + r·rs + c·cs for r < m,
    // c < k; b likewise for k × n) was checked to be in bounds above; it
    // writes each of the m·n elements of `c`'s spare capacity once
    // (`read_dst = false`: nothing is read from it), so all are initialised
    // when the length is set.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.spare_capacity_mut().as_mut_ptr() as *mut f32,
            1,
            n as isize,
            false,
            a.as_ptr().add(a_off),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr().add(b_off),
            b_cs as isize,
            b_rs as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
        c.set_len(m * n);
    }
    Ok(c)
}

/// The strides of a 2-D layout.
fn strides2(l: &Layout, op: &'static str) -> Result<(usize, usize, usize)> {
    match l.stride() {
        [r, c] => Ok((l.start_offset(), *r, *c)),
        _ => Err(candle_core::Error::Msg(format!("{op}: 2-D operands"))),
    }
}

/// The fused dense layer of [`linear`].
struct Linear {
    act: Activation,
    /// Leading columns of `x` that get no gradient ([`linear_data_prefix`]).
    data_cols: usize,
}

impl CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        "fused-linear"
    }

    fn cpu_fwd(
        &self,
        sx: &CpuStorage,
        lx: &Layout,
        sw: &CpuStorage,
        lw: &Layout,
        sb: &CpuStorage,
        lb: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let name = self.name();
        let (rows, i) = lx.shape().dims2()?;
        let (o, iw) = lw.shape().dims2()?;
        let ob = lb.shape().dims1()?;
        if i != iw || o != ob {
            return Err(candle_core::Error::Msg(format!(
                "{name}: x {:?}, weight {:?}, bias {:?}",
                lx.shape(),
                lw.shape(),
                lb.shape()
            )));
        }
        let (x, w) = (f32_slice(sx, name)?, f32_slice(sw, name)?);
        let bias = row_major(f32_slice(sb, name)?, lb);
        // x·Wᵀ (W [o, i] read as Wᵀ [i, o] through its strides) into
        // a fresh buffer, then the bias and the activation in one pass.
        let (w_off, w_r, w_c) = strides2(lw, name)?;
        let mut y = gemm_f32((rows, o, i), x, strides2(lx, name)?, w, (w_off, w_c, w_r))?;
        if o > 0 {
            match self.act {
                Activation::Identity => y.chunks_exact_mut(o).for_each(|r| {
                    r.iter_mut().zip(bias.iter()).for_each(|(v, b)| *v += b);
                }),
                Activation::Relu => y.chunks_exact_mut(o).for_each(|r| {
                    r.iter_mut()
                        .zip(bias.iter())
                        .for_each(|(v, b)| *v = (*v + b).max(0.0));
                }),
            }
        }
        Ok((CpuStorage::F32(y), Shape::from((rows, o))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        y: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let dz = match self.act {
            Activation::Identity => grad.clone(),
            Activation::Relu => y.apply_op2_no_bwd(grad, &ReluGrad { from_output: true })?,
        };
        let (rows, i) = x.dims2()?;
        let dx = if !x.track_op() {
            None
        } else if self.data_cols == 0 || self.data_cols >= i {
            Some(dz.matmul(w)?)
        } else {
            let c = self.data_cols;
            let part = dz.matmul(&w.narrow(1, c, i - c)?.contiguous()?)?;
            let zeros = Tensor::zeros((rows, c), dz.dtype(), dz.device())?;
            Some(Tensor::cat(&[&zeros, &part], 1)?)
        };
        let dw = if w.track_op() {
            Some(dz.t()?.matmul(x)?)
        } else {
            None
        };
        let db = if b.track_op() {
            Some(dz.apply_op1_no_bwd(&ColumnSum)?)
        } else {
            None
        };
        Ok((dx, dw, db))
    }
}

/// The sums of the columns of a `[rows, o]` tensor, `[o]`.
struct ColumnSum;

impl CustomOp1 for ColumnSum {
    fn name(&self) -> &'static str {
        "fused-column-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (rows, o) = l.shape().dims2()?;
        let v = f32_slice(s, self.name())?;
        let mut acc = vec![0.0f32; o];
        if rows * o > 0 {
            for row in row_major(v, l).chunks_exact(o) {
                acc.iter_mut().zip(row).for_each(|(s, &x)| *s += x);
            }
        }
        Ok((CpuStorage::F32(acc), Shape::from(o)))
    }
}

/// The Gram matrices `g·gᵀ` of `g` `[B, n, d]`: `[B, n, n]` (the critic's
/// group attention scores, the contrastive loss's similarities).
///
/// Fused: each dot product once (the result is exactly symmetric), eight
/// partial sums over `d`; the backward pass is `dG = (dS + dSᵀ)·G`, one
/// small product instead of two and a transposed copy.
pub fn gram(g: &Tensor, k: Kernels) -> Result<Tensor> {
    let (_, n, d) = g.dims3()?;
    if !k.fused_on(g) || g.dtype() != DType::F32 || n * n * d > BMM_SMALL_MACS {
        return g.matmul(&g.transpose(1, 2)?.contiguous()?);
    }
    g.apply_op1(Gram)
}

/// `Σ_p x_p·y_p` with eight partial sums (vectorised).
#[inline(always)]
fn dot8(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let (xr, yr) = (xc.remainder(), yc.remainder());
    for (xs, ys) in xc.zip(yc) {
        for l in 0..8 {
            acc[l] += xs[l] * ys[l];
        }
    }
    for (l, (a, b)) in xr.iter().zip(yr).enumerate() {
        acc[l] += a * b;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// The Gram matrices of [`gram`].
struct Gram;

impl Gram {
    #[inline(always)]
    fn loops(g: &[f32], (batch, n, d): (usize, usize, usize)) -> Vec<f32> {
        let mut out = vec![0.0f32; batch * n * n];
        for (gb, sb) in g.chunks_exact(n * d).zip(out.chunks_exact_mut(n * n)) {
            for i in 0..n {
                for j in i..n {
                    let v = dot8(&gb[i * d..(i + 1) * d], &gb[j * d..(j + 1) * d]);
                    sb[i * n + j] = v;
                    sb[j * n + i] = v;
                }
            }
        }
        out
    }

    /// [`Gram::loops`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn loops_avx2(g: &[f32], dims: (usize, usize, usize)) -> Vec<f32> {
        Self::loops(g, dims)
    }
}

impl CustomOp1 for Gram {
    fn name(&self) -> &'static str {
        "fused-gram"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (batch, n, d) = l.shape().dims3()?;
        let v = f32_slice(s, self.name())?;
        let g = row_major(v, l);
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2.
            let out = unsafe { Gram::loops_avx2(&g, (batch, n, d)) };
            return Ok((CpuStorage::F32(out), Shape::from((batch, n, n))));
        }
        let out = Gram::loops(&g, (batch, n, d));
        Ok((CpuStorage::F32(out), Shape::from((batch, n, n))))
    }

    fn bwd(&self, g: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let sym = grad.add(&grad.transpose(1, 2)?)?;
        Ok(Some(sym.apply_op2_no_bwd(g, &Bmm)?))
    }
}

/// The `f32` slice of a CPU storage.
pub(crate) fn f32_slice<'a>(s: &'a CpuStorage, op: &'static str) -> Result<&'a [f32]> {
    match s {
        CpuStorage::F32(v) => Ok(v),
        _ => Err(candle_core::Error::Msg(format!("{op}: f32 tensors only"))),
    }
}

/// The elements of a tensor in row-major order: its own slice when it is
/// contiguous, a copy gathered through its strides otherwise.
pub(crate) fn row_major<'a>(v: &'a [f32], l: &Layout) -> Cow<'a, [f32]> {
    if let Some((a, b)) = l.contiguous_offsets() {
        return Cow::Borrowed(&v[a..b]);
    }
    let dims = l.dims();
    let stride = l.stride();
    let n: usize = dims.iter().product();
    let mut out = Vec::with_capacity(n);
    let mut idx = vec![0usize; dims.len()];
    let mut off = l.start_offset();
    for _ in 0..n {
        out.push(v[off]);
        // Advance the multi-index, last dimension fastest.
        for d in (0..dims.len()).rev() {
            idx[d] += 1;
            off += stride[d];
            if idx[d] < dims[d] {
                break;
            }
            off -= stride[d] * dims[d];
            idx[d] = 0;
        }
    }
    Cow::Owned(out)
}

struct Relu;

impl CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "fused-relu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, self.name())?;
        let out: Vec<f32> = row_major(x, l).iter().map(|v| v.max(0.0)).collect();
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(arg.apply_op2_no_bwd(
            grad,
            &ReluGrad { from_output: false },
        )?))
    }
}

/// The gradient of a ReLU with candle's arithmetic (`g·1`, `g·0`): from
/// its input `x`, `grad · [x ≥ 0]` (candle's convention at 0); from its
/// output `y` (`from_output`), `grad · [y > 0]`.
struct ReluGrad {
    from_output: bool,
}

impl CustomOp2 for ReluGrad {
    fn name(&self) -> &'static str {
        "fused-relu-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, g) = (f32_slice(s1, self.name())?, f32_slice(s2, self.name())?);
        if l1.shape() != l2.shape() {
            return Err(candle_core::Error::Msg(format!(
                "{}: shapes {:?} and {:?}",
                self.name(),
                l1.shape(),
                l2.shape()
            )));
        }
        let from_output = self.from_output;
        let mask = |(&x, g): (&f32, f32)| {
            let on = if from_output { x > 0.0 } else { x >= 0.0 };
            g * if on { 1.0 } else { 0.0 }
        };
        let out: Vec<f32> = row_major(x, l1)
            .iter()
            .zip(row_major(g, l2).iter().copied())
            .map(mask)
            .collect();
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// A 3-D operand of [`Bmm`]: its data, start offset and strides.
#[derive(Clone, Copy)]
struct View<'a> {
    v: &'a [f32],
    off: usize,
    s: [usize; 3],
}

impl<'a> View<'a> {
    fn new(v: &'a [f32], l: &Layout) -> Result<Self> {
        let s = l.stride();
        if s.len() != 3 {
            return Err(candle_core::Error::Msg("fused-bmm: 3-D operands".into()));
        }
        Ok(View {
            v,
            off: l.start_offset(),
            s: [s[0], s[1], s[2]],
        })
    }
}

/// `c = a·b` for every batch entry; `c` is `[B, m, n]`, row-major. Every
/// element is summed over `p = 0, 1, …` in order from 0 (the layout only
/// changes which loop runs), so results do not depend on the strides or on
/// the instruction set.
fn bmm_kernel(
    a: View<'_>,
    b: View<'_>,
    (batch, m, k, n): (usize, usize, usize, usize),
) -> Result<Vec<f32>> {
    let mut c = vec![0.0f32; batch * m * n];
    if batch * m * n == 0 || k == 0 {
        return Ok(c);
    }
    let last = |v: &View<'_>, d: [usize; 3]| {
        v.off + (d[0] - 1) * v.s[0] + (d[1] - 1) * v.s[1] + (d[2] - 1) * v.s[2]
    };
    if last(&a, [batch, m, k]) >= a.v.len() || last(&b, [batch, k, n]) >= b.v.len() {
        return Err(candle_core::Error::Msg(
            "fused-bmm: operand out of bounds".into(),
        ));
    }
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2; every index the loops read was checked
        // above (the largest one of each operand is in bounds).
        unsafe { bmm_avx2(a, b, (batch, m, k, n), &mut c) };
        return Ok(c);
    }
    // SAFETY: as above.
    unsafe { bmm_loops(a, b, (batch, m, k, n), &mut c) };
    Ok(c)
}

/// [`bmm_loops`] compiled for AVX2 (the same arithmetic, wider vectors).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bmm_avx2(a: View<'_>, b: View<'_>, dims: (usize, usize, usize, usize), c: &mut [f32]) {
    // SAFETY: the caller's contract.
    unsafe { bmm_loops(a, b, dims, c) }
}

/// The loops of [`bmm_kernel`].
///
/// # Safety
/// Every index `off + b·s0 + i·s1 + j·s2` of both operands within their
/// dimensions must be in bounds, and `c` must hold `batch·m·n` values.
#[inline(always)]
unsafe fn bmm_loops(
    a: View<'_>,
    b: View<'_>,
    (_batch, m, k, n): (usize, usize, usize, usize),
    c: &mut [f32],
) {
    let (pa, pb) = (a.v.as_ptr(), b.v.as_ptr());
    for (bi, cb) in c.chunks_exact_mut(m * n).enumerate() {
        // SAFETY (every read below): in bounds by the caller's contract.
        let at_a =
            |i: usize, p: usize| unsafe { *pa.add(a.off + bi * a.s[0] + i * a.s[1] + p * a.s[2]) };
        let b_row = b.off + bi * b.s[0];
        if n == 1 {
            // A matrix-vector product: the rows accumulate side by side.
            for p in 0..k {
                let bp = unsafe { *pb.add(b_row + p * b.s[1]) };
                for (i, ci) in cb.iter_mut().enumerate() {
                    *ci += at_a(i, p) * bp;
                }
            }
        } else if b.s[2] == 1 {
            // Rows of b are contiguous: c[i, :] += a[i, p]·b[p, :], an axpy
            // the compiler vectorises (unrolled for the widths the networks
            // use).
            let row = |p: usize| unsafe { pb.add(b_row + p * b.s[1]) };
            match n {
                4 => unsafe { axpy_rows::<4>(cb, k, &at_a, &row) },
                16 => unsafe { axpy_rows::<16>(cb, k, &at_a, &row) },
                64 => unsafe { axpy_rows::<64>(cb, k, &at_a, &row) },
                _ => {
                    for (i, crow) in cb.chunks_exact_mut(n).enumerate() {
                        for p in 0..k {
                            let aip = at_a(i, p);
                            let r = unsafe { std::slice::from_raw_parts(row(p), n) };
                            for (cj, &bv) in crow.iter_mut().zip(r) {
                                *cj += aip * bv;
                            }
                        }
                    }
                }
            }
        } else {
            // b through a transpose (or other strides): the same axpy with
            // strided reads, the columns accumulating side by side.
            for (i, crow) in cb.chunks_exact_mut(n).enumerate() {
                for p in 0..k {
                    let aip = at_a(i, p);
                    let base = b_row + p * b.s[1];
                    for (j, cj) in crow.iter_mut().enumerate() {
                        *cj += aip * unsafe { *pb.add(base + j * b.s[2]) };
                    }
                }
            }
        }
    }
}

/// `c[i, :] += a(i, p)·b_p[:]` for rows of width `N`.
///
/// # Safety
/// `row(p)` must point at `N` readable values for every `p < k`.
#[inline(always)]
unsafe fn axpy_rows<const N: usize>(
    c: &mut [f32],
    k: usize,
    a: &impl Fn(usize, usize) -> f32,
    row: &impl Fn(usize) -> *const f32,
) {
    for (i, crow) in c.chunks_exact_mut(N).enumerate() {
        let crow: &mut [f32; N] = crow.try_into().expect("rows of N");
        for p in 0..k {
            let aip = a(i, p);
            // SAFETY: the caller's contract.
            let r: &[f32; N] = unsafe { &*(row(p) as *const [f32; N]) };
            for j in 0..N {
                crow[j] += aip * r[j];
            }
        }
    }
}

/// The batched product of [`bmm`] for small matrices.
struct Bmm;

impl CustomOp2 for Bmm {
    fn name(&self) -> &'static str {
        "fused-bmm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (ba, m, k) = l1.shape().dims3()?;
        let (bb, kb, n) = l2.shape().dims3()?;
        if ba != bb || k != kb {
            return Err(candle_core::Error::Msg(format!(
                "{}: shapes {:?} and {:?}",
                self.name(),
                l1.shape(),
                l2.shape()
            )));
        }
        let a = View::new(f32_slice(s1, self.name())?, l1)?;
        let b = View::new(f32_slice(s2, self.name())?, l2)?;
        let c = bmm_kernel(a, b, (ba, m, k, n))?;
        Ok((CpuStorage::F32(c), Shape::from((ba, m, n))))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        // dA = dC·Bᵀ, dB = Aᵀ·dC; operands that are graph data (no
        // variable behind them) get none.
        let da = if a.track_op() {
            Some(grad.apply_op2_no_bwd(&b.transpose(1, 2)?, &Bmm)?)
        } else {
            None
        };
        let db = if b.track_op() {
            Some(a.transpose(1, 2)?.apply_op2_no_bwd(grad, &Bmm)?)
        } else {
            None
        };
        Ok((da, db))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::{Rng, SeedableRng};

    pub(crate) fn rand_tensor(shape: &[usize], seed: u64, away_from_zero: bool) -> Tensor {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n)
            .map(|_| {
                let x: f32 = rng.gen_range(-1.0..1.0);
                if away_from_zero {
                    x.signum() * (0.1 + x.abs())
                } else {
                    x
                }
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        flat(a)
            .iter()
            .zip(flat(b))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// Checks `d(Σ w·f(x))/dx` from backward against central differences
    /// in every coordinate of every input, and the fused values and
    /// gradients against the reference ones.
    pub(crate) fn check(inputs: &[Tensor], f: impl Fn(&[Tensor], Kernels) -> Tensor, tol: f32) {
        let vars: Vec<Var> = inputs
            .iter()
            .map(|t| Var::from_tensor(t).unwrap())
            .collect();
        let ts: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let out = f(&ts, Kernels::Fused);
        let w = rand_tensor(out.dims(), 99, false);
        let loss =
            |ts: &[Tensor], k: Kernels| -> Tensor { f(ts, k).mul(&w).unwrap().sum_all().unwrap() };
        let fused = loss(&ts, Kernels::Fused);
        let reference = loss(&ts, Kernels::Reference);
        let (lf, lr): (f32, f32) = (fused.to_scalar().unwrap(), reference.to_scalar().unwrap());
        assert!(
            (lf - lr).abs() <= 1e-5 * (1.0 + lr.abs()),
            "value {lf} vs {lr}"
        );
        let gf = fused.backward().unwrap();
        let gr = reference.backward().unwrap();
        let eps = 1e-2f32;
        for (vi, t) in ts.iter().enumerate() {
            let g_fused = gf.get(t).expect("a gradient");
            let g_ref = gr.get(t).expect("a reference gradient");
            let d = max_abs_diff(g_fused, g_ref);
            assert!(
                d <= 1e-5,
                "input {vi}: fused and reference gradients differ by {d}"
            );
            let g = flat(g_fused);
            let x0 = flat(t);
            for (i, &gi) in g.iter().enumerate() {
                let at = |delta: f32| -> f32 {
                    let mut x = x0.clone();
                    x[i] += delta;
                    let mut moved = ts.to_vec();
                    moved[vi] = Tensor::from_vec(x, t.dims(), &Device::Cpu).unwrap();
                    loss(&moved, Kernels::Fused).to_scalar().unwrap()
                };
                let fd = (at(eps) - at(-eps)) / (2.0 * eps);
                assert!(
                    (fd - gi).abs() <= tol * (1.0 + fd.abs()),
                    "input {vi} element {i}: backward {gi}, finite difference {fd}, dims {:?}",
                    t.dims()
                );
            }
        }
    }

    #[test]
    fn relu_gradient() {
        // Away from the kink, where finite differences are exact.
        let x = rand_tensor(&[7, 9], 1, true);
        check(&[x], |t, k| relu(&t[0], k).unwrap(), 1e-3);
    }

    #[test]
    fn relu_agrees_with_candle_at_zero_and_on_strided_input() {
        let x = Tensor::new(
            &[[-1.0f32, 0.0, -0.0, 2.0], [3.0, -4.0, 0.5, 0.0]],
            &Device::Cpu,
        )
        .unwrap();
        let v = Var::from_tensor(&x).unwrap();
        for input in [v.as_tensor().clone(), v.as_tensor().t().unwrap()] {
            let f = relu(&input, Kernels::Fused).unwrap();
            let r = relu(&input, Kernels::Reference).unwrap();
            assert_eq!(flat(&f), flat(&r));
            let w = rand_tensor(f.dims(), 5, false);
            let gf = f.mul(&w).unwrap().sum_all().unwrap().backward().unwrap();
            let gr = r.mul(&w).unwrap().sum_all().unwrap().backward().unwrap();
            assert_eq!(
                flat(gf.get(v.as_tensor()).unwrap()),
                flat(gr.get(v.as_tensor()).unwrap())
            );
        }
    }

    #[test]
    fn bmm_gradient_plain_and_transposed() {
        let a = rand_tensor(&[3, 4, 5], 2, false);
        let b = rand_tensor(&[3, 5, 6], 3, false);
        check(&[a.clone(), b], |t, k| bmm(&t[0], &t[1], k).unwrap(), 1e-3);
        // a·aᵀ through a strided view, both operands the same variable (the
        // critic's attention scores).
        check(
            &[a],
            |t, k| bmm(&t[0], &t[0].transpose(1, 2).unwrap(), k).unwrap(),
            1e-3,
        );
        // A row view of a larger tensor (the GCN's Â[0]) times a matrix.
        let big = rand_tensor(&[4, 5, 5], 4, false);
        let h = rand_tensor(&[4, 5, 16], 5, false);
        check(
            &[big, h],
            |t, k| bmm(&t[0].narrow(1, 0, 1).unwrap(), &t[1], k).unwrap(),
            1e-3,
        );
    }

    #[test]
    fn gram_gradient() {
        let g = rand_tensor(&[3, 4, 13], 21, false);
        check(&[g], |t, k| gram(&t[0], k).unwrap(), 1e-3);
        // Through a strided view.
        let g = rand_tensor(&[3, 13, 4], 22, false);
        check(
            &[g],
            |t, k| gram(&t[0].transpose(1, 2).unwrap(), k).unwrap(),
            1e-3,
        );
    }

    #[test]
    fn linear_gradient_with_and_without_relu() {
        let x = rand_tensor(&[6, 5], 11, false);
        let w = rand_tensor(&[4, 5], 12, false);
        let b = rand_tensor(&[4], 13, false);
        check(
            &[x.clone(), w.clone(), b.clone()],
            |t, k| linear(&t[0], &t[1], &t[2], Activation::Identity, k).unwrap(),
            1e-3,
        );
        // A bias that keeps every pre-activation away from the kink.
        let b_far = Tensor::new(&[10.0f32, -10.0, 12.0, -12.0], &Device::Cpu).unwrap();
        check(
            &[x.clone(), w.clone(), b_far.clone()],
            |t, k| linear(&t[0], &t[1], &t[2], Activation::Relu, k).unwrap(),
            1e-3,
        );
        // A transposed input view.
        let xt = rand_tensor(&[5, 6], 14, false);
        check(
            &[xt, w, b_far],
            |t, k| linear(&t[0].t().unwrap(), &t[1], &t[2], Activation::Relu, k).unwrap(),
            1e-3,
        );
    }

    #[test]
    fn linear_with_a_data_prefix_has_the_tail_gradient_and_zeros_before_it() {
        // `x = [data | v]`, the data columns a constant: the gradients of
        // `v`, `w` and `b` are those of the plain layer (finite
        // differences, and against the reference through `cat`).
        let data = rand_tensor(&[6, 3], 15, false);
        let v = rand_tensor(&[6, 2], 16, false);
        let w = rand_tensor(&[4, 5], 17, false);
        let b = Tensor::new(&[10.0f32, -10.0, 12.0, -12.0], &Device::Cpu).unwrap();
        for act in [Activation::Identity, Activation::Relu] {
            check(
                &[v.clone(), w.clone(), b.clone()],
                |t, k| {
                    let x = Tensor::cat(&[&data, &t[0]], 1).unwrap();
                    linear_data_prefix(&x, &t[1], &t[2], act, 3, k).unwrap()
                },
                1e-3,
            );
        }
        // The input's own gradient: zeros in the data columns.
        let xv = Var::from_tensor(&Tensor::cat(&[&data, &v], 1).unwrap()).unwrap();
        let y = linear_data_prefix(
            xv.as_tensor(),
            &w,
            &b,
            Activation::Identity,
            3,
            Kernels::Fused,
        )
        .unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        let dx: Vec<Vec<f32>> = g.get(xv.as_tensor()).unwrap().to_vec2().unwrap();
        let full: Vec<Vec<f32>> = Tensor::ones((6, 4), DType::F32, &Device::Cpu)
            .unwrap()
            .matmul(&w)
            .unwrap()
            .to_vec2()
            .unwrap();
        for (r, f) in dx.iter().zip(&full) {
            assert_eq!(&r[..3], &[0.0; 3]);
            for c in 3..5 {
                assert!((r[c] - f[c]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn linear_rejects_mismatched_shapes() {
        let x = rand_tensor(&[6, 5], 1, false);
        let w = rand_tensor(&[4, 3], 2, false);
        let b = rand_tensor(&[4], 3, false);
        for k in [Kernels::Fused, Kernels::Reference] {
            assert!(linear(&x, &w, &b, Activation::Identity, k).is_err());
        }
        let w = rand_tensor(&[4, 5], 2, false);
        let b = rand_tensor(&[3], 3, false);
        for k in [Kernels::Fused, Kernels::Reference] {
            assert!(linear(&x, &w, &b, Activation::Relu, k).is_err());
        }
    }

    #[test]
    fn bmm_skips_gradients_of_data_and_rejects_bad_shapes() {
        let data = rand_tensor(&[2, 3, 3], 6, false);
        let v = Var::from_tensor(&rand_tensor(&[2, 3, 4], 7, false)).unwrap();
        let y = bmm(&data, v.as_tensor(), Kernels::Fused).unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        assert!(g.get(&data).is_none());
        assert!(g.get(v.as_tensor()).is_some());
        let bad = rand_tensor(&[2, 4, 4], 8, false);
        assert!(bmm(&data, &bad, Kernels::Fused).is_err());
        assert!(bmm(&data, &bad, Kernels::Reference).is_err());
        // Larger matrices go to candle's gemm, with the same result.
        let a = rand_tensor(&[2, 20, 30], 9, false);
        let b = rand_tensor(&[2, 30, 40], 10, false);
        let d = max_abs_diff(
            &bmm(&a, &b, Kernels::Fused).unwrap(),
            &bmm(&a, &b, Kernels::Reference).unwrap(),
        );
        assert_eq!(d, 0.0);
    }
}
