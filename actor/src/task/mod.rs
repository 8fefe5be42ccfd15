//! Tasks wrap a body with what the agent is asked to do: reach random goals (thesis 5.1) or
//! gather apples and avoid bombs (thesis 5.2, 5.3). A task owns the episode: its time limit,
//! its seeded randomness, its extrinsic reward and its counters.

mod gather;
mod random_goals;
mod sensor_gather;
mod target;

pub use gather::Gather;
pub use random_goals::RandomGoals;
pub use sensor_gather::SensorGather;
pub use target::{Target, Targets};

use crate::body::{Body, BodyConfig, BodyKind, EndReason, EnvError, RewardTerms, make_body};
use serde::{Deserialize, Serialize};

/// Which task to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    RandomGoals,
    Gather,
    /// rllab's gather (the AntGather of SNN4HRL, HIRO, HRAC): grid layout, sensors.
    SensorGather,
    /// HIRO's AntMaze, AntPush and AntFall: reach a target given as context (`target.rs`).
    Target,
}

/// The `[task]` section of a config; defaults are thesis tables 5.1 and 5.2.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskConfig {
    pub kind: TaskKind,
    /// Steps per episode; default 1000, except point-mass gather: 400.
    pub episode_len: Option<usize>,
    /// Random goals: distance of a new goal from the current position.
    pub goal_distance: f64,
    /// Random goals: a goal counts as reached within this L2 distance, and is discarded when
    /// not reached after `max_goal_steps`. Not keys of `[task]`: a goal is one concept at both
    /// levels, so these come from `agent.goal_threshold` and `agent.g_max`.
    #[serde(skip)]
    pub goal_threshold: f64,
    #[serde(skip)]
    pub max_goal_steps: usize,
    /// Random goals: c_t of the reward takes the survival bonus (from `agent.survival_bonus`).
    #[serde(skip)]
    pub survival_bonus: bool,
    /// Random goals: c_t's costs are scaled by this (from `agent.control_cost_scale`).
    #[serde(skip)]
    pub control_cost_scale: f64,
    /// Gather: number of apples (+1 each).
    pub apples: usize,
    /// Gather: number of bombs (−1 each).
    pub bombs: usize,
    /// Gather: objects are placed uniformly in [−range, range)² (sensor gather: on the even
    /// grid points of [−range, range − 2]², so an even number).
    pub placement_range: f64,
    /// Gather: every object starts at least this far from the agent (sensor gather: from the
    /// origin).
    pub min_initial_distance: f64,
    /// Gather: an object is picked up within this distance.
    pub pickup_radius: f64,
    /// Sensor gather: sectors of the apple and of the bomb sensor (rllab: 10).
    pub sensor_bins: usize,
    /// Sensor gather: how far the sensors see (rllab: 6).
    pub sensor_range: f64,
    /// Target: training targets are uniform over [target_low, target_high] (default: HIRO's
    /// for the body's arena; see `target.rs`).
    pub target_low: Option<Vec<f64>>,
    pub target_high: Option<Vec<f64>>,
    /// Target: the evaluation target (default HIRO's).
    pub eval_target: Option<Vec<f64>>,
    /// Target: the share of training episodes that take HIRO's own training targets when
    /// `target_low`/`target_high` change them (a curriculum that keeps the protocol's task in
    /// the mix; not in HIRO). 0: every episode takes [target_low, target_high].
    pub hiro_target_share: f64,
    /// Target: an episode succeeds when it ends within this distance of the target (HIRO: 5).
    pub success_radius: f64,
    /// Target: episodes take the evaluation target (`goalrl eval` sets it; not a key).
    #[serde(skip)]
    pub evaluation: bool,
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            kind: TaskKind::Gather,
            episode_len: None,
            goal_distance: 5.0,
            goal_threshold: 0.1,
            max_goal_steps: 200,
            survival_bonus: false,
            control_cost_scale: 1.0,
            apples: 5,
            bombs: 5,
            placement_range: 10.0,
            min_initial_distance: 3.0,
            pickup_radius: 0.1,
            sensor_bins: 10,
            sensor_range: 6.0,
            target_low: None,
            target_high: None,
            eval_target: None,
            hiro_target_share: 0.0,
            success_radius: 5.0,
            evaluation: false,
        }
    }
}

