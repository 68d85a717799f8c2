//! Regularized spectral reconstruction (paper Eq. 3–5) against independent formulas.

mod common;

use faer::Mat;
use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::shapes;
use spectralflow::reconstruct::{positions_to_mat, Reconstructor, SmoothnessTerm};
use spectralflow::spectrum::{eigenbasis, EigenOptions};

fn setup(k: usize) -> (Vec<[f64; 3]>, Operators, Mat<f64>, Vec<f64>) {
    let (mut v, f) = shapes::icosphere(3);
    for p in v.iter_mut() {
        // An ellipsoid with a bump, so nothing is special.
        p[0] *= 1.3;
        p[2] *= 0.8 + 0.1 * p[1];
    }
    let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k,
            ..Default::default()
        },
    )
    .unwrap();
    (v, ops, b.vectors, b.values)
}

/// Objective of Eq. (3) evaluated directly.
fn objective(
    phi: &Mat<f64>,
    c: &Mat<f64>,
    ops: &Operators,
    target: &Mat<f64>,
    ll: f64,
    l2: f64,
    term: SmoothnessTerm,
) -> f64 {
    let v = phi * c;
    let n = v.nrows();
    let mut data = 0.0;
    for j in 0..v.ncols() {
        for i in 0..n {
            data += ops.mass[i] * (v[(i, j)] - target[(i, j)]).powi(2);
        }
    }
    let mut lv = Mat::<f64>::zeros(n, v.ncols());
    ops.laplacian.mul_dense(v.as_ref(), lv.as_mut());
    let mut smooth = 0.0;
    for j in 0..v.ncols() {
        for i in 0..n {
            let w = if term == SmoothnessTerm::MassNormalized {
                1.0 / ops.mass[i]
            } else {
                1.0
            };
            smooth += w * lv[(i, j)].powi(2);
        }
    }
    let reg: f64 = (0..c.nrows())
        .flat_map(|i| (0..c.ncols()).map(move |j| (i, j)))
        .map(|(i, j)| c[(i, j)].powi(2))
        .sum();
    data + ll * smooth + l2 * reg
}

#[test]
fn zero_regularization_is_the_m_orthogonal_projection() {
    let (v, ops, phi, _) = setup(20);
    // A basis that is not M-orthonormal: the eigenbasis times a random invertible matrix.
    let rng = spectralflow::util::rng::SplitMix64::new(11);
    let g = Mat::<f64>::from_fn(20, 20, |i, j| {
        if i == j {
            2.0
        } else {
            0.3 * rng.uniform_pm1((i * 20 + j) as u64)
        }
    });
    let basis = &phi * &g;
    let target = positions_to_mat(&v);
    let rec = Reconstructor::new(
        basis.as_ref(),
        &ops.mass,
        &ops.laplacian,
        0.0,
        0.0,
        SmoothnessTerm::MassNormalized,
    )
    .unwrap();
    let got = rec.decode(rec.coefficients(target.as_ref()).unwrap().as_ref());
    // Reference: Φ (ΦᵀMΦ)⁻¹ ΦᵀM V through a QR-free route: the eigenbasis projection ΦΦᵀMV
    // (same span, and the eigenbasis is M-orthonormal).
    let mut mv = target.clone();
    for j in 0..3 {
        for i in 0..v.len() {
            mv[(i, j)] *= ops.mass[i];
        }
    }
    let want = &phi * (phi.transpose() * &mv);
    let diff = (&got - &want).norm_max();
    assert!(
        diff < 1e-10,
        "max difference from the M-orthogonal projection: {diff}"
    );
}

#[test]
fn mass_normalized_smoothness_of_the_eigenbasis_is_lambda_squared() {
    let (_, ops, phi, vals) = setup(16);
    let rec = Reconstructor::new(
        phi.as_ref(),
        &ops.mass,
        &ops.laplacian,
        1e-3,
        1e-3,
        SmoothnessTerm::MassNormalized,
    )
    .unwrap();
    for i in 0..16 {
        for j in 0..16 {
            let want = if i == j { vals[i] * vals[i] } else { 0.0 };
            assert!(
                (rec.smoothness[(i, j)] - want).abs() < 1e-7 * vals[15] * vals[15],
                "S[{i},{j}] = {} expected {want}",
                rec.smoothness[(i, j)]
            );
        }
    }
}

