//! Isometry restoration of generated motion in the spectral domain: real animals move almost
//! isometrically, so each generated frame's coefficients are pulled toward a locally rigid copy
//! of the first frame, staying close to the sample in vertex space. Two energies:
//! [`ArapRestoration`] (the default since session 13: ARAP on every edge of the mesh, with a
//! bound that lowers μ per motion only as far as needed) and [`restore_edge_lengths`] (below).
//!
//! Edge lengths: per frame, over `C` (k × 3), Gauss–Newton on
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
use glam::{DMat3, DQuat, DVec3};

/// Which energy the restoration lowers.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum IsometryKind {
    /// The first frame's lengths of 768 sampled edges ([`restore_edge_lengths`]; needs only the
    /// edge rows).
    EdgeLengths,
    /// The ARAP energy on every edge of the mesh ([`ArapRestoration`]; needs the mesh).
    Arap,
}

/// How [`restore_edge_lengths`] and [`ArapRestoration`] iterate.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct IsometryOptions {
    /// The energy restored.
    pub kind: IsometryKind,
    /// Weight μ of the displacement term (for the ARAP kind with a [`Self::target`]: the
    /// weakest, tried first).
    pub mu: f64,
    /// The ARAP kind's bound on a motion's mean ARAP energy: μ is lowered tenfold (at most four
    /// times) while the restored motion stays above it; 0: μ fixed.
    pub target: f64,
    /// The ARAP kind's bound for a motion the model drew crumpled ([`Self::bound_for`]): a
    /// motion whose energy as drawn exceeds [`Self::onset`] is held tighter than
    /// [`Self::target`], down to this; 0 (or ≥ `target`): one bound for every motion.
    pub strict: f64,
    /// The energy as drawn above which the bound tightens from [`Self::target`] toward
    /// [`Self::strict`] (inversely with the energy).
    pub onset: f64,
    /// [`Self::onset`] for a motion whose condition was held in the training range
    /// ([`crate::denoiser::diffusion::clamp_condition`] moved an entry of one of its windows'
    /// first frames): the body, or its pose, lies off the model's data, and a crumpled draw of it
    /// is held tighter sooner ([`Self::held`]).
    pub held_onset: f64,
    /// Gauss–Newton iterations per frame.
    pub iterations: usize,
    /// After the per-frame solves, the offsets from frame 0 are projected onto the `band` lowest
    /// temporal frequencies ([`crate::denoiser::model::band_projection`]; 0: not), which removes
    /// the frame-to-frame jitter independent solves add (real windows keep 99.9% of their energy
    /// in the lowest 10 of 25). Frame 0 is kept as it is.
    pub band: usize,
}

impl IsometryOptions {
    /// The ARAP kind's bound for a motion of mean ARAP energy `drawn` as the model drew it:
    /// [`Self::target`] up to [`Self::onset`], then `target · onset / drawn`, never below
    /// [`Self::strict`]. A model on its training species draws nearly rigid motion (the shipped
    /// model's in-distribution samples: 97% below 0.1, median 0.014) and its motion is left
    /// free up to `target`; a crumpled draw (on bodies from no training source half the samples
    /// exceed 0.2) says the model is off its data, and its restored motion is held near the
    /// rigidity of real motion. Defaults: target 0.03 (0.06 before O1), strict 0.02, onset 0.1
    /// (docs/evaluation.md "Holding crumpled draws tighter", "The shipped model").
    pub fn bound_for(&self, drawn: f64) -> f64 {
        if self.strict <= 0.0
            || self.strict >= self.target
            || self.onset <= 0.0
            || drawn <= self.onset
        {
            return self.target;
        }
        (self.target * self.onset / drawn).clamp(self.strict, self.target)
    }

    /// The options for a motion whose condition was held in range: [`Self::held_onset`] in
    /// place of the onset. Default 0.05 (docs/evaluation.md "Holding bodies off the data tighter"): every
    /// farm file's ARAP within 3× of its real motion's, while a body whose rest pose lies in
    /// range (the demo's, the training Horse's) draws from it exactly as before; some training
    /// windows open on poses that are held too (in distribution recognition 0.96× → 0.93× its
    /// windows').
    pub fn held(&self) -> IsometryOptions {
        IsometryOptions {
            onset: self.held_onset,
            ..*self
        }
    }
}

impl Default for IsometryOptions {
    fn default() -> Self {
        Self {
            kind: IsometryKind::Arap,
            mu: 10.0,
            target: 0.03,
            strict: 0.02,
            onset: 0.1,
            held_onset: 0.05,
            iterations: 6,
            band: 10,
        }
    }
}

