//! πS, the goal-setting policy (thesis 4, 5.2.2), with the learned goal embedding φ
//! (attention, eq. 3.17) that it is trained with.
//!
//! πS acts at the start of an episode and whenever a goal ended. Its input is the embedding
//! z_t only; its output a goal g ~ N(μ(z_t), var·I) with a scheduled, state-independent
//! variance. Mean: linear μ = W·z + b, or gated μ = z ⊙ σ(f(z)) (eq. 5.2) with f a 2-layer ELU
//! network. Its critic V(z) is a 2-layer ELU network.
//!
//! Not in the thesis, for tasks that give a context c_t (HIRO's target): the MLP πS sees
//! u = (z·`input_scale` ⧺ c·`context_scale`; c the target, ⧺ the rest of the observation
//! with `sees_observation`) and sets a waypoint relative to where it is, μ = z + f(u) with f
//! a 2-layer ELU network; its critic is V(u). The thesis's linear πS in z cannot map (where
//! the Ant is, where the target is) to a waypoint. The update rule takes log π of the goal
//! set (`goals`) or of the point z_{t+k} actually reached (`states`, eq. 4.2).
//!
//! Learned embedding: the state is reshaped into P parts of `k` values, S_t ∈ R^{k×P}, and
//! z_t = S_t·a_t (eq. 3.17) with a_t = softmax(f_att(x_t)) (soft: differentiated through), or a
//! sampled one-hot (hard: the part is an extra discrete action trained with the same
//! actor-critic update). x_t is S_t flattened, optionally ⧺ a binary "apple collected" vector.

use crate::a3c::{A3cConfig, LossStats, targets};
use crate::activation::{
    elu_backward, elu_inplace, sigmoid, sigmoid_grad_from_output, softmax, softmax_backward, tanh,
};
use crate::attention::{Attention, AttentionConfig, AttentionDims, AttentionKind, attend};
use crate::categorical;
use crate::gaussian::log_prob_fixed;
use crate::linear::Linear;
use crate::mat::ensure;
use crate::params::{Layout, ParamError, Slot, check_finite, check_lengths};
use crate::returns::StepColumns;
use crate::td3::{GridBest, Td3, Td3Config};
use nalgebra::DMatrix;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// The shape of πS's mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SetterKind {
    /// Nothing to learn: a random goal, the random-goals task's own (thesis 5.1) or, with a
    /// learned embedding's parts, one near a random part (`random_parts`).
    Random,
    Linear,
    /// z ⊙ σ(f(z)) (eq. 5.2).
    Gated,
    /// z + f(z·input_scale ⧺ c·context_scale), c the task's context; not in the thesis.
    Mlp,
}

/// Which point the policy gradient raises the probability of (eq. 4.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UpdateRule {
    Goals,
    States,
}

/// The `[setter]` section; defaults from table 5.3.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SetterConfig {
    pub kind: SetterKind,
    /// Hidden units of the gated f and of the critic.
    pub hidden: usize,
    pub update_rule: UpdateRule,
    /// Variance at the first update (table 5.3: 4).
    pub init_var: f32,
    /// The floor the variance decays to.
    pub min_var: f32,
    /// Multiplied into the variance after every πS update.
    pub var_decay: f32,
    /// MLP πS: the scale of z in its input (positions of ±20 to about ±2).
    pub input_scale: f32,
    /// MLP πS: the scale of the context c in its input (HIRO's targets, positions: 0.1;
    /// AntGather's sensors, already in [0, 1]: 1).
    pub context_scale: f32,
    /// MLP πS on a target task: its context is the target ⧺ the rest of the task's
    /// observation (the body's values and t: HIRO's high level sees the whole state), all
    /// × `context_scale`. Not in the thesis; off: the target alone.
    pub sees_observation: bool,
}

impl Default for SetterConfig {
    fn default() -> Self {
        Self {
            kind: SetterKind::Gated,
            hidden: 16,
            update_rule: UpdateRule::Goals,
            init_var: 4.0,
            min_var: 0.01,
            var_decay: 0.999,
            input_scale: 0.1,
            context_scale: 0.1,
            sees_observation: false,
        }
    }
}

