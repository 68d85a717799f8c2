//! The k lowest eigenpairs of the generalized problem `L φ = λ M φ`.
//!
//! **Method.** Shift-invert block Lanczos (`lanczos.rs`) with a final polish on the pencil:
//! 1. `K = L + σM` is factorized once with faer's sparse Cholesky ([`shift_invert`]);
//!    `σ = 0.01 · 4π / area` unless given (the largest eigenvalues `μ = 1/(λ + σ)` of
//!    `A = K⁻¹M` belong to the smallest `λ` of the pencil, and `K` is positive definite although
//!    `L` is singular).
//! 2. Blocks of 8 vectors grow an M-orthonormal Krylov basis of `A` (full reorthogonalization);
//!    the projection coefficients give `T = VᵀMAV`, whose Ritz pairs and Arnoldi-relation
//!    residual estimates decide when to stop; a thick restart keeps the best `k + 4` Ritz
//!    vectors when the basis reaches `7k` vectors.
//! 3. The Ritz vectors are polished by one inverse-iteration step and a Rayleigh–Ritz on the
//!    pencil `(L, M)`; their true residuals `‖L x − λ M x‖ / ‖M x‖` must be at most
//!    `tol · max(1, λ_k)`.
//!
//! **Output.** `φ` is M-orthonormal (`φᵀMφ = I`, re-orthonormalized and Rayleigh–Ritz-rotated at
//! the end), eigenvalues ascending, deterministic for the same input (seeded start block,
//! sequential sparse arithmetic), and each eigenvector's sign fixed by [`fix_signs`]. No dense
//! n×n matrix is ever formed.

pub mod gram;
mod lanczos;
pub mod shift_invert;
mod supernodal_solve;

use std::time::Instant;

use faer::linalg::matmul::matmul;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, MatMut, MatRef, Par};

use crate::util::rng::SplitMix64;
use crate::util::Csr;
use shift_invert::ShiftInvert;

/// Errors of the eigensolver.
#[derive(Debug, thiserror::Error)]
pub enum SpectrumError {
    #[error("k = {k} eigenpairs were asked for, but the mesh has only {n} vertices after welding: choose k ≤ {n}")]
    TooManyEigenpairs { k: usize, n: usize },
    #[error("k must be at least 1")]
    ZeroK,
    #[error("sparse Cholesky factorization: {0}")]
    Factorization(String),
    #[error("dense eigendecomposition failed: {0}")]
    Dense(String),
    /// The iteration stopped (restart limit) before every residual met the tolerance.
    #[error("the eigensolver did not converge: max residual {max_residual:.1e} against the tolerance {tol:.0e} · max(1, λ_k) after {restarts} restarts. Meshes with very long, thin triangles (a huge polygon triangulated as a fan) defeat it: re-triangulate such faces (any remesher), or pass --best-effort to accept the basis as it is")]
    NotConverged {
        max_residual: f64,
        tol: f64,
        restarts: usize,
    },
}

/// Eigensolver settings.
#[derive(Clone, Debug)]
pub struct EigenOptions {
    /// Number of eigenpairs.
    pub k: usize,
    /// Convergence: every residual `‖Lφ − λMφ‖/‖Mφ‖ ≤ tol · max(1, λ_k)`.
    pub tol: f64,
    /// Krylov block size (0: automatic).
    pub block: usize,
    /// Largest basis before a restart (0: automatic).
    pub max_basis: usize,
    pub max_restarts: usize,
    /// Seed of the random start block.
    pub seed: u64,
    /// Shift σ of `L + σM` (None: `0.01 · 4π / area`).
    pub shift: Option<f64>,
    /// Smooth functions (n × s) to put first in the start block (the rest is seeded random):
    /// see [`smooth_start`]. They carry little high-frequency content, so fewer blocks are
    /// spent filtering it out.
    pub start: Option<Mat<f64>>,
    /// Return the basis even when the iteration did not converge (`SolveStats::converged`
    /// false, residuals above the tolerance) instead of [`SpectrumError::NotConverged`].
    pub best_effort: bool,
}

impl EigenOptions {
    /// `k` eigenpairs from a start block led by [`smooth_start`] of the (normalized) vertices —
    /// the pipeline's setting (about 10% fewer solves than a random start).
    pub fn smooth(k: usize, vertices: &[[f64; 3]]) -> Self {
        Self {
            k,
            start: Some(smooth_start(vertices, 4)),
            ..Default::default()
        }
    }
}

