//! Group labels for the swarm (§IV-C): the partition of UAVs into at most
//! [`G_MAX`] groups that the actor's embedding table and the group-aware
//! critic read.
//!
//! [`HeuristicGrouper`] is the deterministic fallback of the LLM grouper and
//! the default when no LLM endpoint is configured: spatial clustering of the
//! UAVs together with the faults nearest to them. It lives here, not in the
//! trainer, so that the MAVLink bridge on a companion computer uses the very
//! same grouping. [`Grouping::from_groups`] validates any proposed partition
//! (an LLM reply, a file) with the same rules.

use crate::swarm::Swarm;
pub use swarmpilot_runtime::actor::GroupLabel;
use swarmpilot_runtime::actor::G_MAX;
use swarmpilot_runtime::geom::dist2;
use swarmpilot_runtime::Vec2;

/// Why a proposed grouping is not a valid partition.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum GroupingError {
    /// A UAV id is not in `0..n_uavs`.
    #[error("UAV id {id} is out of range (the swarm has {n_uavs} UAVs, ids 0..{n_uavs})")]
    IdOutOfRange {
        /// The offending id.
        id: usize,
        /// Swarm size.
        n_uavs: usize,
    },
    /// A UAV appears in two groups (or twice in one).
    #[error("UAV {0} appears more than once")]
    Repeated(usize),
    /// A UAV appears in no group.
    #[error("UAV {0} is in no group")]
    Missing(usize),
    /// A group has no UAV.
    #[error("group {0} is empty")]
    EmptyGroup(usize),
    /// More groups than the embedding table has rows.
    #[error("{found} groups, at most {max} allowed")]
    TooManyGroups {
        /// Groups proposed.
        found: usize,
        /// [`G_MAX`].
        max: usize,
    },
}

/// How the groups of a partition are numbered: what label `k` means.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum GroupNumbering {
    /// By first appearance: label 0 is the group of UAV 0, label 1 the
    /// group of the lowest UAV id not in group 0, … UAV ids are arbitrary
    /// in every episode, so a label means nothing across episodes.
    #[default]
    FirstAppearance,
    /// The canonical spatial order: groups sorted by the angle of their
    /// centroid around the area's centre, counter-clockwise from east
    /// (ties: the lower first UAV id). Label `k` then means the same part
    /// of the area in every episode (a "semantically consistent" label).
    Spatial,
}

impl GroupNumbering {
    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            GroupNumbering::FirstAppearance => "first-appearance",
            GroupNumbering::Spatial => "spatial",
        }
    }

    /// The code a policy blob records (`Trailer::numbering`).
    pub fn code(self) -> u8 {
        match self {
            GroupNumbering::FirstAppearance => 0,
            GroupNumbering::Spatial => 1,
        }
    }

    /// The inverse of [`GroupNumbering::code`] (unknown codes: `None`).
    pub fn from_code(c: u8) -> Option<Self> {
        match c {
            0 => Some(GroupNumbering::FirstAppearance),
            1 => Some(GroupNumbering::Spatial),
            _ => None,
        }
    }
}

/// A valid partition of the swarm: `labels[j]` is UAV `j`'s group, groups
/// are numbered `0..n_groups` in order of their lowest UAV id (or, after
/// [`Grouping::numbered`], in the canonical spatial order).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grouping {
    labels: Vec<GroupLabel>,
    n_groups: usize,
}

impl Grouping {
    /// Everyone in one group (the `--no-llm-groups` ablation).
    pub fn single(n_uavs: usize) -> Self {
        Grouping {
            labels: vec![0; n_uavs],
            n_groups: usize::from(n_uavs > 0),
        }
    }

