//! `spectralflow animate` and its exports: the morph GLB and the skinned GLB decode (with the
//! `gltf` crate, evaluating the skin by the glTF rules) to the same vertices as the OBJ
//! sequence; the GLBs round-trip through the project's own reader and pass the Khronos glTF
//! validator; per-corner texture coordinates survive; the stored template alignment equals a
//! fresh one; bad input gets clear errors.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use spectralflow::animate::{DeformationGraph, GraphOptions};
use spectralflow::export::glb::{quaternion, write_morph, write_skinned, Scene, Skeleton};
use spectralflow::export::topology::ExportTopology;
use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{load_raw, shapes, Mesh, RawMesh, WeldOptions};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_spectralflow"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

/// Every vertex of every frame of a GLB, evaluated at the keyframe times: the morph targets
/// weighted by the clip's weights, or the skin `Σ w · J_j · IBM_j · x` with each joint's
/// animated translation and rotation — the glTF 2.0 rules, written here independently of the
/// exporter.
fn decode_glb(path: &Path) -> Vec<Vec<[f64; 3]>> {
    let bytes = std::fs::read(path).unwrap();
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = g.blob.clone().unwrap();
    let get = |_: gltf::Buffer| Some(&blob[..]);
    let mesh = g.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    let r = prim.reader(get);
    let base: Vec<[f32; 3]> = r.read_positions().unwrap().collect();
    let anim = g.animations().next().unwrap();
    if let Some(skin) = g.skins().next() {
        let joints: Vec<[u16; 4]> = r.read_joints(0).unwrap().into_u16().collect();
        let weights: Vec<[f32; 4]> = r.read_weights(0).unwrap().into_f32().collect();
        let ibm: Vec<[[f32; 4]; 4]> = skin
            .reader(get)
            .read_inverse_bind_matrices()
            .unwrap()
            .collect();
        let jnodes: Vec<usize> = skin.joints().map(|n| n.index()).collect();
        let mut tr: std::collections::HashMap<usize, Vec<[f32; 3]>> = Default::default();
        let mut rot: std::collections::HashMap<usize, Vec<[f32; 4]>> = Default::default();
        let mut frames = 0;
        for ch in anim.channels() {
            let node = ch.target().node().index();
            let rd = ch.reader(get);
            frames = rd.read_inputs().unwrap().count();
            match rd.read_outputs().unwrap() {
                gltf::animation::util::ReadOutputs::Translations(t) => {
                    tr.insert(node, t.collect());
                }
                gltf::animation::util::ReadOutputs::Rotations(q) => {
                    rot.insert(node, q.into_f32().collect());
                }
                _ => panic!("unexpected channel"),
            }
        }
        (0..frames)
            .map(|f| {
                let mats: Vec<glam::DMat4> = jnodes
                    .iter()
                    .enumerate()
                    .map(|(j, n)| {
                        let t = tr[n][f].map(|c| c as f64);
                        let q = rot[n][f].map(|c| c as f64);
                        let joint = glam::DMat4::from_rotation_translation(
                            glam::DQuat::from_xyzw(q[0], q[1], q[2], q[3]),
                            glam::DVec3::from(t),
                        );
                        joint
                            * glam::DMat4::from_cols_array_2d(&ibm[j].map(|c| c.map(|x| x as f64)))
                    })
                    .collect();
                base.iter()
                    .enumerate()
                    .map(|(i, p)| {
                        let x = glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                        let mut y = glam::DVec3::ZERO;
                        for s in 0..4 {
                            y += weights[i][s] as f64
                                * mats[joints[i][s] as usize].transform_point3(x);
                        }
                        y.to_array()
                    })
                    .collect()
            })
            .collect()
    } else {
        let targets: Vec<Vec<[f32; 3]>> = r
            .read_morph_targets()
            .map(|(p, _, _)| p.unwrap().collect())
            .collect();
        let ch = anim.channels().next().unwrap();
        let rd = ch.reader(get);
        let frames = rd.read_inputs().unwrap().count();
        let w: Vec<f32> = match rd.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::MorphTargetWeights(w) => w.into_f32().collect(),
            _ => panic!("expected weights"),
        };
        let nt = targets.len();
        (0..frames)
            .map(|f| {
                base.iter()
                    .enumerate()
                    .map(|(i, p)| {
                        let mut y = p.map(|c| c as f64);
                        for t in 0..nt {
                            for c in 0..3 {
                                y[c] += w[f * nt + t] as f64 * targets[t][i][c] as f64;
                            }
                        }
                        y
                    })
                    .collect()
            })
            .collect()
    }
}

fn max_diff(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (0..3).map(|c| (p[c] - q[c]).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max)
}

/// Runs the Khronos validator on `files`; `None` (skip) when node or the package is missing
/// outside CI.
fn validate(files: &[PathBuf]) -> Option<Vec<serde_json::Value>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/gltf-validator");
    if !dir.join("node_modules/gltf-validator").exists() {
        assert!(!common::in_ci(), "CI=true but the glTF validator is not installed (.ci/run runs npm ci in tools/gltf-validator)");
        eprintln!("skipping validation: run `npm ci --prefix tools/gltf-validator` (needs node)");
        return None;
    }
    let out = Command::new("node")
        .arg(dir.join("validate.mjs"))
        .args(files)
        .output()
        .expect("node");
    let reports: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        reports.len(),
        files.len(),
        "validator output: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(reports)
}

