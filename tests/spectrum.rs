//! The sparse eigensolver against faer's dense generalized solve, and known spectra.

mod common;

use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{shapes, Mesh, WeldOptions};
use spectralflow::spectrum::{eigenbasis, EigenOptions, SpectrumError};

fn check_against_dense(name: &str, v: Vec<[f64; 3]>, f: Vec<[u32; 3]>, k: usize) {
    let (_, mesh) = Mesh::from_triangles(v, f, &WeldOptions::default()).unwrap();
    let ops = Operators::build(&mesh, &LaplacianOptions::default());
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k,
            ..Default::default()
        },
    )
    .unwrap();
    // The partial reorthogonalization was at work (blocks that skipped the whole-basis pass).
    assert!(
        b.stats.skipped_passes > 0 || b.stats.blocks < 4,
        "{name}: {:?}",
        b.stats
    );
    assert!(
        b.max_residual <= 1e-8,
        "{name}: max residual {}",
        b.max_residual
    );
    assert!(
        b.orthonormality_error <= 1e-10,
        "{name}: orthonormality error {}",
        b.orthonormality_error
    );
    let (vals, phi) = common::dense_generalized(&ops.laplacian, &ops.mass);
    // Eigenvalues to 1e-9 relative (absolute near zero).
    for i in 0..k {
        let scale = vals[i].abs().max(1.0);
        assert!(
            (b.values[i] - vals[i]).abs() <= 1e-9 * scale,
            "{name}: λ_{i} = {} dense {}",
            b.values[i],
            vals[i]
        );
    }
    // Subspaces: group eigenvalues into clusters (relative gap < 1e-6 inside a cluster), compare
    // every complete cluster's subspace by principal angles.
    let mut start = 0;
    while start < k {
        let mut end = start + 1;
        while end < vals.len()
            && (vals[end] - vals[end - 1]).abs() < 1e-6 * vals[end].abs().max(1.0)
        {
            end += 1;
        }
        if end <= k {
            let cos = common::principal_cosines(
                b.vectors.as_ref().subcols(start, end - start),
                phi.as_ref().subcols(start, end - start),
                &ops.mass,
            );
            for c in cos {
                assert!(
                    (1.0 - c).abs() < 1e-8,
                    "{name}: eigenvectors {start}..{end}: principal cosine {c}"
                );
            }
        }
        start = end;
    }
    // Ascending, first eigenvalue zero (connected mesh: constants).
    assert!(b.values.windows(2).all(|w| w[0] <= w[1]));
    assert!(b.values[0].abs() < 1e-9);
}

#[test]
fn matches_dense_solve_on_a_sphere() {
    let (v, f) = shapes::icosphere(3); // 642 vertices
    check_against_dense("icosphere-3", v, f, 32);
}

#[test]
fn matches_dense_solve_on_an_irregular_open_surface() {
    // A bumpy height field with obtuse triangles and a boundary.
    let (mut v, f) = shapes::grid(30, 25, 0.04);
    let rng = spectralflow::util::rng::SplitMix64::new(3);
    for (i, p) in v.iter_mut().enumerate() {
        p[0] += 0.015 * rng.uniform_pm1(3 * i as u64);
        p[1] += 0.015 * rng.uniform_pm1(3 * i as u64 + 1);
        p[2] = 0.2 * (p[0] * 5.0).sin() * (p[1] * 4.0).cos();
    }
    check_against_dense("bumpy-grid", v, f, 32);
}

/// A basis capped at 40 vectors for 16 eigenpairs forces thick restarts (the kept Ritz vectors
/// and the pending block carried into the new basis); the result still matches the dense solve.
#[test]
fn thick_restarts_match_the_dense_solve() {
    let (mut v, f) = shapes::grid(30, 25, 0.04);
    for p in v.iter_mut() {
        p[2] = 0.2 * (p[0] * 5.0).sin() * (p[1] * 4.0).cos();
    }
    let (_, mesh) = Mesh::from_triangles(v, f, &WeldOptions::default()).unwrap();
    let ops = Operators::build(&mesh, &LaplacianOptions::default());
    let k = 16;
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k,
            max_basis: 40,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(b.stats.converged && b.stats.restarts >= 2, "{:?}", b.stats);
    assert!(
        b.max_residual <= 1e-8 && b.orthonormality_error <= 1e-10,
        "residual {} orthonormality {}",
        b.max_residual,
        b.orthonormality_error
    );
    let (vals, _) = common::dense_generalized(&ops.laplacian, &ops.mass);
    for i in 0..k {
        assert!(
            (b.values[i] - vals[i]).abs() <= 1e-9 * vals[i].abs().max(1.0),
            "λ_{i} = {} dense {}",
            b.values[i],
            vals[i]
        );
    }
}

