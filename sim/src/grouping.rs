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

use crate::env::EnvView;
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

/// A valid partition of the swarm: `labels[j]` is UAV `j`'s group, groups
/// are numbered `0..n_groups` in order of their lowest UAV id.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Grouping {
    labels: Vec<u8>,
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
        let mut map: Vec<(usize, u8)> = Vec::new();
        let labels = raw
            .iter()
            .map(|&r| match map.iter().find(|(k, _)| *k == r) {
                Some(&(_, v)) => v,
                None => {
                    let v = map.len() as u8;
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

    /// UAV `j`'s group.
    pub fn label(&self, j: usize) -> usize {
        self.labels[j] as usize
    }

    /// All labels, by UAV.
    pub fn labels(&self) -> &[u8] {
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
    /// Groups the swarm of one env at an episode reset (Algorithm 1).
    fn group(&mut self, view: &EnvView<'_>) -> Grouping;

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

    /// The grouping of UAVs at `uavs` given the open faults.
    pub fn group_points(uavs: &[Vec2], open_faults: &[Vec2]) -> Grouping {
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
        let k = G_MAX.min(n.div_ceil(2)).max(1);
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
        for _ in 0..Self::ITERATIONS {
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
}

/// Every UAV in one group: the `--no-llm-groups` ablation and plain MAPPO.
#[derive(Clone, Copy, Debug, Default)]
pub struct OneGroup;

impl Grouper for OneGroup {
    fn group(&mut self, view: &EnvView<'_>) -> Grouping {
        Grouping::single(view.scenario.n_uavs)
    }

    fn last_outcome(&self) -> GroupingOutcome {
        GroupingOutcome {
            source: GroupingSource::Single,
            error: None,
        }
    }
}

impl Grouper for HeuristicGrouper {
    fn group(&mut self, view: &EnvView<'_>) -> Grouping {
        let sc = view.scenario;
        let uavs: Vec<Vec2> = (0..sc.n_uavs).map(|j| view.uav_pos(j)).collect();
        let open: Vec<Vec2> = (0..sc.n_faults)
            .filter(|&i| !view.fault_done(i))
            .map(|i| view.fault_pos(i))
            .collect();
        Self::group_points(&uavs, &open)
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
                let a = HeuristicGrouper.group(&env.view(e));
                let b = HeuristicGrouper.group(&env.view(e));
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
}
