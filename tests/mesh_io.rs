//! Mesh readers, welding and normalization, and the clear errors bad files must give.

mod common;

use std::path::Path;

use spectralflow::mesh::{load_raw, Mesh, MeshError, WeldOptions};

use common::glb;

fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn err_of(path: &Path) -> String {
    match Mesh::load(path, &WeldOptions::default()) {
        Ok(_) => panic!("{} loaded but should not", path.display()),
        Err(e) => e.to_string(),
    }
}

/// A unit cube made of 6 quads, vertex order 0..8, plus one unreferenced vertex at the end.
const CUBE_OBJ: &str = "# cube\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nv 5 5 5\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl red\nf 1/1 4/4 3/3 2/2\nf 5/1 6/2 7/3 8/4\nusemtl blue\nf 1 2 6 5\nf -6 -5 -1 -2\nf 3 4 8 7\nf 4 1 5 8\n";

#[test]
fn obj_quads_negative_indices_groups_and_file_order() {
    let d = common::temp_dir("obj");
    let p = write(&d, "cube.obj", CUBE_OBJ.as_bytes());
    let raw = load_raw(&p).unwrap();
    assert_eq!(raw.positions.len(), 9);
    assert_eq!(
        raw.positions[8],
        [5.0, 5.0, 5.0],
        "file order kept, unreferenced vertex kept"
    );
    assert_eq!(raw.triangles.len(), 12, "6 quads fan-triangulated");
    assert_eq!(raw.triangles[0], [0, 3, 2]);
    // `f -6 -5 -1 -2` with 9 vertices defined: 0-based 3, 4, 8, 7.
    assert_eq!(raw.triangles[6], [3, 4, 8]);
    assert_eq!(
        raw.groups,
        vec!["".to_string(), "red".into(), "blue".into()]
    );
    assert_eq!(raw.triangle_groups[0], 1);
    assert_eq!(raw.triangle_groups[4], 2);
    assert!(raw.triangle_texcoords.is_some());
}

#[test]
fn gzip_variant_reads_the_same() {
    use std::io::Write;
    let d = common::temp_dir("gz");
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(CUBE_OBJ.as_bytes()).unwrap();
    let gz = write(&d, "cube.obj.gz", &enc.finish().unwrap());
    let plain = write(&d, "cube.obj", CUBE_OBJ.as_bytes());
    let (a, b) = (load_raw(&gz).unwrap(), load_raw(&plain).unwrap());
    assert_eq!(a.positions, b.positions);
    assert_eq!(a.triangles, b.triangles);
}

#[test]
fn welding_merges_duplicates_keeps_the_map_and_drops_unreferenced() {
    // Two triangles as a soup (6 file vertices, 4 positions), one degenerate face, one
    // duplicate face with the opposite orientation, and an unreferenced vertex.
    let obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 9 9 9\nv 0.9 0.9 0\n\
               f 1 2 3\nf 4 5 6\nf 1 2 4\nf 6 5 4\n";
    let d = common::temp_dir("weld");
    let p = write(&d, "soup.obj", obj.as_bytes());
    let (raw, m) = Mesh::load(&p, &WeldOptions::default()).unwrap();
    assert_eq!(raw.positions.len(), 8);
    assert_eq!(m.vertex_count(), 4);
    assert_eq!(m.faces.len(), 2);
    assert_eq!(m.report.merged, 2);
    assert_eq!(m.report.degenerate_faces, 1);
    assert_eq!(m.report.duplicate_faces, 1);
    assert_eq!(m.report.unreferenced, 2);
    assert_eq!(m.weld_map[..6], [0, 1, 2, 1, 3, 2]);
    // Unreferenced vertices map to their nearest kept vertex: (9,9,9) and (0.9,0.9,0) → (1,1,0).
    assert_eq!(m.weld_map[6], 3);
    assert_eq!(m.weld_map[7], 3);
    // Back to the file's frame and order.
    let back = m.to_file_positions(&m.vertices);
    for i in 0..6 {
        for a in 0..3 {
            assert!((back[i][a] - raw.positions[i][a]).abs() < 1e-12);
        }
    }
}

