//! The off-policy πS's replay: a ring of goal-steps, filled from πS batches and sampled
//! uniformly into minibatches ([`crate::td3::Td3Batch`]). Its [`ReplayState`] goes into the
//! learner's checkpoints, so a resumed run samples from the replay it stopped with.
//!
//! With [`Relabel`] (not in HIRO), part of each minibatch is replayed under hindsight targets
//! (Andrychowicz et al. 2017, their "random" strategy): the target in u and u' is replaced by a
//! position another stored goal-step reached, and the reward recomputed as HIRO's target task
//! defines it.
//!
//! With [`Achieved`] (not in HIRO), part of each minibatch is replayed with the offset the
//! goal-step achieved in place of the one πS set: HAC's hindsight actions (Levy et al. 2019),
//! and one of the candidates of HIRO's off-policy correction. As πR changes, a stored offset
//! says less about where the Ant went; the achieved one says it exactly.
//!
//! With [`Novelty`] (not in HIRO), every replayed goal-step's reward gains a count-based
//! exploration bonus for the place it ended in.

use crate::novelty::{Novelty, NoveltyState};
use crate::setter::{Setter, SetterBatch};
use crate::td3::{Td3, Td3Batch};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// Hindsight targets for a target task whose context is a target in the space of z's first
/// axes and whose per-step reward is −‖z − target‖ over those axes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relabel {
    /// The share of each minibatch replayed under another target.
    pub share: f32,
    /// The target's dimensions: z's first ones (all of z = x-y or x-y-z; 2 or 3 of a 15-d z).
    pub target_dim: usize,
    /// Env steps per goal-step (g_max, for goals that end by time alone).
    pub steps: usize,
    /// πS's reward scale (`agent.setter_reward_scale`).
    pub reward_scale: f32,
    /// The MLP πS's context scale: the target sits in u as target·context_scale.
    pub context_scale: f32,
}

impl Relabel {
    /// The goal-step's reward under `target`: −scale·Σₜ ‖zₜ − target‖ over its steps t = 1..n
    /// and the target's axes (z's first ones: `z` and `reached` may be longer), zₜ on the
    /// straight line from z (where it began) to `reached` (the actors record only a goal-step's
    /// ends; actor/tests/maze.rs measures the error on a real episode).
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

/// Hindsight offsets: a replayed goal-step's offset a = g − z becomes reached − z, clipped
/// per axis to f's bound (an offset f can set).
#[derive(Clone, Debug, PartialEq)]
pub struct Achieved {
    /// The share of each minibatch replayed with its achieved offset.
    pub share: f32,
    /// f's bound per axis of z.
    pub bounds: Vec<f32>,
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
    achieved: Option<Achieved>,
    novelty: Option<Novelty>,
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

/// What a replay holds, for a checkpoint: its filled columns (the oldest first) and both
/// generators, so a restored replay draws the minibatches the saved one would have.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayState {
    pub input: usize,
    pub goal_dim: usize,
    pub capacity: usize,
    pub len: usize,
    /// Where the next goal-step goes.
    pub next: usize,
    pub z: Vec<f32>,
    pub reached: Vec<f32>,
    pub u: Vec<f32>,
    pub a: Vec<f32>,
    pub r: Vec<f32>,
    pub next_u: Vec<f32>,
    pub not_done: Vec<f32>,
    pub rng: Pcg64Mcg,
    pub noise: Pcg64Mcg,
}

/// A [`ReplayState`] that does not fit the replay it is restored into.
#[derive(Debug, thiserror::Error)]
#[error("the saved replay {what} is {saved}, this agent's {expected}")]
pub struct ReplayMismatch {
    pub what: &'static str,
    pub saved: usize,
    pub expected: usize,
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
            achieved: None,
            novelty: None,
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

    /// The replay of `td3`'s goal-steps: its buffer, its hindsight offsets
    /// (`setter_td3.achieved_offsets`) and, when given, hindsight targets.
    pub fn for_td3(td3: &Td3, seed: u64, relabel: Option<Relabel>) -> Self {
        let r = Self::new(td3.input, td3.goal_dim, td3.cfg.buffer, seed);
        let r = match relabel {
            Some(rl) => r.with_relabel(rl),
            None => r,
        };
        let r = match td3.cfg.achieved_offsets {
            share if share > 0.0 => r.with_achieved(Achieved {
                share,
                bounds: (0..td3.goal_dim).map(|d| td3.axis_bound(d)).collect(),
            }),
            _ => r,
        };
        match td3.cfg.novelty {
            beta if beta > 0.0 => r.with_novelty(Novelty::new(beta, td3.cfg.novelty_cell)),
            _ => r,
        }
    }

    /// The same replay, sampling part of each minibatch under hindsight targets.
    pub fn with_relabel(self, relabel: Relabel) -> Self {
        assert!(
            relabel.target_dim <= self.goal_dim && self.input >= self.goal_dim + relabel.target_dim,
            "u is z ⧺ a target in the space of z's first axes ⧺ the rest"
        );
        Self { relabel: Some(relabel), ..self }
    }

