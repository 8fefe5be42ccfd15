//! Categorical head over logits x (hard attention): p = softmax(x),
//! log p_k = x_k − logsumexp(x), H = −Σ p log p;
//! ∂log p_k/∂x = onehot(k) − p, ∂H/∂x_j = −p_j·(log p_j + H).

use crate::activation::softmax;
use rand::Rng;

/// Samples an index from probabilities `p` (or takes the arg-max when `arg_max`).
pub fn sample(p: &[f32], arg_max: bool, rng: &mut impl Rng) -> usize {
    if arg_max {
        return p.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).map(|(i, _)| i).unwrap_or(0);
    }
    let u: f32 = rng.random();
    let mut acc = 0.0;
    for (i, &pi) in p.iter().enumerate() {
        acc += pi;
        if u < acc {
            return i;
        }
    }
    p.len() - 1
}

/// Entropy of probabilities `p`.
pub fn entropy(p: &[f32]) -> f32 {
    -p.iter().filter(|&&pi| pi > 0.0).map(|&pi| pi * pi.ln()).sum::<f32>()
}

/// For L = −w·log p_k − β·H over logits `x`, writes p into `p` and dL/dx into `dx`;
/// returns (log p_k, H).
pub fn backward(x: &[f32], k: usize, w: f32, beta: f32, p: &mut [f32], dx: &mut [f32]) -> (f32, f32) {
    softmax(x, p);
    let h = entropy(p);
    for (j, (d, &pj)) in dx.iter_mut().zip(p.iter()).enumerate() {
        let onehot = if j == k { 1.0 } else { 0.0 };
        let dlogp = onehot - pj;
        let dh = -pj * (pj.max(1e-30).ln() + h);
        *d = -w * dlogp - beta * dh;
    }
    (p[k].max(1e-30).ln(), h)
}
