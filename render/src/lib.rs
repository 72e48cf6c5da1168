//! Pictures of flights: one episode over the factory, as a PNG (the whole
//! flight) or an animated GIF (one frame per step, the trail fading).
//!
//! A [`Flight`] is read from an `eval --trace` file ([`Flight::from_trace`],
//! streaming, keeping only the episode asked for) or recorded while a policy
//! flies ([`FlightRecorder`], the same lines in memory). Drawn: the area,
//! restricted zones, walls, faults (open as rings; inspected filled in the
//! colour of the group of the UAV that took them, with the time and the
//! UAV), each UAV's path in its group's colour with its launch point
//! (square) and final position (triangle), collisions (red crosses) and
//! zone entries (orange rings), a legend and a caption with the scenario,
//! the policy and the episode's metrics. Several flights are drawn side by
//! side on one image (`render --compare`), into a file ([`render`]) or into
//! memory as RGB pixels ([`render_rgb`], what the Python env's
//! `render()` returns).
#![warn(missing_docs)]

use plotters::coord::types::RangedCoordf32;
use plotters::prelude::*;
use serde::Deserialize;
use std::io::BufRead;
use std::path::Path;
use std::sync::Once;
use swarmpilot_sim::grouping::GroupLabel;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

/// Makes the bundled DejaVu Sans (`assets/`, its licence beside it) the
/// `sans-serif` of every plotters drawing, so a machine without system
/// fonts draws text too. Idempotent.
pub fn register_font() {
    REGISTER.call_once(|| {
        // The bundled file is a valid TrueType font; failure would be a
        // build defect, and drawing would then fail with a clear error.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// One fault of a flight.
#[derive(Clone, Debug, PartialEq)]
pub struct FaultMark {
    /// Position `[x, y]` (m).
    pub pos: [f32; 2],
    /// The UAV that inspected it and the step its inspection completed.
    pub inspected: Option<(usize, u32)>,
}

/// The episode's figures, as `eval` reports them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Deserialize)]
pub struct FlightMetrics {
    /// Fraction of faults inspected.
    pub coverage: f32,
    /// Mean inspection delay (s).
    pub delay_s: f32,
    /// Energy used by the swarm (J).
    pub energy_j: f32,
}

/// One episode, everything a picture of it needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Flight {
    /// Scenario name.
    pub scenario: String,
    /// Policy name (as `eval` prints it).
    pub policy: String,
    /// Episode index.
    pub episode: usize,
    /// Side of the square area (m).
    pub area_m: f32,
    /// Restricted zones `[x0, y0, x1, y1]`.
    pub zones: Vec<[f32; 4]>,
    /// Walls as segments `[x0, y0, x1, y1]`.
    pub walls: Vec<[f32; 4]>,
    /// Faults.
    pub faults: Vec<FaultMark>,
    /// Each UAV's positions, launch first, one per step after it.
    pub tracks: Vec<Vec<[f32; 2]>>,
    /// Each UAV's group label (all 0 when the policy reads no groups).
    pub groups: Vec<GroupLabel>,
    /// Step length (s).
    pub dt_s: f32,
    /// Collision distance (m).
    pub collision_m: f32,
    /// The episode's figures, when the trace has them.
    pub metrics: Option<FlightMetrics>,
}

/// What can go wrong reading or drawing a flight.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The trace cannot be read or is not a trace of one episode.
    #[error("{0}")]
    Trace(String),
    /// The image cannot be drawn or written.
    #[error("{0}")]
    Draw(String),
}

/// The layout line that starts an episode in a trace.
#[derive(Deserialize)]
struct StartLine {
    episode: usize,
    scenario: String,
    area_m: f32,
    faults: Vec<[f32; 2]>,
    zones: Vec<[f32; 4]>,
    walls: Vec<WallLine>,
    uavs: Vec<[f32; 2]>,
    #[serde(default)]
    groups: Vec<GroupLabel>,
    #[serde(default = "one")]
    dt_s: f32,
    #[serde(default = "two")]
    collision_m: f32,
    #[serde(default)]
    policy: String,
}

fn one() -> f32 {
    1.0
}

fn two() -> f32 {
    2.0
}

#[derive(Deserialize)]
struct WallLine {
    x0: f32,
    y0: f32,
    x1: f32,
    y1: f32,
}

/// One UAV's state after a step.
#[derive(Deserialize)]
struct StepLine {
    t: u32,
    uav: usize,
    x: f32,
    y: f32,
    #[serde(default)]
    inspected: Vec<usize>,
}

/// The closing line of an episode: its metrics.
#[derive(Deserialize)]
struct EndLine {
    metrics: FlightMetrics,
}

impl Flight {
    /// Builds a flight from its layout line (the one that starts an episode).
    fn start(s: StartLine) -> Result<Self, String> {
        let n = s.uavs.len();
        if !s.groups.is_empty() && s.groups.len() != n {
            return Err(format!("{} group labels for {n} UAVs", s.groups.len()));
        }
        Ok(Flight {
            scenario: s.scenario,
            policy: s.policy,
            episode: s.episode,
            area_m: s.area_m,
            zones: s.zones,
            walls: s.walls.iter().map(|w| [w.x0, w.y0, w.x1, w.y1]).collect(),
            faults: s
                .faults
                .iter()
                .map(|&pos| FaultMark {
                    pos,
                    inspected: None,
                })
                .collect(),
            tracks: s.uavs.iter().map(|&p| vec![p]).collect(),
            groups: if s.groups.is_empty() {
                vec![0; n]
            } else {
                s.groups
            },
            dt_s: s.dt_s,
            collision_m: s.collision_m,
            metrics: None,
        })
    }

    /// Adds one UAV's state after step `t`.
    fn step(&mut self, s: StepLine) -> Result<(), String> {
        let n = self.tracks.len();
        let track = self
            .tracks
            .get_mut(s.uav)
            .ok_or_else(|| format!("UAV {} of a swarm of {n}", s.uav))?;
        if track.len() != s.t as usize {
            return Err(format!(
                "UAV {} at step {} after {} steps (a trace out of order or cut)",
                s.uav,
                s.t,
                track.len() - 1
            ));
        }
        track.push([s.x, s.y]);
        for i in s.inspected {
            let nf = self.faults.len();
            let f = self
                .faults
                .get_mut(i)
                .ok_or_else(|| format!("fault {i} of {nf}"))?;
            f.inspected = Some((s.uav, s.t));
        }
        Ok(())
    }

    /// Reads episode `episode` of an `eval --trace` file, line by line
    /// (only that episode is kept, so a long trace costs no memory).
    pub fn from_trace(path: &Path, episode: usize) -> Result<Self, RenderError> {
        let f = std::fs::File::open(path)
            .map_err(|e| RenderError::Trace(format!("trace {}: {e}", path.display())))?;
        let mut flight: Option<Flight> = None;
        let mut episodes = 0usize;
        for (k, line) in std::io::BufReader::new(f).lines().enumerate() {
            let err = |m: String| {
                RenderError::Trace(format!("trace {} line {}: {m}", path.display(), k + 1))
            };
            let line = line.map_err(|e| err(e.to_string()))?;
            if line.trim().is_empty() {
                continue;
            }
            let v: serde_json::Value =
                serde_json::from_str(&line).map_err(|e| err(format!("not JSON ({e})")))?;
            let ep = v
                .get("episode")
                .and_then(|e| e.as_u64())
                .ok_or_else(|| err("no \"episode\"".into()))? as usize;
            episodes = episodes.max(ep + 1);
            if ep != episode {
                continue;
            }
            if v.get("scenario").is_some() {
                let s: StartLine =
                    serde_json::from_value(v).map_err(|e| err(format!("layout line: {e}")))?;
                flight = Some(Flight::start(s).map_err(err)?);
            } else if v.get("metrics").is_some() {
                let s: EndLine =
                    serde_json::from_value(v).map_err(|e| err(format!("metrics line: {e}")))?;
                if let Some(f) = flight.as_mut() {
                    f.metrics = Some(s.metrics);
                }
            } else {
                let s: StepLine =
                    serde_json::from_value(v).map_err(|e| err(format!("step line: {e}")))?;
                let f = flight
                    .as_mut()
                    .ok_or_else(|| err("a step before the episode's layout line".into()))?;
                f.step(s).map_err(err)?;
            }
        }
        let f = flight.ok_or_else(|| {
            RenderError::Trace(format!(
                "trace {}: no episode {episode} (it holds {episodes})",
                path.display()
            ))
        })?;
        let steps: Vec<usize> = f.tracks.iter().map(Vec::len).collect();
        if steps.iter().any(|&s| s != steps[0]) || steps.first().is_some_and(|&s| s < 2) {
            return Err(RenderError::Trace(format!(
                "trace {}: episode {episode} is cut short (steps per UAV: {steps:?})",
                path.display()
            )));
        }
        Ok(f)
    }

    /// Steps flown.
    pub fn steps(&self) -> usize {
        self.tracks.first().map_or(0, |t| t.len().saturating_sub(1))
    }

    /// Collisions: `(step, midpoint)` for each pair of UAVs closer than the
    /// collision distance at a step.
    pub fn collisions(&self) -> Vec<(usize, [f32; 2])> {
        let mut out = Vec::new();
        let d2 = self.collision_m * self.collision_m;
        for t in 1..=self.steps() {
            for a in 0..self.tracks.len() {
                for b in a + 1..self.tracks.len() {
                    let (p, q) = (self.tracks[a][t], self.tracks[b][t]);
                    let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                    if dx * dx + dy * dy < d2 {
                        out.push((t, [(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0]));
                    }
                }
            }
        }
        out
    }

    /// Zone entries: `(uav, step, position)` where a UAV is inside a zone
    /// and was not at the step before.
    pub fn zone_entries(&self) -> Vec<(usize, usize, [f32; 2])> {
        let inside = |p: [f32; 2]| {
            self.zones
                .iter()
                .any(|z| p[0] > z[0] && p[0] < z[2] && p[1] > z[1] && p[1] < z[3])
        };
        let mut out = Vec::new();
        for (j, tr) in self.tracks.iter().enumerate() {
            for t in 1..tr.len() {
                if inside(tr[t]) && !inside(tr[t - 1]) {
                    out.push((j, t, tr[t]));
                }
            }
        }
        out
    }
}

/// The scenario a `--report` file names (to load it before
/// [`Flight::from_report`]).
pub fn report_scenario(path: &Path) -> Result<String, RenderError> {
    Ok(read_report(path)?.1)
}

impl Flight {
    /// A MAVLink flight from a `swarmpilot-sitl --report` (the SITL's
    /// ground truth) or `swarmpilot-bridge --report` (the bridge's view)
    /// file: the faults with who inspected them and when, each vehicle's
    /// track; zones and walls from `scenario` (the report's own, unless
    /// the caller chose another file of the same name). Tracks end at
    /// different times; a shorter one holds its last point.
    pub fn from_report(
        path: &Path,
        scenario: &swarmpilot_sim::Scenario,
    ) -> Result<Self, RenderError> {
        let err = |m: String| RenderError::Trace(format!("report {}: {m}", path.display()));
        let (v, name) = read_report(path)?;
        if name != scenario.name {
            return Err(err(format!(
                "a report of scenario {name}, not {}",
                scenario.name
            )));
        }
        let vehicles = v["vehicles"]
            .as_array()
            .ok_or_else(|| err("no \"vehicles\"".into()))?;
        let mut tracks = Vec::new();
        let mut ids = Vec::new();
        let mut groups = Vec::new();
        for (k, veh) in vehicles.iter().enumerate() {
            let pts: Vec<[f32; 3]> = serde_json::from_value(veh["track"].clone())
                .map_err(|e| err(format!("vehicle {k}: no track ({e})")))?;
            let mut tr: Vec<[f32; 2]> = pts.iter().map(|p| [p[1], p[2]]).collect();
            if tr.is_empty() {
                let home: [f32; 2] =
                    serde_json::from_value(veh["home"].clone()).unwrap_or([0.0; 2]);
                tr.push(home);
            }
            tracks.push(tr);
            ids.push(veh["system_id"].as_u64().unwrap_or(k as u64));
            let g = veh["group"].as_u64().unwrap_or(0);
            groups.push(
                GroupLabel::try_from(g)
                    .map_err(|_| err(format!("vehicle {k}: group label {g} out of range")))?,
            );
        }
        if tracks.is_empty() {
            return Err(err("no vehicle".into()));
        }
        let len = tracks.iter().map(Vec::len).max().unwrap_or(1).max(2);
        for tr in &mut tracks {
            let last = *tr.last().expect("a point");
            tr.resize(len, last);
        }
        let faults_v = v["faults"]
            .as_array()
            .ok_or_else(|| err("no \"faults\"".into()))?;
        let mut faults = Vec::new();
        for (i, f) in faults_v.iter().enumerate() {
            let pos: [f32; 2] = serde_json::from_value(f["pos"].clone())
                .map_err(|e| err(format!("fault {i}: no position ({e})")))?;
            let by = f["inspected_by"].as_u64();
            let done = f["done_s"].as_f64();
            let inspected = match (by, done) {
                (Some(id), Some(t)) => ids
                    .iter()
                    .position(|&x| x == id)
                    .map(|j| (j, t.round().max(0.0) as u32)),
                _ => None,
            };
            faults.push(FaultMark { pos, inspected });
        }
        let bridge = v.get("blob_crc32").is_some();
        let num = |k: &str| v[k].as_f64().unwrap_or(f64::NAN) as f32;
        Ok(Flight {
            scenario: name.to_string(),
            policy: if bridge {
                format!("bridge (seed {})", v["seed"])
            } else {
                format!("SITL ground truth (seed {})", v["seed"])
            },
            episode: 0,
            area_m: scenario.world.size_m,
            zones: scenario
                .zones
                .iter()
                .map(|z| [z.x0, z.y0, z.x1, z.y1])
                .collect(),
            walls: scenario
                .walls
                .iter()
                .map(|w| [w.x0, w.y0, w.x1, w.y1])
                .collect(),
            faults,
            tracks,
            groups,
            // One track point per second; fault times are in seconds.
            dt_s: 1.0,
            collision_m: scenario.uav.collision_distance_m,
            metrics: Some(FlightMetrics {
                coverage: num("coverage_rate"),
                delay_s: num("mean_inspection_delay_s"),
                energy_j: num("energy_j"),
            }),
        })
    }
}

/// Collects a [`Flight`] from `evaluate`'s trace events (what
/// `render --policy` flies).
#[derive(Debug)]
pub struct FlightRecorder {
    /// The episode to keep.
    pub episode: usize,
    /// The flight, once its episode started.
    pub flight: Option<Flight>,
}

impl FlightRecorder {
    /// Records `ev` if it belongs to the episode.
    pub fn record(&mut self, ev: swarmpilot_sim::baselines::TraceEvent<'_>, policy: &str) {
        use swarmpilot_sim::baselines::TraceEvent;
        match ev {
            TraceEvent::Start {
                episode,
                view,
                groups,
            } if episode == self.episode => {
                let sc = view.scenario;
                let n = sc.n_uavs;
                self.flight = Some(Flight {
                    scenario: sc.name.clone(),
                    policy: policy.to_string(),
                    episode,
                    area_m: sc.world.size_m,
                    zones: sc.zones.iter().map(|z| [z.x0, z.y0, z.x1, z.y1]).collect(),
                    walls: sc.walls.iter().map(|w| [w.x0, w.y0, w.x1, w.y1]).collect(),
                    faults: (0..sc.n_faults)
                        .map(|i| FaultMark {
                            pos: view.fault_pos(i),
                            inspected: None,
                        })
                        .collect(),
                    tracks: (0..n).map(|j| vec![view.uav_pos(j)]).collect(),
                    groups: if groups.len() == n {
                        groups
                    } else {
                        vec![0; n]
                    },
                    dt_s: sc.world.dt_s,
                    collision_m: sc.uav.collision_distance_m,
                    metrics: None,
                });
            }
            TraceEvent::Step { episode, view } if episode == self.episode => {
                if let Some(f) = self.flight.as_mut() {
                    for (j, tr) in f.tracks.iter_mut().enumerate() {
                        tr.push(view.uav_pos(j));
                    }
                    for (i, fm) in f.faults.iter_mut().enumerate() {
                        if fm.inspected.is_none() {
                            fm.inspected = view.fault_inspection(i);
                        }
                    }
                }
            }
            _ => {}
        }
    }
}

/// Group colours (Okabe–Ito, readable by colour-blind viewers).
const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(213, 94, 0),
    RGBColor(240, 228, 66),
    RGBColor(0, 0, 0),
];

fn group_colour(g: usize) -> RGBColor {
    PALETTE[g % PALETTE.len()]
}

/// Pixel width of one flight's panel.
pub const PANEL_PX: u32 = 640;
/// Pixel height of one flight's panel (the map, the caption and the legend).
pub const PANEL_HEIGHT_PX: u32 = 760;

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf32, RangedCoordf32>>;

/// A flight's events, found once per picture (an animation draws every
/// frame from them).
struct Marks {
    collisions: Vec<(usize, [f32; 2])>,
    zone_entries: Vec<(usize, usize, [f32; 2])>,
}

impl Marks {
    fn of(f: &Flight) -> Self {
        Marks {
            collisions: f.collisions(),
            zone_entries: f.zone_entries(),
        }
    }
}

/// Draws `f` up to step `upto` into `area` (the trail's last `fade` steps
/// full colour, older ones lighter; `fade = 0` draws every step alike).
fn draw_flight<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    f: &Flight,
    marks: &Marks,
    upto: usize,
    fade: usize,
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    register_font();
    // Colour by group; a policy without groups (one label) by UAV.
    let by_uav = f.groups.iter().all(|&g| g == f.groups[0]);
    let colour = |j: usize| group_colour(if by_uav { j } else { usize::from(f.groups[j]) });
    area.fill(&WHITE).map_err(e)?;
    let (map, below) = area.split_vertically(PANEL_PX);
    // A long policy name (a run directory's path) keeps its end.
    let chars: Vec<char> = f.policy.chars().collect();
    let policy: String = if chars.len() > 48 {
        std::iter::once('…')
            .chain(chars[chars.len() - 47..].iter().copied())
            .collect()
    } else {
        f.policy.clone()
    };
    let caption = format!("{} · {policy} · episode {}", f.scenario, f.episode);
    let mut chart: Chart<'_, DB> = ChartBuilder::on(&map)
        .caption(&caption, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(36)
        .build_cartesian_2d(0f32..f.area_m, 0f32..f.area_m)
        .map_err(e)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", 11))
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .draw()
        .map_err(e)?;
    draw_scene(chart.plotting_area(), f, marks, upto, fade, &colour)?;
    draw_legend(&below, f, marks, upto, by_uav, &colour)
}

/// The map's contents up to step `upto`: zones, walls, each UAV's trail
/// (the last `fade` steps full colour), the faults and the events.
fn draw_scene<DB: DrawingBackend>(
    plot: &DrawingArea<DB, Cartesian2d<RangedCoordf32, RangedCoordf32>>,
    f: &Flight,
    marks: &Marks,
    upto: usize,
    fade: usize,
    colour: &dyn Fn(usize) -> RGBColor,
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    for z in &f.zones {
        plot.draw(&Rectangle::new(
            [(z[0], z[1]), (z[2], z[3])],
            RGBColor(255, 205, 205).filled(),
        ))
        .map_err(e)?;
        plot.draw(&Rectangle::new(
            [(z[0], z[1]), (z[2], z[3])],
            RGBColor(200, 60, 60).stroke_width(1),
        ))
        .map_err(e)?;
    }
    for w in &f.walls {
        plot.draw(&PathElement::new(
            vec![(w[0], w[1]), (w[2], w[3])],
            RGBColor(70, 70, 70).stroke_width(4),
        ))
        .map_err(e)?;
    }
    // Paths, each in its group's colour; the older part of a fading trail
    // lighter.
    for (j, tr) in f.tracks.iter().enumerate() {
        let c = colour(j);
        let end = upto.min(tr.len() - 1);
        let split = if fade == 0 {
            0
        } else {
            end.saturating_sub(fade)
        };
        if split > 0 {
            let old: Vec<(f32, f32)> = tr[..=split].iter().map(|p| (p[0], p[1])).collect();
            plot.draw(&PathElement::new(old, c.mix(0.25).stroke_width(1)))
                .map_err(e)?;
        }
        let new: Vec<(f32, f32)> = tr[split..=end].iter().map(|p| (p[0], p[1])).collect();
        plot.draw(&PathElement::new(new, c.stroke_width(2)))
            .map_err(e)?;
        let s = tr[0];
        plot.draw(&Rectangle::new(
            [(s[0] - 1.2, s[1] - 1.2), (s[0] + 1.2, s[1] + 1.2)],
            c.filled(),
        ))
        .map_err(e)?;
        let p = tr[end];
        plot.draw(&TriangleMarker::new((p[0], p[1]), 6, c.filled()))
            .map_err(e)?;
    }
    // Faults: open rings, inspected filled with the time and the UAV.
    for fm in &f.faults {
        let at = (fm.pos[0], fm.pos[1]);
        match fm.inspected {
            Some((j, t)) if (t as usize) <= upto => {
                let c = colour(j);
                plot.draw(&Circle::new(at, 5, c.filled())).map_err(e)?;
                plot.draw(&Circle::new(at, 5, BLACK.stroke_width(1)))
                    .map_err(e)?;
                let label = format!("{:.0} s · U{j}", t as f32 * f.dt_s);
                plot.draw(&Text::new(
                    label,
                    (at.0 + 1.5, at.1 + 1.5),
                    ("sans-serif", 10),
                ))
                .map_err(e)?;
            }
            _ => {
                plot.draw(&Circle::new(at, 5, BLACK.stroke_width(2)))
                    .map_err(e)?;
            }
        }
    }
    for &(t, p) in &marks.collisions {
        if t <= upto {
            plot.draw(&Cross::new((p[0], p[1]), 6, RED.stroke_width(2)))
                .map_err(e)?;
        }
    }
    for &(_, t, p) in &marks.zone_entries {
        if t <= upto {
            plot.draw(&Circle::new(
                (p[0], p[1]),
                8,
                RGBColor(230, 120, 0).stroke_width(2),
            ))
            .map_err(e)?;
        }
    }
    Ok(())
}

/// Below the map: the figures up to step `upto`, the colour keys (by UAV
/// or by group) and the symbols.
fn draw_legend<DB: DrawingBackend>(
    below: &DrawingArea<DB, plotters::coord::Shift>,
    f: &Flight,
    marks: &Marks,
    upto: usize,
    by_uav: bool,
    colour: &dyn Fn(usize) -> RGBColor,
) -> Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let inspected = f
        .faults
        .iter()
        .filter(|x| x.inspected.is_some_and(|(_, t)| t as usize <= upto))
        .count();
    let mut lines = vec![format!(
        "step {upto} of {} ({:.0} s) · {inspected} of {} faults inspected · {} collisions · {} zone entries",
        f.steps(),
        upto as f32 * f.dt_s,
        f.faults.len(),
        marks.collisions.iter().filter(|(t, _)| *t <= upto).count(),
        marks.zone_entries.iter().filter(|(_, t, _)| *t <= upto).count(),
    )];
    if let Some(m) = f.metrics {
        lines.push(format!(
            "episode: coverage {:.3} · mean delay {:.2} s · energy {:.0} J",
            m.coverage, m.delay_s, m.energy_j
        ));
    }
    let keys: Vec<(RGBColor, String)> = if by_uav {
        (0..f.tracks.len())
            .map(|j| (colour(j), format!("UAV {j}")))
            .collect()
    } else {
        let mut g: Vec<GroupLabel> = f.groups.clone();
        g.sort_unstable();
        g.dedup();
        g.iter()
            .map(|&g| (group_colour(usize::from(g)), format!("group {g}")))
            .collect()
    };
    let style = ("sans-serif", 12).into_font();
    for (k, l) in lines.iter().enumerate() {
        below
            .draw(&Text::new(
                l.clone(),
                (12, 6 + 18 * k as i32),
                style.clone(),
            ))
            .map_err(e)?;
    }
    let y = 6 + 18 * lines.len() as i32 + 6;
    let mut x = 12;
    let mut y = y;
    for (c, label) in &keys {
        if x + 80 > PANEL_PX as i32 {
            (x, y) = (12, y + 18);
        }
        below
            .draw(&Rectangle::new([(x, y), (x + 12, y + 12)], c.filled()))
            .map_err(e)?;
        below
            .draw(&Text::new(label.clone(), (x + 16, y), style.clone()))
            .map_err(e)?;
        x += 80;
    }
    let y = y + 20;
    below
        .draw(&Text::new(
            "■ launch  ▲ now  ○ open fault  ● inspected (time, UAV)  ✕ collision  ◯ zone entry  ▬ wall",
            (12, y),
            style,
        ))
        .map_err(e)?;
    Ok(())
}

