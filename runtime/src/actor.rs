//! The per-UAV actor of eq. (16)–(20), the `f32` reference.
//!
//! ```text
//! obs ──► ego graph (node 0 = self, nodes 1..=K_NEIGHBOURS = neighbour slots)
//!          │ X [NODES × NODE_FEAT], Â = D^-½ (A + I) D^-½
//!          ├─► Q = GCN_q2(ReLU(GCN_q1(X)))     (GCNConv: Â·X·W + b)
//!          └─► K = GCN_k2(ReLU(GCN_k1(X)))
//!   (evaluated as (Â·X)·W + b, the same product associated the other way,
//!    and only for the rows the attention reads: Q's row 0, K's present
//!    neighbour rows)
//!   α_k = softmax_k(Q_0·K_k / √GCN_OUT) over present neighbours (self removed)
//!   m   = [α_k·Δx_k, α_k·Δy_k]_k              (MSG_DIM = 2·K_NEIGHBOURS values)
//!   z   = E[group]                            (EMB_DIM values)
//! [obs, m, z] ─► ReLU(W1·+b1) ─► ReLU(W2·+b2) = h (the latent) ─► W3·+b3 = μ
//!   recurrent actor: h ─► GRU(h, s) = s' (the new state) ─► W3·s'+b3 = μ
//! action = head(μ)                           (the Gaussian's mean, mapped)
//!   squash head (the paper's):  (σ¹, σ²) = (tanh μ₀, (tanh μ₁ + 1)/2)
//!   velocity head:              θ = atan2(μ₁, μ₀), σ² = tanh |μ|,
//!                               σ¹ = θ/π − 1 wrapped into [−1, 1)
//! ```
//!
//! Both heads give the paper's action `(σ¹, σ²)` (heading `θ = (σ¹ + 1)·π`,
//! speed `σ²·v_max`), so the environment is the same for both. The squash
//! head puts east at both saturated ends of `tanh`: the mean must jump from
//! one sign to the other as a target's bearing crosses east, and learned
//! policies fly eastward targets about twice as inaccurately as westward
//! ones. The velocity head reads `μ` as a velocity vector, continuous in
//! every direction.
//!
//! The int8 implementation ([`crate::policy`]) runs the same graph, the
//! same attention and the same squashing functions of this module; only the
//! dense products differ. The trainer's float actor is this computation.

use crate::obs::{neighbour_present, K_NEIGHBOURS, NEIGHBOURS_AT, NEIGHBOUR_SLOT, OBS_DIM};

/// Nodes of the ego graph: the UAV and its neighbour slots.
pub const NODES: usize = 1 + K_NEIGHBOURS;
/// Features per node: present, Δx, Δy, Δvx, Δvy (the neighbour slot; node 0
/// is `[1, 0, 0, 0, 0]`).
pub const NODE_FEAT: usize = NEIGHBOUR_SLOT;
/// Width of the first GCN layer.
pub const GCN_HIDDEN: usize = 16;
/// Width of the query and key vectors (`d` of the attention).
pub const GCN_OUT: usize = 16;
/// Length of the message: an attention-weighted offset per neighbour slot.
pub const MSG_DIM: usize = 2 * K_NEIGHBOURS;
/// Rows of the group embedding table (most groups a grouping may use).
pub const G_MAX: usize = 4;
/// Width of a group embedding row.
pub const EMB_DIM: usize = 4;
/// A UAV's group label: the row of the group embedding table it reads
/// (`0..G_MAX`; a label past the rows a policy was trained on reads its
/// last trained row, [`trained_row`]). The one label type of the stack:
/// the simulator's `Grouping`, the trainer's rollouts and the bridge hold
/// it; it widens to `u32` only where a candle index tensor is built, and
/// the C ABI takes a `uint32_t`.
pub type GroupLabel = u8;
/// Input of the MLP: observation, message, group embedding.
pub const MLP_IN: usize = OBS_DIM + MSG_DIM + EMB_DIM;
/// Width of the MLP's hidden layers; the second one is the latent `h`.
pub const MLP_HIDDEN: usize = 64;
/// Action values: `(σ¹, σ²)`.
pub const ACTION_DIM: usize = 2;
/// Width of the recurrent actor's GRU state (on-policy MAPPO's rMAPPO
/// uses 64): the memory a UAV carries from step to step.
pub const GRU_HIDDEN: usize = 64;
/// Rows of a GRU weight matrix: the reset, update and candidate gates
/// (`r`, `z`, `n`, in that order, as PyTorch's `nn.GRU`).
pub const GRU_GATES: usize = 3 * GRU_HIDDEN;
// The head reads the latent (feed-forward) or the GRU's state (recurrent):
// one head, one width.
const _: () = assert!(GRU_HIDDEN == MLP_HIDDEN);

