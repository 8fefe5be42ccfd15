//! Periodic evaluation: checkpoints evaluated by a `goalrl eval` child at the lowest CPU
//! priority, one row of `eval.csv` each. On a timer (`run.eval_every_s`) the newest checkpoint
//! when it is new; by env steps (`run.eval_every_steps`) every checkpoint the learner keeps in
//! `evals/`, in order, none skipped, and what is still due when training ends on every core at
//! once. Each row is also written as TensorBoard scalars (`eval/<column>` at the env steps
//! trained) into `eval/`, a run of its own beside the learner's `train/` scalars.

use anyhow::{Context, Result};
use goalrl_learner::checkpoint;
use goalrl_tensorboard::EventWriter;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// When periodic evaluations happen, and on how many episodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalSchedule {
    pub every: Every,
    pub episodes: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Every {
    /// The newest checkpoint, this often, when it is new (`run.eval_every_s`).
    Interval(Duration),
    /// Each checkpoint in `evals/` (`run.eval_every_steps`).
    Steps,
}

impl EvalSchedule {
    /// How often the supervisor looks for something to evaluate.
    pub(crate) fn tick(&self) -> Duration {
        match self.every {
            Every::Interval(d) => d,
            Every::Steps => Duration::from_secs(2),
        }
    }
}

/// The evaluations of one run: what has been evaluated, and whether one is running.
pub(crate) struct Evaluator {
    exe: PathBuf,
    run_dir: PathBuf,
    schedule: EvalSchedule,
    /// Timer: the checkpoint last given to an evaluation.
    last: Option<PathBuf>,
    /// Steps: the versions of the checkpoints evaluated (those in eval.csv when it started).
    evaluated: HashSet<u64>,
    busy: Arc<AtomicBool>,
    /// The evaluations' TensorBoard events, opened with the first row.
    events: Arc<Mutex<Option<EventWriter>>>,
}

/// `eval.csv`'s columns: fields of `goalrl eval --json`, then the evaluation's own wall and CPU
/// seconds (what it cost the training it ran beside).
pub const EVAL_COLUMNS: [&str; 15] = [
    "checkpoint_wall_s",
    "env_steps_trained",
    "checkpoint_version",
    "episodes",
    "return_mean",
    "return_std",
    "goals_reached_pct",
    "apples_mean",
    "bombs_mean",
    "goals_reached_mean",
    "success_pct",
    "eval_wall_s",
    "eval_cpu_s",
    "block_shift_mean",
    "block_moved_pct",
];

impl Evaluator {
    pub(crate) fn new(exe: &Path, run_dir: &Path, schedule: EvalSchedule) -> Self {
        let (exe, run_dir) = (exe.to_path_buf(), run_dir.to_path_buf());
        let evaluated = evaluated_versions(&run_dir.join("eval.csv"));
        let (busy, events) = (Arc::new(AtomicBool::new(false)), Arc::new(Mutex::new(None)));
        Self { exe, run_dir, schedule, last: None, evaluated, busy, events }
    }

    /// The checkpoint to evaluate next, if any.
    fn next(&self) -> Option<PathBuf> {
        match self.schedule.every {
            Every::Interval(_) => {
                let newest = checkpoint::latest(&self.run_dir.join("checkpoints")).ok()?;
                (self.last.as_ref() != Some(&newest)).then_some(newest)
            }
            Every::Steps => checkpoint::list(&self.run_dir.join("evals"))
                .ok()?
                .into_iter()
                .find(|p| version_of(p).is_some_and(|v| !self.evaluated.contains(&v))),
        }
    }

    /// Starts an evaluation of the next checkpoint unless one runs or there is none.
    pub(crate) fn tick(&mut self) {
        if self.busy.load(Ordering::Relaxed) {
            return;
        }
        let Some(path) = self.next() else { return };
        let job = self.start(path);
        tokio::spawn(job);
    }

