//! Figures drawn with plotters into PNG files. Text goes through plotters' `ab_glyph` feature
//! with DejaVu Sans shipped in `assets/`, so no fontconfig/freetype is needed.

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// One column of a metrics.csv.
fn column(rows: &[Vec<String>], header: &[String], name: &str) -> Vec<Option<f64>> {
    let Some(i) = header.iter().position(|h| h == name) else { return vec![] };
    rows.iter().map(|r| r.get(i).and_then(|v| v.parse().ok())).collect()
}

/// A run's `file` (metrics.csv or eval.csv) as header and rows.
fn read_csv(dir: &Path, file: &str) -> Result<(Vec<String>, Vec<Vec<String>>)> {
    let path = dir.join(file);
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .with_context(|| format!("empty {}", path.display()))?
        .split(',')
        .map(String::from)
        .collect();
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

type Canvas<'a> =
    plotters::drawing::DrawingArea<plotters::backend::BitMapBackend<'a>, plotters::coord::Shift>;

/// Draws one `size` PNG at `out/name` (white, with the bundled font) and returns its path.
fn figure(
    out: &Path,
    name: &str,
    size: (u32, u32),
    draw: impl FnOnce(&Canvas) -> Result<()>,
) -> Result<PathBuf> {
    use plotters::prelude::*;
    fonts();
    std::fs::create_dir_all(out)?;
    let path = out.join(name);
    {
        let root = BitMapBackend::new(&path, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    Ok(path)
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

/// A run's name in a legend: the last components of its path that tell it from the other
/// `runs` (`seed-1`, or `ant_push/seed-1` beside another `seed-1`).
pub fn run_name(run: &Path, runs: &[PathBuf]) -> String {
    let parts: Vec<String> = run.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
    let tail = |p: &[String], n: usize| p[p.len().saturating_sub(n)..].join("/");
    let others: Vec<Vec<String>> = runs
        .iter()
        .filter(|o| o.as_path() != run)
        .map(|o| o.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect())
        .collect();
    (1..=parts.len())
        .map(|n| tail(&parts, n))
        .find(|name| others.iter().all(|o| tail(o, name.matches('/').count() + 1) != *name))
        .unwrap_or_else(|| run.display().to_string())
}

/// `metric` of `file` over its column `x` (scaled by `x_scale`) for one run. A run without
/// `eval.csv` (no periodic evaluation) has no evaluation curve.
fn curve(dir: &Path, file: &str, x: &str, x_scale: f64, metric: &str) -> Result<Vec<(f64, f64)>> {
    if file == "eval.csv" && !dir.join(file).exists() {
        return Ok(Vec::new());
    }
    let (h, rows) = read_csv(dir, file)?;
    let xs = column(&rows, &h, x);
    let y = column(&rows, &h, metric);
    Ok(xs.iter().zip(&y).filter_map(|(a, b)| Some(((*a)? * x_scale, (*b)?))).collect())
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

/// A curve's points: (x, mean, std) over the runs of a group.
type Band = Vec<(f64, f64, f64)>;

/// Mean and std of a group's curves at every x where one of them has a point, from the latest
/// start to the earliest end. Runs evaluated on one schedule are then averaged at their own
/// evaluations, and a single run is drawn exactly: a resampled grid would cut the peaks that
/// HIRO's statistic (the best evaluation) reads.
fn band(curves: &[Vec<(f64, f64)>]) -> Band {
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
    let mut xs: Vec<f64> =
        curves.iter().flat_map(|c| c.iter().map(|p| p.0)).filter(|x| (start..=end).contains(x)).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    xs.into_iter()
        .map(|x| {
            let ys: Vec<f64> = curves.iter().map(|c| at(c, x)).collect();
            let m = ys.iter().sum::<f64>() / ys.len() as f64;
            let sd = (ys.iter().map(|y| (y - m).powi(2)).sum::<f64>() / ys.len() as f64).sqrt();
            (x, m, sd)
        })
        .collect()
}

/// Draws return, goals reached, % of goals reached, apples collected (gather), successes and
/// episodes that moved a block (targets) over env steps and over wall time, and the periodic
/// evaluation's where there is one, one line per group (its runs averaged, ±1 std shaded) into
/// `out`. Returns the files written.
pub fn learning_curves(groups: &[Group], out: &Path) -> Result<Vec<PathBuf>> {
    if groups.iter().all(|g| g.runs.is_empty()) {
        bail!("give at least one run directory");
    }
    let mut written = Vec::new();
    // (file, column, label, figure, drawn only where some run's column is not all zero: tasks
    // without apples leave `apples_mean` at zero)
    let metrics = [
        ("metrics.csv", "return_mean", "episode return", "curve_return", false),
        ("metrics.csv", "goals_reached_mean", "goals reached per episode", "curve_goals", false),
        ("metrics.csv", "goals_reached_pct", "goals reached (% of goals set)", "curve_goals_pct", false),
        ("metrics.csv", "apples_mean", "apples collected per episode", "curve_apples", true),
        ("eval.csv", "return_mean", "evaluation return (mean policy)", "curve_eval_return", false),
        (
            "eval.csv",
            "goals_reached_mean",
            "evaluation goals per episode (mean policy)",
            "curve_eval_goals",
            false,
        ),
        ("metrics.csv", "success_pct", "training episodes succeeded (%)", "curve_success", true),
        ("eval.csv", "success_pct", "evaluation success rate (%, mean policy)", "curve_eval_success", true),
        (
            "metrics.csv",
            "block_moved_pct",
            "training episodes that moved a block (%)",
            "curve_block_moved",
            true,
        ),
        (
            "eval.csv",
            "block_moved_pct",
            "evaluation episodes that moved a block (%)",
            "curve_eval_block_moved",
            true,
        ),
    ];
    let axes = [
        (["env_steps", "env_steps_trained"], 1.0, "environment steps", ""),
        (["wall_s", "checkpoint_wall_s"], 1.0 / 60.0, "wall time (minutes)", "_time"),
    ];
    for ((csv, metric, label, file, only_nonzero), (x_cols, x_scale, x_desc, suffix)) in
        metrics.iter().flat_map(|m| axes.iter().map(move |a| (m, a)))
    {
        let x_col = if *csv == "eval.csv" { x_cols[1] } else { x_cols[0] };
        let mut series = Vec::new();
        for g in groups {
            let curves =
                g.runs.iter().map(|r| curve(r, csv, x_col, *x_scale, metric)).collect::<Result<Vec<_>>>()?;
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
        let all_zero = series.iter().all(|(_, b)| b.iter().all(|p| p.1 == 0.0));
        if series.is_empty() || (*only_nonzero && all_zero) {
            continue;
        }
        let path = figure(out, &format!("{file}{suffix}.png"), (900, 540), |root| {
            draw_bands(root, label, x_desc, &series)
        })?;
        written.push(path);
    }
    Ok(written)
}

/// One figure of `series` (name, points of (x, mean, std)), each a line with its ±1 std band.
fn draw_bands(root: &Canvas, label: &str, x_desc: &str, series: &[(String, Band)]) -> Result<()> {
    use plotters::prelude::*;
    let pts = series.iter().flat_map(|s| &s.1);
    let (mut x_max, mut y_min, mut y_max) = (1.0f64, f64::MAX, f64::MIN);
    for p in pts {
        x_max = x_max.max(p.0);
        y_min = y_min.min(p.1 - p.2);
        y_max = y_max.max(p.1 + p.2);
    }
    let pad = ((y_max - y_min) * 0.1).max(0.1);
    let mut chart = ChartBuilder::on(root)
        .caption(label, ("sans-serif", 26))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..x_max, (y_min - pad)..(y_max + pad))?;
    chart.configure_mesh().x_desc(x_desc).y_desc(label).draw()?;
    for (i, (name, b)) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let upper = b.iter().map(|p| (p.0, p.1 + p.2));
        let lower = b.iter().rev().map(|p| (p.0, p.1 - p.2));
        chart.draw_series(std::iter::once(Polygon::new(
            upper.chain(lower).collect::<Vec<_>>(),
            color.mix(0.2).filled(),
        )))?;
        // A dense line drawn 2 px wide overshoots its sharp spikes (the joins' mitres).
        let width = if b.len() > 200 { 1 } else { 2 };
        chart
            .draw_series(LineSeries::new(b.iter().map(|p| (p.0, p.1)), color.stroke_width(width)))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    Ok(())
}

/// Blue (low) → red (high) for u in [0, 1].
fn heat(u: f64) -> plotters::style::RGBColor {
    let u = u.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64, t: f64| (a + (b - a) * t) as u8;
    // Three stops: dark blue, pale yellow, dark red.
    let (a, b, t) = if u < 0.5 {
        ((49.0, 54.0, 149.0), (255.0, 255.0, 191.0), u * 2.0)
    } else {
        ((255.0, 255.0, 191.0), (165.0, 0.0, 38.0), u * 2.0 - 1.0)
    };
    plotters::style::RGBColor(lerp(a.0, b.0, t), lerp(a.1, b.1, t), lerp(a.2, b.2, t))
}

/// Reads a trace written by `goalrl eval --trace`.
pub fn read_trace(path: &Path) -> Result<goalrl_actor::trace::Trace> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let t: goalrl_actor::trace::Trace =
        serde_json::from_str(&text).with_context(|| format!("{} is not a goalrl trace", path.display()))?;
    if t.steps.is_empty() {
        bail!("{} holds no steps", path.display());
    }
    Ok(t)
}

/// The episode's path with its goals and objects (thesis fig. 5.4 left, 5.9): x-y for a 2-D
/// body, x over time for a 1-D one. Returns the file written.
pub fn trajectory(t: &goalrl_actor::trace::Trace, out: &Path) -> Result<PathBuf> {
    // 740 × 760 leaves a plotting area about square (the y labels' 56 px beside, the caption and
    // x labels' ~110 px below and above), so that x and y share one scale: the success radius
    // draws as a circle and the maze's cells as squares.
    figure(out, "trajectory.png", (740, 760), |root| draw_trajectory(t, root))
}

/// A 1-D body's episode: its position and each goal over time.
fn draw_trajectory_1d(
    t: &goalrl_actor::trace::Trace,
    goals: &[(usize, &Vec<f64>)],
    caption: String,
    root: &Canvas,
) -> Result<()> {
    use plotters::prelude::*;
    let ys = t.steps.iter().map(|s| s.pos[0]).chain(goals.iter().map(|g| g.1[0]));
    let (lo, hi) = ys.fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
    let pad = ((hi - lo) * 0.05).max(0.5);
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t.steps.len() as f64, (lo - pad)..(hi + pad))?;
    chart.configure_mesh().x_desc("step").y_desc("x position (m)").draw()?;
    chart
        .draw_series(LineSeries::new(
            t.steps.iter().enumerate().map(|(i, s)| (i as f64, s.pos[0])),
            BLUE.stroke_width(2),
        ))?
        .label("body")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], BLUE.stroke_width(2)));
    chart
        .draw_series(goals.iter().map(|(i, g)| Circle::new((*i as f64, g[0]), 1, RED.filled())))?
        .label("goal")
        .legend(|(x, y)| Circle::new((x + 9, y), 3, RED.filled()));
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    Ok(())
}

