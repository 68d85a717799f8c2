//! The operators and the eigenbasis on the meshes people have: every shared mesh (game assets
//! split per material, scans with holes, several components, quads), and non-manifold input.

mod common;

use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{Mesh, WeldOptions};
use spectralflow::spectrum::{eigenbasis, smooth_start, EigenOptions};

fn check(name: &str, mesh: &Mesh) -> (usize, usize) {
    let ops = Operators::build(mesh, &LaplacianOptions::default());
    assert!(
        ops.laplacian.values.iter().all(|x| x.is_finite()),
        "{name}: non-finite L"
    );
    assert!(
        ops.mass.iter().all(|m| m.is_finite() && *m > 0.0),
        "{name}: bad mass"
    );
    let opts = EigenOptions {
        k: 32,
        start: Some(smooth_start(&mesh.vertices, 4)),
        ..Default::default()
    };
    let b = eigenbasis(&ops.laplacian, &ops.mass, &opts).unwrap();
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
    // One connected low-frequency basis: a single zero eigenvalue even with several pieces.
    assert!(
        b.values[0].abs() < 1e-8 && b.values[1] > 1e-4,
        "{name}: {:?}",
        &b.values[..3]
    );
    assert!(b.values.iter().all(|v| v.is_finite()));
    (ops.components, ops.bridges)
}

#[test]
fn every_shared_mesh_gets_a_clean_connected_basis() {
    let Some(data) = common::shared_data() else {
        return;
    };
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
    let mut q: Vec<_> = std::fs::read_dir(data.join("quaternius-animals"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "glb"))
        .collect();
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
        eprintln!(
            "{}: {} file vertices, {} welded, {} faces, {} components",
            f.display(),
            raw.positions.len(),
            mesh.vertex_count(),
            mesh.faces.len(),
            components
        );
    }
    assert!(multi > 0, "the shared set includes multi-component assets");
}

#[test]
fn non_manifold_edges_and_inconsistent_orientation_are_accepted() {
    // Three flaps sharing one edge (a "fin"), plus a flap with flipped orientation.
    let v = vec![
        [0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0], // shared edge
        [1.0, 0.0, 0.5],
        [-1.0, 0.0, 0.5],
        [0.0, 1.0, 0.5],
        [0.0, -1.0, 0.4],
        [1.5, 0.5, 0.5],
        [-1.5, 0.5, 0.4],
    ];
    let f = vec![
        [0u32, 1, 2],
        [0, 1, 3],
        [1, 0, 4],
        [0, 1, 5],
        [2, 1, 6],
        [1, 3, 7],
    ];
    let (_, mesh) = Mesh::from_triangles(v, f, &WeldOptions::default()).unwrap();
    let ops = Operators::build(&mesh, &LaplacianOptions::default());
    let (vals, _) = common::dense_generalized(&ops.laplacian, &ops.mass);
    assert!(
        vals[0] > -1e-9 * vals[vals.len() - 1],
        "PSD: smallest eigenvalue {}",
        vals[0]
    );
    assert!(vals[1] > 1e-6, "connected");
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions {
            k: 6,
            ..Default::default()
        },
    )
    .unwrap();
    for i in 0..6 {
        assert!(
            (b.values[i] - vals[i]).abs() < 1e-9 * vals[5],
            "λ_{i}: {} vs dense {}",
            b.values[i],
            vals[i]
        );
    }
}