/// How the action head's output `μ` becomes the paper's action `(σ¹, σ²)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ActionHead {
    /// The paper's parameterisation: `σ¹ = tanh μ₀`, `σ² = (tanh μ₁ + 1)/2`
    /// ([`squash`]). East lies at both ends of the squash.
    #[default]
    Squash,
    /// `μ` is a velocity vector: heading `atan2(μ₁, μ₀)`, speed fraction
    /// `tanh |μ|` ([`velocity_action`]); continuous in every direction.
    Velocity,
}

impl ActionHead {
    /// The action `(σ¹, σ²)` for the head's output `μ`.
    pub fn action(self, mu: &[f32; ACTION_DIM]) -> [f32; ACTION_DIM] {
        match self {
            ActionHead::Squash => squash(mu),
            ActionHead::Velocity => velocity_action(mu),
        }
    }
}

/// Feature switches recorded with a policy (the trainer's ablations and
/// the action head).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct ActorFlags {
    /// The GCN attention message is computed (else it is all zeros).
    pub gcn_message: bool,
    /// The group embedding is used (else the input's embedding part is
    /// zeros).
    pub group_embedding: bool,
    /// How the head's output maps to the action.
    pub head: ActionHead,
    /// The attention's self term is removed after the softmax, as the
    /// paper writes (else before it: [`attention_message`]).
    pub self_after_softmax: bool,
    /// The policy reads observations with fault claims
    /// ([`crate::obs::ObsEncoder::with_claims`]): whoever encodes its
    /// observations must encode them so
    /// ([`crate::obs::ObsEncoder::for_flags`]).
    pub fault_claims: bool,
}

impl ActorFlags {
    /// Both parts on, the paper's squash head: MAPPO-LLM as published.
    pub const ALL: ActorFlags = ActorFlags {
        gcn_message: true,
        group_embedding: true,
        head: ActionHead::Squash,
        self_after_softmax: false,
        fault_claims: false,
    };

    /// Bit 0 = message, bit 1 = embedding, bit 2 = velocity head, bit 3 =
    /// self term removed after the softmax, bit 4 = fault claims in the
    /// observation.
    pub fn bits(self) -> u8 {
        u8::from(self.gcn_message)
            | (u8::from(self.group_embedding) << 1)
            | (u8::from(self.head == ActionHead::Velocity) << 2)
            | (u8::from(self.self_after_softmax) << 3)
            | (u8::from(self.fault_claims) << 4)
    }

    /// The inverse of [`ActorFlags::bits`]; `None` when unknown bits are set.
    pub fn from_bits(b: u8) -> Option<Self> {
        (b & !0b1_1111 == 0).then_some(ActorFlags {
            gcn_message: b & 1 != 0,
            group_embedding: b & 2 != 0,
            head: if b & 4 != 0 {
                ActionHead::Velocity
            } else {
                ActionHead::Squash
            },
            self_after_softmax: b & 8 != 0,
            fault_claims: b & 16 != 0,
        })
    }
}

/// A dense layer `y = W·x + b`, `W` row-major `[O][I]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear<const I: usize, const O: usize> {
    /// Weights, one row per output.
    pub w: [[f32; I]; O],
    /// Biases.
    pub b: [f32; O],
}

impl<const I: usize, const O: usize> Linear<I, O> {
    /// All zeros.
    pub const fn zeros() -> Self {
        Linear {
            w: [[0.0; I]; O],
            b: [0.0; O],
        }
    }

    /// `W·x + b`, summed in index order.
    pub fn apply(&self, x: &[f32; I]) -> [f32; O] {
        let mut y = [0.0f32; O];
        for (yo, (row, b)) in y.iter_mut().zip(self.w.iter().zip(&self.b)) {
            let mut acc = 0.0f32;
            for (w, v) in row.iter().zip(x) {
                acc += w * v;
            }
            *yo = acc + b;
        }
        y
    }
}

