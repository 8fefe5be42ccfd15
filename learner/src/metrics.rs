//! `metrics.csv`: one row per report interval, and the running episode statistics behind it;
//! the same rows as TensorBoard scalars (`train/<column>` at the env steps trained), with the
//! run's config as text, in an event file beside it.

use crate::learner::{Counters, UpdateStats};
use goalrl_protocol::EpisodeStats;
use goalrl_tensorboard::EventWriter;
use std::io::Write;
use std::path::Path;

/// Episode and update statistics of one report interval.
#[derive(Clone, Debug, Default)]
pub struct Window {
    pub episodes: u64,
    ret: f64,
    goals_set: f64,
    goals_reached: f64,
    apples: f64,
    bombs: f64,
    /// Episodes the task counted a success (HIRO's targets).
    successes: f64,
    /// Sum of the episodes' block shifts, and the episodes that moved a block (AntPush, AntFall).
    block_shift: f64,
    blocks_moved: f64,
    /// Sums over πR updates (lag, losses, entropy) and their count.
    lag: f64,
    policy_loss: f64,
    value_loss: f64,
    entropy: f64,
    reacher_updates: u64,
    /// Sums over πS updates and their count.
    setter_policy_loss: f64,
    setter_value_loss: f64,
    setter_updates: u64,
}

/// Sum ÷ count, NaN (an empty cell) when nothing was counted.
fn per(sum: f64, n: u64) -> f64 {
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

impl Window {
    pub fn update(&mut self, u: &UpdateStats) {
        let l = &u.loss;
        if u.setter {
            self.setter_policy_loss += l.policy_loss as f64;
            self.setter_value_loss += l.value_loss as f64;
            self.setter_updates += 1;
        } else {
            self.lag += u.lag_mean as f64;
            self.policy_loss += l.policy_loss as f64;
            self.value_loss += l.value_loss as f64;
            self.entropy += l.entropy as f64;
            self.reacher_updates += 1;
        }
    }

    pub fn episode(&mut self, s: &EpisodeStats) {
        self.episodes += 1;
        self.ret += s.ret;
        self.goals_set += s.goals_set as f64;
        self.goals_reached += s.goals_reached as f64;
        self.apples += s.apples as f64;
        self.bombs += s.bombs as f64;
        self.successes += s.success as f64;
        self.block_shift += s.block_shift as f64;
        self.blocks_moved += s.moved_a_block() as u8 as f64;
    }

    fn mean(&self, x: f64) -> f64 {
        per(x, self.episodes)
    }

    pub fn return_mean(&self) -> f64 {
        self.mean(self.ret)
    }
    pub fn goals_set_mean(&self) -> f64 {
        self.mean(self.goals_set)
    }
    pub fn goals_reached_mean(&self) -> f64 {
        self.mean(self.goals_reached)
    }
    pub fn goals_reached_pct(&self) -> f64 {
        if self.goals_set > 0.0 { 100.0 * self.goals_reached / self.goals_set } else { f64::NAN }
    }
    pub fn apples_mean(&self) -> f64 {
        self.mean(self.apples)
    }
    pub fn bombs_mean(&self) -> f64 {
        self.mean(self.bombs)
    }
    pub fn success_pct(&self) -> f64 {
        100.0 * self.mean(self.successes)
    }
    pub fn block_shift_mean(&self) -> f64 {
        self.mean(self.block_shift)
    }
    pub fn block_moved_pct(&self) -> f64 {
        100.0 * self.mean(self.blocks_moved)
    }
    pub fn lag_mean(&self) -> f64 {
        per(self.lag, self.reacher_updates)
    }
}

/// What one row of `metrics.csv` is made of.
pub struct Report<'a> {
    pub wall_s: f64,
    /// Trained env steps and updates per second over the interval.
    pub steps_per_s: f64,
    pub updates_per_s: f64,
    pub counters: &'a Counters,
    pub window: &'a Window,
    /// The learning rate's factor at the report (`optimizer.anneal`).
    pub lr_scale: f64,
}