fn draw_trajectory(t: &goalrl_actor::trace::Trace, root: &Canvas) -> Result<()> {
    use goalrl_actor::task::ObjectKind;
    use plotters::prelude::*;
    let goals: Vec<(usize, &Vec<f64>)> =
        t.steps.iter().enumerate().filter_map(|(i, s)| s.goal_world.as_ref().map(|g| (i, g))).collect();
    let caption = trajectory_caption(t);
    if t.steps[0].pos.len() == 1 {
        return draw_trajectory_1d(t, &goals, caption, root);
    }
    let r = t
        .steps
        .iter()
        .flat_map(|s| s.pos.iter().copied())
        .chain(t.objects.iter().flat_map(|o| o.pos))
        .chain(t.arena.iter().flat_map(|c| c.rect))
        .fold(1.0f64, |m, v| m.max(v.abs()))
        * 1.05;
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(-r..r, -r..r)?;
    chart.configure_mesh().x_desc("x").y_desc("y").draw()?;
    draw_arena(t, &mut chart)?;
    let n = t.steps.len().max(2) as f64;
    // The path, coloured from blue (start) to red (end).
    chart.draw_series(t.steps.windows(2).enumerate().map(|(i, w)| {
        PathElement::new(
            vec![(w[0].pos[0], w[0].pos[1]), (w[1].pos[0], w[1].pos[1])],
            heat(i as f64 / n).stroke_width(2),
        )
    }))?;
    chart
        .draw_series(std::iter::once(Circle::new((t.steps[0].pos[0], t.steps[0].pos[1]), 6, BLACK.filled())))?
        .label("start")
        .legend(|(x, y)| Circle::new((x + 9, y), 5, BLACK.filled()));
    for (kind, colour, name) in
        [(ObjectKind::Apple, RGBColor(0, 150, 0), "apple"), (ObjectKind::Bomb, RGBColor(200, 0, 0), "bomb")]
    {
        let objs: Vec<_> = t.objects.iter().filter(|o| o.kind == kind).collect();
        if objs.is_empty() {
            continue;
        }
        chart
            .draw_series(objs.iter().map(|o| {
                let style = if o.collected_at.is_some() { colour.filled() } else { colour.stroke_width(2) };
                Circle::new((o.pos[0], o.pos[1]), 8, style)
            }))?
            .label(format!("{name} (filled: collected)"))
            .legend(move |(x, y)| Circle::new((x + 9, y), 6, colour.filled()));
        chart.draw_series(objs.iter().filter_map(|o| {
            o.collected_at.map(|s| {
                Text::new(format!("t={s}"), (o.pos[0] + r * 0.02, o.pos[1] + r * 0.02), ("sans-serif", 14))
            })
        }))?;
    }
    // Goals, drawn over the objects: one cross where each new goal was set.
    let mut last: Option<&Vec<f64>> = None;
    let mut crosses = Vec::new();
    for (_, g) in &goals {
        if last != Some(*g) {
            crosses.push((g[0], g[1]));
        }
        last = Some(*g);
    }
    chart
        .draw_series(crosses.iter().map(|&p| Cross::new(p, 5, MAGENTA.stroke_width(2))))?
        .label("goal")
        .legend(|(x, y)| Cross::new((x + 9, y), 5, MAGENTA.stroke_width(2)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// What a trajectory's caption says: objects caught, goals reached, or how far from its target
/// a HIRO task's episode ended.
fn trajectory_caption(t: &goalrl_actor::trace::Trace) -> String {
    use goalrl_actor::task::ObjectKind;
    let (body, n) = (&t.body, t.steps.len());
    let caught = |kind| t.objects.iter().filter(|o| o.kind == kind && o.collected_at.is_some()).count();
    if let Some((g, radius)) = &t.target {
        let p = &t.steps.last().expect("a trace has steps").pos;
        let d = g.iter().zip(p).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
        return format!("{body}: {n} steps, ends {d:.1} from the target (success < {radius})");
    }
    if t.objects.is_empty() {
        let reached = t.steps.iter().filter(|s| s.reached).count();
        return format!("{body} episode: {n} steps, {reached} goals reached");
    }
    let (apples, bombs) = (caught(ObjectKind::Apple), caught(ObjectKind::Bomb));
    format!("{body} episode: {n} steps, {apples} apples, {bombs} bombs")
}

type XyChart<'a, 'b> = plotters::chart::ChartContext<
    'a,
    plotters::backend::BitMapBackend<'b>,
    plotters::coord::cartesian::Cartesian2d<
        plotters::coord::types::RangedCoordf64,
        plotters::coord::types::RangedCoordf64,
    >,
>;

/// A HIRO arena's cells and the target's success region, under the path.
fn draw_arena(t: &goalrl_actor::trace::Trace, chart: &mut XyChart) -> Result<()> {
    use plotters::prelude::*;
    // HIRO's arenas under the path: walls grey, chasms blue, movable blocks (at their start) red,
    // outlined where the episode left them.
    let (start, end): (Vec<_>, Vec<_>) = t.arena.iter().partition(|c| c.kind != "block_end");
    chart.draw_series(start.into_iter().map(|c| {
        let colour = match c.kind.as_str() {
            "wall" => RGBColor(110, 110, 110).filled(),
            "chasm" => RGBColor(150, 190, 235).filled(),
            _ => RGBColor(230, 120, 120).filled(),
        };
        Rectangle::new([(c.rect[0], c.rect[1]), (c.rect[2], c.rect[3])], colour)
    }))?;
    if !end.is_empty() {
        let outline = RGBColor(200, 0, 0).stroke_width(3);
        chart
            .draw_series(
                end.into_iter()
                    .map(|c| Rectangle::new([(c.rect[0], c.rect[1]), (c.rect[2], c.rect[3])], outline)),
            )?
            .label("block at the end")
            .legend(move |(x, y)| Rectangle::new([(x + 3, y - 5), (x + 15, y + 5)], outline));
    }
    if let Some((g, radius)) = &t.target {
        // The success region: within `radius` of the target (its x-y; Fall's z is not drawn).
        let ring: Vec<(f64, f64)> = (0..=64)
            .map(|i| i as f64 * std::f64::consts::TAU / 64.0)
            .map(|a| (g[0] + radius * a.cos(), g[1] + radius * a.sin()))
            .collect();
        chart
            .draw_series(std::iter::once(PathElement::new(ring, RGBColor(0, 150, 0).stroke_width(2))))?
            .label("target, success radius")
            .legend(|(x, y)| Circle::new((x + 9, y), 5, RGBColor(0, 150, 0).stroke_width(2)));
    }
    Ok(())
}

/// πS's attention weights over the episode, one row per state part, with the steps where an
/// apple (green) or a bomb (red) was collected (thesis fig. 5.11). Returns the file written.
pub fn attention(t: &goalrl_actor::trace::Trace, out: &Path) -> Result<PathBuf> {
    let parts = t.steps[0].weights.len();
    if parts == 0 {
        bail!("the trace has no attention weights (its agent does not use attention)");
    }
    figure(out, "attention.png", (1000, 560), |root| draw_attention(t, parts, root))
}

fn draw_attention(t: &goalrl_actor::trace::Trace, parts: usize, root: &Canvas) -> Result<()> {
    use goalrl_actor::task::ObjectKind;
    use plotters::prelude::*;
    let steps = t.steps.len();
    let names: Vec<String> =
        (0..parts).map(|j| t.parts.get(j).cloned().unwrap_or_else(|| format!("part {j}"))).collect();
    let mut chart = ChartBuilder::on(root)
        .caption("attention weights over an episode (dark: high)", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(90)
        .build_cartesian_2d(0.0..steps as f64, -0.5..parts as f64 - 0.5)?; // integer y = row centre
    let label_names = names.clone();
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("step")
        .y_labels(parts)
        .y_label_formatter(&move |y| {
            let j = parts as f64 - 1.0 - y.round();
            label_names.get(j as usize).cloned().unwrap_or_default()
        })
        .draw()?;
    // Row j from the top; darker is a larger weight.
    chart.draw_series(t.steps.iter().enumerate().flat_map(|(i, s)| {
        s.weights.iter().enumerate().map(move |(j, &w)| {
            let row = (parts - 1 - j) as f64;
            let v = (255.0 * (1.0 - w.clamp(0.0, 1.0) as f64)) as u8;
            Rectangle::new([(i as f64, row - 0.5), (i as f64 + 1.0, row + 0.5)], RGBColor(v, v, 255).filled())
        })
    }))?;
    for (kind, colour, name) in [
        (ObjectKind::Apple, RGBColor(0, 150, 0), "apple collected"),
        (ObjectKind::Bomb, RED, "bomb collected"),
    ] {
        let at: Vec<usize> =
            t.objects.iter().filter(|o| o.kind == kind).filter_map(|o| o.collected_at).collect();
        chart
            .draw_series(at.iter().map(|&s| {
                PathElement::new(
                    vec![(s as f64, -0.5), (s as f64, parts as f64 - 0.5)],
                    colour.stroke_width(2),
                )
            }))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

/// πR's value over the map for the goal at the origin (thesis fig. 5.4 right).
pub fn value_map(m: &crate::eval::ValueMap, out: &Path) -> Result<PathBuf> {
    figure(out, "value_map.png", (900, 760), |root| draw_value_map(m, root))
}

fn draw_value_map(m: &crate::eval::ValueMap, root: &Canvas) -> Result<()> {
    use plotters::prelude::*;
    let (main, bar) = root.split_horizontally(790);
    let (lo, hi) = m.values.iter().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let span = (hi - lo).max(1e-6) as f64;
    let (r, n) = (m.range, m.n);
    let cell = 2.0 * r / (n - 1) as f64;
    let mut chart = ChartBuilder::on(&main)
        .caption("πR value, body at rest, goal at the origin (+)", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d(-r - cell / 2.0..r + cell / 2.0, -r - cell / 2.0..r + cell / 2.0)?;
    chart.configure_mesh().disable_mesh().x_desc("x").y_desc("y").draw()?;
    chart.draw_series(m.values.iter().enumerate().map(|(i, &v)| {
        let (x, y) = (-r + cell * (i % n) as f64, -r + cell * (i / n) as f64);
        let c = heat((v - lo) as f64 / span);
        Rectangle::new([(x - cell / 2.0, y - cell / 2.0), (x + cell / 2.0, y + cell / 2.0)], c.filled())
    }))?;
    chart.draw_series(std::iter::once(Cross::new((0.0, 0.0), 8, BLACK.stroke_width(3))))?;
    let mut scale = ChartBuilder::on(&bar)
        .margin_top(56)
        .margin_bottom(60)
        .y_label_area_size(56)
        .build_cartesian_2d(0.0..1.0, lo as f64..hi as f64)?;
    scale
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc("V")
        .axis_desc_style(("sans-serif", 18))
        .label_style(("sans-serif", 13))
        .draw()?;
    scale.draw_series((0..100).map(|i| {
        let (a, b) = (lo as f64 + span * i as f64 / 100.0, lo as f64 + span * (i + 1) as f64 / 100.0);
        Rectangle::new([(0.0, a), (1.0, b)], heat(i as f64 / 100.0).filled())
    }))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{band, run_name};
    use std::path::PathBuf;

    #[test]
    fn a_runs_name_is_the_shortest_tail_that_tells_it_apart() {
        let runs: Vec<PathBuf> = ["runs/hiro/push/seed-1", "runs/hiro/maze/seed-2", "runs/hiro/maze/seed-1"]
            .map(PathBuf::from)
            .into();
        let names: Vec<String> = runs.iter().map(|r| run_name(r, &runs)).collect();
        assert_eq!(names, ["push/seed-1", "seed-2", "maze/seed-1"]);
        assert_eq!(run_name(&runs[0], &runs[..1]), "seed-1");
    }

    /// A band keeps every evaluation's value: one run exactly, and runs on one schedule as their
    /// mean ± std at each point (a resampled grid would cut a lone peak such as 94% at 4 M).
    #[test]
    fn a_band_keeps_each_runs_points() {
        let one = vec![(0.0, 0.0), (3.5, 38.0), (4.0, 94.0), (4.5, 48.0)];
        let b = band(std::slice::from_ref(&one));
        assert_eq!(b, one.iter().map(|&(x, y)| (x, y, 0.0)).collect::<Vec<_>>());
        let other = vec![(0.0, 0.0), (3.5, 0.0), (4.0, 6.0), (4.5, 12.0), (5.0, 0.0)];
        let b = band(&[one, other]);
        assert_eq!(b.len(), 4, "up to the shorter run's end: {b:?}");
        assert_eq!(b[2], (4.0, 50.0, 44.0));
        // A point of one run only is averaged with the other run interpolated there.
        let b = band(&[vec![(0.0, 0.0), (2.0, 2.0)], vec![(0.0, 0.0), (1.0, 4.0), (2.0, 0.0)]]);
        assert_eq!(b, vec![(0.0, 0.0, 0.0), (1.0, 2.5, 1.5), (2.0, 1.0, 1.0)]);
    }
}
