//! Element-wise activations with their derivatives written in terms of the outputs, so the
//! backward pass needs only what the forward kept.
//!
//! They share one branch-free `exp` (Cephes' range reduction and degree-6 polynomial, about
//! 2 ulp), because libm's scalar `expf`/`expm1f`/`tanhf` were half of an LSTM update's time and
//! cannot be vectorised.

/// e^x for f32, accurate to a few ulp over the whole range (clamped to ±88, beyond which f32
/// overflows or flushes anyway).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const C1: f32 = 0.693_359_4;
    const C2: f32 = -2.121_944_4e-4;
    let x = x.clamp(-87.3, 88.0);
    let n = (x * LOG2E + 0.5).floor();
    let r = x - n * C1 - n * C2;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 1.666_666_5e-1;
    let p = p * r + 5e-1;
    let e = p * r * r + r + 1.0;
    // 2ⁿ built from n's bits without a float → int conversion, whose saturating `as` does not
    // vectorise: adding 1.5·2²³ puts the integer n in the low mantissa bits (NaN stays NaN-ish
    // garbage, never undefined behaviour).
    let t = n + 12_582_912.0;
    let biased = t.to_bits().wrapping_sub(0x4B40_0000).wrapping_add(127);
    e * f32::from_bits(biased << 23)
}

/// ELU(x) = x for x > 0, eˣ − 1 otherwise (α = 1).
#[inline]
pub fn elu(x: f32) -> f32 {
    if x > 0.0 { x } else { exp(x) - 1.0 }
}

/// dELU/dx given the output y: 1 for y > 0, y + 1 = eˣ otherwise.
#[inline]
pub fn elu_grad_from_output(y: f32) -> f32 {
    if y > 0.0 { 1.0 } else { y + 1.0 }
}

#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// tanh(x) = 1 − 2/(e^{2x} + 1).
#[inline]
pub fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

/// dσ/dx given the output s: s(1 − s).
#[inline]
pub fn sigmoid_grad_from_output(s: f32) -> f32 {
    s * (1.0 - s)
}

/// dtanh/dx given the output t: 1 − t².
#[inline]
pub fn tanh_grad_from_output(t: f32) -> f32 {
    1.0 - t * t
}

/// In place ELU over a slice.
#[inline]
pub fn elu_inplace(x: &mut [f32]) {
    for v in x {
        *v = elu(*v);
    }
}

/// `d ⊙= ELU'(from output y)` in place.
#[inline]
pub fn elu_backward(d: &mut [f32], y: &[f32]) {
    for (di, &yi) in d.iter_mut().zip(y) {
        *di *= elu_grad_from_output(yi);
    }
}

/// Softmax of one column, stable (max subtracted).
pub fn softmax(x: &[f32], out: &mut [f32]) {
    let m = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for (o, &v) in out.iter_mut().zip(x) {
        *o = exp(v - m);
        sum += *o;
    }
    for o in out.iter_mut() {
        *o /= sum;
    }
}

/// Backward of softmax: given p = softmax(x) and dL/dp, dL/dx = p ⊙ (dp − ⟨p, dp⟩).
pub fn softmax_backward(p: &[f32], dp: &[f32], dx: &mut [f32]) {
    let dot: f32 = p.iter().zip(dp).map(|(a, b)| a * b).sum();
    for ((o, &pi), &dpi) in dx.iter_mut().zip(p).zip(dp) {
        *o = pi * (dpi - dot);
    }
}
