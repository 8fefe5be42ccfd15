//! Element-wise activations with their derivatives written in terms of the outputs, so the
//! backward pass needs only what the forward kept.

/// ELU(x) = x for x > 0, eˣ − 1 otherwise (α = 1).
#[inline]
pub fn elu(x: f32) -> f32 {
    if x > 0.0 { x } else { x.exp_m1() }
}

/// dELU/dx given the output y: 1 for y > 0, y + 1 = eˣ otherwise.
#[inline]
pub fn elu_grad_from_output(y: f32) -> f32 {
    if y > 0.0 { 1.0 } else { y + 1.0 }
}

#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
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
        *o = (v - m).exp();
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
