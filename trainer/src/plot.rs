//! Learning curves as PNG (plotters, bitmap backend). Text is drawn with
//! DejaVu Sans, bundled (`render/assets/`, its licence beside it), so a machine
//! without fonts can plot.

use crate::metrics::IterationMetrics;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;

use swarmpilot_render::register_font;

/// A metric that can be plotted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Metric {
    /// Coverage rate of the episodes finished per iteration.
    Coverage,
    /// Mean episode return.
    Reward,
    /// Mean inspection delay (s).
    Delay,
    /// Mean energy per episode (J).
    Energy,
    /// Fraction of UAV pairs closing on the same fault.
    Redundancy,
    /// The same over pairs of one group.
    GroupRedundancy,
    /// Mean cosine of two same-group UAVs' contrastive latents.
    CosWithin,
    /// Mean cosine of two cross-group UAVs' contrastive latents.
    CosCross,
}

impl Metric {
    /// The value of this metric in a record.
    pub fn of(self, m: &IterationMetrics) -> f64 {
        match self {
            Metric::Coverage => m.coverage,
            Metric::Reward => m.reward,
            Metric::Delay => m.delay,
            Metric::Energy => m.energy,
            Metric::Redundancy => m.redundancy,
            Metric::GroupRedundancy => m.group_redundancy,
            Metric::CosWithin => m.latent_cos_within,
            Metric::CosCross => m.latent_cos_cross,
        }
    }

    /// Axis caption.
    pub fn caption(self) -> &'static str {
        match self {
            Metric::Coverage => "coverage rate",
            Metric::Reward => "episode return",
            Metric::Delay => "mean inspection delay (s)",
            Metric::Energy => "energy per episode (J)",
            Metric::Redundancy => "UAV pairs closing on one fault",
            Metric::GroupRedundancy => "same-group pairs closing on one fault",
            Metric::CosWithin => "latent cosine, same group",
            Metric::CosCross => "latent cosine, different groups",
        }
    }
}

type Series = Vec<(f64, f64)>;

