//! The algorithm side of the learner, with no I/O: fragments in, updates and statistics out.
//!
//! Fragments of each level are copied from their fragment-major bodies into time-major batch
//! buffers (column t·B + b); when `batch_fragments` have arrived, one A3C update runs: loss and
//! gradient, fixed entries masked, global-norm clipping, RMSprop. A non-finite gradient skips
//! the update (counted, never applied). A fragment older than `max_policy_lag` versions is
//! dropped and counted.

use goalrl_agent::a3c::{A3cConfig, LossStats};
use goalrl_agent::agent::Agent;
use goalrl_agent::reacher::{ReacherBatch, ReacherState, ReacherWorkspace};
use goalrl_agent::returns::StepColumns;
use goalrl_agent::rmsprop::{RmsProp, RmsPropConfig, clip_global_norm};
use goalrl_agent::setter::{SetterBatch, SetterWorkspace};
use goalrl_protocol::{FragmentHeader, KIND_REACHER, KIND_SETTER, ReacherLayout, SetterLayout};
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

/// Why a fragment was not trained on.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Dropped {
    #[error("{0}")]
    Mismatch(String),
    #[error("stale: made with version {made}, learner at {now} (max lag {max})")]
    Stale { made: u64, now: u64, max: u64 },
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

/// The step columns of a batch being gathered: `b` fragments of `t` steps, time-major.
struct StepBuffer {
    t: usize,
    b: usize,
    /// Fragments in the batch so far: the next one goes to column slot `filled`.
    filled: usize,
    lag_sum: u64,
    rewards: Vec<f32>,
    terminal: Vec<f32>,
    truncated: Vec<f32>,
    boot: Vec<f32>,
    logp: Vec<f32>,
}

impl StepBuffer {
    fn new(t: usize, b: usize) -> Self {
        let column = || vec![0.0; t * b];
        Self {
            t,
            b,
            filled: 0,
            lag_sum: 0,
            rewards: column(),
            terminal: column(),
            truncated: column(),
            boot: column(),
            logp: column(),
        }
    }

    /// Copies one fragment's columns into slot `filled` and counts it with its policy lag; the
    /// batch's mean lag once it is full (the next fragment then starts a new batch).
    fn push(&mut self, [rewards, terminal, truncated, boot, logp]: [&[f32]; 5], lag: u64) -> Option<f32> {
        let (at, b) = (self.filled, self.b);
        scatter(&mut self.rewards, rewards, 1, at, b);
        scatter(&mut self.terminal, terminal, 1, at, b);
        scatter(&mut self.truncated, truncated, 1, at, b);
        scatter(&mut self.boot, boot, 1, at, b);
        scatter(&mut self.logp, logp, 1, at, b);
        self.filled += 1;
        self.lag_sum += lag;
        if self.filled < b {
            return None;
        }
        self.filled = 0;
        Some(std::mem::take(&mut self.lag_sum) as f32 / b as f32)
    }

    fn columns(&self) -> StepColumns<'_> {
        StepColumns {
            t: self.t,
            b: self.b,
            rewards: &self.rewards,
            terminal: &self.terminal,
            truncated: &self.truncated,
            boot: &self.boot,
            behaviour_logp: &self.logp,
        }
    }
}

/// πR fragments gathered into one batch.
struct ReacherBuffer {
    steps: StepBuffer,
    inputs: Vec<f32>,
    actions: Vec<f32>,
    state: ReacherState,
}

/// πS fragments gathered into one batch.
struct SetterBuffer {
    steps: StepBuffer,
    z: Vec<f32>,
    parts: Vec<f32>,
    choice: Vec<u32>,
    goals: Vec<f32>,
    reached: Vec<f32>,
}

/// The learner's state.
pub struct Learner {
    pub agent: Agent,
    pub cfg: LearnerConfig,
    pub params: Vec<f32>,
    pub optimizer: RmsProp,
    pub counters: Counters,
    pub reacher_layout: ReacherLayout,
    pub setter_layout: SetterLayout,
    layout_hash: u64,
    reacher_buf: ReacherBuffer,
    setter_buf: SetterBuffer,
    grad: Vec<f32>,
    reacher_ws: ReacherWorkspace,
    setter_ws: SetterWorkspace,
}