#[test]
fn demo_animation_exports_agree_validate_and_round_trip() {
    let dir = common::temp_dir("animate-demo");
    let (glb, skinned, objs, gif) = (
        dir.join("demo.glb"),
        dir.join("demo-skinned.glb"),
        dir.join("obj"),
        dir.join("demo.gif"),
    );
    // The preview needs a wgpu adapter (lavapipe in CI); without one, outside CI, it is left out.
    let preview = common::in_ci() || spectralflow::gpu::Gpu::new().is_ok();
    if !preview {
        eprintln!("skipping the preview: no wgpu adapter (apt-get install mesa-vulkan-drivers libvulkan1)");
    }
    let mut cmd = bin();
    cmd.args([
        "animate", "--action", "walk", "--frames", "6", "--steps", "10", "--json", "--out",
    ])
    .arg(&glb)
    .arg("--obj-dir")
    .arg(&objs);
    if preview {
        cmd.arg("--preview").arg(&gif);
    }
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("one JSON object on stdout");
    assert_eq!(report["frames"], 6);
    assert_eq!(
        report["alignment"], "stored",
        "the demo template uses the shipped alignment"
    );
    for stage in [
        "load", "basis", "align", "sample", "graph", "export", "total",
    ] {
        assert!(
            report["seconds"][stage].as_f64().is_some_and(|s| s >= 0.0),
            "seconds.{stage}"
        );
    }
    assert_eq!(
        report["skinned"].as_str().unwrap(),
        skinned.to_str().unwrap()
    );
    // The OBJ sequence: the template's own topology, and it moves.
    let template = load_raw(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/template-quadruped.obj"
    )))
    .unwrap();
    let frames: Vec<Vec<[f64; 3]>> = (0..6)
        .map(|f| load_raw(&objs.join(format!("walk_{f:04}.obj"))).unwrap())
        .map(|m: RawMesh| {
            assert_eq!(m.triangles, template.triangles);
            m.positions
        })
        .collect();
    let scale = template
        .positions
        .iter()
        .flatten()
        .fold(0.0f64, |a, b| a.max(b.abs()));
    assert!(
        max_diff(&frames[5], &template.positions) > 1e-3 * scale,
        "the animation moves"
    );
    // Both GLBs decode to the OBJ frames (f32 storage: 1e-5 of the mesh size).
    for path in [&glb, &skinned] {
        let decoded = decode_glb(path);
        assert_eq!(decoded.len(), 6, "{}", path.display());
        for f in 0..6 {
            let d = max_diff(&decoded[f], &frames[f]);
            assert!(
                d < 1e-5 * scale,
                "{} frame {f}: {d} from the OBJ",
                path.display()
            );
        }
    }
    // The project's own reader: the rest pose (bind pose) on the template's topology.
    for path in [&glb, &skinned] {
        let back = load_raw(path).unwrap();
        assert_eq!(back.triangles, template.triangles, "{}", path.display());
        assert!(
            max_diff(&back.positions, &template.positions) < 1e-6 * scale,
            "{}",
            path.display()
        );
    }
    if let Some(reports) = validate(&[glb.clone(), skinned.clone()]) {
        for r in reports {
            assert_eq!(r["errors"], 0, "glTF validator: {r}");
        }
    }
    // The preview: a GIF of 6 frames.
    if !preview {
        return;
    }
    let g = std::fs::read(&gif).unwrap();
    assert!(g.starts_with(b"GIF89a"));
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts.read_info(&g[..]).unwrap();
    let mut n = 0;
    while dec.read_next_frame().unwrap().is_some() {
        n += 1;
    }
    assert_eq!(n, 6);
}

/// A cube whose corners carry per-face texture coordinates (an OBJ with seams), as a RawMesh.
fn seamed_cube() -> RawMesh {
    let text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
        usemtl a\nf 1/1 4/4 3/3 2/2\nf 5/1 6/2 7/3 8/4\nf 1/1 2/2 6/3 5/4\nusemtl b\nf 2/1 3/2 7/3 6/4\nf 3/1 4/2 8/3 7/4\nf 4/1 1/2 5/3 8/4\n";
    let dir = common::temp_dir("seamed-cube");
    let p = dir.join("cube.obj");
    std::fs::write(&p, text).unwrap();
    load_raw(&p).unwrap()
}

