//! Block Gram–Schmidt against a tall basis in the M inner product: `D = Vᵀ M W` and
//! `W ← W − V D`, for a basis `V` of n × m (m up to a few hundred) and a block `W` held by rows
//! ([`RowBlock`]) — the reorthogonalization step of the block Lanczos iteration — and the
//! block's own Gram matrix and small products for its normalization.
//!
//! Both products stream the whole basis once (at 556k vertices and m = 200, 890 MB per pass)
//! and do little arithmetic per element, so they are bound by memory bandwidth. The block stays
//! in interleaved form (row `i` holds `W[i, 0..8]`, one cache line) for the whole Lanczos step;
//! the kernels go through the basis in row panels of [`PANEL`] rows and apply four basis
//! columns per sweep of the panel, so each basis element is loaded once and costs two 4-wide
//! fused multiply-adds. Wider blocks are chunks of eight columns.
//!
//! **Determinism.** The rows are split into [`PARTS`] fixed ranges whatever the number of
//! threads; each range's partial `Vᵀ M W` is summed in range order, so the result is the same
//! on any machine with the same instruction set (AVX2 + FMA, or the plain fallback).

use std::mem::MaybeUninit;

use faer::{Mat, MatMut, MatRef};

/// Rows of the basis per panel: the panel of the block (`PANEL × 8` f64, 32 KB) stays in L1
/// (48 KB on the build machine); each basis column is read in runs of 4 KB, one page (measured
/// at 556k × 184: 17.5 GB/s against 14 GB/s with 256 rows).
const PANEL: usize = 512;
/// Fixed row ranges for the partial sums.
const PARTS: usize = 8;
/// Columns of the block handled at once.
pub const WIDTH: usize = 8;
type Row = [f64; WIDTH];

/// A tall block `W` (n × b) held by rows, in chunks of [`WIDTH`] columns: row `i` of chunk `a`
/// is `W[i, 8a .. 8a + 8]`, padded with zeros past column b (one cache line). The Lanczos
/// iteration keeps its block in this form from the solve to the pass that forms the next block
/// ([`Self::times_into`]), so the projections stream the basis against it in place, with no
/// transposition per call (at 556k vertices, packing a column-major block for each projection
/// cost 20 ms a call, 1.3 s of the eigensolve).
#[derive(Clone)]
pub struct RowBlock {
    chunks: Vec<Vec<Row>>,
    n: usize,
    cols: usize,
    /// `WᵀMW`, summed during the last projection's update pass (blocks of one chunk), so the
    /// normalization that follows needs no pass of its own; None once the rows change otherwise.
    gram: Option<Mat<f64>>,
}

impl RowBlock {
    /// The column-major `w`, by rows.
    pub fn from_cols(w: MatRef<'_, f64>) -> RowBlock {
        let (n, b) = (w.nrows(), w.ncols());
        let parts = split(n);
        let chunks = (0..b.div_ceil(WIDTH))
            .map(|a| {
                let mut rows = vec![[0.0; WIDTH]; n];
                let cols: Vec<&[f64]> = (WIDTH * a..b.min(WIDTH * (a + 1)))
                    .map(|q| {
                        w.col(q)
                            .try_as_col_major()
                            .expect("contiguous column")
                            .as_slice()
                    })
                    .collect();
                let mut parts_rows = split_rows(&mut rows, &parts);
                run_parts(&parts, &mut parts_rows, threads_for(n), |range, out| {
                    for (q, col) in cols.iter().enumerate() {
                        for (r, &x) in out.iter_mut().zip(&col[range.clone()]) {
                            r[q] = x;
                        }
                    }
                });
                rows
            })
            .collect();
        RowBlock {
            chunks,
            n,
            cols: b,
            gram: None,
        }
    }

    /// n × `cols` zeros.
    pub fn zeros(n: usize, cols: usize) -> RowBlock {
        RowBlock {
            chunks: vec![vec![[0.0; WIDTH]; n]; cols.div_ceil(WIDTH)],
            n,
            cols,
            gram: None,
        }
    }

    pub fn nrows(&self) -> usize {
        self.n
    }

    pub fn ncols(&self) -> usize {
        self.cols
    }

    /// The chunks of [`WIDTH`] columns, by rows (columns past [`Self::ncols`] are zero and must
    /// stay so).
    pub fn chunks_mut(&mut self) -> impl Iterator<Item = &mut [Row]> {
        self.gram = None;
        self.chunks.iter_mut().map(|c| c.as_mut_slice())
    }

    /// Columns `8a .. 8a + width(a)` of chunk `a`.
    fn width(&self, a: usize) -> usize {
        (self.cols - WIDTH * a).min(WIDTH)
    }

    /// The block as a column-major matrix.
    pub fn to_mat(&self) -> Mat<f64> {
        let mut w = crate::spectrum::tall_zeros(self.n, self.cols);
        self.write_to(w.as_mut());
        w
    }

