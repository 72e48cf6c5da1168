//! The shared-parameter actor of eq. (16)–(20) on candle: the same
//! computation as [`swarmpilot_runtime::actor::ActorF32::forward`], batched
//! over agents, differentiable.
//!
//! The ego graph (node features and normalised adjacency `Â`) is input
//! data, not a learned function: it is built per observation with the
//! runtime's own [`ego_graph`], so the graph is defined once.
//!
//! Shapes: `B` agents, `N = NODES`, `F = NODE_FEAT`, `H = GCN_HIDDEN`,
//! `D = GCN_OUT`.

use super::attention::{self, GRAPH_COLS};
use super::ops::{
    self,
    Activation::{Identity, Relu},
    Kernels,
};
use super::{linear, Dense};
use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};
use swarmpilot_runtime::actor::{
    aggregate, ego_graph, ActorF32, ActorFlags, GruF32, Linear as RtLinear, ACTION_DIM, EMB_DIM,
    GCN_HIDDEN, GCN_OUT, GRU_GATES, GRU_HIDDEN, G_MAX, MLP_HIDDEN, MLP_IN, MSG_DIM, NODES,
    NODE_FEAT,
};
use swarmpilot_runtime::obs::OBS_DIM;

/// The ego graphs of a batch of agents as host rows, per agent
/// `Â·X` (the runtime's [`aggregate`], `NODES × NODE_FEAT`) and the packed
/// graph data of [`attention::pack_graph`] (`NODES × GRAPH_COLS`). A
/// rollout builds them once, for its forward passes, and the update gathers
/// minibatches from them instead of rebuilding graphs per minibatch.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EgoGraphRows {
    /// `Â·X`, `[agents][NODES][NODE_FEAT]`.
    pub ax: Vec<f32>,
    /// Packed graph data, `[agents][NODES][GRAPH_COLS]`.
    pub graph: Vec<f32>,
}

impl EgoGraphRows {
    /// Floats of `ax` per agent.
    pub const AX: usize = NODES * NODE_FEAT;
    /// Floats of `graph` per agent.
    pub const GRAPH: usize = NODES * GRAPH_COLS;

    /// The ego graphs of `obs` (`[B · OBS_DIM]`, row-major), built with the
    /// runtime's [`ego_graph`].
    pub fn from_obs(obs: &[f32]) -> Self {
        let b = obs.len() / OBS_DIM;
        let mut rows = EgoGraphRows {
            ax: Vec::with_capacity(b * Self::AX),
            graph: Vec::with_capacity(b * Self::GRAPH),
        };
        for row in obs.chunks_exact(OBS_DIM) {
            let o: &[f32; OBS_DIM] = row.try_into().expect("OBS_DIM chunk");
            let g = ego_graph(o);
            rows.ax.extend(aggregate(&g.a_hat, &g.x).iter().flatten());
            attention::pack_graph(&g, &mut rows.graph);
        }
        rows
    }

    /// Agents held.
    pub fn agents(&self) -> usize {
        self.ax.len() / Self::AX
    }

    /// Appends all of `other`.
    pub fn append(&mut self, other: &EgoGraphRows) {
        self.ax.extend_from_slice(&other.ax);
        self.graph.extend_from_slice(&other.graph);
    }

    /// Appends the rows of agents `agents` of `other`.
    pub fn extend_from(&mut self, other: &EgoGraphRows, agents: std::ops::Range<usize>) {
        self.ax
            .extend_from_slice(&other.ax[agents.start * Self::AX..agents.end * Self::AX]);
        self.graph
            .extend_from_slice(&other.graph[agents.start * Self::GRAPH..agents.end * Self::GRAPH]);
    }

