//! Fully connected layer y = W·x + b. Shapes: W is `out × in`, x is `in × N`, y is `out × N`
//! (columns = samples, column-major slices).

use crate::gemm::{MatMut, MatRef, gemm};
use crate::mat::{add_bias, add_row_sums};
use crate::params::{Layout, Slot, init_uniform};
use rand::Rng;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Linear {
    pub input: usize,
    pub output: usize,
    pub w: Slot,
    pub b: Slot,
}

impl Linear {
    pub fn new(layout: &mut Layout, name: &str, input: usize, output: usize) -> Self {
        let w = layout.add(format!("{name}.weight"), output, input);
        let b = layout.add(format!("{name}.bias"), output, 1);
        Self { input, output, w, b }
    }

    /// PyTorch's default: U(±1/√in) for weight and bias.
    pub fn init(&self, p: &mut [f32], rng: &mut impl Rng) {
        init_uniform(p, self.w, self.input, rng);
        init_uniform(p, self.b, self.input, rng);
    }

    /// y = W·x + b, for x: in × N, y: out × N.
    #[inline]
    pub fn forward(&self, p: &[f32], x: &[f32], y: &mut [f32]) {
        let w = MatRef::col_major(&p[self.w.range()], self.output);
        gemm(MatMut::col_major(y, self.output), w, MatRef::col_major(x, self.input), 0.0);
        add_bias(y, &p[self.b.range()]);
    }

    /// Accumulates dW += dy·xᵀ and db += Σ dy into `g`; writes dx = Wᵀ·dy when asked.
    pub fn backward(&self, p: &[f32], x: &[f32], dy: &[f32], g: &mut [f32], dx: Option<&mut [f32]>) {
        let dy_m = MatRef::col_major(dy, self.output);
        let gw = MatMut::col_major(&mut g[self.w.range()], self.output);
        gemm(gw, dy_m, MatRef::col_major(x, self.input).t(), 1.0);
        add_row_sums(&mut g[self.b.range()], dy, self.output);
        if let Some(dx) = dx {
            let w = MatRef::col_major(&p[self.w.range()], self.output);
            gemm(MatMut::col_major(dx, self.input), w.t(), dy_m, 0.0);
        }
    }
}
