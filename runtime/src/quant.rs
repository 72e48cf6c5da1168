//! Post-training int8 quantisation and the blob writer (feature `alloc`):
//! the host side of [`crate::policy`], so the format and its arithmetic are
//! defined in one crate.
//!
//! Weights: symmetric, per output channel, `s_w[o] = max|W[o,·]| / 127`.
//! Activations: symmetric, per tensor, `s = c / 127` over a calibration set
//! of observations (the trainer calibrates on rollouts): `c = max|x|` for
//! the inputs and GCN layers; for the two ReLU hidden layers of the MLP the
//! clip `c ≤ max` that minimises the mean squared quantisation error (their
//! long tails would otherwise waste most of the 127 levels; the rare larger
//! values saturate). On five trained 3×8 policies this lowered the mean
//! float-vs-int8 action error by 3–8 % and the maximum by 7–38 %. Hidden
//! layers requantise with a 31-bit fixed-point multiplier.

extern crate alloc;
use alloc::vec::Vec;

use crate::actor::{
    aggregate, aggregate_row, ego_graph, gcn_first, mlp_input, relu, ActorF32, GroupLabel, Linear,
    EMB_DIM, GCN_HIDDEN, GCN_OUT, G_MAX, MLP_HIDDEN, NODES, NODE_FEAT,
};
use crate::obs::{Ego, Neighbour, ObsEncoder, ObsScale, K_FAULTS, K_NEIGHBOURS, K_ZONES, OBS_DIM};
use crate::policy::{
    Envelope, GcnLayer, HiddenLayer, OutputLayer, Payload, Recurrent, Trailer,
    FEED_FORWARD_VERSION, FORMAT_VERSION, MAGIC,
};
use crate::Rect;

/// Why quantisation failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QuantError {
    /// No calibration samples were given.
    NoCalibration,
    /// A weight or activation is not finite.
    NonFinite,
}

impl core::fmt::Display for QuantError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            QuantError::NoCalibration => {
                write!(f, "quantisation needs at least one calibration observation")
            }
            QuantError::NonFinite => write!(f, "the actor has non-finite weights or activations"),
        }
    }
}

/// Largest `|v|` (0 for an empty input; NaN makes it NaN).
fn absmax<'a>(v: impl IntoIterator<Item = &'a f32>) -> f32 {
    v.into_iter().fold(0.0f32, |m, x| {
        if x.abs() > m || x.is_nan() {
            x.abs()
        } else {
            m
        }
    })
}

/// The clipping range of a ReLU activation that minimises the mean
/// squared int8 quantisation error over the calibration values (a search
/// over 64 fractions of the maximum, from 0.3 to 1).
fn mse_clip(values: &[f32], max: f32) -> f32 {
    if values.is_empty() || max.is_nan() || max <= 0.0 {
        return max;
    }
    let mut best = (f64::INFINITY, max);
    for k in 0..64 {
        let c = max * (0.3 + 0.7 * (k as f32 + 1.0) / 64.0);
        let s = c / 127.0;
        let inv = 1.0 / s;
        let err: f64 = values
            .iter()
            .map(|&x| {
                let d = (x - crate::policy::quantize(x, inv) as f32 * s) as f64;
                d * d
            })
            .sum();
        if err < best.0 {
            best = (err, c);
        }
    }
    best.1
}

/// An activation scale from a range: `max / 127`, at least `1e-8`.
fn act_scale(max: f32) -> f32 {
    (max / 127.0).max(1e-8)
}

fn q8(x: f32, s: f32) -> u8 {
    crate::policy::quantize(x, 1.0 / s) as u8
}

fn le_f32(v: impl IntoIterator<Item = f32>) -> Vec<u8> {
    v.into_iter().flat_map(f32::to_le_bytes).collect()
}

fn le_i32(v: impl IntoIterator<Item = i32>) -> Vec<u8> {
    v.into_iter().flat_map(i32::to_le_bytes).collect()
}

/// Per-row symmetric int8 weights and their scales.
fn quantize_rows<const I: usize, const O: usize>(l: &Linear<I, O>) -> (Vec<u8>, [f32; O]) {
    let mut s = [0.0f32; O];
    let mut w = Vec::with_capacity(I * O);
    for (o, row) in l.w.iter().enumerate() {
        s[o] = (absmax(row) / 127.0).max(1e-12);
        w.extend(row.iter().map(|&v| q8(v, s[o])));
    }
    (w, s)
}

