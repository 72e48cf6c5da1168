//! The int8 actor and its policy blob.
//!
//! A blob is a postcard-encoded envelope `{ magic, version, crc32, payload }`
//! whose payload holds the capacities and layer sizes it was built for, the
//! quantisation parameters and the int8 weights (format: `runtime/BLOB.md`).
//! [`Policy::from_bytes`] validates all of it and borrows the weights from
//! the blob: in flash on a flight controller, nothing is copied to RAM.
//!
//! The computation is the one of [`crate::actor`]: the ego graph, the
//! attention and the squashing are the same functions; the dense products
//! are int8 × int8 → int32. GCN layers dequantise their products to `f32`
//! for the normalised-adjacency aggregation; the MLP's hidden layers stay
//! integer, with fixed-point requantisation (ReLU folded into the clamp);
//! the head dequantises the pre-squash mean. Integer arithmetic is exact and
//! the few `f32` operations are IEEE operations in a fixed order (and `libm`
//! for `exp`, `sqrt`, `tanh`), so the same input gives the same output bits
//! on x86-64 and on a Cortex-M4.

use crate::actor::{
    aggregate, aggregate_row, attention_message, ego_graph, gru_unit, mlp_input, trained_row,
    ActorFlags, EgoGraph, GroupLabel, ACTION_DIM, EMB_DIM, GCN_HIDDEN, GCN_OUT, GRU_GATES,
    GRU_HIDDEN, G_MAX, MLP_HIDDEN, MLP_IN, MSG_DIM, NODES, NODE_FEAT,
};
use crate::kernel::{matvec_i8_fixed, matvec_i8_fixed_each};
use crate::obs::{neighbour_present, K_FAULTS, K_NEIGHBOURS, K_ZONES, OBS_DIM};
use serde::{Deserialize, Serialize};

/// First four bytes of every policy blob.
pub const MAGIC: [u8; 4] = *b"SWPB";
/// The newest blob format version this runtime reads and writes. Version
/// 2 adds, after the payload of version 1, a [`Trailer`] (the trained
/// number of groups) and flag bit 2 (the velocity action head); version 3
/// adds, after the trailer, the recurrent actor's GRU ([`Recurrent`]).
/// Feed-forward policies are written as version 2
/// ([`FEED_FORWARD_VERSION`]), recurrent ones as version 3, so a runtime
/// that cannot run the GRU refuses a recurrent blob by its version.
pub const FORMAT_VERSION: u16 = 3;
/// The format version of a feed-forward policy's blob.
pub const FEED_FORWARD_VERSION: u16 = 2;
/// The oldest format version this runtime still reads (its blobs have no
/// trailer and the squash head).
pub const OLDEST_FORMAT_VERSION: u16 = 1;

/// Why a blob was rejected. Every input gives one of these, never a panic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlobError {
    /// The first bytes are not [`MAGIC`].
    BadMagic,
    /// The blob's format version is not in
    /// [`OLDEST_FORMAT_VERSION`]`..=`[`FORMAT_VERSION`].
    UnsupportedVersion(u16),
    /// The blob ends before its content does.
    Truncated,
    /// The CRC-32 of the payload does not match the stored one.
    Checksum {
        /// CRC-32 stored in the blob.
        stored: u32,
        /// CRC-32 of the payload as read.
        computed: u32,
    },
    /// The blob was built for other capacities or layer sizes than this
    /// runtime's.
    CapacityMismatch {
        /// Which capacity.
        field: &'static str,
        /// The blob's value.
        blob: u32,
        /// This runtime's value.
        runtime: u32,
    },
    /// An array's length does not match the layer sizes.
    Shape {
        /// Which array.
        field: &'static str,
    },
    /// A quantisation parameter is out of range (non-finite or
    /// non-positive scale, shift out of range, unknown flag bits).
    BadValue {
        /// Which parameter.
        field: &'static str,
    },
    /// The bytes do not decode as the format (or bytes follow its end).
    Malformed,
}

impl core::fmt::Display for BlobError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            BlobError::BadMagic => write!(f, "not a swarmpilot policy blob (bad magic)"),
            BlobError::UnsupportedVersion(v) => write!(
                f,
                "blob format version {v} is not supported (this runtime reads versions {OLDEST_FORMAT_VERSION} to {FORMAT_VERSION})"
            ),
            BlobError::Truncated => write!(f, "blob is truncated"),
            BlobError::Checksum { stored, computed } => write!(
                f,
                "blob checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
            ),
            BlobError::CapacityMismatch {
                field,
                blob,
                runtime,
            } => write!(
                f,
                "blob built for {field} = {blob}, this runtime has {field} = {runtime}"
            ),
            BlobError::Shape { field } => write!(f, "blob array `{field}` has the wrong length"),
            BlobError::BadValue { field } => write!(f, "blob parameter `{field}` is out of range"),
            BlobError::Malformed => write!(f, "blob is malformed"),
        }
    }
}

/// The outer layer of a blob, stable across format versions.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq)]
pub struct Envelope<'a> {
    /// [`MAGIC`].
    pub magic: [u8; 4],
    /// [`FORMAT_VERSION`].
    pub version: u16,
    /// CRC-32 (IEEE 802.3, as zlib) of `payload`.
    pub crc32: u32,
    /// The postcard encoding of a [`Payload`].
    pub payload: &'a [u8],
}

