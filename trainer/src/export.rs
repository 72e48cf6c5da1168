//! Post-training int8 quantisation of a run's actor into the runtime's
//! policy blob.
//!
//! Activation scales are calibrated on observations from rollouts of the
//! float policy itself (its own state distribution, with the grouper's
//! labels); the float-vs-int8 action error is then measured on held-out
//! rollouts (other seeds).

use crate::error::TrainError;
use crate::fsutil::write_atomic;
use crate::learned::LearnedPolicy;
use crate::policy_io::{default_grouper, load_actor};
use serde::Serialize;
use std::path::PathBuf;
use swarmpilot_runtime::actor::{ActorF32, GroupLabel, GRU_HIDDEN};
use swarmpilot_runtime::policy::{Policy as BlobPolicy, Scratch, State};
use swarmpilot_runtime::quant::quantize_to_blob;
use swarmpilot_runtime::OBS_DIM;
use swarmpilot_sim::baselines::{evaluate, Policy};
use swarmpilot_sim::{EnvView, Scenario};

/// Runs a policy and records every agent's (observation, group label),
/// and which sequence (one UAV's episode) each row belongs to. The label
/// is the one the policy itself reads ([`LearnedPolicy::labels`]: its
/// grouper shaped as it was trained), so the int8 scales are calibrated
/// and the error measured on what the policy flies.
struct Recorder {
    inner: LearnedPolicy,
    rows: Vec<([f32; OBS_DIM], GroupLabel)>,
    seqs: Vec<usize>,
    episode: Vec<usize>,
    episodes: usize,
}

/// Agent observations with their group labels, in time order within each
/// sequence: `seqs[i]` names the UAV episode row `i` belongs to (a
/// recurrent policy carries its state along it).
#[derive(Clone, Debug, Default)]
pub struct Recorded {
    /// (observation, group label) per agent step.
    pub rows: Vec<([f32; OBS_DIM], GroupLabel)>,
    /// The sequence of each row.
    pub seqs: Vec<usize>,
}

impl Policy for Recorder {
    fn name(&self) -> &str {
        "recorder"
    }
    fn fault_claims(&self) -> bool {
        self.inner.fault_claims()
    }
    fn begin_episode(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32]) {
        if self.episode.len() <= e {
            self.episode.resize(e + 1, 0);
        }
        self.episode[e] = self.episodes;
        self.episodes += 1;
        self.inner.begin_episode(e, view, obs);
    }
    fn act(&mut self, e: usize, view: &EnvView<'_>, obs: &[f32], out: &mut [f32]) {
        let nu = obs.len() / OBS_DIM;
        let labels = self.inner.labels(e);
        for (j, o) in obs.chunks_exact(OBS_DIM).enumerate() {
            let o: [f32; OBS_DIM] = o.try_into().expect("OBS_DIM chunk");
            let label = labels.get(j).copied().unwrap_or(0);
            self.rows.push((o, label));
            self.seqs.push(self.episode[e] * nu + j);
        }
        self.inner.act(e, view, obs, out);
    }
}

/// Observations (with labels and sequences) of `episodes` episodes of the
/// float actor (a recurrent one carrying its state along each UAV's
/// episode, as it flies).
pub fn record_rollouts(
    sc: &Scenario,
    actor: &ActorF32,
    episodes: usize,
    seed: u64,
) -> Result<Recorded, TrainError> {
    let uses = actor.flags.group_embedding;
    let mut rec = Recorder {
        inner: LearnedPolicy::float("float".into(), actor.clone(), default_grouper(uses)),
        rows: Vec::new(),
        seqs: Vec::new(),
        episode: Vec::new(),
        episodes: 0,
    };
    evaluate(sc, &mut rec, episodes, seed, None).map_err(|e| TrainError::Config(e.to_string()))?;
    Ok(Recorded {
        rows: rec.rows,
        seqs: rec.seqs,
    })
}

/// Float-vs-int8 action error over `rec`: (max, mean) of `|Δ|` over both
/// action components; the heading's `σ¹` is compared on its circle
/// (`σ¹ = −1` and `σ¹ = 1` are both east: `min(|Δ|, 2 − |Δ|)`). A
/// recurrent policy is stepped along each sequence from the reset state,
/// the float actor and the blob each carrying their own state, so the
/// error includes whatever the int8 state drifts.
pub fn action_error(actor: &ActorF32, blob: &[u8], rec: &Recorded) -> (f64, f64) {
    let p = BlobPolicy::from_bytes(blob).expect("a blob just written");
    let mut s = Scratch::new();
    let mut states: std::collections::HashMap<usize, ([f32; GRU_HIDDEN], State)> =
        Default::default();
    let (mut max, mut sum, mut n) = (0.0f64, 0.0f64, 0usize);
    for ((o, g), seq) in rec.rows.iter().zip(&rec.seqs) {
        let (fs, qs) = states
            .entry(*seq)
            .or_insert_with(|| ([0.0; GRU_HIDDEN], State::new()));
        let a = actor.step(o, *g, fs).action;
        let b = p.step(o, *g, &mut s, qs);
        for k in 0..a.len() {
            let mut d = (a[k] - b[k]).abs() as f64;
            if k == 0 {
                d = d.min(2.0 - d);
            }
            max = max.max(d);
            sum += d;
            n += 1;
        }
    }
    (max, sum / n.max(1) as f64)
}

