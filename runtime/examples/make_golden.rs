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
//!   patterns, the format the firmware prints.

use std::path::PathBuf;
use swarmpilot_runtime::quant::{
    golden_actor, quantize_to_blob, synthetic_observations, GOLDEN_SEED,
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
    std::fs::write(dir.join("policy.blob"), &blob).expect("write blob");
    std::fs::write(dir.join("inputs.bin"), &bin).expect("write inputs");
    std::fs::write(dir.join("expected.txt"), &expected).expect("write expected");
    println!(
        "wrote {} ({} bytes blob, {RECORDS} records)",
        dir.display(),
        blob.len()
    );
}