/// `M = m·2^−t`, `m ∈ [2^30, 2^31)`, `1 ≤ t ≤ 62`.
fn fixed_point(m: f64) -> (i32, u8) {
    if m.is_nan() || m <= 0.0 {
        return (1 << 30, 62);
    }
    let (f, e) = libm::frexp(m); // m = f·2^e, f ∈ [0.5, 1)
    let mut q = libm::round(f * (1u64 << 31) as f64) as i64;
    let mut t = 31 - e;
    if q == 1 << 31 {
        q = 1 << 30;
        t -= 1;
    }
    if t < 1 {
        return (i32::MAX, 1);
    }
    if t > 62 {
        return (1 << 30, 62);
    }
    (q as i32, t as u8)
}

struct OwnedGcn {
    in_scale: f32,
    weight: Vec<u8>,
    dequant: Vec<u8>,
    bias: Vec<u8>,
}

fn gcn_layer<const I: usize, const O: usize>(l: &Linear<I, O>, in_scale: f32) -> OwnedGcn {
    let (weight, s) = quantize_rows(l);
    OwnedGcn {
        in_scale,
        weight,
        dequant: le_f32(s.iter().map(|&sw| in_scale * sw)),
        bias: le_f32(l.b.iter().copied()),
    }
}

struct OwnedHidden {
    weight: Vec<u8>,
    bias: Vec<u8>,
    mult: Vec<u8>,
    shift: Vec<u8>,
    out_scale: f32,
}

fn hidden_layer<const I: usize, const O: usize>(
    l: &Linear<I, O>,
    in_scale: f32,
    out_scale: f32,
) -> OwnedHidden {
    let (weight, s) = quantize_rows(l);
    let mut bias = Vec::new();
    let mut mult = Vec::new();
    let mut shift = Vec::new();
    for (&sw, &bf) in s.iter().zip(&l.b) {
        let acc_scale = in_scale as f64 * sw as f64;
        let b = libm::round(bf as f64 / acc_scale).clamp(-(1i64 << 30) as f64, (1i64 << 30) as f64);
        bias.push(b as i32);
        let (m, t) = fixed_point(acc_scale / out_scale as f64);
        mult.push(m);
        shift.push(t);
    }
    OwnedHidden {
        weight,
        bias: le_i32(bias),
        mult: le_i32(mult),
        shift,
        out_scale,
    }
}

/// The activation ranges seen on the calibration set, from the `f32`
/// reference actor.
#[derive(Default)]
struct Ranges {
    node: f32,
    q_hidden: f32,
    k_hidden: f32,
    mlp_in: f32,
    h1: f32,
    h2: f32,
}

/// Largest input of an encoder's second layer: `|Â[i]·H|` over the rows
/// it is evaluated for.
fn gcn_second_input_max(
    g: &crate::actor::EgoGraph,
    ax: &[[f32; NODE_FEAT]; NODES],
    l1: &Linear<NODE_FEAT, GCN_HIDDEN>,
    rows: impl Iterator<Item = usize>,
) -> f32 {
    let h = gcn_first(g, ax, l1);
    rows.map(|i| absmax(&aggregate_row(&g.a_hat[i], &h)))
        .fold(0.0, f32::max)
}