/// A GCN layer: int8 weights, `f32` dequantisation and bias.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq)]
pub struct GcnLayer<'a> {
    /// Scale of the layer's int8 input: `q = round(x / in_scale)`.
    pub in_scale: f32,
    /// `[out][in]` int8 weights, row-major.
    pub weight: &'a [u8],
    /// Per output, `f32` LE: `in_scale · weight_scale[o]`, the factor that
    /// turns the int32 product into the real `X·W`.
    pub dequant: &'a [u8],
    /// Per output, `f32` LE: the bias added after aggregation.
    pub bias: &'a [u8],
}

/// A hidden MLP layer with ReLU, integer in and out.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq)]
pub struct HiddenLayer<'a> {
    /// `[out][in]` int8 weights, row-major.
    pub weight: &'a [u8],
    /// Per output, `i32` LE: the bias in units of `in_scale · weight_scale[o]`.
    pub bias: &'a [u8],
    /// Per output, `i32` LE: fixed-point multiplier `m ∈ [2^30, 2^31)`.
    pub mult: &'a [u8],
    /// Per output: `t` of `y = round(acc · m / 2^t)`, `1 ≤ t ≤ 62`.
    pub shift: &'a [u8],
    /// Scale of the layer's int8 output (for the next layer's input).
    pub out_scale: f32,
}

/// The action head: integer in, `f32` out.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq)]
pub struct OutputLayer<'a> {
    /// `[out][in]` int8 weights, row-major.
    pub weight: &'a [u8],
    /// Per output, `i32` LE: the bias in units of `dequant[o]`.
    pub bias: &'a [u8],
    /// Per output, `f32` LE: turns the int32 sum into the pre-squash mean.
    pub dequant: &'a [u8],
}

/// What format version 2 appends to the [`Payload`].
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
pub struct Trailer {
    /// Group labels the embedding table was trained on, `1..=g_max`.
    pub groups: u8,
    /// How the grouper numbered the labels in training: 0 by first
    /// appearance (the lowest UAV id), 1 in the canonical spatial order
    /// (the angle of each group's centroid around the area's centre). A
    /// grouper flying this policy numbers the same way.
    pub numbering: u8,
}

/// What format version 3 appends after the [`Trailer`]: the GRU of the
/// recurrent actor (between the latent and the head, whose input is then
/// the GRU's new state), as two layers of int8 weights with `f32`
/// dequantisation and bias (the layout of a [`GcnLayer`]):
///
/// - `wi` (`GRU_GATES × MLP_HIDDEN`) reads the int8 latent as it is, so its
///   `in_scale` is the second hidden layer's `out_scale`;
/// - `wh` (`GRU_GATES × GRU_HIDDEN`) reads the state quantised with its
///   `in_scale` (the exporter writes `1/127`: a GRU state lies in `[−1, 1]`),
///   and so does the head.
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq)]
pub struct Recurrent<'a> {
    /// Values of the state ([`GRU_HIDDEN`]): the size of the caller's
    /// [`State`].
    pub gru_hidden: u16,
    /// Input weights, rows `[r; z; n]`.
    #[serde(borrow)]
    pub wi: GcnLayer<'a>,
    /// State weights, rows `[r; z; n]`.
    #[serde(borrow)]
    pub wh: GcnLayer<'a>,
}

/// The payload (format version 1's whole payload; version 2 follows it
/// with a [`Trailer`], version 3 with a [`Trailer`] and a [`Recurrent`]).
#[derive(Serialize, Deserialize, Debug, Clone, Copy, PartialEq)]
pub struct Payload<'a> {
    /// Observation length ([`OBS_DIM`]).
    pub obs_dim: u16,
    /// Neighbour slots ([`K_NEIGHBOURS`]).
    pub k_neighbours: u8,
    /// Fault slots ([`K_FAULTS`]).
    pub k_faults: u8,
    /// Zone slots ([`K_ZONES`]).
    pub k_zones: u8,
    /// Group embedding rows ([`G_MAX`]).
    pub g_max: u8,
    /// Node features ([`NODE_FEAT`]).
    pub node_feat: u8,
    /// First GCN layer width ([`GCN_HIDDEN`]).
    pub gcn_hidden: u16,
    /// Query/key width ([`GCN_OUT`]).
    pub gcn_out: u16,
    /// Embedding width ([`EMB_DIM`]).
    pub emb_dim: u8,
    /// MLP hidden width ([`MLP_HIDDEN`]).
    pub mlp_hidden: u16,
    /// Action values ([`ACTION_DIM`]).
    pub action_dim: u8,
    /// [`ActorFlags::bits`].
    pub flags: u8,
    /// Query encoder layer 1.
    pub q1: GcnLayer<'a>,
    /// Query encoder layer 2.
    pub q2: GcnLayer<'a>,
    /// Key encoder layer 1.
    pub k1: GcnLayer<'a>,
    /// Key encoder layer 2.
    pub k2: GcnLayer<'a>,
    /// Group embedding table, `[g_max][emb_dim]` `f32` LE.
    pub embedding: &'a [u8],
    /// Scale of the MLP's int8 input `[obs, m, z]`.
    pub in_scale: f32,
    /// MLP layer 1.
    pub l1: HiddenLayer<'a>,
    /// MLP layer 2 (output: the latent).
    pub l2: HiddenLayer<'a>,
    /// Action head.
    pub head: OutputLayer<'a>,
}

/// Reads little-endian `f32` number `i` of `b` (validated lengths only).
#[inline(always)]
fn f32_at(b: &[u8], i: usize) -> f32 {
    let mut w = [0u8; 4];
    w.copy_from_slice(&b[4 * i..4 * i + 4]);
    f32::from_le_bytes(w)
}