fn finite(points: impl Iterator<Item = (f64, f64)>) -> Series {
    points
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

fn bounds(series: &[&Series]) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in series {
        for &(x, y) in s.iter() {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 > x1 {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    if x1 - x0 < 1e-9 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    ((x0, x1), (y0 - pad, y1 + pad))
}

/// Tick labels: integers for large values, three significant digits else.
fn tick(v: &f64) -> String {
    if v.abs() >= 100.0 || *v == v.round() {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

fn err(e: impl std::fmt::Display) -> String {
    format!("plot: {e}")
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A chart over `x × y` with the episodes axis, the metric's caption and
/// our tick labels.
fn axes<'a, 'b>(
    builder: &mut ChartBuilder<'a, 'b, BitMapBackend<'b>>,
    x: (f64, f64),
    y: (f64, f64),
    metric: Metric,
    font: u32,
    x_desc: &str,
) -> Result<Chart<'a, 'b>, String> {
    let mut chart = builder
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(metric.caption())
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .label_style(("sans-serif", font))
        .draw()
        .map_err(err)?;
    Ok(chart)
}

/// Renders into a temporary file beside `out`, then renames it over `out`
/// (a reader never sees half an image).
fn atomic_png(out: &Path, draw: impl FnOnce(&Path) -> Result<(), String>) -> Result<(), String> {
    let name = out
        .file_name()
        .ok_or_else(|| format!("plot: {} is not a file path", out.display()))?;
    let tmp = out.with_file_name(format!(".{}.tmp.png", name.to_string_lossy()));
    let r = draw(&tmp).and_then(|()| {
        std::fs::rename(&tmp, out).map_err(|e| format!("plot: {}: {e}", out.display()))
    });
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

/// The four training curves of one run (coverage, return, delay, energy
/// against episodes) into `out`.
pub fn training_curves(
    metrics: &[IterationMetrics],
    title: &str,
    out: &Path,
) -> Result<(), String> {
    register_font();
    atomic_png(out, |p| draw_training_curves(metrics, title, p))
}

fn draw_training_curves(
    metrics: &[IterationMetrics],
    title: &str,
    out: &Path,
) -> Result<(), String> {
    let root = BitMapBackend::new(out, (1200, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 24)).map_err(err)?;
    let panels = root.split_evenly((2, 2));
    for (area, metric) in panels.iter().zip([
        Metric::Coverage,
        Metric::Reward,
        Metric::Delay,
        Metric::Energy,
    ]) {
        let s = finite(metrics.iter().map(|m| (m.episodes as f64, metric.of(m))));
        let (xr, yr) = bounds(&[&s]);
        let mut builder = ChartBuilder::on(area);
        builder
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(75);
        let mut chart = axes(&mut builder, xr, yr, metric, 13, "episodes")?;
        chart
            .draw_series(LineSeries::new(s.iter().copied(), BLUE.stroke_width(2)))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// One labelled set of runs for [`compare_runs`].
#[derive(Clone, Debug)]
pub struct RunSet {
    /// Legend entry.
    pub label: String,
    /// The runs' records.
    pub runs: Vec<Vec<IterationMetrics>>,
}

/// What the x axis of a comparison counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum XAxis {
    /// Episodes finished.
    Episodes,
    /// Env steps taken (samples; the unit of Table II).
    EnvSteps,
}

impl XAxis {
    fn of(self, m: &IterationMetrics) -> f64 {
        match self {
            XAxis::Episodes => m.episodes as f64,
            XAxis::EnvSteps => m.env_steps as f64,
        }
    }

    fn caption(self) -> &'static str {
        match self {
            XAxis::Episodes => "episodes",
            XAxis::EnvSteps => "env steps (samples)",
        }
    }
}

/// The band drawn around a mean curve.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Band {
    /// ± one standard deviation over runs.
    Sd,
    /// The 95 % confidence interval of the mean over runs (Student's t).
    Ci95,
}

/// A horizontal reference line (a planner's value, the optimum).
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    /// Legend entry.
    pub label: String,
    /// Its value on the metric's axis.
    pub value: f64,
}

/// Mean and standard deviation across runs at each iteration index
/// (`x` = mean episodes at that index), over the runs that reached it.
pub fn mean_band(runs: &[Vec<IterationMetrics>], metric: Metric) -> Vec<(f64, f64, f64)> {
    band(runs, metric, XAxis::Episodes, Band::Sd)
}

/// Mean and half-width of `kind` across runs at each iteration index
/// (`x` = mean of `x_axis` at that index), over the runs that reached it.
pub fn band(
    runs: &[Vec<IterationMetrics>],
    metric: Metric,
    x_axis: XAxis,
    kind: Band,
) -> Vec<(f64, f64, f64)> {
    let len = runs.iter().map(Vec::len).max().unwrap_or(0);
    let mut out = Vec::with_capacity(len);
    for i in 0..len {
        let pts: Vec<(f64, f64)> = runs
            .iter()
            .filter_map(|r| r.get(i))
            .map(|m| (x_axis.of(m), metric.of(m)))
            .filter(|(_, y)| y.is_finite())
            .collect();
        if pts.is_empty() {
            continue;
        }
        let n = pts.len() as f64;
        let x = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let ys: Vec<f64> = pts.iter().map(|p| p.1).collect();
        let (mean, half) = match kind {
            Band::Sd => {
                let mean = ys.iter().sum::<f64>() / n;
                let sd = (ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / n).sqrt();
                (mean, sd)
            }
            Band::Ci95 => {
                let m = crate::stats::MeanCi::of(&ys);
                (m.mean, if m.ci95.is_finite() { m.ci95 } else { 0.0 })
            }
        };
        out.push((x, mean, half));
    }
    out
}

/// Mean curve and ±1 s.d. band of each run set for one metric.
pub fn compare_runs(sets: &[RunSet], metric: Metric, out: &Path) -> Result<(), String> {
    register_font();
    let style = Comparison {
        title: metric.caption().to_string(),
        x_axis: XAxis::Episodes,
        band: Band::Sd,
        references: Vec::new(),
    };
    atomic_png(out, |p| draw_compare(sets, metric, &style, p))
}

/// How [`compare_with`] draws: title, x axis, band and reference lines.
#[derive(Clone, Debug)]
pub struct Comparison {
    /// Chart title.
    pub title: String,
    /// What x counts.
    pub x_axis: XAxis,
    /// The band around each mean.
    pub band: Band,
    /// Horizontal reference lines.
    pub references: Vec<Reference>,
}

/// Mean curve and band of each run set, with reference lines.
pub fn compare_with(
    sets: &[RunSet],
    metric: Metric,
    style: &Comparison,
    out: &Path,
) -> Result<(), String> {
    register_font();
    atomic_png(out, |p| draw_compare(sets, metric, style, p))
}

fn draw_compare(
    sets: &[RunSet],
    metric: Metric,
    style: &Comparison,
    out: &Path,
) -> Result<(), String> {
    let bands: Vec<Vec<(f64, f64, f64)>> = sets
        .iter()
        .map(|s| band(&s.runs, metric, style.x_axis, style.band))
        .collect();
    let mut envelope: Vec<Series> = bands
        .iter()
        .map(|b| {
            b.iter()
                .flat_map(|&(x, m, s)| [(x, m - s), (x, m + s)])
                .collect()
        })
        .collect();
    let x_lo = envelope
        .iter()
        .flatten()
        .map(|p| p.0)
        .fold(f64::MAX, f64::min);
    let x_lo = if x_lo.is_finite() && x_lo < f64::MAX {
        x_lo
    } else {
        0.0
    };
    for r in &style.references {
        if r.value.is_finite() {
            envelope.push(vec![(x_lo, r.value)]);
        }
    }
    let refs: Vec<&Series> = envelope.iter().collect();
    let (xr, yr) = bounds(&refs);
    let root = BitMapBackend::new(out, (1000, 650)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(16)
        .caption(&style.title, ("sans-serif", 22))
        .x_label_area_size(40)
        .y_label_area_size(80);
    let mut chart = axes(&mut builder, xr, yr, metric, 14, style.x_axis.caption())?;
    for (i, (set, band)) in sets.iter().zip(&bands).enumerate() {
        let colour = Palette99::pick(i).to_rgba();
        let mut poly: Vec<(f64, f64)> = band.iter().map(|&(x, m, s)| (x, m + s)).collect();
        poly.extend(band.iter().rev().map(|&(x, m, s)| (x, m - s)));
        chart
            .draw_series(std::iter::once(Polygon::new(
                poly,
                colour.mix(0.2).filled(),
            )))
            .map_err(err)?;
        let n = set.runs.len();
        chart
            .draw_series(LineSeries::new(
                band.iter().map(|&(x, m, _)| (x, m)),
                colour.stroke_width(2),
            ))
            .map_err(err)?
            .label(format!(
                "{} ({n} run{})",
                set.label,
                if n == 1 { "" } else { "s" }
            ))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    for (k, r) in style.references.iter().enumerate() {
        if !r.value.is_finite() {
            continue;
        }
        let colour = if k == 0 {
            BLACK
        } else {
            RGBColor(120, 120, 120)
        };
        let dashed = DashedLineSeries::new(
            [(xr.0, r.value), (xr.1, r.value)],
            8,
            6,
            colour.stroke_width(2),
        );
        chart
            .draw_series(dashed)
            .map_err(err)?
            .label(format!("{} ({})", r.label, tick(&r.value)))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// One bar of [`grouped_bars`]: a label, a mean and its 95 % half-width.
#[derive(Clone, Debug, PartialEq)]
pub struct Bar {
    /// Legend entry (the same labels in every group share a colour).
    pub label: String,
    /// Height.
    pub mean: f64,
    /// Whisker half-width (0 for none).
    pub ci95: f64,
}

/// Grouped bars with 95 % whiskers: one group per entry of `groups`
/// (for example one per scenario), one bar per label in it.
pub fn grouped_bars(
    groups: &[(String, Vec<Bar>)],
    y_desc: &str,
    title: &str,
    out: &Path,
) -> Result<(), String> {
    register_font();
    atomic_png(out, |p| draw_bars(groups, y_desc, title, p))
}

fn draw_bars(
    groups: &[(String, Vec<Bar>)],
    y_desc: &str,
    title: &str,
    out: &Path,
) -> Result<(), String> {
    let mut labels: Vec<String> = Vec::new();
    for (_, bars) in groups {
        for b in bars {
            if !labels.contains(&b.label) {
                labels.push(b.label.clone());
            }
        }
    }
    let per = labels.len().max(1) as f64;
    let y_max = groups
        .iter()
        .flat_map(|(_, b)| b.iter())
        .map(|b| b.mean + b.ci95.max(0.0))
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1e-9)
        * 1.1;
    let root = BitMapBackend::new(out, (1000, 650)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .margin(16)
        .caption(title, ("sans-serif", 22))
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(0.0..groups.len().max(1) as f64, 0.0..y_max)
        .map_err(err)?;
    let names: Vec<String> = groups.iter().map(|g| g.0.clone()).collect();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(groups.len().max(1) * 2 + 1)
        .x_label_formatter(&|x: &f64| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 0.26 {
                names.get(i).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc(y_desc)
        .y_label_formatter(&tick)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    let width = 0.8 / per;
    for (li, label) in labels.iter().enumerate() {
        let colour = Palette99::pick(li).to_rgba();
        let mut rects = Vec::new();
        let mut whiskers = Vec::new();
        for (gi, (_, bars)) in groups.iter().enumerate() {
            let Some(b) = bars.iter().find(|b| &b.label == label) else {
                continue;
            };
            if !b.mean.is_finite() {
                continue;
            }
            let x0 = gi as f64 + 0.1 + li as f64 * width;
            rects.push(Rectangle::new(
                [(x0, 0.0), (x0 + width * 0.9, b.mean)],
                colour.filled(),
            ));
            if b.ci95.is_finite() && b.ci95 > 0.0 {
                let xc = x0 + width * 0.45;
                whiskers.push(PathElement::new(
                    vec![(xc, b.mean - b.ci95), (xc, b.mean + b.ci95)],
                    BLACK.stroke_width(2),
                ));
            }
        }
        chart
            .draw_series(rects)
            .map_err(err)?
            .label(label.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled()));
        chart.draw_series(whiskers).map_err(err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(it: u64, eps: u64, cov: f64) -> IterationMetrics {
        IterationMetrics {
            iteration: it,
            episodes: eps,
            coverage: cov,
            ..Default::default()
        }
    }

    #[test]
    fn band_is_mean_and_sd_over_runs() {
        let runs = vec![
            vec![rec(1, 10, 0.2), rec(2, 20, 0.4)],
            vec![rec(1, 12, 0.4), rec(2, 22, f64::NAN)],
        ];
        let b = mean_band(&runs, Metric::Coverage);
        assert_eq!(b.len(), 2);
        assert!((b[0].0 - 11.0).abs() < 1e-12 && (b[0].1 - 0.3).abs() < 1e-12);
        assert!((b[0].2 - 0.1).abs() < 1e-12);
        assert_eq!(b[1], (20.0, 0.4, 0.0), "NaN records are skipped");
    }

    #[test]
    fn writes_png_files() {
        let dir = std::env::temp_dir().join(format!("swp-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let runs = vec![rec(1, 10, 0.2), rec(2, 20, 0.5), rec(3, 30, 0.7)];
        training_curves(&runs, "test", &dir.join("a.png")).unwrap();
        compare_runs(
            &[RunSet {
                label: "x".into(),
                runs: vec![runs.clone(), runs.clone()],
            }],
            Metric::Coverage,
            &dir.join("b.png"),
        )
        .unwrap();
        compare_with(
            &[RunSet {
                label: "x".into(),
                runs: vec![runs.clone()],
            }],
            Metric::Coverage,
            &Comparison {
                title: "t".into(),
                x_axis: XAxis::EnvSteps,
                band: Band::Ci95,
                references: vec![Reference {
                    label: "greedy".into(),
                    value: 0.9,
                }],
            },
            &dir.join("c.png"),
        )
        .unwrap();
        grouped_bars(
            &[(
                "3x8".into(),
                vec![Bar {
                    label: "a".into(),
                    mean: 3.0,
                    ci95: 0.5,
                }],
            )],
            "J",
            "energy",
            &dir.join("d.png"),
        )
        .unwrap();
        for f in ["a.png", "b.png", "c.png", "d.png"] {
            let bytes = std::fs::read(dir.join(f)).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{f}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