/// The ego graph of one observation.
#[derive(Clone, Debug, PartialEq)]
pub struct EgoGraph {
    /// Node features `X`.
    pub x: [[f32; NODE_FEAT]; NODES],
    /// Normalised adjacency `Â = D^-½ (A + I) D^-½`; absent nodes have zero
    /// rows and columns.
    pub a_hat: [[f32; NODES]; NODES],
    /// Which nodes are present (node 0 always).
    pub present: [bool; NODES],
}

/// `1/√d` for the degrees `d = 0 … NODES` a node of the ego graph can have
/// (0 for an absent node), exactly as `1.0 / sqrtf(d)` rounds in `f32` (a
/// test checks every entry): a table, so no square root is taken per
/// inference.
pub const INV_SQRT_DEGREE: [f32; NODES + 1] = [
    0.0,
    1.0,
    f32::from_bits(0x3f35_04f3),
    f32::from_bits(0x3f13_cd3a),
    0.5,
    f32::from_bits(0x3ee4_f92e),
];

/// Builds the ego graph from an observation: node 0 is the UAV, node `k`
/// neighbour slot `k − 1` where its mask is set. Two present nodes are
/// joined when they are within communication range of each other (their
/// offsets are normalised by that range, so: distance ≤ 1); node 0 reaches
/// every present neighbour by construction. Self-loops and the symmetric
/// degree normalisation of GCNConv follow.
pub fn ego_graph(obs: &[f32; OBS_DIM]) -> EgoGraph {
    let mut x = [[0.0f32; NODE_FEAT]; NODES];
    let mut present = [false; NODES];
    x[0][0] = 1.0;
    present[0] = true;
    for k in 0..K_NEIGHBOURS {
        if neighbour_present(obs, k) {
            let s = NEIGHBOURS_AT + k * NEIGHBOUR_SLOT;
            present[k + 1] = true;
            x[k + 1].copy_from_slice(&obs[s..s + NEIGHBOUR_SLOT]);
        }
    }
    let mut a = [[0.0f32; NODES]; NODES];
    for i in 0..NODES {
        for j in 0..NODES {
            if present[i] && present[j] {
                let dx = x[i][1] - x[j][1];
                let dy = x[i][2] - x[j][2];
                if i == j || i == 0 || j == 0 || dx * dx + dy * dy <= 1.0 {
                    a[i][j] = 1.0;
                }
            }
        }
    }
    let mut inv_sqrt_deg = [0.0f32; NODES];
    for i in 0..NODES {
        let d = a[i].iter().filter(|&&v| v != 0.0).count();
        inv_sqrt_deg[i] = INV_SQRT_DEGREE[d];
    }
    let mut a_hat = [[0.0f32; NODES]; NODES];
    for i in 0..NODES {
        for j in 0..NODES {
            a_hat[i][j] = a[i][j] * inv_sqrt_deg[i] * inv_sqrt_deg[j];
        }
    }
    EgoGraph { x, a_hat, present }
}

/// Neighbourhood aggregation of GCNConv for every node: `Â·Y`.
pub fn aggregate<const F: usize>(
    a_hat: &[[f32; NODES]; NODES],
    y: &[[f32; F]; NODES],
) -> [[f32; F]; NODES] {
    let mut out = [[0.0f32; F]; NODES];
    for (o, a_row) in out.iter_mut().zip(a_hat) {
        *o = aggregate_row(a_row, y);
    }
    out
}

/// Neighbourhood aggregation for one node: `Â[i]·Y`.
pub fn aggregate_row<const F: usize>(a_row: &[f32; NODES], y: &[[f32; F]; NODES]) -> [f32; F] {
    let mut out = [0.0f32; F];
    for (f, o) in out.iter_mut().enumerate() {
        let mut acc = 0.0f32;
        for (a, yj) in a_row.iter().zip(y) {
            acc += a * yj[f];
        }
        *o = acc;
    }
    out
}

/// In-place ReLU.
pub fn relu<const N: usize>(v: &mut [f32; N]) {
    for x in v.iter_mut() {
        if *x < 0.0 {
            *x = 0.0;
        }
    }
}

