//! A compressed-sparse-row matrix of f64, the form in which the Laplacian travels through the
//! project (the GPU kernels of the gpu-core issue take the same three arrays).

use faer::reborrow::ReborrowMut;
use faer::sparse::{SparseColMat, SymbolicSparseColMat};
use faer::{MatMut, MatRef};

use crate::util::real::Real;

/// Sparse matrix in CSR form: row `i` holds `col_idx[row_ptr[i]..row_ptr[i+1]]` (sorted,
/// unique) with values `values[..]` at the same positions.
#[derive(Clone, Debug, PartialEq)]
pub struct Csr {
    pub nrows: usize,
    pub ncols: usize,
    pub row_ptr: Vec<usize>,
    pub col_idx: Vec<u32>,
    pub values: Vec<f64>,
}

impl Csr {
    /// Builds a CSR matrix from `(row, col, value)` triplets; duplicates are summed.
    pub fn from_triplets(nrows: usize, ncols: usize, triplets: &[(u32, u32, f64)]) -> Csr {
        let mut counts = vec![0usize; nrows + 1];
        for &(r, _, _) in triplets {
            counts[r as usize + 1] += 1;
        }
        for i in 0..nrows {
            counts[i + 1] += counts[i];
        }
        let mut cols = vec![0u32; triplets.len()];
        let mut vals = vec![0f64; triplets.len()];
        let mut next = counts.clone();
        for &(r, c, v) in triplets {
            let p = next[r as usize];
            cols[p] = c;
            vals[p] = v;
            next[r as usize] += 1;
        }
        Self::from_buckets(nrows, ncols, &counts, &cols, &vals, None)
    }

    /// The graph Laplacian `Σ_e w_e (e_i − e_j)(e_i − e_j)ᵀ` of weighted edges `(i, j, w)`
    /// (an edge may repeat: its weights add): `−w` off the diagonal, the sum of the incident
    /// weights on it (rows without an edge stay empty), columns sorted. The same matrix as
    /// [`Self::from_triplets`] of the four triplets per edge, with a quarter of the entries to
    /// bucket (at 556k vertices, 3.3M half-edges instead of 13.3M triplets).
    pub fn laplacian_from_edges(n: usize, edges: &[(u32, u32, f64)]) -> Csr {
        let mut counts = vec![0usize; n + 1];
        for &(i, j, _) in edges {
            counts[i as usize + 1] += 1;
            counts[j as usize + 1] += 1;
        }
        for i in 0..n {
            counts[i + 1] += counts[i];
        }
        let mut cols = vec![0u32; counts[n]];
        let mut vals = vec![0f64; counts[n]];
        let mut diag = vec![0f64; n];
        let mut next = counts.clone();
        for &(i, j, w) in edges {
            for (a, b) in [(i, j), (j, i)] {
                let p = next[a as usize];
                cols[p] = b;
                vals[p] = -w;
                next[a as usize] += 1;
                diag[a as usize] += w;
            }
        }
        Self::from_buckets(n, n, &counts, &cols, &vals, Some(&diag))
    }

    /// Row `i`'s entries are `cols/vals[counts[i]..counts[i + 1]]` (any order, duplicates
    /// allowed), plus `(i, diag[i])` in every non-empty row when `diag` is given: each row is
    /// sorted by column (stably) and its duplicates summed.
    fn from_buckets(
        nrows: usize,
        ncols: usize,
        counts: &[usize],
        cols: &[u32],
        vals: &[f64],
        diag: Option<&[f64]>,
    ) -> Csr {
        let mut row_ptr = Vec::with_capacity(nrows + 1);
        let mut col_idx = Vec::with_capacity(cols.len());
        let mut values = Vec::with_capacity(cols.len());
        row_ptr.push(0);
        let mut scratch: Vec<(u32, f64)> = Vec::new();
        for i in 0..nrows {
            scratch.clear();
            scratch.extend((counts[i]..counts[i + 1]).map(|p| (cols[p], vals[p])));
            if let Some(d) = diag {
                if !scratch.is_empty() {
                    scratch.push((i as u32, d[i]));
                }
            }
            scratch.sort_by_key(|e| e.0);
            let mut k = 0;
            while k < scratch.len() {
                let c = scratch[k].0;
                let mut s = 0.0;
                while k < scratch.len() && scratch[k].0 == c {
                    s += scratch[k].1;
                    k += 1;
                }
                col_idx.push(c);
                values.push(s);
            }
            row_ptr.push(col_idx.len());
        }
        Csr {
            nrows,
            ncols,
            row_ptr,
            col_idx,
            values,
        }
    }