/// Copies column block `src` (rows × cols, fragment-major) into columns t·B + b of `dst`.
fn scatter(dst: &mut [f32], src: &[f32], rows: usize, b: usize, big_b: usize) {
    for (t, col) in src.chunks_exact(rows).enumerate() {
        let at = (t * big_b + b) * rows;
        dst[at..at + rows].copy_from_slice(col);
    }
}

impl Learner {
    pub fn new(
        agent: Agent,
        cfg: LearnerConfig,
        params: Vec<f32>,
        reacher_layout: ReacherLayout,
        setter_layout: SetterLayout,
    ) -> Self {
        let (b, t, n) = (cfg.batch_fragments, reacher_layout.t, params.len());
        let h = reacher_layout.hidden;
        let reacher_buf = ReacherBuffer {
            steps: StepBuffer::new(t, b),
            inputs: vec![0.0; reacher_layout.n_in * (t + 1) * b],
            actions: vec![0.0; reacher_layout.act * t * b],
            state: ReacherState::zeros(h, b),
        };
        let (sbn, st, k, p) =
            (cfg.setter_batch_fragments, setter_layout.t, setter_layout.k, setter_layout.parts);
        let setter_buf = SetterBuffer {
            steps: StepBuffer::new(st, sbn),
            z: vec![0.0; k * (st + 1) * sbn],
            parts: vec![0.0; p * (st + 1) * sbn],
            choice: vec![0; (st + 1) * sbn],
            goals: vec![0.0; k * st * sbn],
            reached: vec![0.0; k * st * sbn],
        };
        Self {
            layout_hash: agent.layout.hash(),
            optimizer: RmsProp::new(cfg.optimizer, n),
            grad: vec![0.0; n],
            agent,
            cfg,
            params,
            counters: Counters::default(),
            reacher_layout,
            setter_layout,
            reacher_buf,
            setter_buf,
            reacher_ws: ReacherWorkspace::default(),
            setter_ws: SetterWorkspace::default(),
        }
    }

    fn admit(&mut self, h: &FragmentHeader, kind: u32, len: usize, body: &[f32]) -> Result<(), Dropped> {
        if let Err(e) = h.check(kind, self.layout_hash, len, body.len()) {
            self.counters.dropped_mismatch += 1;
            return Err(Dropped::Mismatch(e.to_string()));
        }
        // One bad fragment would poison the whole batch's update: refuse it alone.
        if let Some(i) = body.iter().position(|v| !v.is_finite()) {
            self.counters.dropped_mismatch += 1;
            return Err(Dropped::Mismatch(format!(
                "fragment from actor {} env {}: value {} at body index {i} is not finite",
                h.actor, h.env, body[i]
            )));
        }
        let lag = self.counters.version.saturating_sub(h.policy_version);
        if lag > self.cfg.max_policy_lag {
            self.counters.dropped_stale += 1;
            return Err(Dropped::Stale {
                made: h.policy_version,
                now: self.counters.version,
                max: self.cfg.max_policy_lag,
            });
        }
        Ok(())
    }

