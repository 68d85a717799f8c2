//! The cotangent Laplacian and lumped mass against hand-computed cases and geometric facts.

mod common;

use spectralflow::laplacian::{LaplacianKind, LaplacianOptions, Operators};
use spectralflow::mesh::shapes;

fn ops(v: &[[f64; 3]], f: &[[u32; 3]], kind: LaplacianKind) -> Operators {
    Operators::from_parts(
        v,
        f,
        &LaplacianOptions {
            kind,
            mollify_factor: 0.0,
            ..Default::default()
        },
    )
}

#[test]
fn single_right_triangle_matches_hand_computation() {
    // Legs 1 along x and y: angles 90° at vertex 0, 45° at 1 and 2.
    let v = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let f = [[0u32, 1, 2]];
    for kind in [LaplacianKind::Cotan, LaplacianKind::IntrinsicDelaunay] {
        let o = ops(&v, &f, kind);
        let l = o.laplacian.to_dense();
        // Edge 0-1 is opposite vertex 2 (45°): w = cot45/2 = 0.5; edge 0-2 likewise; edge 1-2
        // is opposite the right angle: w = 0.
        let expect = [[1.0, -0.5, -0.5], [-0.5, 0.5, 0.0], [-0.5, 0.0, 0.5]];
        for i in 0..3 {
            for j in 0..3 {
                assert!(
                    (l[(i, j)] - expect[i][j]).abs() < 1e-12,
                    "{kind:?} L[{i},{j}] = {} expected {}",
                    l[(i, j)],
                    expect[i][j]
                );
            }
            assert!(
                (o.mass[i] - 0.5 / 3.0).abs() < 1e-15,
                "mass[{i}] = {}",
                o.mass[i]
            );
        }
    }
}

#[test]
fn regular_tetrahedron_matches_hand_computation() {
    let v = [
        [1.0, 1.0, 1.0],
        [1.0, -1.0, -1.0],
        [-1.0, 1.0, -1.0],
        [-1.0, -1.0, 1.0],
    ];
    let f = [[0u32, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]];
    let o = ops(&v, &f, LaplacianKind::IntrinsicDelaunay);
    let l = o.laplacian.to_dense();
    // All angles 60°: each edge has two opposite angles, w = (cot60 + cot60)/2 = 1/√3.
    let w = 1.0 / 3f64.sqrt();
    let edge: f64 = 8f64.sqrt();
    let area = 3f64.sqrt() / 4.0 * edge * edge;
    for i in 0..4 {
        for j in 0..4 {
            let e = if i == j { 3.0 * w } else { -w };
            assert!(
                (l[(i, j)] - e).abs() < 1e-12,
                "L[{i},{j}] = {} expected {e}",
                l[(i, j)]
            );
        }
        // Three faces meet at each vertex, one third of each: M_ii = area.
        assert!(
            (o.mass[i] - area).abs() < 1e-12,
            "mass {} expected {area}",
            o.mass[i]
        );
    }
    assert_eq!(o.flips, 0);
}

#[test]
fn flat_grid_is_the_five_point_stencil() {
    let (nx, ny, h) = (7, 5, 0.3);
    let (v, f) = shapes::grid(nx, ny, h);
    let o = ops(&v, &f, LaplacianKind::IntrinsicDelaunay);
    assert_eq!(
        o.flips, 0,
        "a right-isosceles grid is already Delaunay (diagonal weights are 0)"
    );
    let id = |i: usize, j: usize| j * nx + i;
    for j in 0..ny {
        for i in 0..nx {
            let a = id(i, j);
            let mut diag = 0.0;
            for (di, dj) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                let (ii, jj) = (i as i64 + di, j as i64 + dj);
                if ii < 0 || jj < 0 || ii >= nx as i64 || jj >= ny as i64 {
                    continue;
                }
                let b = id(ii as usize, jj as usize);
                // An axis edge on the boundary has one triangle (weight ½), inside two (1).
                let on_boundary = if di != 0 {
                    j == 0 || j == ny - 1
                } else {
                    i == 0 || i == nx - 1
                };
                let w = if on_boundary { 0.5 } else { 1.0 };
                assert!(
                    (o.laplacian.get(a, b) + w).abs() < 1e-12,
                    "L[{a},{b}] = {} expected {}",
                    o.laplacian.get(a, b),
                    -w
                );
                diag += w;
            }
            assert!((o.laplacian.get(a, a) - diag).abs() < 1e-12);
            // Diagonals of the squares carry weight 0.
            if i + 1 < nx && j + 1 < ny {
                assert!(o.laplacian.get(a, id(i + 1, j + 1)).abs() < 1e-12);
            }
        }
    }
    // Interior vertex: six triangles of area h²/2, one third each.
    assert!((o.mass[id(3, 2)] - h * h).abs() < 1e-14);
    assert!((o.area() - (nx - 1) as f64 * (ny - 1) as f64 * h * h).abs() < 1e-12);
}

