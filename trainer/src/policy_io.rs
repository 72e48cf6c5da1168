//! Loading a learned policy and grouping its swarm, in one place.
//!
//! Everything that trains, flies or exports a learned actor gets these
//! from here:
//! - its flags ([`actor_flags`]) and whether it is recurrent
//!   ([`recurrent`]), from its config;
//! - the float actor of a checkpoint ([`load_actor`]), with its trained
//!   group count and numbering stamped ([`stamp_groups`]);
//! - a learned policy from a run directory or a blob ([`load_learned`]);
//! - its grouper. The config's grouper ([`base_grouper`]) is shaped to the
//!   labels the policy was trained on ([`Shaped::boxed`], which
//!   [`LearnedPolicy`] applies to its trained count and numbering, through
//!   [`swarmpilot_sim::grouping::group_for_policy`], the rule the MAVLink
//!   bridge uses too). Training groups with [`training_grouper`], the same
//!   shape.
//!
//! The trainers (`mappo`, `maddpg`) and evaluation, export and the CLI
//! import this module, not each other.

use crate::checkpoint::{ckpt_err, load_vars, read_checkpoint, Loaded};
use crate::config::{Algo, GrouperKind, PolicyKind, SelfAttention, TrainConfig};
use crate::error::TrainError;
use crate::learned::LearnedPolicy;
use crate::llm::LlmGrouper;
use crate::model::actor::CandleActor;
use candle_core::Device;
use candle_nn::VarMap;
use std::path::Path;
use swarmpilot_runtime::actor::{ActionHead, ActorF32, ActorFlags};
use swarmpilot_sim::grouping::{
    AntiGrouper, Grouper, HeuristicGrouper, OneGroup, OracleGrouper, Shaped,
};
use swarmpilot_sim::Scenario;

/// Whether a config trains the recurrent actor.
pub fn recurrent(cfg: &TrainConfig) -> bool {
    cfg.policy == PolicyKind::Gru
}

/// The actor flags a config trains with.
pub fn actor_flags(cfg: &TrainConfig) -> ActorFlags {
    let f = cfg.effective_features();
    ActorFlags {
        gcn_message: f.gcn_message,
        group_embedding: f.llm_groups,
        // MADDPG differentiates through the squash (`maddpg::squash_tensor`).
        head: if cfg.algo == Algo::Maddpg {
            ActionHead::Squash
        } else {
            cfg.action_head.head()
        },
        self_after_softmax: f.gcn_message && cfg.self_attention == SelfAttention::After,
        fault_claims: cfg.fault_claims,
    }
}

/// The grouper a config asks for, unshaped; an LLM grouper persists its
/// cache in `cache_file` when given.
pub fn base_grouper(
    cfg: &TrainConfig,
    cache_file: Option<&Path>,
) -> Result<Box<dyn Grouper>, TrainError> {
    Ok(match cfg.grouper {
        GrouperKind::Heuristic => Box::new(HeuristicGrouper),
        GrouperKind::Oracle => Box::new(OracleGrouper),
        GrouperKind::Anti => Box::new(AntiGrouper),
        GrouperKind::Llm => {
            let mut g = LlmGrouper::new(cfg.llm.clone()).map_err(TrainError::Config)?;
            if let Some(p) = cache_file {
                g = g.with_cache_file(p).map_err(TrainError::Config)?;
            }
            Box::new(g)
        }
    })
}

/// The grouper a run on a swarm of `n_uavs` trains with: the config's
/// grouper shaped to [`TrainConfig::trained_groups`] groups numbered by
/// `group_numbering` ([`Shaped::boxed`]); one group without
/// `llm_groups`.
pub fn training_grouper(
    cfg: &TrainConfig,
    n_uavs: usize,
    cache_file: Option<&Path>,
) -> Result<Box<dyn Grouper>, TrainError> {
    if !cfg.effective_features().llm_groups {
        return Ok(Box::new(OneGroup));
    }
    Ok(Shaped::boxed(
        base_grouper(cfg, cache_file)?,
        cfg.trained_groups(n_uavs),
        cfg.group_numbering,
    ))
}

/// The grouper a learned policy flies with when none is named: the
/// heuristic one, or one group when the actor has no group embedding.
pub fn default_grouper(uses_groups: bool) -> Box<dyn Grouper> {
    if uses_groups {
        Box::new(HeuristicGrouper)
    } else {
        Box::new(OneGroup)
    }
}

/// Records on a runtime actor how many group labels it was trained on and
/// how they were numbered (the blob's trailer).
pub fn stamp_groups(a: &mut ActorF32, cfg: &TrainConfig, n_uavs: usize) {
    a.groups = cfg.trained_groups(n_uavs);
    a.numbering = cfg.group_numbering.code();
}

/// The float actor of a checkpoint and the config it was trained with,
/// without building a run. MAPPO-LLM, MAPPO and MADDPG have one (the
/// runtime's actor); a QMIX run is an error (its policy is greedy over
/// Q-values: see [`crate::qmix`]).
pub fn load_actor(path: &Path) -> Result<(TrainConfig, ActorF32), TrainError> {
    let Loaded { cfg, tensors, .. } = read_checkpoint(path)?;
    if cfg.algo == Algo::Qmix {
        return Err(ckpt_err(
            path,
            "a QMIX run has no actor network: its policy is the argmax of Q-values over a \
             discrete action set, which the runtime's continuous actor head cannot hold"
                .into(),
        ));
    }
    let vm = VarMap::new();
    let actor = CandleActor::with_memory(&vm, actor_flags(&cfg), recurrent(&cfg), &Device::Cpu)?;
    load_vars(path, &vm, &tensors, "")?;
    let mut a = actor.to_runtime()?;
    // The trained group count depends on the swarm the run trained on.
    let dir = path.parent().unwrap_or(Path::new("."));
    let sc = crate::run_files::run_scenario(dir, &cfg)?;
    stamp_groups(&mut a, &cfg, sc.n_uavs);
    Ok((cfg, a))
}

