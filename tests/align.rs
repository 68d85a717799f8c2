//! Basis alignment: the matching building blocks against brute-force references, the
//! orientation fits against hand-built transforms, and the whole alignment against ground-truth
//! maps (self-alignment with a shuffled file order; lion → cat against the original
//! implementation's maps in the golden pair file; the Sumner horse poses).

mod common;

use std::path::Path;
use std::process::Command;

use faer::linalg::solvers::Solve;
use faer::Mat;
use spectralflow::align::features::ulrssm::UlrssmNet;
use spectralflow::align::orient::{
    fit_similarity, fit_similarity_robust, mirror_symmetry, resolve_mirror,
};
use spectralflow::align::{
    self, fmap, geodesic, AlignOptions, BasisTransform, Descriptor, Template,
};
use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{shapes, Mesh, WeldOptions};
use spectralflow::spectrum::{eigenbasis, EigenOptions};
use spectralflow::util::rng::SplitMix64;

use common::{read_golden, shared_data, shared_models};

fn random_mat(r: usize, c: usize, seed: u64) -> Mat<f64> {
    let g = SplitMix64::new(seed);
    Mat::from_fn(r, c, |i, j| g.uniform_pm1((i * c + j) as u64))
}

/// A smooth blob with no mirror or rotational symmetry.
fn lumpy_blob(level: u32) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let (mut v, f) = shapes::icosphere(level);
    for p in v.iter_mut() {
        let s =
            1.0 + 0.3 * p[0] + 0.2 * p[1] * p[2] + 0.15 * p[0] * p[1] + 0.1 * p[2] * p[2] * p[2];
        *p = [1.6 * s * p[0], s * p[1], 0.8 * s * p[2]];
    }
    (v, f)
}

/// A mesh of `(v, f)`, its operators and its first `k` eigenpairs.
fn mesh_basis(
    v: Vec<[f64; 3]>,
    f: Vec<[u32; 3]>,
    k: usize,
) -> (Mesh, Operators, spectralflow::spectrum::Eigenbasis) {
    let mesh = Mesh::from_triangles(v, f, &WeldOptions::default())
        .unwrap()
        .1;
    let ops = Operators::build(&mesh, &LaplacianOptions::default());
    let eo = EigenOptions {
        k,
        ..Default::default()
    };
    let basis = eigenbasis(&ops.laplacian, &ops.mass, &eo).unwrap();
    (mesh, ops, basis)
}

#[test]
fn nearest_rows_matches_a_naive_scan_under_any_budget() {
    let q = random_mat(97, 7, 1);
    let b = random_mat(61, 7, 2);
    let naive: Vec<u32> = (0..97)
        .map(|i| {
            (0..61)
                .map(|j| {
                    (
                        (0..7).map(|c| (q[(i, c)] - b[(j, c)]).powi(2)).sum::<f64>(),
                        j as u32,
                    )
                })
                .fold((f64::INFINITY, 0), |m, x| if x.0 < m.0 { x } else { m })
                .1
        })
        .collect();
    for budget in [1, 8 * 61 * 5, 1 << 30] {
        assert_eq!(
            fmap::nearest_rows(q.as_ref(), b.as_ref(), budget),
            naive,
            "budget {budget}"
        );
    }
}

/// Farthest-point sampling against hand-worked cases and a brute-force cell assignment.
#[test]
fn farthest_point_sample_spreads_out_and_assigns_nearest_cells() {
    // Eleven points on a line: from the end farthest from the centroid (a tie: the first),
    // then the other end, then the middle, then the quarters.
    let line: Vec<[f64; 3]> = (0..11).map(|i| [i as f64, 0.0, 0.0]).collect();
    let s = fmap::farthest_point_sample(&line, 5);
    assert_eq!(s.index, vec![0, 10, 5, 2, 7]);
    // Every point's cell is its nearest sample (ties to the earlier sample).
    let (v, _) = lumpy_blob(3);
    let s = fmap::farthest_point_sample(&v, 60);
    let d2 = |a: [f64; 3], b: [f64; 3]| (0..3).map(|d| (a[d] - b[d]).powi(2)).sum::<f64>();
    for (i, p) in v.iter().enumerate() {
        let best = (0..s.index.len())
            .min_by(|&a, &b| {
                d2(*p, v[s.index[a] as usize]).total_cmp(&d2(*p, v[s.index[b] as usize]))
            })
            .unwrap();
        assert_eq!(s.cell[i] as usize, best, "vertex {i}");
    }
    // Each new sample is the point farthest from the ones before it.
    for t in 1..s.index.len() {
        let far = |i: usize| {
            (0..t)
                .map(|u| d2(v[i], v[s.index[u] as usize]))
                .fold(f64::INFINITY, f64::min)
        };
        let max = (0..v.len()).map(far).fold(0.0, f64::max);
        assert_eq!(far(s.index[t] as usize), max, "sample {t}");
    }
    // Asking for more than there are takes each point once; cell sums add up the weights.
    let all = fmap::farthest_point_sample(&v, v.len() + 5);
    let mut sorted = all.index.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, (0..v.len() as u32).collect::<Vec<_>>());
    let w: Vec<f64> = (0..v.len()).map(|i| 1.0 + i as f64).collect();
    let sums = s.cell_sums(&w);
    assert!((sums.iter().sum::<f64>() - w.iter().sum::<f64>()).abs() < 1e-9);
}