    /// The rows as the tensors a forward pass reads.
    pub fn to_batch(&self, device: &Device) -> Result<GraphBatch> {
        let b = self.agents();
        Ok(GraphBatch {
            agents: b,
            ax: Some(Tensor::from_slice(&self.ax, (b, NODES, NODE_FEAT), device)?),
            graph: Some(Tensor::from_slice(
                &self.graph,
                (b, NODES, GRAPH_COLS),
                device,
            )?),
        })
    }
}

/// The graph inputs of a forward pass.
#[derive(Debug)]
pub struct GraphBatch {
    /// Agents in the batch.
    pub agents: usize,
    /// `Â·X` `[B, N, F]`: graph data, so computed once rather than per
    /// forward pass (`None` for an actor without the message).
    pub ax: Option<Tensor>,
    /// The packed graph data `[B, N, GRAPH_COLS]` of
    /// [`attention::ego_attention`] (`None` without the message).
    pub graph: Option<Tensor>,
}

impl GraphBatch {
    /// Builds the ego graphs of `obs` (`[B · OBS_DIM]`, row-major) with the
    /// runtime's [`ego_graph`].
    pub fn from_obs(obs: &[f32], device: &Device) -> Result<Self> {
        EgoGraphRows::from_obs(obs).to_batch(device)
    }

    /// No graphs, for `agents` agents of an actor without the message (its
    /// message is zero; only the batch size is read).
    pub fn none(agents: usize) -> Self {
        GraphBatch {
            agents,
            ax: None,
            graph: None,
        }
    }

    /// The graph inputs an actor with `flags` reads: the ego graphs when it
    /// computes the GCN message; without the message only the batch size
    /// is read (the message is zero), so no graph is built.
    pub fn for_flags(obs: &[f32], flags: ActorFlags, device: &Device) -> Result<Self> {
        if flags.gcn_message {
            return Self::from_obs(obs, device);
        }
        Ok(Self::none(obs.len() / OBS_DIM))
    }
}

/// What one forward pass of a batch gives.
#[derive(Debug)]
pub struct ActorForward {
    /// Pre-squash mean of the Gaussian policy, `[B, 2]`.
    pub mean: Tensor,
    /// The latent `h`, the last hidden layer (after ReLU) the action head
    /// reads, `[B, MLP_HIDDEN]`.
    pub latent: Tensor,
    /// The first hidden layer (after ReLU), `[B, MLP_HIDDEN]`.
    pub first_hidden: Tensor,
    /// The group embedding rows `z = E[ℓ]` of eq. (14), `[B, EMB_DIM]`
    /// (zeros without the embedding).
    pub embedding: Tensor,
}

/// The encoder's outputs, before the head (and the GRU) give the mean.
struct Encoded {
    latent: Tensor,
    first_hidden: Tensor,
    embedding: Tensor,
}

impl Encoded {
    fn with_mean(self, mean: Tensor) -> ActorForward {
        ActorForward {
            mean,
            latent: self.latent,
            first_hidden: self.first_hidden,
            embedding: self.embedding,
        }
    }
}

/// The projection head of the contrastive loss's `projection` target
/// (SimCLR's `g(·)`): `Linear(h) → ReLU → Linear`, read only by the loss.
/// Its variables are named `contrast_proj.*`, outside the `actor.*` set,
/// so they are trained and checkpointed but never exported to a blob.
#[derive(Debug)]
pub struct ProjectionHead {
    l1: Dense,
    l2: Dense,
}

/// Width of the projection head's hidden layer and output.
pub const PROJECTION_DIM: usize = 32;

impl ProjectionHead {
    /// Creates the variables in `vm` (zeros; the run's initialiser fills
    /// them).
    pub fn new(vm: &VarMap, device: &Device) -> Result<Self> {
        let vb = VarBuilder::from_varmap(vm, DType::F32, device).pp("contrast_proj");
        Ok(ProjectionHead {
            l1: linear(&vb, "l1", MLP_HIDDEN, MLP_HIDDEN)?,
            l2: linear(&vb, "l2", MLP_HIDDEN, PROJECTION_DIM)?,
        })
    }

