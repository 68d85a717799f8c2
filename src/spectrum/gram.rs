//! Block Gram–Schmidt against a tall basis in the M inner product: `D = Vᵀ M W` and
//! `W ← W − V D`, for a basis `V` of n × m (m up to a few hundred) and a block `W` of at most
//! eight columns — the reorthogonalization step of the block Lanczos iteration.
//!
//! Both products stream the whole basis once (at 556k vertices and m = 200, 890 MB per pass)
//! and do little arithmetic per element, so they are bound by memory bandwidth. The kernels here
//! keep the block in cache in interleaved form (row `i` holds `W[i, 0..8]`, one cache line), go
//! through the basis in row panels of [`PANEL`] rows, and apply four basis columns per sweep of
//! the panel, so each basis element is loaded once and costs two 4-wide fused multiply-adds.
//!
//! **Determinism.** The rows are split into [`PARTS`] fixed ranges whatever the number of
//! threads; each range's partial `Vᵀ M W` is summed in range order, so the result is the same
//! on any machine with the same instruction set (AVX2 + FMA, or the plain fallback).

use faer::{MatMut, MatRef};

/// Rows of the basis per panel: the panel of the block (`PANEL × 8` f64, 16 KB) stays in L1.
const PANEL: usize = 256;
/// Fixed row ranges for the partial sums.
const PARTS: usize = 8;
/// Columns of the block handled at once.
pub const WIDTH: usize = 8;
type Row = [f64; WIDTH];

/// `C += Vᵀ M W; W ← W − V (Vᵀ M W)` for `W` with at most [`WIDTH`] columns. Returns the
/// squared M-norms of W's columns before and after the update (summed on the way, no extra
/// pass).
pub fn project_out(v: MatRef<'_, f64>, mut w: MatMut<'_, f64>, mass: &[f64], mut c: MatMut<'_, f64>) -> (Vec<f64>, Vec<f64>) {
    let (n, m, b) = (v.nrows(), v.ncols(), w.ncols());
    assert!(b <= WIDTH && w.nrows() == n && mass.len() == n && c.nrows() == m && c.ncols() == b);
    if b == 0 {
        return (Vec::new(), Vec::new());
    }
    if m == 0 {
        let norms: Vec<f64> = (0..b).map(|q| m_norm2(w.as_ref(), q, mass)).collect();
        return (norms.clone(), norms);
    }
    let basis = Basis::new(v);
    let parts = split(n);
    let threads = threads_for(n);

    // Pass 1: D = Vᵀ M W.
    let (d, before) = basis.inner_products(w.as_ref(), mass, &parts, threads);
    for (j, dj) in d.iter().enumerate() {
        for q in 0..b {
            c[(j, q)] += dj[q];
        }
    }

    // Pass 2: W ← W − V D, row ranges in parallel (each writes only its own rows), with the
    // squared norms of each part.
    let cols: Vec<ColPtr> = (0..b).map(|q| ColPtr(w.as_mut().col_mut(q).as_ptr_mut())).collect();
    let mut norms = vec![[0.0; WIDTH]; parts.len()];
    run_parts(&parts, &mut norms, threads, |range, norm| {
        // SAFETY: the ranges are disjoint, so each thread writes rows no other thread touches.
        let cols: Vec<&mut [f64]> = cols.iter().map(|p| unsafe { std::slice::from_raw_parts_mut(p.0.add(range.start), range.len()) }).collect();
        *norm = basis.update(range, cols, &d, mass);
    });
    (before[..b].to_vec(), (0..b).map(|q| norms.iter().map(|p| p[q]).sum()).collect())
}

/// `WᵀMW` for a block of at most [`WIDTH`] columns (row `j` holds `(WᵀMW)[j, 0..b]`).
pub fn gram_matrix(w: MatRef<'_, f64>, mass: &[f64]) -> Vec<Row> {
    assert!(w.ncols() <= WIDTH && w.nrows() == mass.len());
    if w.ncols() == 0 {
        return Vec::new();
    }
    Basis::new(w).inner_products(w, mass, &split(w.nrows()), threads_for(w.nrows())).0
}

/// `Σ_i M_i w_i²` of column `q`.
fn m_norm2(w: MatRef<'_, f64>, q: usize, mass: &[f64]) -> f64 {
    (0..w.nrows()).map(|i| mass[i] * w[(i, q)] * w[(i, q)]).sum()
}