    /// Validates a partition given as lists of UAV ids: every UAV in
    /// exactly one group, no empty group, at most [`G_MAX`] groups, ids in
    /// range. Groups are renumbered by their lowest id.
    pub fn from_groups(groups: &[Vec<usize>], n_uavs: usize) -> Result<Self, GroupingError> {
        if groups.len() > G_MAX {
            return Err(GroupingError::TooManyGroups {
                found: groups.len(),
                max: G_MAX,
            });
        }
        let mut label = vec![usize::MAX; n_uavs];
        for (g, members) in groups.iter().enumerate() {
            if members.is_empty() {
                return Err(GroupingError::EmptyGroup(g));
            }
            for &id in members {
                if id >= n_uavs {
                    return Err(GroupingError::IdOutOfRange { id, n_uavs });
                }
                if label[id] != usize::MAX {
                    return Err(GroupingError::Repeated(id));
                }
                label[id] = g;
            }
        }
        if let Some(j) = label.iter().position(|&l| l == usize::MAX) {
            return Err(GroupingError::Missing(j));
        }
        Ok(Self::canonical(&label))
    }

    /// Renumbers arbitrary labels by first appearance.
    fn canonical(raw: &[usize]) -> Self {
        let mut map: Vec<(usize, GroupLabel)> = Vec::new();
        let labels = raw
            .iter()
            .map(|&r| match map.iter().find(|(k, _)| *k == r) {
                Some(&(_, v)) => v,
                None => {
                    let v = map.len() as GroupLabel;
                    map.push((r, v));
                    v
                }
            })
            .collect();
        Grouping {
            labels,
            n_groups: map.len(),
        }
    }

    /// At most `max_groups` groups (`≥ 1`): groups numbered `max_groups`
    /// and above (in the current numbering) join group `max_groups − 1`.
    /// Groupers that can do better ([`Grouper::group_into`]) cluster into
    /// that many groups directly.
    pub fn capped(&self, max_groups: usize) -> Grouping {
        let k = max_groups.max(1);
        if self.n_groups <= k {
            return self.clone();
        }
        let raw: Vec<usize> = self
            .labels
            .iter()
            .map(|&l| (l as usize).min(k - 1))
            .collect();
        Self::canonical(&raw)
    }

    /// The same partition numbered by `numbering`, for UAVs at `uavs` in
    /// an area whose centre is `centre`.
    pub fn numbered(&self, numbering: GroupNumbering, uavs: &[Vec2], centre: Vec2) -> Grouping {
        match numbering {
            GroupNumbering::FirstAppearance => {
                Self::canonical(&self.labels.iter().map(|&l| l as usize).collect::<Vec<_>>())
            }
            GroupNumbering::Spatial => {
                let tau = 2.0 * core::f32::consts::PI;
                let mut keys: Vec<(f32, usize, usize)> = self
                    .groups()
                    .iter()
                    .enumerate()
                    .map(|(g, members)| {
                        let m = members.len().max(1) as f32;
                        let cx = members.iter().map(|&j| uavs[j][0]).sum::<f32>() / m;
                        let cy = members.iter().map(|&j| uavs[j][1]).sum::<f32>() / m;
                        let a = libm::atan2f(cy - centre[1], cx - centre[0]).rem_euclid(tau);
                        (a, members.first().copied().unwrap_or(usize::MAX), g)
                    })
                    .collect();
                keys.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let mut new_of: Vec<GroupLabel> = vec![0; self.n_groups];
                for (new, &(_, _, old)) in keys.iter().enumerate() {
                    new_of[old] = new as GroupLabel;
                }
                Grouping {
                    labels: self.labels.iter().map(|&l| new_of[l as usize]).collect(),
                    n_groups: self.n_groups,
                }
            }
        }
    }

    /// UAV `j`'s group.
    pub fn label(&self, j: usize) -> GroupLabel {
        self.labels[j]
    }

    /// All labels, by UAV.
    pub fn labels(&self) -> &[GroupLabel] {
        &self.labels
    }

    /// Number of (non-empty) groups.
    pub fn n_groups(&self) -> usize {
        self.n_groups
    }

    /// The groups as lists of UAV ids (the LLM reply's shape).
    pub fn groups(&self) -> Vec<Vec<usize>> {
        let mut g = vec![Vec::new(); self.n_groups];
        for (j, &l) in self.labels.iter().enumerate() {
            g[l as usize].push(j);
        }
        g
    }
}