/// A learned policy from `spec`: a run directory (its float checkpoint,
/// through the runtime's `f32` reference actor) or a policy blob (through
/// the int8 runtime). It groups with `grouper` (default
/// [`default_grouper`]), shaped as it was trained; a policy without a
/// group embedding flies one group. `None` if `spec` is neither a
/// directory nor a file.
pub fn load_learned(
    spec: &str,
    grouper: Option<Box<dyn Grouper>>,
) -> Result<Option<LearnedPolicy>, TrainError> {
    let path = Path::new(spec);
    if path.is_dir() {
        let (_, actor) = load_actor(&crate::run_files::checkpoint_path(path))?;
        let uses_groups = actor.flags.group_embedding;
        let grouper = match grouper {
            Some(g) if uses_groups => g,
            _ => default_grouper(uses_groups),
        };
        return Ok(Some(LearnedPolicy::float(
            format!("{spec} (float)"),
            actor,
            grouper,
        )));
    }
    if path.is_file() {
        let grouper = grouper.unwrap_or_else(|| default_grouper(true));
        let p = LearnedPolicy::blob_file(path, grouper).map_err(TrainError::Config)?;
        return Ok(Some(p));
    }
    Ok(None)
}

/// The groups of one initial state, as `swarmpilot group` shows them:
/// the config's grouper, shaped as training shapes it (at most the trained
/// number of groups, numbered by `group_numbering`). Fields in the order
/// the JSON has always printed them.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct InitialGrouping {
    /// The LLM endpoint's key status (the LLM grouper only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub api_key: Option<String>,
    /// Why the grouper fell back, when it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The groups: lists of UAV indices from 0.
    pub groups: Vec<Vec<usize>>,
    /// The scenario's name.
    pub scenario: String,
    /// The seed of the initial state (episode 0 of this seed).
    pub seed: u64,
    /// Where the grouping came from (`llm`, `heuristic`, `fallback`, …).
    pub source: &'static str,
}

/// What the LLM grouper would send for one initial state; nothing is sent
/// and no key is needed.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LlmRequestPreview {
    /// The key's status (which variable, set or not).
    pub api_key: String,
    /// The prompt, rendered.
    pub prompt: String,
    /// The request body, exactly as it would be POSTed.
    pub request: serde_json::Value,
    /// The scenario's name.
    pub scenario: String,
    /// The seed of the initial state.
    pub seed: u64,
    /// Where it would be POSTed (`{base_url}/chat/completions`).
    pub url: String,
}

/// The swarm of episode 0 of `seed` on `sc`, as the grouper sees it.
fn initial_swarm(sc: &Scenario, seed: u64) -> Result<swarmpilot_sim::Swarm, TrainError> {
    let mut env =
        swarmpilot_sim::VecEnv::new(sc, 1, 1).map_err(|e| TrainError::Config(e.to_string()))?;
    env.reset(seed);
    Ok(env.view(0).swarm())
}

/// Groups the initial state of episode 0 of `seed` on `sc` with `cfg`'s
/// grouper (an LLM request when it is the LLM grouper).
pub fn group_initial_state(
    cfg: &TrainConfig,
    sc: &Scenario,
    seed: u64,
) -> Result<InitialGrouping, TrainError> {
    let swarm = initial_swarm(sc, seed)?;
    let max_groups = cfg.trained_groups(sc.n_uavs);
    let (uavs, centre) = (swarm.positions(), swarm.centre());
    let (grouping, outcome, api_key) = match cfg.grouper {
        GrouperKind::Llm => {
            let mut llm = LlmGrouper::new(cfg.llm.clone()).map_err(TrainError::Config)?;
            let r = llm.request(&swarm);
            let g = r
                .grouping
                .capped(max_groups)
                .numbered(cfg.group_numbering, &uavs, centre);
            (g, r.outcome, Some(llm.key_status()))
        }
        _ => {
            let mut g = Shaped {
                inner: base_grouper(cfg, None)?,
                max_groups,
                numbering: cfg.group_numbering,
            };
            (g.group(&swarm), g.last_outcome(), None)
        }
    };
    Ok(InitialGrouping {
        api_key,
        error: outcome.error.clone(),
        groups: grouping.groups(),
        scenario: sc.name.clone(),
        seed,
        source: outcome.source.name(),
    })
}

/// What the LLM grouper of `cfg` would send for the initial state of
/// episode 0 of `seed` on `sc`.
pub fn preview_llm_request(
    cfg: &TrainConfig,
    sc: &Scenario,
    seed: u64,
) -> Result<LlmRequestPreview, TrainError> {
    let swarm = initial_swarm(sc, seed)?;
    let llm = LlmGrouper::new(cfg.llm.clone()).map_err(TrainError::Config)?;
    Ok(LlmRequestPreview {
        api_key: llm.key_status(),
        prompt: llm.prompt(&swarm),
        request: llm.request_body(&swarm),
        scenario: sc.name.clone(),
        seed,
        url: format!(
            "{}/chat/completions",
            cfg.llm.base_url.trim_end_matches('/')
        ),
    })
}
