//! The checkpoint file every algorithm writes: a safetensors file whose
//! tensors are the run's variables (networks, optimiser moments, replay
//! buffer where there is one) and whose metadata holds, under one key, a
//! JSON object with the format name, the run's state (counters, RNG
//! position) and its config. Written atomically.

use crate::config::TrainConfig;
use crate::error::TrainError;
use crate::fsutil::write_atomic;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Magic of the checkpoint metadata.
pub const CHECKPOINT_FORMAT: &str = "swarmpilot-checkpoint-1";

/// The safetensors metadata key under which a checkpoint keeps its format,
/// state and config.
const META_KEY: &str = "swarmpilot";

/// A checkpoint read back.
#[derive(Debug)]
pub struct Loaded {
    /// The run's config.
    pub cfg: TrainConfig,
    /// The run's state, as the JSON its trainer wrote.
    pub state: String,
    /// Every tensor, by name.
    pub tensors: HashMap<String, Tensor>,
}

/// The position of a ChaCha8 generator, as text (JSON has no u128).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte seed in hex.
    pub seed: String,
    /// The stream.
    pub stream: u64,
    /// The word position (a u128 in decimal).
    pub word_pos: String,
}

impl RngState {
    /// The state of `rng`.
    pub fn of(rng: &ChaCha8Rng) -> Self {
        RngState {
            seed: rng.get_seed().iter().map(|b| format!("{b:02x}")).collect(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// The generator at this state.
    pub fn restore(&self, path: &Path) -> Result<ChaCha8Rng, TrainError> {
        use rand::SeedableRng;
        let seed = parse_seed(&self.seed).ok_or_else(|| ckpt_err(path, "bad rng seed".into()))?;
        let word: u128 = self
            .word_pos
            .parse()
            .map_err(|_| ckpt_err(path, "bad rng word position".into()))?;
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(word);
        Ok(rng)
    }
}

/// The variables of `vm`, sorted by name.
pub fn sorted_vars(vm: &VarMap) -> Vec<(String, Var)> {
    let data = vm.data().lock().expect("var map lock");
    let mut v: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// The variables of `vm` as named tensors, each name prefixed.
pub fn var_tensors(vm: &VarMap, prefix: &str) -> Vec<(String, Tensor)> {
    sorted_vars(vm)
        .into_iter()
        .map(|(n, v)| (format!("{prefix}{n}"), v.as_tensor().clone()))
        .collect()
}

/// Sets every variable of `vm` from `tensors[prefix + name]`; a missing
/// tensor or one of another shape or type is an error naming it.
pub fn load_vars(
    path: &Path,
    vm: &VarMap,
    tensors: &HashMap<String, Tensor>,
    prefix: &str,
) -> Result<(), TrainError> {
    for (name, var) in sorted_vars(vm) {
        let key = format!("{prefix}{name}");
        let v = tensors
            .get(&key)
            .ok_or_else(|| ckpt_err(path, format!("lacks {key}")))?;
        if v.shape() != var.shape() || v.dtype() != DType::F32 {
            return Err(ckpt_err(
                path,
                format!("{key}: shape {:?}, expected {:?}", v.shape(), var.shape()),
            ));
        }
        var.set(v)?;
    }
    Ok(())
}

/// A tensor of a checkpoint by name, with its expected element count.
pub fn tensor<'a>(
    path: &Path,
    tensors: &'a HashMap<String, Tensor>,
    name: &str,
    elements: usize,
) -> Result<&'a Tensor, TrainError> {
    let t = tensors
        .get(name)
        .ok_or_else(|| ckpt_err(path, format!("lacks {name}")))?;
    if t.elem_count() != elements {
        return Err(ckpt_err(
            path,
            format!("{name}: {} elements, expected {elements}", t.elem_count()),
        ));
    }
    Ok(t)
}

/// Writes a checkpoint atomically.
pub fn write_checkpoint(
    path: &Path,
    tensors: &[(String, Tensor)],
    state_json: String,
    cfg: &TrainConfig,
) -> Result<(), TrainError> {
    // One metadata entry holding a JSON object (sorted keys): the
    // safetensors header serialises a HashMap, whose order would vary from
    // process to process, and the same state must give the same bytes.
    let fields: BTreeMap<&str, String> = [
        ("format", CHECKPOINT_FORMAT.to_string()),
        ("state", state_json),
        ("config", cfg.to_toml()),
    ]
    .into_iter()
    .collect();
    let meta = HashMap::from([(
        META_KEY.to_string(),
        serde_json::to_string(&fields).expect("metadata serialises"),
    )]);
    let bytes =
        safetensors::tensor::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(meta))
            .map_err(|e| TrainError::Io(format!("serialising the checkpoint: {e}")))?;
    write_atomic(path, &bytes).map_err(|e| TrainError::Io(format!("{}: {e}", path.display())))
}

/// How two checkpoints differ: every tensor (name, dtype, shape, bytes),
/// the training state and the config, the config's `scenario` aside (where
/// the scenario was read from, not what it is); empty when they are the
/// same bit for bit.
pub fn differences(a: &Path, b: &Path) -> Result<Vec<String>, TrainError> {
    let (ba, bb) = (read(a)?, read(b)?);
    let (ma, mb) = (metadata(a, &ba)?, metadata(b, &bb)?);
    let mut out = Vec::new();
    if meta_get(a, &ma, "state")? != meta_get(b, &mb, "state")? {
        out.push("the training state (counters, RNG position) differs".to_string());
    }
    let (mut ca, mut cb) = (parse_config(a, &ma)?, parse_config(b, &mb)?);
    ca.scenario.clear();
    cb.scenario.clear();
    if ca != cb {
        out.push("the config differs".to_string());
    }
    let ta = safetensors::SafeTensors::deserialize(&ba).map_err(|e| ckpt_err(a, e.to_string()))?;
    let tb = safetensors::SafeTensors::deserialize(&bb).map_err(|e| ckpt_err(b, e.to_string()))?;
    let (mut na, mut nb) = (ta.names(), tb.names());
    na.sort();
    nb.sort();
    if na != nb {
        out.push(format!("tensor names differ: {na:?} vs {nb:?}"));
        return Ok(out);
    }
    for n in na {
        let (x, y) = (ta.tensor(n), tb.tensor(n));
        let (Ok(x), Ok(y)) = (x, y) else {
            out.push(format!("tensor {n} unreadable"));
            continue;
        };
        if x.dtype() != y.dtype() || x.shape() != y.shape() || x.data() != y.data() {
            out.push(format!("tensor {n} differs"));
        }
    }
    Ok(out)
}

/// Reads a checkpoint's config only.
pub fn read_config(path: &Path) -> Result<TrainConfig, TrainError> {
    let bytes = read(path)?;
    let meta = metadata(path, &bytes)?;
    parse_config(path, &meta)
}

/// Reads a whole checkpoint.
pub fn read_checkpoint(path: &Path) -> Result<Loaded, TrainError> {
    let bytes = read(path)?;
    let meta = metadata(path, &bytes)?;
    let cfg = parse_config(path, &meta)?;
    let state = meta_get(path, &meta, "state")?.to_string();
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
        .map_err(|e| ckpt_err(path, e.to_string()))?;
    Ok(Loaded {
        cfg,
        state,
        tensors,
    })
}

/// What a trainer's `resume` starts from: the checkpoint's config (with
/// `episodes` replacing the budget when given, so a resumed run may be
/// extended), its state parsed as `S`, and its tensors.
pub fn read_for_resume<S: serde::de::DeserializeOwned>(
    path: &Path,
    episodes: Option<u64>,
) -> Result<(TrainConfig, S, HashMap<String, Tensor>), TrainError> {
    let Loaded {
        mut cfg,
        state,
        tensors,
    } = read_checkpoint(path)?;
    if let Some(e) = episodes {
        cfg.episodes = e;
    }
    let s: S =
        serde_json::from_str(&state).map_err(|e| ckpt_err(path, format!("bad state: {e}")))?;
    Ok((cfg, s, tensors))
}

/// The error for a checkpoint that cannot be used.
pub fn ckpt_err(path: &Path, reason: String) -> TrainError {
    TrainError::Checkpoint {
        path: path.display().to_string(),
        reason,
    }
}

fn parse_config(path: &Path, meta: &HashMap<String, String>) -> Result<TrainConfig, TrainError> {
    TrainConfig::from_stored_toml(meta_get(path, meta, "config")?, &path.display().to_string())
        .map_err(|reason| ckpt_err(path, reason))
}

fn read(path: &Path) -> Result<Vec<u8>, TrainError> {
    std::fs::read(path).map_err(|e| ckpt_err(path, e.to_string()))
}

fn metadata(path: &Path, bytes: &[u8]) -> Result<HashMap<String, String>, TrainError> {
    let (_, m) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| ckpt_err(path, format!("not a safetensors file: {e}")))?;
    let outer = m.metadata().clone().unwrap_or_default();
    let meta: HashMap<String, String> = outer
        .get(META_KEY)
        .and_then(|j| serde_json::from_str(j).ok())
        .unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(CHECKPOINT_FORMAT) {
        return Err(ckpt_err(path, format!("not a {CHECKPOINT_FORMAT} file")));
    }
    Ok(meta)
}

fn meta_get<'a>(
    path: &Path,
    meta: &'a HashMap<String, String>,
    key: &str,
) -> Result<&'a str, TrainError> {
    meta.get(key)
        .map(String::as_str)
        .ok_or_else(|| ckpt_err(path, format!("metadata lacks {key}")))
}

fn parse_seed(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, b) in out.iter_mut().enumerate() {
        *b = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(out)
}