/// The ego row's attention over its neighbours and the message, eq. (16)–(18):
/// `α_k = softmax_k(Q_0·K_k/√d)`, `m = [α_k·Δx_k, α_k·Δy_k]` over the
/// present neighbour nodes (absent slots excluded). The self term `α_00` is
/// removed before the softmax (`self_after_softmax` false: the neighbours'
/// weights sum to 1), or after it, as the paper writes (true: the softmax
/// runs over the UAV and its neighbours, and the neighbours' weights sum to
/// `1 − α_00`; the key of node 0 is read). All zeros when no neighbour is
/// present. Also returns `α` (per slot).
pub fn attention_message(
    q0: &[f32; GCN_OUT],
    k: &[[f32; GCN_OUT]; NODES],
    graph: &EgoGraph,
    self_after_softmax: bool,
) -> ([f32; MSG_DIM], [f32; K_NEIGHBOURS]) {
    let scale = 1.0 / libm::sqrtf(GCN_OUT as f32);
    let dot = |kn: &[f32; GCN_OUT]| {
        let mut d = 0.0f32;
        for (a, b) in q0.iter().zip(kn) {
            d += a * b;
        }
        d * scale
    };
    let mut score = [f32::NEG_INFINITY; K_NEIGHBOURS];
    let mut max = f32::NEG_INFINITY;
    for s in 0..K_NEIGHBOURS {
        if graph.present[s + 1] {
            score[s] = dot(&k[s + 1]);
            if score[s] > max {
                max = score[s];
            }
        }
    }
    let mut alpha = [0.0f32; K_NEIGHBOURS];
    let mut msg = [0.0f32; MSG_DIM];
    if max == f32::NEG_INFINITY || !max.is_finite() {
        return (msg, alpha);
    }
    let self_score = if self_after_softmax {
        let v = dot(&k[0]);
        if !v.is_finite() {
            return (msg, alpha);
        }
        if v > max {
            max = v;
        }
        Some(v)
    } else {
        None
    };
    let mut sum = 0.0f32;
    for s in 0..K_NEIGHBOURS {
        if graph.present[s + 1] {
            alpha[s] = libm::expf(score[s] - max);
            sum += alpha[s];
        }
    }
    if let Some(v) = self_score {
        sum += libm::expf(v - max);
    }
    for s in 0..K_NEIGHBOURS {
        alpha[s] /= sum;
        msg[2 * s] = alpha[s] * graph.x[s + 1][1];
        msg[2 * s + 1] = alpha[s] * graph.x[s + 1][2];
    }
    (msg, alpha)
}

/// The paper's head: maps the Gaussian's pre-squash mean onto the action
/// ranges, `σ¹ = tanh μ₀ ∈ [−1, 1]`, `σ² = (tanh μ₁ + 1)/2 ∈ [0, 1]`.
pub fn squash(mu: &[f32; ACTION_DIM]) -> [f32; ACTION_DIM] {
    [libm::tanhf(mu[0]), 0.5 * (libm::tanhf(mu[1]) + 1.0)]
}

/// The velocity head: `μ = (μ_east, μ_north)` is a velocity vector. The
/// heading is its direction, `θ = atan2(μ₁, μ₀)`, written as the paper's
/// `σ¹` (`θ = (σ¹ + 1)·π`, wrapped into `[−1, 1)`); the speed fraction is
/// `σ² = tanh |μ|`. `μ = 0` hovers. The map is continuous in `μ` wherever
/// the speed is not zero (`σ¹ = −1` and `σ¹ = 1` are both east).
pub fn velocity_action(mu: &[f32; ACTION_DIM]) -> [f32; ACTION_DIM] {
    let theta = libm::atan2f(mu[1], mu[0]);
    let s = theta * core::f32::consts::FRAC_1_PI;
    let s1 = if s >= 0.0 { s - 1.0 } else { s + 1.0 };
    [s1, libm::tanhf(libm::hypotf(mu[0], mu[1]))]
}

/// The embedding row a label reads when the table was trained on `groups`
/// labels: the label itself, or the last trained row for labels beyond them
/// (and never beyond the table).
pub fn trained_row(group: GroupLabel, groups: usize) -> usize {
    usize::from(group).min(groups.clamp(1, G_MAX) - 1)
}

