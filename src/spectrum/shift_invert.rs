//! The shift-invert operator `(L + σM)⁻¹` through faer's sparse supernodal Cholesky (AMD
//! ordering). `σ > 0` (a small negative shift of the spectrum, as scipy's `sigma=-σ`) makes the
//! PSD, singular-by-constants `L` positive definite.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{factorize_symbolic_cholesky, LltRef, SymbolicCholesky, SymmetricOrdering};
use faer::{Conj, MatMut, Par, Side};

use super::SpectrumError;
use crate::util::Csr;

/// A factorized `K = L + σ M`.
pub struct ShiftInvert {
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    pub sigma: f64,
    /// Non-zeros of the Cholesky factor.
    pub factor_nnz: usize,
}

impl ShiftInvert {
    pub fn new(laplacian: &Csr, mass: &[f64], sigma: f64) -> Result<Self, SpectrumError> {
        let k = laplacian.add_diagonal(mass, sigma).to_faer_symmetric();
        let symbolic = factorize_symbolic_cholesky(k.symbolic(), Side::Lower, SymmetricOrdering::Amd, Default::default())
            .map_err(|e| SpectrumError::Factorization(format!("symbolic analysis failed: {e:?}")))?;
        let mut values = vec![0.0f64; symbolic.len_val()];
        // Sparse work stays sequential: on this 2-core machine faer's parallel sparse Cholesky
        // was several times slower (../shared/reference/platform.md).
        let par = Par::Seq;
        let mut buf = MemBuffer::try_new(symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()))
            .map_err(|_| SpectrumError::Factorization("out of memory for the Cholesky workspace".into()))?;
        symbolic
            .factorize_numeric_llt::<f64>(&mut values, k.as_ref(), Side::Lower, LltRegularization::default(), par, MemStack::new(&mut buf), Default::default())
            .map_err(|e| SpectrumError::Factorization(format!("L + σM is not positive definite ({e:?}); the Laplacian is not PSD or the mass has a zero")))?;
        let factor_nnz = values.len();
        Ok(Self { symbolic, values, sigma, factor_nnz })
    }

    /// `X ← K⁻¹ X` for a block of right-hand sides.
    pub fn solve_in_place(&self, rhs: MatMut<'_, f64>) {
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
        let mut buf = MemBuffer::new(self.symbolic.solve_in_place_scratch::<f64>(rhs.ncols(), par));
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(Conj::No, rhs, par, MemStack::new(&mut buf));
    }
}
