//! The shift-invert operator `(L + σM)⁻¹` through faer's sparse supernodal Cholesky (AMD
//! ordering). `σ > 0` (a small negative shift of the spectrum, as scipy's `sigma=-σ`) makes the
//! PSD, singular-by-constants `L` positive definite.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, LltRef, SymbolicCholesky,
    SymbolicCholeskyRaw, SymmetricOrdering,
};
use faer::sparse::linalg::SupernodalThreshold;
use faer::{Conj, MatMut, Par, Side};

use super::gram::RowBlock;
use super::supernodal_solve::SupernodalSolver;
use super::SpectrumError;
use crate::util::Csr;

/// A factorized `K = L + σM`.
pub struct ShiftInvert {
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    pub sigma: f64,
    /// Non-zeros of the Cholesky factor.
    pub factor_nnz: usize,
    /// The interleaved substitution for a supernodal factor (None: faer's simplicial solve).
    supernodal: Option<SupernodalSolver>,
}

impl ShiftInvert {
    pub fn new(laplacian: &Csr, mass: &[f64], sigma: f64) -> Result<Self, SpectrumError> {
        Self::with_threshold(laplacian, mass, sigma, SupernodalThreshold::AUTO)
    }

    /// As [`Self::new`], running `during(order)` on a second thread while the numeric
    /// factorization runs on this one (it is sequential, so the second core is otherwise idle).
    /// `order` is the fill-reducing order of a supernodal factor (`order[i]`: the original row
    /// that is row `i` of the factor; see [`Self::take_permuted_inputs`]), None for a simplicial
    /// one.
    pub fn new_while<T: Send>(
        laplacian: &Csr,
        mass: &[f64],
        sigma: f64,
        during: impl FnOnce(Option<&[usize]>) -> T + Send,
    ) -> Result<(Self, T), SpectrumError> {
        Self::build(laplacian, mass, sigma, SupernodalThreshold::AUTO, during)
    }

    /// As [`Self::new`], with faer's choice between the simplicial and the supernodal factor.
    fn with_threshold(
        laplacian: &Csr,
        mass: &[f64],
        sigma: f64,
        threshold: SupernodalThreshold,
    ) -> Result<Self, SpectrumError> {
        Ok(Self::build(laplacian, mass, sigma, threshold, |_| ())?.0)
    }

    fn build<T: Send>(
        laplacian: &Csr,
        mass: &[f64],
        sigma: f64,
        threshold: SupernodalThreshold,
        during: impl FnOnce(Option<&[usize]>) -> T + Send,
    ) -> Result<(Self, T), SpectrumError> {
        let clock = std::time::Instant::now();
        let k = laplacian.to_faer_symmetric_shifted(mass, sigma);
        let t_matrix = clock.elapsed().as_secs_f64();
        let params = CholeskySymbolicParams {
            supernodal_flop_ratio_threshold: threshold,
            ..Default::default()
        };
        let symbolic =
            factorize_symbolic_cholesky(k.symbolic(), Side::Lower, SymmetricOrdering::Amd, params)
                .map_err(|e| {
                    SpectrumError::Factorization(format!("symbolic analysis failed: {e:?}"))
                })?;
        let t_symbolic = clock.elapsed().as_secs_f64();
        let mut values = vec![0.0f64; symbolic.len_val()];
        // Sparse work stays sequential: on this 2-core machine faer's parallel sparse Cholesky
        // was several times slower (../shared/reference/platform.md).
        let par = Par::Seq;
        let mut buf = MemBuffer::try_new(
            symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
        )
        .map_err(|_| {
            SpectrumError::Factorization("out of memory for the Cholesky workspace".into())
        })?;
        let order: Option<Vec<usize>> = match symbolic.raw() {
            SymbolicCholeskyRaw::Supernodal(_) => Some(
                symbolic
                    .perm()
                    .map_or_else(|| (0..laplacian.nrows).collect(), |p| p.arrays().0.to_vec()),
            ),
            SymbolicCholeskyRaw::Simplicial(_) => None,
        };
        let (numeric, extra) = std::thread::scope(|s| {
            let helper = s.spawn(|| during(order.as_deref()));
            let numeric = symbolic.factorize_numeric_llt::<f64>(
                &mut values,
                k.as_ref(),
                Side::Lower,
                LltRegularization::default(),
                par,
                MemStack::new(&mut buf),
                Default::default(),
            );
            (
                numeric,
                helper
                    .join()
                    .expect("the task run during the factorization panicked"),
            )
        });
        numeric.map_err(|e| SpectrumError::Factorization(format!("L + σM is not positive definite ({e:?}); the Laplacian is not PSD or the mass has a zero")))?;
        let factor_nnz = values.len();
        if std::env::var_os("SPECTRALFLOW_DEBUG_EIGEN").is_some() {
            let t = clock.elapsed().as_secs_f64();
            eprintln!("factorization: matrix {t_matrix:.3} s, ordering + symbolic {:.3} s, numeric {:.3} s, factor non-zeros {factor_nnz}", t_symbolic - t_matrix, t - t_symbolic);
        }
        let supernodal = match symbolic.raw() {
            SymbolicCholeskyRaw::Supernodal(s) => Some(SupernodalSolver::new(
                s,
                symbolic.perm().map(|p| p.arrays().0),
            )),
            SymbolicCholeskyRaw::Simplicial(_) => None,
        };
        Ok((
            Self {
                symbolic,
                values,
                sigma,
                factor_nnz,
                supernodal,
            },
            extra,
        ))
    }

