//! Edge-length restoration of generated motion in the spectral domain: real animals move almost
//! isometrically, so each generated frame's coefficients are pulled to the nearest ones whose
//! decoded edges keep the first frame's lengths, staying close to the sample in vertex space.
//!
//! Per frame, over `C` (k × 3), Gauss–Newton on
//!
//! `E(C) = mean_e ((|R_e C| − ℓ⁰_e)/ℓ̄)² + μ · tr((C − Ĉ)ᵀ G (C − Ĉ)) / ℓ̄²`
//!
//! with `R` the edge rows `φ̃_i − φ̃_j` ([`crate::data::dataset::edge_rows`]), `ℓ⁰` the edge
//! lengths of the first frame, `ℓ̄` their mean, `Ĉ` the sampled coefficients and
//! `G = φ̃ᵀMφ̃ / area` (so the second term is the mean squared vertex displacement, in edge
//! lengths). `μ` trades isometry against fidelity to the sample: small μ keeps lengths, large μ
//! keeps the sample.

use faer::linalg::solvers::Solve;
use faer::{Mat, MatRef, Side};

/// How [`restore_edge_lengths`] iterates.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct IsometryOptions {
    /// Weight μ of the displacement term.
    pub mu: f64,
    /// Gauss–Newton iterations per frame.
    pub iterations: usize,
    /// After the per-frame solves, the offsets from frame 0 are projected onto the `band` lowest
    /// temporal frequencies ([`crate::denoiser::model::band_projection`]; 0: not), which removes
    /// the frame-to-frame jitter independent solves add (real windows keep 99.9% of their energy
    /// in the lowest 10 of 25). Frame 0 is kept as it is.
    pub band: usize,
}

impl Default for IsometryOptions {
    fn default() -> Self {
        Self {
            mu: 0.01,
            iterations: 6,
            band: 10,
        }
    }
}

/// The RMS relative edge-length error of the motion before and after.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct IsometryReport {
    pub edge_error_before: f64,
    pub edge_error_after: f64,
}

/// The vector `row · C` of one edge: `row` is its `k` entries `φ̃_i − φ̃_j`, `c` the `k × 3`
/// coefficients row-major.
pub fn edge_vector(row: &[f64], c: &[f64]) -> [f64; 3] {
    let mut v = [0.0; 3];
    for (j, &a) in row.iter().enumerate() {
        for d in 0..3 {
            v[d] += a * c[j * 3 + d];
        }
    }
    v
}

fn edge_vectors(rows: MatRef<'_, f64>, c: &[f64]) -> Vec<[f64; 3]> {
    let k = rows.ncols();
    let mut row = vec![0.0; k];
    (0..rows.nrows())
        .map(|e| {
            for (j, r) in row.iter_mut().enumerate() {
                *r = rows[(e, j)];
            }
            edge_vector(&row, c)
        })
        .collect()
}

/// Euclidean length of a 3-vector.
pub fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// RMS over frames after the first and edges of `(ℓ_e(t) − ℓ⁰_e)/ℓ̄`.
pub fn edge_length_error(rows: MatRef<'_, f64>, c0: &[f64], delta: &[f64]) -> f64 {
    let m = c0.len();
    let l0: Vec<f64> = edge_vectors(rows, c0).iter().map(norm).collect();
    let mean = (l0.iter().sum::<f64>() / l0.len().max(1) as f64).max(1e-300);
    let (mut s, mut n) = (0.0, 0usize);
    for f in delta.chunks_exact(m).skip(1) {
        let c: Vec<f64> = c0.iter().zip(f).map(|(a, b)| a + b).collect();
        for (v, l) in edge_vectors(rows, &c).iter().zip(&l0) {
            s += ((norm(v) - l) / mean).powi(2);
            n += 1;
        }
    }
    (s / n.max(1) as f64).sqrt()
}