/// On every vertex with the mass as weights, the sampled least squares is the full projection
/// `C = Φ_yᵀ M Φ_x[p2p]` (the basis is M-orthonormal); on a sample it solves its own normal
/// equations.
#[test]
fn sampled_functional_map_is_the_projection_on_every_vertex_and_a_least_squares_fit() {
    let (v, f) = lumpy_blob(3);
    let (mesh, ops, basis) = mesh_basis(v, f, 32);
    let n = mesh.vertex_count();
    let phi = basis.vectors.subcols(0, 20);
    let g = SplitMix64::new(4);
    let p2p: Vec<u32> = (0..n).map(|i| (g.at(i as u64) % n as u64) as u32).collect();
    let all: Vec<u32> = (0..n as u32).collect();
    let full = fmap::p2p_to_fmap(&p2p, phi, &ops.mass, phi);
    let sampled = fmap::p2p_to_fmap_sampled(&p2p, &all, &ops.mass, phi, phi);
    let err = (&full - &sampled).norm_max();
    assert!(err < 1e-8, "|C_sampled − C| = {err}");
    // A sample of 200: the normal equations AᵀWA C = AᵀW B hold.
    let s = fmap::farthest_point_sample(&mesh.vertices, 200);
    let w = s.cell_sums(&ops.mass);
    let sp2p: Vec<u32> = s.index.iter().map(|&i| p2p[i as usize]).collect();
    let c = fmap::p2p_to_fmap_sampled(&sp2p, &s.index, &w, phi, phi);
    let a = Mat::from_fn(200, 20, |i, j| phi[(s.index[i] as usize, j)]);
    let b = Mat::from_fn(200, 20, |i, j| phi[(sp2p[i] as usize, j)]);
    let wa = Mat::from_fn(200, 20, |i, j| w[i] * a[(i, j)]);
    let lhs = wa.transpose() * &a * &c;
    let rhs = wa.transpose() * &b;
    let rel = (&lhs - &rhs).norm_max() / rhs.norm_max();
    assert!(rel < 1e-8, "normal equations residual {rel}");
}

/// ZoomOut with every vertex as its sample is ZoomOut; on a sample of a fifth of the vertices
/// it still recovers a shuffled copy's permutation; its exact steps are ZoomOut's.
#[test]
fn sampled_zoomout_is_zoomout_on_every_vertex_and_close_on_a_sample() {
    let (v, f) = lumpy_blob(3);
    let (mesh, ops, basis) = mesh_basis(v, f, 40);
    let n = mesh.vertex_count();
    let phi = basis.vectors.as_ref();
    // A shuffled copy of the same shape is the input; its true map is the shuffle.
    let g = SplitMix64::new(11);
    let mut perm: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        perm.swap(i, (g.at(i as u64) % (i as u64 + 1)) as usize);
    }
    let phi_y = Mat::from_fn(n, 40, |i, j| phi[(perm[i], j)]);
    let mass_y: Vec<f64> = perm.iter().map(|&p| ops.mass[p]).collect();
    let pos_y: Vec<[f64; 3]> = perm.iter().map(|&p| mesh.vertices[p]).collect();
    // A start map that is right on the low frequencies only: each vertex sent to the
    // nearest of every 7th vertex.
    let coarse: Vec<u32> = (0..n as u32).step_by(7).collect();
    let start: Vec<u32> = (0..n)
        .map(|i| {
            *coarse
                .iter()
                .min_by(|&&a, &&b| {
                    let d = |j: u32| {
                        (0..3)
                            .map(|d| (pos_y[i][d] - mesh.vertices[j as usize][d]).powi(2))
                            .sum::<f64>()
                    };
                    d(a).total_cmp(&d(b))
                })
                .unwrap()
        })
        .collect();
    let ext = fmap::Extrinsic {
        pos_y: &pos_y,
        pos_x: &mesh.vertices,
        weight: 0.5,
    };
    let full = fmap::zoomout_extrinsic(
        &start,
        phi_y.as_ref(),
        &mass_y,
        phi,
        10,
        40,
        5,
        1 << 30,
        &pos_y,
        &mesh.vertices,
        0.5,
    );
    let every = fmap::Sample {
        index: (0..n as u32).collect(),
        cell: (0..n as u32).collect(),
    };
    let sch = fmap::Schedule {
        k_start: 10,
        k_end: 40,
        step: 5,
    };
    let budget = 1 << 30;
    let (phi_y, mass_y) = (phi_y.as_ref(), &mass_y[..]);
    let same = fmap::zoomout_sampled(
        &start,
        &every,
        0,
        phi_y,
        mass_y,
        phi,
        sch,
        budget,
        Some(ext),
    );
    let agree = (0..n).filter(|&i| full[i] == same[i]).count();
    assert!(
        agree >= n - 2,
        "every-vertex sample agrees with ZoomOut on {agree} of {n}"
    );
    let hits = |m: &[u32]| (0..n).filter(|&i| m[i] as usize == perm[i]).count();
    assert!(
        hits(&full) as f64 >= 0.95 * n as f64,
        "ZoomOut: {} of {n}",
        hits(&full)
    );
    // A fifth of the vertices as the sample, from the first step or from k = 25 on; with
    // every step below k_end exact, only the last `C` comes from the sample.
    let sy = fmap::farthest_point_sample(&pos_y, n / 5);
    for below in [0, 25, 40] {
        let sampled = fmap::zoomout_sampled(
            &start,
            &sy,
            below,
            phi_y,
            mass_y,
            phi,
            sch,
            budget,
            Some(ext),
        );
        assert!(
            hits(&sampled) as f64 >= 0.95 * n as f64,
            "sampled ZoomOut from k = {below}: {} of {n} (ZoomOut {})",
            hits(&sampled),
            hits(&full)
        );
    }
    // Exact below k = 25: the same maps as ZoomOut up to k = 20.
    let to20 = fmap::Schedule { k_end: 20, ..sch };
    let exact20 = fmap::zoomout_with(&start, phi_y, mass_y, phi, to20, budget, Some(ext));
    let rest = fmap::Schedule { k_start: 25, ..sch };
    let a = fmap::zoomout_sampled(
        &start,
        &every,
        25,
        phi_y,
        mass_y,
        phi,
        sch,
        budget,
        Some(ext),
    );
    let b = fmap::zoomout_sampled(
        &exact20,
        &every,
        0,
        phi_y,
        mass_y,
        phi,
        rest,
        budget,
        Some(ext),
    );
    assert_eq!(a, b, "the exact steps below k = 25 are ZoomOut's");
}