impl SetterConfig {
    /// The scheduled variance after `updates` πS updates.
    pub fn variance(&self, updates: u64) -> f32 {
        let decayed = self.init_var as f64 * (self.var_decay as f64).powf(updates as f64);
        (decayed as f32).max(self.min_var)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Mean {
    Linear(Linear),
    Gated(Linear, Linear),
    /// μ = z + f(u).
    Mlp(OffsetNet),
}

/// HIRO's bounds on the axes of a 15-d goal after x, y, z (efficient-hrl `hiro_orig.gin`'s
/// CONTEXT_RANGE): the torso's quaternion ±1, then the four legs' hip ±0.5 and ankle ±0.3.
pub const QPOS_BOUNDS: [f32; 12] = [1.0, 1.0, 1.0, 1.0, 0.5, 0.3, 0.5, 0.3, 0.5, 0.3, 0.5, 0.3];

/// The MLP πS's waypoint offset f(u) = l2(elu(l1(u))), or b_d·tanh(l2(elu(l1(u)))) on axis d
/// with bounds b > 0 (the off-policy πS's, whose critic gradient would otherwise push it
/// without limit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OffsetNet {
    pub l1: Linear,
    pub l2: Linear,
    /// 0: unbounded.
    pub bound: f32,
    /// The third axis's bound (the height, under `agent.embedding = "position_height"`).
    pub height_bound: f32,
}

impl OffsetNet {
    /// f (k × N) from u (in × N); `h` keeps the hidden activations for the backward pass.
    pub fn forward(&self, p: &[f32], u: &[f32], h: &mut DMatrix<f32>, out: &mut [f32]) {
        ensure(h, self.l1.output, u.len() / self.l1.input);
        self.l1.forward(p, u, h.as_mut_slice());
        elu_inplace(h.as_mut_slice());
        self.l2.forward(p, h.as_slice(), out);
        if self.bound > 0.0 {
            let k = self.l2.output;
            for (i, o) in out.iter_mut().enumerate() {
                *o = self.axis_bound(i % k) * tanh(*o);
            }
        }
    }

    /// The bound on axis d of f: x-y's, the height's, then on a 15-d goal (a maze Ant's
    /// qpos[:15]) HIRO's own bounds.
    pub fn axis_bound(&self, d: usize) -> f32 {
        match d {
            2 => self.height_bound,
            3.. => QPOS_BOUNDS.get(d - 3).copied().unwrap_or(self.bound),
            _ => self.bound,
        }
    }

    /// Accumulates the gradient of f's tensors into `g` for dL/df `d_out` (overwritten with
    /// dL/d(pre-tanh)), given `forward`'s `u`, `h` and `out`; `dh` is a buffer.
    #[allow(clippy::too_many_arguments)] // forward's operands and the buffers, each a different one
    pub fn backward(
        &self,
        p: &[f32],
        u: &[f32],
        h: &DMatrix<f32>,
        out: &[f32],
        d_out: &mut [f32],
        g: &mut [f32],
        dh: &mut DMatrix<f32>,
    ) {
        self.tanh_backward(out, d_out);
        self.backward_pre(p, u, h, d_out, g, dh);
    }

    /// dL/df → dL/d(pre-tanh) in place, given `forward`'s `out` (nothing when unbounded).
    pub fn tanh_backward(&self, out: &[f32], d_out: &mut [f32]) {
        if self.bound > 0.0 {
            let k = self.l2.output;
            for (i, (d, &o)) in d_out.iter_mut().zip(out).enumerate() {
                let b = self.axis_bound(i % k);
                let t = o / b;
                *d *= b * (1.0 - t * t);
            }
        }
    }

    /// [`Self::backward`] from dL/d(pre-tanh) `d_pre`.
    pub fn backward_pre(
        &self,
        p: &[f32],
        u: &[f32],
        h: &DMatrix<f32>,
        d_pre: &[f32],
        g: &mut [f32],
        dh: &mut DMatrix<f32>,
    ) {
        ensure(dh, self.l1.output, h.ncols());
        self.l2.backward(p, h.as_slice(), d_pre, g, Some(dh.as_mut_slice()));
        elu_backward(dh.as_mut_slice(), h.as_slice());
        self.l1.backward(p, u, dh.as_slice(), g, None);
    }

    /// Adds f's two layers under `name` (`name.mlp1`, `name.mlp2`), bounded by `bound` on every
    /// axis.
    pub fn new(
        layout: &mut Layout,
        name: &str,
        input: usize,
        hidden: usize,
        output: usize,
        bound: f32,
    ) -> Self {
        Self {
            l1: Linear::new(layout, &format!("{name}.mlp1"), input, hidden),
            l2: Linear::new(layout, &format!("{name}.mlp2"), hidden, output),
            bound,
            height_bound: bound,
        }
    }