#[test]
fn the_solution_minimizes_equation_3() {
    let (v, ops, phi, _) = setup(24);
    let mut target = positions_to_mat(&v);
    // Noisy target.
    let rng = spectralflow::util::rng::SplitMix64::new(5);
    for j in 0..3 {
        for i in 0..v.len() {
            target[(i, j)] += 0.02 * rng.uniform_pm1((j * v.len() + i) as u64);
        }
    }
    for term in [SmoothnessTerm::MassNormalized, SmoothnessTerm::Paper] {
        let (ll, l2) = (1e-3, 1e-3);
        let rec =
            Reconstructor::new(phi.as_ref(), &ops.mass, &ops.laplacian, ll, l2, term).unwrap();
        let c = rec.coefficients(target.as_ref()).unwrap();
        let e0 = objective(&phi, &c, &ops, &target, ll, l2, term);
        // Any perturbation increases the objective (a strictly convex quadratic at its minimum):
        // the first-order change vanishes, the second-order one is positive.
        for t in 0..6 {
            let dir =
                Mat::<f64>::from_fn(24, 3, |i, j| rng.uniform_pm1((1000 * t + 3 * i + j) as u64));
            let eps = 1e-4;
            let cp = &c + &dir * faer::Scale(eps);
            let cm = &c - &dir * faer::Scale(eps);
            let (ep, em) = (
                objective(&phi, &cp, &ops, &target, ll, l2, term),
                objective(&phi, &cm, &ops, &target, ll, l2, term),
            );
            assert!(ep > e0 && em > e0, "{term:?}: not a minimum");
            let slope = (ep - em) / (2.0 * eps);
            let curvature = (ep + em - 2.0 * e0) / (eps * eps);
            assert!(
                slope.abs() < 1e-6 * curvature.max(1.0),
                "{term:?}: gradient {slope} (curvature {curvature})"
            );
        }
    }
}

#[test]
fn paper_term_depends_on_resolution_and_mass_normalized_does_not() {
    // The same smooth shape at two resolutions: with an M-orthonormal basis the paper's
    // ‖LΦĈ‖² = ĈᵀΛ(ΦᵀM²Φ)ΛĈ scales like the element area h² (∝ 1/n), the mass-normalized
    // term stays put.
    let mut terms = Vec::new();
    for level in [2u32, 4] {
        let (v, f) = shapes::icosphere(level);
        let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
        let b = eigenbasis(
            &ops.laplacian,
            &ops.mass,
            &EigenOptions {
                k: 9,
                ..Default::default()
            },
        )
        .unwrap();
        let paper = Reconstructor::new(
            b.vectors.as_ref(),
            &ops.mass,
            &ops.laplacian,
            1.0,
            0.0,
            SmoothnessTerm::Paper,
        )
        .unwrap();
        let normed = Reconstructor::new(
            b.vectors.as_ref(),
            &ops.mass,
            &ops.laplacian,
            1.0,
            0.0,
            SmoothnessTerm::MassNormalized,
        )
        .unwrap();
        // Mode 1 (an l = 1 harmonic): compare the diagonal entry.
        terms.push((paper.smoothness[(1, 1)], normed.smoothness[(1, 1)], v.len()));
    }
    let (p0, n0, v0) = terms[0];
    let (p1, n1, v1) = terms[1];
    let growth = p1 / p0;
    let expected = v0 as f64 / v1 as f64; // h² ∝ 1 / vertex count
    assert!(
        (growth / expected - 1.0).abs() < 0.15,
        "paper term changed {growth}x, 1/vertex count {expected}x"
    );
    assert!(
        (n1 / n0 - 1.0).abs() < 0.02,
        "mass-normalized term changed {}x",
        n1 / n0
    );
}

