//! An off-policy πS (not in the thesis): the MLP πS's offset f(u) trained as TD3's actor
//! (Fujimoto et al. 2018), the learning rule of HIRO's high level (Nachum et al. 2018), with
//! twin critics Q(u, a) of the goal-step's summed reward and target copies of all three nets.
//!
//! The on-policy πS's score-function gradient A·(g − μ)/σ² moves f's output bias long before
//! its weights on the state: on AntMaze its waypoints stayed a constant offset from the Ant.
//! Here f follows ∂Q/∂a, which depends on the state from the first update.
//!
//! Per goal-step the replay holds u (the MLP πS's input), a = g − z (the offset set, noise
//! included), r (the summed, scaled reward), u' (the next goal's input) and whether the
//! episode ended in a true terminal. The critics' input is u ⧺ a / bound, per axis.

use crate::a3c::LossStats;
use crate::activation::{elu_backward, elu_inplace};
use crate::linear::Linear;
use crate::mat::ensure;
use crate::params::{Layout, Slot};
use crate::setter::OffsetNet;
use nalgebra::DMatrix;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// `[setter_td3]`: present, πS learns off-policy. Defaults: TD3's, HIRO's ±10 offset, and
/// critics and an update ratio sized for a 2-core machine.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Td3Config {
    /// Hidden units of each critic's two layers.
    pub hidden: usize,
    /// Goal-steps per gradient step.
    pub batch: usize,
    /// Goal-steps the replay keeps (the oldest go first).
    pub buffer: usize,
    /// Gradient steps per goal-step received (HIRO: 1).
    pub updates_per_goal: f32,
    /// Goal-steps in the replay before the first gradient step.
    pub start: usize,
    /// Discount per goal-step.
    pub gamma: f32,
    /// Polyak rate of the target nets.
    pub tau: f32,
    /// The target policy's smoothing noise and its clip, × `max_offset`.
    pub target_noise: f32,
    pub noise_clip: f32,
    /// The actor and the targets move every this many critic steps.
    pub policy_delay: u32,
    /// f's bound: waypoints within ±this of where the body is, per axis (HIRO: 10 in x-y).
    pub max_offset: f32,
    /// The height's bound under `agent.embedding = "position_height"` or `"qpos"` (HIRO's 15-d
    /// goals: 0.5; 0: `max_offset`, as on x-y; `"qpos"` needs it set).
    pub max_offset_height: f32,
    /// The off-policy steps' learning rate (TD3's 1e-3), in the shared RMSprop; under
    /// `optimizer.anneal` it falls with the rest.
    pub learning_rate: f32,
    /// The actor f's own learning rate (HIRO's high level: 1e-4, a tenth of its critics');
    /// 0: `learning_rate`, as the critics'.
    pub actor_learning_rate: f32,
    /// The share of each minibatch replayed under hindsight targets ([`crate::replay::Relabel`];
    /// not in HIRO; 0: off). Target tasks in the Ant's x-y only.
    pub relabel: f32,
    /// The share of each minibatch replayed with the offset its goal-step achieved
    /// ([`crate::replay::Achieved`], HAC's hindsight actions; not in HIRO; 0: off).
    pub achieved_offsets: f32,
    /// λ of a penalty λ·Σ_d pre_d² on f's pre-tanh output in the actor's loss (not in HIRO;
    /// 0: off). A waypoint pinned at the bound has tanh′ ≈ 0, so ∂Q/∂a can no longer move it;
    /// the penalty's gradient does not vanish there.
    pub preact_penalty: f32,
    /// The mean policy (evaluation) sets, of f's offset and an n × n grid over f's bound
    /// ([`Td3::grid_best`]), the one with the highest min(Q₁, Q₂): one step of policy
    /// improvement on f by its own critics (not in HIRO; 0: off, f's offset as it is).
    pub greedy_grid: usize,
    /// δ of a Huber loss on the critics' TD errors (HIRO's critics: `tf.losses.huber_loss`,
    /// δ = 1, on rewards 100 × goalrl's at `agent.setter_reward_scale` = 0.001, so 0.01 here;
    /// 0: ½(Q − y)², TD3's). Beyond δ an error's gradient stays at ±δ: one outlying target
    /// cannot drag the critics far.
    pub huber_delta: f32,
    /// β of a count-based exploration bonus β/√n on each replayed goal-step's reward, n the
    /// goal-steps that ended in its cube of z ([`crate::novelty::Novelty`]; not in HIRO; 0: off).
    /// In πS's reward's units, after `agent.setter_reward_scale`.
    pub novelty: f32,
    /// The side of the bonus's cubes, in z's units.
    pub novelty_cell: f32,
    /// The share of the training goals set uniformly at random within f's bound around the
    /// body, per axis, in place of f's noisy offset (not in HIRO; 0: off; never in evaluation).
    /// A πR that only ever gets the waypoints f asks for learns to walk only that way; the
    /// replay learns from these goal-steps as from any other.
    pub random_goals: f32,
    /// Random goals (`random_goals`) only in the first this many env steps of training, a
    /// curriculum on πR: its gait learns every direction before f alone sets the waypoints
    /// (not in HIRO; 0: throughout).
    pub random_goals_env_steps: u64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            hidden: 64,
            batch: 128,
            buffer: 100_000,
            updates_per_goal: 0.25,
            start: 1_000,
            gamma: 0.99,
            tau: 0.005,
            target_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            max_offset: 10.0,
            max_offset_height: 0.0,
            learning_rate: 1e-3,
            actor_learning_rate: 0.0,
            relabel: 0.0,
            achieved_offsets: 0.0,
            preact_penalty: 0.0,
            greedy_grid: 0,
            huber_delta: 0.0,
            novelty: 0.0,
            novelty_cell: 2.0,
            random_goals: 0.0,
            random_goals_env_steps: 0,
        }
    }
}

