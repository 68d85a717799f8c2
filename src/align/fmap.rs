//! Functional maps and point maps between two shapes: nearest neighbours in a descriptor or
//! spectral embedding, the streamed soft correspondence, ZoomOut refinement (Melzi et al.
//! 2019) and the least-squares functional map of descriptors with Laplacian commutativity.
//!
//! Throughout, `y` is the shape being mapped (the input) and `x` the target (the template); a
//! point map `p2p[i_y] = j_x`. A functional map `C` (k_y × k_x) carries functions on `x` to `y`:
//! `C = Φ_y⁺ Π Φ_x` for a (soft or hard) map `Π` (n_y × n_x, row-stochastic), `Φ⁺ = Φᵀ M`.

use faer::linalg::matmul::matmul;
use faer::linalg::solvers::Solve;
use faer::{Accum, Mat, MatRef, Par};
use rayon::prelude::*;

/// Rows divided by their Euclidean norm (`max(‖·‖, 1e-12)`).
pub fn normalize_rows(f: MatRef<'_, f64>) -> Mat<f64> {
    let norms: Vec<f64> = (0..f.nrows())
        .map(|i| {
            (0..f.ncols())
                .map(|j| f[(i, j)] * f[(i, j)])
                .sum::<f64>()
                .sqrt()
                .max(1e-12)
        })
        .collect();
    Mat::from_fn(f.nrows(), f.ncols(), |i, j| f[(i, j)] / norms[i])
}

/// How many rows of an `rows × cols` f64 block fit in `budget` bytes (at least 1).
/// The most queries [`nearest_rows`] scores in one block: 256 queries against a 4,700-vertex
/// template are 4.8 MB of f32 scores, near the cache they are scanned from.
const QUERY_BLOCK: usize = 256;

fn block_rows(cols: usize, budget: usize) -> usize {
    (budget / (8 * cols.max(1))).max(1)
}

/// For every row of `query` (n_q × d), the index of the nearest row of `base` (n_b × d) in
/// Euclidean distance. Exact brute force by blocked matrix products
/// (`‖q − b‖² = ‖b‖² − 2 q·b + const`), at most `budget` bytes of scores at a time.
pub fn nearest_rows(query: MatRef<'_, f64>, base: MatRef<'_, f64>, budget: usize) -> Vec<u32> {
    assert_eq!(
        query.ncols(),
        base.ncols(),
        "nearest_rows: {} vs {} columns",
        query.ncols(),
        base.ncols()
    );
    let nb = base.nrows();
    // Scores in f32 (twice the matmul throughput; distances are compared, not reported), the
    // winner re-checked in f64 among the candidates within f32 rounding of the best.
    let base32 = Mat::<f32>::from_fn(nb, base.ncols(), |i, j| base[(i, j)] as f32);
    let bn: Vec<f32> = (0..nb)
        .map(|j| {
            (0..base.ncols())
                .map(|c| base32[(j, c)] * base32[(j, c)])
                .sum()
        })
        .collect();
    let bn_max = bn.iter().cloned().fold(0.0, f32::max);
    // Queries in blocks of at most QUERY_BLOCK, each core scoring its share of the blocks into
    // one scratch of its own: a block's scores stay in cache for the scans, where one block of
    // all the queries was written and read from memory (158 MB for the horse against the
    // template, allocated per ZoomOut step).
    let threads = rayon::current_num_threads().max(1);
    let rows = block_rows(nb, 2 * budget / threads)
        .min(QUERY_BLOCK)
        .min(query.nrows().max(1));
    let d = base.ncols();
    let mut out = vec![0u32; query.nrows()];
    // One contiguous share of the blocks per thread, each with one scratch for its blocks.
    let share = query.nrows().div_ceil(threads).div_ceil(rows).max(1) * rows;
    out.par_chunks_mut(share)
        .enumerate()
        .for_each(|(si, part)| {
            // Scores stored base × query (column-major), so each query's scores are contiguous.
            let mut scores = Mat::<f32>::zeros(nb, rows);
            for (bi, chunk) in part.chunks_mut(rows).enumerate() {
                let r0 = si * share + bi * rows;
                let r = chunk.len();
                // The block's queries as columns (an owned d × r matrix: faer's f32 product runs
                // 1.2× faster on it than on the transposed view of r × d rows).
                let qt = Mat::<f32>::from_fn(d, r, |j, i| query[(r0 + i, j)] as f32);
                let mut s = scores.as_mut().subcols_mut(0, r);
                matmul(
                    s.as_mut(),
                    Accum::Replace,
                    base32.as_ref(),
                    qt.as_ref(),
                    1.0f32,
                    Par::Seq,
                );
                let s = s.as_ref();
                for (i, o) in chunk.iter_mut().enumerate() {
                    let qn: f32 = qt.col(i).iter().map(|x| x * x).sum();
                    let col = s.col(i).try_as_col_major().expect("contiguous").as_slice();
                    let best = min_score(&bn, col);
                    // f32 rounding of ‖q − b‖² is about 1e-6 · (‖q‖² + ‖b‖²): re-rank those in f64.
                    let slack = 4e-6 * (qn + bn_max) + 1e-30;
                    let mut exact = (f64::INFINITY, 0u32);
                    for (j, (&b, &x)) in bn.iter().zip(col).enumerate() {
                        if b - 2.0 * x <= best + slack {
                            let e: f64 = (0..d)
                                .map(|c| (query[(r0 + i, c)] - base[(j, c)]).powi(2))
                                .sum();
                            if e < exact.0 {
                                exact = (e, j as u32);
                            }
                        }
                    }
                    *o = exact.1;
                }
            }
        });
    out
}