impl Default for EigenOptions {
    fn default() -> Self {
        Self {
            k: 32,
            tol: 1e-10,
            block: 0,
            max_basis: 0,
            max_restarts: 20,
            seed: 0x5eed_5eed,
            shift: None,
            start: None,
            best_effort: false,
        }
    }
}

/// What the solver did.
#[derive(Clone, Debug, Default)]
pub struct SolveStats {
    pub block: usize,
    pub basis: usize,
    pub blocks: usize,
    /// Right-hand sides solved with the Cholesky factor.
    pub solves: usize,
    pub restarts: usize,
    /// Blocks that skipped the whole-basis reorthogonalization pass (partial
    /// reorthogonalization, `lanczos.rs`).
    pub skipped_passes: usize,
    pub converged: bool,
    pub factor_nnz: usize,
    pub sigma: f64,
    pub seconds_factor: f64,
    pub seconds_iterate: f64,
}

/// The k lowest eigenpairs of `L φ = λ M φ`, M-orthonormal, ascending.
#[derive(Clone, Debug)]
pub struct Eigenbasis {
    pub values: Vec<f64>,
    /// n × k, column i is φ_i.
    pub vectors: Mat<f64>,
    /// `‖Lφ_i − λ_i Mφ_i‖₂ / ‖Mφ_i‖₂` per eigenpair.
    pub residuals: Vec<f64>,
    pub max_residual: f64,
    /// `max |φᵀMφ − I|`.
    pub orthonormality_error: f64,
    pub stats: SolveStats,
}

/// Computes the `opts.k` lowest eigenpairs of `L φ = λ M φ` (`mass` is M's diagonal).
pub fn eigenbasis(
    laplacian: &Csr,
    mass: &[f64],
    opts: &EigenOptions,
) -> Result<Eigenbasis, SpectrumError> {
    eigenbasis_with_progress(laplacian, mass, opts, &mut |_| {})
}

