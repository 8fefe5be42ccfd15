//! Slow f64 references written like the formulas, and central finite differences on them.
#![allow(dead_code)]

use goalrl_agent::params::Slot;

/// W[r, c] of a column-major slot.
pub fn w(p: &[f64], s: Slot, r: usize, c: usize) -> f64 {
    p[s.offset + c * s.rows + r]
}

pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

pub fn elu(x: f64) -> f64 {
    if x > 0.0 { x } else { x.exp() - 1.0 }
}

/// y = W x + b for one sample.
pub fn linear(p: &[f64], l: &goalrl_agent::linear::Linear, x: &[f64]) -> Vec<f64> {
    (0..l.output)
        .map(|r| p[l.b.offset + r] + (0..l.input).map(|c| w(p, l.w, r, c) * x[c]).sum::<f64>())
        .collect()
}

/// One LSTM step for one sample: returns (h, c).
pub fn lstm_step(
    p: &[f64],
    l: &goalrl_agent::lstm::Lstm,
    x: &[f64],
    h: &[f64],
    c: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    let hd = l.hidden;
    let xh: Vec<f64> = x.iter().chain(h).copied().collect();
    let a: Vec<f64> = (0..4 * hd)
        .map(|r| p[l.b.offset + r] + (0..xh.len()).map(|k| w(p, l.w, r, k) * xh[k]).sum::<f64>())
        .collect();
    let mut hn = vec![0.0; hd];
    let mut cn = vec![0.0; hd];
    for u in 0..hd {
        let (i, f, g, o) = (sigmoid(a[u]), sigmoid(a[hd + u]), a[2 * hd + u].tanh(), sigmoid(a[3 * hd + u]));
        cn[u] = f * c[u] + i * g;
        hn[u] = o * cn[u].tanh();
    }
    (hn, cn)
}

/// A recurrent net over one sequence of T inputs from (h0, c0), with keep[t] masking the
/// state flowing into step t. Returns the T outputs.
pub fn recurrent(
    p: &[f64],
    net: &goalrl_agent::recurrent::RecurrentNet,
    xs: &[Vec<f64>],
    keep: &[f64],
    h0: &[f64],
    c0: &[f64],
) -> Vec<Vec<f64>> {
    let (mut h, mut c) = (h0.to_vec(), c0.to_vec());
    let mut ys = Vec::new();
    for (t, x) in xs.iter().enumerate() {
        h.iter_mut().for_each(|v| *v *= keep[t]);
        c.iter_mut().for_each(|v| *v *= keep[t]);
        let e: Vec<f64> = linear(p, &net.embed, x).into_iter().map(elu).collect();
        (h, c) = lstm_step(p, &net.lstm, &e, &h, &c);
        ys.push(linear(p, &net.head, &h));
    }
    ys
}

/// log π and entropy of the spherical Gaussian head for one output column.
pub fn spherical(out: &[f64], a: &[f64], max_var: f64, floor: f64) -> (f64, f64) {
    let d = a.len();
    let var = max_var * sigmoid(out[d]) + floor;
    let s: f64 = (0..d).map(|k| (a[k] - out[k].tanh()).powi(2)).sum();
    let l2pi = (2.0 * std::f64::consts::PI).ln();
    (-s / (2.0 * var) - 0.5 * d as f64 * (l2pi + var.ln()), 0.5 * d as f64 * (1.0 + l2pi + var.ln()))
}

/// Central differences of `f` at `p` for the given indices.
pub fn finite_diff(p: &[f64], idx: &[usize], h: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    let mut q = p.to_vec();
    idx.iter()
        .map(|&i| {
            q[i] = p[i] + h;
            let up = f(&q);
            q[i] = p[i] - h;
            let down = f(&q);
            q[i] = p[i];
            (up - down) / (2.0 * h)
        })
        .collect()
}

/// Asserts analytic (f32) and numeric (f64) gradients agree: |a − n| ≤ rel·max(|a|, |n|) + abs.
/// Also refuses a comparison where every gradient is zero, which could not fail.
pub fn assert_grads(what: &str, analytic: &[f32], numeric: &[f64], idx: &[usize], rel: f64, abs: f64) {
    let mut nonzero = 0;
    for (k, &i) in idx.iter().enumerate() {
        let (a, n) = (analytic[i] as f64, numeric[k]);
        nonzero += (n.abs() > 1e-6) as usize;
        assert!(
            (a - n).abs() <= rel * a.abs().max(n.abs()) + abs,
            "{what}: gradient of parameter {i}: analytic {a:e}, finite differences {n:e}"
        );
    }
    assert!(nonzero * 2 > idx.len(), "{what}: only {nonzero}/{} gradients are non-zero", idx.len());
}

/// A deterministic pseudo-random f32 in [−scale, scale).
pub fn noise(i: usize, scale: f32) -> f32 {
    let x = ((i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f32 / (1u64 << 24) as f32;
    (2.0 * x - 1.0) * scale
}