/// `min_j bn[j] − 2 col[j]`, eight lanes at a time (the compare-and-select form vectorizes;
/// `f32::min`'s NaN rule does not).
fn min_score(bn: &[f32], col: &[f32]) -> f32 {
    let mut lanes = [f32::INFINITY; 8];
    let (b8, c8) = (bn.chunks_exact(8), col.chunks_exact(8));
    let (bt, ct) = (b8.remainder(), c8.remainder());
    for (b, c) in b8.zip(c8) {
        for l in 0..8 {
            let v = b[l] - 2.0 * c[l];
            lanes[l] = if v < lanes[l] { v } else { lanes[l] };
        }
    }
    let mut best = f32::INFINITY;
    for v in lanes
        .into_iter()
        .chain(bt.iter().zip(ct).map(|(&b, &c)| b - 2.0 * c))
    {
        if v < best {
            best = v;
        }
    }
    best
}

/// `C = Φ_y⁺ Φ_x[p2p]` (k_y × k_x) for a point map `p2p` (y → x).
pub fn p2p_to_fmap(
    p2p: &[u32],
    phi_y: MatRef<'_, f64>,
    mass_y: &[f64],
    phi_x: MatRef<'_, f64>,
) -> Mat<f64> {
    let (ny, kx) = (phi_y.nrows(), phi_x.ncols());
    assert_eq!(p2p.len(), ny);
    let pulled = Mat::from_fn(ny, kx, |i, j| mass_y[i] * phi_x[(p2p[i] as usize, j)]);
    let mut c = Mat::<f64>::zeros(phi_y.ncols(), kx);
    matmul(
        c.as_mut(),
        Accum::Replace,
        phi_y.transpose(),
        pulled.as_ref(),
        1.0,
        Par::rayon(0),
    );
    c
}

/// The orthogonal matrix nearest to `c` in the Frobenius norm (its polar factor): with
/// `C = U Σ Vᵀ`, `Q = U Vᵀ`. For `C = Φ_y⁺ Π Φ_x` on M-orthonormal bases, `Φ_y Q` is the
/// M-orthonormal basis of `Φ_y`'s span nearest to `Φ_y C` (orthogonal Procrustes), so it spans
/// every direction equally however ill-conditioned `C` is. `None` when the SVD fails or `c`
/// holds a non-finite value.
pub fn nearest_orthogonal(c: MatRef<'_, f64>) -> Option<Mat<f64>> {
    if (0..c.nrows()).any(|i| (0..c.ncols()).any(|j| !c[(i, j)].is_finite())) {
        return None;
    }
    let svd = c.svd().ok()?;
    let q = svd.U() * svd.V().transpose();
    (0..q.nrows())
        .all(|i| (0..q.ncols()).all(|j| q[(i, j)].is_finite()))
        .then_some(q)
}