#[test]
fn streamed_soft_map_equals_the_dense_softmax() {
    let (ny, nx, d, k) = (53, 41, 9, 6);
    let fy = fmap::normalize_rows(random_mat(ny, d, 3).as_ref());
    let fx = fmap::normalize_rows(random_mat(nx, d, 4).as_ref());
    let phi_y = random_mat(ny, k, 5);
    let phi_x = random_mat(nx, k, 6);
    let mass: Vec<f64> = (0..ny).map(|i| 0.5 + (i % 7) as f64 * 0.1).collect();
    let tau = 0.07;
    // Dense reference.
    let mut p = Mat::<f64>::zeros(ny, nx);
    for i in 0..ny {
        let s: Vec<f64> = (0..nx)
            .map(|j| (0..d).map(|c| fy[(i, c)] * fx[(j, c)]).sum::<f64>() / tau)
            .collect();
        let m = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let z: f64 = s.iter().map(|x| (x - m).exp()).sum();
        for j in 0..nx {
            p[(i, j)] = (s[j] - m).exp() / z;
        }
    }
    let my = Mat::from_fn(ny, k, |i, j| mass[i] * phi_y[(i, j)]);
    let want = my.transpose() * (&p * &phi_x);
    for budget in [1, 8 * nx * 10, 1 << 30] {
        let (c, maxprob, argmax) = fmap::soft_fmap(
            fy.as_ref(),
            fx.as_ref(),
            tau,
            phi_y.as_ref(),
            &mass,
            phi_x.as_ref(),
            budget,
        );
        let err = (&c - &want).norm_max();
        assert!(err < 1e-12, "budget {budget}: |C − C_dense| = {err}");
        for i in 0..ny {
            let (jm, pm) =
                (0..nx)
                    .map(|j| (j, p[(i, j)]))
                    .fold((0, 0.0), |m, x| if x.1 > m.1 { x } else { m });
            assert_eq!(argmax[i] as usize, jm);
            assert!((maxprob[i] - pm).abs() < 1e-12);
        }
    }
}

#[test]
fn commuting_least_squares_map_solves_its_normal_equations() {
    // Independent reference: the same energy written with explicit Kronecker products and
    // solved densely.
    let (k, q) = (5, 8);
    let a = random_mat(k, q, 7);
    let b = random_mat(k, q, 8);
    let ex: Vec<f64> = (0..k).map(|i| i as f64 * 1.3).collect();
    let ey: Vec<f64> = (0..k).map(|i| i as f64 * 1.1 + 0.2).collect();
    let ops: Vec<(Mat<f64>, Mat<f64>, f64)> = (0..3)
        .map(|s| {
            (
                random_mat(k, k, 10 + s),
                random_mat(k, k, 20 + s),
                0.3 + s as f64 * 0.2,
            )
        })
        .collect();
    let c = fmap::lsq_fmap_commuting(a.as_ref(), b.as_ref(), &ex, &ey, 0.7, &ops);
    let nn = k * k;
    let kron = |p: &Mat<f64>, qm: &Mat<f64>| {
        Mat::from_fn(nn, nn, |r, s| p[(r / k, s / k)] * qm[(r % k, s % k)])
    };
    let eye = Mat::<f64>::identity(k, k);
    let mut h = kron(&(&a * a.transpose()), &eye);
    let dn: f64 = (ey[..k].iter())
        .flat_map(|&y| ex[..k].iter().map(move |&x| (x - y).powi(4)))
        .sum();
    for i in 0..k {
        for j in 0..k {
            h[(j * k + i, j * k + i)] += 0.7 * (ex[j] - ey[i]).powi(2) / dn.sqrt();
        }
    }
    for (ox, oy, w) in &ops {
        let g = kron(&ox.transpose().to_owned(), &eye) - kron(&eye, oy);
        h += (g.transpose() * &g) * faer::Scale(*w);
    }
    let bat = &b * a.transpose();
    let rhs = Mat::from_fn(nn, 1, |r, _| bat[(r % k, r / k)]);
    use faer::linalg::solvers::Solve;
    let sol = h.as_ref().partial_piv_lu().solve(rhs.as_ref());
    let err = (0..nn)
        .map(|r| (sol[(r, 0)] - c[(r % k, r / k)]).abs())
        .fold(0.0, f64::max);
    assert!(err < 1e-8, "max |C − C_ref| = {err}");
}

#[test]
fn orientation_operator_vanishes_on_the_descriptor_itself_and_on_constants() {
    // O[h, g] = ∫ h ⟨n × ∇f, ∇g⟩ (exact for piecewise-linear h, g, f). ⟨n × ∇f, ∇f⟩ = 0 and
    // ∇1 = 0 on every triangle, so the columns of f and 1 vanish; n × ∇f is divergence-free,
    // so O is antisymmetric up to discretization (∫ ⟨n × ∇f, ∇(gh)⟩ = 0 on a closed surface).
    let (v, f) = lumpy_blob(4);
    let d: Vec<f64> = v.iter().map(|p| p[0] * p[1] + p[2]).collect();
    let g: Vec<f64> = v.iter().map(|p| p[1] - 0.5 * p[0] * p[0]).collect();
    let h: Vec<f64> = v.iter().map(|p| p[2] * p[0] + 0.3 * p[1]).collect();
    let phi = Mat::from_fn(v.len(), 4, |i, j| [d[i], 1.0, g[i], h[i]][j]);
    let o = fmap::orientation_operator(&v, &f, &d, phi.as_ref());
    let scale = o[(3, 2)].abs();
    assert!(scale > 1e-2, "O[h, g] must not vanish: {}", o[(3, 2)]);
    for r in 0..4 {
        for c in 0..2 {
            assert!(
                o[(r, c)].abs() < 1e-10 * scale,
                "O[{r},{c}] = {}",
                o[(r, c)]
            );
        }
    }
    let anti = (o[(3, 2)] + o[(2, 3)]).abs() / scale;
    assert!(
        anti < 0.02,
        "O[h,g] = {}, O[g,h] = {}: not antisymmetric ({anti:.3})",
        o[(3, 2)],
        o[(2, 3)]
    );
}

#[test]
fn similarity_fit_recovers_a_known_transform() {
    let (v, _) = lumpy_blob(1);
    let (ax, ang) = (glam::DVec3::new(0.3, -0.8, 0.5).normalize(), 1.1);
    let r = glam::DMat3::from_axis_angle(ax, ang);
    let (s, t) = (1.7, glam::DVec3::new(0.4, -2.0, 3.0));
    let y: Vec<[f64; 3]> = v
        .iter()
        .map(|p| (s * (r * glam::DVec3::from(*p)) + t).to_array())
        .collect();
    let w: Vec<f64> = (0..v.len()).map(|i| 1.0 + (i % 3) as f64).collect();
    let fit = fit_similarity(&v, &y, &w);
    assert!((fit.scale - s).abs() < 1e-12 && fit.rms < 1e-12, "{fit:?}");
    for i in 0..3 {
        for j in 0..3 {
            assert!((fit.rotation[i][j] - r.col(j)[i]).abs() < 1e-12);
        }
        assert!((fit.translation[i] - t[i]).abs() < 1e-12);
    }
    let back = fit.inverse();
    let p = back.apply(y[5]);
    assert!((0..3).all(|d| (p[d] - v[5][d]).abs() < 1e-12));
}