#[test]
fn weld_tolerance_is_relative_to_the_bounding_box() {
    let obj =
        "v 0 0 0\nv 10 0 0\nv 0 10 0\nv 10.000001 0 0\nv 10 10 0\nv 0 10 0\nf 1 2 3\nf 4 5 6\n";
    let d = common::temp_dir("weldtol");
    let p = write(&d, "near.obj", obj.as_bytes());
    // 1e-6 relative to diag 14.1 = 1.4e-5 > 1e-6 offset: merged.
    let (_, m) = Mesh::load(&p, &WeldOptions { tolerance: 1e-6 }).unwrap();
    assert_eq!(m.vertex_count(), 4);
    // Exact-match welding keeps the near vertex apart.
    let (_, m) = Mesh::load(&p, &WeldOptions { tolerance: 0.0 }).unwrap();
    assert_eq!(m.vertex_count(), 5);
}

#[test]
fn normalization_puts_the_bbox_centre_at_the_origin_and_the_farthest_vertex_at_1() {
    let d = common::temp_dir("norm");
    let p = write(
        &d,
        "cube.obj",
        CUBE_OBJ
            .replace("v 5 5 5\n", "")
            .replace("-6 -5 -1 -2", "-7 -6 -2 -3")
            .as_bytes(),
    );
    let (_, m) = Mesh::load(&p, &WeldOptions::default()).unwrap();
    let r = m
        .vertices
        .iter()
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
        .fold(0.0f64, f64::max);
    assert!((r - 1.0).abs() < 1e-12);
    assert_eq!(m.normalization.center, [0.5, 0.5, 0.5]);
    assert!((m.normalization.scale - 2.0 / 3f64.sqrt()).abs() < 1e-12);
}

#[test]
fn off_reader() {
    let off = "OFF\n# comment\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n3 0 2 3\n";
    let d = common::temp_dir("off");
    let raw = load_raw(&write(&d, "q.off", off.as_bytes())).unwrap();
    assert_eq!(raw.positions.len(), 4);
    assert_eq!(raw.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 2, 3]]);
}

fn ply_header(format: &str, nv: usize, nf: usize) -> String {
    format!("ply\nformat {format} 1.0\ncomment test\nelement vertex {nv}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face {nf}\nproperty list uchar int vertex_indices\nelement extra 1\nproperty double unused\nend_header\n")
}

fn ply_binary(big_endian: bool) -> Vec<u8> {
    let mut b = ply_header(
        if big_endian {
            "binary_big_endian"
        } else {
            "binary_little_endian"
        },
        4,
        2,
    )
    .into_bytes();
    let f32b = |x: f32| {
        if big_endian {
            x.to_be_bytes()
        } else {
            x.to_le_bytes()
        }
    };
    let i32b = |x: i32| {
        if big_endian {
            x.to_be_bytes()
        } else {
            x.to_le_bytes()
        }
    };
    for (p, c) in [
        ([0.0f32, 0.0, 0.0], [255u8, 0, 0]),
        ([1.0, 0.0, 0.0], [0, 255, 0]),
        ([1.0, 1.0, 0.5], [0, 0, 255]),
        ([0.0, 1.0, 0.0], [255, 255, 255]),
    ] {
        for x in p {
            b.extend(f32b(x));
        }
        b.extend(c);
    }
    b.push(4);
    for i in [0, 1, 2, 3] {
        b.extend(i32b(i));
    }
    b.push(3);
    for i in [0, 2, 3] {
        b.extend(i32b(i));
    }
    b.extend(if big_endian {
        7.0f64.to_be_bytes()
    } else {
        7.0f64.to_le_bytes()
    });
    b
}

#[test]
fn ply_ascii_and_binary_agree() {
    let d = common::temp_dir("ply");
    let ascii = ply_header("ascii", 4, 2) + "0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0.5 0 0 255\n0 1 0 255 255 255\n4 0 1 2 3\n3 0 2 3\n7.0\n";
    let a = load_raw(&write(&d, "a.ply", ascii.as_bytes())).unwrap();
    let le = load_raw(&write(&d, "le.ply", &ply_binary(false))).unwrap();
    let be = load_raw(&write(&d, "be.ply", &ply_binary(true))).unwrap();
    for r in [&le, &be] {
        assert_eq!(r.positions, a.positions);
        assert_eq!(r.triangles, a.triangles);
        assert_eq!(r.colors, a.colors);
    }
    assert_eq!(a.positions[2], [1.0, 1.0, 0.5]);
    assert_eq!(a.triangles.len(), 3);
    assert_eq!(a.colors.as_ref().unwrap()[1], [0.0, 1.0, 0.0]);
}

