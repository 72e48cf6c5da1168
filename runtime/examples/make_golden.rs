//! Writes the golden vectors of `runtime/tests/golden/`: a policy blob
//! quantised from a seeded random actor, input records and the int8
//! actions this host computes for them.
//!
//! `cargo run -p swarmpilot-runtime --example make_golden --features alloc -- runtime/tests/golden`
//!
//! Files:
//! - `policy.blob`: the blob (format in `runtime/BLOB.md`);
//! - `inputs.bin`: records of `OBS_DIM` little-endian `f32` then a
//!   little-endian `u32` group label;
//! - `expected.txt`: per record, the action's two `f32` as 8-digit hex bit
//!   patterns, the format the firmware prints;
//! - `recurrent.blob` and `recurrent_expected.txt`: the same for a recurrent
//!   actor (format version 3) stepped over the same records as sequences of
//!   `GOLDEN_SEQUENCE` steps, its state carried within each and reset at
//!   each start.

use std::path::PathBuf;
use swarmpilot_runtime::policy::State;
use swarmpilot_runtime::quant::{
    golden_actor, golden_recurrent_actor, quantize_to_blob, synthetic_observations, GOLDEN_SEED,
    GOLDEN_SEQUENCE,
};
use swarmpilot_runtime::{Policy, Scratch};

/// Seed of the golden actor and of its calibration set.
const SEED: u64 = GOLDEN_SEED;
/// Records in `inputs.bin`.
const RECORDS: usize = 16;

fn main() {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "runtime/tests/golden".into()),
    );
    std::fs::create_dir_all(&dir).expect("create output directory");
    let actor = golden_actor();
    let calib = synthetic_observations(SEED + 1, 512);
    let blob = quantize_to_blob(&actor, &calib).expect("quantise");
    let policy = Policy::from_bytes(&blob).expect("valid blob");
    let inputs = synthetic_observations(SEED + 2, RECORDS);
    let mut bin = Vec::new();
    let mut expected = String::new();
    let mut s = Scratch::new();
    for (obs, group) in &inputs {
        for v in obs {
            bin.extend_from_slice(&v.to_le_bytes());
        }
        bin.extend_from_slice(&(*group as u32).to_le_bytes());
        let a = policy.act(obs, *group, &mut s);
        expected.push_str(&format!("{:08x} {:08x}\n", a[0].to_bits(), a[1].to_bits()));
    }
    let rblob = quantize_to_blob(&golden_recurrent_actor(), &calib).expect("quantise");
    let rpolicy = Policy::from_bytes(&rblob).expect("valid blob");
    let mut state = State::new();
    let mut rexpected = String::new();
    for (i, (obs, group)) in inputs.iter().enumerate() {
        if i % GOLDEN_SEQUENCE == 0 {
            state.reset();
        }
        let a = rpolicy.step(obs, *group, &mut s, &mut state);
        rexpected.push_str(&format!("{:08x} {:08x}\n", a[0].to_bits(), a[1].to_bits()));
    }
    std::fs::write(dir.join("recurrent.blob"), &rblob).expect("write blob");
    std::fs::write(dir.join("recurrent_expected.txt"), &rexpected).expect("write expected");
    std::fs::write(dir.join("policy.blob"), &blob).expect("write blob");
    std::fs::write(dir.join("inputs.bin"), &bin).expect("write inputs");
    std::fs::write(dir.join("expected.txt"), &expected).expect("write expected");
    println!(
        "wrote {} ({} bytes blob, {RECORDS} records)",
        dir.display(),
        blob.len()
    );
}