/// The point map (y → x) of a functional map `C` (k_y × k_x): `p2p[i] = argmin_j
/// ‖(Φ_x Cᵀ)[j] − Φ_y[i]‖`.
pub fn fmap_to_p2p(
    c: MatRef<'_, f64>,
    phi_y: MatRef<'_, f64>,
    phi_x: MatRef<'_, f64>,
    budget: usize,
) -> Vec<u32> {
    spectral_search(c, phi_y, phi_x, None, None, budget)
}

/// ZoomOut (Melzi et al. 2019): starting from `p2p` (y → x), alternate `C = Φ_y⁺ Φ_x[p2p]` on
/// the first `k` eigenfunctions and the spectral nearest-neighbour map, `k` growing from
/// `k_start` to `k_end` by `step` (the pyFM schedule: 30 → 100 by 5 in the ULRSSM README).
pub fn zoomout(
    p2p: &[u32],
    phi_y: MatRef<'_, f64>,
    mass_y: &[f64],
    phi_x: MatRef<'_, f64>,
    k_start: usize,
    k_end: usize,
    step: usize,
    budget: usize,
) -> Vec<u32> {
    zoomout_schedule(p2p, phi_y, mass_y, phi_x, k_start, k_end, step, |c| {
        fmap_to_p2p(c, phi_y, phi_x, budget)
    })
}

/// ZoomOut with an extrinsic term: as [`zoomout`], but each nearest-neighbour search runs on the
/// spectral embedding with the vertex positions appended, `[Φ_y | s·p_y]` against
/// `[Φ_x Cᵀ | s·p_x]`, where `p_y` are the input's positions already carried into the
/// template's frame (`p_x` the template's). `s = weight · rms‖Φ_y row‖ / rms‖p_y‖` at each `k`,
/// so `weight` is the positions' share of the embedding's size (0: [`zoomout`] exactly). The
/// intrinsic embedding cannot tell a long tail from a long neck on a crude template; the
/// positions, once the shapes are oriented alike, can.
#[allow(clippy::too_many_arguments)] // `zoomout`'s eight, and the two shapes' positions and their weight
pub fn zoomout_extrinsic(
    p2p: &[u32],
    phi_y: MatRef<'_, f64>,
    mass_y: &[f64],
    phi_x: MatRef<'_, f64>,
    k_start: usize,
    k_end: usize,
    step: usize,
    budget: usize,
    pos_y: &[[f64; 3]],
    pos_x: &[[f64; 3]],
    weight: f64,
) -> Vec<u32> {
    if weight <= 0.0 {
        return zoomout(p2p, phi_y, mass_y, phi_x, k_start, k_end, step, budget);
    }
    let ext = Extrinsic {
        pos_y,
        pos_x,
        weight,
    };
    zoomout_schedule(p2p, phi_y, mass_y, phi_x, k_start, k_end, step, |c| {
        spectral_search(c, phi_y, phi_x, None, Some(ext), budget)
    })
}