#[test]
fn more_modes_reconstruct_better() {
    let (v, f) = shapes::icosphere(3);
    let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    let mut v2 = v.clone();
    for p in v2.iter_mut() {
        p[0] *= 1.0 + 0.3 * p[1] * p[1];
    }
    let target = positions_to_mat(&v2);
    let mut last = f64::INFINITY;
    for k in [4usize, 16, 64] {
        let b = eigenbasis(
            &ops.laplacian,
            &ops.mass,
            &EigenOptions {
                k,
                ..Default::default()
            },
        )
        .unwrap();
        let rec = Reconstructor::new(
            b.vectors.as_ref(),
            &ops.mass,
            &ops.laplacian,
            1e-3,
            1e-3,
            SmoothnessTerm::MassNormalized,
        )
        .unwrap();
        let out = rec.decode(rec.coefficients(target.as_ref()).unwrap().as_ref());
        let err = (&out - &target).norm_l2();
        assert!(err < last, "k = {k}: error {err} not below {last}");
        last = err;
    }
}

#[test]
fn many_frames_at_once_equal_frame_by_frame() {
    let (v, ops, phi, _) = setup(16);
    let frames: Vec<Mat<f64>> = (0..5)
        .map(|t| {
            Mat::from_fn(v.len(), 3, |i, j| {
                v[i][j] * (1.0 + 0.1 * t as f64 * (j as f64 + 1.0)) + 0.01 * (t * i % 7) as f64
            })
        })
        .collect();
    let all = Mat::from_fn(v.len(), 15, |i, c| frames[c / 3][(i, c % 3)]);
    let rec = Reconstructor::new(
        phi.as_ref(),
        &ops.mass,
        &ops.laplacian,
        1e-3,
        1e-3,
        SmoothnessTerm::MassNormalized,
    )
    .unwrap();
    let c_all = rec.coefficients(all.as_ref()).unwrap();
    for (t, f) in frames.iter().enumerate() {
        let c = rec.coefficients(f.as_ref()).unwrap();
        for i in 0..16 {
            for j in 0..3 {
                assert!((c[(i, j)] - c_all[(i, 3 * t + j)]).abs() < 1e-12 * c.norm_max().max(1.0));
            }
        }
    }
}

/// Edge-length restoration with the identity "basis" (coefficients are vertex positions) on an
/// octahedron: a rigid rotation is left as it is, a 1.3× stretch is pulled back to the first
/// frame's lengths, and a small μ restores more than a large one.
#[test]
fn edge_lengths_are_restored_and_rigid_motion_is_kept() {
    use spectralflow::reconstruct::isometry::{
        edge_length_error, restore_edge_lengths, IsometryOptions,
    };
    let v: [[f64; 3]; 6] = [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
    ];
    let faces: Vec<[u32; 3]> = vec![
        [0, 2, 4],
        [2, 1, 4],
        [1, 3, 4],
        [3, 0, 4],
        [2, 0, 5],
        [1, 2, 5],
        [3, 1, 5],
        [0, 3, 5],
    ];
    let n = v.len();
    let phi = faer::Mat::<f64>::identity(n, n);
    let rows = spectralflow::data::dataset::edge_rows(&faces, phi.as_ref());
    // 12 unique edges, cycled to EDGE_SAMPLES rows, each φ̃_i − φ̃_j: one +1 and one −1.
    assert_eq!(rows.nrows(), spectralflow::data::dataset::EDGE_SAMPLES);
    for r in 0..rows.nrows() {
        let row: Vec<f64> = (0..n).map(|c| rows[(r, c)]).collect();
        assert_eq!(
            row.iter().filter(|&&x| x == 1.0).count() + row.iter().filter(|&&x| x == -1.0).count(),
            2
        );
        assert_eq!(row.iter().sum::<f64>(), 0.0);
    }
    let gram = faer::Mat::from_fn(n, n, |i, j| if i == j { 1.0 / n as f64 } else { 0.0 });
    let c0: Vec<f64> = v.iter().flatten().copied().collect();
    // Frame 1: rotated 0.7 rad about y (rigid); frame 2: stretched 1.3× in x.
    let (s, c) = (0.7f64.sin(), 0.7f64.cos());
    let rot: Vec<f64> = v
        .iter()
        .flat_map(|p| [c * p[0] + s * p[2], p[1], -s * p[0] + c * p[2]])
        .collect();
    let stretch: Vec<f64> = v.iter().flat_map(|p| [1.3 * p[0], p[1], p[2]]).collect();
    let mut delta: Vec<f64> = vec![0.0; 3 * n];
    delta.extend(rot.iter().zip(&c0).map(|(a, b)| a - b));
    delta.extend(stretch.iter().zip(&c0).map(|(a, b)| a - b));
    let mut rigid_only = delta[..6 * n].to_vec();
    assert!(edge_length_error(rows.as_ref(), &c0, &rigid_only) < 1e-14);
    let kept = rigid_only.clone();
    restore_edge_lengths(
        rows.as_ref(),
        gram.as_ref(),
        &c0,
        &mut rigid_only,
        &IsometryOptions::default(),
    );
    assert!(
        rigid_only
            .iter()
            .zip(&kept)
            .all(|(a, b)| (a - b).abs() < 1e-12),
        "a rigid motion must stay"
    );
    let before = edge_length_error(rows.as_ref(), &c0, &delta);
    let mut strong = delta.clone();
    let rs = restore_edge_lengths(
        rows.as_ref(),
        gram.as_ref(),
        &c0,
        &mut strong,
        &IsometryOptions {
            mu: 1e-3,
            iterations: 10,
            band: 0,
            ..Default::default()
        },
    );
    let mut weak = delta.clone();
    let rw = restore_edge_lengths(
        rows.as_ref(),
        gram.as_ref(),
        &c0,
        &mut weak,
        &IsometryOptions {
            mu: 1.0,
            iterations: 10,
            band: 0,
            ..Default::default()
        },
    );
    assert!((rs.before - before).abs() < 1e-15);
    assert!(
        rs.after < 0.05 * before,
        "μ = 1e-3: {} → {}",
        before,
        rs.after
    );
    assert!(
        rw.after < before && rw.after > rs.after,
        "μ = 1: {} → {}",
        before,
        rw.after
    );
    // Frame 0 is never touched.
    assert!(strong[..3 * n].iter().all(|&x| x == 0.0));
}