/// Assembles the MLP input `[obs, m, z]`.
pub fn mlp_input(obs: &[f32; OBS_DIM], msg: &[f32; MSG_DIM], z: &[f32; EMB_DIM]) -> [f32; MLP_IN] {
    let mut x = [0.0f32; MLP_IN];
    x[..OBS_DIM].copy_from_slice(obs);
    x[OBS_DIM..OBS_DIM + MSG_DIM].copy_from_slice(msg);
    x[OBS_DIM + MSG_DIM..].copy_from_slice(z);
    x
}

/// Everything the float actor computes for one observation.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorOutput {
    /// Attention weights per neighbour slot.
    pub alpha: [f32; K_NEIGHBOURS],
    /// The message `m`.
    pub message: [f32; MSG_DIM],
    /// The latent `h` (second hidden layer, after ReLU).
    pub latent: [f32; MLP_HIDDEN],
    /// The pre-squash mean `μ`.
    pub mean: [f32; ACTION_DIM],
    /// The action `squash(μ)`.
    pub action: [f32; ACTION_DIM],
}

/// The weights of the actor, in `f32`: the reference implementation.
#[derive(Clone, Debug, PartialEq)]
pub struct ActorF32 {
    /// Feature switches.
    pub flags: ActorFlags,
    /// Query encoder, layer 1.
    pub q1: Linear<NODE_FEAT, GCN_HIDDEN>,
    /// Query encoder, layer 2.
    pub q2: Linear<GCN_HIDDEN, GCN_OUT>,
    /// Key encoder, layer 1.
    pub k1: Linear<NODE_FEAT, GCN_HIDDEN>,
    /// Key encoder, layer 2.
    pub k2: Linear<GCN_HIDDEN, GCN_OUT>,
    /// Group embedding table `E`.
    pub emb: [[f32; EMB_DIM]; G_MAX],
    /// MLP layer 1.
    pub l1: Linear<MLP_IN, MLP_HIDDEN>,
    /// MLP layer 2 (its output is the latent).
    pub l2: Linear<MLP_HIDDEN, MLP_HIDDEN>,
    /// Action head: the pre-squash mean.
    pub head: Linear<MLP_HIDDEN, ACTION_DIM>,
    /// Group labels the embedding table was trained on (`1..=G_MAX`): a
    /// label `≥ groups` reads row `groups − 1`, so no untrained row is ever
    /// read.
    pub groups: usize,
    /// How the labels were numbered in training (the blob's
    /// `Trailer::numbering`: 0 first appearance, 1 spatial).
    pub numbering: u8,
    /// The recurrent actor's GRU between the latent and the head (`None`:
    /// the feed-forward actor, whose head reads the latent). Its head then
    /// reads the GRU's new state.
    pub gru: Option<GruF32>,
}

/// The GRU cell of the recurrent actor (PyTorch's `nn.GRUCell`), on the
/// latent `x` and the state `s` (every component in `[−1, 1]`: a convex
/// mix of `tanh` values, starting from zero):
///
/// ```text
/// r  = σ(W_ir·x + b_ir + W_hr·s + b_hr)
/// z  = σ(W_iz·x + b_iz + W_hz·s + b_hz)
/// n  = tanh(W_in·x + b_in + r ⊙ (W_hn·s + b_hn))
/// s' = (1 − z) ⊙ n + z ⊙ s
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct GruF32 {
    /// Input weights, rows `[r; z; n]`.
    pub wi: Linear<MLP_HIDDEN, GRU_GATES>,
    /// State weights, rows `[r; z; n]`.
    pub wh: Linear<GRU_HIDDEN, GRU_GATES>,
}

/// The logistic function `1 / (1 + e^−x)`.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// One unit of the GRU update: from the reset and update gates'
/// pre-activations (`r_pre = W_ir·x + b_ir + W_hr·s + b_hr`, `z_pre`
/// likewise), the candidate's input part `gi_n = W_in·x + b_in` and state
/// part `gh_n = W_hn·s + b_hn`, the unit's new state
/// `(1 − z)·n + z·s` with `n = tanh(gi_n + r·gh_n)`. Both the `f32`
/// reference ([`gru_update`]) and the int8 cell ([`crate::policy`]) compute
/// their state with this function.
#[inline]
pub fn gru_unit(r_pre: f32, z_pre: f32, gi_n: f32, gh_n: f32, s: f32) -> f32 {
    let r = sigmoid(r_pre);
    let z = sigmoid(z_pre);
    let n = libm::tanhf(gi_n + r * gh_n);
    (1.0 - z) * n + z * s
}