#[test]
fn glb_node_transforms_are_applied_and_every_primitive_read() {
    // One triangle mesh instanced by two nodes: a parent translated by (1, 2, 3) with a child
    // scaled by 2, and a second root node with no transform.
    let mut bin = Vec::new();
    for p in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        for x in p {
            bin.extend(x.to_le_bytes());
        }
    }
    for i in [0u16, 1, 2] {
        bin.extend(i.to_le_bytes());
    }
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0,2]}}],
        "nodes":[{{"translation":[1,2,3],"children":[1]}},{{"scale":[2,2,2],"mesh":0}},{{"mesh":0}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                     {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}}],
        "buffers":[{{"byteLength":{}}}]}}"#,
        bin.len()
    );
    let d = common::temp_dir("glb");
    let raw = load_raw(&write(&d, "t.glb", &glb(&json, &bin))).unwrap();
    assert_eq!(raw.positions.len(), 6);
    assert_eq!(
        raw.positions[..3],
        [[1.0, 2.0, 3.0], [3.0, 2.0, 3.0], [1.0, 4.0, 3.0]]
    );
    assert_eq!(
        raw.positions[3..],
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    );
    assert_eq!(raw.triangles, vec![[0, 1, 2], [3, 4, 5]]);
}

#[test]
fn shared_gltf_assets_weld_to_their_known_vertex_counts() {
    let Some(data) = common::shared_data() else {
        return;
    };
    // SOURCES.md: Fox 1728 file vertices → 290 positions.
    let (raw, m) = Mesh::load(&data.join("gltf-fox/Fox.glb"), &WeldOptions::default()).unwrap();
    assert_eq!(raw.positions.len(), 1728);
    assert_eq!(m.vertex_count(), 290);
    assert_eq!(m.faces.len(), 576);
    for name in ["Deer", "Wolf", "Horse"] {
        let (raw, m) = Mesh::load(
            &data.join(format!("quaternius-animals/{name}.glb")),
            &WeldOptions::default(),
        )
        .unwrap();
        assert!(
            (3700..=5000).contains(&raw.positions.len()),
            "{name}: {}",
            raw.positions.len()
        );
        assert!(
            (900..=1300).contains(&m.vertex_count()),
            "{name}: welded {}",
            m.vertex_count()
        );
    }
    let (_, m) = Mesh::load(
        &data.join("sumner-horse-gallop/horse-gallop-0001.obj.gz"),
        &WeldOptions::default(),
    )
    .unwrap();
    assert_eq!(m.vertex_count(), 8431);
    assert_eq!(m.faces.len(), 16843);
}

// ---- bad inputs: each a clear error naming the file, the place and what was expected ----

#[test]
fn empty_file() {
    let d = common::temp_dir("bad-empty");
    let e = err_of(&write(&d, "empty.obj", b""));
    assert!(e.contains("empty.obj") && e.contains("empty file"), "{e}");
}

#[test]
fn truncated_binary_ply() {
    let d = common::temp_dir("bad-ply");
    let full = ply_binary(false);
    let e = err_of(&write(&d, "cut.ply", &full[..full.len() - 20]));
    assert!(
        e.contains("cut.ply") && e.contains("truncated") && e.contains("element 'face'"),
        "{e}"
    );
}

#[test]
fn obj_with_out_of_range_indices() {
    let d = common::temp_dir("bad-idx");
    let e = err_of(&write(
        &d,
        "idx.obj",
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n",
    ));
    assert!(
        e.contains("idx.obj") && e.contains("line 4") && e.contains("found 4"),
        "{e}"
    );
}

#[test]
fn nan_and_inf_coordinates() {
    let d = common::temp_dir("bad-nan");
    let e = err_of(&write(
        &d,
        "nan.obj",
        b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
    ));
    assert!(
        e.contains("nan.obj") && e.contains("line 2") && e.contains("finite"),
        "{e}"
    );
    let e = err_of(&write(
        &d,
        "inf.off",
        b"OFF\n3 1 0\n0 0 0\n1 inf 0\n0 1 0\n3 0 1 2\n",
    ));
    assert!(
        e.contains("inf.off") && e.contains("vertex 1") && e.contains("finite"),
        "{e}"
    );
}

