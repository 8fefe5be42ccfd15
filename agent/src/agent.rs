//! The whole agent of one experiment: which levels exist, their tensors in one flat parameter
//! vector, and how that vector is initialised and checked.
//!
//! - Flat A3C: πR's networks on the task observation, no goal.
//! - Hierarchical: πR on body observation ⧺ (g − z_t), plus πS (unless πS is random: then the
//!   goals are the random-goals task's own, or near a random part of a learned embedding) and,
//!   for a learned embedding, the attention inside πS.

use crate::attention::{AttentionConfig, AttentionDims};
use crate::params::{Layout, ParamError};
use crate::reacher::{Reacher, ReacherConfig};
use crate::setter::{Setter, SetterConfig, SetterKind};
use crate::td3::Td3Config;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

/// Flat baseline or two levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentKind {
    Flat,
    Hierarchical,
}

/// Everything that shapes the parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentSpec {
    pub kind: AgentKind,
    /// The body's observation (πR's input in the hierarchical agent).
    pub body_obs_dim: usize,
    /// What πR sees besides the body and g − z (the attended part's one-hot, or nothing).
    pub reacher_extra_dim: usize,
    /// The task's observation (the flat agent's input).
    pub task_obs_dim: usize,
    pub act_dim: usize,
    /// Goal-space dimension k.
    pub goal_dim: usize,
    /// The task's context πS sees (HIRO's target; read by the MLP πS only).
    pub context_dim: usize,
    pub reacher: ReacherConfig,
    pub setter: SetterConfig,
    /// A learned embedding, with the sizes of its input.
    pub attention: Option<(AttentionConfig, AttentionDims)>,
    /// πS learns off-policy (MLP πS; `[setter_td3]`), or by A3C.
    pub setter_td3: Option<Td3Config>,
}

/// The agent: layout and modules.
#[derive(Clone, Debug, PartialEq)]
pub struct Agent {
    pub spec: AgentSpec,
    pub layout: Layout,
    pub reacher: Reacher,
    pub setter: Option<Setter>,
}

impl Agent {
    pub fn new(spec: &AgentSpec) -> Self {
        let mut layout = Layout::default();
        let (reacher, setter) = match spec.kind {
            AgentKind::Flat => {
                (Reacher::new(&mut layout, "flat", spec.task_obs_dim, 0, spec.act_dim, &spec.reacher), None)
            }
            AgentKind::Hierarchical => {
                let r = Reacher::new(
                    &mut layout,
                    "reacher",
                    spec.body_obs_dim + spec.reacher_extra_dim,
                    spec.goal_dim,
                    spec.act_dim,
                    &spec.reacher,
                );
                let s = (spec.setter.kind != SetterKind::Random).then(|| {
                    let (k, c) = (spec.goal_dim, spec.context_dim);
                    Setter::new(
                        &mut layout,
                        "setter",
                        k,
                        c,
                        &spec.setter,
                        spec.attention,
                        spec.setter_td3.as_ref(),
                    )
                });
                (r, s)
            }
        };
        Self { spec: spec.clone(), layout, reacher, setter }
    }

    /// Fresh parameters, PyTorch-style initialisation, from `seed` alone.
    pub fn init_params(&self, seed: u64) -> Vec<f32> {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut p = vec![0.0; self.layout.len];
        self.reacher.init(&mut p, &mut rng);
        if let Some(s) = &self.setter {
            s.init(&mut p, &mut rng);
        }
        p
    }

    /// Checks a received parameter vector: layout hash, length, finiteness.
    pub fn check_params(&self, p: &[f32], layout_hash: u64) -> Result<(), ParamError> {
        let expected = self.layout.hash();
        if layout_hash != expected {
            return Err(ParamError::LayoutHash { got: layout_hash, expected });
        }
        self.layout.check(p)
    }
}