    /// The tensors' slots, for copying one net into another.
    pub fn slots(&self) -> [Slot; 4] {
        [self.l1.w, self.l1.b, self.l2.w, self.l2.b]
    }
}

/// The goal-setting policy: where its tensors live and its dimensions.
#[derive(Clone, Debug, PartialEq)]
pub struct Setter {
    pub cfg: SetterConfig,
    /// Goal-space dimension k.
    pub goal_dim: usize,
    /// Length of the task's context c (MLP πS; 0 otherwise).
    pub context: usize,
    mean: Mean,
    critic: (Linear, Linear),
    /// The scheduled variance, kept in the parameter vector (not trained) so actors see it.
    pub var: Slot,
    pub attention: Option<Attention>,
    /// The off-policy learner's nets (MLP πS with `[setter_td3]`), or none: A3C.
    pub td3: Option<Td3>,
}

/// What πS decided for one environment.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SetterAction {
    pub goal: Vec<f32>,
    /// The embedding z_t the goal was set from.
    pub z: Vec<f32>,
    pub mean: Vec<f32>,
    pub var: f32,
    /// The attended part (hard attention; the arg-max for soft).
    pub choice: usize,
    /// Attention weights a_t (empty without attention).
    pub weights: Vec<f32>,
    pub value: f32,
}

impl SetterAction {
    /// The goal's offset g − z from where it was set.
    pub fn offset(&self) -> Vec<f32> {
        self.goal.iter().zip(&self.z).map(|(g, z)| g - z).collect()
    }
}

/// A batch of B fragments of T goal-steps, time-major (index t·B + b); the columns T·B..
/// (T+1)·B are the states the fragments end in (bootstrap).
#[derive(Clone, Copy, Debug)]
pub struct SetterBatch<'a> {
    /// One column per goal; its reward is the Σ of extrinsic reward while the goal was active
    /// (eq. 4.1), scaled.
    pub steps: StepColumns<'a>,
    /// Fixed embedding: z_t, k × (T+1)·B. Learned: unused (may be empty).
    pub z: &'a [f32],
    /// Learned: f_att inputs (S_t flattened ⧺ indicator), input × (T+1)·B.
    pub parts: &'a [f32],
    /// Hard attention: the part chosen at each goal-step, (T+1)·B.
    pub choice: &'a [u32],
    /// The goals set, k × T·B, and the embedding reached when each ended, k × T·B.
    pub goals: &'a [f32],
    pub reached: &'a [f32],
}

/// Buffers of one loss evaluation, reused.
#[derive(Clone, Debug, Default)]
pub struct SetterWorkspace {
    att_hidden: DMatrix<f32>,
    logits: DMatrix<f32>,
    probs: DMatrix<f32>,
    z: DMatrix<f32>,
    /// The mean's and critic's input: z, or z·input_scale ⧺ c·context_scale for the MLP πS.
    u: DMatrix<f32>,
    f_hidden: DMatrix<f32>,
    f_out: DMatrix<f32>,
    mean: DMatrix<f32>,
    c_hidden: DMatrix<f32>,
    values: Vec<f32>,
    log_rho: Vec<f32>,
    targets: Vec<f32>,
    adv: Vec<f32>,
    d_mean: DMatrix<f32>,
    d_f_out: DMatrix<f32>,
    d_f_hidden: DMatrix<f32>,
    d_value: DMatrix<f32>,
    d_c_hidden: DMatrix<f32>,
    dz: DMatrix<f32>,
    dz_part: DMatrix<f32>,
    d_logits: DMatrix<f32>,
    d_att_hidden: DMatrix<f32>,
    scratch: Vec<f32>,
}

impl Setter {
    /// Adds πS's tensors under `name`; `attention` is `Some` for a learned embedding,
    /// `context` the length of the task's context (read by the MLP πS only), `td3` the
    /// off-policy learner's settings (MLP πS only; `None`: A3C).
    pub fn new(
        layout: &mut Layout,
        name: &str,
        goal_dim: usize,
        context: usize,
        cfg: &SetterConfig,
        attention: Option<(AttentionConfig, AttentionDims)>,
        td3: Option<&Td3Config>,
    ) -> Self {
        let h = cfg.hidden;
        let context = if cfg.kind == SetterKind::Mlp { context } else { 0 };
        let u = goal_dim + context;
        let td3 = td3.filter(|_| cfg.kind == SetterKind::Mlp);
        let bound = td3.map_or(0.0, |t| t.max_offset);
        let height_bound = td3.map_or(0.0, |t| t.height_bound());
        let mean = match cfg.kind {
            SetterKind::Gated => Mean::Gated(
                Linear::new(layout, &format!("{name}.gate1"), goal_dim, h),
                Linear::new(layout, &format!("{name}.gate2"), h, goal_dim),
            ),
            SetterKind::Mlp => {
                Mean::Mlp(OffsetNet { height_bound, ..OffsetNet::new(layout, name, u, h, goal_dim, bound) })
            }
            _ => Mean::Linear(Linear::new(layout, &format!("{name}.mean"), goal_dim, goal_dim)),
        };
        let critic = (
            Linear::new(layout, &format!("{name}.critic1"), u, h),
            Linear::new(layout, &format!("{name}.critic2"), h, 1),
        );
        let var = layout.add_fixed(format!("{name}.var"), 1, 1);
        let attention = attention.map(|(acfg, dims)| Attention::new(layout, name, acfg, dims));
        let td3 = match (td3, mean) {
            (Some(t), Mean::Mlp(f)) => Some(Td3::new(layout, &format!("{name}.td3"), t, &f)),
            _ => None,
        };
        Self { cfg: *cfg, goal_dim, context, mean, critic, var, attention, td3 }
    }

