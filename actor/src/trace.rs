//! A recorded evaluation episode (`goalrl eval --trace FILE`): where the body went, the goals it
//! was given, the objects, πR's value estimates and πS's attention weights, step by step.

use crate::task::ObjectKind;
use goalrl_agent::td3::GridBest;
use serde::{Deserialize, Serialize};

/// One object of a gather episode, and the step it was collected at.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TraceObject {
    pub kind: ObjectKind,
    pub pos: [f64; 2],
    pub collected_at: Option<usize>,
}

/// One cell of a HIRO arena, as an x-y rectangle [x0, y0, x1, y1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TraceCell {
    /// "wall", "chasm", "block" (a movable block where it starts) or "block_end" (where the
    /// episode left it).
    pub kind: String,
    pub rect: [f64; 4],
}

/// One environment step, recorded before the action is applied.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    /// The body's position (x, or x-y).
    pub pos: Vec<f64>,
    /// The active goal in goal space, and where it lies in the world when the embedding says
    /// (position and closest-apple embeddings; `None` for learned goals).
    pub goal: Vec<f32>,
    pub goal_world: Option<Vec<f64>>,
    /// The embedding z_t = φ(s_t) the goal is compared with.
    pub z: Vec<f32>,
    /// πR's (or the flat agent's) value estimate.
    pub value: f32,
    /// πS's attention weights over the state's parts when the goal was set (empty without
    /// attention), and the attended part.
    pub weights: Vec<f32>,
    pub choice: usize,
    /// The off-policy πS's critics, min(Q₁, Q₂), at the active goal's offset, and the best
    /// offset of a grid over f's bound with its value (MLP πS with `[setter_td3]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub critic: Option<GridBest>,
    /// The goal was reached on this step.
    pub reached: bool,
    pub reward: f64,
}

/// The first episode of environment 0.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    pub body: String,
    pub objects: Vec<TraceObject>,
    /// Names of the attention parts, in the order of `weights`.
    pub parts: Vec<String>,
    pub steps: Vec<TraceStep>,
    /// The episode ended (a trace is written once it has).
    pub done: bool,
    /// HIRO's arenas: their walls, chasms and blocks, and the target with its success radius.
    #[serde(default)]
    pub arena: Vec<TraceCell>,
    #[serde(default)]
    pub target: Option<(Vec<f64>, f64)>,
    /// The movable blocks' slide joints after the episode's last step ([`crate::body::Body::blocks`]).
    #[serde(default)]
    pub blocks_end: Vec<f64>,
}
