//! Benchmark: operator build + eigensolve (k = 32) on meshes of about 3k, 36k, 140k and 560k
//! vertices, printing seconds, peak memory and vertices/s.
//!
//! Meshes: with `../shared/data` (or `$SPECTRALFLOW_DATA`) present, Keenan Crane's spot
//! (2,930 vertices) and the Stanford bunny (34,834 welded) subdivided 0, 1 and 2 times
//! (139k, 556k) — the meshes the libigl + scipy figures were measured on; otherwise
//! icospheres of 2.6k, 41k, 164k and 655k vertices. Each mesh is also written as OBJ to
//! `target/bench-meshes/` so `tools/peer_spectrum.py` can time libigl + scipy on the same input.
//!
//! `cargo run --release --bin bench-spectrum [-- --k 32 --max-vertices 600000 --repeat 3]`

use std::path::PathBuf;
use std::time::Instant;

use spectralflow::laplacian::{LaplacianOptions, Operators};
use spectralflow::mesh::{shapes, Mesh, WeldOptions};
use spectralflow::spectrum::{eigenbasis, EigenOptions};

fn peak_rss_mib() -> f64 {
    spectralflow::util::alloc::peak_rss_mib().unwrap_or(0.0)
}

fn main() {
    spectralflow::util::alloc::keep_freed_memory();
    let args: Vec<String> = std::env::args().collect();
    let get = |name: &str, default: usize| -> usize {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .and_then(|s| s.parse().ok())
            .unwrap_or(default)
    };
    let k = get("--k", 32);
    let max_v = get("--max-vertices", 600_000);
    let repeat = get("--repeat", 1).max(1);
    let block = get("--block", 0);
    let max_basis = get("--max-basis", 0);
    let smooth = get("--smooth-start", 4);
    let data = PathBuf::from(
        std::env::var("SPECTRALFLOW_DATA").unwrap_or_else(|_| "../shared/data".into()),
    );
    type Case = (String, Vec<[f64; 3]>, Vec<[u32; 3]>);
    let mut cases: Vec<Case> = Vec::new();
    let spot = data.join("static/spot/spot_triangulated.obj");
    let bunny = data.join("static/stanford-bunny/stanford-bunny.obj");
    if spot.exists() && bunny.exists() {
        for (name, path) in [("spot", &spot), ("bunny", &bunny)] {
            let (_, m) = Mesh::load(path, &WeldOptions::default()).expect("shared mesh loads");
            cases.push((name.to_string(), m.vertices.clone(), m.faces.clone()));
        }
        let (v, f) = (cases[1].1.clone(), cases[1].2.clone());
        let (v1, f1) = shapes::subdivide(&v, &f);
        let (v2, f2) = shapes::subdivide(&v1, &f1);
        cases.push(("bunny-sub1".into(), v1, f1));
        cases.push(("bunny-sub2".into(), v2, f2));
    } else {
        eprintln!(
            "{} not found: benchmarking icospheres instead",
            data.display()
        );
        for l in [4, 6, 7, 8] {
            let (v, f) = shapes::icosphere(l);
            cases.push((format!("icosphere-{l}"), v, f));
        }
    }
    std::fs::create_dir_all("target/bench-meshes").ok();
    if args.iter().any(|a| a == "--projection") {
        projection_bench(max_v);
        return;
    }
    if args.iter().any(|a| a == "--solve-scaling") {
        // Cholesky solve throughput against the number of right-hand sides.
        for (name, v, f) in &cases {
            if v.len() > max_v {
                continue;
            }
            let (_, mesh) =
                Mesh::from_triangles(v.clone(), f.clone(), &WeldOptions::default()).unwrap();
            let ops = Operators::build(&mesh, &LaplacianOptions::default());
            let si = spectralflow::spectrum::shift_invert::ShiftInvert::new(
                &ops.laplacian,
                &ops.mass,
                0.01,
            )
            .unwrap();
            for nrhs in [1usize, 4, 8, 16, 32, 64] {
                let mut x = faer::Mat::<f64>::from_fn(mesh.vertex_count(), nrhs, |i, j| {
                    ((i * 7 + j * 13) % 17) as f64
                });
                let t = Instant::now();
                si.solve_in_place(x.as_mut());
                let dt = t.elapsed().as_secs_f64();
                println!(
                    "{name}: factor nnz {} solve {nrhs:>2} rhs: {:.4} s, {:.2} ms per rhs",
                    si.factor_nnz,
                    dt,
                    dt * 1e3 / nrhs as f64
                );
            }
        }
        return;
    }
    println!(
        "{:<12} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10} {:>12} {:>10} {:>7}",
        "mesh",
        "vertices",
        "load+weld",
        "laplacian",
        "factor",
        "eigen",
        "total",
        "vertices/s",
        "max_res",
        "solves"
    );
    for (name, v, f) in cases {
        if v.len() > max_v {
            continue;
        }
        let obj = PathBuf::from(format!("target/bench-meshes/{name}.obj"));
        if !obj.exists() {
            let mut s = String::with_capacity(v.len() * 40);
            for p in &v {
                s.push_str(&format!("v {} {} {}\n", p[0], p[1], p[2]));
            }
            for t in &f {
                s.push_str(&format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1));
            }
            std::fs::write(&obj, s).expect("write bench mesh");
        }
        let mut times = Vec::new();
        for _ in 0..repeat {
            let t0 = Instant::now();
            let (_, mesh) =
                Mesh::from_triangles(v.clone(), f.clone(), &WeldOptions::default()).unwrap();
            let t_load = t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let ops = Operators::build(&mesh, &LaplacianOptions::default());
            let t_lap = t1.elapsed().as_secs_f64();
            let t2 = Instant::now();
            let basis = eigenbasis(
                &ops.laplacian,
                &ops.mass,
                &EigenOptions {
                    k,
                    block,
                    max_basis,
                    start: (smooth > 0)
                        .then(|| spectralflow::spectrum::smooth_start(&mesh.vertices, smooth)),
                    ..Default::default()
                },
            )
            .unwrap();
            let t_eig = t2.elapsed().as_secs_f64();
            times.push((
                t_load,
                t_lap,
                basis.stats.seconds_factor,
                t_eig,
                basis.max_residual,
                mesh.vertex_count(),
                basis.stats.solves,
            ));
        }
        times.sort_by(|a, b| (a.1 + a.3).total_cmp(&(b.1 + b.3)));
        let (tl, tlap, tf, te, res, n, solves) = times[times.len() / 2];
        let total = tlap + te;
        println!(
            "{:<12} {:>9} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>10.3} {:>12.0} {:>10.1e} {:>7}",
            name,
            n,
            tl,
            tlap,
            tf,
            te,
            total,
            n as f64 / total,
            res,
            solves
        );
    }
    println!("peak memory (whole run): {:.0} MiB", peak_rss_mib());
    println!("total = laplacian + eigen (factor included in eigen); median of {repeat}");
}