    /// The MLP πS's offset net f (none for the other kinds).
    pub fn offset_net(&self) -> Option<&OffsetNet> {
        match &self.mean {
            Mean::Mlp(f) => Some(f),
            _ => None,
        }
    }

    /// The mean's and critic's input for N columns of z (k × N) and context c (c × N): z
    /// itself, or z·input_scale ⧺ c·context_scale for the MLP πS.
    pub fn input(&self, z: &[f32], c: &[f32], u: &mut DMatrix<f32>) {
        let (k, m) = (self.goal_dim, self.context);
        let n = z.len() / k;
        ensure(u, k + m, n);
        if self.cfg.kind != SetterKind::Mlp {
            u.as_mut_slice().copy_from_slice(z);
            return;
        }
        let (sz, sc) = (self.cfg.input_scale, self.cfg.context_scale);
        for (i, col) in u.as_mut_slice().chunks_exact_mut(k + m).enumerate() {
            let (uz, uc) = col.split_at_mut(k);
            for (o, &v) in uz.iter_mut().zip(&z[i * k..(i + 1) * k]) {
                *o = v * sz;
            }
            for (o, &v) in uc.iter_mut().zip(&c[i * m..(i + 1) * m]) {
                *o = v * sc;
            }
        }
    }

    pub fn init(&self, p: &mut [f32], rng: &mut impl Rng) {
        match self.mean {
            // Zero: the first goals are the origin of z (the apple itself for relative
            // positions), reachable and rewarded, instead of W·z + b scattered up to ~10 world
            // units away where a 40-step goal cannot get (point-mass hard attention did not
            // learn in 7 minutes with a uniform initialisation).
            Mean::Linear(l) => {
                p[l.w.range()].fill(0.0);
                p[l.b.range()].fill(0.0);
            }
            Mean::Gated(a, b) => {
                a.init(p, rng);
                b.init(p, rng);
            }
            // The output layer at zero: the first waypoints are where the body is (±var).
            Mean::Mlp(f) => {
                f.l1.init(p, rng);
                p[f.l2.w.range()].fill(0.0);
                p[f.l2.b.range()].fill(0.0);
            }
        }
        self.critic.0.init(p, rng);
        self.critic.1.init(p, rng);
        if let Some(t) = &self.td3 {
            t.init(p, rng);
        }
        p[self.var.offset] = self.cfg.variance(0);
        if let Some(att) = &self.attention {
            att.init(p, rng);
        }
    }

    /// Writes the scheduled variance for `updates` πS updates into the parameters.
    pub fn schedule(&self, p: &mut [f32], updates: u64) {
        p[self.var.offset] = self.cfg.variance(updates);
    }

    /// μ (k × N) from z (k × N) and the input u; keeps f's activations for the backward pass.
    fn mean_forward(
        &self,
        p: &[f32],
        z: &[f32],
        u: &[f32],
        fh: &mut DMatrix<f32>,
        fo: &mut DMatrix<f32>,
        mean: &mut DMatrix<f32>,
    ) {
        let (k, n) = (self.goal_dim, z.len() / self.goal_dim);
        ensure(mean, k, n);
        match self.mean {
            Mean::Linear(l) => l.forward(p, z, mean.as_mut_slice()),
            Mean::Gated(l1, l2) => {
                ensure(fh, l1.output, n);
                ensure(fo, k, n);
                l1.forward(p, z, fh.as_mut_slice());
                elu_inplace(fh.as_mut_slice());
                l2.forward(p, fh.as_slice(), fo.as_mut_slice());
                // fo now holds σ(f(z)).
                for v in fo.as_mut_slice() {
                    *v = sigmoid(*v);
                }
                for ((m, &zi), &s) in mean.as_mut_slice().iter_mut().zip(z).zip(fo.as_slice()) {
                    *m = zi * s;
                }
            }
            // fo keeps f(u) for the backward pass.
            Mean::Mlp(f) => {
                ensure(fo, k, n);
                f.forward(p, u, fh, fo.as_mut_slice());
                for ((m, &zi), &o) in mean.as_mut_slice().iter_mut().zip(z).zip(fo.as_slice()) {
                    *m = zi + o;
                }
            }
        }
    }