/// Reads little-endian `i32` number `i` of `b` (validated lengths only).
#[inline(always)]
fn i32_at(b: &[u8], i: usize) -> i32 {
    let mut w = [0u8; 4];
    w.copy_from_slice(&b[4 * i..4 * i + 4]);
    i32::from_le_bytes(w)
}

/// `x · inv_s` (`inv_s = 1/s`, the reciprocal of the scale, computed once)
/// rounded half away from zero and clamped to the symmetric int8 range
/// `[−127, 127]`; NaN gives 0. Computed on the magnitude (`|t| + ½`
/// truncated by Rust's saturating `as i32`, clamped to `[0, 127]`: one
/// `USAT` on Arm) with the sign of
/// `t` put back: plain IEEE operations, the same bits everywhere, and the
/// same result as `(t + ½·sign t)` truncated and clamped (negation is exact
/// and round-to-nearest is symmetric; a test checks the two agree).
#[inline]
pub fn quantize(x: f32, inv_s: f32) -> i8 {
    let t = x * inv_s;
    let m = ((t.abs() + 0.5) as i32).clamp(0, 127);
    let neg = (t.to_bits() as i32) >> 31;
    ((m ^ neg) - neg) as i8
}

/// Fixed-point requantisation with ReLU: `clamp(round(acc · m / 2^t), 0,
/// 127)` (ties toward +∞, one rounding, 64-bit product: exact on every
/// target; branch-free, as half the inputs of a ReLU are negative).
#[inline(always)]
pub fn requantize_relu(acc: i32, m: i32, t: u32) -> i8 {
    let p = acc as i64 * m as i64;
    if t >= 33 {
        // Every layer of a normal policy: 2^(t−1) lies wholly in the high
        // word, so the low word cannot change the result (nothing carries
        // out of it, and it is below the result's least significant bit),
        // and with k = t − 33, (hi + 2^k) >> (k + 1) = ((hi >> k) + 1) >> 1
        // (write hi = q·2^k + r, 0 ≤ r < 2^k: both are ⌊(q + 1)/2⌋). On
        // Armv7E-M: one SMULL, a shift, an add and a USAT (with its own
        // shift). |hi| < 2^30, so the add cannot overflow.
        let hi = (p >> 32) as i32;
        (((hi >> (t - 33)) + 1) >> 1).clamp(0, 127) as i8
    } else {
        ((p + (1i64 << (t - 1))) >> t).clamp(0, 127) as i8
    }
}

fn check_len(b: &[u8], n: usize, field: &'static str) -> Result<(), BlobError> {
    if b.len() == n {
        Ok(())
    } else {
        Err(BlobError::Shape { field })
    }
}

fn check_scale(s: f32, field: &'static str) -> Result<(), BlobError> {
    if s.is_finite() && s > 0.0 {
        Ok(())
    } else {
        Err(BlobError::BadValue { field })
    }
}

fn check_f32s(b: &[u8], field: &'static str, positive: bool) -> Result<(), BlobError> {
    for i in 0..b.len() / 4 {
        let v = f32_at(b, i);
        if !v.is_finite() || (positive && v <= 0.0) {
            return Err(BlobError::BadValue { field });
        }
    }
    Ok(())
}

fn check_gcn(l: &GcnLayer<'_>, i: usize, o: usize, name: &'static str) -> Result<(), BlobError> {
    check_scale(l.in_scale, name)?;
    check_len(l.weight, i * o, name)?;
    check_len(l.dequant, 4 * o, name)?;
    check_len(l.bias, 4 * o, name)?;
    check_f32s(l.dequant, name, true)?;
    check_f32s(l.bias, name, false)
}

fn check_hidden(
    l: &HiddenLayer<'_>,
    i: usize,
    o: usize,
    name: &'static str,
) -> Result<(), BlobError> {
    check_len(l.weight, i * o, name)?;
    check_len(l.bias, 4 * o, name)?;
    check_len(l.mult, 4 * o, name)?;
    check_len(l.shift, o, name)?;
    check_scale(l.out_scale, name)?;
    for k in 0..o {
        let m = i32_at(l.mult, k);
        let t = l.shift[k];
        if !(1 << 30..=i32::MAX).contains(&m) || !(1..=62).contains(&t) {
            return Err(BlobError::BadValue { field: name });
        }
    }
    check_biases(l.bias, o, name)
}

/// Integer biases stay within ±2³⁰, so `bias + Σ w·x` (|Σ| ≤ 64·127²)
/// cannot overflow i32 and the requantisation's 64-bit product cannot
/// overflow i64.
fn check_biases(bias: &[u8], o: usize, name: &'static str) -> Result<(), BlobError> {
    if (0..o).any(|k| i32_at(bias, k).unsigned_abs() > 1 << 30) {
        return Err(BlobError::BadValue { field: name });
    }
    Ok(())
}

fn check_output(
    l: &OutputLayer<'_>,
    i: usize,
    o: usize,
    name: &'static str,
) -> Result<(), BlobError> {
    check_len(l.weight, i * o, name)?;
    check_len(l.bias, 4 * o, name)?;
    check_len(l.dequant, 4 * o, name)?;
    check_f32s(l.dequant, name, true)?;
    check_biases(l.bias, o, name)
}

