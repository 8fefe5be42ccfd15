//! πR, the goal-reaching policy (thesis 5.1.2), and the flat A3C baseline (the same networks
//! with no goal input): separate actor and critic, each Linear + ELU → LSTM → Linear; the
//! actor's output is a spherical Gaussian (mean through tanh, variance σ·v_max).
//!
//! Input per step: observation ⧺ (g − z_t) (UVFA), `obs_dim + goal_dim` values.

use crate::a3c::{A3cConfig, LossStats, targets};
use crate::gaussian::Spherical;
use crate::mat::ensure;
use crate::obs_norm::ObsNorm;
use crate::params::{Layout, ParamError, check_finite, check_lengths};
use crate::recurrent::{NetCache, NetScratch, RecurrentNet};
use crate::returns::StepColumns;
use nalgebra::DMatrix;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// The `[reacher]` section: the LSTM actor-critic's settings, for πR and for the flat baseline
/// alike (the flat agent is that network without a goal, and its updates count as πR's in
/// `metrics.csv`); defaults from table 5.1.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReacherConfig {
    pub hidden: usize,
    /// The largest variance the policy can output (table 5.1: 0.1).
    pub max_var: f32,
    /// Not in the thesis (off): normalise the observation part of the input by running
    /// statistics the learner keeps (`obs_norm.rs`); the goal input stays as it is.
    pub obs_norm: bool,
}

impl Default for ReacherConfig {
    fn default() -> Self {
        Self { hidden: 64, max_var: 0.1, obs_norm: false }
    }
}

/// The goal-reaching (or flat) policy: where its tensors live and its dimensions.
#[derive(Clone, Debug, PartialEq)]
pub struct Reacher {
    pub obs_dim: usize,
    pub goal_dim: usize,
    pub act_dim: usize,
    pub hidden: usize,
    pub actor: RecurrentNet,
    pub critic: RecurrentNet,
    pub head: Spherical,
    /// Running normalisation of the first `obs_dim` input rows (`[reacher] obs_norm`).
    pub obs_norm: Option<ObsNorm>,
}

/// Per-environment recurrent state of both networks: hidden × B each, column = environment.
#[derive(Clone, Debug, PartialEq)]
pub struct ReacherState {
    pub actor_h: Vec<f32>,
    pub actor_c: Vec<f32>,
    pub critic_h: Vec<f32>,
    pub critic_c: Vec<f32>,
}

impl ReacherState {
    pub fn zeros(hidden: usize, batch: usize) -> Self {
        let z = vec![0.0; hidden * batch];
        Self { actor_h: z.clone(), actor_c: z.clone(), critic_h: z.clone(), critic_c: z }
    }
    /// Zeroes environment `b`'s state (a new episode).
    pub fn reset(&mut self, b: usize, hidden: usize) {
        for m in [&mut self.actor_h, &mut self.actor_c, &mut self.critic_h, &mut self.critic_c] {
            m[b * hidden..(b + 1) * hidden].fill(0.0);
        }
    }
}

/// What one batched inference step produced: act × B actions, B log-probabilities and values.
#[derive(Clone, Debug, Default)]
pub struct ActOutput {
    pub actions: Vec<f32>,
    pub logp: Vec<f32>,
    pub values: Vec<f32>,
}

/// Scratch of inference steps, reused.
#[derive(Clone, Debug, Default)]
pub struct ActScratch {
    actor: NetScratch,
    critic: NetScratch,
    y: Vec<f32>,
    /// The normalised inputs (with `obs_norm`).
    x: Vec<f32>,
}

/// A batch of B fragments of T steps, time-major (index t·B + b).
#[derive(Clone, Copy, Debug)]
pub struct ReacherBatch<'a> {
    pub steps: StepColumns<'a>,
    /// Inputs of steps 0..=T: (obs_dim + goal_dim) × (T + 1)·B; step T is the bootstrap state.
    pub inputs: &'a [f32],
    /// act × T·B.
    pub actions: &'a [f32],
    /// Recurrent state at step 0 (hidden × B each).
    pub state: &'a ReacherState,
}