/// ZoomOut's schedule: `C` of the current map on the first `k` eigenfunctions, then the map
/// `search(C)`, `k` from `k_start` to `k_end` by `step`.
fn zoomout_schedule(
    p2p: &[u32],
    phi_y: MatRef<'_, f64>,
    mass_y: &[f64],
    phi_x: MatRef<'_, f64>,
    k_start: usize,
    k_end: usize,
    step: usize,
    mut search: impl FnMut(MatRef<'_, f64>) -> Vec<u32>,
) -> Vec<u32> {
    let kmax = phi_y.ncols().min(phi_x.ncols());
    let k_end = k_end.min(kmax);
    let mut k = k_start.min(k_end).max(1);
    let mut map = p2p.to_vec();
    loop {
        let c = p2p_to_fmap(&map, phi_y.subcols(0, k), mass_y, phi_x.subcols(0, k));
        map = search(c.as_ref());
        if k >= k_end {
            return map;
        }
        k = (k + step.max(1)).min(k_end);
    }
}

/// The soft functional map `C = Φ_y⁺ Π Φ_x` with `Π = softmax_rows(F̂_y F̂_xᵀ / τ)` (n_y × n_x,
/// cosine similarities of L2-normalized features), streamed over blocks of rows of `y` so that
/// at most `budget` bytes of `Π` exist at a time. Also returns each row's maximum probability
/// (a check on τ) and argmax (the nearest neighbour in feature space).
pub fn soft_fmap(
    feat_y: MatRef<'_, f64>,
    feat_x: MatRef<'_, f64>,
    tau: f64,
    phi_y: MatRef<'_, f64>,
    mass_y: &[f64],
    phi_x: MatRef<'_, f64>,
    budget: usize,
) -> (Mat<f64>, Vec<f64>, Vec<u32>) {
    let (ny, nx) = (feat_y.nrows(), feat_x.nrows());
    let (ky, kx) = (phi_y.ncols(), phi_x.ncols());
    let rows = block_rows(nx, budget).min(ny.max(1));
    let mut c = Mat::<f64>::zeros(ky, kx);
    let mut maxprob = vec![0.0; ny];
    let mut argmax = vec![0u32; ny];
    // Π's block stored transposed (x × y rows, column-major): each row of Π is contiguous.
    let mut p = Mat::<f64>::zeros(nx, rows);
    let mut pphi = Mat::<f64>::zeros(rows, kx);
    let mut r0 = 0;
    while r0 < ny {
        let r = rows.min(ny - r0);
        let mut pb = p.as_mut().subcols_mut(0, r);
        matmul(
            pb.as_mut(),
            Accum::Replace,
            feat_x,
            feat_y.subrows(r0, r).transpose(),
            1.0 / tau,
            Par::rayon(0),
        );
        // Row softmax exp(s − logsumexp(s)), in parallel over rows.
        let stats: Vec<(u32, f64)> = pb
            .as_mut()
            .col_iter_mut()
            .collect::<Vec<_>>()
            .into_par_iter()
            .map(|col| {
                let col = col
                    .try_as_col_major_mut()
                    .expect("contiguous")
                    .as_slice_mut();
                let mut best = (f64::NEG_INFINITY, 0u32);
                for (j, &v) in col.iter().enumerate() {
                    if v > best.0 {
                        best = (v, j as u32);
                    }
                }
                let mut z = 0.0;
                for v in col.iter_mut() {
                    *v = (*v - best.0).exp();
                    z += *v;
                }
                for v in col.iter_mut() {
                    *v /= z;
                }
                (best.1, 1.0 / z)
            })
            .collect();
        for (i, st) in stats.iter().enumerate() {
            argmax[r0 + i] = st.0;
            maxprob[r0 + i] = st.1;
        }
        let mut pp = pphi.as_mut().subrows_mut(0, r);
        matmul(
            pp.as_mut(),
            Accum::Replace,
            pb.as_ref().transpose(),
            phi_x,
            1.0,
            Par::rayon(0),
        );
        let my = Mat::from_fn(r, ky, |i, j| mass_y[r0 + i] * phi_y[(r0 + i, j)]);
        matmul(
            c.as_mut(),
            Accum::Add,
            my.transpose(),
            pp.as_ref(),
            1.0,
            Par::rayon(0),
        );
        r0 += r;
    }
    (c, maxprob, argmax)
}

/// The orientation operator of a descriptor `f` (Ren et al. 2018) in a spectral basis:
/// `O_f(g) = ⟨n × ∇f, ∇g⟩` per triangle, integrated against the hat functions and projected,
/// `O = Φᵀ W Φ` (k × k) with `W[v, i] = Σ_{t ∋ v, i} (A_t / 3) ⟨n_t × ∇f, ∇B_i⟩`. A map that
/// preserves orientation commutes with it (`C O_x ≈ O_y C`); a mirrored one anti-commutes.
pub fn orientation_operator(
    vertices: &[[f64; 3]],
    faces: &[[u32; 3]],
    f: &[f64],
    phi: MatRef<'_, f64>,
) -> Mat<f64> {
    use glam::DVec3;
    let n = vertices.len();
    let k = phi.ncols();
    let mut trip: Vec<(u32, u32, f64)> = Vec::with_capacity(faces.len() * 9);
    for t in faces {
        let p = t.map(|i| DVec3::from(vertices[i as usize]));
        let nrm = (p[1] - p[0]).cross(p[2] - p[0]);
        let a2 = nrm.length();
        if a2 <= 0.0 {
            continue;
        }
        let nu = nrm / a2;
        // ∇B_i = n × e_i / (2A), e_i the edge opposite corner i, counter-clockwise.
        let grad_b: [DVec3; 3] =
            std::array::from_fn(|i| nu.cross(p[(i + 2) % 3] - p[(i + 1) % 3]) / a2);
        let grad_f: DVec3 = (0..3).map(|i| grad_b[i] * f[t[i] as usize]).sum();
        let rot = nu.cross(grad_f);
        let area = 0.5 * a2;
        for &v in t {
            for i in 0..3 {
                trip.push((v, t[i], area / 3.0 * rot.dot(grad_b[i])));
            }
        }
    }
    let w = crate::util::Csr::from_triplets(n, n, &trip);
    let mut wphi = Mat::<f64>::zeros(n, k);
    w.mul_dense(phi, wphi.as_mut());
    phi.transpose() * wphi.as_ref()
}

/// The least-squares functional map (k × k) with descriptor preservation, Laplacian
/// commutativity and commutativity with pairs of operators `(O_x, O_y, w)` (orientation
/// operators, descriptor multiplication operators):
/// `min_C ‖C A − B‖² + w_lap ‖C Λ_x − Λ_y C‖² + Σ w ‖C O_x − O_y C‖²`.
/// All terms are quadratic, so the minimizer solves one k²×k² symmetric positive definite system
/// (normal equations in `vec C`, Kronecker products formed entry by entry).
pub fn lsq_fmap_commuting(
    a: MatRef<'_, f64>,
    b: MatRef<'_, f64>,
    evals_x: &[f64],
    evals_y: &[f64],
    w_lap: f64,
    commuting: &[(Mat<f64>, Mat<f64>, f64)],
) -> Mat<f64> {
    let k = a.nrows();
    assert_eq!(b.nrows(), k, "lsq_fmap_commuting: square maps only");
    let nn = k * k;
    let idx = |row: usize, col: usize| col * k + row; // vec(C), column-major
    let mut h = Mat::<f64>::zeros(nn, nn);
    let aat = a * a.transpose();
    let bat = b * a.transpose();
    let dn: f64 = (evals_y[..k].iter())
        .flat_map(|&y| evals_x[..k].iter().map(move |&x| (x - y).powi(4)))
        .sum();
    let dn = dn.sqrt().max(1e-300);
    // (A Aᵀ) ⊗ I and the diagonal Laplacian term.
    for ca in 0..k {
        for cb in 0..k {
            for i in 0..k {
                h[(idx(i, ca), idx(i, cb))] += aat[(ca, cb)];
            }
        }
    }
    for i in 0..k {
        for j in 0..k {
            h[(idx(i, j), idx(i, j))] += w_lap * (evals_x[j] - evals_y[i]).powi(2) / dn;
        }
    }
    // Σ_f GᵀG with G = O_xᵀ ⊗ I − I ⊗ O_y:
    // GᵀG = (O_x O_xᵀ) ⊗ I + I ⊗ (O_yᵀ O_y) − O_x ⊗ O_y − O_xᵀ ⊗ O_yᵀ.
    for (x, y, w_or) in commuting {
        let w_or = *w_or;
        let xxt = x * x.transpose();
        let yty = y.transpose() * y;
        for p in 0..k {
            for q in 0..k {
                for i in 0..k {
                    h[(idx(i, p), idx(i, q))] += w_or * xxt[(p, q)];
                    h[(idx(p, i), idx(q, i))] += w_or * yty[(p, q)];
                }
                let (xpq, xqp) = (x[(p, q)], x[(q, p)]);
                for i in 0..k {
                    for j in 0..k {
                        h[(idx(i, p), idx(j, q))] -= w_or * (xpq * y[(i, j)] + xqp * y[(j, i)]);
                    }
                }
            }
        }
    }
    let rhs = Mat::from_fn(nn, 1, |r, _| bat[(r % k, r / k)]);
    let tr: f64 = (0..nn).map(|r| h[(r, r)]).sum::<f64>() / nn as f64;
    for r in 0..nn {
        h[(r, r)] += 1e-10 * tr;
    }
    let sol = match h.as_ref().llt(faer::Side::Lower) {
        Ok(llt) => llt.solve(rhs.as_ref()),
        Err(_) => h.as_ref().partial_piv_lu().solve(rhs.as_ref()),
    };
    Mat::from_fn(k, k, |i, j| sol[(idx(i, j), 0)])
}

/// The multiplication operator of a descriptor in a spectral basis: `Φᵀ M diag(f) Φ` (k × k).
pub fn multiplication_operator(f: &[f64], mass: &[f64], phi: MatRef<'_, f64>) -> Mat<f64> {
    let mf = Mat::from_fn(phi.nrows(), phi.ncols(), |i, j| {
        mass[i] * f[i] * phi[(i, j)]
    });
    phi.transpose() * mf.as_ref()
}

/// A farthest-point sample of a point set: `index[s]` the sampled points, in the order they were
/// taken, and `cell[i]` the sample nearest point `i` (its Voronoi cell), in Euclidean distance.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub index: Vec<u32>,
    pub cell: Vec<u32>,
}