/// Where a grouping came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum GroupingSource {
    /// The heuristic grouper, by choice.
    Heuristic,
    /// The oracle grouper (the study's upper reference).
    Oracle,
    /// The anti grouper (the study's control).
    Anti,
    /// Everyone in one group, by choice (`--no-llm-groups`, MAPPO).
    Single,
    /// A valid LLM reply to the first request.
    Llm,
    /// A valid LLM reply after one retry with the validation error.
    LlmRetry,
    /// The cache of earlier LLM groupings of the same rounded state.
    Cache,
    /// The LLM failed; the heuristic grouping was used.
    Fallback,
}

impl GroupingSource {
    /// The name used in metrics and JSON (`llm-retry`, …).
    pub fn name(self) -> &'static str {
        match self {
            GroupingSource::Heuristic => "heuristic",
            GroupingSource::Oracle => "oracle",
            GroupingSource::Anti => "anti",
            GroupingSource::Single => "single",
            GroupingSource::Llm => "llm",
            GroupingSource::LlmRetry => "llm-retry",
            GroupingSource::Cache => "cache",
            GroupingSource::Fallback => "fallback",
        }
    }
}

/// How the last grouping was obtained.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GroupingOutcome {
    /// Its source.
    pub source: GroupingSource,
    /// What went wrong on the way (the fallback's reason, or the error of
    /// the first reply when a retry succeeded).
    pub error: Option<String>,
}

/// Where a grouping comes from.
pub trait Grouper {
    /// Groups a swarm: at an episode reset (Algorithm 1) or a mission start.
    fn group(&mut self, swarm: &Swarm) -> Grouping;

    /// Groups into at most `max_groups` groups (a policy's trained number
    /// of labels). The default caps [`Grouper::group`]'s partition
    /// ([`Grouping::capped`]); clustering groupers cluster into that many.
    fn group_into(&mut self, swarm: &Swarm, max_groups: usize) -> Grouping {
        self.group(swarm).capped(max_groups)
    }

    /// How the last [`Grouper::group`] call got its grouping.
    fn last_outcome(&self) -> GroupingOutcome {
        GroupingOutcome {
            source: GroupingSource::Heuristic,
            error: None,
        }
    }
}

/// Deterministic spatial grouping: each UAV is placed at the midpoint of
/// its own position and the centroid of its [`HeuristicGrouper::NEAREST_FAULTS`]
/// nearest uninspected faults (where it is headed), and these points are
/// clustered by k-means with `k = min(G_MAX, ⌈N_u / 2⌉)`, farthest-point
/// seeding from UAV 0 and a fixed number of iterations; ties go to the
/// lower index, empty clusters disappear.
#[derive(Clone, Copy, Debug, Default)]
pub struct HeuristicGrouper;

impl HeuristicGrouper {
    /// Faults that pull a UAV's clustering point.
    pub const NEAREST_FAULTS: usize = 2;
    /// k-means iterations.
    pub const ITERATIONS: usize = 10;

    /// The number of groups of its default rule for `n` UAVs:
    /// `min(G_MAX, ⌈n / 2⌉)` (at least 1).
    pub fn default_groups(n: usize) -> usize {
        G_MAX.min(n.div_ceil(2)).max(1)
    }

    /// The grouping of UAVs at `uavs` given the open faults, with the
    /// default number of groups.
    pub fn group_points(uavs: &[Vec2], open_faults: &[Vec2]) -> Grouping {
        Self::group_points_into(uavs, open_faults, Self::default_groups(uavs.len()))
    }

    /// The grouping of UAVs at `uavs` given the open faults, into at most
    /// `k` groups (`1..=G_MAX`; fewer when there are fewer UAVs or a
    /// cluster empties).
    pub fn group_points_into(uavs: &[Vec2], open_faults: &[Vec2], k: usize) -> Grouping {
        let n = uavs.len();
        if n == 0 {
            return Grouping::single(0);
        }
        let points: Vec<Vec2> = uavs
            .iter()
            .map(|&p| {
                let mut near: Vec<(f32, usize)> = open_faults
                    .iter()
                    .enumerate()
                    .map(|(i, &f)| (dist2(p, f), i))
                    .collect();
                near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let k = near.len().min(Self::NEAREST_FAULTS);
                if k == 0 {
                    return p;
                }
                let (mut cx, mut cy) = (0.0, 0.0);
                for &(_, i) in &near[..k] {
                    cx += open_faults[i][0];
                    cy += open_faults[i][1];
                }
                [0.5 * (p[0] + cx / k as f32), 0.5 * (p[1] + cy / k as f32)]
            })
            .collect();
        kmeans(&points, k)
    }
}