/// Quantises `actor`, calibrating activation scales on `calibration`
/// (observations with their group labels), and writes the policy blob.
pub fn quantize_to_blob(
    actor: &ActorF32,
    calibration: &[([f32; OBS_DIM], GroupLabel)],
) -> Result<Vec<u8>, QuantError> {
    if calibration.is_empty() {
        return Err(QuantError::NoCalibration);
    }
    let mut r = Ranges::default();
    let mut h1_all = Vec::new();
    let mut h2_all = Vec::new();
    for (obs, group) in calibration {
        let g = ego_graph(obs);
        let ax = aggregate(&g.a_hat, &g.x);
        r.node = r.node.max(absmax(ax.iter().flatten()));
        r.q_hidden = r
            .q_hidden
            .max(gcn_second_input_max(&g, &ax, &actor.q1, 0..1));
        let first_key = usize::from(!actor.flags.self_after_softmax);
        let present = (first_key..NODES).filter(|&j| g.present[j]);
        r.k_hidden = r
            .k_hidden
            .max(gcn_second_input_max(&g, &ax, &actor.k1, present));
        let (msg, _) = actor.message(obs);
        let x = mlp_input(obs, &msg, &actor.embedding(*group));
        r.mlp_in = r.mlp_in.max(absmax(&x));
        let mut h1 = actor.l1.apply(&x);
        relu(&mut h1);
        r.h1 = r.h1.max(absmax(&h1));
        h1_all.extend(h1.iter().copied().filter(|&v| v > 0.0));
        let mut h2 = actor.l2.apply(&h1);
        relu(&mut h2);
        r.h2 = r.h2.max(absmax(&h2));
        h2_all.extend(h2.iter().copied().filter(|&v| v > 0.0));
    }
    let all = [r.node, r.q_hidden, r.k_hidden, r.mlp_in, r.h1, r.h2];
    if all.iter().any(|v| !v.is_finite()) {
        return Err(QuantError::NonFinite);
    }
    let s_node = act_scale(r.node);
    let q1 = gcn_layer(&actor.q1, s_node);
    let q2 = gcn_layer(&actor.q2, act_scale(r.q_hidden));
    let k1 = gcn_layer(&actor.k1, s_node);
    let k2 = gcn_layer(&actor.k2, act_scale(r.k_hidden));
    let s_in = act_scale(r.mlp_in);
    let s_h1 = act_scale(mse_clip(&h1_all, r.h1));
    let s_h2 = act_scale(mse_clip(&h2_all, r.h2));
    let l1 = hidden_layer(&actor.l1, s_in, s_h1);
    let l2 = hidden_layer(&actor.l2, s_h1, s_h2);
    // The recurrent actor's GRU reads the int8 latent as it is; its state
    // (in [−1, 1]) is quantised at a fixed 1/127 for the state weights and
    // for the head, which then reads the state instead of the latent.
    let gru = actor
        .gru
        .as_ref()
        .map(|g| (gcn_layer(&g.wi, s_h2), gcn_layer(&g.wh, STATE_SCALE)));
    let s_head = if gru.is_some() { STATE_SCALE } else { s_h2 };
    let (hw, hs) = quantize_rows(&actor.head);
    let head_bias = le_i32(actor.head.b.iter().zip(&hs).map(|(&b, &sw)| {
        libm::round(b as f64 / (s_head as f64 * sw as f64))
            .clamp(-(1i64 << 30) as f64, (1i64 << 30) as f64) as i32
    }));
    let head_dequant = le_f32(hs.iter().map(|&sw| s_head * sw));
    let embedding = le_f32(actor.emb.iter().flatten().copied());
    fn g(o: &OwnedGcn) -> GcnLayer<'_> {
        GcnLayer {
            in_scale: o.in_scale,
            weight: &o.weight,
            dequant: &o.dequant,
            bias: &o.bias,
        }
    }
    fn h(o: &OwnedHidden) -> HiddenLayer<'_> {
        HiddenLayer {
            weight: &o.weight,
            bias: &o.bias,
            mult: &o.mult,
            shift: &o.shift,
            out_scale: o.out_scale,
        }
    }
    let payload = Payload {
        obs_dim: OBS_DIM as u16,
        k_neighbours: K_NEIGHBOURS as u8,
        k_faults: K_FAULTS as u8,
        k_zones: K_ZONES as u8,
        g_max: G_MAX as u8,
        node_feat: NODE_FEAT as u8,
        gcn_hidden: GCN_HIDDEN as u16,
        gcn_out: GCN_OUT as u16,
        emb_dim: EMB_DIM as u8,
        mlp_hidden: MLP_HIDDEN as u16,
        action_dim: crate::actor::ACTION_DIM as u8,
        flags: actor.flags.bits(),
        q1: g(&q1),
        q2: g(&q2),
        k1: g(&k1),
        k2: g(&k2),
        embedding: &embedding,
        in_scale: s_in,
        l1: h(&l1),
        l2: h(&l2),
        head: OutputLayer {
            weight: &hw,
            bias: &head_bias,
            dequant: &head_dequant,
        },
    };
    let trailer = Trailer {
        groups: actor.groups.clamp(1, G_MAX) as u8,
        numbering: actor.numbering,
    };
    Ok(match &gru {
        Some((wi, wh)) => seal_recurrent(
            &payload,
            &trailer,
            &Recurrent {
                gru_hidden: crate::actor::GRU_HIDDEN as u16,
                wi: g(wi),
                wh: g(wh),
            },
        ),
        None => seal(&payload, &trailer),
    })
}