#[test]
fn mesh_with_no_faces() {
    let d = common::temp_dir("bad-nofaces");
    let e = err_of(&write(&d, "points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"));
    assert!(e.contains("points.obj") && e.contains("no faces"), "{e}");
}

#[test]
fn all_faces_degenerate() {
    let d = common::temp_dir("bad-degenerate");
    let e = err_of(&write(
        &d,
        "line.obj",
        b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n",
    ));
    assert!(
        e.contains("line.obj") && e.contains("all 2 faces are degenerate"),
        "{e}"
    );
}

#[test]
fn glb_with_no_mesh() {
    let d = common::temp_dir("bad-glb");
    let e = err_of(&write(
        &d,
        "empty.glb",
        &glb(
            r#"{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[]}]}"#,
            &[],
        ),
    ));
    assert!(
        e.contains("empty.glb") && e.contains("at least one mesh"),
        "{e}"
    );
    let e = err_of(&write(&d, "junk.glb", b"glTF\x02\x00\x00\x00garbage"));
    assert!(e.contains("junk.glb") && e.contains("glTF"), "{e}");
}

#[test]
fn unknown_extension_and_missing_file() {
    let d = common::temp_dir("bad-ext");
    let e = err_of(&write(&d, "mesh.stl", b"solid x"));
    assert!(e.contains("mesh.stl") && e.contains("unsupported"), "{e}");
    let e = err_of(&d.join("nope.obj"));
    assert!(e.contains("nope.obj"), "{e}");
    assert!(matches!(
        Mesh::load(&d.join("nope.obj"), &WeldOptions::default()),
        Err(MeshError::Io { .. })
    ));
}

#[test]
fn truncated_off_and_bad_gzip() {
    let d = common::temp_dir("bad-off");
    let e = err_of(&write(&d, "short.off", b"OFF\n4 2 0\n0 0 0\n1 0 0\n"));
    assert!(
        e.contains("short.off") && e.contains("4 vertices, found 2"),
        "{e}"
    );
    let e = err_of(&write(&d, "bad.obj.gz", b"not gzip at all"));
    assert!(e.contains("bad.obj.gz") && e.contains("gzip"), "{e}");
}

#[test]
fn obj_output_keeps_the_file_topology_uvs_colours_and_groups() {
    let d = common::temp_dir("obj-out");
    let src = "v 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl skin\nf 1/1 2/2 3/3\nusemtl eye\nf 1/1 3/3 4/4\n";
    let p = write(&d, "in.obj", src.as_bytes());
    let raw = load_raw(&p).unwrap();
    let moved: Vec<[f64; 3]> = raw
        .positions
        .iter()
        .map(|q| [q[0] + 1.0, q[1], q[2] * 2.0])
        .collect();
    let out = d.join("out.obj");
    spectralflow::mesh::io::write_obj(&out, &raw, &moved).unwrap();
    let back = load_raw(&out).unwrap();
    assert_eq!(back.positions, moved);
    assert_eq!(back.triangles, raw.triangles);
    assert_eq!(back.texcoords, raw.texcoords);
    assert_eq!(back.triangle_texcoords, raw.triangle_texcoords);
    assert_eq!(back.colors, raw.colors);
    assert_eq!(back.groups, raw.groups);
    assert_eq!(back.triangle_groups, raw.triangle_groups);
    // No temporary file is left beside the output.
    let left: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn glb_with_accessors_past_their_buffer_is_an_error() {
    let bin = vec![0u8; 48];
    // 300 positions claimed in a 48-byte buffer.
    let json = r#"{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],
        "meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],
        "accessors":[{"bufferView":0,"componentType":5126,"count":300,"type":"VEC3","min":[0,0,0],"max":[1,1,1]}],
        "bufferViews":[{"buffer":0,"byteOffset":0,"byteLength":3600}],
        "buffers":[{"byteLength":48}]}"#;
    let d = common::temp_dir("bad-accessor");
    let e = err_of(&write(&d, "past.glb", &glb(json, &bin)));
    assert!(e.contains("past.glb"), "{e}");
}

#[test]
fn header_counts_larger_than_the_file_do_not_exhaust_memory() {
    let d = common::temp_dir("bad-count");
    let e = err_of(&write(&d, "huge.off", b"OFF\n1000000000000 1 0\n0 0 0\n"));
    assert!(e.contains("huge.off") && e.contains("vertices"), "{e}");
    let e = err_of(&write(&d, "huge.ply", b"ply\nformat ascii 1.0\nelement vertex 1000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n"));
    assert!(e.contains("huge.ply") && e.contains("truncated"), "{e}");
}

