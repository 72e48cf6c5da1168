//! The int8 policy against the f32 reference, the blob's validation, and
//! the no-panic property.

use proptest::prelude::*;
use swarmpilot_runtime::actor::{ActorF32, ActorFlags};
use swarmpilot_runtime::policy::{open_envelope, BlobError, Payload, Trailer, MACS, PARAMETERS};
use swarmpilot_runtime::quant::{quantize_to_blob, random_actor, seal, synthetic_observations};
use swarmpilot_runtime::{Policy, Scratch, OBS_DIM};

fn blob(seed: u64) -> (ActorF32, Vec<u8>) {
    let a = random_actor(seed);
    let calib = synthetic_observations(seed ^ 0xca11b, 512);
    let b = quantize_to_blob(&a, &calib).unwrap();
    (a, b)
}

/// Rewrites a valid blob's payload and reseals it (valid checksum).
fn with_payload<'a>(b: &'a [u8], f: impl FnOnce(&mut Payload<'a>)) -> Vec<u8> {
    let env = open_envelope(b).unwrap();
    let (mut p, rest): (Payload<'a>, _) = postcard::take_from_bytes(env.payload).unwrap();
    let trailer: Trailer = postcard::from_bytes(rest).unwrap();
    f(&mut p);
    seal(&p, &trailer)
}

#[test]
fn int8_agrees_with_f32_on_many_observations() {
    // Tolerance: int8 weights and activations carry a rounding error of up
    // to 1/254 of each tensor's range, per layer. Through the GCN, the
    // attention and three dense layers of a random (untrained, Glorot)
    // actor that measured at most 0.070 of the action range over 6000
    // observations and 0.003 on average (printed below); the test allows
    // 0.08 at most and 0.005 on average, so a regression of the arithmetic
    // (a wrong scale, a lost rounding) fails it while honest rounding passes.
    for seed in [1u64, 2, 3] {
        let (a, b) = blob(seed);
        let p = Policy::from_bytes(&b).unwrap();
        let mut s = Scratch::new();
        let obs = synthetic_observations(seed + 100, 2000);
        let (mut max_err, mut sum_err, mut n) = (0.0f32, 0.0f64, 0);
        for (o, g) in &obs {
            let f = a.forward(o, *g).action;
            let q = p.act(o, *g, &mut s);
            for k in 0..2 {
                let e = (f[k] - q[k]).abs();
                max_err = max_err.max(e);
                sum_err += e as f64;
                n += 1;
            }
        }
        let mean = sum_err / n as f64;
        println!("seed {seed}: max |Δaction| = {max_err:.4}, mean = {mean:.5}");
        assert!(max_err < 0.08, "seed {seed}: max error {max_err}");
        assert!(mean < 0.005, "seed {seed}: mean error {mean}");
    }
}

#[test]
fn message_matches_the_reference_closely() {
    let (a, b) = blob(7);
    let p = Policy::from_bytes(&b).unwrap();
    for (o, _) in synthetic_observations(8, 500) {
        let (mf, _) = a.message(&o);
        let mq = p.message(&o);
        for (x, y) in mf.iter().zip(&mq) {
            assert!((x - y).abs() < 0.03, "{mf:?} vs {mq:?}");
        }
    }
}

#[test]
fn info_counts_parameters_and_macs() {
    let (_, b) = blob(4);
    let p = Policy::from_bytes(&b).unwrap();
    let i = p.info();
    assert_eq!(i.parameters, PARAMETERS);
    assert_eq!(i.macs, MACS);
    assert_eq!(i.blob_bytes, b.len());
    assert_eq!(i.flags, ActorFlags::ALL);
    assert_eq!(
        PARAMETERS,
        2 * (5 * 16 + 16 + 16 * 16 + 16) + 16 + 58 * 64 + 64 + 64 * 64 + 64 + 64 * 2 + 2
    );
}

#[test]
fn every_error_has_its_variant() {
    let (_, b) = blob(5);
    assert_eq!(
        Policy::from_bytes(b"NOPE....").unwrap_err(),
        BlobError::BadMagic
    );
    assert_eq!(Policy::from_bytes(b"SW").unwrap_err(), BlobError::Truncated);
    assert_eq!(
        Policy::from_bytes(&b[..b.len() - 1]).unwrap_err(),
        BlobError::Truncated
    );
    // Version: the byte after the magic (a varint < 128).
    let mut v = b.clone();
    v[4] = 4;
    assert_eq!(
        Policy::from_bytes(&v).unwrap_err(),
        BlobError::UnsupportedVersion(4)
    );
    v[4] = 0;
    assert_eq!(
        Policy::from_bytes(&v).unwrap_err(),
        BlobError::UnsupportedVersion(0)
    );
    let mut c = b.clone();
    let last = c.len() - 1;
    c[last] ^= 0x10;
    assert!(matches!(
        Policy::from_bytes(&c).unwrap_err(),
        BlobError::Checksum { .. }
    ));
    let mut t = b.clone();
    t.push(0);
    assert_eq!(Policy::from_bytes(&t).unwrap_err(), BlobError::Malformed);
    let cap = with_payload(&b, |p| p.k_neighbours = 5);
    assert_eq!(
        Policy::from_bytes(&cap).unwrap_err(),
        BlobError::CapacityMismatch {
            field: "k_neighbours",
            blob: 5,
            runtime: 4
        }
    );
    let w = b.clone();
    let env = open_envelope(&w).unwrap();
    let p0: Payload<'_> = postcard::from_bytes(env.payload).unwrap();
    let short = &p0.l1.weight[..10];
    let shape = with_payload(&b, |p| p.l1.weight = short);
    assert_eq!(
        Policy::from_bytes(&shape).unwrap_err(),
        BlobError::Shape { field: "mlp_1" }
    );
    let bad = with_payload(&b, |p| p.in_scale = f32::NAN);
    assert_eq!(
        Policy::from_bytes(&bad).unwrap_err(),
        BlobError::BadValue { field: "in_scale" }
    );
    let flags = with_payload(&b, |p| p.flags = 0x80);
    assert_eq!(
        Policy::from_bytes(&flags).unwrap_err(),
        BlobError::BadValue { field: "flags" }
    );
    let shift = [0u8; 64];
    let s = with_payload(&b, |p| p.l2.shift = &shift);
    assert_eq!(
        Policy::from_bytes(&s).unwrap_err(),
        BlobError::BadValue { field: "mlp_2" }
    );
}

#[test]
fn every_truncation_and_every_bit_flip_is_an_error_not_a_panic() {
    let (_, b) = blob(6);
    for n in 0..b.len() {
        assert!(Policy::from_bytes(&b[..n]).is_err(), "truncated at {n}");
    }
    for i in 0..b.len() {
        for bit in 0..8 {
            let mut f = b.clone();
            f[i] ^= 1 << bit;
            // Any flip breaks magic, version, framing or checksum.
            assert!(Policy::from_bytes(&f).is_err(), "flip {i}:{bit} accepted");
        }
    }
}

#[test]
fn ablation_flags_are_honoured() {
    let mut a = random_actor(9);
    a.flags = ActorFlags {
        gcn_message: false,
        group_embedding: false,
        ..ActorFlags::ALL
    };
    let calib = synthetic_observations(1, 64);
    let b = quantize_to_blob(&a, &calib).unwrap();
    let p = Policy::from_bytes(&b).unwrap();
    let mut s = Scratch::new();
    let (o, _) = calib[0];
    assert_eq!(p.message(&o), [0.0; 8]);
    assert_eq!(p.act(&o, 0, &mut s), p.act(&o, 3, &mut s), "groups ignored");
    assert!(quantize_to_blob(&a, &[]).is_err());
}

#[test]
fn format_version_1_blobs_still_load() {
    // A blob written before version 2 (the golden blob of that time): no
    // trailer, the squash head, every embedding row taken as trained.
    let v1 = include_bytes!("compat/policy-v1.blob");
    let p = Policy::from_bytes(v1).unwrap();
    let i = p.info();
    assert_eq!((i.version, i.groups, i.flags), (1, 4, ActorFlags::ALL));
    // The same actor (the golden seed's, squash head) written today acts
    // the same, bit for bit.
    let today_blob =
        quantize_to_blob(&random_actor(2026), &synthetic_observations(2027, 512)).unwrap();
    let today = Policy::from_bytes(&today_blob).unwrap();
    assert_eq!(today.info().version, 2);
    let mut s = Scratch::new();
    for (o, g) in synthetic_observations(5, 200) {
        assert_eq!(p.act(&o, g, &mut s), today.act(&o, g, &mut s));
    }
    // Version 1 knew no velocity head: flag bit 2 there is an error.
    let env = open_envelope(v1).unwrap();
    let mut pl: Payload<'_> = postcard::from_bytes(env.payload).unwrap();
    pl.flags |= 4;
    let bytes = postcard::to_allocvec(&pl).unwrap();
    let env = swarmpilot_runtime::policy::Envelope {
        crc32: crc32fast::hash(&bytes),
        payload: &bytes,
        ..env
    };
    let b = postcard::to_allocvec(&env).unwrap();
    assert_eq!(
        Policy::from_bytes(&b).unwrap_err(),
        BlobError::BadValue { field: "flags" }
    );
}

#[test]
fn the_trained_number_of_groups_bounds_the_rows_read() {
    let mut a = random_actor(12);
    a.groups = 2;
    let calib = synthetic_observations(3, 128);
    let b = quantize_to_blob(&a, &calib).unwrap();
    let p = Policy::from_bytes(&b).unwrap();
    assert_eq!((p.groups(), p.info().groups), (2, 2));
    let mut s = Scratch::new();
    for (o, _) in &calib[..20] {
        // Labels 2 and 3 were never trained: they read row 1, as the float
        // actor does.
        let last = p.act(o, 1, &mut s);
        assert_eq!(p.act(o, 2, &mut s), last);
        assert_eq!(p.act(o, 3, &mut s), last);
        assert_eq!(a.forward(o, 3).action, a.forward(o, 1).action);
        assert_ne!(p.act(o, 0, &mut s), last, "rows 0 and 1 differ");
    }
    let env = open_envelope(&b).unwrap();
    let (pl, _): (Payload<'_>, _) = postcard::take_from_bytes(env.payload).unwrap();
    for (groups, numbering, field) in [(0u8, 0u8, "groups"), (5, 0, "groups"), (2, 2, "numbering")]
    {
        let b3 = seal(&pl, &Trailer { groups, numbering });
        assert_eq!(
            Policy::from_bytes(&b3).unwrap_err(),
            BlobError::BadValue { field }
        );
    }
    let spatial = seal(
        &pl,
        &Trailer {
            groups: 2,
            numbering: 1,
        },
    );
    assert_eq!(Policy::from_bytes(&spatial).unwrap().numbering(), 1);
}

#[test]
fn self_term_after_the_softmax_matches_the_float_actor() {
    let mut a = random_actor(15);
    a.flags.self_after_softmax = true;
    let calib = synthetic_observations(6, 512);
    let b = quantize_to_blob(&a, &calib).unwrap();
    let p = Policy::from_bytes(&b).unwrap();
    assert!(p.info().flags.self_after_softmax);
    let mut before = a.clone();
    before.flags.self_after_softmax = false;
    let (mut worst, mut moved) = (0.0f32, 0usize);
    for (o, _) in synthetic_observations(16, 1000) {
        let (mf, _) = a.message(&o);
        let mq = p.message(&o);
        for (x, y) in mf.iter().zip(&mq) {
            worst = worst.max((x - y).abs());
        }
        if mf != before.message(&o).0 {
            moved += 1;
        }
    }
    assert!(worst < 0.05, "int8 message error {worst}");
    assert!(
        moved > 500,
        "the switch changes the message ({moved} of 1000)"
    );
}

#[test]
fn velocity_head_blob_flies_like_its_float_actor() {
    use swarmpilot_runtime::actor::ActionHead;
    let mut a = random_actor(13);
    a.flags.head = ActionHead::Velocity;
    let calib = synthetic_observations(4, 512);
    let b = quantize_to_blob(&a, &calib).unwrap();
    let p = Policy::from_bytes(&b).unwrap();
    assert_eq!(p.info().flags.head, ActionHead::Velocity);
    let mut s = Scratch::new();
    let (mut worst, mut sum, mut n) = (0.0f32, 0.0f64, 0);
    for (o, g) in synthetic_observations(14, 1000) {
        let f = a.forward(&o, g);
        let q = p.act(&o, g, &mut s);
        // The same function of the mean as the float actor.
        assert_eq!(
            q,
            swarmpilot_runtime::actor::velocity_action(&p.mean(&o, g, &mut s))
        );
        // Heading error weighted by speed (a slow UAV's heading hardly
        // matters): the displacement error per step, as a share of v_max.
        let th = |x: [f32; 2]| (x[0] + 1.0) * std::f32::consts::PI;
        let (vf, vq) = (f.action[1], q[1]);
        let dx = vf * th(f.action).cos() - vq * th(q).cos();
        let dy = vf * th(f.action).sin() - vq * th(q).sin();
        let e = (dx * dx + dy * dy).sqrt();
        worst = worst.max(e);
        sum += e as f64;
        n += 1;
    }
    let mean = sum / n as f64;
    println!("velocity head: max |Δv|/v_max = {worst:.4}, mean = {mean:.5}");
    assert!(worst < 0.1 && mean < 0.01, "{worst} {mean}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]
    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        let _ = Policy::from_bytes(&bytes);
        let mut b = b"SWPB".to_vec();
        b.extend_from_slice(&bytes);
        let _ = Policy::from_bytes(&b);
    }

    #[test]
    fn any_observation_gives_a_finite_action_in_range(
        vals in proptest::collection::vec(prop_oneof![Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY), -2.0f32..2.0], OBS_DIM),
        group in 0u8..=u8::MAX,
    ) {
        let (_, b) = blob(11);
        let p = Policy::from_bytes(&b).unwrap();
        let mut o = [0.0f32; OBS_DIM];
        o.copy_from_slice(&vals);
        let a = p.act(&o, group, &mut Scratch::new());
        prop_assert!((-1.0..=1.0).contains(&a[0]) && (0.0..=1.0).contains(&a[1]), "{:?}", a);
    }
}

#[test]
fn a_recurrent_blob_is_version_3_and_steps_like_its_float_actor() {
    use swarmpilot_runtime::actor::GRU_HIDDEN;
    use swarmpilot_runtime::policy::{State, FEED_FORWARD_VERSION, FORMAT_VERSION, GRU_MACS};
    use swarmpilot_runtime::quant::random_recurrent_actor;
    let (_, ff) = blob(4);
    assert_eq!(
        Policy::from_bytes(&ff).unwrap().info().version,
        FEED_FORWARD_VERSION
    );
    for seed in [5u64, 6] {
        let a = random_recurrent_actor(seed);
        let calib = synthetic_observations(seed ^ 0xca11b, 512);
        let b = quantize_to_blob(&a, &calib).unwrap();
        let p = Policy::from_bytes(&b).unwrap();
        let info = p.info();
        assert!(p.recurrent());
        assert_eq!(info.version, FORMAT_VERSION);
        assert_eq!(info.state_len, GRU_HIDDEN);
        assert_eq!(info.macs, MACS + GRU_MACS);
        // Episodes of 40 steps, the state carried from step to step: the
        // int8 state follows the float one (no drift builds up), and the
        // actions agree as closely as the feed-forward policy's do.
        let obs = synthetic_observations(seed + 200, 400);
        let mut s = Scratch::new();
        let (mut max_err, mut sum_err, mut n, mut max_state) = (0.0f32, 0.0f64, 0, 0.0f32);
        for episode in obs.chunks(40) {
            let mut fs = [0.0f32; GRU_HIDDEN];
            let mut qs = State::new();
            for (o, g) in episode {
                let f = a.step(o, *g, &mut fs).action;
                let q = p.step(o, *g, &mut s, &mut qs);
                for k in 0..2 {
                    let e = (f[k] - q[k]).abs();
                    max_err = max_err.max(e);
                    sum_err += e as f64;
                    n += 1;
                }
                for (x, y) in fs.iter().zip(qs.values()) {
                    max_state = max_state.max((x - y).abs());
                }
            }
        }
        let mean = sum_err / n as f64;
        println!(
            "seed {seed}: max |Δaction| = {max_err:.4}, mean = {mean:.5}, max |Δstate| = {max_state:.4}"
        );
        assert!(max_err < 0.08, "seed {seed}: max error {max_err}");
        assert!(mean < 0.005, "seed {seed}: mean error {mean}");
        assert!(max_state < 0.1, "seed {seed}: state error {max_state}");
        // The state matters: the same observation from another state
        // gives another action, and `act` is one step from the reset state.
        let (o, g) = &obs[0];
        let mut fresh = State::new();
        let first = p.step(o, *g, &mut s, &mut fresh);
        assert_eq!(first, p.act(o, *g, &mut s));
        assert_ne!(p.step(o, *g, &mut s, &mut fresh), first);
        fresh.reset();
        assert_eq!(p.step(o, *g, &mut s, &mut fresh), first);
        // Every truncation is an error, not a panic.
        for cut in 0..b.len() {
            assert!(Policy::from_bytes(&b[..cut]).is_err());
        }
    }
}