impl Td3Config {
    /// The bound on the height axis of a waypoint's offset.
    pub fn height_bound(&self) -> f32 {
        if self.max_offset_height > 0.0 { self.max_offset_height } else { self.max_offset }
    }

    /// The actor's learning rate.
    pub fn actor_lr(&self) -> f32 {
        if self.actor_learning_rate > 0.0 { self.actor_learning_rate } else { self.learning_rate }
    }
}

/// Q(x): Linear → ELU → Linear → ELU → Linear(1).
#[derive(Clone, Copy, Debug, PartialEq)]
struct QNet([Linear; 3]);

/// One net's activations, kept for its backward pass.
#[derive(Clone, Debug, Default)]
struct QActs {
    h1: DMatrix<f32>,
    h2: DMatrix<f32>,
    q: Vec<f32>,
    d1: DMatrix<f32>,
    d2: DMatrix<f32>,
}

impl QNet {
    fn new(layout: &mut Layout, name: &str, input: usize, hidden: usize, fixed: bool) -> Self {
        let mut layer = |i: usize, a: usize, b: usize| {
            let l = Linear::new(layout, &format!("{name}.l{i}"), a, b);
            if fixed {
                layout.set_fixed(l.w);
                layout.set_fixed(l.b);
            }
            l
        };
        Self([layer(1, input, hidden), layer(2, hidden, hidden), layer(3, hidden, 1)])
    }

    fn slots(&self) -> [Slot; 6] {
        let [a, b, c] = self.0;
        [a.w, a.b, b.w, b.b, c.w, c.b]
    }

    fn forward(&self, p: &[f32], x: &[f32], acts: &mut QActs) {
        let [l1, l2, l3] = &self.0;
        let n = x.len() / l1.input;
        ensure(&mut acts.h1, l1.output, n);
        ensure(&mut acts.h2, l2.output, n);
        acts.q.resize(n, 0.0);
        l1.forward(p, x, acts.h1.as_mut_slice());
        elu_inplace(acts.h1.as_mut_slice());
        l2.forward(p, acts.h1.as_slice(), acts.h2.as_mut_slice());
        elu_inplace(acts.h2.as_mut_slice());
        l3.forward(p, acts.h2.as_slice(), &mut acts.q);
    }