    /// V (N) from the input u ((k + c) × N).
    fn critic_forward(&self, p: &[f32], u: &[f32], ch: &mut DMatrix<f32>, v: &mut Vec<f32>) {
        let n = u.len() / self.critic.0.input;
        ensure(ch, self.cfg.hidden, n);
        v.resize(n, 0.0);
        self.critic.0.forward(p, u, ch.as_mut_slice());
        elu_inplace(ch.as_mut_slice());
        self.critic.1.forward(p, ch.as_slice(), v);
    }

    /// Sets a goal for one environment. `z` is the fixed embedding (ignored with attention);
    /// `x` the attention input, or the task's context for the MLP πS; `mean` takes the mean
    /// goal and the most likely part (evaluation).
    pub fn act(&self, p: &[f32], z: &[f32], x: &[f32], mean: bool, rng: &mut impl Rng) -> SetterAction {
        self.act_greedy(p, z, x, mean, mean, rng)
    }

    /// Ends `setter_td3.random_goals`' share: from here f's noisy offset sets every training
    /// goal (the curriculum's end, `setter_td3.random_goals_env_steps`).
    pub fn end_random_goals(&mut self) {
        if let Some(t) = self.td3.as_mut() {
            t.cfg.random_goals = 0.0;
        }
    }

    /// The critic's value V of the state (`z`, `x`) as [`Setter::act`] sees it with the mean
    /// policy (the bootstrap of a goal cut by the episode's end), without the greedy grid.
    pub fn value(&self, p: &[f32], z: &[f32], x: &[f32], rng: &mut impl Rng) -> f32 {
        self.act_greedy(p, z, x, true, false, rng).value
    }

    /// [`Setter::act`], where `greedy` lets `setter_td3.greedy_grid` choose the mean goal.
    fn act_greedy(
        &self,
        p: &[f32],
        z: &[f32],
        x: &[f32],
        mean: bool,
        greedy: bool,
        rng: &mut impl Rng,
    ) -> SetterAction {
        let k = self.goal_dim;
        let mut ws = SetterWorkspace::default();
        let mut out = SetterAction { var: p[self.var.offset], ..Default::default() };
        out.z = match &self.attention {
            None => z[..k].to_vec(),
            Some(att) => {
                att.logits(p, &x[..att.input], &mut ws.att_hidden, &mut ws.logits);
                out.weights = vec![0.0; att.parts];
                softmax(ws.logits.as_slice(), &mut out.weights);
                // Soft attention records its arg-max as the choice (for the trace).
                out.choice = categorical::sample(&out.weights, mean || !att.hard(), rng);
                let mut z = vec![0.0; k];
                attend(att.cfg.kind, att.cfg.goal_scale, x, &out.weights, out.choice, &mut z);
                z
            }
        };
        self.input(&out.z, &x[..self.context.min(x.len())], &mut ws.u);
        self.mean_forward(p, &out.z, ws.u.as_slice(), &mut ws.f_hidden, &mut ws.f_out, &mut ws.mean);
        out.mean = ws.mean.as_slice().to_vec();
        let std = out.var.sqrt();
        out.goal = out
            .mean
            .iter()
            .map(|&m| if mean { m } else { m + std * rng.sample::<f32, _>(StandardNormal) })
            .collect();
        // The noisy offset beyond x-y (the height; a 15-d goal's quaternion and joints) stays
        // within its bound, as HIRO clips its goals to their range: those bounds can be far below
        // the exploration noise. x-y's are left as they were, so that TD3 runs before and after
        // this rule are one configuration.
        if let Mean::Mlp(f) = &self.mean
            && f.bound > 0.0
        {
            for d in 2..k {
                let b = f.axis_bound(d);
                out.goal[d] = out.z[d] + (out.goal[d] - out.z[d]).clamp(-b, b);
            }
        }
        // Drawn only when the switch is on: without it the rng's stream is the old one.
        if let (Mean::Mlp(f), Some(t)) = (&self.mean, &self.td3)
            && !mean
            && t.cfg.random_goals > 0.0
            && rng.random::<f32>() < t.cfg.random_goals
        {
            for d in 0..k {
                let b = f.axis_bound(d);
                out.goal[d] = out.z[d] + rng.random_range(-b..=b);
            }
        }
        if let Some(t) = self.td3.as_ref().filter(|t| greedy && t.cfg.greedy_grid >= 2) {
            let b = t.grid_best(p, ws.u.as_slice(), &out.offset(), t.cfg.greedy_grid);
            if b.q_best > b.q {
                out.goal = out.z.iter().zip(&b.best).map(|(z, a)| z + a).collect();
            }
        }
        self.critic_forward(p, ws.u.as_slice(), &mut ws.c_hidden, &mut ws.values);
        out.value = ws.values[0];
        out
    }

