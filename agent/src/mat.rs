//! Small helpers over nalgebra: views of column-major slices, products with transposed
//! operands without copies, and reusable buffers. Activations are column-major slices whose
//! **columns are samples** (each sample contiguous); sequences are time-major: column `t·B + b`.

use nalgebra::{DMatrix, DMatrixView, DMatrixViewMut, Dyn, Matrix, Storage};

/// A column-major `rows × (len/rows)` view of a slice.
#[inline]
pub fn v(data: &[f32], rows: usize) -> DMatrixView<'_, f32> {
    DMatrixView::from_slice(data, rows, data.len() / rows.max(1))
}

/// The mutable counterpart of [`v`].
#[inline]
pub fn vm(data: &mut [f32], rows: usize) -> DMatrixViewMut<'_, f32> {
    let cols = data.len() / rows.max(1);
    DMatrixViewMut::from_slice(data, rows, cols)
}

/// The transpose of the column-major `rows × cols` block in `data`, as a strided view.
#[inline]
pub fn vt(data: &[f32], rows: usize) -> DMatrixView<'_, f32, Dyn, Dyn> {
    let cols = data.len() / rows.max(1);
    DMatrixView::from_slice_with_strides(data, cols, rows, rows, 1)
}

/// `c = a·b + beta·c` (nalgebra dispatches to matrixmultiply's sgemm above tiny sizes).
#[inline]
pub fn mm<SA, SB>(
    c: &mut DMatrixViewMut<f32>,
    a: &Matrix<f32, Dyn, Dyn, SA>,
    b: &Matrix<f32, Dyn, Dyn, SB>,
    beta: f32,
) where
    SA: Storage<f32, Dyn, Dyn>,
    SB: Storage<f32, Dyn, Dyn>,
{
    c.gemm(1.0, a, b, beta);
}

/// `c = aᵀ·b + beta·c`.
#[inline]
pub fn mm_tn<SA, SB>(
    c: &mut DMatrixViewMut<f32>,
    a: &Matrix<f32, Dyn, Dyn, SA>,
    b: &Matrix<f32, Dyn, Dyn, SB>,
    beta: f32,
) where
    SA: Storage<f32, Dyn, Dyn>,
    SB: Storage<f32, Dyn, Dyn>,
{
    c.gemm_tr(1.0, a, b, beta);
}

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
