//! The off-policy πS's replay: a ring of goal-steps, filled from πS batches and sampled
//! uniformly into minibatches ([`crate::td3::Td3Batch`]). It lives in the learner's memory only:
//! a resumed run starts it empty again.
//!
//! With [`Relabel`] (not in HIRO), part of each minibatch is replayed under hindsight targets
//! (Andrychowicz et al. 2017, their "random" strategy): the target in u and u' is replaced by a
//! position another stored goal-step reached, and the reward recomputed as HIRO's target task
//! defines it.

use crate::setter::{Setter, SetterBatch};
use crate::td3::Td3Batch;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Hindsight targets for a target task whose context is a target in z's own space and whose
/// per-step reward is −‖z − target‖.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relabel {
    /// The share of each minibatch replayed under another target.
    pub share: f32,
    /// Env steps per goal-step (g_max, for goals that end by time alone).
    pub steps: usize,
    /// πS's reward scale (`agent.setter_reward_scale`).
    pub reward_scale: f32,
    /// The MLP πS's context scale: the target sits in u as target·context_scale.
    pub context_scale: f32,
}

impl Relabel {
    /// The goal-step's reward under `target`: −scale·Σₜ ‖zₜ − target‖ over its steps t = 1..n,
    /// zₜ on the straight line from z (where it began) to `reached` (the actors record only a
    /// goal-step's ends; actor/tests/maze.rs measures the error on a real episode).
    pub fn reward(&self, z: &[f32], reached: &[f32], target: &[f32]) -> f32 {
        let n = self.steps as f32;
        let sum: f32 = (1..=self.steps)
            .map(|t| {
                let w = t as f32 / n;
                let d2: f32 = z
                    .iter()
                    .zip(reached)
                    .zip(target)
                    .map(|((&a, &b), &c)| (a + (b - a) * w - c).powi(2))
                    .sum();
                d2.sqrt()
            })
            .sum();
        -self.reward_scale * sum
    }
}

/// Goal-steps as columns of u, a, r, u', not_done, with where each began and ended in z.
#[derive(Clone, Debug)]
pub struct Replay {
    input: usize,
    goal_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    relabel: Option<Relabel>,
    z: Vec<f32>,
    reached: Vec<f32>,
    u: Vec<f32>,
    a: Vec<f32>,
    r: Vec<f32>,
    next_u: Vec<f32>,
    not_done: Vec<f32>,
    /// The minibatch drawn last.
    batch: [Vec<f32>; 5],
    /// The inputs of a πS batch's columns.
    cols: nalgebra::DMatrix<f32>,
    rng: Pcg64Mcg,
    /// The target policy's smoothing noise, lent out with each minibatch.
    noise: Pcg64Mcg,
}

impl Replay {
    /// Room for `capacity` goal-steps of input length `input` and goal dimension `goal_dim`.
    pub fn new(input: usize, goal_dim: usize, capacity: usize, seed: u64) -> Self {
        Self {
            input,
            goal_dim,
            capacity,
            len: 0,
            next: 0,
            relabel: None,
            z: vec![0.0; goal_dim * capacity],
            reached: vec![0.0; goal_dim * capacity],
            u: vec![0.0; input * capacity],
            a: vec![0.0; goal_dim * capacity],
            r: vec![0.0; capacity],
            next_u: vec![0.0; input * capacity],
            not_done: vec![0.0; capacity],
            batch: Default::default(),
            cols: nalgebra::DMatrix::zeros(0, 0),
            rng: Pcg64Mcg::seed_from_u64(seed ^ 0x7d3_5e77e5),
            noise: Pcg64Mcg::seed_from_u64(seed ^ 0x0715_e5ed),
        }
    }

    /// The same replay, sampling part of each minibatch under hindsight targets.
    pub fn with_relabel(self, relabel: Relabel) -> Self {
        assert_eq!(self.input, 2 * self.goal_dim, "u is z ⧺ a target in z's space");
        Self { relabel: Some(relabel), ..self }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Adds every goal-step of a (checked) πS batch whose successor is known: all but those
    /// cut by a time limit, whose next column starts another episode. Returns how many.
    pub fn push(&mut self, setter: &Setter, batch: &SetterBatch) -> usize {
        let (k, m) = (self.goal_dim, self.input);
        let steps = &batch.steps;
        setter.input(batch.z, batch.parts, &mut self.cols);
        let u = self.cols.as_slice();
        let mut added = 0;
        for i in (0..steps.tb()).filter(|&i| steps.truncated[i] <= 0.5) {
            let at = self.next;
            let j = i + steps.b;
            self.u[at * m..(at + 1) * m].copy_from_slice(&u[i * m..(i + 1) * m]);
            self.next_u[at * m..(at + 1) * m].copy_from_slice(&u[j * m..(j + 1) * m]);
            for d in 0..k {
                self.a[at * k + d] = batch.goals[i * k + d] - batch.z[i * k + d];
            }
            self.z[at * k..(at + 1) * k].copy_from_slice(&batch.z[i * k..(i + 1) * k]);
            self.reached[at * k..(at + 1) * k].copy_from_slice(&batch.reached[i * k..(i + 1) * k]);
            self.r[at] = steps.rewards[i];
            self.not_done[at] = if steps.terminal[i] > 0.5 { 0.0 } else { 1.0 };
            self.next = (self.next + 1) % self.capacity;
            self.len = (self.len + 1).min(self.capacity);
            added += 1;
        }
        added
    }

    /// A minibatch of `n` goal-steps drawn uniformly with replacement, and the generator of
    /// its target-policy noise.
    pub fn sample(&mut self, n: usize) -> (Td3Batch<'_>, &mut Pcg64Mcg) {
        assert!(self.len > 0, "sampling an empty replay");
        let (k, m) = (self.goal_dim, self.input);
        let [u, a, r, next_u, not_done] = &mut self.batch;
        for v in [&mut *u, &mut *a, &mut *r, &mut *next_u, &mut *not_done] {
            v.clear();
        }
        for _ in 0..n {
            let i = self.rng.random_range(0..self.len);
            u.extend_from_slice(&self.u[i * m..(i + 1) * m]);
            a.extend_from_slice(&self.a[i * k..(i + 1) * k]);
            r.push(self.r[i]);
            next_u.extend_from_slice(&self.next_u[i * m..(i + 1) * m]);
            not_done.push(self.not_done[i]);
            let Some(rl) = self.relabel.filter(|rl| self.rng.random::<f32>() < rl.share) else {
                continue;
            };
            // Another goal-step's end as the target, in u and u' alike.
            let j = self.rng.random_range(0..self.len);
            let target = &self.reached[j * k..(j + 1) * k];
            let at = u.len() - m;
            for (d, &c) in target.iter().enumerate() {
                u[at + k + d] = c * rl.context_scale;
                next_u[at + k + d] = c * rl.context_scale;
            }
            *r.last_mut().expect("pushed above") =
                rl.reward(&self.z[i * k..(i + 1) * k], &self.reached[i * k..(i + 1) * k], target);
        }
        (Td3Batch { u, a, r, next_u, not_done }, &mut self.noise)
    }
}