/// The scale of the recurrent actor's int8 state: a GRU state lies in
/// `[−1, 1]`.
pub const STATE_SCALE: f32 = 1.0 / 127.0;

/// Wraps a feed-forward policy's payload and its trailer into the envelope
/// (magic, version [`FEED_FORWARD_VERSION`], CRC-32).
pub fn seal(payload: &Payload<'_>, trailer: &Trailer) -> Vec<u8> {
    seal_parts(payload, trailer, None)
}

/// Wraps a recurrent policy's payload, trailer and GRU into the envelope
/// (format version [`FORMAT_VERSION`]).
pub fn seal_recurrent(payload: &Payload<'_>, trailer: &Trailer, gru: &Recurrent<'_>) -> Vec<u8> {
    seal_parts(payload, trailer, Some(gru))
}

fn seal_parts(payload: &Payload<'_>, trailer: &Trailer, gru: Option<&Recurrent<'_>>) -> Vec<u8> {
    let mut bytes = postcard::to_allocvec(payload).expect("postcard encodes into a Vec");
    bytes.extend(postcard::to_allocvec(trailer).expect("postcard encodes into a Vec"));
    if let Some(g) = gru {
        bytes.extend(postcard::to_allocvec(g).expect("postcard encodes into a Vec"));
    }
    let env = Envelope {
        magic: MAGIC,
        version: if gru.is_some() {
            FORMAT_VERSION
        } else {
            FEED_FORWARD_VERSION
        },
        crc32: crc32fast::hash(&bytes),
        payload: &bytes,
    };
    postcard::to_allocvec(&env).expect("postcard encodes into a Vec")
}

/// Seed of the golden vectors' actor (`runtime/tests/golden/`); its
/// calibration set is seed + 1, its input records seed + 2.
pub const GOLDEN_SEED: u64 = 2026;

/// The actor of the golden vectors: [`random_actor`] of [`GOLDEN_SEED`]
/// with the default velocity action head, so the firmware checks the bits
/// of `atan2f`, `hypotf` and `tanhf` on the Cortex-M4 too.
pub fn golden_actor() -> ActorF32 {
    let mut a = random_actor(GOLDEN_SEED);
    a.flags.head = crate::actor::ActionHead::Velocity;
    a
}

/// The recurrent actor of the golden vectors
/// (`runtime/tests/golden/recurrent.blob`): [`random_recurrent_actor`] of
/// [`GOLDEN_SEED`] with the velocity head; its calibration set is the
/// feed-forward one's.
pub fn golden_recurrent_actor() -> ActorF32 {
    let mut a = random_recurrent_actor(GOLDEN_SEED);
    a.flags.head = crate::actor::ActionHead::Velocity;
    a
}

/// Steps per sequence of the recurrent golden vectors: the state is reset
/// at every record whose index is a multiple of this.
pub const GOLDEN_SEQUENCE: usize = 8;

/// A randomly initialised actor (uniform Glorot, seeded): for tests,
/// golden vectors and benchmarks.
pub fn random_actor(seed: u64) -> ActorF32 {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    fn fill<const I: usize, const O: usize>(l: &mut Linear<I, O>, rng: &mut impl Rng) {
        let a = libm::sqrtf(6.0 / (I + O) as f32);
        for row in l.w.iter_mut() {
            for w in row.iter_mut() {
                *w = rng.gen_range(-a..a);
            }
        }
        for b in l.b.iter_mut() {
            *b = rng.gen_range(-0.1..0.1);
        }
    }
    let mut a = ActorF32::zeros();
    fill(&mut a.q1, &mut rng);
    fill(&mut a.q2, &mut rng);
    fill(&mut a.k1, &mut rng);
    fill(&mut a.k2, &mut rng);
    fill(&mut a.l1, &mut rng);
    fill(&mut a.l2, &mut rng);
    fill(&mut a.head, &mut rng);
    for row in a.emb.iter_mut() {
        for v in row.iter_mut() {
            *v = rng.gen_range(-1.0..1.0);
        }
    }
    a
}

