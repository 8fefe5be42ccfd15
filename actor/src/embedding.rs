//! φ, the goal embedding z_t = φ(s_t) (thesis ch. 4), in one place: the fixed variants, the
//! learned embedding's input (which parts a state has, how each is scaled, their names, the
//! "apple collected" indicator), and z = S·a over that input.
//!
//! Fixed: the agent's position (random goals), or the closest uncollected apple relative to the
//! agent (gather; that apple is fixed while the goal is active).
//!
//! Learned (thesis 5.3.2): the gather state reshaped into parts of 2 values — the body's own
//! (position and velocity for the point mass; the torso's x-y for an Ant, whose joint angles
//! are no points in the plane), then each apple's and each bomb's position relative to the
//! agent — each scaled to about [−1, 1] (positions by the placement range, velocities by v_max,
//! relative positions by twice the range), then one flag per apple that reads 1 once it is
//! collected (when `[attention] indicator` is on). The point mass's body observation (πR's
//! input) is scaled the same way, since its goal input g − z lives in this normalised space;
//! an Ant's is left to πR's observation normalisation.

use crate::body::{BodyKind, EnvError, point_mass};
use crate::task::{ObjectKind, Task, TaskConfig, TaskKind};
use goalrl_agent::attention::{AttentionConfig, AttentionDims, AttentionKind, ReacherGoal, attend};
use goalrl_agent::setter::SetterAction;
use serde::{Deserialize, Serialize};

/// Which φ the hierarchical agent uses (`agent.embedding`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Embedding {
    /// The agent's position (x, or x-y).
    Position,
    /// A maze Ant's torso x, y and height: the first three values of its observation, with
    /// which HIRO's goal space begins (AntFall's target is in x-y-z).
    PositionHeight,
    /// A maze Ant's qpos[:15], the first fifteen values of its observation (torso x, y, z,
    /// its quaternion, the eight joints): HIRO's own goal space (efficient-hrl's
    /// `hiro_orig.gin`, 15-d subgoals), of which x-y is the "xy" variant.
    Qpos,
    /// The closest uncollected apple relative to the agent.
    ClosestApple,
    /// Learned: attention over the parts of the state ([attention] section).
    Attention,
}

/// Values per part of the learned embedding: every part is a point in the plane.
pub const PART_DIM: usize = 2;

/// Dimensions of z under [`Embedding::Qpos`].
pub const QPOS_DIM: usize = 15;

impl Embedding {
    /// Dimensions of z for a body whose position has `pos_dim` values.
    pub fn dim(self, pos_dim: usize) -> usize {
        match self {
            Embedding::Position => pos_dim,
            Embedding::PositionHeight => 3,
            Embedding::Qpos => QPOS_DIM,
            Embedding::ClosestApple | Embedding::Attention => PART_DIM,
        }
    }

    /// Whether z is the first values of a maze Ant's observation (x, y, then more).
    pub fn reads_maze_observation(self) -> bool {
        matches!(self, Embedding::PositionHeight | Embedding::Qpos)
    }
}

/// Where a part's two values come from.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Source {
    /// The task observation, from this offset (the point mass's own parts).
    Obs(usize),
    /// The body's x-y position (an Ant's observation leaves it out, as Gymnasium's does).
    Position,
    /// Object `i`'s position relative to the body: the gather observation ends with them, two
    /// values each, after a body observation whose length depends on the body's settings.
    Object(usize),
}

/// One part of the attention input: where its two values come from and their scale.
#[derive(Clone, Debug, PartialEq)]
struct Part {
    name: String,
    source: Source,
    scale: f32,
    /// The sign of the part's derivative by the body's position: +1 for the body's own parts,
    /// −1 for a position relative to the body.
    sign: f32,
}

/// The learned embedding's input for one task: `parts` × 2 scaled values, then the indicator.
#[derive(Clone, Debug, PartialEq)]
pub struct AttentionInput {
    kind: AttentionKind,
    goal_scale: f32,
    reacher_sees_part: bool,
    reacher_goal: ReacherGoal,
    parts: Vec<Part>,
    /// One flag per apple, or none.
    flags: usize,
    /// The body observation's scales (πR's input), one per body observation value (none: 1).
    body_scales: Vec<f32>,
    /// Apples and bombs, whose relative positions end the task observation.
    objects: usize,
}

