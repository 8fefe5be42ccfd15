//! Gather (thesis 5.2, table 5.2): apples (+1) and bombs (−1) placed uniformly in
//! [−range, range)², each at least `min_initial_distance` from the start position, picked up
//! within `pickup_radius` of the agent's position after a step; no walls. A picked object
//! disappears and from then on reads as zeros.
//!
//! Observation: body observation ⧺ each object's position relative to the agent (apples first,
//! then bombs, x then y). Extrinsic reward: +1 per apple, −1 per bomb, nothing else.

use super::{EpisodeCounters, Object, Task, TaskConfig, TaskSpec, TaskStep, gather_step, task_rng};
use crate::body::{Body, EnvError};
use rand::Rng;

/// The gather task over a 2-D body.
pub struct Gather<E: Body> {
    body: E,
    spec: TaskSpec,
    range: f64,
    min_distance: f64,
    pickup_radius: f64,
    objects: Vec<Object>,
    obs: Vec<f64>,
    stats: EpisodeCounters,
}

impl<E: Body> Gather<E> {
    pub fn new(body: E, cfg: &TaskConfig, episode_len: usize) -> Result<Self, EnvError> {
        if body.pos_dim() != 2 {
            return Err(EnvError::Config(format!(
                "gather needs a body that moves in the plane (point_mass or ant), not {}",
                body.name()
            )));
        }
        let spec = TaskSpec::of_body(&body, 2 * (cfg.apples + cfg.bombs), episode_len, cfg.apples, cfg.bombs);
        let mut task = Self {
            body,
            obs: vec![0.0; spec.obs_dim],
            spec,
            range: cfg.placement_range,
            min_distance: cfg.min_initial_distance,
            pickup_radius: cfg.pickup_radius,
            objects: Object::apples_then_bombs(cfg.apples, cfg.bombs),
            stats: EpisodeCounters::default(),
        };
        task.reset(0);
        Ok(task)
    }

    fn refresh_obs(&mut self) {
        let n = self.spec.body_obs_dim;
        self.obs[..n].copy_from_slice(self.body.observation());
        let (x, y) = (self.body.position()[0], self.body.position()[1]);
        for (rel, o) in self.obs[n..].chunks_exact_mut(2).zip(&self.objects) {
            if o.collected {
                rel.fill(0.0);
            } else {
                rel[0] = o.pos[0] - x;
                rel[1] = o.pos[1] - y;
            }
        }
    }
}

impl<E: Body> Task for Gather<E> {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        self.body.reset(seed);
        let mut rng = task_rng(seed);
        let (x, y) = (self.body.position()[0], self.body.position()[1]);
        let min_sq = self.min_distance * self.min_distance;
        for o in &mut self.objects {
            // Rejection sampling; min_distance < range keeps the acceptance rate high.
            o.pos = loop {
                let p =
                    [rng.random_range(-self.range..self.range), rng.random_range(-self.range..self.range)];
                if (p[0] - x).powi(2) + (p[1] - y).powi(2) >= min_sq {
                    break p;
                }
            };
            o.collected = false;
        }
        self.stats = EpisodeCounters::default();
        self.refresh_obs();
    }

    #[inline]
    fn step(&mut self, action: &[f32]) -> Result<TaskStep, EnvError> {
        let (len, radius) = (self.spec.episode_len, self.pickup_radius);
        let step =
            gather_step(&mut self.body, action, &mut self.objects, radius, &mut self.stats, len, false)?;
        self.refresh_obs();
        Ok(step)
    }

    fn observation(&self) -> &[f64] {
        &self.obs
    }
    fn body(&self) -> &dyn Body {
        &self.body
    }
    fn objects(&self) -> &[Object] {
        &self.objects
    }
    fn stats(&self) -> &EpisodeCounters {
        &self.stats
    }
}