impl TaskConfig {
    /// The episode length this config gives `body`.
    pub fn episode_len_for(&self, body: BodyKind) -> usize {
        self.episode_len.unwrap_or(match (self.kind, body) {
            (TaskKind::Gather, BodyKind::PointMass) => 400,
            (TaskKind::SensorGather | TaskKind::Target, _) => 500,
            _ => 1000,
        })
    }

    /// Values the task gives the agent as context ([`Task::context`]) on `body`.
    pub fn context_dim(&self, body: BodyKind) -> usize {
        match self.kind {
            TaskKind::Target => Targets::of(body, self).map_or(0, |t| t.eval.len()),
            TaskKind::SensorGather => 2 * self.sensor_bins,
            _ => 0,
        }
    }

    /// Refuses values no task can run with, naming the key.
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad = |key: &str, why: &str| Err(EnvError::Config(format!("task.{key}: {why}")));
        if self.episode_len == Some(0) {
            return bad("episode_len", "must be at least 1");
        }
        match self.kind {
            TaskKind::RandomGoals => {
                if !(self.goal_distance > 0.0 && self.goal_distance.is_finite()) {
                    return bad("goal_distance", "must be positive and finite");
                }
                // The goal rule is the agent's (see the fields' doc): name its keys.
                if !(self.goal_threshold > 0.0 && self.goal_threshold.is_finite()) {
                    return Err(EnvError::Config("agent.goal_threshold: must be positive and finite".into()));
                }
                if self.max_goal_steps == 0 {
                    return Err(EnvError::Config("agent.g_max: must be at least 1".into()));
                }
            }
            TaskKind::Gather | TaskKind::SensorGather => {
                if !(self.pickup_radius > 0.0 && self.pickup_radius.is_finite()) {
                    return bad("pickup_radius", "must be positive and finite");
                }
                if !(self.placement_range > 0.0 && self.placement_range.is_finite()) {
                    return bad("placement_range", "must be positive and finite");
                }
                if !(self.min_initial_distance >= 0.0 && self.min_initial_distance < self.placement_range) {
                    return bad("min_initial_distance", "must be in [0, placement_range)");
                }
                if self.apples == 0 {
                    return bad("apples", "must be at least 1");
                }
                if self.kind == TaskKind::SensorGather {
                    self.validate_sensor_gather()?;
                }
            }
            TaskKind::Target => {
                if !(self.success_radius > 0.0 && self.success_radius.is_finite()) {
                    return bad("success_radius", "must be positive and finite");
                }
            }
        }
        Ok(())
    }

    fn validate_sensor_gather(&self) -> Result<(), EnvError> {
        let bad = |key: &str, why: String| Err(EnvError::Config(format!("task.{key}: {why}")));
        let r = self.placement_range;
        if r.fract() != 0.0 || r % 2.0 != 0.0 || r > 1000.0 {
            return bad(
                "placement_range",
                format!(
                    "sensor_gather places objects on even grid points: give an even whole number up to 1000, not {r}"
                ),
            );
        }
        let cells = (r / 2.0) as i64;
        let min_sq = self.min_initial_distance.powi(2);
        let free = (-cells..cells)
            .flat_map(|i| (-cells..cells).map(move |j| (2 * i, 2 * j)))
            .filter(|&(x, y)| (x * x + y * y) as f64 >= min_sq)
            .count();
        if self.apples + self.bombs > free {
            return bad(
                "apples",
                format!(
                    "{} apples and {} bombs do not fit on the {free} free grid points",
                    self.apples, self.bombs
                ),
            );
        }
        if self.sensor_bins == 0 || self.sensor_bins > 360 {
            return bad("sensor_bins", format!("must be in 1..=360, not {}", self.sensor_bins));
        }
        if !(self.sensor_range > 0.0 && self.sensor_range.is_finite()) {
            return bad("sensor_range", "must be positive and finite".into());
        }
        Ok(())
    }
}

