//! Host speed of one UAV's inference (int8 policy, its recurrent version
//! and the f32 reference) and of blob validation. `cargo bench -p swarmpilot-runtime --bench actor`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use swarmpilot_runtime::policy::State;
use swarmpilot_runtime::quant::{
    quantize_to_blob, random_actor, random_recurrent_actor, synthetic_observations,
};
use swarmpilot_runtime::{Policy, Scratch};

fn actor(c: &mut Criterion) {
    let a = random_actor(1);
    let calib = synthetic_observations(2, 256);
    let blob = quantize_to_blob(&a, &calib).unwrap();
    let p = Policy::from_bytes(&blob).unwrap();
    let obs = synthetic_observations(3, 64);
    let mut g = c.benchmark_group("actor");
    g.throughput(Throughput::Elements(obs.len() as u64));
    let mut s = Scratch::new();
    g.bench_function("int8_policy_act_64_uavs", |b| {
        b.iter(|| {
            for (o, grp) in &obs {
                black_box(p.act(black_box(o), *grp, &mut s));
            }
        })
    });
    g.bench_function("f32_reference_forward_64_uavs", |b| {
        b.iter(|| {
            for (o, grp) in &obs {
                black_box(a.forward(black_box(o), *grp));
            }
        })
    });
    // The recurrent policy: one step per UAV, each with its own state.
    let r = random_recurrent_actor(1);
    let rblob = quantize_to_blob(&r, &calib).unwrap();
    let rp = Policy::from_bytes(&rblob).unwrap();
    let mut states = vec![State::new(); obs.len()];
    g.bench_function("int8_recurrent_step_64_uavs", |b| {
        b.iter(|| {
            for ((o, grp), st) in obs.iter().zip(states.iter_mut()) {
                black_box(rp.step(black_box(o), *grp, &mut s, st));
            }
        })
    });
    g.finish();
    c.bench_function("policy_from_bytes", |b| {
        b.iter(|| Policy::from_bytes(black_box(&blob)).unwrap())
    });
}

criterion_group!(benches, actor);
criterion_main!(benches);
