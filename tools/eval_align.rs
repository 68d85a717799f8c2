//! `eval-align [--data DIR] [--models DIR] [--parts 1,2,3,4] [--extrinsic W] [--json]`: the correspondence and basis-alignment
//! evaluation of docs/method.md ("Accuracy", "Consistency across species").
//!
//! 1. Lion → cat (`pyfm-cat-lion`): mean geodesic error ×100 on the unit-area cat (edge
//!    Dijkstra) of the network path (smal.pth NN, then ZoomOut 30 → 100) and the WKS fallback,
//!    next to the original implementation's maps from the golden pair file, measured the same way.
//! 2. Sumner horse poses 2…10 → pose 1 (identity ground truth), both paths.
//! 3. The Quaternius animals (bind poses) aligned to a template animal: the weighted correlation
//!    of each of the first 10 non-constant basis functions with the template's, pulled back
//!    through the map, before alignment (raw φ_i, signs as the eigensolver fixed them) and after
//!    (φ̃_i = (φ T S)_i), plus the condition number of T and the front/back share (vertices
//!    away from the middle of the longest axis sent to the same half of the template's).
//!    `--extrinsic W` runs every part with ZoomOut's extrinsic term at weight W.
//! 4. The time of features + map for a mesh of about 10k vertices.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Parser;
use serde_json::json;
use spectralflow::align::features::ulrssm::UlrssmNet;
use spectralflow::align::{self, geodesic, AlignOptions, Alignment, Descriptor, Template};
use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{shapes, Mesh, WeldOptions};
use spectralflow::spectrum::{eigenbasis, EigenOptions, Eigenbasis};
use spectralflow::util::tensors::{Dtype, TensorFile};

#[derive(Parser)]
struct Args {
    /// The shared data set.
    #[arg(long, default_value = "../shared/data")]
    data: PathBuf,
    /// The shared models (ulrssm/smal.pth).
    #[arg(long, default_value = "../shared/models")]
    models: PathBuf,
    /// The template of part 3: `procedural` (the project's own, `assets/template-quadruped.obj`)
    /// or a Quaternius animal's name.
    #[arg(long, default_value = "procedural")]
    template: String,
    /// Parts to run (1 lion→cat, 2 horse poses, 3 species consistency, 4 timing).
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4")]
    parts: Vec<u32>,
    /// ZoomOut's extrinsic weight (`AlignOptions::zoomout_extrinsic`; default the library's,
    /// 0.5; 0: intrinsic only, docs/method.md's older tables).
    #[arg(long, default_value_t = spectralflow::align::DEFAULT_ZOOMOUT_EXTRINSIC, value_parser = spectralflow::cli::align::nonnegative_weight)]
    extrinsic: f64,
    /// ZoomOut on a farthest-point sample of this many input vertices
    /// (`AlignOptions::zoomout_samples`; 0: every vertex; default the library's).
    #[arg(long)]
    zoomout_samples: Option<usize>,
    /// With `--zoomout-samples`: the ZoomOut steps at k below this run on every vertex
    /// (`AlignOptions::zoomout_exact_below`; default the library's).
    #[arg(long)]
    zoomout_exact_below: Option<usize>,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    json: bool,
}

/// The share of the input's vertices away from its middle (|u| > 0.2 along its longest axis,
/// `u` scaled to ±1 over the extent) that the map sends to the same half of the template along
/// the template's longest axis: the front/back part agreement.
fn front_back_share(input: &[[f64; 3]], template: &[[f64; 3]], map: &[u32]) -> f64 {
    let frame = |v: &[[f64; 3]]| {
        let (lo, hi) = (0..3).fold(
            ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
            |(mut lo, mut hi), d| {
                v.iter().for_each(|p| {
                    lo[d] = lo[d].min(p[d]);
                    hi[d] = hi[d].max(p[d]);
                });
                (lo, hi)
            },
        );
        let axis = (0..3)
            .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
            .unwrap();
        (
            axis,
            0.5 * (lo[axis] + hi[axis]),
            0.5 * (hi[axis] - lo[axis]).max(1e-300),
        )
    };
    let ((ai, ci, hi), (at, ct, ht)) = (frame(input), frame(template));
    let (mut same, mut all) = (0usize, 0usize);
    for (p, &j) in input.iter().zip(map) {
        let u = (p[ai] - ci) / hi;
        if u.abs() > 0.2 {
            all += 1;
            same += (u.signum() == ((template[j as usize][at] - ct) / ht).signum()) as usize;
        }
    }
    same as f64 / all.max(1) as f64
}

fn load(p: &Path) -> Mesh {
    Mesh::load(p, &WeldOptions::default())
        .unwrap_or_else(|e| panic!("{e}"))
        .1
}

fn basis_of(m: &Mesh) -> (Operators, Eigenbasis) {
    let ops = Operators::build(m, &LaplacianOptions::default());
    let b = eigenbasis(
        &ops.laplacian,
        &ops.mass,
        &EigenOptions::smooth(32, &m.vertices),
    )
    .unwrap();
    (ops, b)
}