    /// After training: waits for the running evaluation, then evaluates what is still due
    /// (by env steps: every checkpoint not yet evaluated, as many at once as there are cores,
    /// their rows in checkpoint order; on a timer: nothing more).
    pub(crate) async fn finish(&mut self) {
        while self.busy.load(Ordering::Relaxed) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        if self.schedule.every != Every::Steps {
            return;
        }
        // Training is over, so the evaluations may have every core; they queue up in a run
        // whose niced evaluations got no CPU beside the learner and actors.
        let width = std::thread::available_parallelism().map_or(1, |n| n.get());
        let mut running = std::collections::VecDeque::new();
        loop {
            while running.len() < width {
                let Some(path) = self.next() else { break };
                tracing::info!("evaluating {} before the run ends", path.display());
                self.take(&path);
                running.push_back((tokio::spawn(self.evaluate(&path)), path));
            }
            let Some((job, path)) = running.pop_front() else { break };
            match job.await {
                Ok((out, wall_s)) => self.recorder().record(&path, out, wall_s),
                Err(e) => tracing::warn!("periodic evaluation of {}: {e}", path.display()),
            }
        }
    }

    /// Marks `path` as taken and returns the job that evaluates it into eval.csv.
    fn start(&mut self, path: PathBuf) -> impl Future<Output = ()> + use<> {
        self.take(&path);
        self.busy.store(true, Ordering::Relaxed);
        let (eval, record, busy) = (self.evaluate(&path), self.recorder(), self.busy.clone());
        async move {
            let (out, wall_s) = eval.await;
            record.record(&path, out, wall_s);
            busy.store(false, Ordering::Relaxed);
        }
    }

    /// `path` is given to an evaluation: not the next one again.
    fn take(&mut self, path: &Path) {
        self.last = Some(path.to_path_buf());
        if let Some(v) = version_of(path) {
            self.evaluated.insert(v);
        }
    }

    /// A `goalrl eval` child on `path` at the lowest priority: its output and wall seconds.
    fn evaluate(
        &self,
        path: &Path,
    ) -> impl Future<Output = (std::io::Result<std::process::Output>, f64)> + use<> {
        let mut cmd = tokio::process::Command::new(&self.exe);
        cmd.arg("eval").arg("--checkpoint").arg(path);
        cmd.args(["--episodes", &self.schedule.episodes.to_string(), "--json"]);
        cmd.stdin(std::process::Stdio::null()).kill_on_drop(true);
        // SAFETY: nice(2) in the child before exec; it only lowers that process's priority.
        unsafe {
            cmd.pre_exec(|| {
                libc::nice(19);
                Ok(())
            });
        }
        async move {
            let t0 = std::time::Instant::now();
            let out = cmd.output().await;
            (out, t0.elapsed().as_secs_f64())
        }
    }

    fn recorder(&self) -> Recorder {
        let (csv, events_dir) = (self.run_dir.join("eval.csv"), self.run_dir.join("eval"));
        Recorder { csv, events_dir, events: self.events.clone() }
    }
}

/// Where an evaluation's row goes: eval.csv, and its TensorBoard events under eval/.
struct Recorder {
    csv: PathBuf,
    events_dir: PathBuf,
    events: Arc<Mutex<Option<EventWriter>>>,
}

impl Recorder {
    /// Writes the row of `goalrl eval`'s output on `path`, or warns why there is none.
    fn record(&self, path: &Path, out: std::io::Result<std::process::Output>, wall_s: f64) {
        match out {
            Ok(out) if out.status.success() => {
                let written = append_eval_row(&self.csv, &out.stdout, wall_s)
                    .and_then(|row| write_eval_events(&self.events, &self.events_dir, &row));
                if let Err(e) = written {
                    tracing::warn!("periodic evaluation of {}: {e:#}", path.display());
                }
            }
            Ok(out) => {
                let err = String::from_utf8_lossy(&out.stderr);
                tracing::warn!("periodic evaluation of {} failed: {}", path.display(), err.trim());
            }
            Err(e) => tracing::warn!("periodic evaluation could not start: {e}"),
        }
    }
}

/// The parameter version in a checkpoint's name (`ckpt-<version>.bin`).
fn version_of(path: &Path) -> Option<u64> {
    path.file_stem()?.to_str()?.strip_prefix("ckpt-")?.parse().ok()
}

/// The checkpoint versions eval.csv already has a row for (a resumed run's).
fn evaluated_versions(csv: &Path) -> HashSet<u64> {
    let Ok(text) = std::fs::read_to_string(csv) else { return HashSet::new() };
    let mut lines = text.lines();
    let Some(col) = lines.next().and_then(|h| h.split(',').position(|c| c == "checkpoint_version")) else {
        return HashSet::new();
    };
    lines.filter_map(|l| l.split(',').nth(col)?.parse().ok()).collect()
}

