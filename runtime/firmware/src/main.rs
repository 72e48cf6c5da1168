//! Runs the int8 actor on the golden vectors and prints, over semihosting,
//! one line per record with the action's two `f32` bit patterns in hex (the
//! format of `runtime/tests/golden/expected.txt`), then one per record of
//! the recurrent policy stepped over the same records as sequences
//! (`recurrent_expected.txt`), then the stack high-water
//! mark and the MACs the inferences performed (absent neighbours cost
//! none). Exits QEMU with status 0, or 1 on any failure.
//!
//! `swp_bench_start` / `swp_bench_end` bracket each inference, so an
//! instruction-counting QEMU plugin can measure exactly one inference;
//! `swp_worst_start` / `swp_worst_end` bracket the same records run again
//! with every neighbour slot present (the most work).
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use swarmpilot_runtime::obs::{K_NEIGHBOURS, NEIGHBOURS_AT, NEIGHBOUR_SLOT};
use swarmpilot_runtime::policy::{State, GRU_MACS};
use swarmpilot_runtime::{GroupLabel, Policy, Scratch, OBS_DIM};

/// Steps per sequence of the recurrent golden vectors
/// (`swarmpilot_runtime::quant::GOLDEN_SEQUENCE`, which needs `alloc`).
const GOLDEN_SEQUENCE: usize = 8;

static BLOB: &[u8] = include_bytes!("../../tests/golden/policy.blob");
static RECURRENT_BLOB: &[u8] = include_bytes!("../../tests/golden/recurrent.blob");
static INPUTS: &[u8] = include_bytes!("../../tests/golden/inputs.bin");

/// Marks the start of one inference (a symbol for the counting plugin).
/// The two markers have different bodies so that the linker cannot fold
/// them into one function.
#[inline(never)]
#[no_mangle]
pub extern "C" fn swp_bench_start() {
    // SAFETY: a no-op instruction.
    unsafe { core::arch::asm!("nop", options(nomem, nostack, preserves_flags)) };
}

/// Marks the end of one inference.
#[inline(never)]
#[no_mangle]
pub extern "C" fn swp_bench_end() {
    // SAFETY: no-op instructions.
    unsafe { core::arch::asm!("nop", "nop", options(nomem, nostack, preserves_flags)) };
}

/// Marks the start of one worst-case inference (every neighbour present).
#[inline(never)]
#[no_mangle]
pub extern "C" fn swp_worst_start() {
    // SAFETY: no-op instructions.
    unsafe {
        core::arch::asm!(
            "nop",
            "nop",
            "nop",
            options(nomem, nostack, preserves_flags)
        )
    };
}

/// Marks the end of one worst-case inference.
#[inline(never)]
#[no_mangle]
pub extern "C" fn swp_worst_end() {
    // SAFETY: no-op instructions.
    unsafe {
        core::arch::asm!(
            "nop",
            "nop",
            "nop",
            "nop",
            options(nomem, nostack, preserves_flags)
        )
    };
}

/// Marks the start of one recurrent step (the GRU policy).
#[inline(never)]
#[no_mangle]
pub extern "C" fn swp_rec_start() {
    // SAFETY: no-op instructions.
    unsafe {
        core::arch::asm!(
            "nop",
            "nop",
            "nop",
            "nop",
            "nop",
            options(nomem, nostack, preserves_flags)
        )
    };
}

/// Marks the end of one recurrent step.
#[inline(never)]
#[no_mangle]
pub extern "C" fn swp_rec_end() {
    // SAFETY: no-op instructions.
    unsafe {
        core::arch::asm!(
            "nop",
            "nop",
            "nop",
            "nop",
            "nop",
            "nop",
            options(nomem, nostack, preserves_flags)
        )
    };
}

/// Keeps the markers as real, separately linked functions.
#[used]
static MARKERS: [extern "C" fn(); 6] = [
    swp_bench_start,
    swp_bench_end,
    swp_worst_start,
    swp_worst_end,
    swp_rec_start,
    swp_rec_end,
];

fn fail() -> ! {
    debug::exit(debug::EXIT_FAILURE);
    #[allow(clippy::empty_loop)]
    loop {}
}

extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