#[test]
fn per_corner_texcoords_split_vertices_and_survive_both_exports() {
    let raw = seamed_cube();
    let top = ExportTopology::new(&raw);
    assert!(
        top.vertex_count() > raw.positions.len(),
        "seams split vertices: {} export, {} file",
        top.vertex_count(),
        raw.positions.len()
    );
    assert_eq!(top.primitives.len(), 2, "one primitive per material");
    // Each export corner keeps its file vertex's position and the corner's texcoord.
    let tt = raw.triangle_texcoords.as_ref().unwrap();
    let mut f = 0;
    for (_, tris) in &top.primitives {
        for t in tris {
            for c in 0..3 {
                assert_eq!(top.file_vertex[t[c] as usize], raw.triangles[f][c]);
                let [u, v] = raw.texcoords[tt[f][c] as usize];
                assert_eq!(
                    top.texcoords[t[c] as usize],
                    [u, 1.0 - v],
                    "OBJ's bottom-left origin → glTF's top-left"
                );
            }
            f += 1;
        }
    }
    // A graph on the welded cube, a twist per frame; both GLBs decode to the skinned positions.
    let mesh = Mesh::from_raw(&raw, &WeldOptions::default()).unwrap();
    let ops = Operators::build(&mesh, &LaplacianOptions::default());
    let graph = DeformationGraph::build(
        &mesh.vertices,
        &ops.laplacian,
        &GraphOptions {
            nodes: 6,
            ..Default::default()
        },
    )
    .unwrap();
    let twist = |p: [f64; 3], a: f64| -> [f64; 3] {
        let (s, c) = (a * p[1]).sin_cos();
        [c * p[0] + s * p[2], p[1] + 0.1 * a, -s * p[0] + c * p[2]]
    };
    let nf = 4;
    let inf = graph.influences(Some(&mesh.weld_map));
    let x: Vec<[f64; 3]> = raw
        .positions
        .iter()
        .map(|&p| mesh.normalization.apply(p))
        .collect();
    let mut positions = Vec::new();
    let mut transforms = Vec::new();
    for f in 0..nf {
        let low: Vec<[f64; 3]> = mesh
            .vertices
            .iter()
            .map(|&p| twist(p, 0.3 * f as f64))
            .collect();
        let tr = graph.fit(&mesh.vertices, &low).unwrap();
        positions.push(
            graph
                .skin_cpu(&inf, &x, &tr)
                .into_iter()
                .map(|p| mesh.normalization.invert(p))
                .collect::<Vec<_>>(),
        );
        transforms.extend(tr);
    }
    let dir = common::temp_dir("seamed-exports");
    let rest: Vec<[f32; 3]> = top
        .gather(&raw.positions)
        .iter()
        .map(|p| p.map(|c| c as f32))
        .collect();
    let scene = Scene {
        topology: &top,
        rest: &rest,
        name: "twist",
        fps: 24.0,
        extras: serde_json::json!({}),
    };
    let morph: Vec<[f32; 3]> = positions
        .iter()
        .flat_map(|f| top.gather(f))
        .map(|p| p.map(|c| c as f32))
        .collect();
    write_morph(&dir.join("m.glb"), &scene, &morph).unwrap();
    let s = mesh.normalization.scale;
    let m = graph.node_count();
    let joints: Vec<[f32; 3]> = graph
        .nodes
        .iter()
        .map(|&g| mesh.normalization.invert(g).map(|c| c as f32))
        .collect();
    let translations: Vec<[f32; 3]> = transforms
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let g = mesh.normalization.invert(graph.nodes[i % m]);
            [0, 1, 2].map(|c| (g[c] + t.t[c] / s) as f32)
        })
        .collect();
    let rotations: Vec<[f32; 4]> = transforms
        .iter()
        .map(|t| quaternion(&t.r).map(|c| c as f32))
        .collect();
    let (mut infl, mut wts) = (Vec::new(), Vec::new());
    for &v in &top.file_vertex {
        let v = v as usize;
        infl.push(std::array::from_fn(|s| inf.neighbours[v * 4 + s]));
        wts.push(std::array::from_fn(|s| inf.weights[v * 4 + s] as f32));
    }
    let skel = Skeleton {
        joints: &joints,
        influences: &infl,
        weights: &wts,
        translations: &translations,
        rotations: &rotations,
        frames: nf,
    };
    write_skinned(&dir.join("s.glb"), &scene, &skel).unwrap();
    for name in ["m.glb", "s.glb"] {
        let decoded = decode_glb(&dir.join(name));
        for f in 0..nf {
            let want = top.gather(&positions[f]);
            let d = max_diff(&decoded[f], &want);
            assert!(d < 2e-5, "{name} frame {f}: {d}");
        }
        // UVs come back through the gltf crate.
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let g = gltf::Gltf::from_slice(&bytes).unwrap();
        let blob = g.blob.clone().unwrap();
        let uv: Vec<[f32; 2]> = g
            .meshes()
            .next()
            .unwrap()
            .primitives()
            .next()
            .unwrap()
            .reader(|_| Some(&blob[..]))
            .read_tex_coords(0)
            .unwrap()
            .into_f32()
            .collect();
        assert_eq!(uv, top.texcoords, "{name}");
    }
    if let Some(reports) = validate(&[dir.join("m.glb"), dir.join("s.glb")]) {
        for r in reports {
            assert_eq!(r["errors"], 0, "glTF validator: {r}");
        }
    }
}

#[test]
fn quaternions_are_the_rotations() {
    // Against glam's matrix → quaternion on rotations about many axes, including near-π ones.
    let rng = spectralflow::util::rng::SplitMix64::new(7);
    for i in 0..200u64 {
        let axis = glam::DVec3::new(
            rng.uniform_pm1(4 * i),
            rng.uniform_pm1(4 * i + 1),
            rng.uniform_pm1(4 * i + 2),
        )
        .normalize();
        let u = rng.uniform_pm1(4 * i + 3);
        let angle = if i % 4 == 0 {
            std::f64::consts::PI - 1e-6 * u.abs()
        } else {
            3.0 * u
        };
        let m = glam::DMat3::from_axis_angle(axis, angle);
        let r: [f64; 9] = std::array::from_fn(|k| m.col(k % 3)[k / 3]);
        let q = quaternion(&r);
        let back = glam::DMat3::from_quat(glam::DQuat::from_xyzw(q[0], q[1], q[2], q[3]));
        let d = (0..3)
            .flat_map(|c| (0..3).map(move |rr| (c, rr)))
            .map(|(c, rr)| (back.col(c)[rr] - m.col(c)[rr]).abs())
            .fold(0.0, f64::max);
        assert!(d < 1e-9, "axis {axis}, angle {angle}: {d}");
    }
}

