//! Periodic evaluation (`run.eval_every_s`): each new checkpoint evaluated by a `goalrl eval`
//! child at the lowest CPU priority, one row of `eval.csv` each.

use anyhow::{Context, Result};
use goalrl_learner::checkpoint;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Periodic evaluation (`run.eval_every_s`): the newest checkpoint, when it is new, goes to a
/// `goalrl eval` child at the lowest CPU priority, and its summary becomes a row of `eval.csv`.
pub(crate) struct Evaluator {
    exe: PathBuf,
    run_dir: PathBuf,
    episodes: usize,
    /// The checkpoint last given to an evaluation, and whether one is still running.
    last: Option<PathBuf>,
    busy: Arc<AtomicBool>,
}

/// `eval.csv`'s columns: fields of `goalrl eval --json`, then the evaluation's own wall and CPU
/// seconds (what it cost the training it ran beside).
pub const EVAL_COLUMNS: [&str; 12] = [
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
    "eval_wall_s",
    "eval_cpu_s",
];

impl Evaluator {
    pub(crate) fn new(exe: &Path, run_dir: &Path, episodes: usize) -> Self {
        let (exe, run_dir) = (exe.to_path_buf(), run_dir.to_path_buf());
        Self { exe, run_dir, episodes, last: None, busy: Arc::new(AtomicBool::new(false)) }
    }

    /// Starts an evaluation of the newest checkpoint unless one runs or it was evaluated.
    pub(crate) fn tick(&mut self) {
        let Ok(newest) = checkpoint::latest(&self.run_dir.join("checkpoints")) else { return };
        if self.busy.load(Ordering::Relaxed) || self.last.as_ref() == Some(&newest) {
            return;
        }
        self.last = Some(newest.clone());
        self.busy.store(true, Ordering::Relaxed);
        let mut cmd = tokio::process::Command::new(&self.exe);
        cmd.arg("eval").arg("--checkpoint").arg(&newest);
        cmd.args(["--episodes", &self.episodes.to_string(), "--json"]);
        cmd.stdin(std::process::Stdio::null()).kill_on_drop(true);
        // SAFETY: nice(2) in the child before exec; it only lowers that process's priority.
        unsafe {
            cmd.pre_exec(|| {
                libc::nice(19);
                Ok(())
            });
        }
        let (busy, csv) = (self.busy.clone(), self.run_dir.join("eval.csv"));
        let (t0, cpu0) = (std::time::Instant::now(), children_cpu_s());
        tokio::spawn(async move {
            match cmd.output().await {
                Ok(out) if out.status.success() => {
                    // The children that end while an evaluation runs are evaluations (and
                    // rarely a dead actor, whose CPU time would count here too).
                    let cost = (t0.elapsed().as_secs_f64(), children_cpu_s() - cpu0);
                    if let Err(e) = append_eval_row(&csv, &out.stdout, cost) {
                        tracing::warn!("periodic evaluation of {}: {e:#}", newest.display());
                    }
                }
                Ok(out) => {
                    let err = String::from_utf8_lossy(&out.stderr);
                    tracing::warn!("periodic evaluation of {} failed: {}", newest.display(), err.trim());
                }
                Err(e) => tracing::warn!("periodic evaluation could not start: {e}"),
            }
            busy.store(false, Ordering::Relaxed);
        });
    }
}

/// CPU seconds of this process's ended and waited-for children (and theirs), user + system.
pub(crate) fn children_cpu_s() -> f64 {
    // SAFETY: rusage is plain integers (all-zero is valid), and getrusage writes one into `u`.
    let u = unsafe {
        let mut u: libc::rusage = std::mem::zeroed();
        libc::getrusage(libc::RUSAGE_CHILDREN, &mut u);
        u
    };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}

/// Appends `goalrl eval --json`'s summary and the evaluation's (wall, CPU) seconds to
/// `eval.csv`, writing the header first if new. A file an earlier version began (a resumed
/// run) keeps its own columns.
fn append_eval_row(csv: &Path, json: &[u8], (wall_s, cpu_s): (f64, f64)) -> Result<()> {
    use std::io::Write;
    let mut v: serde_json::Value = serde_json::from_slice(json).context("reading goalrl eval's JSON")?;
    v["eval_wall_s"] = serde_json::json!(wall_s);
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
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run resumed by a newer version goes on writing the columns its eval.csv began with.
    #[test]
    fn eval_rows_follow_the_header_the_file_began_with() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("eval.csv");
        let json = br#"{"checkpoint_wall_s": 60.0, "env_steps_trained": 1000, "checkpoint_version": 7,
            "episodes": 20, "return_mean": 1.5, "return_std": 0.5, "goals_reached_pct": 50.0,
            "apples_mean": 0.0, "bombs_mean": 0.0, "goals_reached_mean": 3.0}"#;
        append_eval_row(&csv, json, (12.5, 20.25)).unwrap();
        let text = std::fs::read_to_string(&csv).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines, [EVAL_COLUMNS.join(",").as_str(), "60,1000,7,20,1.5,0.5,50,0,0,3,12.5,20.25"]);
        let old = "checkpoint_wall_s,env_steps_trained,return_mean\n";
        std::fs::write(&csv, old).unwrap();
        append_eval_row(&csv, json, (12.5, 20.25)).unwrap();
        assert_eq!(std::fs::read_to_string(&csv).unwrap(), format!("{old}60,1000,1.5\n"));
    }
}
