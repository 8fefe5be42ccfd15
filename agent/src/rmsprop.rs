//! The optimiser of the A3C paper (Mnih et al. 2016, "shared RMSprop"): one set of statistics
//! for all workers, kept centrally by the learner.
//!
//! ```text
//! g ← α·g + (1 − α)·Δθ²        θ ← θ − η·Δθ / √(g + ε)
//! ```
//! and global gradient-norm clipping applied before it.

use serde::{Deserialize, Serialize};

/// RMSprop settings; defaults α = 0.99, ε = 1e-5 (the better of 0.1 and 1e-5 on the
/// goal-reaching learning test in `tests/learning.rs`: mean reward 0.71 vs 0.48 after 250
/// updates at η = 3e-4), η = 3e-4 (table 5.1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RmsPropConfig {
    pub learning_rate: f32,
    pub decay: f32,
    pub epsilon: f32,
}

impl Default for RmsPropConfig {
    fn default() -> Self {
        Self { learning_rate: 3e-4, decay: 0.99, epsilon: 1e-5 }
    }
}

/// RMSprop state: the running mean of squared gradients.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RmsProp {
    pub config: RmsPropConfig,
    pub square_avg: Vec<f32>,
    pub steps: u64,
}

impl RmsProp {
    pub fn new(config: RmsPropConfig, len: usize) -> Self {
        Self { config, square_avg: vec![0.0; len], steps: 0 }
    }

    /// One update of `params` with gradient `grad` (already clipped).
    pub fn step(&mut self, params: &mut [f32], grad: &[f32]) {
        self.step_scaled(params, grad, 1.0);
    }

    /// One update at `lr_scale` × the learning rate (a schedule's point).
    pub fn step_scaled(&mut self, params: &mut [f32], grad: &[f32], lr_scale: f32) {
        self.step_range(params, grad, lr_scale, 0..params.len());
    }

    /// The same over the entries in `range` alone, whose statistics the others' zero
    /// gradients then leave as they were (the off-policy πS's many steps per πR update).
    pub fn step_range(
        &mut self,
        params: &mut [f32],
        grad: &[f32],
        lr_scale: f32,
        range: std::ops::Range<usize>,
    ) {
        let RmsPropConfig { learning_rate, decay, epsilon } = self.config;
        let learning_rate = learning_rate * lr_scale;
        let (p, g, s) = (&mut params[range.clone()], &grad[range.clone()], &mut self.square_avg[range]);
        for ((p, &g), s) in p.iter_mut().zip(g).zip(s) {
            *s = decay * *s + (1.0 - decay) * g * g;
            *p -= learning_rate * g / (*s + epsilon).sqrt();
        }
        self.steps += 1;
    }
}

/// A gradient that cannot be applied.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("gradient of {name} is not finite at index {index}")]
pub struct NonFiniteGradient {
    pub name: String,
    pub index: usize,
}

/// Scales `grad` so its global L2 norm is at most `max_norm`; returns the norm before.
/// A non-finite gradient is refused (naming the tensor) and left as it was.
pub fn clip_global_norm(
    grad: &mut [f32],
    max_norm: f32,
    layout: &crate::params::Layout,
) -> Result<f32, NonFiniteGradient> {
    let all = 0..grad.len();
    clip_norm_in(grad, all, max_norm, layout)
}

/// [`clip_global_norm`] over `grad[range]` alone, for a step whose gradient is zero elsewhere
/// (the off-policy πS's: its block is a small part of the parameters, and this runs per step).
pub fn clip_norm_in(
    grad: &mut [f32],
    range: std::ops::Range<usize>,
    max_norm: f32,
    layout: &crate::params::Layout,
) -> Result<f32, NonFiniteGradient> {
    let start = range.start;
    let grad = &mut grad[range];
    let norm = sum_of_squares(grad).sqrt() as f32;
    if !norm.is_finite() {
        let index = start + grad.iter().position(|g| !g.is_finite()).unwrap_or(0);
        let entry = layout.entries.iter().find(|e| e.slot.range().contains(&index));
        let (name, offset) = entry.map_or(("?".to_string(), 0), |e| (e.name.clone(), e.slot.offset));
        return Err(NonFiniteGradient { name, index: index - offset });
    }
    if norm > max_norm {
        let scale = max_norm / norm;
        grad.iter_mut().for_each(|g| *g *= scale);
    }
    Ok(norm)
}

/// Σ g² in f64, in eight independent lanes: one running sum is a chain of dependent adds the
/// compiler may not reorder, and over the whole parameter vector it was a third of a TD3 step.
fn sum_of_squares(g: &[f32]) -> f64 {
    let mut lanes = [0.0f64; 8];
    let chunks = g.chunks_exact(8);
    let tail = chunks.remainder().iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>();
    for c in chunks {
        for (l, &x) in lanes.iter_mut().zip(c) {
            *l += (x as f64) * (x as f64);
        }
    }
    lanes.iter().sum::<f64>() + tail
}