/// Draws the whole of each flight, side by side, into a PNG.
pub fn render_png(flights: &[Flight], path: &Path) -> Result<(), RenderError> {
    let w = PANEL_PX * flights.len().max(1) as u32;
    let root = BitMapBackend::new(path, (w, PANEL_HEIGHT_PX)).into_drawing_area();
    let panels = root.split_evenly((1, flights.len().max(1)));
    for (area, f) in panels.iter().zip(flights) {
        draw_flight(area, f, &Marks::of(f), f.steps(), 0).map_err(RenderError::Draw)?;
    }
    root.present()
        .map_err(|e| RenderError::Draw(format!("{}: {e}", path.display())))
}

/// An RGB picture in memory: `height` rows of `width` pixels, 3 bytes each.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Pixels per row.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `height·width·3` bytes, row-major, red-green-blue.
    pub pixels: Vec<u8>,
}

/// Draws each flight as far as it has flown (as [`render_png`] does), side
/// by side, into memory.
pub fn render_rgb(flights: &[Flight]) -> Result<RgbImage, RenderError> {
    let w = PANEL_PX * flights.len().max(1) as u32;
    let mut pixels = vec![0u8; (w * PANEL_HEIGHT_PX * 3) as usize];
    {
        let root =
            BitMapBackend::with_buffer(&mut pixels, (w, PANEL_HEIGHT_PX)).into_drawing_area();
        let panels = root.split_evenly((1, flights.len().max(1)));
        for (area, f) in panels.iter().zip(flights) {
            draw_flight(area, f, &Marks::of(f), f.steps(), 0).map_err(RenderError::Draw)?;
        }
        root.present()
            .map_err(|e| RenderError::Draw(format!("in memory: {e}")))?;
    }
    Ok(RgbImage {
        width: w,
        height: PANEL_HEIGHT_PX,
        pixels,
    })
}

