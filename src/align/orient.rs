//! Extrinsic orientation from a correspondence: the weighted similarity transform (rotation,
//! uniform scale, translation; Umeyama 1991) from a shape to the template, and the template's
//! left/right mirror symmetry, which intrinsic descriptors cannot tell apart.

use faer::Mat;

use crate::util::KdTree;

/// `y ≈ scale · R x + t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// Rotation, row-major (`det = +1`).
    pub rotation: [[f64; 3]; 3],
    pub scale: f64,
    pub translation: [f64; 3],
    /// Weighted RMS residual `sqrt(Σ w ‖y − (sR x + t)‖² / Σ w)`, in the units of `y`.
    pub rms: f64,
}

impl Similarity {
    pub fn apply(&self, x: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        std::array::from_fn(|i| {
            self.scale * (r[i][0] * x[0] + r[i][1] * x[1] + r[i][2] * x[2]) + self.translation[i]
        })
    }

    /// The inverse transform `x ≈ (1/s) Rᵀ (y − t)`.
    pub fn inverse(&self) -> Similarity {
        let r = &self.rotation;
        let rt: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| r[j][i]));
        let s = 1.0 / self.scale;
        let t: [f64; 3] = std::array::from_fn(|i| {
            -s * (rt[i][0] * self.translation[0]
                + rt[i][1] * self.translation[1]
                + rt[i][2] * self.translation[2])
        });
        Similarity {
            rotation: rt,
            scale: s,
            translation: t,
            rms: self.rms * s,
        }
    }
}

/// The weighted least-squares similarity taking `x[i]` to `y[i]` (Umeyama), a proper rotation.
pub fn fit_similarity(x: &[[f64; 3]], y: &[[f64; 3]], w: &[f64]) -> Similarity {
    assert!(x.len() == y.len() && x.len() == w.len());
    let wsum: f64 = w.iter().sum::<f64>().max(1e-300);
    let mean = |p: &[[f64; 3]]| -> [f64; 3] {
        std::array::from_fn(|d| p.iter().zip(w).map(|(v, wi)| v[d] * wi).sum::<f64>() / wsum)
    };
    let (mx, my) = (mean(x), mean(y));
    let mut cov = Mat::<f64>::zeros(3, 3); // Σ w (y − my)(x − mx)ᵀ / W
    let mut varx = 0.0;
    for i in 0..x.len() {
        let dx: [f64; 3] = std::array::from_fn(|d| x[i][d] - mx[d]);
        let dy: [f64; 3] = std::array::from_fn(|d| y[i][d] - my[d]);
        for a in 0..3 {
            for b in 0..3 {
                cov[(a, b)] += w[i] * dy[a] * dx[b] / wsum;
            }
            varx += w[i] * dx[a] * dx[a] / wsum;
        }
    }
    let svd = cov.svd().expect("3x3 SVD");
    let (u, v) = (svd.U(), svd.V());
    let det = (u * v.transpose()).determinant();
    let sgn = [1.0, 1.0, if det < 0.0 { -1.0 } else { 1.0 }];
    let mut r = [[0.0f64; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            r[a][b] = (0..3).map(|k| u[(a, k)] * sgn[k] * v[(b, k)]).sum();
        }
    }
    let trace: f64 = (0..3).map(|k| svd.S()[k] * sgn[k]).sum();
    let scale = if varx > 0.0 { trace / varx } else { 1.0 };
    let rx: [f64; 3] =
        std::array::from_fn(|i| scale * (r[i][0] * mx[0] + r[i][1] * mx[1] + r[i][2] * mx[2]));
    let translation = std::array::from_fn(|i| my[i] - rx[i]);
    let mut sim = Similarity {
        rotation: r,
        scale,
        translation,
        rms: 0.0,
    };
    let mut e = 0.0;
    for i in 0..x.len() {
        let p = sim.apply(x[i]);
        e += w[i] * (0..3).map(|d| (p[d] - y[i][d]).powi(2)).sum::<f64>();
    }
    sim.rms = (e / wsum).sqrt();
    sim
}

/// A similarity fit that a partly wrong map cannot drag: Umeyama's fit re-run on the pairs whose
/// residual is at most twice the weighted median (five rounds), and the scale taken as the ratio
/// of the inliers' RMS radii about their centroids instead of Umeyama's `tr(DS)/σ²ₓ`, which
/// shrinks toward 0 as the correspondences get noisier (a map that is 30% wrong gave 0.25 for a
/// same-size animal). `rms` is over all pairs.
pub fn fit_similarity_robust(x: &[[f64; 3]], y: &[[f64; 3]], w: &[f64]) -> Similarity {
    let mut wk = w.to_vec();
    let mut fit = fit_similarity(x, y, &wk);
    let resid = |f: &Similarity, i: usize| {
        let p = f.apply(x[i]);
        (0..3).map(|d| (p[d] - y[i][d]).powi(2)).sum::<f64>().sqrt()
    };
    for _ in 0..5 {
        let mut r: Vec<(f64, f64)> = (0..x.len()).map(|i| (resid(&fit, i), w[i])).collect();
        r.sort_by(|a, b| a.0.total_cmp(&b.0));
        let half = r.iter().map(|e| e.1).sum::<f64>() / 2.0;
        let mut acc = 0.0;
        let median = r.iter().find(|e| {
            acc += e.1;
            acc >= half
        });
        let cut = 2.0 * median.map_or(0.0, |e| e.0);
        for i in 0..x.len() {
            wk[i] = if resid(&fit, i) <= cut { w[i] } else { 0.0 };
        }
        fit = fit_similarity(x, y, &wk);
    }
    let wsum: f64 = wk.iter().sum::<f64>().max(1e-300);
    let centroid = |p: &[[f64; 3]]| -> [f64; 3] {
        std::array::from_fn(|d| p.iter().zip(&wk).map(|(v, m)| v[d] * m).sum::<f64>() / wsum)
    };
    let (cx, cy) = (centroid(x), centroid(y));
    let spread = |p: &[[f64; 3]], c: [f64; 3]| {
        (p.iter()
            .zip(&wk)
            .map(|(v, m)| m * (0..3).map(|d| (v[d] - c[d]).powi(2)).sum::<f64>())
            .sum::<f64>()
            / wsum)
            .sqrt()
    };
    let (sx, sy) = (spread(x, cx), spread(y, cy));
    if sx > 0.0 {
        fit.scale = sy / sx;
        let r = fit.rotation;
        fit.translation = std::array::from_fn(|i| {
            cy[i] - fit.scale * (r[i][0] * cx[0] + r[i][1] * cx[1] + r[i][2] * cx[2])
        });
    }
    let mut e = 0.0;
    for i in 0..x.len() {
        e += w[i] * resid(&fit, i).powi(2);
    }
    fit.rms = (e / w.iter().sum::<f64>().max(1e-300)).sqrt();
    fit
}