    /// Writes the block into the column-major `w` (same shape).
    pub fn write_to(&self, mut w: MatMut<'_, f64>) {
        let n = self.n;
        assert!(w.nrows() == n && w.ncols() == self.cols);
        let parts = split(n);
        for (a, rows) in self.chunks.iter().enumerate() {
            let cols: Vec<ColPtr> = (0..self.width(a))
                .map(|q| ColPtr(w.as_mut().col_mut(WIDTH * a + q).as_ptr_mut()))
                .collect();
            let mut unit = vec![(); parts.len()];
            // Row by row into all the columns at once (the rows are read once).
            run_parts(&parts, &mut unit, threads_for(n), |range, _| {
                for (i, r) in range.clone().zip(&rows[range.clone()]) {
                    for (q, p) in cols.iter().enumerate() {
                        // SAFETY: the ranges are disjoint, so each thread writes rows no other
                        // touches; i < n, the columns' length.
                        unsafe { *p.0.add(i) = r[q] };
                    }
                }
            });
        }
    }

    /// Multiplies row `i` by `d[i]`.
    pub fn scale_rows(&mut self, d: &[f64]) {
        assert_eq!(d.len(), self.n);
        self.gram = None;
        for rows in &mut self.chunks {
            kernels::scale_in_place(rows, d);
        }
    }

    /// `C += Vᵀ M W; W ← W − V (Vᵀ M W)`. Returns the squared M-norms of the columns before
    /// and after the update (summed on the way, no extra pass).
    pub fn project(
        &mut self,
        v: MatRef<'_, f64>,
        mass: &[f64],
        mut c: MatMut<'_, f64>,
    ) -> (Vec<f64>, Vec<f64>) {
        let (n, m) = (v.nrows(), v.ncols());
        assert!(self.n == n && mass.len() == n && c.nrows() == m && c.ncols() == self.cols);
        let (mut before, mut after) = (Vec::new(), Vec::new());
        self.gram = None;
        for a in 0..self.chunks.len() {
            let b = self.width(a);
            let (x, y, g) = project_chunk(
                v,
                &mut self.chunks[a],
                b,
                mass,
                c.as_mut().subcols_mut(WIDTH * a, b),
            );
            before.extend(x);
            after.extend(y);
            if self.chunks.len() == 1 {
                self.gram = Some(Mat::from_fn(b, b, |i, j| g[i][j]));
            }
        }
        (before, after)
    }

    /// `WᵀMW` (b × b), one partial sum per part added in part order (made by the last
    /// projection's update pass where it could, by a pass of its own otherwise).
    pub fn gram_matrix(&self, mass: &[f64]) -> Mat<f64> {
        if let Some(g) = &self.gram {
            return g.clone();
        }
        let parts = split(self.n);
        let mut g = Mat::<f64>::zeros(self.cols, self.cols);
        for a in 0..self.chunks.len() {
            for e in a..self.chunks.len() {
                let mut partial = vec![[[0.0; WIDTH]; WIDTH]; parts.len()];
                run_parts(&parts, &mut partial, threads_for(self.n), |range, out| {
                    kernels::outer(
                        &self.chunks[a][range.clone()],
                        &self.chunks[e][range.clone()],
                        &mass[range],
                        out,
                    )
                });
                let sum = sum_parts(&partial);
                for j in 0..self.width(a) {
                    for q in 0..self.width(e) {
                        g[(WIDTH * a + j, WIDTH * e + q)] = sum[j][q];
                        g[(WIDTH * e + q, WIDTH * a + j)] = sum[j][q];
                    }
                }
            }
        }
        g
    }

    /// `Q = W T` for a b × c matrix `T`, written into the column-major `dst` (n × c), with
    /// `M Q` by rows returned: one pass that reads W once and writes each output once.
    pub fn times_into(
        &self,
        t: MatRef<'_, f64>,
        mut dst: MatMut<'_, f64>,
        mass: &[f64],
    ) -> RowBlock {
        let (n, c) = (self.n, t.ncols());
        assert!(t.nrows() == self.cols && dst.nrows() == n && dst.ncols() == c && mass.len() == n);
        let srcs: Vec<&[Row]> = self.chunks.iter().map(|r| r.as_slice()).collect();
        let chunks = (0..c.div_ceil(WIDTH))
            .map(|o| {
                let ow = (c - WIDTH * o).min(WIDTH);
                // The 8 × 8 blocks of T feeding output chunk o, one per input chunk.
                let tt: Vec<[Row; WIDTH]> = (0..self.chunks.len())
                    .map(|a| {
                        let mut tt = [[0.0; WIDTH]; WIDTH];
                        for (j, row) in tt.iter_mut().enumerate().take(self.width(a)) {
                            for (q, x) in row.iter_mut().enumerate().take(ow) {
                                *x = t[(WIDTH * a + j, WIDTH * o + q)];
                            }
                        }
                        tt
                    })
                    .collect();
                let cols: Vec<ColPtr> = (0..ow)
                    .map(|q| ColPtr(dst.as_mut().col_mut(WIDTH * o + q).as_ptr_mut()))
                    .collect();
                // SAFETY (inside): each part writes rows `range` of the columns, disjoint from
                // every other part's.
                filled_rows(n, |range, out| {
                    kernels::times_store(&srcs, range.clone(), &tt, &cols, &mass[range], out)
                })
            })
            .collect();
        RowBlock {
            chunks,
            n,
            cols: c,
            gram: None,
        }
    }
}

