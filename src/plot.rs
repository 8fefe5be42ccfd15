//! Figures drawn with plotters into PNG files. Text goes through plotters' `ab_glyph` feature
//! with DejaVu Sans shipped in `assets/`, so no fontconfig/freetype is needed.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// One column of a metrics.csv.
fn column(rows: &[Vec<String>], header: &[String], name: &str) -> Vec<Option<f64>> {
    let Some(i) = header.iter().position(|h| h == name) else { return vec![] };
    rows.iter().map(|r| r.get(i).and_then(|v| v.parse().ok())).collect()
}

fn read_metrics(dir: &Path) -> Result<(Vec<String>, Vec<Vec<String>>)> {
    let path = dir.join("metrics.csv");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<String> =
        lines.next().context("empty metrics.csv")?.split(',').map(String::from).collect();
    let rows = lines.map(|l| l.split(',').map(String::from).collect()).collect();
    Ok((header, rows))
}

/// Registers the bundled font once.
fn fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let font: &'static [u8] = include_bytes!("../assets/DejaVuSans.ttf");
        let _ = plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, font);
    });
}

/// A named set of runs of one experiment, drawn as their mean with a ±1 std band.
pub struct Group {
    pub name: String,
    pub runs: Vec<PathBuf>,
}

impl Group {
    /// Parses `NAME=DIR,DIR,...`.
    pub fn parse(s: &str) -> Result<Self> {
        let (name, dirs) =
            s.split_once('=').with_context(|| format!("--group {s:?}: expected NAME=DIR,DIR,..."))?;
        Ok(Self { name: name.to_string(), runs: dirs.split(',').map(PathBuf::from).collect() })
    }
}

/// `metric` over env steps for one run.
fn curve(dir: &Path, metric: &str) -> Result<Vec<(f64, f64)>> {
    let (h, rows) = read_metrics(dir)?;
    let x = column(&rows, &h, "env_steps");
    let y = column(&rows, &h, metric);
    Ok(x.iter().zip(&y).filter_map(|(a, b)| Some(((*a)?, (*b)?))).collect())
}

/// Linear interpolation of a curve at `x` (clamped to its ends).
fn at(c: &[(f64, f64)], x: f64) -> f64 {
    match c.iter().position(|p| p.0 >= x) {
        Some(0) => c[0].1,
        Some(i) => {
            let (a, b) = (c[i - 1], c[i]);
            a.1 + (b.1 - a.1) * (x - a.0) / (b.0 - a.0).max(1e-12)
        }
        None => c.last().map_or(f64::NAN, |p| p.1),
    }
}

/// Mean and std of a group's curves on a common grid of env steps (up to the shortest run).
fn band(curves: &[Vec<(f64, f64)>]) -> Vec<(f64, f64, f64)> {
    // A run without this metric (e.g. % of goals for the flat agent) contributes nothing.
    let curves: Vec<&Vec<(f64, f64)>> = curves.iter().filter(|c| !c.is_empty()).collect();
    if curves.is_empty() {
        return Vec::new();
    }
    let start = curves.iter().filter_map(|c| c.first().map(|p| p.0)).fold(0.0, f64::max);
    let end = curves.iter().filter_map(|c| c.last().map(|p| p.0)).fold(f64::MAX, f64::min);
    if end <= start {
        return curves.first().map(|c| c.iter().map(|p| (p.0, p.1, 0.0)).collect()).unwrap_or_default();
    }
    (0..=60)
        .map(|i| {
            let x = start + (end - start) * i as f64 / 60.0;
            let ys: Vec<f64> = curves.iter().map(|c| at(c, x)).collect();
            let m = ys.iter().sum::<f64>() / ys.len() as f64;
            let sd = (ys.iter().map(|y| (y - m).powi(2)).sum::<f64>() / ys.len() as f64).sqrt();
            (x, m, sd)
        })
        .collect()
}

/// Draws return, goals reached and % of goals reached over env steps, one line per group (its
/// runs averaged, ±1 std shaded) into `out`. Returns the files written.
pub fn learning_curves(groups: &[Group], out: &Path) -> Result<Vec<PathBuf>> {
    use plotters::prelude::*;
    if groups.iter().all(|g| g.runs.is_empty()) {
        bail!("give at least one run directory");
    }
    fonts();
    std::fs::create_dir_all(out)?;
    let mut written = Vec::new();
    for (metric, label, file) in [
        ("return_mean", "episode return", "curve_return.png"),
        ("goals_reached_mean", "goals reached per episode", "curve_goals.png"),
        ("goals_reached_pct", "goals reached (% of goals set)", "curve_goals_pct.png"),
    ] {
        let mut series = Vec::new();
        for g in groups {
            let curves = g.runs.iter().map(|r| curve(r, metric)).collect::<Result<Vec<_>>>()?;
            let b = band(&curves);
            if !b.is_empty() {
                let name = if g.runs.len() > 1 {
                    format!("{} (mean ± std of {})", g.name, g.runs.len())
                } else {
                    g.name.clone()
                };
                series.push((name, b));
            }
        }
        if series.is_empty() {
            continue;
        }
        let pts = series.iter().flat_map(|s| &s.1);
        let (mut x_max, mut y_min, mut y_max) = (1.0f64, f64::MAX, f64::MIN);
        for p in pts {
            x_max = x_max.max(p.0);
            y_min = y_min.min(p.1 - p.2);
            y_max = y_max.max(p.1 + p.2);
        }
        let pad = ((y_max - y_min) * 0.1).max(0.1);
        let path = out.join(file);
        {
            let root = BitMapBackend::new(&path, (900, 540)).into_drawing_area();
            root.fill(&WHITE)?;
            let mut chart = ChartBuilder::on(&root)
                .caption(label, ("sans-serif", 26))
                .margin(16)
                .x_label_area_size(44)
                .y_label_area_size(64)
                .build_cartesian_2d(0.0..x_max, (y_min - pad)..(y_max + pad))?;
            chart.configure_mesh().x_desc("environment steps").y_desc(label).draw()?;
            for (i, (name, b)) in series.iter().enumerate() {
                let color = Palette99::pick(i).to_rgba();
                let upper = b.iter().map(|p| (p.0, p.1 + p.2));
                let lower = b.iter().rev().map(|p| (p.0, p.1 - p.2));
                chart.draw_series(std::iter::once(Polygon::new(
                    upper.chain(lower).collect::<Vec<_>>(),
                    color.mix(0.2).filled(),
                )))?;
                chart
                    .draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), color.stroke_width(2)))?
                    .label(name.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
            }
            chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
            root.present()?;
        }
        written.push(path);
    }
    Ok(written)
}