    /// `g(h)` for latents `[B, MLP_HIDDEN]`: `[B, PROJECTION_DIM]`.
    pub fn forward(&self, h: &Tensor, kernels: Kernels) -> Result<Tensor> {
        let x = self.l1.forward_with(h, Relu, kernels)?;
        self.l2.forward_with(&x, Identity, kernels)
    }
}

/// The actor's parameters, as candle variables.
#[derive(Debug)]
pub struct CandleActor {
    /// Feature switches (the ablations).
    pub flags: ActorFlags,
    /// The implementation of the small ops ([`Kernels::Fused`] unless set).
    pub kernels: Kernels,
    q1: Dense,
    q2: Dense,
    k1: Dense,
    k2: Dense,
    emb: Tensor,
    l1: Dense,
    l2: Dense,
    head: Dense,
    /// The recurrent actor's GRU: input and state weights, rows `[r; z; n]`.
    gru: Option<(Dense, Dense)>,
}

/// `σ(x) = (tanh(x/2) + 1)/2`, the logistic function through `tanh` (whose
/// backward candle has), equal to the runtime's `1/(1 + e^−x)` to rounding.
fn sigmoid(x: &Tensor) -> Result<Tensor> {
    x.affine(0.5, 0.0)?.tanh()?.affine(0.5, 0.5)
}

impl CandleActor {
    /// Creates the variables in `vm` (named `actor.*`), all zeros; fill them
    /// with [`CandleActor::load`] or an initialiser.
    pub fn new(vm: &VarMap, flags: ActorFlags, device: &Device) -> Result<Self> {
        Self::with_memory(vm, flags, false, device)
    }

    /// [`CandleActor::new`], recurrent when `gru` (a GRU of
    /// [`GRU_HIDDEN`] between the latent and the head, variables
    /// `actor.gru_i.*` and `actor.gru_h.*`).
    pub fn with_memory(vm: &VarMap, flags: ActorFlags, gru: bool, device: &Device) -> Result<Self> {
        let vb = VarBuilder::from_varmap(vm, DType::F32, device).pp("actor");
        let gru = if gru {
            Some((
                linear(&vb, "gru_i", MLP_HIDDEN, GRU_GATES)?,
                linear(&vb, "gru_h", GRU_HIDDEN, GRU_GATES)?,
            ))
        } else {
            None
        };
        Ok(CandleActor {
            gru,
            flags,
            kernels: Kernels::default(),
            q1: linear(&vb, "gcn_q1", NODE_FEAT, GCN_HIDDEN)?,
            q2: linear(&vb, "gcn_q2", GCN_HIDDEN, GCN_OUT)?,
            k1: linear(&vb, "gcn_k1", NODE_FEAT, GCN_HIDDEN)?,
            k2: linear(&vb, "gcn_k2", GCN_HIDDEN, GCN_OUT)?,
            emb: vb.get((G_MAX, EMB_DIM), "embedding")?,
            l1: linear(&vb, "mlp_1", MLP_IN, MLP_HIDDEN)?,
            l2: linear(&vb, "mlp_2", MLP_HIDDEN, MLP_HIDDEN)?,
            head: linear(&vb, "head", MLP_HIDDEN, ACTION_DIM)?,
        })
    }

