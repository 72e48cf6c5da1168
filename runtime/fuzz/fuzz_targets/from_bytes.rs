//! `Policy::from_bytes` on arbitrary bytes must return, never panic; a blob
//! it accepts must run on any observation without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use swarmpilot_runtime::{GroupLabel, Policy, Scratch, OBS_DIM};

fuzz_target!(|data: &[u8]| {
    if let Ok(p) = Policy::from_bytes(data) {
        let _ = p.info();
        let mut obs = [0.0f32; OBS_DIM];
        for (o, b) in obs.iter_mut().zip(data.iter().rev()) {
            *o = (*b as f32 - 128.0) / 64.0;
        }
        let group = GroupLabel::try_from(data.len()).unwrap_or(GroupLabel::MAX);
        let _ = p.act(&obs, group, &mut Scratch::new());
    }
    // Inputs that start like a blob reach the deeper checks more often.
    let mut framed = b"SWPB\x01".to_vec();
    framed.extend_from_slice(data);
    let _ = Policy::from_bytes(&framed);
});
