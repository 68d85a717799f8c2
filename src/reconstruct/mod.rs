//! Regularized spectral reconstruction, paper §3.2 Eq. (3)–(5).
//!
//! For a basis `Φ` (n × k: the eigenbasis, later the aligned basis `φ̃`) and target frames
//! `V` (n × 3 each), the coefficients minimize
//!
//! `‖M^{1/2}(ΦĈ − V)‖² + λ_Lap · S(Ĉ) + λ_ℓ2 · ‖Ĉ‖²`
//!
//! with the smoothness term `S` chosen by [`SmoothnessTerm`]:
//! - [`SmoothnessTerm::MassNormalized`] (default): `‖M^{-1/2} L Φ Ĉ‖²`, the discrete
//!   `∫ |Δf|² dA`. It does not grow with the mesh resolution; for the exact eigenbasis its
//!   matrix `(LΦ)ᵀM⁻¹(LΦ)` is `Λ²`.
//! - [`SmoothnessTerm::Paper`]: `‖L Φ Ĉ‖²` as Eq. (3) writes it. `L`'s entries (cotangent
//!   weights) do not scale with the element size while `M`'s do, so the term depends on the
//!   resolution: with an M-orthonormal basis it is `ĈᵀΛ(ΦᵀM²Φ)ΛĈ`, proportional to the element
//!   area `h² ∝ 1/n` — the same λ_Lap smooths a 5k-vertex mesh about 100 times more than a
//!   500k-vertex one (measured in `tests/reconstruct.rs`).
//!
//! The normal matrix `A = ΦᵀMΦ + λ_Lap·S + λ_ℓ2·I` (k × k) does not depend on the frame: it is
//! factorized once (dense Cholesky, faer) and solves all frames at once (Eq. 4);
//! [`Reconstructor::decode`] is Eq. (5), `V̂ = ΦĈ`.

pub mod isometry;

use faer::linalg::matmul::matmul;
use faer::linalg::solvers::Solve;
use faer::{Accum, Mat, MatRef, Par, Side};

use crate::util::Csr;

/// Which smoothness term Eq. (3) uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SmoothnessTerm {
    /// `‖M^{-1/2} L Φ Ĉ‖²` (default).
    MassNormalized,
    /// `‖L Φ Ĉ‖²`, the paper's literal form.
    Paper,
}

impl SmoothnessTerm {
    pub fn name(self) -> &'static str {
        match self {
            SmoothnessTerm::MassNormalized => "mass-normalized",
            SmoothnessTerm::Paper => "paper",
        }
    }
}

/// Errors of the reconstruction.
#[derive(Debug, thiserror::Error)]
pub enum ReconstructError {
    #[error("reconstruction: the basis has {basis} rows but the frames have {frames} (vertex counts differ)")]
    Shape { basis: usize, frames: usize },
    #[error("reconstruction: the normal matrix is not positive definite (λ_ℓ2 = {0}; a rank-deficient basis needs λ_ℓ2 > 0)")]
    NotPositiveDefinite(f64),
}

/// The factorized normal equations of Eq. (4) for one basis.
pub struct Reconstructor {
    basis: Mat<f64>,
    mass: Vec<f64>,
    llt: faer::linalg::solvers::Llt<f64>,
    /// The normal matrix `A` (k × k).
    pub normal: Mat<f64>,
    /// The smoothness matrix `S` (k × k) before scaling by λ_Lap.
    pub smoothness: Mat<f64>,
}

