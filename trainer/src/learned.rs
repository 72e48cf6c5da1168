//! Learned policies for evaluation: a float checkpoint (through the
//! runtime's `f32` reference actor) or an int8 blob (through the runtime
//! itself). Both act on the mean of the policy, as at deployment; the
//! group labels come from the grouper at every episode start.

use std::path::Path;
use swarmpilot_runtime::actor::{ActorF32, ACTION_DIM};
use swarmpilot_runtime::policy::{BlobError, Policy as BlobPolicy, Scratch, State};
use swarmpilot_runtime::{GroupLabel, OBS_DIM};
use swarmpilot_sim::baselines::Policy;
use swarmpilot_sim::grouping::{GroupNumbering, Grouper, OneGroup, Shaped};
use swarmpilot_sim::EnvView;

/// The weights a learned policy runs.
#[derive(Debug)]
pub enum Weights {
    /// The float actor of a checkpoint.
    Float(Box<ActorF32>),
    /// A policy blob (validated when loaded; parsed zero-copy per step).
    Blob(Vec<u8>),
}

/// `grouper` shaped for a policy trained on `groups` labels numbered by
/// `numbering` (the blob's code), through the one rule ([`Shaped`]).
fn shaped(grouper: Box<dyn Grouper>, groups: usize, numbering: u8) -> Box<dyn Grouper> {
    Shaped::boxed(
        grouper,
        groups,
        GroupNumbering::from_code(numbering).unwrap_or_default(),
    )
}

/// A learned policy and its grouper.
pub struct LearnedPolicy {
    name: String,
    weights: Weights,
    grouper: Box<dyn Grouper>,
    groups: Vec<Vec<GroupLabel>>,
    /// Episodes per grouping source.
    sources: std::collections::BTreeMap<String, u64>,
    scratch: Scratch,
    /// The observation encoding the policy was trained on.
    fault_claims: bool,
    /// A recurrent policy's state per env and UAV, reset at every episode
    /// start (empty rows for a feed-forward policy).
    memory: Vec<Vec<State>>,
    recurrent: bool,
    /// Reset the memory before every step (a diagnostic).
    forget: bool,
}

impl std::fmt::Debug for LearnedPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnedPolicy")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

impl LearnedPolicy {
    /// The float actor with `grouper` (use [`OneGroup`] for actors trained
    /// without groups).
    pub fn float(name: String, actor: ActorF32, grouper: Box<dyn Grouper>) -> Self {
        let grouper = shaped(grouper, actor.groups, actor.numbering);
        LearnedPolicy {
            fault_claims: actor.flags.fault_claims,
            recurrent: actor.recurrent(),
            memory: Vec::new(),
            forget: false,
            name,
            weights: Weights::Float(Box::new(actor)),
            grouper,
            groups: Vec::new(),
            sources: Default::default(),
            scratch: Scratch::new(),
        }
    }

    /// A blob, validated. Without a group embedding in the blob the groups
    /// are not used and `grouper` is replaced by [`OneGroup`].
    pub fn blob(
        name: String,
        bytes: Vec<u8>,
        grouper: Box<dyn Grouper>,
    ) -> Result<Self, BlobError> {
        let p = BlobPolicy::from_bytes(&bytes)?;
        let grouper: Box<dyn Grouper> = if p.info().flags.group_embedding {
            shaped(grouper, p.groups(), p.numbering())
        } else {
            Box::new(OneGroup)
        };
        Ok(LearnedPolicy {
            fault_claims: p.info().flags.fault_claims,
            recurrent: p.recurrent(),
            memory: Vec::new(),
            forget: false,
            name,
            weights: Weights::Blob(bytes),
            grouper,
            groups: Vec::new(),
            sources: Default::default(),
            scratch: Scratch::new(),
        })
    }

    /// Reads a blob file.
    pub fn blob_file(path: &Path, grouper: Box<dyn Grouper>) -> Result<Self, String> {
        let bytes =
            std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        Self::blob(path.display().to_string(), bytes, grouper)
            .map_err(|e| format!("{}: not a valid policy blob: {e}", path.display()))
    }

    /// Whether the policy carries a memory from step to step.
    pub fn recurrent(&self) -> bool {
        self.recurrent
    }

    /// The same policy with its memory reset before every step: a
    /// recurrent network remembering nothing (`eval --memoryless`),
    /// beside the normal one what its memory is worth.
    pub fn memoryless(mut self) -> Self {
        self.forget = true;
        self.name = match self.name.strip_suffix(" (float)") {
            Some(spec) => format!("{spec} (float, memoryless)"),
            None => format!("{} (memoryless)", self.name),
        };
        self
    }

    /// The labels env `e`'s UAVs read since its episode began.
    pub fn labels(&self, e: usize) -> &[GroupLabel] {
        self.groups.get(e).map(Vec::as_slice).unwrap_or(&[])
    }
}

impl Policy for LearnedPolicy {
    fn group_labels(&self, e: usize) -> Vec<GroupLabel> {
        self.labels(e).to_vec()
    }
    fn fault_claims(&self) -> bool {
        self.fault_claims
    }
    fn name(&self) -> &str {
        &self.name
    }

    fn begin_episode(&mut self, e: usize, view: &EnvView<'_>, _obs: &[f32]) {
        if self.groups.len() <= e {
            self.groups.resize(e + 1, Vec::new());
        }
        self.groups[e] = self.grouper.group(&view.swarm()).labels().to_vec();
        if self.memory.len() <= e {
            self.memory.resize(e + 1, Vec::new());
        }
        // A recurrent policy starts every episode from the reset state.
        let n = if self.recurrent {
            self.groups[e].len()
        } else {
            0
        };
        self.memory[e] = vec![State::new(); n];
        let source = self.grouper.last_outcome().source.name().to_string();
        *self.sources.entry(source).or_insert(0) += 1;
    }

    fn grouping_sources(&self) -> Vec<(String, u64)> {
        self.sources.iter().map(|(k, &v)| (k.clone(), v)).collect()
    }

    fn act(&mut self, e: usize, _view: &EnvView<'_>, obs: &[f32], out: &mut [f32]) {
        let groups = &self.groups[e];
        let rows = obs
            .chunks_exact(OBS_DIM)
            .zip(out.chunks_exact_mut(ACTION_DIM))
            .enumerate();
        let label = |j: usize| groups.get(j).copied().unwrap_or(0);
        let nu = obs.len() / OBS_DIM;
        if self.memory.len() <= e {
            self.memory.resize(e + 1, Vec::new());
        }
        let memory = &mut self.memory[e];
        if memory.len() < nu {
            memory.resize(nu, State::new());
        }
        if self.forget {
            memory.iter_mut().for_each(State::reset);
        }
        match &self.weights {
            Weights::Float(actor) => {
                for (j, (o, a)) in rows {
                    let o: &[f32; OBS_DIM] = o.try_into().expect("OBS_DIM chunk");
                    let s = memory[j].values_mut();
                    a.copy_from_slice(&actor.step(o, label(j), s).action);
                }
            }
            Weights::Blob(bytes) => {
                // Validated in `blob`: parsing the same bytes cannot fail.
                let p = BlobPolicy::from_bytes(bytes).expect("validated blob");
                for (j, (o, a)) in rows {
                    let o: &[f32; OBS_DIM] = o.try_into().expect("OBS_DIM chunk");
                    a.copy_from_slice(&p.step(o, label(j), &mut self.scratch, &mut memory[j]));
                }
            }
        }
    }
}