/// Sizes of a task, fixed for its lifetime.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskSpec {
    /// The task observation: body observation ⧺ what the task adds.
    pub obs_dim: usize,
    pub body_obs_dim: usize,
    pub act_dim: usize,
    pub pos_dim: usize,
    pub episode_len: usize,
    /// Seconds per step (α = 1/dt in eq. 5.1).
    pub dt: f64,
    pub apples: usize,
    pub bombs: usize,
}

impl TaskSpec {
    /// The sizes of a task on `body` whose observation adds `task_obs` values to the body's.
    pub fn of_body(
        body: &dyn Body,
        task_obs: usize,
        episode_len: usize,
        apples: usize,
        bombs: usize,
    ) -> Self {
        let body_obs_dim = body.obs_dim();
        Self {
            obs_dim: body_obs_dim + task_obs,
            body_obs_dim,
            act_dim: body.act_dim(),
            pos_dim: body.pos_dim(),
            episode_len,
            dt: body.dt(),
            apples,
            bombs,
        }
    }
}

/// What one task step produced.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TaskStep {
    /// The task's extrinsic reward.
    pub reward: f64,
    /// The body's reward terms, for the control terms of eq. 5.1.
    pub body: RewardTerms,
    /// A true terminal state (the body ended): bootstrap with zero.
    pub terminal: bool,
    /// The episode was cut by its time limit: bootstrap from V.
    pub truncated: bool,
    /// Why the body ended the episode, when it did.
    pub end: Option<EndReason>,
    /// Random goals: the active goal was reached (a new one is active now).
    pub goal_reached: bool,
    /// Random goals: the active goal timed out (a new one is active now).
    pub goal_discarded: bool,
    /// Gather: apples / bombs picked up in this step.
    pub apples: u32,
    pub bombs: u32,
}

impl TaskStep {
    /// The episode is over (terminal or cut); `reset` before stepping again.
    pub fn done(&self) -> bool {
        self.terminal || self.truncated
    }
}

/// Counters of the current episode.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpisodeCounters {
    pub steps: usize,
    pub ret: f64,
    pub goals_set: u32,
    pub goals_reached: u32,
    pub goals_discarded: u32,
    pub apples: u32,
    pub bombs: u32,
    /// Target: the last step ended within the success radius.
    pub success: bool,
    /// Target: how far the farthest movable block is from its start ([`crate::body::maze::block_shift`]).
    pub block_shift: f64,
}

/// Whether an object is an apple (+1) or a bomb (−1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    Apple,
    Bomb,
}

/// One gather object.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Object {
    pub kind: ObjectKind,
    pub pos: [f64; 2],
    pub collected: bool,
}

impl Object {
    /// A gather's objects before the first reset: `apples` apples, then `bombs` bombs.
    pub fn apples_then_bombs(apples: usize, bombs: usize) -> Vec<Object> {
        (0..apples + bombs)
            .map(|i| Object {
                kind: if i < apples { ObjectKind::Apple } else { ObjectKind::Bomb },
                pos: [0.0; 2],
                collected: false,
            })
            .collect()
    }
}

/// The index of the uncollected apple nearest to `pos` (the closest-apple embedding's, and the
/// gather oracle's, target).
pub fn closest_apple(objects: &[Object], pos: &[f64]) -> Option<usize> {
    let d = |o: &Object| (o.pos[0] - pos[0]).powi(2) + (o.pos[1] - pos[1]).powi(2);
    objects
        .iter()
        .enumerate()
        .filter(|(_, o)| o.kind == ObjectKind::Apple && !o.collected)
        .min_by(|a, b| d(a.1).total_cmp(&d(b.1)))
        .map(|(i, _)| i)
}