    /// Takes one πR fragment; runs an update when the batch is full.
    pub fn push_reacher(&mut self, h: &FragmentHeader, body: &[f32]) -> Result<Option<UpdateStats>, Dropped> {
        self.counters.consumed_reacher += 1;
        let l = self.reacher_layout;
        self.admit(h, KIND_REACHER, l.len(), body)?;
        let f = l.fields(body);
        let buf = &mut self.reacher_buf;
        let (at, b, hd) = (buf.steps.filled, buf.steps.b, l.hidden);
        scatter(&mut buf.inputs, f.inputs, l.n_in, at, b);
        scatter(&mut buf.actions, f.actions, l.act, at, b);
        let s = &mut buf.state;
        for (m, dst) in
            [&mut s.actor_h, &mut s.actor_c, &mut s.critic_h, &mut s.critic_c].into_iter().enumerate()
        {
            dst[at * hd..(at + 1) * hd].copy_from_slice(&f.state[m * hd..(m + 1) * hd]);
        }
        self.counters.env_steps += l.t as u64;
        self.counters.fragments_trained += 1;
        let lag = self.counters.version.saturating_sub(h.policy_version);
        let columns = [f.rewards, f.terminal, f.truncated, f.boot, f.logp];
        let Some(lag_mean) = buf.steps.push(columns, lag) else {
            return Ok(None);
        };
        if let Some(n) = &self.agent.reacher.obs_norm {
            // The statistics take this batch's steps (not the bootstrap column, which is the
            // next fragment's first step) before it is trained on.
            n.update(&mut self.params, l.n_in, &buf.inputs[..l.n_in * l.t * b]);
        }
        let batch = ReacherBatch {
            steps: buf.steps.columns(),
            inputs: &buf.inputs,
            actions: &buf.actions,
            state: &buf.state,
        };
        self.grad.fill(0.0);
        let loss = self.agent.reacher.loss_and_grad(
            &self.params,
            &batch,
            &self.cfg.reacher,
            &mut self.grad,
            &mut self.reacher_ws,
        );
        Ok(self.apply(loss.map_err(|e| e.to_string()), false, lag_mean))
    }

    /// Takes one πS fragment; runs an update when the batch is full.
    pub fn push_setter(&mut self, h: &FragmentHeader, body: &[f32]) -> Result<Option<UpdateStats>, Dropped> {
        self.counters.consumed_setter += 1;
        let l = self.setter_layout;
        if self.agent.setter.is_none() {
            self.counters.dropped_mismatch += 1;
            return Err(Dropped::Mismatch("πS fragment for an agent without a learned πS".into()));
        }
        self.admit(h, KIND_SETTER, l.len(), body)?;
        let f = l.fields(body);
        let parts = self.agent.setter.as_ref().and_then(|s| s.attention.as_ref()).map_or(0, |a| a.parts);
        if parts > 0
            && let Some(c) = f.choice.iter().find(|&&c| c < 0.0 || c.fract() != 0.0 || c as usize >= parts)
        {
            self.counters.dropped_mismatch += 1;
            return Err(Dropped::Mismatch(format!(
                "πS fragment from actor {} env {}: attended part {c} is not one of 0..{parts}",
                h.actor, h.env
            )));
        }
        let buf = &mut self.setter_buf;
        let (at, b) = (buf.steps.filled, buf.steps.b);
        scatter(&mut buf.z, f.z, l.k, at, b);
        if l.parts > 0 {
            scatter(&mut buf.parts, f.parts, l.parts, at, b);
        }
        for (t, &c) in f.choice.iter().enumerate() {
            buf.choice[t * b + at] = c as u32;
        }
        scatter(&mut buf.goals, f.goals, l.k, at, b);
        scatter(&mut buf.reached, f.reached, l.k, at, b);
        let lag = self.counters.version.saturating_sub(h.policy_version);
        let columns = [f.rewards, f.terminal, f.truncated, f.boot, f.logp];
        let Some(lag_mean) = buf.steps.push(columns, lag) else {
            return Ok(None);
        };
        let batch = SetterBatch {
            steps: buf.steps.columns(),
            z: &buf.z,
            parts: &buf.parts,
            choice: &buf.choice,
            goals: &buf.goals,
            reached: &buf.reached,
        };
        self.grad.fill(0.0);
        let setter = self.agent.setter.as_ref().expect("checked above");
        let loss =
            setter.loss_and_grad(&self.params, &batch, &self.cfg.setter, &mut self.grad, &mut self.setter_ws);
        Ok(self.apply(loss.map_err(|e| e.to_string()), true, lag_mean))
    }

    /// Clips and applies the gradient in `self.grad`, or skips a non-finite one.
    fn apply(&mut self, loss: Result<LossStats, String>, setter: bool, lag_mean: f32) -> Option<UpdateStats> {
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
        self.optimizer.step(&mut self.params, &self.grad);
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