/// The parts' 8 × 8 partial sums, added in part order.
fn sum_parts(partial: &[[Row; WIDTH]]) -> [Row; WIDTH] {
    let mut g = [[0.0; WIDTH]; WIDTH];
    for p in partial {
        for j in 0..WIDTH {
            for q in 0..WIDTH {
                g[j][q] += p[j][q];
            }
        }
    }
    g
}

/// n rows, each written once by `fill(range, rows)` over the parts (on two threads for tall
/// blocks), with no zero-filling first.
fn filled_rows(
    n: usize,
    fill: impl Fn(std::ops::Range<usize>, &mut [MaybeUninit<Row>]) + Sync,
) -> Vec<Row> {
    let mut rows: Vec<Row> = Vec::with_capacity(n);
    let parts = split(n);
    {
        let mut outs = split_rows(&mut rows.spare_capacity_mut()[..n], &parts);
        run_parts(&parts, &mut outs, threads_for(n), |range, out| {
            fill(range, out)
        });
    }
    // SAFETY: the parts cover 0..n and each `fill` wrote every row of its part (the kernels
    // write each row once).
    unsafe { rows.set_len(n) };
    rows
}

/// [`RowBlock::project`] for one chunk of `b` columns.
/// Returns the squared norms before and after, and the chunk's `WᵀMW` after (8 × 8).
fn project_chunk(
    v: MatRef<'_, f64>,
    rows: &mut [Row],
    b: usize,
    mass: &[f64],
    mut c: MatMut<'_, f64>,
) -> (Vec<f64>, Vec<f64>, [Row; WIDTH]) {
    let (n, m) = (v.nrows(), v.ncols());
    let parts = split(n);
    let threads = threads_for(n);
    if m == 0 {
        let mut partial = vec![[[0.0; WIDTH]; WIDTH]; parts.len()];
        run_parts(&parts, &mut partial, threads, |range, out| {
            kernels::outer(
                &rows[range.clone()],
                &rows[range.clone()],
                &mass[range],
                out,
            )
        });
        let g = sum_parts(&partial);
        let norms: Vec<f64> = (0..b).map(|q| g[q][q]).collect();
        return (norms.clone(), norms, g);
    }
    let basis = Basis::new(v);

    // Pass 1: D = Vᵀ M W, one partial sum per part, added in part order.
    let mut partial = vec![vec![[0.0; WIDTH]; m + 1]; parts.len()];
    run_parts(&parts, &mut partial, threads, |range, out| {
        basis.gram(range.clone(), &rows[range], mass, out)
    });
    let mut d = vec![[0.0; WIDTH]; m + 1];
    for p in &partial {
        for (dj, pj) in d.iter_mut().zip(p) {
            for q in 0..WIDTH {
                dj[q] += pj[q];
            }
        }
    }
    let before = d.pop().expect("the norm row");
    for (j, dj) in d.iter().enumerate() {
        for q in 0..b {
            c[(j, q)] += dj[q];
        }
    }

    // Pass 2: W ← W − V D in place, row ranges in parallel (each writes only its own rows),
    // with each part's WᵀMW after the update, summed on the way.
    let mut chunks: Vec<(&mut [Row], [Row; WIDTH])> = split_rows(rows, &parts)
        .into_iter()
        .map(|r| (r, [[0.0; WIDTH]; WIDTH]))
        .collect();
    run_parts(&parts, &mut chunks, threads, |range, (rows, gram)| {
        *gram = basis.update(range, rows, &d, mass)
    });
    let partial: Vec<[Row; WIDTH]> = chunks.iter().map(|p| p.1).collect();
    let g = sum_parts(&partial);
    (before[..b].to_vec(), (0..b).map(|q| g[q][q]).collect(), g)
}

/// The rows of each part, as disjoint mutable slices.
fn split_rows<'r, T>(mut rows: &'r mut [T], parts: &[std::ops::Range<usize>]) -> Vec<&'r mut [T]> {
    let mut out = Vec::with_capacity(parts.len());
    let mut at = 0;
    for r in parts {
        let (head, tail) = std::mem::take(&mut rows).split_at_mut(r.end - at);
        out.push(&mut head[r.start - at..]);
        rows = tail;
        at = r.end;
    }
    out
}

/// Threads pay off on tall bases only (as `par_for`).
fn threads_for(n: usize) -> usize {
    if n >= 20_000 {
        std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .clamp(1, PARTS)
    } else {
        1
    }
}