/// A one-triangle glTF document (positions and u16 indices in buffer 0) with `nodes`, `extra`
/// top-level members and `position` as the POSITION accessor's index; its GLB bytes.
fn triangle_glb(nodes: &str, extra: &str, position: &str) -> Vec<u8> {
    let mut bin = Vec::new();
    for x in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        bin.extend(x.to_le_bytes());
    }
    for i in [0u16, 1, 2] {
        bin.extend(i.to_le_bytes());
    }
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":{nodes},
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":{position}}},"indices":1}}]}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                     {{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}},
                     {{"bufferView":0,"componentType":5126,"count":4,"type":"VEC2"}},
                     {{"bufferView":0,"componentType":5125,"count":3,"type":"VEC3"}},
                     {{"bufferView":0,"componentType":5126,"count":3,"type":"SCALAR"}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":6}}],
        "buffers":[{{"byteLength":42}}]{extra}}}"#
    );
    glb(&json, &bin)
}

/// Malformed glTF documents that once hung, exhausted memory, panicked inside the `gltf` crate
/// or read the wrong bytes (issue [robust]) are refused before they are read, in well under a
/// second, with the file and the place named — by the mesh reader and the animation reader
/// alike; the well-formed document beside them still reads.
#[test]
fn malformed_gltf_documents_are_refused_before_they_are_read() {
    let d = common::temp_dir("gltf-check");
    let ok = write(&d, "ok.glb", &triangle_glb(r#"[{"mesh":0}]"#, "", "0"));
    assert_eq!(load_raw(&ok).unwrap().positions.len(), 3);
    let cases: [(&str, Vec<u8>, &str); 9] = [
        (
            "self-cycle",
            triangle_glb(r#"[{"mesh":0,"children":[0]}]"#, "", "0"),
            "cycle",
        ),
        (
            "two-cycle",
            triangle_glb(r#"[{"mesh":0,"children":[1]},{"children":[0]}]"#, "", "0"),
            "own ancestor",
        ),
        (
            "shared-child",
            triangle_glb(
                r#"[{"mesh":0,"children":[2]},{"children":[2]},{}]"#,
                "",
                "0",
            ),
            "child of one node",
        ),
        (
            "child-past",
            triangle_glb(r#"[{"mesh":0,"children":[7]}]"#, "", "0"),
            "children indices below 1",
        ),
        (
            "position-past",
            triangle_glb(r#"[{"mesh":0}]"#, "", "9"),
            "attributes.POSITION",
        ),
        (
            "position-vec2",
            triangle_glb(r#"[{"mesh":0}]"#, "", "2"),
            "FLOAT VEC3",
        ),
        (
            "position-uint",
            triangle_glb(r#"[{"mesh":0}]"#, "", "3"),
            "FLOAT VEC3",
        ),
        (
            "ibm-past",
            triangle_glb(
                r#"[{"mesh":0,"skin":0},{}]"#,
                r#","skins":[{"joints":[1],"inverseBindMatrices":1}]"#,
                "0",
            ),
            "inverseBindMatrices",
        ),
        (
            "channel-node",
            triangle_glb(
                r#"[{"mesh":0}]"#,
                r#","animations":[{"samplers":[{"input":4,"output":0}],"channels":[{"sampler":0,"target":{"node":5,"path":"translation"}}]}]"#,
                "0",
            ),
            "channels[0].target",
        ),
    ];
    for (name, bytes, want) in cases {
        let p = write(&d, &format!("{name}.glb"), &bytes);
        let t = std::time::Instant::now();
        let e = err_of(&p);
        assert!(
            e.contains(&format!("{name}.glb")) && e.contains(want),
            "{name}: {e}"
        );
        let e2 = spectralflow::data::gltf_anim::AnimatedGltf::open(&p)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e2.contains(&format!("{name}.glb")),
            "{name} (animation reader): {e2}"
        );
        assert!(t.elapsed().as_secs_f64() < 5.0, "{name}: {:?}", t.elapsed());
    }
}

/// External buffers and images resolve only to regular files beside the document: an absolute
/// path, a device, `..` out of the folder or a scheme is refused without reading it; a buffer
/// file beside the document reads.
#[test]
fn gltf_buffer_uris_stay_beside_the_document() {
    let d = common::temp_dir("gltf-uri");
    let mut bin = Vec::new();
    for x in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        bin.extend(x.to_le_bytes());
    }
    std::fs::write(d.join("tri.bin"), &bin).unwrap();
    let doc = |uri: &str| {
        format!(
            r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0}}],
            "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],
            "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}}],
            "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}}],
            "buffers":[{{"byteLength":36,"uri":"{uri}"}}]}}"#
        )
    };
    assert_eq!(
        load_raw(&write(&d, "ok.gltf", doc("tri.bin").as_bytes()))
            .unwrap()
            .positions
            .len(),
        3
    );
    let outside = d.parent().unwrap().join("spectralflow-outside.bin");
    std::fs::write(&outside, &bin).unwrap();
    for (name, uri) in [
        ("zero", "/dev/zero"),
        ("abs", outside.to_str().unwrap()),
        ("up", "../spectralflow-outside.bin"),
        ("scheme", "file:///dev/zero"),
        ("dir", "."),
    ] {
        let t = std::time::Instant::now();
        let e = err_of(&write(&d, &format!("{name}.gltf"), doc(uri).as_bytes()));
        assert!(
            e.contains(&format!("{name}.gltf")) && e.contains("buffer 0"),
            "{name}: {e}"
        );
        assert!(t.elapsed().as_secs_f64() < 5.0, "{name}: {:?}", t.elapsed());
    }
    let _ = std::fs::remove_file(outside);
}

/// Gzip inflation is capped (`mesh::io::max_inflated_bytes`): a small `.obj.gz` that inflates
/// past the cap is refused with the file named, having inflated no more than the cap.
#[test]
fn gzip_inflation_is_capped() {
    use std::io::Write;
    let d = common::temp_dir("gz-cap");
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    enc.write_all(CUBE_OBJ.as_bytes()).unwrap();
    enc.write_all(&vec![b' '; 4 << 20]).unwrap();
    let bytes = enc.finish().unwrap();
    assert!(bytes.len() < 64 << 10, "{} bytes compressed", bytes.len());
    let p = write(&d, "bomb.obj.gz", &bytes);
    let run = |cap: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_spectralflow"))
            .args(["spectrum", "--k", "4", "--json"])
            .arg(&p)
            .env("SPECTRALFLOW_MAX_INFLATED", cap)
            .output()
            .unwrap()
    };
    let o = run("1000000");
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success()
            && e.contains("bomb.obj.gz")
            && e.contains("at most 1000000 bytes once inflated"),
        "{e}"
    );
    // Under a cap it fits, the same file reads.
    let o = run("100000000");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// A polygon of more corners than `util::limits::MAX_POLYGON_CORNERS` is refused at once by the