    /// The off-policy critics' min(Q₁, Q₂) at the offset `action` set and at the best of an
    /// n × n grid ([`Td3::grid_best`]), from the state and context it was set in; `None`
    /// without TD3.
    pub fn critic_probe(&self, p: &[f32], action: &SetterAction, x: &[f32], n: usize) -> Option<GridBest> {
        let td3 = self.td3.as_ref()?;
        let mut u = DMatrix::zeros(0, 0);
        self.input(&action.z, &x[..self.context.min(x.len())], &mut u);
        Some(td3.grid_best(p, u.as_slice(), &action.offset(), n))
    }

    /// The behaviour log-probability of a finished goal-step: log N(target; μ, var) (+ log a_k
    /// for hard attention), with target = g or z_{t+k} per the update rule.
    pub fn behaviour_logp(&self, action: &SetterAction, reached: &[f32]) -> f32 {
        let target = match self.cfg.update_rule {
            UpdateRule::Goals => &action.goal,
            UpdateRule::States => reached,
        };
        let mut lp = log_prob_fixed(&action.mean, action.var, target);
        if self.attention.is_some_and(|a| a.cfg.kind == AttentionKind::Hard) {
            lp += action.weights[action.choice].max(1e-30).ln();
        }
        lp
    }

    /// The A3C loss of a batch of goal-steps (mean over fragments of the sum over steps) and
    /// its gradient, accumulated into `g`.
    pub fn loss_and_grad(
        &self,
        p: &[f32],
        batch: &SetterBatch,
        cfg: &A3cConfig,
        g: &mut [f32],
        ws: &mut SetterWorkspace,
    ) -> Result<LossStats, ParamError> {
        self.check_batch(batch)?;
        let (t_len, b) = (batch.steps.t, batch.steps.b);
        let tb = t_len * b;
        let var = p[self.var.offset];
        // ---- forward: z, then μ and V for every column (the last B are the bootstrap states)
        self.embed_batch(p, batch, ws);
        self.input(ws.z.as_slice(), batch.parts, &mut ws.u);
        let (z, u) = (ws.z.as_slice(), ws.u.as_slice());
        self.mean_forward(p, z, u, &mut ws.f_hidden, &mut ws.f_out, &mut ws.mean);
        self.critic_forward(p, ws.u.as_slice(), &mut ws.c_hidden, &mut ws.values);
        let mut stats = LossStats { samples: tb, ..Default::default() };
        ws.log_rho.resize(tb, 0.0);
        for i in 0..tb {
            ws.log_rho[i] = self.log_prob(batch, ws, var, i) - batch.steps.behaviour_logp[i];
            stats.log_ratio += ws.log_rho[i].abs();
        }
        // ---- targets and advantages
        let steps = batch.steps.with_values(&ws.values, cfg.gamma);
        targets(cfg, &steps, &ws.log_rho, &mut ws.targets, &mut ws.adv);
        // ---- backward, every output gradient scaled by 1/B (mean over fragments)
        self.output_grads(batch, cfg, var, ws, &mut stats);
        self.mean_backward(p, g, ws);
        self.critic_backward(p, g, ws);
        if let Some(att) = &self.attention {
            self.attention_backward(att, p, batch, g, ws);
        }
        stats.average();
        // The Gaussian's entropy, the same for every goal-step (the variance is scheduled).
        stats.entropy = 0.5 * self.goal_dim as f32 * (1.0 + (2.0 * std::f32::consts::PI * var).ln());
        Ok(stats)
    }

    /// Every field's length against the batch's T and B, and finiteness, naming the field.
    pub fn check_batch(&self, batch: &SetterBatch) -> Result<(), ParamError> {
        batch.steps.check()?;
        let (k, tb, n) = (self.goal_dim, batch.steps.tb(), batch.steps.tb_boot());
        let mut sizes = vec![("goals", batch.goals.len(), k * tb), ("reached", batch.reached.len(), k * tb)];
        match &self.attention {
            None => {
                sizes.push(("z", batch.z.len(), k * n));
                sizes.push(("parts", batch.parts.len(), self.context * n));
            }
            Some(att) => {
                sizes.push(("parts", batch.parts.len(), att.input * n));
                if att.hard() {
                    sizes.push(("choice", batch.choice.len(), n));
                }
            }
        }
        check_lengths(&sizes)?;
        check_finite("goals", batch.goals)?;
        match &self.attention {
            None => {
                check_finite("z", batch.z)?;
                check_finite("parts", batch.parts)?;
            }
            Some(att) => {
                check_finite("parts", batch.parts)?;
                if let Some(&c) =
                    batch.choice.iter().find(|&&c| c as usize >= att.parts).filter(|_| att.hard())
                {
                    return Err(ParamError::InputShape {
                        what: "choice",
                        got: c as usize,
                        expected: att.parts,
                    });
                }
            }
        }
        Ok(())
    }