/// A map that is 30% wrong: Umeyama's scale collapses, the robust fit keeps rotation and scale.
#[test]
fn robust_similarity_survives_a_partly_wrong_map() {
    let (v, _) = lumpy_blob(3);
    let r = glam::DMat3::from_axis_angle(glam::DVec3::new(0.2, 1.0, -0.3).normalize(), 0.7);
    let (s, t) = (1.3, glam::DVec3::new(0.5, 0.1, -0.2));
    let g = SplitMix64::new(3);
    let n = v.len();
    let y: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            // 30% of the pairs point at a random other vertex.
            let src = if g.at(i as u64) % 10 < 3 {
                (g.at(1_000_000 + i as u64) % n as u64) as usize
            } else {
                i
            };
            (s * (r * glam::DVec3::from(v[src])) + t).to_array()
        })
        .collect();
    let w = vec![1.0; n];
    let plain = fit_similarity(&v, &y, &w);
    let robust = fit_similarity_robust(&v, &y, &w);
    assert!(
        plain.scale < 0.9 * s,
        "the plain fit was expected to shrink: {}",
        plain.scale
    );
    assert!(
        (robust.scale - s).abs() < 0.02 * s,
        "robust scale {} vs {s}",
        robust.scale
    );
    for i in 0..3 {
        for j in 0..3 {
            assert!(
                (robust.rotation[i][j] - r.col(j)[i]).abs() < 0.01,
                "rotation[{i}][{j}]"
            );
        }
    }
}

#[test]
fn mirror_symmetry_is_found_and_a_mirrored_map_is_flipped_back() {
    // An ellipsoid-like shape symmetric only under z → −z (x and y carry odd terms).
    let (mut v, f) = shapes::icosphere(3);
    for p in v.iter_mut() {
        let s = 1.0 + 0.3 * p[0] + 0.2 * p[1] + 0.1 * p[0] * p[1];
        *p = [1.5 * s * p[0], s * p[1], 0.6 * s * p[2]];
    }
    let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    let m = mirror_symmetry(&v, &ops.mass);
    assert!(m.normal[2].abs() > 0.999, "mirror normal {:?}", m.normal);
    assert!(m.asymmetry < 1e-6, "asymmetry {}", m.asymmetry);
    for (i, &j) in m.map.iter().enumerate() {
        let (p, q) = (v[i], v[j as usize]);
        assert!(
            (p[0] - q[0]).abs() < 1e-9 && (p[1] - q[1]).abs() < 1e-9 && (p[2] + q[2]).abs() < 1e-9
        );
    }
    // The identity map is kept; the mirrored one is flipped back to the identity.
    let id: Vec<u32> = (0..v.len() as u32).collect();
    let (kept, flipped) = resolve_mirror(&v, &ops.mass, id.clone(), &v, &m);
    assert!(!flipped && kept == id);
    let mirrored: Vec<u32> = id.iter().map(|&j| m.map[j as usize]).collect();
    let (back, flipped) = resolve_mirror(&v, &ops.mass, mirrored, &v, &m);
    assert!(flipped && back == id);
}

#[test]
fn geodesic_errors_on_a_grid_match_the_manhattan_path() {
    // On a regular grid whose diagonals all run one way, edge-Dijkstra distances are known.
    let (v, f) = shapes::grid(6, 5, 1.0);
    let area: f64 = 5.0 * 4.0 * 1.0 * 1.0; // grid of 6×5 vertices, spacing 1
    let idx = |x: usize, y: usize| (y * 6 + x) as u32;
    let e = geodesic::geodesic_errors(&v, &f, &[idx(0, 0), idx(3, 0)], &[idx(0, 0), idx(3, 4)]);
    assert!(e[0].abs() < 1e-12);
    // (3,0) → (3,4): four unit steps straight up.
    assert!((e[1] - 4.0 / area.sqrt()).abs() < 1e-9, "{e:?}");
}

/// An orthogonal matrix from Householder reflections of random vectors.
fn random_orthogonal(k: usize, seed: u64) -> Mat<f64> {
    let mut q = Mat::<f64>::identity(k, k);
    for r in 0..k {
        let v = random_mat(k, 1, seed * 1000 + r as u64);
        let vv: f64 = (0..k).map(|i| v[(i, 0)] * v[(i, 0)]).sum();
        let h = Mat::from_fn(
            k,
            k,
            |i, j| if i == j { 1.0 } else { 0.0 } - 2.0 * v[(i, 0)] * v[(j, 0)] / vv,
        );
        q = &q * &h;
    }
    q
}

/// The polar factor against a hand-built decomposition: `T = R P` with `R` orthogonal and `P`
/// symmetric positive definite (condition number 10⁴, like the worst bodies' maps) has the
/// unique polar factor `R`; it is orthogonal, and no nearby orthogonal matrix is nearer to `T`.
#[test]
fn nearest_orthogonal_matrix_is_the_polar_factor_of_a_known_decomposition() {
    let k = 12;
    let r = random_orthogonal(k, 3);
    let b = random_orthogonal(k, 5);
    let s = Mat::from_fn(k, k, |i, j| {
        if i == j {
            10f64.powf(4.0 * i as f64 / (k - 1) as f64) * 1e-2
        } else {
            0.0
        }
    });
    let p = b.transpose() * &s * &b;
    let t = &r * &p;
    let q = fmap::nearest_orthogonal(t.as_ref()).unwrap();
    let err = (&q - &r).norm_max();
    assert!(err < 1e-9, "|Q − R| = {err}");
    let off = (q.transpose() * &q - Mat::<f64>::identity(k, k)).norm_max();
    assert!(off < 1e-12, "|QᵀQ − I| = {off}");
    // Procrustes optimality: small rotations of Q (Cayley transforms of random skew matrices)
    // are all farther from T.
    let dist = |m: &Mat<f64>| (m - &t).norm_l2();
    for seed in 0..8 {
        let a = random_mat(k, k, 100 + seed);
        let w = Mat::from_fn(k, k, |i, j| 0.01 * (a[(i, j)] - a[(j, i)]));
        let i = Mat::<f64>::identity(k, k);
        let cayley = (&i - &w).partial_piv_lu().solve(&i + &w);
        let q2 = &q * &cayley;
        assert!(
            dist(&q2) > dist(&q),
            "a rotated Q is nearer to T: {} ≤ {}",
            dist(&q2),
            dist(&q)
        );
    }
    // A non-finite entry has no polar factor.
    let mut bad = t.clone();
    bad[(2, 3)] = f64::NAN;
    assert!(fmap::nearest_orthogonal(bad.as_ref()).is_none());
}

