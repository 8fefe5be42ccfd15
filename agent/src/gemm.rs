//! Single-threaded f32 matrix products for the networks: C = A·B + β·C, with A, B and C given
//! by strides, so a transposed operand is only a different view.
//!
//! BLIS's scheme: A is packed into panels of MR rows and B into panels of NR columns (each
//! k-major, zero-padded), and a micro-kernel keeps an MR × NR block of C in registers over the k
//! loop. The kernel is picked once, at run time, from the CPU's features, so one binary runs
//! well on AVX-512 and on AVX2-only machines:
//!
//! | kernel     | needs              | MR × NR |
//! |------------|--------------------|---------|
//! | `avx512`   | AVX-512F           | 32 × 8  |
//! | `avx2`     | AVX2 + FMA         | 16 × 6  |
//! | `portable` | —                  | 8 × 4   |
//!
//! `GOALRL_GEMM_KERNEL=avx2` (or `portable`) forces a slower kernel, e.g. to measure an AVX2
//! machine's code path on an AVX-512 one; a kernel the CPU lacks is refused with a warning.
//!
//! Why not a crate: matrixmultiply (nalgebra's backend) packs A on every call, which costs as
//! much as the multiply in an LSTM unroll's skinny per-step products (512 × 128 · 128 × 16),
//! where the same W_h is used T times; [`PackedA`] packs it once per unroll. A right-edge block
//! narrower than NR runs a kernel of its own width, so batch-1 products do no padded work; one-
//! and two-row products against a column-major B (a critic's head) are plain dot products.

use std::cell::RefCell;
use std::sync::OnceLock;

/// A read-only strided matrix: element (i, j) is `data[i·rs + j·cs]`.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a> MatRef<'a> {
    /// The contiguous column-major `rows × (len/rows)` matrix in `data`.
    pub fn col_major(data: &'a [f32], rows: usize) -> Self {
        let cols = data.len().checked_div(rows).unwrap_or(0);
        Self { data, rows, cols, rs: 1, cs: rows }
    }
    /// The transpose, as a view.
    pub fn t(self) -> Self {
        Self { rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs, ..self }
    }
    #[inline(always)]
    fn at(&self, i: usize, j: usize) -> f32 {
        self.data[i * self.rs + j * self.cs]
    }
    fn check(&self, what: &str) {
        if self.rows > 0 && self.cols > 0 {
            let last = (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
            assert!(
                last < self.data.len(),
                "gemm: {what} ({}×{}) reaches past its slice",
                self.rows,
                self.cols
            );
        }
    }
}

/// A mutable strided matrix: element (i, j) is `data[i·rs + j·cs]`.
#[derive(Debug)]
pub struct MatMut<'a> {
    pub data: &'a mut [f32],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a> MatMut<'a> {
    /// The contiguous column-major `rows × (len/rows)` matrix in `data`.
    pub fn col_major(data: &'a mut [f32], rows: usize) -> Self {
        let cols = data.len().checked_div(rows).unwrap_or(0);
        Self { data, rows, cols, rs: 1, cs: rows }
    }
    fn t(self) -> Self {
        Self { rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs, data: self.data }
    }
}

/// `unsafe fn(kc, a, astep, b, brs, bcs, c, ldc, beta)`: C[0..MR, 0..W] (column stride ldc) =
/// A·B + β·C, reading C only when β ≠ 0. A holds MR contiguous rows per k, `astep` apart (MR in
/// a packed panel, the column stride for a column-major A read in place); B(k, j) is at
/// `b[k·brs + j·bcs]`. The function's own width W ≤ NR is fixed at compile time.
type MicroKernel = unsafe fn(usize, *const f32, usize, *const f32, usize, usize, *mut f32, usize, f32);

/// One micro-kernel family: its tile and one function per right-edge width 1..=NR.
#[derive(Debug)]
pub struct Kernel {
    pub name: &'static str,
    pub mr: usize,
    pub nr: usize,
    by_width: &'static [MicroKernel],
}