/// The restored energy of the motion before and after: the RMS relative edge-length error
/// ([`IsometryKind::EdgeLengths`]) or the mean normalized ARAP energy of frames `1..`
/// ([`IsometryKind::Arap`]).
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct IsometryReport {
    pub before: f64,
    pub after: f64,
    /// The weight the ARAP kind ended with (see [`ArapRestoration::restore`]).
    pub mu: Option<f64>,
}

/// What a restoration did to a set of motions: the mean energy before and after, the share of
/// motions at each final μ (the ARAP kind), and each motion's energy before, in order.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct IsometrySummary {
    pub motions: usize,
    pub before: f64,
    pub after: f64,
    /// `(μ, motions)`, ascending μ.
    pub final_mu: Vec<(f64, usize)>,
    pub before_each: Vec<f64>,
}

impl IsometrySummary {
    pub fn of(reports: &[IsometryReport]) -> Self {
        let n = reports.len().max(1) as f64;
        let mut final_mu: Vec<(f64, usize)> = Vec::new();
        for r in reports {
            if let Some(mu) = r.mu {
                match final_mu
                    .iter_mut()
                    .find(|(m, _)| (m / mu - 1.0).abs() < 1e-9)
                {
                    Some(e) => e.1 += 1,
                    None => final_mu.push((mu, 1)),
                }
            }
        }
        final_mu.sort_by(|a, b| a.0.total_cmp(&b.0));
        IsometrySummary {
            motions: reports.len(),
            before: reports.iter().map(|r| r.before).sum::<f64>() / n,
            after: reports.iter().map(|r| r.after).sum::<f64>() / n,
            final_mu,
            before_each: reports.iter().map(|r| r.before).collect(),
        }
    }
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
            before,
            after: before,
            mu: None,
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
        before,
        after: edge_length_error(rows, c0, delta),
        mu: None,
    }
}

/// Local–global ARAP restoration of generated motion on the full mesh (Sorkine & Alexa 2007,
/// solved in the spectral basis): per frame, over `C` (k × 3) with `x = φ̃ C`,
///
/// `E(C) = Σ_i Σ_{j∈N(i)} w_ij ‖(x_i − x_j) − R_i (p_i − p_j)‖² / s + μ · tr((C − Ĉ)ᵀ G (C − Ĉ)) / ℓ̄²`
///
/// with `p = φ̃ C₀` the first frame, `w` its clamped cotangent weights, `s = Σ w ‖p_i − p_j‖²`
/// (the first term is [`crate::eval::metrics::Arap`]'s energy, the measure `eval` reports),
/// `ℓ̄²` the mean squared edge length of `p` and `G = φ̃ᵀMφ̃ / area`. The local step fits each
/// `R_i` (the polar factor of its one-ring's covariance, [`polar_rotation`]), the global step
/// solves the k × k system `(2 φ̃ᵀLφ̃ / s + μ G / ℓ̄²) C = φ̃ᵀ q / s + μ G Ĉ / ℓ̄²` (`L` the
/// weighted graph Laplacian, `q` the rotated rest edges gathered per vertex), factored per frame and
/// weight (k³/3 flops, nothing beside the local step); each step lowers `E`. Unlike [`restore_edge_lengths`] (768 sampled edge lengths) it sees every edge and the
/// angles between them, so the folds and shears that keep lengths are removed too.
pub struct ArapRestoration {
    /// `φ̃` row-major of the vertices the energy touches (its centres first, then their
    /// neighbours; nu × k).
    basis: Vec<f64>,
    k: usize,
    /// Per centre, its neighbours (local indices) and weights (CSR).
    start: Vec<usize>,
    neighbour: Vec<u32>,
    weight: Vec<f64>,
    /// The first frame at the vertices the energy touches.
    rest: Vec<[f64; 3]>,
    scale: f64,
    /// ℓ̄², the mean squared edge length of the first frame.
    mean_l2: f64,
    /// `Σ w (φ̃_i − φ̃_j)ᵀ(φ̃_i − φ̃_j) / s` over the centres' pairs (`2 φ̃ᵀLφ̃ / s` on the whole mesh).
    stiffness: Mat<f64>,
    gram: Mat<f64>,
}

/// Vertices whose one-rings carry [`ArapRestoration`]'s energy at most: above it every
/// `⌈n / MAX_ARAP_CENTRES⌉`-th vertex is a centre (the motion lives in k smooth basis
/// functions, so a subsample of the rings sees it; the 1.1M-vertex benchmark mesh would
/// otherwise spend minutes here). Every mesh of the shared data sets is below it.
pub const MAX_ARAP_CENTRES: usize = 8192;