type Column = (&'static str, fn(&Report) -> f64);

/// Every column, name and value together so the header and the rows cannot drift apart.
/// `env_steps` and `steps_per_s` count only fragments trained on; `fragments_trained`,
/// `dropped_stale`, `dropped_mismatch` and `skipped` (non-finite updates) are run totals.
const COLUMNS: &[Column] = &[
    ("wall_s", |r| r.wall_s),
    ("env_steps", |r| r.counters.env_steps as f64),
    ("steps_per_s", |r| r.steps_per_s),
    ("updates", |r| r.counters.version as f64),
    ("reacher_updates", |r| r.counters.reacher_updates as f64),
    ("setter_updates", |r| r.counters.setter_updates as f64),
    ("lag_mean", |r| r.window.lag_mean()),
    ("episodes", |r| r.window.episodes as f64),
    ("return_mean", |r| r.window.return_mean()),
    ("goals_set_mean", |r| r.window.goals_set_mean()),
    ("goals_reached_mean", |r| r.window.goals_reached_mean()),
    ("goals_reached_pct", |r| r.window.goals_reached_pct()),
    ("apples_mean", |r| r.window.apples_mean()),
    ("bombs_mean", |r| r.window.bombs_mean()),
    ("policy_loss", |r| per(r.window.policy_loss, r.window.reacher_updates)),
    ("value_loss", |r| per(r.window.value_loss, r.window.reacher_updates)),
    ("entropy", |r| per(r.window.entropy, r.window.reacher_updates)),
    ("setter_policy_loss", |r| per(r.window.setter_policy_loss, r.window.setter_updates)),
    ("setter_value_loss", |r| per(r.window.setter_value_loss, r.window.setter_updates)),
    ("fragments_trained", |r| r.counters.fragments_trained as f64),
    ("dropped_stale", |r| r.counters.dropped_stale as f64),
    ("dropped_mismatch", |r| r.counters.dropped_mismatch as f64),
    ("skipped", |r| r.counters.skipped_updates as f64),
    // Newer columns last (a resumed run's older metrics.csv keeps its own, [`MetricsWriter`]).
    ("success_pct", |r| r.window.success_pct()),
    ("lr_scale", |r| r.lr_scale),
    ("block_shift_mean", |r| r.window.block_shift_mean()),
    ("block_moved_pct", |r| r.window.block_moved_pct()),
];

/// The header line of `metrics.csv`.
pub fn header() -> String {
    COLUMNS.iter().map(|c| c.0).collect::<Vec<_>>().join(",")
}

impl Report<'_> {
    /// The terminal's progress line; "—" where the interval had nothing to average.
    pub fn progress_line(&self) -> String {
        let (c, w) = (self.counters, self.window);
        let f = |v: f64, prec: usize| if v.is_finite() { format!("{v:.prec$}") } else { "—".into() };
        let drops = if c.dropped_stale + c.dropped_mismatch > 0 {
            format!(" | dropped {} stale, {} mismatched", c.dropped_stale, c.dropped_mismatch)
        } else {
            String::new()
        };
        format!(
            "steps {} ({:.0}/s trained) | updates {} ({:.1}/s) | lag {} | episodes {} | return {} | goals reached {} ({}%) | apples {} bombs {} | success {}%{drops}",
            c.env_steps,
            self.steps_per_s,
            c.version,
            self.updates_per_s,
            f(w.lag_mean(), 2),
            w.episodes,
            f(w.return_mean(), 3),
            f(w.goals_reached_mean(), 2),
            f(w.goals_reached_pct(), 0),
            f(w.apples_mean(), 2),
            f(w.bombs_mean(), 2),
            f(w.success_pct(), 0)
        )
    }
}

/// Appends rows to `metrics.csv` (header written when the file is new) and to a new
/// TensorBoard event file in the same directory (one per session of a resumed run). A file an
/// earlier version began (a resumed run) keeps its own columns: those it lacks are left out,
/// those no longer known are left empty, so that every row matches its header.
pub struct MetricsWriter {
    file: std::fs::File,
    /// The file's columns, as indices into [`COLUMNS`] (`None`: a column no longer known).
    columns: Vec<Option<usize>>,
    events: EventWriter,
    /// `train/<column>` for each of [`COLUMNS`].
    tags: Vec<String>,
}