/// Threads pay off on tall bases only (as `par_for`).
fn threads_for(n: usize) -> usize {
    if n >= 20_000 { std::thread::available_parallelism().map_or(1, |t| t.get()).clamp(1, PARTS) } else { 1 }
}

#[derive(Clone, Copy)]
struct ColPtr(*mut f64);
// SAFETY: used only to hand disjoint row ranges of the columns to scoped threads.
unsafe impl Send for ColPtr {}
unsafe impl Sync for ColPtr {}

fn split(n: usize) -> Vec<std::ops::Range<usize>> {
    let per = n.div_ceil(PARTS).div_ceil(PANEL).max(1) * PANEL;
    (0..PARTS).map(|p| (p * per).min(n)..((p + 1) * per).min(n)).filter(|r| !r.is_empty()).collect()
}

/// Runs `f(range, out)` for every part on up to `threads` scoped threads (consecutive parts per
/// thread).
fn run_parts<T: Send>(parts: &[std::ops::Range<usize>], outs: &mut [T], threads: usize, f: impl Fn(std::ops::Range<usize>, &mut T) + Sync) {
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
        assert!(m > 0 && v.row_stride() == 1 && (m == 1 || stride >= n), "the basis must be column-major");
        // SAFETY: a column-major view with unit row stride and column stride `stride` covers
        // `(m − 1) · stride + n` elements from its first.
        let data = unsafe { std::slice::from_raw_parts(v.as_ptr(), (m - 1) * stride + n) };
        Basis { data, n, m, stride }
    }

    /// `Vᵀ M W` and the squared M-norms of W's columns, one partial sum per part, added in
    /// part order.
    fn inner_products(&self, w: MatRef<'_, f64>, mass: &[f64], parts: &[std::ops::Range<usize>], threads: usize) -> (Vec<Row>, Row) {
        let mut partial = vec![vec![[0.0; WIDTH]; self.m + 1]; parts.len()];
        run_parts(parts, &mut partial, threads, |range, out| self.gram(range, w, mass, out));
        let mut d = vec![[0.0; WIDTH]; self.m + 1];
        for p in &partial {
            for (dj, pj) in d.iter_mut().zip(p) {
                for q in 0..WIDTH {
                    dj[q] += pj[q];
                }
            }
        }
        let norms = d.pop().expect("the norm row");
        (d, norms)
    }

    fn col(&self, j: usize, rows: std::ops::Range<usize>) -> &[f64] {
        debug_assert!(rows.end <= self.n);
        &self.data[j * self.stride + rows.start..j * self.stride + rows.end]
    }

    /// `out[j] += Σ_{i ∈ range} V[i, j] · M_i · W[i, ·]` for `j < m`, and
    /// `out[m] += Σ_{i ∈ range} M_i W[i, ·]²`.
    fn gram(&self, range: std::ops::Range<usize>, w: MatRef<'_, f64>, mass: &[f64], out: &mut [Row]) {
        let mut panel = vec![[0.0; WIDTH]; PANEL];
        let mut start = range.start;
        while start < range.end {
            let rows = start..(start + PANEL).min(range.end);
            let len = rows.len();
            for r in panel.iter_mut() {
                *r = [0.0; WIDTH];
            }
            let (out, norm) = out.split_at_mut(self.m);
            for q in 0..w.ncols() {
                let col = w.col(q).try_as_col_major().expect("contiguous column").as_slice();
                for (i, r) in panel[..len].iter_mut().enumerate() {
                    let x = col[rows.start + i];
                    r[q] = x * mass[rows.start + i];
                    norm[0][q] += x * r[q];
                }
            }
            kernels::gram(self, rows.clone(), &panel[..len], out);
            start = rows.end;
        }
    }

    /// `W[i, ·] −= Σ_j V[i, j] · D[j]` for `i ∈ range`; `cols[q]` are the rows `range` of
    /// column q of W. Returns `Σ_{i ∈ range} M_i W[i, q]²` after the update.
    fn update(&self, range: std::ops::Range<usize>, mut cols: Vec<&mut [f64]>, d: &[Row], mass: &[f64]) -> Row {
        let mut norm = [0.0; WIDTH];
        let mut panel = vec![[0.0; WIDTH]; PANEL];
        let mut start = range.start;
        while start < range.end {
            let rows = start..(start + PANEL).min(range.end);
            let len = rows.len();
            let off = rows.start - range.start;
            for r in panel.iter_mut() {
                *r = [0.0; WIDTH];
            }
            for (q, col) in cols.iter().enumerate() {
                for (i, r) in panel[..len].iter_mut().enumerate() {
                    r[q] = col[off + i];
                }
            }
            kernels::update(self, rows.clone(), &mut panel[..len], d);
            for (q, col) in cols.iter_mut().enumerate() {
                for (i, r) in panel[..len].iter().enumerate() {
                    col[off + i] = r[q];
                    norm[q] += mass[rows.start + i] * r[q] * r[q];
                }
            }
            start = rows.end;
        }
        norm
    }
}