/// A shape's best mirror plane among the three principal planes through its area centroid,
/// with the map sending every vertex to the vertex nearest its reflection.
#[derive(Clone, Debug)]
pub struct Mirror {
    /// Unit normal and a point of the plane.
    pub normal: [f64; 3],
    pub origin: [f64; 3],
    /// `map[i]`: the vertex nearest the reflection of vertex `i`.
    pub map: Vec<u32>,
    /// Area-weighted RMS distance from each reflected vertex to its nearest vertex, relative to
    /// the RMS radius: near 0 for a symmetric shape.
    pub asymmetry: f64,
}

/// Finds the mirror symmetry of a shape (`mass` weights the vertices).
pub fn mirror_symmetry(vertices: &[[f64; 3]], mass: &[f64]) -> Mirror {
    let wsum: f64 = mass.iter().sum::<f64>().max(1e-300);
    let c: [f64; 3] = std::array::from_fn(|d| {
        vertices
            .iter()
            .zip(mass)
            .map(|(v, m)| v[d] * m)
            .sum::<f64>()
            / wsum
    });
    let mut cov = Mat::<f64>::zeros(3, 3);
    let mut r2 = 0.0;
    for (v, m) in vertices.iter().zip(mass) {
        let d: [f64; 3] = std::array::from_fn(|k| v[k] - c[k]);
        for a in 0..3 {
            for b in 0..3 {
                cov[(a, b)] += m * d[a] * d[b] / wsum;
            }
        }
        r2 += m * (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) / wsum;
    }
    let eig = cov
        .self_adjoint_eigen(faer::Side::Lower)
        .expect("3x3 eigen");
    let ids: Vec<u32> = (0..vertices.len() as u32).collect();
    let tree = KdTree::new(vertices, &ids);
    let mut best: Option<Mirror> = None;
    for axis in 0..3 {
        let nrm: [f64; 3] = std::array::from_fn(|k| eig.U()[(k, axis)]);
        let mut e = 0.0;
        let map: Vec<u32> = vertices
            .iter()
            .zip(mass)
            .map(|(v, m)| {
                let s = (0..3).map(|k| (v[k] - c[k]) * nrm[k]).sum::<f64>();
                let q: [f64; 3] = std::array::from_fn(|k| v[k] - 2.0 * s * nrm[k]);
                let (j, d2) = tree.nearest(q).expect("non-empty");
                e += m * d2 / wsum;
                j
            })
            .collect();
        let asymmetry = (e / r2.max(1e-300)).sqrt();
        if best.as_ref().is_none_or(|b| asymmetry < b.asymmetry) {
            best = Some(Mirror {
                normal: nrm,
                origin: c,
                map,
                asymmetry,
            });
        }
    }
    best.unwrap()
}

/// How much better (as an RMS ratio) the mirrored map must fit to be taken.
pub const MIRROR_MARGIN: f64 = 0.8;

/// Resolves the left/right ambiguity of a point map `map` (x → target): the map and its
/// composition with the target's mirror map are each fitted by a proper similarity (weights
/// `w`); an orientation-reversing map cannot be fitted by a rotation, so the one that fits worse
/// is the mirrored solution. The mirrored composition must fit clearly better (RMS below
/// [`MIRROR_MARGIN`] × the map's) to be taken: on a nearly symmetric pair both fit alike and
/// the map, whose descriptors chose it, is kept. Returns the kept map and whether it was flipped.
pub fn resolve_mirror(
    x: &[[f64; 3]],
    w: &[f64],
    map: Vec<u32>,
    target: &[[f64; 3]],
    mirror: &Mirror,
) -> (Vec<u32>, bool) {
    let fit = |m: &[u32]| {
        let dst: Vec<[f64; 3]> = m.iter().map(|&j| target[j as usize]).collect();
        fit_similarity(x, &dst, w).rms
    };
    let mirrored: Vec<u32> = map.iter().map(|&j| mirror.map[j as usize]).collect();
    if fit(&mirrored) < MIRROR_MARGIN * fit(&map) {
        (mirrored, true)
    } else {
        (map, false)
    }
}