/// A data set of one identity, one clip of `frames` frames completed by `policy` and two
/// windows of 3 frames at starts 0 and 2 (k = 2).
fn tiny_dataset(policy: &'static str, frames: usize) -> spectralflow::data::dataset::Dataset {
    use spectralflow::data::dataset::{ClipReport, Dataset, Identity, Window};
    let (k, t) = (2usize, 3usize);
    let m = |r: usize, c: usize, x: f64| {
        faer::Mat::<f64>::from_fn(r, c, |i, j| x + (i * c + j) as f64 * 0.1)
    };
    let id = Identity {
        name: "box".into(),
        source: "box.obj".into(),
        vertices: 8,
        c_star: m(k, 3, 0.5),
        shape_feature: m(k, 1, 0.2),
        gram: faer::Mat::identity(k, k),
        edges: m(4, k, 0.1),
        condition_number: 1.5,
        symmetry_flip: false,
        validation: false,
    };
    let clip = ClipReport {
        identity: "box".into(),
        clip: "walk".into(),
        action: Some("walk".into()),
        frames,
        windows: 2,
        rms_error: 0.01,
        policy,
    };
    let windows = (0..2)
        .map(|s| Window {
            identity: 0,
            action: 0,
            clip: 0,
            start: 2 * s,
            delta: (0..t * k * 3)
                .map(|i| (i as f32 * 0.37 + s as f32).sin() * 0.1)
                .collect(),
        })
        .collect();
    Dataset {
        k,
        frames: t,
        fps: 30.0,
        labels: vec!["walk".into(), "run".into()],
        identities: vec![id],
        clips: vec![clip],
        windows,
        mean: vec![0.0; k * 3],
        std: vec![1.0; k * 3],
        template_fingerprint: String::new(),
        features: "wks".into(),
        alignment: spectralflow::align::AlignRecipe::LEGACY,
        seconds: 0.0,
        notes: Vec::new(),
    }
}

/// The fuzz test's finding, kept: a data set whose looped (or resampled) clip has a window
/// starting past frame 0 once indexed past the clip's frames (a panic in `TrainingSet::open`);
/// one whose clip claims more frames than its windows could cover would have allocated them.
/// Both are errors naming the file.
#[test]
fn data_set_windows_past_their_clip_are_an_error_not_a_panic() {
    let d = common::temp_dir("set-windows");
    for (policy, frames, what) in [
        ("looped", 5, "runs past"),
        ("windows", 5, ""),
        ("windows", 1_000_000_000_000, "longer than"),
    ] {
        let p = d.join(format!("{policy}-{frames}.safetensors"));
        tiny_dataset(policy, frames).save(&p).unwrap();
        match spectralflow::denoiser::train::TrainingSet::open(&p) {
            Ok(_) => assert!(what.is_empty(), "{policy} {frames}: read"),
            Err(e) => assert!(
                !what.is_empty()
                    && e.to_string().contains(what)
                    && e.to_string().contains(p.to_str().unwrap()),
                "{policy} {frames}: {e}"
            ),
        }
    }
}