/// OBJ, OFF and PLY readers, the file and line named, with the remedy — fan-triangulated, a
/// 100,000-sided face once ran the eigensolver 42 s to a useless basis.
#[test]
fn huge_polygons_are_refused_with_the_remedy() {
    let d = common::temp_dir("huge-polygon");
    let n = spectralflow::util::limits::MAX_POLYGON_CORNERS + 1;
    let mut verts = String::new();
    (0..n).for_each(|i| verts += &format!("{} {} 0\n", (i as f64).cos(), (i as f64).sin()));
    let corners: Vec<String> = (0..n).map(|i| i.to_string()).collect();
    let obj = format!(
        "{}f {}\n",
        verts
            .lines()
            .map(|l| format!("v {l}\n"))
            .collect::<String>(),
        (1..=n).map(|i| i.to_string()).collect::<Vec<_>>().join(" ")
    );
    let off = format!("OFF\n{n} 1 0\n{verts}{n} {}\n", corners.join(" "));
    let ply = format!("ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list ushort int vertex_indices\nend_header\n{verts}{n} {}\n", corners.join(" "));
    for (name, text) in [("big.obj", obj), ("big.off", off), ("big.ply", ply)] {
        let t = std::time::Instant::now();
        let e = err_of(&write(&d, name, text.as_bytes()));
        assert!(
            e.contains(name)
                && e.contains(&format!("found {n}"))
                && e.contains("triangulate it first"),
            "{name}: {e}"
        );
        assert!(t.elapsed().as_secs_f64() < 2.0);
    }
}