#[test]
fn flat_grid_spectrum_converges_to_the_neumann_square() {
    // Continuous Neumann eigenvalues of the unit square: π²(p² + q²). The P1 discretization
    // converges at O(h²): the error must shrink by about 4 when h halves.
    let exact = {
        let mut e: Vec<f64> = (0..6)
            .flat_map(|p| {
                (0..6).map(move |q| std::f64::consts::PI.powi(2) * (p * p + q * q) as f64)
            })
            .collect();
        e.sort_by(|a, b| a.total_cmp(b));
        e
    };
    let k = 10;
    let mut errs = Vec::new();
    for nx in [9usize, 17, 33] {
        let (v, f) = shapes::grid(nx, nx, 1.0 / (nx - 1) as f64);
        let o = ops(&v, &f, LaplacianKind::IntrinsicDelaunay);
        let b = spectralflow::spectrum::eigenbasis(
            &o.laplacian,
            &o.mass,
            &spectralflow::EigenOptions {
                k,
                ..Default::default()
            },
        )
        .unwrap();
        let err = (1..k)
            .map(|i| ((b.values[i] - exact[i]) / exact[i]).abs())
            .fold(0.0, f64::max);
        assert!(b.values[0].abs() < 1e-9);
        errs.push(err);
    }
    assert!(errs[2] < 0.01, "relative error at h = 1/32: {}", errs[2]);
    for w in errs.windows(2) {
        let ratio = w[0] / w[1];
        assert!(
            ratio > 3.0 && ratio < 5.0,
            "error ratio {ratio} for halved h (errors {errs:?}); expected ≈ 4"
        );
    }
}

/// A planar mesh with obtuse triangles: a grid whose interior vertices are displaced.
fn perturbed_grid(n: usize, amount: f64) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let (mut v, f) = shapes::grid(n, n, 1.0);
    let rng = spectralflow::util::rng::SplitMix64::new(7);
    for (i, p) in v.iter_mut().enumerate() {
        let (x, y) = (i % n, i / n);
        if x > 0 && y > 0 && x < n - 1 && y < n - 1 {
            p[0] += amount * rng.uniform_pm1(2 * i as u64);
            p[1] += amount * rng.uniform_pm1(2 * i as u64 + 1);
        }
    }
    (v, f)
}

#[test]
fn intrinsic_delaunay_makes_every_weight_nonnegative_and_keeps_linear_precision() {
    let (v, f) = perturbed_grid(12, 0.4);
    let cot = ops(&v, &f, LaplacianKind::Cotan);
    let idt = ops(&v, &f, LaplacianKind::IntrinsicDelaunay);
    let positive_off = |o: &Operators| {
        let l = &o.laplacian;
        (0..l.nrows)
            .flat_map(|i| {
                (l.row_ptr[i]..l.row_ptr[i + 1])
                    .filter(move |&p| l.col_idx[p] as usize != i)
                    .map(move |p| l.values[p])
            })
            .filter(|&x| x > 1e-12)
            .count()
    };
    assert!(
        positive_off(&cot) > 0,
        "the test mesh must have non-Delaunay edges"
    );
    assert!(idt.flips > 0);
    assert_eq!(
        positive_off(&idt),
        0,
        "intrinsic Delaunay: every off-diagonal ≤ 0"
    );
    // Both operators reproduce linear functions on a flat mesh: (L x)_i = 0 at interior vertices.
    let n = 12;
    for o in [&cot, &idt] {
        for axis in 0..2 {
            let x: Vec<f64> = v.iter().map(|p| p[axis]).collect();
            let lx = o.laplacian.mul_vec(&x);
            for (i, &val) in lx.iter().enumerate() {
                let (a, b) = (i % n, i / n);
                if a > 0 && b > 0 && a < n - 1 && b < n - 1 {
                    assert!(val.abs() < 1e-10, "{:?}: (L x)_{i} = {val}", o.kind);
                }
            }
        }
        // Same total area (the mass is on the input triangulation).
        assert!((o.area() - cot.area()).abs() < 1e-12);
    }
}

