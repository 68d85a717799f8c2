//! The files in `assets/` are exactly what the project's own generator makes.

#[test]
fn demo_mesh_is_reproducible_from_its_generator() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/demo-blob.obj");
    let committed = std::fs::read_to_string(&path).expect("assets/demo-blob.obj (run `cargo run --release --bin make-assets`)");
    assert!(committed == spectralflow::mesh::shapes::demo_blob_obj(), "assets/demo-blob.obj differs from tools/make_assets.rs output");
    let (_, m) = spectralflow::Mesh::load(&path, &Default::default()).unwrap();
    assert_eq!(m.vertex_count(), 2562);
    assert_eq!(m.faces.len(), 5120);
}
