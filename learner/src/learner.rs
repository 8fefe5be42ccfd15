//! The algorithm side of the learner, with no I/O: one A3C update per full batch
//! ([`Learner::learn`]: forward, V-trace or n-step returns, losses, backward, fixed entries
//! masked, global-norm clipping, RMSprop); with `[setter_td3]`, πS's batches go into a replay
//! and are trained on by TD3 steps instead. A non-finite loss or gradient skips the update
//! (counted, never applied). Batches come from the [`Batcher`](crate::batcher::Batcher).

use crate::batcher::{Batch, BatcherConfig};
use goalrl_agent::a3c::{A3cConfig, LossStats};
use goalrl_agent::agent::Agent;
use goalrl_agent::novelty::{Novelty, NoveltyState};
use goalrl_agent::reacher::ReacherWorkspace;
use goalrl_agent::replay::{Relabel, Replay, ReplayState};
use goalrl_agent::rmsprop::{RmsProp, RmsPropConfig, clip_norm_in};
use goalrl_agent::setter::{SetterBatch, SetterWorkspace};
use goalrl_agent::td3::Td3Workspace;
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
    /// Seeds the off-policy πS's replay sampling and noise.
    pub seed: u64,
    /// The off-policy πS's hindsight targets (`setter_td3.relabel` > 0).
    pub relabel: Option<Relabel>,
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

/// The off-policy πS's state beside its parameters: the replay, and the counters that pace its
/// TD3 steps (checkpointed, so that `--resume` goes on with the replay it stopped with).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OffPolicyState {
    pub replay: ReplayState,
    /// Gradient steps owed to the goal-steps received.
    pub credit: f32,
    /// Gradient steps taken (the policy delay counts them).
    pub steps: u64,
    /// The exploration bonus's counts (`setter_td3.novelty`).
    pub novelty: Option<NoveltyState>,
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
    /// The off-policy πS's replay (`[setter_td3]`).
    replay: Option<Replay>,
    td3_ws: Td3Workspace,
    /// Gradient steps owed to the goal-steps received, and steps taken (for the policy delay).
    td3_credit: f32,
    td3_steps: u64,
}