// Rows of C per k in a block, columns of B per packed block, and the k depth of a block:
// an A block (MC × KC) stays in L2, a B panel (KC × NR) in L1.
const MC: usize = 128;
const KC: usize = 256;
const NC: usize = 4096;

/// The kernel this process uses (chosen on first use).
pub fn kernel() -> &'static Kernel {
    static CHOSEN: OnceLock<&'static Kernel> = OnceLock::new();
    CHOSEN.get_or_init(|| {
        let available = available_kernels();
        match std::env::var("GOALRL_GEMM_KERNEL") {
            Ok(name) => match available.iter().find(|k| k.name == name) {
                Some(k) => k,
                None => {
                    let names: Vec<_> = available.iter().map(|k| k.name).collect();
                    tracing::warn!(
                        "GOALRL_GEMM_KERNEL={name:?} is not available on this CPU (available: {names:?}); using {}",
                        available[0].name
                    );
                    available[0]
                }
            },
            Err(_) => available[0],
        }
    })
}

/// Whether the element-wise loops should run their AVX-512 versions: where the GEMM kernel
/// is AVX-512 (so `GOALRL_GEMM_KERNEL` moves both together).
#[inline]
pub fn wide() -> bool {
    kernel().name == "avx512"
}

/// Defines `fn $name(args)` that runs `$body` compiled for AVX-512F where [`wide`] says so,
/// and for the build's baseline otherwise: the element-wise loops of the LSTM vectorise to
/// 16 lanes instead of 8 with no change to their source.
#[macro_export]
macro_rules! multiversion {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn body($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                fn wide($($arg: $ty),*) {
                    body($($arg),*)
                }
                if $crate::gemm::wide() {
                    // SAFETY: `wide()` is true only where the CPU has AVX-512F.
                    return unsafe { wide($($arg),*) };
                }
            }
            body($($arg),*)
        }
    };
}

/// Every kernel this CPU can run, fastest first.
pub fn available_kernels() -> Vec<&'static Kernel> {
    let mut v: Vec<&'static Kernel> = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            v.push(&x86::AVX512);
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            v.push(&x86::AVX2);
        }
    }
    v.push(&PORTABLE);
    v
}

/// C = A·B + β·C (β = 0: C is not read). Panics when the shapes disagree.
pub fn gemm(c: MatMut, a: MatRef, b: MatRef, beta: f32) {
    gemm_with(kernel(), c, a, b, beta);
}