    /// The message `m` of eq. (16)–(18), `[B, MSG_DIM]`: the first GCN
    /// layers on `Â·X` (query and key layers as one product), then
    /// [`attention::ego_attention`].
    fn message(&self, g: &GraphBatch) -> Result<Tensor> {
        let (ax, graph) = match (&g.ax, &g.graph) {
            (Some(ax), Some(graph)) if self.flags.gcn_message => (ax, graph),
            _ if !self.flags.gcn_message => {
                return Tensor::zeros((g.agents, MSG_DIM), DType::F32, self.emb.device())
            }
            _ => {
                return Err(candle_core::Error::Msg(
                    "actor: the GCN message needs the ego graphs".into(),
                ))
            }
        };
        let kn = self.kernels;
        let w1 = Tensor::cat(&[self.q1.weight(), self.k1.weight()], 0)?;
        let b1 = Tensor::cat(&[self.q1.bias(), self.k1.bias()], 0)?;
        let b = g.agents;
        let x = ax.reshape((b * NODES, NODE_FEAT))?;
        let h = ops::linear(&x, &w1, &b1, Relu, kn)?.reshape((b, NODES, 2 * GCN_HIDDEN))?;
        let with_bias = |l: &Dense| Tensor::cat(&[l.weight(), &l.bias().unsqueeze(1)?], 1);
        let w2 = Tensor::cat(&[with_bias(&self.q2)?, with_bias(&self.k2)?], 0)?;
        attention::ego_attention(&h, &w2, graph, self.flags.self_after_softmax, kn)
    }

    /// Whether the actor is recurrent.
    pub fn recurrent(&self) -> bool {
        self.gru.is_some()
    }

    /// The recurrent forward pass over `L = keep.dim(0)` steps of `S =
    /// h0.dim(0)` sequences, rows time-major (`B = L·S` rows of
    /// observations, graphs and labels, row `k·S + s` = step `k` of
    /// sequence `s`): the encoder on all rows at once, then the GRU step by
    /// step from the states `h0` `[S, GRU_HIDDEN]`, each state multiplied
    /// by `keep[k]` `[S]` (0 where an episode starts at step `k`, else 1)
    /// before step `k` reads it. The mean is read from each step's new
    /// state; returns the pass and the states after the last step
    /// (backpropagation runs through the whole sequence: BPTT). A
    /// feed-forward actor ignores `h0` and `keep` and returns `h0`.
    pub fn forward_recurrent(
        &self,
        obs: &Tensor,
        graph: &GraphBatch,
        groups: &Tensor,
        h0: &Tensor,
        keep: &Tensor,
    ) -> Result<(ActorForward, Tensor)> {
        let enc = self.encode(obs, graph, groups)?;
        let Some((wi, wh)) = &self.gru else {
            let mean = self
                .head
                .forward_with(&enc.latent, Identity, self.kernels)?;
            return Ok((enc.with_mean(mean), h0.clone()));
        };
        let (steps, seqs) = (keep.dim(0)?, h0.dim(0)?);
        let kn = self.kernels;
        let gi = wi
            .forward_with(&enc.latent, Identity, kn)?
            .reshape((steps, seqs, GRU_GATES))?;
        let hh = GRU_HIDDEN;
        let mut h = h0.clone();
        let mut outs = Vec::with_capacity(steps);
        for k in 0..steps {
            h = h.broadcast_mul(&keep.get(k)?.unsqueeze(1)?)?;
            let gh = wh.forward_with(&h, Identity, kn)?;
            let gik = gi.get(k)?;
            let r = sigmoid(&(gik.narrow(1, 0, hh)? + gh.narrow(1, 0, hh)?)?)?;
            let z = sigmoid(&(gik.narrow(1, hh, hh)? + gh.narrow(1, hh, hh)?)?)?;
            let n = (gik.narrow(1, 2 * hh, hh)? + r.mul(&gh.narrow(1, 2 * hh, hh)?)?)?.tanh()?;
            // s' = (1 − z)·n + z·s = n + z·(s − n).
            h = (&n + z.mul(&(&h - &n)?)?)?;
            outs.push(h.clone());
        }
        let states = Tensor::cat(&outs, 0)?;
        let mean = self.head.forward_with(&states, Identity, kn)?;
        Ok((enc.with_mean(mean), h))
    }

