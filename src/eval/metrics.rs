//! The motion metrics of `spectralflow eval`, each a plain function of plain data.
//!
//! **Mesh-level** (paper Table 4), on decoded frames against the sequence's first frame:
//!
//! - [`Arap`]: the as-rigid-as-possible energy of Sorkine & Alexa (2007) of a frame `p'` against
//!   the rest `p` — `Σ_i Σ_{j∈N(i)} w_ij ‖(p'_i − p'_j) − R_i (p_i − p_j)‖²` with the cotangent
//!   weights `w_ij = ½(cot α_ij + cot β_ij)` of the rest mesh (clamped at 0: an obtuse pair's
//!   negative weight would reward distortion) and each vertex's best rotation `R_i` (Kabsch on
//!   its one-ring) — divided by `Σ_i Σ_j w_ij ‖p_i − p_j‖²`, so it is scale free: a uniform
//!   scaling by `s` costs `(s − 1)²`. A sequence's value is the mean over its frames after the
//!   first.
//! - [`rigid_rmse`]: the deformation magnitude — the RMS vertex distance between a frame and the
//!   first frame after the best rigid motion (Kabsch, no scaling) maps one onto the other.
//!
//! **Feature-level** (the action-to-motion protocol of Guo et al. 2020 and MDM, Tevet et al.
//! 2023), on the action recognizer's penultimate features:
//!
//! - [`frechet_distance`]: FID, `‖μ_a − μ_b‖² + tr(Σ_a + Σ_b − 2 (Σ_a^{½} Σ_b Σ_a^{½})^{½})`
//!   of two feature sets (Gaussians fitted by mean and population covariance);
//!   [`frechet_distance_weighted`] the same with each row weighted;
//! - [`diversity`]: the mean distance between the features of `pairs` randomly drawn pairs of
//!   samples of the whole set (MDM: 200 pairs);
//! - [`multimodality`]: the same within each action (MDM: 20 pairs per action), averaged over
//!   actions.

use faer::{Mat, Side};

use crate::denoiser::rng::Rng;

/// The cotangent edge weights of a triangle mesh: `(i, j, w_ij)` for `i < j`, each edge once.
pub fn cotangent_edges(vertices: &[[f64; 3]], faces: &[[u32; 3]]) -> Vec<(u32, u32, f64)> {
    let mut w = std::collections::BTreeMap::<(u32, u32), f64>::new();
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    for f in faces {
        for c in 0..3 {
            let (o, i, j) = (f[c], f[(c + 1) % 3], f[(c + 2) % 3]);
            let (u, v) = (
                sub(vertices[i as usize], vertices[o as usize]),
                sub(vertices[j as usize], vertices[o as usize]),
            );
            let dot = u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
            let cr = [
                u[1] * v[2] - u[2] * v[1],
                u[2] * v[0] - u[0] * v[2],
                u[0] * v[1] - u[1] * v[0],
            ];
            let area2 = (cr[0] * cr[0] + cr[1] * cr[1] + cr[2] * cr[2]).sqrt();
            let cot = if area2 > 1e-300 { dot / area2 } else { 0.0 };
            if i != j {
                *w.entry((i.min(j), i.max(j))).or_insert(0.0) += 0.5 * cot;
            }
        }
    }
    w.into_iter()
        .map(|((i, j), x)| (i, j, if x.is_finite() { x.max(0.0) } else { 0.0 }))
        .collect()
}

/// The ARAP energy of frames against one rest pose (see the module doc).
#[derive(Clone, Debug)]
pub struct Arap {
    rest: Vec<[f64; 3]>,
    /// Per vertex, its neighbours and weights (CSR).
    start: Vec<usize>,
    neighbour: Vec<u32>,
    weight: Vec<f64>,
    /// `Σ_i Σ_j w_ij ‖p_i − p_j‖²`.
    scale: f64,
}

impl Arap {
    /// Prepares the rest pose: cotangent weights and one-rings.
    pub fn new(rest: &[[f64; 3]], faces: &[[u32; 3]]) -> Arap {
        let n = rest.len();
        let edges = cotangent_edges(rest, faces);
        let mut count = vec![0usize; n + 1];
        for &(i, j, _) in &edges {
            count[i as usize + 1] += 1;
            count[j as usize + 1] += 1;
        }
        for v in 0..n {
            count[v + 1] += count[v];
        }
        let mut fill = count.clone();
        let (mut neighbour, mut weight) = (vec![0u32; 2 * edges.len()], vec![0.0; 2 * edges.len()]);
        let mut scale = 0.0;
        for &(i, j, w) in &edges {
            for (a, b) in [(i, j), (j, i)] {
                neighbour[fill[a as usize]] = b;
                weight[fill[a as usize]] = w;
                fill[a as usize] += 1;
            }
            scale += 2.0 * w * dist2(rest[i as usize], rest[j as usize]);
        }
        Arap {
            rest: rest.to_vec(),
            start: count,
            neighbour,
            weight,
            scale,
        }
    }