    /// The symmetric permutation `P A Pᵀ`: row and column `i` of the result are row and
    /// column `fwd[i]` of `A` (`inv` is the inverse of `fwd`); columns stay sorted in each row.
    pub fn permuted(&self, fwd: &[usize], inv: &[usize]) -> Csr {
        assert!(self.nrows == self.ncols && fwd.len() == self.nrows && inv.len() == self.nrows);
        let mut row_ptr = Vec::with_capacity(self.nrows + 1);
        let mut col_idx = Vec::with_capacity(self.nnz());
        let mut values = Vec::with_capacity(self.nnz());
        row_ptr.push(0);
        let mut entries: Vec<(u32, f64)> = Vec::new();
        for &old in fwd {
            entries.clear();
            entries.extend(
                (self.row_ptr[old]..self.row_ptr[old + 1])
                    .map(|p| (inv[self.col_idx[p] as usize] as u32, self.values[p])),
            );
            entries.sort_unstable_by_key(|e| e.0);
            col_idx.extend(entries.iter().map(|e| e.0));
            values.extend(entries.iter().map(|e| e.1));
            row_ptr.push(col_idx.len());
        }
        Csr {
            nrows: self.nrows,
            ncols: self.ncols,
            row_ptr,
            col_idx,
            values,
        }
    }

    pub fn nnz(&self) -> usize {
        self.values.len()
    }