impl ArapRestoration {
    /// Prepares the motion from first-frame coefficients `c0` (`[k·3]`) on `faces`, with the
    /// aligned basis `basis` (n × k) and `gram` (k × k).
    pub fn new(
        basis: MatRef<'_, f64>,
        faces: &[[u32; 3]],
        gram: MatRef<'_, f64>,
        c0: &[f64],
    ) -> Self {
        let (n, k) = (basis.nrows(), basis.ncols());
        assert_eq!(c0.len(), 3 * k, "c0 must be k·3");
        let rest_all: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let mut p = [0.0; 3];
                for j in 0..k {
                    for d in 0..3 {
                        p[d] += basis[(i, j)] * c0[j * 3 + d];
                    }
                }
                p
            })
            .collect();
        let all = crate::eval::metrics::cotangent_edges(&rest_all, faces);
        // ℓ̄² over every edge, those whose clamped weight is 0 included.
        let mean_l2 = (all
            .iter()
            .map(|&(i, j, _)| {
                dot3(
                    sub3(rest_all[i as usize], rest_all[j as usize]),
                    sub3(rest_all[i as usize], rest_all[j as usize]),
                )
            })
            .sum::<f64>()
            / all.len().max(1) as f64)
            .max(1e-300);
        let stride = n.div_ceil(MAX_ARAP_CENTRES).max(1);
        // Directed pairs (centre, neighbour, w) of the positive-weight edges.
        let mut pairs: Vec<(u32, u32, f64)> = all
            .iter()
            .filter(|e| e.2 > 0.0)
            .flat_map(|&(i, j, w)| [(i, j, w), (j, i, w)])
            .filter(|p| p.0 as usize % stride == 0)
            .collect();
        pairs.sort_unstable_by_key(|p| (p.0, p.1));
        // Local numbering: centres first, then the neighbours not already numbered.
        let mut local = vec![u32::MAX; n];
        let mut order = Vec::new();
        for p in &pairs {
            if local[p.0 as usize] == u32::MAX {
                local[p.0 as usize] = order.len() as u32;
                order.push(p.0);
            }
        }
        let centres = order.len();
        for p in &pairs {
            if local[p.1 as usize] == u32::MAX {
                local[p.1 as usize] = order.len() as u32;
                order.push(p.1);
            }
        }
        let phi: Vec<f64> = order
            .iter()
            .flat_map(|&v| (0..k).map(move |j| basis[(v as usize, j)]))
            .collect();
        let rest: Vec<[f64; 3]> = order.iter().map(|&v| rest_all[v as usize]).collect();
        let mut start = vec![0usize; centres + 1];
        let (mut neighbour, mut weight) = (
            Vec::with_capacity(pairs.len()),
            Vec::with_capacity(pairs.len()),
        );
        let mut scale = 0.0;
        let mut stiffness = Mat::<f64>::zeros(k, k);
        let mut diff = vec![0.0; k];
        for &(i, j, w) in &pairs {
            let (li, lj) = (local[i as usize] as usize, local[j as usize] as usize);
            start[li + 1] += 1;
            neighbour.push(lj as u32);
            weight.push(w);
            let e = sub3(rest[li], rest[lj]);
            scale += w * dot3(e, e);
            for (c, d) in diff.iter_mut().enumerate() {
                *d = phi[li * k + c] - phi[lj * k + c];
            }
            for a in 0..k {
                let wa = w * diff[a];
                if wa == 0.0 {
                    continue;
                }
                for b in a..k {
                    stiffness[(a, b)] += wa * diff[b];
                }
            }
        }
        for c in 0..centres {
            start[c + 1] += start[c];
        }
        let scale = scale.max(1e-300);
        let stiffness = Mat::from_fn(k, k, |a, b| stiffness[(a.min(b), a.max(b))] / scale);
        ArapRestoration {
            basis: phi,
            k,
            start,
            neighbour,
            weight,
            rest,
            scale,
            mean_l2,
            stiffness,
            gram: gram.to_owned(),
        }
    }

    /// Centres of the energy (vertices whose one-ring it sums).
    pub fn centres(&self) -> usize {
        self.start.len() - 1
    }

    /// The factored system matrix `2 φ̃ᵀLφ̃ / s + μ G / ℓ̄²` and `μ / ℓ̄²`.
    fn system(&self, mu: f64) -> Option<(faer::linalg::solvers::Llt<f64>, f64)> {
        let mu_unit = mu / self.mean_l2;
        let k = self.k;
        let h = Mat::from_fn(k, k, |a, b| {
            self.stiffness[(a, b)] + mu_unit * self.gram[(a, b)]
        });
        Some((h.llt(Side::Lower).ok()?, mu_unit))
    }

    /// Vertices `φ̃ C` of coefficients `c` (`[k·3]`).
    fn decode(&self, c: &[f64]) -> Vec<[f64; 3]> {
        let k = self.k;
        self.basis
            .chunks_exact(k)
            .map(|row| {
                let mut p = [0.0; 3];
                for (j, &a) in row.iter().enumerate() {
                    p[0] += a * c[j * 3];
                    p[1] += a * c[j * 3 + 1];
                    p[2] += a * c[j * 3 + 2];
                }
                p
            })
            .collect()
    }

    /// The ARAP energy (first term of `E`) of vertices `x`; `rots` (one per vertex) come in as
    /// the starting guesses and leave as each vertex's best rotation.
    fn local(&self, x: &[[f64; 3]], rots: &mut [DQuat]) -> f64 {
        let mut e = 0.0;
        for (i, q) in rots.iter_mut().enumerate().take(self.centres()) {
            let ring = self.start[i]..self.start[i + 1];
            // A = Σ_j w (x_i − x_j)(p_i − p_j)ᵀ: its rotational (polar) factor maximizes tr(RᵀA),
            // the R with R (p_i − p_j) nearest (x_i − x_j).
            let mut a = DMat3::ZERO;
            for r in ring.clone() {
                let j = self.neighbour[r] as usize;
                let (p, b) = (
                    DVec3::from(sub3(self.rest[i], self.rest[j])),
                    DVec3::from(sub3(x[i], x[j])),
                );
                let w = self.weight[r];
                a.x_axis += b * (w * p.x);
                a.y_axis += b * (w * p.y);
                a.z_axis += b * (w * p.z);
            }
            if !ring.is_empty() {
                *q = polar_rotation(&a, *q);
            }
            let rot = DMat3::from_quat(*q);
            for r in ring {
                let j = self.neighbour[r] as usize;
                let (p, b) = (
                    DVec3::from(sub3(self.rest[i], self.rest[j])),
                    DVec3::from(sub3(x[i], x[j])),
                );
                e += self.weight[r] * (b - rot * p).length_squared();
            }
        }
        e / self.scale
    }

    /// Restores one frame with weight `mu`: `c` (`[k·3]`, absolute coefficients) is replaced by
    /// the result of `iterations` local–global steps from it, on `E` against `target` (the
    /// sample). `rots` (one per vertex) warm-start the local steps and leave as the rotations
    /// of the last one; returns the ARAP energy of `c` as it came.
    pub fn restore_frame(
        &self,
        c: &mut [f64],
        target: &[f64],
        mu: f64,
        iterations: usize,
        rots: &mut [DQuat],
    ) -> f64 {
        let (k, n) = (self.k, self.rest.len());
        let Some((chol, mu_unit)) = self.system(mu) else {
            return self.local(&self.decode(c), rots);
        };
        let gt: Vec<f64> = (0..k * 3)
            .map(|i| {
                (0..k)
                    .map(|b| self.gram[(i / 3, b)] * target[b * 3 + i % 3])
                    .sum::<f64>()
                    * mu_unit
            })
            .collect();
        let mut before = None;
        for _ in 0..iterations.max(1) {
            let e = self.local(&self.decode(c), rots);
            before.get_or_insert(e);
            if iterations == 0 {
                break;
            }
            // q_v = Σ_j w_vj R_v (p_v − p_j) − Σ_i w_iv R_i (p_i − p_v) over the centres' pairs.
            let mut q = vec![DVec3::ZERO; n];
            for (i, rot) in rots.iter().enumerate() {
                let rm = DMat3::from_quat(*rot);
                for r in self.start[i]..self.start[i + 1] {
                    let j = self.neighbour[r] as usize;
                    let s = rm * DVec3::from(sub3(self.rest[i], self.rest[j])) * self.weight[r];
                    q[i] += s;
                    q[j] -= s;
                }
            }
            let mut rhs = Mat::<f64>::zeros(k, 3);
            for (row, qv) in self.basis.chunks_exact(k).zip(&q) {
                for (a, &phi) in row.iter().enumerate() {
                    rhs[(a, 0)] += phi * qv.x;
                    rhs[(a, 1)] += phi * qv.y;
                    rhs[(a, 2)] += phi * qv.z;
                }
            }
            let rhs = Mat::from_fn(k, 3, |a, d| rhs[(a, d)] / self.scale + gt[a * 3 + d]);
            let sol = chol.solve(rhs);
            for a in 0..k {
                for d in 0..3 {
                    c[a * 3 + d] = sol[(a, d)];
                }
            }
        }
        before.unwrap_or(0.0)
    }

    /// Restores every frame after the first of `delta` (`[T · k·3]`, offsets from `c0`) in
    /// place (frames in parallel) with weight [`IsometryOptions::mu`]; while the motion's mean
    /// ARAP energy stays above its bound ([`IsometryOptions::bound_for`] the energy as drawn:
    /// [`IsometryOptions::target`] for a nearly rigid draw), again with μ ten times smaller (down
    /// to 10⁻⁴ μ), each level warm-started from the last and always against the sample. Then
    /// smooths in time as [`IsometryOptions::band`] says. Returns the mean ARAP energy of frames
    /// `1..` before and after, and the last μ.
    pub fn restore(&self, c0: &[f64], delta: &mut [f64], opts: &IsometryOptions) -> IsometryReport {
        use rayon::prelude::*;
        let m = c0.len();
        let frames = delta.len() / m;
        if frames < 2 {
            return IsometryReport::default();
        }
        let n = self.centres();
        let nf = (frames - 1) as f64;
        let targets: Vec<f64> = delta[m..]
            .iter()
            .enumerate()
            .map(|(i, d)| c0[i % m] + d)
            .collect();
        let mut coefs = targets.clone();
        let mut rots = vec![vec![DQuat::IDENTITY; n]; frames - 1];
        let mut mu = opts.mu;
        let mut before = None;
        loop {
            let (b, after): (f64, f64) = coefs
                .par_chunks_exact_mut(m)
                .zip(targets.par_chunks_exact(m))
                .zip(rots.par_iter_mut())
                .map(|((c, t), r)| {
                    let b = self.restore_frame(c, t, mu, opts.iterations, r);
                    (b, self.local(&self.decode(c), r))
                })
                .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
            let drawn = *before.get_or_insert(b / nf);
            let bound = opts.bound_for(drawn);
            if opts.target <= 0.0 || after / nf <= bound || mu <= opts.mu * 1.0001e-4 {
                break;
            }
            mu /= 10.0;
        }
        for (o, (c, i)) in delta[m..].iter_mut().zip(coefs.iter().zip(0..)) {
            *o = c - c0[i % m];
        }
        if opts.band > 0 && opts.band < frames {
            smooth_in_time(delta, m, opts.band);
        }
        let after: f64 = delta[m..]
            .par_chunks_exact(m)
            .zip(rots.par_iter_mut())
            .map(|(f, r)| {
                let c: Vec<f64> = c0.iter().zip(f).map(|(a, b)| a + b).collect();
                self.local(&self.decode(&c), r)
            })
            .sum();
        IsometryReport {
            before: before.unwrap_or(0.0),
            after: after / nf,
            mu: Some(mu),
        }
    }
}