/// With the orthogonal basis transform the aligned basis is M-orthonormal on a shape the
/// template does not fit isometrically, its `T` is the functional map's polar factor, and the
/// map, the signs' meaning and the reported condition number are the functional map's.
#[test]
fn orthogonal_basis_transform_keeps_the_aligned_basis_orthonormal() {
    let (v, f) = lumpy_blob(3);
    let template = Mesh::from_triangles(v.clone(), f.clone(), &WeldOptions::default())
        .unwrap()
        .1;
    // The input: the blob stretched and bent (not an isometry of the template).
    let vs: Vec<[f64; 3]> = v
        .iter()
        .map(|p| [1.3 * p[0], p[1] + 0.25 * p[0] * p[0], 0.7 * p[2]])
        .collect();
    let input = Mesh::from_triangles(vs, f, &WeldOptions::default())
        .unwrap()
        .1;
    let fm = AlignOptions {
        basis_transform: BasisTransform::FunctionalMap,
        ..Default::default()
    };
    let or = AlignOptions {
        basis_transform: BasisTransform::Orthogonal,
        ..Default::default()
    };
    let tpl = Template::build(template, &Descriptor::Wks, &fm).unwrap();
    let ops = Operators::build(&input, &LaplacianOptions::default());
    let basis = eigenbasis(&ops.laplacian, &ops.mass, &EigenOptions::default()).unwrap();
    let a = align::align(&input, &ops, &basis, &tpl, &Descriptor::Wks, &fm).unwrap();
    let o = align::align(&input, &ops, &basis, &tpl, &Descriptor::Wks, &or).unwrap();
    assert_eq!(a.p2p, o.p2p);
    assert_eq!(a.condition_number, o.condition_number);
    assert!(
        a.condition_number > 1.5,
        "the test needs a non-orthogonal map: condition {}",
        a.condition_number
    );
    let polar = fmap::nearest_orthogonal(a.t.as_ref()).unwrap();
    assert!((&polar - &o.t).norm_max() < 1e-12);
    let k = o.aligned.ncols();
    let gram = |m: &Mat<f64>| {
        Mat::from_fn(k, k, |i, j| {
            (0..m.nrows())
                .map(|p| ops.mass[p] * m[(p, i)] * m[(p, j)])
                .sum::<f64>()
        })
    };
    let off = (gram(&o.aligned) - Mat::<f64>::identity(k, k)).norm_max();
    assert!(off < 1e-8, "orthogonal: |φ̃ᵀMφ̃ − I| = {off}");
    let off_fm = (gram(&a.aligned) - Mat::<f64>::identity(k, k)).norm_max();
    assert!(
        off_fm > 0.1,
        "the functional map's aligned basis is not orthonormal here: {off_fm}"
    );
    // Each orthogonal aligned function still follows the template's (the signs agree).
    let agree = (0..k.min(10)).filter(|&i| {
        let x: Vec<f64> = (0..o.aligned.nrows()).map(|p| o.aligned[(p, i)]).collect();
        let y: Vec<f64> = (0..o.aligned.nrows())
            .map(|p| tpl.basis.vectors[(o.p2p[p] as usize, i)])
            .collect();
        align::correlation(&x, &y, &ops.mass) > 0.5
    });
    assert!(
        agree.count() >= 8,
        "the orthogonal basis lost the template's functions"
    );
}

/// Aligning a shape to itself, stored with a shuffled vertex order, gives back the shuffle.
#[test]
fn self_alignment_of_a_shuffled_copy_recovers_the_permutation() {
    let (v, f) = lumpy_blob(3);
    let n = v.len();
    let g = SplitMix64::new(9);
    let mut perm: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        perm.swap(i, (g.at(i as u64) % (i as u64 + 1)) as usize);
    }
    // Shuffled copy: its vertex i is the template's vertex perm[i].
    let vs: Vec<[f64; 3]> = perm.iter().map(|&p| v[p]).collect();
    let mut inv = vec![0u32; n];
    for (i, &p) in perm.iter().enumerate() {
        inv[p] = i as u32;
    }
    let fs: Vec<[u32; 3]> = f.iter().map(|t| t.map(|x| inv[x as usize])).collect();
    let template = Mesh::from_triangles(v.clone(), f.clone(), &WeldOptions::default())
        .unwrap()
        .1;
    let input = Mesh::from_triangles(vs, fs, &WeldOptions::default())
        .unwrap()
        .1;
    let opts = AlignOptions::default();
    let tpl = Template::build(template, &Descriptor::Wks, &opts).unwrap();
    let ops = Operators::build(&input, &LaplacianOptions::default());
    let basis = eigenbasis(&ops.laplacian, &ops.mass, &EigenOptions::default()).unwrap();
    let a = align::align(&input, &ops, &basis, &tpl, &Descriptor::Wks, &opts).unwrap();
    let hits = (0..n).filter(|&i| a.p2p[i] as usize == perm[i]).count();
    assert!(
        hits as f64 >= 0.98 * n as f64,
        "{hits} of {n} vertices matched exactly"
    );
    assert!(!a.symmetry_flip);
    // T is orthogonal for an isometry (up to the basis's own rotations inside eigenspaces).
    let tt = a.t.transpose() * &a.t;
    let off = (&tt - Mat::<f64>::identity(32, 32)).norm_max();
    assert!(off < 0.05, "|TᵀT − I| = {off}");
    assert!(
        a.condition_number < 1.2,
        "condition number {}",
        a.condition_number
    );
    // The aligned basis is the template's basis on the input's vertices; signs all +1.
    for i in 1..10 {
        let x: Vec<f64> = (0..n).map(|p| a.aligned[(p, i)]).collect();
        let y: Vec<f64> = (0..n).map(|p| tpl.basis.vectors[(perm[p], i)]).collect();
        let c = align::correlation(&x, &y, &ops.mass);
        assert!(
            c > 0.99,
            "aligned φ_{i} correlates {c:.4} with the template's"
        );
    }
    assert!(
        (a.orientation.scale - 1.0).abs() < 0.01 && a.orientation.rms < 0.01,
        "{:?}",
        a.orientation
    );
    assert_eq!((a.shape_feature.nrows(), a.shape_feature.ncols()), (32, 20));
}