/// Steps of trail drawn at full colour in an animation.
pub const TRAIL_STEPS: usize = 10;

/// Most frames of an animation: a longer flight (a MAVLink track of
/// thousands of points) is drawn at evenly spaced steps.
pub const MAX_GIF_FRAMES: usize = 400;

/// Draws each flight step by step, side by side, into an animated GIF
/// (`frame_ms` per frame; the longest flight sets the frame count, one
/// per step up to [`MAX_GIF_FRAMES`]).
pub fn render_gif(flights: &[Flight], path: &Path, frame_ms: u32) -> Result<(), RenderError> {
    let w = PANEL_PX * flights.len().max(1) as u32;
    let root = BitMapBackend::gif(path, (w, PANEL_HEIGHT_PX), frame_ms)
        .map_err(|e| RenderError::Draw(format!("{}: {e}", path.display())))?
        .into_drawing_area();
    let marks: Vec<Marks> = flights.iter().map(Marks::of).collect();
    let steps = flights.iter().map(Flight::steps).max().unwrap_or(0);
    let frames = (steps + 1).min(MAX_GIF_FRAMES);
    for k in 0..frames {
        // Frame k shows step round(k·steps/(frames−1)): every step when
        // they fit, the first and the last always.
        let t = if frames > 1 {
            (k * steps + (frames - 1) / 2) / (frames - 1)
        } else {
            0
        };
        let panels = root.split_evenly((1, flights.len().max(1)));
        for ((area, f), m) in panels.iter().zip(flights).zip(&marks) {
            draw_flight(area, f, m, t.min(f.steps()), TRAIL_STEPS).map_err(RenderError::Draw)?;
        }
        root.present()
            .map_err(|e| RenderError::Draw(format!("{}: {e}", path.display())))?;
    }
    Ok(())
}

