//! The bodies an agent controls, behind one [`Body`] interface: a 2-D point mass and MuJoCo's
//! HalfCheetah and Ant with Gymnasium v5 semantics.
//!
//! An `Body` knows nothing of goals, apples or time limits; those belong to the tasks in
//! [`crate::task`]. It reports its reward split into named terms, so that a task can add the
//! control-based terms to an intrinsic reward (thesis eq. 5.1).

mod ant;
mod half_cheetah;
pub mod maze;
mod mujoco;
pub mod point_mass;

pub use ant::{Ant, AntVariant, model_xml as ant_model_xml, walls_in_world_body};
pub use half_cheetah::HalfCheetah;
pub use mujoco::{FRAME_SKIP, MujocoBody, assets_dir};
pub use point_mass::PointMass;

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The reward of one step, split into the terms of the Gymnasium definition.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    /// Forward velocity reward (x velocity).
    pub forward: f64,
    /// Action cost, already negative (−w·Σa²).
    pub control: f64,
    /// Contact-force cost, already negative (Ant only).
    pub contact: f64,
    /// Survival bonus while healthy (Ant only).
    pub healthy: f64,
}

impl RewardTerms {
    /// The body's own reward: the sum of every term.
    pub fn total(&self) -> f64 {
        self.forward + self.control + self.contact + self.healthy
    }
    /// The control-based terms ("c_t" of thesis eq. 5.1): action and contact costs × `cost_scale`
    /// (`agent.control_cost_scale`), and with `survival` the survival bonus
    /// (`agent.survival_bonus`).
    pub fn c_t(&self, survival: bool, cost_scale: f64) -> f64 {
        cost_scale * (self.control + self.contact) + if survival { self.healthy } else { 0.0 }
    }
}

/// Why a body ended its episode by itself (time limits are the task's business).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum EndReason {
    /// Ant's torso height left the healthy range, or its state is not finite.
    Unhealthy,
    /// The simulation diverged (MuJoCo's bad-qpos/qvel/qacc warning); the state was reset.
    Unstable(String),
}

impl std::fmt::Display for EndReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EndReason::Unhealthy => write!(f, "unhealthy"),
            EndReason::Unstable(what) => write!(f, "unstable simulation: {what}"),
        }
    }
}

/// What one body step produced.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BodyStep {
    pub reward: RewardTerms,
    /// `Some` when the body ended the episode (a terminal state, not a time-limit cut).
    pub end: Option<EndReason>,
}

/// Errors of environment construction and stepping.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("action has {got} components, {env} expects {expected}")]
    ActionLength { env: &'static str, got: usize, expected: usize },
    #[error("action component {index} is {value} ({env} takes only finite actions)")]
    ActionNotFinite { env: &'static str, index: usize, value: f32 },
    #[error(
        "model file {path} could not be loaded: {reason}; run scripts/setup.sh to fetch the Gymnasium models, or set GOALRL_ASSETS_DIR"
    )]
    Model { path: PathBuf, reason: String },
    #[error("{0}")]
    Config(String),
}

/// A body an agent controls.
///
/// `reset` then any number of `step`s; after a step that returned `end: Some(..)` the caller
/// must `reset` before stepping again.
pub trait Body: Send {
    /// Name used in configs and messages.
    fn name(&self) -> &'static str;
    fn obs_dim(&self) -> usize;
    fn act_dim(&self) -> usize;
    /// Dimensions of [`Body::position`]: 1 (HalfCheetah) or 2 (Ant, point mass).
    fn pos_dim(&self) -> usize;
    /// Time one step stands for, in seconds (1 for the point mass, whose unit is the step).
    fn dt(&self) -> f64;
    /// What a policy output of ±1 means for this body: the rollout multiplies its [−1, 1]
    /// actions by this, so the whole tanh range is usable (the point mass accepts ±0.1).
    fn action_scale(&self) -> f32 {
        1.0
    }
    /// Starts an episode whose initial state is drawn from `seed` alone.
    fn reset(&mut self, seed: u64);
    /// Applies `action` (each component in [−1, 1] by convention) for one step.
    fn step(&mut self, action: &[f32]) -> Result<BodyStep, EnvError>;
    /// The current observation (`obs_dim` values).
    fn observation(&self) -> &[f64];
    /// The agent's position in the plane (`pos_dim` values).
    fn position(&self) -> &[f64];
    /// Where the body faces in the plane (radians from +x), for bodies that have a front.
    fn heading(&self) -> Option<f64> {
        None
    }
    /// The movable blocks' slide joints, the qpos after the body's own (HIRO's AntPush: x, y;
    /// AntFall: y, z), which no observation contains; empty for bodies without blocks.
    fn blocks(&self) -> &[f64] {
        &[]
    }
}