fn load(path: &Path) -> Mesh {
    Mesh::load(path, &WeldOptions::default()).unwrap().1
}

fn mean_error(cat: &Mesh, map: &[u32], gt: &[u32]) -> f64 {
    100.0
        * geodesic::geodesic_errors(&cat.vertices, &cat.faces, map, gt)
            .iter()
            .sum::<f64>()
        / gt.len() as f64
}

/// Lion → cat against the ground truth, next to the original implementation's maps measured the
/// same way (edge Dijkstra on the unit-area cat).
#[test]
fn lion_to_cat_is_at_least_as_accurate_as_the_original() {
    let (Some(data), Some(models)) = (shared_data(), shared_models()) else {
        return;
    };
    let cat = load(&data.join("pyfm-cat-lion/cat-00.off"));
    let lion = load(&data.join("pyfm-cat-lion/lion-00.off"));
    let (g, _) = read_golden(&models.join("ulrssm/golden/cat-lion.safetensors"));
    let gt: Vec<u32> = std::fs::read_to_string(data.join("pyfm-cat-lion/lion2cat"))
        .unwrap()
        .split_whitespace()
        .map(|s| s.parse().unwrap())
        .collect();
    let golden = |key: &str| -> Vec<u32> { g[key].data.iter().map(|&x| x as u32).collect() };
    let ops = Operators::build(&lion, &LaplacianOptions::default());
    let basis = eigenbasis(&ops.laplacian, &ops.mass, &EigenOptions::default()).unwrap();

    // Network path: smal.pth NN (compared entry by entry), then ZoomOut 30 → 100.
    let net = Descriptor::Network(Box::new(
        UlrssmNet::open(&models.join("ulrssm/smal.pth")).unwrap(),
    ));
    let no_zo = AlignOptions {
        zoomout: None,
        ..Default::default()
    };
    let tpl = Template::build(cat.clone(), &net, &no_zo).unwrap();
    let a = align::align(&lion, &ops, &basis, &tpl, &net, &no_zo).unwrap();
    let same = a
        .p2p
        .iter()
        .zip(golden("p2p_smal_nn"))
        .filter(|(x, y)| **x == *y)
        .count();
    assert!(
        same as f64 >= 0.995 * 5000.0,
        "NN maps agree on {same} of 5000 lion vertices"
    );
    let (ours_nn, orig_nn) = (
        mean_error(&cat, &a.p2p, &gt),
        mean_error(&cat, &golden("p2p_smal_nn"), &gt),
    );
    assert!(
        (ours_nn - orig_nn).abs() <= 0.1,
        "NN error {ours_nn:.3} vs original {orig_nn:.3}"
    );
    // (ZoomOut as the original runs it: intrinsic only.)
    let opts = AlignOptions {
        zoomout_extrinsic: 0.0,
        ..Default::default()
    };
    let a = align::align(&lion, &ops, &basis, &tpl, &net, &opts).unwrap();
    let (ours, orig) = (
        mean_error(&cat, &a.p2p, &gt),
        mean_error(&cat, &golden("p2p_smal_nn_plus_zo30to100"), &gt),
    );
    eprintln!("lion → cat, smal.pth: NN {ours_nn:.2} (original {orig_nn:.2}); + ZoomOut {ours:.2} (original {orig:.2})");
    assert!(
        ours <= orig + 0.02,
        "network + ZoomOut error {ours:.3} vs the original's {orig:.3}"
    );
    assert!(
        !a.symmetry_flip && a.condition_number < 5.0,
        "flip {} cond {}",
        a.symmetry_flip,
        a.condition_number
    );

    // Fallback: WKS + least-squares functional map + ZoomOut, against pyFM's best baseline.
    let tpl = Template::build(cat.clone(), &Descriptor::Wks, &opts).unwrap();
    let a = align::align(&lion, &ops, &basis, &tpl, &Descriptor::Wks, &opts).unwrap();
    let (ours, base) = (
        mean_error(&cat, &a.p2p, &gt),
        mean_error(
            &cat,
            &golden("p2p_pyfm_descr_plus_lap_plus_dcomm_plus_orient_zo100"),
            &gt,
        ),
    );
    eprintln!("lion → cat, WKS fallback: {ours:.2} (pyFM best baseline {base:.2})");
    assert!(
        ours <= base,
        "fallback error {ours:.3} vs the baseline's {base:.3}"
    );
}

/// Pose to pose on the Sumner horse (identity ground truth), both paths. Poses 2, 7 and 9;
/// docs/method.md "Accuracy" has all nine (several poses are much harder: 10–16 for both paths).
#[test]
fn horse_pose_to_pose_matches_the_identity() {
    let (Some(data), Some(models)) = (shared_data(), shared_models()) else {
        return;
    };
    let dir = data.join("sumner-poses/horse-poses");
    let reference = load(&dir.join("horse-poses-1.obj.gz"));
    let n = reference.vertices.len();
    let id: Vec<u32> = (0..n as u32).collect();
    let net = Descriptor::Network(Box::new(
        UlrssmNet::open(&models.join("ulrssm/smal.pth")).unwrap(),
    ));
    let opts = AlignOptions::default();
    let poses: Vec<Mesh> = [2, 7, 9]
        .iter()
        .map(|p| load(&dir.join(format!("horse-poses-{p}.obj.gz"))))
        .collect();
    for (name, d) in [("smal.pth", &net), ("wks", &Descriptor::Wks)] {
        let tpl = Template::build(reference.clone(), d, &opts).unwrap();
        let mut errs = Vec::new();
        for m in &poses {
            let ops = Operators::build(m, &LaplacianOptions::default());
            let basis = eigenbasis(&ops.laplacian, &ops.mass, &EigenOptions::default()).unwrap();
            let a = align::align(m, &ops, &basis, &tpl, d, &opts).unwrap();
            errs.push(mean_error(&reference, &a.p2p, &id));
        }
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        eprintln!("horse poses 2, 7, 9 → pose 1, {name}: errors ×100 {errs:.2?}, mean {mean:.2}");
        // Measured 1.6 / 1.0 / 4.1 (network) and 1.6 / 0.9 / 1.8 (WKS); a random map is ~50.
        assert!(mean < 4.0, "{name}: mean pose-to-pose error {mean:.2}");
    }
}