/// What [`export`] reads and writes.
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Run directory (its checkpoint is read).
    pub dir: PathBuf,
    /// Blob to write (default `dir/policy.blob`).
    pub out: Option<PathBuf>,
    /// Episodes of float-policy rollouts to calibrate on.
    pub calibration_episodes: u64,
    /// Held-out episodes on which the action error is measured.
    pub test_episodes: u64,
    /// Seed of the calibration episodes (the test episodes use seed + 1).
    pub seed: u64,
    /// Scenario to roll out on (default: the run's own,
    /// [`crate::run_dir::run_scenario`]).
    pub scenario: Option<Scenario>,
}

/// What [`export`] wrote and measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExportReport {
    /// The blob written.
    pub blob: String,
    /// Its size (bytes).
    pub bytes: usize,
    /// Weights and biases in it.
    pub parameters: usize,
    /// Multiply-accumulates of one inference.
    pub macs: usize,
    /// Agent observations calibrated on.
    pub calibration_rows: usize,
    /// Held-out agent observations the error is measured on.
    pub test_rows: usize,
    /// Largest float-vs-int8 action difference ([`action_error`]).
    pub action_abs_error_max: f64,
    /// Mean float-vs-int8 action difference.
    pub action_abs_error_mean: f64,
    /// The MLP input's calibrated absolute maximum.
    pub mlp_input_absmax: f32,
}

/// Quantises the actor of run `o.dir` into an int8 blob (calibrated on the
/// float policy's own rollouts), writes it atomically and measures the
/// action error on held-out rollouts.
pub fn export(o: &ExportOptions) -> Result<ExportReport, TrainError> {
    let ckpt = crate::run_dir::checkpoint_path(&o.dir);
    let (cfg, actor) = load_actor(&ckpt)?;
    let sc = match &o.scenario {
        Some(sc) => sc.clone(),
        None => crate::run_dir::run_scenario(&o.dir, &cfg)?,
    };
    let calib = record_rollouts(&sc, &actor, o.calibration_episodes as usize, o.seed)?;
    let blob = quantize_to_blob(&actor, &calib.rows).map_err(|e| TrainError::Io(e.to_string()))?;
    let out = o.out.clone().unwrap_or_else(|| o.dir.join("policy.blob"));
    write_atomic(&out, &blob).map_err(|e| TrainError::Io(format!("{}: {e}", out.display())))?;
    let test = record_rollouts(
        &sc,
        &actor,
        o.test_episodes as usize,
        o.seed.wrapping_add(1),
    )?;
    let (max, mean) = action_error(&actor, &blob, &test);
    let parsed = BlobPolicy::from_bytes(&blob).map_err(|e| TrainError::Io(e.to_string()))?;
    let info = parsed.info();
    Ok(ExportReport {
        blob: out.display().to_string(),
        bytes: blob.len(),
        parameters: info.parameters,
        macs: info.macs,
        calibration_rows: calib.rows.len(),
        test_rows: test.rows.len(),
        action_abs_error_max: max,
        action_abs_error_mean: mean,
        mlp_input_absmax: parsed.payload().in_scale * 127.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarmpilot_runtime::quant::random_actor;
    use swarmpilot_sim::grouping::{group_for_policy, GroupNumbering, Grouper, HeuristicGrouper};
    use swarmpilot_sim::VecEnv;

    /// Calibration rows carry the labels the policy flies: the heuristic
    /// shaped to the actor's trained groups and numbering, not the
    /// heuristic's own labels (which use more groups on 8×20).
    #[test]
    fn calibration_rows_carry_the_labels_the_policy_flies() {
        let sc = Scenario::load("8x20").unwrap();
        let mut actor = random_actor(3);
        actor.flags.group_embedding = true;
        actor.groups = 2;
        actor.numbering = GroupNumbering::Spatial.code();
        let rec = record_rollouts(&sc, &actor, 4, 77).unwrap();
        assert!(!rec.rows.is_empty());
        // The first row of each episode's first step is the swarm grouped
        // at its start: the same episodes, grouped by the one rule.
        let mut env = VecEnv::new(&sc, 4, 1).unwrap();
        env.reset(77);
        let mut wider = false;
        for e in 0..4 {
            let swarm = env.view(e).swarm();
            let want = group_for_policy(&mut HeuristicGrouper, &swarm, 2, GroupNumbering::Spatial);
            wider |= HeuristicGrouper.group(&swarm).n_groups() > 2;
            let first = rec.seqs.iter().position(|&s| s == e * sc.n_uavs).unwrap();
            let got: Vec<u8> = (0..sc.n_uavs)
                .map(|j| rec.rows[first + j].1 as u8)
                .collect();
            assert_eq!(got, want.labels(), "episode {e}");
        }
        assert!(wider, "the unshaped heuristic would have used more labels");
        assert!(rec.rows.iter().all(|&(_, l)| l < 2));
    }
}