/// The temporal smoothing after restoration: offsets from frame 0 made of in-band DCT modes stay
/// exactly as they are, an oscillation above the band contributes nothing (the result is that
/// of its frame-0 offset alone), and frame 0 (here not zero) is kept.
#[test]
fn smoothing_in_time_keeps_the_band_and_frame_0() {
    use spectralflow::reconstruct::isometry::smooth_in_time;
    let (t, band) = (25usize, 10usize);
    let mode =
        |j: usize, n: usize| (std::f64::consts::PI / t as f64 * (n as f64 + 0.5) * j as f64).cos();
    // A slow motion from a nonzero frame 0, made of modes 2 and 7 (in the band).
    let slow: Vec<f64> = (0..t)
        .map(|n| 0.3 + 0.5 * (mode(2, n) - mode(2, 0)) + 0.2 * (mode(7, n) - mode(7, 0)))
        .collect();
    let mut kept = slow.clone();
    smooth_in_time(&mut kept, 1, band);
    for n in 0..t {
        assert!(
            (kept[n] - slow[n]).abs() < 1e-12,
            "frame {n}: the in-band motion changed"
        );
    }
    // Mode 20 added: the result differs from the slow one's only by the smoothing of the
    // constant −mode₂₀(0) on frames 1… (what "offset from frame 0" makes of it).
    let mut noisy: Vec<f64> = (0..t).map(|n| slow[n] + 0.1 * mode(20, n)).collect();
    smooth_in_time(&mut noisy, 1, band);
    let mut step: Vec<f64> = (0..t)
        .map(|n| if n == 0 { 0.0 } else { -0.1 * mode(20, 0) })
        .collect();
    smooth_in_time(&mut step, 1, band);
    for n in 0..t {
        let want = slow[n] + 0.1 * mode(20, 0) + step[n];
        assert!(
            (noisy[n] - want).abs() < 1e-12,
            "frame {n}: {} against {want}",
            noisy[n]
        );
    }
    assert_eq!(noisy[0], slow[0] + 0.1 * mode(20, 0));
}