    /// The encoder's part of [`CandleActor::forward`]: everything but the
    /// mean.
    fn encode(&self, obs: &Tensor, graph: &GraphBatch, groups: &Tensor) -> Result<Encoded> {
        let b = obs.dim(0)?;
        let msg = self.message(graph)?;
        let z = if self.flags.group_embedding {
            let g = groups.clamp(0u32, (G_MAX - 1) as u32)?;
            self.emb.index_select(&g, 0)?
        } else {
            Tensor::zeros((b, EMB_DIM), DType::F32, obs.device())?
        };
        let x = Tensor::cat(&[obs, &msg, &z], 1)?;
        // The observation columns are data: no gradient is computed for them.
        let h1 = self
            .l1
            .forward_data_prefix(&x, Relu, OBS_DIM, self.kernels)?;
        let latent = self.l2.forward_with(&h1, Relu, self.kernels)?;
        Ok(Encoded {
            latent,
            first_hidden: h1,
            embedding: z,
        })
    }

    /// The forward pass for observations `[B, OBS_DIM]`, their ego graphs
    /// and group labels `[B]` (u32; labels beyond the table use its last
    /// row). A recurrent actor steps once from the zero state.
    pub fn forward(
        &self,
        obs: &Tensor,
        graph: &GraphBatch,
        groups: &Tensor,
    ) -> Result<ActorForward> {
        if !self.recurrent() {
            let enc = self.encode(obs, graph, groups)?;
            let mean = self
                .head
                .forward_with(&enc.latent, Identity, self.kernels)?;
            return Ok(enc.with_mean(mean));
        }
        let b = obs.dim(0)?;
        let h0 = Tensor::zeros((b, GRU_HIDDEN), DType::F32, obs.device())?;
        let keep = Tensor::ones((1, b), DType::F32, obs.device())?;
        Ok(self.forward_recurrent(obs, graph, groups, &h0, &keep)?.0)
    }

    /// The weights as the runtime's reference actor.
    pub fn to_runtime(&self) -> Result<ActorF32> {
        fn lin<const I: usize, const O: usize>(l: &Dense) -> Result<RtLinear<I, O>> {
            let w: Vec<Vec<f32>> = l.weight().to_vec2()?;
            let b: Vec<f32> = l.bias().to_vec1()?;
            let mut out = RtLinear::<I, O>::zeros();
            for (o, row) in w.iter().enumerate() {
                out.w[o].copy_from_slice(row);
            }
            out.b.copy_from_slice(&b);
            Ok(out)
        }
        let emb: Vec<Vec<f32>> = self.emb.to_vec2()?;
        let mut a = ActorF32::zeros();
        a.flags = self.flags;
        a.q1 = lin(&self.q1)?;
        a.q2 = lin(&self.q2)?;
        a.k1 = lin(&self.k1)?;
        a.k2 = lin(&self.k2)?;
        for (r, row) in emb.iter().enumerate() {
            a.emb[r].copy_from_slice(row);
        }
        a.l1 = lin(&self.l1)?;
        a.l2 = lin(&self.l2)?;
        a.head = lin(&self.head)?;
        if let Some((wi, wh)) = &self.gru {
            a.gru = Some(GruF32 {
                wi: lin(wi)?,
                wh: lin(wh)?,
            });
        }
        Ok(a)
    }

