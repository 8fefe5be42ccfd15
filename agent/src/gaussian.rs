//! Gaussian policy heads.
//!
//! [`Spherical`]: πR's head. A network output column of `d + 1` values [m; u] gives the mean
//! μ = tanh(m) and one variance for every dimension, v = v_max·σ(u) + v_floor (the floor keeps
//! log π finite when σ saturates). With S = Σ(a − μ)²:
//!
//! ```text
//! log π(a) = −S/(2v) − (d/2)·log(2πv)        H = (d/2)·(1 + log(2πv))
//! ∂log π/∂μ_k = (a_k − μ_k)/v   ∂log π/∂v = S/(2v²) − d/(2v)   ∂H/∂v = d/(2v)
//! ```
//!
//! [`log_prob_fixed`]: πS's Gaussian with a given (scheduled) variance.

use crate::activation::{sigmoid, sigmoid_grad_from_output, tanh, tanh_grad_from_output};
use rand::Rng;
use rand_distr::StandardNormal;

const LOG_2PI: f32 = 1.837_877_1;

/// Spherical Gaussian over `dim` actions, read from `dim + 1` network outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spherical {
    pub dim: usize,
    pub max_var: f32,
    pub var_floor: f32,
}

impl Spherical {
    pub fn new(dim: usize, max_var: f32) -> Self {
        Self { dim, max_var, var_floor: 1e-5 }
    }

    /// Network outputs needed per sample.
    pub fn outputs(&self) -> usize {
        self.dim + 1
    }

    /// Writes μ into `mean` and returns v, from one output column.
    #[inline]
    pub fn params(&self, out: &[f32], mean: &mut [f32]) -> f32 {
        for (m, &o) in mean.iter_mut().zip(&out[..self.dim]) {
            *m = tanh(o);
        }
        self.max_var * sigmoid(out[self.dim]) + self.var_floor
    }

    /// Samples an action (or takes the mean when `mean`) into `action`; returns log π.
    pub fn sample(&self, out: &[f32], action: &mut [f32], mean: bool, rng: &mut impl Rng) -> f32 {
        let var = self.params(out, action);
        if !mean {
            let std = var.sqrt();
            for a in action.iter_mut() {
                *a += std * rng.sample::<f32, _>(StandardNormal);
            }
        }
        self.log_prob(out, action)
    }

    /// log π(a) for one output column.
    #[inline]
    pub fn log_prob(&self, out: &[f32], a: &[f32]) -> f32 {
        let var = self.max_var * sigmoid(out[self.dim]) + self.var_floor;
        let s: f32 = out[..self.dim].iter().zip(a).map(|(&m, &ak)| (ak - tanh(m)).powi(2)).sum();
        -s / (2.0 * var) - 0.5 * self.dim as f32 * (LOG_2PI + var.ln())
    }

    /// Entropy for one output column.
    #[inline]
    pub fn entropy(&self, out: &[f32]) -> f32 {
        let var = self.max_var * sigmoid(out[self.dim]) + self.var_floor;
        0.5 * self.dim as f32 * (1.0 + LOG_2PI + var.ln())
    }

    /// For L = −w·log π(a) − β·H, writes dL/d(out) into `d_out` (one column).
    #[inline]
    pub fn backward(&self, out: &[f32], a: &[f32], w: f32, beta: f32, d_out: &mut [f32]) {
        let d = self.dim;
        let s_u = sigmoid(out[d]);
        let var = self.max_var * s_u + self.var_floor;
        let mut s = 0.0;
        for k in 0..d {
            let mu = tanh(out[k]);
            let diff = a[k] - mu;
            s += diff * diff;
            d_out[k] = -w * diff / var * tanh_grad_from_output(mu);
        }
        let dlogp_dv = s / (2.0 * var * var) - d as f32 / (2.0 * var);
        let dh_dv = d as f32 / (2.0 * var);
        d_out[d] = (-w * dlogp_dv - beta * dh_dv) * self.max_var * sigmoid_grad_from_output(s_u);
    }
}

/// log N(x; μ, var·I) for a fixed variance; dlog/dμ = (x − μ)/var.
#[inline]
pub fn log_prob_fixed(mean: &[f32], var: f32, x: &[f32]) -> f32 {
    let s: f32 = mean.iter().zip(x).map(|(m, v)| (v - m).powi(2)).sum();
    -s / (2.0 * var) - 0.5 * mean.len() as f32 * (LOG_2PI + var.ln())
}
