//! The Wave Kernel Signature (Aubry et al. 2011), "scaled" and L²(M)-normalized exactly as the
//! ULRSSM WKS models read it (`SPEC.md` §3). Sign-invariant: it uses only `φ_k²`.

use faer::{Mat, MatRef};

/// `count` WKS descriptors (n × count) from ascending eigenvalues `evals`, M-orthonormal
/// eigenvectors `evecs` (n × K) and the lumped mass.
///
/// Energies: `e_min = ln λ₁` (the second eigenvalue), `e_max = ln λ_{K−1}`,
/// `σ = 7 (e_max − e_min) / count`, the range shrunk by 2σ at both ends, `count` energies
/// evenly spaced (end points included); eigenpairs with `λ ≤ 1e-5` are left out;
/// `W[i,t] = Σ_k c_tk φ_k(i)² / Σ_k c_tk` with `c_tk = exp(−(E_t − ln λ_k)² / 2σ²)`; each column
/// then divided by its L²(M) norm.
pub fn wks(evals: &[f64], evecs: MatRef<'_, f64>, mass: &[f64], count: usize) -> Mat<f64> {
    let n = evecs.nrows();
    let kk = evals.len().min(evecs.ncols());
    assert!(kk >= 3, "wks: at least 3 eigenpairs are needed, got {kk}");
    let s: Vec<f64> = evals[..kk].iter().map(|l| l.abs()).collect();
    let (mut e_min, mut e_max) = (s[1].max(1e-300).ln(), s[kk - 1].max(1e-300).ln());
    let sigma = 7.0 * (e_max - e_min) / count as f64;
    e_min += 2.0 * sigma;
    e_max -= 2.0 * sigma;
    let keep: Vec<usize> = (0..kk).filter(|&k| evals[k] > 1e-5).collect();
    let energies: Vec<f64> = (0..count)
        .map(|t| {
            if count == 1 {
                e_min
            } else {
                e_min + (e_max - e_min) * t as f64 / (count - 1) as f64
            }
        })
        .collect();
    // c[t][k] and its row sums.
    let c: Vec<Vec<f64>> = energies
        .iter()
        .map(|&e| {
            keep.iter()
                .map(|&k| (-(e - evals[k].ln()).powi(2) / (2.0 * sigma * sigma)).exp())
                .collect()
        })
        .collect();
    let mut w = Mat::<f64>::zeros(n, count);
    let sq = Mat::from_fn(n, keep.len(), |i, j| evecs[(i, keep[j])].powi(2));
    let cmat = Mat::from_fn(keep.len(), count, |j, t| c[t][j]);
    faer::linalg::matmul::matmul(
        w.as_mut(),
        faer::Accum::Replace,
        sq.as_ref(),
        cmat.as_ref(),
        1.0,
        faer::Par::rayon(0),
    );
    for t in 0..count {
        let total: f64 = c[t].iter().sum();
        let inv = if total > 0.0 { 1.0 / total } else { 0.0 };
        let mut norm2 = 0.0;
        for i in 0..n {
            w[(i, t)] *= inv;
            norm2 += mass[i] * w[(i, t)] * w[(i, t)];
        }
        let inv = if norm2 > 0.0 { 1.0 / norm2.sqrt() } else { 0.0 };
        for i in 0..n {
            w[(i, t)] *= inv;
        }
    }
    w
}