#[derive(Clone, Copy)]
struct ColPtr(*mut f64);
// SAFETY: used only to hand disjoint row ranges of the columns to scoped threads.
unsafe impl Send for ColPtr {}
// SAFETY: as for `Send`: the threads write disjoint row ranges and only read shared data.
unsafe impl Sync for ColPtr {}

fn split(n: usize) -> Vec<std::ops::Range<usize>> {
    let per = n.div_ceil(PARTS).div_ceil(PANEL).max(1) * PANEL;
    (0..PARTS)
        .map(|p| (p * per).min(n)..((p + 1) * per).min(n))
        .filter(|r| !r.is_empty())
        .collect()
}

/// Runs `f(range, out)` for every part on up to `threads` scoped threads (consecutive parts per
/// thread).
fn run_parts<T: Send>(
    parts: &[std::ops::Range<usize>],
    outs: &mut [T],
    threads: usize,
    f: impl Fn(std::ops::Range<usize>, &mut T) + Sync,
) {
    if threads <= 1 || parts.len() <= 1 {
        for (r, o) in parts.iter().zip(outs.iter_mut()) {
            f(r.clone(), o);
        }
        return;
    }
    let per = parts.len().div_ceil(threads);
    std::thread::scope(|s| {
        let f = &f;
        let mut handles = Vec::new();
        for (rs, os) in parts.chunks(per).zip(outs.chunks_mut(per)) {
            handles.push(s.spawn(move || {
                for (r, o) in rs.iter().zip(os.iter_mut()) {
                    f(r.clone(), o);
                }
            }));
        }
        for h in handles {
            h.join().expect("projection thread panicked");
        }
    });
}

struct Basis<'a> {
    data: &'a [f64],
    n: usize,
    m: usize,
    stride: usize,
}

impl<'a> Basis<'a> {
    fn new(v: MatRef<'a, f64>) -> Self {
        let (n, m) = (v.nrows(), v.ncols());
        let stride = v.col_stride() as usize;
        assert!(
            m > 0 && v.row_stride() == 1 && (m == 1 || stride >= n),
            "the basis must be column-major"
        );
        // SAFETY: a column-major view with unit row stride and column stride `stride` covers
        // `(m − 1) · stride + n` elements from its first.
        let data = unsafe { std::slice::from_raw_parts(v.as_ptr(), (m - 1) * stride + n) };
        Basis { data, n, m, stride }
    }

    fn col(&self, j: usize, rows: std::ops::Range<usize>) -> &[f64] {
        debug_assert!(rows.end <= self.n);
        &self.data[j * self.stride + rows.start..j * self.stride + rows.end]
    }

    /// `out[j] += Σ_{i ∈ range} V[i, j] · M_i · W[i, ·]` for `j < m`, and
    /// `out[m] += Σ_{i ∈ range} M_i W[i, ·]²`; `w` holds the rows `range` of W.
    fn gram(&self, range: std::ops::Range<usize>, w: &[Row], mass: &[f64], out: &mut [Row]) {
        let mut panel = [[0.0; WIDTH]; PANEL];
        let (out, norm) = out.split_at_mut(self.m);
        let mut start = range.start;
        while start < range.end {
            let rows = start..(start + PANEL).min(range.end);
            let len = rows.len();
            let off = rows.start - range.start;
            kernels::scale(
                &w[off..off + len],
                &mass[rows.clone()],
                &mut panel[..len],
                &mut norm[0],
            );
            kernels::gram(self, rows.clone(), &panel[..len], out);
            start = rows.end;
        }
    }

    /// `W[i, ·] −= Σ_j V[i, j] · D[j]` for `i ∈ range`, `w` holding those rows of W. Returns
    /// `Σ_{i ∈ range} M_i W[i, ·]ᵀ W[i, ·]` after the update (each panel's while in cache).
    fn update(
        &self,
        range: std::ops::Range<usize>,
        w: &mut [Row],
        d: &[Row],
        mass: &[f64],
    ) -> [Row; WIDTH] {
        let mut gram = [[0.0; WIDTH]; WIDTH];
        let mut start = range.start;
        while start < range.end {
            let rows = start..(start + PANEL).min(range.end);
            let off = rows.start - range.start;
            let panel = &mut w[off..off + rows.len()];
            kernels::update(self, rows.clone(), panel, d);
            kernels::outer(panel, panel, &mass[rows.clone()], &mut gram);
            start = rows.end;
        }
        gram
    }
}

/// Dispatch between the AVX2 + FMA kernels and the plain ones.
mod kernels {
    use super::{Basis, ColPtr, Row, WIDTH};
    use std::mem::MaybeUninit;
    use std::ops::Range;