#[test]
fn unknown_action_and_bad_output_are_clear_errors() {
    let dir = common::temp_dir("animate-errors");
    let out = bin()
        .args(["animate", "--action", "moonwalk", "--out"])
        .arg(dir.join("a.glb"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown action `moonwalk`") && err.contains("walk") && err.contains("jump"),
        "{err}"
    );
    let out = bin()
        .args(["animate", "--action", "walk", "--out"])
        .arg(dir.join("a.fbx"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(".glb"));
    assert!(
        !dir.join("a.glb").exists() && !dir.join("a.fbx").exists(),
        "nothing written"
    );
    // `--loop`: a one-shot action has none; too few frames for one after the first window.
    let out = bin()
        .args(["animate", "--action", "jump", "--loop", "--out"])
        .arg(dir.join("a.glb"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("one-shot") && err.contains("walk"),
        "{err}"
    );
    let out = bin()
        .args([
            "animate", "--action", "walk", "--loop", "--frames", "30", "--out",
        ])
        .arg(dir.join("a.glb"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--loop needs --frames ≥ 39"),
        "{err}"
    );
    assert!(!dir.join("a.glb").exists(), "nothing written");
}

/// `animate --loop` exports the loop it reports: as many frames as its period, its frame 0 the
/// same rollout's frame `start` (exported whole with the same seed), and a wrap from its last
/// frame to its first no larger a step than the steps inside it (a seamless loop).
#[test]
fn a_loop_is_the_rollouts_stretch_it_reports() {
    let dir = common::temp_dir("animate-loop");
    let run = |extra: &[&str], obj: &str| -> serde_json::Value {
        let out = bin()
            .args([
                "animate",
                "--action",
                "walk",
                "--frames",
                "60",
                "--steps",
                "5",
                "--seed",
                "2",
                "--isometry",
                "0",
                "--cpu",
                "--json",
                "--out",
            ])
            .arg(dir.join(format!("{obj}.glb")))
            .arg("--obj-dir")
            .arg(dir.join(obj))
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let (whole, looped) = (run(&[], "whole"), run(&["--loop"], "loop"));
    assert_eq!(whole["frames"], 60);
    let lp = &looped["loop"];
    let (start, period) = (
        lp["start"].as_u64().unwrap() as usize,
        lp["period"].as_u64().unwrap() as usize,
    );
    assert_eq!(looped["frames"].as_u64(), Some(period as u64));
    assert!(start >= 25 && period >= 12 && start + period < 60, "{lp}");
    let obj = |d: &str, f: usize| {
        load_raw(&dir.join(d).join(format!("walk_{f:04}.obj")))
            .unwrap()
            .positions
    };
    assert!(!dir
        .join("loop")
        .join(format!("walk_{period:04}.obj"))
        .exists());
    let scale = max_diff(&obj("whole", 0), &vec![[0.0; 3]; obj("whole", 0).len()]);
    assert!(
        max_diff(&obj("loop", 0), &obj("whole", start)) < 1e-5 * scale,
        "the loop starts on the rollout's frame {start}"
    );
    let frames: Vec<_> = (0..period).map(|f| obj("loop", f)).collect();
    let inside = (0..period - 1)
        .map(|f| max_diff(&frames[f], &frames[f + 1]))
        .fold(0.0, f64::max);
    let wrap = max_diff(&frames[period - 1], &frames[0]);
    assert!(
        wrap <= 1.5 * inside,
        "the wrap steps {wrap}, the loop's steps up to {inside}"
    );
    assert!(lp["closure"]
        .as_f64()
        .is_some_and(|c| c.is_finite() && c >= 0.0));
}

/// A stored alignment serves only a model trained on data aligned with its recipe: for any
/// other, the animator aligns the mesh itself (and, without a descriptor, says so) instead of
/// feeding the model coefficients of another alignment.
#[test]
fn a_stored_alignment_serves_only_a_model_of_its_recipe() {
    use spectralflow::align::AlignRecipe;
    use spectralflow::denoiser::Model;
    use spectralflow::pipeline::{self, Animator, MeshInput, Quiet};
    let stored = pipeline::load_alignments(pipeline::DEFAULT_ALIGNMENT.as_ref())
        .unwrap()
        .unwrap();
    let model = pipeline::load_model(pipeline::DEFAULT_MODEL.as_ref()).unwrap();
    let input = MeshInput::load(pipeline::DEFAULT_MESH.as_ref()).unwrap();
    let path = Path::new(pipeline::DEFAULT_MODEL);
    let same = Animator::new(model.clone(), path)
        .unwrap()
        .with_alignments(Some(stored.clone()));
    assert!(same.has_stored_alignment(&input.mesh));
    assert!(same.prepare(&input.mesh, &input.path, &Quiet).is_ok());
    let recipe = AlignRecipe {
        zoomout_extrinsic: model.alignment.zoomout_extrinsic + 0.25,
        ..model.alignment
    };
    let other = Animator::new(
        Model {
            alignment: recipe,
            ..model
        },
        path,
    )
    .unwrap()
    .with_alignments(Some(stored));
    assert!(!other.has_stored_alignment(&input.mesh));
    let e = other
        .prepare(&input.mesh, &input.path, &Quiet)
        .err()
        .expect("aligned without a descriptor")
        .to_string();
    assert!(e.contains("template-quadruped"), "{e}");
}

#[test]
fn stored_template_alignment_equals_a_fresh_one() {
    let Some(models) = common::shared_models() else {
        return;
    };
    use spectralflow::align::cache::CachedAlignment;
    use spectralflow::align::{AlignOptions, Descriptor, Template};
    use spectralflow::data::dataset::{fingerprint, prepare, BuildOptions};
    let stored = CachedAlignment::load(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/template-alignment.safetensors"
    )))
    .unwrap();
    let (_, mesh) = Mesh::load(
        Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/assets/template-quadruped.obj"
        )),
        &WeldOptions::default(),
    )
    .unwrap();
    assert_eq!(stored.fingerprint, fingerprint(&mesh));
    let net =
        spectralflow::align::features::ulrssm::UlrssmNet::open(&models.join("ulrssm/smal.pth"))
            .unwrap();
    let descriptor = Descriptor::Network(Box::new(net));
    // Made with the shipped model's recipe (else `animate` would not use it).
    let model = spectralflow::pipeline::load_model(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/denoiser.safetensors"
    )))
    .unwrap();
    assert_eq!(
        stored.recipe, model.alignment,
        "the stored alignment's recipe is not the shipped model's: rerun make-assets"
    );
    let mut opts = BuildOptions {
        align: AlignOptions {
            k: 32,
            ..Default::default()
        },
        ..Default::default()
    };
    model.alignment.apply(&mut opts.align);
    let template = Template::build(
        spectralflow::mesh::template::quadruped_mesh(),
        &descriptor,
        &opts.align,
    )
    .unwrap();
    let fresh = prepare(&mesh, &template, &descriptor, &opts)
        .unwrap()
        .alignment;
    let d = |a: &faer::Mat<f64>, b: &faer::Mat<f64>| {
        (0..a.nrows())
            .flat_map(|i| (0..a.ncols()).map(move |j| (i, j)))
            .map(|(i, j)| (a[(i, j)] - b[(i, j)]).abs())
            .fold(0.0, f64::max)
    };
    assert!(
        d(&stored.t, &fresh.t) < 1e-6,
        "T differs by {}",
        d(&stored.t, &fresh.t)
    );
    assert_eq!(stored.signs, fresh.signs);
    let fs = stored.shape_feature.norm_max();
    assert!(
        d(&stored.shape_feature, &fresh.shape_feature) < 1e-6 * fs.max(1.0),
        "f differs by {}",
        d(&stored.shape_feature, &fresh.shape_feature)
    );
    // And the rebuilt aligned basis is the fresh one.
    let prep = spectralflow::data::dataset::prepare_with(&mesh, &opts, |_, b| {
        Ok(stored.alignment(b).unwrap())
    })
    .unwrap();
    assert!(d(&prep.alignment.aligned, &fresh.aligned) < 1e-6);
}