/// k-means of `points` into at most `k` clusters (`1..=G_MAX`, at most
/// one per point): farthest-point seeding from point 0, then
/// [`HeuristicGrouper::ITERATIONS`] rounds; ties go to the lower index,
/// empty clusters disappear. Deterministic.
pub fn kmeans(points: &[Vec2], k: usize) -> Grouping {
    let n = points.len();
    if n == 0 {
        return Grouping::single(0);
    }
    let k = k.clamp(1, G_MAX).min(n);
    // Farthest-point seeding from point 0.
    let mut centres = vec![points[0]];
    while centres.len() < k {
        let far = (0..n)
            .max_by(|&a, &b| {
                let da = centres
                    .iter()
                    .map(|c| dist2(points[a], *c))
                    .fold(f32::INFINITY, f32::min);
                let db = centres
                    .iter()
                    .map(|c| dist2(points[b], *c))
                    .fold(f32::INFINITY, f32::min);
                da.total_cmp(&db).then(b.cmp(&a))
            })
            .unwrap_or(0);
        centres.push(points[far]);
    }
    let mut label = vec![0usize; n];
    for _ in 0..HeuristicGrouper::ITERATIONS {
        for (j, p) in points.iter().enumerate() {
            label[j] = (0..centres.len())
                .min_by(|&a, &b| {
                    dist2(*p, centres[a])
                        .total_cmp(&dist2(*p, centres[b]))
                        .then(a.cmp(&b))
                })
                .unwrap_or(0);
        }
        for (c, centre) in centres.iter_mut().enumerate() {
            let members: Vec<&Vec2> = points
                .iter()
                .zip(&label)
                .filter(|(_, &l)| l == c)
                .map(|(p, _)| p)
                .collect();
            if !members.is_empty() {
                let m = members.len() as f32;
                *centre = [
                    members.iter().map(|p| p[0]).sum::<f32>() / m,
                    members.iter().map(|p| p[1]).sum::<f32>() / m,
                ];
            }
        }
    }
    Grouping::canonical(&label)
}

/// The grouping a perfect grouper could give (the study's upper
/// reference): the faults are assigned as a full-information planner
/// would, and UAVs whose assigned faults lie together share a group.
///
/// Assignment by list scheduling on straight-line flight at `v_max`: the
/// (UAV, open fault) pair that would finish soonest (the UAV's time so far
/// plus the flight from its last fault) is committed, until every fault is
/// assigned. Each UAV is then placed at the centroid of its faults (its
/// own position if it got none) and these points are clustered by
/// [`kmeans`].
#[derive(Clone, Copy, Debug, Default)]
pub struct OracleGrouper;

impl OracleGrouper {
    /// Each UAV's point: the centroid of the faults the list schedule gives
    /// it.
    pub fn assignment_points(uavs: &[Vec2], open_faults: &[Vec2]) -> Vec<Vec2> {
        let n = uavs.len();
        let mut at: Vec<Vec2> = uavs.to_vec();
        let mut time = vec![0.0f32; n];
        let mut sum = vec![[0.0f32; 2]; n];
        let mut count = vec![0usize; n];
        let mut open: Vec<bool> = vec![true; open_faults.len()];
        for _ in 0..open_faults.len() {
            let mut best: Option<(f32, usize, usize)> = None;
            for j in 0..n {
                for (i, f) in open_faults.iter().enumerate() {
                    if !open[i] {
                        continue;
                    }
                    let t = time[j] + dist2(at[j], *f).sqrt();
                    if best.is_none_or(|b| t < b.0) {
                        best = Some((t, j, i));
                    }
                }
            }
            let Some((t, j, i)) = best else { break };
            open[i] = false;
            time[j] = t;
            at[j] = open_faults[i];
            sum[j][0] += open_faults[i][0];
            sum[j][1] += open_faults[i][1];
            count[j] += 1;
        }
        (0..n)
            .map(|j| {
                if count[j] == 0 {
                    uavs[j]
                } else {
                    [sum[j][0] / count[j] as f32, sum[j][1] / count[j] as f32]
                }
            })
            .collect()
    }
}

