//! What a policy blob holds (`swarmpilot inspect`): its header, feature
//! switches, capacities, layers with their input scales, size and cost,
//! read through the runtime's own loader (so a blob the runtime refuses is
//! refused here with the runtime's reason).

use crate::error::TrainError;
use serde::Serialize;
use std::fmt;
use std::path::Path;
use swarmpilot_runtime::actor::{ActionHead, GRU_GATES, GRU_HIDDEN, MLP_HIDDEN};
use swarmpilot_runtime::policy::{LAYERS, SCRATCH_BYTES, STATE_BYTES};
use swarmpilot_runtime::Policy;

/// The feature switches a blob records.
#[derive(Clone, Debug, Serialize)]
pub struct BlobFlags {
    /// The GCN attention message is on.
    pub gcn_message: bool,
    /// The group embedding is on.
    pub group_embedding: bool,
    /// `squash` or `velocity`.
    pub action_head: &'static str,
    /// The UAV's own attention term is removed after the softmax.
    pub self_after_softmax: bool,
    /// The observation carries fault claims.
    pub fault_claims: bool,
}

/// The observation capacities a blob was built for.
#[derive(Clone, Debug, Serialize)]
pub struct BlobCapacities {
    /// Observation length.
    pub obs_dim: usize,
    /// Neighbour slots.
    pub k_neighbours: usize,
    /// Fault slots.
    pub k_faults: usize,
    /// Zone slots.
    pub k_zones: usize,
    /// Rows of the group embedding table.
    pub g_max: usize,
    /// Width of a group embedding.
    pub emb_dim: usize,
}

/// One dense layer.
#[derive(Clone, Debug, Serialize)]
pub struct BlobLayer {
    /// The layer's name.
    pub name: &'static str,
    /// Inputs.
    pub inputs: usize,
    /// Outputs.
    pub outputs: usize,
    /// The int8 scale of its input.
    pub input_scale: f32,
}

/// Everything `swarmpilot inspect` prints about a blob; `--json`
/// serialises it, the text is its [`fmt::Display`].
#[derive(Clone, Debug, Serialize)]
pub struct BlobSummary {
    /// The file it was read from.
    pub file: String,
    /// Size in bytes.
    pub blob_bytes: usize,
    /// Format version.
    pub format_version: u16,
    /// CRC-32 of the payload, in hex (verified on load).
    pub crc32: String,
    /// Feature switches.
    pub flags: BlobFlags,
    /// Group labels the embedding table was trained on.
    pub trained_groups: usize,
    /// Observation capacities.
    pub capacities: BlobCapacities,
    /// The feed-forward layers, in execution order.
    pub layers: Vec<BlobLayer>,
    /// The GRU's input-to-gate and state-to-gate layers (recurrent blobs).
    #[serde(rename = "gru_layers", skip_serializing_if = "Option::is_none")]
    pub gru: Option<[BlobLayer; 2]>,
    /// Weights and biases.
    pub parameters: usize,
    /// Multiply-accumulates per inference.
    pub macs_per_inference: usize,
    /// The caller's scratch buffer.
    pub scratch_bytes: usize,
    /// Whether the policy keeps a state per UAV.
    pub recurrent: bool,
    /// Values of that state.
    pub state_values: usize,
    /// Bytes of that state (0 when feed-forward).
    pub state_bytes: usize,
}