    /// `X ← K⁻¹ X` for a block of right-hand sides: the interleaved substitution of
    /// [`SupernodalSolver`] for a supernodal factor (at 556k vertices 100 ms for 8 right-hand
    /// sides where faer's solve took 165 ms on two threads), faer's for a simplicial one.
    pub fn solve_in_place(&self, rhs: MatMut<'_, f64>) {
        if let Some(sn) = &self.supernodal {
            sn.solve_in_place(&self.values, rhs);
            return;
        }
        self.solve_faer(rhs);
    }

    /// `W ← K⁻¹ W` for a block held by rows: in place, without copies, for a supernodal factor
    /// whose inputs come in its order ([`Self::take_permuted_inputs`]); through the column-major
    /// solve otherwise.
    pub fn solve_rows(&self, w: &mut RowBlock) {
        if let Some(sn) = self.supernodal.as_ref().filter(|s| s.is_prepermuted()) {
            for chunk in w.chunks_mut() {
                sn.solve_rows(&self.values, chunk);
            }
            return;
        }
        let mut x = w.to_mat();
        self.solve_in_place(x.as_mut());
        *w = RowBlock::from_cols(x.as_ref());
    }

    /// For the interleaved solve only: from now on right-hand sides are given and returned in
    /// the factor's (fill-reducing) order; returns that order (`perm[i]` = original row of row
    /// `i`). None (and no change) for a simplicial factor, whose solve is faer's.
    pub fn take_permuted_inputs(&mut self) -> Option<Vec<usize>> {
        self.supernodal.as_mut().map(|s| s.take_permuted_inputs())
    }

    /// faer's own solve.
    fn solve_faer(&self, rhs: MatMut<'_, f64>) {
        // Two halves of the block on two threads: each triangular solve is sequential (faer's
        // parallel sparse solve is slower here), but the halves are independent.
        if rhs.ncols() >= 2 {
            let h = rhs.ncols() / 2;
            let (a, b) = rhs.split_at_col_mut(h);
            std::thread::scope(|s| {
                s.spawn(|| self.solve_seq(a));
                self.solve_seq(b);
            });
            return;
        }
        self.solve_seq(rhs);
    }