    /// The normalized energy of `frame` (same vertex order as the rest).
    pub fn energy(&self, frame: &[[f64; 3]]) -> f64 {
        assert_eq!(
            frame.len(),
            self.rest.len(),
            "ARAP: frame and rest differ in vertex count"
        );
        if self.scale <= 0.0 {
            return 0.0;
        }
        let mut e = 0.0;
        for i in 0..self.rest.len() {
            let ring = self.start[i]..self.start[i + 1];
            // S_i = Σ w e eᵀ' with e = rest edge, e' = deformed edge; R_i maps e to e'.
            let mut s = Mat::<f64>::zeros(3, 3);
            for r in ring.clone() {
                let j = self.neighbour[r] as usize;
                let (a, b) = (sub(self.rest[i], self.rest[j]), sub(frame[i], frame[j]));
                for x in 0..3 {
                    for y in 0..3 {
                        s[(x, y)] += self.weight[r] * a[x] * b[y];
                    }
                }
            }
            let rot = crate::animate::graph::kabsch(&s)
                .unwrap_or([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
            for r in ring {
                let j = self.neighbour[r] as usize;
                let (a, b) = (sub(self.rest[i], self.rest[j]), sub(frame[i], frame[j]));
                let ra = [0, 1, 2]
                    .map(|x| rot[3 * x] * a[0] + rot[3 * x + 1] * a[1] + rot[3 * x + 2] * a[2]);
                e += self.weight[r] * dist2(b, ra);
            }
        }
        e / self.scale
    }

    /// The mean energy of frames `1..` against the rest (frame 0 is usually the rest itself).
    pub fn sequence(&self, frames: &[Vec<[f64; 3]>]) -> f64 {
        mean(frames.iter().skip(1).map(|f| self.energy(f)))
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = sub(a, b);
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}
fn mean(it: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = it.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        0.0
    } else {
        s / n as f64
    }
}

/// The RMS vertex distance between `frame` and `rest` after the best rigid motion of `frame`
/// onto `rest` (centroids matched, Kabsch rotation, no scaling).
pub fn rigid_rmse(rest: &[[f64; 3]], frame: &[[f64; 3]]) -> f64 {
    assert_eq!(
        rest.len(),
        frame.len(),
        "RMSE: frame and rest differ in vertex count"
    );
    let n = rest.len().max(1) as f64;
    let centroid = |p: &[[f64; 3]]| [0, 1, 2].map(|c| p.iter().map(|v| v[c]).sum::<f64>() / n);
    let (cr, cf) = (centroid(rest), centroid(frame));
    let mut h = Mat::<f64>::zeros(3, 3);
    for (p, q) in frame.iter().zip(rest) {
        let (a, b) = (sub(*p, cf), sub(*q, cr));
        for x in 0..3 {
            for y in 0..3 {
                h[(x, y)] += a[x] * b[y];
            }
        }
    }
    let rot =
        crate::animate::graph::kabsch(&h).unwrap_or([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    let sq: f64 = frame
        .iter()
        .zip(rest)
        .map(|(p, q)| {
            let a = sub(*p, cf);
            let ra = [0, 1, 2]
                .map(|x| rot[3 * x] * a[0] + rot[3 * x + 1] * a[1] + rot[3 * x + 2] * a[2]);
            dist2(ra, sub(*q, cr))
        })
        .sum();
    (sq / n).sqrt()
}

/// The mean [`rigid_rmse`] of frames `1..` against frame 0.
pub fn sequence_rmse(frames: &[Vec<[f64; 3]>]) -> f64 {
    match frames.first() {
        Some(first) => mean(frames.iter().skip(1).map(|f| rigid_rmse(first, f))),
        None => 0.0,
    }
}

/// Mean and population covariance of a set of feature vectors (rows).
pub fn gaussian(features: &[Vec<f64>]) -> (Vec<f64>, Mat<f64>) {
    gaussian_weighted(features, &vec![1.0; features.len()])
}

/// Mean and population covariance of feature vectors (rows) each counted with a non-negative
/// `weights[i]` (normalized to sum 1): integer weights give the statistics of the set with
/// each row repeated that many times.
pub fn gaussian_weighted(features: &[Vec<f64>], weights: &[f64]) -> (Vec<f64>, Mat<f64>) {
    let d = features.first().map_or(0, Vec::len);
    let total: f64 = weights.iter().sum();
    let w: Vec<f64> = weights
        .iter()
        .map(|x| if total > 0.0 { x / total } else { 0.0 })
        .collect();
    let mu: Vec<f64> = (0..d)
        .map(|c| features.iter().zip(&w).map(|(f, w)| w * f[c]).sum::<f64>())
        .collect();
    let cov = Mat::from_fn(d, d, |a, b| {
        features
            .iter()
            .zip(&w)
            .map(|(f, w)| w * (f[a] - mu[a]) * (f[b] - mu[b]))
            .sum::<f64>()
    });
    (mu, cov)
}

/// The symmetric positive semi-definite square root (negative eigenvalues from rounding
/// clamped to 0).
fn sqrt_psd(a: &Mat<f64>) -> Mat<f64> {
    let sym = Mat::from_fn(a.nrows(), a.ncols(), |i, j| 0.5 * (a[(i, j)] + a[(j, i)]));
    let eig = sym
        .self_adjoint_eigen(Side::Lower)
        .expect("symmetric eigen");
    let (u, s) = (eig.U(), eig.S());
    let n = a.nrows();
    Mat::from_fn(n, n, |i, j| {
        (0..n)
            .map(|k| u[(i, k)] * s[k].max(0.0).sqrt() * u[(j, k)])
            .sum()
    })
}

/// The Fréchet distance between Gaussians fitted to two feature sets (FID when the features
/// are a recognizer's). `None` when either set is empty or their dimensions differ.
pub fn frechet_distance(a: &[Vec<f64>], b: &[Vec<f64>]) -> Option<f64> {
    frechet_distance_weighted(a, &vec![1.0; a.len()], b, &vec![1.0; b.len()])
}

/// [`frechet_distance`] between Gaussians fitted with per-row weights ([`gaussian_weighted`]):
/// `eval` weights the real windows so that their mixture of actions is the generated samples'.
/// `None` when either set is empty or weightless, or their dimensions differ.
pub fn frechet_distance_weighted(
    a: &[Vec<f64>],
    wa: &[f64],
    b: &[Vec<f64>],
    wb: &[f64],
) -> Option<f64> {
    if a.is_empty()
        || b.is_empty()
        || a[0].len() != b[0].len()
        || wa.iter().sum::<f64>() <= 0.0
        || wb.iter().sum::<f64>() <= 0.0
    {
        return None;
    }
    let ((ma, sa), (mb, sb)) = (gaussian_weighted(a, wa), gaussian_weighted(b, wb));
    let mean_term: f64 = ma.iter().zip(&mb).map(|(x, y)| (x - y).powi(2)).sum();
    let ra = sqrt_psd(&sa);
    let inner = &ra * &sb * &ra;
    let cross = sqrt_psd(&inner);
    let tr = |m: &Mat<f64>| (0..m.nrows()).map(|i| m[(i, i)]).sum::<f64>();
    Some((mean_term + tr(&sa) + tr(&sb) - 2.0 * tr(&cross)).max(0.0))
}

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// MDM's diversity: the mean feature distance over `pairs` pairs of two distinct samples drawn
/// uniformly (seeded). `None` for fewer than two samples.
pub fn diversity(features: &[Vec<f64>], pairs: usize, seed: u64) -> Option<f64> {
    let n = features.len();
    if n < 2 || pairs == 0 {
        return None;
    }
    let mut rng = Rng::new(seed);
    let mut acc = 0.0;
    for _ in 0..pairs {
        let i = rng.below(n);
        let j = (i + 1 + rng.below(n - 1)) % n;
        acc += distance(&features[i], &features[j]);
    }
    Some(acc / pairs as f64)
}

/// MDM's multimodality: [`diversity`] within each action's samples (`pairs` per action),
/// averaged over the actions that have at least two samples.
pub fn multimodality(
    features: &[Vec<f64>],
    actions: &[usize],
    pairs: usize,
    seed: u64,
) -> Option<f64> {
    let mut groups = std::collections::BTreeMap::<usize, Vec<Vec<f64>>>::new();
    for (f, &a) in features.iter().zip(actions) {
        groups.entry(a).or_default().push(f.clone());
    }
    let per: Vec<f64> = groups
        .iter()
        .filter_map(|(a, g)| {
            diversity(
                g,
                pairs,
                seed ^ (*a as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15),
            )
        })
        .collect();
    (!per.is_empty()).then(|| per.iter().sum::<f64>() / per.len() as f64)
}