impl BlobSummary {
    /// Reads and checks the blob at `path`. Errors (unreadable, refused by
    /// the runtime) are [`TrainError::Config`], naming the file.
    pub fn read(path: &Path) -> Result<Self, TrainError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path)
            .map_err(|e| TrainError::Config(format!("cannot read {name}: {e}")))?;
        let p =
            Policy::from_bytes(&bytes).map_err(|e| TrainError::Config(format!("{name}: {e}")))?;
        let info = p.info();
        let pl = p.payload();
        let scales = [
            pl.q1.in_scale,
            pl.q2.in_scale,
            pl.k1.in_scale,
            pl.k2.in_scale,
            pl.in_scale,
            pl.l1.out_scale,
            // A recurrent policy's head reads the GRU's state.
            p.gru().map_or(pl.l2.out_scale, |g| g.wh.in_scale),
        ];
        let layer = |name, inputs, outputs, input_scale| BlobLayer {
            name,
            inputs,
            outputs,
            input_scale,
        };
        Ok(Self {
            file: name,
            blob_bytes: info.blob_bytes,
            format_version: info.version,
            crc32: format!("{:08x}", info.crc32),
            flags: BlobFlags {
                gcn_message: info.flags.gcn_message,
                group_embedding: info.flags.group_embedding,
                action_head: match info.flags.head {
                    ActionHead::Squash => "squash",
                    ActionHead::Velocity => "velocity",
                },
                self_after_softmax: info.flags.self_after_softmax,
                fault_claims: info.flags.fault_claims,
            },
            trained_groups: info.groups,
            capacities: BlobCapacities {
                obs_dim: pl.obs_dim.into(),
                k_neighbours: pl.k_neighbours.into(),
                k_faults: pl.k_faults.into(),
                k_zones: pl.k_zones.into(),
                g_max: pl.g_max.into(),
                emb_dim: pl.emb_dim.into(),
            },
            layers: LAYERS
                .iter()
                .zip(scales)
                .map(|(&(n, i, o), s)| layer(n, i, o, s))
                .collect(),
            gru: p.gru().map(|g| {
                [
                    layer("gru_i", MLP_HIDDEN, GRU_GATES, g.wi.in_scale),
                    layer("gru_h", GRU_HIDDEN, GRU_GATES, g.wh.in_scale),
                ]
            }),
            parameters: info.parameters,
            macs_per_inference: info.macs,
            scratch_bytes: SCRATCH_BYTES,
            recurrent: p.recurrent(),
            state_values: info.state_len,
            state_bytes: if p.recurrent() { STATE_BYTES } else { 0 },
        })
    }
}

impl fmt::Display for BlobSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let onoff = |b: bool| if b { "on" } else { "off" };
        let (fl, c) = (&self.flags, &self.capacities);
        writeln!(f, "policy blob {}", self.file)?;
        writeln!(f, "  size            {} bytes", self.blob_bytes)?;
        writeln!(f, "  format version  {}", self.format_version)?;
        writeln!(f, "  crc32           {} (payload, verified)", self.crc32)?;
        writeln!(
            f,
            "  flags           gcn_message {}, group_embedding {}, action head {}, \
             self term removed {} the softmax, fault claims {}",
            onoff(fl.gcn_message),
            onoff(fl.group_embedding),
            fl.action_head,
            if fl.self_after_softmax {
                "after"
            } else {
                "before"
            },
            onoff(fl.fault_claims)
        )?;
        writeln!(f, "  trained groups  {}", self.trained_groups)?;
        writeln!(
            f,
            "  capacities      obs_dim {}, k_neighbours {}, k_faults {}, k_zones {}, g_max {} × emb_dim {}",
            c.obs_dim, c.k_neighbours, c.k_faults, c.k_zones, c.g_max, c.emb_dim
        )?;
        writeln!(f, "  layers (int8 weights, per-output-channel scales)")?;
        let notes = [" (the latent)", " (the state; the head reads it)"];
        let gru = self.gru.iter().flatten().zip(notes);
        let rows = self.layers.iter().map(|l| (l, "")).chain(gru);
        for (l, note) in rows {
            let (n, i, o, s) = (l.name, l.inputs, l.outputs, l.input_scale);
            writeln!(f, "    {n:<8} {i:>3} -> {o:<3} input scale {s:.6e}{note}")?;
        }
        if self.recurrent {
            writeln!(
                f,
                "  recurrent       a GRU state of {} values per UAV ({} bytes, the caller's; reset at each start)",
                self.state_values, self.state_bytes
            )?;
        }
        writeln!(f, "  parameters      {}", self.parameters)?;
        writeln!(f, "  MACs/inference  {}", self.macs_per_inference)?;
        write!(f, "  scratch         {} bytes", self.scratch_bytes)
    }
}