#[test]
fn a_mesh_that_is_not_an_animal_still_animates() {
    let Some(_) = common::shared_models() else {
        return;
    };
    // A procedural lumpy torus-ish blob: nothing like a quadruped.
    let (v, f) = shapes::icosphere(3);
    let v: Vec<[f64; 3]> = v
        .into_iter()
        .map(|p| [p[0] * (1.0 + 0.3 * (4.0 * p[1]).sin()), 0.6 * p[1], p[2]])
        .collect();
    let dir = common::temp_dir("animate-blob");
    let mesh = dir.join("blob.obj");
    std::fs::write(&mesh, common::obj_text(&v, &f)).unwrap();
    let out = bin()
        .args(["animate"])
        .arg(&mesh)
        .args([
            "--action", "jump", "--frames", "4", "--steps", "5", "--json", "--out",
        ])
        .arg(dir.join("b.glb"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r["alignment"], "computed");
    // The report carries the correspondence measures and flags an ill-conditioned alignment
    // (none of the measured ones separates animals from other shapes reliably: docs/cli.md "Correspondence confidence").
    let cond = r["condition_number"].as_f64().unwrap();
    assert!(cond >= 1.0 && r["descriptor_similarity"].as_f64().is_some());
    assert_eq!(r["low_confidence"], cond > 100.0, "{r}");
    let frames = decode_glb(&dir.join("b.glb"));
    assert!(frames.iter().flatten().flatten().all(|c| c.is_finite()));
}

#[test]
fn a_large_mesh_aligns_through_the_proxy_like_its_coarse_self() {
    let Some(models) = common::shared_models() else {
        return;
    };
    use spectralflow::align::{align, AlignOptions, Descriptor, Template};
    use spectralflow::spectrum::{eigenbasis, EigenOptions};
    // The template subdivided once (18,800 vertices > the 10,000 proxy threshold): the same
    // shape, so its aligned basis, read at the template's own vertices, must be the template's
    // basis — the proxy path carries the template's functions over.
    let t = spectralflow::mesh::template::quadruped_mesh();
    let (v, f) = shapes::subdivide(&t.vertices, &t.faces);
    let (_, big) = Mesh::from_triangles(v, f, &WeldOptions::default()).unwrap();
    assert!(big.vertex_count() > 10_000);
    let net =
        spectralflow::align::features::ulrssm::UlrssmNet::open(&models.join("ulrssm/smal.pth"))
            .unwrap();
    let descriptor = Descriptor::Network(Box::new(net));
    let opts = AlignOptions {
        k: 32,
        ..Default::default()
    };
    let template = Template::build(t.clone(), &descriptor, &opts).unwrap();
    let ops = Operators::build(&big, &LaplacianOptions::default());
    let basis = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions::smooth(32, &big.vertices),
    )
    .unwrap();
    let al = align(&big, &ops, &basis, &template, &descriptor, &opts).unwrap();
    // Subdivision keeps the original vertices (same positions; the normalization is the same
    // since the bounding box is): find each by nearest position.
    let ids: Vec<u32> = (0..big.vertex_count() as u32).collect();
    let tree = spectralflow::util::kdtree::KdTree::new(&big.vertices, &ids);
    let at: Vec<usize> = t
        .vertices
        .iter()
        .map(|&p| {
            let (j, d2) = tree.nearest(p).unwrap();
            assert!(d2 < 1e-18);
            j as usize
        })
        .collect();
    let phi_t = &template.basis.vectors;
    let mass = &template.ops.mass;
    let mut worst: f64 = 1.0;
    let mut mean = 0.0;
    for c in 0..16 {
        let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
        for (i, &j) in at.iter().enumerate() {
            let (a, b) = (al.aligned[(j, c)], phi_t[(i, c)]);
            ab += mass[i] * a * b;
            aa += mass[i] * a * a;
            bb += mass[i] * b * b;
        }
        let corr = ab / (aa * bb).sqrt();
        worst = worst.min(corr);
        mean += corr / 16.0;
    }
    eprintln!("proxy alignment: first 16 aligned functions vs the template's: mean correlation {mean:.3}, worst {worst:.3}, condition number {:.2}", al.condition_number);
    assert!(
        mean > 0.95 && worst > 0.8,
        "mean {mean:.3}, worst {worst:.3}"
    );
}