impl Grouper for OracleGrouper {
    fn group(&mut self, swarm: &Swarm) -> Grouping {
        self.group_into(swarm, HeuristicGrouper::default_groups(swarm.n_uavs()))
    }

    fn group_into(&mut self, swarm: &Swarm, max_groups: usize) -> Grouping {
        let (uavs, open) = (swarm.positions(), &swarm.open_faults);
        kmeans(&Self::assignment_points(&uavs, open), max_groups)
    }

    fn last_outcome(&self) -> GroupingOutcome {
        GroupingOutcome {
            source: GroupingSource::Oracle,
            error: None,
        }
    }
}

/// A control grouping that puts nearby UAVs in different groups: the
/// UAVs are ordered by their heuristic cluster and, within it, by UAV id,
/// and dealt round-robin into the groups, so the members of one heuristic
/// cluster (UAVs heading for the same faults) land in different groups.
#[derive(Clone, Copy, Debug, Default)]
pub struct AntiGrouper;

impl Grouper for AntiGrouper {
    fn group(&mut self, swarm: &Swarm) -> Grouping {
        self.group_into(swarm, HeuristicGrouper::default_groups(swarm.n_uavs()))
    }

    fn group_into(&mut self, swarm: &Swarm, max_groups: usize) -> Grouping {
        let (uavs, open) = (swarm.positions(), &swarm.open_faults);
        let h = HeuristicGrouper::group_points_into(&uavs, open, max_groups);
        let k = max_groups.clamp(1, G_MAX).min(uavs.len().max(1));
        let mut order: Vec<usize> = (0..uavs.len()).collect();
        order.sort_by_key(|&j| (h.label(j), j));
        let mut raw = vec![0usize; uavs.len()];
        for (pos, &j) in order.iter().enumerate() {
            raw[j] = pos % k;
        }
        Grouping::canonical(&raw)
    }

    fn last_outcome(&self) -> GroupingOutcome {
        GroupingOutcome {
            source: GroupingSource::Anti,
            error: None,
        }
    }
}

/// Every UAV in one group: the `--no-llm-groups` ablation and plain MAPPO.
#[derive(Clone, Copy, Debug, Default)]
pub struct OneGroup;

impl Grouper for OneGroup {
    fn group(&mut self, swarm: &Swarm) -> Grouping {
        Grouping::single(swarm.n_uavs())
    }

    fn last_outcome(&self) -> GroupingOutcome {
        GroupingOutcome {
            source: GroupingSource::Single,
            error: None,
        }
    }
}

impl Grouper for HeuristicGrouper {
    fn group(&mut self, swarm: &Swarm) -> Grouping {
        self.group_into(swarm, Self::default_groups(swarm.n_uavs()))
    }

    fn group_into(&mut self, swarm: &Swarm, max_groups: usize) -> Grouping {
        let (uavs, open) = (swarm.positions(), &swarm.open_faults);
        Self::group_points_into(&uavs, open, max_groups)
    }
}

/// The grouping a policy trained on `max_groups` labels numbered by
/// `numbering` reads: `inner`'s partition of `swarm` into at most
/// `max_groups` groups, numbered as in training. This is the one grouping
/// rule: [`Shaped`] (training, evaluation, export) and the MAVLink bridge
/// both call it.
pub fn group_for_policy(
    inner: &mut dyn Grouper,
    swarm: &Swarm,
    max_groups: usize,
    numbering: GroupNumbering,
) -> Grouping {
    inner
        .group_into(swarm, max_groups)
        .numbered(numbering, &swarm.positions(), swarm.centre())
}

/// A grouper shaped for one policy: at most `max_groups` groups (the
/// policy's trained number), numbered by `numbering` (as in its training),
/// through [`group_for_policy`].
pub struct Shaped {
    /// The grouper that proposes the partition.
    pub inner: Box<dyn Grouper>,
    /// Most groups the policy reads.
    pub max_groups: usize,
    /// How labels are numbered.
    pub numbering: GroupNumbering,
}