#[test]
fn matches_dense_solve_on_shared_meshes() {
    let Some(data) = common::shared_data() else {
        return;
    };
    for rel in [
        "gltf-fox/Fox.glb",
        "quaternius-animals/Deer.glb",
        "threejs-morph/Horse.glb",
        "libigl-tutorial/camel_b.obj",
    ] {
        let (_, mesh) = Mesh::load(&data.join(rel), &WeldOptions::default()).unwrap();
        assert!(
            mesh.vertex_count() <= 2100,
            "{rel}: {} vertices",
            mesh.vertex_count()
        );
        check_against_dense(rel, mesh.vertices.clone(), mesh.faces.clone(), 32);
    }
}

#[test]
fn sphere_spectrum_approaches_l_l_plus_1_with_multiplicities() {
    let (v, f) = shapes::icosphere(4); // 2562 vertices, radius 1
    let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k: 25,
            ..Default::default()
        },
    )
    .unwrap();
    // l = 0..4: multiplicities 1, 3, 5, 7, 9 (25 in all), eigenvalue l(l+1) on the unit sphere.
    let mut i = 0;
    for l in 0..5usize {
        let exact = (l * (l + 1)) as f64;
        for _ in 0..(2 * l + 1) {
            let tol = 0.01 * exact.max(1.0);
            assert!(
                (b.values[i] - exact).abs() < tol,
                "λ_{i} = {} expected ≈ {exact} (l = {l})",
                b.values[i]
            );
            i += 1;
        }
    }
    assert!(b.max_residual <= 1e-8, "max residual {}", b.max_residual);
}

#[test]
fn deterministic_for_the_same_input() {
    let (v, f) = shapes::icosphere(3);
    let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    let o = EigenOptions {
        k: 16,
        ..Default::default()
    };
    let a = eigenbasis(&ops.laplacian, &ops.mass, &o).unwrap();
    let b = eigenbasis(&ops.laplacian, &ops.mass, &o).unwrap();
    assert_eq!(a.values, b.values);
    for j in 0..16 {
        for i in 0..v.len() {
            assert_eq!(a.vectors[(i, j)].to_bits(), b.vectors[(i, j)].to_bits());
        }
    }
}

#[test]
fn sign_convention_is_applied() {
    let (v, f) = shapes::icosphere(3);
    let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k: 12,
            ..Default::default()
        },
    )
    .unwrap();
    for j in 0..12 {
        let col: Vec<f64> = (0..v.len()).map(|i| b.vectors[(i, j)]).collect();
        let m3: f64 = col.iter().zip(&ops.mass).map(|(x, m)| m * x * x * x).sum();
        let a3: f64 = col
            .iter()
            .zip(&ops.mass)
            .map(|(x, m)| m * (x * x * x).abs())
            .sum();
        if m3.abs() > 1e-6 * a3 {
            assert!(
                m3 > 0.0,
                "eigenvector {j}: third moment {m3} must be positive"
            );
        } else {
            let (imax, _) = col.iter().enumerate().fold((0, 0.0f64), |best, (i, &x)| {
                if x.abs() > best.1 * (1.0 + 1e-9) {
                    (i, x.abs())
                } else {
                    best
                }
            });
            assert!(
                col[imax] > 0.0,
                "eigenvector {j}: largest entry must be positive"
            );
        }
    }
}

#[test]
fn k_larger_than_the_vertex_count_is_a_clear_error() {
    let v = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let ops = Operators::from_parts(&v, &[[0, 1, 2]], &LaplacianOptions::default());
    let err = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k: 4,
            ..Default::default()
        },
    )
    .unwrap_err();
    assert!(
        matches!(err, SpectrumError::TooManyEigenpairs { k: 4, n: 3 }),
        "{err}"
    );
    assert!(err.to_string().contains("only 3 vertices"), "{err}");
    // k = n is fine: the whole space.
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k: 3,
            ..Default::default()
        },
    )
    .unwrap();
    let (vals, _) = common::dense_generalized(&ops.laplacian, &ops.mass);
    for i in 0..3 {
        assert!((b.values[i] - vals[i]).abs() < 1e-9 * vals[2]);
    }
}

