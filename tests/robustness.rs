//! The operators and the eigenbasis on the meshes people have: every shared mesh (game assets
//! split per material, scans with holes, several components, quads), and non-manifold input.

mod common;

use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{Mesh, WeldOptions};
use spectralflow::spectrum::{eigenbasis, smooth_start, EigenOptions};

fn check(name: &str, mesh: &Mesh) -> (usize, usize) {
    let ops = Operators::build(mesh, &LaplacianOptions::default());
    assert!(ops.laplacian.values.iter().all(|x| x.is_finite()), "{name}: non-finite L");
    assert!(ops.mass.iter().all(|m| m.is_finite() && *m > 0.0), "{name}: bad mass");
    let opts = EigenOptions { k: 32, start: Some(smooth_start(&mesh.vertices, 4)), ..Default::default() };
    let b = eigenbasis(&ops.laplacian, &ops.mass, &opts).unwrap();
    assert!(b.max_residual <= 1e-8, "{name}: max residual {}", b.max_residual);
    assert!(b.orthonormality_error <= 1e-10, "{name}: orthonormality error {}", b.orthonormality_error);
    // One connected low-frequency basis: a single zero eigenvalue even with several pieces.
    assert!(b.values[0].abs() < 1e-8 && b.values[1] > 1e-4, "{name}: {:?}", &b.values[..3]);
    assert!(b.values.iter().all(|v| v.is_finite()));
    (ops.components, ops.bridges)
}

#[test]
fn every_shared_mesh_gets_a_clean_connected_basis() {
    let Some(data) = common::shared_data() else { return };
    let mut files: Vec<_> = [
        "gltf-fox/Fox.glb",
        "threejs-morph/Horse.glb",
        "threejs-morph/Flamingo.glb",
        "static/spot/spot_triangulated.obj",
        "static/stanford-bunny/stanford-bunny.obj",
        "libigl-tutorial/camel_b.obj",
        "libigl-tutorial/cow.off",
        "libigl-tutorial/horse_quad.obj",
        "libigl-tutorial/lion.off",
        "pyfm-cat-lion/cat-00.off",
        "pyfm-cat-lion/lion-00.off",
        "sumner-poses/horse-poses/horse-poses-3.obj.gz",
    ]
    .iter()
    .map(|s| data.join(s))
    .collect();
    let mut q: Vec<_> = std::fs::read_dir(data.join("quaternius-animals")).unwrap().map(|e| e.unwrap().path()).filter(|p| p.extension().is_some_and(|e| e == "glb")).collect();
    q.sort();
    assert_eq!(q.len(), 11);
    files.extend(q);
    let mut multi = 0;
    for f in &files {
        let (raw, mesh) = Mesh::load(f, &WeldOptions::default()).unwrap_or_else(|e| panic!("{e}"));
        let (components, bridges) = check(&f.display().to_string(), &mesh);
        if components > 1 {
            multi += 1;
            assert!(bridges > 0);
        }
        eprintln!("{}: {} file vertices, {} welded, {} faces, {} components", f.display(), raw.positions.len(), mesh.vertex_count(), mesh.faces.len(), components);
    }
    assert!(multi > 0, "the shared set includes multi-component assets");
}

#[test]
fn non_manifold_edges_and_inconsistent_orientation_are_accepted() {
    // Three flaps sharing one edge (a "fin"), plus a flap with flipped orientation.
    let v = vec![
        [0.0, 0.0, 0.0], [0.0, 0.0, 1.0], // shared edge
        [1.0, 0.0, 0.5], [-1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, -1.0, 0.4],
        [1.5, 0.5, 0.5], [-1.5, 0.5, 0.4],
    ];
    let f = vec![[0u32, 1, 2], [0, 1, 3], [1, 0, 4], [0, 1, 5], [2, 1, 6], [1, 3, 7]];
    let (_, mesh) = Mesh::from_triangles(v, f, &WeldOptions::default()).unwrap();
    let ops = Operators::build(&mesh, &LaplacianOptions::default());
    let (vals, _) = common::dense_generalized(&ops.laplacian, &ops.mass);
    assert!(vals[0] > -1e-9 * vals[vals.len() - 1], "PSD: smallest eigenvalue {}", vals[0]);
    assert!(vals[1] > 1e-6, "connected");
    let b = eigenbasis(&ops.laplacian, &ops.mass, &EigenOptions { k: 6, ..Default::default() }).unwrap();
    for i in 0..6 {
        assert!((b.values[i] - vals[i]).abs() < 1e-9 * vals[5], "λ_{i}: {} vs dense {}", b.values[i], vals[i]);
    }
}