impl Sample {
    /// Each sample's weight: the sum of `w` over its cell.
    pub fn cell_sums(&self, w: &[f64]) -> Vec<f64> {
        let mut s = vec![0.0; self.index.len()];
        for (i, &c) in self.cell.iter().enumerate() {
            s[c as usize] += w[i];
        }
        s
    }
}

/// The `m` points of `points` taken farthest-first (Euclidean), from the point farthest from
/// the centroid; deterministic. `m ≥ points.len()` takes every point. O(n·m).
pub fn farthest_point_sample(points: &[[f64; 3]], m: usize) -> Sample {
    let n = points.len();
    let m = m.min(n);
    let mut index = Vec::with_capacity(m);
    let mut cell = vec![0u32; n];
    if m == 0 {
        return Sample { index, cell };
    }
    let c: [f64; 3] = std::array::from_fn(|d| points.iter().map(|p| p[d]).sum::<f64>() / n as f64);
    let d2 = |a: [f64; 3], b: [f64; 3]| (0..3).map(|d| (a[d] - b[d]).powi(2)).sum::<f64>();
    // (Ties, here and below, go to the lowest index.)
    let mut next = 0;
    for i in 1..n {
        if d2(points[i], c) > d2(points[next], c) {
            next = i;
        }
    }
    let mut dist = vec![f64::INFINITY; n];
    for s in 0..m {
        index.push(next as u32);
        let q = points[next];
        let mut far = (f64::NEG_INFINITY, 0usize);
        for (i, p) in points.iter().enumerate() {
            let e = d2(*p, q);
            if e < dist[i] {
                dist[i] = e;
                cell[i] = s as u32;
            }
            if dist[i] > far.0 {
                far = (dist[i], i);
            }
        }
        next = far.1;
    }
    Sample { index, cell }
}

