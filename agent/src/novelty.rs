//! A count-based exploration bonus for the off-policy πS (not in HIRO or the thesis; Strehl &
//! Littman 2008, Tang et al. 2017's #Exploration): z's space cut into cubes of side `cell`, a
//! count of the goal-steps that ended in each, and β/√n added to a replayed goal-step's reward,
//! n the count of the cube it ended in, at the time it is replayed.
//!
//! On a −distance reward πS settles where the straight line to the target stops (AntPush: the
//! block pushed into the target's corridor; AntFall: in the chasm beside the block). The places
//! beyond, reached only by the detour, keep the full bonus until they are reached; the ones
//! visited all the time lose theirs. Only a place reached at least once brings its bonus to the
//! critics (docs/RESULTS.md, seventeenth session: on AntPush the block's face was the frontier).
//!
//! The counts come from the Ant's own z (its position in the observation), so the bonus uses
//! only what the protocol gives. They go into checkpoints with the replay.

use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// The counts per cube and the bonus they give.
#[derive(Clone, Debug, PartialEq)]
pub struct Novelty {
    /// β: the bonus of a cube visited once, in πS's (scaled) reward units.
    pub beta: f32,
    /// The side of a cube, in z's units.
    pub cell: f32,
    counts: HashMap<Vec<i32>, u32>,
    key: Vec<i32>,
}

/// What [`Novelty`] holds, for a checkpoint: each visited cube and its count, in key order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoveltyState {
    pub counts: Vec<(Vec<i32>, u32)>,
}

impl Novelty {
    pub fn new(beta: f32, cell: f32) -> Self {
        assert!(beta > 0.0 && cell > 0.0, "a bonus and a cube of positive size");
        Self { beta, cell, counts: HashMap::new(), key: Vec::new() }
    }

    /// The cube of `z` into `self.key`.
    fn cube(&mut self, z: &[f32]) {
        self.key.clear();
        self.key.extend(z.iter().map(|&v| (v / self.cell).floor() as i32));
    }

    /// A goal-step ended at `z`.
    pub fn visit(&mut self, z: &[f32]) {
        self.cube(z);
        match self.counts.get_mut(self.key.as_slice()) {
            Some(n) => *n += 1,
            None => {
                self.counts.insert(self.key.clone(), 1);
            }
        }
    }

    /// β/√n for the cube of `z` (β for one never visited).
    pub fn bonus(&mut self, z: &[f32]) -> f32 {
        self.cube(z);
        let n = self.counts.get(self.key.as_slice()).copied().unwrap_or(0);
        self.beta / (n.max(1) as f32).sqrt()
    }

    /// Cubes visited so far.
    pub fn cubes(&self) -> usize {
        self.counts.len()
    }

    pub fn state(&self) -> NoveltyState {
        let mut counts: Vec<_> = self.counts.iter().map(|(k, &n)| (k.clone(), n)).collect();
        counts.sort_unstable();
        NoveltyState { counts }
    }

    /// Takes over saved counts of cubes in `dim` dimensions.
    pub fn restore(&mut self, s: NoveltyState, dim: usize) -> Result<(), String> {
        if let Some((k, _)) = s.counts.iter().find(|(k, _)| k.len() != dim) {
            return Err(format!("a saved novelty cube has {} coordinates, z has {dim}", k.len()));
        }
        self.counts = s.counts.into_iter().collect();
        Ok(())
    }
}