/// Decodes and checks the envelope: magic, version, checksum. Returns the
/// verified payload bytes.
pub fn open_envelope(bytes: &[u8]) -> Result<Envelope<'_>, BlobError> {
    if bytes.len() < MAGIC.len() {
        return Err(if MAGIC.starts_with(bytes) {
            BlobError::Truncated
        } else {
            BlobError::BadMagic
        });
    }
    if bytes[..4] != MAGIC {
        return Err(BlobError::BadMagic);
    }
    let (env, rest): (Envelope<'_>, &[u8]) =
        postcard::take_from_bytes(bytes).map_err(map_postcard)?;
    if !(OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&env.version) {
        return Err(BlobError::UnsupportedVersion(env.version));
    }
    if !rest.is_empty() {
        return Err(BlobError::Malformed);
    }
    let computed = crc32fast::hash(env.payload);
    if computed != env.crc32 {
        return Err(BlobError::Checksum {
            stored: env.crc32,
            computed,
        });
    }
    Ok(env)
}

fn map_postcard(e: postcard::Error) -> BlobError {
    match e {
        postcard::Error::DeserializeUnexpectedEnd => BlobError::Truncated,
        _ => BlobError::Malformed,
    }
}

/// A validated policy: the int8 actor, its weights borrowed from the blob.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Policy<'a> {
    p: Payload<'a>,
    /// Reciprocals of the input scales: q1, q2, k1, k2, MLP.
    inv: [f32; 5],
    /// The recurrent actor's GRU (format version 3).
    gru: Option<Recurrent<'a>>,
    /// Reciprocal of the state's scale (`wh.in_scale`; 1 without a GRU).
    inv_state: f32,
    flags: ActorFlags,
    groups: usize,
    numbering: u8,
    version: u16,
    crc32: u32,
    size: usize,
}

/// Working memory of one inference, owned by the caller (a `static` on a
/// flight controller, a field of a struct on a companion computer). Its
/// size is [`SCRATCH_BYTES`]; the forward pass uses no other large stack
/// arrays.
#[derive(Clone, Debug)]
pub struct Scratch {
    h1: [i8; MLP_HIDDEN],
    h2: [i8; MLP_HIDDEN],
}

impl Scratch {
    /// Zeroed scratch space.
    pub const fn new() -> Self {
        Scratch {
            h1: [0; MLP_HIDDEN],
            h2: [0; MLP_HIDDEN],
        }
    }
}

impl Default for Scratch {
    fn default() -> Self {
        Self::new()
    }
}

/// Bytes of a [`Scratch`].
pub const SCRATCH_BYTES: usize = core::mem::size_of::<Scratch>();

/// A recurrent policy's memory of one UAV: the GRU state, owned by the
/// caller like [`Scratch`] (one per UAV flown), [`GRU_HIDDEN`] values (the
/// blob's `gru_hidden`). [`State::reset`] it at every mission or episode
/// start; [`Policy::step`] reads and updates it. A feed-forward policy
/// never touches it.
#[derive(Clone, Debug, PartialEq)]
pub struct State {
    s: [f32; GRU_HIDDEN],
}

impl State {
    /// The reset state (zeros).
    pub const fn new() -> Self {
        State {
            s: [0.0; GRU_HIDDEN],
        }
    }

    /// Back to the reset state: what a UAV remembers at its start.
    pub fn reset(&mut self) {
        self.s = [0.0; GRU_HIDDEN];
    }

    /// The state's values.
    pub fn values(&self) -> &[f32; GRU_HIDDEN] {
        &self.s
    }

    /// The state's values, to write (the `f32` reference actor steps the
    /// same array: [`crate::actor::ActorF32::step`]).
    pub fn values_mut(&mut self) -> &mut [f32; GRU_HIDDEN] {
        &mut self.s
    }
}

impl Default for State {
    fn default() -> Self {
        Self::new()
    }
}

/// Bytes of a [`State`].
pub const STATE_BYTES: usize = core::mem::size_of::<State>();

/// A summary of a blob for people (`swarmpilot inspect`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyInfo {
    /// Format version.
    pub version: u16,
    /// CRC-32 of the payload.
    pub crc32: u32,
    /// Blob size (bytes).
    pub blob_bytes: usize,
    /// Feature switches.
    pub flags: ActorFlags,
    /// Group labels the embedding table was trained on.
    pub groups: usize,
    /// Weights and biases (embedding included).
    pub parameters: usize,
    /// Multiply-accumulates of one inference.
    pub macs: usize,
    /// Values of the recurrent state per UAV (0: feed-forward).
    pub state_len: usize,
}

/// Weights and biases of the recurrent actor's GRU.
pub const GRU_PARAMETERS: usize = GRU_GATES * (MLP_HIDDEN + GRU_HIDDEN) + 2 * GRU_GATES;
/// Multiply-accumulates of the recurrent actor's GRU per step.
pub const GRU_MACS: usize = GRU_GATES * (MLP_HIDDEN + GRU_HIDDEN);

/// `(name, inputs, outputs)` of every dense layer, in execution order.
pub const LAYERS: [(&str, usize, usize); 7] = [
    ("gcn_q1", NODE_FEAT, GCN_HIDDEN),
    ("gcn_q2", GCN_HIDDEN, GCN_OUT),
    ("gcn_k1", NODE_FEAT, GCN_HIDDEN),
    ("gcn_k2", GCN_HIDDEN, GCN_OUT),
    ("mlp_1", MLP_IN, MLP_HIDDEN),
    ("mlp_2", MLP_HIDDEN, MLP_HIDDEN),
    ("head", MLP_HIDDEN, ACTION_DIM),
];

/// Weights and biases of the actor (embedding table included).
pub const PARAMETERS: usize = {
    let mut n = G_MAX * EMB_DIM;
    let mut i = 0;
    while i < LAYERS.len() {
        n += LAYERS[i].1 * LAYERS[i].2 + LAYERS[i].2;
        i += 1;
    }
    n
};

