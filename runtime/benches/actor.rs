//! Host speed of one UAV's inference (int8 policy and f32 reference) and of
//! blob validation. `cargo bench -p swarmpilot-runtime --bench actor`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use swarmpilot_runtime::quant::{quantize_to_blob, random_actor, synthetic_observations};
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
    g.finish();
    c.bench_function("policy_from_bytes", |b| {
        b.iter(|| Policy::from_bytes(black_box(&blob)).unwrap())
    });
}

criterion_group!(benches, actor);
criterion_main!(benches);