/// ZoomOut's extrinsic term ([`zoomout_extrinsic`]): both shapes' positions, the input's
/// carried into the template's frame, and their weight.
#[derive(Clone, Copy, Debug)]
pub struct Extrinsic<'a> {
    pub pos_y: &'a [[f64; 3]],
    pub pos_x: &'a [[f64; 3]],
    pub weight: f64,
}

/// The nearest-neighbour search of one ZoomOut step with the map `c` (k_y × k_x): rows `rows_y`
/// of `Φ_y` (all rows when `None`) against the rows of `Φ_x Cᵀ`, both with the scaled positions
/// appended when `ext` is given (the scale from all of `Φ_y`'s rows, as [`zoomout_extrinsic`]).
fn spectral_search(
    c: MatRef<'_, f64>,
    phi_y: MatRef<'_, f64>,
    phi_x: MatRef<'_, f64>,
    rows_y: Option<&[u32]>,
    ext: Option<Extrinsic<'_>>,
    budget: usize,
) -> Vec<u32> {
    let (ky, kx) = (c.nrows(), c.ncols());
    if let Some(e) = ext {
        assert_eq!(
            (e.pos_y.len(), e.pos_x.len()),
            (phi_y.nrows(), phi_x.nrows()),
            "ZoomOut's extrinsic term: one position per row"
        );
    }
    let extra = if ext.is_some() { 3 } else { 0 };
    let s = ext.map_or(0.0, |e| {
        let rms = |rows: usize, norm2: &dyn Fn(usize) -> f64| {
            ((0..rows).map(norm2).sum::<f64>() / rows.max(1) as f64).sqrt()
        };
        let pos_rms = rms(e.pos_y.len(), &|i| e.pos_y[i].iter().map(|v| v * v).sum());
        let spec_rms = rms(phi_y.nrows(), &|i| {
            (0..ky).map(|j| phi_y[(i, j)] * phi_y[(i, j)]).sum()
        });
        e.weight * spec_rms / pos_rms.max(1e-300)
    });
    let mut emb = Mat::<f64>::zeros(phi_x.nrows(), ky + extra);
    matmul(
        emb.as_mut().subcols_mut(0, ky),
        Accum::Replace,
        phi_x.subcols(0, kx),
        c.transpose(),
        1.0,
        Par::rayon(0),
    );
    let row = |i: usize| rows_y.map_or(i, |r| r[i] as usize);
    let nq = rows_y.map_or(phi_y.nrows(), |r| r.len());
    let query = Mat::from_fn(nq, ky + extra, |i, j| {
        if j < ky {
            phi_y[(row(i), j)]
        } else {
            s * ext.expect("extrinsic").pos_y[row(i)][j - ky]
        }
    });
    if let Some(e) = ext {
        for (i, p) in e.pos_x.iter().enumerate() {
            for d in 0..3 {
                emb[(i, ky + d)] = s * p[d];
            }
        }
    }
    nearest_rows(query.as_ref(), emb.as_ref(), budget)
}