/// Multiply-accumulates of one inference on an ego graph of `nodes`
/// present nodes (the UAV and `nodes − 1` neighbours, `1 ≤ nodes ≤
/// NODES`): the GCN's first layers for every present node of both
/// encoders, their second layers for the query row and the key rows, the
/// aggregations `Â·X` and `Â[i]·H` over present nodes, the attention dots
/// and the MLP. Absent nodes cost nothing, so this is what an inference
/// on such an observation really computes.
pub const fn macs_with_nodes(nodes: usize) -> usize {
    let p = nodes;
    2 * p * NODE_FEAT * GCN_HIDDEN
        + p * GCN_HIDDEN * GCN_OUT
        + p * p * NODE_FEAT
        + p * p * GCN_HIDDEN
        + p.saturating_sub(1) * GCN_OUT
        + MLP_IN * MLP_HIDDEN
        + MLP_HIDDEN * MLP_HIDDEN
        + MLP_HIDDEN * ACTION_DIM
}

/// Multiply-accumulates of one inference with every neighbour slot present
/// (the most work).
pub const MACS: usize = macs_with_nodes(NODES);

/// Multiply-accumulates of one inference on `obs` ([`macs_with_nodes`] of
/// its present neighbours; the message's share is counted even when a
/// policy was trained without it).
pub fn macs_for(obs: &[f32; OBS_DIM]) -> usize {
    let neighbours = (0..K_NEIGHBOURS)
        .filter(|&k| neighbour_present(obs, k))
        .count();
    macs_with_nodes(1 + neighbours)
}

impl<'a> Policy<'a> {
    /// Validates a blob and borrows its weights. Checks, in order: magic,
    /// format version, envelope decoding, checksum, payload decoding,
    /// capacities and layer sizes against this runtime's, array lengths,
    /// quantisation parameters.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let env = open_envelope(bytes)?;
        let (p, mut rest): (Payload<'a>, &[u8]) =
            postcard::take_from_bytes(env.payload).map_err(map_postcard)?;
        let (groups, numbering) = if env.version >= 2 {
            let (t, r): (Trailer, &[u8]) = postcard::take_from_bytes(rest).map_err(map_postcard)?;
            rest = r;
            if t.groups == 0 || t.groups as usize > G_MAX {
                return Err(BlobError::BadValue { field: "groups" });
            }
            if t.numbering > 1 {
                return Err(BlobError::BadValue { field: "numbering" });
            }
            (t.groups as usize, t.numbering)
        } else {
            (G_MAX, 0)
        };
        let gru = if env.version >= 3 {
            let (g, r): (Recurrent<'a>, &[u8]) =
                postcard::take_from_bytes(rest).map_err(map_postcard)?;
            rest = r;
            Some(g)
        } else {
            None
        };
        if !rest.is_empty() {
            return Err(BlobError::Malformed);
        }
        if let Some(g) = &gru {
            if g.gru_hidden as usize != GRU_HIDDEN {
                return Err(BlobError::CapacityMismatch {
                    field: "gru_hidden",
                    blob: g.gru_hidden as u32,
                    runtime: GRU_HIDDEN as u32,
                });
            }
        }
        let caps: [(&'static str, u32, usize); 11] = [
            ("obs_dim", p.obs_dim as u32, OBS_DIM),
            ("k_neighbours", p.k_neighbours as u32, K_NEIGHBOURS),
            ("k_faults", p.k_faults as u32, K_FAULTS),
            ("k_zones", p.k_zones as u32, K_ZONES),
            ("g_max", p.g_max as u32, G_MAX),
            ("node_feat", p.node_feat as u32, NODE_FEAT),
            ("gcn_hidden", p.gcn_hidden as u32, GCN_HIDDEN),
            ("gcn_out", p.gcn_out as u32, GCN_OUT),
            ("emb_dim", p.emb_dim as u32, EMB_DIM),
            ("mlp_hidden", p.mlp_hidden as u32, MLP_HIDDEN),
            ("action_dim", p.action_dim as u32, ACTION_DIM),
        ];
        for (field, blob, runtime) in caps {
            if blob != runtime as u32 {
                return Err(BlobError::CapacityMismatch {
                    field,
                    blob,
                    runtime: runtime as u32,
                });
            }
        }
        let flags = ActorFlags::from_bits(p.flags)
            .filter(|f| env.version >= 2 || f.bits() & !0b11 == 0)
            .ok_or(BlobError::BadValue { field: "flags" })?;
        check_gcn(&p.q1, NODE_FEAT, GCN_HIDDEN, "gcn_q1")?;
        check_gcn(&p.q2, GCN_HIDDEN, GCN_OUT, "gcn_q2")?;
        check_gcn(&p.k1, NODE_FEAT, GCN_HIDDEN, "gcn_k1")?;
        check_gcn(&p.k2, GCN_HIDDEN, GCN_OUT, "gcn_k2")?;
        check_len(p.embedding, 4 * G_MAX * EMB_DIM, "embedding")?;
        check_f32s(p.embedding, "embedding", false)?;
        check_scale(p.in_scale, "in_scale")?;
        check_hidden(&p.l1, MLP_IN, MLP_HIDDEN, "mlp_1")?;
        check_hidden(&p.l2, MLP_HIDDEN, MLP_HIDDEN, "mlp_2")?;
        check_output(&p.head, MLP_HIDDEN, ACTION_DIM, "head")?;
        if let Some(g) = &gru {
            check_gcn(&g.wi, MLP_HIDDEN, GRU_GATES, "gru_i")?;
            check_gcn(&g.wh, GRU_HIDDEN, GRU_GATES, "gru_h")?;
        }
        let inv_state = gru.map_or(1.0, |g| 1.0 / g.wh.in_scale);
        let inv = [
            1.0 / p.q1.in_scale,
            1.0 / p.q2.in_scale,
            1.0 / p.k1.in_scale,
            1.0 / p.k2.in_scale,
            1.0 / p.in_scale,
        ];
        Ok(Policy {
            p,
            inv,
            gru,
            inv_state,
            flags,
            groups,
            numbering,
            version: env.version,
            crc32: env.crc32,
            size: bytes.len(),
        })
    }

    /// The decoded payload (borrowing the blob).
    pub fn payload(&self) -> &Payload<'a> {
        &self.p
    }

    /// A summary for people.
    pub fn info(&self) -> PolicyInfo {
        PolicyInfo {
            version: self.version,
            crc32: self.crc32,
            blob_bytes: self.size,
            flags: self.flags,
            groups: self.groups,
            parameters: PARAMETERS + if self.recurrent() { GRU_PARAMETERS } else { 0 },
            macs: MACS + if self.recurrent() { GRU_MACS } else { 0 },
            state_len: if self.recurrent() { GRU_HIDDEN } else { 0 },
        }
    }

    /// Whether the policy is recurrent (format version 3): fly it with
    /// [`Policy::step`] and a [`State`] per UAV.
    pub fn recurrent(&self) -> bool {
        self.gru.is_some()
    }

    /// The recurrent part, when there is one.
    pub fn gru(&self) -> Option<&Recurrent<'a>> {
        self.gru.as_ref()
    }