#[test]
fn cli_align_writes_the_map_in_file_order_and_reports_the_contract() {
    let d = common::temp_dir("cli-align");
    let (v, f) = lumpy_blob(3);
    let n = v.len();
    // The input: the template rotated by 90° about Y, its vertices written in reverse order.
    let rot = |p: &[f64; 3]| [p[2], p[1], -p[0]];
    let vi: Vec<[f64; 3]> = (0..n).rev().map(|i| rot(&v[i])).collect();
    let fi: Vec<[u32; 3]> = f.iter().map(|t| t.map(|x| (n - 1) as u32 - x)).collect();
    let (tp, ip) = (d.join("template.obj"), d.join("input.obj"));
    std::fs::write(&tp, common::obj_text(&v, &f)).unwrap();
    std::fs::write(&ip, common::obj_text(&vi, &fi)).unwrap();
    let map = d.join("map.txt");
    let st = d.join("alignment.safetensors");
    let out = Command::new(env!("CARGO_BIN_EXE_spectralflow"))
        .args([
            "align",
            ip.to_str().unwrap(),
            "--template",
            tp.to_str().unwrap(),
            "--features",
            "wks",
            "--map-out",
            map.to_str().unwrap(),
            "--out",
            st.to_str().unwrap(),
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "k",
        "condition_number",
        "sign_flips",
        "symmetry_flip",
        "rotation",
        "scale",
    ] {
        assert!(j.get(key).is_some(), "JSON key {key} missing: {j}");
    }
    for key in ["features", "fmap", "total"] {
        assert!(
            j["seconds"][key].as_f64().is_some(),
            "seconds.{key} missing: {j}"
        );
    }
    assert_eq!(j["k"], 32);
    assert_eq!(j["symmetry_flip"], false);
    // The rotation takes the input back: the inverse of (x, y, z) → (z, y, −x).
    let r = &j["rotation"];
    let want = [[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]];
    for a in 0..3 {
        for b in 0..3 {
            let got = r[a][b].as_f64().unwrap();
            assert!(
                (got - want[a][b]).abs() < 0.02,
                "rotation[{a}][{b}] = {got}, want {}",
                want[a][b]
            );
        }
    }
    assert!((j["scale"].as_f64().unwrap() - 1.0).abs() < 0.01);
    let lines: Vec<usize> = std::fs::read_to_string(&map)
        .unwrap()
        .lines()
        .map(|l| l.parse().unwrap())
        .collect();
    assert_eq!(lines.len(), n);
    let hits = (0..n).filter(|&i| lines[i] == n - 1 - i).count();
    assert!(
        hits as f64 >= 0.98 * n as f64,
        "{hits} of {n} map lines are the reversed order"
    );
    let (t, meta) = read_golden_any(&st);
    assert_eq!(t["aligned_basis"], vec![n, 32]);
    assert_eq!(t["t"], vec![32, 32]);
    assert_eq!(
        meta.get("format").map(String::as_str),
        Some("spectralflow-alignment-1")
    );
}

/// Shapes of every tensor of a safetensors file (any dtype) and its metadata.
fn read_golden_any(
    path: &Path,
) -> (
    std::collections::HashMap<String, Vec<usize>>,
    std::collections::HashMap<String, String>,
) {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    (
        st.tensors()
            .into_iter()
            .map(|(k, v)| (k, v.shape().to_vec()))
            .collect(),
        meta.metadata().clone().unwrap_or_default(),
    )
}

#[test]
fn cli_align_bad_inputs_give_clear_errors() {
    let d = common::temp_dir("cli-align-bad");
    let (v, f) = lumpy_blob(2);
    let good = d.join("good.obj");
    std::fs::write(&good, common::obj_text(&v, &f)).unwrap();
    let run = |args: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_spectralflow"))
            .args(args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "spectralflow {args:?} should fail");
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // A corrupt checkpoint.
    let bad = d.join("broken.pth");
    std::fs::write(&bad, b"PK\x03\x04 not really a zip archive at all").unwrap();
    let e = run(&[
        "align",
        good.to_str().unwrap(),
        "--template",
        good.to_str().unwrap(),
        "--features",
        bad.to_str().unwrap(),
    ]);
    assert!(e.contains("broken.pth") && e.contains("checkpoint"), "{e}");
    // A mesh with fewer vertices than k.
    let tiny = d.join("tiny.obj");
    std::fs::write(
        &tiny,
        "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n",
    )
    .unwrap();
    let e = run(&[
        "align",
        tiny.to_str().unwrap(),
        "--template",
        good.to_str().unwrap(),
        "--features",
        "wks",
    ]);
    assert!(e.contains("tiny.obj") && e.contains("k = 32"), "{e}");
    // A template with no faces.
    let nofaces = d.join("points.obj");
    std::fs::write(&nofaces, "v 0 0 0\nv 1 0 0\nv 0 1 0\n").unwrap();
    let e = run(&[
        "align",
        good.to_str().unwrap(),
        "--template",
        nofaces.to_str().unwrap(),
        "--features",
        "wks",
    ]);
    assert!(
        e.contains("points.obj") && e.to_lowercase().contains("face"),
        "{e}"
    );
}

/// ZoomOut's extrinsic term breaks an intrinsic symmetry: on an ellipsoid matched to itself
/// from the front/back-mirrored map (an exact isometry, so a fixed point of intrinsic ZoomOut),
/// the positions bring the map back to the identity; at weight 0 it is plain ZoomOut, exactly.
#[test]
fn zoomout_with_positions_undoes_a_front_back_mirror_that_intrinsic_zoomout_keeps() {
    let (v, f) = shapes::icosphere(3);
    let v: Vec<[f64; 3]> = v.iter().map(|p| [2.0 * p[0], p[1], 0.6 * p[2]]).collect();
    let (mesh, ops, basis) = mesh_basis(v, f, 30);
    let n = mesh.vertices.len();
    let phi = basis.vectors.as_ref();
    // The mirror x → −x, by brute force.
    let nearest = |q: [f64; 3]| {
        (0..n)
            .min_by(|&a, &b| dist2(mesh.vertices[a], q).total_cmp(&dist2(mesh.vertices[b], q)))
            .unwrap() as u32
    };
    let mirror: Vec<u32> = mesh
        .vertices
        .iter()
        .map(|p| nearest([-p[0], p[1], p[2]]))
        .collect();
    let away: Vec<usize> = (0..n)
        .filter(|&i| mesh.vertices[i][0].abs() > 0.2)
        .collect();
    let identity_share = |map: &[u32]| {
        away.iter().filter(|&&i| map[i] as usize == i).count() as f64 / away.len() as f64
    };
    assert_eq!(identity_share(&mirror), 0.0);
    let intrinsic = fmap::zoomout(&mirror, phi, &ops.mass, phi, 10, 30, 5, 64 << 20);
    assert!(
        identity_share(&intrinsic) < 0.05,
        "intrinsic ZoomOut left the mirror: {}",
        identity_share(&intrinsic)
    );
    let zero = fmap::zoomout_extrinsic(
        &mirror,
        phi,
        &ops.mass,
        phi,
        10,
        30,
        5,
        64 << 20,
        &mesh.vertices,
        &mesh.vertices,
        0.0,
    );
    assert_eq!(zero, intrinsic, "weight 0 is plain ZoomOut");
    // The back half folded onto the front (the failure of the dog-like animals' maps onto the
    // template): intrinsic ZoomOut does not repair it, the positions at weight 1 do.
    let folded: Vec<u32> = (0..n)
        .map(|i| {
            if mesh.vertices[i][0] < 0.0 {
                mirror[i]
            } else {
                i as u32
            }
        })
        .collect();
    let fi = fmap::zoomout(&folded, phi, &ops.mass, phi, 10, 30, 5, 64 << 20);
    assert!(
        identity_share(&fi) < 0.5,
        "intrinsic ZoomOut from the folded map: {}",
        identity_share(&fi)
    );
    let fe = fmap::zoomout_extrinsic(
        &folded,
        phi,
        &ops.mass,
        phi,
        10,
        30,
        5,
        64 << 20,
        &mesh.vertices,
        &mesh.vertices,
        1.0,
    );
    assert!(
        identity_share(&fe) > 0.95,
        "with positions from the folded map: {}",
        identity_share(&fe)
    );
    // The whole map mirrored takes a heavier weight.
    let me = fmap::zoomout_extrinsic(
        &mirror,
        phi,
        &ops.mass,
        phi,
        10,
        30,
        5,
        64 << 20,
        &mesh.vertices,
        &mesh.vertices,
        2.0,
    );
    assert!(
        identity_share(&me) > 0.95,
        "with positions from the mirror: {}",
        identity_share(&me)
    );
}

fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|d| (a[d] - b[d]).powi(2)).sum()
}