/// The weighted least-squares functional map on a sample of `y`: `C = argmin Σ_s w_s ‖Φ_y[y_s] C
/// − Φ_x[p2p_s]‖²` (k_y × k_x), the sampled form of `C = Φ_y⁺ Φ_x[p2p]` (with every vertex and
/// `w = M` the two are the same, `Φ_yᵀ M Φ_y = I`).
pub fn p2p_to_fmap_sampled(
    p2p: &[u32],
    rows_y: &[u32],
    w: &[f64],
    phi_y: MatRef<'_, f64>,
    phi_x: MatRef<'_, f64>,
) -> Mat<f64> {
    let (m, ky, kx) = (rows_y.len(), phi_y.ncols(), phi_x.ncols());
    assert!(
        p2p.len() == m && w.len() == m,
        "p2p_to_fmap_sampled: one entry per sample"
    );
    let a = Mat::from_fn(m, ky, |i, j| phi_y[(rows_y[i] as usize, j)]);
    let wa = Mat::from_fn(m, ky, |i, j| w[i] * a[(i, j)]);
    let b = Mat::from_fn(m, kx, |i, j| phi_x[(p2p[i] as usize, j)]);
    let mut g = wa.transpose() * a.as_ref();
    let r = wa.transpose() * b.as_ref();
    let tr: f64 = (0..ky).map(|i| g[(i, i)]).sum::<f64>() / ky.max(1) as f64;
    for i in 0..ky {
        g[(i, i)] += 1e-12 * tr;
    }
    match g.as_ref().llt(faer::Side::Lower) {
        Ok(llt) => llt.solve(r.as_ref()),
        Err(_) => g.as_ref().partial_piv_lu().solve(r.as_ref()),
    }
}