fn mean_error(target: &Mesh, map: &[u32], gt: &[u32]) -> f64 {
    100.0
        * geodesic::geodesic_errors(&target.vertices, &target.faces, map, gt)
            .iter()
            .sum::<f64>()
        / gt.len() as f64
}

fn correlations(
    a: &Alignment,
    ops: &Operators,
    raw: &Eigenbasis,
    tpl: &Template,
) -> (Vec<f64>, Vec<f64>) {
    let n = a.p2p.len();
    let pulled = |i: usize| {
        (0..n)
            .map(|p| tpl.basis.vectors[(a.p2p[p] as usize, i)])
            .collect::<Vec<f64>>()
    };
    let col = |m: &faer::Mat<f64>, i: usize| (0..n).map(|p| m[(p, i)]).collect::<Vec<f64>>();
    let before = (1..=10)
        .map(|i| align::correlation(&col(&raw.vectors, i), &pulled(i), &ops.mass))
        .collect();
    let after = (1..=10)
        .map(|i| align::correlation(&col(&a.aligned, i), &pulled(i), &ops.mass))
        .collect();
    (before, after)
}

fn main() {
    spectralflow::util::alloc::keep_freed_memory();
    let args = Args::parse();
    let net = Descriptor::Network(Box::new(
        UlrssmNet::open(&args.models.join("ulrssm/smal.pth")).unwrap_or_else(|e| panic!("{e}")),
    ));
    let paths: [(&str, &Descriptor); 2] = [
        ("smal.pth + ZoomOut", &net),
        ("WKS fallback", &Descriptor::Wks),
    ];
    let mut opts = AlignOptions {
        zoomout_extrinsic: args.extrinsic,
        ..AlignOptions::default()
    };
    if let Some(m) = args.zoomout_samples {
        opts.zoomout_samples = (m > 0).then_some(m);
    }
    if let Some(k) = args.zoomout_exact_below {
        opts.zoomout_exact_below = k;
    }
    let mut report = serde_json::Map::new();

    // 1. Lion → cat.
    if args.parts.contains(&1) {
        let cl = args.data.join("pyfm-cat-lion");
        let (cat, lion) = (load(&cl.join("cat-00.off")), load(&cl.join("lion-00.off")));
        let gt: Vec<u32> = std::fs::read_to_string(cl.join("lion2cat"))
            .unwrap()
            .split_whitespace()
            .map(|s| s.parse().unwrap())
            .collect();
        let (lops, lbasis) = basis_of(&lion);
        let golden = args.models.join("ulrssm/golden/cat-lion.safetensors");
        let st = TensorFile::open(&golden).unwrap_or_else(|e| panic!("{e}"));
        let gmap = |k: &str| -> Vec<u32> {
            let t = st
                .tensor(k, &[Dtype::I32, Dtype::I64], "")
                .unwrap_or_else(|e| panic!("{e}"));
            t.data.iter().map(|&x| x as u32).collect()
        };
        let mut rows = Vec::new();
        for (name, d) in paths {
            for zo in [false, true] {
                if !zo && matches!(d, Descriptor::Wks) {
                    continue;
                }
                let o = AlignOptions {
                    zoomout: if zo { opts.zoomout } else { None },
                    ..opts.clone()
                };
                let tpl = Template::build(cat.clone(), d, &o).unwrap();
                let a = align::align(&lion, &lops, &lbasis, &tpl, d, &o).unwrap();
                let label = if zo {
                    name.to_string()
                } else {
                    "smal.pth NN".to_string()
                };
                rows.push(json!({"method": label, "error_x100": mean_error(&cat, &a.p2p, &gt), "condition_number": a.condition_number, "symmetry_flip": a.symmetry_flip}));
            }
        }
        for (label, key) in [
            ("original smal.pth NN", "p2p_smal_nn"),
            ("original smal.pth + ZoomOut", "p2p_smal_nn_plus_zo30to100"),
            (
                "pyFM best WKS baseline",
                "p2p_pyfm_descr_plus_lap_plus_dcomm_plus_orient_zo100",
            ),
        ] {
            rows.push(json!({"method": label, "error_x100": mean_error(&cat, &gmap(key), &gt)}));
        }
        if !args.json {
            println!("## lion → cat: mean geodesic error ×100 (edge Dijkstra, unit-area cat)");
            for r in &rows {
                println!(
                    "{:<32} {:>7.2}",
                    r["method"].as_str().unwrap(),
                    r["error_x100"].as_f64().unwrap()
                );
            }
        }
        report.insert("lion_to_cat".into(), json!(rows));
    }

    // 2. Horse poses.
    let hp = args.data.join("sumner-poses/horse-poses");
    let reference = load(&hp.join("horse-poses-1.obj.gz"));
    let id: Vec<u32> = (0..reference.vertices.len() as u32).collect();
    let poses: Vec<(usize, Mesh)> = (2..=10)
        .map(|p| (p, load(&hp.join(format!("horse-poses-{p}.obj.gz")))))
        .collect();
    let bases: Vec<(Operators, Eigenbasis)> = poses.iter().map(|(_, m)| basis_of(m)).collect();
    let mut horse = serde_json::Map::new();
    for (name, d) in paths.iter().filter(|_| args.parts.contains(&2)).copied() {
        let tpl = Template::build(reference.clone(), d, &opts).unwrap();
        let errs: Vec<f64> = poses
            .iter()
            .zip(&bases)
            .map(|((_, m), (o, b))| {
                mean_error(
                    &reference,
                    &align::align(m, o, b, &tpl, d, &opts).unwrap().p2p,
                    &id,
                )
            })
            .collect();
        if !args.json {
            println!(
                "## horse pose p → pose 1, {name}: {:?}, mean {:.2}",
                errs.iter()
                    .map(|e| (e * 10.0).round() / 10.0)
                    .collect::<Vec<_>>(),
                errs.iter().sum::<f64>() / errs.len() as f64
            );
        }
        horse.insert(name.into(), json!(errs));
    }
    report.insert(
        "horse_poses_2_to_10".into(),
        serde_json::Value::Object(horse),
    );

    // 3. Quaternius animals against a template animal.
    let qa = args.data.join("quaternius-animals");
    if args.parts.contains(&3) {
        let tmesh = if args.template == "procedural" {
            spectralflow::mesh::template::quadruped_mesh()
        } else {
            load(&qa.join(format!("{}.glb", args.template)))
        };
        let tpl = Template::build(tmesh, &net, &opts).unwrap();
        let mut animals = Vec::new();
        let mut names: Vec<String> = std::fs::read_dir(&qa)
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".glb"))
            .collect();
        names.sort();
        for file in names {
            let animal = file.trim_end_matches(".glb").to_string();
            if animal == args.template {
                continue;
            }
            let m = load(&qa.join(&file));
            let (o, b) = basis_of(&m);
            let a = align::align(&m, &o, &b, &tpl, &net, &opts).unwrap();
            let (before, after) = correlations(&a, &o, &b, &tpl);
            let share = front_back_share(&m.vertices, &tpl.mesh.vertices, &a.p2p);
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            if !args.json {
                let f = |v: &[f64]| {
                    v.iter()
                        .map(|c| format!("{c:+.2}"))
                        .collect::<Vec<_>>()
                        .join(" ")
                };
                println!("## {animal:<12} ({} v) → {}: T condition {:.2}, symmetry flip {}, front/back {share:.2}, mean correlation {:.2} → {:.2}\n   before: {}\n   after:  {}", m.vertices.len(), args.template, a.condition_number, a.symmetry_flip, mean(&before), mean(&after), f(&before), f(&after));
            }
            animals.push(json!({"animal": animal, "vertices": m.vertices.len(), "condition_number": a.condition_number, "symmetry_flip": a.symmetry_flip, "front_back": share, "before": before, "after": after}));
        }
        report.insert(
            "quaternius".into(),
            json!({"template": args.template, "animals": animals}),
        );
    }

    // 4. Time of features + map at about 10k vertices: the lion, subdivided once (5000 → 20k)
    //    would be too many; the cat (7207) and the horse (8431) bracket it, and a subdivided
    //    Fox (Quaternius, 926 → 3.7k → 14.8k) is above it.
    let (fv, ff) = {
        let fox = load(&qa.join("Fox.glb"));
        let (v, f) = shapes::subdivide(&fox.vertices, &fox.faces);
        shapes::subdivide(&v, &f)
    };
    let big = Mesh::from_triangles(fv, ff, &WeldOptions::default())
        .unwrap()
        .1;
    let mut timing = Vec::new();
    for (label, m) in [
        ("horse pose 2", &poses[0].1),
        ("Fox subdivided twice", &big),
    ]
    .into_iter()
    .filter(|_| args.parts.contains(&4))
    {
        let (o, b) = basis_of(m);
        for (name, d) in paths {
            let tpl = Template::build(reference.clone(), d, &opts).unwrap();
            let t = Instant::now();
            let a = align::align(m, &o, &b, &tpl, d, &opts).unwrap();
            let s = t.elapsed().as_secs_f64();
            if !args.json {
                println!("## {label} ({} v) → horse pose 1 (8431 v), {name}: features {:.2} s (both shapes), map {:.2} s, total {:.2} s", m.vertices.len(), a.seconds_features, a.seconds_fmap, s);
            }
            timing.push(json!({"mesh": label, "vertices": m.vertices.len(), "method": name, "seconds_features": a.seconds_features, "seconds_fmap": a.seconds_fmap, "seconds_total": s}));
        }
    }
    report.insert("timing".into(), json!(timing));
    if args.json {
        println!("{}", serde_json::Value::Object(report));
    }
}
