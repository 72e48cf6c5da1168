//! Criterion benchmarks of the batched step (random actions, auto-reset on,
//! observations of every agent) and of the observation encoder alone.
//!
//! `cargo bench -p swarmpilot-sim` — the throughput lines are in elements =
//! agent-steps, so criterion prints agent-steps per second directly.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use swarmpilot_runtime::{Ego, Neighbour, ObsEncoder, OBS_DIM};
use swarmpilot_sim::{Scenario, VecEnv};

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("vec_env_step");
    for name in ["3x8", "5x12", "8x20"] {
        let sc = Scenario::load(name).unwrap();
        let envs = 256;
        let mut env = VecEnv::new(&sc, envs, 1).unwrap();
        env.reset(0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let actions: Vec<f32> = (0..envs * sc.n_uavs)
            .flat_map(|_| [rng.gen_range(-1.0f32..=1.0), rng.gen_range(0.0f32..=1.0)])
            .collect();
        g.throughput(Throughput::Elements((envs * sc.n_uavs) as u64));
        g.bench_function(name, |b| b.iter(|| env.step(&actions).unwrap().rewards[0]));
    }
    g.finish();
}

fn encode(c: &mut Criterion) {
    let sc = Scenario::load("8x20").unwrap();
    let enc = ObsEncoder::new(sc.obs_scale());
    let zones = sc.zone_rects();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut pt = move || [rng.gen_range(0.0f32..100.0), rng.gen_range(0.0f32..100.0)];
    let neighbours: Vec<Neighbour> = (0..7)
        .map(|_| Neighbour {
            pos: pt(),
            vel: [1.0, -2.0],
        })
        .collect();
    let faults: Vec<[f32; 2]> = (0..20).map(|_| pt()).collect();
    let ego = Ego {
        pos: [50.0, 50.0],
        vel: [3.0, 4.0],
        energy_frac: 0.5,
    };
    let mut g = c.benchmark_group("obs_encode");
    g.throughput(Throughput::Elements(1));
    g.bench_function("8x20_one_uav", |b| {
        b.iter_batched_ref(
            || [0.0f32; OBS_DIM],
            |out| enc.encode(&ego, &neighbours, &faults, &zones, out),
            BatchSize::SmallInput,
        )
    });
    let swarm: Vec<Ego> = (0..8)
        .map(|_| Ego {
            pos: pt(),
            vel: [1.0, 2.0],
            energy_frac: 0.5,
        })
        .collect();
    let flying = [true; 8];
    g.throughput(Throughput::Elements(8));
    g.bench_function("8x20_swarm_of_8", |b| {
        b.iter_batched_ref(
            || vec![0.0f32; 8 * OBS_DIM],
            |out| {
                enc.encode_swarm(&swarm, &flying, &faults, &zones, out)
                    .unwrap()
            },
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(benches, step, encode);
criterion_main!(benches);