/// Draws `flights` into `path`: an animated GIF when it ends in `.gif`, a
/// PNG otherwise.
pub fn render(flights: &[Flight], path: &Path, frame_ms: u32) -> Result<(), RenderError> {
    let gif = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gif"));
    if gif {
        render_gif(flights, path, frame_ms)
    } else {
        render_png(flights, path)
    }
}

/// A MAVLink report file as JSON, with the scenario it names.
fn read_report(path: &Path) -> Result<(serde_json::Value, String), RenderError> {
    let err = |m: String| RenderError::Trace(format!("report {}: {m}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| err(format!("not JSON ({e})")))?;
    let name = v["scenario"]
        .as_str()
        .ok_or_else(|| err("no \"scenario\"".into()))?
        .to_string();
    Ok((v, name))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flight() -> Flight {
        Flight {
            scenario: "t".into(),
            policy: "p".into(),
            episode: 0,
            area_m: 100.0,
            zones: vec![[40.0, 40.0, 60.0, 60.0]],
            walls: vec![[10.0, 80.0, 30.0, 80.0]],
            faults: vec![
                FaultMark {
                    pos: [50.0, 20.0],
                    inspected: Some((0, 2)),
                },
                FaultMark {
                    pos: [90.0, 90.0],
                    inspected: None,
                },
            ],
            tracks: vec![
                vec![[10.0, 10.0], [30.0, 15.0], [50.0, 20.0], [50.0, 45.0]],
                vec![[10.0, 12.0], [30.0, 16.0], [35.0, 30.0], [36.0, 31.0]],
            ],
            groups: vec![0, 1],
            dt_s: 1.0,
            collision_m: 2.0,
            metrics: None,
        }
    }

    #[test]
    fn collisions_and_zone_entries_are_found() {
        let f = flight();
        // Step 1: (30, 15) and (30, 16) are 1 m apart.
        assert_eq!(f.collisions(), vec![(1, [30.0, 15.5])]);
        assert_eq!(f.zone_entries(), vec![(0, 3, [50.0, 45.0])]);
        assert_eq!(f.steps(), 3);
    }

    /// Width, height and RGB(A) pixels of a PNG.
    pub(crate) fn decode_png(path: &Path) -> (u32, u32, Vec<u8>) {
        let dec = png::Decoder::new(std::fs::File::open(path).unwrap());
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    /// Width, height and frame count of a GIF.
    pub(crate) fn decode_gif(path: &Path) -> (u16, u16, usize) {
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::RGBA);
        let mut dec = opts.read_info(std::fs::File::open(path).unwrap()).unwrap();
        let (w, h) = (dec.width(), dec.height());
        let mut frames = 0;
        while dec.read_next_frame().unwrap().is_some() {
            frames += 1;
        }
        (w, h, frames)
    }

    #[test]
    fn png_and_gif_decode_with_their_sizes_and_frames() {
        let dir = tempfile::tempdir().unwrap();
        let f = flight();
        let png = dir.path().join("a.png");
        render(&[f.clone(), f.clone()], &png, 100).unwrap();
        let (w, h, px) = decode_png(&png);
        assert_eq!((w, h), (2 * PANEL_PX, PANEL_HEIGHT_PX));
        assert!(px.iter().any(|&v| v != 255), "something is drawn");
        let gif = dir.path().join("a.gif");
        render(std::slice::from_ref(&f), &gif, 100).unwrap();
        // One frame per step and one for the launch.
        let (w, h, frames) = decode_gif(&gif);
        assert_eq!(
            (w as u32, h as u32, frames),
            (PANEL_PX, PANEL_HEIGHT_PX, f.steps() + 1)
        );
    }

    #[test]
    fn the_frame_in_memory_is_the_png() {
        let dir = tempfile::tempdir().unwrap();
        let f = flight();
        let png = dir.path().join("a.png");
        render_png(std::slice::from_ref(&f), &png).unwrap();
        let (w, h, px) = decode_png(&png);
        let img = render_rgb(std::slice::from_ref(&f)).unwrap();
        assert_eq!((img.width, img.height), (w, h));
        assert_eq!(img.pixels.len(), (w * h * 3) as usize);
        assert_eq!(img.pixels, px);
    }

    #[test]
    fn another_trajectory_is_another_picture() {
        let dir = tempfile::tempdir().unwrap();
        let a = flight();
        let mut b = a.clone();
        b.tracks[1][2] = [60.0, 80.0];
        let (pa, pb) = (dir.path().join("a.png"), dir.path().join("b.png"));
        render(std::slice::from_ref(&a), &pa, 100).unwrap();
        render(std::slice::from_ref(&b), &pb, 100).unwrap();
        let (da, db) = (decode_png(&pa).2, decode_png(&pb).2);
        let changed = da.iter().zip(&db).filter(|(x, y)| x != y).count();
        assert!(changed > 100, "{changed} bytes differ");
        // And the same flight draws the same picture.
        render(std::slice::from_ref(&a), &pb, 100).unwrap();
        assert_eq!(decode_png(&pb).2, da);
    }

    #[test]
    fn a_mavlink_report_is_a_flight() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.json");
        let sc = swarmpilot_sim::Scenario::load("3x8").unwrap();
        let report = serde_json::json!({
            "scenario": "3x8", "seed": 4, "coverage_rate": 0.5,
            "mean_inspection_delay_s": 30.0, "energy_j": 900.0,
            "faults": [
                {"pos": [10.0, 10.0], "inspected_by": 2, "done_s": 4.2},
                {"pos": [90.0, 90.0], "inspected_by": null, "done_s": null},
            ],
            "vehicles": [
                {"system_id": 1, "track": [[0.0, 5.0, 5.0], [1.0, 6.0, 5.0], [2.0, 7.0, 5.0]]},
                {"system_id": 2, "track": [[0.0, 8.0, 8.0], [1.0, 9.0, 9.0]]},
            ],
        });
        std::fs::write(&p, report.to_string()).unwrap();
        let f = Flight::from_report(&p, &sc).unwrap();
        assert_eq!(f.tracks.len(), 2);
        // The shorter track holds its last point.
        assert_eq!(f.tracks[1], vec![[8.0, 8.0], [9.0, 9.0], [9.0, 9.0]]);
        // System id 2 is the second vehicle; 4.2 s is step 4 at 1 s.
        assert_eq!(f.faults[0].inspected, Some((1, 4)));
        assert_eq!(f.faults[1].inspected, None);
        assert_eq!(f.zones.len(), sc.zones.len());
        assert!(f.policy.starts_with("SITL ground truth"));
        let other = swarmpilot_sim::Scenario::load("5x12").unwrap();
        let e = Flight::from_report(&p, &other).unwrap_err().to_string();
        assert!(e.contains("a report of scenario 3x8, not 5x12"), "{e}");
        std::fs::write(&p, "{").unwrap();
        assert!(Flight::from_report(&p, &sc)
            .unwrap_err()
            .to_string()
            .contains("not JSON"));
    }

    #[test]
    fn bad_traces_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.jsonl");
        let layout = r#"{"episode":0,"scenario":"t","area_m":100,"faults":[[5,5]],"zones":[],"walls":[],"uavs":[[1,1],[2,2]]}"#;
        let step = |t: u32, u: usize| {
            format!(r#"{{"episode":0,"t":{t},"uav":{u},"x":3,"y":3,"inspected":[]}}"#)
        };
        let write = |lines: &[String]| std::fs::write(&p, lines.join("\n")).unwrap();
        let msg = |ep: usize| Flight::from_trace(&p, ep).unwrap_err().to_string();
        write(&[layout.into(), step(1, 0), step(1, 1)]);
        assert_eq!(Flight::from_trace(&p, 0).unwrap().steps(), 1);
        assert!(msg(3).contains("no episode 3 (it holds 1)"), "{}", msg(3));
        write(&[layout.into(), step(1, 0)]);
        assert!(msg(0).contains("cut short"), "{}", msg(0));
        write(&[
            layout.into(),
            step(1, 0),
            "{\"episode\":0,\"t\":1,\"ua".into(),
        ]);
        assert!(msg(0).contains("line 3: not JSON"), "{}", msg(0));
        write(&[layout.into(), step(2, 0)]);
        assert!(msg(0).contains("out of order or cut"), "{}", msg(0));
        write(&[layout.into(), step(1, 7)]);
        assert!(msg(0).contains("UAV 7 of a swarm of 2"), "{}", msg(0));
        assert!(Flight::from_trace(&dir.path().join("none"), 0)
            .unwrap_err()
            .to_string()
            .contains("none"));
    }
}