impl Shaped {
    /// `inner` shaped for a policy trained on `max_groups` labels numbered
    /// by `numbering`: a swarm is never grouped into labels the policy did
    /// not train on, and they are numbered as in its training.
    pub fn boxed(
        inner: Box<dyn Grouper>,
        max_groups: usize,
        numbering: GroupNumbering,
    ) -> Box<dyn Grouper> {
        Box::new(Shaped {
            inner,
            max_groups,
            numbering,
        })
    }
}

impl Grouper for Shaped {
    fn group(&mut self, swarm: &Swarm) -> Grouping {
        self.group_into(swarm, self.max_groups)
    }

    fn group_into(&mut self, swarm: &Swarm, max_groups: usize) -> Grouping {
        group_for_policy(
            self.inner.as_mut(),
            swarm,
            max_groups.min(self.max_groups),
            self.numbering,
        )
    }

    fn last_outcome(&self) -> GroupingOutcome {
        self.inner.last_outcome()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Scenario, VecEnv};

    #[test]
    fn validation_names_each_problem() {
        assert_eq!(
            Grouping::from_groups(&[vec![0, 1], vec![2]], 3)
                .unwrap()
                .labels(),
            &[0, 0, 1]
        );
        assert_eq!(
            Grouping::from_groups(&[vec![2], vec![0, 1]], 3)
                .unwrap()
                .labels(),
            &[0, 0, 1],
            "renumbered by lowest id"
        );
        assert_eq!(
            Grouping::from_groups(&[vec![0, 3]], 3),
            Err(GroupingError::IdOutOfRange { id: 3, n_uavs: 3 })
        );
        assert_eq!(
            Grouping::from_groups(&[vec![0, 1], vec![1, 2]], 3),
            Err(GroupingError::Repeated(1))
        );
        assert_eq!(
            Grouping::from_groups(&[vec![0, 1]], 3),
            Err(GroupingError::Missing(2))
        );
        assert_eq!(
            Grouping::from_groups(&[vec![0, 1, 2], vec![]], 3),
            Err(GroupingError::EmptyGroup(1))
        );
        let five: Vec<Vec<usize>> = (0..5).map(|i| vec![i]).collect();
        assert_eq!(
            Grouping::from_groups(&five, 5),
            Err(GroupingError::TooManyGroups {
                found: 5,
                max: G_MAX
            })
        );
    }

    #[test]
    fn far_apart_clusters_get_different_groups() {
        let uavs = [[5.0, 5.0], [8.0, 6.0], [95.0, 95.0], [92.0, 90.0]];
        let faults = [[10.0, 10.0], [90.0, 92.0]];
        let g = HeuristicGrouper::group_points(&uavs, &faults);
        assert_eq!(g.n_groups(), 2);
        assert_eq!(g.label(0), g.label(1));
        assert_eq!(g.label(2), g.label(3));
        assert_ne!(g.label(0), g.label(2));
    }

    #[test]
    fn every_scenario_gets_a_valid_deterministic_partition() {
        for name in ["3x8", "5x12", "8x20", "16x40"] {
            let sc = Scenario::load(name).unwrap();
            let mut env = VecEnv::new(&sc, 8, 1).unwrap();
            env.reset(3);
            for e in 0..8 {
                let a = HeuristicGrouper.group(&env.view(e).swarm());
                let b = HeuristicGrouper.group(&env.view(e).swarm());
                assert_eq!(a, b);
                assert!(a.n_groups() >= 1 && a.n_groups() <= G_MAX);
                let again = Grouping::from_groups(&a.groups(), sc.n_uavs).unwrap();
                assert_eq!(again, a, "{name}: the groups round-trip through validation");
            }
        }
        assert_eq!(HeuristicGrouper::group_points(&[], &[]).n_groups(), 0);
        assert_eq!(
            HeuristicGrouper::group_points(&[[1.0, 1.0]], &[]).labels(),
            &[0]
        );
    }