/// [`gemm`] with a given kernel (tests and benchmarks run every available one).
pub fn gemm_with(kern: &Kernel, c: MatMut, a: MatRef, b: MatRef, beta: f32) {
    assert!(
        a.rows == c.rows && b.cols == c.cols && a.cols == b.rows,
        "gemm: C {}×{} ≠ A {}×{} · B {}×{}",
        c.rows,
        c.cols,
        a.rows,
        a.cols,
        b.rows,
        b.cols
    );
    a.check("A");
    b.check("B");
    let (m, n, k) = (c.rows, c.cols, a.cols);
    if m == 0 || n == 0 {
        return;
    }
    {
        let last = (m - 1) * c.rs + (n - 1) * c.cs;
        assert!(last < c.data.len(), "gemm: C ({m}×{n}) reaches past its slice");
    }
    if k == 0 {
        scale(c, beta);
        return;
    }
    // One or two rows times a column-major B (the critic's head, v = w·h): each entry is a
    // dot product of a row of A with a contiguous column of B, where the transposed product
    // below would pack all of B (the whole unroll's h) for one output per column. With more
    // rows the packed product wins again (7 rows: 53 against 90 µs).
    if m <= 2 && b.rs == 1 && k >= 16 {
        return few_rows(c, a, b, beta);
    }
    // A few rows and many columns (a head's output, dx of a narrow layer): Cᵀ = Bᵀ·Aᵀ puts the
    // long side under the kernel's MR rows instead of padding A's panels.
    if m < kern.mr / 2 && n > m {
        gemm_with(kern, c.t(), b.t(), a.t(), beta);
        return;
    }
    // A column-major A whose panels are whole is read in place: packing it would copy all of A
    // for every product, which in the narrow products of an inference step costs as much as the
    // multiply. Otherwise (transposed or ragged A) it is packed block by block.
    let in_place = a.rs == 1 && m.is_multiple_of(kern.mr) && n <= 24;
    BUFFERS.with(|bufs| {
        let bufs = &mut *bufs.borrow_mut();
        for jc in (0..n).step_by(NC) {
            let nc = NC.min(n - jc);
            for pc in (0..k).step_by(KC) {
                let kc = KC.min(k - pc);
                let beta = if pc == 0 { beta } else { 1.0 };
                // A row-major B (a transposed activation, in dW = dY·Xᵀ) is copied into panels:
                // read in place, a panel's k rows sit a power-of-two stride apart and fight
                // over a few L1 sets. A column-major B is read in place.
                let packed_b = b.cs == 1 && b.rs != 1;
                if packed_b {
                    pack(&mut bufs.b, kern.nr, &b, pc, kc, jc, nc);
                }
                for ic in (0..m).step_by(MC) {
                    let mc = MC.min(m - ic);
                    let src = if in_place {
                        ASource::InPlace { data: &a.data[ic + pc * a.cs..], cs: a.cs }
                    } else {
                        pack_a(&mut bufs.a, kern.mr, &a, ic, mc, pc, kc);
                        ASource::Packed(bufs.a.as_slice())
                    };
                    let blk = Block { kc, mc, nc, ic, jc };
                    let bsrc = if packed_b {
                        BSource { data: bufs.b.as_slice(), rs: kern.nr, cs: 1, packed: true }
                    } else {
                        BSource { data: &b.data[pc * b.rs + jc * b.cs..], rs: b.rs, cs: b.cs, packed: false }
                    };
                    macro_block(kern, src, bsrc, blk, &mut *c.data, c.rs, c.cs, beta);
                }
            }
        }
    });
}

/// C = A·B + β·C for an A of one or two rows and a column-major B, as dot products.
fn few_rows(c: MatMut, a: MatRef, b: MatRef, beta: f32) {
    let (m, n, k) = (c.rows, c.cols, a.cols);
    BUFFERS.with(|bufs| {
        let mut bufs = bufs.borrow_mut();
        let rows = bufs.a.resize(m * k);
        for (i, row) in rows.chunks_exact_mut(k).enumerate() {
            for (kk, r) in row.iter_mut().enumerate() {
                *r = a.at(i, kk);
            }
        }
        dots(rows, k, b.data, b.cs, n, c.data, c.rs, c.cs, beta);
    });
}

crate::multiversion! {
/// C(i, j) = rows[i]·B(:, j) + β·C(i, j) for A's rows stored contiguously (`rows`, m × k) and
/// B's n columns each contiguous, `bcs` apart. Four independent 16-lane partial sums per dot,
/// reduced once per entry.
fn dots(rows: &[f32], k: usize, b: &[f32], bcs: usize, n: usize, c: &mut [f32], rsc: usize, csc: usize, beta: f32) {
    let whole = k / 64 * 64;
    for j in 0..n {
        let col = &b[j * bcs..][..k];
        for (i, row) in rows.chunks_exact(k).enumerate() {
            let mut acc = [[0.0f32; 16]; 4];
            for (ra, cb) in row[..whole].chunks_exact(64).zip(col[..whole].chunks_exact(64)) {
                for (q, aq) in acc.iter_mut().enumerate() {
                    for l in 0..16 {
                        aq[l] += ra[16 * q + l] * cb[16 * q + l];
                    }
                }
            }
            // A tree, not a chain: the latency of one add per level.
            let mut s = [0.0f32; 16];
            for l in 0..16 {
                s[l] = (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]);
            }
            for half in [8, 4, 2, 1] {
                for l in 0..half {
                    s[l] += s[l + half];
                }
            }
            let mut dot = s[0];
            for (x, y) in row[whole..].iter().zip(&col[whole..]) {
                dot += x * y;
            }
            let x = &mut c[i * rsc + j * csc];
            *x = if beta == 0.0 { dot } else { dot + beta * *x };
        }
    }
}
}

