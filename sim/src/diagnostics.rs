//! Where an episode's inspection delay goes, measured from the states an
//! evaluation steps through, for any policy (planners and learned ones
//! alike), so that they can be compared term by term.
//!
//! A fault's delay splits into the time until it first comes **in view**
//! (within the observation radius of a UAV that still has energy) and the
//! time from then until its inspection completes. Motion is judged against
//! the state before each step: a UAV is **approaching** when its nearest
//! open fault is in view but outside the sensing range (it has something to
//! fly to and is not yet inspecting it), and its move over the step is
//! compared with the bearing to that fault.
//!
//! Feed every [`TraceEvent`] of an evaluation to [`Diagnostics::record`];
//! [`Diagnostics::finish`] gives one [`EpisodeDiagnostics`] per episode and
//! the heading error pooled over all episodes by the target's bearing.

use crate::baselines::TraceEvent;
use crate::env::EnvView;
use serde::Serialize;
use swarmpilot_runtime::Vec2;

/// Share of `v_max` at or above which a step counts as flown at full speed.
pub const FULL_SPEED_FRAC: f32 = 0.95;
/// Share of `v_max` below which a step counts as hovering.
pub const HOVER_FRAC: f32 = 0.05;
/// Sectors of the target's bearing in [`Diagnostics::finish`]'s pooled
/// heading error (45° each, the first centred on east, counter-clockwise).
pub const BEARING_SECTORS: usize = 8;

/// One episode's diagnostics. Shares are in `[0, 1]`; a share or mean with
/// nothing to count is NaN (serialised as `null`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EpisodeDiagnostics {
    /// Time until the first open fault was in view of any UAV (s); the
    /// episode length if none ever was.
    pub first_in_view_s: f32,
    /// Mean over faults of the time each first came in view (s); a fault
    /// never seen counts as the episode length (as in the delay).
    pub discovery_s: f32,
    /// Mean over inspected faults of the time from first in view to the
    /// completed inspection (s).
    pub view_to_inspected_s: f32,
    /// Share of UAV-steps with energy left and a fault still open that were
    /// flown at full speed (≥ [`FULL_SPEED_FRAC`]·`v_max`).
    pub full_speed_share: f32,
    /// The same share over approaching steps only.
    pub approach_full_speed_share: f32,
    /// Share of approaching steps spent hovering (< [`HOVER_FRAC`]·`v_max`).
    pub approach_hover_share: f32,
    /// Mean angle between an approaching UAV's move and the bearing to its
    /// nearest open fault (degrees), over approaching steps that moved.
    pub heading_error_deg: f32,
    /// Share of UAVs' entries into a cell of the sensing range's side that
    /// the team had already visited this episode (repeated visits).
    pub revisit_share: f32,
}

/// The heading error pooled over episodes, by the target's bearing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct HeadingByBearing {
    /// Mean angle (degrees) per sector of the bearing (0 = east, then every
    /// 45° counter-clockwise); NaN where no step was counted.
    pub mean_deg: [f32; BEARING_SECTORS],
    /// Approaching steps counted per sector.
    pub steps: [u32; BEARING_SECTORS],
}

/// Counters of one episode in progress.
#[derive(Clone, Debug, Default)]
struct Episode {
    /// State before the current step: UAV positions, activity, open faults.
    pos: Vec<Vec2>,
    active: Vec<bool>,
    open: Vec<bool>,
    /// Per fault: the time it first came in view.
    seen_s: Vec<Option<f32>>,
    /// Per fault: the time its inspection completed.
    done_s: Vec<Option<f32>>,
    /// Team-shared visited cells, row-major, and the grid's side.
    visited: Vec<bool>,
    cells: usize,
    cell_m: f32,
    episode_s: f32,
    busy_steps: u32,
    full_steps: u32,
    approach_steps: u32,
    approach_full: u32,
    approach_hover: u32,
    heading_sum_deg: f64,
    heading_n: u32,
    entries: u32,
    revisits: u32,
}

/// Accumulates [`EpisodeDiagnostics`] over an evaluation's trace events.
#[derive(Clone, Debug, Default)]
pub struct Diagnostics {
    episodes: Vec<Episode>,
    sector_sum_deg: [f64; BEARING_SECTORS],
    sector_n: [u32; BEARING_SECTORS],
}

impl Diagnostics {
    /// An empty accumulator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Takes one event of [`crate::baselines::evaluate`]'s trace.
    pub fn record(&mut self, ev: &TraceEvent<'_>) {
        match ev {
            TraceEvent::Start { episode, view, .. } => self.start(*episode, view),
            TraceEvent::Step { episode, view } => self.step(*episode, view),
        }
    }