/// The GRU update from the gate pre-activations of the input (`gi`, bias
/// included) and of the state (`gh`, bias included), rows `[r; z; n]`:
/// writes `s'` over `s` ([`gru_unit`] per unit).
pub fn gru_update(gi: &[f32; GRU_GATES], gh: &[f32; GRU_GATES], s: &mut [f32; GRU_HIDDEN]) {
    const H: usize = GRU_HIDDEN;
    for (k, sk) in s.iter_mut().enumerate() {
        *sk = gru_unit(
            gi[k] + gh[k],
            gi[H + k] + gh[H + k],
            gi[2 * H + k],
            gh[2 * H + k],
            *sk,
        );
    }
}

impl GruF32 {
    /// All zeros.
    pub const fn zeros() -> Self {
        GruF32 {
            wi: Linear::zeros(),
            wh: Linear::zeros(),
        }
    }

    /// One step: `s ← GRU(x, s)`.
    pub fn step(&self, x: &[f32; MLP_HIDDEN], s: &mut [f32; GRU_HIDDEN]) {
        let gi = self.wi.apply(x);
        let gh = self.wh.apply(s);
        gru_update(&gi, &gh, s);
    }
}

/// The first GCN layer of an encoder, `ReLU((Â·X)·W₁ + b₁)`, for the
/// present nodes (absent nodes stay zero: no present node aggregates them).
pub fn gcn_first(
    g: &EgoGraph,
    ax: &[[f32; NODE_FEAT]; NODES],
    l1: &Linear<NODE_FEAT, GCN_HIDDEN>,
) -> [[f32; GCN_HIDDEN]; NODES] {
    let mut h = [[0.0f32; GCN_HIDDEN]; NODES];
    for n in 0..NODES {
        if g.present[n] {
            h[n] = l1.apply(&ax[n]);
            relu(&mut h[n]);
        }
    }
    h
}

/// The query of the ego node, `Q₀ = (Â[0]·H_q)·W_q2 + b_q2`.
pub fn gcn_query(
    g: &EgoGraph,
    ax: &[[f32; NODE_FEAT]; NODES],
    q1: &Linear<NODE_FEAT, GCN_HIDDEN>,
    q2: &Linear<GCN_HIDDEN, GCN_OUT>,
) -> [f32; GCN_OUT] {
    let h = gcn_first(g, ax, q1);
    q2.apply(&aggregate_row(&g.a_hat[0], &h))
}

/// The keys of the present neighbour nodes, `K_j = (Â[j]·H_k)·W_k2 + b_k2`,
/// and of node 0 when `with_self` (the self term after the softmax); the
/// other rows stay zero: the attention never reads them.
pub fn gcn_keys(
    g: &EgoGraph,
    ax: &[[f32; NODE_FEAT]; NODES],
    k1: &Linear<NODE_FEAT, GCN_HIDDEN>,
    k2: &Linear<GCN_HIDDEN, GCN_OUT>,
    with_self: bool,
) -> [[f32; GCN_OUT]; NODES] {
    let h = gcn_first(g, ax, k1);
    let mut k = [[0.0f32; GCN_OUT]; NODES];
    let first = if with_self { 0 } else { 1 };
    for (j, kj) in k.iter_mut().enumerate().skip(first) {
        if g.present[j] {
            *kj = k2.apply(&aggregate_row(&g.a_hat[j], &h));
        }
    }
    k
}

impl ActorF32 {
    /// All weights zero, both parts on.
    pub fn zeros() -> Self {
        ActorF32 {
            flags: ActorFlags::ALL,
            q1: Linear::zeros(),
            q2: Linear::zeros(),
            k1: Linear::zeros(),
            k2: Linear::zeros(),
            emb: [[0.0; EMB_DIM]; G_MAX],
            l1: Linear::zeros(),
            l2: Linear::zeros(),
            head: Linear::zeros(),
            groups: G_MAX,
            numbering: 0,
            gru: None,
        }
    }

    /// Whether the actor is recurrent: it carries a state of
    /// [`GRU_HIDDEN`] values from step to step ([`ActorF32::step`]).
    pub fn recurrent(&self) -> bool {
        self.gru.is_some()
    }