/// How a data set was aligned travels with it (what `eval` re-aligns its identities with, what
/// a model trained on it records): written as the `alignment` entry and read back exactly. A
/// set built on 2026-12-20/21 carries its two parts as entries of their own, each absent in
/// older sets (weight 0, the functional map); a broken entry of either form is an error naming
/// the file and the entry.
#[test]
fn a_data_sets_alignment_recipe_is_read_back_and_checked() {
    use spectralflow::align::{AlignRecipe, BasisTransform};
    use std::collections::HashMap;
    let d = common::temp_dir("set-extrinsic");
    let p = d.join("x.safetensors");
    let recipe = AlignRecipe {
        zoomout_extrinsic: 0.5,
        basis_transform: BasisTransform::Orthogonal,
    };
    let mut ds = tiny_dataset("windows", 5);
    ds.alignment = recipe;
    ds.save(&p).unwrap();
    let open = |q: &std::path::Path| spectralflow::denoiser::train::TrainingSet::open(q);
    assert_eq!(open(&p).unwrap().alignment, recipe);
    // The same file with its metadata edited (rewritten with the safetensors crate itself).
    let bytes = std::fs::read(&p).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert!(!meta.contains_key("zoomout_extrinsic") && !meta.contains_key("basis_transform"));
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let q = d.join("edited.safetensors");
    let with = |entries: &[(&str, &str)]| {
        let mut m: HashMap<String, String> = meta.clone();
        m.remove("alignment");
        for (k, v) in entries {
            m.insert(k.to_string(), v.to_string());
        }
        let out = safetensors::tensor::serialize(st.tensors(), Some(m)).unwrap();
        std::fs::write(&q, out).unwrap();
        open(&q)
    };
    let (zero, fmap) = (0.0, BasisTransform::FunctionalMap);
    let older = [
        (vec![], (zero, fmap)),
        (vec![("zoomout_extrinsic", "0.5")], (0.5, fmap)),
        (
            vec![("basis_transform", "orthogonal")],
            (zero, BasisTransform::Orthogonal),
        ),
        (
            vec![
                ("zoomout_extrinsic", "0.5"),
                ("basis_transform", "orthogonal"),
            ],
            (0.5, BasisTransform::Orthogonal),
        ),
    ];
    for (entries, (w, t)) in older {
        let got = with(&entries).unwrap().alignment;
        assert_eq!(
            (got.zoomout_extrinsic, got.basis_transform),
            (w, t),
            "{entries:?}"
        );
    }
    for (entries, named) in [
        (vec![("alignment", "not json")], "alignment"),
        (
            vec![(
                "alignment",
                r#"{"zoomout_extrinsic":-1,"basis_transform":"fmap"}"#,
            )],
            "alignment",
        ),
        (vec![("zoomout_extrinsic", "-1")], "zoomout_extrinsic"),
        (vec![("zoomout_extrinsic", "half")], "zoomout_extrinsic"),
        (vec![("basis_transform", "polar-ish")], "basis_transform"),
    ] {
        let Err(e) = with(&entries) else {
            panic!("{entries:?}: a broken recipe was read")
        };
        let e = e.to_string();
        assert!(
            e.contains(named) && e.contains(q.to_str().unwrap()),
            "{entries:?}: {e}"
        );
    }
}

/// A deterministic byte mutator (xorshift): flips, interesting bytes, truncation, duplicated
/// ranges, digit runs replaced by huge or negative numbers, and 32-bit words overwritten by
/// extreme values — the edits that found this project's reader bugs (issue [robust]).
struct Mutator(u64);

impl Mutator {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn mutate(&mut self, seed: &[u8]) -> Vec<u8> {
        let mut b = seed.to_vec();
        for _ in 0..1 + self.below(4) {
            if b.is_empty() {
                break;
            }
            let i = self.below(b.len());
            match self.below(6) {
                0 => b[i] ^= 1 << self.below(8),
                1 => b[i] = [0u8, 0xff, 0x7f, 0x80, b'9', b'-', b'\n', b' '][self.below(8)],
                2 => b.truncate(i),
                3 => {
                    let j = (i + 1 + self.below(64)).min(b.len());
                    let chunk = b[i..j].to_vec();
                    if b.len() + chunk.len() < 2 * seed.len() + 4096 {
                        let at = self.below(b.len());
                        b.splice(at..at, chunk);
                    }
                }
                4 => {
                    if let Some(s) = (i..b.len()).find(|&k| b[k].is_ascii_digit()) {
                        let e = (s..b.len())
                            .find(|&k| !b[k].is_ascii_digit())
                            .unwrap_or(b.len());
                        let with: &[u8] =
                            [&b"4294967296"[..], b"99999999999", b"-1", b"0", b"1e308"]
                                [self.below(5)];
                        b.splice(s..e, with.iter().copied());
                    }
                }
                _ => {
                    let w = [u32::MAX, 0x7fff_ffff, 1 << 30, 0, 0x8000_0000][self.below(5)]
                        .to_le_bytes();
                    let at = i.min(b.len().saturating_sub(4));
                    for (k, x) in w.iter().enumerate() {
                        if at + k < b.len() {
                            b[at + k] = *x;
                        }
                    }
                }
            }
        }
        b
    }
}