/// A matrix packed once into the kernel's A panels, for products that reuse it (the LSTM's
/// W_h over the T steps of an unroll, forward and transposed in the backward pass).
#[derive(Clone, Debug, Default)]
pub struct PackedA {
    rows: usize,
    depth: usize,
    mr: usize,
    buf: Aligned,
}

impl PackedA {
    /// Packs `a` (all of its k, in one block) for the process's kernel.
    pub fn pack(&mut self, a: MatRef) {
        self.pack_for(kernel(), a);
    }

    pub fn pack_for(&mut self, kern: &Kernel, a: MatRef) {
        a.check("A");
        self.rows = a.rows;
        self.depth = a.cols;
        self.mr = kern.mr;
        pack_a(&mut self.buf, kern.mr, &a, 0, a.rows, 0, a.cols);
    }

    /// C = A·B + β·C with this A; C is contiguous column-major.
    pub fn gemm(&self, c: &mut [f32], b: MatRef, beta: f32) {
        self.gemm_with(kernel(), c, b, beta);
    }

    pub fn gemm_with(&self, kern: &Kernel, c: &mut [f32], b: MatRef, beta: f32) {
        assert_eq!(kern.mr, self.mr, "gemm: A was packed for another kernel");
        let (m, k, n) = (self.rows, self.depth, b.cols);
        assert_eq!(b.rows, k, "gemm: A is {m}×{k}, B has {} rows", b.rows);
        assert_eq!(c.len(), m * n, "gemm: C has {} values, A·B has {m}×{n}", c.len());
        b.check("B");
        if m == 0 || n == 0 {
            return;
        }
        if k == 0 {
            scale(MatMut::col_major(c, m), beta);
            return;
        }
        let blk = Block { kc: k, mc: m, nc: n, ic: 0, jc: 0 };
        let bsrc = BSource { data: b.data, rs: b.rs, cs: b.cs, packed: false };
        macro_block(kern, ASource::Packed(self.buf.as_slice()), bsrc, blk, c, 1, m, beta);
    }
}

/// C = β·C, C not read when β = 0 (BLAS semantics).
fn scale(c: MatMut, beta: f32) {
    for j in 0..c.cols {
        for i in 0..c.rows {
            let x = &mut c.data[i * c.rs + j * c.cs];
            *x = if beta == 0.0 { 0.0 } else { beta * *x };
        }
    }
}

/// Where the micro-kernel reads A from: packed panels, or a column-major A at its block's
/// first element (rows ic.., columns pc..), panels whole.
#[derive(Clone, Copy)]
enum ASource<'a> {
    Packed(&'a [f32]),
    InPlace { data: &'a [f32], cs: usize },
}

/// Where the micro-kernel reads B from: the block's first element and its strides, read in
/// place (a panel's W ≤ NR columns straight from the operand), or panels packed k-major
/// (`packed`: rs = NR, cs = 1, panel q at q·kc·NR).
#[derive(Clone, Copy)]
struct BSource<'a> {
    data: &'a [f32],
    rs: usize,
    cs: usize,
    packed: bool,
}

/// One block of the product: A rows ic..ic+mc, depth kc, C columns jc..jc+nc.
#[derive(Clone, Copy)]
struct Block {
    kc: usize,
    mc: usize,
    nc: usize,
    ic: usize,
    jc: usize,
}

