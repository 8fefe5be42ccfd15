//! The algorithm side of the learner, with no I/O: one A3C update per full batch
//! ([`Learner::learn`]: forward, V-trace or n-step returns, losses, backward, fixed entries
//! masked, global-norm clipping, RMSprop). A non-finite loss or gradient skips the update
//! (counted, never applied). Batches come from the [`Batcher`](crate::batcher::Batcher).

use crate::batcher::{Batch, BatcherConfig};
use goalrl_agent::a3c::{A3cConfig, LossStats};
use goalrl_agent::agent::Agent;
use goalrl_agent::reacher::ReacherWorkspace;
use goalrl_agent::rmsprop::{RmsProp, RmsPropConfig, clip_global_norm};
use goalrl_agent::setter::SetterWorkspace;
use goalrl_protocol::{ReacherLayout, SetterLayout};
use serde::{Deserialize, Serialize};

/// Learner settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearnerConfig {
    pub batch_fragments: usize,
    pub setter_batch_fragments: usize,
    pub max_policy_lag: u64,
    pub grad_clip: f32,
    pub reacher: A3cConfig,
    pub setter: A3cConfig,
    pub optimizer: RmsPropConfig,
}

/// Counters that survive a restart (stored in checkpoints).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Updates applied, both levels: the parameter version.
    pub version: u64,
    pub reacher_updates: u64,
    pub setter_updates: u64,
    pub env_steps: u64,
    pub episodes: u64,
    pub fragments_trained: u64,
    pub dropped_mismatch: u64,
    pub dropped_stale: u64,
    pub skipped_updates: u64,
    pub consumed_reacher: u64,
    pub consumed_setter: u64,
}

/// What one update measured.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateStats {
    pub setter: bool,
    pub loss: LossStats,
    pub grad_norm: f32,
    pub lag_mean: f32,
}

/// The learner's state.
pub struct Learner {
    pub agent: Agent,
    pub cfg: LearnerConfig,
    pub params: Vec<f32>,
    pub optimizer: RmsProp,
    pub counters: Counters,
    /// The learning rate's factor now (1 but under `optimizer.anneal`, set by the worker).
    pub lr_scale: f32,
    grad: Vec<f32>,
    reacher_ws: ReacherWorkspace,
    setter_ws: SetterWorkspace,
}

impl Learner {
    pub fn new(agent: Agent, cfg: LearnerConfig, params: Vec<f32>) -> Self {
        let n = params.len();
        Self {
            optimizer: RmsProp::new(cfg.optimizer, n),
            grad: vec![0.0; n],
            agent,
            cfg,
            params,
            counters: Counters::default(),
            lr_scale: 1.0,
            reacher_ws: ReacherWorkspace::default(),
            setter_ws: SetterWorkspace::default(),
        }
    }

    /// What a [`Batcher`](crate::batcher::Batcher) for this learner checks fragments against.
    pub fn batcher_config(&self, reacher: ReacherLayout, setter: SetterLayout) -> BatcherConfig {
        let att = self.agent.setter.as_ref().and_then(|s| s.attention.as_ref());
        BatcherConfig {
            reacher,
            setter,
            reacher_fragments: self.cfg.batch_fragments,
            setter_fragments: self.cfg.setter_batch_fragments,
            layout_hash: self.agent.layout.hash(),
            max_policy_lag: self.cfg.max_policy_lag,
            learned_setter: self.agent.setter.is_some(),
            n_parts: att.map_or(0, |a| a.parts),
        }
    }

    /// One update from a full batch; `None` when it was skipped (a non-finite loss or gradient,
    /// or a batch the level's loss refuses).
    pub fn learn(&mut self, batch: &Batch) -> Option<UpdateStats> {
        self.grad.fill(0.0);
        let (params, grad) = (&mut self.params, &mut self.grad);
        let loss = match batch {
            Batch::Reacher(b, _) => {
                let r = &self.agent.reacher;
                if let Some(n) = &r.obs_norm {
                    // The statistics take this batch's steps (not the bootstrap column, which
                    // is the next fragment's first step) before it is trained on.
                    let n_in = b.inputs.len() / ((b.steps.t + 1) * b.steps.b);
                    n.update(params, n_in, &b.inputs[..n_in * b.steps.tb()]);
                }
                r.loss_and_grad(params, b, &self.cfg.reacher, grad, &mut self.reacher_ws)
            }
            Batch::Setter(b, _) => {
                let s = self
                    .agent
                    .setter
                    .as_ref()
                    .expect("the batcher refuses πS fragments without a learned πS");
                s.loss_and_grad(params, b, &self.cfg.setter, grad, &mut self.setter_ws)
            }
        };
        self.apply(loss.map_err(|e| e.to_string()), batch)
    }

    /// Clips and applies the gradient in `self.grad`, or skips a non-finite one.
    fn apply(&mut self, loss: Result<LossStats, String>, batch: &Batch) -> Option<UpdateStats> {
        let (setter, lag_mean) = match batch {
            Batch::Reacher(_, lag) => (false, *lag),
            Batch::Setter(_, lag) => (true, *lag),
        };
        let loss = match loss {
            Ok(l) if l.policy_loss.is_finite() && l.value_loss.is_finite() => l,
            Ok(l) => {
                self.counters.skipped_updates += 1;
                tracing::warn!(
                    policy_loss = l.policy_loss,
                    value_loss = l.value_loss,
                    setter,
                    "non-finite loss; update skipped"
                );
                return None;
            }
            Err(e) => {
                self.counters.skipped_updates += 1;
                tracing::warn!(error = %e, setter, "bad batch; update skipped");
                return None;
            }
        };
        self.agent.layout.mask_fixed(&mut self.grad);
        let grad_norm = match clip_global_norm(&mut self.grad, self.cfg.grad_clip, &self.agent.layout) {
            Ok(n) => n,
            Err(e) => {
                self.counters.skipped_updates += 1;
                tracing::warn!(error = %e, setter, "update skipped");
                return None;
            }
        };
        self.optimizer.step_scaled(&mut self.params, &self.grad, self.lr_scale);
        self.counters.version += 1;
        if setter {
            self.counters.setter_updates += 1;
            if let Some(s) = &self.agent.setter {
                s.schedule(&mut self.params, self.counters.setter_updates);
            }
        } else {
            self.counters.reacher_updates += 1;
        }
        Some(UpdateStats { setter, loss, grad_norm, lag_mean })
    }
}