    /// Entry (i, j), zero when absent.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        let (a, b) = (self.row_ptr[i], self.row_ptr[i + 1]);
        match self.col_idx[a..b].binary_search(&(j as u32)) {
            Ok(p) => self.values[a + p],
            Err(_) => 0.0,
        }
    }

    /// `Y = A X` for a dense column-major `X` of any number of columns. Rows are split over
    /// threads; each row's non-zeros are read once per group of eight columns.
    pub fn mul_dense<T: Real>(&self, x: MatRef<'_, T>, mut y: MatMut<'_, T>) {
        assert_eq!(
            x.nrows(),
            self.ncols,
            "Csr::mul_dense: X has {} rows, A has {} columns",
            x.nrows(),
            self.ncols
        );
        assert_eq!(y.nrows(), self.nrows);
        assert_eq!(y.ncols(), x.ncols());
        let xs: Vec<&[T]> = (0..x.ncols())
            .map(|c| {
                x.col(c)
                    .try_as_col_major()
                    .expect("contiguous column")
                    .as_slice()
            })
            .collect();
        let mut ys: Vec<&mut [T]> = Vec::with_capacity(y.ncols());
        for c in 0..y.ncols() {
            let col = y
                .rb_mut()
                .col_mut(c)
                .try_as_col_major_mut()
                .expect("contiguous column")
                .as_slice_mut();
            // SAFETY: the columns of `y` are disjoint slices that live as long as `y`'s borrow.
            ys.push(unsafe { std::slice::from_raw_parts_mut(col.as_mut_ptr(), col.len()) });
        }
        const ROWS: usize = 4096;
        let nrows = self.nrows;
        // Split every output column into row blocks; block r of all columns goes to one task.
        let mut blocks: Vec<Vec<&mut [T]>> = (0..nrows.div_ceil(ROWS))
            .map(|_| Vec::with_capacity(ys.len()))
            .collect();
        for col in ys {
            for (r, part) in col.chunks_mut(ROWS).enumerate() {
                blocks[r].push(part);
            }
        }
        use rayon::prelude::*;
        blocks.par_iter_mut().enumerate().for_each(|(r, outs)| {
            let r0 = r * ROWS;
            let mut c = 0;
            while c < outs.len() {
                let w = (outs.len() - c).min(8);
                for i in 0..outs[c].len() {
                    let row = r0 + i;
                    let mut acc = [T::of(0.0); 8];
                    for p in self.row_ptr[row]..self.row_ptr[row + 1] {
                        let (a, j) = (T::of(self.values[p]), self.col_idx[p] as usize);
                        for t in 0..w {
                            acc[t] += a * xs[c + t][j];
                        }
                    }
                    for t in 0..w {
                        outs[c + t][i] = acc[t];
                    }
                }
                c += w;
            }
        });
    }

    /// `y = A x` for one vector.
    pub fn mul_vec_into(&self, x: &[f64], y: &mut [f64]) {
        for i in 0..self.nrows {
            let mut s = 0.0;
            for p in self.row_ptr[i]..self.row_ptr[i + 1] {
                s += self.values[p] * x[self.col_idx[p] as usize];
            }
            y[i] = s;
        }
    }

    pub fn mul_vec(&self, x: &[f64]) -> Vec<f64> {
        let mut y = vec![0.0; self.nrows];
        self.mul_vec_into(x, &mut y);
        y
    }

    /// `A + s D` for a diagonal `D` given as a vector (A square; every diagonal entry present
    /// or created).
    pub fn add_diagonal(&self, d: &[f64], s: f64) -> Csr {
        let mut t: Vec<(u32, u32, f64)> = Vec::with_capacity(self.nnz() + self.nrows);
        for i in 0..self.nrows {
            for p in self.row_ptr[i]..self.row_ptr[i + 1] {
                t.push((i as u32, self.col_idx[p], self.values[p]));
            }
            t.push((i as u32, i as u32, s * d[i]));
        }
        Csr::from_triplets(self.nrows, self.ncols, &t)
    }

    /// The largest |A_ij − A_ji|.
    pub fn asymmetry(&self) -> f64 {
        let mut worst = 0.0f64;
        for i in 0..self.nrows {
            for p in self.row_ptr[i]..self.row_ptr[i + 1] {
                let j = self.col_idx[p] as usize;
                worst = worst.max((self.values[p] - self.get(j, i)).abs());
            }
        }
        worst
    }

    /// The same matrix as a faer column-major sparse matrix. For a symmetric matrix the CSR
    /// arrays are also its CSC arrays.
    pub fn to_faer_symmetric(&self) -> SparseColMat<usize, f64> {
        assert_eq!(self.nrows, self.ncols);
        let sym = SymbolicSparseColMat::new_checked(
            self.nrows,
            self.ncols,
            self.row_ptr.clone(),
            None,
            self.col_idx.iter().map(|&c| c as usize).collect(),
        );
        SparseColMat::new(sym, self.values.clone())
    }

    /// `A + s D` (D diagonal, given as a vector) as a faer column-major sparse matrix, for a
    /// symmetric A: one pass over the values when every row holds its diagonal entry (a
    /// Laplacian's non-empty rows do), [`Self::add_diagonal`] then [`Self::to_faer_symmetric`]
    /// otherwise. The same matrix either way, entry for entry.
    pub fn to_faer_symmetric_shifted(&self, d: &[f64], s: f64) -> SparseColMat<usize, f64> {
        assert!(self.nrows == self.ncols && d.len() == self.nrows);
        let mut values = self.values.clone();
        for i in 0..self.nrows {
            let (a, b) = (self.row_ptr[i], self.row_ptr[i + 1]);
            match self.col_idx[a..b].binary_search(&(i as u32)) {
                Ok(k) => values[a + k] += s * d[i],
                Err(_) => return self.add_diagonal(d, s).to_faer_symmetric(),
            }
        }
        let sym = SymbolicSparseColMat::new_checked(
            self.nrows,
            self.ncols,
            self.row_ptr.clone(),
            None,
            self.col_idx.iter().map(|&c| c as usize).collect(),
        );
        SparseColMat::new(sym, values)
    }

    /// Dense copy (tests and tiny matrices only).
    pub fn to_dense(&self) -> faer::Mat<f64> {
        let mut m = faer::Mat::zeros(self.nrows, self.ncols);
        for i in 0..self.nrows {
            for p in self.row_ptr[i]..self.row_ptr[i + 1] {
                m[(i, self.col_idx[p] as usize)] += self.values[p];
            }
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The one-pass shifted conversion equals `add_diagonal` then `to_faer_symmetric`, entry
    /// for entry, with every diagonal entry present and with one missing (the fallback).
    #[test]
    fn shifted_conversion_equals_add_diagonal() {
        let edges: Vec<(u32, u32, f64)> = (0..40u32)
            .map(|i| (i % 17, (i * 7 + 3) % 17, 0.25 + i as f64 / 40.0))
            .filter(|e| e.0 != e.1)
            .collect();
        let d: Vec<f64> = (0..18).map(|i| 1.0 + i as f64 * 0.1).collect();
        // 18 rows: vertex 17 has no edge (an empty row without a diagonal entry).
        for l in [
            Csr::laplacian_from_edges(17, &edges),
            Csr::laplacian_from_edges(18, &edges),
        ] {
            let n = l.nrows;
            let fast = l.to_faer_symmetric_shifted(&d[..n], 0.3);
            let slow = l.add_diagonal(&d[..n], 0.3).to_faer_symmetric();
            assert_eq!(
                fast.symbolic().col_ptr(),
                slow.symbolic().col_ptr(),
                "n {n}: column pointers"
            );
            assert_eq!(
                fast.symbolic().row_idx(),
                slow.symbolic().row_idx(),
                "n {n}: row indices"
            );
            assert_eq!(fast.val(), slow.val(), "n {n}: values");
        }
    }

    /// The edge builder equals the four triplets per edge through `from_triplets`, repeated
    /// edges, both orientations and an isolated vertex included.
    #[test]
    fn laplacian_from_edges_equals_the_triplet_assembly() {
        let rng = crate::util::rng::SplitMix64::new(7);
        let n = 200;
        let mut edges = Vec::new();
        for e in 0..900u64 {
            let i = (rng.uniform_pm1(2 * e).abs() * 198.0) as u32;
            let j = (rng.uniform_pm1(2 * e + 1).abs() * 198.0) as u32;
            if i != j {
                edges.push((i, j, 0.1 + rng.uniform_pm1(10_000 + e).abs()));
            }
        }
        edges.push((3, 5, 0.25));
        edges.push((5, 3, 0.5));
        let mut trip = Vec::new();
        for &(i, j, w) in &edges {
            trip.extend([(i, j, -w), (j, i, -w), (i, i, w), (j, j, w)]);
        }
        let a = Csr::laplacian_from_edges(n, &edges);
        let b = Csr::from_triplets(n, n, &trip);
        assert_eq!(a.row_ptr, b.row_ptr);
        assert_eq!(a.col_idx, b.col_idx);
        for (x, y) in a.values.iter().zip(&b.values) {
            assert!((x - y).abs() <= 1e-13 * (1.0 + y.abs()), "{x} vs {y}");
        }
        // Rows without an edge stay empty, as in the triplet assembly.
        assert_eq!(a.row_ptr[n] - a.row_ptr[n - 1], 0);
        assert!((a.get(3, 5) + 0.75).abs() < 1e-15);
    }
}
