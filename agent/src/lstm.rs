//! LSTM layer (thesis eq. 3.12–3.14, PyTorch's gate order i, f, g, o):
//!
//! ```text
//! [a_i; a_f; a_g; a_o] = W·[x_t; h_{t−1}] + b        W: 4H × (I + H), b: 4H
//! i = σ(a_i)  f = σ(a_f)  g = tanh(a_g)  o = σ(a_o)
//! c_t = f ⊙ c_{t−1} + i ⊙ g        h_t = o ⊙ tanh(c_t)
//! ```
//!
//! W is stored as one matrix so an inference step is a single product with [x; h]; its first I
//! columns (W_x) and last H columns (W_h) are contiguous blocks, so a training unroll does W_x·X
//! for all T steps in one product and only W_h·h_{t−1} step by step.
//!
//! Sequences are time-major (column t·B + b). `keep[t·B + b]` is 0 where an episode starts at
//! step t (t ≥ 1), which zeroes the state flowing into that step; the state at t = 0 is given.
//!
//! Backward, per step, with dh the gradient reaching h_t and dc the one reaching c_t:
//! dc += dh·o·(1 − tanh²c); da_i = dc·g·i(1−i); da_f = dc·c_{t−1}·f(1−f);
//! da_g = dc·i·(1−g²); da_o = dh·tanh(c)·o(1−o); dc_{t−1} = dc·f; dh_{t−1} = W_hᵀ·da.

use crate::activation::{sigmoid, sigmoid_grad_from_output, tanh, tanh_grad_from_output};
use crate::gemm::{MatMut, MatRef, PackedA, gemm};
use crate::mat::{add_bias, add_row_sums, ensure};
use crate::params::{Layout, Slot, init_uniform};
use nalgebra::DMatrix;
use rand::Rng;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lstm {
    pub input: usize,
    pub hidden: usize,
    pub w: Slot,
    pub b: Slot,
}

/// What a training unroll keeps for its backward pass. Reused between calls.
#[derive(Clone, Debug, Default)]
pub struct LstmCache {
    batch: usize,
    /// Gate outputs i, f, g, o: 4H × TB.
    gates: DMatrix<f32>,
    /// Cell states c_t and tanh(c_t): H × TB.
    c: DMatrix<f32>,
    tanh_c: DMatrix<f32>,
    /// Hidden outputs h_t: H × TB.
    pub h: DMatrix<f32>,
    /// The (masked) states flowing into each step, h_{t−1} and c_{t−1}: H × TB.
    h_prev: DMatrix<f32>,
    c_prev: DMatrix<f32>,
    /// Gate pre-activation gradients: 4H × TB.
    dgates: DMatrix<f32>,
    dh_next: DMatrix<f32>,
    dc_next: DMatrix<f32>,
    /// W_h packed once per unroll for its T products, and W_hᵀ for the backward pass's.
    wh: PackedA,
    wh_t: PackedA,
}

/// Scratch buffers of an inference step.
#[derive(Clone, Debug, Default)]
pub struct StepScratch {
    xh: DMatrix<f32>,
    a: DMatrix<f32>,
}

crate::multiversion! {
/// Applies the gate non-linearities to pre-activations `a` (4H × N) in place (leaving i, f, g,
/// o) and advances c (H × N, holding c_{t−1}) and h in place; stores tanh(c_t) when asked.
/// Written as separate element-wise passes over contiguous runs so each one vectorises.
fn cell(hd: usize, a: &mut [f32], c: &mut [f32], h: &mut [f32], tanh_c: Option<&mut [f32]>) {
    for (j, col) in a.chunks_exact_mut(4 * hd).enumerate() {
        let (ifg, o) = col.split_at_mut(3 * hd);
        let (if_, g) = ifg.split_at_mut(2 * hd);
        if_.iter_mut().for_each(|v| *v = sigmoid(*v));
        g.iter_mut().for_each(|v| *v = tanh(*v));
        o.iter_mut().for_each(|v| *v = sigmoid(*v));
        let (i, f) = if_.split_at(hd);
        let cj = &mut c[j * hd..(j + 1) * hd];
        for u in 0..hd {
            cj[u] = f[u] * cj[u] + i[u] * g[u];
        }
        let hj = &mut h[j * hd..(j + 1) * hd];
        for u in 0..hd {
            hj[u] = tanh(cj[u]);
        }
    }
    if let Some(t) = tanh_c {
        t.copy_from_slice(h);
    }
    for (j, col) in a.chunks_exact(4 * hd).enumerate() {
        let o = &col[3 * hd..];
        for (hv, ov) in h[j * hd..(j + 1) * hd].iter_mut().zip(o) {
            *hv *= ov;
        }
    }
}
}