    fn start(&mut self, e: usize, view: &EnvView<'_>) {
        if self.episodes.len() <= e {
            self.episodes.resize(e + 1, Episode::default());
        }
        let sc = view.scenario;
        let cell_m = sc.uav.sensing_range_m.max(1.0);
        let cells = ((sc.world.size_m / cell_m).ceil() as usize).clamp(1, 1024);
        let mut ep = Episode {
            pos: (0..sc.n_uavs).map(|j| view.uav_pos(j)).collect(),
            active: (0..sc.n_uavs).map(|j| view.uav_active(j)).collect(),
            open: (0..sc.n_faults).map(|i| !view.fault_done(i)).collect(),
            seen_s: vec![None; sc.n_faults],
            done_s: vec![None; sc.n_faults],
            visited: vec![false; cells * cells],
            cells,
            cell_m,
            episode_s: sc.episode_s(),
            ..Episode::default()
        };
        for j in 0..sc.n_uavs {
            let c = ep.cell(ep.pos[j]);
            ep.visited[c] = true;
        }
        ep.see(view, 0.0);
        self.episodes[e] = ep;
    }

    fn step(&mut self, e: usize, view: &EnvView<'_>) {
        let Some(ep) = self.episodes.get_mut(e) else {
            return;
        };
        if ep.pos.is_empty() {
            return;
        }
        let sc = view.scenario;
        let r = sc.observation_radius_m();
        let sensing = sc.uav.sensing_range_m;
        let v_max = sc.uav.v_max_mps;
        let dt = sc.world.dt_s;
        let any_open = ep.open.iter().any(|&o| o);
        for j in 0..sc.n_uavs {
            let before = ep.pos[j];
            let after = view.uav_pos(j);
            if ep.active[j] {
                let c = ep.cell(after);
                if c != ep.cell(before) {
                    ep.entries += 1;
                    if ep.visited[c] {
                        ep.revisits += 1;
                    }
                    ep.visited[c] = true;
                }
            }
            if !ep.active[j] || !any_open {
                continue;
            }
            let speed = view.uav_speed(j);
            ep.busy_steps += 1;
            if speed >= FULL_SPEED_FRAC * v_max {
                ep.full_steps += 1;
            }
            // The nearest open fault, before the step.
            let nearest = (0..ep.open.len())
                .filter(|&i| ep.open[i])
                .map(|i| {
                    let f = view.fault_pos(i);
                    ([f[0] - before[0], f[1] - before[1]], dist(before, f))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let Some((to, d)) = nearest else { continue };
            if d <= sensing || d > r {
                continue;
            }
            ep.approach_steps += 1;
            if speed >= FULL_SPEED_FRAC * v_max {
                ep.approach_full += 1;
            }
            if speed < HOVER_FRAC * v_max {
                ep.approach_hover += 1;
            }
            let mv = [after[0] - before[0], after[1] - before[1]];
            let len = mv[0].hypot(mv[1]);
            if len > HOVER_FRAC * v_max * dt {
                let cos = ((mv[0] * to[0] + mv[1] * to[1]) / (len * d)).clamp(-1.0, 1.0);
                let err = cos.acos().to_degrees() as f64;
                ep.heading_sum_deg += err;
                ep.heading_n += 1;
                let bearing = to[1].atan2(to[0]).to_degrees().rem_euclid(360.0);
                let sector = ((bearing + 22.5) / 45.0) as usize % BEARING_SECTORS;
                self.sector_sum_deg[sector] += err;
                self.sector_n[sector] += 1;
            }
        }
        let t = view.t as f32 * dt;
        for i in 0..ep.open.len() {
            if ep.done_s[i].is_none() {
                ep.done_s[i] = view.fault_done_time_s(i);
            }
        }
        ep.see(view, t);
        for j in 0..sc.n_uavs {
            ep.pos[j] = view.uav_pos(j);
            ep.active[j] = view.uav_active(j);
        }
        for i in 0..ep.open.len() {
            ep.open[i] = !view.fault_done(i);
        }
    }

    /// One record per episode started, in episode order, and the pooled
    /// heading error by bearing.
    pub fn finish(&self) -> (Vec<EpisodeDiagnostics>, HeadingByBearing) {
        let per = self.episodes.iter().map(Episode::summary).collect();
        let mut h = HeadingByBearing::default();
        for s in 0..BEARING_SECTORS {
            h.steps[s] = self.sector_n[s];
            h.mean_deg[s] = ratio_f64(self.sector_sum_deg[s], self.sector_n[s]);
        }
        (per, h)
    }
}

impl Episode {
    fn cell(&self, p: Vec2) -> usize {
        let ix = ((p[0] / self.cell_m).floor().max(0.0) as usize).min(self.cells - 1);
        let iy = ((p[1] / self.cell_m).floor().max(0.0) as usize).min(self.cells - 1);
        iy * self.cells + ix
    }

    /// Marks the open faults in view of an active UAV at time `t`.
    fn see(&mut self, view: &EnvView<'_>, t: f32) {
        let r = view.scenario.observation_radius_m();
        for i in 0..self.seen_s.len() {
            if self.seen_s[i].is_some() || view.fault_done(i) {
                continue;
            }
            let f = view.fault_pos(i);
            let in_view =
                (0..self.pos.len()).any(|j| view.uav_active(j) && dist(view.uav_pos(j), f) <= r);
            if in_view {
                self.seen_s[i] = Some(t);
            }
        }
    }

    fn summary(&self) -> EpisodeDiagnostics {
        let n = self.seen_s.len().max(1) as f32;
        let discovery: f32 = self
            .seen_s
            .iter()
            .map(|s| s.unwrap_or(self.episode_s))
            .sum::<f32>()
            / n;
        let first = self
            .seen_s
            .iter()
            .flatten()
            .copied()
            .fold(f32::INFINITY, f32::min);
        let lags: Vec<f32> = self
            .seen_s
            .iter()
            .zip(&self.done_s)
            .filter_map(|(s, d)| d.map(|d| d - s.unwrap_or(d)))
            .collect();
        EpisodeDiagnostics {
            first_in_view_s: if first.is_finite() {
                first
            } else {
                self.episode_s
            },
            discovery_s: discovery,
            view_to_inspected_s: if lags.is_empty() {
                f32::NAN
            } else {
                lags.iter().sum::<f32>() / lags.len() as f32
            },
            full_speed_share: ratio(self.full_steps, self.busy_steps),
            approach_full_speed_share: ratio(self.approach_full, self.approach_steps),
            approach_hover_share: ratio(self.approach_hover, self.approach_steps),
            heading_error_deg: ratio_f64(self.heading_sum_deg, self.heading_n),
            revisit_share: ratio(self.revisits, self.entries),
        }
    }
}

fn dist(a: Vec2, b: Vec2) -> f32 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn ratio(k: u32, n: u32) -> f32 {
    if n == 0 {
        f32::NAN
    } else {
        k as f32 / n as f32
    }
}

fn ratio_f64(sum: f64, n: u32) -> f32 {
    if n == 0 {
        f32::NAN
    } else {
        (sum / n as f64) as f32
    }
}

/// A diagnostic's name and how to read it off an episode's record.
pub type Column = (&'static str, fn(&EpisodeDiagnostics) -> f32);

/// The names of [`EpisodeDiagnostics`]' fields and how to read each, in
/// declaration order (for tables and JSON).
pub const COLUMNS: [Column; 8] = [
    ("first_in_view_s", |d| d.first_in_view_s),
    ("discovery_s", |d| d.discovery_s),
    ("view_to_inspected_s", |d| d.view_to_inspected_s),
    ("full_speed_share", |d| d.full_speed_share),
    ("approach_full_speed_share", |d| d.approach_full_speed_share),
    ("approach_hover_share", |d| d.approach_hover_share),
    ("heading_error_deg", |d| d.heading_error_deg),
    ("revisit_share", |d| d.revisit_share),
];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baselines::{evaluate, GreedyPolicy, Policy};
    use crate::Scenario;

    /// Holds every UAV still.
    struct Hover;
    impl Policy for Hover {
        fn name(&self) -> &str {
            "hover"
        }
        fn act(&mut self, _e: usize, _v: &EnvView<'_>, _o: &[f32], out: &mut [f32]) {
            // σ² = 0: zero speed (the heading does not matter).
            out.fill(0.0);
        }
    }

    fn diagnose(policy: &mut dyn Policy, episodes: usize) -> (Vec<EpisodeDiagnostics>, Scenario) {
        let sc = Scenario::load("3x8").unwrap();
        let mut d = Diagnostics::new();
        let mut hook = |ev: TraceEvent<'_>| d.record(&ev);
        let ev = evaluate(&sc, policy, episodes, 7, Some(&mut hook)).unwrap();
        let (per, _) = d.finish();
        assert_eq!(per.len(), ev.episodes.len());
        (per, sc)
    }

    #[test]
    fn the_greedy_planner_flies_straight_at_full_speed() {
        let (per, _) = diagnose(&mut GreedyPolicy::new(), 20);
        let mean = |f: fn(&EpisodeDiagnostics) -> f32| {
            per.iter().map(f).filter(|x| x.is_finite()).sum::<f32>() / per.len() as f32
        };
        assert!(mean(|d| d.approach_full_speed_share) > 0.8, "{per:?}");
        assert!(mean(|d| d.heading_error_deg) < 20.0, "{per:?}");
        assert!(mean(|d| d.approach_hover_share) < 0.05, "{per:?}");
        for d in &per {
            assert!(d.first_in_view_s <= d.discovery_s);
            assert!(d.view_to_inspected_s >= 0.0);
        }
    }

    #[test]
    fn a_hovering_swarm_discovers_only_what_it_starts_near() {
        let (per, sc) = diagnose(&mut Hover, 10);
        for d in &per {
            assert_eq!(d.full_speed_share, 0.0);
            assert!(d.revisit_share.is_nan(), "no cell is ever entered");
            // Nothing moves, so what is not in view at the start never is.
            assert!(d.discovery_s <= sc.episode_s());
            assert!(d.first_in_view_s == 0.0 || d.first_in_view_s == sc.episode_s());
            if d.approach_hover_share.is_finite() {
                assert_eq!(d.approach_hover_share, 1.0);
            }
        }
    }
}
