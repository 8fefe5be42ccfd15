//! The off-policy πS's replay: a ring of goal-steps, filled from πS batches and sampled
//! uniformly into minibatches ([`crate::td3::Td3Batch`]). It lives in the learner's memory only:
//! a resumed run starts it empty again.

use crate::setter::{Setter, SetterBatch};
use crate::td3::Td3Batch;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// Goal-steps as columns of u, a, r, u', not_done.
#[derive(Clone, Debug)]
pub struct Replay {
    input: usize,
    goal_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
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
        }
        (Td3Batch { u, a, r, next_u, not_done }, &mut self.noise)
    }
}