/// The ARAP restoration in a 16-vector eigenbasis of a bumpy ellipsoid, against the metric's
/// own ARAP energy (`eval::metrics::Arap`, independent code) and a displacement term computed
/// here: a rigid rotation of the first frame is kept; on a distorted frame the result is a
/// stationary point of `E(C)` (central differences of the independent energy vanish next to
/// the sample's gradient); the ARAP energy falls, more with a smaller μ; frame 0 is untouched.
#[test]
fn arap_restoration_keeps_rigid_motion_and_reaches_a_stationary_point() {
    use spectralflow::eval::metrics::Arap;
    use spectralflow::reconstruct::isometry::{ArapRestoration, IsometryKind, IsometryOptions};
    let k = 16;
    let (v, ops, phi, _) = setup(k);
    let (_, faces) = shapes::icosphere(3);
    let n = v.len();
    let area: f64 = ops.mass.iter().sum();
    let gram = Mat::from_fn(k, k, |a, b| {
        (0..n)
            .map(|i| phi[(i, a)] * ops.mass[i] * phi[(i, b)])
            .sum::<f64>()
            / area
    });
    // c0: the M-projection of the vertices, `[k·3]`.
    let c0: Vec<f64> = (0..k)
        .flat_map(|a| (0..3).map(move |d| (a, d)))
        .map(|(a, d)| (0..n).map(|i| phi[(i, a)] * ops.mass[i] * v[i][d]).sum())
        .collect();
    let decode = |c: &[f64]| -> Vec<[f64; 3]> {
        (0..n)
            .map(|i| [0, 1, 2].map(|d| (0..k).map(|a| phi[(i, a)] * c[a * 3 + d]).sum()))
            .collect()
    };
    let rest = decode(&c0);
    let metric = Arap::new(&rest, &faces);
    let mu = 0.05;
    let mean_l2 = {
        let mut e: Vec<(u32, u32)> = faces
            .iter()
            .flat_map(|f| [(f[0], f[1]), (f[1], f[2]), (f[2], f[0])])
            .map(|(a, b)| (a.min(b), a.max(b)))
            .collect();
        e.sort_unstable();
        e.dedup();
        e.iter()
            .map(|&(a, b)| {
                (0..3)
                    .map(|d| (rest[a as usize][d] - rest[b as usize][d]).powi(2))
                    .sum::<f64>()
            })
            .sum::<f64>()
            / e.len() as f64
    };
    let objective = |c: &[f64], target: &[f64]| -> f64 {
        let mut disp = 0.0;
        for a in 0..k {
            for b in 0..k {
                for d in 0..3 {
                    disp += (c[a * 3 + d] - target[a * 3 + d])
                        * gram[(a, b)]
                        * (c[b * 3 + d] - target[b * 3 + d]);
                }
            }
        }
        metric.energy(&decode(c)) + mu * disp / mean_l2
    };
    let fd_gradient = |c: &[f64], target: &[f64]| -> f64 {
        let h = 1e-4;
        (0..c.len())
            .map(|i| {
                let (mut p, mut m) = (c.to_vec(), c.to_vec());
                p[i] += h;
                m[i] -= h;
                ((objective(&p, target) - objective(&m, target)) / (2.0 * h)).powi(2)
            })
            .sum::<f64>()
            .sqrt()
    };
    let restorer = ArapRestoration::new(phi.as_ref(), &faces, gram.as_ref(), &c0);
    // A rigid rotation (0.6 rad about x): C Rᵀ.
    let (s, co) = (0.6f64.sin(), 0.6f64.cos());
    let rotated: Vec<f64> = c0
        .chunks(3)
        .flat_map(|p| [p[0], co * p[1] - s * p[2], s * p[1] + co * p[2]])
        .collect();
    assert!(metric.energy(&decode(&rotated)) < 1e-20);
    let mut kept = rotated.clone();
    restorer.restore_frame(
        &mut kept,
        &rotated,
        mu,
        6,
        &mut vec![glam::DQuat::IDENTITY; restorer.centres()],
    );
    let moved = kept
        .iter()
        .zip(&rotated)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // The polar iteration stops at turns below 1e-9 rad.
    assert!(moved < 1e-7, "a rigid rotation moved by {moved}");
    // A distorted frame: every coefficient perturbed by a fixed pseudo-random pattern.
    let distorted: Vec<f64> = c0
        .iter()
        .enumerate()
        .map(|(i, c)| c + 0.08 * ((i as f64 * 12.9898).sin() * 43758.5453).fract())
        .collect();
    let g0 = fd_gradient(&distorted, &distorted);
    let mut restored = distorted.clone();
    restorer.restore_frame(
        &mut restored,
        &distorted,
        mu,
        300,
        &mut vec![glam::DQuat::IDENTITY; restorer.centres()],
    );
    let g1 = fd_gradient(&restored, &distorted);
    assert!(
        g1 < 1e-3 * g0,
        "not stationary: |∇E| {g1} against {g0} at the sample"
    );
    assert!(objective(&restored, &distorted) < objective(&distorted, &distorted));
    let (before, after) = (
        metric.energy(&decode(&distorted)),
        metric.energy(&decode(&restored)),
    );
    assert!(after < 0.5 * before, "ARAP {before} → {after}");
    // The whole-motion entry point: frame 0 kept, a weaker μ restores less.
    let mut delta = vec![0.0; 3 * k];
    delta.extend(distorted.iter().zip(&c0).map(|(a, b)| a - b));
    let opts = IsometryOptions {
        kind: IsometryKind::Arap,
        mu,
        target: 0.0,
        strict: 0.0,
        onset: 0.0,
        held_onset: 0.0,
        iterations: 20,
        band: 0,
    };
    let mut strong = delta.clone();
    let rs = restorer.restore(&c0, &mut strong, &opts);
    let mut weak = delta.clone();
    let rw = restorer.restore(&c0, &mut weak, &IsometryOptions { mu: 5.0, ..opts });
    assert!(
        (rs.before - before).abs() < 1e-9 * before && (rw.before - before).abs() < 1e-9 * before
    );
    assert!(
        rs.after < rw.after && rw.after < before,
        "μ {mu}: {} ; μ 5: {} ; before {before}",
        rs.after,
        rw.after
    );
    assert!(strong[..3 * k].iter().all(|&x| x == 0.0));
    // A bound on the ARAP energy: μ = 5 alone misses half its own result, so μ is lowered
    // tenfold until the bound holds; a bound μ = 5 already meets keeps μ = 5.
    let bound = 0.5 * rw.after;
    let mut bounded = delta.clone();
    let rb = restorer.restore(
        &c0,
        &mut bounded,
        &IsometryOptions {
            mu: 5.0,
            target: bound,
            ..opts
        },
    );
    assert!(
        rb.after <= bound && rb.mu.unwrap() < 5.0 * 0.99,
        "bound {bound}: {} at μ {:?}",
        rb.after,
        rb.mu
    );
    assert!(
        (metric.energy(&decode(
            &bounded[3 * k..]
                .iter()
                .zip(&c0)
                .map(|(a, b)| a + b)
                .collect::<Vec<_>>()
        )) - rb.after)
            .abs()
            < 1e-9
    );
    let rk = restorer.restore(
        &c0,
        &mut delta.clone(),
        &IsometryOptions {
            mu: 5.0,
            target: 2.0 * rw.after,
            ..opts
        },
    );
    assert_eq!(rk.mu, Some(5.0));
    // A crumpled draw is held tighter: with the onset at a quarter of the drawn energy the
    // bound is target · onset / drawn = a quarter of that target, below what μ = 5 reaches, so
    // μ is lowered; with the onset above the drawn energy the bound is the target (μ = 5 kept).
    let crumpled = IsometryOptions {
        mu: 5.0,
        target: 2.0 * rw.after,
        strict: 0.1 * rw.after,
        onset: 0.25 * before,
        ..opts
    };
    let rc = restorer.restore(&c0, &mut delta.clone(), &crumpled);
    assert!(
        rc.after <= 0.5 * rw.after * (1.0 + 1e-9) && rc.mu.unwrap() < 5.0 * 0.99,
        "crumpled: {} at μ {:?} (bound {})",
        rc.after,
        rc.mu,
        0.5 * rw.after
    );
    let rigid = restorer.restore(
        &c0,
        &mut delta.clone(),
        &IsometryOptions {
            onset: 2.0 * before,
            ..crumpled
        },
    );
    assert_eq!(rigid.mu, Some(5.0));
    assert!(
        (rigid.after - rk.after).abs() <= 1e-12 * rk.after,
        "{} vs {}",
        rigid.after,
        rk.after
    );
}