/// Buffers of one loss evaluation, reused.
#[derive(Clone, Debug, Default)]
pub struct ReacherWorkspace {
    /// The normalised inputs (with `obs_norm`).
    inputs: Vec<f32>,
    keep: Vec<f32>,
    actor: NetCache,
    critic: NetCache,
    values: Vec<f32>,
    logp: Vec<f32>,
    log_rho: Vec<f32>,
    targets: Vec<f32>,
    adv: Vec<f32>,
    dy_actor: DMatrix<f32>,
    dy_critic: DMatrix<f32>,
}

impl Reacher {
    /// Adds πR's tensors under `name` to `layout`.
    pub fn new(
        layout: &mut Layout,
        name: &str,
        obs_dim: usize,
        goal_dim: usize,
        act_dim: usize,
        cfg: &ReacherConfig,
    ) -> Self {
        let head = Spherical::new(act_dim, cfg.max_var);
        let input = obs_dim + goal_dim;
        Self {
            obs_dim,
            goal_dim,
            act_dim,
            hidden: cfg.hidden,
            actor: RecurrentNet::new(layout, &format!("{name}.actor"), input, cfg.hidden, head.outputs()),
            critic: RecurrentNet::new(layout, &format!("{name}.critic"), input, cfg.hidden, 1),
            head,
            obs_norm: cfg.obs_norm.then(|| ObsNorm::new(layout, name, obs_dim)),
        }
    }

    /// The inputs the networks see: `inputs` itself, or its normalised copy in `buf`.
    fn net_inputs<'a>(&self, p: &[f32], inputs: &'a [f32], buf: &'a mut Vec<f32>) -> &'a [f32] {
        match &self.obs_norm {
            Some(n) => {
                n.apply(p, self.input_dim(), inputs, buf);
                buf
            }
            None => inputs,
        }
    }

    pub fn input_dim(&self) -> usize {
        self.obs_dim + self.goal_dim
    }

    pub fn init(&self, p: &mut [f32], rng: &mut impl Rng) {
        self.actor.init(p, rng);
        self.critic.init(p, rng);
        if let Some(n) = &self.obs_norm {
            n.init(p);
        }
    }

    /// One step for B environments: inputs (input_dim × B) → actions, log π, V; the state
    /// advances in place. `mean` takes the mean action (evaluation).
    #[allow(clippy::too_many_arguments)] // the batched step's operands, each a different buffer
    pub fn act(
        &self,
        p: &[f32],
        inputs: &[f32],
        state: &mut ReacherState,
        scratch: &mut ActScratch,
        mean: bool,
        rng: &mut impl Rng,
        out: &mut ActOutput,
    ) {
        let b = inputs.len() / self.input_dim();
        let o = self.head.outputs();
        let mut x = std::mem::take(&mut scratch.x);
        let inputs = self.net_inputs(p, inputs, &mut x);
        scratch.y.resize(o * b, 0.0);
        out.actions.resize(self.act_dim * b, 0.0);
        out.logp.resize(b, 0.0);
        out.values.resize(b, 0.0);
        self.actor.step(
            p,
            inputs,
            &mut state.actor_h,
            &mut state.actor_c,
            &mut scratch.actor,
            &mut scratch.y,
        );
        for j in 0..b {
            let a = &mut out.actions[j * self.act_dim..(j + 1) * self.act_dim];
            out.logp[j] = self.head.sample(&scratch.y[j * o..(j + 1) * o], a, mean, rng);
        }
        self.critic.step(
            p,
            inputs,
            &mut state.critic_h,
            &mut state.critic_c,
            &mut scratch.critic,
            &mut out.values,
        );
        scratch.x = x;
    }

    /// V of B states from the given critic state, without advancing it (for the bootstrap of
    /// a time-limit cut).
    pub fn value(
        &self,
        p: &[f32],
        inputs: &[f32],
        state: &ReacherState,
        scratch: &mut ActScratch,
        out: &mut Vec<f32>,
    ) {
        let b = inputs.len() / self.input_dim();
        let (mut h, mut c) = (state.critic_h.clone(), state.critic_c.clone());
        out.resize(b, 0.0);
        let mut x = std::mem::take(&mut scratch.x);
        self.critic.step(p, self.net_inputs(p, inputs, &mut x), &mut h, &mut c, &mut scratch.critic, out);
        scratch.x = x;
    }