crate::multiversion! {
/// The gate pre-activation gradients of one step (see the module doc) for every column, and
/// dc carried to step t − 1 (before the keep mask).
fn gate_grads(
    hd: usize,
    gates: &[f32],
    tanh_c: &[f32],
    c_prev: &[f32],
    dh_in: &[f32],
    dh_next: &[f32],
    dc_next: &mut [f32],
    dgates: &mut [f32],
) {
    for (j, (gc, dg)) in gates.chunks_exact(4 * hd).zip(dgates.chunks_exact_mut(4 * hd)).enumerate() {
        let r = j * hd..(j + 1) * hd;
        let (tanh_c, c_prev) = (&tanh_c[r.clone()], &c_prev[r.clone()]);
        let (dh_in, dh_next) = (&dh_in[r.clone()], &dh_next[r.clone()]);
        let dc_next = &mut dc_next[r];
        let (gi, rest) = gc.split_at(hd);
        let (gf, rest) = rest.split_at(hd);
        let (gg, go) = rest.split_at(hd);
        let (di, rest) = dg.split_at_mut(hd);
        let (df, rest) = rest.split_at_mut(hd);
        let (dgg, dgo) = rest.split_at_mut(hd);
        for u in 0..hd {
            let (i, f, g, o) = (gi[u], gf[u], gg[u], go[u]);
            let tc = tanh_c[u];
            let dh_t = dh_in[u] + dh_next[u];
            let dc = dc_next[u] + dh_t * o * tanh_grad_from_output(tc);
            di[u] = dc * g * sigmoid_grad_from_output(i);
            df[u] = dc * c_prev[u] * sigmoid_grad_from_output(f);
            dgg[u] = dc * i * tanh_grad_from_output(g);
            dgo[u] = dh_t * tc * sigmoid_grad_from_output(o);
            dc_next[u] = dc * f;
        }
    }
}
}

impl Lstm {
    pub fn new(layout: &mut Layout, name: &str, input: usize, hidden: usize) -> Self {
        let w = layout.add(format!("{name}.weight"), 4 * hidden, input + hidden);
        let b = layout.add(format!("{name}.bias"), 4 * hidden, 1);
        Self { input, hidden, w, b }
    }

    /// PyTorch's default: every weight U(±1/√H); its two biases b_ih + b_hh are drawn as two
    /// such uniforms and summed, since only their sum matters.
    pub fn init(&self, p: &mut [f32], rng: &mut impl Rng) {
        init_uniform(p, self.w, self.hidden, rng);
        let k = 1.0 / (self.hidden as f32).sqrt();
        for v in &mut p[self.b.range()] {
            *v = rng.random_range(-k..k) + rng.random_range(-k..k);
        }
    }

    /// One inference step for N samples: x is I × N; (h, c) (H × N each) advance in place.
    pub fn step(&self, p: &[f32], x: &[f32], h: &mut [f32], c: &mut [f32], s: &mut StepScratch) {
        let (i, hd) = (self.input, self.hidden);
        let n = x.len() / i;
        ensure(&mut s.xh, i + hd, n);
        ensure(&mut s.a, 4 * hd, n);
        for (j, col) in s.xh.as_mut_slice().chunks_exact_mut(i + hd).enumerate() {
            col[..i].copy_from_slice(&x[j * i..(j + 1) * i]);
            col[i..].copy_from_slice(&h[j * hd..(j + 1) * hd]);
        }
        let w = MatRef::col_major(&p[self.w.range()], 4 * hd);
        gemm(
            MatMut::col_major(s.a.as_mut_slice(), 4 * hd),
            w,
            MatRef::col_major(s.xh.as_slice(), i + hd),
            0.0,
        );
        add_bias(s.a.as_mut_slice(), &p[self.b.range()]);
        cell(hd, s.a.as_mut_slice(), c, h, None);
    }

