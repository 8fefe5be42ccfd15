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

/// Draws return and goals reached over env steps for each run into `out` (default: the first
/// run directory). Returns the files written.
pub fn learning_curves(runs: &[PathBuf], out: Option<&Path>) -> Result<Vec<PathBuf>> {
    use plotters::prelude::*;
    if runs.is_empty() {
        bail!("give at least one run directory");
    }
    fonts();
    let out_dir = out.map(Path::to_path_buf).unwrap_or_else(|| runs[0].clone());
    std::fs::create_dir_all(&out_dir)?;
    let mut written = Vec::new();
    for (metric, label, file) in [
        ("return_mean", "episode return", "curve_return.png"),
        ("goals_reached_mean", "goals reached per episode", "curve_goals.png"),
    ] {
        let mut series = Vec::new();
        for r in runs {
            let (h, rows) = read_metrics(r)?;
            let x = column(&rows, &h, "env_steps");
            let y = column(&rows, &h, metric);
            let pts: Vec<(f64, f64)> = x.iter().zip(&y).filter_map(|(a, b)| Some(((*a)?, (*b)?))).collect();
            series.push((r.file_name().and_then(|n| n.to_str()).unwrap_or("run").to_string(), pts));
        }
        let all: Vec<&(f64, f64)> = series.iter().flat_map(|s| &s.1).collect();
        if all.is_empty() {
            continue;
        }
        let (x_max, y_min, y_max) = all
            .iter()
            .fold((1.0f64, f64::MAX, f64::MIN), |(a, b, c), p| (a.max(p.0), b.min(p.1), c.max(p.1)));
        let pad = ((y_max - y_min) * 0.1).max(0.1);
        let path = out_dir.join(file);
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
            for (i, (name, pts)) in series.iter().enumerate() {
                let color = Palette99::pick(i).to_rgba();
                chart
                    .draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?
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