#[test]
fn large_k_for_the_correspondence_network() {
    // The network needs k = 128.
    let (v, f) = shapes::icosphere(3);
    check_against_dense("icosphere-3, k = 128", v, f, 128);
}

#[test]
fn tiny_meshes_with_k_close_to_n() {
    for level in [0u32, 1] {
        let (v, f) = shapes::icosphere(level); // 12 and 42 vertices
        let n = v.len();
        let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
        let (vals, _) = common::dense_generalized(&ops.laplacian, &ops.mass);
        for k in [n - 3, n - 1, n] {
            let b = eigenbasis(
                &ops.laplacian,
                &ops.mass,
                &EigenOptions {
                    k,
                    ..Default::default()
                },
            )
            .unwrap();
            assert_eq!(b.values.len(), k);
            for i in 0..k {
                assert!(
                    (b.values[i] - vals[i]).abs() <= 1e-9 * vals[n - 1],
                    "n {n} k {k}: λ_{i} = {} dense {}",
                    b.values[i],
                    vals[i]
                );
            }
            assert!(b.orthonormality_error <= 1e-10);
        }
    }
}

/// A tolerance near f64's floor for this operator (3e-13): the residual estimates pass before
/// the true residuals do, so the first polish falls short (2e-10 against a limit of 3.6e-12,
/// measured) and the iteration goes on from the polished vectors — the Krylov basis was freed
/// for the polish and is rebuilt from them — until the polish reaches the limit.
#[test]
fn a_polish_that_falls_short_goes_on_from_the_polished_vectors() {
    let (v, f) = shapes::icosphere(3);
    let ops = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    let tol = 3e-13;
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k: 16,
            tol,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(b.stats.converged && b.stats.restarts >= 1, "{:?}", b.stats);
    let (vals, _) = common::dense_generalized(&ops.laplacian, &ops.mass);
    for i in 0..16 {
        assert!(
            (b.values[i] - vals[i]).abs() <= 1e-9 * vals[i].abs().max(1.0),
            "λ_{i} = {} dense {}",
            b.values[i],
            vals[i]
        );
    }
    let lim = tol * b.values[15].max(1.0);
    assert!(
        b.max_residual <= lim && b.orthonormality_error <= 1e-10,
        "residual {} (limit {lim:.2e}), orthonormality {}",
        b.max_residual,
        b.orthonormality_error
    );
}

/// Convergence is a contract: a solve that stops (restart limit) before its residuals meet the
/// tolerance is `SpectrumError::NotConverged`, naming the residual reached, unless
/// `best_effort` asks for the basis anyway — then `converged` is false and the residuals say
/// how far it got (here an unreachable tolerance, one restart).
#[test]
fn a_basis_that_did_not_converge_is_an_error_unless_best_effort() {
    let (v, f) = spectralflow::mesh::shapes::icosphere(3);
    let ops = spectralflow::laplacian::Operators::from_parts(&v, &f, &Default::default());
    let opts = spectralflow::EigenOptions {
        k: 16,
        tol: 1e-300,
        max_restarts: 1,
        ..Default::default()
    };
    match spectralflow::spectrum::eigenbasis(&ops.laplacian, &ops.mass, &opts) {
        Err(spectralflow::spectrum::SpectrumError::NotConverged {
            max_residual,
            tol,
            restarts,
        }) => {
            assert!(
                max_residual > 0.0 && max_residual.is_finite() && tol == 1e-300 && restarts <= 1,
                "{max_residual} {tol} {restarts}"
            );
        }
        other => panic!(
            "expected NotConverged, got {:?}",
            other.map(|b| b.max_residual)
        ),
    }
    let b = spectralflow::spectrum::eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &spectralflow::EigenOptions {
            best_effort: true,
            ..opts.clone()
        },
    )
    .unwrap();
    assert!(!b.stats.converged && b.max_residual > 1e-300);
    // With the default tolerance the same mesh converges.
    let ok = spectralflow::spectrum::eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &spectralflow::EigenOptions {
            k: 16,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(ok.stats.converged && ok.max_residual < 1e-8);
}