    /// One GCN layer's dense part on one aggregated row, written into `y`:
    /// `W·row + b`, the int8 products dequantised to `f32`; with `RELU`,
    /// negative results become zero (as [`crate::actor::relu`]).
    fn gcn_dense<const I: usize, const O: usize, const RELU: bool>(
        l: &GcnLayer<'_>,
        inv: f32,
        row: &[f32; I],
        y: &mut [f32; O],
    ) {
        let (d, b) = (l.dequant, l.bias);
        if d.len() < 4 * O || b.len() < 4 * O {
            // Never: `from_bytes` checked the lengths (this lets the
            // compiler drop the per-element bounds checks).
            return;
        }
        matvec_i8_fixed_each::<O, I, _, _>(
            l.weight,
            |c| quantize(row[c], inv),
            |o, acc| {
                let v = acc as f32 * f32_at(d, o) + f32_at(b, o);
                y[o] = if RELU && v < 0.0 { 0.0 } else { v };
            },
        );
    }

    /// `ReLU((Â·X)·W₁ + b₁)` for the present nodes into their rows of `h`,
    /// as [`crate::actor::gcn_first`] (the rows of absent nodes are left
    /// as they are: zero, as the caller made them).
    fn gcn_first(
        g: &EgoGraph,
        ax: &[[f32; NODE_FEAT]; NODES],
        l1: &GcnLayer<'_>,
        inv: f32,
        h: &mut [[f32; GCN_HIDDEN]; NODES],
    ) {
        for ((hn, axn), &present) in h.iter_mut().zip(ax).zip(&g.present) {
            if present {
                Self::gcn_dense::<NODE_FEAT, GCN_HIDDEN, true>(l1, inv, axn, hn);
            }
        }
    }

    /// A hidden layer: `requantize_relu(b + W·x)`, its input given column
    /// by column (as [`matvec_i8_fixed_each`]).
    fn hidden<const I: usize, F: FnMut(usize) -> i8>(
        l: &HiddenLayer<'_>,
        x: F,
        out: &mut [i8; MLP_HIDDEN],
    ) {
        let (bias, mult, shift) = (l.bias, l.mult, l.shift);
        if bias.len() < 4 * MLP_HIDDEN || mult.len() < 4 * MLP_HIDDEN || shift.len() < MLP_HIDDEN {
            // Never: `from_bytes` checked the lengths (this lets the
            // compiler drop the per-element bounds checks).
            return;
        }
        matvec_i8_fixed_each::<MLP_HIDDEN, I, F, _>(l.weight, x, |o, acc| {
            out[o] = requantize_relu(acc + i32_at(bias, o), i32_at(mult, o), shift[o] as u32);
        });
    }

    /// The message `m` (zeros when the policy was trained without it).
    pub fn message(&self, obs: &[f32; OBS_DIM]) -> [f32; MSG_DIM] {
        if !self.flags.gcn_message {
            return [0.0; MSG_DIM];
        }
        let g = ego_graph(obs);
        let ax = aggregate(&g.a_hat, &g.x);
        // One buffer for both encoders' first layers: the key encoder's
        // overwrites the rows of the present nodes, the others stay zero.
        let mut h = [[0.0f32; GCN_HIDDEN]; NODES];
        Self::gcn_first(&g, &ax, &self.p.q1, self.inv[0], &mut h);
        let mut q0 = [0.0f32; GCN_OUT];
        let hq0 = aggregate_row(&g.a_hat[0], &h);
        Self::gcn_dense::<GCN_HIDDEN, GCN_OUT, false>(&self.p.q2, self.inv[1], &hq0, &mut q0);
        Self::gcn_first(&g, &ax, &self.p.k1, self.inv[2], &mut h);
        let mut k = [[0.0f32; GCN_OUT]; NODES];
        let after = self.flags.self_after_softmax;
        for (j, kj) in k.iter_mut().enumerate().skip(usize::from(!after)) {
            if g.present[j] {
                let hkj = aggregate_row(&g.a_hat[j], &h);
                Self::gcn_dense::<GCN_HIDDEN, GCN_OUT, false>(&self.p.k2, self.inv[3], &hkj, kj);
            }
        }
        attention_message(&q0, &k, &g, after).0
    }

