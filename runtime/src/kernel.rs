//! The int8 matrix–vector product every dense layer runs on.
//!
//! `out[r] = Σ_c w[r·cols + c]·x[c]` with `w` the raw bytes of int8 weights
//! (borrowed from the blob, row-major) and `x` an int8 activation vector,
//! summed in int32. Integer sums are exact, so every implementation gives
//! the same result. With the `dsp` feature on an Arm target (Cortex-M4/M7,
//! Armv7E-M) the input is expanded once into sign-extended 16-bit pairs and
//! two rows at a time go through `SXTB16` + `SMLAD` (CMSIS-NN's scheme, about
//! 1.75 instructions per MAC in the inner loop); elsewhere it is plain Rust.

/// Columns processed per block by the Arm kernel (its expanded-input buffer
/// is `COL_BLOCK / 2` words, 128 bytes of stack).
pub const COL_BLOCK: usize = 64;

/// `Σ w[i]·x[i]` over `min(w.len(), x.len())` elements, in int32.
///
/// Eight independent partial sums let LLVM keep the loop in vector
/// registers (the sum is exact, so the order does not matter).
#[inline]
pub fn dot_i8(w: &[u8], x: &[i8]) -> i32 {
    let n = w.len().min(x.len());
    let (w, x) = (&w[..n], &x[..n]);
    let mut acc = [0i32; 8];
    let mut wc = w.chunks_exact(8);
    let mut xc = x.chunks_exact(8);
    for (a, b) in (&mut wc).zip(&mut xc) {
        for k in 0..8 {
            acc[k] += (a[k] as i8 as i16 as i32) * (b[k] as i16 as i32);
        }
    }
    let tail: i32 = wc
        .remainder()
        .iter()
        .zip(xc.remainder())
        .map(|(&w, &x)| (w as i8 as i32) * (x as i32))
        .sum();
    acc.iter().sum::<i32>() + tail
}

/// `out[r] = Σ_c w[r·cols + c]·x[c]` for `r < out.len()`, `c < cols`.
/// `w` must hold `out.len()·cols` bytes and `x` `cols` values; shorter
/// inputs are treated as zero-padded (no panic).
#[inline]
pub fn matvec_i8(w: &[u8], cols: usize, x: &[i8], out: &mut [i32]) {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        if w.len() >= out.len() * cols && x.len() >= cols {
            dsp::matvec(w, cols, x, out);
            return;
        }
    }
    for (r, o) in out.iter_mut().enumerate() {
        let row = w.get(r * cols..(r + 1) * cols).unwrap_or(&[]);
        *o = dot_i8(row, x);
    }
}

#[cfg(all(target_arch = "arm", feature = "dsp"))]
#[allow(unsafe_code)]
mod dsp {
    use super::COL_BLOCK;
    use core::arch::asm;

    /// Expands `x[0..4k]` into `(x0, x2), (x1, x3)` sign-extended 16-bit
    /// pairs, the lane order `SXTB16` gives the weights.
    #[inline(always)]
    fn expand(x: &[i8], buf: &mut [u32; COL_BLOCK / 2]) -> usize {
        let groups = x.len() / 4;
        for g in 0..groups {
            let e = |v: i8| v as i16 as u16 as u32;
            let q = &x[4 * g..4 * g + 4];
            buf[2 * g] = e(q[0]) | (e(q[2]) << 16);
            buf[2 * g + 1] = e(q[1]) | (e(q[3]) << 16);
        }
        groups
    }

    /// Two rows over `groups` groups of four columns.
    ///
    /// # Safety
    /// `w0` and `w1` must be readable for `4·groups` bytes, `xp` for
    /// `2·groups` words, `groups ≥ 1`.
    #[inline(always)]
    unsafe fn two_rows(
        w0: *const u8,
        w1: *const u8,
        xp: *const u32,
        groups: usize,
        a0: i32,
        a1: i32,
    ) -> (i32, i32) {
        let (mut acc0, mut acc1) = (a0, a1);
        // SAFETY: per the contract; Armv7E-M allows unaligned LDR.
        unsafe {
            asm!(
                "2:",
                "ldr {xa}, [{xp}], #4",
                "ldr {xb}, [{xp}], #4",
                "ldr {w}, [{w0}], #4",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {acc0}, {t}, {xa}, {acc0}",
                "smlad {acc0}, {w}, {xb}, {acc0}",
                "ldr {w}, [{w1}], #4",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {acc1}, {t}, {xa}, {acc1}",
                "smlad {acc1}, {w}, {xb}, {acc1}",
                "subs {n}, {n}, #1",
                "bne 2b",
                xp = inout(reg) xp => _,
                w0 = inout(reg) w0 => _,
                w1 = inout(reg) w1 => _,
                n = inout(reg) groups => _,
                acc0 = inout(reg) acc0,
                acc1 = inout(reg) acc1,
                xa = out(reg) _,
                xb = out(reg) _,
                w = out(reg) _,
                t = out(reg) _,
                options(nostack, readonly),
            );
        }
        (acc0, acc1)
    }

