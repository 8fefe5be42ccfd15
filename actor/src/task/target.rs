//! Reach a target, as HIRO's AntMaze, AntPush and AntFall define it (efficient-hrl's
//! `context/configs/ant_maze.gin`, `ant_push_single.gin`, `ant_fall_single.gin` and
//! `maze_env.py`): 500-step episodes that only time ends (`done = False`), reward
//! −‖s[indices] − target‖ with the indices x, y (Fall: x, y, z) of the observation, and
//! success when that distance is under 5 after the episode's last step.
//!
//! Targets: AntMaze trains on targets uniform over [−4, 20]² and is evaluated on (0, 16); AntPush
//! trains and is evaluated on (0, 19), AntFall on (0, 27, 4.5). `[task]` may spread the
//! training targets (`target_low`, `target_high`) and keep a share of episodes on HIRO's
//! (`hiro_target_share`): curricula, not the protocol.
//!
//! Observation: the body's (qpos[..15] ⧺ qvel[..14]) ⧺ t·0.001 ⧺ the target (HIRO gives its
//! agents the target as context; [`Task::context`] hands it to πS alone).

use super::{EpisodeCounters, Task, TaskConfig, TaskSpec, TaskStep, task_rng};
use crate::body::maze::Maze;
use crate::body::{Body, BodyKind, EnvError};
use rand::Rng;

/// `maze_env.py`'s observation of elapsed time: t·0.001.
const TIME_SCALE: f64 = 0.001;

/// Where targets come from, per arena (the gin files'; `[task]` may override them).
#[derive(Clone, Debug, PartialEq)]
pub struct Targets {
    /// Training targets: uniform over the box [low, high] (a point when low = high).
    pub low: Vec<f64>,
    pub high: Vec<f64>,
    /// The evaluation target.
    pub eval: Vec<f64>,
    /// HIRO's training targets, and the share of training episodes that take them instead of
    /// [low, high] (`task.hiro_target_share`).
    pub hiro_low: Vec<f64>,
    pub hiro_high: Vec<f64>,
    pub hiro_share: f64,
}

impl Targets {
    /// HIRO's targets for `maze`.
    pub fn hiro(maze: Maze) -> Self {
        let (low, high, eval) = match maze {
            Maze::Maze => (vec![-4.0, -4.0], vec![20.0, 20.0], vec![0.0, 16.0]),
            Maze::Push => (vec![0.0, 19.0], vec![0.0, 19.0], vec![0.0, 19.0]),
            Maze::Fall => (vec![0.0, 27.0, 4.5], vec![0.0, 27.0, 4.5], vec![0.0, 27.0, 4.5]),
        };
        Self { hiro_low: low.clone(), hiro_high: high.clone(), low, high, eval, hiro_share: 0.0 }
    }

    /// A training target for the episode of `rng`.
    fn draw(&self, rng: &mut impl Rng) -> Vec<f64> {
        // The share's coin only when there is one, so that without it the targets are the old ones.
        let hiro = self.hiro_share > 0.0 && rng.random::<f64>() < self.hiro_share;
        let (low, high) = if hiro { (&self.hiro_low, &self.hiro_high) } else { (&self.low, &self.high) };
        low.iter().zip(high).map(|(&l, &h)| if l < h { rng.random_range(l..h) } else { l }).collect()
    }