#[test]
fn obj_materials_and_textures_are_carried_into_both_glbs() {
    // A seamed cube whose two materials come from an MTL: one flat colour, one PNG texture.
    let dir = common::temp_dir("mtl-cube");
    let png = spectralflow::animate::preview::encode_png(
        &[
            255, 0, 0, 255, 0, 255, 0, 255, 0, 0, 255, 255, 255, 255, 255, 255,
        ],
        2,
        2,
    )
    .unwrap();
    std::fs::write(dir.join("tex.png"), &png).unwrap();
    std::fs::write(
        dir.join("cube.mtl"),
        "newmtl a\nKd 0.5 0.25 1.0\nnewmtl b\nKd 1 1 1\nmap_Kd -bm 1 tex.png\n",
    )
    .unwrap();
    let obj = "mtllib cube.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
        usemtl a\nf 1/1 4/4 3/3 2/2\nf 5/1 6/2 7/3 8/4\nf 1/1 2/2 6/3 5/4\nusemtl b\nf 2/1 3/2 7/3 6/4\nf 3/1 4/2 8/3 7/4\nf 4/1 1/2 5/3 8/4\n";
    std::fs::write(dir.join("cube.obj"), obj).unwrap();
    let mut raw = load_raw(&dir.join("cube.obj")).unwrap();
    let a = raw
        .material(raw.groups.iter().position(|g| g == "a").unwrap())
        .expect("material a")
        .clone();
    let srgb = |c: f32| {
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    assert!((a.base_color[1] - srgb(0.25)).abs() < 1e-6 && a.base_color_texture.is_none());
    // Material b also gets every other glTF map (as a glTF input would bring them).
    let gb = raw.groups.iter().position(|g| g == "b").unwrap();
    let tex = raw.materials[gb]
        .as_ref()
        .unwrap()
        .base_color_texture
        .clone()
        .expect("map_Kd read");
    assert_eq!(tex.bytes, png);
    {
        let b = raw.materials[gb].as_mut().unwrap();
        b.metallic_roughness_texture = Some(tex.clone());
        b.normal_texture = Some((tex.clone(), 0.7));
        b.occlusion_texture = Some((tex.clone(), 0.4));
        b.emissive_texture = Some(tex.clone());
        b.emissive = [0.2, 0.1, 0.0];
        b.alpha_mode = "MASK".into();
        b.alpha_cutoff = 0.3;
    }
    let top = ExportTopology::new(&raw);
    // glTF texture coordinates start at the top: v flips.
    let tt = raw.triangle_texcoords.as_ref().unwrap();
    let first = top.primitives[0].1[0][0] as usize;
    assert_eq!(
        top.texcoords[first],
        [
            raw.texcoords[tt[0][0] as usize][0],
            1.0 - raw.texcoords[tt[0][0] as usize][1]
        ]
    );
    let rest: Vec<[f32; 3]> = top
        .gather(&raw.positions)
        .iter()
        .map(|p| p.map(|c| c as f32))
        .collect();
    let scene = Scene {
        topology: &top,
        rest: &rest,
        name: "still",
        fps: 30.0,
        extras: serde_json::json!({}),
    };
    let frames: Vec<[f32; 3]> = rest.iter().chain(rest.iter()).copied().collect();
    write_morph(&dir.join("m.glb"), &scene, &frames).unwrap();
    let skel = Skeleton {
        joints: &[[0.5, 0.5, 0.5]],
        influences: &vec![[0; 4]; rest.len()],
        weights: &vec![[1.0, 0.0, 0.0, 0.0]; rest.len()],
        translations: &[[0.5, 0.5, 0.5]; 2],
        rotations: &[[0.0, 0.0, 0.0, 1.0]; 2],
        frames: 2,
    };
    write_skinned(&dir.join("s.glb"), &scene, &skel).unwrap();
    for name in ["m.glb", "s.glb"] {
        // The project's reader brings every material back as it was written.
        let back = load_raw(&dir.join(name)).unwrap();
        assert_eq!(back.materials.len(), 2);
        let (ma, mb) = (
            back.materials[0].as_ref().unwrap(),
            back.materials[1].as_ref().unwrap(),
        );
        assert_eq!(ma, &a, "{name}: material a");
        assert_eq!(
            mb,
            raw.materials[gb].as_ref().unwrap(),
            "{name}: material b with all its maps"
        );
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let g = gltf::Gltf::from_slice(&bytes).unwrap();
        assert_eq!(g.images().count(), 1, "{name}: one image for five uses");
        let blob = g.blob.clone().unwrap();
        let mats: Vec<gltf::Material> = g.materials().collect();
        assert_eq!(mats.len(), 2);
        assert_eq!(mats[0].name(), Some("a"));
        assert!((mats[0].pbr_metallic_roughness().base_color_factor()[2] - 1.0).abs() < 1e-6);
        let tex = mats[1]
            .pbr_metallic_roughness()
            .base_color_texture()
            .expect("texture on b");
        match tex.texture().source().source() {
            gltf::image::Source::View { view, mime_type } => {
                assert_eq!(mime_type, "image/png");
                assert_eq!(
                    &blob[view.offset()..view.offset() + view.length()],
                    &png[..],
                    "{name}: the file's PNG bytes"
                );
            }
            _ => panic!("{name}: the image is embedded"),
        }
    }
    if let Some(reports) = validate(&[dir.join("m.glb"), dir.join("s.glb")]) {
        for r in reports {
            assert_eq!(r["errors"], 0, "glTF validator: {r}");
        }
    }
}

#[test]
fn a_textured_gltf_keeps_its_material_and_image() {
    let Some(data) = common::shared_data() else {
        return;
    };
    let Some(_) = common::shared_models() else {
        return;
    };
    // The Khronos Fox: one material with a base-colour texture, UVs.
    let src = data.join("gltf-fox/Fox.glb");
    let input = gltf::Gltf::from_slice(&std::fs::read(&src).unwrap()).unwrap();
    let in_blob = input.blob.clone().unwrap();
    let in_img = match input.images().next().unwrap().source() {
        gltf::image::Source::View { view, .. } => {
            in_blob[view.offset()..view.offset() + view.length()].to_vec()
        }
        _ => panic!("the Fox embeds its image"),
    };
    let dir = common::temp_dir("animate-fox");
    let out = bin()
        .arg("animate")
        .arg(&src)
        .args([
            "--action", "walk", "--frames", "3", "--steps", "5", "--json", "--out",
        ])
        .arg(dir.join("fox.glb"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for name in ["fox.glb", "fox-skinned.glb"] {
        let bytes = std::fs::read(dir.join(name)).unwrap();
        let g = gltf::Gltf::from_slice(&bytes).unwrap();
        let blob = g.blob.clone().unwrap();
        let m = g.materials().next().unwrap();
        let tex = m
            .pbr_metallic_roughness()
            .base_color_texture()
            .expect("base colour texture");
        let gltf::image::Source::View { view, .. } = tex.texture().source().source() else {
            panic!()
        };
        assert_eq!(
            &blob[view.offset()..view.offset() + view.length()],
            &in_img[..],
            "{name}: the Fox's image"
        );
        let prim = g.meshes().next().unwrap().primitives().next().unwrap();
        let uv: Vec<[f32; 2]> = prim
            .reader(|_| Some(&blob[..]))
            .read_tex_coords(0)
            .unwrap()
            .into_f32()
            .collect();
        let raw = load_raw(&src).unwrap();
        assert_eq!(uv, raw.texcoords, "{name}: UVs as the file has them");
    }
    if let Some(reports) = validate(&[dir.join("fox.glb"), dir.join("fox-skinned.glb")]) {
        for r in reports {
            assert_eq!(r["errors"], 0, "glTF validator: {r}");
        }
    }
}

#[test]
fn gpu_and_cpu_sampling_of_one_seed_animate_alike() {
    // The whole pipeline with the sampler on the wgpu adapter (`--gpu`, lavapipe in CI) and on
    // the CPU reference (`--cpu`): the same seed draws the same noise, so the frames agree to
    // f32 rounding carried through 5 DDIM steps and the deformation graph.
    if common::gpu().is_none() {
        return;
    }
    let dir = common::temp_dir("animate-gpu-cpu");
    let mut frames = Vec::new();
    for dev in ["--gpu", "--cpu"] {
        let objs = dir.join(&dev[2..]);
        let out = bin()
            .args([
                "animate", "--action", "run", "--frames", "4", "--steps", "5", "--seed", "3", dev,
                "--json", "--out",
            ])
            .arg(dir.join(format!("{}.glb", &dev[2..])))
            .arg("--obj-dir")
            .arg(&objs)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{dev}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(r["sampler_device"] == "cpu", dev == "--cpu", "{r}");
        frames.push(
            (0..4)
                .map(|f| {
                    load_raw(&objs.join(format!("run_{f:04}.obj")))
                        .unwrap()
                        .positions
                })
                .collect::<Vec<_>>(),
        );
    }
    let rest = load_raw(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/assets/template-quadruped.obj"
    )))
    .unwrap()
    .positions;
    for f in 0..4 {
        let motion = max_diff(&frames[1][f], &rest);
        let d = max_diff(&frames[0][f], &frames[1][f]);
        assert!(
            d <= 1e-3 * motion.max(1e-3),
            "frame {f}: GPU and CPU runs differ by {d:.2e} (motion {motion:.3})"
        );
    }
}

/// `--loop`'s search and cut on motions whose loops are known: an exact 24-frame cycle after a
/// ramp into it is found at period 24 and cut unchanged; with a drift added, the residual is
/// spread so the clip wraps onto its first frame; a still motion has no loop.
#[test]
fn loops_are_found_where_the_motion_repeats_and_close_exactly() {
    use spectralflow::animate::cycle::{cut_loop, find_loop, LoopOptions};
    let (frames, m) = (80usize, 3usize);
    let dir = [1.0, 0.5, -0.3];
    let tau = std::f64::consts::TAU;
    let motion = |drift: f64| -> Vec<f64> {
        (0..frames)
            .flat_map(|f| {
                // Frames 0..20 ease into the cycle (as a rollout's first window moves into it).
                let ease = (f as f64 / 20.0).min(1.0);
                (0..m).map(move |j| {
                    ease * (tau * f as f64 / 24.0).sin() * dir[j]
                        + 0.2 * (tau * f as f64 / 12.0).cos() * (j as f64 - 1.0)
                        + drift * f as f64
                })
            })
            .collect()
    };
    let opts = LoopOptions {
        skip: 20,
        min_period: 12,
        max_period: 40,
        velocity_weight: 0.5,
    };
    let exact = motion(0.0);
    let lp = find_loop(&exact, frames, m, &opts).unwrap();
    assert_eq!(lp.period, 24, "{lp:?}");
    assert!(
        lp.start >= 20 && lp.closure < 1e-9 && lp.velocity_closure < 1e-9,
        "{lp:?}"
    );
    let cut = cut_loop(&exact, m, &lp);
    assert_eq!(cut.len(), 24 * m);
    for (a, b) in cut.iter().zip(&exact[lp.start * m..(lp.start + 24) * m]) {
        assert!((a - b).abs() < 1e-12, "an exact cycle is cut unchanged");
    }
    // A drift: the loop still spans one period, and the continued clip's frame `period` — the
    // motion's frame start+period less the residual — is the clip's frame 0.
    let drifting = motion(0.002);
    let lp = find_loop(&drifting, frames, m, &opts).unwrap();
    assert_eq!(lp.period, 24, "{lp:?}");
    assert!(lp.closure > 0.0);
    let cut = cut_loop(&drifting, m, &lp);
    for j in 0..m {
        let r = drifting[(lp.start + 24) * m + j] - drifting[lp.start * m + j];
        assert!(
            (r - 0.002 * 24.0).abs() < 1e-12,
            "the residual is the drift over one period"
        );
        assert!((drifting[(lp.start + 24) * m + j] - r - cut[j]).abs() < 1e-12);
        // Frame 23 of the clip: the motion's, less 23/24 of the residual.
        assert!(
            (cut[23 * m + j] - (drifting[(lp.start + 23) * m + j] - 23.0 / 24.0 * r)).abs() < 1e-12
        );
    }
    // Nothing moves: no loop; too few frames after the skip: none either.
    assert!(find_loop(&vec![0.3; frames * m], frames, m, &opts).is_none());
    assert!(find_loop(&exact[..30 * m], 30, m, &opts).is_none());
}

/// With no wgpu adapter at all (`SPECTRALFLOW_NO_GPU`), the main command still writes its
/// preview — drawn by the CPU rasterizer, and said so — and exits 0.
#[test]
fn the_preview_needs_no_adapter() {
    let dir = common::temp_dir("animate-no-gpu");
    let out = bin()
        .env("SPECTRALFLOW_NO_GPU", "1")
        .args([
            "animate", "--action", "walk", "--frames", "3", "--steps", "3", "--out",
        ])
        .arg(dir.join("a.glb"))
        .arg("--preview")
        .arg(dir.join("a.gif"))
        .arg("--sheet")
        .arg(dir.join("a.png"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("CPU rasterizer"), "{err}");
    let gif = std::fs::read(dir.join("a.gif")).unwrap();
    assert!(gif.starts_with(b"GIF89a") && gif.len() > 1000);
    assert!(std::fs::read(dir.join("a.png"))
        .unwrap()
        .starts_with(b"\x89PNG"));
    // `--gpu` with none: a clear error, not a fallback.
    let out = bin()
        .env("SPECTRALFLOW_NO_GPU", "1")
        .args([
            "animate", "--action", "walk", "--frames", "3", "--steps", "3", "--gpu", "--out",
        ])
        .arg(dir.join("b.glb"))
        .output()
        .unwrap();
    assert!(
        !out.status.success()
            && String::from_utf8_lossy(&out.stderr).contains("SPECTRALFLOW_NO_GPU"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[path = "../examples/embed_animate.rs"]
mod embed_example;

/// The embedding example end to end: a host-created device animates the demo with the shipped
/// model and skins the frames into a buffer the host owns; read back by the host, they equal
/// the library's frames and the command line's skinned GLB for the same seed, evaluated by the
/// glTF rules (`decode_glb`), vertex for vertex.
#[test]
fn a_host_device_animates_into_its_own_buffer_as_the_cli_does() {
    if common::gpu().is_none() {
        return;
    }
    let request = spectralflow::pipeline::AnimateRequest::new("walk");
    let report = embed_example::run(spectralflow::pipeline::DEFAULT_MESH.as_ref(), &request)
        .expect("the embedding example");
    let frames = report.frames.len();
    assert_eq!(frames, 49, "the default walk: two windows");
    assert_eq!(report.host_frames.len(), frames);
    let scale = report
        .frames
        .iter()
        .flatten()
        .flatten()
        .fold(0.0f64, |m, c| m.max(c.abs()));
    let worst = report
        .host_frames
        .iter()
        .flatten()
        .zip(report.frames.iter().flatten())
        .flat_map(|(a, b)| (0..3).map(move |c| (a[c] as f64 - b[c]).abs()))
        .fold(0.0, f64::max);
    assert!(
        worst < 1e-5 * scale,
        "host buffer vs library frames: {worst:e} (scale {scale})"
    );
    // The command line, same mesh, action and seed.
    let dir = common::temp_dir("embed");
    let out = dir.join("walk.glb");
    let o = bin()
        .args(["animate", "--action", "walk", "--out"])
        .arg(&out)
        .arg("--json")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cli = decode_glb(&dir.join("walk-skinned.glb"));
    assert_eq!(cli.len(), frames);
    let raw = load_raw(Path::new(spectralflow::pipeline::DEFAULT_MESH)).unwrap();
    let top = ExportTopology::new(&raw);
    let mut worst = 0.0f64;
    for (f, frame) in cli.iter().enumerate() {
        for (e, p) in frame.iter().enumerate() {
            let h = report.host_frames[f][top.file_vertex[e] as usize];
            worst = (0..3)
                .map(|c| (p[c] - h[c] as f64).abs())
                .fold(worst, f64::max);
        }
    }
    assert!(
        worst < 1e-4 * scale,
        "host buffer vs the CLI's skinned GLB: {worst:e} (scale {scale})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// All or nothing: `animate`'s outputs (both GLBs, the OBJ frames, the preview) are staged and
/// moved into place together, so a run interrupted while it writes them (SIGINT as soon as its
/// staging folder appears) exits 130 and leaves the output folder as it was: no staging
/// folder, no temporary file, no partial output. A bad `--obj-dir` is refused before any work.
#[cfg(unix)]
#[test]
fn an_interrupted_animate_leaves_nothing_behind() {
    let dir = common::temp_dir("interrupt");
    std::fs::write(dir.join("file"), b"x").unwrap();
    let o = bin()
        .args(["animate", "--action", "walk", "--out"])
        .arg(dir.join("a.glb"))
        .arg("--obj-dir")
        .arg(dir.join("file"))
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    std::fs::remove_file(dir.join("file")).unwrap();
    let mut child = bin()
        .args([
            "animate", "--action", "walk", "--frames", "97", "--cpu", "--out",
        ])
        .arg(dir.join("a.glb"))
        .arg("--obj-dir")
        .arg(dir.join("obj"))
        .arg("--preview")
        .arg(dir.join("p.png"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let staging = format!(".spectralflow-staging-{}", child.id());
    let t = std::time::Instant::now();
    while !dir.join(&staging).exists() && t.elapsed().as_secs() < 120 {
        if child.try_wait().unwrap().is_some() {
            panic!("animate finished before its outputs were staged");
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    assert!(
        dir.join(&staging).exists(),
        "no staging folder within 120 s"
    );
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    let left: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    if status.code() == Some(0) {
        // Finished between the check and the signal: then everything is there.
        assert!(
            left.iter().any(|n| n == "a.glb") && left.iter().any(|n| n == "a-skinned.glb"),
            "{left:?}"
        );
    } else {
        assert_eq!(status.code(), Some(130), "{status:?}");
        let stray: Vec<&String> = left.iter().filter(|n| n.as_str() != "obj").collect();
        assert!(stray.is_empty(), "left behind: {stray:?}");
        let obj: Vec<String> = std::fs::read_dir(dir.join("obj"))
            .map(|r| {
                r.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        assert!(obj.is_empty(), "left in obj/: {obj:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