impl MetricsWriter {
    /// Opens `path`; the event file starts with the directory's `config.toml`, if any, as the
    /// text `config` at env step `env_steps`.
    pub fn open(path: &Path, env_steps: u64) -> std::io::Result<Self> {
        let existing = std::fs::read_to_string(path).ok();
        let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
        let columns = match existing.as_deref().and_then(|t| t.lines().next()) {
            Some(head) => head.split(',').map(|name| COLUMNS.iter().position(|c| c.0 == name)).collect(),
            None => {
                writeln!(file, "{}", header())?;
                (0..COLUMNS.len()).map(Some).collect()
            }
        };
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut events = EventWriter::create(dir)?;
        if let Ok(config) = std::fs::read_to_string(dir.join("config.toml")) {
            // Indented: Markdown's code block, so TensorBoard shows the TOML as written.
            let block: String = config.lines().map(|l| format!("    {l}\n")).collect();
            events.text(goalrl_tensorboard::now(), env_steps as i64, "config", &block)?;
            events.flush()?;
        }
        let tags = COLUMNS.iter().map(|(name, _)| format!("train/{name}")).collect();
        Ok(Self { file, columns, events, tags })
    }

    /// Appends one row (NaN as an empty cell) and its scalars, and flushes both.
    pub fn write(&mut self, r: &Report) -> std::io::Result<()> {
        let line: Vec<String> = self
            .columns
            .iter()
            .map(|c| {
                let v = c.map_or(f64::NAN, |i| (COLUMNS[i].1)(r));
                if v.is_nan() { String::new() } else { format!("{v}") }
            })
            .collect();
        writeln!(self.file, "{}", line.join(","))?;
        self.file.flush()?;
        let scalars: Vec<(&str, f64)> =
            self.tags.iter().zip(COLUMNS).map(|(t, (_, value))| (t.as_str(), value(r))).collect();
        self.events.scalars(goalrl_tensorboard::now(), r.counters.env_steps as i64, &scalars)?;
        self.events.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_has_one_cell_per_header_column_and_empty_cells_for_nothing_to_average() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        let counters = Counters { env_steps: 1000, dropped_stale: 3, ..Default::default() };
        let window = Window::default();
        let report = Report {
            wall_s: 1.5,
            steps_per_s: 10.0,
            updates_per_s: 0.0,
            counters: &counters,
            window: &window,
            lr_scale: 0.25,
        };
        MetricsWriter::open(&path, 0).unwrap().write(&report).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        let (head, row): (Vec<&str>, Vec<&str>) =
            (lines[0].split(',').collect(), lines[1].split(',').collect());
        assert_eq!(head.len(), row.len());
        let cell = |name: &str| row[head.iter().position(|h| *h == name).unwrap()];
        assert_eq!((cell("env_steps"), cell("dropped_stale"), cell("return_mean")), ("1000", "3", ""));
        assert_eq!(cell("lr_scale").parse::<f64>().unwrap(), 0.25);
        assert!(report.progress_line().contains("return —"), "{}", report.progress_line());
    }

    #[test]
    fn a_resumed_runs_older_metrics_file_keeps_its_columns_and_blocks_are_counted() {
        let (dir, fresh_dir) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let path = dir.path().join("metrics.csv");
        // An earlier version's header: no block columns, and one this version no longer writes.
        std::fs::write(&path, "wall_s,env_steps,gone,success_pct\n1,400,7,0\n").unwrap();
        let counters = Counters { env_steps: 800, ..Default::default() };
        let mut window = Window::default();
        window.episode(&EpisodeStats { block_shift: 0.5, success: 1, ..Default::default() });
        window.episode(&EpisodeStats { block_shift: 8.0, ..Default::default() });
        assert_eq!((window.block_shift_mean(), window.block_moved_pct()), (4.25, 50.0));
        let report = Report {
            wall_s: 2.0,
            steps_per_s: 1.0,
            updates_per_s: 0.0,
            counters: &counters,
            window: &window,
            lr_scale: 1.0,
        };
        MetricsWriter::open(&path, 400).unwrap().write(&report).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "wall_s,env_steps,gone,success_pct\n1,400,7,0\n2,800,,50\n");
        // A new file has them.
        let fresh = fresh_dir.path().join("metrics.csv");
        MetricsWriter::open(&fresh, 0).unwrap().write(&report).unwrap();
        let text = std::fs::read_to_string(&fresh).unwrap();
        let (head, row) = (text.lines().next().unwrap(), text.lines().nth(1).unwrap());
        assert!(head.ends_with(",block_shift_mean,block_moved_pct") && row.ends_with(",4.25,50"), "{text}");
    }
}
