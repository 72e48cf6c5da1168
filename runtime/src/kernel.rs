//! The int8 matrix–vector product every dense layer runs on.
//!
//! `out[r] = Σ_c w[r·cols + c]·x[c]` with `w` the raw bytes of int8 weights
//! (borrowed from the blob, row-major) and `x` an int8 activation vector,
//! summed in int32. Integer sums are exact, so every implementation gives
//! the same result. With the `dsp` feature on an Arm target (Cortex-M4/M7,
//! Armv7E-M) the input is expanded once into sign-extended 16-bit pairs and
//! two rows at a time go through `SXTB16` + `SMLAD` (CMSIS-NN's scheme, 1.5
//! instructions per MAC in the inner loop); elsewhere it is plain Rust.

/// Columns processed per block by the Arm kernel (its expanded-input buffer
/// is `COL_BLOCK / 2 + 2` words, 136 bytes of stack).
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
    #[cfg(target_arch = "x86_64")]
    {
        if w.len() >= out.len() * cols && x.len() >= cols {
            sse2::matvec(w, cols, x, out);
            return;
        }
    }
    for (r, o) in out.iter_mut().enumerate() {
        let row = w.get(r * cols..(r + 1) * cols).unwrap_or(&[]);
        *o = dot_i8(row, x);
    }
}

/// `W·x` for a matrix of `R` rows, returned as a new array: the same sums
/// as [`matvec_i8`], without zeroing an output first (on the M4 that was a
/// `memset` call per layer).
#[inline]
pub fn matvec_i8_rows<const R: usize>(w: &[u8], cols: usize, x: &[i8]) -> [i32; R] {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        if cols > 0 && w.len() >= R * cols && x.len() >= cols {
            let mut out = core::mem::MaybeUninit::<[i32; R]>::uninit();
            // SAFETY: with cols > 0, `matvec_raw`'s first column block
            // stores every one of the R elements before any is read, and
            // its preconditions are the ones checked here.
            #[allow(unsafe_code)]
            unsafe {
                dsp::matvec_raw(w, cols, x, out.as_mut_ptr() as *mut i32, R);
                return out.assume_init();
            }
        }
    }
    let mut out = [0i32; R];
    matvec_i8(w, cols, x, &mut out);
    out
}

/// `W·x` for an `R × C` matrix whose shape is known when compiled (every
/// layer of the actor's is), returned as a new array: the same sums as
/// [`matvec_i8`]. `w` must hold `R·C` bytes; a shorter one is treated as
/// zero-padded (no panic).
///
/// On the M4 (`dsp`), with `R` a multiple of four and `4 ≤ C ≤ COL_BLOCK`,
/// four rows at a time go through one fully unrolled block of `SXTB16` +
/// `SMLAD` whose offsets are constants: no loop over columns, no per-row
/// set-up, the tail columns read byte by byte (nothing past a row), ≈ 1.3
/// instructions per MAC at `C = 64`. On x86-64 the same shapes run four
/// rows at a time with SSE2 (`PMADDWD`). Other shapes, and other targets,
/// take [`matvec_i8_rows`].
#[inline]
pub fn matvec_i8_fixed<const R: usize, const C: usize>(w: &[u8], x: &[i8; C]) -> [i32; R] {
    let mut out = [0i32; R];
    matvec_i8_fixed_each::<R, C, _, _>(w, |c| x[c], |r, acc| out[r] = acc);
    out
}

