//! `swarmpilot inspect FILE.blob`: what a policy blob holds.

use super::CliError;
use clap::Args;
use serde_json::json;
use std::path::PathBuf;
use swarmpilot_runtime::actor::ActionHead;
use swarmpilot_runtime::actor::{GRU_GATES, GRU_HIDDEN, MLP_HIDDEN};
use swarmpilot_runtime::policy::{LAYERS, SCRATCH_BYTES, STATE_BYTES};
use swarmpilot_runtime::Policy;

/// Arguments of `swarmpilot inspect`.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The policy blob.
    file: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// Runs `swarmpilot inspect`.
pub fn run(a: InspectArgs) -> Result<(), CliError> {
    let name = a.file.display().to_string();
    let bytes =
        std::fs::read(&a.file).map_err(|e| CliError::Input(format!("cannot read {name}: {e}")))?;
    let p = Policy::from_bytes(&bytes).map_err(|e| CliError::Input(format!("{name}: {e}")))?;
    let info = p.info();
    let pl = p.payload();
    let scales = [
        ("gcn_q1", pl.q1.in_scale),
        ("gcn_q2", pl.q2.in_scale),
        ("gcn_k1", pl.k1.in_scale),
        ("gcn_k2", pl.k2.in_scale),
        ("mlp_1", pl.in_scale),
        ("mlp_2", pl.l1.out_scale),
        // A recurrent policy's head reads the GRU's state.
        ("head", p.gru().map_or(pl.l2.out_scale, |g| g.wh.in_scale)),
    ];
    let head = match info.flags.head {
        ActionHead::Squash => "squash",
        ActionHead::Velocity => "velocity",
    };
    if a.json {
        let layers: Vec<_> = LAYERS
            .iter()
            .zip(scales)
            .map(|(&(n, i, o), (_, s))| json!({"name": n, "inputs": i, "outputs": o, "input_scale": s}))
            .collect();
        let v = json!({
            "file": name, "blob_bytes": info.blob_bytes, "format_version": info.version,
            "crc32": format!("{:08x}", info.crc32),
            "flags": {"gcn_message": info.flags.gcn_message, "group_embedding": info.flags.group_embedding,
                      "action_head": head, "self_after_softmax": info.flags.self_after_softmax,
                      "fault_claims": info.flags.fault_claims},
            "trained_groups": info.groups,
            "capacities": {"obs_dim": pl.obs_dim, "k_neighbours": pl.k_neighbours, "k_faults": pl.k_faults,
                           "k_zones": pl.k_zones, "g_max": pl.g_max, "emb_dim": pl.emb_dim},
            "layers": layers, "parameters": info.parameters, "macs_per_inference": info.macs,
            "scratch_bytes": SCRATCH_BYTES,
            "recurrent": p.recurrent(),
            "state_values": info.state_len,
            "state_bytes": if p.recurrent() { STATE_BYTES } else { 0 },
        });
        println!("{v}");
        return Ok(());
    }
    let onoff = |b: bool| if b { "on" } else { "off" };
    println!("policy blob {name}");
    println!("  size            {} bytes", info.blob_bytes);
    println!("  format version  {}", info.version);
    println!("  crc32           {:08x} (payload, verified)", info.crc32);
    println!(
        "  flags           gcn_message {}, group_embedding {}, action head {head}, \
         self term removed {} the softmax, fault claims {}",
        onoff(info.flags.gcn_message),
        onoff(info.flags.group_embedding),
        if info.flags.self_after_softmax {
            "after"
        } else {
            "before"
        },
        onoff(info.flags.fault_claims)
    );
    println!("  trained groups  {}", info.groups);
    println!(
        "  capacities      obs_dim {}, k_neighbours {}, k_faults {}, k_zones {}, g_max {} × emb_dim {}",
        pl.obs_dim, pl.k_neighbours, pl.k_faults, pl.k_zones, pl.g_max, pl.emb_dim
    );
    println!("  layers (int8 weights, per-output-channel scales)");
    for (&(n, i, o), (_, s)) in LAYERS.iter().zip(scales) {
        println!("    {n:<8} {i:>3} -> {o:<3} input scale {s:.6e}");
    }
    if let Some(g) = p.gru() {
        println!(
            "    gru_i    {MLP_HIDDEN:>3} -> {GRU_GATES:<3} input scale {:.6e} (the latent)",
            g.wi.in_scale
        );
        println!(
            "    gru_h    {GRU_HIDDEN:>3} -> {GRU_GATES:<3} input scale {:.6e} (the state; the head reads it)",
            g.wh.in_scale
        );
        println!(
            "  recurrent       a GRU state of {} values per UAV ({STATE_BYTES} bytes, the caller's; reset at each start)",
            info.state_len
        );
    }
    println!("  parameters      {}", info.parameters);
    println!("  MACs/inference  {}", info.macs);
    println!("  scratch         {SCRATCH_BYTES} bytes");
    Ok(())
}