    /// Training unroll over T steps of B sequences: x is I × TB, `keep` has TB entries,
    /// (h0, c0) are H × B. Fills `cache`; the outputs h_t are `cache.h` (H × TB).
    pub fn forward(&self, p: &[f32], x: &[f32], keep: &[f32], h0: &[f32], c0: &[f32], cache: &mut LstmCache) {
        let hd = self.hidden;
        let b = h0.len() / hd;
        let tb = x.len() / self.input;
        debug_assert_eq!(keep.len(), tb);
        cache.batch = b;
        for m in [&mut cache.c, &mut cache.tanh_c, &mut cache.h, &mut cache.h_prev, &mut cache.c_prev] {
            ensure(m, hd, tb);
        }
        ensure(&mut cache.gates, 4 * hd, tb);
        let (wx, wh) = p[self.w.range()].split_at(4 * hd * self.input);
        // The input contribution of all T steps in one product.
        let gates = MatMut::col_major(cache.gates.as_mut_slice(), 4 * hd);
        gemm(gates, MatRef::col_major(wx, 4 * hd), MatRef::col_major(x, self.input), 0.0);
        cache.wh.pack(MatRef::col_major(wh, 4 * hd));
        add_bias(cache.gates.as_mut_slice(), &p[self.b.range()]);
        let blk = b * hd;
        for t in 0..tb / b {
            // ---- state flowing in: the given one at t = 0, else the previous output, masked
            let (hp, cp) = (
                &mut cache.h_prev.as_mut_slice()[t * blk..][..blk],
                &mut cache.c_prev.as_mut_slice()[t * blk..][..blk],
            );
            let (hs, cs) = if t == 0 {
                (h0, c0)
            } else {
                (&cache.h.as_slice()[(t - 1) * blk..][..blk], &cache.c.as_slice()[(t - 1) * blk..][..blk])
            };
            for j in 0..b {
                let k = keep[t * b + j];
                for u in j * hd..(j + 1) * hd {
                    hp[u] = k * hs[u];
                    cp[u] = k * cs[u];
                }
            }
            // ---- recurrent contribution, then the cell
            let gates_t = &mut cache.gates.as_mut_slice()[t * 4 * blk..][..4 * blk];
            cache.wh.gemm(gates_t, MatRef::col_major(&cache.h_prev.as_slice()[t * blk..][..blk], hd), 1.0);
            let c_t = &mut cache.c.as_mut_slice()[t * blk..][..blk];
            c_t.copy_from_slice(&cache.c_prev.as_slice()[t * blk..][..blk]);
            cell(
                hd,
                gates_t,
                c_t,
                &mut cache.h.as_mut_slice()[t * blk..][..blk],
                Some(&mut cache.tanh_c.as_mut_slice()[t * blk..][..blk]),
            );
        }
    }

    /// Backward through time of the unroll in `cache`. `dh` (H × TB) is dL/dh_t from above.
    /// Accumulates dW, db into `g`; writes dL/dx (I × TB) into `dx` when asked. The gradient
    /// of the state given at t = 0 is dropped (truncated BPTT).
    #[allow(clippy::too_many_arguments)] // the kernel's operands, each a different buffer
    pub fn backward(
        &self,
        p: &[f32],
        x: &[f32],
        keep: &[f32],
        dh: &[f32],
        cache: &mut LstmCache,
        g: &mut [f32],
        dx: Option<&mut [f32]>,
    ) {
        let hd = self.hidden;
        let b = cache.batch;
        let tb = x.len() / self.input;
        let blk = b * hd;
        ensure(&mut cache.dgates, 4 * hd, tb);
        ensure(&mut cache.dh_next, hd, b);
        ensure(&mut cache.dc_next, hd, b);
        cache.dh_next.fill(0.0);
        cache.dc_next.fill(0.0);
        let (wx, wh) = p[self.w.range()].split_at(4 * hd * self.input);
        cache.wh_t.pack(MatRef::col_major(wh, 4 * hd).t());
        for t in (0..tb / b).rev() {
            // ---- gate gradients of step t
            let gates = &cache.gates.as_slice()[t * 4 * blk..][..4 * blk];
            let tanh_c = &cache.tanh_c.as_slice()[t * blk..][..blk];
            let c_prev = &cache.c_prev.as_slice()[t * blk..][..blk];
            let dh_in = &dh[t * blk..][..blk];
            let dgates = &mut cache.dgates.as_mut_slice()[t * 4 * blk..][..4 * blk];
            let (dh_next, dc_next) = (cache.dh_next.as_slice(), cache.dc_next.as_mut_slice());
            gate_grads(hd, gates, tanh_c, c_prev, dh_in, dh_next, dc_next, dgates);
            // ---- state gradients carried to step t − 1, through the keep mask
            if t > 0 {
                let dg_t = &cache.dgates.as_slice()[t * 4 * blk..][..4 * blk];
                cache.wh_t.gemm(cache.dh_next.as_mut_slice(), MatRef::col_major(dg_t, 4 * hd), 0.0);
                let (dhn, dcn) = (cache.dh_next.as_mut_slice(), cache.dc_next.as_mut_slice());
                for j in 0..b {
                    let k = keep[t * b + j];
                    for u in j * hd..(j + 1) * hd {
                        dhn[u] *= k;
                        dcn[u] *= k;
                    }
                }
            }
        }
        // ---- weight gradients of all steps in two products
        let dg = MatRef::col_major(cache.dgates.as_slice(), 4 * hd);
        let (gwx, gwh) = g[self.w.range()].split_at_mut(4 * hd * self.input);
        gemm(MatMut::col_major(gwx, 4 * hd), dg, MatRef::col_major(x, self.input).t(), 1.0);
        gemm(MatMut::col_major(gwh, 4 * hd), dg, MatRef::col_major(cache.h_prev.as_slice(), hd).t(), 1.0);
        add_row_sums(&mut g[self.b.range()], cache.dgates.as_slice(), 4 * hd);
        if let Some(dx) = dx {
            gemm(MatMut::col_major(dx, self.input), MatRef::col_major(wx, 4 * hd).t(), dg, 0.0);
        }
    }
}