    fn solve_seq(&self, rhs: MatMut<'_, f64>) {
        let par = Par::Seq;
        let mut buf = MemBuffer::new(
            self.symbolic
                .solve_in_place_scratch::<f64>(rhs.ncols(), par),
        );
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            rhs,
            par,
            MemStack::new(&mut buf),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::laplacian::{LaplacianOptions, Operators};
    use crate::mesh::shapes;
    use faer::Mat;

    /// The factor of an icosphere (level 4: 2,562 vertices; 6: 40,962, enough for the
    /// two-thread layout passes) squashed and bent, supernodal.
    fn factor_at(level: u32) -> (crate::util::Csr, Vec<f64>, ShiftInvert) {
        let (mut v, f) = shapes::icosphere(level);
        for p in &mut v {
            p[2] *= 0.6;
            p[0] += 0.1 * p[1] * p[1];
        }
        let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
        let si = ShiftInvert::with_threshold(
            &ops.laplacian,
            &ops.mass,
            0.05,
            SupernodalThreshold::FORCE_SUPERNODAL,
        )
        .unwrap();
        (ops.laplacian, ops.mass, si)
    }

    fn factor() -> (crate::util::Csr, Vec<f64>, ShiftInvert) {
        factor_at(4)
    }

    fn rhs(n: usize, cols: usize) -> Mat<f64> {
        Mat::from_fn(n, cols, |i, j| {
            ((i * 37 + j * 101) % 29) as f64 / 29.0 - 0.5 + (j as f64) * 0.01
        })
    }

    fn max_rel(a: &Mat<f64>, b: &Mat<f64>) -> f64 {
        let scale = (0..b.ncols())
            .flat_map(|j| (0..b.nrows()).map(move |i| (i, j)))
            .map(|(i, j)| b[(i, j)].abs())
            .fold(0.0, f64::max);
        (0..b.ncols())
            .flat_map(|j| (0..b.nrows()).map(move |i| (i, j)))
            .map(|(i, j)| (a[(i, j)] - b[(i, j)]).abs())
            .fold(0.0, f64::max)
            / scale
    }

    #[test]
    fn interleaved_solve_matches_faers_solve_and_the_system() {
        for (level, widths) in [(4, &[1usize, 3, 8, 13, 32][..]), (6, &[5, 8][..])] {
            check_against_faer(level, widths);
        }
    }

    fn check_against_faer(level: u32, widths: &[usize]) {
        let (l, mass, si) = factor_at(level);
        let sn = si.supernodal.as_ref().expect("a supernodal factor");
        assert!(
            sn.is_split(),
            "the test factor should be split between two threads"
        );
        let n = mass.len();
        for &cols in widths {
            let b = rhs(n, cols);
            let mut ours = b.clone();
            si.solve_in_place(ours.as_mut());
            let mut theirs = b.clone();
            si.solve_faer(theirs.as_mut());
            let diff = max_rel(&ours, &theirs);
            assert!(
                diff < 1e-11,
                "{cols} columns: differs from faer's solve by {diff:e}"
            );
            // (L + σM) x = b, independently of either solve: no worse than faer's.
            let residual = |x: &Mat<f64>| {
                let mut kx = Mat::<f64>::zeros(n, cols);
                l.mul_dense(x.as_ref(), kx.as_mut());
                for j in 0..cols {
                    for i in 0..n {
                        kx[(i, j)] += si.sigma * mass[i] * x[(i, j)];
                    }
                }
                max_rel(&kx, &b)
            };
            let (r_ours, r_faer) = (residual(&ours), residual(&theirs));
            assert!(
                r_ours < 1e-10 && r_ours < 4.0 * r_faer + 1e-14,
                "{cols} columns: residual of the system {r_ours:e} (faer's {r_faer:e})"
            );
        }
    }

    /// In the factor's order, the solve of the permuted right-hand side is the permuted solve.
    #[test]
    fn prepermuted_inputs_give_the_permuted_solution() {
        let (_, mass, mut si) = factor_at(6);
        let n = mass.len();
        let b = rhs(n, 8);
        let mut x = b.clone();
        si.solve_in_place(x.as_mut());
        let fwd = si.take_permuted_inputs().expect("a supernodal factor");
        assert!(
            fwd.iter().enumerate().any(|(i, &f)| i != f),
            "the fill-reducing order is not the identity"
        );
        let mut xp = Mat::from_fn(n, 8, |i, j| b[(fwd[i], j)]);
        si.solve_in_place(xp.as_mut());
        let back = Mat::from_fn(n, 8, |i, j| x[(fwd[i], j)]);
        let diff = max_rel(&xp, &back);
        assert!(diff < 1e-13, "prepermuted solve differs by {diff:e}");
        // The same solve on a block held by rows (in place, no copies): 8 and 13 columns.
        for cols in [8usize, 13] {
            let bp = Mat::from_fn(n, cols, |i, j| b[(fwd[i], j % 8)] * (1.0 + j as f64));
            let mut want = bp.clone();
            si.solve_in_place(want.as_mut());
            let mut rows = RowBlock::from_cols(bp.as_ref());
            si.solve_rows(&mut rows);
            let diff = max_rel(&rows.to_mat(), &want);
            assert!(diff < 1e-13, "{cols} columns by rows differ by {diff:e}");
        }
    }

    /// The task run during the numeric factorization sees the supernodal factor's order (the
    /// one the solver takes inputs in afterwards) and nothing for a simplicial factor; its
    /// result comes back.
    #[test]
    fn the_task_during_the_factorization_gets_the_factor_order() {
        let (l, mass, _) = factor();
        let (mut si, seen) = ShiftInvert::build(
            &l,
            &mass,
            0.05,
            SupernodalThreshold::FORCE_SUPERNODAL,
            |o| o.map(|o| o.to_vec()),
        )
        .unwrap();
        let order = si.take_permuted_inputs().expect("a supernodal factor");
        assert_eq!(seen.as_ref(), Some(&order));
        let (_, seen) = ShiftInvert::build(
            &l,
            &mass,
            0.05,
            SupernodalThreshold::FORCE_SIMPLICIAL,
            |o| o.map(|o| o.len()),
        )
        .unwrap();
        assert_eq!(seen, None);
    }

    /// Without prepermuted inputs a row block goes through the column-major solve.
    #[test]
    fn row_block_solve_in_the_callers_order() {
        let (_, mass, si) = factor();
        let b = rhs(mass.len(), 5);
        let mut want = b.clone();
        si.solve_in_place(want.as_mut());
        let mut rows = RowBlock::from_cols(b.as_ref());
        si.solve_rows(&mut rows);
        let diff = max_rel(&rows.to_mat(), &want);
        assert!(diff < 1e-14, "row block solve differs by {diff:e}");
    }

    #[test]
    fn plain_and_vector_kernels_agree() {
        let (_, mass, mut si) = factor();
        let b = rhs(mass.len(), 8);
        let mut fast = b.clone();
        si.solve_in_place(fast.as_mut());
        si.supernodal.as_mut().unwrap().use_plain_kernels();
        let mut plain = b.clone();
        si.solve_in_place(plain.as_mut());
        let diff = max_rel(&fast, &plain);
        assert!(diff < 1e-12, "plain and AVX2 kernels differ by {diff:e}");
    }

    #[test]
    fn repeated_solves_are_identical() {
        let (_, mass, si) = factor();
        let b = rhs(mass.len(), 8);
        let mut x1 = b.clone();
        si.solve_in_place(x1.as_mut());
        let mut x2 = b.clone();
        si.solve_in_place(x2.as_mut());
        assert!(x1 == x2, "the threaded solve is not deterministic");
    }
}
