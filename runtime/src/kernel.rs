//! The int8 dot product every dense layer runs on.
//!
//! `dot_i8(w, x) = Σ w[i]·x[i]` with `w` the raw bytes of an int8 weight row
//! (borrowed from the blob) and `x` an int8 activation vector, summed in
//! int32 (exact: no rounding, so every implementation gives the same
//! result). With the `dsp` feature on an Arm target (Cortex-M4/M7, Armv7E-M)
//! four MACs go through two `SMLAD`s after `SXTB16` sign extension,
//! CMSIS-NN style; elsewhere it is plain Rust, which LLVM vectorises.

/// `Σ w[i]·x[i]` over `min(w.len(), x.len())` elements, in int32.
#[inline]
pub fn dot_i8(w: &[u8], x: &[i8]) -> i32 {
    #[cfg(all(target_arch = "arm", feature = "dsp"))]
    {
        dsp::dot(w, x)
    }
    #[cfg(not(all(target_arch = "arm", feature = "dsp")))]
    {
        portable(w, x)
    }
}

/// The reference implementation.
#[inline]
pub fn portable(w: &[u8], x: &[i8]) -> i32 {
    w.iter()
        .zip(x)
        .map(|(&w, &x)| (w as i8 as i32) * (x as i32))
        .sum()
}

#[cfg(all(target_arch = "arm", feature = "dsp"))]
#[allow(unsafe_code)]
mod dsp {
    use core::arch::asm;

    #[inline(always)]
    fn word(b: &[u8]) -> u32 {
        // Armv7E-M loads unaligned words in one LDR.
        u32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }

    /// Four MACs: `acc + w0·x0 + w1·x1 + w2·x2 + w3·x3` on packed bytes.
    #[inline(always)]
    fn mac4(acc: i32, w: u32, x: u32) -> i32 {
        let acc_out: i32;
        // SAFETY: register-only DSP instructions, no memory access, no
        // flags clobbered (SMLAD sets Q on overflow only; our sums cannot
        // overflow: |Σ| ≤ 4·127² per step, ≤ 2^21 per row).
        unsafe {
            asm!(
                "sxtb16 {w02}, {w}",
                "sxtb16 {w13}, {w}, ror #8",
                "sxtb16 {x02}, {x}",
                "sxtb16 {x13}, {x}, ror #8",
                "smlad {acc}, {w02}, {x02}, {acc}",
                "smlad {acc}, {w13}, {x13}, {acc}",
                w = in(reg) w,
                x = in(reg) x,
                w02 = out(reg) _,
                w13 = out(reg) _,
                x02 = out(reg) _,
                x13 = out(reg) _,
                acc = inout(reg) acc => acc_out,
                options(pure, nomem, nostack),
            );
        }
        acc_out
    }

    pub fn dot(w: &[u8], x: &[i8]) -> i32 {
        let n = w.len().min(x.len());
        let (w, x) = (&w[..n], &x[..n]);
        let mut acc = 0i32;
        let mut wc = w.chunks_exact(4);
        let mut xc = x.chunks_exact(4);
        for (wb, xb) in (&mut wc).zip(&mut xc) {
            let xw = u32::from_le_bytes([xb[0] as u8, xb[1] as u8, xb[2] as u8, xb[3] as u8]);
            acc = mac4(acc, word(wb), xw);
        }
        acc + super::portable(wc.remainder(), xc.remainder())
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
        assert_eq!(dot_i8(&w[..3], &x), portable(&w[..3], &x[..3]));
        assert_eq!(dot_i8(&[], &x), 0);
    }
}