    /// Sets the variables of `vm` to the weights of a runtime actor.
    pub fn load(vm: &mut VarMap, a: &ActorF32) -> Result<()> {
        fn set<const I: usize, const O: usize>(
            vm: &mut VarMap,
            name: &str,
            l: &RtLinear<I, O>,
        ) -> Result<()> {
            let w: Vec<f32> = l.w.iter().flatten().copied().collect();
            vm.set_one(
                format!("actor.{name}.weight"),
                Tensor::from_vec(w, (O, I), &Device::Cpu)?,
            )?;
            vm.set_one(
                format!("actor.{name}.bias"),
                Tensor::from_vec(l.b.to_vec(), O, &Device::Cpu)?,
            )?;
            Ok(())
        }
        set(vm, "gcn_q1", &a.q1)?;
        set(vm, "gcn_q2", &a.q2)?;
        set(vm, "gcn_k1", &a.k1)?;
        set(vm, "gcn_k2", &a.k2)?;
        let e: Vec<f32> = a.emb.iter().flatten().copied().collect();
        vm.set_one(
            "actor.embedding",
            Tensor::from_vec(e, (G_MAX, EMB_DIM), &Device::Cpu)?,
        )?;
        set(vm, "mlp_1", &a.l1)?;
        set(vm, "mlp_2", &a.l2)?;
        set(vm, "head", &a.head)?;
        if let Some(g) = &a.gru {
            set(vm, "gru_i", &g.wi)?;
            set(vm, "gru_h", &g.wh)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmpilot_runtime::quant::{random_actor, synthetic_observations};

    #[test]
    fn candle_actor_is_the_runtime_reference_actor() {
        let dev = Device::Cpu;
        for (seed, flags) in [
            (1u64, ActorFlags::ALL),
            (
                2,
                ActorFlags {
                    gcn_message: false,
                    ..ActorFlags::ALL
                },
            ),
            (
                3,
                ActorFlags {
                    group_embedding: false,
                    head: swarmpilot_runtime::actor::ActionHead::Velocity,
                    ..ActorFlags::ALL
                },
            ),
            (
                4,
                ActorFlags {
                    self_after_softmax: true,
                    ..ActorFlags::ALL
                },
            ),
        ] {
            let mut reference = random_actor(seed);
            reference.flags = flags;
            let mut vm = VarMap::new();
            let actor = CandleActor::new(&vm, flags, &dev).unwrap();
            CandleActor::load(&mut vm, &reference).unwrap();
            let data = synthetic_observations(seed + 10, 300);
            let obs: Vec<f32> = data.iter().flat_map(|(o, _)| o.iter().copied()).collect();
            let groups: Vec<u32> = data.iter().map(|(_, g)| *g as u32).collect();
            let graph = GraphBatch::from_obs(&obs, &dev).unwrap();
            let obs_t = Tensor::from_vec(obs, (data.len(), OBS_DIM), &dev).unwrap();
            let groups_t = Tensor::from_vec(groups, data.len(), &dev).unwrap();
            let out = actor.forward(&obs_t, &graph, &groups_t).unwrap();
            let mean: Vec<Vec<f32>> = out.mean.to_vec2().unwrap();
            let latent: Vec<Vec<f32>> = out.latent.to_vec2().unwrap();
            let mut max_err = 0.0f32;
            for (i, (o, g)) in data.iter().enumerate() {
                let r = reference.forward(o, *g);
                let a = flags.head.action(&[mean[i][0], mean[i][1]]);
                for k in 0..2 {
                    max_err = max_err.max((r.mean[k] - mean[i][k]).abs());
                    max_err = max_err.max((r.action[k] - a[k]).abs());
                }
                for (x, y) in r.latent.iter().zip(&latent[i]) {
                    max_err = max_err.max((x - y).abs());
                }
            }
            assert!(max_err < 1e-5, "seed {seed} {flags:?}: max |Δ| = {max_err}");
            // And back: the runtime actor read from the variables is the
            // one loaded.
            assert_eq!(actor.to_runtime().unwrap(), reference);
        }
    }

    #[test]
    fn recurrent_candle_actor_steps_as_the_runtime_reference() {
        // Sequences of 6 steps for 40 agents, time-major, with episodes
        // starting mid-sequence for some: the candle pass and the runtime's
        // step by step agree on every mean and on the final states.
        let dev = Device::Cpu;
        let reference = swarmpilot_runtime::quant::random_recurrent_actor(7);
        let mut vm = VarMap::new();
        let actor = CandleActor::with_memory(&vm, reference.flags, true, &dev).unwrap();
        CandleActor::load(&mut vm, &reference).unwrap();
        assert_eq!(actor.to_runtime().unwrap(), reference);
        let (steps, seqs) = (6usize, 40usize);
        let data = synthetic_observations(11, steps * seqs);
        let obs: Vec<f32> = data.iter().flat_map(|(o, _)| o.iter().copied()).collect();
        let groups: Vec<u32> = data.iter().map(|(_, g)| *g as u32).collect();
        let keep: Vec<f32> = (0..steps * seqs)
            .map(|i| {
                if i / seqs == 3 && i % 5 == 0 {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        let h0: Vec<f32> = (0..seqs * GRU_HIDDEN)
            .map(|i| ((i * 37) % 100) as f32 / 100.0 - 0.5)
            .collect();
        let graph = GraphBatch::from_obs(&obs, &dev).unwrap();
        let (out, last) = actor
            .forward_recurrent(
                &Tensor::from_vec(obs, (steps * seqs, OBS_DIM), &dev).unwrap(),
                &graph,
                &Tensor::from_vec(groups, steps * seqs, &dev).unwrap(),
                &Tensor::from_vec(h0.clone(), (seqs, GRU_HIDDEN), &dev).unwrap(),
                &Tensor::from_vec(keep.clone(), (steps, seqs), &dev).unwrap(),
            )
            .unwrap();
        let mean: Vec<Vec<f32>> = out.mean.to_vec2().unwrap();
        let last: Vec<Vec<f32>> = last.to_vec2().unwrap();
        let mut max_err = 0.0f32;
        for s in 0..seqs {
            let mut h = [0.0f32; GRU_HIDDEN];
            h.copy_from_slice(&h0[s * GRU_HIDDEN..(s + 1) * GRU_HIDDEN]);
            for k in 0..steps {
                let i = k * seqs + s;
                if keep[i] == 0.0 {
                    h = [0.0; GRU_HIDDEN];
                }
                let r = reference.step(&data[i].0, data[i].1, &mut h);
                for (x, y) in r.mean.iter().zip(&mean[i]) {
                    max_err = max_err.max((x - y).abs());
                }
            }
            for (x, y) in h.iter().zip(&last[s]) {
                max_err = max_err.max((x - y).abs());
            }
        }
        assert!(max_err < 1e-5, "max |Δ| = {max_err}");
    }

    #[test]
    fn every_parameter_gets_a_gradient() {
        // Guards against silently detached paths (candle's
        // `softmax_last_dim` has no backward; a wrong pooling op loses
        // gradients): every variable must receive a non-zero gradient.
        let dev = Device::Cpu;
        let mut vm = VarMap::new();
        let actor = CandleActor::new(&vm, ActorFlags::ALL, &dev).unwrap();
        CandleActor::load(&mut vm, &random_actor(5)).unwrap();
        let data = synthetic_observations(6, 64);
        let obs: Vec<f32> = data.iter().flat_map(|(o, _)| o.iter().copied()).collect();
        let groups: Vec<u32> = (0..data.len() as u32).map(|i| i % G_MAX as u32).collect();
        let graph = GraphBatch::from_obs(&obs, &dev).unwrap();
        let obs_t = Tensor::from_vec(obs, (data.len(), OBS_DIM), &dev).unwrap();
        let groups_t = Tensor::from_vec(groups, data.len(), &dev).unwrap();
        let out = actor.forward(&obs_t, &graph, &groups_t).unwrap();
        let loss =
            (out.mean.sqr().unwrap().sum_all().unwrap() + out.latent.sum_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        let data = vm.data().lock().unwrap();
        assert_eq!(data.len(), 15, "7 layers × (weight, bias) + embedding");
        for (name, var) in data.iter() {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{name}: no gradient"));
            let norm: f32 = g.sqr().unwrap().sum_all().unwrap().to_scalar().unwrap();
            assert!(norm > 0.0, "{name}: zero gradient");
        }
    }
}