#[test]
fn laplacian_is_symmetric_psd_with_constants_in_the_kernel() {
    let (v, f) = perturbed_grid(10, 0.45);
    for kind in [LaplacianKind::Cotan, LaplacianKind::IntrinsicDelaunay] {
        let o = ops(&v, &f, kind);
        assert!(o.laplacian.asymmetry() < 1e-12);
        let ones = vec![1.0; o.n()];
        assert!(o.laplacian.mul_vec(&ones).iter().all(|x| x.abs() < 1e-11));
        let (vals, _) = common::dense_generalized(&o.laplacian, &o.mass);
        assert!(vals[0] > -1e-9, "{kind:?}: smallest eigenvalue {}", vals[0]);
        assert!(
            vals[1] > 1e-6,
            "connected mesh: one zero eigenvalue, second is {}",
            vals[1]
        );
    }
}

#[test]
fn degenerate_triangles_give_finite_operators() {
    // A zero-area (collinear) triangle and a sliver, kept on purpose (the weld step would drop
    // the first): mollification must keep every entry finite and L PSD.
    let v = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [2.0, 0.0, 0.0],
        [1.0, 1e-12, 0.0],
        [1.0, 1.0, 0.0],
    ];
    let f = [[0u32, 1, 3], [1, 2, 3], [0, 3, 4], [3, 2, 4], [0, 2, 3]];
    let o = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    assert!(o.mollify_eps > 0.0);
    assert!(o.laplacian.values.iter().all(|x| x.is_finite()));
    assert!(o.mass.iter().all(|m| m.is_finite() && *m > 0.0));
    let (vals, _) = common::dense_generalized(&o.laplacian, &o.mass);
    assert!(vals.iter().all(|x| x.is_finite()) && vals[0] > -1e-8 * vals[vals.len() - 1]);
}

#[test]
fn separate_components_are_bridged_into_one_connected_spectrum() {
    // Two spheres side by side (a body and a detached "eye").
    let (mut v, mut f) = shapes::icosphere(2);
    let (v2, f2) = shapes::icosphere(1);
    let base = v.len() as u32;
    v.extend(
        v2.iter()
            .map(|p| [p[0] * 0.2 + 1.3, p[1] * 0.2, p[2] * 0.2]),
    );
    f.extend(f2.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    let opts = spectralflow::EigenOptions {
        k: 6,
        ..Default::default()
    };
    let bridged = Operators::from_parts(&v, &f, &LaplacianOptions::default());
    assert_eq!(bridged.components, 2);
    assert!(bridged.bridges > 0);
    let b = spectralflow::spectrum::eigenbasis(&bridged.laplacian, &bridged.mass, &opts).unwrap();
    assert!(
        b.values[0].abs() < 1e-9 && b.values[1] > 0.1,
        "one zero eigenvalue: {:?}",
        b.values
    );
    // Without bridges: two zero eigenvalues (each piece moves on its own).
    let loose = Operators::from_parts(
        &v,
        &f,
        &LaplacianOptions {
            bridge_components: false,
            ..Default::default()
        },
    );
    let b = spectralflow::spectrum::eigenbasis(&loose.laplacian, &loose.mass, &opts).unwrap();
    assert!(
        b.values[0].abs() < 1e-9 && b.values[1].abs() < 1e-9,
        "{:?}",
        b.values
    );
    // The bridges are exactly `bridge_vertices` weight-1 edges between the two pieces.
    let (a, b) = (bridged.laplacian.to_dense(), loose.laplacian.to_dense());
    let mut cross = 0;
    for i in 0..v.len() {
        for j in 0..v.len() {
            let d = a[(i, j)] - b[(i, j)];
            if i != j && d.abs() > 1e-12 {
                assert!(
                    ((i < base as usize) != (j < base as usize)) && (d + 1.0).abs() < 1e-12,
                    "L[{i},{j}] changed by {d}"
                );
                cross += 1;
            }
        }
    }
    assert_eq!(cross, 2 * LaplacianOptions::default().bridge_vertices);
}