    /// The message `m` for an observation (zeros if the message is off).
    pub fn message(&self, obs: &[f32; OBS_DIM]) -> ([f32; MSG_DIM], [f32; K_NEIGHBOURS]) {
        if !self.flags.gcn_message {
            return ([0.0; MSG_DIM], [0.0; K_NEIGHBOURS]);
        }
        let g = ego_graph(obs);
        let ax = aggregate(&g.a_hat, &g.x);
        let q0 = gcn_query(&g, &ax, &self.q1, &self.q2);
        let after = self.flags.self_after_softmax;
        let k = gcn_keys(&g, &ax, &self.k1, &self.k2, after);
        attention_message(&q0, &k, &g, after)
    }

    /// The group embedding row (zeros if embeddings are off; labels beyond
    /// the trained ones read the last trained row, [`trained_row`]).
    pub fn embedding(&self, group: GroupLabel) -> [f32; EMB_DIM] {
        if self.flags.group_embedding {
            self.emb[trained_row(group, self.groups)]
        } else {
            [0.0; EMB_DIM]
        }
    }

    /// The full forward pass of a feed-forward actor; a recurrent one
    /// steps from the reset (zero) state, forgetting everything: fly a
    /// recurrent actor with [`ActorF32::step`].
    pub fn forward(&self, obs: &[f32; OBS_DIM], group: GroupLabel) -> ActorOutput {
        self.step(obs, group, &mut [0.0; GRU_HIDDEN])
    }