/// The reorthogonalization's block Gram–Schmidt (`RowBlock::project`: `C = VᵀMW`, `W ← W − VC`)
/// against bases of the sizes the 556k eigensolve grows through, for one 8-column block: the
/// time, and the basis bytes streamed per second (each call reads V twice).
fn projection_bench(max_v: usize) {
    use spectralflow::spectrum::gram::RowBlock;
    let n = max_v.min(556_051);
    let ld = n.div_ceil(8) * 8;
    let m_max = 184;
    let rng = spectralflow::util::rng::SplitMix64::new(5);
    let data: Vec<f64> = (0..ld * m_max)
        .map(|i| rng.uniform_pm1(i as u64) * 1e-3)
        .collect();
    let mass: Vec<f64> = (0..n).map(|i| 1.0 + (i % 7) as f64 * 0.1).collect();
    let w = faer::Mat::<f64>::from_fn(n, 8, |i, j| rng.uniform_pm1(((i * 8 + j) as u64 + 1) << 40));
    let t = Instant::now();
    let mut block = RowBlock::from_cols(w.as_ref());
    let t_in = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let back = block.to_mat();
    let t_out = t.elapsed().as_secs_f64();
    drop(back);
    println!(
        "block of 8 columns into rows {:.2} ms, back {:.2} ms",
        t_in * 1e3,
        t_out * 1e3
    );
    println!(
        "{:>8} {:>6} {:>10} {:>10} {:>10}",
        "rows", "basis", "ms", "GB/s", "GFLOP/s"
    );
    for m in [16usize, 48, 96, 184] {
        let v =
            faer::MatRef::from_column_major_slice_with_stride(&data[..(m - 1) * ld + n], n, m, ld);
        let mut c = faer::Mat::<f64>::zeros(m, 8);
        let reps = (2000 / m).max(3);
        block.project(v, &mass, c.as_mut());
        let t = Instant::now();
        for _ in 0..reps {
            block.project(v, &mass, c.as_mut());
        }
        let dt = t.elapsed().as_secs_f64() / reps as f64;
        let bytes = 2.0 * (n * m * 8) as f64;
        let flops = 4.0 * (n * m * 8) as f64;
        println!(
            "{:>8} {:>6} {:>10.2} {:>10.1} {:>10.1}",
            n,
            m,
            dt * 1e3,
            bytes / dt / 1e9,
            flops / dt / 1e9
        );
    }
}
