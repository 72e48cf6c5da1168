//! The Arm int8 kernel (`SXTB16` + `SMLAD`, feature `dsp`) against its
//! definition on the Cortex-M4 (QEMU), for the shapes the host tests cover
//! and more; a separate binary, so the benchmarked firmware's code stays
//! exactly what it is. Prints `kernel_shapes_checked N` and exits 0, or 1
//! on the first mismatch.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};

fn fail() -> ! {
    debug::exit(debug::EXIT_FAILURE);
    #[allow(clippy::empty_loop)]
    loop {}
}

/// The Arm kernel against the definition `Σ w·x` on pseudo-random
/// matrices of every column count 1–70 (blocks, padded groups and tails)
/// and row counts 1–4, 16 and 64 (pairs, the odd last row). Returns the
/// shapes checked (each through both entries, `matvec_i8` and
/// `matvec_i8_rows`), then the fixed-shape entry `matvec_i8_fixed` on 60
/// shapes; a mismatch fails the run.
fn kernel_self_test() -> usize {
    const MAX_ROWS: usize = 64;
    const MAX_COLS: usize = 70;
    static mut W: [u8; MAX_ROWS * MAX_COLS] = [0; MAX_ROWS * MAX_COLS];
    let mut seed = 0x1234_5678u32;
    let mut next = move || {
        seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (seed >> 24) as u8
    };
    // SAFETY: single-threaded firmware; the only reference to W.
    let w = unsafe { &mut *core::ptr::addr_of_mut!(W) };
    for b in w.iter_mut() {
        *b = next();
    }
    let mut x = [0i8; MAX_COLS];
    let mut checked = 0;
    for cols in 1..=MAX_COLS {
        for v in x.iter_mut() {
            *v = next() as i8;
        }
        for rows in [1usize, 2, 3, 4, 16, 64] {
            let wm = &w[..rows * cols];
            let mut out = [0i32; MAX_ROWS];
            swarmpilot_runtime::kernel::matvec_i8(wm, cols, &x[..cols], &mut out[..rows]);
            for (r, &o) in out[..rows].iter().enumerate() {
                let want: i32 = (0..cols)
                    .map(|c| wm[r * cols + c] as i8 as i32 * x[c] as i32)
                    .sum();
                if o != want {
                    hprintln!("kernel mismatch: rows {} cols {} row {}", rows, cols, r);
                    fail()
                }
            }
            checked += 1;
        }
        // The array-returning entry (no zeroed output) on the row counts
        // the actor uses, and odd ones.
        checked += rows_check::<1>(w, cols, &x[..cols]);
        checked += rows_check::<2>(w, cols, &x[..cols]);
        checked += rows_check::<3>(w, cols, &x[..cols]);
        checked += rows_check::<16>(w, cols, &x[..cols]);
        checked += rows_check::<64>(w, cols, &x[..cols]);
    }
    // The fixed-shape entry: its four-row unrolled kernel for every tail
    // length and group count around the actor's shapes (5, 16, 58, 64
    // columns), and the shapes that fall back to the general kernel.
    checked += fixed_cols::<1>(w, &x);
    checked += fixed_cols::<3>(w, &x);
    checked += fixed_cols::<4>(w, &x);
    checked += fixed_cols::<5>(w, &x);
    checked += fixed_cols::<6>(w, &x);
    checked += fixed_cols::<7>(w, &x);
    checked += fixed_cols::<8>(w, &x);
    checked += fixed_cols::<9>(w, &x);
    checked += fixed_cols::<15>(w, &x);
    checked += fixed_cols::<16>(w, &x);
    checked += fixed_cols::<17>(w, &x);
    checked += fixed_cols::<58>(w, &x);
    checked += fixed_cols::<63>(w, &x);
    checked += fixed_cols::<64>(w, &x);
    checked += fixed_cols::<65>(w, &x);
    checked
}

/// `matvec_i8_fixed::<R, C>` against the definition for `C` columns and
/// 2, 4, 16 and 64 rows; returns the shapes checked.
fn fixed_cols<const C: usize>(w: &[u8], x: &[i8]) -> usize {
    let mut xc = [0i8; C];
    xc.copy_from_slice(&x[..C]);
    fixed_check::<2, C>(w, &xc)
        + fixed_check::<4, C>(w, &xc)
        + fixed_check::<16, C>(w, &xc)
        + fixed_check::<64, C>(w, &xc)
}

/// `matvec_i8_fixed::<R, C>` against the definition; returns 1.
fn fixed_check<const R: usize, const C: usize>(w: &[u8], x: &[i8; C]) -> usize {
    let wm = &w[..R * C];
    let out: [i32; R] = swarmpilot_runtime::kernel::matvec_i8_fixed(wm, x);
    for (r, &o) in out.iter().enumerate() {
        let want: i32 = (0..C)
            .map(|c| wm[r * C + c] as i8 as i32 * x[c] as i32)
            .sum();
        if o != want {
            hprintln!(
                "kernel mismatch (fixed entry): rows {} cols {} row {}",
                R,
                C,
                r
            );
            fail()
        }
    }
    1
}

/// `matvec_i8_rows::<R>` against the definition; returns 1 (one shape).
fn rows_check<const R: usize>(w: &[u8], cols: usize, x: &[i8]) -> usize {
    let wm = &w[..R * cols];
    let out: [i32; R] = swarmpilot_runtime::kernel::matvec_i8_rows(wm, cols, x);
    for (r, &o) in out.iter().enumerate() {
        let want: i32 = (0..cols)
            .map(|c| wm[r * cols + c] as i8 as i32 * x[c] as i32)
            .sum();
        if o != want {
            hprintln!(
                "kernel mismatch (rows entry): rows {} cols {} row {}",
                R,
                cols,
                r
            );
            fail()
        }
    }
    1
}

#[entry]
fn main() -> ! {
    let shapes = kernel_self_test();
    hprintln!("kernel_shapes_checked {}", shapes);
    debug::exit(debug::EXIT_SUCCESS);
    fail()
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    fail()
}