impl Learner {
    pub fn new(agent: Agent, cfg: LearnerConfig, params: Vec<f32>) -> Self {
        let n = params.len();
        let replay = agent
            .setter
            .as_ref()
            .and_then(|s| s.td3.as_ref())
            .map(|t| Replay::for_td3(t, cfg.seed, cfg.relabel));
        Self {
            replay,
            td3_ws: Td3Workspace::default(),
            td3_credit: 0.0,
            td3_steps: 0,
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

    /// The off-policy πS's replay and step counters (`None` without `[setter_td3]`).
    pub fn off_policy_state(&self) -> Option<OffPolicyState> {
        let r = self.replay.as_ref()?;
        let novelty = r.novelty().map(Novelty::state);
        Some(OffPolicyState { replay: r.state(), credit: self.td3_credit, steps: self.td3_steps, novelty })
    }

    /// Takes over a saved [`OffPolicyState`]; refuses one that does not fit this agent.
    pub fn restore_off_policy(&mut self, s: OffPolicyState) -> Result<(), String> {
        let replay = self.replay.as_mut().ok_or("it has a TD3 replay, this agent has no [setter_td3]")?;
        replay.restore(s.replay).map_err(|e| e.to_string())?;
        replay.restore_novelty(s.novelty)?;
        (self.td3_credit, self.td3_steps) = (s.credit, s.steps);
        Ok(())
    }

    /// Goal-steps in the off-policy πS's replay (`None` without `[setter_td3]`).
    pub fn replay_len(&self) -> Option<usize> {
        self.replay.as_ref().map(Replay::len)
    }

    /// Cubes of z the novelty bonus has counted (`None` without `setter_td3.novelty`).
    pub fn novelty_cubes(&self) -> Option<usize> {
        self.replay.as_ref()?.novelty().map(Novelty::cubes)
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
            Batch::Setter(b, lag) => {
                let s = self
                    .agent
                    .setter
                    .as_ref()
                    .expect("the batcher refuses πS fragments without a learned πS");
                if s.td3.is_some() {
                    return self.learn_off_policy(b, *lag);
                }
                s.loss_and_grad(params, b, &self.cfg.setter, grad, &mut self.setter_ws)
            }
        };
        let (setter, lag_mean) = match batch {
            Batch::Reacher(_, lag) => (false, *lag),
            Batch::Setter(_, lag) => (true, *lag),
        };
        let all = [(0..self.params.len(), 1.0)];
        let (loss, grad_norm) = self.step(loss.map_err(|e| e.to_string()), setter, &all)?;
        self.count(setter);
        Some(UpdateStats { setter, loss, grad_norm, lag_mean })
    }

    /// The off-policy πS: the batch's goal-steps into the replay, then the TD3 steps they are
    /// owed (`setter_td3.updates_per_goal` each), as one parameter version. `None` while the
    /// replay fills, or when every step was skipped.
    fn learn_off_policy(&mut self, b: &SetterBatch, lag_mean: f32) -> Option<UpdateStats> {
        let s = self.agent.setter.as_ref().expect("an off-policy πS");
        let t = s.td3.expect("td3 nets");
        let cfg = t.cfg;
        // The off-policy steps touch πS's block alone: f at the actor's rate, and everything
        // after it (the critics; the rest has no gradient or is fixed) at the critics'.
        let f = s.offset_net().expect("an MLP πS");
        let first = f.l1.w.offset;
        let f_end = f.slots().iter().map(|s| s.offset + s.len()).max().expect("f's tensors");
        let base = self.cfg.optimizer.learning_rate;
        let parts =
            [(first..f_end, cfg.actor_lr() / base), (f_end..self.params.len(), cfg.learning_rate / base)];
        if let Err(e) = s.check_batch(b) {
            self.counters.skipped_updates += 1;
            tracing::warn!(error = %e, setter = true, "bad batch; update skipped");
            return None;
        }
        let replay = self.replay.as_mut().expect("a replay beside the td3 nets");
        let added = replay.push(s, b);
        if replay.len() < cfg.start.max(1) {
            return None;
        }
        self.td3_credit += cfg.updates_per_goal * added as f32;
        let (mut last, mut policy_loss) = (None, None);
        while self.td3_credit >= 1.0 {
            self.td3_credit -= 1.0;
            self.td3_steps += 1;
            let actor = self.td3_steps.is_multiple_of(cfg.policy_delay.max(1) as u64);
            self.grad[first..].fill(0.0);
            let replay = self.replay.as_mut().expect("a replay beside the td3 nets");
            let (mb, rng) = replay.sample(cfg.batch);
            let loss = t.loss_and_grad(&self.params, &mb, actor, rng, &mut self.grad, &mut self.td3_ws);
            if let Some(done) = self.step(Ok(loss), true, &parts) {
                last = Some(done);
                if actor {
                    policy_loss = Some(loss.policy_loss);
                    t.polyak(&mut self.params, cfg.tau);
                }
            }
        }
        let (mut loss, grad_norm) = last?;
        // The report's policy loss is the last actor step's (critic-only steps have none).
        loss.policy_loss = policy_loss.unwrap_or(loss.policy_loss);
        self.count(true);
        Some(UpdateStats { setter: true, loss, grad_norm, lag_mean })
    }

    /// Clips the gradient in `self.grad` over the adjoining ranges of `parts` together and
    /// applies each range at its factor × the (scheduled) learning rate (πS's own block for the
    /// off-policy steps), or skips a non-finite one (counted).
    fn step(
        &mut self,
        loss: Result<LossStats, String>,
        setter: bool,
        parts: &[(std::ops::Range<usize>, f32)],
    ) -> Option<(LossStats, f32)> {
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
        let range = parts[0].0.start..parts[parts.len() - 1].0.end;
        let clipped = clip_norm_in(&mut self.grad, range, self.cfg.grad_clip, &self.agent.layout);
        let grad_norm = match clipped {
            Ok(n) => n,
            Err(e) => {
                self.counters.skipped_updates += 1;
                tracing::warn!(error = %e, setter, "update skipped");
                return None;
            }
        };
        for (range, lr) in parts {
            self.optimizer.step_range(&mut self.params, &self.grad, lr * self.lr_scale, range.clone());
        }
        Some((loss, grad_norm))
    }

    /// One parameter version more, of πS or πR.
    fn count(&mut self, setter: bool) {
        self.counters.version += 1;
        if setter {
            self.counters.setter_updates += 1;
            if let Some(s) = &self.agent.setter {
                s.schedule(&mut self.params, self.counters.setter_updates);
            }
        } else {
            self.counters.reacher_updates += 1;
        }
    }
}
