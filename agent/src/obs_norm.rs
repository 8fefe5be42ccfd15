//! Running normalisation of πR's observation (not in the thesis; what MuJoCo RL usually does,
//! e.g. Gymnasium's `NormalizeObservation`): each of the first `dim` input rows becomes
//! clip((x − μ)/√(σ² + ε), ±CLIP), with μ, σ² the running statistics of that row.
//!
//! The statistics are parameters the optimiser does not touch (a fixed tensor
//! `[μ (dim), σ² (dim), n (1)]`): the learner merges each batch into them, and they reach the
//! actors in the parameter snapshots and the evaluation in checkpoints with the weights they
//! belong to. Actors act with the statistics of the snapshot they act with; the learner trains
//! with its newest ones, a difference the policy-lag correction sees like any other.

use crate::params::{Layout, Slot};

/// Normalised inputs are clipped to ±this (Gymnasium's and OpenAI Baselines' VecNormalize: 10).
pub const CLIP: f32 = 10.0;
/// Added to σ² before the square root, so that a constant row does not divide by zero.
pub const EPSILON: f64 = 1e-8;
/// The count stops growing here, so that the statistics keep following the observations of a
/// changing policy: from then on each batch of n moves them by n/(MAX_COUNT + n).
pub const MAX_COUNT: f64 = 1e7;

/// Where the statistics live and how many input rows they cover.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObsNorm {
    pub dim: usize,
    pub slot: Slot,
}

impl ObsNorm {
    /// Adds the fixed statistics tensor `{name}.obs_norm` for `dim` rows.
    pub fn new(layout: &mut Layout, name: &str, dim: usize) -> Self {
        Self { dim, slot: layout.add_fixed(format!("{name}.obs_norm"), 2 * dim + 1, 1) }
    }

    /// No data yet: μ = 0, σ² = 1, n = 0 (the identity, up to ε).
    pub fn init(&self, p: &mut [f32]) {
        let s = &mut p[self.slot.range()];
        s[..self.dim].fill(0.0);
        s[self.dim..2 * self.dim].fill(1.0);
        s[2 * self.dim] = 0.0;
    }

    /// The running count n.
    pub fn count(&self, p: &[f32]) -> f32 {
        p[self.slot.range()][2 * self.dim]
    }

    /// Writes `inputs` (columns of `n_in` values) into `out` with the first `dim` rows of each
    /// column normalised; the other rows (the goal input) are copied as they are.
    pub fn apply(&self, p: &[f32], n_in: usize, inputs: &[f32], out: &mut Vec<f32>) {
        let s = &p[self.slot.range()];
        let (mean, var) = (&s[..self.dim], &s[self.dim..2 * self.dim]);
        out.clear();
        out.extend_from_slice(inputs);
        // Row by row, so that each row's 1/σ is computed once per call, not once per column.
        for (r, (&m, &v)) in mean.iter().zip(var).enumerate() {
            let inv = (1.0 / (v as f64 + EPSILON).sqrt()) as f32;
            for x in out[r..].iter_mut().step_by(n_in) {
                *x = ((*x - m) * inv).clamp(-CLIP, CLIP);
            }
        }
    }

    /// Merges the first `dim` rows of every column of `inputs` into the statistics (Chan et
    /// al.'s pairwise update, in f64).
    pub fn update(&self, p: &mut [f32], n_in: usize, inputs: &[f32]) {
        let cols = inputs.len() / n_in;
        if cols == 0 {
            return;
        }
        let d = self.dim;
        let s = &mut p[self.slot.range()];
        let n_old = s[2 * d] as f64;
        let n_new = cols as f64;
        let total = n_old + n_new;
        for r in 0..d {
            let (mut sum, mut sq) = (0.0f64, 0.0f64);
            for col in inputs.chunks_exact(n_in) {
                let x = col[r] as f64;
                sum += x;
                sq += x * x;
            }
            let mean_b = sum / n_new;
            let var_b = (sq / n_new - mean_b * mean_b).max(0.0);
            let (mean, var) = (s[r] as f64, s[d + r] as f64);
            let delta = mean_b - mean;
            s[r] = (mean + delta * n_new / total) as f32;
            s[d + r] = ((n_old * var + n_new * var_b + delta * delta * n_old * n_new / total) / total) as f32;
        }
        s[2 * d] = total.min(MAX_COUNT) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Columns of 3 values: two observation rows with their own mean and spread, one goal row.
    fn columns(n: usize, offset: usize) -> Vec<f32> {
        (0..n)
            .flat_map(|j| {
                let u = (((j + offset) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f32
                    / (1 << 24) as f32;
                [5.0 + 2.0 * u, -3.0 + 0.1 * u * u, 7.0]
            })
            .collect()
    }

    fn mean_var(xs: &[f32], n_in: usize, r: usize) -> (f64, f64) {
        let v: Vec<f64> = xs.chunks_exact(n_in).map(|c| c[r] as f64).collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (m, v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64)
    }

    #[test]
    fn batches_merge_into_the_statistics_of_all_of_them() {
        let mut layout = Layout::default();
        let n = ObsNorm::new(&mut layout, "r", 2);
        let mut p = vec![f32::NAN; layout.len];
        n.init(&mut p);
        let (a, b, c) = (columns(50, 0), columns(7, 50), columns(300, 57));
        for batch in [&a, &b, &c] {
            n.update(&mut p, 3, batch);
        }
        let all: Vec<f32> = [a, b, c].concat();
        for r in 0..2 {
            let (m, v) = mean_var(&all, 3, r);
            let s = &p[n.slot.range()];
            assert!((s[r] as f64 - m).abs() < 1e-5 * m.abs().max(1.0), "row {r}: mean {} vs {m}", s[r]);
            assert!((s[2 + r] as f64 - v).abs() < 1e-4 * v, "row {r}: variance {} vs {v}", s[2 + r]);
        }
        assert_eq!(n.count(&p), 357.0);
        // Normalised, the observation rows have mean 0 and variance 1; the goal row is untouched.
        let mut out = Vec::new();
        n.apply(&p, 3, &all, &mut out);
        for r in 0..2 {
            let (m, v) = mean_var(&out, 3, r);
            assert!(m.abs() < 1e-4 && (v - 1.0).abs() < 1e-3, "row {r}: mean {m}, variance {v}");
        }
        assert!(out.chunks_exact(3).all(|c| c[2] == 7.0));
    }

    #[test]
    fn outliers_are_clipped_and_the_count_stops_growing() {
        let mut layout = Layout::default();
        let n = ObsNorm::new(&mut layout, "r", 1);
        let mut p = vec![0.0; layout.len];
        n.init(&mut p);
        let mut out = Vec::new();
        n.apply(&p, 1, &[0.5], &mut out);
        assert!((out[0] - 0.5).abs() < 1e-6, "no data yet: the identity");
        n.update(&mut p, 1, &[1.0, -1.0]);
        n.apply(&p, 1, &[1e6, -1e6], &mut out);
        assert_eq!(out, [CLIP, -CLIP]);
        p[n.slot.range()][2] = MAX_COUNT as f32;
        n.update(&mut p, 1, &[3.0; 10]);
        assert_eq!(n.count(&p), MAX_COUNT as f32);
        let mean = p[n.slot.range()][0];
        assert!(mean > 0.0 && (mean as f64 - 3.0 * 10.0 / (MAX_COUNT + 10.0)).abs() < 1e-7);
    }
}