/// [`matvec_i8_fixed`] with the input given column by column and the sums
/// handed over row by row: `x(c)` is called once for each `c < C`, in
/// order, then `sink(r, Σ_c w[r·C + c]·x(c))` once for each `r < R`, in
/// order. A layer that quantises its input on the fly passes the quantiser
/// as `x`, and its requantisation or dequantisation as `sink`: the int8
/// vector goes straight into the kernel's expanded form and the sums
/// straight from registers into the next step, neither is stored.
#[inline]
pub fn matvec_i8_fixed_each<const R: usize, const C: usize, X, S>(w: &[u8], mut x: X, mut sink: S)
where
    X: FnMut(usize) -> i8,
    S: FnMut(usize, i32),
{
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        if R % 4 == 0 && R > 0 && C >= 4 && C <= COL_BLOCK && w.len() >= R * C {
            let buf = dsp::expand_by::<C, X>(x);
            for q in 0..R / 4 {
                // SAFETY: rows 4q … 4q + 3 lie within `w` (checked above)
                // and `buf` holds the expanded input of `C` columns.
                #[allow(unsafe_code)]
                let [a0, a1, a2, a3] = unsafe { dsp::quad::<C>(w.as_ptr().add(4 * q * C), &buf) };
                sink(4 * q, a0);
                sink(4 * q + 1, a1);
                sink(4 * q + 2, a2);
                sink(4 * q + 3, a3);
            }
            return;
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        if R % 4 == 0 && R > 0 && C > 0 && C <= COL_BLOCK && w.len() >= R * C {
            let x16 = sse2::widen_by::<C, X>(x);
            for q in 0..R / 4 {
                let [a0, a1, a2, a3] = sse2::quad::<C>(w, 4 * q, &x16);
                sink(4 * q, a0);
                sink(4 * q + 1, a1);
                sink(4 * q + 2, a2);
                sink(4 * q + 3, a3);
            }
            return;
        }
    }
    let xq: [i8; C] = core::array::from_fn(&mut x);
    let acc: [i32; R] = matvec_i8_rows::<R>(w, C, &xq);
    for (r, a) in acc.into_iter().enumerate() {
        sink(r, a);
    }
}

#[cfg(all(target_arch = "arm", feature = "dsp"))]
#[allow(unsafe_code)]
mod dsp {
    use super::COL_BLOCK;
    use core::arch::asm;

    /// Words of the expanded-input buffer: a block, plus one zero-padded
    /// group.
    const BUF_WORDS: usize = COL_BLOCK / 2 + 2;

    /// Expands `x` into `(x0, x2), (x1, x3)` sign-extended 16-bit pairs per
    /// group of four, the lane order `SXTB16` gives the weights; a last
    /// partial group is padded with zeros. Returns the number of groups
    /// written (`⌈len/4⌉`, two words each; the rest of `buf` stays
    /// uninitialised and is never read).
    #[inline(always)]
    fn expand(x: &[i8], buf: &mut [core::mem::MaybeUninit<u32>; BUF_WORDS]) -> usize {
        let e = |v: i8| v as i16 as u16 as u32;
        let mut chunks = x.chunks_exact(4);
        let mut g = 0;
        for q in &mut chunks {
            buf[2 * g].write(e(q[0]) | (e(q[2]) << 16));
            buf[2 * g + 1].write(e(q[1]) | (e(q[3]) << 16));
            g += 1;
        }
        let r = chunks.remainder();
        if !r.is_empty() {
            let at = |i: usize| r.get(i).copied().unwrap_or(0);
            buf[2 * g].write(e(at(0)) | (e(at(2)) << 16));
            buf[2 * g + 1].write(e(at(1)) | (e(at(3)) << 16));
            g += 1;
        }
        g
    }

    /// The expanded input of [`quad`]: `⌈C/4⌉` groups of two words.
    pub type Expanded = [core::mem::MaybeUninit<u32>; BUF_WORDS];

    /// [`expand`] of the `C ≤ COL_BLOCK` values `x(0), …, x(C − 1)`, each
    /// computed once, in order (the words past `⌈C/4⌉` groups stay
    /// uninitialised and are never read).
    #[inline(always)]
    pub fn expand_by<const C: usize, F: FnMut(usize) -> i8>(mut x: F) -> Expanded {
        let mut buf = [core::mem::MaybeUninit::<u32>::uninit(); BUF_WORDS];
        let e = |v: i8| v as i16 as u16 as u32;
        for g in 0..C / 4 {
            let (a, b, c, d) = (x(4 * g), x(4 * g + 1), x(4 * g + 2), x(4 * g + 3));
            buf[2 * g].write(e(a) | (e(c) << 16));
            buf[2 * g + 1].write(e(b) | (e(d) << 16));
        }
        if C % 4 != 0 {
            let g = C / 4;
            let a = x(4 * g);
            let b = if C % 4 > 1 { x(4 * g + 1) } else { 0 };
            let c = if C % 4 > 2 { x(4 * g + 2) } else { 0 };
            buf[2 * g].write(e(a) | (e(c) << 16));
            buf[2 * g + 1].write(e(b));
        }
        buf
    }