/// Every tile of one A block (mc × kc) times one packed B block (kc × nc), into C at (ic, jc).
/// B panels outside, A panels inside, so a B panel stays in L1 over the A block.
#[allow(clippy::too_many_arguments)]
fn macro_block(
    kern: &Kernel,
    a: ASource,
    b: BSource,
    blk: Block,
    c: &mut [f32],
    rsc: usize,
    csc: usize,
    beta: f32,
) {
    let (mr, nr) = (kern.mr, kern.nr);
    let Block { kc, mc, nc, ic, jc } = blk;
    let mut tile = [0.0f32; 32 * 8];
    for j0 in (0..nc).step_by(nr) {
        let w = nr.min(nc - j0);
        let f = kern.by_width[w - 1];
        let start = if b.packed { j0 * kc } else { j0 * b.cs };
        let bp = &b.data[start..][..(kc - 1) * b.rs + (w - 1) * b.cs + 1];
        for (p, i0) in (0..mc).step_by(mr).enumerate() {
            let h = mr.min(mc - i0);
            let (ap, astep) = match a {
                ASource::Packed(buf) => (&buf[p * kc * mr..][..kc * mr], mr),
                ASource::InPlace { data, cs } => (&data[i0..][..(kc - 1) * cs + mr], cs),
            };
            let (ci, cj) = (ic + i0, jc + j0);
            if h == mr && rsc == 1 {
                // Whole rows in place: the last element written is (mr−1, w−1).
                let off = ci + cj * csc;
                let cs = &mut c[off..off + (w - 1) * csc + mr];
                // SAFETY: the kernel reads mr values at each of kc steps of astep inside `ap`,
                // B(k, j) for k < kc, j < w inside `bp`, and writes rows 0..mr of columns 0..w
                // at stride csc, all inside `cs`.
                unsafe { f(kc, ap.as_ptr(), astep, bp.as_ptr(), b.rs, b.cs, cs.as_mut_ptr(), csc, beta) };
            } else {
                // SAFETY: as above; the tile holds mr·w ≤ 32·8 values at column stride mr.
                unsafe { f(kc, ap.as_ptr(), astep, bp.as_ptr(), b.rs, b.cs, tile.as_mut_ptr(), mr, 0.0) };
                for jj in 0..w {
                    for ii in 0..h {
                        let x = &mut c[(ci + ii) * rsc + (cj + jj) * csc];
                        let t = tile[jj * mr + ii];
                        *x = if beta == 0.0 { t } else { t + beta * *x };
                    }
                }
            }
        }
    }
}

/// Packs A[ic.., pc..] (mc × kc) into ⌈mc/mr⌉ panels: element (i, k) of panel p at
/// `(p·kc + k)·mr + i`, rows past mc zero.
fn pack_a(buf: &mut Aligned, mr: usize, a: &MatRef, ic: usize, mc: usize, pc: usize, kc: usize) {
    pack(buf, mr, &a.t(), pc, kc, ic, mc);
}

/// Packs `src[p0..p0+kc, j0..j0+w]` into panels of `width` columns, k-major (A's panels are
/// this of its transpose, B's of itself). The panel width is a constant per kernel, so each
/// copy of `width` values compiles to a few vector moves.
fn pack(buf: &mut Aligned, width: usize, src: &MatRef, p0: usize, kc: usize, j0: usize, w: usize) {
    let dst = buf.resize(w.div_ceil(width) * kc * width);
    match width {
        32 => pack_panels::<32>(dst, src, p0, kc, j0, w),
        16 => pack_panels::<16>(dst, src, p0, kc, j0, w),
        8 => pack_panels::<8>(dst, src, p0, kc, j0, w),
        6 => pack_panels::<6>(dst, src, p0, kc, j0, w),
        4 => pack_panels::<4>(dst, src, p0, kc, j0, w),
        _ => unreachable!("no kernel has panels {width} wide"),
    }
}

