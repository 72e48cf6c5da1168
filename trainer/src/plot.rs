//! Learning curves as PNG (plotters, bitmap backend). Text is drawn with
//! DejaVu Sans, bundled (`assets/`, its licence beside it), so a machine
//! without fonts can plot.

use crate::train::IterationMetrics;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
static REGISTER: Once = Once::new();

fn register_font() {
    REGISTER.call_once(|| {
        // The bundled file is a valid TrueType font; failure would be a
        // build defect, and plotting would then fail with a clear error.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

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
}

impl Metric {
    /// The value of this metric in a record.
    pub fn of(self, m: &IterationMetrics) -> f64 {
        match self {
            Metric::Coverage => m.coverage,
            Metric::Reward => m.reward,
            Metric::Delay => m.delay,
            Metric::Energy => m.energy,
        }
    }

    /// Axis caption.
    pub fn caption(self) -> &'static str {
        match self {
            Metric::Coverage => "coverage rate",
            Metric::Reward => "episode return",
            Metric::Delay => "mean inspection delay (s)",
            Metric::Energy => "energy per episode (J)",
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
) -> Result<Chart<'a, 'b>, String> {
    let mut chart = builder
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("episodes")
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
        let mut chart = axes(&mut builder, xr, yr, metric, 13)?;
        chart
            .draw_series(LineSeries::new(s.iter().copied(), BLUE.stroke_width(2)))
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// One labelled set of runs for [`compare_runs`].
#[derive(Debug)]
pub struct RunSet {
    /// Legend entry.
    pub label: String,
    /// The runs' records.
    pub runs: Vec<Vec<IterationMetrics>>,
}

/// Mean and standard deviation across runs at each iteration index
/// (`x` = mean episodes at that index), over the runs that reached it.
pub fn mean_band(runs: &[Vec<IterationMetrics>], metric: Metric) -> Vec<(f64, f64, f64)> {
    let len = runs.iter().map(Vec::len).max().unwrap_or(0);
    let mut out = Vec::with_capacity(len);
    for i in 0..len {
        let pts: Vec<(f64, f64)> = runs
            .iter()
            .filter_map(|r| r.get(i))
            .map(|m| (m.episodes as f64, metric.of(m)))
            .filter(|(_, y)| y.is_finite())
            .collect();
        if pts.is_empty() {
            continue;
        }
        let n = pts.len() as f64;
        let x = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let mean = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let sd = (pts.iter().map(|p| (p.1 - mean).powi(2)).sum::<f64>() / n).sqrt();
        out.push((x, mean, sd));
    }
    out
}

/// Mean curve and ±1 s.d. band of each run set for one metric.
pub fn compare_runs(sets: &[RunSet], metric: Metric, out: &Path) -> Result<(), String> {
    register_font();
    atomic_png(out, |p| draw_compare(sets, metric, p))
}

fn draw_compare(sets: &[RunSet], metric: Metric, out: &Path) -> Result<(), String> {
    let bands: Vec<Vec<(f64, f64, f64)>> =
        sets.iter().map(|s| mean_band(&s.runs, metric)).collect();
    let envelope: Vec<Series> = bands
        .iter()
        .map(|b| {
            b.iter()
                .flat_map(|&(x, m, s)| [(x, m - s), (x, m + s)])
                .collect()
        })
        .collect();
    let refs: Vec<&Series> = envelope.iter().collect();
    let (xr, yr) = bounds(&refs);
    let root = BitMapBackend::new(out, (1000, 650)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut builder = ChartBuilder::on(&root);
    builder
        .margin(16)
        .caption(metric.caption(), ("sans-serif", 22))
        .x_label_area_size(40)
        .y_label_area_size(80);
    let mut chart = axes(&mut builder, xr, yr, metric, 14)?;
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
                runs: vec![runs.clone(), runs],
            }],
            Metric::Coverage,
            &dir.join("b.png"),
        )
        .unwrap();
        for f in ["a.png", "b.png"] {
            let bytes = std::fs::read(dir.join(f)).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{f}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