/// Picks up every uncollected object within `radius` of `pos` (the boundary counts; rllab's
/// strict `<` differs from it only where a distance is exactly the radius) and counts it into
/// `step`, whose reward becomes apples − bombs.
fn pick_up(objects: &mut [Object], pos: &[f64], radius: f64, step: &mut TaskStep) {
    let r_sq = radius * radius;
    for o in objects.iter_mut().filter(|o| !o.collected) {
        if (o.pos[0] - pos[0]).powi(2) + (o.pos[1] - pos[1]).powi(2) <= r_sq {
            o.collected = true;
            match o.kind {
                ObjectKind::Apple => step.apples += 1,
                ObjectKind::Bomb => step.bombs += 1,
            }
        }
    }
    step.reward = step.apples as f64 - step.bombs as f64;
}

/// One step of either gather: the body moves, what it reaches is picked up and counted, and
/// the episode ends when the body ends it, when every object is taken (`end_when_cleared`), or
/// at `episode_len` (a cut).
pub(crate) fn gather_step<E: Body>(
    body: &mut E,
    action: &[f32],
    objects: &mut [Object],
    pickup_radius: f64,
    stats: &mut EpisodeCounters,
    episode_len: usize,
    end_when_cleared: bool,
) -> Result<TaskStep, EnvError> {
    let moved = body.step(action)?;
    stats.steps += 1;
    let mut step = TaskStep { body: moved.reward, ..Default::default() };
    pick_up(objects, body.position(), pickup_radius, &mut step);
    let cleared = end_when_cleared && objects.iter().all(|o| o.collected);
    step.terminal = moved.end.is_some() || cleared;
    step.truncated = !step.terminal && stats.steps >= episode_len;
    step.end = moved.end;
    stats.apples += step.apples;
    stats.bombs += step.bombs;
    stats.ret += step.reward;
    Ok(step)
}

/// A task: a body plus what it is asked to do.
pub trait Task: Send {
    fn spec(&self) -> &TaskSpec;
    /// Starts an episode drawn from `seed` alone (body state, goals, objects).
    fn reset(&mut self, seed: u64);
    fn step(&mut self, action: &[f32]) -> Result<TaskStep, EnvError>;
    /// The task observation (what the flat baseline sees).
    fn observation(&self) -> &[f64];
    /// The body underneath (its observation and position).
    fn body(&self) -> &dyn Body;
    /// Random goals: the active goal.
    fn goal(&self) -> Option<&[f64]> {
        None
    }
    /// Gather: apples first, then bombs.
    fn objects(&self) -> &[Object] {
        &[]
    }
    /// What the task tells the agent besides the body (HIRO's target), for πS; also the last
    /// values of [`Task::observation`].
    fn context(&self) -> &[f64] {
        &[]
    }
    fn stats(&self) -> &EpisodeCounters;
}

/// Builds the task a config names on the body it names.
pub fn make_task(cfg: &BodyConfig, task: &TaskConfig) -> Result<Box<dyn Task>, EnvError> {
    task.validate()?;
    let body = make_body(cfg)?;
    let episode_len = task.episode_len_for(cfg.kind);
    Ok(match task.kind {
        TaskKind::RandomGoals => Box::new(RandomGoals::new(body, task, episode_len)),
        TaskKind::Gather => Box::new(Gather::new(body, task, episode_len)?),
        TaskKind::SensorGather => Box::new(SensorGather::new(body, task, episode_len)?),
        TaskKind::Target => Box::new(Target::new(body, cfg.kind, task, episode_len)?),
    })
}

/// Seeds the task's own randomness apart from the body's (both come from the episode seed).
pub(crate) fn task_rng(seed: u64) -> rand_pcg::Pcg64Mcg {
    use rand::SeedableRng;
    rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x9E37_79B9_7F4A_7C15)
}