    /// Accumulates dL/dθ for dL/dQ `dq` into `g`, and writes dL/dx when asked.
    fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        dq: &[f32],
        acts: &mut QActs,
        g: &mut [f32],
        dx: Option<&mut [f32]>,
    ) {
        let [l1, l2, l3] = &self.0;
        let n = dq.len();
        ensure(&mut acts.d2, l2.output, n);
        ensure(&mut acts.d1, l1.output, n);
        l3.backward(p, acts.h2.as_slice(), dq, g, Some(acts.d2.as_mut_slice()));
        elu_backward(acts.d2.as_mut_slice(), acts.h2.as_slice());
        l2.backward(p, acts.h1.as_slice(), acts.d2.as_slice(), g, Some(acts.d1.as_mut_slice()));
        elu_backward(acts.d1.as_mut_slice(), acts.h1.as_slice());
        l1.backward(p, x, acts.d1.as_slice(), g, dx);
    }

    fn init(&self, p: &mut [f32], rng: &mut impl Rng) {
        for l in &self.0 {
            l.init(p, rng);
        }
    }
}

/// The off-policy πS's nets beside the setter's own f: twin critics and the target copies
/// (slots only, so `Copy`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Td3 {
    pub cfg: Td3Config,
    /// u's length (the MLP πS's input) and the goal dimension k.
    pub input: usize,
    pub goal_dim: usize,
    q: [QNet; 2],
    q_target: [QNet; 2],
    /// The setter's own f, and its target copy.
    actor: OffsetNet,
    actor_target: OffsetNet,
}

/// [`Td3::grid_best`]: min(Q₁, Q₂) at an offset, and the grid's best offset with its value.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GridBest {
    pub q: f32,
    pub best: Vec<f32>,
    pub q_best: f32,
}

/// A minibatch of N goal-steps, column-major (one column per goal-step).
#[derive(Clone, Copy, Debug)]
pub struct Td3Batch<'a> {
    pub u: &'a [f32],
    /// The offsets set, k × N.
    pub a: &'a [f32],
    pub r: &'a [f32],
    pub next_u: &'a [f32],
    /// 0 where the episode ended in a true terminal, else 1.
    pub not_done: &'a [f32],
}

/// Buffers of one gradient step, reused.
#[derive(Clone, Debug, Default)]
pub struct Td3Workspace {
    x: Vec<f32>,
    dx: Vec<f32>,
    a_next: DMatrix<f32>,
    a_pi: DMatrix<f32>,
    d_a: DMatrix<f32>,
    pre: Vec<f32>,
    f_hidden: DMatrix<f32>,
    d_f_hidden: DMatrix<f32>,
    y: Vec<f32>,
    dq: Vec<f32>,
    q: [QActs; 2],
}

impl Td3 {
    /// Adds the critics and the target copies under `name`, beside `actor`, the setter's f
    /// (whose shapes the target actor takes).
    pub fn new(layout: &mut Layout, name: &str, cfg: &Td3Config, actor: &OffsetNet) -> Self {
        let (input, k) = (actor.l1.input, actor.l2.output);
        let x = input + k;
        let q = [0, 1].map(|i| QNet::new(layout, &format!("{name}.q{}", i + 1), x, cfg.hidden, false));
        let q_target =
            [0, 1].map(|i| QNet::new(layout, &format!("{name}.q{}_target", i + 1), x, cfg.hidden, true));
        let actor_target = OffsetNet {
            height_bound: actor.height_bound,
            ..OffsetNet::new(layout, &format!("{name}.actor_target"), input, actor.l1.output, k, actor.bound)
        };
        for s in actor_target.slots() {
            layout.set_fixed(s);
        }
        Self { cfg: *cfg, input, goal_dim: k, q, q_target, actor: *actor, actor_target }
    }

    /// Initialises the critics and copies every net into its target (after the actor's init).
    pub fn init(&self, p: &mut [f32], rng: &mut impl Rng) {
        for q in &self.q {
            q.init(p, rng);
        }
        self.polyak(p, 1.0);
    }

    /// target ← target + τ·(net − target), for the critics and the actor.
    pub fn polyak(&self, p: &mut [f32], tau: f32) {
        let pairs = (0..2)
            .flat_map(|i| self.q_target[i].slots().into_iter().zip(self.q[i].slots()))
            .chain(self.actor_target.slots().into_iter().zip(self.actor.slots()));
        for (t, s) in pairs {
            for j in 0..t.len() {
                let (ti, si) = (t.offset + j, s.offset + j);
                p[ti] += tau * (p[si] - p[ti]);
            }
        }
    }

    /// f's bound on axis d of z.
    pub fn axis_bound(&self, d: usize) -> f32 {
        self.actor.axis_bound(d)
    }