/// Bytes of stack ever used: cortex-m-rt's `paint-stack` filled the stack
/// with 0xCCCCCCCC at reset; the lowest overwritten word is the high-water
/// mark.
fn stack_high_water() -> usize {
    let top = core::ptr::addr_of!(_stack_start) as usize;
    let bottom = core::ptr::addr_of!(_stack_end) as usize;
    let mut p = bottom;
    while p < top {
        // SAFETY: `p` stays within the stack region the linker script defines.
        let v = unsafe { core::ptr::read_volatile(p as *const u32) };
        if v != 0xCCCC_CCCC {
            break;
        }
        p += 4;
    }
    top - p
}

/// A golden record's label (a `u32`, as the C ABI takes it) as the
/// runtime's label type; one past its range saturates.
fn label(raw: u32) -> GroupLabel {
    GroupLabel::try_from(raw).unwrap_or(GroupLabel::MAX)
}

#[entry]
fn main() -> ! {
    let policy = match Policy::from_bytes(BLOB) {
        Ok(p) => p,
        Err(e) => {
            hprintln!("error: {}", e);
            fail()
        }
    };
    let mut scratch = Scratch::new();
    let mut macs = 0usize;
    let mut inferences = 0usize;
    let rec = 4 * (OBS_DIM + 1);
    for r in INPUTS.chunks_exact(rec) {
        let mut obs = [0.0f32; OBS_DIM];
        for (i, v) in obs.iter_mut().enumerate() {
            *v = f32::from_le_bytes([r[4 * i], r[4 * i + 1], r[4 * i + 2], r[4 * i + 3]]);
        }
        let o = 4 * OBS_DIM;
        let group = label(u32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]));
        let obs = core::hint::black_box(obs);
        swp_bench_start();
        let a = policy.act(&obs, group, &mut scratch);
        swp_bench_end();
        let a = core::hint::black_box(a);
        macs += swarmpilot_runtime::policy::macs_for(&obs);
        inferences += 1;
        hprintln!("{:08x} {:08x}", a[0].to_bits(), a[1].to_bits());
    }
    // The recurrent policy over the same records as sequences of
    // GOLDEN_SEQUENCE steps, its state carried within each (the lines of
    // recurrent_expected.txt).
    let recurrent = match Policy::from_bytes(RECURRENT_BLOB) {
        Ok(p) => p,
        Err(e) => {
            hprintln!("error: {}", e);
            fail()
        }
    };
    let mut state = State::new();
    let mut rec_macs = 0usize;
    for (i, r) in INPUTS.chunks_exact(rec).enumerate() {
        if i % GOLDEN_SEQUENCE == 0 {
            state.reset();
        }
        let mut obs = [0.0f32; OBS_DIM];
        for (k, v) in obs.iter_mut().enumerate() {
            *v = f32::from_le_bytes([r[4 * k], r[4 * k + 1], r[4 * k + 2], r[4 * k + 3]]);
        }
        let o = 4 * OBS_DIM;
        let group = label(u32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]));
        let obs = core::hint::black_box(obs);
        swp_rec_start();
        let a = recurrent.step(&obs, group, &mut scratch, &mut state);
        swp_rec_end();
        let a = core::hint::black_box(a);
        rec_macs += swarmpilot_runtime::policy::macs_for(&obs) + GRU_MACS;
        hprintln!("{:08x} {:08x}", a[0].to_bits(), a[1].to_bits());
    }
    // The worst case: the same records with every neighbour slot present
    // (the most work an inference does), bracketed by their own markers.
    let mut worst_macs = 0usize;
    for r in INPUTS.chunks_exact(rec) {
        let mut obs = [0.0f32; OBS_DIM];
        for (i, v) in obs.iter_mut().enumerate() {
            *v = f32::from_le_bytes([r[4 * i], r[4 * i + 1], r[4 * i + 2], r[4 * i + 3]]);
        }
        for k in 0..K_NEIGHBOURS {
            obs[NEIGHBOURS_AT + k * NEIGHBOUR_SLOT] = 1.0;
        }
        let obs = core::hint::black_box(obs);
        swp_worst_start();
        let a = policy.act(&obs, 0, &mut scratch);
        swp_worst_end();
        core::hint::black_box(a);
        worst_macs += swarmpilot_runtime::policy::macs_for(&obs);
    }
    hprintln!("stack_bytes {}", stack_high_water());
    hprintln!("worst_macs_performed {}", worst_macs);
    hprintln!("macs_performed {}", macs);
    hprintln!("recurrent_macs_performed {}", rec_macs);
    hprintln!("inferences {}", inferences);
    debug::exit(debug::EXIT_SUCCESS);
    fail()
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    fail()
}