    /// The encoder: the message, the embedding row and the MLP, leaving the
    /// int8 latent in `s` ([`Policy::latent`]).
    fn encode(&self, obs: &[f32; OBS_DIM], group: GroupLabel, s: &mut Scratch) {
        let msg = self.message(obs);
        let mut z = [0.0f32; EMB_DIM];
        if self.flags.group_embedding {
            let row = trained_row(group, self.groups);
            for (e, zv) in z.iter_mut().enumerate() {
                *zv = f32_at(self.p.embedding, row * EMB_DIM + e);
            }
        }
        let x = mlp_input(obs, &msg, &z);
        let inv = self.inv[4];
        Self::hidden::<MLP_IN, _>(&self.p.l1, |c| quantize(x[c], inv), &mut s.h1);
        let h1 = &s.h1;
        Self::hidden::<MLP_HIDDEN, _>(&self.p.l2, |c| h1[c], &mut s.h2);
    }

    /// The pre-squash mean `μ` for an observation and a group label
    /// (labels beyond the table use its last row). A recurrent policy
    /// steps from the reset state here ([`Policy::step_mean`] carries the
    /// state).
    pub fn mean(
        &self,
        obs: &[f32; OBS_DIM],
        group: GroupLabel,
        s: &mut Scratch,
    ) -> [f32; ACTION_DIM] {
        self.encode(obs, group, s);
        match &self.gru {
            Some(_) => self.recurrent_mean(s, &mut State::new()),
            None => self.head(&s.h2),
        }
    }

    /// The head on its int8 input: the pre-squash mean.
    fn head(&self, x: &[i8; MLP_HIDDEN]) -> [f32; ACTION_DIM] {
        let acc: [i32; ACTION_DIM] = matvec_i8_fixed(self.p.head.weight, x);
        let mut mu = [0.0f32; ACTION_DIM];
        for (o, m) in mu.iter_mut().enumerate() {
            *m = (acc[o] + i32_at(self.p.head.bias, o)) as f32 * f32_at(self.p.head.dequant, o);
        }
        mu
    }

