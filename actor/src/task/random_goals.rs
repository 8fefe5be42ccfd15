//! Random goals (thesis 5.1): a goal `goal_distance` from the current position (±x for a 1-D
//! body, a uniform direction in 2-D), reached within `goal_threshold`, discarded after
//! `max_goal_steps`; a new goal at the start and after each reach or discard.
//!
//! Observation: body observation ⧺ (g − position). Extrinsic reward, so that the flat baseline
//! learns the same thing πR does: α·(d(x_t, g) − d(x_{t+1}, g)) + c_t, α = 1/dt,
//! measured against the goal that was active during the step.

use super::{EpisodeCounters, Task, TaskConfig, TaskSpec, TaskStep, task_rng};
use crate::body::{Body, EnvError};
use rand::Rng;
use rand_pcg::Pcg64Mcg;

/// The random-goals task over any body.
pub struct RandomGoals<E: Body> {
    body: E,
    spec: TaskSpec,
    distance: f64,
    threshold: f64,
    max_goal_steps: usize,
    survival_bonus: bool,
    control_cost_scale: f64,
    rng: Pcg64Mcg,
    goal: [f64; 2],
    goal_steps: usize,
    obs: Vec<f64>,
    stats: EpisodeCounters,
}

impl<E: Body> RandomGoals<E> {
    pub fn new(body: E, cfg: &TaskConfig, episode_len: usize) -> Self {
        let spec = TaskSpec::of_body(&body, body.pos_dim(), episode_len, 0, 0);
        let mut task = Self {
            body,
            obs: vec![0.0; spec.obs_dim],
            spec,
            distance: cfg.goal_distance,
            threshold: cfg.goal_threshold,
            max_goal_steps: cfg.max_goal_steps,
            survival_bonus: cfg.survival_bonus,
            control_cost_scale: cfg.control_cost_scale,
            rng: task_rng(0),
            goal: [0.0; 2],
            goal_steps: 0,
            stats: EpisodeCounters::default(),
        };
        task.reset(0);
        task
    }

    fn new_goal(&mut self) {
        let pos = self.body.position();
        if self.spec.pos_dim == 1 {
            let sign = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
            self.goal = [pos[0] + sign * self.distance, 0.0];
        } else {
            let angle = self.rng.random_range(0.0..std::f64::consts::TAU);
            self.goal = [pos[0] + self.distance * angle.cos(), pos[1] + self.distance * angle.sin()];
        }
        self.goal_steps = 0;
        self.stats.goals_set += 1;
    }

    fn distance_to_goal(&self) -> f64 {
        let pos = self.body.position();
        pos.iter().zip(&self.goal).map(|(p, g)| (g - p).powi(2)).sum::<f64>().sqrt()
    }

    fn refresh_obs(&mut self) {
        let n = self.spec.body_obs_dim;
        self.obs[..n].copy_from_slice(self.body.observation());
        for (i, p) in self.body.position().iter().enumerate() {
            self.obs[n + i] = self.goal[i] - p;
        }
    }
}

impl<E: Body> Task for RandomGoals<E> {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        self.body.reset(seed);
        self.rng = task_rng(seed);
        self.stats = EpisodeCounters::default();
        self.new_goal();
        self.refresh_obs();
    }

    fn step(&mut self, action: &[f32]) -> Result<TaskStep, EnvError> {
        let d_before = self.distance_to_goal();
        let body = self.body.step(action)?;
        let d_after = self.distance_to_goal();
        self.goal_steps += 1;
        self.stats.steps += 1;
        let reward = (d_before - d_after) / self.spec.dt
            + body.reward.c_t(self.survival_bonus, self.control_cost_scale);
        let mut step = TaskStep {
            reward,
            body: body.reward,
            terminal: body.end.is_some(),
            truncated: body.end.is_none() && self.stats.steps >= self.spec.episode_len,
            end: body.end,
            ..Default::default()
        };
        if d_after <= self.threshold {
            step.goal_reached = true;
            self.stats.goals_reached += 1;
        } else if self.goal_steps >= self.max_goal_steps {
            step.goal_discarded = true;
            self.stats.goals_discarded += 1;
        }
        if (step.goal_reached || step.goal_discarded) && !step.done() {
            self.new_goal();
        }
        self.stats.ret += reward;
        self.refresh_obs();
        Ok(step)
    }

    fn observation(&self) -> &[f64] {
        &self.obs
    }
    fn body(&self) -> &dyn Body {
        &self.body
    }
    fn goal(&self) -> Option<&[f64]> {
        Some(&self.goal[..self.spec.pos_dim])
    }
    fn stats(&self) -> &EpisodeCounters {
        &self.stats
    }
}