/// As [`eigenbasis`], calling `progress(fraction of the eigenpairs converged)` after each block.
pub fn eigenbasis_with_progress(
    laplacian: &Csr,
    mass: &[f64],
    opts: &EigenOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<Eigenbasis, SpectrumError> {
    let n = mass.len();
    let k = opts.k;
    if k == 0 {
        return Err(SpectrumError::ZeroK);
    }
    if k > n {
        return Err(SpectrumError::TooManyEigenpairs { k, n });
    }
    let area: f64 = mass.iter().sum();
    let sigma = opts
        .shift
        .unwrap_or(0.01 * 4.0 * std::f64::consts::PI / area.max(1e-300));
    let b = if opts.block > 0 { opts.block } else { 8 }.min(n);
    let maxm = if opts.max_basis > 0 {
        opts.max_basis
    } else {
        (7 * k).max(k + 8 * b)
    }
    .min(n)
    .max(k);
    let t0 = Instant::now();
    // With a supernodal factor the iteration runs in the factor's order (L and M permuted once,
    // the eigenvectors permuted back at the end): each solve then skips two random-access
    // passes over its block (22 of 100 ms at 556k vertices). The permuted operators are made on
    // the second core while the (sequential) numeric factorization runs.
    let (mut si, permuted) = ShiftInvert::new_while(laplacian, mass, sigma, |order| {
        order.map(|fwd| {
            let fwd = fwd.to_vec();
            let mut inv = vec![0usize; n];
            for (i, &f) in fwd.iter().enumerate() {
                inv[f] = i;
            }
            let l = laplacian.permuted(&fwd, &inv);
            let m: Vec<f64> = fwd.iter().map(|&f| mass[f]).collect();
            let start = opts
                .start
                .as_ref()
                .map(|s| Mat::from_fn(n, s.ncols(), |i, j| s[(fwd[i], j)]));
            (fwd, l, m, start)
        })
    })?;
    let seconds_factor = t0.elapsed().as_secs_f64();
    let debug = std::env::var_os("SPECTRALFLOW_DEBUG_EIGEN").is_some();
    if debug {
        eprintln!(
            "eigensolve: factorization {seconds_factor:.3} s (minor page faults so far {:?})",
            crate::util::alloc::minor_faults()
        );
    }
    let t1 = Instant::now();
    if let Some((fwd, ..)) = &permuted {
        let order = si.take_permuted_inputs().expect("a supernodal factor");
        debug_assert!(order == *fwd);
    }
    let mut stats = SolveStats {
        block: b,
        basis: maxm,
        sigma,
        factor_nnz: si.factor_nnz,
        seconds_factor,
        ..Default::default()
    };
    let polished = match &permuted {
        Some((fwd, l, m, start)) => {
            let params = lanczos::LanczosParams {
                k,
                block: b,
                max_basis: maxm,
                tol: opts.tol,
                max_restarts: opts.max_restarts,
                seed: opts.seed,
                start: start.as_ref(),
                rows: Some(fwd),
            };
            let p = lanczos::run(l, m, &si, &params, &mut stats, progress)?;
            let mut x = tall_zeros(n, p.x.ncols());
            for j in 0..p.x.ncols() {
                for (i, &f) in fwd.iter().enumerate() {
                    x[(f, j)] = p.x[(i, j)];
                }
            }
            lanczos::Polished { x, ..p }
        }
        None => {
            let params = lanczos::LanczosParams {
                k,
                block: b,
                max_basis: maxm,
                tol: opts.tol,
                max_restarts: opts.max_restarts,
                seed: opts.seed,
                start: opts.start.as_ref(),
                rows: None,
            };
            lanczos::run(laplacian, mass, &si, &params, &mut stats, progress)?
        }
    };
    stats.seconds_iterate = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let out = finish(laplacian, mass, polished, stats).and_then(|b| {
        match b.stats.converged || opts.best_effort {
            true => Ok(b),
            false => Err(SpectrumError::NotConverged {
                max_residual: b.max_residual,
                tol: opts.tol,
                restarts: b.stats.restarts,
            }),
        }
    });
    if debug {
        eprintln!(
            "eigensolve: iteration {:.3} s, finish {:.3} s",
            t1.elapsed().as_secs_f64() - t2.elapsed().as_secs_f64(),
            t2.elapsed().as_secs_f64()
        );
    }
    out
}

/// Start functions for [`EigenOptions::start`]: the constant and the coordinates `x, y, z`
/// of the (normalized) vertices, then `xy, yz, zx`, up to `count` columns. Together they cover
/// every parity class of the three mirror symmetries but one (`xyz`), which the random columns
/// of the start block supply.
pub fn smooth_start(vertices: &[[f64; 3]], count: usize) -> Mat<f64> {
    let f = |p: &[f64; 3], j: usize| match j {
        0 => 1.0,
        1 => p[0],
        2 => p[1],
        3 => p[2],
        4 => p[0] * p[1],
        5 => p[1] * p[2],
        _ => p[2] * p[0],
    };
    Mat::from_fn(vertices.len(), count.min(7), |i, j| f(&vertices[i], j))
}

/// The sign convention and the diagnostics. The vectors arrive M-orthonormal and rotated by
/// Rayleigh–Ritz on the pencil; should rounding have cost orthonormality (above 1e-12), they
/// are re-orthonormalized and rotated once more.
fn finish(
    laplacian: &Csr,
    mass: &[f64],
    p: lanczos::Polished,
    stats: SolveStats,
) -> Result<Eigenbasis, SpectrumError> {
    let lanczos::Polished {
        x: mut vectors,
        mut values,
        mut residuals,
    } = p;
    let mut orthonormality_error = orthonormality_error(vectors.as_ref(), mass);
    if orthonormality_error > 1e-12 {
        let n = vectors.nrows();
        let x = svqb(svqb(vectors, mass, 1e-14), mass, 1e-20);
        let k = x.ncols();
        let mut lx = tall_zeros(n, k);
        laplacian.mul_dense(x.as_ref(), lx.as_mut());
        let mut hk = Mat::<f64>::zeros(k, k);
        matmul(
            hk.as_mut(),
            Accum::Replace,
            x.as_ref().transpose(),
            lx.as_ref(),
            1.0,
            par_for(n),
        );
        let hs = Mat::<f64>::from_fn(k, k, |i, j| 0.5 * (hk[(i, j)] + hk[(j, i)]));
        let (vals, y) = dense_eigen(hs.as_ref())?;
        vectors = tall_zeros(n, k);
        matmul(
            vectors.as_mut(),
            Accum::Replace,
            x.as_ref(),
            y.as_ref(),
            1.0,
            par_for(n),
        );
        values = vals;
        residuals = self::residuals(laplacian, mass, vectors.as_ref(), &values);
        orthonormality_error = self::orthonormality_error(vectors.as_ref(), mass);
    }
    // A sign flip changes neither residuals nor orthonormality.
    fix_signs(vectors.as_mut(), mass);
    let max_residual = residuals.iter().cloned().fold(0.0, f64::max);
    Ok(Eigenbasis {
        values,
        vectors,
        residuals,
        max_residual,
        orthonormality_error,
        stats,
    })
}

/// The sign convention: each eigenvector is made to have a positive M-weighted third moment
/// `Σ M_ii φ_i³`; where that moment is negligible (`< 1e-6 · Σ M_ii |φ_i|³`, e.g. a mode
/// antisymmetric under a mirror symmetry of the shape), the entry of largest magnitude is made
/// positive, ties going to the lowest vertex index.
pub fn fix_signs(mut phi: MatMut<'_, f64>, mass: &[f64]) {
    for c in 0..phi.ncols() {
        let col = phi.rb().col(c);
        let mut m3 = 0.0;
        let mut a3 = 0.0;
        let mut best = (0usize, 0.0f64);
        for i in 0..col.nrows() {
            let v = col[i];
            m3 += mass[i] * v * v * v;
            a3 += mass[i] * (v * v * v).abs();
            if v.abs() > best.1 * (1.0 + 1e-9) {
                best = (i, v.abs());
            }
        }
        let positive = if m3.abs() > 1e-6 * a3 {
            m3 > 0.0
        } else {
            col[best.0] > 0.0
        };
        if !positive {
            for i in 0..col.nrows() {
                phi[(i, c)] = -phi[(i, c)];
            }
        }
    }
}

/// `‖L x_i − θ_i M x_i‖₂ / ‖M x_i‖₂` for each column.
pub fn residuals(laplacian: &Csr, mass: &[f64], x: MatRef<'_, f64>, theta: &[f64]) -> Vec<f64> {
    let mut lx = tall_zeros(x.nrows(), x.ncols());
    laplacian.mul_dense(x, lx.as_mut());
    residuals_from(lx.as_ref(), mass, x, theta)
}

/// As [`residuals`], with `L X` already computed.
pub(crate) fn residuals_from(
    lx: MatRef<'_, f64>,
    mass: &[f64],
    x: MatRef<'_, f64>,
    theta: &[f64],
) -> Vec<f64> {
    (0..x.ncols())
        .map(|c| {
            let xs = x
                .col(c)
                .try_as_col_major()
                .expect("contiguous column")
                .as_slice();
            let ls = lx
                .col(c)
                .try_as_col_major()
                .expect("contiguous column")
                .as_slice();
            // Eight interleaved partial sums: one running sum is bound by the adder's latency.
            let (mut r2, mut m2) = ([0.0f64; 8], [0.0f64; 8]);
            for ((x8, l8), m8) in xs.chunks(8).zip(ls.chunks(8)).zip(mass.chunks(8)) {
                for (q, ((&xi, &li), &mi)) in x8.iter().zip(l8).zip(m8).enumerate() {
                    let mx = mi * xi;
                    r2[q] += (li - theta[c] * mx).powi(2);
                    m2[q] += mx * mx;
                }
            }
            (r2.iter().sum::<f64>() / m2.iter().sum::<f64>().max(1e-300)).sqrt()
        })
        .collect()
}

/// `max |XᵀMX − I|`.
pub fn orthonormality_error(x: MatRef<'_, f64>, mass: &[f64]) -> f64 {
    let mut mx = x.to_owned();
    scale_rows(mx.as_mut(), mass);
    let mut g = Mat::<f64>::zeros(x.ncols(), x.ncols());
    matmul(
        g.as_mut(),
        Accum::Replace,
        x.transpose(),
        mx.as_ref(),
        1.0,
        par_for(x.nrows()),
    );
    let mut e = 0.0f64;
    for i in 0..g.nrows() {
        for j in 0..g.ncols() {
            e = e.max((g[(i, j)] - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    e
}

pub(crate) fn scale_rows(mut x: MatMut<'_, f64>, d: &[f64]) {
    for c in 0..x.ncols() {
        let col = x
            .rb_mut()
            .col_mut(c)
            .try_as_col_major_mut()
            .expect("contiguous column")
            .as_slice_mut();
        for (v, &s) in col.iter_mut().zip(d) {
            *v *= s;
        }
    }
}

/// Seeded uniform values in [−1, 1]: entry (i, j) is draw `j·n + rows[i]` (rows: identity when
/// None), so a permuted problem gets the permuted block.
pub(crate) fn random_block(n: usize, b: usize, seed: u64, rows: Option<&[usize]>) -> Mat<f64> {
    let rng = SplitMix64::new(seed);
    Mat::from_fn(n, b, |i, j| {
        rng.uniform_pm1((j * n + rows.map_or(i, |r| r[i])) as u64)
    })
}

/// Ascending eigenvalues and eigenvectors of a small symmetric matrix.
pub(crate) fn dense_eigen(h: MatRef<'_, f64>) -> Result<(Vec<f64>, Mat<f64>), SpectrumError> {
    use faer::linalg::evd::{self_adjoint_evd, self_adjoint_evd_scratch, ComputeEigenvectors};
    let n = h.nrows();
    // Sequential: these matrices are at most a few hundred wide, where threads cost more than
    // they bring on this 2-core machine.
    let par = Par::Seq;
    let mut s = faer::diag::Diag::<f64>::zeros(n);
    let mut u = Mat::<f64>::zeros(n, n);
    let mut buf = faer::dyn_stack::MemBuffer::new(self_adjoint_evd_scratch::<f64>(
        n,
        ComputeEigenvectors::Yes,
        par,
        Default::default(),
    ));
    self_adjoint_evd(
        h,
        s.as_mut(),
        Some(u.as_mut()),
        par,
        faer::dyn_stack::MemStack::new(&mut buf),
        Default::default(),
    )
    .map_err(|e| SpectrumError::Dense(format!("{e:?}")))?;
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| s[a].total_cmp(&s[b]));
    let theta = order.iter().map(|&i| s[i]).collect();
    let y = Mat::from_fn(n, n, |i, j| u[(i, order[j])]);
    Ok((theta, y))
}

/// SVQB (Stathopoulos & Wu 2002): `W ← W D Q Θ^{-1/2}` from the eigendecomposition of the
/// scaled Gram matrix `D WᵀMW D = Q Θ Qᵀ`, dropping eigenvalues below `drop · θ_max`.
pub(crate) fn svqb(w: Mat<f64>, mass: &[f64], drop: f64) -> Mat<f64> {
    let par = par_for(w.nrows());
    let (n, b) = (w.nrows(), w.ncols());
    if b == 0 {
        return w;
    }
    let mut mw = w.clone();
    scale_rows(mw.as_mut(), mass);
    let mut g = Mat::<f64>::zeros(b, b);
    matmul(
        g.as_mut(),
        Accum::Replace,
        w.as_ref().transpose(),
        mw.as_ref(),
        1.0,
        par,
    );
    let d: Vec<f64> = (0..b).map(|i| 1.0 / g[(i, i)].max(1e-300).sqrt()).collect();
    let gs = Mat::<f64>::from_fn(b, b, |i, j| 0.5 * (g[(i, j)] + g[(j, i)]) * d[i] * d[j]);
    let Ok((theta, q)) = dense_eigen(gs.as_ref()) else {
        return Mat::zeros(n, 0);
    };
    let tmax = theta.iter().cloned().fold(0.0, f64::max);
    // Largest eigenvalues first: the best-conditioned directions lead.
    let cols: Vec<usize> = (0..b)
        .rev()
        .filter(|&j| theta[j] > drop * tmax && theta[j] > 0.0)
        .collect();
    let t = Mat::<f64>::from_fn(b, cols.len(), |i, j| {
        d[i] * q[(i, cols[j])] / theta[cols[j]].sqrt()
    });
    let mut out = tall_zeros(n, cols.len());
    matmul(
        out.as_mut(),
        Accum::Replace,
        w.as_ref(),
        t.as_ref(),
        1.0,
        par,
    );
    out
}

/// Whether this CPU runs the AVX2 + FMA kernels of `supernodal_solve` and `gram` (detected at
/// run time; the plain Rust ones run elsewhere).
pub(crate) fn avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2")
        && std::arch::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Whether the CPU has AVX-512F (and AVX2 + FMA), detected once.
pub(crate) fn avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx512f") && avx2_fma();
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Threads pay off only on tall products (measured on the 2-core build machine); small meshes
/// stay sequential.
pub(crate) fn par_for(rows: usize) -> Par {
    if rows >= 20_000 {
        Par::rayon(0)
    } else {
        Par::Seq
    }
}

/// A zeroed n × k matrix whose memory is touched here, on one thread. A fresh allocation
/// first written inside a multi-threaded product page-faults from both threads at once, which
/// on the build machine's VM cost several times the product itself (1.6 s instead of 0.15 s for
/// the 556k × 32 Ritz vectors).
pub(crate) fn tall_zeros(n: usize, k: usize) -> Mat<f64> {
    Mat::from_fn(n, k, |_, _| 0.0)
}