    /// One row over `groups` groups of four columns.
    ///
    /// # Safety
    /// As [`two_rows`].
    #[inline(always)]
    unsafe fn one_row(w0: *const u8, xp: *const u32, groups: usize, a0: i32) -> i32 {
        let mut acc0 = a0;
        // SAFETY: per the contract.
        unsafe {
            asm!(
                "2:",
                "ldr {xa}, [{xp}], #4",
                "ldr {xb}, [{xp}], #4",
                "ldr {w}, [{w0}], #4",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {acc0}, {t}, {xa}, {acc0}",
                "smlad {acc0}, {w}, {xb}, {acc0}",
                "subs {n}, {n}, #1",
                "bne 2b",
                xp = inout(reg) xp => _,
                w0 = inout(reg) w0 => _,
                n = inout(reg) groups => _,
                acc0 = inout(reg) acc0,
                xa = out(reg) _,
                xb = out(reg) _,
                w = out(reg) _,
                t = out(reg) _,
                options(nostack, readonly),
            );
        }
        acc0
    }

    /// Σ over the `n ≤ 3` tail columns.
    ///
    /// # Safety
    /// `w` and `x` readable for `n` elements.
    #[inline(always)]
    unsafe fn tail(w: *const u8, x: *const i8, n: usize) -> i32 {
        let mut acc = 0i32;
        for c in 0..n {
            // SAFETY: per the contract.
            acc += unsafe { (*w.add(c) as i8 as i32) * (*x.add(c) as i32) };
        }
        acc
    }

    pub fn matvec(w: &[u8], cols: usize, x: &[i8], out: &mut [i32]) {
        // The caller checked w.len() ≥ out.len()·cols and x.len() ≥ cols.
        out.fill(0);
        let rows = out.len();
        let mut buf = [0u32; COL_BLOCK / 2];
        let mut c0 = 0;
        while c0 < cols {
            let c1 = (c0 + COL_BLOCK).min(cols);
            let groups = expand(&x[c0..c1], &mut buf);
            let t0 = c0 + 4 * groups;
            let nt = c1 - t0;
            let wp = w.as_ptr();
            // SAFETY: x holds ≥ c1 values.
            let xt = unsafe { x.as_ptr().add(t0) };
            let mut r = 0;
            while r + 1 < rows {
                // SAFETY: rows r and r + 1 lie within w (checked by the
                // caller); `buf` holds 2·groups words.
                unsafe {
                    let r0 = wp.add(r * cols);
                    let r1 = wp.add((r + 1) * cols);
                    let (mut a, mut b) = (out[r], out[r + 1]);
                    if groups > 0 {
                        (a, b) = two_rows(r0.add(c0), r1.add(c0), buf.as_ptr(), groups, a, b);
                    }
                    out[r] = a + tail(r0.add(t0), xt, nt);
                    out[r + 1] = b + tail(r1.add(t0), xt, nt);
                }
                r += 2;
            }
            if r < rows {
                // SAFETY: as above, one row.
                unsafe {
                    let r0 = wp.add(r * cols);
                    let mut a = out[r];
                    if groups > 0 {
                        a = one_row(r0.add(c0), buf.as_ptr(), groups, a);
                    }
                    out[r] = a + tail(r0.add(t0), xt, nt);
                }
            }
            c0 = c1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extremes_and_tails() {
        let w: [u8; 7] = [0x80, 0x7f, 0xff, 1, 2, 0x81, 5];
        let x: [i8; 7] = [-128, 127, -1, 1, -2, 127, 3];
        let want: i32 = w
            .iter()
            .zip(&x)
            .map(|(&a, &b)| a as i8 as i32 * b as i32)
            .sum();
        assert_eq!(dot_i8(&w, &x), want);
        assert_eq!(dot_i8(&[], &x), 0);
        let mut out = [0i32; 1];
        matvec_i8(&w, 7, &x, &mut out);
        assert_eq!(out[0], want);
        // Short weights read as zero padding.
        let mut out = [9i32; 2];
        matvec_i8(&w, 7, &x, &mut out);
        assert_eq!(out, [want, 0]);
    }
}