/// The template's descriptor side stored in `assets/` (`align::stored_side`, written by
/// `make-assets`) is the one `build_template` would compute, bit for bit: the eigenvalues,
/// eigenvectors, mass, positions and network descriptors. It serves only its own template
/// under its own network's weights (another template's or network's fingerprint reads as
/// absent), a broken file is an error naming it, and a template built on the stored side aligns
/// a mesh (the Sumner horse's first gallop frame) to exactly the map and `T` of a fresh one.
#[test]
fn the_stored_template_side_is_the_fresh_one_bit_for_bit() {
    use spectralflow::align::{stored_side, DescriptorSide};
    let (Some(data), Some(models)) = (shared_data(), shared_models()) else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let path = root.join(stored_side::DEFAULT_PATH);
    let net = UlrssmNet::open(&models.join("ulrssm/smal.pth")).unwrap();
    let fp_net = net.fingerprint.clone();
    let descriptor = Descriptor::Network(Box::new(net));
    let mesh = spectralflow::mesh::template::quadruped_mesh();
    let fp = spectralflow::data::dataset::fingerprint(&mesh);
    let stored = stored_side::load(&path, &fp, &fp_net)
        .unwrap()
        .expect("the stored side is the demo template's under smal.pth (run make-assets)");
    let opts = AlignOptions::default();
    let fresh = DescriptorSide::new(&mesh, &descriptor, &opts, "template").unwrap();
    let (s, f) = (&stored.geometry, &fresh.geometry);
    assert_eq!(s.evals, f.evals);
    assert_eq!(s.mass, f.mass);
    assert_eq!(s.verts, f.verts);
    assert_eq!(s.evecs, f.evecs);
    assert_eq!(stored.features, fresh.features);
    // Another template's or another network's fingerprint: not this file's side.
    assert!(stored_side::load(&path, "0000000000000000", &fp_net)
        .unwrap()
        .is_none());
    assert!(stored_side::load(&path, &fp, "another-network")
        .unwrap()
        .is_none());
    // A broken file: an error naming it.
    let d = common::temp_dir("stored-side");
    let cut = d.join("cut.safetensors");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = stored_side::load(&cut, &fp, &fp_net)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("cut.safetensors"), "{e}");
    // The same alignment through either template.
    let horse = load(&data.join("sumner-horse-gallop/horse-gallop-0001.obj.gz"));
    let ops = Operators::build(&horse, &LaplacianOptions::default());
    let basis = eigenbasis(&ops.laplacian, &ops.mass, &EigenOptions::default()).unwrap();
    let with_stored = Template::build_with_side(mesh.clone(), stored, &opts).unwrap();
    let with_fresh = Template::build(mesh, &descriptor, &opts).unwrap();
    let a = align::align(&horse, &ops, &basis, &with_stored, &descriptor, &opts).unwrap();
    let b = align::align(&horse, &ops, &basis, &with_fresh, &descriptor, &opts).unwrap();
    assert_eq!(a.p2p, b.p2p);
    assert_eq!(a.t, b.t);
    let _ = std::fs::remove_dir_all(&d);
}