/// One evaluation's row as TensorBoard scalars, `eval/<column>` at its env steps trained.
fn write_eval_events(events: &Mutex<Option<EventWriter>>, dir: &Path, row: &serde_json::Value) -> Result<()> {
    let mut events = events.lock().unwrap_or_else(|p| p.into_inner());
    if events.is_none() {
        *events = Some(EventWriter::create(dir).with_context(|| format!("creating {}", dir.display()))?);
    }
    let w = events.as_mut().expect("opened above");
    let step = row["env_steps_trained"].as_f64().unwrap_or(0.0) as i64;
    let tags: Vec<String> = EVAL_COLUMNS.iter().map(|c| format!("eval/{c}")).collect();
    let scalars: Vec<(&str, f64)> =
        tags.iter().zip(EVAL_COLUMNS).filter_map(|(t, c)| Some((t.as_str(), row[c].as_f64()?))).collect();
    w.scalars(goalrl_tensorboard::now(), step, &scalars)?;
    w.flush().context("writing the evaluation's TensorBoard events")
}

/// Appends `goalrl eval --json`'s summary, the evaluation's wall seconds and its CPU seconds
/// (the summary's `cpu_s`) to `eval.csv`, writing the header first if new, and returns the row. A file an earlier
/// version began (a resumed run) keeps its own columns.
fn append_eval_row(csv: &Path, json: &[u8], wall_s: f64) -> Result<serde_json::Value> {
    use std::io::Write;
    let mut v: serde_json::Value = serde_json::from_slice(json).context("reading goalrl eval's JSON")?;
    v["eval_wall_s"] = serde_json::json!(wall_s);
    // The evaluation's own CPU seconds, as it reports them (a run's actors and learner that end
    // while the last evaluation runs would otherwise count as its cost).
    let cpu_s = v["cpu_s"].as_f64().context("goalrl eval's JSON has no cpu_s")?;
    v["eval_cpu_s"] = serde_json::json!(cpu_s);
    let cell = |c: &str| v[c].as_f64().map_or(String::new(), |x| x.to_string());
    let existing = std::fs::read_to_string(csv).ok();
    let header = existing.as_deref().and_then(|t| t.lines().next()).map(str::to_owned);
    let columns: Vec<String> = match &header {
        Some(h) => h.split(',').map(str::to_owned).collect(),
        None => EVAL_COLUMNS.iter().map(|c| c.to_string()).collect(),
    };
    let row: Vec<String> = columns.iter().map(|c| cell(c)).collect();
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(csv)?;
    if header.is_none() {
        writeln!(f, "{}", columns.join(","))?;
    }
    writeln!(f, "{}", row.join(","))?;
    tracing::info!(
        "evaluation at {} steps: return {} over {} episodes ({wall_s:.0} s, {cpu_s:.1} CPU s)",
        cell("env_steps_trained"),
        cell("return_mean"),
        cell("episodes")
    );
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run resumed by a newer version goes on writing the columns its eval.csv began with;
    /// the CPU cost is the one the evaluation reports.
    #[test]
    fn eval_rows_follow_the_header_the_file_began_with() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("eval.csv");
        let json = br#"{"checkpoint_wall_s": 60.0, "env_steps_trained": 1000, "checkpoint_version": 7,
            "episodes": 20, "return_mean": 1.5, "return_std": 0.5, "goals_reached_pct": 50.0,
            "apples_mean": 0.0, "bombs_mean": 0.0, "goals_reached_mean": 3.0, "success_pct": 10.0,
            "block_shift_mean": 4.5, "block_moved_pct": 30.0, "cpu_s": 20.25}"#;
        append_eval_row(&csv, json, 12.5).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [EVAL_COLUMNS.join(",").as_str(), "60,1000,7,20,1.5,0.5,50,0,0,3,10,12.5,20.25,4.5,30"]
        );
        let old = "checkpoint_wall_s,env_steps_trained,return_mean\n";
        std::fs::write(&csv, old).unwrap();
        append_eval_row(&csv, json, 12.5).unwrap();
        assert_eq!(std::fs::read_to_string(&csv).unwrap(), format!("{old}60,1000,1.5\n"));
        let e = append_eval_row(&csv, br#"{"episodes": 20}"#, 12.5).unwrap_err();
        assert_eq!(e.to_string(), "goalrl eval's JSON has no cpu_s");
    }
}