    /// The critics' input u ⧺ a / bound (per axis) for N columns, into `x`.
    fn critic_input(&self, u: &[f32], a: &[f32], x: &mut Vec<f32>) {
        let (m, k) = (self.input, self.goal_dim);
        let n = u.len() / m;
        x.clear();
        for i in 0..n {
            x.extend_from_slice(&u[i * m..(i + 1) * m]);
            x.extend(a[i * k..(i + 1) * k].iter().enumerate().map(|(d, v)| v / self.actor.axis_bound(d)));
        }
    }

    /// Q of both online critics for N goal-steps (for tests and diagnostics).
    pub fn q_values(&self, p: &[f32], u: &[f32], a: &[f32]) -> [Vec<f32>; 2] {
        let mut x = Vec::new();
        self.critic_input(u, a, &mut x);
        let mut acts = QActs::default();
        [0, 1].map(|i| {
            self.q[i].forward(p, &x, &mut acts);
            acts.q.clone()
        })
    }

    /// min(Q₁, Q₂) (TD3's pessimistic value) at offset `a` and at the best of an n × n grid of
    /// offsets over f's bound on z's first two axes (the others at `a`'s), for one input u:
    /// where the critics would set the waypoint f sets at `a` (`goalrl eval --trace`,
    /// `greedy_grid`).
    pub fn grid_best(&self, p: &[f32], u: &[f32], a: &[f32], n: usize) -> GridBest {
        let (m, k) = (self.input, self.goal_dim);
        assert!(u.len() == m && a.len() == k && k >= 2 && n >= 2, "grid_best: one column, n ≥ 2");
        let mut us = Vec::with_capacity((n * n + 1) * m);
        let mut offsets = Vec::with_capacity((n * n + 1) * k);
        us.extend_from_slice(u);
        offsets.extend_from_slice(a);
        let step = |d: usize, i: usize| self.axis_bound(d) * (2.0 * i as f32 / (n - 1) as f32 - 1.0);
        for i in 0..n {
            for j in 0..n {
                us.extend_from_slice(u);
                offsets.extend([step(0, i), step(1, j)]);
                offsets.extend_from_slice(&a[2..]);
            }
        }
        let [q1, q2] = self.q_values(p, &us, &offsets);
        let q: Vec<f32> = q1.iter().zip(&q2).map(|(a, b)| a.min(*b)).collect();
        let best = (1..q.len()).max_by(|&x, &y| q[x].total_cmp(&q[y])).expect("n ≥ 2");
        GridBest { q: q[0], q_best: q[best], best: offsets[best * k..(best + 1) * k].to_vec() }
    }

    /// The critics' targets y = r + γ·not_done·min(Q'₁, Q'₂)(u', a'), with a' the target
    /// actor's offset plus clipped noise, clipped to the bound (both per axis).
    fn targets(&self, p: &[f32], b: &Td3Batch, rng: &mut impl Rng, ws: &mut Td3Workspace) {
        let (k, n) = (self.goal_dim, b.r.len());
        ensure(&mut ws.a_next, k, n);
        self.actor_target.forward(p, b.next_u, &mut ws.f_hidden, ws.a_next.as_mut_slice());
        for (i, a) in ws.a_next.as_mut_slice().iter_mut().enumerate() {
            let bound = self.actor.axis_bound(i % k);
            let (sigma, clip) = (self.cfg.target_noise * bound, self.cfg.noise_clip * bound);
            let noise = (sigma * rng.sample::<f32, _>(StandardNormal)).clamp(-clip, clip);
            *a = (*a + noise).clamp(-bound, bound);
        }
        self.critic_input(b.next_u, ws.a_next.as_slice(), &mut ws.x);
        ws.y.clear();
        ws.y.resize(n, f32::INFINITY);
        for i in 0..2 {
            self.q_target[i].forward(p, &ws.x, &mut ws.q[i]);
            for (y, &q) in ws.y.iter_mut().zip(&ws.q[i].q) {
                *y = y.min(q);
            }
        }
        for ((y, &r), &nd) in ws.y.iter_mut().zip(b.r).zip(b.not_done) {
            *y = r + self.cfg.gamma * nd * *y;
        }
    }

