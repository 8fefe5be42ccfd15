//! The learned goal embedding's network (thesis 3.2.4, eq. 3.17): f_att over the flattened
//! parts of the state, the attention weights a = softmax(f_att(x)), and z = S·a, soft
//! (differentiated through) or hard (a sampled part, trained as a discrete action).
//!
//! Which parts a state has and how they are scaled is the actor's φ (`goalrl_actor::embedding`);
//! this module sees only `parts` vectors of `k` values, then whatever else the input carries.

use crate::activation::{elu_backward, elu_inplace};
use crate::linear::Linear;
use crate::mat::ensure;
use crate::params::Layout;
use nalgebra::DMatrix;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Soft or hard attention.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttentionKind {
    Soft,
    Hard,
}

/// f_att's shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttentionNet {
    Linear,
    /// Linear + ELU → Linear.
    Mlp,
}

/// What πR's goal input says of the attended part (hard attention).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReacherGoal {
    /// g − z, as with a fixed embedding (the thesis).
    Difference,
    /// Not in the thesis: the body displacement the goal asks for, J⁻¹(g − z) with J the
    /// part's derivative by the body's position. For a relative position z = object − body it
    /// is −(g − z), for the body's own position +(g − z), each in world units: one rule ("move
    /// along your input") for every part, where with the difference πR must learn the sign
    /// per part.
    Displacement,
}

/// The `[attention]` section: a learned embedding (thesis 5.3).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AttentionConfig {
    pub kind: AttentionKind,
    pub net: AttentionNet,
    /// Hidden units of the `mlp` f_att (thesis: 16).
    pub hidden: usize,
    /// Feed the "apple collected" indicator to f_att.
    pub indicator: bool,
    /// Entropy bonus on the attention weights.
    pub entropy_beta: f32,
    /// Not in the thesis: z = goal_scale·S·a. f_att's input is normalised to about [−1, 1]
    /// (thesis 5.3.2), and by default so is the goal space; 20 gives relative positions world
    /// units again, so that the goal threshold, πS's variance and πR's reward scale keep their
    /// thesis values (which are in world units).
    pub goal_scale: f32,
    /// Not in the thesis: πR's input also carries a one-hot of the attended part (hard
    /// attention), since the action that moves z towards g differs between parts (to move a relative
    /// position towards g the body moves against g − z, to move its own position along it).
    pub reacher_sees_part: bool,
    /// πR's goal input: `difference` (the thesis) or `displacement` (hard attention only).
    pub reacher_goal: ReacherGoal,
    /// Not in the thesis (0: off): for this many trained env steps πR alone learns, on random
    /// goals over every part (g ~ N(z_part, warmup_var·I), a uniformly random part, as
    /// `setter.kind = "random"` does), before πS sets them. Counted in πR updates of
    /// `run.batch_fragments · run.t_max` steps, since no πS update happens meanwhile.
    pub warmup_env_steps: u64,
    /// The variance of the warm-up's goals around z, in goal space (4: σ = 2 world units for
    /// an object with `goal_scale = 20`).
    pub warmup_var: f32,
    /// The point mass's velocity is a part attention may choose (the thesis: on). Off, the
    /// parts are its position and the objects: a velocity goal is no place to go, and after
    /// their peak runs put two goals of five on it, none reached (docs/RESULTS.md, issue 22).
    pub velocity_part: bool,
}

impl Default for AttentionConfig {
    fn default() -> Self {
        Self {
            kind: AttentionKind::Hard,
            net: AttentionNet::Linear,
            hidden: 16,
            indicator: true,
            entropy_beta: 0.01,
            goal_scale: 1.0,
            reacher_sees_part: false,
            reacher_goal: ReacherGoal::Difference,
            warmup_env_steps: 0,
            warmup_var: 4.0,
            velocity_part: true,
        }
    }
}

/// Sizes of the learned embedding's input, as φ defines them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AttentionDims {
    /// P, the parts attention chooses from.
    pub parts: usize,
    /// f_att's input: the P·k part values, then any extra inputs (e.g. the indicator).
    pub input: usize,
}

/// f_att and its tensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attention {
    pub cfg: AttentionConfig,
    pub parts: usize,
    pub input: usize,
    first: Linear,
    second: Option<Linear>,
}

impl Attention {
    pub fn new(layout: &mut Layout, name: &str, cfg: AttentionConfig, dims: AttentionDims) -> Self {
        let (first, second) = match cfg.net {
            AttentionNet::Linear => {
                (Linear::new(layout, &format!("{name}.att"), dims.input, dims.parts), None)
            }
            AttentionNet::Mlp => (
                Linear::new(layout, &format!("{name}.att1"), dims.input, cfg.hidden),
                Some(Linear::new(layout, &format!("{name}.att2"), cfg.hidden, dims.parts)),
            ),
        };
        Self { cfg, parts: dims.parts, input: dims.input, first, second }
    }

    pub fn init(&self, p: &mut [f32], rng: &mut impl Rng) {
        self.first.init(p, rng);
        if let Some(s) = self.second {
            s.init(p, rng);
        }
    }

    pub fn hard(&self) -> bool {
        self.cfg.kind == AttentionKind::Hard
    }

    /// Logits (parts × N) for inputs x (input × N); `hidden` keeps the mlp's activations.
    pub fn logits(&self, p: &[f32], x: &[f32], hidden: &mut DMatrix<f32>, logits: &mut DMatrix<f32>) {
        let n = x.len() / self.input;
        ensure(logits, self.parts, n);
        match self.second {
            None => self.first.forward(p, x, logits.as_mut_slice()),
            Some(second) => {
                ensure(hidden, self.cfg.hidden, n);
                self.first.forward(p, x, hidden.as_mut_slice());
                elu_inplace(hidden.as_mut_slice());
                second.forward(p, hidden.as_slice(), logits.as_mut_slice());
            }
        }
    }

    /// Accumulates the gradient of f_att's tensors into `g` from dL/dlogits (parts × N).
    pub fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        d_logits: &[f32],
        hidden: &DMatrix<f32>,
        d_hidden: &mut DMatrix<f32>,
        g: &mut [f32],
    ) {
        match self.second {
            None => self.first.backward(p, x, d_logits, g, None),
            Some(second) => {
                ensure(d_hidden, self.cfg.hidden, hidden.ncols());
                second.backward(p, hidden.as_slice(), d_logits, g, Some(d_hidden.as_mut_slice()));
                elu_backward(d_hidden.as_mut_slice(), hidden.as_slice());
                self.first.backward(p, x, d_hidden.as_slice(), g, None);
            }
        }
    }
}

/// z = scale·S·a for one sample (eq. 3.17), S being the first `weights.len()` parts of `k`
/// values of `x`: the attended part for hard attention, the weighted sum for soft.
pub fn attend(kind: AttentionKind, scale: f32, x: &[f32], weights: &[f32], choice: usize, z: &mut [f32]) {
    let k = z.len();
    match kind {
        AttentionKind::Hard => {
            for (zd, &xd) in z.iter_mut().zip(&x[choice * k..(choice + 1) * k]) {
                *zd = scale * xd;
            }
        }
        AttentionKind::Soft => {
            z.fill(0.0);
            for (j, &a) in weights.iter().enumerate() {
                for (zd, &xd) in z.iter_mut().zip(&x[j * k..(j + 1) * k]) {
                    *zd += scale * a * xd;
                }
            }
        }
    }
}