    /// The same replay, sampling part of each minibatch with the offsets achieved.
    pub fn with_achieved(self, achieved: Achieved) -> Self {
        assert_eq!(achieved.bounds.len(), self.goal_dim, "a bound per axis of z");
        Self { achieved: Some(achieved), ..self }
    }

    /// The same replay, with a count-based bonus on each replayed goal-step's reward.
    pub fn with_novelty(self, novelty: Novelty) -> Self {
        Self { novelty: Some(novelty), ..self }
    }

    /// The bonus's counts (`None` without one).
    pub fn novelty(&self) -> Option<&Novelty> {
        self.novelty.as_ref()
    }

    /// Takes over saved counts; refuses counts where this replay has no bonus, and the reverse.
    pub fn restore_novelty(&mut self, s: Option<NoveltyState>) -> Result<(), String> {
        match (self.novelty.as_mut(), s) {
            (Some(nv), Some(s)) => nv.restore(s, self.goal_dim),
            (None, None) => Ok(()),
            (Some(_), None) => Err("it has no novelty counts, this agent has setter_td3.novelty".into()),
            (None, Some(_)) => Err("it has novelty counts, this agent has no setter_td3.novelty".into()),
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The filled part and the generators (the scratch and the relabellings are not state).
    pub fn state(&self) -> ReplayState {
        let (n, m, k) = (self.len, self.input, self.goal_dim);
        ReplayState {
            input: m,
            goal_dim: k,
            capacity: self.capacity,
            len: n,
            next: self.next,
            z: self.z[..n * k].to_vec(),
            reached: self.reached[..n * k].to_vec(),
            u: self.u[..n * m].to_vec(),
            a: self.a[..n * k].to_vec(),
            r: self.r[..n].to_vec(),
            next_u: self.next_u[..n * m].to_vec(),
            not_done: self.not_done[..n].to_vec(),
            rng: self.rng.clone(),
            noise: self.noise.clone(),
        }
    }

    /// Takes over a saved replay of the same shape.
    pub fn restore(&mut self, s: ReplayState) -> Result<(), ReplayMismatch> {
        let check = |what, saved, expected| match saved == expected {
            true => Ok(()),
            false => Err(ReplayMismatch { what, saved, expected }),
        };
        check("input length", s.input, self.input)?;
        check("goal dimension", s.goal_dim, self.goal_dim)?;
        check("capacity", s.capacity, self.capacity)?;
        let (n, m, k) = (s.len, s.input, s.goal_dim);
        if n > s.capacity || s.next >= s.capacity.max(1) {
            return Err(ReplayMismatch {
                what: "length (next slot) within its capacity",
                saved: n,
                expected: s.capacity,
            });
        }
        for (what, v, per) in [
            ("z", &s.z, k),
            ("reached", &s.reached, k),
            ("u", &s.u, m),
            ("a", &s.a, k),
            ("r", &s.r, 1),
            ("next_u", &s.next_u, m),
            ("not_done", &s.not_done, 1),
        ] {
            check(what, v.len(), n * per)?;
        }
        self.z[..n * k].copy_from_slice(&s.z);
        self.reached[..n * k].copy_from_slice(&s.reached);
        self.u[..n * m].copy_from_slice(&s.u);
        self.a[..n * k].copy_from_slice(&s.a);
        self.r[..n].copy_from_slice(&s.r);
        self.next_u[..n * m].copy_from_slice(&s.next_u);
        self.not_done[..n].copy_from_slice(&s.not_done);
        (self.len, self.next, self.rng, self.noise) = (n, s.next, s.rng, s.noise);
        Ok(())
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
            if let Some(nv) = self.novelty.as_mut() {
                nv.visit(&batch.reached[i * k..(i + 1) * k]);
            }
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
            if let Some(ach) = self.achieved.as_ref().filter(|h| self.rng.random::<f32>() < h.share) {
                let at = a.len() - k;
                for (d, &b) in ach.bounds.iter().enumerate() {
                    a[at + d] = (self.reached[i * k + d] - self.z[i * k + d]).clamp(-b, b);
                }
            }
            let reached = &self.reached[i * k..(i + 1) * k];
            if let Some(rl) = self.relabel.filter(|rl| self.rng.random::<f32>() < rl.share) {
                // Another goal-step's end as the target, in u and u' alike.
                let j = self.rng.random_range(0..self.len);
                let target = &self.reached[j * k..j * k + rl.target_dim];
                let at = u.len() - m;
                for (d, &c) in target.iter().enumerate() {
                    u[at + k + d] = c * rl.context_scale;
                    next_u[at + k + d] = c * rl.context_scale;
                }
                *r.last_mut().expect("pushed above") =
                    rl.reward(&self.z[i * k..(i + 1) * k], reached, target);
            }
            if let Some(nv) = self.novelty.as_mut() {
                *r.last_mut().expect("pushed above") += nv.bonus(reached);
            }
        }
        (Td3Batch { u, a, r, next_u, not_done }, &mut self.noise)
    }
}