    #[test]
    fn spatial_numbering_follows_the_angle_around_the_centre() {
        // Group {0} north-west, {1, 2} east, {3} south: counter-clockwise
        // from east the order is east (0°), north-west (135°), south (270°).
        let uavs = [[10.0, 90.0], [95.0, 50.0], [90.0, 52.0], [50.0, 5.0]];
        let g = Grouping::from_groups(&[vec![0], vec![1, 2], vec![3]], 4).unwrap();
        assert_eq!(g.labels(), &[0, 1, 1, 2]);
        let s = g.numbered(GroupNumbering::Spatial, &uavs, [50.0, 50.0]);
        assert_eq!(s.labels(), &[1, 0, 0, 2]);
        assert_eq!(s.n_groups(), 3);
        // The same swarm with the UAV ids permuted gets the same labels
        // per place: the meaning no longer depends on the ids.
        let perm = [[50.0, 5.0], [90.0, 52.0], [10.0, 90.0], [95.0, 50.0]];
        let gp = Grouping::from_groups(&[vec![0], vec![1, 3], vec![2]], 4).unwrap();
        let sp = gp.numbered(GroupNumbering::Spatial, &perm, [50.0, 50.0]);
        assert_eq!(sp.labels(), &[2, 0, 1, 0]);
        assert_eq!(
            s.numbered(GroupNumbering::FirstAppearance, &uavs, [50.0, 50.0]),
            g
        );
    }

    #[test]
    fn capping_and_clustering_into_fewer_groups() {
        let g = Grouping::from_groups(&[vec![0], vec![1], vec![2], vec![3]], 4).unwrap();
        let c = g.capped(2);
        assert_eq!((c.labels(), c.n_groups()), (&[0u8, 1, 1, 1][..], 2));
        assert_eq!(g.capped(9), g);
        let sc = Scenario::load("8x20").unwrap();
        let mut env = VecEnv::new(&sc, 4, 1).unwrap();
        env.reset(5);
        for e in 0..4 {
            let v = env.view(e).swarm();
            assert_eq!(HeuristicGrouper.group(&v).n_groups(), 4);
            for k in 1..=G_MAX {
                for g in [
                    HeuristicGrouper.group_into(&v, k),
                    OracleGrouper.group_into(&v, k),
                    AntiGrouper.group_into(&v, k),
                ] {
                    assert!(g.n_groups() <= k && g.n_groups() >= 1, "{k}: {g:?}");
                    assert_eq!(Grouping::from_groups(&g.groups(), 8).unwrap(), g);
                }
            }
            let mut shaped = Shaped {
                inner: Box::new(HeuristicGrouper),
                max_groups: 3,
                numbering: GroupNumbering::Spatial,
            };
            assert!(shaped.group(&v).n_groups() <= 3);
        }
    }

    #[test]
    fn anti_splits_what_the_heuristic_joins_and_oracle_follows_the_faults() {
        // Two UAVs side by side in the south-west, two in the north-east,
        // faults near each pair.
        let uavs = [[5.0, 5.0], [7.0, 6.0], [95.0, 95.0], [93.0, 94.0]];
        let faults = [[10.0, 10.0], [12.0, 8.0], [90.0, 92.0], [88.0, 90.0]];
        let h = HeuristicGrouper::group_points_into(&uavs, &faults, 2);
        assert_eq!(h.labels(), &[0, 0, 1, 1]);
        let o = kmeans(&OracleGrouper::assignment_points(&uavs, &faults), 2);
        assert_eq!(o.label(0) == o.label(1), o.label(2) == o.label(3));
        assert_ne!(o.label(0), o.label(2));
        // Anti on the same state: every heuristic pair is split.
        let mut env = VecEnv::new(&Scenario::load("5x12").unwrap(), 4, 1).unwrap();
        env.reset(2);
        for e in 0..4 {
            let v = env.view(e).swarm();
            let h = HeuristicGrouper.group_into(&v, 3);
            let a = AntiGrouper.group_into(&v, 3);
            for x in 0..5 {
                for y in x + 1..5 {
                    if h.label(x) == h.label(y) {
                        // Round-robin: two members of one cluster share a
                        // group only when the cluster is larger than k.
                        let size = h.labels().iter().filter(|&&l| l == h.label(x)).count();
                        assert!(size > 3 || a.label(x) != a.label(y), "{h:?} {a:?}");
                    }
                }
            }
        }
    }
}