/// The bound for a drawn energy, by hand: the target up to the onset, then target·onset/drawn,
/// never below the strict bound; off when the strict bound is 0 or not below the target.
#[test]
fn the_restoration_bound_tightens_for_crumpled_draws() {
    use spectralflow::reconstruct::isometry::IsometryOptions;
    let o = IsometryOptions {
        target: 0.06,
        strict: 0.02,
        onset: 0.05,
        ..Default::default()
    };
    for (drawn, want) in [
        (0.0, 0.06),
        (0.01, 0.06),
        (0.05, 0.06),
        (0.1, 0.03),
        (0.12, 0.025),
        (0.15, 0.02),
        (0.3, 0.02),
        (40.0, 0.02),
    ] {
        assert!(
            (o.bound_for(drawn) - want).abs() < 1e-15,
            "drawn {drawn}: {} against {want}",
            o.bound_for(drawn)
        );
    }
    for off in [
        IsometryOptions { strict: 0.0, ..o },
        IsometryOptions { strict: 0.06, ..o },
        IsometryOptions { onset: 0.0, ..o },
    ] {
        assert_eq!(off.bound_for(3.0), 0.06);
    }
}

/// Above `MAX_ARAP_CENTRES` vertices the ARAP restoration sums a subsample of the one-rings:
/// on a 10,242-vertex sphere it uses about half of them as centres, keeps a rigid rotation and
/// still halves the full mesh's ARAP energy (the metric's, over every ring) of a distorted frame.
#[test]
fn arap_restoration_on_a_subsample_of_a_large_mesh() {
    use spectralflow::eval::metrics::Arap;
    use spectralflow::reconstruct::isometry::{ArapRestoration, MAX_ARAP_CENTRES};
    let (mut v, faces) = shapes::icosphere(5);
    for p in v.iter_mut() {
        p[0] *= 1.3;
    }
    let n = v.len();
    assert!(n > MAX_ARAP_CENTRES);
    let k = 12;
    let ops = Operators::from_parts(&v, &faces, &LaplacianOptions::default());
    let phi = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k,
            ..Default::default()
        },
    )
    .unwrap()
    .vectors;
    let area: f64 = ops.mass.iter().sum();
    let gram = Mat::from_fn(k, k, |a, b| {
        (0..n)
            .map(|i| phi[(i, a)] * ops.mass[i] * phi[(i, b)])
            .sum::<f64>()
            / area
    });
    let c0: Vec<f64> = (0..k)
        .flat_map(|a| (0..3).map(move |d| (a, d)))
        .map(|(a, d)| (0..n).map(|i| phi[(i, a)] * ops.mass[i] * v[i][d]).sum())
        .collect();
    let decode = |c: &[f64]| -> Vec<[f64; 3]> {
        (0..n)
            .map(|i| [0, 1, 2].map(|d| (0..k).map(|a| phi[(i, a)] * c[a * 3 + d]).sum()))
            .collect()
    };
    let metric = Arap::new(&decode(&c0), &faces);
    let restorer = ArapRestoration::new(phi.as_ref(), &faces, gram.as_ref(), &c0);
    assert!(
        restorer.centres() <= MAX_ARAP_CENTRES && restorer.centres() > MAX_ARAP_CENTRES / 2,
        "{} centres",
        restorer.centres()
    );
    let (s, co) = (0.5f64.sin(), 0.5f64.cos());
    let rotated: Vec<f64> = c0
        .chunks(3)
        .flat_map(|p| [co * p[0] + s * p[2], p[1], -s * p[0] + co * p[2]])
        .collect();
    let mut kept = rotated.clone();
    restorer.restore_frame(
        &mut kept,
        &rotated,
        0.05,
        6,
        &mut vec![glam::DQuat::IDENTITY; restorer.centres()],
    );
    assert!(kept.iter().zip(&rotated).all(|(a, b)| (a - b).abs() < 1e-7));
    let distorted: Vec<f64> = c0
        .iter()
        .enumerate()
        .map(|(i, c)| c + 0.1 * ((i as f64 * 78.233).sin() * 43758.5453).fract())
        .collect();
    let mut restored = distorted.clone();
    restorer.restore_frame(
        &mut restored,
        &distorted,
        0.002,
        20,
        &mut vec![glam::DQuat::IDENTITY; restorer.centres()],
    );
    let (before, after) = (
        metric.energy(&decode(&distorted)),
        metric.energy(&decode(&restored)),
    );
    assert!(after < 0.5 * before, "ARAP {before} → {after}");
}