impl AttentionInput {
    /// The input for `task` on `body`, or why attention cannot run there (naming the key).
    pub fn new(body: BodyKind, task: &TaskConfig, att: &AttentionConfig) -> Result<Self, EnvError> {
        let bad = |why: String| Err(EnvError::Config(format!("agent.embedding = \"attention\": {why}")));
        if task.kind != TaskKind::Gather {
            return bad(format!("needs task.kind = \"gather\", not {:?}", task.kind));
        }
        let range = task.placement_range as f32;
        // The body's own parts: the point mass's observation is a list of planar points; an
        // Ant's joint angles are not, so its own part is the torso's x-y alone.
        let position =
            Part { name: "position".into(), source: Source::Position, scale: 1.0 / range, sign: 1.0 };
        let (mut parts, body_scales) = match body {
            BodyKind::PointMass => {
                let v = 1.0 / point_mass::V_MAX as f32;
                let mut parts = vec![
                    Part { source: Source::Obs(0), ..position },
                    Part { name: "velocity".into(), source: Source::Obs(2), scale: v, sign: 1.0 },
                ];
                let scales = parts.iter().flat_map(|p| [p.scale; PART_DIM]).collect();
                parts.truncate(if att.velocity_part { 2 } else { 1 });
                (parts, scales)
            }
            BodyKind::Ant | BodyKind::AntRllab => (vec![position], Vec::new()),
            other => {
                return bad(format!(
                    "is defined for body.kind = \"point_mass\", \"ant\" and \"ant_rllab\", not {other:?}"
                ));
            }
        };
        let objects = (1..=task.apples)
            .map(|i| format!("apple {i}"))
            .chain((1..=task.bombs).map(|i| format!("bomb {i}")));
        for (i, name) in objects.enumerate() {
            parts.push(Part { name, source: Source::Object(i), scale: 0.5 / range, sign: -1.0 });
        }
        if att.reacher_sees_part && att.kind != AttentionKind::Hard {
            return bad("attention.reacher_sees_part needs attention.kind = \"hard\"".into());
        }
        if att.reacher_goal == ReacherGoal::Displacement && att.kind != AttentionKind::Hard {
            // Soft attention's z mixes parts whose derivatives may cancel: no inverse to take.
            return bad("attention.reacher_goal = \"displacement\" needs attention.kind = \"hard\"".into());
        }
        Ok(Self {
            kind: att.kind,
            goal_scale: att.goal_scale,
            reacher_sees_part: att.reacher_sees_part,
            reacher_goal: att.reacher_goal,
            flags: if att.indicator { task.apples } else { 0 },
            objects: task.apples + task.bombs,
            parts,
            body_scales,
        })
    }

    /// P, the number of parts.
    pub fn parts(&self) -> usize {
        self.parts.len()
    }