    /// One TD3 step's gradient into `g` (zeroed by the caller): the critics' Σ ½(Q_i − y)²
    /// (Huber's beyond `huber_delta`) and, with `actor`, −Q₁(u, f(u)) plus the pre-activation
    /// penalty into f's tensors alone. Means over the minibatch.
    /// Returns value_loss (the two critics' mean), value (critic 1's mean Q) and, with
    /// `actor`, policy_loss; the critics' gradient is that of 2·value_loss.
    pub fn loss_and_grad(
        &self,
        p: &[f32],
        b: &Td3Batch,
        actor: bool,
        rng: &mut impl Rng,
        g: &mut [f32],
        ws: &mut Td3Workspace,
    ) -> LossStats {
        let (k, n) = (self.goal_dim, b.r.len());
        let inv_n = 1.0 / n as f32;
        let mut stats = LossStats { samples: n, ..Default::default() };
        let f = &self.actor;
        if actor {
            ensure(&mut ws.a_pi, k, n);
            f.forward(p, b.u, &mut ws.f_hidden, ws.a_pi.as_mut_slice());
            self.critic_input(b.u, ws.a_pi.as_slice(), &mut ws.x);
            self.q[0].forward(p, &ws.x, &mut ws.q[0]);
            stats.policy_loss = -ws.q[0].q.iter().sum::<f32>() * inv_n;
            ws.dq.clear();
            ws.dq.resize(n, -inv_n);
            ws.dx.resize(ws.x.len(), 0.0);
            self.q[0].backward(p, &ws.x, &ws.dq, &mut ws.q[0], g, Some(&mut ws.dx));
            // The actor's loss moves f alone: Q₁'s share of it is undone.
            for s in self.q[0].slots() {
                g[s.range()].fill(0.0);
            }
            let m = self.input;
            ensure(&mut ws.d_a, k, n);
            for (i, col) in ws.d_a.as_mut_slice().chunks_exact_mut(k).enumerate() {
                let dxs = &ws.dx[i * (m + k) + m..(i + 1) * (m + k)];
                for (axis, (d, &dx)) in col.iter_mut().zip(dxs).enumerate() {
                    *d = dx / self.actor.axis_bound(axis);
                }
            }
            // dL/d(pre-tanh): the critic's share through tanh′, the penalty's 2λ·pre/N beside it.
            f.tanh_backward(ws.a_pi.as_slice(), ws.d_a.as_mut_slice());
            let lambda = self.cfg.preact_penalty;
            if lambda > 0.0 {
                ws.pre.resize(k * n, 0.0);
                f.l2.forward(p, ws.f_hidden.as_slice(), &mut ws.pre);
                stats.policy_loss += lambda * ws.pre.iter().map(|v| v * v).sum::<f32>() * inv_n;
                for (d, &v) in ws.d_a.as_mut_slice().iter_mut().zip(&ws.pre) {
                    *d += 2.0 * lambda * v * inv_n;
                }
            }
            f.backward_pre(p, b.u, &ws.f_hidden, ws.d_a.as_slice(), g, &mut ws.d_f_hidden);
        }
        self.targets(p, b, rng, ws);
        self.critic_input(b.u, b.a, &mut ws.x);
        let delta = self.cfg.huber_delta;
        for i in 0..2 {
            self.q[i].forward(p, &ws.x, &mut ws.q[i]);
            let errors = ws.q[i].q.iter().zip(&ws.y).map(|(q, y)| q - y);
            // Each critic's loss, averaged over the two.
            stats.value_loss += errors.clone().map(|e| 0.5 * td_loss(e, delta)).sum::<f32>() * inv_n;
            ws.dq.clear();
            ws.dq.extend(errors.map(|e| td_grad(e, delta) * inv_n));
            if i == 0 {
                stats.value = ws.q[0].q.iter().sum::<f32>() * inv_n;
            }
            let q = self.q[i];
            q.backward(p, &ws.x, &ws.dq, &mut ws.q[i], g, None);
        }
        stats
    }
}

/// A critic's loss on a TD error e: ½e², or Huber's δ(|e| − ½δ) beyond δ > 0.
fn td_loss(e: f32, delta: f32) -> f32 {
    if delta > 0.0 && e.abs() > delta { delta * (e.abs() - 0.5 * delta) } else { 0.5 * e * e }
}

/// ∂td_loss/∂e: e, clamped to ±δ for δ > 0.
fn td_grad(e: f32, delta: f32) -> f32 {
    if delta > 0.0 { e.clamp(-delta, delta) } else { e }
}