    /// The GRU step on the latent in `s` (the last [`Policy::mean`]'s
    /// encoder), updating `state`, and the head on the new state. Never
    /// inlined: its gate buffers then live in a frame of their own, beside
    /// the encoder's (whose message is the deepest part of an inference),
    /// not on top of it, and not in a feed-forward policy's frames at all.
    #[inline(never)]
    fn recurrent_mean(&self, s: &Scratch, state: &mut State) -> [f32; ACTION_DIM] {
        let Some(g) = &self.gru else {
            return self.head(&s.h2);
        };
        let (wi, wh) = (&g.wi, &g.wh);
        if wi.dequant.len() < 4 * GRU_GATES
            || wi.bias.len() < 4 * GRU_GATES
            || wh.dequant.len() < 4 * GRU_GATES
            || wh.bias.len() < 4 * GRU_GATES
        {
            // Never: `from_bytes` checked the lengths (this lets the
            // compiler drop the per-element bounds checks).
            return [0.0; ACTION_DIM];
        }
        // Gate by gate (rows [r; z; n] are three blocks of GRU_HIDDEN rows):
        // three buffers of GRU_HIDDEN values instead of two of GRU_GATES.
        const H: usize = GRU_HIDDEN;
        let inv = self.inv_state;
        let hq: [i8; H] = core::array::from_fn(|c| quantize(state.s[c], inv));
        let h2 = &s.h2;
        let block_i = |b: usize| wi.weight.get(b * H * MLP_HIDDEN..).unwrap_or(&[]);
        let block_h = |b: usize| wh.weight.get(b * H * H..).unwrap_or(&[]);
        let deq = |l: &GcnLayer<'_>, o: usize, acc: i32| {
            acc as f32 * f32_at(l.dequant, o) + f32_at(l.bias, o)
        };
        // The reset and update gates' pre-activations, input and state
        // parts summed.
        let mut r_pre = [0.0f32; H];
        let mut z_pre = [0.0f32; H];
        for (b, pre) in [(0usize, &mut r_pre), (1, &mut z_pre)] {
            matvec_i8_fixed_each::<H, MLP_HIDDEN, _, _>(
                block_i(b),
                |c| h2[c],
                |o, acc| pre[o] = deq(wi, b * H + o, acc),
            );
            matvec_i8_fixed_each::<H, H, _, _>(
                block_h(b),
                |c| hq[c],
                |o, acc| pre[o] += deq(wh, b * H + o, acc),
            );
        }
        // The candidate: its input part, then its state part, unit by
        // unit into the new state (the kernel reads `hq`, the state's
        // quantised copy, before any unit is written).
        let mut gi_n = [0.0f32; H];
        matvec_i8_fixed_each::<H, MLP_HIDDEN, _, _>(
            block_i(2),
            |c| h2[c],
            |o, acc| gi_n[o] = deq(wi, 2 * H + o, acc),
        );
        let st = &mut state.s;
        matvec_i8_fixed_each::<H, H, _, _>(
            block_h(2),
            |c| hq[c],
            |o, acc| st[o] = gru_unit(r_pre[o], z_pre[o], gi_n[o], deq(wh, 2 * H + o, acc), st[o]),
        );
        let q: [i8; GRU_HIDDEN] = core::array::from_fn(|c| quantize(state.s[c], inv));
        self.head(&q)
    }

    /// The pre-squash mean of one step of the policy with the UAV's
    /// `state` (reset at its start), which a recurrent policy updates; a
    /// feed-forward policy leaves it alone and gives [`Policy::mean`].
    pub fn step_mean(
        &self,
        obs: &[f32; OBS_DIM],
        group: GroupLabel,
        s: &mut Scratch,
        state: &mut State,
    ) -> [f32; ACTION_DIM] {
        if self.gru.is_none() {
            return self.mean(obs, group, s);
        }
        self.encode(obs, group, s);
        self.recurrent_mean(s, state)
    }

    /// The action of one step with the UAV's `state`: what a UAV flies,
    /// recurrent policy or not ([`Policy::step_mean`] through the action
    /// head).
    pub fn step(
        &self,
        obs: &[f32; OBS_DIM],
        group: GroupLabel,
        s: &mut Scratch,
        state: &mut State,
    ) -> [f32; ACTION_DIM] {
        self.flags
            .head
            .action(&self.step_mean(obs, group, s, state))
    }

    /// The action `(σ¹, σ²)`: the mean through the policy's action head
    /// ([`crate::actor::ActionHead`]), what the UAV flies. A recurrent
    /// policy steps from the reset state here, remembering nothing: fly it
    /// with [`Policy::step`].
    pub fn act(
        &self,
        obs: &[f32; OBS_DIM],
        group: GroupLabel,
        s: &mut Scratch,
    ) -> [f32; ACTION_DIM] {
        self.flags.head.action(&self.mean(obs, group, s))
    }

    /// Group labels the embedding table was trained on (format version 1
    /// did not record it: its blobs report [`G_MAX`]). Group a swarm into
    /// at most this many groups for this policy.
    pub fn groups(&self) -> usize {
        self.groups
    }

    /// How the labels were numbered in training ([`Trailer::numbering`];
    /// 0 for format version 1).
    pub fn numbering(&self) -> u8 {
        self.numbering
    }

    /// The int8 latent of the last [`Policy::mean`] call on `s`.
    pub fn latent(s: &Scratch) -> &[i8; MLP_HIDDEN] {
        &s.h2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `clamp(⌊(acc·m + 2^(t−1)) / 2^t⌋, 0, 127)` in 128-bit arithmetic.
    fn requantize_reference(acc: i32, m: i32, t: u32) -> i8 {
        let p = acc as i128 * m as i128 + (1i128 << (t - 1));
        p.div_euclid(1i128 << t).clamp(0, 127) as i8
    }

    #[test]
    fn requantisation_is_the_exact_rounded_product() {
        let mut seed = 7u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (seed >> 33) as u32
        };
        // The ranges `from_bytes` admits: |acc| ≤ 2³⁰ + 64·127², m in
        // [2³⁰, 2³¹), t in 1..=62.
        let bound = (1i64 << 30) + 64 * 127 * 127;
        for _ in 0..200_000 {
            let acc = (next() as i64 % (2 * bound + 1) - bound) as i32;
            let m = (1 << 30) + (next() % (1 << 30)) as i32;
            let t = 1 + next() % 62;
            assert_eq!(
                requantize_relu(acc, m, t),
                requantize_reference(acc, m, t),
                "acc {acc} m {m} t {t}"
            );
        }
        for t in 1..=62u32 {
            for acc in [-(bound as i32), -1, 0, 1, bound as i32] {
                for m in [1 << 30, i32::MAX] {
                    assert_eq!(requantize_relu(acc, m, t), requantize_reference(acc, m, t));
                }
            }
        }
    }

    /// The textbook form of [`quantize`].
    fn quantize_reference(x: f32, inv_s: f32) -> i8 {
        let t = x * inv_s;
        let half = if t < 0.0 { -0.5 } else { 0.5 };
        ((t + half) as i32).clamp(-127, 127) as i8
    }

    #[test]
    fn quantisation_equals_its_textbook_form() {
        let specials = [
            0.0f32,
            -0.0,
            0.5,
            -0.5,
            0.49999997,
            -0.49999997,
            1.5,
            -1.5,
            126.5,
            -126.5,
            127.49999,
            127.5,
            -127.5,
            128.0,
            -128.0,
            8_388_607.5,
            16_777_217.0,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1e-45,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
        ];
        for &x in &specials {
            assert_eq!(quantize(x, 1.0), quantize_reference(x, 1.0), "x = {x:e}");
        }
        // Every f32 bit pattern with a stride that visits all exponents
        // and many mantissas, at two scales.
        let mut bits = 0u32;
        loop {
            let x = f32::from_bits(bits);
            for inv in [1.0f32, 37.25] {
                assert_eq!(
                    quantize(x, inv),
                    quantize_reference(x, inv),
                    "bits {bits:#x}"
                );
            }
            match bits.checked_add(4093) {
                Some(b) => bits = b,
                None => break,
            }
        }
    }

    #[test]
    fn quantisation_rounds_half_away_and_saturates_symmetrically() {
        assert_eq!(quantize(0.5, 1.0), 1);
        assert_eq!(quantize(-0.5, 1.0), -1);
        assert_eq!(quantize(0.49, 1.0), 0);
        assert_eq!(quantize(1e9, 1.0), 127);
        assert_eq!(quantize(-1e9, 1.0), -127);
        assert_eq!(quantize(-127.6, 1.0), -127);
        assert_eq!(quantize(f32::NAN, 1.0), 0);
        assert_eq!(quantize(f32::NEG_INFINITY, 1.0), -127);
    }
}