    /// The targets a config gives `body`: HIRO's, with `[task]`'s overrides.
    pub fn of(body: BodyKind, cfg: &TaskConfig) -> Result<Self, EnvError> {
        let Some(maze) = body.maze() else {
            return Err(EnvError::Config(format!(
                "task.kind = \"target\" needs one of HIRO's arenas (body.kind = \"ant_maze\", \"ant_push\" or \"ant_fall\"), not {body:?}"
            )));
        };
        let mut t = Self::hiro(maze);
        if let Some(low) = &cfg.target_low {
            t.low = low.clone();
        }
        if let Some(high) = &cfg.target_high {
            t.high = high.clone();
        }
        if let Some(eval) = &cfg.eval_target {
            t.eval = eval.clone();
        }
        let dims = t.eval.len();
        let bad = |key: &str, why: String| Err(EnvError::Config(format!("task.{key}: {why}")));
        if !(2..=3).contains(&dims) {
            return bad("eval_target", format!("a target has 2 (x, y) or 3 (x, y, z) values, not {dims}"));
        }
        for (key, v) in [("target_low", &t.low), ("target_high", &t.high), ("eval_target", &t.eval)] {
            if v.len() != dims {
                return bad(key, format!("has {} values, the other targets {dims}", v.len()));
            }
            if v.iter().any(|x| !x.is_finite()) {
                return bad(key, "must be finite".into());
            }
        }
        if t.low.iter().zip(&t.high).any(|(l, h)| l > h) {
            return bad("target_low", format!("{:?} is above target_high {:?}", t.low, t.high));
        }
        t.hiro_share = cfg.hiro_target_share;
        if !(0.0..=1.0).contains(&t.hiro_share) {
            return bad("hiro_target_share", format!("must be in [0, 1], not {}", t.hiro_share));
        }
        if t.hiro_share > 0.0 && cfg.target_low.is_none() && cfg.target_high.is_none() {
            return bad(
                "hiro_target_share",
                "mixes HIRO's training targets with target_low/target_high's: set those too".into(),
            );
        }
        if t.hiro_share > 0.0 && t.hiro_low.len() != dims {
            return bad(
                "hiro_target_share",
                format!("HIRO's targets have {} values, these {dims}", t.hiro_low.len()),
            );
        }
        Ok(t)
    }
}

/// HIRO's target task over a body whose observation begins with x, y, z (the maze Ants').
pub struct Target<E: Body> {
    body: E,
    spec: TaskSpec,
    targets: Targets,
    /// Evaluation episodes: the evaluation target instead of the training ones.
    evaluation: bool,
    success_radius: f64,
    target: Vec<f64>,
    obs: Vec<f64>,
    stats: EpisodeCounters,
}

impl<E: Body> Target<E> {
    pub fn new(body: E, kind: BodyKind, cfg: &TaskConfig, episode_len: usize) -> Result<Self, EnvError> {
        let targets = Targets::of(kind, cfg)?;
        let dims = targets.eval.len();
        let spec = TaskSpec::of_body(&body, 1 + dims, episode_len, 0, 0);
        let mut task = Self {
            body,
            obs: vec![0.0; spec.obs_dim],
            spec,
            target: targets.eval.clone(),
            targets,
            evaluation: cfg.evaluation,
            success_radius: cfg.success_radius,
            stats: EpisodeCounters::default(),
        };
        task.reset(0);
        Ok(task)
    }

    /// The target of the current episode.
    pub fn target(&self) -> &[f64] {
        &self.target
    }

    /// The body, e.g. to place it (tests, scripted demonstrations).
    pub fn body_mut(&mut self) -> &mut E {
        &mut self.body
    }

    /// ‖s[..d] − target‖ over the target's d dimensions.
    pub fn distance(&self) -> f64 {
        let s = self.body.observation();
        self.target.iter().zip(s).map(|(t, x)| (x - t).powi(2)).sum::<f64>().sqrt()
    }

    fn refresh_obs(&mut self) {
        let n = self.spec.body_obs_dim;
        self.obs[..n].copy_from_slice(self.body.observation());
        self.obs[n] = self.stats.steps as f64 * TIME_SCALE;
        self.obs[n + 1..].copy_from_slice(&self.target);
    }
}

impl<E: Body> Task for Target<E> {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        self.body.reset(seed);
        let t = &self.targets;
        self.target = if self.evaluation { t.eval.clone() } else { t.draw(&mut task_rng(seed)) };
        self.stats = EpisodeCounters::default();
        self.refresh_obs();
    }

    fn step(&mut self, action: &[f32]) -> Result<TaskStep, EnvError> {
        let moved = self.body.step(action)?;
        self.stats.steps += 1;
        self.refresh_obs();
        let distance = self.distance();
        let mut step = TaskStep { reward: -distance, body: moved.reward, ..Default::default() };
        // HIRO's episodes end by time alone; a diverged simulation (reset by MuJoCo) ends ours.
        step.terminal = moved.end.is_some();
        step.truncated = !step.terminal && self.stats.steps >= self.spec.episode_len;
        step.end = moved.end;
        self.stats.success = distance < self.success_radius;
        self.stats.block_shift = crate::body::maze::block_shift(self.body.blocks());
        self.stats.ret += step.reward;
        Ok(step)
    }

    fn observation(&self) -> &[f64] {
        &self.obs
    }
    fn body(&self) -> &dyn Body {
        &self.body
    }
    fn context(&self) -> &[f64] {
        &self.target
    }
    fn stats(&self) -> &EpisodeCounters {
        &self.stats
    }
}
