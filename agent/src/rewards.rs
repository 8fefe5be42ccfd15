//! The two levels' rewards as plain functions.

/// Euclidean distance between two goal-space points.
#[inline]
pub fn distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}

/// πR's intrinsic reward (thesis eq. 5.1), scaled:
/// scale·(α·(d(z_t, g) − d(z_{t+1}, g)) + c_t), with α = 1/dt and c_t the control-based terms
/// of the environment's reward.
#[inline]
pub fn intrinsic(z_t: &[f32], z_next: &[f32], goal: &[f32], alpha: f32, control: f32, scale: f32) -> f32 {
    scale * (alpha * (distance(z_t, goal) - distance(z_next, goal)) + control)
}

/// πS's reward for one goal-step (thesis eq. 4.1): the extrinsic rewards collected while the
/// goal was active, summed, scaled.
#[inline]
pub fn setter(extrinsic: &[f32], scale: f32) -> f32 {
    scale * extrinsic.iter().sum::<f32>()
}
