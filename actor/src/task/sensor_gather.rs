//! Gather as rllab defines it, the AntGather that SNN4HRL, HIRO and HRAC report (HRAC's
//! `envs/gather_env.py`): `apples` (+1) and `bombs` (−1) on distinct even grid points of
//! [−range, range − 2]² (x = 2·randint(−range/2, range/2)), none within `min_initial_distance`
//! of the origin; an object is caught within `pickup_radius` of the agent; the episode
//! ends once every object is caught (a terminal: nothing is left to gain) or at its time limit.
//!
//! Observation: body observation ⧺ `sensor_bins` apple readings ⧺ as many bomb readings ⧺ t·0.01.
//! The sensors cover the full circle around the body's heading in `sensor_bins` equal sectors;
//! an object within `sensor_range` lights its sector with 1 − distance/range, the closest
//! object of a kind in a sector winning. Extrinsic reward: +1 per apple, −1 per bomb.

use super::{
    EpisodeCounters, Object, ObjectKind, Task, TaskConfig, TaskSpec, TaskStep, gather_step, task_rng,
};
use crate::body::{Body, EnvError};
use rand::Rng;
use std::f64::consts::{PI, TAU};

/// rllab's observation of elapsed time: t·0.01.
const TIME_SCALE: f64 = 0.01;

/// The rllab gather task over a 2-D body with a heading.
pub struct SensorGather<E: Body> {
    body: E,
    spec: TaskSpec,
    /// Grid half-width in cells: x = 2·k, k ∈ [−cells, cells).
    cells: i64,
    min_distance: f64,
    pickup_radius: f64,
    bins: usize,
    sensor_range: f64,
    objects: Vec<Object>,
    /// Uncollected objects, farthest first (scratch of the sensor pass).
    order: Vec<(f64, usize)>,
    obs: Vec<f64>,
    stats: EpisodeCounters,
}

impl<E: Body> SensorGather<E> {
    pub fn new(body: E, cfg: &TaskConfig, episode_len: usize) -> Result<Self, EnvError> {
        if body.pos_dim() != 2 || body.heading().is_none() {
            return Err(EnvError::Config(format!(
                "task.kind = \"sensor_gather\" needs a body that moves in the plane and has a heading (ant_rllab, ant), not {}",
                body.name()
            )));
        }
        let spec = TaskSpec::of_body(&body, 2 * cfg.sensor_bins + 1, episode_len, cfg.apples, cfg.bombs);
        let objects = Object::apples_then_bombs(cfg.apples, cfg.bombs);
        let mut task = Self {
            body,
            obs: vec![0.0; spec.obs_dim],
            spec,
            cells: (cfg.placement_range / 2.0) as i64,
            min_distance: cfg.min_initial_distance,
            pickup_radius: cfg.pickup_radius,
            bins: cfg.sensor_bins,
            sensor_range: cfg.sensor_range,
            order: Vec::with_capacity(objects.len()),
            objects,
            stats: EpisodeCounters::default(),
        };
        task.reset(0);
        Ok(task)
    }

    /// The body, e.g. to place it (tests, scripted demonstrations).
    pub fn body_mut(&mut self) -> &mut E {
        &mut self.body
    }

    /// rllab's `get_readings`: farther objects first, so that a closer one overwrites them.
    fn refresh_obs(&mut self) {
        let n = self.spec.body_obs_dim;
        self.obs[..n].copy_from_slice(self.body.observation());
        let (x, y) = (self.body.position()[0], self.body.position()[1]);
        let heading = self.body.heading().expect("checked in new");
        self.order.clear();
        for (i, o) in self.objects.iter().enumerate().filter(|(_, o)| !o.collected) {
            self.order.push((((o.pos[0] - x).powi(2) + (o.pos[1] - y).powi(2)).sqrt(), i));
        }
        self.order.sort_by(|a, b| b.0.total_cmp(&a.0));
        let bins = self.bins;
        let (apples, rest) = self.obs[n..].split_at_mut(bins);
        let (bombs, time) = rest.split_at_mut(bins);
        apples.fill(0.0);
        bombs.fill(0.0);
        for &(dist, i) in &self.order {
            if dist > self.sensor_range {
                continue;
            }
            let o = &self.objects[i];
            let mut angle = ((o.pos[1] - y).atan2(o.pos[0] - x) - heading).rem_euclid(TAU);
            if angle > PI {
                angle -= TAU;
            }
            let bin = (((angle + PI) / (TAU / bins as f64)) as usize).min(bins - 1);
            let reading = 1.0 - dist / self.sensor_range;
            match o.kind {
                ObjectKind::Apple => apples[bin] = reading,
                ObjectKind::Bomb => bombs[bin] = reading,
            }
        }
        time[0] = self.stats.steps as f64 * TIME_SCALE;
    }
}

impl<E: Body> Task for SensorGather<E> {
    fn spec(&self) -> &TaskSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        self.body.reset(seed);
        let mut rng = task_rng(seed);
        let min_sq = self.min_distance * self.min_distance;
        for i in 0..self.objects.len() {
            // Rejection sampling over the grid, as rllab does: not too close to the origin,
            // not on a point already taken (validate() checks that enough points are free).
            let pos = loop {
                let p = [
                    2.0 * rng.random_range(-self.cells..self.cells) as f64,
                    2.0 * rng.random_range(-self.cells..self.cells) as f64,
                ];
                if p[0] * p[0] + p[1] * p[1] >= min_sq && !self.objects[..i].iter().any(|o| o.pos == p) {
                    break p;
                }
            };
            self.objects[i].pos = pos;
            self.objects[i].collected = false;
        }
        self.stats = EpisodeCounters::default();
        self.refresh_obs();
    }

    fn step(&mut self, action: &[f32]) -> Result<TaskStep, EnvError> {
        let (len, radius) = (self.spec.episode_len, self.pickup_radius);
        let step =
            gather_step(&mut self.body, action, &mut self.objects, radius, &mut self.stats, len, true)?;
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
    /// The apple and bomb sensors: what the protocol's agents see of the objects.
    fn context(&self) -> &[f64] {
        let n = self.spec.body_obs_dim;
        &self.obs[n..n + 2 * self.bins]
    }
    fn stats(&self) -> &EpisodeCounters {
        &self.stats
    }
}