    /// z (k × N) for every column: the batch's own, or the attention's (weights in `ws.probs`).
    fn embed_batch(&self, p: &[f32], batch: &SetterBatch, ws: &mut SetterWorkspace) {
        let (k, n) = (self.goal_dim, batch.steps.tb_boot());
        ensure(&mut ws.z, k, n);
        let Some(att) = &self.attention else {
            ws.z.as_mut_slice().copy_from_slice(batch.z);
            return;
        };
        att.logits(p, batch.parts, &mut ws.att_hidden, &mut ws.logits);
        ensure(&mut ws.probs, att.parts, n);
        for i in 0..n {
            let x = &batch.parts[i * att.input..(i + 1) * att.input];
            let pr = &mut ws.probs.as_mut_slice()[i * att.parts..(i + 1) * att.parts];
            softmax(&ws.logits.as_slice()[i * att.parts..(i + 1) * att.parts], pr);
            let c = if att.hard() { batch.choice[i] as usize } else { 0 };
            attend(att.cfg.kind, att.cfg.goal_scale, x, pr, c, &mut ws.z.as_mut_slice()[i * k..(i + 1) * k]);
        }
    }

    /// The point whose probability the update raises at goal-step `i` (eq. 4.2).
    fn target<'a>(&self, batch: &SetterBatch<'a>, i: usize) -> &'a [f32] {
        let k = self.goal_dim;
        match self.cfg.update_rule {
            UpdateRule::Goals => &batch.goals[i * k..(i + 1) * k],
            UpdateRule::States => &batch.reached[i * k..(i + 1) * k],
        }
    }

    /// log π of goal-step `i` under the current parameters (+ log a_k for hard attention).
    fn log_prob(&self, batch: &SetterBatch, ws: &SetterWorkspace, var: f32, i: usize) -> f32 {
        let k = self.goal_dim;
        let mut lp = log_prob_fixed(&ws.mean.as_slice()[i * k..(i + 1) * k], var, self.target(batch, i));
        if let Some(att) = self.attention.filter(Attention::hard) {
            lp += ws.probs.as_slice()[i * att.parts + batch.choice[i] as usize].max(1e-30).ln();
        }
        lp
    }

    /// dL/dμ and dL/dV for every goal-step (the bootstrap columns get none), and the stats.
    fn output_grads(
        &self,
        batch: &SetterBatch,
        cfg: &A3cConfig,
        var: f32,
        ws: &mut SetterWorkspace,
        stats: &mut LossStats,
    ) {
        let (k, tb, n) = (self.goal_dim, batch.steps.tb(), batch.steps.tb_boot());
        let scale = 1.0 / batch.steps.b as f32;
        ensure(&mut ws.d_mean, k, n);
        ensure(&mut ws.d_value, 1, n);
        ws.d_mean.fill(0.0);
        ws.d_value.fill(0.0);
        for i in 0..tb {
            let (adv, err) = (ws.adv[i], ws.values[i] - ws.targets[i]);
            let mean = &ws.mean.as_slice()[i * k..(i + 1) * k];
            // L = −A·log N(target; μ, var): dL/dμ = −A·(target − μ)/var.
            for ((dm, &mu), &tg) in
                ws.d_mean.as_mut_slice()[i * k..(i + 1) * k].iter_mut().zip(mean).zip(self.target(batch, i))
            {
                *dm = -adv * (tg - mu) / var * scale;
            }
            ws.d_value.as_mut_slice()[i] = cfg.value_coef * err * scale;
            let lp = ws.log_rho[i] + batch.steps.behaviour_logp[i];
            stats.policy_loss += -lp * adv;
            stats.value_loss += 0.5 * err * err;
            stats.advantage += adv;
            stats.value += ws.values[i];
        }
    }

    /// Backward through the mean net into its tensors, and dL/dz into `ws.dz`.
    fn mean_backward(&self, p: &[f32], g: &mut [f32], ws: &mut SetterWorkspace) {
        let (k, n) = (self.goal_dim, ws.z.ncols());
        ensure(&mut ws.dz, k, n);
        match self.mean {
            Mean::Linear(l) => {
                l.backward(p, ws.z.as_slice(), ws.d_mean.as_slice(), g, Some(ws.dz.as_mut_slice()));
            }
            Mean::Gated(l1, l2) => {
                // μ = z ⊙ s, s = σ(f): dz = dμ ⊙ s + J_fᵀ·(dμ ⊙ z ⊙ s(1 − s)).
                ensure(&mut ws.d_f_out, k, n);
                ensure(&mut ws.d_f_hidden, l1.output, n);
                let (z, s, dm) = (ws.z.as_slice(), ws.f_out.as_slice(), ws.d_mean.as_slice());
                for (i, df) in ws.d_f_out.as_mut_slice().iter_mut().enumerate() {
                    *df = dm[i] * z[i] * sigmoid_grad_from_output(s[i]);
                }
                l2.backward(
                    p,
                    ws.f_hidden.as_slice(),
                    ws.d_f_out.as_slice(),
                    g,
                    Some(ws.d_f_hidden.as_mut_slice()),
                );
                elu_backward(ws.d_f_hidden.as_mut_slice(), ws.f_hidden.as_slice());
                l1.backward(p, ws.z.as_slice(), ws.d_f_hidden.as_slice(), g, Some(ws.dz.as_mut_slice()));
                let (dz, s, dm) = (ws.dz.as_mut_slice(), ws.f_out.as_slice(), ws.d_mean.as_slice());
                for i in 0..dz.len() {
                    dz[i] += dm[i] * s[i];
                }
            }
            // z is a fixed embedding here (no attention): no dL/dz is needed.
            Mean::Mlp(f) => {
                ensure(&mut ws.d_f_out, k, n);
                ws.d_f_out.copy_from(&ws.d_mean);
                let (u, fh, fo) = (ws.u.as_slice(), &ws.f_hidden, ws.f_out.as_slice());
                f.backward(p, u, fh, fo, ws.d_f_out.as_mut_slice(), g, &mut ws.d_f_hidden);
                ws.dz.fill(0.0);
            }
        }
    }

    /// Backward through the critic into its tensors; with soft attention its dL/dz joins `ws.dz`.
    fn critic_backward(&self, p: &[f32], g: &mut [f32], ws: &mut SetterWorkspace) {
        let (k, n) = (self.goal_dim, ws.z.ncols());
        ensure(&mut ws.dz_part, k + self.context, n);
        ensure(&mut ws.d_c_hidden, self.cfg.hidden, n);
        self.critic.1.backward(
            p,
            ws.c_hidden.as_slice(),
            ws.d_value.as_slice(),
            g,
            Some(ws.d_c_hidden.as_mut_slice()),
        );
        elu_backward(ws.d_c_hidden.as_mut_slice(), ws.c_hidden.as_slice());
        self.critic.0.backward(
            p,
            ws.u.as_slice(),
            ws.d_c_hidden.as_slice(),
            g,
            Some(ws.dz_part.as_mut_slice()),
        );
        if self.attention.is_some_and(|a| !a.hard()) {
            for (dz, &dzc) in ws.dz.as_mut_slice().iter_mut().zip(ws.dz_part.as_slice()) {
                *dz += dzc;
            }
        }
    }

    /// Backward into f_att: hard, the part as a discrete action (eq. 3.8); soft, through z = S·a.
    fn attention_backward(
        &self,
        att: &Attention,
        p: &[f32],
        batch: &SetterBatch,
        g: &mut [f32],
        ws: &mut SetterWorkspace,
    ) {
        let (k, tb, n) = (self.goal_dim, batch.steps.tb(), batch.steps.tb_boot());
        let scale = 1.0 / batch.steps.b as f32;
        ensure(&mut ws.d_logits, att.parts, n);
        ws.d_logits.fill(0.0);
        ws.scratch.resize(att.parts, 0.0);
        let beta = att.cfg.entropy_beta * scale;
        for i in 0..tb {
            let logits = &ws.logits.as_slice()[i * att.parts..(i + 1) * att.parts];
            let dl = &mut ws.d_logits.as_mut_slice()[i * att.parts..(i + 1) * att.parts];
            if att.hard() {
                let c = batch.choice[i] as usize;
                categorical::backward(logits, c, ws.adv[i] * scale, beta, &mut ws.scratch, dl);
            } else {
                // dL/da_j = scale·⟨S_j, dz⟩, plus the entropy bonus; then through the softmax.
                let x = &batch.parts[i * att.input..(i + 1) * att.input];
                let pr = &ws.probs.as_slice()[i * att.parts..(i + 1) * att.parts];
                let dz = &ws.dz.as_slice()[i * k..(i + 1) * k];
                for (j, da) in ws.scratch.iter_mut().enumerate() {
                    let dh_dp = -(pr[j].max(1e-30).ln() + 1.0);
                    let dot = (0..k).map(|d| x[j * k + d] * dz[d]).sum::<f32>();
                    *da = att.cfg.goal_scale * dot - beta * dh_dp;
                }
                softmax_backward(pr, &ws.scratch, dl);
            }
        }
        att.backward(p, batch.parts, ws.d_logits.as_slice(), &ws.att_hidden, &mut ws.d_att_hidden, g);
    }
}