/// [`random_actor`] made recurrent: the same layers, and a GRU with
/// random weights of the same range (seeded by `seed` too).
pub fn random_recurrent_actor(seed: u64) -> ActorF32 {
    use rand::{Rng, SeedableRng};
    let mut a = random_actor(seed);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x6752_5500);
    let mut g = crate::actor::GruF32::zeros();
    let lim = libm::sqrtf(6.0 / (crate::actor::GRU_GATES + crate::actor::GRU_HIDDEN) as f32);
    for row in g.wi.w.iter_mut().chain(g.wh.w.iter_mut()) {
        for w in row.iter_mut() {
            *w = rng.gen_range(-lim..lim);
        }
    }
    for b in g.wi.b.iter_mut().chain(g.wh.b.iter_mut()) {
        *b = rng.gen_range(-0.1..0.1);
    }
    a.gru = Some(g);
    a
}

/// An actor whose every decision has the pre-squash mean `mu` with action
/// head `head`, whatever it observes: a constant latent (the MLP's biases,
/// through weights too small to matter; int8 needs nonzero weights for
/// its scales) read by a head whose row `k` sums it to `mu[k]`. For tests
/// of what stands between a policy and the vehicles: with the velocity
/// head, `mu = [3, 0]` flies east at `tanh 3` of full speed, straight at
/// whatever lies there.
pub fn constant_actor(
    mu: [f32; crate::actor::ACTION_DIM],
    head: crate::actor::ActionHead,
) -> ActorF32 {
    let mut a = ActorF32::zeros();
    a.flags.head = head;
    a.l1.w.iter_mut().for_each(|row| row.fill(1e-4));
    a.l2.w.iter_mut().for_each(|row| row.fill(1e-4));
    a.l1.b.fill(1.0);
    a.l2.b.fill(1.0);
    for (row, m) in a.head.w.iter_mut().zip(mu) {
        row.fill(m / MLP_HIDDEN as f32);
    }
    a
}

/// Observations of random swarms (5–12 UAVs, 4–20 faults, the 8×20
/// scenario's two first zones, over a 100 m area), encoded with the
/// runtime's encoder, with random group labels: for calibration in tests,
/// golden vectors and benchmarks. The trainer calibrates on rollouts.
pub fn synthetic_observations(seed: u64, n: usize) -> Vec<([f32; OBS_DIM], GroupLabel)> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let enc = ObsEncoder::new(ObsScale {
        area_m: 100.0,
        v_max_mps: 10.0,
        obs_radius_m: 30.0,
        comm_range_m: 50.0,
    });
    let zones = [
        Rect::from_corners([15.0, 65.0], [30.0, 80.0]),
        Rect::from_corners([60.0, 15.0], [80.0, 28.0]),
    ];
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let nu = rng.gen_range(5..=12);
        let nf = rng.gen_range(4..=20);
        let mut pt = || [rng.gen_range(0.0f32..100.0), rng.gen_range(0.0f32..100.0)];
        let uavs: Vec<(crate::Vec2, crate::Vec2)> = (0..nu).map(|_| (pt(), pt())).collect();
        let faults: Vec<crate::Vec2> = (0..nf).map(|_| pt()).collect();
        let ego_i = 0;
        let (p, v) = uavs[ego_i];
        let vel = [(v[0] - 50.0) / 5.0, (v[1] - 50.0) / 5.0];
        let ego = Ego {
            pos: p,
            vel,
            energy_frac: rng.gen_range(0.0..1.0),
        };
        let nb: Vec<Neighbour> = uavs[1..]
            .iter()
            .map(|&(p, v)| Neighbour {
                pos: p,
                vel: [(v[0] - 50.0) / 5.0, (v[1] - 50.0) / 5.0],
            })
            .collect();
        let mut o = [0.0f32; OBS_DIM];
        enc.encode(&ego, &nb, &faults, &zones, &mut o);
        out.push((o, rng.gen_range(0..G_MAX) as GroupLabel));
    }
    out
}