    /// Two rows over `groups ≥ 1` groups of four columns, added to `a0`,
    /// `a1`: per group one `LDRD` of the expanded input, per row one `LDR`
    /// of four weights, two `SXTB16` and two `SMLAD`; two groups per loop
    /// iteration (≈ 1.5 instructions per MAC).
    ///
    /// # Safety
    /// `w0` and `w1` must be readable for `4·groups` bytes, `xp` (word
    /// aligned) for `2·groups` words.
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
        // SAFETY: per the contract; Armv7E-M allows unaligned LDR (not
        // LDRD, which only reads the aligned input buffer).
        unsafe {
            asm!(
                "tst {n}, #1",
                "beq 3f",
                "ldrd {xa}, {xb}, [{xp}], #8",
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
                "beq 4f",
                "3:",
                "ldrd {xa}, {xb}, [{xp}], #8",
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
                "ldrd {xa}, {xb}, [{xp}], #8",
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
                "subs {n}, {n}, #2",
                "bne 3b",
                "4:",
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

    /// Four rows of `C` columns (`4 ≤ C ≤ COL_BLOCK`) at `w` (row-major,
    /// `C` bytes apart) against the expanded input: one unrolled block, per
    /// group of four columns one `LDRD` of the input and per row one
    /// `LDR`, two `SXTB16`, two `SMLAD` (the first group `SMUAD`, which
    /// starts the sums); the `C mod 4` tail columns per row one `LDRSB` and
    /// one `SMLAxy` each, so no byte past a row is read. Every offset is a
    /// constant of the shape (`.rept` over the groups).
    ///
    /// # Safety
    /// `w` readable for `4·C` bytes; `buf` written by [`expand_by`]`::<C>`.
    #[inline(always)]
    pub unsafe fn quad<const C: usize>(w: *const u8, buf: &Expanded) -> [i32; 4] {
        let (a0, a1, a2, a3): (i32, i32, i32, i32);
        // SAFETY: per the contract: the loads stay within the four rows
        // and the first ⌈C/4⌉ groups of `buf`.
        unsafe {
            asm!(
                "ldrd {xa}, {xb}, [{xp}]",
                "ldr {w}, [{w0}]",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smuad {a0}, {t}, {xa}",
                "smlad {a0}, {w}, {xb}, {a0}",
                "ldr {w}, [{w0}, #{c1}]",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smuad {a1}, {t}, {xa}",
                "smlad {a1}, {w}, {xb}, {a1}",
                "ldr {w}, [{w0}, #{c2}]",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smuad {a2}, {t}, {xa}",
                "smlad {a2}, {w}, {xb}, {a2}",
                "ldr {w}, [{w0}, #{c3}]",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smuad {a3}, {t}, {xa}",
                "smlad {a3}, {w}, {xb}, {a3}",
                ".set swp_g, 1",
                ".rept {groups} - 1",
                "ldrd {xa}, {xb}, [{xp}, #(8 * swp_g)]",
                "ldr {w}, [{w0}, #(4 * swp_g)]",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {a0}, {t}, {xa}, {a0}",
                "smlad {a0}, {w}, {xb}, {a0}",
                "ldr {w}, [{w0}, #({c1} + 4 * swp_g)]",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {a1}, {t}, {xa}, {a1}",
                "smlad {a1}, {w}, {xb}, {a1}",
                "ldr {w}, [{w0}, #({c2} + 4 * swp_g)]",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {a2}, {t}, {xa}, {a2}",
                "smlad {a2}, {w}, {xb}, {a2}",
                "ldr {w}, [{w0}, #({c3} + 4 * swp_g)]",
                "sxtb16 {t}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {a3}, {t}, {xa}, {a3}",
                "smlad {a3}, {w}, {xb}, {a3}",
                ".set swp_g, swp_g + 1",
                ".endr",
                // Tail columns 4G, 4G + 1, 4G + 2 meet the low half of the
                // padded group's first word, the low half of its second,
                // the high half of its first.
                ".if {tail} >= 1",
                "ldrd {xa}, {xb}, [{xp}, #(8 * {groups})]",
                "ldrsb {w}, [{w0}, #(4 * {groups})]",
                "smlabb {a0}, {w}, {xa}, {a0}",
                "ldrsb {w}, [{w0}, #({c1} + 4 * {groups})]",
                "smlabb {a1}, {w}, {xa}, {a1}",
                "ldrsb {w}, [{w0}, #({c2} + 4 * {groups})]",
                "smlabb {a2}, {w}, {xa}, {a2}",
                "ldrsb {w}, [{w0}, #({c3} + 4 * {groups})]",
                "smlabb {a3}, {w}, {xa}, {a3}",
                ".endif",
                ".if {tail} >= 2",
                "ldrsb {w}, [{w0}, #(4 * {groups} + 1)]",
                "smlabb {a0}, {w}, {xb}, {a0}",
                "ldrsb {w}, [{w0}, #({c1} + 4 * {groups} + 1)]",
                "smlabb {a1}, {w}, {xb}, {a1}",
                "ldrsb {w}, [{w0}, #({c2} + 4 * {groups} + 1)]",
                "smlabb {a2}, {w}, {xb}, {a2}",
                "ldrsb {w}, [{w0}, #({c3} + 4 * {groups} + 1)]",
                "smlabb {a3}, {w}, {xb}, {a3}",
                ".endif",
                ".if {tail} >= 3",
                "ldrsb {w}, [{w0}, #(4 * {groups} + 2)]",
                "smlabt {a0}, {w}, {xa}, {a0}",
                "ldrsb {w}, [{w0}, #({c1} + 4 * {groups} + 2)]",
                "smlabt {a1}, {w}, {xa}, {a1}",
                "ldrsb {w}, [{w0}, #({c2} + 4 * {groups} + 2)]",
                "smlabt {a2}, {w}, {xa}, {a2}",
                "ldrsb {w}, [{w0}, #({c3} + 4 * {groups} + 2)]",
                "smlabt {a3}, {w}, {xa}, {a3}",
                ".endif",
                xp = in(reg) buf.as_ptr() as *const u32,
                w0 = in(reg) w,
                a0 = out(reg) a0,
                a1 = out(reg) a1,
                a2 = out(reg) a2,
                a3 = out(reg) a3,
                xa = out(reg) _,
                xb = out(reg) _,
                w = out(reg) _,
                t = out(reg) _,
                c1 = const C,
                c2 = const 2 * C,
                c3 = const 3 * C,
                groups = const C / 4,
                tail = const C % 4,
                options(nostack, readonly, pure),
            );
        }
        [a0, a1, a2, a3]
    }

    pub fn matvec(w: &[u8], cols: usize, x: &[i8], out: &mut [i32]) {
        // The caller checked w.len() ≥ out.len()·cols and x.len() ≥ cols.
        if cols == 0 {
            out.fill(0);
            return;
        }
        // SAFETY: `out` is valid for its length; the rest as checked.
        unsafe { matvec_raw(w, cols, x, out.as_mut_ptr(), out.len()) }
    }

    /// The kernel on `rows` outputs at `out`. Every output is stored in
    /// the first column block before later blocks read it back.
    ///
    /// # Safety
    /// `out` valid for writes (and reads after them) of `rows` values;
    /// `cols > 0`, `w.len() ≥ rows·cols`, `x.len() ≥ cols`.
    pub unsafe fn matvec_raw(w: &[u8], cols: usize, x: &[i8], out: *mut i32, rows: usize) {
        let mut buf = [core::mem::MaybeUninit::<u32>::uninit(); BUF_WORDS];
        let wp = w.as_ptr();
        let mut c0 = 0;
        while c0 < cols {
            let c1 = (c0 + COL_BLOCK).min(cols);
            let padded = expand(&x[c0..c1], &mut buf);
            let exact = (c1 - c0) / 4;
            let t0 = c0 + 4 * exact;
            let nt = c1 - t0;
            let xp = buf.as_ptr() as *const u32;
            // SAFETY: x holds ≥ c1 values.
            let xt = unsafe { x.as_ptr().add(t0) };
            let first = c0 == 0;
            // Reading a padded last group runs up to three bytes past a
            // row's block, into the next row's bytes (they meet zeros in
            // the expanded input and add nothing): allowed while it stays
            // inside `w`. Rows below `safe_rows` may read padded groups.
            let reach = c0 + 4 * padded;
            let safe_rows = if nt == 0 {
                rows
            } else if w.len() >= reach {
                ((w.len() - reach) / cols + 1).min(rows)
            } else {
                0
            };
            let mut r = 0;
            // SAFETY (every block below): rows r, r + 1 lie within w
            // (checked by the caller), padded reads only for rows below
            // `safe_rows`; the first 2·padded words of `buf` are written;
            // `out` is valid for `rows` values, each stored in the first
            // block before a later one reads it.
            while r + 1 < safe_rows {
                unsafe {
                    let r0 = wp.add(r * cols + c0);
                    let (a, b) = if first {
                        (0, 0)
                    } else {
                        (*out.add(r), *out.add(r + 1))
                    };
                    let (a, b) = two_rows(r0, r0.add(cols), xp, padded, a, b);
                    *out.add(r) = a;
                    *out.add(r + 1) = b;
                }
                r += 2;
            }
            while r + 1 < rows {
                unsafe {
                    let r0 = wp.add(r * cols + c0);
                    let r1 = r0.add(cols);
                    let (mut a, mut b) = if first {
                        (0, 0)
                    } else {
                        (*out.add(r), *out.add(r + 1))
                    };
                    if exact > 0 {
                        (a, b) = two_rows(r0, r1, xp, exact, a, b);
                    }
                    *out.add(r) = a + tail(r0.add(4 * exact), xt, nt);
                    *out.add(r + 1) = b + tail(r1.add(4 * exact), xt, nt);
                }
                r += 2;
            }
            if r < rows {
                // An odd last row runs through the two-row loop paired
                // with itself (no layer of the actor has an odd row count;
                // this keeps one kernel).
                unsafe {
                    let r0 = wp.add(r * cols + c0);
                    let mut a = if first { 0 } else { *out.add(r) };
                    if r < safe_rows {
                        a = two_rows(r0, r0, xp, padded, a, 0).0;
                    } else {
                        if exact > 0 {
                            a = two_rows(r0, r0, xp, exact, a, 0).0;
                        }
                        a += tail(r0.add(4 * exact), xt, nt);
                    }
                    *out.add(r) = a;
                }
            }
            c0 = c1;
        }
    }
}

/// x86-64: SSE2 (part of the x86-64 baseline, so no detection is needed).
/// The input is widened to 16 bits once; each row's bytes are sign-extended
/// eight at a time and multiplied pairwise into 32-bit lanes (`PMADDWD`).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod sse2 {
    use super::COL_BLOCK;
    use core::arch::x86_64::*;

    /// The input widened to 16 bits, zero-padded by a whole group of eight.
    pub type Widened = [i16; COL_BLOCK + 8];

    /// `x(0), …, x(C − 1)` (each computed once, in order) widened to 16
    /// bits; the rest zero.
    #[inline(always)]
    pub fn widen_by<const C: usize, F: FnMut(usize) -> i8>(mut x: F) -> Widened {
        let mut x16 = [0i16; COL_BLOCK + 8];
        for (c, d) in x16.iter_mut().enumerate().take(C) {
            *d = x(c) as i16;
        }
        x16
    }

    /// Eight weights of `w` from byte `at`, sign-extended to 16 bits; past
    /// the end of `w` the missing bytes read as zero. (A row's last partial
    /// group runs into the next row's bytes, which meet the zero padding of
    /// the input and add nothing.)
    #[inline(always)]
    fn weights8(w: &[u8], at: usize) -> __m128i {
        let mut b = [0u8; 8];
        match w.get(at..at + 8) {
            Some(s) => b.copy_from_slice(s),
            None => {
                let s = w.get(at..).unwrap_or(&[]);
                b[..s.len()].copy_from_slice(s);
            }
        }
        // SAFETY: SSE2 is part of x86-64; the load reads the 8 bytes of `b`.
        unsafe {
            let wb = _mm_loadl_epi64(b.as_ptr() as *const __m128i);
            _mm_srai_epi16(_mm_unpacklo_epi8(wb, wb), 8)
        }
    }

    /// Rows `r0 … r0 + 3` of a `C`-column matrix against the widened input:
    /// per group of eight columns one `PMADDWD` per row, the four sums
    /// reduced together at the end.
    #[inline(always)]
    pub fn quad<const C: usize>(w: &[u8], r0: usize, x16: &Widened) -> [i32; 4] {
        let groups = C.div_ceil(8);
        // SAFETY: SSE2 is part of x86-64; every load of `x16` reads 8 of
        // its values at 8·g < C + 8 ≤ COL_BLOCK + 8.
        unsafe {
            let mut acc = [_mm_setzero_si128(); 4];
            for g in 0..groups {
                let xv = _mm_loadu_si128(x16.as_ptr().add(8 * g) as *const __m128i);
                for (k, a) in acc.iter_mut().enumerate() {
                    let wv = weights8(w, (r0 + k) * C + 8 * g);
                    *a = _mm_add_epi32(*a, _mm_madd_epi16(wv, xv));
                }
            }
            let s01 = _mm_add_epi32(
                _mm_unpacklo_epi32(acc[0], acc[1]),
                _mm_unpackhi_epi32(acc[0], acc[1]),
            );
            let s23 = _mm_add_epi32(
                _mm_unpacklo_epi32(acc[2], acc[3]),
                _mm_unpackhi_epi32(acc[2], acc[3]),
            );
            let sum = _mm_add_epi32(_mm_unpacklo_epi64(s01, s23), _mm_unpackhi_epi64(s01, s23));
            let mut out = [0i32; 4];
            _mm_storeu_si128(out.as_mut_ptr() as *mut __m128i, sum);
            out
        }
    }

    pub fn matvec(w: &[u8], cols: usize, x: &[i8], out: &mut [i32]) {
        // The caller checked w.len() ≥ out.len()·cols and x.len() ≥ cols.
        out.fill(0);
        let mut c0 = 0;
        while c0 < cols {
            let c1 = (c0 + COL_BLOCK).min(cols);
            let n = c1 - c0;
            let full = n / 8;
            // Zero-padded to a whole group past the block's last column.
            let mut x16 = [0i16; COL_BLOCK + 8];
            for (d, &v) in x16.iter_mut().zip(&x[c0..c1]) {
                *d = v as i16;
            }
            let tail = n % 8;
            for (r, o) in out.iter_mut().enumerate() {
                let start = r * cols + c0;
                let row = &w[start..start + n];
                // The last partial group: eight bytes are loaded from the row
                // (running into the next row's bytes, which meet the zero
                // padding of `x16` and add nothing), or, at the very end of
                // `w`, from a zero-padded copy.
                let mut last = [0u8; 8];
                let tail_ptr = if tail == 0 {
                    core::ptr::null()
                } else if start + 8 * full + 8 <= w.len() {
                    w[start + 8 * full..].as_ptr()
                } else {
                    last[..tail].copy_from_slice(&row[8 * full..]);
                    last.as_ptr()
                };
                // SAFETY: SSE2 is always available on x86-64; every load
                // reads 8 bytes of `w` or `last`, or 16 bytes of `x16`, in
                // bounds.
                let acc = unsafe {
                    let mut acc = _mm_setzero_si128();
                    for g in 0..full {
                        let wb = _mm_loadl_epi64(row.as_ptr().add(8 * g) as *const __m128i);
                        let w16 = _mm_srai_epi16(_mm_unpacklo_epi8(wb, wb), 8);
                        let xv = _mm_loadu_si128(x16.as_ptr().add(8 * g) as *const __m128i);
                        acc = _mm_add_epi32(acc, _mm_madd_epi16(w16, xv));
                    }
                    if tail != 0 {
                        let wb = _mm_loadl_epi64(tail_ptr as *const __m128i);
                        let w16 = _mm_srai_epi16(_mm_unpacklo_epi8(wb, wb), 8);
                        let xv = _mm_loadu_si128(x16.as_ptr().add(8 * full) as *const __m128i);
                        acc = _mm_add_epi32(acc, _mm_madd_epi16(w16, xv));
                    }
                    let hi = _mm_shuffle_epi32(acc, 0b01_00_11_10);
                    let s = _mm_add_epi32(acc, hi);
                    let s2 = _mm_shuffle_epi32(s, 0b10_11_00_01);
                    _mm_cvtsi128_si32(_mm_add_epi32(s, s2))
                };
                *o += acc;
            }
            c0 = c1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixed_matches<const R: usize, const C: usize>(seed: u32) {
        let mut s = seed;
        let mut next = move || {
            s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (s >> 24) as u8
        };
        let w: std::vec::Vec<u8> = (0..R * C).map(|_| next()).collect();
        let x: [i8; C] = core::array::from_fn(|_| next() as i8);
        let got: [i32; R] = matvec_i8_fixed(&w, &x);
        for (r, &g) in got.iter().enumerate() {
            let want: i32 = (0..C)
                .map(|c| w[r * C + c] as i8 as i32 * x[c] as i32)
                .sum();
            assert_eq!(g, want, "rows {R} cols {C} row {r}");
        }
    }

    #[test]
    fn fixed_shapes_match_the_definition() {
        fixed_matches::<2, 5>(1);
        fixed_matches::<4, 1>(2);
        fixed_matches::<4, 5>(3);
        fixed_matches::<4, 7>(4);
        fixed_matches::<4, 8>(5);
        fixed_matches::<4, 9>(6);
        fixed_matches::<16, 5>(7);
        fixed_matches::<16, 16>(8);
        fixed_matches::<16, 17>(9);
        fixed_matches::<64, 58>(10);
        fixed_matches::<64, 63>(11);
        fixed_matches::<64, 64>(12);
        fixed_matches::<8, 65>(13);
        // Extremes: −128 weights against −128 inputs in every column.
        let w = [0x80u8; 4 * 64];
        let got: [i32; 4] = matvec_i8_fixed(&w, &[-128i8; 64]);
        assert_eq!(got, [64 * 128 * 128; 4]);
    }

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

    #[test]
    fn matvec_matches_the_definition_for_every_shape() {
        let mut seed = 1u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (seed >> 24) as u8
        };
        for cols in [1usize, 3, 4, 5, 7, 8, 9, 16, 58, 63, 64, 65, 130] {
            for rows in [1usize, 2, 3, 16, 64] {
                let w: std::vec::Vec<u8> = (0..rows * cols).map(|_| next()).collect();
                let x: std::vec::Vec<i8> = (0..cols).map(|_| next() as i8).collect();
                let mut out = std::vec![0i32; rows];
                matvec_i8(&w, cols, &x, &mut out);
                for r in 0..rows {
                    let want: i32 = (0..cols)
                        .map(|c| w[r * cols + c] as i8 as i32 * x[c] as i32)
                        .sum();
                    assert_eq!(out[r], want, "rows {rows} cols {cols} row {r}");
                }
            }
        }
    }
}