    /// One step of the actor with the state `s` (zeros at an episode's
    /// start), which it updates; a feed-forward actor leaves `s` alone.
    pub fn step(
        &self,
        obs: &[f32; OBS_DIM],
        group: GroupLabel,
        s: &mut [f32; GRU_HIDDEN],
    ) -> ActorOutput {
        let (message, alpha) = self.message(obs);
        let x = mlp_input(obs, &message, &self.embedding(group));
        let mut h1 = self.l1.apply(&x);
        relu(&mut h1);
        let mut latent = self.l2.apply(&h1);
        relu(&mut latent);
        let mean = match &self.gru {
            Some(g) => {
                g.step(&latent, s);
                self.head.apply(s)
            }
            None => self.head.apply(&latent),
        };
        ActorOutput {
            alpha,
            message,
            latent,
            action: self.flags.head.action(&mean),
            mean,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degree_table_is_the_rounded_inverse_square_root() {
        assert_eq!(INV_SQRT_DEGREE[0], 0.0);
        for (d, &v) in INV_SQRT_DEGREE.iter().enumerate().skip(1) {
            assert_eq!(
                v.to_bits(),
                (1.0 / libm::sqrtf(d as f32)).to_bits(),
                "degree {d}"
            );
        }
    }
    use crate::obs::{FAULTS_AT, NEIGHBOURS_AT};

    fn obs_with_neighbours(offsets: &[(f32, f32)]) -> [f32; OBS_DIM] {
        let mut o = [0.0f32; OBS_DIM];
        for (k, &(dx, dy)) in offsets.iter().enumerate() {
            let s = NEIGHBOURS_AT + k * NEIGHBOUR_SLOT;
            o[s] = 1.0;
            o[s + 1] = dx;
            o[s + 2] = dy;
        }
        o
    }

    #[test]
    fn graph_edges_and_normalisation() {
        // Neighbours at (0.9, 0) and (−0.9, 0): both joined to the ego, not
        // to each other (distance 1.8 > 1). Degrees: ego 3, others 2.
        let g = ego_graph(&obs_with_neighbours(&[(0.9, 0.0), (-0.9, 0.0)]));
        assert_eq!(g.present, [true, true, true, false, false]);
        let e = 1.0 / (3.0f32.sqrt() * 2.0f32.sqrt());
        assert!((g.a_hat[0][1] - e).abs() < 1e-6);
        assert!((g.a_hat[0][0] - 1.0 / 3.0).abs() < 1e-6);
        assert!((g.a_hat[1][1] - 0.5).abs() < 1e-6);
        assert_eq!(g.a_hat[1][2], 0.0);
        assert_eq!(g.a_hat[3], [0.0; NODES]);
        // Symmetric.
        for i in 0..NODES {
            for j in 0..NODES {
                assert_eq!(g.a_hat[i][j], g.a_hat[j][i]);
            }
        }
    }

    #[test]
    fn attention_is_uniform_for_equal_keys_and_excludes_absent() {
        let g = ego_graph(&obs_with_neighbours(&[(0.5, 0.0), (0.0, 0.5)]));
        let q0 = [0.1f32; GCN_OUT];
        let k = [[0.2f32; GCN_OUT]; NODES];
        let (m, a) = attention_message(&q0, &k, &g, false);
        assert!((a[0] - 0.5).abs() < 1e-6 && (a[1] - 0.5).abs() < 1e-6);
        assert_eq!((a[2], a[3]), (0.0, 0.0));
        assert!((m[0] - 0.25).abs() < 1e-6 && m[1] == 0.0);
        assert!(m[2] == 0.0 && (m[3] - 0.25).abs() < 1e-6);
        let empty = ego_graph(&[0.0; OBS_DIM]);
        assert_eq!(attention_message(&q0, &k, &empty, false).0, [0.0; MSG_DIM]);
        assert_eq!(attention_message(&q0, &k, &empty, true).0, [0.0; MSG_DIM]);
        // The self term after the softmax: three equal scores, the two
        // neighbours keep 1/3 each (their weights sum to 1 − α_00).
        let (m, a) = attention_message(&q0, &k, &g, true);
        assert!((a[0] - 1.0 / 3.0).abs() < 1e-6 && (a[1] - 1.0 / 3.0).abs() < 1e-6);
        assert!((m[0] - 0.5 / 3.0).abs() < 1e-6);
    }

    #[test]
    fn zero_actor_hovers_at_half_speed_heading_west() {
        let out = ActorF32::zeros().forward(&[0.0; OBS_DIM], 0);
        assert_eq!(out.action, [0.0, 0.5]);
        assert_eq!(FAULTS_AT, 25);
    }

    #[test]
    fn flags_round_trip() {
        for b in 0..32u8 {
            assert_eq!(ActorFlags::from_bits(b).unwrap().bits(), b);
        }
        assert!(ActorFlags::from_bits(32).is_none());
        assert!(ActorFlags::from_bits(16).unwrap().fault_claims);
        assert_eq!(ActorFlags::from_bits(3), Some(ActorFlags::ALL));
    }

    /// The heading the env flies for an action, `θ = (σ¹ + 1)·π` mod 2π.
    fn heading(a: [f32; ACTION_DIM]) -> f32 {
        ((a[0] + 1.0) * core::f32::consts::PI).rem_euclid(2.0 * core::f32::consts::PI)
    }

    #[test]
    fn velocity_head_flies_the_vector_it_outputs() {
        use core::f32::consts::PI;
        for k in 0..64 {
            let want = 2.0 * PI * k as f32 / 64.0;
            for r in [0.1f32, 1.0, 4.0] {
                let a = velocity_action(&[r * libm::cosf(want), r * libm::sinf(want)]);
                assert!((-1.0..1.0).contains(&a[0]), "{a:?}");
                let mut d = (heading(a) - want).abs();
                d = d.min(2.0 * PI - d);
                assert!(d < 1e-5, "bearing {want}: flew {}", heading(a));
                assert!((a[1] - libm::tanhf(r)).abs() < 1e-6);
            }
        }
        assert_eq!(velocity_action(&[0.0, 0.0])[1], 0.0);
    }

    #[test]
    fn velocity_head_is_continuous_across_east() {
        // Just north and just south of east: nearby means give nearby
        // motion (the squash head needs means of opposite sign there).
        let n = velocity_action(&[1.0, 1e-3]);
        let s = velocity_action(&[1.0, -1e-3]);
        let (hn, hs) = (heading(n), heading(s));
        let d = (hn - hs)
            .abs()
            .min(2.0 * core::f32::consts::PI - (hn - hs).abs());
        assert!(d < 3e-3, "{hn} {hs}");
        let mut f = ActorF32::zeros();
        f.flags.head = ActionHead::Velocity;
        f.head.b = [0.0, 2.0];
        let out = f.forward(&[0.0; OBS_DIM], 0);
        assert!((heading(out.action) - core::f32::consts::FRAC_PI_2).abs() < 1e-6);
    }
}
