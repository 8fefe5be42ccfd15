//! Small helpers for column-major activations whose **columns are samples** (each sample
//! contiguous); sequences are time-major: column `t·B + b`. The products are in [`crate::gemm`].

use nalgebra::DMatrix;

/// `g += row sums` of the column-major `rows`-row block `d` (bias gradients).
#[inline]
pub fn add_row_sums(g: &mut [f32], d: &[f32], rows: usize) {
    for col in d.chunks_exact(rows) {
        for (gi, di) in g.iter_mut().zip(col) {
            *gi += di;
        }
    }
}

/// Adds `b` to every column of the column-major block `y`.
#[inline]
pub fn add_bias(y: &mut [f32], b: &[f32]) {
    for col in y.chunks_exact_mut(b.len()) {
        for (yi, bi) in col.iter_mut().zip(b) {
            *yi += bi;
        }
    }
}

/// Resizes a buffer only when its shape changes, so steady-state passes allocate nothing.
#[inline]
pub fn ensure(m: &mut DMatrix<f32>, rows: usize, cols: usize) {
    if m.shape() != (rows, cols) {
        *m = DMatrix::zeros(rows, cols);
    }
}