    /// f_att's input length: P·2 values, then the flags.
    pub fn len(&self) -> usize {
        PART_DIM * self.parts.len() + self.flags
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn kind(&self) -> AttentionKind {
        self.kind
    }

    pub fn goal_scale(&self) -> f32 {
        self.goal_scale
    }

    pub fn dims(&self) -> AttentionDims {
        AttentionDims { parts: self.parts(), input: self.len() }
    }

    /// The parts' names, in the order of the attention weights.
    pub fn names(&self) -> Vec<String> {
        self.parts.iter().map(|p| p.name.clone()).collect()
    }

    /// Part `part`'s two values in `task`'s current state, scaled.
    fn value(&self, task: &dyn Task, part: &Part, out: &mut [f32]) {
        let obs = task.observation();
        let raw = match part.source {
            Source::Obs(at) => &obs[at..at + PART_DIM],
            Source::Position => &task.body().position()[..PART_DIM],
            Source::Object(i) => {
                let at = obs.len() - PART_DIM * (self.objects - i);
                &obs[at..at + PART_DIM]
            }
        };
        for (o, &r) in out.iter_mut().zip(raw) {
            *o = r as f32 * part.scale;
        }
    }

    /// Writes the input for the task's current state into `out` (`len()` values).
    pub fn write(&self, task: &dyn Task, out: &mut [f32]) {
        let objects = task.objects().len();
        assert_eq!(objects, self.objects, "attention input built for another task's objects");
        let (values, flags) = out.split_at_mut(PART_DIM * self.parts.len());
        for (v, part) in values.chunks_exact_mut(PART_DIM).zip(&self.parts) {
            self.value(task, part, v);
        }
        let apples = task.objects().iter().filter(|o| o.kind == ObjectKind::Apple);
        for (f, o) in flags.iter_mut().zip(apples) {
            *f = o.collected as u8 as f32;
        }
    }
}

/// φ of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct Phi {
    pub embedding: Embedding,
    attention: Option<AttentionInput>,
    /// Values of the task's context πS sees beside z (MLP πS), carried where a learned
    /// embedding carries its input.
    context: usize,
    /// Values of the task's observation πS sees after the context (`setter.sees_observation`).
    observation: usize,
    /// πR sees 0 for the first two values of its body observation, a maze Ant's x, y
    /// (`agent.reacher_hides_position`).
    hides_position: bool,
}

impl Phi {
    /// A fixed embedding (position or closest apple).
    pub fn fixed(embedding: Embedding) -> Self {
        assert_ne!(embedding, Embedding::Attention, "a learned embedding needs its input: Phi::new");
        Self { embedding, attention: None, context: 0, observation: 0, hides_position: false }
    }

    /// The same φ, with πS also given the task's `context` values (MLP πS; fixed φ only).
    pub fn with_context(self, context: usize) -> Self {
        assert!(self.attention.is_none() || context == 0, "a learned embedding carries its own input");
        Self { context, ..self }
    }

    /// The same φ, with πS also given the first `observation` values of the task's
    /// observation after its context (MLP πS; fixed φ only).
    pub fn with_observation(self, observation: usize) -> Self {
        assert!(self.attention.is_none() || observation == 0, "a learned embedding carries its own input");
        Self { observation, ..self }
    }

    /// The same φ, with πR seeing 0 for its body observation's first two values (a maze Ant's
    /// x, y: HIRO's `ZERO_OBS` for its low level under 15-d goals; fixed φ only).
    pub fn hiding_position(self, hides_position: bool) -> Self {
        assert!(self.attention.is_none() || !hides_position, "a learned embedding scales the body itself");
        Self { hides_position, ..self }
    }

    /// Values πS sees beside z: the task's context, then any of its observation.
    pub fn context(&self) -> usize {
        self.context + self.observation
    }

    /// Writes what πS sees beside z for `task` into `out` ([`Phi::context`] values).
    pub fn write_context(&self, task: &dyn Task, out: &mut [f32]) {
        let (c, o) = (self.context, self.observation);
        for (x, &v) in out[..c].iter_mut().zip(task.context()) {
            *x = v as f32;
        }
        for (x, &v) in out[c..c + o].iter_mut().zip(task.observation()) {
            *x = v as f32;
        }
    }

    /// φ for a config: `attention` is its `[attention]` section, required with
    /// `embedding = "attention"` and refused without.
    pub fn new(
        embedding: Embedding,
        body: BodyKind,
        task: &TaskConfig,
        attention: Option<&AttentionConfig>,
    ) -> Result<Self, EnvError> {
        let attention = match (embedding, attention) {
            (Embedding::Attention, Some(att)) => Some(AttentionInput::new(body, task, att)?),
            (Embedding::Attention, None) | (_, Some(_)) => {
                return Err(EnvError::Config(
                    "agent.embedding = \"attention\" and an [attention] section go together".into(),
                ));
            }
            (_, None) => None,
        };
        if embedding.reads_maze_observation() && body.maze().is_none() {
            let name = if embedding == Embedding::Qpos { "qpos" } else { "position_height" };
            return Err(EnvError::Config(format!(
                "agent.embedding = \"{name}\" reads the first values of a maze Ant's observation (x, y, z, …): body.kind = \"ant_maze\", \"ant_push\" or \"ant_fall\", not {body:?}"
            )));
        }
        Ok(Self { embedding, attention, context: 0, observation: 0, hides_position: false })
    }