impl Reconstructor {
    /// Builds and factorizes `A` for basis `Φ` (n × k), mass diagonal `M`, Laplacian `L`.
    pub fn new(
        basis: MatRef<'_, f64>,
        mass: &[f64],
        laplacian: &Csr,
        lambda_lap: f64,
        lambda_l2: f64,
        term: SmoothnessTerm,
    ) -> Result<Self, ReconstructError> {
        let (n, k) = (basis.nrows(), basis.ncols());
        if mass.len() != n || laplacian.nrows != n {
            return Err(ReconstructError::Shape {
                basis: n,
                frames: mass.len(),
            });
        }
        let mut mphi = basis.to_owned();
        scale_rows(&mut mphi, mass, 1.0);
        let mut gram = Mat::<f64>::zeros(k, k);
        matmul(
            gram.as_mut(),
            Accum::Replace,
            basis.transpose(),
            mphi.as_ref(),
            1.0,
            Par::Seq,
        );
        let mut lphi = Mat::<f64>::zeros(n, k);
        laplacian.mul_dense(basis, lphi.as_mut());
        let mut weighted = lphi.clone();
        if term == SmoothnessTerm::MassNormalized {
            let inv: Vec<f64> = mass.iter().map(|&m| 1.0 / m).collect();
            scale_rows(&mut weighted, &inv, 1.0);
        }
        let mut smooth = Mat::<f64>::zeros(k, k);
        matmul(
            smooth.as_mut(),
            Accum::Replace,
            lphi.as_ref().transpose(),
            weighted.as_ref(),
            1.0,
            Par::Seq,
        );
        let normal = Mat::<f64>::from_fn(k, k, |i, j| {
            let s = 0.5 * (smooth[(i, j)] + smooth[(j, i)]);
            let g = 0.5 * (gram[(i, j)] + gram[(j, i)]);
            g + lambda_lap * s + if i == j { lambda_l2 } else { 0.0 }
        });
        let llt = normal
            .llt(Side::Lower)
            .map_err(|_| ReconstructError::NotPositiveDefinite(lambda_l2))?;
        Ok(Self {
            basis: basis.to_owned(),
            mass: mass.to_vec(),
            llt,
            normal,
            smoothness: smooth,
        })
    }

    pub fn k(&self) -> usize {
        self.basis.ncols()
    }

    /// Coefficients `Ĉ` (k × c) for frames `V` (n × c: the x, y, z columns of every frame side
    /// by side), Eq. (4).
    pub fn coefficients(&self, frames: MatRef<'_, f64>) -> Result<Mat<f64>, ReconstructError> {
        if frames.nrows() != self.basis.nrows() {
            return Err(ReconstructError::Shape {
                basis: self.basis.nrows(),
                frames: frames.nrows(),
            });
        }
        let mut mv = frames.to_owned();
        scale_rows(&mut mv, &self.mass, 1.0);
        let mut b = Mat::<f64>::zeros(self.k(), frames.ncols());
        matmul(
            b.as_mut(),
            Accum::Replace,
            self.basis.as_ref().transpose(),
            mv.as_ref(),
            1.0,
            Par::Seq,
        );
        Ok(self.llt.solve(b.as_ref()))
    }

    /// `V̂ = Φ Ĉ`, Eq. (5).
    pub fn decode(&self, coeffs: MatRef<'_, f64>) -> Mat<f64> {
        let mut v = Mat::<f64>::zeros(self.basis.nrows(), coeffs.ncols());
        matmul(
            v.as_mut(),
            Accum::Replace,
            self.basis.as_ref(),
            coeffs,
            1.0,
            Par::Seq,
        );
        v
    }
}

fn scale_rows(x: &mut Mat<f64>, d: &[f64], s: f64) {
    for c in 0..x.ncols() {
        for i in 0..x.nrows() {
            x[(i, c)] *= s * d[i];
        }
    }
}

/// Per-vertex error statistics between two n × 3 position sets: `(rms, max)` of the
/// Euclidean distance.
pub fn vertex_errors(a: &[[f64; 3]], b: &[[f64; 3]]) -> (f64, f64) {
    let mut s = 0.0;
    let mut mx = 0.0f64;
    for (p, q) in a.iter().zip(b) {
        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        s += d * d;
        mx = mx.max(d);
    }
    ((s / a.len().max(1) as f64).sqrt(), mx)
}

/// Positions as an n × 3 matrix.
pub fn positions_to_mat(p: &[[f64; 3]]) -> Mat<f64> {
    Mat::from_fn(p.len(), 3, |i, j| p[i][j])
}

/// An n × 3 matrix as positions.
pub fn mat_to_positions(m: MatRef<'_, f64>) -> Vec<[f64; 3]> {
    (0..m.nrows())
        .map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]])
        .collect()
}