impl<E: Body + ?Sized> Body for Box<E> {
    fn name(&self) -> &'static str {
        (**self).name()
    }
    fn obs_dim(&self) -> usize {
        (**self).obs_dim()
    }
    fn act_dim(&self) -> usize {
        (**self).act_dim()
    }
    fn pos_dim(&self) -> usize {
        (**self).pos_dim()
    }
    fn dt(&self) -> f64 {
        (**self).dt()
    }
    fn action_scale(&self) -> f32 {
        (**self).action_scale()
    }
    fn reset(&mut self, seed: u64) {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<BodyStep, EnvError> {
        (**self).step(action)
    }
    fn observation(&self) -> &[f64] {
        (**self).observation()
    }
    fn position(&self) -> &[f64] {
        (**self).position()
    }
    fn heading(&self) -> Option<f64> {
        (**self).heading()
    }
    fn blocks(&self) -> &[f64] {
        (**self).blocks()
    }
}

/// Checks an action's length and finiteness; every body calls it before touching its state.
pub(crate) fn check_action(env: &'static str, action: &[f32], expected: usize) -> Result<(), EnvError> {
    if action.len() != expected {
        return Err(EnvError::ActionLength { env, got: action.len(), expected });
    }
    if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
        return Err(EnvError::ActionNotFinite { env, index, value });
    }
    Ok(())
}

/// Which body to simulate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BodyKind {
    PointMass,
    HalfCheetah,
    Ant,
    /// The Ant of rllab's AntGather (SNN4HRL, HIRO, HRAC): see `ant.rs`.
    AntRllab,
    /// HIRO's Ant in its AntMaze, AntPush and AntFall arenas: see `maze.rs`.
    AntMaze,
    AntPush,
    AntFall,
}

impl BodyKind {
    /// Which Ant the kind is (`contact_forces`: Gymnasium's only), or `None` for another body.
    pub fn ant_variant(self, contact_forces: bool) -> Option<AntVariant> {
        match self {
            BodyKind::Ant => Some(AntVariant::Gymnasium { contact_forces }),
            BodyKind::AntRllab => Some(AntVariant::Rllab),
            _ => self.maze().map(AntVariant::Maze),
        }
    }

    /// The HIRO arena the body stands in, if any.
    pub fn maze(self) -> Option<maze::Maze> {
        match self {
            BodyKind::AntMaze => Some(maze::Maze::Maze),
            BodyKind::AntPush => Some(maze::Maze::Push),
            BodyKind::AntFall => Some(maze::Maze::Fall),
            _ => None,
        }
    }
}

/// The `[body]` section of a config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BodyConfig {
    /// Earlier versions spelled it `env.body`; their run directories still load.
    #[serde(alias = "body")]
    pub kind: BodyKind,
    /// Ant only: include the 78 clipped contact forces in the observation (Gymnasium v5 default).
    pub ant_contact_forces: bool,
    /// Directory holding half_cheetah.xml and ant.xml; default: what scripts/setup.sh fetched.
    pub assets_dir: Option<PathBuf>,
}

impl Default for BodyConfig {
    fn default() -> Self {
        Self { kind: BodyKind::PointMass, ant_contact_forces: true, assets_dir: None }
    }
}

/// Builds the body a config names.
pub fn make_body(cfg: &BodyConfig) -> Result<Box<dyn Body>, EnvError> {
    let dir = cfg.assets_dir.clone().unwrap_or_else(assets_dir);
    Ok(match cfg.kind {
        BodyKind::PointMass => Box::new(PointMass::new()),
        BodyKind::HalfCheetah => Box::new(HalfCheetah::new(&dir.join("half_cheetah.xml"))?),
        ant => {
            let variant = ant.ant_variant(cfg.ant_contact_forces).expect("every other body is an Ant");
            Box::new(Ant::new(&dir.join("ant.xml"), variant)?)
        }
    })
}