/// ZoomOut's schedule: `k` from `k_start` to `k_end` by `step`.
#[derive(Clone, Copy, Debug)]
pub struct Schedule {
    pub k_start: usize,
    pub k_end: usize,
    pub step: usize,
}

/// The exact ZoomOut, with the extrinsic term when `ext` is given ([`zoomout_extrinsic`]) and
/// without it otherwise ([`zoomout`]).
pub fn zoomout_with(
    p2p: &[u32],
    phi_y: MatRef<'_, f64>,
    mass_y: &[f64],
    phi_x: MatRef<'_, f64>,
    sch: Schedule,
    budget: usize,
    ext: Option<Extrinsic<'_>>,
) -> Vec<u32> {
    let Schedule {
        k_start,
        k_end,
        step,
    } = sch;
    match ext {
        Some(e) => zoomout_extrinsic(
            p2p, phi_y, mass_y, phi_x, k_start, k_end, step, budget, e.pos_y, e.pos_x, e.weight,
        ),
        None => zoomout(p2p, phi_y, mass_y, phi_x, k_start, k_end, step, budget),
    }
}

/// ZoomOut with its later steps on a sample of `y` (after Melzi et al. 2019 and pyFM's
/// `subsample`, but with the template left whole): the steps at `k < exact_below` run as
/// [`zoomout_with`] does, on every vertex; the following ones, but the last, make `C` from the
/// map of the sampled vertices `sample.index` only (the least squares of
/// [`p2p_to_fmap_sampled`], each sample weighted by its cell's mass) and search only their map,
/// against every template vertex; the last step maps every vertex from the last `C`. A sampled
/// step costs `m / n_y` of a full one, and the later steps are the costly ones (a search costs
/// ∝ k). `p2p` maps every vertex of `y`.
#[allow(clippy::too_many_arguments)] // `zoomout_with`'s seven, the sample and where it starts
pub fn zoomout_sampled(
    p2p: &[u32],
    sample: &Sample,
    exact_below: usize,
    phi_y: MatRef<'_, f64>,
    mass_y: &[f64],
    phi_x: MatRef<'_, f64>,
    sch: Schedule,
    budget: usize,
    ext: Option<Extrinsic<'_>>,
) -> Vec<u32> {
    let ext = ext.filter(|e| e.weight > 0.0);
    let kmax = phi_y.ncols().min(phi_x.ncols());
    let k_end = sch.k_end.min(kmax);
    let step = sch.step.max(1);
    let mut k = sch.k_start.min(k_end).max(1);
    // The exact steps below `exact_below` (the schedule's k's, as `zoomout_schedule` takes them).
    let mut last_exact = None;
    while k < exact_below.min(k_end) {
        last_exact = Some(k);
        k = (k + step).min(k_end);
    }
    let mut map = match last_exact {
        Some(k1) => {
            let exact = Schedule { k_end: k1, ..sch };
            zoomout_with(p2p, phi_y, mass_y, phi_x, exact, budget, ext)
        }
        None => p2p.to_vec(),
    };
    let rows = &sample.index;
    let w = sample.cell_sums(mass_y);
    map = rows.iter().map(|&i| map[i as usize]).collect();
    loop {
        let c = p2p_to_fmap_sampled(&map, rows, &w, phi_y.subcols(0, k), phi_x.subcols(0, k));
        if k >= k_end {
            return spectral_search(c.as_ref(), phi_y, phi_x, None, ext, budget);
        }
        map = spectral_search(c.as_ref(), phi_y, phi_x, Some(rows), ext, budget);
        k = (k + step).min(k_end);
    }
}
