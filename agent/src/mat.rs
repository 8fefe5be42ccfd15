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

/// `c = aᵀ·b + beta·c` for `a` the contiguous column-major block `a_data` with `a_rows` rows.
/// Few columns: nalgebra's dot products over a's contiguous columns; more: matrixmultiply on
/// a strided transposed view (nalgebra's own `gemm_tr` is unblocked and several times slower).
#[inline]
pub fn mm_tn(c: &mut DMatrixViewMut<f32>, a_data: &[f32], a_rows: usize, b: &DMatrixView<f32>, beta: f32) {
    // nalgebra only hands strided views to matrixmultiply when every dimension exceeds 5; its
    // fallback mis-indexes a row-strided view, so small products keep the dot-product form.
    if b.ncols() <= 5 || c.nrows() <= 5 || a_rows <= 5 {
        c.gemm_tr(1.0, &v(a_data, a_rows), b, beta);
    } else {
        c.gemm(1.0, &vt(a_data, a_rows), b, beta);
    }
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

/// `c = a·b + beta·c` for contiguous column-major blocks: `a` is `m × k`, `b` is `k × n`,
/// `c` is `m × n`. Batched inference steps and the recurrent product of an unroll have few
/// columns (n = batch ≤ 16), where a packing GEMM spends more time packing `a` than
/// multiplying; a register-blocked kernel (16 rows × 4 columns of accumulators) is used then.
#[inline]
pub fn gemm(c: &mut [f32], a: &[f32], m: usize, b: &[f32], beta: f32) {
    let k = a.len() / m;
    let n = b.len() / k.max(1);
    debug_assert_eq!(c.len(), m * n);
    if n <= 16 && m.is_multiple_of(MR) && k > 0 {
        let mut j = 0;
        while j < n {
            match n - j {
                1 => block::<1>(c, a, m, k, b, j, beta),
                2 => block::<2>(c, a, m, k, b, j, beta),
                3 => block::<3>(c, a, m, k, b, j, beta),
                _ => block::<4>(c, a, m, k, b, j, beta),
            }
            j += (n - j).min(4);
        }
    } else {
        mm(&mut vm(c, m), &v(a, m), &v(b, k), beta);
    }
}

const MR: usize = 16;

/// Columns j0..j0+NR of c: MR × NR accumulators that stay in registers over the k loop.
#[inline(always)]
fn block<const NR: usize>(c: &mut [f32], a: &[f32], m: usize, k: usize, b: &[f32], j0: usize, beta: f32) {
    for i0 in (0..m).step_by(MR) {
        let mut acc = [[0.0f32; MR]; NR];
        let bcols: [&[f32]; NR] = std::array::from_fn(|jj| &b[(j0 + jj) * k..][..k]);
        for kk in 0..k {
            let col: &[f32; MR] = a[kk * m + i0..][..MR].try_into().expect("MR rows");
            for (accj, bj) in acc.iter_mut().zip(&bcols) {
                let s = bj[kk];
                for ii in 0..MR {
                    accj[ii] = col[ii].mul_add(s, accj[ii]);
                }
            }
        }
        for (jj, accj) in acc.iter().enumerate() {
            let out = &mut c[(j0 + jj) * m + i0..][..MR];
            for ii in 0..MR {
                out[ii] = if beta == 0.0 { accj[ii] } else { beta * out[ii] + accj[ii] };
            }
        }
    }
}

/// `c = aᵀ·b + beta·c` for contiguous column-major blocks: `a` is `k × m` (so c is `m × n`),
/// `b` is `k × n`. Each entry is a dot product of two contiguous columns, summed in 8 lanes
/// so it vectorises (a single running sum would not).
#[inline]
pub fn gemm_tn(c: &mut [f32], a: &[f32], k: usize, b: &[f32], beta: f32) {
    let m = a.len() / k;
    let n = b.len() / k;
    if n > 16 {
        mm_tn(&mut vm(c, m), a, k, &v(b, k), beta);
        return;
    }
    for j in 0..n {
        let bj = &b[j * k..(j + 1) * k];
        for i in 0..m {
            let ai = &a[i * k..(i + 1) * k];
            let mut lanes = [0.0f32; 8];
            let (ac, bc) = (ai.chunks_exact(8), bj.chunks_exact(8));
            let (ar, br) = (ac.remainder(), bc.remainder());
            for (x, y) in ac.zip(bc) {
                for l in 0..8 {
                    lanes[l] = x[l].mul_add(y[l], lanes[l]);
                }
            }
            let mut s: f32 = lanes.iter().sum();
            s += ar.iter().zip(br).map(|(x, y)| x * y).sum::<f32>();
            let o = &mut c[j * m + i];
            *o = if beta == 0.0 { s } else { beta * *o + s };
        }
    }
}