thread_local! {
    static PANICS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// Every reader against mutations of a seed file of its format: OBJ, gzip'd OBJ, OFF, PLY
/// (ASCII and binary), GLB, `.anime`, a `.pth` state dict, a denoiser model, a data set, the
/// recognizer and the stored alignment. No mutant may panic — not even one a reader catches inside (a panic
/// hook counts them on this thread) — and each answers within a second, with `Ok` or an error.
/// 1,000 mutants per format by default (under a second; CI); `SPECTRALFLOW_FUZZ_ITERS` runs more.
/// For the long runs: `SPECTRALFLOW_FUZZ_SECONDS=S` mutates each format until this thread has
/// spent `S` seconds of CPU on it (so a run beside other work, or niced, still gives each
/// parser its full time), `SPECTRALFLOW_FUZZ_ONLY=glb,model` picks formats (one process per
/// format runs them side by side) and `SPECTRALFLOW_FUZZ_STREAM=N` starts another mutant
/// stream than CI's (0), so that runs add up instead of repeating. A failing mutant is
/// written to the temporary folder for reproduction.
#[test]
fn fuzzed_inputs_never_panic_or_hang_any_reader() {
    use spectralflow::mesh::shapes;
    use std::path::Path;
    let env = |name: &str| std::env::var(name).ok().filter(|v| !v.is_empty());
    let seconds: Option<f64> = env("SPECTRALFLOW_FUZZ_SECONDS").map(|v| {
        v.parse()
            .expect("SPECTRALFLOW_FUZZ_SECONDS: expected seconds")
    });
    let iters: usize = env("SPECTRALFLOW_FUZZ_ITERS")
        .map(|v| {
            v.parse()
                .expect("SPECTRALFLOW_FUZZ_ITERS: expected a count")
        })
        .unwrap_or(if seconds.is_some() { usize::MAX } else { 1000 });
    let stream: u64 = env("SPECTRALFLOW_FUZZ_STREAM")
        .map(|v| {
            v.parse()
                .expect("SPECTRALFLOW_FUZZ_STREAM: expected a number")
        })
        .unwrap_or(0);
    let only: Option<Vec<String>> =
        env("SPECTRALFLOW_FUZZ_ONLY").map(|v| v.split(',').map(str::to_string).collect());
    let dir = common::temp_dir("fuzz");
    let (v, f) = shapes::icosphere(1);
    let obj = common::obj_text(&v, &f).into_bytes();
    let gz = {
        use std::io::Write;
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        e.write_all(&obj).unwrap();
        e.finish().unwrap()
    };
    let mut off = format!("OFF\n{} {} 0\n", v.len(), f.len());
    v.iter()
        .for_each(|p| off += &format!("{} {} {}\n", p[0], p[1], p[2]));
    f.iter()
        .for_each(|t| off += &format!("3 {} {} {}\n", t[0], t[1], t[2]));
    let header = |fmt: &str| {
        format!("ply\nformat {fmt} 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n", v.len(), f.len())
    };
    let mut ply = header("ascii");
    v.iter()
        .for_each(|p| ply += &format!("{} {} {}\n", p[0], p[1], p[2]));
    f.iter()
        .for_each(|t| ply += &format!("3 {} {} {}\n", t[0], t[1], t[2]));
    let mut plyb = header("binary_little_endian").into_bytes();
    v.iter().for_each(|p| {
        p.iter()
            .for_each(|c| plyb.extend((*c as f32).to_le_bytes()))
    });
    f.iter().for_each(|t| {
        plyb.push(3);
        t.iter()
            .for_each(|i| plyb.extend((*i as i32).to_le_bytes()));
    });
    let mut bin = Vec::new();
    v.iter()
        .for_each(|p| p.iter().for_each(|c| bin.extend((*c as f32).to_le_bytes())));
    f.iter()
        .flatten()
        .for_each(|i| bin.extend((*i as u16).to_le_bytes()));
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],"nodes":[{{"mesh":0,"children":[1]}},{{"translation":[1,0,0]}}],"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}},"indices":1}}]}}],"accessors":[{{"bufferView":0,"componentType":5126,"count":{},"type":"VEC3","min":[-1,-1,-1],"max":[1,1,1]}},{{"bufferView":1,"componentType":5123,"count":{},"type":"SCALAR"}}],"bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":{}}},{{"buffer":0,"byteOffset":{},"byteLength":{}}}],"buffers":[{{"byteLength":{}}}]}}"#,
        v.len(),
        3 * f.len(),
        12 * v.len(),
        12 * v.len(),
        6 * f.len(),
        bin.len()
    );
    let glb = common::glb(&json, &bin);
    let anime = dir.join("seed.anime");
    spectralflow::data::anime::write(
        &anime,
        &f,
        &[
            v.clone(),
            v.iter().map(|p| [p[0], p[1] * 1.1, p[2]]).collect(),
        ],
    )
    .unwrap();
    let anime = std::fs::read(&anime).unwrap();
    let four: Vec<u8> = [1.0f32, 2.0, 3.0, 4.0]
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    let pth = common::stored_zip(&[
        ("archive/data.pkl", &common::tensor_pickle(&[2, 2], &[2, 1])),
        ("archive/data/0", &four),
    ]);
    let model = {
        use spectralflow::denoiser::{Config, Layout, Model, Normalization, Schedule};
        let cfg = Config {
            k: 2,
            frames: 4,
            coef_dim: 2,
            layers: 1,
            heads: 2,
            mlp_ratio: 2,
            feature_dim: 1,
            actions: 2,
            shape_feature: false,
            eps_skip: false,
            prediction: Default::default(),
            first_frame_condition: false,
            x0_skip: false,
            band_limit: 0,
            history: Vec::new(),
        };
        let layout = Layout::new(&cfg);
        let params = layout.init(1);
        let m = Model {
            norm: Normalization::identity(&cfg),
            layout,
            params,
            labels: vec!["walk".into(), "run".into()],
            template_fingerprint: String::new(),
            schedule: Schedule::ddpm(),
            training: serde_json::Value::Null,
            alignment: spectralflow::align::AlignRecipe::LEGACY,
        };
        m.save(&dir.join("model.safetensors"), false).unwrap();
        std::fs::read(dir.join("model.safetensors")).unwrap()
    };
    tiny_dataset("windows", 5)
        .save(&dir.join("set.safetensors"))
        .unwrap();
    let dataset = std::fs::read(dir.join("set.safetensors")).unwrap();
    let set_dir = dir.clone();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let recognizer = std::fs::read(root.join("assets/recognizer.safetensors")).unwrap();
    let alignment = std::fs::read(root.join("assets/template-alignment.safetensors")).unwrap();
    let mesh = |name: &'static str| {
        move |b: &[u8]| spectralflow::mesh::io::parse_raw(Path::new(name), b.to_vec()).is_ok()
    };
    let anime_dir = dir.clone();
    type Target = (&'static str, Vec<u8>, Box<dyn Fn(&[u8]) -> bool>);
    let targets: Vec<Target> = vec![
        ("obj", obj, Box::new(mesh("f.obj"))),
        ("obj.gz", gz, Box::new(mesh("f.obj.gz"))),
        ("off", off.into_bytes(), Box::new(mesh("f.off"))),
        ("ply", ply.into_bytes(), Box::new(mesh("f.ply"))),
        ("ply-binary", plyb, Box::new(mesh("f.ply"))),
        ("glb", glb, Box::new(mesh("f.glb"))),
        (
            "anime",
            anime,
            Box::new(move |b: &[u8]| {
                let p = anime_dir.join("m.anime");
                std::fs::write(&p, b).unwrap();
                spectralflow::data::anime::read(&p, 30.0).is_ok()
            }),
        ),
        (
            "pth",
            pth,
            Box::new(|b: &[u8]| {
                spectralflow::align::checkpoint::Checkpoint::from_bytes(Path::new("f.pth"), b)
                    .is_ok()
            }),
        ),
        (
            "model",
            model,
            Box::new(|b: &[u8]| {
                spectralflow::denoiser::Model::from_bytes(b, Path::new("m.safetensors")).is_ok()
            }),
        ),
        (
            "recognizer",
            recognizer,
            Box::new(|b: &[u8]| {
                spectralflow::eval::recognizer::Recognizer::from_bytes(
                    b,
                    Path::new("r.safetensors"),
                )
                .is_ok()
            }),
        ),
        (
            "dataset",
            dataset,
            Box::new(move |b: &[u8]| {
                let p = set_dir.join("m.safetensors");
                std::fs::write(&p, b).unwrap();
                spectralflow::denoiser::train::TrainingSet::open(&p).is_ok()
            }),
        ),
        (
            "alignment",
            alignment,
            Box::new(|b: &[u8]| {
                spectralflow::align::cache::CachedAlignment::from_bytes(
                    b,
                    Path::new("a.safetensors"),
                )
                .is_ok()
            }),
        ),
    ];
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        PANICS.with(|c| c.set(c.get() + 1));
        previous(info);
    }));
    if let Some(only) = &only {
        let unknown: Vec<&String> = only
            .iter()
            .filter(|o| !targets.iter().any(|(n, _, _)| n == o))
            .collect();
        assert!(
            unknown.is_empty(),
            "SPECTRALFLOW_FUZZ_ONLY: unknown formats {unknown:?}"
        );
    }
    let mut report = Vec::new();
    for (ti, (name, seed, parse)) in targets.iter().enumerate() {
        if only.as_ref().is_some_and(|o| !o.iter().any(|o| o == name)) {
            continue;
        }
        assert!(parse(seed), "{name}: the seed itself does not read");
        // Stream 0 is the one CI has always run; another stream is another xorshift start.
        let start = (0x9E37_79B9_7F4A_7C15 ^ (ti as u64 + 1))
            .wrapping_add(stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        let mut m = Mutator(start.max(1));
        let (mut ok, mut done) = (0, 0usize);
        let (wall, cpu0) = (std::time::Instant::now(), common::thread_cpu_seconds());
        for i in 0..iters {
            if let Some(limit) = seconds {
                if i % 256 == 0 && common::thread_cpu_seconds() - cpu0 >= limit {
                    break;
                }
            }
            let input = m.mutate(seed);
            let before = PANICS.with(|c| c.get());
            let (t, c) = (std::time::Instant::now(), common::thread_cpu_seconds());
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| parse(&input)));
            // A second of the thread's CPU; on the wall clock a second in CI, a minute in a long
            // run (niced beside other work, or stopped and resumed, a mutant may wait longer
            // than it works: session 22's first hour-long runs flagged a 60 ms mutant at 23 s).
            let wall = if seconds.is_some() { 60.0 } else { 1.0 };
            let slow = common::thread_cpu_seconds() - c > 1.0 || t.elapsed().as_secs_f64() > wall;
            let panicked = r.is_err() || PANICS.with(|c| c.get()) > before;
            if panicked || slow {
                let p = dir.join(format!("failing-{name}-{i}"));
                std::fs::write(&p, &input).unwrap();
                panic!(
                    "{name} mutant {i} {} ({:?}); written to {}",
                    if panicked {
                        "panicked"
                    } else {
                        "took over a second"
                    },
                    t.elapsed(),
                    p.display()
                );
            }
            ok += usize::from(r.unwrap_or(false));
            done += 1;
        }
        let cpu = common::thread_cpu_seconds() - cpu0;
        report.push(format!(
            "{name}: {ok}/{done} read in {cpu:.0} s of CPU ({:.0} s wall, stream {stream})",
            wall.elapsed().as_secs_f64()
        ));
    }
    eprintln!("fuzz: {}", report.join(", "));
    // No mutant made a reader allocate past its bounds (the whole test process, other tests
    // beside it included, stays far below what the unbounded readers once reached: 12–17 GB).
    if let Some(mib) = spectralflow::util::alloc::peak_rss_mib() {
        assert!(mib < 4096.0, "peak RSS {mib} MiB");
    }
}