    pub(super) fn gram(v: &Basis<'_>, rows: Range<usize>, panel: &[Row], out: &mut [Row]) {
        #[cfg(target_arch = "x86_64")]
        if crate::spectrum::avx2_fma() {
            // SAFETY: the features were detected just above.
            unsafe { super::avx2::gram(v, rows, panel, out) };
            return;
        }
        for (j, o) in out.iter_mut().enumerate().take(v.m) {
            let col = v.col(j, rows.clone());
            let mut acc = [0.0; WIDTH];
            for (&x, r) in col.iter().zip(panel) {
                for q in 0..WIDTH {
                    acc[q] += x * r[q];
                }
            }
            for q in 0..WIDTH {
                o[q] += acc[q];
            }
        }
    }

    /// Row-wise loops that LLVM vectorizes: compiled three times, for AVX-512 (a row is one
    /// register), AVX2 + FMA, and the baseline, each used where the CPU has it — the same sums
    /// in the same order every way (no fused multiply-add is formed).
    macro_rules! row_kernel {
        ($(#[$doc:meta])* fn $name:ident($($arg:ident: $ty:ty),*) $body:block) => {
            $(#[$doc])*
            pub(super) fn $name($($arg: $ty),*) {
                #[inline(always)]
                fn body($($arg: $ty),*) $body
                #[cfg(target_arch = "x86_64")]
                if crate::spectrum::avx512() {
                    /// # Safety
                    /// Only where the CPU has AVX-512F, AVX2 and FMA.
                    #[target_feature(enable = "avx512f,avx2,fma")]
                    unsafe fn wide512($($arg: $ty),*) {
                        body($($arg),*)
                    }
                    // SAFETY: the features were detected just above.
                    unsafe { wide512($($arg),*) };
                    return;
                }
                #[cfg(target_arch = "x86_64")]
                if crate::spectrum::avx2_fma() {
                    /// # Safety
                    /// Only where the CPU has AVX2 and FMA.
                    #[target_feature(enable = "avx2,fma")]
                    unsafe fn wide($($arg: $ty),*) {
                        body($($arg),*)
                    }
                    // SAFETY: the features were detected just above.
                    unsafe { wide($($arg),*) };
                    return;
                }
                body($($arg),*)
            }
        };
    }

    row_kernel! {
        /// `panel[i] = M_i w[i]` and `norm += Σ_i M_i w[i]²` (lane-wise).
        fn scale(w: &[Row], mass: &[f64], panel: &mut [Row], norm: &mut Row) {
            let mut acc = *norm;
            for ((r, p), &m) in w.iter().zip(panel.iter_mut()).zip(mass) {
                for q in 0..WIDTH {
                    p[q] = r[q] * m;
                    acc[q] += r[q] * p[q];
                }
            }
            *norm = acc;
        }
    }

    row_kernel! {
        /// Row `i` of `Q = W T` (from the 8 × 8 blocks `t[a]` of T against each input chunk
        /// `srcs[a]`) into the columns `cols` at row `i`, and `M_i Q[i]` into `out`, for
        /// `i ∈ range` (`mass` and `out` hold those rows).
        fn times_store(srcs: &[&[Row]], range: Range<usize>, t: &[[Row; WIDTH]], cols: &[ColPtr], mass: &[f64], out: &mut [MaybeUninit<Row>]) {
            for ((i, o), &m) in range.zip(out.iter_mut()).zip(mass) {
                let mut acc = [0.0; WIDTH];
                for (src, ta) in srcs.iter().zip(t) {
                    let r = &src[i];
                    for (j, tj) in ta.iter().enumerate() {
                        for q in 0..WIDTH {
                            acc[q] += r[j] * tj[q];
                        }
                    }
                }
                for (q, p) in cols.iter().enumerate() {
                    // SAFETY: the caller hands each range's rows of the columns to one call.
                    unsafe { *p.0.add(i) = acc[q] };
                }
                let mut scaled = acc;
                for v in scaled.iter_mut() {
                    *v *= m;
                }
                o.write(scaled);
            }
        }
    }

    row_kernel! {
        /// `w[i] *= d[i]`.
        fn scale_in_place(w: &mut [Row], d: &[f64]) {
            for (r, &x) in w.iter_mut().zip(d) {
                for v in r.iter_mut() {
                    *v *= x;
                }
            }
        }
    }

    row_kernel! {
        /// `out[j] += Σ_i M_i a[i][j] e[i]` (a block of the Gram matrix).
        fn outer(a: &[Row], e: &[Row], mass: &[f64], out: &mut [Row; WIDTH]) {
            let mut acc = *out;
            for ((ra, re), &m) in a.iter().zip(e).zip(mass) {
                for j in 0..WIDTH {
                    let x = m * ra[j];
                    for q in 0..WIDTH {
                        acc[j][q] += x * re[q];
                    }
                }
            }
            *out = acc;
        }
    }

    pub(super) fn update(v: &Basis<'_>, rows: Range<usize>, panel: &mut [Row], d: &[Row]) {
        #[cfg(target_arch = "x86_64")]
        if crate::spectrum::avx2_fma() {
            // SAFETY: the features were detected just above.
            unsafe { super::avx2::update(v, rows, panel, d) };
            return;
        }
        for (j, dj) in d.iter().enumerate().take(v.m) {
            let col = v.col(j, rows.clone());
            for (&x, r) in col.iter().zip(panel.iter_mut()) {
                for q in 0..WIDTH {
                    r[q] -= x * dj[q];
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{Basis, Row};
    use std::arch::x86_64::*;
    use std::ops::Range;

    type Pair = (__m256d, __m256d);

    /// # Safety
    /// Only from this module's AVX2 + FMA kernels (a `Row` is 8 f64s, read and written whole).
    #[inline(always)]
    unsafe fn load(r: &Row) -> Pair {
        // SAFETY: a `Row` is 8 f64s, so the unaligned 4-wide accesses at 0 and 4 stay inside it; the only
        // callers are this module's `#[target_feature(enable = "avx2,fma")]` kernels.
        unsafe {
            (
                _mm256_loadu_pd(r.as_ptr()),
                _mm256_loadu_pd(r.as_ptr().add(4)),
            )
        }
    }

    /// # Safety
    /// Only from this module's AVX2 + FMA kernels (a `Row` is 8 f64s, read and written whole).
    #[inline(always)]
    unsafe fn fma(a: __m256d, x: Pair, acc: Pair) -> Pair {
        // SAFETY: register arithmetic only; called from the `avx2,fma` kernels below.
        unsafe {
            (
                _mm256_fmadd_pd(a, x.0, acc.0),
                _mm256_fmadd_pd(a, x.1, acc.1),
            )
        }
    }

    /// # Safety
    /// Only from this module's AVX2 + FMA kernels (a `Row` is 8 f64s, read and written whole).
    #[inline(always)]
    unsafe fn add_into(o: &mut Row, a: Pair) {
        // SAFETY: a `Row` is 8 f64s, so the unaligned 4-wide accesses at 0 and 4 stay inside it; the only
        // callers are this module's `#[target_feature(enable = "avx2,fma")]` kernels.
        unsafe {
            let p = o.as_mut_ptr();
            _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), a.0));
            _mm256_storeu_pd(p.add(4), _mm256_add_pd(_mm256_loadu_pd(p.add(4)), a.1));
        }
    }

    /// As the plain `gram`, four basis columns per sweep of the panel.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA (`crate::spectrum::avx2_fma()` tells).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gram(v: &Basis<'_>, rows: Range<usize>, panel: &[Row], out: &mut [Row]) {
        // SAFETY: the caller checked AVX2 + FMA (`avx2_fma()`); the column pointers `v.col`
        // returns cover `rows`, which `panel` matches in length (asserted), and `out` has `v.m` rows.
        unsafe {
            let len = rows.len();
            assert!(panel.len() == len && out.len() >= v.m);
            let z = _mm256_setzero_pd();
            let mut j = 0;
            while j + 4 <= v.m {
                let c = [
                    v.col(j, rows.clone()).as_ptr(),
                    v.col(j + 1, rows.clone()).as_ptr(),
                    v.col(j + 2, rows.clone()).as_ptr(),
                    v.col(j + 3, rows.clone()).as_ptr(),
                ];
                let mut acc = [(z, z); 4];
                for (i, r) in panel.iter().enumerate() {
                    let x = load(r);
                    for u in 0..4 {
                        acc[u] = fma(_mm256_set1_pd(*c[u].add(i)), x, acc[u]);
                    }
                }
                for u in 0..4 {
                    add_into(&mut out[j + u], acc[u]);
                }
                j += 4;
            }
            while j < v.m {
                let c = v.col(j, rows.clone());
                let mut acc = (z, z);
                for (&a, r) in c.iter().zip(panel) {
                    acc = fma(_mm256_set1_pd(a), load(r), acc);
                }
                add_into(&mut out[j], acc);
                j += 1;
            }
        }
    }

    /// As the plain `update`, four basis columns per sweep of the panel.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA (`crate::spectrum::avx2_fma()` tells).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn update(v: &Basis<'_>, rows: Range<usize>, panel: &mut [Row], d: &[Row]) {
        // SAFETY: as in `gram`: features checked by the caller, `panel` as long as `rows`
        // (asserted), every column pointer covers `rows`, `d` holds `v.m` rows.
        unsafe {
            let len = rows.len();
            assert!(panel.len() == len && d.len() >= v.m);
            let mut j = 0;
            while j + 4 <= v.m {
                let c = [
                    v.col(j, rows.clone()).as_ptr(),
                    v.col(j + 1, rows.clone()).as_ptr(),
                    v.col(j + 2, rows.clone()).as_ptr(),
                    v.col(j + 3, rows.clone()).as_ptr(),
                ];
                let dd = [
                    load(&d[j]),
                    load(&d[j + 1]),
                    load(&d[j + 2]),
                    load(&d[j + 3]),
                ];
                for (i, r) in panel.iter_mut().enumerate() {
                    let mut x = load(r);
                    for u in 0..4 {
                        let a = _mm256_set1_pd(*c[u].add(i));
                        x = (
                            _mm256_fnmadd_pd(a, dd[u].0, x.0),
                            _mm256_fnmadd_pd(a, dd[u].1, x.1),
                        );
                    }
                    _mm256_storeu_pd(r.as_mut_ptr(), x.0);
                    _mm256_storeu_pd(r.as_mut_ptr().add(4), x.1);
                }
                j += 4;
            }
            while j < v.m {
                let c = v.col(j, rows.clone());
                let dj = load(&d[j]);
                for (&a, r) in c.iter().zip(panel.iter_mut()) {
                    let x = load(r);
                    let a = _mm256_set1_pd(a);
                    _mm256_storeu_pd(r.as_mut_ptr(), _mm256_fnmadd_pd(a, dj.0, x.0));
                    _mm256_storeu_pd(r.as_mut_ptr().add(4), _mm256_fnmadd_pd(a, dj.1, x.1));
                }
                j += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::matmul::matmul;
    use faer::{Accum, Mat, Par};

    /// `C += Vᵀ M W; W ← W − V (Vᵀ M W)` for a column-major `W`, through a row block.
    fn project_out(v: MatRef<'_, f64>, mut w: MatMut<'_, f64>, mass: &[f64], c: MatMut<'_, f64>) {
        let mut block = RowBlock::from_cols(w.as_ref());
        block.project(v, mass, c);
        block.write_to(w.as_mut());
    }

    fn rand(seed: u64, n: usize, m: usize) -> Mat<f64> {
        let rng = crate::util::rng::SplitMix64::new(seed);
        Mat::from_fn(n, m, |i, j| rng.uniform_pm1((j * n + i) as u64))
    }

    /// Against faer's dense products, for a basis with a padded column stride (as the Lanczos
    /// basis has), sizes off the panel and part multiples, every block width.
    #[test]
    fn matches_dense_products() {
        for (n, m) in [(5usize, 3usize), (1000, 37), (20_011, 9)] {
            let ld = n.div_ceil(8) * 8 + 8;
            let full = rand(1, ld, m);
            let v = full.as_ref().subrows(0, n);
            assert_eq!(v.col_stride() as usize, ld);
            let mass: Vec<f64> = (0..n).map(|i| 0.5 + (i % 7) as f64 / 7.0).collect();
            for b in (1..=WIDTH).chain([11, 20]) {
                let w0 = rand(2 + b as u64, n, b);
                let mut c = Mat::<f64>::from_fn(m, b, |i, j| (i + j) as f64);
                let mut w = w0.clone();
                project_out(v, w.as_mut(), &mass, c.as_mut());
                // Reference: D = Vᵀ (M W), W − V D.
                let mut mw = w0.clone();
                for j in 0..b {
                    for i in 0..n {
                        mw[(i, j)] *= mass[i];
                    }
                }
                let mut d = Mat::<f64>::zeros(m, b);
                matmul(
                    d.as_mut(),
                    Accum::Replace,
                    v.transpose(),
                    mw.as_ref(),
                    1.0,
                    Par::Seq,
                );
                let mut wr = w0.clone();
                matmul(wr.as_mut(), Accum::Add, v, d.as_ref(), -1.0, Par::Seq);
                for j in 0..b {
                    for i in 0..m {
                        let want = (i + j) as f64 + d[(i, j)];
                        assert!(
                            (c[(i, j)] - want).abs() <= 1e-12 * (1.0 + want.abs()) * n as f64,
                            "n {n} b {b}: C[{i},{j}] = {} want {want}",
                            c[(i, j)]
                        );
                    }
                    for i in 0..n {
                        assert!(
                            (w[(i, j)] - wr[(i, j)]).abs() <= 1e-12 * n as f64,
                            "n {n} b {b}: W[{i},{j}] = {} want {}",
                            w[(i, j)],
                            wr[(i, j)]
                        );
                    }
                }
            }
        }
    }

    /// A row block's Gram matrix and its product with a small matrix against faer's dense
    /// products, for widths within one chunk and across several; the round trip through rows
    /// is exact.
    #[test]
    fn row_block_gram_and_product_match_dense() {
        for (n, b, c) in [
            (5usize, 3usize, 2usize),
            (1000, 8, 8),
            (20_011, 13, 5),
            (3_001, 20, 8),
            (777, 6, 17),
        ] {
            let w = rand(30 + b as u64, n, b);
            let mass: Vec<f64> = (0..n).map(|i| 0.5 + (i % 11) as f64 / 11.0).collect();
            let block = RowBlock::from_cols(w.as_ref());
            assert!(
                block.to_mat() == w,
                "n {n} b {b}: the round trip through rows changed the block"
            );
            let mut in_place = block.clone();
            in_place.scale_rows(&mass);
            let scaled = in_place.to_mat();
            for j in 0..b {
                for i in 0..n {
                    assert_eq!(
                        scaled[(i, j)],
                        w[(i, j)] * mass[i],
                        "n {n} b {b}: scaled row {i}"
                    );
                }
            }
            let mut mw = w.clone();
            for j in 0..b {
                for i in 0..n {
                    mw[(i, j)] *= mass[i];
                }
            }
            let mut g = Mat::<f64>::zeros(b, b);
            matmul(
                g.as_mut(),
                Accum::Replace,
                w.transpose(),
                mw.as_ref(),
                1.0,
                Par::Seq,
            );
            let got = block.gram_matrix(&mass);
            for i in 0..b {
                for j in 0..b {
                    assert!(
                        (got[(i, j)] - g[(i, j)]).abs() <= 1e-12 * n as f64,
                        "n {n} b {b}: G[{i},{j}] = {} want {}",
                        got[(i, j)],
                        g[(i, j)]
                    );
                }
            }
            let t = rand(40 + c as u64, b, c);
            let mut wt = Mat::<f64>::zeros(n, c);
            matmul(
                wt.as_mut(),
                Accum::Replace,
                w.as_ref(),
                t.as_ref(),
                1.0,
                Par::Seq,
            );
            // W T into columns with a padded stride (as the Lanczos basis has), and M W T by rows.
            let ld = n.div_ceil(8) * 8 + 8;
            let mut store = Mat::<f64>::zeros(ld, c);
            let mwt = block
                .times_into(t.as_ref(), store.as_mut().subrows_mut(0, n), &mass)
                .to_mat();
            for j in 0..c {
                for i in 0..n {
                    assert!(
                        (store[(i, j)] - wt[(i, j)]).abs() <= 1e-13 * b as f64,
                        "n {n} b {b}: (WT)[{i},{j}] = {} want {}",
                        store[(i, j)],
                        wt[(i, j)]
                    );
                    assert_eq!(
                        mwt[(i, j)],
                        store[(i, j)] * mass[i],
                        "n {n} b {b}: (MWT)[{i},{j}]"
                    );
                }
                assert!(
                    (n..ld).all(|i| store[(i, j)] == 0.0),
                    "n {n} b {b}: padding rows written"
                );
            }
        }
    }

    /// The Gram matrix summed during a projection's update pass is the one a pass of its own
    /// computes afterwards (to rounding); a wider block (two chunks) computes its own.
    #[test]
    fn gram_from_the_projection_equals_a_fresh_pass() {
        let n: usize = 30_011;
        let ld = n.div_ceil(8) * 8;
        let full = rand(11, ld, 24);
        let v = full.as_ref().subrows(0, n);
        let mass: Vec<f64> = (0..n).map(|i| 0.5 + (i % 13) as f64 / 13.0).collect();
        for b in [3usize, 8, 12] {
            let mut block = RowBlock::from_cols(rand(12 + b as u64, n, b).as_ref());
            let mut c = Mat::<f64>::zeros(24, b);
            block.project(v, &mass, c.as_mut());
            let fused = block.gram_matrix(&mass);
            let fresh = RowBlock::from_cols(block.to_mat().as_ref()).gram_matrix(&mass);
            let scale = (0..b)
                .flat_map(|i| (0..b).map(move |j| (i, j)))
                .map(|(i, j)| fresh[(i, j)].abs())
                .fold(0.0f64, f64::max);
            let dmax = (0..b)
                .flat_map(|i| (0..b).map(move |j| (i, j)))
                .map(|(i, j)| (fused[(i, j)] - fresh[(i, j)]).abs())
                .fold(0.0f64, f64::max);
            assert!(dmax <= 1e-15 * scale, "b {b}: the projection's Gram matrix differs from a fresh pass by {dmax:e} of {scale:e}");
            // and it is WᵀMW of the projected block
            let w = block.to_mat();
            for i in 0..b {
                for j in 0..b {
                    let want: f64 = (0..n).map(|r| w[(r, i)] * mass[r] * w[(r, j)]).sum();
                    assert!(
                        (fused[(i, j)] - want).abs() <= 1e-12 * scale,
                        "b {b}: G[{i},{j}] = {} want {want}",
                        fused[(i, j)]
                    );
                }
            }
        }
    }

    /// After the projection W is M-orthogonal to V when V is M-orthonormal.
    #[test]
    fn leaves_the_block_m_orthogonal_to_an_orthonormal_basis() {
        let n = 3000;
        let mass: Vec<f64> = (0..n).map(|i| 1.0 + (i % 5) as f64).collect();
        let v = crate::spectrum::svqb(rand(7, n, 20), &mass, 1e-14);
        let mut w = rand(8, n, 8);
        let mut c = Mat::<f64>::zeros(v.ncols(), 8);
        project_out(v.as_ref(), w.as_mut(), &mass, c.as_mut());
        let mut worst = 0.0f64;
        for j in 0..v.ncols() {
            for q in 0..8 {
                let dot: f64 = (0..n).map(|i| v[(i, j)] * mass[i] * w[(i, q)]).sum();
                worst = worst.max(dot.abs());
            }
        }
        assert!(worst < 1e-12, "VᵀMW after projection: {worst:e}");
    }
}