/// Projects the offsets from frame 0 of `delta` (`[T · m]`) onto the `band` lowest temporal
/// frequencies with frame 0 fixed: `Δ_t ← Δ_0 + Σ_u P_tu (Δ_u − Δ_0)`.
pub fn smooth_in_time(delta: &mut [f64], m: usize, band: usize) {
    let t = delta.len() / m;
    let first = delta[..m].to_vec();
    let mut rel: Vec<f64> = delta
        .iter()
        .enumerate()
        .map(|(i, v)| v - first[i % m])
        .collect();
    crate::denoiser::model::band_limit(
        &mut rel,
        &crate::denoiser::model::band_projection(t, band),
        t,
        m,
    );
    // Frame 0 stays exactly as it is (row 0 of P is zero only up to rounding).
    for (i, (d, r)) in delta.iter_mut().zip(&rel).enumerate().skip(m) {
        *d = first[i % m] + r;
    }
}

/// Restores the first frame's edge lengths in every later frame of `delta` (`[T · k·3]`,
/// offsets from `c0`, `[k·3]`), in place. `rows` is `E × k`, `gram` `k × k`.
pub fn restore_edge_lengths(
    rows: MatRef<'_, f64>,
    gram: MatRef<'_, f64>,
    c0: &[f64],
    delta: &mut [f64],
    opts: &IsometryOptions,
) -> IsometryReport {
    let (k, m) = (rows.ncols(), c0.len());
    assert_eq!(m, 3 * k, "c0 must be k·3");
    let before = edge_length_error(rows, c0, delta);
    let ne = rows.nrows();
    if ne == 0 {
        return IsometryReport {
            edge_error_before: before,
            edge_error_after: before,
        };
    }
    let l0: Vec<f64> = edge_vectors(rows, c0).iter().map(norm).collect();
    let lbar = (l0.iter().sum::<f64>() / ne as f64).max(1e-300);
    let (we, wm) = (1.0 / (ne as f64 * lbar * lbar), opts.mu / (lbar * lbar));
    for f in delta.chunks_exact_mut(m).skip(1) {
        let target: Vec<f64> = c0.iter().zip(f.iter()).map(|(a, b)| a + b).collect();
        let mut c = target.clone();
        for _ in 0..opts.iterations {
            let vs = edge_vectors(rows, &c);
            // Normal equations H δ = −g of the Gauss–Newton model, unknowns ordered (j, d).
            let mut h = Mat::<f64>::zeros(m, m);
            let mut g = vec![0.0; m];
            let mut jrow = vec![0.0; m];
            for e in 0..ne {
                let l = norm(&vs[e]);
                if l < 1e-300 {
                    continue;
                }
                let r = l - l0[e];
                for j in 0..k {
                    for d in 0..3 {
                        jrow[j * 3 + d] = rows[(e, j)] * vs[e][d] / l;
                    }
                }
                for a in 0..m {
                    if jrow[a] == 0.0 {
                        continue;
                    }
                    g[a] += we * jrow[a] * r;
                    let ja = we * jrow[a];
                    for b in a..m {
                        h[(a, b)] += ja * jrow[b];
                    }
                }
            }
            for a in 0..k {
                for b in 0..k {
                    for d in 0..3 {
                        let (ia, ib) = (a * 3 + d, b * 3 + d);
                        if ib >= ia {
                            h[(ia, ib)] += wm * gram[(a, b)];
                        }
                        g[ia] += wm * gram[(a, b)] * (c[ib] - target[ib]);
                    }
                }
            }
            for a in 0..m {
                for b in 0..a {
                    h[(a, b)] = h[(b, a)];
                }
            }
            let Ok(chol) = h.llt(Side::Lower) else { break };
            let step = chol.solve(Mat::from_fn(m, 1, |i, _| -g[i]));
            for (ci, s) in c.iter_mut().zip(step.col(0).iter()) {
                *ci += s;
            }
        }
        for (o, (ci, c0i)) in f.iter_mut().zip(c.iter().zip(c0)) {
            *o = ci - c0i;
        }
    }
    let frames = delta.len() / m;
    if opts.band > 0 && opts.band < frames {
        smooth_in_time(delta, m, opts.band);
    }
    IsometryReport {
        edge_error_before: before,
        edge_error_after: edge_length_error(rows, c0, delta),
    }
}