fn pack_panels<const R: usize>(dst: &mut [f32], src: &MatRef, p0: usize, kc: usize, j0: usize, w: usize) {
    for (q, panel) in dst.chunks_exact_mut(kc * R).enumerate() {
        let jq = j0 + q * R;
        let width = R.min(w - q * R);
        if width < R {
            panel.fill(0.0);
        }
        if src.cs == 1 && width == R {
            // Each k's R values are contiguous in the source.
            for (kk, out) in panel.chunks_exact_mut(R).enumerate() {
                let from: &[f32; R] = src.data[(p0 + kk) * src.rs + jq..][..R].try_into().expect("R values");
                out.copy_from_slice(from);
            }
        } else if src.rs == 1 {
            // Each column is contiguous over k: read it, write it at stride R, 16 k at a
            // time so the 16 panel rows being written stay in L1 across the R columns (a
            // whole panel, 32 × 512 for W_hᵀ, does not fit).
            for (k0, rows) in panel.chunks_mut(16 * R).enumerate() {
                for jj in 0..width {
                    let col = &src.data[(jq + jj) * src.cs + p0 + 16 * k0..][..rows.len() / R];
                    for (out, &x) in rows.chunks_exact_mut(R).zip(col) {
                        out[jj] = x;
                    }
                }
            }
        } else {
            for (kk, out) in panel.chunks_exact_mut(R).enumerate() {
                for (jj, o) in out[..width].iter_mut().enumerate() {
                    *o = src.at(p0 + kk, jq + jj);
                }
            }
        }
    }
}

/// Pack buffers of one thread, reused between calls.
#[derive(Default)]
struct Buffers {
    a: Aligned,
    b: Aligned,
}

thread_local! {
    static BUFFERS: RefCell<Buffers> = RefCell::new(Buffers::default());
}

/// A growable f32 buffer aligned to 64 bytes (one cache line, one AVX-512 register).
#[derive(Clone, Debug, Default)]
struct Aligned {
    lines: Vec<Line>,
    len: usize,
}

#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
struct Line([f32; 16]);

impl Aligned {
    fn resize(&mut self, len: usize) -> &mut [f32] {
        let lines = len.div_ceil(16);
        if self.lines.len() < lines {
            self.lines.resize(lines, Line([0.0; 16]));
        }
        self.len = len;
        // SAFETY: `Line` is 16 f32 with no padding, and the lines hold ≥ len values.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<f32>(), len) }
    }
    fn as_slice(&self) -> &[f32] {
        // SAFETY: as in `resize`; len ≤ 16·lines.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<f32>(), self.len) }
    }
}

// ---- portable kernel: plain loops the compiler vectorises for whatever the target has

static PORTABLE: Kernel = Kernel {
    name: "portable",
    mr: 8,
    nr: 4,
    by_width: &[portable::<1>, portable::<2>, portable::<3>, portable::<4>],
};

