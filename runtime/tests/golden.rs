//! Golden vectors: the committed blob is what the quantiser writes for the
//! golden seed, and this host computes the committed actions from it bit
//! for bit (the firmware under QEMU is checked against the same file).

use swarmpilot_runtime::policy::State;
use swarmpilot_runtime::quant::{
    golden_actor, golden_recurrent_actor, quantize_to_blob, synthetic_observations, GOLDEN_SEED,
    GOLDEN_SEQUENCE,
};
use swarmpilot_runtime::{GroupLabel, Policy, Scratch, OBS_DIM};

const BLOB: &[u8] = include_bytes!("golden/policy.blob");
const INPUTS: &[u8] = include_bytes!("golden/inputs.bin");
const EXPECTED: &str = include_str!("golden/expected.txt");
const RECURRENT_BLOB: &[u8] = include_bytes!("golden/recurrent.blob");
const RECURRENT_EXPECTED: &str = include_str!("golden/recurrent_expected.txt");

/// One record of `inputs.bin`: `OBS_DIM` little-endian `f32`, then a
/// little-endian `u32` group label.
fn record(r: &[u8]) -> ([f32; OBS_DIM], GroupLabel) {
    let mut obs = [0.0f32; OBS_DIM];
    for (i, v) in obs.iter_mut().enumerate() {
        *v = f32::from_le_bytes(r[4 * i..4 * i + 4].try_into().unwrap());
    }
    let g = u32::from_le_bytes(r[4 * OBS_DIM..].try_into().unwrap());
    (obs, GroupLabel::try_from(g).expect("a golden label fits"))
}

#[test]
fn quantiser_output_is_stable() {
    let blob = quantize_to_blob(
        &golden_actor(),
        &synthetic_observations(GOLDEN_SEED + 1, 512),
    )
    .unwrap();
    assert_eq!(
        blob, BLOB,
        "the quantiser or the format changed: regenerate with make_golden and review"
    );
}

#[test]
fn host_actions_match_the_golden_bits() {
    let p = Policy::from_bytes(BLOB).unwrap();
    let mut s = Scratch::new();
    let rec = 4 * (OBS_DIM + 1);
    assert_eq!(INPUTS.len() % rec, 0);
    let mut got = String::new();
    for r in INPUTS.chunks_exact(rec) {
        let (obs, g) = record(r);
        let a = p.act(&obs, g, &mut s);
        got.push_str(&format!("{:08x} {:08x}\n", a[0].to_bits(), a[1].to_bits()));
    }
    assert_eq!(got, EXPECTED);
}

#[test]
fn the_recurrent_golden_blob_is_stable_and_its_sequences_match() {
    let blob = quantize_to_blob(
        &golden_recurrent_actor(),
        &synthetic_observations(GOLDEN_SEED + 1, 512),
    )
    .unwrap();
    assert_eq!(
        blob, RECURRENT_BLOB,
        "the quantiser or the format changed: regenerate with make_golden and review"
    );
    let p = Policy::from_bytes(RECURRENT_BLOB).unwrap();
    assert!(p.recurrent());
    let (mut s, mut st) = (Scratch::new(), State::new());
    let rec = 4 * (OBS_DIM + 1);
    let mut got = String::new();
    for (i, r) in INPUTS.chunks_exact(rec).enumerate() {
        if i % GOLDEN_SEQUENCE == 0 {
            st.reset();
        }
        let (obs, g) = record(r);
        let a = p.step(&obs, g, &mut s, &mut st);
        got.push_str(&format!("{:08x} {:08x}\n", a[0].to_bits(), a[1].to_bits()));
    }
    assert_eq!(got, RECURRENT_EXPECTED);
}