/// The rotation nearest `a` in the Frobenius sense (its polar factor, the maximizer of
/// `tr(Rᵀa)`), by the iteration of Müller et al. 2016 ("A robust method to extract the
/// rotational part of deformations") from `guess`: each step turns `R` by the axis-angle
/// `Σ_c r_c × a_c / |Σ_c r_c · a_c|` (columns `r_c`, `a_c`). Warm-started from the last local
/// step's rotation it needs a few steps, against an SVD per vertex.
pub fn polar_rotation(a: &DMat3, guess: DQuat) -> DQuat {
    let mut q = guess;
    // Turns below 1e-9 rad are far under what ARAP's energy resolves; 24 steps bound the rare
    // slow case (a nearly flat one-ring).
    for _ in 0..24 {
        let r = DMat3::from_quat(q);
        let omega = r.x_axis.cross(a.x_axis) + r.y_axis.cross(a.y_axis) + r.z_axis.cross(a.z_axis);
        let denom = (r.x_axis.dot(a.x_axis) + r.y_axis.dot(a.y_axis) + r.z_axis.dot(a.z_axis))
            .abs()
            + 1e-300;
        let omega = omega / denom;
        let w = omega.length();
        if !(w > 1e-9) {
            break;
        }
        // Small turns (all but the first steps from a cold start) by the first-order quaternion
        // update, without trigonometry.
        let turn = if w < 0.05 {
            DQuat::from_xyzw(0.5 * omega.x, 0.5 * omega.y, 0.5 * omega.z, 1.0)
        } else {
            DQuat::from_axis_angle(omega / w, w)
        };
        q = (turn * q).normalize();
    }
    q
}

fn sub3(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