    /// Checks a batch's shapes and finiteness, naming what is wrong.
    pub fn check_batch(&self, batch: &ReacherBatch) -> Result<(), ParamError> {
        batch.steps.check()?;
        let (tb, b, h) = (batch.steps.tb(), batch.steps.b, self.hidden);
        let shapes = [
            ("inputs", batch.inputs.len(), self.input_dim() * (tb + b)),
            ("actions", batch.actions.len(), self.act_dim * tb),
            ("actor_h", batch.state.actor_h.len(), h * b),
            ("critic_h", batch.state.critic_h.len(), h * b),
        ];
        check_lengths(&shapes)?;
        check_finite("inputs", batch.inputs)?;
        check_finite("actions", batch.actions)
    }

    /// The A3C loss of a batch (mean over fragments of the sum over steps) and its gradient,
    /// accumulated into `g`.
    pub fn loss_and_grad(
        &self,
        p: &[f32],
        batch: &ReacherBatch,
        cfg: &A3cConfig,
        g: &mut [f32],
        ws: &mut ReacherWorkspace,
    ) -> Result<LossStats, ParamError> {
        self.check_batch(batch)?;
        let (t_len, b) = (batch.steps.t, batch.steps.b);
        let (tb, n_in) = (t_len * b, self.input_dim());
        // ---- keep masks: the state flowing into step t + 1 is zeroed after an episode end
        ws.keep.clear();
        ws.keep.resize(tb + b, 1.0);
        for i in 0..tb {
            if batch.steps.ended(i) {
                ws.keep[i + b] = 0.0;
            }
        }
        // ---- forward: critic over T + 1 steps (V_T bootstraps), actor over T
        let mut x = std::mem::take(&mut ws.inputs);
        let inputs = self.net_inputs(p, batch.inputs, &mut x);
        let s = batch.state;
        self.critic.forward(p, inputs, &ws.keep, &s.critic_h, &s.critic_c, &mut ws.critic);
        ws.values.clear();
        ws.values.extend_from_slice(ws.critic.y.as_slice());
        let actor_in = &inputs[..n_in * tb];
        self.actor.forward(p, actor_in, &ws.keep[..tb], &s.actor_h, &s.actor_c, &mut ws.actor);
        let o = self.head.outputs();
        let y = ws.actor.y.as_slice();
        ws.logp.resize(tb, 0.0);
        ws.log_rho.resize(tb, 0.0);
        let mut stats = LossStats { samples: tb, ..Default::default() };
        for i in 0..tb {
            let a = &batch.actions[i * self.act_dim..(i + 1) * self.act_dim];
            ws.logp[i] = self.head.log_prob(&y[i * o..(i + 1) * o], a);
            ws.log_rho[i] = ws.logp[i] - batch.steps.behaviour_logp[i];
            stats.log_ratio += ws.log_rho[i].abs();
            stats.entropy += self.head.entropy(&y[i * o..(i + 1) * o]);
        }
        // ---- targets and advantages
        let steps = batch.steps.with_values(&ws.values, cfg.gamma);
        targets(cfg, &steps, &ws.log_rho, &mut ws.targets, &mut ws.adv);
        // ---- output gradients, scaled by 1/B (mean over fragments)
        let scale = 1.0 / b as f32;
        ensure(&mut ws.dy_actor, o, tb);
        ensure(&mut ws.dy_critic, 1, tb + b);
        let dya = ws.dy_actor.as_mut_slice();
        let dyc = ws.dy_critic.as_mut_slice();
        dyc[tb..].fill(0.0);
        for i in 0..tb {
            let a = &batch.actions[i * self.act_dim..(i + 1) * self.act_dim];
            let (adv, err) = (ws.adv[i], ws.values[i] - ws.targets[i]);
            self.head.backward(
                &y[i * o..(i + 1) * o],
                a,
                adv * scale,
                cfg.entropy_beta * scale,
                &mut dya[i * o..(i + 1) * o],
            );
            dyc[i] = cfg.value_coef * err * scale;
            stats.policy_loss += -ws.logp[i] * adv;
            stats.value_loss += 0.5 * err * err;
            stats.advantage += adv;
            stats.value += ws.values[i];
        }
        // ---- backward through both networks
        self.actor.backward(p, actor_in, &ws.keep[..tb], ws.dy_actor.as_slice(), &mut ws.actor, g);
        self.critic.backward(p, inputs, &ws.keep, ws.dy_critic.as_slice(), &mut ws.critic, g);
        ws.inputs = x;
        stats.average();
        Ok(stats)
    }
}