    pub fn attention(&self) -> Option<&AttentionInput> {
        self.attention.as_ref()
    }

    /// What a πS fragment's `parts` carry per goal: the attention input, or the task's
    /// context (0 for neither).
    pub fn input_len(&self) -> usize {
        self.attention.as_ref().map_or(self.context(), AttentionInput::len)
    }

    /// Inputs πR gets besides its body observation and g − z: the attended part's one-hot
    /// (`attention.reacher_sees_part`), or none.
    pub fn reacher_extra_dim(&self) -> usize {
        self.attention.as_ref().filter(|a| a.reacher_sees_part).map_or(0, AttentionInput::parts)
    }

    /// Writes those inputs for the goal `action` set.
    pub fn write_reacher_extra(&self, action: &SetterAction, out: &mut [f32]) {
        for (j, o) in out.iter_mut().enumerate() {
            *o = (j == action.choice) as u8 as f32;
        }
    }

    /// What πR's goal input multiplies g − z by for the goal `action` set: 1, or with
    /// `attention.reacher_goal = "displacement"` the inverse of the attended part's derivative
    /// by the body's position (±1 / (goal_scale · the part's scale)), which makes it the body
    /// displacement in world units (a velocity part: the change of velocity).
    pub fn goal_gain(&self, action: &SetterAction) -> f32 {
        match &self.attention {
            Some(input) if input.reacher_goal == ReacherGoal::Displacement => {
                let part = &input.parts[action.choice];
                part.sign / (input.goal_scale * part.scale)
            }
            _ => 1.0,
        }
    }

    /// The scale of each body observation value in πR's input (1 for a fixed embedding; 0 for
    /// a hidden position).
    pub fn body_scale(&self, i: usize) -> f32 {
        if self.hides_position && i < 2 {
            return 0.0;
        }
        self.attention.as_ref().and_then(|a| a.body_scales.get(i).copied()).unwrap_or(1.0)
    }

    /// z_t for `task` under the active goal: `apple` is the closest-apple embedding's apple,
    /// `action` the learned one's attention, `x` a buffer for its input.
    pub fn embed(
        &self,
        task: &dyn Task,
        apple: Option<usize>,
        action: &SetterAction,
        x: &mut Vec<f32>,
        z: &mut [f32],
    ) {
        let pos = task.body().position();
        match (self.embedding, &self.attention) {
            (Embedding::Position, _) => {
                for (zi, p) in z.iter_mut().zip(pos) {
                    *zi = *p as f32;
                }
            }
            (Embedding::PositionHeight | Embedding::Qpos, _) => {
                for (zi, p) in z.iter_mut().zip(&task.body().observation()[..self.embedding.dim(2)]) {
                    *zi = *p as f32;
                }
            }
            (Embedding::ClosestApple, _) => match apple {
                Some(i) => {
                    let o = task.objects()[i].pos;
                    z[0] = (o[0] - pos[0]) as f32;
                    z[1] = (o[1] - pos[1]) as f32;
                }
                None => z.fill(0.0),
            },
            // Hard attention needs only the attended part: this runs two or three times per
            // environment step, and the whole input is P parts plus the flags.
            (Embedding::Attention, Some(input)) if input.kind == AttentionKind::Hard => {
                input.value(task, &input.parts[action.choice], z);
                z.iter_mut().for_each(|zd| *zd *= input.goal_scale);
            }
            (Embedding::Attention, Some(input)) => {
                x.resize(input.len(), 0.0);
                input.write(task, x);
                attend(input.kind, input.goal_scale, x, &action.weights, action.choice, z);
            }
            (Embedding::Attention, None) => unreachable!("Phi::new gives attention its input"),
        }
    }
}