/// SAFETY (all kernels): `a` holds kc·MR values, `b` kc·NR, and C rows 0..MR of columns 0..W at
/// column stride ldc are writable.
#[allow(clippy::too_many_arguments)]
unsafe fn portable<const W: usize>(
    kc: usize,
    a: *const f32,
    astep: usize,
    b: *const f32,
    brs: usize,
    bcs: usize,
    c: *mut f32,
    ldc: usize,
    beta: f32,
) {
    const MR: usize = 8;
    let mut acc = [[0.0f32; MR]; W];
    for kk in 0..kc {
        // SAFETY: see the function's contract.
        let ak = unsafe { &*a.add(kk * astep).cast::<[f32; MR]>() };
        for (j, accj) in acc.iter_mut().enumerate() {
            // SAFETY: see the function's contract.
            let s = unsafe { *b.add(kk * brs + j * bcs) };
            for i in 0..MR {
                accj[i] = ak[i].mul_add(s, accj[i]);
            }
        }
    }
    for (j, accj) in acc.iter().enumerate() {
        // SAFETY: column j < W of C.
        let col = unsafe { std::slice::from_raw_parts_mut(c.add(j * ldc), MR) };
        for i in 0..MR {
            col[i] = if beta == 0.0 { accj[i] } else { accj[i] + beta * col[i] };
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Kernel;
    use std::arch::x86_64::*;

    pub static AVX512: Kernel = Kernel {
        name: "avx512",
        mr: 32,
        nr: 8,
        by_width: &[
            avx512::<1>,
            avx512::<2>,
            avx512::<3>,
            avx512::<4>,
            avx512::<5>,
            avx512::<6>,
            avx512::<7>,
            avx512::<8>,
        ],
    };

    pub static AVX2: Kernel = Kernel {
        name: "avx2",
        mr: 16,
        nr: 6,
        by_width: &[avx2::<1>, avx2::<2>, avx2::<3>, avx2::<4>, avx2::<5>, avx2::<6>],
    };

    /// 32 rows (two zmm) × W columns of accumulators.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn avx512<const W: usize>(
        kc: usize,
        a: *const f32,
        astep: usize,
        b: *const f32,
        brs: usize,
        bcs: usize,
        c: *mut f32,
        ldc: usize,
        beta: f32,
    ) {
        let mut lo = [_mm512_setzero_ps(); W];
        let mut hi = [_mm512_setzero_ps(); W];
        let (mut a, mut b) = (a, b);
        // SAFETY: the kernel contract in the parent module.
        unsafe {
            for _ in 0..kc {
                let a0 = _mm512_loadu_ps(a);
                let a1 = _mm512_loadu_ps(a.add(16));
                for j in 0..W {
                    let s = _mm512_set1_ps(*b.add(j * bcs));
                    lo[j] = _mm512_fmadd_ps(a0, s, lo[j]);
                    hi[j] = _mm512_fmadd_ps(a1, s, hi[j]);
                }
                a = a.add(astep);
                b = b.add(brs);
            }
            let vb = _mm512_set1_ps(beta);
            for j in 0..W {
                let p = c.add(j * ldc);
                if beta == 0.0 {
                    _mm512_storeu_ps(p, lo[j]);
                    _mm512_storeu_ps(p.add(16), hi[j]);
                } else {
                    _mm512_storeu_ps(p, _mm512_fmadd_ps(vb, _mm512_loadu_ps(p), lo[j]));
                    _mm512_storeu_ps(p.add(16), _mm512_fmadd_ps(vb, _mm512_loadu_ps(p.add(16)), hi[j]));
                }
            }
        }
    }

    /// 16 rows (two ymm) × W columns of accumulators.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn avx2<const W: usize>(
        kc: usize,
        a: *const f32,
        astep: usize,
        b: *const f32,
        brs: usize,
        bcs: usize,
        c: *mut f32,
        ldc: usize,
        beta: f32,
    ) {
        let mut lo = [_mm256_setzero_ps(); W];
        let mut hi = [_mm256_setzero_ps(); W];
        let (mut a, mut b) = (a, b);
        // SAFETY: the kernel contract in the parent module.
        unsafe {
            for _ in 0..kc {
                let a0 = _mm256_loadu_ps(a);
                let a1 = _mm256_loadu_ps(a.add(8));
                for j in 0..W {
                    let s = _mm256_broadcast_ss(&*b.add(j * bcs));
                    lo[j] = _mm256_fmadd_ps(a0, s, lo[j]);
                    hi[j] = _mm256_fmadd_ps(a1, s, hi[j]);
                }
                a = a.add(astep);
                b = b.add(brs);
            }
            let vb = _mm256_set1_ps(beta);
            for j in 0..W {
                let p = c.add(j * ldc);
                if beta == 0.0 {
                    _mm256_storeu_ps(p, lo[j]);
                    _mm256_storeu_ps(p.add(8), hi[j]);
                } else {
                    _mm256_storeu_ps(p, _mm256_fmadd_ps(vb, _mm256_loadu_ps(p), lo[j]));
                    _mm256_storeu_ps(p.add(8), _mm256_fmadd_ps(vb, _mm256_loadu_ps(p.add(8)), hi[j]));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The product written like its definition, in f64.
    fn reference(a: &MatRef, b: &MatRef, c0: &[f32], c_rs: usize, c_cs: usize, beta: f32) -> Vec<f64> {
        let mut out: Vec<f64> = c0.iter().map(|&x| x as f64).collect();
        for i in 0..a.rows {
            for j in 0..b.cols {
                let s: f64 = (0..a.cols).map(|k| a.at(i, k) as f64 * b.at(k, j) as f64).sum();
                let o = &mut out[i * c_rs + j * c_cs];
                *o = s + if beta == 0.0 { 0.0 } else { beta as f64 * *o };
            }
        }
        out
    }

    fn values(n: usize, seed: usize) -> Vec<f32> {
        (0..n).map(|i| (((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.5) - 1.0).collect()
    }

    fn close(got: &[f32], want: &[f64], k: usize, what: &str) {
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            let tol = 1e-5 * (k as f64).sqrt() * 4.0 + 1e-6;
            assert!((g as f64 - w).abs() <= tol * (1.0 + w.abs()), "{what}: C[{i}] = {g}, want {w}");
        }
    }

    /// Every kernel on this CPU, every transposition, shapes that end mid-panel and mid-block
    /// (k past KC, m past MC), β of 0 (C not read: it holds NaN), 1 and 0.5.
    #[test]
    fn every_kernel_matches_the_definition() {
        let shapes = [
            (1, 1, 1),
            (7, 13, 5),
            (33, 9, 17),
            (64, 16, 128),
            (130, 21, 300),
            (5, 40, 3),
            (512, 16, 128),
            (1, 30, 70),
            (2, 9, 130),
        ];
        for kern in available_kernels() {
            for &(m, n, k) in &shapes {
                for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
                    for beta in [0.0, 1.0, 0.5] {
                        let ad = values(m * k, 1);
                        let bd = values(k * n, 2);
                        let a = if ta { MatRef::col_major(&ad, k).t() } else { MatRef::col_major(&ad, m) };
                        let b = if tb { MatRef::col_major(&bd, n).t() } else { MatRef::col_major(&bd, k) };
                        let c0 = if beta == 0.0 { vec![f32::NAN; m * n] } else { values(m * n, 3) };
                        let want = reference(&a, &b, &c0, 1, m, beta);
                        let mut c = c0.clone();
                        gemm_with(kern, MatMut::col_major(&mut c, m), a, b, beta);
                        close(&c, &want, k, &format!("{} {m}×{n}×{k} ta={ta} tb={tb} β={beta}", kern.name));
                    }
                }
            }
        }
    }

    #[test]
    fn packed_a_matches_the_definition() {
        for kern in available_kernels() {
            for &(m, n, k) in &[(512, 16, 128), (128, 16, 512), (64, 1, 64), (40, 7, 9)] {
                let ad = values(m * k, 4);
                let bd = values(k * n, 5);
                let c0 = values(m * n, 6);
                // The backward pass packs a transpose: check that view too.
                let at = values(m * k, 7);
                for a in [MatRef::col_major(&ad, m), MatRef::col_major(&at, k).t()] {
                    let mut packed = PackedA::default();
                    packed.pack_for(kern, a);
                    let b = MatRef::col_major(&bd, k);
                    for beta in [0.0, 1.0] {
                        let want = reference(&a, &b, &c0, 1, m, beta);
                        let mut c = c0.clone();
                        packed.gemm_with(kern, &mut c, b, beta);
                        close(&c, &want, k, &format!("packed {} {m}×{n}×{k} β={beta}", kern.name));
                    }
                }
            }
        }
    }

    #[test]
    fn a_wrong_kernel_result_is_caught() {
        // The comparison above must be able to fail: perturb one entry.
        let (m, n, k) = (33, 9, 17);
        let (ad, bd) = (values(m * k, 1), values(k * n, 2));
        let (a, b) = (MatRef::col_major(&ad, m), MatRef::col_major(&bd, k));
        let want = reference(&a, &b, &vec![0.0; m * n], 1, m, 0.0);
        let mut c = vec![0.0; m * n];
        gemm(MatMut::col_major(&mut c, m), a, b, 0.0);
        c[m * n - 1] += 1e-3;
        let caught = std::panic::catch_unwind(|| close(&c, &want, k, "perturbed")).is_err();
        assert!(caught);
    }

    #[test]
    #[should_panic(expected = "gemm: C 3×3")]
    fn mismatched_shapes_are_refused() {
        let (a, b) = (vec![0.0; 6], vec![0.0; 6]);
        let mut c = vec![0.0; 9];
        gemm(MatMut::col_major(&mut c, 3), MatRef::col_major(&a, 3), MatRef::col_major(&b, 3), 0.0);
    }
}
