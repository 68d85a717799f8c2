//! Benchmark: the alignment (paper §3.1) stage by stage on one mesh, medians of `--repeat`
//! runs in one process: the correspondence network's checkpoint read, the input's pipeline
//! basis (k = 32), the template's side (its feature operators with 128 eigenpairs and its
//! descriptors — the same on every run), the input's feature operators and descriptors, and the
//! map (initial nearest neighbours, mirror, ZoomOut 30 → 100 with the extrinsic term,
//! orientation, `T`), with the napkin math of the nearest-neighbour products.
//!
//! `cargo run --release --bin bench-align [-- --mesh MESH] [--template T.obj] [--repeat 5] [--zoomout-samples N] [--zoomout-exact-below K]`
//! (default mesh: the Sumner horse's first gallop frame, 8,431 vertices, from
//! `$SPECTRALFLOW_DATA`; the checkpoint `smal.pth` from `$SPECTRALFLOW_MODELS/ulrssm`).

use std::path::PathBuf;
use std::time::Instant;

use spectralflow::align::features::ulrssm::UlrssmNet;
use spectralflow::align::features::FeatureGeometry;
use spectralflow::align::{align, AlignOptions, Descriptor, Template};
use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{Mesh, WeldOptions};
use spectralflow::spectrum::{eigenbasis, EigenOptions};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let data = std::env::var("SPECTRALFLOW_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join("../shared/data"));
    let models = std::env::var("SPECTRALFLOW_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root.join("../shared/models"));
    let mesh_path = arg("--mesh")
        .map(PathBuf::from)
        .unwrap_or_else(|| data.join("sumner-horse-gallop/horse-gallop-0001.obj.gz"));
    let template_path = arg("--template")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("assets/template-quadruped.obj"));
    let repeat: usize = arg("--repeat").and_then(|s| s.parse().ok()).unwrap_or(5);
    let checkpoint = models.join("ulrssm/smal.pth");
    for p in [&mesh_path, &template_path, &checkpoint] {
        if !p.exists() {
            eprintln!(
                "bench-align: {} not found (set SPECTRALFLOW_DATA / SPECTRALFLOW_MODELS)",
                p.display()
            );
            std::process::exit(2);
        }
    }
    let mut opts = AlignOptions::default();
    if let Some(m) = arg("--zoomout-samples").and_then(|s| s.parse::<usize>().ok()) {
        opts.zoomout_samples = (m > 0).then_some(m);
    }
    if let Some(k) = arg("--zoomout-exact-below").and_then(|s| s.parse::<usize>().ok()) {
        opts.zoomout_exact_below = k;
    }
    let (_, mesh) = Mesh::load(&mesh_path, &WeldOptions::default()).expect("mesh");
    // The pipeline's template is the procedural mesh itself (what `animate` aligns to and the
    // stored side belongs to); another `--template` is read from its file.
    let tmesh = match arg("--template") {
        None => spectralflow::mesh::template::quadruped_mesh(),
        Some(_) => {
            Mesh::load(&template_path, &WeldOptions::default())
                .expect("template")
                .1
        }
    };
    let mut rows: Vec<(&str, Vec<f64>)> = [
        "checkpoint read",
        "input basis (k = 32)",
        "template side",
        "template side read from assets/template-side.safetensors",
        "input feature operators (128 eigenpairs)",
        "input descriptors (network forward)",
        "map: nearest neighbours, mirror, ZoomOut, orientation, T",
        "align() in all (input side + map)",
    ]
    .into_iter()
    .map(|n| (n, Vec::new()))
    .collect();
    for _ in 0..repeat {
        let t = Instant::now();
        let net = UlrssmNet::open(&checkpoint).expect("smal.pth");
        rows[0].1.push(t.elapsed().as_secs_f64());
        let descriptor = Descriptor::Network(Box::new(net));
        let t = Instant::now();
        let ops = Operators::build(&mesh, &LaplacianOptions::default());
        let basis = eigenbasis(
            &ops.laplacian,
            &ops.mass,
            &EigenOptions::smooth(opts.k, &mesh.vertices),
        )
        .expect("basis");
        rows[1].1.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let template = Template::build(tmesh.clone(), &descriptor, &opts).expect("template");
        rows[2].1.push(t.elapsed().as_secs_f64());
        let stored = root.join(spectralflow::align::stored_side::DEFAULT_PATH);
        if let (Descriptor::Network(net), true) = (&descriptor, stored.is_file()) {
            let t = Instant::now();
            let fp = spectralflow::data::dataset::fingerprint(&tmesh);
            if let Some(side) =
                spectralflow::align::stored_side::load(&stored, &fp, &net.fingerprint)
                    .expect("stored side")
            {
                std::hint::black_box(
                    Template::build_with_side(tmesh.clone(), side, &opts).expect("template"),
                );
                rows[3].1.push(t.elapsed().as_secs_f64());
            }
        }
        let t = Instant::now();
        let geo = FeatureGeometry::new(&mesh.vertices, &mesh.faces).expect("geometry");
        rows[4].1.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        if let Descriptor::Network(net) = &descriptor {
            std::hint::black_box(net.forward(&geo));
        }
        rows[5].1.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let al = align(&mesh, &ops, &basis, &template, &descriptor, &opts).expect("align");
        rows[7].1.push(t.elapsed().as_secs_f64());
        rows[6].1.push(al.seconds_fmap);
    }
    let n = mesh.vertex_count() as f64;
    let nt = tmesh.vertex_count() as f64;
    // ZoomOut 30 → 100 by 5: 15 searches, each n × n_t scores of a k-dimensional embedding
    // (plus the 3 extrinsic coordinates), 2 flops per multiply-add.
    let zoomout_flops: f64 = (30..=100)
        .step_by(5)
        .map(|k| 2.0 * n * nt * (k as f64 + 3.0))
        .sum();
    println!(
        "bench-align: {} ({} vertices) → {} ({} vertices), median of {repeat}, {} threads",
        mesh_path.display(),
        mesh.vertex_count(),
        template_path.display(),
        tmesh.vertex_count(),
        rayon::current_num_threads()
    );
    println!("| stage | seconds |");
    println!("|---|---:|");
    for (name, v) in rows.iter().filter(|r| !r.1.is_empty()) {
        println!("| {name} | {:.3} |", median(v.clone()));
    }
    let map = median(rows[6].1.clone());
    println!(
        "ZoomOut's nearest-neighbour products: {:.1} GFLOP, {:.1} GFLOP/s if the map stage were only them",
        zoomout_flops / 1e9,
        zoomout_flops / 1e9 / map
    );
}