/// Dispatch between the AVX2 + FMA kernels and the plain ones.
mod kernels {
    use super::{Basis, Row, WIDTH};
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

    #[inline(always)]
    unsafe fn load(r: &Row) -> Pair {
        (_mm256_loadu_pd(r.as_ptr()), _mm256_loadu_pd(r.as_ptr().add(4)))
    }

    #[inline(always)]
    unsafe fn fma(a: __m256d, x: Pair, acc: Pair) -> Pair {
        (_mm256_fmadd_pd(a, x.0, acc.0), _mm256_fmadd_pd(a, x.1, acc.1))
    }

    #[inline(always)]
    unsafe fn add_into(o: &mut Row, a: Pair) {
        let p = o.as_mut_ptr();
        _mm256_storeu_pd(p, _mm256_add_pd(_mm256_loadu_pd(p), a.0));
        _mm256_storeu_pd(p.add(4), _mm256_add_pd(_mm256_loadu_pd(p.add(4)), a.1));
    }

    /// As the plain `gram`, four basis columns per sweep of the panel.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gram(v: &Basis<'_>, rows: Range<usize>, panel: &[Row], out: &mut [Row]) {
        let len = rows.len();
        assert!(panel.len() == len && out.len() >= v.m);
        let z = _mm256_setzero_pd();
        let mut j = 0;
        while j + 4 <= v.m {
            let c = [v.col(j, rows.clone()).as_ptr(), v.col(j + 1, rows.clone()).as_ptr(), v.col(j + 2, rows.clone()).as_ptr(), v.col(j + 3, rows.clone()).as_ptr()];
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

    /// As the plain `update`, four basis columns per sweep of the panel.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn update(v: &Basis<'_>, rows: Range<usize>, panel: &mut [Row], d: &[Row]) {
        let len = rows.len();
        assert!(panel.len() == len && d.len() >= v.m);
        let mut j = 0;
        while j + 4 <= v.m {
            let c = [v.col(j, rows.clone()).as_ptr(), v.col(j + 1, rows.clone()).as_ptr(), v.col(j + 2, rows.clone()).as_ptr(), v.col(j + 3, rows.clone()).as_ptr()];
            let dd = [load(&d[j]), load(&d[j + 1]), load(&d[j + 2]), load(&d[j + 3])];
            for (i, r) in panel.iter_mut().enumerate() {
                let mut x = load(r);
                for u in 0..4 {
                    let a = _mm256_set1_pd(*c[u].add(i));
                    x = (_mm256_fnmadd_pd(a, dd[u].0, x.0), _mm256_fnmadd_pd(a, dd[u].1, x.1));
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

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::matmul::matmul;
    use faer::{Accum, Mat, Par};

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
            for b in 1..=WIDTH {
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
                matmul(d.as_mut(), Accum::Replace, v.transpose(), mw.as_ref(), 1.0, Par::Seq);
                let mut wr = w0.clone();
                matmul(wr.as_mut(), Accum::Add, v, d.as_ref(), -1.0, Par::Seq);
                for j in 0..b {
                    for i in 0..m {
                        let want = (i + j) as f64 + d[(i, j)];
                        assert!((c[(i, j)] - want).abs() <= 1e-12 * (1.0 + want.abs()) * n as f64, "n {n} b {b}: C[{i},{j}] = {} want {want}", c[(i, j)]);
                    }
                    for i in 0..n {
                        assert!((w[(i, j)] - wr[(i, j)]).abs() <= 1e-12 * n as f64, "n {n} b {b}: W[{i},{j}] = {} want {}", w[(i, j)], wr[(i, j)]);
                    }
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
