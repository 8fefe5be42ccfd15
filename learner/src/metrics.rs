//! `metrics.csv`: one row per report interval, and the running episode statistics behind it.

use goalrl_protocol::EpisodeStats;
use std::io::Write;
use std::path::Path;

/// `env_steps` and `steps_per_s` count only fragments trained on (admitted into a batch);
/// `fragments_trained`, `dropped_stale` and `dropped_mismatch` are totals since the run began.
pub const HEADER: &str = "wall_s,env_steps,steps_per_s,updates,reacher_updates,setter_updates,lag_mean,episodes,return_mean,goals_set_mean,goals_reached_mean,goals_reached_pct,apples_mean,bombs_mean,policy_loss,value_loss,entropy,setter_policy_loss,setter_value_loss,fragments_trained,dropped_stale,dropped_mismatch,skipped";

/// Episode statistics of one report interval.
#[derive(Clone, Debug, Default)]
pub struct Window {
    pub episodes: u64,
    ret: f64,
    goals_set: f64,
    goals_reached: f64,
    apples: f64,
    bombs: f64,
    pub lag_sum: f64,
    pub lag_n: u64,
    pub loss: [f64; 5],
    pub loss_n: [u64; 2],
}

impl Window {
    pub fn episode(&mut self, s: &EpisodeStats) {
        self.episodes += 1;
        self.ret += s.ret;
        self.goals_set += s.goals_set as f64;
        self.goals_reached += s.goals_reached as f64;
        self.apples += s.apples as f64;
        self.bombs += s.bombs as f64;
    }

    fn mean(&self, x: f64) -> f64 {
        if self.episodes == 0 { f64::NAN } else { x / self.episodes as f64 }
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
    pub fn lag_mean(&self) -> f64 {
        if self.lag_n == 0 { f64::NAN } else { self.lag_sum / self.lag_n as f64 }
    }
}

/// Appends rows to `metrics.csv` (header written when the file is new).
pub struct MetricsWriter {
    file: std::fs::File,
}

impl MetricsWriter {
    pub fn open(path: &Path) -> std::io::Result<Self> {
        let new = !path.exists();
        let mut file = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
        if new {
            writeln!(file, "{HEADER}")?;
        }
        Ok(Self { file })
    }

    pub fn row(&mut self, values: &[f64]) -> std::io::Result<()> {
        let line: Vec<String> =
            values.iter().map(|v| if v.is_nan() { String::new() } else { format!("{v}") }).collect();
        writeln!(self.file, "{}", line.join(","))?;
        self.file.flush()
    }
}
